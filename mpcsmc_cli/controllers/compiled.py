"""Whether the fast MPC solves in C (:mod:`.mpc_c`) or with numpy: the same moves to the bit either way.

``MPCSMC_COMPILED=auto`` (the default, also when unset or empty) takes the C solve of :mod:`.mpc_c`
wherever it loads (a C compiler, numpy's and scipy's OpenBLAS, and its self-check against numpy);
``MPCSMC_COMPILED=0`` keeps the numpy path: a diagnosis switch, "numpy instead of C, the same
results". Any other value is bad input (a one-line error, exit 2); ``1``, which chose a numba kernel
that agreed with numpy only to round-off, is refused by name since that kernel is gone.

The C library's cache lives in :func:`cache_base` (the user's cache, never beside the sources).
"""

from __future__ import annotations

from pathlib import Path

from mpcsmc_cli.exec import environment

ENV_SWITCH = environment.COMPILED.name


def mode() -> str:
    """``"0"`` or ``"auto"`` from ``MPCSMC_COMPILED`` (anything else is an error)."""
    raw = environment.COMPILED.read("auto")
    value = raw.strip().lower() or "auto"
    if value not in ("0", "auto"):
        from mpcsmc_cli.errors import InputError

        reason = ("the numba MPC kernel was removed (it agreed with numpy only to round-off); "
                  "expected 0 (numpy) or auto (C where it loads, the same results)") if value == "1" else \
            "expected 0 (numpy) or auto (C where it loads, the same results)"
        raise InputError("environment", ENV_SWITCH, raw, reason)
    return value


def use_c() -> bool:
    """Whether the fast MPC may take the C solve in this process (``MPCSMC_COMPILED`` is not ``0``)."""
    return mode() == "auto"


def cache_base() -> Path:
    """``$XDG_CACHE_HOME/mpcsmc``, else ``~/.cache/mpcsmc``: the user's cache, never the package's folder."""
    return Path(environment.XDG_CACHE_HOME.read() or Path.home() / ".cache") / "mpcsmc"
