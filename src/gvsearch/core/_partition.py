"""The generalized Voronoi partition and everything computed over its cells.

This module holds the paper's Sections III and IV in discrete form:

* the partition (eq. ``vor_fun``): cell q goes to the agent with the largest node
  function value ``f_i(||p_i - q||)``, ties to the lowest index, ``-1`` where no
  sensor reaches;
* the generalized centroid (eq. ``grad_HLOP``): density ``phi_tilde = -phi df_i/d(r^2)``,
  mass ``M_i`` and centroid ``C_i``;
* the objective ``H = sum phi f_best dV`` (eq. ``obj_het_gen``) and its exact gradient
  ``2 M_i (C_i - p_i)`` (Lemma 1);
* the search update ``phi <- phi (1 - f_best)`` (eq. ``phiupdate_het``).

All of it comes from one pass over the grid, :func:`voronoi_pass`; the other functions
are views of that pass. Every function takes the search space first (a :class:`Grid`
or a :class:`~gvsearch.space.Domain`), then positions, sensors and density. The pass
itself runs on a backend of ``_backends.py``: ``"numpy"``, the reference of
``_reference.py``, or ``"numba"``, the fused, tile-pruned kernel of ``_numba_kernel.py``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..space._domain import Domain, as_domain
from ..space._grid import Grid
from ._backends import Backend, resolve_backend
from ._sensors import QuadraticSensor, Sensor, check_sensors
from ._team import Team, Workspace, check_can_search

_T = TypeVar("_T")

__all__ = [
    "Partition",
    "PassResult",
    "centroids",
    "check_positions",
    "gradient",
    "objective",
    "partition",
    "search",
    "voronoi_pass",
]

Space = Grid | Domain


def count_cells(labels: NDArray[np.integer], n_agents: int) -> NDArray[np.int64]:
    """Grid cells per agent in a label array, shape (n_agents,); negative labels not counted."""
    own = labels[labels >= 0]
    return np.bincount(own.ravel(), minlength=n_agents).astype(np.int64)


@dataclass(frozen=True, eq=False)
class Partition:
    """A generalized Voronoi partition of a grid.

    Attributes
    ----------
    space : Grid or Domain
    positions : ndarray of shape (n_agents, n_dims)
    labels : ndarray of int32, of shape ``grid.shape``
        Owning agent of each cell, ``-1`` where no sensor reaches, ``-2`` outside the
        search space (cells a domain's mask leaves out).
    value : ndarray of shape ``grid.shape``
        The winning node function value ``f_best`` (0 where unassigned).
    """

    grid: Grid
    positions: NDArray[np.float64]
    labels: NDArray[np.int32]
    value: NDArray[np.float64]

    @property
    def n_agents(self) -> int:
        return self.positions.shape[0]

    @cached_property
    def neighbors(self) -> set[tuple[int, int]]:
        """Edges (i, j), i < j, of the generalized Delaunay graph: cells sharing a face."""
        pairs = []
        for axis in range(self.grid.ndim):
            a = np.moveaxis(self.labels, axis, 0)
            left, right = a[:-1].ravel(), a[1:].ravel()
            keep = (left != right) & (left >= 0) & (right >= 0)
            lo = np.minimum(left[keep], right[keep]).astype(np.int64)
            hi = np.maximum(left[keep], right[keep]).astype(np.int64)
            pairs.append(np.unique(lo * self.n_agents + hi))
        codes = np.unique(np.concatenate(pairs)) if pairs else np.empty(0, np.int64)
        return {(int(c // self.n_agents), int(c % self.n_agents)) for c in codes}

    @cached_property
    def cell_sizes(self) -> NDArray[np.int64]:
        """Number of grid cells owned by each agent, shape (n_agents,)."""
        return count_cells(self.labels, self.n_agents)

    @cached_property
    def n_pieces(self) -> NDArray[np.int64]:
        """Number of face-connected pieces of each agent's cell, shape (n_agents,).

        More than one piece means a split cell; 0 means the agent owns no cell.
        """
        from scipy import ndimage

        out = np.zeros(self.n_agents, dtype=np.int64)
        boxes = ndimage.find_objects(self.labels + 1)
        for i, box in enumerate(boxes[: self.n_agents]):
            if box is not None:
                _, out[i] = ndimage.label(self.labels[box] == i)
        return out

    @cached_property
    def enclosed_by(self) -> NDArray[np.int64]:
        """The agent whose cell surrounds each agent's cell, or -1, shape (n_agents,).

        A cell is nested (the paper's Case 1 figure) when it does not touch the boundary
        of Q and every cell outside it that shares a face with it belongs to one agent.
        """
        from scipy import ndimage

        out = np.full(self.n_agents, -1, dtype=np.int64)
        boxes = ndimage.find_objects(self.labels + 1)
        for i, box in enumerate(boxes[: self.n_agents]):
            # A cell touching the boundary of Q is not nested.
            if box is None or any(
                sl.start == 0 or sl.stop == n for sl, n in zip(box, self.grid.shape)
            ):
                continue
            # The bounding box grown by one cell holds every face neighbour.
            grown = tuple(slice(sl.start - 1, sl.stop + 1) for sl in box)
            window = self.labels[grown]
            mine = window == i
            around = set()
            for axis in range(self.grid.ndim):
                for shift in (1, -1):
                    moved = np.roll(mine, shift, axis=axis)  # wraps only False margins
                    around.update(np.unique(window[moved & ~mine]).tolist())
            if len(around) == 1:
                out[i] = around.pop()
        return out


@dataclass(frozen=True, eq=False)
class PassResult:
    """Everything one pass over the grid computes.

    Attributes
    ----------
    partition : Partition
    mass : ndarray of shape (n_agents,)
        Generalized mass ``M_i = sum(phi_tilde) * cell_volume``.
    centroids : ndarray of shape (n_agents, n_dims)
        Generalized centroids ``C_i``; ``C_i = p_i`` where ``M_i = 0``.
    objective : float
        ``H = sum phi f_best dV`` with the density *before* any search in this pass,
        i.e. the uncertainty that a search at these positions removes.
    objective_by_agent : ndarray of shape (n_agents,)
        The same sum over each agent's cells (they add up to ``objective`` but for
        rounding): what each agent's search removes, the owner of a cell searching it.
    phi : ndarray of shape ``grid.shape``, or None
        The density the centroids were computed with: after the search update when the
        pass searched, otherwise the input density.
    """

    partition: Partition
    mass: NDArray[np.float64]
    centroids: NDArray[np.float64]
    objective: float
    objective_by_agent: NDArray[np.float64]
    phi: NDArray[np.float64] | None
    _first_moment: NDArray[np.float64] = field(repr=False)

    @property
    def gradient(self) -> NDArray[np.float64]:
        """dH/dp, shape (n_agents, n_dims): ``2 M_i (C_i - p_i)`` (Lemma 1)."""
        return 2.0 * self._first_moment


def check_positions(space: Space, positions: ArrayLike) -> NDArray[np.float64]:
    """Validate agent positions against a search space.

    Parameters
    ----------
    space : Grid or Domain
    positions : array_like of shape (n_agents, n_dims)

    Returns
    -------
    ndarray of shape (n_agents, n_dims), float64, C-contiguous.

    Raises
    ------
    ValueError
        On a wrong shape, NaN or infinite coordinates, agents outside the closed box,
        or two agents at the same point (the partition needs distinct nodes).
    """
    domain = as_domain(space)
    grid = domain.grid
    try:
        p = np.array(positions, dtype=np.float64, ndmin=2)
    except (TypeError, ValueError):
        raise ValueError(f"positions must be an array of numbers, got {positions!r}") from None
    if p.ndim != 2 or p.shape[1] != grid.ndim or p.shape[0] < 1:
        raise ValueError(
            f"positions must have shape (n_agents, {grid.ndim}), got {np.shape(positions)}"
        )
    bad = ~np.all(np.isfinite(p), axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"positions[{i}] is not finite: {p[i].tolist()}")
    outside = ~grid.contains(p)
    if outside.any():
        i = int(np.flatnonzero(outside)[0])
        raise ValueError(
            f"positions[{i}] = {p[i].tolist()} lies outside the domain "
            f"[{grid.lower.tolist()}, {grid.upper.tolist()}]"
        )
    blocked = ~domain.contains(p)
    if blocked.any():
        i = int(np.flatnonzero(blocked)[0])
        raise ValueError(
            f"positions[{i}] = {p[i].tolist()} is not a free point of {domain.describe()}"
        )
    order = np.lexsort(p.T[::-1])
    same = np.all(p[order[1:]] == p[order[:-1]], axis=1)
    if same.any():
        k = int(np.flatnonzero(same)[0])
        i, j = sorted((int(order[k]), int(order[k + 1])))
        raise ValueError(f"agents {i} and {j} are both at {p[i].tolist()}; nodes must differ")
    return np.ascontiguousarray(p)


def sight(
    domain: Domain, positions: NDArray[np.float64], sensors: Sequence[Sensor]
) -> NDArray[np.bool_] | None:
    """The cells each agent sees within its sensor's radius (:meth:`Domain.visibility`).

    Returns
    -------
    ndarray of bool of shape ``(n_agents, *grid.shape)``, or None
        None where nothing in the domain can hide a cell (a box, a convex area).
    """
    return domain.visibility(positions, sensor_reach(sensors))


def sensor_reach(sensors: Sequence[Sensor]) -> NDArray[np.float64]:
    """Each sensor's radius, ``inf`` where unlimited, shape (n_agents,)."""
    return np.array([np.inf if s.radius is None else float(s.radius) for s in sensors])


def voronoi_pass(
    space: Space,
    positions: ArrayLike,
    sensors: Sequence[Sensor],
    phi: ArrayLike | None = None,
    *,
    search: bool = False,
    backend: Backend = "numba",
    occlusion: bool = False,
) -> PassResult:
    """Partition the grid and compute every per-cell and per-agent quantity at once.

    Parameters
    ----------
    space : Grid or Domain
        The search space; cells outside a domain's mask are labelled ``-2`` and count
        in no sum.
    positions : array_like of shape (n_agents, n_dims)
    sensors : sequence of Sensor, one per agent
    phi : array_like of shape ``grid.shape``, optional
        Uncertainty density in [0, 1]. Without it only the partition is computed and
        masses are zero.
    search : bool, default False
        Apply the search update at these positions, then compute the centroids with
        the updated density (one HCDS time step's worth of work in one pass).
    backend : {"numba", "numpy"}, default "numba"
        ``"numpy"`` is the readable reference; ``"numba"`` the fused, pruned kernel
        (custom sensors always use the reference).
    occlusion : bool, default False
        Sensing does not see through the cells outside the space (keep-out zones, the
        outside of a non-convex area): a cell hidden from an agent has ``f = 0`` for
        it, and goes to the best agent among those that see it (``-1`` if none does).
        Runs on the numpy reference; a box or a convex area hides nothing.

    Returns
    -------
    PassResult
    """
    domain = as_domain(space)
    pos = check_positions(domain, positions)
    team = check_sensors(sensors, pos.shape[0])
    rho = None if phi is None else domain.restrict("phi", phi)
    if search:
        if rho is None:
            raise ValueError("search=True needs the density phi")
        check_can_search(team)
    visible = sight(domain, pos, team) if check_occlusion(occlusion) else None
    return evaluate(domain, pos, Team(team), rho, search=search, backend=backend, visible=visible)


def check_occlusion(occlusion: object) -> bool:
    """Validate the ``occlusion`` flag (raises ValueError naming it)."""
    if not isinstance(occlusion, bool | np.bool_):
        raise ValueError(f"occlusion must be True or False, got {occlusion!r}")
    return bool(occlusion)


def evaluate(
    domain: Domain,
    pos: NDArray[np.float64],
    team: Team,
    rho: NDArray[np.float64] | None,
    *,
    search: bool,
    backend: str,
    workspace: Workspace | None = None,
    visible: NDArray[np.bool_] | None = None,
) -> PassResult:
    """:func:`voronoi_pass` on inputs already validated (the simulation loop's entry).

    ``rho`` must be zero outside the domain's mask (:meth:`Domain.restrict`);
    ``visible``, the cells each agent sees (:func:`sight`), or None: all.
    """
    grid = domain.grid
    impl = resolve_backend(backend, team, occluded=visible is not None)
    seen = () if visible is None else (visible,)
    out = impl(grid, pos, team, rho, domain.mask, search, workspace, *seen)
    part = _made(Partition, grid=grid, positions=pos, labels=out.labels, value=out.value)
    return _made(
        PassResult,
        partition=part,
        mass=out.mass,
        centroids=out.centroids,
        objective=out.objective,
        objective_by_agent=out.objective_by_agent,
        phi=out.phi,
        _first_moment=out.first_moment,
    )


def _made(cls: type[_T], **fields: object) -> _T:
    """``cls(**fields)`` for a frozen dataclass with neither defaults nor
    ``__post_init__``, without its ``__init__``, which sets each field through
    ``object.__setattr__``: 1.1 against 2.5 us for a pass's two results, of a pass on
    100² cells' 45 (the fields are checked by tests/test_partition.py)."""
    obj = object.__new__(cls)
    obj.__dict__.update(fields)
    return obj


def partition(
    space: Space,
    positions: ArrayLike,
    sensors: Sequence[Sensor],
    *,
    backend: Backend = "numba",
    occlusion: bool = False,
) -> Partition:
    """The generalized Voronoi partition of ``space`` by agents at ``positions``.

    Parameters
    ----------
    space : Grid or Domain
        The search space; cells outside a domain's mask are labelled ``-2`` and count
        in no sum.
    positions : array_like of shape (n_agents, n_dims)
    sensors : sequence of Sensor, one per agent
    backend : {"numba", "numpy"}, default "numba"
    occlusion : bool, default False
        As for :func:`voronoi_pass`.

    Returns
    -------
    Partition
        With ``labels``, ``value``, ``neighbors``, ``cell_sizes``, ``n_pieces``.

    Examples
    --------
    >>> import gvsearch as gv
    >>> grid = gv.Grid.square(10.0, 50)
    >>> team = [gv.GaussianSensor(0.8, a) for a in (0.6, 0.08)]
    >>> part = gv.partition(grid, [[2.0, 2.0], [7.0, 7.0]], team)
    >>> sorted(part.neighbors)
    [(0, 1)]
    """
    res = voronoi_pass(space, positions, sensors, None, backend=backend, occlusion=occlusion)
    return res.partition


def standard_labels(space: Space, positions: ArrayLike) -> NDArray[np.int32]:
    """Labels of the standard (nearest-node) Voronoi partition: ``f = -r^2`` for every
    node, the overlay the partition figures draw."""
    pos = np.asarray(positions, dtype=np.float64)
    return partition(space, pos, [QuadraticSensor()] * len(pos)).labels


def centroids(
    space: Space,
    positions: ArrayLike,
    sensors: Sequence[Sensor],
    phi: ArrayLike,
    *,
    backend: Backend = "numba",
    occlusion: bool = False,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Generalized masses and centroids of every agent's cell.

    Returns
    -------
    mass : ndarray of shape (n_agents,)
    centroid : ndarray of shape (n_agents, n_dims)
        ``p_i`` itself for an agent whose cell is empty or has zero mass.
    """
    res = voronoi_pass(space, positions, sensors, phi, backend=backend, occlusion=occlusion)
    return res.mass, res.centroids


def objective(
    space: Space,
    positions: ArrayLike,
    sensors: Sequence[Sensor],
    phi: ArrayLike,
    *,
    backend: Backend = "numba",
    occlusion: bool = False,
) -> float:
    """The objective ``H = sum over assigned cells of phi * f_best * cell_volume``."""
    res = voronoi_pass(space, positions, sensors, phi, backend=backend, occlusion=occlusion)
    return res.objective


def gradient(
    space: Space,
    positions: ArrayLike,
    sensors: Sequence[Sensor],
    phi: ArrayLike,
    *,
    backend: Backend = "numba",
    occlusion: bool = False,
) -> NDArray[np.float64]:
    """Exact gradient of :func:`objective`, ``2 M_i (C_i - p_i)``, shape (n_agents, n_dims)."""
    res = voronoi_pass(space, positions, sensors, phi, backend=backend, occlusion=occlusion)
    return res.gradient


def search(
    space: Space,
    positions: ArrayLike,
    sensors: Sequence[Sensor],
    phi: ArrayLike,
    *,
    backend: Backend = "numba",
    occlusion: bool = False,
) -> NDArray[np.float64]:
    """One search: ``phi * min_i beta_i(||p_i - q||)``, unchanged where no sensor reaches.

    Returns
    -------
    ndarray of shape ``grid.shape``
        The new density (the input is not modified).
    """
    out = voronoi_pass(
        space, positions, sensors, phi, search=True, backend=backend, occlusion=occlusion
    ).phi
    assert out is not None  # a search pass always returns its density
    return out
