"""``mpcsmc simulate``: one closed-loop run."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Optional

import typer
from pydantic import Field, model_serializer

from mpcsmc_cli.cli import deferred as lib
from mpcsmc_cli.cli.common import SCENARIO_HELP, SET_HELP, app, handle_errors, load, progress_bar
from mpcsmc_cli.errors import EXIT_DIVERGED, InputError
from mpcsmc_cli.record import Record

Number = float | int | bool | None


class SolveTimes(Record):
    """Wall time of a run's per-sample solve [µs] (:func:`mpcsmc_cli.metrics.solve_time_summary`): machine-dependent."""

    median: float = Field(description="median over every sample")
    p99: float = Field(description="99th percentile")
    max: float = Field(description="largest")
    first: float = Field(description="the first, cold, sample's")
    steady_median: float | None = Field(None, description="median after the first (None with one sample)")
    steady_p99: float | None = Field(None, description="99th percentile after the first")
    steady_max: float | None = Field(None, description="largest after the first")


class RunTiming(Record):
    """The timing of a run as ``simulate --json`` prints it (``controller_step_us`` and ``mpc_backend``
    only where the run has them)."""

    loop_s: float = Field(description="wall time of the closed loop [s]")
    mpc_solve_us: SolveTimes | None = Field(None, description="the MPC's solve times (None without MPC)")
    controller_step_us: SolveTimes | None = Field(None, description="a timed controller's step times (dsmc)")
    mpc_backend: str | None = Field(None, description="which solve ran: c, numpy or cvxpy")

    @model_serializer(mode="wrap")
    def _shape(self, handler):
        out = handler(self)
        for key in ("controller_step_us", "mpc_backend"):
            if out.get(key) is None:
                out.pop(key, None)
        return out

    @classmethod
    def of(cls, timing: dict) -> "RunTiming":
        """The figures of a run's ``timing`` this record holds (the others stay in ``timing.json``)."""
        return cls(**{k: timing[k] for k in cls.model_fields if k in timing})


class SimulateReport(Record):
    """What ``simulate --json`` prints: the run's deterministic part, its timing and design figures
    (``controller_info`` only where the controller reports some)."""

    scenario: str = Field(description="the scenario's name")
    controller: str = Field(description="the controller")
    seed: int = Field(description="the disturbance noise seed")
    options: dict[str, str] = Field(description="the readings of the paper the run used")
    overrides: tuple[str, ...] = Field(description="the --set strings")
    status: str = Field(description='"ok", or how the run ended')
    message: str = Field(description="why it did not complete")
    metrics: dict[str, Number | dict[str, Number]] = Field(description="metric name -> value (step: its block)")
    solver_failures: dict[str, int] = Field(description="failed MPC solves by solver status")
    timing: RunTiming = Field(description="wall times (machine-dependent)")
    controller_info: dict | None = Field(None, description="the controller's design figures (dsmc)")

    @model_serializer(mode="wrap")
    def _shape(self, handler):
        out = handler(self)
        if out.get("controller_info") is None:
            out.pop("controller_info", None)
        return out

    @classmethod
    def of(cls, result) -> "SimulateReport":
        """The report of a :class:`~mpcsmc_cli.results.SimResult`."""
        return cls(scenario=result.scenario_name, controller=result.controller, seed=result.seed,
                   options=result.readings, overrides=result.overrides, status=result.status,
                   message=result.message, metrics=result.metrics, solver_failures=result.solver_failures,
                   timing=RunTiming.of(result.timing), controller_info=result.timing.get("controller_info"))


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
