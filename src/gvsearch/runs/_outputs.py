"""The run folder that ``gvsearch run`` writes (docs/conventions.md lists its files).

``summary.json``, ``trajectories.csv``, ``uncertainty.csv``, ``result.nc``,
``scenario.toml`` and the PNG figures, all written into a temporary folder that is
renamed into place only once everything succeeded.
"""

from __future__ import annotations

import contextlib
import csv
import os
from collections.abc import Callable, Iterator, Sequence
from contextvars import ContextVar
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from .._io import atomic_directory, atomic_write, finite_json
from ..results._result import SearchResult

# The figure process imports this module for write_figures; it needs neither pydantic
# nor the area libraries that the scenario and area outputs bring.
if TYPE_CHECKING:
    from ..scenarios._scenario import Scenario

__all__ = ["FIGURES", "write_figures", "write_run"]

FIGURES = ("trajectories.png", "uncertainty.png", "partition.png", "phi.png")

#: Who draws :func:`write_run`'s figures, where not :func:`write_figures` in this process
#: (``_figure_process.drawing_in_background`` sets a helper process): called with the
#: result and the folder, a context manager around the writing of the other files that
#: has the figures in the folder at its exit.
FIGURE_DRAWER: ContextVar[
    Callable[[SearchResult, Path], contextlib.AbstractContextManager[None]] | None
] = ContextVar("FIGURE_DRAWER", default=None)


def _write_csv(path: Path, columns: dict[str, np.ndarray]) -> None:
    names = list(columns)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        rows = zip(*(columns[n].tolist() for n in names))
        w.writerows([repr(v) if isinstance(v, float) else v for v in row] for row in rows)


def write_figures(
    result: SearchResult,
    folder: str | os.PathLike[str],
    *,
    z: float | None = None,
    names: Sequence[str] = FIGURES,
    standard: NDArray[np.integer] | None = None,
) -> list[Path]:
    """Write the standard figures of a run into ``folder``; returns their paths.

    Parameters
    ----------
    result : SearchResult
    folder : path
    z : float, optional
        For 3-D runs, the height of the slice the density is drawn on (default: the
        middle of the grid); their partition figure is skipped.
    names : sequence of str, default :data:`FIGURES`
        Which of the figures to write.
    standard : ndarray of ``result.grid.shape``, optional
        The labels of the standard Voronoi partition of the final positions, where
        already computed (else :func:`~gvsearch.figures.plot_partition` computes them).
    """
    names = (names,) if isinstance(names, str) else tuple(names)
    unknown = sorted(set(names) - set(FIGURES))
    if unknown:
        raise ValueError(f"names must be among {list(FIGURES)}, got {unknown}")
    # Plain Figures drawn by Agg: no pyplot backend to resolve and no figure registry;
    # fixed margins instead of tight_layout, which measured a third of the drawing time.
    import matplotlib
    from matplotlib.figure import Figure

    from ..figures import _plot as plot

    folder = Path(folder)
    written = []

    def subplots(ncols: int, figsize: tuple[float, float], **margins: float):
        fig = Figure(figsize=figsize)
        fig.subplots_adjust(**margins)
        return fig, fig.subplots(1, ncols)

    def save(fig, name: str) -> None:
        # zlib level 3, not PIL's 6: encoding two-fifths faster, the files 14% larger.
        png = {"compress_level": 3}
        atomic_write(
            folder / name, lambda tmp: fig.savefig(tmp, dpi=110, format="png", pil_kwargs=png)
        )
        written.append(folder / name)

    # A title at a given height is not moved above the tick labels, so matplotlib skips
    # measuring every axis (a quarter of the drawing time); none of these axes has tick
    # labels above it, so every title stands where it would anyway.
    with matplotlib.rc_context({"axes.titley": 1.0}):
        square = {"left": 0.12, "right": 0.97, "bottom": 0.1, "top": 0.93}
        # The legend sits right of the axes: room for "i: k=..., α=..., R=..." entries.
        if "trajectories.png" in names:
            fig, ax = subplots(1, (8.2, 5), left=0.08, right=0.64, bottom=0.1, top=0.93)
            plot.plot_trajectories(result, ax=ax)
            save(fig, "trajectories.png")
        if "uncertainty.png" in names:
            margins = {"left": 0.07, "right": 0.98, "bottom": 0.13, "top": 0.9, "wspace": 0.25}
            fig, axes = subplots(2, (10, 4), **margins)
            plot.plot_uncertainty(result, against="time", ax=axes[0])
            plot.plot_uncertainty(result, against="searches", ax=axes[1])
            save(fig, "uncertainty.png")
        if result.grid.ndim == 2 and "partition.png" in names:
            fig, ax = subplots(1, (5.5, 5), **square)
            plot.plot_partition(
                result.grid,
                result.positions[-1],
                result.sensors,
                labels=result.labels,
                standard=True if standard is None else standard,
                ax=ax,
            )
            ax.set_title(f"Final generalized Voronoi partition (t = {result.time[-1]:g})")
            save(fig, "partition.png")
        if result.grid.ndim == 3 and z is None:
            z = float(0.5 * (result.grid.lower[2] + result.grid.upper[2]))
        if "phi.png" in names:
            fig, ax = subplots(1, (6, 5), left=0.1, right=0.95, bottom=0.1, top=0.93)
            plot.plot_phi(result, z=z, ax=ax)
            save(fig, "phi.png")
    return written


def write_run(
    result: SearchResult,
    scenario: Scenario | None,
    out: str | os.PathLike[str],
    *,
    figures: bool = True,
    overwrite: bool = False,
) -> Path:
    """Write every output of one run into ``out``, atomically.

    Raises
    ------
    FileExistsError
        If ``out`` holds files and ``overwrite`` is False.
    """
    with (
        atomic_directory(out, overwrite=overwrite, kind="run") as tmp,
        _figures(result, tmp, figures),
    ):
        summary: dict[str, Any] = result.summary()
        if scenario is not None and scenario.name:
            summary = {"scenario": scenario.name, **summary}
        (tmp / "summary.json").write_text(finite_json(summary, indent=2) + "\n")
        _write_csv(tmp / "trajectories.csv", result.trajectory_table())
        _write_csv(tmp / "uncertainty.csv", result.uncertainty_table())
        result.save(tmp / "result.nc")
        if scenario is not None:
            from ._area_outputs import write_area

            (tmp / "scenario.toml").write_text(scenario.to_toml())
            write_area(tmp, scenario)
    return Path(out)


@contextlib.contextmanager
def _figures(result: SearchResult, folder: Path, figures: bool) -> Iterator[None]:
    """The run's figures in ``folder`` at the block's exit, drawn by FIGURE_DRAWER."""
    drawer = FIGURE_DRAWER.get()
    if figures and drawer is not None:
        with drawer(result, folder):
            yield
    else:
        yield
        if figures:
            write_figures(result, folder)
