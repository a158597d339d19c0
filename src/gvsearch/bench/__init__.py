"""The benchmarks behind ``gvsearch bench``: the kernel against its targets and baselines."""

from ._bench import (
    TABLE_HEADER,
    BenchRow,
    Target,
    format_row,
    load_warning,
    machine,
    run_benchmarks,
)

__all__ = [
    "TABLE_HEADER",
    "BenchRow",
    "Target",
    "format_row",
    "load_warning",
    "machine",
    "run_benchmarks",
]
