"""Decentralized execution: every agent computes its own cell from its neighbours' messages.

The paper's Theorem 3 and Remarks 2-5: the partition, the centroids and the control
laws are spatially distributed. Here each :class:`Agent` holds its own copy of the
density and computes its cell over only the window of the grid it can win, from the
states its neighbours broadcast; search events flood the team so every copy receives
every search. With enough range (:func:`sufficient_comm_range`) and no loss the run
equals the central one (``docs/decentralized.md``).
"""

from ._agent import Agent, Vote, apply_search, local_pass, own_control
from ._bus import MessageBus, SearchEvent, State
from ._simulation import (
    CommRanges,
    Communication,
    DecentralizedRun,
    DecentralizedSimulation,
    comm_ranges,
    communication_from_dict,
    simulate_decentralized,
    simulate_scenario,
    sufficient_comm_range,
)
from ._window import Window, WindowGrid, candidate_window

__all__ = [
    "Agent",
    "CommRanges",
    "Communication",
    "DecentralizedRun",
    "DecentralizedSimulation",
    "MessageBus",
    "SearchEvent",
    "State",
    "Vote",
    "Window",
    "WindowGrid",
    "apply_search",
    "candidate_window",
    "comm_ranges",
    "communication_from_dict",
    "local_pass",
    "own_control",
    "simulate_decentralized",
    "simulate_scenario",
    "sufficient_comm_range",
]
