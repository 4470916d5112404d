"""The disturbance observer against a known disturbance; the discrete SMC's band against Gao's theory."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mpcsmc_cli.controllers.dsmc import quasi_sliding_band, surface_coefficients
from mpcsmc_cli.controllers.observer import DisturbanceObserver
from mpcsmc_cli.plant import dynamics
from mpcsmc_cli.scenario import load_scenario
from mpcsmc_cli.simulation import simulate


def _run_observer(sc, d_of_t, n=600, seed=3):
    """Drive the model motor (Euler) with random voltages and a known d(t); feed the observer."""
    rng = np.random.default_rng(seed)
    obs = DisturbanceObserver(sc)
    p, Ts = sc.model_plant, sc.simulation.Ts
    x = np.zeros(3)
    u_prev = None
    est = []
    for k in range(n):
        t = k * Ts
        obs.update(t, x, u_prev)
        est.append(obs.estimate(t))
        u = float(rng.uniform(-24, 24))
        x = x + Ts * dynamics(t, x, u, d_of_t(t), p)
        u_prev = u
    return np.array(est), obs


@pytest.mark.parametrize("name", ["paper", "authority"])
def test_harmonic_observer_converges_to_a_known_constant_plus_sinusoid(name):
    # d(t) = 0.2 + 0.5 sin(3t + 0.7): in the harmonic model's span (w = disturbance.frequency = 3)
    sc = load_scenario(name)
    d = lambda t: 0.2 + 0.5 * math.sin(3.0 * t + 0.7)  # noqa: E731
    est, obs = _run_observer(sc, d)
    t = np.arange(len(est)) * sc.simulation.Ts
    truth = np.array([d(tk) for tk in t])
    # without noise the residual is d itself (Euler model = plant), so the filter converges
    assert np.max(np.abs(est[300:] - truth[300:])) < 1e-3
    # coefficients [c, a, b] of c + a sin + b cos: 0.5 sin(3t + 0.7) = 0.5 cos 0.7 sin + 0.5 sin 0.7 cos
    np.testing.assert_allclose(obs.c, [0.2, 0.5 * math.cos(0.7), 0.5 * math.sin(0.7)], atol=1e-3)
    assert abs(obs.forecast(np.array([10.0]))[0] - d(10.0)) < 2e-3  # the forecast extrapolates it


def test_constant_observer_holds_the_mean_and_misses_the_sinusoid():
    sc = load_scenario("authority", ["observer.kind=constant"])
    est, _ = _run_observer(sc, lambda t: 0.3)
    assert abs(est[-1] - 0.3) < 1e-3
    est, _ = _run_observer(sc, lambda t: 0.5 * math.sin(3.0 * t))
    assert np.max(np.abs(est[300:])) > 0.05  # it chases the sinusoid with a lag, cannot forecast it


def test_observer_off_by_default_for_the_paper_controllers_and_d_hat_is_nan():
    sc = load_scenario("authority")
    for c in ("mpc", "pid", "hybrid"):
        r = simulate(sc, c)
        assert np.isnan(r.trajectory["d_hat"]).all()
    r = simulate(sc, "dsmc")
    assert np.isfinite(r.trajectory["d_hat"]).all()


@pytest.mark.parametrize("eps,quantity", [(0.5, "position"), (2.0, "position"), (0.5, "speed")])
def test_gao_reaching_law_band_matches_theory(eps, quantity):
    # Gao, Wang & Homaifa 1995: the two-cycle of s+ = (1 - qTs) s - eps Ts sgn(s) has |s| = eps Ts/(2 - qTs)
    sc = load_scenario("authority", ["disturbance.noise_std=0", "dsmc.reaching=gao", f"dsmc.switching_gain={eps}",
                                     f"reference.quantity={quantity}"])
    r = simulate(sc, "dsmc")
    s = r.trajectory["s"][500:]
    u = r.trajectory["u"][500:]
    assert np.all(np.abs(u) < sc.actuator.u_max)  # unsaturated: the law is applied exactly
    half = quasi_sliding_band(sc.dsmc, sc.simulation.Ts) / 2
    assert half == pytest.approx(eps * 0.01 / (2 - 0.5))
    # every sample crosses zero and stays on the band's edge; the residual 1 % is the observer's lag
    assert np.all(np.sign(s[1:]) != np.sign(s[:-1]))
    np.testing.assert_allclose(np.abs(s), half, rtol=0.01)


def test_saturated_law_does_not_chatter_and_surface_poles_follow_ts():
    sc = load_scenario("authority", ["disturbance.noise_std=0"])
    gao = simulate(sc.with_updates(dsmc={"reaching": "gao"}), "dsmc")
    smooth = simulate(sc, "dsmc")
    assert smooth.metrics["TV_u"] < 0.5 * gao.metrics["TV_u"]
    l1, l2 = surface_coefficients(sc.dsmc, sc.model_plant, 0.01)
    p = 0.3 / 0.01  # the double pole: p^2 + (b/J + l2 K/J) p + l1 K/J has the root -p twice
    J, b, K = 0.01, 0.1, 0.5
    assert (b / J + l2 * K / J) == pytest.approx(2 * p) and l1 * K / J == pytest.approx(p * p)
