"""The compiled (numba) generalized-Voronoi pass.

One fused, tiled sweep over the grid computes, for every cell, the winning agent and
its node function value, and for every agent the sums its generalized centroid needs,
with per-chunk partial sums (no race, no (n_cells x n_agents) array: memory beyond the
outputs is O(n_agents x chunks)).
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

from ._sensors import KIND_GAUSSIAN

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


# Not inlined: it runs once per tile, not per cell, and inlining its two call sites
# costs a quarter of the first-run compile time for no measurable speed.
@numba.njit(cache=True)
def _candidates(src, n_src, box, pos, kind, pa, pb, r2max, log_space, out_idx, out_ub):
    """Agents of ``src[:n_src]`` that can win some cell of ``box``, with upper bounds.

    ``box`` holds the cell-centre extent (x0, x1, y0, y1, z0, z1). An agent is kept when
    its node function at the box's nearest point reaches the best value some agent is
    guaranteed at the box's farthest point. Returns the count; ``out_idx`` and
    ``out_ub`` (which may alias nothing in ``src``) receive the survivors in index order.
    """
    best_lb = _NEG_INF
    for m in range(n_src):
        j = src[m]
        px = pos[j, 0]
        py = pos[j, 1]
        pz = pos[j, 2]
        dx = max(box[0] - px, 0.0, px - box[1])
        dy = max(box[2] - py, 0.0, py - box[3])
        dz = max(box[4] - pz, 0.0, pz - box[5])
        dmin2 = dx * dx + dy * dy + dz * dz
        if dmin2 > r2max[j]:
            out_ub[m] = _NEG_INF
            continue
        out_ub[m] = _score(kind[j], pa[j], pb[j], dmin2, log_space)
        ex = max(abs(px - box[0]), abs(box[1] - px))
        ey = max(abs(py - box[2]), abs(box[3] - py))
        ez = max(abs(pz - box[4]), abs(box[5] - pz))
        dmax2 = ex * ex + ey * ey + ez * ez
        if dmax2 <= r2max[j]:
            lb = _score(kind[j], pa[j], pb[j], dmax2, log_space)
            if lb > best_lb:
                best_lb = lb
    n = 0
    for m in range(n_src):
        u = out_ub[m]
        if u != _NEG_INF and u >= best_lb:
            out_idx[n] = src[m]
            out_ub[n] = u
            n += 1
    return n


@numba.njit(cache=True, inline="always")
def _row(ix, iy, z0, qx, qy, qrow, planar, cand, fields, flags, scratch):
    """Label one row of cells (along y for 2-D grids, along z for 3-D) from its tile's
    candidates; returns the row's sum of ``phi * f_best``. ``qrow`` holds the row's
    cell-centre coordinates.

    Candidates come in increasing index order and only a strictly better score
    replaces the best, so ties go to the lowest index. The inner loop runs over the
    row's cells, which the compiler turns into SIMD code.

    ``cand`` is the tile's candidates (count, indices, x, y, z, kind, a, b, r^2 max),
    ``fields`` the grid arrays (phi, labels, value, phi_out), ``flags`` (log_space,
    want_moments, do_search) and ``scratch`` the per-candidate sums and row buffers.
    """
    nt, tidx, cx, cy, cz, ck, ca, cb, cr = cand
    phi, labels, value, phi_out = fields
    log_space, want_moments, do_search = flags
    acc0, acc1, best, slot = scratch
    n_row = qrow.size
    for k in range(n_row):
        best[k] = _NEG_INF
        slot[k] = -1
    for m in range(nt):
        ex = qx - cx[m]
        base = ex * ex
        if not planar:
            ey = qy - cy[m]
            base += ey * ey
        am = ca[m]
        bm = cb[m]
        rm = cr[m]
        km = ck[m]
        for k in range(n_row):
            d = qrow[k] - (cy[m] if planar else cz[m])
            r2 = base + d * d
            sc = _score(km, am, bm, r2, log_space)
            if r2 <= rm and sc > best[k]:
                best[k] = sc
                slot[k] = m
    removed = 0.0
    for k in range(n_row):
        iyk = iy + k if planar else iy
        izk = z0 if planar else z0 + k
        m = slot[k]
        if m < 0:
            labels[ix, iyk, izk] = -1
            value[ix, iyk, izk] = 0.0
            if do_search:
                phi_out[ix, iyk, izk] = phi[ix, iyk, izk]
            continue
        labels[ix, iyk, izk] = tidx[m]
        f = math.exp(best[k]) if log_space else best[k]
        value[ix, iyk, izk] = f
        if not (want_moments or do_search):
            continue
        rho = phi[ix, iyk, izk]
        rem = rho * f
        removed += rem
        if do_search:
            rho = rho - rem
            phi_out[ix, iyk, izk] = rho
        if want_moments:
            w = rho * _weight_factor(ck[m], cb[m], f)
            acc0[m] += w
            acc1[m, 0] += w * (qx - cx[m])
            if planar:
                acc1[m, 1] += w * (qrow[k] - cy[m])
            else:
                acc1[m, 1] += w * (qy - cy[m])
                acc1[m, 2] += w * (qrow[k] - cz[m])
    return removed


@numba.njit(cache=True, parallel=True)
def fused_pass(
    ax,
    ay,
    az,
    tile,
    block,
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

    Two levels of pruning: each block of ``block`` tiles keeps the agents that can win
    somewhere in it; each tile keeps those of its block's agents that can win somewhere
    in the tile, sorted by their upper bound, so that a cell stops scanning as soon as
    the next bound falls below its best value.

    Parameters
    ----------
    ax, ay, az : float64 arrays
        Cell-centre coordinates along each axis (``az = [0.0]`` for 2-D grids); the
        kernel never recomputes a centre, so bounds and distances use the very same
        numbers as the numpy reference.
    tile, block : int64 arrays of shape (3,)
        Cells per tile and tiles per block along each axis.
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
        Independent partial sums; a few per thread balances uneven blocks.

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
    nx, ny, nz = ax.size, ay.size, az.size
    # A padded 2-D grid: every z offset is exactly 0, so skip it.
    planar = nz == 1 and az[0] == 0.0 and np.all(pos[:, 2] == 0.0)
    bx, by, bz = tile[0] * block[0], tile[1] * block[1], tile[2] * block[2]
    nbx = (nx + bx - 1) // bx
    nby = (ny + by - 1) // by
    nbz = (nz + bz - 1) // bz
    n_blocks = nbx * nby * nbz
    n_chunks = max(1, min(n_blocks, n_chunks))
    everyone = np.arange(n_agents)
    part_s0 = np.zeros((n_chunks, n_agents))
    part_s1 = np.zeros((n_chunks, n_agents, 3))
    part_h = np.zeros(n_chunks)
    for c in numba.prange(n_chunks):
        bidx = np.empty(n_agents, dtype=np.int64)
        bub = np.empty(n_agents)
        tidx = np.empty(n_agents, dtype=np.int64)
        tub = np.empty(n_agents)
        cx = np.empty(n_agents)
        cy = np.empty(n_agents)
        cz = np.empty(n_agents)
        ck = np.empty(n_agents, dtype=np.int64)
        ca = np.empty(n_agents)
        cb = np.empty(n_agents)
        cr = np.empty(n_agents)
        box = np.empty(6)
        acc0 = np.empty(n_agents)
        acc1 = np.empty((n_agents, 3))
        rbest = np.empty(max(tile[1], tile[2]))
        rslot = np.empty(max(tile[1], tile[2]), dtype=np.int64)
        scratch = (acc0, acc1, rbest, rslot)
        fields = (phi, labels, value, phi_out)
        flags = (log_space, want_moments, do_search)
        s0 = part_s0[c]
        s1 = part_s1[c]
        h_acc = 0.0
        for b in range(c, n_blocks, n_chunks):
            bx0 = (b // (nbz * nby)) * bx
            by0 = ((b // nbz) % nby) * by
            bz0 = (b % nbz) * bz
            bx1 = min(bx0 + bx, nx)
            by1 = min(by0 + by, ny)
            bz1 = min(bz0 + bz, nz)
            box[0], box[1] = ax[bx0], ax[bx1 - 1]
            box[2], box[3] = ay[by0], ay[by1 - 1]
            box[4], box[5] = az[bz0], az[bz1 - 1]
            nb = _candidates(
                everyone, n_agents, box, pos, kind, pa, pb, r2max, log_space, bidx, bub
            )
            for x0 in range(bx0, bx1, tile[0]):
                x1 = min(x0 + tile[0], bx1)
                for y0 in range(by0, by1, tile[1]):
                    y1 = min(y0 + tile[1], by1)
                    for z0 in range(bz0, bz1, tile[2]):
                        z1 = min(z0 + tile[2], bz1)
                        box[0], box[1] = ax[x0], ax[x1 - 1]
                        box[2], box[3] = ay[y0], ay[y1 - 1]
                        box[4], box[5] = az[z0], az[z1 - 1]
                        nt = _candidates(
                            bidx, nb, box, pos, kind, pa, pb, r2max, log_space, tidx, tub
                        )
                        for m in range(nt):
                            j = tidx[m]
                            cx[m] = pos[j, 0]
                            cy[m] = pos[j, 1]
                            cz[m] = pos[j, 2]
                            ck[m] = kind[j]
                            ca[m] = pa[j]
                            cb[m] = pb[j]
                            cr[m] = r2max[j]
                        for m in range(nt):
                            acc0[m] = 0.0
                            acc1[m, 0] = 0.0
                            acc1[m, 1] = 0.0
                            acc1[m, 2] = 0.0
                        for ix in range(x0, x1):
                            # 2-D: one row along y; 3-D: one row along z per y.
                            cand = (nt, tidx, cx, cy, cz, ck, ca, cb, cr)
                            for r in range(1 if planar else y1 - y0):
                                iy = y0 + r
                                qrow = ay[y0:y1] if planar else az[z0:z1]
                                h_acc += _row(
                                    ix,
                                    iy,
                                    z0,
                                    ax[ix],
                                    ay[iy],
                                    qrow,
                                    planar,
                                    cand,
                                    fields,
                                    flags,
                                    scratch,
                                )
                        if want_moments:
                            for m in range(nt):
                                j = tidx[m]
                                s0[j] += acc0[m]
                                s1[j, 0] += acc1[m, 0]
                                s1[j, 1] += acc1[m, 1]
                                s1[j, 2] += acc1[m, 2]
        part_h[c] = h_acc
    s0_tot = np.zeros(n_agents)
    s1_tot = np.zeros((n_agents, 3))
    for c in range(n_chunks):
        s0_tot += part_s0[c]
        s1_tot += part_s1[c]
    return s0_tot, s1_tot, part_h.sum()
