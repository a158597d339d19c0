"""The discretized search space Q: a box in R^d cut into cells."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Grid"]

# Largest grid the library will allocate fields for: a float64 field of this many
# cells is 16 GiB, already most of a workstation's memory.
MAX_CELLS = 2**31
# Largest distance across a grid: a Gaussian sensor's exponent alpha * r^2, with alpha up
# to core._sensors.MAX_ALPHA (1e100), stays finite for any two points of the box. Beyond
# it the exponent overflows to -inf, where the kernel's paths and the numpy reference
# disagree on whether a cell is reached at all.
MAX_DIAGONAL = 1e104
# What a simulation keeps per cell: density, two search buffers, winning value (float64)
# and label (int32), plus temporaries.
SIMULATION_BYTES_PER_CELL = 48


def available_memory() -> int | None:
    """Bytes of memory available to this process, or None if unknown.

    The smaller of the system's free memory (Linux: MemAvailable) and what the
    address-space limit (``ulimit -v``, RLIMIT_AS) leaves this process.
    """
    free = _system_memory()
    room = _address_space_left()
    if free is None or room is None:
        return room if free is None else free
    return min(free, room)


def _system_memory() -> int | None:
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _address_space_left() -> int | None:
    try:
        import resource

        limit = resource.getrlimit(resource.RLIMIT_AS)[0]
    except (ImportError, OSError, ValueError):
        return None
    if limit == resource.RLIM_INFINITY:
        return None
    used = 0
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmSize:"):
                    used = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        pass
    return max(limit - used, 0)


def _check_extent(
    lo: NDArray[np.float64], hi: NDArray[np.float64], shape: tuple[int, ...]
) -> None:
    """Refuse a box whose volume, squared diagonal or cell volume a float64 cannot hold:
    means, distances and integrals over it would be inf, NaN or zero; or whose diagonal
    exceeds :data:`MAX_DIAGONAL`."""
    with np.errstate(over="ignore", under="ignore"):
        side = hi - lo
        volume = float(np.prod(side))
        diagonal2 = float(np.sum(side * side))
        cell = float(np.prod(side / np.asarray(shape, dtype=np.float64)))
    if not (np.all(np.isfinite(side)) and np.isfinite(volume) and np.isfinite(diagonal2)):
        raise ValueError(
            f"the box from {lo.tolist()} to {hi.tolist()} is too large: its volume or "
            "squared diagonal overflows a float64"
        )
    if diagonal2 > MAX_DIAGONAL**2:
        raise ValueError(
            f"the box from {lo.tolist()} to {hi.tolist()} is too large: its diagonal "
            f"{diagonal2**0.5:.3g} is over {MAX_DIAGONAL:g}, where a sensor's exponent "
            "alpha * r^2 overflows"
        )
    if cell < np.finfo(np.float64).tiny:
        raise ValueError(
            f"the box from {lo.tolist()} to {hi.tolist()} is too small for {shape} cells: "
            "the cell volume underflows a float64"
        )


@dataclass(frozen=True, eq=False)
class Grid:
    """A box ``[lower, upper]`` in R^d (d = 2 or 3) cut into ``shape`` equal cells.

    Parameters
    ----------
    lower, upper : array_like of shape (n_dims,)
        Corners of the box; ``upper > lower`` in every dimension.
    shape : sequence of int of length n_dims
        Number of cells along each axis.

    Notes
    -----
    Cell ``index`` has centre ``lower + (index + 0.5) * h`` with
    ``h = (upper - lower) / shape``. Fields on the grid are arrays of exactly
    ``grid.shape`` indexed ``[ix, iy(, iz)]`` and integrals are sums over cells times
    :attr:`cell_volume`.

    Examples
    --------
    >>> grid = Grid.square(10.0, 200)
    >>> grid.shape, grid.cell_volume
    ((200, 200), 0.0025)
    """

    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    shape: tuple[int, ...]
    spacing: NDArray[np.float64] = field(init=False, repr=False)

    def __init__(self, lower: ArrayLike, upper: ArrayLike, shape: ArrayLike) -> None:
        lo = _vector("lower", lower)
        hi = _vector("upper", upper)
        try:
            shp = tuple(int(s) for s in np.atleast_1d(shape))
            exact = all(float(s) == float(t) for s, t in zip(np.atleast_1d(shape), shp))
        except (TypeError, ValueError, OverflowError):
            raise ValueError(f"shape must be a sequence of integers, got {shape!r}") from None
        if not exact:
            raise ValueError(f"shape must be a sequence of integers, got {shape!r}")
        if lo.shape != hi.shape or len(shp) != lo.size:
            raise ValueError(
                f"lower, upper and shape must have the same length, got {lo.size}, "
                f"{hi.size} and {len(shp)}"
            )
        if lo.size not in (2, 3):
            raise ValueError(f"a grid has 2 or 3 dimensions, got {lo.size}")
        if np.any(hi <= lo):
            raise ValueError(f"upper must exceed lower in every dimension, got {lo} and {hi}")
        if any(s < 1 for s in shp):
            raise ValueError(f"shape must be positive in every dimension, got {shp}")
        _check_extent(lo, hi, shp)
        n_cells = int(np.prod(shp, dtype=object))
        if n_cells > MAX_CELLS:
            gib = n_cells * 8 / 2**30
            raise ValueError(
                f"a grid of shape {shp} has {n_cells} cells; one float64 field alone would "
                f"need {gib:.1f} GiB (the limit is {MAX_CELLS} cells)"
            )
        if n_cells > 10_000_000:
            need = n_cells * SIMULATION_BYTES_PER_CELL
            avail = available_memory()
            if avail is not None and need > avail:
                raise ValueError(
                    f"a grid of shape {shp} has {n_cells} cells; a simulation on it needs "
                    f"about {need / 2**30:.1f} GiB ({SIMULATION_BYTES_PER_CELL} bytes per "
                    f"cell) but only {avail / 2**30:.1f} GiB of memory is available"
                )
        lo.flags.writeable = False
        hi.flags.writeable = False
        h = (hi - lo) / np.asarray(shp, dtype=np.float64)
        h.flags.writeable = False
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)
        object.__setattr__(self, "shape", shp)
        object.__setattr__(self, "spacing", h)

    @classmethod
    def square(cls, side: float, n: int) -> Grid:
        """The square ``[0, side]^2`` cut into ``n x n`` cells."""
        return cls([0.0, 0.0], [side, side], (n, n))

    def __repr__(self) -> str:
        lo, hi = self.lower.tolist(), self.upper.tolist()
        return f"Grid(lower={lo}, upper={hi}, shape={self.shape})"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Grid):
            return NotImplemented
        return (
            self.shape == other.shape
            and np.array_equal(self.lower, other.lower)
            and np.array_equal(self.upper, other.upper)
        )

    def __hash__(self) -> int:
        return hash((self.shape, tuple(self.lower), tuple(self.upper)))

    @property
    def ndim(self) -> int:
        """Number of spatial dimensions, 2 or 3."""
        return len(self.shape)

    @cached_property
    def n_cells(self) -> int:
        """Total number of cells."""
        return int(np.prod(self.shape))

    @cached_property
    def cell_volume(self) -> float:
        """Area (2D) or volume (3D) of one cell."""
        return float(np.prod(self.spacing))

    @property
    def volume(self) -> float:
        """Area (2D) or volume (3D) of the whole box Q."""
        return float(np.prod(self.upper - self.lower))

    @property
    def diameter(self) -> float:
        """D(Q), the largest distance between two points of Q (the box's diagonal)."""
        return float(np.linalg.norm(self.upper - self.lower))

    @cached_property
    def axes(self) -> tuple[NDArray[np.float64], ...]:
        """Cell-centre coordinates along each axis, one 1-D array per dimension."""
        out = []
        for lo, h, n in zip(self.lower, self.spacing, self.shape):
            a = lo + (np.arange(n, dtype=np.float64) + 0.5) * h
            a.flags.writeable = False
            out.append(a)
        return tuple(out)

    def centers(self) -> tuple[NDArray[np.float64], ...]:
        """Cell centres as broadcastable open meshgrid arrays (no copy of the full grid).

        Returns
        -------
        tuple of ndarray
            ``ndim`` arrays; the k-th has shape ``(1, ..., shape[k], ..., 1)``.
        """
        return tuple(np.meshgrid(*self.axes, indexing="ij", sparse=True))

    def points(self) -> NDArray[np.float64]:
        """All cell centres as a dense array of shape (n_cells, n_dims), C order."""
        mesh = np.meshgrid(*self.axes, indexing="ij")
        return np.stack([m.ravel() for m in mesh], axis=1)

    def integrate(self, field: ArrayLike) -> float:
        """Integral of a grid field over Q: ``sum(field) * cell_volume``."""
        return float(np.sum(self.check_field("field", field))) * self.cell_volume

    def mean(self, field: ArrayLike) -> float:
        """Mean of a grid field over Q (its integral divided by the volume of Q)."""
        return self.integrate(field) / self.volume

    def contains(self, points: ArrayLike) -> NDArray[np.bool_]:
        """Whether each point of an (n, n_dims) array lies in the closed box."""
        p = np.asarray(points, dtype=np.float64)
        return np.all((p >= self.lower) & (p <= self.upper), axis=-1)

    def clip(self, points: ArrayLike) -> NDArray[np.float64]:
        """Points moved to the nearest point of the closed box."""
        # The method, not np.clip: half the cost (5 -> 2.7 us), called per candidate move.
        return np.asarray(points, dtype=np.float64).clip(self.lower, self.upper)

    def check_field(self, name: str, field: ArrayLike) -> NDArray[np.float64]:
        """Validate a grid field: grid-shaped, finite, returned as float64.

        Raises
        ------
        ValueError
            If the field has another shape or holds NaN or infinite values.
        """
        arr = np.asarray(field, dtype=np.float64)
        if arr.shape != self.shape:
            raise ValueError(f"{name} must have the grid's shape {self.shape}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            bad = int(np.count_nonzero(~np.isfinite(arr)))
            raise ValueError(f"{name} holds {bad} NaN or infinite values")
        return arr

    def uniform(self, value: float = 1.0) -> NDArray[np.float64]:
        """A constant field of the grid's shape."""
        return np.full(self.shape, float(value))


def _vector(name: str, value: ArrayLike) -> NDArray[np.float64]:
    try:
        arr = np.array(value, dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a sequence of numbers, got {value!r}") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr
