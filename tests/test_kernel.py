"""The one motor kernel (issue 11 item 1) and the controller protocol of ``simulate`` (item 4).

Sources: the paper's equations (Kien 2025 §2.1, as written in
the project's paper notes (shared/paper-notes.md, outside the repository)), transcribed again below without importing
``mpcsmc_cli``; the flatness inverse of those equations derived in the
comments; the closed loop's own open-loop runs for the protocol test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mpcsmc_cli.controllers.base import StepOutput
from mpcsmc_cli.plant import (dynamics, friction_tangent, motor_rates, required_current, required_current_rate,
                              required_voltage, steady_speed)
from mpcsmc_cli.scenario import PlantParams, load_scenario
from mpcsmc_cli.simulation import simulate

PAPER = PlantParams()
SCENARIOS = __import__("pathlib").Path(__file__).resolve().parents[1] / "scenarios"


def paper_notes_rates(x, u, d, J, b, K, R, L, c, a):
    """ẋ of paper-notes: θ̇ = ω; ω̇ = (K i − b ω − c tanh(a ω) + d)/J; i̇ = (u − R i − K ω)/L (one state)."""
    theta, w, i = (float(v) for v in x)
    return np.array([w, (K * i - b * w - c * math.tanh(a * w) + d) / J, (u - R * i - K * w) / L])


STATES = np.array([[0.0, 0.0, 0.0], [1.0, 0.3, -2.0], [-3.0, -0.05, 5.0], [7.0, 11.0, 20.0], [0.2, -4.0, -0.7]])


@pytest.mark.parametrize("K", [0.01, 0.5])
def test_one_state_is_the_paper_notes_transcription_to_the_bit(K):
    # the single-state path uses math.tanh and the same operation order as the transcription: equal exactly
    p = PlantParams(K=K)
    for x in STATES:
        for u, d in [(0.0, 0.0), (12.0, 0.3), (-24.0, -0.5)]:
            ref = paper_notes_rates(x, u, d, p.J, p.b, K, p.R, p.L, 0.2, 5.0)
            assert np.array_equal(dynamics(0.0, tuple(x), u, d, p), ref)
            assert motor_rates(float(x[1]), float(x[2]), u, d, p, math.tanh) == (ref[1], ref[2])


def test_batch_of_shape_leading_axes_matches_the_transcription():
    rng = np.random.default_rng(11)
    X = rng.normal(0.0, 3.0, size=(4, 6, 3))
    U = rng.uniform(-24, 24, size=(4, 6))
    D = rng.normal(0.0, 0.5, size=(4, 6))
    F = dynamics(0.0, X, U, D, PAPER)
    assert F.shape == (4, 6, 3)
    for idx in np.ndindex(4, 6):
        ref = paper_notes_rates(X[idx], U[idx], D[idx], 0.01, 0.1, 0.01, 1.0, 0.5, 0.2, 5.0)
        # numpy's tanh on arrays may differ from libm's in the last ulp: rel 1e-14 (ω̇ ~ 1e3 from O(1) terms / J)
        np.testing.assert_allclose(F[idx], ref, rtol=1e-14, atol=1e-12)


def test_broadcast_parameters_give_one_row_per_plant():
    # three plants (K = 0.01, 0.1, 0.5) against five states: parameters of shape (3, 1), states (5, 3)
    Ks = np.array([0.01, 0.1, 0.5])
    batch = PAPER.model_copy(update={"K": Ks[:, None]})
    F = dynamics(0.0, STATES, 6.0, 0.2, batch)
    assert F.shape == (3, 5, 3)
    for a, K in enumerate(Ks):
        for j, x in enumerate(STATES):
            np.testing.assert_allclose(F[a, j], paper_notes_rates(x, 6.0, 0.2, 0.01, 0.1, K, 1.0, 0.5, 0.2, 5.0),
                                       rtol=1e-14, atol=1e-12)
    # one state against the three plants
    G = dynamics(0.0, (0.0, 1.0, 2.0), 6.0, 0.2, PAPER.model_copy(update={"K": Ks}))
    assert G.shape == (3, 3)
    np.testing.assert_allclose(G[2], paper_notes_rates((0, 1, 2), 6.0, 0.2, 0.01, 0.1, 0.5, 1.0, 0.5, 0.2, 5.0),
                               rtol=1e-14)


def test_minus_zero_disturbance_is_an_exact_no_op():
    # the SMC's d-free ω̇ passes d = −0.0: x + (−0.0) == x for every float, the sign of zero included
    rng = np.random.default_rng(3)
    for w, i in rng.normal(0, 5, size=(200, 2)).tolist() + [(0.0, 0.0), (0.0, -0.0), (-0.0, 0.0)]:
        bare = (PAPER.K * i - PAPER.b * w - PAPER.friction_coulomb * math.tanh(PAPER.friction_slope * w)) / PAPER.J
        got = motor_rates(w, i, 0.0, -0.0, PAPER, math.tanh)[0]
        assert got == bare and math.copysign(1.0, got) == math.copysign(1.0, bare)


def test_friction_tangent_is_value_and_derivative():
    # f_nl(v) = 0.2 tanh(5 v); f_nl'(v) = 1 − tanh²(5 v): at v = 0.1, 0.09242343145 and 0.7864477329
    f, s = friction_tangent(0.1, PAPER, math.tanh)
    assert f == pytest.approx(0.09242343145, rel=1e-10)
    assert s == pytest.approx(0.7864477329, rel=1e-9)
    v = np.linspace(-2, 2, 41)
    f, s = friction_tangent(v, PAPER)
    h = 1e-6
    np.testing.assert_allclose(s, (0.2 * np.tanh(5 * (v + h)) - 0.2 * np.tanh(5 * (v - h))) / (2 * h), rtol=1e-7,
                               atol=1e-9)


def test_required_inputs_invert_the_rates():
    # along ω = w(t) with ω̇ = ẇ: i = required_current makes the speed row give ẇ, and
    # u = required_voltage(w, i, di) makes the current row give di (both from the transcription)
    rng = np.random.default_rng(5)
    w, wd, d, di = rng.normal(0, 3, size=(4, 50))
    i = required_current(w, wd, d, PAPER)
    u = required_voltage(w, i, di, PAPER)
    for k in range(50):
        rates = paper_notes_rates((0.0, w[k], i[k]), u[k], d[k], 0.01, 0.1, 0.01, 1.0, 0.5, 0.2, 5.0)
        assert rates[1] == pytest.approx(wd[k], rel=1e-9, abs=1e-9)
        assert rates[2] == pytest.approx(di[k], rel=1e-9, abs=1e-9)
    # di/dt of the required current along w(t) = sin t (d = 0): central difference of required_current
    t = np.linspace(0, 3, 31)
    h = 1e-5

    def i_of(tt):
        return required_current(np.sin(tt), np.cos(tt), 0.0, PAPER)

    np.testing.assert_allclose(required_current_rate(np.sin(t), np.cos(t), -np.sin(t), 0.0, PAPER),
                               (i_of(t + h) - i_of(t - h)) / (2 * h), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("u,K,d", [(24.0, 0.01, 0.0), (24.0, 0.5, 0.0), (-7.0, 0.1, 0.3), (0.5, 0.01, -0.1)])
def test_steady_speed_is_the_root_of_the_torque_balance(u, K, d):
    from scipy.optimize import brentq

    p = PlantParams(K=K)

    def balance(w):  # K (u − K w)/R − b w − 0.2 tanh(5 w) + d = 0, from i̇ = 0 and ω̇ = 0 (paper-notes)
        return K * (u - K * w) / 1.0 - 0.1 * w - 0.2 * math.tanh(5.0 * w) + d

    root = brentq(balance, -1e4, 1e4, xtol=1e-15, rtol=1e-15)
    assert steady_speed(u, p, d) == pytest.approx(root, rel=1e-12, abs=1e-14)


def test_steady_speed_is_brentqs_root_to_the_bit_over_random_plants():
    """The float bisection lands on the float scipy's brentq gives once its root is stepped to the sign
    change of the floating-point ω̇ (tests/independent.steady_speed_by_brentq), over random motors."""
    from tests.independent import steady_speed_by_brentq

    rng = np.random.default_rng(11)
    for k in range(400):
        p = PlantParams(K=float(rng.uniform(0.001, 2)), R=float(rng.uniform(0.1, 10)), b=float(rng.uniform(0, 1)),
                        friction_coulomb=float(rng.uniform(0, 1)), friction_slope=float(rng.uniform(0.1, 100)))
        u = float(rng.uniform(-50, 50)) if k % 7 else 0.0
        d = float(rng.uniform(-1, 1)) if k % 3 else 0.0
        assert steady_speed(u, p, d) == steady_speed_by_brentq(u, p, d), (p, u, d)


def test_steady_speed_of_the_bundled_scenarios_is_v01s_bisection_to_the_bit():
    # the values v0.1's 200-step bisection returned (compare's authority summary, max_speed)
    expected = {"paper": 0.44550127578856935, "authority": 33.71428571428571}
    for name, w in expected.items():
        sc = load_scenario(SCENARIOS / f"{name}.toml")
        assert steady_speed(sc.actuator.u_max, sc.plant, 0.0) == w


# --- item 4: a controller from outside the package -------------------------------------------------


class HeldVoltage:
    """A controller written here, not in mpcsmc_cli: u = u0 from the first sample on."""

    name = "held-voltage"

    def __init__(self, u0: float):
        self.u0 = u0
        self.resets = 0

    def reset(self, scenario, reference):
        self.resets += 1
        self.n_reference = len(reference.r)
        self.u_max = scenario.actuator.u_max

    def step(self, k, t, x):
        return StepOutput(u=max(-self.u_max, min(self.u_max, self.u0)))

    def preview_samples(self, scenario):
        return 7

    def diagnostics(self, trajectory, plant):
        # a made-up Lyapunov-like trace (½ ω²) and design figures, to see them come back
        return {"V": 0.5 * trajectory["omega"] ** 2, "V_dot": np.zeros(len(trajectory["t"])),
                "controller_info": {"u0": self.u0, "plant_K": plant.K}}


def test_simulate_runs_a_controller_object_from_outside_the_package():
    sc = load_scenario(SCENARIOS / "authority.toml").with_updates(simulation={"T": 2.0})
    ctrl = HeldVoltage(5.0)
    res = simulate(sc, ctrl)
    assert ctrl.resets == 1 and res.controller == "held-voltage"
    assert ctrl.n_reference == sc.n_steps + 7 + 1  # its own preview was asked for
    # the same run as the package's open-loop voltage step at t = 0 (u = 5 V from sample 0 on)
    ref = simulate(sc.with_updates(open_loop={"u": 5.0, "step_time": 0.0}), "open-loop")
    for c in ("theta", "omega", "current", "u", "e"):
        assert np.array_equal(res.trajectory[c], ref.trajectory[c]), c
    assert res.metrics["ISE"] == ref.metrics["ISE"]
    # its diagnostics come back in the result
    np.testing.assert_array_equal(res.trajectory["V"], 0.5 * res.trajectory["omega"] ** 2)
    assert res.timing["controller_info"] == {"u0": 5.0, "plant_K": sc.plant.K}
    assert res.timing["mpc_solve_us"] is None and res.solver_failures == {}
    assert np.isnan(ref.trajectory["V"]).all()


def test_a_controller_without_the_optional_methods_runs():
    class Bare:
        name = "bare"

        def reset(self, scenario, reference):
            pass

        def step(self, k, t, x):
            return StepOutput(u=0.0)

    sc = load_scenario(SCENARIOS / "paper.toml").with_updates(simulation={"T": 1.0})
    res = simulate(sc, Bare())
    ref = simulate(sc, "open-loop")
    assert np.array_equal(res.trajectory["theta"], ref.trajectory["theta"])
    assert np.isnan(res.trajectory["V"]).all() and "controller_info" not in res.timing


def test_package_controllers_report_through_the_protocol():
    from mpcsmc_cli.controllers import make_controller

    sc = load_scenario(SCENARIOS / "paper.toml").with_updates(simulation={"T": 1.0})
    hyb = simulate(sc, make_controller("hybrid"))
    assert np.isfinite(hyb.trajectory["V"]).all() and "active_set_fallbacks" in hyb.timing
    assert hyb.timing["mpc_solve_us"] is not None
    by_name = simulate(sc, "hybrid")
    for c in ("theta", "u", "V", "V_dot"):
        assert np.array_equal(hyb.trajectory[c], by_name.trajectory[c]), c
