"""``mpcsmc analyze``: linear analysis, actuator authority, preview-optimal bound, review checks."""

from __future__ import annotations

import sys
from typing import Optional

import typer

from mpcsmc_cli.cli import deferred as lib
from mpcsmc_cli.cli.common import (
    SCENARIO_HELP, SET_HELP, app, handle_errors, load, note_long_bound, progress_bar, stage_progress,
)
from mpcsmc_cli.errors import EXIT_GATE, InputError
from mpcsmc_cli.labels import LOOP_LABELS

LOOP_TRACE_KEYS = ("omega", "S_db", "T_db", "L_db", "L_phase_deg")
TRACE_KEYS = {
    "feasibility": ("t", "u_required", "i_required"),
    "bound": ("t", "r", "theta", "omega", "current", "u", "solve_s"),
}


@app.command()
@handle_errors
def analyze(
    scenario: str = typer.Argument("paper", help=SCENARIO_HELP),
    set_: Optional[list[str]] = typer.Option(None, "--set", help=SET_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    no_bound: bool = typer.Option(False, "--no-bound", help="Skip the preview-optimal bound (a few QP solves)."),
    no_sim: bool = typer.Option(False, "--no-sim", help="Skip the short hybrid simulation behind the last checks."),
    traces: bool = typer.Option(True, "--traces/--no-traces",
                                help="With --json: include the time traces and Bode data (default) or leave them out."),
    fail_on: str = typer.Option("fail", "--fail-on",
                                help="Exit code 1 when a check fails (fail, the default), also when one warns "
                                     "(warn), or never (never): analyze as a gate in CI."),
) -> None:
    """Stability, margins, actuator authority and the best achievable tracking of a scenario.

    Exit code 0 when the checklist passes at the --fail-on level, 1 when it does not, 2 on bad input.
    """
    if fail_on not in lib.FAIL_ON:
        raise InputError("--fail-on", None, fail_on, f"must be one of {', '.join(lib.FAIL_ON)}")
    sc = load(scenario, set_)
    if not no_bound:
        note_long_bound(lib.bound_time_estimate(sc))
    with progress_bar() as bar:
        result = lib.analyze(sc, bound=not no_bound, short_sim=not no_sim, progress=stage_progress(bar))
    if as_json:
        sys.stdout.write(lib.dumps_json(result.to_json() if traces else strip_traces(result)))
    else:
        print_analysis(result)
    failed = lib.gate_failed(result.checks, fail_on)
    if failed:
        names = "; ".join(f"{c.name} ({c.status})" for c in failed)
        print(f"mpcsmc: analyze: {len(failed)} check(s) at or above --fail-on {fail_on}: {names}", file=sys.stderr)
        raise typer.Exit(EXIT_GATE)


def _gm_cells(mg, stable: bool) -> tuple[str, str, str, str]:
    """(upward GM dB, its frequency, downward GM dB, its frequency) as table cells: "none" where the loop has
    no crossover in that direction, "—" for an unstable loop (no margins)."""
    if not stable:
        return "—", "—", "—", "—"
    if mg.gm_infinite:
        up = ("none", "")
    else:
        up = (_g(mg.gm_db, "+.1f"), _g(mg.wcg))
    down = ("none", "") if mg.gm_down is None else (_g(mg.gm_down_db, "+.1f"), _g(mg.wcg_down))
    return up[0], up[1], down[0], down[1]


def strip_traces(result) -> dict:
    """The analysis' JSON object (:meth:`~mpcsmc_cli.analysis.records.Analysis.to_json`) without its long arrays
    (time traces, Bode data, MPC feedforward gains)."""
    from mpcsmc_cli.analysis.records import LOOP_NAMES

    out = result.to_json(exclude={
        "feasibility": set(TRACE_KEYS["feasibility"]),
        "bound": set(TRACE_KEYS["bound"]),
        "bode": True,
        "loops": {name: set(LOOP_TRACE_KEYS) for name in LOOP_NAMES},
        "mpc": {"rest": {"feedforward_gain"}, "peak": {"feedforward_gain"}},
    })
    del out["bode"]  # left out whole (to_json keeps every section's key)
    return out


def _c(z) -> str:
    if z is None:
        return "—"
    re, im = z
    if re is None or im is None:
        return "—"
    return f"{re:.5g}" if abs(im) < 1e-12 else f"{re:.5g} {'+' if im >= 0 else '−'} {abs(im):.5g}j"


def _g(v, fmt=".4g") -> str:
    return "—" if v is None else format(v, fmt)


def print_analysis(a) -> None:
    """The analysis (:class:`~mpcsmc_cli.analysis.records.Analysis`) as rich tables."""
    Console, Table, Text = lib.Console, lib.Table, lib.Text
    console = Console(markup=False)  # unit brackets such as [rad/s] are text, not markup
    m = a.model
    speed = a.quantity == "speed"
    unit = "rad/s" if speed else "rad"
    t = Table(title=f"{a.scenario}: linearised plant θ/u (Ts = {_g(m.Ts, 'g')} s)"
              + ("; speed mode: the loops are closed on ω/u" if speed else ""))
    for col in ("point", "continuous pole", "forward Euler (paper)", "ZOH (c2d)"):
        t.add_column(col, justify="right" if col != "point" else "left")
    for where, mm in (("rest", m.rest), ("peak", m.peak)):
        label = f"{where} (ω = {_g(mm.operating_point[1], '.4g')} rad/s)"
        for j, (pc, pe, pz) in enumerate(zip(mm.poles, mm.poles_euler, mm.poles_zoh)):
            t.add_row(label if j == 0 else "", _c(pc), _c(pe), _c(pz))
        t.add_row("", f"DC gain ω/u = {_g(mm.dc_gain_speed, '.4g')} rad/s/V", "θ/u: integrator", "", end_section=True)
    console.print(t)

    s = a.sliding_surface
    t = Table(title=f"sliding surface: {s.surface}")
    t.add_column("sliding dynamics")
    t.add_column("eigenvalues", justify="right")
    t.add_column("verdict")
    t.add_row(s.dynamics, ", ".join(_c(z) for z in s.eigenvalues), "stable" if s.stable else "UNSTABLE")
    console.print(t)

    f = a.feasibility
    t = Table(title="actuator authority by flatness (deterministic disturbance)")
    t.add_column("quantity")
    t.add_column("value", justify="right")
    t.add_row("peak voltage the reference needs [V]", f"{_g(f.peak_voltage, '.4g')} (at t = {_g(f.t_peak_voltage, '.3g')} s)")
    t.add_row("u_max [V]", f"{_g(f.u_max, 'g')}")
    t.add_row("peak / u_max", f"{_g(f.ratio, '.3g')}")
    t.add_row("peak current [A]", f"{_g(f.peak_current, '.4g')}")
    t.add_row("fraction of time over u_max", f"{_g(None if f.fraction_over is None else 100 * f.fraction_over, '.1f')} %")
    t.add_row("verdict", "feasible" if f.feasible else "INFEASIBLE: no controller can track the reference")
    console.print(t)

    b = a.bound  # the bound's JSON object (shared with the comparison, not a typed section)
    if b is None and a.bound_note not in (None, "", "skipped"):
        console.print(f"preview-optimal bound: not available ({a.bound_note})", highlight=False)
    if b is not None:
        t = Table(title="preview-optimal bound (perfect preview, |u| ≤ u_max, nonlinear Euler model)")
        labels = lib.metric_labels(unit)
        for name in ("ISE", "IAE", "ITAE"):
            t.add_column(labels[name], justify="right")
        t.add_column("iterations", justify="right")
        t.add_column("final change [rad/s]", justify="right")
        t.add_row(_g(b["ISE"], ".6g"), _g(b["IAE"], ".6g"), _g(b["ITAE"], ".6g"), str(b["iterations"]),
                  f"{_g(b['final_change'], '.2g')}" + ("" if b["converged"] else " (not converged)"))
        console.print(t)

    t = Table(title="PID loop margins at rest (gain margins: the factor the loop gain may rise / fall by)")
    for col in ("loop", "GM up [dB]", "at [rad/s]", "GM down [dB]", "at [rad/s] ", "PM [deg]",
                "gain crossover [rad/s]", "closed loop"):
        t.add_column(col, justify="left" if col == "loop" else "right")
    for mg, label in ((a.margins.pid, "discrete C(z)P(z) (as simulated)"),
                      (a.margins.pid_continuous, "continuous C(s)P(s)")):
        ok = mg.closed_loop_stable
        t.add_row(label, *_gm_cells(mg, ok), _g(mg.pm, ".1f") if ok else "—", _g(mg.wcp) if ok else "—",
                  "stable" if ok else "UNSTABLE")
    console.print(t)

    laws = list(a.loops.laws()) if a.loops is not None else []
    if laws:
        t = Table(title="the loops at the plant input (discrete, at rest): margins, disk margins (balanced), peak |S|")
        for col in ("loop", "GM up [dB]", "GM down [dB]", "PM [deg]", "disk margin α", "disk GM [dB]",
                    "disk PM [deg]", "peak |S| (at rad/s)", "closed loop"):
            t.add_column(col, justify="left" if col == "loop" else "right")
        for name, lp in laws:
            mg = lp.margins
            up, _, down, _ = _gm_cells(mg, mg is not None)
            t.add_row(LOOP_LABELS.get(name, name), up, down, _g(mg.pm, ".1f") if mg else "—",
                      _g(lp.disk_margin, ".3g"), _g(lp.disk_gain_margin_db, ".2f"),
                      _g(lp.disk_phase_margin_deg, ".1f"),
                      "—" if lp.peak_S is None else f"{lp.peak_S:.3g} ({lp.w_peak_S:.3g})",
                      "stable" if lp.stable else "UNSTABLE")
        console.print(t)

    mp = a.mpc
    t = Table(title="linear feedback laws (unconstrained, at rest unless noted): u = −K x + feedforward")
    for col in ("law", "K = [k_θ, k_ω, k_i]", "closed-loop eigenvalues (z)", "|z|max", "verdict"):
        t.add_column(col, justify="left" if col in ("law", "closed-loop eigenvalues (z)") else "right")

    def row(label, e, extra=""):
        t.add_row(label, ", ".join(f"{_g(k, '.4g')}" for k in e.K),
                  ", ".join(_c(z) for z in e.closed_loop_eigenvalues), f"{_g(e.spectral_radius, '.6f')}",
                  ("stable" if e.stable else "UNSTABLE") + extra)

    row("MPC (rest)", mp.rest)
    row(f"MPC (peak, ω = {_g(mp.peak.operating_point[1], '.3g')})", mp.peak)
    for law in (mp.hybrid_linear.k0, mp.hybrid_linear.k_max):
        row(f"hybrid, k = {_g(law.k, 'g')}", law)
    for law in (mp.smc_linear.k0, mp.smc_linear.k_max):
        row(f"SMC alone, k = {_g(law.k, 'g')}", law)
    console.print(t)
    console.print(f"MPC Hessian: positive definite = {mp.rest.hessian_pd}, condition number "
                  f"{_g(mp.rest.hessian_condition, '.4g')} (rest), {_g(mp.peak.hessian_condition, '.4g')} (peak); "
                  f"constraints: {mp.constraints}")

    if a.load_step:
        ls = a.load_step
        t = Table(title=f"load step {ls.step_amplitude:g} N m at t = {ls.step_time:g} s: the error it leaves "
                        f"(e with minus e without, mean over t in [{ls.window[0]:.4g}, {ls.window[1]:.4g}] s, "
                        f"and at the end) [{ls.unit}]")
        for col in ("controller", "mean shift", "final shift"):
            t.add_column(col, justify="left" if col == "controller" else "right")
        for c, r in ls.runs.items():
            t.add_row(c, _g(r.mean_error_shift, ".4g") if r.status == "ok" else r.status,
                      _g(r.final_error_shift, ".4g") if r.status == "ok" else "-")
        console.print(t)

    t = Table(title="review checklist")
    t.add_column("check")
    t.add_column("status")
    t.add_column("why")
    colour = {"pass": "green", "warn": "yellow", "fail": "red", "info": "cyan"}
    for c in a.checks:
        t.add_row(c.name, Text(c.status, style=colour[c.status]), c.detail)
    console.print(t)
