"""Adaptive sliding-mode control, its sliding variable and the Lyapunov traces.

Surfaces (``smc.surface``, paper-notes item 1), with e = r − θ:

``error-derivatives`` (default)
    s = λ1 e + λ2 ė + λ3 ë, ė = ṙ − ω, ë = r̈ − (K i − b ω − f_nl(ω))/J
    (ë from the model at the measured state, without the unknown d).
    ∂ṡ/∂u = −λ3 K/(J L) < 0. Sliding dynamics λ3 p² + λ2 p + λ1 = 0.
``paper-literal``
    s = λ1 e + λ2 ė + λ3 i, as the paper's formula is printed. ∂ṡ/∂u = λ3/L > 0.

Speed mode (``reference.quantity = "speed"``), with e = r − ω:

``error-derivatives``
    s = λ1 e + λ2 ė, ė = ṙ − (K i − b ω − f_nl(ω))/J (ω̇ from the model at
    the measured state, without d); λ3 is not used. The speed's relative
    degree to u is two (u → i → ω), one lower than the position's, so one
    derivative of e already brings in the current, whose derivative holds
    u: ∂ṡ/∂u = −λ2 K/(J L) < 0, and s has relative degree one as it must for
    a first-order sliding mode. Sliding dynamics λ2 p + λ1 = 0 (e decays with
    rate λ1/λ2). The literal surface is a position reading only; the loader
    refuses it in speed mode.

The reaching law takes its sign from ∂ṡ/∂u so that s ṡ < 0 outside the
boundary layer: u_SMC = −sign(∂ṡ/∂u) k sat(s/η). For the literal surface that
is the paper's −k sat(s/η); for the error-derivative surface it is +k sat(s/η).

Gain laws (``smc.adaptation``, paper-notes item 2), the control using k_n:

``integral``  k_{n+1} = min(k_max, k_n + γ |s_n| Ts)  (can only grow)
``sigma``     k_{n+1} = clip(k_n + Ts (γ |s_n| − σ (k_n − k0)), k0, k_max)
"""

from __future__ import annotations

import math

import numpy as np

from mpcsmc_cli.controllers.base import StepOutput, batch_ops
from mpcsmc_cli.plant import friction_slope_at, motor_rates
from mpcsmc_cli.reference import ReferenceSamples
from mpcsmc_cli.scenario import PlantParams, Scenario, SMCParams


def du_sensitivity(smc: SMCParams, p: PlantParams, quantity: str = "position") -> float:
    """∂ṡ/∂u of the chosen surface (a constant)."""
    if quantity == "speed":
        return -smc.lam[1] * p.K / (p.J * p.L)
    lam3 = smc.lam[2]
    if smc.surface == "error-derivatives":
        return -lam3 * p.K / (p.J * p.L)
    return lam3 / p.L


def model_acceleration(omega, current, p: PlantParams, tanh=np.tanh):
    """ω̇ of the model without the disturbance, (K i − b ω − f_nl(ω))/J (the surface's ë or ė term).

    The speed row of :func:`mpcsmc_cli.plant.motor_rates` with d = −0.0 (an
    exact identity of the addition, so this is the d-free expression to the bit).
    """
    return motor_rates(omega, current, 0.0, -0.0, p, tanh)[0]


def sliding_variable(x, r, rd, rdd, smc: SMCParams, p: PlantParams, quantity: str = "position"):
    """s at states x = (θ, ω, i) (arrays of shape (3, n) or a 3-sequence) and reference samples."""
    theta, omega, current = x[0], x[1], x[2]
    l1, l2, l3 = smc.lam
    if quantity == "speed":
        return l1 * (r - omega) + l2 * (rd - model_acceleration(omega, current, p, np.tanh))
    e = r - theta
    ed = rd - omega
    if smc.surface == "error-derivatives":
        edd = rdd - model_acceleration(omega, current, p, np.tanh)
        return l1 * e + l2 * ed + l3 * edd
    return l1 * e + l2 * ed + l3 * current


def sliding_derivative(x, u, d, rd, rdd, rddd, smc: SMCParams, p: PlantParams, quantity: str = "position",
                       truth: PlantParams | None = None):
    """ṡ along the true dynamics: the time derivative of :func:`sliding_variable`.

    Uses the applied u and the actual disturbance d of each sample, so it is the
    derivative of the recorded s signal along the continuous-time trajectory.
    ``p`` is the model that defines s (the controller's ``[model]``: its ë
    term); ``truth`` the plant the state moves by (default ``p``), which gives
    ω̇ and i̇. ṡ = λ1 ė + λ2 ë + λ3 (r⃛ − ġ_model), ġ_model = (K i̇ − (b + f_nl'(ω)) ω̇)/J
    with the model's K, b, f_nl, J and the true ω̇, i̇.
    """
    pt = p if truth is None else truth
    omega, current = x[1], x[2]
    l1, l2, l3 = smc.lam
    omega_dot, current_dot = motor_rates(omega, current, u, d, pt)
    if quantity == "speed":
        g_dot = (p.K * current_dot - (p.b + friction_slope_at(omega, p)) * omega_dot) / p.J
        return l1 * (rd - omega_dot) + l2 * (rdd - g_dot)
    ed = rd - omega
    edd = rdd - omega_dot
    if smc.surface == "error-derivatives":
        g_dot = (p.K * current_dot - (p.b + friction_slope_at(omega, p)) * omega_dot) / p.J
        return l1 * ed + l2 * edd + l3 * (rddd - g_dot)
    return l1 * ed + l2 * edd + l3 * current_dot


def gain_rate(s, k, smc: SMCParams):
    """k̇ of the gain law (zero where k is pinned at k_max and would grow)."""
    s = np.asarray(s, dtype=float)
    k = np.asarray(k, dtype=float)
    rate = smc.gamma * np.abs(s)
    if smc.adaptation == "sigma":
        rate = rate - smc.sigma * (k - smc.k0)
    pinned_hi = (k >= smc.k_max) & (rate > 0)
    pinned_lo = (k <= smc.k0) & (rate < 0)
    return np.where(pinned_hi | pinned_lo, 0.0, rate)


def lyapunov(s, k, s_dot, smc: SMCParams):
    """V = ½ s² + (k − k*)²/(2γ) and V̇ = s ṡ + (k − k*) k̇/γ.

    With the integral law and k below k_max, k̇/γ = |s| and V̇ is the paper's
    s ṡ + (k − k*)|s|; where k is pinned at k_max the gain does not move and
    the second term is zero.
    """
    s = np.asarray(s, dtype=float)
    k = np.asarray(k, dtype=float)
    V = 0.5 * s * s + (k - smc.k_star) ** 2 / (2.0 * smc.gamma)
    V_dot = s * np.asarray(s_dot, dtype=float) + (k - smc.k_star) * gain_rate(s, k, smc) / smc.gamma
    return V, V_dot


def lyapunov_traces(trajectory: dict, scenario: Scenario, reference: ReferenceSamples, truth: PlantParams) -> dict:
    """{``V``, ``V_dot``} along a recorded run whose s is finite somewhere ({} when the SMC never ran).

    ṡ (:func:`sliding_derivative`) at the recorded states, with the applied u
    and the actual d, of the model's surface (``scenario.model_plant``) along
    the ``truth`` the loop integrated; :func:`lyapunov` then gives V and V̇.
    """
    s = trajectory["s"]
    if not np.isfinite(s).any():
        return {}
    n = len(s)
    x = (trajectory["theta"], trajectory["omega"], trajectory["current"])
    s_dot = sliding_derivative(x, trajectory["u"], trajectory["d"], reference.rd[:n],
                               reference.rdd[:n], reference.rddd[:n], scenario.smc, scenario.model_plant,
                               scenario.reference.quantity, truth=truth)
    V, V_dot = lyapunov(s, trajectory["k"], s_dot, scenario.smc)
    return {"V": V, "V_dot": V_dot}


class AdaptiveSMC:
    """Adaptive SMC alone: u = sat(u_SMC)."""

    name = "smc"
    batch_axis = True

    def reset(self, scenario: Scenario, reference: ReferenceSamples, n: int = 1) -> None:
        """n runs, each its own adaptive gain (``self.k``: a float for one run, an array of shape (n,))."""
        self._scenario, self._reference = scenario, reference
        self.smc = scenario.smc
        self.p = scenario.model_plant
        self.Ts = scenario.simulation.Ts
        self.u_max = scenario.actuator.u_max
        # Python lists: indexing them gives floats, much cheaper in the per-sample path than numpy scalars
        self._r, self._rd, self._rdd = reference.r.tolist(), reference.rd.tolist(), reference.rdd.tolist()
        self._speed = scenario.reference.quantity == "speed"
        self.sign = -math.copysign(1.0, du_sensitivity(self.smc, self.p, scenario.reference.quantity))
        ops = batch_ops(n)
        self.k = ops.full(n, self.smc.k0)
        l1, l2, l3 = self.smc.lam
        self._lam = (l1, l2, l3)
        self._literal = self.smc.surface == "paper-literal"
        self._sigma = self.smc.adaptation == "sigma"
        self._tanh, self._sat, self._saturate = ops.tanh, ops.sat, ops.saturate
        self._abs, self._min, self._max = ops.abs, ops.minimum, ops.maximum

    def surface(self, k: int, x):
        """s at sample k (:func:`sliding_variable` of every run, with the loop's tanh)."""
        p = self.p
        theta, omega, current = x
        l1, l2, l3 = self._lam
        if self._speed:
            g = motor_rates(omega, current, 0.0, -0.0, p, self._tanh)[0]  # model_acceleration, one call less
            return l1 * (self._r[k] - omega) + l2 * (self._rd[k] - g)
        e = self._r[k] - theta
        ed = self._rd[k] - omega
        if self._literal:
            return l1 * e + l2 * ed + l3 * current
        g = motor_rates(omega, current, 0.0, -0.0, p, self._tanh)[0]  # model_acceleration, one call less
        return l1 * e + l2 * ed + l3 * (self._rdd[k] - g)

    def control(self, k: int, x):
        """(u_SMC, s, k_n) at sample k; advances the gain to k_{n+1}.

        ``min``/``max`` of the law are :class:`~mpcsmc_cli.controllers.base.FloatOps`' (the builtins) or
        :class:`~mpcsmc_cli.controllers.base.ArrayOps`' (the same comparisons), so a NaN s gives the same.
        """
        s = self.surface(k, x)
        gain = self.k
        u = self.sign * gain * self._sat(s / self.smc.eta)
        c = self.smc
        if self._sigma:
            nxt = gain + self.Ts * (c.gamma * self._abs(s) - c.sigma * (gain - c.k0))
            self.k = self._min(c.k_max, self._max(c.k0, nxt))
        else:
            self.k = self._min(c.k_max, gain + c.gamma * self._abs(s) * self.Ts)
        return u, s, gain

    def step(self, k: int, t: float, x, active=None) -> StepOutput:
        u, s, gain = self.control(k, x)
        return StepOutput(u=self._saturate(u, self.u_max), u_smc=u, s=s, k=gain)

    def diagnostics(self, trajectory: dict, plant: PlantParams, b: int = 0) -> dict:
        """The Lyapunov traces V, V̇ of run b (:func:`lyapunov_traces`: they depend on its trajectory alone)."""
        return lyapunov_traces(trajectory, self._scenario, self._reference, plant)
