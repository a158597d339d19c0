"""The environments shipped with the package: the examples, as package data.

``examples/`` is not installed by pip, so the scenarios :func:`make` needs are copies
of those files in ``data/`` (a test keeps the two identical).
"""

from __future__ import annotations

from importlib import resources
from typing import Any

from ..scenarios import load_scenario
from ._env import SearchEnv

__all__ = ["ENVIRONMENTS", "make"]

#: Environment name -> scenario file in ``data/`` (a copy of ``examples/``).
ENVIRONMENTS: dict[str, str] = {
    "paper_case1": "paper_case1_hcds.toml",
    "paper_case2": "paper_case2_hcds.toml",
    "paper_case3": "paper_case3_hcds.toml",
    "range_limited": "range_limited.toml",
    "search_3d": "search_3d.toml",
    "saturated": "saturated.toml",
    "constant_speed": "constant_speed.toml",
}


def make(name: str, **options: Any) -> SearchEnv:
    """The environment of a bundled example scenario.

    Parameters
    ----------
    name : str
        One of :data:`ENVIRONMENTS`: ``"paper_case1"`` to ``"paper_case3"`` (the paper's
        Section X), ``"range_limited"``, ``"search_3d"``, ``"saturated"``,
        ``"constant_speed"``.
    **options
        Keyword options of :class:`SearchEnv`.

    Examples
    --------
    >>> from gvsearch.envs import make
    >>> env = make("paper_case1", crop_size=7)
    >>> obs, infos = env.reset(seed=0)
    >>> obs["agent_0"]["crop"].shape
    (7, 7)
    """
    if name not in ENVIRONMENTS:
        names = ", ".join(repr(n) for n in ENVIRONMENTS)
        raise ValueError(f"environment name must be one of {names}, got {name!r}")
    with resources.as_file(resources.files(__package__) / "data" / ENVIRONMENTS[name]) as path:
        scenario = load_scenario(path)
    return SearchEnv(scenario, **options)
