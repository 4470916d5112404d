"""The batched closed loop (:func:`mpcsmc_cli.simulation.simulate_batch`) against the single run.

Source of every expected value: :func:`mpcsmc_cli.simulation.simulate` of the
same run (seed, plant) on its own, which the rest of the suite checks against
independent implementations. A batch must reproduce it to the bit: every
trajectory column, the metrics, the status and message, the solver statistics,
the saved scenario TOML (the wall times ``solve_s`` and ``timing`` excepted).
"""

from __future__ import annotations

import dataclasses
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
    for key in ("active_set_fallbacks",):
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
    return [dataclasses.replace(sc.plant, **{k: v[i] for k, v in changes_per_run.items()}) for i in range(n)]


@pytest.mark.parametrize("controller", ["pid", "hybrid", "smc", "dsmc"])
def test_plants_per_element(controller):
    """Each run integrates its own plant; the controllers keep believing in the scenario's model."""
    sc = load_scenario("paper", SHORT)
    plants = _plants(sc, K=[0.01, 0.02, 0.005], J=[0.01, 0.012, 0.009])
    batch = simulate_batch(sc, controller, [0, 0, 4], plants=plants)
    for plant, res, seed in zip(plants, batch, [0, 0, 4]):
        # the single run of that plant with the model pinned at the nominal one (as robust samples it)
        single_sc = sc.with_updates(plant=dataclasses.asdict(plant), model=dataclasses.asdict(sc.model_plant))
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
    """A user controller (no step_batch): PID-like u = 50 e, NaN once |ω| exceeds a limit."""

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


def test_a_controller_without_step_batch_runs_per_element_and_a_nan_u_stops_its_run():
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
        assert len({r["metrics"]["ISE"] for r in batch}) == 3  # three plants, three results


def test_batch_cores_tell_each_core_the_batch_total(monkeypatch):
    """A core of a batch of n runs of N samples is told n N expected samples."""
    from mpcsmc_cli.controllers import mpc

    seen = []

    class Counting:
        def __init__(self, scenario, reference, expected_samples=None, like=None, **_):
            seen.append(expected_samples)

    sc = load_scenario("paper", SHORT)
    monkeypatch.setattr(mpc, "MPCCore", Counting)
    assert len(mpc.batch_cores(sc, None, 7)) == 7 and seen == [7 * sc.n_steps] * 7


@pytest.mark.parametrize("overrides, divided", [([], True), (["mpc.fail_every=5"], False),
                                                 (["mpc.solver=cvxpy"], False)])
def test_a_numpy_batch_counts_a_twentieth_of_its_samples(monkeypatch, overrides, divided):
    """A batch of 16 runs that numpy would solve as a NumpyBatch tells each core n N / 20 expected
    samples (the compiled solve saves ~20x less a sample there); one it would not, n N."""
    from mpcsmc_cli.controllers import mpc

    seen = []

    class Counting:
        def __init__(self, scenario, reference, expected_samples=None, like=None, **_):
            seen.append(expected_samples)

    sc = load_scenario("paper", SHORT + overrides)
    monkeypatch.setattr(mpc, "MPCCore", Counting)
    monkeypatch.setattr(mpc.KernelBatch, "link", staticmethod(lambda cores: None))
    monkeypatch.setattr(mpc.NumpyBatch, "link", staticmethod(lambda cores: None))
    n = mpc.NUMPY_BATCH_MIN_RUNS
    mpc.batch_cores(sc, None, n)
    total = n * sc.n_steps
    assert seen == [total // mpc.NUMPY_BATCH_SAVING_RATIO if divided else total] * n


def test_a_large_numpy_batch_stays_on_numpy(monkeypatch):
    """From NUMPY_BATCH_OVER_COMPILED_RUNS runs on, a batch a NumpyBatch serves tells its cores 0 expected
    samples (the vectorised solve is cheaper than the compiled one there: measured, see the constant),
    one run fewer still the n N / 20 of a numpy batch."""
    from mpcsmc_cli.controllers import mpc

    seen = []

    class Counting:
        def __init__(self, scenario, reference, expected_samples=None, like=None, **_):
            seen.append(expected_samples)

    sc = load_scenario("paper", SHORT)
    monkeypatch.setattr(mpc, "MPCCore", Counting)
    monkeypatch.setattr(mpc.KernelBatch, "link", staticmethod(lambda cores: None))
    monkeypatch.setattr(mpc.NumpyBatch, "link", staticmethod(lambda cores: None))
    n = mpc.NUMPY_BATCH_OVER_COMPILED_RUNS
    mpc.batch_cores(sc, None, n)
    assert seen == [0] * n
    seen.clear()
    mpc.batch_cores(sc, None, n - 1)
    assert seen == [(n - 1) * sc.n_steps // mpc.NUMPY_BATCH_SAVING_RATIO] * (n - 1)


def test_a_batch_looks_at_the_compiled_cache_once(monkeypatch):
    """The cores of a batch share the first core's choice of solve: the C solve's one problem, or (the C
    solve taken away) kernel_for_run asked once a batch."""
    from mpcsmc_cli.controllers import compiled, mpc, mpc_c

    asked = []
    real = compiled.kernel_for_run
    monkeypatch.setattr(compiled, "kernel_for_run", lambda n: asked.append(n) or real(n))
    sc = load_scenario("paper", SHORT)
    from mpcsmc_cli.reference import sample_reference

    ref = sample_reference(sc.reference, sc.simulation.Ts, sc.n_steps + sc.mpc.Np + 1)
    if mpc_c.backend() is not None:
        cores = mpc.batch_cores(sc, ref, 5)
        assert asked == [] and all(core._c.problem is cores[0]._c.problem for core in cores)
    monkeypatch.setattr(mpc_c, "_BACKEND", [None])
    cores = mpc.batch_cores(sc, ref, 5)
    assert len(asked) == 1 and all(core.kernel is cores[0].kernel for core in cores)


def test_a_numpy_batch_of_a_long_horizon_stays_within_its_memory():
    """NumpyBatch holds n runs' lag products (3 Np (Nc - 1) numbers each): a horizon whose batch would
    exceed NUMPY_BATCH_BYTES (the scenario allows a single QP up to 2 GiB) is solved core by core."""
    from mpcsmc_cli.controllers import mpc

    paper = load_scenario("paper").mpc
    assert mpc.NumpyBatch.serves(paper, False, 100)
    assert mpc.numpy_batch_bytes(paper, 100) < 2 << 20  # the paper's 100 runs: about a megabyte
    long = load_scenario("paper", ["mpc.Np=2000", "mpc.Nc=1000"]).mpc
    assert mpc.numpy_batch_bytes(long, 16) > mpc.NUMPY_BATCH_BYTES
    assert not mpc.NumpyBatch.serves(long, False, 16)
    # the estimate covers what build_batch allocates for its batch (within a factor 2)
    sc = load_scenario("paper", ["mpc.Np=60", "mpc.Nc=30"])
    qp = mpc.FastCondensedQP(sc)
    buf = qp._batch_buffers(20)
    held = sum(v.nbytes for v in vars(buf).values() if isinstance(v, np.ndarray) and v.base is None)
    assert held <= mpc.numpy_batch_bytes(sc.mpc, 20) <= 2 * held + 8 * 20 * 4 * 30 * 30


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


@pytest.mark.parametrize("controller", ["hybrid", "mpc"])
def test_the_one_kernel_call_per_sample_gives_each_run_its_own_compiled_solve(monkeypatch, controller):
    """With the compiled MPC forced on, a batch's cores share one solve_mpc_batch call a sample
    (KernelBatch); each run must still equal, to the bit, its single run, which calls
    solve_mpc_sample from Python for itself (the same compiled code)."""
    pytest.importorskip("numba")
    from mpcsmc_cli.controllers import mpc

    monkeypatch.setenv("MPCSMC_COMPILED", "1")
    linked = []
    real_link = mpc.KernelBatch.link

    def spy(cores):
        real_link(cores)
        linked.append(getattr(cores[0], "batch_solve", None) is not None)

    monkeypatch.setattr(mpc.KernelBatch, "link", staticmethod(spy))
    # a fast sine saturates the paper's motor: active bounds, warm starts and plans all in play
    sc = load_scenario("paper", SHORT + ["reference.frequencies=[3.0, 7.0]"])
    seeds = [0, 5, 9]
    batch = simulate_batch(sc, controller, seeds)
    assert linked == [True]
    for seed, run in zip(seeds, batch):
        assert_same_run(simulate(sc, controller, seed=seed), run)


def assert_close_run(single, batch, rel=1e-9):
    """Two SimResults equal in everything discrete (status, message, failures, fallbacks, scenario)
    and in every number to ``rel``: the batched numpy MPC solve (NumpyBatch) agrees with each run's own
    solve to round-off, which the closed loop carries on without amplifying it beyond this here."""
    assert batch.status == single.status and batch.message == single.message
    assert batch.solver_failures == single.solver_failures
    assert batch.scenario_toml == single.scenario_toml and batch.seed == single.seed
    assert batch.timing.get("active_set_fallbacks") == single.timing.get("active_set_fallbacks")
    assert list(batch.trajectory) == list(single.trajectory)
    for name, col in single.trajectory.items():
        if name == "solve_s":
            continue
        other = batch.trajectory[name]
        assert other.shape == col.shape, name
        if col.dtype == bool:
            assert np.array_equal(other, col), name
            continue
        scale = max(1.0, float(np.nanmax(np.abs(col))) if np.isfinite(col).any() else 1.0)
        np.testing.assert_allclose(other, col, rtol=rel, atol=rel * scale, equal_nan=True, err_msg=name)
    for key, value in single.metrics.items():
        if isinstance(value, float) and math.isfinite(value):
            assert batch.metrics[key] == pytest.approx(value, rel=rel, abs=1e-12), key


def _spy_numpy_batch(monkeypatch):
    """Record, for every batch of MPC cores, whether a NumpyBatch was linked to it."""
    from mpcsmc_cli.controllers import mpc

    linked = []
    real_link = mpc.NumpyBatch.link

    def spy(cores):
        real_link(cores)
        linked.append(isinstance(getattr(cores[0], "batch_solve", None), mpc.NumpyBatch))

    monkeypatch.setattr(mpc.NumpyBatch, "link", staticmethod(spy))
    return linked


@pytest.mark.parametrize("controller", ["hybrid", "mpc"])
def test_a_large_batch_on_the_numpy_solve_agrees_with_its_single_runs(monkeypatch, controller):
    """From NUMPY_BATCH_MIN_RUNS runs on, the cores' numpy solves go in one vectorised call a sample
    (NumpyBatch); each run then agrees with its single run to round-off (not to the bit), with the
    same discrete outcome. A fast sine saturates the motor: active bounds and warm starts in play."""
    from mpcsmc_cli.controllers.mpc import NUMPY_BATCH_MIN_RUNS

    monkeypatch.setenv("MPCSMC_COMPILED", "0")
    linked = _spy_numpy_batch(monkeypatch)
    sc = load_scenario("paper", ["simulation.T=0.6", "reference.frequencies=[3.0, 7.0]"])
    seeds = list(range(NUMPY_BATCH_MIN_RUNS))
    batch = simulate_batch(sc, controller, seeds)
    assert linked == [True]
    saturated = 0
    for seed, run in zip(seeds, batch):
        single = simulate(sc, controller, seed=seed)
        assert_close_run(single, run)
        saturated += int(np.any(np.abs(single.trajectory["u_mpc"]) >= sc.actuator.u_max - 1e-9))
    assert saturated > 0


def test_a_large_batch_hands_its_runs_back_to_their_cores_when_one_stops(monkeypatch):
    """A run that leaves the divergence bound ends the vectorised solve (NumpyBatch.release): the
    others go on core by core from the plans and warm starts the batch held, and still agree with
    their single runs; the stopped run stops at its own sample."""
    from mpcsmc_cli.controllers.mpc import NUMPY_BATCH_MIN_RUNS

    monkeypatch.setenv("MPCSMC_COMPILED", "0")
    linked = _spy_numpy_batch(monkeypatch)
    sc = load_scenario("paper", ["simulation.T=1.0", "simulation.divergence_bound=8"])
    n = NUMPY_BATCH_MIN_RUNS
    R = [60.0] * n
    K = [0.4] * n
    R[5], K[5] = 1.0, 0.01  # the paper's motor: its current leaves |x| <= 8 within the second
    plants = _plants(sc, R=R, K=K)
    batch = simulate_batch(sc, "hybrid", list(range(n)), plants=plants)
    assert linked == [True]
    statuses = [r.status for r in batch]
    assert statuses[5] == "diverged" and statuses.count("ok") == n - 1, statuses
    for seed, (plant, run) in enumerate(zip(plants, batch)):
        assert_close_run(simulate(plant_run_scenario(sc, plant), "hybrid", seed=seed), run)
