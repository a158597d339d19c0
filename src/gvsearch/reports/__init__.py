"""Self-contained HTML reports of runs, sweeps and comparisons (``gvsearch report``).

One file, ``report.html``, with Plotly's script, the styles and the data inlined: it
opens offline from any disk. Needs the ``report`` extra (Plotly).
"""

from ._read import ReportError, folder_kind
from ._report import REPORT, write_report

__all__ = ["REPORT", "ReportError", "folder_kind", "write_report"]
