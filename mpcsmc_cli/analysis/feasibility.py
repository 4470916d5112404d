"""Actuator authority by flatness (paper-notes item 8).

The motor is differentially flat in θ: along θ = r(t), with the deterministic
part of the disturbance d(t) = a sin(w t) (the noise has zero mean and no
controller can know it in advance), the current and voltage the reference needs are

    i(t)  = (J r̈ + b ṙ + f_nl(ṙ) − d) / K
    di/dt = (J r⃛ + b r̈ + f_nl'(ṙ) r̈ − ḋ) / K,      ḋ = a w cos(w t)
    u(t)  = L di/dt + R i + K ṙ

(di/dt analytic, from the reference's own derivatives). In speed mode
(``reference.quantity = "speed"``) the flat output is still θ, and r is its
derivative: ṙ, r̈, r⃛ above become r, ṙ, r̈ (ω = r, ω̇ = ṙ, ω̈ = r̈). A step
of r has ṙ = 0 on the samples: its jump, which needs an infinite voltage
with L > 0, is not counted, only the voltage that holds the new value. They are evaluated on
the metric window t_k = k Ts, k = 0..N−1. The state is assumed to be on the
reference trajectory (ω = ṙ, i = i(t)) from t = 0: a start from rest that does
not match ṙ(0) needs more, never less.
"""

from __future__ import annotations

import numpy as np

from mpcsmc_cli.disturbance import deterministic_part
from mpcsmc_cli.plant import required_current, required_current_rate, required_voltage
from mpcsmc_cli.reference import sample_reference
from mpcsmc_cli.scenario import Scenario


def flatness_inputs(scenario: Scenario, refine: int = 1) -> dict:
    """t, the required current i(t), its derivative and the required voltage u(t).

    On the grid t = j Ts/refine, j = 0..refine·N − 1 (``refine = 1``: the metric
    window's samples t_k = k Ts).
    """
    p = scenario.plant  # what the real motor needs ([plant], not the [model] the controllers believe)
    Ts, N = scenario.simulation.Ts / refine, scenario.n_steps * refine
    ref = sample_reference(scenario.reference, Ts, N, base_dir=scenario.base_dir, source=scenario.source)
    dist = scenario.disturbance
    d = deterministic_part(dist, ref.t)
    d_dot = dist.amplitude * dist.frequency * np.cos(dist.frequency * ref.t)
    if scenario.reference.quantity == "speed":
        w, wd, wdd = ref.r, ref.rd, ref.rdd  # the reference is the speed θ̇ itself
    else:
        w, wd, wdd = ref.rd, ref.rdd, ref.rddd
    i_req = required_current(w, wd, d, p)
    di_req = required_current_rate(w, wd, wdd, d_dot, p)
    u_req = required_voltage(w, i_req, di_req, p)
    return {"t": ref.t, "i_required": i_req, "di_required": di_req, "u_required": u_req, "speed": w}


PEAK_REFINE = 10
"""Peaks are taken on a grid this much finer than Ts (the friction term f_nl'(ṙ) r̈ is sharp
where ṙ crosses zero, and the sampled peak can miss a fraction of a percent of it)."""


def feasibility(scenario: Scenario) -> dict:
    """Peak voltage and current the reference needs, against u_max, and a verdict.

    Returns
    -------
    dict
        ``peak_voltage`` [V], ``peak_current`` [A], ``peak_speed`` [rad/s]
        (maxima over [0, T) on a grid ``PEAK_REFINE`` times finer than Ts;
        ``peak_voltage_sampled`` is the maximum over the samples t_k alone),
        ``u_max``, ``ratio`` (peak_voltage / u_max), ``feasible``
        (peak_voltage ≤ u_max), ``fraction_over`` (fraction of the samples
        t_k, k = 0..N−1, where |u(t_k)| > u_max), ``t_peak_voltage`` and the
        traces ``t``, ``u_required``, ``i_required`` on the samples t_k
        (lists, for the report).
    """
    f = flatness_inputs(scenario)
    fine = flatness_inputs(scenario, refine=PEAK_REFINE)
    u_max = scenario.actuator.u_max
    au = np.abs(f["u_required"])
    au_fine = np.abs(fine["u_required"])
    k = int(np.argmax(au_fine))
    peak_v = float(au_fine[k])
    return {
        "peak_voltage": peak_v,
        "peak_voltage_sampled": float(au.max()),
        "peak_current": float(np.max(np.abs(fine["i_required"]))),
        "peak_speed": float(np.max(np.abs(fine["speed"]))),
        "u_max": u_max,
        "ratio": peak_v / u_max,
        "feasible": bool(peak_v <= u_max),
        "fraction_over": float(np.mean(au > u_max)),
        "t_peak_voltage": float(fine["t"][k]),
        "t": f["t"].tolist(),
        "u_required": f["u_required"].tolist(),
        "i_required": f["i_required"].tolist(),
    }
