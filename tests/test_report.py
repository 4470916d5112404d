"""Tests of ``mpcsmc report`` and :mod:`mpcsmc_cli.report`.

One short report (``paper`` with ``simulation.T=2``, 2 seeds, through the real
command line) is made once per module and inspected from outside: the folder,
the self-contained HTML, the PDF (pypdf), and the page as headless Chromium
draws it. Expected numbers come from the saved per-run files (recomputed
here with numpy), from the paper, or from the scenario.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from mpcsmc_cli.errors import InputError
from forked_cli import run_mpcsmc  # noqa: E402

CHROMIUM = shutil.which("chromium") or ("/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None)
SHORT = ["--set", "simulation.T=2", "--seeds", "2"]
N_SHORT = 200  # T / Ts = 2 / 0.01 samples per run


def run_cli(args, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    """``python -m mpcsmc_cli ARGS`` in ``cwd``."""
    env = dict(os.environ, PYTHONUNBUFFERED="1", COLUMNS="200")
    return run_mpcsmc(args, cwd=cwd, env=env, timeout=timeout)


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """``mpcsmc report paper --baseline pid --set simulation.T=2 --seeds 2 --out DIR`` once."""
    root = tmp_path_factory.mktemp("report")
    proc = run_cli(["report", "paper", "--baseline", "pid", *SHORT, "--out", "rep"], root)
    assert proc.returncode == 0, proc.stderr
    out = root / "rep"
    return {"root": root, "out": out, "html": (out / "report.html").read_text(encoding="utf-8"), "proc": proc}


@pytest.fixture(scope="module")
def pdf_pages(made):
    """The text of each page of the report's PDF (pypdf), extracted once for the tests that read it."""
    from pypdf import PdfReader

    return [page.extract_text() for page in PdfReader(str(made["out"] / "report.pdf")).pages]


@pytest.fixture(scope="module")
def pdf_text(pdf_pages):
    return len(pdf_pages), "\n".join(pdf_pages)


# ---------------------------------------------------------------------------
# The folder
# ---------------------------------------------------------------------------


def test_report_folder_holds_html_pdf_figures_and_the_data(made):
    out = made["out"]
    assert (out / "report.html").is_file() and (out / "report.pdf").is_file()
    svgs = sorted((out / "figures").glob("*.svg"))
    assert len(svgs) >= 8
    for p in svgs:  # each a well-formed standalone SVG whose labels are <text>, not glyph paths
        root = ET.fromstring(p.read_bytes())
        assert root.tag == "{http://www.w3.org/2000/svg}svg", p
        assert any(True for _ in root.iter("{http://www.w3.org/2000/svg}text")), p
        assert "DejaVuSans-" not in p.read_text(encoding="utf-8")  # no glyph outlines (svg.fonttype = 'path')
    data = out / "data"
    payload = json.loads((data / "comparison.json").read_text())
    assert payload["baseline"] == "pid" and payload["seeds"] == [0, 1]
    assert {r["controller"] for r in payload["rows"]} == {"hybrid", "mpc", "smc", "pid", "open-loop"}
    for c in ("hybrid", "mpc", "smc", "pid", "open-loop"):
        for s in (0, 1):
            run = data / "runs" / c / f"seed-{s}"
            assert (run / "trajectory.csv").is_file() and (run / "metrics.json").is_file()
    assert "T = 2.0" in (data / "scenario.toml").read_text()
    stray = [p.name for p in made["root"].iterdir() if p.name.startswith(".rep.")]
    assert stray == []


def test_html_is_self_contained_with_inline_figures(made):
    html = made["html"]
    from mpcsmc_cli.report.render import count_inline_figures

    assert count_inline_figures(html) >= 8
    assert len(re.findall(r"<svg\b", html)) >= 8
    # nothing the browser would fetch: no <img>, <link>, <script src>, external url() or href/src
    assert not re.search(r"<img\b|<link\b|<script\b|<iframe\b|<object\b|<embed\b", html, re.I)
    assert not re.search(r"""(?:src|href)\s*=\s*["'](?!#)""", html, re.I)
    assert not re.search(r"url\(\s*['\"]?(?!#)", html)
    assert "http://" not in html and "https://" not in html
    # one document: ids unique across all inline figures, every internal reference resolves
    ids = re.findall(r'\sid="([^"]+)"', html)
    assert len(ids) == len(set(ids))
    refs = set(re.findall(r"url\(#([^)]+)\)", html)) | set(re.findall(r'href="#([^"]+)"', html))
    assert refs and refs <= set(ids)


def test_html_mentions_what_a_review_asks_for(made):
    html = made["html"]
    for word in ("ISE", "IAE", "ITAE", "PID", "Lyapunov", "eigenvalues", "Phase portrait", "phase portrait",
                 "boundary layer", "±u_max", "preview-optimal bound", "Review checklist", "smc.surface"):
        assert word.lower() in html.lower(), word


def test_sections_come_in_the_order_of_the_issue(made):
    html = made["html"]
    marks = ['id="title"', 'id="summary"', 'id="tables"', 'id="figures"', 'id="checklist"', 'id="appendix"']
    pos = [html.index(m) for m in marks]
    assert pos == sorted(pos)
    figs = ["tracking", "error", "control", "hybrid-split", "gain", "sliding", "lyapunov", "phase", "metric-bars",
            "bode", "poles", "feasibility"]
    fpos = [html.index(f'id="fig-{f}"') for f in figs]
    assert fpos == sorted(fpos)


def test_every_figure_was_drawn_on_the_paper_scenario(made):
    # hybrid and smc are present and the analysis was saved, so nothing is "not available"
    html = made["html"]
    figures_part = html[html.index('id="figures"'):html.index('id="checklist"')]
    assert "Not available" not in figures_part
    assert (made["out"] / "data" / "analysis.json").is_file()


def test_title_block_names_scenario_readings_and_provenance(made):
    html = made["html"]
    title = html[html.index('id="title"'):html.index('id="summary"')]
    readings = json.loads((made["out"] / "data" / "runs" / "hybrid" / "seed-0" / "metrics.json").read_text())["readings"]
    for key, value in readings.items():
        assert f"<code>{key}</code>" in title and f"<code>{value}</code>" in title
    assert "simulation.T=2" in title  # the override
    assert "numpy" in title and "weasyprint" in title  # software versions
    assert "simulation.T = 2.0 (paper: 10.0)" in title  # the difference from the paper's setup


# ---------------------------------------------------------------------------
# Numbers: the report shows the saved results, recomputed here from the runs
# ---------------------------------------------------------------------------


def _run_metric(out: Path, ctrl: str, seed: int, name: str) -> float:
    return json.loads((out / "data" / "runs" / ctrl / f"seed-{seed}" / "metrics.json").read_text())["metrics"][name]


def test_metric_table_shows_means_of_the_saved_runs(made):
    from mpcsmc_cli.report.content import fmt

    out, html = made["out"], made["html"]
    table = html[html.index('id="metric-table"'):html.index("The paper's figures and claims")]
    for ctrl in ("hybrid", "pid", "open-loop"):
        for name in ("ISE", "IAE", "ITAE"):
            # independent: mean of the two runs' metrics, and ISE from the saved trajectory itself
            mean = (_run_metric(out, ctrl, 0, name) + _run_metric(out, ctrl, 1, name)) / 2
            assert fmt(mean) in table, (ctrl, name, fmt(mean))
    traj = np.genfromtxt(out / "data" / "runs" / "hybrid" / "seed-0" / "trajectory.csv", delimiter=",", names=True)
    assert len(traj) == N_SHORT
    ise = float(np.sum(traj["e"] ** 2) * 0.01)  # ISE = Σ e² Ts (paper, section 4.1)
    assert ise == pytest.approx(_run_metric(out, "hybrid", 0, "ISE"), rel=1e-12)


def test_winner_and_relative_change_agree_with_the_runs(made):
    out, html = made["out"], made["html"]
    summary = html[html.index('id="summary"'):html.index('id="tables"')]
    means = {c: np.mean([_run_metric(out, c, s, "ISE") for s in (0, 1)]) for c in ("hybrid", "mpc", "smc", "pid")}
    rel = 100 * (means["hybrid"] - means["pid"]) / means["pid"]
    table = html[html.index('id="metric-table"'):]
    assert f"{rel:+.1f} %" in table  # hybrid ISE against the pid baseline
    row = re.search(r"<td>ISE \[rad² s\]</td><td><strong>([^<]+)</strong>", summary)
    assert row is not None
    winner = row.group(1)
    payload = json.loads((out / "data" / "comparison.json").read_text())
    everyone = dict(means, **{"open-loop": np.mean([_run_metric(out, "open-loop", s, "ISE") for s in (0, 1)])})
    best = min(everyone, key=everyone.get)
    if payload["winners"]["ISE"]:  # a winner only when its paired interval against every other excludes 0
        assert winner == payload["winners"]["ISE"][0] == best
    else:
        assert winner.startswith("no clear winner: " + best)


def test_paper_table_carries_the_papers_values(made):
    html = made["html"]
    part = html[html.index('id="tables"'):html.index('id="metric-table"')]
    for v in ("806.7", "82.61", "390.4", "≈ 1450", "≈ 125", "≈ 680", "44.4 %", "33.9 %", "42.6 %"):  # the paper
        assert v in part, v
    # T = 2 s is not the paper's setup: nothing may be marked reproduced
    assert 'class="status not-comparable"' in part and 'class="status reproduced"' not in part
    assert 'class="status not-reproduced"' not in part


def test_authority_verdict_and_bound_ratio(made):
    out, html = made["out"], made["html"]
    analysis = json.loads((out / "data" / "analysis.json").read_text())
    summary = html[html.index('id="summary"'):html.index('id="tables"')]
    # K = 0.01 N m/A cannot follow the reference (paper-notes item 8); the analysis says by how much
    assert analysis["feasibility"]["feasible"] is False
    assert "Actuator authority is insufficient" in summary
    # the ratio to the bound, recomputed from the runs and the saved bound
    b = analysis["bound"]["ISE"]
    ratio = np.mean([_run_metric(out, "hybrid", s, "ISE") for s in (0, 1)]) / b
    assert ratio >= 1.0 - 1e-6  # no controller beats the preview-optimal bound
    row = re.search(r"<tr><td>hybrid</td><td class=\"num\">([^<]+)</td>", summary[summary.index("/ bound"):])
    assert row is not None and float(row.group(1)) == pytest.approx(ratio, rel=5e-3)


def test_lyapunov_shading_matches_the_saved_V_dot(made):
    from mpcsmc_cli.report.figures import _intervals

    out, html = made["out"], made["html"]
    traj = np.genfromtxt(out / "data" / "runs" / "hybrid" / "seed-0" / "trajectory.csv", delimiter=",", names=True)
    mask = np.nan_to_num(traj["V_dot"], nan=-1.0) > 0
    frac = mask.mean()
    fig = html[html.index('id="fig-lyapunov"'):html.index('id="fig-spectrum"')]
    assert f"hybrid {100 * frac:.0f} %" in fig  # the caption: share of the samples with dV/dt > 0
    assert "dV/dt &gt; 0" in fig  # the sign strip's legend, as text in the SVG
    assert "\u0307" not in fig  # no combining dot (it comes apart in the PDF: "V◌")
    # the shaded intervals cover exactly the samples with V̇ > 0
    spans = _intervals(traj["t"], mask, 0.01)
    covered = np.zeros(len(mask), dtype=bool)
    for a, b in spans:
        covered |= (traj["t"] >= a - 1e-9) & (traj["t"] < b - 1e-9)
    assert np.array_equal(covered, mask)


def test_intervals_of_a_known_mask():
    from mpcsmc_cli.report.figures import _intervals

    t = np.arange(8) * 0.5
    mask = np.array([0, 1, 1, 0, 0, 1, 0, 1], dtype=bool)
    # runs at samples 1-2, 5 and 7, each extended by one sample time
    assert _intervals(t, mask, 0.5) == [(0.5, 1.5), (2.5, 3.0), (3.5, 4.0)]
    assert _intervals(t, np.zeros(8, dtype=bool), 0.5) == []


# ---------------------------------------------------------------------------
# The PDF
# ---------------------------------------------------------------------------


def test_pdf_has_pages_and_the_metric_table_as_text(made, pdf_text):
    from mpcsmc_cli.report.content import fmt

    pages, text = pdf_text
    assert pages >= 3
    flat = " ".join(text.split())
    assert "Metric table: every controller" in flat
    for name in ("ISE [rad² s]", "IAE [rad s]", "ITAE [rad s²]"):
        assert name in flat, name
    mean = (_run_metric(made["out"], "hybrid", 0, "ISE") + _run_metric(made["out"], "hybrid", 1, "ISE")) / 2
    assert fmt(mean) in flat
    # figure text is text in the PDF (svg.fonttype = 'none'), so axis labels are searchable
    assert "time t [s]" in flat and "angle θ [rad]" in flat


# ---------------------------------------------------------------------------
# The page in a browser
# ---------------------------------------------------------------------------


def chromium_screenshot(html_path: Path, png: Path, profile: Path, size=(1200, 2400)) -> list[str]:
    """Draw ``html_path`` in headless Chromium to ``png``; return the page's console messages."""
    if CHROMIUM is None:
        pytest.skip("chromium is not installed (.ci/run installs Debian's chromium package)")
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={profile}", f"--screenshot={png}", f"--window-size={size[0]},{size[1]}",
           "--enable-logging=stderr", "--v=0", html_path.resolve().as_uri()]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert png.is_file(), proc.stderr[-2000:]
    return [ln for ln in proc.stderr.splitlines() if ":CONSOLE" in ln]


def png_is_blank(png: Path) -> bool:
    from PIL import Image

    im = np.asarray(Image.open(png).convert("L"), dtype=float)
    return bool(im.std() < 2.0 or (im < 200).mean() < 0.005)


def test_chromium_draws_the_report_without_console_errors(made, tmp_path):
    png = tmp_path / "report.png"
    console = chromium_screenshot(made["out"] / "report.html", png, tmp_path / "profile")
    assert console == [], console
    assert not png_is_blank(png)
    from PIL import Image

    assert Image.open(png).size == (1200, 2400)


def test_chromium_draws_an_inline_figure(made, tmp_path):
    # one figure alone on a page: the browser must draw its curves (not an empty box)
    fig = re.search(r'<svg\b[^>]*id="svg-tracking".*?</svg>', made["html"], re.S).group(0)
    page = tmp_path / "fig.html"
    page.write_text(f"<!DOCTYPE html><html><body style='margin:0;width:800px'>{fig}</body></html>", encoding="utf-8")
    png = tmp_path / "fig.png"
    assert chromium_screenshot(page, png, tmp_path / "profile", size=(800, 500)) == []
    assert not png_is_blank(png)


def test_screenshot_checks_can_fail(tmp_path):
    # the checks above see a console error and a blank page
    page = tmp_path / "bad.html"
    page.write_text("<!DOCTYPE html><html><body><script>throw new Error('boom')</script></body></html>")
    console = chromium_screenshot(page, tmp_path / "bad.png", tmp_path / "profile", size=(400, 300))
    assert any("boom" in ln for ln in console)
    assert png_is_blank(tmp_path / "bad.png")


# ---------------------------------------------------------------------------
# Rendering from saved results only
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def rendered_again(made, tmp_path_factory):
    """``report_from_folder`` of the saved data once more in this process, PDF included, recording its progress,
    while simulating or analysing anything raises: one render that test_render_never_simulates and
    test_every_stage_reports_progress both read."""
    import importlib

    import mpcsmc_cli.analysis as analysis
    import mpcsmc_cli.simulation as simulation
    from mpcsmc_cli.report import report_from_folder

    def forbidden(*a, **k):
        raise AssertionError("the report re-simulated")

    feasibility = importlib.import_module("mpcsmc_cli.analysis.feasibility")  # the package's name is the function
    dest = tmp_path_factory.mktemp("again") / "again"
    calls = []
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(simulation, "simulate", forbidden)
        # nor may it re-analyse (it reads the one authority verdict of the saved feasibility, computing nothing)
        for module, name in ((analysis, "analyze"), (analysis, "analyze_or_note"), (analysis, "preview_optimal_bound"),
                             (feasibility, "feasibility"), (feasibility, "authority"), (feasibility, "flatness_inputs")):
            mp.setattr(module, name, forbidden)
        rendered = report_from_folder(made["out"] / "data", dest, pdf=True,
                                      progress=lambda stage, done, total: calls.append((stage, done, total)))
    return {"rendered": rendered, "dest": dest, "calls": calls}


def test_render_never_simulates(made, rendered_again):
    html = rendered_again["rendered"].html.read_text(encoding="utf-8")
    # same numbers as the original report (same saved data)
    table = lambda h: h[h.index('id="metric-table"'):h.index("The paper's figures and claims")]  # noqa: E731
    assert table(html) == table(made["html"])
    assert (rendered_again["dest"] / "data" / "comparison.json").read_bytes() == \
        (made["out"] / "data" / "comparison.json").read_bytes()


def test_without_analysis_sections_say_not_available(made, tmp_path):
    from mpcsmc_cli.report import report_from_folder
    from mpcsmc_cli.report.render import count_inline_figures

    data = tmp_path / "data"
    shutil.copytree(made["out"] / "data", data)
    (data / "analysis.json").unlink()
    rendered = report_from_folder(data, tmp_path / "rep", pdf=False)
    html = rendered.html.read_text(encoding="utf-8")
    assert set(rendered.missing) == {"bode", "sensitivity", "poles", "feasibility"}
    assert html.count("Not available:") == 4
    assert count_inline_figures(html) == 10
    assert "linear analysis" in html and "not available" in html


def test_report_from_a_single_simulate_folder_into_the_default_folder(tmp_path):
    from mpcsmc_cli.results import save_result
    from mpcsmc_cli.scenario import load_scenario
    from mpcsmc_cli.simulation import simulate

    sc = load_scenario("paper", ["simulation.T=0.5"])
    save_result(simulate(sc, "pid", overrides=["simulation.T=0.5"]), tmp_path / "run")
    proc = run_cli(["report", "--from", "run", "--no-pdf"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    made_dirs = list((tmp_path / "reports").iterdir())  # default: reports/<scenario>-<timestamp>/
    assert len(made_dirs) == 1 and re.fullmatch(r"paper-\d{8}-\d{6}", made_dirs[0].name)
    rep = made_dirs[0]
    assert (rep / "data" / "trajectory.csv").is_file()
    html = (rep / "report.html").read_text(encoding="utf-8")
    assert not (rep / "report.pdf").exists()  # --no-pdf
    # pid alone: no hybrid split, no k(t), s(t), V(t), no analysis; the rest is drawn
    missing = {"hybrid-split", "gain", "sliding", "lyapunov", "bode", "sensitivity", "poles", "feasibility"}
    for fig in missing:
        part = html[html.index(f'id="fig-{fig}"'):]
        assert "Not available" in part[:600], fig
    from mpcsmc_cli.report.figures import FIGURES, OPTIONAL_FIGURES

    # optional figures (the step response outside a step experiment) are left out, not "not available"
    assert html.count('class="figure-svg"') == len(FIGURES) - len(OPTIONAL_FIGURES) - len(missing)
    assert "figure" in proc.stderr  # notes naming the figures not drawn


def test_interrupt_leaves_nothing(made, tmp_path, monkeypatch):
    from mpcsmc_cli.report import build, render

    def interrupted(data, progress=None, **kwargs):
        # by now the data are half copied into the temporary report folder
        assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".rep.tmp-")]
        raise KeyboardInterrupt

    monkeypatch.setattr(render, "make_figures", interrupted)
    with pytest.raises(KeyboardInterrupt):
        build.report_from_folder(made["out"] / "data", tmp_path / "rep", pdf=True)
    assert list(tmp_path.iterdir()) == []


def test_refuses_to_replace_a_folder_that_is_not_a_report(made, tmp_path):
    from mpcsmc_cli.report import report_from_folder

    (tmp_path / "keep").mkdir()
    (tmp_path / "keep" / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="mpcsmc did not write"):
        report_from_folder(made["out"] / "data", tmp_path / "keep", pdf=False)
    assert (tmp_path / "keep" / "notes.txt").read_text() == "mine"
    with pytest.raises(InputError, match="--from"):
        report_from_folder(made["out"] / "data", made["out"] / "data" / "inside", pdf=False)


def test_from_with_another_baseline_is_refused(made, tmp_path):
    proc = run_cli(["report", "--from", str(made["out"] / "data"), "--baseline", "hybrid", "--no-pdf",
                    "--out", "rep"], tmp_path)
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith("mpcsmc: error: --baseline")
    assert "'pid'" in proc.stderr and not (tmp_path / "rep").exists()


def test_fmt_significant_digits():
    from mpcsmc_cli.report.content import fmt, fmt_mean_ci

    assert fmt(806.68) == "806.7" and fmt(82.61) == "82.61" and fmt(1450.0) == "1450"
    assert fmt(None) == "–" and fmt(math.nan) == "–" and fmt(0.0) == "0"
    assert fmt_mean_ci(10.0, [9.0, 11.0]) == "10 ± 1"
    assert fmt_mean_ci(10.0, None) == "10"


def test_report_without_the_analysis_and_from_runs_without_comparison(tmp_path, monkeypatch):
    # graceful degradation: a failed analysis is "not available" with its reason; runs saved
    # without comparison.json are summarised by the comparison's own statistics
    from mpcsmc_cli.report import build
    from mpcsmc_cli.scenario import load_scenario

    from mpcsmc_cli.studies import compare as study

    monkeypatch.setattr(study, "analyze_or_note", lambda sc, **kw: (None, "the analysis failed: RuntimeError: test"))
    sc = load_scenario("paper", ["simulation.T=0.5"])
    rendered = build.report_from_scenario(sc, controllers=["hybrid"], baseline="pid", seeds=2,
                                          overrides=["simulation.T=0.5"], dest=tmp_path / "rep", pdf=False)
    data = tmp_path / "rep" / "data"
    assert sorted(p.name for p in (data / "runs").iterdir()) == ["hybrid", "open-loop", "pid"]
    assert sorted(p.name for p in (data / "runs" / "pid").iterdir()) == ["seed-0", "seed-1"]
    assert (data / "comparison.json").exists() and not (data / "analysis.json").exists()
    html = rendered.html.read_text(encoding="utf-8")
    assert set(rendered.missing) == {"bode", "sensitivity", "poles", "feasibility"}
    assert "the analysis failed: RuntimeError: test" in html

    (data / "comparison.json").unlink()
    again = build.report_from_folder(data, tmp_path / "rep2", pdf=False)
    html = again.html.read_text(encoding="utf-8")
    # the summary aggregated from the runs equals the mean of the saved per-run metrics
    from mpcsmc_cli.report.content import fmt

    mean = np.mean([_run_metric(tmp_path / "rep", "hybrid", s, "ISE") for s in (0, 1)])
    assert fmt(mean) in html[html.index('id="metric-table"'):]


def test_diverged_runs_are_reported_not_hidden(tmp_path, monkeypatch):
    from mpcsmc_cli.report import build
    from mpcsmc_cli.scenario import load_scenario

    from mpcsmc_cli.studies import compare as study

    monkeypatch.setattr(study, "analyze_or_note", lambda sc, **kw: (None, "skipped in this test"))
    # |i| exceeds 5 A within the first 0.2 s under every powered controller (the initial error asks for 24 V)
    sets = ["simulation.T=1", "simulation.divergence_bound=5"]
    sc = load_scenario("paper", sets)
    rendered = build.report_from_scenario(sc, controllers=["hybrid"], baseline="pid", seeds=1, overrides=sets,
                                          dest=tmp_path / "rep", pdf=False, jobs=1)
    html = rendered.html.read_text(encoding="utf-8")
    statuses = {c: json.loads((tmp_path / "rep" / "data" / "runs" / c / "seed-0" / "metrics.json").read_text())["status"]
                for c in ("hybrid", "pid", "open-loop")}
    assert statuses["hybrid"] == "diverged" and statuses["pid"] == "diverged"
    assert "hybrid: diverged for seed(s) 0" in html
    check = re.search(r"<td>every run completed</td><td class=\"status (\w+)\">", html)
    assert check is not None and check.group(1) == "fail"
    assert "every hybrid run diverged" in html


@pytest.mark.parametrize("file, change, expect", [
    ("comparison.json", lambda p: p.update(rows=5), "comparison.json: rows: must be a JSON list"),
    ("comparison.json", lambda p: p["rows"][0]["metrics"].update(ISE=[1, 2]), "rows[0].metrics.ISE"),
    ("analysis.json", lambda a: a["poles"].update(plant_rest=[[1.0, "x"]]), "analysis.json: poles.plant_rest"),
    ("analysis.json", lambda a: a.update(bode=[]), "analysis.json: bode: must be a JSON dict"),
    ("analysis.json", lambda a: a["feasibility"].update(u_required="high"), "feasibility.u_required"),
    # a checklist row must be one the report can classify (analysis.checks.check writes pass/warn/fail)
    ("analysis.json", lambda a: a["checks"].insert(0, {"name": 1}), "analysis.json: checks[0]"),
    ("analysis.json", lambda a: a["checks"].insert(1, {"name": "x", "status": "ok", "detail": ""}), "checks[1]"),
    ("analysis.json", lambda a: a["checks"].append({"name": "x", "status": "pass", "detail": 3}), "checks["),
    # a typed section missing a key every analysis writes (records.PidMargins): the key path is named
    ("analysis.json", lambda a: a["margins"]["pid"].pop("closed_loop_stable"),
     "analysis.json: margins.pid.closed_loop_stable"),
])
def test_malformed_saved_json_is_one_input_error_naming_the_key(made, tmp_path, file, change, expect):
    from mpcsmc_cli.report import report_from_folder

    data = tmp_path / "saved"
    shutil.copytree(made["out"] / "data", data)
    obj = json.loads((data / file).read_text())
    change(obj)
    (data / file).write_text(json.dumps(obj))
    with pytest.raises(InputError) as err:
        report_from_folder(data, tmp_path / "rep", pdf=False)
    assert expect in err.value.one_line() and str(data) in err.value.one_line()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["saved"]  # nothing written, no temporary copy


def test_corrupt_trajectory_names_the_file_the_user_gave(made, tmp_path):
    data = tmp_path / "saved"
    shutil.copytree(made["out"] / "data", data)
    (data / "runs" / "pid" / "seed-1" / "trajectory.csv").write_text("t,r\n0,0\n")
    proc = run_cli(["report", "--from", "saved", "--no-pdf", "--out", "rep"], tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip() == ("mpcsmc: error: saved/runs/pid/seed-1/trajectory.csv: not a saved trajectory: "
                                   "columns theta, omega, current, e, u, u_mpc, u_smc, s, k, V, V_dot, d missing")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["saved"]


def test_long_series_are_thinned_keeping_their_extremes():
    from mpcsmc_cli.report.figures import MAX_POINTS, envelope_indices

    short = np.sin(np.arange(100.0))
    assert np.array_equal(envelope_indices(short), np.arange(100))  # few samples: all kept
    rng = np.random.default_rng(0)
    y = rng.normal(size=200_000)
    y[123_457] = 50.0  # one spike
    y[7] = -40.0
    idx = envelope_indices(y)
    assert len(idx) <= MAX_POINTS + 2 and np.all(np.diff(idx) > 0)  # bounded, in time order
    assert 123_457 in idx and 7 in idx and idx[0] == 0 and idx[-1] == len(y) - 1
    # the drawn envelope spans the same range as the data (independent: numpy min/max)
    assert y[idx].max() == y.max() and y[idx].min() == y.min()


def test_hybrid_against_the_baseline_with_a_paired_interval(made):
    from scipy.special import stdtrit

    out, html = made["out"], made["html"]
    part = html[html.index("The paper's question"):html.index("Who wins which metric")]
    h = np.array([_run_metric(out, "hybrid", s, "ISE") for s in (0, 1)])
    p = np.array([_run_metric(out, "pid", s, "ISE") for s in (0, 1)])
    rel = 100 * (h.mean() - p.mean()) / p.mean()
    d = h - p  # seeds pair the runs (same disturbance); t_{0.975, 1} from scipy
    half = stdtrit(1, 0.975) * d.std(ddof=1) / math.sqrt(2) * 100 / p.mean()
    lo, hi = rel - half, rel + half
    row = re.search(r"<td>ISE \[rad² s\]</td>.*?</tr>", part, re.S).group(0)
    assert f"{rel:+.1f} % [{lo:+.1f}, {hi:+.1f}]" in row
    verdict = "lower" if hi < 0 else "higher" if lo > 0 else "not distinguishable"
    assert f">{verdict}</td>" in row


# ---------------------------------------------------------------------------
# Complete from saved runs (issue 15)
# ---------------------------------------------------------------------------


def test_report_from_a_compare_folder_has_every_figure(made, tmp_path):
    """``compare --out`` saves the analysis, so ``report --from`` draws the same figures as ``report``
    (no "not saved" gaps); ``--no-bound`` is respected: the saved analysis then has no bound."""
    proc = run_cli(["compare", "paper", *SHORT, "--out", "cmp"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    analysis = json.loads((tmp_path / "cmp" / "analysis.json").read_text(encoding="utf-8"))
    saved = json.loads((tmp_path / "cmp" / "comparison.json").read_text(encoding="utf-8"))
    assert analysis["bound"]["ISE"] == pytest.approx(saved["bound"]["ISE"], rel=1e-12)  # one bound, not two
    proc = run_cli(["report", "--from", "cmp", "--out", "rep", "--no-pdf"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "not available" not in proc.stderr
    made_figs = sorted(p.name for p in (made["out"] / "figures").iterdir())
    assert sorted(p.name for p in (tmp_path / "rep" / "figures").iterdir()) == made_figs
    html = (tmp_path / "rep" / "report.html").read_text(encoding="utf-8")
    assert "not saved" not in html

    # the bound is the scenario's, whatever the controllers and seeds: one PID run suffices to see it left out
    proc = run_cli(["compare", "paper", "--set", "simulation.T=2", "--seeds", "1", "--controllers", "pid", "--no-bound",
                    "--out", "cmp-nb"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    analysis = json.loads((tmp_path / "cmp-nb" / "analysis.json").read_text(encoding="utf-8"))
    assert analysis["bound"] is None and analysis["checks"]


def test_report_no_bound(tmp_path):
    """``report --no-bound`` computes no bound: the saved analysis and comparison have none, and the
    option is refused with --from (the saved results are shown as they are)."""
    proc = run_cli(["report", "paper", "--set", "simulation.T=1", "--seeds", "1", "--controllers", "pid",
                    "--no-bound", "--no-pdf", "--out", "rep"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    data = tmp_path / "rep" / "data"
    assert json.loads((data / "analysis.json").read_text(encoding="utf-8"))["bound"] is None
    assert json.loads((data / "comparison.json").read_text(encoding="utf-8"))["bound_ratio"] is None
    bad = run_cli(["report", "--from", "rep/data", "--no-bound", "--out", "rep2"], tmp_path)
    assert bad.returncode == 2 and "--no-bound" in bad.stderr and "Traceback" not in bad.stderr


# ---------------------------------------------------------------------------
# Long runs: bounded size and time (issue 15)
# ---------------------------------------------------------------------------

#: Budget of a T = 600 s report (hybrid, pid and open-loop, one seed, --no-bound --no-pdf): the page and its
#: figures must not grow with T (min/max envelopes, zoom windows). Measured at about 2.5 MB of HTML and
#: 60 s on 2 shared cores under load; the budget leaves room for a slower machine.
LONG_T = 600
LONG_HTML_MAX_BYTES = 8_000_000
LONG_FIGURE_MAX_BYTES = 1_500_000
LONG_SECONDS_MAX = 300


def test_a_600_s_report_stays_within_its_size_and_time_budget(tmp_path):
    import time

    t0 = time.perf_counter()
    proc = run_cli(["report", "paper", "--set", f"simulation.T={LONG_T}", "--seeds", "1", "--controllers",
                    "hybrid,pid", "--no-bound", "--no-pdf", "--out", "long"], tmp_path, timeout=2 * LONG_SECONDS_MAX)
    elapsed = time.perf_counter() - t0
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "long"
    html = out / "report.html"
    assert html.stat().st_size < LONG_HTML_MAX_BYTES, html.stat().st_size
    sizes = {p.name: p.stat().st_size for p in (out / "figures").iterdir()}
    assert max(sizes.values()) < LONG_FIGURE_MAX_BYTES, sizes
    assert elapsed < LONG_SECONDS_MAX, elapsed
    text = html.read_text(encoding="utf-8")
    # the zoom windows of a long run: the first seconds and a representative interval mid-run
    fig = text[text.index('id="fig-control"'):text.index('id="fig-hybrid-split"')]
    assert "first 5 s" in fig and f"t = {LONG_T / 2 - 2.5:g} to {LONG_T / 2 + 2.5:g} s" in fig
    # every point of a drawn series is a path vertex: bounded by the envelope, not by N = T/Ts = 60000
    from mpcsmc_cli.report.figures import MAX_POINTS

    longest = max(len(d.split()) for d in re.findall(r' d="([^"]*)"', fig))
    assert longest < 4 * MAX_POINTS


# ---------------------------------------------------------------------------
# The new figures in a browser and in the PDF (issue 15)
# ---------------------------------------------------------------------------

NEW_FIGURES = ("control", "gain", "sliding", "lyapunov", "spectrum", "phase", "sensitivity", "poles")


def _controller_color_share(png: Path, hex_color: str) -> float:
    """Share of the pixels within a small distance of a controller's colour."""
    from PIL import Image

    im = np.asarray(Image.open(png).convert("RGB"), dtype=float)
    rgb = np.array([int(hex_color[i:i + 2], 16) for i in (1, 3, 5)], dtype=float)
    return float((np.abs(im - rgb).sum(axis=2) < 60).mean())


@pytest.mark.parametrize("fig_id", NEW_FIGURES)
def test_chromium_draws_each_new_figure(made, tmp_path, fig_id):
    """Each rewritten figure alone on a page: drawn (not blank), no console errors, and the figures with one
    panel per controller show every controller's colour (so no trace hides another)."""
    from mpcsmc_cli.report.figures import color

    fig = re.search(rf'<svg\b[^>]*id="svg-{fig_id}".*?</svg>', made["html"], re.S).group(0)
    page = tmp_path / f"{fig_id}.html"
    page.write_text(f"<!DOCTYPE html><html><body style='margin:0;width:900px'>{fig}</body></html>", encoding="utf-8")
    png = tmp_path / f"{fig_id}.png"
    assert chromium_screenshot(page, png, tmp_path / "profile", size=(900, 1100)) == []
    assert not png_is_blank(png)
    per_controller = {"control": ("hybrid", "mpc", "smc", "pid"), "gain": ("hybrid", "smc"),
                      "sliding": ("hybrid", "smc"), "lyapunov": ("hybrid", "smc"),
                      "phase": ("hybrid", "mpc", "smc", "pid", "open-loop")}
    for ctrl in per_controller.get(fig_id, ()):
        assert _controller_color_share(png, color(ctrl)) > 1e-4, ctrl


def test_the_control_figure_has_one_panel_per_powered_controller(made):
    fig = made["html"][made["html"].index('id="svg-control"'):made["html"].index('id="fig-hybrid-split"')]
    for ctrl in ("hybrid", "mpc", "smc", "pid"):
        assert f"{ctrl}: at ±u_max" in fig
    assert "open-loop: at" not in fig and "saturation |u| ≥ u_max" in fig


def test_pdf_holds_the_new_figures_text(pdf_text):
    """The figure text survives the PDF: dV/dt (no combining dot), the pole map's zoom, every analysed law,
    S and T, the spectrum, and the tables of loops and chattering."""
    _, text = pdf_text
    flat = " ".join(text.split())
    assert "\u0307" not in flat
    for s in ("|dV/dt| (log)", "dV/dt > 0", "zoom near z = 1", "SMC alone linear part, k = k_max",
              "hybrid linear part, k = k_max", "|S| [dB]", "|T| [dB]", "PSD of u [V²/Hz]",
              "The loops in frequency", "disk margin", "Chattering of the control voltage", "u [V]"):
        assert s in flat, s


def test_paper_marks_only_on_the_paper_setup(made):
    """The short report (T = 2 s) is not the paper's setup: no ±15 V, |e| < 0.5 rad or k ≈ 35 marks, the claims
    are "not comparable" and none of them is a check."""
    html = made["html"]
    figs = html[html.index('<section id="figures">'):html.index('<section id="checklist">')]
    for mark in ("paper's ±15 V", "paper's |e| &lt; 0.5 rad", "paper: peak ≈ 35"):
        assert mark not in figs, mark
    claims = html[html.index('class="data claims"'):html.index('id="loops"')]
    assert "not comparable" in claims and ">pass<" not in claims and ">fail<" not in claims
    checklist = html[html.index('<section id="checklist">'):html.index('<section id="appendix">')]
    assert "paper's claim:" not in checklist


def test_summary_lists_every_failed_check(made):
    html = made["html"]
    summary = html[html.index('<section id="summary">'):html.index('<section id="tables">')]
    checklist = html[html.index('<section id="checklist">'):html.index('<section id="appendix">')]
    failed = re.findall(r'<tr><td>([^<]+)</td><td class="status fail">fail</td>', checklist)
    assert failed  # the paper's reference is infeasible within ±24 V: at least that check fails
    for name in failed:
        if name != "better than the unpowered motor":
            assert f"Failed check: {name}" in summary.replace("&#39;", "'"), name


def test_every_stage_reports_progress(rendered_again):
    """Rendering reports the figures one by one, the HTML, and the PDF in two steps (layout, then file)."""
    from mpcsmc_cli.report.figures import FIGURES

    calls = rendered_again["calls"]
    assert (rendered_again["dest"] / "report.pdf").is_file()
    figs = [c for c in calls if c[0] == "figures"]
    assert figs == [("figures", i, len(FIGURES)) for i in range(len(FIGURES) + 1)]
    assert ("html", 1, 1) in calls
    assert [c for c in calls if c[0] == "pdf"] == [("pdf", 0, 2), ("pdf", 1, 2), ("pdf", 2, 2)]


# ---------------------------------------------------------------------------
# report --identification (issue 21 item 5): a saved identify --out, given as its folder, sidecar or scenario
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def identified_dir(tmp_path_factory):
    """``identify --out ident/identified.toml`` of a 1 s PRBS open-loop log of authority (simulate --out)."""
    root = tmp_path_factory.mktemp("ident")
    sim = run_cli(["simulate", "authority", "-c", "open-loop", "--set", "simulation.Ts=0.001", "--set",
                   "open_loop.kind=prbs", "--set", "open_loop.u=12", "--set", "open_loop.period=200", "--set",
                   "simulation.T=1", "--out", "run"], root)
    assert sim.returncode == 0, sim.stderr
    proc = run_cli(["identify", "run/trajectory.csv", "--out", "ident/identified.toml"], root)
    assert proc.returncode == 0, proc.stderr
    return root / "ident"


def test_report_from_with_identification_dir_has_the_section(made, identified_dir, tmp_path):
    from mpcsmc_cli.report.identification import read_identification

    sidecar = identified_dir / "identified.identification.json"
    payload = json.loads(sidecar.read_text())
    # the folder, the sidecar and the identified scenario name the same saved identification
    assert (read_identification(identified_dir) == read_identification(sidecar)
            == read_identification(identified_dir / "identified.toml") == payload)
    proc = run_cli(["report", "--from", str(made["out"] / "data"), "--identification", str(identified_dir),
                    "--no-pdf", "--out", "rep"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    html = (tmp_path / "rep" / "report.html").read_text(encoding="utf-8")
    assert 'id="identification"' in html and payload["data"]["sha256"] in html
    for k in payload["parameters"]:
        assert f"<code>{k}</code>" in html
    assert json.loads((tmp_path / "rep" / "data" / "identification.json").read_text()) == payload
    assert (tmp_path / "rep" / "figures" / "ident-signals.svg").is_file()
    assert 'id="identification"' not in made["html"]  # without it: no section


def test_bad_identification_is_one_line_exit_2(made, identified_dir, tmp_path):
    (tmp_path / "empty").mkdir()
    (tmp_path / "two").mkdir()
    good = (identified_dir / "identified.identification.json").read_text()
    for name in ("a", "b"):
        (tmp_path / "two" / f"{name}.identification.json").write_text(good)
    broken = json.loads(good)
    del broken["residual_tests"]
    (tmp_path / "broken.identification.json").write_text(json.dumps(broken))
    (tmp_path / "notours.json").write_text('{"parameters": {}}')
    (tmp_path / "bad.json").write_text("{not json")
    cases = [(tmp_path / "missing", "no such folder"), (tmp_path / "empty", "holds no"),
             (tmp_path / "two", "several identifications"), (tmp_path / "broken.identification.json", "residual_tests"),
             (tmp_path / "notours.json", "not an identification"), (tmp_path / "bad.json", "cannot read"),
             (tmp_path / "x.toml", "beside it")]
    for path, words in cases:
        proc = run_cli(["report", "--from", str(made["out"] / "data"), "--identification", str(path), "--no-pdf",
                        "--out", "rep"], tmp_path)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("mpcsmc: error:"), (path, proc.stderr)
        assert words in lines[0] and "Traceback" not in proc.stderr, (path, lines)
        assert not (tmp_path / "rep").exists()


# ---------------------------------------------------------------------------
# The layout (issue 24 class 10): pages, what the legends name, commands
# ---------------------------------------------------------------------------


def test_no_pdf_page_holds_only_a_heading(pdf_pages):
    """A heading alone at the foot of a page (its table pushed whole to the next) was page 15 of paper's PDF."""
    footer = re.compile(r"^(mpcsmc design review|page \d+ of \d+)$")
    for n, page in enumerate(pdf_pages, start=1):
        lines = [ln.strip() for ln in page.splitlines() if ln.strip()]
        body = [ln for ln in lines if not footer.match(ln)]
        assert len(body) > 1, (n, body)


def test_provenance_commands_break_between_words_only(made):
    """Each word of a command line is one unbreakable span: "--seeds" never splits at its hyphens."""
    title = made["html"][:made["html"].index('id="summary"')]
    cmds = re.findall(r'<code class="cmd">(.*?)</code>', title, re.S)
    assert len(cmds) >= 2  # the results' and the report's command (and the overrides)
    words = [w for c in cmds for w in re.findall(r'<span class="(?:w|long)">([^<]*)</span>', c)]
    for opt in ("--baseline", "--seeds", "--set", "--out", "simulation.T=2"):
        assert opt in words, opt
    assert all(re.sub(r'<span class="(?:w|long)">[^<]*</span>', "", c).strip() == "" for c in cmds)
    assert "code.cmd .w, table.readings code { white-space: nowrap; }" in made["html"]


def _first(svg: str, pattern: str) -> int:
    m = re.search(pattern, svg)
    assert m, pattern
    return m.start()


def test_lines_and_bands_the_legend_names_are_drawn_over_what_hid_them(made):
    from mpcsmc_cli.report.figures import LIMIT_COLOR, color

    figs = made["out"] / "figures"
    gain = (figs / "gain.svg").read_text()
    # the gain rests on k_max: the k_max line (dashed, LIMIT_COLOR) is drawn after (over) the gain's curve
    assert _first(gain, f"stroke: {color('hybrid')}") < _first(gain, f"stroke: {LIMIT_COLOR}")
    feas = (figs / "feasibility.svg").read_text()
    # the reachable band after (over) the full-height shading of the instants that ask for more than u_max
    if re.search(f"fill: {LIMIT_COLOR}", feas):
        assert _first(feas, f"fill: {LIMIT_COLOR}") < _first(feas, "fill: #4daf4a")
    sliding = (figs / "sliding.svg").read_text()
    assert _first(sliding, f"stroke: {color('hybrid')}") < _first(sliding, "fill: #9467bd")  # the band over s
    assert "stroke: #6a3d9a" in sliding  # and its edges


def test_a_thin_boundary_layer_gets_a_symlog_axis(made):
    """paper: η = 0.5 against |s| up to about 100: the layer is linear inside ±η, log beyond it."""
    from mpcsmc_cli.report.data import load_report_data
    from mpcsmc_cli.report.figures import sliding_figure

    data = load_report_data(made["out"] / "data")
    fig = sliding_figure(data)
    s = np.concatenate([np.asarray(data.first_run(c).trajectory["s"], float) for c in ("hybrid", "smc")])
    lim = 1.1 * np.quantile(np.abs(s[np.isfinite(s)]), 0.98)
    assert (lim > 20 * data.scenario.smc.eta) == ("symlog" in fig.caption)


def test_a_heading_keeps_the_start_of_its_long_table_on_its_page():
    """The report's CSS printed by WeasyPrint: a checklist longer than a page after a heading near the foot of
    a page. The rule "table { break-inside: avoid }" pushed the table whole past the next page and left the
    heading alone on a page (paper's "4 Review checklist"); now the heading and the first rows share a page."""
    import io

    import weasyprint
    from pypdf import PdfReader

    from mpcsmc_cli.resources import templates_dir

    css = (templates_dir() / "report.css").read_text(encoding="utf-8")
    rows = "".join(f"<tr><td>check {i}</td><td>pass</td><td>why {i} {'word ' * 20}</td></tr>" for i in range(60))
    for spacer_mm in (230, 248):
        html = (f"<html><head><style>{css}</style></head><body><main><section><div style='height:{spacer_mm}mm'>"
                f"filler</div></section><section><h2>4 Review checklist</h2><table class='data checklist'><thead>"
                f"<tr><th>check</th><th>status</th><th>why</th></tr></thead><tbody>{rows}</tbody></table>"
                "</section></main></body></html>")
        pages = [p.extract_text() for p in PdfReader(io.BytesIO(weasyprint.HTML(string=html).write_pdf())).pages]
        (page,) = [t for t in pages if "4 Review checklist" in t]
        assert "check 0" in page, spacer_mm
        assert sum("why 59" in t for t in pages) == 1 and all("check" in t for t in pages[1:])
