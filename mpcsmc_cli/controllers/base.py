"""The controller protocol shared by every controller.

The closed loop (:func:`mpcsmc_cli.simulation.simulate`) alone owns time: it
calls ``reset`` once with the scenario and the sampled reference (which extends
``Np`` samples past the end, for the MPC's preview), then ``step(k, t, x)``
once per sample with the sample index, its time and the measured state.
Controllers keep no clock of their own; they read the reference at index k.

:func:`~mpcsmc_cli.simulation.simulate` takes a controller by name or any
object with ``name``, ``reset`` and ``step``; it asks it, by two optional
methods (looked up with ``getattr``, so a controller without them is a
complete controller):

``preview_samples(scenario) -> int``
    How many reference samples past the end the controller reads (default
    ``scenario.mpc.Np``; the nmpc's horizon may be longer).
``diagnostics(trajectory, plant) -> dict``
    Called once after the run with the recorded trajectory (the columns of
    :class:`~mpcsmc_cli.results.SimResult`, as arrays of the samples kept) and
    the plant the loop integrated (the truth, for quantities along the real
    motion). Any of these keys, all optional (see :class:`Diagnostics`):
    ``V``, ``V_dot`` (Lyapunov traces, arrays like the trajectory's; NaN
    columns when absent), ``solver_statistics`` (a controller that solves a
    problem per sample: then ``timing`` carries ``mpc_solve_us``, the summary
    of ``solve_s``, and ``active_set_fallbacks``; its ``failures``, counts by
    solver status, become ``solver_failures``), ``controller_info`` (a dict
    of design figures, reported as ``timing.controller_info``).
"""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol, TypedDict, runtime_checkable

import numpy as np

from mpcsmc_cli.reference import ReferenceSamples
from mpcsmc_cli.scenario import Scenario

NAN = math.nan


class StepOutput(NamedTuple):
    """What a controller computed at one sample (NaN where a field does not apply)."""

    u: float
    """Applied voltage, already within ±u_max."""
    u_mpc: float = NAN
    u_smc: float = NAN
    s: float = NAN
    k: float = NAN
    """Adaptive gain used at this sample."""
    fallback: bool = False
    """The MPC solve failed (or was declared failed) and a fallback was used."""
    solve_s: float = NAN
    """Wall time of the MPC (build + solve) at this sample, seconds."""
    d_hat: float = NAN
    """The disturbance observer's estimate of d at this sample [N·m] (NaN without an observer)."""


class SolverStatistics(TypedDict, total=False):
    """What a controller that solves a problem per sample counts over a run."""

    active_set_fallbacks: int
    """Samples where the fast active-set solve failed and the CVXPY problem was solved instead."""
    failures: dict[str, int]
    """Failed solves by solver status (``injected`` for ``mpc.fail_every``)."""


class Diagnostics(TypedDict, total=False):
    """The optional answer of ``controller.diagnostics(trajectory, plant)`` (module docstring)."""

    V: np.ndarray
    V_dot: np.ndarray
    solver_statistics: SolverStatistics
    controller_info: dict


@runtime_checkable
class Controller(Protocol):
    name: str

    def reset(self, scenario: Scenario, reference: ReferenceSamples) -> None:
        """Prepare for a new run; forget all internal state."""

    def step(self, k: int, t: float, x: tuple[float, float, float]) -> StepOutput:
        """Control at sample k (time t) from the measured state x = (θ, ω, i)."""


def saturate(u: float, u_max: float) -> float:
    """Clip u to [−u_max, u_max]."""
    return u_max if u > u_max else (-u_max if u < -u_max else u)


def sat(z: float) -> float:
    """The boundary-layer saturation sat(z) = clip(z, −1, 1)."""
    return 1.0 if z > 1.0 else (-1.0 if z < -1.0 else z)
