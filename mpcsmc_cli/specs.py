"""Design specifications: THE spec type (:class:`MetricSpec`) and the one rule for when a spec applies.

A spec is a requirement ``metric op bound`` on one run's metric (:class:`MetricSpec`;
a step figure named ``step.<name>``). ``robust --spec ISE<=1.2`` parses one
(:func:`parse_spec`); the scenario's ``[specs]`` give strict upper bounds
(:func:`specs_of`). Each set key of :class:`~mpcsmc_cli.scenario.SpecsParams` is one requirement
"value < limit" on one metric:

======================  ==============================================  ==========
spec                    metric                                          unit
======================  ==============================================  ==========
``settling_time``       ``step.settling_time`` (2 %, from the step)     s
``overshoot``           ``step.overshoot``                              %
``steady_state_error``  ``step.steady_state_error``                     rad, rad/s
``ISE``                 ``ISE``                                         rad² s, (rad/s)² s
``peak_u``              ``peak_abs_u``                                  V
======================  ==============================================  ==========

A requirement fails when the value is not below the limit, and also when it
cannot be measured (a diverged run, a step that never settles): a number that
is not there is not a pass. A step figure on a run that is not a step
experiment (no ``step`` block, e.g. the unpowered ``open-loop``) does not
apply: ``passed`` is None ("n/a"). ``analyze`` evaluates the specs on a nominal run (the scenario's own T
and seed) of every closed-loop controller; ``compare`` on every seed of
every controller, a controller passing a spec when every seed passes it.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any, Callable, Mapping

from mpcsmc_cli.errors import InputError
from mpcsmc_cli.metrics import METRIC_NAMES, STEP_METRIC_NAMES
from mpcsmc_cli.scenario import SpecsParams
from mpcsmc_cli.scenario import _suggest as suggest

SPEC_METRICS = {
    "settling_time": ("step", "settling_time"),
    "overshoot": ("step", "overshoot"),
    "steady_state_error": ("step", "steady_state_error"),
    "ISE": (None, "ISE"),
    "peak_u": (None, "peak_abs_u"),
}
"""Spec key -> (block, metric name) it bounds from above."""

_OPS: dict[str, Callable[[float, float], bool]] = {
    "<=": lambda a, b: a <= b, "<": lambda a, b: a < b, ">=": lambda a, b: a >= b, ">": lambda a, b: a > b,
}


@dataclass(frozen=True)
class MetricSpec:
    """A requirement ``metric op bound`` on one run's metric, e.g. ``ISE <= 1.2``.

    ``metric`` is a metric name or ``step.<name>`` (a figure of a step experiment's ``step``
    block); ``key`` is the ``[specs]`` key it came from (None for a ``--spec``).
    """

    metric: str
    op: str
    bound: float
    key: str | None = None

    @property
    def block(self) -> str | None:
        """``"step"`` for a step figure, else None (a top-level metric)."""
        return "step" if self.metric.startswith("step.") else None

    def met(self, value: float | None) -> bool:
        """Whether a run's value meets it (a diverged run, ``None``, never does)."""
        return value is not None and math.isfinite(value) and _OPS[self.op](value, self.bound)

    def text(self) -> str:
        return f"{self.metric}{self.op}{self.bound:g}"


def spec_metric_names() -> tuple[str, ...]:
    """Every metric a spec can name: the run's metrics and the step figures as ``step.<name>``."""
    return METRIC_NAMES + tuple(f"step.{n}" for n in STEP_METRIC_NAMES)


def parse_spec(text: str) -> MetricSpec:
    """``ISE<=1.2`` into a :class:`MetricSpec` (InputError naming ``--spec`` otherwise)."""
    m = re.fullmatch(r"\s*([A-Za-z_][A-Za-z0-9_.]*)\s*(<=|>=|<|>)\s*(\S+)\s*", text or "")
    if not m:
        raise InputError("--spec", "spec", text, "expected METRIC<=VALUE (operators <=, <, >=, >), e.g. ISE<=1.2")
    name, op, raw = m.groups()
    known = spec_metric_names()
    if name not in known:
        raise InputError("--spec", "spec", text, f"unknown metric {name!r}" + suggest(name, known)
                         + " (metrics: " + ", ".join(known) + ")")
    try:
        bound = float(raw)
    except ValueError:
        raise InputError("--spec", "spec", text, f"bound {raw!r} is not a number") from None
    if not math.isfinite(bound):
        raise InputError("--spec", "spec", text, "bound must be a finite number")
    return MetricSpec(name, op, bound)


def spec_applies_to(block: str | None, scenario, controller: str) -> bool:
    """THE rule for when a spec applies to a controller's runs (every command uses it).

    A step figure (``block == "step"``: settling time, overshoot, steady-state error) applies only
    to a step experiment, :func:`mpcsmc_cli.simulation.step_instant` not None: a ``step``
    reference for a closed loop, an ``open_loop.u`` ≠ 0 voltage step for ``open-loop``. Exactly
    those runs carry a ``step`` block in their metrics (:func:`evaluate_specs` reads it there).
    Every other spec (ISE, peak_u) applies always. Where a spec does not apply it is "n/a", not a fail.
    """
    if block != "step":
        return True
    from mpcsmc_cli.simulation import step_instant

    return step_instant(scenario, controller) is not None


def spec_applies(spec: MetricSpec, scenario, controller: str) -> bool:
    """Whether the controller's runs have the spec's metric (:func:`spec_applies_to`)."""
    return spec_applies_to(spec.block, scenario, controller)


def active_specs(specs: SpecsParams) -> dict[str, float]:
    """The set specs, {key: limit}, in :data:`SPEC_METRICS` order (empty when none is set)."""
    out = {}
    for name in type(specs).model_fields:
        v = getattr(specs, name)
        if v is not None:
            out[name] = float(v)
    return {k: out[k] for k in SPEC_METRICS if k in out}


def specs_of(specs: SpecsParams) -> list[MetricSpec]:
    """The set ``[specs]`` as :class:`MetricSpec` strict upper bounds (``value < limit``), in
    :data:`SPEC_METRICS` order."""
    out = []
    for key, limit in active_specs(specs).items():
        block, metric = SPEC_METRICS[key]
        out.append(MetricSpec(f"{block}.{metric}" if block else metric, "<", limit, key=key))
    return out


def scenario_specs(scenario) -> list[MetricSpec]:
    """The scenario's ``[specs]`` (:func:`specs_of`); which controllers each applies to is :func:`spec_applies`'
    rule, per controller (a step figure applies to open-loop's voltage step on a reference that is
    not a step, and to no closed loop there)."""
    return specs_of(scenario.specs)


def metric_value(metrics: Mapping[str, Any], metric: str) -> float:
    """A run's value of ``metric`` (``step.<name>`` read in its ``step`` block), NaN when it has none."""
    block, _, name = metric.rpartition(".")
    source = metrics.get(block) if block else metrics
    if not isinstance(source, Mapping):
        return math.nan
    v = source.get(name)
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan


def spec_value(metrics: Mapping[str, Any], key: str) -> float:
    """The metric the ``[specs]`` key bounds, NaN when the run does not have it."""
    block, name = SPEC_METRICS[key]
    return metric_value(metrics, f"{block}.{name}" if block else name)


def evaluate_specs(specs: SpecsParams, metrics: Mapping[str, Any], status: str = "ok") -> list[dict[str, Any]]:
    """One row per set spec: ``spec``, ``limit``, ``value`` (None if not measurable) and
    ``passed`` (True, False, or None when a step figure does not apply: not a step experiment, the run's
    metrics have no ``step`` block; :func:`spec_applies_to` is the same rule from the scenario)."""
    rows = []
    for spec in specs_of(specs):
        if spec.block and status == "ok" and not isinstance(metrics.get(spec.block), Mapping):
            rows.append({"spec": spec.key, "limit": spec.bound, "value": None, "passed": None})
            continue
        v = metric_value(metrics, spec.metric) if status == "ok" else math.nan
        ok = math.isfinite(v)
        rows.append({"spec": spec.key, "limit": spec.bound, "value": v if ok else None, "passed": spec.met(v)})
    return rows


def verdict(passed: list[bool | None]) -> bool | None:
    """False if any applicable spec failed, True if all applicable passed, None if none applied."""
    applied = [p for p in passed if p is not None]
    return None if not applied else all(applied)


def format_spec_rows(rows: list[dict[str, Any]]) -> str:
    """``settling_time 0.256 < 2 ✓; overshoot 1.02 < 5 ✓`` (✗ failed, — no value, n/a: not a step experiment)."""
    parts = []
    for r in rows:
        if r["passed"] is None:
            parts.append(f"{r['spec']} n/a (not a step experiment)")
            continue
        v = "—" if r["value"] is None else f"{r['value']:.4g}"
        parts.append(f"{r['spec']} {v} {'<' if r['passed'] else '≮'} {r['limit']:g} {'✓' if r['passed'] else '✗'}")
    return "; ".join(parts)


__all__ = ["SPEC_METRICS", "MetricSpec", "active_specs", "evaluate_specs", "format_spec_rows", "metric_value",
           "parse_spec", "scenario_specs", "spec_applies", "spec_applies_to", "spec_metric_names", "spec_value",
           "specs_of", "verdict"]
