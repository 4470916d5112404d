"""SIGINT, SIGTERM and SIGHUP in the command-line process: stop once, never lose the signal.

The whole signal state of the process is one object, :data:`interrupts` (an
:class:`Interrupts`); nothing else in the package installs a handler.

The first of these signals raises :class:`KeyboardInterrupt` in the main
thread (so the temporary output folder is removed and the command exits 130,
or 129 for SIGHUP) and is remembered. Later ones are not raised again, so the
cleanup they interrupt can complete (a second Ctrl-C, or ``timeout`` signalling
the child and then its whole group).

Remembering the first signal is what keeps it from being swallowed: a
KeyboardInterrupt raised where Python ignores exceptions (a finaliser, a
callback of a library: "Exception ignored in ...") would otherwise let the
command finish and exit 0. :meth:`Interrupts.raise_if_interrupted` is called by
the output-folder writer before it renames a finished folder into place and by
the entry point before it exits, so such an interrupt still ends as one.

Sections that must not be cut in half (the renames that put a folder in
place) run inside :meth:`Interrupts.deferred`: a signal arriving there is
remembered and raised when the section ends.

A command that has not ended :attr:`Interrupts.grace_s` seconds after the first
signal is ended from a thread of its own (:meth:`Interrupts._end_after_grace`):
its temporary outputs (:meth:`Interrupts.temporary`) are removed, its child
processes killed, and it exits with the same code and line. Whatever the main
thread is stuck in (a lock that the interrupt left taken, a pool's shutdown),
Ctrl-C ends the command.

Imports only the standard library's lightest modules: ``python -m mpcsmc_cli``
installs the handler before anything else is loaded.
"""

from __future__ import annotations

import _thread
import contextlib
import os
import signal
import sys
import time
from typing import Iterator

from mpcsmc_cli.exec.children import child_pids, stop_child_processes

HANDLED = ("SIGINT", "SIGTERM", "SIGHUP")
INTERRUPTED_LINE = "mpcsmc: interrupted; no output written"


class Interrupts:
    """The signal state of this process: the first signal, the sections holding it back, the
    temporary outputs to remove if the command has to be ended."""

    GRACE_S = 10.0
    """Seconds a command has, after its first signal, to clean up and exit by itself before it is ended."""

    def __init__(self) -> None:
        self.grace_s = self.GRACE_S
        self.main_pid: int | None = None
        self.first: int | None = None  # the first signal received
        self.temporaries: dict[int, tuple[str, tuple[str, ...]]] = {}
        self._defer_depth = 0
        self._reported = False
        self._next_temporary = 0
        self._generation = 0  # counts first signals: an ending thread acts only for its own
        self._finished = False  # the command's work is done (its output complete): a signal no longer interrupts it

    # -- installing ---------------------------------------------------------

    def install(self) -> None:
        """Install the handler for SIGINT, SIGTERM and SIGHUP in this (the main) process.

        A SIGHUP the process was started with ignored (``nohup``) stays ignored. A command starts
        unfinished (:meth:`finish`).
        """
        self._finished = False
        if self.main_pid == os.getpid():
            return  # installed already (``python -m mpcsmc_cli`` installs before loading the CLI): keep what arrived
        self.main_pid = os.getpid()
        self.first = None
        previous = sys.unraisablehook

        def unraisable(info) -> None:
            # our KeyboardInterrupt raised inside a finaliser or callback: Python prints
            # "Exception ignored in ..." with a traceback and goes on; the signal is remembered
            # (raise_if_interrupted), so the print is only noise
            if issubclass(info.exc_type, KeyboardInterrupt) and self.first is not None:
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
            signal.signal(sig, self._handler)

    def reset(self) -> None:
        """Forget the signal received (and that this process installed the handler): for a test that
        raises a signal in its own process; a pending ending thread then stands down."""
        self.first = None
        self.main_pid = None
        self._finished = False

    def _handler(self, signum, frame) -> None:
        if os.getpid() != self.main_pid:
            return  # a forked worker: the parent decides, and stops the workers itself
        first = self.first is None
        if first:
            self.first = signum
            self._generation += 1
            # a C-level thread start: threading's own locks may be the ones the interrupted code holds
            _thread.start_new_thread(self._end_after_grace, (self._generation,))
        if first and not self._defer_depth and not self._finished:
            raise KeyboardInterrupt

    def finish(self) -> int | None:
        """The command's work is done: from now on a signal is recorded but raises nothing (the exit that
        follows, the interpreter's own teardown, is not interrupted into a traceback; a teardown that hangs
        is still ended after :attr:`grace_s`). Returns the signal received before, if any (one whose
        KeyboardInterrupt a library swallowed)."""
        self._finished = True
        return self.first

    # -- asking -------------------------------------------------------------

    def pending(self) -> int | None:
        """The first signal received (a ``signal.Signals`` value), or None."""
        return self.first

    def exit_code(self) -> int:
        """129 after SIGHUP, else 130 (the shell's 128 + SIGINT)."""
        return 129 if self.first == getattr(signal, "SIGHUP", None) else 130

    def raise_if_interrupted(self) -> None:
        """Raise KeyboardInterrupt if a handled signal arrived (even one whose exception was swallowed)."""
        if self.first is not None:
            raise KeyboardInterrupt

    # -- sections -----------------------------------------------------------

    @contextlib.contextmanager
    def deferred(self) -> Iterator[None]:
        """Hold a signal back for the duration of the block; raise it (as KeyboardInterrupt) at its end."""
        self._defer_depth += 1
        try:
            yield
        finally:
            self._defer_depth -= 1
        if not self._defer_depth:
            self.raise_if_interrupted()

    @contextlib.contextmanager
    def temporary(self, path: os.PathLike | str, created: tuple = ()) -> Iterator[None]:
        """Within the block, ``path`` (a temporary output file or folder, and the empty parent folders
        ``created`` for it) is removed if the command has to be ended after a signal (:attr:`grace_s`)."""
        self._next_temporary += 1
        key = self._next_temporary  # nested blocks (a file written inside a folder being written) each keep their own
        self.temporaries[key] = (os.fspath(path), tuple(os.fspath(c) for c in created))
        try:
            yield
        finally:
            self.temporaries.pop(key, None)

    # -- ending -------------------------------------------------------------

    def report(self) -> None:
        """Say once on stderr that the command was interrupted, and stop its worker processes."""
        if not self._reported:
            self._reported = True
            print(INTERRUPTED_LINE, file=sys.stderr)
        stop_child_processes()

    def _end_after_grace(self, generation: int) -> None:
        """Run on a thread of its own from the first signal: if the command is still running
        :attr:`grace_s` seconds later, remove its temporary outputs, kill its children and exit.

        Stands down if the signal state was reset meanwhile (:meth:`reset`, or a later
        ``generation``: a test that raises a signal in its own process and resets it).
        Imports nothing (the main thread may hold an import lock): ``shutil`` is taken from
        ``sys.modules``, where the writer of any temporary output has put it.
        """
        time.sleep(self.grace_s)
        if self.first is None or generation != self._generation or os.getpid() != self.main_pid:
            return
        deadline = time.monotonic() + self.grace_s
        while self._defer_depth and time.monotonic() < deadline:
            time.sleep(0.05)  # a folder being renamed into place: let the rename finish
        shutil = sys.modules.get("shutil")
        for path, created in list(self.temporaries.values()):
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
        for pid in child_pids():
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
        if not self._reported:
            with contextlib.suppress(OSError):
                os.write(2, (INTERRUPTED_LINE + "\n").encode())
        os._exit(self.exit_code())


interrupts = Interrupts()
"""The process's one signal state (installed by the entry point)."""

__all__ = ["HANDLED", "INTERRUPTED_LINE", "Interrupts", "interrupts"]
