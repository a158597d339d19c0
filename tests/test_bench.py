"""The benchmark code runs and judges its targets (no timing is asserted anywhere)."""

import pytest
from typer.testing import CliRunner

from gvsearch.bench import (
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
from gvsearch.cli import app


def test_quick_benchmarks_produce_a_table():
    lines = []
    rows = run_benchmarks(repeat=1, quick=True, report=lines.append)
    assert len(rows) == len(lines) == 6
    assert all(r.median_ms > 0 for r in rows)
    masked = next(r for r in rows if r.case.startswith("masked"))
    assert masked.ratio is not None and masked.passed is not None
    # The quick mode skips the slow baselines: no speed-up, no verdict for Lloyd.
    lloyd = rows[-1]
    assert lloyd.ratio is None and lloyd.passed is None
    assert all(line.count("|") == 8 for line in lines)
    assert TABLE_HEADER.splitlines()[0].count("|") == 8
    assert {"cpu", "cores", "numba threads"} <= set(machine())


def test_rows_judge_their_targets_and_print_one_decimal():
    fast = BenchRow("a", 2.0, "numpy", 1.0, Target("speedup", 0.4))
    assert format_row(fast).split("|")[5].strip() == "0.5x" and fast.passed
    slow = BenchRow("b", 50.0, "numpy", 1.0, Target("speedup", 0.4))
    assert "0.02x" in format_row(slow) and "FAIL" in format_row(slow)
    assert BenchRow("c", 4.0, target=Target("ms", 5.0)).passed
    assert BenchRow("d", 6.0, target=Target("ms", 5.0)).passed is False
    assert BenchRow("e", 6.0).passed is None and "| - |" in format_row(BenchRow("e", 6.0))


def test_bench_command_help():
    r = CliRunner().invoke(app, ["bench", "--help"])
    assert r.exit_code == 0 and "--quick" in r.output


def test_a_missing_startup_file_fails_before_benchmarking(tmp_path):
    r = CliRunner().invoke(app, ["bench", "--quick", "--startup", str(tmp_path / "missing.toml")])
    assert r.exit_code == 2 and "scenario file not found" in r.output
    assert "calibration" not in r.output and "| case" not in r.output  # nothing timed


def test_a_busy_core_is_warned_about(monkeypatch):
    monkeypatch.setattr("os.cpu_count", lambda: 2)
    monkeypatch.setattr("os.getloadavg", lambda: (0.6, 0.9, 1.0))
    assert load_warning() is None
    monkeypatch.setattr("os.getloadavg", lambda: (1.4, 1.2, 1.0))
    warning = load_warning()
    assert warning is not None and "load average 1.4 on 2 cores" in warning


def test_a_change_of_the_machine_speed_during_a_bench_is_warned_about():
    assert calibration_ms(repeat=2) > 0
    assert speed_warning(20.0, 20.0 * (1 + SPEED_CHANGE * 0.9)) is None
    assert speed_warning(20.0, 20.0 * (1 - SPEED_CHANGE * 0.9)) is None
    slower = speed_warning(20.0, 30.0)
    assert slower is not None and "20.0 ms before, 30.0 ms after, +50%" in slower
    faster = speed_warning(30.0, 20.0)
    assert faster is not None and "-33%" in faster


def test_the_bench_command_prints_its_calibration_around_the_table(monkeypatch):
    import gvsearch.bench._bench as bench

    calibrations = iter([10.0, 14.0])
    monkeypatch.setattr(bench, "calibration_ms", lambda: next(calibrations))
    monkeypatch.setattr(bench, "run_benchmarks", lambda **kw: kw["report"]("| row |"))
    r = CliRunner().invoke(app, ["bench", "--quick"])
    assert r.exit_code == 0, r.output
    lines = r.output.splitlines()
    table = lines.index("| row |")
    assert lines[table - 3] == "calibration (a fixed workload): 10.00 ms"
    assert lines[table + 1] == "calibration after the table: 14.00 ms"
    assert "speed changed during the bench" in r.output and "+40%" in r.output


def test_rounds_are_judged_by_the_median_of_their_medians():
    runs = [
        BenchRow("a", t, "numpy", b, Target("speedup", 11.0))
        for t, b in ((3.0, 30.0), (1.0, 10.0), (2.0, 25.0))
    ]
    row = median_row(runs)
    # The speed-up is the median of the rounds' (10, 10, 12.5), not 25 / 2 = 12.5 from
    # the medians of different rounds, which would pass.
    assert (row.median_ms, row.baseline_ms, row.ratio) == (2.0, 25.0, 10.0)
    assert row.passed is False and "10.0x" in format_row(row)
    assert row.case == "a (3 rounds: 1.00-3.00 ms)" and row.baseline == "numpy"
    # A round without its baseline (the quick mode's) leaves the ratio blank.
    runs[1] = BenchRow("a", 1.0, "numpy", None, Target("speedup", 9.0))
    assert median_row(runs).ratio is None and median_row(runs).passed is None
    slow = median_row([BenchRow("b", t, target=Target("ms", 5.0)) for t in (4.0, 6.0, 7.0)])
    assert slow.median_ms == 6.0 and slow.passed is False


def test_quick_benchmarks_in_rounds_report_each_round_and_their_medians(monkeypatch):
    import gvsearch.bench._bench as bench

    times = iter(range(1, 100))

    def case(s):
        return BenchRow("case", float(next(times)), target=Target("ms", 2.5))

    # Stand-in cases: the rounds' bookkeeping, not the kernel, is under test here.
    names = ("bench_quadratic", "bench_large_2d", "bench_masked", "bench_3d", "bench_small")
    for name in (*names, "bench_lloyd"):
        monkeypatch.setattr(bench, name, case)
    lines = []
    rows = run_benchmarks(repeat=1, quick=True, rounds=3, report=lines.append)
    assert lines[0] == "| *round 1 of 3* | | | | | | |" and lines[7].startswith("| *round 2")
    assert lines[21] == "| *median of the 3 rounds* | | | | | | |" and len(lines) == 28
    assert all(line.count("|") == 8 for line in lines)
    # Case i took i, i + 6 and i + 12 ms: its median is i + 6, a FAIL against 2.5 ms.
    assert [r.median_ms for r in rows] == [7.0, 8.0, 9.0, 10.0, 11.0, 12.0]
    assert rows[0].case == "case (3 rounds: 1.00-13.00 ms)" and rows[0].passed is False
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="rounds must be a positive integer"):
            run_benchmarks(quick=True, rounds=bad, report=lines.append)


def test_the_bench_command_refuses_zero_rounds():
    r = CliRunner().invoke(app, ["bench", "--quick", "--rounds", "0"])
    assert r.exit_code == 2 and "--rounds" in r.output


def test_the_lloyd_case_times_each_fit_right_after_a_burst_of_passes(monkeypatch):
    import math
    import sys
    import types

    import gvsearch.bench._bench as bench

    calls = []
    real_pass = bench._pass

    def logged_pass(*args, **kwargs):
        run = real_pass(*args, **kwargs)

        def logged():
            calls.append("pass")
            return run()

        return logged

    class KMeans:
        # scikit-learn's interface as the case uses it, with the centres gvsearch finds.
        def __init__(self, *, init, **_):
            self.init = init

        def fit(self, points, sample_weight):
            calls.append("fit")
            grid = bench.Grid.square(10.0, math.isqrt(len(points)))
            team = bench.Team([bench.QuadraticSensor()] * len(self.init))
            phi = sample_weight.reshape(grid.shape)
            ours = bench.evaluate(
                bench.Box(grid), self.init, team, phi, search=False, backend="numba"
            )
            self.cluster_centers_ = ours.centroids
            return self

    cluster = types.ModuleType("sklearn.cluster")
    cluster.KMeans = KMeans  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "sklearn", types.ModuleType("sklearn"))
    monkeypatch.setitem(sys.modules, "sklearn.cluster", cluster)
    monkeypatch.setattr(bench, "_pass", logged_pass)
    settings = bench._Settings(repeat=15, warmup_s=0.0, baselines=True)
    row = bench.bench_lloyd(settings, n_centres=8, cells=32)
    # A warm-up pass, one untimed fit, then three fits, each after a burst of passes:
    # one untimed (the fit before has evicted the grid from the caches), five timed.
    timed = calls[calls.index("fit") + 1 :]
    assert timed == (["pass"] * 6 + ["fit"]) * 3, calls
    assert row.case.endswith("(max Δ 0.0e+00)") and row.baseline_ms is not None
    assert row.ratio is not None and row.ratio > 0 and row.passed is not None
