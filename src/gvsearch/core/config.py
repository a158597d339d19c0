"""Tunables of the pass backends, in one place (like ``stumpy.config``).

Change them before the first pass of a process; they never change a result, only
speed and memory.
"""

from __future__ import annotations

#: Cells per tile of the compiled kernel: (x, y, z) for 2-D grids (z = 1) and 3-D grids.
TILE_2D: tuple[int, int, int] = (16, 16, 1)
TILE_3D: tuple[int, int, int] = (8, 8, 8)

#: Tiles per block (the kernel's first level of pruning), for 2-D and 3-D grids.
BLOCK_2D: tuple[int, int, int] = (8, 8, 1)
BLOCK_3D: tuple[int, int, int] = (4, 4, 4)

#: Independent partial sums per numba thread: a few per thread balance uneven blocks.
CHUNKS_PER_THREAD: int = 4

#: Threads of the compiled kernel; None keeps numba's default (one per core).
NUM_THREADS: int | None = None

#: Cells per chunk of the numpy reference: bounds its temporaries to a few MiB.
REFERENCE_CHUNK: int = 1 << 16
