"""The benchmarks behind ``gvsearch bench``: the kernel against its targets and baselines."""

from ._bench import (
    SPEED_CHANGE,
    TABLE_HEADER,
    BenchRow,
    Target,
    calibration_ms,
    format_row,
    load_warning,
    machine,
    median_row,
    run_benchmarks,
    speed_warning,
)

__all__ = [
    "SPEED_CHANGE",
    "TABLE_HEADER",
    "BenchRow",
    "Target",
    "calibration_ms",
    "format_row",
    "load_warning",
    "machine",
    "median_row",
    "run_benchmarks",
    "speed_warning",
]
