"""Benchmarks of the partition kernel against its targets and the baselines users would
otherwise pick.

Run by hand (``gvsearch bench`` or ``python benchmarks/bench.py``), never from the
test suite. Every ratio compares timings measured in this same process, interleaved
call by call where two timings are compared, so that a machine whose load changes
while the benchmark runs slows both sides alike.
"""

from __future__ import annotations

import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core._partition import Team, Workspace, evaluate
from ..core._sensors import GaussianSensor, QuadraticSensor
from ..space._domain import Box, Domain
from ..space._grid import Grid

__all__ = [
    "TABLE_HEADER",
    "BenchRow",
    "Target",
    "format_row",
    "load_warning",
    "machine",
    "median_row",
    "run_benchmarks",
]


@dataclass(frozen=True)
class Target:
    """A goal for one row: a time at most ``value`` ms (``kind="ms"``) or a speed-up
    (baseline time over gvsearch's) of at least ``value`` (``kind="speedup"``)."""

    kind: str
    value: float
    text: str | None = None  # how the table states it, when not in those terms

    def describe(self) -> str:
        if self.text is not None:
            return self.text
        if self.kind == "ms":
            return f"<= {_ms(self.value)} ms"
        return f">= {self.value:.1f}x"

    def met(self, row: BenchRow) -> bool | None:
        if self.kind == "ms":
            return row.median_ms <= self.value
        return None if row.ratio is None else row.ratio >= self.value


@dataclass
class BenchRow:
    """One line of the table: gvsearch's median, its baseline's and the target."""

    case: str
    median_ms: float
    baseline: str = "-"
    baseline_ms: float | None = None
    target: Target | None = None
    speedup: float | None = None  # where it is not baseline_ms / median_ms (see median_row)

    @property
    def ratio(self) -> float | None:
        """Speed-up: baseline time over gvsearch's."""
        if self.speedup is not None:
            return self.speedup
        return None if self.baseline_ms is None else self.baseline_ms / self.median_ms

    @property
    def passed(self) -> bool | None:
        """Whether the target is met; None without a target (or without its baseline)."""
        return None if self.target is None else self.target.met(self)


def machine() -> dict[str, str]:
    """Cores, CPU model, numba threads, Python, and the load average."""
    import numba

    model = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info = {
        "cpu": model,
        "cores": str(os.cpu_count()),
        "numba": numba.__version__,
        "numba threads": str(numba.get_num_threads()),
        "python": platform.python_version(),
    }
    if hasattr(os, "getloadavg"):
        info["load average"] = " ".join(f"{x:.2f}" for x in os.getloadavg())
    return info


def load_warning() -> str | None:
    """A warning when other processes keep about a core busy (1-minute load average
    above 1, or above the core count on one core), else None.

    The kernel runs one thread per core and each pass waits for its slowest thread, so
    a single busy core slows every 2-thread pass: measured here, 2-4x with one other
    job on a 2-core machine, a load average of 1.3-1.9.
    """
    if not hasattr(os, "getloadavg"):
        return None
    load, cores = os.getloadavg()[0], os.cpu_count() or 1
    if load <= min(1.0, cores):
        return None
    return (
        f"WARNING: the machine is busy (load average {load:.1f} on {cores} cores): other "
        "processes share the cores, so absolute times are inflated; ratios measured "
        "call by call in this process are the trustworthy numbers"
    )


#: Relative change of :func:`calibration_ms` during a bench above which its timings are
#: flagged: two idle runs minutes apart differ by up to 8 % here.
SPEED_CHANGE = 0.15


def calibration_ms(repeat: int = 7) -> float:
    """The time of a fixed workload, the fastest of ``repeat``: how fast the machine runs
    now, to set beside timings taken at other times or on other machines.

    The workload is one exp and one sum over 2^20 doubles (numpy, one thread) and
    2 x 10^5 turns of a Python loop: the floating-point, memory and interpreter work a
    pass is made of. Shared virtual machines change speed by up to 1.8x within an hour
    here, with no process of one's own running; divide two benches' times by their
    calibrations to compare them.
    """
    x = np.linspace(-5.0, 5.0, 1 << 20)
    out = np.empty_like(x)

    def work() -> None:
        np.exp(x, out=out)
        out.sum()
        total = 0
        for i in range(200_000):
            total += i

    return 1e3 * min(_times(work, repeat, 0.0))


def speed_warning(before_ms: float, after_ms: float) -> str | None:
    """A warning when the calibration changed by more than :data:`SPEED_CHANGE` between
    the start and the end of a bench (the machine's speed changed under it), else None."""
    change = after_ms / before_ms - 1.0
    if abs(change) <= SPEED_CHANGE:
        return None
    return (
        f"WARNING: the machine's speed changed during the bench (calibration {before_ms:.1f} "
        f"ms before, {after_ms:.1f} ms after, {change:+.0%}): timings taken at different "
        "moments are not comparable; the ratios measured call by call still are"
    )


def _times(fn: Callable[[], object], repeat: int, warmup_s: float) -> list[float]:
    # Compile, then run for a while first: on shared virtual machines the first calls
    # after a pause are markedly slower than the steady state a simulation sees.
    fn()
    start = time.perf_counter()
    while time.perf_counter() - start < warmup_s:
        fn()
    out = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


def _median_ms(fn: Callable[[], object], repeat: int, warmup_s: float = 1.0) -> float:
    return 1e3 * float(np.median(_times(fn, repeat, warmup_s)))


def _paired_ms(
    a: Callable[[], object], b: Callable[[], object], repeat: int, warmup_s: float
) -> tuple[float, float]:
    """Medians of ``a`` and ``b`` timed alternately, call by call."""
    a()
    b()
    start = time.perf_counter()
    while time.perf_counter() - start < warmup_s:
        a()
        b()
    ta, tb = [], []
    for _ in range(repeat):
        ta += _times(a, 1, 0.0)
        tb += _times(b, 1, 0.0)
    return 1e3 * float(np.median(ta)), 1e3 * float(np.median(tb))


def _gaussian_team(rng, n: int, side: float, ndim: int = 2) -> list[GaussianSensor]:
    # Reach (1/sqrt(alpha)) about the spacing between agents.
    spacing = side / n ** (1 / ndim)
    return [
        GaussianSensor(rng.uniform(0.5, 0.95), rng.uniform(0.5, 2.0) / spacing**2)
        for _ in range(n)
    ]


def _pass(space, pos, team, phi, *, backend="numba", search=False):
    domain = space if isinstance(space, Domain) else Box(space)
    t, ws = Team(team), Workspace(domain.grid)
    return lambda: evaluate(domain, pos, t, phi, search=search, backend=backend, workspace=ws)


@dataclass(frozen=True)
class _Settings:
    repeat: int
    warmup_s: float
    baselines: bool  # time the slow baselines (numpy reference, scikit-learn)


def bench_quadratic(s: _Settings, *, n_agents: int = 32, cells: int = 1024) -> BenchRow:
    """Standard Voronoi (Quadratic sensors), non-uniform density: masses and centroids."""
    rng = np.random.default_rng(3)
    grid = Grid.square(10.0, cells)
    pos = rng.uniform(0, 10, (n_agents, 2))
    team = [QuadraticSensor()] * n_agents
    phi = 0.2 + 0.8 * rng.random(grid.shape)
    fast = _median_ms(_pass(grid, pos, team, phi), s.repeat, s.warmup_s)
    ref = _median_ms(_pass(grid, pos, team, phi, backend="numpy"), 1, 0.0) if s.baselines else None
    return BenchRow(
        f"centroids, {n_agents} Quadratic agents, {cells}² cells, random phi",
        fast,
        "numpy reference",
        ref,
        Target("ms", 1.5),
    )


def bench_large_2d(s: _Settings, *, n_agents: int = 1000, cells: int = 1024) -> BenchRow:
    rng = np.random.default_rng(0)
    grid = Grid.square(10.0, cells)
    pos = rng.uniform(0, 10, (n_agents, 2))
    team = _gaussian_team(rng, n_agents, 10.0)
    phi = grid.uniform()
    fast = _median_ms(_pass(grid, pos, team, phi), s.repeat, s.warmup_s)
    ref = _median_ms(_pass(grid, pos, team, phi, backend="numpy"), 1, 0.0) if s.baselines else None
    return BenchRow(
        f"partition + centroids, {n_agents} Gaussian agents, {cells}² cells",
        fast,
        "numpy reference",
        ref,
        Target("ms", 5.0),
    )


class _DiscWithHoles(Domain):
    """A disc with round holes on a grid: the kind of area a real search has."""

    def __init__(self, grid: Grid) -> None:
        self.grid = grid
        x, y = grid.centers()
        r2 = (x - 5.0) ** 2 + (y - 5.0) ** 2
        mask = r2 <= 4.8**2
        for cx, cy, r in ((3.0, 4.0, 0.8), (6.5, 6.0, 1.2), (6.0, 2.5, 0.5)):
            mask &= (x - cx) ** 2 + (y - cy) ** 2 > r * r
        self._mask = mask

    @property
    def mask(self):
        return self._mask

    def contains(self, points):
        return np.ones(len(points), dtype=bool)  # the bench places agents itself

    def project(self, points):
        return np.asarray(points, dtype=float)


def bench_masked(s: _Settings, *, n_agents: int = 1000, cells: int = 1024) -> BenchRow:
    """The same pass on a disc with holes (about 70 % of the cells) and on the full grid."""
    rng = np.random.default_rng(4)
    grid = Grid.square(10.0, cells)
    domain = _DiscWithHoles(grid)
    pos = rng.uniform(0, 10, (n_agents, 2))
    team = _gaussian_team(rng, n_agents, 10.0)
    phi = domain.restrict("phi", grid.uniform())
    masked, full = _paired_ms(
        _pass(domain, pos, team, phi), _pass(grid, pos, team, phi), s.repeat, s.warmup_s
    )
    share = 100 * domain.n_cells / grid.n_cells
    return BenchRow(
        f"masked pass (disc with holes, {share:.0f} % of {cells}² cells), {n_agents} agents",
        masked,
        "same grid unmasked",
        full,
        Target("speedup", 1 / 1.1, "<= 1.1x the unmasked time"),
    )


def bench_3d(s: _Settings, *, n_agents: int = 200, cells: int = 128) -> BenchRow:
    rng = np.random.default_rng(2)
    grid = Grid([0, 0, 0], [10, 10, 10], (cells,) * 3)
    pos = rng.uniform(0, 10, (n_agents, 3))
    team = _gaussian_team(rng, n_agents, 10.0, ndim=3)
    phi = grid.uniform()
    fast = _median_ms(_pass(grid, pos, team, phi), s.repeat, s.warmup_s)
    return BenchRow(
        f"3-D pass, {n_agents} Gaussian agents, {cells}³ cells", fast, target=Target("ms", 15.0)
    )


def bench_small(s: _Settings, *, cells: int = 100) -> BenchRow:
    """Per-call cost of a search pass on a small grid: what a learning environment calls."""
    grid = Grid.square(10.0, cells)
    team = [GaussianSensor(0.8, a) for a in (0.6, 0.08, 0.05, 0.2, 0.3)]
    pos = np.array([[1.0, 1.0], [1.5, 1.0], [1.0, 1.5], [1.5, 1.5], [2.0, 2.0]])
    phi = grid.uniform()
    fast = _median_ms(_pass(grid, pos, team, phi, search=True), 50 * s.repeat, s.warmup_s)
    ref = _median_ms(_pass(grid, pos, team, phi, backend="numpy", search=True), s.repeat, 0.0)
    return BenchRow(
        f"search pass, 5 agents, {cells}² cells (per call)",
        fast,
        "numpy reference",
        ref,
        Target("ms", 0.05),
    )


def bench_lloyd(s: _Settings, *, n_centres: int = 1000, cells: int = 1024) -> BenchRow:
    """Case 4 (standard Voronoi, uniform sensors) against scikit-learn's Lloyd step.

    The speed-up is the median of a few pairs, each one scikit-learn fit and the median
    of a burst of passes timed just before it: the two are seconds apart, not a whole
    case, on a machine whose speed changes within minutes."""
    grid = Grid.square(10.0, cells)
    rng = np.random.default_rng(1)
    pos = rng.uniform(0, 10, (n_centres, 2))
    phi = 0.2 + 0.8 * rng.random(grid.shape)
    team = [QuadraticSensor()] * n_centres
    run = _pass(grid, pos, team, phi)
    case = f"Case 4 Lloyd step, {n_centres} centres, {cells**2} points"
    target = Target("speedup", 300.0)
    try:
        from sklearn.cluster import KMeans
    except ImportError:
        fast = _median_ms(run, s.repeat, s.warmup_s)
        return BenchRow(f"{case} (scikit-learn missing)", fast, "sklearn KMeans", None, target)
    if not s.baselines:
        fast = _median_ms(run, s.repeat, s.warmup_s)
        return BenchRow(case, fast, "sklearn KMeans lloyd", None, target)
    points = grid.points()
    weights = phi.ravel()

    def lloyd():
        return KMeans(n_clusters=n_centres, init=pos, n_init=1, max_iter=1, algorithm="lloyd").fit(
            points, sample_weight=weights
        )

    _times(run, 1, s.warmup_s)
    fitted = lloyd()  # scikit-learn's first fit, untimed, as the passes' warm-up is
    n_fits = max(1, s.repeat // 5)
    ours: list[float] = []
    theirs: list[float] = []
    ratios: list[float] = []
    for _ in range(n_fits):
        burst = _times(run, max(1, s.repeat // n_fits), 0.0)
        t = time.perf_counter()
        fitted = lloyd()
        theirs.append(time.perf_counter() - t)
        ours += burst
        ratios.append(theirs[-1] / float(np.median(burst)))
    centres = evaluate(Box(grid), pos, Team(team), phi, search=False, backend="numba").centroids
    diff = float(np.abs(fitted.cluster_centers_ - centres).max())
    return BenchRow(
        f"{case} (max Δ {diff:.1e})",
        1e3 * float(np.median(ours)),
        "sklearn KMeans lloyd",
        1e3 * float(np.median(theirs)),
        target,
        float(np.median(ratios)),
    )


def _import_ms(repeat: int) -> float:
    # What `python -X importtime -c "import gvsearch"` reports for gvsearch itself.
    times = []
    for _ in range(repeat):
        err = subprocess.run(
            [sys.executable, "-X", "importtime", "-c", "import gvsearch"],
            check=True,
            capture_output=True,
            text=True,
        ).stderr
        match = re.search(r"\|\s*(\d+)\s*\|\s*gvsearch\s*$", err, flags=re.MULTILINE)
        if match is None:
            raise RuntimeError(f"no import time for gvsearch in:\n{err[-2000:]}")
        times.append(int(match.group(1)) / 1e3)
    return float(np.median(times))


def bench_startup(example: Path, *, repeat: int = 3) -> list[BenchRow]:
    """`import gvsearch`, and a whole `gvsearch run` of ``example`` (figures included)
    with an empty numba cache (cold: compiling) and with a filled one (warm)."""
    rows = [BenchRow("`import gvsearch`", _import_ms(repeat), target=Target("ms", 500.0))]
    cache = Path(tempfile.mkdtemp(prefix="gvsearch-numba-cache-"))
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}

    def run_once() -> float:
        out = Path(tempfile.mkdtemp()) / "out"
        cmd = [sys.executable, "-m", "gvsearch", "run", str(example), "--out", str(out), "--quiet"]
        try:
            t = time.perf_counter()
            subprocess.run(cmd, check=True, env=env, capture_output=True)
            return 1e3 * (time.perf_counter() - t)
        finally:
            shutil.rmtree(out.parent, ignore_errors=True)

    try:
        cold = run_once()
        warm = float(np.median([run_once() for _ in range(repeat)]))
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    name = f"`gvsearch run {example.name}`"
    rows.append(BenchRow(f"{name}, cold (empty numba cache)", cold, target=Target("ms", 8000.0)))
    rows.append(BenchRow(f"{name}, warm", warm, target=Target("ms", 2000.0)))
    return rows


def run_benchmarks(
    *,
    repeat: int = 15,
    quick: bool = False,
    example: Path | None = None,
    rounds: int = 1,
    report: Callable[[str], None] = print,
) -> list[BenchRow]:
    """Run every case at the targets' sizes and return the rows.

    ``quick`` runs each case a few times with a short warm-up and skips the baselines
    that take seconds (the numpy reference on a million cells, scikit-learn), so their
    speed-ups are left blank; the whole-run rows come only with ``example``.

    ``rounds`` above 1 runs the kernel's cases that many times, one round after
    another, reports each round's rows and then, for each case, the median of the
    rounds' medians, baselines and speed-ups (:func:`median_row`), which the returned
    rows are: on a shared machine, whose speed changes within minutes, one round
    judges the minutes it ran in. The whole-run rows (each already the median of
    three runs) come once, after the rounds.

    Raises
    ------
    ScenarioError
        If ``example`` is not a valid scenario file, before any benchmark runs.
    ValueError
        If ``rounds`` is not a positive integer.
    """
    if isinstance(rounds, bool) or int(rounds) != rounds or rounds < 1:
        raise ValueError(f"rounds must be a positive integer, got {rounds!r}")
    if example is not None:
        from ..scenarios._scenario import load_scenario

        load_scenario(example)
    s = (
        _Settings(repeat=min(repeat, 3), warmup_s=0.1, baselines=False)
        if quick
        else _Settings(repeat=repeat, warmup_s=1.0, baselines=True)
    )
    cases: Sequence[Callable[[_Settings], BenchRow]] = (
        bench_quadratic,
        bench_large_2d,
        bench_masked,
        bench_3d,
        bench_small,
        # scikit-learn last: its own OpenMP runtime's threads linger and slow what follows.
        bench_lloyd,
    )
    by_case: list[list[BenchRow]] = [[] for _ in cases]
    for r in range(rounds):
        if rounds > 1:
            report(_marker(f"round {r + 1} of {rounds}"))
        for runs, case in zip(by_case, cases, strict=True):
            runs.append(case(s))
            report(format_row(runs[-1]))
    rows = [runs[0] if rounds == 1 else median_row(runs) for runs in by_case]
    if rounds > 1:
        report(_marker(f"median of the {rounds} rounds"))
        for row in rows:
            report(format_row(row))
    if example is not None:
        for row in bench_startup(example, repeat=1 if quick else 3):
            rows.append(row)
            report(format_row(row))
    return rows


def median_row(runs: Sequence[BenchRow]) -> BenchRow:
    """One case's rows of several rounds as one: the median of their medians, of
    their baselines and of their speed-ups (none where a round had no baseline), judged
    against the target; the case says over how many rounds and the range of gvsearch's
    medians.

    The speed-up is the median of the rounds' own, not the ratio of the two medians: a
    round times its case and baseline in the same minutes, and the two medians may come
    from rounds whose machine ran at different speeds."""
    times = [r.median_ms for r in runs]
    bases = [r.baseline_ms for r in runs]
    ratios = [r.ratio for r in runs]
    first = runs[0]
    spread = f"{len(runs)} rounds: {_ms(min(times))}-{_ms(max(times))} ms"
    complete = all(b is not None for b in bases)
    return BenchRow(
        f"{first.case} ({spread})",
        float(np.median(times)),
        first.baseline,
        float(np.median(bases)) if complete else None,  # type: ignore[arg-type]
        first.target,
        float(np.median(ratios)) if complete else None,  # type: ignore[arg-type]
    )


def _marker(text: str) -> str:
    # A row of the table that says what the rows below it are.
    return f"| *{text}* | | | | | | |"


def _ms(value: float) -> str:
    return f"{value:.3f}" if value < 1 else f"{value:.2f}" if value < 100 else f"{value:.0f}"


def format_row(row: BenchRow) -> str:
    """One markdown table row; speed-ups with one decimal (``0.4x``, never ``0x``)."""
    base = "-" if row.baseline_ms is None else _ms(row.baseline_ms)
    r = row.ratio
    ratio = "-" if r is None else f"{r:.1f}x" if r >= 0.1 else f"{r:.2g}x"
    target = "-" if row.target is None else row.target.describe()
    verdict = {True: "pass", False: "FAIL", None: "-"}[row.passed]
    return (
        f"| {row.case} | {_ms(row.median_ms)} | {row.baseline} | {base} | {ratio} "
        f"| {target} | {verdict} |"
    )


TABLE_HEADER = (
    "| case | gvsearch median (ms) | baseline | baseline (ms) | speed-up | target | met |\n"
    "|---|---|---|---|---|---|---|"
)
