"""Issue 10: trustworthy in ordinary use. One section per class of fault, real subprocesses
where the process boundary matters (exit codes, signals, stderr, files left behind).

Classes: output-folder ownership; one error path (the loader refuses what cannot run,
nothing it accepts gives a traceback); honest results; memory and work budgets; files
and signals. The saved-data checks of `report --from` are in test_saved_data.py.
"""

from __future__ import annotations

import json
import math
import os
import resource
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from test_faults import interrupt_while_running, needs_proc  # noqa: E402

from mpcsmc_cli.results import MARKER_FILE, atomic_folder, read_marker  # noqa: E402
from forked_cli import run_mpcsmc  # noqa: E402

SHORT = ["--set", "simulation.T=0.05"]


def run(args, cwd, timeout=180, **kw):
    return run_mpcsmc(args, cwd=cwd, timeout=timeout, **kw)


def one_error_line(proc, *fragments, code=2):
    assert proc.returncode == code, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr + proc.stdout
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and not ln.startswith("mpcsmc: warning")]
    assert len(lines) == 1 and lines[0].startswith("mpcsmc: error: "), lines
    for f in fragments:
        assert f in lines[0], (f, lines[0])
    return lines[0]


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else b"<dir>")
            for p in sorted(folder.rglob("*"))}


# ---------------------------------------------------------------------------
# 1. Output folders: replaced only when mpcsmc wrote them, of the same kind
# ---------------------------------------------------------------------------

OWN_NAMES = ["metrics.json", "trajectory.csv", "provenance.json", "comparison.json", "report.html", "index.html",
             "scenario.toml", "runs", "figures", "data", "timing.json"]


@pytest.mark.parametrize("command", ["simulate", "compare"])
@pytest.mark.parametrize("own", OWN_NAMES)
def test_a_users_folder_holding_mpcsmc_file_names_is_never_touched(command, own, tmp_path):
    user = tmp_path / "mine"
    user.mkdir()
    if own in ("runs", "figures", "data"):
        (user / own).mkdir()
        (user / own / "x.txt").write_text("inner")
    else:
        (user / own).write_text("{}")
    (user / "model.bin").write_bytes(b"\x00\x01 user data")
    before = snapshot(user)
    extra = ["--seeds", "1", "--no-bound", "--controllers", "pid"] if command == "compare" else ["-c", "pid"]
    proc = run([command, "paper", *extra, *SHORT, "--out", "mine"], tmp_path)
    one_error_line(proc, "mine", "did not write", "--force")
    assert snapshot(user) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine"]


def test_outputs_of_another_kind_are_refused_and_force_replaces(tmp_path):
    assert run(["simulate", "paper", "-c", "pid", *SHORT, "--out", "D"], tmp_path).returncode == 0
    assert read_marker(tmp_path / "D")["kind"] == "simulate"
    before = snapshot(tmp_path / "D")
    cmp_args = ["compare", "paper", "--seeds", "1", "--no-bound", "--controllers", "pid", *SHORT, "--out", "D"]
    one_error_line(run(cmp_args, tmp_path), "mpcsmc simulate", "not of compare")
    assert snapshot(tmp_path / "D") == before
    one_error_line(run(["report", "paper", "--seeds", "1", "--no-pdf", *SHORT, "--out", "D"], tmp_path),
                   "not of report")
    # the same kind replaces; --force replaces another kind
    assert run(["simulate", "paper", "-c", "pid", "--seed", "3", *SHORT, "--out", "D"], tmp_path).returncode == 0
    assert json.loads((tmp_path / "D" / "metrics.json").read_text())["seed"] == 3
    assert run([*cmp_args, "--force"], tmp_path).returncode == 0
    assert read_marker(tmp_path / "D")["kind"] == "compare" and (tmp_path / "D" / "comparison.json").is_file()
    # and the other way round: simulate onto the compare folder
    one_error_line(run(["simulate", "paper", "-c", "pid", *SHORT, "--out", "D"], tmp_path), "mpcsmc compare")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["D"]


ROBUST_SHORT = ["--samples", "2", "--controllers", "pid", "--worst-evals", "0", "--set", "simulation.T=0.05",
                "--set", "uncertainty.K={ rel = 0.1 }"]


def test_robust_out_onto_a_users_folder_is_refused_and_its_own_output_is_replaced(tmp_path):
    user = tmp_path / "mine"
    user.mkdir()
    (user / "robust.json").write_text("{}")
    (user / "notes.txt").write_text("mine")
    before = snapshot(user)
    one_error_line(run(["robust", "paper", *ROBUST_SHORT, "--out", "mine"], tmp_path), "mine", "did not write")
    assert snapshot(user) == before
    assert run(["robust", "paper", *ROBUST_SHORT, "--out", "R"], tmp_path).returncode == 0
    assert read_marker(tmp_path / "R")["kind"] == "robust"
    assert run(["robust", "paper", *ROBUST_SHORT, "--out", "R"], tmp_path).returncode == 0  # its own: replaced
    one_error_line(run(["simulate", "paper", "-c", "pid", *SHORT, "--out", "R"], tmp_path), "mpcsmc robust")


def test_tune_out_never_overwrites_a_users_file(tmp_path):
    mine = tmp_path / "paper.toml"
    mine.write_text("# my hand-written scenario\nname = 'mine'\n")
    args = ["tune", "paper", "-c", "pid", "--budget", "10", *SHORT]
    one_error_line(run([*args, "--out", "paper.toml"], tmp_path), "paper.toml", "not written by mpcsmc tune",
                   "--force")
    assert mine.read_text() == "# my hand-written scenario\nname = 'mine'\n"
    assert run([*args, "--out", "tuned.toml"], tmp_path).returncode == 0
    assert (tmp_path / "tuned.toml").read_text().startswith("# written by mpcsmc tune")
    assert run([*args, "--out", "tuned.toml"], tmp_path).returncode == 0  # an earlier tune output is replaced
    assert run([*args, "--out", "paper.toml", "--force"], tmp_path).returncode == 0
    assert mine.read_text().startswith("# written by mpcsmc tune")


def test_a_user_folder_with_force_is_replaced(tmp_path):
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "notes.txt").write_text("x")
    assert run(["simulate", "paper", "-c", "pid", *SHORT, "--out", "old", "--force"], tmp_path).returncode == 0
    assert not (tmp_path / "old" / "notes.txt").exists() and (tmp_path / "old" / "metrics.json").is_file()


@pytest.mark.parametrize("umask", [0o022, 0o027, 0o002])
def test_output_folders_respect_the_umask(umask, tmp_path):
    proc = run(["simulate", "paper", "-c", "pid", *SHORT, "--out", "a/b/D"], tmp_path,
               preexec_fn=lambda: os.umask(umask))
    assert proc.returncode == 0, proc.stderr
    for folder in (tmp_path / "a", tmp_path / "a" / "b", tmp_path / "a" / "b" / "D"):
        assert stat.S_IMODE(folder.stat().st_mode) == 0o777 & ~umask, folder
    assert stat.S_IMODE((tmp_path / "a/b/D/metrics.json").stat().st_mode) == 0o666 & ~umask


def test_concurrent_writers_of_one_folder_leave_one_complete_output(tmp_path):
    procs = [subprocess.Popen([sys.executable, "-m", "mpcsmc_cli", "simulate", "paper", "-c", "pid", "--seed", str(s),
                               "--set", "simulation.T=20", "--out", "D"], cwd=tmp_path,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True) for s in range(4)]
    errs = [p.communicate(timeout=300)[1] for p in procs]
    assert all(p.returncode == 0 for p in procs), errs
    assert sorted(p.name for p in tmp_path.iterdir()) == ["D"]  # no .D.tmp-* / .D.old-* siblings
    saved = json.loads((tmp_path / "D" / "metrics.json").read_text())
    assert saved["seed"] in range(4)
    rows = (tmp_path / "D" / "trajectory.csv").read_text().splitlines()
    assert len(rows) == 1 + 2000


def test_a_failed_write_removes_the_parent_folders_it_created(tmp_path):
    # RLIMIT_FSIZE makes every write beyond 2 kB fail with EFBIG (Python ignores SIGXFSZ), as a full disk would
    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (2048, 2048))

    (tmp_path / "keep").mkdir()
    proc = run(["simulate", "paper", "-c", "pid", "--set", "simulation.T=1", "--out", "keep/new/deeper/D"], tmp_path,
               preexec_fn=limit)
    assert proc.returncode == 4 and "Traceback" not in proc.stderr, proc.stderr  # the environment (errors.py)
    assert len(proc.stderr.strip().splitlines()) == 1
    assert list((tmp_path / "keep").iterdir()) == []  # neither new/ nor deeper/ nor a temporary


def test_atomic_folder_writes_its_marker_and_kind():
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        with atomic_folder(Path(d) / "x", "robust") as tmp:
            (tmp / "a.txt").write_text("1")
        assert json.loads((Path(d) / "x" / MARKER_FILE).read_text())["kind"] == "robust"


# ---------------------------------------------------------------------------
# Signals: nothing half-written, no temporary sibling, 130 / 129, never swallowed
# ---------------------------------------------------------------------------


def _writing(proc, cwd) -> bool:
    """The temporary sibling exists and trajectory.csv is being written into it."""
    return any(p.name.startswith(".DIR.tmp-") and (p / "trajectory.csv").exists() for p in Path(cwd).iterdir())


@needs_proc
@pytest.mark.parametrize("sig,code", [(signal.SIGINT, 130), (signal.SIGTERM, 130), (signal.SIGHUP, 129)],
                         ids=["SIGINT", "SIGTERM", "SIGHUP"])
def test_a_signal_while_simulate_writes_its_files_leaves_nothing(sig, code, tmp_path):
    # pid, 10^6 samples: writing trajectory.csv (~250 MB of text) takes seconds
    rc, err = interrupt_while_running(["simulate", "paper", "-c", "pid", "--set", "simulation.T=10000", "--out", "DIR"],
                                      tmp_path, ready=_writing, settle_s=0.1, signals=(sig,), timeout=240)
    assert rc == code, (rc, err)
    assert "Traceback" not in err and "interrupted" in err, err
    assert list(tmp_path.iterdir()) == []


@needs_proc
def test_a_signal_replacing_an_earlier_output_keeps_it(tmp_path):
    assert run(["simulate", "paper", "-c", "pid", *SHORT, "--out", "DIR"], tmp_path).returncode == 0
    before = snapshot(tmp_path / "DIR")
    rc, err = interrupt_while_running(["simulate", "paper", "-c", "pid", "--set", "simulation.T=10000", "--out", "DIR"],
                                      tmp_path, ready=_writing, settle_s=0.1, signals=(signal.SIGHUP,), timeout=240)
    assert rc == 129, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["DIR"] and snapshot(tmp_path / "DIR") == before


def test_a_swallowed_interrupt_still_ends_the_command():
    """A KeyboardInterrupt that a library swallowed ('Exception ignored in ...') is not lost: the
    folder writer refuses to put the output in place."""
    import tempfile

    from mpcsmc_cli.exec.signals import HANDLED, interrupts

    hook = sys.unraisablehook
    interrupts.install()
    try:
        with tempfile.TemporaryDirectory() as d:
            try:
                signal.raise_signal(signal.SIGTERM)
            except KeyboardInterrupt:
                pass  # swallowed, as a finaliser would
            with pytest.raises(KeyboardInterrupt):
                with atomic_folder(Path(d) / "out", "simulate") as tmp:
                    (tmp / "a").write_text("x")
            assert list(Path(d).iterdir()) == []
            assert interrupts.exit_code() == 130
    finally:
        sys.unraisablehook = hook
        interrupts.reset()
        for name in HANDLED:
            signal.signal(getattr(signal, name), signal.default_int_handler if name == "SIGINT" else signal.SIG_DFL)


# ---------------------------------------------------------------------------
# 2. One error path: the loader refuses what cannot run, with one line
# ---------------------------------------------------------------------------

BIG_INT = "1" * 400
REFUSED = {
    "seed-400-digits": (["simulate", "--set", f"disturbance.seed={BIG_INT}"], "disturbance.seed", "too large"),
    "float-400-digits": (["simulate", "--set", f"plant.J=1{'0' * 400}"], "plant.J", "range of a float"),
    "cli-seed-400-digits": (["simulate", "--seed", BIG_INT], "--seed", "2^63"),
    "seeds-1e23": (["compare", "--seeds", "100000000000000000000000"], "--seeds", "at most"),
    "seeds-float-1e23": (["compare", "--seeds", "1e23"], "--seeds"),
    "seed-list-huge": (["compare", "--seed-list", f"1,{BIG_INT}"], "--seed-list", "2^63"),
    "nested-5000": (["simulate", "--set", "plant.J=" + "[" * 5000 + "]" * 5000], "plant.J", "nested too deeply"),
    "nested-50": (["analyze", "--set", "mpc.Q=" + "[" * 50 + "]" * 50], "mpc.Q", "list of numbers"),
    "frequency-1e308": (["analyze", "--set", "reference.frequencies=[1e308,1.2]"], "reference.frequencies", "overflow"),
    "K-1e300": (["simulate", "--set", "plant.K=1e300"], "plant", "per sample"),
    "K-1e300-analyze": (["analyze", "--set", "plant.K=1e300"], "plant", "per sample"),
    "rk4-1e9-substeps": (["simulate", "--set", "simulation.integrator=rk4", "--set", "simulation.substeps=1000000000"],
                         "simulation.substeps", "work budget"),
    "T-1e5": (["simulate", "--set", "simulation.T=1e5"], "simulation.T", "GiB"),
    "Np-Nc-memory": (["simulate", "--set", "mpc.Np=10000", "--set", "mpc.Nc=10000"], "mpc.Nc", "GiB"),
    "dev-zero-scenario": (["simulate", "/dev/zero"], "/dev/zero", "larger than"),
    "dev-zero-reference": (["simulate", "--set", "reference.kind=csv", "--set", "reference.file=/dev/zero"],
                           "reference.file", "larger than"),
    "compare-kept-memory": (["compare", "--seeds", "10000", "--set", "simulation.T=100", "--out", "big"], "--seeds",
                            "GiB"),
    "out-unwritable": (["compare", "--seeds", "1000", "--out", "/proc/mpcsmc-out"], "/proc/mpcsmc-out",
                       "cannot create"),
}


@pytest.mark.parametrize("case", sorted(REFUSED))
def test_the_loader_refuses_what_cannot_run_in_one_line(case, tmp_path):
    args, *fragments = REFUSED[case]
    t0 = time.monotonic()
    one_error_line(run(args, tmp_path, timeout=60), *fragments)
    assert time.monotonic() - t0 < 30  # refused before any work (1000 seeds, /dev/zero)
    assert list(tmp_path.iterdir()) == []


RUNS = {
    # type-valid values that used to end in a traceback: they now run (with warnings where due)
    "analyze-Ts-0.05": ["analyze", "--no-bound", "--set", "simulation.Ts=0.05"],
    "analyze-Ts-0.1": ["analyze", "--set", "simulation.Ts=0.1", "--set", "simulation.T=2"],
    "analyze-L-1e-4": ["analyze", "--set", "plant.L=1e-4", "--set", "simulation.T=0.5"],
    "analyze-J-1e-5": ["analyze", "--set", "plant.J=1e-5", "--set", "simulation.T=0.5"],
    "analyze-lambda3-0": ["analyze", "--no-bound", "--set", "smc.lambda=[5,3,0]"],
    "simulate-lambda3-0": ["simulate", "--set", "smc.lambda=[5,3,0]", "--set", "simulation.T=0.5"],
    "compare-J-1e-5": ["compare", "--seeds", "2", "--no-bound", "--set", "plant.J=1e-5", "--set", "simulation.T=0.2"],
}


@pytest.mark.parametrize("case", sorted(RUNS))
def test_type_valid_values_run_without_a_traceback(case, tmp_path):
    proc = run(RUNS[case], tmp_path, timeout=300)
    # 3: the run diverged (documented); 1: analyze's gate, a check failed (issue 15)
    assert proc.returncode in ((0, 1) if RUNS[case][0] == "analyze" else (0, 3)), proc.stderr
    assert "Traceback" not in proc.stderr + proc.stdout and "internal error" not in proc.stderr
    assert "H is not positive definite" not in proc.stdout  # R > 0: H >= R I by construction


def test_euler_instability_is_warned_about(tmp_path):
    proc = run(["simulate", "-c", "pid", "--set", "plant.L=1e-4", "--set", "simulation.T=0.2"], tmp_path)
    assert "2 L/R" in proc.stderr and "forward Euler is unstable" in proc.stderr


@pytest.mark.parametrize("name", ["[/]", "[bold]x[/bold] [/red]", "[link=x]y"])
@pytest.mark.parametrize("command", [["simulate", "-c", "pid"], ["compare", "--seeds", "1", "--no-bound"],
                                     ["analyze", "--no-bound", "--no-sim", "--fail-on", "never"]])
def test_rich_markup_in_a_scenario_name_is_shown_literally(name, command, tmp_path):
    (tmp_path / "s.toml").write_text(f'name = {json.dumps(name)}\n[simulation]\nT = 0.05\n')
    proc = run([command[0], "s.toml", *command[1:]], tmp_path)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    assert name in proc.stdout


def test_a_folder_named_like_a_bundled_scenario_does_not_hide_it(tmp_path):
    (tmp_path / "paper").mkdir()
    (tmp_path / "paper" / "notes.txt").write_text("a user's folder")
    proc = run(["simulate", "paper", "-c", "pid", *SHORT, "--json"], tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["scenario"] == "paper"
    # a file of that name is a scenario file, and wins
    (tmp_path / "authority").write_text('name = "mine"\n[simulation]\nT = 0.05\n')
    proc = run(["simulate", "authority", "-c", "pid", "--json"], tmp_path)
    assert json.loads(proc.stdout)["scenario"] == "mine"


def test_a_reference_csv_with_a_bom_and_no_header_keeps_its_first_row(tmp_path):
    from mpcsmc_cli.reference import load_reference_csv

    (tmp_path / "r.csv").write_bytes(b"\xef\xbb\xbf0,1.5\n1,2\n2,3\n")
    t, r = load_reference_csv(tmp_path / "r.csv", "test")
    assert t.tolist() == [0.0, 1.0, 2.0] and r.tolist() == [1.5, 2.0, 3.0]
    (tmp_path / "h.csv").write_bytes(b"\xef\xbb\xbft,r\n0,1.5\n1,2\n")
    t, r = load_reference_csv(tmp_path / "h.csv", "test")
    assert r.tolist() == [1.5, 2.0]


# ---------------------------------------------------------------------------
# 3. Honest results
# ---------------------------------------------------------------------------


def test_a_diverged_run_is_marked_everywhere(tmp_path):
    args = ["--set", "simulation.divergence_bound=1", "--set", "simulation.T=2"]
    proc = run(["simulate", "-c", "pid", *args, "--json"], tmp_path)
    assert proc.returncode == 3
    payload = json.loads(proc.stdout)
    assert payload["status"] == "diverged"
    assert all(v is None for k, v in payload["metrics"].items() if k != "mpc_fallbacks")
    proc = run(["compare", "--seeds", "2", "--no-bound", "--controllers", "pid", *args], tmp_path)
    assert proc.returncode == 0 and "diverged 2/2" in proc.stdout, proc.stdout
    proc = run(["compare", "--seeds", "2", "--no-bound", "--controllers", "pid", *args, "--json"], tmp_path)
    rows = {r["controller"]: r for r in json.loads(proc.stdout)["rows"]}
    assert rows["pid"]["status"] == "diverged" and rows["pid"]["metrics"]["ISE"]["mean"] is None


def test_an_arithmetic_overflow_is_not_ok(tmp_path):
    # every sample is finite, but e^2 summed overflows: step of 1e200 rad
    proc = run(["simulate", "-c", "open-loop", "--set", "reference.kind=step", "--set", "reference.step_value=1e200",
                "--set", "simulation.T=0.1", "--json"], tmp_path)
    assert proc.returncode == 3, proc.stderr
    payload = json.loads(proc.stdout)
    assert payload["status"] == "overflow" and payload["metrics"]["ISE"] is None


def test_saturation_time_does_not_depend_on_the_solver():
    from mpcsmc_cli.scenario import load_scenario
    from mpcsmc_cli.simulation import simulate

    runs = [simulate(load_scenario("paper", ["simulation.T=1.5", f"mpc.solver={s}"]), "mpc") for s in ("fast", "cvxpy")]
    # the two solvers' ISE agree to 1e-9 (the same QP); so must the time at the bound
    assert runs[0].metrics["ISE"] == pytest.approx(runs[1].metrics["ISE"], rel=1e-9)
    assert runs[0].metrics["time_in_saturation"] > 0
    assert runs[0].metrics["time_in_saturation"] == runs[1].metrics["time_in_saturation"]


def test_cvxpy_with_a_large_weight_solves_and_failures_are_reported(tmp_path):
    proc = run(["simulate", "-c", "mpc", "--set", "mpc.solver=cvxpy", "--set", "mpc.Q=[1e8,0,0]",
                "--set", "simulation.T=0.2", "--json"], tmp_path)
    payload = json.loads(proc.stdout)
    assert payload["metrics"]["mpc_fallbacks"] == 0 and payload["solver_failures"] == {}
    proc = run(["simulate", "-c", "hybrid", "--set", "mpc.fail_every=4", "--set", "simulation.T=0.2", "--json"],
               tmp_path)
    payload = json.loads(proc.stdout)
    assert payload["solver_failures"] == {"injected": 5} and payload["metrics"]["mpc_fallbacks"] == 5
    assert "5 of 20 MPC solves failed (injected x 5)" in proc.stderr


def test_the_saved_scenario_reruns_the_saved_run(tmp_path):
    assert run(["simulate", "-c", "hybrid", "--seed", "7", "--set", "simulation.T=0.3", "--out", "D"],
               tmp_path).returncode == 0
    assert "seed = 7" in (tmp_path / "D" / "scenario.toml").read_text()
    again = run(["simulate", "D/scenario.toml", "-c", "hybrid", "--json"], tmp_path)
    saved = json.loads((tmp_path / "D" / "metrics.json").read_text())
    assert json.loads(again.stdout)["metrics"] == saved["metrics"] and json.loads(again.stdout)["seed"] == 7


def test_compare_without_out_keeps_metrics_only():
    from mpcsmc_cli.comparison import run_comparison
    from mpcsmc_cli.scenario import load_scenario

    payload = run_comparison(load_scenario("paper", ["simulation.T=0.1"]), ["pid"], "pid", 2, jobs=1,
                             with_bound=False, keep_trajectories=False)
    assert all(len(r.trajectory["t"]) == 0 and math.isfinite(r.metrics["ISE"]) for r in payload.runs["pid"])


def test_an_interrupt_inside_a_finaliser_is_remembered_not_printed():
    # the 'report' case of issue 10: "Exception ignored in ... KeyboardInterrupt" on stderr, exit 0
    code = (
        "import gc, os, signal\n"
        "from mpcsmc_cli.exec.signals import interrupts\n"
        "interrupts.install()\n"
        "class X:\n"
        "    def __del__(self):\n"
        "        os.kill(os.getpid(), signal.SIGTERM)\n"
        "        for _ in range(10000): pass\n"
        "x = X(); del x; gc.collect()\n"
        "print(interrupts.pending() == signal.SIGTERM)\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.stdout.strip() == "True" and proc.stderr == "", proc.stderr
