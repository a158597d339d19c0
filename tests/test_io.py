"""Atomic writes: a failing writer leaves neither a partial file nor a partial folder."""

import pytest

from gvsearch._io import atomic_directory, atomic_text, atomic_write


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
    assert sorted(p.name for p in out.iterdir()) == ["b"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
