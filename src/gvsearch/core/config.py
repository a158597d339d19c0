"""Tunables of the pass backends, in one place (like ``stumpy.config``).

Change them before the first pass of a process; they never change a result, only
speed and memory.
"""

from __future__ import annotations

#: Cells per tile of the compiled kernel along each axis, for 2-D and 3-D grids.
TILE_2D: tuple[int, int] = (32, 32)
TILE_3D: tuple[int, int, int] = (8, 8, 16)

#: A block with more candidates than this (agents that may win one of its cells) has
#: tiles of DENSE_ROW cells along the grid's rows instead, where that is shorter: a
#: tile then has fewer candidates, whose pairs its rows' narrowing tests.
DENSE_CANDIDATES: int = 100
DENSE_ROW: int = 16

#: Tiles per block (the kernel's first level of pruning), for 2-D and 3-D grids.
BLOCK_2D: tuple[int, int] = (4, 4)
BLOCK_3D: tuple[int, int, int] = (4, 4, 4)

#: Independent partial sums per thread of the pass: a few per thread balance uneven blocks.
CHUNKS_PER_THREAD: int = 4

#: Grids with fewer cells run the compiled kernel on the calling thread: below this,
#: waking the pass's threads costs more than they save (and far more on a busy machine).
PARALLEL_MIN_CELLS: int = 1 << 16

#: Threads of the compiled kernel's passes (and of numba's own parallel functions), set
#: through ``numba.set_num_threads``; None keeps numba's setting (one per core, or
#: ``NUMBA_NUM_THREADS``).
NUM_THREADS: int | None = None

#: Cells per chunk of the numpy reference: bounds its temporaries to a few MiB.
REFERENCE_CHUNK: int = 1 << 16

#: On a machine's first run (numba's cache without the kernel), compile the kernel's
#: leaves in a second process while this one compiles the sweep, which then waits for
#: them: a first pass of a 200² search 10.3 s -> 6.1 s, on two cores or more.
COMPILE_APART: bool = True
