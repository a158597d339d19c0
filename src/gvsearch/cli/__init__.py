"""The ``gvsearch`` command line: thin commands over the library."""

from ._app import app, main

__all__ = ["app", "main"]
