"""The detection rules: which sensors search a cell, and how much uncertainty is left.

* ``"owner"`` (the paper, eq. ``phiupdate_het``): only the agent that owns a cell in
  the generalized Voronoi partition searches it, ``phi <- phi (1 - f_best)``. The
  fused pass of :mod:`._partition` applies it.
* ``"independent"``: every sensor that reaches a cell searches it, and the looks are
  independent, ``phi <- phi prod_i (1 - f_i(||p_i - q||))``: what physically happens
  when footprints overlap. :func:`independent_search` applies it after a pass without
  search, so the partition kernel is the same for both rules.

Since every factor ``1 - f_i`` lies in [0, 1] and the owner's factor is one of them,
the independent rule never leaves more uncertainty than the owner rule.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray

from ..space._grid import Grid
from ._sensors import GaussianSensor
from ._team import Team

__all__ = ["DETECTION_RULES", "Detection", "independent_search", "independent_search_numpy"]

Detection = Literal["owner", "independent"]
#: The detection rules a simulation accepts.
DETECTION_RULES: tuple[str, ...] = ("owner", "independent")


def independent_search_numpy(
    grid: Grid,
    pos: NDArray[np.float64],
    team: Team,
    phi: NDArray[np.float64],
    visible: NDArray[np.bool_] | None = None,
) -> NDArray[np.float64]:
    """Reference: ``phi * prod_i (1 - f_i)`` with every sensor's node function.

    Parameters
    ----------
    grid : Grid
    pos : ndarray of shape (n_agents, n_dims)
    team : Team
    phi : ndarray of shape ``grid.shape``
        Zero outside the search space (the result is too).
    visible : ndarray of bool of shape ``(n_agents, *grid.shape)``, optional
        The cells each agent sees (occlusion): ``f_i = 0`` on the others.

    Returns
    -------
    ndarray of shape ``grid.shape``
        A new array.
    """
    q = grid.points()
    out = phi.ravel().copy()
    for i, sensor in enumerate(team.sensors):
        r = np.sqrt(np.sum((q - pos[i]) ** 2, axis=1))
        f = sensor.effectiveness(r)
        out *= 1.0 - (f if visible is None else np.where(visible[i].ravel(), f, 0.0))
    return out.reshape(grid.shape)


def independent_search(
    grid: Grid,
    pos: NDArray[np.float64],
    team: Team,
    phi: NDArray[np.float64],
    visible: NDArray[np.bool_] | None = None,
) -> NDArray[np.float64]:
    """:func:`independent_search_numpy`, compiled for teams of Gaussian sensors.

    Other sensors (custom node functions) and occluded sensing (``visible`` given) use
    the reference.
    """
    gaussians = [s for s in team.sensors if isinstance(s, GaussianSensor)]
    if len(gaussians) != len(team) or visible is not None:
        return independent_search_numpy(grid, pos, team, phi, visible)
    k = np.array([s.k for s in gaussians], dtype=np.float64)
    alpha = np.array([s.alpha for s in gaussians], dtype=np.float64)
    r2max = np.array([np.inf if s.radius is None else s.radius**2 for s in team.sensors])
    axes = [np.ascontiguousarray(a, dtype=np.float64) for a in grid.axes]
    flat = np.ascontiguousarray(phi, dtype=np.float64).ravel()
    out = np.empty_like(flat)
    if grid.ndim == 2:
        _kernel()(flat, out, axes[0], axes[1], axes[1][:1] * 0.0, pos, k, alpha, r2max, 2)
    else:
        _kernel()(flat, out, axes[0], axes[1], axes[2], pos, k, alpha, r2max, 3)
    return out.reshape(grid.shape)


_COMPILED = None


def _kernel():
    # Compiled on first use only: the owner rule never pays for it.
    global _COMPILED
    if _COMPILED is None:
        import numba

        from .._jit import njit

        @njit(parallel=True)
        def kernel(phi, out, ax, ay, az, pos, k, alpha, r2max, ndim):  # pragma: no cover
            nx, ny = ax.size, ay.size
            nz = az.size if ndim == 3 else 1
            n = pos.shape[0]
            for ix in numba.prange(nx):
                for iy in range(ny):
                    for iz in range(nz):
                        c = (ix * ny + iy) * nz + iz
                        rho = phi[c]
                        if rho != 0.0:
                            for i in range(n):
                                dx = ax[ix] - pos[i, 0]
                                dy = ay[iy] - pos[i, 1]
                                r2 = dx * dx + dy * dy
                                if ndim == 3:
                                    dz = az[iz] - pos[i, 2]
                                    r2 += dz * dz
                                if r2 <= r2max[i]:
                                    rho *= 1.0 - k[i] * np.exp(-alpha[i] * r2)
                        out[c] = rho

        _COMPILED = kernel
    return _COMPILED
