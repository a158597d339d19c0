"""What each agent sees: an egocentric crop of the density and its neighbours.

The crops of all agents are sampled in one compiled loop (multilinear interpolation
between cell centres), so an observation costs a few microseconds on top of the pass.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .._jit import njit
from ..space._grid import Grid

__all__ = ["CropSampler", "neighbor_table"]


@njit(inline="always")
def _bracket(x, lower, spacing, n):  # pragma: no cover - compiled
    """Cell-centre indices on either side of coordinate ``x`` and the weight of the upper."""
    u = (x - lower) / spacing - 0.5
    if u <= 0.0:
        return 0, 0, 0.0
    if u >= n - 1:
        return n - 1, n - 1, 0.0
    i = int(np.floor(u))
    return i, i + 1, u - i


@njit()
def _sample(phi, box, centers, offsets, out):  # pragma: no cover - compiled
    # phi is (nx, ny, nz); a 2-D grid comes as nz = 1 with a z axis that every sample
    # hits at the centre of its one cell, so the same loop serves both. box holds the
    # grid's lower corner, spacing and upper corner as rows (few arguments: numba's
    # dispatch costs more per argument than the loop over a small crop).
    nx, ny, nz = phi.shape
    lower, spacing, upper = box[0], box[1], box[2]
    for a in range(centers.shape[0]):
        for k in range(offsets.shape[0]):
            x = centers[a, 0] + offsets[k, 0]
            y = centers[a, 1] + offsets[k, 1]
            z = centers[a, 2] + offsets[k, 2]
            if (
                x < lower[0]
                or x > upper[0]
                or y < lower[1]
                or y > upper[1]
                or z < lower[2]
                or z > upper[2]
            ):
                out[a, k] = 0.0  # beyond the box there is nothing to find
                continue
            i0, i1, tx = _bracket(x, lower[0], spacing[0], nx)
            j0, j1, ty = _bracket(y, lower[1], spacing[1], ny)
            l0, l1, tz = _bracket(z, lower[2], spacing[2], nz)
            sx, sy, sz = 1.0 - tx, 1.0 - ty, 1.0 - tz
            out[a, k] = sz * (
                sy * (sx * phi[i0, j0, l0] + tx * phi[i1, j0, l0])
                + ty * (sx * phi[i0, j1, l0] + tx * phi[i1, j1, l0])
            ) + tz * (
                sy * (sx * phi[i0, j0, l1] + tx * phi[i1, j0, l1])
                + ty * (sx * phi[i0, j1, l1] + tx * phi[i1, j1, l1])
            )


class CropSampler:
    """Samples ``size`` points per axis over a cube of side ``side`` around each agent.

    Parameters
    ----------
    grid : Grid
    size : int
        Samples per axis: crops have shape ``(size,) * grid.ndim``.
    side : float
        Side length of the cropped square (cube) in grid units.
    """

    def __init__(self, grid: Grid, size: int, side: float) -> None:
        d = grid.ndim
        self.shape = (size,) * d
        ticks = -0.5 * side + (np.arange(size) + 0.5) * (side / size)
        mesh = np.meshgrid(*([ticks] * d), indexing="ij")
        offsets = np.zeros((size**d, 3))
        offsets[:, :d] = np.stack([m.ravel() for m in mesh], axis=1)
        self._offsets = offsets
        pad = 3 - d
        self._box = np.stack(
            [
                np.r_[grid.lower, [-0.5] * pad],
                np.r_[grid.spacing, [1.0] * pad],
                np.r_[grid.upper, [0.5] * pad],
            ]
        )
        self._shape3 = (*grid.shape, *([1] * pad))
        self._d = d
        self._centers = np.zeros((0, 3))

    def __call__(self, phi: NDArray[np.float64], positions: NDArray[np.float64]) -> NDArray:
        """Crops of shape ``(n_agents, *self.shape)``, float32, zero outside the box."""
        n = positions.shape[0]
        if self._centers.shape[0] != n:
            self._centers = np.zeros((n, 3))
        self._centers[:, : self._d] = positions
        out = np.empty((n, *self.shape), dtype=np.float32)
        _sample(
            phi.reshape(self._shape3), self._box, self._centers, self._offsets, out.reshape(n, -1)
        )
        return out


@njit()
def _neighbors(positions, params, comm_range, table, present):  # pragma: no cover - compiled
    n, d = positions.shape
    m = table.shape[1]
    dist = np.empty(n)
    for i in range(n):
        for j in range(n):
            r2 = 0.0
            for k in range(d):
                diff = positions[j, k] - positions[i, k]
                r2 += diff * diff
            r = np.sqrt(r2)
            dist[j] = np.inf if j == i or r > comm_range else r
        order = np.argsort(dist, kind="mergesort")  # stable: ties to the lower index
        for slot in range(min(m, n)):
            j = order[slot]
            if not np.isfinite(dist[j]):
                break
            present[i, slot] = 1
            for k in range(d):
                table[i, slot, k] = positions[j, k] - positions[i, k]
            for k in range(params.shape[1]):
                table[i, slot, d + k] = params[j, k]


def neighbor_table(
    positions: NDArray[np.float64],
    params: NDArray[np.float64],
    comm_range: float,
    max_neighbors: int,
) -> tuple[NDArray[np.float32], NDArray[np.int8]]:
    """Each agent's nearest neighbours within ``comm_range``, nearest first, padded.

    Parameters
    ----------
    positions : ndarray of shape (n_agents, n_dims)
    params : ndarray of shape (n_agents, n_params)
        Sensor parameters of each agent.
    comm_range : float
        Largest distance at which two agents hear each other (inf: all).
    max_neighbors : int

    Returns
    -------
    table : ndarray of float32, shape (n_agents, max_neighbors, n_dims + n_params)
        Relative position (neighbour minus self) and sensor parameters; zero rows pad.
    present : ndarray of int8, shape (n_agents, max_neighbors)
        1 where the row is a neighbour, 0 where it pads.
    """
    n, d = positions.shape
    table = np.zeros((n, max_neighbors, d + params.shape[1]), dtype=np.float32)
    present = np.zeros((n, max_neighbors), dtype=np.int8)
    _neighbors(positions, params, float(comm_range), table, present)
    return table, present
