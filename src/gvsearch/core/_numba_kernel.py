"""The compiled (numba) generalized-Voronoi pass.

One fused, tiled sweep over the grid computes, for every cell, the winning agent and
its node function value, and for every agent the sums its generalized centroid needs,
with per-chunk partial sums (no race, no (n_cells x n_agents) array: memory beyond the
outputs is O(n_agents x chunks) for the sums and, per thread, O(n_agents) times a
tile's rows and a block's length for scratch).
The numpy reference in ``_reference.py`` computes the same quantities one agent at a
time; the test suite holds the two to identical labels.

Why tiles: an agent can win a cell only where its node function is at least the best
value some agent is *guaranteed* on that cell. Over a tile of cells, each agent's node
function lies between its values at the tile's farthest and nearest points, so per tile
only the agents whose upper bound reaches the best lower bound are candidates. The
bounds use the same floating-point expressions as the per-cell values, and rounding is
monotone, so pruning never changes a label.

The unit of work is a row of a tile along the grid's contiguous axis. Each tile's
candidates are narrowed per row, by the same bounds and then by dominance: along a row
each agent's score is a quadratic in the row coordinate, and an agent that another
beats on the whole row, by a margin above rounding, is dropped (:func:`_row_dominance`).
Blocks and tiles are narrowed alike, by the agent with the best score guaranteed on
them (:func:`_candidates`).
A row with one candidate is labelled, valued, searched and summed in one loop, and so
are rows of two or three candidates of a few kinds (see :func:`_tile`); any other row
ranks its candidates in SIMD loops and then sums each candidate's cells. The exact
part (candidates, distances along the row's fixed axes) runs in :func:`_sweep`;
the row loops, the only code compiled with reassociation so that their sums vectorize,
in :func:`_tile`, whose docstring says why distances and labels stay exact.

The grid is always 3-D to the kernel, with the last axis contiguous in memory: a 2-D
grid is padded *in front* (shape ``(1, nx, ny)``, every coordinate on the new axis 0),
so that its rows are the grid's own long rows. Adding the padded axis's ``0.0`` first
to a squared distance is exact, so the results are bit-identical to the unpadded ones.

The domain's cell mask is summarized per block and per tile: a tile wholly outside is
filled with :data:`OUTSIDE` without looking at any agent, a tile wholly inside runs
exactly as without a mask, and only tiles that straddle the boundary test each cell.
"""

from __future__ import annotations

import inspect
import math
import os
import queue
import threading
from collections.abc import Callable, Iterable
from concurrent.futures import Future
from typing import Any

import numba
import numba.core.compiler
import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.core.imputils import impl_ret_borrowed
from numba.extending import intrinsic
from numba.np.arrayobj import populate_array

from .._jit import njit
from . import _sensors, _team
from ._sensors import KIND_GAUSSIAN, KIND_QUADRATIC
from ._team import OUTSIDE, UNREACHED

#: The modules whose constants the compiled code holds (njit's ``depends``).
DEPENDS = (_sensors, _team)

_NEG_INF = -math.inf
# Below this log f the value is exp(log f) itself, not the product of its two split
# factors (see _node): e^-700 is far above the smallest normal double (about e^-708),
# so both factors stay normal above it.
_SPLIT_MIN = -700.0


def _jit(**options: Any) -> Any:
    """gvsearch's ``njit`` for every compiled function of the kernels: without numba's
    SSA pass (:class:`_NoSSA`), and recompiled when a module whose constants the code
    holds changes (:data:`DEPENDS`, unless ``depends`` says otherwise)."""
    options.setdefault("pipeline_class", _NoSSA)
    options.setdefault("depends", DEPENDS)
    return njit(**options)


def _inner(**options: Any) -> Any:
    """:func:`_jit` for the functions that only compiled code calls: without the
    wrappers that let Python and C call them, each compiles in about two thirds of the
    time (1 s of a machine's first run). numba's type hints omit these two options.

    All with numpy's error model (see _axis_upper), even those that do not divide, and
    without SSA: numba compiles an overload such as ``max`` once for each set of
    compiler options that calls it, so fewer distinct sets are fewer compilations.
    """
    options.setdefault("error_model", "numpy")
    return _jit(no_cpython_wrapper=True, no_cfunc_wrapper=True, **options)


class _NoSSA(numba.core.compiler.Compiler):
    """numba's compiler without its SSA reconstruction (``enable_ssa``, the flag numba
    itself clears for the functions it inlines): every compiled function of the
    kernel's. That pass rewrites each variable of a large function block by block, and
    took a fifth of the sweep's and _tile's compilation (the sweep 5.6 -> 4.1 s, _tile
    5.3 -> 4.6 s of a machine's first run), for the same machine code: LLVM builds SSA
    form itself.

    Without it numba gives a variable one type throughout its function, so a name is
    never reused for values of another type (an unsigned index and a signed one add up
    to a float64).
    """

    def __init__(self, typingctx, targetctx, library, args, return_type, flags, locals):
        flags = flags.copy()
        flags.enable_ssa = False
        super().__init__(typingctx, targetctx, library, args, return_type, flags, locals)


class _NoAlias(_NoSSA):
    """numba's compiler with its ``noalias`` flag: every pointer argument of the
    compiled function is LLVM ``noalias``, so that the vectorized loops need no run-time
    test that their arrays do not overlap (two compares per pair of arrays, at each
    entry of each loop: 9 % of a pass, most of it on short rows).

    Only for functions that never get, as two arguments, arrays that share memory where
    either is written. numba sets the same flag for its own parallel loops where it has
    proven that.
    """

    def __init__(self, typingctx, targetctx, library, args, return_type, flags, locals):
        flags = flags.copy()
        flags.noalias = True
        super().__init__(typingctx, targetctx, library, args, return_type, flags, locals)


@intrinsic
def _prefetch(typingctx, array, index):
    """Ask the CPU to bring ``array[index]``'s cache line in (LLVM's prefetch for read,
    high locality): never faults, so an index past the end is harmless."""

    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        byte_ptr = ir.IntType(8).as_pointer()
        i32 = ir.IntType(32)
        fn = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(ir.VoidType(), [byte_ptr, i32, i32, i32]),
            "llvm.prefetch.p0",
        )  # fmt: skip
        address = builder.bitcast(builder.gep(data, [args[1]]), byte_ptr)
        builder.call(fn, [address, i32(0), i32(3), i32(1)])
        return context.get_dummy_value()

    return types.void(array, index), codegen


@intrinsic
def _flat(typingctx, array):
    """A C-contiguous array as one axis of all its cells, in C order, sharing its memory:
    ``array.reshape(array.size)`` without the size check, whose numba code (compiled,
    with its exception path, at each of _sweep's five calls) took 0.2 s of a first run.
    """
    if not (isinstance(array, types.Array) and array.layout == "C"):
        return None

    def codegen(context, builder, signature, args):
        src = context.make_array(signature.args[0])(context, builder, args[0])
        out = context.make_array(signature.return_type)(context, builder)
        populate_array(
            out, data=src.data, shape=[src.nitems], strides=[src.itemsize],
            itemsize=src.itemsize, meminfo=src.meminfo,
        )  # fmt: skip
        return impl_ret_borrowed(context, builder, signature.return_type, out._getvalue())

    return array.copy(ndim=1)(array), codegen


@intrinsic
def _pick(typingctx, cond, a, b):
    """``a if cond else b`` for two arrays of one type, both evaluated: an if-expression
    of arrays is two paths, on each of which numba counts references to the arrays."""
    if a != b:
        return None

    def codegen(context, builder, signature, args):
        out = builder.select(args[0], args[1], args[2])
        return impl_ret_borrowed(context, builder, signature.return_type, out)

    return a(cond, a, b), codegen


@intrinsic
def _bitcast(typingctx, x):
    """The bits of a float64 as an int64, or of an int64 as a float64 (no conversion)."""
    if isinstance(x, types.Float) and x.bitwidth == 64:
        to: types.Type = types.int64
    elif isinstance(x, types.Integer) and x.bitwidth == 64:
        to = types.float64
    else:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], context.get_value_type(to))

    return to(x), codegen


@intrinsic
def _take(typingctx, counter):
    """``counter[0]``, which it then increments, atomically: threads that share the
    counter each take a number no other takes."""
    if not (isinstance(counter, types.Array) and counter.dtype == types.int64):
        return None

    def codegen(context, builder, signature, args):
        data = context.make_array(signature.args[0])(context, builder, args[0]).data
        return builder.atomic_rmw("add", data, ir.IntType(64)(1), "monotonic")

    return types.int64(counter), codegen


_INV_LN2 = 1.4426950408889634
# ln 2 in two parts (fdlibm's): the first with 21 trailing zero bits, so that n times it
# is exact for every n here.
_LN2_HI = 6.93147180369123816490e-01
_LN2_LO = 1.90821492927058770002e-10
_TWO52 = 4503599627370496.0
_C13, _C12, _C11, _C10, _C9, _C8, _C7, _C6, _C5, _C4, _C3, _C2 = (
    1.0 / math.factorial(k) for k in range(13, 1, -1)
)


# With a wrapper, for the tests to call it from Python.
@_jit(error_model="numpy")
def _exp(x):
    """``exp(x)`` for ``-708 <= x <= 709`` within about one ulp, in plain arithmetic that
    vectorizes (``math.exp`` is a scalar call): ``2^n e^r`` with ``n`` the nearest
    integer to ``x / ln 2`` and the Taylor polynomial of ``e^r`` to degree 13, whose
    remainder for ``|r| <= ln 2 / 2`` is below 1e-17 relative, as ``1 + (r + r^2
    q(r))``. For the split factors of the node function only (see _node), where a value
    is not ranked: both lie in ``[e^-700, 1]`` there, and values are compared to the
    reference's within rounding.

    ``2^n`` is built from its bits: ``n + 1023 + 2^52`` holds ``n + 1023`` in its low
    bits, which the shift moves into the exponent field: AVX2 converts no doubles to
    64-bit integers, so ``int(n)`` would not vectorize, nor would ``math.floor``, which
    returns one (``np.floor`` keeps a double: 2.1 against 3.8 ns an exp).
    """
    n = np.floor(x * _INV_LN2 + 0.5)
    r = (x - n * _LN2_HI) - n * _LN2_LO
    q = _C13 * r + _C12
    q = q * r + _C11
    q = q * r + _C10
    q = q * r + _C9
    q = q * r + _C8
    q = q * r + _C7
    q = q * r + _C6
    q = q * r + _C5
    q = q * r + _C4
    q = q * r + _C3
    q = q * r + _C2
    # 1 + (r + r^2 q), not Horner's last two steps, which round in ulps of 1 where e^r is
    # below 1 (up to 1.16 ulp then; this way 0.975 at most in 8 million points).
    p = 1.0 + (r + (r * r) * q)
    return p * _bitcast(_bitcast((n + 1023.0) + _TWO52) << 52)


@_inner()
def _in_row(out, at, az, z0, n, pz, b):
    """A Gaussian agent's in-row split factors (see _node) for ``n`` cells from ``z0``
    along the rows: ``out[at + i] = exp(-b d^2)``, ``d`` the cell's offset from the
    agent's ``pz``. A leaf, so that its loop compiles in the second process (_link)."""
    for i in range(n):
        k = np.uint64(i)  # unsigned, so that it vectorizes
        d = az[np.uint64(z0) + k] - pz
        out[np.uint64(at) + k] = _exp(-b * (d * d))


@_inner()
def _exps(values, n):
    """``values[:n] = exp(values[:n])`` in a loop that vectorizes (a leaf: see _in_row)."""
    for i in range(n):
        k = np.uint64(i)
        values[k] = _exp(values[k])


# Rows ahead that _tile prefetches, and the cells per 64-byte cache line it steps by
# (8 doubles; the int32 labels at the same stride, so each of their lines twice).
_AHEAD = 4
_LINE = 8


# The relative size of the margin by which _row_dominance asks one score to stay below
# another: far above the rounding of a few operations (about 1e-15), far below any
# difference that decides a label.
_DOMINANCE_MARGIN = 1e-12
# ... and an absolute floor under it: where the scores are subnormal (quadratic sensors
# on a grid of 1e-160 cells) rounding is absolute, up to 2^-1075 an operation, and the
# relative margin underflows to zero.
_DOMINANCE_FLOOR = 1e-300
# Tiles with more candidates than this keep their rows' candidates without testing
# their pairs (_row_dominance), whose cost grows with the square of their number:
# 2000 agents on a ring, a 64² grid, took 183 ms with every tile's pairs, 8 ms with
# those of tiles up to 16 candidates (7.8 ms before rows were narrowed this way). 12
# is a little faster than 16 for 1000 agents on 1024² cells, 8 5 % slower.
_ROW_PAIRS_MAX = 12


# numpy's error model (_inner's) matters here and in _candidates: a division that
# cannot raise leaves numba no error path on which to release _candidates' array
# arguments, so that it counts no references to them (it did, atomically, every call).
@_inner()
def _axis_upper(bj, cj, bk, ck, lo, hi):
    """An upper bound of ``g(t) = bk (t - ck)^2 - bj (t - cj)^2`` over ``[lo, hi]``, and
    the magnitude of the terms it involves.

    Where ``g`` is convex (``bk >= bj``) its maximum is at an end; where it is concave,
    the tangent at the (clamped) vertex bounds it from above, which stays an upper bound
    however inexact the vertex is.
    """
    fj = max(abs(lo - cj), abs(hi - cj))
    fk = max(abs(lo - ck), abs(hi - ck))
    size = bj * fj * fj + bk * fk * fk
    # Squares written d * d, not d ** 2: numba's d ** 2 is 1.0 * (d * d), the same
    # number, from an integer power loop it compiles once more for each caller's flags.
    if bk >= bj:
        dk = lo - ck
        dj = lo - cj
        g_lo = bk * (dk * dk) - bj * (dj * dj)
        dk = hi - ck
        dj = hi - cj
        g_hi = bk * (dk * dk) - bj * (dj * dj)
        return max(g_lo, g_hi), size
    m = max((bj * cj - bk * ck) / (bj - bk), lo)
    m = hi if hi < m else m  # min(m, hi) as numba computes it, one compilation less
    dk = m - ck
    dj = m - cj
    slope = 2.0 * (bk * dk - bj * dj)
    g_m = bk * (dk * dk) - bj * (dj * dj)
    return g_m + max(slope * (lo - m), slope * (hi - m)), size + abs(slope) * (hi - lo)


@_inner()
def _beaten(upper, size):
    # The margin is relative to the magnitude of every term involved, so that the
    # rounding of these expressions and of the kernel's own scores cannot turn the
    # strict comparison around: a dominated agent loses every cell to the other.
    return upper < -(_DOMINANCE_MARGIN * size + _DOMINANCE_FLOOR)


# The quantities of each agent that _candidates reads, one row of a form each: its
# position, its score as a - b r^2 (a = 0, b = 1 for a quadratic sensor), its squared
# range and whether it scores exp(a - b r^2) instead (a Gaussian sensor in a team that
# is not ranked in log space).
_FORM = 7


@_inner()
def _form(ids, n, pos, kind, pa, pb, r2max, log_space, form):
    """Write into ``form[:, m]`` the quantities of agent ``ids[m]`` (see _FORM), for
    ``m < n``: for :func:`_candidates`, whose loops then read contiguous arrays."""
    for m in range(n):
        j = ids[m]
        quadratic = kind[j] == KIND_QUADRATIC
        form[0, m] = pos[j, 0]
        form[1, m] = pos[j, 1]
        form[2, m] = pos[j, 2]
        form[3, m] = 0.0 if quadratic else pa[j]
        form[4, m] = 1.0 if quadratic else pb[j]
        form[5, m] = r2max[j]
        form[6, m] = 0.0 if quadratic or log_space else 1.0


@_inner()
def _linear(score):
    # A bound of a score a - b r^2 as f = exp(a - b r^2), for a team ranked by f itself;
    # -inf (out of range) stays -inf.
    return math.exp(score) if score != _NEG_INF else _NEG_INF


# Not inlined: it runs once per tile, not per cell, and inlining its two call sites
# costs a quarter of the first-run compile time for no measurable speed. noalias: it
# writes out_idx, ub and lb only, which no caller passes as ids or form.
@_inner(pipeline_class=_NoAlias)
def _candidates(n_src, ids, form, box, linear, narrow, out_idx, ub, lb):
    """Agents of ``ids[:n_src]`` that can win some cell of ``box``.

    ``form[:, m]`` holds agent ``ids[m]``'s quantities (:func:`_form`), ``box`` the
    cell-centre extent (x0, x1, y0, y1, z0, z1). An agent is kept when its node function
    at the box's nearest point reaches the best value some agent is guaranteed at the
    box's farthest point. With ``narrow`` (scores of the form ``a - b r^2``: see _sweep)
    it must also escape dominance: the agent of that best guaranteed value, which
    reaches the whole box, must not beat it on the whole box by a margin (see
    _row_dominance). ``linear``: some agents score ``exp(a - b r^2)`` (``form[6]``).
    Returns the count; ``out_idx`` receives the survivors' ids in index order. ``ub``
    and ``lb`` are scratch space, at least ``n_src`` long.

    The bounds of all agents come first, in a loop that vectorizes (the blocks' call
    scans the whole team), then the best guaranteed value and the survivors.
    """
    for m in range(n_src):
        k = np.uint64(m)  # unsigned: numba's negative-index wraparound does not vectorize
        px, py, pz = form[0, k], form[1, k], form[2, k]
        # The distance to the box along each axis; max(max(a, 0.0), b), numba's
        # max(a, 0.0, b), with the two-argument max only: each signature of max is
        # one more compilation.
        dx = max(max(box[0] - px, 0.0), px - box[1])
        dy = max(max(box[2] - py, 0.0), py - box[3])
        dz = max(max(box[4] - pz, 0.0), pz - box[5])
        dmin2 = dx * dx + dy * dy + dz * dz
        ex = max(abs(px - box[0]), abs(box[1] - px))
        ey = max(abs(py - box[2]), abs(box[3] - py))
        ez = max(abs(pz - box[4]), abs(box[5] - pz))
        dmax2 = ex * ex + ey * ey + ez * ez
        # A quadratic sensor's score -r^2 as 0 - 1 r^2: the same number, up to the sign
        # of a zero, which no comparison sees.
        a, b, r2 = form[3, k], form[4, k], form[5, k]
        ub[k] = a - b * dmin2 if dmin2 <= r2 else _NEG_INF
        lb[k] = a - b * dmax2 if dmax2 <= r2 else _NEG_INF
    if linear:
        for m in range(n_src):
            if form[6, m] != 0.0:
                ub[m] = _linear(ub[m])
                lb[m] = _linear(lb[m])
    best_lb = _NEG_INF
    ref = -1
    for m in range(n_src):
        if lb[m] > best_lb:
            best_lb = lb[m]
            ref = m
    narrow &= ref >= 0
    # Read unconditionally (a branch here brought back numba's reference counts), the
    # first agent where none reaches the whole box: a pass has one agent at least
    # (check_positions).
    ref = max(ref, 0)
    # The agent with the best guaranteed score, as the dominance tests write scores.
    ak, bk = form[3, ref], form[4, ref]
    n = 0
    for m in range(n_src):
        u = ub[m]
        if not (u != _NEG_INF and u >= best_lb):
            continue
        if narrow and m != ref:
            # Its score's excess over the reference's, axis by axis (_axis_upper).
            aj, bj = form[3, m], form[4, m]
            gx, sx = _axis_upper(bj, form[0, m], bk, form[0, ref], box[0], box[1])
            gy, sy = _axis_upper(bj, form[1, m], bk, form[1, ref], box[2], box[3])
            gz, sz = _axis_upper(bj, form[2, m], bk, form[2, ref], box[4], box[5])
            if _beaten((aj - ak) + (gx + gy + gz), abs(aj) + abs(ak) + (sx + sy + sz)):
                continue
        out_idx[n] = ids[m]
        n += 1
    return n


@_inner()
def _row_bounds(ids, n, n_rows, qx, qy, zn2, zf2, form, linear, upper, lower, best):
    """:func:`_candidates`' bounds for each row of a tile, all rows at once: row ``t``
    has the fixed coordinates ``qx[t], qy[t]``; candidate ``m`` (agent ``ids[m]``, its
    quantities in ``form[:, ids[m]]``) is ``zn2[m]`` and ``zf2[m]`` away from the rows'
    nearest and farthest cell along them, the same for every row.

    Writes candidate m's score at row t's nearest cell into ``upper[m, t]`` (``-inf``
    out of range) and the best score guaranteed on row t into ``best[t]``; a candidate
    can win a cell of row t only where ``upper[m, t] >= best[t]``. ``lower`` is scratch
    space. The same bounds from the same floating-point expressions as
    :func:`_candidates` with a box of one row (``dx * dx + dy * dy + dz * dz``, the
    fixed axes first), in loops over the rows that vectorize, where one row at a time
    took a loop over a few candidates per row (a tenth of a pass of 1000 agents).
    """
    for t in range(n_rows):
        best[t] = _NEG_INF
    for m in range(n):
        j = ids[m]
        px, py, a, b, r2 = form[0, j], form[1, j], form[3, j], form[4, j], form[5, j]
        zn, zf = zn2[m], zf2[m]
        for t in range(n_rows):
            k = np.uint64(t)  # unsigned: numba's negative-index wraparound does not vectorize
            ex = qx[k] - px
            ey = qy[k] - py
            fixed = ex * ex + ey * ey
            dmin2 = fixed + zn
            dmax2 = fixed + zf
            # A quadratic sensor's score -r^2 as 0 - 1 r^2 (see _candidates).
            upper[m, k] = a - b * dmin2 if dmin2 <= r2 else _NEG_INF
            lower[k] = a - b * dmax2 if dmax2 <= r2 else _NEG_INF
        if linear and form[6, j] != 0.0:
            # Indexed, not through a view upper[m]: a view counts a reference, and made
            # numba count one to every array argument at each call (once per tile).
            for t in range(n_rows):
                upper[m, t] = _linear(upper[m, t])
                lower[t] = _linear(lower[t])
        for t in range(n_rows):
            k = np.uint64(t)
            best[k] = max(best[k], lower[k])


@_inner(pipeline_class=_NoAlias)
def _row_dominance(ids, n, n_rows, qx, qy, lo, hi, form, upper, fixed):
    """Drop candidate ``m`` from row ``t`` of a tile (``upper[m, t] = -inf``, which the
    row's bound test then rejects) where another candidate ``o`` reaches the whole row
    and beats it there by a margin: ``m`` then wins none of the row's cells.

    On a row ``r_m`` away from agent m along the fixed axes, its score at ``z`` is
    ``s_m(z) = a_m - b_m (r_m + (z - c_m)^2)`` (``a = 0, b = 1`` for a quadratic
    sensor), so ``s_m - s_o`` is the constant ``(a_m - b_m r_m) - (a_o - b_o r_o)``
    plus a quadratic in z, bounded on ``[lo, hi]`` by :func:`_axis_upper`, and m is
    dropped where that bound stays below zero by :func:`_beaten`'s margin. Every pair
    of candidates, all rows of the tile at once: the rows share the pair's in-row
    bound and differ only in the constant, so each pair is one loop over the rows,
    which vectorizes. The rows run from ``lo`` to ``hi`` along the contiguous axis;
    ``ids``, ``qx``, ``qy`` and ``form`` as in :func:`_row_bounds`; ``fixed`` is
    scratch space of shape ``(n, 3, n_rows)`` or larger.
    """
    for m in range(n):
        j = ids[m]
        px, py, a, b, reach = form[0, j], form[1, j], form[3, j], form[4, j], form[5, j]
        far = max(abs(lo - form[2, j]), abs(hi - form[2, j]))
        far2 = far * far
        for t in range(n_rows):
            k = np.uint64(t)  # unsigned: numba's negative-index wraparound does not vectorize
            ex = qx[k] - px
            ey = qy[k] - py
            r = ex * ex + ey * ey
            # The agent's constant and the magnitude of the terms it involves, which
            # the margin is relative to.
            own = a - b * r
            fixed[m, 0, k] = own
            fixed[m, 1, k] = abs(a) + b * r
            # As the one that beats: -inf where it does not reach the whole row, which
            # makes every test against it fail (the bound becomes +inf).
            fixed[m, 2, k] = own if r + far2 <= reach else _NEG_INF
    for m in range(n):
        j = ids[m]
        bj, cj = form[4, j], form[2, j]
        for o in range(n):
            if o == m:
                continue
            i = ids[o]
            g, g_size = _axis_upper(bj, cj, form[4, i], form[2, i], lo, hi)
            for t in range(n_rows):
                k = np.uint64(t)
                bound = g + (fixed[m, 0, k] - fixed[o, 2, k])
                beaten = _beaten(bound, g_size + fixed[m, 1, k] + fixed[o, 1, k])
                # A sum, not a selection: LLVM turns the store of a selection between
                # -inf and the value it loaded into a masked store, slow on Zen. A score
                # plus 0.0 is the same number (up to the sign of a zero).
                upper[m, k] = upper[m, k] + (_NEG_INF if beaten else 0.0)


# Both loop along the grid's rows over one axis of all cells (_flat), with unsigned
# indices: indexed in 3-D, with numba's negative-index wraparound, the loops did not
# vectorize, and the two took a quarter of a masked pass (1000 agents, 1024² cells).
@_inner()
def _count_inside(mask, x0, x1, y0, y1, z0, z1):
    """Number of cells of the box ``[x0, x1) x [y0, y1) x [z0, z1)`` inside the mask:
    those of a byte other than 0, as numpy reads a bool array (one made by viewing
    other bytes, a 0/255 image say, holds others than 1)."""
    cells = _flat(mask)
    ny, nz = mask.shape[1], mask.shape[2]
    n = 0
    for ix in range(x0, x1):
        for iy in range(y0, y1):
            row = np.uint64((ix * ny + iy) * nz + z0)
            for k in range(z1 - z0):
                n += cells[row + np.uint64(k)] != 0
    return n


@_inner()
def _fill(fields, do_search, label, x0, x1, y0, y1, z0, z1):
    """Give a box of cells one of the negative labels (their density passes through)."""
    # Indexed, not unpacked: see _sweep.
    labels = _flat(fields[1])
    value = _flat(fields[2])
    ny, nz = fields[1].shape[1], fields[1].shape[2]
    phi = _flat(fields[0])
    phi_out = _flat(fields[3])  # a stand-in of a single cell, unless searching
    own = np.int32(label)
    for ix in range(x0, x1):
        for iy in range(y0, y1):
            row = np.uint64((ix * ny + iy) * nz + z0)
            for k in range(z1 - z0):
                labels[row + np.uint64(k)] = own
                value[row + np.uint64(k)] = 0.0
            if do_search:
                for k in range(z1 - z0):
                    phi_out[row + np.uint64(k)] = phi[row + np.uint64(k)]


# How a candidate's node function is evaluated on a tile (see _node).
_QUADRATIC = 0  # f = -r^2, ranked as is
_SPLIT = 1  # Gaussian in log space: ranked by log f, f = exp(row offset) * exp(in-row offset)
_LOG = 2  # Gaussian in log space where f may be subnormal: ranked by log f, f = exp(log f)
_LINEAR = 3  # Gaussian in a team that cannot rank in log space: ranked by f = exp(log f)


@_inner()
def _tile_mode(kind, log_space, a, b, px, py, pz, box):
    """How a candidate's node function is evaluated on a tile (see _node)."""
    if kind == KIND_QUADRATIC:
        return _QUADRATIC
    if not log_space:
        return _LINEAR
    # The smallest log f on the tile, at its farthest corner from the agent.
    ex = max(abs(px - box[0]), abs(box[1] - px))
    ey = max(abs(py - box[2]), abs(box[3] - py))
    ez = max(abs(pz - box[4]), abs(box[5] - pz))
    return _SPLIT if a - b * (ex * ex + ey * ey + ez * ez) >= _SPLIT_MIN else _LOG


@_inner()
def _node(mode, a, b, r2, eb, er, fe):
    """(score, f) of one candidate at one cell.

    The value of a quadratic sensor is ``-r^2``; of a Gaussian one in log space
    ``eb * er``, the node function split into the row's fixed offset ``exp(a - b *
    base)`` and the in-row offset ``exp(-b * d^2)``: one exp per candidate and row
    instead of one per cell. Both factors are normal numbers wherever the score is at
    least ``_SPLIT_MIN``, which :func:`_tile_mode` checks; elsewhere (and without log
    space) ``fe``, ``exp(a - b * r^2)`` computed beforehand, is the value. Every
    operand is computed and the mode, the same for the whole row, only selects: the
    row loops then compile to SIMD code with no call inside.
    """
    quadratic = mode == _QUADRATIC
    sc = -r2 if quadratic else (fe if mode == _LINEAR else a - b * r2)
    f = -r2 if quadratic else (eb * er if mode == _SPLIT else fe)
    return sc, f


# The scalar helpers of the row loops (_node, _cell, _searched, _ranked, _best3, _add3,
# _label) and of the bounds (_exp, _beaten) are plain calls, which LLVM inlines: inlined
# by numba (inline="always"), each call site was typed and lowered anew, which made
# _tile's compilation 4.4 s instead of 3.5 s of a machine's first run, for the same code.
@_inner()
def _cell(z, cz, base, r2max):
    """A cell of a row at ``z``: its offset from the agent along the row, its squared
    distance (``base``, the row's along the fixed axes, first: see _tile) and whether
    the agent's range reaches it."""
    d = z - cz
    r2 = base + d * d
    return d, r2, r2 <= r2max


@_inner()
def _searched(rho, f, do_search):
    """The search update of one cell (eq. ``phiupdate_het``): what the search removes,
    ``rho f``, the density after it, and the density the centroid sums weigh (the new
    one when searching)."""
    removed = rho * f
    after = rho - removed
    return removed, after, after if do_search else rho


@_inner()
def _ranked(m, sc, f, b0, s_prev, f_prev):
    """One cell's ranking after candidate ``m`` (score ``sc``, value ``f``): the better of
    it and the ranking so far (``b0, s_prev, f_prev``; nothing for m = 0). Only a
    strictly better score replaces the best, so that ties go to the lowest index."""
    b0 = _NEG_INF if m == 0 else b0
    s_prev = -1 if m == 0 else s_prev
    f_prev = 0.0 if m == 0 else f_prev
    better = sc > b0
    return (sc if better else b0), (m if better else s_prev), (f if better else f_prev)


@_inner()
def _best3(sc0, sc1, sc2, reached0):
    """Which of three candidates owns a cell, by their scores there (``-inf`` where out
    of range): whether the second beats the first and the third both (it owns the cell
    then), and whether the first and the second own it. Only a strictly better score
    replaces the best, so ties go to the lowest index."""
    one = sc1 > sc0  # so where the first is not reached and it is
    two = sc2 > (sc1 if one else sc0)
    return one, two, reached0 & ~one & ~two, one & ~two


@_inner()
def _add3(v0, v1, v2, d0, d1, d2, t0, t1, t2, u0, u1, u2):
    """Three candidates' weights and first moments along the row after a cell of
    weights ``v0, v1, v2`` (zero but for its owner's) and offsets ``d0, d1, d2``."""
    return t0 + v0, t1 + v1, t2 + v2, u0 + v0 * d0, u1 + v1 * d1, u2 + v2 * d2


@_inner()
def _label(agent, own, inside):
    # agent if own, else UNREACHED inside the mask and OUTSIDE outside it: selections of
    # int32, the labels' own width (64-bit arithmetic narrowed to 32 bits took twice the
    # vector operations), and a store that happens whatever they select (a selected
    # store compiled to masked stores, slow on Zen).
    other = np.int32(UNREACHED) if inside else np.int32(OUTSIDE)
    return np.int32(agent) if own else other


# noalias (_NoAlias): _sweep hands _tile distinct arrays, the stand-ins and sinks its own;
# the adapter never passes the density as the new density (Workspace.phi_out), and reads
# a copy of a density or mask that shares memory with what the pass writes.
@_inner(fastmath={"reassoc"}, pipeline_class=_NoAlias)
def _tile(n_seg, seg_lo, seg_z0, seg_n, seg_first, count, checked, qx, qy, az, bz0,
          c_agent, c_mode, c_base, c_eb, pos, kind, pa, pb, r2max, erow, phi, labels, value,
          phi_out, mask, want_moments, do_search, has_mask, best, slot, fval, w, fe, s0, s1,
          by_agent):  # fmt: skip
    """Label the rows of one block from their candidates; adds each candidate's
    centroid sums into ``s0`` and ``s1`` and its sum of ``phi * f`` into ``by_agent``,
    and returns the block's sum of ``phi * f_best``.

    Row ``r < n_seg`` starts at ``seg_lo[r]`` in the flat grid arrays and holds
    ``seg_n[r]`` cells along the contiguous axis from ``seg_z0[r]``; its fixed
    coordinates are ``qx[r]`` and ``qy[r]``; ``checked[r]`` says whether its cells are
    tested against the mask (some tile it spans straddles the mask's edge: the cells of
    the others are all inside). Its ``count[r]`` candidates are entries
    ``seg_first[r]`` on of the candidate arrays: agent, mode (see _node), squared
    distance along the fixed axes and split factor. ``erow[j, iz - bz0]`` is agent
    ``j``'s in-row split factor. The team's arrays follow, the flat grid arrays (phi,
    labels, value, phi_out, mask), the flags, the two rankings (best, slot, fval), the
    weights ``w``, the exact values ``fe`` and the sums. One call per block, not per
    tile: numba updates the reference count of each array argument, atomically.

    Compiled with reassociation (fastmath={"reassoc"}): that lets the compiler
    vectorize the floating-point sums, and changes them only by rounding. Distances stay
    exact: ``base`` comes from _sweep, compiled without it, through memory, so
    ``base + d * d`` has no chain of additions to reorder, and scores and values
    involve no sums. So labels are exactly those of the numpy reference.

    Why the code looks the way it does (each was measured on this project's AMD Zen
    machine): the row loops are written out here, not in helpers that take arrays
    (numba updates reference counts, atomically, for arrays passed into an inlined
    helper or unpacked from a tuple, which cost more than a row of cells); indices
    are unsigned (numba's negative-index wraparound keeps loops from vectorizing);
    every operand is loaded before a selection (the compiler otherwise emits masked
    loads and stores, slow on Zen); the ranking reads one of its two buffers and
    writes the other for the same reason.
    """
    removed = 0.0
    zero = np.uint64(0)
    for r in range(n_seg):
        lo = np.uint64(seg_lo[r])
        uz0 = np.uint64(seg_z0[r])
        ez = np.uint64(seg_z0[r] - bz0)
        n = seg_n[r]
        first = seg_first[r]
        # Rows of tiles wholly inside the mask take the paths of a grid without one.
        masked = has_mask and checked[r] != 0
        # A row without a density, a search or a mask reads and writes the stand-ins
        # of _sweep (offset 0), so that the loops never branch on them.
        po = lo if want_moments else zero
        oo = lo if do_search else zero
        mo = lo if has_mask else zero
        if r + _AHEAD < n_seg:
            # The rows of a tile lie a grid row apart, a few cache lines each: too short
            # for the hardware prefetcher, so fetch the arrays of a row further on now.
            ahead = np.uint64(seg_lo[r + _AHEAD])
            for line in range(0, seg_n[r + _AHEAD], _LINE):
                u = ahead + np.uint64(line)
                _prefetch(phi, u if want_moments else zero)
                _prefetch(value, u)
                _prefetch(labels, u)
                _prefetch(phi_out, u if do_search else zero)
        nr = count[r]
        if (
            nr == 3
            and not masked
            and not do_search
            and c_mode[first] == c_mode[first + 1]
            and c_mode[first] == c_mode[first + 2]
            and (c_mode[first] == _QUADRATIC or c_mode[first] == _SPLIT)
        ):
            # Three candidates in one mode, all quadratic or all Gaussian in log space,
            # no search and no cells to test against the mask (a third of the rows of a
            # Lloyd step of 1000 centres, a quarter of 1000 Gaussian agents'): as
            # the two below, in one loop, where the general path makes seven passes over
            # the row. Only a strictly better score replaces the best, so ties go to
            # the lowest index. A loop for each mode: the Gaussian split factors
            # selected into one loop made the Lloyd step 4-5 % slower.
            split = c_mode[first] == _SPLIT
            j0, j1, j2 = c_agent[first], c_agent[first + 1], c_agent[first + 2]
            cz0, bs0, rm0 = pos[j0, 2], c_base[first], r2max[j0]
            cz1, bs1, rm1 = pos[j1, 2], c_base[first + 1], r2max[j1]
            cz2, bs2, rm2 = pos[j2, 2], c_base[first + 2], r2max[j2]
            t0 = t1 = t2 = u0 = u1 = u2 = h0 = h1 = h2 = 0.0  # weights, moments, shares
            if split:
                e0, e1, e2 = c_eb[first], c_eb[first + 1], c_eb[first + 2]
                am0, bm0, am1, bm1, am2, bm2 = pa[j0], pb[j0], pa[j1], pb[j1], pa[j2], pb[j2]
                for i in range(n):
                    k = np.uint64(i)
                    z = az[uz0 + k]
                    d0, r20, reached0 = _cell(z, cz0, bs0, rm0)
                    d1, r21, reached1 = _cell(z, cz1, bs1, rm1)
                    d2, r22, reached2 = _cell(z, cz2, bs2, rm2)
                    sc0 = am0 - bm0 * r20 if reached0 else _NEG_INF
                    sc1 = am1 - bm1 * r21 if reached1 else _NEG_INF
                    sc2 = am2 - bm2 * r22 if reached2 else _NEG_INF
                    one, two, own0, own1 = _best3(sc0, sc1, sc2, reached0)
                    f0 = e0 * erow[j0, ez + k]
                    f1 = e1 * erow[j1, ez + k]
                    f2 = e2 * erow[j2, ez + k]
                    f = f2 if two else (f1 if own1 else (f0 if own0 else 0.0))
                    labels[lo + k] = _label(
                        j2 if two else (j1 if one else j0), own0 | one | two, True
                    )
                    value[lo + k] = f
                    # Without a search a cell's weight rho * f is also what a search
                    # would remove: the shares are the weights' sums, six sums, not nine
                    # (with nine, spilled, the loop took almost twice as long to compile).
                    v = phi[po + k] * f
                    t0, t1, t2, u0, u1, u2 = _add3(
                        v if own0 else 0.0, v if own1 else 0.0, v if two else 0.0,
                        d0, d1, d2, t0, t1, t2, u0, u1, u2,
                    )  # fmt: skip
                h0, h1, h2 = t0, t1, t2
            else:
                for i in range(n):
                    k = np.uint64(i)
                    z = az[uz0 + k]
                    d0, r20, reached0 = _cell(z, cz0, bs0, rm0)
                    d1, r21, reached1 = _cell(z, cz1, bs1, rm1)
                    d2, r22, reached2 = _cell(z, cz2, bs2, rm2)
                    sc0 = -r20 if reached0 else _NEG_INF
                    sc1 = -r21 if reached1 else _NEG_INF
                    sc2 = -r22 if reached2 else _NEG_INF
                    one, two, own0, own1 = _best3(sc0, sc1, sc2, reached0)
                    f = sc2 if two else (sc1 if own1 else (sc0 if own0 else 0.0))
                    labels[lo + k] = _label(
                        j2 if two else (j1 if one else j0), own0 | one | two, True
                    )
                    value[lo + k] = f
                    rho = phi[po + k]
                    rem = rho * f
                    t0, t1, t2, u0, u1, u2 = _add3(
                        rho if own0 else 0.0, rho if own1 else 0.0, rho if two else 0.0,
                        d0, d1, d2, t0, t1, t2, u0, u1, u2,
                    )  # fmt: skip
                    h0 += rem if own0 else 0.0
                    h1 += rem if own1 else 0.0
                    h2 += rem if two else 0.0
            removed += h0 + h1 + h2
            if want_moments:
                for q in range(3):
                    # Selected before the sums: a selection inside `a[i] += ...` made
                    # numba count a reference to the array, atomically, at every row.
                    j = j0 if q == 0 else (j1 if q == 1 else j2)
                    a0 = t0 if q == 0 else (t1 if q == 1 else t2)
                    a1 = u0 if q == 0 else (u1 if q == 1 else u2)
                    share = h0 if q == 0 else (h1 if q == 1 else h2)
                    g = pb[j] if split else 1.0
                    by_agent[j] += share
                    s0[j] += g * a0
                    s1[j, 0] += g * a0 * (qx[r] - pos[j, 0])
                    s1[j, 1] += g * a0 * (qy[r] - pos[j, 1])
                    s1[j, 2] += g * a1
            continue
        if (
            nr == 2
            and not masked
            and c_mode[first] == c_mode[first + 1]
            and (c_mode[first] == _SPLIT or (c_mode[first] == _QUADRATIC and not do_search))
        ):
            # Two candidates in one mode, both Gaussian in log space or both quadratic
            # without search, no cells to test against the mask: ranked, labelled,
            # valued, searched and summed in one loop, where the general path below
            # makes five passes over the row (two rankings, the labels, two sums). The
            # same scores and values as _node, and _ranked's tie rule: the second
            # candidate (the higher index) wins only where its score is strictly better.
            split = c_mode[first] == _SPLIT
            j0 = c_agent[first]
            j1 = c_agent[first + 1]
            cz0, bs0, e0, rm0 = pos[j0, 2], c_base[first], c_eb[first], r2max[j0]
            cz1, bs1, e1, rm1 = pos[j1, 2], c_base[first + 1], c_eb[first + 1], r2max[j1]
            # A quadratic sensor's score -r^2: a = 0, b = 1, as the dominance tests write it.
            am0 = pa[j0] if split else 0.0
            bm0 = pb[j0] if split else 1.0
            am1 = pa[j1] if split else 0.0
            bm1 = pb[j1] if split else 1.0
            t0 = t1 = u0 = u1 = h0 = h1 = 0.0  # weights, first moments, shares
            for i in range(n):
                k = np.uint64(i)
                z = az[uz0 + k]
                d0, r20, reached0 = _cell(z, cz0, bs0, rm0)
                d1, r21, reached1 = _cell(z, cz1, bs1, rm1)
                sc0 = am0 - bm0 * r20 if reached0 else _NEG_INF
                sc1 = am1 - bm1 * r21 if reached1 else _NEG_INF
                second = sc1 > sc0  # so where the first is not reached and it is
                own0 = reached0 & ~second
                f0 = e0 * erow[j0, ez + k] if split else -r20
                f1 = e1 * erow[j1, ez + k] if split else -r21
                f = f1 if second else (f0 if own0 else 0.0)
                labels[lo + k] = _label(j1 if second else j0, own0 | second, True)
                value[lo + k] = f
                rem, phi_out[oo + k], rho = _searched(phi[po + k], f, do_search)
                v = rho * f if split else rho
                v0 = v if own0 else 0.0
                v1 = v if second else 0.0
                t0 += v0
                t1 += v1
                u0 += v0 * d0
                u1 += v1 * d1
                h0 += rem if own0 else 0.0
                h1 += rem if second else 0.0
            removed += h0 + h1
            if want_moments:
                for q in range(2):
                    j = j1 if q else j0  # selected before the sums: see above
                    a0 = t1 if q else t0
                    a1 = u1 if q else u0
                    share = h1 if q else h0
                    by_agent[j] += share
                    g = pb[j] if kind[j] == KIND_GAUSSIAN else 1.0
                    s0[j] += g * a0
                    s1[j, 0] += g * a0 * (qx[r] - pos[j, 0])
                    s1[j, 1] += g * a0 * (qy[r] - pos[j, 1])
                    s1[j, 2] += g * a1
            continue
        for m in range(max(nr, 1)):
            j = c_agent[first + m]
            md = c_mode[first + m]
            am, bm, cz, bs, e = pa[j], pb[j], pos[j, 2], c_base[first + m], c_eb[first + m]
            # A row without candidates (in a masked tile) takes the one-candidate path
            # with an agent that reaches nowhere.
            rm = r2max[j] if nr > 0 else -1.0
            if md == _LOG or md == _LINEAR:
                for i in range(n):
                    d = az[uz0 + np.uint64(i)] - cz
                    fe[i] = math.exp(am - bm * (bs + d * d))
            if nr <= 1:
                # One candidate: label, value, search update and sums in one loop.
                a0 = 0.0
                a1 = 0.0
                row_removed = 0.0
                if md == _QUADRATIC and not do_search and not masked:
                    # Standard Voronoi, the loop below without what it selects away:
                    # the split factors' and stand-ins' loads and stores, which a CPU
                    # with the grid in its cache pays for (32 Quadratic agents on Zen 3,
                    # one thread: 3.5 -> 3.1 ms).
                    for i in range(n):
                        k = np.uint64(i)
                        d, r2, own = _cell(az[uz0 + k], cz, bs, rm)
                        labels[lo + k] = _label(j, own, True)
                        f = -r2 if own else 0.0
                        value[lo + k] = f
                        rho = phi[po + k]
                        row_removed += rho * f
                        v = rho if own else 0.0
                        a0 += v
                        a1 += v * d
                elif md == _SPLIT and not masked:
                    # A Gaussian sensor in log space: the same without the exact values'
                    # loads and the quadratic case (the 100² search pass 72 -> 67 us).
                    for i in range(n):
                        k = np.uint64(i)
                        d, r2, own = _cell(az[uz0 + k], cz, bs, rm)
                        labels[lo + k] = _label(j, own, True)
                        f = e * erow[j, ez + k]
                        f = f if own else 0.0
                        value[lo + k] = f
                        rem, phi_out[oo + k], rho = _searched(phi[po + k], f, do_search)
                        row_removed += rem
                        v = rho * f
                        a0 += v
                        a1 += v * d
                else:
                    for i in range(n):
                        k = np.uint64(i)
                        d, r2, reached = _cell(az[uz0 + k], cz, bs, rm)
                        _, f = _node(md, am, bm, r2, e, erow[j, ez + k], fe[k])
                        inside = mask[mo + k] != 0
                        own = reached & inside
                        labels[lo + k] = _label(j, own, inside)
                        f = f if own else 0.0
                        value[lo + k] = f
                        rem, phi_out[oo + k], rho = _searched(phi[po + k], f, do_search)
                        row_removed += rem
                        # The weight rho for a quadratic sensor, rho * f for a Gaussian
                        # one (whose factor alpha is applied below).
                        v = rho if md == _QUADRATIC else rho * f
                        v = v if own else 0.0
                        a0 += v
                        a1 += v * d
                removed += row_removed
                if want_moments and nr == 1:
                    by_agent[j] += row_removed
                    g = pb[j] if kind[j] == KIND_GAUSSIAN else 1.0
                    s0[j] += g * a0
                    s1[j, 0] += g * a0 * (qx[r] - pos[j, 0])
                    s1[j, 1] += g * a0 * (qy[r] - pos[j, 1])
                    s1[j, 2] += g * a1
                continue
            # Rank candidate m: ranking m % 2 is the better of ranking (m + 1) % 2 and
            # the candidate (for m = 0, of nothing). Candidates come in increasing
            # index order and only a strictly better score replaces the best, so ties
            # go to the lowest index.
            src, dst = (m + 1) % 2, m % 2
            if md == _QUADRATIC:
                # The loop below without the split factors' loads: the value is the
                # score (1000 Quadratic agents, one thread: 12.5 -> 11.9 ms).
                for i in range(n):
                    k = np.uint64(i)
                    _, r2, reached = _cell(az[uz0 + k], cz, bs, rm)
                    sc = -r2 if reached else _NEG_INF
                    best[dst, k], slot[dst, k], fval[dst, k] = _ranked(
                        m, sc, sc, best[src, k], slot[src, k], fval[src, k]
                    )
            else:
                for i in range(n):
                    k = np.uint64(i)
                    _, r2, reached = _cell(az[uz0 + k], cz, bs, rm)
                    sc, f = _node(md, am, bm, r2, e, erow[j, ez + k], fe[k])
                    sc = sc if reached else _NEG_INF
                    best[dst, k], slot[dst, k], fval[dst, k] = _ranked(
                        m, sc, f, best[src, k], slot[src, k], fval[src, k]
                    )
        if nr <= 1:
            continue
        p = (nr - 1) % 2
        for i in range(n):
            k = np.uint64(i)
            m = slot[p, k]
            inside = mask[mo + k] != 0
            labels[lo + k] = _label(c_agent[first + max(m, 0)], (m >= 0) & inside, inside)
            slot[p, k] = m if inside else -1
            f = fval[p, k]
            f = f if inside else 0.0
            value[lo + k] = f
            fval[p, k] = f
            rem, phi_out[oo + k], w[k] = _searched(phi[po + k], f, do_search)
            removed += rem
            fe[k] = rem  # free once the row is ranked: each cell's share, summed below
        if not want_moments:
            continue
        for m in range(nr):
            j = c_agent[first + m]
            gauss = kind[j] == KIND_GAUSSIAN
            cz = pos[j, 2]
            a0 = 0.0
            a1 = 0.0
            a2 = 0.0
            for i in range(n):
                k = np.uint64(i)
                own = slot[p, k] == m
                v = w[k] * fval[p, k] if gauss else w[k]
                v = v if own else 0.0
                a0 += v
                a1 += v * (az[uz0 + k] - cz)
                rem = fe[k]
                a2 += rem if own else 0.0
            by_agent[j] += a2
            g = pb[j] if gauss else 1.0
            s0[j] += g * a0
            s1[j, 0] += g * a0 * (qx[r] - pos[j, 0])
            s1[j, 1] += g * a0 * (qy[r] - pos[j, 1])
            s1[j, 2] += g * a1
    return removed


def _through(leaf: Any) -> Any:
    """An intrinsic that calls ``leaf``'s compiled code at an address, ``call(address,
    *leaf's arguments)``: how the sweep calls its leaves (:func:`_leaf_types`).

    numba compiles a callee when the caller's type inference reaches the call, then
    links its code into the caller's module and optimizes it there once more. Through
    an address, the sweep's compilation needs only the leaves' types, so that on a
    machine's first run a second process compiles the leaves while this one compiles
    the sweep and a few of them (:func:`_link`; the demo's cold run 9.5 -> 7.6 s). A
    call with other types than the declared ones would be undefined behaviour: it is a
    typing error.

    The tiles' rows are bounded once per tile (:func:`_row_bounds`), not once per row:
    a per-row function through an address made the 3-D pass 10 % slower on one thread.
    """
    P = inspect.Parameter
    ctx = [P("typingctx", P.POSITIONAL_OR_KEYWORD), P("address", P.POSITIONAL_OR_KEYWORD)]
    pysig = inspect.Signature(ctx + list(inspect.signature(leaf.py_func).parameters.values()))

    def typer(*args: Any, **kws: Any) -> Any:
        _, address, *given = pysig.bind(*args, **kws).args
        argtys = tuple(types.unliteral(a) for a in given)
        ((want, restype),) = [(a, r) for f, a, r in _leaf_types() if f is leaf]
        if not isinstance(address, types.Integer) or argtys != want:
            raise numba.core.errors.TypingError(
                f"{leaf.__name__} is called with {argtys} at {address}, not its declared {want}"
            )

        def codegen(context, builder, signature, llargs):
            # The leaf's own calling convention: a status, the result through a pointer.
            fnty = context.call_conv.get_function_type(restype, argtys)
            fn = builder.inttoptr(llargs[0], fnty.as_pointer())
            status, res = context.call_conv.call_function(builder, fn, restype, argtys, llargs[1:])
            with cgutils.if_unlikely(builder, status.is_error):
                context.call_conv.return_status_propagate(builder, status)
            return res

        return restype(types.int64, *argtys), codegen

    typer.__signature__ = pysig  # type: ignore[attr-defined]
    typer.__name__ = f"call_{leaf.__name__}"
    return intrinsic(typer)


_call_tile = _through(_tile)
_call_candidates = _through(_candidates)
_call_count_inside = _through(_count_inside)
_call_fill = _through(_fill)
_call_form = _through(_form)
_call_row_bounds = _through(_row_bounds)
_call_row_dominance = _through(_row_dominance)
_call_in_row = _through(_in_row)
_call_exps = _through(_exps)


# No C wrapper (no_cfunc_wrapper): only Python calls it.
@_jit(nogil=True, no_cfunc_wrapper=True)
def _sweep(taken, n_chunks, geom, team, fields, flags, part_s0, part_s1, part_h, part_ha, leaves):
    """Sweep chunks of ``n_chunks`` until none is left, chunk ``c`` the ``c``-th of
    ``n_chunks`` runs of consecutive blocks as equal as can be: the next chunk is the
    number in ``taken[0]``, which each sweep sharing it increments as it takes one
    (:func:`_take`). Adds into ``part_h[c]`` their sum of ``phi * f_best``, into
    ``part_s0[c]`` and ``part_s1[c]`` each agent's centroid sums and into
    ``part_ha[c]`` its share of that sum: each chunk's sums are
    those of its blocks in their order, whichever thread took it. A chunk's sums are set
    to zero when it is taken, so that they may hold anything before the pass.

    ``geom`` is (ax, ay, az, tile, block, dense), ``team`` (pos, kind, pa, pb, r2max),
    ``fields`` (phi, labels, value, phi_out, mask) and ``flags`` (log_space,
    want_moments, do_search, has_mask), as :func:`fused_pass` documents them;
    ``leaves`` the addresses of the leaves' compiled code (:func:`_link`).

    Per block, the candidates of each tile and, in a tile with several, of each row
    (a row with a single one takes the fast path), with their distances along the
    row's fixed axes; then one call of :func:`_tile` labels the block's rows. A row's
    segment of one candidate grows into the next tile along the rows while it keeps
    that candidate: most rows of a few agents are then one loop per block, not per tile.
    """
    # Indexed, not unpacked: numba copies (and counts references to) a whole tuple of
    # arrays to unpack it, and releases each copy on every path.
    ax = geom[0]
    ay = geom[1]
    az = geom[2]
    tile = geom[3]
    block = geom[4]
    dense = geom[5]
    pos = team[0]
    kind = team[1]
    pa = team[2]
    pb = team[3]
    r2max = team[4]
    phi = fields[0]
    labels = fields[1]
    value = fields[2]
    phi_out = fields[3]
    mask = fields[4]
    log_space, want_moments, do_search, has_mask = flags
    tile_at, cands_at, inside_at, fill_at, form_at, bounds_at, dom_at, row_at, exps_at = leaves
    n_agents = pos.shape[0]
    nx, ny, nz = ax.size, ay.size, az.size
    bx, by, bz = tile[0] * block[0], tile[1] * block[1], tile[2] * block[2]
    nbx = (nx + bx - 1) // bx
    nby = (ny + by - 1) // by
    nbz = (nz + bz - 1) // bz
    everyone = np.empty(n_agents, dtype=np.int64)
    bidx = np.empty(n_agents, dtype=np.int64)
    tidx = np.empty(n_agents, dtype=np.int64)
    ridx = np.empty(n_agents, dtype=np.int64)
    ub = np.empty(n_agents)
    lb = np.empty(n_agents)
    # The team's and a block's candidates as _candidates reads them.
    team_form = np.empty((_FORM, n_agents))
    block_form = np.empty((_FORM, n_agents))
    zn2 = np.empty(n_agents)
    zf2 = np.empty(n_agents)
    # The rows of a tile: their fixed coordinates, each candidate's bound on each
    # (_row_bounds) and the best score guaranteed on each.
    tile_rows = tile[0] * tile[1]
    row_qx = np.empty(tile_rows)
    row_qy = np.empty(tile_rows)
    row_upper = np.empty((n_agents, tile_rows))
    row_fixed = np.empty((min(n_agents, _ROW_PAIRS_MAX), 3, tile_rows))
    row_lower = np.empty(tile_rows)
    row_best = np.empty(tile_rows)
    # Blocks, tiles and rows are narrowed by dominance (_candidates, _row_dominance)
    # where the ranking compares log f or -r^2, not where it compares f itself: exp
    # may round distinct scores to one.
    narrowable = log_space
    if not log_space:
        # A loop, not np.all(kind == ...): two overloads less to compile (0.2 s).
        narrowable = True
        for j in range(n_agents):
            narrowable &= kind[j] == KIND_QUADRATIC
    linear = not log_space  # Gaussian sensors score exp(a - b r^2): see _form
    box = np.empty(6)
    n_row = tile[2]
    # A block with more than dense[1] candidates has tiles of dense[0] cells along the
    # rows, if that is shorter: their rows' narrowing tests every pair of a tile's
    # candidates (_row_dominance), fewer on a shorter tile (20000 agents on 1024²
    # cells, one thread: 230 -> 186 ms); with fewer agents, longer rows have fewer
    # ends (1000 Quadratic agents 9.37 -> 8.71 ms with DENSE_CANDIDATES 100, not 16).
    dense_row = min(dense[0], n_row)
    n_tz = (bz + dense_row - 1) // dense_row  # tiles along the rows of a block, at most
    # Rows of a block: segments of its rows, one per tile along the contiguous axis.
    max_seg = bx * by * n_tz
    seg_lo = np.empty(max_seg, dtype=np.int64)
    seg_z0 = np.empty(max_seg, dtype=np.int64)
    seg_n = np.empty(max_seg, dtype=np.int64)
    seg_first = np.empty(max_seg, dtype=np.int64)
    # The segment each row of a tile column (x0, y0) ended in so far, -1 for none.
    row_seg = np.empty(tile[0] * tile[1], dtype=np.int64)
    count = np.empty(max_seg, dtype=np.int64)
    # Whether a segment's cells must be tested against the mask (a tile that straddles it).
    checked = np.empty(max_seg, dtype=np.int64)
    qx = np.empty(max_seg)
    qy = np.empty(max_seg)
    # The rows' candidates, one after another (made larger when a block needs more).
    cap = 4 * max_seg
    c_agent = np.empty(cap, dtype=np.int64)
    c_mode = np.empty(cap, dtype=np.int64)
    c_base = np.empty(cap)
    c_eb = np.empty(cap)
    mode = np.empty(n_agents, dtype=np.int64)
    erow = np.empty((n_agents, bz))
    erow1 = _flat(erow)
    # The block whose tiles erow[j, zt-th tile's cells] was computed for, per agent.
    erow_block = np.empty((n_agents, n_tz), dtype=np.int64)
    # Rows of several candidates are a tile long; rows of one may span the block.
    best = np.empty((2, n_row))
    slot = np.empty((2, n_row), dtype=np.int64)
    fval = np.empty((2, n_row))
    w = np.empty(n_row)
    fe = np.empty(bz)
    # Set by loops, not made by np.arange, np.zeros or np.full: each of those is one
    # more numba overload to compile on a machine's first run (about 1 s together).
    for j in range(n_agents):
        everyone[j] = j
        mode[j] = 0
        for t in range(n_tz):
            erow_block[j, t] = -1
    for z in range(n_row):
        w[z] = 0.0
    for z in range(bz):
        fe[z] = 0.0
    _call_form(form_at, everyone, n_agents, pos, kind, pa, pb, r2max, log_space, team_form)
    # The row loops read phi and the mask and write phi_out unconditionally: without
    # them they use the adapter's stand-ins and a sink of their own, each at least as
    # long as a block along the rows (the longest segment of a row).
    phi1 = _flat(phi)
    labels1 = _flat(labels)
    value1 = _flat(value)
    out1 = _pick(do_search, _flat(phi_out), np.empty(bz))
    mask1 = _flat(mask)
    # The negative labels typed int64, not literals: one compilation of _fill for both.
    outside, unreached = np.int64(OUTSIDE), np.int64(UNREACHED)
    # A while loop, so that a block whose candidates outgrow their arrays runs again
    # with larger ones: growing them inside the tile loops (copying the entries so far)
    # re-bound four arrays in four nested loops, whose reference counts were a third of
    # the sweep's compiled code. One exit, a break: Python compiles the condition of a
    # `while` twice, and numba releases every array where each copy exits.
    n_blocks = nbx * nby * nbz
    c = np.int64(-1)
    b = np.int64(-1)
    b_end = np.int64(0)  # no chunk taken yet
    while True:
        b += 1
        if b >= b_end:
            # The chunk is done (or none was taken yet): the next one that no sweep has
            # taken, if any. Taken while sweeping, not dealt beforehand: a thread that
            # another program slows down, or that has the costlier blocks, takes fewer
            # (2 threads, 1000 Gaussian agents: medians 6.25 -> 4.86 ms).
            c = _take(taken)
            if c >= n_chunks:
                break
            b = c * n_blocks // n_chunks
            b_end = (c + 1) * n_blocks // n_chunks
            # Its sums start here: the caller's buffers are reused from pass to pass.
            part_h[c] = 0.0
            for j in range(n_agents):
                part_s0[c, j] = 0.0
                part_ha[c, j] = 0.0
                for k in range(3):
                    part_s1[c, j, k] = 0.0
            if b == b_end:
                # No block (more chunks than blocks): take the next chunk.
                b -= 1
                continue
        # Blocks are numbered in C order over (nbx, nby, nbz), like the cells, so that
        # consecutive blocks of a chunk touch neighbouring memory.
        bx0 = (b // (nbz * nby)) * bx
        by0 = ((b // nbz) % nby) * by
        bz0 = (b % nbz) * bz
        bx1 = min(bx0 + bx, nx)
        by1 = min(by0 + by, ny)
        bz1 = min(bz0 + bz, nz)
        # Whether some of the block's cells are outside the mask: only then are its
        # tiles and rows tested (each test reads the mask's bytes again, from memory).
        partial = False
        if has_mask:
            inside = _call_count_inside(inside_at, mask, bx0, bx1, by0, by1, bz0, bz1)
            if inside == 0:
                _call_fill(fill_at, fields, do_search, outside, bx0, bx1, by0, by1, bz0, bz1)
                continue
            partial = inside < (bx1 - bx0) * (by1 - by0) * (bz1 - bz0)
        box[0], box[1] = ax[bx0], ax[bx1 - 1]
        box[2], box[3] = ay[by0], ay[by1 - 1]
        box[4], box[5] = az[bz0], az[bz1 - 1]
        nb = _call_candidates(
            cands_at, n_agents, everyone, team_form, box, linear, narrowable, bidx,
            ub, lb,
        )  # fmt: skip
        _call_form(form_at, bidx, nb, pos, kind, pa, pb, r2max, log_space, block_form)
        tz = dense_row if nb > dense[1] else n_row
        # Typed int64 from the start: a literal 0 reaching _tile while numba infers
        # the loop's types compiles a specialization of it for the literal, seconds
        # of a first run for code that never runs.
        n_seg = np.int64(0)
        used = np.int64(0)
        split = False  # whether some row's candidate has split factors
        need = np.int64(0)  # the candidates a tile needed room for, where they had none
        for x0 in range(bx0, bx1, tile[0]):
            x1 = min(x0 + tile[0], bx1)
            for y0 in range(by0, by1, tile[1]):
                y1 = min(y0 + tile[1], by1)
                n_rows = (x1 - x0) * (y1 - y0)
                for t in range(n_rows):
                    row_seg[t] = -1
                # The agent (and its mode) of the tile before along the rows where that
                # tile had it as its only candidate and no mask to test: each of its
                # rows then ended in a segment of that agent alone; -1 otherwise.
                alone = np.int64(-1)
                alone_mode = np.int64(-1)
                for z0 in range(bz0, bz1, tz):
                    z1 = min(z0 + tz, bz1)
                    previous, alone = alone, np.int64(-1)
                    check_mask = False
                    if partial:
                        inside = _call_count_inside(inside_at, mask, x0, x1, y0, y1, z0, z1)
                        if inside == 0:
                            _call_fill(fill_at, fields, do_search, outside, x0, x1, y0, y1, z0, z1)
                            continue
                        check_mask = inside < (x1 - x0) * (y1 - y0) * (z1 - z0)
                    box[0], box[1] = ax[x0], ax[x1 - 1]
                    box[2], box[3] = ay[y0], ay[y1 - 1]
                    box[4], box[5] = az[z0], az[z1 - 1]
                    nt = _call_candidates(
                        cands_at, nb, bidx, block_form, box, linear, narrowable,
                        tidx, ub, lb,
                    )  # fmt: skip
                    if nt == 0 and not check_mask:
                        _call_fill(fill_at, fields, do_search, unreached, x0, x1, y0, y1, z0, z1)
                        continue
                    zt = (z0 - bz0) // tz  # the tile's column in its block's erow
                    for m in range(nt):
                        j = tidx[m]
                        px, py, pz = pos[j, 0], pos[j, 1], pos[j, 2]
                        mode[j] = _tile_mode(kind[j], log_space, pa[j], pb[j], px, py, pz, box)
                        # Distances along the rows to the nearest and farthest cell,
                        # as _candidates computes them: the same for every row.
                        dz = max(max(box[4] - pz, 0.0), pz - box[5])  # see _candidates
                        zn2[m] = dz * dz
                        dz = max(abs(pz - box[4]), abs(box[5] - pz))
                        zf2[m] = dz * dz
                        if mode[j] == _SPLIT and erow_block[j, zt] != b:
                            # The in-row factor of the node function: every row of the
                            # tile has the same in-row offsets, and so has every tile of
                            # the block with the same cells along the rows.
                            erow_block[j, zt] = b
                            at = j * bz + z0 - bz0
                            _call_in_row(row_at, erow1, at, az, z0, z1 - z0, pz, pb[j])
                    if nt == 1 and not check_mask:
                        j = tidx[0]
                        if j == previous and mode[j] == alone_mode:
                            # The same single agent as the tile before: every row's
                            # segment grows, as the row loop below would find row by row.
                            for t in range(n_rows):
                                seg_n[row_seg[t]] += z1 - z0
                            alone = j
                            continue
                        alone, alone_mode = j, mode[j]
                    if used + n_rows * max(nt, 1) > cap:
                        need = used + n_rows * max(nt, 1)
                        break
                    if nt > 1:
                        for ix in range(x0, x1):
                            for iy in range(y0, y1):
                                rt = (ix - x0) * (y1 - y0) + iy - y0
                                row_qx[rt] = ax[ix]
                                row_qy[rt] = ay[iy]
                        _call_row_bounds(
                            bounds_at, tidx, nt, n_rows, row_qx, row_qy, zn2, zf2, team_form,
                            linear, row_upper, row_lower, row_best,
                        )  # fmt: skip
                        if narrowable and nt <= _ROW_PAIRS_MAX:
                            # The bounds compare one agent's score at a row's nearest
                            # point with another's at its farthest, which keeps agents
                            # that win no cell (1000 agents: 3.8 a row of 32 cells, where
                            # 2.2 win one): drop those another beats on the whole row
                            # (2.4 left).
                            _call_row_dominance(
                                dom_at, tidx, nt, n_rows, row_qx, row_qy, az[z0], az[z1 - 1],
                                team_form, row_upper, row_fixed,
                            )  # fmt: skip
                    for ix in range(x0, x1):
                        for iy in range(y0, y1):
                            rt = (ix - x0) * (y1 - y0) + iy - y0  # the row in its column
                            if nt > 1:
                                # The candidates that can win a cell of the row.
                                nr = 0
                                best_lb = row_best[rt]
                                for m in range(nt):
                                    u = row_upper[m, rt]
                                    if u != _NEG_INF and u >= best_lb:
                                        ridx[nr] = tidx[m]
                                        nr += 1
                            else:
                                nr = nt
                                ridx[0] = tidx[0]
                            if nr == 0:
                                ridx[0] = 0  # the entry of a row without candidates
                            start = (ix * ny + iy) * nz + z0
                            row_check = check_mask
                            if check_mask:
                                # The tile straddles the mask's edge, but the row may
                                # not: one wholly inside takes the loops of a grid
                                # without a mask.
                                inside = _call_count_inside(
                                    inside_at, mask, ix, ix + 1, iy, iy + 1, z0, z1
                                )
                                row_check = inside < z1 - z0
                            s = row_seg[rt]
                            if (
                                nr == 1
                                and s >= 0
                                and count[s] == 1
                                and seg_lo[s] + seg_n[s] == start
                                and c_agent[seg_first[s]] == ridx[0]
                                and c_mode[seg_first[s]] == mode[ridx[0]]
                            ):
                                # The row's segment in the tile before ends where this
                                # one starts, with the same single candidate in the same
                                # mode (so with the same distance along the fixed axes and
                                # split factor): it grows, and _tile runs one loop less.
                                seg_n[s] += z1 - z0
                                checked[s] |= row_check
                                continue
                            row_seg[rt] = n_seg
                            seg_lo[n_seg] = start
                            seg_z0[n_seg] = z0
                            seg_n[n_seg] = z1 - z0
                            seg_first[n_seg] = used
                            count[n_seg] = nr
                            checked[n_seg] = row_check
                            qx[n_seg] = ax[ix]
                            qy[n_seg] = ay[iy]
                            n_seg += 1
                            # A row without candidates keeps one entry: see _tile.
                            for m in range(max(nr, 1)):
                                j = ridx[m]
                                ex = ax[ix] - pos[j, 0]
                                ey = ay[iy] - pos[j, 1]
                                bs = ex * ex + ey * ey
                                c_agent[used] = j
                                c_mode[used] = mode[j]
                                c_base[used] = bs
                                # Its exponent: exp is taken below, for all at once.
                                c_eb[used] = pa[j] - pb[j] * bs if mode[j] == _SPLIT else 0.0
                                split |= mode[j] == _SPLIT
                                used += 1
                if need > 0:
                    break
            if need > 0:
                break
        if need > 0:
            # The block again from its first tile, which gives the same results: what
            # its tiles wrote so far (filled tiles, modes, split factors) they write
            # again alike. Rare: the arrays only grow, twice what was needed.
            cap = 2 * need
            c_agent = np.empty(cap, dtype=np.int64)
            c_mode = np.empty(cap, dtype=np.int64)
            c_base = np.empty(cap)
            c_eb = np.empty(cap)
            b -= 1
            continue
        # The split factors of the rows' candidates (never read for other modes), in one
        # loop that vectorizes; none for quadratic sensors (2 % of a Lloyd step).
        if split:
            _call_exps(exps_at, c_eb, used)
        # The last argument by keyword: Python passes more than 30 arguments as one
        # tuple, whose references numba counts, and a keyword makes numba's bytecode
        # rewrite turn the call back into a plain one.
        part_h[c] += _call_tile(
            tile_at, n_seg, seg_lo, seg_z0, seg_n, seg_first, count, checked, qx, qy, az, bz0,
            c_agent, c_mode, c_base, c_eb, pos, kind, pa, pb, r2max, erow, phi1, labels1,
            value1, out1, mask1, want_moments, do_search, has_mask, best, slot, fval, w, fe,
            part_s0[c], part_s1[c], by_agent=part_ha[c],
        )  # fmt: skip


def fused_pass(geom, team, fields, flags, sums, n_threads, dv, out):
    """Label every cell and accumulate per-agent centroid sums, on ``n_threads`` threads.

    Two levels of pruning: each block of ``block`` tiles keeps the agents that can win
    somewhere in it; each tile keeps those of its block's agents that can win somewhere
    in the tile. The blocks, in C order, are cut into ``n_chunks`` runs, each with its
    own partial sums, and each thread takes the next chunk left when it is done with
    one: the sums are each chunk's, in its blocks' order, so they do not depend on
    timing. Runs, not blocks dealt round-robin, so that a thread goes on with the next
    block along the rows, in memory after the last.

    The threads are Python's, each running the compiled sweep with the GIL released,
    not numba's ``prange``: a parallel numba function links in, optimizes and emits
    the whole sweep once more, which made it 13 s of a machine's first run.

    Parameters
    ----------
    geom : tuple (ax, ay, az, tile, block, dense)
        ``ax, ay, az``: float64 cell-centre coordinates along each axis (``ax = [0.0]``
        for 2-D grids, padded in front); the kernel never recomputes a centre, so bounds
        and distances use the very same numbers as the numpy reference. ``tile,
        block``: int64 arrays of shape (3,), cells per tile and tiles per block along
        each axis. ``dense``: int64 array ``(cells, candidates)``, the tiles' length
        along the rows in a block with more than ``candidates`` candidates.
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
    sums : tuple of float64 arrays (part_s0, part_s1, part_h, part_ha)
        Of shapes ``(n_chunks, n_agents)``, ``(n_chunks, n_agents, 3)``, ``(n_chunks,)``
        and ``(n_chunks, n_agents)``: each chunk's partial sums (see :func:`_sweep`),
        whatever they hold before; ``n_chunks`` at least 1 (a chunk with no block, where
        there are more chunks than blocks, sums to zero). A few chunks per thread balance
        uneven blocks.
    n_threads : int
        Threads that share the chunks, the calling one included.

    dv : float
        The cell volume, which every sum is multiplied by (see :func:`_finish`).
    out : float64 array of shape (n_agents * (2 + 2 * n_dims),)
        Receives each agent's generalized mass, its share of the objective, its
        generalized centroid and its first moment, as :func:`_finish` lays them out.

    Returns
    -------
    objective : float
        The sum over assigned cells of ``phi * f_best * dv`` (density before any search).
    """
    n_chunks = sums[0].shape[0]
    n_threads = max(1, min(n_chunks, n_threads))
    args = (np.zeros(1, dtype=np.int64), n_chunks, geom, team, fields, flags, *sums)
    leaves = _LEAVES or _link(args)

    def run(t):
        _sweep(*args, leaves)

    others = _submit(run, range(1, n_threads))
    try:
        run(0)
    finally:
        # No exit before every thread is done, not even for Ctrl-C while waiting: the
        # threads write the caller's labels, values and density.
        _wait(others)
    for f in others:
        f.result()
    return _finish(*sums, team[0], dv, out)


class _Threads:
    """Daemon threads for :func:`fused_pass`, kept between passes and shared by all its
    callers; grown, never shrunk, to the most any pass asked for.

    Not a ``ThreadPoolExecutor``: its threads take no more work once the main thread
    has returned, and a pass in a thread still running then would fail.
    """

    def __init__(self) -> None:
        self.tasks: queue.SimpleQueue = queue.SimpleQueue()
        self.size = 0

    def grow(self, size: int) -> None:
        for _ in range(self.size, size):
            name = f"gvsearch-pass-{self.size}"
            threading.Thread(target=self._serve, name=name, daemon=True).start()
            self.size += 1

    def _serve(self) -> None:
        while True:
            fut, fn, arg = self.tasks.get()
            try:
                fut.set_result(fn(arg))
            except BaseException as exc:  # raised by the caller's result()
                fut.set_exception(exc)
            del fut, fn, arg  # the pass's arrays go with its last reference


_THREADS: _Threads | None = None
_THREADS_LOCK = threading.Lock()


def _forked() -> None:
    # The parent's threads do not exist in a forked child, and its lock may be held.
    global _THREADS, _THREADS_LOCK
    _THREADS, _THREADS_LOCK = None, threading.Lock()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forked)


def _submit(fn: Callable[[int], None], args: Iterable[int]) -> list[Future[None]]:
    """``fn(arg)`` for each of ``args`` on the pass threads; their futures."""
    global _THREADS
    todo = list(args)
    if not todo:
        return []
    with _THREADS_LOCK:
        if _THREADS is None:
            _THREADS = _Threads()
        _THREADS.grow(len(todo))
        threads = _THREADS
    futures = []
    for arg in todo:
        fut: Future[None] = Future()
        threads.tasks.put((fut, fn, arg))
        futures.append(fut)
    return futures


def _wait(futures: list[Future[None]]) -> None:
    """Wait for every future; an exception raised while waiting (KeyboardInterrupt) is
    raised once all are done."""
    pending: BaseException | None = None
    for f in futures:
        while True:
            try:
                f.exception()
                break
            except BaseException as exc:
                pending = pending or exc
    if pending is not None:
        raise pending


def fused_pass_serial(geom, team, fields, flags, sums, dv, out):
    """:func:`fused_pass` on the calling thread: for small grids, where waking the pass
    threads costs more than the sweep itself.

    Plain Python around the compiled sweep, on purpose: a compiled function links in the
    code of every function it calls, and optimizes and emits all of it once more, which
    made this three-line wrapper 3 s of a machine's first run.
    """
    args = (np.zeros(1, dtype=np.int64), 1, geom, team, fields, flags, *sums)
    _sweep(*args, _LEAVES or _link(args))
    return _finish(*sums, team[0], dv, out)


# Called from Python once a pass, after the sweep: in one compiled loop, not the dozen
# numpy operations on arrays of a few agents that took a fifth of a pass on 100² cells.
@_jit(nogil=True, no_cfunc_wrapper=True, error_model="numpy")
def _finish(part_s0, part_s1, part_h, part_ha, pos, dv, out):
    """The chunks' partial sums of a pass added up and turned into what it reports:
    :func:`gvsearch.core._reference.finish` (the reference) for sums in chunks.

    Writes into ``out``, one after another, the agents' masses ``s0 dv``, their shares
    of the objective, their centroids ``p + s1 / s0`` (``p`` where ``s0 <= 0``) and
    their first moments ``s1 dv``, each of the last two ``(n_agents, n_dims)`` in C
    order, the grid's ``n_dims`` last of the kernel's three axes; returns the objective
    ``h dv``. So that each is a C-contiguous piece of ``out``, as arrays made by numpy
    would be; ``out`` is made by the caller (numba's ``np.empty`` and a tuple returned
    took half its compile time).
    """
    n_chunks, n_agents = part_s0.shape
    d = (out.size // n_agents - 2) // 2
    cent = 2 * n_agents  # where the centroids start in out, and the first moments
    first = cent + n_agents * d
    h = 0.0
    for c in range(n_chunks):
        h += part_h[c]
    for j in range(n_agents):
        # Chunk after chunk: the same sums whatever the threads did when.
        s0 = part_s0[0, j]
        share = part_ha[0, j]
        for c in range(1, n_chunks):
            s0 += part_s0[c, j]
            share += part_ha[c, j]
        out[j] = s0 * dv
        out[n_agents + j] = share * dv
        # Divided by inf where the mass is not positive (a density with negative values
        # can make it so while s1 is not 0): the centroid is p itself then.
        mass = s0 if s0 > 0 else math.inf
        for k in range(d):
            a = 3 - d + k  # the kernel's axis of the grid's axis k
            s1 = part_s1[0, j, a]
            for c in range(1, n_chunks):
                s1 += part_s1[c, j, a]
            out[cent + j * d + k] = pos[j, a] + s1 / mass
            out[first + j * d + k] = s1 * dv
    return h * dv


def _array_type(dtype: types.Type, ndim: int = 1, *, readonly: bool = False) -> types.Array:
    """numba's type of a C-contiguous array, for the signatures compiled ahead of a call."""
    return types.Array(dtype, ndim, "C", readonly=readonly)


def _leaf_types() -> list[tuple[Any, tuple[types.Type, ...], types.Type]]:
    """The leaves that :func:`_sweep` calls through their addresses (:func:`_through`),
    each with the argument types the sweep calls it with, which the call is held to, and
    its result's type."""
    i8, f8, b1 = types.int64, types.float64, types.boolean
    arr = _array_type
    ai, af, af2 = arr(i8), arr(f8), arr(f8, 2)
    read = arr(f8, readonly=True)  # the axes and the density, read-only to the kernel
    tile = (
        (i8, ai, ai, ai, ai, ai, ai, af, af, read, i8, ai, ai, af, af)  # rows and candidates
        + (af2, ai, af, af, af, af2)  # team (pos, kind, pa, pb, r2max), erow
        + (read, arr(types.int32), af, af, arr(types.uint8, readonly=True))  # fields
        + (b1, b1, b1, af2, arr(i8, 2), af2, af, af, af, af2, af)  # flags, scratch, sums
    )
    mask = arr(types.uint8, 3, readonly=True)
    fields = types.Tuple(
        (arr(f8, 3, readonly=True), arr(types.int32, 3), arr(f8, 3), arr(f8, 3), mask)
    )
    box = (i8, i8, i8, i8, i8, i8)
    return [
        (_tile, tile, f8),
        (_candidates, (i8, ai, af2, af, b1, b1, ai, af, af), i8),
        (_count_inside, (mask, *box), i8),
        (_fill, (fields, b1, i8, *box), types.none),
        (_form, (ai, i8, af2, ai, af, af, af, b1, af2), types.none),
        (_row_bounds, (ai, i8, i8, af, af, af, af, af2, b1, af2, af, af), types.none),
        (_row_dominance, (ai, i8, i8, af, af, f8, f8, af2, af2, arr(f8, 3)), types.none),
        (_in_row, (af, i8, read, i8, i8, f8, f8), types.none),
        (_exps, (af, i8), types.none),
    ]


def _finish_types() -> tuple[types.Type, ...]:
    """The argument types of every call of :func:`_finish`."""
    af, af2 = _array_type(types.float64), _array_type(types.float64, 2)
    return (af2, _array_type(types.float64, 3), af, af2, af2, types.float64, af)


#: The leaves that the process of the pass compiles itself, after the sweep and before
#: it waits for the others (:func:`_link`): the sweep and _finish compile in 5.6 s, the
#: leaves in 7.2 s, of which these take 0.8 (the demo's cold run 9.1 -> 7.9-8.1 s with
#: _fill too, which then made this process the slower by 0.4 s). Without numba's SSA
#: pass (_NoSSA) and _tile_twice this process was the slower again, by 0.2-0.9 s in
#: four cold runs: _finish (0.3-0.5 s) is the second process's now.
#: _row_bounds and _row_dominance (0.6 s) moved here with the three Gaussian candidates'
#: loop, which made _tile's compilation 0.7 s longer: three cold runs 7.0-7.1 s against
#: 6.6-7.4 s of the code before it, which were 7.5-8.2 s without the move.
_COMPILED_HERE = (_candidates, _count_inside, _row_bounds, _row_dominance)


def compile_leaves() -> None:
    """Compile the sweep's leaves into numba's cache, but those of
    :data:`_COMPILED_HERE`, and then :func:`_finish`: what a second process does while
    the first compiles the sweep, on a machine's first run (``_numba_backend``)."""
    for leaf, args, _ in _leaf_types():
        if leaf not in _COMPILED_HERE:
            leaf.compile(args)
    _finish.compile(_finish_types())


def _nothing() -> None:
    pass


#: Called once per process, when the sweep is compiled and before the leaves are: the
#: backend waits there for the process that compiles them (``_numba_backend``).
before_leaves: Callable[[], None] = _nothing

#: The leaves' addresses, for every sweep of this process (:func:`_link`).
_LEAVES: tuple[int, ...] | None = None


def _link(args: tuple) -> tuple[int, ...]:
    """The addresses of the leaves' compiled code, for the sweep's last argument.

    On the first pass of a process: the sweep compiled (or loaded) first, for the types
    of ``args`` (its other arguments), and the leaves of :data:`_COMPILED_HERE`, then
    :data:`before_leaves`, then each other leaf and :func:`_finish` compiled or loaded
    from numba's cache, where a second process may have put them meanwhile.
    Idempotent, so that threads racing here get the same addresses.
    """
    global _LEAVES
    leaves = _leaf_types()
    sweep_types = tuple(numba.typeof(a) for a in args) + (
        types.UniTuple(types.int64, len(leaves)),
    )
    if sweep_types not in _sweep.overloads:
        _sweep.compile(sweep_types)
    for leaf, argtys, _ in leaves:
        if leaf in _COMPILED_HERE:
            leaf.compile(argtys)
    before_leaves()
    addresses = []
    for leaf, argtys, restype in leaves:
        leaf.compile(argtys)
        cres = leaf.overloads[argtys]
        if cres.signature.return_type != restype:
            raise TypeError(f"{leaf.__name__} returns {cres.signature.return_type}, not {restype}")
        address = cres.library.get_pointer_to_function(cres.fndesc.llvm_func_name)
        if not address:  # numba's answer for a symbol it does not define: a call would crash
            raise RuntimeError(f"no compiled code for {leaf.__name__}")
        addresses.append(address)
    # Python calls it after every sweep.
    _finish.compile(_finish_types())
    _LEAVES = tuple(addresses)
    return _LEAVES
