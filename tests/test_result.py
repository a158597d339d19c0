import numpy as np
import pytest

import gvsearch as gv


@pytest.fixture(scope="module")
def result():
    grid = gv.Grid.square(10.0, 40)
    team = [gv.GaussianSensor(0.8, 0.2), gv.GaussianSensor(0.6, 0.1, radius=3.0)]
    return gv.simulate(grid, [[1.0, 1.0], [2.0, 3.0]], team, grid.uniform(), target=0.3)


def test_metrics_follow_from_the_arrays(result):
    steps = np.diff(result.positions, axis=0)
    np.testing.assert_allclose(result.path_length, np.linalg.norm(steps, axis=2).sum(0))
    assert result.search_count[-1] == result.n_searches
    s = result.summary()
    assert s["reached_target"] and s["final_mean_uncertainty"] <= 0.3
    assert s["time_steps"] == result.time.size - 1


def test_dataset_has_labelled_dimensions(result):
    ds = result.to_dataset()
    assert ds["positions"].dims == ("time", "agent", "dim")
    assert ds["phi"].dims == ("x", "y")
    assert ds["phi_snapshots"].sizes["snapshot"] == result.n_searches + 1
    assert np.isnan(ds["radius"].values[0]) and ds["radius"].values[1] == 3.0


def test_save_and_load_round_trip(result, tmp_path):
    path = result.save(tmp_path / "r.nc")
    assert [p.name for p in tmp_path.iterdir()] == ["r.nc"]  # no temporary left over
    back = gv.SearchResult.load(path)
    for name in ("time", "positions", "centroids", "mean_uncertainty", "searched", "phi"):
        np.testing.assert_array_equal(getattr(back, name), getattr(result, name))
    assert back.sensors == result.sensors
    assert back.summary() == result.summary()


def test_repr_is_one_short_line(result):
    text = repr(result)
    assert "\n" not in text and len(text) < 160
    assert text.startswith("<SearchResult HCDS: 2 agents on a 40x40 grid")
