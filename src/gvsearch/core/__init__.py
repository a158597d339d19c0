"""The generalized Voronoi partition: sensors, team encoding, the pass and its backends."""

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
    "equal_cutoff",
    "gradient",
    "objective",
    "partition",
    "search",
    "voronoi_pass",
]
