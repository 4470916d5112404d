"""One function run beside the caller, started now, its result asked for later: :class:`BackgroundJob`.

``analyze`` solves its preview-optimal bound this way while the rest of the
analysis runs. On Linux the function runs in a process forked from this one
(a copy of it, no new interpreter), which sends its progress and its result
back through a pipe to a thread of this process; that thread calls
``progress``. Elsewhere, or with ``MPCSMC_BOUND_THREAD=1``
(:mod:`mpcsmc_cli.exec.environment`), it runs on that thread itself; the
result is the same numbers either way (the function must be deterministic).

The separate process is worth it only where a core is free: it does not share the caller's GIL,
so the bound's Clarabel solves can run beside the analysis's Python, while on 2 cores that are
already busy it gains nothing (``analyze paper``, 7 interleaved pairs forked against
``MPCSMC_BOUND_THREAD=1`` at a load of 5 to 15: median wall ratio 1.00 to 1.02, and 1.02 at T = 100 s).

A cancelled job (:meth:`BackgroundJob.cancel`: the rest of the caller's work
failed, or Ctrl-C) ends at once: the process is killed (a thread stops at the
function's next ``report`` call; it is a daemon, so an exit never waits for
it). The forked process takes the default action for SIGINT, SIGTERM and
SIGHUP (a Ctrl-C at the terminal ends it too, silently), asks the kernel to
end it with its parent (``PR_SET_PDEATHSIG``), writes nothing but to the
pipe, and leaves by ``os._exit``. It and the receiving thread import nothing:
the caller imports what the function needs before it starts the job, so a
Ctrl-C that lands in the main thread while it imports cannot leave two threads
waiting on each other's module locks, and no module lock held at the fork is
inherited locked.
"""

from __future__ import annotations

import gc
import importlib
import os
import pickle
import signal
import sys
import threading
from multiprocessing.connection import Pipe
from typing import Any, Callable

from mpcsmc_cli.exec import environment

ProgressFn = Callable[..., None]


class JobCancelled(BaseException):
    """Raised inside a :class:`BackgroundJob`'s thread, at the function's next ``report``, once cancelled."""


def forking_ok() -> bool:
    """Whether a :class:`BackgroundJob` runs in a forked process: Linux (fork is safe there with numpy
    and Clarabel), and not switched off by ``MPCSMC_BOUND_THREAD=1``."""
    return sys.platform.startswith("linux") and hasattr(os, "fork") and environment.BOUND_THREAD.read() != "1"


class BackgroundJob:
    """``fn(*args, report)`` beside the caller; :meth:`result` waits for what it returned.

    ``report(*progress_args)`` is the function's way to say how far it is: it calls ``progress``
    (from the job's thread, named ``name``) and is where a cancelled job on a thread stops.
    """

    def __init__(self, fn: Callable[..., Any], args: tuple, progress: ProgressFn | None = None,
                 name: str = "mpcsmc-background"):
        self._fn, self._args = fn, tuple(args)
        self._progress = progress
        self._stop = threading.Event()
        self._outcome: tuple[Any] | None = None  # (result,) once it arrived
        self._error: BaseException | None = None
        self._pid: int | None = None
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        if forking_ok():
            reader, writer = Pipe(duplex=False)
            # the kernel's parent-death signal follows the forking thread: asked for only from the main one
            parent = os.getpid() if threading.current_thread() is threading.main_thread() else None
            try:
                pid = os.fork()
            except OSError:  # no process to be had (memory, a process limit): the thread, as elsewhere
                reader.close()
                writer.close()
            else:
                if pid == 0:  # the forked process: run, send, leave
                    reader.close()
                    _forked_process(fn, self._args, writer, parent)
                writer.close()
                self._pid = pid
                self._thread = threading.Thread(target=self._receive, args=(reader,), name=name, daemon=True)
        self._thread.start()

    def _report(self, *progress: Any) -> None:
        if self._stop.is_set():
            raise JobCancelled
        if self._progress is not None:
            self._progress(*progress)

    def _run(self) -> None:
        try:
            self._outcome = (self._fn(*self._args, self._report),)
        except JobCancelled:
            pass
        except BaseException as exc:  # noqa: BLE001 - handed to result(), raised in the caller's thread
            self._error = exc

    def _receive(self, reader) -> None:
        """The forked process's messages until it closes the pipe: progress, then its outcome."""
        try:
            while True:
                try:
                    message = reader.recv()
                except EOFError:  # the process closed its end: it has sent all it will
                    break
                kind = message[0]
                if kind == "progress":
                    if not self._stop.is_set() and self._progress is not None and self._error is None:
                        try:
                            self._progress(*message[1:])
                        except BaseException as exc:  # noqa: BLE001 - raised in the caller's thread; the
                            self._error = exc  # pipe is still read to its end, so the process never blocks
                elif kind == "result":
                    self._outcome = (message[1],)
                elif self._error is None:
                    self._error = message[1]
        except (OSError, pickle.UnpicklingError) as exc:
            if not self._stop.is_set() and self._error is None:
                self._error = RuntimeError(f"the background process broke off: {exc}")
        finally:
            reader.close()

    def _reap(self) -> int | None:
        """End the forked process (once: killed if it is still there; when its pipe is read to the end
        it has sent everything) and wait for it; its wait status."""
        pid, self._pid = self._pid, None
        if pid is None:
            return None
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        try:
            return os.waitpid(pid, 0)[1]
        except ChildProcessError:
            return None

    def result(self) -> Any:
        """Wait for the job: what the function returned, or its exception raised here."""
        while self._thread.is_alive():
            self._thread.join(0.2)  # in short waits: a Ctrl-C in the main thread is not held up
        status = self._reap()
        if self._error is not None:
            raise self._error
        if self._outcome is None:
            raise RuntimeError(f"the background process ended without a result (wait status {status})")
        return self._outcome[0]

    def cancel(self) -> None:
        """Stop the job: kill its process (or stop its thread at the function's next ``report``); its
        result is then never asked for."""
        self._stop.set()
        self._reap()


def import_frozen(*names: str) -> list:
    """Import the modules ``names`` (each once, as ``import`` does) with the cyclic garbage collector paused,
    then move every object alive to its permanent generation (``gc.freeze``), and return the modules.

    For large modules that live as long as the process (scipy's, python-control): the collector's passes
    during such an import, and its full passes after it, would walk their objects again and again without
    finding anything to free. Frozen, they are never walked again, and a process forked after shares
    their pages with its parent (the pattern the ``gc`` documentation gives for fork). Whatever else was
    alive at that moment is frozen with them (once: an import that finds its modules loaded freezes nothing).
    """
    missing = [name for name in names if name not in sys.modules]
    if missing:
        enabled = gc.isenabled()
        gc.disable()
        try:
            for name in missing:
                importlib.import_module(name)
        finally:
            gc.freeze()
            if enabled:
                gc.enable()
    return [sys.modules[name] for name in names]


def die_with_parent(parent: int, sig: int = signal.SIGKILL) -> None:
    """Have the kernel send this forked process ``sig`` when its parent ends (Linux ``PR_SET_PDEATHSIG``),
    and end it now if the parent is already gone."""
    try:
        import ctypes  # (numpy imported it: nothing new is loaded)

        ctypes.CDLL(None, use_errno=True).prctl(1, int(sig))  # PR_SET_PDEATHSIG = 1
    except Exception:  # noqa: BLE001 - without it the process still ends when it next writes to the pipe
        pass
    if os.getppid() != parent:
        os._exit(1)


def quiet_streams() -> None:
    """Point a forked process's standard streams at ``/dev/null``: never the parent's, not its file
    descriptors (a caller waiting for the end of its output must not wait for this process), nor its
    Python streams (another of its threads may have held their locks at the fork)."""
    null = os.open(os.devnull, os.O_RDWR)
    for std in (0, 1, 2):
        os.dup2(null, std)
    sys.stdout = sys.stderr = open(os.devnull, "w")


def _forked_process(fn: Callable[..., Any], args: tuple, writer, parent: int | None) -> None:
    """The forked process of a :class:`BackgroundJob`: ``fn``'s progress and its outcome (or exception)
    sent through ``writer`` (a ``multiprocessing.connection`` end); never returns."""
    code = 0
    try:
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, signal.SIG_DFL)
        if parent is not None:
            die_with_parent(parent)
        quiet_streams()

        def report(*progress: Any) -> None:
            writer.send(("progress", *progress))

        try:
            writer.send(("result", fn(*args, report)))
        except BaseException as exc:  # noqa: BLE001 - raised in the caller's process
            try:
                writer.send(("error", exc))
            except Exception:  # noqa: BLE001 - an exception that does not pickle: its text
                writer.send(("error", RuntimeError(f"{exc.__class__.__name__}: {exc}")))
    except BaseException:  # noqa: BLE001 - the parent is gone (a broken pipe) or a signal: just leave
        code = 1
    finally:
        os._exit(code)


__all__ = ["BackgroundJob", "JobCancelled", "forking_ok", "import_frozen"]
