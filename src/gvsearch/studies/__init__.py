"""Parameter sweeps on Dask (or a process pool), their statistics and figures; the
comparison of strategies on one team, and the Monte Carlo check of POS."""

from ._compare import Comparison, compare
from ._sweep import SweepError, SweepRun, load_sweep, read_runs, sweep
from ._targets import TargetCheck, check_targets

__all__ = [
    "Comparison",
    "SweepError",
    "SweepRun",
    "TargetCheck",
    "check_targets",
    "compare",
    "load_sweep",
    "read_runs",
    "sweep",
]
