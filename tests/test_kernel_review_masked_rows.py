"""Review of the three-candidate row loop (cab49aa) and of masked tiles wholly inside
taking the unmasked paths (6ed30d4): the numba kernel against the numpy reference."""

import itertools

import numpy as np
import pytest

import gvsearch as gv
from conftest import random_team
from gvsearch.core import config
from test_kernel_masks import CellMask, _with_holes
from test_kernels import assert_same_pass


def _both(domain, pos, team, phi, search=False):
    a = gv.voronoi_pass(domain, pos, team, phi, search=search, backend="numba")
    b = gv.voronoi_pass(domain, pos, team, phi, search=search, backend="numpy")
    assert_same_pass(a, b)
    return a


def _equal_sensors(kind, scale, radii, alpha=0.2):
    # Three equal sensors of one kind: scores tie exactly at equal distances. The
    # Gaussian ones rank in log space, so their rows of three take the loop of three
    # split candidates (where the pass does not search).
    if kind == "quadratic":
        return [gv.QuadraticSensor(radius=r) for r in radii]
    return [gv.GaussianSensor(0.8, alpha / scale**2, radius=r) for r in radii]


@pytest.mark.parametrize("kind", ["quadratic", "gaussian"])
@pytest.mark.parametrize("scale", [1.0, 2.0**-60, 2.0**60])
def test_three_candidates_tie_at_a_cell_centre(scale, kind):
    """Cell (8, 8) is 5 from all three agents; on its row the agent at (13.5, 8.5) wins
    no cell strictly, only the ties at (8, 8): wherever its index is lowest, the cell
    is its own. Every row has three candidates or fewer (the loops of three)."""
    grid = gv.Grid([0.0, 0.0], [16.0 * scale] * 2, (16, 16))
    c = np.array([8.5, 8.5])
    phi = np.random.default_rng(0).random(grid.shape)
    for perm in itertools.permutations([c + [5, 0], c + [3, 4], c + [0, -5]]):
        pos = np.array(perm) * scale
        a = _both(grid, pos, _equal_sensors(kind, scale, [None] * 3), phi)
        assert a.partition.labels[8, 8] == 0


@pytest.mark.parametrize("kind", ["quadratic", "gaussian"])
def test_three_candidates_on_lattice_points(kind):
    """Agents on cell centres, on cell corners, on a circle of radius 5 around a cell
    centre or in line with it: exact ties along rows and bisectors; ranges that leave
    cells unreached; scales from 1e-140 (Gaussian sensors: 1e-45) to 1e100; with and
    without a mask."""
    rng = np.random.default_rng(11)
    circle = np.array([[3, 4], [5, 0], [0, -5], [-4, 3], [-3, -4], [4, -3]])
    for _ in range(150):
        # A Gaussian sensor's alpha (about 1 / scale^2 here) is at most 1e100.
        tiny = 1e-140 if kind == "quadratic" else 1e-45
        scale = float(rng.choice([1.0, 2.0**-40, 2.0**40, tiny, 1e100, 3.7e-7]))
        nx, ny = int(rng.integers(1, 40)), int(rng.integers(1, 70))
        grid = gv.Grid([0.0, 0.0], [nx * scale, ny * scale], (nx, ny))
        c = np.array([rng.integers(0, nx), rng.integers(0, ny)]) + 0.5
        layout = rng.integers(0, 4)
        if layout == 0:
            p = c + circle[rng.choice(len(circle), 3, replace=False)]
        elif layout == 1:
            p = np.stack([rng.integers(0, nx, 3), rng.integers(0, ny, 3)], 1) + 0.5
        elif layout == 2:
            p = np.stack([rng.integers(0, 2 * nx, 3), rng.integers(0, 2 * ny, 3)], 1) / 2.0
        else:
            step = [0, rng.integers(1, 6)] if rng.random() < 0.5 else [rng.integers(1, 6), 0]
            p = np.array([c - step, c, c + step])
        p = np.clip(p, 0, [nx, ny]) * scale
        if len(np.unique(p, axis=0)) < 3:
            continue
        radii = [None] * 3
        if rng.random() < 0.5:
            radii = [None if rng.random() < 0.3 else float(rng.choice([0.5, 1, 2.5, 5, 7])) * scale
                     for _ in range(3)]  # fmt: skip
        alpha = float(rng.choice([0.02, 0.2, 2.0]))
        team = _equal_sensors(kind, scale, radii, alpha)
        domain = grid
        if rng.random() < 0.3:
            mask = (
                _with_holes(grid, rng, 2) if rng.random() < 0.5 else rng.random(grid.shape) < 0.8
            )
            mask[CellMask(grid, mask)._cell(p)] = True
            domain = CellMask(grid, mask)
        with np.errstate(over="ignore", under="ignore"):
            _both(domain, p, team, rng.random(grid.shape))


def _review_mask(grid, rng):
    """Holes, single cells or whole lines of cells (cutting rows) out, a box out, or
    random cells: tiles wholly inside, straddling and wholly outside."""
    shape = grid.shape
    m = np.ones(shape, bool)
    k = rng.integers(0, 5)
    if k == 0:
        return _with_holes(grid, rng, int(rng.integers(1, 5)))
    if k == 1:
        m.flat[rng.choice(m.size, int(rng.integers(1, 8)), replace=False)] = False
    elif k == 2:
        for axis in (int(rng.integers(0, len(shape))), len(shape) - 1):
            idx = [slice(None)] * len(shape)
            idx[axis] = int(rng.integers(0, shape[axis]))
            m[tuple(idx)] = False
    elif k == 3:
        m[tuple(slice(int(rng.integers(0, s // 2 + 1)), int(rng.integers(s // 2, s + 1)))
                for s in shape)] = False  # fmt: skip
    else:
        m = rng.random(shape) < rng.uniform(0.5, 0.99)
    return m


@pytest.mark.parametrize(
    "tile2, block2, tile3, block3, dense_row, dense_candidates",
    [
        ((32, 32), (4, 4), (8, 8, 16), (4, 4, 4), 16, 100),
        ((4, 8), (1, 1), (2, 3, 4), (1, 1, 1), 3, 0),
        ((1, 5), (2, 3), (1, 1, 5), (2, 1, 3), 7, 2),
        ((3, 1), (5, 1), (4, 4, 1), (4, 4, 4), 1, 5),
        ((8, 16), (4, 4), (8, 8, 16), (1, 1, 1), 100, 100),
    ],
)
def test_masked_tiles_inside_take_the_unmasked_paths_alike(
    tile2, block2, tile3, block3, dense_row, dense_candidates, monkeypatch
):
    """Segments of one candidate that grow from tiles wholly inside into tiles that
    straddle the mask's edge and back (their test kept), with the tile, block and dense
    sizes changed: one to 40 agents, quadratic or Gaussian, ranges, search."""
    monkeypatch.setattr(config, "TILE_2D", tile2)
    monkeypatch.setattr(config, "BLOCK_2D", block2)
    monkeypatch.setattr(config, "TILE_3D", tile3)
    monkeypatch.setattr(config, "BLOCK_3D", block3)
    monkeypatch.setattr(config, "DENSE_ROW", dense_row)
    monkeypatch.setattr(config, "DENSE_CANDIDATES", dense_candidates)
    rng = np.random.default_rng([*tile2, *tile3, dense_row, dense_candidates])
    for _ in range(40):
        if rng.random() < 0.6:
            grid = gv.Grid([-3.0, 1.0], [7.0, 6.5], tuple(int(s) for s in rng.integers(5, 130, 2)))
        else:
            grid = gv.Grid(
                [0.0, 0.0, -1.0], [6.0, 5.0, 4.0], tuple(int(s) for s in rng.integers(3, 26, 3))
            )
        mask = _review_mask(grid, rng)
        if mask.sum() < 20:
            continue
        domain = CellMask(grid, mask)
        search = rng.random() < 0.4
        n = min(int(rng.choice([1, 2, 3, 3, 4, 6, 12, 40])), int(mask.sum()))
        pos = domain.free_points(rng, n)
        if not search and rng.random() < 0.5:
            radii = [None if rng.random() < 0.5 else float(rng.uniform(0.5, 4)) for _ in range(n)]
            team = [gv.QuadraticSensor(radius=r) for r in radii]
        else:
            team = random_team(rng, n, radius=rng.random() < 0.5, quadratic=not search)
        a = _both(domain, pos, team, rng.random(grid.shape), search)
        assert np.array_equal(a.partition.labels == -2, ~mask)


def test_a_mask_of_bytes_other_than_one():
    """A bool mask whose True bytes are not 1 (a 0/255 image read as bool): numpy's
    boolean indexing takes any nonzero byte as True, and so must the kernel. Its count
    of a tile's cells inside (_count_inside) sums the bytes, so tiles with cells
    outside count as wholly inside, whose rows 6ed30d4 sends down the unmasked paths."""
    rng = np.random.default_rng(0)
    grid = gv.Grid([0.0, 0.0], [64.0, 64.0], (64, 64))
    image = np.where(rng.random(grid.shape) < 0.9, 255, 0).astype(np.uint8)
    mask = image.view(bool)
    domain = CellMask(grid, mask)
    pos = domain.free_points(rng, 5)
    phi = domain.restrict("phi", rng.random(grid.shape))
    a = _both(domain, pos, [gv.QuadraticSensor() for _ in range(5)], phi)
    assert np.array_equal(a.partition.labels == -2, ~mask)
