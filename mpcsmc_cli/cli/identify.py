"""``mpcsmc identify LOG.csv``: the motor's parameters from a measured log (:mod:`mpcsmc_cli.ident`).

Parses the options, calls :func:`mpcsmc_cli.ident.fit.identify`, prints a table or ``--json``,
and with ``--out`` writes the identified scenario.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from mpcsmc_cli.cli import deferred as lib
from mpcsmc_cli.cli.common import app, handle_errors
from mpcsmc_cli.cli.options import parse_name_list
from mpcsmc_cli.errors import InputError


def parse_fixes(items: list[str] | None) -> dict[str, float]:
    FIXABLE = lib.FIXABLE
    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        key = key.strip()
        if key not in FIXABLE:
            raise InputError("--fix", "fix", key, "not a fixable key; one of " + ", ".join(FIXABLE))
        try:
            v = float(value)
        except ValueError:
            v = float("nan")
        if not sep or v != v or v in (float("inf"), float("-inf")):
            raise InputError("--fix", key, value, "expected a finite number, e.g. --fix plant.K=0.05")
        out[key] = v
    return out


@app.command()
@handle_errors
def identify(
    log: Path = typer.Argument(..., help="CSV log with a header row (a trajectory.csv of simulate --out maps itself)."),
    columns: Optional[str] = typer.Option(None, "--columns", help="t=NAME,u=NAME,i=NAME,omega=NAME,theta=NAME "
                                          "(t and any of u, i, omega, theta; i may be a current command)."),
    scale: Optional[list[str]] = typer.Option(None, "--scale", help="NAME=FACTOR: multiply a role or column "
                                              "(e.g. i=35.15 for a force command in V), repeatable."),
    fix: Optional[list[str]] = typer.Option(None, "--fix", help="section.key=VALUE held fixed, e.g. plant.K=0.05 "
                                            "(repeatable)."),
    free: Optional[str] = typer.Option(None, "--free", help="Comma-separated keys to estimate among plant.J, plant.b, "
                                       "plant.K, plant.R, plant.L, plant.friction_coulomb, disturbance.offset "
                                       "(default: every one the columns make identifiable)."),
    base: Optional[str] = typer.Option(None, "--base", help="Scenario giving the keys not estimated, its "
                                       "friction shape included (default: paper; without it the friction's shape is "
                                       "chosen from the log and the torque scale must be fixed)."),
    validate: Optional[Path] = typer.Option(None, "--validate", help="A held-out log (same columns): its fit %."),
    refine: str = typer.Option("auto", "--refine", help="Output-error refinement: auto (used when it improves the "
                               "simulation of an open-loop speed/current log), on, off."),
    cutoff: float = typer.Option(0.2, "--cutoff", help="Butterworth cut-off as a fraction of the Nyquist frequency."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    out: Optional[Path] = typer.Option(None, "--out", help="Write the identified scenario (TOML) here."),
    force: bool = typer.Option(False, "--force", help="Replace --out even if it was not written by mpcsmc identify."),
) -> None:
    """Identify J, b, K, R, L, friction and a constant load from a log; intervals, fit %, residual tests."""
    cols = lib.parse_columns(columns)
    scales = lib.parse_scales(scale)
    fixes = parse_fixes(fix)
    free_list = parse_name_list(free, "--free") if free else None
    base_sc = lib.load_scenario(base or "paper")
    if out is not None:
        lib.check_output_file(out, "identify", force)
        lib.check_sidecar(lib.sidecar_path(out), force)
    data = lib.read_log(log, cols, scales)
    result = lib.identify(data, free_list, fixes, lib.base_values(base_sc) if base else None, refine=refine,
                          cutoff=cutoff)
    if validate is not None:
        vlog = lib.read_log(validate, dict(data.columns), scales)
        result = lib.with_validation(result, lib.validation_fit(result, vlog, lib.plan(vlog, list(result.parameters),
                                                                                       {}, True)))
    if out is not None:
        sc = lib.identified_scenario(base_sc, result, scenario_name=out.stem)
        text = lib.scenario_text(sc, result, ["mpcsmc", *sys.argv[1:]])
        lib.write_sidecar(lib.sidecar_path(out), result, force)  # the report's identification section reads it
        lib.write_file_atomic(out, text, "identify", force)
    for w in result.warnings:
        print(f"mpcsmc: warning: {w}", file=sys.stderr)
    if as_json:
        payload = result.to_json()
        payload["out"] = None if out is None else str(out)
        sys.stdout.write(lib.dumps_json(payload))
        return
    _print(result, out)


def _print(result, out) -> None:
    Console, Table = lib.Console, lib.Table
    console = Console()
    d = result.data
    console.print(f"{d.file}: {d.samples} samples, Ts = {d.Ts:g} s, sha256 {d.sha256[:16]}...; "
                  f"estimates from {result.method.estimates_from}", highlight=False)
    table = Table(title="estimates (95 % interval)")
    for c in ("parameter", "value", "std", "ci95 low", "ci95 high"):
        table.add_column(c, justify="left" if c == "parameter" else "right")
    for k, e in result.parameters.items():
        table.add_row(k, f"{e.value:.6g}", f"{e.std:.3g}", f"{e.ci95[0]:.6g}", f"{e.ci95[1]:.6g}")
    console.print(table)
    if "disturbance.offset" in result.parameters:
        console.print("disturbance.offset is added to the motor torque (d): a load opposing +omega is negative; "
                      "the robotics model tau = ... + OF has OF = -offset", highlight=False)
    for pair in result.correlation.flagged:
        console.print(f"correlated: {pair.a} / {pair.b} rho = {pair.rho:.3f}", highlight=False)
    fits = ", ".join(f"{s} {('n/a' if v is None else f'{v:.1f} %')}" for s, v in result.fit.estimation.items())
    console.print(f"fit (estimation): {fits}", highlight=False)
    if result.fit.validation is not None:
        fits = ", ".join(f"{s} {('n/a' if v is None else f'{v:.1f} %')}" for s, v in result.fit.validation.items())
        console.print(f"fit (validation): {fits}", highlight=False)
    rt = result.residual_tests
    console.print(f"residual tests ({rt.equation} equation, N = {rt.N}, band ±{rt.band:.3g}): "
                  f"autocorrelation {rt.autocorrelation_outside}/{rt.lags} lags outside"
                  f" ({'white' if rt.white else 'not white'}), input cross-correlation "
                  f"{rt.cross_correlation_outside}/{2 * rt.lags + 1} outside", highlight=False)
    console.print("residual std: " + ", ".join(f"{k} {v:.4g}" for k, v in result.residual_std.items()),
                  highlight=False)
    if out is not None:
        console.print(f"saved to {out}", highlight=False)
