"""gvsearch: heterogeneous multi-agent search with generalized Voronoi partitions.

Implements Guruprasad & Ghose, "Generalized Voronoi Partition Based Multi-Agent Search
using Heterogeneous Sensors": the generalized partition, generalized centroids, the
objective and its gradient, the search update, proportional, saturated and
constant-speed control, and the HSDS and HCDS search strategies, in 2-D and 3-D.
"""

from .control import ConstantSpeed, ControlLaw, Proportional, Saturated
from .grid import Grid
from .partition import (
    Partition,
    PassResult,
    centroids,
    check_positions,
    gradient,
    objective,
    partition,
    search,
    voronoi_pass,
)
from .result import SearchResult
from .scenario import Scenario, ScenarioError, load_scenario, run
from .sensors import CustomSensor, GaussianSensor, QuadraticSensor, Sensor
from .strategies import Progress, Simulation, simulate
from .sweep import SweepError, sweep

__version__ = "0.1.0"

__all__ = [
    "ConstantSpeed",
    "ControlLaw",
    "CustomSensor",
    "GaussianSensor",
    "Grid",
    "Partition",
    "PassResult",
    "Progress",
    "Proportional",
    "QuadraticSensor",
    "Saturated",
    "Scenario",
    "ScenarioError",
    "SearchResult",
    "Sensor",
    "Simulation",
    "SweepError",
    "__version__",
    "centroids",
    "check_positions",
    "gradient",
    "load_scenario",
    "objective",
    "partition",
    "run",
    "search",
    "simulate",
    "sweep",
    "voronoi_pass",
]
