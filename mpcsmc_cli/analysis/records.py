"""The typed sections of an analysis (:class:`Analysis`, ``analyze --json``, ``analysis.json``).

Each section is a :class:`~mpcsmc_cli.record.Record` built by the code that
computes it (:mod:`mpcsmc_cli.analysis`, :mod:`.feasibility`, :mod:`.linear`)
and read by attribute; its JSON (:meth:`Analysis.to_json`) is the file's shape,
field for field in the order declared here.

Numbers that are not finite (an unstable loop's margins, the integrator's DC
gain, an overflowing model) are held as ``None``, as the JSON writes them
(null): a computed analysis and the same analysis read back from its file are
equal. Arrays become tuples, complex values ``(re, im)`` pairs.

A field a saved file of an older version may lack has a default (mostly
``None``); a field every analysis has is required, so a malformed file is an
error naming the key (:func:`read_analysis_file`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Iterator

import numpy as np
from pydantic import BeforeValidator, Field, ValidationError

from mpcsmc_cli.record import Record
from mpcsmc_cli.results import (CHECK_STATUSES, JSON_NUMBER, Check, bad_json, json_numbers, json_safe,
                                read_json_file)


def _finite_or_none(v: Any) -> Any:
    """A number as the JSON holds it: numpy scalars to Python ones, NaN/inf to None."""
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


#: A number, None where it is not finite (null in JSON).
Num = Annotated[float | None, BeforeValidator(_finite_or_none)]
#: A number that keeps its JSON type (an int stays an int): the metrics of a run.
AnyNum = Annotated[int | float | None, BeforeValidator(_finite_or_none)]
#: A list of numbers (an array, a trace), None where not finite.
Series = Annotated[tuple[float | None, ...], BeforeValidator(json_safe)]
#: A matrix as rows of numbers.
Matrix = Annotated[tuple[tuple[float | None, ...], ...], BeforeValidator(json_safe)]
#: Complex values as (re, im) pairs.
Pairs = Annotated[tuple[tuple[float | None, float | None], ...], BeforeValidator(json_safe)]
#: A JSON value kept as it is (arrays to lists, NaN to None): the parts not typed further.
Json = Annotated[Any, BeforeValidator(json_safe)]


def pairs(z) -> tuple[tuple[float, float], ...]:
    """Complex values as ``((re, im), ...)``."""
    return tuple((float(np.real(v)), float(np.imag(v))) for v in np.asarray(z, dtype=complex).ravel())


# --- model -------------------------------------------------------------------------------------------------


class ModelPoint(Record):
    """The plant linearised at one operating point."""

    operating_point: Series = Field(description="x = [θ, ω, i] of the linearisation")
    A: Matrix = Field(description="continuous state matrix (with the friction tangent)")
    B: Matrix = Field(description="continuous input matrix")
    C: Matrix = Field(description="output matrix (θ)")
    Ad_euler: Matrix = Field(description="forward-Euler A_d = I + Ts A (the paper's)")
    Ad_zoh: Matrix = Field(description="zero-order-hold A_d (control.c2d)")
    Bd_zoh: Matrix = Field(description="zero-order-hold B_d")
    poles: Pairs = Field(description="poles of the continuous model")
    poles_euler: Pairs = Field(description="poles of the forward-Euler model (z)")
    poles_zoh: Pairs = Field(description="poles of the ZOH model (z)")
    dc_gain_theta: Num = Field(description="θ/u at s = 0: infinite (null), θ integrates ω")
    dc_gain_speed: Num = Field(description="ω/u at s = 0 [rad/s/V] (control.dcgain)")
    dc_gain_speed_analytic: Num = Field(description="K/(R (b + f_nl'(ω0)) + K²) [rad/s/V]")


class ModelSection(Record):
    """``model``: the plant at rest and at the reference's peak speed."""

    Ts: float = Field(description="sample time [s]")
    rest: ModelPoint = Field(description="linearised at rest")
    peak: ModelPoint = Field(description="linearised at the reference's peak speed")
    note: str = Field(description="what the matrices are")


# --- sliding surface ---------------------------------------------------------------------------------------


class QuasiBand(Record):
    """One gain's step of s per sample."""

    k: float = Field(description="the switching gain")
    band: Num = Field(description="k |∂ṡ/∂u| Ts: how far one sample moves s")
    band_over_eta: Num = Field(description="band / η: the loop gain per sample inside the layer")


class QuasiSliding(Record):
    """The discrete quasi-sliding band."""

    note: str = Field(description="what the band means")
    eta: float = Field(description="boundary layer η")
    Ts: float = Field(description="sample time [s]")
    ds_du: Num = Field(description="∂ṡ/∂u")
    k0: QuasiBand = Field(description="at k = k0")
    k_max: QuasiBand = Field(description="at k = k_max")


class SlidingSurface(Record):
    """``sliding_surface``: the dynamics s = 0 imposes (:func:`mpcsmc_cli.analysis.linear.sliding_dynamics`)."""

    surface: str = Field(description="the surface's kind (smc.surface; '(speed)' in speed mode)")
    eigenvalues: Pairs = Field(description="roots of the sliding dynamics' polynomial")
    stable: bool = Field(description="every eigenvalue in the left half plane")
    dynamics: str = Field(description="the sliding dynamics as an equation")
    polynomial: Series = Field(description="its characteristic polynomial, highest power first")
    eigenvalues_equivalent_control: Pairs = Field(description="cross-check: the plant under the equivalent control")
    ds_du: Num = Field(description="∂ṡ/∂u")
    surface_row_rest: Series = Field(description="s = c x + reference terms: c at rest")
    quasi_sliding: QuasiSliding | None = Field(None, description="the discrete quasi-sliding band")


# --- feasibility (actuator authority) ----------------------------------------------------------------------


class TransientEvent(Record):
    """A start-up gap or a jump of the reference."""

    t: Num = Field(None, description="when [s]")
    d_theta: Num = Field(None, description="position gap [rad]")
    d_omega: Num = Field(None, description="speed gap [rad/s]")
    what: str = Field("", description="start or jump")
    least_time: Num = Field(None, description="lower bound on the time to close it [s] (null: never)")


class Transient(Record):
    """The start-up transient and the reference's jumps (:func:`~mpcsmc_cli.analysis.feasibility.transient_authority`)."""

    events: tuple[TransientEvent, ...] = Field((), description="the gaps, in time order (at most 101)")
    least_time_total: Num = Field(None, description="their least times together [s] (null: infinite)")
    share: Num = Field(None, description="least_time_total / T")
    a_max: Num = Field(None, description="acceleration bound [rad/s²]")
    w_max: Num = Field(None, description="speed bound [rad/s]")
    limited: bool = Field(False, description="share > TRANSIENT_SHARE_MAX")
    note: str = Field("", description="what the bound leaves out")


class Feasibility(Record):
    """``feasibility``: what the reference needs by flatness (:func:`~mpcsmc_cli.analysis.feasibility.feasibility`).

    Every field has a default: the report judges an older saved analysis by what it has."""

    peak_voltage: Num = Field(None, description="peak |u| the reference needs [V] (fine grid)")
    peak_voltage_sampled: Num = Field(None, description="peak |u| on the samples t_k [V]")
    peak_current: Num = Field(None, description="peak |i| it needs [A]")
    peak_speed: Num = Field(None, description="peak |ω| it asks [rad/s]")
    u_max: Num = Field(None, description="the voltage limit [V]")
    ratio: Num = Field(None, description="peak_voltage / u_max")
    feasible: bool | None = Field(None, description="peak_voltage ≤ u_max")
    fraction_over: Num = Field(None, description="share of the samples with |u(t_k)| > u_max")
    t_peak_voltage: Num = Field(None, description="when the peak voltage is needed [s]")
    t: Series = Field((), description="the samples t_k [s]")
    u_required: Series = Field((), description="u(t_k) [V]")
    i_required: Series = Field((), description="i(t_k) [A]")
    transient: Transient | None = Field(None, description="start-up and jumps (left out of the verdict above)")


# --- margins -----------------------------------------------------------------------------------------------


class GainPhaseMargins(Record):
    """Gain and phase margins of a SISO loop (:func:`mpcsmc_cli.analysis.linear.loop_margins`)."""

    gm: Num = Field(None, description="upward gain margin (factor; null: infinite or unstable)")
    gm_infinite: bool = Field(False, description="no upward phase crossover")
    gm_db: Num = Field(None, description="upward gain margin [dB]")
    wcg: Num = Field(None, description="its phase-crossover frequency [rad/s]")
    gm_down: Num = Field(None, description="downward gain margin (factor < 1; null: none)")
    gm_down_db: Num = Field(None, description="downward gain margin [dB]")
    wcg_down: Num = Field(None, description="its frequency [rad/s]")
    pm: Num = Field(None, description="phase margin [deg]")
    sm: Num = Field(None, description="stability margin: least distance of the Nyquist plot to −1")
    wcp: Num = Field(None, description="gain-crossover frequency [rad/s]")


#: The delay margin's fields (:func:`mpcsmc_cli.analysis.linear.delay_margin`; LoopMargins, PidMargins).
DelayS = Annotated[Num, Field(description="least extra delay that destabilises [s] (null: infinite)")]
DelaySamples = Annotated[Num, Field(description="the same in samples")]
DelayInfinite = Annotated[bool | None, Field(description="no gain crossover (null: not computed)")]
DelayW = Annotated[Num, Field(description="the crossover where it is read [rad/s]")]


class LoopMargins(GainPhaseMargins):
    """Margins of a loop with its delay margin (:func:`mpcsmc_cli.analysis.linear.delay_margin`)."""

    delay_margin_s: DelayS = None
    delay_margin_samples: DelaySamples = None
    delay_margin_infinite: DelayInfinite = None
    delay_margin_w: DelayW = None


class PidMargins(GainPhaseMargins):
    """``margins.pid``: the discrete loop C(z)P(z) as simulated."""

    closed_loop_stable: bool = Field(description="1/(1 + L) stable")
    delay_margin_s: DelayS = None
    delay_margin_samples: DelaySamples = None
    delay_margin_infinite: DelayInfinite = None
    delay_margin_w: DelayW = None
    delay_samples: int = Field(0, description="the computation delay in the loop [samples]")
    loop: str = Field("", description="which loop")


class PidContinuousMargins(GainPhaseMargins):
    """``margins.pid_continuous``: the continuous equivalent C(s)P(s)."""

    closed_loop_stable: bool = Field(description="1/(1 + L) stable")
    loop: str = Field("", description="which loop")


class MarginsSection(Record):
    """``margins``: the PID loop's."""

    pid: PidMargins = Field(description="discrete, as simulated")
    pid_continuous: PidContinuousMargins = Field(description="continuous equivalent")


# --- MPC and the linear laws -------------------------------------------------------------------------------


#: The fields of a state feedback u = −K x closed on the plant at rest (MpcPoint, LinearLaw).
Gain = Annotated[Series, Field(description="u = −K x (+ feedforward for the MPC)")]
Eigenvalues = Annotated[Pairs, Field(description="eigenvalues of A_d − B_d K (z)")]
Radius = Annotated[Num, Field(description="their largest modulus (null: not finite)")]
Stable = Annotated[bool, Field(description="spectral radius < 1")]


class MpcPoint(Record):
    """The unconstrained MPC at one linearisation point."""

    K: Gain
    closed_loop_eigenvalues: Eigenvalues
    spectral_radius: Radius
    stable: Stable
    operating_point: Series = Field(description="x of the linearisation")
    feedforward_gain: Matrix = Field(description="K_ff: the gain of each target x_ref,k+i (Np × 3)")
    hessian_pd: bool = Field(description="H positive definite")
    hessian_condition: Num = Field(description="condition number of H (null: H not finite)")
    hessian_eigenvalue_range: Series = Field(description="[least, largest] eigenvalue of H")


class LinearLaw(Record):
    """A linear part (hybrid or SMC inside the boundary layer) at one gain k."""

    k: float = Field(description="the switching gain")
    K: Gain
    closed_loop_eigenvalues: Eigenvalues
    spectral_radius: Radius
    stable: Stable


AtK0 = Annotated[LinearLaw, Field(description="at k = k0")]
AtKmax = Annotated[LinearLaw, Field(description="at k = k_max")]


class HybridLinear(Record):
    """The hybrid's linear part u = α(−K_mpc x) + (1 − α) u_SMC."""

    alpha: float = Field(description="the blend α")
    note: str = Field(description="what is linear")
    k0: AtK0
    k_max: AtKmax


class SmcLinear(Record):
    """The SMC's linear part inside the boundary layer."""

    note: str = Field(description="what is linear")
    k0: AtK0
    k_max: AtKmax


class MpcSection(Record):
    """``mpc``: the MPC as a linear state feedback, the hybrid's and the SMC's linear parts."""

    note: str = Field(description="what the gains are")
    rest: MpcPoint = Field(description="at rest")
    peak: MpcPoint = Field(description="at the reference's peak speed")
    constraints: str = Field(description="the QP's constraints")
    discretization: str = Field("forward-Euler", description="the plant discretisation the loops are closed on")
    hybrid_linear: HybridLinear | None = Field(None, description="the hybrid's linear part")
    smc_linear: SmcLinear | None = Field(None, description="the SMC's linear part")


# --- frequency responses -----------------------------------------------------------------------------------


class BodeCurve(Record):
    """A frequency response (:func:`mpcsmc_cli.analysis.linear.bode_data`)."""

    omega: Series = Field(description="frequencies [rad/s]")
    mag_db: Series = Field(description="|G| [dB]")
    phase_deg: Series = Field(description="unwrapped phase [deg]")


class BodeSection(Record):
    """``bode``: the plant and the PID loop."""

    plant: BodeCurve = Field(description="continuous θ/u (ω/u in speed mode) at rest")
    pid_loop: BodeCurve = Field(description="the discrete loop C(z)P(z) at rest")
    note: str = Field("", description="what the curves are")


class LoopProperties(Record):
    """One linear law as a loop at the plant input (:func:`mpcsmc_cli.analysis.linear.loop_properties`)."""

    stable: bool = Field(description="closed loop 1/(1 + L) stable")
    closed_loop_poles: Pairs = Field(description="its poles")
    omega: Series = Field(description="frequencies [rad/s]")
    S_db: Series = Field(description="|S| = |1/(1 + L)| [dB]")
    T_db: Series = Field(description="|T| = |L/(1 + L)| [dB]")
    L_db: Series = Field(description="|L| [dB]")
    L_phase_deg: Series = Field(description="unwrapped phase of L [deg]")
    peak_S: Num = Field(None, description="max |S| (null: unstable)")
    w_peak_S: Num = Field(None, description="where [rad/s]")
    peak_T: Num = Field(None, description="max |T| (null: unstable)")
    w_peak_T: Num = Field(None, description="where [rad/s]")
    margins: LoopMargins | None = Field(None, description="gain, phase and delay margins (null: unstable)")
    disk_margin: Num = Field(None, description="balanced disk margin α (null: unstable)")
    disk_gain_margin_db: Num = Field(None, description="its gain margin [dB]")
    disk_phase_margin_deg: Num = Field(None, description="its phase margin [deg]")


#: The linear laws of ``loops``, in the order of the JSON object.
LOOP_NAMES = ("pid", "mpc", "hybrid_k0", "smc_k0", "hybrid_k_max", "smc_k_max")


class LoopsSection(Record):
    """``loops``: every linear law broken at the plant input."""

    note: str = Field("", description="what the loops are")
    pid: LoopProperties | None = Field(None, description="C(z)P(z)")
    mpc: LoopProperties | None = Field(None, description="the unconstrained MPC")
    hybrid_k0: LoopProperties | None = Field(None, description="the hybrid's linear part at k0")
    smc_k0: LoopProperties | None = Field(None, description="the SMC's linear part at k0")
    hybrid_k_max: LoopProperties | None = Field(None, description="the hybrid's linear part at k_max")
    smc_k_max: LoopProperties | None = Field(None, description="the SMC's linear part at k_max")

    def laws(self) -> Iterator[tuple[str, LoopProperties]]:
        """(name, loop) of each law present, in :data:`LOOP_NAMES` order."""
        for name in LOOP_NAMES:
            lp = getattr(self, name)
            if lp is not None:
                yield name, lp


class PolesSection(Record):
    """``poles``: every eigenvalue set above in one place (an older file may lack the linear parts')."""

    plant_rest: Pairs | None = Field(None, description="continuous plant at rest")
    plant_peak: Pairs | None = Field(None, description="continuous plant at peak speed")
    plant_rest_euler: Pairs | None = Field(None, description="forward-Euler plant at rest (z)")
    plant_rest_zoh: Pairs | None = Field(None, description="ZOH plant at rest (z)")
    mpc_closed_loop: Pairs | None = Field(None, description="MPC closed loop at rest (z)")
    mpc_closed_loop_peak: Pairs | None = Field(None, description="MPC closed loop at peak speed (z)")
    hybrid_linear_k0: Pairs | None = Field(None, description="hybrid linear part, k0 (z)")
    hybrid_linear_k_max: Pairs | None = Field(None, description="hybrid linear part, k_max (z)")
    smc_linear_k0: Pairs | None = Field(None, description="SMC linear part, k0 (z)")
    smc_linear_k_max: Pairs | None = Field(None, description="SMC linear part, k_max (z)")
    pid_closed_loop: Pairs | None = Field(None, description="PID closed loop (z)")
    sliding_surface: Pairs | None = Field(None, description="sliding dynamics (s)")

    def sets(self) -> dict[str, Pairs]:
        """The eigenvalue sets present, by name, in field order."""
        return {name: v for name in type(self).model_fields if (v := getattr(self, name)) is not None}


# --- simulations -------------------------------------------------------------------------------------------


class ShortSim(Record):
    """``short_sim``: the short hybrid simulation behind the simulation checks."""

    controller: str = Field(description="the controller simulated")
    T: float = Field(description="its duration [s]")
    status: str = Field(description="ok or how it ended")
    metrics: Json = Field(description="its metrics (SimResult.metrics: numbers, and the step response's object)")
    mpc_solve_us: dict[str, AnyNum] | None = Field(None, description="MPC solve times [µs] (wall clock)")


class SpecsSection(Record):
    """``specs``: the ``[specs]`` on a nominal run of every closed-loop controller."""

    limits: Json = Field(description="the active specs (mpcsmc_cli.specs.active_specs)")
    runs: Json = Field(description="controller -> evaluate_specs rows")
    note: str = Field("", description="which runs")


class LoadStepRun(Record):
    """What the load step leaves of one controller's error."""

    mean_error_shift: Num = Field(None, description="mean of e_with − e_without over the window")
    final_error_shift: Num = Field(None, description="at the last sample")
    status: str = Field("ok", description="ok, or how a run ended")


class LoadStep(Record):
    """``load_step``: the error each controller is left with after the load step."""

    step_amplitude: float = Field(description="the step [N m]")
    step_time: float = Field(description="when [s]")
    window: Series = Field(description="[t0, T] of the mean [s]")
    runs: dict[str, LoadStepRun] = Field(description="by controller")
    unit: str = Field(description="of the error (rad or rad/s)")
    note: str = Field("", description="what the shifts are")


# --- the analysis ------------------------------------------------------------------------------------------


#: The sections of an analysis, in the order of its JSON object (``specs``, ``quantity`` and ``load_step`` only
#: when set).
ANALYSIS_SECTIONS = ("scenario", "model", "sliding_surface", "feasibility", "bound", "bound_note", "margins", "mpc",
                     "bode", "loops", "poles", "short_sim", "specs", "quantity", "load_step", "checks")
_ONLY_WHEN_SET = ("specs", "quantity", "load_step")


class Analysis(Record):
    """The design review of a scenario (:func:`mpcsmc_cli.analysis.analyze`; each section there).

    A section absent from a saved file is None. ``bound`` is the preview-optimal
    bound's JSON object (:func:`mpcsmc_cli.analysis.bound.preview_optimal_bound`,
    shared with the comparison), not typed further here.
    """

    scenario: str = Field("", description="the scenario's name")
    model: ModelSection | None = Field(None, description="the linearised plant")
    sliding_surface: SlidingSurface | None = Field(None, description="the dynamics s = 0 imposes")
    feasibility: Feasibility | None = Field(None, description="what the reference needs by flatness")
    bound: Json = Field(None, description="the preview-optimal bound (null: skipped or failed, see bound_note)")
    bound_note: str = Field("", description="why the bound is missing ('skipped' with --no-bound)")
    margins: MarginsSection | None = Field(None, description="PID loop margins")
    mpc: MpcSection | None = Field(None, description="the MPC and the linear parts as state feedback")
    bode: BodeSection | None = Field(None, description="frequency responses")
    loops: LoopsSection | None = Field(None, description="every linear law as a loop at the plant input")
    poles: PolesSection | None = Field(None, description="every eigenvalue set")
    short_sim: ShortSim | None = Field(None, description="the short hybrid simulation (null: --no-sim)")
    checks: tuple[Check, ...] = Field((), description="the review checklist")
    specs: SpecsSection | None = Field(None, description="the [specs] on nominal runs (absent without specs)")
    quantity: str | None = Field(None, description="'speed' in speed mode (absent for position)")
    load_step: LoadStep | None = Field(None, description="the load step's error (absent without a step)")

    def to_json(self, exclude: dict | None = None) -> dict[str, Any]:
        """The JSON object, sections in :data:`ANALYSIS_SECTIONS` order; ``exclude`` as pydantic's
        ``model_dump`` takes it (fields of sections left out; a section left out whole becomes null)."""
        dumped = self.model_dump(mode="json", exclude=exclude)
        return {name: dumped.get(name) for name in ANALYSIS_SECTIONS
                if not (name in _ONLY_WHEN_SET and dumped.get(name) is None)}

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> "Analysis":
        """The analysis of a JSON object (``analysis.json``; unknown keys are ignored)."""
        return cls.model_validate({name: obj[name] for name in ANALYSIS_SECTIONS
                                   if name in obj and obj[name] is not None})


# ---------------------------------------------------------------------------
# Reading a saved analysis.json (``report --from``): the structure the report reads, then the records
# ---------------------------------------------------------------------------


#: The parts of ``analysis.json`` the report reads, and their JSON types (None allowed).
ANALYSIS_TYPES = {"sliding_surface": dict, "feasibility": dict, "bound": dict, "margins": dict, "bode": dict,
                  "poles": dict, "checks": list, "loops": dict}
#: Series inside the analysis that are plotted: (section, key) -> every entry a number or null.
ANALYSIS_SERIES = (("feasibility", "t"), ("feasibility", "u_required"), ("bound", "t"), ("bound", "theta"))


def check_analysis(analysis: Any, path: Path) -> dict[str, Any]:
    """The saved analysis, checked for the structure the report reads (InputError naming the key)."""
    if not isinstance(analysis, dict):
        raise bad_json(path, "analysis", f"must be a JSON object, not {type(analysis).__name__}")
    for key, kind in ANALYSIS_TYPES.items():
        if analysis.get(key) is not None and not isinstance(analysis[key], kind):
            raise bad_json(path, key, f"must be a JSON {kind.__name__}, not {type(analysis[key]).__name__}")
    for section, key in ANALYSIS_SERIES:
        v = (analysis.get(section) or {}).get(key)
        if v is not None and not json_numbers(v):
            raise bad_json(path, f"{section}.{key}", "must be a list of numbers")
    for name, curve in (analysis.get("bode") or {}).items():
        if isinstance(curve, dict) and not all(json_numbers(curve.get(k, [])) for k in ("omega", "mag_db", "phase_deg")):
            raise bad_json(path, f"bode.{name}", "omega, mag_db and phase_deg must be lists of numbers")
    for name, lp in (analysis.get("loops") or {}).items():
        if isinstance(lp, dict) and not all(json_numbers(lp.get(k, [])) for k in ("omega", "S_db", "T_db")):
            raise bad_json(path, f"loops.{name}", "omega, S_db and T_db must be lists of numbers")
        if isinstance(lp, dict) and not all(lp.get(k) is None or isinstance(lp.get(k), JSON_NUMBER)
                                            for k in ("peak_S", "disk_margin", "w_peak_S")):
            raise bad_json(path, f"loops.{name}", "peak_S, w_peak_S and disk_margin must be numbers or null")
    for name, z in (analysis.get("poles") or {}).items():
        if isinstance(z, list) and not all(json_numbers(p) and len(p) == 2 for p in z):
            raise bad_json(path, f"poles.{name}", "must be a list of [re, im] pairs")
    for name, m in (analysis.get("margins") or {}).items():
        if isinstance(m, dict) and not all(m.get(k) is None or isinstance(m.get(k), JSON_NUMBER)
                                           for k in ("gm", "pm", "wcg", "wcp")):
            raise bad_json(path, f"margins.{name}", "gm, pm, wcg and wcp must be numbers or null")
    for i, c in enumerate(analysis.get("checks") or []):
        # the statuses analysis.checks.check writes; a checklist row the report cannot classify
        # would be drawn (or counted in the summary) as something it is not
        if not (isinstance(c, dict) and isinstance(c.get("name"), str) and c.get("status") in CHECK_STATUSES
                and (c.get("detail") is None or isinstance(c.get("detail"), str))):
            raise bad_json(path, f"checks[{i}]", "must be {\"name\": text, \"status\": "
                       + "|".join(CHECK_STATUSES) + ", \"detail\": text}")
    return analysis


def read_analysis_file(path: Path) -> "Analysis":
    """A saved ``analysis.json`` as an :class:`~mpcsmc_cli.analysis.records.Analysis` (InputError naming the file
    and key when malformed: first the structure the report reads, then every typed section)."""
    obj = check_analysis(read_json_file(path), Path(path))
    try:
        return Analysis.from_json(obj)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = ".".join(str(part) for part in err["loc"]) or "analysis"
        raise bad_json(Path(path), key, err["msg"]) from None
