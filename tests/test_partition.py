"""Properties of the generalized Voronoi partition from the paper's Sections III-IV."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

import gvsearch as gv
from conftest import bump, random_positions, random_team

PAPER_ALPHAS = (0.6, 0.08, 0.05, 0.2)


def _second_gap(scores):
    """Gap between the best and the second-best score of each cell (last axis = agents)."""
    top2 = np.sort(scores, axis=-1)[..., -2:]
    return top2[..., 1] - top2[..., 0]


# ---------------------------------------------------------------- Lemma 1


def _fd_gradient(grid, pos, team, phi, eps):
    g = np.zeros_like(pos)
    for i in range(pos.shape[0]):
        for k in range(pos.shape[1]):
            up, dn = pos.copy(), pos.copy()
            up[i, k] += eps
            dn[i, k] -= eps
            h_up = gv.objective(grid, up, team, phi)
            h_dn = gv.objective(grid, dn, team, phi)
            g[i, k] = (h_up - h_dn) / (2 * eps)
    return g


@pytest.mark.parametrize(
    "team",
    [
        [gv.GaussianSensor(k, a) for k, a in zip((0.8, 0.5, 0.9, 0.6), PAPER_ALPHAS)],
        [gv.GaussianSensor(0.8, a, radius=r) for a, r in zip(PAPER_ALPHAS, (2.3, 3.3, 3.7, 2.9))],
        [gv.QuadraticSensor() for _ in range(4)],
    ],
    ids=["gaussian", "range-limited", "quadratic"],
)
def test_lemma1_gradient_equals_finite_differences(team):
    grid = gv.Grid.square(10.0, 300)
    pos = np.array([[2.1, 2.7], [5.3, 4.9], [7.7, 3.1], [3.4, 7.6]])
    # Irrational offsets: with rational coordinates some cell centres are exactly
    # equidistant from two agents, and there H has only one-sided derivatives.
    pos += 1e-3 * np.sqrt([[2, 3], [5, 7], [11, 13], [17, 19]])
    phi = bump(grid, (6.0, 6.0))
    eps = 1e-6
    if team[0].radius is not None:
        # A cell crossing a sensing circle makes H jump; make sure none does.
        pts = grid.points()
        for p, s in zip(pos, team):
            d = np.linalg.norm(pts - p, axis=1)
            assert np.min(np.abs(d - s.radius)) > 2 * eps
    analytic = gv.gradient(grid, pos, team, phi)
    numeric = _fd_gradient(grid, pos, team, phi, eps)
    assert np.abs(analytic).max() > 1e-3  # a gradient of zero would prove nothing
    np.testing.assert_allclose(analytic, numeric, rtol=1e-4, atol=1e-6 * np.abs(analytic).max())


def test_lemma1_holds_for_shifted_range_limited_sensors_even_across_circles():
    """Section VIII: with f_hat = f - f(R), H is continuous at R and 2 M (C - p) is exact."""
    grid = gv.Grid.square(10.0, 300)
    pos = np.array([[2.1, 2.7], [5.3, 4.9], [7.7, 3.1], [3.4, 7.6]])
    pos += 1e-3 * np.sqrt([[2, 3], [5, 7], [11, 13], [17, 19]])
    # Unequal cut-offs f(R) and overlapping circles: no assumption of the paper helps here.
    team = [
        gv.GaussianSensor(k, a, radius=r, shifted=True)
        for k, a, r in zip((0.8, 0.6, 0.9, 0.7), PAPER_ALPHAS, (3.0, 4.5, 3.5, 2.5))
    ]
    assert not gv.core.equal_cutoff(team)
    phi = bump(grid, (6.0, 6.0))
    analytic = gv.gradient(grid, pos, team, phi, backend="numpy")
    numeric = _fd_gradient(grid, pos, team, phi, 1e-6)
    assert np.abs(analytic).max() > 1e-3
    np.testing.assert_allclose(analytic, numeric, rtol=1e-4, atol=1e-5 * np.abs(analytic).max())


def test_shifted_and_hard_cutoff_agree_when_the_cutoffs_are_equal(rng):
    """The paper's assumption f_i(R_i) = f_j(R_j): then both forms give the same cells."""
    grid = gv.Grid.square(10.0, 120)
    alphas = rng.uniform(0.05, 0.6, 5)
    radii = rng.uniform(2.0, 5.0, 5)
    ks = 0.5 * np.exp(alphas * radii**2 - (alphas * radii**2).max())  # same k exp(-alpha R^2)
    ks = np.clip(ks / ks.max() * 0.9, 1e-6, 0.9)
    cut = [gv.GaussianSensor(k, a, radius=r) for k, a, r in zip(ks, alphas, radii)]
    shifted = [
        gv.GaussianSensor(k, a, radius=r, shifted=True) for k, a, r in zip(ks, alphas, radii)
    ]
    assert gv.core.equal_cutoff(shifted)
    pos = random_positions(rng, grid, 5)
    a = gv.partition(grid, pos, cut, backend="numpy").labels
    b = gv.partition(grid, pos, shifted, backend="numpy").labels
    assert np.count_nonzero(a != b) <= 2  # only exact near-ties may round differently
    assert np.count_nonzero(a >= 0) > grid.n_cells // 4


def test_gradient_is_twice_mass_times_offset():
    grid = gv.Grid.square(10.0, 120)
    team = [gv.GaussianSensor(0.8, a) for a in PAPER_ALPHAS]
    pos = np.array([[1.0, 1.0], [4.0, 6.0], [8.0, 2.0], [6.0, 8.0]])
    res = gv.voronoi_pass(grid, pos, team, bump(grid, (3, 3)))
    expected = 2 * res.mass[:, None] * (res.centroids - pos)
    np.testing.assert_allclose(res.gradient, expected, rtol=1e-12, atol=1e-14)


# ---------------------------------------------------------------- Cases 1, 2, 4


def test_case1_is_multiplicatively_weighted_voronoi(rng):
    grid = gv.Grid.square(10.0, 150)
    pos = random_positions(rng, grid, 6)
    alphas = rng.uniform(0.03, 0.8, 6)
    pts = grid.points()
    dist = np.linalg.norm(pts[:, None, :] - pos[None], axis=2) * np.sqrt(alphas)
    expected = np.argmin(dist, axis=1).reshape(grid.shape)
    clear = _second_gap(-dist).reshape(grid.shape) > 1e-9
    by_k = []
    for k in (0.2, 0.8, 0.99):
        labels = gv.partition(grid, pos, [gv.GaussianSensor(k, a) for a in alphas]).labels
        assert np.array_equal(labels[clear], expected[clear])
        by_k.append(labels)
    assert np.array_equal(by_k[0], by_k[1]) and np.array_equal(by_k[1], by_k[2])


def test_case1_paper_figure_has_nested_and_split_cells():
    grid = gv.Grid.square(10.0, 200)
    team = [gv.GaussianSensor(0.8, a) for a in PAPER_ALPHAS]
    pos = np.array([[3.0, 8.0], [3.5, 5.5], [1.5, 2.5], [6.5, 3.0]])
    part = gv.partition(grid, pos, team)
    assert part.enclosed_by[0] == 1  # the least effective inside the most far-reaching
    assert part.n_pieces[2] == 2  # the alpha = 0.05 cell is cut in two by alpha = 0.2


def test_case2_boundaries_are_the_papers_straight_lines(rng):
    grid = gv.Grid.square(10.0, 200)
    alpha = 0.1
    ks = np.array([0.9, 0.5, 0.7, 0.3, 0.8])
    pos = random_positions(rng, grid, 5)
    labels = gv.partition(grid, pos, [gv.GaussianSensor(k, alpha) for k in ks]).labels
    h = grid.spacing[0]
    pts = grid.points().reshape(grid.shape + (2,))
    n_faces = 0
    for axis in (0, 1):
        a = np.moveaxis(labels, axis, 0)
        q = np.moveaxis(pts, axis, 0)
        left, right = a[:-1], a[1:]
        faces = np.argwhere(left != right)
        for f in faces:
            i, j = left[tuple(f)], right[tuple(f)]
            mid = 0.5 * (q[:-1][tuple(f)] + q[1:][tuple(f)])
            p1, p2 = pos[i], pos[j]
            # The paper's eq. (line): y = M x + C for the boundary of cells i and j.
            m = (p1[0] - p2[0]) / (p2[1] - p1[1])
            c = (np.log(ks[i] / ks[j]) / alpha + p2 @ p2 - p1 @ p1) / (2 * (p2[1] - p1[1]))
            dist = abs(m * mid[0] - mid[1] + c) / np.hypot(m, 1.0)
            assert dist <= h
            n_faces += 1
    assert n_faces > 100


def test_identical_sensors_give_nearest_site_labels(rng):
    grid = gv.Grid.square(10.0, 128)
    pos = random_positions(rng, grid, 12)
    pts = grid.points()
    d, nearest = cKDTree(pos).query(pts, k=2)
    clear = (d[:, 1] - d[:, 0] > 1e-9).reshape(grid.shape)
    nearest = nearest[:, 0].reshape(grid.shape)
    for team in ([gv.GaussianSensor(0.7, 0.2)] * 12, [gv.QuadraticSensor()] * 12):
        labels = gv.partition(grid, pos, team).labels
        assert np.array_equal(labels[clear], nearest[clear])


def test_quadratic_centroids_are_one_lloyd_step(rng):
    grid = gv.Grid.square(10.0, 100)
    pos = random_positions(rng, grid, 8)
    phi = bump(grid, (2.0, 7.0))
    pts = grid.points()
    w = phi.ravel()
    lab = cKDTree(pos).query(pts)[1]
    lloyd = np.array([(w[lab == i] @ pts[lab == i]) / w[lab == i].sum() for i in range(8)])
    mass, cent = gv.centroids(grid, pos, [gv.QuadraticSensor()] * 8, phi)
    np.testing.assert_allclose(cent, lloyd, rtol=1e-10)
    np.testing.assert_allclose(
        mass, [w[lab == i].sum() * grid.cell_volume for i in range(8)], rtol=1e-10
    )


# ---------------------------------------------------------------- symmetry and search


def test_permuting_agents_permutes_labels_and_centroids(rng):
    grid = gv.Grid.square(10.0, 90)
    pos = random_positions(rng, grid, 7)
    team = random_team(rng, 7, radius=True)
    phi = bump(grid, (5, 5))
    perm = rng.permutation(7)
    a = gv.voronoi_pass(grid, pos, team, phi)
    b = gv.voronoi_pass(grid, pos[perm], [team[i] for i in perm], phi)
    inverse = np.argsort(perm)
    relabel = np.where(a.partition.labels >= 0, inverse[a.partition.labels], -1)
    assert np.array_equal(relabel, b.partition.labels)
    np.testing.assert_allclose(b.centroids, a.centroids[perm], rtol=1e-12)


def test_search_never_increases_phi_and_skips_unreached_cells(rng):
    grid = gv.Grid.square(10.0, 100)
    pos = random_positions(rng, grid, 4)
    team = [gv.GaussianSensor(0.9, 0.2, radius=1.5) for _ in range(4)]
    phi = bump(grid, (3, 3))
    new = gv.search(grid, pos, team, phi)
    labels = gv.partition(grid, pos, team).labels
    assert (labels == -1).any() and (labels >= 0).any()
    assert np.all(new <= phi)
    assert np.array_equal(new[labels == -1], phi[labels == -1])
    assert np.all(new[labels >= 0] < phi[labels >= 0])
    expected = phi * np.where(labels >= 0, 1 - gv.partition(grid, pos, team).value, 1)
    np.testing.assert_allclose(new, expected, rtol=1e-14)


def test_quadratic_sensors_cannot_search():
    grid = gv.Grid.square(1.0, 8)
    with pytest.raises(ValueError, match="cannot search"):
        gv.search(grid, [[0.5, 0.5]], [gv.QuadraticSensor()], grid.uniform())


def test_neighbors_are_pairs_of_cells_sharing_a_face():
    grid = gv.Grid.square(9.0, 90)
    team = [gv.GaussianSensor(0.8, 0.1)] * 3
    part = gv.partition(grid, [[1.5, 4.5], [4.5, 4.5], [7.5, 4.5]], team)
    assert part.neighbors == {(0, 1), (1, 2)}
    np.testing.assert_array_equal(part.cell_sizes, [2700, 2700, 2700])
    np.testing.assert_array_equal(part.n_pieces, [1, 1, 1])


def test_empty_cell_keeps_agent_in_place():
    grid = gv.Grid.square(10.0, 100)
    # A weak sensor next to a strong one: its cell is empty.
    team = [gv.GaussianSensor(0.9, 0.05), gv.GaussianSensor(0.1, 2.0)]
    pos = np.array([[5.0, 5.0], [5.2, 5.0]])
    res = gv.voronoi_pass(grid, pos, team, grid.uniform())
    assert res.partition.cell_sizes[1] == 0 and res.mass[1] == 0
    np.testing.assert_array_equal(res.centroids[1], pos[1])


# ---------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("positions", "match"),
    [
        ([[1.0, 1.0, 1.0]], r"shape \(n_agents, 2\)"),
        ([[np.nan, 1.0]], r"positions\[0\] is not finite"),
        ([[1.0, 1.0], [11.0, 1.0]], r"positions\[1\] = \[11.0, 1.0\] lies outside"),
        ([[1.0, 1.0], [2.0, 2.0], [1.0, 1.0]], "agents 0 and 2 are both at"),
    ],
)
def test_bad_positions_are_refused(positions, match):
    grid = gv.Grid.square(10.0, 10)
    team = [gv.GaussianSensor(0.5, 0.1)] * len(positions)
    with pytest.raises(ValueError, match=match):
        gv.partition(grid, positions, team)


def test_sensor_count_must_match():
    grid = gv.Grid.square(10.0, 10)
    with pytest.raises(ValueError, match="got 1 sensors for 2 agents"):
        gv.partition(grid, [[1, 1], [2, 2]], [gv.GaussianSensor(0.5, 0.1)])


def test_unknown_backend_is_refused():
    grid = gv.Grid.square(10.0, 10)
    with pytest.raises(ValueError, match="backend must be"):
        gv.partition(grid, [[1, 1]], [gv.GaussianSensor(0.5, 0.1)], backend="cuda")


def test_enclosed_by_names_the_surrounding_agent_only_when_there_is_one():
    grid = gv.Grid.square(10.0, 100)
    strong, weak = gv.GaussianSensor(0.8, 0.05), gv.GaussianSensor(0.8, 2.0)
    # A weak sensor in the middle of a strong one's cell: nested.
    part = gv.partition(grid, [[2.0, 2.0], [6.0, 6.0]], [strong, weak])
    np.testing.assert_array_equal(part.enclosed_by, [-1, 0])
    # The same weak cell against the boundary of Q: not nested.
    part = gv.partition(grid, [[2.0, 2.0], [9.9, 6.0]], [strong, weak])
    np.testing.assert_array_equal(part.enclosed_by, [-1, -1])
    # Between two strong cells: bordered by two agents, not nested.
    part = gv.partition(grid, [[2.0, 5.0], [5.0, 5.0], [8.0, 5.0]], [strong, weak, strong])
    np.testing.assert_array_equal(part.enclosed_by, [-1, -1, -1])


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_a_pass_sets_every_field_of_its_results_as_their_constructors_would(rng, backend):
    # evaluate builds them without their __init__ (_partition._made): every field must
    # be there, and the results must equal those the constructors make of them.
    import dataclasses

    grid = gv.Grid.square(10.0, 40)
    pos = random_positions(rng, grid, 4)
    res = gv.voronoi_pass(grid, pos, random_team(rng, 4), grid.uniform(), backend=backend)
    for obj in (res, res.partition):
        names = [f.name for f in dataclasses.fields(obj)]
        assert set(names) <= set(vars(obj))
        again = dataclasses.replace(obj)  # through the constructor
        for name in names:
            assert getattr(again, name) is getattr(obj, name)
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.objective = 0.0  # type: ignore[misc]
    assert res.partition.cell_sizes.sum() == grid.n_cells
