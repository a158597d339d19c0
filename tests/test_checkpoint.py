"""Long runs survive interruption: checkpoints, SIGKILL, SIGINT, resume."""

import dataclasses
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import gvsearch as gv

EXAMPLES = Path(__file__).parent.parent / "examples"
# Every array a result holds: a field added later is compared too.
FIELDS = tuple(
    f.name
    for f in dataclasses.fields(gv.SearchResult)
    if f.name not in ("grid", "sensors", "strategy", "settings")
)


def assert_identical(a: gv.SearchResult, b: gv.SearchResult) -> None:
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.summary() == b.summary()


def long_scenario(tmp_path: Path, strategy: str = "hsds") -> Path:
    text = (EXAMPLES / f"paper_case1_{strategy}.toml").read_text()
    text = text.replace("target = 0.05", "target = 0.0005")
    p = tmp_path / f"long_{strategy}.toml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("strategy", ["hsds", "hcds"])
@pytest.mark.parametrize("stop_at", [0, 7, 40])
def test_restore_continues_exactly(tmp_path, strategy, stop_at):
    sc = gv.load_scenario(EXAMPLES / f"paper_case1_{strategy}.toml")
    sc = gv.scenarios.from_dict(
        {
            **sc.model_dump(mode="json"),
            "domain": {"lower": [0, 0], "upper": [10, 10], "cells": [60, 60]},
        }
    )
    whole = sc.simulation().run()
    first = sc.simulation()
    while not first.done and first.steps < stop_at:
        first.step()
    first.save_checkpoint(tmp_path / "state.npz")
    second = sc.simulation()
    second.restore(tmp_path / "state.npz")
    assert_identical(second.run(), whole)


def test_restore_refuses_another_scenario(tmp_path):
    a = gv.load_scenario(EXAMPLES / "paper_case1_hsds.toml").simulation()
    a.save_checkpoint(tmp_path / "state.npz")
    b = gv.load_scenario(EXAMPLES / "paper_case2_hsds.toml").simulation()
    with pytest.raises(ValueError, match="another scenario"):
        b.restore(tmp_path / "state.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="cannot read checkpoint"):
        b.restore(tmp_path / "junk.npz")


def _cli(*args, **kwargs):
    return subprocess.Popen(
        [sys.executable, "-m", "gvsearch", "run", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


def _wait_for(path: Path, proc, timeout=120.0):
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "no checkpoint appeared"
        time.sleep(0.05)


def test_sigkill_at_a_random_moment_then_resume_is_identical(tmp_path):
    scen = long_scenario(tmp_path)
    ref = tmp_path / "ref"
    assert _cli(str(scen), "--out", str(ref), "-q", "--no-figures").wait() == 0
    out = tmp_path / "out"
    proc = _cli(str(scen), "--out", str(out), "-q", "--no-figures", "--checkpoint-every", "5")
    _wait_for(out.with_name("out.checkpoint") / "state.npz", proc)
    time.sleep(random.Random(os.getpid()).uniform(0.0, 0.4))
    proc.kill()
    proc.communicate()
    if proc.returncode == 0:
        pytest.skip("the run finished before the kill")  # pragma: no cover
    assert not out.exists()  # nothing half-written
    done = _cli("--resume", str(out), "-q", "--no-figures")
    _, stderr = done.communicate(timeout=300)
    assert done.returncode == 0, stderr
    assert not out.with_name("out.checkpoint").exists()
    assert_identical(
        gv.SearchResult.load(out / "result.nc"), gv.SearchResult.load(ref / "result.nc")
    )


def test_sigint_stops_cleanly_and_says_how_to_resume(tmp_path):
    scen = long_scenario(tmp_path)
    out = tmp_path / "out"
    proc = _cli(str(scen), "--out", str(out), "--no-figures", "--checkpoint-every", "3")
    _wait_for(out.with_name("out.checkpoint") / "state.npz", proc)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert f"gvsearch run --resume {out}" in " ".join(stderr.split())
    assert "Traceback" not in stderr
    assert (out.with_name("out.checkpoint") / "state.npz").exists() and not out.exists()
    done = _cli("--resume", str(out), "-q")
    assert done.wait(timeout=300) == 0
    assert (out / "summary.json").exists()


def test_resume_without_checkpoint_is_a_clear_error(tmp_path):
    proc = _cli("--resume", str(tmp_path / "nothing"))
    _, stderr = proc.communicate()
    assert proc.returncode == 2 and "no checkpoint to resume" in stderr


SMALL = """
domain = { lower = [0.0, 0.0], upper = [10.0, 10.0], cells = [24, 24] }
agents = { count = 3, seed = SEED }
strategy = { name = "hsds", target = 0.0001, max_time = 12 }
output = { figures = false }
"""


def small(tmp_path: Path, seed: int = 1, name: str = "small.toml") -> Path:
    p = tmp_path / name
    p.write_text(SMALL.replace("SEED", str(seed)))
    return p


def _interrupt_at(step: int):
    def progress(p):
        if round(p.time) == step:
            os.kill(os.getpid(), signal.SIGINT)

    return progress


def test_a_checkpoint_refuses_a_scenario_that_starts_elsewhere(tmp_path):
    # Same settings, grid and sensors; only where the agents start differs.
    a = gv.load_scenario(small(tmp_path, seed=1))
    b = a.model_copy(update={"agents": a.agents.model_copy(update={"seed": 2})})
    sim = a.simulation()
    sim.step()
    sim.save_checkpoint(tmp_path / "state.npz")
    with pytest.raises(ValueError, match="another scenario"):
        b.simulation().restore(tmp_path / "state.npz")


@pytest.mark.parametrize("damage", ["empty", "no pos", "pos count", "strategy state"])
def test_a_crafted_checkpoint_is_refused_before_use(tmp_path, damage):
    sim = gv.load_scenario(small(tmp_path)).simulation()
    sim.step()
    path = sim.save_checkpoint(tmp_path / "state.npz")
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    if damage == "empty":
        arrays = {}
    elif damage == "no pos":
        del arrays["pos"]
    elif damage == "pos count":
        arrays["pos"] = np.zeros((7, 2))
    else:
        arrays["strategy_extra"] = np.zeros(3)
    np.savez(path, **arrays)
    fresh = gv.load_scenario(small(tmp_path)).simulation()
    with pytest.raises(ValueError, match="checkpoint"):
        fresh.restore(path)


def test_resume_keeps_checkpointing_as_the_run_started(tmp_path):
    scen, out = small(tmp_path), tmp_path / "out"
    state = out.with_name("out.checkpoint") / "state.npz"
    with pytest.raises(gv.runs.RunInterrupted):
        gv.run(scen, out=out, checkpoint_every=2, progress=_interrupt_at(3))

    def crash_at_9(p):
        if round(p.time) == 9:
            raise RuntimeError("power cut")

    with pytest.raises(RuntimeError, match="power cut"):
        gv.run(None, out=out, resume=True, progress=crash_at_9)
    with np.load(state) as data:
        assert int(data["steps"]) == 8  # checkpoints at 4, 6 and 8 after the resume


def test_a_new_run_does_not_take_over_an_interrupted_ones_checkpoint(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(gv.runs.RunInterrupted):
        gv.run(small(tmp_path, seed=1), out=out, checkpoint_every=2, progress=_interrupt_at(3))
    other = small(tmp_path, seed=2, name="other.toml")
    with pytest.raises(FileExistsError, match="interrupted run"):
        gv.run(other, out=out)
    resumed = gv.run(None, out=out, resume=True)
    whole = gv.run(small(tmp_path, seed=1, name="again.toml"))
    assert_identical(resumed, whole)
    with pytest.raises(gv.runs.RunInterrupted):
        gv.run(small(tmp_path, seed=1), out=out, overwrite=True, progress=_interrupt_at(3))
    gv.run(other, out=out, overwrite=True)
    assert not out.with_name("out.checkpoint").exists()
    start = gv.SearchResult.load(out / "result.nc").positions[0]
    np.testing.assert_array_equal(start, gv.load_scenario(other).positions())


def test_a_second_writer_is_refused(tmp_path):
    scen, out = long_scenario(tmp_path), tmp_path / "out"
    first = _cli(str(scen), "--out", str(out), "-q", "--no-figures")
    lock = tmp_path / ".out.lock"
    try:
        _wait_for(lock, first)
        with pytest.raises(gv.OutputBusyError, match=f"being written by process {first.pid}"):
            gv.run(small(tmp_path), out=out)
    finally:
        first.kill()
        first.communicate()
    # The killed writer's lock is stale: the next run takes it over.
    gv.run(small(tmp_path), out=out)
    assert (out / "summary.json").is_file() and not lock.exists()


def test_a_full_disk_keeps_the_earlier_output(tmp_path):
    import resource

    scen, out = small(tmp_path), tmp_path / "out"
    gv.run(scen, out=out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    limit = (out / "result.nc").stat().st_size // 2

    def small_files():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    proc = _cli(str(scen), "--out", str(out), "-q", "--overwrite", preexec_fn=small_files)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 1, stderr  # not -11: no segmentation fault
    assert "could not write" in stderr and "File too large" in stderr
    assert "Traceback" not in stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "small.toml"]


def test_a_killed_writers_partial_folder_is_removed_by_the_next_run(tmp_path):
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    )
    left = tmp_path / f".out.{int(dead.stdout)}.k1ll3d.partial"
    left.mkdir()
    (left / "result.nc").write_bytes(b"half")
    gv.run(small(tmp_path), out=tmp_path / "out")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "small.toml"]
