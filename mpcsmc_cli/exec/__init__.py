"""The execution room: the only part of mpcsmc that talks to the operating system about processes.

Where work runs, how it is stopped, and what the environment may switch. The
science (analysis, simulation, studies) hands functions in and gets numbers
back; it never forks, pipes, installs a signal handler or reads a variable of
the environment itself.

=====================  ======================================================================
module                 what it holds
=====================  ======================================================================
:mod:`.tasks`          :func:`~.tasks.run_tasks`: independent tasks in this process, on a local
                       process pool or on a Dask cluster behind one submit-and-cancel
                       :class:`~.tasks.Backend`; the one Ctrl-C policy; ``--jobs``
:mod:`.cluster`        the Dask backend: the scheduler's address, connecting, a lost scheduler
:mod:`.background`     :class:`~.background.BackgroundJob`: one function beside the caller
                       (``analyze``'s bound) in a forked process or on a thread
:mod:`.signals`        :data:`~.signals.interrupts`: SIGINT, SIGTERM, SIGHUP; the temporary
                       outputs an interrupted command removes; exit 130 (129)
:mod:`.children`       the child processes of this one, stopped so that none outlives a command
:mod:`.environment`    every environment variable mpcsmc reads, with its meaning
=====================  ======================================================================

This ``__init__`` imports nothing: ``python -m mpcsmc_cli`` loads
:mod:`.signals` first of all, before the CLI, and must not pay for the pool.
"""
