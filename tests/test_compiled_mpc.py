"""The numba-compiled MPC solve (``mpc_kernel``) against the numpy path it mirrors (issue 11).

Sources of the reference values:
- the numpy path (``FastCondensedQP.build`` + ``qp.solve_box_qp``) is the reference; it is
  itself checked against CVXPY and enumeration in ``test_fast_mpc.py``. Both paths solve
  the same QP by the same algorithm, only the order of the sums inside the products and
  the Cholesky factorisation differ, so they must agree to round-off: H, g to 1e-12
  relative, the closed-loop u to 1e-10 relative.
- the box-QP solutions are checked independently of both solvers: by enumerating all
  3^n active sets (n = 4, an exact method) and by the KKT conditions evaluated in the test.
- the switch ``MPCSMC_COMPILED`` and the cold-cache rule are checked by what MPCCore
  chose (``core.kernel``) and by which modules a fresh interpreter imported.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import independent as ind  # noqa: E402

pytest.importorskip("numba")

from mpcsmc_cli.controllers import compiled  # noqa: E402
from mpcsmc_cli.controllers.mpc import FastCondensedQP, MPCCore, reference_targets  # noqa: E402
from mpcsmc_cli.controllers.qp import solve_box_qp  # noqa: E402
from mpcsmc_cli.reference import sample_reference  # noqa: E402
from mpcsmc_cli.scenario import load_scenario  # noqa: E402
from mpcsmc_cli.simulation import simulate  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
kernel = compiled.load_kernel()  # compiles on a cold cache (a few seconds, once)

CASES = [
    ("paper", []),
    ("paper", ["mpc.tracking=output"]),
    ("authority", []),
    ("paper", ["mpc.linearization=constant"]),
    ("paper", ["mpc.Np=7", "mpc.Nc=3", "mpc.R=0.001"]),
    ("paper", ["mpc.Q=[100.0, 0.0, 0.0]"]),  # one weighted row in state tracking
    ("ctms-speed", []),  # speed mode: ω and i weighted, θ not
]


def _kkt_violation(H, g, bound, x):
    """Largest violation of the box QP's KKT conditions at x, relative to the size of H x + g."""
    lam = -(H @ x + g)  # multipliers of the active bounds
    scale = max(1.0, float(np.abs(g).max()), float(np.abs(H @ x).max()))
    at_up = x >= bound * (1 - 1e-12)
    at_lo = x <= -bound * (1 - 1e-12)
    free = ~(at_up | at_lo)
    worst = max(0.0, float(np.abs(x).max() - bound) / bound)  # feasibility
    if free.any():
        worst = max(worst, float(np.abs(lam[free]).max()) / scale)  # stationarity where free
    if at_up.any():
        worst = max(worst, float(-lam[at_up].min()) / scale)  # λ ≥ 0 at +bound
    if at_lo.any():
        worst = max(worst, float(lam[at_lo].max()) / scale)  # λ ≤ 0 at −bound
    return worst


def _compiled_box_qp(H, g, bound, warm=None):
    n = len(g)
    state = np.zeros(n) if warm is None else np.array(warm, dtype=float)
    out = np.empty(n)
    ok, _ = kernel.solve_box_qp_into(np.ascontiguousarray(H), np.ascontiguousarray(g), float(bound), 8,
                                     warm is not None, state, out)
    return (out if ok else None), state


def test_compiled_box_qp_matches_enumeration_and_numpy():
    rng = np.random.default_rng(11)
    for _ in range(200):
        A = rng.normal(size=(4, 4))
        H = A @ A.T + 0.05 * np.eye(4)
        g = rng.normal(size=4) * rng.choice([0.3, 3.0, 30.0])
        expected = ind.box_qp_by_enumeration(H, g, 1.0)
        x, _ = _compiled_box_qp(H, g, 1.0)
        np.testing.assert_allclose(x, expected, atol=1e-10)
        z, _ = _compiled_box_qp(H, g, 1.0, warm=[1.0, -1.0, 1.0, -1.0])  # a wrong warm start
        np.testing.assert_allclose(z, expected, atol=1e-10)


def test_compiled_box_qp_kkt_at_random_problems():
    """Random sizes, conditioning, bounds and warm starts: the KKT conditions hold, and the
    solution is the numpy solver's (a strictly convex QP has one minimiser)."""
    rng = np.random.default_rng(12)
    n_active = 0
    for trial in range(400):
        n = int(rng.integers(1, 13))
        A = rng.normal(size=(n, n))
        cond = 10.0 ** rng.uniform(0, 6)
        Q, _ = np.linalg.qr(A)
        H = Q @ np.diag(np.geomspace(1.0, 1.0 / cond, n)) @ Q.T
        H = 0.5 * (H + H.T)
        g = rng.normal(size=n) * 10.0 ** rng.uniform(-1, 2)
        bound = 10.0 ** rng.uniform(-1, 1.5)
        warm = rng.choice([-1.0, 0.0, 1.0], size=n) if trial % 2 else None
        x, state = _compiled_box_qp(H, g, bound, warm)
        assert x is not None
        assert _kkt_violation(H, g, bound, x) <= 1e-9, trial
        np.testing.assert_array_equal(state, np.where(x >= bound, 1.0, np.where(x <= -bound, -1.0, 0.0)))
        ref, _, _ = solve_box_qp(H, g, bound, warm=None if warm is None else warm.copy())
        np.testing.assert_allclose(x, ref, rtol=0, atol=1e-7 * max(1.0, bound))
        n_active += bool(np.any(state))
    assert n_active > 100  # the box is active in many of them


def test_compiled_primal_active_set_from_a_feasible_point():
    """The fallback alone (it runs when the dual active set cycles) reaches the enumerated optimum."""
    rng = np.random.default_rng(13)
    for _ in range(100):
        A = rng.normal(size=(4, 4))
        H = A @ A.T + 0.05 * np.eye(4)
        g = rng.normal(size=4) * 5.0
        x0 = rng.uniform(-1, 1, size=4)
        state, out = np.zeros(4), np.empty(4)
        ok, _ = kernel._primal_active_set(H, g, 1.0, 200, x0, state, out, np.empty((4, 4)),
                                          np.empty(4, dtype=np.int64), np.empty(4))
        assert ok == 1
        np.testing.assert_allclose(out, ind.box_qp_by_enumeration(H, g, 1.0), atol=1e-10)


def test_compiled_box_qp_rejects_an_indefinite_hessian():
    H = np.array([[1.0, 0.0], [0.0, -1.0]])
    x, _ = _compiled_box_qp(H, np.array([0.1, 0.1]), 1.0)
    assert x is None
    assert solve_box_qp(H, np.array([0.1, 0.1]), 1.0)[0] is None  # as the numpy solver


@pytest.mark.parametrize("name,overrides", CASES)
def test_compiled_qp_build_equals_numpy(name, overrides):
    sc = load_scenario(name, overrides)
    ref = sample_reference(sc.reference, sc.simulation.Ts, sc.n_steps + sc.mpc.Np + 1)
    qp = FastCondensedQP(sc)
    scaled = np.ascontiguousarray(qp.scaled_targets(reference_targets(ref, sc.plant)))
    consts, index = kernel.pack_constants(qp, sc.actuator.u_max)
    rng = np.random.default_rng(14)
    Nc = sc.mpc.Nc
    for _ in range(50):
        x0 = rng.uniform(-1, 1, size=3) * [15.0, 15.0, 30.0]
        k = int(rng.integers(0, sc.n_steps))
        d_term = float(rng.choice([0.0, rng.normal() * 1e-2]))
        H1, g1 = qp.build(tuple(x0), scaled[:, k + 1 : k + 1 + sc.mpc.Np], d_term)
        H2, g2 = np.empty((Nc, Nc)), np.empty(Nc)
        kernel.build_condensed_qp(consts, index, scaled, *x0, k, d_term, H2, g2)
        np.testing.assert_array_equal(H2, H2.T)
        np.testing.assert_allclose(H2, H1, rtol=1e-12, atol=1e-13 * np.abs(H1).max())
        np.testing.assert_allclose(g2, g1, rtol=1e-12, atol=1e-12 * max(1e-300, np.abs(g1).max()))


def _run(monkeypatch, mode, name, controller, overrides=()):
    monkeypatch.setenv("MPCSMC_COMPILED", mode)
    return simulate(load_scenario(name, list(overrides)), controller)


def _max_rel(a, b):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    both = np.isfinite(a) | np.isfinite(b)
    np.testing.assert_array_equal(np.isfinite(a), np.isfinite(b))
    a, b = a[both], b[both]
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(a), 1e-12))) if a.size else 0.0


@pytest.mark.parametrize("name,controller,overrides", [
    ("paper", "hybrid", []),
    ("paper", "mpc", []),
    ("authority", "hybrid", []),
    ("authority", "mpc", []),
    ("paper", "hybrid", ["mpc.observer=on"]),  # the d̂ term in the affine row
    ("paper", "mpc", ["mpc.fail_every=7"]),  # injected failures: plan fallback, then the SMC backup
])
def test_closed_loop_compiled_equals_numpy(monkeypatch, name, controller, overrides):
    ref = _run(monkeypatch, "0", name, controller, overrides)
    new = _run(monkeypatch, "1", name, controller, overrides)
    assert ref.status == new.status == "ok"
    for col in ("u", "u_mpc", "u_smc", "theta"):
        assert _max_rel(ref.trajectory[col], new.trajectory[col]) <= 1e-10, col
    np.testing.assert_array_equal(ref.trajectory["fallback"], new.trajectory["fallback"])
    assert ref.solver_failures == new.solver_failures
    assert ref.timing["active_set_fallbacks"] == new.timing["active_set_fallbacks"]
    if "fail_every=7" in " ".join(overrides):
        assert new.solver_failures["injected"] > 0 and new.trajectory["fallback"].any()
    for key, value in ref.metrics.items():
        if isinstance(value, float) and np.isfinite(value):
            assert new.metrics[key] == pytest.approx(value, rel=1e-9, abs=1e-12), key


def _core(monkeypatch, mode, overrides=()):
    monkeypatch.setenv("MPCSMC_COMPILED", mode)
    sc = load_scenario("paper", list(overrides))
    return sc, MPCCore(sc, sample_reference(sc.reference, sc.simulation.Ts, sc.n_steps + sc.mpc.Np + 1))


def test_a_failed_compiled_solve_falls_back_to_cvxpy(monkeypatch):
    """When the kernel reports failure, the sample is solved by CVXPY and counted, as on the numpy path."""
    sc, core = _core(monkeypatch, "1")
    _, ref_core = _core(monkeypatch, "0")
    assert core.kernel is not None and ref_core.kernel is None
    good = core._ksolve
    core._ksolve = lambda *args: (0, np.full(sc.mpc.Nc, np.nan))
    x = (0.3, -0.2, 0.5)
    u, fallback, _ = core.step(3, x)
    assert core.active_set_fallbacks == 1 and not fallback
    U_ref, status = ref_core.cvxpy_problem().solve(*ref_core.model(np.array(x))[::2], np.array(x),
                                                   ref_core.targets[4 : 4 + sc.mpc.Np])
    assert status == "optimal" and u == pytest.approx(float(U_ref[0]), abs=1e-9)
    core._ksolve = good
    u2, _, _ = core.step(4, x)
    u2_ref, _, _ = ref_core.step(4, x)
    assert u2 == pytest.approx(u2_ref, rel=1e-10)


def test_switch_selects_the_path(monkeypatch, tmp_path):
    """Where the C solve is not available (no compiler: :mod:`.mpc_c`), the auto mode chooses numba or numpy
    by the cache and the run's length; with it, auto is the C solve (test_c_mpc.py)."""
    from mpcsmc_cli.controllers import mpc_c

    monkeypatch.setattr(mpc_c, "_BACKEND", [None])
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))  # no marker: the cache counts as cold
    assert _core(monkeypatch, "0")[1].kernel is None
    assert _core(monkeypatch, "1")[1].kernel is not None
    assert _core(monkeypatch, "1", ["mpc.solver=cvxpy"])[1].kernel is None  # the CVXPY solver is untouched
    monkeypatch.setenv("MPCSMC_COMPILED_MIN_SAMPLES", "0")
    marker = compiled.marker_path()
    assert _core(monkeypatch, "auto")[1].kernel is None  # cold, and too short to repay a compilation: numpy ...
    assert not marker.exists() and not any(tmp_path.iterdir())  # ... and nothing written, nothing started
    marker.parent.mkdir(parents=True)
    index = tmp_path / "some.nbi"
    marker.write_text(json.dumps({"index_files": [str(index)]}))
    assert _core(monkeypatch, "auto")[1].kernel is None  # the marker names a missing index: still cold
    index.write_text("")
    assert _core(monkeypatch, "auto")[1].kernel is not None  # warm
    monkeypatch.setenv("MPCSMC_COMPILED_MIN_SAMPLES", "1001")
    sc, core = _core(monkeypatch, "auto")
    assert core.kernel is None  # warm, but a run of 1000 samples is too short ...
    ref = sample_reference(sc.reference, sc.simulation.Ts, sc.n_steps + sc.mpc.Np + 1)
    assert MPCCore(sc, ref, expected_samples=1001).kernel is not None  # ... unless the caller expects more
    marker.unlink()  # cold again: a run long enough to repay compiling compiles in this process
    assert MPCCore(sc, ref, expected_samples=compiled.COMPILE_MIN_SAMPLES).kernel is not None
    assert compiled.cache_is_warm()  # and the next run finds the cache warm
    monkeypatch.setenv("MPCSMC_COMPILED", "yes")
    from mpcsmc_cli.errors import InputError

    with pytest.raises(InputError, match="MPCSMC_COMPILED"):
        compiled.mode()


def test_warm_cache_writes_a_marker_naming_numbas_index(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    path = compiled.warm_cache()
    files = json.loads(path.read_text())["index_files"]
    assert files and all(Path(f).is_file() and f.endswith(".nbi") for f in files)
    assert compiled.cache_is_warm()


def test_numba_is_not_imported_unless_the_mpc_runs_compiled(monkeypatch, tmp_path):
    code = ("import sys; import mpcsmc_cli; from mpcsmc_cli.scenario import load_scenario; "
            "from mpcsmc_cli.simulation import simulate; "
            "simulate(load_scenario('paper', ['simulation.T=0.5']), sys.argv[1]); "
            "print('numba' in sys.modules)")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "XDG_CACHE_HOME": str(tmp_path)}
    env.pop("MPCSMC_COMPILED", None)
    for controller in ("smc", "pid", "hybrid"):  # hybrid: auto mode, cold cache (no marker): numpy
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
    """An ordinary run on a cold cache (issue 24, class 9): no numba, no background compiler (the
    old auto mode detached one that imported the clone's sources), no file in the package's folder,
    nothing in the user's cache but the C solve's library (mpc_c; a run this short does not repay
    compiling the numba kernel)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "XDG_CACHE_HOME": str(tmp_path / "xdg"),
           "MPCSMC_COMPILED_MIN_SAMPLES": "0"}
    env.pop("MPCSMC_COMPILED", None)
    env.pop("NUMBA_CACHE_DIR", None)
    package = ROOT / "mpcsmc_cli"
    before = {p for p in package.rglob("*") if "__pycache__" not in p.parts or p.suffix in (".nbi", ".nbc")}
    out = subprocess.run([sys.executable, "-m", "mpcsmc_cli", "simulate", "paper", "--set", "simulation.T=0.5",
                          "--json"], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)
    assert out.returncode == 0, out.stderr
    time.sleep(0.5)
    assert _processes_naming(str(tmp_path)) == []
    written = [p.relative_to(tmp_path / "xdg") for p in (tmp_path / "xdg").rglob("*") if p.is_file()]
    assert all(p.parts[:2] == ("mpcsmc", "cmpc") and p.suffix == ".so" for p in written), written
    after = {p for p in package.rglob("*") if "__pycache__" not in p.parts or p.suffix in (".nbi", ".nbc")}
    assert after - before == set()


def test_the_numba_cache_is_in_the_users_cache_folder(monkeypatch):
    """The kernel's numba cache index files lie under numba_cache_dir(), never beside mpc_kernel.py."""
    files = [getattr(kernel, name)._cache._cache_file._index_path for name in kernel.CACHED_ENTRY_POINTS]
    assert files and all(not Path(f).resolve().is_relative_to(ROOT / "mpcsmc_cli") for f in files), files
    if not os.environ.get("NUMBA_CACHE_DIR"):
        base = (Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "mpcsmc" / "numba").resolve()
        assert all(Path(f).resolve().is_relative_to(base) for f in files), files
