"""The baselines: the unpowered motor (``open-loop``) and the paper's PID."""

from __future__ import annotations

import numpy as np

from mpcsmc_cli.controllers.base import StepOutput, batch_ops, saturate
from mpcsmc_cli.reference import ReferenceSamples, first_sample_at
from mpcsmc_cli.scenario import Scenario


class OpenLoop:
    """The motor without feedback: u = 0 before ``open_loop.step_time``, then sat(``open_loop.u``).

    The default u = 0 is the unpowered motor, the floor every comparison needs;
    a non-zero u is a voltage-step experiment. ``open_loop.kind`` = chirp, prbs or
    csv replaces the step by an identification excitation (:func:`excitation`).
    """

    name = "open-loop"
    batch_axis = True

    def reset(self, scenario: Scenario, reference: ReferenceSamples, n: int = 1) -> None:
        """n runs (the open loop has no state: they all apply the same u)."""
        u = saturate(scenario.open_loop.u, scenario.actuator.u_max)
        self.u = u
        # the first sample at or after step_time, by the reference's own rule
        self.k_step = first_sample_at(scenario.open_loop.step_time, scenario.simulation.Ts)
        # kind != step: the whole excitation, precomputed on the reference's samples (u = 0 before k_step)
        self.seq = None if scenario.open_loop.kind == "step" else excitation(scenario, len(reference.t))
        self._full, self._n = batch_ops(n).full, n
        self._on, self._off = self._full(n, u), self._full(n, 0.0)

    def step(self, k: int, t: float, x, active=None) -> StepOutput:
        if self.seq is not None:
            return StepOutput(u=self._full(self._n, self.seq[k]))
        return StepOutput(u=self._on if k >= self.k_step else self._off)


def excitation(scenario: Scenario, n: int) -> list[float]:
    """The open-loop input u_k, k = 0..n−1, of ``open_loop.kind`` (saturated to ±u_max; 0 before step_time).

    chirp: u sin(2π (f0 τ + (f1 − f0) τ² / (2 D))), τ = t − step_time, D = T − step_time (f1 reached at T);
    prbs: ±u with a fresh sign every ``period`` samples from ``numpy.random.default_rng(seed)``;
    csv: u times the file's u column interpolated linearly at t_k (its ends held).
    """
    ol, Ts = scenario.open_loop, scenario.simulation.Ts
    t = np.arange(n) * Ts
    k0 = first_sample_at(ol.step_time, Ts)
    tau = t - ol.step_time
    if ol.kind == "chirp":
        D = max(scenario.simulation.T - ol.step_time, Ts)
        v = ol.u * np.sin(2 * np.pi * (ol.f0 * tau + (ol.f1 - ol.f0) * tau**2 / (2 * D)))
    elif ol.kind == "prbs":
        levels = np.random.default_rng(ol.seed).integers(0, 2, size=n // ol.period + 2) * 2.0 - 1.0
        v = ol.u * levels[np.maximum(np.arange(n) - k0, 0) // ol.period]
    elif ol.kind == "csv":
        from pathlib import Path

        from mpcsmc_cli.reference import load_reference_csv

        tf, uf = load_reference_csv(Path(scenario.base_dir) / ol.file, source=scenario.source,
                                    key="open_loop.file", columns="t, u")
        v = ol.u * np.interp(t, tf, uf)
    else:
        v = np.full(n, ol.u)
    v = np.where(np.arange(n) >= k0, v, 0.0)
    return [saturate(float(x), scenario.actuator.u_max) for x in v]


class PID:
    """Discrete PID on e = r − θ (paper-notes item 7), or on e = r − ω in speed mode.

    u_k = Kp e_k + Ki Σ_{j≤k} e_j Ts + D_k, clipped to ±u_max, with
    D_k = (Tf D_{k−1} + Kd (e_k − e_{k−1})) / (Tf + Ts) (backward-Euler
    filtered derivative; Tf = 0 gives Kd (e_k − e_{k−1})/Ts) and e_{−1} = e_0.

    ``anti_windup = "clamp"``: conditional integration; the sample's error is
    not added to the integral when the unclamped output would saturate and the
    error drives it further into the limit.

    In speed mode (``reference.quantity = "speed"``) the same law acts on the
    speed error e = r − ω (gains in V/(rad/s), V/rad, V s²/rad). Because
    e_{−1} = e_0, a reference step at t = 0 gives no derivative kick; a step at
    a later sample gives Kd Δr/Ts for one sample, the sampled form of the
    continuous PID's impulse Kd Δr δ(t).
    """

    name = "pid"
    batch_axis = True

    def reset(self, scenario: Scenario, reference: ReferenceSamples, n: int = 1) -> None:
        """n runs, each its own integral, previous error and derivative term."""
        p = scenario.pid
        self.kp, self.ki, self.kd = p.kp, p.ki, p.kd
        self.tf = p.derivative_filter
        self.clamp = p.anti_windup == "clamp"
        self.Ts = scenario.simulation.Ts
        self.u_max = scenario.actuator.u_max
        self.r = reference.r.tolist()  # floats: cheaper per sample than numpy scalars
        self.j = 1 if scenario.reference.quantity == "speed" else 0  # x[j]: θ or ω
        self._ops = ops = batch_ops(n)
        self._saturate = ops.saturate
        self.integral = ops.full(n, 0.0)
        self.e_prev = None
        self.d_prev = ops.full(n, 0.0)

    def step(self, k: int, t: float, x, active=None) -> StepOutput:
        e = self.r[k] - x[self.j]
        e_prev = e if self.e_prev is None else self.e_prev
        d_term = (self.tf * self.d_prev + self.kd * (e - e_prev)) / (self.tf + self.Ts)
        integral = self.integral + e * self.Ts
        u_raw = self.kp * e + self.ki * integral + d_term
        if self.clamp:
            ops = self._ops
            hold = (ops.abs(u_raw) > self.u_max) & (e * u_raw > 0)
            if ops.any(hold):
                integral = ops.where(hold, self.integral, integral)
                u_raw = ops.where(hold, self.kp * e + self.ki * integral + d_term, u_raw)
        self.integral = integral
        self.e_prev = e
        self.d_prev = d_term
        return StepOutput(u=self._saturate(u_raw, self.u_max))
