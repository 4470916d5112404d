"""[implementation]: the computation delay, the quantisers and the deadband in the loop (issue 22).

The references are written here, independently of :mod:`mpcsmc_cli.implementation`: a plain Euler loop of
the motor (the equations of paper §2.1, in the order :func:`mpcsmc_cli.plant.motor_rates` documents, so the
arithmetic is the same to the bit) with the documented PID law (paper-notes item 7), fed the run's recorded
disturbance; the encoder, the current sensor and the PWM as numpy floor/round of the issue's formulas.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mpcsmc_cli.errors import InputError
from mpcsmc_cli.reference import sample_reference
from mpcsmc_cli.scenario import dump_scenario, load_scenario
from mpcsmc_cli.simulation import simulate, simulate_batch


def reference_loop(sc, d_samples, delay=0, counts=0, velocity="state", i_lsb=0.0, u_lsb=0.0, deadband=0.0):
    """The PID loop of ``sc`` (Euler) with the issue's conventions written out: measured θ, ω, i; output c_k
    clipped; applied v_k = D(Q(c_{k−d})), 0 V for k < d. Returns the true states, c and v per sample."""
    p, pid, Ts, N = sc.plant, sc.pid, sc.simulation.Ts, sc.n_steps
    u_max = sc.actuator.u_max
    r = sample_reference(sc.reference, Ts, N + sc.mpc.Np + 1).r.tolist()
    q = 2 * math.pi / counts if counts else 0.0
    theta = omega = current = 0.0
    integral, e_prev, d_prev = 0.0, None, 0.0
    th_prev = None
    X, C, V = [], [], []
    for k in range(N):
        X.append((theta, omega, current))
        th_m = q * float(np.floor(theta / q)) if q else theta
        om_m = omega if velocity == "state" else (th_m - (th_m if th_prev is None else th_prev)) / Ts
        th_prev = th_m
        _cu_m = i_lsb * float(np.round(current / i_lsb)) if i_lsb else current  # the PID reads θ alone
        e = r[k] - th_m
        ep = e if e_prev is None else e_prev
        d_term = (pid.derivative_filter * d_prev + pid.kd * (e - ep)) / (pid.derivative_filter + Ts)
        integral = integral + e * Ts
        c = max(-u_max, min(u_max, pid.kp * e + pid.ki * integral + d_term))
        e_prev, d_prev = e, d_term
        C.append(c)
        v = 0.0 if k < delay else C[k - delay]
        if u_lsb:
            v = u_lsb * float(np.round(v / u_lsb))
        if deadband and abs(v) <= deadband:
            v = 0.0
        V.append(v)
        dk = float(d_samples[k])
        domega = (p.K * current - p.b * omega - p.friction_coulomb * math.tanh(p.friction_slope * omega) + dk) / p.J
        dcurrent = (v - p.R * current - p.K * omega) / p.L
        theta, omega, current = theta + Ts * omega, omega + Ts * domega, current + Ts * dcurrent
        del om_m, _cu_m
    return np.array(X), np.array(C), np.array(V)


@pytest.fixture(scope="module")
def paper():
    return load_scenario("paper", ["simulation.T=2"])


@pytest.mark.parametrize("delay", [1, 3])
def test_a_delay_is_the_ideal_pid_shifted_by_hand(paper, delay):
    sc = paper.with_updates(implementation={"delay_samples": delay})
    res = simulate(sc, "pid")
    X, C, V = reference_loop(sc, res.trajectory["d"], delay=delay)
    tr = res.trajectory
    assert np.array_equal(np.column_stack([tr["theta"], tr["omega"], tr["current"]]), X)
    assert np.array_equal(tr["u"], C)
    assert np.array_equal(tr["u_applied"], V)
    assert np.all(V[:delay] == 0.0) and np.array_equal(V[delay:], C[:-delay])
    # the measured columns are last, only with effects
    assert list(tr)[-4:] == ["theta_meas", "omega_meas", "current_meas", "u_applied"]


def test_encoder_pwm_and_deadband_against_floor_and_round(paper):
    counts, u_lsb, db = 1024, 24 / 2048, 0.05
    sc = load_scenario("paper", ["simulation.T=2", "implementation.delay_samples=1",
                                 f"implementation.encoder_counts={counts}", f"implementation.voltage_lsb={u_lsb}",
                                 f"implementation.deadband={db}", "implementation.current_lsb=0.01",
                                 'implementation.velocity="difference"'])
    res = simulate(sc, "pid")
    tr = res.trajectory
    X, C, V = reference_loop(sc, tr["d"], delay=1, counts=counts, u_lsb=u_lsb, deadband=db)
    assert np.array_equal(tr["theta"], X[:, 0]) and np.array_equal(tr["u_applied"], V)
    q = 2 * np.pi / counts
    assert np.array_equal(tr["theta_meas"], q * np.floor(tr["theta"] / q))
    assert np.array_equal(tr["current_meas"], 0.01 * np.round(tr["current"] / 0.01))
    th_m = tr["theta_meas"]
    assert tr["omega_meas"][0] == 0.0  # no earlier reading: θ_m,−1 = θ_m,0
    assert np.array_equal(tr["omega_meas"][1:], (th_m[1:] - th_m[:-1]) / sc.simulation.Ts)
    # applied voltages are multiples of the PWM step and never inside the deadband (but 0)
    nz = V[V != 0]
    assert np.array_equal(nz, u_lsb * np.round(nz / u_lsb)) and np.all(np.abs(nz) > db)
    # metrics on the true state: the ISE, IAE, ITAE of e = r − θ (not θ_m)
    e = tr["r"] - X[:, 0]
    t = tr["t"]
    Ts = sc.simulation.Ts
    for name, ref in (("ISE", np.sum(e * e) * Ts), ("IAE", np.sum(np.abs(e)) * Ts),
                      ("ITAE", np.sum(t * np.abs(e)) * Ts)):
        assert res.metrics[name] == pytest.approx(ref, rel=1e-12)
    assert res.metrics["peak_abs_i"] == np.max(np.abs(tr["current"]))
    assert math.isnan(res.metrics["time_over_current_limit"])  # no current_limit: not meaningful


def test_round_is_half_to_even():
    # 0.5 and 2.5 LSB round down to even, 1.5 up (numpy's round): a quarter-volt PWM at 0.125, 0.375 ... V
    sc = load_scenario("paper", ["simulation.T=0.05", "open_loop.u=0.375", "implementation.voltage_lsb=0.25"])
    assert simulate(sc, "open-loop").trajectory["u_applied"][0] == 0.5  # 1.5 LSB -> 2 LSB
    sc = load_scenario("paper", ["simulation.T=0.05", "open_loop.u=0.625", "implementation.voltage_lsb=0.25"])
    assert simulate(sc, "open-loop").trajectory["u_applied"][0] == 0.5  # 2.5 LSB -> 2 LSB


def test_current_limit_metrics_count_the_samples_over_it(paper):
    sc = paper.with_updates(implementation={"current_limit": 5.0})
    res = simulate(sc, "pid")
    i = res.trajectory["current"]
    assert res.metrics["peak_abs_i"] == np.max(np.abs(i))
    assert res.metrics["time_over_current_limit"] == np.count_nonzero(np.abs(i) > 5.0) * sc.simulation.Ts > 0
    # the limit alone does not change the loop (pid is not told): the ideal trajectory
    assert "u_applied" not in res.trajectory
    assert np.array_equal(i, simulate(paper, "pid").trajectory["current"])


@pytest.mark.parametrize("controller", ["pid", "hybrid"])
def test_a_batch_equals_its_single_runs_with_effects(controller):
    sc = load_scenario("paper", ["simulation.T=0.5", "implementation.delay_samples=2",
                                 "implementation.encoder_counts=2048", 'implementation.velocity="difference"',
                                 "implementation.current_lsb=0.02", "implementation.voltage_lsb=0.05"])
    batch = simulate_batch(sc, controller, seeds=[1, 2, 3])
    for seed, res in zip([1, 2, 3], batch):
        one = simulate(sc, controller, seed=seed)
        for c in ("theta", "omega", "current", "u", "u_applied", "theta_meas", "omega_meas", "current_meas"):
            assert np.array_equal(res.trajectory[c], one.trajectory[c]), c
        assert res.metrics == one.metrics or all(
            (a == b) or (a != a and b != b) for a, b in zip(res.metrics.values(), one.metrics.values()))


def test_defaults_leave_the_loop_and_the_saved_scenario_alone(paper):
    res = simulate(paper, "pid")
    assert "u_applied" not in res.trajectory and "[implementation]" not in dump_scenario(paper)
    assert "[implementation]" in dump_scenario(paper.with_updates(implementation={"delay_samples": 1}))


@pytest.mark.parametrize("override, needle", [
    ("implementation.delay_samples=-1", ">= 0"),
    ("implementation.delay_samples=1.5", "integer"),
    ('implementation.velocity="derivative"', "one of"),
    ("implementation.voltage_lsb=1e-300", "between"),
    ("implementation.voltage_lsb=30", "between"),
    ("implementation.current_lsb=1e-300", "at least"),
    ("implementation.ipc=0", "> 0"),
])
def test_bad_implementation_keys_are_refused_naming_the_key(override, needle):
    with pytest.raises(InputError) as err:
        load_scenario("paper", [override])
    assert override.split("=")[0] in str(err.value) and needle in str(err.value)


# --- the current limit of mpc and hybrid (a soft constraint in the MPC's predictions) -------------------

LIMIT = 3.0  # A: the authority reference needs about 2.4 A at its peak (i_ref = (J r'' + b r' + f(r'))/K)


@pytest.fixture(scope="module")
def limited():
    sc = load_scenario("authority", ["simulation.T=5", f"implementation.current_limit={LIMIT}"])
    return sc, {c: simulate(sc, c) for c in ("pid", "mpc", "hybrid")}


def test_reference_current_is_within_the_limit(limited):
    sc, _ = limited
    from mpcsmc_cli.tracking import state_targets

    ref = sample_reference(sc.reference, sc.simulation.Ts, sc.n_steps)
    assert np.max(np.abs(state_targets(ref, sc.plant, "position")[:, 2])) < 0.9 * LIMIT  # a limit it can meet


def test_mpc_and_hybrid_keep_the_limit_pid_does_not(limited):
    sc, runs = limited
    for c in ("mpc", "hybrid"):
        assert runs[c].status == "ok"
        assert runs[c].metrics["peak_abs_i"] <= 1.01 * LIMIT, c
    pid = runs["pid"].metrics
    assert pid["peak_abs_i"] > 1.5 * LIMIT and pid["time_over_current_limit"] > 0  # pid is not told
    # without the limit the MPC does go over it: the limit is what holds it
    free = simulate(sc.with_updates(implementation={"current_limit": 0.0}), "mpc")
    assert free.metrics["peak_abs_i"] > 1.2 * LIMIT


def test_the_fast_soft_constraint_is_the_cvxpy_slack_problem():
    from mpcsmc_cli.controllers.mpc import MPCCore

    sc = load_scenario("authority", [f"implementation.current_limit={LIMIT}"])
    ref = sample_reference(sc.reference, sc.simulation.Ts, sc.n_steps + sc.mpc.Np + 1)
    fast = MPCCore(sc, ref)
    exact = MPCCore(sc.with_updates(mpc={"solver": "cvxpy"}), ref)
    rng = np.random.default_rng(5)
    bound = 0
    for k in range(0, 900, 60):
        x = (float(rng.normal(0, 2)), float(rng.normal(0, 4)), float(rng.uniform(-4, 4)))
        U = fast.solve_moves(k, x)
        G, F = fast.current_rows(x)
        H, g = fast.qp.build(x, fast.scaled_targets[:, k + 1:k + 1 + sc.mpc.Np])
        from mpcsmc_cli.controllers.qp import solve_box_qp

        U0, _, _ = solve_box_qp(H, g, sc.actuator.u_max)
        bound += np.max(np.abs(F + G @ U0)) > LIMIT  # the limit is active at this state
        np.testing.assert_allclose(U, exact.solve_moves(k, x), rtol=0, atol=2e-4 * sc.actuator.u_max)
    assert bound >= 5


def test_the_checklist_fails_a_controller_over_the_limit(limited):
    from mpcsmc_cli.analysis.checks import current_limit_checks

    _, runs = limited
    rows = current_limit_checks({c: (r.status, r.metrics["peak_abs_i"], r.metrics["time_over_current_limit"])
                                 for c, r in runs.items()}, LIMIT)
    status = {row.name.rsplit(": ", 1)[1]: row.status for row in rows}
    assert status == {"pid": "fail", "mpc": "pass", "hybrid": "pass"}
    assert current_limit_checks({"smc": ("diverged", math.nan, math.nan)}, LIMIT)[0].status == "fail"


# --- the delay in the linear analysis -----------------------------------------------------------------------


def test_the_delay_margin_is_python_controls_margin_of_the_delayed_loop():
    import control

    from mpcsmc_cli.analysis import linear as lin

    sc = load_scenario("authority", ["implementation.delay_samples=2"])
    Ts, q = sc.simulation.Ts, sc.pid
    m = lin.model_at(lin.operating_point(0.0), sc.model_plant, Ts)
    z = control.tf([1.0, 0.0], [1.0], Ts)
    # C(z) of the simulated PID (Tf = 0: Kd (z - 1)/(Ts z)) times the Euler plant times z^-2, by hand
    L = (q.kp + q.ki * Ts * z / (z - 1) + q.kd * (z - 1) / (Ts * z)) * control.tf(m["sys_euler"]) / z**2
    ours = lin.pid_analysis(sc, m)["discrete"]["loop"]
    w = np.logspace(-1, math.log10(0.9 * math.pi / Ts), 50)
    zs = np.exp(1j * w * Ts)
    np.testing.assert_allclose(np.ravel(ours(zs)), np.ravel(L(zs)), rtol=1e-9)
    _gm, pm, _sm, _wpc, wgc, _wms = control.stability_margins(L, returnall=True)
    pm, wgc = np.atleast_1d(pm), np.atleast_1d(wgc)
    expected = min(np.mod(np.radians(p), 2 * np.pi) / w for p, w in zip(pm, wgc) if w > 0)
    dm = lin.delay_margin(L)
    # python-control locates the crossover to about 1e-8 (its own search); ours is refined to round-off
    assert dm["delay_margin_s"] == pytest.approx(expected, rel=1e-6)
    assert dm["delay_margin_samples"] == pytest.approx(expected / Ts, rel=1e-6)
    assert abs(L(np.exp(1j * dm["delay_margin_w"] * Ts))) == pytest.approx(1.0, abs=1e-12)  # a gain crossover
    # what it means: k more samples of delay keep the closed loop stable below the margin, not above it
    k = int(math.floor(dm["delay_margin_samples"]))
    assert 2 <= k < 30
    assert np.all(np.abs(control.feedback(L / z**k, 1).poles()) < 1)
    assert np.any(np.abs(control.feedback(L / z**(k + 1), 1).poles()) > 1)


def test_analyze_puts_the_delay_in_its_loops_and_checks_the_margin():
    from mpcsmc_cli.analysis import analyze

    with_delay = analyze(load_scenario("authority", ["implementation.delay_samples=2"]), bound=False,
                         short_sim=False)
    ideal = analyze(load_scenario("authority"), bound=False, short_sim=False)
    for a, d in ((ideal, 0), (with_delay, 2)):
        row = [c for c in a.checks if c.name == "delay margin positive"]
        assert len(row) == 1 and row[0].status == "pass" and f"with {d} sample(s)" in row[0].detail
        assert a.margins.pid.delay_samples == d
    # two samples of delay take two samples off the PID's margin
    lost = ideal.margins.pid.delay_margin_samples - with_delay.margins.pid.delay_margin_samples
    assert lost == pytest.approx(2.0, abs=1e-6)  # a delay does not move the gain crossover: exactly d samples
    assert with_delay.loops.mpc.margins.delay_margin_s < ideal.loops.mpc.margins.delay_margin_s


# --- the bundled real servo -----------------------------------------------------------------------------------


@pytest.mark.parametrize("controller", ["hybrid", "mpc", "smc", "pid", "open-loop", "nmpc", "dsmc"])
def test_qube_servo_runs_with_every_controller(controller):
    sc = load_scenario("qube-servo", ["simulation.T=0.03"])
    assert sc.implementation.delay_samples == 1 and sc.implementation.encoder_counts == 2048
    res = simulate(sc, controller)
    assert res.status == "ok" and "theta_meas" in res.trajectory
    q = 2 * np.pi / 2048
    assert np.array_equal(res.trajectory["theta_meas"], q * np.floor(res.trajectory["theta"] / q))


def test_qube_servo_inertia_is_the_published_parts():
    sc = load_scenario("qube-servo")
    # J = Jm + m_d r_d^2/2 + m_h r_h^2/2 (the user manual's rotor, disc and hub)
    assert sc.plant.J == pytest.approx(4e-6 + 0.053 * 0.0248**2 / 2 + 0.0106 * 0.0111**2 / 2, rel=1e-7)
    assert (sc.plant.R, sc.plant.K, sc.plant.L, sc.actuator.u_max) == (8.4, 0.042, 1.16e-3, 10.0)


def test_nmpc_keeps_the_limit_and_its_fast_solve_is_the_cvxpy_slack_problem():
    from mpcsmc_cli.controllers.nmpc import NMPCProblem

    sc = load_scenario("authority", ["simulation.T=2", f"implementation.current_limit={LIMIT}"])
    res = simulate(sc, "nmpc")
    assert res.status == "ok" and res.metrics["peak_abs_i"] <= 1.01 * LIMIT
    assert simulate(sc.with_updates(implementation={"current_limit": 0.0}), "nmpc").metrics["peak_abs_i"] > 2 * LIMIT
    pr = NMPCProblem(sc.with_updates(nmpc={"horizon": 1.0}))
    ramp = np.linspace(0.0, 2.0, pr.H)  # references that ask for more current than the limit
    for x, y_ref in (((0.0, 0.0, 0.0), ramp), ((0.3, 2.0, 1.0), -ramp)):
        lin = pr.linearise(np.full(pr.H, x[1]), np.zeros(pr.H), x, y_ref)
        v, _, _ = pr.solve_fast(lin)
        v_ref, _, status = pr.solve_cvxpy(lin)
        np.testing.assert_allclose(v, v_ref, rtol=0, atol=1e-3 * sc.actuator.u_max)
        _, _, th, ths = pr.output_prediction(lin)
        fi, Gi = pr.current_prediction(lin, th, ths)
        assert np.max(np.abs(fi + Gi @ v)) <= 1.01 * LIMIT  # the soft limit holds in the prediction
        from mpcsmc_cli.controllers.qp import solve_box_qp

        Hq, g, *_ = pr.condensed(lin)
        v0, _, _ = solve_box_qp(Hq, g, sc.actuator.u_max)
        assert np.max(np.abs(fi + Gi @ v0)) > 1.05 * LIMIT  # without the penalty the plan goes over it
        # the predicted currents are the model's: the CVXPY states' currents under the same moves
        i_cvx = fi + Gi @ v_ref
        i_rec = np.empty(pr.H)
        i_prev, w_prev = x[2], x[1]
        w_pred = pr.speeds(th + ths @ v_ref)
        u = v_ref[pr.block_of]
        for j in range(pr.H):
            i_prev = pr.a10 * w_prev + pr.a11 * i_prev + pr.beta * u[j]
            i_rec[j] = i_prev
            w_prev = w_pred[j]
        np.testing.assert_allclose(i_cvx, i_rec, rtol=1e-9, atol=1e-9)


# --- robustness over implementations ---------------------------------------------------------------------------


def test_uncertainty_over_delay_and_encoder(tmp_path):
    import tomllib

    from mpcsmc_cli.robust import parameters, run_robust, sample_scenario
    from mpcsmc_cli.scenario import scenario_from_dict

    path = tmp_path / "u.toml"
    path.write_text('[simulation]\nT = 0.5\n[plant]\nK = 0.5\n[uncertainty]\n'
                    'implementation.delay_samples = { low = 0, high = 2 }\n'
                    'implementation.encoder_counts = { values = [512, 1024, 2048] }\n', encoding="utf-8")
    sc = load_scenario(str(path))
    assert scenario_from_dict(tomllib.loads(dump_scenario(sc))).uncertainty == sc.uncertainty  # round trip
    delay, counts = parameters(sc)
    u = np.array([0.0, 0.33, 0.34, 0.66, 0.67, 0.999, 1.0])
    # n equally likely integers: floor(u n), the last one at u = 1 too
    assert delay.from_unit(u).tolist() == [0, 0, 1, 1, 2, 2, 2]
    assert counts.from_unit(u).tolist() == [512, 512, 1024, 1024, 2048, 2048, 2048]
    one = sample_scenario(sc, ["implementation.delay_samples", "implementation.encoder_counts"], [2.0, 1024.0])
    assert (one.implementation.delay_samples, one.implementation.encoder_counts) == (2, 1024)
    payload = run_robust(sc, samples=6, controllers=["pid"], worst_evals=0).to_json()
    ise = payload["rows"][0]["metrics"]["ISE"]["values"]
    for d, c, value in zip(payload["parameters"]["implementation.delay_samples"]["values"],
                           payload["parameters"]["implementation.encoder_counts"]["values"], ise):
        alone = simulate(sample_scenario(sc, ["implementation.delay_samples", "implementation.encoder_counts"],
                                         [d, c]), "pid")
        assert value == alone.metrics["ISE"]  # each sample is that implementation's own run


@pytest.mark.parametrize("override, needle", [
    ("uncertainty.implementation.delay_samples={low=2,high=2}", "must be > low"),
    ("uncertainty.implementation.delay_samples={low=0.5,high=2}", "integer"),
    ("uncertainty.implementation.encoder_counts={values=[1024]}", "2 to"),
    ("uncertainty.implementation.encoder_counts={rel=0.1}", "unknown key"),
])
def test_bad_implementation_uncertainty_is_refused(override, needle):
    with pytest.raises(InputError) as err:
        load_scenario("authority", [override])
    assert "uncertainty.implementation." in str(err.value) and needle in str(err.value)


def test_a_saved_run_keeps_its_measured_columns_last(tmp_path, paper):
    from mpcsmc_cli.results import TRAJECTORY_COLUMNS, load_result, save_result

    res = simulate(paper.with_updates(implementation={"delay_samples": 1, "encoder_counts": 512}), "pid")
    save_result(res, tmp_path / "run")
    header = (tmp_path / "run" / "trajectory.csv").read_text(encoding="utf-8").split("\n", 1)[0].split(",")
    assert header == [*TRAJECTORY_COLUMNS, "theta_meas", "omega_meas", "current_meas", "u_applied"]
    back = load_result(tmp_path / "run")
    for c in ("theta", "theta_meas", "u_applied"):
        assert np.array_equal(back.trajectory[c], res.trajectory[c])
    assert "[implementation]" in (tmp_path / "run" / "scenario.toml").read_text(encoding="utf-8")


def test_export_refuses_a_current_limit_the_c_law_does_not_have():
    from mpcsmc_cli.export.render import ExportSpec as spec_cls
    from mpcsmc_cli.export.render import check_exportable

    sc = load_scenario("authority", ["implementation.current_limit=3"])
    with pytest.raises(InputError) as err:
        check_exportable(sc, spec_cls(controller="mpc"))
    assert "implementation.current_limit" in str(err.value)
    check_exportable(sc, spec_cls(controller="pid"))  # the pid is not told of the limit: its law is the same
