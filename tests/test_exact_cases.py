"""Inputs that random tests never reach: exact ties, centres exactly at distance R,
single-cell tiles, agents on cell centres and tile corners, checkpoints mid-deploy.

Each test here was written to kill a plausible bug that the rest of the suite let pass
(docs/testing.md lists them).
"""

import numpy as np
import pytest

import gvsearch as gv
from test_kernels import assert_same_pass


def test_a_centre_exactly_at_distance_r_is_inside_the_range(backend):
    # Cell centres at 0.5, 1.5, ...: (1.5, 0.5) is exactly 1.0 from (0.5, 0.5).
    grid = gv.Grid.square(4.0, 4)
    part = gv.partition(
        grid, [[0.5, 0.5]], [gv.GaussianSensor(0.8, 0.3, radius=1.0)], backend=backend
    )
    assert part.labels[1, 0] == 0 and part.labels[0, 1] == 0
    assert part.labels[1, 1] == -1  # sqrt(2) > 1
    assert np.count_nonzero(part.labels == 0) == 3


@pytest.mark.parametrize("ndim", [2, 3])
@pytest.mark.parametrize("kind", ["gaussian", "quadratic"])
def test_exact_ties_go_to_the_lowest_index_on_every_backend(ndim, kind, backend):
    # Unit cells, centres at k + 0.5; identical sensors at x = 2 and x = 7 (and on a
    # centre in the other axes): the centres at x = 4.5 are exactly 2.5 from both, so
    # every one of them is an exact tie, bit for bit.
    grid = gv.Grid([0.0] * ndim, [9.0] * ndim, (9,) * ndim)
    a, b = [4.5] * ndim, [4.5] * ndim
    a[0], b[0] = 2.0, 7.0
    sensor = gv.GaussianSensor(0.7, 0.25) if kind == "gaussian" else gv.QuadraticSensor()
    for pos in (np.array([a, b]), np.array([b, a])):
        lab = gv.partition(grid, pos, [sensor] * 2, backend=backend).labels
        assert np.all(lab[4] == 0)  # the tie plane: lowest index, whichever side it is
        near_first = 0 if pos[0, 0] < 4.5 else 1
        assert np.all(lab[:4] == near_first) and np.all(lab[5:] == 1 - near_first)


def test_ties_on_cell_centres_and_tile_corners():
    # Agents on cell centres and on the corners of the kernel's 16 x 16 tiles, with
    # equal sensors: many exact ties between neighbours, and cells at distance 0.
    grid = gv.Grid.square(64.0, 64)  # unit cells, centres at k + 0.5
    pos = np.array([[16.0, 16.0], [32.0, 16.0], [16.5, 40.5], [48.5, 48.5], [32.0, 48.0]])
    team = [gv.GaussianSensor(0.6, 0.01, radius=r) for r in (None, 20.0, None, 8.0, 16.0)]
    phi = np.random.default_rng(0).random(grid.shape)
    for search in (False, True):
        a = gv.voronoi_pass(grid, pos, team, phi, search=search, backend="numba")
        b = gv.voronoi_pass(grid, pos, team, phi, search=search, backend="numpy")
        assert_same_pass(a, b)


@pytest.mark.parametrize("shape", [(1, 1), (1, 17), (17, 1), (3, 5)])
def test_grids_smaller_than_a_tile(shape, rng):
    grid = gv.Grid([0.0, 0.0], [1.0 * shape[0], 1.0 * shape[1]], shape)
    pos = grid.lower + rng.random((3, 2)) * (grid.upper - grid.lower)
    team = [
        gv.GaussianSensor(0.8, 0.5),
        gv.GaussianSensor(0.6, 0.1, radius=0.7),
        gv.QuadraticSensor(),
    ]
    phi = rng.random(grid.shape)
    assert_same_pass(
        gv.voronoi_pass(grid, pos, team, phi, backend="numba"),
        gv.voronoi_pass(grid, pos, team, phi, backend="numpy"),
    )


def test_pruning_keeps_a_candidate_whose_bound_equals_the_best(backend):
    # Two identical sensors equidistant from a whole tile's worth of cells: each one's
    # upper bound equals the other's lower bound somewhere, so a strict comparison in
    # the pruning would drop the lower index and change labels.
    grid = gv.Grid.square(32.0, 32)
    pos = np.array([[16.0, 0.5], [16.0, 31.5]])
    team = [gv.GaussianSensor(0.5, 0.05)] * 2
    lab = gv.partition(grid, pos, team, backend=backend).labels
    ref = gv.partition(grid, pos, team, backend="numpy").labels
    assert np.array_equal(lab, ref)
    assert np.all(lab[:, :16] == 0) and np.all(lab[:, 16:] == 1)


def test_resume_mid_deploy_keeps_the_search_rhythm(tmp_path):
    grid = gv.Grid.square(10.0, 30)
    team = [gv.GaussianSensor(0.8, a) for a in (0.6, 0.08)]
    opts = gv.SimulationOptions(
        strategy="hsds", tolerance=1e-12, max_deploy_steps=5, max_time=22, target=0.0
    )
    args = (grid, [[1.0, 1.0], [1.5, 1.0]], team, grid.uniform())
    whole = gv.Simulation(*args, options=opts).run()
    first = gv.Simulation(*args, options=opts)
    for _ in range(7):
        first.step()
    first.save_checkpoint(tmp_path / "s.npz")
    second = gv.Simulation(*args, options=opts)
    second.restore(tmp_path / "s.npz")
    resumed = second.run()
    np.testing.assert_array_equal(np.flatnonzero(resumed.searched), [5, 10, 15, 20])
    np.testing.assert_array_equal(resumed.searched, whole.searched)
    np.testing.assert_array_equal(resumed.positions, whole.positions)
