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

A command that has not ended :data:`GRACE_S` seconds after the first signal
is ended from a thread of its own (:func:`_end_after_grace`): its temporary
outputs (:func:`temporary`) are removed, its child processes killed, and it
exits with the same code and line. Whatever the main thread is stuck in (a
lock that the interrupt left taken, a pool's shutdown), Ctrl-C ends the command.
"""

from __future__ import annotations

import _thread
import contextlib
import os
import signal
import sys
import time
from typing import Iterator

HANDLED = ("SIGINT", "SIGTERM", "SIGHUP")

_main_pid: int | None = None
_pending: int | None = None
_defer_depth = 0
_reported = False
_temporaries: dict[int, tuple[str, tuple[str, ...]]] = {}
_next_temporary = 0
_generation = 0  # counts first signals: an ending thread acts only for its own (see _end_after_grace)

GRACE_S = 10.0
"""Seconds a command has, after its first signal, to clean up and exit by itself before it is ended."""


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
    global _pending, _generation
    if os.getpid() != _main_pid:
        return  # a forked worker: the parent decides, and stops the workers itself
    first = _pending is None
    if first:
        _pending = signum
        _generation += 1
        # a C-level thread start: threading's own locks may be the ones the interrupted code holds
        _thread.start_new_thread(_end_after_grace, (_generation,))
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


@contextlib.contextmanager
def temporary(path: os.PathLike | str, created: tuple = ()) -> Iterator[None]:
    """Within the block, ``path`` (a temporary output file or folder, and the empty parent folders
    ``created`` for it) is removed if the command has to be ended after a signal (:data:`GRACE_S`)."""
    global _next_temporary
    _next_temporary += 1
    key = _next_temporary  # nested blocks (a file written inside a folder being written) each keep their own
    _temporaries[key] = (os.fspath(path), tuple(os.fspath(c) for c in created))
    try:
        yield
    finally:
        _temporaries.pop(key, None)


def _child_pids() -> list[int]:
    """This process's children in its own process group (pool workers; not the detached cache warmer)."""
    me, group, pids = os.getpid(), os.getpgid(0), []
    try:
        entries = os.listdir("/proc")
    except OSError:
        entries = []
    for name in entries:
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat", "rb") as fh:
                fields = fh.read().rsplit(b")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == me and int(fields[2]) == group:
            pids.append(int(name))
    mp = sys.modules.get("multiprocessing.process")
    for proc in list(getattr(mp, "_children", ())):
        pid = getattr(proc, "pid", None)
        if pid and pid not in pids:
            pids.append(pid)
    return pids


def _end_after_grace(generation: int) -> None:
    """Run on a thread of its own from the first signal: if the command is still running
    :data:`GRACE_S` seconds later, remove its temporary outputs, kill its children and exit.

    Stands down if the signal state was reset meanwhile (``_pending`` None, or a later
    ``generation``: a test that raises a signal in its own process and resets it).
    Imports nothing (the main thread may hold an import lock): ``shutil`` is taken from
    ``sys.modules``, where the writer of any temporary output has put it.
    """
    time.sleep(GRACE_S)
    if _pending is None or generation != _generation or os.getpid() != _main_pid:
        return
    deadline = time.monotonic() + GRACE_S
    while _defer_depth and time.monotonic() < deadline:
        time.sleep(0.05)  # a folder being renamed into place: let the rename finish
    shutil = sys.modules.get("shutil")
    for path, created in list(_temporaries.values()):
        try:
            if os.path.isdir(path) and not os.path.islink(path):
                if shutil is not None:
                    shutil.rmtree(path, ignore_errors=True)
            else:
                os.unlink(path)
        except OSError:
            pass
        for folder in created:  # deepest first, and only while empty
            try:
                os.rmdir(folder)
            except OSError:
                break
    for pid in _child_pids():
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
    if not _reported:
        with contextlib.suppress(OSError):
            os.write(2, b"mpcsmc: interrupted; no output written\n")
    os._exit(exit_code())


def report_interrupt() -> None:
    """Say once on stderr that the command was interrupted, and stop its worker processes."""
    import sys

    global _reported
    if not _reported:
        _reported = True
        print("mpcsmc: interrupted; no output written", file=sys.stderr)
    stop_child_processes()
