"""Search areas: polygons with holes, routed motion, lon/lat, map priors, run folders."""

from __future__ import annotations

import csv
import itertools
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from conftest import resumed

shapely = pytest.importorskip("shapely")
pyproj = pytest.importorskip("pyproj")

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

import gvsearch as gv  # noqa: E402

EXAMPLES = Path(__file__).resolve().parent.parent / "examples" / "areas"
LAKE = EXAMPLES / "lake_bled.geojson"


def _segments_ok(area: gv.Area, holes: list, positions: np.ndarray) -> None:
    """Every recorded position free; no segment between consecutive ones leaves the
    area or touches a hole."""
    n_t, n_a, _ = positions.shape
    flat = positions.reshape(-1, 2)
    assert area.contains(flat).all()
    for a in range(n_a):
        for t in range(n_t - 1):
            p, q = positions[t, a], positions[t + 1, a]
            seg = shapely.Point(p) if np.array_equal(p, q) else shapely.LineString([p, q])
            assert area.geometry.contains(seg), (a, t, p, q)
            for h in holes:
                assert not seg.intersects(h), (a, t, p, q)


@st.composite
def polygons_with_holes(draw: st.DrawFn) -> tuple[list, list]:
    """A star-shaped outline of radius ~100 m and 1-2 small polygonal holes inside."""
    n = draw(st.integers(7, 13))
    radii = draw(st.lists(st.floats(70.0, 100.0), min_size=n, max_size=n))
    jitter = draw(st.lists(st.floats(-0.3, 0.3), min_size=n, max_size=n))
    ang = (np.arange(n) + np.asarray(jitter)) * 2 * np.pi / n
    exterior = np.c_[np.cos(ang), np.sin(ang)] * np.asarray(radii)[:, None]
    holes: list[np.ndarray] = []
    for _ in range(draw(st.integers(1, 2))):
        r = draw(st.floats(8.0, 16.0))
        c = np.array([draw(st.floats(-35.0, 35.0)), draw(st.floats(-35.0, 35.0))])
        if any(np.linalg.norm(c - h.mean(axis=0)) < r + 20.0 for h in holes):
            continue
        k = draw(st.integers(3, 7))
        t = np.arange(k) * 2 * np.pi / k + draw(st.floats(0, 1))
        holes.append(c + r * np.c_[np.cos(t), np.sin(t)])
    return exterior.tolist(), [h.tolist() for h in holes]


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(shape=polygons_with_holes(), seed=st.integers(0, 2**16), n_agents=st.integers(2, 4))
def test_random_areas_keep_agents_free(shape: tuple, seed: int, n_agents: int) -> None:
    exterior, holes = shape
    area = gv.Area.from_polygon(exterior, holes, cell=5.0)
    rng = np.random.default_rng(seed)
    free = area.grid.points()[area.mask.ravel()]
    pos = free[rng.choice(free.shape[0], n_agents, replace=False)]
    team = [
        gv.GaussianSensor.from_range(k=0.8, half_range=h) for h in rng.uniform(8, 30, n_agents)
    ]
    phi0 = area.grid.uniform()
    # Unlimited sensors: every cell of the area is assigned, none outside it.
    part = gv.partition(area, pos, team)
    assert np.array_equal(part.labels >= 0, area.mask)
    assert np.all(part.labels[~area.mask] == -2)
    # The agents' cells hold the whole density of the area, and nothing else.
    phi = area.restrict("phi", phi0 * rng.random(area.grid.shape))
    own = sum(float(phi[part.labels == i].sum()) for i in range(n_agents))
    assert own == pytest.approx(float(phi[area.mask].sum()), rel=1e-12)
    res = gv.simulate(
        area, pos, team, phi0, strategy="hcds", control=gv.Proportional(0.6), max_time=25
    )
    _segments_ok(area, [shapely.Polygon(h) for h in holes], res.positions)
    assert res.mean_uncertainty[-1] < res.mean_uncertainty[0]


def _wall_area() -> tuple[gv.Area, shapely.Polygon]:
    wall = [(95.0, 10.0), (105.0, 10.0), (105.0, 90.0), (95.0, 90.0)]
    outline = [(0.0, 0.0), (200.0, 0.0), (200.0, 100.0), (0.0, 100.0)]
    return gv.Area.from_polygon(outline, [wall], cell=2.0), shapely.Polygon(wall)


def test_move_routes_around_a_wall_and_every_chord_is_free() -> None:
    area, wall = _wall_area()
    start, goal = np.array([[50.0, 50.0]]), np.array([[150.0, 50.0]])
    assert not area._visible(start, goal)[0]
    path = [start[0]]
    for _ in range(40):
        nxt = area.move(path[-1][None], path[-1][None] + [[15.0, 0.0]], toward=goal)[0]
        path.append(nxt)
        if np.allclose(nxt, goal[0]):
            break
    assert np.allclose(path[-1], goal[0])
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert np.all(steps <= 15.0 + 1e-9)  # never faster than the velocity allows
    _segments_ok(area, [wall], np.asarray(path)[:, None, :])
    # The detour goes round an end of the wall (shortest path: within 40 m of an end).
    assert min(abs(p[1] - 50.0) for p in path) < 1.0
    assert max(abs(p[1] - 50.0) for p in path) > 40.0


def test_hcds_crosses_to_density_behind_a_wall() -> None:
    area, wall = _wall_area()
    cx = area.grid.centers()[0]
    phi0 = np.where(cx > 110.0, 1.0, 0.0) * np.ones(area.grid.shape)
    team = [gv.GaussianSensor.from_range(k=0.8, half_range=40.0)]
    res = gv.simulate(
        area,
        [[60.0, 50.0]],
        team,
        phi0,
        strategy="hsds",
        max_time=80,
        max_deploy_steps=5,
        control=gv.Saturated(0.5, 4.0),
    )
    _segments_ok(area, [wall], res.positions)
    assert res.positions[-1, 0, 0] > 105.0
    assert res.mean_uncertainty[-1] < 0.5 * res.mean_uncertainty[0]


def test_area_run_resumes_from_a_checkpoint_identically(tmp_path: Path) -> None:
    area, _ = _wall_area()
    cx = area.grid.centers()[0]
    phi0 = np.where(cx > 110.0, 1.0, 0.2) * np.ones(area.grid.shape)
    team = [gv.GaussianSensor.from_range(k=0.8, half_range=h) for h in (20.0, 30.0)]
    opts = gv.SimulationOptions(strategy="hcds", max_time=30, control=gv.Saturated(0.5, 4.0))

    def fresh() -> gv.Simulation:
        return gv.Simulation(area, [[60.0, 50.0], [40.0, 20.0]], team, phi0, options=opts)

    full = fresh().run()
    res = resumed(fresh, 12, tmp_path / "state.npz")
    assert np.array_equal(res.positions, full.positions)
    assert np.array_equal(res.phi, full.phi)


def test_targets_move_centroids_in_holes_to_the_own_cell() -> None:
    area, _ = _wall_area()
    labels = gv.partition(
        area, [[50.0, 50.0], [150.0, 50.0]], [gv.GaussianSensor(0.8, 0.01)] * 2
    ).labels
    t = area.targets([[99.0, 50.0], [30.0, 30.0]], labels)
    assert area.contains(t).all()
    assert np.allclose(t[1], [30.0, 30.0])  # free centroids stay
    own = area.grid.points()[(labels == 0).ravel()]
    best = own[np.argmin(np.linalg.norm(own - [99.0, 50.0], axis=1))]
    assert np.allclose(t[0], best)


def test_project_gives_nearest_free_point() -> None:
    area, _ = _wall_area()
    p = area.project([[99.0, 50.0], [-10.0, 50.0], [20.0, 20.0]])
    assert area.contains(p).all()
    assert p[0] == pytest.approx([95.0, 50.0], abs=0.01)
    assert p[1] == pytest.approx([0.0, 50.0], abs=0.01)
    assert p[2].tolist() == [20.0, 20.0]


def test_lake_area_matches_polygon_and_geodesic_area() -> None:
    area = gv.Area.from_geojson(LAKE, cell=15.0)
    assert area.geo["crs"] == "EPSG:32633"  # UTM 33N holds Bled (14.1 E)
    cells = shapely.box(*[c.ravel() for c in _cell_corners(area)])
    boundary = int(np.count_nonzero(shapely.intersects(cells, area.geometry.boundary)))
    cell_area = area.cell**2
    assert abs(area.n_cells * cell_area - area.geometry.area) <= boundary * cell_area
    assert area.volume == area.n_cells * cell_area
    geodesic = area.geodesic_area
    assert abs(area.geometry.area - geodesic) / geodesic < 0.005
    # The local frame is projected metres minus the origin.
    lonlat = np.array([[14.0940, 46.3620]])
    xy = area.from_lonlat(lonlat)
    e, n = pyproj.Transformer.from_crs("EPSG:4326", "EPSG:32633", always_xy=True).transform(
        14.0940, 46.3620
    )
    assert xy[0] == pytest.approx([e - area.geo["origin"][0], n - area.geo["origin"][1]])
    assert area.to_lonlat(xy) == pytest.approx(lonlat)


def _cell_corners(area: gv.Area) -> tuple[np.ndarray, ...]:
    (x0, y0), h = area.grid.lower, area.cell
    i, j = np.indices(area.grid.shape)
    return x0 + i * h, y0 + j * h, x0 + (i + 1) * h, y0 + (j + 1) * h


def test_sensor_from_range() -> None:
    s = gv.GaussianSensor.from_range(k=0.9, half_range=40.0)
    assert s.effectiveness(40.0) == pytest.approx(0.45)
    assert s.alpha == pytest.approx(math.log(2) / 1600)
    with pytest.raises(ValueError, match="half_range"):
        gv.GaussianSensor.from_range(k=0.9, half_range=-1.0)


# ---------------------------------------------------------------------- scenarios


def _copy_example(tmp_path: Path, name: str) -> Path:
    shutil.copytree(EXAMPLES, tmp_path, dirs_exist_ok=True)
    return tmp_path / f"{name}.toml"


def _edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new))


def test_lake_run_folder_round_trips(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    sc = gv.load_scenario(EXAMPLES / "lake_bled.toml")
    area = sc.space()
    out = tmp_path / "run"
    res = gv.run(sc, out=out, max_time=40.0)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["geo"] == area.geo
    # trajectories.csv: lon, lat of each local position.
    with (out / "trajectories.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    xy = np.array([[float(r["x"]), float(r["y"])] for r in rows])
    ll = np.array([[float(r["lon"]), float(r["lat"])] for r in rows])
    assert np.allclose(area.to_lonlat(xy), ll, atol=1e-9)
    assert ll[0] == pytest.approx([14.1045, 46.3625], abs=1e-9)
    # area.geojson: RFC 7946 lon/lat with roles, and it reads back as the same area.
    doc = json.loads((out / "area.geojson").read_text())
    roles = [f["properties"]["role"] for f in doc["features"]]
    assert roles == ["area", "keep_out", "keep_out"]
    back = gv.Area.from_geojson(out / "area.geojson", cell=15.0)
    assert back.geo == area.geo
    assert np.array_equal(back.mask, area.mask)
    exterior = doc["features"][0]["geometry"]["coordinates"][0]
    assert shapely.LinearRing(exterior).is_ccw  # RFC 7946: exterior rings counterclockwise
    # result.nc: mask and projection.
    loaded = gv.SearchResult.load(out / "result.nc")
    assert np.array_equal(loaded.mask, area.mask)
    assert loaded.geo == area.geo
    import xarray as xr

    with xr.open_dataset(out / "result.nc", engine="h5netcdf") as ds:
        assert pyproj.CRS(ds["spatial_ref"].attrs["crs_wkt"]) == pyproj.CRS("EPSG:32633")
    # The resolved scenario reruns the same experiment.
    again = gv.load_scenario(out / "scenario.toml")
    assert np.allclose(again.positions(), sc.positions())
    assert np.array_equal(again.initial_density(), sc.initial_density())
    _segments_ok(area, [k.geometry for k in area.keep_out], res.positions)
    assert (out / "trajectories.png").is_file() and (out / "phi.png").is_file()


@pytest.mark.parametrize("name", ["lake_bled", "uetliberg_forest"])
def test_examples_keep_every_path_in_the_area(name: str) -> None:
    sc = gv.load_scenario(EXAMPLES / f"{name}.toml")
    area = sc.space()
    res = sc.simulation(max_time=300.0).run()
    _segments_ok(area, [k.geometry for k in area.keep_out], res.positions)
    assert res.mean_uncertainty[-1] < res.mean_uncertainty[0]


def test_regions_prior_puts_each_probability_in_its_region() -> None:
    sc = gv.load_scenario(EXAMPLES / "lake_bled.toml")
    area, phi = sc.space(), sc.initial_density()
    ((props, region),) = area.read_features(EXAMPLES / "lake_bled_regions.geojson")
    inside = area.cells_in(region)
    assert phi.max() == 1.0 and np.all(phi[~area.mask] == 0)
    assert phi[inside].sum() / phi[area.mask].sum() == pytest.approx(props["probability"])


def test_rings_prior_puts_each_probability_in_its_ring() -> None:
    sc = gv.load_scenario(EXAMPLES / "uetliberg_forest.toml")
    area, phi = sc.space(), sc.initial_density()
    centre = area.from_lonlat([sc.density.center_lonlat])[0]
    cx, cy = area.grid.centers()
    d = np.hypot(cx - centre[0], cy - centre[1])
    edges = [0.0, *sc.density.radii, np.inf]
    probs = [*sc.density.probabilities, 1 - sum(sc.density.probabilities)]
    total = phi[area.mask].sum()
    rings = [area.mask & (d > lo) & (d <= hi) for lo, hi in itertools.pairwise(edges)]
    # The prior is conditional on the subject being in the area: rings with no cell in
    # it (here: beyond 1500 m) give up their probability.
    present = sum(p for p, r in zip(probs, rings) if r.any())
    assert present < 1
    for ring, p in zip(rings, probs):
        assert phi[ring].sum() / total == pytest.approx(p / present if ring.any() else 0.0)


def test_raster_prior_is_sampled_at_cell_centres(tmp_path: Path) -> None:
    rasterio = pytest.importorskip("rasterio")
    from rasterio.transform import from_origin

    path = _copy_example(tmp_path, "lake_bled")
    # 0.001 degree pixels over the lake; value = column index + 1 (grows eastward).
    data = np.tile(np.arange(1, 41, dtype=np.float32), (20, 1))
    with rasterio.open(
        tmp_path / "prior.tif",
        "w",
        driver="GTiff",
        width=40,
        height=20,
        count=1,
        dtype="float32",
        crs="EPSG:4326",
        transform=from_origin(14.075, 46.370, 0.001, 0.001),
    ) as ds:
        ds.write(data, 1)
    _edit(
        path,
        'kind = "regions"\nfile = "lake_bled_regions.geojson"\nrest = 0.4',
        'kind = "raster"\npath = "prior.tif"',
    )
    sc = gv.load_scenario(path)
    area, phi = sc.space(), sc.initial_density()
    lonlat = area.to_lonlat(area.grid.points())
    col = np.floor((lonlat[:, 0] - 14.075) / 0.001) + 1
    expect = np.where(area.mask.ravel(), col, 0.0).reshape(area.grid.shape)
    assert np.allclose(phi, expect / expect.max())


# ---------------------------------------------------------------------- bad input

BOWTIE = [[14.08, 46.356], [14.106, 46.368], [14.106, 46.356], [14.08, 46.368], [14.08, 46.356]]


SQUARE_SF = [[-122.4, 37.7], [-122.39, 37.7], [-122.39, 37.71], [-122.4, 37.71], [-122.4, 37.7]]


def _area_file(tmp_path: Path, coords: list) -> None:
    doc = {"type": "Polygon", "coordinates": [coords] if coords else []}
    (tmp_path / "lake_bled.geojson").write_text(json.dumps(doc))


def _swap(coords: list) -> list:
    return [[lat, lon] for lon, lat in coords]


BAD = {
    "self_intersecting": (lambda p, t: _area_file(t, BOWTIE), r"area\.file: .*Self-intersection"),
    "empty": (lambda p, t: _area_file(t, []), r"area\.file: .*empty"),
    "swapped": (
        lambda p, t: _area_file(t, _swap(SQUARE_SF)),
        r"area\.file: .*latitude -122.4 .*swapped",
    ),
    "agent_in_keep_out": (
        lambda p, t: _edit(p, "lonlat = [14.1045, 46.3625]", "lonlat = [14.0903, 46.3617]"),
        r"agents\[0\]\.lonlat: \[14.0903, 46.3617\] is inside keep-out zone 'Bled Island'",
    ),
    "agent_outside": (
        lambda p, t: _edit(p, "lonlat = [14.1045, 46.3625]", "lonlat = [14.2, 46.3625]"),
        r"agents\[0\]\.lonlat: \[14.2, 46.3625\] is outside the area",
    ),
    "agent_lonlat_swapped": (
        lambda p, t: _edit(p, "lonlat = [14.1045, 46.3625]", "lonlat = [46.3625, 114.1045]"),
        r"agents\[0\]\.lonlat: latitude 114.1045 is beyond ±90",
    ),
    "cell_too_large": (
        lambda p, t: _edit(p, "cell = 15.0", "cell = 5000.0"),
        r"area\.cell: a cell of 5000 m is larger than the area",
    ),
    "prior_without_mass": (
        lambda p, t: _edit(
            p,
            'kind = "regions"\nfile = "lake_bled_regions.geojson"\nrest = 0.4',
            'kind = "rings"\ncenter_lonlat = [14.2, 46.4]\nradii = [100.0]\nprobabilities = [1.0]',
        ),
        r"density: the prior has no mass inside the area",
    ),
    "ring_without_end": (
        lambda p, t: _edit(
            p,
            'kind = "regions"\nfile = "lake_bled_regions.geojson"\nrest = 0.4',
            'kind = "rings"\ncenter_lonlat = [14.1045, 46.3625]\nradii = [100.0, inf]\n'
            "probabilities = [0.5, 0.3]",
        ),
        r"density\.radii\[1\]: Input should be a finite number \(got inf\)",
    ),
    "region_outside": (
        lambda p, t: (t / "lake_bled_regions.geojson").write_text(
            json.dumps(
                {
                    "type": "FeatureCollection",
                    "features": [
                        {
                            "type": "Feature",
                            "properties": {"probability": 0.5, "name": "far"},
                            "geometry": {
                                "type": "Polygon",
                                "coordinates": [
                                    [[14.2, 46.4], [14.21, 46.4], [14.21, 46.41], [14.2, 46.4]]
                                ],
                            },
                        }
                    ],
                }
            )
        ),
        r"density\.file: feature 0 \(far\) covers no cell of the area",
    ),
    "bad_crs": (
        lambda p, t: _edit(p, 'crs = "auto"', 'crs = "EPSG:4326"'),
        r"area\.crs: must be a projected CRS in metres",
    ),
    "both_alpha_and_range": (
        lambda p, t: _edit(
            p, "k = 0.9, half_range = 40.0 }", "k = 0.9, alpha = 0.1, half_range = 40.0 }"
        ),
        r"agents\[0\]\.sensor.*exactly one of alpha and half_range",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_area_input_names_the_key_and_writes_nothing(tmp_path: Path, case: str) -> None:
    path = _copy_example(tmp_path, "lake_bled")
    change, message = BAD[case]
    change(path, tmp_path)
    out = tmp_path / "out"
    with pytest.raises(gv.ScenarioError, match=message):
        gv.run(path, out=out)
    assert not out.exists()


def test_raster_that_misses_the_area(tmp_path: Path) -> None:
    rasterio = pytest.importorskip("rasterio")
    from rasterio.transform import from_origin

    path = _copy_example(tmp_path, "lake_bled")
    with rasterio.open(
        tmp_path / "far.tif",
        "w",
        driver="GTiff",
        width=4,
        height=4,
        count=1,
        dtype="float32",
        crs="EPSG:4326",
        transform=from_origin(10.0, 50.0, 0.01, 0.01),
    ) as ds:
        ds.write(np.ones((4, 4), dtype=np.float32), 1)
    _edit(
        path,
        'kind = "regions"\nfile = "lake_bled_regions.geojson"\nrest = 0.4',
        'kind = "raster"\npath = "far.tif"',
    )
    with pytest.raises(gv.ScenarioError, match=r"density\.path: the raster .* does not overlap"):
        gv.run(path, out=tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_area_api_errors() -> None:
    with pytest.raises(gv.AreaError, match="exterior is empty"):
        gv.Area.from_polygon([(0, 0), (1, 1), (0, 0)], cell=1.0)
    with pytest.raises(gv.AreaError, match="Self-intersection"):
        gv.Area.from_polygon([(0, 0), (10, 10), (10, 0), (0, 10)], cell=1.0)
    with pytest.raises(gv.AreaError, match="cell: must be a positive"):
        gv.Area.from_polygon([(0, 0), (10, 0), (10, 10)], cell=0.0)
    with pytest.raises(gv.AreaError, match="file not found"):
        gv.Area.from_geojson("no/such/file.geojson")
    with pytest.raises(ValueError, match="not a free point"):
        area, _ = _wall_area()
        gv.simulate(area, [[100.0, 50.0]], [gv.GaussianSensor(0.8, 0.01)], area.grid.uniform())
