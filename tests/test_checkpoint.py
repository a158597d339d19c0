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
