"""What every command shares: the Typer app, option types, error handling."""

from __future__ import annotations

import functools
import sys
from typing import Callable, NoReturn

import typer

from mpcsmc_cli import __version__
from mpcsmc_cli.exec.signals import interrupts
from mpcsmc_cli.cli import deferred as lib
from mpcsmc_cli.errors import EXIT_CODES_HELP, EXIT_ENVIRONMENT, EnvironmentFailure, InputError
from mpcsmc_cli.resources import bundled_scenario_names

#: every command (and the ``scenario`` group) takes ``-h`` as well as ``--help``; click's
#: contexts inherit ``help_option_names`` from their parent
CONTEXT_SETTINGS = {"help_option_names": ["-h", "--help"]}

app = typer.Typer(
    name="mpcsmc",
    help="Design review of the adaptive hybrid MPC + sliding-mode DC motor controller "
    "(Kien 2025): simulate, compare, analyze, report.",
    add_completion=False,
    no_args_is_help=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
    context_settings=CONTEXT_SETTINGS,
    epilog=EXIT_CODES_HELP,
)

SET_HELP = "Override a scenario value: section.key=value (value parsed as TOML), repeatable."


def scenario_help() -> str:
    """The help of a SCENARIO argument, naming the scenarios bundled today (read from the scenarios folder)."""
    names = bundled_scenario_names()
    bundled = ", ".join(names) if names else "none found"
    return f"Bundled scenario name ({bundled}; `mpcsmc scenario list`) or path to a TOML file."


SCENARIO_HELP = scenario_help()


def fail(message: str, code: int = 2) -> NoReturn:
    """Print one line to stderr and exit (default code 2: bad input)."""
    print(f"mpcsmc: error: {' '.join(str(message).split())}", file=sys.stderr)
    raise SystemExit(code)


def handle_errors(fn: Callable) -> Callable:
    """Turn :class:`InputError` (and an allocation too large for memory) into a one-line
    message and exit code 2; an OSError or :class:`EnvironmentFailure` into exit code 4; Ctrl-C
    into 130 (the codes: :mod:`mpcsmc_cli.errors`)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except InputError as exc:
            print(f"mpcsmc: error: {exc.one_line()}", file=sys.stderr)
            raise typer.Exit(2) from None
        except KeyboardInterrupt:
            # SIGINT, SIGTERM or SIGHUP (mpcsmc_cli.exec.signals): the temporary output is gone already
            interrupts.report()
            raise typer.Exit(interrupts.exit_code()) from None
        except EnvironmentFailure as exc:
            # a lost Dask scheduler: the environment, not the input (exit 4)
            print(f"mpcsmc: error: {exc.one_line()}", file=sys.stderr)
            raise typer.Exit(EXIT_ENVIRONMENT) from None
        except OSError as exc:
            # the environment, not the input: a full disk, an unwritable --out or stdout (exit 4)
            where = exc.filename if exc.filename is not None else "output"
            print(f"mpcsmc: error: {where}: {exc.strerror or exc} ({exc.__class__.__name__})", file=sys.stderr)
            raise typer.Exit(EXIT_ENVIRONMENT) from None
        except MemoryError as exc:
            # e.g. simulation.T = 1e12: numpy cannot allocate the trajectory; the input is too large
            detail = " ".join(str(exc).split()) or "MemoryError"
            print(f"mpcsmc: error: out of memory ({detail}); reduce the run (simulation.T/Ts, mpc.Np, "
                  "the number of seeds); no output written", file=sys.stderr)
            raise typer.Exit(2) from None

    return wrapper


def load(scenario: str, overrides: list[str] | None):
    """Load and validate a scenario with overrides (raises InputError)."""
    sc = lib.load_scenario(scenario, overrides or [])
    for text in lib.scenario_warnings(sc):
        print(f"mpcsmc: warning: {text}", file=sys.stderr)
    return sc


def progress_bar(enabled: bool = True):
    """A rich progress bar on stderr (a no-op context when disabled or not a terminal)."""
    console = lib.Console(stderr=True)
    return lib.Progress(
        lib.TextColumn("{task.description}", markup=False),  # descriptions hold scenario names: user text
        lib.BarColumn(),
        lib.TextColumn("{task.percentage:>3.0f}%"),
        lib.TimeElapsedColumn(),
        console=console,
        transient=True,
        disable=not enabled or not console.is_terminal,
    )


LONG_BOUND_S = 30.0
"""A bound estimated to take longer than this [s] is announced on stderr before it starts."""


def note_long_bound(estimate: dict) -> None:
    """One line on stderr before a bound estimated to run long (what it is, how long, how to skip it)."""
    if estimate["worst_s"] <= LONG_BOUND_S:
        return
    per = estimate["per_iteration_s"]
    print(f"mpcsmc: note: the preview-optimal bound solves up to {estimate['max_iterations']} QPs over "
          f"N = {estimate['N']} samples, roughly {per:.2g} s each (up to about {estimate['worst_s'] / 60:.1f} min "
          "on 2 shared cores; usually fewer iterations); --no-bound skips it", file=sys.stderr)


def stage_progress(bar, labels: dict[str, str] | None = None):
    """A ``progress(stage, done, total)`` callback that shows each stage as its own task of ``bar``,
    labelled by ``labels`` (beside the bound's; any other stage by its name)."""
    tasks: dict[str, int] = {}
    labels = {"bound": "preview-optimal bound (QP iterations)", **(labels or {})}

    def progress(stage: str, done: int, total: int) -> None:
        if stage not in tasks:
            label = labels.get(stage, stage)
            tasks[stage] = bar.add_task(label, total=total or None)
        bar.update(tasks[stage], completed=done, total=total or None)

    return progress


def package_version() -> str:
    """The installed distribution's version (package metadata), else ``mpcsmc_cli.__version__`` (a checkout)."""
    try:
        return lib.version("mpcsmc")
    except lib.PackageNotFoundError:
        return __version__


def _print_version(value: bool) -> None:
    if value:
        print(f"mpcsmc {package_version()}")
        raise typer.Exit(0)


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_print_version, is_eager=True,
                                 help="Print the version and exit."),
) -> None:
    """Design review of the adaptive hybrid MPC + sliding-mode DC motor controller (Kien 2025).

    Start with `mpcsmc simulate` (the paper scenario with the hybrid controller).
    """
