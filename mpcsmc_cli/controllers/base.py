"""The controller protocol shared by every controller.

The closed loop (:func:`mpcsmc_cli.simulation.simulate`) alone owns time: it
calls ``reset`` once with the scenario and the sampled reference (which extends
``Np`` samples past the end, for the MPC's preview), then ``step(k, t, x)``
once per sample with the sample index, its time and the measured state.
Controllers keep no clock of their own; they read the reference at index k.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol, runtime_checkable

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
