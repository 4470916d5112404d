"""The batched closed loop (:func:`mpcsmc_cli.simulation.simulate_batch`) against the single run.

Source of every expected value: :func:`mpcsmc_cli.simulation.simulate` of the
same run (seed, plant) on its own, which the rest of the suite checks against
independent implementations. A batch must reproduce it to the bit: every
trajectory column, the metrics, the status and message, the solver statistics,
the saved scenario TOML (the wall times ``solve_s`` and ``timing`` excepted).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mpcsmc_cli.runner import run_all
from mpcsmc_cli.controllers.base import StepOutput, libm_tanh, sat, sat_batch, saturate, saturate_batch
from mpcsmc_cli.disturbance import deterministic_part, noise_samples
from mpcsmc_cli.scenario import load_scenario
from mpcsmc_cli import simulation
from mpcsmc_cli.simulation import plant_run_scenario, simulate, simulate_batch

SHORT = ["simulation.T=1.5"]


def assert_same_run(single, batch):
    """Every deterministic part of two SimResults equal to the bit (NaN equal to NaN)."""
    assert batch.status == single.status
    assert batch.message == single.message
    assert repr(batch.metrics) == repr(single.metrics)  # repr: NaN == NaN, and -0.0 != 0.0
    assert batch.solver_failures == single.solver_failures
    assert batch.scenario_toml == single.scenario_toml
    assert batch.readings == single.readings and batch.seed == single.seed
    assert batch.controller == single.controller
    assert list(batch.trajectory) == list(single.trajectory)
    for name, col in single.trajectory.items():
        if name == "solve_s":  # wall time
            assert batch.trajectory[name].shape == col.shape
            continue
        other = batch.trajectory[name]
        assert other.dtype == col.dtype and other.shape == col.shape, name
        assert np.array_equal(other, col, equal_nan=True), name
        assert np.array_equal(np.signbit(other), np.signbit(col)), name
    for key in ("active_set_fallbacks", "controller_info"):
        assert batch.timing.get(key) == single.timing.get(key)


@pytest.mark.parametrize("scenario_name, controller, extra", [
    ("paper", "pid", []),
    ("paper", "pid", ["pid.anti_windup=clamp", "pid.derivative_filter=0.05"]),
    ("paper", "open-loop", []),
    ("paper", "open-loop", ["open_loop.u=5", "open_loop.step_time=0.3"]),
    ("paper", "smc", []),
    ("paper", "smc", ["smc.adaptation=sigma", "smc.surface=paper-literal"]),
    ("paper", "hybrid", []),
    ("paper", "hybrid", ["mpc.observer=on", "mpc.fail_every=7"]),
    ("paper", "mpc", ["mpc.fail_every=3"]),
    ("paper", "mpc", ["mpc.fail_every=1"]),  # no plan ever: the SMC backup of every run
    ("paper", "mpc", ["mpc.observer=on", "mpc.tracking=output"]),
    ("paper", "hybrid", ["mpc.fail_every=1"]),
    ("paper", "nmpc", ["simulation.T=0.3"]),
    ("paper", "dsmc", []),
    ("paper", "dsmc", ["dsmc.reaching=gao", "dsmc.observer=off"]),
    ("paper", "dsmc", ["implementation.delay_samples=1", "implementation.encoder_counts=4096"]),
    ("ctms-speed", "dsmc", ["simulation.T=0.1"]),
    ("ctms-speed", "pid", ["simulation.T=0.2"]),
    ("ctms-speed", "smc", ["simulation.T=0.2"]),
    ("ctms-speed", "hybrid", ["simulation.T=0.1"]),
    ("servo-uncertain", "hybrid", []),
    ("servo-uncertain", "mpc", []),
])
def test_batch_equals_single_runs(scenario_name, controller, extra):
    sc = load_scenario(scenario_name, SHORT + extra)
    seeds = [0, 3, 11]
    batch = simulate_batch(sc, controller, seeds)
    assert [r.seed for r in batch] == seeds
    for seed, res in zip(seeds, batch):
        assert_same_run(simulate(sc, controller, seed=seed), res)


@pytest.mark.parametrize("controller", ["pid", "smc", "hybrid", "open-loop"])
def test_batch_equals_single_runs_rk4(controller):
    sc = load_scenario("paper", ["simulation.T=0.4", "simulation.integrator=rk4", "simulation.substeps=4",
                                 "open_loop.u=3"])
    batch = simulate_batch(sc, controller, [2, 7])
    for seed, res in zip([2, 7], batch):
        assert_same_run(simulate(sc, controller, seed=seed), res)


def test_disturbance_stream_is_the_single_runs_whatever_the_batch():
    """Seed s draws the noise of a single run with seed s, wherever s sits in the batch."""
    sc = load_scenario("paper", SHORT)
    t = np.arange(sc.n_steps) * sc.simulation.Ts
    a = simulate_batch(sc, "pid", [5, 1, 9])
    b = simulate_batch(sc, "pid", [9, 5])
    for res in a:
        # d_k = amplitude sin(frequency t_k) + noise_std n_k, n from default_rng(seed) (disturbance.py)
        expected = deterministic_part(sc.disturbance, t) + noise_samples(sc.disturbance, sc.n_steps, res.seed)
        assert np.array_equal(res.trajectory["d"], expected)
    assert_same_run(a[0], b[1])
    assert_same_run(a[2], b[0])
    assert not np.array_equal(a[0].trajectory["d"], a[1].trajectory["d"])


def _plants(sc, **changes_per_run):
    n = len(next(iter(changes_per_run.values())))
    return [sc.plant.model_copy(update={k: v[i] for k, v in changes_per_run.items()}) for i in range(n)]


@pytest.mark.parametrize("controller", ["pid", "hybrid", "smc", "dsmc"])
def test_plants_per_element(controller):
    """Each run integrates its own plant; the controllers keep believing in the scenario's model."""
    sc = load_scenario("paper", SHORT)
    plants = _plants(sc, K=[0.01, 0.02, 0.005], J=[0.01, 0.012, 0.009])
    batch = simulate_batch(sc, controller, [0, 0, 4], plants=plants)
    for plant, res, seed in zip(plants, batch, [0, 0, 4]):
        # the single run of that plant with the model pinned at the nominal one (as robust samples it)
        single_sc = sc.with_updates(plant=plant.model_dump(), model=sc.model_plant.model_dump())
        assert single_sc == plant_run_scenario(sc, plant)
        assert_same_run(simulate(single_sc, controller, seed=seed), res)
    assert batch[0].metrics["ISE"] != batch[1].metrics["ISE"]  # the same seed, another plant


def test_one_element_diverges_the_others_finish():
    """A run that leaves the divergence bound stops at its own sample; the batch goes on without it."""
    # open loop at u = 24 V: the current settles at u/R (24 A at R = 1, 0.24 A at R = 100), so a
    # bound of 5 is crossed by the R = 1 plant only, a few samples in (i ≈ u/L t)
    sc = load_scenario("paper", SHORT + ["open_loop.u=24", "open_loop.step_time=0", "simulation.divergence_bound=5"])
    # (R = 2: 12 A, crossed later than at R = 1)
    plants = _plants(sc, R=[100.0, 1.0, 100.0, 2.0])
    batch = simulate_batch(sc, "open-loop", [0, 1, 2, 3], plants=plants)
    assert [r.status for r in batch] == ["ok", "diverged", "ok", "diverged"]
    n = len(batch[1].trajectory["t"])
    assert 0 < n < len(batch[3].trajectory["t"]) < sc.n_steps and "state left the bound 5" in batch[1].message
    assert all(len(r.trajectory["t"]) == sc.n_steps for r in (batch[0], batch[2]))
    assert all(math.isnan(v) for v in (batch[1].metrics["ISE"], batch[1].metrics["IAE"]))
    for plant, res, seed in zip(plants, batch, [0, 1, 2, 3]):
        assert_same_run(simulate(plant_run_scenario(sc, plant), "open-loop", seed=seed), res)


def test_a_dsmc_run_that_stops_keeps_its_own_band():
    """The dsmc's measured band (timing.controller_info) is over the samples of its own run: a run of the
    batch that stops early reports the band of its samples, as its single run does."""
    # bound 18 found by trying: the K = 0.5 plant leaves it at sample 18 of 50, the others stay inside
    sc = load_scenario("paper", ["simulation.T=0.5", "simulation.divergence_bound=18"])
    plants = _plants(sc, K=[0.01, 0.5, 0.05])
    batch = simulate_batch(sc, "dsmc", [0, 1, 2], plants=plants)
    assert [r.status for r in batch] == ["ok", "diverged", "ok"]
    for plant, res, seed in zip(plants, batch, [0, 1, 2]):
        assert_same_run(simulate(plant_run_scenario(sc, plant), "dsmc", seed=seed), res)


@pytest.mark.parametrize("integrator", ["euler", "rk4"])
@pytest.mark.parametrize("controller", ["pid", "hybrid"])
def test_runs_stop_at_their_own_samples_under_feedback(controller, integrator):
    """Closed loops on plants that differ: the runs leaving a tight bound stop each at its own sample."""
    sc = load_scenario("paper", ["simulation.T=1.0", f"simulation.integrator={integrator}", "simulation.substeps=3",
                                 "simulation.divergence_bound=8"])
    plants = _plants(sc, R=[1.0, 30.0, 2.0, 60.0], K=[0.01, 0.2, 0.05, 0.4])
    batch = simulate_batch(sc, controller, [0, 1, 2, 3], plants=plants)
    statuses = [r.status for r in batch]
    assert "diverged" in statuses and "ok" in statuses, statuses
    for plant, res, seed in zip(plants, batch, [0, 1, 2, 3]):
        assert_same_run(simulate(plant_run_scenario(sc, plant), controller, seed=seed), res)


class NaNWhenFast:
    """A user controller (no batch_axis): PID-like u = 50 e, NaN once |ω| exceeds a limit."""

    name = "nan-when-fast"

    def __init__(self, limit):
        self.limit = limit
        self.calls = 0

    def reset(self, scenario, reference):
        self.r = reference.r.tolist()
        self.calls = 0

    def step(self, k, t, x):
        self.calls += 1
        if abs(x[1]) > self.limit:
            return StepOutput(u=math.nan)
        return StepOutput(u=saturate(50.0 * (self.r[k] - x[0]), 24.0), s=float(self.calls))


def test_a_controller_without_batch_axis_runs_per_element_and_a_nan_u_stops_its_run():
    sc = load_scenario("paper", SHORT)
    plants = _plants(sc, K=[0.01, 0.5])  # the strong motor turns fast enough to hit the limit
    ctrl = NaNWhenFast(limit=10.0)
    batch = simulate_batch(sc, ctrl, [0, 0], plants=plants)
    assert ctrl.calls == 0  # the object itself is not run: one deep copy per element
    assert batch[0].status == "ok" and batch[1].status == "diverged"
    assert "returned u = nan" in batch[1].message
    for plant, res in zip(plants, batch):
        assert_same_run(simulate(plant_run_scenario(sc, plant), NaNWhenFast(10.0), seed=0), res)
    # each element kept its own state: the call counter of run 0 counts every one of its samples
    assert batch[0].trajectory["s"][-1] == sc.n_steps


def test_all_elements_stop():
    sc = load_scenario("paper", SHORT + ["open_loop.u=24", "open_loop.step_time=0", "simulation.divergence_bound=5"])
    batch = simulate_batch(sc, "open-loop", [0, 1])
    assert [r.status for r in batch] == ["diverged", "diverged"]
    assert_same_run(simulate(sc, "open-loop", seed=1), batch[1])


def test_a_batch_too_large_for_memory_runs_in_parts(monkeypatch):
    sc = load_scenario("paper", ["simulation.T=0.5"])
    whole = simulate_batch(sc, "smc", [0, 1, 2, 3, 4])
    # room for two runs of N samples per part: 5 runs become parts of 2, 2 and 1
    monkeypatch.setattr(simulation, "BATCH_BYTES", 2 * simulation.BATCH_BYTES_PER_SAMPLE * sc.n_steps)
    parts = simulate_batch(sc, "smc", [0, 1, 2, 3, 4])
    for a, b in zip(whole, parts):
        assert_same_run(a, b)


def test_metrics_only_and_the_scenario_toml_of_each_seed():
    sc = load_scenario("paper", SHORT)
    batch = simulate_batch(sc, "pid", [4, 40, 400], keep_trajectory=False, overrides=["simulation.T=1.5"])
    for res in batch:
        single = simulate(sc, "pid", seed=res.seed, overrides=["simulation.T=1.5"])
        assert all(len(v) == 0 for v in res.trajectory.values())
        assert repr(res.metrics) == repr(single.metrics)
        assert res.scenario_toml == single.scenario_toml and f"seed = {res.seed}\n" in res.scenario_toml
        assert res.overrides == ["simulation.T=1.5"]


@pytest.mark.parametrize("min_runs", [1, 1000])  # batched, and one run after the other
def test_compare_runs_equal_the_single_runs(monkeypatch, min_runs):
    """``compare`` (run_all, jobs = 1) hands every controller's seeds to one batch: same runs as simulate."""
    monkeypatch.setattr(simulation, "BATCH_MIN_RUNS", min_runs)
    sc = load_scenario("paper", ["simulation.T=0.8"])
    seeds = [0, 1, 2]
    results, _ = run_all(sc, ["hybrid", "pid", "open-loop"], seeds, jobs=1)
    for c, runs in results.items():
        assert [r.seed for r in runs] == seeds
        for s, r in zip(seeds, runs):
            assert_same_run(simulate(sc, c, seed=s), r)


def test_batch_helpers_are_the_scalar_ones_element_by_element():
    z = np.array([-3.0, -1.0, -0.0, 0.0, 0.5, 1.0, 2.0, np.nan, np.inf, -np.inf, 24.0, 30.0])
    for fast, slow, args in ((sat_batch, sat, ()), (saturate_batch, saturate, (24.0,))):
        got = fast(z, *args)
        want = np.array([slow(v, *args) for v in z.tolist()])
        assert np.array_equal(got, want, equal_nan=True) and np.array_equal(np.signbit(got), np.signbit(want))
    x = np.random.default_rng(1).standard_normal(1000) * 3
    assert libm_tanh(x).tolist() == [math.tanh(v) for v in x.tolist()]


def test_the_batch_operations_of_many_runs_are_those_of_one_run_element_by_element():
    """batch_ops: ArrayOps gives, element by element, what FloatOps gives on each float (the one code path of
    a controller's step, on floats for one run and on arrays for many), NaN, inf and -0.0 included."""
    from mpcsmc_cli.controllers.base import ArrayOps, FloatOps, batch_ops

    assert batch_ops(1) is FloatOps and batch_ops(2) is ArrayOps
    special = [0.0, -0.0, 1.0, -1.0, 0.5, -2.5, 2.5, 1e300, -1e300, math.inf, -math.inf, math.nan, 3e-320, 7.0, 24.0]
    a = np.array(special)
    b = np.array(special[::-1])

    def same(got, want):
        want = np.array(want, dtype=float)
        assert np.array_equal(np.asarray(got, dtype=float), want, equal_nan=True)
        assert np.array_equal(np.signbit(got), np.signbit(want))

    for op in ("abs", "tanh", "sat"):
        same(getattr(ArrayOps, op)(a), [getattr(FloatOps, op)(v) for v in special])
    same(ArrayOps.saturate(a, 24.0), [FloatOps.saturate(v, 24.0) for v in special])
    for op in ("minimum", "maximum", "copysign"):
        same(getattr(ArrayOps, op)(a, b), [getattr(FloatOps, op)(v, w) for v, w in zip(special, special[::-1])])
        same(getattr(ArrayOps, op)(7.0, a), [getattr(FloatOps, op)(7.0, v) for v in special])
    finite = [v for v in special if math.isfinite(v) and abs(v) < 1e300]
    for op in ("floor", "rint"):
        same(getattr(ArrayOps, op)(np.array(finite) / 0.5), [float(getattr(FloatOps, op)(v / 0.5)) for v in finite])
    same(ArrayOps.where(a > b, a, b), [FloatOps.where(v > w, v, w) for v, w in zip(special, special[::-1])])
    assert ArrayOps.peak(a[:3]) == max(FloatOps.peak(v) for v in special[:3])
    with np.errstate(all="ignore"):  # as in the loop: inf + -inf is NaN
        assert math.isnan(ArrayOps.peak(a)) and not ArrayOps.finite(a) and ArrayOps.finite(a[:9])
    same(ArrayOps.scatter(4, [1, 3], (5.0, -0.0)), [math.nan, 5.0, math.nan, -0.0])
    assert FloatOps.scatter(1, [0], (5.0,)) == 5.0 and FloatOps.put(1.0, [0], 2.0) == 2.0
    same(ArrayOps.put(np.array([1.0, 2.0, 3.0]), [0, 2], np.array([-0.0, 9.0, 8.0])), [-0.0, 2.0, 8.0])
    assert ArrayOps.item((a, b), 2) == (1.0, special[-3]) and FloatOps.item((1.0, 2.0), 0) == (1.0, 2.0)


def test_robust_batch_equals_its_samples_one_by_one(monkeypatch):
    """robust's task (evaluate_batch) advances its plant samples together: the same as run_sample each."""
    from mpcsmc_cli.robust import evaluate_batch, run_sample

    monkeypatch.setattr(simulation, "BATCH_MIN_RUNS", 2)  # three samples: a batch

    sc = load_scenario("servo-uncertain", ["simulation.T=0.5"])
    names = ["K", "J", "R"]
    factors = [(1, 1, 1), (0.8, 1.2, 1.1), (1.3, 0.7, 0.9)]
    rows = [(sc.plant.K * f, sc.plant.J * g, sc.plant.R * h) for f, g, h in factors]
    for controller in ("hybrid", "pid", "smc"):
        batch = evaluate_batch(sc, controller, names, rows)
        single = [run_sample(sc, controller, names, row) for row in rows]
        assert batch == single
        assert len({r.metrics["ISE"] for r in batch}) == 3  # three plants, three results


def test_a_batch_shares_its_first_cores_choice_of_solve(monkeypatch):
    """The cores of a batch share the first core's problem: on the C solve one C problem and one CBatch;
    without it (no compiler: mpc_c's backend None, or MPCSMC_COMPILED=0) every core on numpy and no batch
    solve linked: the cores solve one after another, each its single run's arithmetic."""
    from mpcsmc_cli.controllers import mpc, mpc_c
    from mpcsmc_cli.reference import sample_reference

    sc = load_scenario("paper", SHORT)
    ref = sample_reference(sc.reference, sc.simulation.Ts, sc.n_steps + sc.mpc.Np + 1)
    if mpc_c.backend() is not None:
        cores = mpc.batch_cores(sc, ref, 5)
        assert all(core._c.problem is cores[0]._c.problem for core in cores)
        assert all(isinstance(core.batch_solve, mpc.CBatch) for core in cores)
    for no_c in ("backend", "switch"):
        with monkeypatch.context() as m:
            if no_c == "backend":
                m.setattr(mpc_c, "_BACKEND", [None])
            else:
                m.setenv("MPCSMC_COMPILED", "0")
            cores = mpc.batch_cores(sc, ref, 20)
            assert [core.backend() for core in cores] == ["numpy"] * 20
            assert all(getattr(core, "batch_solve", None) is None for core in cores)


def test_a_batchs_cores_share_one_problem_but_keep_their_own_state():
    """batch_cores makes the targets and the condensed QP once for the batch (read only); each core
    still has its own plan, warm start and counts."""
    from mpcsmc_cli.controllers import mpc
    from mpcsmc_cli.reference import sample_reference

    sc = load_scenario("paper", SHORT)
    ref = sample_reference(sc.reference, sc.simulation.Ts, sc.n_steps + sc.mpc.Np + 1)
    cores = mpc.batch_cores(sc, ref, 3)
    alone = mpc.MPCCore(sc, ref)
    for core in cores[1:]:
        assert core.qp is cores[0].qp and core.scaled_targets is cores[0].scaled_targets
    for core in cores:
        np.testing.assert_array_equal(core.targets, alone.targets)
        np.testing.assert_array_equal(core.scaled_targets, alone.scaled_targets)
    cores[0].solves = 5
    assert cores[1].solves == 0 and cores[1].plan is None


@pytest.mark.parametrize("controller", ["pid", "hybrid", NaNWhenFast(10.0)])
def test_simulate_many_is_the_same_batched_or_run_by_run(monkeypatch, controller):
    """simulate_many picks the batch from BATCH_MIN_RUNS runs on; either way the results are simulate's."""
    sc = load_scenario("paper", SHORT)
    plants = _plants(sc, K=[0.01, 0.5, 0.02])
    monkeypatch.setattr(simulation, "BATCH_MIN_RUNS", 3)
    batched = simulation.simulate_many(sc, controller, [0, 1, 2], plants=plants, keep_trajectory=False)
    monkeypatch.setattr(simulation, "BATCH_MIN_RUNS", 4)
    one_by_one = simulation.simulate_many(sc, controller, [0, 1, 2], plants=plants, keep_trajectory=False)
    for a, b in zip(batched, one_by_one):
        assert_same_run(b, a)
    assert len({r.metrics["ISE"] for r in batched}) == 3


def _without_c(monkeypatch, how: str) -> None:
    """Take the C solve away as a machine without a compiler does (``backend``: mpc_c finds none), or by the
    diagnosis switch (``switch``: MPCSMC_COMPILED=0); ``c``: leave it (skipped where it does not load)."""
    from mpcsmc_cli.controllers import mpc_c

    if how == "backend":
        monkeypatch.setattr(mpc_c, "_BACKEND", [None])
    elif how == "switch":
        monkeypatch.setenv("MPCSMC_COMPILED", "0")
    elif mpc_c.backend() is None:
        pytest.skip("no C compiler or no numpy/scipy OpenBLAS here")


#: Runs of the large batches below: main before issue 25 solved a batch of 16 or more runs without the C solve
#: by a vectorised numpy QP (NumpyBatch) that agreed with the single runs only to round-off.
LARGE_BATCH = 20


@pytest.mark.parametrize("how", ["backend", "switch", "c"])
@pytest.mark.parametrize("controller", ["hybrid", "mpc"])
def test_a_large_batch_equals_its_single_runs_with_or_without_the_c_solve(monkeypatch, controller, how):
    """A batch of LARGE_BATCH runs equals each single run to the bit, whether the MPC solves in C or with
    numpy (the cores one after another). A fast sine saturates the motor: active bounds and warm starts
    in play."""
    _without_c(monkeypatch, how)
    sc = load_scenario("paper", ["simulation.T=0.6", "reference.frequencies=[3.0, 7.0]"])
    seeds = list(range(LARGE_BATCH))
    batch = simulate_batch(sc, controller, seeds)
    saturated = 0
    for seed, run in zip(seeds, batch):
        single = simulate(sc, controller, seed=seed)
        assert single.timing["mpc_backend"] == run.timing["mpc_backend"] == ("c" if how == "c" else "numpy")
        assert_same_run(single, run)
        saturated += int(np.any(np.abs(single.trajectory["u_mpc"]) >= sc.actuator.u_max - 1e-9))
    assert saturated > 0


@pytest.mark.parametrize("how", ["backend", "c"])
def test_a_large_batch_whose_run_stops_equals_its_single_runs(monkeypatch, how):
    """A run that leaves the divergence bound stops at its own sample; the others go on (core by core from
    then on, on the C solve) and every run still equals its single run to the bit."""
    _without_c(monkeypatch, how)
    sc = load_scenario("paper", ["simulation.T=1.0", "simulation.divergence_bound=8"])
    n = LARGE_BATCH
    R = [60.0] * n
    K = [0.4] * n
    R[5], K[5] = 1.0, 0.01  # the paper's motor: its current leaves |x| <= 8 within the second
    plants = _plants(sc, R=R, K=K)
    batch = simulate_batch(sc, "hybrid", list(range(n)), plants=plants)
    statuses = [r.status for r in batch]
    assert statuses[5] == "diverged" and statuses.count("ok") == n - 1, statuses
    for seed, (plant, run) in enumerate(zip(plants, batch)):
        assert_same_run(simulate(plant_run_scenario(sc, plant), "hybrid", seed=seed), run)
