"""Scenarios: frozen, validated descriptions of one closed-loop experiment.

A scenario is a TOML file with the sections ``plant``, ``actuator``,
``reference``, ``disturbance``, ``simulation``, ``mpc``, ``smc``, ``hybrid``,
``pid``, ``open_loop`` and ``specs`` (see ``scenarios/paper.toml`` for every key, its meaning and the
reading of the paper it encodes). Sections and keys left out take the paper's
values. Every key is validated (type, range, cross-field rules); any problem is
an :class:`~mpcsmc_cli.errors.InputError` naming the file, key and value.

Overrides ``section.key=value`` are applied before validation; the value is
parsed as TOML (``mpc.Q=[100,10,1]``), and a bare word that is not TOML is taken
as a string (``mpc.tracking=output``).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

from mpcsmc_cli.errors import InputError
from mpcsmc_cli.resources import bundled_scenario_names, bundled_scenario_path

# ---------------------------------------------------------------------------
# Field specifications
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Spec:
    """How one TOML key is checked.

    kind: ``float``, ``int``, ``str``, ``bool`` or ``floats`` (a list of floats).
    """

    kind: str
    gt: float | None = None
    ge: float | None = None
    le: float | None = None
    choices: tuple[str, ...] | None = None
    length: int | None = None
    doc: str = ""


def _f(default, doc="", **kw):
    return field(default=default, metadata={"spec": Spec("float", doc=doc, **kw)})


def _i(default, doc="", **kw):
    return field(default=default, metadata={"spec": Spec("int", doc=doc, **kw)})


def _s(default, choices=None, doc=""):
    return field(default=default, metadata={"spec": Spec("str", choices=choices, doc=doc)})


def _v(default, doc="", **kw):
    return field(default=tuple(default), metadata={"spec": Spec("floats", doc=doc, **kw)})


@dataclass(frozen=True)
class PlantParams:
    """DC motor: θ̇ = ω, ω̇ = (K i − b ω − f_nl(ω) + d)/J, i̇ = (u − R i − K ω)/L."""

    J: float = _f(0.01, "inertia [kg m^2]", gt=0)
    b: float = _f(0.1, "viscous friction [N m s]", ge=0)
    K: float = _f(0.01, "torque / back-EMF constant [N m/A]", gt=0)
    R: float = _f(1.0, "armature resistance [ohm]", gt=0)
    L: float = _f(0.5, "armature inductance [H]", gt=0)
    friction_coulomb: float = _f(0.2, "f_nl(v) = friction_coulomb tanh(friction_slope v) [N m]", ge=0)
    friction_slope: float = _f(5.0, "tanh slope of the friction [s/rad]", ge=0)


@dataclass(frozen=True)
class ActuatorParams:
    u_max: float = _f(24.0, "voltage limit |u| <= u_max [V]", gt=0)


@dataclass(frozen=True)
class ReferenceParams:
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

    kind: str = _s("sines", ("sines", "step", "csv", "ramp", "trapezoid"), "reference signal kind")
    amplitudes: tuple[float, ...] = _v((10.0, 5.0), "sines: amplitudes [rad, or rad/s in speed mode]")
    frequencies: tuple[float, ...] = _v((0.5, 1.2), "sines: angular frequencies [rad/s]", ge=0)
    step_value: float = _f(1.0, "step: value from step_time on (0 before) [rad, or rad/s in speed mode]")
    step_time: float = _f(0.0, "step: time of the step [s]", ge=0)
    file: str = _s("", None, "csv: file with columns t, r (relative to the scenario file)")
    quantity: str = _s("position", ("position", "speed"),
                       "tracked quantity: position (e = r - theta [rad]) or speed (e = r - omega [rad/s])")
    ramp_slope: float = _f(1.0, "ramp: slope of r after ramp_time [rad/s, or rad/s^2 in speed mode]")
    ramp_time: float = _f(0.0, "ramp: time the ramp starts (r = 0 before) [s]", ge=0)
    move_distance: float = _f(1.0, "trapezoid: signed distance of the move [rad]; in speed mode r = its speed [rad/s]")
    move_speed: float = _f(1.0, "trapezoid: cruise speed |theta'| of the move [rad/s]", gt=0)
    move_accel: float = _f(1.0, "trapezoid: acceleration and deceleration |theta''| [rad/s^2]", gt=0)
    move_time: float = _f(0.0, "trapezoid: time the move starts (at rest before) [s]", ge=0)


@dataclass(frozen=True)
class OpenLoopParams:
    """The ``open-loop`` controller: u = 0 before ``step_time``, sat(u) from it on (a voltage step)."""

    u: float = _f(0.0, "open-loop voltage from step_time on (0: the unpowered motor) [V]")
    step_time: float = _f(0.0, "time the open-loop voltage is applied [s]", ge=0)


@dataclass(frozen=True)
class SpecsParams:
    """Design specifications, checked by ``analyze`` and ``compare``; a key left out is not checked.

    settling_time, overshoot and steady_state_error read the ``step`` block of
    the metrics (:func:`mpcsmc_cli.metrics.step_metrics`), so they apply to step
    experiments; ISE and peak_u apply to every run.
    """

    settling_time: float | None = _f(None, "2 % settling time from the step instant must be below this [s]", gt=0)
    overshoot: float | None = _f(None, "overshoot must be below this [% of the final value]", ge=0)
    steady_state_error: float | None = _f(
        None, "|r - y| at the end of the run must be below this [rad, or rad/s in speed mode]", ge=0)
    ISE: float | None = _f(None, "ISE must be below this [rad^2 s, or (rad/s)^2 s in speed mode]", ge=0)
    peak_u: float | None = _f(None, "peak |u| must be below this [V]", gt=0)


@dataclass(frozen=True)
class DisturbanceParams:
    """d(t) = amplitude sin(frequency t) + noise_std n_k, n_k ~ N(0,1) fresh every Ts, held."""

    amplitude: float = _f(0.5, "torque disturbance amplitude [N m]")
    frequency: float = _f(3.0, "disturbance angular frequency [rad/s]", ge=0)
    noise_std: float = _f(0.3, "standard deviation of the held noise [N m]", ge=0)
    seed: int = _i(0, "seed of the noise generator [1]", ge=0)


@dataclass(frozen=True)
class SimulationParams:
    Ts: float = _f(0.01, "sample time [s]", gt=0)
    T: float = _f(10.0, "duration [s]; N = T/Ts samples", gt=0)
    integrator: str = _s("euler", ("euler", "rk4"), "plant integrator")
    substeps: int = _i(10, "rk4 sub-steps per sample [1]", ge=1)
    x0: tuple[float, ...] = _v((0.0, 0.0, 0.0), "initial state theta, omega, i [rad, rad/s, A]", length=3)
    divergence_bound: float = _f(1e6, "stop when any |state| exceeds this [rad, rad/s, A]", gt=0)


@dataclass(frozen=True)
class MPCParams:
    Np: int = _i(20, "prediction horizon [samples]", ge=1, le=10_000)
    Nc: int = _i(10, "control horizon (moves); the last is held to Np [samples]", ge=1)
    Q: tuple[float, ...] = _v((100.0, 10.0, 1.0), "diagonal weight of the theta, omega, i errors [1/rad^2, s^2/rad^2, 1/A^2]", length=3, ge=0)
    R: float = _f(0.1, "weight of u^2 [1/V^2]", gt=0)
    tracking: str = _s("state", ("output", "state"), "what the cost tracks (paper-notes item 3)")
    linearization: str = _s("online", ("online", "constant"), "prediction model (paper-notes item 4)")
    solver: str = _s("fast", ("fast", "cvxpy"), "fast condensed QP or the plain CVXPY+Clarabel solve")
    fail_every: int = _i(0, "fault injection: every n-th solve is declared failed (0: never) [solves]", ge=0)


@dataclass(frozen=True)
class SMCParams:
    lam: tuple[float, ...] = field(
        default=(5.0, 3.0, 1.0),
        metadata={"spec": Spec("floats", length=3, doc="surface coefficients lambda1, lambda2, lambda3 of e, its first and second derivative [1, s, s^2]"), "toml": "lambda"},
    )
    eta: float = _f(0.5, "boundary layer width, in the unit of s [rad]", gt=0)
    gamma: float = _f(2.5, "adaptation rate: k' = gamma |s| [V/(rad s)]", gt=0)
    k0: float = _f(15.0, "initial gain k(0) [V]", ge=0)
    k_max: float = _f(50.0, "gain limit [V]", gt=0)
    k_star: float = _f(50.0, "ideal gain k* of the Lyapunov candidate [V]", ge=0)
    surface: str = _s(
        "error-derivatives", ("error-derivatives", "paper-literal"), "sliding surface (paper-notes item 1)"
    )
    adaptation: str = _s("integral", ("integral", "sigma"), "gain law (paper-notes item 2)")
    sigma: float = _f(1.0, "sigma-modification leak rate [1/s] (adaptation = 'sigma')", ge=0)


@dataclass(frozen=True)
class HybridParams:
    alpha: float = _f(0.7, "u = sat(alpha u_MPC + (1 - alpha) u_SMC) [1]", ge=0, le=1)


@dataclass(frozen=True)
class PIDParams:
    kp: float = _f(50.0, "proportional gain [V/rad]")
    ki: float = _f(20.0, "integral gain [V/(rad s)]")
    kd: float = _f(5.0, "derivative gain [V s/rad]")
    anti_windup: str = _s("none", ("none", "clamp"), "integrator anti-windup")
    derivative_filter: float = _f(0.0, "derivative filter time constant [s] (0: none)", ge=0)


SECTIONS: dict[str, type] = {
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
}
TOP_LEVEL = ("name", "description")


@dataclass(frozen=True)
class Scenario:
    """One closed-loop experiment; every section is a frozen dataclass."""

    name: str = "unnamed"
    description: str = ""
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
    source: str = field(default="<defaults>", compare=False)
    base_dir: str = field(default=".", compare=False)

    @property
    def model_plant(self) -> PlantParams:
        """The motor the controllers and the design analysis believe in.

        ``plant`` is the truth the simulation integrates; controllers (the MPC's
        prediction, the SMC's model of ṡ) and the analysis of the designed loop
        read this instead. Until a ``[model]`` section exists it is the plant.
        """
        return self.plant

    @property
    def n_steps(self) -> int:
        """N = T/Ts, the number of samples k = 0..N-1."""
        return int(round(self.simulation.T / self.simulation.Ts))

    def with_updates(self, **sections: Mapping[str, Any]) -> "Scenario":
        """A copy with the given section fields replaced (no re-validation)."""
        changes = {name: dataclasses.replace(getattr(self, name), **vals) for name, vals in sections.items()}
        return dataclasses.replace(self, **changes)


# ---------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------


def _toml_key(f: dataclasses.Field) -> str:
    return f.metadata.get("toml", f.name)


def section_keys(section: str) -> list[str]:
    """The TOML keys of a section, in file order."""
    return [_toml_key(f) for f in dataclasses.fields(SECTIONS[section])]


def _suggest(word: str, options: Iterable[str]) -> str:
    close = difflib.get_close_matches(word, list(options), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_value(src: str, key: str, value: Any, spec: Spec) -> Any:
    def bad(reason: str):
        raise InputError(src, key, value, reason)

    def check_range(x: float):
        if not math.isfinite(x):
            bad("must be a finite number")
        if spec.gt is not None and not x > spec.gt:
            bad(f"must be > {spec.gt:g}")
        if spec.ge is not None and not x >= spec.ge:
            bad(f"must be >= {spec.ge:g}")
        if spec.le is not None and not x <= spec.le:
            bad(f"must be <= {spec.le:g}")

    if spec.kind == "float":
        if not _is_number(value):
            bad("must be a number")
        check_range(float(value))
        return float(value)
    if spec.kind == "int":
        if isinstance(value, float) and value.is_integer() and abs(value) <= 2**53:
            value = int(value)  # 20.0 -> 20; 1e300 stays a float (and is refused, shown as written)
        if not isinstance(value, int) or isinstance(value, bool):
            bad("must be an integer")
        check_range(value)
        return int(value)
    if spec.kind == "str":
        if not isinstance(value, str):
            bad("must be a string")
        if spec.choices is not None and value not in spec.choices:
            bad("must be one of " + ", ".join(repr(c) for c in spec.choices) + _suggest(value, spec.choices))
        return value
    if spec.kind == "floats":
        if _is_number(value):
            value = [value]
        if not isinstance(value, (list, tuple)) or not all(_is_number(v) for v in value):
            bad("must be a list of numbers")
        if spec.length is not None and len(value) != spec.length:
            bad(f"must have {spec.length} elements")
        for v in value:
            check_range(float(v))
        return tuple(float(v) for v in value)
    raise AssertionError(spec.kind)


def _build_section(src: str, name: str, raw: Mapping[str, Any]) -> Any:
    cls = SECTIONS[name]
    fields = {_toml_key(f): f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in raw.items():
        if key not in fields:
            raise InputError(src, f"{name}.{key}", value, "unknown key" + _suggest(key, fields))
        f = fields[key]
        kwargs[f.name] = _check_value(src, f"{name}.{key}", value, f.metadata["spec"])
    return cls(**kwargs)


#: Most samples N = T/Ts one run may have (10^7: 28 h at the paper's Ts; ~1 GB of trajectory).
MAX_SAMPLES = 10_000_000


def _cross_checks(src: str, sc: Scenario) -> None:
    sim, mpc, smc = sc.simulation, sc.mpc, sc.smc
    if sim.T < sim.Ts:
        raise InputError(src, "simulation.T", sim.T, f"must be >= simulation.Ts = {sim.Ts:g}")
    n = sim.T / sim.Ts
    if abs(n - round(n)) > 1e-9 * max(1.0, n):
        raise InputError(src, "simulation.T", sim.T, f"T/Ts = {n:.6g} must be an integer (Ts = {sim.Ts:g})")
    if n > MAX_SAMPLES:  # beyond it the arrays alone need gigabytes (or numpy refuses the size)
        raise InputError(src, "simulation.T", sim.T,
                         f"T/Ts = {n:.6g} samples (Ts = {sim.Ts:g}); at most {MAX_SAMPLES:.0e} per run")
    if any(abs(v) > sim.divergence_bound for v in sim.x0):
        raise InputError(src, "simulation.x0", list(sim.x0),
                         f"must lie within simulation.divergence_bound = {sim.divergence_bound:g}")
    speed = sc.reference.quantity == "speed"
    # output tracking weighs the tracked quantity's own row; state tracking in speed mode leaves θ out
    tracked = (mpc.Q[1:2] if speed else mpc.Q[:1]) if mpc.tracking == "output" else (mpc.Q[1:] if speed else mpc.Q)
    if not any(q > 0 for q in tracked):
        used = {("output", False): "Q[0] only", ("output", True): "Q[1] only (speed mode)",
                ("state", True): "Q[1] and Q[2] (speed mode)"}.get((mpc.tracking, speed))
        raise InputError(src, "mpc.Q", list(mpc.Q),
                         f"weights nothing that mpc.tracking = {mpc.tracking!r} tracks"
                         + (f" ({mpc.tracking} tracking uses {used})" if used else ""))
    if speed and smc.surface == "paper-literal":
        raise InputError(src, "smc.surface", smc.surface,
                         "the paper's literal surface (with the current) is defined for position tracking only; "
                         "speed mode uses 'error-derivatives' (s = lambda1 e + lambda2 e')")
    if mpc.Nc > mpc.Np:
        raise InputError(src, "mpc.Nc", mpc.Nc, f"must be <= mpc.Np = {mpc.Np}")
    if smc.k0 > smc.k_max:
        raise InputError(src, "smc.k0", smc.k0, f"must be <= smc.k_max = {smc.k_max:g}")
    ref = sc.reference
    if ref.kind == "sines" and len(ref.amplitudes) != len(ref.frequencies):
        raise InputError(
            src, "reference.frequencies", list(ref.frequencies),
            f"needs as many entries as reference.amplitudes ({len(ref.amplitudes)})",
        )
    if "\x00" in ref.file:  # no OS path can hold it; resolving it raised ValueError (a traceback)
        raise InputError(src, "reference.file", ref.file, "must not contain a NUL character")
    if ref.kind == "csv":
        if not ref.file:
            raise InputError(src, "reference.file", ref.file, "kind = 'csv' needs a file of t, r")
        from mpcsmc_cli.reference import load_reference_csv  # validates gaps, monotonic time

        load_reference_csv(Path(sc.base_dir) / ref.file, source=src)


def scenario_from_dict(data: Mapping[str, Any], source: str = "<dict>", base_dir: str = ".") -> Scenario:
    """Validate a parsed TOML mapping into a :class:`Scenario`.

    Raises
    ------
    InputError
        On an unknown section or key, a wrong type, an out-of-range value,
        NaN/inf, or a violated cross-field rule.
    """
    sections = {}
    top = {}
    for key, value in data.items():
        if key in SECTIONS:
            if not isinstance(value, Mapping):
                raise InputError(source, key, value, "must be a [section] table")
            sections[key] = _build_section(source, key, value)
        elif key in TOP_LEVEL:
            if not isinstance(value, str):
                raise InputError(source, key, value, "must be a string")
            top[key] = value
        else:
            what = "unknown section" if isinstance(value, Mapping) else "unknown key"
            raise InputError(source, key, None if isinstance(value, Mapping) else value,
                             what + _suggest(key, [*SECTIONS, *TOP_LEVEL]))
    sc = Scenario(**top, **sections, source=source, base_dir=base_dir)
    _cross_checks(source, sc)
    if sc.reference.file:
        # resolved (after the checks, whose messages show the path as written), so a dumped
        # scenario such as a run folder's scenario.toml loads from anywhere
        resolved = str((Path(base_dir) / sc.reference.file).resolve())
        sc = dataclasses.replace(sc, reference=dataclasses.replace(sc.reference, file=resolved))
    return sc


def parse_override(text: str) -> tuple[str, str, Any]:
    """Split ``section.key=value`` and parse the value as TOML (else a bare string)."""
    if "=" not in text:
        raise InputError("--set", text, None, "expected section.key=value")
    dotted, _, raw = text.partition("=")
    dotted = dotted.strip()
    raw = raw.strip()
    if dotted.count(".") != 1 or not all(dotted.split(".")):
        raise InputError("--set", dotted, raw, "expected section.key=value")
    if raw == "":
        raise InputError("--set", dotted, raw, "missing value")
    section, key = dotted.split(".")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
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
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(str(path), None, None, "scenario file not found") from None
    except IsADirectoryError:
        raise InputError(str(path), None, None, "is a folder, not a scenario file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(str(path), None, None, f"cannot read: {exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(str(path), None, None, f"TOML syntax error: {exc}") from None


def resolve_scenario_path(name_or_path: str) -> Path:
    """A bundled scenario name (``paper``) or a path to a TOML file."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists() or "/" in name_or_path or "\\" in name_or_path:
        return p
    bundled = bundled_scenario_path(name_or_path)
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
        sc = dataclasses.replace(sc, name=path.stem)
    return sc


# ---------------------------------------------------------------------------
# Dumping
# ---------------------------------------------------------------------------


# TOML basic strings: backslash, quote and control characters must be escaped
_TOML_ESCAPES = {"\\": "\\\\", '"': '\\"', "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return '"' + "".join(_TOML_ESCAPES.get(ch) or (f"\\u{ord(ch):04x}" if ord(ch) < 0x20 or ord(ch) == 0x7F else ch)
                             for ch in v) + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(type(v))


def scenario_to_dict(sc: Scenario) -> dict[str, Any]:
    """Plain mapping with TOML key names (``lambda``), lists for tuples."""
    out: dict[str, Any] = {"name": sc.name, "description": sc.description}
    for name in SECTIONS:
        sec = getattr(sc, name)
        out[name] = {
            _toml_key(f): (list(getattr(sec, f.name)) if isinstance(getattr(sec, f.name), tuple) else getattr(sec, f.name))
            for f in dataclasses.fields(sec)
            if getattr(sec, f.name) is not None  # an unset optional key ([specs]): TOML has no null
        }
    return out


def dump_scenario(sc: Scenario) -> str:
    """The fully resolved scenario as TOML; ``load`` of it gives an equal scenario."""
    d = scenario_to_dict(sc)
    lines = [f"name = {_toml_value(d['name'])}", f"description = {_toml_value(d['description'])}"]
    for name in SECTIONS:
        lines.append("")
        lines.append(f"[{name}]")
        for k, v in d[name].items():
            lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"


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
