"""Parameter sweeps on Dask (or a process pool), their statistics and figures."""

from ._sweep import SweepError, SweepRun, load_sweep, read_runs, sweep

__all__ = ["SweepError", "SweepRun", "load_sweep", "read_runs", "sweep"]
