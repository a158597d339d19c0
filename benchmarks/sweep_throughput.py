"""Sweep throughput with 1 and 2 local Dask workers (run by hand, not by CI).

    python benchmarks/sweep_throughput.py

Runs the same 32-run sweep with each worker count and prints runs per second between
the first and the last finished run (cluster start-up excluded) and the speed-up.
"""

import tempfile
import time
from pathlib import Path

from gvsearch.sweep import sweep

SPEC = """
[base]
domain = { lower = [0.0, 0.0], upper = [10.0, 10.0], cells = [200, 200] }
density = { kind = "random_mixture", components = 3 }
agents = { count = 6, k = [0.5, 0.9], alpha = [0.05, 0.5] }
strategy = { name = "hsds", tolerance = 0.1, target = 0.05, max_time = 300 }

[sweep]
replicates = 8
seed = 1

[sweep.grid]
"strategy.name" = ["hsds", "hcds"]
"agents.count" = [4, 8]
"""


def main():
    with tempfile.TemporaryDirectory() as tmp:
        spec = Path(tmp) / "sweep.toml"
        spec.write_text(SPEC)
        sweep(spec, Path(tmp) / "warm", workers=2)  # compile caches, start-up
        rates = {}
        for workers in (1, 2):
            stamps = []
            start = time.perf_counter()
            table = sweep(
                spec,
                Path(tmp) / f"w{workers}",
                workers=workers,
                progress=lambda p, stamps=stamps: stamps.append(time.perf_counter()),
            )
            total = time.perf_counter() - start
            rates[workers] = (len(stamps) - 1) / (stamps[-1] - stamps[0])
            print(
                f"{workers} worker(s): {len(table)} runs in {total:.1f} s with start-up, "
                f"{rates[workers]:.2f} runs/s steady"
            )
        print(f"speed-up with 2 workers: {rates[2] / rates[1]:.2f}x")


if __name__ == "__main__":
    main()
