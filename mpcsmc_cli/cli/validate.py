"""``mpcsmc validate SCENARIO LOG.csv``: the scenario's motor driven by a log's input, against its outputs."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from mpcsmc_cli.cli import deferred as lib
from mpcsmc_cli.cli.common import SCENARIO_HELP, app, fail, handle_errors


@app.command()
@handle_errors
def validate(
    scenario: str = typer.Argument(..., help=SCENARIO_HELP),
    log: Path = typer.Argument(..., help="CSV log with a header row (a trajectory.csv maps itself)."),
    columns: Optional[str] = typer.Option(None, "--columns", help="t=NAME,u=NAME,i=NAME,omega=NAME,theta=NAME."),
    scale: Optional[list[str]] = typer.Option(None, "--scale", help="NAME=FACTOR, repeatable."),
    min_fit: Optional[float] = typer.Option(None, "--min-fit", help="Exit 1 when any signal's fit % is below this."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Fit %, RMSE and max error per logged signal, residual tests; --min-fit is a gate (exit 1)."""
    sc = lib.load_scenario(scenario)
    data = lib.read_log(log, lib.parse_columns(columns), lib.parse_scales(scale))
    res = lib.validate_log(lib.base_values(sc), data).gated(min_fit)
    for w in res.warnings:
        print(f"mpcsmc: warning: {w}", file=sys.stderr)
    failed = res.below(min_fit)
    if as_json:
        sys.stdout.write(lib.dumps_json(res.to_json()))
    else:
        print(f"{sc.name} on {data.path} ({data.samples} samples; {res.scheme})")
        for s, v in res.signals.items():
            fit = "n/a" if v.fit is None else f"{v.fit:.2f} %"
            print(f"  {s}: fit {fit}, RMSE {v.rmse:.4g}, max error {v.max_error:.4g}")
        rt = res.residual_tests
        print(f"  residuals ({rt.signal}): autocorrelation {rt.autocorrelation_outside}/{rt.lags} lags "
              f"outside ±{rt.band:.3g}, input cross-correlation {rt.cross_correlation_outside}/"
              f"{2 * rt.lags + 1}")
    if failed:
        fail(f"fit below --min-fit {min_fit:g} %: " + ", ".join(failed), code=1)
