"""Scenarios: frozen, validated descriptions of one closed-loop experiment.

A scenario is a TOML file with the sections ``plant``, ``actuator``,
``reference``, ``disturbance``, ``simulation``, ``mpc``, ``smc``, ``hybrid``,
``pid``, ``open_loop``, ``specs``, ``model`` (what the controllers believe: any subset of the
plant keys) and ``uncertainty`` (what ``mpcsmc robust`` samples), and beyond the paper ``observer``,
``nmpc``, ``dsmc`` and ``implementation`` (see ``scenarios/paper.toml`` for every key, its meaning and the
reading of the paper it encodes). Sections and keys left out take the paper's values.

Every section is a pydantic model (:class:`Section`, a :class:`~mpcsmc_cli.record.Record`): each key is
one ``Field`` whose default is the paper's value, whose ``ge``/``gt``/``le`` are its range and whose
``description`` (with the unit in its last ``[...]``) its meaning; ``mpcsmc scenario schema`` is read from
these declarations (:func:`key_spec`). The rules that tie keys together are ``model_validator``\\ s. The
loader (:func:`scenario_from_dict`) validates the TOML mapping in one ``model_validate`` and turns the first
``ValidationError`` into the one-line :class:`~mpcsmc_cli.errors.InputError` naming the file, key and value
(:func:`_input_error`).

Overrides ``section.key=value`` are applied before validation; the value is
parsed as TOML (``mpc.Q=[100,10,1]``), and a bare word that is not TOML is taken
as a string (``mpc.tracking=output``).
"""

# no ``from __future__ import annotations``: the field types below are built by calls (Choice(...),
# Floats(...)) that pydantic must see as objects

import dataclasses
import difflib
import math
import re
import tomllib
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Annotated, Any, Iterable, Literal, Mapping, Optional

import annotated_types
import tomli_w
from pydantic import BeforeValidator, ConfigDict, Field, ValidationError, create_model, model_validator

from mpcsmc_cli.errors import InputError
from mpcsmc_cli.record import Record
from mpcsmc_cli.resources import bundled_scenario_names, bundled_scenario_path
from mpcsmc_cli.textfiles import load_reference_csv, read_text_limited

#: Largest integer any key takes (a seed, a horizon, a count): a 64-bit signed integer.
MAX_INT = 2**63 - 1
#: Most elements of a list-valued key (amplitudes, frequencies).
MAX_LIST = 1000
#: Largest scenario file read (bytes); ``/dev/zero`` or a wrong file must not be read for ever.
MAX_SCENARIO_BYTES = 1 << 20

# ---------------------------------------------------------------------------
# Key types: what a TOML value may be, with the loader's one-line reasons
# ---------------------------------------------------------------------------


class Invalid(ValueError):
    """The error a validator raises for a rule (pydantic keeps it in the ``ValidationError``): ``key`` relative
    to where it is raised (``"T"`` in [simulation], ``"simulation.T"`` in the scenario; None: the key being
    validated), the reason, and the value to show (``value`` left out: the value as written)."""

    def __init__(self, key: str | None, reason: str, *value):
        super().__init__(reason)
        self.key, self.reason, self.value, self.has_value = key, reason, value[0] if value else None, bool(value)




def _suggest(word: str, options: Iterable[str]) -> str:
    close = difflib.get_close_matches(word, list(options), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _as_float(x: Any, key: str | None = None, *value) -> float:
    try:
        return float(x)
    except OverflowError:  # an integer of hundreds of digits
        raise Invalid(key, "is too large: beyond the range of a float (about 1.8e308)", *value) from None


def _to_float(v: Any) -> Any:
    if not _is_number(v):
        raise Invalid(None, "must be a number")
    _as_float(v)
    return v  # as written: pydantic makes it a float, and a range error shows what was written


def _to_int(v: Any) -> Any:
    if isinstance(v, float) and v.is_integer() and abs(v) <= 2**53:
        v = int(v)  # 20.0 -> 20; 1e300 stays a float (and is refused, shown as written)
    if not isinstance(v, int) or isinstance(v, bool):
        raise Invalid(None, "must be an integer")
    if abs(v) > MAX_INT:
        raise Invalid(None, f"is too large: integers are at most {MAX_INT} (2^63 - 1)")
    return v


def _to_choice(choices: tuple[str, ...], v: Any) -> Any:
    if not isinstance(v, str):
        raise Invalid(None, "must be a string")
    if choices and v not in choices:
        raise Invalid(None, "must be one of " + ", ".join(repr(c) for c in choices) + _suggest(v, choices))
    return v


def _to_floats(length: int | None, v: Any) -> Any:
    if _is_number(v):
        v = [v]
    if not isinstance(v, (list, tuple)) or not all(_is_number(x) for x in v):
        raise Invalid(None, "must be a list of numbers", v)
    if length is not None and len(v) != length:
        raise Invalid(None, f"must have {length} elements", v)
    if len(v) > MAX_LIST:
        raise Invalid(None, f"has {len(v)} elements; at most {MAX_LIST}", v)
    for x in v:
        _as_float(x, None, v)
    return v


Float = Annotated[float, Field(allow_inf_nan=False), BeforeValidator(_to_float)]
Int = Annotated[int, BeforeValidator(_to_int)]
Text = Annotated[str, BeforeValidator(partial(_to_choice, ()))]


def Choice(*choices: str):
    """A string that is one of ``choices`` (``Literal``, so the JSON schema lists them)."""
    return Annotated[Literal[choices], BeforeValidator(partial(_to_choice, choices))]


def Floats(length: int | None = None, **item_range):
    """A list of finite numbers (a bare number is a list of one), each within ``item_range`` (``ge=0``)."""
    item = Annotated[float, Field(allow_inf_nan=False, **item_range)]
    sized = [annotated_types.Len(length, length)] if length is not None else []
    return Annotated[tuple[item, ...], BeforeValidator(partial(_to_floats, length)), *sized]


_UNIT = re.compile(r"\[([^\[\]]*)\]")


def unit_of(doc: str) -> str:
    """The unit of a key: the last ``[...]`` of its doc, else "" (a count, a name, a choice)."""
    found = _UNIT.findall(doc or "")
    return found[-1].strip() if found else ""


def key(default: Any, doc: str, *, optional: bool = False, **kw) -> Any:
    """One key's declaration: default (the paper's value), range (``ge``, ``gt``, ``le``) and doc, whose last
    ``[...]`` is the unit (``json_schema_extra["unit"]``). ``optional``: unset (None) has a meaning of its own
    (``[model]``: the plant's value; ``[uncertainty]``: held at nominal)."""
    extra = {"unit": unit_of(doc)} | ({"optional": True} if optional else {})
    return Field(default, description=doc, json_schema_extra=extra, **kw)


class Section(Record):
    """A scenario section: frozen, every key validated; TOML aliases (``lambda``) accepted beside field names."""

    model_config = ConfigDict(populate_by_name=True)


class PlantParams(Section):
    """DC motor: θ̇ = ω, ω̇ = (K i − b ω − f_nl(ω) + d)/J, i̇ = (u − R i − K ω)/L."""

    J: Float = key(0.01, "inertia [kg m^2]", gt=0)
    b: Float = key(0.1, "viscous friction [N m s]", ge=0)
    K: Float = key(0.01, "torque / back-EMF constant [N m/A]", gt=0)
    R: Float = key(1.0, "armature resistance [ohm]", gt=0)
    L: Float = key(0.5, "armature inductance [H]", gt=0)
    friction_coulomb: Float = key(0.2, "f_nl(v) = friction_coulomb tanh(friction_slope v) [N m]", ge=0)
    friction_slope: Float = key(5.0, "tanh slope of the friction [s/rad]", ge=0)


class ActuatorParams(Section):
    u_max: Float = key(24.0, "voltage limit |u| <= u_max [V]", gt=0)


class ReferenceParams(Section):
    """What the loop tracks (``quantity``) and the reference signal r(t), in that quantity's unit.

    ``quantity = "position"``: e = r − θ [rad]; ``"speed"``: e = r − ω [rad/s]
    (every controller then regulates the speed; see :mod:`mpcsmc_cli.tracking`).
    Kinds: ``sines`` Σ A sin(w t); ``step`` 0 before ``step_time``, ``step_value``
    from it on; ``ramp`` 0 before ``ramp_time``, ``ramp_slope`` (t − ramp_time)
    after; ``trapezoid`` a servo move of ``move_distance`` starting at
    ``move_time`` that accelerates at ``move_accel`` up to ``move_speed``,
    cruises and decelerates to rest (a triangle when it is too short to reach
    the speed); in speed mode r is that move's speed profile; ``csv`` a file.
    """

    kind: Choice("sines", "step", "csv", "ramp", "trapezoid") = key("sines", "reference signal kind")
    amplitudes: Floats() = key((10.0, 5.0), "sines: amplitudes [rad, or rad/s in speed mode]")
    frequencies: Floats(ge=0) = key((0.5, 1.2), "sines: angular frequencies [rad/s]")
    step_value: Float = key(1.0, "step: value from step_time on (0 before) [rad, or rad/s in speed mode]")
    step_time: Float = key(0.0, "step: time of the step [s]", ge=0)
    file: Text = key("", "csv: file with columns t, r (relative to the scenario file)")
    fade_in: Float = key(0.0, "fade the reference in over this time [s] with a C^3 smoothstep, so r(0) = r'(0) = 0 "
                         "(0: no fade)", ge=0)
    quantity: Choice("position", "speed") = key(
        "position", "tracked quantity: position (e = r - theta [rad]) or speed (e = r - omega [rad/s])")
    ramp_slope: Float = key(1.0, "ramp: slope of r after ramp_time [rad/s, or rad/s^2 in speed mode]")
    ramp_time: Float = key(0.0, "ramp: time the ramp starts (r = 0 before) [s]", ge=0)
    move_distance: Float = key(1.0, "trapezoid: signed distance of the move [rad]; in speed mode r = its speed [rad/s]")
    move_speed: Float = key(1.0, "trapezoid: cruise speed |theta'| of the move [rad/s]", gt=0)
    move_accel: Float = key(1.0, "trapezoid: acceleration and deceleration |theta''| [rad/s^2]", gt=0)
    move_time: Float = key(0.0, "trapezoid: time the move starts (at rest before) [s]", ge=0)

    @model_validator(mode="after")
    def _signal(self):
        if "\x00" in self.file:  # no OS path can hold it; resolving it raised ValueError (a traceback)
            raise Invalid("file", "must not contain a NUL character")
        if self.kind == "sines" and len(self.amplitudes) != len(self.frequencies):
            raise Invalid("frequencies", f"needs as many entries as reference.amplitudes ({len(self.amplitudes)})",
                          list(self.frequencies))
        if self.kind == "sines":
            for a, w in zip(self.amplitudes, self.frequencies):
                try:
                    ok = math.isfinite(abs(a) * w**3)
                except OverflowError:
                    ok = False
                if not ok:  # the SMC uses the reference up to its third derivative, a w^3
                    raise Invalid("frequencies", f"amplitude {a:g} at {w:g} rad/s: the reference's third derivative "
                                  "a w^3 overflows a float", list(self.frequencies))
        if self.fade_in != 0 and not 1e-100 <= self.fade_in <= 1e100:  # the fade's r''' ~ 1/fade_in^3
            raise Invalid("fade_in", "must be 0 (no fade) or between 1e-100 and 1e100 s: the fade's third derivative "
                          "scales as 1/fade_in^3, which a float cannot hold beyond these", self.fade_in)
        if self.kind == "csv" and not self.file:
            raise Invalid("file", "kind = 'csv' needs a file of t, r", self.file)
        return self


class OpenLoopParams(Section):
    """The ``open-loop`` controller: u = 0 before ``step_time``, then sat(the excitation) (``kind``).

    ``step`` (default): u; ``chirp``: u sin(2π (f0 τ + (f1 − f0) τ²/(2 (T − step_time)))), τ = t − step_time;
    ``prbs``: ±u, a fresh random sign every ``period`` samples (numpy generator seeded by ``seed``);
    ``csv``: u times the file's column u, linearly interpolated at t (ends held). Identification experiments.
    """

    u: Float = key(0.0, "open-loop voltage (amplitude of every kind) from step_time on (0: the unpowered motor) [V]")
    step_time: Float = key(0.0, "time the open-loop voltage is applied [s]", ge=0)
    kind: Choice("step", "chirp", "prbs", "csv") = key("step", "open-loop excitation: step, chirp, prbs or csv")
    f0: Float = key(0.1, "chirp: start frequency [Hz]", ge=0)
    f1: Float = key(10.0, "chirp: end frequency at t = T [Hz]", ge=0)
    period: Int = key(10, "prbs: samples each random level is held [1]", ge=1)
    seed: Int = key(0, "prbs: seed of the level generator [1]", ge=0)
    file: Text = key("", "csv: file with columns t, u (relative to the scenario file); u is scaled by open_loop.u")

    @model_validator(mode="after")
    def _file(self):
        if "\x00" in self.file:
            raise Invalid("file", "must not contain a NUL character")
        if self.kind == "csv" and not self.file:
            raise Invalid("file", "kind = 'csv' needs a file of t, u", self.file)
        return self


class SpecsParams(Section):
    """Design specifications, checked by ``analyze`` and ``compare``; a key left out is not checked.

    settling_time, overshoot and steady_state_error read the ``step`` block of
    the metrics (:func:`mpcsmc_cli.metrics.step_metrics`), so they apply to step
    experiments; ISE and peak_u apply to every run.
    """

    settling_time: Optional[Float] = key(None, "2 % settling time from the step instant must be below this [s]", gt=0)
    overshoot: Optional[Float] = key(None, "overshoot must be below this [% of the final value]", ge=0)
    steady_state_error: Optional[Float] = key(
        None, "|r - y| at the end of the run must be below this [rad, or rad/s in speed mode]", ge=0)
    ISE: Optional[Float] = key(None, "ISE must be below this [rad^2 s, or (rad/s)^2 s in speed mode]", ge=0)
    peak_u: Optional[Float] = key(None, "peak |u| must be below this [V]", gt=0)


class DisturbanceParams(Section):
    """d(t) = offset + step_amplitude [t >= step_time] + amplitude sin(frequency t) + noise_std n_k,
    n_k ~ N(0,1) fresh every Ts, held. d is added to the motor torque (positive d drives ω up)."""

    amplitude: Float = key(0.5, "torque disturbance amplitude [N m]")
    frequency: Float = key(3.0, "disturbance angular frequency [rad/s]", ge=0)
    noise_std: Float = key(0.3, "standard deviation of the held noise [N m]", ge=0)
    seed: Int = key(0, "seed of the noise generator [1]", ge=0)
    offset: Float = key(0.0, "constant load torque added to d (a load opposing +omega is negative) [N m]")
    step_amplitude: Float = key(0.0, "load step added to d from step_time on [N m]")
    step_time: Float = key(0.0, "time of the load step [s]", ge=0)


#: Memory one run may use [bytes]: the documented budget the sample count is checked against.
MEMORY_BUDGET_BYTES = 2 << 30
#: Memory per sample of one run [bytes], measured (about 340 for pid, 380 for hybrid: the
#: state, the controller's columns, the reference and its derivatives, the loop's lists, the
#: trajectory and the metrics' temporaries), with a margin.
BYTES_PER_SAMPLE = 450
#: Most samples N = T/Ts one run may have: the memory budget over the memory per sample
#: (about 4.8e6: 13 h at the paper's Ts = 0.01 s).
MAX_SAMPLES = MEMORY_BUDGET_BYTES // BYTES_PER_SAMPLE
#: Most RK4 sub-steps (substeps x N) in one run: about an hour of pure-Python integration.
MAX_RK4_STEPS = 200_000_000


class SimulationParams(Section):
    Ts: Float = key(0.01, "sample time [s]", gt=0)
    T: Float = key(10.0, "duration [s]; N = T/Ts samples", gt=0)
    integrator: Choice("euler", "rk4") = key("euler", "plant integrator")
    substeps: Int = key(10, "rk4 sub-steps per sample [1]", ge=1)
    x0: Floats(3) = key((0.0, 0.0, 0.0), "initial state theta, omega, i [rad, rad/s, A]")
    divergence_bound: Float = key(1e6, "stop when any |state| exceeds this [rad, rad/s, A]", gt=0)

    @model_validator(mode="after")
    def _samples(self):
        if self.T < self.Ts:
            raise Invalid("T", f"must be >= simulation.Ts = {self.Ts:g}", self.T)
        n = self.T / self.Ts
        if abs(n - round(n)) > 1e-9 * max(1.0, n):
            raise Invalid("T", f"T/Ts = {n:.6g} must be an integer (Ts = {self.Ts:g})", self.T)
        if n > MAX_SAMPLES:  # checked before anything is allocated
            raise Invalid("T", f"T/Ts = {n:.6g} samples (Ts = {self.Ts:g}) need about "
                          f"{n * BYTES_PER_SAMPLE / 2**30:.3g} GiB; at most {MAX_SAMPLES} samples per run "
                          f"({MEMORY_BUDGET_BYTES / 2**30:g} GiB at {BYTES_PER_SAMPLE} bytes per sample)", self.T)
        if any(abs(v) > self.divergence_bound for v in self.x0):
            raise Invalid("x0", f"must lie within simulation.divergence_bound = {self.divergence_bound:g}",
                          list(self.x0))
        return self


class MPCParams(Section):
    Np: Int = key(20, "prediction horizon [samples]", ge=1, le=10_000)
    Nc: Int = key(10, "control horizon (moves); the last is held to Np [samples]", ge=1)
    Q: Floats(3, ge=0) = key((100.0, 10.0, 1.0),
                             "diagonal weight of the theta, omega, i errors [1/rad^2, s^2/rad^2, 1/A^2]")
    R: Float = key(0.1, "weight of u^2 [1/V^2]", gt=0)
    tracking: Choice("output", "state") = key("state", "what the cost tracks (paper-notes item 3)")
    linearization: Choice("online", "constant") = key("online", "prediction model (paper-notes item 4)")
    solver: Choice("fast", "cvxpy") = key("fast", "fast condensed QP or the plain CVXPY+Clarabel solve")
    fail_every: Int = key(0, "fault injection: every n-th solve is declared failed (0: never) [solves]", ge=0)
    observer: Choice("off", "on") = key("off", "feed the [observer] disturbance estimate d_hat forward (held over Np)")

    @model_validator(mode="after")
    def _horizons(self):
        if self.Nc > self.Np:
            raise Invalid("Nc", f"must be <= mpc.Np = {self.Np}", self.Nc)
        qp_bytes = 8 * (2 * 3 * self.Np * self.Nc + 2 * self.Nc * self.Nc)  # G and its indices, H and its copy
        if qp_bytes > MEMORY_BUDGET_BYTES:
            raise Invalid("Nc", f"with mpc.Np = {self.Np} the condensed QP needs about {qp_bytes / 2**30:.3g} GiB; "
                          f"at most {MEMORY_BUDGET_BYTES / 2**30:g} GiB (reduce mpc.Np or mpc.Nc)", self.Nc)
        return self


class SMCParams(Section):
    lam: Floats(3) = key((5.0, 3.0, 1.0), "surface coefficients lambda1, lambda2, lambda3 of e, its first and second "
                         "derivative [1, s, s^2]", alias="lambda")
    eta: Float = key(0.5, "boundary layer width, in the unit of s [rad]", gt=0)
    gamma: Float = key(2.5, "adaptation rate: k' = gamma |s| [V/(rad s)]", gt=0)
    k0: Float = key(15.0, "initial gain k(0) [V]", ge=0)
    k_max: Float = key(50.0, "gain limit [V]", gt=0)
    k_star: Float = key(50.0, "ideal gain k* of the Lyapunov candidate [V]", ge=0)
    surface: Choice("error-derivatives", "paper-literal") = key(
        "error-derivatives", "sliding surface (paper-notes item 1)")
    adaptation: Choice("integral", "sigma") = key("integral", "gain law (paper-notes item 2)")
    sigma: Float = key(1.0, "sigma-modification leak rate [1/s] (adaptation = 'sigma')", ge=0)

    @model_validator(mode="after")
    def _gains(self):
        if self.k0 > self.k_max:
            raise Invalid("k0", f"must be <= smc.k_max = {self.k_max:g}", self.k0)
        return self


class HybridParams(Section):
    alpha: Float = key(0.7, "u = sat(alpha u_MPC + (1 - alpha) u_SMC) [1]", ge=0, le=1)


class PIDParams(Section):
    kp: Float = key(50.0, "proportional gain [V/rad]")
    ki: Float = key(20.0, "integral gain [V/(rad s)]")
    kd: Float = key(5.0, "derivative gain [V s/rad]")
    anti_windup: Choice("none", "clamp") = key("none", "integrator anti-windup")
    derivative_filter: Float = key(0.0, "derivative filter time constant [s] (0: none)", ge=0)


@dataclass(frozen=True)
class Bounds:
    """The range of a number: ``gt``/``ge``/``le`` (None: no such bound)."""

    gt: float | None = None
    ge: float | None = None
    le: float | None = None

    def given(self) -> dict[str, float]:
        """The bounds that are set, as ``Field`` keywords."""
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}


def bounds_of(metadata: Iterable[Any]) -> Bounds:
    """The ``gt``/``ge``/``le`` of a field's (or a list item's) pydantic metadata."""
    found = {}
    for m in metadata:
        for name, cls in (("gt", annotated_types.Gt), ("ge", annotated_types.Ge), ("le", annotated_types.Le)):
            if isinstance(m, cls):
                found[name] = getattr(m, name)
    return Bounds(**found)


ModelParams = create_model(
    "ModelParams",
    __base__=Section,
    __module__=__name__,  # importable by name, so scenarios pickle to worker processes
    __doc__="""The motor the controllers believe in: any subset of the ``[plant]`` keys.

Unset keys (``None``) take the plant's value, so an empty ``[model]`` is the
plant itself (:attr:`Scenario.model_plant` resolves it). The MPC's prediction
and linearisation, the SMC's model of ṡ and the linear analysis of the designed
loop read the model; the simulation integrates ``[plant]``.
""",
    **{name: (Optional[Float], key(None, f.description + "; unset: the plant's value", optional=True,
                                   **bounds_of(f.metadata).given()))
       for name, f in PlantParams.model_fields.items()},
)


class Uncertain(Record):
    """The uncertainty of one parameter, as validated from ``{ rel = .. }`` and friends.

    ``dist = "uniform"``: uniform on ``[low, high]``, given directly or as
    nominal·(1 ± rel). ``dist = "normal"``: nominal·(1 + rel_std·z), z a
    standard normal truncated to |z| <= trunc. ``low``/``high`` are resolved
    against the nominal value by :meth:`bounds`. ``dist = "integer"``: an integer uniform on
    ``low..high`` (``implementation.delay_samples``); ``dist = "choice"``: one of ``values`` with equal
    probability (``implementation.encoder_counts``).
    """

    dist: Literal["uniform", "normal", "integer", "choice"] = "uniform"
    rel: Optional[float] = None
    low: Optional[float] = None
    high: Optional[float] = None
    rel_std: Optional[float] = None
    trunc: float = 3.0
    #: ``dist = "choice"``: the values drawn with equal probability (an implementation's encoder counts)
    values: Optional[tuple[float, ...]] = None

    def bounds(self, nominal: float) -> tuple[float, float]:
        """The interval [low, high] every sample lies in (the truncation bound for ``normal``)."""
        if self.dist == "choice":
            return min(self.values), max(self.values)
        if self.dist == "normal":
            half = abs(nominal) * self.rel_std * self.trunc
            return nominal - half, nominal + half
        if self.rel is not None:
            half = abs(nominal) * self.rel
            return nominal - half, nominal + half
        return self.low, self.high

    def to_toml(self) -> dict[str, Any]:
        """The inline table as written (only the keys that define it)."""
        if self.dist == "choice":
            return {"values": [int(v) for v in self.values]}
        if self.dist == "integer":
            return {"low": int(self.low), "high": int(self.high)}
        if self.dist == "normal":
            return {"rel_std": self.rel_std, "dist": "normal", "trunc": self.trunc}
        if self.rel is not None:
            return {"rel": self.rel}
        return {"low": self.low, "high": self.high}


_RANGE_KEYS = ("rel", "low", "high", "rel_std", "dist", "trunc")


def _range_table(value: Any) -> Any:
    """``{ rel = .. }``, ``{ low = .., high = .. }`` or ``{ rel_std = .., dist = "normal", trunc = .. }`` as
    written in a file, into an :class:`Uncertain` (None and an :class:`Uncertain` built in code pass)."""
    if value is None or isinstance(value, Uncertain):
        return value
    if not isinstance(value, Mapping):
        raise Invalid(None, "must be an inline table such as { rel = 0.2 }")
    for k, v in value.items():
        if k not in _RANGE_KEYS:
            raise Invalid(k, "unknown key" + _suggest(k, _RANGE_KEYS), v)
    nums: dict[str, float] = {}
    for k in ("rel", "low", "high", "rel_std", "trunc"):
        if k in value:
            v = value[k]
            if not _is_number(v):
                raise Invalid(k, "must be a finite number", v)
            nums[k] = _as_float(v, k, v)
            if not math.isfinite(nums[k]):
                raise Invalid(k, "must be a finite number", v)
    dist = value.get("dist", "normal" if "rel_std" in value else "uniform")
    if dist not in ("uniform", "normal"):
        raise Invalid("dist", "must be 'uniform' or 'normal'" + _suggest(str(dist), ("uniform", "normal")), dist)
    if dist == "normal":
        extra = [k for k in ("rel", "low", "high") if k in nums]
        if "rel_std" not in nums:
            raise Invalid(None, "dist = 'normal' needs rel_std (relative standard deviation)", dict(value))
        if extra:
            raise Invalid(extra[0], "not allowed with dist = 'normal' (use rel_std, trunc)", nums[extra[0]])
        if not nums["rel_std"] > 0:
            raise Invalid("rel_std", "must be > 0", nums["rel_std"])
        trunc = nums.get("trunc", 3.0)
        if not trunc > 0:
            raise Invalid("trunc", "must be > 0 (standard deviations)", trunc)
        return Uncertain(dist="normal", rel_std=nums["rel_std"], trunc=trunc)
    for k in ("rel_std", "trunc"):
        if k in nums:
            raise Invalid(k, "only with dist = 'normal'", nums[k])
    if "rel" in nums:
        if "low" in nums or "high" in nums:
            raise Invalid(None, "give either rel or low and high, not both", dict(value))
        if not nums["rel"] > 0:
            raise Invalid("rel", "must be > 0", nums["rel"])
        return Uncertain(dist="uniform", rel=nums["rel"])
    if "low" not in nums or "high" not in nums:
        raise Invalid(None, "needs rel, or both low and high, or rel_std with dist = 'normal'", dict(value))
    if not nums["low"] < nums["high"]:
        raise Invalid("high", f"must be > low = {nums['low']:g}", nums["high"])
    return Uncertain(dist="uniform", low=nums["low"], high=nums["high"])


def _integer_table(kind: str, value: Any) -> Any:
    """``{ low = 0, high = 2 }`` (kind ``irange``) or ``{ values = [512, 2048] }`` (``ivalues``), integers >= 0,
    into an :class:`Uncertain` of ``dist = "integer"`` or ``"choice"``."""
    if value is None or isinstance(value, Uncertain):
        return value
    allowed = ("low", "high") if kind == "irange" else ("values",)
    example = "{ low = 0, high = 2 }" if kind == "irange" else "{ values = [512, 1024, 2048] }"
    if not isinstance(value, Mapping):
        raise Invalid(None, f"must be an inline table such as {example}")
    for k, v in value.items():
        if k not in allowed:
            raise Invalid(k, "unknown key" + _suggest(k, allowed) + f" (write {example})", v)
    for k in allowed:
        if k not in value:
            raise Invalid(None, f"needs {k} (write {example})", dict(value))

    def integer(k, v):
        if isinstance(v, float) and v.is_integer() and abs(v) <= 2**53:
            v = int(v)
        if not isinstance(v, int) or isinstance(v, bool) or not 0 <= v <= 2**40:
            raise Invalid(k, "must be an integer between 0 and 2^40", v)
        return v

    if kind == "irange":
        lo, hi = integer("low", value["low"]), integer("high", value["high"])
        if not lo < hi:
            raise Invalid("high", f"must be > low = {lo}", hi)
        if hi > 1_000_000:
            raise Invalid("high", "must be <= 1000000 (implementation.delay_samples' range)", hi)
        return Uncertain(dist="integer", low=float(lo), high=float(hi))
    vals = value["values"]
    if not isinstance(vals, (list, tuple)) or not 2 <= len(vals) <= MAX_LIST:
        raise Invalid("values", f"must be a list of 2 to {MAX_LIST} integers", vals)
    ints = [integer("values", v) for v in vals]
    if len(set(ints)) < 2:
        raise Invalid("values", "must hold at least two different values", vals)
    return Uncertain(dist="choice", values=tuple(float(v) for v in ints))


#: How each kind of uncertainty table is read (and named in the schema)
TABLE_KINDS = {"range": _range_table, "irange": partial(_integer_table, "irange"),
               "ivalues": partial(_integer_table, "ivalues")}


def Table(kind: str):
    """An ``[uncertainty]`` entry: unset (None), or an inline table read by ``TABLE_KINDS[kind]``."""
    return Annotated[Optional[Uncertain], BeforeValidator(TABLE_KINDS[kind])]


_RANGE_DOC = ("{ rel = 0.2 } uniform within nominal (1 ± rel); { low = .., high = .. } uniform; "
              "{ rel_std = 0.1, dist = \"normal\", trunc = 3 } normal truncated at trunc std; ")


class UncertaintyParams(Section):
    """Which plant parameters ``mpcsmc robust`` samples, and how (unset: held at nominal).

    The nominal value is the ``[plant]`` key (``disturbance_amplitude``: the
    ``[disturbance]`` amplitude; ``implementation.*``: the ``[implementation]`` key). The controllers keep
    the nominal ``[model]``.
    """

    J: Table("range") = key(None, _RANGE_DOC + "of plant.J [kg m^2]", optional=True)
    b: Table("range") = key(None, _RANGE_DOC + "of plant.b [N m s]", optional=True)
    K: Table("range") = key(None, _RANGE_DOC + "of plant.K [N m/A]", optional=True)
    R: Table("range") = key(None, _RANGE_DOC + "of plant.R [ohm]", optional=True)
    L: Table("range") = key(None, _RANGE_DOC + "of plant.L [H]", optional=True)
    friction_coulomb: Table("range") = key(None, _RANGE_DOC + "of plant.friction_coulomb [N m]", optional=True)
    friction_slope: Table("range") = key(None, _RANGE_DOC + "of plant.friction_slope [s/rad]", optional=True)
    disturbance_amplitude: Table("range") = key(None, _RANGE_DOC + "of disturbance.amplitude [N m]", optional=True)
    implementation_delay_samples: Table("irange") = key(
        None, "{ low = 0, high = 2 }: implementation.delay_samples uniform on the integers low..high [samples]",
        optional=True, alias="implementation.delay_samples")
    implementation_encoder_counts: Table("ivalues") = key(
        None, "{ values = [512, 1024, 2048] }: implementation.encoder_counts one of the values, each as likely "
        "(0: the ideal angle) [counts/rev]", optional=True, alias="implementation.encoder_counts")
    disturbance_offset: Table("range") = key(None, _RANGE_DOC + "of disturbance.offset [N m]", optional=True)

    def entries(self) -> dict[str, Uncertain]:
        """The uncertain parameters by their TOML key (``implementation.delay_samples``), in section order."""
        return {f.alias or name: getattr(self, name) for name, f in type(self).model_fields.items()
                if getattr(self, name) is not None}


#: Range of the observer's standard deviations (their squares stay normal floats).
OBSERVER_STD_MIN, OBSERVER_STD_MAX = 1e-100, 1e12


class ObserverParams(Section):
    """Disturbance observer on the model residual (``controllers/observer.py``)."""

    kind: Choice("none", "constant", "harmonic") = key(
        "harmonic", "d_hat model: none, a constant, or a constant plus a sinusoid of known frequency")
    frequency: Float = key(0.0, "harmonic: angular frequency [rad/s] (0: disturbance.frequency)", ge=0)
    # The Kalman filter works with the squares (variances): kept within [1e-200, 1e24], so that neither
    # underflows to 0 (0/0 gains) nor overflows (and 1e5 samples of process noise add up finitely)
    process_std: Float = key(0.01, "random-walk std of each estimated coefficient per sample [N m]",
                             ge=OBSERVER_STD_MIN, le=OBSERVER_STD_MAX)
    measurement_std: Float = key(0.3, "std of the residual torque (noise, model error) [N m]",
                                 ge=OBSERVER_STD_MIN, le=OBSERVER_STD_MAX)
    initial_std: Float = key(1.0, "prior std of each coefficient at t = 0 [N m]",
                             ge=OBSERVER_STD_MIN, le=OBSERVER_STD_MAX)


class NMPCParams(Section):
    """Long-horizon real-time-iteration MPC (``controllers/nmpc.py``)."""

    horizon: Float = key(7.0, "prediction horizon [s]", gt=0)
    blocks: Floats(gt=0) = key(
        (1.0, 1.0, 2.0, 2.0, 4.0, 4.0, 8.0, 8.0, 16.0, 16.0, 32.0, 32.0, 64.0, 64.0, 128.0, 128.0),
        "lengths of the move blocks [nmpc.block_unit]; the last block is held to the end of the horizon")
    block_unit: Choice("samples", "seconds") = key(
        "samples", "unit of blocks: samples of Ts, or seconds (round(b / Ts) samples, the same move "
        "timing at any Ts)")
    Q: Float = key(1.0, "weight of (theta - r)^2 at every predicted sample [1/rad^2]", gt=0)
    R: Float = key(1e-6, "weight of u^2 at every predicted sample [1/V^2]", gt=0)
    observer: Choice("off", "on") = key("on", "feed the [observer] forecast of d forward over the horizon")
    iterations: Int = key(1, "re-linearisations (QP solves) per sample; 1 = real-time iteration", ge=1, le=50)
    solver: Choice("fast", "cvxpy") = key("fast", "fast condensed QP or the CVXPY+Clarabel formulation")
    reference_preview: Choice("off", "on") = key(
        "on", "on: the plan tracks the reference's samples k+1..k+H; off: r_k held over the "
        "horizon (the reference's future unknown, as for a PID)")

    @model_validator(mode="after")
    def _blocks(self):
        if not self.blocks:
            raise Invalid("blocks", "needs at least one block length", list(self.blocks))
        if self.block_unit == "samples" and any(not float(v).is_integer() for v in self.blocks):
            raise Invalid("blocks", "block lengths must be whole numbers of samples "
                          "(or set nmpc.block_unit = \"seconds\")", list(self.blocks))
        if self.block_unit == "samples" and min(self.blocks) < 1:
            raise Invalid("blocks", "block lengths must be at least 1 sample", list(self.blocks))
        return self


class DSMCParams(Section):
    """Discrete-time SMC with Gao's reaching law (``controllers/dsmc.py``)."""

    surface_pole_Ts: Float = key(0.3, "double pole p of the sliding surface as p Ts (dimensionless)", gt=0, le=1)
    reaching_rate_Ts: Float = key(0.5, "q Ts of the reaching law s+ = (1 - q Ts) s - eps Ts sgn(s) (dimensionless)",
                                  ge=0, le=0.99)
    switching_gain: Float = key(0.5, "eps of the reaching law [units of s per s]", ge=0)
    reaching: Choice("gao", "saturated") = key(
        "saturated", "sgn(s) (Gao) or sat(s/phi), phi = eps Ts/(1 - q Ts): deadbeat inside the layer")
    observer: Choice("off", "on") = key("on", "use the [observer] estimate d_hat in the model")


class ImplementationParams(Section):
    """What the paper's ideal loop leaves out: the computation delay, the sensors' and the PWM's resolution,
    the drive's deadband and current limit (:mod:`mpcsmc_cli.implementation`). Every default is the ideal
    loop, bit for bit.

    Order, fixed: the controllers see the measured state (θ_m = q floor(θ/q), q = 2π/encoder_counts; ω_m the
    state's ω, or (θ_m,k − θ_m,k−1)/Ts with θ_m,−1 = θ_m,0; i_m = current_lsb round(i/current_lsb)); their
    output c_k (clipped to ±u_max) enters the delay line; the voltage applied over sample k is D(Q(c_{k−d}))
    (0 V while k < d) with Q(u) = voltage_lsb round(u/voltage_lsb) and D(u) = 0 for |u| <= deadband;
    round is numpy's (half to even). The metrics are computed on the true state and the applied voltage.
    """

    delay_samples: Int = key(0, "computation delay: the voltage computed at sample k is applied over sample "
                             "k + delay_samples, 0 V before the first one arrives [samples]", ge=0, le=1_000_000)
    encoder_counts: Int = key(0, "incremental encoder: the controllers see theta_m = q floor(theta/q), "
                              "q = 2 pi/encoder_counts (0: ideal); in speed mode their speed is the encoder's "
                              "difference too [counts/rev]", ge=0, le=2**40)
    velocity: Choice("state", "difference") = key(
        "state", "the speed the controllers see: the plant's state, or (theta_m,k - theta_m,k-1)/Ts (0 at k = 0)")
    current_lsb: Float = key(0.0, "current sensor resolution: i_m = current_lsb round(i/current_lsb) (0: ideal) [A]",
                             ge=0, le=1e6)
    voltage_lsb: Float = key(0.0, "PWM resolution: Q(u) = voltage_lsb round(u/voltage_lsb) (0: ideal) [V]", ge=0)
    deadband: Float = key(0.0, "drive deadband: D(u) = 0 for |u| <= deadband, u otherwise (0: none) [V]", ge=0)
    current_limit: Float = key(0.0, "the drive's current limit |i| <= current_limit: mpc, hybrid and nmpc keep it "
                               "in their predictions (soft), the metrics report it (0: none) [A]", ge=0)
    target_mhz: Float = key(0.0, "clock of the embedded target, read by the C export's timing estimate "
                            "(0: none) [MHz]", ge=0, le=1e6)
    ipc: Float = key(1.0, "instructions per clock cycle of the embedded target, read by the C export's "
                     "timing estimate [1/cycle]", gt=0, le=64)

    @model_validator(mode="after")
    def _resolution(self):
        if self.current_lsb != 0 and not self.current_lsb >= 1e-12:
            raise Invalid("current_lsb", "must be 0 (ideal) or at least 1e-12 A (i/current_lsb must stay a finite "
                          "float)", self.current_lsb)
        return self

    def ideal_loop(self) -> bool:
        """True when the closed loop is the paper's ideal one (no delay, quantisation, deadband):
        the keys that only inform the controllers, metrics or the C export do not count."""
        return (self.delay_samples == 0 and self.encoder_counts == 0 and self.velocity == "state"
                and self.current_lsb == 0 and self.voltage_lsb == 0 and self.deadband == 0)


#: Largest (fastest motor rate) x Ts accepted; beyond it the Euler and MPC arithmetic overflows.
MAX_RATE_PER_SAMPLE = 1e6


def plant_rate_bound(p: PlantParams) -> float:
    """An upper bound [1/s] on the magnitude of the motor's eigenvalues (largest row sum of |A|).

    A is the Jacobian of (θ̇, ω̇, i̇) with the friction's steepest slope
    friction_coulomb * friction_slope (Gershgorin).
    """
    try:
        mech = (p.b + p.friction_coulomb * p.friction_slope + p.K) / p.J
        elec = (p.K + p.R) / p.L
    except (OverflowError, ZeroDivisionError):
        return math.inf
    return max(1.0, mech, elec)


def scenario_warnings(sc: "Scenario") -> list[str]:
    """Problems that do not stop a run but make its result doubtful (printed as warnings).

    Forward Euler (the paper's integrator) is stable on a mode of time constant
    tau only if Ts < 2 tau: the electrical tau_e = L/R and the mechanical
    tau_m = J/(b + friction_coulomb friction_slope) (friction linearised at rest).
    """
    out = []
    p, Ts = sc.plant, sc.simulation.Ts
    if sc.simulation.integrator == "euler":
        tau_e = p.L / p.R
        damping = p.b + p.friction_coulomb * p.friction_slope
        if Ts >= 2 * tau_e:
            out.append(f"simulation.Ts = {Ts:g} s >= 2 L/R = {2 * tau_e:.3g} s: forward Euler is unstable on the "
                       "electrical time constant; the run will likely diverge (use a smaller Ts or "
                       "simulation.integrator = 'rk4')")
        if damping > 0 and Ts >= 2 * p.J / damping:
            out.append(f"simulation.Ts = {Ts:g} s >= 2 J/(b + friction_coulomb friction_slope) = "
                       f"{2 * p.J / damping:.3g} s: forward Euler is unstable on the mechanical time constant; "
                       "the run will likely diverge (use a smaller Ts or simulation.integrator = 'rk4')")
    return out


#: Most move blocks the nmpc's plan may have (after the blocks are cut at the horizon). Its fast
#: solver's active set works on the dense n_moves x n_moves condensed Hessian; beyond about 450
#: moves it stops converging and every sample falls back to CVXPY (seconds per sample, 700
#: one-sample blocks: 14-20 s per sample, measured). The default has 16. With the horizon's
#: 100000 samples at most, one solve's arrays (:func:`nmpc_bytes`) stay under 1.3 GB, inside
#: MEMORY_BUDGET_BYTES.
MAX_NMPC_MOVES = 400


#: Longest block :func:`nmpc_block_samples` returns [samples]: past the loader's longest horizon (100000
#: samples), so it only keeps b / Ts finite; a block is cut at the horizon anyway.
NMPC_BLOCK_CAP = 1_000_000


def nmpc_block_samples(nm: "NMPCParams", Ts: float) -> tuple[int, ...]:
    """``nmpc.blocks`` in samples of Ts: as written (``block_unit = "samples"``), or max(1, round(b / Ts)) for
    blocks b in seconds (``block_unit = "seconds"``: the same move timing at any Ts), at most
    :data:`NMPC_BLOCK_CAP`."""
    if nm.block_unit == "seconds":
        return tuple(max(1, int(round(min(b / Ts, NMPC_BLOCK_CAP)))) for b in nm.blocks)
    return tuple(int(b) for b in nm.blocks)


def nmpc_moves(blocks, H: int) -> int:
    """The number of move blocks of an nmpc plan over H samples (``controllers.nmpc.block_lengths``' count)."""
    count, total = 0, 0
    for n in blocks:
        if total + int(n) >= H:
            return count + 1  # the block that reaches H, cut at H
        count, total = count + 1, total + int(n)
    return count  # every block fits: the last one is held to H


def nmpc_bytes(H: int, moves: int) -> int:
    """Memory of one nmpc solve [bytes]: the banded solve's right-hand sides and the sensitivities
    ((H + 1) x (1 + moves), a few copies), the condensed Hessian and its factors (moves^2, a few)."""
    return 8 * (4 * (H + 1) * (1 + moves) + 4 * moves * moves)


def _nmpc_size_checks(nm, H: int, Ts: float) -> None:
    """Refuse, before anything is allocated, an nmpc plan beyond the work budget (and so the memory's)."""
    moves = nmpc_moves(nmpc_block_samples(nm, Ts), H)
    if moves > MAX_NMPC_MOVES:
        raise Invalid("nmpc.blocks", f"give {moves} moves over the horizon of {H} samples; at most {MAX_NMPC_MOVES} (the dense "
                      "condensed QP of every sample grows as moves^2; use longer blocks, e.g. the default "
                      "1, 1, 2, 2, 4, 4, ...)", f"{len(nm.blocks)} blocks")




SECTIONS: dict[str, type[Section]] = {
    "plant": PlantParams,
    "actuator": ActuatorParams,
    "reference": ReferenceParams,
    "disturbance": DisturbanceParams,
    "simulation": SimulationParams,
    "mpc": MPCParams,
    "smc": SMCParams,
    "hybrid": HybridParams,
    "pid": PIDParams,
    "open_loop": OpenLoopParams,
    "specs": SpecsParams,
    "model": ModelParams,
    "uncertainty": UncertaintyParams,
    "observer": ObserverParams,
    "nmpc": NMPCParams,
    "dsmc": DSMCParams,
    "implementation": ImplementationParams,
}
TOP_LEVEL = ("name", "description")
#: Sections whose keys are all optional; dumped only when some key is set.
OPTIONAL_SECTIONS = ("model", "uncertainty")
#: What two scenarios are compared on: everything but where they were read from.
_COMPARED = (*TOP_LEVEL, *SECTIONS)


class Scenario(Record):
    """One closed-loop experiment; every section is a frozen :class:`Section`.

    Built (and validated: every key, then the rules that tie the sections together) by
    :func:`scenario_from_dict` from a file, or directly in code; ``source`` and ``base_dir`` say where it
    was read from (the csv files are relative to ``base_dir``) and take no part in ``==``.
    """

    name: Text = Field("unnamed", description="scenario name shown in every output")
    description: Text = Field("", description="one line shown in the report")
    plant: PlantParams = PlantParams()
    actuator: ActuatorParams = ActuatorParams()
    reference: ReferenceParams = ReferenceParams()
    disturbance: DisturbanceParams = DisturbanceParams()
    simulation: SimulationParams = SimulationParams()
    mpc: MPCParams = MPCParams()
    smc: SMCParams = SMCParams()
    hybrid: HybridParams = HybridParams()
    pid: PIDParams = PIDParams()
    open_loop: OpenLoopParams = OpenLoopParams()
    specs: SpecsParams = SpecsParams()
    model: ModelParams = ModelParams()
    uncertainty: UncertaintyParams = UncertaintyParams()
    observer: ObserverParams = ObserverParams()
    nmpc: NMPCParams = NMPCParams()
    dsmc: DSMCParams = DSMCParams()
    implementation: ImplementationParams = ImplementationParams()
    source: str = Field("<defaults>", exclude=True)
    base_dir: str = Field(".", exclude=True)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Scenario):
            return NotImplemented
        return all(getattr(self, n) == getattr(other, n) for n in _COMPARED)

    def __hash__(self) -> int:
        return hash(tuple(getattr(self, n) for n in _COMPARED))

    @model_validator(mode="after")
    def _rules(self):
        _cross_checks(self)
        return self

    @property
    def model_plant(self) -> PlantParams:
        """The motor the controllers and the design analysis believe in.

        ``plant`` is the truth the simulation integrates; controllers (the MPC's
        prediction, the SMC's model of ṡ) and the analysis of the designed loop
        read this instead: the ``[model]`` keys that are set, the plant's value
        for the others (so with an empty ``[model]`` it is the plant itself).
        """
        set_keys = model_keys(self.model)
        return self.plant.model_copy(update=set_keys) if set_keys else self.plant

    @property
    def n_steps(self) -> int:
        """N = T/Ts, the number of samples k = 0..N-1."""
        return int(round(self.simulation.T / self.simulation.Ts))

    def with_updates(self, **sections: Mapping[str, Any]) -> "Scenario":
        """A copy with the given section fields replaced (no re-validation)."""
        return self.model_copy(update={name: getattr(self, name).model_copy(update=vals)
                                       for name, vals in sections.items()})


def model_keys(model: Section) -> dict[str, float]:
    """The ``[model]`` keys that are set (the others are the plant's)."""
    return {name: v for name, v in model.__dict__.items() if v is not None}


def _cross_checks(sc: Scenario) -> None:
    """The rules that tie sections together (each section's own rules are its validators)."""
    sim, mpc, smc = sc.simulation, sc.mpc, sc.smc
    speed = sc.reference.quantity == "speed"
    # output tracking weighs the tracked quantity's own row; state tracking in speed mode leaves θ out
    tracked = (mpc.Q[1:2] if speed else mpc.Q[:1]) if mpc.tracking == "output" else (mpc.Q[1:] if speed else mpc.Q)
    if not any(q > 0 for q in tracked):
        used = {("output", False): "Q[0] only", ("output", True): "Q[1] only (speed mode)",
                ("state", True): "Q[1] and Q[2] (speed mode)"}.get((mpc.tracking, speed))
        raise Invalid("mpc.Q", f"weights nothing that mpc.tracking = {mpc.tracking!r} tracks"
                      + (f" ({mpc.tracking} tracking uses {used})" if used else ""), list(mpc.Q))
    if speed and smc.surface == "paper-literal":
        raise Invalid("smc.surface", "the paper's literal surface (with the current) is defined for position "
                      "tracking only; speed mode uses 'error-derivatives' (s = lambda1 e + lambda2 e')", smc.surface)
    imp = sc.implementation
    if imp.voltage_lsb != 0 and not 1e-12 * sc.actuator.u_max <= imp.voltage_lsb <= sc.actuator.u_max:
        raise Invalid("implementation.voltage_lsb",
                      f"must be 0 (ideal) or between 1e-12 u_max and u_max = {sc.actuator.u_max:g} V", imp.voltage_lsb)
    _uncertainty_checks(sc)
    nm = sc.nmpc
    if nm.block_unit == "seconds" and any(not v / sim.Ts >= 0.5 for v in nm.blocks):
        raise Invalid("nmpc.blocks", f"with nmpc.block_unit = \"seconds\" every block must be at least "
                      f"{sim.Ts / 2:g} s (half a sample of simulation.Ts = {sim.Ts:g}; max(1, round(b / Ts)) "
                      "samples; a block past the horizon is cut at it)", list(nm.blocks))
    horizon = nm.horizon / sim.Ts
    if not horizon <= 100_000 or round(horizon) < 1:  # (> 1e5 first: round(inf) raised OverflowError)
        raise Invalid("nmpc.horizon", f"must span 1 to 100000 samples of simulation.Ts = {sim.Ts:g}", nm.horizon)
    _nmpc_size_checks(nm, round(horizon), sim.Ts)
    rate = plant_rate_bound(sc.plant)
    if not math.isfinite(rate) or rate * sim.Ts > MAX_RATE_PER_SAMPLE:
        raise Invalid("plant", f"the motor's fastest rate (about {rate:.3g} 1/s from J, b, K, R, L and the "
                      f"friction) times Ts = {sim.Ts:g} is {rate * sim.Ts:.3g} per sample; at most "
                      f"{MAX_RATE_PER_SAMPLE:.0e}: the models' arithmetic would overflow", None)
    set_keys = model_keys(sc.model)
    if set_keys:  # the controllers' and the analysis' motor: the same guard as the plant's
        rate = plant_rate_bound(sc.model_plant)
        if not math.isfinite(rate) or rate * sim.Ts > MAX_RATE_PER_SAMPLE:
            raise Invalid("model", f"the believed motor's fastest rate (about {rate:.3g} 1/s from J, b, K, R, L "
                          f"and the friction, unset keys taken from [plant]) times Ts = {sim.Ts:g} is "
                          f"{rate * sim.Ts:.3g} per sample; at most {MAX_RATE_PER_SAMPLE:.0e}: the controllers' "
                          "arithmetic would overflow", set_keys)
    if sim.integrator == "rk4" and sim.substeps * (sim.T / sim.Ts) > MAX_RK4_STEPS:
        raise Invalid("simulation.substeps", f"{sim.substeps} RK4 sub-steps x {sim.T / sim.Ts:.6g} samples exceeds "
                      f"the work budget of {MAX_RK4_STEPS:.0e} sub-steps per run", sim.substeps)
    # the files last (a file's own problems are InputErrors of their own, naming the file)
    ol, ref = sc.open_loop, sc.reference
    if ol.kind == "csv":
        load_reference_csv(Path(sc.base_dir) / ol.file, source=sc.source, key="open_loop.file", columns="t, u")
    if ref.kind == "csv":
        load_reference_csv(Path(sc.base_dir) / ref.file, source=sc.source)


def uncertainty_nominal(sc: Scenario, name: str) -> float:
    """The nominal value of an ``[uncertainty]`` parameter: the plant's (or the disturbance amplitude)."""
    if name == "disturbance_amplitude":
        return sc.disturbance.amplitude
    if name.startswith("implementation."):
        return float(getattr(sc.implementation, name.split(".", 1)[1]))
    if name == "disturbance_offset":
        return sc.disturbance.offset
    return getattr(sc.plant, name)


def _uncertainty_checks(sc: Scenario) -> None:
    """Every sample an ``[uncertainty]`` entry can give must be a value ``[plant]`` accepts."""
    plant_bounds = {name: bounds_of(f.metadata) for name, f in PlantParams.model_fields.items()}
    for name, unc in sc.uncertainty.entries().items():
        lo, hi = unc.bounds(uncertainty_nominal(sc, name))
        if hi <= lo:
            raise Invalid(f"uncertainty.{name}",
                          f"gives an empty range around the nominal value {uncertainty_nominal(sc, name):g}",
                          unc.to_toml())
        bound = plant_bounds.get(name)
        if bound is None:
            continue
        if bound.gt is not None and not lo > bound.gt:
            raise Invalid(f"uncertainty.{name}", f"reaches {lo:g}; plant.{name} must stay > {bound.gt:g}",
                          unc.to_toml())
        if bound.ge is not None and not lo >= bound.ge:
            raise Invalid(f"uncertainty.{name}", f"reaches {lo:g}; plant.{name} must stay >= {bound.ge:g}",
                          unc.to_toml())
    # the plant's overflow guard (plant_rate_bound, as for [plant]) at the fastest corner of the box: the rate
    # grows with b, K, R and the friction, and falls with J and L; each entry alone, then all together
    entries = {n: u for n, u in sc.uncertainty.entries().items() if n in plant_bounds}
    fastest = {n: u.bounds(uncertainty_nominal(sc, n))[0 if n in ("J", "L") else 1] for n, u in entries.items()}
    for names in [[n] for n in fastest] + ([list(fastest)] if len(fastest) > 1 else []):
        rate = plant_rate_bound(sc.plant.model_copy(update={n: fastest[n] for n in names}))
        if not math.isfinite(rate) or rate * sc.simulation.Ts > MAX_RATE_PER_SAMPLE:
            key = f"uncertainty.{names[0]}" if len(names) == 1 else "uncertainty"
            value = entries[names[0]].to_toml() if len(names) == 1 else None
            raise Invalid(key, f"reaches a motor whose fastest rate (about {rate:.3g} 1/s at "
                          + ", ".join(f"{n} = {fastest[n]:g}" for n in names)
                          + f") times Ts = {sc.simulation.Ts:g} exceeds {MAX_RATE_PER_SAMPLE:.0e} per sample: "
                          "the models' arithmetic would overflow", value)


# ---------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------


def section_keys(section: str) -> list[str]:
    """The TOML keys of a section, in file order."""
    return [f.alias or name for name, f in SECTIONS[section].model_fields.items()]


def field_name(cls: type[Section], toml_key: str) -> str:
    """The attribute of a section's TOML key (``lambda``: ``lam``); KeyError when the section has none."""
    for name, f in cls.model_fields.items():
        if (f.alias or name) == toml_key:
            return name
    raise KeyError(toml_key)


_BOUND_REASONS = {"greater_than": ("gt", ">"), "greater_than_equal": ("ge", ">="), "less_than_equal": ("le", "<="),
                  "less_than": ("lt", "<")}


def _input_error(exc: ValidationError, data: Mapping[str, Any], source: str) -> InputError:
    """The one-line error of a scenario's ``ValidationError``: its first error in the file's order, with the
    dotted key of its location and the value as written."""
    errors = exc.errors(include_url=False)
    order = list(data)

    def rank(err):  # the error of the key that comes first in the file (the order the loader always reported)
        loc = err["loc"]
        top = order.index(loc[0]) if loc and loc[0] in order else len(order)
        inner = data.get(loc[0]) if loc else None
        sub = list(inner).index(loc[1]) if len(loc) > 1 and isinstance(inner, Mapping) and loc[1] in inner else 0
        return top, sub

    err = min(errors, key=rank)
    loc, ctx, kind = err["loc"], err.get("ctx") or {}, err["type"]
    rule = ctx.get("error") if kind == "value_error" else None
    if isinstance(rule, Invalid) and rule.key:  # a rule's key, relative to where it was raised
        loc = (*loc, *rule.key.split("."))
    parts = [p for p in loc if isinstance(p, str)]
    written: Any = data  # the value as written, found along the location (a list's item: the whole list)
    for p in loc:
        if isinstance(p, int):
            written = written if isinstance(written, (list, tuple)) else [written]
            break
        written = written.get(p) if isinstance(written, Mapping) else None
    if isinstance(rule, Invalid):
        return InputError(source, ".".join(parts), rule.value if rule.has_value else written, rule.reason)
    if kind == "extra_forbidden" and len(parts) == 1:
        table = isinstance(written, Mapping)
        return InputError(source, parts[0], None if table else written,
                          ("unknown section" if table else "unknown key") + _suggest(parts[0], [*SECTIONS, *TOP_LEVEL]))
    if kind == "extra_forbidden":
        return InputError(source, ".".join(parts), written, "unknown key" + _suggest(parts[-1], section_keys(parts[0])))
    if kind in ("model_type", "model_attributes_type"):
        return InputError(source, ".".join(parts), written, "must be a [section] table")
    shown = written if any(isinstance(p, int) for p in loc) else err["input"]
    if kind in _BOUND_REASONS:
        name, op = _BOUND_REASONS[kind]
        return InputError(source, ".".join(parts), shown, f"must be {op} {ctx[name]:g}")
    if kind == "finite_number":
        return InputError(source, ".".join(parts), shown, "must be a finite number")
    return InputError(source, ".".join(parts) or None, shown, err["msg"])


def scenario_from_dict(data: Mapping[str, Any], source: str = "<dict>", base_dir: str = ".") -> Scenario:
    """Validate a parsed TOML mapping into a :class:`Scenario`.

    Raises
    ------
    InputError
        On an unknown section or key, a wrong type, an out-of-range value,
        NaN/inf, or a violated cross-field rule.
    """
    data = dict(data)
    unc = data.get("uncertainty")
    if isinstance(unc, Mapping) and isinstance(unc.get("implementation"), Mapping) \
            and not ({"rel", "low", "high", "rel_std", "values"} & set(unc["implementation"])):
        # the dotted keys implementation.delay_samples = {..} of a TOML file arrive as a nested table
        data["uncertainty"] = {**{k: v for k, v in unc.items() if k != "implementation"},
                               **{f"implementation.{k}": v for k, v in unc["implementation"].items()}}
    for name in ("source", "base_dir"):  # fields of the record, not keys of a file
        if name in data:
            table = isinstance(data[name], Mapping)
            raise InputError(source, name, None if table else data[name],
                             ("unknown section" if table else "unknown key") + _suggest(name, [*SECTIONS, *TOP_LEVEL]))
    try:
        sc = Scenario.model_validate({**data, "source": source, "base_dir": base_dir})
    except ValidationError as exc:
        raise _input_error(exc, data, source) from None
    if sc.reference.file:
        # resolved (after the checks, whose messages show the path as written), so a dumped
        # scenario such as a run folder's scenario.toml loads from anywhere
        resolved = str((Path(base_dir) / sc.reference.file).resolve())
        sc = sc.with_updates(reference={"file": resolved})
    return sc


def parse_override(text: str) -> tuple[str, str, Any]:
    """Split ``section.key=value`` and parse the value as TOML (else a bare string)."""
    if "=" not in text:
        raise InputError("--set", text, None, "expected section.key=value")
    dotted, _, raw = text.partition("=")
    dotted = dotted.strip()
    raw = raw.strip()
    nested = dotted.startswith("uncertainty.implementation.") and dotted.count(".") == 2
    if (dotted.count(".") != 1 and not nested) or not all(dotted.split(".")):
        raise InputError("--set", dotted, raw, "expected section.key=value")
    if raw == "":
        raise InputError("--set", dotted, raw, "missing value")
    section, key = dotted.split(".", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    except ValueError:  # an integer beyond Python's int-string limit (4300 digits): no key takes one
        raise InputError("--set", dotted, raw, _HUGE_INT) from None
    except RecursionError:  # [[[[...]]]]: tomllib recurses once per level
        raise InputError("--set", dotted, raw[:40] + ("..." if len(raw) > 40 else ""),
                         "nested too deeply; a value is a number, a string or a flat list") from None
    return section, key, value


def apply_overrides(data: dict[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """Return a copy of a raw scenario mapping with ``--set`` overrides applied."""
    out = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in data.items()}
    for text in overrides:
        section, key, value = parse_override(text)
        if section not in SECTIONS:
            raise InputError("--set", f"{section}.{key}", value, "unknown section" + _suggest(section, SECTIONS))
        if key not in section_keys(section):
            raise InputError("--set", f"{section}.{key}", value, "unknown key" + _suggest(key, section_keys(section)))
        if (section, key) == ("reference", "file") and isinstance(value, str) and value and "\0" not in value:
            value = str(Path.cwd() / value)  # a path typed on the command line is relative to where it is typed
        out.setdefault(section, {})[key] = value
    return out


def read_scenario_file(path: Path) -> dict[str, Any]:
    """Parse a TOML scenario file, reporting syntax errors in one line."""
    try:
        text = read_text_limited(path, MAX_SCENARIO_BYTES)
    except FileNotFoundError:
        raise InputError(str(path), None, None, "scenario file not found") from None
    except IsADirectoryError:
        raise InputError(str(path), None, None, "is a folder, not a scenario file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(str(path), None, None, f"cannot read: {exc}") from None
    except ValueError as exc:  # too large
        raise InputError(str(path), None, None, str(exc)) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(str(path), None, None, f"TOML syntax error: {exc}") from None
    except ValueError:  # tomllib's int(): an integer beyond Python's int-string limit (4300 digits)
        raise InputError(str(path), *_huge_int_key(text), _HUGE_INT) from None
    except RecursionError:
        raise InputError(str(path), None, None, "TOML nested too deeply") from None


_HUGE_INT = "an integer with thousands of digits; no key takes one (write a number in range, e.g. 1e3)"


def _huge_int_key(text: str) -> tuple[str | None, object]:
    """(``line N: key``, None) of the first integer literal with thousands of digits in a TOML text."""
    import re

    match = re.search(r"[0-9_]{1000,}", text)
    if match is None:
        return None, None
    line_no = text.count("\n", 0, match.start()) + 1
    line = text.splitlines()[line_no - 1] if text.splitlines() else ""
    key = line.partition("=")[0].strip() if "=" in line else ""
    return (f"line {line_no}: {key}" if key and len(key) < 80 else f"line {line_no}"), None




def resolve_scenario_path(name_or_path: str) -> Path:
    """A bundled scenario name (``paper``) or a path to a TOML file."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.is_file() or "/" in name_or_path or "\\" in name_or_path:
        return p
    # a bare name: an existing *file* of that name wins; a folder of that name (say ./paper/,
    # a run saved with --out paper) does not hide the bundled scenario
    bundled = bundled_scenario_path(name_or_path)
    if bundled is None and p.exists():
        return p  # a folder: read_scenario_file says it is not a scenario file
    if bundled is None:
        raise InputError(
            name_or_path, None, None,
            "no such scenario file or bundled scenario (bundled: " + ", ".join(bundled_scenario_names()) + ")"
            + _suggest(name_or_path, bundled_scenario_names()),
        )
    return bundled


def load_scenario(name_or_path: str = "paper", overrides: Iterable[str] = ()) -> Scenario:
    """Load a bundled or on-disk scenario, apply ``--set`` overrides, validate.

    Parameters
    ----------
    name_or_path : str
        ``paper``, ``authority`` (bundled) or a path to a TOML file.
    overrides : iterable of str
        ``section.key=value`` strings.

    Returns
    -------
    Scenario
    """
    path = resolve_scenario_path(name_or_path)
    data = read_scenario_file(path)
    overrides = list(overrides)
    data = apply_overrides(data, overrides)
    source = str(path) + (" (with --set)" if overrides else "")
    sc = scenario_from_dict(data, source=source, base_dir=str(path.parent))
    if sc.name == "unnamed":
        sc = sc.model_copy(update={"name": path.stem})
    return sc


# ---------------------------------------------------------------------------
# Dumping
# ---------------------------------------------------------------------------


def _toml_value(v: Any) -> str:
    """One value as a one-line TOML literal (the schema's defaults); arrays stay on one line.

    Scalars are formatted by ``tomli_w`` (the writer of :func:`dump_scenario`), so
    the two never disagree on a float's digits or a string's escapes.
    """
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, Mapping):
        raise TypeError(type(v))
    return tomli_w.dumps({"v": v})[len("v = "):-1]


def _dump_value(v: Any) -> Any:
    if isinstance(v, tuple):
        return list(v)
    if isinstance(v, Uncertain):
        return v.to_toml()
    return v


def scenario_to_dict(sc: Scenario) -> dict[str, Any]:
    """Plain mapping with TOML key names (``lambda``), lists for tuples.

    ``[model]`` holds only the keys set explicitly (the others are the plant's),
    ``[uncertainty]`` only the uncertain parameters, as inline tables.
    """
    out: dict[str, Any] = {"name": sc.name, "description": sc.description}
    for name in SECTIONS:
        sec = getattr(sc, name)
        # [model] and [uncertainty]: only the keys that are set (unset = the plant's value / no uncertainty)
        out[name] = {f.alias or key: _dump_value(getattr(sec, key))
                     for key, f in type(sec).model_fields.items() if getattr(sec, key) is not None}
    return out


def dump_scenario(sc: Scenario) -> str:
    """The fully resolved scenario as TOML (written by ``tomli_w``); ``load`` of it gives an equal scenario.

    An empty ``[model]`` (= the plant) or ``[uncertainty]``, and a default ``[implementation]``, is left out; the
    uncertain parameters are written as sub-tables (``[uncertainty.K]``).
    """
    d = scenario_to_dict(sc)
    for name in OPTIONAL_SECTIONS:
        if not d[name]:
            del d[name]
    if sc.implementation == ImplementationParams():  # the ideal loop: written only when some key is set
        del d["implementation"]
    return tomli_w.dumps(d)


def readings(sc: Scenario) -> dict[str, str]:
    """The readings of the paper this scenario runs (paper-notes items 1-5, 7)."""
    return {
        "smc.surface": sc.smc.surface,
        "smc.adaptation": sc.smc.adaptation,
        "mpc.tracking": sc.mpc.tracking,
        "mpc.linearization": sc.mpc.linearization,
        "mpc.solver": sc.mpc.solver,
        "simulation.integrator": sc.simulation.integrator,
        "pid.anti_windup": sc.pid.anti_windup,
        "pid.derivative_filter": f"{sc.pid.derivative_filter:g}",
        # only when it is not the paper's position tracking, so position runs record what they always did
        **({"reference.quantity": sc.reference.quantity} if sc.reference.quantity != "position" else {}),
    }
