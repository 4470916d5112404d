"""The implementation effects of ``[implementation]`` in the closed loop: what the controllers see and what
the motor receives (:func:`mpcsmc_cli.simulation.simulate` and :func:`~mpcsmc_cli.simulation.simulate_batch`).

At every sample k, in this fixed order:

1. The controllers see the measured state, not the plant's:

   - θ_m = q floor(θ/q), q = 2π/encoder_counts (an incremental encoder; θ itself when encoder_counts = 0);
   - ω_m = ω (``velocity = "state"``), or (θ_m,k − θ_m,k−1)/Ts (``velocity = "difference"``, and in speed
     mode whenever encoder_counts > 0: the speed the controllers regulate comes from the encoder), with
     θ_m,−1 = θ_m,0, so ω_m,0 = 0 (the difference has no earlier reading at the first sample);
   - i_m = current_lsb round(i/current_lsb) (i itself when current_lsb = 0).

2. The controller's output c_k, clipped to ±u_max, enters the delay line.

3. The voltage applied over [t_k, t_k + Ts) is D(Q(c_{k−d})), d = delay_samples, and 0 V while k < d, with
   Q(u) = voltage_lsb round(u/voltage_lsb) (PWM resolution; u when voltage_lsb = 0) and D(u) = 0 for
   |u| <= deadband, u otherwise (no deadband when deadband = 0).

round is numpy's (half to even), floor numpy's. A batch of one run on floats and a batch of many on arrays
perform the same IEEE operations (``math.floor``/``round`` on a float give what ``numpy.floor``/``numpy.rint``
give on it: :func:`~mpcsmc_cli.controllers.base.batch_ops`), so a batch's run equals its single run here too.

The recorded trajectory keeps the true state (the metrics are computed on it) and gains the measured
signals as its last columns: :data:`MEASURED_COLUMNS`. The controllers' observers (``mpc.observer``) are fed
the measured state and the controller's own last output, not the delayed applied voltage: a controller is
not told of the delay.

With every key at its default the loop does not build an :class:`Effects` at all
(:meth:`~mpcsmc_cli.scenario.ImplementationParams.ideal_loop`): it runs exactly its former operations.
"""

from __future__ import annotations

import math

from mpcsmc_cli.scenario import Scenario

from mpcsmc_cli.results import MEASURED_COLUMNS  # noqa: F401 (the trajectory's last columns when not ideal)


class Effects:
    """The measurement and actuation of one scenario's loop (see the module docstring)."""

    def __init__(self, scenario: Scenario):
        imp = scenario.implementation
        self.Ts = scenario.simulation.Ts
        self.u_max = scenario.actuator.u_max
        self.d = imp.delay_samples
        self.q = 2.0 * math.pi / imp.encoder_counts if imp.encoder_counts else 0.0
        speed = scenario.reference.quantity == "speed"
        self.difference = imp.velocity == "difference" or (speed and imp.encoder_counts > 0)
        self.i_lsb = imp.current_lsb
        self.u_lsb = imp.voltage_lsb
        self.deadband = imp.deadband

    def start(self, N: int, B: int = 1) -> None:
        """Fresh records for B runs of N samples (a run's values as
        :func:`~mpcsmc_cli.controllers.base.batch_ops` has them: floats for one run, arrays of B for more)."""
        from mpcsmc_cli.controllers.base import batch_column, batch_ops

        ops = batch_ops(B)
        self._floor, self._rint, self._saturate, self._where = ops.floor, ops.rint, ops.saturate, ops.where
        self._abs = ops.abs
        self._zero = ops.full(B, 0.0)
        #: the record of :data:`MEASURED_COLUMNS` (:func:`~mpcsmc_cli.controllers.base.batch_column`)
        self.cols = {c: batch_column(N, B) for c in MEASURED_COLUMNS}
        self._commanded: list = []  # the delay line: c_0, c_1, ... as the loop gave them
        self._theta_prev = None

    def measure(self, k: int, theta, omega, current):
        """What the controllers see at sample k (recorded)."""
        q = self.q
        th = q * self._floor(theta / q) if q else theta
        if self.difference:
            prev = th if self._theta_prev is None else self._theta_prev
            om = (th - prev) / self.Ts
        else:
            om = omega
        self._theta_prev = th
        lsb = self.i_lsb
        cu = lsb * self._rint(current / lsb) if lsb else current
        cols = self.cols
        cols["theta_meas"][k], cols["omega_meas"][k], cols["current_meas"][k] = th, om, cu
        return th, om, cu

    def applied(self, k: int, commanded):
        """The voltage over sample k: D(Q(c_{k−d})), c_k = ``commanded`` entering the delay line (0 V while k < d)."""
        line = self._commanded
        line.append(commanded)
        j = k - self.d
        if j < 0:
            v = self._zero
        else:
            v = self._saturate(line[j], self.u_max)
            lsb = self.u_lsb
            if lsb:
                v = lsb * self._rint(v / lsb)
            if self.deadband:
                v = self._where(self._abs(v) <= self.deadband, 0.0, v)
        self.cols["u_applied"][k] = v
        return v


def loop_effects(scenario: Scenario) -> Effects | None:
    """The scenario's :class:`Effects`, or None for the ideal loop (the former loop, bit for bit)."""
    return None if scenario.implementation.ideal_loop() else Effects(scenario)
