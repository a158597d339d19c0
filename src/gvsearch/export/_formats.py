"""The mission file formats: one writer per format, each filling a folder."""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from shapely.geometry import MultiPolygon, Polygon, mapping
from shapely.geometry.polygon import orient

from ._mission import Mission
from ._source import Area, ExportError

# MAVLink numbers used in the mission files.
MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_TAKEOFF = 22
MAV_FRAME_GLOBAL = 0
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
QGC_ALTITUDE_MODE_RELATIVE = 1

Writer = Callable[[list[Mission], Area, Path], list[str]]


def _json(path: Path, data: Any) -> None:
    path.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8")


def _polygons(geom: Polygon | MultiPolygon | None) -> list[Polygon]:
    if geom is None:
        return []
    return list(geom.geoms) if isinstance(geom, MultiPolygon) else [geom]


def _lat_lon_vertices(ring: Any) -> list[list[float]]:
    """A ring's vertices as [lat, lon] pairs without the closing repeat (QGC's order)."""
    return [[float(lat), float(lon)] for lon, lat in list(ring.coords)[:-1]]


# ---------------------------------------------------------------- QGroundControl .plan


def _plan(m: Mission, area: Area) -> dict[str, Any]:
    assert m.lonlat is not None and m.altitude is not None
    alt = m.altitude

    def item(seq: int, command: int, lon: float, lat: float) -> dict[str, Any]:
        return {
            "AMSLAltAboveTerrain": None,
            "Altitude": alt,
            "AltitudeMode": QGC_ALTITUDE_MODE_RELATIVE,
            "autoContinue": True,
            "command": command,
            "doJumpId": seq,
            "frame": MAV_FRAME_GLOBAL_RELATIVE_ALT,
            # hold, acceptance radius, pass radius, yaw (null: keep heading), lat, lon, alt
            "params": [0, 0, 0, None, lat, lon, alt],
            "type": "SimpleItem",
        }

    lon0, lat0 = (float(v) for v in m.lonlat[0])
    items = [item(1, MAV_CMD_NAV_TAKEOFF, lon0, lat0)]
    items += [
        item(k + 2, MAV_CMD_NAV_WAYPOINT, float(lon), float(lat))
        for k, (lon, lat) in enumerate(m.lonlat)
    ]
    fences = [
        {"inclusion": True, "polygon": _lat_lon_vertices(p.exterior), "version": 1}
        for p in _polygons(area.outline)
    ]
    excluded = [r for p in _polygons(area.outline) for r in p.interiors]
    excluded += [p.exterior for p in area.keep_out]
    fences += [
        {"inclusion": False, "polygon": _lat_lon_vertices(r), "version": 1} for r in excluded
    ]
    return {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "gvsearch",
        "gvsearch": m.stats(),
        "mission": {
            "version": 2,
            "firmwareType": 0,  # MAV_AUTOPILOT_GENERIC: any autopilot
            "vehicleType": 0,
            "cruiseSpeed": m.speed,
            "hoverSpeed": m.speed,
            "globalPlanAltitudeMode": QGC_ALTITUDE_MODE_RELATIVE,
            # The ground elevation is unknown; items are relative to home anyway.
            "plannedHomePosition": [lat0, lon0, 0],
            "items": items,
        },
        "geoFence": {"version": 2, "circles": [], "polygons": fences},
        "rallyPoints": {"version": 2, "points": []},
    }


def write_plan(missions: list[Mission], area: Area, folder: Path) -> list[str]:
    names = []
    for m in missions:
        name = f"agent_{m.agent}.plan"
        _json(folder / name, _plan(m, area))
        names.append(name)
    return names


# ---------------------------------------------------------------- QGC WPL 110


def _wpl_line(
    seq: int, current: int, frame: int, cmd: int, lat: float, lon: float, alt: float
) -> str:
    # 8 decimals (about 1 mm); pymavlink's own writer prints 6 (about 10 cm).
    return f"{seq}\t{current}\t{frame}\t{cmd}\t0\t0\t0\t0\t{lat:.8f}\t{lon:.8f}\t{alt:.6f}\t1\n"


def write_wpl(missions: list[Mission], area: Area, folder: Path) -> list[str]:
    names = []
    for m in missions:
        assert m.lonlat is not None and m.altitude is not None
        lon0, lat0 = m.lonlat[0]
        # Line 0 is home (frame 0, altitude unknown: 0), then take-off and waypoints.
        # No comment lines: QGroundControl and ArduPilot's readers take 12 fields a line.
        lines = [
            "QGC WPL 110\n",
            _wpl_line(0, 1, MAV_FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT, lat0, lon0, 0.0),
        ]
        lines.append(
            _wpl_line(
                1, 0, MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_CMD_NAV_TAKEOFF, lat0, lon0, m.altitude
            )
        )
        lines += [
            _wpl_line(
                k + 2, 0, MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_CMD_NAV_WAYPOINT, lat, lon, m.altitude
            )
            for k, (lon, lat) in enumerate(m.lonlat)
        ]
        name = f"agent_{m.agent}.waypoints"
        (folder / name).write_text("".join(lines), encoding="utf-8")
        names.append(name)
    return names


# ---------------------------------------------------------------- GeoJSON (RFC 7946)


def _path_geometry(ll: np.ndarray) -> dict[str, Any]:
    """The path as a GeoJSON geometry: a Point for an agent that never moved (a
    LineString needs two distinct positions in KML)."""
    coords = [[float(lon), float(lat)] for lon, lat in ll]
    if len(coords) == 1:
        return {"type": "Point", "coordinates": coords[0]}
    return {"type": "LineString", "coordinates": coords}


def _geojson_features(m: Mission) -> list[dict[str, Any]]:
    assert m.lonlat is not None and m.search_lonlat is not None
    path = {
        "type": "Feature",
        "geometry": _path_geometry(m.lonlat),
        "properties": {
            "role": "path",
            **m.stats(),
            "sensor": m.sensor,
            "waypoint_time": [float(t) for t in m.time],
            "waypoint_searched": [bool(s) for s in m.searched],
        },
    }
    searches = [
        {
            "type": "Feature",
            "geometry": {"type": "Point", "coordinates": [float(lon), float(lat)]},
            "properties": {"role": "search", "agent": m.agent, "time": float(t)},
        }
        for (lon, lat), t in zip(m.search_lonlat, m.search_time)
    ]
    return [path, *searches]


def _area_features(area: Area) -> list[dict[str, Any]]:
    # RFC 7946 section 3.1.6: exterior rings counterclockwise, holes clockwise.
    out = []
    for role, polys in (("area", _polygons(area.outline)), ("keep_out", list(area.keep_out))):
        out += [
            {"type": "Feature", "geometry": mapping(orient(p, 1.0)), "properties": {"role": role}}
            for p in polys
        ]
    return out


def _collection(features: list[dict[str, Any]]) -> dict[str, Any]:
    return {"type": "FeatureCollection", "features": features}


def write_geojson(missions: list[Mission], area: Area, folder: Path) -> list[str]:
    names = []
    for m in missions:
        name = f"agent_{m.agent}.geojson"
        _json(folder / name, _collection(_geojson_features(m)))
        names.append(name)
    team = [f for m in missions for f in _geojson_features(m)] + _area_features(area)
    _json(folder / "team.geojson", _collection(team))
    return [*names, "team.geojson"]


# ---------------------------------------------------------------- KML


def _kml_module():
    try:
        import fastkml
    except ImportError:
        raise ExportError(
            "--format kml needs the fastkml package: pip install 'gvsearch[export]'"
        ) from None
    return fastkml


def _kml_agent(m: Mission) -> Any:
    import pygeoif
    from fastkml import Data, ExtendedData, Folder, Placemark
    from fastkml.enums import AltitudeMode
    from fastkml.geometry import LineString, Point

    assert m.lonlat is not None and m.search_lonlat is not None and m.altitude is not None
    coords = [(float(lon), float(lat), m.altitude) for lon, lat in m.lonlat]
    data = {**m.stats(), "sensor": m.sensor["label"]}
    geometry: Any = (
        LineString(
            geometry=pygeoif.LineString(coords), altitude_mode=AltitudeMode.relative_to_ground
        )
        if len(coords) > 1
        else Point(
            geometry=pygeoif.Point(*coords[0]), altitude_mode=AltitudeMode.relative_to_ground
        )
    )
    path = Placemark(
        name=f"agent {m.agent} path",
        description=m.describe(),
        extended_data=ExtendedData(elements=[Data(name=k, value=str(v)) for k, v in data.items()]),
        kml_geometry=geometry,
    )
    searches = [
        Placemark(
            name=f"agent {m.agent} search t={t:g}",
            extended_data=ExtendedData(elements=[Data(name="time", value=repr(float(t)))]),
            geometry=pygeoif.Point(float(lon), float(lat)),
        )
        for (lon, lat), t in zip(m.search_lonlat, m.search_time)
    ]
    return Folder(name=f"agent {m.agent}", features=[path, *searches])


def _kml_area(area: Area) -> Any:
    import pygeoif
    from fastkml import Folder, Placemark

    def ring(r: Any) -> list[tuple[float, float]]:
        return [(float(x), float(y)) for x, y in r.coords]

    def poly(p: Polygon) -> Any:
        p = orient(p, 1.0)  # KML wants counterclockwise outer boundaries
        return pygeoif.Polygon(ring(p.exterior), [ring(r) for r in p.interiors])

    marks = [Placemark(name="area", geometry=poly(p)) for p in _polygons(area.outline)]
    marks += [Placemark(name="keep out", geometry=poly(p)) for p in area.keep_out]
    return Folder(name="area", features=marks)


def _kml_write(path: Path, name: str, features: list[Any]) -> None:
    from fastkml import KML, Document

    doc = KML(features=[Document(name=name, features=features)])
    path.write_text(doc.to_string(prettyprint=True), encoding="utf-8")


def write_kml(missions: list[Mission], area: Area, folder: Path) -> list[str]:
    _kml_module()
    names = []
    for m in missions:
        name = f"agent_{m.agent}.kml"
        _kml_write(folder / name, f"gvsearch agent {m.agent}", [_kml_agent(m)])
        names.append(name)
    team = [_kml_agent(m) for m in missions] + [_kml_area(area)]
    _kml_write(folder / "team.kml", "gvsearch team", team)
    return [*names, "team.kml"]


# ---------------------------------------------------------------- CSV


CSV_COLUMNS = ("time", "agent", "x", "y", "lon", "lat", "altitude", "searched")


def _csv_rows(m: Mission) -> list[list[Any]]:
    assert m.lonlat is not None
    return [
        [
            repr(float(t)),
            m.agent,
            repr(float(x)),
            repr(float(y)),
            repr(float(lon)),
            repr(float(lat)),
            repr(m.altitude),
            int(s),
        ]
        for t, (x, y), (lon, lat), s in zip(m.time, m.xy, m.lonlat, m.searched)
    ]


def _csv_write(path: Path, rows: list[list[Any]]) -> None:
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(CSV_COLUMNS)
        w.writerows(rows)


def write_csv(missions: list[Mission], area: Area, folder: Path) -> list[str]:
    names = []
    for m in missions:
        name = f"agent_{m.agent}.csv"
        _csv_write(folder / name, _csv_rows(m))
        names.append(name)
    _csv_write(folder / "team.csv", [r for m in missions for r in _csv_rows(m)])
    return [*names, "team.csv"]


# ---------------------------------------------------------------- nav2


def _yaw(xy: np.ndarray) -> list[float]:
    """Heading toward the next waypoint (ENU, radians); the last keeps the one before."""
    d = np.diff(xy, axis=0)
    yaw = np.arctan2(d[:, 1], d[:, 0]).tolist()
    return [*yaw, yaw[-1]] if yaw else [0.0]


def write_nav2(missions: list[Mission], area: Area, folder: Path) -> list[str]:
    names = []
    for m in missions:
        poses = [
            {"frame_id": "map", "x": float(x), "y": float(y), "yaw": yaw}
            for (x, y), yaw in zip(m.xy, _yaw(m.xy))
        ]
        name = f"agent_{m.agent}.json"
        _json(folder / name, {**m.stats(), "frame_id": "map", "poses": poses})
        names.append(name)
    return names


@dataclass(frozen=True)
class Format:
    """A mission format: its writer and what it needs."""

    write: Writer
    lonlat: bool  # needs a georeference
    altitude: bool  # needs an altitude per agent


FORMATS: dict[str, Format] = {
    "qgc-plan": Format(write_plan, lonlat=True, altitude=True),
    "wpl": Format(write_wpl, lonlat=True, altitude=True),
    "geojson": Format(write_geojson, lonlat=True, altitude=False),
    "kml": Format(write_kml, lonlat=True, altitude=True),
    "csv": Format(write_csv, lonlat=True, altitude=True),
    "nav2": Format(write_nav2, lonlat=False, altitude=False),
}
