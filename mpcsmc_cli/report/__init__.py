"""The design-review report: load saved results, draw the figures, render HTML and PDF.

A report folder (written atomically; ``reports/<scenario>-<UTC timestamp>/`` by default)::

    report.html      self-contained: CSS inlined, every figure an inline <svg> with text as text
    report.pdf       the same page printed by WeasyPrint (A4), searchable
    figures/*.svg    each figure as a standalone SVG file
    data/            the results it was rendered from: a ``compare --out`` layout
                     (comparison.json, scenario.toml, analysis.json, provenance.json,
                     runs/<controller>/seed-<seed>/) or a copy of a ``simulate --out`` run

The page is rendered only from ``data/``: nothing is simulated or analysed while rendering.

``data``     load a saved ``compare --out`` / ``simulate --out`` folder
``figures``  the matplotlib figures as inline SVG
``content``  summary, tables, the paper's claims beside ours, the checklist
``render``   Jinja2 page, WeasyPrint PDF, ``render_report(data_dir, out_dir)``
``build``    ``report_from_folder`` and ``report_from_scenario`` (atomic report folders)
"""

from mpcsmc_cli.report.build import default_report_dir, report_from_folder, report_from_scenario
from mpcsmc_cli.report.data import ReportData, load_report_data
from mpcsmc_cli.report.render import RenderedReport, render_report

__all__ = ["ReportData", "RenderedReport", "default_report_dir", "load_report_data", "render_report",
           "report_from_folder", "report_from_scenario"]
