"""Expert and baseline policies for :class:`~gvsearch.envs.SearchEnv`.

``HCDS``, ``HSDS`` and ``Random`` are defined here; any strategy registered in
:data:`gvsearch.strategies.STRATEGIES` is a policy through :class:`StrategyPolicy`, and
its class name is importable from this module too (``Lawnmower``, ``Greedy``, ... once
the modules that define them have registered them).
"""

from __future__ import annotations

from typing import Any

from ..strategies import STRATEGIES
from ._policies import HCDS, HSDS, Evaluation, Policy, Random, StrategyPolicy, evaluate

__all__ = ["HCDS", "HSDS", "Evaluation", "Policy", "Random", "StrategyPolicy", "evaluate"]


_MADE: dict[tuple[str, type], type[StrategyPolicy]] = {}


def __getattr__(name: str) -> Any:
    # A registered strategy class name (say Lawnmower) gives its policy class.
    for key, cls in STRATEGIES.items():
        if cls.__name__ == name:
            if (key, cls) not in _MADE:
                doc = f"The {key!r} strategy of gvsearch.strategies.STRATEGIES as a policy."
                body = {"__init__": _init_for(key), "__doc__": doc}
                _MADE[key, cls] = type(name, (StrategyPolicy,), body)
            return _MADE[key, cls]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _init_for(key: str) -> Any:
    def __init__(self: StrategyPolicy, **params: Any) -> None:
        StrategyPolicy.__init__(self, key, **params)

    return __init__
