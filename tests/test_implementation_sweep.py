"""The report's implementation sweep (issue 22 item 4): :mod:`mpcsmc_cli.implementation_sweep` and its section.

Every cell is checked against an independent run of the same point made through the scenario loader
(``--set implementation.delay_samples=...``), its chattering index recomputed with numpy from the
definition mean|Δu|/(2 u_max) and its verdict from the run's step figures against the limits by hand.
The report is made once through the real command line on the bundled ``qube-servo`` at a short T.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from forked_cli import run_mpcsmc
from mpcsmc_cli.implementation_sweep import ImplementationSweep, run_implementation_sweep, sweep_grid
from mpcsmc_cli.scenario import load_scenario
from mpcsmc_cli.simulation import simulate

SHORT = ["simulation.T=0.03"]  # 300 samples at Ts = 0.1 ms: the 20 ms step and 10 ms after it


@pytest.fixture(scope="module")
def sweep():
    return run_implementation_sweep(load_scenario("qube-servo", SHORT), ["pid", "open-loop", "smc"], jobs=1)


def test_the_grid_is_delays_0_to_3_and_the_scenarios_encoder_halved_doubled_and_ideal(sweep):
    assert sweep.delays == (0, 1, 2, 3)
    assert sweep.encoders == (0, 4096, 2048, 1024)  # qube-servo: 2048 counts/rev
    assert (sweep.scenario_delay, sweep.scenario_encoder) == (1, 2048)
    assert sweep.controllers == ("pid", "smc")  # open-loop dropped: its u depends on no measurement
    assert len(sweep.cells) == 2 * 4 * 4 and sweep.seed == 0 and sweep.T == 0.03
    sc = load_scenario("qube-servo", [*SHORT, "implementation.encoder_counts=0", "implementation.delay_samples=5"])
    assert sweep_grid(sc) == ((0, 1, 2, 3, 5), (0,))
    assert sweep_grid(sc.with_updates(implementation={"encoder_counts": 1}))[1] == (0, 2, 1)
    # the saved record reads back as it was
    assert ImplementationSweep.from_json(json.loads(json.dumps(sweep.to_json()))) == sweep


@pytest.mark.parametrize("ctrl,delay,enc", [("pid", 2, 1024), ("pid", 0, 0), ("smc", 3, 4096)])
def test_a_cell_equals_an_independent_run_of_that_point(sweep, ctrl, delay, enc):
    sc = load_scenario("qube-servo", [*SHORT, f"implementation.delay_samples={delay}",
                                      f"implementation.encoder_counts={enc}"])
    r = simulate(sc, ctrl, seed=0)
    cell = sweep.cell(ctrl, delay, enc)
    assert cell.status == r.status == "ok"
    assert cell.ISE == r.metrics["ISE"]
    u = np.asarray(r.trajectory["u"])
    assert cell.chattering_index == pytest.approx(np.mean(np.abs(np.diff(u))) / (2 * 10.0), rel=1e-12)  # u_max 10 V
    step = r.metrics["step"]  # qube-servo's specs: settling_time < 0.15, overshoot < 10, steady_state_error < 0.01
    limits = {"settling_time": 0.15, "overshoot": 10.0, "steady_state_error": 0.01}
    failed = tuple(k for k, lim in limits.items() if not (np.isfinite(step[k] or np.nan) and step[k] < lim))
    assert cell.failed_specs == failed and cell.passed is (not failed)


def test_the_delay_changes_the_loop(sweep):
    """Not a grid of one run: each delay and encoder gives another ISE."""
    ises = {(c.delay_samples, c.encoder_counts): c.ISE for c in sweep.cells if c.controller == "pid"}
    assert len(set(ises.values())) == len(ises)


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    root = tmp_path_factory.mktemp("sweep")
    env = dict(os.environ, PYTHONUNBUFFERED="1", COLUMNS="200")
    proc = run_mpcsmc(["report", "qube-servo", "--set", SHORT[0], "--controllers", "pid", "--seeds", "1",
                       "--no-bound", "-j", "1", "--out", "rep"], cwd=root, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return root / "rep"


def test_report_of_qube_servo_has_the_sweep_in_html_and_pdf(made):
    from pypdf import PdfReader

    html = (made / "report.html").read_text(encoding="utf-8")
    assert 'id="implementation-sweep"' in html and 'id="fig-implementation-sweep"' in html
    assert (made / "figures" / "implementation-sweep.svg").is_file()
    saved = ImplementationSweep.from_json(json.loads((made / "data" / "implementation_sweep.json").read_text()))
    assert saved.controllers == ("pid",) and saved.seed == 0
    assert "single seed" in html
    # the table shows the saved ISE of the scenario's own point (delay 1, 2048 counts), bold
    own = saved.cell("pid", 1, 2048)
    assert f'<td class="num own">{own.ISE:.3g} · {own.chattering_index:.3g}' in html
    text = "\n".join(p.extract_text() for p in PdfReader(str(made / "report.pdf")).pages)
    assert "Implementation sweep: where each design breaks" in text


def test_an_ideal_scenario_has_no_sweep(tmp_path):
    from mpcsmc_cli.report.sweep import sweep_section

    assert sweep_section(tmp_path) is None  # no implementation_sweep.json: no section
    assert load_scenario("paper").implementation.ideal_loop()  # the report writes none for it (build.py)


def test_section_shows_a_diverged_point_and_no_specs_as_such(tmp_path):
    """A hand-made record: a diverged run is "diverged" (no marker), a run without [specs] is "n/a"."""
    from mpcsmc_cli.implementation_sweep import SWEEP_FILE, SweepCell
    from mpcsmc_cli.report.sweep import sweep_section

    cells = tuple(SweepCell(controller="smc", delay_samples=d, encoder_counts=e,
                            status="diverged" if d == 3 else "ok", ISE=None if d == 3 else 0.1 * (d + 1),
                            chattering_index=None if d == 3 else 0.01, passed=None)
                  for e in (0, 8) for d in (0, 1, 2, 3))
    sw = ImplementationSweep(scenario="x", T=1.0, Ts=0.01, seed=0, delays=(0, 1, 2, 3), encoders=(0, 8),
                             scenario_delay=1, scenario_encoder=8, controllers=("smc",), specs={}, cells=cells)
    (tmp_path / SWEEP_FILE).write_text(json.dumps(sw.to_json()))
    sec = sweep_section(tmp_path)
    last = [row["cells"][3] for row in sec["rows"]]
    assert all(c["ise"] == "diverged" and c["verdict"] == "n/a" for c in last)
    assert sec["rows"][1]["cells"][1]["own"] and sec["rows"][1]["cells"][1]["ise"] == "0.2"
    assert sec["breaks"] == [] and "no [specs]" in sec["figures"][0]["caption"]
    assert sec["figures"][0]["svg"].startswith("<svg")
