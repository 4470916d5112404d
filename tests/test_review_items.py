"""Chattering metrics, the authority transient and the quasi-sliding band, the paper verdict (issue 15).

Expected values are analytic (a sine's frequency, a rail-to-rail square
wave's index), from an independent root find (the top speed), or from the
paper-notes' formulas (∂ṡ/∂u = −λ3 K/(J L)).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from mpcsmc_cli.metrics import CHATTER_SPLIT_HZ, chattering_metrics, tracking_metrics
from mpcsmc_cli.scenario import load_scenario

TS = 0.01  # the paper's sample time


def test_a_sine_has_its_own_frequency_and_power_on_the_right_side_of_the_split():
    t = np.arange(8192) * TS
    bin_hz = 1 / (1024 * TS)  # Welch segments of 1024 samples
    for f0, high in ((12.5, True), (1.0, False)):
        m = chattering_metrics(10 * np.sin(2 * np.pi * f0 * t), TS, 24.0)
        assert abs(m["dominant_hz"] - f0) <= bin_hz
        assert (m["high_share"] > 0.99) if high else (m["high_share"] < 0.01)
        assert m["split_hz"] == CHATTER_SPLIT_HZ
        # two reversals of Δu per period
        assert m["reversals_per_s"] == pytest.approx(2 * f0, rel=0.01)


def test_rail_to_rail_every_sample_is_index_one():
    n = 1000
    u = 24.0 * (-1.0) ** np.arange(n)
    m = chattering_metrics(u, TS, 24.0)
    assert m["chattering_index"] == pytest.approx(1.0, rel=1e-12)
    assert m["TV_u"] == pytest.approx(48.0 * (n - 1), rel=1e-12)
    assert m["reversals_per_s"] == pytest.approx((n - 2) / (n * TS), rel=1e-12)
    assert m["dominant_hz"] == pytest.approx(1 / (2 * TS))  # the Nyquist frequency
    # one definition of the total variation: the tracking metric's
    tv = tracking_metrics(np.arange(n) * TS, np.zeros(n), u, TS, 24.0)["TV_u"]
    assert m["TV_u"] == tv


def test_constant_u_does_not_chatter():
    m = chattering_metrics(np.full(500, 3.0), TS, 24.0)
    assert m["chattering_index"] == 0 and m["TV_u"] == 0 and m["reversals_per_s"] == 0
    assert math.isnan(m["dominant_hz"]) and math.isnan(m["high_share"])


def test_step_transient_is_the_least_move_time():
    """A 10 rad step at t = 3 s on authority: acceleration ≤ (K u_max/R + |a_d|)/J, speed ≤ the steady speed
    at u_max helped by the disturbance (root found here), trapezoid move time Δθ/ω + ω/a."""
    from mpcsmc_cli.analysis.feasibility import transient_authority

    sc = load_scenario("authority", ["reference.kind=step", "reference.step_value=10", "reference.step_time=3"])
    p = sc.plant
    a = (p.K * 24.0 / p.R + 0.5) / p.J
    w = brentq(lambda v: p.K * (24.0 - p.K * v) / p.R - p.b * v - 0.2 * math.tanh(5 * v) + 0.5, 0, 100)
    tr = transient_authority(sc)
    assert len(tr.events) == 1
    e = tr.events[0]
    assert e.t == pytest.approx(3.0) and e.d_theta == pytest.approx(10.0) and e.d_omega == 0
    assert 10 > w * w / a  # the move reaches the top speed: a trapezoid
    assert e.least_time == pytest.approx(10 / w + w / a, rel=1e-9)
    assert tr.share == pytest.approx(e.least_time / 10.0, rel=1e-9)


def test_paper_start_is_a_speed_gap():
    """The paper's sines start at ṙ(0) = 10·0.5 + 5·1.2 = 11 rad/s from rest (x(0) = 0)."""
    from mpcsmc_cli.analysis.feasibility import transient_authority

    tr = transient_authority(load_scenario("paper"))
    assert [(e.t, e.d_theta) for e in tr.events] == [(0.0, 0.0)]
    assert tr.events[0].d_omega == pytest.approx(11.0, rel=1e-12)


@pytest.mark.parametrize("name", ["paper", "authority"])
def test_quasi_sliding_band(name):
    """One sample of k sat(s/η) moves s by k |∂ṡ/∂u| Ts with ∂ṡ/∂u = −λ3 K/(J L) (paper-notes item 1)."""
    from mpcsmc_cli.analysis import analyze

    sc = load_scenario(name)
    q = analyze(sc, bound=False, short_sim=False).to_json()["sliding_surface"]["quasi_sliding"]
    p, smc = sc.plant, sc.smc
    dsdu = smc.lam[2] * p.K / (p.J * p.L)
    for lab, k in (("k0", smc.k0), ("k_max", smc.k_max)):
        assert q[lab]["band"] == pytest.approx(k * dsdu * sc.simulation.Ts, rel=1e-12)
        assert q[lab]["band_over_eta"] == pytest.approx(k * dsdu * sc.simulation.Ts / smc.eta, rel=1e-12)


def test_the_paper_verdict_is_one_decision():
    from mpcsmc_cli.paper import paper_marks, verdict

    assert verdict(load_scenario("paper")).comparable
    assert paper_marks(load_scenario("paper")).u_typical == 15.0  # the paper's "mostly within ±15 V"
    v = verdict(load_scenario("authority"))
    assert not v.comparable and v.differences == ["plant.K = 0.5"] and "plant.K" in v.reason
    assert not verdict(load_scenario("paper", ["simulation.T=2"])).comparable
    assert paper_marks(load_scenario("authority")) is None
    assert not verdict(None).comparable


def test_the_paper_table_goes_with_the_paper_name_only():
    from mpcsmc_cli.paper import names_the_paper

    assert names_the_paper(load_scenario("paper")) and names_the_paper(load_scenario("paper", ["simulation.T=2"]))
    assert not names_the_paper(load_scenario("authority")) and not names_the_paper(None)
