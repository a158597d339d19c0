"""Parameter sweeps and Monte Carlo studies, on Dask when it is installed.

A sweep file names a base scenario and the values to cross::

    base = "paper_case1_hsds.toml"     # a path (relative to this file) or a [base] table

    [sweep]
    replicates = 20
    seed = 2026

    [sweep.grid]
    "strategy.name" = ["hsds", "hcds"]
    "agents.count" = [4, 8, 16]        # any scenario key by its dotted path
    "agents.*.sensor.radius" = [2.0, 4.0]   # '*' reaches every element of a list

Each replicate's random parts (generated agents' positions, k and alpha; a
``random_mixture`` density) get seeds from ``numpy.random.SeedSequence(seed).spawn``,
the same for every parameter combination, so a sweep's numbers do not depend on the
number of workers or on the order runs finish in.

Results stream to ``DIR/runs.parquet``, a Parquet dataset written in parts as runs
finish; each part is written atomically. ``resume=True`` skips every run already there.
"""

from __future__ import annotations

import contextlib
import copy
import gc
import hashlib
import itertools
import json
import math
import os
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, PositiveInt, ValidationError

from .._io import (
    atomic_text,
    atomic_write,
    output_lock,
    prepare_output,
    record_outputs,
)
from ..core._backends import available_backends
from ..decentralized import communication_from_dict
from ..scenarios._scenario import (
    Scenario,
    ScenarioError,
    format_validation_error,
    from_dict,
    load_scenario,
    read_toml,
)
from ._limits import MAX_RUNS
from ._stats import METRICS

__all__ = ["MAX_RUNS", "METRICS", "SweepError", "SweepRun", "SweepWarning", "load_sweep", "sweep"]

RUNS = "runs.parquet"


class SweepError(ValueError):
    """A sweep file that cannot run; the message names the key and value."""


class _SweepTable(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    replicates: PositiveInt = 1
    seed: int = 0
    grid: dict[str, list[Any]] = Field(default_factory=dict)


class _SweepFile(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    base: str | dict[str, Any]
    sweep: _SweepTable = _SweepTable()


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep: its parameters, replicate and fully resolved scenario.

    ``run_id`` is unique within a sweep: it hashes the combination, the replicate and
    the resolved scenario. ``seed`` and ``density_seed`` are the seeds the run used
    (None where that part has no randomness).
    """

    run_id: str
    params: dict[str, Any]
    replicate: int
    seed: int | None
    scenario: dict[str, Any] = field(repr=False)
    base_dir: str = field(repr=False, default=".")
    density_seed: int | None = None
    #: The base's ``execution`` table (``gvsearch.decentralized.simulate_scenario``).
    execution: dict[str, Any] | None = None


# ---------------------------------------------------------------------- building runs


def _set_path(data: dict[str, Any], path: str, value: Any) -> None:
    """Set ``value`` at a dotted ``path``; ``*`` walks every element of a list."""
    parts = path.split(".")

    def walk(node: Any, i: int) -> None:
        key = parts[i]
        last = i == len(parts) - 1
        if key == "*":
            if not isinstance(node, list):
                raise SweepError(f"sweep.grid.{path!r}: '*' needs a list at that point")
            for item in node:
                if last:
                    raise SweepError(f"sweep.grid.{path!r}: '*' cannot be the last part")
                walk(item, i + 1)
            return
        if isinstance(node, list):
            try:
                idx = int(key)
                node[idx]
            except (ValueError, IndexError):
                raise SweepError(
                    f"sweep.grid.{path!r}: {key!r} is not an index of a {len(node)}-list"
                ) from None
            if last:
                node[idx] = value
            else:
                walk(node[idx], i + 1)
            return
        if not isinstance(node, dict):
            raise SweepError(f"sweep.grid.{path!r}: {'.'.join(parts[:i])} is not a table")
        if last:
            node[key] = value
        else:
            walk(node.setdefault(key, {}), i + 1)

    walk(data, 0)


def _replicate_seeds(seed: int, replicates: int) -> list[tuple[int, int]]:
    children = np.random.SeedSequence(seed).spawn(replicates)
    return [tuple(int(x) for x in c.generate_state(2)) for c in children]  # type: ignore[misc]


def _run_id(params: dict[str, Any], replicate: int, resolved: dict[str, Any]) -> str:
    # The combination and the replicate make the key unique even where replicates run
    # identical scenarios (no randomness, or seeds fixed by the grid); the scenario
    # makes a changed base rerun on resume.
    key = {"params": params, "replicate": replicate, "scenario": resolved}
    text = json.dumps(key, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def load_sweep(path: str | os.PathLike[str], *, max_runs: int = MAX_RUNS) -> list[SweepRun]:
    """Read a sweep file and build (and validate) every run it describes.

    Parameters
    ----------
    path : path
    max_runs : int, default MAX_RUNS
        Refuse a sweep of more runs than this, before building any.

    Raises
    ------
    SweepError
        On a malformed sweep file, a sweep larger than ``max_runs``, or any
        combination that is not a valid scenario.
    """
    p = Path(path)
    raw = read_toml(p, "sweep", SweepError)
    try:
        spec = _SweepFile.model_validate(raw)
    except ValidationError as exc:
        raise SweepError(format_validation_error(exc)) from None
    base_dir = p.parent.resolve()
    if isinstance(spec.base, str):
        base_path = base_dir / spec.base
        try:
            base_sc = load_scenario(base_path)
        except ScenarioError as exc:
            raise SweepError(f"base = {spec.base!r}: {exc}") from None
        base = base_sc.model_dump(mode="json")
        base_dir = base_path.parent.resolve()
    else:
        base = spec.base
    return build_runs(base, spec.sweep, base_dir, max_runs=max_runs)


def _explicit(params: dict[str, Any], table: str) -> bool:
    """Whether the grid itself sets ``table.seed`` (then replicates do not)."""
    return any(
        name == f"{table}.seed" or (name == table and isinstance(v, dict) and "seed" in v)
        for name, v in params.items()
    )


def build_runs(
    base: dict[str, Any], table: _SweepTable, base_dir: Path, *, max_runs: int = MAX_RUNS
) -> list[SweepRun]:
    """Cross the grid with the replicates; each run's scenario resolved and validated."""
    for path, values in table.grid.items():
        if not values:
            raise SweepError(f"sweep.grid.{path!r}: give at least one value")
        texts = [json.dumps(v, sort_keys=True) for v in values]
        twice = next((v for v, t in zip(values, texts) if texts.count(t) > 1), None)
        if twice is not None:
            raise SweepError(f"sweep.grid.{path!r}: {twice!r} is listed more than once")
    total = math.prod(len(v) for v in table.grid.values()) * table.replicates
    if total > max_runs:
        raise SweepError(
            f"the sweep has {total:,} runs ({table.replicates:,} replicates of "
            f"{total // table.replicates:,} combinations), more than the limit of "
            f"{max_runs:,}; raise it with --max-runs if you mean it"
        )
    names = list(table.grid)
    runs = []
    seeds = _replicate_seeds(table.seed, table.replicates)
    for combo in itertools.product(*(table.grid[n] for n in names)):
        params = dict(zip(names, combo))
        for r, (agent_seed, density_seed) in enumerate(seeds):
            data = copy.deepcopy(base)
            for name, value in params.items():
                _set_path(data, name, value)
            agents, density = data.get("agents"), data.get("density")
            if isinstance(agents, dict) and not _explicit(params, "agents"):
                agents["seed"] = agent_seed
            random_density = isinstance(density, dict) and density.get("kind") == (
                "random_mixture"
            )
            if random_density and not _explicit(params, "density"):
                density["seed"] = density_seed  # type: ignore[index]
            label = ", ".join(f"{k} = {v!r}" for k, v in params.items()) or "the base"
            # Not a scenario key: how the scenario executes (decentralized agents).
            execution = data.pop("execution", None)
            try:
                if execution is not None:
                    communication_from_dict(execution)
                sc = from_dict(data, base_dir=base_dir)
                resolved = sc.resolved().model_dump(mode="json")
            except ValueError as exc:  # ScenarioError included
                raise SweepError(f"with {label}: {exc}") from None
            keyed = resolved if execution is None else {**resolved, "execution": execution}
            runs.append(
                SweepRun(
                    run_id=_run_id(params, r, keyed),
                    params=params,
                    replicate=r,
                    seed=_seed(agents),
                    scenario=resolved,
                    base_dir=str(base_dir),
                    density_seed=_seed(density) if random_density else None,
                    execution=execution,
                )
            )
    return runs


def _seed(table: object) -> int | None:
    # Read back from the table validated, so the label is the seed that ran.
    seed = table.get("seed", 0) if isinstance(table, dict) else None
    return None if seed is None else int(seed)


# ---------------------------------------------------------------------- one run


def _labels(run: SweepRun) -> dict[str, Any]:
    return {
        "run_id": run.run_id,
        "replicate": run.replicate,
        "seed": run.seed,
        "density_seed": run.density_seed,
        **{f"param:{k}": v for k, v in run.params.items()},
    }


def execute(run: SweepRun) -> dict[str, Any]:
    """Run one sweep run; never raises: a failure becomes a row with its error."""
    row: dict[str, Any] = _labels(run)
    start = time.perf_counter()
    try:
        _single_threaded()
        from ..runs._runner import run as run_scenario

        sc = from_dict(run.scenario, base_dir=run.base_dir)
        if run.execution is None:
            res = run_scenario(sc, save_phi="none")
        else:
            from ..decentralized import simulate_scenario

            res = simulate_scenario(sc, run.execution, save_phi="none")
        s = res.summary()
        path = np.asarray(s["path_length"])
        row |= {
            "status": "ok",
            "error": "",
            "strategy": s["strategy"],
            "n_agents": s["n_agents"],
            "time_steps": s["time_steps"],
            "n_searches": s["n_searches"],
            "time_to_target": _nan(s["time_to_target"]),
            "searches_to_target": _nan(s["searches_to_target"]),
            "final_mean_uncertainty": s["final_mean_uncertainty"],
            "mean_path_length": float(path.mean()),
            "max_path_length": float(path.max()),
            "n_inactive": s["n_inactive"],
            "pos_final": s["pos_final"],
            "t50": _nan(s["t50"]),
            "t90": _nan(s["t90"]),
            "expected_time_to_find": s["expected_time_to_find"],
            "final_time": s["final_time"],
        }
    except Exception as exc:
        row |= {"status": "failed", "error": f"{type(exc).__name__}: {exc}"}
    row["wall_time"] = time.perf_counter() - start
    return row


def _nan(x: float | None) -> float:
    return math.nan if x is None else float(x)


def _single_threaded() -> None:
    # Workers are one process per core: numba threads inside them only contend.
    if os.environ.get("GVSEARCH_SWEEP_WORKER"):
        import numba

        numba.set_num_threads(1)


# ---------------------------------------------------------------------- storage


class _Parts:
    """Rows buffered and flushed to ``runs.parquet/part-*.parquet``, one atomic file each."""

    def __init__(self, folder: Path, *, every: int = 8, seconds: float = 2.0) -> None:
        self.folder = folder
        self.folder.mkdir(parents=True, exist_ok=True)
        self.rows: list[dict[str, Any]] = []
        self.every = every
        self.seconds = seconds
        self.last = time.monotonic()
        self.count = len(list(folder.glob("part-*.parquet")))

    def add(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        if len(self.rows) >= self.every or time.monotonic() - self.last > self.seconds:
            self.flush()

    def flush(self) -> None:
        if not self.rows:
            return
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.Table.from_pylist([_normalize(r) for r in self.rows], schema=_schema(self.rows))
        name = f"part-{self.count:05d}-{os.getpid()}-{int(time.time() * 1e3)}.parquet"
        atomic_write(self.folder / name, lambda tmp: pq.write_table(table, tmp))
        record_outputs(self.folder.parent, [f"{self.folder.name}/{name}"], kind="sweep")
        self.count += 1
        self.rows = []
        self.last = time.monotonic()


_TEXT = ("run_id", "status", "error", "strategy")
_INT = ("replicate", "seed", "density_seed", "n_agents", "time_steps", "n_searches", "n_inactive")


def _normalize(row: dict[str, Any]) -> dict[str, Any]:
    out = dict(row)
    for k in (*_INT, *METRICS):
        out.setdefault(k, None)
    for k in _TEXT:
        out.setdefault(k, "")
    return out


def _schema(rows: list[dict[str, Any]]):
    import pyarrow as pa

    fields = [pa.field(k, pa.string()) for k in _TEXT]
    fields += [pa.field(k, pa.int64()) for k in _INT]
    fields += [pa.field(k, pa.float64()) for k in METRICS if k != "n_inactive"]
    params = sorted({k for r in rows for k in r if k.startswith("param:")})
    for k in params:
        values = [r[k] for r in rows if k in r]
        if all(isinstance(v, bool) for v in values):
            t = pa.bool_()
        elif all(isinstance(v, int) and not isinstance(v, bool) for v in values):
            t = pa.int64()
        elif all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
            t = pa.float64()
        else:
            t = pa.string()
        fields.append(pa.field(k, t))
    return pa.schema(fields)


class SweepWarning(UserWarning):
    """Something found in a sweep folder that was dealt with (a damaged part set aside)."""


def read_runs(out: str | os.PathLike[str]):
    """All rows written so far, one per run, as a pandas DataFrame (empty if none).

    A run written twice (two writers, a killed worker's retry) counts once: its
    successful row if it has one, else its last. A part that cannot be read (a
    truncated file) is renamed ``*.parquet.damaged`` with a :class:`SweepWarning`, so
    a resumed sweep runs its runs again.
    """
    import warnings

    import pandas as pd
    import pyarrow as pa

    folder = Path(out) / RUNS
    parts = sorted(folder.glob("part-*.parquet")) if folder.is_dir() else []
    tables = []
    for p in parts:
        try:
            tables.append(pd.read_parquet(p))
        except (OSError, ValueError, pa.ArrowException) as exc:
            aside = p.with_name(p.name + ".damaged")
            os.replace(p, aside)
            warnings.warn(
                f"{p} cannot be read ({exc}); set aside as {aside.name}, its runs will run again",
                SweepWarning,
                stacklevel=2,
            )
    if not tables:
        return pd.DataFrame(columns=["run_id", "status"])
    table = pd.concat(tables, ignore_index=True)
    table["_ok"] = table["status"] == "ok"
    table = table.sort_values("_ok", kind="stable").drop_duplicates("run_id", keep="last")
    return table.drop(columns="_ok").sort_index().reset_index(drop=True)


# ---------------------------------------------------------------------- executors


def _executor(workers: int, scheduler: str | None):
    """A context giving ``submit_all(runs) -> iterator of rows``, on Dask or a pool."""
    try:
        import distributed  # noqa: F401

        have_dask = True
    except ImportError:
        have_dask = False
    if scheduler is not None and not have_dask:
        raise SweepError("--scheduler needs dask.distributed: pip install 'gvsearch[distributed]'")
    return _dask(workers, scheduler) if have_dask else _pool(workers)


_CONNECT_TIMEOUT = "10s"


@contextlib.contextmanager
def _dask(workers: int, scheduler: str | None) -> Iterator[Callable]:
    import dask
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler is None:
        # Dask's comms and HTTP pages take no authentication. Comms stay on loopback;
        # the scheduler always starts an HTTP server (on 8787 when no address is
        # given, dashboard or not), so give it no pages, a loopback port, and stop it.
        quiet_http: dict[str, list[str]] = {
            "distributed.scheduler.http.routes": [],
            "distributed.worker.http.routes": [],
        }
        with dask.config.set(quiet_http):
            cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                dashboard_address="127.0.0.1:0",
                env={"GVSEARCH_SWEEP_WORKER": "1", "NUMBA_NUM_THREADS": "1"},
            )
        cluster.scheduler.http_server.stop()
        client = Client(cluster)
    else:
        failed: str | None = None
        try:
            client = Client(scheduler, timeout=_CONNECT_TIMEOUT)
        except (OSError, ValueError, TypeError) as exc:
            failed = f"--scheduler {scheduler!r}: cannot connect ({type(exc).__name__}: {exc})"
        if failed is not None:
            # The half-built Client is garbage in a reference cycle; collected later, at
            # whatever moment, its __del__ closes its loop runner, and inside the next
            # LocalCluster's start (which holds the runner's lock) that deadlocked. The
            # exception that kept it alive is gone here: collect it now.
            gc.collect()
            raise SweepError(failed)

    def submit_all(runs: list[SweepRun]) -> Iterator[dict[str, Any]]:
        futures = [
            client.submit(execute, r, key=f"gvsearch-run-{r.run_id}", pure=False, retries=2)
            for r in runs
        ]
        for fut in as_completed(futures):
            try:
                yield fut.result()
            except Exception as exc:
                run = runs[futures.index(fut)]
                yield {
                    **_labels(run),
                    "status": "failed",
                    "error": f"{type(exc).__name__}: {exc}",
                }

    submit_all.client = client  # type: ignore[attr-defined]
    try:
        yield submit_all
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _worker_init() -> None:
    os.environ["GVSEARCH_SWEEP_WORKER"] = "1"


@contextlib.contextmanager
def _pool(workers: int) -> Iterator[Callable]:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    # Spawn, not fork: a forked copy of a process whose OpenMP runtime (numba's threads)
    # is running can crash or hang.
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        max_workers=workers, initializer=_worker_init, mp_context=ctx
    ) as pool:

        def submit_all(runs: list[SweepRun]) -> Iterator[dict[str, Any]]:
            futures = [pool.submit(execute, r) for r in runs]
            for fut in as_completed(futures):
                yield fut.result()

        yield submit_all


# ---------------------------------------------------------------------- the sweep


@dataclass
class SweepProgress:
    """What a sweep's progress callback receives after every finished run."""

    done: int
    failed: int
    total: int
    skipped: int


def sweep(
    spec: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    max_runs: int = MAX_RUNS,
    progress: Callable[[SweepProgress], None] | None = None,
    on_executor: Callable[[Any], None] | None = None,
):
    """Run every scenario a sweep file describes; results stream to ``out/runs.parquet``.

    Parameters
    ----------
    spec : path
        The sweep TOML file.
    out : path
        Output folder: ``runs.parquet/``, then ``summary.csv`` and ``comparison.png``.
    workers : int, optional
        Worker processes of the local cluster (default: one per core).
    scheduler : str, optional
        Address of a running Dask scheduler to use instead of a local cluster.
    resume : bool, default False
        Skip every run already in ``out/runs.parquet``.
    max_runs : int, default MAX_RUNS
        Refuse a sweep of more runs than this, before building any.
    progress : callable, optional
        Called with a :class:`SweepProgress` after each run.
    on_executor : callable, optional
        Called once with the executor (tests use it to reach the Dask client).

    Returns
    -------
    pandas.DataFrame
        One row per run (every run of the sweep, including earlier ones on resume).

    Raises
    ------
    SweepError
        On a bad sweep file or an unreachable scheduler (nothing is written), or when
        ``out`` already holds runs and ``resume`` is False.
    OutputError
        If ``out`` is not a folder gvsearch may write a sweep into (see
        :func:`gvsearch._io.prepare_output`), or another process is writing it.
    """
    import multiprocessing

    if multiprocessing.parent_process() is not None:
        # Worker processes start by re-importing the user's script: an unguarded call
        # would start a sweep inside every worker.
        raise SweepError(
            "gvsearch.sweep was called while a worker process was starting: in a script, "
            'call it under `if __name__ == "__main__":` (see docs/sweeps.md)'
        )
    runs = load_sweep(spec, max_runs=max_runs)
    # A sweep folder grows in place over several calls: reuse, never replace.
    out = prepare_output(out, kind="sweep", reuse=True)
    with output_lock(out):
        existing = read_runs(out)
        if len(existing) and not resume:
            raise SweepError(
                f"{out} already holds {len(existing)} runs; pass --resume to continue"
            )
        done_ids = set(existing["run_id"]) if len(existing) else set()
        todo = [r for r in runs if r.run_id not in done_ids]
        skipped = len(runs) - len(todo)
        n_workers = workers or os.cpu_count() or 1
        default = Scenario.model_fields["backend"].default
        numba_runs = any(r.scenario.get("backend", default) == "numba" for r in todo)
        if numba_runs and scheduler is None and "numba" in available_backends():
            # On a machine's first run: compiled once here, not in every local worker
            # (and not at all for a sweep whose runs all use the numpy backend).
            from ..core._numba_backend import compile_for_workers

            compile_for_workers()
        done = failed = 0
        with _executor(n_workers, scheduler) if todo else contextlib.nullcontext() as submit_all:
            out.mkdir(parents=True, exist_ok=True)
            atomic_text(out / "sweep.toml", Path(spec).read_text(encoding="utf-8"))
            record_outputs(out, ["sweep.toml"], kind="sweep")
            writer = _Parts(out / RUNS)
            try:
                if on_executor is not None and submit_all is not None:
                    on_executor(submit_all)
                rows: Iterable[dict[str, Any]] = () if submit_all is None else submit_all(todo)
                for row in rows:
                    writer.add(row)
                    done += 1
                    failed += row.get("status") != "ok"
                    if progress is not None:
                        progress(SweepProgress(done, failed, len(todo), skipped))
            finally:
                writer.flush()
        return _finish(runs, out)


def _finish(runs: list[SweepRun], out: Path):
    table = read_runs(out)
    table = table[table["run_id"].isin({r.run_id for r in runs})]
    from ._stats import write_summary

    write_summary(table, [*runs[0].params] if runs else [], out)
    record_outputs(out, ["summary.csv", "comparison.png"], kind="sweep")
    return table.reset_index(drop=True)
