"""Episode report: a self-contained HTML page (``write_report``) and a rerun recording
(``write_rerun``, needs the ``viz`` extra)."""

from graspview.report.html import backend_label, render_report, write_report
from graspview.report.rerun_log import write_rerun

__all__ = ["backend_label", "render_report", "write_report", "write_rerun"]
