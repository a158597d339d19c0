"""A team's sensors encoded once for the passes, and buffers reused between passes."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..space._grid import Grid
from ._sensors import Sensor

__all__ = ["Team", "Workspace", "check_can_search"]

#: Label of a cell of the search space that no sensor reaches.
UNREACHED = -1
#: Label of a grid cell outside the search space (a hole, or outside a polygon area).
OUTSIDE = -2


def check_can_search(team: Sequence[Sensor]) -> None:
    """Raise ValueError naming the sensors whose node function is no detection probability."""
    cannot = [i for i, s in enumerate(team) if not s.can_search]
    if cannot:
        raise ValueError(
            f"sensors {cannot} cannot search: their node function is not a detection "
            "probability (QuadraticSensor only deploys)"
        )


class Team:
    """A team's sensors with what the passes need precomputed once.

    ``simulate`` builds one and reuses it every time step; the public functions build
    one per call.
    """

    def __init__(self, sensors: Sequence[Sensor]) -> None:
        self.sensors = tuple(sensors)
        # Compare log f when every sensor has one: exact where f underflows.
        self.log_space = all(s.log_node(np.zeros(1)) is not None for s in self.sensors)
        params = [s._kernel_params() for s in self.sensors]
        # (kind, a, b, r^2 max) per agent for the compiled kernel; None: a Python-only sensor.
        self.compiled: (
            tuple[NDArray[np.int64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]
            | None
        ) = None
        if not any(p is None for p in params):
            known = [p for p in params if p is not None]
            self.compiled = (
                np.array([p[0] for p in known], dtype=np.int64),
                np.array([p[1] for p in known], dtype=np.float64),
                np.array([p[2] for p in known], dtype=np.float64),
                np.array([np.inf if s.radius is None else s.radius**2 for s in self.sensors]),
            )

    def __len__(self) -> int:
        return len(self.sensors)

    def __getitem__(self, i: int) -> Sensor:
        return self.sensors[i]


class Workspace:
    """Output buffers reused across passes on one grid (saves allocation and page faults).

    A pass run with a workspace returns arrays that the next pass overwrites; the
    density of a search alternates between two buffers so that input and output differ.
    So one workspace serves one thread: passes that run at once in several threads
    (each pass itself may use several) need a workspace each, or none. It keeps the
    views its last pass made of the caller's density and mask, and so those arrays,
    until a pass reads others or the workspace goes.
    """

    def __init__(self, grid: Grid) -> None:
        self.labels = np.empty(grid.shape, dtype=np.int32)
        self.value = np.empty(grid.shape)
        self._phi: list[NDArray[np.float64]] = []
        self._shape = grid.shape
        #: What a backend prepares once per grid (views of these buffers, the kernel's
        #: geometry), keyed by the backend's name: on a small grid, preparing it again
        #: on every pass costs a measurable share of the pass.
        self.prepared: dict[str, Any] = {}

    def buffers(self) -> tuple[NDArray, ...]:
        """Every grid-shaped array a pass with this workspace writes: the labels, the
        values and the searched densities (its backends' other buffers are theirs)."""
        return (self.labels, self.value, *self._phi)

    def owns(self, a: NDArray) -> bool:
        """Whether ``a`` is one of the density buffers a search with it writes."""
        return any(a is b for b in self._phi)

    def phi_out(self, phi_in: NDArray[np.float64]) -> NDArray[np.float64]:
        if not self._phi:
            self._phi = [np.empty(self._shape), np.empty(self._shape)]
        # Backends hand in reshaped views of these buffers: compare memory, not identity.
        return self._phi[1] if np.may_share_memory(phi_in, self._phi[0]) else self._phi[0]
