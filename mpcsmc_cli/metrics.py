"""Performance metrics of one run (paper-notes item 6).

Samples k = 0..N−1 at t_k = k Ts, each measured at the start of its step,
e_k = r(t_k) − θ_k::

    ISE  = Σ e_k² Ts        IAE = Σ |e_k| Ts        ITAE = Σ t_k |e_k| Ts
    ITSE = Σ t_k e_k² Ts    RMS_e = sqrt(mean e_k²)  peak_abs_e = max |e_k|
    int_u2 = Σ u_k² Ts      peak_abs_u = max |u_k|   TV_u = Σ_{k≥1} |u_k − u_{k−1}|
    time_in_saturation = Ts · #{k : |u_k| ≥ u_max (1 − SATURATION_RTOL)}
    k_final, k_peak: the adaptive gain (NaN without SMC); mpc_fallbacks: count.
    peak_abs_i = max |i_k|   time_over_current_limit = Ts · #{k : |i_k| > current_limit} (NaN: no limit)

Every metric is a function of the trajectory alone, whatever produced it: the
saturation count has a stated relative tolerance so that a QP solver that
meets the bound to 1e-8 (CVXPY + Clarabel) and one that clips exactly (the
fast solver, the hybrid's saturation) count the same samples.

A run that did not complete (``status`` ``diverged`` or ``overflow``) has no
meaningful metric: :func:`unfinished_metrics` gives NaN (null in JSON) for
all of them but the fallback count.

In speed mode (``reference.quantity = "speed"``) e_k = r(t_k) − ω_k and the
names stay; only the units change (rad/s for rad): :func:`metric_labels`.
A step experiment adds a ``step`` block (:func:`step_metrics`).
"""

from __future__ import annotations

import math

import numpy as np

#: |u| counts as saturated when |u| >= u_max (1 - SATURATION_RTOL) (above the QP solvers' tolerance).
SATURATION_RTOL = 1e-6

METRIC_NAMES = (
    "ISE",
    "IAE",
    "ITAE",
    "ITSE",
    "RMS_e",
    "peak_abs_e",
    "int_u2",
    "peak_abs_u",
    "time_in_saturation",
    "TV_u",
    "k_final",
    "k_peak",
    "mpc_fallbacks",
)

# --- named lists of metrics: one name per list, for every module from the CLI up to the paper table
TRACKING_METRICS = ("ISE", "IAE", "ITAE", "ITSE", "RMS_e", "peak_abs_e")
"""Every metric of the tracking error; the metrics on which a controller is flagged worse than open-loop."""
EFFORT_METRICS = ("int_u2", "peak_abs_u", "time_in_saturation", "TV_u")
"""Every metric of the control effort (open-loop, u ≡ 0, is left out of their ranking)."""
LOWER_IS_BETTER = TRACKING_METRICS + EFFORT_METRICS + ("mpc_fallbacks",)
"""Metrics ranked for a winner; k_final and k_peak are informational."""
BOUND_METRICS = ("ISE", "IAE", "ITAE")
"""The metrics the preview-optimal bound gives and the paper reports."""
HEADLINE_TRACKING_METRICS = ("ISE", "IAE", "ITAE", "peak_abs_e")
"""The tracking metrics a summary shows (the report's winners, the "better than u = 0" check, the console table)."""
HEADLINE_EFFORT_METRICS = ("int_u2", "TV_u", "peak_abs_u")
"""The effort metrics a summary shows."""
SUMMARY_METRICS = HEADLINE_TRACKING_METRICS + HEADLINE_EFFORT_METRICS
"""The metrics of a summary: the report's winners table; the console table adds ``mpc_fallbacks``."""
OPEN_LOOP = "open-loop"
"""The unpowered motor's row (u = 0): the floor every controller must beat."""

METRIC_LABELS = {
    "ISE": "ISE [rad² s]",
    "IAE": "IAE [rad s]",
    "ITAE": "ITAE [rad s²]",
    "ITSE": "ITSE [rad² s²]",
    "RMS_e": "RMS e [rad]",
    "peak_abs_e": "peak |e| [rad]",
    "int_u2": "∫u² dt [V² s]",
    "peak_abs_u": "peak |u| [V]",
    "time_in_saturation": "time at ±u_max [s]",
    "TV_u": "total variation of u [V]",
    "k_final": "final k",
    "k_peak": "peak k",
    "mpc_fallbacks": "MPC fallbacks",
    "peak_abs_i": "peak |i| [A]",
    "time_over_current_limit": "time over the current limit [s]",
}


def tracking_metrics(t: np.ndarray, e: np.ndarray, u: np.ndarray, Ts: float, u_max: float,
                     k: np.ndarray | None = None, fallback: np.ndarray | None = None) -> dict[str, float]:
    """All metrics of one run as plain floats (see the module docstring).

    The sums are ``np.add.reduce`` and the peaks ``np.maximum.reduce``, the very reductions ``np.sum``,
    ``np.mean`` and ``ndarray.max`` make (the same bits) without their wrappers' Python cost, which a
    comparison of thousands of runs pays per run.
    """
    t = np.asarray(t, dtype=float)
    e = np.asarray(e, dtype=float)
    u = np.asarray(u, dtype=float)
    n = len(e)
    add, peak = np.add.reduce, np.maximum.reduce
    ae = np.abs(e)
    e2 = e * e
    au = np.abs(u)
    out = {
        "ISE": float(add(e2) * Ts),
        "IAE": float(add(ae) * Ts),
        "ITAE": float(add(t * ae) * Ts),
        "ITSE": float(add(t * e * e) * Ts),
        "RMS_e": math.sqrt(float(add(e2)) / n) if n else math.nan,  # np.mean: the sum over the count
        "peak_abs_e": float(peak(ae)) if n else math.nan,
        "int_u2": float(add(u * u) * Ts),
        "peak_abs_u": float(peak(au)) if len(u) else math.nan,
        "time_in_saturation": float(np.count_nonzero(au >= u_max * (1 - SATURATION_RTOL)) * Ts),
        "TV_u": total_variation(u),
    }
    if k is not None and len(k):
        kf = k[np.isfinite(k)]
        if len(kf):
            out["k_final"] = float(kf[-1])
            out["k_peak"] = float(np.fmax.reduce(k))  # np.nanmax of a float array
        else:
            out["k_final"] = out["k_peak"] = math.nan
    else:
        out["k_final"] = out["k_peak"] = math.nan
    out["mpc_fallbacks"] = float(np.count_nonzero(fallback)) if fallback is not None else 0.0
    return out


CURRENT_METRICS = ("peak_abs_i", "time_over_current_limit")
"""The current's metrics (``[implementation]``), on the true current: peak_abs_i = max |i_k| [A];
time_over_current_limit = Ts · #{k : |i_k| > current_limit} [s], NaN (null) when there is no limit."""


def current_limit_metrics(current: np.ndarray, Ts: float, current_limit: float) -> dict[str, float]:
    """:data:`CURRENT_METRICS` of one run's current samples (``current_limit`` 0: no limit, NaN time)."""
    ai = np.abs(np.asarray(current, dtype=float))
    return {
        "peak_abs_i": float(ai.max()) if len(ai) else math.nan,
        "time_over_current_limit": (float(np.count_nonzero(ai > current_limit) * Ts) if current_limit > 0
                                    else math.nan),
    }


def unfinished_metrics(metrics: dict[str, float]) -> dict[str, float]:
    """The metrics of a run that stopped early or overflowed: NaN, but for the fallback count.

    Sums over the few samples before a divergence (an ISE of 1e-4, 0 from 0
    samples) would read as a good result; they are not one.
    """
    return {name: (v if name == "mpc_fallbacks" else math.nan) for name, v in metrics.items()}


def solve_time_summary(solve_s: np.ndarray) -> dict[str, float] | None:
    """Wall time of the controller's per-sample solve in microseconds (None without any sample).

    ``median``, ``p99`` and ``max`` over every sample (as before); ``first``: the first
    sample's solve, the cold one (caches, branch predictors, lazily built data), apart;
    ``steady_median``, ``steady_p99`` and ``steady_max``: the same figures over the samples
    after the first (None with a single sample). Wall-clock figures: they vary with the
    machine and its load, so they inform and never decide a verdict.
    """
    s = np.asarray(solve_s, dtype=float)
    finite = np.isfinite(s)
    s = s[finite]
    if not len(s):
        return None
    us = s * 1e6
    median, p99 = _linear_percentiles(us, (0.5, 0.99))  # the median as numpy's 50th percentile
    out = {"median": median, "p99": p99, "max": float(np.maximum.reduce(us)), "first": float(us[0])}
    rest = us[1:]
    if len(rest):
        m, q = _linear_percentiles(rest, (0.5, 0.99))
        out.update(steady_median=m, steady_p99=q, steady_max=float(np.maximum.reduce(rest)))
    else:
        out.update(steady_median=None, steady_p99=None, steady_max=None)
    return out


def _linear_percentiles(x: np.ndarray, quantiles: tuple[float, ...]) -> list[float]:
    """``np.percentile(x, 100 * quantiles)`` (method "linear") of a finite 1-D ``x``, to the bit, at a fraction
    of its Python cost (it is paid twice per run).

    numpy's arithmetic, done in floats: the virtual index (n − 1) q, its floor i and fraction g; the i-th
    and (i+1)-th smallest values a and b (one ``np.partition`` for all quantiles; an order statistic is
    one value whatever the partition); a + (b − a) g, or b − (b − a)(1 − g) when g ≥ 0.5 (numpy's ``_lerp``);
    the largest value where (n − 1) q reaches n − 1. The quantiles are numpy's ``q / 100``.
    """
    n = len(x)
    picks = []
    for q in quantiles:
        vi = (n - 1) * q
        if vi >= n - 1:
            picks.append((n - 1, n - 1, 0.0))
        else:
            i = math.floor(vi)
            picks.append((i, i + 1, vi - i))
    part = np.partition(x, sorted({j for i, k, _ in picks for j in (i, k)}))
    out = []
    for i, k, g in picks:
        a, b = float(part[i]), float(part[k])
        if i == k:
            out.append(a)
            continue
        diff = b - a
        out.append(b - diff * (1 - g) if g >= 0.5 else a + diff * g)
    return out


STEP_METRIC_NAMES = ("rise_time", "settling_time", "overshoot", "peak", "peak_time", "steady_state_value",
                     "steady_state_error")
"""The ``step`` block of the metrics of a step experiment (:func:`step_metrics`)."""

STEP_SETTLING_BAND = 0.02
"""Settling band: python-control ``step_info``'s default ``SettlingTimeThreshold``."""
STEP_RISE_LIMITS = (0.1, 0.9)
"""Rise-time limits: python-control ``step_info``'s default ``RiseTimeLimits``."""


STEP_FINAL_WINDOW = 0.1
"""The final window of a step response: this fraction of the samples after the step (at least one). Its mean is
the final value (not the last sample, which moves with T and with the noise)."""


STEP_FINAL_DRIFT = 0.05
"""The final window counts as settled when its two halves' means differ by at most this fraction of the settling
band (0.1 % of the step with the 2 % band), beside every sample lying in the band: a response still creeping
toward its final value (ctms-speed's PID cut at T = 0.5 s) is not settled although inside the band."""


def _settled(window: np.ndarray, final: float) -> bool:
    """Whether the final ``window`` of Δy has settled on ``final`` (:data:`STEP_FINAL_DRIFT`)."""
    inside = bool(np.all(np.abs(window / final - 1.0) < STEP_SETTLING_BAND))
    h = len(window) // 2
    if h == 0:
        return inside
    drift = abs(float(np.mean(window[h:]) - np.mean(window[:h])))
    return inside and drift <= STEP_FINAL_DRIFT * STEP_SETTLING_BAND * abs(final)


def step_metrics(t: np.ndarray, y: np.ndarray, t_step: float, r_final: float) -> dict[str, float]:
    """Step-response figures of the controlled quantity y (θ or ω) for a step at ``t_step``.

    The definitions are python-control's ``step_info`` (``control/timeresp.py``,
    python-control 0.10.2) applied to the time series after the step, with the
    time measured from the step instant and y measured from its value at that
    instant, y₀ (the response is Δy = y − y₀ over τ = t − t_step ≥ 0). The
    steady-state value Δy_∞ is the mean of Δy over the final window (the last
    :data:`STEP_FINAL_WINDOW` of the samples after the step; ``step_info`` takes
    the last sample, which moves with T and with the noise). Then

    ``rise_time``          τ of the first sample with sgn(Δy_∞)(Δy − 0.9 Δy_∞) ≥ 0
                           minus that of the first with sgn(Δy_∞)(Δy − 0.1 Δy_∞) ≥ 0 [s]
    ``settling_time``      τ of the first sample after the last one with
                           |Δy/Δy_∞ − 1| ≥ 0.02 [s] (NaN if the last sample is outside)
    ``overshoot``          100 (max sgn(Δy_∞) Δy − |Δy_∞|)/|Δy_∞| if positive, else 0 [%]
    ``peak``, ``peak_time`` y₀ + Δy at the largest |Δy| and its τ [unit of y], [s]
    ``steady_state_value`` y₀ + Δy_∞, the final value [unit of y]
    ``steady_state_error`` |r_final − steady_state_value|, r_final the reference's
                           last sample [unit of y] (not a ``step_info`` figure)
    ``final_window_settled`` 1.0 when every sample of the final window lies within the
                           settling band of Δy_∞ and the window drifts by less than
                           :data:`STEP_FINAL_DRIFT` of the band, else 0.0: the response had not settled
                           by the end of the run (T too short) and the figures above are
                           not its final ones (not a figure itself; NaN with them)

    All are NaN when the final change Δy_∞ is zero or not finite (nothing
    stepped), or when no sample lies at or after the step.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    nan = {name: math.nan for name in STEP_METRIC_NAMES}
    after = np.flatnonzero(t >= t_step - 1e-9 * max(1.0, abs(t_step)))
    if not len(after):
        return nan
    nan["final_window_settled"] = math.nan
    tau = t[after] - t[after[0]]
    y0 = float(y[after[0]])
    dy = y[after] - y0
    window = dy[-max(1, int(STEP_FINAL_WINDOW * len(dy))):]
    final = float(np.mean(window)) if len(window) > 1 else float(dy[-1])
    if not math.isfinite(final) or final == 0.0 or not np.isfinite(dy).all():
        return nan
    sgn = math.copysign(1.0, final)
    lo, hi = STEP_RISE_LIMITS
    i_lo = int(np.flatnonzero(sgn * (dy - lo * final) >= 0)[0])
    i_hi = int(np.flatnonzero(sgn * (dy - hi * final) >= 0)[0])
    outside = np.flatnonzero(np.abs(dy / final - 1.0) >= STEP_SETTLING_BAND)
    settled = 0 if not len(outside) else int(outside[-1]) + 1
    over = float((sgn * dy).max()) - abs(final)
    i_peak = int(np.abs(dy).argmax())
    return {
        "rise_time": float(tau[i_hi] - tau[i_lo]),
        "settling_time": float(tau[settled]) if settled < len(tau) else math.nan,
        "overshoot": float(abs(100.0 * over / final)) if over > 0 else 0.0,
        "peak": y0 + float(dy[i_peak]),
        "peak_time": float(tau[i_peak]),
        "steady_state_value": y0 + final,
        "steady_state_error": abs(float(r_final) - (y0 + final)),
        "final_window_settled": float(_settled(window, final)),
    }


def unsettled_step_warning(runs) -> str | None:
    """One warning line for the runs (SimResult) whose step response had not settled by the end, or None."""
    bad = [r for r in runs if isinstance(r.metrics.get("step"), dict)
           and r.metrics["step"].get("final_window_settled") == 0.0]
    if not bad:
        return None
    who = ", ".join(f"{r.controller} seed {r.seed}" for r in bad[:4]) + (f" (+{len(bad) - 4} more)" if len(bad) > 4 else "")
    t = bad[0].trajectory.get("t", ())
    at = f" (t = {float(t[-1]):.4g} s)" if len(t) else ""
    return (f"the step response has not settled by the end of the run{at}: {who}; its final "
            f"{100 * STEP_FINAL_WINDOW:g} % still drifts, so settling time, overshoot and final value are not the "
            "response's final ones; a longer simulation.T would give them")


def step_metric_labels(unit: str) -> dict[str, str]:
    """Labels of the ``step`` block with the tracked quantity's unit (``rad`` or ``rad/s``)."""
    return {
        "rise_time": "rise time 10-90 % [s]",
        "settling_time": "settling time 2 % [s]",
        "overshoot": "overshoot [%]",
        "peak": f"peak [{unit}]",
        "peak_time": "peak time [s]",
        "steady_state_value": f"steady-state value [{unit}]",
        "steady_state_error": f"steady-state error [{unit}]",
    }


def metric_labels(unit: str = "rad") -> dict[str, str]:
    """:data:`METRIC_LABELS` with the error's unit (``rad`` for the position, ``rad/s`` for the speed)."""
    if unit == "rad":
        return dict(METRIC_LABELS)
    u = f"({unit})"
    return {**METRIC_LABELS, "ISE": f"ISE [{u}² s]", "IAE": f"IAE [{unit} s]", "ITAE": f"ITAE [{unit} s²]",
            "ITSE": f"ITSE [{u}² s²]", "RMS_e": f"RMS e [{unit}]", "peak_abs_e": f"peak |e| [{unit}]"}


# ---------------------------------------------------------------------------
# Chattering (a review item of its own; not part of the tracking metrics above)
# ---------------------------------------------------------------------------

CHATTER_SPLIT_HZ = 5.0
"""The frequency [Hz] above which the power of u counts as chattering: well above the paper's
reference (0.5 and 1.2 rad/s, below 0.2 Hz) and disturbance (3 rad/s, 0.48 Hz), and at most a
tenth of the Nyquist frequency of Ts = 0.01 s (50 Hz)."""

CHATTERING_LABELS = {
    "dominant_hz": "dominant frequency of u [Hz]",
    "high_share": "share of the power of u above the split frequency",
    "chattering_index": "chattering index mean|Δu|/(2 u_max)",
    "TV_u": "total variation of u [V]",
    "reversals_per_s": "reversals of u per second [1/s]",
}


def u_spectrum(u: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """One-sided power spectral density of u − mean(u) by Welch's method (``scipy.signal.welch``).

    Segments of ``min(N, 1024)`` samples (Hann window, half overlap), so the
    frequency resolution is about 1/(1024 Ts) for long runs; returns
    (f [Hz], PSD [V²/Hz]).
    """
    from scipy.signal import welch

    u = np.asarray(u, dtype=float)
    u = u[np.isfinite(u)]
    if len(u) < 8:
        return np.zeros(0), np.zeros(0)
    f, p = welch(u - u.mean(), fs=1.0 / Ts, nperseg=min(len(u), 1024))
    return f, p


def total_variation(u: np.ndarray) -> float:
    """TV(u) = Σ |u_k − u_{k−1}| [V]: the one definition behind ``TV_u`` (0 for fewer than two samples)."""
    return float(np.add.reduce(np.abs(np.diff(u))))  # np.sum's reduction, without its wrapper


def chattering_metrics(u: np.ndarray, Ts: float, u_max: float, split_hz: float = CHATTER_SPLIT_HZ) -> dict[str, float]:
    """How much a control signal chatters, one definition each.

    ``dominant_hz``: the frequency of the largest Welch PSD value above DC
    (:func:`u_spectrum`); ``high_share``: the share of the PSD's power (its
    integral over f > 0) above ``split_hz``; ``chattering_index``:
    mean |u_k − u_{k−1}| / (2 u_max), 0 for a constant u and 1 for a u that
    swings from rail to rail every sample; ``TV_u``: Σ |u_k − u_{k−1}| [V]
    (the tracking metric of the same name); ``reversals_per_s``: sign changes
    of Δu (ignoring |Δu| below 1e-9 u_max) per second. NaN when u is too short
    or constant where a ratio is undefined.
    """
    u = np.asarray(u, dtype=float)
    u = u[np.isfinite(u)]
    du = np.diff(u)
    out = {"TV_u": total_variation(u) if len(du) else math.nan,
           "chattering_index": float(np.mean(np.abs(du)) / (2.0 * u_max)) if len(du) else math.nan,
           "split_hz": float(split_hz)}
    moving = du[np.abs(du) > 1e-9 * u_max]
    duration = len(u) * Ts
    out["reversals_per_s"] = (float(np.count_nonzero(np.diff(np.sign(moving)) != 0)) / duration
                              if duration > 0 else math.nan)
    f, p = u_spectrum(u, Ts)
    pos = f > 0
    total = float(np.sum(p[pos]))
    if total > 0:
        out["dominant_hz"] = float(f[pos][int(np.argmax(p[pos]))])
        out["high_share"] = float(np.sum(p[pos & (f > split_hz)]) / total)
    else:
        out["dominant_hz"] = out["high_share"] = math.nan
    return out
