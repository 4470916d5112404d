"""``report --from REPORT/data`` reuses the figures an earlier render of the same data drew (issue 26 item 3).

Each figure is keyed by the code version and the parts of the saved data it read
(:mod:`mpcsmc_cli.report.reuse`). These tests count which figure functions run (a wrapper that
appends the figure's id to a file, so the forked drawing process counts too), change one number
in the saved data and check that only the figures that read it are drawn again, and that a reused
figure is byte for byte what a fresh render of the same data writes.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

import mpcsmc_cli.report.figures as F
from mpcsmc_cli.report import reuse
from mpcsmc_cli.report.build import report_from_scenario
from mpcsmc_cli.report.render import render_report
from mpcsmc_cli.scenario import load_scenario

ANALYSIS_FIGURES = {"bode", "sensitivity", "poles", "feasibility"}


@pytest.fixture(scope="module")
def rep(tmp_path_factory):
    """A short report of the paper (T = 2 s, 2 seeds), without the PDF."""
    root = tmp_path_factory.mktemp("reuse")
    sc = load_scenario("paper", ["simulation.T=2"])
    report_from_scenario(sc, controllers=["hybrid", "mpc", "smc", "pid", "open-loop"], baseline="pid", seeds=2,
                         overrides=["simulation.T=2"], dest=root / "rep", pdf=False, jobs=1)
    return root / "rep"


@pytest.fixture
def drawn(tmp_path, monkeypatch):
    """The ids of the figures drawn while the test runs (in this process or the forked copy)."""
    log = tmp_path / "drawn.txt"
    log.write_text("")

    def counted(fig_id, fn):
        def wrapper(*args, **kwargs):
            with log.open("a") as f:
                f.write(fig_id + "\n")
            return fn(*args, **kwargs)
        return wrapper

    monkeypatch.setattr(F, "FIGURES", tuple((i, counted(i, fn)) for i, fn in F.FIGURES))
    return lambda: sorted(log.read_text().split())


def _render(data_dir: Path, out: Path) -> Path:
    out.mkdir()
    render_report(data_dir, out, pdf=False, command=["mpcsmc", "report"], source_label="data/")
    return out


def _figures(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((folder / "figures").glob("*.svg"))}


def _page(folder: Path) -> str:  # the page without the time it was made
    return re.sub(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\+00:00", "TIME", (folder / "report.html").read_text())


def _fresh(data_dir: Path, tmp_path: Path) -> Path:
    """A render of a copy of ``data_dir`` that no earlier render of it sits beside (nothing to reuse)."""
    plain = shutil.copytree(data_dir, tmp_path / "plain")
    assert reuse.earlier_render(str(plain)) is None
    return _render(plain, tmp_path / "fresh")


def test_the_same_data_reuse_every_figure_byte_for_byte(rep, tmp_path, drawn):
    again = _render(rep / "data", tmp_path / "again")
    assert drawn() == []
    fresh = _fresh(rep / "data", tmp_path)
    assert len(drawn()) == len(F.FIGURES)  # the guard: a fresh render draws them all
    assert _figures(again) == _figures(fresh) == _figures(rep) and len(_figures(rep)) >= 13
    assert _page(again) == _page(fresh)
    assert (again / reuse.INDEX_FILE).read_bytes() == (fresh / reuse.INDEX_FILE).read_bytes()


def _changed_copy(rep: Path, tmp_path: Path, edit) -> Path:
    copy = shutil.copytree(rep, tmp_path / "rep2")
    edit(copy / "data")
    return copy / "data"


def _scale_bode_point(data: Path) -> None:
    a = json.loads((data / "analysis.json").read_text())
    a["bode"]["plant"]["mag_db"][5] += 7.0
    (data / "analysis.json").write_text(json.dumps(a))


def _change_hybrid_u(data: Path) -> None:
    p = data / "runs" / "hybrid" / "seed-0" / "trajectory.csv"
    lines = p.read_text().splitlines(keepends=True)
    head = lines[0].strip().split(",")
    row = lines[50].rstrip("\n").split(",")
    row[head.index("u_smc")] = repr(float(row[head.index("u_smc")]) + 3.0)
    lines[50] = ",".join(row) + "\n"
    p.write_text("".join(lines))


def test_one_changed_analysis_number_redraws_only_the_figure_that_read_it(rep, tmp_path, drawn):
    data = _changed_copy(rep, tmp_path, _scale_bode_point)
    again = _render(data, tmp_path / "again")
    assert drawn() == ["bode"]
    figs = _figures(again)
    assert figs["bode.svg"] != _figures(rep)["bode.svg"]
    assert {k: v for k, v in figs.items() if k != "bode.svg"} == {
        k: v for k, v in _figures(rep).items() if k != "bode.svg"}
    assert figs == _figures(_fresh(data, tmp_path))


def test_one_changed_run_sample_redraws_the_figures_of_that_run(rep, tmp_path, drawn):
    data = _changed_copy(rep, tmp_path, _change_hybrid_u)
    again = _render(data, tmp_path / "again")
    redrawn = set(drawn())
    assert "hybrid-split" in redrawn and not redrawn & ANALYSIS_FIGURES
    index = json.loads((rep / reuse.INDEX_FILE).read_text())["figures"]
    assert redrawn == {k for k, e in index.items() if "run:hybrid/0" in e["units"]}
    assert _figures(again)["hybrid-split.svg"] != _figures(rep)["hybrid-split.svg"]
    assert _figures(again) == _figures(_fresh(data, tmp_path))


def test_other_code_redraws_every_figure(rep, tmp_path, drawn, monkeypatch):
    monkeypatch.setattr(reuse, "_code_version", "another version of the package")
    _render(rep / "data", tmp_path / "again")
    assert len(drawn()) == len(F.FIGURES)


def test_a_tampered_figure_file_is_drawn_again(rep, tmp_path, drawn):
    copy = shutil.copytree(rep, tmp_path / "rep2")
    svg = copy / "figures" / "poles.svg"
    svg.write_text(svg.read_text().replace("</svg>", "<!-- x --></svg>"))
    again = _render(copy / "data", tmp_path / "again")
    assert drawn() == ["poles"]
    assert _figures(again) == _figures(rep)


def test_the_index_is_not_listed_among_the_data(rep):
    assert reuse.INDEX_FILE not in (rep / "report.html").read_text()
    assert not (rep / "data" / reuse.INDEX_FILE).exists()
