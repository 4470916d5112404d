"""One piece of the report's work in a forked copy of this process, beside the rest (the second core).

The report's rendering is single-threaded Python (matplotlib, the files of the
runs); on a machine with two cores half of it can run in a copy of the
process made by ``fork`` after the libraries are imported (no new interpreter,
nothing imported twice). This module is the report's only process plumbing;
it belongs with the package's other process helpers (``mpcsmc_cli/exec/``
once that lands: NOTES-reportspeed.md).
"""

from __future__ import annotations

import contextlib
import os
import pickle
import signal
import sys
from typing import Any, Callable, Iterator


@contextlib.contextmanager
def beside(fn: Callable[..., Any], *args: Any) -> Iterator[Callable[[], Any]]:
    """Run ``fn(*args)`` in a forked process while the ``with`` block runs; yield a function that waits
    for its value (or raises its exception here).

    The forked process takes the default action for SIGINT, SIGTERM and SIGHUP, ends with its parent
    (Linux ``PR_SET_PDEATHSIG``), writes only to its pipe (its standard streams are ``/dev/null``: the
    parent's may be a terminal with a progress bar, whose locks another thread held at the fork) and
    leaves by ``os._exit``. Leaving the block kills it if it is still there (an error or Ctrl-C in the
    parent) and always waits for it. Where there is no ``fork`` (or no process to be had),
    ``fn(*args)`` runs here when its value is first asked for: the same work, one core.

    ``fn``'s value and exception must pickle (they come back through a pipe).
    """
    try:
        if not hasattr(os, "fork") or not sys.platform.startswith("linux"):
            raise OSError("no fork")
        from multiprocessing.connection import Pipe

        reader, writer = Pipe(duplex=False)
    except OSError:
        done: list = []
        yield lambda: done[0] if done else done.append(fn(*args)) or done[0]
        return
    parent = os.getpid()
    try:
        pid = os.fork()
    except OSError:
        reader.close()
        writer.close()
        done = []
        yield lambda: done[0] if done else done.append(fn(*args)) or done[0]
        return
    if pid == 0:  # the forked process: compute, send, leave
        code = 0
        try:
            reader.close()
            for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
                signal.signal(sig, signal.SIG_DFL)
            try:
                import ctypes

                ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG = 1
            except Exception:  # noqa: BLE001 - without it the process still ends at its next write
                pass
            if os.getppid() != parent:
                os._exit(1)
            null = os.open(os.devnull, os.O_RDWR)
            for std in (0, 1, 2):
                os.dup2(null, std)
            sys.stdout = sys.stderr = open(os.devnull, "w")
            try:
                message = ("result", fn(*args))
            except BaseException as exc:  # noqa: BLE001 - raised in the parent
                message = ("error", exc)
            try:
                writer.send(message)
            except (pickle.PicklingError, TypeError, AttributeError) as exc:
                writer.send(("error", RuntimeError(f"{message[0]} does not pickle: {exc}")))
        except BaseException:  # noqa: BLE001 - the parent is gone (a broken pipe) or a signal
            code = 1
        finally:
            os._exit(code)
    writer.close()
    got: list = []

    def value() -> Any:
        if not got:
            try:
                got.append(reader.recv())
            except EOFError:
                got.append(("error", RuntimeError("the forked process ended without a result")))
        kind, payload = got[0]
        if kind == "error":
            raise payload
        return payload

    try:
        yield value
    finally:
        reader.close()
        if not got:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        with contextlib.suppress(ChildProcessError):
            os.waitpid(pid, 0)
