"""Expert and baseline policies for :class:`SearchEnv`, and their evaluation.

The experts are privileged: like a teacher in imitation learning, they read the
environment's simulation (positions, density, the last pass's centroids) rather than
the agents' partial observations. :class:`Random` uses only the action spaces.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..core import centroids
from ..strategies import STRATEGIES, Strategy
from ._env import SearchEnv

__all__ = ["HCDS", "HSDS", "Evaluation", "Policy", "Random", "StrategyPolicy", "evaluate"]

Actions = dict[str, Any]


class Policy(ABC):
    """Maps the environment's current observations (or its state) to joint actions."""

    def reset(self, env: SearchEnv, seed: int | None = None) -> None:  # noqa: B027 - hook
        """Called after every ``env.reset``; per-episode state starts here."""

    @abstractmethod
    def act(self, env: SearchEnv, observations: dict[str, Any]) -> Actions:
        """One action per live agent."""

    def __call__(self, env: SearchEnv, observations: dict[str, Any]) -> Actions:
        return self.act(env, observations)


def _to_actions(env: SearchEnv, u: NDArray[np.float64]) -> Actions:
    """Velocities as the environment's actions (the nearest move in a discrete one)."""
    agents = env.possible_agents
    if not env.discrete:
        return {a: u[i] for i, a in enumerate(agents)}
    dirs = env._move_dirs
    speed = np.linalg.norm(u, axis=1)
    best = np.argmax(u @ dirs.T, axis=1)
    # Stay where a full move would overshoot the wanted step by more than half.
    stay = len(dirs) // 2
    best = np.where(speed < 0.5 * env._move_speed, stay, best)
    return {a: int(best[i]) for i, a in enumerate(agents)}


class StrategyPolicy(Policy):
    """Steer as a registered strategy of :data:`gvsearch.strategies.STRATEGIES` does.

    Parameters
    ----------
    strategy : str or Strategy
        A registered name (``"hcds"``, ``"hsds"``, and the baselines once registered)
        or a strategy object.
    **params
        Parameters of the strategy class, with a name.

    Notes
    -----
    Only the strategy's :meth:`~gvsearch.Strategy.velocities` are used: the
    environment searches every step whatever the strategy would do.
    """

    def __init__(self, strategy: str | Strategy, **params: Any) -> None:
        if isinstance(strategy, Strategy):
            if params:
                raise ValueError("params go with a strategy name, not a strategy object")
            self.strategy = strategy
        elif isinstance(strategy, str) and strategy in STRATEGIES:
            self.strategy = STRATEGIES[strategy](**params)
        else:
            names = ", ".join(repr(n) for n in STRATEGIES)
            raise ValueError(f"strategy must be a Strategy or one of {names}, got {strategy!r}")
        self.name = self.strategy.name
        self._state: dict[str, Any] | None = None

    def reset(self, env: SearchEnv, seed: int | None = None) -> None:
        self._state = self.strategy.start(env._require())

    def act(self, env: SearchEnv, observations: dict[str, Any]) -> Actions:
        sim = env._require()
        if self._state is None:
            self.reset(env)
        assert self._state is not None
        return _to_actions(env, self.strategy.velocities(sim, self._state))


class HCDS(StrategyPolicy):
    """The HCDS expert: every step, the control law toward the current generalized centroids.

    Driving the environment with it reproduces ``gv.simulate(strategy="hcds")`` on the
    same scenario.
    """

    def __init__(self) -> None:
        super().__init__("hcds")


class HSDS(Policy):
    """The HSDS expert's deployment, in an environment that searches every step.

    HSDS holds the density fixed while the agents deploy (Lloyd steps toward the
    generalized centroids of that density) and searches only once every agent is within
    ``tolerance`` of its centroid (or after ``max_deploy_steps``). The environment
    searches every step regardless, so here HSDS means where the team *steers*: toward
    the centroids of the density as it was when the last deployment began, until
    converged; then that density is refreshed from the environment and a new
    deployment starts. It costs one extra pass per step (the centroids of the frozen
    density at the new positions).

    Parameters
    ----------
    tolerance, max_deploy_steps : optional
        Default: the scenario's.
    """

    name = "hsds"

    def __init__(self, tolerance: float | None = None, max_deploy_steps: int | None = None):
        self.tolerance = tolerance
        self.max_deploy_steps = max_deploy_steps
        self._frozen: NDArray[np.float64] | None = None
        self._since = 0

    def reset(self, env: SearchEnv, seed: int | None = None) -> None:
        self._frozen = env._require().phi.copy()
        self._since = 0

    def act(self, env: SearchEnv, observations: dict[str, Any]) -> Actions:
        sim = env._require()
        if self._frozen is None:
            self.reset(env)
        assert self._frozen is not None
        tol = sim.options.tolerance if self.tolerance is None else self.tolerance
        cap = (
            sim.options.max_deploy_steps
            if self.max_deploy_steps is None
            else (self.max_deploy_steps)
        )
        pos = sim.positions
        if self._since == 0:
            target = sim.current.centroids  # the frozen density is the current one
        else:
            backend: Any = sim.options.backend  # validated by SimulationOptions
            _, target = centroids(sim.domain, pos, sim.team.sensors, self._frozen, backend=backend)
        converged = bool(np.all(np.linalg.norm(pos - target, axis=1) <= tol))
        if self._since > 0 and (converged or (cap is not None and self._since >= cap)):
            self._frozen = sim.phi.copy()
            target = sim.current.centroids
            self._since = 0
        self._since += 1
        return _to_actions(env, sim.control.velocity(pos, target))


class Random(Policy):
    """Uniformly random actions from each agent's action space.

    Parameters
    ----------
    seed : int, optional
        Seed of the first episode; :meth:`reset` with a seed reseeds.
    """

    name = "random"

    def __init__(self, seed: int | None = None) -> None:
        self._rng = np.random.default_rng(seed)

    def reset(self, env: SearchEnv, seed: int | None = None) -> None:
        if seed is not None:
            self._rng = np.random.default_rng(seed)

    def act(self, env: SearchEnv, observations: dict[str, Any]) -> Actions:
        out: Actions = {}
        for agent in env.agents:
            space = env.action_space(agent)
            if env.discrete:
                out[agent] = int(self._rng.integers(space.n))  # type: ignore[attr-defined]
            else:
                out[agent] = self._rng.uniform(space.low, space.high)  # type: ignore[attr-defined]
        return out


@dataclass(frozen=True)
class Evaluation:
    """Episodes of one policy.

    Attributes
    ----------
    pos : list of ndarray
        POS after each step of each episode, ``pos[e][t]`` (``pos[e][0] == 0``).
    returns : ndarray of shape (episodes, n_agents)
        Each agent's summed reward per episode.
    team_returns : ndarray of shape (episodes,)
        The POS the team gained per episode (the shares summed, under ``"share"``).
    lengths : ndarray of int, shape (episodes,)
    terminated : ndarray of bool, shape (episodes,)
        Whether the episode reached the POS target (else it was truncated).
    """

    pos: list[NDArray[np.float64]]
    returns: NDArray[np.float64]
    team_returns: NDArray[np.float64]
    lengths: NDArray[np.int64]
    terminated: NDArray[np.bool_]


def evaluate(
    env: SearchEnv, policy: Policy, episodes: int = 1, seed: int | None = 0
) -> Evaluation:
    """Run ``episodes`` episodes of ``policy``; episode ``e`` is reset with ``seed + e``.

    Returns
    -------
    Evaluation
        POS curves, per-agent returns, lengths and how each episode ended.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    if not isinstance(policy, Policy):
        raise ValueError(f"policy must be a Policy, got {type(policy).__name__}")
    agents = env.possible_agents
    curves, returns, lengths, ended = [], np.zeros((episodes, len(agents))), [], []
    for e in range(episodes):
        s = None if seed is None else seed + e
        obs, _ = env.reset(seed=s)
        policy.reset(env, seed=s)
        terminated = False
        while env.agents:
            obs, rewards, terms, _, _ = env.step(policy(env, obs))
            returns[e] += [rewards[a] for a in agents]
            terminated = any(terms.values())
        curves.append(np.asarray(env.pos_curve))
        lengths.append(len(env.pos_curve) - 1)
        ended.append(terminated)
    return Evaluation(
        pos=curves,
        returns=returns,
        team_returns=returns.sum(axis=1) if env.reward_mode == "share" else returns[:, 0],
        lengths=np.asarray(lengths, dtype=np.int64),
        terminated=np.asarray(ended, dtype=bool),
    )
