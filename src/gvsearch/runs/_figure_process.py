"""A run's figures drawn by a second Python process while the run computes.

matplotlib's import (a third of a second here) and the drawing of a run's four figures
(over half a second) are most of a short run's wall time, and neither needs the
simulation before its end. ``gvsearch run`` therefore starts this helper first: it
imports matplotlib and draws a throwaway figure (fonts, the text cache) while the
command imports numba and simulates, then draws the run's figures from the pickled
result while the command writes the other files.

The helper writes into a folder of its own inside the run's temporary folder, and its
figures are moved beside the other files only once all of them were drawn. Whatever
goes wrong in the helper (it could not start, it died, it took too long) leaves the
figures to the command's own process: the same files, drawn later, and a real error
raised there if drawing fails. A helper that failed (not one handed a result that does
not pickle) says how in a :class:`FigureHelperWarning`.

A command that simulates several runs one after the other (``gvsearch compare``)
draws each run's figures in a forked copy of itself instead (:class:`FiguresAside`,
Linux), started as soon as that run is done: no interpreter to start and nothing to
pickle, and the copies draw on the second core while the command simulates the next
run on the first.
"""

from __future__ import annotations

import contextlib
import json
import os
import pickle
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import traceback
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

# Only the standard library at import: the helper must start before numba's import.
if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

    from ..results._result import SearchResult

__all__ = ["FigureHelperWarning", "FigureProcess", "FiguresAside", "drawing_in_background"]


class FigureHelperWarning(UserWarning):
    """The figure helper failed, and the command draws the figures itself (slower)."""


#: Seconds a helper may take to draw a run's figures before the command draws them.
TIMEOUT = 600.0

#: Results whose saved densities are larger are drawn in the command's process: writing
#: and reading them again (every snapshot, where the figures draw one) would take
#: longer than the drawing it overlaps, and as much disk as the result itself.
MAX_SNAPSHOT_BYTES = 1 << 28

#: The environment variable that, set to ``0``, keeps the figures in the command's process.
ENV = "GVSEARCH_FIGURE_PROCESS"

_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

# The helper runs this gvsearch, wherever it was imported from (a checkout too).
_PACKAGE_ROOT = str(Path(__file__).resolve().parents[2])
_CHILD = (
    f"import sys; sys.path.insert(0, {_PACKAGE_ROOT!r}); "
    "from gvsearch.runs._figure_process import serve; serve()"
)


class FigureProcess:
    """A helper process that draws one run's figures (started on construction)."""

    def __init__(self) -> None:
        try:
            self._proc: subprocess.Popen[bytes] | None = subprocess.Popen(
                [sys.executable, "-c", _CHILD],
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                # No BLAS threads: the helper multiplies no matrices, and forks (_draw).
                env={**os.environ, **dict.fromkeys(_THREADS, "1")},
                # Its own session: Ctrl-C in the terminal is the command's to handle (it
                # keeps a checkpoint); the command stops the helper.
                start_new_session=True,
            )
        except OSError as exc:
            self._proc = None
            self._failure: str | None = f"it could not start ({exc})"
        else:
            self._failure = None

    @contextlib.contextmanager
    def drawing(self, result: SearchResult, folder: str | os.PathLike[str]) -> Iterator[None]:
        """Hand the helper the run's figures at entry; wait for them at exit.

        At a normal exit the figures are moved into ``folder``, as
        :func:`~gvsearch.runs.write_figures` would write them (and it is called where the
        helper failed). At an exception the helper is stopped first, before the folder
        it writes into is removed.
        """
        folder = Path(folder)
        proc, self._proc = self._proc, None
        own = None
        names = None
        failure = self._failure
        try:
            own = None if proc is None else _send(proc, result, folder)
            yield
            if proc is not None and own is not None:
                names, failure = _answer(proc, own)
                for n in names or ():
                    os.replace(own / n, folder / n)
        # Anything, Ctrl-C while waiting for the figures too: a helper left drawing
        # would recreate the folders removed after this (atomic_write makes parents).
        except BaseException:
            if proc is not None:
                _stop(proc)
            raise
        finally:
            if own is not None:
                shutil.rmtree(own, ignore_errors=True)
        if names is None:
            from ._outputs import write_figures

            if failure is not None:
                warnings.warn(
                    f"the figure helper failed: {failure}; drawing the figures in this process",
                    FigureHelperWarning,
                    stacklevel=3,
                )
            write_figures(result, folder)

    def close(self) -> None:
        """Stop the helper if it was never handed a run."""
        proc, self._proc = self._proc, None
        if proc is not None:
            _stop(proc)


class FiguresAside:
    """Several runs' figures, each drawn by a forked copy of this process as soon as
    its run is done, while this process goes on with the next run (the second core
    would stand idle: a pass on a small grid runs on one thread).

    For commands that simulate runs one after the other (``gvsearch compare``). Hand
    each result to :meth:`submit` when its run is done, and set :meth:`drawer` as the
    :data:`~gvsearch.runs._outputs.FIGURE_DRAWER` of the :func:`write_run` calls: it
    moves the figures drawn aside into each run folder, or draws them itself where no
    copy drew them (one failed, with a :class:`FigureHelperWarning`; this process
    cannot fork, off Linux; ``GVSEARCH_FIGURE_PROCESS=0``). Used as a context manager:
    at its exit, by an error or Ctrl-C too, no copy is left drawing and the figures
    not collected are removed.
    """

    def __init__(self) -> None:
        self.enabled = sys.platform == "linux" and not _switched_off()
        self._staging: Path | None = None
        # id(result) -> (the copy's pid, the pipe it answers on, its folder); then the
        # folders whose figures are drawn, and the names of those figures.
        self._drawing: dict[int, tuple[int, int, Path]] = {}
        self._drawn: dict[int, tuple[Path, list[str]]] = {}

    def __enter__(self) -> FiguresAside:
        return self

    def __exit__(self, *exc: object) -> None:
        for pid, fd, _ in self._drawing.values():
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
            os.close(fd)
            os.waitpid(pid, 0)
        self._drawing.clear()
        self._drawn.clear()
        if self._staging is not None:
            shutil.rmtree(self._staging, ignore_errors=True)
            self._staging = None

    def submit(self, result: SearchResult) -> None:
        """Start drawing ``result``'s figures in a copy of this process."""
        if not self.enabled or id(result) in self._drawing:
            return
        if self._staging is None:
            try:
                self._staging = Path(tempfile.mkdtemp(prefix="gvsearch-figures-"))
            except OSError as exc:
                self._cannot(exc)
                return
            # Imported and warmed up once here, not in every copy: this process draws
            # its own figure at the end anyway.
            import matplotlib

            matplotlib.use("Agg")
            _warm_up()
        from ._outputs import write_figures

        # The figures' partitions need the kernel, which this process has loaded.
        result.labels_at(result.snapshot_positions(-1))
        standard = _standard(result)
        folder = self._staging / str(len(self._drawing) + len(self._drawn))
        # Ctrl-C between the fork and the copy's record would leave a copy that no exit
        # stops, drawing into a staging folder removed (and recreated by its drawing).
        with _ctrl_c_held():
            try:
                folder.mkdir()
                pid, read = _fork_drawing(
                    lambda: [p.name for p in write_figures(result, folder, standard=standard)]
                )
            # No copy (a full disk; no process or memory left to fork one): this process
            # draws this run's figures and the next ones' at write time, as off Linux.
            except OSError as exc:
                shutil.rmtree(folder, ignore_errors=True)
                self._cannot(exc)
                return
            self._drawing[id(result)] = (pid, read, folder)

    def _cannot(self, exc: OSError) -> None:
        self.enabled = False
        warnings.warn(
            f"a figure process could not start ({exc}); drawing the figures in this process",
            FigureHelperWarning,
            stacklevel=3,
        )

    def _collect(self, result: SearchResult) -> tuple[Path, list[str]] | None:
        """The folder of ``result``'s figures and their names once its copy is done, or
        None (and why, in a warning) where none drew them."""
        key = id(result)
        if key in self._drawn:
            return self._drawn[key]
        if key not in self._drawing:
            return None
        pid, fd, folder = self._drawing[key]
        answer = b""
        why = None
        # poll, not select: select takes no descriptor above 1023 (a process with many
        # files open: a notebook, a server).
        waiting = select.poll()
        waiting.register(fd, select.POLLIN)
        while why is None:
            if not waiting.poll(TIMEOUT * 1000):
                why = f"it took over {TIMEOUT:.0f} s"
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
                break
            chunk = os.read(fd, 1 << 16)
            if not chunk:
                break
            answer += chunk
        del self._drawing[key]
        os.close(fd)
        status = os.waitpid(pid, 0)[1]
        why = why or _failure(status, answer)
        if why is not None:
            warnings.warn(
                f"a figure process failed: {why}; drawing the figures in this process",
                FigureHelperWarning,
                stacklevel=4,
            )
            return None
        # The copy's warnings are issued here, as if this process drew.
        self._drawn[key] = (folder, _names(answer))
        return self._drawn[key]

    @contextlib.contextmanager
    def drawer(self, result: SearchResult, folder: str | os.PathLike[str]) -> Iterator[None]:
        """:data:`~gvsearch.runs._outputs.FIGURE_DRAWER`: ``result``'s figures in
        ``folder`` at the block's exit."""
        yield
        drawn = self._collect(result)
        if drawn is None:
            from ._outputs import write_figures

            write_figures(result, folder)
            return
        own, names = drawn
        for name in names:
            shutil.move(own / name, Path(folder) / name)


@contextlib.contextmanager
def _ctrl_c_held() -> Iterator[None]:
    """Ctrl-C (SIGINT) in the block handled at its exit, not inside it (the main thread
    only: the others never see KeyboardInterrupt)."""
    caught: list[object] = []
    try:
        previous = signal.signal(signal.SIGINT, lambda *frame: caught.append(frame))
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if caught and callable(previous):
            previous(signal.SIGINT, None)
        elif caught and previous == signal.SIG_DFL:
            os.kill(os.getpid(), signal.SIGINT)


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """Kill the helper and the process it forked to draw (_draw), then reap it."""
    # Not yet reaped, so its pid is still the id of its process group (its own session).
    if proc.returncode is None:
        if hasattr(os, "killpg"):
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(proc.pid, signal.SIGKILL)
        else:
            proc.kill()
    proc.communicate()


def _standard(result: SearchResult) -> NDArray[np.int32] | None:
    """The partition figure's standard Voronoi labels. The figures' partitions need the
    kernel: this process has it loaded, the helper would take longer to load it than
    to draw."""
    from ..core._partition import standard_labels

    if result.grid.ndim != 2 or result.n_agents < 2:
        return None
    return standard_labels(result.grid, result.positions[-1])


def _send(proc: subprocess.Popen[bytes], result: SearchResult, folder: Path) -> Path | None:
    """Write the request into a folder of the helper's own and tell it where; None if
    the helper is gone or the result too large to be worth the copy."""
    if result.phi_snapshots.nbytes > MAX_SNAPSHOT_BYTES:
        _stop(proc)
        return None
    # The density figure's partition, computed here and pickled with the result. Out of
    # the try below: an error here (Ctrl-C inside the kernel too) is the run's own.
    result.labels_at(result.snapshot_positions(-1))
    request = (result, _standard(result))
    own = folder / f".figures-{proc.pid}"
    try:
        own.mkdir()
        with (own / "request.pickle").open("wb") as fh:
            pickle.dump(request, fh, protocol=5)
        # One line: never more than the pipe holds, so this never waits for the helper.
        assert proc.stdin is not None
        proc.stdin.write(os.fsencode(own) + b"\n")
        proc.stdin.flush()
    # A custom sensor's function that does not pickle (PicklingError, AttributeError or
    # TypeError, by what it is), a full disk, a helper gone. Whatever it was happens
    # again, and is raised, if drawing in this process fails too.
    except (OSError, pickle.PicklingError, AttributeError, TypeError):
        shutil.rmtree(own, ignore_errors=True)
        _stop(proc)
        return None
    return own


def _answer(proc: subprocess.Popen[bytes], own: Path) -> tuple[list[str] | None, str | None]:
    """The names the helper wrote into ``own``, or None and why it failed."""
    try:
        out, err = proc.communicate(timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        _stop(proc)
        return None, f"it took over {TIMEOUT:.0f} s"
    except OSError as exc:
        _stop(proc)
        return None, str(exc)
    text = err.decode(errors="replace")
    if proc.returncode != 0:
        # The last line of a traceback says what went wrong; the rest is the helper's.
        last = text.strip().splitlines()[-1:] or ["no message"]
        return None, f"it exited with status {proc.returncode} ({last[0]})"
    # matplotlib's warnings, as the command's own drawing would have shown them.
    sys.stderr.write(text)
    try:
        names = json.loads(out)
    except ValueError:
        return None, "it gave no list of the figures it drew"
    if not all((own / n).is_file() for n in names):
        return None, "it named figures it did not write"
    return names, None


_early: FigureProcess | None = None


def _switched_off() -> bool:
    return os.environ.get(ENV, "1") == "0"


def start_early(argv: Sequence[str]) -> None:
    """Start the helper for a ``gvsearch run`` command line before the command line's
    own imports (typer, rich: a fifth of a second), so that it is ready by the run's
    end; :func:`drawing_in_background` takes it over."""
    global _early
    no = {"--no-figures", "--help", "-h"}
    if argv[:1] == ["run"] and no.isdisjoint(argv) and not _switched_off():
        _early = FigureProcess()


def stop_early() -> None:
    """Stop the helper :func:`start_early` started, where no command took it over (the
    command line was wrong, the command stopped before its run)."""
    global _early
    helper, _early = _early, None
    if helper is not None:
        helper.close()


def _warm_here() -> bool:
    """Whether this process has the kernel or matplotlib loaded already: a command line
    run in-process after another (tests, a notebook). A helper started now would not
    start while this process imports them: it would take longer to start (an
    interpreter, numpy's and matplotlib's imports: most of a second of CPU) than this
    process takes to draw."""
    return "numba" in sys.modules or "matplotlib.figure" in sys.modules


@contextlib.contextmanager
def drawing_in_background(enabled: bool = True) -> Iterator[None]:
    """Let the next :func:`~gvsearch.runs.write_run` inside the block draw its figures in a
    helper process: the one :func:`start_early` started, else one started now unless
    this process has run or drawn before (``GVSEARCH_FIGURE_PROCESS=0`` keeps them in
    this process in any case)."""
    global _early
    if not enabled or _switched_off() or (_early is None and _warm_here()):
        stop_early()
        yield
        return
    helper, _early = _early or FigureProcess(), None
    from ._outputs import FIGURE_DRAWER

    token = FIGURE_DRAWER.set(helper.drawing)
    try:
        yield
    finally:
        FIGURE_DRAWER.reset(token)
        helper.close()


def _warm_up() -> None:
    # The first figure a process draws loads the fonts and fills matplotlib's caches.
    from matplotlib.figure import Figure

    fig = Figure(figsize=(2, 2))
    ax = fig.subplots()
    ax.imshow([[0.0, 1.0], [1.0, 0.0]])
    ax.plot([0, 1], [0, 1], label="x")
    ax.legend()
    ax.set_title("x")
    fig.colorbar(ax.images[0], ax=ax)
    fig.canvas.draw()


def _fork_drawing(draw: Callable[[], list[str]]) -> tuple[int, int]:
    """Run ``draw`` in a forked copy of this process: the copy's pid, and the pipe on
    which it answers, in JSON, with the names ``draw`` returned and the warnings it
    raised (:func:`_names` reads them), or with ``!`` and its error."""
    read, write = os.pipe()
    try:
        pid = os.fork()
    except BaseException:
        os.close(read)
        os.close(write)
        raise
    if pid == 0:  # the copy: its answer down the pipe, then out
        code = 1
        try:
            # Ctrl-C is for the process that forked this one: it stops its copies.
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            os.close(read)
            # Recorded (through this process's filters) for the forking process to issue
            # again: printed here, a caller's own record of them would miss them.
            with warnings.catch_warnings(record=True) as caught:
                names = draw()
            raised = [
                [w.category.__module__, w.category.__qualname__, str(w.message), w.filename,
                 w.lineno]
                for w in caught
            ]  # fmt: skip
            os.write(write, json.dumps({"names": names, "warnings": raised}).encode())
            code = 0
        # os._exit below would drop the traceback, which stderr keeps.
        except BaseException as exc:
            traceback.print_exc()
            with contextlib.suppress(OSError):
                os.write(write, f"!{type(exc).__name__}: {exc}".encode())
        finally:
            sys.stderr.flush()
            os._exit(code)
    os.close(write)
    return pid, read


# The registry of the warnings issued again from copies: each once per place, as where
# they were raised (the "default" action), however many copies raised it.
_REGISTRY: dict[str | tuple[str, type[Warning], int], int] = {}


def _names(answer: bytes) -> list[str]:
    """The names in the answer of a copy of :func:`_fork_drawing`, its warnings issued
    again in this process."""
    got = json.loads(answer)
    for module, name, message, filename, lineno in got["warnings"]:
        found: object = sys.modules.get(module)
        for part in name.split("."):
            found = getattr(found, part, None)
        # UserWarning for a category this process has not imported.
        category = found if isinstance(found, type) and issubclass(found, Warning) else UserWarning
        warnings.warn_explicit(message, category, filename, lineno, registry=_REGISTRY)
    return list(got["names"])


def _failure(status: int, answer: bytes) -> str | None:
    """Why a copy of :func:`_fork_drawing` failed, from its exit status and its answer;
    None where it did not."""
    if status == 0 and answer[:1] != b"!":
        return None
    return answer[1:].decode(errors="replace") if answer[:1] == b"!" else "it died"


def _draw(result: SearchResult, folder: Path, standard: NDArray[np.int32] | None) -> list[str]:
    """Draw the figures in two processes where this one can fork (Linux): the command
    waits for them with its files written, so the second core would stand idle."""
    from ._outputs import FIGURES, write_figures

    def draw(names: tuple[str, ...]) -> list[str]:
        return [p.name for p in write_figures(result, folder, names=names, standard=standard)]

    # Two halves of about the same drawing time (0.27 and 0.31 s for a 2-D run).
    first, second = ("partition.png", "phi.png"), ("trajectories.png", "uncertainty.png")
    if sys.platform != "linux":
        return draw(FIGURES)
    pid, read = _fork_drawing(lambda: draw(second))
    mine = draw(first)
    with os.fdopen(read, "rb") as fh:
        theirs = fh.read()
    why = _failure(os.waitpid(pid, 0)[1], theirs)
    if why is not None:
        raise RuntimeError(f"the second drawing process failed: {why}")
    done = set(mine) | set(_names(theirs))
    return [n for n in FIGURES if n in done]


def serve() -> None:
    """The helper's side: import, warm up, then draw the one result it is sent."""
    import matplotlib

    matplotlib.use("Agg")
    _warm_up()
    from . import _outputs  # noqa: F401  (what unpickling the result needs, beforehand)

    line = sys.stdin.buffer.readline()
    if not line:  # the command needed no figures
        sys.exit(1)
    own = Path(os.fsdecode(line.rstrip(b"\n")))
    with (own / "request.pickle").open("rb") as fh:
        result, standard = pickle.load(fh)
    sys.stdout.write(json.dumps(_draw(result, own, standard)))
