"""Speed control and step experiments: the CTMS DC Motor Speed example (issue 14).

Sources of the numbers:
- CTMS = University of Michigan "Control Tutorials for MATLAB and Simulink",
  DC Motor Speed: System Modeling / PID Controller Design (ctms.engin.umich.edu):
  J = 0.01, b = 0.1, K = 0.01, R = 1, L = 0.5; ω/V = K/((J s + b)(L s + R) + K²);
  1 V gives 0.1 rad/s, settling (2 %) ≈ 2.07 s; PID (100, 200, 10) meets
  settling < 2 s, overshoot < 5 %, steady-state error < 1 % on a 1 rad/s step.
- closed forms computed in the tests (DC gain K/(bR + K²), the two-real-pole
  step response and its integral);
- python-control's ``step_info`` / ``feedback`` / ``stability_margins`` on the
  same transfer functions, built here independently of the package.
"""

from __future__ import annotations

import json
import math

import control as ct
import numpy as np
import pytest

from mpcsmc_cli.metrics import STEP_FINAL_WINDOW, STEP_METRIC_NAMES, step_metrics
from mpcsmc_cli.scenario import load_scenario
from mpcsmc_cli.simulation import simulate
from forked_cli import run_mpcsmc  # noqa: E402

# CTMS DC Motor Speed: System Modeling, "Physical setup"
J, B, K, R, L = 0.01, 0.1, 0.01, 1.0, 0.5
# CTMS DC Motor Speed: PID Controller Design, final gains and requirements
KP, KI, KD = 100.0, 200.0, 10.0
SPEC_SETTLING, SPEC_OVERSHOOT, SPEC_SSE = 2.0, 5.0, 0.01
STEP_TIME = 0.1  # the bundled scenario's step instant (its comment says why)


def plant_tf():
    s = ct.tf("s")
    return K / ((J * s + B) * (L * s + R) + K**2)


def cli_json(*args: str) -> dict:
    out = run_mpcsmc(["simulate", *args, "--json"], timeout=600)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


# ---------------------------------------------------------------------------
# The outside checks of the issue, through the command line
# ---------------------------------------------------------------------------


def test_open_loop_one_volt_step_matches_step_info_of_the_ctms_transfer_function():
    d = cli_json("ctms-speed", "-c", "open-loop", "--set", "open_loop.u=1")
    assert d["status"] == "ok"
    step = d["metrics"]["step"]
    info = ct.step_info(plant_tf(), T=np.linspace(0, 10, 100001))
    assert info["SteadyStateValue"] == pytest.approx(K / (B * R + K**2), rel=1e-12)
    assert abs(step["steady_state_value"] - info["SteadyStateValue"]) < 1e-3
    assert step["settling_time"] == pytest.approx(info["SettlingTime"], rel=0.01)
    assert step["settling_time"] == pytest.approx(2.07, abs=0.02)  # CTMS's figure
    assert step["steady_state_value"] == pytest.approx(0.1, abs=1e-3)  # CTMS: "0.1 rad/s"


def test_pid_speed_step_matches_the_continuous_ctms_closed_loop():
    d = cli_json("ctms-speed", "-c", "pid")
    sc = load_scenario("ctms-speed")
    assert (sc.simulation.Ts, sc.simulation.integrator, sc.reference.step_time) == (0.001, "rk4", STEP_TIME)
    step = d["metrics"]["step"]
    s = ct.tf("s")
    closed = ct.feedback((KP + KI / s + KD * s) * plant_tf(), 1)
    # a 0.1 ms grid (ten points per simulation sample): the same overshoot to 1e-7 and settling time to 0.03 ms
    # as a 10 us grid, at a tenth of the cost
    info = ct.step_info(closed, T=np.linspace(0, 5, 50001))
    assert abs(step["overshoot"] - info["Overshoot"]) < 1.0
    assert step["settling_time"] == pytest.approx(info["SettlingTime"], rel=0.05)
    assert abs(step["steady_state_value"] - info["SteadyStateValue"]) < 1e-3
    # CTMS's design asks for about 10 kV for one sample at the step (Kd * 1 rad/s / Ts), which the limit lets through
    assert d["metrics"]["peak_abs_u"] == pytest.approx(KD * 1.0 / 0.001, rel=0.02)
    assert d["metrics"]["time_in_saturation"] == 0.0


@pytest.mark.parametrize("controller", ["pid", "mpc", "hybrid", "smc"])
def test_controllers_meet_the_ctms_specs_on_the_bundled_scenario(controller):
    sc = load_scenario("ctms-speed")
    assert (sc.specs.settling_time, sc.specs.overshoot, sc.specs.steady_state_error) == (
        SPEC_SETTLING, SPEC_OVERSHOOT, SPEC_SSE)
    res = simulate(sc, controller)
    step = res.metrics["step"]
    assert res.status == "ok"
    assert step["settling_time"] < SPEC_SETTLING
    assert step["overshoot"] < SPEC_OVERSHOOT
    assert step["steady_state_error"] < SPEC_SSE


def test_a_step_at_t0_loses_the_derivative_kick():
    # with e_{-1} = e_0 the sampled PID sees no jump of e at k = 0: the issue's ≈ 11 % overshoot
    res = simulate(load_scenario("ctms-speed", ["reference.step_time=0"]), "pid")
    assert 9.0 < res.metrics["step"]["overshoot"] < 13.0
    assert res.metrics["peak_abs_u"] < 200.0  # no 10 kV kick


# ---------------------------------------------------------------------------
# Closed forms
# ---------------------------------------------------------------------------


def test_open_loop_step_follows_the_closed_form_speed_and_angle():
    """ω and θ of the linear motor after a 1 V step at t0 (no friction, no disturbance).

    Poles p1, p2 of (J s + b)(L s + R) + K² (real, distinct); G0 = K/(bR + K²):
    ω(τ) = G0 (1 + (p2 e^{p1 τ} − p1 e^{p2 τ})/(p1 − p2)),
    θ(τ) = G0 (τ + (p2/p1 (e^{p1 τ} − 1) − p1/p2 (e^{p2 τ} − 1))/(p1 − p2)).
    """
    res = simulate(load_scenario("ctms-speed", ["open_loop.u=1"]), "open-loop")
    p1, p2 = np.roots([J * L, J * R + B * L, B * R + K**2])
    assert abs(p1.imag) < 1e-12 and abs(p2.imag) < 1e-12
    p1, p2 = p1.real, p2.real
    G0 = K / (B * R + K**2)
    t = res.trajectory["t"]
    tau = np.clip(t - STEP_TIME, 0, None)
    w = G0 * (1 + (p2 * np.exp(p1 * tau) - p1 * np.exp(p2 * tau)) / (p1 - p2))
    th = G0 * (tau + (p2 / p1 * (np.exp(p1 * tau) - 1) - p1 / p2 * (np.exp(p2 * tau) - 1)) / (p1 - p2))
    # RK4 with 4 sub-steps of 0.25 ms on poles of about −2 and −10 1/s: error far below 1e-9
    assert np.max(np.abs(res.trajectory["omega"] - w)) < 1e-9
    assert np.max(np.abs(res.trajectory["theta"] - th)) < 1e-9
    assert np.array_equal(res.trajectory["u"], np.where(np.arange(len(t)) >= 100, 1.0, 0.0))


def test_dc_gain_and_required_voltage_in_speed_terms():
    from mpcsmc_cli.analysis import feasibility
    from mpcsmc_cli.analysis.linear import model_at, operating_point

    sc = load_scenario("ctms-speed")
    m = model_at(operating_point(0.0), sc.plant, sc.simulation.Ts)
    assert m["dc_gain_speed"] == pytest.approx(K / (B * R + K**2), rel=1e-12)  # 0.0999 rad/s per V
    assert m["dc_gain_speed"] == pytest.approx(0.0999, abs=1e-4)
    # flat output θ: holding ω = 1 rad/s needs i = b ω/K and u = R i + K ω = (bR + K²)/K ω
    f = feasibility(sc)
    assert f.peak_voltage == pytest.approx((B * R + K**2) / K, rel=1e-12)
    assert f.peak_current == pytest.approx(B / K, rel=1e-12)
    assert f.peak_speed == pytest.approx(1.0)


def test_speed_pid_margins_are_python_controls_margins_of_the_ctms_loop():
    from mpcsmc_cli.analysis import linear as lin

    sc = load_scenario("ctms-speed")
    m_rest = lin.model_at(lin.operating_point(0.0), sc.plant, sc.simulation.Ts)
    pid = lin.pid_analysis(sc, m_rest)
    s = ct.tf("s")
    loop = (KP + KI / s + KD * s) * plant_tf()
    gm, pm, *_ = ct.stability_margins(loop)
    assert pid["continuous"]["margins"]["pm"] == pytest.approx(pm, rel=1e-6)
    assert pid["continuous"]["stable"]
    expected = np.sort_complex(ct.feedback(loop, 1).poles())
    assert np.allclose(np.sort_complex(pid["continuous"]["closed_loop_poles"]), expected, atol=1e-6)


def test_speed_surface_dynamics_and_equivalent_control_agree():
    from mpcsmc_cli.analysis.linear import sliding_dynamics
    from mpcsmc_cli.controllers.smc import du_sensitivity

    sc = load_scenario("ctms-speed")
    l1, l2, _ = sc.smc.lam
    ss = sliding_dynamics(sc.smc, sc.plant, quantity="speed")
    assert np.allclose(ss["eigenvalues"], [-l1 / l2])
    assert np.allclose(ss["eigenvalues_equivalent_control"], [-l1 / l2], atol=1e-9)
    assert du_sensitivity(sc.smc, sc.plant, "speed") == pytest.approx(-l2 * K / (J * L))


# ---------------------------------------------------------------------------
# Step metrics against python-control's step_info on the same data
# ---------------------------------------------------------------------------


def test_step_metrics_equal_step_info_on_the_same_time_series():
    s = ct.tf("s")
    wn, zeta = 4.0, 0.3
    sys2 = 2.5 * wn**2 / (s**2 + 2 * zeta * wn * s + wn**2)
    T = np.linspace(0, 8, 8001)
    y = ct.step_response(sys2, T).outputs
    # the final value: the mean of the final window (the last STEP_FINAL_WINDOW = 10 % of the 8001 samples
    # after the step), handed to step_info as its final_output
    y_final = float(np.mean(y[-int(STEP_FINAL_WINDOW * len(y)):]))
    info = ct.step_info(y, T, final_output=y_final)
    # the same response delayed by 0.5 s and offset by y0 = 3: figures measured from the step instant and from y0
    t_shift = np.concatenate([np.arange(500) * 1e-3, 0.5 + T])
    y_shift = 3.0 + np.concatenate([np.zeros(500), y])
    got = step_metrics(t_shift, y_shift, 0.5, r_final=3.0 + 2.5)
    assert got["rise_time"] == pytest.approx(info["RiseTime"], abs=1e-12)
    assert got["settling_time"] == pytest.approx(info["SettlingTime"], abs=1e-12)
    assert got["overshoot"] == pytest.approx(info["Overshoot"], rel=1e-9)
    assert got["peak"] == pytest.approx(3.0 + info["Peak"], rel=1e-12)
    assert got["peak_time"] == pytest.approx(info["PeakTime"], abs=1e-12)
    assert got["steady_state_value"] == pytest.approx(3.0 + info["SteadyStateValue"], rel=1e-12)
    # closed form: overshoot 100 exp(−ζπ/√(1−ζ²)) of a second-order system (to the grid's resolution)
    assert got["overshoot"] == pytest.approx(100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2)), rel=1e-3)
    assert got["steady_state_error"] == pytest.approx(abs(2.5 - y_final), abs=1e-12)
    assert got["final_window_settled"] == 1.0
    # cut before it settles (t < 2 s, ζ ωn = 1.2/s): the same figures from its own final window, flagged unsettled
    cut = step_metrics(t_shift[:2500], y_shift[:2500], 0.5, r_final=3.0 + 2.5)
    assert cut["final_window_settled"] == 0.0


def test_step_metrics_are_nan_when_nothing_steps():
    t = np.arange(100) * 0.01
    got = step_metrics(t, np.zeros(100), 0.2, r_final=1.0)
    assert set(got) == {*STEP_METRIC_NAMES, "final_window_settled"} and all(math.isnan(v) for v in got.values())


def test_the_step_block_is_absent_outside_step_experiments():
    paper = load_scenario("paper", ["simulation.T=0.5"])
    for c in ("pid", "open-loop"):
        assert "step" not in simulate(paper, c).metrics
    # a step reference makes every closed-loop run a step experiment, in position mode too
    pos = load_scenario("authority", ["reference.kind=step", "simulation.T=2", "disturbance.noise_std=0"])
    step = simulate(pos, "pid").metrics["step"]
    assert set(step) == {*STEP_METRIC_NAMES, "final_window_settled"}
    res = simulate(pos, "pid")
    theta = res.trajectory["theta"]
    final = float(np.mean(theta[-int(STEP_FINAL_WINDOW * len(theta)):]))  # the step is at t = 0: all samples after
    assert step["steady_state_value"] == pytest.approx(final, rel=1e-12)
    assert step["steady_state_error"] == pytest.approx(abs(1.0 - final))


# ---------------------------------------------------------------------------
# Reference kinds, the open-loop voltage, the quantity
# ---------------------------------------------------------------------------


def test_trapezoid_move_positions_speeds_and_accelerations():
    from mpcsmc_cli.reference import trapezoid_move

    t = np.linspace(0, 6, 60001)
    pos, vel, acc = trapezoid_move(t, distance=-3.0, speed=1.5, accel=2.0, t0=0.5)
    # accelerate 0.75 s (0.5625 rad), cruise (3 − 1.125)/1.5 = 1.25 s, decelerate 0.75 s: ends at 3.25 s
    assert pos[-1] == pytest.approx(-3.0)
    assert vel.min() == pytest.approx(-1.5) and acc.min() == pytest.approx(-2.0) and acc.max() == pytest.approx(2.0)
    end = 0.5 + 0.75 + 1.25 + 0.75
    assert np.all(pos[t >= end] == -3.0) and np.all(pos[t <= 0.5] == 0.0)
    assert np.allclose(np.gradient(pos, t), vel, atol=2e-3)
    assert np.allclose(np.gradient(vel, t)[np.abs(np.gradient(acc, t)) == 0], acc[np.abs(np.gradient(acc, t)) == 0],
                       atol=1e-6)
    # too short for the cruise speed: a triangle with peak √(D a)
    _, vel, _ = trapezoid_move(t, distance=0.5, speed=5.0, accel=2.0)
    assert vel.max() == pytest.approx(1.0, abs=1e-3)


def test_reference_kinds_and_their_derivatives_on_the_grid():
    from mpcsmc_cli.reference import sample_reference

    base = load_scenario("ctms-speed").reference
    ramp = sample_reference(base.model_copy(update=dict(kind="ramp", ramp_slope=2.0, ramp_time=0.1)), 0.01, 100)
    assert ramp.r[10] == 0.0 and ramp.r[50] == pytest.approx(0.8) and ramp.rd[9] == 0.0 and ramp.rd[10] == 2.0
    speed_move = sample_reference(base.model_copy(update=dict(kind="trapezoid", move_distance=1.0, move_speed=1.0,
                                                              move_accel=4.0)), 0.001, 2000)
    pos_move = sample_reference(base.model_copy(update=dict(kind="trapezoid", quantity="position", move_distance=1.0,
                                                            move_speed=1.0, move_accel=4.0)), 0.001, 2000)
    assert np.array_equal(speed_move.r, pos_move.rd) and np.array_equal(speed_move.rd, pos_move.rdd)
    assert pos_move.r[-1] == pytest.approx(1.0)
    step = sample_reference(base, 0.001, 200)
    assert step.r[99] == 0.0 and step.r[100] == 1.0  # t = 0.1 s is sample 100 whatever k Ts rounds to


def test_speed_mode_runs_a_trapezoid_move_with_every_controller():
    sc = load_scenario("ctms-speed", ["reference.kind=trapezoid", "reference.move_distance=2",
                                      "reference.move_speed=1", "reference.move_accel=2", "simulation.T=3"])
    for c in ("pid", "mpc", "smc", "hybrid"):
        res = simulate(sc, c)
        assert res.status == "ok" and "step" not in res.metrics
        assert res.metrics["RMS_e"] < 0.1  # rad/s: a feasible move, tracked
        assert np.array_equal(res.trajectory["e"], res.trajectory["r"] - res.trajectory["omega"])


def test_open_loop_voltage_is_saturated_and_zero_by_default():
    sc = load_scenario("ctms-speed", ["open_loop.u=-200", "actuator.u_max=24", "simulation.T=1"])
    u = simulate(sc, "open-loop").trajectory["u"]
    assert np.all(u[:100] == 0.0) and np.all(u[100:] == -24.0)
    assert np.all(simulate(load_scenario("ctms-speed", ["simulation.T=1"]), "open-loop").trajectory["u"] == 0.0)


def test_mpc_output_tracking_of_the_speed_weights_omega_alone():
    from mpcsmc_cli.tracking import output_row, state_targets, state_weights

    sc = load_scenario("ctms-speed", ["mpc.tracking=output"])
    assert np.array_equal(state_weights(sc.mpc, "speed"), [0.0, sc.mpc.Q[1], 0.0])
    assert np.array_equal(output_row("speed"), [[0.0, 1.0, 0.0]])
    from mpcsmc_cli.reference import sample_reference

    x_ref = state_targets(sample_reference(sc.reference, 0.001, 200), sc.plant, "speed")
    assert x_ref[150, 1] == 1.0 and x_ref[150, 2] == pytest.approx(B / K)  # i holding 1 rad/s: b ω/K
    res = simulate(sc, "mpc")
    assert res.status == "ok" and res.metrics["step"]["steady_state_error"] < SPEC_SSE


# ---------------------------------------------------------------------------
# Specs in analyze and compare; bad input
# ---------------------------------------------------------------------------


def test_analyze_turns_the_specs_into_pass_fail_rows():
    from mpcsmc_cli.analysis import analyze

    a = analyze(load_scenario("ctms-speed"), bound=False).to_json()
    rows = {c["name"]: c for c in a["checks"]}
    for c in ("pid", "mpc"):
        assert rows[f"specs met by {c}"]["status"] == "pass", rows[f"specs met by {c}"]
    assert a["quantity"] == "speed" and a["specs"]["limits"] == {
        "settling_time": SPEC_SETTLING, "overshoot": SPEC_OVERSHOOT, "steady_state_error": SPEC_SSE}
    tight = analyze(load_scenario("ctms-speed", ["specs.settling_time=0.2"]), bound=False).to_json()
    assert {c["name"]: c["status"] for c in tight["checks"]}["specs met by pid"] == "fail"  # 0.256 s > 0.2 s
    # step specs on a move that is not a step: they do not apply (warn), ISE still does
    move = analyze(load_scenario("ctms-speed", ["reference.kind=trapezoid", "simulation.T=2"]), bound=False).to_json()
    assert {c["name"]: c["status"] for c in move["checks"]}["specs met by pid"] == "warn"
    move = analyze(load_scenario("ctms-speed", ["reference.kind=trapezoid", "simulation.T=2", "specs.ISE=1"]),
                   bound=False).to_json()
    assert {c["name"]: c["status"] for c in move["checks"]}["specs met by pid"] == "pass"


def test_compare_reports_step_figures_and_specs_only_when_asked():
    from mpcsmc_cli.comparison import run_comparison

    # T = 3 s: settled by then (at T = 2 s the final window, 1.8-2 s, still decays from the 1 % overshoot: its
    # mean is 1.00056 and the settling time 0.258 s; at 3 s and 5 s both give 0.256 s)
    payload = run_comparison(load_scenario("ctms-speed", ["simulation.T=3", "specs.peak_u=5000"]),
                             controllers=["pid", "mpc"], baseline="pid", seeds=[0], jobs=1, with_bound=False).to_json()
    assert payload["step"]["pid"]["settling_time"]["mean"] == pytest.approx(0.256, abs=0.002)
    v = payload["specs"]["controllers"]
    assert v["mpc"]["passed"] and not v["pid"]["passed"]  # the PID's 10 kV kick breaks peak_u < 5000 V
    # the unpowered motor is no step experiment: its step specs do not apply, its peak_u does (0 V)
    assert v["open-loop"]["specs"]["settling_time"]["passed"] is None and v["open-loop"]["passed"] is True
    assert not v["pid"]["specs"]["peak_u"]["passed"] and v["pid"]["specs"]["overshoot"]["passed"]
    plain = run_comparison(load_scenario("paper", ["simulation.T=0.5"]), controllers=["pid", "open-loop"],
                           baseline="pid", seeds=[0], jobs=1, with_bound=False).to_json()
    assert "step" not in plain and "specs" not in plain


@pytest.mark.parametrize("setting, key", [
    ("reference.quantity=velocity", "reference.quantity"),
    ("reference.move_speed=0", "reference.move_speed"),
    ("reference.move_accel=-1", "reference.move_accel"),
    ("open_loop.step_time=-1", "open_loop.step_time"),
    ("open_loop.u=nan", "open_loop.u"),
    ("specs.overshoot=-1", "specs.overshoot"),
    ("specs.settling_time=0", "specs.settling_time"),
    ("smc.surface=paper-literal", "smc.surface"),
    ("mpc.Q=[1,0,0]", "mpc.Q"),
])
def test_bad_speed_settings_are_one_line_errors(setting, key):
    out = run_mpcsmc(["simulate", "ctms-speed", "--set", setting], timeout=120)
    assert out.returncode == 2
    assert out.stdout == "" and len(out.stderr.strip().splitlines()) == 1 and key in out.stderr
    assert "Traceback" not in out.stderr


def test_the_resolved_scenario_round_trips_with_unset_specs():
    from mpcsmc_cli.scenario import dump_scenario, scenario_from_dict

    import tomllib

    for name in ("paper", "ctms-speed"):
        sc = load_scenario(name)
        again = scenario_from_dict(tomllib.loads(dump_scenario(sc)))
        assert again.specs == sc.specs and again.reference == sc.reference and again.open_loop == sc.open_loop
    assert load_scenario("paper").specs.settling_time is None


def test_speed_surface_and_its_derivative_along_the_run():
    """The recorded s is λ1 e + λ2 ė of the speed, and sliding_derivative is its time derivative."""
    from mpcsmc_cli.controllers.smc import sliding_derivative

    sc = load_scenario("ctms-speed", ["simulation.T=1"])
    tr = simulate(sc, "smc").trajectory
    l1, l2, _ = sc.smc.lam
    omega_dot_model = (K * tr["current"] - B * tr["omega"]) / J  # friction off in ctms-speed
    assert np.allclose(tr["s"], l1 * (tr["r"] - tr["omega"]) + l2 * (0.0 - omega_dot_model), rtol=0, atol=1e-9)
    X = np.vstack([tr["theta"], tr["omega"], tr["current"]])
    z = np.zeros_like(tr["r"])
    s_dot = sliding_derivative(X, tr["u"], tr["d"], z, z, z, sc.smc, sc.plant, "speed")
    fd = np.diff(tr["s"]) / sc.simulation.Ts
    k = np.arange(len(fd))
    away = (k < 99) | (k > 100)  # the reference jumps between samples 99 and 100
    err = np.abs(fd - s_dot[:-1])[away]
    # one-sided difference over a sample against the derivative at its start: O(Ts s̈)
    assert np.median(err) < 1e-4 * np.abs(s_dot).max() and err.max() < 0.02 * np.abs(s_dot).max()


def test_report_of_the_speed_step_shows_step_figures_specs_and_speed_units(tmp_path):
    from mpcsmc_cli.report.build import report_from_scenario

    sc = load_scenario("ctms-speed", ["simulation.T=1"])
    out = report_from_scenario(sc, controllers=["pid", "mpc"], baseline="pid", seeds=1, dest=tmp_path / "rep",
                               pdf=False, jobs=1)
    html = out.html.read_text(encoding="utf-8")
    assert 'id="step-table"' in html and 'id="specs-table"' in html
    assert "settling time 2 % [s]" in html and "steady-state error [rad/s]" in html
    assert "ISE [(rad/s)² s]" in html and "ISE [rad² s]" not in html
    assert (tmp_path / "rep" / "figures" / "step.svg").is_file()
    assert "speed [rad/s]" in (tmp_path / "rep" / "figures" / "tracking.svg").read_text(encoding="utf-8")


def test_simulate_and_compare_print_step_figures_and_specs():
    sim = run_mpcsmc(["simulate", "ctms-speed", "-c", "pid"], timeout=300)
    assert sim.returncode == 0, sim.stderr
    assert "settling time 2 % [s]" in sim.stdout and "ISE [(rad/s)² s]" in sim.stdout
    assert "specs: settling_time 0.256 < 2 ✓" in " ".join(sim.stdout.split())
    cmp = run_mpcsmc(["compare", "ctms-speed", "--controllers", "pid", "--seeds", "1", "--jobs", "1", "--set",
                      "simulation.T=1", "--set", "specs.peak_u=5000"], timeout=600,
                     env={**__import__("os").environ, "COLUMNS": "200"})
    assert cmp.returncode == 0, cmp.stderr
    lines = {ln.split("│")[1].strip(): ln for ln in cmp.stdout.splitlines() if ln.count("│") > 3}
    spec_rows = [ln for ln in cmp.stdout.splitlines() if "✗" in ln or "n/a" in ln]
    assert any(ln.split("│")[1].strip() == "pid" and "fail" in ln for ln in spec_rows)  # 10 kV > 5000 V
    assert any(ln.split("│")[1].strip() == "open-loop" and "n/a" in ln for ln in spec_rows)
    assert "rise time 10-90 % [s]" in cmp.stdout and "pid" in lines
