"""Degenerate and hostile input: correct output or one clear error, never NaN."""

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import gvsearch as gv
from gvsearch.scenarios._scenario import ScenarioError, load_scenario

TEAM4 = [gv.GaussianSensor(0.8, a) for a in (0.6, 0.08, 0.05, 0.2)]


def finite_result(res: gv.SearchResult) -> None:
    for name in ("positions", "centroids", "mass", "mean_uncertainty", "objective", "phi"):
        assert np.all(np.isfinite(getattr(res, name))), name


@pytest.mark.parametrize("strategy", ["hsds", "hcds"])
def test_agents_on_the_boundary_and_corners(strategy):
    grid = gv.Grid.square(10.0, 40)
    pos = [[0.0, 0.0], [10.0, 10.0], [0.0, 5.0], [10.0, 3.0]]
    res = gv.simulate(grid, pos, TEAM4, grid.uniform(), strategy=strategy, target=0.2)
    finite_result(res)
    assert res.mean_uncertainty[-1] <= 0.2


def test_a_single_agent():
    grid = gv.Grid.square(10.0, 30)
    wide = [gv.GaussianSensor(0.8, 0.05)]
    res = gv.simulate(
        grid, [[2.0, 2.0]], wide, grid.uniform(), strategy="hsds", target=0.5, tolerance=0.01
    )
    finite_result(res)
    # A far-reaching sensor alone on a uniform density first deploys to Q's centre.
    first = int(np.flatnonzero(res.searched)[0])
    np.testing.assert_allclose(res.positions[first], [[5.0, 5.0]], atol=0.1)
    assert gv.partition(grid, [[2.0, 2.0]], wide).neighbors == set()


def test_more_agents_than_cells():
    grid = gv.Grid.square(1.0, 3)
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 1, (20, 2))
    team = [gv.GaussianSensor(0.5, 1.0)] * 20
    res = gv.simulate(grid, pos, team, grid.uniform(), target=0.1, max_time=30)
    finite_result(res)
    assert res.n_inactive >= 11  # 9 cells for 20 agents
    idle = res.cell_sizes == 0
    np.testing.assert_array_equal(res.centroids[-1][idle], res.positions[-1][idle])


@pytest.mark.parametrize("shape", [(1, 30), (30, 1), (1, 1), (1, 1, 20), (4, 1, 1)])
def test_grids_one_cell_thick(shape):
    d = len(shape)
    grid = gv.Grid(np.zeros(d), np.full(d, 6.0), shape)
    pos = np.full((2, d), 1.0)
    pos[1] = 5.0
    res = gv.simulate(grid, pos, TEAM4[:2], grid.uniform(), target=0.3, max_time=50)
    finite_result(res)
    assert (gv.partition(grid, pos, TEAM4[:2]).labels >= 0).all()


def test_nan_in_phi_is_named():
    grid = gv.Grid.square(10.0, 10)
    phi = grid.uniform()
    phi[3, 4] = np.nan
    with pytest.raises(ValueError, match="phi0 holds 1 NaN"):
        gv.simulate(grid, [[1.0, 1.0]], TEAM4[:1], phi)
    with pytest.raises(ValueError, match="phi holds 1 NaN"):
        gv.centroids(grid, [[1.0, 1.0]], TEAM4[:1], phi)


@pytest.mark.parametrize("k", [1e-13, 1 - 1e-13])
def test_k_at_the_edges_of_its_range(k):
    grid = gv.Grid.square(10.0, 30)
    team = [gv.GaussianSensor(k, 0.1), gv.GaussianSensor(0.5, 0.1)]
    res = gv.simulate(
        grid, [[2.0, 2.0], [8.0, 8.0]], team, grid.uniform(), target=0.3, max_time=40
    )
    finite_result(res)
    assert np.all(res.phi >= 0)


@pytest.mark.parametrize("alpha", [1e6, 1e60, 1e-12, 1e-300])
def test_extreme_alphas_rank_in_log_space(alpha):
    grid = gv.Grid.square(10.0, 30)
    team = [gv.GaussianSensor(0.9, alpha), gv.GaussianSensor(0.8, alpha)]
    pos = [[2.0, 2.0], [8.0, 8.0]]
    for backend in ("numba", "numpy"):
        part = gv.partition(grid, pos, team, backend=backend)
        assert (part.labels >= 0).all()
        if alpha >= 1e6:
            # f underflows to 0 everywhere but at the nodes, yet each cell goes to the
            # nearer node.
            assert part.labels[0, 0] == 0 and part.labels[-1, -1] == 1
        else:
            assert (part.labels == 0).all()  # all but equal sensors: the larger k wins
    res = gv.simulate(grid, pos, team, grid.uniform(), target=0.0, max_time=5)
    finite_result(res)


def test_absurd_alpha_is_refused():
    with pytest.raises(ValueError, match="alpha must be at most 1e"):
        gv.GaussianSensor(0.5, 1e200)


def test_a_grid_too_big_for_memory_is_refused_before_allocating():
    with pytest.raises(ValueError, match=r"needs about .* GiB .* available"):
        gv.Grid([0, 0], [1, 1], (45_000, 45_000))


def test_phi_all_zero_and_nan_free_masses():
    grid = gv.Grid.square(10.0, 20)
    res = gv.voronoi_pass(grid, [[1.0, 1.0], [5.0, 5.0]], TEAM4[:2], np.zeros(grid.shape))
    assert np.all(res.mass == 0)
    np.testing.assert_array_equal(res.centroids, [[1.0, 1.0], [5.0, 5.0]])


# -------------------------------------------------------------- fuzzing the loader

KEYS = [
    "domain",
    "density",
    "agents",
    "strategy",
    "control",
    "output",
    "backend",
    "name",
    "lower",
    "upper",
    "cells",
    "kind",
    "value",
    "k",
    "alpha",
    "radius",
    "position",
    "sensor",
    "count",
    "seed",
    "tolerance",
    "target",
    "max_time",
    "dt",
    "gain",
    "law",
    "max_speed",
    "speed",
    "path",
    "components",
    "mean",
    "sigma",
    "weight",
    "floor",
]
scalars = st.one_of(
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=False, width=32),
    st.sampled_from(
        [
            "uniform",
            "gaussian",
            "hsds",
            "hcds",
            "file",
            "quadratic",
            "gaussian_mixture",
            "random_mixture",
            "saturated",
            "x",
        ]
    ),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.sampled_from(KEYS), inner, max_size=5)
    ),
    max_leaves=20,
)
BASE = {
    "domain": {"lower": [0.0, 0.0], "upper": [10.0, 10.0], "cells": [8, 8]},
    "agents": [{"position": [1.0, 1.0], "sensor": {"kind": "gaussian", "k": 0.5, "alpha": 0.1}}],
    "strategy": {"name": "hcds"},
}


def _mutate(doc, path, value):
    node = doc
    for key in path[:-1]:
        if not isinstance(node, dict):
            return doc
        node = node.setdefault(key, {})
    if isinstance(node, dict):
        node[path[-1]] = value
    return doc


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.one_of(
        st.dictionaries(st.sampled_from(KEYS), values, max_size=8),
        st.tuples(st.lists(st.sampled_from(KEYS), min_size=1, max_size=3), values).map(
            lambda pv: _mutate(__import__("copy").deepcopy(BASE), pv[0], pv[1])
        ),
    )
)
# A strategy's name or params of the wrong type once raised TypeError from the model's
# own preprocessing, before any validator could name the key.
@example(doc={"strategy": {"name": []}})
@example(doc={"strategy": {"name": "hcds", "params": [1]}})
def test_loader_returns_a_scenario_or_its_own_error(tmp_path_factory, doc):
    path = tmp_path_factory.mktemp("fuzz") / "s.toml"
    try:
        path.write_text(tomli_w.dumps(doc))
    except (TypeError, ValueError):
        return  # not representable in TOML
    try:
        sc = load_scenario(path)
    except ScenarioError as exc:
        assert str(exc)
        return
    assert isinstance(sc, gv.Scenario)


def test_snapshots_that_would_not_fit_are_refused_up_front(monkeypatch):
    import gvsearch.strategies._simulation as strategies

    monkeypatch.setattr(strategies, "available_memory", lambda: 10 * 2**20)  # 10 MiB
    grid = gv.Grid.square(10.0, 200)
    with pytest.raises(ValueError, match=r"could need up to .* GiB .* save_phi='none'"):
        gv.simulate(grid, [[1.0, 1.0]], TEAM4[:1], grid.uniform(), max_time=500)
    res = gv.simulate(
        grid, [[1.0, 1.0]], TEAM4[:1], grid.uniform(), max_time=500, save_phi="none", target=0.5
    )
    assert res.phi_snapshots.shape[0] == 1
