"""Sensors and their node functions f(r) = 1 - beta(r).

Every node function is written as a function of the squared distance ``r2 = r**2``:
that is what the partition compares, and the generalized centroid needs exactly
``df/d(r^2)`` (the paper's ``phi_tilde = -phi * df_i/d(r_i^2)``).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._validate import check_number

__all__ = ["CustomSensor", "GaussianSensor", "QuadraticSensor", "Sensor"]

# Beyond this, alpha * r^2 overflows for distances of order 1e100 or more.
MAX_ALPHA = 1e100

# Codes understood by the compiled kernels (see ``_kernels.py``).
KIND_GAUSSIAN = 0
KIND_QUADRATIC = 1


class Sensor(ABC):
    """A sensor: a monotonically decreasing node function of the distance.

    Subclasses implement :meth:`node` and :meth:`dnode_dr2` as vectorized functions of
    the squared distance ``r2``. A sensor with a finite :attr:`radius` R sees nothing
    beyond R: points farther than R are outside its cell and its search leaves them
    unchanged.

    Attributes
    ----------
    radius : float or None
        Sensing range R, or None for unlimited range.
    can_search : bool
        Whether ``1 - f`` is a detection probability in [0, 1], so that the sensor can
        perform the search update. Deploy-only node functions (Case 4) cannot.
    """

    radius: float | None = None
    can_search: bool = True

    @abstractmethod
    def node(self, r2: NDArray[np.float64]) -> NDArray[np.float64]:
        """Node function f as a function of the squared distance r^2."""

    @abstractmethod
    def dnode_dr2(self, r2: NDArray[np.float64]) -> NDArray[np.float64]:
        """Derivative df/d(r^2) (never positive)."""

    def log_node(self, r2: NDArray[np.float64]) -> NDArray[np.float64] | None:
        """log f, where f > 0 everywhere; None when the sensor has no log form.

        When every sensor of a team has one, the partition compares log f, which is
        exact where f itself underflows to zero far from a sensor.
        """
        return None

    def effectiveness(self, r: ArrayLike) -> NDArray[np.float64]:
        """Node function f at distances ``r`` (zero beyond the radius)."""
        r = np.asarray(r, dtype=np.float64)
        f = np.asarray(self.node(r * r), dtype=np.float64)
        if self.radius is not None:
            f = np.where(r <= self.radius, f, 0.0)
        return f

    def _kernel_params(self) -> tuple[int, float, float] | None:
        """(kind, a, b) for the compiled kernels, or None for Python-only sensors."""
        return None

    def describe(self) -> str:
        """A short label of the parameters, for figures."""
        return type(self).__name__


def _positive_radius(radius: float | None) -> float | None:
    return None if radius is None else check_number("radius", radius, sign="positive")


@dataclass(frozen=True)
class GaussianSensor(Sensor):
    """The paper's sensor: detection ``beta(r) = 1 - k exp(-alpha r^2)``.

    Parameters
    ----------
    k : float
        Peak effectiveness, ``0 < k < 1``.
    alpha : float
        Decay rate, ``alpha > 0``; larger alpha means a shorter reach.
    radius : float, optional
        Sensing range R > 0; unlimited when None. The sensor sees nothing beyond R.
    shifted : bool, default False
        Use the paper's range-limited node function (Section VIII):
        ``f_hat(r) = k exp(-alpha r^2) - k exp(-alpha R^2)`` inside R, 0 beyond, which is
        continuous at R; needs a radius. Without it the node function drops from
        ``f(R)`` to 0 at R (a hard cut-off).

    Notes
    -----
    Node function ``f(r) = k exp(-alpha r^2)``; ``df/d(r^2) = -alpha k exp(-alpha r^2)``
    (the same with ``shifted``). With the hard cut-off, H jumps where a cell crosses a
    sensing circle, and :func:`~gvsearch.gradient` (``2 M (C - p)``) is the derivative
    between those jumps: it omits the moving-boundary term. With ``shifted=True`` H is
    continuous there and the gradient is exact (Lemma 1). The paper also assumes every
    sensor has the same cut-off value ``f(R)``; :func:`equal_cutoff` checks a team.

    Range-limited teams with ``shifted=True`` run on the numpy reference backend.
    """

    k: float
    alpha: float
    radius: float | None = None
    shifted: bool = False

    def __post_init__(self) -> None:
        k = check_number("k", self.k)
        if not 0.0 < k < 1.0:
            raise ValueError(f"k must lie in (0, 1), got {self.k!r}")
        alpha = check_number("alpha", self.alpha, sign="positive")
        if alpha > MAX_ALPHA:
            # alpha r^2 would overflow to inf over any realistic domain.
            raise ValueError(f"alpha must be at most {MAX_ALPHA:g}, got {self.alpha!r}")
        object.__setattr__(self, "k", k)
        object.__setattr__(self, "alpha", alpha)
        object.__setattr__(self, "radius", _positive_radius(self.radius))
        if self.shifted not in (True, False):
            raise ValueError(f"shifted must be True or False, got {self.shifted!r}")
        if self.shifted and self.radius is None:
            raise ValueError("shifted=True needs a radius: f - f(R) is defined inside R")

    @property
    def cutoff(self) -> float:
        """``f(R) = k exp(-alpha R^2)``: the unshifted value at the range (0 if unlimited)."""
        return 0.0 if self.radius is None else self.k * math.exp(-self.alpha * self.radius**2)

    @classmethod
    def from_range(
        cls, *, k: float, half_range: float, radius: float | None = None, shifted: bool = False
    ) -> GaussianSensor:
        """The sensor whose detection falls to ``k / 2`` at distance ``half_range``.

        ``k exp(-alpha h^2) = k / 2`` gives ``alpha = ln 2 / h^2``: a sensor described
        in field terms (metres) instead of a decay rate.

        Examples
        --------
        >>> s = GaussianSensor.from_range(k=0.8, half_range=25.0)
        >>> round(float(s.effectiveness(25.0)), 6)
        0.4
        """
        h = check_number("half_range", half_range, sign="positive")
        return cls(k, math.log(2.0) / (h * h), radius, shifted)

    def node(self, r2: NDArray[np.float64]) -> NDArray[np.float64]:
        f = self.k * np.exp(-self.alpha * np.asarray(r2))
        return f - self.cutoff if self.shifted else f

    def dnode_dr2(self, r2: NDArray[np.float64]) -> NDArray[np.float64]:
        return -self.alpha * self.k * np.exp(-self.alpha * np.asarray(r2))

    def log_node(self, r2: NDArray[np.float64]) -> NDArray[np.float64] | None:
        if self.shifted:
            return None  # log(f - f(R)) has no simple form; rank f itself
        return math.log(self.k) - self.alpha * np.asarray(r2)

    def _kernel_params(self) -> tuple[int, float, float] | None:
        if self.shifted:
            return None
        return KIND_GAUSSIAN, math.log(self.k), self.alpha

    def describe(self) -> str:
        text = f"k={self.k:.3g}, α={self.alpha:.3g}"
        if self.radius is None:
            return text
        return f"{text}, R={self.radius:.3g}" + (" (shifted)" if self.shifted else "")


@dataclass(frozen=True)
class QuadraticSensor(Sensor):
    """Node function ``f = -r^2``: the standard centroidal Voronoi case (Case 4).

    Its cells are the ordinary Voronoi cells and its generalized centroid is the plain
    phi-weighted centroid, so deployment is Lloyd's algorithm. ``1 - f`` is not a
    detection probability, so this sensor can deploy but cannot search.

    Parameters
    ----------
    radius : float, optional
        Range R > 0 beyond which the sensor sees nothing.
    """

    radius: float | None = None
    can_search = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "radius", _positive_radius(self.radius))

    def node(self, r2: NDArray[np.float64]) -> NDArray[np.float64]:
        return -np.asarray(r2, dtype=np.float64)

    def dnode_dr2(self, r2: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.full(np.shape(r2), -1.0)

    def _kernel_params(self) -> tuple[int, float, float]:
        return KIND_QUADRATIC, 0.0, 0.0

    def describe(self) -> str:
        return "f=-r²" if self.radius is None else f"f=-r², R={self.radius:.3g}"


@dataclass(frozen=True, eq=False)
class CustomSensor(Sensor):
    """A sensor with any monotonically decreasing node function.

    Parameters
    ----------
    node_fn : callable
        ``f(r2)``: node function of the squared distance, vectorized over arrays.
    dnode_fn : callable
        ``df/d(r^2)(r2)``, vectorized; never positive.
    log_node_fn : callable, optional
        ``log f(r2)`` where f > 0 everywhere; lets the partition work in log space.
    radius : float, optional
        Sensing range R.
    can_search : bool, default True
        Whether ``f`` lies in [0, 1] so that ``phi * (1 - f)`` is a search update.
    name : str, default "custom"
        Label used in figures.

    Notes
    -----
    Custom sensors run on the numpy backend (the compiled kernel knows only the
    built-in families). At construction the functions are checked on a range of
    distances: f must not increase, df/d(r^2) must be finite and <= 0.

    Examples
    --------
    An inverse-square sensor, ``f = c / (1 + r^2)``:

    >>> s = CustomSensor(lambda r2: 0.9 / (1 + r2), lambda r2: -0.9 / (1 + r2) ** 2)
    """

    node_fn: Callable[[NDArray[np.float64]], NDArray[np.float64]]
    dnode_fn: Callable[[NDArray[np.float64]], NDArray[np.float64]]
    log_node_fn: Callable[[NDArray[np.float64]], NDArray[np.float64]] | None = None
    radius: float | None = None
    can_search: bool = True
    name: str = "custom"

    def __post_init__(self) -> None:
        object.__setattr__(self, "radius", _positive_radius(self.radius))
        r2 = np.linspace(0.0, 100.0 if self.radius is None else self.radius**2, 65)
        f = np.asarray(self.node_fn(r2), dtype=np.float64)
        df = np.asarray(self.dnode_fn(r2), dtype=np.float64)
        if f.shape != r2.shape or df.shape != r2.shape:
            raise ValueError("node_fn and dnode_fn must return arrays shaped like their input")
        if not (np.all(np.isfinite(f)) and np.all(np.isfinite(df))):
            raise ValueError("node_fn and dnode_fn must be finite for r2 >= 0")
        if np.any(np.diff(f) > 1e-12 * np.maximum(1.0, np.abs(f[:-1]))) or np.any(df > 0):
            raise ValueError("node_fn must be monotonically decreasing (dnode_fn <= 0)")
        if self.can_search and (np.any(f < 0) or np.any(f > 1)):
            raise ValueError("a sensor that searches needs node_fn values in [0, 1]")

    def node(self, r2: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(self.node_fn(np.asarray(r2)), dtype=np.float64)

    def dnode_dr2(self, r2: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.asarray(self.dnode_fn(np.asarray(r2)), dtype=np.float64)

    def log_node(self, r2: NDArray[np.float64]) -> NDArray[np.float64] | None:
        if self.log_node_fn is None:
            return None
        return np.asarray(self.log_node_fn(np.asarray(r2)), dtype=np.float64)

    def describe(self) -> str:
        return self.name if self.radius is None else f"{self.name}, R={self.radius:.3g}"


def equal_cutoff(sensors: Sequence[Sensor], *, rtol: float = 1e-9) -> bool:
    """Whether every range-limited Gaussian sensor has the same ``f(R)``.

    The paper's range-limited statements (Section VIII: the shifted objective has the
    same critical points as the unshifted one) assume this.
    """
    cuts = [s.cutoff for s in sensors if isinstance(s, GaussianSensor) and s.radius is not None]
    return not cuts or bool(np.allclose(cuts, cuts[0], rtol=rtol, atol=0.0))


def check_sensors(sensors: Sequence[Sensor], n_agents: int) -> tuple[Sensor, ...]:
    """Validate a team's sensor list against the number of agents."""
    team = tuple(sensors)
    if len(team) != n_agents:
        raise ValueError(f"got {len(team)} sensors for {n_agents} agents; give one per agent")
    for i, s in enumerate(team):
        if not isinstance(s, Sensor):
            raise ValueError(f"sensors[{i}] must be a gvsearch Sensor, got {type(s).__name__}")
    return team


def sensor_to_dict(sensor: Sensor) -> dict[str, object]:
    """A JSON-ready description of a sensor (custom sensors keep only their name)."""
    radius = sensor.radius
    if isinstance(sensor, GaussianSensor):
        out: dict[str, object] = {"kind": "gaussian", "k": sensor.k, "alpha": sensor.alpha}
        out["radius"] = radius
        if sensor.shifted:
            out["shifted"] = True
        return out
    if isinstance(sensor, QuadraticSensor):
        return {"kind": "quadratic", "radius": radius}
    return {"kind": "custom", "name": getattr(sensor, "name", type(sensor).__name__)}


def sensor_from_dict(data: dict[str, object]) -> Sensor:
    """Inverse of :func:`sensor_to_dict` for the built-in sensors."""
    kind = data.get("kind")
    if kind == "gaussian":
        return GaussianSensor(
            data["k"],  # type: ignore[arg-type]
            data["alpha"],  # type: ignore[arg-type]
            data.get("radius"),  # type: ignore[arg-type]
            bool(data.get("shifted", False)),
        )
    if kind == "quadratic":
        return QuadraticSensor(data.get("radius"))  # type: ignore[arg-type]
    raise ValueError(f"cannot rebuild a sensor of kind {kind!r}; pass the sensors explicitly")
