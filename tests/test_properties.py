"""Invariants of the partition, centroids and search, over hypothesis-generated cases."""

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from scipy.spatial import Delaunay, QhullError

import gvsearch as gv

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def cases(draw, *, radius=True, quadratic=True):
    """A grid on dyadic coordinates (so translations by integers are exact), distinct
    agents on a 1/64 lattice, a team of sensors and a density."""
    ndim = draw(st.sampled_from([2, 3]))
    top = 24 if ndim == 2 else 9
    shape = tuple(draw(st.integers(1, top)) for _ in range(ndim))
    lower = np.array([draw(st.integers(-40, 40)) / 8 for _ in range(ndim)])
    spacing = np.array([draw(st.integers(1, 16)) / 8 for _ in range(ndim)])
    grid = gv.Grid(lower, lower + spacing * np.array(shape), shape)
    n = draw(st.integers(1, 7))
    ticks = [np.arange(0, int(64 * (grid.upper[k] - grid.lower[k])) + 1) for k in range(ndim)]
    seen, pos = set(), []
    for _ in range(n):
        p = tuple(grid.lower[k] + draw(st.sampled_from(ticks[k])) / 64 for k in range(ndim))
        if p not in seen:
            seen.add(p)
            pos.append(p)
    team = []
    for _ in pos:
        if quadratic and draw(st.integers(0, 5)) == 0:
            team.append(gv.QuadraticSensor())
            continue
        r = draw(st.one_of(st.none(), st.floats(0.2, 15.0))) if radius else None
        team.append(
            gv.GaussianSensor(draw(st.floats(0.01, 0.99)), 10 ** draw(st.floats(-3, 2)), r)
        )
    seed = draw(st.integers(0, 2**32 - 1))
    phi = np.random.default_rng(seed).random(grid.shape)
    return grid, np.array(pos), team, phi


def reachable(grid, pos, team):
    pts = grid.points()
    ok = np.zeros(grid.n_cells, bool)
    for p, s in zip(pos, team):
        d2 = ((pts - p) ** 2).sum(1)
        ok |= True if s.radius is None else d2 <= s.radius**2
    return ok.reshape(grid.shape)


@SETTINGS
@given(cases())
def test_labels_cover_exactly_the_reachable_cells(case):
    grid, pos, team, _ = case
    labels = gv.partition(grid, pos, team).labels
    assert labels.min() >= -1 and labels.max() < len(team)
    np.testing.assert_array_equal(labels >= 0, reachable(grid, pos, team))


@SETTINGS
@given(cases(quadratic=False))
def test_search_keeps_phi_in_unit_interval_and_never_raises_it(case):
    grid, pos, team, phi = case
    new = gv.search(grid, pos, team, phi)
    assert np.all(new >= 0) and np.all(new <= phi)


@SETTINGS
@given(cases())
def test_masses_and_centroids_are_where_they_belong(case):
    grid, pos, team, phi = case
    res = gv.voronoi_pass(grid, pos, team, phi)
    assert np.all(res.mass >= 0) and np.all(np.isfinite(res.centroids))
    eps = 1e-9 * (1 + np.abs(grid.upper).max())
    assert np.all(res.centroids >= grid.lower - eps) and np.all(res.centroids <= grid.upper + eps)
    pts = grid.points()
    labels = res.partition.labels.ravel()
    for i in np.flatnonzero(res.mass > 0):
        cell = pts[labels == i]
        assert np.all(res.centroids[i] >= cell.min(0) - eps)
        assert np.all(res.centroids[i] <= cell.max(0) + eps)
        try:
            hull = Delaunay(cell)
        except (QhullError, ValueError):
            continue  # a flat cell: the bounding box above is its hull
        assert hull.find_simplex(res.centroids[i], tol=1e-9) >= 0


@SETTINGS
@given(cases(quadratic=False))
def test_each_agent_removes_the_uncertainty_of_its_own_cells(case):
    """objective_by_agent is phi f_best summed over each agent's cells: what a search
    removes there (the owner rule), adding up to the objective."""
    grid, pos, team, phi = case
    res = gv.voronoi_pass(grid, pos, team, phi)
    # phi f_best itself, not phi minus the searched density, which loses the digits of
    # a removal far smaller than phi.
    gone = phi * res.partition.value * grid.cell_volume
    labels = res.partition.labels
    expected = np.array([gone[labels == i].sum() for i in range(len(team))])
    np.testing.assert_allclose(res.objective_by_agent, expected, rtol=1e-9, atol=1e-300)
    searched = gv.search(grid, pos, team, phi)
    np.testing.assert_allclose(gone, (phi - searched) * grid.cell_volume, rtol=1e-6, atol=1e-14)
    assert res.objective_by_agent.sum() == pytest.approx(res.objective, rel=1e-12, abs=1e-300)


# An agent whose cells' weights are subnormal: its mass is a few units of the last
# place of a subnormal number (1.5e-323), found by this test on 2026-12-14.
_SUBNORMAL_MASS = (
    gv.Grid([0.0, 0.0, 0.0], [0.125, 11.375, 0.125], (1, 7, 1)),
    np.array([[0.0, 5.890625, 0.0], [0.0, 2.953125, 0.0]]),
    [gv.GaussianSensor(0.5, 33.982083289425596), gv.GaussianSensor(0.5, 0.1, radius=6.0)],
    np.array(
        [0.63696169, 0.26978671, 0.04097352, 0.01652764, 0.81327024, 0.91275558, 0.60663578]
    ).reshape(1, 7, 1),
)


@SETTINGS
@given(cases())
@example(_SUBNORMAL_MASS)
def test_numba_and_numpy_agree(case):
    grid, pos, team, phi = case
    a = gv.voronoi_pass(grid, pos, team, phi, backend="numba")
    b = gv.voronoi_pass(grid, pos, team, phi, backend="numpy")
    np.testing.assert_array_equal(a.partition.labels, b.partition.labels)
    np.testing.assert_allclose(a.mass, b.mass, rtol=1e-9, atol=1e-300)
    # A centroid is a ratio of two sums: where they are subnormal they keep a few
    # significant bits, and the backends add them in different orders. Elsewhere the
    # two agree to rounding.
    normal = b.mass / grid.cell_volume >= np.finfo(float).tiny
    np.testing.assert_allclose(a.centroids[normal], b.centroids[normal], rtol=1e-9, atol=1e-12)


@SETTINGS
@given(cases(), st.randoms(use_true_random=False))
def test_permuting_agents_permutes_everything(case, rnd):
    grid, pos, team, phi = case
    perm = list(range(len(team)))
    rnd.shuffle(perm)
    a = gv.voronoi_pass(grid, pos, team, phi)
    b = gv.voronoi_pass(grid, pos[perm], [team[i] for i in perm], phi)
    inverse = np.argsort(perm)
    la = a.partition.labels
    # Exact ties go to the lowest index, which a permutation changes: compare elsewhere.
    tie_free = _tie_free(grid, pos, team)
    expected = np.where(la >= 0, inverse[np.maximum(la, 0)], -1)
    np.testing.assert_array_equal(b.partition.labels[tie_free], expected[tie_free])
    if tie_free.all():
        np.testing.assert_allclose(b.centroids, a.centroids[perm], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(b.mass, a.mass[perm], rtol=1e-9, atol=1e-300)


def _tie_free(grid, pos, team, gap=1e-9):
    pts = grid.points()
    scores = []
    log = all(isinstance(s, gv.GaussianSensor) for s in team)
    for p, s in zip(pos, team):
        r2 = ((pts - p) ** 2).sum(1)
        sc = s.log_node(r2) if log else s.node(r2)
        if s.radius is not None:
            sc = np.where(r2 <= s.radius**2, sc, -np.inf)
        scores.append(sc)
    scores = np.sort(np.array(scores), axis=0)
    if len(team) == 1:
        return np.ones(grid.shape, bool)
    best, second = scores[-1], scores[-2]
    with np.errstate(invalid="ignore"):  # -inf - -inf where no sensor reaches
        clear = (best - second > gap) | ~np.isfinite(second)
    return clear.reshape(grid.shape)


@SETTINGS
@given(cases(), st.lists(st.integers(-20, 20), min_size=3, max_size=3))
def test_translating_box_and_agents_translates_centroids(case, shift):
    grid, pos, team, phi = case
    t = np.array(shift[: grid.ndim], dtype=float)
    moved = gv.Grid(grid.lower + t, grid.upper + t, grid.shape)
    a = gv.voronoi_pass(grid, pos, team, phi)
    b = gv.voronoi_pass(moved, pos + t, team, phi)
    np.testing.assert_array_equal(a.partition.labels, b.partition.labels)
    np.testing.assert_allclose(b.centroids, a.centroids + t, rtol=1e-9, atol=1e-9)


@SETTINGS
@given(cases(radius=False, quadratic=False), st.floats(0.05, 0.99))
def test_scaling_every_k_keeps_the_partition_when_alphas_are_equal(case, factor):
    grid, pos, team, _ = case
    alpha = team[0].alpha
    same = [gv.GaussianSensor(s.k, alpha) for s in team]
    scaled = [gv.GaussianSensor(s.k * factor, alpha) for s in team]
    a = gv.partition(grid, pos, same).labels
    b = gv.partition(grid, pos, scaled).labels
    clear = _tie_free(grid, pos, same)
    np.testing.assert_array_equal(a[clear], b[clear])
