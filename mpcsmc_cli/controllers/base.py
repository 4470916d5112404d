"""The controller protocol shared by every controller.

The closed loop (:func:`mpcsmc_cli.simulation.simulate_batch`) alone owns time: it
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

The loop advances B runs together (B seeds, B plant samples; one run is a batch of one), and a
controller of this package steps all of them at once: it has ``batch_axis = True`` and

``reset(scenario, reference, n=1)``
    Prepare n independent runs (each its own state: gain, integrator, plan).
``step(k, t, x, active=None) -> StepOutput``
    Control of every run at sample k from x = (θ, ω, i). The values of a batch are floats when
    n = 1 and arrays of shape (n,) otherwise (numpy's per-call cost on arrays of one element is
    over ten times the float arithmetic's, and one run is the common case); the arithmetic is
    the same code for both, and the few operations that are not arithmetic (tanh, saturation,
    min/max, where) come from :func:`batch_ops`, chosen once in ``reset``. ``active`` (bool,
    shape (n,)) marks the runs still going (the others stopped: their rows hold anything, NaN
    included, and their outputs are ignored). Element b equals, to the bit, what a batch of one
    gives at the same state: so the friction's tanh is :func:`libm_tanh` (``math.tanh`` per
    element; ``numpy.tanh`` differs in the last ulp), and ``min``/``max``/saturation keep the
    scalar comparison order (:class:`ArrayOps`). The fields of its :class:`StepOutput` are then
    arrays of shape (n,) (``u`` always; a field that does not apply may stay the float NaN).
``diagnostics(trajectory, plant, b=0) -> dict``
    What the post-processing above gives for run b.

Any other object with ``name``, ``reset(scenario, reference)`` and ``step(k, t, x)`` (a user's
controller, and the ``nmpc``: its sample is a real-time-iteration solve of each run's own linearisation,
plan, warm start and observer, so a batch axis would be a loop over its runs, which is what this is) is
run as one copy per run of the batch, element by element (a batch of one: the object itself), so every
controller works.
"""

from __future__ import annotations

import functools
import math
from typing import NamedTuple, Protocol, TypedDict, runtime_checkable

import numpy as np

from mpcsmc_cli.reference import ReferenceSamples
from mpcsmc_cli.scenario import Scenario

NAN = math.nan


class StepOutput(NamedTuple):
    """What a controller computed at one sample (NaN where a field does not apply): floats for a batch of
    one run, arrays of shape (n,) for a batch of n (a field that applies to no run may stay NaN)."""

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


#: ``StepOutput`` from the tuple of all its fields, in their order, without the Python-level ``__new__`` of a
#: NamedTuple (what its ``_make`` does): for the controllers that fill every field at every sample.
step_output = functools.partial(tuple.__new__, StepOutput)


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


class FloatOps:
    """The operations of :func:`batch_ops` on a batch of one run: its values are Python floats."""

    tanh = staticmethod(math.tanh)
    saturate = staticmethod(saturate)
    sat = staticmethod(sat)
    abs = staticmethod(abs)
    #: min(a, b) is b where b < a, else a; max(a, b) is b where b > a, else a (:class:`ArrayOps` the same)
    minimum = staticmethod(min)
    maximum = staticmethod(max)
    floor = staticmethod(math.floor)
    #: round half to even, as numpy's rint
    rint = staticmethod(round)
    any = staticmethod(bool)

    @staticmethod
    def where(cond, a, b):
        return a if cond else b

    @staticmethod
    def full(n: int, value: float) -> float:
        return value

    @staticmethod
    def put(a, runs, b):
        """a with the elements of ``runs`` taken from b (a batch of one: ``runs`` is [0], so b)."""
        return b

    @staticmethod
    def scatter(n: int, runs, values):
        """The batch value that is ``values`` at ``runs`` and NaN elsewhere (a batch of one: values[0])."""
        return values[0]

    @staticmethod
    def item(x, b: int):
        """Run b's values of a batch value (or of a tuple of them) as floats."""
        return x

    peak = staticmethod(abs)
    """The largest |v| over the runs (NaN when any is NaN)."""

    copysign = staticmethod(math.copysign)

    finite = staticmethod(math.isfinite)
    """Whether every run's value is finite (on a batch: a finite sum; a sum can overflow, so look closer)."""


class ArrayOps:
    """The operations of :func:`batch_ops` on a batch of n > 1 runs: arrays of shape (n,), element by element
    the value :class:`FloatOps` gives (the same IEEE operations; NaN and −0.0 alike)."""

    tanh = staticmethod(libm_tanh)
    saturate = staticmethod(saturate_batch)
    sat = staticmethod(sat_batch)
    abs = staticmethod(np.abs)
    any = staticmethod(np.any)
    where = staticmethod(np.where)
    full = staticmethod(np.full)
    copysign = staticmethod(np.copysign)

    @staticmethod
    def minimum(a, b):
        return np.where(b < a, b, a)

    @staticmethod
    def maximum(a, b):
        return np.where(b > a, b, a)

    @staticmethod
    def floor(a):
        return np.floor(a) + 0.0  # + 0.0: -0.0 as math.floor gives it, 0.0

    @staticmethod
    def rint(a):
        return np.rint(a) + 0.0

    @staticmethod
    def put(a, runs, b):
        a[runs] = b[runs]
        return a

    @staticmethod
    def scatter(n: int, runs, values):
        a = np.full(n, NAN)
        a[runs] = values
        return a

    @staticmethod
    def item(x, b: int):
        if isinstance(x, tuple):
            return tuple(float(v[b]) for v in x)
        return float(x[b])

    @staticmethod
    def peak(v) -> float:
        return np.maximum.reduce(np.abs(v))

    @staticmethod
    def finite(u) -> bool:
        return math.isfinite(np.add.reduce(u))


def batch_ops(n: int) -> type[FloatOps] | type[ArrayOps]:
    """The operations on a batch of n runs' values: :class:`FloatOps` for one run, :class:`ArrayOps` for more."""
    return FloatOps if n == 1 else ArrayOps


def batch_column(N: int, B: int, dtype=float):
    """An empty record of N samples of a batch value: a list (of NaN, or False) for one run, whose stores of
    floats cost less than numpy's and leave nothing for the garbage collector; else an (N, B) array, written
    a sample's row at a time."""
    fill = False if dtype is bool else NAN
    return [fill] * N if B == 1 else np.full((N, B), fill, dtype=dtype)
