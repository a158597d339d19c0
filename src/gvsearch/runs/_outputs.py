"""The run folder that ``gvsearch run`` writes (docs/conventions.md lists its files).

``summary.json``, ``trajectories.csv``, ``uncertainty.csv``, ``result.nc``,
``scenario.toml`` and the PNG figures, all written into a temporary folder that is
renamed into place only once everything succeeded.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from .._io import atomic_directory, atomic_write
from ..results._result import SearchResult
from ..scenarios._scenario import Scenario
from ._area_outputs import write_area

__all__ = ["FIGURES", "write_figures", "write_run"]

FIGURES = ("trajectories.png", "uncertainty.png", "partition.png", "phi.png")


def _write_csv(path: Path, columns: dict[str, np.ndarray]) -> None:
    names = list(columns)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(names)
        rows = zip(*(columns[n].tolist() for n in names))
        w.writerows([repr(v) if isinstance(v, float) else v for v in row] for row in rows)


def write_figures(result: SearchResult, folder: str | os.PathLike[str]) -> list[Path]:
    """Write the standard figures of a run into ``folder``; returns their paths.

    Partition and density figures are skipped for 3-D runs (see :mod:`gvsearch.plot`).
    """
    import matplotlib.pyplot as plt

    from ..figures import _plot as plot

    folder = Path(folder)
    written = []

    def save(fig, name: str) -> None:
        fig.tight_layout()
        atomic_write(folder / name, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
        plt.close(fig)
        written.append(folder / name)

    fig, ax = plt.subplots(figsize=(5.5, 5))
    plot.plot_trajectories(result, ax=ax)
    save(fig, "trajectories.png")
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    plot.plot_uncertainty(result, against="time", ax=axes[0])
    plot.plot_uncertainty(result, against="searches", ax=axes[1])
    save(fig, "uncertainty.png")
    if result.grid.ndim == 2:
        fig, ax = plt.subplots(figsize=(5.5, 5))
        plot.plot_partition(
            result.grid, result.positions[-1], result.sensors, labels=result.labels, ax=ax
        )
        ax.set_title(f"Final generalized Voronoi partition (t = {result.time[-1]:g})")
        save(fig, "partition.png")
        fig, ax = plt.subplots(figsize=(6, 5))
        plot.plot_phi(result, ax=ax)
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
    with atomic_directory(out, overwrite=overwrite) as tmp:
        summary: dict[str, Any] = result.summary()
        if scenario is not None and scenario.name:
            summary = {"scenario": scenario.name, **summary}
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        _write_csv(tmp / "trajectories.csv", result.trajectory_table())
        _write_csv(tmp / "uncertainty.csv", result.uncertainty_table())
        result.save(tmp / "result.nc")
        if scenario is not None:
            (tmp / "scenario.toml").write_text(scenario.to_toml())
            write_area(tmp, scenario)
        if figures:
            write_figures(result, tmp)
    return Path(out)
