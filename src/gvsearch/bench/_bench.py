"""Benchmarks of the partition kernel against the baselines users would otherwise pick.

Run by hand (``gvsearch bench`` or ``python benchmarks/bench.py``), never from the
test suite. Every ratio compares timings measured in this same process.
"""

from __future__ import annotations

import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core._partition import Team, Workspace, evaluate
from ..core._sensors import GaussianSensor, QuadraticSensor
from ..space._domain import Box
from ..space._grid import Grid

__all__ = ["BenchRow", "machine", "run_benchmarks"]


@dataclass
class BenchRow:
    case: str
    median_ms: float
    baseline: str
    baseline_ms: float | None
    target: str

    @property
    def ratio(self) -> float | None:
        return None if self.baseline_ms is None else self.baseline_ms / self.median_ms


def machine() -> dict[str, str]:
    """Cores, CPU model, numba threads and threading layer."""
    import numba

    model = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": model,
        "cores": str(os.cpu_count()),
        "numba": numba.__version__,
        "numba threads": str(numba.get_num_threads()),
        "python": platform.python_version(),
    }


def _median_ms(fn: Callable[[], object], repeat: int, warmup_s: float = 1.0) -> float:
    # Compile, then run for a while first: on shared virtual machines the first calls
    # after a pause are markedly slower than the steady state a simulation sees.
    fn()
    start = time.perf_counter()
    while time.perf_counter() - start < warmup_s:
        fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * float(np.median(times))


def _gaussian_team(rng, n: int, side: float) -> list[GaussianSensor]:
    # Reach (1/sqrt(alpha)) about the spacing between agents.
    spacing = side / np.sqrt(n)
    return [
        GaussianSensor(rng.uniform(0.5, 0.95), rng.uniform(0.5, 2.0) / spacing**2)
        for _ in range(n)
    ]


def _pass(grid, pos, team, phi, *, backend="numba", search=False):
    t, ws = Team(team), Workspace(grid)
    return lambda: evaluate(Box(grid), pos, t, phi, search=search, backend=backend, workspace=ws)


def bench_large_2d(repeat: int, *, n_agents=1000, cells=1024) -> BenchRow:
    rng = np.random.default_rng(0)
    grid = Grid.square(10.0, cells)
    pos = rng.uniform(0, 10, (n_agents, 2))
    team = _gaussian_team(rng, n_agents, 10.0)
    phi = grid.uniform()
    fast = _median_ms(_pass(grid, pos, team, phi), repeat)
    ref = _median_ms(_pass(grid, pos, team, phi, backend="numpy"), 1, warmup_s=0.0)
    return BenchRow(
        f"2-D pass, N={n_agents}, {cells}² cells",
        fast,
        "numpy reference",
        ref,
        "<= 10 ms, >= 100x",
    )


def bench_lloyd(repeat: int, *, n_centres=1000, cells=1024) -> BenchRow:
    grid = Grid.square(10.0, cells)
    rng = np.random.default_rng(1)
    pos = rng.uniform(0, 10, (n_centres, 2))
    phi = 0.2 + 0.8 * rng.random(grid.shape)
    team = [QuadraticSensor()] * n_centres
    fast = _median_ms(_pass(grid, pos, team, phi), repeat)
    try:
        from sklearn.cluster import KMeans
    except ImportError:
        return BenchRow(
            "Case 4 Lloyd step (sklearn missing)", fast, "sklearn KMeans", None, ">= 100x"
        )
    points = grid.points()
    weights = phi.ravel()

    def lloyd():
        return KMeans(n_clusters=n_centres, init=pos, n_init=1, max_iter=1, algorithm="lloyd").fit(
            points, sample_weight=weights
        )

    ref = _median_ms(lloyd, max(1, repeat // 5), warmup_s=0.0)
    ours = evaluate(Box(grid), pos, Team(team), phi, search=False, backend="numba").centroids
    diff = float(np.abs(lloyd().cluster_centers_ - ours).max())
    return BenchRow(
        f"Case 4 Lloyd step, {n_centres} centres, {cells**2} points (max |Δ| {diff:.1e})",
        fast,
        "sklearn KMeans lloyd",
        ref,
        ">= 100x",
    )


def bench_3d(repeat: int, *, n_agents=200, cells=128) -> BenchRow:
    rng = np.random.default_rng(2)
    grid = Grid([0, 0, 0], [10, 10, 10], (cells,) * 3)
    pos = rng.uniform(0, 10, (n_agents, 3))
    spacing = 10.0 / n_agents ** (1 / 3)
    team = [
        GaussianSensor(rng.uniform(0.5, 0.95), rng.uniform(0.5, 2.0) / spacing**2)
        for _ in range(n_agents)
    ]
    phi = grid.uniform()
    fast = _median_ms(_pass(grid, pos, team, phi), repeat)
    return BenchRow(f"3-D pass, N={n_agents}, {cells}³ cells", fast, "-", None, "<= 60 ms")


def bench_hcds_step(repeat: int) -> BenchRow:
    from ..strategies._control import Proportional

    grid = Grid.square(10.0, 200)
    alphas = (0.6, 0.08, 0.05, 0.2, 0.3)
    team = [GaussianSensor(0.8, a) for a in alphas]
    pos = np.array([[1.0, 1.0], [1.5, 1.0], [1.0, 1.5], [1.5, 1.5], [2.0, 2.0]])
    t, ws = Team(team), Workspace(grid)
    law = Proportional(0.5)
    state = {
        "pos": pos,
        "res": evaluate(
            Box(grid), pos, t, grid.uniform(), search=False, backend="numba", workspace=ws
        ),
    }

    def step():
        res = state["res"]
        p = grid.clip(state["pos"] + law.velocity(state["pos"], res.centroids))
        state["pos"] = p
        state["res"] = evaluate(
            Box(grid), p, t, res.phi, search=True, backend="numba", workspace=ws
        )

    fast = _median_ms(step, repeat * 10)
    ref_t = Team(team)

    def ref_step():
        evaluate(Box(grid), state["pos"], ref_t, state["res"].phi, search=True, backend="numpy")

    ref = _median_ms(ref_step, repeat)
    return BenchRow(
        "HCDS time step, 5 agents, 200² cells", fast, "numpy reference", ref, "<= 1 ms"
    )


def bench_startup(example: Path) -> list[BenchRow]:
    """Cold (empty numba cache) and warm start of `gvsearch run` on a paper example."""
    rows = []
    cache = Path(tempfile.mkdtemp(prefix="gvsearch-numba-cache-"))
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    try:
        for label in ("cold", "warm"):
            out = Path(tempfile.mkdtemp()) / "out"
            t = time.perf_counter()
            subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "gvsearch",
                    "run",
                    str(example),
                    "--out",
                    str(out),
                    "--quiet",
                    "--no-figures",
                ],
                check=True,
                env=env,
                capture_output=True,
            )
            rows.append(
                BenchRow(
                    f"`gvsearch run {example.name}` ({label} numba cache)",
                    1e3 * (time.perf_counter() - t),
                    "-",
                    None,
                    "-",
                )
            )
            shutil.rmtree(out.parent, ignore_errors=True)
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    return rows


def run_benchmarks(
    *,
    repeat: int = 15,
    quick: bool = False,
    example: Path | None = None,
    report: Callable[[str], None] = print,
) -> list[BenchRow]:
    """Run every case and return the rows (``quick`` shrinks the problem sizes).

    Raises
    ------
    ScenarioError
        If ``example`` is not a valid scenario file, before any benchmark runs.
    """
    if example is not None:
        from ..scenarios._scenario import load_scenario

        load_scenario(example)
    cells = 256 if quick else 1024
    rows = []
    # scikit-learn last: its own OpenMP runtime's threads linger and slow what follows.
    for fn in (
        lambda: bench_large_2d(repeat, cells=cells, n_agents=250 if quick else 1000),
        lambda: bench_3d(repeat, cells=48 if quick else 128, n_agents=50 if quick else 200),
        lambda: bench_hcds_step(repeat),
        lambda: bench_lloyd(repeat, cells=cells, n_centres=250 if quick else 1000),
    ):
        row = fn()
        rows.append(row)
        report(format_row(row))
    if example is not None:
        for row in bench_startup(example):
            rows.append(row)
            report(format_row(row))
    return rows


def format_row(row: BenchRow) -> str:
    base = "-" if row.baseline_ms is None else f"{row.baseline_ms:10.1f}"
    ratio = "-" if row.ratio is None else f"{row.ratio:8.0f}x"
    return (
        f"| {row.case} | {row.median_ms:.2f} | {row.baseline} | {base} | {ratio} | {row.target} |"
    )


TABLE_HEADER = (
    "| case | gvsearch median (ms) | baseline | baseline (ms) | speed-up | target |\n"
    "|---|---|---|---|---|---|"
)
