"""The ``gvsearch`` command line."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from ..scenarios._scenario import ScenarioError, load_scenario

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


def _fail(message: str, code: int = 1) -> None:
    err.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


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
        bool, typer.Option("--figures/--no-figures", help="Write the PNG figures.")
    ] = True,
    checkpoint_every: Annotated[
        int | None,
        typer.Option(help="Write a checkpoint every N time steps (to OUT.checkpoint/).", min=1),
    ] = None,
    resume: Annotated[
        Path | None,
        typer.Option(help="Continue the interrupted run whose --out was this folder."),
    ] = None,
) -> None:
    """Run one scenario and write summary.json, trajectories.csv, uncertainty.csv,
    result.nc, the resolved scenario.toml and figures into OUT.

    OUT appears only when everything was written: a failed or interrupted run leaves
    no OUT behind. Ctrl-C stops after the current time step and keeps a checkpoint in
    OUT.checkpoint/, as --checkpoint-every N does every N steps; `gvsearch run
    --resume OUT` continues from it and gives the same results as an uninterrupted run.
    """
    from ..runs._runner import RunInterrupted
    from ..runs._runner import run as run_scenario

    _agg()
    if resume is not None:
        out = resume
    elif scenario is None or out is None:
        _fail("give SCENARIO and --out DIR, or --resume DIR", code=2)
    if scenario is not None and scenario.is_dir():
        _fail(f"{scenario} is a directory; give a scenario TOML file", code=2)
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
            figures=None if figures else False,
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
        extra = f" --checkpoint-every {checkpoint_every}" if checkpoint_every else ""
        _fail(f"{exc}. Resume with: gvsearch run --resume {exc.out}{extra}", code=130)
    except FileNotFoundError as exc:
        _fail(str(exc), code=2)
    except KeyboardInterrupt:
        _fail(f"interrupted while writing {out}; nothing was written", code=130)
    except ValueError as exc:
        _fail(str(exc))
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


@app.command()
def validate(
    scenario: Annotated[Path, typer.Argument(help="Scenario or sweep TOML file.")],
) -> None:
    """Check a scenario file, or a sweep file (one with a [sweep] table) and every
    scenario it builds, without running anything; exits 2 naming every bad key.
    """
    from ..scenarios._scenario import read_toml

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
) -> None:
    """(Re)draw the figures of a saved run into its folder."""
    from ..results._result import SearchResult
    from ..runs._outputs import write_figures

    _agg()
    nc = result_dir / "result.nc"
    if not nc.is_file():
        _fail(f"{nc} not found; give a folder written by `gvsearch run`")
    for path in write_figures(SearchResult.load(nc), result_dir):
        typer.echo(str(path))


@app.command()
def animate(
    result_dir: Annotated[Path, typer.Argument(help="A folder written by `gvsearch run`.")],
    fmt: Annotated[str, typer.Option("--format", "-f", help="gif or mp4.")] = "gif",
    fps: Annotated[int, typer.Option(help="Frames per second.", min=1)] = 8,
    every: Annotated[int, typer.Option(help="Draw every N-th time instant.", min=1)] = 1,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Output file [RESULT_DIR/animation.FMT].")
    ] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Render a saved 2-D run over time: density, cell boundaries, agents and trails.

    GIF through Pillow; MP4 through the ffmpeg that imageio-ffmpeg bundles.
    """
    from ..figures._plot import animate as render
    from ..results._result import SearchResult

    _agg()
    if fmt not in ("gif", "mp4"):
        _fail(f"--format must be gif or mp4, got {fmt!r}", code=2)
    nc = result_dir / "result.nc"
    if not nc.is_file():
        _fail(f"{nc} not found; give a folder written by `gvsearch run`")
    target = out or result_dir / f"animation.{fmt}"
    if target.suffix.lower() != f".{fmt}":
        _fail(f"--out {target} does not end in .{fmt}", code=2)
    result = SearchResult.load(nc)
    bar = ProgressBar(result.time.size, quiet=quiet, label="rendering")
    try:
        render(
            result,
            target,
            fps=fps,
            every=every,
            progress=lambda done, total: bar.update(done, f"frame {done}/{total}"),
        )
    except (ValueError, ImportError) as exc:
        bar.close()
        _fail(str(exc))
    bar.close()
    typer.echo(str(target))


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
    claims = run_all(out, cells=cells, dpi=dpi, progress=say)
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
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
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
        table = run_sweep(
            spec, out, workers=workers, scheduler=scheduler, resume=resume, progress=report
        )
    except SweepError as exc:
        bar.close()
        _fail(str(exc), code=2)
    except KeyboardInterrupt:
        bar.close()
        _fail(f"interrupted; finished runs are in {out}; rerun with --resume", code=130)
    bar.close()
    failed = int((table["status"] != "ok").sum())
    typer.echo(f"{len(table)} runs, {failed} failed; results in {out}/")
    raise typer.Exit(min(failed, 125))


@app.command()
def bench(
    repeat: Annotated[int, typer.Option(help="Timed repetitions per case.", min=1)] = 15,
    quick: Annotated[bool, typer.Option(help="Smaller problems, for a fast look.")] = False,
    startup: Annotated[
        Path | None, typer.Option(help="Also time cold and warm `gvsearch run` on this file.")
    ] = None,
) -> None:
    """Time the partition kernel against the numpy reference and scikit-learn's Lloyd
    step (install the `bench` extra for it), and print a table of medians and ratios."""
    from ..bench._bench import TABLE_HEADER, machine, run_benchmarks

    for key, value in machine().items():
        typer.echo(f"{key}: {value}")
    typer.echo(TABLE_HEADER)
    run_benchmarks(repeat=repeat, quick=quick, example=startup, report=typer.echo)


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


def main() -> None:
    """Entry point of the ``gvsearch`` script."""
    app(prog_name="gvsearch")


if __name__ == "__main__":
    main()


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
) -> None:
    """Run robots of SCENARIO as ROS 2 nodes, one per robot, namespaced /robot_<i>/.

    Each publishes pose (PoseStamped), path (nav_msgs/Path), state and search events
    and listens to its peers'. Needs the ros extra: pip install "gvsearch[ros]".
    """
    from ..ros import NodeConfig, RosUnavailable, run_robots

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
        state_dir=state_dir, timeout=timeout, external=external, max_time=max_time, period=period
    )
    try:
        tracks = run_robots(sc, chosen, config)
    except RosUnavailable as exc:
        _fail(str(exc))
    for i, tr in sorted(tracks.items()):
        err.print(f"robot {i}: {len(tr.times)} instants, last t = {tr.times[-1]}", highlight=False)
