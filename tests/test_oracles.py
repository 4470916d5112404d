"""Oracles for the newer modules (issue 24 class 11: tests that pin something).

Every expectation here is computed independently in the test: a documented formula recomputed
(tune's penalty, the dsmc's speed-mode surface, Gao's reaching law, the tracking table), an
independent implementation (the Kalman filter, the block lengths, the spec operators), a known
worst case (an ISE monotone in the one uncertain parameter), or hand counts (spec probabilities
of mixed pass/fail samples). Short runs only (T <= 1 s); the whole file takes a few seconds.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mpcsmc_cli.reference import sample_reference
from mpcsmc_cli.scenario import SpecsParams, load_scenario
from mpcsmc_cli.simulation import simulate

# ---------------------------------------------------------------------------
# specs
# ---------------------------------------------------------------------------


def test_every_spec_is_a_strict_upper_bound_on_its_own_metric():
    from mpcsmc_cli.specs import evaluate_specs, verdict

    specs = SpecsParams(settling_time=1.0, overshoot=5.0, steady_state_error=0.01, ISE=2.0, peak_u=24.0)
    # each value below its limit except overshoot (equal: not below, fails) and peak_u (above)
    metrics = {"step": {"settling_time": 0.5, "overshoot": 5.0, "steady_state_error": 0.002},
               "ISE": 1.999, "peak_abs_u": 24.5}
    rows = evaluate_specs(specs, metrics)
    assert [r["spec"] for r in rows] == ["settling_time", "overshoot", "steady_state_error", "ISE", "peak_u"]
    assert [r["passed"] for r in rows] == [True, False, True, True, False]
    assert [r["value"] for r in rows] == [0.5, 5.0, 0.002, 1.999, 24.5]  # each read from its own metric
    assert [r["limit"] for r in rows] == [1.0, 5.0, 0.01, 2.0, 24.0]
    assert verdict([r["passed"] for r in rows]) is False
    assert verdict([r["passed"] for r in rows if r["spec"] in ("settling_time", "ISE")]) is True


def test_spec_without_a_value_fails_and_a_step_figure_without_a_step_is_na():
    from mpcsmc_cli.specs import evaluate_specs, verdict

    specs = SpecsParams(settling_time=1.0, ISE=2.0)
    # a step that never settled: no value, a fail (a number that is not there is not a pass)
    rows = evaluate_specs(specs, {"step": {"settling_time": None}, "ISE": 1.0})
    assert [(r["value"], r["passed"]) for r in rows] == [(None, False), (1.0, True)]
    # not a step experiment: the step figure is n/a, ISE still judged
    rows = evaluate_specs(specs, {"ISE": 3.0})
    assert [(r["value"], r["passed"]) for r in rows] == [(None, None), (3.0, False)]
    assert verdict([r["passed"] for r in rows]) is False
    assert verdict([None, True]) is True and verdict([None, None]) is None
    # a diverged run fails every spec, step figures included
    rows = evaluate_specs(specs, {"step": {"settling_time": 0.1}, "ISE": 0.1}, status="diverged")
    assert [(r["value"], r["passed"]) for r in rows] == [(None, False), (None, False)]
    # also when the diverged run's metrics carry no step block at all (a fail, not "n/a")
    rows = evaluate_specs(specs, {"ISE": 0.1}, status="diverged")
    assert [(r["value"], r["passed"]) for r in rows] == [(None, False), (None, False)]


def test_a_really_diverged_step_run_fails_its_step_specs():
    from mpcsmc_cli.specs import evaluate_specs

    sc = load_scenario("ctms-speed", ["simulation.T=0.2", "simulation.divergence_bound=0.5"])
    r = simulate(sc, "pid")
    assert r.status == "diverged"
    rows = evaluate_specs(sc.specs, r.metrics, r.status)
    assert rows and all(row["passed"] is False and row["value"] is None for row in rows)


def test_when_a_step_spec_applies():
    from mpcsmc_cli.specs import spec_applies_to

    step = load_scenario("ctms-speed")
    assert step.reference.kind == "step"
    sine = load_scenario("authority")
    assert sine.reference.kind != "step"
    for c in ("pid", "nmpc", "dsmc"):
        assert spec_applies_to("step", step, c) is True
        assert spec_applies_to("step", sine, c) is False
        assert spec_applies_to(None, sine, c) is True  # ISE / peak_u: always
    ol_step = sine.with_updates(open_loop={"kind": "step", "u": 2.0})
    assert spec_applies_to("step", ol_step, "open-loop") is True
    assert spec_applies_to("step", ol_step.with_updates(open_loop={"u": 0.0}), "open-loop") is False


@pytest.mark.parametrize("op,below,equal,above", [
    ("<=", True, True, False), ("<", True, False, False), (">=", False, True, True), (">", False, False, True)])
def test_robust_spec_operators(op, below, equal, above):
    from mpcsmc_cli.robust import parse_spec

    sp = parse_spec(f"ISE{op}1.5")
    assert (sp.metric, sp.op, sp.bound) == ("ISE", op, 1.5)
    assert [sp.met(1.0), sp.met(1.5), sp.met(2.0)] == [below, equal, above]
    assert sp.met(None) is False and sp.met(math.nan) is False and sp.met(math.inf) is False


def test_scenario_specs_become_strict_bounds_on_their_metrics():
    from mpcsmc_cli.robust import scenario_specs

    sc = load_scenario("authority").with_updates(specs={"ISE": 0.5, "overshoot": 3.0})
    assert [(s.metric, s.op, s.bound) for s in scenario_specs(sc)] == [("step.overshoot", "<", 3.0),
                                                                         ("ISE", "<", 0.5)]


# ---------------------------------------------------------------------------
# robust: spec probability by hand, diverged count, a known worst case
# ---------------------------------------------------------------------------

ROBUST = ["uncertainty.K={rel=0.2}", "uncertainty.J={rel=0.3}", "disturbance.noise_std=0", "simulation.T=0.5"]


@pytest.fixture(scope="module")
def robust_plain():
    from mpcsmc_cli.robust import run_robust

    return run_robust(load_scenario("authority", ROBUST), samples=8, controllers=["pid"], worst_evals=0).to_json()


def test_two_specs_combined_over_mixed_samples_by_hand(robust_plain):
    from mpcsmc_cli.robust import parse_spec, run_robust

    m = robust_plain["rows"][0]["metrics"]
    ise = np.array(m["ISE"]["values"])
    iae = np.array(m["IAE"]["values"])
    a = float(np.sort(ise)[5])  # ISE <= a: 6 of 8 samples (the boundary sample counts: <=)
    b = float(np.sort(iae)[2])  # IAE > b: 5 of 8 (the boundary sample does not: >)
    hand = float(np.mean((ise <= a) & (iae > b)))
    assert 0.0 < hand < 1.0  # a mix of passes and fails
    out = run_robust(load_scenario("authority", ROBUST), samples=8, controllers=["pid"],
                     specs=[parse_spec(f"ISE<={a!r}"), parse_spec(f"IAE>{b!r}")], worst_evals=0).to_json()
    row = out["rows"][0]
    assert row["metrics"]["ISE"]["values"] == m["ISE"]["values"]  # same samples, specs change no run
    assert row["spec_probability"] == hand
    # the objective is the first spec's metric (ISE, '<=': larger is worse)
    assert out["objective"] == "ISE" and row["worst"]["sample"] == int(np.argmax(ise))
    # a strict '<' at the same bound loses the boundary sample
    out = run_robust(load_scenario("authority", ROBUST), samples=8, controllers=["pid"],
                     specs=[parse_spec(f"ISE<{a!r}"), parse_spec(f"IAE>{b!r}")], worst_evals=0).to_json()
    assert out["rows"][0]["spec_probability"] == float(np.mean((ise < a) & (iae > b)))
    # the second spec first: the objective follows it, '>' so the worst sample is the lowest IAE
    out = run_robust(load_scenario("authority", ROBUST), samples=8, controllers=["pid"],
                     specs=[parse_spec(f"IAE>{b!r}"), parse_spec(f"ISE<={a!r}")], worst_evals=0).to_json()
    assert out["objective"] == "IAE" and out["rows"][0]["worst"]["sample"] == int(np.argmin(iae))
    assert out["rows"][0]["spec_probability"] == hand


def test_summary_mean_and_max_are_numpys(robust_plain):
    m = robust_plain["rows"][0]["metrics"]
    for name in ("ISE", "IAE", "peak_abs_u"):
        v = np.array(m[name]["values"], dtype=float)
        assert m[name]["mean"] == pytest.approx(float(np.mean(v)), rel=1e-14)
        assert m[name]["max"] == float(np.max(v))
        assert m[name]["p05"] == pytest.approx(float(np.quantile(v, 0.05)), rel=1e-12)
        assert m[name]["p95"] == pytest.approx(float(np.quantile(v, 0.95)), rel=1e-12)
    assert robust_plain["rows"][0]["diverged"] == 0


def test_diverged_count_and_spec_probability_with_some_samples_diverged():
    from mpcsmc_cli.robust import parse_spec, run_robust

    # open-loop with a voltage step on uncertain K: a divergence bound at the median of the samples' largest
    # |state| stops about half of them; which ones is recomputed here by plain simulate runs
    sc = load_scenario("authority", ["uncertainty.K={low=0.4,high=0.6}", "disturbance.noise_std=0",
                                     "disturbance.amplitude=0", "simulation.T=0.5", "open_loop.kind=step",
                                     "open_loop.u=12"])
    first = run_robust(sc, samples=10, controllers=["open-loop"], worst_evals=0).to_json()
    K = np.array(first["parameters"]["K"]["values"])
    peak = []
    for k in K:
        tr = simulate(sc.with_updates(plant={"K": float(k)}), "open-loop").trajectory
        peak.append(max(float(np.max(np.abs(tr[c]))) for c in ("theta", "omega", "current")))
    bound = float(np.median(peak))
    # which samples leave the bound: plain runs (the state after the last sample counts too)
    expected = [simulate(sc.with_updates(plant={"K": float(k)}, simulation={"divergence_bound": bound}),
                         "open-loop").status != "ok" for k in K]
    assert 0 < sum(expected) < len(K)
    out = run_robust(sc.with_updates(simulation={"divergence_bound": bound}), samples=10,
                     controllers=["open-loop"], specs=[parse_spec("ISE<=1e9")], worst_evals=0).to_json()
    row = out["rows"][0]
    assert out["parameters"]["K"]["values"] == first["parameters"]["K"]["values"]
    assert row["diverged"] == sum(expected)
    assert [v is None for v in row["metrics"]["ISE"]["values"]] == expected
    assert row["spec_probability"] == 1.0 - sum(expected) / len(K)  # a diverged sample never meets a spec
    assert row["metrics"]["ISE"]["max"] is None and row["metrics"]["ISE"]["mean"] is None
    assert row["worst"]["diverged"] and row["worst"]["sample"] == expected.index(True)
    # the quantiles below the diverged tail are numpy's of the samples with the diverged ones at +inf
    ise = np.array([math.inf if v is None else v for v in row["metrics"]["ISE"]["values"]])
    assert row["metrics"]["ISE"]["p05"] == pytest.approx(float(np.quantile(ise[np.isfinite(ise)].tolist()
                                                                            + [1e300] * sum(expected), 0.05)))


@pytest.fixture(scope="module")
def monotone_case():
    """PID on authority with only K in [0.2, 0.45] uncertain: the ISE falls as K (the loop gain) rises there
    (checked in the test; it rises again above 0.5)."""
    from mpcsmc_cli.robust import parameters

    sc = load_scenario("authority", ["uncertainty.K={low=0.2,high=0.45}", "disturbance.noise_std=0",
                                     "simulation.T=0.5"])
    return sc, parameters(sc)


def test_worst_case_search_walks_towards_the_known_worst_plant(monotone_case):
    from mpcsmc_cli.robust import run_sample, worst_case_search

    sc, params = monotone_case
    ise_at = lambda u: run_sample(sc, "pid", ["K"], [float(params[0].from_unit(u))]).metrics["ISE"]  # noqa: E731
    grid = [ise_at(u) for u in (0.0, 0.25, 0.5, 0.75, 1.0)]
    assert all(a > b for a, b in zip(grid, grid[1:]))  # ISE strictly falls with K: the worst plant is K = low
    start = ise_at(0.5)
    res = worst_case_search(sc, "pid", params, np.array([0.5]), start, "ISE", 12)
    assert res.evaluations <= 12
    assert res.improved and res.value > start
    assert res.parameters["K"] < 0.3  # walked down from the middle (0.325), towards K = 0.2
    # its reported value is the ISE of the plant it reports (recomputed)
    assert res.value == run_sample(sc, "pid", ["K"], [res.parameters["K"]]).metrics["ISE"]
    assert res.value <= grid[0]  # never past the true worst case
    # minimising (a '>=' spec): it walks the other way, towards K = high
    res = worst_case_search(sc, "pid", params, np.array([0.5]), -start, "ISE", 12, sense=-1)
    assert res.parameters["K"] > 0.35 and res.value < start
    assert res.value >= grid[-1]


def test_worst_case_from_samples_starts_at_the_worst_samples(monotone_case):
    from mpcsmc_cli.robust import worst_case_from_samples

    sc, params = monotone_case
    unit = np.array([[0.9], [0.3], [0.6], [0.5]])
    y = np.array([1.0, 4.0, 2.0, 3.0])  # the badness the samples would have had: worst 1, then 3
    res = worst_case_from_samples(sc, "pid", params, unit, y, "ISE", 0)
    assert res.starts == (1, 3) and res.evaluations == 0
    assert res.start_value == 4.0
    assert res.improved is False  # no run spent: nothing worse than the worst sample was found


# ---------------------------------------------------------------------------
# tune: the penalty from its documented formula, the seed it writes, the best-so-far
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tuned():
    from mpcsmc_cli.tune import tune

    sc = load_scenario("authority", ["simulation.T=0.5"])
    return sc, tune(sc, "pid", seeds=[2, 0], budget=10, seed=1)


def test_tune_penalty_is_its_documented_formula(tuned):
    from mpcsmc_cli.tune import EFFORT_WEIGHT, TV_WEIGHT

    assert (TV_WEIGHT, EFFORT_WEIGHT) == (1.0, 0.1)  # the docstring's weights
    sc, res = tuned
    runs = [simulate(res.tuned_scenario, "pid", seed=s) for s in (2, 0)]
    u_max, T = sc.actuator.u_max, sc.simulation.T
    N = len(runs[0].trajectory["u"])
    assert N == sc.n_steps
    ise = [r.metrics["ISE"] for r in runs]
    # C: total variation of u over 2 u_max (N - 1); E: int u^2 dt over u_max^2 T, both from the trajectory
    tv = [float(np.sum(np.abs(np.diff(r.trajectory["u"])))) for r in runs]
    e2 = [float(np.sum(np.asarray(r.trajectory["u"]) ** 2) * sc.simulation.Ts) for r in runs]
    C = np.mean([v / (2 * u_max * (N - 1)) for v in tv])
    E = np.mean([v / (u_max ** 2 * T) for v in e2])
    assert res.chattering == pytest.approx(C, rel=1e-9)
    assert res.effort == pytest.approx(E, rel=1e-9)
    assert res.objective.value == float(np.mean(ise))
    assert res.per_seed == tuple(ise)
    assert res.penalised == pytest.approx(np.mean(ise) * (1 + 1.0 * C + 0.1 * E), rel=1e-9)


def test_tune_best_so_far_is_monotone_and_is_the_returned_point(tuned):
    _sc, res = tuned
    pen = [h.penalised for h in res.history]
    best = np.minimum.accumulate(pen)
    assert np.all(np.diff(best) <= 0)
    assert res.penalised == best[-1] == min(pen)
    i = pen.index(min(pen))
    assert res.history[i].params == res.params
    assert res.history[i].objective == res.objective.value
    assert res.history[0].params == res.start.params  # the start is evaluated first
    assert res.start.penalised == pen[0]


def test_tune_writes_the_first_seed_and_the_written_scenario_reproduces_it(tuned, tmp_path):
    _sc, res = tuned
    path = tmp_path / "t.toml"
    path.write_text(res.scenario_toml)
    back = load_scenario(str(path))
    assert back.disturbance.seed == 2  # seeds[0]
    assert back.pid.kp == res.params["pid.kp"] and back.pid.ki == res.params["pid.ki"]
    assert back.simulation.T == 0.5
    # simulate of the written scenario on its own seed is the first seed's objective, bit for bit
    assert simulate(back, "pid").metrics["ISE"] == res.per_seed[0]
    assert float(np.mean([simulate(back, "pid", seed=s).metrics["ISE"] for s in (2, 0)])) == \
        res.objective.value


def test_tune_unit_scaling_is_linear_or_log_uniform_and_round_trips():
    from mpcsmc_cli.tune import Parameter

    lin = Parameter("pid.kp", 2.0, 10.0)
    log = Parameter("smc.k0", 0.1, 1000.0, log=True)
    assert lin.from_unit(0.25) == 4.0 and lin.to_unit(4.0) == 0.25
    # log-uniform: z = 0.5 is the geometric mean, z = 0.25 a quarter of the decades
    assert log.from_unit(0.5) == pytest.approx(10.0, rel=1e-12)
    assert log.from_unit(0.25) == pytest.approx(1.0, rel=1e-12)
    assert log.to_unit(1.0) == pytest.approx(0.25, rel=1e-12) and log.to_unit(100.0) == pytest.approx(0.75)
    for p in (lin, log):
        for v in (p.low, p.high, 0.5 * (p.low + p.high)):
            assert p.from_unit(p.to_unit(v)) == pytest.approx(v, rel=1e-12)
        assert p.to_unit(p.high * 10) == 1.0 and p.to_unit(p.low / 10) == 0.0  # clipped into [0, 1]
        assert p.from_unit(2.0) == pytest.approx(p.high, rel=1e-14) and p.from_unit(-1.0) == pytest.approx(p.low, rel=1e-14)


# ---------------------------------------------------------------------------
# nmpc: block lengths, the reference preview and the disturbance forecast, sample by sample
# ---------------------------------------------------------------------------


def _blocks_oracle(blocks, H):
    """Block b covers samples [start_b, min(start_b + n_b, H)); the last block that starts inside the horizon
    is held to H."""
    starts = np.concatenate([[0], np.cumsum(blocks)])
    out = []
    for b, n in enumerate(blocks):
        if starts[b] >= H:
            break
        out.append(min(starts[b] + n, H) - starts[b])
    out[-1] += H - sum(out)
    return out


def test_block_lengths_against_an_independent_rule():
    from mpcsmc_cli.controllers.nmpc import block_lengths

    for blocks in [(1, 1, 2, 2, 4, 4), (3,), (2, 5, 1), (1,) * 6]:
        for H in range(1, 25):
            got = block_lengths(blocks, H)
            assert list(got) == _blocks_oracle(blocks, H), (blocks, H)
            assert got.sum() == H and np.all(got >= 1)
    assert list(block_lengths((1, 1, 2, 2, 4, 4), 7)) == [1, 1, 2, 2, 1]
    assert list(block_lengths((1, 1, 2, 2, 4, 4), 20)) == [1, 1, 2, 2, 4, 10]


def _nmpc_spy(sc, n_steps):
    """Run the nmpc on the model (Euler) for n_steps, recording what each sample's linearisation receives."""
    from mpcsmc_cli.controllers.nmpc import NMPC
    from mpcsmc_cli.plant import dynamics
    from mpcsmc_cli.reference import sample_reference

    ref = sample_reference(sc.reference, sc.simulation.Ts, sc.n_steps + 200)
    ctrl = NMPC()
    ctrl.reset(sc, ref)
    seen = []
    real = ctrl.problem.linearise

    def linearise(omega_bar, d_hat, x0, y_ref):
        seen.append((len(seen_k), np.array(d_hat), np.array(y_ref)))
        return real(omega_bar, d_hat, x0, y_ref)

    ctrl.problem.linearise = linearise
    seen_k: list[int] = []
    x = np.zeros(3)
    Ts = sc.simulation.Ts
    cs = []
    for k in range(n_steps):
        t = k * Ts
        start = len(seen)
        out = ctrl.step(k, t, x)
        seen_k.append(k)
        cs.append(None if ctrl.observer is None else ctrl.observer.c.copy())
        for j in range(start, len(seen)):
            seen[j] = (k,) + seen[j][1:]
        d = 0.2 + 0.5 * math.sin(3.0 * t)
        x = x + Ts * dynamics(t, x, out.u, d, sc.model_plant)
    return ref, ctrl, seen, cs


NMPC_SHORT = ["nmpc.horizon=0.08", "nmpc.blocks=[1,2,3]", "simulation.T=0.3", "nmpc.observer=on",
              "observer.kind=harmonic"]


def test_nmpc_disturbance_forecast_is_the_observers_harmonic_model_sample_by_sample():
    sc = load_scenario("authority", NMPC_SHORT)
    H = 8
    ref, ctrl, seen, cs = _nmpc_spy(sc, 12)
    assert ctrl.H == H
    w, Ts = sc.disturbance.frequency, sc.simulation.Ts
    for k, d_hat, _y in seen:
        c = cs[k]
        t = (k + np.arange(H)) * Ts  # step j of the plan runs over [t_{k+j}, t_{k+j+1}): d held from t_{k+j}
        expected = c[0] + c[1] * np.sin(w * t) + c[2] * np.cos(w * t)
        np.testing.assert_allclose(d_hat, expected, rtol=1e-12, atol=1e-15)
    assert any(np.ptp(d) > 0 for _k, d, _y in seen[5:])  # a real forecast, not a held constant


def test_nmpc_reference_preview_window_sample_by_sample():
    from mpcsmc_cli.controllers.nmpc import tracked_reference

    sc = load_scenario("authority", NMPC_SHORT)
    H, n = 8, 30
    ref, ctrl, seen, _ = _nmpc_spy(sc, n)
    r = np.asarray(tracked_reference(ref), dtype=float)
    assert np.array_equal(r, ref.r)
    padded = np.concatenate([r, np.full(n + H + 1, r[-1])])
    ks = set()
    for k, _d, y in seen:
        ks.add(k)
        assert len(y) == H
        np.testing.assert_array_equal(y, padded[k + 1: k + 1 + H])  # y_ref at k+1..k+H
    assert ks == set(range(n))
    off = sc.with_updates(nmpc={"reference_preview": "off"})
    _ref, _c, seen, _ = _nmpc_spy(off, 5)
    for k, _d, y in seen:
        np.testing.assert_array_equal(y, np.full(H, r[k]))


def test_nmpc_first_sample_iterations_then_one():
    from mpcsmc_cli.controllers.nmpc import FIRST_ITERATIONS

    sc = load_scenario("authority", NMPC_SHORT)
    _ref, _ctrl, seen, _ = _nmpc_spy(sc, 4)
    per_k = [sum(1 for k, *_ in seen if k == i) for i in range(4)]
    assert per_k == [FIRST_ITERATIONS] + [sc.nmpc.iterations] * 3


def test_nmpc_linearisation_trajectory_is_the_last_plan_shifted():
    # the plan of sample k-1 predicted omega_1..omega_H, i.e. omega at t_k..t_{k-1+H}: index j is omega at
    # t_{k+j}. At sample k the trajectory is omega_k measured, then omega at t_{k+1}.. = plan[1:]
    from mpcsmc_cli.controllers.nmpc import NMPC

    sc = load_scenario("authority", NMPC_SHORT)
    ctrl = NMPC()
    ctrl.reset(sc, sample_reference(sc.reference, sc.simulation.Ts, sc.n_steps + 20))
    np.testing.assert_array_equal(ctrl.linearisation_trajectory(1.5), np.full(8, 1.5))  # no plan yet
    ctrl.omega_plan = 10.0 + np.arange(8.0)
    np.testing.assert_array_equal(ctrl.linearisation_trajectory(1.5), [1.5, 11, 12, 13, 14, 15, 16, 17])


def test_nmpc_preview_past_the_end_holds_the_last_sample():
    from mpcsmc_cli.controllers.nmpc import NMPC

    sc = load_scenario("authority", NMPC_SHORT)
    n = sc.n_steps
    ref = sample_reference(sc.reference, sc.simulation.Ts, n)  # no samples past the run's end
    ctrl = NMPC()
    ctrl.reset(sc, ref)
    seen = []
    real = ctrl.problem.linearise
    ctrl.problem.linearise = lambda w, d, x0, y: (seen.append(np.array(y)), real(w, d, x0, y))[1]
    ctrl.step(n - 3, (n - 3) * sc.simulation.Ts, np.zeros(3))
    for y in seen:
        np.testing.assert_array_equal(y, np.concatenate([ref.r[n - 2:], np.full(6, ref.r[-1])]))


def test_nmpc_linearisation_is_the_documented_tangent_model():
    # m_j = 1 - Ts (b + f_nl'(w_j))/J, c_j = (Ts/J)(f_nl'(w_j) w_j - f_nl(w_j) + d_j), f_nl = c tanh(a w)
    from mpcsmc_cli.controllers.nmpc import NMPCProblem

    sc = load_scenario("authority", NMPC_SHORT)
    pr = NMPCProblem(sc)
    p, Ts = sc.model_plant, sc.simulation.Ts
    w = np.linspace(-3.0, 4.0, 8)
    d = np.linspace(0.4, -0.3, 8)
    lin = pr.linearise(w, d, np.zeros(3), np.zeros(8))
    f = p.friction_coulomb * np.tanh(p.friction_slope * w)
    fp = p.friction_coulomb * p.friction_slope / np.cosh(p.friction_slope * w) ** 2
    np.testing.assert_allclose(lin.m, 1 - Ts * (p.b + fp) / p.J, rtol=1e-13)
    np.testing.assert_allclose(lin.c, (Ts / p.J) * (fp * w - f + d), rtol=1e-11, atol=1e-15)


# ---------------------------------------------------------------------------
# observer: the Kalman filter against an independent implementation
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["harmonic", "constant"])
def test_observer_kalman_filter_against_an_independent_one(kind):
    from mpcsmc_cli.controllers.observer import DisturbanceObserver
    from mpcsmc_cli.plant import dynamics

    sc = load_scenario("authority", [f"observer.kind={kind}", "observer.process_std=0.05",
                                     "observer.measurement_std=0.2", "observer.initial_std=0.7",
                                     "observer.frequency=2.5"])
    obs = DisturbanceObserver(sc)
    p, Ts, w = sc.model_plant, sc.simulation.Ts, 2.5
    rng = np.random.default_rng(4)
    n = 1 if kind == "constant" else 3
    c, P = np.zeros(n), 0.49 * np.eye(n)
    x, u_prev = np.array([0.1, -0.3, 0.2]), None
    for k in range(7):
        t = k * Ts
        obs.update(t, x, u_prev)
        if k > 0:
            # Euler model step with a known d: the residual is that d itself
            assert obs.last_residual == pytest.approx(d_prev, rel=1e-9, abs=1e-12)
            phi = np.array([1.0]) if n == 1 else np.array([1.0, math.sin(w * t_prev), math.cos(w * t_prev)])
            Pm = P + 0.05 ** 2 * np.eye(n)
            S = phi @ Pm @ phi + 0.2 ** 2
            K = Pm @ phi / S
            c = c + K * (obs.last_residual - phi @ c)
            P = (np.eye(n) - np.outer(K, phi)) @ Pm
        np.testing.assert_allclose(obs.c, c, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(obs.P, P, rtol=1e-10, atol=1e-15)
        tq = t + 3 * Ts
        phq = np.array([1.0]) if n == 1 else np.array([1.0, math.sin(w * tq), math.cos(w * tq)])
        assert obs.estimate(tq) == pytest.approx(float(phq @ c), rel=1e-12, abs=1e-15)
        u = float(rng.uniform(-10, 10))
        d_prev, t_prev = float(rng.normal(0.3, 0.4)), t
        x = x + Ts * dynamics(t, x, u, d_prev, p)
        u_prev = u


# ---------------------------------------------------------------------------
# dsmc: the speed-mode design and the reaching law on the recorded s
# ---------------------------------------------------------------------------


def test_dsmc_speed_mode_surface_puts_the_error_pole_at_minus_p():
    from mpcsmc_cli.controllers.dsmc import surface_coefficients

    sc = load_scenario("ctms-speed")
    p, Ts = sc.model_plant, sc.simulation.Ts
    pole = sc.dsmc.surface_pole_Ts / Ts
    l1, l2 = surface_coefficients(sc.dsmc, p, Ts, "speed")
    assert l2 == 0.0
    assert l1 == pytest.approx((pole - p.b / p.J) * p.J / p.K, rel=1e-14)
    # on s = 0, i_ref - i = -l1 e and J e' = K (i_ref - i) - b e: e' = -(K l1 + b)/J e, the pole -p
    assert (p.K * l1 + p.b) / p.J == pytest.approx(pole, rel=1e-12)
    l1p, l2p = surface_coefficients(sc.dsmc, p, Ts, "position")
    assert l1p == pytest.approx(pole ** 2 * p.J / p.K) and l2p == pytest.approx((2 * pole - p.b / p.J) * p.J / p.K)


@pytest.mark.parametrize("quantity,reaching", [("speed", "gao"), ("position", "gao"), ("speed", "saturated")])
def test_dsmc_reaching_law_on_the_recorded_s(quantity, reaching):
    # model = plant, Euler, no disturbance, observer off: the one-step prediction is exact, so wherever u is
    # not clipped s_{k+1} = (1 - qTs) s_k - eps Ts sgn(s_k) (saturated: sat(s_k / phi))
    sc = load_scenario("authority", ["disturbance.noise_std=0", "disturbance.amplitude=0", "simulation.T=1",
                                     f"reference.quantity={quantity}", f"dsmc.reaching={reaching}",
                                     "dsmc.switching_gain=2", "dsmc.observer=off"])
    r = simulate(sc, "dsmc")
    s, u = np.asarray(r.trajectory["s"]), np.asarray(r.trajectory["u"])
    qTs, eps, Ts = sc.dsmc.reaching_rate_Ts, sc.dsmc.switching_gain, sc.simulation.Ts
    phi = eps * Ts / (1 - qTs)
    if reaching == "gao":
        law = (1 - qTs) * s[:-1] - eps * Ts * np.sign(s[:-1])
    else:
        law = (1 - qTs) * s[:-1] - eps * Ts * np.clip(s[:-1] / phi, -1, 1)
    free = np.abs(u[:-1]) < sc.actuator.u_max
    assert free.sum() > 0.6 * len(free)
    np.testing.assert_allclose(s[1:][free], law[free], rtol=1e-7, atol=1e-9 * np.max(np.abs(s)))
    # and s is the surface of the module docstring, recomputed from the states and the reference
    from mpcsmc_cli.controllers.dsmc import surface_coefficients
    from mpcsmc_cli.reference import sample_reference

    ref = sample_reference(sc.reference, sc.simulation.Ts, sc.n_steps + 200)
    pm = sc.model_plant
    l1, l2 = surface_coefficients(sc.dsmc, pm, Ts, quantity)
    th, om, cur = (np.asarray(r.trajectory[c]) for c in ("theta", "omega", "current"))
    n = len(s)
    fr = lambda v: pm.friction_coulomb * np.tanh(pm.friction_slope * v)  # noqa: E731
    if quantity == "speed":
        i_ref = (pm.J * ref.rd[:n] + pm.b * ref.r[:n] + fr(ref.r[:n])) / pm.K
        s_doc = l1 * (ref.r[:n] - om) + (i_ref - cur)
    else:
        i_ref = (pm.J * ref.rdd[:n] + pm.b * ref.rd[:n] + fr(ref.rd[:n])) / pm.K
        s_doc = l1 * (ref.r[:n] - th) + l2 * (ref.rd[:n] - om) + (i_ref - cur)
    np.testing.assert_allclose(s, s_doc, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("quantity", ["position", "speed"])
def test_dsmc_surface_with_the_observer_uses_i_ref_minus_d_hat_over_k(quantity):
    # the docstring: i_ref = (J r'' + b r' + f_nl(r') - d_hat)/K, d_hat the observer's estimate (recorded)
    from mpcsmc_cli.controllers.dsmc import surface_coefficients

    sc = load_scenario("authority", ["simulation.T=0.5", f"reference.quantity={quantity}"])
    assert sc.dsmc.observer == "on"
    r = simulate(sc, "dsmc")
    s, d_hat = np.asarray(r.trajectory["s"]), np.asarray(r.trajectory["d_hat"])
    assert np.max(np.abs(d_hat[10:])) > 0.1  # the estimate is far from 0: its sign matters
    pm, Ts, n = sc.model_plant, sc.simulation.Ts, len(s)
    ref = sample_reference(sc.reference, Ts, n + 200)
    l1, l2 = surface_coefficients(sc.dsmc, pm, Ts, quantity)
    th, om, cur = (np.asarray(r.trajectory[c]) for c in ("theta", "omega", "current"))
    fr = lambda v: pm.friction_coulomb * np.tanh(pm.friction_slope * v)  # noqa: E731
    if quantity == "speed":
        i_ref = (pm.J * ref.rd[:n] + pm.b * ref.r[:n] + fr(ref.r[:n]) - d_hat) / pm.K
        s_doc = l1 * (ref.r[:n] - om) + (i_ref - cur)
    else:
        i_ref = (pm.J * ref.rdd[:n] + pm.b * ref.rd[:n] + fr(ref.rd[:n]) - d_hat) / pm.K
        s_doc = l1 * (ref.r[:n] - th) + l2 * (ref.rd[:n] - om) + (i_ref - cur)
    np.testing.assert_allclose(s, s_doc, rtol=1e-9, atol=1e-12)


def test_dsmc_control_meets_the_law_on_the_models_prediction_with_the_observers_forecast():
    # the docstring: u_k makes the model's Euler prediction x_k + Ts f(x_k, u_k, d_hat_k) give
    # s_{k+1} = (1 - qTs) s_k - eps Ts sgn(s_k), s_{k+1} taken with r at k+1 and d_hat(t_{k+1}) = phi(t_{k+1}) c_k
    from mpcsmc_cli.controllers.dsmc import DSMC, surface_coefficients
    from mpcsmc_cli.plant import dynamics

    sc = load_scenario("authority", ["simulation.T=0.3", "dsmc.reaching=gao", "reference.quantity=speed"])
    pm, Ts, w = sc.model_plant, sc.simulation.Ts, sc.disturbance.frequency
    ref = sample_reference(sc.reference, Ts, sc.n_steps + 50)
    ctrl = DSMC()
    ctrl.reset(sc, ref)
    l1, _ = surface_coefficients(sc.dsmc, pm, Ts, "speed")
    fr = lambda v: pm.friction_coulomb * math.tanh(pm.friction_slope * v)  # noqa: E731

    def s_of(k, x, dh):
        i_ref = (pm.J * ref.rd[k] + pm.b * ref.r[k] + fr(ref.r[k]) - dh) / pm.K
        return l1 * (ref.r[k] - x[1]) + (i_ref - x[2])

    x, checked = np.zeros(3), 0
    rng = np.random.default_rng(1)
    for k in range(25):
        t = k * Ts
        out = ctrl.step(k, t, x)
        c = ctrl.observer.c
        dh = lambda tt: float(c[0] + c[1] * math.sin(w * tt) + c[2] * math.cos(w * tt))  # noqa: E731
        s_k = s_of(k, x, dh(t))
        assert out.s == pytest.approx(s_k, rel=1e-12, abs=1e-12)
        if abs(out.u) < sc.actuator.u_max:
            x_pred = x + Ts * dynamics(t, x, out.u, dh(t), pm)
            target = (1 - sc.dsmc.reaching_rate_Ts) * s_k - sc.dsmc.switching_gain * Ts * np.sign(s_k)
            assert s_of(k + 1, x_pred, dh(t + Ts)) == pytest.approx(target, rel=1e-9, abs=1e-9)
            checked += 1
        x = x + Ts * dynamics(t, x, out.u, 0.3 + 0.5 * math.sin(w * t) + 0.1 * rng.normal(), sc.plant)
    assert checked >= 10


# ---------------------------------------------------------------------------
# speed mode (tracking.py)
# ---------------------------------------------------------------------------


def test_speed_mode_error_targets_and_weights():
    from mpcsmc_cli import tracking
    from mpcsmc_cli.reference import ReferenceSamples

    p = load_scenario("authority").plant
    x = np.array([[1.0, 2.0], [3.0, -4.0], [0.5, 0.6]])  # θ, ω, i over two samples
    r = np.array([2.5, 1.0])
    np.testing.assert_array_equal(tracking.tracking_error(x, r, "speed"), [2.5 - 3.0, 1.0 + 4.0])
    np.testing.assert_array_equal(tracking.tracking_error(x, r, "position"), [2.5 - 1.0, 1.0 - 2.0])
    np.testing.assert_array_equal(tracking.output_row("speed"), [[0.0, 1.0, 0.0]])
    ref = ReferenceSamples(t=np.array([0.0, 0.01]), r=r, rd=np.array([0.7, -0.2]), rdd=np.array([5.0, 6.0]), rddd=np.zeros(2))
    fr = lambda v: p.friction_coulomb * np.tanh(p.friction_slope * v)  # noqa: E731
    xs = tracking.state_targets(ref, p, "speed")
    np.testing.assert_array_equal(xs[:, 0], [0.0, 0.0])
    np.testing.assert_array_equal(xs[:, 1], r)
    np.testing.assert_allclose(xs[:, 2], (p.J * ref.rd + p.b * r + fr(r)) / p.K, rtol=1e-14)
    xp = tracking.state_targets(ref, p, "position")
    np.testing.assert_array_equal(xp[:, :2], np.column_stack([r, ref.rd]))
    np.testing.assert_allclose(xp[:, 2], (p.J * ref.rdd + p.b * ref.rd + fr(ref.rd)) / p.K, rtol=1e-14)
    mpc = load_scenario("authority").mpc  # Q = (100, 10, 1)
    np.testing.assert_array_equal(tracking.state_weights(mpc, "speed"), [0.0, 10.0, 1.0])
    np.testing.assert_array_equal(tracking.state_weights(mpc, "position"), [100.0, 10.0, 1.0])
    out = mpc.__class__(**{**mpc.__dict__, "tracking": "output"})
    np.testing.assert_array_equal(tracking.state_weights(out, "speed"), [0.0, 10.0, 0.0])
    np.testing.assert_array_equal(tracking.state_weights(out, "position"), [100.0, 0.0, 0.0])


def test_speed_mode_run_records_the_speed_error():
    sc = load_scenario("ctms-speed", ["simulation.T=0.2"])
    r = simulate(sc, "pid")
    tr = r.trajectory
    from mpcsmc_cli.reference import sample_reference

    ref = sample_reference(sc.reference, sc.simulation.Ts, sc.n_steps + 200)
    n = len(tr["omega"])
    e = ref.r[:n] - np.asarray(tr["omega"])
    np.testing.assert_array_equal(np.asarray(tr["r"]), ref.r[:n])
    # ISE of the speed error, by the rectangle rule over the samples
    assert r.metrics["ISE"] == pytest.approx(float(np.sum(e ** 2) * sc.simulation.Ts), rel=1e-9)


# ---------------------------------------------------------------------------
# third mutant round: robust's inverse CDFs and sample scenario, tune's bound flags and list entries,
# the nmpc's horizon in samples
# ---------------------------------------------------------------------------


def test_robust_inverse_cdfs_of_every_distribution():
    from scipy.stats import norm

    from mpcsmc_cli.robust import Parameter
    from mpcsmc_cli.scenario import Uncertain

    u = np.array([0.0, 0.25, 0.5, 1.0])
    np.testing.assert_allclose(Parameter("K", Uncertain(rel=0.2), 0.5).from_unit(u), [0.4, 0.45, 0.5, 0.6])
    # nominal (1 + rel_std z), z standard normal truncated at ±trunc: z = Φ⁻¹(Φ(−t) + u (Φ(t) − Φ(−t)))
    p = Parameter("J", Uncertain(dist="normal", rel_std=0.1, trunc=2.0), 2.0)
    uu = np.array([0.01, 0.2, 0.5, 0.9])
    z = norm.ppf(norm.cdf(-2.0) + uu * (norm.cdf(2.0) - norm.cdf(-2.0)))
    np.testing.assert_allclose(p.from_unit(uu), 2.0 * (1 + 0.1 * z), rtol=1e-9)
    assert p.bounds == pytest.approx((1.6, 2.4))
    # integers low..high, each on an equal share of [0, 1]; choice: each value on an equal share
    ui = np.array([0.0, 0.33, 0.34, 0.66, 0.67, 0.999, 1.0])
    pi = Parameter("implementation.delay_samples", Uncertain(dist="integer", low=0, high=2), 0)
    np.testing.assert_array_equal(pi.from_unit(ui), [0, 0, 1, 1, 2, 2, 2])
    pc = Parameter("implementation.encoder_counts", Uncertain(dist="choice", values=(100.0, 400.0, 1000.0)), 400)
    np.testing.assert_array_equal(pc.from_unit(ui), [100, 100, 400, 400, 1000, 1000, 1000])


def test_robust_sample_changes_the_plant_and_keeps_the_nominal_model():
    from mpcsmc_cli.robust import sample_scenario

    sc = load_scenario("authority", ["uncertainty.K={rel=0.2}"])
    nominal = sc.model_plant
    s = sample_scenario(sc, ["K"], [0.43])
    assert s.plant.K == 0.43 and s.model_plant == nominal


def test_tune_bound_flags_at_three_percent_of_the_range():
    from mpcsmc_cli.tune import BOUND_NEAR, Parameter, bound_hits

    assert BOUND_NEAR == 0.03
    p = Parameter("pid.kp", 0.0, 100.0)
    values = {"low": 3.0, "none": 3.5, "mid": 50.0, "high_in": 97.0, "high_out": 96.5}
    got = {k: bound_hits([p], [v]).get("pid.kp") for k, v in values.items()}
    assert got == {"low": "low", "none": None, "mid": None, "high_in": "high", "high_out": None}


def test_tune_writes_a_list_entry_at_its_index():
    from mpcsmc_cli.tune import PARAMETERS, with_values

    sc = load_scenario("authority")
    q = sc.mpc.Q
    out = with_values(sc, [PARAMETERS["mpc.Q[1]"]], [7.0], "mpc")
    assert out.mpc.Q == (q[0], 7.0, q[2])
    out = with_values(sc, [PARAMETERS["smc.lambda[2]"], PARAMETERS["smc.lambda[0]"]], [0.5, 9.0], "smc")
    assert out.smc.lam[0] == 9.0 and out.smc.lam[2] == 0.5 and out.smc.lam[1] == sc.smc.lam[1]
    assert with_values(sc, [PARAMETERS["pid.kp"]], [3.0], "pid").pid.anti_windup == "clamp"  # FIXED


@pytest.mark.parametrize("horizon,Ts,H", [(0.29, 0.01, 29), (0.074, 0.01, 7), (0.076, 0.01, 8), (0.001, 0.01, 1)])
def test_nmpc_horizon_is_the_rounded_number_of_samples(horizon, Ts, H):
    from mpcsmc_cli.controllers.nmpc import horizon_samples

    assert 0.29 / 0.01 < 29  # the float quotient falls just below: floor would give 28
    sc = load_scenario("authority").with_updates(nmpc={"horizon": horizon}, simulation={"Ts": Ts})
    assert horizon_samples(sc) == H


def test_robust_spec_probability_counts_only_the_specs_that_apply():
    from mpcsmc_cli.robust import parse_spec, run_robust

    # a sine reference: step.overshoot applies to open-loop's voltage step only; the pid is judged on ISE alone
    sc = load_scenario("authority", ROBUST + ["open_loop.kind=step", "open_loop.u=2"])
    out = run_robust(sc, samples=4, controllers=["pid", "open-loop"], worst_evals=0,
                     specs=[parse_spec("ISE<=1e6"), parse_spec("step.overshoot<1e6")]).to_json()
    pid, ol = out["rows"]
    assert pid["spec_probability"] == 1.0  # ISE met by every sample; the overshoot is n/a for it, not a fail
    ov = ol["metrics"]["step.overshoot"]["values"]
    assert ol["spec_probability"] == float(np.mean([v is not None and v < 1e6 for v in ov]))


def test_dsmc_reports_the_band_theory_and_twice_the_largest_s_of_the_second_half():
    sc = load_scenario("authority", ["disturbance.noise_std=0", "simulation.T=1", "dsmc.reaching=gao"])
    r = simulate(sc, "dsmc")
    info = r.timing["controller_info"]
    s = np.asarray(r.trajectory["s"])
    assert info["band_measured_second_half"] == 2.0 * float(np.max(np.abs(s[len(s) // 2:])))
    eps, qTs, Ts = sc.dsmc.switching_gain, sc.dsmc.reaching_rate_Ts, sc.simulation.Ts
    assert info["quasi_sliding_band_theory"] == pytest.approx(2 * eps * Ts / (2 - qTs), rel=1e-14)
    assert info["boundary_layer"] == pytest.approx(eps * Ts / (1 - qTs), rel=1e-14)
