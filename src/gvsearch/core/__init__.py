"""The generalized Voronoi partition: sensors, team encoding, the pass and its backends."""

# The kernel's tunables, as ``gvsearch.core.config`` (a plain module: free to import).
from . import config
from ._partition import (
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
from ._sensors import CustomSensor, GaussianSensor, QuadraticSensor, Sensor, equal_cutoff

__all__ = [
    "CustomSensor",
    "GaussianSensor",
    "Partition",
    "PassResult",
    "QuadraticSensor",
    "Sensor",
    "centroids",
    "check_positions",
    "config",
    "equal_cutoff",
    "gradient",
    "objective",
    "partition",
    "search",
    "voronoi_pass",
]
