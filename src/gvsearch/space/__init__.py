"""The search space: the discretized box ``Q`` and the domains that motion goes through."""

from ._domain import Box, Domain
from ._grid import Grid

__all__ = ["Box", "Domain", "Grid"]
