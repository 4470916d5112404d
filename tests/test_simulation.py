"""The one closed loop: the outside checks on open-loop, pid and hybrid against the
independent implementation, the input bound, determinism, the seeded held
noise, RK4 vs Euler, the recorded columns, divergence, and the reference and
disturbance signals.

Sources: paper-notes items 1-7 via tests/independent.py (written without
mpcsmc_cli), the issue's outside-check tolerances (1e-6 relative for
open-loop/pid, 1e-4 for hybrid), scipy's solve_ivp as the continuous-time
reference for the integrators, and the analytic derivatives of the sines.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from typer.testing import CliRunner

sys.path.insert(0, str(Path(__file__).parent))
import independent as ind  # noqa: E402

from mpcsmc_cli.cli import app  # noqa: E402
from mpcsmc_cli.controllers import CONTROLLER_NAMES  # noqa: E402
from mpcsmc_cli.disturbance import deterministic_part, disturbance_samples, noise_samples  # noqa: E402
from mpcsmc_cli.errors import InputError  # noqa: E402
from mpcsmc_cli.reference import sample_reference  # noqa: E402
from mpcsmc_cli.scenario import load_scenario  # noqa: E402
from mpcsmc_cli.simulation import simulate  # noqa: E402

NOISE_OFF = ["disturbance.noise_std=0"]
HYBRID_READINGS = ["mpc.tracking=output", "smc.surface=error-derivatives", "smc.adaptation=integral"]


def cli_json(*args):
    res = CliRunner().invoke(app, ["simulate", *args, "--json"])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


def rel_diffs(got, ref):
    return {m: abs(got[m] - ref[m]) / abs(ref[m]) for m in ("ISE", "IAE", "ITAE")}


# --- the outside checks -----------------------------------------------------


@pytest.mark.parametrize("controller", ["open-loop", "pid"])
@pytest.mark.parametrize("K", [None, 0.5], ids=["paper", "K=0.5"])
def test_outside_check_open_loop_and_pid_metrics(controller, K):
    sets = ["--set", "disturbance.noise_std=0"] + (["--set", f"plant.K={K}"] if K else [])
    payload = cli_json("paper", "--controller", controller, *sets)
    ref = ind.run(controller, ind.params(K=K or 0.01))["metrics"]
    for m, d in rel_diffs(payload["metrics"], ref).items():
        assert d <= 1e-6, (m, payload["metrics"][m], ref[m])  # measured: < 1e-14


@pytest.mark.parametrize("K", [0.01, 0.5])
def test_outside_check_hybrid_metrics(K):
    sets = [a for s in NOISE_OFF + HYBRID_READINGS + [f"plant.K={K}"] for a in ("--set", s)]
    payload = cli_json("paper", "--controller", "hybrid", *sets)
    ref = ind.run("hybrid", ind.params(K=K))
    for m, d in rel_diffs(payload["metrics"], ref["metrics"]).items():
        assert d <= 1e-4, (m, payload["metrics"][m], ref["metrics"][m])  # measured: < 1e-10
    assert payload["metrics"]["mpc_fallbacks"] == 0
    # the gain trace too: k_final, k_peak of the integral law
    assert payload["metrics"]["k_final"] == pytest.approx(ref["k"][-1], rel=1e-6)
    assert payload["metrics"]["k_peak"] == pytest.approx(np.nanmax(ref["k"]), rel=1e-6)


@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
@pytest.mark.parametrize("scenario,extra", [("paper", []), ("authority", []), ("paper", ["actuator.u_max=3"]),
                                            ("authority", ["actuator.u_max=5", "mpc.tracking=output"])])
def test_input_stays_within_u_max_at_every_step(controller, scenario, extra):
    # noise on (the paper's 0.3 randn), 2 s
    sc = load_scenario(scenario, ["simulation.T=2", *extra])
    res = simulate(sc, controller)
    u = res.trajectory["u"]
    assert len(u) == 200 and np.all(np.isfinite(u))
    assert np.max(np.abs(u)) <= sc.actuator.u_max


@pytest.mark.parametrize("controller", CONTROLLER_NAMES)
def test_same_seed_gives_byte_identical_trajectory_csv(controller, tmp_path):
    def run(dest, seed):
        res = CliRunner().invoke(app, ["simulate", "authority", "-c", controller, "--seed", str(seed),
                                       "--set", "simulation.T=1", "--out", str(dest)])
        assert res.exit_code == 0, res.output
        return (dest / "trajectory.csv").read_bytes(), (dest / "metrics.json").read_bytes()

    a = run(tmp_path / "a", 7)
    b = run(tmp_path / "b", 7)
    c = run(tmp_path / "c", 8)
    assert a == b
    assert a[0] != c[0]


# --- the disturbance and noise ----------------------------------------------


def test_noise_is_seeded_held_and_replayable():
    sc = load_scenario("authority", ["simulation.T=2"])
    res = simulate(sc, "pid", seed=3)
    t, d = res.trajectory["t"], res.trajectory["d"]
    noise = d - 0.5 * np.sin(3.0 * t)
    # one N(0, 0.3²) sample per Ts from numpy's default Generator seeded with the run's seed
    np.testing.assert_allclose(noise, 0.3 * np.random.default_rng(3).standard_normal(200), rtol=0, atol=1e-13)
    assert res.seed == 3
    # the independent Euler loop fed the recorded d reproduces the run exactly
    ref = ind.run("pid", ind.params(K=0.5, T=2.0), d_samples=d)
    np.testing.assert_allclose(res.trajectory["theta"], ref["x"][:, 0], rtol=0, atol=1e-10)
    np.testing.assert_allclose(res.trajectory["u"], ref["u"], rtol=0, atol=1e-9)
    # the default seed is disturbance.seed; noise_std = 0 gives the deterministic part only
    assert simulate(sc, "open-loop").seed == sc.disturbance.seed
    sc0 = load_scenario("paper", ["simulation.T=1", *NOISE_OFF])
    d0 = simulate(sc0, "open-loop").trajectory["d"]
    np.testing.assert_allclose(d0, 0.5 * np.sin(3.0 * 0.01 * np.arange(100)), rtol=0, atol=1e-15)


def test_disturbance_functions():
    sc = load_scenario("paper")
    t = np.array([0.0, 0.5, 1.0])
    # 0.5 sin(3 t): 0, 0.5 sin(1.5) = 0.49874749, 0.5 sin(3) = 0.07056
    np.testing.assert_allclose(deterministic_part(sc.disturbance, t), [0.0, 0.4987474933, 0.0705600040], rtol=1e-9)
    n1 = noise_samples(sc.disturbance, 5, seed=11)
    n2 = noise_samples(sc.disturbance, 5, seed=11)
    np.testing.assert_array_equal(n1, n2)
    np.testing.assert_allclose(disturbance_samples(sc.disturbance, t, seed=11),
                               deterministic_part(sc.disturbance, t) + noise_samples(sc.disturbance, 3, seed=11))


# --- the reference ----------------------------------------------------------


def test_sines_reference_and_analytic_derivatives():
    sc = load_scenario("paper")
    ref = sample_reference(sc.reference, 0.01, 1000)
    t = 0.01 * np.arange(1000)
    r, rd, rdd = ind.ref(t, ind.PAPER)
    np.testing.assert_allclose(ref.t, t, atol=1e-15)
    np.testing.assert_allclose(ref.r, r, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ref.rd, rd, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ref.rdd, rdd, rtol=0, atol=1e-12)
    # r⃛ = -Σ A w³ cos(w t): at t = 0: -(10*0.125 + 5*1.728) = -9.89
    assert ref.rddd[0] == pytest.approx(-9.89, rel=1e-12)
    # the first derivative against a central difference of r
    np.testing.assert_allclose(np.gradient(ref.r, 0.01)[1:-1], ref.rd[1:-1], atol=2e-3)


def test_step_and_csv_references(tmp_path):
    sc = load_scenario("paper", ['reference.kind="step"', "reference.step_value=2.5", "reference.step_time=0.05"])
    ref = sample_reference(sc.reference, 0.01, 10)
    # t_k = 0, 0.01, ..., 0.09: r = 0 before 0.05, 2.5 from t = 0.05 on (index 5)
    np.testing.assert_allclose(ref.r, [0, 0, 0, 0, 0, 2.5, 2.5, 2.5, 2.5, 2.5])
    (tmp_path / "r.csv").write_text("t,r\n0,0\n0.1,1.0\n0.2,3.0\n")
    (tmp_path / "s.toml").write_text('[reference]\nkind = "csv"\nfile = "r.csv"\n[simulation]\nT = 0.5\n')
    sc = load_scenario(str(tmp_path / "s.toml"))
    ref = sample_reference(sc.reference, 0.05, 6, base_dir=sc.base_dir)
    # linear interpolation on t = 0, .05, .1, .15, .2, .25: 0, 0.5, 1, 2, 3, then held at 3
    np.testing.assert_allclose(ref.r, [0.0, 0.5, 1.0, 2.0, 3.0, 3.0], atol=1e-12)
    # derivative by central differences on the grid: at t = 0.1: (2 - 0.5)/0.1 = 15
    assert ref.rd[2] == pytest.approx(15.0, rel=1e-12)
    # a bad file is an InputError naming reference.file
    (tmp_path / "bad.csv").write_text("t,r\n0,0\n0.1,\n")
    (tmp_path / "b.toml").write_text('[reference]\nkind = "csv"\nfile = "bad.csv"\n')
    with pytest.raises(InputError, match="reference.file"):
        load_scenario(str(tmp_path / "b.toml"))


# --- the integrators --------------------------------------------------------


def _continuous_open_loop(T, p):
    # u = 0, d(t) = 0.5 sin(3 t) continuous, tight tolerances: the reference solution
    def rhs(t, x):
        return ind.f(x, 0.0, 0.5 * math.sin(3.0 * t), p)

    return solve_ivp(rhs, (0.0, T), [0.0, 0.0, 0.0], method="DOP853", rtol=1e-12, atol=1e-14).y[:, -1]


def test_euler_and_rk4_converge_to_the_continuous_solution_as_ts_shrinks():
    T = 2.0
    P = ind.params(K=0.5)
    exact = _continuous_open_loop(T, P)
    err = {}
    for integ in ("euler", "rk4"):
        for Ts in (0.01, 0.005, 0.0025):
            sc = load_scenario("authority", [f"simulation.Ts={Ts}", f"simulation.T={T}", *NOISE_OFF,
                                             f"simulation.integrator={integ}", "simulation.substeps=4"])
            res = simulate(sc, "open-loop")
            # the state after the last step is not recorded; compare at the last recorded sample t = T - Ts
            sol = solve_ivp(lambda t, x: ind.f(x, 0.0, 0.5 * math.sin(3.0 * t), P), (0.0, T - Ts), [0, 0, 0],
                            method="DOP853", rtol=1e-12, atol=1e-14).y[:, -1]
            got = np.array([res.trajectory[c][-1] for c in ("theta", "omega", "current")])
            err[integ, Ts] = float(np.max(np.abs(got - sol)))
    assert exact is not None
    # Euler (with d held over each sample) is first order: halving Ts halves the error (ratio ≈ 2)
    for a, b in [(0.01, 0.005), (0.005, 0.0025)]:
        assert 1.6 < err["euler", a] / err["euler", b] < 2.4, err
    # RK4 (d continuous) is far more accurate and converges with a high order
    for Ts in (0.01, 0.005, 0.0025):
        assert err["rk4", Ts] < 1e-3 * err["euler", Ts], err
    assert err["rk4", 0.01] / err["rk4", 0.005] > 8.0 or err["rk4", 0.005] < 1e-11, err


def test_rk4_and_euler_closed_loops_approach_each_other():
    # PID on the authority motor: the metric gap between the two integrators shrinks ~linearly with Ts
    gaps = []
    for Ts in (0.01, 0.005, 0.0025):
        ises = [simulate(load_scenario("authority", [f"simulation.Ts={Ts}", "simulation.T=2", *NOISE_OFF,
                                                     f"simulation.integrator={i}"]), "pid").metrics["ISE"]
                for i in ("euler", "rk4")]
        gaps.append(abs(ises[0] - ises[1]) / ises[1])
    assert gaps[0] > gaps[1] > gaps[2]
    assert gaps[0] / gaps[2] > 2.5


# --- what a run records -----------------------------------------------------


def test_recorded_columns_are_consistent():
    sc = load_scenario("paper", ["simulation.T=1"])
    res = simulate(sc, "hybrid")
    tr = res.trajectory
    n = 100
    assert all(len(tr[c]) == n for c in ("t", "r", "theta", "omega", "current", "e", "u", "u_mpc", "u_smc",
                                         "s", "k", "V", "V_dot", "d"))
    np.testing.assert_allclose(tr["t"], 0.01 * np.arange(n), atol=1e-15)
    np.testing.assert_allclose(tr["r"], ind.ref(tr["t"], ind.PAPER)[0], atol=1e-12)
    np.testing.assert_allclose(tr["e"], tr["r"] - tr["theta"], atol=0)
    # x_0 = 0 (paper §4.1) and the first row is the state the controller saw at t = 0
    assert (tr["theta"][0], tr["omega"][0], tr["current"][0]) == (0.0, 0.0, 0.0)
    # s recomputed independently from the recorded state
    s_ind = [ind.surface((tr["theta"][k], tr["omega"][k], tr["current"][k]), tr["t"][k], ind.PAPER) for k in range(n)]
    np.testing.assert_allclose(tr["s"], s_ind, rtol=1e-10, atol=1e-10)
    # V = ½ s² + (k − k*)²/(2γ), k* = 50, γ = 2.5 (paper §3.4)
    np.testing.assert_allclose(tr["V"], 0.5 * tr["s"] ** 2 + (tr["k"] - 50.0) ** 2 / 5.0, rtol=1e-12)
    # V̇ = s ṡ + (k − k*)|s| while k < k_max, ṡ along the true dynamics: against the forward difference
    # (s_{k+1} − s_k)/Ts of the recorded s on the Euler grid (first-order agreement, so compared in the
    # median, noise off: with noise ṡ carries the 0.3 randn/J kicks of each sample)
    tr0 = simulate(load_scenario("paper", ["simulation.T=1", *NOISE_OFF]), "hybrid").trajectory
    fd = np.diff(tr0["s"]) / 0.01
    Vd_fd = tr0["s"][:-1] * fd + (tr0["k"][:-1] - 50.0) * np.abs(tr0["s"][:-1])
    scale = np.max(np.abs(tr0["V_dot"]))
    assert np.median(np.abs(Vd_fd - tr0["V_dot"][:-1])) < 0.01 * scale  # measured: 0.003
    # the blend (paper §3.3)
    np.testing.assert_allclose(tr["u"], np.clip(0.7 * tr["u_mpc"] + 0.3 * tr["u_smc"], -24, 24), rtol=1e-12, atol=1e-12)
    # k: the integral law k_{n+1} = min(50, k_n + 2.5 |s_n| 0.01), k_0 = 15
    k_ind = np.minimum(50.0, 15.0 + np.concatenate([[0.0], np.cumsum(2.5 * np.abs(tr["s"][:-1]) * 0.01)]))
    np.testing.assert_allclose(tr["k"], k_ind, rtol=1e-12)


@pytest.mark.parametrize("controller", ["pid", "open-loop", "mpc"])
def test_columns_that_do_not_apply_are_nan(controller):
    res = simulate(load_scenario("paper", ["simulation.T=0.2"]), controller)
    for c in ("V", "V_dot", "s", "k", "u_smc"):
        assert np.all(np.isnan(res.trajectory[c])), c
    if controller != "mpc":
        assert np.all(np.isnan(res.trajectory["u_mpc"]))


def test_divergence_stops_the_run_and_keeps_what_was_computed():
    # bound 3: the current passes 3 A within a few samples under the PID's 24 V
    sc = load_scenario("paper", ["simulation.divergence_bound=3", *NOISE_OFF])
    res = simulate(sc, "pid")
    assert res.status == "diverged"
    n = len(res.trajectory["t"])
    assert 0 < n < 1000
    assert "bound" in res.message
    # the kept part equals the independent loop's first n samples
    ref = ind.run("pid", ind.params())
    np.testing.assert_allclose(res.trajectory["theta"], ref["x"][:n, 0], atol=1e-10)
    # issue 10: the ISE of the few kept samples is not a result; a diverged run's metrics are null
    assert math.isnan(res.metrics["ISE"]) and res.metrics["mpc_fallbacks"] == 0


def test_progress_is_reported():
    calls = []
    simulate(load_scenario("paper", ["simulation.T=1"]), "pid", progress=lambda k, n: calls.append((k, n)))
    assert calls and calls[-1] == (100, 100)
    assert all(n == 100 for _, n in calls)


def test_smc_alone_reaches_the_boundary_layer_on_a_reachable_task():
    # A closed-loop check of the sign: the paper motor, a 0.5 rad step, no disturbance (the paper's
    # 0.5 N·m exceeds the motor's 0.24 N·m at 24 V, notes item 8). s(0) = 5*0.5 = 2.5 > η; the SMC law
    # with the sign from ∂ṡ/∂u brings s into |s| <= η (the wrong sign makes |s| grow).
    sc = load_scenario("paper", ["simulation.T=5", *NOISE_OFF, "disturbance.amplitude=0",
                                 'reference.kind="step"', "reference.step_value=0.5"])
    s = simulate(sc, "smc").trajectory["s"]
    assert s[0] == pytest.approx(2.5, rel=1e-12)
    assert np.max(np.abs(s[300:])) < 0.5
