"""The paper's nonlinear DC motor, its linearisation and its state-space model.

State x = [θ, ω, i] (rad, rad/s, A), input u (V), torque disturbance d (N·m)::

    θ̇ = ω
    ω̇ = (K i − b ω − f_nl(ω) + d) / J,     f_nl(v) = c tanh(a v)
    i̇ = (u − R i − K ω) / L

All functions are pure: they read a :class:`~mpcsmc_cli.scenario.PlantParams`
and plain floats or arrays.
"""

from __future__ import annotations

import math

import numpy as np

from mpcsmc_cli.scenario import PlantParams


def friction(v, p: PlantParams):
    """f_nl(v) = friction_coulomb · tanh(friction_slope · v) [N·m]; works on arrays."""
    return p.friction_coulomb * np.tanh(p.friction_slope * v)


def friction_slope_at(v, p: PlantParams):
    """df_nl/dv = c a (1 − tanh²(a v)); works on arrays."""
    th = np.tanh(p.friction_slope * v)
    return p.friction_coulomb * p.friction_slope * (1.0 - th * th)


def dynamics(t: float, x, u: float, d: float, p: PlantParams) -> np.ndarray:
    """ẋ = f(t, x, u, d) of the nonlinear motor (``t`` is unused: the plant is time-invariant)."""
    theta, omega, current = x
    return np.array(
        [
            omega,
            (p.K * current - p.b * omega - p.friction_coulomb * math.tanh(p.friction_slope * omega) + d) / p.J,
            (u - p.R * current - p.K * omega) / p.L,
        ]
    )


def jacobian(x, p: PlantParams, with_friction: bool = True) -> np.ndarray:
    """A(x0) = ∂f/∂x at x0; ``with_friction=False`` gives the paper's printed A."""
    omega = float(x[1])
    damping = p.b + (float(friction_slope_at(omega, p)) if with_friction else 0.0)
    return np.array(
        [
            [0.0, 1.0, 0.0],
            [0.0, -damping / p.J, p.K / p.J],
            [0.0, -p.K / p.L, -p.R / p.L],
        ]
    )


def input_matrix(p: PlantParams) -> np.ndarray:
    """B = ∂f/∂u = [0, 0, 1/L]ᵀ (3×1)."""
    return np.array([[0.0], [0.0], [1.0 / p.L]])


def output_matrix() -> np.ndarray:
    """C = [1, 0, 0]: the measured output is θ."""
    return np.array([[1.0, 0.0, 0.0]])


def linearize(x0, p: PlantParams, with_friction: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Linearisation about (x0, u = 0, d = 0): ẋ ≈ A x + B u + c0.

    Returns
    -------
    A, B, C : ndarray
        Jacobians (3×3, 3×1, 1×3).
    c0 : ndarray
        Affine remainder f(x0, 0, 0) − A x0 (3,), so the model is exact at x0.
    """
    x0 = np.asarray(x0, dtype=float)
    A = jacobian(x0, p, with_friction)
    c0 = dynamics(0.0, x0, 0.0, 0.0, p) - A @ x0
    return A, input_matrix(p), output_matrix(), c0


def euler_discretize(A: np.ndarray, B: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Forward Euler, as the paper: A_d = I + A Ts, B_d = B Ts."""
    return np.eye(A.shape[0]) + A * Ts, B * Ts


def state_space(x0, p: PlantParams, with_friction: bool = True):
    """python-control ``StateSpace`` of the linearisation at x0 (input u, output θ).

    The affine remainder is not part of the model (it is a constant input).
    """
    import control

    A, B, C, _ = linearize(x0, p, with_friction)
    return control.ss(A, B, C, np.zeros((1, 1)), inputs=["u"], outputs=["theta"], states=["theta", "omega", "i"])


def steady_speed(u: float, p: PlantParams, d: float = 0.0) -> float:
    """ω at which ω̇ = 0 and i̇ = 0 under constant u and d (a root of a monotone function).

    With i = (u − K ω)/R the torque balance is K(u − K ω)/R − b ω − f_nl(ω) + d = 0,
    strictly decreasing in ω, so bisection finds its unique root.
    """

    def g(w: float) -> float:
        return p.K * (u - p.K * w) / p.R - p.b * w - p.friction_coulomb * math.tanh(p.friction_slope * w) + d

    lo, hi = -1.0, 1.0
    while g(lo) < 0:
        lo *= 2
    while g(hi) > 0:
        hi *= 2
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if g(mid) > 0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
