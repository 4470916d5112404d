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


def main() -> None:
    """Console entry point: one-line errors with exit code 2, no tracebacks for bad input."""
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
