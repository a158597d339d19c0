"""The numba backend: prepares buffers for the compiled kernel and calls it.

The kernel (``_numba_kernel.py``) takes prepared arrays only and knows nothing of
grids, teams or workspaces; this adapter is the one place that builds them.
"""

from __future__ import annotations

import atexit
import multiprocessing
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from ..space._grid import Grid
from . import config
from ._backends import PassOutput
from ._team import Team, Workspace

__all__ = ["load_kernel", "numba_pass"]


def _read_only(a: NDArray, shape: tuple[int, ...]) -> NDArray:
    # One array type for every input the kernel only reads, whatever the caller's flags:
    # each distinct type would be a separate compilation of the whole kernel.
    view = np.ascontiguousarray(a).reshape(shape).view()
    view.flags.writeable = False
    return view


def _padded(points: NDArray[np.float64]) -> NDArray[np.float64]:
    # The kernel's grid is 3-D: a 2-D point gets the coordinate 0 of the unit axis in front.
    out = np.zeros((points.shape[0], 3))
    out[:, 3 - points.shape[1] :] = points
    return out


_NO_OUTPUT = np.zeros((1, 1, 1))  # never written: the kernel writes it only when searching
_FLAT = _read_only(np.zeros(1), (1,))


@lru_cache(maxsize=4)
def _stand_ins(n_row: int) -> tuple[NDArray[np.float64], NDArray[np.uint8]]:
    # The kernel's row loops read a density and a mask unconditionally: without them,
    # they read a row of zeros and a row of ones.
    return (
        _read_only(np.zeros(n_row), (1, 1, n_row)),
        _read_only(np.ones(n_row, dtype=np.uint8), (1, 1, n_row)),
    )


@lru_cache(maxsize=16)
def _sizes(sizes: tuple[int, int, int]) -> NDArray[np.int64]:
    # Cached: building small arrays is a measurable part of a pass on a small grid.
    return _read_only(np.array(sizes, dtype=np.int64), (3,))


class _Geometry(NamedTuple):
    """What the kernel needs of a grid and a workspace, prepared once per workspace."""

    shape3: tuple[int, ...]
    geom: tuple[NDArray, ...]  # (ax, ay, az, tile, block, dense), as fused_pass documents it
    labels: NDArray[np.int32]  # the workspace's buffers, in the padded 3-D shape
    value: NDArray[np.float64]
    no_phi: NDArray[np.float64]
    no_mask: NDArray[np.uint8]
    serial: bool
    #: The kernel's views of the densities and masks of earlier passes (_kept), by
    #: their use and the id of the caller's array.
    kept: dict[tuple[str, int], tuple[NDArray, NDArray]]
    #: The agents' positions padded to 3-D, by their number (_padded_into).
    pos3: dict[int, NDArray[np.float64]]
    #: Blocks of the grid: the most chunks of partial sums a pass can have.
    n_blocks: int
    #: The chunks' partial sums of the last pass, by their number and the agents'
    #: (_sums_for).
    sums: dict[tuple[int, int], tuple[NDArray[np.float64], ...]]


def _geometry(grid: Grid, ws: Workspace) -> _Geometry:
    d = grid.ndim
    # The kernel's grid is 3-D with its last axis contiguous: a 2-D grid gets a unit
    # axis in front, so that its rows stay the kernel's rows.
    pad = (1,) * (3 - d)
    shape3 = pad + grid.shape
    tile = _sizes(pad + (config.TILE_2D if d == 2 else config.TILE_3D))
    block = _sizes(pad + (config.BLOCK_2D if d == 2 else config.BLOCK_3D))
    if not (isinstance(config.DENSE_ROW, int) and config.DENSE_ROW >= 1):
        raise ValueError(
            f"config.DENSE_ROW must be a number of cells, 1 or more, got {config.DENSE_ROW!r}"
        )
    dense = _sizes((config.DENSE_ROW, config.DENSE_CANDIDATES, 0))
    # A row of the kernel spans up to a block along the contiguous axis.
    no_phi, no_mask = _stand_ins(int(tile[2] * block[2]))
    return _Geometry(
        shape3=shape3,
        geom=(*(_FLAT,) * (3 - d), *grid.axes, tile, block, dense),
        labels=ws.labels.reshape(shape3),
        value=ws.value.reshape(shape3),
        no_phi=no_phi,
        no_mask=no_mask,
        serial=grid.n_cells < config.PARALLEL_MIN_CELLS,
        kept={},
        pos3={},
        # Blocks along each axis, the last one maybe partial (-(-n // b): n / b rounded up).
        n_blocks=int(np.prod(-(-np.array(shape3) // (tile * block)))),
        sums={},
    )


def _kept(
    g: _Geometry, use: str, src: NDArray, view: Callable[[NDArray], NDArray], own: bool
) -> NDArray:
    """``view(src)``, or the view it gave for this very array and ``use`` on an earlier
    pass.

    On a small grid, making the kernel's views again (and checking that they share no
    memory with what the pass writes) is a measurable share of a pass, and a caller
    hands in the same arrays pass after pass: a domain's mask, the density a search
    wrote last. Only views of ``src``'s own memory are kept, never copies, so that a
    kept view reads what ``src`` holds now. A view holds its array's memory, so of the
    caller's arrays only the last one of each ``use`` is kept (a workspace holds on to
    no more than that); of the workspace's ``own`` buffers, each.
    """
    key = (use, id(src) if own else 0)
    hit = g.kept.get(key)
    if hit is not None and hit[0] is src:
        return hit[1]
    out = view(src)
    if np.may_share_memory(out, src):
        g.kept[key] = (src, out)
    else:
        g.kept.pop(key, None)  # nor the array the last pass read
    return out


def _padded_into(g: _Geometry, pos: NDArray[np.float64]) -> NDArray[np.float64]:
    # _padded into a buffer of the workspace's: the kernel reads it during the pass only.
    n, d = pos.shape
    out = g.pos3.get(n)
    if out is None:
        out = g.pos3[n] = np.zeros((n, 3))
    if n <= 64:
        out[:, 3 - d :] = pos  # one copy: 0.5 us for 5 agents, against 0.9 per axis
    else:
        # numpy copies a block of rows row by row: 7 us for 1000 agents, where a copy
        # per axis takes 2.
        for k in range(d):
            out[:, 3 - d + k] = pos[:, k]
    return out


def _sums_for(g: _Geometry, n_chunks: int, n_agents: int) -> tuple[NDArray[np.float64], ...]:
    # The kernel's partial sums, kept for the next pass (the sweep zeroes each chunk's
    # as it takes it): made afresh, they were 4 allocations and page faults a pass.
    key = (n_chunks, n_agents)
    sums = g.sums.get(key)
    if sums is None:
        g.sums.clear()  # the last pass's only
        sums = g.sums[key] = (
            np.empty((n_chunks, n_agents)),
            np.empty((n_chunks, n_agents, 3)),
            np.empty(n_chunks),
            np.empty((n_chunks, n_agents)),
        )
    return sums


def numba_pass(
    grid: Grid,
    pos: NDArray[np.float64],
    team: Team,
    phi: NDArray[np.float64] | None,
    mask: NDArray[np.bool_] | None,
    do_search: bool,
    ws: Workspace | None = None,
):
    """The fused, pruned pass; same outputs as :func:`numpy_pass`, its reference.

    Cells outside ``mask`` are labelled :data:`OUTSIDE` by the kernel and count in no
    sum; their density is passed through unchanged (the callers set it to zero).
    """
    if ws is None:
        ws = Workspace(grid)
    elif ws.labels.shape != grid.shape:
        raise ValueError(
            f"a workspace for a grid of shape {ws.labels.shape} cannot serve a grid of "
            f"shape {grid.shape}"
        )
    # One geometry per workspace, for this very grid object (another grid of the same
    # shape may have other axes) and the tunables, which may change between passes.
    tunables = (
        config.TILE_2D,
        config.TILE_3D,
        config.BLOCK_2D,
        config.BLOCK_3D,
        config.PARALLEL_MIN_CELLS,
        config.DENSE_ROW,
        config.DENSE_CANDIDATES,
    )
    entry = ws.prepared.get("numba")
    if entry is None or entry[0] is not grid or entry[1] != tunables:
        entry = ws.prepared["numba"] = (grid, tunables, _geometry(grid, ws))
    g = entry[2]
    d = pos.shape[1]
    pos3 = _padded_into(g, pos)
    assert team.compiled is not None  # the registry sends only compiled teams here
    has_phi = phi is not None
    searching = do_search and has_phi
    # The new density goes where the old one is not (Workspace.phi_out), a buffer of
    # the workspace's, whose view in the kernel's shape is kept.
    out_phi = phi
    phi_out = _NO_OUTPUT
    if do_search and phi is not None:
        out_phi = ws.phi_out(phi)
        phi_out = _kept(g, "out", out_phi, lambda a: a.reshape(g.shape3), own=True)
    # The kernel's row loops are compiled noalias (_numba_kernel._NoAlias): what they
    # read must not share memory with what they write. A caller may hand in the
    # workspace's own output (the values of the last pass as a density, say): read a
    # copy then, which is also the density the result reports. The new density is
    # never the old one, and the masks read share memory with none of the workspace's
    # buffers.
    phi3 = g.no_phi
    if phi is not None:
        copied = []

        def read(a: NDArray) -> NDArray:
            view = _read_only(a, g.shape3)
            out = _apart(view, g.labels, g.value)
            if out is not view:
                copied.append(out)
            return out

        phi3 = _kept(g, "phi", phi, read, own=ws.owns(phi))
        if copied and not searching:
            out_phi = phi3.reshape(grid.shape)
    mask3 = g.no_mask
    if mask is not None:
        mask3 = _kept(
            g, "mask", mask, lambda a: _apart(_mask_view(a, g.shape3), *ws.buffers()), own=False
        )
    fields = (phi3, g.labels, g.value, phi_out, mask3)
    flags = (team.log_space, has_phi, searching, mask is not None)
    dv = grid.cell_volume
    n = pos.shape[0]
    out = np.empty(n * (2 + 2 * d))  # laid out by _numba_kernel._finish
    if g.serial:
        objective = _kernel().fused_pass_serial(
            g.geom, (pos3, *team.compiled), fields, flags, _sums_for(g, 1, n), dv, out
        )
    else:
        import numba

        if config.NUM_THREADS is not None:
            numba.set_num_threads(config.NUM_THREADS)
        threads = numba.get_num_threads()
        n_chunks = max(1, min(g.n_blocks, config.CHUNKS_PER_THREAD * threads))
        objective = _kernel().fused_pass(
            g.geom,
            (pos3, *team.compiled),
            fields,
            flags,
            _sums_for(g, n_chunks, n),
            threads,
            dv,
            out,
        )
    return PassOutput(
        ws.labels,
        ws.value,
        out_phi,
        out[:n],
        out[2 * n : (2 + d) * n].reshape(n, d),
        out[(2 + d) * n :].reshape(n, d),
        objective,
        out[n : 2 * n],
    )


def _mask_view(mask: NDArray, shape: tuple[int, ...]) -> NDArray[np.uint8]:
    # A bool array read as its bytes copies nothing; the kernel takes any byte other
    # than 0 as inside, as numpy does (a bool view of other bytes holds others than 1).
    return _read_only(np.asarray(mask, dtype=np.bool_).view(np.uint8), shape)


def _apart(a: NDArray, *written: NDArray) -> NDArray:
    # ``a`` itself, or a read-only copy where it may share memory with one of ``written``.
    if any(np.may_share_memory(a, w) for w in written):
        return _read_only(a.copy(), a.shape)
    return a


def load_kernel(*, moves: bool = False) -> None:
    """Import the compiled kernel now, which on a machine's first run starts the second
    compiling process (:func:`_compile_apart`): for a command that will run passes, at
    its start.

    Parameters
    ----------
    moves : bool, default False
        The command will score greedy moves (``gvsearch compare``): the second process
        then compiles their kernel too, once the sweep's leaves are done.
    """
    global _apart_moves
    _apart_moves = moves
    from ._backends import available_backends

    if "numba" in available_backends():  # else the command's passes fall back to numpy
        _kernel()


@lru_cache(maxsize=1)
def _kernel():
    # Imported on the first pass, not with the package: numba compiles or loads it.
    from . import _numba_kernel

    if config.COMPILE_APART:
        _compile_apart(_numba_kernel)
    return _numba_kernel


#: The process compiling the kernel's leaves (_compile_apart), or None.
_apart_process: subprocess.Popen | None = None
#: When it started (time.monotonic()).
_apart_started = 0.0
#: Set once that process has compiled the leaves, or has exited.
_leaves_done = threading.Event()
#: Whether it compiles the greedy moves' kernel too, after the leaves (load_kernel).
_apart_moves = False


def _compile_apart(kernel) -> None:
    """Where numba's cache does not hold the kernel yet, start a second process that
    compiles the sweep's leaves (``kernel.compile_leaves``) while this one compiles the
    sweep and a few small leaves (``kernel._COMPILED_HERE``), then waits for it
    (``kernel.before_leaves``): numba's cache, safe for processes that write it at
    once, hands them over. Not in a process of a pool (a
    sweep's workers), which would start one each, nor where one core would run both."""
    global _apart_process, _apart_started
    if _apart_process is not None:
        return
    if _cores() < 2 or multiprocessing.parent_process() is not None:
        return
    if not sys.executable or getattr(sys, "frozen", False):
        return  # no interpreter to start (embedded), or one that would run the app
    if not _cold(kernel):
        return
    # The same gvsearch as this process's, whatever sys.path found it by.
    root = str(Path(kernel.__file__).resolve().parents[2])
    path = [root, *filter(None, os.environ.get("PYTHONPATH", "").split(os.pathsep))]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(path)}
    code = "from gvsearch.core._numba_kernel import compile_leaves; compile_leaves()"
    code += "; print('leaves', flush=True)"
    if _apart_moves:
        code += "; from gvsearch.core._moves_kernel import compile_apart; compile_apart()"
    try:
        _apart_process = subprocess.Popen(
            [sys.executable, "-c", code],
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
        )
    except OSError:
        return
    _apart_started = time.monotonic()
    threading.Thread(target=_watch, args=(_apart_process, _leaves_done), daemon=True).start()
    atexit.register(_stop_apart, os.getpid())
    kernel.before_leaves = _await_apart


def _watch(process: subprocess.Popen, done: threading.Event) -> None:
    # Sets ``done`` when the process says its leaves are compiled, or exits; reads its
    # output to the end, so that it never waits on a full pipe, and then reaps it.
    assert process.stdout is not None
    with process.stdout:
        for line in process.stdout:
            if line.strip() == b"leaves":
                done.set()
    done.set()
    process.wait()


#: How long after the second process's start the first pass waits for its leaves at
#: most, before it compiles those still missing itself (seconds): the process takes
#: 5-7 s on its own, and a stalled one costs a first run this wait on top of its own
#: compilation.
_APART_WAIT = 30.0


def _await_apart() -> None:
    # The sweep is compiled; its leaves are the second process's, which has them
    # sooner than this one would compile them.
    if _apart_process is not None:
        _leaves_done.wait(max(0.0, _apart_started + _APART_WAIT - time.monotonic()))


def _cold(kernel) -> bool:
    # Whether numba's cache lacks the kernel: its own record of what it holds for the
    # largest leaf. Private, so a failure to read it counts as warm (nothing is started
    # or compiled ahead).
    try:
        return not kernel._tile._cache._cache_file._load_index()
    except Exception:
        return False


def compile_for_workers() -> None:
    """Compile the kernel into numba's cache now, where it is not there yet, with the
    second process (:func:`_compile_apart`): for a command whose passes run in worker
    processes (a sweep's), each of which would compile it on its own (about 10 s each,
    at the same time) and now loads it. A pass on a grid of 8 x 8 cells, whose
    arguments have the types of every pass."""
    kernel = _kernel()
    if kernel._LEAVES is not None or not _cold(kernel):
        return
    from ._sensors import GaussianSensor, QuadraticSensor

    grid = Grid.square(1.0, 8)
    team = Team([GaussianSensor(0.8, 1.0), QuadraticSensor()])
    numba_pass(grid, np.array([[0.25, 0.25], [0.75, 0.5]]), team, grid.uniform(), None, True)


def _cores() -> int:
    # The cores this process may run on (a container or taskset may allow fewer than
    # the machine has).
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _stop_apart(owner: int) -> None:
    # At exit: a compilation not done by now is one this process did itself. Not in a
    # forked child, whose copy of the process object is not its own.
    if os.getpid() == owner and _apart_process is not None and _apart_process.poll() is None:
        _apart_process.kill()
        _apart_process.wait()
