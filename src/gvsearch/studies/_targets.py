"""A Monte Carlo check of the probability of success: draw targets, detect them by chance.

The uncertainty density is bookkeeping: ``POS(t) = 1 - sum(phi_t)/sum(phi_0)`` claims
to be the probability that a target drawn from the prior has been detected by time t.
:func:`check_targets` tests the claim without using that bookkeeping: it draws
targets from the prior (at cell centres), and at every instant the agents searched,
detects each target still hidden with the probability the detection rule gives at
the recorded positions (``max_i f_i`` for ``"owner"``: the owner of a cell is the
agent of largest node function value; ``1 - prod_i (1 - f_i)`` for
``"independent"``), then compares the found fraction with POS(t). Under occlusion
(``settings["occlusion"]``) a sensor detects nothing in a cell it does not see, by the
line of sight the result's cell mask gives (:class:`gvsearch.space._visibility.Sight`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..results._result import SearchResult
from ..space._visibility import Sight

__all__ = ["TargetCheck", "check_targets"]


@dataclass(frozen=True)
class TargetCheck:
    """Found fraction of simulated targets against POS(t).

    Attributes
    ----------
    time, pos, found : ndarray of shape (n_times,)
        Instants, POS of the search, fraction of the ``n`` targets found by then.
    low, high : ndarray of shape (n_times,)
        Pointwise 95 % Wilson interval of the found fraction.
    band : float
        Half-width of the simultaneous band (Dvoretzky-Kiefer-Wolfowitz) at
        ``confidence``: with that probability the whole found curve stays within
        ``band`` of the true detection probability at every instant.
    n : int
    confidence : float
    """

    time: NDArray[np.float64]
    pos: NDArray[np.float64]
    found: NDArray[np.float64]
    low: NDArray[np.float64]
    high: NDArray[np.float64]
    band: float
    n: int
    confidence: float

    @property
    def max_deviation(self) -> float:
        """Largest ``|found - POS|`` over the instants."""
        return float(np.max(np.abs(self.found - self.pos)))

    @property
    def agrees(self) -> bool:
        """Whether POS stays within the simultaneous band of the found fraction."""
        return self.max_deviation <= self.band

    def table(self) -> dict[str, NDArray[np.float64]]:
        """Columns ``time, pos, found, found_lo, found_hi``."""
        return {
            "time": self.time,
            "pos": self.pos,
            "found": self.found,
            "found_lo": self.low,
            "found_hi": self.high,
        }


def _wilson(k: NDArray[np.float64], n: int, z: float = 1.959963984540054):
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def check_targets(
    result: SearchResult,
    *,
    n: int = 10_000,
    seed: int = 0,
    confidence: float = 0.99,
    phi0: NDArray[np.float64] | None = None,
) -> TargetCheck:
    """Simulate ``n`` stationary targets drawn from the prior against a recorded search.

    Parameters
    ----------
    result : SearchResult
        The search; its ``settings["detection"]`` picks the rule (default owner).
    n : int, default 10000
    seed : int, default 0
    confidence : float, default 0.99
        Of the simultaneous band.
    phi0 : ndarray of shape ``grid.shape``, optional
        The prior (default: the result's first snapshot, float32).

    Returns
    -------
    TargetCheck

    Raises
    ------
    ValueError
        For ``n < 1``, a confidence outside (0, 1), or a prior without mass.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence!r}")
    prior = np.asarray(result.phi_snapshots[0] if phi0 is None else phi0, dtype=np.float64)
    if result.mask is not None:
        prior = np.where(result.mask, prior, 0.0)
    weights = prior.ravel()
    if not weights.sum() > 0:
        raise ValueError("the prior has no mass: there is no target to draw")
    rng = np.random.default_rng(seed)
    cells = rng.choice(weights.size, size=n, p=weights / weights.sum())
    targets = result.grid.points()[cells]
    target_cells = np.column_stack(np.unravel_index(cells, result.grid.shape))
    occluded = result.settings.get("occlusion", False)
    sight = Sight(result.grid, result.mask) if occluded and result.mask is not None else None
    rule = result.settings.get("detection", "owner")
    found_at = np.full(n, -1, dtype=np.int64)
    hidden = np.arange(n)
    for t in np.flatnonzero(result.searched):
        if hidden.size == 0:
            break
        q = targets[hidden]
        miss = np.ones(hidden.size)
        best = np.zeros(hidden.size)
        seen = None if sight is None else sight.sees(result.positions[t], target_cells[hidden])
        for i, sensor in enumerate(result.sensors):
            r = np.linalg.norm(q - result.positions[t, i], axis=1)
            f = sensor.effectiveness(r)
            if seen is not None:
                f = np.where(seen[i], f, 0.0)
            miss *= 1.0 - f
            best = np.maximum(best, f)
        p = best if rule == "owner" else 1.0 - miss
        hit = rng.random(hidden.size) < p
        found_at[hidden[hit]] = t
        hidden = hidden[~hit]
    counts = np.bincount(found_at[found_at >= 0], minlength=result.time.size)
    found = np.cumsum(counts) / n
    low, high = _wilson(found * n, n)
    band = math.sqrt(math.log(2.0 / (1.0 - confidence)) / (2.0 * n))
    return TargetCheck(
        time=result.time,
        pos=result.pos,
        found=found,
        low=low,
        high=high,
        band=band,
        n=n,
        confidence=confidence,
    )
