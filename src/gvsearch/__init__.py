"""gvsearch: heterogeneous multi-agent search with generalized Voronoi partitions.

Implements Guruprasad & Ghose, "Generalized Voronoi Partition Based Multi-Agent Search
using Heterogeneous Sensors": the generalized partition, generalized centroids, the
objective and its gradient, the search update, proportional, saturated and
constant-speed control, and the HSDS and HCDS search strategies, in 2-D and 3-D.

The package is laid out by job (``docs/architecture.md``): ``space`` (grids, domains),
``core`` (sensors and the partition pass), ``results``, ``strategies`` (control laws,
HSDS, HCDS, the simulation), ``scenarios`` (TOML files), ``runs`` (the library runner
and run folders), ``figures``, ``studies`` (sweeps), ``paper`` (the reproduction) and
``cli``. Everything a user needs is importable from ``gvsearch`` itself.

The names below are imported on first use (PEP 562): ``import gvsearch`` stays cheap, and
a command or script pays only for the submodules it touches (numba, matplotlib, scipy and
pydantic take a tenth of a second or more each).
"""

from typing import TYPE_CHECKING

from ._lazy import lazy_attributes

if TYPE_CHECKING:
    from ._io import OutputBusyError, OutputError
    from .core import (
        CustomSensor,
        GaussianSensor,
        Partition,
        PassResult,
        QuadraticSensor,
        Sensor,
        centroids,
        check_positions,
        gradient,
        objective,
        partition,
        search,
        voronoi_pass,
    )
    from .decentralized import Agent
    from .results import SearchResult
    from .runs import run
    from .scenarios import Scenario, ScenarioError, load_scenario
    from .space import Area, AreaError, Box, Domain, Grid
    from .strategies import (
        HCDS,
        HSDS,
        ConstantSpeed,
        ControlLaw,
        Progress,
        Proportional,
        Saturated,
        Simulation,
        SimulationOptions,
        Strategy,
        simulate,
    )
    from .studies import SweepError, sweep

__version__ = "0.2.0"

__all__ = [
    "HCDS",
    "HSDS",
    "Agent",
    "Area",
    "AreaError",
    "Box",
    "ConstantSpeed",
    "ControlLaw",
    "CustomSensor",
    "Domain",
    "GaussianSensor",
    "Grid",
    "OutputBusyError",
    "OutputError",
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
    "SimulationOptions",
    "Strategy",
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

__getattr__, __dir__ = lazy_attributes(
    __name__,
    {
        "._io": ("OutputBusyError", "OutputError"),
        ".core": (
            "CustomSensor",
            "GaussianSensor",
            "Partition",
            "PassResult",
            "QuadraticSensor",
            "Sensor",
            "centroids",
            "check_positions",
            "gradient",
            "objective",
            "partition",
            "search",
            "voronoi_pass",
        ),
        ".decentralized": ("Agent",),
        ".results": ("SearchResult",),
        ".runs": ("run",),
        ".scenarios": ("Scenario", "ScenarioError", "load_scenario"),
        ".space": ("Area", "AreaError", "Box", "Domain", "Grid"),
        ".strategies": (
            "HCDS",
            "HSDS",
            "ConstantSpeed",
            "ControlLaw",
            "Progress",
            "Proportional",
            "Saturated",
            "Simulation",
            "SimulationOptions",
            "Strategy",
            "simulate",
        ),
        ".studies": ("SweepError", "sweep"),
    },
    __all__,
)
