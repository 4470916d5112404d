"""Grey-box identification of the motor from a log: IDIM-LS, then output-error refinement.

The model is the product's (:func:`mpcsmc_cli.plant.motor_rates`), in the log's
units after ``--scale``::

    mechanical  J ω̇ + b ω + friction_coulomb tanh(friction_slope ω) − offset = K i
    electrical  L di/dt + R i + K ω = u

(``offset`` is ``disturbance.offset``: d is *added* to the torque, so a constant
load that opposes motion, written ``τ = M q̈ + Fv q̇ + Fc sign(q̇) + OF`` in the
robotics literature, is ``offset = −OF``.)

1. Identifiability (:func:`plan`), before any fitting: the mechanical equation
   needs i and ω or θ; the electrical one u, i and ω or θ. Without the
   electrical equation the mechanical one is homogeneous in (J, b, K,
   friction_coulomb, offset): the torque scale is not determined unless one of
   them is fixed (``--fix plant.K=...``). R and L need the electrical equation.
2. Inverse model least squares (IDIM-LS, the robotics practice, e.g. the EMPS
   benchmark's script): the differentiated signals (θ or ω, and i) are low-pass
   filtered with a zero-phase Butterworth (``scipy.signal.filtfilt``, order 4,
   cut-off 0.2 × Nyquist by default), differentiated by central differences,
   the first 49 samples dropped (edge effects), every regressor column and the
   measured side decimated by round(2 Nyquist / cut-off) with
   ``scipy.signal.decimate`` (Chebyshev, zero phase), then solved by weighted
   least squares (each equation weighted by its own residual std, two passes).
   Covariance σ² (XᵀX)⁻¹.
3. Output error (``scipy.optimize.least_squares``) on the product's own Euler
   kernel x_{k+1} = x_k + Ts f(x_k): a simulation from the logged input over the
   whole log when speed (ω) or the current is logged (speed output error), or
   multiple shooting over short segments started from the filtered state when
   only the position is (it integrates and drifts in open-loop simulation).
   ``refine = "auto"``: its estimates replace the IDIM-LS ones for a speed/current
   output error; with multiple shooting (a closed-loop position log) the IDIM-LS
   estimates stand and the refinement is reported as a check.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from mpcsmc_cli.errors import InputError
from mpcsmc_cli.ident.log import LogData
from mpcsmc_cli.ident.records import (CorrelatedPair, Correlation, EquationResidualTests, Estimate, Fits,
                                      FrictionChoice, IdentData, IdentResult, IdentSeries, IdimMethod, IvMethod,
                                      LogInfo, Method, Refinement, ResidualSeries, ResidualTests, SignalFit,
                                      SignalResidualTests, SignalSeries, ValidationResult)

PARAMS = ("plant.J", "plant.b", "plant.K", "plant.R", "plant.L", "plant.friction_coulomb", "disturbance.offset")
FIXABLE = PARAMS + ("plant.friction_slope",)
MECH = ("plant.J", "plant.b", "plant.K", "plant.friction_coulomb", "disturbance.offset")
ELEC = ("plant.K", "plant.R", "plant.L")
N_BORDER = 49
#: Most samples the output-error refinement and the simulated fit % use (the first ones of a longer log):
#: the simulation is a numpy loop over samples, about 20 µs each per parameter set.
MAX_SIM_SAMPLES = 100_000
#: Fewest samples left after the decimation (the residual tests look at 25 lags).
MIN_DECIMATED = 100
SIGN_LIMIT = 1e4  # friction_slope = SIGN_LIMIT / max|ω|: tanh(a ω) = sign(ω) within 1e-8 beyond 0.1 % of max|ω|


@dataclass(frozen=True)
class Plan:
    """What the columns determine: the equations used and the free parameters (decided before fitting)."""

    mechanical: bool
    electrical: bool
    free: tuple[str, ...]
    speed_from: str  # "omega" or "theta"


def plan(log: LogData, free: list[str] | None, fixed: dict[str, float], base_given: bool) -> Plan:
    """The identifiable set for these columns, or a one-line refusal naming what to fix."""
    have = set(log.signals)
    speed = "omega" if "omega" in have else ("theta" if "theta" in have else None)
    mech = "i" in have and speed is not None
    elec = mech and "u" in have
    avail = set(MECH if mech else ()) | set(ELEC if elec else ())
    if not mech:
        raise InputError("--columns", None, ",".join(sorted(have)),
                         "identification needs a current column i (a measured current or a current command) and "
                         "omega or theta; map them with --columns i=NAME,theta=NAME")
    if free is None:
        chosen = [p for p in PARAMS if p in avail and p not in fixed]
        if mech and not elec and "plant.K" in chosen:
            chosen.remove("plant.K")
        if mech and not elec and not ({"plant.K", "plant.J", "plant.b", "plant.friction_coulomb"} & set(fixed)) \
                and not base_given:
            raise InputError("--columns", None, ",".join(sorted(have)),
                             "the columns i and θ/ω (no voltage u) give the torque only up to a scale: "
                             "fix it with --fix plant.K=VALUE (or log u)")
    else:
        chosen = []
        for p in free:
            if p not in PARAMS:
                raise InputError("--free", "free", p, "not estimable; one of " + ", ".join(PARAMS))
            if p in fixed:
                raise InputError("--free", "free", p, "is also given by --fix")
            chosen.append(p)
    for p in chosen:
        if p not in avail:
            need = ("a current column i and ω or θ" if p in MECH and p != "plant.K"
                    else "columns u, i and ω or θ" if p in ("plant.R", "plant.L") else "a current column i")
            raise InputError("--free", "free", p, f"is not identifiable from the columns "
                             f"{', '.join(sorted(have - {'t'}))}: it needs {need}; --fix it instead")
    if not chosen:
        raise InputError("--free", "free", None, "nothing to estimate: every parameter is fixed")
    if mech and not elec and {"plant.J", "plant.b", "plant.K", "plant.friction_coulomb"} <= set(chosen):
        raise InputError("--free", "free", "plant.K", "the columns i and θ/ω (no voltage u) give the torque "
                         "only up to a scale: J, b, K and friction_coulomb cannot all be free; "
                         "fix one, e.g. --fix plant.K=VALUE")
    return Plan(mechanical=mech, electrical=elec, free=tuple(p for p in PARAMS if p in chosen), speed_from=speed)


@dataclass(frozen=True)
class _Idim:
    """The IDIM-LS fit (internal): estimates, covariance and what the later steps reuse."""

    beta: np.ndarray
    cov: np.ndarray
    dof: int
    residuals: dict[str, np.ndarray]  # equation -> residual
    sigma: dict[str, float]  # equation -> residual std
    fitted: dict[str, np.ndarray]
    measured: dict[str, np.ndarray]
    slope: float  # the friction column's tanh slope
    decimation: int
    cond: float  # the normalised regressor's condition number
    filtered: "_Filtered"
    X: list[np.ndarray]
    weights: list[float]
    sign_like: bool
    cutoff: float


@dataclass(frozen=True)
class _Fit:
    """An IDIM-IV or output-error fit (internal)."""

    beta: np.ndarray
    cov: np.ndarray
    dof: int


@dataclass(frozen=True)
class _OutputError(_Fit):
    kind: str
    outputs: list[str]


# ---------------------------------------------------------------------------
# signals
# ---------------------------------------------------------------------------


def _butter(x: np.ndarray, ob: float) -> np.ndarray:
    """Zero-phase Butterworth of order 4 at ``ob`` × Nyquist (filtfilt, edges padded by 3 × order samples
    as MATLAB's filtfilt does)."""
    from scipy.signal import butter, filtfilt

    b, a = butter(4, ob)
    return filtfilt(b, a, x, padlen=3 * (max(len(a), len(b)) - 1))


def _decimate(x: np.ndarray, q: int) -> np.ndarray:
    """Decimation by q as MATLAB's ``decimate`` (and scipy's ``decimate(ftype="iir", zero_phase=True)``):
    Chebyshev type I of order 8, 0.05 dB ripple, cut-off 0.8/q, zero phase; the kept samples end on the
    last one (MATLAB's alignment; scipy's starts on the first)."""
    if q <= 1:
        return x
    from scipy.signal import cheby1, filtfilt

    b, a = cheby1(8, 0.05, 0.8 / q)
    y = filtfilt(b, a, x, padlen=3 * (max(len(a), len(b)) - 1))
    n = len(x)
    start = q - (q * -(-n // q) - n) - 1
    return y[start::q]


def _mid(x: np.ndarray) -> np.ndarray:
    """(x_{k−1} + x_k)/2 (x_0 at k = 0): over the central difference's window [t_{k−1}, t_{k+1}], the mean of a
    held (ZOH) input, and the mean of the right-hand side of a sampled (Euler) model, to second order for a
    continuous one."""
    return np.concatenate([x[:1], 0.5 * (x[:-1] + x[1:])])


@dataclass(frozen=True)
class _Filtered:
    """The zero-phase filtered signals and their central differences (internal; None: not logged)."""

    omega: np.ndarray
    domega: np.ndarray
    theta: np.ndarray | None = None
    u: np.ndarray | None = None  # the voltage equation's measured side: the same filter as L di/dt
    i: np.ndarray | None = None
    di: np.ndarray | None = None


def _filtered(log: LogData, speed_from: str, ob: float) -> _Filtered:
    """ω_f, ω̇_f (and θ_f, i_f, di_f) from the zero-phase filtered signals by central differences."""
    Ts, s = log.Ts, log.signals
    theta = None
    if speed_from == "theta":
        theta = _butter(s["theta"], ob)
        omega = np.gradient(theta, Ts)
    else:
        omega = _butter(s["omega"], ob)
        if "theta" in s:
            theta = _butter(s["theta"], ob)
    u = i = di = None
    if "u" in s:
        # the voltage is a held (ZOH) command: the central difference (i_{k+1} − i_{k−1})/(2 Ts) is the mean of
        # di/dt over [t_{k−1}, t_{k+1}], over which the held input's mean is (u_{k−1} + u_k)/2
        u = _butter(_mid(s["u"]), ob)
    if "i" in s:
        i = _butter(s["i"], ob)
        di = np.gradient(i, Ts)
    return _Filtered(omega=omega, domega=np.gradient(omega, Ts), theta=theta, u=u, i=i, di=di)


def _friction_column(a: float, w: np.ndarray, sign_like: bool) -> np.ndarray:
    """The friction regressor: sign(ω) in the sign-like limit (the robotics model), tanh(a ω) otherwise."""
    return np.sign(w) if sign_like else np.tanh(a * w)


def _slope(fixed: dict[str, float], omega: np.ndarray) -> float:
    if "plant.friction_slope" in fixed:
        return fixed["plant.friction_slope"]
    peak = float(np.max(np.abs(omega)))
    return SIGN_LIMIT / peak if peak > 0 else SIGN_LIMIT


def _equations(log: LogData, f: _Filtered, pl: Plan, a: float, sign_like: bool = False):
    """[(name, {param: column}, known column)] with Σ θ_p column_p = known (raw measured sides unfiltered)."""
    s = log.signals
    eqs = []
    if pl.mechanical:
        w = f.omega
        # ω logged: ω̇ by one central difference, the right-hand side's mean over its window (_mid); ω from θ
        # (a position log): q̇, q̈ and the torque at the same sample, as the robotics IDIM-LS script
        mid = _mid if pl.speed_from == "omega" else (lambda x: x)
        eqs.append(("torque", {"plant.J": f.domega, "plant.b": mid(w),
                               "plant.friction_coulomb": mid(_friction_column(a, w, sign_like)),
                               "disturbance.offset": -np.ones_like(w), "plant.K": -mid(s["i"])},
                    mid(s["d"]) if "d" in s else np.zeros_like(w)))  # a logged load torque is known
    if pl.electrical:
        eqs.append(("voltage", {"plant.L": f.di, "plant.R": _mid(f.i), "plant.K": _mid(f.omega)}, f.u))
    return eqs


def _tstat975(dof: int) -> float:
    from scipy.stats import t

    return float(t.ppf(0.975, max(dof, 1)))


def _rows(log: LogData, f: _Filtered, pl: Plan, fixed: dict[str, float], a: float, sign_like: bool,
          q: int):
    """The decimated regressor block and measured side of each equation: [(name, X (n, p), y (n,))]."""
    out = []
    for name, cols, known in _equations(log, f, pl, a, sign_like):
        y = known[N_BORDER:].copy()
        X = []
        for p, col in cols.items():
            c = col[N_BORDER:]
            if p in pl.free:
                X.append(c)
            else:
                y = y - fixed[p] * c
        yd = _decimate(y, q)
        full = np.zeros((len(yd), len(pl.free)))
        idx = [pl.free.index(p) for p in cols if p in pl.free]
        if X:
            full[:, idx] = np.column_stack([_decimate(c, q) for c in X])
        out.append((name, full, yd))
    return out


def idim_ls(log: LogData, pl: Plan, fixed: dict[str, float], cutoff: float = 0.2, q: int | None = None) -> _Idim:
    """The IDIM-LS estimates, covariance, residuals per equation and the decimated regressors
    (decimation by ``q``, default round(2 / cutoff))."""
    f = _filtered(log, pl.speed_from, cutoff)
    a = _slope(fixed, f.omega)
    sign_like = "plant.friction_slope" not in fixed
    q = max(1, int(round(2.0 / cutoff))) if q is None else q
    rows = _rows(log, f, pl, fixed, a, sign_like, q)
    names_eq = [r[0] for r in rows]
    rows_X = [r[1] for r in rows]
    rows_y = [r[2] for r in rows]
    # pass 1: each equation scaled by its measured side's spread; pass 2: by its residual std
    w = [1.0 / max(np.std(y), np.std(X @ np.ones(X.shape[1])), 1e-300) for X, y in zip(rows_X, rows_y)]
    for _ in range(2):
        X = np.vstack([Xi * wi for Xi, wi in zip(rows_X, w)])
        y = np.concatenate([yi * wi for yi, wi in zip(rows_y, w)])
        beta, *_ = np.linalg.lstsq(X, y, rcond=None)
        res = [yi - Xi @ beta for Xi, yi in zip(rows_X, rows_y)]
        sig = [max(float(np.std(r)), 1e-300) for r in res]
        w = [1.0 / s for s in sig]
    X = np.vstack([Xi * wi for Xi, wi in zip(rows_X, w)])
    n, p = X.shape
    rss = float(np.sum((np.concatenate([yi * wi for yi, wi in zip(rows_y, w)]) - X @ beta) ** 2))
    XtX = X.T @ X
    cond = float(np.linalg.cond(X / np.maximum(np.linalg.norm(X, axis=0), 1e-300)))
    cov = np.linalg.pinv(XtX) * rss / max(n - p, 1)
    return _Idim(beta=beta, cov=cov, dof=n - p, residuals=dict(zip(names_eq, res)), sigma=dict(zip(names_eq, sig)),
                 fitted={nm: Xi @ beta for nm, Xi in zip(names_eq, rows_X)}, measured=dict(zip(names_eq, rows_y)),
                 slope=a, decimation=q, cond=cond, filtered=f, X=rows_X, weights=w, sign_like=sign_like,
                 cutoff=cutoff)


#: tanh slopes [s/rad] tried against the sign-like limit when neither --base nor --fix gives plant.friction_slope.
FRICTION_SLOPES = (0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0)
#: A smooth (tanh) friction replaces the sign-like one only when it cuts the torque equation's squared
#: residual by more than this share: the robotics model (sign) is the default reading of a log.
FRICTION_SMOOTH_GAIN = 0.1


def choose_friction_model(log: LogData, pl: Plan, fixed: dict[str, float], cutoff: float, q: int):
    """The friction's shape when nothing fixes it: sign(ω) or friction_coulomb tanh(a ω) for a in
    :data:`FRICTION_SLOPES`, whichever leaves the smallest squared residual of the torque equation (IDIM-LS with
    each shape); tanh only when it beats sign by :data:`FRICTION_SMOOTH_GAIN`. Returns the fixed values (with
    ``plant.friction_slope`` set for a tanh shape) and a record of the choice for the method section."""
    def rss(fx):
        r = idim_ls(log, pl, fx, cutoff, q).residuals["torque"]
        return float(np.sum(r * r)) if np.all(np.isfinite(r)) else math.inf

    sign_rss = rss(fixed)
    tried = {float(a): rss(fixed | {"plant.friction_slope": float(a)}) for a in FRICTION_SLOPES}
    best = min(tried, key=tried.get)
    smooth = tried[best] < (1.0 - FRICTION_SMOOTH_GAIN) * sign_rss
    record = FrictionChoice(
        candidates={"sign": sign_rss, **{f"tanh({a:g} w)": v for a, v in tried.items()}},
        rule=f"the smallest torque-equation residual; tanh only when {100 * FRICTION_SMOOTH_GAIN:g} % below sign",
        chosen=f"tanh({best:g} w)" if smooth else "sign")
    return (fixed | {"plant.friction_slope": best}) if smooth else fixed, record


def idim_iv(log: LogData, pl: Plan, fixed: dict[str, float], idim: _Idim, iterations: int = 3) -> _Fit | None:
    """IDIM-IV (Janot, Vandanjon, Gautier): the instruments are the regressors rebuilt from the model's own
    simulation driven by the logged input (the product's Euler kernel, whole log), so they are free of the
    equation error (an unmodelled load, process noise) that biases IDIM-LS through ω̇ and ω. Open-loop
    logs with ω logged only (a simulation from the input must follow the log). None when not applicable."""
    if "omega" not in log.signals:
        return None
    N = min(log.samples, MAX_SIM_SAMPLES)
    sub = log if N == log.samples else dataclasses.replace(
        log, t=log.t[:N], signals={k: v[:N] for k, v in log.signals.items()})
    f = idim.filtered if N == log.samples else _filtered(sub, pl.speed_from, idim.cutoff)
    a, q, w = idim.slope, idim.decimation, idim.weights
    rows = _rows(sub, f, pl, fixed, a, idim.sign_like, q)
    X = np.vstack([r[1] * wi for r, wi in zip(rows, w)])
    y = np.concatenate([r[2] * wi for r, wi in zip(rows, w)])
    beta = idim.beta
    names = pl.free
    for _ in range(iterations):
        sim = simulate_log(beta[None, :], names, fixed, sub, f, np.array([N_BORDER]), N - N_BORDER,
                           pl.electrical, a)
        if not all(np.all(np.isfinite(v)) for v in sim.values()):
            return None
        sig = dict(sub.signals)
        for k in ("omega", "theta", "i"):
            if k in sim and k in sig and (k != "i" or pl.electrical):
                sig[k] = np.concatenate([sig[k][:N_BORDER], sim[k][0, 0]])
        slog = dataclasses.replace(sub, signals=sig)
        fz = _filtered(slog, pl.speed_from, idim.cutoff)
        zrows = _rows(slog, fz, pl, fixed, a, idim.sign_like, q)
        Z = np.vstack([r[1] * wi for r, wi in zip(zrows, w)])
        try:
            beta = np.linalg.solve(Z.T @ X, Z.T @ y)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(beta)):
            return None
    n, p = X.shape
    e = y - X @ beta
    s2 = float(e @ e) / max(n - p, 1)
    ZX = np.linalg.pinv(Z.T @ X)
    cov = s2 * ZX @ (Z.T @ Z) @ ZX.T
    return _Fit(beta=beta, cov=cov, dof=n - p)


# ---------------------------------------------------------------------------
# output error on the product's kernel
# ---------------------------------------------------------------------------


class _Plants:
    """Parameter arrays (B, 1) that :func:`mpcsmc_cli.plant.motor_rates` broadcasts against (B, S) states."""

    def __init__(self, values: dict[str, np.ndarray]):
        for k, v in values.items():
            setattr(self, k, v)


def simulate_log(values: np.ndarray, names: tuple[str, ...], fixed: dict[str, float], log: LogData,
                 f: _Filtered, starts: np.ndarray, length: int, voltage: bool, slope: float):
    """Euler simulations of B parameter sets over S segments of ``length`` samples from the filtered state.

    Returns {signal: (B, S, length)} for omega, theta (and i when voltage-driven).
    """
    from mpcsmc_cli.plant import motor_rates

    B = values.shape[0]
    par = {}
    for key in ("J", "b", "K", "R", "L", "friction_coulomb"):
        full = "plant." + key
        par[key] = values[:, names.index(full)][:, None] if full in names else np.full((B, 1), fixed.get(full, 1.0))
    par["friction_slope"] = slope
    off = (values[:, names.index("disturbance.offset")][:, None] if "disturbance.offset" in names
           else np.full((B, 1), fixed.get("disturbance.offset", 0.0)))
    p = _Plants(par)
    Ts = log.Ts
    S = len(starts)
    w = np.broadcast_to(f.omega[starts], (B, S)).copy()
    th = np.broadcast_to((np.zeros_like(f.omega) if f.theta is None else f.theta)[starts], (B, S)).copy()
    cur = np.broadcast_to(f.i[starts] if voltage else log.signals["i"][starts], (B, S)).copy()
    out = {"omega": np.empty((B, S, length)), "theta": np.empty((B, S, length))}
    if voltage:
        out["i"] = np.empty((B, S, length))
    u_log, i_log = log.signals.get("u"), log.signals["i"]
    d_log = log.signals.get("d")
    for k in range(length):
        out["omega"][:, :, k] = w
        out["theta"][:, :, k] = th
        idx = starts + k
        dk = off if d_log is None else off + d_log[idx]
        if voltage:
            out["i"][:, :, k] = cur
            dw, di = motor_rates(w, cur, u_log[idx], dk, p)
            cur = cur + Ts * di
        else:
            dw, _ = motor_rates(w, i_log[idx], 0.0, dk, p)
        th = th + Ts * w
        w = w + Ts * dw
    return out


def _segments(log: LogData, N: int, segment: float | None):
    """(starts, length): the whole log when ω is logged; segments of ``segment`` s (0.2) when only θ is."""
    if "omega" in log.signals:
        return np.array([N_BORDER]), N - N_BORDER
    length = max(10, int(round((segment or 0.2) / log.Ts)))
    starts = np.arange(N_BORDER, N - length, length)
    return (starts, length) if len(starts) else (None, 0)


def output_error(log: LogData, pl: Plan, fixed: dict[str, float], beta0: np.ndarray, scale0: np.ndarray,
                 f: _Filtered, slope: float, segment: float | None) -> _OutputError | None:
    """scipy.optimize.least_squares on the simulated outputs: the refined estimates, their covariance, the scheme
    and the outputs fitted (None when the start's simulation diverges or the solver fails)."""
    from scipy.optimize import least_squares

    N = min(log.samples, MAX_SIM_SAMPLES)
    voltage = pl.electrical
    # outputs: ω when logged (θ then adds nothing but its drift), else θ; the current when voltage-driven
    outs = ["omega" if "omega" in log.signals else "theta"] + (["i"] if voltage else [])
    starts, length = _segments(log, N, segment)
    if starts is None:
        return None
    if "omega" in log.signals:
        kind = "speed output error" if not voltage else "output error (speed and current)"
    else:
        kind = (f"multiple shooting on theta{' and current' if voltage else ''} ({len(starts)} segments of "
                f"{length * log.Ts:g} s)")
    meas = {s: np.stack([log.signals[s][st:st + length] for st in starts]) for s in outs}
    spread = {s: max(float(np.std(meas[s])), 1e-300) for s in outs}
    if kind.startswith("multiple"):
        spread = {s: max(float(np.std(np.diff(log.signals[s]))) * length, 1e-300) for s in outs}
    names = pl.free
    sc = np.where(scale0 > 0, scale0, 1.0)

    def sims(z: np.ndarray):
        vals = beta0[None, :] + z * sc[None, :]
        return simulate_log(vals, names, fixed, log, f, starts, length, voltage, slope)

    def resid_of(sim, b):
        return np.concatenate([((sim[s][b] - meas[s]) / spread[s]).ravel() for s in outs])

    def fun(z):
        return resid_of(sims(z[None, :]), 0)

    def jac(z):
        h = 1e-6
        Z = np.vstack([z] + [z + h * np.eye(len(z))[j] for j in range(len(z))])
        sim = sims(Z)
        r0 = resid_of(sim, 0)
        return np.column_stack([(resid_of(sim, j + 1) - r0) / h for j in range(len(z))])

    z0 = np.zeros(len(names))
    with np.errstate(all="ignore"):
        if not np.all(np.isfinite(fun(z0))):  # the start's simulation diverges: no refinement
            return None
        try:
            sol = least_squares(fun, z0, jac=jac, method="trf", max_nfev=8, x_scale="jac")
        except (ValueError, np.linalg.LinAlgError):  # a non-finite Jacobian or residual on the way
            return None
    if not np.all(np.isfinite(sol.fun)):
        return None
    beta = beta0 + sol.x * sc
    J = sol.jac
    n, p = J.shape
    s2 = float(np.sum(sol.fun ** 2)) / max(n - p, 1)
    cov_z = np.linalg.pinv(J.T @ J) * s2
    cov = cov_z * np.outer(sc, sc)
    return _OutputError(beta=beta, cov=cov, dof=n - p, kind=kind, outputs=outs)


# ---------------------------------------------------------------------------
# statistics
# ---------------------------------------------------------------------------


def fit_percent(y: np.ndarray, yhat: np.ndarray) -> float | None:
    """100 (1 − ‖y − ŷ‖ / ‖y − ȳ‖); None when y is constant (not meaningful)."""
    den = float(np.linalg.norm(y - np.mean(y)))
    if den == 0 or not np.all(np.isfinite(yhat)):
        return None
    return 100.0 * (1.0 - float(np.linalg.norm(y - yhat)) / den)


def _xcorr(a: np.ndarray, b: np.ndarray, lags: range) -> list[float]:
    a = a - a.mean()
    b = b - b.mean()
    den = math.sqrt(float(a @ a) * float(b @ b)) or 1.0
    n = len(a)
    out = []
    for k in lags:
        if k >= 0:
            out.append(float(a[: n - k] @ b[k:]) / den)
        else:
            out.append(float(a[-k:] @ b[: n + k]) / den)
    return out


def _prewhiten(u: np.ndarray, e: np.ndarray, order: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """u and e through the inverse of an AR(order) model of u (least squares): the cross-correlation of a
    white input with the residual at positive lags is then zero in open loop (Ljung's prewhitening)."""
    u = u - u.mean()
    n = len(u)
    if n <= 4 * order:
        return u, e - e.mean()
    X = np.column_stack([u[order - j - 1:n - j - 1] for j in range(order)])
    a, *_ = np.linalg.lstsq(X, u[order:], rcond=None)
    ew = e - e.mean()
    Xe = np.column_stack([ew[order - j - 1:n - j - 1] for j in range(order)])
    return u[order:] - X @ a, ew[order:] - Xe @ a


def feedback_share(u: np.ndarray, y: np.ndarray, order_u: int = 40, order_y: int = 5) -> tuple[float, float, int]:
    """The share of the input's prediction error that the output's present and past explain beyond the
    input's own past, and its F statistic and residual degrees of freedom: about 0 (F ~ 1) for an open-loop
    experiment, large when a controller computes u from the measured y (ARX fits of u_k on u_{k−1..k−40}
    and y_{k..k−5}, least squares; the long input history absorbs a narrow-band input such as a chirp)."""
    n = len(u)
    o = max(order_u, order_y)
    k = order_y + 1
    dof = n - o - order_u - k
    if dof < 20:
        return 0.0, 0.0, max(dof, 1)
    uc, yc = u - u.mean(), y - y.mean()
    target = uc[o:]
    past_u = np.column_stack([uc[o - j:n - j] for j in range(1, order_u + 1)])
    past_y = np.column_stack([yc[o - j:n - j] for j in range(0, order_y + 1)])

    def rss(X):
        c, *_ = np.linalg.lstsq(X, target, rcond=None)
        r = target - X @ c
        return float(r @ r)

    base = rss(past_u)
    share = 0.0 if base <= 0 else max(0.0, 1.0 - rss(np.hstack([past_u, past_y])) / base)
    return share, (share / k) / max((1 - share) / dof, 1e-300), dof


def residual_tests(e: np.ndarray, u: np.ndarray, max_lag: int = 25) -> ResidualTests:
    """Whiteness (autocorrelation lags 1..max_lag) and input cross-correlation (lags −max_lag..max_lag,
    positive: the residual after the input) against the band ±1.96/√N; the feedback indicator is the largest
    positive-lag cross-correlation after prewhitening the input."""
    N = len(e)
    max_lag = max(1, min(max_lag, N // 4))
    band = 1.96 / math.sqrt(N)
    ac = _xcorr(e, e, range(1, max_lag + 1))
    xc = _xcorr(u, e, range(-max_lag, max_lag + 1))
    uw, ew = _prewhiten(u, e)
    fb = _xcorr(ew, uw, range(2, max_lag + 1))  # the input 2.. samples after the residual (1: the filters' overlap)
    ac_out = sum(abs(r) > band for r in ac)
    xc_out = sum(abs(r) > band for r in xc)
    return ResidualTests(
        N=N, band=band, lags=max_lag, autocorrelation=ac, cross_correlation=xc,
        autocorrelation_outside=ac_out, cross_correlation_outside=xc_out,
        white=ac_out <= max(1, round(0.05 * max_lag)),
        independent_of_input=xc_out <= max(1, round(0.05 * (2 * max_lag + 1))),
        # feedback: the input reacts to past residuals (u at t + k, k > 0, correlated with e at t)
        feedback_max=max(abs(r) for r in fb),
    )


def _estimates(names, beta, cov, dof) -> dict[str, Estimate]:
    t = _tstat975(dof)
    out = {}
    for j, nm in enumerate(names):
        s = math.sqrt(max(float(cov[j, j]), 0.0))
        out[nm] = Estimate(value=float(beta[j]), std=s, ci95=(float(beta[j] - t * s), float(beta[j] + t * s)))
    return out


def _quiet(fn):
    """Run ``fn`` with numpy's floating-point warnings off (a diverging simulation of a log the model does not
    explain overflows; its results are checked for finiteness instead of printing raw warnings)."""
    import functools
    import warnings

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return fn(*args, **kwargs)

    return wrapper


@_quiet
def identify(log: LogData, free: list[str] | None = None, fixes: dict[str, float] | None = None,
             base: dict[str, float] | None = None, refine: str = "auto", cutoff: float = 0.2,
             segment: float | None = None) -> IdentResult:
    """Identify the free parameters from ``log`` (see the module docstring).

    ``fixes``: the ``--fix`` values; ``base``: the ``--base`` scenario's values of :data:`FIXABLE`
    (None without ``--base``: then the torque scale must be fixed and the friction's shape is chosen from the log,
    :func:`choose_friction_model`).
    """
    fixes = dict(fixes or {})
    if not 0 < cutoff < 1:
        raise InputError("--cutoff", "cutoff", cutoff, "must be in (0, 1) (a fraction of the Nyquist frequency)")
    if refine not in ("auto", "on", "off", "iv"):
        raise InputError("--refine", "refine", refine, "must be auto, on, iv or off")
    pl = plan(log, free, fixes, base is not None)
    from mpcsmc_cli.scenario import PlantParams

    defaults = {"plant." + name: f.default for name, f in PlantParams.model_fields.items()} | {"disturbance.offset": 0.0}
    fixed = {k: v for k, v in ((base or defaults) | fixes).items() if k in FIXABLE and k not in pl.free}
    if base is None and "plant.friction_slope" not in fixes:
        fixed.pop("plant.friction_slope", None)  # the sign-like limit, from the log's speeds
    if log.samples < N_BORDER + MIN_DECIMATED:
        raise InputError(log.path, None, None, f"has {log.samples} samples; identification needs at least "
                         f"{N_BORDER + MIN_DECIMATED} ({N_BORDER} dropped at the start, then {MIN_DECIMATED})")
    warnings = list(log.warnings)
    # decimation by round(2 / cutoff) (10 at the default: the EMPS script's), less when the log is so short
    # that fewer than MIN_DECIMATED samples would remain
    q = max(1, min(int(round(2.0 / cutoff)), (log.samples - N_BORDER) // MIN_DECIMATED))
    friction_choice = None
    if base is None and "plant.friction_slope" not in fixes and pl.mechanical and "plant.friction_coulomb" in pl.free:
        fixed, friction_choice = choose_friction_model(log, pl, fixed, cutoff, q)
    idim = idim_ls(log, pl, fixed, cutoff, q)
    names = pl.free
    beta, cov, dof = idim.beta, idim.cov, idim.dof
    if not (np.all(np.isfinite(beta)) and np.all(np.isfinite(cov))):
        raise InputError(log.path, None, None, "the log does not determine " + ", ".join(names) + " (non-finite "
                         "least-squares estimates): the signals carry too little of the motor's dynamics")
    idim_est = _estimates(names, beta, cov, dof)
    if idim.cond > 1e4:
        warnings.append(f"poorly excited: the normalised regressor's condition number is {idim.cond:.3g}; "
                        "the estimates are nearly collinear (see the correlation matrix)")
    idim_method = IdimMethod(filter=f"Butterworth order 4, zero phase, cut-off {cutoff:g} x Nyquist "
                             f"({cutoff / (2 * log.Ts):g} Hz)", derivative="central differences",
                             decimation=idim.decimation, border_dropped=N_BORDER, friction_slope=idim.slope,
                             equations=tuple(idim.residuals))
    used = "IDIM-LS"
    oe = None
    iv_method = refinement = None
    if refine != "off":
        iv = idim_iv(log, pl, fixed, idim)
        if iv is not None:
            beta, cov, dof = iv.beta, iv.cov, iv.dof
            used = "IDIM-IV"
            iv_method = IvMethod(instruments="regressors of the model's simulation from the logged input "
                                 "(3 iterations from IDIM-LS)", values=dict(zip(names, map(float, beta))))
    if refine != "off" and refine != "iv":
        scale0 = np.array([max(abs(b), math.sqrt(max(cov[j, j], 0.0)), 1e-12) for j, b in enumerate(beta)])
        oe = output_error(log, pl, fixed, beta, scale0, idim.filtered, idim.slope, segment)
    if oe is not None:
        def sim_cost(b):
            out = _simulate_outputs(log, pl, names, b, fixed, idim.filtered, idim.slope, segment)
            return math.inf if out is None else sum(
                float(np.sum((m - y) ** 2)) / max(float(np.var(m)) * m.size, 1e-300) for m, y in out.values())

        # accepted when it explains the log's outputs clearly better (10 % less squared simulation error)
        better = sim_cost(oe.beta) < 0.9 * sim_cost(beta)
        shooting = oe.kind.startswith("multiple")
        take = refine == "on" or (better and not shooting)
        note = None
        if take and np.all(np.isfinite(oe.beta)):
            beta, cov, dof = oe.beta, oe.cov, oe.dof
            used = oe.kind
        elif shooting:
            note = "closed-loop position log: the IDIM-LS estimates stand; the multiple-shooting output error is a check"
        refinement = Refinement(kind=oe.kind, outputs=tuple(oe.outputs), values=dict(zip(names, map(float, oe.beta))),
                                improves_simulation=better, note=note)
    method = Method(idim_ls=idim_method, friction_model=friction_choice, idim_iv=iv_method, refinement=refinement,
                    estimates_from=used, simulated_samples=min(log.samples, MAX_SIM_SAMPLES))
    est = _estimates(names, beta, cov, dof)
    for k, e in est.items():
        if k in ("plant.J", "plant.K", "plant.R", "plant.L") and not e.value > 0 or \
                k in ("plant.b", "plant.friction_coulomb") and not e.value >= 0:
            warnings.append(f"{k} is estimated at {e.value:.3g}, which no motor has: the model does not explain "
                            "this log (check the columns, their units and signs)")
    sd = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    corr = cov / np.outer(sd, sd)
    pairs = [CorrelatedPair(a=names[a], b=names[b], rho=float(corr[a, b]))
             for a in range(len(names)) for b in range(a + 1, len(names)) if abs(corr[a, b]) > 0.95]
    for pair in pairs:
        warnings.append(f"{pair.a} and {pair.b} are correlated (rho = {pair.rho:.3f}): the log hardly separates them")
    # residual tests on the IDIM equation error of the first equation, against its input
    eq = next(iter(idim.residuals))
    e = idim.residuals[eq]
    q = idim.decimation
    inp = _decimate(log.signals["u" if pl.electrical else "i"][N_BORDER:], q)  # the experiment's input
    base_tests = residual_tests(e, inp)
    out_sig = "theta" if "theta" in log.signals else "omega"
    share, F, n_fb = feedback_share(inp, _decimate(log.signals[out_sig][N_BORDER:], q))
    from scipy.stats import f as f_dist

    # F test of the 6 added output regressors at the 0.1 % level
    tests = EquationResidualTests(**dict(base_tests), equation=eq, feedback_share=share, feedback_F=F,
                                  feedback_F_critical=float(f_dist.ppf(0.999, 6, n_fb)))
    if F > tests.feedback_F_critical or tests.feedback_max > 3 * tests.band:
        warnings.append(f"the log looks closed-loop: {out_sig} explains {100 * share:.1f} % of the input's "
                        f"innovation (F = {F:.3g} > {tests.feedback_F_critical:.3g}; prewhitened input after the residual: |rho| up to {tests.feedback_max:.2f},"
                        f" band {tests.band:.3f}); a simulation from the logged input does not reproduce it, "
                        "and equation-error estimates may be biased by the feedback")
    est_fit = _fit_block(log, names, beta, fixed, pl, idim, segment)
    sim = _simulate_outputs(log, pl, names, beta, fixed, idim.filtered, idim.slope, segment)
    series = IdentSeries(**({} if sim is None else _series(log, sim)),
                         residual=ResidualSeries(equation=eq, autocorrelation=tests.autocorrelation, band=tests.band,
                                                 values=_thin(e, MAX_POINTS).tolist()))
    data = IdentData(file=log.path, sha256=log.sha256, samples=log.samples, rows=log.rows, Ts=log.Ts,
                     columns=log.columns)
    return IdentResult(parameters=est, fixed=fixed,
                       correlation=Correlation(names=names, matrix=corr.tolist(), flagged=pairs),
                       residual_std={k: float(v) for k, v in idim.sigma.items()},
                       fit=Fits(estimation=est_fit, validation=None), residual_tests=tests, data=data,
                       method=method, idim_ls=idim_est, warnings=tuple(warnings), series=series)


MAX_POINTS = 2000


def _thin(x: np.ndarray, n: int) -> np.ndarray:
    """Every k-th value so that at most n remain (the report's plots)."""
    return x[:: max(1, -(-len(x) // n))]


def _series(log: LogData, sim: dict) -> dict[str, SignalSeries]:
    """Measured against simulated signals (the refinement's scheme), thinned to MAX_POINTS for the report."""
    out = {}
    for s_, (meas, yhat) in sim.items():
        m, y = meas.ravel(), yhat.ravel()
        t = log.t[N_BORDER:N_BORDER + len(m)]
        out[s_] = SignalSeries(t=_thin(t, MAX_POINTS).tolist(), measured=_thin(m, MAX_POINTS).tolist(),
                               simulated=_thin(y, MAX_POINTS).tolist(), segments=int(meas.shape[0]))
    return out


def _fit_block(log, names, beta, fixed, pl, idim_or_none, segment) -> dict[str, float | None]:
    """Fit % per logged signal of the model's simulation (the refinement's scheme) and of the inverse model."""
    out: dict[str, float | None] = {}
    f = _filtered(log, pl.speed_from, 0.2) if idim_or_none is None else idim_or_none.filtered
    slope = _slope(fixed, f.omega) if idim_or_none is None else idim_or_none.slope
    fx = dict(fixed)
    oe = _simulate_outputs(log, pl, names, beta, fx, f, slope, segment)
    if oe is not None:
        for s, (y, yhat) in oe.items():
            out[s] = fit_percent(y.ravel(), yhat.ravel())
    return out


def _simulate_outputs(log, pl, names, beta, fixed, f, slope, segment):
    N = min(log.samples, MAX_SIM_SAMPLES)
    voltage = pl.electrical
    starts, length = _segments(log, N, segment)
    if starts is None:
        return None
    sim = simulate_log(np.asarray(beta)[None, :], names, fixed, log, f, starts, length, voltage, slope)
    out = {}
    for s in ("theta", "omega", "i"):
        if s in log.signals and s in sim:
            meas = np.stack([log.signals[s][st:st + length] for st in starts])
            out[s] = (meas, sim[s][0])
    return out


@_quiet
def validation_fit(result: IdentResult, log: LogData, free_plan: Plan, segment=None) -> dict[str, float | None]:
    """Fit % of the identified model on a held-out log (same columns)."""
    names = tuple(result.parameters)
    beta = np.array([result.parameters[n].value for n in names])
    return _fit_block(log, names, beta, result.fixed | {"plant.friction_slope": result.method.idim_ls.friction_slope},
                      free_plan, None, segment)


def with_validation(result: IdentResult, fit: dict[str, float | None]) -> IdentResult:
    """``result`` with the fit % on a held-out log."""
    return result.model_copy(update={"fit": Fits(estimation=result.fit.estimation, validation=fit)})


@_quiet
def validate_log(values: dict[str, float], log: LogData, segment: float | None = None) -> ValidationResult:
    """A scenario's motor (``values``: :data:`FIXABLE` keys) driven by the logged input, against the logged
    outputs: fit %, RMSE, max error per signal and the residual tests of the first output."""
    have = set(log.signals)
    speed = "omega" if "omega" in have else ("theta" if "theta" in have else None)
    if "i" not in have or speed is None:
        raise InputError(log.path, None, None, "validate needs a current (or current command) column i and "
                         "omega or theta (--columns)")
    pl = Plan(mechanical=True, electrical="u" in have, free=(), speed_from=speed)
    f = _filtered(log, speed, 0.2)
    fixed = dict(values)
    slope = fixed.get("plant.friction_slope", _slope({}, f.omega))
    out = _simulate_outputs(log, pl, (), np.zeros(0), fixed, f, slope, segment)
    if out is None:
        raise InputError(log.path, None, None, "is too short to validate")
    signals = {}
    tests = None
    for s, (y, yhat) in out.items():
        e = (y - yhat).ravel()
        signals[s] = SignalFit(fit=fit_percent(y.ravel(), yhat.ravel()), rmse=float(np.sqrt(np.mean(e ** 2))),
                               max_error=float(np.max(np.abs(e))))
        if tests is None:
            inp = np.stack([log.signals["u" if pl.electrical else "i"][st:st + y.shape[1]]
                            for st in range(N_BORDER, N_BORDER + y.shape[0] * y.shape[1], y.shape[1])]).ravel()
            tests = SignalResidualTests(**dict(residual_tests(e, inp)), signal=s)
    scheme = ("simulation over the whole log" if "omega" in have
              else "multiple shooting on theta (segments of 0.2 s from the filtered state)")
    return ValidationResult(signals=signals, residual_tests=tests, scheme=scheme,
                            data=LogInfo(file=log.path, sha256=log.sha256, samples=log.samples, Ts=log.Ts),
                            warnings=log.warnings)
