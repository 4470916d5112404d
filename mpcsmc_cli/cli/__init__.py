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


def main() -> None:
    """Console entry point: one-line errors with exit code 2, no tracebacks for bad input."""
    import click

    try:
        code = app(standalone_mode=False)
    except click.exceptions.UsageError as exc:
        fail(exc.format_message() if hasattr(exc, "format_message") else str(exc))
    except click.exceptions.Abort:
        print("mpcsmc: interrupted; no output written", file=sys.stderr)
        sys.exit(130)
    except KeyboardInterrupt:
        print("mpcsmc: interrupted; no output written", file=sys.stderr)
        sys.exit(130)
    sys.exit(code if isinstance(code, int) else 0)


__all__ = ["app", "main", "typer"]
