"""Every controller in every command, one rule for when a spec applies (issue 24, class 4)."""

from __future__ import annotations

import math

import pytest

from mpcsmc_cli.controllers import ALL_CONTROLLER_NAMES
from mpcsmc_cli.scenario import load_scenario


@pytest.fixture(scope="module")
def robust_every_controller():
    from mpcsmc_cli.robust import run_robust

    sc = load_scenario("servo-uncertain", ["simulation.T=0.3"])
    return run_robust(sc, samples=2, controllers=ALL_CONTROLLER_NAMES, worst_evals=0).to_json()


def test_robust_takes_every_controller_the_package_has(robust_every_controller):
    from mpcsmc_cli.robust import check_controllers

    assert check_controllers(list(ALL_CONTROLLER_NAMES)) == list(ALL_CONTROLLER_NAMES)
    rows = robust_every_controller["rows"]
    assert [r["controller"] for r in rows] == list(ALL_CONTROLLER_NAMES)
    for r in rows:
        assert len(r["metrics"]["ISE"]["values"]) == 2, r["controller"]


def test_the_reports_robustness_section_renders_every_controller(robust_every_controller, tmp_path):
    # report servo-uncertain --controllers nmpc failed here, after every run (the study knew five controllers)
    from mpcsmc_cli.report.robustness import ROBUST_FILE, robust_section
    from mpcsmc_cli.results import dumps_json

    (tmp_path / ROBUST_FILE).write_text(dumps_json(robust_every_controller), encoding="utf-8")
    section = robust_section(tmp_path)
    assert [r["controller"] for r in section["rows"]] == list(ALL_CONTROLLER_NAMES)


# a reference that is not a step, an open-loop voltage step, and a step spec with ISE: the step spec applies
# to open-loop alone (its run has a step block), ISE to all
MIXED = ["simulation.T=0.3", "open_loop.u=1.0", "open_loop.step_time=0.05", "specs.overshoot=5.0", "specs.ISE=1e9"]


@pytest.mark.parametrize("name,overrides", [
    ("paper", ["simulation.T=0.2"]),
    ("ctms-speed", ["simulation.T=0.05"]),
    ("paper", MIXED),
    ("paper", ["simulation.T=0.2", "reference.kind=step"]),
])
def test_one_rule_for_a_step_spec(name, overrides):
    """spec_applies_to (the scenario's rule) == the run's step block (evaluate_specs' rule) == robust's rule."""
    from mpcsmc_cli.robust import MetricSpec, spec_applies
    from mpcsmc_cli.simulation import simulate
    from mpcsmc_cli.specs import evaluate_specs, spec_applies_to

    sc = load_scenario(name, overrides)
    for c in ALL_CONTROLLER_NAMES:
        result = simulate(sc, c)
        has_block = isinstance(result.metrics.get("step"), dict)
        assert spec_applies_to("step", sc, c) == has_block, (name, c)
        assert spec_applies(MetricSpec("step.overshoot", "<", 5.0), sc, c) == has_block, (name, c)
        assert spec_applies_to(None, sc, c)
        for row in evaluate_specs(sc.specs, result.metrics, result.status):
            if row["spec"] in ("settling_time", "overshoot", "steady_state_error") and result.status == "ok":
                assert (row["passed"] is None) == (not has_block), (name, c, row)


def test_robust_applies_a_scenarios_step_spec_where_compare_does():
    """The scenario's [specs] as compare applies them: the step spec on open-loop's voltage step (a run
    that has a step block) though the reference is not a step; n/a for the closed loops. robust dropped it."""
    from mpcsmc_cli.robust import run_robust, scenario_specs
    from mpcsmc_cli.simulation import simulate
    from mpcsmc_cli.specs import evaluate_specs

    sc = load_scenario("servo-uncertain", MIXED)
    assert [s.text() for s in scenario_specs(sc)] == ["step.overshoot<5", "ISE<1e+09"]
    payload = run_robust(sc, samples=2, controllers=["pid", "open-loop"], worst_evals=0).to_json()
    assert payload["specs"] == ["step.overshoot<5", "ISE<1e+09"] and payload["objective"] == "step.overshoot"
    rows = {r["controller"]: r for r in payload["rows"]}
    for c in ("pid", "open-loop"):
        # compare's verdict on the nominal plant, per spec (None: n/a); robust's applied specs must be the same
        nominal = {r["spec"]: r["passed"] for r in evaluate_specs(sc.specs, simulate(sc, c).metrics)}
        applies = nominal["overshoot"] is not None
        assert applies == (c == "open-loop")
        assert rows[c]["spec_probability"] is not None  # ISE applies to both
        # open-loop's probability includes the overshoot check: recompute it from the samples' own metrics
        values = rows[c]["metrics"]
        ise = values["ISE"]["values"]
        if applies:
            over = values["step.overshoot"]["values"]
            expect = sum(1 for o, i in zip(over, ise) if o is not None and o < 5 and i is not None and i < 1e9) / 2
        else:
            expect = sum(1 for i in ise if i is not None and i < 1e9) / 2
        assert math.isclose(rows[c]["spec_probability"], expect), (c, rows[c]["spec_probability"], expect)
