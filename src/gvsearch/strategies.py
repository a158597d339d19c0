"""The search strategies HSDS and HCDS (Sections VI, VII, IX).

* **HSDS** (sequential deploy and search): move one time step at a time toward the
  generalized centroids until every agent is within ``tolerance`` of its centroid (or
  ``max_deploy_steps`` steps have passed since the last search), then search at that
  same time instant.
* **HCDS** (combined deploy and search): at every time step compute the centroids,
  move one step, then search at the new positions.

Both stop as soon as the mean uncertainty is at most ``target`` or time reaches
``max_time``. Time instant 0 is the initial state; each step advances time by ``dt``.
"""

from __future__ import annotations

import json
import math
import os
import zipfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._io import atomic_write
from ._validate import check_number
from .control import ControlLaw, Proportional
from .grid import Grid, available_memory
from .partition import PassResult, Team, Workspace, check_can_search, check_positions, evaluate
from .result import SearchResult
from .sensors import Sensor, check_sensors, sensor_to_dict

__all__ = ["Progress", "Simulation", "simulate"]

STRATEGIES = ("hsds", "hcds")
SavePhi = Literal["none", "searches", "all"]


@dataclass
class Progress:
    """What a progress callback receives after every time instant."""

    time: float
    max_time: float
    n_searches: int
    mean_uncertainty: float
    target: float


def simulate(
    grid: Grid,
    sensors: Sequence[Sensor],
    positions: ArrayLike,
    phi0: ArrayLike,
    *,
    progress: Callable[[Progress], None] | None = None,
    **options: Any,
) -> SearchResult:
    """Simulate a heterogeneous multi-agent search.

    All options are keyword-only and those of :class:`Simulation`.

    Parameters
    ----------
    grid : Grid
        The discretized search space Q.
    sensors : sequence of Sensor
        One per agent; all must be able to search.
    positions : array_like of shape (n_agents, n_dims)
        Initial positions, distinct and inside Q.
    phi0 : array_like of shape ``grid.shape``
        Initial uncertainty density, values in [0, 1].
    strategy : {"hcds", "hsds"}, default "hcds"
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
    progress : callable, optional
        Called with a :class:`Progress` after every time instant.

    Returns
    -------
    SearchResult

    Examples
    --------
    >>> import gvsearch as gv
    >>> grid = gv.Grid.square(10.0, 50)
    >>> team = [gv.GaussianSensor(0.8, a) for a in (0.6, 0.08)]
    >>> res = gv.simulate(grid, team, [[1.0, 1.0], [2.0, 1.0]], grid.uniform(),
    ...                   strategy="hsds", target=0.5, max_time=100)
    >>> bool(res.mean_uncertainty[-1] <= 0.5)
    True
    """
    return Simulation(grid, sensors, positions, phi0, **options).run(progress=progress)


def _check_snapshot_memory(grid: Grid, save_phi: str, n_steps: int) -> None:
    """Refuse up front a run whose density snapshots could exhaust memory."""
    if save_phi == "none":
        return
    need = (n_steps + 2) * grid.n_cells * 4  # float32, worst case: one per time instant
    avail = available_memory()
    if avail is not None and need > avail // 2:
        raise ValueError(
            f"keeping phi at every search could need up to {need / 2**30:.1f} GiB "
            f"({n_steps + 2} snapshots of {grid.n_cells * 4 / 2**20:.1f} MiB) but only "
            f"{avail / 2**30:.1f} GiB of memory is available; set save_phi='none' "
            "(output.save_phi in a scenario file) or lower max_time"
        )


class Simulation:
    """One simulation, advanced one time instant per :meth:`step`; can checkpoint.

    Takes the arguments of :func:`simulate` (which builds one and calls :meth:`run`).
    Between steps the whole state can be written with :meth:`save_checkpoint` and put
    back into a fresh simulation of the same scenario with :meth:`restore`; the resumed
    run gives results identical to an uninterrupted one.

    Examples
    --------
    >>> import gvsearch as gv
    >>> grid = gv.Grid.square(10.0, 40)
    >>> sim = gv.Simulation(grid, [gv.GaussianSensor(0.8, 0.1)], [[1.0, 1.0]],
    ...                     grid.uniform(), strategy="hcds", target=0.5)
    >>> while not sim.done:
    ...     sim.step()
    >>> bool(sim.result().mean_uncertainty[-1] <= 0.5)
    True
    """

    def __init__(
        self,
        grid: Grid,
        sensors: Sequence[Sensor],
        positions: ArrayLike,
        phi0: ArrayLike,
        *,
        strategy: str = "hcds",
        control: ControlLaw | None = None,
        dt: float = 1.0,
        tolerance: float = 0.01,
        target: float = 0.05,
        max_time: float = 500.0,
        max_deploy_steps: int | None = None,
        save_phi: SavePhi = "searches",
        backend: str = "numba",
    ) -> None:
        if strategy not in STRATEGIES:
            raise ValueError(f"strategy must be 'hsds' or 'hcds', got {strategy!r}")
        if save_phi not in ("none", "searches", "all"):
            raise ValueError(f"save_phi must be 'none', 'searches' or 'all', got {save_phi!r}")
        pos = check_positions(grid, positions)
        team = check_sensors(sensors, pos.shape[0])
        check_can_search(team)
        phi = np.array(grid.check_field("phi0", phi0), dtype=np.float64, order="C")
        if phi.min() < 0 or phi.max() > 1:
            raise ValueError(
                f"phi0 values must lie in [0, 1], got range [{phi.min():g}, {phi.max():g}]"
            )
        control = Proportional(0.5) if control is None else control
        if not isinstance(control, ControlLaw):
            raise ValueError(f"control must be a ControlLaw, got {type(control).__name__}")
        control.check(pos.shape[0])
        dt = check_number("dt", dt, sign="positive")
        tolerance = check_number("tolerance", tolerance, sign="non-negative")
        target = check_number("target", target, sign="non-negative")
        max_time = check_number("max_time", max_time, sign="non-negative")
        if max_deploy_steps is not None and (
            int(max_deploy_steps) != max_deploy_steps or max_deploy_steps < 1
        ):
            raise ValueError(
                f"max_deploy_steps must be a positive integer, got {max_deploy_steps!r}"
            )
        _check_snapshot_memory(grid, save_phi, math.floor(max_time / dt + 1e-9))
        settings = {
            "control": control.describe(),
            "dt": dt,
            "tolerance": tolerance,
            "target": target,
            "max_time": max_time,
            "max_deploy_steps": max_deploy_steps,
            "save_phi": save_phi,
            "backend": backend,
        }
        self.grid = grid
        self.team = Team(team)
        self.workspace = Workspace(grid)
        self.strategy = strategy
        self.control = control
        self.settings = settings
        self.backend = backend
        self.dt = settings["dt"]
        self.n_steps_max = math.floor(settings["max_time"] / self.dt + 1e-9)
        self.pos = pos
        self.phi = phi
        self.steps = 0
        self.steps_since_search = 0
        self.records: dict[str, list[Any]] = {k: [] for k in _RECORDED}
        self.snap_time: list[float] = [0.0]
        self.snaps: list[NDArray[np.float32]] = [phi.astype(np.float32)]
        self.current = self._evaluate(search=False)
        self._record(searched=False, before=self.current)
        self.done = self._reached()
        if not self.done and strategy == "hsds":
            self._maybe_search_hsds()
            if self.records["searched"][-1]:
                self._snapshot()

    @property
    def time(self) -> float:
        return self.steps * self.dt

    def _evaluate(self, *, search: bool) -> PassResult:
        res = evaluate(
            self.grid,
            self.pos,
            self.team,
            self.phi,
            search=search,
            backend=self.backend,
            workspace=self.workspace,
        )
        self.phi = res.phi
        return res

    def _mean(self) -> float:
        return float(self.phi.sum()) * self.grid.cell_volume / self.grid.volume

    def _reached(self) -> bool:
        return self._mean() <= self.settings["target"]

    def _record(self, *, searched: bool, before: PassResult) -> None:
        rec = self.records
        rec["time"].append(self.time)
        rec["positions"].append(self.pos.copy())
        rec["centroids"].append(self.current.centroids)
        rec["mass"].append(self.current.mass)
        rec["mean_uncertainty"].append(self._mean())
        rec["searched"].append(searched)
        rec["objective"].append(before.objective)

    def _snapshot(self) -> None:
        # Called once an instant is settled (after its search, if any).
        keep = self.settings["save_phi"]
        if keep == "all" or (keep == "searches" and self.records["searched"][-1]):
            self.snap_time.append(self.time)
            self.snaps.append(self.phi.astype(np.float32))

    def _overwrite_last(self, *, searched: bool, before: PassResult) -> None:
        for values in self.records.values():
            values.pop()
        self._record(searched=searched, before=before)

    def _converged(self) -> bool:
        cap = self.settings["max_deploy_steps"]
        if cap is not None and self.steps_since_search >= cap:
            return True
        err = np.linalg.norm(self.pos - self.current.centroids, axis=1)
        return bool(np.all(err <= self.settings["tolerance"]))

    def _maybe_search_hsds(self) -> None:
        # HSDS searches at the instant deployment has converged, then steers toward the
        # centroids of the updated density.
        if self._converged():
            before = self.current
            self.current = self._evaluate(search=True)
            self.steps_since_search = 0
            self._overwrite_last(searched=True, before=before)
            self.done = self._reached()

    def step(self) -> None:
        if self.steps >= self.n_steps_max:
            self.done = True
            return
        u = self.control.velocity(self.pos, self.current.centroids)
        self.pos = self.grid.clip(self.pos + self.dt * u)
        self.steps += 1
        self.steps_since_search += 1
        if self.strategy == "hcds":
            self.current = self._evaluate(search=True)
            self._record(searched=True, before=self.current)
            self.done = self._reached()
        else:
            self.current = self._evaluate(search=False)
            self._record(searched=False, before=self.current)
            self._maybe_search_hsds()
        self._snapshot()
        if self.steps >= self.n_steps_max:
            self.done = True

    def run(self, progress: Callable[[Progress], None] | None = None) -> SearchResult:
        """Step until done, calling ``progress`` after every instant; the result."""
        while not self.done:
            self.step()
            if progress is not None:
                progress(self.progress())
        return self.result()

    # ------------------------------------------------------------------ checkpoints

    def _signature(self) -> str:
        return json.dumps(
            {
                "strategy": self.strategy,
                "settings": self.settings,
                "grid": [self.grid.lower.tolist(), self.grid.upper.tolist(), self.grid.shape],
                "sensors": [sensor_to_dict(s) for s in self.team.sensors],
            },
            sort_keys=True,
        )

    def save_checkpoint(self, path: str | os.PathLike[str]) -> Path:
        """Write the whole state to ``path`` (a ``.npz`` file), atomically."""
        rec = {f"rec_{k}": np.asarray(v) for k, v in self.records.items()}
        arrays = {
            "signature": np.array(self._signature()),
            "steps": np.array(self.steps),
            "steps_since_search": np.array(self.steps_since_search),
            "done": np.array(self.done),
            "pos": self.pos,
            "phi": self.phi,
            "snap_time": np.asarray(self.snap_time),
            "snaps": np.stack(self.snaps),
            **rec,
        }
        return atomic_write(path, lambda tmp: np.savez(tmp, **arrays))

    def restore(self, path: str | os.PathLike[str]) -> None:
        """Continue from a checkpoint of the same scenario (raises ValueError otherwise)."""
        try:
            with np.load(path, allow_pickle=False) as data:
                state = {k: data[k] for k in data.files}
        except (OSError, ValueError, zipfile.BadZipFile) as exc:
            raise ValueError(f"cannot read checkpoint {path}: {exc}") from None
        if str(state["signature"]) != self._signature():
            raise ValueError(f"checkpoint {path} belongs to another scenario or settings")
        self.steps = int(state["steps"])
        self.steps_since_search = int(state["steps_since_search"])
        self.done = bool(state["done"])
        self.pos = np.ascontiguousarray(state["pos"])
        self.phi = np.ascontiguousarray(state["phi"])
        self.snap_time = state["snap_time"].tolist()
        self.snaps = list(state["snaps"])
        self.records = {k: list(state[f"rec_{k}"]) for k in _RECORDED}
        self.records["time"] = [float(t) for t in self.records["time"]]
        self.records["searched"] = [bool(x) for x in self.records["searched"]]
        # The last pass is a pure function of positions and density: recompute it.
        self.current = self._evaluate(search=False)

    def progress(self) -> Progress:
        return Progress(
            time=self.time,
            max_time=self.settings["max_time"],
            n_searches=int(sum(self.records["searched"])),
            mean_uncertainty=self.records["mean_uncertainty"][-1],
            target=self.settings["target"],
        )

    def result(self) -> SearchResult:
        rec = self.records
        if self.settings["save_phi"] == "none":
            self.snap_time, self.snaps = self.snap_time[:1], self.snaps[:1]
        return SearchResult(
            grid=self.grid,
            sensors=self.team.sensors,
            strategy=self.strategy,
            time=np.asarray(rec["time"], dtype=np.float64),
            positions=np.stack(rec["positions"]),
            centroids=np.stack(rec["centroids"]),
            mass=np.stack(rec["mass"]),
            mean_uncertainty=np.asarray(rec["mean_uncertainty"]),
            searched=np.asarray(rec["searched"], dtype=bool),
            objective=np.asarray(rec["objective"]),
            phi=self.phi,
            labels=self.current.partition.labels,
            snapshot_time=np.asarray(self.snap_time, dtype=np.float64),
            phi_snapshots=np.stack(self.snaps),
            settings=self.settings,
        )


_RECORDED = (
    "time",
    "positions",
    "centroids",
    "mass",
    "mean_uncertainty",
    "searched",
    "objective",
)
