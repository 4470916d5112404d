"""Disturbance observers on the model residual (the ``[observer]`` section).

At sample k the controller knows the measured states x_{k−1}, x_k and the
voltage u_{k−1} it applied. Inverting the speed equation of the motor it
believes in (``scenario.model_plant``, forward Euler over Ts) gives the
torque that must have acted over the last sample,

    z_k = J (ω_k − ω_{k−1}) / Ts − J f_ω(x_{k−1}, u_{k−1}, d = 0),

with f_ω the speed row of :func:`mpcsmc_cli.plant.dynamics`. For the
scenario's Euler plant and an exact model z_k is d_{k−1} itself (with its
noise); any model error shows up in it too, which is what an observer of a
lumped disturbance is for.

The disturbance is modelled as d(t) = φ(t)ᵀ c with unknown coefficients c:

``constant``  φ = [1]                          (a held estimate)
``harmonic``  φ = [1, sin(w t), cos(w t)]      (a constant plus a sinusoid of the
                                               known frequency w; amplitude and
                                               phase unknown)

and c is estimated by a Kalman filter with a random-walk model
c_{k+1} = c_k + q_k, q ~ N(0, process_std² I), and z_k = φ(t_{k−1})ᵀ c_k + v_k,
v ~ N(0, measurement_std²), c ~ N(0, initial_std² I) at t = 0. (With
process_std → 0 it is recursive least squares over the whole past; a larger
process_std forgets faster.) The estimate at time t, and its forecast over a
prediction horizon, is φ(t)ᵀ ĉ: exact for the deterministic part of the
scenario's disturbance once ĉ has converged, since that part lies in the
model's span.
"""

from __future__ import annotations

import math

import numpy as np

from mpcsmc_cli.plant import dynamics
from mpcsmc_cli.scenario import Scenario


class DisturbanceObserver:
    """Kalman filter of the coefficients of d(t) = φ(t)ᵀ c from the model residual.

    Parameters
    ----------
    scenario : Scenario
        Reads ``observer`` (kind and tuning), ``disturbance.frequency`` (when
        ``observer.frequency`` is 0), ``model_plant`` and ``simulation.Ts``.
    """

    def __init__(self, scenario: Scenario):
        ob = scenario.observer
        if ob.kind not in ("constant", "harmonic"):
            raise ValueError(f"no observer for kind {ob.kind!r}")
        self.kind = ob.kind
        self.w = ob.frequency if ob.frequency > 0 else scenario.disturbance.frequency
        self.model = scenario.model_plant
        self.Ts = scenario.simulation.Ts
        self.n = 1 if ob.kind == "constant" else 3
        self.q = ob.process_std ** 2
        self.r = ob.measurement_std ** 2
        self.p0 = ob.initial_std ** 2
        self._qI = self.q * np.eye(self.n)
        self.reset()

    def reset(self) -> None:
        """Forget everything: ĉ = 0, covariance initial_std² I, no previous sample."""
        self.c = np.zeros(self.n)
        self.P = np.eye(self.n) * self.p0
        self._prev: tuple[float, tuple[float, float, float], float] | None = None
        self.last_residual = math.nan

    def regressor(self, t) -> np.ndarray:
        """φ(t): shape (n,) for a scalar t, (len(t), n) for an array."""
        t = np.asarray(t, dtype=float)
        if self.kind == "constant":
            return np.ones(t.shape + (1,))
        wt = self.w * t
        return np.stack([np.ones_like(t), np.sin(wt), np.cos(wt)], axis=-1)

    def residual(self, x_prev, u_prev: float, x) -> float:
        """z = J (ω − ω_prev)/Ts − J f_ω(x_prev, u_prev, 0): the torque the model misses [N·m]."""
        J = self.model.J
        return J * (x[1] - x_prev[1]) / self.Ts - J * float(dynamics(0.0, x_prev, u_prev, 0.0, self.model)[1])

    def update(self, t: float, x, u_prev: float | None) -> None:
        """Take in the measured state x at time t (u_prev: the voltage applied since the previous call).

        The first call only stores x; every later one is a Kalman measurement
        update with the residual of the sample that just ended, preceded by the
        random-walk time update.
        """
        x = (float(x[0]), float(x[1]), float(x[2]))
        if self._prev is not None and u_prev is not None:
            t_prev, x_prev, _ = self._prev
            z = self.residual(x_prev, u_prev, x)
            self.last_residual = z
            if self.n == 1:
                phi = np.ones(1)
            else:
                wt = self.w * t_prev
                phi = np.array((1.0, math.sin(wt), math.cos(wt)))
            P = self.P + self._qI
            Pphi = P @ phi
            gain = Pphi / (phi @ Pphi + self.r)
            self.c = self.c + gain * (z - phi @ self.c)
            self.P = P - np.outer(gain, Pphi)
        self._prev = (t, x, math.nan)

    def estimate(self, t: float) -> float:
        """d̂(t) = φ(t)ᵀ ĉ [N·m]."""
        return float(self.regressor(t) @ self.c)

    def forecast(self, t: np.ndarray) -> np.ndarray:
        """d̂ at the times t (the prediction over a horizon) [N·m]."""
        return self.regressor(t) @ self.c


def observer_wanted(scenario: Scenario, enabled: bool) -> bool:
    """Whether :func:`make_observer` makes an observer: ``enabled`` and ``observer.kind`` not ``none``."""
    return enabled and scenario.observer.kind != "none"


def make_observer(scenario: Scenario, enabled: bool) -> DisturbanceObserver | None:
    """The scenario's observer when :func:`observer_wanted`, else None."""
    if not observer_wanted(scenario, enabled):
        return None
    return DisturbanceObserver(scenario)
