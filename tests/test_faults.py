"""Faults (issue 7): injected MPC failures, diverging states, Ctrl-C.

* ``mpc.fail_every = n`` declares every n-th MPC solve failed. The run must
  complete; the failed sample applies the previous plan shifted by one sample
  (its move 1) or, with no plan left, the SMC law alone; every fallback is
  counted in ``mpc_fallbacks``. The expected count and the expected fallback
  moves are derived here independently (the plan from ``tests/independent.py``,
  a bounded least-squares solve written without mpcsmc).
* A state that leaves ``simulation.divergence_bound`` (or becomes NaN/inf)
  stops the run with status "diverged": the samples computed so far are kept
  (identical to the first samples of an unbounded run), the metrics are
  finite, ``simulate`` exits 0 with one warning line (a diverged closed loop
  is a result to show, not bad input).
* SIGINT during a long ``simulate --out DIR`` (and ``compare --out`` /
  ``report`` when those commands exist) leaves neither DIR nor a temporary
  sibling.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import independent as ind  # noqa: E402
from forked_cli import run_mpcsmc  # noqa: E402

from mpcsmc_cli.results import atomic_folder, load_result, save_result  # noqa: E402
from mpcsmc_cli.scenario import load_scenario  # noqa: E402
from mpcsmc_cli.simulation import simulate  # noqa: E402

U_MAX = 24.0  # paper §2.2
QP_TOL = 1e-7 * U_MAX  # two exact QP solvers; see tests/test_mpc.py


def expected_failed_samples(N: int, n: int) -> list[int]:
    """Solve j (1-based, one per sample) is declared failed when j % n == 0: samples j - 1."""
    return [j - 1 for j in range(1, N + 1) if n > 0 and j % n == 0]


def state_at(traj, k):
    return np.array([traj["theta"][k], traj["omega"][k], traj["current"][k]])


# ---------------------------------------------------------------------------
# Injected MPC failures
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("controller,n", [("mpc", 4), ("hybrid", 3)])
def test_injected_failures_complete_count_and_apply_the_shifted_plan(controller, n):
    T, Ts = 0.5, 0.01
    sc = load_scenario("paper", [f"mpc.fail_every={n}", f"simulation.T={T}"])
    res = simulate(sc, controller)
    N = round(T / Ts)
    assert res.status == "ok" and len(res.trajectory["t"]) == N  # the run completes
    failed = expected_failed_samples(N, n)
    assert np.flatnonzero(res.trajectory["fallback"]).tolist() == failed
    assert res.metrics["mpc_fallbacks"] == len(failed) == N // n

    traj = res.trajectory
    P = ind.params()  # the paper's numbers; default reading mpc.tracking = "state"
    for k in failed:
        # the previous sample solved normally (n >= 2): its plan U, shifted by one sample, is applied
        assert not traj["fallback"][k - 1]
        U_prev = ind.mpc_solve(state_at(traj, k - 1), traj["t"][k - 1], P, "state")
        assert traj["u_mpc"][k - 1] == pytest.approx(U_prev[0], abs=QP_TOL)
        assert traj["u_mpc"][k] == pytest.approx(U_prev[1], abs=QP_TOL)
        if controller == "mpc":
            expected_u = U_prev[1]
        else:  # u = sat(alpha u_MPC + (1 - alpha) u_SMC), alpha = 0.7 (paper §3.3)
            expected_u = float(np.clip(0.7 * U_prev[1] + 0.3 * traj["u_smc"][k], -U_MAX, U_MAX))
        assert traj["u"][k] == pytest.approx(expected_u, abs=QP_TOL)
        # and the shifted move is not simply what a fresh solve at x_k would give
        U_here = ind.mpc_solve(state_at(traj, k), traj["t"][k], P, "state")
        assert abs(U_here[0] - U_prev[1]) > 10 * QP_TOL or abs(U_here[0]) >= U_MAX - 1e-9


@pytest.mark.parametrize("controller", ["mpc", "hybrid"])
def test_every_solve_failed_falls_back_to_smc_alone(controller):
    """fail_every = 1: no plan ever exists, so both apply sat(u_SMC): the ``smc`` run exactly."""
    sc = load_scenario("paper", ["mpc.fail_every=1", "simulation.T=0.3"])
    res = simulate(sc, controller)
    ref = simulate(sc, "smc")
    N = 30
    assert res.status == "ok" and res.metrics["mpc_fallbacks"] == N
    assert np.all(res.trajectory["fallback"])
    np.testing.assert_array_equal(res.trajectory["u"], ref.trajectory["u"])
    np.testing.assert_array_equal(res.trajectory["theta"], ref.trajectory["theta"])
    np.testing.assert_array_equal(res.trajectory["k"], ref.trajectory["k"])


def test_no_injection_no_fallbacks():
    sc = load_scenario("paper", ["simulation.T=0.3"])
    assert simulate(sc, "hybrid").metrics["mpc_fallbacks"] == 0


def test_fallback_count_reaches_the_cli_and_the_saved_run(tmp_path):
    n, T = 5, 0.5
    proc = subprocess.run(
        [sys.executable, "-m", "mpcsmc_cli", "simulate", "paper", "-c", "hybrid", "--json",
         "--set", f"mpc.fail_every={n}", "--set", f"simulation.T={T}", "--out", str(tmp_path / "run")],
        capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    payload = json.loads(proc.stdout)
    assert payload["metrics"]["mpc_fallbacks"] == len(expected_failed_samples(50, n)) == 10
    saved = load_result(tmp_path / "run")
    assert saved.metrics["mpc_fallbacks"] == 10
    assert int(np.count_nonzero(saved.trajectory["u_mpc"] == saved.trajectory["u_mpc"])) == 50


# ---------------------------------------------------------------------------
# Divergence
# ---------------------------------------------------------------------------


def _check_metrics_of_kept_rows(res, Ts):
    """Issue 10: a run that stopped early has no meaningful metric; sums over the few kept
    samples (a small ISE) would read as a good result. Only the fallback count stays."""
    for name, value in res.metrics.items():
        if name == "mpc_fallbacks":
            assert math.isfinite(value) and value >= 0
        else:
            assert math.isnan(value), (name, value)


@pytest.mark.parametrize("controller", ["pid", "hybrid", "smc", "open-loop"])
def test_leaving_the_bound_stops_and_keeps_what_was_computed(controller):
    bound, T, Ts = 1.0, 2.0, 0.01
    sc = load_scenario("paper", [f"simulation.divergence_bound={bound}", f"simulation.T={T}"])
    res = simulate(sc, controller)
    full = simulate(load_scenario("paper", [f"simulation.T={T}"]), controller)
    n = len(res.trajectory["t"])
    assert res.status == "diverged" and 0 < n < round(T / Ts)
    assert f"bound {bound:g}" in res.message and f"{n} of {round(T / Ts)} samples kept" in res.message
    # the kept rows are exactly the first n rows of the run without a bound
    for col in ("t", "theta", "omega", "current", "u", "e"):
        np.testing.assert_array_equal(res.trajectory[col], full.trajectory[col][:n])
    # every kept state is inside the bound; the next one (from full) is not
    X = np.column_stack([res.trajectory[c] for c in ("theta", "omega", "current")])
    assert np.all(np.abs(X) <= bound)
    nxt = [full.trajectory[c][n] for c in ("theta", "omega", "current")]
    assert max(abs(v) for v in nxt) > bound
    _check_metrics_of_kept_rows(res, Ts)
    if controller in ("hybrid", "smc"):  # the adaptive gain was recorded on the kept rows
        k = res.trajectory["k"]
        assert np.all(np.isfinite(k)) and k[-1] >= 15.0


@pytest.mark.parametrize("controller", ["pid", "smc", "hybrid", "mpc"])
def test_overflowing_state_is_flagged_not_propagated(controller):
    """A state near the float limit: the plant update overflows to inf (pid) or the controller's
    arithmetic to NaN (SMC surface, QP data); the run stops before a non-finite u is applied."""
    sc = load_scenario("paper", ["simulation.x0=[0, 1.7e308, 0]", "simulation.divergence_bound=1.79e308",
                                 "simulation.T=0.1"])
    with np.errstate(all="ignore"):
        res = simulate(sc, controller)
    assert res.status == "diverged"
    assert "NaN/inf" in res.message or "returned u = nan" in res.message
    u = res.trajectory["u"]
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= U_MAX)
    _check_metrics_of_kept_rows(res, 0.01)


def test_divergence_from_the_cli_exits_3_with_one_warning_and_saves_flagged_rows(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "mpcsmc_cli", "simulate", "paper", "-c", "pid",
         "--set", "simulation.divergence_bound=1", "--set", "simulation.T=2", "--out", "run"],
        cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 3, proc.stderr  # issue 10: a diverged run is not a success
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mpcsmc: warning: diverged: state left the bound 1"), lines
    assert "DIVERGED" in proc.stdout
    assert "Traceback" not in proc.stderr + proc.stdout
    saved = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert saved["status"] == "diverged" and "samples kept" in saved["message"]
    rows = (tmp_path / "run" / "trajectory.csv").read_text().strip().splitlines()
    n_kept = int(saved["message"].split(" of ")[0].rsplit(" ", 1)[1])
    assert len(rows) == 1 + n_kept
    for name in ("ISE", "IAE", "ITAE", "int_u2", "peak_abs_u"):
        assert saved["metrics"][name] is None  # null, not a figure from the few kept samples


# ---------------------------------------------------------------------------
# Interrupted writes
# ---------------------------------------------------------------------------


def test_atomic_folder_removes_its_temporary_on_keyboard_interrupt(tmp_path):
    dest = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        with atomic_folder(dest) as tmp:
            (tmp / "half.csv").write_text("t,r\n0,")
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []


def test_interrupted_replacement_keeps_the_earlier_output(tmp_path):
    sc = load_scenario("paper", ["simulation.T=0.05"])
    res = simulate(sc, "open-loop")
    save_result(res, tmp_path / "run")
    before = (tmp_path / "run" / "trajectory.csv").read_bytes()
    with pytest.raises(KeyboardInterrupt):
        with atomic_folder(tmp_path / "run", "simulate") as tmp:
            (tmp / "trajectory.csv").write_text("partial")
            raise KeyboardInterrupt
    assert (tmp_path / "run" / "trajectory.csv").read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def _numpy_loaded(proc, cwd) -> bool:
    try:
        return "_multiarray_umath" in Path(f"/proc/{proc.pid}/maps").read_text()
    except OSError:
        return False


def _temporary_sibling_exists(proc, cwd) -> bool:
    return any(p.name.startswith(".DIR.tmp-") for p in Path(cwd).iterdir())


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # a zombie still counts for killpg; look for live members only
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == pgid and fields[0] != "Z":
            return True
    return False


def interrupt_while_running(args, cwd: Path, ready, settle_s: float = 0.0, timeout: float = 120,
                            signals=(signal.SIGINT,), gap_s: float = 0.05):
    """Start ``python -m mpcsmc_cli ARGS`` in its own process group, wait until ``ready(proc, cwd)``
    (polled every 10 ms), then send each of ``signals`` (``gap_s`` apart) to the group as a
    terminal's Ctrl-C or ``timeout`` does (the workers of a parallel compare get them too).
    Returns (returncode, stderr)."""
    proc = subprocess.Popen([sys.executable, "-m", "mpcsmc_cli", *args], cwd=cwd, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    t0 = time.monotonic()
    try:
        while not ready(proc, cwd):
            assert proc.poll() is None, "finished before it could be interrupted"
            assert time.monotonic() - t0 < timeout
            time.sleep(0.01)
        time.sleep(settle_s)
        assert proc.poll() is None, "finished before it could be interrupted"
        for i, sig in enumerate(signals):
            if i:
                time.sleep(gap_s)
            os.killpg(proc.pid, sig)
        _, err = proc.communicate(timeout=timeout)
        # no worker of the group is left running (orphans would keep writing)
        deadline = time.monotonic() + 10
        while _group_alive(proc.pid):
            assert time.monotonic() < deadline, "processes of the interrupted command are still running"
            time.sleep(0.05)
        return proc.returncode, err
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def assert_interrupted_cleanly(rc, err, cwd: Path):
    assert rc == 130, (rc, err)
    assert "Traceback" not in err and "interrupted" in err, err
    assert list(cwd.iterdir()) == [], sorted(p.name for p in cwd.iterdir())


needs_proc = pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="needs /proc to see the child start")


@needs_proc
def test_ctrl_c_during_simulate_out_leaves_nothing(tmp_path):
    # pid at ~7 us/sample: T = 3600 s is 360 000 samples, seconds of loop; interrupted inside it
    rc, err = interrupt_while_running(
        ["simulate", "paper", "-c", "pid", "--set", "simulation.T=3600", "--out", "DIR"], tmp_path,
        ready=_numpy_loaded, settle_s=0.5)
    assert_interrupted_cleanly(rc, err, tmp_path)


@needs_proc
def test_ctrl_c_while_compare_writes_its_folder_leaves_nothing(tmp_path):
    # 20 seeds x 5 controllers: writing the 100 run folders takes about a second;
    # SIGINT arrives while the temporary sibling .DIR.tmp-* is being filled
    rc, err = interrupt_while_running(["compare", "paper", "--seeds", "20", "--no-bound", "--out", "DIR"],
                                      tmp_path, ready=_temporary_sibling_exists, settle_s=0.05)
    assert_interrupted_cleanly(rc, err, tmp_path)


@needs_proc
def test_ctrl_c_during_compare_runs_leaves_nothing(tmp_path):
    rc, err = interrupt_while_running(["compare", "paper", "--seeds", "20", "--out", "DIR"], tmp_path,
                                      ready=_numpy_loaded, settle_s=0.5)
    assert_interrupted_cleanly(rc, err, tmp_path)


@needs_proc
@pytest.mark.parametrize("signals", [(signal.SIGINT, signal.SIGINT), (signal.SIGTERM, signal.SIGTERM)],
                         ids=["ctrl-c-twice", "sigterm-twice-like-timeout"])
def test_two_signals_during_a_parallel_compare_do_not_hang_it(tmp_path, signals):
    # the second signal used to land inside the worker-pool shutdown and hang the process at exit
    rc, err = interrupt_while_running(["compare", "paper", "--seeds", "20", "--jobs", "2", "--out", "DIR"], tmp_path,
                                      ready=_numpy_loaded, settle_s=0.8, signals=signals, timeout=60)
    assert_interrupted_cleanly(rc, err, tmp_path)


@needs_proc
def test_sigterm_while_report_renders_leaves_nothing(tmp_path):
    rc, err = interrupt_while_running(["report", "paper", "--seeds", "2", "--set", "simulation.T=2", "--out", "DIR"],
                                      tmp_path, ready=_temporary_sibling_exists, settle_s=0.2,
                                      signals=(signal.SIGTERM,))
    assert_interrupted_cleanly(rc, err, tmp_path)


@needs_proc
def test_ctrl_c_while_report_renders_leaves_nothing(tmp_path):
    # the report folder is filled (data, figures, HTML, PDF) inside a temporary sibling for seconds
    rc, err = interrupt_while_running(["report", "paper", "--seeds", "2", "--set", "simulation.T=2", "--out", "DIR"],
                                      tmp_path, ready=_temporary_sibling_exists, settle_s=0.2)
    assert_interrupted_cleanly(rc, err, tmp_path)


_STUCK_AFTER_CTRL_C = """
import multiprocessing, os, sys, threading, time
from pathlib import Path
from mpcsmc_cli.exec.signals import interrupts
from mpcsmc_cli.results import atomic_folder

interrupts.install()
interrupts.grace_s = 1.0
child = multiprocessing.get_context("fork").Process(target=time.sleep, args=(600,))
child.start()
Path("child.pid").write_text(str(child.pid))
stuck = threading.Lock()
stuck.acquire()
with atomic_folder(Path("out") / "DIR") as tmp:
    (tmp / "half.csv").write_text("t,r")
    Path("ready").write_text("")
    try:
        time.sleep(600)
    except KeyboardInterrupt:
        stuck.acquire()  # a cleanup that never ends (a lock the interrupt left taken)
"""


def _pid_alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@needs_proc
def test_a_command_stuck_after_ctrl_c_is_ended_after_the_grace_period(tmp_path):
    """However the main thread is stuck after the first signal, the command ends GRACE_S later:
    its temporary folder and the parent folders made for it are removed, its worker is killed, and it
    exits 130 with the one line (Interrupts._end_after_grace)."""
    proc = subprocess.Popen([sys.executable, "-c", _STUCK_AFTER_CTRL_C], cwd=tmp_path, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.monotonic()
        while not (tmp_path / "ready").exists():
            assert proc.poll() is None and time.monotonic() - t0 < 60, proc.stderr.read() if proc.poll() else ""
            time.sleep(0.01)
        child = int((tmp_path / "child.pid").read_text())
        assert any(p.name.startswith(".DIR.tmp-") for p in (tmp_path / "out").iterdir())
        t_signal = time.monotonic()
        os.kill(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=30)
        waited = time.monotonic() - t_signal
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    assert err.strip() == "mpcsmc: interrupted; no output written"
    assert 1.0 <= waited < 20, waited  # not before the grace period
    assert sorted(p.name for p in tmp_path.iterdir()) == ["child.pid", "ready"]  # out/ and out/.DIR.tmp-* gone
    deadline = time.monotonic() + 5
    while _pid_alive(child):
        assert time.monotonic() < deadline, "the worker outlived the command"
        time.sleep(0.05)


def test_nested_temporaries_each_keep_their_entry():
    """A temporary file written inside a temporary folder: leaving the inner block forgets the file
    only, so an ending after a signal still removes the folder."""
    from mpcsmc_cli.exec.signals import Interrupts

    state = Interrupts()
    with state.temporary("/nowhere/folder", ("/nowhere",)):
        with state.temporary("/nowhere/folder/file"):
            assert len(state.temporaries) == 2
        assert list(state.temporaries.values()) == [("/nowhere/folder", ("/nowhere",))]
    assert state.temporaries == {}


def test_the_ending_thread_stands_down_when_the_signal_state_is_reset():
    """A process that takes a signal and resets the state (as tests of the handler do, in pytest's own
    process) is not ended GRACE_S later; a second signal after the reset is timed from itself."""
    script = """
import signal, time
from mpcsmc_cli.exec.signals import interrupts
interrupts.install()
interrupts.grace_s = 0.3
for _ in range(2):
    try:
        signal.raise_signal(signal.SIGINT)
    except KeyboardInterrupt:
        pass
    time.sleep(0.2)
    interrupts.first = None
time.sleep(1.0)
print("alive")
"""
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip() == "alive", (proc.returncode, proc.stderr)


def test_a_signal_after_the_work_is_done_changes_nothing():
    """Once the command's work is done (``Interrupts.finish``, called by the CLI when the command returned),
    a Ctrl-C during the exit is recorded but raises nothing: the process leaves with the command's own code,
    without a traceback (before, a signal landing in the interpreter's teardown escaped as a
    KeyboardInterrupt: exit -2). A signal before it still interrupts, and ``finish`` reports it."""
    script = """
import signal, sys
from mpcsmc_cli.exec.signals import interrupts
interrupts.install()
try:
    signal.raise_signal(signal.SIGINT)
    print("not interrupted")
except KeyboardInterrupt:
    print("interrupted before")
assert interrupts.finish() == signal.SIGINT
interrupts.first = None
assert interrupts.finish() is None
signal.raise_signal(signal.SIGINT)  # during the exit: recorded only
print("pending", int(interrupts.pending()))
sys.exit(0)
"""
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, (proc.returncode, proc.stderr)
    assert proc.stdout.split("\n")[:2] == ["interrupted before", f"pending {int(signal.SIGINT)}"]
    assert "Traceback" not in proc.stderr


def test_the_bound_thread_imports_nothing():
    """BoundJob imports the bound's solver modules before its thread starts, so the thread imports
    nothing: a Ctrl-C that lands while the main thread imports cannot leave the two threads waiting on
    each other's module locks (a hang seen in CI). Checked in a fresh interpreter, where every import is
    new, with an import hook that records the imports made from the bound's thread."""
    script = """
import sys, threading
seen = []
class Spy:
    def find_spec(self, name, path=None, target=None):
        if threading.current_thread().name == "mpcsmc-bound":
            seen.append(name)
        return None
sys.meta_path.insert(0, Spy())
from mpcsmc_cli.analysis import BoundJob
from mpcsmc_cli.scenario import load_scenario
for name in ("paper", "ctms-speed"):  # ctms-speed on Euler: the bound is posed (and computed) for Euler runs only
    bound, note = BoundJob(load_scenario(name, ["simulation.T=1", "simulation.integrator=euler"])).result()
    assert bound is not None, note
print(seen)
"""
    # the bound on its thread (MPCSMC_BOUND_THREAD=1; the default on Linux is a forked process: below)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "MPCSMC_BOUND_THREAD": "1"})
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the bound's process is forked on Linux only")
def test_the_bound_process_imports_nothing_and_leaves_nothing():
    """On Linux BoundJob forks the bound's process from this one: it must import nothing (a module
    lock another thread held at the fork would never be released in the copy), end by itself, and a
    cancelled job's process is killed and reaped at once. Checked in a fresh interpreter, where every
    import is new, by a compute_bound wrapper (inherited by the fork) that returns the modules the
    bound imported instead of its note."""
    script = """
import os, sys, time
from mpcsmc_cli import analysis
from mpcsmc_cli.scenario import load_scenario
real = analysis.compute_bound
def spying(scenario, progress=None):
    before = set(sys.modules)
    bound, note = real(scenario, progress)
    return bound, sorted(set(sys.modules) - before) + [os.getpid() != PARENT]
PARENT = os.getpid()
analysis.compute_bound = spying
for name in ("paper", "ctms-speed"):  # ctms-speed on Euler: the bound is posed (and computed) for Euler runs only
    bound, new = analysis.BoundJob(load_scenario(name, ["simulation.T=1", "simulation.integrator=euler"])).result()
    assert bound is not None
    print(new)
job = analysis.BoundJob(load_scenario("paper", ["simulation.T=60"]))
pid = job._pid
time.sleep(0.5)
job.cancel()
try:
    os.kill(pid, 0)
    print("alive")
except ProcessLookupError:
    print("gone")
"""
    env = {k: v for k, v in os.environ.items() if k != "MPCSMC_BOUND_THREAD"}
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stderr
    # [True]: no module imported, and computed in another process than the caller's
    assert proc.stdout.split("\n")[:3] == ["[True]", "[True]", "gone"], proc.stdout


# ---------------------------------------------------------------------------
# The report shows faults (rendered from saved results, nothing recomputed)
# ---------------------------------------------------------------------------


def _report_text(tmp_path: Path, compare_args: list[str]) -> str:
    import re

    for args in (["compare", "paper", "--seeds", "1", "--no-bound", "--controllers", "hybrid,mpc",
                  "--set", "simulation.T=0.5", *compare_args, "--out", "cmp"],
                 ["report", "--from", "cmp", "--out", "rep", "--no-pdf"]):
        proc = run_mpcsmc(args, cwd=tmp_path, timeout=300)  # forked from a warm process (forked_cli)
        assert proc.returncode == 0, proc.stderr
        assert "Traceback" not in proc.stderr
    html = (tmp_path / "rep" / "report.html").read_text(encoding="utf-8")
    return " ".join(re.sub(r"<[^>]+>", " ", html).split())


def test_report_shows_the_injected_fallback_count(tmp_path):
    text = _report_text(tmp_path, ["--set", "mpc.fail_every=5"])
    n = len(expected_failed_samples(50, 5))  # T/Ts = 50 samples, every 5th solve failed: 10
    assert "MPC fallbacks" in text
    assert f"hybrid: {n} per run" in text and f"mpc: {n} per run" in text


def test_report_flags_diverged_runs(tmp_path):
    text = _report_text(tmp_path, ["--set", "simulation.divergence_bound=1"])
    assert "diverged" in text and "samples kept" in text
    assert "hybrid seed 0" in text


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
@pytest.mark.parametrize("args", [
    ["simulate", "paper", "-c", "pid", "--set", "simulation.T=0.1", "--json"],
    ["simulate", "paper", "-c", "pid", "--set", "simulation.T=0.1"],
    ["compare", "paper", "--seeds", "1", "--no-bound", "--controllers", "pid", "--set", "simulation.T=0.1"],
], ids=["simulate-json", "simulate-table", "compare-table"])
def test_a_full_disk_on_stdout_is_one_line_not_a_traceback(args, tmp_path):
    with open("/dev/full", "w") as full:
        proc = subprocess.run([sys.executable, "-m", "mpcsmc_cli", *args], cwd=tmp_path, stdout=full,
                              stderr=subprocess.PIPE, text=True, timeout=120)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 4, proc.stderr  # the environment failed, not the input (2): errors.EXIT_ENVIRONMENT
    assert len(lines) == 1 and "No space left on device" in lines[0], lines
    assert "Traceback" not in proc.stderr


def test_an_ascii_locale_still_saves_and_prints_a_non_ascii_scenario(tmp_path):
    """Under LC_ALL=C without UTF-8 mode the default file and terminal encoding is ASCII."""
    (tmp_path / "uni.toml").write_text('name = "motör"\ndescription = "λ = [5, 3, 1] — ö"\n'
                                       "[simulation]\nT = 0.05\n", encoding="utf-8")
    env = dict(os.environ, LC_ALL="C", LANG="C", PYTHONCOERCECLOCALE="0", PYTHONUTF8="0")
    env.pop("PYTHONIOENCODING", None)
    proc = subprocess.run([sys.executable, "-m", "mpcsmc_cli", "simulate", "uni.toml", "-c", "pid", "--out", "run"],
                          cwd=tmp_path, env=env, capture_output=True, timeout=120)
    assert proc.returncode == 0, proc.stderr.decode("ascii", "replace")
    assert b"Traceback" not in proc.stderr
    assert b"mot\\xf6r" in proc.stdout  # escaped on the ASCII terminal
    saved = (tmp_path / "run" / "scenario.toml").read_text(encoding="utf-8")
    assert 'name = "motör"' in saved and "λ = [5, 3, 1] — ö" in saved
    assert load_result(tmp_path / "run").scenario_name == "motör"
