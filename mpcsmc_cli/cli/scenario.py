"""``mpcsmc scenario show|schema``: the bundled scenarios and every key a scenario file may hold."""

from __future__ import annotations

import re
import shutil
import sys
import textwrap

import typer

from mpcsmc_cli.cli import deferred as lib
from mpcsmc_cli.cli.common import SCENARIO_HELP, app, handle_errors
from mpcsmc_cli.exec import environment
from mpcsmc_cli.resources import bundled_scenario_names, bundled_scenario_path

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
    path = lib.resolve_scenario_path(name)
    if resolved:
        sys.stdout.write(lib.dump_scenario(lib.load_scenario(name)))
        return
    lib.read_scenario_file(path)  # the same one-line errors as every command (missing file, TOML syntax)
    sys.stdout.write(path.read_text(encoding="utf-8"))


@scenario_app.command("schema")
@handle_errors
def schema(
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """Every section and key: type, unit, range, default (the paper's value) and what it means."""
    sch = lib.scenario_schema()
    if as_json:
        sys.stdout.write(lib.dumps_json(sch))
        return
    sys.stdout.write(schema_text(sch, _text_width()))


def _text_width() -> int:
    """The terminal's width for wrapped text (80 when piped or unknown; $COLUMNS wins), at least 40."""
    try:
        width = int(environment.COLUMNS.read())
    except ValueError:
        width = shutil.get_terminal_size((80, 24)).columns if sys.stdout.isatty() else 80
    return max(40, min(width, 200))


def plain(text: str) -> str:
    """Docstring text as plain text: RST literals (````x````), roles (``:func:`x```) and emphasis unmarked."""
    text = re.sub(r":[a-z]+:`~?([^`]+)`", r"\1", str(text))
    text = text.replace("``", "")
    text = re.sub(r"\*\*([^*]+)\*\*", r"\1", text)
    return " ".join(text.split())


def schema_text(sch: dict, width: int = 80) -> str:
    """The schema as plain text: one paragraph per key, wrapped at ``width`` on spaces only.

    A key name is never split (it starts its line), and no word is cut: a word longer than the
    line stays whole on its own line.
    """
    format_default = lib.format_default

    def wrap(text: str, indent: str) -> list[str]:
        return textwrap.wrap(plain(text), width=width, initial_indent=indent, subsequent_indent=indent,
                             break_long_words=False, break_on_hyphens=False) or [indent.rstrip()]

    lines = wrap(sch["inheritance"], "")
    lines += ["", "top level"]
    for key, k in sch["top_level"].items():
        lines.append(f"  {key} ({k['type']}; default: {format_default(k['default'])})")
        lines += wrap(k["doc"], "      ")
    for name, sec in sch["sections"].items():
        lines.append("")
        lines += wrap(f"[{name}]" + (f" {sec['doc']}" if sec["doc"] else ""), "")
        for key, k in sec["keys"].items():
            facts = [k["type"]]
            if k["unit"]:
                facts.append(f"unit {k['unit']}")
            if k["range"]:
                facts.append(f"range {k['range']}")
            facts.append(f"default {format_default(k['default'])}")
            lines.append(f"  {key}")
            lines += wrap("; ".join(facts), "      ")
            if k["doc"]:
                lines += wrap(k["doc"], "      ")
    return "\n".join(lines) + "\n"


@scenario_app.command("list")
@handle_errors
def list_scenarios(
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
) -> None:
    """The bundled scenarios, each with its one-line description."""
    rows = []
    for name in bundled_scenario_names():
        data = lib.read_scenario_file(bundled_scenario_path(name))
        rows.append((name, plain(data.get("description", "")) if isinstance(data, dict) else ""))
    if as_json:
        sys.stdout.write(lib.dumps_json({"scenarios": [{"name": n, "description": d} for n, d in rows]}))
        return
    width = _text_width()
    pad = max((len(n) for n, _ in rows), default=0) + 2
    for name, desc in rows:
        body = textwrap.wrap(desc, width=max(20, width - pad), break_long_words=False,
                             break_on_hyphens=False) or [""]
        print(f"{name:<{pad}}{body[0]}".rstrip())
        for more in body[1:]:
            print(" " * pad + more)
