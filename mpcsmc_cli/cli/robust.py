"""``mpcsmc robust``: the controllers across the plants the scenario's ``[uncertainty]`` allows.

The numerics live in :mod:`mpcsmc_cli.robust` and :mod:`mpcsmc_cli.runner`;
this module parses, calls them and prints (a rich table, or ``--json``).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from mpcsmc_cli.cli import deferred as lib
from mpcsmc_cli.cli.common import SCENARIO_HELP, SET_HELP, app, handle_errors, load, progress_bar
from mpcsmc_cli.cli.options import parse_name_list


@app.command()
@handle_errors
def robust(
    scenario: str = typer.Argument("servo-uncertain", help=SCENARIO_HELP + " It needs an [uncertainty] section."),
    samples: int = typer.Option(64, "--samples", "-n", help="Number of sampled plants (corners: 2^p; "
                                "sobol: rounded down to N (p + 2))."),
    controllers: str = typer.Option("hybrid,mpc,smc,pid,open-loop", "--controllers", help="Comma-separated controllers."),
    method: str = typer.Option("lhs", "--method", help="Sampling: lhs (Latin hypercube), sobol (with Sobol indices), "
                               "mc (plain Monte Carlo), corners (all 2^p corners)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the sampling (the noise seed is disturbance.seed)."),
    jobs: Optional[int] = typer.Option(None, "--jobs", "-j", help="Local worker processes (default: the number of cores)."),
    scheduler_address: Optional[str] = typer.Option(
        None, "--scheduler-address", help="Run on an existing Dask cluster, e.g. tcp://host:8786 "
        "(default: $DASK_SCHEDULER_ADDRESS; unset: local)."),
    spec: Optional[list[str]] = typer.Option(None, "--spec", help="A requirement METRIC<=VALUE, e.g. ISE<=1.2 "
                                             "(repeatable; all must hold; default: the scenario's [specs])."),
    worst_evals: int = typer.Option(40, "--worst-evals", help="Closed-loop runs per controller for the local "
                                    "worst-case search from the two worst samples (0: none)."),
    set_: Optional[list[str]] = typer.Option(None, "--set", help=SET_HELP),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    out: Optional[Path] = typer.Option(None, "--out", help="Save robust.json, scenario.toml and provenance.json here."),
    force: bool = typer.Option(False, "--force", help="Replace --out even if it is a non-empty folder that is "
                               "not an earlier output of this command."),
) -> None:
    """Robustness: metric distributions, spec probability, worst case, sensitivity, linear stability."""
    names = lib.check_controllers(parse_name_list(controllers))
    specs = [lib.parse_spec(s) for s in (spec or [])]
    n_jobs = lib.check_jobs(jobs)
    address = lib.scheduler_address(scheduler_address)
    sc = load(scenario, set_)
    if out is not None:
        lib.check_output_destination(out, "robust", force)  # refuse a bad --out before the runs
    label = f"{sc.name}: {len(names)} controllers x {samples} samples" + (f" on {address}" if address else "")
    with progress_bar() as bar:
        task = bar.add_task(label, total=None)
        study = lib.run_robust(sc, samples=samples, controllers=names, method=method, seed=seed, jobs=n_jobs,
                             address=address, specs=specs, worst_evals=worst_evals,
                             progress=lambda done, total: bar.update(task, completed=done, total=total))
    if out is not None:
        lib.save_robust(study, sc, out, argv=sys.argv, force=force)
    if as_json:
        sys.stdout.write(lib.dumps_json(study.to_json()))
    else:
        print_robust(study, out)


def _num(v) -> str:
    return "-" if v is None else f"{v:.4g}"


def print_robust(payload, out: Path | None) -> None:
    """The study (:class:`~mpcsmc_cli.robust.RobustStudy`) as rich tables on stdout."""
    Console, Table, escape = lib.Console, lib.Table, lib.escape

    console = Console()
    params = payload.parameters
    console.print(f"[bold]{escape(payload.scenario)}[/bold]: {payload.samples} plants ({payload.method}, seed "
                  f"{payload.seed}), noise seed {payload.noise_seed}; "
                  + ", ".join(f"{k} in [{v.low:.4g}, {v.high:.4g}]" for k, v in params.items()),
                  highlight=False)
    obj = payload.objective
    table = Table(title=f"{obj} over the samples (div.: diverged samples; '-': not meaningful, a diverged sample "
                        "reached it, or not defined (a step figure without a step experiment); spec: samples "
                        "meeting it (n/a: no spec applies); stable: linear part stabilises the sampled plant; "
                        "search: worst found by the local search from the worst samples)")
    for col in ("controller", "div.", "p50", "p95", "max", "spec", "stable", "search"):
        table.add_column(col, justify="left" if col == "controller" else "right", no_wrap=True)
    for r in payload.rows:
        m = r.metrics[obj]
        search = r.worst_search
        table.add_row(
            r.controller, str(r.diverged), _num(m.p50), _num(m.p95), _num(m.max),
            ("n/a" if payload.specs else "-") if r.spec_probability is None
            else f"{100 * r.spec_probability:.0f} %",
            "n/a" if r.stable_fraction is None else f"{100 * r.stable_fraction:.0f} %",
            "diverged" if search.diverged else _num(search.value),
        )
    console.print(table)
    sens = Table(title=f"sensitivity: Spearman rank correlation with {obj}")
    sens.add_column("controller")
    for k in params:
        sens.add_column(k, justify="right")
    for c, rho in payload.sensitivity.items():
        sens.add_row(c, *(_num(rho[k]) for k in params))
    console.print(sens)
    if payload.sobol_note:
        console.print(payload.sobol_note, highlight=False)
    elif payload.sobol_indices:
        sob = Table(title=f"Sobol indices of {obj} (SALib): first order S1 / total ST, ± 95 % confidence")
        sob.add_column("controller")
        for k in params:
            sob.add_column(k, justify="right")
        for c, idx in payload.sobol_indices.items():
            if idx is None:
                sob.add_row(c, *("-" for _ in params))  # a sample diverged: no finite estimator
            else:
                sob.add_row(c, *(f"{idx[k].S1:.2f} ± {idx[k].S1_conf:.2f} / {idx[k].ST:.2f} ± "
                                 f"{idx[k].ST_conf:.2f}" for k in params))
        console.print(sob)
    for r in payload.rows:
        s = r.worst_search
        where = ", ".join(f"{k}={v:.4g}" for k, v in s.parameters.items())
        console.print(f"- {r.controller}: worst sample #{r.worst.sample}"
                      f"{' (diverged)' if r.worst.diverged else ''}; worst plant found {where} ({obj} "
                      f"{'diverged' if s.diverged else _num(s.value)}, {s.evaluations} runs of search)",
                      highlight=False)
    if payload.specs:
        console.print("spec: " + " and ".join(payload.specs), highlight=False)
    if out is not None:
        console.print(f"saved to {escape(str(out))}", highlight=False)
