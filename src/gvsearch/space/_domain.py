"""Domains: where agents may be and which grid cells belong to the search space.

Everything that moves agents or samples the space goes through a :class:`Domain`: a
grid (the cells the pass runs over), a cell mask (which of those cells belong to the
search space; ``None`` for all of them), membership of points, and the projection of a
point onto the nearest free point. :class:`Box` is the paper's convex ``Q``, the whole
grid box. Polygon areas with keep-out zones implement the same interface.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._grid import Grid

if TYPE_CHECKING:
    from ._visibility import Sight

__all__ = ["Box", "Domain", "as_domain"]


class Domain(ABC):
    """The search space: a grid, the cells of it that count, and the free points.

    Attributes
    ----------
    grid : Grid
        The cells every pass runs over.
    """

    grid: Grid

    @property
    def mask(self) -> NDArray[np.bool_] | None:
        """Cells of :attr:`grid` in the search space, shape ``grid.shape``; None: all."""
        return None

    @property
    def ndim(self) -> int:
        return self.grid.ndim

    @property
    def n_cells(self) -> int:
        """Number of cells in the search space."""
        m = self.mask
        return self.grid.n_cells if m is None else int(np.count_nonzero(m))

    @property
    def volume(self) -> float:
        """Measure of the search space as the grid sees it: its cells times their volume."""
        return self.n_cells * self.grid.cell_volume

    def mean(self, field: ArrayLike) -> float:
        """Mean of a grid field over the search space's cells."""
        arr = self.grid.check_field("field", field)
        m = self.mask
        total = float(np.sum(arr if m is None else arr[m]))
        return total * self.grid.cell_volume / self.volume

    def restrict(self, name: str, field: ArrayLike) -> NDArray[np.float64]:
        """A grid field validated and set to 0 outside the search space (a new array)."""
        arr = np.array(self.grid.check_field(name, field), dtype=np.float64, order="C")
        m = self.mask
        if m is not None:
            arr[~m] = 0.0
        return arr

    @abstractmethod
    def contains(self, points: ArrayLike) -> NDArray[np.bool_]:
        """Whether each point of an ``(n, n_dims)`` array is a free point of the space."""

    @abstractmethod
    def project(self, points: ArrayLike) -> NDArray[np.float64]:
        """Each point of an ``(n, n_dims)`` array moved to the nearest free point."""

    def move(
        self, start: ArrayLike, end: ArrayLike, *, toward: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """Where agents that head from ``start`` straight toward ``end`` arrive.

        The default projects ``end`` onto the space, which is exact for a convex space
        (the segment from a free point to the projection stays free). Non-convex spaces
        override it to follow free paths; ``toward`` (shape of ``start``, optional) are
        the points the agents are heading for, which such a path leads to.
        """
        return self.project(end)

    def targets(self, centroids: ArrayLike, labels: NDArray[np.integer]) -> NDArray[np.float64]:
        """The points agents steer to, given their centroids and the partition's labels.

        In a convex space a generalized centroid is always a free point, so the default
        returns the centroids themselves; non-convex spaces move those that are not.
        """
        return np.asarray(centroids, dtype=np.float64)

    def visibility(self, positions: ArrayLike, reach: ArrayLike) -> NDArray[np.bool_] | None:
        """The cells each agent sees, for sensing that keep-out zones block (occlusion).

        Cells outside the mask block sight: a cell is seen from a point when the segment
        to its centre crosses no such cell (:mod:`gvsearch.space._visibility`).

        Parameters
        ----------
        positions : array_like of shape (n_agents, n_dims)
        reach : array_like of shape (n_agents,)
            Sensor radii (``inf``: unlimited); cells beyond them are not seen.

        Returns
        -------
        ndarray of bool of shape ``(n_agents, *grid.shape)``, or None
            None when nothing can hide a cell of this space from a point in it (no
            mask, or a convex one); the passes then run as without occlusion.
        """
        if self.mask is None:
            return None
        return self._sight.visible(positions, reach)

    @cached_property
    def _sight(self) -> Sight:
        from ._visibility import Sight

        m = self.mask
        assert m is not None
        return Sight(self.grid, m)

    @property
    def geo(self) -> dict[str, object] | None:
        """``{"crs", "origin"}`` when local coordinates are projected metres; else None."""
        return None

    def describe(self) -> str:
        return repr(self)


class Box(Domain):
    """The whole box of a grid: the paper's convex search space ``Q``.

    Parameters
    ----------
    grid : Grid

    Examples
    --------
    >>> import gvsearch as gv
    >>> box = gv.Box(gv.Grid.square(10.0, 20))
    >>> box.project([[12.0, -1.0]]).tolist()
    [[10.0, 0.0]]
    """

    def __init__(self, grid: Grid) -> None:
        if not isinstance(grid, Grid):
            raise ValueError(f"grid must be a Grid, got {type(grid).__name__}")
        self.grid = grid

    def __repr__(self) -> str:
        return f"Box({self.grid!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Box) and other.grid == self.grid

    def __hash__(self) -> int:
        return hash(self.grid)

    def contains(self, points: ArrayLike) -> NDArray[np.bool_]:
        return self.grid.contains(points)

    def project(self, points: ArrayLike) -> NDArray[np.float64]:
        return self.grid.clip(points)


def as_domain(space: Grid | Domain) -> Domain:
    """The domain of ``space``: itself, or the :class:`Box` of a bare grid."""
    if isinstance(space, Domain):
        return space
    if isinstance(space, Grid):
        return Box(space)
    raise ValueError(f"space must be a Grid or a Domain, got {type(space).__name__}")
