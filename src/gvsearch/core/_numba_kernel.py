"""The compiled (numba) generalized-Voronoi pass.

One fused, tiled sweep over the grid computes, for every cell, the winning agent and
its node function value, and for every agent the sums its generalized centroid needs,
with per-chunk partial sums (no race, no (n_cells x n_agents) array: memory beyond the
outputs is O(n_agents x chunks)).
The numpy reference in ``_reference.py`` computes the same quantities one agent at a
time; the test suite holds the two to identical labels.

Why tiles: an agent can win a cell only where its node function is at least the best
value some agent is *guaranteed* on that cell. Over a tile of cells, each agent's node
function lies between its values at the tile's farthest and nearest points, so per tile
only the agents whose upper bound reaches the best lower bound are candidates. The
bounds use the same floating-point expressions as the per-cell values, and rounding is
monotone, so pruning never changes a label.

The domain's cell mask is summarized per block and per tile: a tile wholly outside is
filled with :data:`OUTSIDE` without looking at any agent, a tile wholly inside runs
exactly as without a mask, and only tiles that straddle the boundary test each cell.

2-D grids run through the 3-D kernel with one layer of cells and a zero z coordinate:
adding ``0.0`` to a squared distance is exact, so the results are bit-identical.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ._sensors import KIND_GAUSSIAN, KIND_QUADRATIC
from ._team import OUTSIDE, UNREACHED

_NEG_INF = -math.inf
# Below this log f, exp(log f) is computed directly (see _row): e^-700 is far above the
# smallest normal double (about e^-708), so both split factors stay normal above it.
_SPLIT_MIN = -700.0


@numba.njit(cache=True, inline="always")
def _score(kind, a, b, r2, log_space):
    # log f for Gaussian sensors in log space (exact where f underflows), f otherwise.
    if kind == KIND_QUADRATIC:
        return -r2
    if log_space:
        return a - b * r2
    return math.exp(a - b * r2)


@numba.njit(cache=True, inline="always")
def _weight_factor(kind, b, value):
    # -df/d(r^2): 1 for the quadratic node function, alpha * f for Gaussian sensors.
    if kind == KIND_GAUSSIAN:
        return b * value
    return 1.0


# Not inlined: it runs once per tile, not per cell, and inlining its two call sites
# costs a quarter of the first-run compile time for no measurable speed.
@numba.njit(cache=True)
def _candidates(src, n_src, box, pos, kind, pa, pb, r2max, log_space, out_idx, ub):
    """Agents of ``src[:n_src]`` that can win some cell of ``box``.

    ``box`` holds the cell-centre extent (x0, x1, y0, y1, z0, z1). An agent is kept when
    its node function at the box's nearest point reaches the best value some agent is
    guaranteed at the box's farthest point. Returns the count; ``out_idx`` (which must
    not alias ``src``) receives the survivors in index order. ``ub`` is scratch space
    for the upper bounds, at least ``n_src`` long.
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
            ub[m] = _NEG_INF
            continue
        ub[m] = _score(kind[j], pa[j], pb[j], dmin2, log_space)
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
        u = ub[m]
        if u != _NEG_INF and u >= best_lb:
            out_idx[n] = src[m]
            n += 1
    return n


@numba.njit(cache=True)
def _count_inside(mask, x0, x1, y0, y1, z0, z1):
    """Number of cells of the box ``[x0, x1) x [y0, y1) x [z0, z1)`` inside the mask."""
    n = 0
    for ix in range(x0, x1):
        for iy in range(y0, y1):
            for iz in range(z0, z1):
                n += mask[ix, iy, iz]
    return n


@numba.njit(cache=True)
def _fill_outside(fields, do_search, x0, x1, y0, y1, z0, z1):
    """Label a box of cells wholly outside the mask (their density passes through)."""
    phi, labels, value, phi_out, _ = fields
    for ix in range(x0, x1):
        for iy in range(y0, y1):
            for iz in range(z0, z1):
                labels[ix, iy, iz] = OUTSIDE
                value[ix, iy, iz] = 0.0
                if do_search:
                    phi_out[ix, iy, iz] = phi[ix, iy, iz]


@numba.njit(cache=True, inline="always")
def _row(ix, iy, z0, qx, qy, qrow, planar, cand, fields, flags, scratch):
    """Label one row of cells (along y for 2-D grids, along z for 3-D) from its tile's
    candidates; returns the row's sum of ``phi * f_best``. ``qrow`` holds the row's
    cell-centre coordinates.

    Candidates come in increasing index order and only a strictly better score
    replaces the best, so ties go to the lowest index. The inner loop runs over the
    row's cells, which the compiler turns into SIMD code.

    In log space (all sensors Gaussian) the winner's value is not ``exp(best)`` but
    ``exp(a - b * base) * erow[m, k]``, the node function split into the row's fixed
    offset and the in-row offset: ``nt`` exps per row instead of one per cell, with
    ``erow`` computed once per tile. Both factors are normal numbers wherever
    ``best >= _SPLIT_MIN``; below it, where the product could lose precision to
    subnormals, the value is ``exp(best)`` itself.

    ``cand`` is the tile's candidates (count, indices, x, y, z, kind, a, b, r^2 max),
    ``fields`` the grid arrays (phi, labels, value, phi_out, mask), ``flags``
    (log_space, want_moments, do_search, check_mask: whether this tile straddles the
    mask's boundary) and ``scratch`` the per-candidate sums, row buffers and the
    split factors (``ebase`` per candidate, ``erow`` per candidate and row cell).
    """
    nt, tidx, cx, cy, cz, ck, ca, cb, cr = cand
    phi, labels, value, phi_out, mask = fields
    log_space, want_moments, do_search, check_mask = flags
    acc0, acc1, best, slot, ebase, erow = scratch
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
        if log_space:
            ebase[m] = math.exp(am - bm * base)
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
        outside = check_mask and mask[ix, iyk, izk] == 0
        if m < 0 or outside:
            labels[ix, iyk, izk] = OUTSIDE if outside else UNREACHED
            value[ix, iyk, izk] = 0.0
            if do_search:
                phi_out[ix, iyk, izk] = phi[ix, iyk, izk]
            continue
        labels[ix, iyk, izk] = tidx[m]
        f = best[k]
        if log_space:
            f = ebase[m] * erow[m, k] if f >= _SPLIT_MIN else math.exp(f)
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


@numba.njit(cache=True)
def _sweep_chunk(c, n_chunks, geom, team, fields, flags, s0, s1):
    """Sweep the blocks ``c, c + n_chunks, ...`` of the grid; returns their sum of
    ``phi * f_best`` and adds each agent's centroid sums into ``s0`` and ``s1``.

    ``geom`` is (ax, ay, az, tile, block, planar), ``team`` (pos, kind, pa, pb, r2max),
    ``fields`` (phi, labels, value, phi_out, mask) and ``flags`` (log_space,
    want_moments, do_search, has_mask), as :func:`fused_pass` documents them.
    """
    ax, ay, az, tile, block, planar = geom
    pos, kind, pa, pb, r2max = team
    mask = fields[4]
    log_space, want_moments, do_search, has_mask = flags
    n_agents = pos.shape[0]
    nx, ny, nz = ax.size, ay.size, az.size
    bx, by, bz = tile[0] * block[0], tile[1] * block[1], tile[2] * block[2]
    nbx = (nx + bx - 1) // bx
    nby = (ny + by - 1) // by
    nbz = (nz + bz - 1) // bz
    everyone = np.arange(n_agents)
    bidx = np.empty(n_agents, dtype=np.int64)
    tidx = np.empty(n_agents, dtype=np.int64)
    ub = np.empty(n_agents)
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
    n_row = max(tile[1], tile[2])
    rbest = np.empty(n_row)
    rslot = np.empty(n_row, dtype=np.int64)
    ebase = np.empty(n_agents)
    erow = np.empty((n_agents, n_row))
    scratch = (acc0, acc1, rbest, rslot, ebase, erow)
    h_acc = 0.0
    for b in range(c, nbx * nby * nbz, n_chunks):
        # Blocks are numbered in C order over (nbx, nby, nbz), like the cells, so that
        # consecutive blocks of a chunk touch neighbouring memory.
        bx0 = (b // (nbz * nby)) * bx
        by0 = ((b // nbz) % nby) * by
        bz0 = (b % nbz) * bz
        bx1 = min(bx0 + bx, nx)
        by1 = min(by0 + by, ny)
        bz1 = min(bz0 + bz, nz)
        if has_mask and _count_inside(mask, bx0, bx1, by0, by1, bz0, bz1) == 0:
            _fill_outside(fields, do_search, bx0, bx1, by0, by1, bz0, bz1)
            continue
        box[0], box[1] = ax[bx0], ax[bx1 - 1]
        box[2], box[3] = ay[by0], ay[by1 - 1]
        box[4], box[5] = az[bz0], az[bz1 - 1]
        nb = _candidates(everyone, n_agents, box, pos, kind, pa, pb, r2max, log_space, bidx, ub)
        for x0 in range(bx0, bx1, tile[0]):
            x1 = min(x0 + tile[0], bx1)
            for y0 in range(by0, by1, tile[1]):
                y1 = min(y0 + tile[1], by1)
                for z0 in range(bz0, bz1, tile[2]):
                    z1 = min(z0 + tile[2], bz1)
                    check_mask = False
                    if has_mask:
                        inside = _count_inside(mask, x0, x1, y0, y1, z0, z1)
                        if inside == 0:
                            _fill_outside(fields, do_search, x0, x1, y0, y1, z0, z1)
                            continue
                        check_mask = inside < (x1 - x0) * (y1 - y0) * (z1 - z0)
                    box[0], box[1] = ax[x0], ax[x1 - 1]
                    box[2], box[3] = ay[y0], ay[y1 - 1]
                    box[4], box[5] = az[z0], az[z1 - 1]
                    nt = _candidates(bidx, nb, box, pos, kind, pa, pb, r2max, log_space, tidx, ub)
                    for m in range(nt):
                        j = tidx[m]
                        cx[m] = pos[j, 0]
                        cy[m] = pos[j, 1]
                        cz[m] = pos[j, 2]
                        ck[m] = kind[j]
                        ca[m] = pa[j]
                        cb[m] = pb[j]
                        cr[m] = r2max[j]
                        acc0[m] = 0.0
                        acc1[m, 0] = 0.0
                        acc1[m, 1] = 0.0
                        acc1[m, 2] = 0.0
                    if log_space:
                        # The in-row factor of each candidate's node function; every
                        # row of the tile has the same in-row offsets.
                        qrow = ay[y0:y1] if planar else az[z0:z1]
                        for m in range(nt):
                            c_row = cy[m] if planar else cz[m]
                            for k in range(qrow.size):
                                d = qrow[k] - c_row
                                erow[m, k] = math.exp(-cb[m] * (d * d))
                    cand = (nt, tidx, cx, cy, cz, ck, ca, cb, cr)
                    row_flags = (log_space, want_moments, do_search, check_mask)
                    for ix in range(x0, x1):
                        # 2-D: one row along y; 3-D: one row along z per y.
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
                                row_flags,
                                scratch,
                            )
                    if want_moments:
                        for m in range(nt):
                            j = tidx[m]
                            s0[j] += acc0[m]
                            s1[j, 0] += acc1[m, 0]
                            s1[j, 1] += acc1[m, 1]
                            s1[j, 2] += acc1[m, 2]
    return h_acc


@numba.njit(cache=True, parallel=True)
def fused_pass(geom, team, fields, flags, n_chunks):
    """Label every cell and accumulate per-agent centroid sums, on numba's threads.

    Two levels of pruning: each block of ``block`` tiles keeps the agents that can win
    somewhere in it; each tile keeps those of its block's agents that can win somewhere
    in the tile. Blocks are dealt round-robin to ``n_chunks`` independent partial sums.

    Parameters
    ----------
    geom : tuple (ax, ay, az, tile, block, planar)
        ``ax, ay, az``: float64 cell-centre coordinates along each axis (``az = [0.0]``
        for 2-D grids); the kernel never recomputes a centre, so bounds and distances
        use the very same numbers as the numpy reference. ``tile, block``: int64 arrays
        of shape (3,), cells per tile and tiles per block along each axis. ``planar``:
        a 2-D grid padded to 3-D, whose z offsets are exactly 0 and are skipped.
    team : tuple (pos, kind, pa, pb, r2max)
        ``pos`` float64 of shape (n_agents, 3); the others of shape (n_agents,): sensor
        family code, its two parameters and squared range (inf if unlimited).
    fields : tuple (phi, labels, value, phi_out, mask)
        Arrays of the padded 3-D grid shape: the density (read only when centroid sums
        or the search are asked for), the outputs, and the cell mask as uint8 (1 inside
        the search space); arrays that are not used may be of shape (1, 1, 1).
    flags : tuple of bool (log_space, want_moments, do_search, has_mask)
        Compare log f (all sensors Gaussian) rather than f; accumulate centroid sums;
        apply the search update into ``phi_out`` (and accumulate the sums with the
        updated density); read ``mask``.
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
    ax, ay, az, tile, block, _ = geom
    n_agents = team[0].shape[0]
    n_blocks = 1
    for k, n in enumerate((ax.size, ay.size, az.size)):
        b = tile[k] * block[k]
        n_blocks *= (n + b - 1) // b
    n_chunks = max(1, min(n_blocks, n_chunks))
    part_s0 = np.zeros((n_chunks, n_agents))
    part_s1 = np.zeros((n_chunks, n_agents, 3))
    part_h = np.zeros(n_chunks)
    for c in numba.prange(n_chunks):
        part_h[c] = _sweep_chunk(c, n_chunks, geom, team, fields, flags, part_s0[c], part_s1[c])
    return part_s0.sum(axis=0), part_s1.sum(axis=0), part_h.sum()


@numba.njit(cache=True)
def fused_pass_serial(geom, team, fields, flags):
    """:func:`fused_pass` on the calling thread: for small grids, where waking numba's
    threads costs more than the sweep itself."""
    n_agents = team[0].shape[0]
    s0 = np.zeros(n_agents)
    s1 = np.zeros((n_agents, 3))
    h_sum = _sweep_chunk(0, 1, geom, team, fields, flags, s0, s1)
    return s0, s1, h_sum
