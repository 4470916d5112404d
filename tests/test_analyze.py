"""Tests of ``mpcsmc analyze`` (issue 4) against independent computations written here.

Every expected number is either analytic (stated where it is used), from the
paper (Kien 2025; the project's paper notes (shared/paper-notes.md, outside the repository)), or recomputed in this file by
a different route than the library's: numeric differentiation instead of the
chain rule, single shooting with an adjoint gradient and L-BFGS-B instead of
the sparse CVXPY QP, hand-stacked MPC prediction matrices instead of
``CondensedQP``, brentq on the frequency response instead of python-control,
polynomial roots instead of state-space eigenvalues.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from scipy.optimize import brentq, minimize
from scipy.signal import ss2tf

from mpcsmc_cli.analysis import analyze, preview_optimal_bound
from mpcsmc_cli.analysis.records import Analysis
from mpcsmc_cli.scenario import load_scenario
from mpcsmc_cli.simulation import simulate
from forked_cli import run_mpcsmc  # noqa: E402


@pytest.fixture(scope="module")
def paper():
    return load_scenario("paper")


@pytest.fixture(scope="module")
def paper_analysis(paper):
    return analyze(paper, bound=True, short_sim=True).to_json()


@pytest.fixture(scope="module")
def authority_analysis():
    return analyze(load_scenario("authority"), bound=False, short_sim=False).to_json()


def c(pair):
    return complex(pair[0], pair[1])


def sorted_c(z):
    z = np.asarray(z, dtype=complex)
    return z[np.lexsort((z.imag, z.real))]


def rest_matrices(p, Ts):
    """Plant linearised at rest, written out by hand: f_nl'(0) = c a."""
    bp = p.b + p.friction_coulomb * p.friction_slope
    A = np.array([[0.0, 1.0, 0.0], [0.0, -bp / p.J, p.K / p.J], [0.0, -p.K / p.L, -p.R / p.L]])
    B = np.array([0.0, 0.0, 1.0 / p.L])
    return A, B, np.eye(3) + Ts * A, Ts * B


# ---------------------------------------------------------------------------
# Contract
# ---------------------------------------------------------------------------


def test_result_is_json_with_the_contract_keys(paper_analysis, paper):
    a = paper_analysis
    text = json.dumps(a, allow_nan=False)  # JSON-able, no NaN/inf left
    assert json.loads(text) == a
    for key in ("model", "sliding_surface", "feasibility", "bound", "margins", "mpc", "bode", "poles", "checks"):
        assert key in a
    assert {"surface", "eigenvalues", "stable"} <= set(a["sliding_surface"])
    assert {"peak_voltage", "peak_current", "u_max", "feasible", "fraction_over", "t", "u_required",
            "i_required"} <= set(a["feasibility"])
    assert {"ISE", "IAE", "ITAE", "iterations", "final_change", "t", "theta", "u"} <= set(a["bound"])
    assert {"gm", "pm", "wcg", "wcp"} <= set(a["margins"]["pid"])
    for name in ("plant", "pid_loop"):
        assert {"omega", "mag_db", "phase_deg"} <= set(a["bode"][name])
        assert len(a["bode"][name]["omega"]) == len(a["bode"][name]["mag_db"]) == len(a["bode"][name]["phase_deg"])
    assert {"plant_rest", "plant_peak", "mpc_closed_loop", "sliding_surface"} <= set(a["poles"])
    N = paper.n_steps
    assert len(a["feasibility"]["t"]) == len(a["feasibility"]["u_required"]) == N
    assert len(a["bound"]["t"]) == len(a["bound"]["theta"]) == len(a["bound"]["u"]) == N
    assert a["checks"] and all(set(ch) == {"name", "status", "detail"} for ch in a["checks"])
    assert all(ch["status"] in ("pass", "warn", "fail", "info") and ch["detail"] for ch in a["checks"])


def test_no_bound_gives_null(authority_analysis):
    assert authority_analysis["bound"] is None
    assert authority_analysis["short_sim"] is None
    assert not any("bound" in ch["name"] or "MPC solve" in ch["name"] for ch in authority_analysis["checks"])


# ---------------------------------------------------------------------------
# Model
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["paper", "authority"])
def test_model_poles_continuous_euler_zoh(name, paper_analysis, authority_analysis):
    a = paper_analysis if name == "paper" else authority_analysis
    sc = load_scenario(name)
    p, Ts = sc.plant, sc.simulation.Ts
    for where, omega in (("rest", 0.0), ("peak", 11.0)):  # peak |ṙ| = 10·0.5 + 5·1.2 = 11 at t = 0 (analytic)
        bp = p.b + p.friction_coulomb * p.friction_slope * (1 - math.tanh(p.friction_slope * omega) ** 2)
        # det(sI − A) = s [(s + b'/J)(s + R/L) + K²/(J L)]  (analytic)
        poly = np.polymul([1.0, 0.0], np.polyadd(np.polymul([1, bp / p.J], [1, p.R / p.L]), [p.K**2 / (p.J * p.L)]))
        expected = sorted_c(np.roots(poly))
        m = a["model"][where]
        assert m["operating_point"][1] == pytest.approx(omega)
        got = sorted_c([c(z) for z in m["poles"]])
        np.testing.assert_allclose(got, expected, atol=1e-9 * max(1, abs(expected).max()))
        # forward Euler maps p -> 1 + p Ts, ZOH maps p -> exp(p Ts)  (analytic)
        np.testing.assert_allclose(sorted_c([c(z) for z in m["poles_euler"]]), sorted_c(1 + expected * Ts), atol=1e-9)
        np.testing.assert_allclose(sorted_c([c(z) for z in m["poles_zoh"]]), sorted_c(np.exp(expected * Ts)), atol=1e-9)
        # ω/u at s = 0: K / (R b' + K²)  (analytic)
        assert m["dc_gain_speed"] == pytest.approx(p.K / (p.R * bp + p.K**2), rel=1e-9)
        assert m["dc_gain_theta"] is None  # infinite (integrator), JSON null


# ---------------------------------------------------------------------------
# Sliding surface
# ---------------------------------------------------------------------------


def test_paper_sliding_surface_eigenvalues(paper_analysis):
    # roots of λ3 p² + λ2 p + λ1 with λ = [5, 3, 1] (paper §3.2): −3/2 ± j √(5 − 9/4) = −1.5 ± 1.6583j
    s = paper_analysis["sliding_surface"]
    assert s["surface"] == "error-derivatives"
    assert s["stable"] is True
    got = sorted_c([c(z) for z in s["eigenvalues"]])
    np.testing.assert_allclose(got, [-1.5 - 1j * math.sqrt(11) / 2, -1.5 + 1j * math.sqrt(11) / 2], atol=1e-9)
    assert abs(got[1].imag - 1.658) < 5e-4
    # the equivalent-control cross-check agrees
    np.testing.assert_allclose(sorted_c([c(z) for z in s["eigenvalues_equivalent_control"]]), got, atol=1e-6)
    assert paper_analysis["poles"]["sliding_surface"] == s["eigenvalues"]


def test_paper_literal_surface_is_unstable():
    sc = load_scenario("paper", ["smc.surface=paper-literal"])
    a = analyze(sc, bound=False, short_sim=False).to_json()
    s = a["sliding_surface"]
    assert s["surface"] == "paper-literal" and s["stable"] is False
    # Independent: on s = λ1 e + λ2 ė + λ3 i = 0 with r = 0, i = (λ1 θ + λ2 ω)/λ3; the (θ, ω)
    # dynamics of the plant at rest are then θ̇ = ω, J ω̇ = K i − b' ω (paper-notes item 1).
    p = sc.plant
    l1, l2, l3 = sc.smc.lam
    bp = p.b + p.friction_coulomb * p.friction_slope
    A2 = np.array([[0.0, 1.0], [p.K * l1 / (p.J * l3), (p.K * l2 / l3 - bp) / p.J]])
    expected = sorted_c(np.linalg.eigvals(A2))
    got = sorted_c([c(z) for z in s["eigenvalues"]])
    np.testing.assert_allclose(got, expected, rtol=1e-9)
    assert got.real.max() > 0  # one real root in the right half plane: positive feedback of θ
    assert any(ch["name"] == "sliding surface stable" and ch["status"] == "fail" for ch in a["checks"])


# ---------------------------------------------------------------------------
# Feasibility by flatness
# ---------------------------------------------------------------------------


def independent_required_voltage(sc, dt=1e-4):
    """u(t) along θ = r(t) on a dense grid, all derivatives by numpy.gradient (no chain rule)."""
    p, dist = sc.plant, sc.disturbance
    t = np.arange(0.0, sc.simulation.T, dt)
    r = sum(A * np.sin(w * t) for A, w in zip(sc.reference.amplitudes, sc.reference.frequencies))
    w = np.gradient(r, dt, edge_order=2)
    wd = np.gradient(w, dt, edge_order=2)
    d = dist.amplitude * np.sin(dist.frequency * t)
    i = (p.J * wd + p.b * w + p.friction_coulomb * np.tanh(p.friction_slope * w) - d) / p.K
    u = p.L * np.gradient(i, dt, edge_order=2) + p.R * i + p.K * w
    return t, u, i


@pytest.mark.parametrize("overrides", [[], ["plant.K=0.5"]])
def test_peak_voltage_matches_independent_flatness(overrides):
    sc = load_scenario("paper", overrides)
    from mpcsmc_cli.analysis import feasibility

    f = feasibility(sc)
    t, u, i = independent_required_voltage(sc)
    assert f.peak_voltage == pytest.approx(np.abs(u).max(), rel=0.01)
    assert f.peak_current == pytest.approx(np.abs(i).max(), rel=0.01)
    # fraction of the samples t_k over u_max, from the dense grid decimated to Ts
    step = int(round(sc.simulation.Ts / 1e-4))
    assert f.fraction_over == pytest.approx(np.mean(np.abs(u[::step]) > sc.actuator.u_max), abs=0.01)
    assert f.feasible is bool(np.abs(u).max() <= sc.actuator.u_max)


def test_feasibility_verdicts(paper_analysis, authority_analysis):
    # paper-notes item 8: K = 0.01 cannot follow the reference within 24 V; K = 0.5 can
    assert paper_analysis["feasibility"]["feasible"] is False
    assert paper_analysis["feasibility"]["peak_voltage"] > 10 * 24
    assert authority_analysis["feasibility"]["feasible"] is True
    status = {ch["name"]: ch["status"] for ch in paper_analysis["checks"]}
    assert status["reference feasible within actuator limits"] == "fail"
    status = {ch["name"]: ch["status"] for ch in authority_analysis["checks"]}
    assert status["reference feasible within actuator limits"] == "pass"


# ---------------------------------------------------------------------------
# Preview-optimal bound
# ---------------------------------------------------------------------------


def euler_states(sc, u, d):
    """Nonlinear forward-Euler states x_0..x_{N-1} under u (written out again, plain python)."""
    p, Ts = sc.plant, sc.simulation.Ts
    th, w, i = sc.simulation.x0
    out = np.empty((len(u), 3))
    for k in range(len(u)):
        out[k] = th, w, i
        dw = (p.K * i - p.b * w - p.friction_coulomb * math.tanh(p.friction_slope * w) + d[k]) / p.J
        di = (u[k] - p.R * i - p.K * w) / p.L
        th, w, i = th + Ts * w, w + Ts * dw, i + Ts * di
    return out


def shooting_bound(sc):
    """Independent bound: single shooting on u, adjoint gradient, L-BFGS-B with the box."""
    p, Ts, N, umax = sc.plant, sc.simulation.Ts, sc.n_steps, sc.actuator.u_max
    t = np.arange(N) * Ts
    r = sum(A * np.sin(w * t) for A, w in zip(sc.reference.amplitudes, sc.reference.frequencies))
    d = sc.disturbance.amplitude * np.sin(sc.disturbance.frequency * t)
    J, b, K, R, L, fc, fa = p.J, p.b, p.K, p.R, p.L, p.friction_coulomb, p.friction_slope

    def cost_grad(u):
        X = euler_states(sc, u, d)
        e = r - X[:, 0]
        lam = np.zeros(3)  # ∂cost/∂x_{k+1}
        g = np.empty(N)
        for k in range(N - 1, -1, -1):
            g[k] = lam[2] * Ts / L
            fp = fc * fa * (1 - math.tanh(fa * X[k, 1]) ** 2)
            lam = np.array([lam[0] - 2 * Ts * e[k],
                            Ts * lam[0] + (1 - Ts * (b + fp) / J) * lam[1] - Ts * K / L * lam[2],
                            Ts * K / J * lam[1] + (1 - Ts * R / L) * lam[2]])
        return Ts * float(e @ e), g

    res = minimize(cost_grad, np.zeros(N), jac=True, method="L-BFGS-B", bounds=[(-umax, umax)] * N,
                   options={"maxiter": 5000, "ftol": 1e-14, "gtol": 1e-9})
    e = r - euler_states(sc, res.x, d)[:, 0]
    return {"ISE": Ts * float(e @ e), "IAE": Ts * float(np.abs(e).sum()), "ITAE": Ts * float(t @ np.abs(e))}


def test_bound_matches_independent_shooting(paper_analysis, paper):
    b = paper_analysis["bound"]
    ref = shooting_bound(paper)
    for key in ("ISE", "IAE", "ITAE"):
        assert b[key] == pytest.approx(ref[key], rel=0.02), key
    assert b["converged"] is True and b["iterations"] >= 2 and b["final_change"] < 1e-6


def test_bound_traces_are_the_nonlinear_model_under_u(paper_analysis, paper):
    b = paper_analysis["bound"]
    u = np.array(b["u"])
    assert np.abs(u).max() <= paper.actuator.u_max * (1 + 1e-9)
    t = np.array(b["t"])
    d = paper.disturbance.amplitude * np.sin(paper.disturbance.frequency * t)
    X = euler_states(paper, u, d)
    np.testing.assert_allclose(b["theta"], X[:, 0], rtol=1e-9, atol=1e-9)
    e = np.array(b["r"]) - X[:, 0]
    assert b["ISE"] == pytest.approx(paper.simulation.Ts * float(e @ e), rel=1e-9)
    # the QP's own objective agrees with the nonlinear re-simulation at convergence
    assert b["ISE_qp"] == pytest.approx(b["ISE"], rel=1e-4)


@pytest.mark.parametrize("controller", ["open-loop", "pid", "hybrid"])
def test_no_controller_beats_the_bound(paper_analysis, paper, controller):
    # The bound minimises the ISE over all |u| ≤ u_max input sequences with the deterministic
    # disturbance, so any controller run with noise_std = 0 scores at least as much.
    sc = paper.with_updates(disturbance={"noise_std": 0.0})
    res = simulate(sc, controller)
    assert res.metrics["ISE"] >= paper_analysis["bound"]["ISE"] * (1 - 1e-6)


def test_bound_with_a_stalling_iteration_is_achievable_and_flagged():
    # A step held against the disturbance makes the tanh tangent flip about ω = 0, so the
    # damped (proximal) path of the iteration runs. Whatever the outcome, the reported u must
    # be feasible, its metrics those of the nonlinear model, no worse than any iterate, no
    # worse than u = 0, and the checklist must say whether it converged.
    sc = load_scenario("paper", ["reference.kind=step", "simulation.T=3"])
    b = preview_optimal_bound(sc)
    u = np.array(b["u"])
    assert np.abs(u).max() <= sc.actuator.u_max * (1 + 1e-9)
    d = sc.disturbance.amplitude * np.sin(sc.disturbance.frequency * np.array(b["t"]))
    e = np.array(b["r"]) - euler_states(sc, u, d)[:, 0]
    assert b["ISE"] == pytest.approx(sc.simulation.Ts * float(e @ e), rel=1e-9)
    e0 = np.array(b["r"]) - euler_states(sc, np.zeros_like(u), d)[:, 0]
    assert b["ISE"] <= sc.simulation.Ts * float(e0 @ e0)
    if not b["converged"]:
        assert b["ISE"] <= min(b["ISE_history"]) * (1 + 1e-12)
    from mpcsmc_cli.analysis.checks import model_checks

    a = analyze(sc, bound=False, short_sim=False).to_json()
    a["bound"] = b
    status = {ch.name: ch.status for ch in model_checks(Analysis.from_json(a))}
    assert status["preview-optimal bound converged"] == ("pass" if b["converged"] else "warn")


def test_bound_authority_is_small_and_feasible():
    # With enough authority the bound is limited by the start from rest (ω(0) = 0 against ṙ(0) = 11):
    # far below the paper's plant, and the optimiser must converge.
    sc = load_scenario("authority", ["simulation.T=2"])
    b = preview_optimal_bound(sc)
    assert b["converged"] and b["ISE"] < 1.0
    assert len(b["u"]) == sc.n_steps


# ---------------------------------------------------------------------------
# PID margins and poles
# ---------------------------------------------------------------------------


def pid_loop_response(sc, w):
    p, Ts, q = sc.plant, sc.simulation.Ts, sc.pid
    _, _, Ad, Bd = rest_matrices(p, Ts)
    z = np.exp(1j * w * Ts)
    P = np.linalg.solve(z * np.eye(3) - Ad, Bd)[0]
    C = q.kp + q.ki * Ts * z / (z - 1) + q.kd * (z - 1) / (Ts * z)
    return C * P


def independent_margins(sc):
    Ts = sc.simulation.Ts
    ws = np.logspace(-3, math.log10(0.999 * math.pi / Ts), 20000)
    L = np.array([pid_loop_response(sc, w) for w in ws])
    mag = np.abs(L) - 1
    j = np.flatnonzero(np.diff(np.sign(mag)))
    wcp = [brentq(lambda w: abs(pid_loop_response(sc, w)) - 1, ws[i], ws[i + 1], xtol=1e-13) for i in j]
    pms = [180 + math.degrees(np.angle(pid_loop_response(sc, w))) for w in wcp]
    j = np.flatnonzero(np.diff(np.sign(L.imag)))
    wpc = [brentq(lambda w: pid_loop_response(sc, w).imag, ws[i], ws[i + 1], xtol=1e-13) for i in j]
    neg = [(w, -1 / pid_loop_response(sc, w).real) for w in wpc if pid_loop_response(sc, w).real < 0]
    k = int(np.argmin(np.abs(pms)))
    w_gm, gm = min(neg, key=lambda x: abs(math.log(x[1])))
    return {"gm": gm, "wcg": w_gm, "pm": pms[k], "wcp": wcp[k]}


@pytest.mark.parametrize("name", ["paper", "authority"])
def test_pid_margins_match_independent(name, paper_analysis, authority_analysis):
    a = paper_analysis if name == "paper" else authority_analysis
    sc = load_scenario(name)
    m = a["margins"]["pid"]
    ref = independent_margins(sc)
    for key in ("gm", "pm", "wcg", "wcp"):
        assert m[key] == pytest.approx(ref[key], rel=1e-4), key
    assert m["gm_db"] == pytest.approx(20 * math.log10(ref["gm"]), rel=1e-4)


@pytest.mark.parametrize("name", ["paper", "authority"])
def test_pid_closed_loop_poles_match_polynomial_roots(name, paper_analysis, authority_analysis):
    a = paper_analysis if name == "paper" else authority_analysis
    sc = load_scenario(name)
    Ts, q = sc.simulation.Ts, sc.pid
    _, _, Ad, Bd = rest_matrices(sc.plant, Ts)
    numP, denP = ss2tf(Ad, Bd[:, None], np.array([[1.0, 0.0, 0.0]]), np.zeros((1, 1)))
    # C(z) = [Kp z(z−1) + Ki Ts z² + (Kd/Ts)(z−1)²] / [z(z−1)]
    numC = np.polyadd(np.polyadd(q.kp * np.array([1.0, -1.0, 0.0]), q.ki * Ts * np.array([1.0, 0.0, 0.0])),
                      q.kd / Ts * np.array([1.0, -2.0, 1.0]))
    denC = np.array([1.0, -1.0, 0.0])
    char = np.polyadd(np.polymul(denC, denP), np.polymul(numC, numP[0]))
    expected = sorted_c(np.roots(char))
    got = sorted_c([c(z) for z in a["poles"]["pid_closed_loop"]])
    np.testing.assert_allclose(got, expected, atol=1e-6)
    assert a["margins"]["pid"]["closed_loop_stable"] is bool(np.abs(expected).max() < 1)


# ---------------------------------------------------------------------------
# MPC as linear feedback, hybrid linear part
# ---------------------------------------------------------------------------


def stacked_mpc_gain(sc, Ad, Bd):
    """K with u0 = −K x0 for the unconstrained MPC: prediction matrices stacked by hand."""
    m = sc.mpc
    Np, Nc = m.Np, m.Nc
    w = np.array(m.Q, dtype=float) if m.tracking == "state" else np.array([m.Q[0], 0.0, 0.0])
    Phi = np.vstack([np.linalg.matrix_power(Ad, i) for i in range(1, Np + 1)])
    Gam = np.zeros((3 * Np, Nc))
    for i in range(1, Np + 1):
        for j in range(i):  # x_i = A^i x0 + Σ_j A^{i−1−j} B v_j, v_j = U[min(j, Nc−1)]
            Gam[3 * (i - 1): 3 * i, min(j, Nc - 1)] += np.linalg.matrix_power(Ad, i - 1 - j) @ Bd
    W = np.kron(np.eye(Np), np.diag(w))
    H = Gam.T @ W @ Gam + m.R * np.eye(Nc)
    return np.linalg.solve(H, Gam.T @ W @ Phi)[0]


@pytest.mark.parametrize("name", ["paper", "authority"])
def test_mpc_gain_and_closed_loop_match_independent(name, paper_analysis, authority_analysis):
    a = paper_analysis if name == "paper" else authority_analysis
    sc = load_scenario(name)
    _, _, Ad, Bd = rest_matrices(sc.plant, sc.simulation.Ts)
    K = stacked_mpc_gain(sc, Ad, Bd)
    mr = a["mpc"]["rest"]
    np.testing.assert_allclose(mr["K"], K, rtol=1e-8, atol=1e-12)
    ev = sorted_c(np.linalg.eigvals(Ad - np.outer(Bd, K)))
    np.testing.assert_allclose(sorted_c([c(z) for z in mr["closed_loop_eigenvalues"]]), ev, atol=1e-9)
    assert mr["stable"] is bool(np.abs(ev).max() < 1)
    assert a["poles"]["mpc_closed_loop"] == mr["closed_loop_eigenvalues"]
    assert mr["hessian_pd"] is True and mr["hessian_condition"] >= 1


def test_mpc_gain_is_the_cvxpy_mpc_first_move(paper):
    # Source of truth (CVXPY + Clarabel MPC of the controller): at a small state, with zero
    # targets and the box inactive, the first move is −K x0.
    from mpcsmc_cli.controllers.mpc import CvxpyMPC, state_weights

    _, _, Ad, Bd = rest_matrices(paper.plant, paper.simulation.Ts)
    m = paper.mpc
    mpc = CvxpyMPC(m.Np, m.Nc, state_weights(m), m.R, Bd[:, None], paper.actuator.u_max)
    K = np.array(analyze(paper, bound=False, short_sim=False).to_json()["mpc"]["rest"]["K"])
    for x0 in ([0.3, 0.0, 0.0], [0.0, 0.5, -1.0]):
        U, status = mpc.solve(Ad, np.zeros(3), np.array(x0), np.zeros((m.Np, 3)))
        assert status == "optimal"
        assert U[0] == pytest.approx(-K @ np.array(x0), rel=1e-5, abs=1e-7)


@pytest.mark.parametrize("name", ["paper", "authority"])
def test_hybrid_linear_part_uses_the_smc_law(name, paper_analysis, authority_analysis):
    # Inside the boundary layer the SMC is linear: compare with AdaptiveSMC.control itself at a
    # tiny state (r = 0), where tanh friction is linear to O(x³).
    from mpcsmc_cli.controllers.smc import AdaptiveSMC
    from mpcsmc_cli.reference import ReferenceSamples

    a = paper_analysis if name == "paper" else authority_analysis
    sc = load_scenario(name)
    z = np.zeros(3)
    smc = AdaptiveSMC()
    smc.reset(sc, ReferenceSamples(z, z, z, z, z))
    x = np.array([1e-6, -2e-6, 3e-6])
    u_smc, s, k = smc.control(0, tuple(x))
    assert abs(s) < sc.smc.eta and k == sc.smc.k0
    K_mpc = np.array(a["mpc"]["rest"]["K"])
    K_h = np.array(a["mpc"]["hybrid_linear"]["k0"]["K"])
    alpha = sc.hybrid.alpha
    assert -K_h @ x == pytest.approx(alpha * (-K_mpc @ x) + (1 - alpha) * u_smc, rel=1e-6)
    _, _, Ad, Bd = rest_matrices(sc.plant, sc.simulation.Ts)
    ev = np.linalg.eigvals(Ad - np.outer(Bd, K_h))
    assert a["mpc"]["hybrid_linear"]["k0"]["spectral_radius"] == pytest.approx(np.abs(ev).max(), rel=1e-9)


# ---------------------------------------------------------------------------
# Checks from the short simulation
# ---------------------------------------------------------------------------


def test_simulation_checks_agree_with_a_short_run(paper_analysis, paper):
    status = {ch["name"]: ch["status"] for ch in paper_analysis["checks"]}
    for name in ("sliding surface stable", "MPC nominal closed loop stable (rest)", "PID margins",
                 "MPC Hessian positive definite, well conditioned", "adaptive gain not pinned at k_max",
                 "MPC solve time (wall clock, informational)", "no MPC fallbacks", "preview-optimal bound converged"):
        assert name in status, name
    res = simulate(paper.with_updates(simulation={"T": 2.0}), "hybrid")
    pinned = bool(np.any(res.trajectory["k"] >= paper.smc.k_max))
    assert status["adaptive gain not pinned at k_max"] == ("warn" if pinned else "pass")
    assert status["no MPC fallbacks"] == ("pass" if res.metrics["mpc_fallbacks"] == 0 else "warn")
    assert paper_analysis["short_sim"]["T"] == pytest.approx(2.0)


def test_injected_fallbacks_warn():
    sc = load_scenario("paper", ["mpc.fail_every=5", "simulation.T=0.5"])
    a = analyze(sc, bound=False, short_sim=True).to_json()
    fb = next(ch for ch in a["checks"] if ch["name"] == "no MPC fallbacks")
    # every 5th of 50 solves declared failed (fault injection): 10 fallbacks
    assert fb["status"] == "warn" and "10 of 50" in fb["detail"]


# ---------------------------------------------------------------------------
# CLI
# ---------------------------------------------------------------------------


def run_cli(*args):
    return run_mpcsmc(["analyze", *args], timeout=120)


def test_cli_json_one_object():
    out = run_cli("paper", "--json", "--no-bound", "--no-sim", "--no-traces")
    # the paper's reference is infeasible within ±24 V (flatness, above): a failed check, so the gate says 1,
    # and the JSON is still the whole answer on stdout
    assert out.returncode == 1, out.stderr
    assert "reference feasible within actuator limits (fail)" in out.stderr
    a = json.loads(out.stdout)
    assert a["bound"] is None
    got = sorted_c([c(z) for z in a["sliding_surface"]["eigenvalues"]])
    np.testing.assert_allclose(got, [-1.5 - 1.6583124j, -1.5 + 1.6583124j], atol=1e-6)  # analytic, as above
    assert "t" not in a["feasibility"] and "bode" not in a
    assert all("S_db" not in lp and "omega" not in lp for k, lp in a["loops"].items() if k != "note")
    assert a["loops"]["pid"]["disk_margin"] > 0  # the scalars stay
    assert a["feasibility"]["peak_voltage"] > 24


def test_cli_tables_and_bad_input():
    out = run_cli("authority", "--no-bound", "--no-sim", "--fail-on", "never")
    assert out.returncode == 0, out.stderr
    assert "review checklist" in out.stdout and "sliding surface" in out.stdout
    bad = run_cli("paper", "--set", "plant.K=nan")
    assert bad.returncode == 2
    assert bad.stderr.count("\n") == 1 and "plant.K" in bad.stderr and "Traceback" not in bad.stderr
    bad = run_cli("no-such-scenario")
    assert bad.returncode == 2 and "Traceback" not in bad.stderr


def test_gate_exit_codes_follow_the_checklist(authority_analysis):
    """``analyze`` is a gate: 1 when a check is at or above --fail-on, 0 otherwise, 2 for a bad level.

    On authority the hybrid's linear part is unstable at Ts (its spectral radius, checked against an
    independent gain above, is > 1), so the default gate fails and ``--fail-on never`` passes.
    """
    statuses = {c["name"]: c["status"] for c in authority_analysis["checks"]}
    assert "fail" in statuses.values()
    out = run_cli("authority", "--no-bound")
    assert out.returncode == 1, out.stderr
    failed = [n for n, s in statuses.items() if s == "fail"]
    assert all(n in out.stderr for n in failed) and "Traceback" not in out.stderr
    assert run_cli("authority", "--no-bound", "--fail-on", "never").returncode == 0
    bad = run_cli("authority", "--no-bound", "--no-sim", "--fail-on", "sometimes")
    assert bad.returncode == 2 and "--fail-on" in bad.stderr and bad.stderr.count("\n") == 1


def test_gate_levels():
    from mpcsmc_cli.analysis.checks import check, gate_failed

    cl = [check("a", "pass", ""), check("b", "warn", ""), check("c", "fail", "")]
    assert [c.name for c in gate_failed(cl, "fail")] == ["c"]
    assert [c.name for c in gate_failed(cl, "warn")] == ["b", "c"]
    assert gate_failed(cl, "never") == []
    assert gate_failed(cl[:2], "fail") == []


def test_every_stability_result_has_a_checklist_row(paper_analysis, authority_analysis):
    """Each law of the table of linear laws (MPC rest/peak, hybrid and SMC alone at k0 and k_max)
    appears in the checklist, with fail exactly when its spectral radius is ≥ 1."""
    for a in (paper_analysis, authority_analysis):
        rows = {c["name"]: c for c in a["checks"]}
        mpc = a["mpc"]
        for label in ("k0", "k_max"):
            e = mpc["smc_linear"][label]
            row = rows[f"SMC alone linear part stable (k = {e['k']:g})"]
            assert row["status"] == ("pass" if e["spectral_radius"] < 1 else "fail")
        for where in ("rest", "peak"):
            row = rows[f"MPC nominal closed loop stable ({where})"]
            assert row["status"] == ("pass" if mpc[where]["spectral_radius"] < 1 else "fail")
        hyb = [mpc["hybrid_linear"][k]["spectral_radius"] for k in ("k0", "k_max")]
        assert rows["hybrid linear part stable"]["status"] == ("pass" if max(hyb) < 1 else
                                                              "fail" if min(hyb) >= 1 else "warn")


# ---------------------------------------------------------------------------
# The loops in frequency: S, T, disk margins (issue 15)
# ---------------------------------------------------------------------------


def independent_loop(sc, K, w):
    """L(e^{jωTs}) = K (zI − A_d)⁻¹ B_d of u = −K x on the Euler plant at rest, by numpy alone."""
    _, _, Ad, Bd = rest_matrices(sc.plant, sc.simulation.Ts)
    z = np.exp(1j * np.asarray(w) * sc.simulation.Ts)
    return np.array([np.asarray(K, dtype=float) @ np.linalg.solve(zz * np.eye(3) - Ad, Bd) for zz in z])


@pytest.mark.parametrize("name", ["paper", "authority"])
def test_loop_sensitivities_and_disk_margins_match_independent(name, paper_analysis, authority_analysis):
    """Disk margin (balanced, skew 0): α = 1/max_ω |S − T|/2 = 1/max_ω |S − 1/2| (Seiler, Packard & Gahinet
    2020, "An introduction to disk margins", eq. for σ = 0; python-control's doc says the same). Computed
    here from L by numpy on the analysis' own grid, for the MPC loop and the PID loop; the closed-loop poles
    of S are the eigenvalues of A_d − B_d K."""
    a = paper_analysis if name == "paper" else authority_analysis
    sc = load_scenario(name)
    loops = a["loops"]
    w = np.asarray(loops["mpc"]["omega"])
    for key, L in (("mpc", independent_loop(sc, a["mpc"]["rest"]["K"], w)),
                   ("pid", np.array([pid_loop_response(sc, x) for x in w]))):
        lp = loops[key]
        S = 1 / (1 + L)
        T = L / (1 + L)
        # relative 1e-5: at low frequency |S| ~ 1e-3.3 comes out of a near-cancellation (the θ integrator at z = 1)
        np.testing.assert_allclose(10 ** (np.asarray(lp["S_db"]) / 20), np.abs(S), rtol=1e-5)
        np.testing.assert_allclose(10 ** (np.asarray(lp["T_db"]) / 20), np.abs(T), rtol=1e-5)
        assert lp["stable"]
        alpha = 1 / np.max(np.abs(S - T) / 2)
        assert lp["disk_margin"] == pytest.approx(alpha, rel=1e-7)
        if alpha < 2:  # disk gain margin: the gain interval [(1 − α/2)/(1 + α/2), (1 + α/2)/(1 − α/2)]
            assert lp["disk_gain_margin_db"] == pytest.approx(20 * math.log10((1 + alpha / 2) / (1 - alpha / 2)),
                                                              rel=1e-7)
        assert lp["peak_S"] == pytest.approx(np.max(np.abs(S)), rel=1e-7)
        # |S − 1/2| ≥ |S| − 1/2 at the peak of |S|, so α ≤ 1/(peak|S| − 1/2)
        assert lp["disk_margin"] <= 1.0 / (lp["peak_S"] - 0.5) * (1 + 1e-9)
    ev = sorted_c(np.linalg.eigvals(rest_matrices(sc.plant, sc.simulation.Ts)[2]
                                    - np.outer(rest_matrices(sc.plant, sc.simulation.Ts)[3], a["mpc"]["rest"]["K"])))
    np.testing.assert_allclose(sorted_c([c(z) for z in loops["mpc"]["closed_loop_poles"]]), ev, atol=1e-8)


def test_unstable_loops_have_no_margins(authority_analysis):
    """On authority the hybrid's linear part is unstable at Ts (spectral radius > 1, above): its margins and
    peak |S| are not numbers but null, and the closed-loop poles agree with the table's eigenvalues."""
    a = authority_analysis
    for k in ("k0", "k_max"):
        lp = a["loops"][f"hybrid_{k}"]
        assert a["mpc"]["hybrid_linear"][k]["spectral_radius"] > 1
        assert lp["stable"] is False
        assert lp["disk_margin"] is None and lp["peak_S"] is None and lp["margins"] is None
        np.testing.assert_allclose(sorted_c([c(z) for z in lp["closed_loop_poles"]]),
                                   sorted_c([c(z) for z in a["mpc"]["hybrid_linear"][k]["closed_loop_eigenvalues"]]),
                                   atol=1e-6)


# ---------------------------------------------------------------------------
# Progress on long work (issue 15)
# ---------------------------------------------------------------------------


def test_bound_reports_its_iterations():
    """analyze(progress=...) reports each QP solve of the bound as stage "bound", then completion; the
    number of solve reports equals the bound's own iteration count (or one less when the last solve failed)."""
    from mpcsmc_cli.analysis import BOUND_MAX_ITER

    calls = []
    a = analyze(load_scenario("paper", ["simulation.T=1"]), bound=True, short_sim=True,
                progress=lambda stage, done, total: calls.append((stage, done, total))).to_json()
    bound = [c for c in calls if c[0] == "bound"]
    assert bound[0] == ("bound", 0, BOUND_MAX_ITER) and bound[-1] == ("bound", BOUND_MAX_ITER, BOUND_MAX_ITER)
    solves = [d for _, d, _ in bound[1:-1]]
    assert solves == list(range(1, len(solves) + 1))
    assert a["bound"]["iterations"] - len(solves) in (0, 1)
    assert ("short simulation", 1, 1) in calls


def test_the_bound_on_its_own_thread_is_the_bound_computed_alone(paper_analysis, paper):
    """analyze computes the bound on a thread while the rest runs (BoundJob): the numbers are those of
    preview_optimal_bound called directly in this thread (a deterministic function of the scenario)."""
    alone = preview_optimal_bound(paper)
    threaded = paper_analysis["bound"]
    for key in ("ISE", "IAE", "ITAE", "ISE_qp", "iterations", "changes", "u", "theta"):
        assert threaded[key] == alone[key], key


def test_a_failing_analysis_stops_its_bound_thread(monkeypatch):
    """When the rest of the analysis raises (or is interrupted), the error reaches the caller without
    waiting for the bound, and the bound's thread stops after its current QP solve: it reports no
    further iteration and never completes."""
    import threading

    from mpcsmc_cli.analysis import BOUND_MAX_ITER, linear

    def broken(*args, **kwargs):
        raise RuntimeError("broken on purpose")

    monkeypatch.setattr(linear, "loop_properties", broken)
    calls = []
    with pytest.raises(RuntimeError, match="broken on purpose"):
        # T = 60 s: the bound takes several seconds, the linear part fails within a fraction of one
        analyze(load_scenario("paper", ["simulation.T=60"]), bound=True, short_sim=False,
                progress=lambda stage, done, total: calls.append((stage, done, total)))
    seen = len(calls)
    for th in threading.enumerate():
        if th.name == "mpcsmc-bound":
            th.join(timeout=60)
            assert not th.is_alive(), "the bound thread kept solving after the analysis failed"
    assert len(calls) <= seen + 1
    assert ("bound", BOUND_MAX_ITER, BOUND_MAX_ITER) not in calls


def test_an_import_error_in_the_bound_thread_reaches_the_caller(monkeypatch):
    """compute_bound lets an ImportError through (a broken install is not a bound that failed); from the
    bound's thread it is raised in the caller's, as before the thread."""
    from mpcsmc_cli import analysis

    def missing(*args, **kwargs):
        raise ImportError("no module named clarabel (on purpose)")

    monkeypatch.setattr(analysis, "preview_optimal_bound", missing)
    with pytest.raises(ImportError, match="on purpose"):
        analyze(load_scenario("paper", ["simulation.T=1"]), bound=True, short_sim=False)


def test_a_long_bound_is_announced_with_its_size(capsys):
    from mpcsmc_cli.analysis import BOUND_SECONDS_PER_SAMPLE, bound_time_estimate
    from mpcsmc_cli.cli.common import note_long_bound

    est = bound_time_estimate(load_scenario("paper", ["simulation.T=600"]))
    assert est["N"] == 60000 and est["per_iteration_s"] == pytest.approx(60000 * BOUND_SECONDS_PER_SAMPLE)
    note_long_bound(est)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "N = 60000" in err and "--no-bound" in err
    note_long_bound(bound_time_estimate(load_scenario("paper")))  # 10 s: a few seconds, no note
    assert capsys.readouterr().err == ""


def test_every_model_check_can_fail_or_warn():
    """No checklist row is a constant pass: each model check turns to warn/fail on some broken input.

    The rows that passed on the paper scenario's analysis are each broken in a copy of that
    analysis (a quantity the check reads set to a failing value) and must then not pass.
    """
    import copy

    from mpcsmc_cli.analysis import analyze
    from mpcsmc_cli.analysis.checks import model_checks

    a = analyze(load_scenario("paper"), bound=False, short_sim=False).to_json()
    names = {c.name for c in model_checks(Analysis.from_json(a))}
    assert "MPC constraints consistent" not in names  # it could not fail: removed

    def broken(edit):
        b = copy.deepcopy(a)
        edit(b)
        return {c.name: c.status for c in model_checks(Analysis.from_json(b))}

    def set_(path, value):
        def edit(b):
            d = b
            for key in path[:-1]:
                d = d[key]
            d[path[-1]] = value
        return edit

    breaks = {
        "sliding surface stable": set_(("sliding_surface", "stable"), False),
        "MPC nominal closed loop stable (rest)": set_(("mpc", "rest", "spectral_radius"), 1.5),
        "MPC nominal closed loop stable (peak)": set_(("mpc", "peak", "spectral_radius"), 1.5),
        "MPC Hessian positive definite, well conditioned": set_(("mpc", "rest", "hessian_pd"), False),
        "reference feasible within actuator limits": set_(("feasibility", "feasible"), False),
        "PID margins": set_(("margins", "pid", "closed_loop_stable"), False),
    }
    for name, edit in breaks.items():
        assert name in names, name
        assert broken(edit)[name] != "pass", name


@pytest.mark.parametrize("name, overrides", [("paper", []), ("paper", ["implementation.delay_samples=2"]),
                                             ("authority", ["reference.quantity=speed"]), ("qube-servo", [])])
def test_batched_frequency_response_is_python_controls_bit_for_bit(name, overrides):
    # linear.evaluate solves every point of a state-space loop in one batched numpy solve instead of
    # python-control's per-point loop; analyze's figures stay the same only if the values are identical
    import control

    from mpcsmc_cli.analysis import linear as lin

    sc = load_scenario(name, overrides)
    Ts = sc.simulation.Ts
    x_rest = lin.operating_point(0.0)
    m = lin.model_at(x_rest, sc.model_plant, Ts, sc.simulation)
    keep = slice(1, None) if sc.reference.quantity == "speed" else slice(None)
    K = np.asarray(lin.mpc_gain(sc, x_rest)["K"], dtype=float)
    L = lin.with_delay(lin.state_feedback_loop(m["Ad_run"][keep, keep], np.asarray(m["Bd_run"])[keep], K[keep], Ts),
                       sc.implementation.delay_samples, Ts)
    omega = np.logspace(-2, math.log10(0.999 * math.pi / Ts), 800)
    for sys_ in (L, control.feedback(1, L), control.feedback(L, 1), m["sys"]):
        ref = control.frequency_response(sys_, omega)
        w, G = lin.frequency_response(sys_, omega)
        assert np.array_equal(w, np.asarray(ref.omega).ravel())
        assert np.array_equal(np.abs(G), np.asarray(ref.magnitude).ravel())
        assert np.array_equal(np.angle(G), np.asarray(ref.phase).ravel())
        z = np.exp(1j * omega[::97] * Ts) if sys_.isdtime(strict=True) else 1j * omega[::97]
        assert all(complex(lin.evaluate(sys_, x)) == complex(np.asarray(sys_(x)).reshape(())) for x in z)
