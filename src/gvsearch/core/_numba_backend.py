"""The numba backend: prepares buffers for the compiled kernel and calls it.

The kernel (``_numba_kernel.py``) takes prepared arrays only and knows nothing of
grids, teams or workspaces; this adapter is the one place that builds them.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..space._grid import Grid
from . import config
from ._team import OUTSIDE, Team, Workspace

__all__ = ["numba_pass"]


def numba_pass(
    grid: Grid,
    pos: NDArray[np.float64],
    team: Team,
    phi: NDArray[np.float64] | None,
    mask: NDArray[np.bool_] | None,
    do_search: bool,
    ws: Workspace | None = None,
):
    """The fused, pruned pass; same outputs as :func:`numpy_pass`.

    Cells outside ``mask`` hold zero density (the callers restrict it), so they add
    nothing to any sum; they are relabelled :data:`OUTSIDE` after the kernel.
    """
    import numba

    from ._numba_kernel import fused_pass

    if config.NUM_THREADS is not None:
        numba.set_num_threads(config.NUM_THREADS)
    n, d = pos.shape
    pad = 3 - d
    shape3 = tuple(grid.shape + (1,) * pad)
    tile = np.array(config.TILE_2D if d == 2 else config.TILE_3D, dtype=np.int64)
    block = np.array(config.BLOCK_2D if d == 2 else config.BLOCK_3D, dtype=np.int64)
    pos3 = np.ascontiguousarray(np.concatenate([pos, np.zeros((n, pad))], axis=1))
    assert team.compiled is not None  # the registry sends only compiled teams here
    kind, pa, pb, r2max = team.compiled
    if ws is None:
        ws = Workspace(grid)
    labels = ws.labels.reshape(shape3)
    value = ws.value.reshape(shape3)
    has_phi = phi is not None
    phi3 = phi.reshape(shape3) if phi is not None else np.zeros((1, 1, 1))
    phi_out = (
        ws.phi_out(phi).reshape(shape3) if do_search and phi is not None else np.zeros((1, 1, 1))
    )
    flat = np.zeros(1)
    flat.flags.writeable = False  # the same array type as the grid's read-only axes
    axes = [*grid.axes, flat][:3]
    s0, s1, h_sum = fused_pass(  # type: ignore[call-arg]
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
        config.CHUNKS_PER_THREAD * numba.get_num_threads(),
    )
    labels2 = labels.reshape(grid.shape)
    value2 = value.reshape(grid.shape)
    if mask is not None:
        outside = ~mask
        labels2[outside] = OUTSIDE
        value2[outside] = 0.0
    out_phi = phi_out.reshape(grid.shape) if do_search else phi
    return labels2, value2, out_phi, s0, np.ascontiguousarray(s1[:, :d]), float(h_sum)
