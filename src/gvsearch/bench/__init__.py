"""The benchmarks behind ``gvsearch bench``: the kernel against its baselines."""

from ._bench import TABLE_HEADER, BenchRow, format_row, machine, run_benchmarks

__all__ = ["TABLE_HEADER", "BenchRow", "format_row", "machine", "run_benchmarks"]
