"""The MPC: its prediction model, its QP against independent solves, LQR limits,
failure fallbacks, and the outside check on `mpcsmc simulate -c mpc`.

Sources: paper-notes items 3-5 (the QP), the paper §3.1 (A_d = I + A Ts,
B_d = B Ts, Np = 20, Nc = 10, Q, R); the independent QP of tests/independent.py
(bounded least squares, scipy) and an independent CVXPY formulation with
explicit states; the discrete LQR gain from scipy's Riccati solvers; the
issue's outside-check tolerances (1e-3 V on u_mpc, 1e-4 on metrics).
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are
from typer.testing import CliRunner

sys.path.insert(0, str(Path(__file__).parent))
import independent as ind  # noqa: E402

from mpcsmc_cli.cli import app  # noqa: E402
from mpcsmc_cli.controllers.mpc import MPCCore, prediction_model  # noqa: E402
from mpcsmc_cli.plant import dynamics  # noqa: E402
from mpcsmc_cli.reference import sample_reference  # noqa: E402
from mpcsmc_cli.scenario import load_scenario  # noqa: E402
from mpcsmc_cli.simulation import simulate  # noqa: E402

# states (θ, ω, i) and sample indices: near rest, moving, saturating the box, far from r
CASES = [
    (0, (0.0, 0.0, 0.0)),
    (37, (0.4, 1.0, 2.0)),
    (150, (-3.0, 5.0, -10.0)),
    (420, (8.0, -2.0, 15.0)),
    (777, (-12.0, 0.3, -0.5)),
    (3, (-200.0, 0.0, 0.0)),  # box active on moves 0-6 and 9, free on 7-8 (K = 0.01, output)
    (5, (0.0, 0.0, -40.0)),  # box active on moves 0-6 and 9, free on 7-8 (K = 0.5, output)
]


def core_for(overrides, n=1000):
    sc = load_scenario("paper", list(overrides))
    ref = sample_reference(sc.reference, sc.simulation.Ts, n + sc.mpc.Np + 1)
    return sc, MPCCore(sc, ref)


@pytest.mark.parametrize("x", [c[1] for c in CASES])
@pytest.mark.parametrize("K", [0.01, 0.5])
def test_prediction_model_is_one_euler_step_at_the_measured_state(x, K):
    # notes item 4: with c = Ts (f(x_k,0,0) − A x_k), A_d x_k + B_d u + c = x_k + Ts f(x_k, u, 0) exactly
    sc = load_scenario("paper", [f"plant.K={K}"])
    Ad, Bd, c = prediction_model(np.array(x), sc.plant, sc.mpc, 0.01)
    for u in (0.0, 7.0, -24.0):
        lhs = Ad @ np.array(x) + Bd[:, 0] * u + c
        rhs = np.array(x) + 0.01 * dynamics(0.0, x, u, 0.0, sc.plant)
        np.testing.assert_allclose(lhs, rhs, rtol=1e-12, atol=1e-12)
    # "constant": the paper's printed A (no friction), c = 0
    sc_c = load_scenario("paper", [f"plant.K={K}", "mpc.linearization=constant"])
    Ad_c, Bd_c, c_c = prediction_model(np.array(x), sc_c.plant, sc_c.mpc, 0.01)
    p = sc.plant
    A_printed = np.array([[0, 1, 0], [0, -p.b / p.J, p.K / p.J], [0, -p.K / p.L, -p.R / p.L]])
    np.testing.assert_allclose(Ad_c, np.eye(3) + 0.01 * A_printed, rtol=1e-14)
    np.testing.assert_allclose(c_c, 0.0)


@pytest.mark.parametrize("solver", ["fast", "cvxpy"])
@pytest.mark.parametrize("tracking", ["output", "state"])
@pytest.mark.parametrize("linearization", ["online", "constant"])
@pytest.mark.parametrize("K", [0.01, 0.5])
def test_qp_moves_equal_the_independent_solve(solver, tracking, linearization, K):
    sc, core = core_for([f"plant.K={K}", f"mpc.tracking={tracking}", f"mpc.solver={solver}",
                         f"mpc.linearization={linearization}"])
    P = ind.params(K=K, linearization=linearization)
    active = 0
    for k, x in CASES:
        U = core.solve_moves(k, x)
        U_ind = ind.mpc_solve(np.array(x), 0.01 * k, P, tracking)
        active += int(np.any(np.abs(U_ind) >= 24.0 - 1e-9))
        # exact solvers on both sides; Clarabel's default tolerances ~1e-8 relative
        tol = 1e-7 if solver == "fast" else 1e-4
        np.testing.assert_allclose(U, U_ind, atol=tol * 24.0, rtol=0)
        assert np.all(np.abs(U) <= 24.0 + 1e-9)
        # optimality: mpcsmc's moves cost no more than the independent optimum (relative 1e-8)
        J_ind = ind.mpc_cost(U_ind, np.array(x), 0.01 * k, P, tracking)
        assert ind.mpc_cost(np.clip(U, -24, 24), np.array(x), 0.01 * k, P, tracking) <= J_ind * (1 + 1e-8) + 1e-10
    assert active >= 1  # the box is active in at least one case


@pytest.mark.parametrize("tracking", ["output", "state"])
@pytest.mark.parametrize("u_max", [24.0, 2.0])
@pytest.mark.parametrize("K", [0.01, 0.5])
def test_fast_solver_over_random_states(tracking, u_max, K):
    # 60 seeded random states over four orders of magnitude, one core (so the warm starts of the
    # active-set solver carry over between unrelated states): all equal the independent solve.
    rng = np.random.default_rng(20261214)
    sc, core = core_for([f"plant.K={K}", f"mpc.tracking={tracking}", f"actuator.u_max={u_max}"])
    P = ind.params(K=K, u_max=u_max)
    worst = 0.0
    for _ in range(60):
        k = int(rng.integers(0, 1000))
        x = rng.normal(0.0, [10.0, 5.0, 10.0]) * rng.choice([0.01, 0.3, 1.0, 5.0])
        U = core.solve_moves(k, x)
        worst = max(worst, float(np.max(np.abs(U - ind.mpc_solve(x, 0.01 * k, P, tracking)))))
    assert worst < 1e-6  # measured: < 3e-8 V
    assert core.active_set_fallbacks == 0


@pytest.mark.parametrize("tracking", ["output", "state"])
def test_independent_solvers_agree_with_each_other(tracking):
    # guard on the reference itself: the bounded least squares equals the explicit-state CVXPY QP
    P = ind.params(K=0.5)
    for k, x in CASES[:3]:
        a = ind.mpc_solve(np.array(x), 0.01 * k, P, tracking)
        b = ind.mpc_solve_cvxpy(np.array(x), 0.01 * k, P, tracking)
        np.testing.assert_allclose(a, b, atol=1e-5)


def _lqr_gain(Ad, Bd, Q, R):
    P = solve_discrete_are(Ad, Bd, Q, R)
    return np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)


def _finite_horizon_gain(Ad, Bd, Q, R, N):
    # cost Σ_{i=1..N} x_iᵀ Q x_i + Σ_{j<N} R u_j²: backward Riccati from P_N = Q
    P = Q.copy()
    for _ in range(N):
        Kg = np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)
        P = Q + Ad.T @ P @ (Ad - Bd @ Kg)
    return Kg


def _linear_plant(p, with_friction):
    damping = p.b + (p.friction_coulomb * p.friction_slope if with_friction else 0.0)
    A = np.array([[0, 1, 0], [0, -damping / p.J, p.K / p.J], [0, -p.K / p.L, -p.R / p.L]])
    return np.eye(3) + 0.01 * A, np.array([[0.0], [0.0], [0.01 / p.L]])


UNCONSTRAINED = ["actuator.u_max=1e9", 'reference.kind="step"', "reference.step_value=0.0"]
STATES_W0 = [(1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (-2.0, 0.0, 3.0)]  # ω = 0: the online model has c = 0


@pytest.mark.parametrize("linearization", ["constant", "online"])
def test_unconstrained_long_horizon_mpc_is_the_discrete_lqr_gain(linearization):
    # With r = 0 (so x_ref = 0, i_ref = 0), no active bounds, state tracking Q = diag(100,10,1), R = 0.1,
    # and Np = Nc = 400, the first move is u = −K_lqr x (infinite-horizon DARE gain) to within the
    # truncation error of the horizon (closed-loop spectral radius 0.969-0.974 for K = 0.5: 0.97^400 ~ 1e-5,
    # and the gain converges quadratically in it). Ad/Bd written out here from the printed A (+ friction slope
    # f_nl'(0) = 0.2*5 = 1 for "online" at ω = 0).
    N = 400
    sc, core = core_for(["plant.K=0.5", "mpc.tracking=state", f"mpc.Np={N}", f"mpc.Nc={N}",
                         f"mpc.linearization={linearization}", *UNCONSTRAINED], n=2)
    Ad, Bd = _linear_plant(sc.plant, linearization == "online")
    Kl = _lqr_gain(Ad, Bd, np.diag([100.0, 10.0, 1.0]), np.array([[0.1]]))
    for x in STATES_W0:
        u = core.solve_moves(0, x)[0]
        assert u == pytest.approx(-(Kl @ np.array(x))[0], rel=1e-6)


@pytest.mark.parametrize("N", [1, 5, 20])
@pytest.mark.parametrize("K", [0.01, 0.5])
def test_unconstrained_mpc_with_nc_equal_np_is_the_finite_horizon_lqr_gain(N, K):
    # Exact for every horizon: Np = Nc = N is the N-step LQR problem with terminal weight Q.
    sc, core = core_for([f"plant.K={K}", "mpc.tracking=state", f"mpc.Np={N}", f"mpc.Nc={N}",
                         "mpc.linearization=constant", *UNCONSTRAINED], n=2)
    Ad, Bd = _linear_plant(sc.plant, False)
    Kn = _finite_horizon_gain(Ad, Bd, np.diag([100.0, 10.0, 1.0]), np.array([[0.1]]), N)
    for x in STATES_W0 + [(0.5, 2.0, -1.0)]:
        u = core.solve_moves(0, x)[0]
        assert u == pytest.approx(-(Kn @ np.array(x))[0], rel=1e-9, abs=1e-12)


def test_failed_solves_fall_back_to_the_previous_plan_then_to_smc():
    # fail_every = 3: solves 3, 6, 9, ... are declared failed; a failure applies the previous plan
    # shifted by one sample (its move 1), and is counted.
    sc, core = core_for(["mpc.tracking=output", "mpc.fail_every=3"])
    x1, x2 = (0.0, 0.0, 0.0), (0.1, 0.5, 1.0)
    u1, fb1, _ = core.step(0, x1)
    u2, fb2, _ = core.step(1, x2)
    u3, fb3, _ = core.step(2, x2)
    U2 = ind.mpc_solve(np.array(x2), 0.01, ind.PAPER)
    assert (fb1, fb2, fb3) == (False, False, True)
    assert u2 == pytest.approx(U2[0], abs=1e-7)
    assert u3 == pytest.approx(U2[1], abs=1e-7)
    assert core.fallbacks == 1
    # fail_every = 1: no plan ever; the mpc controller applies the SMC law alone, every sample counted
    sc = load_scenario("paper", ["mpc.fail_every=1", "simulation.T=0.5", "disturbance.noise_std=0"])
    res = simulate(sc, "mpc")
    assert res.metrics["mpc_fallbacks"] == 50
    ref_smc = simulate(sc, "smc")
    np.testing.assert_allclose(res.trajectory["u"], ref_smc.trajectory["u"], rtol=1e-12, atol=1e-12)


# --- the outside check: `mpcsmc simulate -c mpc --set mpc.tracking=output` ---


def _read_csv(path):
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


@pytest.fixture(scope="module", params=[0.01, 0.5], ids=["K=0.01", "K=0.5"])
def mpc_run(request, tmp_path_factory):
    K = request.param
    out = tmp_path_factory.mktemp("mpc") / "run"
    args = ["simulate", "paper", "--controller", "mpc", "--set", "mpc.tracking=output",
            "--set", "disturbance.noise_std=0", "--set", f"plant.K={K}", "--out", str(out), "--json"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    return K, _read_csv(out / "trajectory.csv"), json.loads((out / "metrics.json").read_text())


def test_outside_check_u_mpc_at_its_own_states_equals_the_independent_qp(mpc_run):
    K, traj, _ = mpc_run
    P = ind.params(K=K)
    n = len(traj["t"])
    assert n == 1000
    U0 = np.array([ind.mpc_solve(np.array([traj["theta"][k], traj["omega"][k], traj["current"][k]]),
                                 traj["t"][k], P)[0] for k in range(n)])
    diff = np.abs(traj["u_mpc"] - U0)
    assert diff.max() <= 1e-3  # outside-check tolerance (measured: ~1e-9 V)
    # a second, explicit-state CVXPY solve at every 50th row
    for k in range(0, n, 50):
        x = np.array([traj["theta"][k], traj["omega"][k], traj["current"][k]])
        assert traj["u_mpc"][k] == pytest.approx(ind.mpc_solve_cvxpy(x, traj["t"][k], P)[0], abs=1e-3)
    # the row's t is t_k = k Ts and u = u_mpc (the MPC alone, within the box)
    np.testing.assert_allclose(traj["t"], 0.01 * np.arange(n), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(traj["u"], traj["u_mpc"])


def test_outside_check_mpc_closed_loop_metrics_equal_the_independent_loop(mpc_run):
    K, traj, summary = mpc_run
    ref = ind.run("mpc", ind.params(K=K))
    for m in ("ISE", "IAE", "ITAE"):
        assert summary["metrics"][m] == pytest.approx(ref["metrics"][m], rel=1e-4)
    assert summary["metrics"]["mpc_fallbacks"] == 0
    np.testing.assert_allclose(traj["theta"], ref["x"][:, 0], atol=1e-6)
