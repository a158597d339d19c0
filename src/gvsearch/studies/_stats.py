"""Statistics and figures over many runs: what ``gvsearch sweep`` writes at the end."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .._io import atomic_text, atomic_write

__all__ = ["METRICS", "plot_comparison", "summarize", "write_summary"]

#: Per-run metrics that ``runs.parquet`` holds and ``summary.csv`` summarizes.
METRICS = (
    "time_to_target",
    "searches_to_target",
    "final_mean_uncertainty",
    "mean_path_length",
    "max_path_length",
    "n_inactive",
    "pos_final",
    "t90",
    "wall_time",
)


def summarize(table, params: list[str]):
    """Per group of swept parameters and per metric: count, mean, std and a 95 %
    confidence interval of the mean (Student t), over the successful runs.

    Parameters
    ----------
    table : pandas.DataFrame
        Rows of ``runs.parquet``.
    params : list of str
        Swept parameter names (columns ``param:NAME``).

    Returns
    -------
    pandas.DataFrame
        Long format: the parameter columns, ``metric``, ``count``, ``mean``, ``std``,
        ``ci95_low``, ``ci95_high``, plus ``failed`` (failed runs in the group).
    """
    import pandas as pd
    from scipy import stats

    cols = [f"param:{p}" for p in params]
    rows = []
    groups = table.groupby(cols, dropna=False, sort=True) if cols else [((), table)]
    for key, grp in groups:
        key = key if isinstance(key, tuple) else (key,)
        ok = grp[grp["status"] == "ok"]
        for metric in METRICS:
            values = ok[metric].to_numpy(dtype=float) if metric in ok else np.empty(0)
            values = values[np.isfinite(values)]
            n = values.size
            mean = float(values.mean()) if n else np.nan
            std = float(values.std(ddof=1)) if n > 1 else np.nan
            half = float(stats.t.ppf(0.975, n - 1) * std / np.sqrt(n)) if n > 1 else np.nan
            rows.append(
                {
                    **dict(zip(params, key)),
                    "metric": metric,
                    "count": n,
                    "mean": mean,
                    "std": std,
                    "ci95_low": mean - half,
                    "ci95_high": mean + half,
                    "failed": int((grp["status"] != "ok").sum()),
                }
            )
    return pd.DataFrame(rows)


def plot_comparison(summary, params: list[str], *, metric: str = "time_to_target", ax=None):
    """Mean ``metric`` with 95 % bands: x = the first numeric swept parameter, one line
    per value of the first other parameter (HSDS against HCDS, typically).

    Returns
    -------
    list of matplotlib artists
    """
    import matplotlib.pyplot as plt

    from ..figures._plot import STRATEGY_STYLE, agent_colors

    if ax is None:
        _, ax = plt.subplots(figsize=(6, 4.5))
    data = summary[summary["metric"] == metric]
    numeric = [
        p
        for p in params
        if np.issubdtype(np.asarray(data[p]).dtype, np.number) and data[p].nunique() > 1
    ]
    artists = []
    if numeric:
        x = numeric[0]
        hue = next((p for p in params if p != x), None)
        groups = data.groupby(hue, sort=True) if hue else [(None, data)]
        colors = agent_colors(len(groups) if hue else 1)
        for (name, grp), color in zip(groups, colors):
            grp = grp.groupby(x, as_index=False).agg(
                {"mean": "mean", "ci95_low": "mean", "ci95_high": "mean"}
            )
            c, style = STRATEGY_STYLE.get(str(name), (color, "-"))
            label = f"{hue} = {name}" if hue else metric
            artists += ax.plot(grp[x], grp["mean"], style, marker="o", color=c, label=label)
            artists.append(
                ax.fill_between(
                    grp[x], grp["ci95_low"], grp["ci95_high"], color=c, alpha=0.2, lw=0
                )
            )
        ax.set_xlabel(x)
    else:
        labels = [", ".join(str(r[p]) for p in params) or "all" for _, r in data.iterrows()]
        err = np.vstack([data["mean"] - data["ci95_low"], data["ci95_high"] - data["mean"]])
        artists.append(
            ax.bar(
                range(len(data)),
                data["mean"],
                yerr=np.nan_to_num(err),
                color=agent_colors(len(data)),
                capsize=4,
            )
        )
        ax.set_xticks(range(len(data)), labels, rotation=20, ha="right")
    ax.set_ylabel(f"{metric.replace('_', ' ')} (mean, 95 % CI)")
    ax.set_title(f"{metric.replace('_', ' ')} across the sweep")
    ax.grid(alpha=0.3)
    if numeric:
        ax.legend()
    return artists


def write_summary(table, params: list[str], out: str | os.PathLike[str]) -> None:
    """Write ``summary.csv`` and ``comparison.png`` into ``out`` (atomically)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    summary = summarize(table, params)
    atomic_text(out / "summary.csv", summary.to_csv(index=False))
    if not len(summary) or not summary["count"].any():
        return
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    plot_comparison(summary, params, metric="time_to_target", ax=axes[0])
    plot_comparison(summary, params, metric="searches_to_target", ax=axes[1])
    fig.tight_layout()
    atomic_write(out / "comparison.png", lambda tmp: fig.savefig(tmp, dpi=100, format="png"))
    plt.close(fig)
