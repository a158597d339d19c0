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
    "wall_time",
    "pos_final",
    "t50",
    "t90",
    "expected_time_to_find",
    "final_time",
)
#: Metrics a run may never reach (NaN in runs.parquet), and the column that says
#: how far it ran instead: summaries count those runs at that value (censored).
CENSORED = {
    "time_to_target": "final_time",
    "searches_to_target": "n_searches",
    "t50": "final_time",
    "t90": "final_time",
}


def summarize(table, params: list[str]):
    """Per group of swept parameters and per metric: count, mean, std and a 95 %
    confidence interval of the mean (Student t), over the successful runs.

    A run that never reached the target or a POS level is censored, not dropped: for
    the metrics of :data:`CENSORED` it counts at its horizon (the time or searches it
    ran), so ``mean`` is the restricted mean ``E[min(T, horizon)]``, and ``reached``
    says how many of the ``count`` runs reached it.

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
        ``ci95_low``, ``ci95_high``, ``failed`` (failed runs in the group) and
        ``reached`` (runs with a value before censoring).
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
            reached = int(np.isfinite(values).sum())
            limit = CENSORED.get(metric)
            if limit is not None and limit in ok and metric in ok:
                values = np.where(np.isfinite(values), values, ok[limit].to_numpy(dtype=float))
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
                    "reached": reached,
                }
            )
    return pd.DataFrame(rows)


#: Readable names of common swept keys; others show their last dotted part.
_PARAM_NAMES = {
    "agents.count": "team size",
    "strategy.name": "strategy",
    "strategy.tolerance": "HSDS tolerance",
    "control.gain": "gain",
    "control.max_speed": "top speed",
    "domain.cells": "cells",
}


def param_label(name: str) -> str:
    """A swept key (``agents.count``) as an axis or legend label (``team size``)."""
    return _PARAM_NAMES.get(name, name.split(".")[-1].replace("_", " "))


def _value_label(name: str, value: object) -> str:
    return str(value).upper() if name == "strategy.name" else str(value)


def plot_comparison(summary, params: list[str], *, metric: str = "time_to_target", ax=None):
    """Mean ``metric`` with 95 % bands: x = the first numeric swept parameter, one line
    per value of the first other parameter (HSDS against HCDS, typically).

    Groups where some runs never reached the target are censored (their mean counts
    those runs at the horizon): their points are hollow and the legend says
    "reached in k of n". Team sizes that span a factor of 4 or more get a log2 axis.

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
                {
                    "mean": "mean",
                    "ci95_low": "mean",
                    "ci95_high": "mean",
                    "count": "sum",
                    "reached": "sum",
                }
            )
            c, style = STRATEGY_STYLE.get(str(name), (color, "-"))
            label = _value_label(hue, name) if hue else param_label(metric)
            censored = grp["reached"] < grp["count"]
            if censored.any():
                label += f" (reached in {int(grp['reached'].sum())} of {int(grp['count'].sum())})"
            artists += ax.plot(grp[x], grp["mean"], style, color=c, label=label)
            artists.append(
                ax.scatter(grp[x][~censored], grp["mean"][~censored], color=c, zorder=3, s=25)
            )
            artists.append(
                ax.scatter(
                    grp[x][censored],
                    grp["mean"][censored],
                    facecolors="white",
                    edgecolors=c,
                    zorder=3,
                    s=30,
                )
            )
            artists.append(
                ax.fill_between(
                    grp[x], grp["ci95_low"], grp["ci95_high"], color=c, alpha=0.2, lw=0
                )
            )
        xs = np.asarray(data[x], dtype=float)
        if np.all(xs > 0) and np.all(xs == np.round(xs)) and xs.max() >= 4 * xs.min():
            ax.set_xscale("log", base=2)
            ax.set_xticks(sorted(set(xs)), [f"{v:g}" for v in sorted(set(xs))])
        ax.set_xlabel(param_label(x))
    else:
        labels = [
            ", ".join(_value_label(p, r[p]) for p in params) or "all" for _, r in data.iterrows()
        ]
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
    ax.set_ylabel(f"{param_label(metric)} (mean, 95 % CI)")
    ax.set_title(f"{param_label(metric)} across the sweep")
    ax.grid(alpha=0.3)
    if numeric:
        ax.legend(title=param_label(hue) if numeric and hue else None)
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
