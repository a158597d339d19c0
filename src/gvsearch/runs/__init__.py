"""Runs: the library runner and the run folder it writes."""

from typing import TYPE_CHECKING

from .._lazy import lazy_attributes

if TYPE_CHECKING:
    from ._outputs import FIGURES, write_figures, write_run
    from ._runner import RunInterrupted, checkpoint_dir, run

__all__ = ["FIGURES", "RunInterrupted", "checkpoint_dir", "run", "write_figures", "write_run"]

# Lazy, so that ``gvsearch run`` can start its figure process before numba's import.
__getattr__, __dir__ = lazy_attributes(
    __name__,
    {
        "._outputs": ["FIGURES", "write_figures", "write_run"],
        "._runner": ["RunInterrupted", "checkpoint_dir", "run"],
    },
    __all__,
)
