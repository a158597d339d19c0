"""``write_report``: the HTML report of a run, sweep or comparison folder."""

from __future__ import annotations

import datetime
import os
from pathlib import Path
from typing import Any

import numpy as np

from . import _figures as figs
from ._html import Page, fmt, swatch, table
from ._read import (
    COMPARE_COLUMNS,
    Comparison,
    ReportError,
    Run,
    Sweep,
    folder_kind,
    read_comparison,
    read_run,
    read_sweep,
)
from ._team import team_rows

__all__ = ["REPORT", "write_report"]

#: The file a report is written to, inside the folder it reports on.
REPORT = "report.html"

_STRATEGIES = {
    "hsds": "HSDS (sequential deploy-and-search: deploy to the centroids, then search)",
    "hcds": "HCDS (combined deploy-and-search: search at every step while moving)",
}


def _interval(values: list[tuple[float, float]]) -> str:
    return " × ".join(f"[{a:g}, {b:g}]" for a, b in values)


def _density_words(density: dict[str, Any]) -> str:
    if not density:  # a run written without its scenario
        return "its initial uncertainty"
    kind = density.get("kind", "uniform")
    if kind == "uniform":
        return f"a uniform initial uncertainty φ0 = {density.get('value', 1.0):g}"
    if kind == "mixture":
        n = len(density.get("components", []))
        return f"an initial uncertainty that is a mixture of {n} Gaussian bumps"
    if kind == "random_mixture":
        n = density.get("components", "several")
        return f"a random initial uncertainty of {n} Gaussian bumps (seed {density.get('seed')})"
    if kind == "file":
        return f"the initial uncertainty read from {Path(str(density.get('path'))).name}"
    return f"a {kind} initial uncertainty"


def _control_words(control: dict[str, Any]) -> str:
    law = control.get("law", "proportional")
    gain = fmt(control.get("gain"), "g")
    if law == "saturated":
        return f"saturated proportional control (gain {gain})"
    if law == "constant_speed":
        return "constant-speed control"
    return f"proportional control (gain {gain})"


def scenario_words(run: Run) -> list[str]:
    """The scenario of a run in a few sentences."""
    sc, s, result = run.scenario, run.summary, run.result
    grid = result.grid
    lines = []
    if sc.get("description"):
        lines.append(str(sc["description"]))
    area = _interval([(a, b) for a, b in zip(grid.lower.tolist(), grid.upper.tolist())])
    cells = " × ".join(map(str, grid.shape))
    where = f"the {grid.ndim}-D box {area} ({cells} cells)"
    geo = run.geo
    if geo is not None:
        e0, n0 = geo.get("origin", [0, 0])
        where += f", in metres of {geo.get('crs')} from the origin E {e0:g}, N {n0:g}"
    strategy = _STRATEGIES.get(s["strategy"], str(s["strategy"]).upper())
    lines.append(
        f"{result.n_agents} agents search {where} with {strategy}, "
        f"under {_control_words(sc.get('control') or result.settings.get('control', {}))}, "
        "from "
        f"{_density_words(sc.get('density', {}))}."
    )
    st = sc.get("strategy", {})
    settings = result.settings
    target = s.get("target", settings.get("target"))
    max_time = st.get("max_time", settings.get("max_time"))
    lines.append(
        f"The search stops when the mean uncertainty is at most {fmt(target, 'g')} or at "
        f"t = {fmt(max_time, 'g')} (time step {fmt(settings.get('dt'), 'g')}, centroid "
        f"tolerance {fmt(settings.get('tolerance'), 'g')}); it ran to t = "
        f"{run.headline['final_time']:g}."
    )
    return lines


def _headline_cards(run: Run) -> list[tuple[str, str]]:
    h = run.headline
    return [
        ("POS at the horizon", fmt(h["pos_final"], ".3f")),
        ("t50 (POS ≥ 0.5)", fmt(h["t50"], "g", "not reached")),
        ("t90 (POS ≥ 0.9)", fmt(h["t90"], "g", "not reached")),
        ("final mean uncertainty", fmt(h["final_mean_uncertainty"], ".3g")),
        ("searches", str(h["n_searches"])),
        ("time to target", fmt(h["time_to_target"], "g", "not reached")),
    ]


def _run_sections(page: Page, run: Run, *, tiles: str | None, prefix: str = "") -> None:
    page.heading("Scenario")
    for line in scenario_words(run):
        page.paragraph(line)
    page.cards(_headline_cards(run))
    page.heading("Team")
    colors = figs.agent_colors(run.result.n_agents)
    rows = team_rows(run.result, run.scenario, run.summary)
    page.raw(
        table(
            ["agent", "sensor", "speed", "distance", "duration", "searches", "share of POS"],
            (
                [
                    swatch(colors[r.agent], str(r.agent)),
                    r.sensor,
                    r.speed,
                    fmt(r.distance, ".3g"),
                    fmt(r.duration, "g"),
                    fmt(r.searches, ".0f"),
                    fmt(r.pos_share, ".3f"),
                ]
                for r in rows
            ),
            text_columns=3,
        )
    )
    if rows and rows[0].pos_share is None:
        page.paragraph(
            "Shares of POS need the density at every search (this run kept none: "
            "save_phi = 'none'), or summary.json's pos_share.",
            cls="note",
        )
    else:
        page.paragraph(
            "Share of POS: the part of the initial uncertainty each agent's sensor removed "
            "in its cell (the shares add up to the POS). Searches: the searches at which "
            "its cell was not empty. Duration: the time of its last move.",
            cls="note",
        )
    page.heading("Probability of success")
    page.figure(f"{prefix}pos", figs.pos_figure(run))
    page.heading("Trajectories over the partition")
    page.figure(f"{prefix}trajectories", figs.trajectory_figure(run))
    if run.result.time.size > figs.MAX_FRAMES:
        page.paragraph(
            f"The slider shows {figs.MAX_FRAMES} of the run's {run.result.time.size} "
            f"instants, evenly spread; densities are drawn on at most {figs.MAX_CELLS} "
            "cells per side.",
            cls="note",
        )
    if run.area is not None:
        page.heading("Map")
        page.figure(f"{prefix}map", figs.map_figure(run, tiles=tiles))


def _run_page(run: Run, *, tiles: str | None) -> Page:
    page = Page(
        f"{run.name}: {run.summary['strategy'].upper()} search",
        f"gvsearch run report of {run.folder.name}/",
    )
    _run_sections(page, run, tiles=tiles)
    return page


def _sweep_table(sweep: Sweep) -> str:
    runs, summary, params = sweep.runs, sweep.summary, sweep.params
    cols = [f"param:{p}" for p in params]
    groups = runs.groupby(cols, dropna=False, sort=True) if cols else [((), runs)]

    def ci(key: tuple[Any, ...], metric: str) -> str:
        rows = summary[summary["metric"] == metric]
        for p, v in zip(params, key):
            rows = rows[rows[p].astype(str) == str(v)]
        if rows.empty or not np.isfinite(rows["mean"].iloc[0]):
            return "—"
        r = rows.iloc[0]
        if not np.isfinite(r["ci95_low"]):
            return fmt(r["mean"])
        return f"{fmt(r['mean'])} [{fmt(r['ci95_low'])}, {fmt(r['ci95_high'])}]"

    body = []
    for key, grp in groups:
        key = key if isinstance(key, tuple) else (key,)
        ok = grp["status"] == "ok"
        reached = int((ok & np.isfinite(grp["time_to_target"].astype(float))).sum())
        body.append(
            [
                *map(str, key),
                f"{reached} of {len(grp)} runs",
                ci(key, "time_to_target"),
                ci(key, "searches_to_target"),
                ci(key, "final_mean_uncertainty"),
                str(int((~ok).sum())),
            ]
        )
    return table(
        [
            *params,
            "reached the target",
            "time to target",
            "searches to target",
            "final mean uncertainty",
            "failed",
        ],
        body,
        text_columns=len(params) + 1,
    )


def _sweep_page(sweep: Sweep) -> Page:
    page = Page(
        f"Sweep: {sweep.folder.name}",
        f"gvsearch sweep report of {sweep.folder.name}/: {len(sweep.runs)} runs",
    )
    page.heading("Summary")
    swept = ", ".join(sweep.params) or "nothing (replicates of one scenario)"
    page.paragraph(f"{len(sweep.runs)} runs; swept: {swept}.")
    page.raw(_sweep_table(sweep))
    page.paragraph(
        "Means with 95 % Student-t confidence intervals, over the successful runs that "
        "reached the target.",
        cls="note",
    )
    page.heading("Comparison")
    for name, fig in zip(("time-to-target", "searches-to-target"), figs.sweep_figures(sweep)):
        page.figure(name, fig)
    return page


def _measure(row: Any, name: str, spec: str) -> str:
    text = fmt(row[name], spec, "not reached")
    lo, hi = row.get(f"{name}_lo"), row.get(f"{name}_hi")
    if lo is not None and hi is not None and np.isfinite(lo) and np.isfinite(hi):
        text += f" [{format(float(lo), spec)}, {format(float(hi), spec)}]"
    return text


def _comparison_page(comp: Comparison, *, tiles: str | None) -> Page:
    page = Page(
        f"Comparison: {', '.join(r.summary['strategy'].upper() for r in comp.runs)}",
        f"gvsearch comparison report of {comp.folder.name}/",
    )
    page.heading("Measures")
    specs = {"pos_final": ".3f", "searches": ".3g"}
    page.raw(
        table(
            [c.replace("_", " ") for c in COMPARE_COLUMNS],
            (
                [str(row["strategy"])]
                + [_measure(row, c, specs.get(c, ".3g")) for c in COMPARE_COLUMNS[1:]]
                for _, row in comp.table.iterrows()
            ),
        )
    )
    if any(c.endswith(("_lo", "_hi")) for c in comp.table.columns):
        page.paragraph("Intervals in brackets, as compare.csv gives them.", cls="note")
    page.heading("Probability of success")
    page.figure("strategies-pos", figs.strategies_pos_figure(comp))
    page.heading("Side by side")
    page.figure("side-by-side", figs.side_by_side_figure(comp))
    for i, run in enumerate(comp.runs):
        page.heading(f"Strategy {run.summary['strategy'].upper()} ({run.folder.name}/)")
        _run_sections(page, run, tiles=tiles, prefix=f"s{i}-")
    return page


def write_report(folder: str | os.PathLike[str], *, tiles: str | None = None) -> Path:
    """Write ``folder/report.html``: one self-contained page about a run, sweep or
    comparison folder that opens offline (Plotly's script, styles and data inlined).

    Parameters
    ----------
    folder : path
        A folder written by ``gvsearch run`` (``summary.json``), ``gvsearch sweep``
        (``summary.csv``, ``runs.parquet``) or ``gvsearch compare`` (``compare.csv`` and
        one run folder per strategy).
    tiles : str, optional
        An XYZ tile URL template (``https://host/{z}/{x}/{y}.png``) to draw geographic
        runs over; the page then fetches tiles from it. Without it nothing is fetched.

    Returns
    -------
    Path
        The report, written atomically (a temporary file renamed into place).

    Raises
    ------
    ReportError
        If ``folder`` is not a run, sweep or comparison, or a file in it is missing or
        truncated; the message names the file. No report is written then.
    ImportError
        If Plotly is not installed (``pip install 'gvsearch[report]'``).
    """
    from .._io import atomic_text

    try:
        import plotly  # noqa: F401
    except ImportError:
        raise ImportError("reports need Plotly: pip install 'gvsearch[report]'") from None
    if tiles is not None and not all(k in tiles for k in ("{z}", "{x}", "{y}")):
        raise ReportError(
            f"--tiles must be a URL template with {{z}}, {{x}} and {{y}}, got {tiles!r}"
        )
    folder = Path(folder)
    kind = folder_kind(folder)
    if kind == "run":
        page = _run_page(read_run(folder), tiles=tiles)
    elif kind == "sweep":
        page = _sweep_page(read_sweep(folder))
    else:
        page = _comparison_page(read_comparison(folder), tiles=tiles)
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    page.meta += f"; written {stamp}"
    return atomic_text(folder / REPORT, page.render())
