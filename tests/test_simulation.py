"""The simulation's seams: options, strategy objects, outside velocities, owned results."""

import warnings

import numpy as np
import pytest

import gvsearch as gv
from gvsearch.core._backends import BackendWarning

TEAM = [gv.GaussianSensor(0.8, a) for a in (0.6, 0.08, 0.05)]
START = np.array([[1.0, 1.0], [1.5, 1.0], [1.0, 1.5]])


def _sim(backend="numba", **options):
    grid = gv.Grid.square(10.0, 40)
    opts = gv.SimulationOptions(backend=backend, target=0.0, max_time=20, **options)
    return gv.Simulation(grid, START, TEAM, grid.uniform(), options=opts)


def test_a_result_never_changes_after_later_steps(backend):
    sim = _sim(backend)
    for _ in range(3):
        sim.step()
    res = sim.result()
    phi, labels = res.phi.copy(), res.labels.copy()
    snaps = res.phi_snapshots.copy()
    for _ in range(5):
        sim.step()
    np.testing.assert_array_equal(res.phi, phi)
    np.testing.assert_array_equal(res.labels, labels)
    np.testing.assert_array_equal(res.phi_snapshots, snaps)
    assert not np.array_equal(sim.result().phi, phi)


def test_outside_velocities_drive_the_team_and_searches_go_on():
    sim = _sim(control=gv.Saturated(0.5, max_speed=0.25))
    u = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, -3.0]])
    sim.step(velocities=u)
    # Scaled down to the speed limit, clipped to the box, searched on arrival (HCDS).
    np.testing.assert_allclose(sim.positions, [[1.25, 1.0], [1.5, 1.0], [1.0, 1.25]])
    assert sim.records["searched"][-1]
    with pytest.raises(ValueError, match=r"velocities must have shape \(3, 2\)"):
        sim.step(velocities=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="velocities must be finite"):
        sim.step(velocities=np.full((3, 2), np.nan))


def test_outside_velocities_under_hsds_search_only_when_converged():
    sim = _sim(strategy="hsds", tolerance=1e-12)
    for _ in range(4):
        sim.step(velocities=np.full((3, 2), 0.1))
    assert not any(sim.records["searched"])


def test_options_round_trip_and_name_bad_values():
    opts = gv.SimulationOptions(
        strategy=gv.HSDS(),
        control=gv.ConstantSpeed([0.3, 0.2], slow_radius=0.5),
        dt=0.5,
        max_deploy_steps=3,
        save_phi="all",
        backend="numpy",
    )
    again = gv.SimulationOptions.from_dict(opts.to_dict())
    assert again == opts and again.n_steps_max == 1000
    with pytest.raises(ValueError, match="backend must be 'numba' or 'numpy', got 'cuda'"):
        gv.SimulationOptions(backend="cuda")
    with pytest.raises(ValueError, match="max_deploy_steps must be a positive integer"):
        gv.SimulationOptions(max_deploy_steps=2.5)
    with pytest.raises(ValueError, match="control must be a ControlLaw"):
        gv.SimulationOptions(control="fast")


def test_result_settings_give_the_options_back():
    res = _sim(strategy="hsds", max_deploy_steps=4).run()
    opts = gv.SimulationOptions.from_dict(res.settings)
    assert opts.strategy == gv.HSDS() and opts.max_deploy_steps == 4 and res.strategy == "hsds"


def test_a_custom_strategy_plugs_in():
    class StandStill(gv.HCDS):
        name = "stand_still"

        def velocities(self, sim, state):
            return np.zeros_like(sim.positions)

    res = _sim(strategy=StandStill()).run()
    assert np.all(res.positions == START) and res.n_searches == res.n_steps == 20


def test_the_old_argument_order_is_named():
    grid = gv.Grid.square(10.0, 20)
    with pytest.raises(TypeError, match=r"\(space, positions, sensors, phi0\)"):
        gv.simulate(grid, TEAM, START, grid.uniform())


def test_falling_back_to_numpy_warns_once():
    grid = gv.Grid.square(10.0, 20)
    s = gv.CustomSensor(lambda r2: 0.9 / (1 + r2), lambda r2: -0.9 / (1 + r2) ** 2)
    with pytest.warns(BackendWarning, match="numba kernel does not know"):
        gv.partition(grid, [[1.0, 1.0]], [s])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gv.partition(grid, [[1.0, 1.0]], [s])
    gv.partition(grid, [[1.0, 1.0]], [s], backend="numpy")


class _Disk(gv.Domain):
    """A disk of radius 4 around (5, 5) in a 10 x 10 box: cells outside it are masked."""

    def __init__(self, grid):
        self.grid = grid
        x, y = grid.centers()
        self._mask = (x - 5) ** 2 + (y - 5) ** 2 <= 16

    @property
    def mask(self):
        return self._mask

    def contains(self, points):
        p = np.asarray(points)
        return ((p - 5) ** 2).sum(axis=-1) <= 16

    def project(self, points):
        p = np.asarray(points, dtype=float)
        d = p - 5
        r = np.linalg.norm(d, axis=-1, keepdims=True)
        # Just inside the circle: the rounding of 4 / r must not leave a point outside.
        return np.where(r > 4, 5 + d * ((4 - 1e-9) / np.where(r > 0, r, 1)), p)


def test_a_masked_domain_goes_through_the_pass_and_the_simulation(backend):
    grid = gv.Grid.square(10.0, 50)
    disk = _Disk(grid)
    pos = [[5.0, 5.0], [6.0, 4.0], [4.0, 6.5]]
    part = gv.partition(disk, pos, TEAM, backend=backend)
    assert np.all(part.labels[~disk.mask] == -2) and np.all(part.labels[disk.mask] >= 0)
    mass, _ = gv.centroids(disk, pos, TEAM, grid.uniform(), backend=backend)
    inside_only = np.where(disk.mask, 1.0, 0.0)
    mass2, _ = gv.centroids(grid, pos, TEAM, inside_only, backend=backend)
    np.testing.assert_allclose(mass, mass2, rtol=1e-12)
    with pytest.raises(ValueError, match=r"positions\[0\] = \[9.5, 9.5\] is not a free point"):
        gv.partition(disk, [[9.5, 9.5]], TEAM[:1])
    res = gv.simulate(
        disk, pos, TEAM, grid.uniform(), control=gv.Proportional(3.0), max_time=10, target=0.0
    )
    assert disk.contains(res.positions.reshape(-1, 2)).all()
    assert np.all(res.phi[~disk.mask] == 0)
    # The mean is over the disk's cells only.
    np.testing.assert_allclose(res.mean_uncertainty[0], 1.0)
    np.testing.assert_allclose(res.mean_uncertainty[-1], res.phi[disk.mask].mean(), rtol=1e-12)
