"""`gvsearch sweep`: reproducible, resumable, loss-free studies on Dask."""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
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


SEEDED = """
[base]
domain = {{ lower = [0.0, 0.0], upper = [10.0, 10.0], cells = [20, 20] }}
density = {density}
agents = {agents}
strategy = {{ name = "hsds", tolerance = 0.1, target = 0.3, max_time = 20 }}

[sweep]
replicates = {replicates}

[sweep.grid]
{grid}
"""


def seeded(tmp_path, *, density, agents, grid, replicates):
    p = tmp_path / "seeded.toml"
    p.write_text(SEEDED.format(density=density, agents=agents, grid=grid, replicates=replicates))
    return p


def test_seeds_in_the_grid_win_and_every_run_has_its_own_key(tmp_path):
    p = seeded(
        tmp_path,
        density='{ kind = "random_mixture", components = 2 }',
        agents="{ count = 2 }",
        grid='"agents.seed" = [1, 2, 3]\n"density.seed" = [10, 20]',
        replicates=2,
    )
    runs = load_sweep(p)
    assert len(runs) == 12 and len({r.run_id for r in runs}) == 12
    for r in runs:
        assert r.scenario["agents"] == load_sweep(p)[runs.index(r)].scenario["agents"]
        assert r.seed == r.params["agents.seed"] and r.density_seed == r.params["density.seed"]
        assert r.scenario["density"]["seed"] == r.params["density.seed"]
    # The agents that ran are the ones seed 1, 2 or 3 draws.
    positions = {r.seed: r.scenario["agents"][0]["position"] for r in runs}
    assert len(set(map(tuple, positions.values()))) == 3
    table = sweep(p, tmp_path / "out", workers=1)
    assert len(table) == 12 and table["run_id"].is_unique
    assert sorted(zip(table["seed"], table["density_seed"])) == sorted(
        (r.seed, r.density_seed) for r in runs
    )
    summary = pd.read_csv(tmp_path / "out" / "summary.csv")
    counts = summary[summary["metric"] == "final_mean_uncertainty"]["count"]
    assert len(counts) == 6 and (counts == 2).all()


def test_replicates_of_a_base_without_randomness_are_all_kept(tmp_path):
    p = seeded(
        tmp_path,
        density='{ kind = "uniform" }',
        agents='[{ position = [2.0, 2.0], sensor = { kind = "gaussian", k = 0.8, alpha = 0.1 } }]',
        grid="",
        replicates=5,
    )
    runs = load_sweep(p)
    assert [r.replicate for r in runs] == [0, 1, 2, 3, 4]
    assert len({r.run_id for r in runs}) == 5 and all(r.seed is None for r in runs)
    table = sweep(p, tmp_path / "out", workers=1)
    assert sorted(table["replicate"]) == [0, 1, 2, 3, 4]


def test_a_value_listed_twice_is_an_error(tmp_path):
    p = seeded(
        tmp_path,
        density='{ kind = "uniform" }',
        agents="{ count = 2 }",
        grid='"agents.count" = [2, 3, 2]',
        replicates=1,
    )
    with pytest.raises(SweepError, match=r"agents.count.*2 is listed more than once"):
        load_sweep(p)


def test_a_huge_sweep_is_refused_before_it_is_built(tmp_path):
    p = seeded(
        tmp_path,
        density='{ kind = "uniform" }',
        agents="{ count = 2 }",
        grid='"agents.count" = [2, 3]',
        replicates="1e9",
    )
    with pytest.raises(SweepError, match=r"2,000,000,000 runs.*--max-runs"):
        load_sweep(p)
    r = CliRunner().invoke(app, ["sweep", str(p), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "--max-runs" in r.output and not (tmp_path / "o").exists()


def test_duplicate_rows_on_disk_count_once(tmp_path):
    s = spec(tmp_path, cells=20, max_time=20, replicates=1)
    sweep(s, tmp_path / "out", workers=1)
    parts = sorted((tmp_path / "out" / "runs.parquet").glob("part-*.parquet"))
    for i, part in enumerate(parts):  # what two writers appending the same runs leave
        shutil.copy(part, part.with_name(f"part-9999{i}-copy.parquet"))
    assert len(read_runs(tmp_path / "out")) == 4
    table = sweep(s, tmp_path / "out", workers=1, resume=True)
    assert len(table) == 4 and table["run_id"].is_unique
    summary = pd.read_csv(tmp_path / "out" / "summary.csv")
    assert (summary[summary["metric"] == "final_mean_uncertainty"]["count"] == 1).all()


def test_a_truncated_part_is_set_aside_and_its_runs_run_again(tmp_path):
    s = spec(tmp_path, cells=20, max_time=20, replicates=1)
    sweep(s, tmp_path / "out", workers=1)
    folder = tmp_path / "out" / "runs.parquet"
    part = sorted(folder.glob("part-*.parquet"))[0]
    lost = len(pd.read_parquet(part))
    part.write_bytes(part.read_bytes()[:100])
    r = CliRunner().invoke(
        app, ["sweep", str(s), "--out", str(tmp_path / "out"), "--resume", "-q"]
    )
    assert r.exit_code == 0, r.output
    assert "cannot be read" in r.output and "run again" in r.output
    assert (folder / (part.name + ".damaged")).is_file()
    table = read_runs(tmp_path / "out")
    assert len(table) == 4 and table["run_id"].is_unique and (table["status"] == "ok").all()
    assert lost >= 1


def test_a_folder_with_the_users_files_is_refused(tmp_path):
    s = spec(tmp_path, cells=20, max_time=20, replicates=1)
    out = tmp_path / "mine"
    out.mkdir()
    (out / "summary.csv").write_text("my own summary\n")
    r = CliRunner().invoke(app, ["sweep", str(s), "--out", str(out), "-q"])
    assert r.exit_code == 1 and "did not write" in r.output
    assert [p.name for p in out.iterdir()] == ["summary.csv"]
    assert (out / "summary.csv").read_text() == "my own summary\n"


def test_a_second_writer_is_refused(tmp_path):
    s = spec(tmp_path, cells=20, max_time=20, replicates=1)
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (tmp_path / ".out.lock").write_text(f"{child.pid}\n")
        r = CliRunner().invoke(app, ["sweep", str(s), "--out", str(tmp_path / "out"), "-q"])
        assert r.exit_code == 1 and f"being written by process {child.pid}" in r.output
    finally:
        child.kill()
        child.wait()
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:1", "not an address::"])
def test_a_bad_scheduler_is_a_clear_error(tmp_path, address):
    s = spec(tmp_path, cells=20, max_time=20, replicates=1)
    r = CliRunner().invoke(
        app, ["sweep", str(s), "--out", str(tmp_path / "o"), "-q", "--scheduler", address]
    )
    assert r.exit_code == 2 and "--scheduler" in r.output and "cannot connect" in r.output
    assert not (tmp_path / "o").exists()


def test_the_local_cluster_serves_no_http(tmp_path):
    import psutil

    def listening() -> set[int]:
        conns = psutil.Process().net_connections(kind="tcp")
        return {c.laddr.port for c in conns if c.status == psutil.CONN_LISTEN}

    before = listening()
    seen = {}

    def look(submit_all):
        client = submit_all.client
        comms = [client.scheduler.address, *(n.address for n in client.cluster.workers.values())]
        seen["comms"] = {int(a.rsplit(":", 1)[1]) for a in comms}
        seen["ports"] = listening() - before

    sweep(
        spec(tmp_path, cells=20, max_time=20, replicates=1),
        tmp_path / "o",
        workers=1,
        on_executor=look,
    )
    # This process hosts the scheduler and the nannies: their comm ports are all it
    # listens on (no HTTP server, on 8787 or elsewhere).
    assert seen["ports"] == seen["comms"] and 8787 not in seen["ports"]


def test_sweep_figure_labels_are_readable_and_censored_groups_marked():
    import matplotlib

    matplotlib.use("Agg")
    import pandas as pd

    from gvsearch.studies._stats import param_label, plot_comparison

    assert param_label("agents.count") == "team size"
    assert param_label("control.slow_radius") == "slow radius"
    rows = []
    for strat, reached in (("hsds", 3), ("hcds", 5)):
        for n in (2, 4, 8, 16):
            rows.append(
                {
                    "agents.count": n,
                    "strategy.name": strat,
                    "metric": "time_to_target",
                    "count": 5,
                    "mean": 10.0 / n,
                    "ci95_low": 9.0 / n,
                    "ci95_high": 11.0 / n,
                    "reached": reached if n == 2 else 5,
                }
            )
    import matplotlib.pyplot as plt

    _, ax = plt.subplots()
    plot_comparison(pd.DataFrame(rows), ["agents.count", "strategy.name"], ax=ax)
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    assert texts == ["HCDS", "HSDS (reached in 18 of 20)"]
    assert ax.get_xscale() == "log" and ax.get_xlabel() == "team size"
    plt.close("all")


@pytest.mark.parametrize(("backend", "compiles"), [("numba", True), ("numpy", False)])
def test_the_kernel_is_compiled_ahead_of_the_workers_only_for_numba_runs(
    tmp_path, monkeypatch, backend, compiles
):
    """On a cold cache a sweep compiles the numba kernel once before its workers start:
    not for runs that all use the numpy backend, which would pay for it (about 15 s)
    and never call it."""
    from gvsearch.core import _backends, _numba_backend
    from gvsearch.studies import _sweep

    called = []
    monkeypatch.setattr(_numba_backend, "compile_for_workers", lambda: called.append(1))
    monkeypatch.setattr(_backends, "_numba_importable", lambda: True)

    class Started(Exception):
        pass

    def executor(*args):
        raise Started  # where the workers would start: the compilation is behind

    monkeypatch.setattr(_sweep, "_executor", executor)
    s = spec(tmp_path)
    s.write_text(s.read_text().replace("[base]", f'[base]\nbackend = "{backend}"'))
    with pytest.raises(Started):
        sweep(s, tmp_path / "out", workers=1)
    assert bool(called) is compiles


def test_a_sweep_interrupted_before_its_first_run_says_nothing_was_written(tmp_path, monkeypatch):
    from gvsearch.studies import _sweep

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt  # as Ctrl-C while the kernel compiles ahead of the workers

    monkeypatch.setattr(_sweep, "sweep", interrupted)
    out = tmp_path / "o"
    r = CliRunner().invoke(app, ["sweep", str(spec(tmp_path)), "--out", str(out)])
    assert r.exit_code == 130
    assert "nothing was written" in r.output and "--resume" not in r.output
    assert not out.exists()
