"""The numpy reference pass: readable, one agent at a time, vectorized over cell chunks.

The compiled kernel must give identical labels; the test suite holds the two together.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..space._grid import Grid
from . import config
from ._backends import PassOutput
from ._sensors import KIND_GAUSSIAN, Sensor
from ._team import OUTSIDE, UNREACHED, Team

__all__ = ["finish", "numpy_pass"]


def numpy_pass(
    grid: Grid,
    pos: NDArray[np.float64],
    team: Team,
    phi: NDArray[np.float64] | None,
    mask: NDArray[np.bool_] | None,
    do_search: bool,
    ws: object = None,
    visible: NDArray[np.bool_] | None = None,
):
    """Reference pass: loops over agents, vectorized over chunks of cells.

    ``ws`` is accepted for the backend interface and unused: the reference allocates.
    ``visible`` (shape ``(n_agents, *grid.shape)``, optional): the cells each agent
    sees (occlusion); a sensor ranks only the cells it sees, so a cell goes to the best
    agent among those that see it, and is unreached when none does.
    """
    log_space = team.log_space
    n, d = pos.shape
    axes = grid.axes
    labels = np.full(grid.n_cells, OUTSIDE, dtype=np.int32)
    value = np.zeros(grid.n_cells)
    # Without a density only labels and values are computed: an empty density stands in.
    phi_flat = np.zeros(0) if phi is None else phi.ravel()
    phi_out = phi_flat.copy()
    inside = None if mask is None else mask.ravel()
    seen = None if visible is None else visible.reshape(n, -1)
    s0 = np.zeros(n)
    s1 = np.zeros((n, d))
    h_sum = 0.0
    h_agent = np.zeros(n)
    for start in range(0, grid.n_cells, config.REFERENCE_CHUNK):
        idx = np.arange(start, min(start + config.REFERENCE_CHUNK, grid.n_cells))
        if inside is not None:
            idx = idx[inside[idx]]
        q = np.stack([axes[k][i] for k, i in enumerate(np.unravel_index(idx, grid.shape))], 1)
        best = np.full(idx.size, -np.inf)
        win = np.full(idx.size, UNREACHED, dtype=np.int32)
        for i, s in enumerate(team.sensors):
            r2 = _squared_distance(q, pos[i])
            log_f = s.log_node(r2) if log_space else None
            sc = _rank(s, r2) if log_f is None else log_f
            if s.radius is not None:
                sc = np.where(r2 <= s.radius**2, sc, -np.inf)
            if seen is not None:
                sc = np.where(seen[i, idx], sc, -np.inf)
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
            share = float(np.sum(removed))
            h_sum += share
            h_agent[i] += share
            if do_search:
                rho = rho - removed
                phi_out[idx[sel]] = rho
            w = -rho * team[i].dnode_dr2(r2)
            s0[i] += np.sum(w)
            s1[i] += w @ (q[sel] - pos[i])
    phi_used = phi_out.reshape(grid.shape) if do_search and phi is not None else phi
    moments = finish(pos, s0, s1, h_sum, h_agent, grid.cell_volume)
    return PassOutput(labels.reshape(grid.shape), value.reshape(grid.shape), phi_used, *moments)


def finish(
    pos: NDArray[np.float64],
    s0: NDArray[np.float64],
    s1: NDArray[np.float64],
    h_sum: float,
    h_agent: NDArray[np.float64],
    dv: float,
) -> tuple[
    NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], float, NDArray[np.float64]
]:
    """What a pass reports of each agent, from its sums over the cells (the reference of
    the compiled kernel's ``_finish``).

    Parameters
    ----------
    pos : ndarray of shape (n_agents, n_dims)
    s0 : ndarray of shape (n_agents,)
        Sum over each agent's cells of ``phi_tilde``.
    s1 : ndarray of shape (n_agents, n_dims)
        Sum over each agent's cells of ``phi_tilde * (q - p_i)``.
    h_sum : float
        Sum over assigned cells of ``phi * f_best``.
    h_agent : ndarray of shape (n_agents,)
        The same sum over each agent's cells.
    dv : float
        The cell volume.

    Returns
    -------
    mass, centroids, first_moment, objective, objective_by_agent
        ``M_i = s0 dv``, ``C_i = p_i + s1 / s0`` (``p_i`` where ``s0 <= 0``),
        ``s1 dv``, ``h_sum dv`` and ``h_agent dv``.
    """
    # Divided by inf where the mass is not positive (a density with negative values can
    # make s0 <= 0 while s1 is not 0): the centroid is p itself then.
    cent = pos + s1 / np.where(s0 > 0, s0, np.inf)[:, None]
    return s0 * dv, cent, s1 * dv, h_sum * dv, h_agent * dv


def _rank(sensor: Sensor, r2: NDArray[np.float64]) -> NDArray[np.float64]:
    """The node value cells are ranked by outside log space, computed as the kernel does.

    The kernel takes ``exp(log k - alpha r^2)`` for a Gaussian sensor, which can differ
    from ``k exp(-alpha r^2)`` in the last bit and so flip a near tie in a mixed team.
    """
    params = sensor._kernel_params()
    if params is not None and params[0] == KIND_GAUSSIAN:
        _, log_k, alpha = params
        return np.exp(log_k - alpha * r2)
    return sensor.node(r2)


def _squared_distance(q: NDArray[np.float64], p: NDArray[np.float64]) -> NDArray[np.float64]:
    # Same operation order as the compiled kernel, so both give bit-identical r^2.
    r2 = np.zeros(q.shape[0])
    for k in range(q.shape[1]):
        dk = q[:, k] - p[k]
        r2 += dk * dk
    return r2
