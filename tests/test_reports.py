"""HTML reports (gvsearch.reports): built from real run, sweep and comparison folders and
opened in headless Chromium, offline."""

from __future__ import annotations

import base64
import csv
import io
import json
import math
import os
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

import gvsearch as gv
from gvsearch.cli import app
from gvsearch.runs import write_run

pytest.importorskip("plotly")

from gvsearch.reports import REPORT, ReportError, write_report
from gvsearch.reports._figures import MAX_CELLS, MAX_FRAMES
from gvsearch.reports._read import read_run
from gvsearch.reports._team import team_rows

EXAMPLES = Path(__file__).parent.parent / "examples"
CHROMIUM = Path("/usr/bin/chromium")
runner = CliRunner()


def small_scenario(tmp: Path, example: str, cells: int, max_time: int) -> Path:
    text = (EXAMPLES / example).read_text()
    text = text.replace("cells = [200, 200]", f"cells = [{cells}, {cells}]")
    text = text.replace("max_time = 500", f"max_time = {max_time}")
    out = tmp / example
    out.write_text(text)
    return out


def run_folder(tmp: Path, example: str, name: str, *, cells=30, max_time=80) -> Path:
    out = tmp / name
    scen = small_scenario(tmp, example, cells, max_time)
    r = runner.invoke(app, ["run", str(scen), "--out", str(out), "--quiet", "--no-figures"])
    assert r.exit_code == 0, r.output
    return out


@pytest.fixture(scope="module")
def hsds_run(tmp_path_factory) -> Path:
    """The paper's Case 1 under HSDS on 30 x 30 cells: more instants than the slider shows."""
    out = run_folder(tmp_path_factory.mktemp("hsds"), "paper_case1_hsds.toml", "run")
    assert json.loads((out / "summary.json").read_text())["time_steps"] + 1 > MAX_FRAMES
    return out


@pytest.fixture(scope="module")
def comparison(tmp_path_factory) -> Path:
    """A comparison folder as `gvsearch compare` writes it: compare.csv (with intervals)
    and one run folder per strategy."""
    root = tmp_path_factory.mktemp("compare")
    rows = []
    for strategy in ("hsds", "hcds"):
        out = run_folder(root, f"paper_case1_{strategy}.toml", strategy, cells=24, max_time=60)
        s = json.loads((out / "summary.json").read_text())
        run = read_run(out)
        pos = run.headline["pos_final"]
        rows.append(
            {
                "strategy": strategy,
                "pos_final": pos,
                "pos_final_lo": pos - 0.01,
                "pos_final_hi": min(1.0, pos + 0.01),
                "t50": run.headline["t50"],
                "t90": run.headline["t90"],
                "expected_time_to_find": float(np.trapezoid(1 - run.pos, run.time)),
                "distance": float(np.sum(s["path_length"])),
                "searches": s["n_searches"],
            }
        )
    with (root / "compare.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return root


@pytest.fixture(scope="module")
def sweep_folder(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("sweep")
    spec = root / "sweep.toml"
    spec.write_text(
        """
[base]
domain = { lower = [0.0, 0.0], upper = [10.0, 10.0], cells = [20, 20] }
agents = { count = 2, k = [0.6, 0.9], alpha = [0.05, 0.4] }
strategy = { name = "hsds", tolerance = 0.2, target = 0.1, max_time = 40 }

[sweep]
replicates = 2
seed = 7

[sweep.grid]
"strategy.name" = ["hsds", "hcds"]
"agents.count" = [2, 3]
"""
    )
    gv.sweep(spec, root / "out", workers=1)
    return root / "out"


def geo_folder(run: Path, dest: Path) -> Path:
    """A copy of ``run`` turned into a geographic run: summary.json's "geo", lon/lat in
    trajectories.csv and area.geojson, as the geographic runs of gvsearch write them."""
    shutil.copytree(run, dest)
    lat0, lon0 = 46.5, 7.9
    summary = json.loads((dest / "summary.json").read_text())
    e0, n0 = 400000.0, 5150000.0
    summary["geo"] = {"crs": "EPSG:32632", "origin": [e0, n0]}
    (dest / "summary.json").write_text(json.dumps(summary))
    # Degrees per metre near (lat0, lon0): enough for a fixture drawn as it is given.
    dlat, dlon = 1 / 111_320, 1 / (111_320 * math.cos(math.radians(lat0)))

    def lonlat(x: float, y: float) -> list[float]:
        return [lon0 + x * 100 * dlon, lat0 + y * 100 * dlat]

    with (dest / "trajectories.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    with (dest / "trajectories.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=[*rows[0], "lon", "lat"])
        w.writeheader()
        for r in rows:
            r["lon"], r["lat"] = lonlat(float(r["x"]), float(r["y"]))
            w.writerow(r)
    square = [lonlat(0, 0), lonlat(10, 0), lonlat(10, 10), lonlat(0, 10), lonlat(0, 0)]
    hole = [lonlat(6, 6), lonlat(8, 6), lonlat(8, 8), lonlat(6, 8), lonlat(6, 6)]
    area = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"role": "area"},
                "geometry": {"type": "Polygon", "coordinates": [square, hole[::-1]]},
            },
            {
                "type": "Feature",
                "properties": {"role": "keep_out"},
                "geometry": {"type": "MultiPolygon", "coordinates": [[hole]]},
            },
        ],
    }
    (dest / "area.geojson").write_text(json.dumps(area))
    return dest


# ---------------------------------------------------------------------- the browser


@pytest.fixture(scope="module")
def browser():
    """Debian's Chromium under Playwright; skipped when either is missing, except in CI
    (``GVSEARCH_REQUIRE_BROWSER=1``, which .ci/run sets) where that is a failure."""
    missing = None
    try:
        from playwright import sync_api
    except ImportError:
        missing = "playwright is not installed (pip install '.[test]')"
    if missing is None and not CHROMIUM.is_file():
        missing = f"{CHROMIUM} is missing (apt-get install chromium)"
    if missing is not None:
        if os.environ.get("GVSEARCH_REQUIRE_BROWSER"):
            pytest.fail(missing)
        pytest.skip(missing)
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(
            executable_path=str(CHROMIUM),
            args=[
                "--no-sandbox",
                "--disable-gpu",
                "--disable-background-networking",
                "--disable-component-update",
                "--no-first-run",
            ],
        )
        yield b
        b.close()


class Opened:
    """A report loaded in a fresh page, with what it logged and asked the network for."""

    def __init__(self, browser, path: Path, *, allow: str | None = None) -> None:
        self.errors: list[str] = []
        self.requests: list[str] = []
        self.context = browser.new_context(viewport={"width": 1280, "height": 900})
        self.page = self.context.new_page()
        self.page.on("console", lambda m: m.type == "error" and self.errors.append(m.text))
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.on("requestfailed", lambda r: self.errors.append(f"failed: {r.url}"))

        def route(r):
            url = r.request.url
            if url.startswith("file:"):
                r.continue_()
            elif allow is not None and url.startswith(allow):
                r.fulfill(status=200, content_type="image/png", body=PNG_TILE)
            else:
                r.abort()

        self.context.route("**/*", route)
        self.page.on("request", lambda r: self.requests.append(r.url))
        self.page.goto(path.resolve().as_uri())
        self.page.wait_for_function(
            "Array.from(document.querySelectorAll('.figure .plotly-graph-div'))"
            ".every(d => d.classList.contains('js-plotly-plot') && d._fullLayout)"
        )

    def foreign_requests(self) -> list[str]:
        return [u for u in self.requests if not u.startswith(("file:", "data:", "blob:"))]

    def figures(self) -> dict[str, dict]:
        """Per figure: its traces by type, and what of them is drawn in the page."""
        return self.page.evaluate(
            """Object.fromEntries(Array.from(document.querySelectorAll('.figure')).map(f => {
                const gd = f.querySelector('.plotly-graph-div');
                const svg = gd.querySelector('svg.main-svg');
                return [f.dataset.figure, {
                    width: svg ? svg.getBoundingClientRect().width : 0,
                    scatter: gd._fullData.filter(t => t.type === 'scatter' && t.visible === true
                        && t.x.length > 0).length,
                    heatmap: gd._fullData.filter(t => t.type === 'heatmap' && t.visible === true)
                        .length,
                    bar: gd._fullData.filter(t => t.type === 'bar').length,
                    drawnScatter: gd.querySelectorAll('.scatterlayer .trace').length,
                    drawnHeatmap: gd.querySelectorAll('.heatmaplayer image, .imagelayer image,'
                        + ' g.hm image').length,
                    drawnBar: gd.querySelectorAll('.barlayer .trace').length,
                }];
            }))"""
        )

    def agents_drawn(self, name: str) -> list[str]:
        """Screen positions of the agent markers of figure ``name``."""
        return self.page.evaluate(
            f"""(() => {{
                const gd = document.getElementById('fig-{name}');
                const i = gd.data.findIndex(t => t.name === 'agents');
                const trace = gd.querySelectorAll('.scatterlayer .trace')[i
                    - gd.data.slice(0, i).filter(t => t.type !== 'scatter').length];
                return Array.from(trace.querySelectorAll('path.point'))
                    .map(p => p.getAttribute('transform'));
            }})()"""
        )

    def close(self) -> None:
        self.context.close()


def _tile_png() -> bytes:
    """A 256 x 256 PNG, served for map tiles."""
    from PIL import Image

    buf = io.BytesIO()
    Image.new("RGB", (256, 256), (200, 220, 200)).save(buf, format="PNG")
    return buf.getvalue()


PNG_TILE = _tile_png()


def check_rendered(opened: Opened, expected: set[str]) -> dict[str, dict]:
    figs = opened.figures()
    assert set(figs) == expected
    for name, f in figs.items():
        assert f["width"] > 100, name
        assert f["drawnScatter"] == f["scatter"], (name, f)
        assert f["drawnHeatmap"] == f["heatmap"], (name, f)
        assert f["drawnBar"] == f["bar"], (name, f)
    assert opened.errors == []
    assert opened.foreign_requests() == []
    return figs


def slide_to_end(opened: Opened, name: str) -> None:
    slider = opened.page.locator(f"#slider-{name}")
    slider.focus()
    opened.page.keyboard.press("End")
    opened.page.wait_for_function(
        f"document.getElementById('label-{name}').textContent"
        f" === document.getElementById('frames-{name}') && true"
        f" || JSON.parse(document.getElementById('frames-{name}').textContent).titles.at(-1)"
        f" === document.getElementById('label-{name}').textContent"
    )
    opened.page.wait_for_timeout(200)


# ---------------------------------------------------------------------- run reports


def test_run_report_opens_offline_and_its_slider_moves_the_agents(hsds_run, browser, tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(hsds_run, folder)
    path = write_report(folder)
    assert path == folder / REPORT
    html = path.read_text(encoding="utf-8")
    assert "<script src=" not in html and "<link" not in html
    opened = Opened(browser, path)
    try:
        figs = check_rendered(opened, {"pos", "trajectories"})
        assert figs["trajectories"]["heatmap"] == 1
        slider = opened.page.locator("#slider-trajectories")
        assert int(slider.get_attribute("max")) == MAX_FRAMES - 1
        before = opened.agents_drawn("trajectories")
        assert len(before) == 4
        slide_to_end(opened, "trajectories")
        after = opened.agents_drawn("trajectories")
        assert len(after) == 4 and all(a != b for a, b in zip(after, before))
        final = read_run(folder)
        assert (
            opened.page.locator("#label-trajectories")
            .text_content()
            .startswith(f"t = {final.time[-1]:g}")
        )
        shot = tmp_path / "report.png"
        opened.page.screenshot(path=str(shot), full_page=True)
        assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert opened.errors == [] and opened.foreign_requests() == []
    finally:
        opened.close()


def test_geographic_run_gets_a_lon_lat_map(hsds_run, browser, tmp_path):
    folder = geo_folder(hsds_run, tmp_path / "geo")
    opened = Opened(browser, write_report(folder))
    try:
        figs = check_rendered(opened, {"pos", "trajectories", "map"})
        types = opened.page.evaluate(
            "Array.from(new Set(document.getElementById('fig-map')._fullData.map(t => t.type)))"
        )
        assert types == ["scatter"]  # a plain plot, no map library, no tiles
        # Two area features (the outline, one keep-out), 4 paths, the final positions.
        assert figs["map"]["scatter"] == 2 + 4 + 1
        lon = opened.page.evaluate(
            "Array.from(document.getElementById('fig-map')._fullData"
            ".find(t => t.name === 'agent 0').x)"
        )
        expected = np.loadtxt(folder / "trajectories.csv", delimiter=",", skiprows=1)
        header = (folder / "trajectories.csv").read_text().splitlines()[0].split(",")
        mine = expected[expected[:, header.index("agent")] == 0][:, header.index("lon")]
        np.testing.assert_allclose(np.asarray(lon, float), mine)
    finally:
        opened.close()


def test_tiles_are_the_only_thing_fetched_and_only_when_asked(hsds_run, browser, tmp_path):
    folder = geo_folder(hsds_run, tmp_path / "geo")
    server = "http://tiles.invalid/"
    opened = Opened(browser, write_report(folder, tiles=server + "{z}/{x}/{y}.png"), allow=server)
    try:
        types = opened.page.evaluate(
            "Array.from(new Set(document.getElementById('fig-map')._fullData.map(t => t.type)))"
        )
        assert types == ["scattermap"]
        opened.page.wait_for_function(
            "document.querySelector('#fig-map canvas.maplibregl-canvas') !== null"
        )
        opened.page.wait_for_timeout(1500)
        foreign = opened.foreign_requests()
        assert foreign and all(u.startswith(server) for u in foreign)
        assert opened.errors == []
    finally:
        opened.close()
    with pytest.raises(ReportError, match="tiles"):
        write_report(folder, tiles="http://tiles.invalid/tile.png")


def test_pos_comes_from_the_pos_column_or_from_the_mean_uncertainty(hsds_run, tmp_path):
    run = read_run(hsds_run)
    m = run.mean_uncertainty
    np.testing.assert_allclose(run.pos, 1 - m / m[0])
    # The sum of phi over equal cells is the mean times the cell count.
    res = run.result
    at_snapshots = np.searchsorted(res.time, res.snapshot_time)
    sums = res.phi_snapshots.astype(np.float64).sum(axis=(1, 2))
    np.testing.assert_allclose(run.pos[at_snapshots], 1 - sums / sums[0], atol=1e-6)
    assert run.headline["t50"] == float(run.time[np.flatnonzero(run.pos >= 0.5)[0]])

    folder = tmp_path / "with_pos"
    shutil.copytree(hsds_run, folder)
    rows = list(csv.reader((folder / "uncertainty.csv").open()))
    given = np.linspace(0, 0.8, len(rows) - 1)  # deliberately not 1 - m/m0
    # Runs write a pos column now; put these values in it (or add it, for old folders).
    header = rows[0] if "pos" in rows[0] else [*rows[0], "pos"]
    col = header.index("pos")
    with (folder / "uncertainty.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for r, p in zip(rows[1:], given):
            r = r + [""] * (len(header) - len(r))
            r[col] = repr(float(p))
            w.writerow(r)
    summary = json.loads((folder / "summary.json").read_text())
    summary |= {"pos_final": 0.8, "t50": None, "t90": None, "pos_share": [0.1, 0.2, 0.3, 0.2]}
    (folder / "summary.json").write_text(json.dumps(summary))
    again = read_run(folder)
    np.testing.assert_array_equal(again.pos, given)
    assert again.headline["pos_final"] == 0.8 and again.headline["t50"] is None
    rows = team_rows(again.result, again.scenario, again.summary)
    assert [r.pos_share for r in rows] == [0.1, 0.2, 0.3, 0.2]
    html = write_report(folder).read_text(encoding="utf-8")
    assert '<div class="value">0.800</div><div class="label">POS at the horizon' in html


def test_team_shares_of_pos_add_up_and_follow_the_search_update(hsds_run):
    run = read_run(hsds_run)
    res = run.result
    rows = team_rows(res, run.scenario, {})
    shares = np.array([r.pos_share for r in rows])
    assert np.all(shares >= 0)
    assert shares.sum() == pytest.approx(run.pos[-1], abs=1e-5)
    np.testing.assert_allclose([r.distance for r in rows], res.path_length)
    # The split relies on each search acting at that instant's positions: check it.
    i = int(np.flatnonzero(res.searched)[0])
    t = res.time[i]
    before = res.phi_snapshots[np.flatnonzero(res.snapshot_time < t)[-1]].astype(np.float64)
    after = res.phi_snapshots[np.flatnonzero(res.snapshot_time == t)[-1]]
    np.testing.assert_allclose(
        gv.search(res.grid, res.positions[i], res.sensors, before), after, rtol=1e-6
    )


def test_a_3d_run_is_drawn_projected(tmp_path, browser):
    grid = gv.Grid([0, 0, 0], [6, 6, 3], [12, 12, 6])
    res = gv.simulate(
        grid,
        np.array([[1.0, 1.0, 1.0], [1.5, 1.0, 2.0]]),
        [gv.GaussianSensor(0.8, 0.3), gv.GaussianSensor(0.7, 0.1)],
        grid.uniform(),
        strategy="hcds",
        target=0.2,
        max_time=20,
    )
    folder = write_run(res, None, tmp_path / "run3d", figures=False)
    opened = Opened(browser, write_report(folder))
    try:
        figs = check_rendered(opened, {"pos", "trajectories"})
        assert figs["trajectories"]["heatmap"] == 0
        before = opened.agents_drawn("trajectories")
        slide_to_end(opened, "trajectories")
        assert opened.agents_drawn("trajectories") != before
    finally:
        opened.close()


# ---------------------------------------------------------------------- sweeps, comparisons


def test_sweep_report(sweep_folder, browser, tmp_path):
    opened = Opened(browser, write_report(sweep_folder))
    try:
        check_rendered(opened, {"time-to-target", "searches-to-target"})
        cells = opened.page.locator("table td").all_text_contents()
        reached = [c for c in cells if c.endswith(" of 2 runs")]
        assert len(reached) == 4  # 2 strategies x 2 team sizes, 2 replicates each
        table = pd.concat(
            pd.read_parquet(p) for p in (sweep_folder / "runs.parquet").glob("*.parquet")
        )
        total = sum(int(c.split()[0]) for c in reached)
        assert total == int(np.isfinite(table["time_to_target"]).sum())
        opened.page.screenshot(path=str(tmp_path / "sweep.png"), full_page=True)
    finally:
        opened.close()


def test_comparison_report(comparison, browser, tmp_path):
    opened = Opened(browser, write_report(comparison))
    try:
        expected = {"strategies-pos", "side-by-side"}
        expected |= {f"s{i}-{n}" for i in (0, 1) for n in ("pos", "trajectories")}
        figs = check_rendered(opened, expected)
        assert figs["strategies-pos"]["scatter"] == 2
        assert figs["side-by-side"]["heatmap"] == 2
        first_row = opened.page.locator("table").first.locator("tbody tr").first
        assert first_row.locator("td").first.text_content() == "hsds"
        assert "[" in first_row.locator("td").nth(1).text_content()  # the interval
        before = opened.agents_drawn("s1-trajectories")
        slide_to_end(opened, "s1-trajectories")
        assert opened.agents_drawn("s1-trajectories") != before
        opened.page.screenshot(path=str(tmp_path / "compare.png"), full_page=True)
    finally:
        opened.close()


# ---------------------------------------------------------------------- bad input


def test_a_folder_of_nothing_known_is_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(ReportError, match="not a run, sweep or comparison folder"):
        write_report(tmp_path)
    assert not (tmp_path / REPORT).exists()
    with pytest.raises(ReportError, match="is not a folder"):
        write_report(tmp_path / "absent")


def truncate(path: Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


@pytest.mark.parametrize(
    ("damage", "named"),
    [
        (lambda f: truncate(f / "summary.json"), "summary.json"),
        (lambda f: truncate(f / "result.nc"), "result.nc"),
        (lambda f: (f / "result.nc").unlink(), "result.nc is missing"),
        (lambda f: (f / "uncertainty.csv").unlink(), "uncertainty.csv is missing"),
        (lambda f: truncate(f / "uncertainty.csv", 0.3), "uncertainty.csv"),
        (lambda f: (f / "uncertainty.csv").write_text("time,mean\n1,2\n"), "uncertainty.csv"),
    ],
    ids=["summary-cut", "nc-cut", "nc-missing", "csv-missing", "csv-cut", "csv-columns"],
)
def test_damaged_run_folders_name_the_file_and_keep_the_old_report(
    hsds_run, tmp_path, damage, named
):
    folder = tmp_path / "run"
    shutil.copytree(hsds_run, folder)
    (folder / REPORT).write_text("the old report")
    damage(folder)
    with pytest.raises(ReportError, match=named.replace(".", r"\.")):
        write_report(folder)
    assert (folder / REPORT).read_text() == "the old report"
    # No temporary left behind (the run's own manifest is not one).
    hidden = [p.name for p in folder.iterdir() if p.name.startswith(".")]
    assert [h for h in hidden if h != ".gvsearch-manifest.json"] == []


def test_damaged_geo_and_comparison_folders_name_the_file(hsds_run, comparison, tmp_path):
    geo = geo_folder(hsds_run, tmp_path / "geo")
    truncate(geo / "area.geojson")
    with pytest.raises(ReportError, match=r"area\.geojson"):
        write_report(geo)
    comp = tmp_path / "comp"
    shutil.copytree(comparison, comp)
    (comp / REPORT).unlink(missing_ok=True)
    shutil.rmtree(comp / "hcds")
    with pytest.raises(ReportError, match=r"'hcds'.*no run folder hcds/"):
        write_report(comp)
    assert not (comp / REPORT).exists()


def test_cli_report(hsds_run, tmp_path):
    folder = tmp_path / "run"
    shutil.copytree(hsds_run, folder)
    r = runner.invoke(app, ["report", str(folder)])
    assert r.exit_code == 0, r.output
    assert r.output.strip() == str(folder / REPORT)
    assert (folder / REPORT).stat().st_size < 6_000_000
    r = runner.invoke(app, ["report", str(tmp_path / "nothing")])
    assert r.exit_code == 1 and "is not a folder" in r.output


def test_long_fine_runs_are_decimated_to_fit(tmp_path):
    """More instants than the slider shows and more cells than are drawn: the report
    stores MAX_FRAMES positions, densities on MAX_CELLS per side, each distinct one once."""
    grid = gv.Grid.square(10.0, 110)
    res = gv.simulate(
        grid,
        np.array([[1.0, 1.0], [1.5, 1.0], [1.0, 1.5], [1.5, 1.5]]),
        [gv.GaussianSensor(0.8, a) for a in (0.6, 0.08, 0.05, 0.2)],
        grid.uniform(),
        strategy="hsds",
        control=gv.Proportional(0.5),
        tolerance=0.1,
        target=0.05,
        max_time=80,
    )
    assert res.time.size > MAX_FRAMES
    path = write_report(write_run(res, None, tmp_path / "run", figures=False))
    html = path.read_text(encoding="utf-8")
    payload = html.split('<script type="application/json" id="frames-trajectories">')[1]
    frames = json.loads(payload.split("</script>")[0])
    assert len(frames["index"]) == MAX_FRAMES
    assert frames["index"][0] == 0 and frames["index"][-1] == res.time.size - 1
    assert frames["density"]["shape"] == [MAX_CELLS, MAX_CELLS]
    shown = res.search_count[frames["index"]]
    assert len(frames["density"]["levels"]) == len(np.unique(shown))
    assert path.stat().st_size < 7_000_000


def test_cell_boundaries_leave_out_faces_on_the_search_space_edge():
    from gvsearch.reports._figures import _boundaries

    grid = gv.Grid([0.0, 0.0], [4.0, 3.0], (4, 3))
    labels = np.array([[0, 0, -2], [0, 1, -2], [1, 1, -2], [-2, -2, -2]])
    pts = _boundaries(grid, labels)
    faces = pts.reshape(-1, 3, 2)[:, :2]  # each segment: two points and a NaN row
    # Only the faces between agent 0 and agent 1 cells: x = 1 at y in [1, 2], x = 2 at
    # y in [0, 1], y = 1 at x in [1, 2].
    got = sorted(tuple(map(tuple, f.tolist())) for f in faces)
    assert got == [((1.0, 1.0), (1.0, 2.0)), ((1.0, 1.0), (2.0, 1.0)), ((2.0, 0.0), (2.0, 1.0))]


def test_an_area_runs_cell_boundaries_are_its_masked_partitions(tmp_path):
    from gvsearch.core._team import OUTSIDE
    from gvsearch.reports._figures import _boundaries, _coarse, trajectory_figure

    scenario = tmp_path / "lake.toml"
    text = (EXAMPLES / "areas" / "lake_bled.toml").read_text()
    text = text.replace('"lake_bled', f'"{EXAMPLES / "areas"}/lake_bled')
    scenario.write_text(text.replace("max_time = 3000.0", "max_time = 20.0"))
    res = gv.run(scenario, out=tmp_path / "run", figures=False)
    frames = trajectory_figure(read_run(tmp_path / "run")).frames
    coarse, picks = _coarse(res.grid)
    i = frames["index"][-1]
    labels = gv.partition(coarse, res.positions[i], res.sensors).labels
    masked = np.where(res.mask[np.ix_(*picks)], labels, OUTSIDE)
    drawn = base64.b64decode(frames["cells"]["points"][-1])
    assert drawn == _boundaries(coarse, masked).tobytes()
    assert drawn != _boundaries(coarse, labels).tobytes()  # the mask made a difference


def test_run_report_flag_writes_and_lists_the_report(tmp_path):
    from typer.testing import CliRunner

    from gvsearch.cli import app

    scen = tmp_path / "s.toml"
    text = (Path(__file__).parent.parent / "examples" / "paper_case1_hcds.toml").read_text()
    scen.write_text(text.replace("cells = [200, 200]", "cells = [40, 40]"))
    out = tmp_path / "run"
    r = CliRunner().invoke(app, ["run", str(scen), "--out", str(out), "-q", "--report"])
    assert r.exit_code == 0, r.output
    assert (out / "report.html").is_file()
    manifest = json.loads((out / ".gvsearch-manifest.json").read_text())
    assert "report.html" in manifest["files"]
    # An --overwrite replaces gvsearch's report too: it is gvsearch's file.
    r = CliRunner().invoke(app, ["run", str(scen), "--out", str(out), "-q", "--overwrite"])
    assert r.exit_code == 0, r.output
    assert not (out / "report.html").exists()
