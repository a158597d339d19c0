"""Figures and animation (the paper's Figures betacases, trajfig, densfig)."""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pytest
from PIL import Image

import gvsearch as gv
from gvsearch import figures as plot

TEAM = [gv.GaussianSensor(0.8, a) for a in (0.6, 0.08, 0.05, 0.2)]
START = [[1.0, 1.0], [1.5, 1.0], [1.0, 1.5], [1.5, 1.5]]


@pytest.fixture(scope="module")
def runs():
    grid = gv.Grid.square(10.0, 50)
    return {
        s: gv.simulate(
            grid, START, TEAM, grid.uniform(), strategy=s, tolerance=0.1, target=0.2, max_time=150
        )
        for s in ("hsds", "hcds")
    }


@pytest.fixture(autouse=True)
def _close():
    yield
    plt.close("all")


def test_sensor_curves():
    lines = plot.plot_sensors(TEAM)["lines"]
    assert len(lines) == 4
    np.testing.assert_allclose(lines[1].get_ydata()[0], 0.8)


def test_partition_plot_draws_cells_nodes_and_standard_voronoi():
    grid = gv.Grid.square(10.0, 60)
    art = plot.plot_partition(grid, [[3, 8], [3.5, 5.5], [1.5, 2.5], [6.5, 3]], TEAM)
    assert art["nodes"].get_offsets().shape == (4, 2)
    assert len(art["labels"]) == 4 and "α=0.6" in art["labels"][0].get_text()
    assert len(art["boundaries"].get_segments()) > 0
    assert art["standard"].get_linestyle()[0][1] is not None  # dotted


def test_trajectories_mark_starts_and_searches(runs):
    res = runs["hsds"]
    art = plot.plot_trajectories(res)
    assert len(art["paths"]) == res.n_agents
    assert all(len(m.get_xdata()) == res.n_searches for m in art["searches"])
    assert art["starts"][0].get_marker() == "+"


def test_uncertainty_against_time_and_searches(runs):
    pair = [runs["hsds"], runs["hcds"]]
    lines = plot.plot_uncertainty(pair, against="time")["lines"]
    assert len(lines) == 4 and len(lines[0].get_xdata()) == runs["hsds"].time.size
    lines = plot.plot_uncertainty(pair, against="searches")["lines"]
    assert len(lines[2].get_xdata()) == runs["hcds"].n_searches + 1
    with pytest.raises(ValueError, match="against must be"):
        plot.plot_uncertainty(pair, against="space")


def test_phi_heat_map(runs):
    art = plot.plot_phi(runs["hcds"], snapshot=2)
    assert art["image"].get_array().shape == (50, 50)
    assert art["agents"].get_offsets().shape == (4, 2)
    with pytest.raises(ValueError, match="out of range"):
        plot.plot_phi(runs["hcds"], snapshot=10_000)


def test_three_d_results_project_or_refuse():
    grid = gv.Grid([0, 0, 0], [4, 4, 4], (10, 10, 10))
    res = gv.simulate(grid, [[1, 1, 1], [2, 2, 2]], TEAM[:2], grid.uniform(), target=0.5)
    art = plot.plot_trajectories(res)
    assert len(art["paths"]) == 2
    with pytest.raises(ValueError, match="drawn as a slice: give z"):
        plot.plot_phi(res)
    with pytest.raises(ValueError, match=r"z = 9 lies outside the grid's z range \[0, 4\]"):
        plot.plot_phi(res, z=9.0)
    # The slice at z = 1.0 is the layer of cells whose centres are nearest (z = 1.0).
    art = plot.plot_phi(res, z=1.0)
    k = int(np.argmin(np.abs(grid.axes[2] - 1.0)))
    np.testing.assert_array_equal(art["image"].get_array().T, res.phi_snapshots[-1][:, :, k])
    labels3 = gv.partition(grid, res.positions[-1], res.sensors).labels[:, :, k]
    expected = plot.boundary_segments(gv.Grid([0, 0], [4, 4], (10, 10)), labels3)
    assert len(art["boundaries"].get_segments()) == len(expected)
    assert "slice z = 1" in art.ax.get_title()
    with pytest.raises(ValueError, match="needs a 2-D grid"):
        plot.plot_partition(grid, [[1, 1, 1]], TEAM[:1])


def test_result_methods_take_ax(runs):
    _fig, ax = plt.subplots()
    art = runs["hcds"].plot_trajectories(ax=ax)
    assert art["paths"][0].axes is ax
    assert runs["hcds"].plot_uncertainty(ax=ax).ax is ax


@pytest.mark.parametrize("every", [1, 3])
def test_gif_has_one_frame_per_saved_instant(runs, tmp_path, every):
    res = runs["hsds"]
    calls = []
    path = plot.animate(
        res, tmp_path / "a.gif", every=every, progress=lambda d, t: calls.append((d, t))
    )
    frames = Image.open(path).n_frames
    expected = len(range(0, res.time.size, every)) + (0 if (res.time.size - 1) % every == 0 else 1)
    assert frames == expected == calls[-1][1]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.gif"]


def test_animation_refuses_bad_requests(runs, tmp_path):
    with pytest.raises(ValueError, match=r"\.gif or \.mp4"):
        plot.animate(runs["hcds"], tmp_path / "a.avi")
    grid = gv.Grid.square(10.0, 20)
    bare = gv.simulate(grid, START, TEAM, grid.uniform(), save_phi="none", target=0.5)
    with pytest.raises(ValueError, match="kept no densities"):
        plot.animate(bare, tmp_path / "b.gif")
    assert not list(tmp_path.iterdir())


def test_mp4_through_bundled_ffmpeg(runs, tmp_path):
    path = plot.animate(runs["hcds"], tmp_path / "a.mp4")
    head = path.read_bytes()[:12]
    assert head[4:8] == b"ftyp"  # an ISO media (MP4) container


def test_legends_explain_the_marks_and_name_the_sensors(runs):
    art = plot.plot_trajectories(runs["hsds"])
    texts = [t.get_text() for t in art.ax.get_legend().get_texts()]
    assert texts[:4] == [f"{i}: {s.describe()}" for i, s in enumerate(TEAM)]
    assert texts[4:] == ["start", "search"]
    art = plot.plot_uncertainty(runs["hsds"], against="searches")
    assert any(t.get_text().startswith("target") for t in art.ax.get_legend().get_texts())
    ticks = art.ax.xaxis.get_major_locator()()
    assert np.allclose(ticks, np.round(ticks))


def test_a_large_team_gets_no_legend_entry_per_agent():
    grid = gv.Grid.square(10.0, 30)
    rng = np.random.default_rng(1)
    n = 400
    team = [gv.GaussianSensor(0.8, 0.5)] * n
    res = gv.simulate(grid, rng.uniform(0, 10, (n, 2)), team, grid.uniform(), max_time=2)
    legend = plot.plot_trajectories(res).ax.get_legend()
    assert [t.get_text() for t in legend.get_texts()] == ["start", "search"]
    assert legend.get_title().get_text() == "400 agents"


def test_density_colour_scale_follows_the_density(runs):
    res = runs["hcds"]
    auto = plot.plot_phi(res)["image"]
    assert auto.norm.vmax == pytest.approx(float(res.phi_snapshots[-1].max()))
    assert plot.plot_phi(res, scale="initial")["image"].norm.vmax == pytest.approx(1.0)
    log = plot.plot_phi(res, scale="log")["image"]
    assert 0 < log.norm.vmin < log.norm.vmax
    with pytest.raises(ValueError, match="scale must be"):
        plot.plot_phi(res, scale="sqrt")


def test_unreached_cells_are_explained_in_the_partition_legend():
    grid = gv.Grid.square(10.0, 40)
    team = [gv.GaussianSensor(0.8, 0.2, radius=1.5), gv.GaussianSensor(0.8, 0.2, radius=1.5)]
    art = plot.plot_partition(grid, [[2.0, 2.0], [8.0, 8.0]], team)
    texts = [t.get_text() for t in art.ax.get_legend().get_texts()]
    assert texts == ["standard Voronoi", "no sensor reaches"]


def test_animation_shows_each_instant_for_a_third_of_a_second(runs, tmp_path):
    from PIL import Image

    path = plot.animate(runs["hcds"], tmp_path / "a.gif", every=4)
    with Image.open(path) as im:
        assert im.info["duration"] >= 300
    with pytest.raises(ValueError, match="fps must be an integer from 1 to 60"):
        plot.animate(runs["hcds"], tmp_path / "b.gif", fps=0)


def test_figures_of_a_huge_team_have_no_per_agent_artists(tmp_path):
    from gvsearch.runs._outputs import write_figures

    grid = gv.Grid.square(10.0, 40)
    rng = np.random.default_rng(5)
    n = 5000
    pos = rng.uniform(0.01, 9.99, (n, 2))
    res = gv.simulate(
        grid, pos, [gv.GaussianSensor(0.8, 2.0)] * n, grid.uniform(), strategy="hsds", max_time=2
    )
    art = plot.plot_trajectories(res)
    ax = art.ax
    # No entry per agent: the legend explains the two marks only.
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["start", "search"]
    assert len(ax.texts) == 0
    assert len(ax.lines) + len(ax.collections) < 10
    assert len(art["paths"][0].get_segments()) == n
    assert plot.plot_partition(grid, res.positions[-1], res.sensors)["labels"] == []
    assert plot.plot_sensors(res.sensors[:30]).ax.get_legend() is None
    written = write_figures(res, tmp_path)
    assert [p.name for p in written] == [
        "trajectories.png",
        "uncertainty.png",
        "partition.png",
        "phi.png",
    ]
    plt.close("all")
