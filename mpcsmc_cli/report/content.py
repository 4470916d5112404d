"""What the report says, built from loaded data: summary, tables, claims, checklist.

Pure functions from :class:`~mpcsmc_cli.report.data.ReportData` to plain
dicts and lists the templates render. Nothing here simulates: numbers come
from the saved comparison, the saved runs and the saved analysis.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mpcsmc_cli import paper as P
from mpcsmc_cli.analysis.feasibility import (
    INSUFFICIENT, SATURATED_RUNS, SATURATION_SHARE_MAX, SUFFICIENT, judge_runs, verdict_from_feasibility,
)
from mpcsmc_cli.paper import REDUCTION_TOLERANCE_PP, VALUE_TOLERANCE
from mpcsmc_cli.metrics import (
    BOUND_METRICS, CHATTER_SPLIT_HZ, HEADLINE_TRACKING_METRICS, METRIC_NAMES, STEP_METRIC_NAMES, SUMMARY_METRICS,
    chattering_metrics, metric_labels, step_metric_labels,
)
from mpcsmc_cli.report.data import ReportData
from mpcsmc_cli.report.figures import reference_rate
from mpcsmc_cli.stats import best_of, ci_halfwidth
from mpcsmc_cli.labels import LOOP_LABELS, fmt
from mpcsmc_cli.tracking import unit

READING_NOTES = {
    "smc.surface": "paper-notes 1: sliding surface (the printed s with the current is positive feedback)",
    "smc.adaptation": "paper-notes 2: gain law (dk/dt = γ|s| can only grow)",
    "mpc.tracking": "paper-notes 3: what the MPC cost tracks (Q is a state weight)",
    "mpc.linearization": "paper-notes 4: prediction model linearised online or the printed constant A",
    "mpc.solver": "implementation of the same QP (not a reading of the paper)",
    "simulation.integrator": "the paper integrates with forward Euler",
    "pid.anti_windup": "paper-notes 7: PID discretisation not given",
    "pid.derivative_filter": "paper-notes 7: derivative filter time constant [s]",
}


def _labels(data: ReportData) -> dict[str, str]:
    """Metric labels with the tracked quantity's unit (rad, or rad/s in speed mode)."""
    return metric_labels(unit(data.readings.get("reference.quantity", "position")))


def step_table(data: ReportData) -> dict[str, Any] | None:
    """The step figures of each controller (mean ± 95 % half-width over seeds); None outside a step experiment."""
    step = data.comparison.step
    if not step:
        return None
    labels = step_metric_labels(unit(data.readings.get("reference.quantity", "position")))

    def cell(c: str, name: str) -> str:
        m = step[c].get(name) if c in step else None
        return "–" if m is None else fmt_mean_ci(m.mean, m.ci95)

    rows = [{"label": labels[name], "cells": [cell(c, name) for c in data.controllers]} for name in STEP_METRIC_NAMES]
    return {"controllers": data.controllers, "rows": rows}


def specs_table(data: ReportData) -> dict[str, Any] | None:
    """The [specs] verdicts per controller (worst value over seeds); None without specs."""
    specs = data.comparison.specs
    if not specs:
        return None
    rows = []
    for c, v in specs.controllers.items():
        cells = []
        for key in specs.limits:
            e = v.specs[key]
            cells.append({"value": "n/a" if e.passed is None else fmt(e.worst), "passed": e.passed})
        rows.append({"controller": c, "cells": cells, "passed": v.passed})
    return {"limits": [{"spec": k, "limit": fmt(lim)} for k, lim in specs.limits.items()], "rows": rows}


def _finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def fmt_mean_ci(mean: Any, ci: Any) -> str:
    h = ci_halfwidth(ci)
    if _finite(h) and _finite(mean):
        return f"{fmt(mean)} ± {fmt(h, 2 if abs(h) < 10 else 3)}"
    return fmt(mean)


def fmt_percent(p: Any, lo_hi: tuple[float, float] | None = None) -> str:
    if not _finite(p):
        return "–"
    s = f"{p:+.1f} %"
    if lo_hi is not None and all(_finite(v) for v in lo_hi):
        s += f" [{lo_hi[0]:+.1f}, {lo_hi[1]:+.1f}]"
    return s


def _mean(data: ReportData, ctrl: str, metric: str) -> float:
    v = data.comparison.mean(ctrl, metric)
    return float(v) if _finite(v) else math.nan


def _ci(data: ReportData, ctrl: str, metric: str):
    m = data.comparison.stats(ctrl, metric)
    return None if m is None else m.ci95


def relative_interval(data: ReportData, ctrl: str, metric: str) -> tuple[float, tuple[float, float] | None]:
    """Percent change of ``ctrl`` against the baseline and its 95 % interval (lo, hi), as the comparison gives them."""
    rel = data.comparison.relative.get(ctrl, {}).get(metric)
    ci = data.comparison.relative_ci95.get(ctrl, {}).get(metric)
    if isinstance(ci, (list, tuple)) and len(ci) == 2 and all(_finite(v) for v in ci):
        return float(rel), (float(ci[0]), float(ci[1]))
    if _finite(ci) and _finite(rel):
        return float(rel), (rel - float(ci), rel + float(ci))
    return float(rel) if _finite(rel) else math.nan, None


# ---------------------------------------------------------------------------
# Title block
# ---------------------------------------------------------------------------


def title_block(data: ReportData, created: str, command: list[str] | None,
                source_label: str | None = None) -> dict[str, Any]:
    sc = data.scenario
    prov = data.provenance or {}
    readings = [{"key": k, "value": v, "note": READING_NOTES.get(k, "")} for k, v in data.readings.items()]
    overrides = next(iter(data.runs.values()))[0].overrides
    return {
        "scenario": data.scenario_name,
        "description": sc.description if sc is not None else "",
        "kind": data.kind,
        "source": source_label or data.source,
        "controllers": data.controllers,
        "baseline": data.baseline,
        "seeds": data.seeds,
        "overrides": overrides,
        "readings": readings,
        "differences": scenario_differences(data),
        "provenance": {
            "created": prov.get("created"),
            "command": " ".join(str(a) for a in prov.get("command", [])) if prov.get("command") else None,
            "python": prov.get("python"),
            "platform": prov.get("platform"),
            "packages": prov.get("packages") or {},
        },
        "report_created": created,
        "report_command": " ".join(command) if command else None,
    }


def scenario_differences(data: ReportData) -> list[str] | None:
    """Keys where the runs' scenario differs from the bundled ``paper`` scenario (None if unknown)."""
    if data.scenario is None:
        return None
    return [f"{d.section}.{d.key} = {d.value!r} (paper: {'unset' if d.paper_value is None else repr(d.paper_value)})"
            for d in P.scenario_differences(data.scenario)]


# ---------------------------------------------------------------------------
# Summary
# ---------------------------------------------------------------------------


def winners(data: ReportData) -> list[dict[str, Any]]:
    """Per metric: the clear best controller, its margin over the baseline and the runner-up.

    A winner only where the data show one (:func:`mpcsmc_cli.stats.best_of`: its paired 95 %
    interval against every other excludes 0); otherwise the row names the controllers that tie
    with the lowest mean (within the seed-to-seed noise, or one seed) and no runner-up.
    """
    METRIC_LABELS = _labels(data)

    powered = [c for c in data.controllers if c != "open-loop"]
    tracking = set(data.comparison.tracking_metrics or ())
    rows = []
    for name in SUMMARY_METRICS:
        ranked = sorted((c for c in powered if _finite(_mean(data, c, name))), key=lambda c: _mean(data, c, name))
        if not ranked:
            continue
        # open-loop competes on the tracking metrics, as in the comparison's own ranking
        pool = ranked + (["open-loop"] if name in tracking and "open-loop" in data.controllers
                         and _finite(_mean(data, "open-loop", name)) else [])
        stats = {c: data.comparison.stats(c, name) for c in pool}
        win, tied = best_of({c: list(m.values) for c, m in stats.items() if m is not None})
        if not tied:
            continue
        ranked = tied + [c for c in sorted(pool, key=lambda c: _mean(data, c, name)) if c not in tied]
        if win is None:
            why = "one seed" if len(data.seeds) < 2 else "paired 95 % intervals include 0"
            row = _tie_row(data, name, METRIC_LABELS.get(name, name), tied, why, ranked)
            rows.append(row)
            continue
        runner = ranked[1] if len(ranked) > 1 else None
        base = data.baseline
        rel, rel_ci = relative_interval(data, win, name) if base and win != base else (math.nan, None)
        row = {
            "metric": name,
            "label": METRIC_LABELS.get(name, name),
            "winner": win,
            "winner_value": fmt_mean_ci(_mean(data, win, name), _ci(data, win, name)),
            "baseline": base,
            "baseline_value": fmt_mean_ci(_mean(data, base, name), _ci(data, base, name)) if base in data.runs else "–",
            "vs_baseline": "baseline itself" if win == base else fmt_percent(rel, rel_ci),
            "runner_up": runner or "–",
            "vs_runner_up": (fmt_percent(100.0 * (_mean(data, win, name) - _mean(data, runner, name))
                                         / _mean(data, runner, name)) if runner and _mean(data, runner, name) else "–"),
            "open_loop": fmt_mean_ci(_mean(data, "open-loop", name), _ci(data, "open-loop", name))
            if "open-loop" in data.runs else "–",
            "open_loop_better": (name in HEADLINE_TRACKING_METRICS and "open-loop" in data.runs
                                 and _mean(data, "open-loop", name) <= min(_mean(data, c, name) for c in ranked
                                                                          if c != "open-loop")),
        }
        rows.append(row)
    return rows


def _tie_row(data: ReportData, name: str, label: str, tied: list[str], why: str, ranked: list[str]) -> dict[str, Any]:
    """A winners row without a winner: who ties with the lowest mean, and why (no runner-up either)."""
    base = data.baseline
    return {
        "metric": name,
        "label": label,
        "winner": f"no clear winner: {' = '.join(tied)} ({why})",
        "winner_value": fmt_mean_ci(_mean(data, tied[0], name), _ci(data, tied[0], name)),
        "baseline": base,
        "baseline_value": fmt_mean_ci(_mean(data, base, name), _ci(data, base, name)) if base in data.runs else "–",
        "vs_baseline": "–",
        "runner_up": "–",
        "vs_runner_up": "–",
        "open_loop": fmt_mean_ci(_mean(data, "open-loop", name), _ci(data, "open-loop", name))
        if "open-loop" in data.runs else "–",
        "open_loop_better": (name in HEADLINE_TRACKING_METRICS and "open-loop" in data.runs
                             and _mean(data, "open-loop", name) <= min(_mean(data, c, name) for c in ranked
                                                                      if c != "open-loop")),
    }


def hybrid_vs_baseline(data: ReportData) -> dict[str, Any] | None:
    """The paper's question: the hybrid against the baseline, per metric, with the paired interval.

    ``verdict`` is "lower" / "higher" when the 95 % interval of the change
    excludes 0, "not distinguishable" when it contains 0, and "one seed: no
    interval" without an interval.
    """
    METRIC_LABELS = _labels(data)

    base = data.baseline
    if "hybrid" not in data.runs or not base or base == "hybrid" or base not in data.runs:
        return None
    rows = []
    for name in ("ISE", "IAE", "ITAE", "peak_abs_e", "int_u2", "TV_u"):
        rel, ci = relative_interval(data, "hybrid", name)
        if not _finite(rel):
            continue
        if ci is None:
            verdict = "one seed: no interval"
        elif ci[1] < 0:
            verdict = "lower"
        elif ci[0] > 0:
            verdict = "higher"
        else:
            verdict = "not distinguishable"
        rows.append({"label": METRIC_LABELS.get(name, name), "hybrid": fmt_mean_ci(_mean(data, "hybrid", name),
                                                                                      _ci(data, "hybrid", name)),
                     "baseline": fmt_mean_ci(_mean(data, base, name), _ci(data, base, name)),
                     "change": fmt_percent(rel, ci), "verdict": verdict})
    return {"baseline": base, "rows": rows} if rows else None


def _cell_or_status(data: ReportData, ctrl: str, metric: str) -> str:
    """mean ± half-width; for a controller whose runs did not all complete, what happened (not '–')."""
    mean = _mean(data, ctrl, metric)
    runs = data.runs.get(ctrl, [])
    bad = [r for r in runs if r.status != "ok"]
    if bad and not _finite(mean):
        return f"{bad[0].status} {len(bad)}/{len(runs)}"
    return fmt_mean_ci(mean, _ci(data, ctrl, metric))


def metric_table(data: ReportData) -> dict[str, Any]:
    """Every controller × metric as mean ± 95 % half-width, plus the change against the baseline."""
    METRIC_LABELS = _labels(data)

    present = [m for m in METRIC_NAMES if any(data.comparison.stats(c, m) is not None for c in data.controllers)]
    rows = []
    for name in present:
        cells = [_cell_or_status(data, c, name) for c in data.controllers]
        rel = [fmt_percent(relative_interval(data, c, name)[0]) if data.baseline and c != data.baseline else ""
               for c in data.controllers]
        rel = ["" if r == "–" else r for r in rel]
        tracking = set(data.comparison.tracking_metrics or ())
        # the unpowered motor's effort change (−100 % by construction) is not meaningful: the comparison gives null
        rel = ["n/a" if c == "open-loop" and c != data.baseline and name not in tracking
               and data.comparison.relative.get(c, {}).get(name) is None else r
               for c, r in zip(data.controllers, rel)]
        rows.append({"metric": name, "label": METRIC_LABELS.get(name, name), "cells": cells, "relative": rel})
    return {"controllers": data.controllers, "rows": rows, "baseline": data.baseline}


def authority_verdict(data: ReportData) -> dict[str, Any]:
    """The actuator-authority verdict of the results, stated with the facts behind it.

    The verdict is :func:`mpcsmc_cli.analysis.feasibility.judge_runs`' (the saved analysis'
    flatness verdict, else the saved comparison's, else what the unpowered run indicates, qualified
    when the powered runs live at ±u_max); this function gathers the facts it is judged from and
    formats the lines and the headline.
    """
    feas = data.analysis.feasibility if data.analysis is not None else None
    one = verdict_from_feasibility(feas)
    lines = []
    stated = None
    if one is not None:
        peak, u_max = one.peak_voltage, one.u_max
        line = f"Following the reference exactly, from a state already on it, needs up to {fmt(peak)} V"
        if _finite(u_max):
            line += f" against the limit ±{fmt(u_max)} V ({fmt(peak / u_max, 3)}× the limit)"
        if _finite(feas.peak_current):
            line += f" and up to {fmt(feas.peak_current)} A"
        if _finite(feas.fraction_over):
            line += f"; the reference asks for more than the limit {100 * float(feas.fraction_over):.0f} % of the time"
        lines.append(line + ".")
    else:
        lines.append("The flatness analysis of the required voltage is not available for these results; "
                     "the verdict below rests on the comparison and the runs.")
        auth = data.comparison.paper.authority if data.comparison.paper is not None else None
        if auth is not None and auth.sufficient is not None:
            stated = bool(auth.sufficient)
            lines.append(f"Stall torque K·u_max/R = {fmt(auth.stall_torque)} N·m against friction plus "
                         f"disturbance amplitude {fmt(auth.friction_plus_disturbance)} N·m; top speed at "
                         f"u_max {fmt(auth.max_speed)} rad/s against the reference's peak "
                         f"{fmt(auth.reference_peak_speed)} rad/s.")
    T = data.T
    open_loop_ratio = None
    if "open-loop" in data.runs:
        ol = _mean(data, "open-loop", "ISE")
        powered = [c for c in data.controllers if c != "open-loop" and _finite(_mean(data, c, "ISE"))]
        if powered and _finite(ol) and ol > 0:
            best = min(powered, key=lambda c: _mean(data, c, "ISE"))
            open_loop_ratio = _mean(data, best, "ISE") / ol
            lines.append(f"The unpowered motor (open-loop, u = 0) scores ISE {fmt(ol)}; the best controller, "
                         f"{best}, scores {fmt(_mean(data, best, 'ISE'))}, {100 * open_loop_ratio:.2g} % of the "
                         "unpowered value.")
    tr = feas.transient if feas is not None else None
    if tr is not None and tr.events:
        first = tr.events[0]
        lines.append(f"The flatness figure assumes the motor is on the reference from t = 0; it is not at "
                     f"{len(tr.events)} instant(s) (first t = {fmt(first.t)} s: Δθ = "
                     f"{fmt(first.d_theta)} rad, Δω = {fmt(first.d_omega)} rad/s). Closing these "
                     f"gaps takes at least {fmt(tr.least_time_total)} s, "
                     f"{100 * float(tr.share or 0):.1f} % of the run (a lower bound).")
    shares = {}
    for c in data.controllers:
        v = _mean(data, c, "time_in_saturation")
        if c != "open-loop" and _finite(v) and T > 0:
            shares[c] = v / T
    if shares:
        lines.append("Share of the run spent at ±u_max: "
                     + ", ".join(f"{c} {100 * share:.0f} %" for c, share in shares.items()) + ".")
    judged = judge_runs(one, stated, open_loop_ratio, shares)
    saturated = judged.saturated
    if judged.verdict == SATURATED_RUNS:
        lines.append(f"{', '.join(saturated)} spend{'s' if len(saturated) == 1 else ''} more than "
                     f"{100 * SATURATION_SHARE_MAX:.0f} % of the run at ±u_max: on these runs the voltage limit, "
                     "not only the controller, shapes the result.")
    if judged.kind == INSUFFICIENT:
        headline = ("Actuator authority is insufficient: no controller can track this reference within the "
                    "voltage limit, so differences between controllers measure how they fail, not how well they track.")
    elif judged.kind == SUFFICIENT:
        headline = "Actuator authority is sufficient: the reference can be tracked within the voltage limit."
    elif judged.kind == "limited":
        if judged.by_transients:
            why = ("the start-up transient and the reference's steps need a visible share of the run at the limit, "
                   "so the comparison partly measures saturation.")
        else:
            why = (f"{', '.join(saturated)} spend{'s' if len(saturated) == 1 else ''} most of the run at ±u_max, "
                   "so for them the comparison measures saturation (start-up, steps or their gains).")
        headline = ("Actuator authority is limited in these runs: the smooth part of the reference fits within the "
                    "voltage limit (flatness), but " + why)
    else:
        headline = "Actuator authority: not available."
    return {"verdict": judged.verdict, "kind": judged.kind, "headline": headline, "lines": lines}


def bound_ratios(data: ReportData) -> dict[str, Any]:
    """Each controller's metric divided by the preview-optimal bound's (≥ 1 by construction), as the comparison gives it."""
    saved = data.comparison.bound  # the comparison's scalars, where no analysis was saved
    bound = (data.analysis.bound if data.analysis is not None else None) or (saved.scalars() if saved else {})
    given = data.comparison.bound_ratio
    if not given:
        note = data.comparison.bound_note
        return {"available": False, "reason": note or "the preview-optimal bound (analyze) was not saved with these results"}
    names = [m for m in BOUND_METRICS if any(m in (v or {}) for v in given.values())]
    rows = []
    ise_ratio: dict[str, float] = {}
    for c in data.controllers:
        cells = []
        for m in names:
            r = (given.get(c) or {}).get(m)
            cells.append(f"{r:.3f}" if _finite(r) else "–")
            if m == "ISE" and _finite(r):
                ise_ratio[c] = float(r)
        rows.append({"controller": c, "cells": cells})
    return {"available": True, "metrics": names, "rows": rows, "closest": closest_to_bound(data, ise_ratio),
            "bound": {m: fmt(bound.get(m)) for m in names},
            "iterations": bound.get("iterations"), "final_change": bound.get("final_change")}


def _us_per_step(data: ReportData, ctrl: str) -> float:
    """Mean wall time of the closed loop per sample over the seeds [µs] (NaN without timing)."""
    vals = []
    for r in data.runs.get(ctrl, []):
        loop = (r.timing or {}).get("loop_s")
        n = len(r.trajectory.get("t", []))
        if r.status == "ok" and _finite(loop) and n:
            vals.append(1e6 * float(loop) / n)
    return float(np.mean(vals)) if vals else math.nan


def closest_to_bound(data: ReportData, ise_ratio: dict[str, float]) -> str | None:
    """One sentence: the controller (open-loop aside) with the lowest ISE / bound, and what it costs."""
    ranked = {c: v for c, v in ise_ratio.items() if c != "open-loop"}
    if not ranked:
        return None
    best = min(ranked, key=ranked.get)
    us = _us_per_step(data, best)
    parts = [f"∫u² dt {fmt(_mean(data, best, 'int_u2'))} V² s",
             f"total variation of u {fmt(_mean(data, best, 'TV_u'))} V (chattering)",
             f"{us:.0f} µs per step of the loop (measured, machine-dependent)" if _finite(us) else
             "time per step not recorded"]
    others = sorted(((v, c) for c, v in ranked.items() if c != best))
    tail = f"; next: {others[0][1]} at {others[0][0]:.3f}×" if others else ""
    return (f"Closest to the bound: {best}, ISE {ranked[best]:.3f}× the bound, at a cost of "
            + ", ".join(parts) + tail + ".")


def flags(data: ReportData) -> list[str]:
    """Warnings: runs that diverged, controllers doing worse than the unpowered motor, payload flags."""
    out = []
    for c, rs in data.runs.items():
        bad = [r.seed for r in rs if r.status != "ok"]
        if bad:
            out.append(f"{c}: diverged for seed(s) {', '.join(map(str, bad))} ({rs[0].message or 'see the run'})")
    worse: dict[str, list[str]] = {}
    for f in data.comparison.flags:
        if f.kind == "diverged":
            continue  # listed above from the runs themselves
        if f.kind == "worse_than_open_loop" and f.controller:
            star = "" if f.significant else " (within seed noise)"
            worse.setdefault(f.controller, []).append(
                f"{f.metric or '?'} {fmt(f.mean)} vs {fmt(f.open_loop_mean)}{star}")
        else:
            out.append(f.detail or f"{f.kind}: {f.controller}")
    for c, items in worse.items():
        out.append(f"{c} does worse than the unpowered motor (open-loop, u = 0) on " + "; ".join(items)
                   + " (paired 95 % interval of the difference excludes 0 unless marked)")
    return out


# ---------------------------------------------------------------------------
# The paper beside the reproduction
# ---------------------------------------------------------------------------


def _status(reproduced: Any) -> str:
    return "not comparable" if reproduced is None else ("reproduced" if reproduced else "not reproduced")


def paper_table(data: ReportData) -> dict[str, Any]:
    """The paper's ISE/IAE/ITAE and reductions beside ours, each marked reproduced or not, laid out for the report.

    The table is :func:`mpcsmc_cli.paper.paper_table_of` (the comparison's own, or
    the one the paper's rules give for the runs' scenario); this only formats it.
    """
    table = P.paper_table_of(data.comparison, data.scenario)
    if table is None:  # the runs' scenario could not be read: nothing can be held against the paper
        return {"applies": False, "note": P.verdict(None).reason[0].upper() + P.verdict(None).reason[1:] + ".",
                "rows": [], "reason": "", "reasons": [], "tolerance": f"{100 * VALUE_TOLERANCE:.0f} %",
                "reduction_tolerance": f"{REDUCTION_TOLERANCE_PP:g} percentage points", "source": P.PAPER_SOURCE}

    def status(e) -> str:
        if e is None or e.ours is None:
            return "not run"
        return "not comparable" if e.reproduced is None else ("reproduced" if e.reproduced else "not reproduced")

    rows = []
    for m in BOUND_METRICS:
        h, p, r = (table.entry("value", "hybrid", m), table.entry("value", "pid", m),
                   table.entry("reduction", "hybrid", m))
        rows.append({
            "metric": m,
            "paper_hybrid": fmt(h.paper if h else None), "ours_hybrid": fmt_mean_ci(h.ours, h.ci95) if h else "–",
            "hybrid_status": status(h),
            "paper_pid": "≈ " + fmt(p.paper if p else None), "ours_pid": fmt_mean_ci(p.ours, p.ci95) if p else "–",
            "pid_status": status(p),
            "paper_reduction": f"{r.paper:.1f} %" if r is not None and _finite(r.paper) else "–",
            "ours_reduction": (f"{r.ours:.1f} %" + (f" [{r.ci95[0]:.1f}, {r.ci95[1]:.1f}]"
                               if isinstance(r.ci95, tuple) else "")) if r is not None and _finite(r.ours) else "–",
            "reduction_status": status(r),
        })
    reasons = list(dict.fromkeys(e.reason for e in table.entries if e.reason and e.reproduced is False))
    return {"applies": table.comparable, "note": "", "rows": rows,
            "reason": " ".join(table.notes), "reasons": reasons,
            "tolerance": f"{100 * float(table.value_tolerance_rel):.0f} %",
            "reduction_tolerance": f"{float(table.reduction_tolerance_pp):g} percentage points",
            "source": table.source}


def claims(data: ReportData) -> list[P.Claim]:
    """The paper's qualitative claims (its figures) beside what the saved runs show.

    Judged by :func:`mpcsmc_cli.paper.judge_claims` (pass / warn / fail on the
    paper's setup, "not comparable" elsewhere); this supplies the runs.
    """
    return P.judge_claims(data.runs, data.comparison, data.scenario, data.readings,
                          _reference_rate(data) if data.runs else None, data.T)


def _reference_rate(data: ReportData):
    return reference_rate(data)


# ---------------------------------------------------------------------------
# Review checklist
# ---------------------------------------------------------------------------


def checklist(data: ReportData) -> list[dict[str, str]]:
    """The analysis' checks (when saved) followed by the checks this report can make from the runs."""
    out = []
    checks = data.analysis.checks if data.analysis is not None else ()
    if checks:
        for c in checks:
            out.append({"name": c.name, "status": c.status, "detail": c.detail, "source": "analyze"})
    else:
        why = data.analysis_note or "the analysis was not saved with these results"
        out.append({"name": "linear analysis", "status": "warn", "source": "report",
                    "detail": f"not available ({why}), so the sliding-surface, closed-loop eigenvalue, Hessian, "
                              "margin and feasibility checks are missing"})
    diverged = [f"{c} seed {r.seed}" for c, rs in data.runs.items() for r in rs if r.status != "ok"]
    out.append({"name": "every run completed", "status": "fail" if diverged else "pass", "source": "report",
                "detail": ("diverged: " + ", ".join(diverged)) if diverged else
                f"{sum(len(rs) for rs in data.runs.values())} runs, none diverged"})
    fb = {c: _mean(data, c, "mpc_fallbacks") for c in data.controllers if c in ("hybrid", "mpc")}
    if fb:
        total = sum(v for v in fb.values() if _finite(v))
        out.append({"name": "MPC fallbacks", "status": "pass" if total == 0 else "warn", "source": "report",
                    "detail": ", ".join(f"{c}: {fmt(v)} per run" for c, v in fb.items())})
    worse = [f for f in flags(data) if "worse than" in f or "open-loop" in f]
    if "open-loop" in data.runs:
        out.append({"name": "better than the unpowered motor", "status": "fail" if worse else "pass",
                    "source": "report", "detail": "; ".join(worse) if worse else
                    "every controller beats u = 0 on ISE, IAE, ITAE and peak |e|"})
    n = len(data.seeds)
    out.append({"name": "confidence intervals", "status": "pass" if n >= 3 else "warn", "source": "report",
                "detail": f"{n} seed{'s' if n != 1 else ''}" + ("" if n >= 3 else "; use --seeds 3 or more for "
                                                                 "meaningful intervals")})
    pt = paper_table(data)
    if "hybrid" in data.runs and "pid" in data.runs:
        statuses = [r[k] for r in pt["rows"] for k in ("hybrid_status", "pid_status", "reduction_status")]
        bad = [f"{r['metric']} ({who})" for r in pt["rows"] for who, k in
               (("hybrid", "hybrid_status"), ("PID", "pid_status"), ("reduction", "reduction_status"))
               if r[k] == "not reproduced"]
        if all(st == "not comparable" for st in statuses):
            out.append({"name": "paper's table reproduced", "status": "warn", "source": "report",
                        "detail": "not comparable: these runs do not use the paper's setup"})
        else:
            out.append({"name": "paper's table reproduced", "status": "pass" if not bad else "fail",
                        "source": "report",
                        "detail": ("not reproduced: " + ", ".join(bad)) if bad else
                        f"every figure within tolerance ({pt['tolerance']}; reductions {pt['reduction_tolerance']})"})
    for c in claims(data):
        if c.status == "not comparable":
            continue  # shown in the claims table; not a check of a scenario that is not the paper's
        out.append({"name": "paper's claim: " + c.claim, "status": c.status, "source": "report",
                    "detail": c.ours})
    return out


def alarms(data: ReportData, checklist_rows: list[dict[str, str]] | None = None) -> list[str]:
    """What the summary box must say: every failed check and every controller worse than the unpowered motor.

    Parameters
    ----------
    checklist_rows : list of dict, optional
        :func:`checklist` (computed here when not given).
    """
    rows = checklist(data) if checklist_rows is None else checklist_rows
    out = [f"Failed check: {c['name']} — {c['detail']}" for c in rows
           if c["status"] == "fail" and c["name"] != "better than the unpowered motor"]
    for f in flags(data):
        if "worse than the unpowered motor" in f:
            out.append(f[0].upper() + f[1:])
    versus = hybrid_vs_baseline(data)
    if versus:
        labels = _labels(data)
        tracking = {labels.get(m, m) for m in HEADLINE_TRACKING_METRICS}
        worse = [f"{r['label']} {r['change']}" for r in versus["rows"]
                 if r["verdict"] == "higher" and r["label"] in tracking]
        if worse:
            out.append(f"The paper's hybrid tracks worse than {versus['baseline']} (paired 95 % interval above 0): "
                       + "; ".join(worse))
    return out


# ---------------------------------------------------------------------------
# The loops in frequency, chattering (issue 15)
# ---------------------------------------------------------------------------



def loop_table(data: ReportData) -> dict[str, Any]:
    """The saved analysis' loops at the plant input: margins, disk margins, peak |S| (unavailable: why)."""
    loops = data.analysis.loops if data.analysis is not None else None
    if loops is None:
        return {"available": False, "reason": data.analysis_note or "the analysis (loops) was not saved with these "
                                                                    "results", "rows": [], "note": ""}
    rows = []
    for name, lp in loops.laws():
        mg = lp.margins
        rows.append({
            "loop": LOOP_LABELS.get(name, name),
            "stable": "stable" if lp.stable else "UNSTABLE",
            # gain margins as a textbook states them: the dB the loop gain may rise / fall by, "none" where
            # the loop has no phase crossover in that direction
            "gm": ("none" if mg.gm_infinite else fmt(mg.gm_db, 3)) if mg else "–",
            "gm_down": ("none" if mg.gm_down is None else fmt(mg.gm_down_db, 3)) if mg else "–",
            "pm": fmt(mg.pm, 3) if mg else "–",
            "dm": fmt(lp.disk_margin, 3),
            "dgm": fmt(lp.disk_gain_margin_db, 3),
            "dpm": fmt(lp.disk_phase_margin_deg, 3),
            "peak_s": f"{fmt(lp.peak_S, 3)} at {fmt(lp.w_peak_S, 3)} rad/s" if _finite(lp.peak_S) else "–",
        })
    return {"available": True, "rows": rows, "reason": "", "note": loops.note}


def chattering(data: ReportData) -> dict[str, Any]:
    """Chattering of u per controller (mean over the completed runs; :func:`mpcsmc_cli.metrics.chattering_metrics`)
    and the discrete quasi-sliding band of the saved analysis."""
    Ts = data.scenario.simulation.Ts if data.scenario is not None else None
    u_max = data.scenario.actuator.u_max if data.scenario is not None else None
    rows = []
    if Ts is not None:
        for c in data.controllers:
            if c == "open-loop":
                continue
            ms = [chattering_metrics(r.trajectory["u"], Ts, u_max) for r in data.runs[c] if r.status == "ok"]
            if not ms:
                rows.append({"controller": c, "cells": ["diverged"] * 5})
                continue

            def mean(key):
                v = [m[key] for m in ms if _finite(m[key])]
                return float(np.mean(v)) if v else math.nan

            rows.append({"controller": c, "cells": [fmt(mean("dominant_hz"), 3), f"{100 * mean('high_share'):.1f} %"
                         if _finite(mean("high_share")) else "–", fmt(mean("chattering_index"), 3),
                         fmt(mean("TV_u")), fmt(mean("reversals_per_s"), 3)]})
    ss = data.analysis.sliding_surface if data.analysis is not None else None
    q = ss.quasi_sliding if ss is not None else None
    quasi = None
    if q is not None:
        quasi = {"eta": fmt(q.eta), "Ts": fmt(q.Ts),
                 "rows": [{"k": fmt(b.k), "band": fmt(b.band, 3), "ratio": fmt(b.band_over_eta, 3)}
                          for b in (q.k0, q.k_max)],
                 "note": q.note}
    return {"split_hz": f"{CHATTER_SPLIT_HZ:g}", "rows": rows, "quasi": quasi}
