"""Figures of the paper's Sections IV.E and X (matplotlib; every function takes ``ax=``).

* :func:`plot_sensors` — effectiveness curves ``k exp(-alpha r^2)`` (Figure "betacases" a-c);
* :func:`plot_partition` — cells coloured by agent, nodes, parameters, the standard
  Voronoi partition dotted (Figure "betacases" d-f);
* :func:`plot_trajectories` — paths, '+' at the start, 'o' at searches (Figure "trajfig");
* :func:`plot_uncertainty` — mean uncertainty against time or searches (Figure "densfig");
* :func:`plot_phi` — the density as a heat map with cells and agents on top.

Nothing here selects a matplotlib backend; the command line uses Agg.
3-D results: trajectories are drawn projected onto the x-y plane; partitions and
densities need a 2-D grid (slice the 3-D field yourself) and raise ValueError.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import matplotlib
import numpy as np
from matplotlib import patheffects
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.colors import ListedColormap, LogNorm, Normalize
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from matplotlib.ticker import MaxNLocator
from numpy.typing import ArrayLike, NDArray

from ..core._partition import partition, standard_labels
from ..core._sensors import Sensor
from ..core._team import OUTSIDE, UNREACHED
from ..space._grid import Grid

if TYPE_CHECKING:  # results import figures (lazily), never the other way
    from ..results._result import SearchResult

__all__ = [
    "PlotResult",
    "agent_colors",
    "animate",
    "plot_partition",
    "plot_phi",
    "plot_sensors",
    "plot_trajectories",
    "plot_uncertainty",
]

# Okabe & Ito's colour-blind-safe palette (black left out: it marks nodes and lines).
OKABE_ITO = ("#0072B2", "#E69F00", "#009E73", "#D55E00", "#56B4E9", "#CC79A7", "#F0E442")
STRATEGY_STYLE = {"hsds": ("#0072B2", "-"), "hcds": ("#D55E00", "--")}
#: Largest team drawn with a legend entry, a label and an artist per agent: laying out
#: thousands of legend entries takes minutes, and they could not be read anyway.
MAX_LABELLED = 24


@dataclass
class PlotResult:
    """What every plot function returns: the axes it drew on and its artists by name.

    ``result["nodes"]`` is ``result.artists["nodes"]``; curves are under ``"lines"``.
    """

    ax: Axes
    artists: dict[str, Any] = field(default_factory=dict)

    @property
    def figure(self) -> Any:
        return self.ax.figure

    def __getitem__(self, name: str) -> Any:
        return self.artists[name]


def agent_colors(n: int) -> list[str]:
    """One colour per agent: Okabe-Ito first, then a 20-colour qualitative map."""
    if n <= len(OKABE_ITO):
        return list(OKABE_ITO[:n])
    cmap = matplotlib.colormaps["tab20"]
    return [matplotlib.colors.to_hex(cmap(i % 20)) for i in range(n)]


def _axes(ax: Axes | None) -> Axes:
    if ax is None:
        # Here, not at module top: callers that pass ``ax=`` (the run folder's figures)
        # draw on plain Figures and need no pyplot backend or figure registry.
        import matplotlib.pyplot as plt

        _, ax = plt.subplots(figsize=(5.5, 5))
    return ax


def _need_2d(grid: Grid, what: str) -> None:
    if grid.ndim != 2:
        raise ValueError(
            f"{what} needs a 2-D grid, got {grid.ndim}-D; plot a slice of the field instead"
        )


def _domain(
    ax: Axes,
    grid: Grid,
    mask: NDArray[np.bool_] | None = None,
    geo: dict[str, Any] | None = None,
) -> None:
    (x0, y0), (x1, y1) = grid.lower[:2], grid.upper[:2]
    if mask is None or grid.ndim != 2:
        ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], color="black", lw=1.2)
    else:
        _area_outline(ax, grid, mask, geo)
    pad = 0.02 * max(x1 - x0, y1 - y0)
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - pad, y1 + pad)
    ax.set_aspect("equal")
    if mask is None:
        ax.set_xlabel("x")
        ax.set_ylabel("y")


def _area_outline(
    ax: Axes, grid: Grid, mask: NDArray[np.bool_], geo: dict[str, Any] | None
) -> None:
    """A search area's cells: outline and keep-out holes, outside greyed, metre axes and
    a scale bar (areas are in metres; ``geo`` names the origin they are measured from)."""
    from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar

    extent = (grid.lower[0], grid.upper[0], grid.lower[1], grid.upper[1])
    shade = np.where(mask, np.nan, 1.0).T
    ax.imshow(
        shade,
        origin="lower",
        extent=extent,
        cmap=ListedColormap(["#D9D9D9"]),
        interpolation="nearest",
        zorder=0.5,
    )
    # One empty cell around the grid, so that the outline closes along the grid's edge.
    h = grid.spacing
    padded = Grid(grid.lower - h, grid.upper + h, (grid.shape[0] + 2, grid.shape[1] + 2))
    ax.add_collection(
        LineCollection(
            list(boundary_segments(padded, np.pad(mask, 1).astype(np.int8))),
            colors="black",
            linewidths=1.0,
            zorder=4,
        )
    )
    if geo is None:
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    else:
        e0, n0 = geo["origin"]
        ax.set_xlabel(f"metres east of E {e0:.0f}  ({geo['crs']})")
        ax.set_ylabel(f"metres north of N {n0:.0f}")
    width = float(grid.upper[0] - grid.lower[0])
    step = 10.0 ** math.floor(math.log10(width / 5))
    length = max(m * step for m in (1, 2, 5) if m * step <= width / 4)
    label = f"{length / 1000:g} km" if length >= 1000 else f"{length:g} m"
    ax.add_artist(
        AnchoredSizeBar(
            ax.transData,
            length,
            label,
            "lower right",
            pad=0.4,
            sep=3,
            frameon=True,
            size_vertical=width / 200,
            fontproperties={"size": 8},
        )
    )


def boundary_segments(grid: Grid, labels: NDArray[np.integer]) -> NDArray[np.float64]:
    """Grid faces between cells of different labels, as segments of shape (n, 2, 2)."""
    _need_2d(grid, "boundary_segments")
    (x0, y0), (hx, hy) = grid.lower, grid.spacing
    segs = []
    ix, iy = np.nonzero(labels[1:, :] != labels[:-1, :])
    x = x0 + (ix + 1) * hx
    segs.append(np.stack([np.c_[x, y0 + iy * hy], np.c_[x, y0 + (iy + 1) * hy]], axis=1))
    ix, iy = np.nonzero(labels[:, 1:] != labels[:, :-1])
    y = y0 + (iy + 1) * hy
    segs.append(np.stack([np.c_[x0 + ix * hx, y], np.c_[x0 + (ix + 1) * hx, y]], axis=1))
    return np.concatenate(segs)


def plot_sensors(
    sensors: Sequence[Sensor], *, r_max: float = 10.0, ax: Axes | None = None
) -> PlotResult:
    """Sensor effectiveness ``f(r) = 1 - beta(r)`` against distance, one curve per sensor.

    Returns
    -------
    PlotResult
        Curves under ``"lines"``.
    """
    ax = _axes(ax)
    r = np.linspace(0.0, r_max, 400)
    colors = agent_colors(len(sensors))
    lines = [
        ax.plot(r, s.effectiveness(r), color=c, lw=2, label=f"{i}: {s.describe()}")[0]
        for i, (s, c) in enumerate(zip(sensors, colors))
    ]
    ax.set_xlabel("distance r")
    ax.set_ylabel("effectiveness 1 − β(r)")
    ax.set_title("Sensor effectiveness")
    ax.set_xlim(0, r_max)
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    if len(sensors) <= MAX_LABELLED:
        ax.legend(fontsize=8)
    return PlotResult(ax, {"lines": lines})


def plot_partition(
    grid: Grid,
    positions: ArrayLike,
    sensors: Sequence[Sensor],
    *,
    labels: NDArray[np.integer] | None = None,
    standard: bool | NDArray[np.integer] = True,
    annotate: bool = True,
    ax: Axes | None = None,
) -> PlotResult:
    """The generalized Voronoi partition: cells by agent, '*' nodes, parameters.

    Parameters
    ----------
    grid : Grid (2-D)
    positions : array_like of shape (n_agents, 2)
    sensors : sequence of Sensor
    labels : ndarray of ``grid.shape``, optional
        A partition already computed; computed here when omitted.
    standard : bool or ndarray of ``grid.shape``, default True
        Overlay the standard (nearest-node) Voronoi partition as dotted lines; an
        array gives its labels, computed beforehand.
    annotate : bool, default True
        Write each node's parameters beside it (teams of up to :data:`MAX_LABELLED`).

    Returns
    -------
    dict
        Artists: ``cells`` (AxesImage), ``boundaries`` and ``standard`` (LineCollection),
        ``nodes`` (PathCollection), ``labels`` (list of Text).
    """
    _need_2d(grid, "plot_partition")
    ax = _axes(ax)
    pos = np.asarray(positions, dtype=float)
    if labels is None:
        labels = partition(grid, pos, sensors).labels
    colors = agent_colors(len(sensors))
    cmap = ListedColormap(["#FFFFFF", *colors])
    extent = (grid.lower[0], grid.upper[0], grid.lower[1], grid.upper[1])
    out: dict[str, Any] = {}
    out["cells"] = ax.imshow(
        (labels + 1).T,
        origin="lower",
        extent=extent,
        cmap=cmap,
        vmin=0,
        vmax=len(sensors),
        alpha=0.55,
        interpolation="nearest",
    )
    out["boundaries"] = ax.add_collection(
        LineCollection(list(boundary_segments(grid, labels)), colors="black", linewidths=0.8)
    )
    handles = []
    if not isinstance(standard, bool):
        plain = np.asarray(standard)
        if plain.shape != grid.shape:
            raise ValueError(
                f"standard must be a bool or labels of shape {grid.shape}, got shape {plain.shape}"
            )
    elif standard and len(sensors) > 1:
        plain = standard_labels(grid, pos)
    else:
        plain = None
    if plain is not None:
        out["standard"] = ax.add_collection(
            LineCollection(
                list(boundary_segments(grid, plain)),
                colors="0.3",
                linewidths=0.8,
                linestyles=":",
                label="standard Voronoi",
            )
        )
        handles.append(out["standard"])
    if np.any(labels == UNREACHED):
        handles.append(Patch(facecolor="white", edgecolor="0.5", label="no sensor reaches"))
    out["nodes"] = ax.scatter(pos[:, 0], pos[:, 1], marker="*", s=120, c="black", zorder=5)
    out["labels"] = []
    if annotate and len(sensors) <= MAX_LABELLED:
        middle = 0.5 * (grid.lower[0] + grid.upper[0])
        for i, (p, s) in enumerate(zip(pos, sensors)):
            # Labels point inward, so none runs off the right edge.
            right = p[0] <= middle
            out["labels"].append(
                ax.annotate(
                    f"{i}: {s.describe()}",
                    p[:2],
                    xytext=(5 if right else -5, 5),
                    ha="left" if right else "right",
                    textcoords="offset points",
                    fontsize=8,
                    zorder=6,
                    bbox={"boxstyle": "round,pad=0.2", "fc": "white", "alpha": 0.7},
                )
            )
    _domain(ax, grid, mask=labels != OUTSIDE if np.any(labels == OUTSIDE) else None)
    if handles:
        ax.legend(handles=handles, fontsize=7, loc="lower right", framealpha=0.85)
    ax.set_title("Generalized Voronoi partition")
    return PlotResult(ax, out)


def plot_trajectories(
    result: SearchResult, *, legend: str = "outside", ax: Axes | None = None
) -> PlotResult:
    """Agent paths: '+' at the start, 'o' at each search instant, one colour per agent.

    3-D results are projected onto the x-y plane. ``legend`` is ``"outside"`` (right of
    the axes: leave room for it) or ``"inside"`` (for panels of a larger figure).

    Teams larger than :data:`MAX_LABELLED` get no legend or labels, and one artist
    for all paths, starts and searches.

    Returns
    -------
    dict
        ``paths`` (list of Line2D, one per agent), ``starts`` and ``searches`` (lists
        of Line2D); for large teams one LineCollection, Line2D and PathCollection.
    """
    ax = _axes(ax)
    pos = result.positions
    colors = agent_colors(result.n_agents)
    if result.n_agents > MAX_LABELLED:
        return _many_trajectories(result, colors, ax)
    out: dict[str, Any] = {"paths": [], "starts": [], "searches": []}
    s = result.searched
    for i in range(result.n_agents):
        c = colors[i]
        label = f"{i}: {result.sensors[i].describe()}"
        out["paths"].append(ax.plot(pos[:, i, 0], pos[:, i, 1], color=c, lw=1.6, label=label)[0])
        out["starts"].append(
            ax.plot(pos[0, i, 0], pos[0, i, 1], "+", color="black", ms=10, mew=2)[0]
        )
        out["searches"].append(
            ax.plot(pos[s, i, 0], pos[s, i, 1], "o", mfc="none", mec=c, ms=5, mew=1.2)[0]
        )
    _domain(ax, result.grid, mask=result.mask, geo=getattr(result, "geo", None))
    flat = " (x-y projection)" if result.grid.ndim == 3 else ""
    ax.set_title(f"{result.strategy.upper()} trajectories{flat} ({result.n_searches} searches)")
    paths, _ = ax.get_legend_handles_labels()
    _marks_legend(ax, paths, inside=legend == "inside")
    return PlotResult(ax, out)


def _marks_legend(
    ax: Axes, paths: list[Any], title: str | None = None, *, inside: bool = False
) -> None:
    """The legend right of the axes: the agents' paths (if named), then the marks."""
    marks = [
        Line2D([], [], ls="", marker="+", color="black", ms=8, mew=2, label="start"),
        Line2D([], [], ls="", marker="o", mfc="none", mec="0.3", ms=5, label="search"),
    ]
    where: dict[str, Any] = (
        {"loc": "best", "framealpha": 0.85}
        if inside
        else {"loc": "upper left", "bbox_to_anchor": (1.02, 1.0), "borderaxespad": 0.0}
    )
    ax.legend(handles=[*paths, *marks], fontsize=7, title=title, **where)


def _many_trajectories(result: SearchResult, colors: list[str], ax: Axes) -> PlotResult:
    pos = result.positions
    s = result.searched
    out: dict[str, Any] = {
        "paths": [
            ax.add_collection(
                LineCollection(list(pos[:, :, :2].transpose(1, 0, 2)), colors=colors, lw=0.8)
            )
        ],
        "starts": [ax.plot(pos[0, :, 0], pos[0, :, 1], "+", color="black", ms=4, mew=1)[0]],
        "searches": [
            ax.scatter(
                pos[s, :, 0].ravel(),
                pos[s, :, 1].ravel(),
                s=6,
                facecolors="none",
                edgecolors=list(np.tile(colors, int(s.sum()))),
                linewidths=0.6,
            )
        ],
    }
    _domain(ax, result.grid, mask=result.mask, geo=getattr(result, "geo", None))
    flat = " (x-y projection)" if result.grid.ndim == 3 else ""
    ax.set_title(
        f"{result.strategy.upper()} trajectories{flat} ({result.n_agents} agents, "
        f"{result.n_searches} searches)"
    )
    _marks_legend(ax, [], title=f"{result.n_agents} agents")
    return PlotResult(ax, out)


def plot_uncertainty(
    results: SearchResult | Sequence[SearchResult],
    *,
    against: str = "time",
    ax: Axes | None = None,
) -> PlotResult:
    """Mean uncertainty against time steps or number of searches; 'o' marks searches.

    Parameters
    ----------
    results : SearchResult or sequence of them
        Typically an HSDS and an HCDS run of the same scenario.
    against : {"time", "searches"}

    Returns
    -------
    PlotResult
        Curves under ``"lines"``.
    """
    if against not in ("time", "searches"):
        raise ValueError(f"against must be 'time' or 'searches', got {against!r}")
    ax = _axes(ax)
    runs = cast(
        "list[SearchResult]",
        [results] if hasattr(results, "mean_uncertainty") else list(results),
    )
    lines = []
    target_drawn = False
    for res in runs:
        color, style = STRATEGY_STYLE.get(res.strategy, ("black", "-"))
        if against == "time":
            x, y = res.time, res.mean_uncertainty
            marks = res.searched
        else:
            # One point per search (and the start): the density after n searches.
            keep = np.r_[True, res.searched[1:]] | res.searched
            x, y = res.search_count[keep], res.mean_uncertainty[keep]
            marks = np.ones(x.size, dtype=bool)
        lines.append(ax.plot(x, y, style, color=color, lw=1.8, label=res.strategy.upper())[0])
        lines.append(ax.plot(x[marks], y[marks], "o", color=color, ms=3.5, mfc="none")[0])
        if res.target is not None and not target_drawn:
            ax.axhline(res.target, color="0.5", lw=0.8, ls=":", label=f"target {res.target:g}")
            target_drawn = True
    ax.set_xlabel("time" if against == "time" else "number of searches")
    if against == "searches":
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel("mean uncertainty")
    ax.set_ylim(bottom=0)
    ax.set_title("Mean uncertainty vs " + ("time" if against == "time" else "searches"))
    ax.grid(alpha=0.3)
    ax.legend()
    return PlotResult(ax, {"lines": lines})


class _Plane:
    """The x-y plane a figure of a result draws: the grid itself, or a slice z = const
    of a 3-D grid (fields and partitions cut at the nearest layer of cells)."""

    def __init__(self, result: SearchResult, z: float | None) -> None:
        self.result = result
        grid = result.grid
        self.k: int | None = None
        if grid.ndim == 2:
            if z is not None:
                raise ValueError("z slices 3-D results only; this one is 2-D")
            self.grid = grid
        else:
            if z is None:
                raise ValueError("a 3-D result is drawn as a slice: give z (e.g. z=2.5)")
            lo, hi = float(grid.lower[2]), float(grid.upper[2])
            if not lo <= z <= hi:
                raise ValueError(f"z = {z:g} lies outside the grid's z range [{lo:g}, {hi:g}]")
            self.k = int(np.argmin(np.abs(grid.axes[2] - z)))
            self.z = float(grid.axes[2][self.k])
            self.grid = Grid(grid.lower[:2], grid.upper[:2], grid.shape[:2])
        m = result.mask
        self.mask = None if m is None else (m if self.k is None else m[:, :, self.k])

    def cut(self, field: NDArray[Any]) -> NDArray[Any]:
        return field if self.k is None else field[:, :, self.k]

    def labels(self, pos: NDArray[np.float64]) -> NDArray[np.int32]:
        return self.cut(self.result.labels_at(pos))

    def suffix(self) -> str:
        return "" if self.k is None else f", slice z = {self.z:g}"


def plot_phi(
    result: SearchResult,
    *,
    snapshot: int = -1,
    scale: str = "auto",
    z: float | None = None,
    ax: Axes | None = None,
) -> PlotResult:
    """The uncertainty density at a saved instant, with the partition and the agents.

    Parameters
    ----------
    result : SearchResult (2-D, or 3-D with ``z``)
    snapshot : int, default -1
        Index into ``result.snapshot_time``; -1 is the last saved density.
    z : float, optional
        For a 3-D result: the height of the slice drawn (the nearest layer of cells);
        agents are drawn at their x-y positions.
    scale : {"auto", "initial", "log"}, default "auto"
        Colour scale: from 0 to this density's own maximum (so a nearly searched area
        still shows its structure), from 0 to the initial maximum, or logarithmic.

    Returns
    -------
    dict
        ``image`` (AxesImage), ``colorbar``, ``boundaries``, ``agents``.
    """
    plane = _Plane(result, z)
    grid = plane.grid
    ax = _axes(ax)
    pos = result.snapshot_positions(snapshot)
    t = result.snapshot_time[snapshot]
    phi = plane.cut(result.phi_snapshots[snapshot])
    labels = plane.labels(pos)
    mask = plane.mask
    extent = (grid.lower[0], grid.upper[0], grid.lower[1], grid.upper[1])
    if scale not in ("auto", "initial", "log"):
        raise ValueError(f"scale must be 'auto', 'initial' or 'log', got {scale!r}")
    shown = phi if mask is None else phi[mask]
    top = float(shown.max()) if scale == "auto" else float(result.phi_snapshots[0].max())
    top = max(top, 1e-12)
    norm: Normalize
    if scale == "log":
        positive = shown[shown > 0]
        low = float(positive.min()) if positive.size else top * 1e-6
        norm = LogNorm(vmin=max(low, top * 1e-12), vmax=top)
    else:
        norm = Normalize(vmin=0.0, vmax=top)
    out: dict[str, Any] = {}
    out["image"] = ax.imshow(
        phi.T if mask is None else np.ma.masked_where(~mask.T, phi.T),
        origin="lower",
        extent=extent,
        cmap="viridis",
        norm=norm,
        interpolation="nearest",
    )
    out["colorbar"] = ax.figure.colorbar(out["image"], ax=ax, label="uncertainty φ", shrink=0.85)
    out["boundaries"] = ax.add_collection(
        LineCollection(list(boundary_segments(grid, labels)), colors="white", linewidths=0.7)
    )
    colors = agent_colors(result.n_agents)
    # White-edged markers with a dark rim: visible on the darkest and the lightest density.
    out["agents"] = ax.scatter(
        pos[:, 0],
        pos[:, 1],
        c=colors,
        edgecolors="white",
        linewidths=1.4,
        s=70,
        zorder=5,
        path_effects=[patheffects.withStroke(linewidth=2.6, foreground="black")],
    )
    _domain(ax, grid, mask=mask, geo=getattr(result, "geo", None))
    ax.set_title(f"Uncertainty at t = {t:g}{plane.suffix()}")
    return PlotResult(ax, out)


def phi_at(result: SearchResult, index: int) -> NDArray[np.float32]:
    """The density at time instant ``index``, from the saved snapshots.

    phi changes only at searches, so snapshots taken at every search (``save_phi`` of
    ``"searches"`` or ``"all"``) give the density at every instant.
    """
    if result.settings.get("save_phi") == "none" and result.n_searches:
        raise ValueError(
            "this run kept no densities (save_phi = 'none'); rerun with "
            "save_phi = 'searches' to animate or plot it over time"
        )
    t = result.time[index]
    j = int(np.searchsorted(result.snapshot_time, t, side="right")) - 1
    return result.phi_snapshots[max(j, 0)]


def animate(
    result: SearchResult,
    path: str | os.PathLike[str],
    *,
    fps: int = 3,
    every: int = 1,
    z: float | None = None,
    dpi: int = 80,
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Render a 2-D run over time: phi, cell boundaries, agents and their trails.

    Parameters
    ----------
    result : SearchResult (2-D, or 3-D with ``z``; with densities saved at searches)
    path : path ending in ``.gif`` (Pillow) or ``.mp4`` (imageio-ffmpeg's ffmpeg)
    fps : int, default 3
        Frames per second; the default shows each instant for a third of a second.
    every : int, default 1
        Draw every ``every``-th time instant (the last is always drawn).
    z : float, optional
        For a 3-D result: the height of the slice drawn.
    dpi : int, default 80
    progress : callable, optional
        Called as ``progress(done, total)`` after each frame.

    Returns
    -------
    Path
        ``path``, written atomically.
    """
    import matplotlib.pyplot as plt
    from matplotlib import animation

    from .._io import atomic_write

    plane = _Plane(result, z)
    grid = plane.grid
    path = Path(path)
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in ("gif", "mp4"):
        raise ValueError(f"animation format must be .gif or .mp4, got {path.name!r}")
    if int(every) < 1:
        raise ValueError(f"every must be a positive integer, got {every!r}")
    frames = list(range(0, result.time.size, int(every)))
    if frames[-1] != result.time.size - 1:
        frames.append(result.time.size - 1)
    phi_at(result, -1)  # refuse runs without densities before drawing anything

    if int(fps) != fps or not 1 <= fps <= 60:
        raise ValueError(f"fps must be an integer from 1 to 60, got {fps!r}")
    fig, ax = plt.subplots(figsize=(5.5, 4.8))
    fig.subplots_adjust(left=0.09, right=0.97, bottom=0.08, top=0.92)
    # The initial density figure, whose artists each frame then updates.
    art = plot_phi(result, snapshot=0, z=z, ax=ax)
    image, bounds, dots = art["image"], art["boundaries"], art["agents"]
    halo = [patheffects.withStroke(linewidth=2.8, foreground="white")]
    colors = agent_colors(result.n_agents)
    # One artist for every trail: thousands of lines redrawn per frame would crawl.
    trails = LineCollection([], colors=colors, linewidths=1.4, path_effects=halo)
    ax.add_collection(trails)

    def draw(n: int) -> None:
        i = frames[n]
        pos = result.positions[i]
        image.set_data(plane.cut(phi_at(result, i)).T)
        bounds.set_segments(boundary_segments(grid, plane.labels(pos)))
        trails.set_segments(list(result.positions[: i + 1, :, :2].transpose(1, 0, 2)))
        dots.set_offsets(pos[:, :2])
        ax.set_title(
            f"{result.strategy.upper()}  t = {result.time[i]:g}  searches "
            f"{result.search_count[i]}  mean φ {result.mean_uncertainty[i]:.3f}{plane.suffix()}"
        )

    writer: animation.AbstractMovieWriter
    if fmt == "gif":
        writer = animation.PillowWriter(fps=fps)
    else:
        import imageio_ffmpeg

        plt.rcParams["animation.ffmpeg_path"] = imageio_ffmpeg.get_ffmpeg_exe()
        writer = animation.FFMpegWriter(
            fps=fps, codec="libx264", extra_args=["-pix_fmt", "yuv420p"]
        )

    def write(tmp: Path) -> None:
        with writer.saving(fig, str(tmp), dpi):
            for n in range(len(frames)):
                draw(n)
                writer.grab_frame()
                if progress is not None:
                    progress(n + 1, len(frames))

    try:
        return atomic_write(path, write)
    finally:
        plt.close(fig)
