"""``mpcsmc tune``: a controller's parameters tuned for a tracking objective over seeds.

What is minimised, for the parameter vector p and the seeds S::

    J(p) = M̄(p) · (1 + TV_WEIGHT · C̄(p) + EFFORT_WEIGHT · Ē(p))

    M̄  the objective (ISE, IAE or ITAE) averaged over the seeds (np.mean, as ``compare``)
    C̄  chattering: mean over the seeds of TV_u / (2 u_max (N − 1)), the total variation
        of u as a fraction of the largest possible (a relay switching every sample): 0..1
    Ē  effort: mean over the seeds of ∫u² dt / (u_max² T), the fraction of the energy of
        a voltage held at ±u_max: 0..1

The penalty is relative (scale-free across scenarios whose ISE differs by
10⁴): with the default weights a relay chattering at every sample doubles the
objective, a control always at the limit adds 10 %, a smooth control costs a
fraction of a percent. A diverged run (or a non-finite metric) scores
:data:`DIVERGED`. The reported objective is M̄ of the best p (what
``simulate``/``compare`` of the written scenario over the same seeds give,
bit for bit); J is reported beside it.

The optimiser is :func:`scipy.optimize.differential_evolution` on the
parameters normalised to [0, 1] (log-scaled where a parameter spans decades),
seeded, without the gradient polish (so the budget is respected: about
``budget`` closed-loop evaluations, each over every seed), with the current
values of the scenario as one member of the initial population, so the result
is never worse than the starting point.

Bounds (:data:`PARAMETERS`) keep the result physically meaningful; for the PID
in particular: unbounded, the optimum on ``paper`` is a relay (gains near
1e16), a controller that only switches ±u_max. ``kp ≤ 500 V/rad`` already puts
the output at the limit for errors above u_max/kp = 0.05 rad; ``kd ≤ 20 V s/rad``
keeps the derivative kick of one sample of noise-free reference change
(kd · Δe/Ts) in the range of u_max rather than far above it; ``ki ≤ 500
V/(rad s)`` lets the integral alone reach u_max within a second at 0.05 rad of
error. The tuned PID uses the clamping anti-windup (:data:`FIXED`): without it
an integrator that winds up while the output saturates makes large integral
gains useless, so the tuning would only measure the windup.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from pydantic import Field

from mpcsmc_cli.errors import InputError
from mpcsmc_cli.record import Record
from mpcsmc_cli.scenario import Scenario, dump_scenario, field_name

OBJECTIVES = ("ISE", "IAE", "ITAE")
TV_WEIGHT = 1.0
"""Weight of the chattering fraction C̄ in J (see the module docstring)."""
EFFORT_WEIGHT = 0.1
"""Weight of the effort fraction Ē in J."""
DIVERGED = 1e30
"""J of a parameter vector whose run diverged on any seed."""
DEFAULT_BUDGET = 600
"""Default evaluations for the PID (a few ms per run)."""
BUDGETS = {"pid": 600, "smc": 300, "dsmc": 300, "hybrid": 150, "mpc": 150, "nmpc": 40}
"""Default evaluations per controller: the slower the closed loop, the fewer (a couple of minutes at most)."""


MIN_BUDGET, MAX_BUDGET = 10, 100_000
"""Accepted ``--budget`` range: beyond 1e5 evaluations a tuning run would not end in any useful time
(an integer of hundreds of digits used to be accepted and ran forever)."""


def check_budget(budget: int) -> int:
    """Refuse a ``--budget`` outside [:data:`MIN_BUDGET`, :data:`MAX_BUDGET`] (an :class:`InputError`)."""
    if not MIN_BUDGET <= budget <= MAX_BUDGET:
        raise InputError("--budget", "budget", budget, f"must be between {MIN_BUDGET} and {MAX_BUDGET}")
    return budget


def default_budget(controller: str) -> int:
    """Evaluations ``tune`` spends by default on a controller (:data:`BUDGETS`)."""
    return BUDGETS.get(controller, DEFAULT_BUDGET)


# ---------------------------------------------------------------------------
# The records of a tuning (``tune --json``)
# ---------------------------------------------------------------------------


class SeedsEvaluation(Record):
    """One parameter vector run on every seed (:func:`evaluate`): the mean objective, the penalties and J."""

    objective: float = Field(description="mean of the objective over the seeds (NaN when a run diverged)")
    per_seed: tuple[float | None, ...] = Field(description="the objective of each seed")
    chattering: float = Field(description="C̄, the chattering fraction (module docstring)")
    effort: float = Field(description="Ē, the effort fraction")
    penalised: float = Field(description="J (DIVERGED when a run diverged)")
    diverged: bool = Field(description="a run diverged, or the objective is not finite")


class TuneEvaluation(Record):
    """One point of the search, in the order evaluated."""

    params: dict[str, float] = Field(description="parameter name -> value")
    objective: float = Field(description="its mean objective (NaN: diverged)")
    diverged: bool = Field(description="a run diverged")
    penalised: float | None = Field(None, description="its J (None: diverged)")


class TunedObjective(Record):
    """The objective of the tuned point."""

    name: str = Field(description="ISE, IAE or ITAE")
    value: float = Field(description="its mean over the seeds (NaN: diverged)")


class Optimizer(Record):
    """How the search ran."""

    method: str = Field(description="the optimiser")
    seed: int = Field(ge=0, description="its seed")
    popsize: int = Field(ge=1, description="population size multiplier (scipy's popsize)")
    budget: int = Field(ge=1, description="evaluations allowed")
    tv_weight: float = Field(description="TV_WEIGHT of J")
    effort_weight: float = Field(description="EFFORT_WEIGHT of J")


class TuneStart(Record):
    """The start of the search: the scenario's values clipped into the bounds, and their figures."""

    params: dict[str, float] = Field(description="the point evaluated")
    scenario_params: dict[str, float] = Field(description="the scenario's own values (before clipping)")
    objective: float = Field(description="its mean objective (NaN: diverged)")
    status: str = Field(description='"ok" or "diverged"')
    penalised: float | None = Field(None, description="its J (None: diverged)")


class TuneResult(Record):
    """A tuning (:func:`tune`): the tuned values, their figures, the search; ``to_json()`` is ``tune --json``.

    ``tuned_scenario`` (the tuned :class:`~mpcsmc_cli.scenario.Scenario`) and ``scenario_toml`` (it, dumped)
    are not in the JSON; ``out`` is the file ``tune --out`` wrote it to.
    """

    controller: str = Field(description="the controller tuned")
    params: dict[str, float] = Field(description="parameter name -> tuned value")
    objective: TunedObjective = Field(description="the objective of the tuned point")
    status: str = Field(description='"ok", or "diverged" when every evaluated point diverged')
    penalised: float | None = Field(None, description="J of the tuned point (None: diverged, not the internal 1e30)")
    chattering: float = Field(description="C̄ of the tuned point")
    effort: float = Field(description="Ē of the tuned point")
    per_seed: tuple[float | None, ...] = Field(description="the objective of each seed at the tuned point")
    evaluations: int = Field(ge=0, description="points evaluated")
    seeds: tuple[int, ...] = Field(description="the disturbance seeds")
    optimizer: Optimizer = Field(description="how the search ran")
    bounds: dict[str, tuple[float, float]] = Field(description="parameter name -> [low, high] searched")
    at_bound: dict[str, str] = Field(description="parameters ending at a bound: name -> 'low' / 'high'")
    fixed: dict[str, dict[str, str | bool | int | float]] = Field(
        description="section -> settings the tuned controller always uses")
    start: TuneStart = Field(description="the start of the search")
    history: tuple[TuneEvaluation, ...] = Field(description="every point evaluated")
    scenario: str = Field(description="the scenario tuned")
    out: str | None = Field(None, description="the file the tuned scenario was written to")
    tuned_scenario: Any = Field(None, exclude=True, repr=False, description="the tuned Scenario")
    scenario_toml: str = Field("", exclude=True, repr=False, description="the tuned scenario, as TOML")


@dataclass(frozen=True)
class Parameter:
    """One tunable scenario value: ``section.key`` or ``section.key[i]`` of a list, within [low, high]."""

    name: str
    low: float
    high: float
    log: bool = False
    unit: str = ""

    @property
    def section(self) -> str:
        return self.name.split(".", 1)[0]

    @property
    def key(self) -> str:
        return re.sub(r"\[\d+\]$", "", self.name.split(".", 1)[1])

    @property
    def index(self) -> int | None:
        m = re.search(r"\[(\d+)\]$", self.name)
        return int(m.group(1)) if m else None

    def from_unit(self, z: float) -> float:
        """The value at z in [0, 1] (log-uniform when ``log``)."""
        z = min(1.0, max(0.0, float(z)))
        if self.log:
            return float(math.exp(math.log(self.low) + z * (math.log(self.high) - math.log(self.low))))
        return float(self.low + z * (self.high - self.low))

    def to_unit(self, v: float) -> float:
        """The inverse of :meth:`from_unit`, clipped to [0, 1]."""
        v = min(self.high, max(self.low, float(v)))
        if self.log:
            return (math.log(v) - math.log(self.low)) / (math.log(self.high) - math.log(self.low))
        return (v - self.low) / (self.high - self.low)


PARAMETERS: dict[str, Parameter] = {p.name: p for p in (
    Parameter("pid.kp", 0.0, 500.0, unit="V/rad"),
    Parameter("pid.ki", 0.0, 500.0, unit="V/(rad s)"),
    Parameter("pid.kd", 0.0, 20.0, unit="V s/rad"),
    Parameter("hybrid.alpha", 0.0, 1.0),
    Parameter("smc.lambda[0]", 0.1, 100.0, log=True),
    Parameter("smc.lambda[1]", 0.1, 100.0, log=True),
    Parameter("smc.lambda[2]", 0.01, 10.0, log=True),
    Parameter("smc.eta", 0.01, 100.0, log=True),
    Parameter("smc.gamma", 0.01, 100.0, log=True),
    Parameter("mpc.Q[0]", 1e-2, 1e4, log=True),
    Parameter("mpc.Q[1]", 1e-4, 1e3, log=True),
    Parameter("mpc.R", 1e-6, 10.0, log=True, unit="1/V^2"),
    Parameter("nmpc.R", 1e-9, 1e-2, log=True, unit="1/V^2"),
    Parameter("nmpc.horizon", 0.5, 8.0, unit="s"),
    Parameter("dsmc.surface_pole_Ts", 0.01, 0.6, log=True),
    Parameter("dsmc.reaching_rate_Ts", 0.0, 0.95),
    Parameter("dsmc.switching_gain", 0.0, 5.0),
)}
"""Every parameter ``tune`` knows, with its search range (see the module docstring)."""

DEFAULT_PARAMETERS: dict[str, tuple[str, ...]] = {
    "pid": ("pid.kp", "pid.ki", "pid.kd"),
    "hybrid": ("hybrid.alpha", "smc.lambda[0]", "smc.lambda[1]", "smc.eta"),
    "smc": ("smc.lambda[0]", "smc.lambda[1]", "smc.eta"),
    "mpc": ("mpc.Q[0]", "mpc.R"),
    "nmpc": ("nmpc.R",),
    "dsmc": ("dsmc.surface_pole_Ts", "dsmc.switching_gain"),
}
FIXED: dict[str, dict[str, dict[str, Any]]] = {"pid": {"pid": {"anti_windup": "clamp"}}}
"""Settings a tuned controller always uses (the PID's anti-windup, see the module docstring)."""


def resolve_parameters(controller: str, names: Sequence[str] | None, quantity: str = "position") -> list[Parameter]:
    """The parameters to tune (default per controller); an unknown name is an InputError.

    In speed mode (``quantity = "speed"``) the MPC's default weight is Q[1], the one on ω.
    """
    if not names:
        if controller not in DEFAULT_PARAMETERS:
            raise InputError("--controller", "controller", controller,
                             "has no tunable parameters; one of " + ", ".join(DEFAULT_PARAMETERS))
        names = DEFAULT_PARAMETERS[controller]
        if quantity == "speed":
            names = tuple("mpc.Q[1]" if n == "mpc.Q[0]" else n for n in names)
    out = []
    for n in names:
        if n not in PARAMETERS:
            import difflib

            close = difflib.get_close_matches(n, PARAMETERS, n=1)
            raise InputError("--params", "params", n, "unknown parameter; one of " + ", ".join(PARAMETERS)
                             + (f" (did you mean {close[0]!r}?)" if close else ""))
        if n in (p.name for p in out):
            raise InputError("--params", "params", n, "listed twice")
        out.append(PARAMETERS[n])
    return out


READS: dict[str, tuple[str, ...]] = {
    "pid": ("pid",), "smc": ("smc",), "hybrid": ("hybrid", "smc", "mpc"), "mpc": ("mpc",), "nmpc": ("nmpc",),
    "dsmc": ("dsmc",), "open-loop": (),
}
"""The scenario sections each controller's law reads (the MPC's SMC backup, used only when no plan is left,
is not tuned through the MPC)."""


def unread_reason(controller: str, p: Parameter, sc: Scenario) -> str:
    """Why ``controller`` never reads parameter ``p`` on scenario ``sc`` ("" when it does): tuning it would only
    spend evaluations and write a value that changes nothing."""
    reads = READS.get(controller, ())
    if p.section not in reads:
        what = "no parameter at all (u is fixed)" if not reads else "[" + "], [".join(reads) + "] only"
        return f"the {controller} controller never reads [{p.section}]: it reads {what}"
    speed = sc.reference.quantity == "speed"
    if p.name == "smc.lambda[2]" and speed:
        return "λ3 is unused in speed mode (s = λ1 e + λ2 ė)"
    if p.section == "mpc" and p.key == "Q":
        from mpcsmc_cli import tracking

        weights = tracking.state_weights(sc.mpc.model_copy(update={"Q": (1.0, 1.0, 1.0)}), sc.reference.quantity)
        if p.index is not None and weights[p.index] == 0.0:
            return (f"mpc.Q[{p.index}] weights no error of mpc.tracking = {sc.mpc.tracking!r} in "
                    f"{sc.reference.quantity} mode")
    return ""


BOUND_NEAR = 0.03
"""A tuned value within this fraction of its search range from a bound is flagged: the optimum may lie beyond it."""


def bound_hits(plist: Sequence[Parameter], values: Sequence[float]) -> dict[str, str]:
    """The tuned parameters ending at (within :data:`BOUND_NEAR` of) a bound of their range: name -> 'low'/'high'."""
    out = {}
    for p, v in zip(plist, values):
        z = p.to_unit(v)
        if z <= BOUND_NEAR:
            out[p.name] = "low"
        elif z >= 1.0 - BOUND_NEAR:
            out[p.name] = "high"
    return out


def current_value(sc: Scenario, p: Parameter) -> float:
    """The scenario's value of a parameter."""
    sec = getattr(sc, p.section)
    field = _field_name(sec, p.key)
    v = getattr(sec, field)
    return float(v[p.index] if p.index is not None else v)


def _field_name(sec: Any, toml_key: str) -> str:
    return field_name(type(sec), toml_key)


def with_values(sc: Scenario, params: Sequence[Parameter], values: Sequence[float], controller: str) -> Scenario:
    """The scenario with the parameters set (and the controller's :data:`FIXED` settings)."""
    changes: dict[str, dict[str, Any]] = {s: dict(kv) for s, kv in FIXED.get(controller, {}).items()}
    for p, v in zip(params, values):
        sec = getattr(sc, p.section)
        field = _field_name(sec, p.key)
        if p.index is None:
            changes.setdefault(p.section, {})[field] = float(v)
        else:
            base = list(changes.get(p.section, {}).get(field, getattr(sec, field)))
            base[p.index] = float(v)
            changes.setdefault(p.section, {})[field] = tuple(base)
    return sc.with_updates(**changes)


def evaluate(sc: Scenario, controller: str, seeds: Sequence[int], objective: str) -> SeedsEvaluation:
    """Run the controller on every seed: the mean objective, the penalties and J."""
    from mpcsmc_cli.simulation import simulate

    values, chatter, effort = [], [], []
    diverged = False
    u_max, N, T = sc.actuator.u_max, sc.n_steps, sc.simulation.T
    for s in seeds:
        r = simulate(sc, controller, seed=s)
        m = r.metrics
        diverged |= r.status != "ok" or not math.isfinite(m[objective])
        values.append(m[objective])
        chatter.append(m["TV_u"] / (2.0 * u_max * max(1, N - 1)))
        effort.append(m["int_u2"] / (u_max * u_max * T))
    mean = float(np.mean(values))
    c, e = float(np.mean(chatter)), float(np.mean(effort))
    J = DIVERGED if diverged or not math.isfinite(mean) else mean * (1.0 + TV_WEIGHT * c + EFFORT_WEIGHT * e)
    return SeedsEvaluation(objective=mean if not diverged else math.nan, per_seed=values, chattering=c, effort=e,
                           penalised=J, diverged=diverged)


def tune(
    sc: Scenario,
    controller: str,
    params: Sequence[str] | None = None,
    objective: str = "ISE",
    seeds: Sequence[int] = (0,),
    budget: int | None = None,
    seed: int = 0,
    progress: Callable[[int, int, float], None] | None = None,
) -> TuneResult:
    """Tune ``controller`` on ``sc`` (see the module docstring).

    Parameters
    ----------
    sc : Scenario
    controller : str
    params : sequence of str, optional
        Names of :data:`PARAMETERS`; default :data:`DEFAULT_PARAMETERS` of the controller.
    objective : {"ISE", "IAE", "ITAE"}
    seeds : sequence of int
        Disturbance seeds; the objective is their mean.
    budget : int, optional
        Closed-loop evaluations (each over every seed), at least 10; default
        :func:`default_budget` of the controller.
    seed : int
        Seed of the optimiser.
    progress : callable, optional
        ``progress(evaluations, budget, best J)`` after every evaluation.

    Returns
    -------
    TuneResult
        ``params`` (tuned values), ``objective`` (name, value: the mean over the
        seeds), ``penalised`` (J), ``evaluations``, ``history`` (every
        evaluation), ``start`` (the scenario's own values and their objective),
        ``seeds``, ``bounds``, ``fixed``, ``tuned_scenario`` (the tuned
        :class:`Scenario`), ``scenario_toml`` (it, dumped).
    """
    from scipy.optimize import differential_evolution

    from mpcsmc_cli.controllers import make_controller

    if budget is None:
        budget = default_budget(controller)
    if objective not in OBJECTIVES:
        raise InputError("--objective", "objective", objective, "must be one of " + ", ".join(OBJECTIVES))
    check_budget(budget)
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32:  # numpy's seed range
        raise InputError("--optimizer-seed", "optimizer-seed", seed, "must be an integer between 0 and 2^32 - 1")
    if not seeds:
        raise InputError("--seeds", "seeds", "", "needs at least one seed")
    make_controller(controller)
    plist = resolve_parameters(controller, params, sc.reference.quantity)
    for p in plist:  # a parameter the controller never reads is refused before any run
        why = unread_reason(controller, p, sc)
        if why:
            raise InputError("--params", "params", p.name, why)
    # the loader's limit nmpc.horizon in [1, 100000] samples of Ts holds inside the search box too, so that
    # every candidate (and the tuned scenario written) is one the loader accepts
    Ts = sc.simulation.Ts
    for i, p in enumerate(plist):
        if p.name == "nmpc.horizon":
            low, high = max(p.low, Ts), min(p.high, 100_000 * Ts)
            if low > high:
                raise InputError("--params", "params", p.name, f"no horizon in [{p.low:g}, {p.high:g}] s spans "
                                 f"1 to 100000 samples of simulation.Ts = {Ts:g}")
            plist[i] = dataclasses.replace(p, low=low, high=high)
    n = len(plist)
    history: list[TuneEvaluation] = []
    cache: dict[tuple[float, ...], SeedsEvaluation] = {}
    best_values: tuple[float, ...] = ()
    best: SeedsEvaluation | None = None

    def run(values: tuple[float, ...]) -> SeedsEvaluation:
        nonlocal best, best_values
        if values not in cache:
            res = evaluate(with_values(sc, plist, values, controller), controller, seeds, objective)
            cache[values] = res
            history.append(TuneEvaluation(params=dict(zip((p.name for p in plist), values)),
                                          objective=res.objective, diverged=res.diverged,
                                          penalised=None if res.diverged else res.penalised))
            if best is None or res.penalised < best.penalised:
                best_values, best = values, res
            if progress is not None:
                progress(len(history), budget, best.penalised)
        return cache[values]

    start_values = tuple(current_value(sc, p) for p in plist)
    start_in = tuple(min(p.high, max(p.low, v)) for p, v in zip(plist, start_values))
    start = run(start_in)

    class _Budget(Exception):
        pass

    def fun(z: np.ndarray) -> float:
        if len(history) >= budget:
            raise _Budget
        return run(tuple(p.from_unit(zi) for p, zi in zip(plist, z))).penalised

    members = max(5, min(15 * n, budget // 5))
    popsize = max(1, math.ceil(members / n))
    try:
        differential_evolution(
            fun, [(0.0, 1.0)] * n, seed=seed, popsize=popsize, maxiter=max(1, budget // (popsize * n)),
            polish=False, tol=0.0, atol=0.0, x0=np.array([p.to_unit(v) for p, v in zip(plist, start_in)]),
            init="latinhypercube", updating="immediate", workers=1,
        )
    except _Budget:
        pass
    values = best_values
    tuned = with_values(sc, plist, values, controller)
    tuned = tuned.with_updates(disturbance={"seed": int(seeds[0])}).model_copy(update=dict(
        name=f"{sc.name}-tuned-{controller}",
        description=(f"{sc.name} with {controller} tuned by mpcsmc tune: {objective} averaged over seeds "
                     f"{','.join(map(str, seeds))} = "
                     + ("diverged" if best.diverged else repr(best.objective))),
    ))
    return TuneResult(
        controller=controller,
        params=dict(zip((p.name for p in plist), values)),
        objective=TunedObjective(name=objective, value=best.objective),
        # every evaluated point diverged: the result is marked, and J is null rather than the internal 1e30
        status="diverged" if best.diverged else "ok",
        penalised=None if best.diverged else best.penalised,
        chattering=best.chattering,
        effort=best.effort,
        per_seed=best.per_seed,
        evaluations=len(history),
        seeds=tuple(seeds),
        optimizer=Optimizer(method="scipy.optimize.differential_evolution", seed=seed, popsize=popsize,
                            budget=budget, tv_weight=TV_WEIGHT, effort_weight=EFFORT_WEIGHT),
        bounds={p.name: (p.low, p.high) for p in plist},
        # parameters ending at a bound of their range: the optimum may lie beyond it (said, not hidden)
        at_bound=bound_hits(plist, values),
        fixed=FIXED.get(controller, {}),
        # the start's figures belong to the point evaluated: the scenario's values clipped into the bounds
        start=TuneStart(params=dict(zip((p.name for p in plist), start_in)),
                        scenario_params=dict(zip((p.name for p in plist), start_values)),
                        objective=start.objective,
                        status="diverged" if start.diverged else "ok",
                        penalised=None if start.diverged else start.penalised),
        history=tuple(history),
        scenario=sc.name,
        tuned_scenario=tuned,
        scenario_toml=dump_scenario(tuned),
    )
