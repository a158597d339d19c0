"""The ``gvsearch`` command line."""

from __future__ import annotations

import contextlib
import gc
import shlex
import sys
import time
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, NoReturn

import typer
from rich.console import Console

from .._io import OutputError, read_manifest, record_outputs
from ..studies._limits import MAX_RUNS

if TYPE_CHECKING:
    from ..results._result import SearchResult

app = typer.Typer(
    name="gvsearch",
    help=(
        "Plan and simulate multi-agent searches with heterogeneous sensors "
        "(generalized Voronoi partitions, HSDS and HCDS)."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # Markdown: docstring paragraphs reflow, and [sweep.grid] is not taken for markup.
    rich_markup_mode="markdown",
)
err = Console(stderr=True)

#: The --report flag of the commands that write a folder a report can show.
ReportFlag = Annotated[
    bool, typer.Option("--report", help="Also write OUT/report.html (needs the report extra).")
]


def _fail(message: str, code: int = 1) -> NoReturn:
    err.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


@contextlib.contextmanager
def _warnings_to_stderr() -> Iterator[None]:
    """Our warnings as one line each on stderr, without a source location; the user's
    own filters (``-W``, ``PYTHONWARNINGS``: ignore, error) still decide which show."""
    with warnings.catch_warnings():
        if not sys.warnoptions:
            warnings.simplefilter("always", UserWarning)
        old = warnings.showwarning
        warnings.showwarning = lambda message, *args, **kwargs: err.print(
            f"[bold yellow]warning:[/] {message}", highlight=False, soft_wrap=True
        )
        try:
            yield
        finally:
            warnings.showwarning = old


def _agg() -> None:
    import matplotlib

    matplotlib.use("Agg")


class ProgressBar:
    """A rich progress bar that appears only once the work has taken a second."""

    def __init__(self, total: float, *, quiet: bool, label: str = "simulating") -> None:
        self.total = total
        self.quiet = quiet
        self.label = label
        self.start = time.monotonic()
        self.bar: Any = None  # a rich Progress, created once the work has taken a second
        self.task: Any = None

    def update(self, completed: float, status: str = "") -> None:
        if self.quiet:
            return
        if self.bar is None:
            if time.monotonic() - self.start < 1.0:
                return
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self.bar = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[status]}"),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
                console=err,
            )
            self.bar.start()
            self.task = self.bar.add_task(self.label, total=self.total, status=status)
        self.bar.update(self.task, completed=completed, status=status)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


@app.command()
def run(
    scenario: Annotated[
        Path | None, typer.Argument(help="Scenario TOML file (omit with --resume).")
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Folder to write results into.")
    ] = None,
    quiet: Annotated[
        bool, typer.Option("--quiet", "-q", help="No progress bar (the summary line stays).")
    ] = False,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace OUT if it already holds files.")
    ] = False,
    figures: Annotated[
        bool | None,
        typer.Option(
            "--figures/--no-figures",
            help="Write the PNG figures [default: the scenario's output.figures, true "
            "unless it says otherwise; a resumed run's own setting].",
            show_default=False,
        ),
    ] = None,
    checkpoint_every: Annotated[
        int | None,
        typer.Option(help="Write a checkpoint every N time steps (to OUT.checkpoint/).", min=1),
    ] = None,
    resume: Annotated[
        Path | None,
        typer.Option(help="Continue the interrupted run whose --out was this folder."),
    ] = None,
    report_html: ReportFlag = False,
) -> None:
    """Run one scenario and write summary.json, trajectories.csv, uncertainty.csv,
    result.nc, the resolved scenario.toml and figures into OUT.

    OUT appears only when everything was written: a failed or interrupted run leaves
    no OUT behind. Ctrl-C stops after the current time step and keeps a checkpoint in
    OUT.checkpoint/, as --checkpoint-every N does every N steps; `gvsearch run
    --resume OUT` continues from it and gives the same results as an uninterrupted run.

    The figures are drawn by a helper process while the run computes (set
    GVSEARCH_FIGURE_PROCESS=0 to draw them in this one). A machine's first run compiles
    the kernel (about 8 s), part of it in a second process; later runs load it.
    """
    if resume is not None:
        out = resume
    elif scenario is None or out is None:
        _fail("give SCENARIO and --out DIR, or --resume DIR", code=2)
    if scenario is not None and scenario.is_dir():
        _fail(f"{scenario} is a directory; give a scenario TOML file", code=2)
    from ..runs._figure_process import drawing_in_background

    # Started first: the helper imports matplotlib while this process imports numba.
    with drawing_in_background(figures is not False), _warnings_to_stderr():
        _run(scenario, out, quiet, overwrite, figures, checkpoint_every, resume, report_html)


def _run(
    scenario: Path | None,
    out: Path,
    quiet: bool,
    overwrite: bool,
    figures: bool | None,
    checkpoint_every: int | None,
    resume: Path | None,
    report_html: bool,
) -> None:
    """``gvsearch run`` once its arguments are checked."""
    from ..runs._runner import RunInterrupted
    from ..runs._runner import run as run_scenario
    from ..scenarios._scenario import ScenarioError

    bar: ProgressBar | None = None
    # The first pass compiles the kernel on a machine's first run (cached after).
    status = (
        None if quiet else err.status("preparing (the first run on a machine compiles the kernel)")
    )

    def start(sim) -> None:
        nonlocal bar
        if status is not None:
            status.stop()
        bar = ProgressBar(max(1, sim.n_steps_max), quiet=quiet)

    def progress(p) -> None:
        assert bar is not None
        bar.update(
            p.time / p.max_time * bar.total if p.max_time else bar.total,
            f"searches {p.n_searches}  mean φ {p.mean_uncertainty:.4f}",
        )

    try:
        if status is not None:
            status.start()
        result = run_scenario(
            scenario,
            out=out,
            overwrite=overwrite,
            figures=figures,
            checkpoint_every=checkpoint_every,
            resume=resume is not None,
            progress=progress,
            on_start=start,
        )
    except ScenarioError as exc:
        _fail(f"{scenario}:\n{exc}", code=2)
    except FileExistsError as exc:
        _fail(f"{exc.args[0].replace('pass overwrite', 'pass --overwrite')}")
    except RunInterrupted as exc:
        if bar is not None:
            bar.close()
        # The checkpoint keeps the run's settings: the folder is all resume needs.
        _fail(f"{exc}. Resume with: gvsearch run --resume {shlex.quote(str(exc.out))}", code=130)
    except FileNotFoundError as exc:
        _fail(str(exc), code=2)
    except KeyboardInterrupt:
        _fail(f"interrupted while writing {out}; nothing was written", code=130)
    except ValueError as exc:
        _fail(str(exc))
    except OSError as exc:
        _fail(f"could not write {out} ({exc}); what {out} held before is unchanged")
    finally:
        if status is not None:
            status.stop()
        if bar is not None:
            bar.close()
    s = result.summary()
    reached = (
        f"target {s['target']:g} reached at t = {s['time_to_target']:g} after "
        f"{s['searches_to_target']} searches"
        if s["reached_target"]
        else f"target {s['target']:g} not reached"
    )
    # The result goes to stdout (even with --quiet); progress and diagnostics to stderr.
    typer.echo(
        f"{s['strategy'].upper()}: {s['time_steps']} steps, {s['n_searches']} searches, "
        f"final mean uncertainty {s['final_mean_uncertainty']:.4g}; {reached}. "
        f"Results in {out}/"
    )
    if report_html:
        assert out is not None
        _write_report(out)


@app.command()
def validate(
    scenario: Annotated[Path, typer.Argument(help="Scenario or sweep TOML file.")],
) -> None:
    """Check a scenario file, or a sweep file (one with a [sweep] table) and every
    scenario it builds, without running anything; exits 2 naming every bad key.
    """
    from ..scenarios._scenario import ScenarioError, load_scenario, read_toml

    try:
        is_sweep = "sweep" in read_toml(scenario, "scenario", ScenarioError)
    except ScenarioError as exc:
        _fail(str(exc), code=2)
    if is_sweep:
        from ..studies._sweep import SweepError, load_sweep

        try:
            runs = load_sweep(scenario)
        except SweepError as exc:
            _fail(f"{scenario}:\n{exc}", code=2)
        typer.echo(f"{scenario}: valid sweep — {len(runs)} runs")
        return
    try:
        sc = load_scenario(scenario)
    except ScenarioError as exc:
        _fail(f"{scenario}:\n{exc}", code=2)
    grid = sc.grid()
    n = len(sc.agent_list())
    typer.echo(
        f"{scenario}: valid — {sc.strategy.name.upper()}, {n} agents, "
        f"{grid.ndim}-D grid {'x'.join(map(str, grid.shape))}"
    )


@app.command()
def plot(
    result_dir: Annotated[Path, typer.Argument(help="A folder written by `gvsearch run`.")],
    slice_: Annotated[
        str | None,
        typer.Option("--slice", help="3-D runs: the slice the density is drawn on, z=VALUE."),
    ] = None,
) -> None:
    """(Re)draw the figures of a saved run into its folder (3-D runs: the density on the
    slice --slice z=VALUE, the middle one by default)."""
    from ..runs._outputs import write_figures

    _agg()
    try:
        written = write_figures(_load_result(result_dir), result_dir, z=_slice(slice_))
    except ValueError as exc:
        _fail(str(exc), code=2)
    _record_in_run(result_dir, written)
    for path in written:
        typer.echo(str(path))


def _slice(text: str | None) -> float | None:
    """``z=VALUE`` from --slice, as a number."""
    if text is None:
        return None
    axis, _, value = text.partition("=")
    try:
        if axis.strip() != "z":
            raise ValueError
        return float(value)
    except ValueError:
        _fail(f"--slice must look like z=2.5, got {text!r}", code=2)


def _middle_z(result) -> float:
    return float(0.5 * (result.grid.lower[2] + result.grid.upper[2]))


def _record_in_run(result_dir: Path, paths: list[Path]) -> None:
    """List files drawn into a run folder in its manifest: a later --overwrite then
    replaces them instead of taking them for the user's."""
    manifest = read_manifest(result_dir)
    if manifest is None or manifest["kind"] != "run":
        return
    inside = [
        p.resolve().relative_to(result_dir.resolve()).as_posix()
        for p in paths
        if p.resolve().is_relative_to(result_dir.resolve())
    ]
    record_outputs(result_dir, inside, kind="run")


def _load_result(result_dir: Path) -> SearchResult:
    """The SearchResult of a run folder, or a clear error."""
    from ..results._result import SearchResult

    nc = result_dir / "result.nc"
    if not nc.is_file():
        _fail(f"{nc} not found; give a folder written by `gvsearch run`")
    try:
        return SearchResult.load(nc)
    except ValueError as exc:
        hint = (
            " (a run with custom sensors: plot it from Python with "
            "SearchResult.load(path, sensors=...))"
            if "custom" in str(exc)
            else ""
        )
        _fail(f"{exc}{hint}")


@app.command()
def animate(
    result_dir: Annotated[Path, typer.Argument(help="A folder written by `gvsearch run`.")],
    fmt: Annotated[str, typer.Option("--format", "-f", help="gif or mp4.")] = "gif",
    fps: Annotated[
        int,
        typer.Option(help="Frames per second (3: a third of a second per instant).", min=1),
    ] = 3,
    every: Annotated[int, typer.Option(help="Draw every N-th time instant.", min=1)] = 1,
    slice_: Annotated[
        str | None,
        typer.Option("--slice", help="3-D runs: the slice drawn, z=VALUE [the middle]."),
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Output file [RESULT_DIR/animation.FMT].")
    ] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Render a saved run over time: density, cell boundaries, agents and trails (3-D
    runs: on the slice --slice z=VALUE).

    GIF through Pillow; MP4 through the ffmpeg that imageio-ffmpeg bundles.
    """
    from ..figures._plot import animate as render

    _agg()
    if fmt not in ("gif", "mp4"):
        _fail(f"--format must be gif or mp4, got {fmt!r}", code=2)
    target = out or result_dir / f"animation.{fmt}"
    if target.suffix.lower() != f".{fmt}":
        _fail(f"--out {target} does not end in .{fmt}", code=2)
    result = _load_result(result_dir)
    bar = ProgressBar(result.time.size, quiet=quiet, label="rendering")
    try:
        render(
            result,
            target,
            fps=fps,
            every=every,
            z=_slice(slice_) if slice_ or result.grid.ndim == 2 else _middle_z(result),
            progress=lambda done, total: bar.update(done, f"frame {done}/{total}"),
        )
    except (ValueError, ImportError) as exc:
        bar.close()
        _fail(str(exc))
    bar.close()
    _record_in_run(result_dir, [target])
    typer.echo(str(target))


@app.command()
def export(
    run_dir: Annotated[Path, typer.Argument(help="A folder written by `gvsearch run`.")],
    fmt: Annotated[
        str, typer.Option("--format", "-f", help="qgc-plan, wpl, geojson, kml, csv or nav2.")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the mission files.")],
    altitude: Annotated[
        float | None, typer.Option(help="Metres above take-off, for agents without one.")
    ] = None,
    origin: Annotated[
        str | None, typer.Option(help="LAT,LON of local (0, 0), for a run in local metres.")
    ] = None,
    tolerance: Annotated[float, typer.Option(help="Path thinning tolerance, metres.")] = 1.0,
    endurance: Annotated[
        float | None, typer.Option(help="Warn for missions longer than this, seconds.")
    ] = None,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace an earlier export in OUT.")
    ] = False,
) -> None:
    """Write each agent's path as a mission: one file per agent (`agent_<i>.<ext>`), a
    team file where the format has one, and export.json listing them.

    Paths are thinned (Douglas–Peucker, --tolerance) keeping every search point and
    staying inside the area and out of keep-out zones. See docs/export.md.
    """
    import warnings

    from rich.markup import escape

    from ..export import ExportError, ExportWarning, export_missions

    where = None
    if origin is not None:
        try:
            lat, lon = (float(v) for v in origin.split(","))
        except ValueError:
            _fail(f"--origin must be LAT,LON in degrees, got {origin!r}", code=2)
        where = (lat, lon)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ExportWarning)
        try:
            paths = export_missions(
                run_dir,
                fmt,
                out,
                altitude=altitude,
                origin=where,
                tolerance=tolerance,
                endurance=endurance,
                overwrite=overwrite,
            )
        except ExportError as exc:
            # Messages name things like gvsearch[export]: not rich markup.
            _fail(escape(str(exc)), code=2)
    for w in caught:
        err.print(
            f"[bold yellow]warning:[/] {escape(str(w.message))}", highlight=False, soft_wrap=True
        )
    for path in paths:
        typer.echo(str(path))


@app.command()
def reproduce(
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for figures and claims.")],
    cells: Annotated[int, typer.Option(help="Grid cells per side.", min=10)] = 200,
    dpi: Annotated[int, typer.Option(help="Resolution of the figures.", min=20)] = 100,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress messages.")] = False,
) -> None:
    """Regenerate the paper's experiments (Sections IV.E, IX and X): partition,
    trajectory, uncertainty, sensor-range and distance-against-time figures, and
    claims.csv / claims.md checking each claim and comparing the numbers the paper
    reports with this run's.

    DIR is replaced as a whole once everything is written. Exits 1 if any claim of the
    paper does not hold (a reported number that differs is listed, with the reason, but
    is not a failure).
    """
    from ..paper._reproduce import reproduce as run_all

    _agg()
    say = None if quiet else lambda m: err.print(f"  {m}")
    try:
        claims = run_all(out, cells=cells, dpi=dpi, progress=say)
    except OutputError as exc:
        _fail(str(exc))
    own = [c for c in claims if c.kind != "number"]
    numbers = [c for c in claims if c.kind == "number"]
    held = sum(c.holds for c in own)
    agree = sum(c.holds for c in numbers)
    typer.echo(
        f"{held} of {len(own)} claims hold, {agree} of {len(numbers)} of the paper's "
        f"numbers agree; see {out / 'claims.md'}"
    )
    if held < len(own):
        raise typer.Exit(1)


@app.command()
def sweep(
    spec: Annotated[Path, typer.Argument(help="Sweep TOML file (base scenario + [sweep]).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for runs.parquet etc.")],
    workers: Annotated[
        int | None, typer.Option(help="Local worker processes [one per core].", min=1)
    ] = None,
    scheduler: Annotated[
        str | None, typer.Option(help="Address of a running Dask scheduler to use.")
    ] = None,
    resume: Annotated[bool, typer.Option(help="Skip runs already in OUT.")] = False,
    max_runs: Annotated[
        int, typer.Option(help="Refuse a sweep of more runs than this.", min=1)
    ] = MAX_RUNS,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
    report_html: ReportFlag = False,
) -> None:
    """Run many scenarios: every combination of the [sweep.grid] values times
    `replicates`, on a local Dask cluster (or --scheduler), results streamed to
    OUT/runs.parquet, then OUT/summary.csv and OUT/comparison.png.

    Exits with the number of failed runs (0 when all succeeded).
    """
    from ..studies._sweep import SweepError
    from ..studies._sweep import sweep as run_sweep

    _agg()
    bar = ProgressBar(1, quiet=quiet, label="runs")

    def report(p) -> None:
        bar.total = p.total
        if bar.bar is not None:
            bar.bar.update(bar.task, total=p.total)
        bar.update(p.done, f"failed {p.failed}  skipped {p.skipped}")

    try:
        with _warnings_to_stderr():
            table = run_sweep(
                spec,
                out,
                workers=workers,
                scheduler=scheduler,
                resume=resume,
                max_runs=max_runs,
                progress=report,
            )
    except SweepError as exc:
        bar.close()
        _fail(str(exc), code=2)
    except OutputError as exc:
        bar.close()
        _fail(str(exc))
    except KeyboardInterrupt:
        bar.close()
        if not out.exists():  # before the first run (the kernel compiling ahead, say)
            _fail("interrupted before any run; nothing was written", code=130)
        _fail(f"interrupted; finished runs are in {out}; rerun with --resume", code=130)
    bar.close()
    failed = int((table["status"] != "ok").sum())
    typer.echo(f"{len(table)} runs, {failed} failed; results in {out}/")
    if report_html:
        _write_report(out)
    raise typer.Exit(min(failed, 125))


@app.command()
def report(
    folder: Annotated[
        Path, typer.Argument(help="A run, sweep or comparison folder written by gvsearch.")
    ],
    tiles: Annotated[
        str | None,
        typer.Option(help="XYZ tile URL template ({z}/{x}/{y}) to draw geographic runs on."),
    ] = None,
) -> None:
    """Write FOLDER/report.html: one self-contained page (scripts and data inlined) that
    opens offline: scenario, team, headline numbers, interactive POS and trajectory
    plots, a lon/lat map for geographic runs. Needs the `report` extra (Plotly)."""
    _write_report(folder, tiles=tiles)


def _write_report(folder: Path, *, tiles: str | None = None) -> None:
    """FOLDER/report.html, listed in the folder's manifest (an --overwrite replaces it)."""
    from ..reports import ReportError, write_report

    try:
        path = write_report(folder, tiles=tiles)
    except (ReportError, ImportError) as exc:
        _fail(str(exc))
    manifest = read_manifest(folder)
    if manifest is not None and path.name not in manifest["files"]:
        record_outputs(folder, [path.name], kind=manifest["kind"])
    typer.echo(str(path))


@app.command()
def targets(
    scenario: Annotated[Path, typer.Argument(help="Scenario TOML file.")],
    n: Annotated[int, typer.Option("--n", help="Targets to draw from the prior.", min=1)] = 10_000,
    seed: Annotated[int, typer.Option(help="Seed of the draws.")] = 0,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Also write the curves to this CSV.")
    ] = None,
    rows: Annotated[int, typer.Option(help="Instants to print.", min=2)] = 12,
) -> None:
    """Monte Carlo check of POS(t): run SCENARIO, draw N targets from its prior, detect
    each at every search with the agents' detection probabilities, and print the found
    fraction against POS(t) with 95 % binomial bands.

    Exits 1 if POS leaves the 99 % simultaneous (DKW) band of the found fraction.
    """
    import numpy as np

    from ..runs._outputs import _write_csv
    from ..runs._runner import run as run_scenario
    from ..scenarios._scenario import ScenarioError, load_scenario
    from ..studies._targets import check_targets

    try:
        sc = load_scenario(scenario)
        res = run_scenario(sc, save_phi="none")
        check = check_targets(res, n=n, seed=seed, phi0=sc.initial_density())
    except ScenarioError as exc:
        _fail(f"{scenario}:\n{exc}", code=2)
    except ValueError as exc:
        _fail(str(exc))
    if out is not None:
        from .._io import atomic_write

        atomic_write(out, lambda tmp: _write_csv(tmp, check.table()))
    idx = np.unique(np.linspace(0, check.time.size - 1, rows).round().astype(int))
    typer.echo(f"{'time':>8} {'POS':>8} {'found':>8}  95 % band")
    for i in idx:
        typer.echo(
            f"{check.time[i]:8g} {check.pos[i]:8.4f} {check.found[i]:8.4f}  "
            f"[{check.low[i]:.4f}, {check.high[i]:.4f}]"
        )
    verdict = "agree" if check.agrees else "DISAGREE"
    typer.echo(
        f"{n} targets: max |found - POS| = {check.max_deviation:.4f}; "
        f"{check.confidence:.0%} simultaneous band ±{check.band:.4f}: {verdict}"
    )
    if not check.agrees:
        raise typer.Exit(1)


@app.command()
def compare(
    scenario: Annotated[Path, typer.Argument(help="Scenario TOML file.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for the comparison.")],
    strategies: Annotated[
        str | None,
        typer.Option(help="Comma-separated strategy names [all: hsds,hcds,lawnmower,...]."),
    ] = None,
    replicates: Annotated[int, typer.Option(help="Runs of each randomized strategy.", min=1)] = 1,
    speed: Annotated[
        float | None,
        typer.Option(help="Top speed of every agent (saturated control for all strategies)."),
    ] = None,
    horizon: Annotated[
        float | None, typer.Option(help="Search until this time [the scenario's max_time].")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the first replicate.")] = 0,
    figures: Annotated[
        bool, typer.Option("--figures/--no-figures", help="Figures in each run folder.")
    ] = True,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace OUT if it already holds files.")
    ] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress lines.")] = False,
    report_html: ReportFlag = False,
) -> None:
    """Run HSDS, HCDS and the baselines (lawnmower, expanding square, random walk,
    greedy) on the same team, speeds and horizon; write compare.csv, compare.png,
    compare.md and one run folder per strategy into OUT.

    Each run's figures are drawn by a copy of this process while the next runs compute
    (Linux; set GVSEARCH_FIGURE_PROCESS=0 to draw them in this one).
    """
    from ..scenarios._scenario import ScenarioError
    from ..studies._compare import compare as run_compare

    _agg()
    names = None if strategies is None else [x.strip() for x in strategies.split(",") if x.strip()]
    say = None if quiet else lambda m: err.print(f"  {m}", highlight=False)
    try:
        cmp = run_compare(
            scenario,
            out,
            strategies=names,
            replicates=replicates,
            speed=speed,
            horizon=horizon,
            seed=seed,
            figures=figures,
            overwrite=overwrite,
            progress=say,
        )
    except ScenarioError as exc:
        _fail(f"{scenario}:\n{exc}", code=2)
    except (FileExistsError, OutputError) as exc:
        _fail(str(exc))
    except ValueError as exc:
        _fail(str(exc), code=2)
    for m, (best, value, _, _) in cmp.winners().items():
        typer.echo(f"{m}: {' = '.join(best)} ({value:.6g})")
    typer.echo(f"results in {out}/")
    if report_html:
        _write_report(out)


@app.command()
def bench(
    repeat: Annotated[int, typer.Option(help="Timed repetitions per case.", min=1)] = 15,
    quick: Annotated[
        bool, typer.Option(help="Few repetitions, no slow baselines: a fast look.")
    ] = False,
    startup: Annotated[
        Path | None, typer.Option(help="Also time cold and warm `gvsearch run` on this file.")
    ] = None,
    rounds: Annotated[
        int,
        typer.Option(
            help="Run the kernel's cases this many times, one round after another, and "
            "judge each target by the median of the rounds' medians (a speed-up target "
            "by the median of the rounds' speed-ups).",
            min=1,
        ),
    ] = 1,
) -> None:
    """Time the partition kernel against its targets, the numpy reference and
    scikit-learn's Lloyd step (install the `bench` extra for it), and print a table of
    medians, ratios and whether each target is met.

    The calibration printed before and after the table is the time of a fixed workload
    (numpy and Python): divide two benches' times by their calibrations to compare them
    across machines or hours; a warning says when it changed during the bench. On a
    shared machine, whose speed changes within minutes, --rounds 3 judges the targets
    by the median of three rounds, and shows each round's rows and their range."""
    from ..bench._bench import (
        TABLE_HEADER,
        calibration_ms,
        load_warning,
        machine,
        run_benchmarks,
        speed_warning,
    )
    from ..scenarios._scenario import ScenarioError, load_scenario

    if startup is not None:
        # Before anything is printed or timed: a wrong file wastes no calibration.
        try:
            load_scenario(startup)
        except ScenarioError as exc:
            _fail(f"--startup {startup}:\n{exc}", code=2)
    for key, value in machine().items():
        typer.echo(f"{key}: {value}")
    warning = load_warning()
    if warning:
        typer.echo(warning, err=True)
    before = calibration_ms()
    typer.echo(f"calibration (a fixed workload): {before:.2f} ms")
    typer.echo(TABLE_HEADER)
    run_benchmarks(repeat=repeat, quick=quick, example=startup, rounds=rounds, report=typer.echo)
    after = calibration_ms()
    typer.echo(f"calibration after the table: {after:.2f} ms")
    warning = speed_warning(before, after)
    if warning:
        typer.echo(warning, err=True)


def _version(value: bool) -> None:
    if value:
        from .. import __version__

        typer.echo(f"gvsearch {__version__}")
        raise typer.Exit()


@app.callback()
def _options(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    """Plan and simulate multi-agent searches with heterogeneous sensors (generalized
    Voronoi partitions, HSDS and HCDS)."""


@app.command()
def ros2(
    scenario: Annotated[Path, typer.Argument(help="Scenario TOML file.")],
    robots: Annotated[
        str | None,
        typer.Option(help="Comma-separated robot indices to run here (default: all)."),
    ] = None,
    external: Annotated[
        bool,
        typer.Option(help="Publish cmd_vel and read measured_pose instead of simulating."),
    ] = False,
    state_dir: Annotated[
        Path, typer.Option(help="Where nodes save their state; a restart resumes from it.")
    ] = Path("ros_state"),
    timeout: Annotated[
        float, typer.Option(help="Seconds of silence after which a peer counts as gone.", min=0)
    ] = 3.0,
    max_time: Annotated[
        float | None, typer.Option(help="Override the scenario's max_time.", min=0)
    ] = None,
    period: Annotated[
        float, typer.Option(help="Wall-clock seconds each time instant lasts at least.", min=0)
    ] = 0.0,
    teardown_timeout: Annotated[
        float,
        typer.Option(
            help="Seconds the ROS teardown may take once every track is saved; past "
            "them the process ends with status 1 and its threads' tracebacks (a Fast DDS "
            "teardown that hangs). 0 waits as long as it takes.",
            min=0,
        ),
    ] = 60.0,
) -> None:
    """Run robots of SCENARIO as ROS 2 nodes, one per robot, namespaced `/robot_<i>/`.

    Each publishes pose (PoseStamped), path (nav_msgs/Path), state and search events
    and listens to its peers'. Needs the ros extra: pip install "gvsearch[ros]".
    """
    from ..ros import NodeConfig, RosUnavailable, run_robots
    from ..scenarios._scenario import ScenarioError, load_scenario

    try:
        sc = load_scenario(scenario)
    except ScenarioError as exc:
        _fail(f"{scenario}:\n{exc}", code=2)
    n = len(sc.agent_list())
    try:
        chosen = list(range(n)) if robots is None else [int(r) for r in robots.split(",")]
    except ValueError:
        _fail(f"--robots must be comma-separated integers, got {robots!r}", code=2)
    bad = [r for r in chosen if not 0 <= r < n]
    if bad:
        _fail(f"--robots {bad} are not robots of {scenario} (0..{n - 1})", code=2)
    config = NodeConfig(
        state_dir=state_dir,
        timeout=timeout,
        external=external,
        max_time=max_time,
        period=period,
        teardown=teardown_timeout,
    )
    try:
        tracks = run_robots(sc, chosen, config)
    except RosUnavailable as exc:
        _fail(str(exc))
    for i, tr in sorted(tracks.items()):
        err.print(f"robot {i}: {len(tr.times)} instants, last t = {tr.times[-1]}", highlight=False)


def main() -> None:
    """The command line (``gvsearch.cli.main``, the script's entry point, calls it)."""
    # A command's imports (numba's type system, pydantic's models, matplotlib's artists)
    # build hundreds of thousands of objects that live until the process ends, and each
    # full collection searches them all for cycles: a tenth of a short run's time. Full
    # collections a tenth as often; the young generations are collected as usual.
    young, middle, full = gc.get_threshold()
    gc.set_threshold(young, middle, 10 * full)
    try:
        app(prog_name="gvsearch")
    finally:
        # Everything is written and closed by now. Shutting down, the interpreter would
        # first search the whole heap (numba's and matplotlib's hundreds of thousands of
        # objects) for garbage cycles: a fifth of a short run's time, for nothing, since
        # the process is ending. Frozen objects are left out of that search.
        gc.freeze()


if __name__ == "__main__":
    main()
