"""SIGINT, SIGTERM and SIGHUP in the command-line process: stop once, never lose the signal.

The first of these signals raises :class:`KeyboardInterrupt` in the main
thread (so the temporary output folder is removed and the command exits 130,
or 129 for SIGHUP) and is remembered. Later ones are not raised again, so the
cleanup they interrupt can complete (a second Ctrl-C, or ``timeout`` signalling
the child and then its whole group).

Remembering the first signal is what keeps it from being swallowed: a
KeyboardInterrupt raised where Python ignores exceptions (a finaliser, a
callback of a library: "Exception ignored in ...") would otherwise let the
command finish and exit 0. :func:`raise_if_interrupted` is called by the
output-folder writer before it renames a finished folder into place and by
the entry point before it exits, so such an interrupt still ends as one.

Sections that must not be cut in half (the renames that put a folder in
place) run inside :func:`deferred`: a signal arriving there is remembered and
raised when the section ends.
"""

from __future__ import annotations

import contextlib
import os
import signal
from typing import Iterator

HANDLED = ("SIGINT", "SIGTERM", "SIGHUP")

_main_pid: int | None = None
_pending: int | None = None
_defer_depth = 0
_reported = False


def install() -> None:
    """Install the handler for SIGINT, SIGTERM and SIGHUP in this (the main) process.

    A SIGHUP the process was started with ignored (``nohup``) stays ignored.
    """
    import sys

    global _main_pid, _pending
    if _main_pid == os.getpid():
        return  # installed already (``python -m mpcsmc_cli`` installs before loading the CLI): keep what arrived
    _main_pid = os.getpid()
    _pending = None
    previous = sys.unraisablehook

    def unraisable(info) -> None:
        # our KeyboardInterrupt raised inside a finaliser or callback: Python prints
        # "Exception ignored in ..." with a traceback and goes on; the signal is remembered
        # (raise_if_interrupted), so the print is only noise
        if issubclass(info.exc_type, KeyboardInterrupt) and _pending is not None:
            return
        previous(info)

    sys.unraisablehook = unraisable
    for name in HANDLED:
        sig = getattr(signal, name, None)
        if sig is None:
            continue
        # ``nohup`` ignores SIGHUP: that stays. SIGINT is taken over even when inherited ignored
        # (a shell's background job), so that ``kill -INT`` stops a command as Ctrl-C does.
        if name == "SIGHUP" and signal.getsignal(sig) is signal.SIG_IGN:
            continue
        signal.signal(sig, _handler)


def _handler(signum, frame) -> None:
    global _pending
    if os.getpid() != _main_pid:
        return  # a forked worker: the parent decides, and stops the workers itself
    first = _pending is None
    if first:
        _pending = signum
    if first and not _defer_depth:
        raise KeyboardInterrupt


def pending() -> int | None:
    """The first signal received (a ``signal.Signals`` value), or None."""
    return _pending


def exit_code() -> int:
    """129 after SIGHUP, else 130 (the shell's 128 + SIGINT)."""
    return 129 if _pending == getattr(signal, "SIGHUP", None) else 130


def raise_if_interrupted() -> None:
    """Raise KeyboardInterrupt if a handled signal arrived (even one whose exception was swallowed)."""
    if _pending is not None:
        raise KeyboardInterrupt


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Hold a signal back for the duration of the block; raise it (as KeyboardInterrupt) at its end."""
    global _defer_depth
    _defer_depth += 1
    try:
        yield
    finally:
        _defer_depth -= 1
    if not _defer_depth:
        raise_if_interrupted()


def stop_child_processes(timeout: float = 3.0) -> None:
    """Terminate (then kill) the multiprocessing children of this process: no worker outlives an interrupt."""
    import multiprocessing

    children = multiprocessing.active_children()
    for p in children:
        with contextlib.suppress(Exception):
            p.terminate()
    for p in children:
        with contextlib.suppress(Exception):
            p.join(timeout)
            if p.is_alive():
                p.kill()
                p.join(1.0)


def report_interrupt() -> None:
    """Say once on stderr that the command was interrupted, and stop its worker processes."""
    import sys

    global _reported
    if not _reported:
        _reported = True
        print("mpcsmc: interrupted; no output written", file=sys.stderr)
    stop_child_processes()
