"""Occlusion: sensing that does not see through keep-out zones or out of the area."""

from __future__ import annotations

import json
import pickle
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from conftest import resumed

shapely = pytest.importorskip("shapely")

import gvsearch as gv  # noqa: E402
from gvsearch.core._backends import BackendWarning  # noqa: E402
from gvsearch.core._detection import independent_search  # noqa: E402
from gvsearch.core._team import Team  # noqa: E402
from gvsearch.scenarios._scenario import ScenarioError  # noqa: E402
from gvsearch.space._visibility import Sight, line_of_sight  # noqa: E402
from gvsearch.strategies import Greedy  # noqa: E402
from gvsearch.studies import check_targets  # noqa: E402

EXAMPLES = Path(__file__).resolve().parent.parent / "examples" / "areas"

# Occluded passes run on the numpy reference and say so once per process.
pytestmark = pytest.mark.filterwarnings("ignore::gvsearch.core._backends.BackendWarning")


def _random_area(rng: np.random.Generator) -> gv.Area:
    """A star-shaped outline (non-convex) with up to three small polygonal holes."""
    while True:
        n = int(rng.integers(5, 12))
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        rad = rng.uniform(40, 100, n)
        ext = np.c_[100 + rad * np.cos(ang), 100 + rad * np.sin(ang)]
        outline = shapely.Polygon(ext)
        if outline.is_valid:
            break
    holes: list[np.ndarray] = []
    for _ in range(3):
        c, r, m = rng.uniform(50, 150, 2), rng.uniform(3, 12), int(rng.integers(3, 7))
        t = np.sort(rng.uniform(0, 2 * np.pi, m))
        hole = shapely.Polygon(c + r * np.c_[np.cos(t), np.sin(t)])
        apart = all(not hole.buffer(2).intersects(shapely.Polygon(h)) for h in holes)
        if hole.is_valid and outline.buffer(-2).contains(hole) and apart:
            holes.append(np.asarray(hole.exterior.coords))
    return gv.Area.from_polygon(ext, holes, cell=float(rng.uniform(1.5, 4.0)))


def _free_points(rng: np.random.Generator, area: gv.Area, n: int) -> np.ndarray:
    pts: list[np.ndarray] = []
    while len(pts) < n:
        p = rng.uniform(area.grid.lower, area.grid.upper)
        if area.contains(p[None])[0]:
            pts.append(p)
    return np.array(pts)


def _centres(area: gv.Area) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    idx = np.nonzero(area.mask)
    ax = area.grid.axes
    return idx, np.c_[ax[0][idx[0]], ax[1][idx[1]]]


def test_line_of_sight_agrees_with_shapely_away_from_the_boundary() -> None:
    """Raster line of sight against the polygon itself.

    The raster test asks whether the segment crosses a grid cell whose centre is not
    free. A cell's points lie within half its diagonal ``d = 0.71 h`` of its centre, so
    the two answers can differ only where the segment passes within ``d`` of the
    polygon's boundary: a segment inside the area shrunk by ``d`` must be seen, one
    that leaves the area grown by ``d`` hidden (outside the agent's own grid cell,
    which never blocks: agents next to the boundary stand in cells whose centre may not
    be free). The test uses 0.75 h for rounding; the rest may go either way.
    """
    rng = np.random.default_rng(0)
    clear = hidden = unsure = 0
    for _ in range(12):
        area = _random_area(rng)
        pts = _free_points(rng, area, 4)
        vis = line_of_sight(area.grid, area.mask, pts, np.full(4, np.inf))
        assert vis is not None and not vis[:, ~area.mask].any()
        tol = 0.75 * area.cell
        inner, outer = area.geometry.buffer(-tol), area.geometry.buffer(tol)
        idx, q = _centres(area)
        h = area.grid.spacing
        for a, p in enumerate(pts):
            segs = shapely.linestrings(np.stack([np.broadcast_to(p, q.shape), q], axis=1))
            seen = vis[a][idx]
            surely_seen = shapely.contains(inner, segs)
            corner = area.grid.lower + np.floor((p - area.grid.lower) / h) * h
            rest = shapely.difference(segs, shapely.box(*corner, *(corner + h)))
            surely_hidden = ~shapely.is_empty(rest) & ~shapely.covers(outer, rest)
            assert seen[surely_seen].all(), (a, p)
            assert not seen[surely_hidden].any(), (a, p)
            clear += int(surely_seen.sum())
            hidden += int(surely_hidden.sum())
            unsure += int(seen.size - surely_seen.sum() - surely_hidden.sum())
    # Both kinds of cell were checked, and most cells are decided.
    assert hidden > 1000 and clear > 2 * unsure


def test_sight_at_given_cells_is_the_raster() -> None:
    rng = np.random.default_rng(3)
    area = _random_area(rng)
    pts = _free_points(rng, area, 3)
    sight = Sight(area.grid, area.mask)
    full = sight.visible(pts, np.full(3, np.inf))
    assert full is not None
    cells = np.argwhere(area.mask)[rng.choice(area.n_cells, 200, replace=False)]
    assert np.array_equal(sight.sees(pts, cells), full[:, cells[:, 0], cells[:, 1]])


def test_reach_limits_what_is_seen() -> None:
    area = gv.Area.from_polygon(
        [(0, 0), (100, 0), (100, 60), (0, 60)], holes=[[(40, 20), (60, 20), (60, 40)]], cell=2.0
    )
    p = np.array([[10.0, 30.0]])
    vis = area.visibility(p, np.array([25.0]))
    assert vis is not None
    cx, cy = area.grid.centers()
    assert not vis[0][np.hypot(cx - 10, cy - 30) > 25].any()
    assert vis[0][(np.hypot(cx - 10, cy - 30) < 20) & area.mask].all()


def test_an_agent_in_a_boundary_cell_is_not_blind() -> None:
    # The agent's grid cell has its centre in the hole; the open side is still seen.
    area = gv.Area.from_polygon(
        [(0, 0), (40, 0), (40, 40), (0, 40)],
        holes=[[(10, 10), (21.4, 10), (21.4, 30), (10, 30)]],
        cell=2.0,
    )
    p = np.array([[21.7, 20.5]])  # free, in the cell [20, 22] x [20, 22] (centre in the hole)
    assert area.contains(p)[0] and not area.mask[10, 10]
    vis = area.visibility(p, np.array([np.inf]))
    assert vis is not None
    cx, cy = area.grid.centers()
    ahead = (cx > 24) & (np.abs(cy - 21) < 3)
    assert vis[0][ahead & area.mask].all() and ahead.sum() == 8 * 3


def _island() -> gv.Area:
    """A pond with a long island across its middle."""
    return gv.Area.from_polygon(
        [(0, 0), (120, 0), (120, 80), (0, 80)],
        holes=[[(55, 10), (65, 10), (65, 70), (55, 70)]],
        cell=2.0,
    )


def test_cells_behind_the_island_never_go_to_the_agent_across_it() -> None:
    area = _island()
    # Agent 0 is by far the better sensor: without occlusion it wins most of the pond.
    team = [gv.GaussianSensor(0.95, 1e-4), gv.GaussianSensor(0.5, 5e-3)]
    pos = np.array([[20.0, 40.0], [100.0, 40.0]])
    plain = gv.partition(area, pos, team)
    part = gv.partition(area, pos, team, occlusion=True)
    vis = area.visibility(pos, np.full(2, np.inf))
    assert vis is not None
    behind = area.mask & ~vis[0]
    assert np.count_nonzero(plain.labels[behind] == 0) > 100
    assert not np.any(part.labels[behind] == 0)
    assert np.all(part.labels[behind & vis[1]] == 1)
    # Cells no sensor sees are unreached (-1), distinct from the outside (-2).
    nobody = area.mask & ~vis.any(axis=0)
    assert nobody.any() and np.all(part.labels[nobody] == -1)
    assert np.all(part.labels[~area.mask] == -2)
    # Every owned cell is seen by its owner, and its value is the owner's f there.
    own = part.labels >= 0
    assert vis[part.labels[own], *np.nonzero(own)].all()


def test_masses_and_centroids_count_only_what_each_agent_sees() -> None:
    area = _island()
    team = [gv.GaussianSensor(0.9, 1e-3), gv.GaussianSensor(0.9, 1e-3)]
    pos = np.array([[20.0, 40.0], [100.0, 40.0]])
    phi = area.restrict("phi", area.grid.uniform())
    res = gv.voronoi_pass(area, pos, team, phi, occlusion=True)
    labels = res.partition.labels
    cx, cy = np.broadcast_arrays(*area.grid.centers())
    for i, s in enumerate(team):
        mine = labels == i
        r2 = (cx - pos[i, 0]) ** 2 + (cy - pos[i, 1]) ** 2
        w = -phi[mine] * s.dnode_dr2(r2[mine])
        assert res.mass[i] == pytest.approx(w.sum() * area.grid.cell_volume)
        c = np.array([np.sum(w * cx[mine]), np.sum(w * cy[mine])]) / w.sum()
        assert np.allclose(res.centroids[i], c)
    assert res.objective == pytest.approx(
        np.sum(phi[labels >= 0] * res.partition.value[labels >= 0]) * area.grid.cell_volume
    )


@pytest.mark.parametrize("detection", ["owner", "independent"])
def test_phi_never_drops_on_a_cell_its_searchers_cannot_see(detection: str) -> None:
    area = _island()
    team = [
        gv.GaussianSensor(0.9, 2e-3),
        gv.GaussianSensor(0.8, 1e-3),
        gv.GaussianSensor(0.7, 4e-3),
    ]
    opts = gv.SimulationOptions(
        detection=detection, occlusion=True, control=gv.Saturated(0.5, 3.0), max_time=12
    )
    sim = gv.Simulation(
        area, [[10.0, 10.0], [110.0, 70.0], [30.0, 70.0]], team, area.grid.uniform(), options=opts
    )
    checked = 0
    while not sim.done:
        before = sim.phi.copy()
        sim.step()
        vis = sim.visibility()
        assert vis is not None
        dropped = sim.phi < before
        assert np.all(sim.phi <= before)
        assert vis.any(axis=0)[dropped].all()  # someone saw every cell that changed
        if detection == "owner":
            labels = sim.current.partition.labels
            assert np.all(labels[dropped] >= 0)
            assert vis[labels[dropped], *np.nonzero(dropped)].all()
        checked += int(dropped.sum())
    assert checked > 0


def test_independent_rule_multiplies_only_the_sensors_that_see_a_cell() -> None:
    area = _island()
    team = Team([gv.GaussianSensor(0.9, 1e-3), gv.GaussianSensor(0.6, 2e-3)])
    pos = np.array([[20.0, 40.0], [100.0, 40.0]])
    phi = area.restrict("phi", area.grid.uniform())
    vis = area.visibility(pos, np.full(2, np.inf))
    out = independent_search(area.grid, pos, team, phi, vis)
    cx, cy = area.grid.centers()
    expect = phi.copy()
    for i, s in enumerate(team.sensors):
        f = s.effectiveness(np.hypot(cx - pos[i, 0], cy - pos[i, 1]))
        expect *= 1 - np.where(vis[i], f, 0.0)
    assert np.allclose(out, expect)


def _same(a: gv.SearchResult, b: gv.SearchResult) -> None:
    for key in ("positions", "centroids", "mean_uncertainty", "labels", "phi", "objective"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key


@pytest.mark.parametrize("detection", ["owner", "independent"])
def test_occlusion_changes_nothing_in_a_convex_area_or_a_box(detection: str) -> None:
    hexagon = [(50 + 40 * np.cos(t), 50 + 40 * np.sin(t)) for t in np.arange(6) * np.pi / 3]
    area = gv.Area.from_polygon(hexagon, cell=2.0)
    grid = gv.Grid.square(10.0, 40)
    team = [gv.GaussianSensor(0.8, 2e-3), gv.GaussianSensor(0.6, 5e-3, radius=30.0)]
    cases = (
        (area, area.grid, [[30.0, 40.0], [60.0, 60.0]]),
        (grid, grid, [[1.0, 1.0], [8.0, 3.0]]),
    )
    for space, g, pos in cases:
        runs = []
        for occlusion in (False, True):
            with warnings.catch_warnings():
                warnings.simplefilter("error", BackendWarning)  # stays on the compiled kernel
                runs.append(
                    gv.simulate(
                        space,
                        pos,
                        team,
                        g.uniform(),
                        detection=detection,
                        occlusion=occlusion,
                        max_time=15,
                    )
                )
        _same(*runs)
        assert runs[1].settings["occlusion"] is True


def test_greedy_scores_its_moves_by_what_it_would_see() -> None:
    area = _island()
    # Uncertainty only east of the island; the agent is west of it, near its north end,
    # where a step north-east opens the view and a step south-east closes it.
    cx, _ = np.broadcast_arrays(*area.grid.centers())
    phi = np.where(cx > 65, 1.0, 0.0)
    team = [gv.GaussianSensor(0.9, 2e-4), gv.GaussianSensor(0.9, 2e-2)]
    pos = np.array([[48.0, 72.0], [5.0, 5.0]])
    opts = gv.SimulationOptions(
        strategy=Greedy(speed=4.0, directions=8, refine=0), occlusion=True, max_time=1
    )
    sim = gv.Simulation(area, pos, team, phi, options=opts)
    phi = sim.phi.copy()  # the density the step scores its moves on
    chosen = pos + sim.strategy.velocities(sim, sim.state) * opts.dt
    moves = (
        pos[0] + 4.0 * np.c_[np.cos(np.arange(8) * np.pi / 4), np.sin(np.arange(8) * np.pi / 4)]
    )
    cands = np.vstack([pos[:1], area.move(np.repeat(pos[:1], 8, axis=0), moves)])

    def best(occlusion: bool) -> np.ndarray:
        h = [gv.objective(area, [c, pos[1]], team, phi, occlusion=occlusion) for c in cands]
        return cands[int(np.argmax(h))]

    assert np.allclose(chosen[0], best(True))
    assert not np.array_equal(best(True), best(False))  # occlusion changes the choice


def test_options_and_scenarios_validate_occlusion(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="occlusion must be True or False, got 'yes'"):
        gv.SimulationOptions(occlusion="yes")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="occlusion must be True or False"):
        gv.partition(_island(), [[20.0, 40.0]], [gv.GaussianSensor(0.8, 0.1)], occlusion=1)  # type: ignore[arg-type]
    path = tmp_path / "s.toml"
    shutil.copy(EXAMPLES / "lake_bled.geojson", tmp_path)
    path.write_text(
        (EXAMPLES / "lake_bled_occlusion.toml")
        .read_text()
        .replace("occlusion = true", 'occlusion = "yes"')
    )
    with pytest.raises(ScenarioError, match=r"strategy.occlusion"):
        gv.load_scenario(path)
    grid = gv.Grid.square(10.0, 20)
    with pytest.raises(ValueError, match="'decentralized' does not model occlusion"):
        gv.simulate(
            grid,
            [[1.0, 1.0]],
            [gv.GaussianSensor(0.8, 0.1)],
            grid.uniform(),
            occlusion=True,
            execution="decentralized",
        )


def test_occluded_scenario_runs_through_the_cli_and_its_folder_loads(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    from typer.testing import CliRunner

    from gvsearch.cli import app

    shutil.copytree(EXAMPLES, tmp_path / "areas")
    scen = tmp_path / "areas" / "lake_bled_occlusion.toml"
    scen.write_text(scen.read_text().replace("max_time = 1500.0", "max_time = 60.0"))
    out = tmp_path / "run"
    r = CliRunner().invoke(app, ["run", str(scen), "--out", str(out), "--quiet"])
    assert r.exit_code == 0, r.output
    res = gv.SearchResult.load(out / "result.nc")
    assert res.settings["occlusion"] is True and res.mask is not None
    again = gv.load_scenario(out / "scenario.toml")
    assert again.options().occlusion is True
    assert json.loads((out / "summary.json").read_text())["final_mean_uncertainty"] < 1
    # The final partition drawn from the folder is the one the run computed.
    assert np.array_equal(res.labels_at(res.positions[-1]), res.labels)


def test_monte_carlo_targets_see_what_the_agents_saw() -> None:
    area = _island()
    # One long-range sensor west of the island: it would search the east side well.
    res = gv.simulate(
        area,
        [[20.0, 40.0]],
        [gv.GaussianSensor(0.9, 2e-4)],
        area.grid.uniform(),
        occlusion=True,
        control=gv.Saturated(0.5, 0.5),
        max_time=10,
        target=0.0,
    )
    check = check_targets(res, n=4000, seed=1)
    assert np.all(np.abs(check.found - check.pos) <= check.band)


def test_generated_agents_start_at_free_points_of_an_area_with_holes(tmp_path: Path) -> None:
    shutil.copy(EXAMPLES / "lake_bled.geojson", tmp_path)
    text = (EXAMPLES / "lake_bled_occlusion.toml").read_text()
    path = tmp_path / "gen.toml"
    path.write_text(text.replace("count = 6", "count = 60"))
    sc = gv.load_scenario(path)
    area = sc.space()
    pos = sc.positions()
    assert pos.shape == (60, 2) and area.contains(pos).all()
    assert np.array_equal(gv.load_scenario(path).positions(), pos)  # the seed decides
    path.write_text(text.replace("count = 6", "count = 60").replace("seed = 7", "seed = 8"))
    assert not np.array_equal(gv.load_scenario(path).positions(), pos)
    # A region with almost no free point in it is an error naming the key.
    corner = "region_lower = [0.0, 0.0]\nregion_upper = [1.0, 1.0]\nmax_speed = 3.0"
    path.write_text(text.replace("max_speed = 3.0         # m/s", corner))
    with pytest.raises(ScenarioError, match=r"agents.region_lower: only 0 of 600 points"):
        gv.load_scenario(path)


def test_an_occluded_run_resumes_exactly_and_only_with_occlusion(tmp_path: Path) -> None:
    area = _island()
    team = [gv.GaussianSensor(0.9, 2e-3), gv.GaussianSensor(0.8, 1e-3)]

    def sim(occlusion: bool = True) -> gv.Simulation:
        opts = gv.SimulationOptions(
            occlusion=occlusion, control=gv.Saturated(0.5, 3.0), max_time=12, target=0.0
        )
        return gv.Simulation(
            area, [[20.0, 40.0], [100.0, 40.0]], team, area.grid.uniform(), options=opts
        )

    _same(resumed(sim, 5, tmp_path / "state.npz"), sim().run())
    with pytest.raises(ValueError, match="another scenario or settings"):
        sim(occlusion=False).restore(tmp_path / "state.npz")


def test_a_pickled_result_leaves_its_line_of_sight_behind(tmp_path: Path) -> None:
    """The Sight is a cache of the mask, rebuilt where needed: unpickling one would
    import numba and scipy (``gvsearch run``'s figure process unpickles the result)."""
    area = _island()
    opts = gv.SimulationOptions(occlusion=True, control=gv.Saturated(0.5, 3.0), max_time=2)
    team = [gv.GaussianSensor(0.9, 2e-3), gv.GaussianSensor(0.8, 1e-3)]
    res = gv.Simulation(
        area, [[10.0, 10.0], [110.0, 70.0]], team, area.grid.uniform(), options=opts
    ).run()
    moved = res.positions[-1] + 2.0
    labels = res.labels_at(moved)
    assert res.__dict__.get("_sight") is not None
    (tmp_path / "result.pickle").write_bytes(pickle.dumps(res))
    again = pickle.loads((tmp_path / "result.pickle").read_bytes())
    assert "_sight" not in again.__dict__
    assert np.array_equal(
        again.labels_at(res.positions[-1] + 1.0), res.labels_at(res.positions[-1] + 1.0)
    )
    assert np.array_equal(again.labels_at(moved), labels)
    probe = (
        "import pickle, sys; "
        f"pickle.loads(open({str(tmp_path / 'result.pickle')!r}, 'rb').read()); "
        "print('numba' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False"]
