"""The figure helper of ``gvsearch run``: the same PNGs as drawing in-process, and every
way the helper can fail leaves the run's folder as the in-process drawing would."""

import contextlib
import gc
import os
import signal
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import gvsearch as gv
from gvsearch._io import MANIFEST, read_manifest
from gvsearch.cli import app
from gvsearch.runs import _figure_process as fp
from gvsearch.runs._outputs import FIGURES, write_figures, write_run

EXAMPLE = Path(__file__).parent.parent / "examples" / "paper_case1_hcds.toml"
runner = CliRunner()
WARM_HERE = fp._warm_here


@pytest.fixture(autouse=True)
def helper_even_here(monkeypatch):
    """The helper draws these tests' runs, though this process has run and drawn before."""
    monkeypatch.setattr(fp, "_warm_here", lambda: False)


@pytest.fixture
def helpers(monkeypatch):
    """The processes of the helpers started during the test, in order."""
    started = []

    class Recorded(fp.FigureProcess):
        def __init__(self):
            super().__init__()
            started.append(self._proc)

    monkeypatch.setattr(fp, "FigureProcess", Recorded)
    return started


@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    text = EXAMPLE.read_text().replace("cells = [200, 200]", "cells = [60, 60]")
    path = tmp_path_factory.mktemp("scenario") / "case1.toml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def reference(scenario, tmp_path_factory):
    """The figures drawn in this process, without any helper."""
    folder = tmp_path_factory.mktemp("reference")
    write_figures(gv.load_scenario(scenario).simulation().run(), folder)
    return {n: (folder / n).read_bytes() for n in FIGURES}


def run(scenario, out, *args):
    r = runner.invoke(app, ["run", str(scenario), "--out", str(out), "-q", *args])
    assert r.exit_code == 0, r.output
    return r


def assert_figures_as_reference(out, reference):
    for name, png in reference.items():
        assert (out / name).read_bytes() == png, name
    # Nothing of the helper's own left behind, and the manifest lists only the outputs.
    assert not [p for p in out.iterdir() if p.name.startswith(".") and p.name != MANIFEST]
    assert set(read_manifest(out)["files"]) == {p.name for p in out.iterdir()} - {MANIFEST}


def test_helper_draws_the_same_figures(scenario, reference, tmp_path, monkeypatch):
    started = []
    monkeypatch.setattr(fp, "_standard", lambda res, f=fp._standard: started.append(1) or f(res))
    run(scenario, tmp_path / "out")
    assert started  # the helper was handed the run, not bypassed
    assert_figures_as_reference(tmp_path / "out", reference)


def test_switched_off_by_the_environment(scenario, reference, tmp_path, monkeypatch):
    monkeypatch.setenv(fp.ENV, "0")
    monkeypatch.setattr(fp, "FigureProcess", None)  # would raise if constructed
    run(scenario, tmp_path / "out")
    assert_figures_as_reference(tmp_path / "out", reference)


# Helpers that fail each their own way: exit with an error after writing half a figure
# and a temporary file; claim figures they did not write; die at once; never start.
BROKEN = {
    "fails": (
        "import sys, pathlib; d = pathlib.Path(sys.stdin.readline().strip()); "
        "(d / 'phi.png').write_bytes(b'half'); (d / '.phi.x.tmp.png').write_bytes(b''); "
        "print('Traceback ...', file=sys.stderr); print('OSError: no fonts', file=sys.stderr); "
        "sys.exit(3)"
    ),
    "lies": 'import sys; sys.stdin.readline(); print(\'["phi.png", "trajectories.png"]\')',
    "dies": "import os; os._exit(0)",
    # The second of the two drawing processes fails: its error reaches the command.
    "half": (
        f"import sys; sys.path.insert(0, {str(Path(fp.__file__).parents[2])!r}); "
        "from gvsearch.runs import _outputs, _figure_process; "
        "real = _outputs.write_figures\n"
        "def broken(result, folder, *, names, standard):\n"
        "    if 'uncertainty.png' in names: raise ValueError('no ink')\n"
        "    return real(result, folder, names=names, standard=standard)\n"
        "_outputs.write_figures = broken; _figure_process.serve()"
    ),
}
# What the command's warning says of each.
WHY = {
    "fails": "exited with status 3 (OSError: no fonts)",
    "lies": "named figures it did not write",
    "dies": "gave no list of the figures it drew",
    "half": "the second drawing process failed: ValueError: no ink",
    "no-interpreter": "could not start",
}


@pytest.mark.parametrize("how", [*BROKEN, "no-interpreter"])
def test_a_broken_helper_leaves_the_figures_to_this_process(
    how, scenario, reference, tmp_path, monkeypatch
):
    if how == "no-interpreter":
        monkeypatch.setattr(fp.sys, "executable", str(tmp_path / "no-python"))
    else:
        monkeypatch.setattr(fp, "_CHILD", BROKEN[how])
    r = run(scenario, tmp_path / "out")
    assert_figures_as_reference(tmp_path / "out", reference)
    assert "the figure helper failed" in r.output and WHY[how] in " ".join(r.output.split())


def test_a_large_result_is_drawn_here(scenario, reference, tmp_path, monkeypatch):
    sent = []
    monkeypatch.setattr(fp, "MAX_SNAPSHOT_BYTES", 1000)
    monkeypatch.setattr(fp.pickle, "dump", lambda *a, **k: sent.append(1))
    run(scenario, tmp_path / "out")
    assert not sent
    assert_figures_as_reference(tmp_path / "out", reference)


def test_a_result_that_does_not_pickle_is_drawn_here(tmp_path):
    # A custom sensor's lambda cannot be pickled for the helper.
    sensor = gv.CustomSensor(lambda r2: 0.9 / (1 + r2), lambda r2: -0.9 / (1 + r2) ** 2)
    grid = gv.Grid([0, 0], [4, 4], (20, 20))
    res = gv.simulate(
        grid,
        [[1.0, 1.0], [3.0, 2.0]],
        [sensor, gv.GaussianSensor(k=0.8, alpha=0.2)],
        np.ones(grid.shape),
        max_time=3,
        backend="numpy",
    )
    with fp.drawing_in_background():
        write_run(res, None, tmp_path / "out")
    names = {p.name for p in (tmp_path / "out").iterdir()}
    assert set(FIGURES) <= names and not [n for n in names if n.startswith(".figures")]


def test_an_error_computing_the_partitions_is_the_runs_own(
    scenario, tmp_path, monkeypatch, helpers
):
    # Ctrl-C inside the kernel comes out of numba as a SystemError: it must stop the
    # run, as it would with the figures drawn in this process, not be taken for a
    # helper failure and drawn around.
    def interrupted(result):
        raise SystemError("<numba kernel> returned a result with an exception set")

    monkeypatch.setattr(fp, "_standard", interrupted)
    res = gv.load_scenario(scenario).simulation().run()
    with pytest.raises(SystemError, match="exception set"), fp.drawing_in_background():
        write_run(res, None, tmp_path / "out")
    assert helpers[0].returncode is not None
    assert list(tmp_path.iterdir()) == []


def test_a_failed_run_stops_the_helper_and_leaves_nothing(
    scenario, tmp_path, monkeypatch, helpers
):
    def no_disk(self, path):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(gv.SearchResult, "save", no_disk)
    res = gv.load_scenario(scenario).simulation().run()
    with pytest.raises(OSError, match="No space"), fp.drawing_in_background():
        write_run(res, None, tmp_path / "out")
    (proc,) = helpers
    assert proc.returncode is not None  # stopped, not left drawing
    assert list(tmp_path.iterdir()) == []  # no OUT, no temporary folder recreated


def test_an_unused_helper_is_stopped(helpers):
    with fp.drawing_in_background():
        pass
    assert helpers[0].returncode is not None


@pytest.mark.parametrize(
    ("argv", "starts"),
    [
        (["run", "s.toml", "--out", "o"], True),
        (["run", "s.toml", "--out", "o", "--no-figures"], False),
        (["run", "--help"], False),
        (["sweep", "s.toml"], False),
        ([], False),
    ],
)
def test_the_script_starts_the_helper_only_for_a_run_with_figures(argv, starts, monkeypatch):
    made = []
    monkeypatch.setattr(fp, "FigureProcess", lambda: made.append(1) or "helper")
    monkeypatch.setattr(fp, "_early", None)
    fp.start_early(argv)
    assert bool(made) == starts and (fp._early == "helper") == starts


def test_an_early_helper_is_stopped_when_the_run_needs_no_figures():
    fp.start_early(["run", "s.toml"])
    proc = fp._early._proc
    with fp.drawing_in_background(enabled=False):
        pass
    assert fp._early is None and proc.returncode is not None


def test_the_helper_misses_ctrl_c_and_leaves_when_the_command_does():
    proc = fp.FigureProcess()._proc
    # Its own session: the terminal's Ctrl-C reaches the command (which keeps a
    # checkpoint), not the helper.
    assert os.getsid(proc.pid) != os.getsid(0)
    proc.stdin.close()  # the command ended without asking for figures
    assert proc.wait(timeout=60) == 1
    # (matplotlib may say it builds its font cache, on a machine's first import)
    assert b"Traceback" not in proc.stderr.read()


def test_write_figures_writes_the_names_asked_for(scenario, reference, tmp_path):
    res = gv.load_scenario(scenario).simulation().run()
    written = write_figures(res, tmp_path, names="phi.png")
    assert written == [tmp_path / "phi.png"] and [p.name for p in tmp_path.iterdir()] == [
        "phi.png"
    ]
    assert (tmp_path / "phi.png").read_bytes() == reference["phi.png"]
    with pytest.raises(ValueError, match=r"names must be among .*'phi\.svg'"):
        write_figures(res, tmp_path, names=["phi.svg"])


def test_labels_at_keeps_the_last_partition_but_hands_out_copies(scenario):
    res = gv.load_scenario(scenario).simulation().run()
    pos = res.snapshot_positions(-1)
    first = res.labels_at(pos)
    first[:] = 7
    again = res.labels_at(pos)
    assert not np.all(again == 7)
    moved = res.labels_at(pos + 0.5)
    assert not np.array_equal(moved, again)
    with pytest.raises(ValueError, match="snapshot 99 out of range"):
        res.snapshot_positions(99)


def test_plot_partition_takes_standard_labels_of_the_grid_only(scenario):
    from gvsearch.figures import plot_partition

    res = gv.load_scenario(scenario).simulation().run()
    with pytest.raises(ValueError, match=r"standard must be a bool or labels of shape \(60, 60\)"):
        plot_partition(res.grid, res.positions[-1], res.sensors, standard=np.zeros((3, 3)))


# A helper that forks as _draw does; both processes say they started (a file named by
# their pid), then "draw" for a minute and would write a figure into the folder they
# were handed, recreating it as atomic_write does.
SLOW = (
    "import os, sys, time, pathlib; d = pathlib.Path(sys.stdin.readline().strip()); "
    "os.fork(); (d / f'{os.getpid()}.pid').write_text(''); time.sleep(60); "
    "d.mkdir(parents=True, exist_ok=True); (d / 'phi.png').write_bytes(b'late')"
)


def _alive(pid):
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.skipif(sys.platform != "linux", reason="the helper forks on Linux only")
@pytest.mark.parametrize("when", ["writing", "waiting"])
def test_an_interrupted_run_stops_the_helper_and_the_half_it_forked(
    when, scenario, tmp_path, monkeypatch, helpers
):
    """Ctrl-C while the other files are written, or while the command waits for the
    figures: neither of the helper's processes is left drawing into the removed folder."""
    pids = []

    def started(own):
        deadline = time.monotonic() + 60
        while len(list(own.glob("*.pid"))) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        pids.extend(int(p.stem) for p in own.glob("*.pid"))

    def interrupted_save(self, path):
        started(next(Path(path).parent.glob(".figures-*")))
        raise KeyboardInterrupt

    waiting = threading.Event()

    def answer(proc, own, real=fp._answer):
        waiting.set()
        return real(proc, own)

    def ctrl_c():  # the terminal's SIGINT, once the command waits for the figures
        waiting.wait(60)
        started(next((tmp_path).glob(".out.*/.figures-*")))
        time.sleep(0.2)
        os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(fp, "_CHILD", SLOW)
    res = gv.load_scenario(scenario).simulation().run()
    if when == "writing":
        monkeypatch.setattr(gv.SearchResult, "save", interrupted_save)
    else:
        monkeypatch.setattr(fp, "_answer", answer)
        threading.Thread(target=ctrl_c, daemon=True).start()
    try:
        t0 = time.monotonic()
        with pytest.raises(KeyboardInterrupt), fp.drawing_in_background():
            write_run(res, None, tmp_path / "out")
        (proc,) = helpers
        assert proc.returncode is not None
        assert time.monotonic() - t0 < 30  # the forked half was not waited for
        assert len(pids) == 2 and not [p for p in pids if _alive(p)]
        assert list(tmp_path.iterdir()) == []
    finally:
        for p in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(p, signal.SIGKILL)


def test_the_script_stops_its_early_helper_on_a_bad_command_line(monkeypatch, helpers):
    monkeypatch.setattr(fp, "_early", None)
    monkeypatch.setattr(sys, "argv", ["gvsearch", "run", "--no-such-option"])
    # The script's gc settings are for its own short process, not for this test run:
    # rarer full collections left a failed dask Client's garbage to a later test.
    monkeypatch.setattr(gc, "set_threshold", lambda *args: None)
    monkeypatch.setattr(gc, "freeze", lambda: None)
    from gvsearch.cli import main

    with pytest.raises(SystemExit) as exc:
        main()
    assert exc.value.code == 2
    (proc,) = helpers
    assert proc.returncode is not None  # not left to notice the command's end itself
    assert fp._early is None


def test_a_process_that_has_run_before_draws_its_run_itself(
    scenario, reference, tmp_path, monkeypatch
):
    # The in-process command line (tests, a notebook): numba and matplotlib are loaded,
    # and a helper would be slower to start than the drawing here. The script's early
    # helper is still used (start_early, before the script's own imports).
    monkeypatch.setattr(fp, "_warm_here", WARM_HERE)
    assert "numba" in sys.modules  # the reference ran in this process

    monkeypatch.setattr(fp, "FigureProcess", None)  # would raise if constructed
    run(scenario, tmp_path / "out")
    assert_figures_as_reference(tmp_path / "out", reference)


# ------------------------------------------------- several runs' figures drawn aside


def _compare(scenario, out, **kw):
    from gvsearch.studies._compare import compare

    return compare(scenario, out, strategies=["hcds", "lawnmower"], speed=0.5, horizon=20, **kw)


def _files(folder):
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


@pytest.fixture
def forks(monkeypatch):
    """The pids of the copies this process forked during the test."""
    pids = []
    real = os.fork

    def fork():
        pid = real()
        if pid:
            pids.append(pid)
        return pid

    monkeypatch.setattr(fp.os, "fork", fork)
    return pids


@pytest.fixture
def staged(monkeypatch):
    """The staging folders the test's FiguresAside made."""
    made = []
    real = fp.tempfile.mkdtemp

    def mkdtemp(**kw):
        path = real(**kw)
        if kw.get("prefix") == "gvsearch-figures-":
            made.append(Path(path))
        return path

    monkeypatch.setattr(fp.tempfile, "mkdtemp", mkdtemp)
    return made


def _in_copies_only(monkeypatch, action):
    """write_figures that runs ``action()`` first in a forked copy of this process."""
    from gvsearch.runs import _outputs

    parent, real = os.getpid(), _outputs.write_figures

    def write(*args, **kw):
        if os.getpid() != parent:
            action()
        return real(*args, **kw)

    monkeypatch.setattr(_outputs, "write_figures", write)


@pytest.mark.skipif(sys.platform != "linux", reason="copies are forked on Linux only")
def test_compare_draws_aside_the_same_files(scenario, tmp_path, monkeypatch, forks, staged):
    monkeypatch.setenv(fp.ENV, "0")
    _compare(scenario, tmp_path / "here")
    assert forks == []
    monkeypatch.delenv(fp.ENV)
    _compare(scenario, tmp_path / "aside")
    assert len(forks) == 2 and not [p for p in forks if _alive(p)]
    assert _files(tmp_path / "aside") == _files(tmp_path / "here")
    assert len(staged) == 1 and not staged[0].exists()


@pytest.mark.skipif(sys.platform != "linux", reason="copies are forked on Linux only")
def test_a_failed_copy_leaves_its_figures_to_this_process(
    scenario, tmp_path, monkeypatch, forks, staged
):
    monkeypatch.setenv(fp.ENV, "0")
    _compare(scenario, tmp_path / "here")
    monkeypatch.delenv(fp.ENV)

    def fail():
        raise RuntimeError("no fonts")

    _in_copies_only(monkeypatch, fail)
    with pytest.warns(fp.FigureHelperWarning, match="RuntimeError: no fonts") as caught:
        _compare(scenario, tmp_path / "aside")
    assert len(caught) == 2 and len(forks) == 2
    assert _files(tmp_path / "aside") == _files(tmp_path / "here")
    assert not staged[0].exists()


@pytest.mark.skipif(sys.platform != "linux", reason="copies are forked on Linux only")
def test_an_interrupted_compare_leaves_no_copy_drawing(
    scenario, tmp_path, monkeypatch, forks, staged
):
    # Ctrl-C once the second strategy has run: the first one's copy is still drawing.
    _in_copies_only(monkeypatch, lambda: time.sleep(60))

    def progress(line):
        if line.startswith("lawnmower"):
            raise KeyboardInterrupt

    t0 = time.monotonic()
    with pytest.raises(KeyboardInterrupt):
        _compare(scenario, tmp_path / "cmp", progress=progress)
    assert time.monotonic() - t0 < 30  # the copies were not waited for
    assert len(forks) == 2 and not [p for p in forks if _alive(p)]
    assert not staged[0].exists() and list(tmp_path.iterdir()) == []


@pytest.mark.skipif(sys.platform != "linux", reason="copies are forked on Linux only")
@pytest.mark.parametrize("broken", ["fork", "mkdtemp"])
def test_a_copy_that_cannot_start_leaves_the_figures_to_this_process(
    scenario, tmp_path, monkeypatch, broken
):
    # No process left to fork (EAGAIN), or no staging folder: the comparison is still
    # written, with the figures drawn here, and no descriptor is left open.
    monkeypatch.setenv(fp.ENV, "0")
    _compare(scenario, tmp_path / "here")
    monkeypatch.delenv(fp.ENV)

    real = fp.tempfile.mkdtemp

    def fail(*args, **kw):
        if broken == "fork" or kw.get("prefix") == "gvsearch-figures-":
            raise BlockingIOError(11, "Resource temporarily unavailable")
        return real(*args, **kw)

    monkeypatch.setattr(fp.os if broken == "fork" else fp.tempfile, broken, fail)
    before = sorted(os.listdir("/proc/self/fd"))
    with pytest.warns(fp.FigureHelperWarning, match="could not start") as caught:
        _compare(scenario, tmp_path / "aside")
    assert len(caught) == 1
    assert sorted(os.listdir("/proc/self/fd")) == before
    assert _files(tmp_path / "aside") == _files(tmp_path / "here")


@pytest.mark.skipif(sys.platform != "linux", reason="copies are forked on Linux only")
def test_copies_answer_on_descriptors_past_select_s_range(scenario, tmp_path, forks):
    # A process with over a thousand files open: the copies' pipes are numbered past 1023.
    held = []
    try:
        with contextlib.suppress(OSError):
            held = [os.open(os.devnull, os.O_RDONLY) for _ in range(1100)]
        if max(held, default=0) < 1024:
            pytest.skip("cannot open enough files")
        _compare(scenario, tmp_path / "cmp")
    finally:
        for fd in held:
            os.close(fd)
    assert len(forks) == 2 and (tmp_path / "cmp" / "hcds" / "phi.png").is_file()


@pytest.mark.skipif(sys.platform != "linux", reason="copies are forked on Linux only")
def test_ctrl_c_right_after_a_fork_leaves_no_copy_drawing(
    scenario, tmp_path, monkeypatch, forks, staged
):
    # Ctrl-C landing as fork returns, before the copy is recorded: the copy is stopped too.
    _in_copies_only(monkeypatch, lambda: time.sleep(60))
    real = fp._fork_drawing

    def fork_drawing(draw):
        answer = real(draw)
        os.kill(os.getpid(), signal.SIGINT)
        return answer

    monkeypatch.setattr(fp, "_fork_drawing", fork_drawing)
    with pytest.raises(KeyboardInterrupt):
        _compare(scenario, tmp_path / "cmp")
    assert len(forks) == 1 and not _alive(forks[0])
    time.sleep(0.2)
    assert not staged[0].exists() and list(tmp_path.iterdir()) == []


@pytest.mark.skipif(sys.platform != "linux", reason="copies are forked on Linux only")
def test_a_copy_s_warnings_reach_this_process(scenario, tmp_path, monkeypatch, forks):
    # matplotlib's warnings, say: a caller that records its warnings sees them as if
    # the figures were drawn here, though a forked copy drew them.
    _in_copies_only(monkeypatch, lambda: warnings.warn("drawn aside", UserWarning, stacklevel=1))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _compare(scenario, tmp_path / "cmp")
    assert len(forks) == 2
    aside = [w for w in caught if str(w.message) == "drawn aside"]
    assert len(aside) == 2 and all(w.category is UserWarning for w in aside)
