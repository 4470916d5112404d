"""One actuator-authority verdict (analysis.feasibility.authority) behind compare, analyze and the report.

Before, ``comparison.authority_summary`` judged by stall torque and top speed,
``analysis.feasibility`` by the flatness voltage and ``report.content`` by
either, so they could disagree. The cases below are the ones where they did:

* a fast sine on a strong motor: enough torque and top speed, but following it
  needs more than u_max through the inductance (L di/dt). The expected peak
  voltage is computed here in closed form for a frictionless plant without
  disturbance (u = α cos ωt + β sin ωt);
* a large step on a strong motor: the smooth part needs nothing, but the move
  takes (|Δθ|/w_max + w_max/a_max) ≈ 29 % of the run at the limit;
* a speed reference, whose ṙ is an acceleration, not a speed.
"""

from __future__ import annotations

import math

import pytest

from mpcsmc_cli import comparison as cmp
from mpcsmc_cli.analysis.feasibility import (INSUFFICIENT, LIMITED, SUFFICIENT, AuthorityVerdict, authority,
                                             feasibility, verdict_from_feasibility)
from mpcsmc_cli.report import content
from mpcsmc_cli.report.data import ReportData
from mpcsmc_cli.analysis.records import Feasibility
from mpcsmc_cli.analysis.records import Analysis
from mpcsmc_cli.scenario import load_scenario

FRICTIONLESS = ["plant.friction_coulomb=0.0", "disturbance.amplitude=0.0", "disturbance.noise_std=0.0"]


def sine_on_a_strong_motor(amplitude: float, w: float = 20.0):
    """authority's motor (K = 0.5) tracking A sin(w t), starting on the reference (θ = 0, ω = A w)."""
    return load_scenario("authority", FRICTIONLESS + [
        f"reference.amplitudes=[{amplitude!r}]", f"reference.frequencies=[{w!r}]",
        f"simulation.x0=[0.0,{amplitude * w!r},0.0]"])


def closed_form_peak_voltage(sc) -> float:
    """Peak of u = L di/dt + R i + K ṙ with i = (J r̈ + b ṙ)/K for r = A sin(w t): sqrt(α² + β²)."""
    p = sc.plant
    A, w = sc.reference.amplitudes[0], sc.reference.frequencies[0]
    cos_part = -p.L * p.J * A * w ** 3 / p.K + p.R * p.b * A * w / p.K + p.K * A * w
    sin_part = -p.L * p.b * A * w ** 2 / p.K - p.R * p.J * A * w ** 2 / p.K
    return math.hypot(cos_part, sin_part)


def report_verdict(sc) -> str:
    """The report's verdict from the saved analysis alone (no runs, so no saturation qualifier)."""
    data = ReportData(source="<test>", kind="compare", runs={}, comparison=None,
                      analysis=Analysis(feasibility=feasibility(sc)), scenario_toml="", scenario=sc)
    return content.authority_verdict(data)["verdict"]


def test_the_flatness_peak_is_the_closed_form_one():
    sc = sine_on_a_strong_motor(0.5)
    assert authority(sc).peak_voltage == pytest.approx(closed_form_peak_voltage(sc), rel=1e-3)


@pytest.mark.parametrize("factor,expected", [(0.9, SUFFICIENT), (1.1, INSUFFICIENT)])
def test_a_fast_sine_is_judged_by_its_voltage_not_by_torque_and_top_speed(factor, expected):
    probe = sine_on_a_strong_motor(1.0)
    amplitude = factor * probe.actuator.u_max / closed_form_peak_voltage(probe)  # peak = factor * u_max
    sc = sine_on_a_strong_motor(amplitude)
    one = authority(sc)
    assert one.verdict == expected
    summary = cmp.authority_summary(sc)
    # the old criterion would have said sufficient in both cases: torque and top speed are ample
    assert summary["stall_torque"] > summary["friction_plus_disturbance"]
    assert summary["max_speed"] > summary["reference_peak_speed"]
    assert summary["sufficient"] is (expected == SUFFICIENT)
    assert report_verdict(sc) == expected


def test_a_large_step_is_limited_by_its_transient_everywhere():
    sc = load_scenario("authority", ['reference.kind="step"', "reference.step_value=100.0"])
    one = authority(sc)
    tr = feasibility(sc).transient
    # the move's least time: 100/w_max + w_max/a_max, with a_max = (K u_max/R + |a_d|)/J
    a_max = (0.5 * 24.0 / 1.0 + 0.5) / 0.01
    assert tr.a_max == pytest.approx(a_max)
    assert one.transient_share == pytest.approx((100.0 / tr.w_max + tr.w_max / a_max) / 10.0, rel=1e-12)
    assert one.verdict == LIMITED and not one.sufficient and not one.insufficient
    assert cmp.authority_summary(sc)["sufficient"] is False
    assert report_verdict(sc) == LIMITED


def test_a_speed_reference_is_judged_by_its_speed():
    sc = load_scenario("ctms-speed")
    assert authority(sc).verdict == SUFFICIENT == report_verdict(sc)
    summary = cmp.authority_summary(sc)
    assert summary["sufficient"] is True
    r = sc.reference  # the peak speed asked is the reference itself (a step of step_value rad/s)
    assert summary["reference_peak_speed"] == pytest.approx(abs(r.step_value))


@pytest.mark.parametrize("name,expected", [("paper", INSUFFICIENT), ("authority", SUFFICIENT),
                                           ("ctms-speed", SUFFICIENT), ("servo-uncertain", SUFFICIENT)])
def test_the_bundled_scenarios_get_one_verdict_from_every_call_site(name, expected):
    sc = load_scenario(name)
    assert authority(sc).verdict == expected == report_verdict(sc)
    assert cmp.authority_summary(sc)["sufficient"] is (expected == SUFFICIENT)


def test_the_paper_table_says_limited_not_untrackable_for_a_limited_plant():
    sc = load_scenario("paper", ["plant.K=0.5", 'reference.kind="step"', "reference.step_value=30.0",
                                 "simulation.T=2.0"])
    assert authority(sc).verdict == LIMITED
    payload = cmp.run_comparison(sc, ["pid"], "pid", 1, jobs=1, with_bound=False)
    table = payload.to_json()["paper"]
    assert table["authority"]["sufficient"] is False
    assert any(n.startswith("Actuator authority is limited") for n in table["notes"])
    assert not any("no controller can track" in n for n in table["notes"])


def test_the_verdict_of_a_saved_feasibility():
    def saved(obj):  # the verdict of a feasibility section as read back from a saved analysis.json
        return verdict_from_feasibility(Feasibility.from_json(obj))

    assert verdict_from_feasibility(None) is None
    assert saved({}) is None
    assert saved({"peak_voltage": math.nan, "u_max": 24.0}) is None
    assert saved({"peak_voltage": None, "u_max": 24.0}) is None  # a non-finite peak as the JSON writes it
    # an older analysis without "feasible" and "transient": judged by peak <= u_max
    assert saved({"peak_voltage": 24.0, "u_max": 24.0}) == AuthorityVerdict(SUFFICIENT, 24.0, 24.0, None)
    assert saved({"peak_voltage": 24.5, "u_max": 24.0}).verdict == INSUFFICIENT
    assert saved({"peak_voltage": 1.0}).verdict == INSUFFICIENT  # u_max unknown: not shown to fit
    limited = {"peak_voltage": 1.0, "u_max": 24.0, "feasible": True, "transient": {"share": 0.2, "limited": True}}
    assert saved(limited) == AuthorityVerdict(LIMITED, 1.0, 24.0, 0.2)
    # the flatness verdict comes first: an infeasible reference is insufficient whatever its transients
    assert saved({**limited, "feasible": False}).verdict == INSUFFICIENT
    with pytest.raises(AttributeError):
        authority(load_scenario("paper")).verdict = SUFFICIENT  # frozen
