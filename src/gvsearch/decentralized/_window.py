"""The part of the grid an agent can win, as a grid and domain of its own.

An agent evaluates the pass only over a *window*: the bounding box of the grid tiles in
which its node function can still beat every neighbour it knows of. The window is a
:class:`WindowGrid` whose cell centres are the parent grid's own centre coordinates
(slices of ``grid.axes``, not recomputed as ``lower + (i + 0.5) h``, which can round
differently), so a pass over the window computes bit-identical distances and node
function values to a pass over the whole grid.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..core._sensors import Sensor
from ..space._domain import Domain
from ..space._grid import Grid

__all__ = ["Window", "WindowGrid", "candidate_window"]

#: Cells per tile side of the candidate test (2-D, 3-D): the window is a union of tiles.
TILE = {2: 16, 3: 8}
# The tile bounds are evaluated in numpy, the cells in the kernel: a relative slack far
# above rounding keeps every tile in which the agent might win a cell.
SLACK = 1e-9


class WindowGrid(Grid):
    """The cells ``start[k] <= i < stop[k]`` of a parent grid, as a grid.

    Parameters
    ----------
    parent : Grid
    start, stop : sequence of int, one per axis
        Cell index range along each axis (``stop`` exclusive, non-empty).

    Notes
    -----
    ``axes`` are views of ``parent.axes`` and ``spacing`` is the parent's, so cell
    centres and cell volume are the parent's to the last bit.
    """

    def __init__(self, parent: Grid, start: Sequence[int], stop: Sequence[int]) -> None:
        h = parent.spacing
        lo = parent.lower + np.asarray(start, dtype=np.float64) * h
        hi = parent.lower + np.asarray(stop, dtype=np.float64) * h
        super().__init__(lo, hi, tuple(int(b) - int(a) for a, b in zip(start, stop)))
        object.__setattr__(self, "spacing", parent.spacing)
        object.__setattr__(self, "parent", parent)
        object.__setattr__(self, "slices", tuple(slice(a, b) for a, b in zip(start, stop)))

    parent: Grid
    slices: tuple[slice, ...]

    @cached_property
    def axes(self) -> tuple[NDArray[np.float64], ...]:
        return tuple(a[s] for a, s in zip(self.parent.axes, self.slices))


class Window(Domain):
    """A :class:`WindowGrid` with the parent domain's mask cut to it.

    Membership and projection of points are the parent domain's: the window only
    restricts which cells a pass visits.
    """

    def __init__(self, parent: Domain, start: Sequence[int], stop: Sequence[int]) -> None:
        self.parent = parent
        grid = WindowGrid(parent.grid, start, stop)
        self.grid = grid
        self._slices = grid.slices
        m = parent.mask
        self._mask = None if m is None else np.ascontiguousarray(m[self.slices])

    @property
    def slices(self) -> tuple[slice, ...]:
        return self._slices

    @property
    def mask(self) -> NDArray[np.bool_] | None:
        return self._mask

    def contains(self, points: ArrayLike) -> NDArray[np.bool_]:
        return self.parent.contains(points)

    def project(self, points: ArrayLike) -> NDArray[np.float64]:
        return self.parent.project(points)


def _score(sensor: Sensor, r2: NDArray[np.float64], log_space: bool) -> NDArray[np.float64]:
    if log_space:
        out = sensor.log_node(r2)
        assert out is not None
        sc = np.asarray(out, dtype=np.float64)
    else:
        sc = np.asarray(sensor.node(r2), dtype=np.float64)
    if sensor.radius is not None:
        sc = np.where(r2 <= sensor.radius**2, sc, -np.inf)
    return sc


def candidate_window(
    domain: Domain,
    me: int,
    positions: NDArray[np.float64],
    sensors: Sequence[Sensor],
    log_space: bool,
) -> Window | None:
    """The window of tiles where agent ``me`` can win a cell against ``positions``.

    Parameters
    ----------
    domain : Domain
    me : int
        Row of the agent itself in ``positions``.
    positions : ndarray of shape (n_known, n_dims)
        The agent and the neighbours it knows of.
    sensors : sequence of Sensor, one per row of ``positions``
    log_space : bool
        Compare ``log f`` (as the pass does when every sensor has one).

    Returns
    -------
    Window or None
        None when the agent can win no cell at all.

    Notes
    -----
    Over a tile, an agent's score lies between its values at the tile's farthest and
    nearest cell centre; agent ``me`` is kept on a tile when its upper bound reaches the
    best lower bound of the known agents. This is the kernel's pruning rule, applied
    with the known neighbours only, so the window holds every cell the agent wins
    against them.
    """
    grid = domain.grid
    t = TILE[grid.ndim]
    n_tiles = [-(-n // t) for n in grid.shape]
    lows, highs = [], []
    for ax, n in zip(grid.axes, grid.shape):
        first = np.arange(0, n, t)
        last = np.minimum(first + t, n) - 1
        lows.append(ax[first])
        highs.append(ax[last])
    # (n_known, *n_tiles) squared distances to each tile's nearest and farthest centre.
    near2 = np.zeros((positions.shape[0], *n_tiles))
    far2 = np.zeros((positions.shape[0], *n_tiles))
    for k in range(grid.ndim):
        shape = [1] * (grid.ndim + 1)
        shape[0], shape[k + 1] = -1, n_tiles[k]
        p = positions[:, k : k + 1]
        lo, hi = lows[k][None, :], highs[k][None, :]
        near = np.maximum(0.0, np.maximum(lo - p, p - hi))
        far = np.maximum(np.abs(p - lo), np.abs(p - hi))
        near2 = near2 + (near * near).reshape(shape)
        far2 = far2 + (far * far).reshape(shape)
    best_lower = np.full(n_tiles, -np.inf)
    for j, s in enumerate(sensors):
        best_lower = np.maximum(best_lower, _score(s, far2[j], log_space))
    upper = _score(sensors[me], near2[me], log_space)
    slack = SLACK * np.maximum(1.0, np.abs(best_lower))
    keep = np.isfinite(upper) & (upper >= best_lower - slack)
    if not keep.any():
        return None
    start, stop = [], []
    for k in range(grid.ndim):
        other = tuple(a for a in range(grid.ndim) if a != k)
        hit = np.flatnonzero(keep.any(axis=other))
        start.append(int(hit[0]) * t)
        stop.append(min(int(hit[-1] + 1) * t, grid.shape[k]))
    return Window(domain, start, stop)
