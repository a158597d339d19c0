"""One agent's candidate moves scored at once (core._moves) against a pass per candidate,
and the greedy baseline that uses them."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import gvsearch as gv
from conftest import random_positions, random_team
from gvsearch.core._moves import MoveScorer, can_score_moves
from gvsearch.core._partition import evaluate
from gvsearch.core._team import Team
from gvsearch.space._domain import as_domain
from gvsearch.strategies import Greedy, _baselines
from test_kernel_masks import CellMask, _with_holes


def _objectives(domain, pos, team, phi, agent, candidates):
    """The definition: one whole pass of the moved team per candidate."""
    out = []
    for c in candidates:
        p = pos.copy()
        p[agent] = c
        out.append(evaluate(domain, p, team, phi, search=False, backend="numba").objective)
    return np.array(out)


def _domain(ndim, masked, rng):
    if ndim == 2:
        grid = gv.Grid([-3.0, 1.0], [7.0, 6.5], (int(rng.integers(30, 90)), 57))
    else:
        grid = gv.Grid([0.0, 0.0, -1.0], [6.0, 5.0, 4.0], (17, 13, int(rng.integers(8, 20))))
    if not masked:
        return as_domain(grid)
    return CellMask(grid, _with_holes(grid, rng, 2))


@pytest.mark.parametrize("ndim", [2, 3])
@pytest.mark.parametrize("radius", [False, True], ids=["unlimited", "radius"])
def test_rows_a_candidate_cannot_take_add_the_same_bits(ndim, radius):
    # Narrow sensors: most rows are out of a candidate's reach or below the others' bar,
    # and add their base sum instead of their cells; with every row's bar at -inf none
    # is skipped. The scores are the same bits either way.
    rng = np.random.default_rng([ndim, radius])
    domain = _domain(ndim, False, rng)
    grid = domain.grid
    sensors = [gv.GaussianSensor(0.8, 20.0, 1.0 if radius else None) for _ in range(5)]
    pos = random_positions(rng, grid, 5)
    phi = rng.random(grid.shape)
    scorer = MoveScorer(domain, Team(sensors), phi)
    scorer.prepare(pos, 2)
    candidates = np.concatenate([random_positions(rng, grid, 6), pos[2:3]])
    skipping = scorer(candidates)
    # The rows each candidate skips, by the rule of score_moves: out of its reach, or
    # its best score there below the row's least bar.
    row_bar = scorer._fields[3]
    *lead, z = grid.axes
    near = sum(
        np.subtract.outer(np.meshgrid(*lead, indexing="ij")[k].ravel(), candidates[:, k]) ** 2
        for k in range(len(lead))
    ) + np.min(np.subtract.outer(z, candidates[:, -1]) ** 2, axis=0)
    s = sensors[0]
    reach = np.inf if s.radius is None else s.radius**2
    skipped = (near > reach) | (np.log(s.k) - s.alpha * near <= row_bar[:, None])
    assert 0 < skipped.mean() < 1
    row_bar[:] = -np.inf  # no row below its bar: only the rows out of reach are skipped
    assert np.array_equal(scorer(candidates), skipping)
    expected = _objectives(domain, pos, Team(sensors), phi, 2, candidates)
    np.testing.assert_allclose(skipping, expected, rtol=1e-12)


@pytest.mark.parametrize("agent", [0, 1])
def test_the_bar_gives_tied_cells_to_the_lower_index(agent):
    # Equal sensors mirrored about x = 2 and a column of cell centres on x = 2: those
    # cells tie, and a pass gives them to agent 0, whichever of the two moves. The cells
    # the moving agent takes by the scorer's bar must be those a pass gives it.
    grid = gv.Grid([0.0, 0.0], [4.0, 4.0], (5, 4))
    team = Team([gv.GaussianSensor(0.8, 0.3)] * 2)
    pos = np.array([[1.0, 2.0], [3.0, 2.0]])
    phi = np.ones(grid.shape)
    scorer = MoveScorer(as_domain(grid), team, phi)
    scorer.prepare(pos, agent)
    labels = evaluate(
        as_domain(grid), pos, team, phi, search=False, backend="numba"
    ).partition.labels
    assert (labels[2] == 0).all()  # the tie the test is about
    _, pa, pb, _ = team.compiled
    x, y = (np.subtract.outer(a, p) for a, p in zip(grid.axes, pos[agent]))
    score = pa[agent] - pb[agent] * ((0.0 + x[:, None] ** 2) + y[None, :] ** 2)
    bar = scorer._fields[1].reshape(grid.shape)
    np.testing.assert_array_equal(score > bar, labels == agent)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    ndim=st.sampled_from([2, 3]),
    masked=st.booleans(),
    radius=st.booleans(),
    n=st.integers(1, 7),
)
def test_the_scores_are_the_objectives_of_a_pass_per_candidate(seed, ndim, masked, radius, n):
    rng = np.random.default_rng(seed)
    domain = _domain(ndim, masked, rng)
    grid = domain.grid
    sensors = random_team(rng, n, radius=radius)
    team = Team(sensors)
    pos = random_positions(rng, grid, n)
    phi = domain.restrict("phi", rng.random(grid.shape))
    scorer = MoveScorer(domain, team, phi)
    # Two agents in turn with one scorer: nothing of the first one's stays behind.
    for agent in rng.permutation(n)[:2]:
        candidates = np.concatenate(
            [
                random_positions(rng, grid, 5),
                pos[:1],  # on another agent
                pos[agent] + rng.normal(scale=0.3, size=(3, ndim)),
            ]
        )
        scorer.prepare(pos, int(agent))
        np.testing.assert_allclose(
            scorer(candidates),
            _objectives(domain, pos, team, phi, int(agent), candidates),
            rtol=1e-12,
            atol=1e-300,
        )


def test_one_candidate_at_a_time_and_a_batch_agree():
    rng = np.random.default_rng(3)
    domain = _domain(2, True, rng)
    team = Team(random_team(rng, 4, radius=True))
    pos = random_positions(rng, domain.grid, 4)
    phi = domain.restrict("phi", rng.random(domain.grid.shape))
    scorer = MoveScorer(domain, team, phi)
    with pytest.raises(RuntimeError, match="prepare"):
        scorer(pos[:1])
    scorer.prepare(pos, 2)
    cands = random_positions(rng, domain.grid, 6)
    batch = scorer(cands)
    assert [scorer(c[None])[0] for c in cands] == list(batch)  # the same sums, per candidate
    assert scorer(cands[0]).shape == (1,)


@pytest.mark.parametrize(
    "sensors, backend, occluded, ok",
    [
        ([gv.GaussianSensor(0.8, 0.5)] * 2, "numba", False, True),
        ([gv.GaussianSensor(0.8, 0.5)] * 2, "numpy", False, False),
        ([gv.GaussianSensor(0.8, 0.5)] * 2, "numba", True, False),
        ([gv.GaussianSensor(0.8, 0.5), gv.QuadraticSensor()], "numba", False, False),
        (
            [gv.CustomSensor(lambda r2: np.exp(-r2), lambda r2: -np.exp(-r2))] * 2,
            "numba",
            False,
            False,
        ),
    ],
)
def test_what_the_scorer_serves(sensors, backend, occluded, ok):
    assert can_score_moves(Team(sensors), backend=backend, occluded=occluded) is ok


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_greedy_moves_as_with_a_pass_per_candidate(seed, monkeypatch):
    """The batched scores pick the very moves a pass per candidate picks (their last-bit
    differences could only turn a near-tie, which random scenes do not have)."""
    rng = np.random.default_rng(seed)
    grid = gv.Grid.square(8.0, 48)
    team = random_team(rng, 3)
    p0 = random_positions(rng, grid, 3)
    phi = grid.uniform()
    opts = gv.SimulationOptions(strategy=Greedy(speed=0.7), target=0.0, max_time=6)
    batched = gv.Simulation(grid, p0, team, phi, options=opts).run()
    monkeypatch.setattr(_baselines, "can_score_moves", lambda *a, **k: False)
    per_pass = gv.Simulation(grid, p0, team, phi, options=opts).run()
    assert np.array_equal(batched.positions, per_pass.positions)
    np.testing.assert_allclose(batched.objective, per_pass.objective, rtol=1e-12)


@pytest.mark.parametrize("density", [1.0, 1e300])
def test_cells_scored_below_the_split_range_count(density):
    """Below log f = -700 the kernel takes exp(log f) itself, down to the subnormals: a
    sensor far narrower than a cell, which reaches no centre above that, still ranks its
    moves (and with a density of 1e300 the values are far from negligible)."""
    grid = gv.Grid([0.0, 0.0], [8.0, 8.0], (8, 8))  # centres at 0.5, 1.5, ...
    domain = as_domain(grid)
    team = Team([gv.GaussianSensor(0.5, 2900.0), gv.GaussianSensor(0.5, 2900.0)])
    pos = np.array([[4.0, 4.0], [0.0, 8.0]])  # both between centres: nothing above -700
    phi = np.full(grid.shape, density)
    # log f at the nearest centres: -1450 (0 in any case), -726 (two), -711 and -740.
    candidates = np.array([[4.0, 4.0], [4.0, 3.5], [3.995, 3.5], [3.857, 3.857]])
    scorer = MoveScorer(domain, team, phi)
    for agent in (0, 1):
        scorer.prepare(pos, agent)
        got = scorer(candidates)
        want = _objectives(domain, pos, team, phi, agent, candidates)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=0.0)
        assert np.argmax(got) == np.argmax(want)


@pytest.mark.parametrize("radius", [None, 1.0])
def test_greedy_breaks_the_ties_of_a_symmetric_scene_as_a_pass_per_candidate(radius, monkeypatch):
    """One agent at the centre of a square of uniform density: moves mirror each other,
    their objectives tie but for rounding, which differs between the scorer and a pass."""
    grid = gv.Grid.square(6.0, 60)
    team = [gv.GaussianSensor(0.8, 2.0, radius=radius)]
    p0 = np.array([[3.0, 3.0]])
    opts = gv.SimulationOptions(strategy=Greedy(speed=0.5), target=0.0, max_time=6)
    batched = gv.Simulation(grid, p0, team, grid.uniform(), options=opts).run()
    monkeypatch.setattr(_baselines, "can_score_moves", lambda *a, **k: False)
    per_pass = gv.Simulation(grid, p0, team, grid.uniform(), options=opts).run()
    assert np.array_equal(batched.positions, per_pass.positions)


_ENTRY_TYPES = """
import numpy as np
import gvsearch as gv
from gvsearch.core import _moves_kernel as kernel
from gvsearch.core._moves import MoveScorer
from gvsearch.core._team import Team
from gvsearch.bench._bench import _DiscWithHoles
from gvsearch.space._domain import as_domain

grid = gv.Grid.square(10.0, 30)
for domain in (as_domain(grid), _DiscWithHoles(grid)):
    team = Team([gv.GaussianSensor(0.8, 1.0), gv.GaussianSensor(0.7, 2.0, 1.5)])
    scorer = MoveScorer(domain, team, domain.grid.uniform())
    scorer.prepare(np.array([[4.0, 4.0], [6.0, 5.0]]), 1)
    scorer(np.array([[5.0, 4.0], [4.5, 5.5]]))
for fn, args in kernel._entry_types():
    assert fn.signatures == [args], (fn.__name__, fn.signatures, args)
"""


def test_the_moves_kernel_is_compiled_apart_for_the_types_the_scorer_calls():
    """``gvsearch compare``'s second process compiles the moves kernel for the types
    of ``_entry_types``: they must be those the scorer calls it with (in a fresh process,
    whose dispatchers hold only what it called)."""
    import subprocess
    import sys

    subprocess.run([sys.executable, "-c", _ENTRY_TYPES], check=True)
