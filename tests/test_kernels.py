"""The fused numba kernel against the numpy reference, on randomized scenarios."""

import functools
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import gvsearch as gv
from conftest import bump, random_positions, random_team


def _grid(ndim, rng):
    if ndim == 2:
        return gv.Grid([-3.0, 1.0], [7.0, 6.5], (int(rng.integers(40, 130)), 77))
    return gv.Grid([0.0, 0.0, -1.0], [6.0, 5.0, 4.0], (23, 19, int(rng.integers(10, 30))))


def assert_same_pass(a, b):
    assert np.array_equal(a.partition.labels, b.partition.labels)
    # Subnormal values (below 2.2e-308) are exact only to their last bits, 5e-324 each:
    # numba's exp and numpy's round a subnormal result apart by one of them.
    subnormal = 16 * np.finfo(np.float64).smallest_subnormal
    np.testing.assert_allclose(a.partition.value, b.partition.value, rtol=1e-12, atol=subnormal)
    np.testing.assert_allclose(a.mass, b.mass, rtol=1e-9, atol=1e-300)
    np.testing.assert_allclose(a.centroids, b.centroids, rtol=1e-9)
    assert a.objective == pytest.approx(b.objective, rel=1e-9)
    np.testing.assert_allclose(a.objective_by_agent, b.objective_by_agent, rtol=1e-9, atol=1e-300)
    np.testing.assert_allclose(a.phi, b.phi, rtol=1e-12)
    # The first moments may cancel to near zero: held to the largest of them.
    scale = float(np.abs(b.gradient).max(initial=0.0))
    np.testing.assert_allclose(a.gradient, b.gradient, rtol=1e-9, atol=1e-9 * scale + 1e-300)


@pytest.mark.parametrize("ndim", [2, 3])
@pytest.mark.parametrize("radius", [False, True], ids=["unlimited", "radius"])
@pytest.mark.parametrize("quadratic", [False, True], ids=["gaussian", "mixed"])
@pytest.mark.parametrize("search", [False, True], ids=["deploy", "search"])
def test_backends_agree(ndim, radius, quadratic, search):
    rng = np.random.default_rng([ndim, radius, quadratic, search])
    for _ in range(3):
        grid = _grid(ndim, rng)
        n = int(rng.integers(1, 12))
        pos = random_positions(rng, grid, n)
        team = random_team(rng, n, radius=radius, quadratic=quadratic)
        if search and quadratic:
            team = [gv.GaussianSensor(0.5, 0.3, s.radius) if not s.can_search else s for s in team]
        phi = rng.random(grid.shape)
        a = gv.voronoi_pass(grid, pos, team, phi, search=search, backend="numba")
        b = gv.voronoi_pass(grid, pos, team, phi, search=search, backend="numpy")
        assert_same_pass(a, b)


@pytest.mark.parametrize("ndim", [2, 3])
def test_pruning_is_exact_with_many_agents(ndim):
    rng = np.random.default_rng(7 + ndim)
    grid = gv.Grid.square(10.0, 160) if ndim == 2 else gv.Grid([0, 0, 0], [4, 4, 4], (32,) * 3)
    n = 1500 if ndim == 2 else 400
    pos = random_positions(rng, grid, n)
    # Reach comparable to the spacing, k spread: the regime where pruning matters.
    team = [gv.GaussianSensor(rng.uniform(0.5, 0.95), rng.uniform(2.0, 40.0)) for _ in range(n)]
    phi = bump(grid, grid.lower + 1.0)
    a = gv.voronoi_pass(grid, pos, team, phi, backend="numba")
    b = gv.voronoi_pass(grid, pos, team, phi, backend="numpy")
    assert_same_pass(a, b)


def test_ties_go_to_the_lowest_index_in_both_backends():
    team = [gv.GaussianSensor(0.8, 0.3)] * 2
    # Equal sensors mirrored about x = 2, and a column of cell centres exactly on x = 2:
    # those cells tie and must go to agent 0, whichever agent is listed first.
    grid = gv.Grid([0.0, 0.0], [4.0, 4.0], (5, 4))
    for pos, first in (([[1.0, 2.0], [3.0, 2.0]], 0), ([[3.0, 2.0], [1.0, 2.0]], 1)):
        for backend in ("numba", "numpy"):
            labels = gv.partition(grid, pos, team, backend=backend).labels
            assert np.all(labels[2] == 0)
            assert np.all(labels[:2] == first) and np.all(labels[3:] == 1 - first)


def test_underflow_far_from_every_sensor_is_ranked_in_log_space():
    grid = gv.Grid.square(100.0, 50)
    team = [gv.GaussianSensor(0.9, 5.0), gv.GaussianSensor(0.9, 6.0)]
    pos = np.array([[1.0, 1.0], [99.0, 99.0]])
    for backend in ("numba", "numpy"):
        part = gv.partition(grid, pos, team, backend=backend)
        # exp(-5 * 50^2) underflows, yet each cell still goes to the nearer weighted agent.
        assert part.labels[0, 0] == 0 and part.labels[-1, -1] == 1
        assert part.labels[10, 10] == 0 and part.labels[40, 40] == 1


@pytest.mark.parametrize("search", [False, True], ids=["deploy", "search"])
def test_a_row_spans_its_tiles_only_where_the_value_is_computed_alike(search):
    # One narrow sensor: along each row (y) the value is the product of two split
    # factors in the first tiles of 32 cells and exp(log f) itself in the farther ones,
    # where it falls below e^-700 and becomes subnormal. The rows' segments of one
    # candidate join across tiles, but only across tiles that compute it alike.
    grid = gv.Grid([0.0, 0.0], [0.64, 1.28], (64, 128))
    team = [gv.GaussianSensor(0.9, 1000.0)]
    pos = np.array([[0.3, 0.05]])
    phi = np.random.default_rng(5).random(grid.shape)
    a = gv.voronoi_pass(grid, pos, team, phi, search=search, backend="numba")
    b = gv.voronoi_pass(grid, pos, team, phi, search=search, backend="numpy")
    assert np.array_equal(a.partition.labels, b.partition.labels)
    # exp(log k - alpha r^2) and k exp(-alpha r^2) differ by a few units of the last
    # place of a subnormal number (4.9e-324 each), the reference's own rounding.
    tiny = np.finfo(float).tiny
    assert ((b.partition.value > 0) & (b.partition.value < tiny)).any()  # the case
    np.testing.assert_allclose(a.partition.value, b.partition.value, rtol=1e-12, atol=1e-322)
    np.testing.assert_allclose(a.centroids, b.centroids, rtol=1e-9)
    np.testing.assert_allclose(a.mass, b.mass, rtol=1e-9)
    np.testing.assert_allclose(a.phi, b.phi, rtol=1e-12)


def test_custom_sensor_uses_the_reference():
    grid = gv.Grid.square(10.0, 40)
    s = gv.CustomSensor(lambda r2: 0.9 / (1 + r2), lambda r2: -0.9 / (1 + r2) ** 2)
    res = gv.voronoi_pass(grid, [[2, 2], [8, 8]], [s, gv.GaussianSensor(0.5, 0.1)], grid.uniform())
    assert set(np.unique(res.partition.labels)) == {0, 1}


def test_mixed_teams_rank_near_ties_alike():
    # k2 / k1 = exp(-alpha c) with c a difference of squared distances that occurs on
    # the grid: many cells tie up to rounding. A quadratic sensor keeps the team out of
    # log space, where both backends must still compute the same expression.
    rng = np.random.default_rng(13)
    grid = gv.Grid([0.0, 0.0], [8.0, 8.0], (32, 32))
    cases = 0
    while cases < 80:
        alpha = float(rng.choice([0.25, 0.5, 1.0, 2.0]))
        p1, p2 = (grid.lower + (rng.integers(0, 32, 2) + 0.5) * grid.spacing for _ in "ab")
        k2 = 0.6 * np.exp(-alpha * float(rng.integers(-20, 20)) * grid.spacing[0] ** 2)
        if not 0 < k2 < 1 or np.array_equal(p1, p2):
            continue
        team = [gv.GaussianSensor(0.6, alpha), gv.GaussianSensor(k2, alpha), gv.QuadraticSensor()]
        pos = np.array([p1, p2, [7.99, 7.99]])
        phi = rng.random(grid.shape)
        a = gv.voronoi_pass(grid, pos, team, phi, backend="numba")
        b = gv.voronoi_pass(grid, pos, team, phi, backend="numpy")
        assert_same_pass(a, b)
        cases += 1


@functools.cache
def _row_narrowing():
    # Compiled once: _row_dominance has no wrapper for Python to call it through.
    import numba

    from gvsearch.core._numba_kernel import _FORM, _form, _row_dominance

    @numba.njit
    def dropped(pos, kind, pa, pb, r2max, qx, qy, lo, hi):
        n, n_rows = pos.shape[0], qx.size
        ids = np.arange(n)
        form = np.empty((_FORM, n))
        _form(ids, n, pos, kind, pa, pb, r2max, True, form)
        upper = np.zeros((n, n_rows))
        _row_dominance(ids, n, n_rows, qx, qy, lo, hi, form, upper, np.empty((n, 3, n_rows)))
        return upper == -np.inf

    return dropped


def _row_scores(pos, kind, pa, pb, r2max, qx, qy, z):
    """The kernel's scores of each agent on each row at each ``z``: shape (agents, rows,
    points), -inf out of range."""
    from gvsearch.core._sensors import KIND_QUADRATIC

    ex = qx[None, :] - pos[:, 0, None]
    ey = qy[None, :] - pos[:, 1, None]
    d = z[None, None, :] - pos[:, 2, None, None]
    r2 = (ex * ex + ey * ey)[:, :, None] + d * d
    quadratic = (kind == KIND_QUADRATIC)[:, None, None]
    score = np.where(quadratic, -r2, pa[:, None, None] - pb[:, None, None] * r2)
    return np.where(r2 <= r2max[:, None, None], score, -np.inf)


def _assert_dropped_lose_every_point(dropped, score):
    """Each agent ``m`` dropped from row ``t`` (``dropped[m, t]``) scores below another
    agent at every point of the row it reaches (``score`` as :func:`_row_scores`)."""
    for m, t in zip(*np.nonzero(dropped)):
        others = np.delete(score[:, t], m, axis=0).max(axis=0)
        beaten = (others > score[m, t]) | (score[m, t] == -np.inf)
        where = np.flatnonzero(~beaten)[:3]
        assert np.all(beaten), f"agent {m} dropped from row {t}, not beaten at {where}"


@settings(max_examples=400, deadline=None)
@given(
    a=st.tuples(st.floats(-50, 0), st.floats(-50, 0)),
    b=st.tuples(st.floats(1e-4, 1e3), st.floats(1e-4, 1e3)),
    y=st.tuples(st.floats(-10, 10), st.floats(-10, 10)),
    c=st.tuples(st.floats(-20, 20), st.floats(-20, 20)),
    lo=st.floats(-20, 20),
    length=st.floats(0, 10),
    same_b=st.booleans(),
)
# A concave difference that peaks above zero inside the row, below zero at both ends.
@example(a=(-1.5, -2.0), b=(2.0, 1.0), y=(0, 0), c=(0, 0), lo=-2.0, length=4.0, same_b=False)
def test_a_dominated_row_candidate_loses_every_cell(a, b, y, c, lo, length, same_b):
    """Of two candidates, _row_dominance may drop agent j from a row only if its score
    is below agent k's everywhere on the row, as the kernel computes both; and where j
    is far below (beyond the margin and its absolute floor), it does drop it."""
    from gvsearch.core._sensors import KIND_GAUSSIAN

    bj, bk = (b[0], b[0]) if same_b else b
    hi = lo + length
    z = np.concatenate([np.linspace(lo, hi, 257), [lo, hi]])
    if bj != bk:  # the vertex of the difference, where a concave one peaks
        z = np.append(z, np.clip((bj * c[0] - bk * c[1]) / (bj - bk), lo, hi))
    pos = np.array([[0.0, y[0], c[0]], [0.0, y[1], c[1]]])
    kind = np.full(2, KIND_GAUSSIAN)
    pa, pb, r2max, row = np.array(a), np.array([bj, bk]), np.full(2, np.inf), np.zeros(1)
    sj, sk = _row_scores(pos, kind, pa, pb, r2max, row, row, z)[:, 0]
    dominated = _row_narrowing()(pos, kind, pa, pb, r2max, row, row, lo, hi)[0, 0]
    if dominated:
        assert np.all(sj < sk)
    r = max(y[0] * y[0], y[1] * y[1])
    far = max(abs(lo - c[0]), abs(hi - c[0]), abs(lo - c[1]), abs(hi - c[1]))
    size = abs(a[0]) + abs(a[1]) + (bj + bk) * (r + far * far)
    if np.max(sj - sk) < -(1e-6 * size + 1e-290) and bj <= bk:
        assert dominated


@settings(max_examples=200, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(2, 7),
    n_rows=st.integers(1, 40),
    family=st.sampled_from(["gaussian", "quadratic"]),
    ndim=st.sampled_from([2, 3]),
    reach=st.booleans(),
)
def test_row_dominance_drops_only_agents_that_win_no_cell(seed, n, n_rows, family, ndim, reach):
    """_row_dominance, all rows of a tile and all pairs of candidates at once, drops an
    agent from a row only where another scores strictly higher at every point of the
    row that the dropped one reaches, as the kernel scores them; and it drops an agent
    with another's sensor far behind it on every row that the other reaches whole."""
    from gvsearch.core._sensors import KIND_GAUSSIAN, KIND_QUADRATIC

    rng = np.random.default_rng(seed)
    lo = rng.uniform(-5.0, 5.0)
    hi = lo + rng.uniform(0.0, 2.0)
    pos = rng.uniform(-3.0, 3.0, (n + 1, 3))
    pos[:, 2] += lo
    pos[n] = pos[0] + [0.0, 50.0, 0.0]  # behind agent 0 on every row, with its sensor
    qx, qy = rng.uniform(-1.0, 1.0, n_rows), rng.uniform(-1.0, 1.0, n_rows)
    if ndim == 2:  # the kernel's padded axis
        qx[:] = pos[:, 0] = 0.0
    kind = np.full(n + 1, KIND_GAUSSIAN if family == "gaussian" else KIND_QUADRATIC)
    pa, pb = np.log(rng.uniform(0.1, 1.0, n + 1)), rng.uniform(0.01, 5.0, n + 1)
    r2max = rng.uniform(1.0, 40.0, n + 1) if reach else np.full(n + 1, np.inf)
    pa[n], pb[n], r2max[n] = pa[0], pb[0], np.inf
    dropped = _row_narrowing()(pos, kind, pa, pb, r2max, qx, qy, lo, hi)
    z = np.concatenate([np.linspace(lo, hi, 129), [lo, hi]])
    score = _row_scores(pos, kind, pa, pb, r2max, qx, qy, z)
    _assert_dropped_lose_every_point(dropped, score)
    whole = np.all(score[0] > -np.inf, axis=1)  # the rows agent 0 reaches whole
    assert np.all(dropped[n, whole])


@functools.cache
def _box_candidates():
    # Compiled once: _candidates has no wrapper for Python to call it through.
    import numba

    from gvsearch.core._numba_kernel import _FORM, _candidates, _form

    @numba.njit
    def candidates(n, box, pos, kind, pa, pb, r2max, log_space, out):
        src = np.arange(n)
        form = np.empty((_FORM, n))
        _form(src, n, pos, kind, pa, pb, r2max, log_space, form)
        return _candidates(n, src, form, box, not log_space, True, out, np.empty(n), np.empty(n))

    return candidates


@settings(max_examples=200, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(2, 8),
    family=st.sampled_from(["gaussian", "quadratic", "mixed"]),
    ndim=st.sampled_from([2, 3]),
    reach=st.booleans(),
)
def test_a_box_dominated_candidate_loses_every_cell(seed, n, family, ndim, reach):
    """_candidates, the narrowing of a block's and a tile's agents (by bounds, then by
    dominance), drops an agent only where one it keeps scores strictly higher at every
    point of the box that the dropped one reaches, as the kernel scores them (-r^2, or
    log f); with equal sensors, an agent far behind another is dropped."""
    from gvsearch.core._sensors import KIND_GAUSSIAN, KIND_QUADRATIC

    rng = np.random.default_rng(seed)
    lo = rng.uniform(-5.0, 5.0, 3)
    hi = lo + rng.uniform(0.0, 2.0, 3)
    pos = rng.uniform(-8.0, 8.0, (n + 1, 3))
    pos[n] = pos[0] + 100.0  # far behind agent 0, with agent 0's sensor
    if ndim == 2:  # the kernel's padded axis
        lo[0] = hi[0] = pos[:, 0] = 0.0
    kinds = {"gaussian": [KIND_GAUSSIAN], "quadratic": [KIND_QUADRATIC]}
    kind = rng.choice(kinds.get(family, [KIND_GAUSSIAN, KIND_QUADRATIC]), n + 1)
    pa, pb = np.log(rng.uniform(0.1, 1.0, n + 1)), rng.uniform(0.01, 5.0, n + 1)
    r2max = rng.uniform(10.0, 400.0, n + 1) if reach else np.full(n + 1, np.inf)
    kind[n], pa[n], pb[n], r2max[n] = kind[0], pa[0], pb[0], np.inf
    box = np.column_stack([lo, hi]).ravel()
    idx = np.empty(n + 1, dtype=np.int64)
    kept = idx[: _box_candidates()(n + 1, box, pos, kind, pa, pb, r2max, True, idx)]
    assert np.all(np.diff(kept) > 0)  # in index order
    axes = [np.unique(np.concatenate([np.linspace(a, b, 9), [a, b]])) for a, b in zip(lo, hi)]
    points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    r2 = ((points[None] - pos[:, None]) ** 2).sum(axis=2)
    quadratic = (kind == KIND_QUADRATIC)[:, None]
    score = np.where(quadratic, -r2, pa[:, None] - pb[:, None] * r2)
    score = np.where(r2 <= r2max[:, None], score, -np.inf)
    for j in np.setdiff1d(np.arange(n + 1), kept):
        assert np.all((score[kept].max(axis=0) > score[j]) | (score[j] == -np.inf))
    if family == "quadratic" and np.any(r2[:n].max(axis=1) <= r2max[:n]):
        assert n not in kept  # another agent reaches the whole box, far ahead of it


@pytest.mark.parametrize("ndim", [2, 3])
@pytest.mark.parametrize("family", ["gaussian", "quadratic"])
def test_row_narrowing_keeps_exact_ties_and_near_ties(ndim, family):
    """Agents on cell centres and half-cells with equal or one-ulp-apart sensors: rows
    whose candidates tie or nearly tie are narrowed without changing a label."""
    rng = np.random.default_rng([ndim, family == "gaussian"])
    if ndim == 2:
        grid = gv.Grid([0.0, 0.0], [8.0, 8.0], (80, 80))
    else:
        grid = gv.Grid([0.0, 0.0, 0.0], [4.0, 4.0, 4.0], (20, 20, 40))
    centres = [grid.axes[k] for k in range(ndim)]
    for _ in range(4):
        n = 40
        pos = np.column_stack([rng.choice(ax, n) for ax in centres])
        pos[: n // 2] += 0.05 * rng.integers(0, 2, (n // 2, ndim))  # half-cells
        pos = np.unique(pos, axis=0)
        if family == "quadratic":
            team = [gv.QuadraticSensor()] * len(pos)
        else:
            alphas = 0.3 * np.array([1.0, 1.0 + 2.0**-40, 1.0 - 2.0**-52, 4.0])
            team = [gv.GaussianSensor(0.7, float(rng.choice(alphas))) for _ in pos]
        a = gv.voronoi_pass(grid, pos, team, grid.uniform(), backend="numba")
        b = gv.voronoi_pass(grid, pos, team, grid.uniform(), backend="numpy")
        assert_same_pass(a, b)


def _threaded_pass(monkeypatch, threads, grid, pos, team, phi):
    import numba

    from gvsearch.core import config

    monkeypatch.setattr(config, "PARALLEL_MIN_CELLS", 1)
    monkeypatch.setattr(numba, "get_num_threads", lambda: threads)
    return gv.voronoi_pass(grid, pos, team, phi, search=True, backend="numba")


def test_the_parallel_sums_do_not_depend_on_the_threads(monkeypatch):
    """Each chunk of blocks has its own partial sums, and the chunks are summed in one
    order: the same bits with 1 to 6 threads sharing the chunks (the chunk count is
    fixed here), and the serial pass's labels."""
    from gvsearch.core import config

    # Tiles as blocks: 80 blocks, so that every thread count below gets 12 chunks.
    monkeypatch.setattr(config, "BLOCK_2D", (1, 1))
    rng = np.random.default_rng(11)
    grid = gv.Grid([0.0, 0.0], [9.0, 7.0], (300, 230))
    pos = random_positions(rng, grid, 40)
    team = random_team(rng, 40, radius=True, quadratic=False)
    phi = rng.random(grid.shape)
    passes = []
    for threads in (1, 2, 3, 4, 6):
        monkeypatch.setattr(config, "CHUNKS_PER_THREAD", 12 // threads)
        passes.append(_threaded_pass(monkeypatch, threads, grid, pos, team, phi))
    first = passes[0]
    for other in passes[1:]:
        assert np.array_equal(other.partition.labels, first.partition.labels)
        assert np.array_equal(other.mass, first.mass)
        assert np.array_equal(other.centroids, first.centroids)
        assert np.array_equal(other.phi, first.phi)
        assert other.objective == first.objective
    monkeypatch.setattr(config, "PARALLEL_MIN_CELLS", 1 << 40)
    assert_same_pass(gv.voronoi_pass(grid, pos, team, phi, search=True, backend="numba"), first)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork")
def test_a_forked_process_runs_the_parallel_pass(monkeypatch):
    """The pass's thread pool is the parent's only in the parent: a forked child has none
    of its threads, and a pool it inherited would wait for them forever."""
    rng = np.random.default_rng(5)
    grid = gv.Grid.square(3.0, 200)
    pos = random_positions(rng, grid, 6)
    team = random_team(rng, 6, radius=False, quadratic=False)
    phi = rng.random(grid.shape)
    parent = _threaded_pass(monkeypatch, 2, grid, pos, team, phi)
    pid = os.fork()
    if pid == 0:  # the child: never returns into pytest
        code = 1
        try:
            child = _threaded_pass(monkeypatch, 2, grid, pos, team, phi)
            code = 0 if np.array_equal(child.mass, parent.mass) else 2
        finally:
            os._exit(code)
    deadline = time.monotonic() + 60
    while (done := os.waitpid(pid, os.WNOHANG))[0] == 0 and time.monotonic() < deadline:
        time.sleep(0.02)
    if done[0] == 0:
        os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)
        pytest.fail("the forked child's parallel pass did not finish in 60 s")
    assert os.waitstatus_to_exitcode(done[1]) == 0


def test_one_compiled_sweep_serves_every_pass():
    """A machine's first run compiles the sweep (and with it the row loops, which only
    the sweep calls) once, whatever the pass: serial or threaded, 2-D or 3-D, masked or
    not, with or without a density or a search, Gaussian, quadratic or mixed teams. A
    second specialization (a literal argument, an unsigned index, a writable array where
    another pass has a read-only one) costs every user 10 s more of compilation. In a
    fresh process, so that no other test's passes count."""
    script = """
import numpy as np
import gvsearch as gv
from gvsearch.core import config
from gvsearch.core import _numba_kernel as kernel

from gvsearch.bench._bench import _DiscWithHoles

rng = np.random.default_rng(0)
cube = [gv.Grid([0.0] * 3, [4.0] * 3, (n,) * 3) for n in (20, 48)]
spaces = [gv.Grid.square(4.0, 40), gv.Grid.square(4.0, 400), *cube,
          _DiscWithHoles(gv.Grid.square(4.0, 60))]
teams = [[gv.GaussianSensor(0.8, 1.0)] * 3, [gv.QuadraticSensor()] * 3,
         [gv.GaussianSensor(0.8, 1.0), gv.QuadraticSensor(), gv.GaussianSensor(0.5, 0.3)]]
for space in spaces:
    grid = getattr(space, "grid", space)
    pos = grid.lower + rng.random((3, grid.ndim)) * (grid.upper - grid.lower)
    for team in teams:
        gv.partition(space, pos, team)
        phi = rng.random(grid.shape)
        gv.voronoi_pass(space, pos, team, phi, search=team is teams[0])
assert max(g.n_cells for g in (getattr(s, "grid", s) for s in spaces)) >= config.PARALLEL_MIN_CELLS
print(len(kernel._sweep.signatures))
"""
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True
    )
    assert out.stdout.split() == ["1"]


def test_a_block_whose_candidates_outgrow_their_arrays_runs_again():
    """Thousands of agents on a 64² grid (one block): each 32-cell row crosses the cells
    of about 20 of them, more candidates than the sweep's first arrays hold (4 per row),
    so the block runs again with larger ones, and its labels and sums are as exact."""
    from gvsearch.core import config

    rng = np.random.default_rng(11)
    grid = gv.Grid.square(8.0, 64)
    pos = rng.uniform(0.0, 8.0, (3000, 2))
    team = [gv.QuadraticSensor()] * len(pos)
    phi = rng.random(grid.shape)
    a = gv.voronoi_pass(grid, pos, team, phi, backend="numba")
    b = gv.voronoi_pass(grid, pos, team, phi, backend="numpy")
    assert_same_pass(a, b)
    # The case: the winners alone, per row of a tile, overflow the first arrays (4
    # entries per row of a tile in a whole block, the sweep's first ``cap``).
    first = 4 * config.TILE_2D[0] * config.BLOCK_2D[0] * config.BLOCK_2D[1]
    width = config.TILE_2D[1]
    winners = sum(len(np.unique(r)) for r in b.partition.labels.reshape(-1, width))
    assert winners > first


_FIRST_PASS = """
from numba.core import event
import gvsearch as gv
from gvsearch.core import _numba_backend as backend, _numba_kernel as kernel

compiled = []

class Record(event.Listener):
    def on_start(self, ev):
        pass

    def on_end(self, ev):
        compiled.append(ev.data["dispatcher"].py_func.__name__)

event.register("numba:compile", Record())
backend.compile_for_workers()  # what a sweep does before it starts its workers
grid = gv.Grid.square(4.0, 40)
team = [gv.GaussianSensor(0.8, 1.0), gv.QuadraticSensor()]
gv.voronoi_pass(grid, [[1.0, 1.0], [3.0, 2.0]], team, grid.uniform())
p = backend._apart_process
print("none" if p is None else p.wait(timeout=120))
here = kernel._COMPILED_HERE
apart = [leaf.py_func.__name__ for leaf, _, _ in kernel._leaf_types() if leaf not in here]
print(" ".join(apart + ["_finish"]))
print(" ".join(compiled))
print(" ".join(leaf.py_func.__name__ for leaf in here))
"""


@pytest.mark.skipif(
    hasattr(os, "sched_getaffinity") and len(os.sched_getaffinity(0)) < 2,
    reason="the second process starts only where two cores can run both",
)
def test_leaves_compiled_apart_serve_the_sweep(tmp_path):
    """On an empty numba cache the first pass (here, :func:`compile_for_workers`'s)
    starts a second process that compiles the sweep's leaves, compiles the sweep and a
    few leaves of its own (``_COMPILED_HERE``) meanwhile, waits for the others and
    ``_finish`` and loads them from the cache instead of compiling them, for the types
    of every pass (one more compiles nothing); on the cache they leave, no process
    starts and nothing is compiled."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}

    def first_pass():
        out = subprocess.run(
            [sys.executable, "-c", _FIRST_PASS],
            env=env,
            capture_output=True,
            text=True,
            check=True,
        )
        status, leaves, compiled, here = (out.stdout.splitlines() + ["", ""])[:4]
        return status, set(leaves.split()), compiled.split(), here.split()

    status, leaves, compiled, here = first_pass()
    assert status == "0", "no second process, or it failed"
    assert compiled.count("_sweep") == 1
    assert not leaves & set(compiled), f"compiled here: {sorted(leaves & set(compiled))}"
    assert here and set(here) <= set(compiled), "the leaves of this process's own"
    status, _, compiled, _ = first_pass()
    assert status == "none", "a process started on a warm cache"
    assert compiled == []


def test_every_compiled_function_of_the_kernels_compiles_without_ssa():
    """numba's SSA pass took a fifth of the kernel's compilation on a machine's first
    run (_numba_kernel._NoSSA): a function of the pass's or of the greedy moves' kernel
    compiled with numba's own compiler would bring it back, and compile the overloads
    it calls once more for its other flags."""
    import numba
    from numba.core import compiler, untyped_passes
    from numba.core.registry import cpu_target

    from gvsearch.core import _moves_kernel, _numba_kernel

    def passes(pipeline_class):
        # The passes of the pipelines numba builds with this compiler (none compiled).
        flags = compiler.Flags()
        made = pipeline_class(
            cpu_target.typing_context, cpu_target.target_context, None, (), None, flags, {}
        )
        return [p for manager in made.define_pipelines() for p, _ in manager.passes]

    found = {}
    for module in (_numba_kernel, _moves_kernel):
        for name, value in vars(module).items():
            if isinstance(value, numba.core.registry.CPUDispatcher):
                found[name] = pipeline = value._compiler.pipeline_class
                assert issubclass(pipeline, _numba_kernel._NoSSA), f"{name}: {pipeline}"
    assert {"_sweep", "_tile", "_finish", "_exp", "score_moves"} <= set(found)
    # Each compiler the kernels use (_NoAlias too, which sets a flag of its own) runs no
    # SSA pass; numba's own does, so the test would see one.
    assert untyped_passes.ReconstructSSA in passes(compiler.Compiler)
    for pipeline in set(found.values()):
        assert untyped_passes.ReconstructSSA not in passes(pipeline), pipeline
    # And the flag reaches numba's pipeline, which then runs no SSA pass (numba's own
    # compiler runs "reconstruct_ssa").
    times = []
    for pipeline in (compiler.Compiler, _numba_kernel._NoSSA):
        probe = numba.njit(pipeline_class=pipeline)(lambda x: x + 1.0)
        probe(1.0)
        ((cres,),) = [tuple(probe.overloads.values())]
        times.append(cres.metadata["pipeline_times"]["nopython"])
    assert any("ssa" in p for p in times[0])
    assert times[1] and not any("ssa" in p for p in times[1])


def test_a_leaf_called_with_other_types_is_a_typing_error():
    """The sweep calls its leaves through their addresses, held to the declared types:
    any other call would be undefined behaviour."""
    import numba
    from numba import types

    from gvsearch.core import _numba_kernel as kernel

    def call(values):
        return kernel._call_exps(0, values, 3)

    right = types.Array(types.float64, 1, "C")
    numba.njit(call).compile((right,))  # compiled only: there is no leaf at address 0
    wrong = types.Array(types.float32, 1, "C")
    with pytest.raises(numba.core.errors.TypingError, match="_exps is called with"):
        numba.njit(call).compile((wrong,))


def test_no_leaf_process_in_a_pool_on_one_core_or_in_an_app(monkeypatch):
    import multiprocessing
    import threading
    import types

    from gvsearch.core import _numba_backend as backend
    from gvsearch.core import _numba_kernel as kernel

    started = []
    silent, never = os.pipe()  # the output of a process that says nothing, yet

    class Process:
        def __init__(self, args, **kwargs):
            started.append((args, kwargs))
            self.stdout = os.fdopen(silent, "rb")

        def wait(self):
            return 0

    cold = types.SimpleNamespace(
        __file__=kernel.__file__,
        _tile=types.SimpleNamespace(
            _cache=types.SimpleNamespace(_cache_file=types.SimpleNamespace(_load_index=dict))
        ),
    )
    monkeypatch.setattr(backend.subprocess, "Popen", Process)
    monkeypatch.setattr(backend.atexit, "register", lambda fn, *args: None)
    monkeypatch.setattr(backend, "_apart_process", None)
    monkeypatch.setattr(backend, "_leaves_done", threading.Event())
    monkeypatch.setattr(backend, "_APART_WAIT", 0.2)
    monkeypatch.setattr(backend, "_cores", lambda: 1)
    backend._compile_apart(cold)
    monkeypatch.setattr(backend, "_cores", lambda: 2)
    monkeypatch.setattr(multiprocessing, "parent_process", lambda: object())
    backend._compile_apart(cold)
    assert started == []
    monkeypatch.setattr(multiprocessing, "parent_process", lambda: None)
    monkeypatch.setattr(sys, "frozen", True, raising=False)  # an app built by PyInstaller
    backend._compile_apart(cold)
    assert started == []
    monkeypatch.delattr(sys, "frozen")
    backend._compile_apart(cold)
    ((args, kwargs),) = started
    assert "compile_leaves()" in args[-1]
    # The sweep, compiled, waits for the process there; one that takes too long leaves
    # the rest of the leaves to this process.
    assert cold.before_leaves is backend._await_apart
    backend._await_apart()
    assert not backend._leaves_done.is_set()
    os.close(never)  # the process exits: its watcher ends, and closes its output
    assert backend._leaves_done.wait(10)
    src = os.path.dirname(os.path.dirname(os.path.dirname(kernel.__file__)))
    assert kwargs["env"]["PYTHONPATH"].split(os.pathsep)[0] == src


def test_the_first_pass_waits_for_the_leaves_not_for_the_whole_second_process():
    """The second process says when the leaves are compiled and goes on (with the moves
    kernel of a comparison); one that exits without saying so ends the wait too."""
    import threading

    from gvsearch.core import _numba_backend as backend

    says = "print('leaves', flush=True); import time; time.sleep(60)"
    for code, alive in ((says, True), ("print('nothing')", False)):
        proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)
        done = threading.Event()
        watcher = threading.Thread(target=backend._watch, args=(proc, done), daemon=True)
        watcher.start()
        try:
            assert done.wait(30)
            if alive:
                assert proc.poll() is None, "the wait lasted until the process exited"
        finally:
            proc.kill()
            proc.wait()
            watcher.join(10)
            assert proc.stdout.closed


def _parallel_setup(monkeypatch):
    from gvsearch.core import config

    monkeypatch.setattr(config, "BLOCK_2D", (1, 1))  # 49 blocks: chunks for 4 threads
    rng = np.random.default_rng(2)
    grid = gv.Grid.square(3.0, 200)
    pos = random_positions(rng, grid, 5)
    team = random_team(rng, 5, radius=False, quadratic=False)
    return grid, pos, team, rng.random(grid.shape)


@pytest.mark.parametrize("threads", [1, 3])
def test_a_pass_zeroes_the_partial_sums_its_workspace_keeps(monkeypatch, threads):
    """A workspace keeps the chunks' partial sums from pass to pass, and each sweep
    zeroes a chunk's as it takes it: sums left holding anything (NaN here, as a pass
    interrupted midway could leave them) change no bit of the next pass."""
    import numba

    from gvsearch.core import config
    from gvsearch.core._partition import evaluate
    from gvsearch.core._team import Team, Workspace

    grid, pos, team, phi = _parallel_setup(monkeypatch)
    monkeypatch.setattr(config, "PARALLEL_MIN_CELLS", 1 if threads > 1 else 1 << 40)
    monkeypatch.setattr(numba, "get_num_threads", lambda: threads)
    team, ws = Team(team), Workspace(grid)
    domain = gv.Box(grid)

    def run():
        r = evaluate(domain, pos, team, phi, search=True, backend="numba", workspace=ws)
        return [np.copy(a) for a in (r.partition.labels, r.mass, r.centroids, r.phi)] + [
            r.objective
        ]

    first = run()
    sums = ws.prepared["numba"][2].sums
    assert [a.shape[0] for a in next(iter(sums.values()))] == [
        4 * threads if threads > 1 else 1
    ] * 4
    for a in next(iter(sums.values())):
        a.fill(np.nan)
    again = run()
    for x, y in zip(first, again):
        assert np.array_equal(x, y)


def test_a_sweep_takes_the_chunks_no_other_took(monkeypatch):
    """Sweeps sharing a counter take chunks from it: a sweep that finds the first k
    taken (by other threads) labels exactly the blocks of chunks k and after, runs of
    consecutive blocks in C order, and leaves the counter past the last chunk."""
    from gvsearch.core import _numba_kernel as kernel

    grid, pos, team, phi = _parallel_setup(monkeypatch)  # 7 x 7 blocks of 32² cells
    _threaded_pass(monkeypatch, 2, grid, pos, team, phi)  # compiled and linked first
    seen = []
    compiled = kernel._sweep
    monkeypatch.setattr(kernel, "_sweep", lambda *a: seen.append(a) or compiled(*a))
    _threaded_pass(monkeypatch, 2, grid, pos, team, phi)
    _, n_chunks, geom, team3, fields, flags, *sums, leaves = seen[0]
    assert n_chunks == 8
    labels = fields[1]
    for k in (0, 3, 7):
        labels.fill(99)
        counter = np.array([k])
        compiled(counter, n_chunks, geom, team3, fields, flags, *sums, leaves)
        assert counter[0] == n_chunks + 1
        first = k * 49 // n_chunks  # the first block of chunk k
        for b in range(49):
            block = labels[0, 32 * (b // 7) : 32 * (b // 7 + 1), 32 * (b % 7) : 32 * (b % 7 + 1)]
            assert np.all(block == 99) == (b < first), (k, b)


def test_chunks_without_blocks_sum_to_zero(monkeypatch):
    """More chunks than blocks (the adapter never asks for them, a direct call may): the
    chunks with no block sum to zero, and the sweep reads no block past the grid's."""
    from gvsearch.core import _numba_kernel as kernel

    grid, pos, team, phi = _parallel_setup(monkeypatch)  # 49 blocks
    seen = []
    compiled = kernel.fused_pass
    monkeypatch.setattr(kernel, "fused_pass", lambda *a: seen.append(a) or compiled(*a))
    _threaded_pass(monkeypatch, 2, grid, pos, team, phi)
    geom, team3, fields, flags, sums, n_threads, dv, out = seen[0]
    for n_chunks in (49, 50, 98, 160):
        many = tuple(np.full((n_chunks, *a.shape[1:]), np.nan) for a in sums)
        other = np.empty_like(out)
        objective = compiled(geom, team3, fields, flags, many, n_threads, dv, other)
        # Every block in a chunk of its own, in order, between chunks of none.
        assert np.sum(many[2] == 0.0) == n_chunks - 49 and np.all(np.isfinite(many[2]))
        if n_chunks == 49:
            expected = (objective, other.copy())
        else:
            assert objective == expected[0]
            assert np.array_equal(other, expected[1])


def test_threads_with_their_own_thread_counts_pass_at_once(monkeypatch):
    """numba's thread count is per thread: two callers at once, each with its own, share
    the pass threads (a pool replaced for the other's size refused their work)."""
    import threading

    import numba

    from gvsearch.core import config

    grid, pos, team, phi = _parallel_setup(monkeypatch)
    monkeypatch.setattr(config, "PARALLEL_MIN_CELLS", 1)
    counts = threading.local()
    monkeypatch.setattr(numba, "get_num_threads", lambda: getattr(counts, "n", 2))
    ref = gv.voronoi_pass(grid, pos, team, phi, search=True, backend="numba")
    errors = []

    def caller(n):
        counts.n = n
        try:
            for _ in range(60):
                r = gv.voronoi_pass(grid, pos, team, phi, search=True, backend="numba")
                assert np.array_equal(r.partition.labels, ref.partition.labels)
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=caller, args=(n,)) for n in (2, 4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert errors == []


def test_ctrl_c_leaves_no_pass_thread_writing(monkeypatch):
    """Ctrl-C while the caller waits for the other threads reaches it once they are done,
    not while they still write the caller's arrays."""
    import threading

    from gvsearch.core import _numba_kernel as kernel

    grid, pos, team, phi = _parallel_setup(monkeypatch)
    finished = []

    def sweep(*args):
        if threading.current_thread() is not threading.main_thread():  # another's: slow
            time.sleep(0.6)
            finished.append(threading.current_thread().name)

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    monkeypatch.setattr(kernel, "_sweep", sweep)
    old = signal.signal(signal.SIGINT, interrupt)
    timer = threading.Timer(0.15, os.kill, (os.getpid(), signal.SIGINT))
    try:
        timer.start()
        with pytest.raises(KeyboardInterrupt):
            _threaded_pass(monkeypatch, 2, grid, pos, team, phi)
        done_then = len(finished)
    finally:
        timer.cancel()
        signal.signal(signal.SIGINT, old)
    assert done_then == 1


def test_an_error_in_a_pass_thread_reaches_the_caller(monkeypatch):
    import threading

    from gvsearch.core import _numba_kernel as kernel

    grid, pos, team, phi = _parallel_setup(monkeypatch)

    def sweep(*args):
        if threading.current_thread() is not threading.main_thread():
            raise MemoryError(f"in {threading.current_thread().name}")

    monkeypatch.setattr(kernel, "_sweep", sweep)
    with pytest.raises(MemoryError, match="in gvsearch-pass-"):
        _threaded_pass(monkeypatch, 3, grid, pos, team, phi)


def test_a_thread_that_outlives_the_main_thread_still_passes():
    """Python waits for a non-daemon thread at exit; its passes still run in parallel
    (a ThreadPoolExecutor takes no work once the interpreter began to shut down)."""
    script = """
import threading
import numpy as np
import gvsearch as gv
from gvsearch.core import config
config.PARALLEL_MIN_CELLS = 1
import numba
numba.get_num_threads = lambda: 2
grid = gv.Grid.square(3.0, 200)
phi = np.random.default_rng(0).random(grid.shape)
pos, team = [[0.5, 0.5], [2.0, 2.5]], [gv.GaussianSensor(0.8, 1.0)] * 2
gv.voronoi_pass(grid, pos, team, phi, search=True)

def later():
    for _ in range(50):
        gv.voronoi_pass(grid, pos, team, phi, search=True)
    print("done", flush=True)

threading.Thread(target=later).start()
"""
    out = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120
    )
    assert (out.returncode, out.stdout.split()) == (0, ["done"]), out.stderr[-2000:]


_sums = st.floats(-1e6, 1e6, allow_subnormal=True)


@settings(max_examples=200, deadline=None)
@given(
    n_chunks=st.integers(1, 9),
    n_agents=st.integers(1, 6),
    ndim=st.sampled_from([2, 3]),
    data=st.data(),
)
def test_the_compiled_finish_equals_the_reference(n_chunks, n_agents, ndim, data):
    """The kernel's _finish (the chunks' sums added up, times the cell volume, and the
    centroids) against the reference's finish, on sums of either sign and masses of
    zero, negative or tiny: what reaches the user from every numba pass."""
    from gvsearch.core._numba_kernel import _finish
    from gvsearch.core._reference import finish

    def array(shape):
        size = int(np.prod(shape))
        return np.array(data.draw(st.lists(_sums, min_size=size, max_size=size))).reshape(shape)

    s0, ha = array((n_chunks, n_agents)), array((n_chunks, n_agents))
    s0[:, 0] = data.draw(st.sampled_from([0.0, -1.0, 1e-300, 5.0])) / n_chunks
    s1, h = array((n_chunks, n_agents, 3)), array((n_chunks,))
    pos3 = np.zeros((n_agents, 3))
    pos3[:, 3 - ndim :] = array((n_agents, ndim))
    if ndim == 2:
        s1[:, :, 0] = 0.0  # a 2-D pass leaves the padded axis's sums at zero
    dv = data.draw(st.sampled_from([1.0, 0.01, 1e-6, 3.7]))
    out = np.full(n_agents * (2 + 2 * ndim), np.nan)
    objective = _finish(s0, s1, h, ha, pos3, dv, out)
    n = n_agents
    pad = 3 - ndim
    # Chunk after chunk, as the kernel adds them (numpy's sum may pair them otherwise).
    s0, s1, h, ha = (functools.reduce(np.add, a) for a in (s0, s1, h, ha))
    mass, cent, first, obj, share = finish(pos3[:, pad:], s0, s1[:, pad:], float(h), ha, dv)
    np.testing.assert_array_equal(out[:n], mass)
    np.testing.assert_array_equal(out[n : 2 * n], share)
    np.testing.assert_array_equal(out[2 * n : (2 + ndim) * n].reshape(n, ndim), cent)
    np.testing.assert_array_equal(out[(2 + ndim) * n :].reshape(n, ndim), first)
    assert objective == obj


@settings(max_examples=500, deadline=None)
@given(st.floats(-708.0, 709.0))
@example(0.0)
@example(-708.0)
@example(709.0)
@example(-700.0)
@example(-0.5 * np.log(2.0))  # the ends of the reduced argument's range
@example(0.5 * np.log(2.0))
@example(-5e-324)
def test_the_kernels_exp_is_within_an_ulp_of_exp(x):
    from gvsearch.core._numba_kernel import _exp

    exact = np.exp(np.longdouble(x))
    got = _exp(x)
    # A bound that fails: one ulp of the result is 2.2e-16 of it at most.
    assert abs(np.longdouble(got) - exact) <= np.longdouble(np.spacing(float(exact)))
