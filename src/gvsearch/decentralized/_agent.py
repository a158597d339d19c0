"""One agent of a decentralized search: what it knows, what it computes, what it sends.

An :class:`Agent` knows its own position, sensor, control law and options, its own copy
of the uncertainty density, and what the messages it heard told it: the latest
:class:`~._bus.State` of each neighbour, the search events of everyone (relayed), and
HSDS's convergence votes. From that alone it computes its cell, over only the window of
the grid it can win (:func:`~._window.candidate_window`), its generalized centroid, its
velocity, and its search update.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..core._partition import PassResult, evaluate
from ..core._sensors import Sensor
from ..core._team import Team
from ..space._domain import Domain
from ..strategies._control import ControlLaw
from ..strategies._options import SimulationOptions
from ._bus import Message, SearchEvent, State
from ._window import Window, candidate_window

__all__ = ["Agent", "Vote", "apply_search", "local_pass", "own_control"]


@dataclass(frozen=True)
class Vote:
    """HSDS: whether ``sender`` has converged at instant ``time`` (relayed to everyone)."""

    sender: int
    time: int
    converged: bool

    @property
    def key(self) -> tuple[str, int, int]:
        return ("vote", self.sender, self.time)


def own_control(control: ControlLaw, index: int) -> ControlLaw:
    """The team's control law as it applies to agent ``index`` alone.

    Per-agent parameters (tuples, such as a per-agent ``max_speed``) are cut to the
    agent's own value, so the law can be evaluated on one row.
    """
    if not dataclasses.is_dataclass(control):
        return control
    changes = {
        f.name: getattr(control, f.name)[index]
        for f in dataclasses.fields(control)
        if isinstance(getattr(control, f.name), tuple)
    }
    return dataclasses.replace(control, **changes) if changes else control


class Agent:
    """One agent with its own density copy and only the knowledge its messages give.

    Parameters
    ----------
    index : int
        Its identity, 0 .. n_agents - 1 (ties in the partition go to the lower index).
    n_agents : int
        Size of the team (what HSDS's "everyone has converged" counts).
    domain : Domain
    position : ndarray of shape (n_dims,)
    sensor : Sensor
    phi0 : ndarray of shape ``grid.shape``
        Initial density, zero outside the domain's mask; the agent keeps its own copy.
    options : SimulationOptions
        The team's options; the agent uses its own share of the control law.
    memory_steps : int, default 0
        Keep using a neighbour's state up to this many instants after it was expected
        (``stale_after`` below); 0 uses only states sent ``delay_steps`` ago.
    delay_steps : int, default 0
        How late states arrive.

    Attributes
    ----------
    position, centroid : ndarray of shape (n_dims,)
    mass : float
    phi : ndarray of shape ``grid.shape``
        The agent's copy of the density.
    window : Window or None
        Where it computed its cell at its last pass (None: it can win nothing).
    cell : ndarray of bool or None
        Its cell inside ``window``.
    done : bool
        Its copy's mean is at most the target: it has stopped.
    """

    def __init__(
        self,
        index: int,
        n_agents: int,
        domain: Domain,
        position: NDArray[np.float64],
        sensor: Sensor,
        phi0: NDArray[np.float64],
        options: SimulationOptions,
        *,
        memory_steps: int = 0,
        delay_steps: int = 0,
    ) -> None:
        self.index = index
        self.n_agents = n_agents
        self.domain = domain
        self.position = np.array(position, dtype=np.float64)
        self.sensor = sensor
        self.phi = np.array(phi0, dtype=np.float64, order="C")
        self.options = options
        self.control = own_control(options.control, index)
        self.stale_after = delay_steps + memory_steps
        self.centroid = self.position.copy()
        self.mass = 0.0
        self.objective = 0.0
        self.window: Window | None = None
        self.cell: NDArray[np.bool_] | None = None
        self.neighbors: tuple[int, ...] = ()
        self.known: dict[int, State] = {}
        self.votes: dict[int, Vote] = {}
        self.seen: set[tuple[str, int, int]] = set()
        self.absent: set[int] = set()
        self.last_search = -1
        self.steps_since_search = 0
        self.done = False

    # ------------------------------------------------------------------ messages

    def state(self, time: int) -> State:
        """Its broadcast at instant ``time``."""
        err = float(np.linalg.norm(self.position - self.centroid))
        return State(
            sender=self.index,
            time=time,
            position=self.position.copy(),
            sensor=self.sensor,
            converged=err <= self.options.tolerance,
            done=self.done,
        )

    def vote(self, time: int) -> Vote:
        err = float(np.linalg.norm(self.position - self.centroid))
        return Vote(self.index, time, err <= self.options.tolerance)

    def hear(self, message: Message | Vote) -> list[Message | Vote]:
        """Take in one message; returns what to relay (events and votes heard first)."""
        if message.key in self.seen or message.sender == self.index:
            return []
        if isinstance(message, State):
            self.absent.discard(message.sender)
            old = self.known.get(message.sender)
            if old is None or old.time <= message.time:
                self.known[message.sender] = message
            return []
        self.seen.add(message.key)
        if isinstance(message, Vote):
            old_vote = self.votes.get(message.sender)
            if old_vote is None or old_vote.time <= message.time:
                self.votes[message.sender] = message
        else:
            self.apply(message)
        return [message]

    def forget(self, sender: int) -> None:
        """Drop what it knows of ``sender`` (a node that timed out) until it is heard again.

        Its cell goes to the others (they no longer count it as a neighbour) and HSDS
        stops waiting for its vote.
        """
        self.known.pop(sender, None)
        self.votes.pop(sender, None)
        self.absent.add(sender)

    def team(self, time: int) -> list[State]:
        """Itself and the neighbours whose states are fresh enough, by index."""
        fresh = [
            s
            for j, s in self.known.items()
            if 0 <= time - s.time <= self.stale_after and j != self.index
        ]
        return sorted([self.state(time), *fresh], key=lambda s: s.sender)

    # ------------------------------------------------------------------ computing

    def compute(self, time: int, *, search: bool) -> SearchEvent | None:
        """Its cell, centroid and (``search=True``) search update, from what it knows.

        Returns
        -------
        SearchEvent or None
            The search it made, for the bus; None when it did not search or owns no cell.
        """
        team = self.team(time)
        me = next(r for r, s in enumerate(team) if s.sender == self.index)
        pos = np.ascontiguousarray(np.stack([s.position for s in team]))
        self.neighbors = tuple(s.sender for s in team if s.sender != self.index)
        local = local_pass(
            self.domain,
            me,
            pos,
            [s.sensor for s in team],
            self.phi,
            search=search,
            backend=self.options.backend,
        )
        self.window = None if local is None else local[0]
        if local is None:
            self.cell, self.centroid, self.mass, self.objective = (
                None,
                self.position.copy(),
                0.0,
                0.0,
            )
            return None
        win, rho, res = local
        assert rho is not None  # the agent always passes its density copy
        own = res.partition.labels == me
        self.cell = own
        self.centroid = res.centroids[me].copy()
        self.mass = float(res.mass[me])
        dv = win.grid.cell_volume
        self.objective = float(np.sum(rho[own] * res.partition.value[own])) * dv
        if not search:
            return None
        self.last_search = time
        self.steps_since_search = 0
        key = ("search", self.index, time)
        self.seen.add(key)
        if not own.any():
            return None
        assert res.phi is not None  # a pass with search returns its density
        view = self.phi[win.slices]
        view[own] = res.phi[own]
        return SearchEvent(
            sender=self.index,
            time=time,
            position=self.position.copy(),
            sensor=self.sensor,
            start=tuple(s.start for s in win.slices),
            stop=tuple(s.stop for s in win.slices),
            cell=own,
        )

    def apply(self, event: SearchEvent) -> None:
        """Repeat another agent's search update on this agent's copy of the density."""
        apply_search(self.domain, self.phi, event, backend=self.options.backend)

    def ready_to_search(self, time: int) -> bool:
        """HSDS: everyone voted converged since the last search, or the step cap is hit."""
        cap = self.options.max_deploy_steps
        if cap is not None and self.steps_since_search >= cap:
            return True
        if not self.vote(time).converged:
            return False
        others = [j for j in range(self.n_agents) if j != self.index and j not in self.absent]
        return all(
            j in self.votes and self.votes[j].converged and self.votes[j].time > self.last_search
            for j in others
        )

    def velocity(self) -> NDArray[np.float64]:
        """Its control law toward its own centroid, shape (n_dims,)."""
        if self.done:
            return np.zeros_like(self.position)
        return self.control.velocity(self.position[None], self.centroid[None])[0]

    def move(self, velocity: NDArray[np.float64] | None = None) -> None:
        """One time step of ``p <- p + dt u`` inside the domain."""
        u = self.velocity() if velocity is None else velocity
        end = self.position + self.options.dt * u
        self.position = np.ascontiguousarray(
            self.domain.move(self.position[None], end[None])[0], dtype=np.float64
        )
        self.steps_since_search += 1

    def mean(self) -> float:
        """Mean of its copy of the density over the search space."""
        grid = self.domain.grid
        return float(self.phi.sum()) * grid.cell_volume / self.domain.volume

    def check_done(self) -> bool:
        self.done = self.done or self.mean() <= self.options.target
        return self.done


def local_pass(
    domain: Domain,
    me: int,
    positions: NDArray[np.float64],
    sensors: Sequence[Sensor],
    phi: NDArray[np.float64] | None,
    *,
    search: bool,
    backend: str,
) -> tuple[Window, NDArray[np.float64] | None, PassResult] | None:
    """The pass over the window agent ``me`` can win, with the team it knows.

    Parameters
    ----------
    domain : Domain
    me : int
        Row of the agent in ``positions``.
    positions : ndarray of shape (n_known, n_dims)
        The agent and its known neighbours, in the order of their global indices (ties
        of the partition go to the lower index, as in the central pass).
    sensors : sequence of Sensor, one per row
    phi : ndarray of shape ``grid.shape`` or None
        The agent's copy of the density (None: partition only).
    search, backend
        As for :func:`gvsearch.voronoi_pass`.

    Returns
    -------
    (window, density over the window before the pass, pass result) or None
        None when the agent can win no cell against these neighbours.
    """
    team = Team(sensors)
    win = candidate_window(domain, me, positions, sensors, team.log_space)
    if win is None:
        return None
    rho = None if phi is None else np.ascontiguousarray(phi[win.slices])
    res = evaluate(win, positions, team, rho, search=search, backend=backend)
    return win, rho, res


def apply_search(
    domain: Domain, phi: NDArray[np.float64], event: SearchEvent, *, backend: str = "numpy"
) -> None:
    """Apply ``event`` to the density ``phi`` in place: the searcher's update on its cell.

    ``phi <- phi - phi f`` on the event's cells, with ``f`` the searcher's node function
    at the distances the passes compute (same cell centres, same order of operations),
    so the cost is the cell's size, not its window's. ``backend`` is accepted for
    symmetry with the passes; the update is plain numpy.
    """
    if not event.cell.any():
        return
    win = Window(domain, event.start, event.stop)
    idx = np.nonzero(event.cell)
    r2 = np.zeros(idx[0].size)
    for k, (ax, i) in enumerate(zip(win.grid.axes, idx)):
        dk = ax[i] - event.position[k]
        r2 += dk * dk
    f = np.asarray(event.sensor.node(r2), dtype=np.float64)
    view = phi[win.slices]
    rho = view[idx]
    view[idx] = rho - rho * f
