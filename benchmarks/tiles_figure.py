"""Draw docs/performance_tiles.png: how the kernel's two-level pruning sees a partition.

python benchmarks/tiles_figure.py
"""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from gvsearch.plot import boundary_segments

import gvsearch as gv


def candidates(pos, logk, alpha, x0, x1, y0, y1):
    """Agents that can win some cell of the box (the kernel's rule, in numpy)."""
    dx = np.maximum.reduce([x0 - pos[:, 0], np.zeros(len(pos)), pos[:, 0] - x1])
    dy = np.maximum.reduce([y0 - pos[:, 1], np.zeros(len(pos)), pos[:, 1] - y1])
    ub = logk - alpha * (dx**2 + dy**2)
    ex = np.maximum(abs(pos[:, 0] - x0), abs(x1 - pos[:, 0]))
    ey = np.maximum(abs(pos[:, 1] - y0), abs(y1 - pos[:, 1]))
    lb = logk - alpha * (ex**2 + ey**2)
    return np.flatnonzero(ub >= lb.max())


def main():
    rng = np.random.default_rng(4)
    n, cells, tile, block = 60, 256, 16, 4
    grid = gv.Grid.square(10.0, cells)
    pos = rng.uniform(0, 10, (n, 2))
    k = rng.uniform(0.5, 0.95, n)
    alpha = rng.uniform(0.5, 2.0, n) * n / 100
    team = [gv.GaussianSensor(a, b) for a, b in zip(k, alpha)]
    labels = gv.partition(grid, pos, team).labels
    ax_, ay_ = grid.axes
    counts = np.zeros((cells // tile, cells // tile))
    for i in range(cells // tile):
        for j in range(cells // tile):
            sl = slice(i * tile, (i + 1) * tile), slice(j * tile, (j + 1) * tile)
            counts[i, j] = candidates(
                pos, np.log(k), alpha, ax_[sl[0]][0], ax_[sl[0]][-1], ay_[sl[1]][0], ay_[sl[1]][-1]
            ).size
    fig, ax = plt.subplots(figsize=(6.5, 5.5))
    im = ax.imshow(counts.T, origin="lower", extent=(0, 10, 0, 10), cmap="magma_r", vmin=0)
    fig.colorbar(im, ax=ax, label="candidate agents per 16 x 16 tile")
    ax.add_collection(
        matplotlib.collections.LineCollection(
            boundary_segments(grid, labels), colors="#0072B2", linewidths=0.8
        )
    )
    step = 10 * tile / cells
    for t in np.arange(0, 10 + 1e-9, step):
        lw = 1.2 if round(t / step) % block == 0 else 0.3
        ax.axvline(t, color="0.5", lw=lw)
        ax.axhline(t, color="0.5", lw=lw)
    ax.plot(pos[:, 0], pos[:, 1], "k*", ms=6)
    ax.set_title(f"{n} agents: {counts.mean():.1f} candidates per tile on average (of {n})")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    out = Path(__file__).resolve().parent.parent / "docs" / "performance_tiles.png"
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    print(out)


if __name__ == "__main__":
    main()
