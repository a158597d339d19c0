"""Benchmarks of gvsearch's kernel against its baselines (run by hand, not by CI).

    python benchmarks/bench.py [--quick] [--repeat N]

The same as ``gvsearch bench``; scikit-learn comes with ``pip install ".[bench]"``.
"""

import sys
from pathlib import Path

from gvsearch.cli import app

if __name__ == "__main__":
    example = Path(__file__).resolve().parent.parent / "examples" / "paper_case1_hcds.toml"
    args = sys.argv[1:]
    if "--startup" not in args:
        args += ["--startup", str(example)]
    app(["bench", *args], prog_name="bench.py")
