"""The ``gvsearch`` command line: thin commands over the library."""

import sys
from typing import TYPE_CHECKING

from .._lazy import lazy_attributes

if TYPE_CHECKING:
    from ._app import app

__all__ = ["app", "main"]

__getattr__, __dir__ = lazy_attributes(__name__, {"._app": ["app"]}, __all__)


def main() -> None:
    """Entry point of the ``gvsearch`` script."""
    # Before the command line's own imports: `gvsearch run` draws its figures in a
    # helper process, and the sooner it starts the sooner it is ready.
    from ..runs._figure_process import start_early, stop_early

    start_early(sys.argv[1:])
    command = sys.argv[1:2]
    if command in (["run"], ["compare"]) and {"--help", "-h"}.isdisjoint(sys.argv):
        # On a machine's first run a second process compiles part of the kernel
        # (core._numba_backend): the sooner it starts, the more of it is done by the time
        # this process's compilation reaches it. A comparison's greedy runs last, and
        # that process compiles its kernel meanwhile.
        from ..core._numba_backend import load_kernel

        load_kernel(moves=command == ["compare"] and _compares_greedy(sys.argv[2:]))
    try:
        from ._app import main as run_app

        run_app()
    finally:
        # A bad command line exits before the run command takes the helper over.
        stop_early()


def _compares_greedy(args: list[str]) -> bool:
    # Whether a `gvsearch compare` with these arguments runs greedy: unless its
    # --strategies leave it out (the command parses them; a wrong guess here costs only
    # the second process's time, or greedy's compilation in this one).
    for k, arg in enumerate(args):
        if arg == "--strategies" and k + 1 < len(args):
            return "greedy" in args[k + 1]
        if arg.startswith("--strategies="):
            return "greedy" in arg
    return True
