"""The simulation loop: a team, a density and a strategy, advanced one time instant a step.

Both strategies stop as soon as the mean uncertainty is at most ``target`` or time
reaches ``max_time``. Time instant 0 is the initial state; each step advances time by
``dt``. Where the team heads and when it searches is the strategy's business
(:mod:`._strategy`); moving inside the domain, the passes, records and checkpoints are
this module's.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..core._detection import Detection, independent_search
from ..core._partition import PassResult, check_positions, evaluate, sight
from ..core._sensors import Sensor, check_sensors
from ..core._team import OUTSIDE, Team, Workspace, check_can_search
from ..results._result import SearchResult
from ..space._domain import Domain, as_domain
from ..space._grid import Grid, available_memory
from ._checkpoint import RECORDS, read_checkpoint, write_checkpoint
from ._control import ControlLaw, cap_speed
from ._options import SavePhi, SimulationOptions
from ._strategy import Strategy

__all__ = ["Progress", "Simulation", "simulate"]


@dataclass
class Progress:
    """What a progress callback receives after every time instant."""

    time: float
    max_time: float
    n_searches: int
    mean_uncertainty: float
    target: float


def simulate(
    space: Grid | Domain,
    positions: ArrayLike,
    sensors: Sequence[Sensor],
    phi0: ArrayLike,
    *,
    strategy: Strategy | str = "hcds",
    control: ControlLaw | None = None,
    dt: float = 1.0,
    tolerance: float = 0.01,
    target: float = 0.05,
    max_time: float = 500.0,
    max_deploy_steps: int | None = None,
    save_phi: SavePhi = "searches",
    backend: str = "numba",
    detection: Detection = "owner",
    occlusion: bool = False,
    progress: Callable[[Progress], None] | None = None,
    execution: str = "central",
    comm_range: float = float("inf"),
    message_loss: float = 0.0,
    delay_steps: int = 0,
) -> SearchResult:
    """Simulate a heterogeneous multi-agent search.

    Parameters
    ----------
    space : Grid or Domain
        The search space: a grid (the box Q) or a domain with a cell mask.
    positions : array_like of shape (n_agents, n_dims)
        Initial positions, distinct free points of the space.
    sensors : sequence of Sensor
        One per agent; all must be able to search.
    phi0 : array_like of shape ``grid.shape``
        Initial uncertainty density, values in [0, 1] (zero outside the space's mask).
    strategy, control, dt, tolerance, target, max_time, max_deploy_steps, save_phi, backend, \
detection, occlusion
        The fields of :class:`SimulationOptions` (``control=None``: ``Proportional(0.5)``).
    progress : callable, optional
        Called with a :class:`Progress` after every time instant.
    execution : {"central", "decentralized"}, default "central"
        ``"decentralized"``: every agent computes its own cell from the messages of
        the agents within ``comm_range``, through a message bus that loses each
        delivery with probability ``message_loss`` and delays it by ``delay_steps``
        instants (:mod:`gvsearch.decentralized`; ``progress`` is not called).

    Returns
    -------
    SearchResult

    Examples
    --------
    >>> import gvsearch as gv
    >>> grid = gv.Grid.square(10.0, 50)
    >>> team = [gv.GaussianSensor(0.8, a) for a in (0.6, 0.08)]
    >>> res = gv.simulate(grid, [[1.0, 1.0], [2.0, 1.0]], team, grid.uniform(),
    ...                   strategy="hsds", target=0.5, max_time=100)
    >>> bool(res.mean_uncertainty[-1] <= 0.5)
    True
    """
    options = SimulationOptions(
        strategy=strategy,
        dt=dt,
        tolerance=tolerance,
        target=target,
        max_time=max_time,
        max_deploy_steps=max_deploy_steps,
        save_phi=save_phi,
        backend=backend,
        detection=detection,
        occlusion=occlusion,
        **({} if control is None else {"control": control}),
    )
    if execution != "central":
        from ..decentralized._simulation import run_execution

        return run_execution(
            execution,
            space,
            positions,
            sensors,
            phi0,
            options,
            comm_range,
            message_loss,
            delay_steps,
        )
    return Simulation(space, positions, sensors, phi0, options=options).run(progress=progress)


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
            "or lower max_time"
        )


def _check_order(positions: object, sensors: object) -> None:
    # gvsearch 0.1 took (grid, sensors, positions, phi0): say so instead of failing deep.
    if isinstance(positions, Sequence) and positions and isinstance(positions[0], Sensor):
        raise TypeError("the arguments are (space, positions, sensors, phi0): sensors came second")


def check_inputs(
    space: Grid | Domain, positions: ArrayLike, sensors: Sequence[Sensor], phi0: ArrayLike
) -> tuple[Domain, NDArray[np.float64], tuple[Sensor, ...], NDArray[np.float64]]:
    """Validate a simulation's space, positions, searching team and initial density.

    Returns the domain, the positions, the sensors and a copy of ``phi0`` set to 0
    outside the domain's cells (raises ValueError naming the argument and value).
    """
    domain = as_domain(space)
    pos = check_positions(domain, positions)
    team = check_sensors(sensors, pos.shape[0])
    check_can_search(team)
    phi = domain.restrict("phi0", phi0)
    if phi.min() < 0 or phi.max() > 1:
        raise ValueError(
            f"phi0 values must lie in [0, 1], got range [{phi.min():g}, {phi.max():g}]"
        )
    return domain, pos, team, phi


class Simulation:
    """One simulation, advanced one time instant per :meth:`step`; can checkpoint.

    Parameters
    ----------
    space : Grid or Domain
    positions : array_like of shape (n_agents, n_dims)
    sensors : sequence of Sensor
    phi0 : array_like of shape ``grid.shape``
    options : SimulationOptions, optional
        Strategy, control law, time step, stopping rule, snapshots, backend.

    Notes
    -----
    Between steps the whole state can be written with :meth:`save_checkpoint` and put
    back into a fresh simulation of the same scenario with :meth:`restore`; the resumed
    run gives results identical to an uninterrupted one. A :class:`SearchResult` taken
    with :meth:`result` owns its arrays: later steps never change it.

    Examples
    --------
    >>> import gvsearch as gv
    >>> grid = gv.Grid.square(10.0, 40)
    >>> sim = gv.Simulation(grid, [[1.0, 1.0]], [gv.GaussianSensor(0.8, 0.1)],
    ...                     grid.uniform(), options=gv.SimulationOptions(target=0.5))
    >>> while not sim.done:
    ...     sim.step()
    >>> bool(sim.result().mean_uncertainty[-1] <= 0.5)
    True
    """

    def __init__(
        self,
        space: Grid | Domain,
        positions: ArrayLike,
        sensors: Sequence[Sensor],
        phi0: ArrayLike,
        *,
        options: SimulationOptions | None = None,
    ) -> None:
        _check_order(positions, sensors)
        opts = SimulationOptions() if options is None else options
        if not isinstance(opts, SimulationOptions):
            raise ValueError(f"options must be SimulationOptions, got {type(opts).__name__}")
        domain, pos, team, phi = check_inputs(space, positions, sensors, phi0)
        grid = domain.grid
        opts.control.check(pos.shape[0])
        _check_snapshot_memory(grid, opts.save_phi, opts.n_steps_max)
        self.domain = domain
        self.grid = grid
        self.team = Team(team)
        self.workspace = Workspace(grid)
        self.options = opts
        assert isinstance(opts.strategy, Strategy)
        self.strategy: Strategy = opts.strategy
        self.n_steps_max = opts.n_steps_max
        self.pos = pos
        self.phi = phi
        self.steps = 0
        self.steps_since_search = 0
        self.records: dict[str, list[Any]] = {k: [] for k in RECORDS}
        self.snap_time: list[float] = [0.0]
        self.snaps: list[NDArray[np.float32]] = [phi.astype(np.float32)]
        self._sight_at: NDArray[np.float64] | None = None
        self._sight: NDArray[np.bool_] | None = None
        self._targets_of: PassResult | None = None
        self._targets = pos
        self._removed = self._no_removal
        self.current = self._evaluate(search=False)
        self._record(searched=False, before=self.current)
        self.state = self.strategy.start(self)
        self.done = self._reached()
        if not self.done:
            self._search_if_ready()
            if self.records["searched"][-1]:
                self._snapshot()

    @property
    def time(self) -> float:
        return self.steps * self.options.dt

    @property
    def positions(self) -> NDArray[np.float64]:
        """Current positions, shape (n_agents, n_dims) (a view: do not modify)."""
        return self.pos

    @property
    def targets(self) -> NDArray[np.float64]:
        """Where the team steers from the current pass, shape (n_agents, n_dims).

        The generalized centroids, except where the domain says a centroid is not a
        free point (:meth:`Domain.targets`); computed once per pass.
        """
        cur = self.current
        if self._targets_of is not cur:
            self._targets = self.domain.targets(cur.centroids, cur.partition.labels)
            self._targets_of = cur
        return self._targets

    @property
    def control(self) -> ControlLaw:
        return self.options.control

    @property
    def settings(self) -> dict[str, Any]:
        """The options as stored in results and checkpoints (:meth:`SimulationOptions.to_dict`)."""
        return self.options.to_dict()

    def _evaluate(self, *, search: bool) -> PassResult:
        # The workspace writes a search into the buffer that is not its input, so
        # ``before`` stays intact through this step.
        before = self.phi
        independent = search and self.options.detection == "independent"
        res = self._pass(search=search and not independent)
        if independent:
            # The kernel applies the owner rule only: search here, then take the
            # centroids of the searched density from a second pass.
            self.phi = independent_search(
                self.grid, self.pos, self.team, before, self.visibility()
            )
            res = replace(
                self._pass(search=False),
                objective=res.objective,
                objective_by_agent=res.objective_by_agent,
            )
        assert res.phi is not None  # the simulation always passes its density
        self.phi = res.phi
        if not search:
            self._removed = self._no_removal
        elif independent:
            self._removed = self._removed_by_agent(before, res)
        else:
            # The owner rule: a cell's removed uncertainty, phi f_best, is its owner's.
            self._removed = res.objective_by_agent
        return res

    def _pass(self, *, search: bool) -> PassResult:
        return evaluate(
            self.domain,
            self.pos,
            self.team,
            self.phi,
            search=search,
            backend=self.options.backend,
            workspace=self.workspace,
            visible=self.visibility(),
        )

    def visibility(self) -> NDArray[np.bool_] | None:
        """The cells each agent sees from where it is, shape ``(n_agents, *grid.shape)``.

        None without occlusion, or where the domain hides nothing (a box, a convex
        area); computed once per set of positions.
        """
        if not self.options.occlusion:
            return None
        if self._sight_at is None or not np.array_equal(self._sight_at, self.pos):
            self._sight = sight(self.domain, self.pos, self.team.sensors)
            self._sight_at = self.pos.copy()
        return self._sight

    @property
    def _no_removal(self) -> NDArray[np.float64]:
        return np.zeros(self.pos.shape[0])

    def _removed_by_agent(
        self, before: NDArray[np.float64], res: PassResult
    ) -> NDArray[np.float64]:
        # Under the independent rule each cell's removed uncertainty is credited to the
        # agent owning it too: co-searching sensors add to the owner's share.
        # One bin per label from OUTSIDE up, the agents' from bin -OUTSIDE on: no mask
        # and no gathers, which cost as much as the pass itself on a small grid. Each
        # agent's cells are still summed in grid order.
        bins = res.partition.labels.ravel() - OUTSIDE
        gone = (before - self.phi).ravel()  # self.phi: the density this pass left
        n = self.pos.shape[0]
        per_agent = np.bincount(bins, weights=gone, minlength=n - OUTSIDE)[-OUTSIDE:]
        return np.asarray(per_agent * self.grid.cell_volume, dtype=np.float64)

    def _mean(self) -> float:
        # phi is zero outside the domain's cells, so the plain sum is the sum over them.
        return float(self.phi.sum()) * self.grid.cell_volume / self.domain.volume

    def _reached(self) -> bool:
        # Called right after _record: its mean is this instant's (one sum of phi a step).
        return self.records["mean_uncertainty"][-1] <= self.options.target

    def _record(self, *, searched: bool, before: PassResult) -> None:
        rec = self.records
        rec["time"].append(self.time)
        rec["positions"].append(self.pos.copy())
        rec["centroids"].append(self.current.centroids)
        rec["mass"].append(self.current.mass)
        rec["mean_uncertainty"].append(self._mean())
        rec["searched"].append(searched)
        rec["objective"].append(before.objective)
        rec["removed"].append(self._removed.copy())

    def _snapshot(self) -> None:
        # Called once an instant is settled (after its search, if any).
        keep = self.options.save_phi
        if keep == "all" or (keep == "searches" and self.records["searched"][-1]):
            self.snap_time.append(self.time)
            self.snaps.append(self.phi.astype(np.float32))

    def _overwrite_last(self, *, searched: bool, before: PassResult) -> None:
        for values in self.records.values():
            values.pop()
        self._record(searched=searched, before=before)

    def _search_if_ready(self) -> None:
        # After a pass without search: the strategy may search at this same instant,
        # then steer toward the centroids of the updated density.
        if self.strategy.ready_to_search(self, self.state):
            before = self.current
            self.current = self._evaluate(search=True)
            self.steps_since_search = 0
            self._overwrite_last(searched=True, before=before)
            self.done = self._reached()

    def _check_velocities(self, velocities: ArrayLike) -> NDArray[np.float64]:
        try:
            u = np.array(velocities, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(
                f"velocities must be an array of numbers, got {velocities!r}"
            ) from None
        if u.shape != self.pos.shape:
            raise ValueError(f"velocities must have shape {self.pos.shape}, got {u.shape}")
        if not np.isfinite(u).all():
            raise ValueError("velocities must be finite")
        vmax = self.control.speed_limit(self.pos.shape[0])
        if vmax is not None:
            # An outside policy drives the same vehicles: the control law's speed limits hold.
            u = cap_speed(u, vmax)
        return u

    def step(self, velocities: ArrayLike | None = None) -> None:
        """Advance one time instant.

        Parameters
        ----------
        velocities : array_like of shape (n_agents, n_dims), optional
            Drive the agents with these velocities for this step instead of the
            strategy's (an outside policy or per-agent controllers); they are scaled
            down to the control law's speed limits, if it has any. The strategy still
            decides when to search.
        """
        if self.steps >= self.n_steps_max:
            self.done = True
            return
        toward = None
        if velocities is None:
            u = self.strategy.velocities(self, self.state)
            toward = self.strategy.waypoints(self, self.state)
        else:
            u = self._check_velocities(velocities)
        end = self.pos + self.options.dt * u
        self.pos = np.ascontiguousarray(self.domain.move(self.pos, end, toward=toward))
        self.steps += 1
        self.steps_since_search += 1
        if self.strategy.searches_on_arrival:
            self.current = self._evaluate(search=True)
            self.steps_since_search = 0
            self._record(searched=True, before=self.current)
            self.done = self._reached()
        else:
            self.current = self._evaluate(search=False)
            self._record(searched=False, before=self.current)
            self._search_if_ready()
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

    def save_checkpoint(self, path: str | os.PathLike[str]) -> Path:
        """Write the whole state to ``path`` (a ``.npz`` file), atomically."""
        return write_checkpoint(self, path)

    def restore(self, path: str | os.PathLike[str]) -> None:
        """Continue from a checkpoint of the same scenario (raises ValueError otherwise)."""
        read_checkpoint(self, path)
        # The last pass is a pure function of positions and density: recompute it.
        self.current = self._evaluate(search=False)

    def progress(self) -> Progress:
        return Progress(
            time=self.time,
            max_time=self.options.max_time,
            n_searches=int(sum(self.records["searched"])),
            mean_uncertainty=self.records["mean_uncertainty"][-1],
            target=self.options.target,
        )

    def result(self) -> SearchResult:
        rec = self.records
        snap_time, snaps = self.snap_time, self.snaps
        if self.options.save_phi == "none":
            snap_time, snaps = snap_time[:1], snaps[:1]
        return SearchResult(
            grid=self.grid,
            mask=self.domain.mask,
            geo=self.domain.geo,
            sensors=self.team.sensors,
            strategy=self.strategy.name,
            time=np.asarray(rec["time"], dtype=np.float64),
            positions=np.stack(rec["positions"]),
            centroids=np.stack(rec["centroids"]),
            mass=np.stack(rec["mass"]),
            mean_uncertainty=np.asarray(rec["mean_uncertainty"]),
            searched=np.asarray(rec["searched"], dtype=bool),
            objective=np.asarray(rec["objective"]),
            # Copies: the workspace buffers behind phi and labels change at the next step.
            phi=self.phi.copy(),
            labels=self.current.partition.labels.copy(),
            snapshot_time=np.asarray(snap_time, dtype=np.float64),
            phi_snapshots=np.stack(snaps),
            settings=self.settings,
            removed=np.stack(rec["removed"]),
        )
