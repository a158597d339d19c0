"""The compiled (numba) generalized-Voronoi pass.

One fused, tiled sweep over the grid computes, for every cell, the winning agent and
its node function value, and for every agent the sums its generalized centroid needs.
The numpy reference in ``partition.py`` computes the same quantities one agent at a
time; the test suite holds the two to identical labels.

Why tiles: an agent can win a cell only where its node function is at least the best
value some agent is *guaranteed* on that cell. Over a tile of cells, each agent's node
function lies between its values at the tile's farthest and nearest points, so per tile
only the agents whose upper bound reaches the best lower bound are candidates. The
bounds use the same floating-point expressions as the per-cell values, and rounding is
monotone, so pruning never changes a label.

2-D grids run through the 3-D kernel with one layer of cells and a zero z coordinate:
adding ``0.0`` to a squared distance is exact, so the results are bit-identical.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .sensors import KIND_GAUSSIAN

_NEG_INF = -math.inf


@numba.njit(cache=True, inline="always")
def _score(kind, a, b, r2, log_space):
    # log f for Gaussian sensors in log space (exact where f underflows), f otherwise.
    if kind == KIND_GAUSSIAN:
        if log_space:
            return a - b * r2
        return math.exp(a - b * r2)
    return -r2


@numba.njit(cache=True, inline="always")
def _weight_factor(kind, b, value):
    # -df/d(r^2): alpha * f for Gaussian sensors, 1 for the quadratic node function.
    if kind == KIND_GAUSSIAN:
        return b * value
    return 1.0


@numba.njit(cache=True, parallel=True)
def fused_pass(
    lo,
    h,
    shape,
    tile,
    pos,
    kind,
    pa,
    pb,
    r2max,
    log_space,
    phi,
    want_moments,
    do_search,
    labels,
    value,
    phi_out,
    n_chunks,
):
    """Label every cell and accumulate per-agent centroid sums.

    Parameters
    ----------
    lo, h : float64 arrays of shape (3,)
        Grid lower corner and cell spacing (z padded for 2-D grids).
    shape, tile : int64 arrays of shape (3,)
        Cells and cells per tile along each axis.
    pos : float64 array of shape (n_agents, 3)
    kind, pa, pb, r2max : arrays of shape (n_agents,)
        Sensor family code, its two parameters and squared range (inf if unlimited).
    log_space : bool
        Compare log f (all sensors Gaussian) rather than f.
    phi : float64 array of shape ``shape``
        Uncertainty density; read only when ``want_moments`` or ``do_search``.
    want_moments, do_search : bool
        Accumulate centroid sums; apply the search update into ``phi_out`` (and
        accumulate the sums with the updated density).
    labels, value, phi_out : output arrays of shape ``shape``
    n_chunks : int
        Independent partial sums; a few per thread balances uneven tiles.

    Returns
    -------
    s0 : float64 array of shape (n_agents,)
        Sum over each cell of ``phi_tilde``.
    s1 : float64 array of shape (n_agents, 3)
        Sum over each cell of ``phi_tilde * (q - p_i)``.
    h_sum : float
        Sum over assigned cells of ``phi * f_best`` (density before any search).
    """
    n_agents = pos.shape[0]
    nx, ny, nz = shape[0], shape[1], shape[2]
    tx, ty, tz = tile[0], tile[1], tile[2]
    ntx = (nx + tx - 1) // tx
    nty = (ny + ty - 1) // ty
    ntz = (nz + tz - 1) // tz
    n_tiles = ntx * nty * ntz
    n_chunks = max(1, min(n_tiles, n_chunks))
    part_s0 = np.zeros((n_chunks, n_agents))
    part_s1 = np.zeros((n_chunks, n_agents, 3))
    part_h = np.zeros(n_chunks)
    for c in numba.prange(n_chunks):
        cand = np.empty(n_agents, dtype=np.int64)
        ub = np.empty(n_agents)
        s0 = part_s0[c]
        s1 = part_s1[c]
        h_acc = 0.0
        for t in range(c, n_tiles, n_chunks):
            itz = t % ntz
            ity = (t // ntz) % nty
            itx = t // (ntz * nty)
            x0 = itx * tx
            y0 = ity * ty
            z0 = itz * tz
            x1 = min(x0 + tx, nx)
            y1 = min(y0 + ty, ny)
            z1 = min(z0 + tz, nz)
            # Cell-centre extent of the tile, computed as the cell loop computes centres.
            ax0 = lo[0] + (x0 + 0.5) * h[0]
            ax1 = lo[0] + (x1 - 1 + 0.5) * h[0]
            ay0 = lo[1] + (y0 + 0.5) * h[1]
            ay1 = lo[1] + (y1 - 1 + 0.5) * h[1]
            az0 = lo[2] + (z0 + 0.5) * h[2]
            az1 = lo[2] + (z1 - 1 + 0.5) * h[2]
            best_lb = _NEG_INF
            for j in range(n_agents):
                px = pos[j, 0]
                py = pos[j, 1]
                pz = pos[j, 2]
                dx = max(ax0 - px, 0.0, px - ax1)
                dy = max(ay0 - py, 0.0, py - ay1)
                dz = max(az0 - pz, 0.0, pz - az1)
                dmin2 = dx * dx + dy * dy + dz * dz
                if dmin2 > r2max[j]:
                    ub[j] = _NEG_INF
                    continue
                ub[j] = _score(kind[j], pa[j], pb[j], dmin2, log_space)
                ex = max(abs(px - ax0), abs(ax1 - px))
                ey = max(abs(py - ay0), abs(ay1 - py))
                ez = max(abs(pz - az0), abs(az1 - pz))
                dmax2 = ex * ex + ey * ey + ez * ez
                if dmax2 <= r2max[j]:
                    lb = _score(kind[j], pa[j], pb[j], dmax2, log_space)
                    if lb > best_lb:
                        best_lb = lb
            n_cand = 0
            for j in range(n_agents):
                if ub[j] != _NEG_INF and ub[j] >= best_lb:
                    cand[n_cand] = j
                    n_cand += 1
            for ix in range(x0, x1):
                qx = lo[0] + (ix + 0.5) * h[0]
                for iy in range(y0, y1):
                    qy = lo[1] + (iy + 0.5) * h[1]
                    for iz in range(z0, z1):
                        qz = lo[2] + (iz + 0.5) * h[2]
                        best = _NEG_INF
                        win = -1
                        for m in range(n_cand):
                            j = cand[m]
                            dx = qx - pos[j, 0]
                            dy = qy - pos[j, 1]
                            dz = qz - pos[j, 2]
                            r2 = dx * dx + dy * dy + dz * dz
                            if r2 <= r2max[j]:
                                sc = _score(kind[j], pa[j], pb[j], r2, log_space)
                                if sc > best:
                                    best = sc
                                    win = j
                        labels[ix, iy, iz] = win
                        if win < 0:
                            value[ix, iy, iz] = 0.0
                            if do_search:
                                phi_out[ix, iy, iz] = phi[ix, iy, iz]
                            continue
                        f = math.exp(best) if log_space else best
                        value[ix, iy, iz] = f
                        if not (want_moments or do_search):
                            continue
                        rho = phi[ix, iy, iz]
                        h_acc += rho * f
                        if do_search:
                            rho = rho * (1.0 - f)
                            phi_out[ix, iy, iz] = rho
                        if want_moments:
                            w = rho * _weight_factor(kind[win], pb[win], f)
                            s0[win] += w
                            s1[win, 0] += w * (qx - pos[win, 0])
                            s1[win, 1] += w * (qy - pos[win, 1])
                            s1[win, 2] += w * (qz - pos[win, 2])
        part_h[c] = h_acc
    s0_tot = np.zeros(n_agents)
    s1_tot = np.zeros((n_agents, 3))
    for c in range(n_chunks):
        s0_tot += part_s0[c]
        s1_tot += part_s1[c]
    return s0_tot, s1_tot, part_h.sum()
