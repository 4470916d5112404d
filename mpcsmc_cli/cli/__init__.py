"""The thin command line: parse, call the library, print.

Each command lives in its own module of this package; they share only
:mod:`~mpcsmc_cli.cli.common`, :mod:`~mpcsmc_cli.cli.options` and
:mod:`~mpcsmc_cli.cli.tables`, and reach the library (and rich) through
:mod:`~mpcsmc_cli.cli.deferred`, imported on first use so that ``mpcsmc --help``
answers within 0.3 s.
"""

from __future__ import annotations

import os
import sys
from typing import NoReturn

import typer

from mpcsmc_cli.cli.common import app, fail
from mpcsmc_cli.exec import environment
from mpcsmc_cli.exec.signals import interrupts
from mpcsmc_cli.errors import EXIT_INTERNAL
from mpcsmc_cli.numerics import install_warning_policy
from mpcsmc_cli.cli import simulate as _simulate  # noqa: F401  (registers the command)
from mpcsmc_cli.cli import analyze as _analyze  # noqa: F401
from mpcsmc_cli.cli import compare as _compare  # noqa: F401
from mpcsmc_cli.cli import report as _report  # noqa: F401
from mpcsmc_cli.cli import robust as _robust  # noqa: F401
from mpcsmc_cli.cli import tune as _tune  # noqa: F401
from mpcsmc_cli.cli import scenario as _scenario  # noqa: F401
from mpcsmc_cli.cli import export as _export  # noqa: F401
from mpcsmc_cli.cli import identify as _identify  # noqa: F401
from mpcsmc_cli.cli import validate as _validate  # noqa: F401


def _click_exception_types() -> tuple[tuple[type, ...], tuple[type, ...]]:
    """(usage errors, aborts) of click and of the copy of click that typer >= 0.20 vendors.

    typer 0.2x ships its own ``typer._click``; its exceptions are not those of
    ``click``, so catching only ``click.exceptions.UsageError`` lets a bad
    option (``--seed abc``, ``--nosuch``) escape as a traceback.
    """
    usage: list[type] = []
    aborts: list[type] = [typer.Abort]
    for modname in ("typer._click.exceptions", "click.exceptions"):
        try:
            mod = __import__(modname, fromlist=["ClickException"])
        except ImportError:
            continue
        usage.append(mod.ClickException)
        if hasattr(mod, "Abort"):
            aborts.append(mod.Abort)
    return tuple(usage), tuple(aborts)


def _interrupted() -> NoReturn:
    """Exit after SIGINT/SIGTERM/SIGHUP: one line, 130 (129 for SIGHUP), no worker left running.

    The temporary output is already removed (``atomic_folder``). ``os._exit``
    skips the interpreter's exit handlers: ``concurrent.futures`` joins its
    pool threads there, and an interrupt that landed while one of them held a
    lock would hang the process at exit.
    """
    interrupts.report()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(interrupts.exit_code())


def main() -> None:
    """Console entry point: one-line errors with exit code 2, no tracebacks for bad input.

    SIGTERM (``timeout``, a CI runner stopping a job) and SIGHUP (a closed terminal)
    are handled like Ctrl-C, so the temporary output folder is removed instead of
    being left behind; see :mod:`mpcsmc_cli.exec.signals`.
    """
    for stream in (sys.stdout, sys.stderr):
        # a scenario name the terminal's encoding cannot show ('motör' under LC_ALL=C) must
        # not turn a finished run into a UnicodeEncodeError traceback
        try:
            stream.reconfigure(errors="backslashreplace")
        except (AttributeError, ValueError):
            pass
    interrupts.install()
    install_warning_policy()  # no raw warning: a diverging run's overflow is silenced, any other is one line
    usage_errors, aborts = _click_exception_types()
    try:
        code = app(standalone_mode=False)
        swallowed = interrupts.finish()  # inside the try: a signal before this line is an interrupt below
    except usage_errors as exc:
        fail(exc.format_message() if hasattr(exc, "format_message") else str(exc))
    except (KeyboardInterrupt, *aborts):
        _interrupted()
    except Exception as exc:  # noqa: BLE001 - last resort: a bug must not print a traceback at a user
        if interrupts.pending() is not None:
            _interrupted()  # e.g. the pool broke because the signal stopped its workers first
        if environment.DEBUG.is_set():
            raise
        detail = " ".join(str(exc).split())[:300]
        fail(f"internal error ({exc.__class__.__name__}: {detail}); this is a bug in mpcsmc, please report it "
             "with the command line (MPCSMC_DEBUG=1 shows the traceback)", code=EXIT_INTERNAL)
    if swallowed is not None:
        _interrupted()  # a signal whose KeyboardInterrupt a library swallowed: still an interrupt
    # a signal from here on (the output is complete) changes nothing: the command's own exit code
    sys.exit(code if isinstance(code, int) else 0)


__all__ = ["app", "main", "typer"]
