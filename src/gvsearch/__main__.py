"""``python -m gvsearch``: the command line."""

from .cli import main

main()
