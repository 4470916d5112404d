"""[disturbance] offset / load step and [open_loop] excitations (chirp, prbs, csv).

Sources: the plant's steady state under a constant load (plant.steady_speed, the
root of ω̇ = 0 = i̇ computed independently of the loop), the definition of d(t) in
the issue (d = offset + step + sinusoid + noise), the chirp's instantaneous
frequency f(τ) = f0 + (f1 − f0) τ / D (its sign changes count 2 ∫ f dτ), and the
PRBS's definition (±u, held `period` samples).
"""

from __future__ import annotations

import numpy as np
import pytest

from mpcsmc_cli.errors import InputError
from mpcsmc_cli.plant import steady_speed
from mpcsmc_cli.scenario import load_scenario
from mpcsmc_cli.simulation import simulate

T1 = ["simulation.T=2", "disturbance.noise_std=0"]


def test_load_terms_add_to_d_exactly_as_stated():
    base = simulate(load_scenario("authority", T1), "pid")
    for integ in ("euler", "rk4"):
        sc = load_scenario("authority", [*T1, "disturbance.offset=-0.3", "disturbance.step_amplitude=0.5",
                                         "disturbance.step_time=1", f"simulation.integrator={integ}"])
        res = simulate(sc, "pid")
        t = res.trajectory["t"]
        d0 = simulate(load_scenario("authority", [*T1, f"simulation.integrator={integ}"]), "pid").trajectory["d"]
        expected = d0 - 0.3 + np.where(t >= 1.0 - 1e-12, 0.5, 0.0)
        np.testing.assert_allclose(res.trajectory["d"], expected, rtol=0, atol=1e-15)
    assert base.metrics["ISE"] != simulate(sc, "pid").metrics["ISE"]  # the load changes the loop


def test_offset_sets_the_open_loop_steady_speed():
    # open-loop 6 V step, no sinusoid, no noise, constant load -0.4 N m: omega(T) -> steady_speed(6, p, -0.4)
    sc = load_scenario("authority", ["simulation.T=20", "disturbance.noise_std=0", "disturbance.amplitude=0",
                                     "open_loop.u=6", "disturbance.offset=-0.4"])
    res = simulate(sc, "open-loop")
    w_end = res.trajectory["omega"][-1]
    assert w_end == pytest.approx(steady_speed(6.0, sc.plant, -0.4), rel=1e-6)
    assert w_end < steady_speed(6.0, sc.plant, 0.0) - 0.1  # the load slows the motor


def test_chirp_and_prbs_excitations():
    Ts, T = 0.001, 4.0
    common = ["simulation.Ts=0.001", f"simulation.T={T}", "open_loop.u=3"]
    ch = simulate(load_scenario("authority", [*common, "open_loop.kind=chirp", "open_loop.f0=1",
                                              "open_loop.f1=5"]), "open-loop").trajectory["u"]
    assert np.max(np.abs(ch)) == pytest.approx(3.0, rel=1e-3)
    crossings = np.count_nonzero(np.diff(np.signbit(ch)))
    assert abs(crossings - 2 * (1 + 5) / 2 * T) <= 2  # 2 ∫ f dτ sign changes
    pr = simulate(load_scenario("authority", [*common, "open_loop.kind=prbs", "open_loop.period=7",
                                              "open_loop.seed=3"]), "open-loop").trajectory["u"]
    assert set(np.unique(pr)) == {-3.0, 3.0}
    switches = np.flatnonzero(np.diff(pr)) + 1
    assert len(switches) > 50 and np.all(switches % 7 == 0)
    # no step block for a non-step excitation (its step metrics would be meaningless)
    res = simulate(load_scenario("authority", [*common, "open_loop.kind=prbs"]), "open-loop")
    assert "step" not in res.metrics


def test_csv_excitation_is_interpolated_and_validated(tmp_path):
    (tmp_path / "u.csv").write_text("t,u\n0,0\n1,1\n2,-1\n")
    (tmp_path / "s.toml").write_text('[open_loop]\nkind = "csv"\nfile = "u.csv"\nu = 2.0\n'
                                     '[simulation]\nT = 3.0\nTs = 0.01\n')
    res = simulate(load_scenario(str(tmp_path / "s.toml")), "open-loop")
    t = res.trajectory["t"]
    np.testing.assert_allclose(res.trajectory["u"], 2.0 * np.interp(t, [0, 1, 2], [0, 1, -1]), atol=1e-12)
    (tmp_path / "u.csv").write_text("t,u\n0,0\n0,1\n")
    with pytest.raises(InputError, match="open_loop.file"):
        load_scenario(str(tmp_path / "s.toml"))


def test_observer_sees_the_offset_as_part_of_d():
    # the harmonic observer models d = c0 + c1 sin + c2 cos: a constant load is inside its model, so its
    # estimate converges to the d the plant receives (noise off)
    sc = load_scenario("authority", ["simulation.T=10", "disturbance.noise_std=0", "disturbance.offset=-0.4"])
    tr = simulate(sc, "dsmc").trajectory
    tail = slice(-200, None)
    assert np.max(np.abs(tr["d_hat"][tail] - tr["d"][tail])) < 1e-3
    assert np.mean(tr["d"][tail]) < -0.2  # the offset is in d


def test_analyze_reports_the_error_a_load_step_leaves():
    from mpcsmc_cli.analysis import analyze

    base = ["simulation.T=6", "disturbance.noise_std=0", "disturbance.amplitude=0", "reference.kind=step"]
    assert analyze(load_scenario("authority", base), bound=False).to_json().get("load_step") is None
    sc = load_scenario("authority", [*base, "disturbance.step_amplitude=-0.5", "disturbance.step_time=2"])
    ls = analyze(sc, bound=False).load_step
    assert ls.window == pytest.approx([5.4, 6.0])
    # the pid's shift is the difference of the two runs (an independent pair of simulate calls)
    no = sc.with_updates(disturbance={"step_amplitude": 0.0})
    e1, e0 = simulate(sc, "pid").trajectory["e"], simulate(no, "pid").trajectory["e"]
    assert ls.runs["pid"].final_error_shift == pytest.approx(e1[-1] - e0[-1], abs=1e-12)
    # integral action (pid, Ki = 20) removes most of it; the unpowered motor keeps drifting
    assert abs(ls.runs["pid"].mean_error_shift) < 0.1 * abs(ls.runs["open-loop"].mean_error_shift)
