"""The paper: its reported figures, its qualitative claims, the tolerances, and whether a scenario is it.

Kien, "Adaptive Model Predictive–Sliding Mode Control for Nonlinear DC Motor
Systems", Int J Future Eng Innov 2025, 2(6):37-43 (see the project's
paper-notes). Everything the tool compares against the paper lives here, and
:func:`verdict` is the one place that decides whether a scenario is the
paper's setup: the paper's marks (±15 V, |e| < 0.5 rad, k ≈ 35, its metric
values) are drawn and judged only where it says ``comparable``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from pydantic import Field

from mpcsmc_cli.labels import fmt
from mpcsmc_cli.metrics import BOUND_METRICS, OPEN_LOOP
from mpcsmc_cli.record import Record
from mpcsmc_cli.results import Authority, MetricStats, OpenLoopFigure, PaperEntry, PaperTable, json_safe
from mpcsmc_cli.stats import paired_relative_ci95, relative_change

PAPER_SOURCE = (
    "Kien 2025, Int J Future Eng Innov 2(6):37-43, results section: hybrid ISE 806.68, IAE 82.61, "
    "ITAE 390.40; PID ISE ~1450, IAE ~125, ITAE ~680; '44.4%, 33.9%, 42.6% reduction'"
)
PAPER_VALUES = {
    "hybrid": {"ISE": 806.68, "IAE": 82.61, "ITAE": 390.40},
    "pid": {"ISE": 1450.0, "IAE": 125.0, "ITAE": 680.0},
}
"""The paper's reported metrics (the PID ones are given as "approximately")."""
PAPER_REDUCTIONS = {"ISE": 44.4, "IAE": 33.9, "ITAE": 42.6}
"""The paper's reduction of the hybrid against PID, percent."""

VALUE_TOLERANCE = 0.10
"""A reported metric is reproduced when |ours − paper| ≤ 10 % of the paper's value."""
REDUCTION_TOLERANCE_PP = 5.0
"""A reported reduction is reproduced when it is within ±5 percentage points."""
CONSISTENCY_TOLERANCE_PP = 0.1
"""The paper's reductions agree with its own values when within rounding (±0.1 pp)."""

# --- the paper's qualitative claims (its figures), and how they are judged
U_TYPICAL = 15.0
"""|u| stays "mostly within ±15 V" [V] (the paper's control-effort figure)."""
U_TYPICAL_SHARE = 0.8
"""Share of the samples within ±U_TYPICAL that counts as "mostly"."""
U_SPIKE = 20.0
"""Spikes of |u| reach ±20 V [V]."""
STEADY_STATE_ERROR = 0.5
"""The maximum "steady-state" error is below 0.5 rad [rad]."""
STEADY_STATE_AFTER = 1.0
"""The transient the steady-state claim leaves out: t < 1 s [s]."""
K_START, K_PEAK, K_PEAK_RANGE = 15.0, 35.0, (30.0, 40.0)
"""The adaptive gain rises from 15 to ≈ 35 (judged within 30..40) and falls again."""
ERROR_SPIKE = {"hybrid": 0.7, "pid": 1.2}
"""Error spikes under the disturbance [rad]: hybrid below 0.7, PID up to 1.2."""
SOLVE_TIME_S = 0.010
"""The MPC solves "in under 10 ms" [s]."""
PHASE_PORTRAIT_RMS = 0.5
"""The phase portrait "converges to a stable limit cycle around the reference orbit": judged met when the RMS
distance to the orbit in θ over the second half of the run is below this [rad]."""


@dataclass(frozen=True)
class PaperVerdict:
    """Whether results can be held against the paper's figures.

    Attributes
    ----------
    comparable : bool
        The scenario equals the bundled ``paper`` scenario in every key.
    differences : list of str
        ``section.key = value`` where it differs (empty when comparable).
    reason : str
        Empty when comparable, else one sentence saying why not.
    """

    comparable: bool
    differences: list[str] = field(default_factory=list)
    reason: str = ""


@dataclass(frozen=True)
class Difference:
    """One key where a scenario differs from the bundled ``paper`` scenario (``paper_value`` None: unset there)."""

    section: str
    key: str
    value: Any
    paper_value: Any


def scenario_differences(scenario) -> list[Difference]:
    """Every key where ``scenario`` differs from the bundled ``paper`` scenario, in section order.

    The one diff against the paper: a section's keys as the paper has them, then
    the keys set only in ``scenario`` (``[model]``, ``[uncertainty]``).
    """
    from mpcsmc_cli.scenario import SECTIONS, load_scenario, scenario_to_dict

    ours, paper = scenario_to_dict(scenario), scenario_to_dict(load_scenario("paper"))
    out = []
    for sec in SECTIONS:
        theirs, mine = paper.get(sec, {}), ours.get(sec, {})
        for key in [*theirs, *(k for k in mine if k not in theirs)]:
            if mine.get(key) != theirs.get(key):
                out.append(Difference(sec, key, mine.get(key), theirs.get(key)))
    return out


def differences_from_paper(scenario) -> list[str]:
    """The ``section.key = value`` entries where ``scenario`` differs from the bundled ``paper`` scenario."""
    return [f"{d.section}.{d.key} = {d.value!r}" for d in scenario_differences(scenario)]


def verdict(scenario: Any) -> PaperVerdict:
    """Is this the paper's setup? The one decision behind every paper mark and "reproduced" verdict.

    Parameters
    ----------
    scenario : Scenario or None
        None (a saved result whose scenario cannot be read) is not comparable.
    """
    if scenario is None:
        return PaperVerdict(False, [], "the scenario of these results could not be read, so the paper's "
                                       "figures are not held against them")
    diffs = differences_from_paper(scenario)
    if not diffs:
        return PaperVerdict(True)
    return PaperVerdict(False, diffs, "this scenario is not the paper's setup (differs in " + ", ".join(diffs)
                        + "), so the paper's figures do not apply to it")


def names_the_paper(scenario: Any) -> bool:
    """Whether results are presented against the paper at all: the scenario is called ``paper``.

    The paper's table is attached to those results (then :func:`verdict` says
    whether its figures are comparable, e.g. not after ``--set simulation.T=2``);
    any other scenario gets no paper table.
    """
    return scenario is not None and getattr(scenario, "name", None) == "paper"


class PaperMarks(Record):
    """The paper's figures drawn on the report's plots (:func:`paper_marks`)."""

    values: dict[str, dict[str, float]] = Field(description="controller -> metric -> the paper's value")
    u_typical: float = Field(description='|u| stays "mostly within" this [V]')
    steady_state_error: float = Field(description="the claimed steady-state error bound [rad]")
    k_peak: float = Field(description="the adaptive gain's peak")


class Claim(Record):
    """One of the paper's qualitative claims judged on saved runs (:func:`judge_claims`)."""

    claim: str = Field(description="what is claimed about")
    paper: str = Field(description="what the paper says")
    ours: str = Field(description="what the runs give")
    status: str = Field(description='pass, warn, fail, info, or "not comparable" off the paper\'s setup')


def paper_marks(scenario: Any) -> PaperMarks | None:
    """The paper's values to draw on the figures (None: not the paper's setup, draw none)."""
    if not verdict(scenario).comparable:
        return None
    return PaperMarks(values=PAPER_VALUES, u_typical=U_TYPICAL, steady_state_error=STEADY_STATE_ERROR,
                      k_peak=K_PEAK)


def paper_table(scenario: Any, stats: Mapping[str, Mapping[str, MetricStats]], readings: Mapping[str, str],
                auth: Mapping[str, Any], one: Any = None) -> PaperTable:
    """The paper's reported figures beside the reproduced ones.

    Entries (``kind`` "value"): hybrid and PID ISE, IAE, ITAE; the reproduced
    value is the mean over seeds, ``reproduced`` is true when it is within
    :data:`VALUE_TOLERANCE` (10 %) of the paper's figure. Entries (``kind``
    "reduction"): the hybrid's reduction against PID, 100 (1 − hybrid/PID) of
    the means, with the paired interval; reproduced within
    :data:`REDUCTION_TOLERANCE_PP` (5 percentage points). Each reduction also
    carries ``implied_by_paper``, 100 (1 − hybrid/PID) of the paper's own
    values, and ``paper_consistent`` (within 0.1 pp, rounding). ``reason``
    names why a figure does not reproduce where that can be named: actuator
    authority (an unpowered motor scores about as well as the paper's hybrid),
    and the readings of the paper the run used. When the scenario differs from
    the bundled ``paper`` one (``--set``), ``comparable`` is false, the
    differences are listed and ``reproduced`` is None throughout.

    Parameters
    ----------
    scenario : Scenario
    stats : mapping
        ``{controller: {metric: MetricStats}}``, the comparison's rows.
    readings : mapping
        The readings of the paper the runs used (:func:`mpcsmc_cli.scenario.readings`).
    auth : mapping
        The actuator authority of the scenario (``comparison.authority_summary``).
    one : AuthorityVerdict, optional
        The one actuator-authority verdict (:func:`mpcsmc_cli.analysis.feasibility.authority`),
        computed here when not given; ``auth`` only supplies the facts its note names.
    """
    if one is None:
        from mpcsmc_cli.analysis.feasibility import authority

        one = authority(scenario)
    judged = verdict(scenario)
    differs, not_comparable = judged.differences, judged.reason
    rd = readings
    hybrid_paper = PAPER_VALUES["hybrid"]
    auth = Authority(**json_safe(dict(auth)))  # (plain JSON numbers, as the file holds them)

    open_loop = None
    if OPEN_LOOP in stats:
        open_loop = {}
        for name in BOUND_METRICS:
            m = stats[OPEN_LOOP][name].mean
            paper_h = hybrid_paper[name]
            open_loop[name] = OpenLoopFigure(
                mean=json_safe(m), vs_paper_hybrid_percent=None if m is None else json_safe(100.0 * (m - paper_h) / paper_h))

    authority_note = None
    authority_reason = None
    if one.insufficient:
        why = []  # the facts behind the flatness verdict that hold on this plant
        if auth.stall_torque < auth.friction_plus_disturbance:
            why.append(f"the stall torque K u_max/R = {auth.stall_torque:.3g} N m is below friction plus "
                       f"disturbance amplitude {auth.friction_plus_disturbance:.3g} N m")
        if auth.max_speed < auth.reference_peak_speed:
            why.append(f"the motor reaches at most {auth.max_speed:.3g} rad/s, while the reference needs "
                       f"{auth.reference_peak_speed:.3g} rad/s")
        if not why:
            why.append(f"following r(t) needs up to {one.peak_voltage:.3g} V (flatness)")
        authority_note = (
            f"Actuator authority (paper-notes item 8): at u_max = {scenario.actuator.u_max:g} V "
            + " and ".join(why)
            + ": no controller can track r(t), so the metrics measure how the controllers fail, not how they track."
        )
        authority_reason = "actuator authority (paper-notes item 8): no controller can track r(t) on this plant"
        ol_means = None if open_loop is None else {name: f.mean for name, f in open_loop.items()}
        if ol_means is not None and ol_means[BOUND_METRICS[0]] is not None:
            authority_note += (
                " The unpowered motor (u = 0) scores "
                + ", ".join(f"{name} {ol_means[name]:.4g}" for name in BOUND_METRICS) + " against the paper's "
                "hybrid " + ", ".join(f"{hybrid_paper[m]:.2f}" for m in BOUND_METRICS) + "."
            )
            first = BOUND_METRICS[0]
            authority_reason += (f"; open-loop (u = 0) scores {first} {ol_means[first]:.4g} vs the paper's "
                                 f"hybrid {hybrid_paper[first]:.2f}")
    elif not one.sufficient:
        authority_note = (
            f"Actuator authority is limited: following r(t) from a state on it needs up to {one.peak_voltage:.3g} V "
            f"(u_max = {scenario.actuator.u_max:g} V), but the start-up transient and the reference's steps take at "
            f"least {100 * (one.transient_share or 0.0):.1f} % of the run at the limit, so the metrics partly "
            "measure saturation."
        )
        authority_reason = "actuator authority is limited by the start-up and step transients (the runs saturate)"
    hybrid_reading = (
        "the paper leaves the sliding surface, MPC cost and linearisation open (paper-notes items 1, 3, 4); "
        f"this run: smc.surface = {rd['smc.surface']}, mpc.tracking = {rd['mpc.tracking']}, "
        f"mpc.linearization = {rd['mpc.linearization']}"
    )
    pid_reading = (
        "the paper does not give the PID discretisation (paper-notes item 7); this run: "
        f"pid.anti_windup = {rd['pid.anti_windup']}, pid.derivative_filter = {rd['pid.derivative_filter']}"
    )

    def value_entry(controller: str, name: str) -> PaperEntry:
        paper = PAPER_VALUES[controller][name]
        head = dict(quantity=f"{controller} {name}", kind="value", controller=controller, metric=name, paper=paper,
                    paper_approximate=controller == "pid")
        if controller not in stats or stats[controller][name].mean is None:
            return PaperEntry(**head, ours=None, ci95=None, reproduced=None,
                              reason=f"{controller} was not compared (or diverged)")
        m = stats[controller][name]
        known = dict(ours=m.mean, ci95=m.ci95, deviation_percent=100.0 * (m.mean - paper) / paper)
        if not_comparable:
            return PaperEntry(**head, **known, reproduced=None, reason=not_comparable)
        reproduced = bool(abs(m.mean - paper) <= VALUE_TOLERANCE * abs(paper))
        reason = ""
        if not reproduced:
            reasons = [r for r in (authority_reason, hybrid_reading if controller == "hybrid" else pid_reading) if r]
            reason = "; ".join(reasons)
        return PaperEntry(**head, **known, reproduced=reproduced, reason=reason)

    entries = [value_entry(c, name) for c in ("hybrid", "pid") for name in BOUND_METRICS]

    consistency = []
    for name in BOUND_METRICS:
        implied = 100.0 * (1.0 - PAPER_VALUES["hybrid"][name] / PAPER_VALUES["pid"][name])
        consistent = abs(implied - PAPER_REDUCTIONS[name]) <= CONSISTENCY_TOLERANCE_PP
        consistency.append(
            f"{name}: 1 - {PAPER_VALUES['hybrid'][name]:g}/{PAPER_VALUES['pid'][name]:g} = {implied:.2f} % "
            f"vs reported {PAPER_REDUCTIONS[name]:g} % ({'consistent' if consistent else 'INCONSISTENT'})"
        )
        head = dict(quantity=f"{name} reduction hybrid vs PID [%]", kind="reduction", controller="hybrid",
                    metric=name, paper=PAPER_REDUCTIONS[name], implied_by_paper=implied, paper_consistent=consistent)
        if "hybrid" in stats and "pid" in stats and stats["pid"][name].mean not in (None, 0.0) \
                and stats["hybrid"][name].mean is not None:
            h, p = stats["hybrid"][name], stats["pid"][name]
            ours = -relative_change(h.mean, p.mean)
            ci = paired_relative_ci95(h.values, p.values)
            reproduced = None if not_comparable else bool(abs(ours - PAPER_REDUCTIONS[name]) <= REDUCTION_TOLERANCE_PP)
            if not_comparable:
                reason = not_comparable
            elif not reproduced:
                reason = (f"follows from the reproduced values, hybrid {h.mean:.4g} vs PID {p.mean:.4g}"
                          + (f"; {authority_reason}" if authority_reason else ""))
            else:
                reason = ""
            entries.append(PaperEntry(**head, ours=ours, ci95=None if ci is None else (-float(ci[1]), -float(ci[0])),
                                      deviation_pp=ours - PAPER_REDUCTIONS[name], reproduced=reproduced,
                                      reason=reason))
        else:
            entries.append(PaperEntry(**head, ours=None, ci95=None, reproduced=None,
                                      reason="needs both hybrid and pid in the comparison"))

    all_consistent = all("INCONSISTENT" not in c for c in consistency)
    notes = [
        "The paper's reductions " + ("agree" if all_consistent else "do NOT all agree")
        + " with its own values within rounding: " + "; ".join(consistency)
        + ". The PID values are given only as 'approximately', so this consistency says little about them.",
    ]
    if not_comparable:
        notes.insert(0, not_comparable[0].upper() + not_comparable[1:] + ": no figure is marked reproduced or not.")
    if authority_note:
        notes.append(authority_note)
    return PaperTable(
        source=PAPER_SOURCE,
        tolerance=(
            f"a value is reproduced within {VALUE_TOLERANCE * 100:g} % of the paper's figure (the mean over seeds); "
            f"a reduction within {REDUCTION_TOLERANCE_PP:g} percentage points"
        ),
        value_tolerance_rel=VALUE_TOLERANCE,
        reduction_tolerance_pp=REDUCTION_TOLERANCE_PP,
        entries=tuple(entries),
        reproduced_count=sum(1 for e in entries if e.reproduced),
        checked_count=sum(1 for e in entries if e.reproduced is not None),
        comparable=not differs,
        differences=tuple(differs),
        paper_consistent=all_consistent,
        consistency=tuple(consistency),
        open_loop=open_loop,
        authority=auth,
        notes=tuple(notes),
    )


def paper_table_of(comparison: Any, scenario: Any) -> Any:
    """The paper's table of a comparison: its own, else the one :func:`paper_table` gives for ``scenario``.

    A comparison carries the table only when its scenario is called ``paper``
    (:func:`names_the_paper`; ``comparison.json`` keeps that shape); for any other
    scenario the same rules judge it here, and :func:`verdict` marks every figure
    "not comparable" where the scenario is not the paper's setup.

    Parameters
    ----------
    comparison : mpcsmc_cli.results.Comparison
    scenario : Scenario or None
        The runs' scenario; None (unreadable) gives None.

    Returns
    -------
    mpcsmc_cli.results.PaperTable or None
    """
    if comparison.paper is not None and comparison.paper.entries:
        return comparison.paper
    if scenario is None:
        return None
    from mpcsmc_cli.analysis.feasibility import authority, authority_summary

    stats = {row.controller: row.metrics for row in comparison.rows}
    one = authority(scenario)
    return paper_table(scenario, stats, comparison.readings, authority_summary(scenario, one), one)


def judge_claims(runs: Mapping[str, Any], comparison: Any, scenario: Any, readings: Mapping[str, str],
                 reference: tuple | None, T: float) -> list[Claim]:
    """The paper's qualitative claims (its figures) judged on saved runs: a :class:`Claim` each.

    Judged (pass / warn / fail) against the thresholds above only on the paper's
    setup (:func:`verdict`); on any other scenario each is shown with what the
    runs give and the status "not comparable". The MPC solve time is measured
    wall-clock time, so it is shown ("info") and never judged.

    Parameters
    ----------
    runs : mapping controller -> list of SimResult
    comparison : mpcsmc_cli.results.Comparison
        The means over seeds.
    scenario : Scenario or None
    readings : mapping
        The runs' readings (``reference.quantity``).
    reference : (t, r, ṙ) arrays, or None
        The reference of the runs (the phase-portrait claim).
    T : float
        The duration of the runs [s].

    The numbers of the text are written by :func:`mpcsmc_cli.labels.fmt`, as the report writes them.
    """
    out = []
    comparable = verdict(scenario).comparable
    controllers = list(runs)

    def _finite(x: Any) -> bool:
        return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)

    def mean(ctrl: str, metric: str) -> float:
        return comparison.mean(ctrl, metric)

    def all_traj(ctrl: str, col: str) -> list:
        return [np.asarray(r.trajectory[col], dtype=float) for r in runs.get(ctrl, []) if r.status == "ok"]

    def add(claim, paper, ours, status):
        out.append(Claim(claim=claim, paper=paper, ours=ours, status=status if comparable else "not comparable"))

    if readings.get("reference.quantity") == "speed":
        add("The paper's claims", "about position tracking (errors in rad)",
            "not comparable: these runs regulate the speed (reference.quantity = speed)", "not-comparable")
        return out
    if "hybrid" in runs and not any(r.status == "ok" for r in runs["hybrid"]):
        add("Every claim about the hybrid", "a stable closed loop", "every hybrid run diverged; nothing to compare",
            "fail")
    elif "hybrid" in runs:
        kp, kf = mean("hybrid", "k_peak"), mean("hybrid", "k_final")
        if _finite(kp):
            falls = _finite(kf) and kf < kp - 1e-6
            add("Adaptive gain k(t)", f"rises from {K_START:g} to ≈ {K_PEAK:g} at peak disturbance, then falls again",
                f"peak {fmt(kp)}, final {fmt(kf)} (mean over seeds); " + ("falls" if falls else "never falls"),
                "pass" if (K_PEAK_RANGE[0] <= kp <= K_PEAK_RANGE[1] and falls) else "fail")
        us = all_traj("hybrid", "u")
        if us:
            u = np.concatenate(us)
            frac15 = float(np.mean(np.abs(u) <= U_TYPICAL))
            peak = float(np.max(np.abs(u)))
            add("Control effort", f"typically within ±{U_TYPICAL:g} V, spikes to ±{U_SPIKE:g} V, within ±24 V throughout",
                f"|u| ≤ {U_TYPICAL:g} V {100 * frac15:.0f} % of the time; peak |u| {fmt(peak)} V",
                "pass" if frac15 >= U_TYPICAL_SHARE and peak <= U_SPIKE + 0.5 else ("warn" if frac15 >= 0.5 else "fail"))
        ts = all_traj("hybrid", "t")
        es = all_traj("hybrid", "e")
        if es:
            after = [np.abs(e[t >= STEADY_STATE_AFTER]) for t, e in zip(ts, es)]
            ss = max((float(a.max()) for a in after if len(a)), default=math.nan)
            add("Steady-state error", f"maximum steady-state error below {STEADY_STATE_ERROR:g} rad "
                f"(after the t < {STEADY_STATE_AFTER:g} s transient)",
                f"max |e| for t ≥ {STEADY_STATE_AFTER:g} s: {fmt(ss)} rad (worst seed)",
                "pass" if _finite(ss) and ss < STEADY_STATE_ERROR else "fail")
            pe = mean("hybrid", "peak_abs_e")
            pp = mean("pid", "peak_abs_e") if "pid" in runs else math.nan
            add("Error spikes under disturbance", f"hybrid below {ERROR_SPIKE['hybrid']:g} rad, "
                f"PID up to {ERROR_SPIKE['pid']:g} rad",
                f"peak |e|: hybrid {fmt(pe)} rad, PID {fmt(pp)} rad (means over seeds)",
                "pass" if _finite(pe) and pe < ERROR_SPIKE["hybrid"] else "fail")
        vd = all_traj("hybrid", "V_dot")
        if vd and np.isfinite(np.concatenate(vd)).any():
            v = np.concatenate(vd)
            frac = float(np.mean(np.nan_to_num(v, nan=-1.0) > 0))
            add("Lyapunov stability", "V is non-increasing (dV/dt ≤ 0), so s and k − k* stay bounded",
                f"dV/dt > 0 at {100 * frac:.1f} % of the samples", "pass" if frac == 0 else "fail")
        from mpcsmc_cli.run_report import RunTiming

        timings = [RunTiming.of(r.timing) for r in runs["hybrid"] if r.status == "ok"]
        solve = [t.mpc_solve_us for t in timings if t.mpc_solve_us]
        if solve:
            worst = max(s.max for s in solve)
            p99 = max(s.max if s.p99 is None else s.p99 for s in solve)
            med = float(np.median([s.median for s in solve]))
            steady = [s.steady_max for s in solve if s.steady_max is not None]
            first = [s.first for s in solve if s.first is not None]
            cold = (f"; first (cold) solve up to {fmt(max(first))} µs, after it up to {fmt(max(steady))} µs"
                    if steady and first else "")
            # measured wall-clock times on this machine, not the paper's PLC: shown, never judged (a verdict
            # that changes with the machine's load is no verdict): status "info" (on the paper's setup)
            add("MPC solve time", f"below {1e3 * SOLVE_TIME_S:g} ms (the sample time) on an industrial PLC",
                f"median {fmt(med)} µs, p99 {fmt(p99)} µs, worst {fmt(worst)} µs (worst seed){cold} "
                "on the machine that ran these results (wall-clock times vary with the machine "
                "and its load: informational, not judged)", "info")
    ctrl = "hybrid" if "hybrid" in runs else controllers[0]
    if runs and reference is not None and runs[ctrl][0].status == "ok":
        t, r, _ = reference
        tr = runs[ctrl][0].trajectory
        half = tr["t"] >= 0.5 * T
        if half.any():
            n = min(len(tr["t"]), len(r))
            e_th = (r[:n] - tr["theta"][:n])[half[:n]]
            e_om = (_[:n] - tr["omega"][:n])[half[:n]]
            add("Phase portrait", "converges to a stable limit cycle around the reference orbit",
                f"{ctrl}, second half of the run: RMS distance to the orbit {fmt(float(np.sqrt(np.mean(e_th ** 2))))} rad "
                f"in θ and {fmt(float(np.sqrt(np.mean(e_om ** 2))))} rad/s in ω",
                "pass" if float(np.sqrt(np.mean(e_th ** 2))) < PHASE_PORTRAIT_RMS else "fail")
    return out
