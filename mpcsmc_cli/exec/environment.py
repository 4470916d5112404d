"""Every environment variable mpcsmc reads, each with its meaning: the one place they are read.

None of them changes a result beyond round-off. They choose where and how the
work runs (a cluster, a thread, the compiled or the numpy MPC solver), where a
cache lives, or how much an internal error shows; the numbers are those of the
default either way, except the compiled MPC solver's, which agree with numpy's
to round-off (the last digits of the MPC and hybrid metrics; the compiled
kernel's own module, :mod:`mpcsmc_cli.controllers.compiled`, says when it is
taken).

======================================  ==========================================================
variable                                meaning
======================================  ==========================================================
``MPCSMC_DEBUG``                        set (any value): an internal error (exit 70) raises its
                                        traceback instead of the one line. Diagnosis only.
``MPCSMC_BOUND_THREAD``                 ``1``: the preview-optimal bound of ``analyze`` is solved
                                        on a thread of the command instead of a forked process
                                        (:mod:`mpcsmc_cli.exec.background`). Same numbers;
                                        diagnosis, and the way to time the two.
``MPCSMC_COMPILED``                     ``0`` numpy, ``1`` the numba-compiled MPC solver,
                                        ``auto`` (default) compiled on a warm cache for long runs.
                                        Compiled and numpy agree to round-off, not to the bit.
``MPCSMC_COMPILED_MIN_SAMPLES``         samples from which ``auto`` takes the compiled solver
                                        (default 20000). Same round-off caveat.
``DASK_SCHEDULER_ADDRESS``              the Dask scheduler ``compare`` and ``robust`` send their
                                        runs to when ``--scheduler-address`` is not given (Dask's
                                        own variable; :mod:`mpcsmc_cli.exec.cluster`). A cluster's
                                        larger batches can move MPC metrics at round-off.
``NUMBA_CACHE_DIR``, ``XDG_CACHE_HOME``  where the compiled kernel's cache lives (numba's own
                                        variable; else ``$XDG_CACHE_HOME/mpcsmc``, else
                                        ``~/.cache/mpcsmc``). Never the source tree.
``CC``                                  the C compiler of ``export`` (default ``cc``).
``COLUMNS``                             the terminal width ``scenario`` lays its text out for.
======================================  ==========================================================

``MPCSMC_PREVIEW`` is not an environment variable: it is the macro of the
exported C header that says how many reference samples past t_k a law reads.
"""

from __future__ import annotations

import os
from dataclasses import dataclass


@dataclass(frozen=True)
class Switch:
    """One environment variable: its name, what it means, and whether it can move a result."""

    name: str
    meaning: str
    moves_results: str = "no"

    def read(self, default: str = "") -> str:
        """The variable's value, or ``default`` when it is not set."""
        return os.environ.get(self.name, default)

    def is_set(self) -> bool:
        """Set to a non-empty value."""
        return bool(os.environ.get(self.name))


DEBUG = Switch("MPCSMC_DEBUG", "an internal error raises its traceback instead of the one line")
BOUND_THREAD = Switch("MPCSMC_BOUND_THREAD", "1: analyze's bound on a thread of the command, not a forked process")
COMPILED = Switch("MPCSMC_COMPILED", "0 numpy, 1 compiled, auto (default): the MPC solver's backend",
                  moves_results="round-off (compiled against numpy)")
COMPILED_MIN_SAMPLES = Switch("MPCSMC_COMPILED_MIN_SAMPLES", "samples from which auto takes the compiled solver",
                              moves_results="round-off (compiled against numpy)")
SCHEDULER = Switch("DASK_SCHEDULER_ADDRESS", "the Dask scheduler for compare and robust without --scheduler-address",
                   moves_results="round-off (a cluster's larger MPC batches)")
NUMBA_CACHE_DIR = Switch("NUMBA_CACHE_DIR", "where numba caches the compiled kernel")
XDG_CACHE_HOME = Switch("XDG_CACHE_HOME", "the user's cache folder (mpcsmc/ in it)")
CC = Switch("CC", "the C compiler of export (default cc)")
COLUMNS = Switch("COLUMNS", "the terminal width scenario lays its text out for")

SWITCHES = (DEBUG, BOUND_THREAD, COMPILED, COMPILED_MIN_SAMPLES, SCHEDULER, NUMBA_CACHE_DIR, XDG_CACHE_HOME, CC,
            COLUMNS)
"""Every environment variable the package reads (a test checks the package reads no other)."""

__all__ = ["BOUND_THREAD", "CC", "COLUMNS", "COMPILED", "COMPILED_MIN_SAMPLES", "DEBUG", "NUMBA_CACHE_DIR",
           "SCHEDULER", "SWITCHES", "Switch", "XDG_CACHE_HOME"]
