"""Controllers: PID over hand-computed steps, the SMC surface and sign, the gain law,
open-loop, the hybrid blending and the Lyapunov traces.

Sources: the paper (Kien 2025: §3.2 SMC, §3.3 blending, §4.1 PID gains),
paper-notes items 1, 2 and 7 (the readings), the arithmetic written out in the
comments, and independent finite differences inside the tests.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import independent as ind  # noqa: E402

from mpcsmc_cli.controllers import CONTROLLER_NAMES, make_controller  # noqa: E402
from mpcsmc_cli.controllers.base import sat, saturate  # noqa: E402
from mpcsmc_cli.controllers.smc import (  # noqa: E402
    AdaptiveSMC,
    du_sensitivity,
    lyapunov,
    sliding_derivative,
    sliding_variable,
)
from mpcsmc_cli.errors import InputError  # noqa: E402
from mpcsmc_cli.plant import dynamics  # noqa: E402
from mpcsmc_cli.reference import sample_reference  # noqa: E402
from mpcsmc_cli.scenario import load_scenario  # noqa: E402


def setup(controller, overrides=(), n=50):
    sc = load_scenario("paper", list(overrides))
    ref = sample_reference(sc.reference, sc.simulation.Ts, n + sc.mpc.Np + 1)
    c = make_controller(controller)
    c.reset(sc, ref)
    return sc, ref, c


def test_controller_names_and_unknown_name():
    assert set(CONTROLLER_NAMES) == {"hybrid", "mpc", "smc", "pid", "open-loop"}
    for name in CONTROLLER_NAMES:
        assert make_controller(name).name == name
    with pytest.raises(InputError):
        make_controller("pidd")


def test_saturation_helpers():
    assert saturate(30.0, 24.0) == 24.0 and saturate(-30.0, 24.0) == -24.0 and saturate(3.0, 24.0) == 3.0
    assert sat(0.4) == 0.4 and sat(2.0) == 1.0 and sat(-2.0) == -1.0


# --- open loop -------------------------------------------------------------


def test_open_loop_is_zero_volts():
    _, _, c = setup("open-loop")
    for k, x in enumerate([(0, 0, 0), (5.0, -3.0, 2.0), (-1e3, 1e3, 1e3)]):
        assert c.step(k, 0.01 * k, x).u == 0.0


# --- PID (paper §4.1 gains, notes item 7 discretisation) --------------------

STEP = ["reference.kind=\"step\"", "reference.step_value=1.0", "reference.step_time=0.0"]


def test_pid_hand_computed_steps():
    # Kp = 50, Ki = 20, Kd = 5, Ts = 0.01, r = 1 (step at t = 0), u_max raised so nothing clips.
    _, _, c = setup("pid", STEP + ["actuator.u_max=1000"])
    # k = 0, θ = 0:    e0 = 1,    I = 0.01*1 = 0.01,        D = 5*(e0 - e_{-1})/Ts = 0 (e_{-1} = e0)
    #                  u = 50*1 + 20*0.01 + 0 = 50.2
    assert c.step(0, 0.00, (0.0, 0.0, 0.0)).u == pytest.approx(50.2, rel=1e-12)
    # k = 1, θ = 0.1:  e1 = 0.9,  I = 0.01 + 0.009 = 0.019,  D = 5*(0.9 - 1)/0.01 = -50
    #                  u = 45 + 0.38 - 50 = -4.62
    assert c.step(1, 0.01, (0.1, 5.0, 1.0)).u == pytest.approx(-4.62, rel=1e-10)
    # k = 2, θ = 0.15: e2 = 0.85, I = 0.019 + 0.0085 = 0.0275, D = 5*(0.85 - 0.9)/0.01 = -25
    #                  u = 42.5 + 0.55 - 25 = 18.05
    assert c.step(2, 0.02, (0.15, 5.0, 1.0)).u == pytest.approx(18.05, rel=1e-10)
    # k = 3, θ = 1.2:  e3 = -0.2, I = 0.0275 - 0.002 = 0.0255, D = 5*(-0.2 - 0.85)/0.01 = -525
    #                  u = -10 + 0.51 - 525 = -534.49
    assert c.step(3, 0.03, (1.2, 5.0, 1.0)).u == pytest.approx(-534.49, rel=1e-10)


def test_pid_clips_to_u_max_without_anti_windup():
    # Same steps with the paper's u_max = 24: u0 = 50.2 -> 24, u1 = -4.62 (inside), u3 = -534.49 -> -24.
    # No anti-windup (notes item 7): the integral keeps accumulating while clipped, so step 1 is unchanged.
    _, _, c = setup("pid", STEP)
    assert c.step(0, 0.00, (0.0, 0.0, 0.0)).u == 24.0
    assert c.step(1, 0.01, (0.1, 0.0, 0.0)).u == pytest.approx(-4.62, rel=1e-10)
    c.step(2, 0.02, (0.15, 0.0, 0.0))
    assert c.step(3, 0.03, (1.2, 0.0, 0.0)).u == -24.0


def test_pid_clamp_anti_windup_holds_the_integral_while_saturated():
    # anti_windup = "clamp": e0 = 1 saturates (50.2 > 24, e u > 0), so the integral stays 0:
    # k = 1, θ = 0.1: I = 0 + 0.009 (not saturated: 45 + 0.18 - 50 = -4.82), u = -4.82
    _, _, c = setup("pid", STEP + ["pid.anti_windup=\"clamp\""])
    assert c.step(0, 0.00, (0.0, 0.0, 0.0)).u == 24.0
    assert c.step(1, 0.01, (0.1, 0.0, 0.0)).u == pytest.approx(-4.82, rel=1e-10)


def test_pid_derivative_filter():
    # derivative_filter Tf = 0.04: D_k = (Tf D_{k-1} + Kd (e_k - e_{k-1}))/(Tf + Ts)
    # k = 0: D0 = 0, u = 50.2; k = 1 (θ = 0.1): D1 = (0 + 5*(-0.1))/0.05 = -10, I = 0.019
    #        u = 45 + 0.38 - 10 = 35.38
    _, _, c = setup("pid", STEP + ["actuator.u_max=1000", "pid.derivative_filter=0.04"])
    assert c.step(0, 0.0, (0.0, 0.0, 0.0)).u == pytest.approx(50.2, rel=1e-12)
    assert c.step(1, 0.01, (0.1, 0.0, 0.0)).u == pytest.approx(35.38, rel=1e-10)


# --- SMC surface and sign (paper §3.2, notes items 1-2) ---------------------


def test_surface_at_a_hand_computed_state():
    # sines reference at t = 0: r = 0, ṙ = 10*0.5 + 5*1.2 = 11, r̈ = 0.
    # x = (θ, ω, i) = (0.5, 1.0, 2.0): e = -0.5, ė = 11 - 1 = 10.
    # error-derivatives: ë = r̈ - (K i - b ω - 0.2 tanh(5 ω))/J
    #   = 0 - (0.02 - 0.1 - 0.2*0.9999092043)/0.01 = 0 - (-0.2799818409)/0.01 = 27.99818409
    #   s = 5*(-0.5) + 3*10 + 1*27.99818409 = 55.49818409
    # paper-literal: s = 5*(-0.5) + 3*10 + 1*2.0 = 29.5
    x = (0.5, 1.0, 2.0)
    for surface, expected in [("error-derivatives", 55.49818409), ("paper-literal", 29.5)]:
        sc, ref, c = setup("smc", [f"smc.surface=\"{surface}\""])
        s = sliding_variable(x, ref.r[0], ref.rd[0], ref.rdd[0], sc.smc, sc.plant)
        assert s == pytest.approx(expected, rel=1e-9)
        out = c.step(0, 0.0, x)
        assert out.s == pytest.approx(expected, rel=1e-9)
    # the independent module agrees
    assert ind.surface(np.array(x), 0.0, ind.PAPER) == pytest.approx(55.49818409, rel=1e-9)


@pytest.mark.parametrize("K", [0.01, 0.5])
def test_du_sensitivity_signs_and_values(K):
    # ∂ṡ/∂u: error-derivatives -λ3 K/(J L) = -K/(0.01*0.5) = -200 K  (< 0);
    #        paper-literal      +λ3/L = 1/0.5 = 2                    (> 0)
    sc = load_scenario("paper", [f"plant.K={K}"])
    assert du_sensitivity(sc.smc, sc.plant) == pytest.approx(-200.0 * K, rel=1e-12)
    lit = load_scenario("paper", [f"plant.K={K}", "smc.surface=\"paper-literal\""])
    assert du_sensitivity(lit.smc, lit.plant) == pytest.approx(2.0, rel=1e-12)


@pytest.mark.parametrize("surface", ["error-derivatives", "paper-literal"])
def test_sdot_is_the_time_derivative_of_s_and_its_u_slope(surface):
    # Independent check of sliding_derivative: d/dt s(x(t), r(t)) along the true dynamics,
    # by a central difference in time of s at x ± h f(x, u, d) and t ± h; and ∂ṡ/∂u by
    # a difference in u. Signs: < 0 for error-derivatives, > 0 for paper-literal (notes item 1).
    sc = load_scenario("paper", [f"smc.surface=\"{surface}\""])
    P = ind.PAPER
    x = np.array([0.5, 1.0, 2.0])
    u, d, t0, h = 3.0, 0.2, 0.7, 1e-6
    xd = dynamics(0.0, x, u, d, sc.plant)

    def s_at(xx, t):
        r, rd, rdd = ind.ref(t, P)
        return sliding_variable(xx, r, rd, rdd, sc.smc, sc.plant)

    fd = (s_at(x + h * xd, t0 + h) - s_at(x - h * xd, t0 - h)) / (2 * h)
    r, rd, rdd = ind.ref(t0, P)
    rddd = -10 * 0.5**3 * math.cos(0.5 * t0) - 5 * 1.2**3 * math.cos(1.2 * t0)
    sd = sliding_derivative(x, u, d, rd, rdd, rddd, sc.smc, sc.plant)
    assert sd == pytest.approx(fd, rel=1e-6)
    sd_up = sliding_derivative(x, u + 1.0, d, rd, rdd, rddd, sc.smc, sc.plant)
    slope = sd_up - sd
    assert slope == pytest.approx(du_sensitivity(sc.smc, sc.plant), rel=1e-9)
    assert (slope < 0) if surface == "error-derivatives" else (slope > 0)


@pytest.mark.parametrize("surface", ["error-derivatives", "paper-literal"])
@pytest.mark.parametrize("s_sign", [1.0, -1.0])
def test_smc_reaching_law_drives_s_toward_zero(surface, s_sign):
    # The u-part of ṡ is (∂ṡ/∂u) u_SMC; with the sign taken from ∂ṡ/∂u it must oppose s:
    # s * [ṡ(u_SMC) - ṡ(0)] < 0 outside the boundary layer.
    sc, ref, c = setup("smc", [f"smc.surface=\"{surface}\"", "plant.K=0.5"])
    # at t = 0: r = 0, ṙ = 11, r̈ = 0; x = (θ, 0, 0) gives e = -θ, ė = 11, ë = 0 (and i = 0), so
    # s = -5 θ + 33 on both surfaces: θ = 0 -> s = 33, θ = 10 -> s = -17.
    x = (0.0, 0.0, 0.0) if s_sign > 0 else (10.0, 0.0, 0.0)
    out = c.step(0, 0.0, x)
    assert out.s == pytest.approx(33.0 if s_sign > 0 else -17.0, rel=1e-12)
    args = (ref.rd[0], ref.rdd[0], ref.rddd[0], sc.smc, sc.plant)
    sd_u = sliding_derivative(x, out.u_smc, 0.0, *args)
    sd_0 = sliding_derivative(x, 0.0, 0.0, *args)
    assert out.s * (sd_u - sd_0) < 0
    # magnitude: |u_SMC| = k0 sat(|s|/η) = 15 outside the layer
    assert abs(out.u_smc) == 15.0


def test_smc_sign_convention_values():
    # error-derivatives: u_SMC = +k sat(s/η); paper-literal: u_SMC = -k sat(s/η) (paper §3.2).
    # Inside the layer: x = (0, 11, i) makes e = ė = 0 at t = 0; choose i so that ë = 0.1:
    #   ë = -(K i - b ω - 0.2 tanh(55))/J = 0.1  =>  K i = 1.1 + 0.2 - 0.001 = 1.299, i = 129.9
    #   s = 0.1, u = +15 * 0.1/0.5 = 3.0
    sc, ref, c = setup("smc")
    out = c.step(0, 0.0, (0.0, 11.0, 129.9))
    assert out.s == pytest.approx(0.1, abs=1e-9)
    assert out.u_smc == pytest.approx(3.0, rel=1e-7)
    # paper-literal at x = (0, 11, 0.1): s = 1*0.1 = 0.1, u = -15 * 0.2 = -3.0
    sc, ref, c = setup("smc", ["smc.surface=\"paper-literal\""])
    out = c.step(0, 0.0, (0.0, 11.0, 0.1))
    assert out.s == pytest.approx(0.1, rel=1e-12)
    assert out.u_smc == pytest.approx(-3.0, rel=1e-12)


def test_integral_adaptation_hand_computed():
    # notes item 2: k_{n+1} = min(k_max, k_n + γ |s_n| Ts), the control at n using k_n.
    # At the state of test_surface (s = 55.49818409): k0 = 15, k1 = 15 + 2.5*55.49818409*0.01 = 16.38745460
    sc, ref, c = setup("smc")
    x = (0.5, 1.0, 2.0)
    o0 = c.step(0, 0.0, x)
    assert o0.k == 15.0
    assert o0.u_smc == pytest.approx(15.0, rel=1e-12)  # s/η > 1: sat = 1, sign +
    o1 = c.step(0, 0.0, x)  # same sample again: same s, gain now k1
    assert o1.k == pytest.approx(16.38745460, rel=1e-9)
    # the cap: after many large-s samples k stops at k_max = 50
    for _ in range(200):
        o = c.step(0, 0.0, x)
    assert o.k == 50.0


def test_sigma_adaptation_can_fall():
    # sigma law: k_{n+1} = clip(k_n + Ts(γ|s| - σ(k_n - k0)), k0, k_max); at s = 0 and k > k0 it falls.
    # Start: drive k up with large s, then feed s = 0 and see k decrease toward k0 = 15.
    sc, ref, c = setup("smc", ["smc.adaptation=\"sigma\"", "smc.sigma=2.0"])
    for _ in range(50):
        c.step(0, 0.0, (0.5, 1.0, 2.0))
    k_high = c.step(0, 0.0, (0.5, 1.0, 2.0)).k
    # s = 0 at x = (0, 11, i0) with ë = 0: K i0 = 1.1 + 0.2 tanh(55) => i0 = 130.0
    k_a = c.step(0, 0.0, (0.0, 11.0, 130.0)).k
    k_b = c.step(0, 0.0, (0.0, 11.0, 130.0)).k
    assert k_high > 15.0
    assert k_b < k_a
    # one step of the leak: k_b = k_a + 0.01*(2.5*|s| - 2*(k_a - 15)) with s ≈ 0
    assert k_b == pytest.approx(k_a - 0.02 * (k_a - 15.0), rel=1e-6)


def test_lyapunov_hand_computed():
    # V = ½ s² + (k - k*)²/(2γ), V̇ = s ṡ + (k - k*)|s| (paper §3.4), k* = 50, γ = 2.5:
    # s = 2, k = 20, ṡ = -3: V = 2 + 900/5 = 182, V̇ = -6 + (-30)(2) = -66
    sc = load_scenario("paper")
    V, Vd = lyapunov(np.array([2.0]), np.array([20.0]), np.array([-3.0]), sc.smc)
    assert V[0] == pytest.approx(182.0, rel=1e-12)
    assert Vd[0] == pytest.approx(-66.0, rel=1e-12)


# --- hybrid blending (paper §3.3) -------------------------------------------


@pytest.mark.parametrize("alpha", [0.7, 0.0, 1.0, 0.25])
def test_hybrid_blends_and_saturates(alpha):
    # u = sat(α u_MPC + (1 - α) u_SMC); u_MPC is the MPC's own first move, u_SMC the SMC law.
    # k0 = 40 so that |u_SMC| = 40 V outside the layer, and u_max = 10 V, so that the final clip is
    # exercised at the states below (the MPC's own moves are also bounded by 10 V then).
    sc, ref, c = setup("hybrid", [f"hybrid.alpha={alpha}", "mpc.tracking=output", "smc.k0=40", "actuator.u_max=10"])
    P = ind.params(u_max=10.0)
    smc = AdaptiveSMC()
    smc.reset(sc, ref)
    states = [(0.0, 0.0, 0.0), (0.5, 1.0, 2.0), (-2.0, 3.0, -10.0), (4.0, -1.0, 0.5), (-5.0, 0.0, 0.0)]
    saturated = 0
    for k, x in enumerate(states):
        out = c.step(k, 0.01 * k, x)
        ref_smc = smc.step(k, 0.01 * k, x)
        assert out.u_smc == pytest.approx(ref_smc.u_smc, rel=1e-12)
        assert out.s == pytest.approx(ref_smc.s, rel=1e-12)
        assert out.k == pytest.approx(ref_smc.k, rel=1e-12)
        raw = alpha * out.u_mpc + (1 - alpha) * out.u_smc
        assert out.u == pytest.approx(max(-10.0, min(10.0, raw)), rel=1e-12, abs=1e-12)
        saturated += abs(raw) > 10.0
        # u_MPC is the independent QP solution at this state
        assert out.u_mpc == pytest.approx(ind.mpc_solve(np.array(x), 0.01 * k, P)[0], abs=1e-6)
        assert abs(out.u_mpc) <= 10.0
    if alpha < 1.0:
        assert saturated >= 1  # at least one state where the blend exceeds u_max
