"""What an export reads from a run folder: the record, its georeference and its area."""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from shapely.geometry import MultiPolygon, Polygon, box, shape
from shapely.geometry.base import BaseGeometry

from .. import SearchResult


class ExportError(ValueError):
    """An export that cannot be made; the message names the file, option or value."""


@dataclass(frozen=True)
class Georef:
    """Local run coordinates (metres, x east, y north) to and from WGS84 lon/lat.

    Local ``x, y`` are the projected coordinates of ``crs`` minus ``origin``.
    """

    crs: Any  # pyproj.CRS
    origin: tuple[float, float]

    def to_lonlat(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """Local ``(n, 2)`` x, y to ``(n, 2)`` lon, lat in degrees."""
        from pyproj import Transformer

        t = Transformer.from_crs(self.crs, "EPSG:4326", always_xy=True)
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        lon, lat = t.transform(xy[:, 0] + self.origin[0], xy[:, 1] + self.origin[1])
        return np.column_stack([lon, lat])

    def from_lonlat(self, lonlat: NDArray[np.float64]) -> NDArray[np.float64]:
        """``(n, 2)`` lon, lat in degrees to local ``(n, 2)`` x, y."""
        from pyproj import Transformer

        t = Transformer.from_crs("EPSG:4326", self.crs, always_xy=True)
        ll = np.asarray(lonlat, dtype=np.float64).reshape(-1, 2)
        e, n = t.transform(ll[:, 0], ll[:, 1])
        return np.column_stack([np.asarray(e) - self.origin[0], np.asarray(n) - self.origin[1]])


@dataclass(frozen=True)
class Area:
    """Where the agents may fly.

    ``allowed`` is in local metres (area less keep-outs); ``outline`` and ``keep_out``
    are in lon/lat (None without a georeference) for geofences and maps.
    """

    allowed: BaseGeometry
    outline: Polygon | MultiPolygon | None
    keep_out: tuple[Polygon, ...]


@dataclass(frozen=True)
class Run:
    """A run folder as an export sees it."""

    path: Path
    result: SearchResult
    georef: Georef | None
    area: Area
    agents: list[dict[str, Any]]  # the scenario's agent tables (altitude, speed, ...)
    control: dict[str, Any]


def aeqd_georef(origin: tuple[float, float]) -> Georef:
    """The azimuthal equidistant projection centred on ``origin = (lat, lon)``."""
    from pyproj import CRS

    lat, lon = origin
    if not (math.isfinite(lat) and -90.0 <= lat <= 90.0):
        raise ExportError(f"--origin: latitude must lie in [-90, 90], got {lat!r}")
    if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
        raise ExportError(f"--origin: longitude must lie in [-180, 180], got {lon!r}")
    crs = CRS.from_proj4(f"+proj=aeqd +lat_0={lat!r} +lon_0={lon!r} +datum=WGS84 +units=m")
    return Georef(crs, (0.0, 0.0))


def _read_geo(summary: dict[str, Any], where: Path) -> Georef | None:
    geo = summary.get("geo")
    if geo is None:
        return None
    from pyproj import CRS
    from pyproj.exceptions import CRSError

    if not isinstance(geo, dict) or "crs" not in geo or "origin" not in geo:
        raise ExportError(f"{where}: geo must be an object with crs and origin, got {geo!r}")
    try:
        crs = CRS.from_user_input(geo["crs"])
    except CRSError as exc:
        raise ExportError(
            f"{where}: geo.crs {geo['crs']!r} is not a CRS pyproj knows: {exc}"
        ) from None
    origin = geo["origin"]
    if (
        not isinstance(origin, list)
        or len(origin) != 2
        or not all(isinstance(v, int | float) and math.isfinite(v) for v in origin)
    ):
        raise ExportError(f"{where}: geo.origin must be [E0, N0], got {origin!r}")
    return Georef(crs, (float(origin[0]), float(origin[1])))


def _polygons(geom: BaseGeometry) -> list[Polygon]:
    return list(geom.geoms) if isinstance(geom, MultiPolygon) else [geom]


def _read_area(path: Path, georef: Georef) -> Area:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        features = doc["features"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ExportError(f"{path}: not a GeoJSON FeatureCollection ({exc})") from None
    area: list[Polygon] = []
    keep_out: list[Polygon] = []
    for k, feature in enumerate(features):
        role = (feature.get("properties") or {}).get("role")
        if role not in ("area", "keep_out"):
            continue  # other roles carry nothing an export needs
        try:
            geom = shape(feature["geometry"])
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ExportError(f"{path}: features[{k}].geometry: {exc}") from None
        if not isinstance(geom, Polygon | MultiPolygon) or not geom.is_valid or geom.is_empty:
            raise ExportError(
                f"{path}: features[{k}] (role {role}) must be a valid Polygon or "
                f"MultiPolygon, got {geom.geom_type}"
                + ("" if geom.is_valid else f" ({shapely.is_valid_reason(geom)})")
            )
        (area if role == "area" else keep_out).extend(_polygons(geom))
    if not area:
        raise ExportError(f"{path}: no feature with role 'area'")
    outline = shapely.union_all(area)

    def local(g: BaseGeometry) -> BaseGeometry:
        return shapely.transform(g, georef.from_lonlat)

    allowed = local(outline)
    if keep_out:
        allowed = allowed.difference(shapely.union_all([local(p) for p in keep_out]))
    return Area(allowed, outline, tuple(keep_out))


def _box_area(result: SearchResult, georef: Georef | None) -> Area:
    lo, hi = result.grid.lower, result.grid.upper
    local = box(lo[0], lo[1], hi[0], hi[1])
    outline = None
    if georef is not None:
        outline = shapely.transform(local, georef.to_lonlat)
    return Area(local, outline, ())


def _scenario_tables(path: Path, n_agents: int) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Per-agent tables and the control table of the run's scenario.toml (empty if none).

    Read as plain TOML, not through :func:`gvsearch.load_scenario`: an export needs a
    few keys (``altitude``, ``speed``, ``max_speed``), and a scenario written by a newer
    gvsearch with keys this one does not know still exports.
    """
    if not path.is_file():
        return [{} for _ in range(n_agents)], {}
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ExportError(f"{path}: not valid TOML ({exc})") from None
    agents = data.get("agents", [])
    if isinstance(agents, dict):  # a generator: its keys hold for every agent
        agents = [agents] * n_agents
    if not isinstance(agents, list) or len(agents) != n_agents:
        agents = [{} for _ in range(n_agents)]
    return [a if isinstance(a, dict) else {} for a in agents], dict(data.get("control", {}))


def read_run(run_dir: Path, *, origin: tuple[float, float] | None) -> Run:
    """Read a run folder; ``origin`` georeferences a run in local metres."""
    nc = run_dir / "result.nc"
    if not nc.is_file():
        raise ExportError(f"{nc} not found; give a folder written by `gvsearch run`")
    try:
        result = SearchResult.load(nc)
    except (OSError, ValueError, KeyError) as exc:
        raise ExportError(f"{nc}: cannot read the run record ({exc})") from None
    if result.grid.ndim != 2:
        raise ExportError(f"{run_dir} is a {result.grid.ndim}-D run; export needs a 2-D run")
    summary_path = run_dir / "summary.json"
    summary: dict[str, Any] = {}
    if summary_path.is_file():
        try:
            summary = json.loads(summary_path.read_text(encoding="utf-8"))
        except ValueError as exc:
            raise ExportError(f"{summary_path}: not valid JSON ({exc})") from None
    georef = _read_geo(summary, summary_path)
    if georef is not None and origin is not None:
        raise ExportError(
            f"--origin {origin[0]},{origin[1]}: {run_dir} is already georeferenced "
            f"(summary.json geo.crs {summary['geo']['crs']!r}); drop --origin"
        )
    if georef is None and origin is not None:
        georef = aeqd_georef(origin)
    area_path = run_dir / "area.geojson"
    if georef is not None and "geo" in summary and area_path.is_file():
        area = _read_area(area_path, georef)
    else:
        area = _box_area(result, georef)
    agents, control = _scenario_tables(run_dir / "scenario.toml", result.n_agents)
    return Run(run_dir, result, georef, area, agents, control)
