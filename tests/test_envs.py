"""The learning environment: PettingZoo and Gymnasium API checks, the HCDS expert
against simulate, rewards, observations, seeds."""

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pettingzoo")
pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test, parallel_seed_test

import gvsearch as gv
from gvsearch.envs import ENVIRONMENTS, JointEnv, SearchEnv, make, policies
from gvsearch.envs._observe import CropSampler, neighbor_table
from gvsearch.scenarios import from_dict
from gvsearch.strategies import STRATEGIES, Strategy

ROOT = Path(__file__).resolve().parents[1]
# The paper's cases, a range-limited case and a 3-D case.
CASES = ["paper_case1", "paper_case2", "paper_case3", "range_limited", "search_3d"]


def small_scenario(**agents):
    """Three agents on a 40 x 40 grid with a bump density: quick episodes."""
    return from_dict(
        {
            "domain": {"lower": [0.0, 0.0], "upper": [10.0, 10.0], "cells": [40, 40]},
            "density": {
                "kind": "gaussian_mixture",
                "floor": 0.2,
                "components": [{"mean": [6.0, 6.0], "sigma": 2.0, "weight": 0.8}],
            },
            "agents": agents.get(
                "agents",
                [
                    {
                        "position": [1.0, 1.0],
                        "sensor": {"kind": "gaussian", "k": 0.8, "alpha": 0.3},
                    },
                    {
                        "position": [9.0, 1.0],
                        "sensor": {"kind": "gaussian", "k": 0.6, "alpha": 0.1},
                    },
                    {
                        "position": [5.0, 9.0],
                        "sensor": {"kind": "gaussian", "k": 0.9, "alpha": 0.5},
                    },
                ],
            ),
            "strategy": {"name": "hcds", "target": 0.05, "max_time": 200},
            "control": {"law": "saturated", "gain": 0.5, "max_speed": 1.0},
        }
    )


# ---------------------------------------------------------------------- the APIs


@pytest.mark.parametrize("name", CASES)
def test_parallel_api(name):
    parallel_api_test(make(name, max_steps=12), num_cycles=12)


@pytest.mark.parametrize("name", CASES)
def test_parallel_seed(name):
    parallel_seed_test(lambda: make(name, max_steps=5), num_cycles=5)


@pytest.mark.parametrize("name", CASES)
def test_gymnasium_check_env(name):
    env = JointEnv(make(name, max_steps=5, render_mode="rgb_array"))
    check_env(env, skip_render_check=name != "paper_case1")


def test_discrete_and_range_limited_comm_api():
    parallel_api_test(SearchEnv(small_scenario(), discrete=True, comm_range=3.0), num_cycles=20)
    check_env(JointEnv(SearchEnv(small_scenario(), discrete=True, max_steps=5)))


def test_bundled_scenarios_are_the_examples():
    data = ROOT / "src" / "gvsearch" / "envs" / "data"
    for name, file in ENVIRONMENTS.items():
        same = (data / file).read_bytes() == (ROOT / "examples" / file).read_bytes()
        assert same, f"{name}: copy examples/{file} to src/gvsearch/envs/data/ again"
    assert sorted(p.name for p in data.glob("*.toml")) == sorted(ENVIRONMENTS.values())


def test_from_scenario_path_and_object_agree():
    a = SearchEnv.from_scenario(ROOT / "examples" / "range_limited.toml", crop_size=5)
    b = SearchEnv.from_scenario(gv.load_scenario(ROOT / "examples" / "range_limited.toml"))
    oa, _ = a.reset(seed=1)
    ob, _ = b.reset(seed=1)
    assert oa["agent_2"]["crop"].shape == (5, 5)
    assert np.array_equal(oa["agent_2"]["position"], ob["agent_2"]["position"])


# ---------------------------------------------------------------------- the HCDS expert


LAKE = ROOT / "examples" / "areas" / "lake_bled.toml"


def _env(name):
    if name == "lake_bled":  # an area: shore and keep-out zones
        return SearchEnv(gv.load_scenario(LAKE), randomize=False)
    return make(name, randomize=False)


@pytest.mark.parametrize(
    "name", ["paper_case1", "range_limited", "search_3d", "saturated", "lake_bled"]
)
def test_hcds_policy_reproduces_simulate(name):
    env = _env(name)
    sc = env.scenario
    ref = gv.simulate(
        sc.space(),
        sc.positions(),
        sc.sensors(),
        sc.initial_density(),
        strategy="hcds",
        control=sc.control_law(),
        dt=sc.strategy.dt,
        target=sc.strategy.target,
        max_time=sc.strategy.max_time,
        save_phi="none",
    )
    ev = policies.evaluate(env, policies.HCDS(), episodes=1, seed=0)
    got = env.simulation.result()
    assert got.positions.shape == ref.positions.shape
    np.testing.assert_allclose(got.positions, ref.positions, rtol=0, atol=1e-12)
    # POS from the reference's own record of the density: 1 - mean(t) / mean(0).
    pos_ref = 1.0 - ref.mean_uncertainty / ref.mean_uncertainty[0]
    np.testing.assert_allclose(ev.pos[0], pos_ref, rtol=0, atol=1e-12)
    assert ev.terminated[0] and ev.pos[0][-1] >= env.pos_target - 1e-12
    # Team returns add up to the POS reached.
    assert ev.team_returns[0] == pytest.approx(ev.pos[0][-1], abs=1e-12)


def test_strategy_policy_by_name_is_the_hcds_expert():
    env = SearchEnv(small_scenario())
    a = policies.evaluate(env, policies.StrategyPolicy("hcds"), episodes=1)
    b = policies.evaluate(env, policies.HCDS(), episodes=1)
    assert np.array_equal(a.pos[0], b.pos[0])


def test_registered_strategy_becomes_a_policy(monkeypatch):
    class Stay(Strategy):
        """A strategy that never moves."""

        name = "stay"

        def velocities(self, sim, state):
            return np.zeros_like(sim.positions)

    monkeypatch.setitem(STRATEGIES, "stay", Stay)
    env = SearchEnv(small_scenario(), max_steps=4)
    start = env.reset(seed=0)[0]["agent_1"]["position"]
    assert policies.Stay is policies.Stay  # one class per strategy, made once
    ev = policies.evaluate(env, policies.Stay(), episodes=1)
    assert np.array_equal(env.simulation.positions[1].astype(np.float32), start)
    # Searching from the same spot: every search removes the same fraction of what is left.
    gains = np.diff(ev.pos[0])
    assert np.all(gains[1:] < gains[:-1])
    with pytest.raises(AttributeError, match="Lawnmowerz"):
        _ = policies.Lawnmowerz
    with pytest.raises(ValueError, match="'nope'"):
        policies.StrategyPolicy("nope")


def test_experts_beat_random():
    env = SearchEnv(small_scenario(), max_steps=30, pos_target=0.99)
    scores = {
        name: policies.evaluate(env, pol, episodes=1, seed=0).pos[0][-1]
        for name, pol in [
            ("hcds", policies.HCDS()),
            ("hsds", policies.HSDS()),
            ("random", policies.Random()),
        ]
    }
    assert scores["hcds"] > scores["random"] and scores["hsds"] > scores["random"]


def test_hsds_steers_toward_the_frozen_density():
    # A first HSDS action goes to the centroids of phi0, like HCDS; later ones differ
    # from HCDS while the deployment lasts (HCDS chases the searched density).
    env = SearchEnv(small_scenario(), max_steps=6)
    obs, _ = env.reset(seed=0)
    hs, hc = policies.HSDS(tolerance=1e-9), policies.HCDS()
    hs.reset(env)
    hc.reset(env)
    first_hs, first_hc = hs(env, obs), hc(env, obs)
    assert all(np.array_equal(first_hs[a], first_hc[a]) for a in env.agents)
    obs, *_ = env.step(first_hs)
    sim = env.simulation
    frozen = gv.centroids(
        sim.domain,
        sim.positions,
        sim.team.sensors,
        sim.domain.restrict("phi0", env.scenario.initial_density()),
    )[1]
    want = sim.control.velocity(sim.positions, frozen)
    act = hs(env, obs)
    np.testing.assert_allclose(np.stack([act[a] for a in env.possible_agents]), want)
    assert not np.allclose(want, sim.control.velocity(sim.positions, sim.current.centroids))


# ---------------------------------------------------------------------- reward and episodes


def test_team_reward_is_the_pos_gain_and_shares_add_up():
    team = SearchEnv(small_scenario(), max_steps=8)
    share = SearchEnv(small_scenario(), max_steps=8, reward="share")
    team.reset(seed=0)
    share.reset(seed=0)
    rng = np.random.default_rng(0)
    phi0 = team.simulation.phi.copy()
    last = 0.0
    while team.agents:
        act = {a: rng.uniform(-1, 1, 2) for a in team.agents}
        _, rt, *_ = team.step(act)
        _, rs, *_ = share.step(act)
        phi = team.simulation.phi
        assert 1.0 - phi.sum() / phi0.sum() == pytest.approx(team.pos, abs=1e-15)
        assert all(r == pytest.approx(team.pos - last, abs=1e-15) for r in rt.values())
        assert sum(rs.values()) == pytest.approx(team.pos - last, abs=1e-12)
        assert min(rs.values()) >= 0
        # The share of agent i is what the search removed in its own cell.
        labels = share.simulation.current.partition.labels
        assert (rs["agent_0"] > 0) == bool(np.any(labels == 0))
        last = team.pos


def test_termination_at_pos_target_and_truncation():
    env = SearchEnv(small_scenario(), pos_target=0.5)
    ev = policies.evaluate(env, policies.HCDS(), episodes=1)
    curve = ev.pos[0]
    assert ev.terminated[0] and curve[-1] >= 0.5 - 1e-12 and curve[-2] < 0.5
    env = SearchEnv(small_scenario(), max_steps=3, pos_target=0.999)
    env.reset(seed=0)
    for k in range(3):
        _, _, term, trunc, _ = env.step({a: np.zeros(2) for a in env.agents})
        assert not any(term.values())
        assert all(trunc.values()) == (k == 2)
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_speed_limits_hold_and_positions_stay_inside():
    env = SearchEnv(small_scenario(), max_steps=5)
    env.reset(seed=0)
    before = env.simulation.positions.copy()
    env.step({a: np.array([-50.0, 0.0]) for a in env.agents})
    step = np.linalg.norm(env.simulation.positions - before, axis=1)
    assert np.all(step <= 1.0 + 1e-12)  # max_speed 1, dt 1
    assert np.all(env.simulation.positions >= 0)


def test_an_area_keeps_its_agents_and_density_inside():
    env = SearchEnv(gv.load_scenario(LAKE), max_steps=30)
    env.reset(seed=3)
    sim = env.simulation
    area = env.scenario.space()
    outside = ~area.mask
    spaces = {a: env.action_space(a) for a in env.agents}
    for i, space in enumerate(spaces.values()):
        space.seed(7 + i)
    while env.agents:
        env.step({a: spaces[a].sample() for a in env.agents})
        assert np.all(area.contains(sim.positions))
        assert not sim.phi[outside].any()
        assert np.all(sim.current.partition.labels[outside] == -2)


def test_discrete_moves():
    env = SearchEnv(small_scenario(), discrete=True, discrete_speed=0.5)
    assert env.action_space("agent_0").n == 9
    env.reset(seed=0)
    before = env.simulation.positions.copy()
    # 8 = (+1, +1): a diagonal at the move speed; 4 = stay.
    env.step({"agent_0": 8, "agent_1": 4, "agent_2": 1})
    moved = env.simulation.positions - before
    np.testing.assert_allclose(moved[0], [0.5 / np.sqrt(2)] * 2)
    np.testing.assert_allclose(moved[1], [0.0, 0.0])
    np.testing.assert_allclose(moved[2], [-0.5, 0.0])
    assert make("search_3d", discrete=True).action_space("agent_0").n == 27
    with pytest.raises(ValueError, match="agent_0"):
        env.step({"agent_0": 9, "agent_1": 4, "agent_2": 4})
    ev = policies.evaluate(SearchEnv(small_scenario(), discrete=True), policies.HCDS())
    assert ev.pos[0][-1] > 0.5


def test_seeds_redraw_random_scenarios_only():
    def run(env, seed):
        ev = policies.evaluate(env, policies.Random(), episodes=1, seed=seed)
        return env.simulation.result().positions, ev.pos[0]

    env = make("search_3d", max_steps=4)  # generated agents: random positions and sensors
    p1, c1 = run(env, 5)
    p2, c2 = run(env, 5)
    p3, _ = run(env, 6)
    assert np.array_equal(p1, p2) and np.array_equal(c1, c2)
    assert not np.allclose(p1[0], p3[0])
    fixed = make("search_3d", max_steps=4, randomize=False)
    q1, _ = run(fixed, 5)
    assert np.array_equal(q1[0], fixed.scenario.positions())
    # A scenario with nothing random starts the same whatever the seed.
    paper = make("paper_case1", max_steps=2)
    a, _ = paper.reset(seed=1)
    b, _ = paper.reset(seed=2)
    assert np.array_equal(a["agent_3"]["crop"], b["agent_3"]["crop"])


def test_bad_arguments_name_themselves():
    sc = small_scenario()
    for kwargs, word in [
        ({"crop_size": 0}, "crop_size"),
        ({"reward": "mine"}, "reward"),
        ({"pos_target": 1.5}, "pos_target"),
        ({"max_steps": 0}, "max_steps"),
        ({"comm_range": -1}, "comm_range"),
        ({"render_mode": "human"}, "render_mode"),
    ]:
        with pytest.raises(ValueError, match=word):
            SearchEnv(sc, **kwargs)
    with pytest.raises(ValueError, match="'nope'"):
        make("nope")
    env = SearchEnv(sc)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="missing"):
        env.step({"agent_0": np.zeros(2)})
    with pytest.raises(ValueError, match="shape"):
        env.step({a: np.zeros(3) for a in env.agents})


# ---------------------------------------------------------------------- observations


def test_crop_interpolates_and_is_zero_outside():
    grid = gv.Grid.square(10.0, 50)
    x, y = grid.centers()
    phi = 0.01 * x + 0.02 * y + 0.1 + 0 * (x + y)  # linear: bilinear sampling is exact
    crops = CropSampler(grid, 5, 2.0)(phi, np.array([[5.0, 5.0], [0.3, 9.9]]))
    ticks = -1.0 + (np.arange(5) + 0.5) * 0.4
    want = 0.01 * (5.0 + ticks[:, None]) + 0.02 * (5.0 + ticks[None, :]) + 0.1
    np.testing.assert_allclose(crops[0], want, rtol=1e-6)
    # Samples beyond the box read 0; inside it (past the last cell centre) the edge value.
    corner = crops[1]
    xs, ys = 0.3 + ticks, 9.9 + ticks
    outside = (xs[:, None] < 0) | (ys[None, :] > 10)
    assert np.all(corner[outside] == 0) and np.all(corner[~outside] > 0)


def test_crop_3d_matches_the_grid_at_cell_centres():
    grid = gv.Grid([0, 0, 0], [4, 4, 2], (8, 8, 4))
    phi = np.random.default_rng(0).random(grid.shape)
    # A crop whose samples fall on cell centres reads the cells themselves.
    sampler = CropSampler(grid, 3, 1.5)
    centre = np.array([[1.75, 2.25, 0.75]])
    got = sampler(phi, centre)[0]
    np.testing.assert_allclose(got, phi[2:5, 3:6, 0:3], rtol=1e-6)


def test_neighbors_within_range_nearest_first():
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 3.0], [10.0, 10.0]])
    params = np.arange(12.0).reshape(4, 3)
    table, present = neighbor_table(pos, params, comm_range=5.0, max_neighbors=3)
    assert present[0].tolist() == [1, 1, 0]
    np.testing.assert_allclose(table[0, 0], [1.0, 0.0, 3, 4, 5])
    np.testing.assert_allclose(table[0, 1], [0.0, 3.0, 6, 7, 8])
    assert np.all(table[0, 2] == 0)
    assert present[3].tolist() == [0, 0, 0]
    env = SearchEnv(small_scenario(), comm_range=1.0, max_neighbors=2)
    obs, _ = env.reset(seed=0)
    assert obs["agent_0"]["neighbors"].shape == (2, 5)
    assert obs["agent_0"]["neighbor_mask"].tolist() == [0, 0]


def test_state_and_render():
    env = SearchEnv(small_scenario(), render_mode="rgb_array")
    env.reset(seed=0)
    env.step({a: np.ones(2) for a in env.agents})
    state = env.state()
    assert state in env.state_space
    np.testing.assert_allclose(state[: env.grid.n_cells], env.simulation.phi.ravel(), rtol=1e-6)
    np.testing.assert_allclose(state[env.grid.n_cells :], env.simulation.positions.ravel())
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 10
    env3 = make("search_3d", render_mode="rgb_array")  # 3-D: the paths, x-y projected
    env3.reset(seed=0)
    assert env3.render().shape[2] == 3
    assert SearchEnv(small_scenario()).render() is None


def test_docs_example_runs(tmp_path, monkeypatch):
    import re

    text = (ROOT / "docs" / "envs.md").read_text()
    example = text.split("## Example")[1]
    code = re.findall(r"```python\n(.*?)```", example, flags=re.S)[0]
    assert len(code.strip().splitlines()) <= 22
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(code, "docs/envs.md", "exec"), namespace)
    assert (tmp_path / "pos_curves.png").stat().st_size > 0
    curves = {line.get_label(): line.get_ydata() for line in namespace["ax"].get_lines()[:3]}
    hcds = next(v for k, v in curves.items() if k.startswith("HCDS"))
    rand = next(v for k, v in curves.items() if k.startswith("random"))
    assert hcds[-1] >= namespace["env"].pos_target - 1e-12 and len(hcds) < len(rand)
