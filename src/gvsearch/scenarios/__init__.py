"""Scenario files: TOML validated with pydantic, errors naming the key and the value."""

from ._scenario import Scenario, ScenarioError, from_dict, load_scenario

__all__ = ["Scenario", "ScenarioError", "from_dict", "load_scenario"]
