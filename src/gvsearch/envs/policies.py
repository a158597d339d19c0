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


def __getattr__(name: str) -> Any:
    # A registered strategy class name (say Lawnmower) gives its policy class.
    for key, cls in STRATEGIES.items():
        if cls.__name__ == name:
            return type(
                name,
                (StrategyPolicy,),
                {
                    "__init__": _init_for(key),
                    "__doc__": (
                        f"The {key!r} strategy of gvsearch.strategies.STRATEGIES as a policy."
                    ),
                },
            )
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _init_for(key: str) -> Any:
    def __init__(self: StrategyPolicy, **params: Any) -> None:
        StrategyPolicy.__init__(self, key, **params)

    return __init__
