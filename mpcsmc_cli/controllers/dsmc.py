"""Discrete-time sliding-mode control with Gao's reaching law (``dsmc``, the ``[dsmc]`` section).

Gao, Wang & Homaifa, "Discrete-time variable structure control systems",
IEEE Trans. Ind. Electron. 42(2):117-122, 1995.

Sliding variable, with x_ref = [r, ṙ, i_ref] (position mode, the paper):

    s_k = σᵀ (x_ref,k − x_k),   σ = [λ1, λ2, 1],
    i_ref = (J r̈ + b ṙ + f_nl(ṙ) − d̂)/K   (the current the model needs to follow r under d̂).

Speed mode (``reference.quantity = "speed"``): s = λ1 (r − ω) + (i_ref − i) with
the speed-mode i_ref of :func:`mpcsmc_cli.tracking.reference_current` (minus d̂/K)
and a single surface pole, λ1 = (p − b/J) J/K.

On s = 0 the current error is −λ1 e − λ2 ė, and the (continuous) error
dynamics are p² + (b/J + λ2 K/J) p + λ1 K/J = 0; the surface puts a double
pole at −p with p = ``surface_pole_Ts``/Ts:  λ1 = p² J/K, λ2 = (2p − b/J) J/K.

The control makes the model's one-step prediction of s follow the reaching law

``gao``        s_{k+1} = (1 − qTs) s_k − εTs sgn(s_k)
``saturated``  s_{k+1} = (1 − qTs) s_k − εTs sat(s_k/φ),  φ = εTs/(1 − qTs)
               (identical outside |s| < φ, deadbeat s_{k+1} = 0 inside: no chattering)

with q = ``reaching_rate_Ts``/Ts and ε = ``switching_gain``. The prediction is
the Euler step of the model (``scenario.model_plant``) from the measured
state, x̂_{k+1} = x_k + Ts f(x_k, u_k, d̂_k), which is affine in u_k
(σᵀ B Ts = Ts/L), so u_k follows in closed form and is then clipped to
±u_max. d̂ is the disturbance observer's estimate (:mod:`.observer`), zero
without it.

Quasi-sliding band (Gao et al. 1995): under the ``gao`` law, once s has
crossed zero, it settles in the two-cycle s_{k+1} = −s_k, i.e.
|s| = εTs/(2 − qTs): a band of width 2εTs/(2 − qTs) (:func:`quasi_sliding_band`).
A run reports it beside the measured one (``timing.json`` → ``controller_info``,
``simulate --json`` → ``controller_info``).
"""

from __future__ import annotations

import math
import time

import numpy as np

from mpcsmc_cli import tracking
from mpcsmc_cli.controllers.base import StepOutput, batch_ops
from mpcsmc_cli.controllers.observer import make_observer
from mpcsmc_cli.plant import motor_rates
from mpcsmc_cli.reference import ReferenceSamples
from mpcsmc_cli.scenario import DSMCParams, PlantParams, Scenario


def surface_coefficients(params: DSMCParams, p: PlantParams, Ts: float,
                         quantity: str = "position") -> tuple[float, float]:
    """(λ1, λ2) of the surface with a double pole at −surface_pole_Ts/Ts.

    Speed mode: s = λ1 (r − ω) + (i_ref − i) with a single pole, λ1 = (p − b/J) J/K, λ2 = 0.
    """
    pole = params.surface_pole_Ts / Ts
    if quantity == "speed":
        return (pole - p.b / p.J) * p.J / p.K, 0.0
    return pole * pole * p.J / p.K, (2.0 * pole - p.b / p.J) * p.J / p.K


def quasi_sliding_band(params: DSMCParams, Ts: float) -> float:
    """Width 2εTs/(2 − qTs) of the quasi-sliding band of Gao's reaching law (units of s)."""
    qTs = params.reaching_rate_Ts
    return 2.0 * params.switching_gain * Ts / (2.0 - qTs)


def boundary_layer(params: DSMCParams, Ts: float) -> float:
    """φ = εTs/(1 − qTs) of the saturated law (0 when ε = 0)."""
    return params.switching_gain * Ts / (1.0 - params.reaching_rate_Ts)


class DSMC:
    """The ``dsmc`` controller (see the module docstring)."""

    name = "dsmc"
    batch_axis = True

    def reset(self, scenario: Scenario, reference: ReferenceSamples, n: int = 1) -> None:
        """n runs, each its own observer (when on), previous voltage and record of s."""
        prm = scenario.dsmc
        self.p = p = scenario.model_plant
        self.Ts = Ts = scenario.simulation.Ts
        self.u_max = scenario.actuator.u_max
        quantity = scenario.reference.quantity
        self.lam1, self.lam2 = surface_coefficients(prm, p, Ts, quantity)
        self.idx = tracking.tracked_index(quantity)
        self.decay = 1.0 - prm.reaching_rate_Ts
        self.eps_Ts = prm.switching_gain * Ts
        self.phi = boundary_layer(prm, Ts)
        self.gao = prm.reaching == "gao"
        self.band = quasi_sliding_band(prm, Ts)
        # the tracked output's reference and its derivatives, one sample of preview past the end
        self.r, self.rd, self.rdd = reference.r, reference.rd, reference.rdd
        self.i_ff = tracking.reference_current(reference.r, reference.rd, reference.rdd, p, quantity)
        self.observers = [make_observer(scenario, scenario.dsmc.observer == "on") for _ in range(n)]
        self.observer = self.observers[0]
        self.u_prev = None
        self._s: list = []
        self._n = n
        self._ops = batch_ops(n)
        #: samples each run was stepped (a batch's runs stop at their own sample), None for one run
        self._steps = np.zeros(n, dtype=np.intp) if n > 1 else None

    def info(self, b: int = 0) -> dict:
        """Run b's design and band: theory 2εTs/(2 − qTs), and 2 max |s| over the second half of its run."""
        m = len(self._s) if self._steps is None else int(self._steps[b])
        s = [self._ops.item(v, b) for v in self._s[:m]]
        half = s[m // 2:]
        return {
            "lambda": [self.lam1, self.lam2, 1.0],
            "reaching": "gao" if self.gao else "saturated",
            "boundary_layer": self.phi,
            "quasi_sliding_band_theory": self.band,
            "band_measured_second_half": 2.0 * max(map(abs, half)) if half else math.nan,
        }

    def diagnostics(self, trajectory: dict, plant, b: int = 0) -> dict:
        """Run b's design figures (:meth:`info`). No solver statistics: it solves no MPC, so its runs carry
        no ``mpc_solve_us``; its per-sample wall time is ``timing.controller_step_us``."""
        return {"controller_info": self.info(b)}

    def sliding_variable(self, k: int, x, d_hat):
        """s_k = λ1 (r − θ) + λ2 (ṙ − ω) + (i_ref − i) at sample k (speed: λ1 (r − ω) + (i_ref − i))."""
        i_ref = self.i_ff[k] - d_hat / self.p.K
        s = self.lam1 * (self.r[k] - x[self.idx]) + (i_ref - x[2])
        return s + self.lam2 * (self.rd[k] - x[1]) if self.idx == 0 else s

    def _observe(self, t: float, x, active):
        """(d̂(t), d̂(t + Ts)) after every active run's observer took in x (the voltages u_prev since k − 1)."""
        ops, n = self._ops, self._n
        if n == 1:
            ob = self.observer
            ob.update(t, x, self.u_prev)
            return ob.estimate(t), ob.estimate(t + self.Ts)
        now, nxt = np.full(n, math.nan), np.full(n, math.nan)
        u_prev = None if self.u_prev is None else self.u_prev.tolist()
        for b in np.flatnonzero(active).tolist():
            ob = self.observers[b]
            ob.update(t, ops.item(x, b), None if u_prev is None else u_prev[b])
            now[b], nxt[b] = ob.estimate(t), ob.estimate(t + self.Ts)
        return now, nxt

    def step(self, k: int, t: float, x, active=None) -> StepOutput:
        t0 = time.perf_counter()
        ops = self._ops
        observed = self.observer is not None
        d_now, d_next = self._observe(t, x, active) if observed else (0.0, 0.0)
        s = self.sliding_variable(k, x, d_now)
        self._s.append(s)
        if self._steps is not None:
            self._steps += active
        if self.gao:
            switch = ops.where(s == 0.0, 0.0, ops.copysign(1.0, s))
        else:
            switch = ops.sat(s / self.phi) if self.phi > 0 else 0.0
        s_target = self.decay * s - self.eps_Ts * switch
        # s_{k+1} = σᵀ x_ref,k+1 − σᵀ (x_k + Ts f(x_k, 0, d̂)) − (Ts/L) u: the free Euler step of the model
        theta, omega, current = x
        domega, dcurrent = motor_rates(omega, current, 0.0, d_now, self.p, ops.tanh)
        Ts = self.Ts
        x_free = (theta + Ts * omega, omega + Ts * domega, current + Ts * dcurrent)
        s_free = self.sliding_variable(k + 1, x_free, d_next)
        u_raw = (s_free - s_target) * self.p.L / self.Ts
        u = ops.saturate(u_raw, self.u_max)
        self.u_prev = u
        d_hat = d_now if observed else math.nan
        # the wall time of this sample, a batch's shared by its runs
        return StepOutput(u=u, u_smc=u_raw, s=s, solve_s=(time.perf_counter() - t0) / self._n, d_hat=d_hat)
