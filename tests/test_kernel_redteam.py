"""Adversarial cases for the numba kernel's narrowing, its cached geometry and its
compiled assumptions.

Each test compares the numba backend with the numpy reference (or the narrowing's
dominance test with the kernel's own arithmetic) where an exactness argument is thin:
scores in the subnormal range, sensors one ulp apart, ties on cell centres, extreme
scales, one workspace reused across grids and tunables, and a density that is the
workspace's own output (the row loops are compiled ``noalias``).
"""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import gvsearch as gv
from gvsearch.core import _numba_backend, config
from gvsearch.core._partition import evaluate
from gvsearch.core._team import Team, Workspace
from gvsearch.space._domain import Domain, as_domain
from test_kernels import (
    _assert_dropped_lose_every_point,
    _box_candidates,
    _row_narrowing,
    _row_scores,
    assert_same_pass,
)

# A grid whose rows (the last axis) are 1e-162 a cell: squared distances along a row,
# the scores -r^2 of quadratic sensors, are subnormal numbers (below 2.2e-308), whose
# rounding is absolute (half of 2^-1074), not relative. The other axis keeps the cell
# volume (1e-307) a normal number, as Grid asks.
_TINY_ROW = gv.Grid([0.0, 0.0], [1e-145, 64e-162], (1, 64))


def test_dominance_in_the_subnormal_range_is_checked_with_the_kernel_arithmetic():
    """_row_dominance's margin, 1e-12 of the terms' size, underflows to zero when every
    term is subnormal: the ends of the row then decide alone, while the rounding of
    d * d (not relative there) ties or reverses the two scores inside the row."""
    from gvsearch.core._sensors import KIND_QUADRATIC

    cj, ck = 3.4286023972380887e-161, 3.4208387917383148e-161
    z = _TINY_ROW.axes[1][:32]  # the cells of the row's first tile
    lo, hi = float(z[0]), float(z[-1])
    sj = 0.0 - 1.0 * (0.0 + (z - cj) * (z - cj))
    sk = 0.0 - 1.0 * (0.0 + (z - ck) * (z - ck))
    pos = np.array([[0.0, 0.0, cj], [0.0, 0.0, ck]])
    kind, ones, row = np.full(2, KIND_QUADRATIC), np.ones(2), np.zeros(1)
    if _row_narrowing()(pos, kind, 0 * ones, ones, np.inf * ones, row, row, lo, hi)[0, 0]:
        assert np.all(sj < sk), f"j drops out yet reaches k at cells {np.flatnonzero(sj >= sk)}"


def _extreme_sensors(rng, n, s, family):
    """Kinds, log k, alpha and squared ranges of ``n`` sensors of one family at the
    length scale ``s``: k near 1 and near 0, equal or one-ulp-apart alphas, ranges that
    end inside the box or row, or none (a quadratic sensor's k and alpha are unused)."""
    from gvsearch.core._sensors import KIND_GAUSSIAN, KIND_QUADRATIC

    kind = np.full(n, KIND_QUADRATIC if family == "quadratic" else KIND_GAUSSIAN)
    ks = np.array([0.5, 0.8, 1 - 1e-15, 1e-300, 1 - 2.0**-52])
    pa = np.log(rng.choice(ks, n)) if rng.random() < 0.5 else np.log(rng.uniform(0.05, 0.95, n))
    alpha = rng.uniform(0.1, 10.0) / (s * s) * (1.0 + rng.choice([0.0, 2.0**-52, 1e-12, 1.0], n))
    alpha = np.minimum(alpha, 1e100)  # GaussianSensor's largest alpha
    pb = alpha if rng.random() < 0.5 else np.full(n, alpha[0])
    r2max = np.full(n, np.inf)
    if rng.random() < 0.4:
        r2max = (rng.uniform(0.5, 20.0, n) * s) ** 2
        r2max[rng.random(n) < 0.3] = np.inf
    return kind, pa, pb, r2max


@settings(max_examples=600, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(2, 8),
    exponent=st.sampled_from([-160, -150, -100, -20, 0, 20, 50, 100]),
    offset=st.sampled_from([0.0, 1.0, 1e3, 1e8, 1e13]),
    n_cells=st.sampled_from([1, 2, 3, 16, 32]),
    n_rows=st.integers(1, 8),
    family=st.sampled_from(["gaussian", "quadratic"]),
    ndim=st.sampled_from([2, 3]),
    layout=st.sampled_from(["random", "mirrored along the row", "mirrored across it"]),
)
def test_row_dominance_holds_with_the_kernel_arithmetic_at_extreme_scales(
    seed, n, exponent, offset, n_cells, n_rows, family, ndim, layout
):
    """Wherever _row_dominance drops an agent from a row, another agent scores strictly
    higher at every cell of the row that the dropped one reaches, each score computed as
    the kernel does (``a - b (base + d d)``, ``base`` the row's fixed axes first):
    squared distances from subnormal to 1e200, rows of 1 to 32 cells far from the
    origin, agents on cell centres, pairs mirrored about a cell centre along the row or
    about the row across it (then nudged by a few ulps: near-ties whose difference is
    far below the fixed distance), equal or one-ulp-apart sensors, ranges that end
    inside the row."""

    rng = np.random.default_rng(seed)
    s = 10.0**exponent
    h = rng.uniform(0.05, 0.5) * s
    az = (offset + rng.uniform(-5, 5)) * s + (np.arange(n_cells) + 0.5) * h
    lo, hi = float(az[0]), float(az[-1])
    qx = (offset + rng.uniform(-5, 5, n_rows)) * s
    qy = (offset + rng.uniform(-5, 5, n_rows)) * s
    span = max(hi - lo, h)
    pos = np.empty((n, 3))
    on_cells = rng.random() < 0.5
    for k, base in enumerate([qx, qy, az]):
        step = span if k == 2 else s
        if on_cells:
            pos[:, k] = rng.choice(base, n) + rng.integers(-2, 3, n) * step
        else:
            pos[:, k] = base[0] + rng.uniform(-3, 3, n) * step
    for i in range(0, n - 1, 2):
        if layout == "mirrored along the row":
            pos[i + 1] = pos[i]
            pos[i + 1, 2] = 2 * rng.choice(az) - pos[i, 2]
        elif layout == "mirrored across it":
            away = float(rng.choice([1.0, 30.0, 1e3, 1e5])) * s * rng.uniform(0.5, 1.5)
            pos[i, 1] = qy[0] + away
            pos[i + 1] = pos[i]
            pos[i + 1, 0] = 2 * qx[0] - pos[i, 0]
            pos[i + 1, 1] = 2 * qy[0] - pos[i, 1]
            pos[i + 1, 1] += int(rng.integers(-3, 4)) * np.spacing(pos[i + 1, 1])
            pos[i + 1, 2] += int(rng.integers(-2, 3)) * np.spacing(pos[i, 2])
    if ndim == 2:  # the kernel's padded axis
        qx[:] = pos[:, 0] = 0.0
    kind, pa, pb, r2max = _extreme_sensors(rng, n, s, family)
    with np.errstate(all="ignore"):
        dropped = _row_narrowing()(pos, kind, pa, pb, r2max, qx, qy, lo, hi)
        score = _row_scores(pos, kind, pa, pb, r2max, qx, qy, az)
    _assert_dropped_lose_every_point(dropped, score)


def test_a_tie_a_fixed_distance_ulp_apart_keeps_the_lower_index():
    """Rows of one cell: agents 0 and 1 on either side of the cell column x = 1024.5,
    their squared distances along x one ulp apart (r0 = r1 + u, r1 of odd mantissa in
    [2^19, 2^20)), both 2^-17 = sqrt(u / 2) off the row's cell: r + d * d rounds both
    to r0 (ties to even), so cell 1024 ties and goes to agent 0. The margin must scale
    with the fixed distance (b r), not only with the row's extent: s_0 - s_1 = -u there."""
    grid = gv.Grid([0.0, 32.0], [2048.0, 33.0], (2048, 1))
    z = 32.5 + 2.0**-17
    pos = np.array([[2004.8218874814672, z], [44.178112518532885, z]])
    r0, r1 = (1024.5 - pos[:, 0]) ** 2
    assert r0 == r1 + np.spacing(r1) and r0 + 2.0**-34 == r1 + 2.0**-34  # the case
    _assert_the_tie_goes_to_agent_0(grid, pos, (1024, 0))


def _assert_the_tie_goes_to_agent_0(grid, pos, cell):
    team = [gv.QuadraticSensor()] * 2
    a = gv.partition(grid, pos, team, backend="numba").labels
    b = gv.partition(grid, pos, team, backend="numpy").labels
    assert b[cell] == 0
    assert np.array_equal(a, b)


def test_a_tie_inside_a_row_whose_ends_are_ulps_apart_keeps_the_lower_index():
    """Two quadratic agents on one row, two ulps apart along it: agent 1 is nearer at
    both ends of the tile's row by an ulp or so of d^2, and d * d rounds the two alike at
    cell 11, which goes to agent 0. The margin must scale with the row's extent (the
    in-row terms b (z - c)^2), not only with the fixed distance, which is 0 here."""
    grid = gv.Grid([0.0, 0.0], [4.0, 3.2], (4, 32))
    x = grid.axes[0][1]
    pos = np.array([[x, 3.1546115534966246], [x, 3.154611553496624]])
    d = grid.axes[1][11] - pos[:, 1]
    assert d[0] * d[0] == d[1] * d[1]  # the case
    _assert_the_tie_goes_to_agent_0(grid, pos, (1, 11))


def test_quadratic_ties_of_subnormal_scores_go_to_the_lowest_index():
    """Two quadratic sensors on a row of subnormal squared distances: agent 0 ties
    agent 1 on many cells of the first tile (d * d rounds to the same subnormal), and
    the reference gives those cells to agent 0; the kernel must not have narrowed agent
    0 out of the row."""
    pos = np.array([[0.5e-145, 3.4286023972380887e-161], [0.5e-145, 3.4208387917383148e-161]])
    team = [gv.QuadraticSensor()] * 2
    a = gv.voronoi_pass(_TINY_ROW, pos, team, _TINY_ROW.uniform(), backend="numba")
    b = gv.voronoi_pass(_TINY_ROW, pos, team, _TINY_ROW.uniform(), backend="numpy")
    assert_same_pass(a, b)


def _pass(grid, pos, team, ws=None):
    if ws is None:
        return gv.voronoi_pass(grid, pos, list(team.sensors), grid.uniform(), backend="numpy")
    return evaluate(
        as_domain(grid), pos, team, grid.uniform(), search=False, backend="numba", workspace=ws
    )


@pytest.mark.parametrize(
    "other",
    [
        gv.Grid([5.0, 5.0], [15.0, 15.0], (40, 40)),  # same shape, other cell centres
        gv.Grid([0.0, 0.0], [10.0, 10.0], (20, 80)),  # same cell count, other shape
    ],
    ids=["moved", "reshaped"],
)
def test_a_workspace_reused_on_another_grid_never_gives_stale_labels(other):
    """The numba backend caches the kernel's geometry (cell centres, padded shape) in
    the workspace: a pass on another grid must recompute it, or refuse the workspace,
    never label the new grid with the old one's centres."""
    first = gv.Grid([0.0, 0.0], [10.0, 10.0], (40, 40))
    team = Team([gv.GaussianSensor(0.8, 0.5), gv.GaussianSensor(0.7, 0.3)])
    ws = Workspace(first)
    offset = np.array([[2.0, 3.0], [7.0, 6.0]])
    _pass(first, first.lower + offset, team, ws)
    pos = other.lower + offset
    try:
        a = _pass(other, pos, team, ws)
    except ValueError:
        return  # refusing a workspace of another grid is fine
    b = _pass(other, pos, team)
    assert a.partition.labels.shape == other.shape
    assert_same_pass(a, b)


def test_changing_the_tile_between_passes_with_one_workspace(monkeypatch):
    rng = np.random.default_rng(3)
    grid = gv.Grid([0.0, 0.0], [6.0, 5.0], (67, 45))
    n = 25
    pos = grid.lower + rng.random((n, 2)) * (grid.upper - grid.lower)
    team = Team([gv.GaussianSensor(0.7, float(rng.choice([0.5, 2.0]))) for _ in range(n)])
    ws = Workspace(grid)
    b = _pass(grid, pos, team)
    for tile in [(32, 32), (8, 16), (1, 1), (5, 7), (32, 32)]:
        monkeypatch.setattr(config, "TILE_2D", tile)
        assert_same_pass(_pass(grid, pos, team, ws), b)


def test_a_workspace_follows_the_parallel_threshold_set_between_passes(monkeypatch):
    from gvsearch.core import _numba_kernel as kernel

    calls = []
    for name in ("fused_pass", "fused_pass_serial"):
        compiled = getattr(kernel, name)
        monkeypatch.setattr(
            kernel, name, lambda *a, _f=compiled, _n=name: calls.append(_n) or _f(*a)
        )
    grid = gv.Grid.square(1.0, 64)
    pos = np.array([[0.2, 0.3], [0.7, 0.6]])
    team = Team([gv.GaussianSensor(k=0.8, alpha=0.5)] * 2)
    ws = Workspace(grid)
    first = _pass(grid, pos, team, ws)
    for threshold in (1, 1 << 30, 1):
        monkeypatch.setattr(config, "PARALLEL_MIN_CELLS", threshold)
        assert_same_pass(_pass(grid, pos, team, ws), first)
    assert calls[1:] == ["fused_pass", "fused_pass_serial", "fused_pass"]


@pytest.mark.parametrize("family", ["gaussian", "quadratic"])
def test_range_edges_on_cell_centres_with_exact_ties(family):
    """Agents on cell centres of a grid of exactly representable centres (a quarter
    cell), ranges a whole number of cells: the range edge falls exactly on centres and
    on a row's ends, where a reference must reach every cell it is trusted with, and
    mirrored equal sensors tie on the mirror's cells."""
    rng = np.random.default_rng(11 if family == "gaussian" else 12)
    grid = gv.Grid([0.0, 0.0], [16.0, 24.0], (64, 96))
    centres = grid.axes
    for _ in range(6):
        n = 12
        pos = np.column_stack([rng.choice(centres[0], n), rng.choice(centres[1], n)])
        pos = np.unique(np.concatenate([pos, grid.lower + grid.upper - pos]), axis=0)
        team = []
        for _ in pos:
            radius = 0.25 * float(rng.integers(1, 40)) if rng.random() < 0.6 else None
            if family == "quadratic":
                team.append(gv.QuadraticSensor(radius=radius))
            else:
                alpha = 0.5 * float(rng.choice([1.0, 1.0 + 2.0**-52, 1.0 - 2.0**-53, 3.0]))
                team.append(
                    gv.GaussianSensor(float(rng.choice([0.5, 1 - 2.0**-53])), alpha, radius)
                )
        phi = rng.random(grid.shape)
        search = family == "gaussian"
        a = gv.voronoi_pass(grid, pos, team, phi, search=search, backend="numba")
        b = gv.voronoi_pass(grid, pos, team, phi, search=search, backend="numpy")
        assert_same_pass(a, b)


def _overlaps_seen(monkeypatch):
    """Record, for every numba pass, the pairs of arrays handed to the kernel that share
    memory where the kernel writes one of them (labels, values, searched density)."""
    seen = []
    kernel = _numba_backend._kernel()

    def check(fields, flags):
        phi, labels, value, phi_out, mask = fields
        read = {"phi": phi, "mask": mask}
        written = {"labels": labels, "value": value}
        if flags[2]:
            written["phi_out"] = phi_out
        for r, a in read.items():
            for w, b in written.items():
                if np.may_share_memory(a, b):
                    seen.append((r, w))

    class Proxy:
        def fused_pass(self, geom, team, fields, flags, *rest):
            check(fields, flags)
            return kernel.fused_pass(geom, team, fields, flags, *rest)

        def fused_pass_serial(self, geom, team, fields, flags, *rest):
            check(fields, flags)
            return kernel.fused_pass_serial(geom, team, fields, flags, *rest)

    monkeypatch.setattr(_numba_backend, "_kernel", lambda: Proxy())
    return seen


@pytest.mark.parametrize("serial", [True, False])
def test_a_density_that_is_the_workspace_values_is_read_as_it_was(monkeypatch, serial):
    """The values of one pass, the workspace's own buffer, as the density of the next
    pass with that workspace (what ``sim.phi = sim.current.partition.value`` does too):
    the pass reads the density as it was, as the numpy reference does, and hands the
    kernel no density that shares the values' memory. Before numba_pass copied such a
    density the search's objective came out 14.03 (15.28 before the row loops were
    compiled noalias) against the reference's 14.64."""
    monkeypatch.setattr(config, "PARALLEL_MIN_CELLS", 1 << 30 if serial else 1)
    seen = _overlaps_seen(monkeypatch)
    grid = gv.Grid.square(10.0, 64)
    dom = as_domain(grid)
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 10, (5, 2))
    team = Team([gv.GaussianSensor(0.8, 0.2) for _ in range(5)])
    ws = Workspace(grid)
    first = evaluate(
        dom, pos, team, grid.uniform(0.5), search=False, backend="numba", workspace=ws
    )
    density = first.partition.value
    assert np.shares_memory(density, ws.value)
    moved = np.clip(pos + 0.7, 0.0, 10.0)
    ref = evaluate(dom, moved, team, density.copy(), search=True, backend="numpy")
    got = evaluate(dom, moved, team, density, search=True, backend="numba", workspace=ws)
    assert np.array_equal(got.partition.labels, ref.partition.labels)
    np.testing.assert_allclose(got.phi, ref.phi, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(got.mass, ref.mass, rtol=1e-9)
    assert got.objective == pytest.approx(ref.objective, rel=1e-9)
    # Without a search the result's density is the one the pass read, not the values
    # that pass wrote over it.
    before = ws.value.copy()
    plain = evaluate(dom, pos, team, ws.value, search=False, backend="numba", workspace=ws)
    assert np.array_equal(plain.phi, before)
    assert seen == []


def test_a_simulation_given_its_own_values_as_density_hands_the_kernel_no_overlap(monkeypatch):
    seen = _overlaps_seen(monkeypatch)
    grid = gv.Grid.square(10.0, 48)
    rng = np.random.default_rng(1)
    pos = rng.uniform(1, 9, (4, 2))
    sim = gv.Simulation(grid, pos, [gv.GaussianSensor(0.8, 0.2)] * 4, grid.uniform(0.5))
    sim.phi = sim.current.partition.value
    sim.step()
    sim.step()
    assert seen == []


@settings(max_examples=300, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(2, 10),
    exponent=st.sampled_from([-160, -150, -100, -20, 0, 0, 20, 100]),
    offset=st.sampled_from([0.0, 1.0, 1e3, 1e8, 1e13]),
    family=st.sampled_from(["gaussian", "quadratic"]),
    ndim=st.sampled_from([2, 3]),
    on_cells=st.booleans(),
    mirrored=st.booleans(),
)
def test_box_dominance_holds_with_the_kernel_arithmetic_at_extreme_scales(
    seed, n, exponent, offset, family, ndim, on_cells, mirrored
):
    """Wherever _candidates drops an agent, some kept agent scores strictly higher at
    every cell of the box, each score computed as the kernel does (``a - b (base + d
    d)``, ``base`` the row's fixed axes, in that order): scales from subnormal squared
    distances to 1e200, coordinates far from the origin, agents on cell centres and
    mirrored about them, k near 1 and near 0."""

    rng = np.random.default_rng(seed)
    s = 10.0**exponent
    cells = [9, 9, 9]
    lo = (offset + rng.uniform(-5.0, 5.0, 3)) * s
    h = rng.uniform(0.05, 0.5, 3) * s
    axes = [lo[k] + (np.arange(cells[k]) + 0.5) * h[k] for k in range(3)]
    pos = np.empty((n, 3))
    for k in range(3):
        span = axes[k][-1] - axes[k][0]
        if on_cells:
            pos[:, k] = rng.choice(axes[k], n) + rng.integers(-2, 3, n) * span
        else:
            pos[:, k] = axes[k][0] + rng.uniform(-2.0, 3.0, n) * span
    if mirrored:
        for i in range(0, n - 1, 2):
            k = int(rng.integers(0, 3))
            c = rng.choice(axes[k])
            pos[i + 1] = pos[i]
            pos[i + 1, k] = 2 * c - pos[i, k]
    if ndim == 2:  # the kernel's padded axis
        axes[0] = np.zeros(1)
        pos[:, 0] = 0.0
    kind, pa, pb, r2max = _extreme_sensors(rng, n, s, family)
    box = np.array([axes[0][0], axes[0][-1], axes[1][0], axes[1][-1], axes[2][0], axes[2][-1]])
    idx = np.empty(n, dtype=np.int64)
    log_space = family == "gaussian"
    with np.errstate(all="ignore"):
        kept = idx[: _box_candidates()(n, box, pos, kind, pa, pb, r2max, log_space, idx)]
        qx, qy, qz = np.meshgrid(*axes, indexing="ij")
        ex = qx[None] - pos[:, 0, None, None, None]
        ey = qy[None] - pos[:, 1, None, None, None]
        d = qz[None] - pos[:, 2, None, None, None]
        r2 = (ex * ex + ey * ey) + d * d
        a, b = pa[:, None, None, None], pb[:, None, None, None]
        score = -r2 if family == "quadratic" else a - b * r2
        score = np.where(r2 <= r2max[:, None, None, None], score, -np.inf)
    best = score[kept].max(axis=0) if kept.size else np.full(score.shape[1:], -np.inf)
    for j in np.setdiff1d(np.arange(n), kept):
        beaten = (best > score[j]) | (score[j] == -np.inf)
        assert np.all(beaten), f"agent {j} dropped, yet not beaten at {np.argwhere(~beaten)[:3]}"


class _Holes(Domain):
    def __init__(self, grid, mask):
        self.grid = grid
        self._mask = mask

    @property
    def mask(self):
        return self._mask

    def contains(self, points):
        return np.ones(len(points), dtype=bool)

    def project(self, points):
        return np.asarray(points, dtype=float)


@pytest.mark.parametrize("seed", range(40))
def test_backends_agree_on_extreme_and_tied_teams(seed):
    """numba and numpy give identical labels on the red team's scenarios: tiny (1e-150
    cells) to huge (1e100) grids, far offsets, agents on centres, boundaries and box
    edges, mirrored equal sensors, k near 0 and 1, radii, masks with holes, up to a few
    hundred agents."""
    rng = np.random.default_rng(seed)
    ndim = 2 if seed % 2 else 3
    exp = int(rng.choice([-150, -20, 0, 20, 100] if ndim == 2 else [-90, 0, 90]))
    side = 10.0**exp * rng.uniform(1, 10, ndim)
    lower = rng.choice([0.0, 1.0, 1e8], ndim) * side
    shape = tuple(int(x) for x in rng.integers(20, 90 if ndim == 2 else 24, ndim))
    grid = gv.Grid(lower, lower + side, shape)
    n = int(rng.choice([6, 30, 300]))
    axes = grid.axes
    pos = np.column_stack([rng.choice(a, n) for a in axes])
    edge = rng.random((n, ndim)) < 0.2
    pos = np.where(edge, np.where(rng.random((n, ndim)) < 0.5, grid.lower, grid.upper), pos)
    for i in range(0, n - 1, 2):
        k = int(rng.integers(0, ndim))
        pos[i + 1] = pos[i]
        pos[i + 1, k] = np.clip(2 * rng.choice(axes[k]) - pos[i, k], grid.lower[k], grid.upper[k])
    pos = np.unique(pos, axis=0)
    m = len(pos)
    alpha = min(1.0 / float(side.max()) ** 2 * 10 ** rng.uniform(0, 3), 1e99)
    family = ["gaussian", "quadratic"][seed % 4 // 2]
    if family == "quadratic":
        team = [gv.QuadraticSensor(None if rng.random() < 0.7 else float(side.max()) / 4)] * m
    else:
        k = float(rng.choice([0.7, 1 - 1e-15, 1e-300]))
        team = [
            gv.GaussianSensor(k, alpha)
            if rng.random() < 0.8
            else gv.GaussianSensor(float(rng.uniform(0.1, 0.9)), alpha * 2.0)
            for _ in range(m)
        ]
    space = grid if seed % 3 else _Holes(grid, rng.random(grid.shape) < 0.8)
    with np.errstate(all="ignore"):
        a = gv.voronoi_pass(space, pos, team, grid.uniform(), backend="numba")
        b = gv.voronoi_pass(space, pos, team, grid.uniform(), backend="numpy")
    assert np.array_equal(a.partition.labels, b.partition.labels)


@pytest.mark.parametrize("serial", [True, False])
def test_arrays_changed_in_place_between_passes_are_read_as_they_are_now(monkeypatch, serial):
    """numba_pass keeps its views of the density and mask it read (_kept): a density
    and a mask changed in place between passes with one workspace,
    a search's result handed back as the next density, and the workspace's own values
    as a density (a copy, never kept) must each be read as they are at the pass."""
    monkeypatch.setattr(config, "PARALLEL_MIN_CELLS", 1 << 30 if serial else 1)
    seen = _overlaps_seen(monkeypatch)
    grid = gv.Grid.square(10.0, 96)
    dom = _Holes(grid, np.ones(grid.shape, dtype=bool))  # its mask changed in place below
    rng = np.random.default_rng(5)
    pos = rng.uniform(1, 9, (6, 2))
    team = Team([gv.GaussianSensor(0.8, float(a)) for a in rng.uniform(0.05, 0.6, 6)])
    ws = Workspace(grid)
    phi = rng.random(grid.shape)
    for step in range(6):
        phi *= rng.uniform(0.5, 1.5, grid.shape)  # in place: the same array every pass
        dom.mask[...] = rng.random(grid.shape) > 0.1 * step
        phi[~dom.mask] = 0.0
        for search in (False, True):
            ref = evaluate(dom, pos, team, phi.copy(), search=search, backend="numpy")
            got = evaluate(dom, pos, team, phi, search=search, backend="numba", workspace=ws)
            assert_same_pass(got, ref)
        # A search's result as the next density, twice: the workspace's two buffers.
        density = got.phi
        for _ in range(2):
            ref = evaluate(dom, pos, team, density.copy(), search=True, backend="numpy")
            got = evaluate(dom, pos, team, density, search=True, backend="numba", workspace=ws)
            assert_same_pass(got, ref)
            density = got.phi
        # The values the pass wrote, as a density: read as a copy of what they are now.
        values = got.partition.value
        ref = evaluate(dom, pos, team, values.copy(), search=False, backend="numpy")
        got = evaluate(dom, pos, team, values, search=False, backend="numba", workspace=ws)
        assert_same_pass(got, ref)
        pos = np.clip(pos + rng.normal(0, 0.3, pos.shape), 0, 10)
    assert seen == []


def test_a_workspace_keeps_views_of_a_few_arrays_only():
    """Of the caller's arrays, the last density and mask; of its own, its two density
    buffers, read and written: six views at most, however many arrays pass through."""
    grid = gv.Grid.square(10.0, 32)
    team = Team([gv.GaussianSensor(0.8, 0.3)] * 2)
    ws = Workspace(grid)
    pos = np.array([[2.0, 2.0], [7.0, 6.0]])
    dom = _Holes(grid, np.ones(grid.shape, dtype=bool))
    for _ in range(12):
        got = evaluate(dom, pos, team, grid.uniform(), search=True, backend="numba", workspace=ws)
        for _ in range(3):  # a search's result handed back: the workspace's own buffers
            got = evaluate(dom, pos, team, got.phi, search=True, backend="numba", workspace=ws)
    assert 0 < len(ws.prepared["numba"][2].kept) <= 6


@pytest.mark.parametrize("family", ["quadratic", "gaussian"])
@pytest.mark.parametrize("layout", ["ring", "line"])
def test_crowded_tiles_skip_the_pair_tests_alike(family, layout):
    """Agents on a ring or along one edge (common deployments) crowd tiles with more
    candidates than _row_dominance tests in pairs (_ROW_PAIRS_MAX): those tiles' rows
    keep the candidates of their bounds, and every pass still equals the reference's."""
    from gvsearch.core import _numba_kernel as kernel
    from gvsearch.core._sensors import KIND_GAUSSIAN, KIND_QUADRATIC

    grid = gv.Grid([-1.0, -1.0], [1.0, 1.0], (64, 64))
    n = 400
    if layout == "ring":
        t = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
        pos = np.unique(np.clip(np.column_stack([np.cos(t), np.sin(t)]), -1, 1), axis=0)
    else:
        pos = np.column_stack([np.linspace(-0.4, 0.4, n), np.full(n, -1.0)])
    n = len(pos)
    team = (
        [gv.QuadraticSensor()] * n if family == "quadratic" else [gv.GaussianSensor(0.8, 5.0)] * n
    )
    # The agents that may win a cell of the tile next to the first agent, as the kernel
    # narrows a tile: more than the pairs' cap, so that the test covers that path.
    ix, iy = (
        np.clip(np.searchsorted(ax, p) // 32 * 32, 0, 32) for ax, p in zip(grid.axes, pos[0])
    )
    box = np.array([0.0, 0.0, *grid.axes[0][[ix, ix + 31]], *grid.axes[1][[iy, iy + 31]]])
    pos3 = np.column_stack([np.zeros(n), pos])
    kind = np.full(n, KIND_QUADRATIC if family == "quadratic" else KIND_GAUSSIAN)
    pa, pb = np.full(n, np.log(0.8)), np.full(n, 5.0)
    idx = np.empty(n, dtype=np.int64)
    gaussian = family == "gaussian"
    crowd = _box_candidates()(n, box, pos3, kind, pa, pb, np.full(n, np.inf), gaussian, idx)
    assert crowd > kernel._ROW_PAIRS_MAX
    for search in (False, True) if gaussian else (False,):
        phi = np.random.default_rng(n).random(grid.shape)
        a = gv.voronoi_pass(grid, pos, team, phi, search=search, backend="numba")
        b = gv.voronoi_pass(grid, pos, team, phi, search=search, backend="numpy")
        assert_same_pass(a, b)
