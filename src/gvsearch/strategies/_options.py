"""One typed options object for a simulation: validated once, serialized once."""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

import numpy as np

from .._validate import check_number
from ..core._backends import check_backend
from ..core._detection import DETECTION_RULES, Detection
from ..core._partition import check_occlusion
from ._control import ConstantSpeed, ControlLaw, Proportional, control_from_dict
from ._strategy import Strategy, make_strategy, strategy_from_dict

__all__ = ["MAX_STEPS", "SAVE_PHI", "SavePhi", "SimulationOptions"]

#: Which density snapshots a run keeps besides the initial one.
SavePhi = Literal["none", "searches", "all"]
SAVE_PHI: tuple[str, ...] = get_args(SavePhi)
#: Most time steps a run may take (``max_time / dt``): each keeps a record in memory.
MAX_STEPS = 10**8


@dataclass(frozen=True)
class SimulationOptions:
    """Everything that decides how a simulation runs, besides its team and density.

    :class:`~gvsearch.Simulation`, :func:`~gvsearch.simulate`, scenario files,
    checkpoints and :attr:`SearchResult.settings` all use this one object (the last two
    through :meth:`to_dict` / :meth:`from_dict`).

    Parameters
    ----------
    strategy : Strategy or str, default "hcds"
        A strategy object, or the name of a registered one (``"hsds"``, ``"hcds"``).
    control : ControlLaw, default ``Proportional(0.5)``
    dt : float, default 1.0
        Time step of the discrete dynamics ``p <- p + dt u``.
    tolerance : float, default 0.01
        HSDS searches once every agent is this close to its centroid.
    target : float, default 0.05
        Stop once the mean uncertainty is at most this.
    max_time : float, default 500
        Stop once time reaches this.
    max_deploy_steps : int, optional
        HSDS searches after this many deploy steps even if not converged.
    save_phi : {"searches", "all", "none"}, default "searches"
        Which densities to keep as snapshots (float32) besides the initial one.
    backend : {"numba", "numpy"}, default "numba"
    detection : {"owner", "independent"}, default "owner"
        Who searches a cell: only the agent owning it (the paper, ``phi * f_best``
        removed) or every sensor that reaches it, independently
        (``phi * prod_i beta_i`` left); see :mod:`gvsearch.core._detection`.
    occlusion : bool, default False
        Sensing does not see through keep-out zones or the outside of a non-convex area:
        a cell hidden from an agent has ``f = 0`` for it, in the partition, the
        centroids, both detection rules and the baselines (``docs/areas.md``). Off, as
        in the paper; a box or a convex area hides nothing.

    Raises
    ------
    ValueError
        Naming the option and the value, for any invalid one.
    """

    strategy: Strategy | str = "hcds"
    control: ControlLaw = field(default_factory=lambda: Proportional(0.5))
    dt: float = 1.0
    tolerance: float = 0.01
    target: float = 0.05
    max_time: float = 500.0
    max_deploy_steps: int | None = None
    save_phi: SavePhi = "searches"
    backend: str = "numba"
    detection: Detection = "owner"
    occlusion: bool = False

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "strategy", make_strategy(self.strategy))
        if not isinstance(self.control, ControlLaw):
            raise ValueError(f"control must be a ControlLaw, got {type(self.control).__name__}")
        put(self, "dt", check_number("dt", self.dt, sign="positive"))
        put(self, "tolerance", check_number("tolerance", self.tolerance, sign="non-negative"))
        put(self, "target", check_number("target", self.target, sign="non-negative"))
        put(self, "max_time", check_number("max_time", self.max_time, sign="non-negative"))
        if self.max_time / self.dt > MAX_STEPS:
            raise ValueError(
                f"max_time / dt = {self.max_time:g} / {self.dt:g} is more than {MAX_STEPS:.0e} "
                "time steps; raise dt or lower max_time"
            )
        cap = self.max_deploy_steps
        if cap is not None:
            if isinstance(cap, bool) or not isinstance(cap, int | float) or cap != int(cap):
                raise ValueError(f"max_deploy_steps must be a positive integer, got {cap!r}")
            if cap < 1:
                raise ValueError(f"max_deploy_steps must be a positive integer, got {cap!r}")
            put(self, "max_deploy_steps", int(cap))
        if self.save_phi not in SAVE_PHI:
            raise ValueError(
                f"save_phi must be 'none', 'searches' or 'all', got {self.save_phi!r}"
            )
        check_backend(self.backend)
        if self.detection not in DETECTION_RULES:
            raise ValueError(f"detection must be 'owner' or 'independent', got {self.detection!r}")
        put(self, "occlusion", check_occlusion(self.occlusion))
        self._warn_oscillation()

    def _warn_oscillation(self) -> None:
        # A constant-speed step longer than the slow-down disc's diameter jumps across it:
        # the agent never settles at its centroid (HSDS would never search).
        law = self.control
        if isinstance(law, ConstantSpeed):
            fastest = float(np.max(np.asarray(law.speed, dtype=np.float64)))
            if fastest * self.dt >= 2 * law.slow_radius:
                warnings.warn(
                    f"constant-speed control with speed x dt = {fastest * self.dt:g} >= 2 x "
                    f"slow_radius = {2 * law.slow_radius:g} oscillates around the centroid "
                    "forever; lower the speed or dt, or raise slow_radius",
                    RuntimeWarning,
                    stacklevel=4,
                )

    @property
    def n_steps_max(self) -> int:
        """Number of time steps before ``max_time`` is reached."""
        return math.floor(self.max_time / self.dt + 1e-9)

    def replace(self, **changes: Any) -> SimulationOptions:
        """A copy with some options changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form, as stored in checkpoints and ``SearchResult.settings``."""
        assert isinstance(self.strategy, Strategy)
        return {
            "strategy": self.strategy.describe(),
            "control": self.control.describe(),
            "dt": self.dt,
            "tolerance": self.tolerance,
            "target": self.target,
            "max_time": self.max_time,
            "max_deploy_steps": self.max_deploy_steps,
            "save_phi": self.save_phi,
            "backend": self.backend,
            "detection": self.detection,
            "occlusion": self.occlusion,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SimulationOptions:
        """Inverse of :meth:`to_dict`."""
        params = dict(data)
        params["strategy"] = strategy_from_dict(params["strategy"])
        params["control"] = control_from_dict(params["control"])
        return cls(**params)

    @property
    def strategy_name(self) -> str:
        assert isinstance(self.strategy, Strategy)
        return self.strategy.name
