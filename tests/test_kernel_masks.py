"""The numba kernel against the numpy reference on domains with a cell mask."""

import numpy as np
import pytest

import gvsearch as gv
from conftest import random_team
from gvsearch.core import config
from test_kernels import assert_same_pass


class CellMask(gv.Domain):
    """A domain made of the grid cells a boolean mask keeps (free points: their cells)."""

    def __init__(self, grid, mask):
        self.grid = grid
        self._mask = np.asarray(mask, dtype=bool)

    @property
    def mask(self):
        return self._mask

    def _cell(self, points):
        p = np.atleast_2d(np.asarray(points, dtype=float))
        frac = (p - self.grid.lower) / (self.grid.upper - self.grid.lower)
        shape = np.array(self.grid.shape)
        return tuple(np.clip((frac * shape).astype(int), 0, shape - 1).T)

    def contains(self, points):
        return self.grid.contains(points) & self._mask[self._cell(points)]

    def project(self, points):
        raise NotImplementedError("the kernel tests never move agents")

    def free_points(self, rng, n):
        """n distinct cell centres of the mask."""
        cells = np.flatnonzero(self._mask)
        pick = rng.choice(cells, size=n, replace=False)
        idx = np.unravel_index(pick, self.grid.shape)
        return np.stack([ax[i] for ax, i in zip(self.grid.axes, idx)], axis=1)


def _with_holes(grid, rng, n_holes):
    """A disc-like area with round holes: inside, outside and straddling tiles."""
    c = grid.centers()
    mid = (grid.lower + grid.upper) / 2
    half = (grid.upper - grid.lower) / 2
    r2 = sum(((ck - m) / h) ** 2 for ck, m, h in zip(c, mid, half))
    mask = r2 <= 0.9
    for _ in range(n_holes):
        centre = grid.lower + rng.random(grid.ndim) * (grid.upper - grid.lower)
        radius = rng.uniform(0.05, 0.2) * float(np.min(grid.upper - grid.lower))
        mask &= sum((ck - x) ** 2 for ck, x in zip(c, centre)) > radius**2
    return mask


def _grid(ndim):
    if ndim == 2:
        return gv.Grid([-3.0, 1.0], [7.0, 6.5], (150, 97))
    return gv.Grid([0.0, 0.0, -1.0], [6.0, 5.0, 4.0], (29, 23, 21))


@pytest.mark.parametrize("ndim", [2, 3])
@pytest.mark.parametrize("kind", ["random", "holes"])
@pytest.mark.parametrize("search", [False, True], ids=["deploy", "search"])
@pytest.mark.parametrize("radius", [False, True], ids=["unlimited", "radius"])
def test_masked_backends_agree(ndim, kind, search, radius):
    rng = np.random.default_rng([ndim, kind == "holes", search, radius])
    grid = _grid(ndim)
    for trial in range(3):
        if kind == "random":
            mask = rng.random(grid.shape) < rng.uniform(0.2, 0.9)
        else:
            mask = _with_holes(grid, rng, n_holes=1 + trial)
        domain = CellMask(grid, mask)
        n = int(rng.integers(1, 15))
        pos = domain.free_points(rng, n)
        team = random_team(rng, n, radius=radius, quadratic=not search)
        phi = rng.random(grid.shape)
        a = gv.voronoi_pass(domain, pos, team, phi, search=search, backend="numba")
        b = gv.voronoi_pass(domain, pos, team, phi, search=search, backend="numpy")
        assert_same_pass(a, b)
        labels = a.partition.labels
        assert np.all((labels == -2) == ~mask)
        assert np.all(a.partition.value[~mask] == 0.0)
        if search:
            assert np.all(a.phi[~mask] == 0.0)


def test_a_row_spans_no_tile_outside_the_mask():
    # Rows of 96 cells, three tiles of 32: the middle third is outside, so each row's
    # segments in the first and last tile, with the one agent as their candidate, stay two.
    grid = gv.Grid([0.0, 0.0], [4.0, 6.0], (40, 96))
    mask = np.ones(grid.shape, dtype=bool)
    mask[:, 32:64] = False
    domain = CellMask(grid, mask)
    pos = np.array([[2.0, 1.0]])
    phi = domain.restrict("phi", np.random.default_rng(6).random(grid.shape))
    for team in ([gv.GaussianSensor(0.9, 0.5)], [gv.QuadraticSensor()]):
        a = gv.voronoi_pass(domain, pos, team, phi, backend="numba")
        b = gv.voronoi_pass(domain, pos, team, phi, backend="numpy")
        assert_same_pass(a, b)


def test_masked_partition_without_density_agrees():
    rng = np.random.default_rng(3)
    grid = _grid(2)
    domain = CellMask(grid, _with_holes(grid, rng, n_holes=3))
    pos = domain.free_points(rng, 6)
    team = random_team(rng, 6, radius=True)
    a = gv.partition(domain, pos, team, backend="numba")
    b = gv.partition(domain, pos, team, backend="numpy")
    assert np.array_equal(a.labels, b.labels)
    np.testing.assert_allclose(a.value, b.value, rtol=1e-12, atol=0)


def test_mask_of_ones_changes_nothing():
    rng = np.random.default_rng(4)
    grid = _grid(2)
    pos = CellMask(grid, np.ones(grid.shape, bool)).free_points(rng, 8)
    team = random_team(rng, 8)
    phi = rng.random(grid.shape)
    full = CellMask(grid, np.ones(grid.shape, bool))
    a = gv.voronoi_pass(full, pos, team, phi, search=True)
    b = gv.voronoi_pass(grid, pos, team, phi, search=True)
    assert np.array_equal(a.partition.labels, b.partition.labels)
    np.testing.assert_array_equal(a.phi, b.phi)
    np.testing.assert_array_equal(a.centroids, b.centroids)


@pytest.mark.parametrize("ndim", [2, 3])
def test_threaded_and_serial_kernels_agree(ndim, monkeypatch):
    # Small grids run on the calling thread; force each driver in turn.
    rng = np.random.default_rng(5 + ndim)
    grid = _grid(ndim)
    domain = CellMask(grid, _with_holes(grid, rng, n_holes=2))
    pos = domain.free_points(rng, 12)
    team = random_team(rng, 12, radius=True)
    phi = rng.random(grid.shape)
    runs = []
    for threshold in (0, grid.n_cells + 1):
        monkeypatch.setattr(config, "PARALLEL_MIN_CELLS", threshold)
        runs.append(gv.voronoi_pass(domain, pos, team, phi, search=True, backend="numba"))
    a, b = runs
    assert np.array_equal(a.partition.labels, b.partition.labels)
    np.testing.assert_array_equal(a.phi, b.phi)
    np.testing.assert_allclose(a.centroids, b.centroids, rtol=1e-12)


@pytest.mark.parametrize("ndim", [2, 3])
@pytest.mark.parametrize("dense", [(16, 0), (5, 0), (7, 3), (16, 16)])
def test_blocks_of_many_candidates_with_shorter_rows_agree(ndim, dense, monkeypatch):
    """A block with more than config.DENSE_CANDIDATES candidates has tiles of
    config.DENSE_ROW cells along the rows: every block (0), blocks of a few (3) or of
    many (16), with row lengths that do not divide the block (5, 7), masked or not,
    searching or not."""
    monkeypatch.setattr(config, "DENSE_ROW", dense[0])
    monkeypatch.setattr(config, "DENSE_CANDIDATES", dense[1])
    rng = np.random.default_rng([ndim, *dense])
    grid = _grid(ndim)
    for trial in range(4):
        mask = _with_holes(grid, rng, n_holes=2) if trial % 2 else np.ones(grid.shape, bool)
        domain = CellMask(grid, mask)
        n = int(rng.integers(40, 90))
        pos = domain.free_points(rng, n)
        search = trial >= 2
        team = random_team(rng, n, radius=trial == 1, quadratic=not search)
        phi = rng.random(grid.shape)
        a = gv.voronoi_pass(domain, pos, team, phi, search=search, backend="numba")
        b = gv.voronoi_pass(domain, pos, team, phi, search=search, backend="numpy")
        assert_same_pass(a, b)
