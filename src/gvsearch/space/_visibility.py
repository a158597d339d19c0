"""Line of sight on the grid: which cells each agent sees past the cells outside the space.

A cell of the search space is *visible* from a point ``p`` when the straight segment
from ``p`` to the cell's centre passes through no grid cell outside the space (a cell
of a keep-out hole, or outside a non-convex area), the cell containing ``p`` itself
excepted: an agent near the boundary stands in a cell whose centre may not be free,
and must not be blind for it. This is the raster version of "the segment crosses a
keep-out polygon or leaves the area": the two agree except for segments that pass
within half a cell diagonal of the polygon's boundary (``docs/areas.md``).

Each segment is walked cell by cell (Amanatides & Woo's traversal, in cell units), and
where the Euclidean distance transform of the blocked cells says the nearest blocked
cell is far away, the walk jumps ahead by that distance less a cell diagonal: a jump
of that length cannot touch a blocked cell (the walk's point lies within half a
diagonal of its cell's centre, a blocked cell's points within half a diagonal of
theirs). Open water costs a few steps per cell, a cluttered shore one per cell crossed.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._jit import njit
from ._grid import Grid

__all__ = ["Sight", "line_of_sight"]

#: Jumps shorter than this many cells are walked cell by cell instead.
_MIN_JUMP = 1.0
#: Distance to the nearest blocked cell centre that a jump leaves untouched, in cells:
#: a cell diagonal (sqrt 2) plus a margin that keeps rounding off blocked cells.
_JUMP_MARGIN = 1.5


class Sight:
    """Line of sight on one grid and mask, prepared once for many positions.

    Parameters
    ----------
    grid : Grid
        A 2-D grid.
    mask : ndarray of bool of shape ``grid.shape``
        Cells of the search space; the others block sight.

    Attributes
    ----------
    blocks : bool
        Whether any sight line can be blocked. False when every grid cell whose centre
        lies in the convex hull of the free cells' centres is free (a convex area: no
        segment between its points leaves it), and the visibility is then everything
        in reach; deciding it from the mask alone makes a result's mask enough to
        recompute what its agents saw.

    Raises
    ------
    ValueError
        For a grid that is not 2-D or a mask of another shape.
    """

    def __init__(self, grid: Grid, mask: NDArray[np.bool_]) -> None:
        if grid.ndim != 2:
            raise ValueError(f"occlusion is built for 2-D areas, got a {grid.ndim}-D grid")
        free = np.ascontiguousarray(mask, dtype=np.bool_)
        if free.shape != grid.shape:
            raise ValueError(f"mask must have shape {grid.shape}, got {free.shape}")
        self.grid = grid
        self.free = free
        self.blocks = _blocks(free)
        self.clearance = _clearance(free) if self.blocks else np.empty((0, 0))

    def _cell_units(self, positions: ArrayLike) -> NDArray[np.float64]:
        p = np.ascontiguousarray(positions, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 2:
            raise ValueError(f"positions must have shape (n_agents, 2), got {p.shape}")
        # The walks run in cell units: cell (i, j) is the unit square at (i, j).
        return np.ascontiguousarray((p - self.grid.lower) / self.grid.spacing)

    def visible(self, positions: ArrayLike, reach: ArrayLike) -> NDArray[np.bool_] | None:
        """The cells each agent sees, within its reach.

        Parameters
        ----------
        positions : array_like of shape (n_agents, 2)
        reach : array_like of shape (n_agents,)
            Distance beyond which an agent's sensor sees nothing (``inf``: no limit);
            cells further than that from the agent are reported not visible.

        Returns
        -------
        ndarray of bool of shape ``(n_agents, *grid.shape)``, or None
            True where the cell is free, within reach and in sight of the agent; None
            when nothing can block sight (:attr:`blocks` is False).
        """
        uv = self._cell_units(positions)
        r = np.ascontiguousarray(reach, dtype=np.float64).reshape(-1)
        if r.shape != (uv.shape[0],):
            raise ValueError(f"reach must have shape ({uv.shape[0]},), got {r.shape}")
        if not self.blocks:
            return None
        out = np.zeros((uv.shape[0], *self.grid.shape), dtype=np.bool_)
        _raster(self.free, self.clearance, uv, r, self.grid.spacing, out)
        return out

    def sees(self, positions: ArrayLike, cells: ArrayLike) -> NDArray[np.bool_]:
        """Whether each agent sees each of some free cells.

        Parameters
        ----------
        positions : array_like of shape (n_agents, 2)
        cells : array_like of int of shape (n_cells, 2)
            Indices ``(ix, iy)`` of free cells.

        Returns
        -------
        ndarray of bool of shape (n_agents, n_cells)
        """
        uv = self._cell_units(positions)
        ij = np.ascontiguousarray(cells, dtype=np.int64).reshape(-1, 2)
        out = np.ones((uv.shape[0], ij.shape[0]), dtype=np.bool_)
        if self.blocks:
            _at_cells(self.free, self.clearance, uv, ij, out)
        return out


def line_of_sight(
    grid: Grid, mask: NDArray[np.bool_], positions: ArrayLike, reach: ArrayLike
) -> NDArray[np.bool_] | None:
    """:meth:`Sight.visible` of a grid and mask prepared for one call."""
    return Sight(grid, mask).visible(positions, reach)


def _blocks(free: NDArray[np.bool_]) -> bool:
    """Whether a blocked cell's centre lies inside the convex hull of the free centres."""
    from scipy.spatial import ConvexHull, QhullError

    blocked = np.argwhere(~free)
    if blocked.size == 0:
        return False
    try:
        hull = ConvexHull(np.argwhere(free).astype(np.float64))
    except QhullError:  # the free centres are collinear (or fewer than three)
        return True
    # Facets are a x + b <= 0 inside; strictly inside (beyond rounding) counts.
    a, b = hull.equations[:, :2], hull.equations[:, 2]
    for chunk in np.array_split(blocked, max(1, blocked.shape[0] // 65536)):
        if np.any(np.all(chunk @ a.T + b < -1e-9, axis=1)):
            return True
    return False


def _clearance(free: NDArray[np.bool_]) -> NDArray[np.float64]:
    """Distance in cells from each cell centre to the nearest blocked cell centre."""
    from scipy.ndimage import distance_transform_edt

    return np.asarray(distance_transform_edt(free), dtype=np.float64)


@njit()
def _sees(free, clear, px, py, qi, qj):  # pragma: no cover
    """Whether the segment from (px, py) to the centre of cell (qi, qj) stays free."""
    nx, ny = free.shape
    ix = min(max(int(np.floor(px)), 0), nx - 1)
    iy = min(max(int(np.floor(py)), 0), ny - 1)
    dx = qi + 0.5 - px
    dy = qj + 0.5 - py
    length = np.sqrt(dx * dx + dy * dy)
    sx = 1 if dx > 0 else -1
    sy = 1 if dy > 0 else -1
    # t in [0, 1] along the segment; tdx, tdy: its growth per cell crossed along x, y.
    tdx = 1.0 / abs(dx) if dx != 0.0 else np.inf
    tdy = 1.0 / abs(dy) if dy != 0.0 else np.inf
    t = 0.0
    start = True
    while True:
        if ix == qi and iy == qj:
            return True
        if not start and not free[ix, iy]:
            return False
        start = False
        jump = clear[ix, iy] - _JUMP_MARGIN
        if jump >= _MIN_JUMP:
            t += jump / length
            if t >= 1.0:
                return True
            ix = min(max(int(np.floor(px + t * dx)), 0), nx - 1)
            iy = min(max(int(np.floor(py + t * dy)), 0), ny - 1)
            continue
        x = px + t * dx
        y = py + t * dy
        to_x = ((ix + 1 - x) if sx > 0 else (x - ix)) * tdx
        to_y = ((iy + 1 - y) if sy > 0 else (y - iy)) * tdy
        if to_x <= to_y:
            t += to_x
            ix += sx
        else:
            t += to_y
            iy += sy
        if t > 1.0 or ix < 0 or iy < 0 or ix >= nx or iy >= ny:
            # Rounding carried the walk past the target's cell, which is free.
            return True


@njit(parallel=True)
def _raster(free, clear, uv, reach, h, out):  # pragma: no cover
    nx, ny = free.shape
    for a in range(uv.shape[0]):
        px, py = uv[a, 0], uv[a, 1]
        r = reach[a]
        lo_i, hi_i, lo_j, hi_j = 0, nx, 0, ny
        if np.isfinite(r):
            lo_i = max(0, int(np.floor(px - r / h[0])) - 1)
            hi_i = min(nx, int(np.ceil(px + r / h[0])) + 1)
            lo_j = max(0, int(np.floor(py - r / h[1])) - 1)
            hi_j = min(ny, int(np.ceil(py + r / h[1])) + 1)
        r2 = r * r
        for i in numba.prange(lo_i, hi_i):
            ex = (i + 0.5 - px) * h[0]
            for j in range(lo_j, hi_j):
                if free[i, j]:
                    ey = (j + 0.5 - py) * h[1]
                    if ex * ex + ey * ey <= r2:
                        out[a, i, j] = _sees(free, clear, px, py, i, j)


@njit(parallel=True)
def _at_cells(free, clear, uv, ij, out):  # pragma: no cover
    for a in range(uv.shape[0]):
        for k in numba.prange(ij.shape[0]):
            out[a, k] = _sees(free, clear, uv[a, 0], uv[a, 1], ij[k, 0], ij[k, 1])
