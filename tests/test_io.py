"""Atomic writes: a failing writer leaves neither a partial file nor a partial folder."""

import json
import os
import subprocess
import sys

import pytest

from gvsearch._io import (
    MANIFEST,
    OutputBusyError,
    OutputError,
    atomic_directory,
    atomic_text,
    atomic_write,
    finite_json,
    output_lock,
    prepare_output,
    read_manifest,
)


def test_failed_write_leaves_the_old_file_untouched(tmp_path):
    target = tmp_path / "a.txt"
    atomic_text(target, "old")

    def broken(tmp):
        tmp.write_text("half")
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError):
        atomic_write(target, broken)
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_failed_directory_leaves_nothing(tmp_path):
    with pytest.raises(RuntimeError), atomic_directory(tmp_path / "out") as tmp:
        (tmp / "x.txt").write_text("partial")
        raise RuntimeError("stop")
    assert list(tmp_path.iterdir()) == []


def test_directory_replaces_only_when_asked(tmp_path):
    out = tmp_path / "out"
    with atomic_directory(out) as tmp:
        (tmp / "a").write_text("1")
    with pytest.raises(FileExistsError, match="--overwrite"), atomic_directory(out):
        pass
    with atomic_directory(out, overwrite=True) as tmp:
        (tmp / "b").write_text("2")
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST, "b"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def _written(path, kind="run", files=("a.txt",)):
    with atomic_directory(path, kind=kind) as tmp:
        for name in files:
            (tmp / name).write_text(name)
    return path


def test_the_manifest_lists_what_was_written(tmp_path):
    out = _written(tmp_path / "out", files=("a.txt", "b.txt"))
    assert read_manifest(out) == {"kind": "run", "files": ["a.txt", "b.txt"]}


def test_replacing_keeps_the_files_gvsearch_did_not_write(tmp_path):
    out = _written(tmp_path / "out", files=("a.txt", "old.txt"))
    (out / "notes.md").write_text("mine")
    (out / "sub").mkdir()
    (out / "sub" / "data.csv").write_text("mine too")
    prepare_output(out, overwrite=True, kind="run")
    with atomic_directory(out, overwrite=True, kind="run") as tmp:
        (tmp / "a.txt").write_text("new")
    assert (out / "a.txt").read_text() == "new"
    assert not (out / "old.txt").exists()
    assert (out / "notes.md").read_text() == "mine"
    assert (out / "sub" / "data.csv").read_text() == "mine too"
    assert read_manifest(out)["files"] == ["a.txt"]


def test_a_user_file_the_new_output_would_replace_is_refused(tmp_path):
    out = _written(tmp_path / "out", files=("a.txt",))
    (out / "b.txt").write_text("mine")
    with (
        pytest.raises(OutputError, match=r"b\.txt"),
        atomic_directory(out, overwrite=True, kind="run") as tmp,
    ):
        (tmp / "b.txt").write_text("gvsearch's")
    assert (out / "b.txt").read_text() == "mine" and (out / "a.txt").read_text() == "a.txt"


@pytest.mark.parametrize("overwrite", [False, True])
def test_a_folder_gvsearch_did_not_write_is_refused(tmp_path, overwrite):
    home = tmp_path / "home"
    home.mkdir()
    (home / "thesis.tex").write_text("years of work")
    with pytest.raises(OutputError, match="did not write"):
        prepare_output(home, overwrite=overwrite, kind="run")
    with pytest.raises(OutputError, match="did not write"), atomic_directory(home, overwrite=True):
        pass
    assert (home / "thesis.tex").read_text() == "years of work"


def test_another_commands_output_is_refused(tmp_path):
    out = _written(tmp_path / "out", kind="sweep")
    with pytest.raises(OutputError, match="sweep output, not run"):
        prepare_output(out, overwrite=True, kind="run")


def test_earlier_output_needs_overwrite(tmp_path):
    out = _written(tmp_path / "out")
    with pytest.raises(FileExistsError, match="--overwrite"):
        prepare_output(out, kind="run")
    assert prepare_output(out, kind="run", overwrite=True) == out.resolve()


@pytest.mark.parametrize("where", [".", "..", "cwd", "root"])
def test_the_working_folder_and_its_parents_are_refused(tmp_path, monkeypatch, where):
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    path = {"cwd": str(work), "root": "/"}.get(where, where)
    with pytest.raises(OutputError, match="working folder"):
        prepare_output(path, overwrite=True, kind="run")


def test_links_and_files_are_refused(tmp_path):
    (tmp_path / "file").write_text("x")
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    (tmp_path / "real").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "real")
    with pytest.raises(OutputError, match="is a file"):
        prepare_output(tmp_path / "file", kind="run")
    with pytest.raises(OutputError, match="is a file, not a folder"):
        prepare_output(tmp_path / "file" / "out", kind="run")
    with pytest.raises(OutputError, match="dangling symbolic link"):
        prepare_output(tmp_path / "dangling", kind="run")
    with pytest.raises(OutputError, match="symbolic link"):
        prepare_output(tmp_path / "link", kind="run")


def test_a_crafted_manifest_cannot_reach_outside(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (tmp_path / "precious").write_text("keep")
    (out / MANIFEST).write_text(json.dumps({"kind": "run", "files": ["../precious"]}))
    assert read_manifest(out) is None
    with pytest.raises(OutputError, match="did not write"):
        prepare_output(out, overwrite=True, kind="run")
    assert (tmp_path / "precious").read_text() == "keep"


def test_partial_folders_of_dead_writers_are_removed(tmp_path):
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    )
    pid = int(dead.stdout)
    stale = tmp_path / f".out.{pid}.abc123.partial"
    live = tmp_path / f".out.{os.getpid()}.def456.partial"
    other = tmp_path / f".other.{pid}.abc123.partial"
    for p in (stale, live, other):
        p.mkdir()
    prepare_output(tmp_path / "out", kind="run")
    assert not stale.exists() and live.exists() and other.exists()


def test_one_writer_per_folder_and_stale_locks_are_taken_over(tmp_path):
    out = tmp_path / "out"
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        lock = tmp_path / ".out.lock"
        lock.write_text(f"{child.pid}\n")
        with pytest.raises(OutputBusyError, match=f"process {child.pid}"), output_lock(out):
            pass
        assert lock.read_text().strip() == str(child.pid)
    finally:
        child.kill()
        child.wait()
    with output_lock(out):
        assert lock.read_text().strip() == str(os.getpid())
    assert not lock.exists()


def test_json_never_holds_nan_or_infinity():
    text = finite_json({"a": float("nan"), "b": [float("inf"), 1.5], "c": -float("inf")})
    assert json.loads(text) == {"a": None, "b": [None, 1.5], "c": None}
    assert "NaN" not in text and "Infinity" not in text
