"""Adversarial cases for the numba kernel's row narrowing and its cached geometry.

Each test compares the numba backend with the numpy reference (or the narrowing's
dominance test with the kernel's own arithmetic) where an exactness argument is thin:
scores in the subnormal range, sensors one ulp apart, ties on cell centres, and one
workspace reused across grids and tunables.
"""

import numpy as np
import pytest

import gvsearch as gv
from gvsearch.core import config
from gvsearch.core._partition import evaluate
from gvsearch.core._team import Team, Workspace
from gvsearch.space._domain import as_domain
from test_kernels import assert_same_pass

# A grid whose rows (the last axis) are 1e-162 a cell: squared distances along a row,
# the scores -r^2 of quadratic sensors, are subnormal numbers (below 2.2e-308), whose
# rounding is absolute (half of 2^-1074), not relative. The other axis keeps the cell
# volume (1e-307) a normal number, as Grid asks.
_TINY_ROW = gv.Grid([0.0, 0.0], [1e-145, 64e-162], (1, 64))


def test_dominance_in_the_subnormal_range_is_checked_with_the_kernel_arithmetic():
    """_dominated's margin, 1e-12 of the terms' size, underflows to zero when every term
    is subnormal: the ends of the row then decide alone, while the rounding of d * d
    (not relative there) ties or reverses the two scores inside the row."""
    from gvsearch.core._numba_kernel import _dominated

    cj, ck = 3.4286023972380887e-161, 3.4208387917383148e-161
    z = _TINY_ROW.axes[1][:32]  # the cells of the row's first tile
    lo, hi = float(z[0]), float(z[-1])
    sj = 0.0 - 1.0 * (0.0 + (z - cj) * (z - cj))
    sk = 0.0 - 1.0 * (0.0 + (z - ck) * (z - ck))
    if _dominated(0.0, 1.0, 0.0, cj, 0.0, 1.0, 0.0, ck, lo, hi):
        assert np.all(sj < sk), f"j drops out yet reaches k at cells {np.flatnonzero(sj >= sk)}"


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
