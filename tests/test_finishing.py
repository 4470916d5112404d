"""The cheaper finishing of many runs (issue 26 item 4) against what it replaced.

Sources of the expected values: numpy's own ``np.percentile`` (method "linear") for
:func:`mpcsmc_cli.metrics._linear_percentiles`; ``np.random.default_rng(seed).standard_normal(n)``
for :func:`mpcsmc_cli.disturbance.standard_normal`; the single run's MPC core
(:func:`mpcsmc_cli.simulation.simulate`) for the cores of a batch after :class:`CBatch` deferred
their plan hand-over.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest

from mpcsmc_cli import disturbance
from mpcsmc_cli.controllers import make_controller
from mpcsmc_cli.metrics import _linear_percentiles, solve_time_summary
from mpcsmc_cli.scenario import load_scenario
from mpcsmc_cli.simulation import simulate, simulate_batch


def bits(x: float) -> bytes:
    return struct.pack("<d", x)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 7, 100, 101, 999, 1000, 1001])
def test_linear_percentiles_are_numpys_to_the_bit(n):
    rng = np.random.default_rng(n)
    for trial in range(200):
        x = rng.exponential(2e-5, n) * 1e6
        if trial % 4 == 0:
            x = np.round(x, 1)  # ties
        expected = [float(v) for v in np.percentile(x, [50, 99])]
        got = _linear_percentiles(x.copy(), (0.5, 0.99))
        assert [bits(v) for v in got] == [bits(v) for v in expected], (n, trial)
    for q in (0.0, 0.25, 0.75, 1.0):  # the ends: numpy takes the extreme values
        assert bits(_linear_percentiles(x, (q,))[0]) == bits(float(np.percentile(x, 100 * q)))


def test_solve_time_summary_leaves_its_argument_alone():
    s = np.array([3e-5, 1e-5, np.nan, 2e-5, 5e-5])
    kept = s.copy()
    out = solve_time_summary(s)
    assert np.array_equal(s, kept, equal_nan=True)
    assert out["first"] == 30.0 and out["max"] == 50.0  # the first finite sample, the largest


def test_standard_normal_is_default_rngs_draw_and_read_only():
    for seed in (0, 7, 123456):
        z = disturbance.standard_normal(seed, 500)
        assert np.array_equal(z, np.random.default_rng(seed).standard_normal(500))
        assert disturbance.standard_normal(seed, 500) is z  # kept
        with pytest.raises(ValueError):
            z[0] = 1.0


def test_standard_normal_cache_stays_within_its_bound(monkeypatch):
    monkeypatch.setattr(disturbance, "NORMAL_CACHE_VALUES", 1000)
    monkeypatch.setattr(disturbance, "_normal_cache", {})
    monkeypatch.setattr(disturbance, "_normal_held", [0])
    for seed in range(10):
        disturbance.standard_normal(seed, 300)
        assert sum(len(v) for v in disturbance._normal_cache.values()) <= 1000
        assert disturbance._normal_held[0] == sum(len(v) for v in disturbance._normal_cache.values())
    assert (9, 300) in disturbance._normal_cache and (0, 300) not in disturbance._normal_cache
    big = disturbance.standard_normal(3, 5000)  # larger than the bound: drawn, not kept
    assert np.array_equal(big, np.random.default_rng(3).standard_normal(5000))
    assert (3, 5000) not in disturbance._normal_cache


@pytest.mark.parametrize("name", ["hybrid", "mpc"])
def test_batch_cores_end_in_the_single_runs_state(name):
    """After a batch, each core's solve count and plan are its single run's (CBatch hands them over)."""
    sc = load_scenario("paper", ["simulation.T=0.3"])
    seeds = [0, 1, 2, 3]
    ctrl = make_controller(name)
    simulate_batch(sc, ctrl, seeds, keep_trajectory=False)
    for b, seed in enumerate(seeds):
        one = make_controller(name)
        simulate(sc, one, seed=seed)
        core = ctrl.mpc.cores[b]
        assert core.solves == one.core.solves
        assert core.plan_age == one.core.plan_age
        assert np.array_equal(core.plan, one.core.plan)
