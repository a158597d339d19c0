"""`gvsearch sweep`: reproducible, resumable, loss-free studies on Dask."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from gvsearch.cli import app
from gvsearch.studies._sweep import SweepError, SweepRun, execute, load_sweep, read_runs, sweep

SPEC = """
[base]
domain = {{ lower = [0.0, 0.0], upper = [10.0, 10.0], cells = [{cells}, {cells}] }}
density = {{ kind = "random_mixture", components = 2 }}
agents = {{ count = 3, k = [0.5, 0.9], alpha = [0.05, 0.5] }}
strategy = {{ name = "hsds", tolerance = 0.1, target = {target}, max_time = {max_time} }}

[sweep]
replicates = {replicates}
seed = 11

[sweep.grid]
"strategy.name" = ["hsds", "hcds"]
"agents.count" = [2, 3]
"""


def spec(tmp_path, *, cells=30, max_time=60, replicates=2, target=0.2, name="sweep.toml"):
    p = tmp_path / name
    p.write_text(SPEC.format(cells=cells, max_time=max_time, replicates=replicates, target=target))
    return p


def _key(table):
    cols = [
        "run_id",
        "time_to_target",
        "searches_to_target",
        "final_mean_uncertainty",
        "mean_path_length",
    ]
    return table[cols].sort_values("run_id").reset_index(drop=True)


def test_runs_cross_the_grid_with_shared_replicate_seeds(tmp_path):
    runs = load_sweep(spec(tmp_path, replicates=3))
    assert len(runs) == 2 * 2 * 3
    assert len({r.run_id for r in runs}) == len(runs)
    # Replicate r draws the same random parts in every combination (common random numbers).
    by_rep = {}
    for r in runs:
        by_rep.setdefault(r.replicate, set()).add(r.scenario["density"]["seed"])
    assert all(len(s) == 1 for s in by_rep.values())
    again = load_sweep(spec(tmp_path, replicates=3, name="again.toml"))
    assert [r.run_id for r in runs] == [r.run_id for r in again]


def test_bad_sweep_files_name_the_key(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text(
        SPEC.format(cells=30, max_time=60, replicates=2, target=0.2).replace(
            '"agents.count" = [2, 3]', '"control.gian" = [0.5]'
        )
    )
    with pytest.raises(SweepError, match=r"control.gian = 0.5.*control.gian: unknown key"):
        load_sweep(p)
    p.write_text(SPEC.format(cells=30, max_time=60, replicates=0, target=0.2))
    with pytest.raises(SweepError, match=r"sweep\.replicates"):
        load_sweep(p)
    r = CliRunner().invoke(app, ["sweep", str(p), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "sweep.replicates" in r.output
    assert not (tmp_path / "o").exists()


def test_sweep_on_a_local_cluster_is_reproducible_across_worker_counts(tmp_path):
    s = spec(tmp_path)
    one = sweep(s, tmp_path / "one", workers=1)
    two = sweep(s, tmp_path / "two", workers=2)
    assert len(one) == len(two) == 8 and (one["status"] == "ok").all()
    assert _key(one).equals(_key(two))
    for name in ("summary.csv", "comparison.png", "sweep.toml"):
        assert (tmp_path / "two" / name).is_file()
    summary = (tmp_path / "two" / "summary.csv").read_text().splitlines()
    assert summary[0].startswith("strategy.name,agents.count,metric,count,mean,std,ci95_low")


def test_the_fallback_pool_gives_the_same_numbers(tmp_path, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_dask(name, *args, **kwargs):
        if name == "distributed" or name.startswith("distributed."):
            raise ImportError("no dask here")
        return real_import(name, *args, **kwargs)

    s = spec(tmp_path)
    dask = sweep(s, tmp_path / "dask", workers=2)
    monkeypatch.setattr(builtins, "__import__", no_dask)
    pool = sweep(s, tmp_path / "pool", workers=2)
    assert _key(dask).equals(_key(pool))


def test_interrupted_sweep_resumes_with_each_run_once(tmp_path):
    s = spec(tmp_path, replicates=3)

    def stop_after_five(p):
        if p.done == 5:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sweep(s, tmp_path / "out", workers=2, progress=stop_after_five)
    partial = read_runs(tmp_path / "out")
    assert 5 <= len(partial) < 12
    with pytest.raises(SweepError, match="--resume"):
        sweep(s, tmp_path / "out", workers=2)
    seen = []
    table = sweep(s, tmp_path / "out", workers=2, resume=True, progress=seen.append)
    assert seen[-1].skipped == len(partial) and seen[-1].total == 12 - len(partial)
    assert len(table) == 12 and table["run_id"].is_unique
    assert set(table["run_id"]) == {r.run_id for r in load_sweep(s)}


def test_killed_sweep_process_resumes_with_each_run_once(tmp_path):
    s = spec(tmp_path, cells=200, max_time=400, replicates=6, target=0.001)
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-m",
        "gvsearch",
        "sweep",
        str(s),
        "--out",
        str(out),
        "-q",
        "--workers",
        "2",
    ]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not list((out / "runs.parquet").glob("part-*")):
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the client and its whole local cluster
    proc.wait()
    before = len(read_runs(out))
    assert 0 < before < 24
    done = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    table = read_runs(out)
    assert len(table) == 24 and table["run_id"].is_unique


def test_a_killed_worker_loses_and_duplicates_nothing(tmp_path):
    s = spec(tmp_path, cells=80, max_time=150, replicates=5)
    state = {}

    def grab(executor):
        state["client"] = executor.client

    def kill_one(p):
        if p.done == 2 and "killed" not in state:
            pids = state["client"].run(os.getpid)
            victim = sorted(pids.values())[0]
            os.kill(victim, signal.SIGKILL)
            state["killed"] = victim

    table = sweep(s, tmp_path / "out", workers=2, progress=kill_one, on_executor=grab)
    assert "killed" in state
    assert len(table) == 20 and table["run_id"].is_unique
    assert (table["status"] == "ok").all()


def test_a_failing_run_is_recorded_and_the_sweep_goes_on(tmp_path):
    np.save(tmp_path / "good.npy", np.full((20, 20), 0.8))
    p = tmp_path / "files.toml"
    p.write_text("""
[base]
domain = { lower = [0.0, 0.0], upper = [10.0, 10.0], cells = [20, 20] }
density = { kind = "file", path = "good.npy" }
agents = { count = 2 }
strategy = { name = "hcds", target = 0.3 }

[sweep.grid]
"density.path" = ["good.npy", "missing.npy"]
""")
    r = CliRunner().invoke(
        app, ["sweep", str(p), "--out", str(tmp_path / "o"), "-q", "--workers", "1"]
    )
    assert r.exit_code == 1, r.output
    table = read_runs(tmp_path / "o")
    failed = table[table["status"] == "failed"]
    assert len(table) == 2 and len(failed) == 1
    assert "file not found" in failed["error"].iloc[0]


def test_execute_never_raises():
    row = execute(SweepRun("x", {}, 0, 0, {"domain": {"lower": [0, 0]}}))
    assert row["status"] == "failed" and "domain" in row["error"]


def test_the_example_sweep_is_valid():
    runs = load_sweep(Path(__file__).parent.parent / "examples/sweeps/strategies.toml")
    assert len(runs) == 2 * 4 * 10
    assert {r.params["agents.count"] for r in runs} == {2, 4, 8, 16}


def test_an_existing_scheduler_is_used(tmp_path):
    from distributed import LocalCluster

    s = spec(tmp_path)
    with LocalCluster(
        n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        r = CliRunner().invoke(
            app,
            [
                "sweep",
                str(s),
                "--out",
                str(tmp_path / "o"),
                "-q",
                "--scheduler",
                cluster.scheduler_address,
            ],
        )
        assert r.exit_code == 0, r.output
        assert len(cluster.scheduler.task_prefixes) > 0  # the work went through it
    local = sweep(s, tmp_path / "local", workers=1)
    assert _key(read_runs(tmp_path / "o")).equals(_key(local))


def _sweep_in_a_child(path):
    import gvsearch as gv

    try:
        gv.sweep(path, path + ".out")
    except gv.SweepError as exc:
        return str(exc)
    return "no error"


def test_a_sweep_started_inside_a_worker_says_to_guard_the_script(tmp_path):
    import multiprocessing

    path = spec(tmp_path)
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        message = pool.apply(_sweep_in_a_child, (str(path),))
    assert 'if __name__ == "__main__":' in message
    assert not (tmp_path / (path.name + ".out")).exists()
