"""Per-agent mission files from a run: QGroundControl, MAVLink, GeoJSON, KML, CSV, nav2.

:func:`export_missions` reads a run folder, georeferences it (its own ``geo`` or an
``origin``), thins every agent's path (:func:`thin_path`) inside the search area and
writes one file per agent in the chosen format; see ``docs/export.md``.
"""

from ._export import MANIFEST, export_missions
from ._formats import FORMATS
from ._mission import ExportWarning, Mission
from ._source import ExportError
from ._thin import thin_path

__all__ = [
    "FORMATS",
    "MANIFEST",
    "ExportError",
    "ExportWarning",
    "Mission",
    "export_missions",
    "thin_path",
]
