"""The registry of pass backends.

A backend computes one pass: for every cell the winning agent and its node function
value, for every agent the sums behind its generalized mass and centroid, the
objective's sum and, when asked, the searched density. All backends return a
:class:`PassOutput` and must give identical labels; ``"numpy"`` is the reference.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from functools import lru_cache
from typing import Any, Literal, NamedTuple, get_args

import numpy as np
from numpy.typing import NDArray

from ._team import Team

__all__ = [
    "BACKENDS",
    "Backend",
    "BackendWarning",
    "PassOutput",
    "available_backends",
    "resolve_backend",
]

#: The names of the backends (the keys of :data:`BACKENDS`).
Backend = Literal["numba", "numpy"]


class PassOutput(NamedTuple):
    """What a backend returns: a pass's labels and values, the density it searched, and
    what :class:`~gvsearch.core._partition.PassResult` reports of each agent."""

    labels: NDArray[np.int32]
    value: NDArray[np.float64]
    phi: NDArray[np.float64] | None
    mass: NDArray[np.float64]
    centroids: NDArray[np.float64]
    first_moment: NDArray[np.float64]
    objective: float
    objective_by_agent: NDArray[np.float64]


class BackendWarning(UserWarning):
    """A pass ran on another backend than the one asked for."""


def _numpy(*args: Any) -> PassOutput:
    from ._reference import numpy_pass

    return numpy_pass(*args)


def _numba(*args: Any) -> PassOutput:
    return _numba_pass()(*args)


@lru_cache(maxsize=1)
def _numba_pass() -> Callable[..., PassOutput]:
    # Imported once, on the first pass: an import statement per pass costs microseconds,
    # a measurable share of a pass on a small grid.
    from ._numba_backend import numba_pass

    return numba_pass


#: Backend name -> pass function ``(grid, pos, team, phi, mask, do_search, workspace)``;
#: the numpy reference takes each agent's visibility as an eighth argument.
BACKENDS: dict[str, Callable[..., PassOutput]] = {"numba": _numba, "numpy": _numpy}
assert tuple(BACKENDS) == get_args(Backend)

_numba_ok: bool | None = None
#: Why the kernel cannot run, where _numba_ok is False.
_numba_why = "numba is not installed"
_warned: set[str] = set()


def _numba_importable() -> bool:
    global _numba_ok, _numba_why
    if _numba_ok is None:
        try:
            import numba
        except ImportError:
            _numba_ok = False
        else:
            # Under NUMBA_DISABLE_JIT the kernel's leaves are plain Python functions,
            # which it cannot call through their addresses.
            _numba_ok = not getattr(numba.config, "DISABLE_JIT", False)
            if not _numba_ok:
                _numba_why = (
                    "numba's JIT is disabled (NUMBA_DISABLE_JIT): passes, and the greedy "
                    "baseline's scores of its moves, run tens of times slower"
                )
    return _numba_ok


def available_backends() -> list[str]:
    """Names of the backends that can run here."""
    return [b for b in BACKENDS if b != "numba" or _numba_importable()]


def check_backend(backend: str) -> str:
    """Validate a backend name (raises ValueError naming it)."""
    if backend not in BACKENDS:
        names = " or ".join(repr(b) for b in BACKENDS)
        raise ValueError(f"backend must be {names}, got {backend!r}")
    return backend


def _fall_back(reason: str) -> str:
    if reason not in _warned:  # once per process and reason: a loop would flood
        _warned.add(reason)
        warnings.warn(f"{reason}; using the numpy reference", BackendWarning, stacklevel=4)
    return "numpy"


def resolve_backend(
    backend: str, team: Team, *, occluded: bool = False
) -> Callable[..., PassOutput]:
    """The pass function for ``backend`` and this team, warning when it falls back.

    ``occluded``: the pass takes each agent's visibility (occlusion), which only the
    numpy reference reads.
    """
    name = check_backend(backend)
    if name == "numba":
        if not _numba_importable():
            name = _fall_back(_numba_why)
        elif team.compiled is None:
            # The compiled kernel knows only the built-in sensor families.
            name = _fall_back("the team has sensors the numba kernel does not know")
        elif occluded:
            name = _fall_back("the numba kernel has no line of sight (occlusion)")
    return BACKENDS[name]
