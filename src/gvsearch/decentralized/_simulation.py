"""N agents in one process, talking through a :class:`~._bus.MessageBus`.

Each time instant runs the same protocol as a robot would:

1. every active agent moves with its own control law toward its own centroid
   (not at instant 0);
2. every agent broadcasts its :class:`~._bus.State`; states are heard within range;
3. HCDS: every active agent computes its cell and searches it at once. HSDS: every
   active agent computes its cell without searching, votes (converged or not, relayed
   to everyone), and searches when everyone has voted converged (or the deploy-step cap
   is reached);
4. search events flood the communication graph; each receiver repeats the update on
   its own copy. The *world* density, the one a real search would leave, takes every
   search that was made, heard or not.

An agent stops when its own copy's mean is at most the target; the run ends when every
agent has stopped or time reaches ``max_time``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validate import check_number
from ..core._partition import partition
from ..core._sensors import Sensor, check_sensors
from ..core._team import OUTSIDE, UNREACHED
from ..results._result import SearchResult
from ..space._domain import Domain, as_domain
from ..space._grid import Grid
from ..strategies._options import SimulationOptions
from ..strategies._simulation import check_inputs
from ..strategies._strategy import HCDS, HSDS
from ._agent import Agent, apply_search, local_pass
from ._bus import MessageBus, SearchEvent

if TYPE_CHECKING:
    from ..scenarios._scenario import Scenario

__all__ = [
    "CommRanges",
    "Communication",
    "DecentralizedRun",
    "DecentralizedSimulation",
    "comm_ranges",
    "communication_from_dict",
    "simulate_decentralized",
    "simulate_scenario",
    "sufficient_comm_range",
]


@dataclass(frozen=True)
class Communication:
    """How the agents hear each other.

    Parameters
    ----------
    comm_range : float, default inf
        Agents farther apart than this do not hear each other.
    message_loss : float in [0, 1), default 0
        Probability that one delivery of one message is lost.
    delay_steps : int, default 0
        Time instants between sending and arrival.
    seed : int, default 0
        Seed of the losses.
    memory_steps : int, default 0
        How many instants longer than ``delay_steps`` an agent keeps using a
        neighbour's last state when no newer one arrives.
    """

    comm_range: float = math.inf
    message_loss: float = 0.0
    delay_steps: int = 0
    seed: int = 0
    memory_steps: int = 0

    def __post_init__(self) -> None:
        r = self.comm_range
        if not isinstance(r, int | float) or isinstance(r, bool) or math.isnan(r) or r < 0:
            raise ValueError(f"comm_range must be a non-negative number, got {r!r}")
        object.__setattr__(self, "comm_range", float(r))
        loss = check_number("message_loss", self.message_loss, sign="non-negative")
        if loss >= 1.0:
            raise ValueError(f"message_loss must lie in [0, 1), got {self.message_loss!r}")
        object.__setattr__(self, "message_loss", loss)
        for name in ("delay_steps", "seed", "memory_steps"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or (v < 0 and name != "seed"):
                raise ValueError(f"{name} must be a non-negative integer, got {v!r}")

    def to_dict(self) -> dict[str, float | int]:
        return dataclasses.asdict(self)


@dataclass
class DecentralizedRun:
    """A decentralized run: the search as the world saw it, and what each agent knew.

    Attributes
    ----------
    result : SearchResult
        Positions and the agents' own centroids and masses; ``mean_uncertainty``,
        ``phi`` and the snapshots are the world density (every search made);
        ``labels`` the cells claimed at the end (lowest index where claims overlap).
    agents : list of Agent
        The agents in their final state, their density copies included.
    communication : Communication
    overlap, gaps : ndarray of int, shape (n_times,)
        Cells claimed by two agents or more, and cells of the search space that some
        agent's sensor reaches but nobody claimed, at each instant.
    messages : dict
        Counts of deliveries ``sent``, ``delivered`` and ``lost``.
    """

    result: SearchResult
    agents: list[Agent]
    communication: Communication
    overlap: NDArray[np.int64]
    gaps: NDArray[np.int64]
    messages: dict[str, int] = field(default_factory=dict)


class DecentralizedSimulation:
    """A decentralized simulation, advanced one time instant per :meth:`step`.

    Parameters
    ----------
    space : Grid or Domain
    positions : array_like of shape (n_agents, n_dims)
    sensors : sequence of Sensor
    phi0 : array_like of shape ``grid.shape``
    options : SimulationOptions, optional
        Strategy (HSDS or HCDS), control law, stopping rule, backend.
    communication : Communication, optional
    """

    def __init__(
        self,
        space: Grid | Domain,
        positions: ArrayLike,
        sensors: Sequence[Sensor],
        phi0: ArrayLike,
        *,
        options: SimulationOptions | None = None,
        communication: Communication | None = None,
    ) -> None:
        opts = SimulationOptions() if options is None else options
        if not isinstance(opts.strategy, HSDS | HCDS):
            raise ValueError(
                "execution='decentralized' runs the strategies 'hsds' and 'hcds', "
                f"got {opts.strategy_name!r}"
            )
        if opts.occlusion:
            # An agent's window pass would need its neighbours' lines of sight too.
            raise ValueError("execution='decentralized' does not model occlusion; run it central")
        comm = Communication() if communication is None else communication
        domain, pos, team, phi = check_inputs(space, positions, sensors, phi0)
        opts.control.check(pos.shape[0])
        self.searches_on_arrival = opts.strategy.searches_on_arrival
        self.domain = domain
        self.grid = domain.grid
        self.options = opts
        self.communication = comm
        self.sensors = team
        self.world = phi
        n = pos.shape[0]
        self.agents = [
            Agent(
                i,
                n,
                domain,
                pos[i],
                team[i],
                phi,
                opts,
                memory_steps=comm.memory_steps,
                delay_steps=comm.delay_steps,
            )
            for i in range(n)
        ]
        self.bus = MessageBus(
            self.positions,
            comm_range=comm.comm_range,
            message_loss=comm.message_loss,
            delay_steps=comm.delay_steps,
            seed=comm.seed,
        )
        self.steps = 0
        self.done = False
        self._rec: dict[str, list[object]] = {k: [] for k in _RECORDED}
        self.snap_time: list[float] = [0.0]
        self.snaps: list[NDArray[np.float32]] = [phi.astype(np.float32)]
        for a in self.agents:
            a.check_done()
        self._instant()

    def positions(self) -> NDArray[np.float64]:
        """Where every agent is, shape (n_agents, n_dims)."""
        return np.stack([a.position for a in self.agents])

    @property
    def time(self) -> float:
        return self.steps * self.options.dt

    def _exchange(self) -> None:
        # Deliver, relay and deliver again until the bus holds nothing due now.
        while True:
            due = self.bus.due()
            if not due:
                return
            for receiver, msg in due:
                for relay in self.agents[receiver].hear(msg):
                    self.bus.send(receiver, relay)  # type: ignore[arg-type]

    def _search(self, searchers: list[Agent]) -> None:
        t = self.steps
        for a in searchers:
            event = a.compute(t, search=True)
            if event is not None:
                self._publish(a, event)
        self._exchange()

    def _publish(self, agent: Agent, event: SearchEvent) -> None:
        apply_search(self.domain, self.world, event, backend=self.options.backend)
        self.bus.send(agent.index, event)

    def _instant(self) -> None:
        t = self.steps
        self.bus.begin(t)
        for a in self.agents:
            self.bus.send(a.index, a.state(t))
        self._exchange()
        active = [a for a in self.agents if not a.done]
        searched: list[Agent] = []
        if self.searches_on_arrival and t > 0:
            self._search(active)
            searched = active
        else:
            for a in active:
                a.compute(t, search=False)
            if not self.searches_on_arrival:
                for a in active:
                    self.bus.send(a.index, a.vote(t))  # type: ignore[arg-type]
                self._exchange()
                searched = [a for a in active if a.ready_to_search(t)]
                self._search(searched)
        for a in active:
            a.check_done()
        self._record(bool(searched))
        keep = self.options.save_phi
        if keep == "all" or (keep == "searches" and searched):
            self.snap_time.append(self.time)
            self.snaps.append(self.world.astype(np.float32))
        if all(a.done for a in self.agents) or self.steps >= self.options.n_steps_max:
            self.done = True

    def _claims(self) -> tuple[NDArray[np.int32], NDArray[np.int32]]:
        count = np.zeros(self.grid.shape, dtype=np.int32)
        first = np.full(self.grid.shape, -1, dtype=np.int32)
        for a in self.agents:
            if a.window is None or a.cell is None:
                continue
            sl = a.window.slices
            count[sl] += a.cell
            view = first[sl]
            view[a.cell & (view < 0)] = a.index
        return count, first

    def _record(self, searched: bool) -> None:
        rec = self._rec
        rec["time"].append(self.time)
        rec["positions"].append(self.positions())
        rec["centroids"].append(np.stack([a.centroid for a in self.agents]))
        rec["mass"].append(np.array([a.mass for a in self.agents]))
        rec["mean_uncertainty"].append(self.domain.mean(self.world))
        rec["searched"].append(searched)
        rec["objective"].append(sum(a.objective for a in self.agents))
        count, _ = self._claims()
        rec["overlap"].append(int(np.count_nonzero(count > 1)))
        rec["gaps"].append(int(np.count_nonzero((count == 0) & self._reached_cells())))

    def _reached_cells(self) -> NDArray[np.bool_]:
        # Cells of the search space some sensor reaches from where the agents are now.
        labels = partition(
            self.domain,
            self.positions(),
            self.sensors,
            backend=self.options.backend,  # type: ignore[arg-type]
        ).labels
        return labels >= 0

    def step(self) -> None:
        """Advance one time instant: move, exchange states, compute, search, relay."""
        if self.done:
            return
        for a in self.agents:
            if not a.done:
                a.move()
        self.steps += 1
        self._instant()

    def run(self) -> DecentralizedRun:
        """Step until every agent has stopped or time is up."""
        while not self.done:
            self.step()
        return self.outcome()

    def result(self) -> SearchResult:
        rec = self._rec
        _, first = self._claims()
        labels = np.where(first >= 0, first, UNREACHED).astype(np.int32)
        if self.domain.mask is not None:
            labels[~self.domain.mask] = OUTSIDE
        snap_time, snaps = self.snap_time, self.snaps
        if self.options.save_phi == "none":
            snap_time, snaps = snap_time[:1], snaps[:1]
        return SearchResult(
            grid=self.grid,
            mask=self.domain.mask,
            sensors=tuple(self.sensors),
            strategy=self.options.strategy_name,
            time=np.asarray(rec["time"], dtype=np.float64),
            positions=np.stack(rec["positions"]),  # type: ignore[arg-type]
            centroids=np.stack(rec["centroids"]),  # type: ignore[arg-type]
            mass=np.stack(rec["mass"]),  # type: ignore[arg-type]
            mean_uncertainty=np.asarray(rec["mean_uncertainty"], dtype=np.float64),
            searched=np.asarray(rec["searched"], dtype=bool),
            objective=np.asarray(rec["objective"], dtype=np.float64),
            phi=self.world.copy(),
            labels=labels,
            snapshot_time=np.asarray(snap_time, dtype=np.float64),
            phi_snapshots=np.stack(snaps),
            settings=self.options.to_dict(),
        )

    def outcome(self) -> DecentralizedRun:
        bus = self.bus
        return DecentralizedRun(
            result=self.result(),
            agents=self.agents,
            communication=self.communication,
            overlap=np.asarray(self._rec["overlap"], dtype=np.int64),
            gaps=np.asarray(self._rec["gaps"], dtype=np.int64),
            messages={"sent": bus.sent, "delivered": bus.delivered, "lost": bus.lost},
        )


_RECORDED = (
    "time",
    "positions",
    "centroids",
    "mass",
    "mean_uncertainty",
    "searched",
    "objective",
    "overlap",
    "gaps",
)


def simulate_decentralized(
    space: Grid | Domain,
    positions: ArrayLike,
    sensors: Sequence[Sensor],
    phi0: ArrayLike,
    *,
    options: SimulationOptions | None = None,
    communication: Communication | None = None,
) -> DecentralizedRun:
    """Run a decentralized search to the end (see :class:`DecentralizedSimulation`).

    Returns
    -------
    DecentralizedRun
    """
    sim = DecentralizedSimulation(
        space, positions, sensors, phi0, options=options, communication=communication
    )
    return sim.run()


@dataclass(frozen=True)
class CommRanges:
    """Communication ranges a trajectory needs, one value per time instant.

    Attributes
    ----------
    delaunay : ndarray of shape (n_times,)
        Longest edge of the generalized Delaunay graph (agents whose cells share a face).
    cells : ndarray of shape (n_times,)
        The range at which every agent's cell, computed from the agents within it,
        is exactly its central cell (at least ``delaunay`` wherever cells border;
        more where range-limited sensors leave unreached cells between pieces).
    connected : ndarray of shape (n_times,)
        Longest edge of the Euclidean minimum spanning tree: the range at which the
        communication graph is connected, so relayed search events reach everyone.
    """

    delaunay: NDArray[np.float64]
    cells: NDArray[np.float64]
    connected: NDArray[np.float64]

    @property
    def sufficient(self) -> NDArray[np.float64]:
        """``max(cells, connected)``: decentralized equals central with this range."""
        return np.maximum(self.cells, self.connected)


def comm_ranges(
    space: Grid | Domain, positions: ArrayLike, sensors: Sequence[Sensor]
) -> CommRanges:
    """The communication ranges a trajectory needs (see :class:`CommRanges`).

    Parameters
    ----------
    space : Grid or Domain
    positions : array_like of shape (n_times, n_agents, n_dims)
        A trajectory, e.g. ``SearchResult.positions`` of the central run.
    sensors : sequence of Sensor

    Notes
    -----
    An agent that knows more agents claims fewer cells, never more, so the exactness of
    its cell is monotone in the range: for each agent the agents are added nearest
    first, starting from its farthest Delaunay neighbour, until its window pass gives
    its central cell.
    """
    domain = as_domain(space)
    traj = np.asarray(positions, dtype=np.float64)
    if traj.ndim != 3 or traj.shape[2] != domain.ndim:
        raise ValueError(
            f"positions must have shape (n_times, n_agents, {domain.ndim}), got {traj.shape}"
        )
    # Here, not at module top: scipy.sparse is a fifth of a second that importing the
    # package (and every run) would otherwise pay for this one function.
    from scipy.sparse.csgraph import minimum_spanning_tree

    team = check_sensors(sensors, traj.shape[1])
    n_times, n = traj.shape[:2]
    out = {k: np.zeros(n_times) for k in ("delaunay", "cells", "connected")}
    for t, pos in enumerate(traj):
        pos = np.ascontiguousarray(pos)
        part = partition(domain, pos, team)
        dist = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
        own_edge = np.zeros(n)
        for i, j in part.neighbors:
            own_edge[i] = max(own_edge[i], dist[i, j])
            own_edge[j] = max(own_edge[j], dist[i, j])
        out["delaunay"][t] = own_edge.max(initial=0.0)
        if n > 1:
            out["connected"][t] = float(minimum_spanning_tree(dist).toarray().max())
        out["cells"][t] = max(
            (
                _cell_range(domain, part.labels, pos, team, i, dist[i], own_edge[i])
                for i in range(n)
            ),
            default=0.0,
        )
    return CommRanges(**out)


def _cell_range(
    domain: Domain,
    labels: NDArray[np.int32],
    pos: NDArray[np.float64],
    team: Sequence[Sensor],
    i: int,
    dist: NDArray[np.float64],
    start: float,
) -> float:
    """The smallest range at which agent ``i`` computes exactly its cell of ``labels``."""
    others = [j for j in np.argsort(dist, kind="stable").tolist() if j != i]
    k = sum(1 for j in others if dist[j] <= start)
    truth = labels == i
    while True:
        known = sorted([i, *others[:k]])
        local = local_pass(
            domain,
            known.index(i),
            pos[known],
            [team[j] for j in known],
            None,
            search=False,
            backend="numba",
        )
        mine = np.zeros(labels.shape, dtype=bool)
        if local is not None:
            mine[local[0].slices] = local[2].partition.labels == known.index(i)
        if np.array_equal(mine, truth) or k == len(others):
            return float(dist[others[k - 1]]) if k else 0.0
        k += 1


def sufficient_comm_range(
    space: Grid | Domain, positions: ArrayLike, sensors: Sequence[Sensor]
) -> NDArray[np.float64]:
    """The range that makes decentralized execution equal the central one, per instant.

    ``comm_ranges(space, positions, sensors).sufficient``: every agent hears every agent
    it needs for its exact cell, and the communication graph is connected. Its maximum
    over a central run's ``positions`` suffices for the whole run.

    Returns
    -------
    ndarray of shape (n_times,)
    """
    return comm_ranges(space, positions, sensors).sufficient


def run_execution(
    execution: str,
    space: Grid | Domain,
    positions: ArrayLike,
    sensors: Sequence[Sensor],
    phi0: ArrayLike,
    options: SimulationOptions,
    comm_range: float,
    message_loss: float,
    delay_steps: int,
) -> SearchResult:
    """:func:`gvsearch.simulate`'s entry for an ``execution`` other than ``"central"``."""
    if execution != "decentralized":
        raise ValueError(f"execution must be 'central' or 'decentralized', got {execution!r}")
    comm = Communication(comm_range=comm_range, message_loss=message_loss, delay_steps=delay_steps)
    return simulate_decentralized(
        space, positions, sensors, phi0, options=options, communication=comm
    ).result


def communication_from_dict(execution: dict[str, Any]) -> Communication:
    """A :class:`Communication` from an ``execution`` table (``mode = "decentralized"``).

    Raises
    ------
    ValueError
        Naming ``execution.KEY`` and the value, for an unknown key or a bad value.
    """
    if not isinstance(execution, dict):
        raise ValueError(f"execution must be a table, got {execution!r}")
    data = dict(execution)
    mode = data.pop("mode", "decentralized")
    if mode != "decentralized":
        raise ValueError(f"execution.mode must be 'decentralized', got {mode!r}")
    known = {f.name for f in dataclasses.fields(Communication)}
    for key in data:
        if key not in known:
            raise ValueError(
                f"execution.{key} is not a key; the keys are mode, {', '.join(known)}"
            )
    try:
        return Communication(**data)
    except ValueError as exc:
        raise ValueError(f"execution.{exc}") from None


def simulate_scenario(
    scenario: Scenario, execution: dict[str, Any], **overrides: Any
) -> SearchResult:
    """Run a scenario decentralized, as its ``execution`` table says.

    Parameters
    ----------
    scenario : Scenario
    execution : dict
        ``mode = "decentralized"`` and the fields of :class:`Communication`.
    **overrides
        Fields of :class:`~gvsearch.SimulationOptions` to replace (``save_phi="none"``).

    Returns
    -------
    SearchResult
    """
    comm = communication_from_dict(execution)
    return simulate_decentralized(
        scenario.grid(),
        scenario.positions(),
        scenario.sensors(),
        scenario.initial_density(),
        options=scenario.options(**overrides),
        communication=comm,
    ).result
