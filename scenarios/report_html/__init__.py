"""The HTML stress report: a static site of a store (Table 2 with links to the runs behind each cell, the
plots, a gallery of rendered faults, a page per job), built from the same functions as the text report.

`build_html_report(DIR)` writes `DIR/report/index.html`; `sumo-bridge report DIR --html` and
`sumo-bridge stress --html` call it.
"""
from __future__ import annotations

from .site import DEFAULT_MAX_GIFS, HtmlReport, build_html_report

__all__ = ["build_html_report", "HtmlReport", "DEFAULT_MAX_GIFS"]
