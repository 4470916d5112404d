"""What every command shares: the Typer app, option types, error handling."""

from __future__ import annotations

import functools
import sys
from typing import Callable, NoReturn

import typer

from mpcsmc_cli.errors import InputError

app = typer.Typer(
    name="mpcsmc",
    help="Design review of the adaptive hybrid MPC + sliding-mode DC motor controller "
    "(Kien 2025): simulate, compare, analyze, report.",
    add_completion=False,
    no_args_is_help=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)

SET_HELP = "Override a scenario value: section.key=value (value parsed as TOML), repeatable."
SCENARIO_HELP = "Bundled scenario name (paper, authority) or path to a TOML file."


def fail(message: str, code: int = 2) -> NoReturn:
    """Print one line to stderr and exit (default code 2: bad input)."""
    print(f"mpcsmc: error: {' '.join(str(message).split())}", file=sys.stderr)
    raise SystemExit(code)


def handle_errors(fn: Callable) -> Callable:
    """Turn :class:`InputError` (and an allocation too large for memory) into a one-line
    message and exit code 2; Ctrl-C into 130."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except InputError as exc:
            print(f"mpcsmc: error: {exc.one_line()}", file=sys.stderr)
            raise typer.Exit(2) from None
        except KeyboardInterrupt:
            # SIGINT, SIGTERM or SIGHUP (mpcsmc_cli.signals): the temporary output is gone already
            from mpcsmc_cli import signals

            signals.report_interrupt()
            raise typer.Exit(signals.exit_code()) from None
        except OSError as exc:
            # the environment, not the input: a full disk, an unwritable --out or stdout (exit 1)
            where = exc.filename if exc.filename is not None else "output"
            print(f"mpcsmc: error: {where}: {exc.strerror or exc} ({exc.__class__.__name__})", file=sys.stderr)
            raise typer.Exit(1) from None
        except MemoryError as exc:
            # e.g. simulation.T = 1e12: numpy cannot allocate the trajectory; the input is too large
            detail = " ".join(str(exc).split()) or "MemoryError"
            print(f"mpcsmc: error: out of memory ({detail}); reduce the run (simulation.T/Ts, mpc.Np, "
                  "the number of seeds); no output written", file=sys.stderr)
            raise typer.Exit(2) from None

    return wrapper


def load(scenario: str, overrides: list[str] | None):
    """Load and validate a scenario with overrides (raises InputError)."""
    from mpcsmc_cli.scenario import load_scenario, scenario_warnings

    sc = load_scenario(scenario, overrides or [])
    for text in scenario_warnings(sc):
        print(f"mpcsmc: warning: {text}", file=sys.stderr)
    return sc


def progress_bar(enabled: bool = True):
    """A rich progress bar on stderr (a no-op context when disabled or not a terminal)."""
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(stderr=True)
    return Progress(
        TextColumn("{task.description}", markup=False),  # descriptions hold scenario names: user text
        BarColumn(),
        TextColumn("{task.percentage:>3.0f}%"),
        TimeElapsedColumn(),
        console=console,
        transient=True,
        disable=not enabled or not console.is_terminal,
    )


@app.callback()
def _root() -> None:
    """Design review of the adaptive hybrid MPC + sliding-mode DC motor controller (Kien 2025).

    Start with `mpcsmc simulate` (the paper scenario with the hybrid controller).
    """
