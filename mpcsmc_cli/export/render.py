"""The C source of a controller: its design constants from the scenario and the one QP builder, through jinja2.

:func:`render` returns the files of an export folder (``mpcsmc_controller.h``/``.c``, ``README.md``) as
text. The MPC's constants (the coefficient rows 3-8 of the prediction basis, the gathers of G and of the
free response, the √(2w) scales, the (ω, i) block of A_d) are read from
:class:`~mpcsmc_cli.controllers.mpc.FastCondensedQP` of the scenario, the same object the product's fast
path builds each sample from; the C's per-sample build mirrors :meth:`FastCondensedQP.build` (as
:mod:`mpcsmc_cli.controllers.mpc_c`'s does), its box-QP solve
:func:`mpcsmc_cli.controllers.qp.solve_box_qp`.

A configuration the C does not implement is refused with an :class:`~mpcsmc_cli.errors.InputError`
naming the key, never exported wrongly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mpcsmc_cli.errors import InputError
from mpcsmc_cli.scenario import Scenario

EXPORTABLE = ("pid", "smc", "dsmc", "mpc", "hybrid")
PRECISIONS = {"double": "double", "float": "float"}
#: The product's bounds of the box-QP solve (qp.solve_box_qp's max_iter and _primal_active_set's max_iter).
QP_MAX_ITER, QP_MAX_PRIMAL = 8, 200

#: The fields of ``mpcsmc_diag`` (name, C kind, meaning), in order: the header and the ctypes binding share it.
DIAG_FIELDS = (
    ("u", "real", "applied voltage [V] (the return value)"),
    ("u_mpc", "real", "the MPC's move [V] (NaN: no MPC, or no plan left)"),
    ("u_smc", "real", "the SMC law before saturation [V] (dsmc: its unclipped u)"),
    ("s", "real", "sliding variable"),
    ("k", "real", "adaptive gain used at this sample [V]"),
    ("alpha", "real", "the hybrid's blend alpha (NaN for the other controllers)"),
    ("d_hat", "real", "the observer's disturbance estimate [N m] (NaN without one)"),
    ("qp_iterations", "int", "active-set iterations of this sample's QP (0: the unconstrained minimiser)"),
    ("active_set", "int", "bounds active at the QP's solution"),
    ("fallback", "int", "1 when this sample's QP failed and the previous plan (or the SMC) was used"),
    ("fallbacks", "long", "QP failures since mpcsmc_init (iteration bound reached, singular, injected)"),
)


@dataclass(frozen=True)
class ExportSpec:
    """What is exported: the controller, the precision and the QP's iteration bounds."""

    controller: str
    precision: str = "double"
    qp_max_iter: int = QP_MAX_ITER
    qp_max_primal: int = QP_MAX_PRIMAL

    @property
    def product_bounds(self) -> bool:
        """The product's own bounds (then the Python reference is the product's controller unchanged)."""
        return (self.qp_max_iter, self.qp_max_primal) == (QP_MAX_ITER, QP_MAX_PRIMAL)


def _lit(v) -> str:
    v = float(v)
    if not math.isfinite(v):
        raise ValueError(f"not a finite constant: {v!r}")
    return f"((mpcsmc_real){v!r})"


def check_exportable(sc: Scenario, spec: ExportSpec) -> None:
    """Raise :class:`InputError` for a configuration the exported C would not reproduce."""
    src = sc.source
    if spec.controller not in EXPORTABLE:
        raise InputError("--controller", "controller", spec.controller,
                         "not exportable; one of " + ", ".join(EXPORTABLE))
    if spec.precision not in PRECISIONS:
        raise InputError("--precision", "precision", spec.precision, "one of double, float")
    if spec.qp_max_iter < 1 or spec.qp_max_primal < 1:
        raise InputError("--qp-max-iter", "qp bounds", (spec.qp_max_iter, spec.qp_max_primal), "must be >= 1")
    if spec.controller in ("mpc", "hybrid"):
        m = sc.mpc
        if m.solver != "fast":
            raise InputError(src, "mpc.solver", m.solver, "the export is the fast path's algorithm (condensed QP, "
                             "exact box-QP solve); set mpc.solver = \"fast\"")
        from mpcsmc_cli.tracking import state_weights

        if not (state_weights(m, sc.reference.quantity) > 0).any():
            raise InputError(src, "mpc.Q", list(m.Q), "no weighted state row: the MPC's cost is R u^2 alone; "
                             "not exported")
        limit = getattr(getattr(sc, "implementation", None), "current_limit", 0.0)
        if limit > 0:  # the soft current limit and the hybrid's current governor are not in the C law
            raise InputError(src, "implementation.current_limit", limit,
                             "the exported MPC has no current limit; set implementation.current_limit = 0 to export")
    if spec.controller == "dsmc" and sc.dsmc.reaching == "saturated" and not sc.dsmc.switching_gain >= 0:
        raise InputError(src, "dsmc.switching_gain", sc.dsmc.switching_gain, "must be >= 0")


def uses_observer(sc: Scenario, controller: str) -> bool:
    from mpcsmc_cli.controllers.observer import observer_wanted

    if controller in ("mpc", "hybrid"):
        return observer_wanted(sc, sc.mpc.observer == "on")
    if controller == "dsmc":
        return observer_wanted(sc, sc.dsmc.observer == "on")
    return False


def context(sc: Scenario, spec: ExportSpec) -> dict:
    """Every value the templates read (design constants as floats, tables as lists)."""
    from mpcsmc_cli import __version__
    from mpcsmc_cli.tracking import tracked_index

    check_exportable(sc, spec)
    p = sc.model_plant
    name = spec.controller
    quantity = sc.reference.quantity
    speed = quantity == "speed"
    ctx: dict = {
        "controller": name, "scenario_name": sc.name, "version": __version__, "precision": spec.precision,
        "ctype": PRECISIONS[spec.precision], "Ts": sc.simulation.Ts, "u_max": sc.actuator.u_max,
        "K": p.K, "b": p.b, "J": p.J, "R": p.R, "L": p.L, "fc": p.friction_coulomb, "fs": p.friction_slope,
        "speed": speed, "idx": tracked_index(quantity), "diag_fields": DIAG_FIELDS,
        "pid": name == "pid", "smc": name in ("smc", "mpc", "hybrid"), "mpc": name in ("mpc", "hybrid"),
        "dsmc": name == "dsmc", "observer": uses_observer(sc, name),
        "reference_quantity": ("speed mode: r [rad/s], rd [rad/s^2], rdd [rad/s^3]" if speed
                               else "r [rad], rd [rad/s], rdd [rad/s^2]"),
        "qp_max_iter": spec.qp_max_iter, "qp_max_primal": spec.qp_max_primal,
        "tol_step": "1e-13", "tol_lam": "1e-12",
    }
    preview = 0
    reads = []
    if name == "pid":
        pd = sc.pid
        ctx.update(kp=pd.kp, ki=pd.ki, kd=pd.kd, tf=pd.derivative_filter, clamp=pd.anti_windup == "clamp")
        reads = ["r[0]"]
    if ctx["smc"]:
        from mpcsmc_cli.controllers.smc import du_sensitivity

        s = sc.smc
        ctx.update(lam=list(s.lam), smc_sign=-math.copysign(1.0, du_sensitivity(s, p, quantity)), eta=s.eta,
                   gamma=s.gamma, k0=s.k0, k_max=s.k_max, sigma=s.sigma, surface=s.surface,
                   adaptation=s.adaptation)
        if speed:
            reads = ["r[0]", "rd[0]"]
        elif s.surface == "paper-literal":
            reads = ["r[0]", "rd[0]"]
        else:
            reads = ["r[0]", "rd[0]", "rdd[0]"]
    if ctx["observer"]:
        ob = sc.observer
        ctx.update(obs_kind=ob.kind, obs_n=1 if ob.kind == "constant" else 3, obs_q=ob.process_std ** 2,
                   obs_r=ob.measurement_std ** 2, obs_p0=ob.initial_std ** 2,
                   obs_w=ob.frequency if ob.frequency > 0 else sc.disturbance.frequency)
    if name == "dsmc":
        from mpcsmc_cli.controllers.dsmc import boundary_layer, surface_coefficients

        d = sc.dsmc
        l1, l2 = surface_coefficients(d, p, sc.simulation.Ts, quantity)
        ctx.update(ds_l1=l1, ds_l2=l2, ds_decay=1.0 - d.reaching_rate_Ts, ds_eps_ts=d.switching_gain * sc.simulation.Ts,
                   ds_phi=boundary_layer(d, sc.simulation.Ts), reaching=d.reaching)
        preview = 1
        reads = ["r[0..1]", "rd[0..1]"] + ([] if speed else ["rdd[0..1]"])
    if ctx["mpc"]:
        ctx.update(_mpc_context(sc))
        preview = sc.mpc.Np
        rows = ctx["rows"]
        if speed:
            need = {"r"} | ({"rd"} if 2 in rows else set())
        else:
            need = ({"r"} if 0 in rows else set()) | ({"rd"} if (1 in rows or 2 in rows) else set()) | (
                {"rdd"} if 2 in rows else set())
        mpc_reads = [f"{a}[1..Np]" for a in ("r", "rd", "rdd") if a in need]
        reads = mpc_reads + ["(SMC part) " + ", ".join(reads)]
    ctx.update(preview=preview, reads=", ".join(reads))
    if name == "hybrid":
        ctx["alpha"] = sc.hybrid.alpha
    ctx["state_bytes_hint"] = "see README.md for its size"
    return ctx


class Sym:
    """A C expression traced through the builder's own Python arithmetic: every operation the product performs on
    it is recorded, fully parenthesised, in the same order (numbers become the real type's constants). So the C's
    per-sample coefficients are the builder's code, not a retyped copy of it."""

    __array_ufunc__ = None  # numpy scalars defer to the reflected operations below

    def __init__(self, code: str):
        self.code = code

    @staticmethod
    def c(v) -> str:
        return v.code if isinstance(v, Sym) else _lit(v)

    def _op(self, op: str, other, reflected: bool = False) -> "Sym":
        a, b = (Sym.c(other), self.code) if reflected else (self.code, Sym.c(other))
        return Sym(f"({a} {op} {b})")

    def __add__(self, o): return self._op("+", o)
    def __radd__(self, o): return self._op("+", o, True)
    def __sub__(self, o): return self._op("-", o)
    def __rsub__(self, o): return self._op("-", o, True)
    def __mul__(self, o): return self._op("*", o)
    def __rmul__(self, o): return self._op("*", o, True)
    def __truediv__(self, o): return self._op("/", o)
    def __rtruediv__(self, o): return self._op("/", o, True)
    def __neg__(self): return Sym(f"(-{self.code})")


def _mpc_context(sc: Scenario) -> dict:
    """The MPC's constants, read from the product's :class:`FastCondensedQP` (the one builder)."""
    import numpy as np

    from mpcsmc_cli.controllers.mpc import FastCondensedQP

    qp = FastCondensedQP(sc)
    m = sc.mpc
    Np, Nc = qp.Np, qp.Nc
    nG = len(qp.flat_F)
    gather_gt = np.asarray(qp.flat_G, dtype=np.int64).reshape(-1, Nc).T.ravel().tolist()  # Gᵀ, row-major
    # the per-sample quantities, traced through FastCondensedQP itself: the speed row (m00, c1) at ω0 and the
    # 3 x 7 coefficients of the free response at the measured state
    temps: list[tuple[str, str]] = []  # each tanh the builder calls: one C call into a named temporary

    def tanh(x) -> Sym:
        temps.append((f"tanh{len(temps)}", f"M_TANH({Sym.c(x)})"))
        return Sym(temps[-1][0])

    m00, c1 = qp._speed_row(Sym("omega0"), tanh)
    free = qp._free_coefficients(Sym("theta0"), Sym("omega0"), Sym("i0"), Sym("m00"), Sym("c1"))
    return {
        "speed_row": (Sym.c(m00), Sym.c(c1)), "speed_row_temps": temps, "free_coef": [Sym.c(v) for row in free for v in row],
        "Np": Np, "Nc": Nc, "nG": nG, "ncol": qp.ncol, "rows": [int(r) for r in qp.rows],
        "m01": qp.m01, "m10": qp.m10, "m11": qp.m11,
        "R2": float(qp.R2[0, 0]), "scale": [float(v) for v in qp.scale],
        "coef": [float(v) for v in np.asarray(qp._coef)[3:9].ravel()],
        "gather_gt": [int(v) for v in gather_gt], "gather_f": [int(v) for v in qp.flat_F],
        "tracking": m.tracking, "linearization": m.linearization, "fail_every": m.fail_every,
    }


def environment():
    import jinja2

    from mpcsmc_cli.resources import templates_dir

    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(templates_dir() / "export")),
                             undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True,
                             keep_trailing_newline=True, autoescape=False)
    env.filters["lit"] = _lit
    env.filters["join_lit"] = lambda vs: ", ".join(_lit(v) for v in vs)
    return env


SOURCE_FILES = ("mpcsmc_controller.h", "mpcsmc_controller.c")


def render_sources(sc: Scenario, spec: ExportSpec) -> dict[str, str]:
    """{file name: text} of the header and the translation unit."""
    ctx = context(sc, spec)
    env = environment()
    return {name: env.get_template(name + ".j2").render(**ctx) for name in SOURCE_FILES}


def render_readme(sc: Scenario, spec: ExportSpec, facts: dict) -> str:
    """README.md of the export folder; ``facts`` adds the measured footprint (state bytes, object sizes)."""
    ctx = context(sc, spec)
    return environment().get_template("README.md.j2").render(**ctx, facts=facts)
