"""The search space: the discretized box ``Q`` and the domains that motion goes through."""

from ._area import Area, AreaError
from ._domain import Box, Domain
from ._grid import Grid

__all__ = ["Area", "AreaError", "Box", "Domain", "Grid"]
