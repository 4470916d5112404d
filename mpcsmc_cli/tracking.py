"""What the loop regulates: the position θ or the speed ω (``reference.quantity``).

This module is the one place every controller and analysis asks what is
tracked; a new controller (e.g. a nonlinear MPC) needs only these functions
to support both quantities:

================  ==========================  =================================
                  ``position`` (the paper)    ``speed``
================  ==========================  =================================
error             e = r − θ  [rad]            e = r − ω  [rad/s]
output row C      [1, 0, 0]                   [0, 1, 0]
state target      [r, ṙ, i_ref(ṙ, r̈)]         [0 (θ untracked), r, i_ref(r, ṙ)]
i_ref             (J r̈ + b ṙ + f_nl(ṙ))/K      (J ṙ + b r + f_nl(r))/K
================  ==========================  =================================

i_ref is the current the model needs to follow r exactly when d = 0 (the
motor is flat in θ: ω = θ̇, and J ω̇ = K i − b ω − f_nl(ω)). In speed mode θ
is not regulated: its target column holds 0 and every cost gives it weight 0.
The reference samples (:class:`~mpcsmc_cli.reference.ReferenceSamples`) are
always in the tracked quantity's unit: r [rad] or [rad/s] and its derivatives.
"""

from __future__ import annotations

import numpy as np

from mpcsmc_cli.plant import required_current
from mpcsmc_cli.scenario import MPCParams, PlantParams

QUANTITIES = ("position", "speed")
STATE_INDEX = {"position": 0, "speed": 1}
"""Index of the tracked quantity in the state x = [θ, ω, i]."""
UNITS = {"position": "rad", "speed": "rad/s"}
SYMBOLS = {"position": "θ", "speed": "ω"}
TRAJECTORY_COLUMN = {"position": "theta", "speed": "omega"}
"""The trajectory column that holds the tracked quantity."""


def tracked_index(quantity: str) -> int:
    """0 for the position θ, 1 for the speed ω."""
    return STATE_INDEX[quantity]


def output_row(quantity: str) -> np.ndarray:
    """C (1×3) of the tracked output: [1, 0, 0] (θ) or [0, 1, 0] (ω)."""
    C = np.zeros((1, 3))
    C[0, STATE_INDEX[quantity]] = 1.0
    return C


def unit(quantity: str) -> str:
    """The unit of the tracked quantity and of e: ``rad`` or ``rad/s``."""
    return UNITS[quantity]


def tracking_error(x, r, quantity: str):
    """e = r − θ or r − ω; x of shape (3,) or (3, n) (or the trajectory's state columns)."""
    return r - x[STATE_INDEX[quantity]]


def reference_current(r, rd, rdd, p: PlantParams, quantity: str = "position"):
    """i_ref, the current that makes the model follow r exactly (d = 0)."""
    if quantity == "speed":
        return required_current(r, rd, 0.0, p)
    return required_current(rd, rdd, 0.0, p)


def state_targets(reference, p: PlantParams, quantity: str = "position") -> np.ndarray:
    """x_ref at every sample, shape (n, 3) (see the module table)."""
    i_ref = reference_current(reference.r, reference.rd, reference.rdd, p, quantity)
    if quantity == "speed":
        return np.column_stack([np.zeros_like(reference.r), reference.r, i_ref])
    return np.column_stack([reference.r, reference.rd, i_ref])


def state_weights(mpc: MPCParams, quantity: str = "position") -> np.ndarray:
    """Diagonal W of a tracking cost Σ (x − x_ref)ᵀ W (x − x_ref).

    ``mpc.tracking = "output"``: the tracked quantity's own diagonal entry of
    Q on its row alone, (Q[0], 0, 0) for θ, (0, Q[1], 0) for ω.
    ``"state"``: Q, with θ's weight set to 0 in speed mode (θ is not tracked).
    """
    j = STATE_INDEX[quantity]
    if mpc.tracking == "output":
        w = np.zeros(3)
        w[j] = mpc.Q[j]
        return w
    w = np.array(mpc.Q, dtype=float)
    w[:j] = 0.0
    return w


__all__ = ["QUANTITIES", "STATE_INDEX", "SYMBOLS", "TRAJECTORY_COLUMN", "UNITS", "output_row", "reference_current",
           "state_targets", "state_weights", "tracked_index", "tracking_error", "unit"]
