"""Tests of :mod:`mpcsmc_cli.stats`: the t quantiles against scipy (the library they cache)."""

from __future__ import annotations

import math

import numpy as np
from scipy.special import stdtrit

from mpcsmc_cli.stats import mean_ci95, paired_relative_ci95, t975
from mpcsmc_cli.t975_table import T975


def test_the_cached_t_quantiles_are_scipys_to_the_bit():
    """Every entry of the cache equals scipy.special.stdtrit(dof, 0.975) exactly; so does t975 on and
    beyond the table (where it calls stdtrit itself)."""
    assert len(T975) == 1000
    for dof in range(1, 1001):
        assert T975[dof - 1] == float(stdtrit(dof, 0.975)), dof
        assert t975(dof) == float(stdtrit(dof, 0.975))
    for dof in (1001, 5000):
        assert t975(dof) == float(stdtrit(dof, 0.975))
    # analytic: t_{0.975, 1} = tan(0.475 π) (the Cauchy quantile), t_{p, 2} = (2p − 1)/√(2 p (1 − p)) = 4.3026…
    assert math.isclose(t975(1), math.tan(0.475 * math.pi), rel_tol=1e-13)
    p = 0.975
    assert math.isclose(t975(2), (2 * p - 1) / math.sqrt(2 * p * (1 - p)), rel_tol=1e-13)


def test_intervals_use_the_t_quantile_of_n_minus_one_degrees_of_freedom():
    x = [3.0, 5.0, 4.5, 7.25]
    got = mean_ci95(x)
    half = float(stdtrit(3, 0.975)) * float(np.std(x, ddof=1)) / math.sqrt(4)
    assert got["mean"] == float(np.mean(x))
    assert got["ci95"] == [got["mean"] - half, got["mean"] + half]
    b = [2.0, 4.0, 5.0, 6.0]
    d = np.subtract(x, b)
    half_d = float(stdtrit(3, 0.975)) * float(np.std(d, ddof=1)) / 2
    lo, hi = paired_relative_ci95(x, b)
    assert math.isclose(lo, 100 * (d.mean() - half_d) / np.mean(b), rel_tol=1e-14)
    assert math.isclose(hi, 100 * (d.mean() + half_d) / np.mean(b), rel_tol=1e-14)
