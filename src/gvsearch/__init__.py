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
pydantic are each tenths of a second).
"""

import importlib
from typing import TYPE_CHECKING, Any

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

#: Each public name and the submodule (relative to this package) that defines it.
_LAZY = {
    "OutputBusyError": "._io",
    "OutputError": "._io",
    "CustomSensor": ".core",
    "GaussianSensor": ".core",
    "Partition": ".core",
    "PassResult": ".core",
    "QuadraticSensor": ".core",
    "Sensor": ".core",
    "centroids": ".core",
    "check_positions": ".core",
    "gradient": ".core",
    "objective": ".core",
    "partition": ".core",
    "search": ".core",
    "voronoi_pass": ".core",
    "Agent": ".decentralized",
    "SearchResult": ".results",
    "run": ".runs",
    "Scenario": ".scenarios",
    "ScenarioError": ".scenarios",
    "load_scenario": ".scenarios",
    "Area": ".space",
    "AreaError": ".space",
    "Box": ".space",
    "Domain": ".space",
    "Grid": ".space",
    "HCDS": ".strategies",
    "HSDS": ".strategies",
    "ConstantSpeed": ".strategies",
    "ControlLaw": ".strategies",
    "Progress": ".strategies",
    "Proportional": ".strategies",
    "Saturated": ".strategies",
    "Simulation": ".strategies",
    "SimulationOptions": ".strategies",
    "Strategy": ".strategies",
    "simulate": ".strategies",
    "SweepError": ".studies",
    "sweep": ".studies",
}


def __getattr__(name: str) -> Any:
    try:
        module = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(module, __name__), name)
    # Cached in the module namespace, so __getattr__ runs once per name.
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
