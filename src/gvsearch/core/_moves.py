"""The objective of a team for each of one agent's candidate positions, at once.

A greedy planner scores each move of an agent by the objective ``H`` (the pass's
``objective``: the uncertainty a search there would remove) of the team with the agent
moved. A pass per candidate costs a sweep of the whole grid with every agent; here one
pass without the agent gives, for every cell, the best of the others, and one sweep
scores every candidate against it (``_moves_kernel.py``).

Cells go to the same agent as in a pass of the moved team (the same scores, the same
tie rule), so each score is that pass's objective up to the order of the sums: equal to
about 1e-13 relative, not bit for bit.
"""

from __future__ import annotations

from functools import lru_cache
from types import ModuleType

import numpy as np
from numpy.typing import NDArray

from ..space._domain import Domain
from ._backends import _numba_importable
from ._numba_backend import _FLAT, _padded, _read_only
from ._partition import evaluate
from ._sensors import KIND_GAUSSIAN
from ._team import OUTSIDE, UNREACHED, Team, Workspace

__all__ = ["MoveScorer", "can_score_moves"]


def can_score_moves(team: Team, *, backend: str, occluded: bool) -> bool:
    """Whether :class:`MoveScorer` serves this team: the numba backend, no occlusion,
    and every sensor a (non-shifted) Gaussian, ranked in log space as the kernel does."""
    if backend != "numba" or occluded or team.compiled is None or not team.log_space:
        return False
    return bool(np.all(team.compiled[0] == KIND_GAUSSIAN)) and _numba_importable()


class MoveScorer:
    """Scores of an agent's candidate positions: ``evaluate(domain, p, team, phi,
    search=False).objective`` of the team ``p`` with the agent at each candidate.

    Built once per density; :meth:`prepare` takes the team and the agent that moves (one
    pass of the other agents), then each call sweeps the grid once for all the
    candidates it is given. The buffers are reused from one agent to the next: fresh
    arrays of a grid's size cost page faults on every allocation.

    Parameters
    ----------
    domain : Domain
    team : Team
        Must satisfy :func:`can_score_moves`.
    phi : ndarray of the grid's shape
        The density, zero outside the domain's mask (:meth:`Domain.restrict`).
    """

    def __init__(self, domain: Domain, team: Team, phi: NDArray[np.float64]) -> None:
        grid = domain.grid
        d = grid.ndim
        self._domain, self._team, self._phi = domain, team, phi
        self._shape3 = (1,) * (3 - d) + grid.shape
        mask = domain.mask
        self._mask = (
            _read_only(np.zeros(1, np.uint8), (1, 1, 1))
            if mask is None
            else _read_only(mask.view(np.uint8), self._shape3)
        )
        # Read-only views whatever the caller's arrays are: one compilation for all.
        self._axes = (*(_FLAT,) * (3 - d), *(_read_only(a, a.shape) for a in grid.axes))
        self._phi3 = _read_only(np.asarray(phi, dtype=np.float64), self._shape3)
        n, rows = grid.n_cells, grid.n_cells // grid.shape[-1]
        # rho, bar, kept per cell; the least bar and the base sum per row.
        self._fields = (*(np.empty(n) for _ in range(3)), np.empty(rows), np.empty(rows))
        self._workspace = Workspace(grid)
        self._sensor: tuple[float, float, float] | None = None
        self._volume = grid.cell_volume

    def prepare(self, positions: NDArray[np.float64], agent: int) -> None:
        """Score moves of ``agent`` next, the others at ``positions`` (shape (n_agents,
        n_dims); row ``agent`` is replaced by each candidate in turn)."""
        domain, team = self._domain, self._team
        grid = domain.grid
        n = positions.shape[0]
        others = [k for k in range(n) if k != agent]
        if others:
            res = evaluate(
                domain,
                positions[others],
                Team([team[k] for k in others]),
                self._phi,
                search=False,
                backend="numba",
                workspace=self._workspace,
            )
            labels, value = res.partition.labels, res.partition.value
        else:
            labels = np.full(grid.shape, UNREACHED, dtype=np.int32)
            if domain.mask is not None:
                labels[~domain.mask] = OUTSIDE
            value = np.zeros(grid.shape)
        _, pa, pb, r2max = team.compiled  # type: ignore[misc]  # can_score_moves checked it
        _kernel().others_best(
            *self._axes,
            self._phi3,
            self._mask,
            domain.mask is not None,
            _read_only(labels, self._shape3),
            _read_only(value, self._shape3),
            _read_only(_padded(positions), (len(positions), 3)),
            pa,
            pb,
            agent,
            *self._fields,
        )
        self._sensor = (float(pa[agent]), float(pb[agent]), float(r2max[agent]))

    def __call__(self, candidates: NDArray[np.float64]) -> NDArray[np.float64]:
        """The objective for each row of ``candidates`` (shape (n_candidates, n_dims))."""
        if self._sensor is None:
            raise RuntimeError("call prepare(positions, agent) before scoring moves")
        cand = _padded(np.atleast_2d(np.asarray(candidates, dtype=np.float64)))
        cand.flags.writeable = False  # a fresh array: read-only as _read_only makes them
        out: NDArray[np.float64] = _kernel().score_moves(
            *self._axes, *self._fields, *self._sensor, cand
        )
        return out * self._volume


@lru_cache(maxsize=1)
def _kernel() -> ModuleType:
    # Imported on the first call: numba compiles or loads it.
    from . import _moves_kernel

    return _moves_kernel
