"""The library runner: a scenario to a result, with an output folder, checkpoints, resume.

The command line's ``gvsearch run`` is a thin layer over :func:`run`.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any

from .._io import atomic_text, output_lock, prepare_output
from ..results._result import SearchResult
from ..scenarios._scenario import Scenario, load_scenario
from ..strategies._simulation import Progress, Simulation

__all__ = ["RunInterrupted", "checkpoint_dir", "run"]


class RunInterrupted(Exception):
    """SIGINT stopped a run after a whole time step; its checkpoint is kept.

    Attributes
    ----------
    time : float
        Simulated time reached.
    checkpoint : Path
        The folder holding the checkpoint; ``run(None, out=..., resume=True)`` continues.
    """

    def __init__(self, time: float, checkpoint: Path, out: Path) -> None:
        super().__init__(f"interrupted at t = {time:g}; checkpoint kept in {checkpoint}/")
        self.time = time
        self.checkpoint = checkpoint
        self.out = out


def checkpoint_dir(out: str | os.PathLike[str]) -> Path:
    """Where a run writing into ``out`` keeps its checkpoint until it finishes."""
    out = Path(out)
    return out.with_name(out.name + ".checkpoint")


class _StopFlag:
    """SIGINT asks the loop to stop after the current step, with the state consistent."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.requested = False
        self._old: Any = None

    def __enter__(self) -> _StopFlag:
        # Signal handlers can only be set in the main thread; elsewhere Ctrl-C is not ours.
        import threading

        if self.enabled and threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.requested = True

    def __exit__(self, *exc: object) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)


def _load(scenario: Scenario | str | os.PathLike[str]) -> Scenario:
    return scenario if isinstance(scenario, Scenario) else load_scenario(scenario)


def run(
    scenario: Scenario | str | os.PathLike[str] | None,
    *,
    out: str | os.PathLike[str] | None = None,
    overwrite: bool = False,
    figures: bool | None = None,
    checkpoint_every: int | None = None,
    resume: bool = False,
    progress: Callable[[Progress], None] | None = None,
    on_start: Callable[[Simulation], None] | None = None,
    **overrides: Any,
) -> SearchResult:
    """Run a scenario; with ``out``, write its run folder, checkpoints and resume.

    Parameters
    ----------
    scenario : Scenario, path, or None
        The scenario (a loaded one or a TOML file). None with ``resume=True``: the one
        saved with the checkpoint of ``out``.
    out : path, optional
        Folder to write the results into (summary, tables, netCDF record, resolved
        scenario, figures), atomically. Without it nothing is written.
    overwrite : bool, default False
        Replace ``out`` if it already holds files.
    figures : bool, optional
        Write the PNG figures (default: the scenario's ``output.figures``).
    checkpoint_every : int, optional
        Write a checkpoint to ``OUT.checkpoint/`` every this many time steps. On SIGINT
        a checkpoint is written too and :class:`RunInterrupted` raised.
    resume : bool, default False
        Continue the interrupted run whose output folder is ``out``, with the options
        it started with (``checkpoint_every`` and ``figures`` included, unless given).
    progress : callable, optional
        Called with a :class:`~gvsearch.Progress` after every time instant.
    on_start : callable, optional
        Called with the :class:`~gvsearch.Simulation` once it is built (and restored).
    **overrides
        Fields of :class:`~gvsearch.SimulationOptions` that replace the scenario's.

    Returns
    -------
    SearchResult

    Raises
    ------
    ScenarioError
        If the scenario is invalid (naming the key and value).
    ValueError
        On an unusable checkpoint or option.
    FileExistsError
        If ``out`` holds files and ``overwrite`` is False.
    FileNotFoundError
        With ``resume=True``, if ``out`` has no checkpoint.
    RunInterrupted
        On SIGINT while writing to ``out``.
    """
    if out is None:
        if resume:
            raise ValueError("resume=True needs out, the folder of the interrupted run")
        if scenario is None:
            raise ValueError("give a scenario, or resume=True with out")
        _check_every(checkpoint_every)
        sim = _load(scenario).simulation(**overrides)
        if on_start is not None:
            on_start(sim)
        return sim.run(progress=progress)
    # Refuse a path that cannot be ours before taking its lock or doing any work.
    target = prepare_output(out, overwrite=overwrite, kind="run", reuse=resume)
    with output_lock(target):
        return _run_into(
            scenario,
            target,
            overwrite=overwrite,
            figures=figures,
            checkpoint_every=checkpoint_every,
            resume=resume,
            progress=progress,
            on_start=on_start,
            overrides=overrides,
        )


def _check_every(checkpoint_every: int | None) -> None:
    if checkpoint_every is not None and (
        isinstance(checkpoint_every, bool)
        or int(checkpoint_every) != checkpoint_every
        or checkpoint_every < 1
    ):
        raise ValueError(f"checkpoint_every must be a positive integer, got {checkpoint_every!r}")


def _run_into(
    scenario: Scenario | str | os.PathLike[str] | None,
    out: Path,
    *,
    overwrite: bool,
    figures: bool | None,
    checkpoint_every: int | None,
    resume: bool,
    progress: Callable[[Progress], None] | None,
    on_start: Callable[[Simulation], None] | None,
    overrides: dict[str, Any],
) -> SearchResult:
    """:func:`run` with an output folder, its writer's lock held."""
    ckpt = checkpoint_dir(out)
    if resume:
        if not (ckpt / "state.npz").is_file():
            raise FileNotFoundError(f"no checkpoint to resume in {ckpt}")
        saved = _read_plan(ckpt)
        checkpoint_every = checkpoint_every or saved.get("checkpoint_every")
        figures = saved.get("figures") if figures is None else figures
        overwrite = overwrite or bool(saved.get("overwrite"))
        overrides = {**saved.get("overrides", {}), **overrides}
        sc = _load(ckpt / "scenario.toml" if scenario is None else scenario)
    else:
        if scenario is None:
            raise ValueError("give a scenario, or resume=True with out")
        sc = _load(scenario)
    _check_every(checkpoint_every)
    prepare_output(out, overwrite=overwrite, kind="run")
    if not resume and ckpt.exists():
        if not overwrite:
            raise FileExistsError(
                f"{ckpt} holds the checkpoint of an interrupted run into {out}; continue it "
                f"with resume (gvsearch run --resume {out}) or pass overwrite to discard it"
            )
        _remove_checkpoint(ckpt)
    want_figures = sc.output.figures if figures is None else figures
    sim = sc.simulation(**overrides)
    if resume:
        sim.restore(ckpt / "state.npz")
    if on_start is not None:
        on_start(sim)

    planned = False

    def save_checkpoint() -> None:
        nonlocal planned
        ckpt.mkdir(parents=True, exist_ok=True)
        # Once per process: a resume that changed a setting keeps it for the next one.
        if not planned:
            atomic_text(ckpt / "scenario.toml", sc.to_toml())
            plan = {
                "checkpoint_every": checkpoint_every,
                "figures": want_figures,
                "overwrite": overwrite,
                "overrides": overrides,
            }
            atomic_text(ckpt / "run.json", json.dumps(plan))
            planned = True
        sim.save_checkpoint(ckpt / "state.npz")

    with _StopFlag(True) as stop:
        while not sim.done:
            sim.step()
            if progress is not None:
                progress(sim.progress())
            if sim.done:
                continue
            if checkpoint_every and sim.steps % checkpoint_every == 0:
                save_checkpoint()
            if stop.requested:
                save_checkpoint()
                raise RunInterrupted(sim.time, ckpt, out)
    result = sim.result()
    from ._outputs import write_run

    write_run(result, sc, out, figures=want_figures, overwrite=overwrite)
    _remove_checkpoint(ckpt)
    return result


_CHECKPOINT_FILES = ("state.npz", "scenario.toml", "run.json")


def _read_plan(ckpt: Path) -> dict[str, Any]:
    path = ckpt / "run.json"
    if not path.is_file():
        return {}
    try:
        plan = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ValueError(f"cannot read {path}: {exc}") from None
    if not isinstance(plan, dict) or not isinstance(plan.get("overrides", {}), dict):
        raise ValueError(f"{path} is not a run plan written by gvsearch")
    return plan


def _remove_checkpoint(ckpt: Path) -> None:
    # Only the files a checkpoint consists of: the folder may hold the user's too.
    for name in _CHECKPOINT_FILES:
        (ckpt / name).unlink(missing_ok=True)
        # and the temporaries atomic_write leaves when a process is killed mid-write
        stem, suffix = Path(name).stem, Path(name).suffix
        for tmp in ckpt.glob(f".{stem}.*.tmp{suffix}"):
            tmp.unlink(missing_ok=True)
    with contextlib.suppress(OSError):
        ckpt.rmdir()
