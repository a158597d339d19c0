"""Review of the kept views (_numba_backend._kept): what a workspace holds on to, and
densities and masks a pass must copy, changed in place between passes."""

import gc
import weakref

import numpy as np
import pytest

import gvsearch as gv
from gvsearch.core._partition import evaluate
from gvsearch.core._team import Team, Workspace
from gvsearch.space._domain import as_domain
from test_kernel_masks import CellMask
from test_kernels import assert_same_pass

_GRID = gv.Grid.square(10.0, 64)
_TEAM = Team([gv.GaussianSensor(0.8, 0.3), gv.GaussianSensor(0.7, 0.1)])
_POS = np.array([[2.0, 2.0], [7.0, 6.0]])
_POS3 = np.array([[1.0, 1.0, 1.0], [3.0, 2.5, 2.0]])


def test_a_workspace_does_not_keep_densities_the_caller_dropped_alive():
    """A workspace keeps the view of the caller's last density only (a view holds its
    array's memory): densities the caller dropped before that are freed, as a
    simulation with detection="independent", whose density is a new array each step,
    needs. A first version of the kept views, by the arrays' ids, kept up to eight."""
    ws = Workspace(_GRID)
    refs = []
    for step in range(5):
        phi = np.random.default_rng(step).random(_GRID.shape)
        refs.append(weakref.ref(phi))
        evaluate(as_domain(_GRID), _POS, _TEAM, phi, search=False, backend="numba", workspace=ws)
        del phi
    gc.collect()
    alive = sum(r() is not None for r in refs[:-1])  # the last pass's density may be kept
    assert alive == 0, f"{alive} densities the caller dropped are still alive"


def test_a_non_contiguous_density_is_reported_as_the_callers_array():
    """Without a search, PassResult.phi is the caller's density itself unless the pass
    read a copy of it because it shares memory with what the pass writes: a density the
    kernel reads through a C-ordered copy (here a Fortran-ordered one) is still the
    caller's (a first version of the kept views reported that read-only copy)."""
    ws = Workspace(_GRID)
    phi = np.asfortranarray(np.random.default_rng(0).random(_GRID.shape))
    res = evaluate(as_domain(_GRID), _POS, _TEAM, phi, search=False, backend="numba", workspace=ws)
    assert res.phi is phi


@pytest.mark.parametrize("dtype", [np.uint8, np.int64, np.float64, np.bool_])
@pytest.mark.parametrize("order", ["C", "F"])
def test_densities_and_masks_that_need_a_copy_are_copied_every_pass(dtype, order):
    """A mask of another dtype than bool, or a density or mask not C-contiguous, is read
    through a copy that is never kept: changed in place between passes with one
    workspace, each pass must read it as it is now."""
    m = np.ones(_GRID.shape, dtype=dtype, order=order)
    phi = np.ones(_GRID.shape, order=order)

    class Mutable(CellMask):
        @property
        def mask(self):
            return m

    dom = Mutable(_GRID, m)
    ws = Workspace(_GRID)
    rng = np.random.default_rng(3)
    for step in range(6):
        m[...] = (rng.random(_GRID.shape) > 0.3).astype(dtype)
        phi[...] = rng.random(_GRID.shape)
        phi[~m.astype(bool)] = 0.0
        search = step % 2 == 1
        ref = evaluate(
            CellMask(_GRID, m.astype(bool)), _POS, _TEAM, phi.copy(), search=search,
            backend="numpy",
        )  # fmt: skip
        got = evaluate(dom, _POS, _TEAM, phi, search=search, backend="numba", workspace=ws)
        assert_same_pass(got, ref)


def test_what_a_pass_reports_of_each_agent_is_c_contiguous():
    """Masses, centroids, first moments and shares are C-contiguous arrays of their own
    shape, as numpy makes them (the compiled finish lays them out one after another)."""
    for grid, pos in ((_GRID, _POS), (gv.Grid([0, 0, 0], [4, 4, 4], (12, 12, 12)), _POS3)):
        team = Team([gv.GaussianSensor(0.8, 0.3), gv.GaussianSensor(0.7, 0.1)])
        res = evaluate(as_domain(grid), pos, team, grid.uniform(), search=True, backend="numba")
        for a in (res.mass, res.centroids, res.gradient, res.objective_by_agent):
            assert a.flags.c_contiguous
        assert res.centroids.shape == res.gradient.shape == pos.shape
        assert res.mass.shape == res.objective_by_agent.shape == (len(pos),)


@pytest.mark.parametrize("bad", [0, -3, 2.5])
def test_a_row_length_of_no_cells_is_refused_by_name(bad, monkeypatch):
    from gvsearch.core import config

    monkeypatch.setattr(config, "DENSE_ROW", bad)
    with pytest.raises(ValueError, match=r"config\.DENSE_ROW must be"):
        evaluate(as_domain(_GRID), _POS, _TEAM, _GRID.uniform(), search=False, backend="numba")
