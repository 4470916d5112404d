"""``mpcsmc simulate``: one closed-loop run."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from mpcsmc_cli.cli.common import SCENARIO_HELP, SET_HELP, app, handle_errors, load, progress_bar


@app.command()
@handle_errors
def simulate(
    scenario: str = typer.Argument("paper", help=SCENARIO_HELP),
    controller: str = typer.Option("hybrid", "--controller", "-c", help="hybrid, mpc, smc, pid or open-loop."),
    set_: Optional[list[str]] = typer.Option(None, "--set", help=SET_HELP),
    seed: Optional[int] = typer.Option(None, "--seed", help="Disturbance noise seed (default: disturbance.seed)."),
    out: Optional[Path] = typer.Option(None, "--out", help="Save trajectory.csv, metrics.json, scenario.toml, provenance."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Run a scenario with one controller and print its metrics."""
    if seed is not None and seed < 0:
        from mpcsmc_cli.errors import InputError

        raise InputError("--seed", "seed", seed, "must be >= 0")
    sc = load(scenario, set_)  # pure Python: a bad scenario is reported before numpy/scipy load
    from mpcsmc_cli.controllers import make_controller

    make_controller(controller)  # validates the name before any work
    from mpcsmc_cli.results import check_output_destination, dumps_json, save_result

    if out is not None:
        check_output_destination(out)  # refuse a bad --out before the run, not after it
    from mpcsmc_cli.simulation import simulate as run

    with progress_bar(f"{sc.name} / {controller}", enabled=sc.n_steps >= 20000) as bar:
        task = bar.add_task(f"{sc.name} / {controller}", total=sc.n_steps)
        result = run(sc, controller, seed=seed, overrides=list(set_ or []),
                     progress=lambda k, n: bar.update(task, completed=k))
    if out is not None:
        save_result(result, out, argv=sys.argv)
    if as_json:
        payload = {
            "scenario": result.scenario_name,
            "controller": result.controller,
            "seed": result.seed,
            "options": result.readings,
            "overrides": result.overrides,
            "status": result.status,
            "message": result.message,
            "metrics": result.metrics,
            "timing": {"loop_s": result.timing["loop_s"], "mpc_solve_us": result.timing["mpc_solve_us"]},
        }
        sys.stdout.write(dumps_json(payload))
    else:
        from mpcsmc_cli.specs import evaluate_specs

        print_result_table(result, out, evaluate_specs(sc.specs, result.metrics, result.status))
    if result.status != "ok":
        print(f"mpcsmc: warning: {result.message}", file=sys.stderr)


def print_result_table(result, out: Path | None, specs: list | None = None) -> None:
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    from mpcsmc_cli.metrics import metric_labels, step_metric_labels
    from mpcsmc_cli.tracking import unit as quantity_unit

    console = Console()
    unit = quantity_unit(result.readings.get("reference.quantity", "position"))
    labels = metric_labels(unit)
    table = Table(title=f"{result.scenario_name}: {result.controller} (seed {result.seed})")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for name, value in result.metrics.items():
        if not isinstance(value, dict):
            table.add_row(escape(labels.get(name, name)), f"{value:.6g}")
    console.print(table)
    step = result.metrics.get("step")
    if isinstance(step, dict):
        table = Table(title="step response (python-control step_info definitions; times from the step instant)")
        table.add_column("figure")
        table.add_column("value", justify="right")
        for name, label in step_metric_labels(unit).items():
            v = step.get(name)
            table.add_row(escape(label), "—" if v is None or v != v else f"{v:.6g}")
        console.print(table)
    if specs is not None and specs:
        from mpcsmc_cli.specs import format_spec_rows

        console.print(escape("specs: " + format_spec_rows(specs)))
    readings = Table(title="readings of the paper used")
    readings.add_column("option")
    readings.add_column("value")
    for k, v in result.readings.items():
        readings.add_row(k, v)
    console.print(readings)
    t = result.timing
    line = f"closed loop: {t['loop_s'] * 1e3:.1f} ms"
    if t.get("mpc_solve_us"):
        s = t["mpc_solve_us"]
        line += f"; MPC solve median {s['median']:.1f} µs, p99 {s['p99']:.1f} µs, max {s['max']:.1f} µs"
    console.print(line)
    if out is not None:
        console.print(f"saved to {out}")
