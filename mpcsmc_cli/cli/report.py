"""``mpcsmc report``: the design-review report, HTML and PDF.

The work lives in :mod:`mpcsmc_cli.report`; this module parses, calls it and
prints where the report went.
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
from mpcsmc_cli.errors import InputError
from mpcsmc_cli.stats import DEFAULT_SEEDS

STAGES = {
    "analyze": "analysis",
    "bound": "preview-optimal bound (QP iterations)",
    "short simulation": "analysis: short hybrid simulation",
    "simulate": "closed-loop runs",
    "robust": "robustness: sampled plants",
    "sweep": "implementation sweep (delay x encoder)",
    "figures": "figures",
    "html": "HTML",
    "pdf": "PDF",
}


@app.command()
@handle_errors
def report(
    scenario: Optional[str] = typer.Argument(None, help=SCENARIO_HELP + " Default: paper (unless --from)."),
    from_: Optional[Path] = typer.Option(None, "--from", help="Render a saved `compare --out` or `simulate --out` "
                                         "folder instead of simulating."),
    baseline: Optional[str] = typer.Option(None, "--baseline", "-b", help="Controller the others are measured "
                                           "against (default pid; with --from it must be the saved one)."),
    controllers: Optional[str] = typer.Option(None, "--controllers", help="Comma-separated controllers "
                                              "(default hybrid,mpc,smc,pid,open-loop); the baseline and open-loop "
                                              "are always added."),
    seeds: Optional[int] = typer.Option(None, "--seeds", help=f"Number of seeds N: seeds 0..N-1 "
                                        f"(default {DEFAULT_SEEDS})."),
    set_: Optional[list[str]] = typer.Option(None, "--set", help=SET_HELP),
    tuned: Optional[list[str]] = typer.Option(None, "--tuned", help="CONTROLLER=FILE: also report CONTROLLER on "
                                              "a scenario written by `mpcsmc tune --out FILE`; repeatable."),
    jobs: Optional[int] = typer.Option(None, "--jobs", "-j", help="Worker processes (default: the number of cores)."),
    out: Optional[Path] = typer.Option(None, "--out", help="Report folder (default reports/<scenario>-<timestamp>/)."),
    pdf: bool = typer.Option(True, "--pdf/--no-pdf", help="Also print the report to report.pdf."),
    force: bool = typer.Option(False, "--force", help="Replace --out even if it is a non-empty folder that is "
                               "not an earlier output of this command."),
    export_dirs: Optional[list[Path]] = typer.Option(None, "--export", help="A verified `mpcsmc export` folder: "
                                                     "adds the implementation section; repeatable."),
    identification: Optional[Path] = typer.Option(None, "--identification", help="A saved `identify --out`: "
                                                  "the folder, its X.identification.json or the identified "
                                                  "X.toml; adds the identification section."),
    no_bound: bool = typer.Option(False, "--no-bound", help="Skip the preview-optimal bound (no bound ratios, "
                                  "no bound trace); with --from the saved results are shown as they are."),
) -> None:
    """Write the design-review report (report.html, report.pdf, figures/, data/) from a scenario or saved results."""
    if from_ is not None:
        if scenario is not None:
            raise InputError("--from", "SCENARIO", scenario, "give either a scenario or --from DIR, not both")
        for name, value in (("--controllers", controllers), ("--seeds", seeds), ("--set", set_), ("--jobs", jobs),
                            ("--tuned", tuned), ("--no-bound", no_bound)):
            if value:
                raise InputError(name, None, None, "only applies when simulating; --from renders saved results as they are")
        name = lib.peek_scenario_name(from_)
        if baseline is not None:
            lib.check_saved_baseline(from_, baseline)
    else:
        baseline = baseline or "pid"
        names = lib.resolve_controllers(parse_name_list(controllers or "hybrid,mpc,smc,pid,open-loop"), baseline)
        n_seeds = len(seeds_from_options(seeds, default=DEFAULT_SEEDS))  # >= 1 and within the budget
        n_jobs = lib.check_jobs(jobs)
        sc = load(scenario or "paper", set_)
        name = sc.name
        variants = tuned_variants(sc, tuned or [])
        if not no_bound:
            note_long_bound(lib.bound_time_estimate(sc))
    dest = out if out is not None else lib.default_report_dir(name)
    lib.check_report_dest(dest, from_, force)
    if identification is not None:  # a bad one is refused before any run
        lib.read_identification(identification)

    with progress_bar() as bar:
        progress = stage_progress(bar, STAGES)
        if from_ is not None:
            rendered = lib.report_from_folder(from_, dest, pdf=pdf, progress=progress, command=sys.argv, force=force,
                                              exports=export_dirs or [], identification=identification)
        else:
            rendered = lib.report_from_scenario(sc, controllers=names, baseline=baseline, seeds=n_seeds,
                                                overrides=list(set_ or []), dest=dest, pdf=pdf, progress=progress,
                                                command=sys.argv, jobs=n_jobs, variants=variants, force=force,
                                                bound=not no_bound, exports=export_dirs or [],
                                                identification=identification)
    print(f"report: {rendered.html}")
    if rendered.pdf is not None:
        print(f"pdf:    {rendered.pdf}")
    print(f"figures: {len(rendered.figures)} in {dest / 'figures'}; data in {dest / 'data'}")
    for fig_id, reason in rendered.missing.items():
        print(f"mpcsmc: note: figure {fig_id} not available: {reason}", file=sys.stderr)
