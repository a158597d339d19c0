"""The compiled scores of one agent's candidate moves (see ``_moves.py``).

For every cell the best of the other agents is known from one pass without the agent
(its label and value); the agent at a candidate position wins the cell where its score
beats that best, by the kernel's own rule, and its node function is then the cell's
value. The scores and values are computed with the same floating-point expressions as
``_numba_kernel._tile``, so every cell goes to the agent a whole pass would give it to.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import types

# Below _SPLIT_MIN the kernel takes exp(log f) itself instead of the product of two
# split factors (whose in-row factor may underflow there). So does score_moves, in the
# rows that reach below it: such a value is under 1e-304, but a density of 1e300, or a
# sensor that reaches no cell centre above it, makes it count.
from . import _numba_kernel
from ._numba_kernel import _SPLIT_MIN, DEPENDS, _array_type, _inner, _jit

# The kernel's module too: its constant and pipeline classes are in this code.
_DEPENDS = (_numba_kernel, *DEPENDS)

# exp of a log f below this is 0 (the smallest subnormal is about e^-744.4).
_EXP_MIN = -760.0


@_inner(nogil=True, depends=_DEPENDS)
def _row_total(t, n):
    """The sum of ``t[:n]`` (``t`` zero from ``n`` to ``n + 3``) in four running sums, in
    a fixed order: shorter chains of dependent additions than one running sum."""
    s0 = s1 = s2 = s3 = 0.0
    for q in range(0, n, 4):
        s0 += t[q]
        s1 += t[q + 1]
        s2 += t[q + 2]
        s3 += t[q + 3]
    return (s0 + s1) + (s2 + s3)


@_jit(depends=_DEPENDS, nogil=True)
def others_best(
    ax, ay, az, phi, mask, has_mask, labels_o, value_o, pos, pa, pb, i, rho, bar, kept,
    row_bar, row_base,
):  # fmt: skip
    """Per cell of the kernel's padded 3-D grid (axes ``ax, ay, az``), what agent ``i``
    at any position competes with: the density (0 outside the mask), the score agent
    ``i`` must exceed to take the cell (``bar``: -inf where no other agent reaches it)
    and ``rho`` times the value of the other agent that has it otherwise (``kept``).

    The kernel ranks agents in index order and keeps the first of equal scores, so
    agent ``i`` also takes a cell from a later agent at an equal score: there the bar
    is the next double below that agent's score, which a score exceeds exactly when it
    is at least that agent's (no double lies between them).

    ``labels_o`` and ``value_o`` are a pass of the team without agent ``i`` (which
    numbers the others without it); ``pos`` of shape (n_agents, 3) holds every agent's
    position (row ``i`` unused), ``pa, pb`` their Gaussian parameters (log k, alpha).
    Writes three flat arrays over the grid's cells in C order: rho, bar, kept; and per
    row along the contiguous axis (C order) its least bar and the sum of ``kept`` over
    it, in :func:`score_moves`' order: a candidate that takes no cell of the row adds
    exactly that.
    """
    nx, ny, nz = ax.size, ay.size, az.size
    n = pos.shape[0]
    phi1 = phi.reshape(phi.size)
    mask1 = mask.reshape(mask.size)
    labels1 = labels_o.reshape(labels_o.size)
    value1 = value_o.reshape(value_o.size)
    bs = np.empty(n)
    t = np.empty(nz + 4)
    for q in range(nz + 4):
        t[q] = 0.0
    for ix in range(nx):
        for iy in range(ny):
            for j in range(n):
                ex = ax[ix] - pos[j, 0]
                ey = ay[iy] - pos[j, 1]
                bs[j] = ex * ex + ey * ey
            lo = np.uint64((ix * ny + iy) * nz)
            least = math.inf
            for iz in range(nz):
                k = lo + np.uint64(iz)
                inside = (not has_mask) or mask1[k] != 0
                label = labels1[k]
                rho[k] = phi1[k] if inside else 0.0
                if label >= 0 and inside:
                    j = label + (label >= i)  # the other agent's index in the team
                    d = az[iz] - pos[j, 2]
                    # The kernel's own expression for agent j's score (_sweep, _tile).
                    score = pa[j] - pb[j] * (bs[j] + d * d)
                    bar[k] = np.nextafter(score, -math.inf) if i < j else score
                    kept[k] = rho[k] * value1[k]
                else:
                    bar[k] = -math.inf
                    kept[k] = 0.0
                t[iz] = kept[k]
                least = min(least, bar[k])
            row_bar[ix * ny + iy] = least
            row_base[ix * ny + iy] = _row_total(t, nz)


@_jit(depends=_DEPENDS, nogil=True)
def score_moves(ax, ay, az, rho, bar, kept, row_bar, row_base, a, b, reach, cand):
    """Sum over cells of ``rho * f_best`` with the agent of Gaussian parameters ``a, b``
    (log k, alpha) and squared range ``reach`` at each row of ``cand`` (shape
    (n_candidates, 3)), against the bar of :func:`others_best` (flat arrays, and its
    two per row). Returns float64 of shape (n_candidates,).

    A candidate whose best score on a row (at the row's cell nearest to it: the same
    expressions, and rounding is monotone) does not exceed the row's least bar, or that
    reaches none of its cells, takes none of them: the row adds its base sum, the very
    number its cells would have added.

    Row by row, every candidate in turn, so that a row of the three fields stays in the
    first-level cache for all of them. As in the kernel's row loops: unsigned offsets
    (numba's negative-index wraparound keeps a loop from vectorizing), every operand
    loaded before a selection; and four running sums, in a fixed order, instead of one
    long chain of dependent additions. A candidate's sum does not depend on the others
    in the batch.
    """
    nx, ny, nz = ax.size, ay.size, az.size
    m = cand.shape[0]
    out = np.zeros(m)
    # The in-row factor of the node function at every offset along the rows (the
    # kernel's erow), and per row the rest (its c_eb): the kernel's split value.
    dd = np.empty((m, nz))
    er = np.empty((m, nz))
    dd_lo = np.empty(m)  # per candidate, the least and the most of dd along a row
    dd_hi = np.empty(m)
    for c in range(m):
        dd_lo[c] = math.inf
        dd_hi[c] = 0.0
        for iz in range(nz):
            d = az[iz] - cand[c, 2]
            dd[c, iz] = d * d
            er[c, iz] = math.exp(-b * (d * d))
            dd_lo[c] = min(dd_lo[c], d * d)
            dd_hi[c] = max(dd_hi[c], d * d)
    t = np.empty(nz + 4)
    for q in range(nz + 4):
        t[q] = 0.0  # the padding past nz stays 0: the sums below read it
    for ix in range(nx):
        for iy in range(ny):
            lo = np.uint64((ix * ny + iy) * nz)
            for c in range(m):
                ex = ax[ix] - cand[c, 0]
                ey = ay[iy] - cand[c, 1]
                bs = ex * ex + ey * ey
                near = bs + dd_lo[c]
                if near > reach or a - b * near <= row_bar[ix * ny + iy]:
                    out[c] += row_base[ix * ny + iy]
                    continue
                eb = math.exp(a - b * bs)
                ddc = dd[c]
                erc = er[c]
                for iz in range(nz):
                    k = np.uint64(iz)
                    r2 = bs + ddc[k]
                    s = a - b * r2
                    o, w, v, e = bar[lo + k], rho[lo + k], kept[lo + k], erc[k]
                    # Out of range (where the kernel's score is -inf) the agent wins nothing.
                    win = (r2 <= reach) & (s > o)
                    mine = w * (eb * e if s >= _SPLIT_MIN else 0.0)
                    t[k] = mine if win else v
                if a - b * (bs + dd_hi[c]) < _SPLIT_MIN and a - b * (bs + dd_lo[c]) > _EXP_MIN:
                    # Some cells of the row score below _SPLIT_MIN with a value above 0:
                    # exp(log f) there, as the kernel (a scalar loop, rare rows only).
                    for iz in range(nz):
                        k = np.uint64(iz)
                        r2 = bs + ddc[k]
                        s = a - b * r2
                        if s < _SPLIT_MIN and r2 <= reach:
                            if s > bar[lo + k]:
                                t[k] = rho[lo + k] * math.exp(s)
                out[c] += _row_total(t, nz)
    return out


def _entry_types() -> list[tuple[Any, tuple[types.Type, ...]]]:
    """:func:`others_best` and :func:`score_moves` with the argument types that
    :class:`~gvsearch.core._moves.MoveScorer` calls them with (a test holds the two
    together; other types only compile them again)."""
    f8, i8, b1 = types.float64, types.int64, types.boolean
    arr = _array_type
    read1, read2, read3 = (arr(f8, n, readonly=True) for n in (1, 2, 3))
    axes = (read1, read1, read1)
    fields = (arr(f8, 1),) * 5  # rho, bar, kept; the rows' least bar and base sum
    mask, labels = arr(types.uint8, 3, readonly=True), arr(types.int32, 3, readonly=True)
    # phi, mask, has_mask, the others' pass (labels, value), pos, pa, pb, the agent
    given = (read3, mask, b1, labels, read3, read2, arr(f8, 1), arr(f8, 1), i8)
    return [
        (others_best, axes + given + fields),
        (score_moves, axes + fields + (f8, f8, f8, read2)),
    ]


def compile_apart() -> None:
    """Compile :func:`others_best` and :func:`score_moves` into numba's cache: what the
    second compiling process of a ``gvsearch compare`` does after the pass's leaves
    (``_numba_backend.load_kernel``), long before greedy, its last strategy, needs them."""
    for fn, args in _entry_types():
        fn.compile(args)
