"""``mpcsmc tune``: tune a controller's parameters; write a scenario that reproduces the result."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from mpcsmc_cli.cli import deferred as lib
from mpcsmc_cli.cli.common import SCENARIO_HELP, SET_HELP, app, handle_errors, load, progress_bar
from mpcsmc_cli.cli.options import parse_name_list
from mpcsmc_cli.errors import EXIT_DIVERGED, InputError


@app.command()
@handle_errors
def tune(
    scenario: str = typer.Argument("paper", help=SCENARIO_HELP),
    controller: str = typer.Option("pid", "--controller", "-c", help="pid, hybrid, smc, mpc, nmpc or dsmc."),
    params: Optional[str] = typer.Option(None, "--params", help="Comma-separated parameters, e.g. pid.kp,pid.ki "
                                         "(default: the controller's; see mpcsmc_cli/tune.py for the bounds)."),
    objective: str = typer.Option("ISE", "--objective", help="ISE, IAE or ITAE, averaged over the seeds."),
    seeds: Optional[str] = typer.Option(None, "--seeds", help="Comma-separated disturbance seeds "
                                        "(default: disturbance.seed)."),
    budget: Optional[int] = typer.Option(None, "--budget", help="Closed-loop evaluations (each over every seed); "
                                         "default per controller: pid 600, smc/dsmc 300, mpc/hybrid 150, nmpc 40."),
    opt_seed: int = typer.Option(0, "--optimizer-seed", help="Seed of the optimiser."),
    set_: Optional[list[str]] = typer.Option(None, "--set", help=SET_HELP),
    out: Optional[Path] = typer.Option(None, "--out", help="Write the tuned scenario (TOML) here."),
    force: bool = typer.Option(False, "--force", help="Replace --out even if it is a file that an earlier "
                               "mpcsmc tune did not write."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Tune a controller for the objective over seeds (differential evolution, seeded)."""
    sc = load(scenario, set_)
    seed_values = [sc.disturbance.seed]
    if seeds is not None:
        try:
            seed_values = [int(s) for s in parse_name_list(seeds, "--seeds")]
        except ValueError:
            raise InputError("--seeds", "seeds", seeds, "expected comma-separated integers, e.g. 0,1,2") from None
        seed_values = lib.check_seeds(seed_values, "--seeds")
    if not 0 <= opt_seed < 2**32:  # checked again by tune(); here before the scenario's first run
        raise InputError("--optimizer-seed", "optimizer-seed", opt_seed, "must be an integer between 0 and 2^32 - 1")
    if budget is not None:
        lib.check_budget(budget)
    if objective not in ("ISE", "IAE", "ITAE"):
        raise InputError("--objective", "objective", objective, "must be one of ISE, IAE, ITAE")
    names = parse_name_list(params, "--params") if params else None
    lib.resolve_parameters(controller, names, sc.reference.quantity)  # validate before any work
    if out is not None:
        lib.check_output_file(out, "tune", force)
    budget = lib.default_budget(controller) if budget is None else budget
    with progress_bar() as bar:
        task = bar.add_task(f"tune {sc.name} / {controller}", total=budget)
        result = lib.tune(sc, controller, params=names, objective=objective, seeds=seed_values, budget=budget,
                     seed=opt_seed, progress=lambda n, total, best: bar.update(
                         task, completed=n, description=f"tune {controller}: best J {best:.6g}"))
    if out is not None:
        lib.write_file_atomic(out, result.scenario_toml, "tune", force)
        result = result.model_copy(update={"out": str(out)})
    if as_json:
        sys.stdout.write(lib.dumps_json(result.to_json()))
        _warn_bound_hits(result)
        _exit_if_diverged(result)
        return
    Console, Table, escape = lib.Console, lib.Table, lib.escape
    table = Table(title=f"{escape(sc.name)}: {controller} tuned for mean {objective} over seeds "
                        f"{','.join(map(str, seed_values))} ({result.evaluations} evaluations)")
    table.add_column("parameter")
    table.add_column("start", justify="right")
    table.add_column("tuned", justify="right")
    table.add_column("bounds", justify="right")
    start = result.start
    for name, value in result.params.items():
        lo, hi = result.bounds[name]
        start_v, given = start.params[name], start.scenario_params[name]
        shown = f"{start_v:.6g}" if start_v == given else f"{start_v:.6g} (clipped from {given:.6g})"
        table.add_row(name, shown, f"{value:.6g}", f"[{lo:g}, {hi:g}]")
    table.add_row(objective, _value(start.objective, start.status),
                  _value(result.objective.value, result.status), "")
    table.add_row("J (penalised)", _value(start.penalised, start.status),
                  _value(result.penalised, result.status), "")
    Console().print(table)
    _warn_bound_hits(result)
    if out is not None:
        print(f"tuned scenario written to {out}")
    _exit_if_diverged(result)


def _warn_bound_hits(result) -> None:
    """One warning line per tuned parameter that ended at a bound of its search range
    (``result``: a :class:`~mpcsmc_cli.tune.TuneResult`)."""
    for name, side in result.at_bound.items():
        lo, hi = result.bounds[name]
        print(f"mpcsmc: warning: {name} = {result.params[name]:.6g} ended at the {side} bound of its range "
              f"[{lo:g}, {hi:g}]: the optimum may lie beyond it", file=sys.stderr)


def _value(v, status: str) -> str:
    """A tuning figure, or ``diverged`` when its runs diverged (never the internal penalty 1e30)."""
    return "diverged" if status != "ok" or v is None else f"{v:.6g}"


def _exit_if_diverged(result) -> None:
    """Every point tune evaluated diverged: say so and exit 3, as ``simulate`` does for a diverged run."""
    if result.status != "ok":
        print(f"mpcsmc: warning: diverged: every one of the {result.evaluations} evaluated parameter sets "
              "diverged on some seed; the result is not a tuning", file=sys.stderr)
        raise typer.Exit(EXIT_DIVERGED)
