"""Messages between agents and the in-process bus that carries them.

Two kinds of message travel:

* :class:`State`: where an agent is, its sensor, whether it has converged (HSDS) and
  whether it has stopped. Heard by the agents within ``comm_range`` of the sender, one
  hop, never relayed: an agent's partition only needs its neighbours.
* :class:`SearchEvent`: one agent searched its cell: who, at which time instant, from
  where, with which sensor, and the cell itself (its window and the cells of it the
  agent won). Every receiver applies the same search update to its own copy of the
  density and relays the event once, so it floods the communication graph.

The bus is deterministic: a message is lost with probability ``message_loss``, drawn
from a generator seeded by ``(seed, time instant, round)`` in the order of (sender,
receiver, key), and arrives ``delay_steps`` time instants after it was sent.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from ..core._sensors import Sensor

__all__ = ["Message", "MessageBus", "SearchEvent", "State"]


@dataclass(frozen=True)
class State:
    """An agent's broadcast at one time instant.

    Attributes
    ----------
    sender : int
    time : int
        Time instant (step count) at which it was sent.
    position : ndarray of shape (n_dims,)
    sensor : Sensor
    converged : bool
        Within ``tolerance`` of its centroid (what HSDS waits for).
    done : bool
        It believes the target reached and has stopped.
    """

    sender: int
    time: int
    position: NDArray[np.float64]
    sensor: Sensor
    converged: bool = False
    done: bool = False

    @property
    def key(self) -> tuple[str, int, int]:
        return ("state", self.sender, self.time)


@dataclass(frozen=True)
class SearchEvent:
    """A search of one agent's cell: enough for any receiver to repeat its update.

    Attributes
    ----------
    sender : int
    time : int
    position : ndarray of shape (n_dims,)
    sensor : Sensor
    start, stop : tuple of int
        The searcher's window, cell index ranges of the global grid.
    cell : ndarray of bool, shape ``stop - start``
        The cells of the window the searcher won (and searched).
    """

    sender: int
    time: int
    position: NDArray[np.float64]
    sensor: Sensor
    start: tuple[int, ...]
    stop: tuple[int, ...]
    cell: NDArray[np.bool_] = field(repr=False)

    @property
    def key(self) -> tuple[str, int, int]:
        return ("search", self.sender, self.time)


Message = State | SearchEvent


@dataclass(frozen=True)
class _Pending:
    due: int
    sender: int
    receiver: int
    message: Message


class MessageBus:
    """Carries messages between agents by range, with seeded loss and delay.

    Parameters
    ----------
    positions : callable
        ``positions()`` -> ndarray of shape (n_agents, n_dims): where every agent is
        now (the physics decides who is in range, not what the agents believe).
    comm_range : float
        Agents farther apart than this do not hear each other (``inf``: all do).
    message_loss : float in [0, 1)
        Probability that one delivery of one message is lost.
    delay_steps : int
        Time instants between sending and arrival.
    seed : int
    """

    def __init__(
        self,
        positions: Callable[[], NDArray[np.float64]],
        *,
        comm_range: float,
        message_loss: float,
        delay_steps: int,
        seed: int,
    ) -> None:
        self._positions = positions
        self.comm_range = comm_range
        self.message_loss = message_loss
        self.delay_steps = delay_steps
        self.seed = seed
        self._outbox: list[tuple[int, Message]] = []
        self._pending: list[_Pending] = []
        self._round = 0
        self._time = 0
        self.sent = 0
        self.delivered = 0
        self.lost = 0

    def begin(self, time: int) -> None:
        """Start time instant ``time`` (the rounds of the loss generator restart)."""
        self._time = time
        self._round = 0

    def send(self, sender: int, message: Message) -> None:
        """Broadcast ``message`` from ``sender`` to everyone in range (at :meth:`flush`)."""
        self._outbox.append((sender, message))

    def flush(self) -> None:
        """Hand the messages sent since the last flush to the receivers in range."""
        if not self._outbox:
            return
        pos = self._positions()
        rng = None
        if self.message_loss > 0:
            rng = np.random.default_rng([self.seed, self._time, self._round])
        self._round += 1
        outbox = sorted(self._outbox, key=lambda sm: (sm[0], sm[1].key))
        self._outbox = []
        for sender, msg in outbox:
            dist = np.linalg.norm(pos - pos[sender], axis=1)
            for receiver in np.flatnonzero(dist <= self.comm_range).tolist():
                if receiver == sender:
                    continue
                self.sent += 1
                if rng is not None and rng.random() < self.message_loss:
                    self.lost += 1
                    continue
                self._pending.append(
                    _Pending(self._time + self.delay_steps, sender, receiver, msg)
                )

    def due(self) -> list[tuple[int, Message]]:
        """(receiver, message) pairs arriving now, in a fixed order; removed from the bus."""
        self.flush()
        now = [p for p in self._pending if p.due <= self._time]
        self._pending = [p for p in self._pending if p.due > self._time]
        self.delivered += len(now)
        now.sort(key=lambda p: (p.receiver, p.message.key, p.sender))
        return [(p.receiver, p.message) for p in now]
