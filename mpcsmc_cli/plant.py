"""The paper's nonlinear DC motor, its linearisation and its state-space model.

State x = [θ, ω, i] (rad, rad/s, A), input u (V), torque disturbance d (N·m)::

    θ̇ = ω
    ω̇ = (K i − b ω − f_nl(ω) + d) / J,     f_nl(v) = c tanh(a v)
    i̇ = (u − R i − K ω) / L

These equations are typed once, in :func:`motor_rates` (and the friction in
:func:`friction` / :func:`friction_tangent`); every other module (the closed
loop's Euler and RK4 steps, the bound, the SMC's s and ṡ, the MPC's
linearisation and affine term, the flatness inputs) calls them. They work
on Python floats and on arrays alike: x of shape (..., 3) with a leading
batch axis, and parameters that are floats or arrays broadcastable against
x[..., 0] (``p`` is a :class:`~mpcsmc_cli.scenario.PlantParams` or any object
with its attributes, e.g. one whose ``K`` is an array of sampled plants).

``tanh`` is the caller's: ``math.tanh`` for a Python float (the per-sample
closed loop and the controllers, which must keep their arithmetic to the
bit), ``numpy.tanh`` (the default) for arrays. The two may differ in the
last ulp (numpy's vectorised tanh is not libm's), which is why the choice is
the caller's and not silently made here.

The sampled motor has one home too: :class:`EulerModel` (:func:`discrete_model`)
holds the forward-Euler coefficients the MPC, the NMPC and the bound predict
with, next to :func:`sampled_model`, the Euler or RK4 discretisation that
``analyze`` and ``robust`` close their loops on.

All functions are pure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from mpcsmc_cli.scenario import PlantParams


def friction(v, p: PlantParams, tanh=np.tanh):
    """f_nl(v) = friction_coulomb · tanh(friction_slope · v) [N·m]; works on arrays."""
    return p.friction_coulomb * tanh(p.friction_slope * v)


def friction_slope_at(v, p: PlantParams, tanh=np.tanh):
    """df_nl/dv = c a (1 − tanh²(a v)); works on arrays."""
    th = tanh(p.friction_slope * v)
    return p.friction_coulomb * p.friction_slope * (1.0 - th * th)


def friction_tangent(v, p: PlantParams, tanh=np.tanh):
    """(f_nl(v), f_nl'(v)) from one tanh: the friction's tangent at v (linearisations)."""
    th = tanh(p.friction_slope * v)
    return p.friction_coulomb * th, p.friction_coulomb * p.friction_slope * (1.0 - th * th)


def numpy_tanh(v: float) -> float:
    """numpy's tanh of a float, as a float: the friction's tanh of the bound's scalar rollout
    (:func:`mpcsmc_cli.analysis.bound.euler_rollout`), cheaper than numpy scalars there."""
    return float(np.tanh(v))


def motor_rates(omega, current, u, d, p: PlantParams, tanh=np.tanh):
    """(ω̇, i̇) of the motor: THE equations of the plant (θ̇ = ω needs no code).

    ω̇ = (K i − b ω − f_nl(ω) + d)/J and i̇ = (u − R i − K ω)/L, evaluated in
    exactly this order (the closed loop's results depend on it to the bit).
    Floats or arrays (broadcasting; parameters may be arrays too). A caller
    that wants ω̇ without the disturbance passes d = −0.0, which is an exact
    identity of floating-point addition (x + (−0.0) = x for every x,
    including +0.0), so its arithmetic is the same as if no d were added.
    """
    return ((p.K * current - p.b * omega - p.friction_coulomb * tanh(p.friction_slope * omega) + d) / p.J,
            (u - p.R * current - p.K * omega) / p.L)


def dynamics(t: float, x, u, d, p: PlantParams, tanh=None) -> np.ndarray:
    """ẋ = f(t, x, u, d) of the nonlinear motor (``t`` is unused: the plant is time-invariant).

    Parameters
    ----------
    x : array_like, shape (3,) or (..., 3)
        One state (θ, ω, i) or a batch of them along the leading axes.
    u, d : float or array broadcastable against x[..., 0]
    p : PlantParams or an object with its attributes (floats or broadcastable arrays)
    tanh : callable, optional
        Default: ``math.tanh`` for one state of floats (the closed loop's
        arithmetic), ``numpy.tanh`` for a batch (x with leading axes, or u, d
        or the parameters given as arrays; other parameters are taken as
        floats or arrays alike).

    Returns
    -------
    ndarray, shape (3,) or (..., 3)
    """
    if not (isinstance(x, np.ndarray) and x.ndim > 1 or isinstance(u, np.ndarray) or isinstance(d, np.ndarray)
            or isinstance(p.friction_slope, np.ndarray)):  # one state of floats: the per-sample path
        _, omega, current = x
        domega, dcurrent = motor_rates(omega, current, u, d, p, math.tanh if tanh is None else tanh)
        if not (isinstance(domega, np.ndarray) or isinstance(dcurrent, np.ndarray)):
            return np.array([omega, domega, dcurrent])
        # some parameter is an array: a batch of plants at one state
    x = np.asarray(x, dtype=float)
    omega, current = x[..., 1], x[..., 2]
    domega, dcurrent = motor_rates(omega, current, u, d, p, np.tanh if tanh is None else tanh)
    return np.stack(np.broadcast_arrays(omega, domega, dcurrent), axis=-1)


def required_current(w, wd, d, p: PlantParams, tanh=np.tanh):
    """The current that gives ω = w with ω̇ = wd under the torque d: (J ẇ + b w + f_nl(w) − d)/K.

    The inverse of the speed row of :func:`motor_rates` (flatness; d = 0.0 is
    an exact identity of the subtraction, for the d = 0 reference current).
    """
    return (p.J * wd + p.b * w + friction(w, p, tanh) - d) / p.K


def required_current_rate(w, wd, wdd, d_dot, p: PlantParams, tanh=np.tanh):
    """d/dt of :func:`required_current` along w(t): (J ẅ + b ẇ + f_nl'(w) ẇ − ḋ)/K."""
    return (p.J * wdd + p.b * wd + friction_slope_at(w, p, tanh) * wd - d_dot) / p.K


def required_voltage(w, current, current_rate, p: PlantParams):
    """The voltage that gives i̇ = current_rate at (ω, i) = (w, current): L i̇ + R i + K w
    (the inverse of the current row of :func:`motor_rates`)."""
    return p.L * current_rate + p.R * current + p.K * w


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


def rk4_discretize(A: np.ndarray, B: np.ndarray, Ts: float, substeps: int) -> tuple[np.ndarray, np.ndarray]:
    """The sampled model of ``substeps`` classical RK4 steps of h = Ts/substeps, u held over the sample.

    For ẋ = A x + B u with u constant, one RK4 step is exactly
    x⁺ = R(hA) x + h S(hA) B u with R(Z) = I + Z + Z²/2 + Z³/6 + Z⁴/24 and
    S(Z) = I + Z/2 + Z²/6 + Z³/24; ``substeps`` of them compose to
    A_d = R^n, B_d = (Σ_{j<n} R^j) h S B. This is the linear part of what
    :func:`mpcsmc_cli.simulation._rk4` integrates (so it is the plant the run
    simulates, to the linearisation), and it tends to the exact zero-order-hold
    discretisation (e^{A Ts}, ∫ e^{A τ} dτ B) as h → 0.
    """
    n = A.shape[0]
    h = Ts / substeps
    Z = A * h
    eye = np.eye(n)
    Z2 = Z @ Z
    Z3 = Z2 @ Z
    R = eye + Z + Z2 / 2 + Z3 / 6 + Z3 @ Z / 24
    S = eye + Z / 2 + Z2 / 6 + Z3 / 24
    step_B = h * S @ B
    Ad, Bd = eye, np.zeros_like(step_B)
    for _ in range(substeps):
        Ad, Bd = R @ Ad, R @ Bd + step_B
    return Ad, Bd


def sampled_model(A: np.ndarray, B: np.ndarray, simulation) -> tuple[np.ndarray, np.ndarray, str]:
    """The discretisation of ẋ = A x + B u that a run integrates: the one place that chooses it.

    ``simulation`` is the scenario's ``[simulation]`` (``Ts``, ``integrator``,
    ``substeps``). Forward Euler (:func:`euler_discretize`) for
    ``integrator = "euler"``, the RK4 sub-steps of the run
    (:func:`rk4_discretize`, ≈ the exact ZOH model) for ``"rk4"``. Used by
    ``analyze``'s discrete loops and ``robust``'s linear stability, so that
    both judge the plant the simulation integrates.

    Returns (A_d, B_d, a short name of the discretisation for the notes).
    """
    Ts = simulation.Ts
    if simulation.integrator == "rk4":
        Ad, Bd = rk4_discretize(A, B, Ts, simulation.substeps)
        return Ad, Bd, f"RK4 ({simulation.substeps} sub-steps a sample, u held: the run's integrator)"
    Ad, Bd = euler_discretize(A, B, Ts)
    return Ad, Bd, "forward-Euler"


@dataclass(frozen=True)
class EulerModel:
    """The motor's forward-Euler step over Ts, x⁺ = x + Ts f(x, u, d), as the predicting controllers use it.

    The one discrete model of the motor: the MPC (:mod:`mpcsmc_cli.controllers.mpc`,
    its C solve and compiled kernel through the condensed QP's constants), the
    NMPC (:mod:`mpcsmc_cli.controllers.nmpc`) and the bound's tangent QP
    (:mod:`mpcsmc_cli.analysis.bound`) read their coefficients here. With the
    friction replaced by its tangent (slope s, speed row's affine term c)::

        θ⁺ = θ + Ts ω
        ω⁺ = m ω + a01 i + c,       m = 1 − Ts (b + s)/J
        i⁺ = a10 ω + a11 i + beta u

    Each coefficient is one expression, evaluated once in :meth:`__post_init__`
    in the order written there (the results depend on it to the bit):
    ``a01`` = (Ts K)/J, ``a10`` = ((−Ts) K)/L, ``a11`` = 1 − (Ts R)/L,
    ``beta`` = Ts/L and ``ts_over_j`` = Ts/J (the torque's gain in the speed
    row). The speed row (m, c) depends on the linearisation. Its three forms
    are the same quantities rounded in different orders, each the one its
    caller's results were computed with: :meth:`speed_row` (the MPC's, at one
    point) m = 1 − (Ts (b + s))/J, c = (Ts (s ω0 − f))/J; :meth:`speed_rows_along`
    (the NMPC's, along a trajectory) the same m, c = (Ts/J)(s ω̄ − f + d);
    :meth:`speed_rows_tangent` (the bound's, from a given tangent s ω + o)
    m = 1 − (Ts/J)(b + s), c = (Ts/J)(d − o). The MPC's C solve
    (``mpc_c.c``, checked against numpy to the bit when it loads) and numba
    kernel (``mpc_kernel.py``, to round-off in the tests) repeat
    :meth:`speed_row`'s two expressions per sample in their own language; their
    other coefficients come from here. :meth:`prediction` is the matrix form
    A_d = I + A Ts, B_d = B Ts, c = Ts c0 (:func:`euler_discretize` of
    :func:`linearize`, entries rounded as (K/J) Ts, so not equal to ``a01`` to
    the bit). The discretisation ``analyze`` and ``robust`` close their loops
    on, Euler or the run's RK4 sub-steps, is :func:`sampled_model`.

    ``p`` holds floats (a :class:`~mpcsmc_cli.scenario.PlantParams`); the
    speed-row methods take ω as a float or an array (a horizon, a batch of runs).
    """

    p: PlantParams
    Ts: float
    a01: float = field(init=False)
    a10: float = field(init=False)
    a11: float = field(init=False)
    beta: float = field(init=False)
    ts_over_j: float = field(init=False)

    def __post_init__(self):
        p, Ts = self.p, self.Ts
        set_ = object.__setattr__
        set_(self, "a01", Ts * p.K / p.J)
        set_(self, "a10", -Ts * p.K / p.L)
        set_(self, "a11", 1.0 - Ts * p.R / p.L)
        set_(self, "beta", Ts / p.L)
        set_(self, "ts_over_j", Ts / p.J)

    def speed_row(self, omega0, tanh=np.tanh, online: bool = True):
        """(m, c) of the speed row linearised at ω0 (the MPC's): 1 + Ts A(x0)[1, 1] = 1 − Ts (b + f_nl'(ω0))/J
        and the affine term Ts (f(x0, 0, 0) − A(x0) x0)[1] = Ts (f_nl'(ω0) ω0 − f_nl(ω0))/J; with
        ``online`` False the model without friction, (1 − Ts b/J, 0)."""
        p, Ts = self.p, self.Ts
        if online:
            fric, slope = friction_tangent(omega0, p, tanh)
            return self._damped(slope), Ts * (slope * omega0 - fric) / p.J
        return 1.0 - Ts * p.b / p.J, 0.0

    def _damped(self, slope):
        """1 − Ts (b + slope)/J: the speed row's ω coefficient with the friction's tangent slope."""
        return 1.0 - self.Ts * (self.p.b + slope) / self.p.J

    def speed_rows_along(self, omega_bar, d, tanh=np.tanh):
        """(m_j, c_j) of the speed rows linearised along ω̄_j with the torque d_j (the NMPC's):
        m_j as :meth:`speed_row`'s, c_j = (Ts/J) (f_nl'(ω̄_j) ω̄_j − f_nl(ω̄_j) + d_j)."""
        fric, slope = friction_tangent(omega_bar, self.p, tanh)
        return self._damped(slope), self.ts_over_j * (slope * omega_bar - fric + d)

    def speed_rows_tangent(self, slope, offset, d):
        """(m_k, c_k) of the speed rows for the friction's tangent f_nl(ω) ≈ slope ω + offset and the torque d
        (the bound's): m_k = 1 − (Ts/J)(b + slope), c_k = (Ts/J)(d − offset)."""
        return 1.0 - self.ts_over_j * (self.p.b + slope), self.ts_over_j * (d - offset)

    def disturbance_term(self, d):
        """Ts d/J: what a torque d held over the sample adds to the speed row's affine term."""
        return self.Ts * d / self.p.J

    def input_column(self) -> np.ndarray:
        """B_d = B Ts (3×1), as :func:`euler_discretize` forms it."""
        return input_matrix(self.p) * self.Ts

    def prediction(self, x, online: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A_d, B_d, c) at the state x in matrix form: the Euler step of :func:`linearize` at x (``online``),
        or of the paper's printed A without friction with c = 0."""
        A, B, _, c0 = linearize(np.asarray(x, dtype=float), self.p, with_friction=online)
        Ad, Bd = euler_discretize(A, B, self.Ts)
        c = self.Ts * c0 if online else np.zeros(3)
        return Ad, Bd, c


def discrete_model(p: PlantParams, Ts: float) -> EulerModel:
    """The motor's forward-Euler model over Ts (:class:`EulerModel`)."""
    return EulerModel(p, Ts)


def state_space(x0, p: PlantParams, with_friction: bool = True):
    """python-control ``StateSpace`` of the linearisation at x0 (input u, output θ).

    The affine remainder is not part of the model (it is a constant input).
    """
    import control

    A, B, C, _ = linearize(x0, p, with_friction)
    return control.ss(A, B, C, np.zeros((1, 1)), inputs=["u"], outputs=["theta"], states=["theta", "omega", "i"])


def steady_speed(u: float, p: PlantParams, d: float = 0.0) -> float:
    """ω at which ω̇ = 0 and i̇ = 0 under constant u and d (the root of a monotone function).

    With i = (u − K ω)/R (i̇ = 0) the speed row of :func:`motor_rates` is
    strictly decreasing in ω. A bracket doubles until it changes sign, then
    bisection on the floats narrows it to the two adjacent floats lo < hi
    with ω̇(lo) > 0 ≥ ω̇(hi) (floating-point ω̇), and the result is their
    midpoint rounded to even: defined to the bit, the float v0.1's bisection
    returned on the bundled scenarios.

    Not :func:`scipy.optimize.brentq` (which the tests use as the reference,
    and which lands on the same pair once its root is stepped to the sign
    change): importing ``scipy.optimize`` costs about 0.6 s of CPU, paid by
    every ``compare`` and ``report`` for this one scalar, while the bisection
    reaches the adjacent floats in about 60 evaluations of ω̇ on the bundled
    scenarios (0.1 ms), at most about 1100 (a root at 0: 1.4 ms).
    """

    def g(w: float) -> float:
        return motor_rates(w, (u - p.K * w) / p.R, u, d, p, math.tanh)[0]

    lo, hi = -1.0, 1.0
    while g(lo) <= 0 and math.isfinite(lo):
        lo *= 2
    while g(hi) > 0 and math.isfinite(hi):
        hi *= 2
    if not (g(lo) > 0 and g(hi) <= 0):  # no sign change among finite speeds (ω̇ not finite): no root
        return math.nan
    # invariant: g(lo) > 0 >= g(hi); the midpoint of two floats lies between them unless they are adjacent
    while True:
        mid = 0.5 * (lo + hi)
        if not lo < mid < hi:
            mid = lo + 0.5 * (hi - lo)  # lo + hi overflows or rounds onto an end
            if not lo < mid < hi:
                break
        if g(mid) > 0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
