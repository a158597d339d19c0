"""Search-theory measures, the detection rules, the baselines and the comparison."""

import csv
import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

import gvsearch as gv
from gvsearch.cli import app
from gvsearch.core._detection import independent_search, independent_search_numpy
from gvsearch.core._team import Team
from gvsearch.scenarios._scenario import ScenarioError, from_dict
from gvsearch.strategies import ExpandingSquare, Greedy, Lawnmower, RandomWalk, sweep_width
from gvsearch.strategies._baselines import lawnmower_routes
from gvsearch.studies._compare import compare
from gvsearch.studies._targets import check_targets

TEAM = [gv.GaussianSensor(0.8, 0.6), gv.GaussianSensor(0.6, 0.2), gv.GaussianSensor(0.9, 1.5)]
START = [[1.0, 1.0], [1.5, 1.0], [1.0, 1.5]]


def mixture(grid, rng, n=3):
    pts = grid.points()
    total = np.full(grid.n_cells, 0.05)
    for _ in range(n):
        mean = grid.lower + rng.random(grid.ndim) * (grid.upper - grid.lower)
        total += rng.uniform(0.3, 1.0) * np.exp(-np.sum((pts - mean) ** 2, 1) / (2 * 1.5**2))
    return np.clip(total, 0, 1).reshape(grid.shape)


class HoleDomain(gv.Domain):
    """The box of a grid less an axis-aligned rectangle (a keep-out zone)."""

    def __init__(self, grid, lo, hi):
        self.grid = grid
        self.lo, self.hi = np.asarray(lo, float), np.asarray(hi, float)

    def _in_hole(self, p):
        return np.all((p > self.lo) & (p < self.hi), axis=1)

    @property
    def mask(self):
        return ~self._in_hole(self.grid.points()).reshape(self.grid.shape)

    def contains(self, points):
        p = np.atleast_2d(np.asarray(points, float))
        return self.grid.contains(p) & ~self._in_hole(p)

    def project(self, points):
        p = self.grid.clip(points).copy()
        inside = self._in_hole(p)
        for i in np.flatnonzero(inside):
            gaps = np.concatenate([p[i] - self.lo, self.hi - p[i]])
            k = int(np.argmin(gaps))
            axis = k % p.shape[1]
            p[i, axis] = self.lo[axis] if k < p.shape[1] else self.hi[axis]
        return p


# ---------------------------------------------------------------------- measures


def test_pos_is_one_minus_normalized_remaining_uncertainty():
    grid = gv.Grid.square(10.0, 40)
    phi0 = mixture(grid, np.random.default_rng(1))
    res = gv.simulate(
        grid, START, TEAM, phi0, strategy="hcds", target=0.0, max_time=25, save_phi="all"
    )
    remaining = res.phi_snapshots.astype(np.float64).sum(axis=(1, 2)) / phi0.sum()
    np.testing.assert_allclose(res.pos[res.snapshot_time.astype(int)], 1 - remaining, atol=1e-6)
    assert res.pos_final == pytest.approx(1 - res.phi.sum() / phi0.sum(), abs=1e-12)
    # Each agent's share of the POS adds up to it.
    assert res.pos_share.sum() == pytest.approx(res.pos_final, rel=1e-9)
    assert np.all(res.pos_share >= 0)
    # t50 / t90 are the first instants at the level; E[min(T, end)] sums survival.
    for level, t in ((0.5, res.t50), (0.9, res.t90)):
        i = int(np.flatnonzero(res.time == t)[0])
        assert res.pos[i] >= level and np.all(res.pos[:i] < level)
    survival = 1 - res.pos[:-1]
    assert res.expected_time_to_find == pytest.approx(float(np.sum(survival)))
    pod = res.pod_map
    assert pod.shape == grid.shape and pod.min() >= 0 and pod.max() <= 1
    assert np.average(pod, weights=phi0) == pytest.approx(res.pos_final, abs=1e-6)


def test_never_reached_levels_are_none_and_saved_results_keep_the_shares(tmp_path):
    grid = gv.Grid.square(10.0, 30)
    res = gv.simulate(grid, START, TEAM, grid.uniform(), strategy="hcds", max_time=1)
    assert res.t90 is None and res.summary()["t90"] is None
    assert res.expected_time_to_find == pytest.approx(1.0)  # found or not, by the horizon
    back = gv.SearchResult.load(res.save(tmp_path / "r.nc"))
    np.testing.assert_array_equal(back.removed, res.removed)
    assert back.summary() == res.summary()


# ---------------------------------------------------------------------- detection rules


@pytest.mark.parametrize("shape", [(37, 29), (12, 10, 7)])
def test_independent_kernel_matches_the_numpy_reference(shape):
    rng = np.random.default_rng(3)
    d = len(shape)
    grid = gv.Grid(np.zeros(d), np.full(d, 8.0), shape)
    team = Team(
        [gv.GaussianSensor(0.7, 0.3), gv.GaussianSensor(0.9, 0.1, radius=2.5)]
        + [gv.GaussianSensor(0.5, 1.0)]
    )
    pos = rng.random((3, d)) * 8.0
    phi = rng.random(shape)
    fast = independent_search(grid, pos, team, phi)
    ref = independent_search_numpy(grid, pos, team, phi)
    np.testing.assert_allclose(fast, ref, rtol=1e-12, atol=1e-15)
    # Beyond a sensor's radius it does not look: a cell seen by no one keeps its value.
    lone = Team([gv.GaussianSensor(0.9, 0.1, radius=1.0)])
    kept = independent_search(grid, pos[:1], lone, phi)
    far = np.linalg.norm(grid.points() - pos[0], axis=1).reshape(shape) > 1.0
    np.testing.assert_array_equal(kept[far], phi[far])


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 4))
def test_independent_never_leaves_more_uncertainty_than_owner(seed, n):
    rng = np.random.default_rng(seed)
    grid = gv.Grid.square(6.0, 24)
    team = [gv.GaussianSensor(rng.uniform(0.2, 0.95), rng.uniform(0.05, 2.0)) for _ in range(n)]
    pos0 = rng.random((n, 2)) * 6.0
    moves = rng.normal(scale=0.4, size=(6, n, 2))
    phi0 = rng.random(grid.shape)
    sims = {
        rule: gv.Simulation(
            grid,
            pos0,
            team,
            phi0,
            options=gv.SimulationOptions(target=0.0, max_time=6, detection=rule),
        )
        for rule in ("owner", "independent")
    }
    for u in moves:  # the same searches: both teams driven along one trajectory
        for sim in sims.values():
            sim.step(velocities=u)
        np.testing.assert_array_equal(sims["owner"].positions, sims["independent"].positions)
        assert np.all(sims["independent"].phi <= sims["owner"].phi + 1e-15)
    own, ind = (sims[r].result() for r in ("owner", "independent"))
    assert np.all(ind.mean_uncertainty <= own.mean_uncertainty + 1e-15)
    assert ind.pos_share.sum() == pytest.approx(ind.pos_final, rel=1e-9)


# ---------------------------------------------------------------------- Monte Carlo


@pytest.mark.parametrize(
    "make",
    [
        lambda grid: gv.simulate(
            grid, START, TEAM, grid.uniform(), strategy="hcds", target=0.0, max_time=20
        ),
        lambda grid: gv.simulate(
            grid,
            START,
            TEAM,
            mixture(grid, np.random.default_rng(7)),
            strategy=Lawnmower(speed=0.6),
            target=0.0,
            max_time=40,
            detection="independent",
        ),
    ],
    ids=["hcds-owner-uniform", "lawnmower-independent-mixture"],
)
def test_monte_carlo_found_fraction_agrees_with_pos(make):
    res = make(gv.Grid.square(10.0, 40))
    check = check_targets(res, n=20_000, seed=11)
    assert check.agrees, (check.max_deviation, check.band)
    assert np.all((check.low <= check.found) & (check.found <= check.high))
    # A wrong bookkeeping would show: POS of twice the searches is far outside the band.
    assert np.max(np.abs(check.found - (1 - (1 - res.pos) ** 2))) > 3 * check.band


# ---------------------------------------------------------------------- baselines


def test_sweep_width_is_the_lateral_range_integral():
    s = gv.GaussianSensor(0.8, 0.6)
    # Glimpses far apart: each track position sees k pi / alpha of area per step.
    assert sweep_width(s, 100.0, 1.0) == pytest.approx(s.k * math.pi / s.alpha / 100, rel=1e-3)
    # Closer glimpses overlap: wider, but never wider than a sure detection out to reach.
    w = [sweep_width(s, v, 1.0) for v in (2.0, 1.0, 0.5, 0.25)]
    assert w == sorted(w)
    assert sweep_width(gv.GaussianSensor(0.8, 0.6, radius=1.0), 0.01, 1.0) <= 2.0 + 1e-9


def coverage_case(domain, speed):
    sim = gv.Simulation(
        domain,
        START,
        TEAM,
        domain.restrict("phi0", domain.grid.uniform()),
        options=gv.SimulationOptions(strategy=Lawnmower(speed=speed), target=0.0, max_time=1.0),
    )
    horizon = Lawnmower(speed=speed).expected_time(sim)
    res = gv.simulate(
        domain,
        START,
        TEAM,
        domain.restrict("phi0", domain.grid.uniform()),
        strategy=Lawnmower(speed=speed),
        target=0.0,
        max_time=math.ceil(horizon),
    )
    return res


@pytest.mark.parametrize("speed", [0.4, 1.0])
def test_lawnmower_covers_every_free_cell_within_its_expected_time(speed):
    grid = gv.Grid.square(10.0, 50)
    res = coverage_case(gv.Box(grid), speed)
    widths = np.array([sweep_width(s, speed, 1.0) for s in TEAM])
    assert widths.min() < 2.5  # several lanes per strip: the test means something
    reach = np.sqrt((widths / 2) ** 2 + (speed / 2) ** 2) + 1e-9
    cells = grid.points()
    covered = np.zeros(len(cells), dtype=bool)
    for i in range(len(TEAM)):
        d = np.linalg.norm(cells[:, None, :] - res.positions[None, :, i, :], axis=2)
        covered |= d.min(axis=1) <= reach[i]
    assert covered.all(), f"{(~covered).sum()} cells never within half a sweep width"
    # Moving at the speed, never faster.
    steps = np.linalg.norm(np.diff(res.positions, axis=0), axis=2)
    assert steps.max() <= speed + 1e-9


def test_lawnmower_lanes_are_clipped_around_holes():
    grid = gv.Grid.square(10.0, 50)
    dom = HoleDomain(grid, [3.0, 3.0], [7.0, 6.0])
    widths = np.array([sweep_width(s, 0.5, 1.0) for s in TEAM])
    routes = lawnmower_routes(dom, np.array(START), widths, np.full(3, 0.5))
    for r in routes:
        assert dom.contains(r).all()
        # The lanes are flown in pairs of run ends: every lane run's middle is free.
        mids = (r[0::2] + r[1::2]) / 2
        assert dom.contains(mids).all()
    res = gv.simulate(
        dom,
        START,
        TEAM,
        dom.restrict("phi0", grid.uniform()),
        strategy=Lawnmower(speed=0.5),
        target=0.0,
        max_time=40,
    )
    assert dom.contains(res.positions.reshape(-1, 2)).all()
    assert res.pos_final > 0.9


def test_baselines_resume_from_checkpoints_exactly(tmp_path):
    grid = gv.Grid.square(10.0, 30)
    for strategy in (Lawnmower(), ExpandingSquare(shared=True), RandomWalk(seed=5), Greedy()):
        opts = gv.SimulationOptions(
            strategy=strategy, control=gv.Saturated(0.5, 0.7), target=0.0, max_time=12
        )
        whole = gv.Simulation(grid, START, TEAM, grid.uniform(), options=opts).run()
        first = gv.Simulation(grid, START, TEAM, grid.uniform(), options=opts)
        for _ in range(5):
            first.step()
        first.save_checkpoint(tmp_path / "c.npz")
        again = gv.Simulation(grid, START, TEAM, grid.uniform(), options=opts)
        again.restore(tmp_path / "c.npz")
        rest = again.run()
        np.testing.assert_array_equal(rest.positions, whole.positions, err_msg=strategy.name)
        np.testing.assert_array_equal(rest.removed, whole.removed)
        back = gv.SimulationOptions.from_dict(whole.settings)
        assert back.strategy == strategy


def test_random_walk_is_seeded_and_keeps_speed():
    grid = gv.Grid.square(10.0, 30)
    runs = [
        gv.simulate(
            grid,
            START,
            TEAM,
            grid.uniform(),
            strategy=RandomWalk(speed=0.8, seed=s),
            target=0.0,
            max_time=30,
        )
        for s in (1, 1, 2)
    ]
    np.testing.assert_array_equal(runs[0].positions, runs[1].positions)
    assert not np.array_equal(runs[0].positions, runs[2].positions)
    steps = np.linalg.norm(np.diff(runs[0].positions, axis=0), axis=2)
    np.testing.assert_allclose(steps, 0.8, rtol=1e-9)


def test_a_baseline_without_a_speed_says_so():
    grid = gv.Grid.square(10.0, 20)
    with pytest.raises(ValueError, match="needs a speed"):
        gv.simulate(grid, START, TEAM, grid.uniform(), strategy="lawnmower")


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), speed=st.floats(0.2, 1.5))
def test_greedy_never_removes_less_than_staying_or_a_full_step_it_tries(seed, speed):
    """Greedy tries staying put and a full step along each of its headings, then
    refines the best by a compass search that only takes improvements: it never
    removes less than any of those moves. (Not less than any move within reach: a
    partial step can beat the search, as seed 0, speed 0.625 and a step of 0.35 along
    x do, which an earlier form of this test claimed it could not.)"""
    from gvsearch.strategies._baselines import _directions

    rng = np.random.default_rng(seed)
    grid = gv.Grid.square(8.0, 32)
    phi = mixture(grid, rng)
    team = [gv.GaussianSensor(rng.uniform(0.3, 0.95), rng.uniform(0.1, 2.0))]
    p0 = rng.uniform(0.5, 7.5, size=(1, 2))
    greedy_strategy = Greedy(speed=speed)
    opts = gv.SimulationOptions(strategy=greedy_strategy, target=0.0, max_time=3)
    greedy = gv.Simulation(grid, p0, team, phi, options=opts)
    greedy.step()
    best = greedy.result().objective[-1]
    for v in np.concatenate([[[0.0, 0.0]], speed * _directions(2, greedy_strategy.directions)]):
        other = gv.Simulation(grid, p0, team, phi, options=opts.replace(strategy="hcds"))
        other.step(velocities=[v])
        tried = other.result().objective[-1]
        assert best >= tried - 1e-9 * abs(tried), v
    assert np.linalg.norm(greedy.positions - p0) <= speed + 1e-9


# ---------------------------------------------------------------------- scenarios, compare

SCENARIO = """
name = "tiny"
[domain]
lower = [0.0, 0.0]
upper = [10.0, 10.0]
cells = [30, 30]
[[agents]]
position = [1.0, 1.0]
sensor = { kind = "gaussian", k = 0.8, alpha = 0.6 }
[[agents]]
position = [1.5, 1.0]
sensor = { kind = "gaussian", k = 0.6, alpha = 0.2 }
[strategy]
name = "random"
seed = 3
turn = 0.2
detection = "independent"
max_time = 15
[control]
law = "saturated"
max_speed = 0.7
"""


def test_scenarios_take_baselines_and_their_parameters(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO)
    sc = gv.load_scenario(path)
    opts = sc.options()
    assert opts.strategy == RandomWalk(seed=3, turn=0.2) and opts.detection == "independent"
    path.write_text(sc.to_toml())
    assert gv.load_scenario(path).options() == opts
    data = sc.model_dump(mode="json")
    for key, value, message in (
        ("turn", -1.0, r"strategy: random parameters: turn must be"),
        ("spin", 1.0, r"strategy.spin: unknown key"),
        ("detection", "both", r"strategy.detection: Input should be 'owner' or 'independent'"),
    ):
        bad = {**data, "strategy": {**data["strategy"], key: value}}
        with pytest.raises(ScenarioError, match=message):
            from_dict(bad)


def test_compare_writes_the_table_figure_and_run_folders(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO)
    out = tmp_path / "cmp"
    r = CliRunner().invoke(
        app,
        [
            "compare",
            str(path),
            "--out",
            str(out),
            "--strategies",
            "hcds,lawnmower,random",
            "--replicates",
            "3",
            "--quiet",
        ],
    )
    assert r.exit_code == 0, r.output
    with (out / "compare.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [row["strategy"] for row in rows] == ["hcds", "lawnmower", "random"]
    assert list(rows[0])[:7] == [
        "strategy",
        "pos_final",
        "t50",
        "t90",
        "expected_time_to_find",
        "distance",
        "searches",
    ]
    rand = rows[2]
    assert rand["runs"] == "3" and float(rand["pos_final_lo"]) <= float(rand["pos_final"])
    assert rows[0]["pos_final_lo"] == ""  # deterministic: one run, no interval
    for row in rows:
        sub = out / row["strategy"]
        res = gv.SearchResult.load(sub / "result.nc")
        assert res.strategy == row["strategy"]
        summary = json.loads((sub / "summary.json").read_text())
        if row["strategy"] != "random":
            assert summary["pos_final"] == pytest.approx(float(row["pos_final"]))
        with (sub / "uncertainty.csv").open() as fh:
            assert "pos" in next(csv.reader(fh))
        assert gv.load_scenario(sub / "scenario.toml").strategy.name == row["strategy"]
    assert (out / "compare.png").stat().st_size > 0
    assert "wins" in (out / "compare.md").read_text()


def test_compare_refuses_a_team_without_speed(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO.replace('law = "saturated"\nmax_speed = 0.7', 'law = "proportional"'))
    with pytest.raises(ValueError, match="no speed limit"):
        compare(path, strategies=["lawnmower"])
    cmp = compare(path, strategies=["hcds", "lawnmower"], speed=0.5, horizon=5)
    np.testing.assert_array_equal(cmp.speeds, [0.5, 0.5])
    steps = np.linalg.norm(np.diff(cmp.runs[0].results[0].positions, axis=0), axis=2)
    assert steps.max() <= 0.5 + 1e-9  # HCDS under the same speed limit


def test_targets_command_agrees(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO)
    r = CliRunner().invoke(
        app, ["targets", str(path), "--n", "4000", "--out", str(tmp_path / "t.csv")]
    )
    assert r.exit_code == 0, r.output
    assert "agree" in r.output
    with (tmp_path / "t.csv").open() as fh:
        assert next(csv.reader(fh)) == ["time", "pos", "found", "found_lo", "found_hi"]


def test_sweep_summaries_count_censored_runs_at_their_horizon():
    pd = pytest.importorskip("pandas")
    from gvsearch.studies._stats import summarize

    table = pd.DataFrame(
        {
            "status": ["ok", "ok", "ok", "failed"],
            "time_to_target": [10.0, math.nan, 20.0, math.nan],
            "t90": [5.0, math.nan, math.nan, math.nan],
            "final_time": [10.0, 60.0, 20.0, math.nan],
            "n_searches": [10, 60, 20, 0],
        }
    )
    rows = summarize(table, []).set_index("metric")
    ttt = rows.loc["time_to_target"]
    assert (ttt["count"], ttt["reached"], ttt["failed"]) == (3, 2, 1)
    assert ttt["mean"] == pytest.approx(30.0)  # restricted mean: the censored run at 60
    t90 = rows.loc["t90"]
    assert (t90["count"], t90["reached"]) == (3, 1)
    assert t90["mean"] == pytest.approx((5 + 60 + 20) / 3)


def test_compare_follows_the_output_folder_rules(tmp_path):
    from gvsearch._io import OutputError

    path = tmp_path / "s.toml"
    path.write_text(SCENARIO)
    theirs = tmp_path / "theirs"
    theirs.mkdir()
    (theirs / "notes.txt").write_text("mine")
    with pytest.raises(OutputError, match="did not write"):
        compare(path, theirs, strategies=["hcds"], horizon=3)
    assert sorted(p.name for p in theirs.iterdir()) == ["notes.txt"]
    out = tmp_path / "cmp"
    compare(path, out, strategies=["hcds"], horizon=3)
    with pytest.raises(FileExistsError, match="pass --overwrite"):
        compare(path, out, strategies=["hcds"], horizon=3)
    (out / "notes.txt").write_text("mine")
    compare(path, out, strategies=["hcds"], horizon=3, overwrite=True)
    assert (out / "notes.txt").read_text() == "mine"  # a user's file survives --overwrite
    assert json.loads((out / ".gvsearch-manifest.json").read_text())["kind"] == "compare"


@pytest.mark.parametrize("name", ["lawnmower", "expanding_square", "random", "greedy"])
def test_baselines_in_an_area_go_where_they_steer_not_to_the_centroids(name):
    # In an L-shaped (non-convex) area the default waypoints, the generalized
    # centroids, would bend each step toward them; a baseline's step follows its own
    # velocity wherever the straight step is free (it is, away from the corner).
    import copy

    from gvsearch.strategies._baselines import ExpandingSquare, Greedy, Lawnmower, RandomWalk

    strategy = {
        "lawnmower": Lawnmower(speed=3.0),
        "expanding_square": ExpandingSquare(speed=3.0),
        "random": RandomWalk(speed=3.0, seed=1),
        "greedy": Greedy(speed=3.0),
    }[name]
    outline = [(0, 0), (200, 0), (200, 80), (80, 80), (80, 200), (0, 200)]
    area = gv.Area.from_polygon(outline, cell=4.0)
    team = [gv.GaussianSensor.from_range(k=0.9, half_range=15.0)] * 2
    pos = np.array([[20.0, 20.0], [40.0, 150.0]])
    phi = area.restrict("phi", area.grid.uniform())
    options = gv.SimulationOptions(strategy=strategy, dt=1.0, target=0.0, max_time=10.0)
    sim = gv.Simulation(area, pos, team, phi, options=options)
    for _ in range(4):
        before = sim.positions.copy()
        # The velocities the step will compute, from a copy of the strategy's state.
        u = sim.strategy.velocities(sim, copy.deepcopy(sim.state))
        sim.step()
        moved = sim.positions - before
        length = np.linalg.norm(moved, axis=1)
        cos = np.sum(moved * u, axis=1) / np.maximum(length * np.linalg.norm(u, axis=1), 1e-300)
        assert np.all((length < 1e-9) | (cos > 0.999)), (moved, u)
