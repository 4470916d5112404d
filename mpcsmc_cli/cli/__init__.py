"""The thin command line: parse, call the library, print.

Each command lives in its own module of this package. Heavy libraries
(numpy, cvxpy, matplotlib, weasyprint) are imported inside the commands, so
``mpcsmc --help`` stays instant.
"""

from __future__ import annotations

import sys

import typer

from mpcsmc_cli.cli.common import app, fail
from mpcsmc_cli.cli import simulate as _simulate  # noqa: F401  (registers the command)
from mpcsmc_cli.cli import analyze as _analyze  # noqa: F401
from mpcsmc_cli.cli import compare as _compare  # noqa: F401
from mpcsmc_cli.cli import report as _report  # noqa: F401
from mpcsmc_cli.cli import scenario as _scenario  # noqa: F401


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


_MAIN_PID: int | None = None


def _interrupt_once(signum, frame) -> None:
    """SIGINT or SIGTERM in the CLI process: raise KeyboardInterrupt once, ignore the rest.

    The first signal stops the command as Ctrl-C does (temporary output removed,
    exit code 130). Later ones are ignored so that this cleanup completes: a
    second Ctrl-C, or ``timeout`` (which signals the child and then its whole
    group), used to interrupt a parallel ``compare`` while it shut its worker
    pool down and left it hanging at exit. Forked workers inherit the handler
    and ignore the signal; the parent cancels the queued runs and waits for the
    running ones.
    """
    import os
    import signal

    if os.getpid() != _MAIN_PID:
        return
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    raise KeyboardInterrupt


def main() -> None:
    """Console entry point: one-line errors with exit code 2, no tracebacks for bad input.

    SIGTERM (``timeout``, a CI runner stopping a job) is handled like Ctrl-C, so the
    temporary output folder is removed instead of being left behind; see
    :func:`_interrupt_once`.
    """
    import os
    import signal

    for stream in (sys.stdout, sys.stderr):
        # a scenario name the terminal's encoding cannot show ('motör' under LC_ALL=C) must
        # not turn a finished run into a UnicodeEncodeError traceback
        try:
            stream.reconfigure(errors="backslashreplace")
        except (AttributeError, ValueError):
            pass
    global _MAIN_PID
    _MAIN_PID = os.getpid()
    signal.signal(signal.SIGINT, _interrupt_once)
    signal.signal(signal.SIGTERM, _interrupt_once)
    usage_errors, aborts = _click_exception_types()
    try:
        code = app(standalone_mode=False)
    except usage_errors as exc:
        fail(exc.format_message() if hasattr(exc, "format_message") else str(exc))
    except aborts:
        print("mpcsmc: interrupted; no output written", file=sys.stderr)
        sys.exit(130)
    except KeyboardInterrupt:
        print("mpcsmc: interrupted; no output written", file=sys.stderr)
        sys.exit(130)
    sys.exit(code if isinstance(code, int) else 0)


__all__ = ["app", "main", "typer"]
