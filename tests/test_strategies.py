"""HSDS and HCDS (Sections VI, VII, X) and the convergence Theorems 5 and 6."""

import numpy as np
import pytest

import gvsearch as gv
from conftest import bump

PAPER_ALPHAS = (0.6, 0.08, 0.05, 0.2)
CORNER = np.array([[1.0, 1.0], [1.5, 1.0], [1.0, 1.5], [1.5, 1.5]])


def _case1(n=100):
    return gv.Grid.square(10.0, n), [gv.GaussianSensor(0.8, a) for a in PAPER_ALPHAS]


@pytest.mark.parametrize("strategy", ["hsds", "hcds"])
def test_uncertainty_decays_at_least_geometrically(strategy, backend):
    """Theorems 5-6: phi_n <= phi_0 l_1 ... l_n with every factor l_s < 1.

    The paper's l = 1 - min k exp(-max alpha D(Q)^2) is 1.0 in floating point on this
    grid, so the test takes each search's factor from the positions actually reached:
    l_s = max over q of (1 - max_i k_i exp(-alpha_i |p_i - q|^2)).
    """
    grid = gv.Grid.square(10.0, 80)
    team = [gv.GaussianSensor(k, a) for k, a in zip((0.8, 0.5, 0.9, 0.6), PAPER_ALPHAS)]
    phi0 = bump(grid, (4.0, 6.0))
    res = gv.simulate(
        grid,
        CORNER,
        team,
        phi0,
        strategy=strategy,
        target=1e-3,
        tolerance=0.1,
        max_time=2000,
        backend=backend,
    )
    assert res.mean_uncertainty[-1] <= 1e-3
    assert res.time_to_target == res.time[-1]
    ks = np.array([s.k for s in team])
    alphas = np.array([s.alpha for s in team])
    pts = grid.points()
    log_l = 0.0
    for t in np.flatnonzero(res.searched):
        d2 = ((pts[:, None, :] - res.positions[t][None]) ** 2).sum(axis=2)
        f_best = (ks * np.exp(-alphas * d2)).max(axis=1)
        log_l += np.log1p(-f_best.min())
    assert np.exp(log_l) < 0.75  # a bound that can fail: well below the trivial phi_0
    assert np.all(res.phi <= phi0 * np.exp(log_l) * (1 + 1e-9))
    # Every search strictly lowers the mean uncertainty; moves alone never change it.
    dm = np.diff(res.mean_uncertainty)
    assert np.all(dm[res.searched[1:]] < 0)
    assert np.all(dm[~res.searched[1:]] == 0)


def test_hcds_is_faster_in_time_and_hsds_uses_fewer_searches(backend):
    """Section X on the paper's Case 1 sensors."""
    grid, team = _case1()
    kw = {
        "control": gv.Proportional(0.5),
        "target": 0.05,
        "max_time": 500,
        "tolerance": 0.1,
        "backend": backend,
    }
    hsds = gv.simulate(grid, CORNER, team, grid.uniform(), strategy="hsds", **kw)
    hcds = gv.simulate(grid, CORNER, team, grid.uniform(), strategy="hcds", **kw)
    assert hsds.time_to_target is not None and hcds.time_to_target is not None
    assert hcds.time_to_target < hsds.time_to_target
    assert hsds.searches_to_target < hcds.searches_to_target
    assert hcds.path_length.sum() < hsds.path_length.sum()


def test_hcds_searches_every_step_and_hsds_only_when_deployed():
    grid, team = _case1(60)
    hcds = gv.simulate(grid, CORNER, team, grid.uniform(), strategy="hcds", target=0.2)
    assert not hcds.searched[0] and hcds.searched[1:].all()
    np.testing.assert_allclose(np.diff(hcds.time), 1.0)
    hsds = gv.simulate(
        grid, CORNER, team, grid.uniform(), strategy="hsds", target=0.2, tolerance=0.05
    )
    for t in np.flatnonzero(hsds.searched):
        # The search came at an instant where all agents sat at their centroids.
        phi_before = hsds.phi_snapshots[list(hsds.snapshot_time).index(hsds.time[t]) - 1]
        _, c = gv.centroids(grid, hsds.positions[t], team, phi_before.astype(float))
        assert np.all(np.linalg.norm(hsds.positions[t] - c, axis=1) <= 0.05 + 1e-6)


def test_max_deploy_steps_forces_a_search():
    grid, team = _case1(50)
    res = gv.simulate(
        grid,
        CORNER,
        team,
        grid.uniform(),
        strategy="hsds",
        tolerance=1e-9,
        max_deploy_steps=5,
        max_time=30,
        target=0.0,
    )
    np.testing.assert_array_equal(np.flatnonzero(res.searched), [5, 10, 15, 20, 25, 30])


def test_stops_at_max_time_and_counts_time_in_dt():
    grid, team = _case1(40)
    res = gv.simulate(
        grid,
        CORNER,
        team,
        grid.uniform(),
        strategy="hcds",
        dt=0.5,
        max_time=3.0,
        target=0.0,
        control=gv.Proportional(1.0),
    )
    np.testing.assert_allclose(res.time, np.arange(7) * 0.5)
    assert res.time_to_target is None and res.searches_to_target is None


def test_zero_uncertainty_stops_at_once():
    grid, team = _case1(30)
    res = gv.simulate(grid, CORNER, team, np.zeros(grid.shape))
    assert res.n_steps == 0 and res.n_searches == 0
    assert res.time_to_target == 0.0 and np.isfinite(res.centroids).all()


@pytest.mark.parametrize("strategy", ["hsds", "hcds"])
def test_range_limited_sensors_search_only_within_range(strategy):
    grid = gv.Grid.square(10.0, 80)
    team = [gv.GaussianSensor(0.8, a, radius=1.5) for a in PAPER_ALPHAS]
    res = gv.simulate(
        grid,
        CORNER,
        team,
        grid.uniform(),
        strategy=strategy,
        max_time=60,
        tolerance=0.05,
        target=0.0,
    )
    assert res.n_searches > 0
    pts = grid.points()
    ever = np.zeros(grid.n_cells, bool)
    for t in np.flatnonzero(res.searched):
        d = np.linalg.norm(pts[:, None] - res.positions[t][None], axis=2)
        ever |= (d <= 1.5).any(axis=1)
    flat = res.phi.ravel()
    assert np.all(flat[~ever] == 1.0)
    assert np.all(flat[ever] < 1.0)


def test_agents_stay_in_the_domain_even_with_overshooting_gain():
    grid, team = _case1(40)
    res = gv.simulate(
        grid, CORNER, team, grid.uniform(), control=gv.Proportional(3.0), max_time=20, target=0.0
    )
    assert grid.contains(res.positions.reshape(-1, 2)).all()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"strategy": "zigzag"}, "strategy must be a Strategy or one of 'hsds', 'hcds'"),
        ({"dt": 0}, "dt must be positive"),
        ({"target": -1}, "target must be non-negative"),
        ({"max_deploy_steps": 0}, "max_deploy_steps must be a positive integer"),
        ({"save_phi": "some"}, "save_phi must be"),
    ],
)
def test_bad_options_are_refused(kwargs, match):
    grid, team = _case1(20)
    with pytest.raises(ValueError, match=match):
        gv.simulate(grid, CORNER, team, grid.uniform(), **kwargs)


def test_phi_outside_unit_interval_and_quadratic_sensors_are_refused():
    grid, team = _case1(20)
    with pytest.raises(ValueError, match=r"phi0 values must lie in \[0, 1\]"):
        gv.simulate(grid, CORNER, team, np.full(grid.shape, 1.5))
    with pytest.raises(ValueError, match="cannot search"):
        gv.simulate(grid, CORNER, [gv.QuadraticSensor()] * 4, grid.uniform())


def test_progress_callback_sees_every_instant():
    grid, team = _case1(30)
    seen = []
    res = gv.simulate(grid, CORNER, team, grid.uniform(), target=0.3, progress=seen.append)
    assert [p.time for p in seen] == list(res.time[1:])
    assert seen[-1].mean_uncertainty == res.mean_uncertainty[-1]
