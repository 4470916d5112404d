"""Classical linear analysis of a scenario: model, sliding surface, MPC gain, PID loop.

In speed mode (``reference.quantity = "speed"``) the loops are closed on ω:
the PID's plant is ω/u, the surface is the speed surface and the MPC and SMC
feedback act on (ω, i) (θ is not regulated; :mod:`mpcsmc_cli.tracking`).

The discrete loops include ``implementation.delay_samples`` of computation delay as z^−d
(:func:`with_delay`), and report their delay margin (:func:`delay_margin`).

Everything here is pure: plain arrays in, plain arrays (or python-control
systems) out. Complex numbers are returned as numpy arrays; :mod:`.` turns
them into ``[re, im]`` pairs for the JSON-able result.

Linearisation points
--------------------
``rest``  x = 0 (θ = ω = i = 0): the friction slope is f_nl'(0) = c a, the
          stiffest the tangent of the tanh friction gets.
``peak``  x = (0, ω_peak, 0), ω_peak = max_k |ṙ(t_k)| over the metric window:
          the speed the reference asks for at its fastest (the friction slope
          there is nearly zero). Only ω enters the Jacobian.
"""

from __future__ import annotations

import math

import numpy as np

from mpcsmc_cli.controllers.mpc import CondensedQP, prediction_model, state_weights
from mpcsmc_cli.controllers.smc import du_sensitivity
from mpcsmc_cli.exec.background import import_frozen
from mpcsmc_cli.plant import euler_discretize, friction_slope_at, input_matrix, linearize, sampled_model
from mpcsmc_cli.scenario import PlantParams, Scenario, SMCParams

# ---------------------------------------------------------------------------
# Model
# ---------------------------------------------------------------------------


def import_control():
    """python-control, imported (on first use) by :func:`mpcsmc_cli.exec.background.import_frozen`.

    Importing it loads scipy.signal, scipy.stats and matplotlib: some 140 000 objects that live as
    long as the process, which the cyclic collector's passes during and after the import would walk
    again and again (``analyze paper``: 0.3-0.9 s of the main thread's time, beside 1.2-1.4 s for the
    import itself).
    """
    return import_frozen("control")[0]


def operating_point(omega: float) -> np.ndarray:
    """The state (0, ω, 0) at which the plant is linearised (only ω matters)."""
    return np.array([0.0, float(omega), 0.0])


def model_at(x0, p: PlantParams, Ts: float, simulation=None) -> dict:
    """The linearised plant at x0: continuous, forward-Euler and ZOH discretisations, and the run's.

    Returns
    -------
    dict
        ``A``, ``B``, ``C`` (arrays); ``sys`` (python-control ``StateSpace``,
        input u, output θ); ``sys_euler`` and ``sys_zoh`` (discrete, ``dt = Ts``);
        ``poles``, ``poles_euler``, ``poles_zoh`` (complex arrays, sorted);
        ``sys_speed``, ``sys_speed_euler`` (ω/u: the (ω, i) subsystem, continuous
        and forward Euler, the plant of speed control);
        ``dc_gain_theta`` (θ/u at s = 0: infinite, θ integrates ω) and
        ``dc_gain_speed`` (ω/u at s = 0, rad/s per V, ``control.dcgain`` of the
        (ω, i) subsystem; ``dc_gain_speed_analytic`` = K/(R (b + f_nl'(ω0)) + K²)).
        ``Ad_run``, ``Bd_run``, ``sys_run``, ``sys_speed_run`` and ``run_discretization`` (its
        name): the discretisation the run integrates (:func:`mpcsmc_cli.plant.sampled_model` of
        ``simulation``, the scenario's ``[simulation]``; forward Euler when it is None), on which
        the discrete loops are closed.
    """
    control = import_control()

    A, B, C, _ = linearize(np.asarray(x0, dtype=float), p, with_friction=True)
    D = np.zeros((1, 1))
    sys = control.ss(A, B, C, D)
    Ad, Bd = euler_discretize(A, B, Ts)
    sys_euler = control.ss(Ad, Bd, C, D, Ts)
    sys_zoh = control.c2d(sys, Ts, method="zoh")
    # ω/u: the (ω, i) subsystem (the θ integrator makes the full A singular)
    speed = control.ss(A[1:, 1:], B[1:], np.array([[1.0, 0.0]]), D)
    Ad_w, Bd_w = euler_discretize(A[1:, 1:], B[1:], Ts)
    speed_euler = control.ss(Ad_w, Bd_w, np.array([[1.0, 0.0]]), D, Ts)
    if simulation is None or simulation.integrator == "euler":
        Ad_run, Bd_run, run_name, sys_run, speed_run = Ad, Bd, "forward-Euler", sys_euler, speed_euler
    else:
        Ad_run, Bd_run, run_name = sampled_model(A, B, simulation)
        sys_run = control.ss(Ad_run, Bd_run, C, D, Ts)
        Ad_wr, Bd_wr, _ = sampled_model(A[1:, 1:], B[1:], simulation)
        speed_run = control.ss(Ad_wr, Bd_wr, np.array([[1.0, 0.0]]), D, Ts)
    damping = p.b + float(friction_slope_at(float(x0[1]), p))
    return {
        "A": A,
        "B": B,
        "C": C,
        "Ad_euler": Ad,
        "Bd_euler": Bd,
        "Ad_zoh": np.asarray(sys_zoh.A),
        "Bd_zoh": np.asarray(sys_zoh.B),
        "sys": sys,
        "sys_euler": sys_euler,
        "sys_zoh": sys_zoh,
        "sys_speed": speed,
        "sys_speed_euler": speed_euler,
        "poles": sort_complex(np.linalg.eigvals(A)),
        "poles_euler": sort_complex(np.linalg.eigvals(Ad)),
        "poles_zoh": sort_complex(np.linalg.eigvals(np.asarray(sys_zoh.A))),
        "dc_gain_theta": math.inf,
        "dc_gain_speed": float(np.real(control.dcgain(speed))),
        "dc_gain_speed_analytic": p.K / (p.R * damping + p.K**2),
        "Ad_run": Ad_run,
        "Bd_run": Bd_run,
        "sys_run": sys_run,
        "sys_speed_run": speed_run,
        "run_discretization": run_name,
    }


def sort_complex(z) -> np.ndarray:
    """Eigenvalues in a stable order: by real part, then imaginary part (descending)."""
    z = np.asarray(z, dtype=complex).ravel()
    return z[np.lexsort((-z.imag, z.real))]


# ---------------------------------------------------------------------------
# Sliding surface
# ---------------------------------------------------------------------------


def surface_row(x0, smc: SMCParams, p: PlantParams, quantity: str = "position") -> np.ndarray:
    """c with s ≈ c x + (reference terms) for the linearised plant at x0 (e = r − θ).

    ``error-derivatives``: s = λ1 e + λ2 ė + λ3 ë, ë = r̈ − (K i − b ω − f_nl(ω))/J,
    so c = [−λ1, −λ2 + λ3 (b + f_nl'(ω0))/J, −λ3 K/J].
    ``paper-literal``: s = λ1 e + λ2 ė + λ3 i, c = [−λ1, −λ2, λ3].
    Speed mode (e = r − ω): s = λ1 e + λ2 ė, ė = ṙ − (K i − b ω − f_nl(ω))/J,
    so c = [0, −λ1 + λ2 (b + f_nl'(ω0))/J, −λ2 K/J].
    """
    l1, l2, l3 = smc.lam
    damping = p.b + float(friction_slope_at(float(x0[1]), p))
    if quantity == "speed":
        return np.array([0.0, -l1 + l2 * damping / p.J, -l2 * p.K / p.J])
    if smc.surface == "error-derivatives":
        return np.array([-l1, -l2 + l3 * damping / p.J, -l3 * p.K / p.J])
    return np.array([-l1, -l2, l3])


def sliding_dynamics(smc: SMCParams, p: PlantParams, x0=(0.0, 0.0, 0.0), quantity: str = "position") -> dict:
    """The dynamics that s = 0 imposes, their eigenvalues and a verdict.

    ``error-derivatives``: on s = 0, λ3 ë + λ2 ė + λ1 e = 0, so the eigenvalues
    are the roots of λ3 p² + λ2 p + λ1 (independent of the plant).

    ``paper-literal``: on s = 0 the current is i = −(λ1 e + λ2 ė)/λ3; with
    r = 0 (e = −θ) and the plant linearised at x0 (damping b' = b + f_nl'(ω0)),
    J θ̈ = K i − b' θ̇ gives the characteristic polynomial
    p² + (b'/J − K λ2/(J λ3)) p − K λ1/(J λ3): its constant term is negative,
    so one root is real and positive (positive feedback of the angle).

    Speed mode (e = r − ω): on s = 0, λ2 ė + λ1 e = 0: one eigenvalue −λ1/λ2.

    In all cases ``eigenvalues_equivalent_control`` cross-checks the result:
    the eigenvalues of (I − B (cB)⁻¹ c) A, the linearised plant under the
    equivalent control that keeps ṡ = 0, without the one zero eigenvalue that
    belongs to the s direction (in speed mode on the (ω, i) subsystem: θ is
    not regulated and would add the integrator's zero).
    """
    l1, l2, l3 = smc.lam
    x0 = np.asarray(x0, dtype=float)
    if quantity == "speed":
        poly = np.array([l2, l1])
        text = f"{l2:g} p + {l1:g} = 0 (speed error e = r − ω on s = 0)"
    elif smc.surface == "error-derivatives":
        poly = np.array([l3, l2, l1])
        text = f"{l3:g} p² + {l2:g} p + {l1:g} = 0 (e on s = 0)"
    else:
        damping = p.b + float(friction_slope_at(float(x0[1]), p))
        poly = np.array([1.0, damping / p.J - p.K * l2 / (p.J * l3), -p.K * l1 / (p.J * l3)])
        text = (f"p² + {poly[1]:.6g} p + {poly[2]:.6g} = 0 (θ on s = 0, plant linearised at ω = {x0[1]:g}, r = 0)")
    eig = sort_complex(np.roots(poly))
    A = linearize(x0, p, with_friction=True)[0]
    B = input_matrix(p)
    c = surface_row(x0, smc, p, quantity)
    keep = slice(1, 3) if quantity == "speed" else slice(0, 3)
    A, B, c_k = A[keep, keep], B[keep], c[keep]
    cB = float(c_k @ B[:, 0])
    if cB != 0 and math.isfinite(cB):
        A_eq = (np.eye(len(c_k)) - np.outer(B[:, 0], c_k) / cB) @ A
        eq = np.linalg.eigvals(A_eq) if np.isfinite(A_eq).all() else np.full(len(c_k), np.nan, dtype=complex)
        eq = sort_complex(np.delete(eq, int(np.argmin(np.abs(np.nan_to_num(eq, nan=np.inf))))))
    else:  # s does not depend on u (λ3 = 0 in 'error-derivatives'): no equivalent control
        eq = np.array([], dtype=complex)
    return {
        "surface": smc.surface if quantity == "position" else f"{smc.surface} (speed)",
        "polynomial": poly,
        "dynamics": text,
        "eigenvalues": eig,
        "eigenvalues_equivalent_control": eq,
        "stable": bool(np.all(eig.real < 0)),
        "ds_du": du_sensitivity(smc, p, quantity),
        "surface_row": c,
    }


# ---------------------------------------------------------------------------
# MPC as a linear state feedback
# ---------------------------------------------------------------------------


def mpc_gain(scenario: Scenario, x_lin) -> dict:
    """The unconstrained MPC at the linearisation point x_lin as u = −K x + feedforward.

    The condensed QP (:class:`~mpcsmc_cli.controllers.mpc.CondensedQP`) has
    cost ½ Uᵀ H U + gᵀ U with g = 2 (WG)ᵀ (Φ x0 + Γ c − x_ref): affine in x0
    and in the targets. Without the box the minimiser is U* = −H⁻¹ g, and its
    first move is u0 = −K x0 + K_ff vec(x_ref) − (affine term of c). K is read
    off column by column (x0 = unit vectors, c = 0, x_ref = 0) — for the model
    at rest c = 0 exactly.

    Returns
    -------
    dict
        ``K`` (3,), ``K_ff`` (Np, 3) the gain of each target x_ref,k+i (zero
        for unweighted states), ``H`` (Nc×Nc), ``hessian_eigenvalues``,
        ``hessian_condition``, ``hessian_pd`` and the prediction model ``Ad``,
        ``Bd``.
    """
    m = scenario.mpc
    Ts = scenario.simulation.Ts
    Ad, Bd, _c = prediction_model(np.asarray(x_lin, dtype=float), scenario.model_plant, m, Ts)
    w = state_weights(m, scenario.reference.quantity)
    qp = CondensedQP(m.Np, m.Nc, w, m.R)
    zero_ref = np.zeros((m.Np, 3))
    cols = []
    H = None
    with np.errstate(all="ignore"):
        for j in range(3):
            e = np.zeros(3)
            e[j] = 1.0
            H, g, Gw, _ = qp.build(Ad, Bd, np.zeros(3), e, zero_ref)
            cols.append(_solve(H, g)[0])
        K = np.array(cols)
        # feedforward: ∂u0/∂x_ref = (H⁻¹ 2 (WG)ᵀ)[0] on the weighted rows
        _, _, Gw, _ = qp.build(Ad, Bd, np.zeros(3), np.zeros(3), zero_ref)
        M = _solve(H, 2.0 * (Gw * qp.wflat[:, None]).T)[0]
    K_ff = np.zeros((m.Np, 3))
    K_ff[:, qp.rows] = M.reshape(m.Np, len(qp.rows))
    finite = bool(np.isfinite(H).all())
    ev = np.linalg.eigvalsh(0.5 * (H + H.T)) if finite else np.full(H.shape[0], np.nan)
    # H = Gᵀ W G + R I with W ⪰ 0: its smallest eigenvalue is >= R > 0 by construction. The
    # computed one can come out below R (even negative) by rounding, by about eps·λmax, when
    # the prediction grows fast (unstable Euler model, large Q); that is ill conditioning,
    # not indefiniteness, so the condition number uses max(λmin, R).
    lam_min = max(float(ev.min()), m.R) if finite else math.nan
    return {
        "K": K,
        "K_ff": K_ff,
        "H": H,
        "hessian_eigenvalues": ev,
        "hessian_pd": bool(finite and m.R > 0),
        "hessian_condition": float(ev.max() / lam_min) if finite else math.inf,
        "Ad": Ad,
        "Bd": Bd,
    }


def _solve(H: np.ndarray, g: np.ndarray) -> np.ndarray:
    """H⁻¹ g; least squares when H is numerically singular, NaN when H is not finite."""
    if not (np.isfinite(H).all() and np.isfinite(g).all()):
        return np.full(np.shape(g), np.nan)
    try:
        return np.linalg.solve(H, g)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(H, g, rcond=None)[0]


def closed_loop_eigenvalues(Ad: np.ndarray, Bd: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Eigenvalues of A_d − B_d K (u = −K x); NaN when the gain is not finite."""
    M = Ad - Bd @ np.atleast_2d(K)
    if not np.isfinite(M).all():
        return np.full(M.shape[0], np.nan, dtype=complex)
    return sort_complex(np.linalg.eigvals(M))


def smc_linear_gain(scenario: Scenario, x_lin, k: float) -> np.ndarray:
    """K_smc with u_SMC = −K_smc x inside the boundary layer, at gain k.

    Inside |s| < η, u_SMC = sign · k · s/η with sign = −sign(∂ṡ/∂u), and
    s = c x + (reference terms) is linear in the state at the linearisation
    point (:func:`surface_row`); so K_smc = −sign · k · c/η.
    """
    smc, p, q = scenario.smc, scenario.model_plant, scenario.reference.quantity
    sign = -math.copysign(1.0, du_sensitivity(smc, p, q))
    return -sign * k * surface_row(x_lin, smc, p, q) / smc.eta


# ---------------------------------------------------------------------------
# PID loop
# ---------------------------------------------------------------------------


def pid_discrete_tf(scenario: Scenario):
    """C(z) of :class:`~mpcsmc_cli.controllers.simple.PID` exactly as simulated.

    u_k = Kp e_k + Ki Ts Σ_{j≤k} e_j + D_k, D_k = (Tf D_{k−1} + Kd (e_k − e_{k−1}))/(Tf + Ts):
    C(z) = Kp + Ki Ts z/(z − 1) + Kd (z − 1)/((Tf + Ts) z − Tf)
    (no clipping, no anti-windup: the linear part).
    """
    import control

    q = scenario.pid
    Ts = scenario.simulation.Ts
    z = control.tf([1.0, 0.0], [1.0], Ts)
    return q.kp + q.ki * Ts * z / (z - 1) + q.kd * (z - 1) / ((q.derivative_filter + Ts) * z - q.derivative_filter)


def pid_continuous_tf(scenario: Scenario):
    """The continuous equivalent C(s) = Kp + Ki/s + Kd s/(Tf s + 1)."""
    import control

    q = scenario.pid
    s = control.tf([1.0, 0.0], [1.0])
    return q.kp + q.ki / s + q.kd * s / (q.derivative_filter * s + 1)


GAIN_RANGE = (1e-4, 1e4)
"""The loop gains k of k·L that :func:`loop_margins` examines (±80 dB): a gain margin beyond them is "none"."""
GAIN_GRID_PER_DECADE = 40
"""Grid points per decade of k between which a change of stability is located by bisection."""


def _gain_stability(loop):
    """``stable(k)``: whether the unity feedback of k·L is asymptotically stable, from the closed-loop
    eigenvalues of L's state-space realisation (A − k B C/(1 + k D)); discrete loops on |z| < 1."""
    import control

    ss = control.ss(loop)
    A, B, C, D = (np.asarray(m, dtype=float) for m in (ss.A, ss.B, ss.C, ss.D))
    discrete = bool(ss.isdtime(strict=True))
    d = float(D.ravel()[0]) if D.size else 0.0

    def stable(k: float) -> bool:
        den = 1.0 + k * d
        if den == 0.0:
            return False
        if not A.size:
            return True
        ev = np.linalg.eigvals(A - (k / den) * (B @ C))
        if not np.isfinite(ev).all():
            return False
        return bool(np.all(np.abs(ev) < 1.0)) if discrete else bool(np.all(ev.real < 0.0))

    def crossing_frequency(k: float) -> float:
        """The frequency of the closed-loop pole nearest the stability boundary at gain k [rad/s]."""
        if not A.size:
            return math.nan
        ev = np.linalg.eigvals(A - (k / (1.0 + k * d)) * (B @ C))
        if discrete:
            z = ev[int(np.argmin(np.abs(np.abs(ev) - 1.0)))]
            return float(abs(np.angle(z)) / ss.dt)
        z = ev[int(np.argmin(np.abs(ev.real)))]
        return float(abs(z.imag))

    return stable, crossing_frequency


def gain_margins(loop) -> dict:
    """Upward and downward gain margins of a SISO loop L, the textbook way: the factors by which the
    loop gain can rise (``gm_up`` > 1) or fall (``gm_down`` < 1) before the unity-feedback closed loop
    of k·L loses stability, with the frequencies at which its poles then reach the boundary.

    The closed loop of k·L is examined directly (its eigenvalues over a grid of k in
    :data:`GAIN_RANGE`, the stability changes located by bisection), so a phase that only
    approaches −180° asymptotically (a type-2 loop at ω → 0, the integrator's pole at z = 1)
    gives no spurious margin of −100 dB and more. ``None`` where the loop stays stable over the
    whole range in that direction ("none": no phase crossover there) and every figure ``None``
    when the loop itself (k = 1) is unstable (margins of an unstable loop mean nothing).
    """
    stable, freq = _gain_stability(loop)
    out = {"stable": stable(1.0), "gm_up": None, "wcg_up": None, "gm_down": None, "wcg_down": None}
    if not out["stable"]:
        return out
    lo, hi = GAIN_RANGE

    def edge(k_in: float, k_out: float) -> float:
        """The stability boundary between k_in (stable) and k_out (not), bisected in log k."""
        a, b = math.log(k_in), math.log(k_out)
        for _ in range(60):
            m = 0.5 * (a + b)
            if stable(math.exp(m)):
                a = m
            else:
                b = m
        return math.exp(0.5 * (a + b))

    for side, end in (("up", hi), ("down", lo)):  # the first gain from 1 towards ``end`` that destabilises
        prev = 1.0
        for k in np.exp(np.linspace(0.0, math.log(end), int(GAIN_GRID_PER_DECADE * abs(math.log10(end))) + 1))[1:]:
            if not stable(float(k)):
                g = edge(prev, float(k))
                out[f"gm_{side}"], out[f"wcg_{side}"] = g, freq(g)
                break
            prev = float(k)
    return out


def _db(g) -> float | None:
    return None if g is None else 20 * math.log10(g)


def loop_margins(loop) -> dict:
    """Gain and phase margins of a SISO loop L.

    ``gm`` (absolute) and ``gm_db``: the upward gain margin (:func:`gain_margins`, the factor
    the loop gain can rise by), ``wcg`` its phase-crossover frequency; ``gm_infinite`` when there
    is none (the loop stays stable for every larger gain examined; JSON turns the infinity into
    null). ``gm_down``, ``gm_down_db``, ``wcg_down``: the downward gain margin (the factor it can
    fall by, < 1, negative dB), None when there is none. ``pm`` (degrees), ``sm`` (least distance of
    the Nyquist plot to −1) and ``wcp`` (gain-crossover frequency, where the phase margin is read)
    from ``control.stability_margins``; frequencies in rad/s.
    """
    import warnings

    import control

    with warnings.catch_warnings():
        # 'best' falls back from the polynomial method to the frequency-response one (and says so)
        # when the polynomial roots would be inaccurate, as for the stiff paper plant
        warnings.simplefilter("ignore", UserWarning)
        _gm, pm, sm, _wpc, wgc, _wms = (float(v) for v in control.stability_margins(loop, method="best"))
    g = gain_margins(loop)
    up = g["gm_up"]
    if not g["stable"]:  # no margins of an unstable loop: NaN (null), never "∞"
        return {"gm": math.nan, "gm_infinite": False, "gm_db": math.nan, "wcg": math.nan, "gm_down": None,
                "gm_down_db": None, "wcg_down": None, "pm": pm, "sm": sm, "wcp": wgc}
    return {
        "gm": math.inf if up is None else up,
        "gm_infinite": up is None,
        "gm_db": math.inf if up is None else _db(up),
        "wcg": math.nan if up is None else g["wcg_up"],
        "gm_down": g["gm_down"],
        "gm_down_db": _db(g["gm_down"]),
        "wcg_down": g["wcg_down"],
        "pm": pm,
        "sm": sm,
        "wcp": wgc,
    }


def with_delay(L, delay_samples: int, Ts: float):
    """The discrete loop L(z) z^−d: ``implementation.delay_samples`` of computation delay (L itself for d = 0)."""
    if not delay_samples:
        return L
    import control

    d = int(delay_samples)
    if isinstance(L, control.TransferFunction):
        return L * control.tf([1.0], [1.0] + [0.0] * d, Ts)
    # a state-space loop: the delay line as d states in series (a shift register), no polynomial round trip
    A = np.eye(d, k=-1)
    B = np.zeros((d, 1))
    B[0, 0] = 1.0
    C = np.zeros((1, d))
    C[0, -1] = 1.0
    return L * control.ss(A, B, C, np.zeros((1, 1)), Ts)


#: Frequency points of :func:`delay_margin`'s search for the gain crossovers (log-spaced over 10 decades
#: below the Nyquist frequency of a discrete loop, 1e-6..1e6 rad/s for a continuous one).
DELAY_MARGIN_GRID = 4000


def delay_margin(L, Ts: float | None = None) -> dict:
    """The delay margin of a loop whose closed loop 1/(1 + L) is stable: the least extra delay that destabilises it.

    At each gain crossover ω_i (|L| = 1) a pure delay τ turns the phase by −ω_i τ, so the loop reaches −180°
    there at τ_i = PM_i/ω_i (PM_i = 180° + ∠L(ω_i), in radians taken in [0, 2π)); the delay margin is
    min_i τ_i [s], in samples τ/Ts for a discrete loop (z = exp(jωTs)). The crossovers are found as the sign
    changes of |L| − 1 on :data:`DELAY_MARGIN_GRID` log-spaced frequencies, each refined by Brent's method
    (python-control's ``stability_margins`` gives the same crossovers where it finds them, the tests check;
    on some stiff delayed loops it misses them). Without a gain crossover (|L| ≠ 1 everywhere) no delay
    destabilises the loop: infinite (``None`` in JSON, with ``delay_margin_infinite``).
    """
    from scipy.optimize import brentq

    discrete = L.isdtime(strict=True)
    dt = (Ts if Ts is not None else L.dt) if discrete else None
    if discrete:
        w_hi = math.pi / dt
        w = np.logspace(math.log10(w_hi) - 10.0, math.log10(w_hi), DELAY_MARGIN_GRID)
    else:
        w = np.logspace(-6.0, 6.0, DELAY_MARGIN_GRID)

    def resp(x):
        x = np.asarray(x, dtype=float)
        return np.asarray(evaluate(L, np.exp(1j * x * dt) if discrete else 1j * x)).reshape(np.shape(x))

    with np.errstate(all="ignore"):
        mag = np.abs(resp(w)) - 1.0
        taus, ws = [], []
        for k in np.flatnonzero(np.isfinite(mag[:-1]) & np.isfinite(mag[1:]) & (np.sign(mag[:-1]) != np.sign(mag[1:]))):
            wc = brentq(lambda x: abs(complex(resp(x))) - 1.0, w[k], w[k + 1], xtol=1e-14 * w[k + 1], rtol=1e-15)
            pm = math.pi + float(np.angle(complex(resp(wc))))
            taus.append(math.fmod(pm, 2 * math.pi) % (2 * math.pi) / wc)
            ws.append(wc)
    tau = min(taus) if taus else math.inf
    return {
        "delay_margin_s": tau,
        "delay_margin_samples": tau / dt if dt else math.nan,
        "delay_margin_infinite": tau == math.inf,
        "delay_margin_w": ws[int(np.argmin(taus))] if taus else math.nan,
    }


def gain_margin_text(m) -> str:
    """``GM +x dB (at w rad/s) / −y dB (at w) `` as a textbook states it: ``none`` where there is no crossover.

    ``m``: a :class:`~mpcsmc_cli.analysis.records.GainPhaseMargins` (its numbers None where not finite)."""
    if m.gm_infinite or m.gm is None:
        up = "none"
    else:
        up = f"{m.gm:.3g} ({_nan(m.gm_db):+.1f} dB) at {_nan(m.wcg):.3g} rad/s"
    down = "none" if m.gm_down is None else (
        f"{m.gm_down:.3g} ({_nan(m.gm_down_db):+.1f} dB) at {_nan(m.wcg_down):.3g} rad/s")
    return f"upward GM {up}, downward GM {down}"


def _nan(v) -> float:
    return math.nan if v is None else v


def pid_analysis(scenario: Scenario, model_rest: dict) -> dict:
    """PID loop C·P at rest: the discrete loop as simulated and its continuous equivalent.

    ``discrete``: C(z) (:func:`pid_discrete_tf`) times the plant in the simulation's own
    discretisation (``sys_run`` of :func:`model_at`), evaluated on the unit circle.
    ``continuous``: C(s) (:func:`pid_continuous_tf`) times the continuous plant.
    Each with margins and closed-loop poles of 1/(1 + L) (unity feedback on θ;
    in speed mode on ω, with the plant ω/u of the (ω, i) subsystem).
    """
    import control

    speed = scenario.reference.quantity == "speed"
    out = {}
    for name, C, P in (
        ("discrete", pid_discrete_tf(scenario), model_rest["sys_speed_run" if speed else "sys_run"]),
        ("continuous", pid_continuous_tf(scenario), model_rest["sys_speed" if speed else "sys"]),
    ):
        L = control.tf(C) * control.tf(P)
        L = control.minreal(L, verbose=False) if name == "continuous" else L
        if name == "discrete":  # the computation delay of [implementation] (none by default)
            L = with_delay(L, scenario.implementation.delay_samples, scenario.simulation.Ts)
        cl = control.feedback(L, 1)
        poles = sort_complex(cl.poles())
        stable = bool(np.all(np.abs(poles) < 1)) if name == "discrete" else bool(np.all(poles.real < 0))
        out[name] = {"loop": L, "margins": loop_margins(L), "closed_loop_poles": poles, "stable": stable}
    return out


def evaluate(sys, x):
    """``sys(x)`` of a SISO python-control system, a state-space one at every point in one batched solve.

    ``control.StateSpace.__call__`` (without slycot, as here) solves (x I − A) v = B for one
    point x at a time in a Python loop and returns C v + D; this does the same arithmetic
    for all points at once (``numpy.linalg.solve`` over the stack runs the same LAPACK
    routine on each matrix, and the products are formed the same way), so the values are
    python-control's bit for bit (the tests compare them) at a small part of the cost:
    the loops' frequency responses were most of ``analyze``'s computing. Transfer functions and
    systems with fewer than two states are handed to python-control itself.
    """
    import control

    if not isinstance(sys, control.StateSpace) or sys.nstates < 2 or not sys.issiso():
        return sys(x)
    points = np.atleast_1d(x).astype(complex, copy=False)
    A, B = np.asarray(sys.A), np.asarray(sys.B)
    v = np.linalg.solve(points[:, None, None] * np.eye(sys.nstates) - A,
                        np.broadcast_to(B, (len(points),) + B.shape))
    out = (np.asarray(sys.C) @ v + np.asarray(sys.D))[:, 0, 0]
    return out if np.ndim(x) >= 1 else out[0]


def frequency_response(sys, omega) -> tuple[np.ndarray, np.ndarray]:
    """``(omega, G)``: the sorted frequencies [rad/s] and the complex response of a SISO system there, as
    ``control.frequency_response`` gives them (discrete systems on z = exp(jωTs)), through :func:`evaluate`."""
    omega = np.sort(np.array(omega, dtype=float, ndmin=1))
    discrete = sys.isdtime(strict=True)
    return omega, np.asarray(evaluate(sys, np.exp(1j * omega * sys.dt) if discrete else 1j * omega)).ravel()


def bode_data(sys, omega) -> dict:
    """|G(jω)| in dB and the unwrapped phase in degrees (discrete systems on e^{jωTs})."""
    from mpcsmc_cli.analysis.records import BodeCurve

    omega, G = frequency_response(sys, omega)
    return BodeCurve(omega=omega, mag_db=20 * np.log10(np.abs(G)), phase_deg=np.degrees(np.unwrap(np.angle(G))))


def state_feedback_loop(Ad: np.ndarray, Bd: np.ndarray, K: np.ndarray, Ts: float):
    """The loop of u = −K x broken at the plant input: L(z) = K (zI − A_d)⁻¹ B_d (python-control ``StateSpace``).

    With every state measured the plant input is the one point where a
    state-feedback law meets a single signal, so it is where its gain, phase
    and disk margins are read (as the PID's C(z)P(z), a SISO loop too).
    """
    import control

    K = np.asarray(K, dtype=float).reshape(1, -1)
    return control.ss(np.asarray(Ad, dtype=float), np.asarray(Bd, dtype=float).reshape(-1, 1), K,
                      np.zeros((1, 1)), Ts)


def loop_properties(L, omega) -> dict:
    """Sensitivity S = 1/(1 + L), complementary sensitivity T = L/(1 + L), margins and disk margins of a SISO loop.

    Parameters
    ----------
    L : control.StateSpace or control.TransferFunction
        The loop transfer (discrete: evaluated on z = exp(jωTs)).
    omega : array_like
        Frequencies [rad/s] (up to the Nyquist frequency for a discrete loop).

    Returns
    -------
    LoopProperties
        ``stable`` (closed loop 1/(1 + L)), ``closed_loop_poles``; ``margins``
        (:func:`loop_margins`); ``disk_margin`` α, ``disk_gain_margin_db``,
        ``disk_phase_margin_deg`` (balanced, skew σ = 0:
        α = 1/max_ω |S − T|/2, from ``control.disk_margins``) and
        ``peak_S`` = max |S|, ``peak_T``, with their frequencies. Margins of
        an unstable closed loop mean nothing and are None (so are its peaks). ``omega``,
        ``S_db``, ``T_db``, ``L_db``, ``L_phase_deg`` for the figures.
    """
    import control

    from mpcsmc_cli.analysis.records import LoopMargins, LoopProperties, pairs

    omega = np.asarray(omega, dtype=float)
    S = control.feedback(1, L)
    T = control.feedback(L, 1)
    poles = sort_complex(S.poles())
    stable = bool(np.all(np.abs(poles) < 1)) if L.isdtime(strict=True) else bool(np.all(poles.real < 0))
    s_mag = np.abs(frequency_response(S, omega)[1])
    t_mag = np.abs(frequency_response(T, omega)[1])
    l_resp = frequency_response(L, omega)[1]
    traces = dict(stable=stable, closed_loop_poles=pairs(poles), omega=omega, S_db=20 * np.log10(s_mag),
                  T_db=20 * np.log10(t_mag), L_db=20 * np.log10(np.abs(l_resp)),
                  L_phase_deg=np.degrees(np.unwrap(np.angle(l_resp))))
    if not stable:
        # the frequency response of an unstable closed loop is no steady-state gain: no ‖S‖∞, no margins
        return LoopProperties(**traces)
    dm, dgm, dpm = control.disk_margins(L, omega, skew=0.0)
    return LoopProperties(
        **traces,
        peak_S=float(np.max(s_mag)), w_peak_S=float(omega[int(np.argmax(s_mag))]),
        peak_T=float(np.max(t_mag)), w_peak_T=float(omega[int(np.argmax(t_mag))]),
        margins=LoopMargins(**loop_margins(L), **delay_margin(L)),
        disk_margin=float(dm), disk_gain_margin_db=float(dgm), disk_phase_margin_deg=float(dpm))


__all__ = [
    "bode_data",
    "evaluate",
    "frequency_response",
    "delay_margin",
    "with_delay",
    "loop_properties",
    "state_feedback_loop",
    "closed_loop_eigenvalues",
    "gain_margin_text",
    "gain_margins",
    "loop_margins",
    "model_at",
    "mpc_gain",
    "operating_point",
    "pid_analysis",
    "pid_continuous_tf",
    "pid_discrete_tf",
    "sliding_dynamics",
    "smc_linear_gain",
    "sort_complex",
    "surface_row",
]
