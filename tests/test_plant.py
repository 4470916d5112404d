"""The plant: dynamics, steady state, linearisation, discretisation, state-space model.

Sources: the paper's equations (Kien 2025, §2.1 and the printed A, B, C of
§3.1), analytic results derived in the comments, and independent computations
(scipy brentq / solve_ivp, central finite differences) inside the tests.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

sys.path.insert(0, str(Path(__file__).parent))
import independent as ind  # noqa: E402

from mpcsmc_cli.plant import (  # noqa: E402
    discrete_model,
    dynamics,
    euler_discretize,
    friction,
    friction_slope_at,
    input_matrix,
    jacobian,
    linearize,
    motor_rates,
    output_matrix,
    state_space,
    steady_speed,
)
from mpcsmc_cli.scenario import PlantParams  # noqa: E402

PAPER = PlantParams()  # the scenario defaults are the paper's §2.1 values
AUTH = PlantParams(K=0.5)

STATES = [
    (0.0, 0.0, 0.0),
    (1.0, 0.3, -2.0),
    (-3.0, -0.05, 5.0),
    (7.0, 11.0, 20.0),
    (0.2, -4.0, -0.7),
]


def test_paper_defaults_are_the_paper():
    # paper §2.1: J = 0.01, b = 0.1, K = 0.01, R = 1, L = 0.5, f_nl(v) = 0.2 tanh(5 v)
    assert (PAPER.J, PAPER.b, PAPER.K, PAPER.R, PAPER.L) == (0.01, 0.1, 0.01, 1.0, 0.5)
    assert (PAPER.friction_coulomb, PAPER.friction_slope) == (0.2, 5.0)


def test_friction_values():
    # f_nl(0.1) = 0.2 tanh(0.5) = 0.2 * 0.46211715726 = 0.09242343145
    assert friction(0.1, PAPER) == pytest.approx(0.09242343145, rel=1e-10)
    # odd function; saturates at ±0.2 N·m
    assert friction(-0.1, PAPER) == pytest.approx(-0.09242343145, rel=1e-10)
    assert friction(100.0, PAPER) == pytest.approx(0.2, rel=1e-12)
    # slope at 0: c a = 0.2 * 5 = 1.0; at 0.1: 1 * (1 - tanh(0.5)^2) = 1 - 0.21355226 = 0.78644773
    assert friction_slope_at(0.0, PAPER) == pytest.approx(1.0, rel=1e-12)
    assert friction_slope_at(0.1, PAPER) == pytest.approx(0.7864477329, rel=1e-9)


@pytest.mark.parametrize("x", STATES)
@pytest.mark.parametrize("p", [PAPER, AUTH], ids=["paper", "K=0.5"])
def test_dynamics_equal_the_independent_equations(x, p):
    P = ind.params(K=p.K)
    for u, d in [(0.0, 0.0), (12.0, 0.3), (-24.0, -0.5)]:
        np.testing.assert_allclose(dynamics(0.0, x, u, d, p), ind.f(np.array(x), u, d, P), rtol=1e-13, atol=1e-13)


def test_dynamics_hand_computed():
    # x = (1, 2, 3), u = 4, d = 0.5 on the paper motor:
    # θ̇ = 2
    # ω̇ = (0.01*3 - 0.1*2 - 0.2 tanh(10) + 0.5)/0.01 = (0.03 - 0.2 - 0.19999999176 + 0.5)/0.01 = 13.0000000824
    # i̇ = (4 - 1*3 - 0.01*2)/0.5 = 0.98/0.5 = 1.96
    np.testing.assert_allclose(dynamics(0.0, (1.0, 2.0, 3.0), 4.0, 0.5, PAPER), [2.0, 13.0000000824, 1.96], rtol=1e-9)


@pytest.mark.parametrize("u", [24.0, 5.0, -12.0, 0.3])
def test_steady_speed_without_friction_closed_form(u):
    # ω̇ = i̇ = 0 without f_nl: i = (u - K ω)/R and K i = b ω  =>  ω = K u / (K² + R b).
    for K in (0.01, 0.5):
        p = PlantParams(K=K, friction_coulomb=0.0)
        expected = K * u / (K * K + p.R * p.b)
        assert steady_speed(u, p) == pytest.approx(expected, rel=1e-10, abs=1e-14)


@pytest.mark.parametrize("u", [24.0, 5.0, -12.0, 0.0])
@pytest.mark.parametrize("K", [0.01, 0.5])
def test_steady_speed_with_friction_is_the_root_of_the_torque_balance(u, K):
    # With friction the balance K (u - K ω)/R - b ω - 0.2 tanh(5 ω) = 0 has no closed form;
    # its left side is strictly decreasing, so brentq on a bracket gives the unique root.
    P = ind.params(K=K)
    root = brentq(ind.steady_speed_residual, -1e3, 1e3, args=(u, P), xtol=1e-14, rtol=1e-14)
    assert steady_speed(u, PlantParams(K=K)) == pytest.approx(root, rel=1e-9, abs=1e-12)
    # and it is an equilibrium of the full dynamics with i = (u - K ω)/R
    x = np.array([0.0, root, (u - K * root) / 1.0])
    np.testing.assert_allclose(dynamics(0.0, x, u, 0.0, PlantParams(K=K))[1:], 0.0, atol=1e-9)


def test_paper_motor_steady_speed_under_full_voltage_is_small():
    # paper-notes item 8: at 24 V the paper's motor is weak. Without friction ω = 0.24/0.1001 = 2.3976 rad/s;
    # friction (up to 0.2 N·m) lowers it further; the reference needs up to 11 rad/s.
    w = steady_speed(24.0, PAPER)
    assert 0.0 < w < 0.01 * 24.0 / (0.01**2 + 0.1)
    assert w < 11.0


@pytest.mark.parametrize("K", [0.01, 0.5])
def test_constant_voltage_trajectory_converges_to_the_steady_speed(K):
    # Independent integration (scipy RK45, tight tolerance) of the plant's own dynamics function
    # under u = 10 V from rest: the speed settles at the brentq root (time constants < 1 s; 30 s run).
    p = PlantParams(K=K)
    sol = solve_ivp(lambda t, x: dynamics(t, x, 10.0, 0.0, p), (0.0, 30.0), [0.0, 0.0, 0.0], rtol=1e-10, atol=1e-12)
    root = brentq(ind.steady_speed_residual, -1e3, 1e3, args=(10.0, ind.params(K=K)), xtol=1e-14)
    assert sol.y[1, -1] == pytest.approx(root, rel=1e-6)


@pytest.mark.parametrize("x", STATES)
@pytest.mark.parametrize("p", [PAPER, AUTH], ids=["paper", "K=0.5"])
def test_jacobian_against_central_differences(x, p):
    x = np.array(x, dtype=float)
    h = 1e-6
    fd = np.empty((3, 3))
    for j in range(3):
        dx = np.zeros(3)
        dx[j] = h
        fd[:, j] = (dynamics(0.0, x + dx, 0.7, 0.1, p) - dynamics(0.0, x - dx, 0.7, 0.1, p)) / (2 * h)
    np.testing.assert_allclose(jacobian(x, p), fd, rtol=1e-7, atol=1e-6)
    # B = ∂f/∂u by central differences
    fdu = (dynamics(0.0, x, 0.7 + h, 0.1, p) - dynamics(0.0, x, 0.7 - h, 0.1, p)) / (2 * h)
    np.testing.assert_allclose(input_matrix(p)[:, 0], fdu, rtol=1e-7)
    # and the hand-derived Jacobian of the independent module
    np.testing.assert_allclose(jacobian(x, p), ind.A_of(x, ind.params(K=p.K)), rtol=1e-12, atol=1e-12)


def test_printed_matrices_of_the_paper():
    # paper §3.1: A = [[0,1,0],[0,-b/J,K/J],[0,-K/L,-R/L]], B = [0,0,1/L]ᵀ, C = [1,0,0]
    # with the paper's numbers: -b/J = -10, K/J = 1, -K/L = -0.02, -R/L = -2, 1/L = 2.
    A, B, C, _ = linearize(np.zeros(3), PAPER, with_friction=False)
    np.testing.assert_allclose(A, [[0, 1, 0], [0, -10, 1], [0, -0.02, -2]], rtol=1e-14)
    np.testing.assert_allclose(B, [[0], [0], [2]], rtol=1e-14)
    np.testing.assert_allclose(C, [[1, 0, 0]])
    np.testing.assert_allclose(output_matrix(), [[1, 0, 0]])
    # with friction at ω = 0 the damping adds f_nl'(0)/J = 1/0.01 = 100: A[1,1] = -110
    A_f, _, _, _ = linearize(np.zeros(3), PAPER, with_friction=True)
    assert A_f[1, 1] == pytest.approx(-110.0, rel=1e-14)


@pytest.mark.parametrize("x", STATES)
def test_affine_remainder_makes_the_model_exact_at_x0(x):
    # notes item 4: A x0 + c0 = f(x0, 0, 0) exactly, and first order nearby
    x = np.array(x, dtype=float)
    A, B, _, c0 = linearize(x, PAPER)
    np.testing.assert_allclose(A @ x + c0, dynamics(0.0, x, 0.0, 0.0, PAPER), rtol=1e-12, atol=1e-12)
    dx = np.array([1e-4, -2e-4, 3e-4])
    exact = dynamics(0.0, x + dx, 1.5, 0.0, PAPER)
    lin = A @ (x + dx) + B[:, 0] * 1.5 + c0
    # second-order remainder: |f''| dx² ~ 0.2*25*2/0.01 * 4e-8 ≈ 4e-5
    np.testing.assert_allclose(lin, exact, atol=1e-4)


def test_euler_discretisation():
    # paper §3.1: A_d = I + A Ts, B_d = B Ts
    A, B, _, _ = linearize(np.array([0.0, 0.5, 0.0]), PAPER)
    Ad, Bd = euler_discretize(A, B, 0.01)
    np.testing.assert_allclose(Ad, np.eye(3) + 0.01 * A, rtol=1e-15)
    np.testing.assert_allclose(Bd, 0.01 * B, rtol=1e-15)


def test_euler_model_rows_are_one_euler_step_of_the_motor():
    # The rows of EulerModel, with the friction's tangent at ω̄ = ω (where the tangent is exact), are
    # x + Ts f(x, u, d) of motor_rates, to round-off; the matrix form (prediction) is the same step.
    Ts, u, d = 0.01, 3.0, 0.05
    for p in (PAPER, AUTH):
        e = discrete_model(p, Ts)
        for theta, w, i in STATES:
            dw, di = motor_rates(w, i, u, d, p)
            m, c = e.speed_row(w)
            scale = 1.0 + abs(w) + abs(i)
            assert m * w + e.a01 * i + c + e.disturbance_term(d) == pytest.approx(w + Ts * dw, abs=1e-14 * scale)
            assert e.a10 * w + e.a11 * i + e.beta * u == pytest.approx(i + Ts * di, abs=1e-14 * scale)
            m_a, c_a = e.speed_rows_along(np.array([w]), np.array([d]))
            assert m_a[0] * w + e.a01 * i + c_a[0] == pytest.approx(w + Ts * dw, abs=1e-14 * scale)
            slope = float(friction_slope_at(w, p))
            m_t, c_t = e.speed_rows_tangent(np.array([slope]), np.array([float(friction(w, p)) - slope * w]),
                                            np.array([d]))
            assert m_t[0] * w + e.a01 * i + c_t[0] == pytest.approx(w + Ts * dw, abs=1e-14 * scale)
            Ad, Bd, cv = e.prediction(np.array([theta, w, i]))
            step = Ad @ np.array([theta, w, i]) + Bd[:, 0] * u + cv
            exact = np.array([theta + Ts * w, w + Ts * (dw - d / p.J), i + Ts * di])
            np.testing.assert_allclose(step, exact, rtol=1e-13, atol=1e-14 * scale)
            np.testing.assert_allclose(Ad[1:, 1:], [[m, e.a01], [e.a10, e.a11]], rtol=1e-14)
            np.testing.assert_array_equal(e.input_column(), Bd)
        # the printed model without friction: (1 − Ts b/J, 0), A_d[1, 1] of the constant prediction
        assert e.speed_row(1.0, online=False) == (pytest.approx(e.prediction(np.zeros(3), online=False)[0][1, 1],
                                                                rel=1e-15), 0.0)


def test_the_predicting_controllers_and_the_bound_read_the_one_euler_model():
    # mpc's condensed QP, the nmpc's banded model and the bound's tangent QP take their coefficients from
    # discrete_model, so they equal its fields to the bit (and the C solve and the kernel get them from the QP)
    from mpcsmc_cli.analysis.bound import BoundProblem, TangentQP
    from mpcsmc_cli.controllers.mpc import FastCondensedQP
    from mpcsmc_cli.controllers.nmpc import NMPCProblem
    from mpcsmc_cli.scenario import load_scenario

    sc = load_scenario("paper", ["simulation.T=0.1"])
    e = discrete_model(sc.model_plant, sc.simulation.Ts)
    qp = FastCondensedQP(sc)
    assert (qp.m01, qp.m10, qp.m11) == (e.a01, e.a10, e.a11)
    nm = NMPCProblem(sc)
    assert (nm.a01, nm.a10, nm.a11, nm.beta) == (e.a01, e.a10, e.a11, e.beta)
    tq = TangentQP(BoundProblem.of(sc))
    assert set(np.unique(tq.A.data)) >= {-e.a01, -e.a11, -e.a10, -e.beta}


def test_state_space_model_is_the_linearisation():
    x0 = np.array([0.0, 0.4, 1.0])
    sys_ = state_space(x0, AUTH)
    A, B, C, _ = linearize(x0, AUTH)
    np.testing.assert_allclose(sys_.A, A)
    np.testing.assert_allclose(sys_.B, B)
    np.testing.assert_allclose(sys_.C, C)
    np.testing.assert_allclose(sys_.D, 0.0)
    # DC gain from u to θ is infinite (θ integrates ω): one pole at the origin
    poles = np.sort_complex(np.asarray(sys_.poles()))
    assert np.min(np.abs(poles)) < 1e-12
    assert math.isclose(sum(p.real for p in poles), float(np.trace(A)), rel_tol=1e-9)
