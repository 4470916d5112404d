"""Every environment variable mpcsmc reads, each with its meaning: the one place they are read.

None of them changes a result, to the bit. They choose where and how the work
runs (a cluster, a thread, the MPC's solve in C or with numpy), where a cache
lives, or how much an internal error shows; the numbers are those of the
default either way (the C solve is the numpy path's arithmetic to the bit, and
a batch of MPC runs, local or on a cluster, equals its single runs:
:mod:`mpcsmc_cli.controllers.mpc`).

======================================  ==========================================================
variable                                meaning
======================================  ==========================================================
``MPCSMC_DEBUG``                        set (any value): an internal error (exit 70) raises its
                                        traceback instead of the one line. Diagnosis only.
``MPCSMC_BOUND_THREAD``                 ``1``: the preview-optimal bound of ``analyze`` is solved
                                        on a thread of the command instead of a forked process
                                        (:mod:`mpcsmc_cli.exec.background`). Same numbers;
                                        diagnosis, and the way to time the two.
``MPCSMC_COMPILED``                     ``auto`` (default): the fast MPC solves in C
                                        (:mod:`mpcsmc_cli.controllers.mpc_c`) where it loads, else
                                        numpy; ``0``: numpy always. The same results to the bit;
                                        diagnosis, and the way to time the two.
``DASK_SCHEDULER_ADDRESS``              the Dask scheduler ``compare`` and ``robust`` send their
                                        runs to when ``--scheduler-address`` is not given (Dask's
                                        own variable; :mod:`mpcsmc_cli.exec.cluster`). Same
                                        numbers as local runs.
``XDG_CACHE_HOME``                      where the MPC's compiled C library is cached
                                        (``$XDG_CACHE_HOME/mpcsmc``, else ``~/.cache/mpcsmc``).
                                        Never the source tree.
``CC``                                  the C compiler of ``export`` and of the MPC's C solve
                                        (default ``cc``; none found: the numpy path, same results).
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
COMPILED = Switch("MPCSMC_COMPILED", "auto (default): the MPC's solve in C where it loads, else numpy; 0: numpy")
SCHEDULER = Switch("DASK_SCHEDULER_ADDRESS", "the Dask scheduler for compare and robust without --scheduler-address")
XDG_CACHE_HOME = Switch("XDG_CACHE_HOME", "the user's cache folder (mpcsmc/ in it)")
CC = Switch("CC", "the C compiler of export and of the MPC's C solve (default cc)")
COLUMNS = Switch("COLUMNS", "the terminal width scenario lays its text out for")

SWITCHES = (DEBUG, BOUND_THREAD, COMPILED, SCHEDULER, XDG_CACHE_HOME, CC, COLUMNS)
"""Every environment variable the package reads (a test checks the package reads no other)."""

__all__ = ["BOUND_THREAD", "CC", "COLUMNS", "COMPILED", "DEBUG", "SCHEDULER", "SWITCHES", "Switch",
           "XDG_CACHE_HOME"]
