"""``mpcsmc export`` (a controller as embedded C) and ``mpcsmc verify`` (an export folder in the closed loop)."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Optional

import typer

from mpcsmc_cli.cli import deferred as lib
from mpcsmc_cli.cli.common import SCENARIO_HELP, SET_HELP, app, handle_errors, load
from mpcsmc_cli.errors import InputError


def _fmt(v, spec: str = ".3g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return format(v, spec)


def print_verification(v) -> None:
    """The verification as a short plain-text table (stdout)."""
    ips = v.instructions_per_step
    lines = [
        f"{v.controller} ({v.precision}) on {v.scenario}, seed {v.seed}, {v.steps} samples; reference: "
        f"{v.python_reference}",
        f"  max |du| C vs Python        {_fmt(v.max_abs_du)} V",
        f"  max relative metric diff    {_fmt(v.max_rel_metric_diff)}",
        f"  ISE change (C vs Python)    {_fmt(v.ise_change)}",
        f"  |u| <= u_max held           {'yes' if v.u_within_u_max else 'NO'}",
        f"  QP fallbacks python / C     {_fmt(v.fallbacks.python, '.0f')} / {_fmt(v.fallbacks.c, '.0f')}",
        f"  QP iterations, most/sample  {_fmt(v.qp_iterations_max, 'd')}",
        "  instructions per step       " + (f"median {ips.median:.0f}, max {ips.max}" if ips else "not measured"),
        f"  object text/data/bss        {_fmt(v.text_bytes, 'd')} / {_fmt(v.data_bytes, 'd')} / {_fmt(v.bss_bytes, 'd')} B",
        f"  stack (upper bound)         {_fmt(v.stack_bytes, 'd')} B; state {v.state_bytes} B",
        f"  forbidden symbols           {', '.join(v.forbidden_symbols) if v.forbidden_symbols else 'none'}",
        "  fits Ts                     " + ("n/a (no [implementation] target_mhz)" if v.fits_Ts is None else
                                          f"{'yes' if v.fits_Ts else 'NO'}: worst step {v.worst_step_s * 1e6:.3g} us "
                                          f"at {v.target_mhz:g} MHz x {v.ipc:g} IPC, Ts = {v.Ts * 1e6:.4g} us"),
        f"  compiler                    {v.compiler}",
    ]
    if v.within_tolerance is not None:
        lines.append(f"  double precision match      {'within' if v.within_tolerance else 'NOT within'} 1e-9")
    for note in v.notes:
        lines.append(f"  note: {note}")
    sys.stdout.write("\n".join(lines) + "\n")


@app.command("export")
@handle_errors
def export(
    scenario: str = typer.Argument("paper", help=SCENARIO_HELP),
    controller: str = typer.Option(..., "--controller", "-c", help="pid, smc, dsmc, mpc or hybrid."),
    precision: str = typer.Option("double", "--precision", help="The C real type: double or float."),
    out: Path = typer.Option(..., "--out", help="The export folder to write."),
    set_: Optional[list[str]] = typer.Option(None, "--set", help=SET_HELP),
    force: bool = typer.Option(False, "--force", help="Replace --out even if it is a non-empty folder that is not "
                               "an earlier output of mpcsmc export."),
    verify: bool = typer.Option(False, "--verify", help="Compile, run in the closed loop against the Python "
                                "controller and count the cost; writes verification.json."),
    qp_max_iter: int = typer.Option(8, "--qp-max-iter", help="MPC: primal-dual active-set iterations before the "
                                    "primal active-set method (the product's: 8)."),
    qp_max_primal: int = typer.Option(200, "--qp-max-primal", help="MPC: primal active-set iterations before the "
                                      "sample counts as a failed solve (the product's: 200)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Write a controller of a scenario as embedded C99 (header, source, README), optionally verified."""
    if controller not in lib.EXPORTABLE:
        raise InputError("--controller", "controller", controller,
                         "not exportable; one of " + ", ".join(lib.EXPORTABLE))
    if precision not in lib.PRECISIONS:
        raise InputError("--precision", "precision", precision, "one of double, float")
    for name, v in (("--qp-max-iter", qp_max_iter), ("--qp-max-primal", qp_max_primal)):
        if not 1 <= v <= 100000:
            raise InputError(name, None, v, "must be between 1 and 100000")
    sc = load(scenario, set_)
    spec = lib.ExportSpec(controller, precision, qp_max_iter, qp_max_primal)
    result = lib.export_folder(sc, spec, out, force=force, verify=verify)
    if as_json:
        payload = result.to_json() if result is not None else {
            "controller": controller, "precision": precision, "out": str(out),
            "files": ["mpcsmc_controller.h", "mpcsmc_controller.c", "README.md", "scenario.toml", "export.json"]}
        sys.stdout.write(lib.dumps_json(payload))
        return
    print(f"wrote {out}: mpcsmc_controller.h, mpcsmc_controller.c, README.md ({controller}, {precision})")
    if result is not None:
        print_verification(result)


@app.command("verify")
@handle_errors
def verify(
    folder: Path = typer.Argument(..., help="An export folder written by mpcsmc export."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Compile an export folder, run it in the closed loop against the Python controller, count its cost."""
    if not folder.is_dir():
        raise InputError(str(folder), None, None, "is not a folder")
    result = lib.verify_folder(folder)
    if as_json:
        sys.stdout.write(lib.dumps_json(result.to_json()))
    else:
        print_verification(result)
