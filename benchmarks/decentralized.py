"""Per-agent cost of decentralized execution against one central pass (run by hand).

    python benchmarks/decentralized.py [--agents 100] [--cells 1024] [--repeat 3] [--threads 1]

N agents with Gaussian sensors on a square grid. The central pass is one fused pass
with search over the whole grid; an agent's step is its own pass with search over the
window it can win, knowing the agents within the range its exact cell needs
(``comm_ranges(...).cells``). Printed: the best of ``--repeat`` timings of each, the
sum over agents, and the window cells the agents visit against the grid's. Keeping
each agent's full density copy current (repeating the others' search updates) is
timed separately: it is proportional to the grid, not to the agent's region.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import gvsearch as gv
from gvsearch.core import config
from gvsearch.decentralized import SearchEvent, apply_search, comm_ranges, local_pass
from gvsearch.space import Box


def best(fn, repeat: int) -> float:
    out = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return min(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=100)
    ap.add_argument("--cells", type=int, default=1024)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--backend", default="numba", choices=["numba", "numpy"])
    ap.add_argument("--threads", type=int, default=None, help="numba threads (default: all)")
    args = ap.parse_args()
    if args.threads is not None:
        config.NUM_THREADS = args.threads
    rng = np.random.default_rng(2026)
    n = args.agents
    grid = gv.Grid.square(100.0, args.cells)
    domain = Box(grid)
    team = [gv.GaussianSensor(0.8, a) for a in rng.uniform(0.05, 0.15, n)]
    pos = grid.lower + rng.random((n, 2)) * (grid.upper - grid.lower)
    phi = grid.uniform()
    gv.voronoi_pass(grid, pos, team, phi, search=True, backend=args.backend)  # compile
    central = best(
        lambda: gv.voronoi_pass(grid, pos, team, phi, search=True, backend=args.backend),
        args.repeat,
    )
    reach = float(comm_ranges(grid, pos[None], team).cells[0])
    dist = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    known = [np.flatnonzero(dist[i] <= reach) for i in range(n)]

    def agent_step(i: int):
        k = known[i]
        me = int(np.flatnonzero(k == i)[0])
        return local_pass(
            domain, me, pos[k], [team[j] for j in k], phi, search=True, backend=args.backend
        )

    per_agent = [best(lambda i=i: agent_step(i), args.repeat) for i in range(n)]
    results = [agent_step(i) for i in range(n)]
    window_cells = sum(r[0].grid.n_cells for r in results if r is not None)
    events = []
    for i, r in enumerate(results):
        if r is None:
            continue
        win, _, res = r
        me = int(np.flatnonzero(known[i] == i)[0])
        events.append(
            SearchEvent(
                i,
                1,
                pos[i],
                team[i],
                tuple(s.start for s in win.slices),
                tuple(s.stop for s in win.slices),
                res.partition.labels == me,
            )
        )
    copy = phi.copy()
    updates = best(
        lambda: [apply_search(domain, copy, e, backend=args.backend) for e in events], 1
    )
    total = sum(per_agent)
    threads = "all" if args.threads is None else args.threads
    print(f"{n} agents on {args.cells}^2 cells, backend {args.backend}, threads {threads}")
    print(f"range each agent needs for its exact cell: {reach:.2f} (area side 100)")
    print(f"central pass with search:               {central * 1e3:9.2f} ms")
    print(
        f"sum of the agents' steps:               {total * 1e3:9.2f} ms "
        f"({total / central:.2f}x the central pass)"
    )
    print(
        f"largest / median agent step:            {max(per_agent) * 1e3:9.2f} / "
        f"{np.median(per_agent) * 1e3:.2f} ms"
    )
    print(f"window cells visited / grid cells:      {window_cells / grid.n_cells:9.2f}")
    print(f"one agent repeating all {len(events)} search events: {updates * 1e3:9.2f} ms")


if __name__ == "__main__":
    main()
