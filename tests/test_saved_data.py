"""Issue 10, class "saved data are checked": `report --from` refuses a folder whose data are
broken or contradict themselves, with one line naming the file and the problem (exit 2).

One real `compare --out` folder is made once; every case edits a copy of it.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from mpcsmc_cli.errors import InputError
from mpcsmc_cli.report.data import load_report_data
from forked_cli import run_mpcsmc  # noqa: E402


@pytest.fixture(scope="module")
def saved(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("saved")
    proc = run_mpcsmc(["compare", "paper", "--seeds", "2", "--no-bound", "--controllers", "hybrid,pid", "--set",
                       "simulation.T=0.3", "--out", "cmp"], cwd=base, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return base / "cmp"


def _json_edit(rel: str, edit):
    def apply(folder: Path) -> None:
        path = folder / rel
        data = json.loads(path.read_text())
        data = edit(data)
        path.write_text(json.dumps(data))
    return apply


def _set(path: list, value):
    def edit(data):
        d = data
        for k in path[:-1]:
            d = d[k]
        d[path[-1]] = value
        return data
    return edit


def _text(rel: str, text: str):
    def apply(folder: Path) -> None:
        (folder / rel).write_text(text)
    return apply


def _cell(rel: str, line: int, col: int, value: str):
    def apply(folder: Path) -> None:
        path = folder / rel
        lines = path.read_text().splitlines()
        cells = lines[line].split(",")
        cells[col] = value
        lines[line] = ",".join(cells)
        path.write_text("\n".join(lines) + "\n")
    return apply


RUN = "runs/hybrid/seed-0"
CASES = {
    # metrics.json of a run: wrong types
    "metric-a-string": (_json_edit(f"{RUN}/metrics.json", _set(["metrics", "ISE"], "abc")), "metrics.ISE"),
    "metric-a-list": (_json_edit(f"{RUN}/metrics.json", _set(["metrics", "ISE"], [1, 2])), "metrics.ISE"),
    "metric-a-bool": (_json_edit(f"{RUN}/metrics.json", _set(["metrics", "IAE"], True)), "metrics.IAE"),
    "metrics-not-an-object": (_json_edit(f"{RUN}/metrics.json", _set(["metrics"], [])), "metrics"),
    "seed-a-string": (_json_edit(f"{RUN}/metrics.json", _set(["seed"], "x")), "seed"),
    "seed-a-fraction": (_json_edit(f"{RUN}/metrics.json", _set(["seed"], 0.5)), "seed"),
    "status-unknown": (_json_edit(f"{RUN}/metrics.json", _set(["status"], "great")), "status"),
    "no-scenario-name": (_json_edit(f"{RUN}/metrics.json", lambda d: {k: v for k, v in d.items() if k != "scenario"}),
                         "scenario"),
    "summary-a-list": (_text(f"{RUN}/metrics.json", "[1, 2]"), "metrics.json"),
    "summary-not-json": (_text(f"{RUN}/metrics.json", "{"), "metrics.json"),
    "readings-a-number": (_json_edit(f"{RUN}/metrics.json", _set(["readings"], 5)), "readings"),
    "an-infinite-metric": (_text(f"{RUN}/metrics.json", json.dumps({
        "scenario": "paper", "controller": "hybrid", "seed": 0, "status": "ok", "metrics": {"ISE": 1}})
        .replace('"ISE": 1', '"ISE": 1e999')), "metrics.ISE"),
    # the trajectory
    "trajectory-cell-text": (_cell(f"{RUN}/trajectory.csv", 3, 2, "abc"), "column theta"),
    "trajectory-short-row": (_cell(f"{RUN}/trajectory.csv", 4, 13, "1,2"), "line 5"),
    # comparison.json against itself and the runs
    "mean-contradicts-values": (_json_edit("comparison.json", _set(["rows", 0, "metrics", "ISE", "mean"], 1.0)),
                                "not the mean of its per-seed values"),
    "value-contradicts-the-run": (_json_edit("comparison.json", _set(["rows", 0, "metrics", "IAE", "values", 1], 3.0)),
                                  "disagrees with runs/hybrid/seed-1/metrics.json"),
    "values-wrong-length": (_json_edit("comparison.json", _set(["rows", 0, "metrics", "IAE", "values"], [1.0])),
                            "one per seed"),
    "baseline-not-a-row": (_json_edit("comparison.json", _set(["baseline"], "smc")), "baseline"),
    "seeds-not-integers": (_json_edit("comparison.json", _set(["seeds"], ["a", "b"])), "seeds"),
    "rows-an-object": (_json_edit("comparison.json", _set(["rows"], {})), "rows"),
    "a-run-folder-deleted": (lambda folder: shutil.rmtree(folder / "runs" / "pid" / "seed-1"), "run missing"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_broken_saved_folder_is_refused_naming_the_file(case, saved, tmp_path):
    edit, fragment = CASES[case]
    folder = tmp_path / "cmp"
    shutil.copytree(saved, folder)
    edit(folder)
    with pytest.raises(InputError) as info:
        load_report_data(folder)
    line = info.value.one_line()
    assert fragment in line and "\n" not in line, line


@pytest.mark.parametrize("case", ["metric-a-string", "mean-contradicts-values", "a-run-folder-deleted",
                                  "trajectory-cell-text"])
def test_report_from_a_broken_folder_exits_2_with_one_line(case, saved, tmp_path):
    edit, fragment = CASES[case]
    folder = tmp_path / "cmp"
    shutil.copytree(saved, folder)
    edit(folder)
    proc = run_mpcsmc(["report", "--from", "cmp", "--out", "rep", "--no-pdf"], cwd=tmp_path, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mpcsmc: error: ") and fragment in lines[0], lines
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cmp"]  # nothing written


def test_the_unedited_folder_loads(saved):
    data = load_report_data(saved)
    assert data.controllers == ["hybrid", "pid", "open-loop"] and data.seeds == [0, 1]
