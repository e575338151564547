"""The HTML report of an output directory: ``tandemarm report DIR`` → ``DIR/report.html``.

One self-contained file that opens offline: parameters, the audit, the controller designs,
every scenario's figures as interactive plots, a 3-D replay of every run and a campaign's
distributions (:mod:`tandemarm.report.page`). Imported only where a report is written (it
loads plotly and three.js).
"""

from tandemarm.report.contents import ReportError
from tandemarm.report.page import REPORT_NAME, render_report, write_report

__all__ = ["REPORT_NAME", "ReportError", "render_report", "write_report"]
