"""The C solve of the fast MPC (controllers/mpc_c.c) against the numpy path it replaces, to the bit.

Sources of the reference values: the numpy path itself (``FastCondensedQP.build`` and
``qp.solve_box_qp``, the project's fast MPC since issue 3, checked against CVXPY in test_fast_mpc.py);
the C solve must give the very same bits for H, g, the moves, the warm starts and so every run. A real
compiler builds the library (no mocks); the fallback is exercised by taking the compiler away.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mpcsmc_cli.controllers import mpc, mpc_c
from mpcsmc_cli.controllers.mpc import FastCondensedQP, MPCCore, reference_targets
from mpcsmc_cli.controllers.qp import solve_box_qp
from mpcsmc_cli.reference import sample_reference
from mpcsmc_cli.scenario import load_scenario
from mpcsmc_cli.simulation import simulate, simulate_batch

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(mpc_c.backend() is None, reason="no C compiler or no numpy/scipy OpenBLAS here")

CASES = [
    ("paper", []),
    ("authority", []),
    ("qube-servo", []),
    ("ctms-speed", []),
    ("servo-uncertain", []),
    ("paper", ["mpc.tracking=output"]),
    ("paper", ["mpc.linearization=constant"]),
    ("paper", ["mpc.Np=7", "mpc.Nc=3", "mpc.R=0.001"]),
    ("paper", ["mpc.Np=5", "mpc.Nc=1"]),  # G.T @ G of one column: numpy's dot, not syrk
    ("paper", ["mpc.Np=1", "mpc.Nc=1", "mpc.tracking=output"]),  # one row of one column
    ("paper", ["mpc.Np=2", "mpc.Nc=2", "mpc.tracking=output"]),
]


def _problem(name, overrides):
    sc = load_scenario(name, overrides)
    ref = sample_reference(sc.reference, sc.simulation.Ts, sc.n_steps + sc.mpc.Np + 1)
    qp = FastCondensedQP(sc)
    scaled = qp.scaled_targets(reference_targets(ref, sc.plant, sc.reference.quantity))
    return sc, qp, scaled


@pytest.mark.parametrize("name,overrides", CASES)
def test_h_g_moves_and_warm_starts_equal_numpys_to_the_bit(name, overrides):
    """A chain of random states (far out too: active bounds, and the primal active-set fallback) and samples,
    the warm start carried from one to the next as MPCCore does, a held disturbance term on some:
    H, g, the moves, the status and the next warm start of the C solve are numpy's, bit for bit."""
    sc, qp, scaled = _problem(name, overrides)
    be = mpc_c.backend()
    u_max = sc.actuator.u_max
    cp = mpc_c.CProblem(be, qp, u_max, scaled, 8, 200)
    rng = np.random.default_rng(7)
    klast = scaled.shape[1] - 1 - qp.Np
    warm_np, warm_c, U = None, np.zeros(qp.Nc + 1), np.zeros(qp.Nc)
    solved = 0
    for _ in range(400):
        x = tuple(float(v) for v in rng.uniform(-1, 1, 3) * [15.0, 15.0, 30.0] * rng.choice([0.1, 1.0, 30.0]))
        k = int(rng.integers(0, klast + 1))
        c1 = float(rng.normal() * 1e-3) if rng.random() < 0.3 else 0.0
        H, g = qp.build(x, scaled[:, k + 1 : k + 1 + qp.Np], c1)
        status = be.step(cp.ptr, *x, k, c1, warm_c.ctypes.data, U.ctypes.data)
        assert H.tobytes() == cp.H.tobytes() and g.tobytes() == cp.g.tobytes()
        Un, _, state = solve_box_qp(H, g, u_max, max_iter=8, warm=warm_np)
        assert (status == mpc_c.STATUS_SOLVED) == (Un is not None)
        warm_np = None
        if Un is not None:
            solved += 1
            assert Un.tobytes() == U.tobytes()
            if np.count_nonzero(state):
                warm_np = np.concatenate([state[1:], state[-1:]])
        assert (warm_c[-1] != 0) == (warm_np is not None)
        if warm_np is not None:
            assert warm_c[:-1].tobytes() == warm_np.tobytes()
    assert solved > 300


@pytest.mark.parametrize("max_iter", [1, 2])
def test_the_primal_active_set_fallback_equals_numpys(monkeypatch, max_iter):
    """With one or two primal-dual iterations allowed, most constrained samples end in the primal active-set
    method: called by numpy's solve_box_qp with the same H, g and iterate, it returns the same moves and
    active bounds as the C solve's own."""
    calls = []
    from mpcsmc_cli.controllers import qp as qp_module

    real = qp_module._primal_active_set
    monkeypatch.setattr(qp_module, "_primal_active_set", lambda *a, **k: calls.append(1) or real(*a, **k))
    for name in ("authority", "servo-uncertain", "qube-servo"):
        sc, qp, scaled = _problem(name, [])
        be = mpc_c.backend()
        u_max = sc.actuator.u_max
        cp = mpc_c.CProblem(be, qp, u_max, scaled, max_iter, 200)
        rng = np.random.default_rng(11)
        klast = scaled.shape[1] - 1 - qp.Np
        U, state = np.zeros(qp.Nc), np.zeros(qp.Nc)
        for _ in range(300):
            x = tuple(float(v) for v in rng.uniform(-1, 1, 3) * [15.0, 15.0, 30.0] * rng.choice([1.0, 30.0]))
            k = int(rng.integers(0, klast + 1))
            H, g = qp.build(x, scaled[:, k + 1 : k + 1 + qp.Np])
            be.build(cp.ptr, *x, k, 0.0)
            status = be.solve(cp.ptr, None, U.ctypes.data, state.ctypes.data)
            Un, _, st = solve_box_qp(H, g, u_max, max_iter=max_iter, warm=None)
            assert (status == mpc_c.STATUS_SOLVED) == (Un is not None)
            if Un is not None:
                assert Un.tobytes() == U.tobytes() and st.tobytes() == state.tobytes()
    assert len(calls) > 100


def _numpy_only(monkeypatch):
    monkeypatch.setattr(mpc_c, "_BACKEND", [None])


def _same_trajectory(a, b):
    assert list(a.trajectory) == list(b.trajectory)
    for name, col in a.trajectory.items():
        if name != "solve_s":
            assert col.tobytes() == b.trajectory[name].tobytes(), name
    assert json.dumps(a.metrics, sort_keys=True) == json.dumps(b.metrics, sort_keys=True)
    assert a.solver_failures == b.solver_failures
    assert a.timing.get("active_set_fallbacks") == b.timing.get("active_set_fallbacks")


@pytest.mark.parametrize("name,overrides,controller", [
    ("paper", [], "hybrid"),
    ("paper", ["reference.frequencies=[3.0, 7.0]", "simulation.T=3"], "mpc"),  # saturated: bounds active
    ("ctms-speed", ["simulation.T=1"], "hybrid"),  # the observer's held disturbance term
    ("servo-uncertain", [], "hybrid"),
])
def test_a_whole_run_on_the_c_solve_equals_the_numpy_run(monkeypatch, name, overrides, controller):
    sc = load_scenario(name, overrides)
    c_run = simulate(sc, controller)
    assert c_run.timing["mpc_backend"] == "c"
    _numpy_only(monkeypatch)
    np_run = simulate(sc, controller)
    assert np_run.timing["mpc_backend"] == "numpy"
    _same_trajectory(c_run, np_run)


def test_with_the_primal_fallback_a_run_and_its_batch_equal_numpys(monkeypatch):
    """With one primal-dual iteration allowed, most constrained samples end in the primal active-set method:
    the whole run still equals the numpy run, single and batched."""
    monkeypatch.setattr(MPCCore, "qp_max_iter", 1)
    sc = load_scenario("paper", ["reference.frequencies=[3.0, 7.0]", "simulation.T=2"])
    c_run = simulate(sc, "hybrid")
    assert c_run.timing["mpc_backend"] == "c"
    batch = simulate_batch(sc, "hybrid", [0, 1, 2])
    _numpy_only(monkeypatch)
    np_run = simulate(sc, "hybrid")
    _same_trajectory(c_run, np_run)
    _same_trajectory(c_run, batch[0])


@pytest.mark.parametrize("controller", ["hybrid", "mpc"])
def test_a_batch_on_the_c_solve_equals_its_single_runs_to_the_bit(monkeypatch, controller):
    """CBatch: one C call a sample for all runs; with 18 runs (main before issue 25 solved 16 or more without
    the C solve by a vectorised numpy QP, round-off of the single runs) and plants that differ per run, each
    run equals its single run bit for bit."""
    from mpcsmc_cli.robust import sample_scenario

    linked = []
    real_link = mpc.CBatch.link

    def spy(cores):
        real_link(cores)
        linked.append(type(getattr(cores[0], "batch_solve", None)).__name__)

    monkeypatch.setattr(mpc.CBatch, "link", staticmethod(spy))
    sc = load_scenario("servo-uncertain", ["simulation.T=2"])
    n = 18
    samples = [sample_scenario(sc, ["R"], [sc.plant.R * (1.0 + 0.05 * j)]) for j in range(n)]
    assert len({s.plant.R for s in samples}) == n
    batch = simulate_batch(sc, controller, [sc.disturbance.seed] * n, plants=[s.plant for s in samples])
    assert linked == ["CBatch"]
    for s, run in zip(samples, batch):
        _same_trajectory(simulate(s, controller), run)


def test_robust_batches_the_mpc_laws_and_each_sample_equals_simulate(monkeypatch):
    """robust runs mpc and hybrid samples as batches (a task of BATCH_MIN_RUNS: one simulate_batch), and each
    sample's metrics still equal its simulate to the bit."""
    from mpcsmc_cli import robust, simulation
    from mpcsmc_cli.simulation import BATCH_MIN_RUNS

    batches = []
    real = simulation.simulate_batch
    monkeypatch.setattr(simulation, "simulate_batch", lambda sc, c, seeds, **kw: batches.append(len(seeds))
                        or real(sc, c, seeds, **kw))
    sc = load_scenario("servo-uncertain", ["simulation.T=2", "uncertainty.R={rel=0.2}", "uncertainty.J={rel=0.2}"])
    payload = robust.run_robust(sc, samples=BATCH_MIN_RUNS, controllers=["hybrid"], worst_evals=0,
                                batch_size=BATCH_MIN_RUNS).to_json()
    assert batches == [BATCH_MIN_RUNS]
    names = list(payload["parameters"])
    row = payload["rows"][0]
    for i in range(BATCH_MIN_RUNS):
        one = robust.sample_scenario(sc, names, [payload["parameters"][n]["values"][i] for n in names])
        assert row["metrics"]["ISE"]["values"][i] == simulate(one, "hybrid").metrics["ISE"]


def _traj_hash(out: Path) -> str:
    return hashlib.sha256((out / "trajectory.csv").read_bytes()).hexdigest()


def test_without_a_compiler_the_numpy_path_gives_the_same_run(tmp_path):
    """CC pointing nowhere and an empty cache: no C library, the numpy path, the same trajectory file.
    The library lands in the user's cache ($XDG_CACHE_HOME/mpcsmc/cmpc), nothing in the source tree."""
    package = ROOT / "mpcsmc_cli"
    before = {p for p in package.rglob("*") if "__pycache__" not in p.parts}
    base = {**os.environ, "PYTHONPATH": str(ROOT)}
    base.pop("MPCSMC_COMPILED", None)
    hashes, backends = [], []
    for cc, cache in (("", tmp_path / "cold"), ("/nonexistent/cc", tmp_path / "none")):
        env = {**base, "XDG_CACHE_HOME": str(cache)}
        if cc:
            env["CC"] = cc
        else:
            env.pop("CC", None)
        out = tmp_path / f"run-{len(hashes)}"
        proc = subprocess.run([sys.executable, "-m", "mpcsmc_cli", "simulate", "paper", "-c", "hybrid", "--json",
                               "--out", str(out)], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=300)
        assert proc.returncode == 0, proc.stderr
        backends.append(json.loads(proc.stdout)["timing"]["mpc_backend"])
        hashes.append(_traj_hash(out))
    assert backends == ["c", "numpy"]
    assert hashes[0] == hashes[1]
    libs = list((tmp_path / "cold" / "mpcsmc" / "cmpc").glob("mpc-c-*.so"))
    assert len(libs) == 1
    assert not (tmp_path / "none").exists()  # no compiler: nothing written
    after = {p for p in package.rglob("*") if "__pycache__" not in p.parts}
    assert after - before == set()


def test_the_library_path_depends_on_the_source_and_compiler(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    a = mpc_c.library_path(["cc"], "/x/libnp.so", "/x/libsp.so")
    assert a.parent == tmp_path / "mpcsmc" / "cmpc"
    assert a != mpc_c.library_path(["cc", "-m64"], "/x/libnp.so", "/x/libsp.so")
    assert a != mpc_c.library_path(["cc"], "/y/libnp.so", "/x/libsp.so")


def test_a_failed_self_check_leaves_the_core_on_numpy(monkeypatch):
    """The loaded library is checked against numpy on the run's own QP before it is used; a mismatch (say a
    BLAS other than the one numpy calls) leaves the core on the numpy path, with no other effect."""
    sc = load_scenario("paper", ["simulation.T=0.5"])
    ref = sample_reference(sc.reference, sc.simulation.Ts, sc.n_steps + sc.mpc.Np + 1)
    assert MPCCore(sc, ref).backend() == "c"
    monkeypatch.setattr(mpc_c, "self_check", lambda *args: False)
    assert MPCCore(sc, ref).backend() == "numpy"
    assert simulate(sc, "hybrid").timing["mpc_backend"] == "numpy"
