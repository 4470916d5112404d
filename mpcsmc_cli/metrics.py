"""Performance metrics of one run (paper-notes item 6).

Samples k = 0..N−1 at t_k = k Ts, each measured at the start of its step,
e_k = r(t_k) − θ_k::

    ISE  = Σ e_k² Ts        IAE = Σ |e_k| Ts        ITAE = Σ t_k |e_k| Ts
    ITSE = Σ t_k e_k² Ts    RMS_e = sqrt(mean e_k²)  peak_abs_e = max |e_k|
    int_u2 = Σ u_k² Ts      peak_abs_u = max |u_k|   TV_u = Σ_{k≥1} |u_k − u_{k−1}|
    time_in_saturation = Ts · #{k : |u_k| ≥ u_max (1 − SATURATION_RTOL)}
    k_final, k_peak: the adaptive gain (NaN without SMC); mpc_fallbacks: count.

Every metric is a function of the trajectory alone, whatever produced it: the
saturation count has a stated relative tolerance so that a QP solver that
meets the bound to 1e-8 (CVXPY + Clarabel) and one that clips exactly (the
fast solver, the hybrid's saturation) count the same samples.

A run that did not complete (``status`` ``diverged`` or ``overflow``) has no
meaningful metric: :func:`unfinished_metrics` gives NaN (null in JSON) for
all of them but the fallback count.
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
}


def tracking_metrics(t: np.ndarray, e: np.ndarray, u: np.ndarray, Ts: float, u_max: float,
                     k: np.ndarray | None = None, fallback: np.ndarray | None = None) -> dict[str, float]:
    """All metrics of one run as plain floats (see the module docstring)."""
    t = np.asarray(t, dtype=float)
    e = np.asarray(e, dtype=float)
    u = np.asarray(u, dtype=float)
    ae = np.abs(e)
    out = {
        "ISE": float(np.sum(e * e) * Ts),
        "IAE": float(np.sum(ae) * Ts),
        "ITAE": float(np.sum(t * ae) * Ts),
        "ITSE": float(np.sum(t * e * e) * Ts),
        "RMS_e": float(math.sqrt(np.mean(e * e))) if len(e) else math.nan,
        "peak_abs_e": float(ae.max()) if len(e) else math.nan,
        "int_u2": float(np.sum(u * u) * Ts),
        "peak_abs_u": float(np.abs(u).max()) if len(u) else math.nan,
        "time_in_saturation": float(np.count_nonzero(np.abs(u) >= u_max * (1 - SATURATION_RTOL)) * Ts),
        "TV_u": float(np.sum(np.abs(np.diff(u)))),
    }
    if k is not None and len(k) and np.isfinite(k).any():
        out["k_final"] = float(k[np.isfinite(k)][-1])
        out["k_peak"] = float(np.nanmax(k))
    else:
        out["k_final"] = out["k_peak"] = math.nan
    out["mpc_fallbacks"] = float(np.count_nonzero(fallback)) if fallback is not None else 0.0
    return out


def unfinished_metrics(metrics: dict[str, float]) -> dict[str, float]:
    """The metrics of a run that stopped early or overflowed: NaN, but for the fallback count.

    Sums over the few samples before a divergence (an ISE of 1e-4, 0 from 0
    samples) would read as a good result; they are not one.
    """
    return {name: (v if name == "mpc_fallbacks" else math.nan) for name, v in metrics.items()}


def solve_time_summary(solve_s: np.ndarray) -> dict[str, float] | None:
    """Median, 99th percentile and maximum MPC solve time in microseconds (None without MPC)."""
    s = np.asarray(solve_s, dtype=float)
    s = s[np.isfinite(s)]
    if not len(s):
        return None
    us = s * 1e6
    return {"median": float(np.median(us)), "p99": float(np.percentile(us, 99)), "max": float(us.max())}
