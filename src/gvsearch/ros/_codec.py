"""The agents' messages as JSON text, for ``std_msgs/String`` topics.

Floats go through ``repr`` (what :mod:`json` writes), which reads back bit for bit, so
nodes that exchange these messages compute exactly what the in-process bus computes.
A search event's cell travels as the window's index ranges and the cell's bits
(``numpy.packbits``, base64).
"""

from __future__ import annotations

import base64
import json
from typing import Any

import numpy as np

from ..core._sensors import sensor_from_dict, sensor_to_dict
from ..decentralized import SearchEvent, State, Vote

__all__ = ["decode", "encode"]

Message = State | SearchEvent | Vote


def encode(message: Message) -> str:
    """JSON text of a :class:`State`, :class:`SearchEvent` or :class:`Vote`."""
    if isinstance(message, Vote):
        data: dict[str, Any] = {"kind": "vote", "converged": message.converged}
    elif isinstance(message, State):
        data = {
            "kind": "state",
            "position": message.position.tolist(),
            "sensor": sensor_to_dict(message.sensor),
            "converged": message.converged,
            "done": message.done,
        }
    else:
        cell = np.ascontiguousarray(message.cell, dtype=bool)
        data = {
            "kind": "search",
            "position": message.position.tolist(),
            "sensor": sensor_to_dict(message.sensor),
            "start": list(message.start),
            "stop": list(message.stop),
            "cell": base64.b64encode(np.packbits(cell.ravel()).tobytes()).decode("ascii"),
        }
    data |= {"sender": message.sender, "time": message.time}
    return json.dumps(data)


def decode(text: str) -> Message:
    """Inverse of :func:`encode` (raises ValueError on text that is not one)."""
    try:
        data = json.loads(text)
        kind = data["kind"]
        sender, time = int(data["sender"]), int(data["time"])
        if kind == "vote":
            return Vote(sender, time, bool(data["converged"]))
        position = np.asarray(data["position"], dtype=np.float64)
        sensor = sensor_from_dict(data["sensor"])
        if kind == "state":
            return State(
                sender, time, position, sensor, bool(data["converged"]), bool(data["done"])
            )
        if kind == "search":
            start = tuple(int(v) for v in data["start"])
            stop = tuple(int(v) for v in data["stop"])
            shape = tuple(b - a for a, b in zip(start, stop))
            bits = np.frombuffer(base64.b64decode(data["cell"]), dtype=np.uint8)
            cell = np.unpackbits(bits, count=int(np.prod(shape))).astype(bool).reshape(shape)
            return SearchEvent(sender, time, position, sensor, start, stop, cell)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"not a gvsearch message: {exc}") from None
    raise ValueError(f"not a gvsearch message: unknown kind {kind!r}")
