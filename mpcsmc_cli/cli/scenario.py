"""``mpcsmc scenario show|schema``: the bundled scenarios and every key a scenario file may hold."""

from __future__ import annotations

import sys

import typer

from mpcsmc_cli.cli.common import SCENARIO_HELP, app, handle_errors

scenario_app = typer.Typer(help="Bundled scenarios and the scenario file schema (sections, keys, units, ranges).",
                           add_completion=False, rich_markup_mode=None)
app.add_typer(scenario_app, name="scenario")


@scenario_app.callback(invoke_without_command=True)
def _scenario(ctx: typer.Context) -> None:
    """Bundled scenarios and the scenario file schema (sections, keys, units, ranges)."""
    if ctx.invoked_subcommand is None:  # `mpcsmc scenario` alone: its help, exit 0
        typer.echo(ctx.get_help())
        raise typer.Exit(0)


@scenario_app.command("show")
@handle_errors
def show(
    name: str = typer.Argument(..., help=SCENARIO_HELP),
    resolved: bool = typer.Option(False, "--resolved", help="Print every key with the value the loader gives "
                                  "it (what a run uses: inherited defaults filled in) instead of the file."),
) -> None:
    """Print a scenario file as it is (comments included), or with --resolved every key it resolves to."""
    from mpcsmc_cli.scenario import dump_scenario, load_scenario, read_scenario_file, resolve_scenario_path

    path = resolve_scenario_path(name)
    if resolved:
        sys.stdout.write(dump_scenario(load_scenario(name)))
        return
    read_scenario_file(path)  # the same one-line errors as every command (missing file, TOML syntax)
    sys.stdout.write(path.read_text(encoding="utf-8"))


@scenario_app.command("schema")
@handle_errors
def schema(
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Every section and key: type, unit, range, default (the paper's value) and what it means."""
    from mpcsmc_cli.schema import format_default, scenario_schema

    sch = scenario_schema()
    if as_json:
        from mpcsmc_cli.results import dumps_json

        sys.stdout.write(dumps_json(sch))
        return
    from rich.console import Console
    from rich.table import Table

    console = Console(markup=False)
    console.print(sch["inheritance"])
    t = Table(title="top level")
    for col in ("key", "type", "default", "doc"):
        t.add_column(col)
    for key, k in sch["top_level"].items():
        t.add_row(key, k["type"], str(k["default"]), k["doc"])
    console.print(t)
    for name, sec in sch["sections"].items():
        t = Table(title=f"[{name}]" + (f": {sec['doc']}" if sec["doc"] else ""), title_justify="left")
        for col in ("key", "type", "unit", "range", "default", "doc"):
            t.add_column(col, overflow="fold")
        for key, k in sec["keys"].items():
            t.add_row(key, k["type"], k["unit"] or "-", k["range"] or "-", format_default(k["default"]), k["doc"])
        console.print(t)
