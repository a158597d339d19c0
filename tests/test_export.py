"""Mission export, checked by the software that reads each format.

Waypoints are compared with the recorded path transformed here, independently of the
exporter: each waypoint must be one of the recorded positions, in order, and every
search point, the start and the end must be among them.
"""

import dataclasses
import itertools
import json
import math
import socket
import threading
import time
import warnings

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pyproj import Transformer
from shapely.geometry import LineString, Point, Polygon, box, shape
from typer.testing import CliRunner

import gvsearch as gv
from gvsearch.cli import app
from gvsearch.export import (
    MANIFEST,
    ExportError,
    ExportWarning,
    export_missions,
    thin_path,
)
from gvsearch.runs import write_run

DEG = 1e-7  # the comparison tolerance the formats must meet (about 1 cm)
ORIGIN = (47.3977, 8.5456)  # lat, lon for the local-metre run
CRS = "EPSG:32632"  # the geographic run: UTM 32N
GEO_ORIGIN = (465000.0, 5249000.0)
ALL = ("qgc-plan", "wpl", "geojson", "kml", "csv", "nav2")

# ------------------------------------------------------------------ run folders


def _simulated(grid_upper, n_agents=2):
    grid = gv.Grid([0, 0], grid_upper, (30, 24))
    rng = np.random.default_rng(3)
    sensors = [gv.GaussianSensor(0.8, 0.002) for _ in range(n_agents)]
    pos = np.array(grid_upper) * (0.1 + 0.3 * rng.random((n_agents, 2)))
    return gv.simulate(
        grid,
        pos,
        sensors,
        grid.uniform(1.0),
        strategy="hsds",
        control=gv.Saturated(0.5, 4.0),
        tolerance=2.0,
        target=0.2,
        max_time=60,
    )


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    """A real simulated run in local metres, with its scenario (agent 1 has an altitude)."""
    folder = tmp_path_factory.mktemp("local") / "run"
    write_run(_simulated([240.0, 180.0]), None, folder, figures=False)
    (folder / "scenario.toml").write_text(
        "[[agents]]\nposition = [0.0, 0.0]\nspeed = 3.0\n\n"
        "[[agents]]\nposition = [1.0, 1.0]\naltitude = 42.5\n\n"
        '[control]\nlaw = "saturated"\nmax_speed = 4.0\n'
    )
    return folder


def _along(corners, n):
    """n points evenly spaced by arc length along the polyline through ``corners``."""
    c = np.asarray(corners, dtype=float)
    s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
    t = np.linspace(0, s[-1], n)
    return np.column_stack([np.interp(t, s, c[:, 0]), np.interp(t, s, c[:, 1])])


AREA = box(0, 0, 400, 300, ccw=False).difference(box(150, 100, 250, 200))  # area with a hole
KEEP_OUT = box(30, 210, 90, 260)


@pytest.fixture(scope="module")
def geo_run(tmp_path_factory):
    """A geographic run folder per the contract: UTM coordinates less an origin, and an
    area.geojson whose area has a hole plus a keep-out zone. Agent 0 circles the hole,
    agent 1 goes round the keep-out zone, agent 2 never moves."""
    n = 121
    rng = np.random.default_rng(7)
    paths = [
        _along([(100, 150), (130, 70), (200, 50), (270, 70), (300, 150)], n),
        _along([(60, 180), (130, 180), (130, 290), (60, 290)], n),
        np.full((n, 2), [350.0, 30.0]),
    ]
    paths[0] += rng.normal(0, 0.3, paths[0].shape)
    paths[1][1:-1] += rng.normal(0, 0.3, (n - 2, 2))
    base = _simulated([400.0, 300.0], n_agents=3)
    searched = np.zeros(n, dtype=bool)
    searched[[30, n - 1]] = True
    pos = np.stack(paths, axis=1)
    result = dataclasses.replace(
        base,
        time=np.arange(n, dtype=float),
        positions=pos,
        centroids=pos,
        mass=np.ones((n, 3)),
        mean_uncertainty=np.linspace(1, 0.5, n),
        searched=searched,
        objective=np.ones(n),
        removed=None,  # a hand-made path: no per-agent search record
    )
    folder = tmp_path_factory.mktemp("geo") / "run"
    write_run(result, None, folder, figures=False)
    summary = json.loads((folder / "summary.json").read_text())
    summary["geo"] = {"crs": CRS, "origin": list(GEO_ORIGIN)}
    (folder / "summary.json").write_text(json.dumps(summary))
    to_ll = _to_lonlat(CRS, GEO_ORIGIN)
    features = [
        {
            "type": "Feature",
            "properties": {"role": role},
            "geometry": shapely.geometry.mapping(shapely.transform(geom, to_ll)),
        }
        for role, geom in (("area", AREA), ("keep_out", KEEP_OUT))
    ]
    (folder / "area.geojson").write_text(
        json.dumps({"type": "FeatureCollection", "features": features})
    )
    return folder


def _to_lonlat(crs, origin):
    t = Transformer.from_crs(crs, "EPSG:4326", always_xy=True)

    def f(xy):
        lon, lat = t.transform(xy[:, 0] + origin[0], xy[:, 1] + origin[1])
        return np.column_stack([lon, lat])

    return f


def _aeqd():
    lat, lon = ORIGIN
    return _to_lonlat(f"+proj=aeqd +lat_0={lat} +lon_0={lon} +datum=WGS84 +units=m", (0, 0))


RUNS = {
    "local": ("local_run", {"origin": ORIGIN, "altitude": 30.0}, _aeqd),
    "geo": ("geo_run", {"altitude": 30.0, "tolerance": 5.0}, lambda: _to_lonlat(CRS, GEO_ORIGIN)),
}


@pytest.fixture(params=sorted(RUNS))
def run(request):
    """(run folder, export options, expected altitude per agent, recorded lon/lat per
    agent, search instants)."""
    fixture, options, to_ll = RUNS[request.param]
    folder = request.getfixturevalue(fixture)
    res = gv.SearchResult.load(folder / "result.nc")
    f = to_ll()
    recorded = [f(res.positions[:, a, :2]) for a in range(res.n_agents)]
    alts = [42.5 if (fixture == "local_run" and a == 1) else 30.0 for a in range(res.n_agents)]
    return folder, options, alts, recorded, np.flatnonzero(res.searched)


@pytest.fixture(scope="module")
def _exports(tmp_path_factory):
    """Each (run, format) exported once per module: reading result.nc takes a second."""
    cache = {}
    root = tmp_path_factory.mktemp("exports")

    def get(folder, fmt, options):
        if (folder, fmt) not in cache:
            out = root / f"{folder.parent.name}-{fmt}"
            cache[folder, fmt] = export_missions(folder, fmt, out, **options)
        return cache[folder, fmt]

    return get


@pytest.fixture
def exported(run, _exports):
    folder, options, *_ = run
    return lambda fmt: _exports(folder, fmt, options)


def assert_follows_path(lonlat, recorded, search):
    """Waypoints (lon, lat) are recorded points in order, with start, end and searches."""
    assert np.abs(lonlat[0] - recorded[0]).max() < DEG
    assert np.abs(lonlat[-1] - recorded[-1]).max() < DEG
    j = 0
    for p in lonlat:
        hits = np.flatnonzero(np.abs(recorded[j:] - p).max(axis=1) < DEG)
        assert hits.size, f"waypoint {p} is not on the recorded path after instant {j}"
        j += int(hits[0])
    for i in search:
        assert np.abs(lonlat - recorded[i]).max(axis=1).min() < DEG, f"search {i} dropped"


# ------------------------------------------------------------------ readers


def test_wpl_loaded_by_pymavlink(run, exported):
    mavwp = pytest.importorskip("pymavlink.mavwp")
    _, _, alts, recorded, search = run
    paths = exported("wpl")
    for a, path in enumerate(p for p in paths if p.suffix == ".waypoints"):
        loader = mavwp.MAVWPLoader()
        n = loader.load(str(path))
        items = [loader.wp(i) for i in range(n)]
        assert [w.seq for w in items] == list(range(n))
        assert items[0].frame == 0 and items[0].current == 1
        assert items[1].command == 22 and all(w.command == 16 for w in items[2:])
        assert all(w.frame == 3 and w.z == alts[a] for w in items[1:])
        lonlat = np.array([[w.y, w.x] for w in items[2:]])
        assert_follows_path(lonlat, recorded[a], search)
        assert np.abs(lonlat[0] - [items[1].y, items[1].x]).max() < DEG


def test_wpl_has_more_than_six_decimals(local_run, tmp_path):
    export_missions(local_run, "wpl", tmp_path / "o", origin=ORIGIN, altitude=10)
    line = (tmp_path / "o" / "agent_0.waypoints").read_text().splitlines()[2].split("\t")
    assert all(len(v.split(".")[1]) >= 7 for v in line[8:10])


@pytest.fixture(scope="module")
def mission_raw():
    """MAVSDK's MissionRaw plugin on a loopback connection.

    mavsdk >= 4 is the native library (no mavsdk_server); its plugins need a System,
    which appears only once a heartbeat arrives, so a pymavlink thread plays the
    vehicle's heartbeat on 127.0.0.1. Nothing else is sent: the import only reads
    the file.
    """
    mavsdk = pytest.importorskip("mavsdk")
    mavutil = pytest.importorskip("pymavlink.mavutil")
    from mavsdk.plugins.mission_raw import MissionRaw

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ground = mavsdk.Mavsdk(
        mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
    )
    assert ground.add_any_connection(f"udpin://127.0.0.1:{port}") == 0
    stop = threading.Event()
    vehicle = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}", source_system=1, source_component=1
    )

    def heartbeat():
        while not stop.is_set():
            vehicle.mav.heartbeat_send(2, 12, 0, 0, 0)  # quadrotor, PX4
            time.sleep(0.1)

    beat = threading.Thread(target=heartbeat, daemon=True)
    beat.start()
    system = ground.first_autopilot(10.0)
    assert system is not None, "MAVSDK saw no heartbeat on loopback"
    yield MissionRaw(system)
    stop.set()
    beat.join()
    vehicle.close()
    ground.destroy()


def _vertex_groups(items, command):
    groups, k = [], 0
    fence = [i for i in items if i.command == command]
    while k < len(fence):
        n = int(fence[k].param1)
        groups.append(np.array([[i.y / 1e7, i.x / 1e7] for i in fence[k : k + n]]))
        k += n
    return groups


def test_plan_imported_by_mavsdk(run, exported, mission_raw):
    folder, _, alts, recorded, search = run
    paths = [p for p in exported("qgc-plan") if p.suffix == ".plan"]
    assert len(paths) == len(recorded)
    for a, path in enumerate(paths):
        data = mission_raw.import_qgroundcontrol_mission(str(path))
        items = data.mission_items
        assert items[0].command == 22 and all(i.command == 16 for i in items[1:])
        assert all(i.frame == 3 and i.z == pytest.approx(alts[a]) for i in items)
        lonlat = np.array([[i.y / 1e7, i.x / 1e7] for i in items[1:]])
        assert_follows_path(lonlat, recorded[a], search)
        stated = json.loads(path.read_text())["gvsearch"]
        assert stated["waypoints"] == len(items) - 1
        # Inclusion fence: the area outline; exclusion fences: its hole and keep-outs.
        inc = _vertex_groups(data.geofence_items, 5001)
        exc = _vertex_groups(data.geofence_items, 5002)
        assert len(inc) == 1 and len(inc[0]) == 4
        if (folder / "area.geojson").is_file():
            got = sorted(len(g) for g in exc)
            assert got == [4, 4]
            to_ll = _to_lonlat(CRS, GEO_ORIGIN)
            hole = to_ll(np.array(AREA.interiors[0].coords))
            assert any(
                np.abs(g[:, None] - hole[None]).max(axis=2).min(axis=1).max() < DEG for g in exc
            )
        else:
            assert exc == []


def _area_ll(folder):
    doc = json.loads((folder / "area.geojson").read_text())
    return {f["properties"]["role"]: shape(f["geometry"]) for f in doc["features"]}


def test_geo_waypoints_stay_in_area_and_out_of_keep_outs(geo_run, tmp_path):
    """A tolerance far larger than the area: plain Douglas–Peucker would fly straight
    through the hole and the keep-out zone; the export may not."""
    to_ll = _to_lonlat(CRS, GEO_ORIGIN)
    res = gv.SearchResult.load(geo_run / "result.nc")
    for a in (0, 1):
        pts = res.positions[:, a]
        plain, _ = thin_path(pts, tolerance=1000.0, keep=res.searched)
        segments = [LineString(pts[plain[k : k + 2]]) for k in range(len(plain) - 1)]
        assert not all(AREA.difference(KEEP_OUT).covers(s) for s in segments)
    paths = export_missions(geo_run, "csv", tmp_path / "o", altitude=20, tolerance=1000.0)
    roles = _area_ll(geo_run)
    allowed = roles["area"].difference(roles["keep_out"])
    for path in paths[:3]:
        rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        lonlat = rows[:, 4:6]
        assert np.abs(to_ll(rows[:, 2:4]) - lonlat).max() < 1e-9
        assert len(rows) < res.time.size
        for k in range(len(lonlat)):
            assert allowed.covers(Point(lonlat[k]))
            if k:
                seg = LineString(lonlat[k - 1 : k + 1])
                assert allowed.buffer(1e-9).covers(seg), f"{path.name} segment {k}"


def _signed_area(ring):
    x, y = np.asarray(ring, dtype=float).T
    return 0.5 * float(np.sum(x[:-1] * y[1:] - x[1:] * y[:-1]))


def _check_position(p):
    assert len(p) in (2, 3) and -180 <= p[0] <= 180 and -90 <= p[1] <= 90


def test_geojson_follows_rfc7946(run, exported):
    folder, _, _, recorded, search = run
    paths = exported("geojson")
    assert {p.name for p in paths} >= {"agent_0.geojson", "team.geojson"}
    for path in paths[:-1]:
        doc = json.loads(path.read_text())
        assert doc["type"] == "FeatureCollection" and "crs" not in doc
        for f in doc["features"]:
            assert f["type"] == "Feature" and isinstance(f["properties"], dict)
            g = f["geometry"]
            if f["properties"]["role"] == "path":
                # A Point for an agent that never moved, else a LineString.
                line = np.array(g["coordinates"], ndmin=2)
                assert g["type"] == ("LineString" if len(line) > 1 else "Point")
                for p in line.tolist():
                    _check_position(p)
                a = f["properties"]["agent"]
                assert_follows_path(line, recorded[a], search)
                assert f["properties"]["waypoints"] == len(line)
            elif g["type"] == "Point":
                _check_position(g["coordinates"])
            else:
                assert g["type"] == "Polygon"
                for k, ring in enumerate(g["coordinates"]):
                    assert len(ring) >= 4 and ring[0] == ring[-1]
                    for p in ring:
                        _check_position(p)
                    # Right-hand rule: exterior counterclockwise, holes clockwise.
                    assert (_signed_area(ring) > 0) == (k == 0)
    team = json.loads(paths[-2].read_text())
    roles = [f["properties"]["role"] for f in team["features"]]
    assert roles.count("path") == len(recorded) and "area" in roles
    if (folder / "area.geojson").is_file():
        assert "keep_out" in roles


def test_kml_parsed_back_by_fastkml(run, exported):
    fastkml = pytest.importorskip("fastkml")
    _, _, alts, recorded, search = run
    csv_rows = {
        p.stem: np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2) for p in exported("csv")[:-2]
    }
    for path in exported("kml")[:-2]:
        doc = fastkml.KML.parse(path)
        folder = doc.features[0].features[0]
        line, *searches = folder.features
        coords = np.array(line.geometry.coords)
        a = int(path.stem.split("_")[1])
        assert_follows_path(coords[:, :2], recorded[a], search)
        assert np.all(coords[:, 2] == alts[a])
        rows = csv_rows[path.stem]
        assert np.abs(coords[:, :2] - rows[:, 4:6]).max() < 1e-12
        data = {d.name: d.value for d in line.extended_data.elements}
        assert int(data["waypoints"]) == len(rows)
        assert len(searches) == len(search)


def test_csv_and_nav2_agree(run, exported):
    _, _, alts, recorded, search = run
    csvs = exported("csv")
    navs = exported("nav2")
    head = csvs[0].read_text().splitlines()[0]
    assert head == "time,agent,x,y,lon,lat,altitude,searched"
    for c, n in zip(csvs[:-2], navs[:-1]):
        rows = np.loadtxt(c, delimiter=",", skiprows=1, ndmin=2)
        a = int(rows[0, 1])
        assert_follows_path(rows[:, 4:6], recorded[a], search)
        assert np.all(rows[:, 6] == alts[a])
        # searched = 1 exactly on the rows at a search position.
        at_search = [
            np.any(np.abs(recorded[a][search] - ll).max(axis=1) < DEG) for ll in rows[:, 4:6]
        ]
        assert np.array_equal(rows[:, 7] == 1, at_search)
        nav = json.loads(n.read_text())
        poses = nav["poses"]
        assert nav["waypoints"] == len(poses) == len(rows)
        xy = np.array([[p["x"], p["y"]] for p in poses])
        assert np.array_equal(xy, rows[:, 2:4])
        assert all(p["frame_id"] == "map" for p in poses)
        for k in range(len(poses) - 1):
            d = xy[k + 1] - xy[k]
            assert poses[k]["yaw"] == pytest.approx(math.atan2(d[1], d[0]))
        assert nav["distance_m"] == pytest.approx(
            np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()
        )
    team = np.loadtxt(csvs[-2], delimiter=",", skiprows=1)
    assert len(team) == sum(
        len(np.loadtxt(c, delimiter=",", skiprows=1, ndmin=2)) for c in csvs[:-2]
    )


def test_stated_distance_duration_and_count(local_run, tmp_path):
    export_missions(local_run, "qgc-plan", tmp_path / "o", origin=ORIGIN, altitude=5)
    manifest = json.loads((tmp_path / "o" / MANIFEST).read_text())
    res = gv.SearchResult.load(local_run / "result.nc")
    for a, stats in enumerate(manifest["agents"]):
        plan = json.loads((tmp_path / "o" / f"agent_{a}.plan").read_text())
        assert plan["gvsearch"] == stats
        assert stats["waypoints"] == len(plan["mission"]["items"]) - 1
        assert stats["distance_m"] <= res.path_length[a] + 1e-9
        assert stats["duration_s"] == pytest.approx(stats["distance_m"] / stats["speed_mps"])
    # Agent 0's own speed, then the control law's max_speed for agent 1.
    assert [s["speed_mps"] for s in manifest["agents"]] == [3.0, 4.0]
    assert [s["altitude_m"] for s in manifest["agents"]] == [5.0, 42.5]


def test_speed_from_the_run_without_a_scenario(geo_run, tmp_path):
    export_missions(geo_run, "geojson", tmp_path / "o")
    res = gv.SearchResult.load(geo_run / "result.nc")
    stats = json.loads((tmp_path / "o" / MANIFEST).read_text())["agents"]
    for a, s in enumerate(stats):
        assert s["speed_source"] == "run"
        assert s["speed_mps"] == pytest.approx(res.path_length[a] / res.time[-1])
    assert stats[2]["waypoints"] == 1 and stats[2]["distance_m"] == 0


def test_endurance_warns_per_agent(local_run, tmp_path):
    with pytest.warns(ExportWarning, match="endurance") as caught:
        export_missions(local_run, "nav2", tmp_path / "o", endurance=1e-3)
    assert len(caught) == 2
    stats = json.loads((tmp_path / "o" / MANIFEST).read_text())["agents"]
    long_enough = max(s["duration_s"] for s in stats) + 1
    with warnings.catch_warnings():
        warnings.simplefilter("error", ExportWarning)
        export_missions(local_run, "nav2", tmp_path / "p", endurance=long_enough)


# ------------------------------------------------------------------ bad input


def _nothing_written(out):
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if p.name.endswith(".partial")]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"fmt": "wpl", "altitude": 10}, "no geographic reference"),
        ({"fmt": "gpx", "altitude": 10, "origin": ORIGIN}, "--format must be one of"),
        ({"fmt": "wpl", "altitude": -1, "origin": ORIGIN}, "--altitude"),
        ({"fmt": "kml", "origin": ORIGIN}, "needs an altitude"),
        ({"fmt": "csv", "altitude": 1, "origin": (95.0, 8.0)}, "latitude"),
        ({"fmt": "csv", "altitude": 1, "origin": ORIGIN, "tolerance": -2}, "--tolerance"),
    ],
)
def test_bad_input_is_refused_and_writes_nothing(local_run, tmp_path, kwargs, message):
    out = tmp_path / "o"
    fmt = kwargs.pop("fmt")
    with pytest.raises(ExportError, match=message):
        export_missions(local_run, fmt, out, **kwargs)
    _nothing_written(out)


def test_origin_on_a_georeferenced_run_is_refused(geo_run, tmp_path):
    with pytest.raises(ExportError, match="already georeferenced"):
        export_missions(geo_run, "geojson", tmp_path / "o", origin=ORIGIN)


def test_scenario_altitude_below_zero_is_refused(local_run, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    for name in ("result.nc", "summary.json"):
        (run / name).write_bytes((local_run / name).read_bytes())
    (run / "scenario.toml").write_text("[[agents]]\naltitude = -4\n[[agents]]\n")
    with pytest.raises(ExportError, match=r"agents\[0\]\.altitude.*-4"):
        export_missions(run, "wpl", tmp_path / "o", origin=ORIGIN, altitude=3)
    _nothing_written(tmp_path / "o")


def test_out_with_other_files_is_left_alone(local_run, tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    opts = {"origin": ORIGIN, "altitude": 10}
    with pytest.raises(ExportError, match="not empty"):
        export_missions(local_run, "qgc-plan", out, **opts)
    assert {p.name for p in out.iterdir()} == {"notes.txt"}
    # --overwrite replaces gvsearch's own files only, and drops its stale ones.
    export_missions(local_run, "qgc-plan", out, overwrite=True, **opts)
    export_missions(local_run, "csv", out, overwrite=True, **opts)
    names = {p.name for p in out.iterdir()}
    assert names == {"notes.txt", MANIFEST, "agent_0.csv", "agent_1.csv", "team.csv"}
    assert (out / "notes.txt").read_text() == "mine"
    # A file gvsearch did not write is never replaced, even with --overwrite.
    (out / "agent_0.waypoints").write_text("not ours")
    with pytest.raises(ExportError, match="not written by gvsearch"):
        export_missions(local_run, "wpl", out, overwrite=True, **opts)
    assert (out / "agent_0.waypoints").read_text() == "not ours"
    assert (out / "agent_0.csv").is_file()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".partial")]


def test_cli_export(local_run, tmp_path):
    runner = CliRunner()
    out = tmp_path / "o"
    args = ["export", str(local_run), "--format", "geojson", "--out", str(out)]
    r = runner.invoke(app, args)
    assert r.exit_code == 2 and "--origin" in r.output
    r = runner.invoke(app, [*args, "--origin", "47.3977,8.5456", "--endurance", "0.001"])
    assert r.exit_code == 0, r.output
    assert "warning" in r.output and str(out / "agent_0.geojson") in r.output
    r = runner.invoke(app, [*args, "--origin", "47.3977;8.5456", "--overwrite"])
    assert r.exit_code == 2 and "LAT,LON" in r.output


# ------------------------------------------------------------------ thinning property


@st.composite
def areas_with_paths(draw):
    """A random star-shaped area with random round keep-outs, and a random walk in it."""
    n = draw(st.integers(5, 12))
    radii = draw(st.lists(st.floats(40, 100), min_size=n, max_size=n))
    angles = (
        np.sort(np.array(draw(st.lists(st.floats(0, 1), min_size=n, max_size=n, unique=True))))
        * 2
        * np.pi
    )
    area = Polygon(np.column_stack([np.cos(angles), np.sin(angles)]) * np.array(radii)[:, None])
    if not area.is_valid or area.area < 100:
        area = area.buffer(0) if area.buffer(0).area >= 100 else Point(0, 0).buffer(50)
    holes = []
    for cx, cy, r in draw(
        st.lists(st.tuples(st.floats(-80, 80), st.floats(-80, 80), st.floats(3, 15)), max_size=4)
    ):
        h = Point(cx, cy).buffer(r, 8)
        if area.contains(h.buffer(2)) and not any(h.buffer(2).intersects(o) for o in holes):
            holes.append(h)
    allowed = area.difference(shapely.union_all(holes)) if holes else area
    inner = allowed.buffer(-1e-6)
    start = shapely.get_coordinates(inner.representative_point())[0]
    pts = [start]
    for dx, dy in draw(
        st.lists(st.tuples(st.floats(-20, 20), st.floats(-20, 20)), min_size=1, max_size=60)
    ):
        nxt = pts[-1] + (dx, dy)
        if np.hypot(dx, dy) > 1e-3 and inner.covers(LineString([pts[-1], nxt])):
            pts.append(nxt)
    pts = np.array(pts)
    keep = np.array(draw(st.lists(st.booleans(), min_size=len(pts), max_size=len(pts))))
    return allowed, pts, keep, draw(st.floats(0, 200))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(areas_with_paths())
def test_thinned_path_stays_in_area_keeps_searches_and_tolerance(case):
    allowed, pts, keep, tolerance = case
    index, outside = thin_path(pts, tolerance=tolerance, keep=keep, allowed=allowed)
    assert outside == []
    assert index[0] == 0 and index[-1] == len(pts) - 1
    assert np.all(np.diff(index) > 0)
    assert set(np.flatnonzero(keep)) <= set(index.tolist())
    for i, j in itertools.pairwise(index):
        seg = LineString(pts[[i, j]]) if not np.array_equal(pts[i], pts[j]) else Point(pts[i])
        assert allowed.covers(seg)
        # Every dropped vertex lies within the tolerance of the segment replacing it.
        for k in range(i + 1, j):
            assert seg.distance(Point(pts[k])) <= tolerance + 1e-9
    for k in index:
        assert allowed.covers(Point(pts[k]))
