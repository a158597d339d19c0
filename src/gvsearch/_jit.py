"""``numba.njit`` with numba's cache, for every compiled function of gvsearch.

numba loads a cached function only after refreshing its target context
(``Cache.load_overload``): it imports and registers the implementations of everything
numba can compile (its numpy, linear algebra, random, typed containers...), in case the
function about to be compiled needs them. A function loaded from the cache is already
machine code and needs none of that: the refresh took 0.33 s of a warm run's 1.6 s
here, in every process that loads the kernel. The functions made by :func:`njit` load
without it, after initializing only numba's runtime (NRT), whose symbols the machine
code links to (a parallel function's cached code starts numba's threads itself, through
numba's hook for reloading parallel loops). A function that is not in the cache
compiles as usual, and numba's compiler refreshes the context itself first.

numba's cache holds a function's code until the function's own file changes, but the
code also holds the values of the globals it read from other modules (constants such as
a sensor kind's number, a pipeline class): edited there, they would leave the cached
code stale in a checkout. ``njit(depends=...)`` names those modules, whose files'
contents (their hashes) then count in the cache's record of its source.
"""

from __future__ import annotations

import functools
import hashlib
import os
from collections.abc import Callable, Sequence
from types import ModuleType
from typing import Any

import numba

# The one module of those the refresh imports that registers how numba types arguments
# at call time (function objects: WrapperAddressProtocol): a process whose first use of
# numba is calling such a function would fail to type it without (numba's own bug,
# which the refresh of any earlier load hid). 1.4 ms.
import numba.experimental.function_type
from numba.core.runtime import rtsys

__all__ = ["njit"]


def njit(
    *, depends: Sequence[ModuleType] = (), **options: Any
) -> Callable[[Callable[..., Any]], Any]:
    """``numba.njit(cache=True, **options)``, whose cached code loads without numba's
    refresh of its target context, and is recompiled when a module in ``depends``
    changes (see the module's docstring).

    Used as ``@njit(nogil=True)``. Where this numba's cache lacks the private methods
    relied on (``_load_overload``, ``_guard_against_spurious_io_errors``,
    ``_cache_file._source_stamp``), or numba's JIT is disabled (``NUMBA_DISABLE_JIT``),
    the function loads as numba loads it.
    """
    jit = numba.njit(cache=True, **options)
    stamps = tuple(_stamp(m) for m in depends)

    def decorate(fn: Callable[..., Any]) -> Any:
        dispatcher = jit(fn)
        cache = getattr(dispatcher, "_cache", None)
        files = getattr(cache, "_cache_file", None)
        if stamps and hasattr(files, "_source_stamp"):
            # What the index records and compares when it is read (IndexDataCacheFile).
            files._source_stamp = (files._source_stamp, *stamps)  # type: ignore[union-attr]
        load = getattr(cache, "_load_overload", None)
        guard = getattr(cache, "_guard_against_spurious_io_errors", None)
        if load is not None and guard is not None:

            def load_overload(sig: Any, target_context: Any) -> Any:
                rtsys.initialize(target_context)
                with guard():
                    return load(sig, target_context)
                return None  # the guard swallowed an error reading the cache (Windows)

            # The instance's own method: other functions' caches load as numba does.
            cache.load_overload = load_overload  # type: ignore[union-attr]
        return dispatcher

    return decorate


def _stamp(module: ModuleType) -> tuple[str, str | None]:
    # The hash of the file's contents, as numba stamps a function's own file: a file
    # touched but not changed (a checkout back and forth) keeps its code, one changed
    # with its time kept (cp -p, tar) does not. A module with no file of its own (in a
    # zip archive, a frozen application) counts as unchanged.
    path = module.__file__ or ""
    try:
        st = os.stat(path)
        return module.__name__, _file_hash(path, st.st_mtime_ns, st.st_size)
    except OSError:
        return module.__name__, None


@functools.cache
def _file_hash(path: str, mtime_ns: int, size: int) -> str:
    # Once per file and version of it in a process: each compiled function stamps it.
    with open(path, "rb") as fh:
        return hashlib.sha256(fh.read()).hexdigest()
