"""Search strategies as objects: HSDS and HCDS (Sections VI, VII, IX), and the protocol.

A strategy decides two things each time step, and :class:`~gvsearch.Simulation` does
the rest (moving the agents inside the domain, the passes, the search bookkeeping,
records, checkpoints):

* :meth:`Strategy.velocities`: where the team heads this step;
* when to search: at once on arrival (:attr:`Strategy.searches_on_arrival`, the HCDS
  rhythm, fused with the pass that computes the next centroids), or after a pass
  without search, when :meth:`Strategy.ready_to_search` says so (the HSDS rhythm, and
  its search at time instant 0).

* **HSDS** (sequential deploy and search): move toward the generalized centroids until
  every agent is within ``tolerance`` of its centroid (or ``max_deploy_steps`` steps
  have passed since the last search), then search at that same time instant.
* **HCDS** (combined deploy and search): at every time step compute the centroids,
  move one step, then search at the new positions.
"""

from __future__ import annotations

import dataclasses
from abc import ABC
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from ._simulation import Simulation

__all__ = ["HCDS", "HSDS", "STRATEGIES", "Strategy", "make_strategy", "strategy_from_dict"]

#: Per-run state a strategy keeps between steps: named arrays, saved in checkpoints.
State = dict[str, NDArray[Any]]


class Strategy(ABC):
    """How a team moves and when it searches.

    Subclasses are frozen dataclasses of their parameters with a class attribute
    ``name`` (the key in scenario files) and override the hooks they need.
    Per-run state goes in the dictionary that :meth:`start` returns, never in the
    strategy object itself, so one strategy object serves many runs and checkpoints
    hold everything.
    """

    name: ClassVar[str]
    #: Search right after every move (HCDS); otherwise ask :meth:`ready_to_search`.
    searches_on_arrival: ClassVar[bool] = True

    def start(self, sim: Simulation) -> State:
        """Per-run state, made once at time instant 0 (empty by default)."""
        return {}

    def velocities(self, sim: Simulation, state: State) -> NDArray[np.float64]:
        """Velocities of the team for the next step, shape (n_agents, n_dims).

        The default is the simulation's control law toward the current targets
        (the generalized centroids, moved into the domain where they are not free).
        """
        return sim.control.velocity(sim.positions, sim.targets)

    def waypoints(self, sim: Simulation, state: State) -> NDArray[np.float64] | None:
        """The points the team heads for this step, or None for "straight ahead".

        A non-convex domain routes each agent along the shortest free path to its
        waypoint, covering the distance its velocity gives. The default is
        :attr:`Simulation.targets`, where :meth:`velocities` steers; a strategy that
        steers elsewhere overrides both.
        """
        return sim.targets

    def ready_to_search(self, sim: Simulation, state: State) -> bool:
        """Whether to search now, after a pass without search (never, by default)."""
        return False

    def describe(self) -> dict[str, Any]:
        """The name and parameters, JSON-ready (inverse: :func:`strategy_from_dict`)."""
        params: dict[str, Any] = dataclasses.asdict(self) if dataclasses.is_dataclass(self) else {}
        return {"name": self.name, **params}


@dataclasses.dataclass(frozen=True)
class HCDS(Strategy):
    """Combined deploy and search: move one step, search at the new positions."""

    name: ClassVar[str] = "hcds"
    searches_on_arrival: ClassVar[bool] = True


@dataclasses.dataclass(frozen=True)
class HSDS(Strategy):
    """Sequential deploy and search: deploy until converged, then search.

    Convergence uses the simulation's ``tolerance`` and ``max_deploy_steps``. HSDS
    searches at most once per time instant; after a search it steers toward the
    centroids of the updated density.
    """

    name: ClassVar[str] = "hsds"
    searches_on_arrival: ClassVar[bool] = False

    def ready_to_search(self, sim: Simulation, state: State) -> bool:
        opts = sim.options
        cap = opts.max_deploy_steps
        if cap is not None and sim.steps_since_search >= cap:
            return True
        err = np.linalg.norm(sim.positions - sim.targets, axis=1)
        return bool(np.all(err <= opts.tolerance))


#: Strategy name -> class; other modules (the baselines) register theirs here.
STRATEGIES: dict[str, type[Strategy]] = {"hsds": HSDS, "hcds": HCDS}


def make_strategy(strategy: Strategy | str) -> Strategy:
    """A strategy object from itself or a registered name (raises ValueError)."""
    if isinstance(strategy, Strategy):
        return strategy
    if isinstance(strategy, str) and strategy in STRATEGIES:
        return STRATEGIES[strategy]()
    names = ", ".join(repr(n) for n in STRATEGIES)
    raise ValueError(f"strategy must be a Strategy or one of {names}, got {strategy!r}")


def strategy_from_dict(data: dict[str, Any] | str) -> Strategy:
    """Inverse of :meth:`Strategy.describe`."""
    if isinstance(data, str):
        return make_strategy(data)
    params = dict(data)
    name = params.pop("name", None)
    if name not in STRATEGIES:
        names = ", ".join(repr(n) for n in STRATEGIES)
        raise ValueError(f"strategy.name must be one of {names}, got {name!r}")
    return STRATEGIES[str(name)](**params)
