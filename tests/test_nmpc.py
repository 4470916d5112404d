"""The nmpc: its fast condensed QP against the CVXPY formulation, its reach of the bound, its blocks."""

from __future__ import annotations

import numpy as np
import pytest

from mpcsmc_cli.controllers.nmpc import NMPCProblem, block_lengths, horizon_samples
from mpcsmc_cli.plant import dynamics
from mpcsmc_cli.scenario import load_scenario


def test_block_lengths_cover_the_horizon():
    # the default blocks 1,1,2,2,...,128,128 sum to 510; over 700 samples the last one is held to 700
    sc = load_scenario("paper")
    H = horizon_samples(sc)
    assert H == 700
    lengths = block_lengths(sc.nmpc.blocks, H)
    assert lengths.sum() == H and len(lengths) == 16 and lengths[-1] == 128 + 190
    assert list(block_lengths((5, 5, 5), 12)) == [5, 5, 2]


@pytest.mark.parametrize("name", ["paper", "authority"])
def test_prediction_matches_a_direct_recursion(name):
    # independent computation: roll the linearised 3-state model forward sample by sample
    sc = load_scenario(name)
    pr = NMPCProblem(sc)
    rng = np.random.default_rng(1)
    H, p, Ts = pr.H, sc.model_plant, sc.simulation.Ts
    omega_bar = rng.normal(0.0, 2.0, H)
    d_hat = rng.normal(0.0, 0.5, H)
    x0 = rng.normal(0.0, [3.0, 2.0, 1.0])
    lin = pr.linearise(omega_bar, d_hat, x0, np.zeros(H))
    v = rng.uniform(-24, 24, pr.n_moves)
    u = v[pr.block_of]
    x = x0.copy()
    theta = np.empty(H)
    for j in range(H):
        # tangent model about ω̄_j; at ω = ω̄_j it is the Euler step of plant.dynamics
        f = dynamics(0.0, (x[0], omega_bar[j], x[2]), u[j], d_hat[j], p)
        slope_term = (1.0 - lin.m[j]) / Ts - p.b / p.J  # f_nl'(ω̄_j)/J
        domega = f[1] - (p.b / p.J + slope_term) * (x[1] - omega_bar[j])
        x = np.array([x[0] + Ts * x[1], x[1] + Ts * domega, x[2] + Ts * ((u[j] - p.R * x[2] - p.K * x[1]) / p.L)])
        theta[j] = x[0]
    free, sens = pr.predict(lin)
    pred = free + sens @ v  # θ_1..θ_{H+1}
    np.testing.assert_allclose(pred[:H], theta, rtol=1e-9, atol=1e-9 * np.abs(theta).max())
    # and the speeds from it: ω_H is (θ_{H+1} − θ_H)/Ts
    np.testing.assert_allclose(pr.speeds(pred)[-1], x[1], rtol=1e-7, atol=1e-7)


@pytest.mark.parametrize("name,sets", [("paper", []), ("authority", []),
                                       ("authority", ["reference.quantity=speed"])])
def test_fast_path_agrees_with_cvxpy_at_random_states(name, sets):
    sc = load_scenario(name, sets)
    pr = NMPCProblem(sc)
    rng = np.random.default_rng(7)
    H, Ts = pr.H, sc.simulation.Ts
    t = (np.arange(H) + 1) * Ts
    for trial in range(3):
        x0 = rng.normal(0.0, [5.0, 3.0, 2.0])
        omega_bar = x0[1] + rng.normal(0.0, 1.0, H).cumsum() * 0.05
        d_hat = rng.normal(0.0, 0.3) + 0.5 * np.sin(3.0 * t + rng.uniform(0, 6))
        phase = rng.uniform(0, 6)
        y_ref = 10 * np.sin(0.5 * t + phase) + 5 * np.sin(1.2 * t)
        lin = pr.linearise(omega_bar, d_hat, x0, y_ref)
        v_fast, _state, w_fast = pr.solve_fast(lin)
        v_cvx, w_cvx, status = pr.solve_cvxpy(lin)
        assert status == "optimal"
        # both hit the box where the plan saturates (bang-bang on paper): a real constrained case
        np.testing.assert_allclose(v_fast, v_cvx, atol=1e-6, rtol=0)
        np.testing.assert_allclose(w_fast, w_cvx, atol=1e-6)
        assert np.all(np.abs(v_fast) <= sc.actuator.u_max)


@pytest.mark.parametrize("name", ["paper", "authority"])
def test_nmpc_reaches_the_preview_optimal_bound(name):
    # issue 13's target: noise off, ISE at most 1.10x the bound (analysis/bound.py, its own tests)
    from mpcsmc_cli.analysis.bound import preview_optimal_bound
    from mpcsmc_cli.simulation import simulate

    sc = load_scenario(name, ["disturbance.noise_std=0"])
    bound = preview_optimal_bound(sc)
    r = simulate(sc, "nmpc")
    assert r.status == "ok"
    assert bound["ISE"] <= r.metrics["ISE"] * (1 + 1e-6)  # the bound is a lower bound (up to its tolerance)
    assert r.metrics["ISE"] <= 1.10 * bound["ISE"]
    assert r.metrics["peak_abs_u"] <= sc.actuator.u_max
    assert r.timing["active_set_fallbacks"] == 0


def test_closed_loop_cvxpy_and_fast_agree_and_iterations_converge():
    from mpcsmc_cli.simulation import simulate

    sets = ["disturbance.noise_std=0", "simulation.T=0.3", "nmpc.horizon=1.0", "nmpc.blocks=[1,1,2,4,8]"]
    fast = simulate(load_scenario("authority", sets), "nmpc")
    cvx = simulate(load_scenario("authority", [*sets, "nmpc.solver=cvxpy"]), "nmpc")
    np.testing.assert_allclose(fast.trajectory["u"], cvx.trajectory["u"], atol=1e-5)
    # more Gauss-Newton iterations per sample: the plan moves little (RTI already near the fixed point)
    it3 = simulate(load_scenario("authority", [*sets, "nmpc.iterations=3"]), "nmpc")
    assert abs(it3.metrics["ISE"] - fast.metrics["ISE"]) <= 0.05 * fast.metrics["ISE"]


@pytest.mark.parametrize("horizon", [0.01, 0.02, 0.03, 0.05])
def test_short_horizons_fast_equals_cvxpy(horizon):
    # the banded system's first rows are special (θ_1, θ_2 known): check the edge sizes H = 1, 2, 3, 5
    sc = load_scenario("authority", [f"nmpc.horizon={horizon}", "nmpc.blocks=[1,1,2]"])
    pr = NMPCProblem(sc)
    rng = np.random.default_rng(int(horizon * 100))
    x0 = rng.normal(0.0, [1.0, 2.0, 1.0])
    lin = pr.linearise(rng.normal(0, 1, pr.H), rng.normal(0, 0.5, pr.H), x0, rng.normal(0, 1, pr.H))
    v_fast, _, _ = pr.solve_fast(lin)
    v_cvx, _, status = pr.solve_cvxpy(lin)
    assert status == "optimal"
    np.testing.assert_allclose(v_fast, v_cvx, atol=1e-6)
