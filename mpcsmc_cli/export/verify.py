"""The exported C in the scenario's closed loop against the Python controller, and its cost.

:func:`verify` compiles an export folder (the system C compiler), loads it with ctypes
(:class:`~mpcsmc_cli.export.load.CompiledController`), runs :func:`mpcsmc_cli.simulation.simulate` with it
(mpcsmc's plant, the scenario's noise and seed) and with the Python controller, and compares the voltages
and every metric. The cost: instructions per step counted by callgrind on a replay of the run's inputs,
the object's text/data/bss bytes, its stack, and with ``[implementation] target_mhz`` (and ``ipc``) the
verdict whether the worst step fits the sample period.
"""

from __future__ import annotations

import json
import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from mpcsmc_cli.errors import InputError
from mpcsmc_cli.export.render import ExportSpec
from mpcsmc_cli.record import Record

EXPORT_FILE = "export.json"
SCENARIO_FILE = "scenario.toml"
VERIFICATION_FILE = "verification.json"
#: The tolerance of the double-precision match (the issue's): max |Δu| in V and the relative metric difference.
DOUBLE_TOLERANCE = 1e-9
#: Most samples replayed under callgrind (one dump each): a long run's first ones (said in the notes).
MAX_COUNTED_STEPS = 20000


class InstructionCount(Record):
    """The instructions of ``mpcsmc_step`` per sample, counted by callgrind on a replay of the run's inputs."""

    median: float = Field(description="median instructions of one step")
    max: int = Field(description="most instructions of one step")
    steps: int = Field(description="samples counted (at most MAX_COUNTED_STEPS)")


class Fallbacks(Record):
    """The QP fallbacks of the two runs."""

    python: float | None = Field(description="the Python controller's mpc_fallbacks metric (None: not finite)")
    c: float | None = Field(description="the C controller's mpc_fallbacks metric (None: not finite)")
    c_counter: int = Field(description="the C controller's own fallback counter at the end of the run")
    python_cvxpy_solves: int | None = Field(description="the Python run's CVXPY solves (active-set fallbacks)")


class RunMetrics(Record):
    """Every metric of the two runs, as :func:`mpcsmc_cli.simulation.simulate` gives them."""

    python: dict[str, Any] = Field(description="the Python controller's run")
    c: dict[str, Any] = Field(description="the exported C controller's run")


class Verification(Record):
    """The verification of one export (the ``--json`` shape and ``verification.json``)."""

    controller: str = Field(description="the exported controller")
    precision: str = Field(description="the C real type: double or float")
    scenario: str = Field(description="the scenario's name")
    seed: int = Field(description="the seed of both runs")
    steps: int = Field(description="samples compared (the shorter run's)")
    max_abs_du: float | None = Field(description="max |u_C - u_Python| over the compared samples [V]")
    metrics: RunMetrics = Field(description="the metrics of the two runs")
    max_rel_metric_diff: float | None = Field(description="the largest relative difference of a metric")
    ise_change: float | None = Field(description="(ISE_C - ISE_Python) / ISE_Python (None: not measurable)")
    u_within_u_max: bool = Field(description="whether |u_C| <= u_max held at every sample")
    fallbacks: Fallbacks = Field(description="the QP fallbacks of the two runs")
    qp_iterations_max: int | None = Field(description="the most active-set iterations of one sample's QP (MPC)")
    instructions_per_step: InstructionCount | None = Field(description="the cost (None: not measured)")
    text_bytes: int | None = Field(description="the object's text bytes (None: no size tool)")
    data_bytes: int | None = Field(description="the object's data bytes")
    bss_bytes: int | None = Field(description="the object's bss bytes")
    stack_bytes: int | None = Field(description="an upper bound of the stack [bytes] (-fstack-usage)")
    stack_note: str = Field(description="how the stack bound was found")
    state_bytes: int = Field(description="the controller state's size [bytes]")
    forbidden_symbols: tuple[str, ...] | None = Field(description="symbols outside the allowed set (None: not checked)")
    compiler: str = Field(description="the compiler's version line")
    target_mhz: float | None = Field(description="[implementation] target_mhz (None: not given)")
    ipc: float | None = Field(description="instructions per cycle of the target")
    worst_step_s: float | None = Field(description="the worst step's time at the target clock [s]")
    Ts: float = Field(description="the sample period [s]")
    fits_Ts: bool | None = Field(description="whether the worst step fits Ts (None: no target_mhz)")
    within_tolerance: bool | None = Field(description="double precision: the match within DOUBLE_TOLERANCE")
    python_reference: str = Field(description="what the C is compared with")
    notes: tuple[str, ...] = Field(description="what the verification could not do as usual")


def read_spec(folder: Path) -> ExportSpec:
    """The :class:`ExportSpec` recorded in an export folder (InputError when it is not one)."""
    from mpcsmc_cli.results import read_marker

    marker = read_marker(folder)
    if marker is None or marker.get("kind") != "export":
        raise InputError(str(folder), None, None, "is not an mpcsmc export folder (no export marker); "
                         "write one with mpcsmc export")
    try:
        data = json.loads((folder / EXPORT_FILE).read_text(encoding="utf-8"))
        return ExportSpec(data["controller"], data["precision"], int(data["qp_max_iter"]),
                          int(data["qp_max_primal"]))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(str(folder / EXPORT_FILE), None, None, f"unreadable export record: {exc}") from None


class _BoundedReference:
    """The Python controller with the export's QP bounds and its failure rule (no CVXPY: the previous plan,
    then the SMC), on the numpy path of :class:`~mpcsmc_cli.controllers.mpc.MPCCore` (the C solve has
    the product's bounds built in)."""

    def __init__(self, inner, spec: ExportSpec):
        self._inner, self._spec = inner, spec
        self.name = inner.name

    def reset(self, scenario, reference) -> None:
        self._inner.reset(scenario, reference)
        core = self._inner.core
        core._c = None  # (the C solve of mpc_c was set up with the product's bounds)
        core.qp_max_iter = self._spec.qp_max_iter
        core.qp_max_primal = self._spec.qp_max_primal
        core.qp_failure_to_cvxpy = False

    def step(self, k, t, x):
        return self._inner.step(k, t, x)

    def diagnostics(self, trajectory, plant):
        return self._inner.diagnostics(trajectory, plant)


def _flat_metrics(metrics: dict, prefix: str = "") -> dict[str, float]:
    out = {}
    for name, v in metrics.items():
        if isinstance(v, dict):
            out.update(_flat_metrics(v, f"{prefix}{name}."))
        elif isinstance(v, (int, float)):
            out[prefix + name] = float(v)
    return out


def _rel(a: float, b: float) -> float:
    if a == b or (math.isnan(a) and math.isnan(b)):
        return 0.0
    if not (math.isfinite(a) and math.isfinite(b)):
        return math.inf
    return abs(a - b) / max(abs(a), abs(b))


def _finite_or_none(v):
    return None if v is None or not math.isfinite(v) else float(v)


def fits_sample_period(max_instructions: int, target_mhz: float, ipc: float, Ts: float) -> tuple[float, bool]:
    """(worst step [s], whether it fits Ts): the most instructions of one step at ``ipc`` instructions per cycle
    of a ``target_mhz`` clock, against the sample period (deterministic: counts, not a wall clock)."""
    worst = max_instructions / (ipc * target_mhz * 1e6)
    return worst, worst <= Ts


def verify(folder: Path, measure_cost: bool = True) -> Verification:
    """Compile, run and compare the export in ``folder`` (see the module docstring); writes nothing."""
    from mpcsmc_cli.controllers import make_controller
    import mpcsmc_cli.export.compile as cbuild
    from mpcsmc_cli.export.load import CompiledController
    from mpcsmc_cli.export.render import context
    from mpcsmc_cli.scenario import load_scenario
    from mpcsmc_cli.simulation import simulate

    folder = Path(folder)
    spec = read_spec(folder)
    sc = load_scenario(str(folder / SCENARIO_FILE))
    ctx = context(sc, spec)  # refuses what the C does not implement (the scenario may have been edited)
    cc = cbuild.compiler()
    notes = []
    with tempfile.TemporaryDirectory(prefix="mpcsmc-verify-") as tmp:
        work = Path(tmp)
        lib = cbuild.shared_library(folder, work, cc)
        obj = cbuild.strict_object(folder, work, cc)
        preview = ctx["preview"]  # (the template's context: the C's preview length and real type)
        compiled = CompiledController(lib, spec.controller, spec.precision, preview)
        if preview > sc.mpc.Np:
            raise InputError(str(folder), "mpc.Np", sc.mpc.Np, "shorter than the export's preview")
        c_run = simulate(sc, compiled)
        c_counter = compiled.last_diag()["fallbacks"] if len(c_run.trajectory["u"]) else 0
        inputs = compiled.inputs()[: len(c_run.trajectory["u"])]
        ref = make_controller(spec.controller)
        reference_kind = "the product's controller"
        if spec.controller in ("mpc", "hybrid") and not spec.product_bounds:
            ref = _BoundedReference(ref, spec)
            reference_kind = (f"the product's controller on its numpy path with the export's QP bounds "
                              f"({spec.qp_max_iter}, {spec.qp_max_primal}) and failure rule (no CVXPY)")
        py_run = simulate(sc, ref)
        if measure_cost and len(inputs) > MAX_COUNTED_STEPS:
            notes.append(f"instructions per step counted over the first {MAX_COUNTED_STEPS} of {len(inputs)} samples")
            inputs = inputs[:MAX_COUNTED_STEPS]
        counted = (cbuild.instructions_per_step(folder, work, cc, inputs, preview, ctx["ctype"])
                   if measure_cost and len(inputs) else None)
        cost = None if counted is None else InstructionCount(**counted)
        if measure_cost and cost is None:
            notes.append("instructions per step: not measured (valgrind not found)")
        version = cbuild.compiler_version(cc)
    u_py, u_c = py_run.trajectory["u"], c_run.trajectory["u"]
    n = min(len(u_py), len(u_c))
    if len(u_py) != len(u_c):
        notes.append(f"the runs stopped at different samples: python {len(u_py)}, C {len(u_c)}")
    max_du = float(np.max(np.abs(u_c[:n] - u_py[:n]))) if n else None
    m_py, m_c = _flat_metrics(py_run.metrics), _flat_metrics(c_run.metrics)
    rel = [_rel(m_py[k], m_c[k]) for k in m_py if k in m_c]
    max_rel = max(rel) if rel else None
    ise_py, ise_c = m_py.get("ISE", math.nan), m_c.get("ISE", math.nan)
    ise_change = (ise_c - ise_py) / ise_py if math.isfinite(ise_py) and ise_py != 0 and math.isfinite(ise_c) else None
    u_max = sc.actuator.u_max
    within_umax = bool(np.all(np.abs(u_c) <= u_max))
    impl = getattr(sc, "implementation", None)
    mhz = getattr(impl, "target_mhz", None) if impl is not None else None
    ipc = getattr(impl, "ipc", None) if impl is not None else None
    if impl is None:
        notes.append("no [implementation] section in this scenario (target_mhz, ipc): fits_Ts not judged")
    ipc = 1.0 if mhz and not ipc else ipc
    worst = fits = None
    if mhz and cost is not None:
        worst, fits = fits_sample_period(cost.max, float(mhz), float(ipc), sc.simulation.Ts)
    tol = None
    if spec.precision == "double" and max_du is not None and max_rel is not None:
        tol = bool(max_du <= DOUBLE_TOLERANCE and max_rel <= DOUBLE_TOLERANCE and len(u_py) == len(u_c))
    fb_py = py_run.metrics.get("mpc_fallbacks")
    fb_c = c_run.metrics.get("mpc_fallbacks")
    fallbacks = Fallbacks(python=_finite_or_none(fb_py), c=_finite_or_none(fb_c), c_counter=int(c_counter),
                          python_cvxpy_solves=py_run.timing.get("active_set_fallbacks"))
    return Verification(
        controller=spec.controller, precision=spec.precision, scenario=sc.name, seed=py_run.seed, steps=n,
        max_abs_du=max_du, metrics=RunMetrics(python=py_run.metrics, c=c_run.metrics),
        max_rel_metric_diff=max_rel, ise_change=ise_change, u_within_u_max=within_umax, fallbacks=fallbacks,
        qp_iterations_max=compiled.qp_iterations_max if spec.controller in ("mpc", "hybrid") else None,
        instructions_per_step=cost, text_bytes=obj.text_bytes, data_bytes=obj.data_bytes, bss_bytes=obj.bss_bytes,
        stack_bytes=obj.stack_bytes, stack_note=obj.stack_note, state_bytes=compiled.state_bytes,
        forbidden_symbols=None if obj.forbidden is None else tuple(obj.forbidden), compiler=version,
        target_mhz=float(mhz) if mhz else None, ipc=float(ipc) if ipc else None, worst_step_s=worst,
        Ts=sc.simulation.Ts, fits_Ts=fits, within_tolerance=tol, python_reference=reference_kind, notes=tuple(notes))
