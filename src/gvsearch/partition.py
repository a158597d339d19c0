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
are views of that pass. Two backends compute it: ``"numpy"``, a plain reference that
loops over agents, and ``"numba"``, the fused, tile-pruned kernel of ``_kernels.py``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .grid import Grid
from .sensors import Sensor, check_sensors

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

Backend = Literal["numba", "numpy"]

# Cells per chunk in the numpy reference: bounds its temporaries to a few MiB.
_CHUNK = 1 << 16


def count_cells(labels: NDArray[np.integer], n_agents: int) -> NDArray[np.int64]:
    """Grid cells per agent in a label array, shape (n_agents,); ``-1`` cells not counted."""
    own = labels[labels >= 0]
    return np.bincount(own.ravel(), minlength=n_agents).astype(np.int64)


@dataclass(frozen=True, eq=False)
class Partition:
    """A generalized Voronoi partition of a grid.

    Attributes
    ----------
    grid : Grid
    positions : ndarray of shape (n_agents, n_dims)
    labels : ndarray of int32, of shape ``grid.shape``
        Owning agent of each cell, ``-1`` where no sensor reaches.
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
    phi : ndarray of shape ``grid.shape``
        The density the centroids were computed with: after the search update when the
        pass searched, otherwise the input density.
    """

    partition: Partition
    mass: NDArray[np.float64]
    centroids: NDArray[np.float64]
    objective: float
    phi: NDArray[np.float64]
    _first_moment: NDArray[np.float64] = field(repr=False)

    @property
    def gradient(self) -> NDArray[np.float64]:
        """dH/dp, shape (n_agents, n_dims): ``2 M_i (C_i - p_i)`` (Lemma 1)."""
        return 2.0 * self._first_moment


def check_positions(grid: Grid, positions: ArrayLike) -> NDArray[np.float64]:
    """Validate agent positions against a grid.

    Parameters
    ----------
    grid : Grid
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
    order = np.lexsort(p.T[::-1])
    same = np.all(p[order[1:]] == p[order[:-1]], axis=1)
    if same.any():
        k = int(np.flatnonzero(same)[0])
        i, j = sorted((int(order[k]), int(order[k + 1])))
        raise ValueError(f"agents {i} and {j} are both at {p[i].tolist()}; nodes must differ")
    return np.ascontiguousarray(p)


def check_can_search(team: Sequence[Sensor]) -> None:
    """Raise ValueError naming the sensors whose node function is no detection probability."""
    cannot = [i for i, s in enumerate(team) if not s.can_search]
    if cannot:
        raise ValueError(
            f"sensors {cannot} cannot search: their node function is not a detection "
            "probability (QuadraticSensor only deploys)"
        )


class Team:
    """A team's sensors with what the passes need precomputed once.

    ``simulate`` builds one and reuses it every time step; the public functions build
    one per call.
    """

    def __init__(self, sensors: Sequence[Sensor]) -> None:
        self.sensors = tuple(sensors)
        # Compare log f when every sensor has one: exact where f underflows.
        self.log_space = all(s.log_node(np.zeros(1)) is not None for s in self.sensors)
        params = [s._kernel_params() for s in self.sensors]
        self.compiled = None
        if all(p is not None for p in params):
            self.compiled = (
                np.array([p[0] for p in params], dtype=np.int64),
                np.array([p[1] for p in params], dtype=np.float64),
                np.array([p[2] for p in params], dtype=np.float64),
                np.array([np.inf if s.radius is None else s.radius**2 for s in self.sensors]),
            )

    def __len__(self) -> int:
        return len(self.sensors)

    def __getitem__(self, i: int) -> Sensor:
        return self.sensors[i]


class Workspace:
    """Output buffers reused across passes on one grid (saves allocation and page faults).

    A pass run with a workspace returns arrays that the next pass overwrites; the
    density of a search alternates between two buffers so that input and output differ.
    """

    def __init__(self, grid: Grid) -> None:
        self.labels = np.empty(grid.shape, dtype=np.int32)
        self.value = np.empty(grid.shape)
        self._phi: list[NDArray[np.float64]] = []
        self._shape = grid.shape

    def phi_out(self, phi_in: NDArray[np.float64]) -> NDArray[np.float64]:
        if not self._phi:
            self._phi = [np.empty(self._shape), np.empty(self._shape)]
        return self._phi[1] if phi_in is self._phi[0] else self._phi[0]


def _numpy_pass(grid, pos, team, phi, do_search, ws=None):
    """Reference pass: loops over agents, vectorized over chunks of cells."""
    log_space = team.log_space
    n, d = pos.shape
    axes = grid.axes
    labels = np.empty(grid.n_cells, dtype=np.int32)
    value = np.zeros(grid.n_cells)
    phi_flat = None if phi is None else phi.ravel()
    phi_out = None if phi is None else phi_flat.copy()
    s0 = np.zeros(n)
    s1 = np.zeros((n, d))
    h_sum = 0.0
    for start in range(0, grid.n_cells, _CHUNK):
        idx = np.arange(start, min(start + _CHUNK, grid.n_cells))
        q = np.stack([axes[k][i] for k, i in enumerate(np.unravel_index(idx, grid.shape))], 1)
        best = np.full(idx.size, -np.inf)
        win = np.full(idx.size, -1, dtype=np.int32)
        for i, s in enumerate(team):
            r2 = _squared_distance(q, pos[i])
            sc = s.log_node(r2) if log_space else s.node(r2)
            if s.radius is not None:
                sc = np.where(r2 <= s.radius**2, sc, -np.inf)
            better = sc > best
            best[better] = sc[better]
            win[better] = i
        labels[idx] = win
        for i in np.unique(win[win >= 0]):
            sel = np.flatnonzero(win == i)
            r2 = _squared_distance(q[sel], pos[i])
            f = team[i].node(r2)
            value[idx[sel]] = f
            if phi is None:
                continue
            rho = phi_flat[idx[sel]]
            removed = rho * f
            h_sum += float(np.sum(removed))
            if do_search:
                rho = rho - removed
                phi_out[idx[sel]] = rho
            w = -rho * team[i].dnode_dr2(r2)
            s0[i] += np.sum(w)
            s1[i] += w @ (q[sel] - pos[i])
    phi_used = phi_out.reshape(grid.shape) if do_search else phi
    return labels.reshape(grid.shape), value.reshape(grid.shape), phi_used, s0, s1, h_sum


def _squared_distance(q: NDArray[np.float64], p: NDArray[np.float64]) -> NDArray[np.float64]:
    # Same operation order as the compiled kernel, so both give bit-identical r^2.
    r2 = np.zeros(q.shape[0])
    for k in range(q.shape[1]):
        dk = q[:, k] - p[k]
        r2 += dk * dk
    return r2


def _numba_pass(grid, pos, team, phi, do_search, ws=None):
    import numba

    from ._kernels import fused_pass

    n, d = pos.shape
    pad = 3 - d
    shape3 = np.array(grid.shape + (1,) * pad, dtype=np.int64)
    tile = np.array((16, 16, 1) if d == 2 else (8, 8, 8), dtype=np.int64)
    block = np.array((8, 8, 1) if d == 2 else (4, 4, 4), dtype=np.int64)
    pos3 = np.ascontiguousarray(np.concatenate([pos, np.zeros((n, pad))], axis=1))
    kind, pa, pb, r2max = team.compiled
    if ws is None:
        ws = Workspace(grid)
    labels = ws.labels.reshape(tuple(shape3))
    value = ws.value.reshape(tuple(shape3))
    has_phi = phi is not None
    phi3 = phi.reshape(tuple(shape3)) if has_phi else np.zeros((1, 1, 1))
    phi_out = ws.phi_out(phi).reshape(tuple(shape3)) if do_search else np.zeros((1, 1, 1))
    flat = np.zeros(1)
    flat.flags.writeable = False  # the same array type as the grid's read-only axes
    axes = [*grid.axes, flat][:3]
    s0, s1, h_sum = fused_pass(
        *axes,
        tile,
        block,
        pos3,
        kind,
        pa,
        pb,
        r2max,
        team.log_space,
        phi3,
        has_phi,  # centroid sums need a density
        do_search and has_phi,
        labels,
        value,
        phi_out,
        4 * numba.get_num_threads(),
    )
    out_phi = phi_out.reshape(grid.shape) if do_search else phi
    return (
        labels.reshape(grid.shape),
        value.reshape(grid.shape),
        out_phi,
        s0,
        np.ascontiguousarray(s1[:, :d]),
        float(h_sum),
    )


def _resolve_backend(backend: str, team: Team) -> str:
    if backend not in ("numba", "numpy"):
        raise ValueError(f"backend must be 'numba' or 'numpy', got {backend!r}")
    if backend == "numba" and team.compiled is None:
        # The compiled kernel knows only the built-in sensor families.
        return "numpy"
    return backend


def voronoi_pass(
    grid: Grid,
    positions: ArrayLike,
    sensors: Sequence[Sensor],
    phi: ArrayLike | None = None,
    *,
    search: bool = False,
    backend: Backend = "numba",
) -> PassResult:
    """Partition the grid and compute every per-cell and per-agent quantity at once.

    Parameters
    ----------
    grid : Grid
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

    Returns
    -------
    PassResult
    """
    pos = check_positions(grid, positions)
    team = check_sensors(sensors, pos.shape[0])
    rho = None if phi is None else np.ascontiguousarray(grid.check_field("phi", phi))
    if search:
        if rho is None:
            raise ValueError("search=True needs the density phi")
        check_can_search(team)
    return evaluate(grid, pos, Team(team), rho, search=search, backend=backend)


def evaluate(
    grid: Grid,
    pos: NDArray[np.float64],
    team: Team,
    rho: NDArray[np.float64] | None,
    *,
    search: bool,
    backend: str,
    workspace: Workspace | None = None,
) -> PassResult:
    """:func:`voronoi_pass` on inputs already validated (the simulation loop's entry)."""
    impl = _numba_pass if _resolve_backend(backend, team) == "numba" else _numpy_pass
    labels, value, phi_used, s0, s1, h_sum = impl(grid, pos, team, rho, search, workspace)
    dv = grid.cell_volume
    safe = np.where(s0 > 0, s0, 1.0)
    cent = np.where((s0 > 0)[:, None], pos + s1 / safe[:, None], pos)
    part = Partition(grid=grid, positions=pos, labels=labels, value=value)
    return PassResult(
        partition=part,
        mass=s0 * dv,
        centroids=cent,
        objective=h_sum * dv,
        phi=phi_used,
        _first_moment=s1 * dv,
    )


def partition(
    grid: Grid,
    positions: ArrayLike,
    sensors: Sequence[Sensor],
    *,
    backend: Backend = "numba",
) -> Partition:
    """The generalized Voronoi partition of ``grid`` by agents at ``positions``.

    Parameters
    ----------
    grid : Grid
    positions : array_like of shape (n_agents, n_dims)
    sensors : sequence of Sensor, one per agent
    backend : {"numba", "numpy"}, default "numba"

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
    return voronoi_pass(grid, positions, sensors, None, backend=backend).partition


def centroids(
    grid: Grid,
    positions: ArrayLike,
    sensors: Sequence[Sensor],
    phi: ArrayLike,
    *,
    backend: Backend = "numba",
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Generalized masses and centroids of every agent's cell.

    Returns
    -------
    mass : ndarray of shape (n_agents,)
    centroid : ndarray of shape (n_agents, n_dims)
        ``p_i`` itself for an agent whose cell is empty or has zero mass.
    """
    res = voronoi_pass(grid, positions, sensors, phi, backend=backend)
    return res.mass, res.centroids


def objective(
    grid: Grid,
    positions: ArrayLike,
    sensors: Sequence[Sensor],
    phi: ArrayLike,
    *,
    backend: Backend = "numba",
) -> float:
    """The objective ``H = sum over assigned cells of phi * f_best * cell_volume``."""
    return voronoi_pass(grid, positions, sensors, phi, backend=backend).objective


def gradient(
    grid: Grid,
    positions: ArrayLike,
    sensors: Sequence[Sensor],
    phi: ArrayLike,
    *,
    backend: Backend = "numba",
) -> NDArray[np.float64]:
    """Exact gradient of :func:`objective`, ``2 M_i (C_i - p_i)``, shape (n_agents, n_dims)."""
    return voronoi_pass(grid, positions, sensors, phi, backend=backend).gradient


def search(
    grid: Grid,
    positions: ArrayLike,
    sensors: Sequence[Sensor],
    phi: ArrayLike,
    *,
    backend: Backend = "numba",
) -> NDArray[np.float64]:
    """One search: ``phi * min_i beta_i(||p_i - q||)``, unchanged where no sensor reaches.

    Returns
    -------
    ndarray of shape ``grid.shape``
        The new density (the input is not modified).
    """
    return voronoi_pass(grid, positions, sensors, phi, search=True, backend=backend).phi
