"""The report's interactive figures (Plotly), built from the data of a run, sweep or
comparison. Every function returns a :class:`plotly.graph_objects.Figure`."""

from __future__ import annotations

import base64
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

import gvsearch as gv
from gvsearch.core._team import OUTSIDE

from ._read import Comparison, Run, Sweep
from ._team import VORONOI

__all__ = [
    "MAX_CELLS",
    "MAX_FRAMES",
    "Animated",
    "agent_colors",
    "frame_indices",
    "map_figure",
    "pos_figure",
    "side_by_side_figure",
    "strategies_pos_figure",
    "sweep_figures",
    "trajectory_figure",
]

#: Most slider positions of a trajectory figure; longer runs are decimated.
MAX_FRAMES = 60
#: Most cells per side of a drawn density (finer grids are sampled at cell centres).
MAX_CELLS = 100

# Okabe & Ito's colour-blind-safe palette, as in the PNG figures of a run.
_PALETTE = ("#0072B2", "#E69F00", "#009E73", "#D55E00", "#56B4E9", "#CC79A7", "#F0E442")
_EXTRA = (
    "#1f77b4",
    "#aec7e8",
    "#ff7f0e",
    "#ffbb78",
    "#2ca02c",
    "#98df8a",
    "#d62728",
    "#ff9896",
    "#9467bd",
    "#c5b0d5",
    "#8c564b",
    "#c49c94",
    "#e377c2",
    "#f7b6d2",
    "#7f7f7f",
    "#c7c7c7",
    "#bcbd22",
    "#dbdb8d",
    "#17becf",
    "#9edae5",
)
_FONT = {"family": "system-ui, -apple-system, 'Segoe UI', Roboto, sans-serif", "size": 13}


def agent_colors(n: int) -> list[str]:
    """One colour per agent: Okabe-Ito first, then matplotlib's tab20."""
    return list(_PALETTE[:n]) if n <= len(_PALETTE) else [_EXTRA[i % 20] for i in range(n)]


def _layout(fig, **kw: Any) -> None:
    fig.update_layout(
        template="plotly_white", font=_FONT, margin={"l": 60, "r": 20, "t": 60, "b": 50}, **kw
    )


def frame_indices(n_times: int, max_frames: int = MAX_FRAMES) -> NDArray[np.int64]:
    """Time instants the slider shows: all of them, or ``max_frames`` evenly spread ones
    that include the first and the last."""
    if n_times <= max_frames:
        return np.arange(n_times)
    return np.unique(np.round(np.linspace(0, n_times - 1, max_frames)).astype(np.int64))


# ---------------------------------------------------------------------- POS curves


def _at_searches(run: Run) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Instants to plot against searches: the start and every search."""
    idx = np.r_[0, np.flatnonzero(np.diff(run.searches) > 0) + 1]
    return idx, run.searches[idx]


def pos_figure(run: Run):
    """POS and mean uncertainty against time (left) and against searches (right)."""
    from plotly.subplots import make_subplots

    fig = make_subplots(
        rows=1,
        cols=2,
        specs=[[{"secondary_y": True}, {"secondary_y": True}]],
        subplot_titles=("against time", "against searches"),
        horizontal_spacing=0.14,
    )
    idx, k = _at_searches(run)
    for col, x, pos, m, xlabel in (
        (1, run.time, run.pos, run.mean_uncertainty, "time"),
        (2, k, run.pos[idx], run.mean_uncertainty[idx], "searches"),
    ):
        first = col == 1
        fig.add_scatter(
            x=x,
            y=pos,
            name="POS",
            mode="lines+markers",
            marker={"size": 5},
            line={"color": "#0072B2", "width": 2.5},
            legendgroup="pos",
            showlegend=first,
            row=1,
            col=col,
            secondary_y=False,
        )
        fig.add_scatter(
            x=x,
            y=m,
            name="mean uncertainty",
            mode="lines",
            legendgroup="m",
            showlegend=first,
            line={"color": "#D55E00", "width": 2, "dash": "dash"},
            row=1,
            col=col,
            secondary_y=True,
        )
        # Searches are counts: whole-number ticks even when there are few of them.
        ticks = {"dtick": max(1, math.ceil(int(k[-1]) / 10))} if col == 2 else {}
        fig.update_xaxes(title_text=xlabel, row=1, col=col, **ticks)
        fig.update_yaxes(title_text="POS", range=[0, 1.02], row=1, col=col, secondary_y=False)
        fig.update_yaxes(
            title_text="mean uncertainty",
            range=[0, 1.02 * float(run.mean_uncertainty.max())],
            tickmode="auto",
            showgrid=False,
            row=1,
            col=col,
            secondary_y=True,
        )
    for level in (0.5, 0.9):
        fig.add_hline(y=level, line={"color": "#999", "width": 1, "dash": "dot"}, row=1, col=1)
    _layout(fig, height=400, title="Probability of success and mean uncertainty")
    fig.update_layout(legend={"orientation": "h", "y": -0.18})
    return fig


def strategies_pos_figure(comp: Comparison):
    """Every strategy's POS against time on one plot."""
    import plotly.graph_objects as go

    fig = go.Figure()
    for run, color in zip(comp.runs, agent_colors(len(comp.runs))):
        fig.add_scatter(
            x=run.time,
            y=run.pos,
            mode="lines",
            name=run.summary["strategy"].upper(),
            line={"color": color, "width": 2.5},
        )
    fig.update_xaxes(title_text="time")
    fig.update_yaxes(title_text="POS", range=[0, 1.02])
    _layout(fig, height=420, title="Probability of success against time")
    return fig


# ---------------------------------------------------------------------- trajectories


def _coarse(grid: gv.Grid) -> tuple[gv.Grid, tuple[NDArray[np.int64], ...]]:
    """A display grid of at most MAX_CELLS per side, and the fine cell under each of
    its cell centres."""
    shape = tuple(min(n, MAX_CELLS) for n in grid.shape[:2])
    picks = tuple(
        ((np.arange(c) + 0.5) * n / c).astype(np.int64) for c, n in zip(shape, grid.shape)
    )
    return gv.Grid(grid.lower[:2], grid.upper[:2], shape), picks


def _boundaries(grid: gv.Grid, labels: NDArray[np.integer]) -> NDArray[np.float32]:
    """Cell faces between different labels as polyline points, shape (n, 2), NaN rows
    breaking the line; runs of faces along one grid line are merged into one segment.
    Faces with a cell outside the search space (``OUTSIDE``) on either side separate no
    two agents' cells and are left out."""
    (x0, y0), (hx, hy) = grid.lower, grid.spacing
    pieces = []
    for axis in (0, 1):
        a = np.moveaxis(labels, axis, 0)
        face = (a[1:] != a[:-1]) & (a[1:] != OUTSIDE) & (a[:-1] != OUTSIDE)
        line, along = np.nonzero(face)  # face after cell `line`, at `along`
        if not line.size:
            continue
        order = np.lexsort((along, line))
        line, along = line[order], along[order]
        new = np.r_[True, (np.diff(line) != 0) | (np.diff(along) != 1)]
        first = np.flatnonzero(new)
        last = np.r_[first[1:], line.size] - 1
        at = line[first] + 1.0
        lo, hi = along[first].astype(float), along[last] + 1.0
        if axis == 0:
            xs, ys0, ys1 = x0 + at * hx, y0 + lo * hy, y0 + hi * hy
            seg = np.stack([np.c_[xs, ys0], np.c_[xs, ys1]], axis=1)
        else:
            ys, xs0, xs1 = y0 + at * hy, x0 + lo * hx, x0 + hi * hx
            seg = np.stack([np.c_[xs0, ys], np.c_[xs1, ys]], axis=1)
        pieces.append(seg)
    if not pieces:
        return np.empty((0, 2), np.float32)
    seg = np.concatenate(pieces)
    gaps = np.full((seg.shape[0], 1, 2), np.nan)
    return np.concatenate([seg, gaps], axis=1).reshape(-1, 2).astype(np.float32)


def _b64(array: NDArray[Any]) -> str:
    return base64.b64encode(np.ascontiguousarray(array).tobytes()).decode("ascii")


@dataclass
class Animated:
    """A figure and what its time slider needs (``frames``, JSON-ready: the slider's
    script in :mod:`._html` redraws the figure from it).

    ``frames`` holds ``index`` (the time instant of each slider position), ``titles``,
    ``positions`` (base64 float32, shape (n_times, n_agents, 2)), ``n_agents``, the
    trace numbers ``trails`` and ``agents``, and for 2-D runs ``density`` (``trace``,
    ``shape`` (ny, nx), ``levels``: the distinct densities as base64 uint8, ``level``:
    which one each slider position shows) and ``cells`` (``trace``, ``points``: per
    position the boundary polyline as base64 float32 (n, 2)).
    """

    figure: Any
    frames: dict[str, Any]


def trajectory_figure(run: Run) -> Animated:
    """Agents over the partition and the density, with a time slider.

    Traces: density (0) and, for HSDS and HCDS, cell boundaries (1) for 2-D runs, then
    one trail per agent, the agents, and the start markers. 3-D runs are drawn
    projected onto the x-y plane without density or cells. The density changes only at
    searches, so each distinct one is stored once.
    """
    import plotly.graph_objects as go

    result = run.result
    flat = result.grid.ndim == 2
    n = result.n_agents
    colors = agent_colors(n)
    at = frame_indices(result.time.size)
    titles = [
        f"t = {result.time[i]:g}   searches {run.searches[i]}   "
        f"mean φ {run.mean_uncertainty[i]:.3g}   POS {run.pos[i]:.3f}"
        + ("" if flat else "   (x-y projection)")
        for i in at
    ]
    data: list[Any] = []
    frames: dict[str, Any] = {
        "index": at.tolist(),
        "titles": titles,
        "positions": _b64(result.positions[:, :, :2].astype(np.float32)),
        "n_agents": n,
    }
    kept = result.settings.get("save_phi") != "none" or not result.n_searches
    if flat:
        coarse, picks = _coarse(result.grid)
        cx, cy = (
            coarse.lower[k] + (np.arange(coarse.shape[k]) + 0.5) * coarse.spacing[k]
            for k in (0, 1)
        )
        vmax = max(1e-12, float(result.phi_snapshots[0].max()))
        snap = np.searchsorted(result.snapshot_time, result.time[at], side="right") - 1
        used, level = np.unique(np.maximum(snap, 0), return_inverse=True)
        # 256 levels are more than a colour scale shows, and keep the file small.
        levels = [
            np.clip(np.round(result.phi_snapshots[j][np.ix_(*picks)] / vmax * 255), 0, 255)
            .astype(np.uint8)
            .T
            for j in used
        ]
        ticks = [0, 64, 128, 191, 255]
        data.append(
            go.Heatmap(
                x=cx,
                y=cy,
                z=levels[level[0]],
                zmin=0,
                zmax=255,
                colorscale="Viridis",
                hoverinfo="skip",
                name="density",
                visible=kept,
                colorbar={
                    "title": {"text": "φ"},
                    "tickvals": ticks,
                    "ticktext": [f"{vmax * v / 255:.2g}" for v in ticks],
                },
            )
        )
        frames["density"] = {
            "trace": 0,
            "shape": list(levels[0].shape),
            "levels": [_b64(z) for z in levels],
            "level": level.tolist(),
        }
    # Other strategies' searches do not follow the partition: no cells drawn for them.
    if flat and result.strategy in VORONOI:
        # The labels of the box's partition, where its cells are the search space's.
        inside = None if result.mask is None else result.mask[np.ix_(*picks)]
        cells = []
        for i in at:
            labels = gv.partition(coarse, result.positions[i, :, :2], result.sensors).labels
            if inside is not None:
                labels = np.where(inside, labels, OUTSIDE)
            cells.append(_boundaries(coarse, labels))
        frames["cells"] = {"trace": len(data), "points": [_b64(c) for c in cells]}
        data.append(
            go.Scatter(
                x=cells[0][:, 0],
                y=cells[0][:, 1],
                mode="lines",
                name="cells",
                line={"color": "white", "width": 1.2},
                hoverinfo="skip",
                showlegend=False,
            )
        )
    i0 = int(at[0])
    frames["trails"] = list(range(len(data), len(data) + n))
    for a in range(n):
        data.append(
            go.Scatter(
                x=result.positions[: i0 + 1, a, 0],
                y=result.positions[: i0 + 1, a, 1],
                mode="lines",
                line={"color": colors[a], "width": 2},
                name=f"agent {a}",
                legendgroup=f"a{a}",
                hoverinfo="skip",
            )
        )
    frames["agents"] = len(data)
    pos = result.positions[i0]
    data.append(
        go.Scatter(
            x=pos[:, 0],
            y=pos[:, 1],
            mode="markers",
            name="agents",
            showlegend=False,
            marker={"color": colors, "size": 13, "line": {"color": "black", "width": 1.5}},
            text=[f"agent {a}: {result.sensors[a].describe()}" for a in range(n)],
            hovertemplate="%{text}<br>x %{x:.3g}, y %{y:.3g}<extra></extra>",
        )
    )
    start = result.positions[0]
    data.append(
        go.Scatter(
            x=start[:, 0],
            y=start[:, 1],
            mode="markers",
            name="start",
            hoverinfo="skip",
            marker={"symbol": "cross-thin", "size": 12, "line": {"color": "black", "width": 2}},
        )
    )
    fig = go.Figure(data=data)
    lo, hi = result.grid.lower, result.grid.upper
    fig.update_xaxes(title_text="x", range=[lo[0], hi[0]], constrain="domain")
    fig.update_yaxes(title_text="y", range=[lo[1], hi[1]], scaleanchor="x", constrain="domain")
    # A fixed width keeps the colour bar and legend beside the square plot.
    _layout(fig, height=620, width=860, title={"text": titles[0]})
    fig.update_layout(legend={"x": 1.2, "y": 1})
    return Animated(fig, frames)


# ---------------------------------------------------------------------- map


def _rings(geometry: dict[str, Any]) -> list[list[list[float]]]:
    coords = geometry["coordinates"]
    polygons = coords if geometry["type"] == "MultiPolygon" else [coords]
    return [ring for poly in polygons for ring in poly]


def _ring_xy(rings: list[list[list[float]]]) -> tuple[list[Any], list[Any]]:
    lon: list[Any] = []
    lat: list[Any] = []
    for ring in rings:
        lon += [p[0] for p in ring] + [None]
        lat += [p[1] for p in ring] + [None]
    return lon, lat


def map_figure(run: Run, *, tiles: str | None = None):
    """The search area (outline, keep-out zones) and the agents' paths in lon/lat.

    Without ``tiles`` a plain plot with the latitude axis scaled by 1/cos(latitude),
    which needs nothing from the network; with ``tiles`` (an XYZ URL template with
    ``{z}/{x}/{y}``) a MapLibre map over those tiles.
    """
    import plotly.graph_objects as go

    assert run.area is not None and run.lonlat is not None
    on_map = tiles is not None
    Scatter = go.Scattermap if on_map else go.Scatter
    xy = ("lon", "lat") if on_map else ("x", "y")
    fig = go.Figure()
    styles = {
        "area": ("search area", "rgba(0,114,178,0.10)", "#0072B2"),
        "keep_out": ("keep-out zone", "rgba(213,94,0,0.35)", "#D55E00"),
    }
    shown: set[str] = set()
    for feat in run.area["features"]:
        role = (feat.get("properties") or {}).get("role", "area")
        name, fill, line = styles.get(role, styles["area"])
        lon, lat = _ring_xy(_rings(feat["geometry"]))
        fig.add_trace(
            Scatter(
                **{xy[0]: lon, xy[1]: lat},
                mode="lines",
                fill="toself",
                fillcolor=fill,
                line={"color": line, "width": 2},
                name=name,
                legendgroup=role,
                showlegend=role not in shown,
                hoverinfo="skip",
            )
        )
        shown.add(role)
    ll = run.lonlat
    n = ll.shape[1]
    for a, color in zip(range(n), agent_colors(n)):
        fig.add_trace(
            Scatter(
                **{xy[0]: ll[:, a, 0], xy[1]: ll[:, a, 1]},
                mode="lines",
                name=f"agent {a}",
                line={"color": color, "width": 2.5},
                hovertemplate=f"agent {a}<br>%{{{xy[1]}:.5f}}, %{{{xy[0]}:.5f}}<extra></extra>",
            )
        )
    fig.add_trace(
        Scatter(
            **{xy[0]: ll[-1, :, 0], xy[1]: ll[-1, :, 1]},
            mode="markers",
            name="final positions",
            marker={"color": agent_colors(n), "size": 12},
            hoverinfo="skip",
        )
    )
    every = [p for f in run.area["features"] for r in _rings(f["geometry"]) for p in r]
    lons = np.r_[[p[0] for p in every], ll[..., 0].ravel()]
    lats = np.r_[[p[1] for p in every], ll[..., 1].ravel()]
    mid_lat = float((lats.min() + lats.max()) / 2)
    if on_map:
        span = max(float(np.ptp(lons)), float(np.ptp(lats)) / math.cos(math.radians(mid_lat)))
        fig.update_layout(
            map={
                "style": {
                    "version": 8,
                    "sources": {"tiles": {"type": "raster", "tiles": [tiles], "tileSize": 256}},
                    "layers": [{"id": "tiles", "type": "raster", "source": "tiles"}],
                },
                "center": {"lon": float((lons.min() + lons.max()) / 2), "lat": mid_lat},
                "zoom": max(0.0, math.log2(360.0 / max(span, 1e-9)) - 0.5),
            }
        )
    else:
        fig.update_xaxes(title_text="longitude (°)")
        fig.update_yaxes(
            title_text="latitude (°)",
            scaleanchor="x",
            scaleratio=1.0 / math.cos(math.radians(mid_lat)),
        )
    _layout(fig, height=600, title="Search area and paths (lon/lat, WGS 84)")
    return fig


# ---------------------------------------------------------------------- comparison


def side_by_side_figure(comp: Comparison):
    """Each strategy's final density and paths, one panel per strategy."""
    from plotly.subplots import make_subplots

    runs = comp.runs
    fig = make_subplots(
        rows=1,
        cols=len(runs),
        subplot_titles=[r.summary["strategy"].upper() for r in runs],
        horizontal_spacing=0.06,
    )
    for c, run in enumerate(runs, start=1):
        result = run.result
        colors = agent_colors(result.n_agents)
        if result.grid.ndim == 2:
            coarse, picks = _coarse(result.grid)
            vmax = max(1e-12, float(result.phi_snapshots[0].max()))
            z = np.round(result.phi[np.ix_(*picks)] / vmax * 255).astype(np.uint8).T
            cx, cy = (
                coarse.lower[k] + (np.arange(coarse.shape[k]) + 0.5) * coarse.spacing[k]
                for k in (0, 1)
            )
            fig.add_heatmap(
                x=cx,
                y=cy,
                z=z,
                zmin=0,
                zmax=255,
                colorscale="Viridis",
                showscale=False,
                hoverinfo="skip",
                row=1,
                col=c,
            )
        for a in range(result.n_agents):
            fig.add_scatter(
                x=result.positions[:, a, 0],
                y=result.positions[:, a, 1],
                mode="lines",
                line={"color": colors[a], "width": 2},
                name=f"agent {a}",
                legendgroup=f"a{a}",
                showlegend=c == 1,
                row=1,
                col=c,
            )
        lo, hi = result.grid.lower, result.grid.upper
        axis = "x" if c == 1 else f"x{c}"
        fig.update_xaxes(range=[lo[0], hi[0]], constrain="domain", row=1, col=c)
        fig.update_yaxes(range=[lo[1], hi[1]], scaleanchor=axis, constrain="domain", row=1, col=c)
    _layout(fig, height=460, title="Final uncertainty and paths")
    return fig


# ---------------------------------------------------------------------- sweep


def sweep_figures(sweep: Sweep) -> list[Any]:
    """Mean time and searches to target with 95 % intervals, as the sweep's
    comparison.png draws them: x = the first numeric swept parameter, one band per value
    of the next parameter, or one bar per group when no parameter is numeric."""
    import plotly.graph_objects as go

    summary = sweep.summary
    params = sweep.params
    figs = []
    for metric in ("time_to_target", "searches_to_target"):
        data = summary[summary["metric"] == metric]
        label = metric.replace("_", " ")
        fig = go.Figure()
        numeric = [
            p
            for p in params
            if np.issubdtype(np.asarray(data[p]).dtype, np.number) and data[p].nunique() > 1
        ]
        if numeric:
            x = numeric[0]
            hue = next((p for p in params if p != x), None)
            groups = list(data.groupby(hue, sort=True)) if hue else [(None, data)]
            for (name, grp), color in zip(groups, agent_colors(len(groups))):
                grp = grp.groupby(x, as_index=False)[["mean", "ci95_low", "ci95_high"]].mean()
                legend = f"{hue} = {name}" if hue else label
                fig.add_scatter(
                    x=np.r_[grp[x], grp[x][::-1]],
                    y=np.r_[grp["ci95_high"], grp["ci95_low"][::-1]],
                    fill="toself",
                    fillcolor=color,
                    opacity=0.2,
                    line={"width": 0},
                    hoverinfo="skip",
                    showlegend=False,
                    legendgroup=legend,
                )
                fig.add_scatter(
                    x=grp[x],
                    y=grp["mean"],
                    mode="lines+markers",
                    name=legend,
                    line={"color": color, "width": 2.5},
                    legendgroup=legend,
                )
            fig.update_xaxes(title_text=x)
        else:
            names = [", ".join(str(r[p]) for p in params) or "all" for _, r in data.iterrows()]
            fig.add_bar(
                x=names,
                y=data["mean"],
                marker_color=agent_colors(len(data)),
                error_y={
                    "type": "data",
                    "symmetric": False,
                    "array": np.nan_to_num(data["ci95_high"] - data["mean"]),
                    "arrayminus": np.nan_to_num(data["mean"] - data["ci95_low"]),
                },
            )
        fig.update_yaxes(title_text=f"{label} (mean, 95 % CI)")
        _layout(fig, height=420, title=f"{label.capitalize()} across the sweep")
        figs.append(fig)
    return figs
