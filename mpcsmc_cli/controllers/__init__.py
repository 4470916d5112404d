"""Every controller behind one protocol (:class:`~mpcsmc_cli.controllers.base.Controller`).

``hybrid`` (the paper's law), ``mpc`` (MPC alone), ``smc`` (adaptive SMC
alone), ``pid`` (the paper's baseline) and ``open-loop`` (u = 0).
"""

from __future__ import annotations

from mpcsmc_cli.controllers.base import Controller, StepOutput
from mpcsmc_cli.errors import InputError

CONTROLLER_NAMES = ("hybrid", "mpc", "smc", "pid", "open-loop")
USES_MPC = frozenset({"hybrid", "mpc"})
USES_SMC = frozenset({"hybrid", "smc"})
#: Controllers beyond the paper's: opt-in in ``compare`` (``--controllers``), not in its default list.
EXTRA_CONTROLLER_NAMES = ("nmpc", "dsmc")
ALL_CONTROLLER_NAMES = CONTROLLER_NAMES + EXTRA_CONTROLLER_NAMES
#: Controllers whose per-sample wall time is recorded (``solve_s``) and whose timing has active-set fallbacks.
TIMED = frozenset({"nmpc", "dsmc"})


def make_controller(name: str) -> Controller:
    """A fresh controller by name; an unknown name is an :class:`InputError`."""
    if name == "hybrid":
        from mpcsmc_cli.controllers.hybrid import Hybrid

        return Hybrid()
    if name == "mpc":
        from mpcsmc_cli.controllers.mpc import MPCController

        return MPCController()
    if name == "smc":
        from mpcsmc_cli.controllers.smc import AdaptiveSMC

        return AdaptiveSMC()
    if name == "pid":
        from mpcsmc_cli.controllers.simple import PID

        return PID()
    if name == "nmpc":
        from mpcsmc_cli.controllers.nmpc import NMPC

        return NMPC()
    if name == "dsmc":
        from mpcsmc_cli.controllers.dsmc import DSMC

        return DSMC()
    if name == "open-loop":
        from mpcsmc_cli.controllers.simple import OpenLoop

        return OpenLoop()
    import difflib

    close = difflib.get_close_matches(name, ALL_CONTROLLER_NAMES, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise InputError("--controller", "controller", name,
                     "unknown controller; one of " + ", ".join(ALL_CONTROLLER_NAMES) + hint)


__all__ = ["ALL_CONTROLLER_NAMES", "CONTROLLER_NAMES", "EXTRA_CONTROLLER_NAMES", "TIMED", "Controller", "StepOutput", "make_controller", "USES_MPC", "USES_SMC"]
