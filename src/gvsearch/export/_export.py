"""export_missions: read a run, build the missions, write them all or nothing."""

from __future__ import annotations

import json
import math
import os
import secrets
import shutil
from pathlib import Path

from ._formats import FORMATS
from ._mission import build_missions
from ._source import ExportError, read_run

MANIFEST = "export.json"


def _own_files(out: Path) -> set[str]:
    """Names in ``out`` that an earlier export wrote (from its manifest)."""
    try:
        data = json.loads((out / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return set()
    if not isinstance(data, dict) or data.get("written_by") != "gvsearch export":
        return set()
    files = data.get("files", [])
    return {MANIFEST, *(f for f in files if isinstance(f, str) and "/" not in f)}


def _check_out(out: Path, *, overwrite: bool) -> tuple[set[str], set[str]]:
    """The names already in ``out`` and those of them gvsearch wrote."""
    if out.exists() and not out.is_dir():
        raise ExportError(f"--out {out} is a file, not a folder")
    present = {p.name for p in out.iterdir()} if out.is_dir() else set()
    own = _own_files(out) & present
    if present and not overwrite:
        raise ExportError(
            f"--out {out} is not empty; pass --overwrite to replace an earlier export there"
        )
    return present, own


def _commit(tmp: Path, out: Path, names: list[str], present: set[str], own: set[str]) -> None:
    if not present:
        os.replace(tmp, out)  # rename(2) replaces an empty folder
        return
    for name in names:
        os.replace(tmp / name, out / name)
    for stale in own - set(names):
        (out / stale).unlink(missing_ok=True)
    shutil.rmtree(tmp, ignore_errors=True)


def export_missions(
    run_dir: str | os.PathLike[str],
    fmt: str,
    out: str | os.PathLike[str],
    *,
    altitude: float | None = None,
    origin: tuple[float, float] | None = None,
    tolerance: float = 1.0,
    endurance: float | None = None,
    overwrite: bool = False,
) -> list[Path]:
    """Write one mission file per agent of a run (and a team file where the format has one).

    Parameters
    ----------
    run_dir : path
        A folder written by ``gvsearch run``. A geographic run (``summary.json`` with
        ``geo``) is placed by its CRS and origin and flown inside ``area.geojson``; a
        run in local metres needs ``origin`` (except for ``nav2``) and is flown inside
        its domain box.
    fmt : {"qgc-plan", "wpl", "geojson", "kml", "csv", "nav2"}
    out : path
        Folder to write into; it gets the mission files and ``export.json`` (the list
        of files written and every agent's numbers).
    altitude : float, optional
        Metres above take-off, for agents whose scenario gives none; needed by
        qgc-plan, wpl, kml and csv unless every agent has one.
    origin : (lat, lon), optional
        Where local ``(0, 0)`` lies, for a run in local metres (azimuthal equidistant
        projection centred there, x east, y north).
    tolerance : float
        Douglas–Peucker tolerance in metres; search points are always kept.
    endurance : float, optional
        Warn (:class:`ExportWarning`) for every agent whose mission takes longer, in
        seconds.
    overwrite : bool
        Allow a non-empty ``out``: files of an earlier export (listed in its
        ``export.json``) are replaced or removed; other files are left alone, and one
        whose name a new file would take stops the export.

    Returns
    -------
    list of Path
        The files written, ``export.json`` last.

    Raises
    ------
    ExportError
        For a bad option or run folder; nothing is written then.
    """
    if fmt not in FORMATS:
        raise ExportError(f"--format must be one of {', '.join(FORMATS)}; got {fmt!r}")
    if not (isinstance(tolerance, int | float) and math.isfinite(tolerance) and tolerance >= 0):
        raise ExportError(f"--tolerance must be a number of metres >= 0, got {tolerance!r}")
    if altitude is not None and not (math.isfinite(altitude) and altitude >= 0):
        raise ExportError(f"--altitude must be a number of metres >= 0, got {altitude!r}")
    if endurance is not None and not (endurance > 0):
        raise ExportError(f"--endurance must be a number of seconds > 0, got {endurance!r}")
    spec = FORMATS[fmt]
    run_path, out_path = Path(run_dir), Path(out)
    if not run_path.is_dir():
        raise ExportError(f"RUN_DIR {run_path} is not a folder")
    present, own = _check_out(out_path, overwrite=overwrite)
    run = read_run(run_path, origin=origin)
    if spec.lonlat and run.georef is None:
        raise ExportError(
            f"{run_path} has no geographic reference (no geo in summary.json); "
            f"give --origin LAT,LON to place its local (0, 0) for --format {fmt}"
        )
    missions = build_missions(run, tolerance=tolerance, altitude=altitude, endurance=endurance)
    if spec.altitude:
        missing = [m.agent for m in missions if m.altitude is None]
        if missing:
            raise ExportError(
                f"--format {fmt} needs an altitude: give --altitude METRES (agents {missing} "
                "have no altitude in scenario.toml)"
            )
    out_path.parent.mkdir(parents=True, exist_ok=True)
    # os.mkdir honours the umask, so the files land with the usual permissions.
    tmp = out_path.parent / f".{out_path.name}.{secrets.token_hex(4)}.partial"
    os.mkdir(tmp)
    try:
        names = spec.write(missions, run.area, tmp)
        clash = sorted(n for n in [*names, MANIFEST] if n in present and n not in own)
        if clash:
            raise ExportError(
                f"--out {out_path} holds {', '.join(clash)}, not written by gvsearch; "
                "not replacing it: choose another --out"
            )
        manifest = {
            "written_by": "gvsearch export",
            "run_dir": str(run_path.resolve()),
            "format": fmt,
            "tolerance_m": tolerance,
            "files": names,
            "agents": [m.stats() for m in missions],
        }
        (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
        names.append(MANIFEST)
        _commit(tmp, out_path, names, present, own)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return [out_path / n for n in names]
