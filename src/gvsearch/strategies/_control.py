"""Control laws that move agents toward their generalized centroids (Sections IV.D, V).

Each law maps the error ``e = p - C`` to a velocity ``u``; agents follow first-order
dynamics in discrete time, ``p <- p + dt * u`` (Section IX), and are kept inside Q.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validate import check_number

__all__ = ["ConstantSpeed", "ControlLaw", "Proportional", "Saturated", "control_from_dict"]


def _positive_number(name: str, value: object) -> float:
    return check_number(name, value, sign="positive")


def _per_agent(name: str, value: float | ArrayLike) -> float | tuple[float, ...]:
    if np.ndim(value) == 0:
        return _positive_number(name, value)
    return tuple(_positive_number(f"{name}[{i}]", v) for i, v in enumerate(np.ravel(value)))


def _broadcast(name: str, value: float | tuple[float, ...], n: int) -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        return np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f"{name} has {arr.size} values for {n} agents")
    return arr


def cap_speed(u: NDArray[np.float64], vmax: NDArray[np.float64]) -> NDArray[np.float64]:
    """Velocities ``u`` (n_agents, n_dims) scaled down to norm ``vmax`` where longer
    (``u`` itself where none is)."""
    # np.linalg.norm's own expression, without its Python layer (a few microseconds of
    # every step of a learning environment).
    speed = np.sqrt((u * u).sum(axis=1))
    if (speed <= vmax).all():
        return u
    # vmax / speed where over the limit, vmax / vmax = 1 exactly elsewhere (vmax > 0):
    # the same numbers as selecting, in two operations fewer.
    return u * (vmax / np.maximum(speed, vmax))[:, None]


class ControlLaw(ABC):
    """A feedback law ``u = u(p - C)``, evaluated for all agents at once."""

    @abstractmethod
    def velocity(self, positions: ArrayLike, centroids: ArrayLike) -> NDArray[np.float64]:
        """Velocities, shape (n_agents, n_dims), for agents at ``positions``."""

    def check(self, n_agents: int) -> None:  # noqa: B027 - optional hook, no-op by default
        """Raise ValueError if per-agent parameters do not match ``n_agents``."""

    def describe(self) -> dict[str, object]:
        """The law's name and parameters, for result files."""
        return {"law": type(self).__name__}

    def speed_limit(self, n_agents: int) -> NDArray[np.float64] | None:
        """Each agent's top speed under this law, shape (n_agents,); None if unbounded."""
        return None


@dataclass(frozen=True)
class Proportional(ControlLaw):
    """``u = -gain (p - C)`` (the paper's eq. ``ctrl1_het``).

    With ``gain * dt <= 1`` each discrete step moves an agent part of the way to its
    centroid, so it never overshoots.
    """

    gain: float = 0.5

    def __post_init__(self) -> None:
        object.__setattr__(self, "gain", _positive_number("gain", self.gain))

    def velocity(self, positions: ArrayLike, centroids: ArrayLike) -> NDArray[np.float64]:
        return -self.gain * (np.asarray(positions) - np.asarray(centroids))

    def describe(self) -> dict[str, object]:
        return {"law": "proportional", "gain": self.gain}


@dataclass(frozen=True)
class Saturated(ControlLaw):
    """Proportional control scaled down to a maximum speed (eq. ``ctrl_with_sat``).

    Parameters
    ----------
    gain : float
    max_speed : float or sequence of float
        One speed limit for all agents, or one per agent.
    """

    gain: float = 0.5
    max_speed: float | tuple[float, ...] = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "gain", _positive_number("gain", self.gain))
        object.__setattr__(self, "max_speed", _per_agent("max_speed", self.max_speed))

    def check(self, n_agents: int) -> None:
        _broadcast("max_speed", self.max_speed, n_agents)

    def velocity(self, positions: ArrayLike, centroids: ArrayLike) -> NDArray[np.float64]:
        u = -self.gain * (np.asarray(positions) - np.asarray(centroids))
        return cap_speed(u, _broadcast("max_speed", self.max_speed, u.shape[0]))

    def describe(self) -> dict[str, object]:
        return {"law": "saturated", "gain": self.gain, "max_speed": self.max_speed}

    def speed_limit(self, n_agents: int) -> NDArray[np.float64]:
        return _broadcast("max_speed", self.max_speed, n_agents)


@dataclass(frozen=True)
class ConstantSpeed(ControlLaw):
    """Constant speed far from the centroid, proportional slow-down near it.

    ``u = -speed e/|e|`` when ``|e| >= slow_radius``, else ``u = -speed e/slow_radius``
    (eq. ``const_speed_ctrl``, whose slow-down radius is 1), so the speed is
    continuous in ``e``.

    Parameters
    ----------
    speed : float or sequence of float
        Cruise speed, for all agents or one per agent.
    slow_radius : float, default 1.0
    """

    speed: float | tuple[float, ...] = 1.0
    slow_radius: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "speed", _per_agent("speed", self.speed))
        object.__setattr__(self, "slow_radius", _positive_number("slow_radius", self.slow_radius))

    def check(self, n_agents: int) -> None:
        _broadcast("speed", self.speed, n_agents)

    def velocity(self, positions: ArrayLike, centroids: ArrayLike) -> NDArray[np.float64]:
        e = np.asarray(positions) - np.asarray(centroids)
        speed = _broadcast("speed", self.speed, e.shape[0])
        dist = np.linalg.norm(e, axis=1)
        denom = np.maximum(dist, self.slow_radius)
        return -(speed / denom)[:, None] * e

    def describe(self) -> dict[str, object]:
        return {"law": "constant_speed", "speed": self.speed, "slow_radius": self.slow_radius}

    def speed_limit(self, n_agents: int) -> NDArray[np.float64]:
        return _broadcast("speed", self.speed, n_agents)


_LAWS: dict[str, type[ControlLaw]] = {
    "proportional": Proportional,
    "saturated": Saturated,
    "constant_speed": ConstantSpeed,
}


def control_from_dict(data: dict[str, object]) -> ControlLaw:
    """Inverse of :meth:`ControlLaw.describe` for the built-in laws."""
    params = dict(data)
    law = params.pop("law", None)
    if law not in _LAWS:
        raise ValueError(f"control law must be one of {sorted(_LAWS)}, got {law!r}")
    return _LAWS[str(law)](**params)
