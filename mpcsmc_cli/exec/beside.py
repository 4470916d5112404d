"""One piece of work in a forked copy of this process, beside the rest (the second core).

The report's rendering is single-threaded Python (matplotlib, the files of the
runs, WeasyPrint); on a machine with two cores half of it can run in a copy of
the process made by ``fork`` after the libraries are imported (no new
interpreter, nothing imported twice): the figures are shared between this
process and a copy, the PDF printer imports WeasyPrint in a copy while the
figures are drawn, and the report's closed-loop runs go to a copy while the
analysis runs here (:func:`mpcsmc_cli.studies.compare.compare_study` with
``runs_beside=True``). :mod:`.background` is the bound's job of the same kind,
with a thread as its fallback rather than this process.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import signal
import sys
import threading
import time
from typing import Any, Callable, Iterator, Sequence

from mpcsmc_cli.exec.background import die_with_parent, quiet_streams


def _interrupt(signum, frame):  # in the forked process: SIGINT, SIGTERM, SIGHUP end its work by its clean-up
    raise KeyboardInterrupt


@contextlib.contextmanager
def beside(fn: Callable[..., Any], *args: Any,
           progress: Callable[..., None] | None = None) -> Iterator[Callable[[], Any]]:
    """Run ``fn(*args)`` in a forked process while the ``with`` block runs; yield a function that waits
    for its value (or raises its exception here).

    With ``progress``, ``fn`` is called as ``fn(*args, progress=report)``: each ``report(*a)`` in the
    forked process reaches ``progress(*a)`` here, called from a thread of this process (named
    ``mpcsmc-beside``) as it arrives.

    In the forked process SIGINT, SIGTERM and SIGHUP raise KeyboardInterrupt (so its own clean-up runs:
    a process pool it made stops its workers), it is sent SIGTERM when its parent ends (Linux
    ``PR_SET_PDEATHSIG``), writes only to its pipe (its standard streams are ``/dev/null``: the
    parent's may be a terminal with a progress bar, whose locks another thread held at the fork) and
    leaves by ``os._exit``. Leaving the block while it still works (an error or Ctrl-C in the parent)
    sends it SIGTERM, then SIGKILL after 5 s; the block always waits for it. Where there is no ``fork`` (or no process to be had),
    ``fn`` runs here when its value is first asked for: the same work, one core.

    ``fn``'s value and exception must pickle (they come back through a pipe). The yielded function's
    ``forked`` attribute says whether ``fn`` runs in a process of its own.
    """
    kwargs = {} if progress is None else {"progress": progress}
    done: list = []

    def here() -> Any:  # no process: the work in this one, once
        if not done:
            done.append(fn(*args, **kwargs))
        return done[0]

    reader = writer = None
    if hasattr(os, "fork") and sys.platform.startswith("linux"):
        from multiprocessing.connection import Pipe

        reader, writer = Pipe(duplex=False)
    parent = os.getpid()
    try:
        pid = os.fork() if reader is not None else None
    except OSError:
        pid = None
    if pid is None:
        for end in (reader, writer):
            if end is not None:
                end.close()
        here.forked = False
        yield here
        return
    if pid == 0:  # the forked process: compute, send, leave
        code = 0
        try:
            reader.close()
            for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
                signal.signal(sig, _interrupt)
            die_with_parent(parent, signal.SIGTERM)  # SIGTERM: its own clean-up runs (a pool's workers end)
            quiet_streams()
            if progress is not None:
                kwargs["progress"] = lambda *a: writer.send(("progress", a))
            try:
                message = ("result", fn(*args, **kwargs))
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

    def receive() -> None:  # the messages until the value (or the end of the pipe)
        try:
            while not got:
                kind, payload = reader.recv()
                if kind != "progress":
                    got.append((kind, payload))
                elif progress is not None and not got:
                    try:
                        progress(*payload)
                    except BaseException as exc:  # noqa: BLE001 - raised by value(); the pipe is still read
                        got.append(("error", exc))
                        while reader.recv()[0] == "progress":
                            pass
        except (EOFError, OSError, pickle.UnpicklingError) as exc:
            if not got:
                got.append(("error", RuntimeError(f"the forked process ended without a result ({exc!r})")))

    thread = None
    if progress is not None:
        thread = threading.Thread(target=receive, name="mpcsmc-beside", daemon=True)
        thread.start()

    def value() -> Any:
        if thread is None:
            receive()
        while thread is not None and thread.is_alive():
            thread.join(0.2)  # in short waits: a Ctrl-C in the main thread is not held up
        kind, payload = got[0]
        if kind == "error":
            raise payload
        return payload

    value.forked = True
    try:
        yield value
    finally:
        if not got:  # still working: interrupted (its own clean-up runs: a pool's workers end), then killed
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGTERM)
            for _ in range(100):
                with contextlib.suppress(ChildProcessError):
                    if os.waitpid(pid, os.WNOHANG)[0] == 0:
                        time.sleep(0.05)
                        continue
                break
            else:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
        with contextlib.suppress(ChildProcessError):
            os.waitpid(pid, 0)
        if thread is not None:
            thread.join(1.0)  # the pipe's far end is gone: its read ends
        reader.close()


def message_pipe():
    """A one-way pipe of picklable messages, ``(reader, writer)``, between this process and a forked copy."""
    from multiprocessing.connection import Pipe

    return Pipe(duplex=False)


@contextlib.contextmanager
def shared_indices(order: "Sequence[int]") -> Iterator[Callable[[], int | None]]:
    """Hand out the indices of ``order`` (each below 256) one at a time to whichever process asks next.

    Yields ``take()``: the next index, or None when none is left. A copy forked inside the block
    (:func:`beside`) shares the queue, so this process and the copy each take the next piece of work
    not yet taken (a byte each in a pipe both read, a byte at a time).
    """
    data = bytes(order)  # ValueError for an index of 256 or more
    r, w = os.pipe()
    try:
        os.write(w, data)
        os.close(w)

        def take() -> int | None:
            b = os.read(r, 1)
            return b[0] if b else None

        yield take
    finally:
        os.close(r)
