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

The batched closed loop (:func:`~mpcsmc_cli.simulation.simulate_batch`)
advances B independent runs (seeds, plant samples) together. A controller
that can do so vectorised has three more optional methods; one without them
is run as B copies of itself, element by element, so every controller works:

``reset_batch(scenario, reference, n)``
    Prepare n independent runs (each its own state: gain, integrator, plan).
``step_batch(k, t, X, active) -> BatchOutput``
    Control of every run at sample k from X = (θ, ω, i), three arrays of
    shape (n,); ``active`` (bool, shape (n,)) marks the runs still going (the
    others stopped: their rows hold anything, NaN included, and their outputs
    are ignored). Element b must equal, to the bit, what ``step`` of a single
    run gives at the same state: so the friction's tanh is
    :func:`libm_tanh` (``math.tanh`` per element; ``numpy.tanh`` differs in
    the last ulp), and ``min``/``max``/saturation keep the scalar comparison
    order (:func:`saturate_batch`, :func:`sat_batch`).
``diagnostics_batch(b, trajectory, plant) -> dict``
    What ``diagnostics`` gives for run b alone.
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
    backend: str
    """Which solve ran (the MPC's: ``c``, ``numpy`` or ``cvxpy``; reported as ``timing.mpc_backend``)."""


class Diagnostics(TypedDict, total=False):
    """The optional answer of ``controller.diagnostics(trajectory, plant)`` (module docstring)."""

    V: np.ndarray
    V_dot: np.ndarray
    solver_statistics: SolverStatistics
    controller_info: dict


class BatchOutput(NamedTuple):
    """:class:`StepOutput` of a batch of runs: arrays of shape (n,); None where a field is NaN for every run."""

    u: np.ndarray
    u_mpc: np.ndarray | None = None
    u_smc: np.ndarray | None = None
    s: np.ndarray | None = None
    k: np.ndarray | None = None
    fallback: np.ndarray | None = None
    solve_s: np.ndarray | None = None
    d_hat: np.ndarray | None = None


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


def saturate_batch(u: np.ndarray, u_max: float) -> np.ndarray:
    """:func:`saturate` element by element: the same value for every float (NaN stays NaN, −0.0 stays −0.0,
    since ``maximum``/``minimum`` propagate NaN and return u itself unless the bound is strictly beyond it)."""
    return np.minimum(np.maximum(u, -u_max), u_max)


def sat_batch(z: np.ndarray) -> np.ndarray:
    """:func:`sat` element by element (the same value as the scalar for every float, as :func:`saturate_batch`)."""
    return np.minimum(np.maximum(z, -1.0), 1.0)


def libm_tanh(a: np.ndarray) -> np.ndarray:
    """``math.tanh`` of every element of a 1-D array (numpy's vectorised tanh may differ in the last ulp): libm's
    tanh over the array in C (:func:`.mpc_c.tanh_kernel`, the same function math.tanh calls) where the C
    library loads, else math.tanh element by element."""
    from mpcsmc_cli.controllers.mpc_c import tanh_kernel

    kernel = tanh_kernel()
    if kernel is None:
        return np.fromiter(map(math.tanh, a.tolist()), dtype=float, count=a.shape[0])
    a = np.ascontiguousarray(a, dtype=float)
    out = np.empty(a.shape[0])
    kernel(a.shape[0], a.ctypes.data, out.ctypes.data)
    return out
