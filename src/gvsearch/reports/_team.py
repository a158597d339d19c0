"""What each agent did in a run: distance, time moving, searches and share of the POS."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

import gvsearch as gv

__all__ = ["VORONOI", "TeamRow", "pos_shares", "team_rows"]

#: Strategies whose searches act on the generalized Voronoi partition of the agents.
VORONOI = ("hsds", "hcds")


def pos_shares(result: gv.SearchResult) -> tuple[NDArray[np.float64], NDArray[np.int64]] | None:
    """Each agent's part of the probability of success, and the searches it took part in.

    A search multiplies the density in each agent's cell by that agent's detection
    function, so the uncertainty it removes splits exactly along the partition of the
    agents' positions at that instant. The densities before and after each search are
    the saved snapshots (phi changes only at searches).

    Returns
    -------
    (shares, searches) : ndarray of shape (n_agents,) each, or None
        ``shares[i]`` is the uncertainty agent ``i`` removed over the initial total
        (they sum to the POS at the horizon); ``searches[i]`` counts the searches at
        which its cell held any cell of the grid. None when the run kept no density at
        some search (``save_phi = "none"``).
    """
    snap_t = result.snapshot_time
    total0 = float(np.sum(result.phi_snapshots[0], dtype=np.float64))
    n = result.n_agents
    shares = np.zeros(n)
    counts = np.zeros(n, dtype=np.int64)
    if total0 <= 0:
        return None
    for i in np.flatnonzero(result.searched):
        t = result.time[i]
        after = np.flatnonzero(snap_t == t)
        before = np.flatnonzero(snap_t < t)
        if not after.size or not before.size:
            return None
        removed = result.phi_snapshots[before[-1]].astype(np.float64) - result.phi_snapshots[
            after[-1]
        ].astype(np.float64)
        labels = result.labels_at(result.positions[i])
        owned = labels >= 0
        shares += np.bincount(labels[owned], weights=removed[owned], minlength=n)
        counts += np.bincount(labels[owned], minlength=n) > 0
    return shares / total0, counts


@dataclass(frozen=True)
class TeamRow:
    """One line of a run's team table."""

    agent: int
    sensor: str
    speed: str
    distance: float
    duration: float
    searches: int | None
    pos_share: float | None


def _speed(scenario: dict[str, Any], control: dict[str, Any], agent: int) -> str:
    agents = scenario.get("agents")
    own = agents[agent] if isinstance(agents, list) and agent < len(agents) else {}
    law = control.get("law", "proportional")
    if law == "constant_speed":
        value = own.get("speed", control.get("speed"))
        return "—" if value is None else f"{value:g} (constant)"
    if law == "saturated":
        value = own.get("max_speed", control.get("max_speed"))
        return "—" if value is None else f"≤ {value:g}"
    gain = control.get("gain")
    return f"gain {gain:g} × distance" if gain is not None else "proportional"


def team_rows(
    result: gv.SearchResult, scenario: dict[str, Any], summary: dict[str, Any]
) -> list[TeamRow]:
    """The team table of a run: one row per agent.

    ``duration`` is the time of the agent's last move (0 for an agent that never moved).
    Shares of POS are ``summary.json``'s ``pos_share`` when it has them, else computed
    by :func:`pos_shares` for the Voronoi strategies (HSDS, HCDS); searches per agent
    are those at which its cell was not empty (for other strategies, every search).
    """
    split = pos_shares(result) if result.strategy in VORONOI else None
    given = summary.get("pos_share")
    if isinstance(given, list) and len(given) == result.n_agents:
        counts = split[1] if split else np.full(result.n_agents, result.n_searches)
        split = (np.asarray(given, dtype=float), counts)
    # A run saved without its scenario still records its control law.
    control = scenario.get("control") or result.settings.get("control", {})
    moved = np.any(np.diff(result.positions, axis=0) != 0, axis=2)  # (n_steps, n_agents)
    rows = []
    for a in range(result.n_agents):
        steps = np.flatnonzero(moved[:, a])
        rows.append(
            TeamRow(
                agent=a,
                sensor=result.sensors[a].describe(),
                speed=_speed(scenario, control, a),
                distance=float(result.path_length[a]),
                duration=float(result.time[steps[-1] + 1] - result.time[0]) if steps.size else 0.0,
                searches=None if split is None else int(split[1][a]),
                pos_share=None if split is None else float(split[0][a]),
            )
        )
    return rows
