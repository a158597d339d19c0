"""Red team of two kernel commits (h_rt8): _tile compiled noalias (cc68e71) and the
dominance narrowing of blocks and tiles in _candidates (3f33206).

The first test failed before the adapter copied a density that shares memory with the
workspace's outputs: _tile, compiled with every pointer argument noalias, then read the
density through one pointer while writing the same memory as the cells' values through
another (undefined behaviour; the compiled loops read a mix of old and new values). The
others hold: they attack the dominance bound at extreme scales and on ties.
"""

import functools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import gvsearch as gv
from gvsearch.core import _numba_backend
from gvsearch.core._partition import evaluate
from gvsearch.core._team import Team, Workspace
from gvsearch.space._domain import Domain, as_domain


def _overlaps_seen(monkeypatch):
    """Record, for every numba pass, the pairs of arrays handed to the kernel that share
    memory where the kernel writes one of them (labels, values, searched density)."""
    seen = []
    kernel = _numba_backend._kernel()

    def check(fields, flags):
        phi, labels, value, phi_out, mask = fields
        read = {"phi": phi, "mask": mask}
        written = {"labels": labels, "value": value}
        if flags[2]:
            written["phi_out"] = phi_out
        for r, a in read.items():
            for w, b in written.items():
                if np.may_share_memory(a, b):
                    seen.append((r, w))

    class Proxy:
        def fused_pass(self, geom, team, fields, flags, *rest):
            check(fields, flags)
            return kernel.fused_pass(geom, team, fields, flags, *rest)

        def fused_pass_serial(self, geom, team, fields, flags):
            check(fields, flags)
            return kernel.fused_pass_serial(geom, team, fields, flags)

    monkeypatch.setattr(_numba_backend, "_kernel", lambda: Proxy())
    return seen


@pytest.mark.parametrize("serial", [True, False])
def test_a_density_that_is_the_workspace_values_is_read_as_it_was(monkeypatch, serial):
    """FAILED before the fix (objective 14.03 with noalias, 15.28 without it, 14.64 the
    reference): the values of one pass, the workspace's own buffer, as the density of
    the next search pass with that workspace (what ``sim.phi = sim.current.partition
    .value`` does too). The pass must read the density as it was, as the numpy
    reference does, and hand the kernel no density that shares the values' memory."""
    from gvsearch.core import config

    monkeypatch.setattr(config, "PARALLEL_MIN_CELLS", 1 << 30 if serial else 1)
    seen = _overlaps_seen(monkeypatch)
    grid = gv.Grid.square(10.0, 64)
    dom = as_domain(grid)
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 10, (5, 2))
    team = Team([gv.GaussianSensor(0.8, 0.2) for _ in range(5)])
    ws = Workspace(grid)
    first = evaluate(
        dom, pos, team, grid.uniform(0.5), search=False, backend="numba", workspace=ws
    )
    density = first.partition.value
    assert np.shares_memory(density, ws.value)
    moved = np.clip(pos + 0.7, 0.0, 10.0)
    ref = evaluate(dom, moved, team, density.copy(), search=True, backend="numpy")
    got = evaluate(dom, moved, team, density, search=True, backend="numba", workspace=ws)
    assert np.array_equal(got.partition.labels, ref.partition.labels)
    np.testing.assert_allclose(got.phi, ref.phi, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(got.mass, ref.mass, rtol=1e-9)
    assert got.objective == pytest.approx(ref.objective, rel=1e-9)
    assert seen == []


def test_a_simulation_given_its_own_values_as_density_hands_the_kernel_no_overlap(monkeypatch):
    seen = _overlaps_seen(monkeypatch)
    grid = gv.Grid.square(10.0, 48)
    rng = np.random.default_rng(1)
    pos = rng.uniform(1, 9, (4, 2))
    sim = gv.Simulation(grid, pos, [gv.GaussianSensor(0.8, 0.2)] * 4, grid.uniform(0.5))
    sim.phi = sim.current.partition.value
    sim.step()
    sim.step()
    assert seen == []


# --- 3f33206: the dominance narrowing of blocks and tiles ---------------------------


@functools.cache
def _box_candidates():
    import numba

    from gvsearch.core._numba_kernel import _candidates

    @numba.njit
    def candidates(n, box, pos, kind, pa, pb, r2max, log_space, out):
        src = np.arange(n)
        return _candidates(
            src, n, box, pos, kind, pa, pb, r2max, log_space, True, out, np.empty(n)
        )

    return candidates


@settings(max_examples=300, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(2, 10),
    exponent=st.sampled_from([-160, -150, -100, -20, 0, 0, 20, 100]),
    offset=st.sampled_from([0.0, 1.0, 1e3, 1e8, 1e13]),
    family=st.sampled_from(["gaussian", "quadratic"]),
    ndim=st.sampled_from([2, 3]),
    on_cells=st.booleans(),
    mirrored=st.booleans(),
)
def test_box_dominance_holds_with_the_kernel_arithmetic_at_extreme_scales(
    seed, n, exponent, offset, family, ndim, on_cells, mirrored
):
    """Wherever _candidates drops an agent, some kept agent scores strictly higher at
    every cell of the box, each score computed as the kernel does (``a - b (base + d
    d)``, ``base`` the row's fixed axes, in that order): scales from subnormal squared
    distances to 1e200, coordinates far from the origin, agents on cell centres and
    mirrored about them, k near 1 and near 0."""
    from gvsearch.core._sensors import KIND_GAUSSIAN, KIND_QUADRATIC

    rng = np.random.default_rng(seed)
    s = 10.0**exponent
    cells = [9, 9, 9]
    lo = (offset + rng.uniform(-5.0, 5.0, 3)) * s
    h = rng.uniform(0.05, 0.5, 3) * s
    axes = [lo[k] + (np.arange(cells[k]) + 0.5) * h[k] for k in range(3)]
    pos = np.empty((n, 3))
    for k in range(3):
        span = axes[k][-1] - axes[k][0]
        if on_cells:
            pos[:, k] = rng.choice(axes[k], n) + rng.integers(-2, 3, n) * span
        else:
            pos[:, k] = axes[k][0] + rng.uniform(-2.0, 3.0, n) * span
    if mirrored:
        for i in range(0, n - 1, 2):
            k = int(rng.integers(0, 3))
            c = rng.choice(axes[k])
            pos[i + 1] = pos[i]
            pos[i + 1, k] = 2 * c - pos[i, k]
    if ndim == 2:  # the kernel's padded axis
        axes[0] = np.zeros(1)
        pos[:, 0] = 0.0
    kind = np.full(n, KIND_QUADRATIC if family == "quadratic" else KIND_GAUSSIAN)
    ks = np.array([0.5, 0.8, 1 - 1e-15, 1e-300, 1 - 2.0**-52])
    pa = np.log(rng.choice(ks, n)) if rng.random() < 0.5 else np.log(rng.uniform(0.05, 0.95, n))
    alpha = rng.uniform(0.1, 10.0) / (s * s) * (1.0 + rng.choice([0.0, 2.0**-52, 1e-12], n))
    alpha = np.minimum(alpha, 1e100)  # GaussianSensor's largest alpha
    pb = alpha if rng.random() < 0.5 else np.full(n, alpha[0])
    if family == "quadratic":
        pa[:], pb[:] = 0.0, 0.0
    r2max = np.full(n, np.inf)
    if rng.random() < 0.3:
        r2max = (rng.uniform(0.5, 20.0, n) * s) ** 2
    box = np.array([axes[0][0], axes[0][-1], axes[1][0], axes[1][-1], axes[2][0], axes[2][-1]])
    idx = np.empty(n, dtype=np.int64)
    log_space = family == "gaussian"
    with np.errstate(all="ignore"):
        kept = idx[: _box_candidates()(n, box, pos, kind, pa, pb, r2max, log_space, idx)]
        qx, qy, qz = np.meshgrid(*axes, indexing="ij")
        ex = qx[None] - pos[:, 0, None, None, None]
        ey = qy[None] - pos[:, 1, None, None, None]
        d = qz[None] - pos[:, 2, None, None, None]
        r2 = (ex * ex + ey * ey) + d * d
        a, b = pa[:, None, None, None], pb[:, None, None, None]
        score = -r2 if family == "quadratic" else a - b * r2
        score = np.where(r2 <= r2max[:, None, None, None], score, -np.inf)
    best = score[kept].max(axis=0) if kept.size else np.full(score.shape[1:], -np.inf)
    for j in np.setdiff1d(np.arange(n), kept):
        beaten = (best > score[j]) | (score[j] == -np.inf)
        assert np.all(beaten), f"agent {j} dropped, yet not beaten at {np.argwhere(~beaten)[:3]}"


class _Holes(Domain):
    def __init__(self, grid, mask):
        self.grid = grid
        self._mask = mask

    @property
    def mask(self):
        return self._mask

    def contains(self, points):
        return np.ones(len(points), dtype=bool)

    def project(self, points):
        return np.asarray(points, dtype=float)


@pytest.mark.parametrize("seed", range(40))
def test_backends_agree_on_extreme_and_tied_teams(seed):
    """numba and numpy give identical labels on the red team's scenarios: tiny (1e-150
    cells) to huge (1e100) grids, far offsets, agents on centres, boundaries and box
    edges, mirrored equal sensors, k near 0 and 1, radii, masks with holes, up to a few
    hundred agents."""
    rng = np.random.default_rng(seed)
    ndim = 2 if seed % 2 else 3
    exp = int(rng.choice([-150, -20, 0, 20, 100] if ndim == 2 else [-90, 0, 90]))
    side = 10.0**exp * rng.uniform(1, 10, ndim)
    lower = rng.choice([0.0, 1.0, 1e8], ndim) * side
    shape = tuple(int(x) for x in rng.integers(20, 90 if ndim == 2 else 24, ndim))
    grid = gv.Grid(lower, lower + side, shape)
    n = int(rng.choice([6, 30, 300]))
    axes = grid.axes
    pos = np.column_stack([rng.choice(a, n) for a in axes])
    edge = rng.random((n, ndim)) < 0.2
    pos = np.where(edge, np.where(rng.random((n, ndim)) < 0.5, grid.lower, grid.upper), pos)
    for i in range(0, n - 1, 2):
        k = int(rng.integers(0, ndim))
        pos[i + 1] = pos[i]
        pos[i + 1, k] = np.clip(2 * rng.choice(axes[k]) - pos[i, k], grid.lower[k], grid.upper[k])
    pos = np.unique(pos, axis=0)
    m = len(pos)
    alpha = min(1.0 / float(side.max()) ** 2 * 10 ** rng.uniform(0, 3), 1e99)
    family = ["gaussian", "quadratic"][seed % 4 // 2]
    if family == "quadratic":
        team = [gv.QuadraticSensor(None if rng.random() < 0.7 else float(side.max()) / 4)] * m
    else:
        k = float(rng.choice([0.7, 1 - 1e-15, 1e-300]))
        team = [
            gv.GaussianSensor(k, alpha)
            if rng.random() < 0.8
            else gv.GaussianSensor(float(rng.uniform(0.1, 0.9)), alpha * 2.0)
            for _ in range(m)
        ]
    space = grid if seed % 3 else _Holes(grid, rng.random(grid.shape) < 0.8)
    with np.errstate(all="ignore"):
        a = gv.voronoi_pass(space, pos, team, grid.uniform(), backend="numba")
        b = gv.voronoi_pass(space, pos, team, grid.uniform(), backend="numpy")
    assert np.array_equal(a.partition.labels, b.partition.labels)
