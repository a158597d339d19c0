"""The roofline of this machine for the pass: how fast a pass over 1024² cells could be.

    python benchmarks/roofline.py [--threads N]

Two ceilings bound a pass from below: memory (a pass reads the density and writes a
label and a value per cell, 20 bytes, and a search writes the new density, 8 more) and
arithmetic (each candidate agent costs a few floating-point operations per cell). This
script measures both with minimal numba loops that have the pass's memory traffic and
the pass's inner arithmetic but none of its logic, and prints them next to the
kernel's own time for the same grid, in nanoseconds and cycles per cell. Run it on an
idle machine; `gvsearch bench` times the kernel itself against its targets.
"""

from __future__ import annotations

import argparse
import os
import time
from functools import partial

import numba
import numpy as np

from gvsearch import Box, Grid, QuadraticSensor
from gvsearch.core._partition import evaluate
from gvsearch.core._team import Team, Workspace


@numba.njit(parallel=True, cache=True)
def _traffic(phi, labels, value, phi_out, search):
    # The pass's memory traffic and nothing else: read phi, write a label and a value
    # (and with a search the new density) per cell.
    n = phi.size
    for i in numba.prange(n):
        labels[i] = np.int32(i & 7)
        value[i] = phi[i]
        if search:
            phi_out[i] = phi[i] * 0.5


@numba.njit(parallel=True, cache=True)
def _arithmetic(ax, ay, px, py, out):
    # The pass's inner arithmetic: per row of cells, each candidate's squared distance
    # and a running best (argmax) in row buffers, as in the kernel's rank loops, over
    # cell centres taken from the axes; the only memory traffic is the label written.
    ny = ay.size
    for ix in numba.prange(ax.size):
        best = np.full(ny, -np.inf)
        arg = np.zeros(ny, dtype=np.int32)
        for j in range(px.size):
            dx2 = (ax[ix] - px[j]) ** 2
            for iy in range(ny):
                dy = ay[iy] - py[j]
                s = -(dx2 + dy * dy)
                b = best[iy]
                a = arg[iy]
                better = s > b
                best[iy] = s if better else b
                arg[iy] = j if better else a
        out[ix * ny : (ix + 1) * ny] = arg


def _median_s(fn, *args, repeat: int = 15) -> float:
    fn(*args)
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn(*args)
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def _ghz() -> float | None:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("cpu MHz"):
                    return float(line.split(":")[1]) / 1e3
    except OSError:
        pass
    return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=numba.config.NUMBA_NUM_THREADS)
    args = parser.parse_args()
    numba.set_num_threads(args.threads)
    cells = 1024 * 1024
    rng = np.random.default_rng(0)
    phi = rng.random(cells)
    labels = np.empty(cells, dtype=np.int32)
    value = np.empty(cells)
    phi_out = np.empty(cells)
    ghz = _ghz()

    def per_cell(seconds: float) -> str:
        ns = 1e9 * seconds / cells
        cycles = f"{ns * ghz:.1f}" if ghz else "?"
        return f"{1e3 * seconds:8.2f} ms  {ns:6.2f} ns/cell  {cycles:>6} cycles/cell"

    print(f"{args.threads} thread(s), {ghz or '?'} GHz, load average {os.getloadavg()[0]:.2f}")
    for search in (False, True):
        t = _median_s(_traffic, phi, labels, value, phi_out, search)
        moved = cells * (28 if search else 20)
        label = "memory floor, search" if search else "memory floor"
        print(f"{label:34s}{per_cell(t)}  ({moved / t / 1e9:.1f} GB/s)")
    axis = np.linspace(0.0, 10.0, 1024)
    for n in (1, 2, 4):
        px, py = rng.uniform(0, 10, n), rng.uniform(0, 10, n)
        t = _median_s(_arithmetic, axis, axis, px, py, labels)
        print(f"{f'arithmetic floor, {n} candidates':34s}{per_cell(t)}")
    grid = Grid.square(10.0, 1024)
    pos = rng.uniform(0, 10, (32, 2))
    dens = 0.2 + 0.8 * rng.random(grid.shape)
    team, ws, box = Team([QuadraticSensor()] * 32), Workspace(grid), Box(grid)
    t = _median_s(
        partial(evaluate, box, pos, team, dens, search=False, backend="numba", workspace=ws)
    )
    print(f"{'the kernel, 32 Quadratic agents':34s}{per_cell(t)}")


if __name__ == "__main__":
    main()
