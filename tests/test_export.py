"""`mpcsmc export` / `mpcsmc verify`: the controller as C99, compiled by the system compiler, run through
ctypes in mpcsmc's own closed loop against the Python controller.

Sources of the numbers: the issue (double: max |du| <= 1e-9 V, every metric within rel 1e-9; no allocation
or I/O symbol; the iteration bound's fallback matching the Python controller given the same bound); the
PID law written out by hand (paper-notes item 7) for the first two samples of the compiled PID; callgrind's
counts compared between two runs. Real parts only: cc, nm, valgrind, subprocess runs of the CLI.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from mpcsmc_cli.export import ExportSpec, export_folder, verify_folder
from mpcsmc_cli.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
CC = os.environ.get("CC", "cc").split()[0] if os.environ.get("CC", "").strip() else "cc"
pytestmark = pytest.mark.skipif(shutil.which(CC) is None, reason="no C compiler (CI installs one)")

CONTROLLERS = ("pid", "smc", "dsmc", "mpc", "hybrid")
SCENARIOS = ("paper", "authority")
T = 0.3  # 30 samples: every law through its transient (the MPC's box constraints active on both scenarios)
FORBIDDEN = ("malloc", "calloc", "realloc", "free", "printf", "fopen")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """Every exportable controller on paper and authority, double precision, verified (cost not measured)."""
    base = tmp_path_factory.mktemp("export")
    out = {}
    for s in SCENARIOS:
        sc = load_scenario(s, [f"simulation.T={T}"])
        for c in CONTROLLERS:
            folder = base / f"{s}-{c}"
            out[s, c] = folder, export_folder(sc, ExportSpec(c), folder, verify=True, measure_cost=False)
    return out


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_double_reproduces_the_python_controller(exported, scenario, controller):
    folder, v = exported[scenario, controller]
    assert v.steps == round(T / 0.01)
    assert v.max_abs_du is not None and v.max_abs_du <= 1e-9
    assert v.max_rel_metric_diff is not None and v.max_rel_metric_diff <= 1e-9
    assert v.within_tolerance is True
    assert set(v.metrics.python) == set(v.metrics.c)
    assert v.u_within_u_max
    assert v.forbidden_symbols == ()
    assert v.state_bytes > 0 and v.text_bytes > 0 and v.stack_bytes is not None
    saved = json.loads((folder / "verification.json").read_text())
    assert saved["max_abs_du"] == v.max_abs_du and saved["controller"] == controller
    for name in ("mpcsmc_controller.h", "mpcsmc_controller.c", "README.md", "scenario.toml", "export.json",
                 ".mpcsmc.json"):
        assert (folder / name).is_file()


@pytest.mark.parametrize("folder_key", [("authority", "hybrid"), ("paper", "dsmc")])
def test_strict_compile_and_no_allocation_or_io_symbol(exported, tmp_path, folder_key):
    """Compiled here, independently of mpcsmc's own build: -Werror -pedantic, then nm -u."""
    folder, _ = exported[folder_key]
    obj = tmp_path / "c.o"
    proc = subprocess.run([CC, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-c", "-o", str(obj),
                           str(folder / "mpcsmc_controller.c")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == ""
    if shutil.which("nm") is None:
        pytest.skip("no nm")
    undefined = subprocess.run(["nm", "-u", str(obj)], capture_output=True, text=True, check=True).stdout.split()
    names = {w.split("@")[0] for w in undefined if w != "U"}
    assert not names & set(FORBIDDEN)
    # only <math.h> (GCC on glibc merges sin and cos of one argument into glibc's sincos)
    assert names <= {"tanh", "sqrt", "sin", "cos", "sincos", "fabs"}, names
    assert "#include <math.h>" in (folder / "mpcsmc_controller.c").read_text()
    assert "#include <std" not in (folder / "mpcsmc_controller.c").read_text()


FEATURES = [  # (scenario, controller, --set): each reading the laws implement, beyond the defaults
    ("authority", "hybrid", ['mpc.observer="on"']),
    ("authority", "mpc", ['mpc.observer="on"', 'observer.kind="constant"', "mpc.fail_every=7"]),
    ("authority", "hybrid", ['mpc.linearization="constant"', 'mpc.tracking="output"', 'smc.adaptation="sigma"']),
    ("authority", "smc", ['smc.surface="paper-literal"']),
    ("authority", "pid", ['pid.anti_windup="clamp"', "pid.derivative_filter=0.02"]),
    ("authority", "dsmc", ['dsmc.reaching="gao"', 'dsmc.observer="off"']),
    ("ctms-speed", "hybrid", []),
    ("ctms-speed", "dsmc", []),
]


def test_every_reading_compiles_strictly_in_both_precisions(tmp_path):
    """The templates' branches (observer, fault injection, constant model, output tracking, sigma law, literal
    surface, anti-windup, filter, Gao's law without observer, speed mode) under -Werror -pedantic."""
    from mpcsmc_cli.export.render import render_sources

    procs = []
    for n, (s, c, sets) in enumerate(FEATURES):
        sc = load_scenario(s, sets)
        for precision in ("double", "float"):
            d = tmp_path / f"{n}-{precision}"
            d.mkdir()
            for name, text in render_sources(sc, ExportSpec(c, precision)).items():
                (d / name).write_text(text)
            # float: no double arithmetic either (a single-precision FPU target): -Wdouble-promotion
            extra = ["-Wdouble-promotion", "-Wfloat-conversion"] if precision == "float" else []
            procs.append((d, subprocess.Popen([CC, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic",
                                               *extra, "-c", "-o", str(d / "c.o"), str(d / "mpcsmc_controller.c")],
                                              stderr=subprocess.PIPE, text=True)))
    for d, proc in procs:
        _, err = proc.communicate()
        assert proc.returncode == 0 and not err, (d.name, err)


@pytest.mark.parametrize("case", [FEATURES[1], FEATURES[2], FEATURES[5], FEATURES[6]], ids=str)
def test_readings_reproduce_the_python_controller(tmp_path, case):
    s, c, sets = case
    v = export_folder(load_scenario(s, ["simulation.T=0.3", *sets]), ExportSpec(c), tmp_path / "x", verify=True,
                      measure_cost=False)
    assert v.max_abs_du <= 1e-9 and v.max_rel_metric_diff <= 1e-9
    assert v.fallbacks.c == v.fallbacks.python


@pytest.mark.parametrize("case", [("authority", c) for c in CONTROLLERS] + [("paper", "hybrid")], ids=str)
def test_float_runs_and_is_reported(tmp_path, case):
    s, c = case
    sc = load_scenario(s, ["simulation.T=0.2"])
    v = export_folder(sc, ExportSpec(c, "float"), tmp_path / c, verify=True, measure_cost=False)
    assert v.precision == "float" and v.within_tolerance is None  # the 1e-9 match is a double claim
    assert v.steps == 20 and v.max_abs_du is not None and math.isfinite(v.max_abs_du)
    assert v.ise_change is not None and abs(v.ise_change) < 1e-2
    assert v.u_within_u_max
    assert v.forbidden_symbols == ()
    if (s, c) in (("authority", "smc"), ("authority", "hybrid")):
        # single precision is visibly not double there (so the C, not a copy of the Python law, ran), yet close
        assert 1e-9 < v.max_abs_du < 0.5
    assert "typedef float mpcsmc_real;" in (tmp_path / c / "mpcsmc_controller.h").read_text()
    assert "tanhf" in (tmp_path / c / "mpcsmc_controller.c").read_text()


def test_iteration_bound_reached_falls_back_like_python(tmp_path):
    """A bound of one primal-dual and one primal iteration: some samples fail, the C and the Python
    controller (given the same bound and fallback) fail on the same samples and apply the same voltages."""
    sc = load_scenario("authority", ["simulation.T=3"])
    tiny = export_folder(sc, ExportSpec("mpc", "double", 1, 1), tmp_path / "tiny", verify=True, measure_cost=False)
    assert tiny.fallbacks.c >= 1
    assert tiny.fallbacks.c == tiny.fallbacks.python == tiny.fallbacks.c_counter
    assert tiny.max_abs_du <= 1e-9 and tiny.max_rel_metric_diff <= 1e-9
    assert "bounds (1, 1)" in tiny.python_reference
    assert 1 <= tiny.qp_iterations_max <= 2  # never beyond the bound: 1 primal-dual + 1 primal iteration
    readme = (tmp_path / "tiny" / "README.md").read_text()
    assert "at most **1** iterations" in readme and "When the bound is reached" in readme
    # the product's bounds on the same run: no failed solve (so the tiny bound is what made them)
    full = export_folder(sc, ExportSpec("mpc"), tmp_path / "full", verify=True, measure_cost=False)
    assert full.fallbacks.c == 0 == full.fallbacks.python


def test_compiled_pid_first_samples_by_hand(exported, tmp_path):
    """u_0 = Kp e0 + Ki e0 Ts (no derivative kick, e_{-1} = e_0); u_1 = Kp e1 + Ki (e0 + e1) Ts + Kd (e1 - e0)/Ts."""
    from mpcsmc_cli.export import compile as cbuild
    from mpcsmc_cli.export.load import CompiledController

    folder, _ = exported["paper", "pid"]
    lib = cbuild.shared_library(folder, tmp_path, cbuild.compiler())
    ctrl = CompiledController(lib, "pid", "double", 0)
    r = np.full(4, 0.1)
    ctrl.reset(None, SimpleNamespace(r=r, rd=np.zeros(4), rdd=np.zeros(4)))
    kp, ki, kd, Ts = 50.0, 20.0, 5.0, 0.01  # the paper's gains
    assert ctrl.step(0, 0.0, (0.0, 0.0, 0.0)).u == pytest.approx(kp * 0.1 + ki * 0.1 * Ts, rel=1e-15)
    e0, e1 = 0.1, 0.05
    expected = kp * e1 + ki * (e0 + e1) * Ts + kd * (e1 - e0) / Ts
    assert ctrl.step(1, Ts, (0.05, 0.0, 0.0)).u == pytest.approx(expected, rel=1e-14)


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="no valgrind")
def test_instruction_counts_identical_on_two_runs(exported, tmp_path):
    """callgrind twice on the same replay of a closed-loop run's inputs: the same count at every sample."""
    from mpcsmc_cli.export import compile as cbuild
    from mpcsmc_cli.export.load import CompiledController
    from mpcsmc_cli.simulation import simulate

    folder, _ = exported["authority", "hybrid"]
    cc = cbuild.compiler()
    ctrl = CompiledController(cbuild.shared_library(folder, tmp_path, cc), "hybrid", "double", 20)
    simulate(load_scenario(str(folder / "scenario.toml"), ["simulation.T=0.1"]), ctrl)
    inputs = ctrl.inputs()
    a = cbuild.instructions_per_step(folder, tmp_path, cc, inputs, 20, "double")
    b = cbuild.instructions_per_step(folder, tmp_path, cc, inputs, 20, "double")
    assert a is not None and a["steps"] == 10
    assert a == b
    assert 0 < a["median"] <= a["max"]


def _cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", "mpcsmc_cli", *args], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT), **(env or {})}, cwd=ROOT)


def test_cli_export_verify_json_and_verify_command(tmp_path):
    out = tmp_path / "smc"
    proc = _cli("export", "authority", "-c", "smc", "--out", str(out), "--verify", "--json", "--set",
                "simulation.T=0.3")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    for key in ("controller", "precision", "max_abs_du", "metrics", "max_rel_metric_diff", "instructions_per_step",
                "text_bytes", "data_bytes", "bss_bytes", "stack_bytes", "compiler", "fits_Ts"):
        assert key in data
    assert set(data["metrics"]) == {"python", "c"}
    assert data["max_abs_du"] <= 1e-9
    assert json.loads((out / "verification.json").read_text())["max_abs_du"] == data["max_abs_du"]
    again = _cli("verify", str(out), "--json")
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["max_abs_du"] == data["max_abs_du"]


def test_cli_refusals_are_one_line_exit_2(tmp_path):
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep")
    cases = [  # (the first two as real processes; the others in-process, the same command code)
        (("export", "-c", "pid", "--out", str(foreign)), None),
        (("export", "-c", "pid", "--out", str(tmp_path / "c"), "--verify"), {"CC": str(tmp_path / "no-such-cc")}),
        (("export", "-c", "nmpc", "--out", str(tmp_path / "a")), None),
        (("export", "-c", "mpc", "--set", 'mpc.solver="cvxpy"', "--out", str(tmp_path / "b")), None),
        (("verify", str(foreign)), None),
    ]
    from typer.testing import CliRunner

    from mpcsmc_cli.cli import app

    for n, (args, env) in enumerate(cases):
        if n < 2:
            proc = _cli(*args, env=env)
            code, err = proc.returncode, proc.stderr
        else:
            res = CliRunner().invoke(app, list(args))
            code, err = res.exit_code, res.stderr if hasattr(res, "stderr") else res.output
        assert code == 2, (args, err)
        assert len(err.strip().splitlines()) == 1 and err.startswith("mpcsmc: error:"), err
    assert (foreign / "notes.txt").read_text() == "keep" and sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]
    assert not any((tmp_path / n).exists() for n in "abc")


def test_report_implementation_section(exported, tmp_path):
    """report --from a saved run --export a verified folder: the section shows the verification's figures."""
    from mpcsmc_cli.errors import InputError
    from mpcsmc_cli.report.build import report_from_folder
    from mpcsmc_cli.report.implementation import check_exports
    from mpcsmc_cli.results import save_result
    from mpcsmc_cli.simulation import simulate

    folder, v = exported["authority", "hybrid"]
    run = tmp_path / "run"
    save_result(simulate(load_scenario("authority", ["simulation.T=0.3"]), "hybrid"), run)
    rendered = report_from_folder(run, tmp_path / "report", pdf=False, exports=[folder])
    html = rendered.html.read_text()
    section = html[html.index('id="implementation"'):]
    section = section[: section.index("</section>")]
    assert f"{v.max_abs_du:.2e} V" in section and "within 1e-9" in section
    assert (tmp_path / "report" / "data" / "exports" / "1-hybrid-double" / "mpcsmc_controller.c").is_file()
    unverified = tmp_path / "unverified"
    export_folder(load_scenario("authority"), ExportSpec("pid"), unverified)
    with pytest.raises(InputError, match="no verification.json"):
        check_exports([unverified])
    with pytest.raises(InputError, match="not an mpcsmc export folder"):
        check_exports([run])


def test_fits_sample_period_from_counted_instructions():
    """t = instructions / (IPC x f): 1e5 at 100 MHz and IPC 1 is 1 ms; at 5 MHz 20 ms; IPC 2 halves it."""
    from mpcsmc_cli.export.verify import fits_sample_period

    assert fits_sample_period(100_000, 100.0, 1.0, 0.01) == (pytest.approx(1e-3), True)
    assert fits_sample_period(100_000, 5.0, 1.0, 0.01) == (pytest.approx(2e-2), False)
    assert fits_sample_period(100_000, 5.0, 2.0, 0.01) == (pytest.approx(1e-2), True)
