"""Contracts of sensors, control laws and the simulation that the mutation run found untested.

Each test pins down a behaviour that a surviving mutant changed while the rest of the
suite passed (docs/testing.md lists the mutants): the range a custom sensor is checked
on, the tolerance of its monotonicity check, the dtype of what it returns, the
comparison of cut-off values, and parameters stored as plain floats.
"""

import json
import warnings

import numpy as np
import pytest

import gvsearch as gv
from gvsearch.core._sensors import sensor_from_dict, sensor_to_dict


def flat_dnode(r2):
    return np.zeros(np.shape(r2))


def test_custom_sensor_radius_is_validated_and_kept():
    with pytest.raises(ValueError, match=r"^radius must be positive, got -1$"):
        gv.CustomSensor(lambda r2: 0.5 * np.exp(-r2), flat_dnode, radius=-1)
    s = gv.CustomSensor(lambda r2: 0.5 * np.exp(-r2), flat_dnode, radius=np.int64(2))
    assert type(s.radius) is float and s.radius == 2.0
    np.testing.assert_array_equal(s.effectiveness([2.0, 2.5]) > 0, [True, False])


def test_custom_sensor_is_checked_from_zero_distance():
    # Bad exactly at r2 = 0 and nowhere else: the check must include the sensor's position.
    with pytest.raises(ValueError, match=r"^node_fn and dnode_fn must be finite for r2 >= 0$"):
        gv.CustomSensor(lambda r2: np.where(r2 == 0, np.nan, 0.5 * np.exp(-r2)), flat_dnode)
    with pytest.raises(ValueError, match="must be finite"):
        gv.CustomSensor(
            lambda r2: 0.5 * np.exp(-r2), lambda r2: np.where(r2 == 0, np.inf, -np.exp(-r2))
        )


def rising_after(r2_turn):
    """A node function that decreases up to ``r2_turn`` and rises beyond it."""
    f_turn = 0.5 * np.exp(-r2_turn / 100)
    return lambda r2: np.where(
        r2 <= r2_turn, 0.5 * np.exp(-r2 / 100), f_turn + (r2 - r2_turn) / 10
    )


def test_custom_sensor_is_checked_exactly_up_to_its_range():
    # Range R = 3: only r2 in [0, 9] matters; what the function does beyond is never used.
    gv.CustomSensor(rising_after(9.0), flat_dnode, radius=3.0)
    with pytest.raises(ValueError, match=r"^node_fn must be monotonically decreasing"):
        gv.CustomSensor(rising_after(7.0), flat_dnode, radius=3.0)
    # Unlimited range: checked on r2 in [0, 100].
    gv.CustomSensor(rising_after(100.5), flat_dnode)
    with pytest.raises(ValueError, match="monotonically decreasing"):
        gv.CustomSensor(rising_after(95.0), flat_dnode)


def test_monotonicity_is_checked_on_f_and_on_its_derivative_separately():
    # f rises, the derivative claims it does not.
    with pytest.raises(ValueError, match="monotonically decreasing"):
        gv.CustomSensor(lambda r2: 0.1 + r2 / 200, flat_dnode)
    # f decreases, the derivative is positive.
    with pytest.raises(ValueError, match="monotonically decreasing"):
        gv.CustomSensor(lambda r2: 0.5 * np.exp(-r2), lambda r2: np.exp(-r2))
    # A flat node function (derivative 0 everywhere) is allowed.
    gv.CustomSensor(lambda r2: 0.5 + 0.0 * r2, flat_dnode)


def test_monotonicity_tolerance_is_relative_to_the_size_of_f():
    # A rise of 1.5e-12 on f ~ 0.5 is a real rise (tolerance 1e-12).
    with pytest.raises(ValueError, match="monotonically decreasing"):
        gv.CustomSensor(lambda r2: 0.5 + 1.5e-12 * (r2 > 50), flat_dnode)

    # A rise of 1e-7 on |f| = 5e5 is rounding (tolerance 1e-12 |f| = 5e-7), even though
    # f started at 0: the tolerance follows each value, not the first.
    def big(r2):
        return np.where(r2 < 50, -1e4 * r2, -5e5 + 1e-7 * (r2 > 75))

    gv.CustomSensor(big, lambda r2: np.where(r2 < 50, -1e4, 0.0), can_search=False)


def test_a_searching_sensor_needs_values_in_the_closed_unit_interval():
    with pytest.raises(
        ValueError, match=r"^a sensor that searches needs node_fn values in \[0, 1\]$"
    ):
        gv.CustomSensor(lambda r2: 0.5 - r2 / 50, lambda r2: np.full(np.shape(r2), -0.02))
    # Both ends are allowed: f = 1 at the sensor, f = 0 from r2 = 25 on.
    gv.CustomSensor(lambda r2: np.maximum(1.0 - r2 / 25, 0.0), flat_dnode)
    gv.CustomSensor(lambda r2: 0.5 - r2 / 50, flat_dnode, can_search=False)


def test_node_function_shapes_are_checked():
    with pytest.raises(ValueError, match=r"^node_fn and dnode_fn must return arrays shaped like"):
        gv.CustomSensor(lambda r2: 0.5, flat_dnode)
    with pytest.raises(ValueError, match=r"shaped like their input$"):
        gv.CustomSensor(lambda r2: 0.5 * np.exp(-r2), lambda r2: -0.5)


def test_custom_sensor_returns_float64_whatever_its_functions_return():
    # An unsigned step function: decreasing, but np.diff of uint8 wraps around.
    def step(r2):
        return (np.asarray(r2) < 4).astype(np.uint8)

    def zero_int(r2):
        return np.zeros(np.shape(r2), dtype=np.int64)

    s = gv.CustomSensor(step, zero_int)
    r2 = np.array([0.0, 3.0, 5.0])
    for out, want in [(s.node(r2), [1.0, 1.0, 0.0]), (s.dnode_dr2(r2), [0.0, 0.0, 0.0])]:
        assert out.dtype == np.float64
        np.testing.assert_array_equal(out, want)
    g = gv.CustomSensor(
        lambda r2: 0.5 * np.exp(-r2),
        lambda r2: -0.5 * np.exp(-r2),
        log_node_fn=lambda r2: (np.log(0.5) - r2).astype(np.float32),
    )
    log_f = g.log_node(r2)
    assert log_f.dtype == np.float64
    np.testing.assert_allclose(np.exp(log_f), g.node(r2), rtol=1e-6)


def test_effectiveness_takes_distances_of_any_numeric_dtype():
    s = gv.GaussianSensor(0.8, 0.01)
    # 12**2 overflows int8: distances must become floats before they are squared.
    np.testing.assert_allclose(
        s.effectiveness(np.array([12], dtype=np.int8)), s.effectiveness(12.0)
    )


def test_equal_cutoff_compares_range_limited_gaussians_only_and_exactly():
    ranged = gv.GaussianSensor(0.8, 0.1, radius=2.0)
    assert gv.core.equal_cutoff([ranged])
    assert gv.core.equal_cutoff(
        [ranged, gv.QuadraticSensor(radius=3.0), gv.GaussianSensor(0.5, 1.0)]
    )
    # Relative differences above rtol (1e-9 by default) count, however small the values.
    a = gv.GaussianSensor(0.8, 1.0, radius=5.0)
    b = gv.GaussianSensor(0.8 * (1 + 1e-7), 1.0, radius=5.0)
    assert a.cutoff < 1e-8
    assert not gv.core.equal_cutoff([a, b])
    assert gv.core.equal_cutoff([a, b], rtol=1e-6)


@pytest.mark.parametrize(
    "make_law",
    [
        lambda: gv.ConstantSpeed(speed=[np.int64(1), np.float32(2.0)], slow_radius=np.int64(2)),
        lambda: gv.Saturated(gain=np.int64(1), max_speed=[np.int64(1), np.float32(2.0)]),
        lambda: gv.Saturated(gain=np.float32(0.5), max_speed=np.int64(3)),
    ],
)
def test_control_parameters_are_stored_as_plain_floats(make_law):
    # Built inside the test, so that the code under test (not collection) builds it.
    law = make_law()
    described = law.describe()
    # JSON-ready and hashable: numpy scalars and lists are converted on construction.
    assert json.loads(json.dumps(described)) == {
        k: list(v) if isinstance(v, tuple) else v for k, v in described.items()
    }
    hash(law)
    for value in described.values():
        for v in value if isinstance(value, tuple) else [value]:
            assert type(v) in (float, str)


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: gv.ConstantSpeed(speed=[1.0, np.nan]), "speed[1] must be finite, got "),
        (lambda: gv.ConstantSpeed(speed=-1), "speed must be positive, got "),
        (lambda: gv.Saturated(0.5, max_speed=0), "max_speed must be positive, got "),
        (lambda: gv.Saturated(-0.5), "gain must be positive, got "),
        (lambda: gv.ConstantSpeed(1.0, slow_radius=-2), "slow_radius must be positive, got "),
    ],
)
def test_control_errors_name_the_parameter(make, message):
    with pytest.raises(ValueError) as err:
        make()
    # The value's repr follows (numpy scalars print as np.float64(...) on numpy 2).
    assert str(err.value).startswith(message)


def small_simulation(**options):
    grid = gv.Grid.square(10.0, 20)
    team = [gv.GaussianSensor(0.8, a) for a in (0.6, 0.08)]
    opts = gv.SimulationOptions(backend="numpy", target=0.01, max_time=7, **options)
    return gv.Simulation(grid, [[1.0, 1.0], [2.0, 1.5]], team, grid.uniform(), options=opts)


def test_progress_reports_the_run_so_far():
    sim = small_simulation()
    for _ in range(3):
        sim.step()
    assert sim.progress() == gv.Progress(
        time=sim.time,
        max_time=7,
        n_searches=int(sum(sim.records["searched"])),
        mean_uncertainty=sim.records["mean_uncertainty"][-1],
        target=0.01,
    )
    assert sim.progress().n_searches == 3  # HCDS searches after every step


@pytest.mark.parametrize("velocities", [[[1 + 1j, 0.0]] * 2, [["east", "north"]] * 2])
def test_outside_velocities_must_be_real_numbers(velocities):
    with pytest.raises(ValueError, match=r"^velocities must be an array of numbers"):
        small_simulation().step(velocities=velocities)


@pytest.mark.parametrize(
    "make_sensor",
    [
        lambda: gv.GaussianSensor(0.8, 0.1),
        lambda: gv.GaussianSensor(0.7, 0.2, radius=3.0),
        lambda: gv.GaussianSensor(0.6, 0.3, radius=2.0, shifted=True),
        lambda: gv.QuadraticSensor(),
        lambda: gv.QuadraticSensor(radius=4.0),
    ],
)
def test_built_in_sensors_round_trip_through_their_dict(make_sensor):
    sensor = make_sensor()
    data = sensor_to_dict(sensor)
    assert json.loads(json.dumps(data)) == data
    assert sensor_from_dict(data) == sensor


def test_only_built_in_sensors_are_rebuilt_from_a_dict():
    custom = sensor_to_dict(gv.CustomSensor(lambda r2: 0.5 + 0 * r2, flat_dnode))
    assert custom == {"kind": "custom", "name": "custom"}
    with pytest.raises(ValueError, match=r"^cannot rebuild a sensor of kind 'custom'; pass"):
        sensor_from_dict(custom)
    with pytest.raises(ValueError, match="kind None"):
        sensor_from_dict({})


def test_from_range_puts_half_the_peak_at_the_half_range():
    s = gv.GaussianSensor.from_range(k=0.8, half_range=25.0, radius=60.0, shifted=True)
    assert s == gv.GaussianSensor(0.8, np.log(2.0) / 625.0, 60.0, True)
    plain = gv.GaussianSensor.from_range(k=0.8, half_range=25.0)
    assert plain.radius is None and not plain.shifted
    assert float(plain.effectiveness(25.0)) == pytest.approx(0.4, rel=1e-12)
    with pytest.raises(ValueError, match=r"^half_range must be positive, got 0"):
        gv.GaussianSensor.from_range(k=0.8, half_range=0.0)


def test_sensor_labels_show_their_parameters():
    assert gv.GaussianSensor(0.8, 0.125).describe() == "k=0.8, α=0.125"
    assert gv.GaussianSensor(0.8, 0.125, radius=2.5).describe() == "k=0.8, α=0.125, R=2.5"
    shifted = gv.GaussianSensor(0.8, 0.125, radius=2.5, shifted=True)
    assert shifted.describe() == "k=0.8, α=0.125, R=2.5 (shifted)"
    assert gv.QuadraticSensor().describe() == "f=-r²"
    assert gv.QuadraticSensor(radius=3.0).describe() == "f=-r², R=3"
    custom = gv.CustomSensor(lambda r2: 0.5 + 0 * r2, flat_dnode, name="flat")
    assert custom.describe() == "flat"
    assert gv.CustomSensor(lambda r2: 0.5 + 0 * r2, flat_dnode, radius=2.0).describe() == (
        "custom, R=2"
    )


def test_speed_limits_of_the_laws():
    np.testing.assert_array_equal(gv.ConstantSpeed(speed=[1.0, 2.0]).speed_limit(2), [1.0, 2.0])
    np.testing.assert_array_equal(gv.ConstantSpeed(speed=1.5).speed_limit(3), [1.5] * 3)
    np.testing.assert_array_equal(gv.Saturated(max_speed=0.5).speed_limit(2), [0.5, 0.5])
    assert gv.Proportional().speed_limit(2) is None
    with pytest.raises(ValueError, match=r"^speed has 2 values for 3 agents$"):
        gv.ConstantSpeed(speed=[1.0, 2.0]).speed_limit(3)
    with pytest.raises(ValueError, match=r"^max_speed has 2 values for 3 agents$"):
        gv.Saturated(max_speed=[1.0, 2.0]).speed_limit(3)


def test_a_law_without_its_own_describe_is_named_by_its_class():
    class Still(gv.ControlLaw):
        def velocity(self, positions, centroids):
            return np.zeros_like(np.asarray(positions, dtype=float))

    assert Still().describe() == {"law": "Still"}


def test_options_replace_changes_only_what_it_names_and_validates_again():
    opts = gv.SimulationOptions(max_time=7, target=0.01)
    changed = opts.replace(max_time=9)
    assert changed.max_time == 9 and changed.target == 0.01 and opts.max_time == 7
    with pytest.raises(ValueError, match="max_time"):
        opts.replace(max_time=-1)


def test_outside_velocities_are_capped_only_above_the_speed_limit():
    sim = small_simulation(control=gv.Saturated(0.5, max_speed=0.25))
    before = sim.positions.copy()
    # Agent 0 at twice the limit (and under 1), agent 1 under it.
    sim.step(velocities=[[0.5, 0.0], [0.0, 0.1]])
    np.testing.assert_allclose(
        sim.positions - before, sim.options.dt * np.array([[0.25, 0], [0, 0.1]])
    )
    # Standing still is allowed and divides by nothing.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sim.step(velocities=np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"^velocities must be finite$"):
        sim.step(velocities=[[np.nan, 0.0], [0.0, 0.0]])


def test_a_sensor_without_its_own_label_is_named_by_its_class():
    class Flat(gv.Sensor):
        def node(self, r2):
            return np.full(np.shape(r2), 0.5)

        def dnode_dr2(self, r2):
            return np.zeros(np.shape(r2))

    assert Flat().describe() == "Flat"


def test_a_team_that_cannot_search_is_told_why():
    from gvsearch.core._team import check_can_search

    team = [gv.GaussianSensor(0.8, 0.1), gv.QuadraticSensor(), gv.QuadraticSensor(radius=2.0)]
    with pytest.raises(ValueError) as err:
        check_can_search(team)
    assert str(err.value) == (
        "sensors [1, 2] cannot search: their node function is not a detection "
        "probability (QuadraticSensor only deploys)"
    )
    check_can_search(team[:1])
