"""Decentralized agents against the central pass: equal when communication suffices."""

import math
from pathlib import Path

import numpy as np
import pytest

import gvsearch as gv
from conftest import bump, random_positions, random_team
from gvsearch.decentralized import (
    Communication,
    DecentralizedSimulation,
    WindowGrid,
    candidate_window,
    own_control,
    simulate_decentralized,
    sufficient_comm_range,
)
from gvsearch.space import Box

TOL = 1e-9
ROOT = Path(__file__).resolve().parents[1]


def _case(seed, ndim, *, radius):
    rng = np.random.default_rng(seed)
    if ndim == 2:
        grid = gv.Grid([0.0, 0.0], [8.0, 6.0], (40, 30))
    else:
        grid = gv.Grid([0.0, 0.0, 0.0], [4.0, 4.0, 3.0], (14, 14, 10))
    n = int(rng.integers(3, 7))
    team = random_team(rng, n, radius=radius)
    pos = random_positions(rng, grid, n)
    phi0 = bump(grid, grid.lower + rng.random(ndim) * (grid.upper - grid.lower))
    return grid, pos, team, phi0


def _lockstep(grid, pos, team, phi0, opts, comm):
    """Step a central and a decentralized run together; the worst disagreements."""
    central = gv.Simulation(grid, pos, team, phi0, options=opts)
    dec = DecentralizedSimulation(grid, pos, team, phi0, options=opts, communication=comm)
    bad_labels, worst = 0, 0.0

    def compare():
        nonlocal bad_labels, worst
        labels = central.current.partition.labels
        for a in dec.agents:
            mine = np.zeros(labels.shape, dtype=bool)
            if a.window is not None:
                mine[a.window.slices] = a.cell
            bad_labels += int(np.count_nonzero(mine != (labels == a.index)))
            i = a.index
            worst = max(
                worst,
                float(np.abs(a.position - central.positions[i]).max()),
                float(np.abs(a.centroid - central.current.centroids[i]).max()),
                float(np.abs(a.phi - central.phi).max()),
            )

    compare()
    while not central.done:
        central.step()
        dec.step()
        compare()
    return central, dec, bad_labels, worst


@pytest.mark.parametrize(
    ("seed", "ndim", "strategy", "radius"),
    [
        (1, 2, "hcds", False),
        (2, 2, "hsds", False),
        (3, 2, "hcds", True),
        (4, 2, "hsds", True),
        (5, 3, "hcds", True),
        (6, 3, "hsds", False),
    ],
)
def test_equal_to_central_with_sufficient_range(seed, ndim, strategy, radius):
    grid, pos, team, phi0 = _case(seed, ndim, radius=radius)
    opts = gv.SimulationOptions(
        strategy=strategy, max_time=12, tolerance=0.2, max_deploy_steps=4, backend="numpy"
    )
    ref = gv.Simulation(grid, pos, team, phi0, options=opts).run()
    need = float(sufficient_comm_range(grid, ref.positions, team).max())
    assert 0 < need < grid.diameter
    central, dec, bad_labels, worst = _lockstep(
        grid, pos, team, phi0, opts, Communication(comm_range=need * (1 + 1e-9))
    )
    assert bad_labels == 0
    assert worst <= TOL
    assert dec.steps == central.steps
    res = dec.result()
    np.testing.assert_allclose(res.mean_uncertainty, ref.mean_uncertainty, rtol=0, atol=TOL)
    np.testing.assert_array_equal(res.searched, ref.searched)
    np.testing.assert_allclose(res.objective, ref.objective, rtol=1e-9, atol=TOL)
    np.testing.assert_array_equal(res.labels, ref.labels)


def test_equal_on_an_area_with_a_hole_and_shifted_sensors():
    pytest.importorskip("shapely")
    area = gv.Area.from_polygon(
        [(0, 0), (10, 0), (10, 6), (0, 6)], holes=[[(4, 2), (6, 2), (6, 4), (4, 4)]], cell=0.25
    )
    team = [
        gv.GaussianSensor(0.8, 0.3),
        gv.GaussianSensor(0.8, 0.1, 3.0, shifted=True),
        gv.GaussianSensor(0.7, 0.5, 2.5, shifted=True),
    ]
    pos = [[1.0, 1.0], [8.0, 1.0], [2.0, 5.0]]
    phi0 = area.restrict("phi0", area.grid.uniform())
    opts = gv.SimulationOptions(strategy="hcds", max_time=6, backend="numpy")
    ref = gv.Simulation(area, pos, team, phi0, options=opts).run()
    need = float(sufficient_comm_range(area, ref.positions, team).max())
    comm = Communication(comm_range=need * (1 + 1e-9))
    _, dec, bad_labels, worst = _lockstep(area, pos, team, phi0, opts, comm)
    assert bad_labels == 0
    assert worst <= TOL
    # Cells outside the area stay outside in the decentralized labels too.
    assert np.all(dec.result().labels[~area.mask] == -2)


def test_equal_on_the_numba_backend_and_through_simulate():
    grid, pos, team, phi0 = _case(7, 2, radius=True)
    kw = dict(strategy="hcds", max_time=8, backend="numba")
    ref = gv.simulate(grid, pos, team, phi0, **kw)
    need = float(sufficient_comm_range(grid, ref.positions, team).max())
    res = gv.simulate(grid, pos, team, phi0, execution="decentralized", comm_range=need, **kw)
    np.testing.assert_allclose(res.positions, ref.positions, rtol=0, atol=TOL)
    np.testing.assert_allclose(res.centroids, ref.centroids, rtol=0, atol=TOL)
    np.testing.assert_allclose(res.phi, ref.phi, rtol=0, atol=TOL)
    np.testing.assert_array_equal(res.labels, ref.labels)


def test_short_range_loses_equality_and_leaves_overlaps():
    grid, pos, team, phi0 = _case(1, 2, radius=False)
    opts = gv.SimulationOptions(strategy="hcds", max_time=6, backend="numpy")
    alone = simulate_decentralized(
        grid, pos, team, phi0, options=opts, communication=Communication(comm_range=0.0)
    )
    # Alone, every agent claims every cell it reaches: the cells overlap.
    assert alone.overlap[-1] > 0
    assert alone.messages["delivered"] == 0
    ref = gv.Simulation(grid, pos, team, phi0, options=opts).run()
    assert np.abs(alone.result.positions[-1] - ref.positions[-1]).max() > 1e-3


def test_loss_is_seeded_and_copies_diverge():
    grid, pos, team, phi0 = _case(2, 2, radius=False)
    opts = gv.SimulationOptions(strategy="hcds", max_time=6, backend="numpy")

    def go(seed):
        comm = Communication(message_loss=0.5, seed=seed)
        return simulate_decentralized(grid, pos, team, phi0, options=opts, communication=comm)

    a, b, c = go(3), go(3), go(4)
    assert a.messages["lost"] > 0
    np.testing.assert_array_equal(a.result.positions, b.result.positions)
    assert a.messages == b.messages
    assert a.messages != c.messages
    world = a.result.phi
    assert max(float(np.abs(ag.phi - world).max()) for ag in a.agents) > 1e-6


def test_delay_uses_older_states():
    grid, pos, team, phi0 = _case(3, 2, radius=False)
    opts = gv.SimulationOptions(strategy="hcds", max_time=5, backend="numpy")
    late = simulate_decentralized(
        grid, pos, team, phi0, options=opts, communication=Communication(delay_steps=2)
    )
    ref = gv.Simulation(grid, pos, team, phi0, options=opts).run()
    assert late.messages["lost"] == 0
    # At instant 0 nobody has heard anyone yet: every agent claims what it reaches.
    assert late.overlap[0] > 0
    assert np.abs(late.result.positions - ref.positions).max() > 1e-6


def test_window_cell_centres_are_the_parent_grids():
    rng = np.random.default_rng(0)
    for _ in range(50):
        lo = rng.uniform(-50, 50, 2)
        grid = gv.Grid(lo, lo + rng.uniform(0.1, 100, 2), tuple(rng.integers(5, 300, 2)))
        start = [int(rng.integers(0, n)) for n in grid.shape]
        stop = [int(rng.integers(a + 1, n + 1)) for a, n in zip(start, grid.shape)]
        win = WindowGrid(grid, start, stop)
        for k in range(2):
            np.testing.assert_array_equal(win.axes[k], grid.axes[k][start[k] : stop[k]])
        assert win.cell_volume == grid.cell_volume
    # Why the window keeps the parent's axes: recomputing lower + (i + 0.5) h on the
    # sub-box does not always give the same bits.
    differs = 0
    for _ in range(200):
        lo = rng.uniform(-50, 50, 2)
        grid = gv.Grid(lo, lo + rng.uniform(0.1, 100, 2), (97, 89))
        sub = gv.Grid(grid.lower + 13 * grid.spacing, grid.lower + 60 * grid.spacing, (47, 47))
        differs += not np.array_equal(sub.axes[0], grid.axes[0][13:60])
    assert differs > 0


def test_window_holds_the_agents_whole_cell():
    rng = np.random.default_rng(9)
    grid = gv.Grid.square(10.0, 70)
    for _ in range(10):
        team = random_team(rng, 8, radius=True)
        pos = random_positions(rng, grid, 8)
        labels = gv.partition(grid, pos, team, backend="numpy").labels
        log_space = all(s.log_node(np.zeros(1)) is not None for s in team)
        for i in range(8):
            win = candidate_window(Box(grid), i, pos, team, log_space)
            own = labels == i
            if win is None:
                assert not own.any()
                continue
            inside = np.zeros(grid.shape, dtype=bool)
            inside[win.slices] = True
            assert not (own & ~inside).any()


def test_windows_are_about_the_cells_not_the_grid():
    # 40 similar agents on 256^2: together their windows cover the grid a few times
    # over (tiles and bounding boxes), not 40 times.
    rng = np.random.default_rng(4)
    grid = gv.Grid.square(40.0, 256)
    team = [gv.GaussianSensor(0.8, a) for a in rng.uniform(0.4, 0.6, 40)]
    pos = random_positions(rng, grid, 40)
    total = sum(candidate_window(Box(grid), i, pos, team, True).grid.n_cells for i in range(40))
    assert grid.n_cells <= total < 5 * grid.n_cells


def test_own_control_cuts_per_agent_parameters():
    law = gv.Saturated(gain=0.5, max_speed=(0.1, 2.0))
    assert own_control(law, 1) == gv.Saturated(gain=0.5, max_speed=2.0)
    assert own_control(gv.Proportional(0.3), 0) == gv.Proportional(0.3)


def test_bad_options_name_the_value():
    grid = gv.Grid.square(4.0, 10)
    team = [gv.GaussianSensor(0.8, 0.5)]
    with pytest.raises(ValueError, match="execution must be 'central' or 'decentralized'"):
        gv.simulate(grid, [[1.0, 1.0]], team, grid.uniform(), execution="swarm")
    with pytest.raises(ValueError, match=r"message_loss must lie in \[0, 1\)"):
        Communication(message_loss=1.0)
    with pytest.raises(ValueError, match="comm_range must be a non-negative number"):
        Communication(comm_range=-1.0)
    with pytest.raises(ValueError, match="delay_steps must be a non-negative integer"):
        Communication(delay_steps=1.5)
    assert math.isinf(Communication().comm_range)


def test_messages_round_trip_through_json_bit_for_bit():
    from gvsearch.decentralized import SearchEvent, State, Vote
    from gvsearch.ros import decode, encode

    rng = np.random.default_rng(1)
    s = gv.GaussianSensor(0.1 + 0.8 * rng.random(), rng.random(), 1.0 + rng.random())
    p = rng.random(3) * 1e3
    cell = rng.random((5, 7, 3)) < 0.5
    for msg in (
        State(3, 17, p, s, True, False),
        Vote(2, 5, True),
        SearchEvent(1, 9, p, s, (2, 3, 0), (7, 10, 3), cell),
    ):
        back = decode(encode(msg))
        assert type(back) is type(msg) and back.key == msg.key
        if not isinstance(msg, Vote):
            assert back.sensor == msg.sensor
            np.testing.assert_array_equal(back.position, msg.position)
    np.testing.assert_array_equal(back.cell, cell)
    with pytest.raises(ValueError, match="not a gvsearch message"):
        decode('{"kind": "nope", "sender": 0, "time": 0}')


def test_a_sweep_runs_decentralized_from_an_execution_table(tmp_path):
    from gvsearch.studies._sweep import execute, load_sweep

    base = (ROOT / "examples" / "sweeps" / "comm_range.toml").read_text()
    (tmp_path / "s.toml").write_text(
        base.replace("cells = [40, 40]", "cells = [20, 20]")
        .replace("max_time = 20", "max_time = 3")
        .replace('"execution.message_loss" = [0.0, 0.3, 0.6]', '"execution.message_loss" = [0.0]')
        .replace("replicates = 3", "replicates = 1")
    )
    runs = load_sweep(tmp_path / "s.toml")
    assert len({r.run_id for r in runs}) == len(runs) == 4
    rows = [execute(r) for r in runs if r.params["execution.comm_range"] in (0.5, math.inf)]
    assert all(r["status"] == "ok" for r in rows), rows
    assert rows[0]["pos_final"] != rows[1]["pos_final"]
    (tmp_path / "bad.toml").write_text(base.replace("message_loss = 0.0 }", "los = 0.1 }"))
    with pytest.raises(gv.SweepError, match=r"execution\.los is not a key"):
        load_sweep(tmp_path / "bad.toml")


def test_ros2_command_checks_its_robots_before_starting(tmp_path):
    from typer.testing import CliRunner

    from gvsearch.cli import app

    case1 = ROOT / "examples" / "paper_case1_hcds.toml"
    res = CliRunner().invoke(app, ["ros2", str(case1), "--robots", "0,7"])
    assert res.exit_code == 2
    assert "--robots [7] are not robots" in res.output
