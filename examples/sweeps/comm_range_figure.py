"""The gallery figure of ``comm_range.toml``: POS and t90 against communication range.

    gvsearch sweep examples/sweeps/comm_range.toml --out out/comm_range
    python examples/sweeps/comm_range_figure.py out/comm_range docs/gallery/comm_range.png

One line per message-loss rate; the infinite range is drawn at the right edge, and the
dashed line is the central computation (infinite range, no loss, which decentralized
execution equals exactly).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np
import pandas as pd


def main(folder: str, out: str) -> None:
    runs = pd.read_parquet(Path(folder) / "runs.parquet")
    runs = runs[runs["status"] == "ok"]
    rng, loss = "param:execution.comm_range", "param:execution.message_loss"
    finite = sorted(r for r in runs[rng].unique() if math.isfinite(r))
    x_inf = finite[-1] * 2.0
    central = runs[(~np.isfinite(runs[rng])) & (runs[loss] == 0.0)]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for ax, metric, label in (
        (axes[0], "pos_final", "POS at the horizon"),
        (axes[1], "t90", "time to POS 90 %"),
    ):
        for p, grp in runs.groupby(loss):
            g = grp.groupby(rng)[metric]
            xs = np.array([x_inf if not math.isfinite(r) else r for r in g.mean().index])
            order = np.argsort(xs)
            mean, std = g.mean().to_numpy()[order], g.std().fillna(0).to_numpy()[order]
            ax.errorbar(xs[order], mean, yerr=std, marker="o", capsize=3, label=f"loss {p:g}")
        ax.axhline(central[metric].mean(), color="k", ls="--", lw=1, label="central")
        ax.set_xscale("log")
        ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        ticks = [*finite, x_inf]
        ax.set_xticks(ticks, [f"{t:g}" for t in finite] + ["∞"])
        ax.set_xlabel("communication range")
        ax.set_ylabel(label)
    axes[0].legend(fontsize=8)
    n = runs.groupby([rng, loss]).size().min()
    horizon = runs["time_steps"].max()
    fig.suptitle(
        f"Decentralized HCDS, 6 random agents, horizon {horizon}, {n} replicates per point "
        "(mean ± std; t90 over the runs that reach it)"
    )
    fig.savefig(out, dpi=120)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
