"""Independent tasks run in this process, on a local process pool or on a Dask cluster: one interface.

A task is ``(fn, args)`` with ``fn`` a module-level function (so it pickles by
reference); :func:`run_tasks` puts the result of ``fn(*args)`` back in the
task's place, so the output never depends on where or in which order the tasks
ran. Every command that fans out work (``compare``'s runs through
:func:`mpcsmc_cli.runner.run_all`, ``robust``, the implementation sweep) calls it.

Where the tasks run (:func:`open_backend`)
------------------------------------------
``address`` given (``--scheduler-address`` or ``$DASK_SCHEDULER_ADDRESS``)
    :class:`~mpcsmc_cli.exec.cluster.DaskBackend`.
no address, ``jobs`` > 1 and more than one task
    :class:`PoolBackend`: a :class:`concurrent.futures.ProcessPoolExecutor` of
    at most ``jobs`` forked workers.
otherwise
    :class:`SerialBackend`: in this process, one task after the other, in order.

Each is a :class:`Backend`: ``submit`` a task, take the ``finished`` ones as
they come, ``cancel`` what is left (or ``close`` after the last).

The one Ctrl-C policy
---------------------
Ctrl-C reaches the whole process group; the parent alone handles it
(:mod:`mpcsmc_cli.exec.signals`): pool workers ignore SIGINT and take the
default action for SIGTERM and SIGHUP. On any exception in the parent
(KeyboardInterrupt, a failed task) :func:`run_tasks` cancels the backend: the
pool's workers are stopped at once, not waited for (a graceful shutdown hung: a
worker blocked writing its result to a pipe that the pool's thread no longer
read, and queued tasks were worked off before exit), a cluster's unfinished
futures are cancelled. The exception then goes on to the command, which
removes its temporary output and exits 130 (:mod:`mpcsmc_cli.cli`).
"""

from __future__ import annotations

import os
import signal
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any, Callable, Iterator, Protocol, Sequence

from mpcsmc_cli.errors import InputError
from mpcsmc_cli.exec.children import stop_child_processes

Task = tuple[Callable[..., Any], tuple]
ProgressFn = Callable[[int, int], None]


class Backend(Protocol):
    """Where tasks run: submit now, collect as they finish, cancel what is left."""

    def submit(self, fn: Callable[..., Any], args: tuple) -> Any:
        """Start ``fn(*args)`` (or queue it); a handle for :meth:`finished`."""

    def finished(self, handles: Sequence[Any]) -> Iterator[tuple[Any, Any]]:
        """``(handle, result)`` of each task as it finishes; a task's exception is raised here."""

    def cancel(self) -> None:
        """Stop every task not yet finished and release the workers (after an exception)."""

    def close(self) -> None:
        """Release the workers after the last task."""


class SerialBackend:
    """In this process, each task when :meth:`finished` reaches it, in the order submitted."""

    def __init__(self) -> None:
        self._tasks: list[Task] = []

    def submit(self, fn: Callable[..., Any], args: tuple) -> int:
        self._tasks.append((fn, args))
        return len(self._tasks) - 1

    def finished(self, handles: Sequence[int]) -> Iterator[tuple[int, Any]]:
        for h in handles:
            fn, args = self._tasks[h]
            yield h, fn(*args)

    def cancel(self) -> None:
        self._tasks.clear()

    def close(self) -> None:
        self._tasks.clear()


def _worker_init() -> None:
    # Ctrl-C reaches the whole process group; the parent alone handles it and
    # stops the pool, so workers do not die mid-pickle with tracebacks.
    # SIGTERM and SIGHUP end a worker at once (the parent stops its workers with SIGTERM).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for name in ("SIGTERM", "SIGHUP"):
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), signal.SIG_DFL)


class PoolBackend:
    """A local pool of ``workers`` processes, forked from this one (they inherit what it imported)."""

    def __init__(self, workers: int):
        self._executor = ProcessPoolExecutor(max_workers=workers, initializer=_worker_init)

    def submit(self, fn: Callable[..., Any], args: tuple):
        return self._executor.submit(fn, *args)

    def finished(self, handles: Sequence) -> Iterator[tuple[Any, Any]]:
        pending = set(handles)
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                yield fut, fut.result()

    def cancel(self) -> None:
        # the futures are not cancelled first: the pool marks them broken itself once its workers are
        # gone, and cancelling them races with that (InvalidStateError in the pool's thread)
        stop_child_processes()
        self._executor.shutdown(wait=False)

    def close(self) -> None:
        self._executor.shutdown(wait=True)


def open_backend(jobs: int, address: str | None, n_tasks: int,
                 warm: Callable[[], None] | None = None) -> Backend:
    """The backend for ``n_tasks`` tasks (module docstring); ``warm()`` runs first in this process
    when a pool is forked from it, so that every worker inherits what it imports."""
    if address is not None:
        from mpcsmc_cli.exec.cluster import DaskBackend  # distributed: imported only for a cluster

        return DaskBackend(address)
    if jobs <= 1 or n_tasks <= 1:
        return SerialBackend()
    if warm is not None:
        warm()
    return PoolBackend(min(jobs, n_tasks))


def run_tasks(tasks: Sequence[Task], jobs: int = 1, address: str | None = None,
              progress: ProgressFn | None = None, weights: Sequence[int] | None = None,
              warm: Callable[[], None] | None = None) -> list[Any]:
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
        ``progress(done, total)`` once with 0, then after each finished task.
    weights : sequence of int, optional
        What each task counts for in ``progress`` (default 1 each: ``total`` is the number of tasks).
    warm : callable, optional
        Run in this process before a local pool is forked (:func:`open_backend`).

    Raises
    ------
    InputError
        The scheduler cannot be reached (:data:`~mpcsmc_cli.exec.cluster.SCHEDULER_TIMEOUT_S`).
    EnvironmentFailure
        The scheduler was lost during the run.
    """
    weights = [1] * len(tasks) if weights is None else list(weights)
    total, done = sum(weights), 0
    if progress is not None:
        progress(0, total)
    results: list[Any] = [None] * len(tasks)
    backend = open_backend(jobs, address, len(tasks), warm)
    try:
        index = {}
        for i, (fn, args) in enumerate(tasks):
            index[backend.submit(fn, args)] = i
        for handle, value in backend.finished(list(index)):
            i = index[handle]
            results[i] = value
            done += weights[i]
            if progress is not None:
                progress(done, total)
    except BaseException:
        backend.cancel()
        raise
    backend.close()
    return results


def check_jobs(jobs: int | None) -> int:
    """``None`` → the number of cores; otherwise an integer >= 1."""
    if jobs is None:
        return max(1, os.cpu_count() or 1)
    import numpy as np

    if isinstance(jobs, bool) or not isinstance(jobs, (int, np.integer)) or jobs < 1:
        raise InputError("--jobs", "jobs", jobs, "must be an integer >= 1")
    return int(jobs)


__all__ = ["Backend", "PoolBackend", "SerialBackend", "Task", "check_jobs", "open_backend", "run_tasks"]
