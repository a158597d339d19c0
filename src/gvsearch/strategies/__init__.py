"""Moving and searching: control laws, the strategies HSDS and HCDS, the simulation loop."""

from ._baselines import ExpandingSquare, Greedy, Lawnmower, RandomWalk, sweep_width
from ._control import ConstantSpeed, ControlLaw, Proportional, Saturated
from ._options import SimulationOptions
from ._simulation import Progress, Simulation, simulate
from ._strategy import HCDS, HSDS, STRATEGIES, Strategy

__all__ = [
    "HCDS",
    "HSDS",
    "STRATEGIES",
    "ConstantSpeed",
    "ControlLaw",
    "ExpandingSquare",
    "Greedy",
    "Lawnmower",
    "Progress",
    "Proportional",
    "RandomWalk",
    "Saturated",
    "Simulation",
    "SimulationOptions",
    "Strategy",
    "simulate",
    "sweep_width",
]
