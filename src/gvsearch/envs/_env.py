"""A PettingZoo ``ParallelEnv`` over a gvsearch scenario: move, then search, every step.

The environment owns a :class:`~gvsearch.Simulation` of the scenario under HCDS, whose
rhythm is the environment's: each :meth:`SearchEnv.step` drives the agents with the
given velocities (scaled down to the control law's speed limits), keeps them inside the
domain, and searches at the new positions with the scenario's detection rule. The pass,
the search update and the bookkeeping are the Simulation's; this module adds spaces,
observations, rewards and episodes.
"""

from __future__ import annotations

import copy
import dataclasses
import os
from pathlib import Path
from typing import Any, ClassVar, Literal

import gymnasium
import numpy as np
from numpy.typing import NDArray
from pettingzoo import ParallelEnv  # type: ignore[import-untyped]

from ..core._sensors import GaussianSensor, Sensor
from ..scenarios import Scenario, load_scenario
from ..strategies import HCDS, Simulation
from ._observe import CropSampler, neighbor_table

__all__ = ["SearchEnv"]

Reward = Literal["team", "share"]
#: Sensor parameters in observations: k, alpha, radius (the domain's diameter when unlimited).
N_SENSOR_PARAMS = 3
#: alpha may reach 1e100; observations are float32 and say "at least this" beyond it.
ALPHA_MAX = float(np.finfo(np.float32).max)


def _sensor_params(sensors: tuple[Sensor, ...], diameter: float) -> NDArray[np.float64]:
    rows = []
    for i, s in enumerate(sensors):
        if not isinstance(s, GaussianSensor):
            raise ValueError(
                f"agent {i}: SearchEnv observes Gaussian sensors (k, alpha, radius), "
                f"got {type(s).__name__}"
            )
        # No cell is farther than the diameter: an unlimited sensor has that range.
        radius = diameter if s.radius is None else min(s.radius, diameter)
        rows.append([s.k, min(s.alpha, ALPHA_MAX), radius])
    return np.array(rows, dtype=np.float64)


def _moves(ndim: int) -> NDArray[np.float64]:
    """Unit directions of the discrete actions: {-1, 0, 1}^d normalized; the middle stays."""
    grid = np.stack(np.meshgrid(*([[-1.0, 0.0, 1.0]] * ndim), indexing="ij"), axis=-1)
    dirs = grid.reshape(-1, ndim)
    norm = np.linalg.norm(dirs, axis=1)
    return dirs / np.where(norm > 0, norm, 1.0)[:, None]


class SearchEnv(ParallelEnv):
    """A multi-agent search as a PettingZoo ``ParallelEnv``.

    Agents are the scenario's robots, ``"agent_0"``, ``"agent_1"``, ...; an episode
    starts from the scenario's initial positions and density.

    Parameters
    ----------
    scenario : Scenario
        Any gvsearch scenario whose sensors are Gaussian (the scenario's strategy is
        replaced by the environment's move-then-search rhythm, which is HCDS's).
    crop_size : int, default 11
        Samples per axis of the egocentric density crop.
    crop_side : float, optional
        Side length of the crop in grid units; default ``crop_size`` cells of the grid
        (the crop at the grid's own resolution).
    comm_range : float, default inf
        Agents farther apart than this do not see each other.
    max_neighbors : int, optional
        Neighbour rows in each observation (default: all other agents).
    reward : {"team", "share"}, default "team"
        ``"team"``: every agent gets the team's POS gain of the step; ``"share"``: each
        agent gets the part of it removed in its own cell (the shares sum to the gain).
    pos_target : float, optional
        Terminate once POS reaches this; default: the scenario's own stopping rule
        (mean uncertainty at most ``strategy.target``), whose POS is :attr:`pos_target`.
    max_steps : int, optional
        Truncate after this many steps; default: the scenario's ``max_time / dt``.
    discrete : bool, default False
        Actions are the 3^d moves (8 directions and stay in 2-D) at ``discrete_speed``
        instead of velocities.
    discrete_speed : float or sequence of float, optional
        Speed of the discrete moves; default: each agent's speed limit, or, when the
        control law has none, a twentieth of the domain's longest side per unit time.
    randomize : bool, default True
        For scenarios with random parts (generated agents, random mixture densities),
        draw them anew each episode from the seed given to :meth:`reset`; False keeps
        the scenario's own seeds (every episode is the scenario file's).
    render_mode : {"rgb_array"}, optional
    backend : {"numba", "numpy"}, optional
        Pass backend (default: the scenario's).

    Notes
    -----
    POS(t) = 1 - sum(phi_t) / sum(phi_0), the probability that the search has found
    a target distributed as phi_0. Velocities longer than an agent's speed limit are
    scaled down to it (an unlimited law's action box is the domain's diameter per
    unit time: nothing travels farther in one step).
    """

    metadata: ClassVar[dict[str, Any]] = {
        "name": "gvsearch_v0",
        "render_modes": ["rgb_array"],
        "render_fps": 4,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: Scenario,
        *,
        crop_size: int = 11,
        crop_side: float | None = None,
        comm_range: float = np.inf,
        max_neighbors: int | None = None,
        reward: Reward = "team",
        pos_target: float | None = None,
        max_steps: int | None = None,
        discrete: bool = False,
        discrete_speed: float | list[float] | None = None,
        randomize: bool = True,
        render_mode: str | None = None,
        backend: str | None = None,
    ) -> None:
        if not isinstance(scenario, Scenario):
            raise ValueError(f"scenario must be a Scenario, got {type(scenario).__name__}")
        if isinstance(crop_size, bool) or not isinstance(crop_size, int) or crop_size < 1:
            raise ValueError(f"crop_size must be a positive integer, got {crop_size!r}")
        if reward not in ("team", "share"):
            raise ValueError(f"reward must be 'team' or 'share', got {reward!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if not (isinstance(comm_range, int | float) and comm_range > 0):
            raise ValueError(f"comm_range must be a positive number, got {comm_range!r}")
        self.scenario = scenario
        self.grid = scenario.grid()
        grid = self.grid
        n = len(scenario.agent_list())
        d = grid.ndim
        self.n_dims = d
        self.possible_agents = [f"agent_{i}" for i in range(n)]
        self.agents: list[str] = []
        self.render_mode = render_mode
        self.reward_mode: Reward = reward
        self.comm_range = float(comm_range)
        if max_neighbors is None:
            max_neighbors = n - 1
        if isinstance(max_neighbors, bool) or not isinstance(max_neighbors, int):
            raise ValueError(f"max_neighbors must be an integer, got {max_neighbors!r}")
        if max_neighbors < 0:
            raise ValueError(f"max_neighbors must be at least 0, got {max_neighbors}")
        self.max_neighbors = max_neighbors
        side = crop_size * float(np.mean(grid.spacing)) if crop_side is None else crop_side
        if not (isinstance(side, int | float) and np.isfinite(side) and side > 0):
            raise ValueError(f"crop_side must be a positive number, got {crop_side!r}")
        self.crop_side = float(side)
        self._crops = CropSampler(grid, crop_size, self.crop_side)

        overrides: dict[str, Any] = {"strategy": HCDS(), "save_phi": "none"}
        if backend is not None:
            overrides["backend"] = backend
        base = scenario.options(**overrides)
        self._dt = base.dt
        if max_steps is None:
            max_steps = base.n_steps_max
        if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
            raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
        self.max_steps = max_steps
        if pos_target is not None and not (
            isinstance(pos_target, int | float) and 0 < pos_target <= 1
        ):
            raise ValueError(f"pos_target must lie in (0, 1], got {pos_target!r}")
        self._pos_target_given = None if pos_target is None else float(pos_target)
        # The Simulation stops itself neither at a target nor before max_steps: the
        # environment decides termination and truncation.
        self._options = base.replace(target=0.0, max_time=max_steps * base.dt)
        self._scenario_target = base.target
        self._randomize = bool(randomize)

        vmax = base.control.speed_limit(n)
        self._speed_limit = vmax
        bound = np.full(n, grid.diameter / base.dt) if vmax is None else np.asarray(vmax)
        self.discrete = bool(discrete)
        if discrete:
            if discrete_speed is None:
                default = float(np.max(grid.upper - grid.lower)) / 20.0 / base.dt
                speed = np.full(n, default) if vmax is None else np.asarray(vmax, float)
            else:
                speed = np.broadcast_to(np.asarray(discrete_speed, dtype=float), (n,)).copy()
                if not np.all(np.isfinite(speed) & (speed > 0)):
                    raise ValueError(
                        f"discrete_speed must be positive numbers, got {discrete_speed!r}"
                    )
            self._move_speed = speed
            self._move_dirs = _moves(d)
        diameter = grid.diameter
        extent = (grid.upper - grid.lower).astype(np.float32)
        sensor_low = np.zeros(N_SENSOR_PARAMS, dtype=np.float32)
        sensor_high = np.array([1.0, ALPHA_MAX, diameter], dtype=np.float32)
        m = self.max_neighbors
        row_low = np.r_[-extent, sensor_low].astype(np.float32)
        row_high = np.r_[extent, sensor_high].astype(np.float32)
        Box = gymnasium.spaces.Box
        obs_space = gymnasium.spaces.Dict(
            {
                "position": Box(
                    grid.lower.astype(np.float32), grid.upper.astype(np.float32), dtype=np.float32
                ),
                "sensor": Box(sensor_low, sensor_high, dtype=np.float32),
                "crop": Box(0.0, 1.0, shape=self._crops.shape, dtype=np.float32),
                "neighbors": Box(
                    np.broadcast_to(row_low, (m, row_low.size)).copy(),
                    np.broadcast_to(row_high, (m, row_high.size)).copy(),
                    dtype=np.float32,
                ),
                "neighbor_mask": gymnasium.spaces.MultiBinary(m),
            }
        )
        self._obs_spaces: dict[str, gymnasium.spaces.Dict] = {}
        self._act_spaces: dict[str, gymnasium.spaces.Space[Any]] = {}
        for i, agent in enumerate(self.possible_agents):
            # One space object per agent (PettingZoo seeds and compares them by identity).
            self._obs_spaces[agent] = obs_space if i == 0 else _copy_space(obs_space)
            if discrete:
                self._act_spaces[agent] = gymnasium.spaces.Discrete(3**d)
            else:
                b = float(bound[i])
                self._act_spaces[agent] = Box(-b, b, shape=(d,), dtype=np.float64)
        self.observation_spaces = self._obs_spaces
        self.action_spaces = self._act_spaces
        self.state_space = Box(
            np.r_[np.zeros(grid.n_cells), np.tile(grid.lower, n)].astype(np.float32),
            np.r_[np.ones(grid.n_cells), np.tile(grid.upper, n)].astype(np.float32),
            dtype=np.float32,
        )
        self._rng: np.random.Generator | None = None
        self.simulation: Simulation | None = None

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_scenario(
        cls, scenario: Scenario | str | os.PathLike[str], **options: Any
    ) -> SearchEnv:
        """An environment of a scenario object or file; ``options`` as for the class."""
        if isinstance(scenario, str | os.PathLike):
            scenario = load_scenario(Path(scenario))
        return cls(scenario, **options)

    # ------------------------------------------------------------------ spaces

    def observation_space(self, agent: str) -> gymnasium.spaces.Dict:
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> gymnasium.spaces.Space[Any]:
        return self._act_spaces[agent]

    # ------------------------------------------------------------------ episode

    @property
    def random_scenario(self) -> bool:
        """Whether the scenario has parts drawn from a seed (agents or density)."""
        agents = self.scenario.agents
        generated = not isinstance(agents, list) and (
            agents.positions == "random"
            or isinstance(agents.k, list)
            or isinstance(agents.alpha, list)
        )
        return generated or self.scenario.density.kind == "random_mixture"

    def _episode_team(
        self, rng: np.random.Generator | None
    ) -> tuple[NDArray[np.float64], list[Sensor], NDArray[np.float64]]:
        sc = self.scenario
        if rng is None or not self.random_scenario:
            return sc.positions(), sc.sensors(), sc.initial_density()
        agents = sc.agents
        if isinstance(agents, list):
            specs = list(agents)
        else:
            draw = int(rng.integers(2**63))
            specs = agents.model_copy(update={"seed": draw}).expand(sc.space())
        density = sc.density
        if density.kind == "random_mixture":
            draw = int(rng.integers(2**63))
            phi0 = density.model_copy(update={"seed": draw}).field(self.grid, Path.cwd())
        else:
            phi0 = sc.initial_density()
        positions = np.array([a.position for a in specs], dtype=np.float64)
        return positions, [a.sensor.build() for a in specs], phi0

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, dict[str, NDArray[Any]]], dict[str, dict[str, Any]]]:
        """Start an episode; ``seed`` seeds the draw of the scenario's random parts."""
        if seed is not None or self._rng is None:
            self._rng = np.random.default_rng(seed)
        rng = self._rng if self._randomize else None
        positions, sensors, phi0 = self._episode_team(rng)
        # The scenario's space, an area's keep-out zones and shore included: agents move
        # along free paths and the density lives on the area's cells only.
        sim = Simulation(self.scenario.space(), positions, sensors, phi0, options=self._options)
        self.simulation = sim
        self._params = _sensor_params(sim.team.sensors, self.grid.diameter)
        self._sum0 = float(sim.phi.sum())
        self._sum = self._sum0
        # The scenario's rule, as the Simulation writes it: mean uncertainty <= target.
        self._mean_scale = self.grid.cell_volume / sim.domain.volume
        if self._pos_target_given is None:
            self._target_mean = self._scenario_target
        else:
            self._target_mean = (1.0 - self._pos_target_given) * self._sum0 * self._mean_scale
        self.pos_curve = [0.0]
        self.agents = list(self.possible_agents)
        return self._observe(), self._infos()

    @property
    def pos_target(self) -> float:
        """The POS at which episodes terminate."""
        if self._pos_target_given is not None:
            return self._pos_target_given
        self._require()
        return 1.0 - self._scenario_target / (self._sum0 * self._mean_scale)

    @property
    def pos(self) -> float:
        """Probability of success so far, ``1 - sum(phi_t) / sum(phi_0)``."""
        return 0.0 if self._sum0 == 0 else 1.0 - self._sum / self._sum0

    def _require(self) -> Simulation:
        if self.simulation is None:
            raise RuntimeError("call reset() before using the environment")
        return self.simulation

    def _velocities(self, actions: dict[str, Any]) -> NDArray[np.float64]:
        n, d = len(self.possible_agents), self.n_dims
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"actions are missing for agents {missing}")
        if self.discrete:
            idx = np.empty(n, dtype=np.int64)
            for i, agent in enumerate(self.possible_agents):
                a = actions[agent]
                if not self._act_spaces[agent].contains(np.int64(a)):
                    raise ValueError(f"action of {agent} must be a move 0..{3**d - 1}, got {a!r}")
                idx[i] = a
            return self._move_dirs[idx] * self._move_speed[:, None]
        try:
            u = np.array([actions[a] for a in self.possible_agents], dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"actions must be velocities of {d} numbers each") from None
        if u.shape != (n, d):
            raise ValueError(f"each action must be a velocity of shape ({d},), got {u.shape[1:]}")
        return u

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[
        dict[str, dict[str, NDArray[Any]]],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        """Move every agent with its velocity (or move), then search at the new positions."""
        sim = self._require()
        if not self.agents:
            raise RuntimeError("the episode is over: call reset()")
        u = self._velocities(actions)
        before = sim.phi.copy() if self.reward_mode == "share" else None
        sim.step(velocities=u)
        total = float(sim.phi.sum())
        gain = (self._sum - total) / self._sum0 if self._sum0 > 0 else 0.0
        self._sum = total
        self.pos_curve.append(self.pos)
        if before is None:
            rewards = dict.fromkeys(self.agents, gain)
        else:
            labels = sim.current.partition.labels.ravel()
            owned = labels >= 0
            removed = (before - sim.phi).ravel()[owned]
            share = np.bincount(labels[owned], weights=removed, minlength=len(self.agents))
            scale = 1.0 / self._sum0 if self._sum0 > 0 else 0.0
            rewards = {a: float(s) * scale for a, s in zip(self.agents, share)}
        done = total * self._mean_scale <= self._target_mean
        cut = not done and sim.steps >= self.max_steps
        obs, infos = self._observe(), self._infos()
        terms = dict.fromkeys(self.agents, done)
        truncs = dict.fromkeys(self.agents, cut)
        if done or cut:
            self.agents = []
        return obs, rewards, terms, truncs, infos

    # ------------------------------------------------------------------ observations

    def _observe(self) -> dict[str, dict[str, NDArray[Any]]]:
        sim = self._require()
        pos = sim.positions
        crops = self._crops(sim.phi, pos)
        table, present = neighbor_table(pos, self._params, self.comm_range, self.max_neighbors)
        own = pos.astype(np.float32)
        params = self._params.astype(np.float32)
        return {
            agent: {
                "position": own[i],
                "sensor": params[i],
                "crop": crops[i],
                "neighbors": table[i],
                "neighbor_mask": present[i],
            }
            for i, agent in enumerate(self.possible_agents)
        }

    def _infos(self) -> dict[str, dict[str, Any]]:
        sim = self._require()
        info = {"pos": self.pos, "time": sim.time}
        return {agent: dict(info) for agent in self.possible_agents}

    def state(self) -> NDArray[np.float32]:
        """The global density (C order, ``grid.n_cells`` values), then all positions.

        Shape ``(grid.n_cells + n_agents * n_dims,)``, float32: for centralized critics.
        """
        sim = self._require()
        return np.concatenate([sim.phi.ravel(), sim.positions.ravel()]).astype(np.float32)

    # ------------------------------------------------------------------ rendering

    def render(self) -> NDArray[np.uint8] | None:
        """An RGB image (H, W, 3) of the density, cells and agents; 3-D: the paths."""
        if self.render_mode is None:
            return None
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        from ..figures import plot_phi, plot_trajectories

        sim = self._require()
        res = sim.result()
        fig = Figure(figsize=(5.5, 5), dpi=80)
        canvas = FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        if self.grid.ndim == 2:
            # The environment keeps no density snapshots: hand the figure the first and
            # the current one.
            res = dataclasses.replace(
                res,
                snapshot_time=np.array([0.0, sim.time]),
                phi_snapshots=np.stack([res.phi_snapshots[0], sim.phi.astype(np.float32)]),
            )
            plot_phi(res, ax=ax)
            ax.set_title(f"t = {sim.time:g}, POS = {self.pos:.3f}")
        else:
            plot_trajectories(res, ax=ax)
        canvas.draw()
        return np.asarray(canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        self.simulation = None


def _copy_space(space: gymnasium.spaces.Dict) -> gymnasium.spaces.Dict:
    return copy.deepcopy(space)
