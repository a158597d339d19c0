"""Two versions of the pass in one process, alternating: a fair comparison on a busy machine.

    python benchmarks/versions.py REV [--cases g,l,q,s,3,m] [--rounds 20] [--calls 10]

Copies ``src/gvsearch`` as it was at git revision ``REV`` into a folder of the system's
temporary directory, ``gvsearch-versions-<commit>``, as the package ``gvsearch_base``
(its absolute imports renamed), imports it beside the working tree's ``gvsearch`` and
times the cases of ``gvsearch bench`` with each, ``--calls`` passes of one then of the
other, for ``--rounds`` rounds (the order swapped every round). It prints, per case,
the median, the lower quartile and the minimum of each and the ratio of the medians
(below 1: the working tree is faster).

Why: on a shared machine the speed changes within minutes (a vCPU starved, another
program), so two versions timed one after the other, even in alternating processes,
compare the machine more than the code; in one process, call by call, a change of speed
slows both alike. Each version compiles its own kernel into numba's cache the first
time (a minute or so; the copy is kept, so that later runs load it); set
``NUMBA_NUM_THREADS`` for the thread count.

Cases: ``g`` 1000 Gaussian agents on 1024² cells (partition and centroids), ``l`` 1000
Quadratic agents (the Lloyd step), ``q`` 32 Quadratic agents with a random density,
``s`` the 100² search pass of 5 agents, ``3`` 200 Gaussian agents on 128³ cells, ``m``
the masked case's disc with holes (1000 Gaussian agents on 1024² cells).
"""

from __future__ import annotations

import argparse
import importlib
import io
import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
BASE = "gvsearch_base"


def _git(*args: str) -> bytes:
    try:
        done = subprocess.run(["git", "-C", str(ROOT), *args], check=True, capture_output=True)
        return done.stdout
    except subprocess.CalledProcessError as exc:
        raise SystemExit(f"git {' '.join(args)} failed: {exc.stderr.decode().strip()}") from None


def _copy_at(rev: str) -> Path:
    """The folder holding ``src/gvsearch`` at ``rev`` as the package ``BASE``, made once
    per commit (kept: numba's cache of its kernel is keyed by the files' paths)."""
    commit = _git("rev-parse", "--verify", f"{rev}^{{commit}}").decode().strip()
    folder = Path(tempfile.gettempdir()) / f"gvsearch-versions-{commit}"
    package = folder / BASE / "__init__.py"
    if package.exists():
        return folder
    if folder.exists():
        raise SystemExit(f"{folder} exists but holds no {BASE} package: move it away")
    # Made beside, then renamed into place: an interrupted copy is never taken for one.
    work = Path(tempfile.mkdtemp(prefix=f"{folder.name}-", dir=folder.parent))
    try:
        with tarfile.open(fileobj=io.BytesIO(_git("archive", commit, "src/gvsearch"))) as tar:
            tar.extractall(work, filter="data")
        (work / "src" / "gvsearch").rename(work / BASE)
        (work / "src").rmdir()
        for path in (work / BASE).rglob("*.py"):
            text = path.read_text()
            renamed = re.sub(r"\b(from|import) gvsearch\b", rf"\1 {BASE}", text)
            if renamed != text:
                path.write_text(renamed)
        work.rename(folder)
    except OSError:
        if not package.exists():  # not another run that made it meanwhile
            raise
    finally:
        if work.exists():
            shutil.rmtree(work)  # this run's own copy, not renamed into place
    return folder


def _cases(name: str) -> dict[str, Callable[[], object]]:
    """The bench's cases, built with package ``name``'s own helpers."""
    gv = importlib.import_module(name)
    bench: ModuleType = importlib.import_module(f"{name}.bench._bench")
    config = importlib.import_module(f"{name}.core.config")
    # Its leaves compiled in this process: the second process would import `gvsearch`.
    config.COMPILE_APART = False
    grid = gv.Grid.square(10.0, 1024)
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 10, (1000, 2))
    cases = {"g": bench._pass(grid, pos, bench._gaussian_team(rng, 1000, 10.0), grid.uniform())}
    rng = np.random.default_rng(1)
    pos = rng.uniform(0, 10, (1000, 2))
    phi = 0.2 + 0.8 * rng.random(grid.shape)
    cases["l"] = bench._pass(grid, pos, [gv.QuadraticSensor()] * 1000, phi)
    rng = np.random.default_rng(3)
    pos = rng.uniform(0, 10, (32, 2))
    phi = 0.2 + 0.8 * rng.random(grid.shape)
    cases["q"] = bench._pass(grid, pos, [gv.QuadraticSensor()] * 32, phi)
    small = gv.Grid.square(10.0, 100)
    pos = np.array([[1.0, 1.0], [1.5, 1.0], [1.0, 1.5], [1.5, 1.5], [2.0, 2.0]])
    team = [gv.GaussianSensor(0.8, a) for a in (0.6, 0.08, 0.05, 0.2, 0.3)]
    cases["s"] = bench._pass(small, pos, team, small.uniform(), search=True)
    cube = gv.Grid([0, 0, 0], [10, 10, 10], (128,) * 3)
    rng = np.random.default_rng(2)
    pos = rng.uniform(0, 10, (200, 3))
    team = bench._gaussian_team(rng, 200, 10.0, ndim=3)
    cases["3"] = bench._pass(cube, pos, team, cube.uniform())
    rng = np.random.default_rng(4)
    disc = bench._DiscWithHoles(grid)
    pos = rng.uniform(0, 10, (1000, 2))
    team = bench._gaussian_team(rng, 1000, 10.0)
    cases["m"] = bench._pass(disc, pos, team, disc.restrict("phi", grid.uniform()))
    return cases


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("rev", help="the git revision to compare the working tree with")
    ap.add_argument("--cases", default="g,l,q,s,3,m", help="comma-separated, of g, l, q, s, 3, m")
    ap.add_argument("--rounds", type=int, default=20)
    ap.add_argument("--calls", type=int, default=10, help="passes per version and round")
    args = ap.parse_args()
    wanted = args.cases.split(",")
    unknown = sorted(set(wanted) - set("glqs3m"))
    if unknown:
        ap.error(f"--cases: unknown {unknown}, choose among g, l, q, s, 3, m")
    if args.rounds < 1 or args.calls < 1:
        ap.error("--rounds and --calls must be 1 or more")
    sys.path[:0] = [str(ROOT / "src"), str(_copy_at(args.rev))]
    try:
        versions = {v: _cases(name) for v, name in (("base", BASE), ("now", "gvsearch"))}
    except (ImportError, AttributeError) as exc:
        raise SystemExit(f"cannot build the cases with {args.rev}'s gvsearch: {exc}") from None
    for fns in versions.values():
        for c in wanted:
            fns[c]()  # compiled (or loaded) before any timing
    times: dict[tuple[str, str], list[float]] = {(v, c): [] for v in versions for c in wanted}
    for r in range(args.rounds):
        for c in wanted:
            calls = 40 * args.calls if c == "s" else args.calls  # the small pass: 50 us
            for v in ("base", "now") if r % 2 == 0 else ("now", "base"):
                fn, out = versions[v][c], times[(v, c)]
                for _ in range(calls):
                    t = time.perf_counter()
                    fn()
                    out.append(time.perf_counter() - t)
    print(f"| case | {args.rev} median / p25 / min (ms) | now median / p25 / min (ms) | ratio |")
    print("|---|---|---|---|")
    for c in wanted:
        stats = []
        for v in ("base", "now"):
            t = np.array(times[(v, c)]) * 1e3
            stats.append((np.median(t), np.percentile(t, 25), t.min()))
        cells = [" / ".join(f"{x:.4g}" for x in s) for s in stats]
        print(f"| {c} | {cells[0]} | {cells[1]} | {stats[1][0] / stats[0][0]:.3f} |")


if __name__ == "__main__":
    main()
