"""The preview-optimal bound through Clarabel directly (issue 11, item 6) against the CVXPY path it replaced.

:func:`preview_optimal_bound_cvxpy` is the v0.1 formulation (CVXPY variables
θ, ω, i, u, rebuilt at every iteration) and serves as the independent
formulation here; the QP data of :class:`TangentQP` is checked against the
forward-Euler recursion written out again in this file.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mpcsmc_cli.analysis.bound import (
    BoundProblem,
    ClarabelTangentQP,
    CvxpyTangentQP,
    TangentQP,
    euler_rollout,
    preview_optimal_bound,
    preview_optimal_bound_cvxpy,
)
from mpcsmc_cli.plant import friction, friction_slope_at
from mpcsmc_cli.scenario import load_scenario

METRICS = ("ISE", "IAE", "ITAE")


def plain_euler(x0, u, d, p, Ts):
    """x_0..x_N of the forward-Euler motor, one scalar step at a time (v0.1's euler_rollout, written again)."""
    X = np.empty((len(u) + 1, 3))
    th, w, i = (float(v) for v in x0)
    X[0] = th, w, i
    for k in range(len(u)):
        dw = (p.K * i - p.b * w - p.friction_coulomb * float(np.tanh(p.friction_slope * w)) + d[k]) / p.J
        di = (u[k] - p.R * i - p.K * w) / p.L
        th, w, i = th + Ts * w, w + Ts * dw, i + Ts * di
        X[k + 1] = th, w, i
    return X


def test_euler_rollout_is_the_plain_recursion_bit_for_bit():
    sc = load_scenario("paper", ["simulation.T=5"])
    p, Ts, N = sc.plant, sc.simulation.Ts, sc.n_steps
    rng = np.random.default_rng(3)
    u = rng.uniform(-24.0, 24.0, N)
    d = 0.5 * np.sin(3.0 * np.arange(N) * Ts)
    x0 = np.array([0.3, -1.0, 0.2])
    assert np.array_equal(euler_rollout(x0, u, d, p, Ts), plain_euler(x0, u, d, p, Ts))


def test_tangent_qp_data_is_the_euler_model_and_the_ise():
    # Along any nonlinear Euler trajectory, the tangent taken about its own speeds is exact, so the
    # trajectory satisfies every equality row; the objective is then the ISE (+ the proximal term).
    sc = load_scenario("authority", ["simulation.T=0.5"])
    prob = BoundProblem.of(sc)
    p, Ts, N = prob.p, prob.Ts, prob.N
    rng = np.random.default_rng(7)
    u = rng.uniform(-prob.u_max, prob.u_max, N)
    X = plain_euler(prob.x0, u, prob.d, p, Ts)
    w = X[:-1, 1]
    qp = TangentQP(prob)
    indices, indptr = qp.A.indices.copy(), qp.A.indptr.copy()
    slope = friction_slope_at(w, p)
    w_bar = w + rng.normal(0.0, 0.1, N)  # the proximal centre need not be the trajectory
    mu = 0.3
    qp.set_tangent(slope, friction(w, p) - slope * w, mu, w_bar)
    z = np.empty(4 * N + 3)
    z[qp.error] = prob.r - X[:-1, 0]
    z[qp.omega], z[qp.current], z[qp.u] = w, X[:-1, 2], u
    z[qp.theta_end], z[4 * N + 1], z[4 * N + 2] = X[-1]
    residual = qp.A @ z - qp.b
    assert np.abs(residual[:qp.m_eq]).max() < 1e-12 * max(1.0, np.abs(X).max())
    assert np.all(residual[qp.m_eq:] <= 1e-12)  # the box: u_k − u_max ≤ 0, −u_k − u_max ≤ 0
    e = prob.r - X[:-1, 0]
    ise = Ts * float(e @ e)
    objective = 0.5 * z @ (qp.P @ z) + qp.q @ z
    assert objective == pytest.approx(ise + mu * Ts * float((w - w_bar) @ (w - w_bar)) - mu * Ts * float(w_bar @ w_bar),
                                      rel=1e-12)
    assert qp.tracking(z) == pytest.approx(ise, rel=1e-12)
    # only values changed: the pattern Clarabel's in-place update relies on
    assert np.array_equal(qp.A.indices, indices) and np.array_equal(qp.A.indptr, indptr)
    assert qp.P.nnz == 2 * N


def test_updated_clarabel_solver_solves_the_same_qp_as_cvxpy():
    # After a first solve with other data (so the in-place update path runs, P and q included),
    # the Clarabel QP and the CVXPY QP of the same tangent and proximal weight agree.
    sc = load_scenario("paper", ["simulation.T=2"])
    prob = BoundProblem.of(sc)
    p, N = prob.p, prob.N
    w0 = euler_rollout(prob.x0, np.zeros(N), prob.d, p, prob.Ts)[:-1, 1]
    direct, cvx = ClarabelTangentQP(prob), CvxpyTangentQP(prob)
    s0 = friction_slope_at(w0, p)
    direct.solve(s0, friction(w0, p) - s0 * w0, 0.0, w0, coarse=True)
    w1 = 3.0 * np.sin(np.arange(N) * prob.Ts)
    s1 = friction_slope_at(w1, p)
    args = (s1, friction(w1, p) - s1 * w1, 0.1, w1)
    st_d, om_d, u_d, tr_d = direct.solve(*args)
    st_c, om_c, u_c, tr_c = cvx.solve(*args)
    assert st_d == st_c == "optimal"
    assert direct.solves == {"coarse": 1, "precise": 1}
    assert tr_d == pytest.approx(tr_c, rel=1e-6)
    # both solve to Clarabel's default tolerance (1e-8); the speeds agree far within the bound's tol (1e-6)
    assert np.abs(om_d - om_c).max() < 1e-6 * max(1.0, np.abs(om_c).max())


@pytest.mark.parametrize("name, overrides", [("paper", ["simulation.T=3"]), ("paper", ["simulation.T=10"])])
def test_direct_bound_equals_the_cvxpy_bound_on_the_paper(name, overrides):
    sc = load_scenario(name, overrides)
    direct, reference = preview_optimal_bound(sc), preview_optimal_bound_cvxpy(sc)
    assert direct["converged"] and reference["converged"]
    for m in METRICS:
        assert direct[m] == pytest.approx(reference[m], rel=1e-6), m
    assert direct["ISE_qp"] == pytest.approx(reference["ISE_qp"], rel=1e-6)
    assert abs(direct["iterations"] - reference["iterations"]) <= 2  # the same iteration, up to where tol falls
    np.testing.assert_allclose(direct["theta"], reference["theta"], rtol=0, atol=1e-5)


def test_direct_bound_equals_the_cvxpy_bound_on_authority():
    # With enough authority the optimum tracks exactly after the start-up transient, so the true
    # IAE and ITAE are the transient's; what either solver adds is its own tolerance noise in the
    # tail (|e| ~ 1e-5 there), summed over 1000 samples and, for ITAE, weighted by t up to 10 s.
    # Measured: v0.1's own IAE and ITAE move by 4e-4 and 1.5e-2 (relative) when only Clarabel's
    # tolerances are tightened from 1e-8 to 1e-12; its ISE by 7e-7. Hence the tolerances below.
    sc = load_scenario("authority")
    direct, reference = preview_optimal_bound(sc), preview_optimal_bound_cvxpy(sc)
    assert direct["converged"] and reference["converged"]
    assert direct["ISE"] == pytest.approx(reference["ISE"], rel=1e-6)
    assert direct["IAE"] == pytest.approx(reference["IAE"], rel=1e-3)
    assert direct["ITAE"] == pytest.approx(reference["ITAE"], rel=2e-2)
    # the transient, where the bound is decided, agrees far more closely than the tail noise
    t = np.array(direct["t"])
    early = t < 0.5
    e_d = np.array(direct["r"]) - np.array(direct["theta"])
    e_c = np.array(reference["r"]) - np.array(reference["theta"])
    assert 0.01 * np.abs(e_d[early]).sum() == pytest.approx(0.01 * np.abs(e_c[early]).sum(), rel=1e-5)


def test_stalling_iteration_gives_the_cvxpy_result(monkeypatch):
    # the step held against the disturbance runs the proximal (damped) path, so P and q are updated
    weights = []
    set_tangent = TangentQP.set_tangent

    def recording(self, slope, offset, mu, omega_bar):
        weights.append(mu)
        return set_tangent(self, slope, offset, mu, omega_bar)

    monkeypatch.setattr(TangentQP, "set_tangent", recording)
    # (with step_value = 1 this iteration converges undamped, slowly; with 2 it stalls and is damped)
    sc = load_scenario("paper", ["reference.kind=step", "reference.step_value=2", "simulation.T=3"])
    direct, reference = preview_optimal_bound(sc), preview_optimal_bound_cvxpy(sc)
    assert max(weights) > 0.0 and weights[-1] == 0.0  # damped, then confirmed undamped
    assert direct["converged"] and reference["converged"]
    # once the step is reached the error is near zero and IAE, ITAE sum solver noise there (as on
    # authority); measured 7e-8, 5e-6, 2e-5
    assert direct["ISE"] == pytest.approx(reference["ISE"], rel=1e-6)
    assert direct["IAE"] == pytest.approx(reference["IAE"], rel=1e-4)
    assert direct["ITAE"] == pytest.approx(reference["ITAE"], rel=1e-4)


def test_progress_reports_every_iteration():
    sc = load_scenario("paper", ["simulation.T=2"])
    calls = []
    b = preview_optimal_bound(sc, progress=lambda it, most, change: calls.append((it, most, change)))
    assert [c[0] for c in calls] == list(range(1, b["iterations"] + 1))
    assert all(c[1] == 50 for c in calls)
    assert [c[2] for c in calls] == b["changes"]
    assert b["converged"] and calls[-1][2] < 1e-6


def test_result_shape_is_unchanged():
    # the keys v0.1 returned (analyze --json, report, checks read them)
    sc = load_scenario("authority", ["simulation.T=1"])
    b = preview_optimal_bound(sc)
    assert set(b) == {"ISE", "IAE", "ITAE", "ISE_qp", "best_iteration", "changes", "ISE_history",
                      "proximal_weight", "iterations", "final_change", "converged", "status", "solve_s",
                      "N", "Ts", "t", "r", "theta", "omega", "current", "u"}
    assert b["status"] == "optimal" and len(b["solve_s"]) == b["iterations"]
    assert all(math.isfinite(b[m]) for m in METRICS)


def test_speed_mode_bound_equals_the_cvxpy_bound():
    # reference.quantity = "speed": the tracking term is on ω (r in rad/s)
    sc = load_scenario("paper", ["reference.quantity=speed", "simulation.T=3"])
    direct, reference = preview_optimal_bound(sc), preview_optimal_bound_cvxpy(sc)
    assert direct["converged"] and reference["converged"]
    for m in METRICS:
        assert direct[m] == pytest.approx(reference[m], rel=1e-6), m
    e = np.array(direct["r"]) - np.array(direct["omega"])
    assert direct["ISE"] == pytest.approx(sc.simulation.Ts * float(e @ e), rel=1e-12)


def test_speed_step_with_a_large_box_is_no_worse_than_cvxpy():
    # ctms-speed (u_max = 1e5 V, Ts = 1 ms): through CVXPY, Clarabel stops at |u| < 900 V with an
    # ISE 4x higher (also at tolerance 1e-12); the direct QP finds inputs that do better. Both are
    # re-simulated on the nonlinear model, so the lower one is the better (achievable) bound.
    sc = load_scenario("ctms-speed", ["simulation.T=0.5"])
    direct, reference = preview_optimal_bound(sc), preview_optimal_bound_cvxpy(sc)
    assert direct["converged"]
    assert np.abs(direct["u"]).max() <= sc.actuator.u_max
    assert direct["ISE"] <= reference["ISE"] * (1 + 1e-9)
    X = plain_euler(sc.simulation.x0, np.array(direct["u"]), np.zeros(sc.n_steps), sc.plant, sc.simulation.Ts)
    e = np.array(direct["r"]) - X[:-1, 1]
    assert direct["ISE"] == pytest.approx(sc.simulation.Ts * float(e @ e), rel=1e-9)


def test_warm_up_reaches_the_same_bound_in_fewer_solves(monkeypatch):
    # The warm-up (continuation in the friction's slope) only changes where the iteration starts: the bound
    # is the plain iteration's fixed point. Measured on paper, T = 10 s: 8 solves against 16, ISE equal to
    # 2e-16, IAE and ITAE to 1e-12 (relative).
    import mpcsmc_cli.analysis.bound as bound

    sc = load_scenario("paper")
    warm = preview_optimal_bound(sc)
    monkeypatch.setattr(bound, "WARMUP_SLOPES", ())
    plain = preview_optimal_bound(sc)
    assert warm["converged"] and plain["converged"]
    assert warm["iterations"] < plain["iterations"]
    for m in METRICS:
        assert warm[m] == pytest.approx(plain[m], rel=1e-9), m
    assert len(warm["changes"]) == len(warm["ISE_history"]) == len(warm["solve_s"]) == warm["iterations"]
    assert warm["best_iteration"] == warm["iterations"]  # the converged iterate, never a warm-up one


def test_no_warm_up_without_friction(monkeypatch):
    # friction_coulomb = 0: the problem is linear, the first tangent QP its answer; a warm-up would only add solves
    calls = []
    solve = ClarabelTangentQP.solve

    def recording(self, slope, offset, mu, omega_bar, coarse=False):
        calls.append(coarse)
        return solve(self, slope, offset, mu, omega_bar, coarse=coarse)

    monkeypatch.setattr(ClarabelTangentQP, "solve", recording)
    b = preview_optimal_bound(load_scenario("paper", ["plant.friction_coulomb=0", "simulation.T=2"]))
    assert b["converged"] and b["iterations"] == len(calls) == 2  # the answer, then its confirmation
