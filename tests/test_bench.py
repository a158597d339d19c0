"""The benchmark code runs (a smoke test: no timing is asserted anywhere)."""

from typer.testing import CliRunner

from gvsearch.bench import TABLE_HEADER, format_row, machine, run_benchmarks
from gvsearch.cli import app


def test_quick_benchmarks_produce_a_table():
    lines = []
    rows = run_benchmarks(repeat=1, quick=True, report=lines.append)
    assert len(rows) == 4 and len(lines) == 4
    assert all(r.median_ms > 0 for r in rows)
    assert rows[0].baseline == "numpy reference" and rows[0].ratio is not None
    assert format_row(rows[0]).startswith("| 2-D pass")
    assert TABLE_HEADER.count("|") == 14
    assert {"cpu", "cores", "numba threads"} <= set(machine())


def test_bench_command_help():
    r = CliRunner().invoke(app, ["bench", "--help"])
    assert r.exit_code == 0 and "--quick" in r.output


def test_a_missing_startup_file_fails_before_benchmarking(tmp_path):
    r = CliRunner().invoke(app, ["bench", "--quick", "--startup", str(tmp_path / "missing.toml")])
    assert r.exit_code == 2 and "scenario file not found" in r.output
    assert "| 2-D pass" not in r.output  # no benchmark ran
