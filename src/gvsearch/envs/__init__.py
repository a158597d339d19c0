"""Learning environments: a PettingZoo ``ParallelEnv`` built from any scenario.

:class:`SearchEnv` (made with :meth:`SearchEnv.from_scenario` or :func:`make`), the
expert policies of :mod:`gvsearch.envs.policies`, and :class:`JointEnv`, a Gymnasium
single-agent wrapper. Needs the ``envs`` extra: ``pip install "gvsearch[envs]"``.
"""

try:
    import gymnasium  # noqa: F401
    import pettingzoo  # type: ignore[import-untyped]  # noqa: F401
except ImportError as exc:  # pragma: no cover - depends on the installation
    raise ImportError(
        f"gvsearch.envs needs pettingzoo and gymnasium ({exc.name} is missing): "
        'pip install "gvsearch[envs]"'
    ) from None

from . import policies
from ._env import SearchEnv
from ._gym import JointEnv
from ._registry import ENVIRONMENTS, make

__all__ = ["ENVIRONMENTS", "JointEnv", "SearchEnv", "make", "policies"]
