"""The run folder's ``area.geojson``: the search area of a geographic run, in lon/lat."""

from __future__ import annotations

import json
from pathlib import Path

from ..scenarios._scenario import Scenario
from ..space._area import Area

__all__ = ["write_area"]


def write_area(folder: Path, scenario: Scenario) -> Path | None:
    """Write ``folder/area.geojson`` for a scenario on a geographic area (else nothing).

    An RFC 7946 FeatureCollection: ``"role": "area"`` (the free region) and one
    ``"role": "keep_out"`` feature per keep-out zone.
    """
    space = scenario.space()
    if not isinstance(space, Area) or space.geo is None:
        return None
    path = folder / "area.geojson"
    path.write_text(json.dumps(space.to_geojson()) + "\n", encoding="utf-8")
    return path
