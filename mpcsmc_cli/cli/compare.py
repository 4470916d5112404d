"""``mpcsmc compare``: controllers side by side over seeds, against a baseline and the paper.

The numerics live in :mod:`mpcsmc_cli.comparison`; this module parses, calls
it and prints (a rich table, or ``--json``).
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from mpcsmc_cli.cli import deferred as lib
from mpcsmc_cli.cli.common import (
    SCENARIO_HELP, SET_HELP, app, handle_errors, load, note_long_bound, progress_bar, stage_progress,
)
from mpcsmc_cli.cli.options import parse_name_list, seeds_from_options, tuned_variants
from mpcsmc_cli.labels import SHORT_LABELS
from mpcsmc_cli.stats import DEFAULT_SEEDS


@app.command()
@handle_errors
def compare(
    scenario: str = typer.Argument("paper", help=SCENARIO_HELP),
    baseline: str = typer.Option("pid", "--baseline", "-b", help="Controller the relative changes are against."),
    controllers: str = typer.Option(
        "hybrid,mpc,smc,pid,open-loop", "--controllers",
        help="Comma-separated controllers; the baseline and open-loop are always added. "
        "Beyond the paper's (opt-in): nmpc, dsmc.",
    ),
    tuned: Optional[list[str]] = typer.Option(
        None, "--tuned", help="CONTROLLER=FILE: also compare CONTROLLER on a scenario written by "
        "`mpcsmc tune --out FILE` (row CONTROLLER-tuned); repeatable.",
    ),
    seeds: Optional[int] = typer.Option(
        None, "--seeds", help=f"Number of seeds N: runs seeds 0..N-1 (default {DEFAULT_SEEDS}). "
        "Seed s gives every controller the same disturbance noise.",
    ),
    seed_list: Optional[str] = typer.Option(None, "--seed-list", help="Explicit seeds, e.g. 1,2,3 (instead of --seeds)."),
    set_: Optional[list[str]] = typer.Option(None, "--set", help=SET_HELP),
    jobs: Optional[int] = typer.Option(None, "--jobs", "-j", help="Worker processes (default: the number of cores)."),
    no_bound: bool = typer.Option(False, "--no-bound", help="Skip the preview-optimal bound (no bound ratios)."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
    out: Optional[Path] = typer.Option(None, "--out", help="Save the comparison and every run to this folder."),
    scheduler_address: Optional[str] = typer.Option(
        None, "--scheduler-address", help="Run on an existing Dask cluster, e.g. tcp://host:8786 "
        "(default: $DASK_SCHEDULER_ADDRESS; unset: local processes)."),
    force: bool = typer.Option(False, "--force", help="Replace --out even if it is a non-empty folder that is "
                               "not an earlier output of this command."),
) -> None:
    """Compare controllers over seeds: mean, 95 % CI, change vs baseline, winners, the paper's table."""
    names = lib.resolve_controllers(parse_name_list(controllers), baseline)  # validate before any work
    seed_values = seeds_from_options(seeds, seed_list, default=DEFAULT_SEEDS)
    n_jobs = lib.check_jobs(jobs)
    address = lib.scheduler_address(scheduler_address)
    sc = load(scenario, set_)
    variants = tuned_variants(sc, tuned or [])
    for label in variants:
        if label not in names:
            names.insert(len(names) - 1 if names[-1] == "open-loop" else len(names), label)
    with progress_bar() as bar:
        # a saved comparison carries its analysis, so `report --from` renders every figure
        # without re-simulating; its bound is the comparison's (computed once)
        show = stage_progress(bar, {"simulate": f"{sc.name}: {len(names)} controllers x {len(seed_values)} seeds"})

        def progress(stage: str, done: int, total: int) -> None:
            if stage != "analyze":  # the analysis shows its own stages (bound, short simulation)
                show(stage, done, total)

        study = lib.compare_study(
            sc, names, baseline, seed_values, variants=variants, overrides=list(set_ or []), jobs=n_jobs,
            address=address, bound=not no_bound, analyse=out is not None, dest=out, argv=sys.argv, force=force,
            announce=note_long_bound, progress=progress,
        )
    payload = study.comparison
    if as_json:
        sys.stdout.write(lib.dumps_json(payload.to_json()))
    else:
        print_comparison(payload, out)
    if payload.bound_note.startswith("preview-optimal bound failed"):
        print(f"mpcsmc: warning: {payload.bound_note}", file=sys.stderr)
    for flag in payload.flags:
        if flag.kind == "diverged":
            print(f"mpcsmc: warning: {flag.controller} seed {flag.seed} diverged: {flag.detail}",
                  file=sys.stderr)
    unsettled = lib.unsettled_step_warning([r for runs in payload.runs.values() for r in runs])
    if unsettled:
        print(f"mpcsmc: warning: {unsettled}", file=sys.stderr)
    if payload.mpc_fallbacks:
        statuses = ", ".join(f"{status} x {n}" for status, n in sorted(payload.solver_failures.items()))
        print(f"mpcsmc: warning: {payload.mpc_fallbacks} MPC solves failed over all runs ({statuses}); those samples used "
              "the previous plan or the SMC (see the fallbacks column)", file=sys.stderr)


def _num(v) -> str:
    return "-" if v is None else f"{v:.4g}"


def _mean_ci(m) -> str:
    """A :class:`~mpcsmc_cli.results.MetricStats` as mean ± half-width."""
    if m.mean is None:
        return "-"
    if m.ci95 is None:
        return _num(m.mean)
    return f"{m.mean:.4g} ± {_half(m.ci95)}"


def _half(ci) -> str:
    """Half-width of an interval to two significant digits, without an exponent."""
    return f"{float(f'{0.5 * (ci[1] - ci[0]):.2g}'):g}"


def _pct(v, ci=None) -> str:
    if v is None:
        return "-"
    if ci is None:
        return f"{v:+.1f} %"
    return f"{v:+.1f} ± {_half(ci)} %"


def print_comparison(payload, out: Path | None) -> None:
    """The comparison (:class:`~mpcsmc_cli.results.Comparison`) as rich tables on stdout."""
    Console, Table, escape = lib.Console, lib.Table, lib.escape
    console = Console()
    seeds = list(payload.seeds)
    if len(seeds) == 1:
        seed_text = f"seed ({seeds[0]}; no CI with one seed)"
    elif seeds == list(range(seeds[0], seeds[-1] + 1)):
        seed_text = f"seeds ({seeds[0]}..{seeds[-1]})"
    else:
        seed_text = "seeds (" + ",".join(map(str, seeds)) + ")"
    rows = {r.controller: r for r in payload.rows}
    winners = payload.winners
    console.print(f"[bold]{escape(payload.scenario)}[/bold]: {len(rows)} controller(s), {len(seeds)} {seed_text} "
                  f"(same disturbance per seed); mean ± 95 % CI half-width; * clear best (lower is better, its paired "
                  f"95 % CI against every other excludes 0; none in a tie)",
                  highlight=False)
    for title, names in (("tracking", lib.HEADLINE_TRACKING_METRICS),
                         ("control effort", lib.HEADLINE_EFFORT_METRICS + ("mpc_fallbacks",))):
        table = Table(title=title)
        table.add_column("controller")
        for name in names:
            table.add_column(SHORT_LABELS[name], justify="right")
        for c, row in rows.items():
            cells = []
            for name in names:
                cell = _mean_ci(row.metrics[name])
                if row.diverged_seeds and row.metrics[name].mean is None:
                    # not a number: the mean over seeds some of which did not complete
                    cell = f"[red]{row.status} {len(row.diverged_seeds)}/{len(seeds)}[/red]"
                cells.append(f"[bold]{cell} *[/bold]" if c in winners.get(name, ()) else cell)
            table.add_row(c + (" (baseline)" if c == payload.baseline else ""), *cells)
        console.print(table)

    rel_names = ("ISE", "IAE", "ITAE", "int_u2")
    rel = Table(title=f"change against {payload.baseline}: 100 (c - b)/b of the means ± paired 95 % CI")
    rel.add_column("controller")
    for name in rel_names:
        rel.add_column(SHORT_LABELS[name], justify="right")
    for c in rows:
        if c == payload.baseline:
            continue
        cells = [_pct(payload.relative[c][n], payload.relative_ci95[c][n]) for n in rel_names]
        if c == "open-loop":  # the unpowered motor's effort: zero by construction, its change not meaningful
            cells = ["n/a" if payload.relative[c][n] is None and n not in payload.tracking_metrics else v
                     for v, n in zip(cells, rel_names)]
        if rows[c].diverged_seeds:
            cells = [f"[red]{rows[c].status}[/red]" if v == "-" else v for v in cells]
        rel.add_row(c, *cells)
    if rel.row_count:
        console.print(rel)

    if payload.bound_ratio is not None:
        b = payload.bound
        bt = Table(title=f"ratio to the preview-optimal bound (ISE {_num(b.ISE)}, IAE {_num(b.IAE)}, "
                         f"ITAE {_num(b.ITAE)})")
        bt.add_column("controller")
        for name in ("ISE", "IAE", "ITAE"):
            bt.add_column(name, justify="right")
        for c, ratios in payload.bound_ratio.items():
            cells = [_num(ratios[n]) for n in ("ISE", "IAE", "ITAE")]
            if c in rows and rows[c].diverged_seeds:
                cells = [f"[red]{rows[c].status}[/red]" if v == "-" else v for v in cells]
            bt.add_row(c, *cells)
        console.print(bt)
    else:
        console.print(f"bound ratio: not available ({escape(payload.bound_note)})", highlight=False)

    paper = payload.paper
    if paper:
        pt = Table(title=f"the paper's table against this run ({escape(paper.tolerance)})")
        pt.add_column("quantity")
        pt.add_column("paper", justify="right")
        pt.add_column("reproduced ± 95 % CI", justify="right")
        pt.add_column("deviation", justify="right")
        pt.add_column("reproduced?")
        for e in paper.entries:
            paper_v = ("≈ " if e.paper_approximate else "") + f"{e.paper:g}"
            if e.ours is None:
                ours = "-"
            else:
                ours = f"{e.ours:.4g}" + (f" ± {_half(e.ci95)}" if e.ci95 else "")
            if e.kind == "value":
                dev = "-" if e.deviation_percent is None else f"{e.deviation_percent:+.1f} %"
            else:
                dev = "-" if e.deviation_pp is None else f"{e.deviation_pp:+.1f} pp"
            verdict = {True: "[green]yes[/green]", False: "[red]no[/red]", None: "-"}[e.reproduced]
            pt.add_row(escape(e.quantity), paper_v, ours, dev, verdict)
        console.print(pt)
        reasons = []
        for e in paper.entries:
            if e.reason and e.reason not in reasons:
                reasons.append(e.reason)
        for text in reasons:
            console.print(f"- not reproduced because: {escape(text)}", highlight=False)
        for note in paper.notes:
            console.print(f"- {escape(note)}", highlight=False)

    step = payload.step
    if step:
        labels = lib.step_metric_labels(lib.quantity_unit(payload.readings.get("reference.quantity", "position")))
        st = Table(title="step response (python-control step_info definitions; times from the step instant)")
        st.add_column("controller")
        names = ("rise_time", "settling_time", "overshoot", "peak", "steady_state_error")
        for name in names:
            st.add_column(escape(labels[name]), justify="right")  # "[s]" would be markup
        for c, figs in step.items():
            st.add_row(c, *(_mean_ci(figs[n]) for n in names))
        console.print(st)
    specs = payload.specs
    if specs:
        sp = Table(title="specs (pass = below the limit on every seed; worst value over the seeds)")
        sp.add_column("controller")
        for key, limit in specs.limits.items():
            sp.add_column(f"{key} < {limit:g}", justify="right")
        sp.add_column("verdict")
        for c, v in specs.controllers.items():
            cells = []
            for key in specs.limits:
                e = v.specs[key]
                if e.passed is None:
                    cells.append("n/a")
                    continue
                worst = "—" if e.worst is None else f"{e.worst:.4g}"
                cells.append(f"{worst} " + ("[green]✓[/green]" if e.passed else "[red]✗[/red]"))
            sp.add_row(c, *cells, {True: "[green]pass[/green]", False: "[red]fail[/red]", None: "n/a"}[v.passed])
        console.print(sp)

    worse = [f for f in payload.flags if f.kind == "worse_than_open_loop"]
    if worse:
        console.print("[bold]worse than the unpowered motor (open-loop, u = 0):[/bold]")
        for f in worse:
            console.print(f"  ! {escape(f.detail)}", highlight=False)
    if out is not None:
        console.print(f"saved to {escape(str(out))}", highlight=False)
