"""Safe output: atomic file and folder writes, output folders gvsearch owns, one writer.

Every folder a gvsearch command writes (a run, ``reproduce``, a sweep, an export, a
report) goes through the same three steps, so a careless ``--out`` never costs a user
a file gvsearch did not write:

1. :func:`prepare_output` checks the path *before any work is done*: it refuses the
   working folder and its parents, symbolic links (dangling or not), a path that is a
   file, and a non-empty folder that gvsearch did not write (one without a
   :data:`MANIFEST`) or wrote for another command; it removes ``*.partial`` folders
   that a killed writer left beside the target.
2. :func:`output_lock` makes the caller the folder's only writer (a lock file holding
   the owner's pid beside the folder; a lock whose process is gone is stale and taken
   over).
3. :func:`atomic_directory` fills a temporary folder and renames it into place,
   writing the manifest that lists what it wrote; when it replaces an earlier output,
   only the files that output's manifest lists are removed, anything else found there
   is carried over into the new folder. Folders filled in place over time (a sweep)
   list their files with :func:`record_outputs` instead.

Example, for a command writing a folder of its own kind::

    target = prepare_output(out, overwrite=overwrite, kind="export")
    with output_lock(target), atomic_directory(target, overwrite=overwrite, kind="export") as tmp:
        (tmp / "mission.json").write_text(...)
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

__all__ = [
    "MANIFEST",
    "OutputBusyError",
    "OutputError",
    "atomic_directory",
    "atomic_text",
    "atomic_write",
    "finite_json",
    "output_lock",
    "prepare_output",
    "read_manifest",
    "record_outputs",
]

#: The file in every output folder that lists what gvsearch wrote there.
MANIFEST = ".gvsearch-manifest.json"


class OutputError(ValueError):
    """An output path gvsearch must not write to; the message names it and says why."""


class OutputBusyError(OutputError):
    """Another live process is writing the same output folder."""


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str | os.PathLike[str], write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp)`` on a temporary path beside ``path``, then rename it into place."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    # Keep the extension: writers such as Pillow pick the format from it.
    fd, tmp = tempfile.mkstemp(
        prefix=f".{target.stem}.", suffix=f".tmp{target.suffix}", dir=target.parent
    )
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        write(tmp_path)
        # mkstemp makes owner-only files; give the result the usual permissions.
        os.chmod(tmp_path, 0o666 & ~_umask())
        os.replace(tmp_path, target)
    finally:
        tmp_path.unlink(missing_ok=True)
    return target


def atomic_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""

    def write(p: Path) -> None:
        p.write_text(text, encoding="utf-8")

    return atomic_write(path, write)


def finite_json(value: object, **kwargs: object) -> str:
    """``json.dumps(value)`` with NaN and infinities written as ``null``.

    Python's json writes ``NaN`` and ``Infinity``, which are not JSON: other readers
    refuse the file.
    """

    def clean(v: object) -> object:
        if isinstance(v, float) and (v != v or v in (float("inf"), float("-inf"))):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        return v

    return json.dumps(clean(value), allow_nan=False, **kwargs)  # type: ignore[arg-type]


# ---------------------------------------------------------------------- manifests


def read_manifest(folder: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The manifest of ``folder`` (``{"kind": str, "files": [names]}``), or None.

    A manifest that cannot be read counts as none: the folder is then not gvsearch's.
    """
    path = Path(folder) / MANIFEST
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    ok = (
        isinstance(data, dict)
        and isinstance(data.get("kind"), str)
        and isinstance(data.get("files"), list)
        and all(isinstance(f, str) and _safe_name(f) for f in data["files"])
    )
    return data if ok else None


def _safe_name(name: str) -> bool:
    # A crafted manifest must not make gvsearch delete anything outside the folder.
    parts = Path(name).parts
    return bool(parts) and not Path(name).is_absolute() and ".." not in parts


def _write_manifest(folder: Path, kind: str, files: Iterable[str]) -> None:
    names = sorted(set(files) - {MANIFEST})
    atomic_text(folder / MANIFEST, json.dumps({"kind": kind, "files": names}, indent=1) + "\n")


def record_outputs(folder: str | os.PathLike[str], names: Iterable[str], *, kind: str) -> None:
    """Add ``names`` (paths relative to ``folder``) to the manifest of ``folder``.

    For folders filled in place over time; :func:`atomic_directory` writes its own.
    """
    folder = Path(folder)
    old = read_manifest(folder)
    listed = list(old["files"]) if old is not None else []
    _write_manifest(folder, kind, [*listed, *names])


def _listing(folder: Path) -> list[str]:
    # Every file but the folder's own manifest: the manifests of gvsearch folders
    # nested inside (a comparison's run folders) are files gvsearch wrote too.
    names = (p.relative_to(folder).as_posix() for p in folder.rglob("*") if not p.is_dir())
    return [n for n in names if n != MANIFEST]


# ---------------------------------------------------------------------- checks


def prepare_output(
    path: str | os.PathLike[str], *, overwrite: bool = False, kind: str, reuse: bool = False
) -> Path:
    """Check that gvsearch may write the output folder ``path``, before any work.

    Parameters
    ----------
    path : path
        The output folder asked for (``--out``).
    overwrite : bool, default False
        Allow replacing an earlier output of the same ``kind`` (its listed files only).
    kind : str
        What the command writes (``"run"``, ``"reproduce"``, ``"sweep"``, ...); an
        earlier output of another kind is never replaced.
    reuse : bool, default False
        The caller continues an earlier output of the same ``kind`` in place
        (``sweep --resume``): allowed without ``overwrite``.

    Returns
    -------
    Path
        ``path`` made absolute (symbolic links in its parents resolved).

    Raises
    ------
    OutputError
        If ``path`` is the working folder or one of its parents, a symbolic link, a
        file, under a file, or a non-empty folder without a gvsearch manifest of this
        ``kind``.
    FileExistsError
        If ``path`` holds an earlier output of this ``kind`` and neither ``overwrite``
        nor ``reuse`` is set (the message says "pass --overwrite").
    """
    given = Path(path)
    if given.is_symlink():
        state = "a dangling symbolic link" if not given.exists() else "a symbolic link"
        raise OutputError(f"--out {given} is {state}; give a real folder")
    target = given.resolve()
    cwd = Path.cwd().resolve()
    if target == cwd or target in cwd.parents:
        where = "the working folder" if target == cwd else "a parent of the working folder"
        raise OutputError(f"--out {given} is {where}; give a new folder for gvsearch to fill")
    for parent in target.parents:
        if parent.exists():
            if not parent.is_dir():
                raise OutputError(f"--out {given}: {parent} is a file, not a folder")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise OutputError(f"--out {given}: cannot create files in {parent}")
            break
    if target.exists():
        if not target.is_dir():
            raise OutputError(f"--out {given} is a file; give a folder")
        _clean_partials(target)
        if any(target.iterdir()):
            manifest = read_manifest(target)
            if manifest is None:
                raise OutputError(
                    f"--out {given} holds files that gvsearch did not write; "
                    "give a new or empty folder"
                )
            if manifest["kind"] != kind:
                raise OutputError(
                    f"--out {given} holds gvsearch {manifest['kind']} output, not {kind} "
                    "output; give another folder"
                )
            if not (overwrite or reuse):
                raise FileExistsError(
                    f"{given} exists and holds earlier {kind} output; pass --overwrite "
                    "to replace it"
                )
    else:
        _clean_partials(target)
    return target


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _partial_prefix(target: Path) -> str:
    return f".{target.name}."


_PARTIAL = re.compile(r"\.(\d+)\.[^.]*\.partial$")


def _clean_partials(target: Path) -> None:
    """Remove temporary folders a killed writer of ``target`` left behind."""
    parent = target.parent
    if not parent.is_dir():
        return
    prefix = _partial_prefix(target)
    for p in parent.iterdir():
        if not (p.name.startswith(prefix) and p.is_dir() and not p.is_symlink()):
            continue
        m = _PARTIAL.search(p.name[len(prefix) - 1 :])
        if m is not None and not _pid_alive(int(m.group(1))):
            shutil.rmtree(p, ignore_errors=True)


@contextlib.contextmanager
def output_lock(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Hold the writer's lock of the output folder ``path`` for the block.

    The lock is a file ``.NAME.lock`` beside the folder (the folder itself may be
    replaced while locked) holding the owner's pid. A lock whose process no longer
    runs is stale and taken over.

    Raises
    ------
    OutputBusyError
        If a live process holds the lock.
    """
    target = Path(path).absolute()
    target.parent.mkdir(parents=True, exist_ok=True)
    lock = target.with_name(f".{target.name}.lock")
    for _ in range(3):
        try:
            fd = os.open(lock, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            try:
                owner = int(lock.read_text().strip() or "0")
            except (OSError, ValueError):
                owner = 0
            if owner and _pid_alive(owner) and owner != os.getpid():
                raise OutputBusyError(
                    f"{target} is being written by process {owner}; wait for it to finish "
                    f"(or remove {lock} if that process is not gvsearch)"
                ) from None
            # Stale: the owner died. Rename before removing so that two processes taking
            # over the same stale lock cannot both remove the other's fresh one.
            with contextlib.suppress(FileNotFoundError):
                stale = lock.with_name(f"{lock.name}.stale-{os.getpid()}")
                os.replace(lock, stale)
                stale.unlink()
            continue
        with os.fdopen(fd, "w") as fh:
            fh.write(f"{os.getpid()}\n")
        break
    else:
        raise OutputBusyError(f"cannot take the lock {lock} of {target}")
    try:
        yield target
    finally:
        with contextlib.suppress(OSError):
            if lock.read_text().strip() == str(os.getpid()):
                lock.unlink()


# ---------------------------------------------------------------------- folders


@contextlib.contextmanager
def atomic_directory(
    path: str | os.PathLike[str], *, overwrite: bool = False, kind: str = "output"
) -> Iterator[Path]:
    """Fill a temporary folder, then rename it to ``path`` only if the block succeeds.

    The new folder gets a :data:`MANIFEST` listing every file the block wrote. An
    existing ``path`` is replaced only with ``overwrite`` and only if it is an earlier
    output of the same ``kind`` (:func:`prepare_output` says so before the work); of
    the old folder only the files its manifest lists are removed, anything else is
    moved into the new folder.

    Raises
    ------
    FileExistsError
        If ``path`` exists, is not empty, and ``overwrite`` is False.
    OutputError
        If ``path`` holds files gvsearch did not write, or one of them has the name of
        a file the block wrote.
    """
    target = Path(path)
    if target.exists() and any(target.iterdir()) and not overwrite:
        raise FileExistsError(f"{target} exists and is not empty; pass --overwrite to replace it")
    if target.exists() and any(target.iterdir()):
        prepare_output(target, overwrite=True, kind=kind)
    target.parent.mkdir(parents=True, exist_ok=True)
    # The pid in the name lets the next writer tell a killed writer's leftovers from
    # a live one's work in progress.
    tmp = Path(
        tempfile.mkdtemp(
            prefix=f"{_partial_prefix(target)}{os.getpid()}.", suffix=".partial", dir=target.parent
        )
    )
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        yield tmp
        _write_manifest(tmp, kind, _listing(tmp))
        if target.exists():
            _replace(target, tmp)
        else:
            os.replace(tmp, target)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _extras(old: Path, new: Path) -> list[str]:
    """What ``old`` holds beyond its manifest (files, links, empty folders), relative."""
    manifest = read_manifest(old)
    listed = set() if manifest is None else set(manifest["files"])
    extras: list[str] = []
    for top, dirs, files in os.walk(old):
        here = Path(top)
        leaves = files + [d for d in dirs if (here / d).is_symlink()]
        rels = [(here / n).relative_to(old).as_posix() for n in leaves]
        if here != old and not dirs and not files:
            rels.append(here.relative_to(old).as_posix())  # an empty folder of the user's
        extras += [r for r in rels if r != MANIFEST and r not in listed]
    clash = [r for r in extras if (new / r).exists() or (new / r).is_symlink()]
    if clash:
        raise OutputError(
            f"{old} holds {', '.join(clash)}, which gvsearch did not write and the new "
            "output would replace; move them away first"
        )
    return extras


def _move(src: Path, dst: Path, names: list[str]) -> None:
    for rel in names:
        if (src / rel).exists() or (src / rel).is_symlink():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            os.replace(src / rel, dst / rel)


def _replace(target: Path, tmp: Path) -> None:
    """Swap ``tmp`` in for ``target``, keeping what ``target`` holds beyond its manifest."""
    extras = _extras(target, tmp)
    _move(target, tmp, extras)
    old = target.with_name(f".{target.name}.old-{os.getpid()}")
    try:
        os.replace(target, old)
        try:
            os.replace(tmp, target)
        except BaseException:
            os.replace(old, target)
            raise
    except BaseException:
        _move(tmp, target, extras)
        raise
    shutil.rmtree(old, ignore_errors=True)
