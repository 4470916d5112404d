"""The review checklist: each check pass / warn / fail with one line of why.

Modelled on MATLAB's MPC ``review``. Thresholds are named constants here so a
report can quote them.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from mpcsmc_cli.analysis.records import Analysis
from mpcsmc_cli.results import CHECK_STATUSES, Check

HESSIAN_COND_WARN = 1e8
"""A condition number above this loses more than half of double precision in the QP solve."""
PID_GM_MIN = 2.0
"""Gain margin below which the PID check warns (2 = 6 dB, the textbook minimum)."""
PID_PM_MIN = 30.0
"""Phase margin [deg] below which the PID check warns."""


def check(name: str, status: str, detail: str) -> Check:
    """One checklist row; ``status`` one of pass, warn, fail."""
    if status not in CHECK_STATUSES:
        raise ValueError(f"a check's status is one of {CHECK_STATUSES}, not {status!r}")
    return Check(name=name, status=status, detail=detail)


def _fmt_eig(z) -> str:
    z = [complex(math.nan if v[0] is None else v[0], math.nan if v[1] is None else v[1])
         if isinstance(v, (list, tuple)) else complex(v) for v in z]
    return ", ".join(f"{v.real:.4g}{v.imag:+.4g}j" if abs(v.imag) > 1e-12 else f"{v.real:.4g}" for v in z)


def _n(v) -> float:
    """A record's number for a comparison or a format: None (not finite, null in JSON) as NaN."""
    return math.nan if v is None else v


def model_checks(analysis: Analysis) -> list[Check]:
    """Checks that need no simulation: surface, MPC and hybrid loops, QP, feasibility, PID, bound."""
    out = []
    ss = analysis.sliding_surface
    if ss.stable:
        out.append(check("sliding surface stable", "pass",
                         f"{ss.surface}: eigenvalues {_fmt_eig(ss.eigenvalues)} in the left half plane"))
    else:
        out.append(check("sliding surface stable", "fail",
                         f"{ss.surface}: eigenvalues {_fmt_eig(ss.eigenvalues)}; s = 0 does not make e → 0"))

    q = ss.quasi_sliding
    if q is not None:
        k0, k1 = _n(q.k0.band_over_eta), _n(q.k_max.band_over_eta)
        worst = max(k0, k1)
        name = "sliding layer η against the discrete switching step"
        detail = (f"one sample of the switching term moves s by k |∂ṡ/∂u| Ts = {_n(q.k0.band):.3g} (k0) to "
                  f"{_n(q.k_max.band):.3g} (k_max) against η = {q.eta:g}: per-sample gain "
                  f"{k0:.3g} to {k1:.3g} inside the layer")
        if worst < 1:
            out.append(check(name, "pass", detail + " (< 1: s settles into the layer without overshoot)"))
        elif worst < 2:
            out.append(check(name, "warn", detail + " (between 1 and 2: s overshoots inside the layer, "
                                                    "a damped quasi-sliding oscillation)"))
        else:
            out.append(check(name, "warn", detail + " (≥ 2: the sampled layer cannot hold s; u chatters at "
                                                    "the sample rate; a wider η or a smaller Ts or k would)"))

    mpc = analysis.mpc
    for where, point in (("rest", mpc.rest), ("peak", mpc.peak)):
        rho = _n(point.spectral_radius)
        name = f"MPC nominal closed loop stable ({where})"
        detail = f"unconstrained MPC u = −K x: spectral radius of A_d − B_d K = {rho:.6f}"
        out.append(check(name, "pass", detail + " < 1") if rho < 1 else check(name, "fail", detail + " ≥ 1"))

    disc = mpc.discretization
    plant = "the Euler plant" if disc == "forward-Euler" else f"the {disc} plant"
    hyb = mpc.hybrid_linear
    if hyb is not None:
        r0, r1 = _n(hyb.k0.spectral_radius), _n(hyb.k_max.spectral_radius)
        name = "hybrid linear part stable"
        detail = (f"inside the boundary layer, u = α(−K_mpc x) + (1−α) u_SMC on {plant} at rest: "
                  f"spectral radius {r0:.6g} at k = k0, {r1:.6g} at k = k_max"
                  + ("" if r0 < 1 and r1 < 1 else " (≥ 1: the loop chatters inside the boundary layer at this Ts)"))
        status = "pass" if r0 < 1 and r1 < 1 else ("warn" if r0 < 1 or r1 < 1 else "fail")
        out.append(check(name, status, detail))

    smc_lin = mpc.smc_linear
    if smc_lin is not None:
        # one row per analysed gain, as the table of linear laws shows them (SMC alone is a compared
        # controller, so an unstable linear part of it is a failed check like any other law's)
        for label, e in (("k0", smc_lin.k0), ("k_max", smc_lin.k_max)):
            name = f"SMC alone linear part stable (k = {e.k:g})"
            detail = (f"inside the boundary layer, u = u_SMC on {plant} at rest, k = {label}: "
                      f"spectral radius {_n(e.spectral_radius):.6g}")
            out.append(check(name, "pass", detail + " < 1") if e.stable else
                       check(name, "fail", detail + " ≥ 1 (the loop chatters inside the boundary layer at this Ts)"))

    cond = max(_n(mpc.rest.hessian_condition), _n(mpc.peak.hessian_condition))
    if not mpc.rest.hessian_pd or not mpc.peak.hessian_pd:
        # H = GᵀWG + R I with R > 0 is positive definite by construction; it fails only when the
        # prediction overflows over the horizon (a forward-Euler model far beyond its stability limit)
        out.append(check("MPC Hessian positive definite, well conditioned", "fail",
                         "H is not finite: the prediction model overflows over the horizon mpc.Np"))
    elif cond > HESSIAN_COND_WARN:
        out.append(check("MPC Hessian positive definite, well conditioned", "warn",
                         f"H positive definite but condition number {cond:.3g} > {HESSIAN_COND_WARN:.0e}"))
    else:
        out.append(check("MPC Hessian positive definite, well conditioned", "pass",
                         f"H positive definite, condition number {cond:.3g} (≤ {HESSIAN_COND_WARN:.0e})"))
    # No row for the MPC's constraints: the QP has only the input box |u| ≤ u_max, and the loader
    # refuses u_max <= 0, so it is feasible by construction (said in analysis.mpc.constraints);
    # a row that cannot fail is not a check.

    f = analysis.feasibility
    if f.feasible:
        out.append(check("reference feasible within actuator limits", "pass",
                         f"the reference needs at most {_n(f.peak_voltage):.4g} V ({100 * _n(f.ratio):.0f} % of "
                         f"u_max = {_n(f.u_max):g} V) and {_n(f.peak_current):.4g} A"))
    else:
        out.append(check("reference feasible within actuator limits", "fail",
                         f"the reference needs up to {_n(f.peak_voltage):.4g} V ({_n(f.ratio):.3g}× u_max = "
                         f"{_n(f.u_max):g} V), more than u_max {100 * _n(f.fraction_over):.1f} % of the time: "
                         "no controller can track it"))

    tr = f.transient
    if tr is not None:
        name = "start-up and step transients within authority"
        # a least time that is not finite (None) is infinite: the motor cannot close that gap
        events = "; ".join(f"t = {_n(e.t):.3g} s: Δθ = {_n(e.d_theta):.3g} rad, Δω = {_n(e.d_omega):.3g} rad/s, "
                           f"at least {math.inf if e.least_time is None else e.least_time:.3g} s"
                           for e in tr.events[:3])
        more = f" (+{len(tr.events) - 3} more)" if len(tr.events) > 3 else ""
        if not tr.events:
            out.append(check(name, "pass", "x(0) is on the reference and the reference has no jumps"))
        elif tr.least_time_total is None:
            out.append(check(name, "fail", f"{events}{more}: the motor cannot close the gap at all within u_max"))
        else:
            detail = (f"{events}{more}; together at least {tr.least_time_total:.3g} s = "
                      f"{100 * _n(tr.share):.1f} % of the run ({tr.note})")
            out.append(check(name, "warn" if tr.limited else "pass", detail + (
                "; the flatness verdict above leaves this out" if tr.limited else "")))

    m = analysis.margins.pid
    name = "PID margins"
    from mpcsmc_cli.analysis.linear import gain_margin_text

    if not m.closed_loop_stable:
        detail = "discrete loop C(z)P(z) at rest: no margins"
        out.append(check(name, "fail", detail + "; the linear closed loop is unstable"))
    else:
        detail = (f"discrete loop C(z)P(z) at rest: {gain_margin_text(m)}, PM {_n(m.pm):.1f}° at "
                  f"{_n(m.wcp):.3g} rad/s")
        # an upward margin that is not finite is infinite (gm_infinite) or unknown: neither is below the minimum
        low_up = m.gm is not None and m.gm < PID_GM_MIN
        if low_up or _n(m.pm) < PID_PM_MIN or (m.gm_down is not None and m.gm_down > 1 / PID_GM_MIN):
            out.append(check(name, "warn", detail + f" (below GM {PID_GM_MIN:g} up or 1/{PID_GM_MIN:g} down / PM "
                                                    f"{PID_PM_MIN:g}°)"))
        else:
            out.append(check(name, "pass", detail))

    out += delay_margin_checks(analysis)

    b = analysis.bound
    if b is not None:
        # the bound stays the JSON object the comparison shares (not a typed section)
        if b["converged"]:
            out.append(check("preview-optimal bound converged", "pass",
                             f"{b['iterations']} convex solves, final change {_n(b['final_change']):.2g} rad/s"))
        else:
            hist = [v for v in b.get("ISE_history") or [] if v is not None]
            settled = ""
            if len(hist) >= 2 and hist[-1]:
                rel = abs(hist[-1] - hist[-2]) / abs(hist[-1])
                settled = f"; the ISE changed by {rel:.1e} (relative) in the last step"
            out.append(check("preview-optimal bound converged", "warn",
                             f"stopped after {b['iterations']} solves with change {_n(b['final_change']):.2g} rad/s "
                             f"(status {b['status']}){settled}: the bound is achievable but may not be optimal"))
    return out


DELAY_MARGIN_WARN_SAMPLES = 1.0
"""A delay margin below this many samples (one more sample of delay destabilises the loop) warns."""


def delay_margin_checks(analysis: Analysis) -> list[Check]:
    """"delay margin positive": the PID's loop C(z)P(z) z^−d and the unconstrained MPC's K(zI − A)⁻¹B z^−d
    (with the scenario's computation delay, :func:`mpcsmc_cli.analysis.linear.delay_margin`) are stable and
    tolerate more delay: pass at DELAY_MARGIN_WARN_SAMPLES samples or more, warn below, fail when a loop is
    unstable with the delay (no margin). An analysis saved before the delay margins has no row."""
    m_pid = analysis.margins.pid
    rows = {"PID": (m_pid.closed_loop_stable, m_pid)}
    mpc = analysis.loops.mpc if analysis.loops is not None else None
    if mpc is not None:
        rows["MPC"] = (mpc.stable, mpc.margins)
    # delay_margin_infinite is None where the delay margin was not computed (an older analysis)
    if not all(not stable or (m is not None and m.delay_margin_infinite is not None) for stable, m in rows.values()):
        return []
    d = m_pid.delay_samples
    parts, status = [], "pass"
    for name, (stable, m) in rows.items():
        if not stable:
            parts.append(f"{name}: unstable with the delay")
            status = "fail"
        elif m.delay_margin_infinite:
            parts.append(f"{name}: infinite (no gain crossover)")
        else:
            tau, n = _n(m.delay_margin_s), _n(m.delay_margin_samples)
            parts.append(f"{name}: {1e3 * tau:.4g} ms = {n:.3g} samples (crossover {_n(m.delay_margin_w):.4g} rad/s)")
            if not tau > 0:
                status = "fail"
            elif n < DELAY_MARGIN_WARN_SAMPLES and status == "pass":
                status = "warn"
    detail = f"loops at rest with {d} sample(s) of computation delay; extra delay tolerated: " + "; ".join(parts)
    return [check("delay margin positive", status, detail)]


def simulation_checks(sim, scenario) -> list[Check]:
    """Checks from a short simulation of the hybrid (a :class:`~mpcsmc_cli.results.SimResult`)."""
    out = []
    T = sim.trajectory["t"]
    dur = (len(T)) * scenario.simulation.Ts
    if sim.status != "ok":
        out.append(check("short simulation", "fail", sim.message))
    else:
        out.append(check("short simulation", "pass", f"hybrid, {dur:g} s, no divergence"))
    k = np.asarray(sim.trajectory["k"], dtype=float)
    k_max = scenario.smc.k_max
    pinned = np.flatnonzero(k >= k_max * (1 - 1e-12))
    name = "adaptive gain not pinned at k_max"
    if not len(k) or not np.isfinite(k).any():  # a short run that diverged at once: no gain to judge
        out.append(check(name, "warn", "no finite sample of k in the short simulation"))
    elif len(pinned):
        frac = len(pinned) / len(k)
        out.append(check(name, "warn", f"k reaches k_max = {k_max:g} at t = {T[pinned[0]]:.3g} s and is there "
                                       f"{100 * frac:.0f} % of the {dur:g} s: the adaptation asks for more gain "
                                       "than allowed"))
    else:
        out.append(check(name, "pass",
                         f"k goes from {k[0]:.4g} to at most {np.nanmax(k):.4g} < k_max = {k_max:g} in {dur:g} s"))
    row = solve_time_row(sim.timing.get("mpc_solve_us"), scenario.simulation.Ts)
    if row is not None:
        out.append(row)
    n_fb = int(sim.metrics.get("mpc_fallbacks", 0))
    asf = int(sim.timing.get("active_set_fallbacks", 0) or 0)
    name = "no MPC fallbacks"
    if n_fb == 0:
        out.append(check(name, "pass", f"every MPC solve succeeded ({asf} active-set → CVXPY re-solves)"))
    else:
        out.append(check(name, "warn", f"{n_fb} of {len(k)} samples used a fallback plan"))
    return out


def solve_time_row(solve: dict | None, Ts: float) -> Check | None:
    """The measured MPC solve times against Ts, for information (status ``info``), or None without an MPC.

    A wall-clock time depends on the machine and its load (the same run gives a p99 ten
    times larger beside two busy loops), so it decides no verdict and no exit code: the row
    shows the figures, the cold first solve apart from the steady state after it.
    """
    if not solve:
        return None
    Ts_us = Ts * 1e6
    steady = ""
    if solve.get("steady_max") is not None:
        steady = (f"; first solve (cold) {solve['first']:.0f} µs, after it median {solve['steady_median']:.0f} µs, "
                  f"p99 {solve['steady_p99']:.0f} µs, max {solve['steady_max']:.0f} µs")
    detail = (f"measured on this machine: median {solve['median']:.0f} µs, p99 {solve['p99']:.0f} µs, "
              f"max {solve['max']:.0f} µs{steady}, against Ts = {Ts_us:.0f} µs (p99 = "
              f"{solve['p99'] / Ts_us:.2g} Ts); wall-clock times vary with the machine and its load: "
              "informational, not a verdict on real-time feasibility")
    return check("MPC solve time (wall clock, informational)", "info", detail)


def spec_checks(spec_rows: dict[str, list[dict]], statuses: dict[str, str]) -> list[Check]:
    """One pass/fail row per controller for the ``[specs]`` on its nominal run.

    ``spec_rows`` maps a controller to :func:`mpcsmc_cli.specs.evaluate_specs` of
    its run; ``statuses`` to the run's status.
    """
    from mpcsmc_cli.specs import format_spec_rows, verdict

    out = []
    for c, rows in spec_rows.items():
        detail = f"nominal run ({statuses[c]}): " + format_spec_rows(rows)
        v = verdict([r["passed"] for r in rows])
        # no spec applies (step specs on a run that is not a step experiment): a warning, not a pass
        out.append(check(f"specs met by {c}", {True: "pass", False: "fail", None: "warn"}[v], detail))
    return out


CURRENT_LIMIT_RTOL = 0.01
"""A run's peak |i| within current_limit (1 + CURRENT_LIMIT_RTOL) keeps the limit (the MPC's is a soft one)."""


def reference_current_check(feasibility, limit: float) -> list[Check]:
    """"reference current within the limit": the flat reference's peak current (the current the model needs
    to follow r exactly, :mod:`mpcsmc_cli.analysis.feasibility`'s record) against ``implementation.current_limit``."""
    peak = feasibility.peak_current
    name = "reference current within the limit"
    if peak is None:
        return [check(name, "warn", "the reference's current is not known (no flatness result)")]
    detail = f"the reference needs at most {peak:.4g} A against current_limit = {limit:g} A"
    return [check(name, "pass" if peak <= limit else "fail",
                  detail + ("" if peak <= limit else ": no controller can track it within the limit"))]


def current_limit_checks(runs: dict[str, tuple[str, float, float]], limit: float) -> list[Check]:
    """One row per controller: the peak current of its nominal run against ``implementation.current_limit``.

    ``runs`` maps a controller to (run status, peak_abs_i [A], time_over_current_limit [s]). A run over the
    limit by more than :data:`CURRENT_LIMIT_RTOL` fails, as does a run that did not finish (no peak to judge).
    """
    out = []
    for c, (status, peak, over) in runs.items():
        name = f"peak current within the limit: {c}"
        if status != "ok" or not math.isfinite(peak):
            out.append(check(name, "fail", f"the nominal run {status}: no meaningful peak current"))
            continue
        detail = f"peak |i| = {peak:.4g} A against current_limit = {limit:g} A"
        if peak <= limit * (1 + CURRENT_LIMIT_RTOL):
            out.append(check(name, "pass", detail + f" (within {100 * CURRENT_LIMIT_RTOL:g} %)"))
        else:
            out.append(check(name, "fail", detail + f", over it for {over:.4g} s"))
    return out


FAIL_ON = ("fail", "warn", "never")
"""The levels ``analyze --fail-on`` accepts: fail on a failed check, on a warning too, or never."""


def gate_failed(checks: Sequence[Check], fail_on: str = "fail") -> list[Check]:
    """The checks that make a gate fail at level ``fail_on`` (empty list: the gate passes).

    Parameters
    ----------
    checks : sequence of Check
        The checklist (``analyze(...).checks``).
    fail_on : {"fail", "warn", "never"}
        ``"fail"``: failed checks; ``"warn"``: failed checks and warnings; ``"never"``: none.
    """
    if fail_on not in FAIL_ON:
        raise ValueError(f"fail_on must be one of {FAIL_ON}, not {fail_on!r}")
    levels = {"fail": ("fail",), "warn": ("fail", "warn"), "never": ()}[fail_on]
    return [c for c in checks if c.status in levels]
