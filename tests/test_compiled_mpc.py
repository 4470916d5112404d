"""The fast MPC's backends (issue 25: no environment switch changes a result).

The numpy path (``FastCondensedQP.build`` + ``qp.solve_box_qp``) is the reference; it is itself
checked against CVXPY and enumeration in ``test_fast_mpc.py``. The C solve (``mpc_c``) is checked
against it sample by sample in ``test_c_mpc.py``. Here: whichever way the environment picks the
backend (the C solve where it loads, ``MPCSMC_COMPILED=0``, or no C compiler at all), a closed loop
is the numpy single run's to the bit; the switch accepts ``0`` and ``auto`` only (``1`` chose the
numba kernel, removed: it agreed with numpy only to round-off); and an ordinary run imports no numba,
starts no process and writes nothing beside the sources.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mpcsmc_cli.controllers import compiled, mpc_c
from mpcsmc_cli.controllers.mpc import MPCCore
from mpcsmc_cli.errors import InputError
from mpcsmc_cli.reference import sample_reference
from mpcsmc_cli.scenario import load_scenario
from mpcsmc_cli.simulation import simulate

ROOT = Path(__file__).resolve().parents[1]
HAVE_C = mpc_c.backend() is not None


def _run(monkeypatch, how: str, name: str, controller: str, overrides):
    """One simulate with the backend chosen ``how``: ``c`` (the default auto mode), ``switch``
    (MPCSMC_COMPILED=0) or ``no-compiler`` (mpc_c finds no library, as without a C compiler)."""
    with monkeypatch.context() as m:
        m.delenv("MPCSMC_COMPILED", raising=False)
        if how == "switch":
            m.setenv("MPCSMC_COMPILED", "0")
        elif how == "no-compiler":
            m.setattr(mpc_c, "_BACKEND", [None])
        return simulate(load_scenario(name, ["simulation.T=1.0", *overrides]), controller)


@pytest.mark.parametrize("name,controller,overrides", [
    ("paper", "hybrid", []),
    ("paper", "mpc", []),
    ("authority", "hybrid", []),
    ("paper", "hybrid", ["mpc.observer=on"]),  # the d̂ term in the affine row
    ("paper", "mpc", ["mpc.fail_every=7"]),  # injected failures: plan fallback, then the SMC backup
    ("paper", "mpc", ["mpc.linearization=constant", "reference.frequencies=[3.0, 7.0]"]),  # saturating
    ("ctms-speed", "hybrid", []),  # speed mode
])
def test_every_backend_gives_the_numpy_runs_bits(monkeypatch, name, controller, overrides):
    """The switch and the missing compiler give the numpy path; the default the C solve where it loads:
    the same trajectory, metrics and counts to the bit."""
    runs = {how: _run(monkeypatch, how, name, controller, overrides)
            for how in (("c",) if HAVE_C else ()) + ("switch", "no-compiler")}
    ref = runs["switch"]
    assert ref.status == "ok"
    for how, run in runs.items():
        assert run.timing["mpc_backend"] == ("c" if how == "c" else "numpy"), how
        assert repr(run.metrics) == repr(ref.metrics), how
        assert run.solver_failures == ref.solver_failures, how
        assert run.timing["active_set_fallbacks"] == ref.timing["active_set_fallbacks"], how
        for col, values in ref.trajectory.items():
            if col != "solve_s":
                assert np.array_equal(run.trajectory[col], values, equal_nan=True), (how, col)
    if "fail_every=7" in " ".join(overrides):
        assert ref.solver_failures["injected"] > 0 and ref.trajectory["fallback"].any()


def _core(monkeypatch, mode, overrides=()):
    monkeypatch.setenv("MPCSMC_COMPILED", mode)
    sc = load_scenario("paper", ["simulation.T=0.5", *overrides])
    return MPCCore(sc, sample_reference(sc.reference, sc.simulation.Ts, sc.n_steps + sc.mpc.Np + 1))


def test_the_switch_accepts_0_and_auto_only(monkeypatch):
    """``0``: numpy; ``auto`` (or empty): C where it loads; the CVXPY solver is untouched by either; ``1``
    (the removed numba kernel) and anything else are bad input, naming the variable."""
    assert _core(monkeypatch, "0").backend() == "numpy"
    assert _core(monkeypatch, "auto").backend() == ("c" if HAVE_C else "numpy")
    assert _core(monkeypatch, "").backend() == ("c" if HAVE_C else "numpy")
    assert _core(monkeypatch, "auto", ["mpc.solver=cvxpy"]).backend() == "cvxpy"
    for bad, reason in (("1", "numba MPC kernel was removed"), ("yes", "expected 0")):
        monkeypatch.setenv("MPCSMC_COMPILED", bad)
        with pytest.raises(InputError, match=reason) as err:
            compiled.mode()
        assert "MPCSMC_COMPILED" in str(err.value)


def test_a_bad_switch_is_a_one_line_error(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPCSMC_COMPILED": "1"}
    out = subprocess.run([sys.executable, "-m", "mpcsmc_cli", "simulate", "paper", "-c", "mpc", "--set",
                          "simulation.T=0.2", "--json"], capture_output=True, text=True, env=env, cwd=tmp_path,
                         timeout=120)
    assert out.returncode == 2, out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and "MPCSMC_COMPILED" in out.stderr


def test_no_run_imports_numba(tmp_path):
    """numba is no dependency: neither a run of any law nor ``--help`` imports it (nor the backend switch's module,
    for ``--help``)."""
    code = ("import sys; import mpcsmc_cli; from mpcsmc_cli.scenario import load_scenario; "
            "from mpcsmc_cli.simulation import simulate; "
            "simulate(load_scenario('paper', ['simulation.T=0.5']), sys.argv[1]); "
            "print('numba' in sys.modules)")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "XDG_CACHE_HOME": str(tmp_path)}
    env.pop("MPCSMC_COMPILED", None)
    for controller in ("smc", "pid", "hybrid", "mpc"):
        out = subprocess.run([sys.executable, "-c", code, controller], capture_output=True, text=True, env=env,
                             cwd=tmp_path, check=True)
        assert out.stdout.strip().splitlines()[-1] == "False", controller
    out = subprocess.run([sys.executable, "-X", "importtime", "-m", "mpcsmc_cli", "--help"], capture_output=True,
                         text=True, env=env, cwd=tmp_path, check=True)
    assert "Usage" in out.stdout and "import time:" in out.stderr
    assert " numba" not in out.stderr
    assert "mpcsmc_cli.controllers.compiled" not in out.stderr


def _processes_naming(text: str) -> list[int]:
    """Processes whose command line names ``text`` (read from /proc)."""
    pids = []
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            if text in cmdline.read_bytes().decode("utf-8", "replace"):
                pids.append(int(cmdline.parent.name))
        except (OSError, ValueError):
            continue
    return pids


def test_a_cold_run_starts_no_process_and_writes_nothing_beside_the_sources(tmp_path):
    """An ordinary run on a cold cache (issue 24, class 9): no background process, no file in the package's
    folder, nothing in the user's cache but the C solve's library (mpc_c)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "XDG_CACHE_HOME": str(tmp_path / "xdg")}
    env.pop("MPCSMC_COMPILED", None)
    package = ROOT / "mpcsmc_cli"
    before = {p for p in package.rglob("*") if "__pycache__" not in p.parts}
    out = subprocess.run([sys.executable, "-m", "mpcsmc_cli", "simulate", "paper", "--set", "simulation.T=0.5",
                          "--json"], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert out.returncode == 0, out.stderr
    time.sleep(0.5)
    assert _processes_naming(str(tmp_path)) == []
    written = [p.relative_to(tmp_path / "xdg") for p in (tmp_path / "xdg").rglob("*") if p.is_file()]
    assert all(p.parts[:2] == ("mpcsmc", "cmpc") and p.suffix == ".so" for p in written), written
    after = {p for p in package.rglob("*") if "__pycache__" not in p.parts}
    assert after - before == set()
