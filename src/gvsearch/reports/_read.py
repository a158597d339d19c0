"""Reading the folders a report is made of, with errors that name the bad file.

A *run* folder is what ``gvsearch run`` writes (``summary.json``, ``uncertainty.csv``,
``result.nc``, optionally ``trajectories.csv``, ``scenario.toml`` and, for geographic
runs, ``area.geojson``); a *sweep* folder what ``gvsearch sweep`` writes
(``summary.csv``, ``runs.parquet/``); a *comparison* folder holds ``compare.csv`` and
one run folder per strategy.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

import gvsearch as gv

__all__ = [
    "COMPARE_COLUMNS",
    "Comparison",
    "ReportError",
    "Run",
    "Sweep",
    "folder_kind",
    "read_comparison",
    "read_run",
    "read_sweep",
]

Kind = Literal["run", "sweep", "comparison"]

#: The columns ``compare.csv`` must hold (``NAME_lo`` / ``NAME_hi`` intervals optional).
COMPARE_COLUMNS = (
    "strategy",
    "pos_final",
    "t50",
    "t90",
    "expected_time_to_find",
    "distance",
    "searches",
)


class ReportError(ValueError):
    """A folder a report cannot be made of; the message names the missing or bad file."""


def folder_kind(folder: Path) -> Kind:
    """Which kind of results ``folder`` holds, from the files that mark each kind.

    Raises
    ------
    ReportError
        If ``folder`` is not a folder, or holds none of the marking files.
    """
    if not folder.is_dir():
        raise ReportError(f"{folder} is not a folder")
    if (folder / "compare.csv").is_file():
        return "comparison"
    if (folder / "summary.csv").is_file() or (folder / "runs.parquet").is_dir():
        return "sweep"
    if (folder / "summary.json").is_file():
        return "run"
    raise ReportError(
        f"{folder} is not a run, sweep or comparison folder: it holds no summary.json "
        "(written by `gvsearch run`), no summary.csv or runs.parquet (`gvsearch sweep`) "
        "and no compare.csv (`gvsearch compare`)"
    )


def _need(path: Path) -> Path:
    if not path.is_file():
        raise ReportError(f"{path} is missing")
    return path


def _json(path: Path) -> dict[str, Any]:
    try:
        data = json.loads(_need(path).read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ReportError(f"{path} is not valid JSON (truncated?): {exc}") from None
    if not isinstance(data, dict):
        raise ReportError(f"{path} must hold a JSON object, got {type(data).__name__}")
    return data


def _csv(path: Path, columns: tuple[str, ...], *, text: tuple[str, ...] = ()):
    """A CSV file as a DataFrame with at least ``columns`` (numbers, but for ``text``),
    and at least one row."""
    import pandas as pd

    try:
        table = pd.read_csv(_need(path))
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise ReportError(f"{path} cannot be read as CSV (truncated?): {exc}") from None
    missing = [c for c in columns if c not in table.columns]
    if missing:
        raise ReportError(f"{path} lacks the column(s) {', '.join(missing)}")
    if table.empty:
        raise ReportError(f"{path} holds no rows")
    numeric = [c for c in columns if c not in text]
    bad = [c for c in numeric if not pd.api.types.is_numeric_dtype(table[c])]
    if bad:
        raise ReportError(f"{path}: column(s) {', '.join(bad)} hold non-numbers (truncated?)")
    return table


def _toml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        return {}
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ReportError(f"{path} is not valid TOML (truncated?): {exc}") from None


def _optional(value: Any) -> float | None:
    """A JSON number, with null and NaN both meaning 'never reached'."""
    if value is None:
        return None
    x = float(value)
    return None if math.isnan(x) else x


def first_reaching(time: NDArray[np.float64], pos: NDArray[np.float64], level: float):
    """First time ``pos`` reached ``level``, or None."""
    hit = np.flatnonzero(pos >= level)
    return float(time[hit[0]]) if hit.size else None


@dataclass
class Run:
    """One run folder, read and checked.

    Attributes
    ----------
    folder : Path
    summary : dict
        ``summary.json``.
    scenario : dict
        ``scenario.toml`` as plain TOML data (empty when the file is absent).
    time, mean_uncertainty, pos : ndarray of shape (n_times,)
        From ``uncertainty.csv``; ``pos`` is its ``pos`` column, or
        ``1 - m_t / m_0`` from the mean uncertainty when the column is absent.
    searches : ndarray of int, shape (n_times,)
        Searches done up to and including each instant.
    result : SearchResult
        ``result.nc``.
    area : dict or None
        ``area.geojson`` of a geographic run.
    lonlat : ndarray of shape (n_times, n_agents, 2) or None
        The agents' lon/lat from ``trajectories.csv`` of a geographic run.
    """

    folder: Path
    summary: dict[str, Any]
    scenario: dict[str, Any]
    time: NDArray[np.float64]
    mean_uncertainty: NDArray[np.float64]
    pos: NDArray[np.float64]
    searches: NDArray[np.int64]
    result: gv.SearchResult
    area: dict[str, Any] | None = None
    lonlat: NDArray[np.float64] | None = None
    headline: dict[str, float | None] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return str(self.summary.get("scenario") or self.scenario.get("name") or self.folder.name)

    @property
    def geo(self) -> dict[str, Any] | None:
        return self.summary.get("geo")


def read_run(folder: Path) -> Run:
    """Read and check a run folder.

    Raises
    ------
    ReportError
        Naming the file that is missing, truncated or inconsistent with the others.
    """
    summary = _json(folder / "summary.json")
    for key in ("strategy", "n_agents", "path_length"):
        if key not in summary:
            raise ReportError(f"{folder / 'summary.json'} lacks the key {key!r}")
    unc_path = folder / "uncertainty.csv"
    unc = _csv(unc_path, ("time", "mean_uncertainty", "searched"))
    nc = _need(folder / "result.nc")
    try:
        result = gv.SearchResult.load(nc)
    except Exception as exc:  # h5py, xarray and json all raise their own kinds
        raise ReportError(
            f"{nc} cannot be read (truncated?): {type(exc).__name__}: {exc}"
        ) from None
    time = unc["time"].to_numpy(dtype=float)
    if time.size != result.time.size or not np.allclose(time, result.time):
        raise ReportError(
            f"{unc_path} has {time.size} instants but {nc} has {result.time.size}: "
            "the files come from different runs, or one is truncated"
        )
    m = unc["mean_uncertainty"].to_numpy(dtype=float)
    if "pos" in unc.columns:
        pos = unc["pos"].to_numpy(dtype=float)
    else:
        # Cells are equal, so the total uncertainty is proportional to its mean.
        pos = 1.0 - m / m[0] if m[0] > 0 else np.zeros_like(m)
    searches = np.cumsum(unc["searched"].to_numpy(dtype=np.int64))
    run = Run(
        folder=folder,
        summary=summary,
        scenario=_toml(folder / "scenario.toml"),
        time=time,
        mean_uncertainty=m,
        pos=pos,
        searches=searches,
        result=result,
    )
    run.headline = {
        "pos_final": _optional(summary.get("pos_final", pos[-1])),
        "t50": _optional(summary["t50"]) if "t50" in summary else first_reaching(time, pos, 0.5),
        "t90": _optional(summary["t90"]) if "t90" in summary else first_reaching(time, pos, 0.9),
        "final_mean_uncertainty": float(m[-1]),
        "n_searches": int(searches[-1]),
        "final_time": float(time[-1]),
        "time_to_target": _optional(summary.get("time_to_target")),
    }
    if run.geo is not None:
        _read_geo(run)
    return run


def _read_geo(run: Run) -> None:
    area = _json(run.folder / "area.geojson")
    path = run.folder / "area.geojson"
    if area.get("type") != "FeatureCollection" or not isinstance(area.get("features"), list):
        raise ReportError(f"{path} must be a GeoJSON FeatureCollection")
    for i, feat in enumerate(area["features"]):
        geom = (feat or {}).get("geometry") or {}
        if geom.get("type") not in ("Polygon", "MultiPolygon"):
            raise ReportError(
                f"{path}: features[{i}] must be a Polygon or MultiPolygon, "
                f"got {geom.get('type')!r}"
            )
    run.area = area
    traj_path = run.folder / "trajectories.csv"
    traj = _csv(traj_path, ("time", "agent", "lon", "lat"))
    n_t, n_a = run.result.time.size, run.result.n_agents
    if len(traj) != n_t * n_a:
        raise ReportError(
            f"{traj_path} has {len(traj)} rows; {n_t} instants of {n_a} agents need {n_t * n_a}"
        )
    traj = traj.sort_values(["time", "agent"], kind="stable")
    run.lonlat = traj[["lon", "lat"]].to_numpy(dtype=float).reshape(n_t, n_a, 2)


@dataclass
class Sweep:
    """A sweep folder: ``summary.csv`` (long format) and the rows of ``runs.parquet``."""

    folder: Path
    summary: Any
    runs: Any
    params: list[str]


def read_sweep(folder: Path) -> Sweep:
    """Read and check a sweep folder.

    Raises
    ------
    ReportError
        Naming the file that is missing or truncated.
    """
    import pandas as pd

    summary = _csv(
        folder / "summary.csv",
        ("metric", "count", "mean", "ci95_low", "ci95_high"),
        text=("metric",),
    )
    parts = sorted((folder / "runs.parquet").glob("part-*.parquet"))
    if not parts:
        raise ReportError(f"{folder / 'runs.parquet'} is missing or holds no part-*.parquet")
    frames = []
    for p in parts:
        try:
            frames.append(pd.read_parquet(p))
        except Exception as exc:  # pyarrow's errors name no file
            raise ReportError(f"{p} cannot be read (truncated?): {exc}") from None
    runs = pd.concat(frames, ignore_index=True)
    for col in ("status", "time_to_target"):
        if col not in runs.columns:
            raise ReportError(f"{folder / 'runs.parquet'} lacks the column {col!r}")
    params = [c.removeprefix("param:") for c in runs.columns if c.startswith("param:")]
    missing = [p for p in params if p not in summary.columns]
    if missing:
        raise ReportError(
            f"{folder / 'summary.csv'} lacks the swept parameter column(s) {', '.join(missing)} "
            "that runs.parquet has"
        )
    return Sweep(folder=folder, summary=summary, runs=runs, params=params)


@dataclass
class Comparison:
    """A comparison folder: ``compare.csv`` and each strategy's run folder, in its order."""

    folder: Path
    table: Any
    runs: list[Run]


def read_comparison(folder: Path) -> Comparison:
    """Read and check a comparison folder and every strategy's run folder in it.

    A strategy's run is the sub-folder named after it, else the one sub-folder whose
    ``summary.json`` names that strategy.

    Raises
    ------
    ReportError
        Naming the file that is missing or truncated, or the strategy without a run.
    """
    path = folder / "compare.csv"
    table = _csv(path, COMPARE_COLUMNS, text=("strategy",))
    table["strategy"] = table["strategy"].astype(str)
    dup = table["strategy"][table["strategy"].duplicated()].tolist()
    if dup:
        raise ReportError(f"{path} lists strategy {dup[0]!r} twice")
    by_strategy: dict[str, list[Path]] = {}
    for sub in sorted(p for p in folder.iterdir() if (p / "summary.json").is_file()):
        by_strategy.setdefault(str(_json(sub / "summary.json").get("strategy")), []).append(sub)
    runs = []
    for name in table["strategy"]:
        sub = folder / name
        if not (sub / "summary.json").is_file():
            found = by_strategy.get(name, [])
            if len(found) != 1:
                raise ReportError(
                    f"{path} lists strategy {name!r} but {folder} has no run folder {name}/"
                    + (f" (and {len(found)} runs of that strategy)" if found else "")
                )
            sub = found[0]
        runs.append(read_run(sub))
    return Comparison(folder=folder, table=table, runs=runs)
