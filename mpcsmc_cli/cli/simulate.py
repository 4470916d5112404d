"""``mpcsmc simulate``: one closed-loop run."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Optional

import typer

from mpcsmc_cli.cli import deferred as lib
from mpcsmc_cli.cli.common import SCENARIO_HELP, SET_HELP, app, handle_errors, load, progress_bar
from mpcsmc_cli.errors import EXIT_DIVERGED, InputError


@app.command()
@handle_errors
def simulate(
    scenario: str = typer.Argument("paper", help=SCENARIO_HELP),
    controller: str = typer.Option("hybrid", "--controller", "-c", help="hybrid, mpc, smc, pid, open-loop; beyond the paper: nmpc, dsmc."),
    set_: Optional[list[str]] = typer.Option(None, "--set", help=SET_HELP),
    seed: Optional[int] = typer.Option(None, "--seed", help="Disturbance noise seed (default: disturbance.seed)."),
    out: Optional[Path] = typer.Option(None, "--out", help="Save trajectory.csv, metrics.json, scenario.toml, provenance."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    force: bool = typer.Option(False, "--force", help="Replace --out even if it is a non-empty folder that is "
                               "not an earlier output of this command."),
) -> None:
    """Run a scenario with one controller and print its metrics."""
    if seed is not None and not 0 <= seed <= 2**63 - 1:
        raise InputError("--seed", "seed", seed, "must be >= 0 and <= 2^63 - 1")
    sc = load(scenario, set_)  # pure Python: a bad scenario is reported before numpy/scipy load
    lib.make_controller(controller)  # validates the name before any work
    if out is not None:
        lib.check_output_destination(out, "simulate", force)  # refuse a bad --out before the run, not after it
    with progress_bar(enabled=sc.n_steps >= 20000) as bar:
        task = bar.add_task(f"{sc.name} / {controller}", total=sc.n_steps)
        result = lib.simulate(sc, controller, seed=seed, overrides=list(set_ or []),
                     progress=lambda k, n: bar.update(task, completed=k))
    if out is not None:
        lib.save_result(result, out, argv=sys.argv, force=force)
    if as_json:
        from mpcsmc_cli.run_report import SimulateReport  # (pydantic: loaded only when a run is printed)

        sys.stdout.write(lib.dumps_json(SimulateReport.of(result).to_json()))
    else:
        print_result_table(result, out, lib.evaluate_specs(sc.specs, result.metrics, result.status))
    unsettled = lib.unsettled_step_warning([result])
    if unsettled:
        print(f"mpcsmc: warning: {unsettled}", file=sys.stderr)
    fallbacks = result.metrics.get("mpc_fallbacks") or 0
    if fallbacks:
        statuses = ", ".join(f"{status} x {n}" for status, n in result.solver_failures.items())
        backup = ("the previous plan, shifted (u = 0 once it ran out)" if result.controller == "nmpc"
                  else "the previous plan or the SMC")
        print(f"mpcsmc: warning: {fallbacks:.0f} of {len(result.trajectory['t'])} MPC solves failed "
              f"({statuses or 'reason not recorded'}); those samples used {backup}", file=sys.stderr)
    if result.status != "ok":
        print(f"mpcsmc: warning: {result.status}: {result.message}", file=sys.stderr)
        raise typer.Exit(EXIT_DIVERGED)


def print_result_table(result, out: Path | None, specs: list | None = None) -> None:
    Console, Table, escape = lib.Console, lib.Table, lib.escape
    console = Console()
    unit = lib.quantity_unit(result.readings.get("reference.quantity", "position"))
    labels = lib.metric_labels(unit)
    ok = result.status == "ok"
    title = f"{escape(result.scenario_name)}: {result.controller} (seed {result.seed})"
    if not ok:
        title += f" [bold red]{result.status.upper()}: metrics not meaningful[/bold red]"
    table = Table(title=title)
    table.add_column("metric")
    table.add_column("value", justify="right")
    for name, value in result.metrics.items():
        if not isinstance(value, dict):
            cell = f"{value:.6g}" if math.isfinite(value) else ("—" if ok else result.status)
            table.add_row(escape(labels.get(name, name)), cell)
    console.print(table)
    if not ok:
        console.print(f"[bold red]{result.status}[/bold red]: {escape(result.message)}", highlight=False)
    step = result.metrics.get("step")
    if isinstance(step, dict):
        table = Table(title="step response (python-control step_info definitions; times from the step instant)")
        table.add_column("figure")
        table.add_column("value", justify="right")
        for name, label in lib.step_metric_labels(unit).items():
            v = step.get(name)
            table.add_row(escape(label), "—" if v is None or v != v else f"{v:.6g}")
        console.print(table)
    if specs is not None and specs:
        console.print(escape("specs: " + lib.format_spec_rows(specs)))
    readings = Table(title="readings of the paper used")
    readings.add_column("option")
    readings.add_column("value")
    for k, v in result.readings.items():
        readings.add_row(escape(k), escape(str(v)))
    console.print(readings)
    from mpcsmc_cli.run_report import RunTiming

    t = RunTiming.of(result.timing)
    line = f"closed loop: {t.loop_s * 1e3:.1f} ms"
    if t.mpc_solve_us:
        s = t.mpc_solve_us
        line += f"; MPC solve median {s.median:.1f} µs, p99 {s.p99:.1f} µs, max {s.max:.1f} µs"
        if s.steady_max is not None:
            line += (f" (first, cold: {s.first:.1f} µs; after it: median {s.steady_median:.1f} µs, "
                     f"p99 {s.steady_p99:.1f} µs, max {s.steady_max:.1f} µs)")
        if t.mpc_backend:
            line += f"; solved by {t.mpc_backend}"
    elif t.controller_step_us:
        s = t.controller_step_us
        line += f"; controller step median {s.median:.1f} µs, max {s.max:.1f} µs (first, cold: {s.first:.1f} µs)"
    console.print(line)
    if out is not None:
        console.print(f"saved to {escape(str(out))}", highlight=False)
