"""Runs: the library runner and the run folder it writes."""

from ._outputs import FIGURES, write_figures, write_run
from ._runner import RunInterrupted, checkpoint_dir, run

__all__ = ["FIGURES", "RunInterrupted", "checkpoint_dir", "run", "write_figures", "write_run"]
