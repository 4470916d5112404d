"""Run independent tasks on this machine or on a Dask cluster; results come back in task order.

One engine for every command that fans out closed-loop runs (``robust``, and
``compare`` when it is given a scheduler address). A task is ``(fn, args)``
with ``fn`` a module-level function (so it pickles by reference) and the
result of ``fn(*args)`` is put back in the task's place: the output never
depends on where or in which order the tasks ran.

Where the tasks run
-------------------
``address`` given (``--scheduler-address tcp://host:port``, default from the
environment variable ``DASK_SCHEDULER_ADDRESS``)
    An existing Dask cluster (``dask scheduler`` and ``dask worker ADDR``;
    the workers need ``mpcsmc_cli`` importable). Connecting waits at most
    :data:`SCHEDULER_TIMEOUT_S` seconds; an unreachable scheduler is an
    :class:`~mpcsmc_cli.errors.InputError` (one line, exit code 2).
    Ctrl-C (KeyboardInterrupt) cancels every future not yet finished before the
    client is closed, so the cluster is left with nothing of this run.
no address, ``jobs`` > 1
    A local :class:`concurrent.futures.ProcessPoolExecutor` of ``jobs``
    processes (they ignore SIGINT; on Ctrl-C the parent cancels the queued
    tasks and waits for the running ones).
``jobs`` = 1
    In this process, one task after the other.
"""

from __future__ import annotations

import os
import signal
from typing import Any, Callable, Sequence

from mpcsmc_cli.errors import InputError

SCHEDULER_TIMEOUT_S = 10.0
"""Seconds to wait for a Dask scheduler before giving up (exit code 2)."""

ENV_SCHEDULER = "DASK_SCHEDULER_ADDRESS"

Task = tuple[Callable[..., Any], tuple]
ProgressFn = Callable[[int, int], None]


def scheduler_address(explicit: str | None = None) -> str | None:
    """The Dask scheduler to use: ``explicit``, else ``$DASK_SCHEDULER_ADDRESS``, else None (local)."""
    if explicit is not None and explicit.strip():
        return explicit.strip()
    env = os.environ.get(ENV_SCHEDULER, "").strip()
    return env or None


def _ignore_sigint() -> None:
    # Ctrl-C reaches the whole process group; the parent alone handles it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _call(fn: Callable[..., Any], args: tuple) -> Any:
    return fn(*args)


def run_tasks(tasks: Sequence[Task], jobs: int = 1, address: str | None = None,
              progress: ProgressFn | None = None) -> list[Any]:
    """Run every task and return the results in task order.

    Parameters
    ----------
    tasks : sequence of (callable, tuple)
        Module-level functions and their arguments.
    jobs : int
        Local worker processes (ignored with ``address``).
    address : str, optional
        A Dask scheduler address; None runs locally.
    progress : callable, optional
        ``progress(done, total)`` after each finished task (and once with 0).

    Raises
    ------
    InputError
        The scheduler cannot be reached within :data:`SCHEDULER_TIMEOUT_S`.
    """
    total = len(tasks)
    if progress is not None:
        progress(0, total)
    if address is not None:
        return _run_dask(tasks, address, progress)
    if jobs <= 1 or total <= 1:
        out = []
        for i, (fn, args) in enumerate(tasks):
            out.append(fn(*args))
            if progress is not None:
                progress(i + 1, total)
        return out
    return _run_pool(tasks, jobs, progress)


def _run_pool(tasks: Sequence[Task], jobs: int, progress: ProgressFn | None) -> list[Any]:
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    total = len(tasks)
    results: list[Any] = [None] * total
    executor = ProcessPoolExecutor(max_workers=min(jobs, total), initializer=_ignore_sigint)
    futures = {}
    try:
        for i, (fn, args) in enumerate(tasks):
            futures[executor.submit(_call, fn, args)] = i
        pending, done = set(futures), 0
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                results[futures[fut]] = fut.result()
                done += 1
                if progress is not None:
                    progress(done, total)
    except BaseException:
        for fut in futures:
            fut.cancel()
        executor.shutdown(wait=True, cancel_futures=True)
        raise
    executor.shutdown(wait=True)
    return results


def connect(address: str, timeout: float = SCHEDULER_TIMEOUT_S):
    """A ``distributed.Client`` on ``address``, or InputError within ``timeout`` seconds."""
    import logging

    from distributed import Client
    from distributed.comm.addressing import parse_address, parse_host_port

    try:  # a malformed address fails here, before a Client exists (a half-made one complains at exit)
        scheme, location = parse_address(address)
        if scheme in ("tcp", "tls", "ws", "wss"):
            parse_host_port(location)
    except (ValueError, TypeError) as exc:
        raise InputError("--scheduler-address", "scheduler-address", address,
                         f"not a Dask scheduler address such as tcp://host:8786 ({' '.join(str(exc).split())})"
                         ) from None
    # a failed connection logs retries at WARNING; the InputError below is the one line the user sees
    logger = logging.getLogger("distributed")
    level = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        return Client(address, timeout=timeout, set_as_default=False)
    except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, ValueError (a malformed address), ...
        detail = " ".join(str(exc).split())[:160] or exc.__class__.__name__
        raise InputError("--scheduler-address", "scheduler-address", address,
                         f"no Dask scheduler reachable within {timeout:g} s ({exc.__class__.__name__}: {detail})"
                         ) from None
    finally:
        logger.setLevel(level)


def _run_dask(tasks: Sequence[Task], address: str, progress: ProgressFn | None) -> list[Any]:
    from distributed import as_completed

    client = connect(address)
    futures = []
    try:
        # pure=False: every submission is a new key, so two runs never share results on the cluster
        futures = [client.submit(_call, fn, args, pure=False) for fn, args in tasks]
        done = 0
        for _fut in as_completed(futures, loop=client.loop):
            done += 1
            if progress is not None:
                progress(done, len(tasks))
        return client.gather(futures)
    except BaseException:
        if futures:
            client.cancel(futures, force=True)
        raise
    finally:
        client.close()


__all__ = ["ENV_SCHEDULER", "SCHEDULER_TIMEOUT_S", "connect", "run_tasks", "scheduler_address"]
