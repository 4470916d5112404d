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

:func:`authority` turns both into the one actuator-authority verdict
(:class:`AuthorityVerdict`) that ``compare``'s paper table, ``analyze`` and
the report state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

from mpcsmc_cli.disturbance import deterministic_part, peak_deterministic
from mpcsmc_cli.plant import required_current, required_current_rate, required_voltage, steady_speed
from mpcsmc_cli.reference import sample_reference
from mpcsmc_cli.scenario import Scenario

if TYPE_CHECKING:
    from mpcsmc_cli.analysis.records import Feasibility, Transient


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
    d_dot = dist.amplitude * dist.frequency * np.cos(dist.frequency * ref.t)  # the load terms are constant
    # between samples (a step's jump is not a derivative a current can follow: the flat input ignores it)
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


def feasibility(scenario: Scenario) -> "Feasibility":
    """Peak voltage and current the reference needs, against u_max, and a verdict.

    Returns
    -------
    Feasibility
        ``peak_voltage`` [V], ``peak_current`` [A], ``peak_speed`` [rad/s]
        (maxima over [0, T) on a grid ``PEAK_REFINE`` times finer than Ts;
        ``peak_voltage_sampled`` is the maximum over the samples t_k alone),
        ``u_max``, ``ratio`` (peak_voltage / u_max), ``feasible``
        (peak_voltage ≤ u_max), ``fraction_over`` (fraction of the samples
        t_k, k = 0..N−1, where |u(t_k)| > u_max), ``t_peak_voltage`` and the
        traces ``t``, ``u_required``, ``i_required`` on the samples t_k
        (for the report); ``transient``: the start-up and the
        reference's jumps, which the flatness verdict leaves out
        (:func:`transient_authority`).
    """
    from mpcsmc_cli.analysis.records import Feasibility

    f = flatness_inputs(scenario)
    fine = flatness_inputs(scenario, refine=PEAK_REFINE)
    u_max = scenario.actuator.u_max
    au = np.abs(f["u_required"])
    au_fine = np.abs(fine["u_required"])
    k = int(np.argmax(au_fine))
    peak_v = float(au_fine[k])
    return Feasibility(
        peak_voltage=peak_v,
        peak_voltage_sampled=float(au.max()),
        peak_current=float(np.max(np.abs(fine["i_required"]))),
        peak_speed=float(np.max(np.abs(fine["speed"]))),
        u_max=u_max,
        ratio=peak_v / u_max,
        feasible=bool(peak_v <= u_max),
        fraction_over=float(np.mean(au > u_max)),
        t_peak_voltage=float(fine["t"][k]),
        t=f["t"],
        u_required=f["u_required"],
        i_required=f["i_required"],
        transient=transient_authority(scenario),
    )


TRANSIENT_SHARE_MAX = 0.05
"""A start-up or step transient whose least duration exceeds this share of the run T is an
authority limit the smooth-part verdict does not see."""


def _least_move_time(d_theta: float, d_omega: float, a_max: float, w_max: float) -> float:
    """A lower bound [s] on the time to close a position gap ``d_theta`` and a speed gap ``d_omega``.

    With |θ̈| ≤ a_max and |ω| ≤ w_max: the speed gap needs |Δω|/a_max; a
    rest-to-rest move of |Δθ| needs 2 sqrt(|Δθ|/a_max) (triangle) or
    |Δθ|/w_max + w_max/a_max (trapezoid) — whichever is longer bounds both.
    """
    if a_max <= 0 or w_max <= 0:
        return float("inf")
    dth, dw = abs(d_theta), abs(d_omega)
    t_speed = dw / a_max
    if dth <= w_max ** 2 / a_max:
        t_pos = 2.0 * np.sqrt(dth / a_max)
    else:
        t_pos = dth / w_max + w_max / a_max
    return float(max(t_speed, t_pos))


def transient_authority(scenario: Scenario) -> dict:
    """The start-up transient and the reference's jumps against the motor's authority.

    The flatness verdict assumes the state is on the reference from t = 0; it
    is not when x(0) ≠ [r(0), ṙ(0), ·] (the paper's sines start with
    ṙ(0) = 11 rad/s from rest) or where the reference jumps (a step, a ramp's
    corner; in speed mode, where r is ω, a speed step). For each such event this gives a lower bound on the time the
    motor needs to close the gap: acceleration at most
    a_max = (K u_max / R + |a_d|)/J (stall torque plus the disturbance's
    amplitude helping, friction and back-EMF ignored) and speed at most the
    steady speed at u_max with that disturbance (:func:`mpcsmc_cli.plant.steady_speed`);
    the electrical lag L/R is ignored too, so the true transient is longer.

    Returns
    -------
    Transient
        ``events`` (``t`` [s], ``d_theta`` [rad], ``d_omega`` [rad/s],
        ``least_time`` [s], ``what``), ``least_time_total`` [s], ``share``
        (of T), ``a_max`` [rad/s²], ``w_max`` [rad/s], ``limited``
        (share > :data:`TRANSIENT_SHARE_MAX`), ``note``.
    """
    from mpcsmc_cli.analysis.records import Transient, TransientEvent

    p, u_max = scenario.plant, scenario.actuator.u_max
    Ts, N = scenario.simulation.Ts, scenario.n_steps
    ref = sample_reference(scenario.reference, Ts, N, base_dir=scenario.base_dir, source=scenario.source)
    a_d = peak_deterministic(scenario.disturbance)
    a_max = (p.K * u_max / p.R + a_d) / p.J
    w_max = abs(steady_speed(u_max, p, a_d))
    x0 = scenario.simulation.x0
    speed = scenario.reference.quantity == "speed"
    gaps = []  # (t, d_theta, d_omega, what)
    if speed:
        d_th0, d_w0 = 0.0, float(ref.r[0] - x0[1])
    else:
        d_th0, d_w0 = float(ref.r[0] - x0[0]), float(ref.rd[0] - x0[1])
    if abs(d_th0) > 0 or abs(d_w0) > 0:
        gaps.append((0.0, d_th0, d_w0, "start: x(0) is not on the reference"))
    if N > 1:
        # a jump: a change per sample far larger than the derivative the reference itself reports
        pos, vel, acc = (None, ref.r, ref.rd) if speed else (ref.r, ref.rd, ref.rdd)
        jump_r = np.zeros(N - 1, dtype=bool)
        dr = np.zeros(N - 1)
        if pos is not None:
            dr = np.diff(pos)
            slope = Ts * np.maximum(np.abs(vel[:-1]), np.abs(vel[1:]))
            jump_r = np.abs(dr) > 10.0 * slope + 1e-9 * (1.0 + np.abs(pos[1:]))
        drd = np.diff(vel)
        curv = Ts * np.maximum(np.abs(acc[:-1]), np.abs(acc[1:]))
        jump_w = np.abs(drd) > 10.0 * curv + 1e-9 * (1.0 + np.abs(vel[1:]))
        for k in np.flatnonzero(jump_r | jump_w)[:100]:
            gaps.append((float(ref.t[k + 1]), float(dr[k]) if jump_r[k] else 0.0,
                         float(drd[k]) if jump_w[k] else 0.0, "the reference jumps"))
    least = [_least_move_time(d_th, d_w, a_max, w_max) for _, d_th, d_w, _ in gaps]
    total = float(sum(least))
    T = N * Ts
    share = total / T if T > 0 else 0.0
    return Transient(
        events=tuple(TransientEvent(t=t, d_theta=d_th, d_omega=d_w, what=what, least_time=lt)
                     for (t, d_th, d_w, what), lt in zip(gaps, least)),
        least_time_total=total,
        share=share,
        a_max=a_max,
        w_max=w_max,
        limited=bool(share > TRANSIENT_SHARE_MAX),
        note=("lower bound: acceleration ≤ (K u_max/R + |a_d|)/J, speed ≤ the steady speed at u_max; "
              "friction, back-EMF and the electrical lag L/R ignored, so the true transient is longer"),
    )


SUFFICIENT = "sufficient"
LIMITED = "limited (start-up and steps)"
INSUFFICIENT = "insufficient"


@dataclass(frozen=True)
class AuthorityVerdict:
    """Can the actuator do what the reference asks? The one verdict of a scenario.

    Attributes
    ----------
    verdict : str
        :data:`INSUFFICIENT` when following r exactly, from a state on it, needs
        more than u_max somewhere (flatness: ``peak_voltage > u_max``; no
        controller can track r); :data:`LIMITED` when that smooth part fits but
        the start-up transient and the reference's steps need more than
        :data:`TRANSIENT_SHARE_MAX` of the run (:func:`transient_authority`);
        :data:`SUFFICIENT` otherwise.
    peak_voltage : float
        Peak |u| the reference needs [V] (:func:`feasibility`'s ``peak_voltage``).
    u_max : float
        The voltage limit [V] (NaN when a saved analysis does not say).
    transient_share : float or None
        Least share of the run the start-up and step transients take (None: not known).
    """

    verdict: str
    peak_voltage: float
    u_max: float
    transient_share: float | None

    @property
    def sufficient(self) -> bool:
        """The reference can be tracked within u_max, transients included."""
        return self.verdict == SUFFICIENT

    @property
    def insufficient(self) -> bool:
        """No controller can track the reference within u_max."""
        return self.verdict == INSUFFICIENT


def verdict_from_feasibility(feas: "Feasibility | None") -> AuthorityVerdict | None:
    """The verdict from a :func:`feasibility` result, computed now or loaded from a saved ``analysis.json``.

    None when there is no result or it has no finite peak voltage (an analysis without the
    flatness part). A saved result without ``feasible`` is judged by
    ``peak_voltage <= u_max``; one without ``transient`` has no transient share.
    """
    if feas is None or feas.peak_voltage is None:
        return None
    peak = feas.peak_voltage
    u_max = math.nan if feas.u_max is None else feas.u_max
    feasible = feas.feasible
    if feasible is None:
        feasible = peak <= u_max  # False when u_max is unknown (NaN)
    tr = feas.transient
    share = None if tr is None else tr.share
    if not feasible:
        verdict = INSUFFICIENT
    elif tr is not None and tr.limited:
        verdict = LIMITED
    else:
        verdict = SUFFICIENT
    return AuthorityVerdict(verdict=verdict, peak_voltage=float(peak), u_max=u_max, transient_share=share)


def authority(scenario: Scenario) -> AuthorityVerdict:
    """The actuator-authority verdict of ``scenario`` (:func:`feasibility` judged by :func:`verdict_from_feasibility`).

    A required voltage that is not finite (a reference whose derivatives
    overflow) is :data:`INSUFFICIENT`: no voltage within u_max gives it.
    """
    v = verdict_from_feasibility(feasibility(scenario))
    if v is None:
        return AuthorityVerdict(INSUFFICIENT, math.inf, scenario.actuator.u_max, None)
    return v


SATURATION_SHARE_MAX = 0.5
"""A powered controller at ±u_max for more than this share of the run makes "sufficient" read "limited"."""

INDICATED_RATIO = 0.5
"""Without the flatness figure: the best powered ISE above this share of the unpowered motor's indicates
that no controller tracks (the controllers do about as well as doing nothing)."""

SATURATED_RUNS = "limited (the runs saturate)"
UNKNOWN = "unknown"
_KINDS = {SUFFICIENT: SUFFICIENT, LIMITED: "limited", INSUFFICIENT: INSUFFICIENT}


@dataclass(frozen=True)
class RunsAuthority:
    """The actuator-authority verdict of saved results: :class:`AuthorityVerdict`, qualified by the runs.

    The report states it and judges nothing itself.

    Attributes
    ----------
    verdict : str
        :data:`SUFFICIENT`, :data:`LIMITED` (start-up and steps), :data:`INSUFFICIENT` (the analysis'
        verdict, or the saved comparison's when only that is known), ``"sufficient (indicated)"`` /
        ``"insufficient (indicated)"`` (only the unpowered run is there to go by),
        :data:`SATURATED_RUNS` (a sufficient verdict whose runs spend more than
        :data:`SATURATION_SHARE_MAX` at ±u_max) or :data:`UNKNOWN`.
    kind : str
        ``"sufficient"``, ``"limited"``, ``"insufficient"`` or ``"unknown"``: the verdict without its qualifier.
    saturated : tuple of str
        The powered controllers at ±u_max for more than :data:`SATURATION_SHARE_MAX` of the run.
    """

    verdict: str
    kind: str
    saturated: tuple[str, ...] = ()

    @property
    def by_transients(self) -> bool:
        """Limited by the start-up transient and the reference's steps (not by the runs' saturation)."""
        return self.verdict == LIMITED


def judge_runs(one: AuthorityVerdict | None, stated_sufficient: bool | None = None,
               open_loop_ratio: float | None = None,
               saturation: Mapping[str, float] | None = None) -> RunsAuthority:
    """The verdict of saved results, from the best evidence they hold.

    Parameters
    ----------
    one : AuthorityVerdict or None
        The analysis' verdict (:func:`verdict_from_feasibility` of the saved ``feasibility``).
    stated_sufficient : bool, optional
        The saved comparison's ``authority["sufficient"]`` (the same verdict, when no analysis was saved).
    open_loop_ratio : float, optional
        The best powered controller's mean ISE over the unpowered motor's; judged only when neither
        verdict above is known (above :data:`INDICATED_RATIO`: insufficient, indicated).
    saturation : mapping, optional
        Each powered controller's share of the run at ±u_max (mean time in saturation / T).
    """
    if one is not None:
        verdict, kind = one.verdict, _KINDS[one.verdict]
    elif stated_sufficient is not None:
        verdict = kind = SUFFICIENT if stated_sufficient else INSUFFICIENT
    elif open_loop_ratio is not None:
        kind = INSUFFICIENT if open_loop_ratio > INDICATED_RATIO else SUFFICIENT
        verdict = f"{kind} (indicated)"
    else:
        verdict = kind = UNKNOWN
    saturated = tuple(c for c, share in (saturation or {}).items() if share > SATURATION_SHARE_MAX)
    if kind == SUFFICIENT and saturated:
        # the runs show what the criterion does not: the loop lives at the limit (start-up, steps, a
        # controller's gains), so the smooth-part verdict alone would mislead
        verdict, kind = SATURATED_RUNS, "limited"
    return RunsAuthority(verdict=verdict, kind=kind, saturated=saturated)


def authority_summary(scenario: Scenario, verdict=None) -> dict[str, Any]:
    """How much the actuator can do against what the reference asks (paper-notes item 8).

    ``sufficient`` is the one actuator-authority verdict
    (:func:`mpcsmc_cli.analysis.feasibility.authority`: flatness, with the
    start-up transient and the reference's steps; pass ``verdict`` when it is
    already computed). The other keys describe the motor: ``stall_torque`` =
    K u_max / R; ``max_speed`` = the steady speed at u_max without
    disturbance (:func:`mpcsmc_cli.plant.steady_speed`);
    ``reference_peak_speed`` = max |ω| the reference asks over the samples
    (|ṙ|; |r| itself in speed mode).
    """
    p, u_max = scenario.plant, scenario.actuator.u_max
    ref = sample_reference(scenario.reference, scenario.simulation.Ts, scenario.n_steps,
                           base_dir=scenario.base_dir, source=scenario.source)
    stall = p.K * u_max / p.R
    load = p.friction_coulomb + peak_deterministic(scenario.disturbance)
    w_max = steady_speed(u_max, p, 0.0)
    speed = ref.r if scenario.reference.quantity == "speed" else ref.rd
    w_ref = float(np.max(np.abs(speed))) if len(speed) else 0.0
    return {
        "stall_torque": stall,
        "friction_plus_disturbance": load,
        "max_speed": w_max,
        "reference_peak_speed": w_ref,
        "sufficient": (verdict if verdict is not None else authority(scenario)).sufficient,
    }
