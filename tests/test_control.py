"""Control laws (Sections IV.D and V) and their convergence (Theorems 2-4)."""

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import gvsearch as gv
from conftest import bump
from gvsearch.strategies._control import cap_speed

PAPER_ALPHAS = (0.6, 0.08, 0.05, 0.2)


def test_saturated_never_exceeds_each_agents_max_speed(rng):
    law = gv.Saturated(gain=2.0, max_speed=[0.1, 0.5, 1.0, 5.0])
    p = rng.uniform(0, 10, (4, 2))
    c = rng.uniform(0, 10, (4, 2))
    u = law.velocity(p, c)
    speed = np.linalg.norm(u, axis=1)
    assert np.all(speed <= np.array([0.1, 0.5, 1.0, 5.0]) * (1 + 1e-12))
    prop = gv.Proportional(2.0).velocity(p, c)
    slow = np.linalg.norm(prop, axis=1) <= [0.1, 0.5, 1.0, 5.0]
    np.testing.assert_allclose(u[slow], prop[slow])
    # Direction is always toward the centroid.
    cos = np.sum(u * (c - p), axis=1) / (speed * np.linalg.norm(c - p, axis=1))
    np.testing.assert_allclose(cos, 1.0)


@settings(max_examples=200, deadline=None)
@given(
    u=hnp.arrays(np.float64, st.tuples(st.integers(1, 6), st.integers(2, 3)),
                 elements=st.floats(-1e3, 1e3)),
    vmax=st.floats(1e-6, 1e3),
)  # fmt: skip
def test_cap_speed_is_the_norm_formula_bit_for_bit(u, vmax):
    limit = np.full(u.shape[0], vmax)
    speed = np.linalg.norm(u, axis=1)
    scale = np.where(speed > limit, limit / np.where(speed > 0, speed, 1.0), 1.0)
    assert np.array_equal(cap_speed(u, limit), u * scale[:, None])


def test_constant_speed_is_exact_far_away_and_slows_near():
    law = gv.ConstantSpeed(speed=[0.3, 0.7], slow_radius=1.0)
    p = np.array([[0.0, 0.0], [5.0, 5.0]])
    far = np.array([[3.0, 4.0], [5.0, 7.0]])
    np.testing.assert_allclose(np.linalg.norm(law.velocity(p, far), axis=1), [0.3, 0.7])
    near = np.array([[0.3, 0.4], [5.0, 5.2]])
    np.testing.assert_allclose(np.linalg.norm(law.velocity(p, near), axis=1), [0.15, 0.14])


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: gv.Proportional(0), "gain must be positive"),
        (lambda: gv.Saturated(0.5, max_speed=-1), "max_speed must be positive"),
        (lambda: gv.Saturated(0.5, max_speed=[1, np.nan]), r"max_speed\[1\]"),
        (lambda: gv.ConstantSpeed(1.0, slow_radius=0), "slow_radius must be positive"),
    ],
)
def test_bad_parameters_are_refused(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_per_agent_speed_count_must_match():
    grid = gv.Grid.square(10.0, 20)
    team = [gv.GaussianSensor(0.8, 0.1)] * 3
    with pytest.raises(ValueError, match="max_speed has 2 values for 3 agents"):
        gv.simulate(
            grid,
            [[1, 1], [2, 2], [3, 3]],
            team,
            grid.uniform(),
            control=gv.Saturated(0.5, [1.0, 2.0]),
        )


@pytest.mark.parametrize(
    "law",
    [
        gv.Proportional(0.8),
        gv.Saturated(1.0, max_speed=[0.2, 0.4, 0.3, 0.5]),
        gv.ConstantSpeed([0.3, 0.2, 0.4, 0.25], slow_radius=0.5),
    ],
    ids=["proportional", "saturated", "constant_speed"],
)
def test_deploy_phase_never_decreases_the_objective(law, backend):
    """Theorems 2-4 in discrete time: H is non-decreasing while HSDS deploys."""
    grid = gv.Grid.square(10.0, 120)
    team = [gv.GaussianSensor(k, a) for k, a in zip((0.8, 0.6, 0.9, 0.7), PAPER_ALPHAS)]
    pos = np.array([[1.0, 1.0], [1.5, 1.0], [1.0, 1.5], [1.5, 1.5]])
    phi = bump(grid, (7.0, 6.0), width=2.5)
    res = gv.simulate(
        grid,
        pos,
        team,
        phi,
        strategy="hsds",
        control=law,
        tolerance=0.01,
        max_time=400,
        target=0.0,
        backend=backend,
    )
    first = int(np.flatnonzero(res.searched)[0])
    assert first > 10  # a real deploy phase took place before the first search
    h = res.objective[: first + 1]
    assert np.all(np.diff(h) >= -1e-12 * h.max())
    assert h[-1] > 1.05 * h[0]
    # The first search came because every agent reached its centroid (Theorems 2-4).
    _, cent = gv.centroids(grid, res.positions[first], team, phi)
    assert np.all(np.linalg.norm(res.positions[first] - cent, axis=1) <= 0.01)


def test_quadratic_deploy_is_lloyd_and_monotone():
    grid = gv.Grid.square(10.0, 80)
    team = [gv.QuadraticSensor()] * 5
    rng = np.random.default_rng(3)
    pos = rng.uniform(0, 10, (5, 2))
    phi = bump(grid, (3.0, 3.0))
    h = []
    for _ in range(15):
        res = gv.voronoi_pass(grid, pos, team, phi)
        h.append(res.objective)
        pos = pos + 1.0 * (res.centroids - pos)  # Proportional with gain * dt = 1
    assert np.all(np.diff(h) >= -1e-12 * abs(h[0]))


def test_constant_speed_that_would_oscillate_warns():
    with pytest.warns(RuntimeWarning, match="oscillates around the centroid"):
        gv.SimulationOptions(control=gv.ConstantSpeed([0.5, 2.0], slow_radius=1.0))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gv.SimulationOptions(control=gv.ConstantSpeed([0.5, 1.9], slow_radius=1.0))
        gv.SimulationOptions(control=gv.ConstantSpeed(3.0, slow_radius=1.0), dt=0.5)


def test_constant_speed_keeps_full_speed_outside_any_slow_radius():
    law = gv.ConstantSpeed(1.0, slow_radius=0.5)
    u = law.velocity([[0.6, 0.0]], [[0.0, 0.0]])
    np.testing.assert_allclose(u, [[-1.0, 0.0]])
    u = law.velocity([[0.25, 0.0]], [[0.0, 0.0]])
    np.testing.assert_allclose(u, [[-0.5, 0.0]])


def test_saturated_leaves_agents_under_their_limit_alone():
    # One agent far below its limit, one far above: only the second is scaled.
    law = gv.Saturated(0.5, max_speed=[1.0, 0.1])
    u = law.velocity([[0.4, 0.0], [0.0, 4.0]], [[0.0, 0.0], [0.0, 0.0]])
    np.testing.assert_allclose(u, [[-0.2, 0.0], [0.0, -0.1]])
