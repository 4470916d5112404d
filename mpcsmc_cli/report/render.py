"""Render a report folder from saved data: figures, HTML (Jinja2), PDF (WeasyPrint).

:func:`render_report` reads ``data_dir`` (a saved ``compare --out`` or
``simulate --out`` folder) and writes ``figures/*.svg``, ``report.html`` and
``report.pdf`` into an existing folder. The HTML is self-contained: the CSS
is inlined and every figure is an inline ``<svg>`` element whose text is
text, so the page reads offline and the PDF is searchable.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

import mpcsmc_cli.report.content as content
from mpcsmc_cli.report.svgfile import standalone_svg
from mpcsmc_cli.report.data import ReportData, load_report_data

Progress = Callable[[str, int, int], None]


@dataclass
class RenderedReport:
    """What :func:`render_report` wrote."""

    html: Path
    pdf: Path | None
    figures: list[Path] = field(default_factory=list)
    missing: dict[str, str] = field(default_factory=dict)


def _environment():
    import jinja2

    from mpcsmc_cli.resources import templates_dir

    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(templates_dir())),
        autoescape=jinja2.select_autoescape(["html", "j2"]),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )
    env.filters["num"] = content.fmt
    return env


def make_figures(data: ReportData, progress: Progress | None = None, *, earlier: Path | None = None,
                 index: dict[str, dict] | None = None) -> list[dict[str, Any]]:
    """Every figure in report order: ``{"id","title","caption","svg"}``, ``svg`` None when not available.

    The figures are drawn by this process and a forked copy of it (:func:`mpcsmc_cli.exec.beside.beside`)
    side by side, each taking the next figure not yet taken until none is left; each figure is the same
    function of the same data wherever it is drawn (the SVG text is the same). They are taken from the end
    of the report's order: the analysis figures there (Bode, poles, sensitivity, the metric bars) cost
    2-5 times a time plot (measured when this landed), so the cheap ones even out the two processes' shares.
    ``progress("figures", k, total)`` for k = 0..total, once each, as figures are done.

    ``earlier``: a report folder these data were rendered into before (:func:`mpcsmc_cli.report.reuse.earlier_render`);
    a figure whose key there is the one these data give is taken from its ``figures/`` as it is, not drawn
    (:mod:`mpcsmc_cli.report.reuse`). ``index``, when given, is filled with every figure's index entry.
    """
    import mpcsmc_cli.report.figures as F
    from mpcsmc_cli.paper import paper_marks
    from mpcsmc_cli.exec.beside import beside, shared_indices
    from mpcsmc_cli.report import reuse

    marks = paper_marks(data.scenario)  # the paper's figures only on the paper's setup
    paper = marks.values if marks else None
    analysis = data.analysis  # the typed record (mpcsmc_cli.analysis.records.Analysis), or None
    total = len(F.FIGURES)
    digests = reuse.Digests(data, analysis, paper)
    prior = reuse.read_index(earlier)
    reused: dict[int, Any] = {}
    for i, (fig_id, _) in enumerate(F.FIGURES):
        if fig_id in prior and (got := reuse.reused_figure(earlier, prior[fig_id], fig_id, digests)) is not None:
            reused[i] = None if got.get("absent") else got
            if index is not None:
                index[fig_id] = prior[fig_id]
    todo = [i for i in reversed(range(total)) if i not in reused]
    if progress is not None:
        for k in range(len(reused) + 1):  # the figures taken as they are count as done first
            progress("figures", k, total)
    if todo:
        F._plt()  # matplotlib imported before the fork: the copy imports nothing
        import scipy.signal  # noqa: F401 - the spectrum figure's welch (and the chattering table's, after): once

    def draw(i: int) -> dict[str, Any] | None:
        fig_id, fn = F.FIGURES[i]
        units: set[str] = set()
        view = reuse.RecordingData(data, units)
        seen = None if analysis is None else reuse.RecordingAnalysis(analysis, units)
        if fig_id == "metric-bars":
            units.add("paper")
            fig = fn(view, seen, paper=paper)
        else:
            fig = fn(view, seen)
        if fig is None and fig_id in F.OPTIONAL_FIGURES:
            return {"absent": True, "units": sorted(units)}
        if fig is None:
            return {"id": fig_id, "title": F.FIGURE_TITLES[fig_id], "caption": "",
                    "svg": None, "missing": F.MISSING_REASON.get(fig_id, "data not saved"), "units": sorted(units)}
        return {"id": fig.id, "title": fig.title, "caption": fig.caption, "svg": fig.svg, "missing": None,
                "units": sorted(units)}

    mine: dict[int, Any] = {}
    if len(todo) > 1:  # the figures still to draw, taken one at a time by this process and the copy
        with shared_indices(todo) as take:

            def draw_taken(done: dict[int, Any]) -> dict[int, Any]:
                while (i := take()) is not None:
                    done[i] = draw(i)
                    if progress is not None and done is mine:
                        progress("figures", len(reused) + len(done), total)
                return done

            with beside(draw_taken, {}) as theirs:
                draw_taken(mine)
                drawn = theirs()
    else:
        drawn = {i: draw(i) for i in todo}
    for k, i in enumerate(sorted(drawn), start=len(reused) + len(mine) + 1):
        mine[i] = drawn[i]
        if progress is not None:
            progress("figures", k, total)
    for i, fig in mine.items():
        units = fig.pop("units")
        if fig.get("absent"):
            mine[i] = fig = None
        if index is not None:
            index[F.FIGURES[i][0]] = reuse.index_entry(F.FIGURES[i][0], fig, units, digests)
    mine.update(reused)
    return [mine[i] for i in range(total) if mine[i] is not None]


def report_context(data: ReportData, figures: list[dict[str, Any]], command: list[str] | None = None,
                   created: str | None = None, source_label: str | None = None) -> dict[str, Any]:
    """The template context: every section of the report as plain data."""
    created = created or datetime.now(timezone.utc).isoformat(timespec="seconds")
    data_files = []
    root = Path(data.source)
    if root.is_dir():
        data_files = sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())
    n_runs_files = sum(1 for f in data_files if f.startswith("runs/"))
    checklist = content.checklist(data)
    listed = [f for f in data_files if not f.startswith("runs/")]
    return {
        "title": content.title_block(data, created, command, source_label),
        "authority": content.authority_verdict(data),
        "winners": content.winners(data),
        "versus": content.hybrid_vs_baseline(data),
        "bound": content.bound_ratios(data),
        "flags": content.flags(data),
        "paper": content.paper_table(data),
        "metrics": content.metric_table(data),
        "step": content.step_table(data),
        "specs": content.specs_table(data),
        "claims": content.claims(data),
        "figures": figures,
        "checklist": checklist,
        "alarms": content.alarms(data, checklist),
        "loops": content.loop_table(data),
        "chattering": content.chattering(data),
        "scenario_toml": data.scenario_toml,
        "analysis_available": data.analysis is not None,
        "aggregated": data.comparison.aggregated_by_report,
        "data_files": listed,
        "n_run_files": n_runs_files,
        "runs": {c: [r.seed for r in rs] for c, rs in data.runs.items()},
    }


def render_html(context: dict[str, Any]) -> str:
    """The report page (templates/report.html.j2 with templates/report.css inlined)."""
    return _environment().get_template("report.html.j2").render(**context)


_INLINE_FIGURE = re.compile(r'<svg\b[^>]*\bclass="figure-svg"[^>]*>.*?</svg>', re.S)
_ARIA = re.compile(r'\baria-labelledby="([^"]*)"')
#: The print rules of report.css for ``svg.figure-svg``, given to the ``<img>`` that replaces it in the PDF.
_PDF_FIGURE_CSS = ("<style>img.figure-svg { display: block; width: 100%; height: auto; }\n"
                   "@media print { img.figure-svg { max-height: 100mm; } }</style>")


def html_for_pdf(html: str) -> str:
    """The report page as WeasyPrint prints it: each inline figure an ``<img>`` of the same SVG (a data URI).

    The page is the HTML's, figure for figure; only the way the figures reach WeasyPrint differs. An inline
    ``<svg>`` is part of the document, so WeasyPrint computes the CSS cascade for each of its thousands of
    nodes (the figures are most of the page's elements) before it lays out a line; an ``<img>`` of the
    same SVG is parsed and drawn by its SVG renderer as the same vectors and text, without that. This
    roughly halved the PDF's CPU (5.0-6.5 s to 3.0-3.2 s for the paper's report).
    """
    import base64

    def image(m: re.Match) -> str:
        svg = m.group(0)
        label = _ARIA.search(svg[:svg.index(">")])
        alt = f' aria-labelledby="{label.group(1)}"' if label else ""
        data = base64.b64encode(standalone_svg(svg).encode("utf-8")).decode("ascii")
        return f'<img class="figure-svg"{alt} alt="" src="data:image/svg+xml;base64,{data}">'

    html = _INLINE_FIGURE.sub(image, html)
    return html.replace("</head>", _PDF_FIGURE_CSS + "</head>", 1)


def html_to_pdf(html: str, dest: Path, progress: Progress | None = None) -> Path:
    """Print the report page to PDF with WeasyPrint (A4, the print rules of report.css).

    The figures reach WeasyPrint as images of their SVG (:func:`html_for_pdf`), still vectors and text.
    ``progress("pdf", done, 2)``: 1 once the pages are laid out, 2 once the file is written.
    """
    import logging

    import weasyprint

    logging.getLogger("weasyprint").setLevel(logging.ERROR)
    logging.getLogger("fontTools").setLevel(logging.ERROR)
    document = weasyprint.HTML(string=html_for_pdf(html), base_url=None).render()
    if progress is not None:
        progress("pdf", 1, 2)
    document.write_pdf(str(dest))
    if progress is not None:
        progress("pdf", 2, 2)
    return Path(dest)


def render_report(data_dir: Path, out_dir: Path, *, pdf: bool = True, progress: Progress | None = None,
                  command: list[str] | None = None, source_label: str | None = None) -> RenderedReport:
    """Render ``out_dir/report.html`` (+ ``report.pdf``, ``figures/*.svg``) from the saved data in ``data_dir``.

    Parameters
    ----------
    data_dir : Path
        A saved ``compare --out`` or ``simulate --out`` folder; only read.
    out_dir : Path
        An existing folder to write into (make it atomic with
        :func:`mpcsmc_cli.results.atomic_folder`).
    pdf : bool
        Also print the page to ``report.pdf``.
    progress : callable, optional
        ``progress(stage, done, total)`` with stage ``figures``, ``html``, ``pdf``.
    command : list of str, optional
        The command line that made the report (shown in the title block).
    source_label : str, optional
        How the title block names the data (default: ``data_dir``).
    """
    return render_loaded(load_report_data(Path(data_dir)), out_dir, pdf=pdf, progress=progress, command=command,
                         source_label=source_label)


def _pdf_process(page_r, page_w, dest: Path, progress: Progress | None = None) -> str | None:
    """The PDF's forked process (:func:`render_loaded`): WeasyPrint imported while the figures are drawn, then
    the page from ``page_r`` printed to ``dest`` (nothing when the page is None or never comes)."""
    page_w.close()
    import weasyprint  # noqa: F401 - about 0.8 s of CPU, beside the figures instead of after them

    try:
        html = page_r.recv()
    except EOFError:
        return None
    if html is None:
        return None
    return str(html_to_pdf(html, dest, progress=progress))


def render_loaded(data: ReportData, out_dir: Path, *, pdf: bool = True, progress: Progress | None = None,
                  command: list[str] | None = None, source_label: str | None = None) -> RenderedReport:
    """:func:`render_report` for data already loaded with :func:`load_report_data`.

    With ``pdf``, the PDF is printed by a forked process (:func:`mpcsmc_cli.exec.beside.beside`) started
    before the figures: it imports WeasyPrint while they are drawn, then prints the finished page.
    """
    out_dir = Path(out_dir)
    if not pdf:
        return _render(data, out_dir, None, progress, command, source_label)
    from mpcsmc_cli.exec.beside import beside, message_pipe

    page_r, page_w = message_pipe()
    try:
        with beside(_pdf_process, page_r, page_w, out_dir / "report.pdf", progress=progress) as printed:
            page_r.close()

            def print_pdf(html: str) -> Path:
                if not printed.forked:
                    return html_to_pdf(html, out_dir / "report.pdf", progress=progress)
                page_w.send(html)
                return Path(printed())

            return _render(data, out_dir, print_pdf, progress, command, source_label)
    finally:
        page_w.close()


def _render(data: ReportData, out_dir: Path, print_pdf: Callable[[str], Path] | None, progress: Progress | None,
            command: list[str] | None, source_label: str | None) -> RenderedReport:
    from mpcsmc_cli.report import reuse

    index: dict[str, dict] = {}
    figs = make_figures(data, progress, earlier=reuse.earlier_render(data.source), index=index)
    fig_dir = out_dir / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for f in figs:
        if f["svg"] is not None:
            p = fig_dir / f"{f['id']}.svg"
            p.write_text(standalone_svg(f["svg"]), encoding="utf-8")
            written.append(p)
    reuse.write_index(out_dir, index)
    if progress is not None:
        progress("html", 0, 1)
    from mpcsmc_cli.report.robustness import robust_section

    context = report_context(data, figs, command, source_label=source_label)
    context["robust"] = robust_section(data.source)  # None unless the data folder has robust.json
    from mpcsmc_cli.report.identification import identification_section
    from mpcsmc_cli.report.implementation import implementation_section

    # the report folder's own data/ (where report --export copied them): None unless data/exports/ holds exports
    context["implementation"] = implementation_section(out_dir / "data")
    # None unless the folder has identification.json: the report folder's own data/ first (where
    # report --from --identification wrote it), then the data read
    context["ident"] = identification_section(out_dir / "data") or identification_section(data.source)
    from mpcsmc_cli.report.sweep import sweep_section

    context["sweep"] = sweep_section(data.source)  # None unless the folder has implementation_sweep.json
    for f in [f for k in ("robust", "ident", "sweep") for f in (context[k] or {}).get("figures", [])]:
        p = fig_dir / f"{f['id']}.svg"
        p.write_text(standalone_svg(f["svg"]), encoding="utf-8")
        written.append(p)
    html = render_html(context)
    html_path = out_dir / "report.html"
    html_path.write_text(html, encoding="utf-8")
    if progress is not None:
        progress("html", 1, 1)
    pdf_path = None
    if print_pdf is not None:
        if progress is not None:
            progress("pdf", 0, 2)
        pdf_path = print_pdf(html)
    return RenderedReport(html=html_path, pdf=pdf_path, figures=written,
                          missing={f["id"]: f["missing"] for f in figs if f["svg"] is None})


def count_inline_figures(html: str) -> int:
    """Number of inline ``<svg`` elements that are report figures."""
    return len(re.findall(r'<svg\b[^>]*class="figure-svg"', html))
