"""Checkpoints: a simulation's whole state in one ``.npz`` file, checked before use.

A checkpoint carries a signature of everything that decides the run (options, grid,
mask, sensors); it is restored only into a simulation with the same signature, and
every array is checked for its shape and type first, so a crafted or truncated file
is refused with a clear message instead of reaching the kernel.
"""

from __future__ import annotations

import hashlib
import json
import os
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .._io import atomic_write
from ..core._sensors import sensor_to_dict

if TYPE_CHECKING:
    from ._simulation import Simulation

__all__ = ["RECORDS", "read_checkpoint", "signature", "write_checkpoint"]

#: What a simulation records at every time instant (and a checkpoint saves).
RECORDS = (
    "time",
    "positions",
    "centroids",
    "mass",
    "mean_uncertainty",
    "searched",
    "objective",
    "removed",
)


def signature(sim: Simulation) -> str:
    """JSON text of everything that must match for a checkpoint to be resumed."""
    grid = sim.grid
    mask = sim.domain.mask
    return json.dumps(
        {
            "settings": sim.options.to_dict(),
            "grid": [grid.lower.tolist(), grid.upper.tolist(), list(grid.shape)],
            "mask": None if mask is None else hashlib.sha256(mask.tobytes()).hexdigest(),
            "sensors": [sensor_to_dict(s) for s in sim.team.sensors],
            "start": _start_digest(sim),
        },
        sort_keys=True,
    )


def _start_digest(sim: Simulation) -> str:
    # Where the agents started and the initial density: with the settings, grid and
    # sensors, all that a scenario decides. Two scenarios differing only there must
    # not share a checkpoint.
    h = hashlib.sha256(np.ascontiguousarray(sim.records["positions"][0]).tobytes())
    h.update(np.ascontiguousarray(sim.snaps[0]).tobytes())
    return h.hexdigest()


def write_checkpoint(sim: Simulation, path: str | os.PathLike[str]) -> Path:
    """Write ``sim``'s state to ``path`` atomically; returns the path."""
    rec = {f"rec_{k}": np.asarray(sim.records[k]) for k in RECORDS}
    state = {f"strategy_{k}": np.asarray(v) for k, v in sim.state.items()}
    arrays = {
        "signature": np.array(signature(sim)),
        "steps": np.array(sim.steps),
        "steps_since_search": np.array(sim.steps_since_search),
        "done": np.array(sim.done),
        "pos": sim.pos,
        "phi": sim.phi,
        "snap_time": np.asarray(sim.snap_time),
        "snaps": np.stack(sim.snaps),
        **rec,
        **state,
    }
    return atomic_write(path, lambda tmp: np.savez(tmp, **arrays))  # type: ignore[arg-type]


def _check(path: object, state: dict[str, Any], name: str, shape: tuple[int | None, ...]) -> None:
    arr = state.get(name)
    if arr is None:
        raise ValueError(f"checkpoint {path} has no {name!r} array")
    ok = arr.ndim == len(shape) and all(s is None or s == t for s, t in zip(shape, arr.shape))
    if not ok or arr.dtype.kind not in "biuf":
        raise ValueError(
            f"checkpoint {path}: {name!r} has shape {arr.shape} and dtype {arr.dtype}, "
            f"expected shape {tuple('*' if s is None else s for s in shape)} of numbers"
        )
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise ValueError(f"checkpoint {path}: {name!r} holds NaN or infinite values")


def read_checkpoint(sim: Simulation, path: str | os.PathLike[str]) -> None:
    """Put the state saved at ``path`` into ``sim`` (raises ValueError if it does not fit)."""
    try:
        with np.load(path, allow_pickle=False) as data:
            state = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(f"cannot read checkpoint {path}: {exc}") from None
    sig = state.get("signature")
    if sig is None or sig.dtype.kind != "U" or sig.shape != ():
        raise ValueError(f"checkpoint {path} has no signature: not a gvsearch checkpoint")
    if str(sig) != signature(sim):
        raise ValueError(f"checkpoint {path} belongs to another scenario or settings")
    n, d = sim.pos.shape
    for name in ("steps", "steps_since_search", "done"):
        _check(path, state, name, ())
    _check(path, state, "pos", (n, d))
    _check(path, state, "phi", sim.grid.shape)
    _check(path, state, "snap_time", (None,))
    n_snaps = state["snap_time"].shape[0]
    _check(path, state, "snaps", (n_snaps, *sim.grid.shape))
    _check(path, state, "rec_time", (None,))
    t = state["rec_time"].shape[0]
    shapes = {
        "positions": (t, n, d),
        "centroids": (t, n, d),
        "mass": (t, n),
        "mean_uncertainty": (t,),
        "searched": (t,),
        "objective": (t,),
        "removed": (t, n),
    }
    for key, shape in shapes.items():
        _check(path, state, f"rec_{key}", shape)
    saved = {k for k in state if k.startswith("strategy_")}
    if saved != {f"strategy_{k}" for k in sim.state}:
        raise ValueError(
            f"checkpoint {path}: strategy state {sorted(saved)} does not fit the strategy"
        )
    for key, value in sim.state.items():
        _check(path, state, f"strategy_{key}", np.shape(value))
    steps = int(state["steps"])
    if not 0 <= steps <= sim.n_steps_max or t != steps + 1:
        raise ValueError(f"checkpoint {path}: {t} records do not fit {steps} steps")
    sim.steps = steps
    sim.steps_since_search = int(state["steps_since_search"])
    sim.done = bool(state["done"])
    sim.pos = np.ascontiguousarray(state["pos"], dtype=np.float64)
    sim.phi = np.ascontiguousarray(state["phi"], dtype=np.float64)
    sim.snap_time = state["snap_time"].astype(np.float64).tolist()
    sim.snaps = list(state["snaps"].astype(np.float32))
    sim.records = {k: list(state[f"rec_{k}"]) for k in RECORDS}
    sim.records["time"] = [float(x) for x in sim.records["time"]]
    sim.records["searched"] = [bool(x) for x in sim.records["searched"]]
    sim.state = {k[len("strategy_") :]: v for k, v in state.items() if k.startswith("strategy_")}
