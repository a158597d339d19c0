"""A Gymnasium single-agent view of :class:`SearchEnv`: joint action, joint observation."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from numpy.typing import NDArray

from ._env import SearchEnv

__all__ = ["JointEnv"]


def _stack(spaces: list[gymnasium.spaces.Space[Any]]) -> gymnasium.spaces.Space[Any]:
    first = spaces[0]
    if isinstance(first, gymnasium.spaces.Box):
        return gymnasium.spaces.Box(
            np.stack([s.low for s in spaces]),  # type: ignore[attr-defined]
            np.stack([s.high for s in spaces]),  # type: ignore[attr-defined]
            dtype=first.dtype,
        )
    if isinstance(first, gymnasium.spaces.MultiBinary):
        return gymnasium.spaces.MultiBinary([len(spaces), *np.atleast_1d(first.n)])
    if isinstance(first, gymnasium.spaces.Discrete):
        return gymnasium.spaces.MultiDiscrete([s.n for s in spaces])  # type: ignore[attr-defined]
    raise TypeError(f"cannot stack {type(first).__name__} spaces")


class JointEnv(gymnasium.Env):
    """The whole team as one Gymnasium agent.

    Observations are the agents' observations stacked key by key (a ``Dict`` whose
    entries have a leading agent axis); the action is every agent's action stacked
    (velocities of shape ``(n_agents, n_dims)``, or a ``MultiDiscrete`` of moves); the
    reward is the team's POS gain.

    Parameters
    ----------
    env : SearchEnv
    """

    def __init__(self, env: SearchEnv) -> None:
        if not isinstance(env, SearchEnv):
            raise ValueError(f"env must be a SearchEnv, got {type(env).__name__}")
        self.env = env
        agents = env.possible_agents
        keys = list(env.observation_space(agents[0]).spaces)
        self.observation_space = gymnasium.spaces.Dict(
            {k: _stack([env.observation_space(a)[k] for a in agents]) for k in keys}
        )
        self.action_space = _stack([env.action_space(a) for a in agents])
        self.render_mode = env.render_mode
        self.metadata = dict(env.metadata)

    def _joint(self, obs: dict[str, dict[str, NDArray[Any]]]) -> dict[str, NDArray[Any]]:
        agents = self.env.possible_agents
        return {k: np.stack([obs[a][k] for a in agents]) for k in obs[agents[0]]}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, NDArray[Any]], dict[str, Any]]:
        super().reset(seed=seed)
        obs, infos = self.env.reset(seed=seed, options=options)
        return self._joint(obs), infos[self.env.possible_agents[0]]

    def step(
        self, action: NDArray[Any]
    ) -> tuple[dict[str, NDArray[Any]], float, bool, bool, dict[str, Any]]:
        agents = self.env.possible_agents
        act = np.asarray(action)
        if act.shape[:1] != (len(agents),):
            raise ValueError(
                f"action must have one entry per agent ({len(agents)}), got shape {act.shape}"
            )
        obs, rewards, terms, truncs, infos = self.env.step(
            {a: act[i] for i, a in enumerate(agents)}
        )
        values = [rewards[a] for a in agents]
        reward = float(sum(values)) if self.env.reward_mode == "share" else float(values[0])
        return (
            self._joint(obs),
            reward,
            any(terms.values()),
            any(truncs.values()),
            infos[agents[0]],
        )

    def render(self) -> NDArray[np.uint8] | None:
        return self.env.render()

    def close(self) -> None:
        self.env.close()
