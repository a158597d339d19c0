"""Package attributes imported on first use (PEP 562).

A package ``__init__`` that re-exports from heavy submodules (numba, matplotlib, scipy,
pydantic: a tenth of a second or more each) hands its names to :func:`lazy_attributes`
instead of importing them, so importing the package costs only what is used.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from collections.abc import Callable, Mapping, Sequence
from typing import Any


def lazy_attributes(
    package: str, sources: Mapping[str, Sequence[str]], public: Sequence[str]
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """A module ``__getattr__`` and ``__dir__`` for ``package``.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    sources : mapping of str to sequence of str
        Each submodule, relative to ``package`` (``"._io"``), and the names it provides.
    public : sequence of str
        The package's ``__all__``, listed by ``dir()`` before the names are imported.

    Returns
    -------
    getattr, dir : callable
        To be assigned to the package's ``__getattr__`` and ``__dir__``.
    """
    namespace = sys.modules[package].__dict__
    module_of = {name: module for module, names in sources.items() for name in names}

    def __getattr__(name: str) -> Any:
        try:
            module = module_of[name]
        except KeyError:
            # A submodule (``gvsearch.core``, ``gvsearch.runs``), as an eager package
            # would have it once anything had imported it.
            if importlib.util.find_spec(f"{package}.{name}") is None:
                raise AttributeError(f"module {package!r} has no attribute {name!r}") from None
            return importlib.import_module(f"{package}.{name}")
        value = getattr(importlib.import_module(module, package), name)
        # Kept in the package's namespace, so later lookups do not come back here.
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(public))

    return __getattr__, __dir__
