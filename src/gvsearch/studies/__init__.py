"""Parameter sweeps on Dask (or a process pool), their statistics and figures; the
comparison of strategies on one team, and the Monte Carlo check of POS.

The names are imported on first use, so the command line can read the limits in
``_limits`` without importing the sweep machinery (pydantic, the decentralized runs).
"""

from typing import TYPE_CHECKING

from .._lazy import lazy_attributes

if TYPE_CHECKING:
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

__getattr__, __dir__ = lazy_attributes(
    __name__,
    {
        "._compare": ("Comparison", "compare"),
        "._sweep": ("SweepError", "SweepRun", "load_sweep", "read_runs", "sweep"),
        "._targets": ("TargetCheck", "check_targets"),
    },
    __all__,
)
