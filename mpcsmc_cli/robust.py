"""``mpcsmc robust``: how a design holds up across the motors it will meet.

The scenario's ``[uncertainty]`` section says which plant parameters vary and
how. :func:`run_robust` draws ``samples`` plants, runs every controller on
each (the controllers keep the nominal ``[model]``; every run uses the
scenario's noise seed ``disturbance.seed``, so sample i differs from the
nominal run only by its plant) and summarises:

Sampling (``method``; the unit cube by :mod:`scipy.stats.qmc`, seeded by ``seed``; besides the plant,
``implementation.delay_samples`` (integers low..high) and ``implementation.encoder_counts`` (one of its
values) may vary: an integer parameter takes floor(u n)-th of its n values)
    ``lhs`` Latin hypercube (default), ``sobol`` scrambled Sobol points in the
    Saltelli layout of SALib (``N (p + 2)`` samples, N = samples // (p + 2),
    so that first-order and total Sobol indices can be estimated), ``mc``
    plain Monte Carlo (``numpy.random.default_rng(seed)``), ``corners`` all
    2^p corners of the box. A unit coordinate u maps to the parameter by the
    inverse CDF of its distribution: uniform on [low, high], or the nominal
    times (1 + rel_std z) with z a standard normal truncated at ±trunc.
Metric distributions
    For every metric: the per-sample values (``None`` where the run
    diverged or the metric is undefined), mean, p05, p50, p95 and max. A
    diverged sample counts as +∞ (worse than any finite value), so a quantile
    that reaches the diverged samples, the max and the mean are ``None``
    (not meaningful), never a small number; the quantiles use numpy's
    ``linear`` method over all samples.
Spec probability
    The fraction of all samples (diverged ones fail) that meet every ``--spec``
    (``ISE<=1.2``, operators ``<=``, ``<``, ``>=``, ``>``; step figures of a step
    experiment as ``step.settling_time`` etc.); without ``--spec``, the
    scenario's ``[specs]`` (:func:`scenario_specs`).
Worst sample and local worst-case search
    The worst sample by the objective (the first spec's metric, else ISE;
    the first diverged sample if any). From the two worst samples, a bounded
    Nelder-Mead search (:func:`scipy.optimize.minimize`, ``method="Nelder-Mead"``
    on the unit box, at most ``worst_evals`` closed-loop runs in all, split
    between the starts; one task per controller on the same engine as the
    samples) maximises the objective over the parameter box; none when a
    sample diverged (divergence is the worst case).
Sensitivity
    Spearman's rank correlation of each parameter with the objective (diverged
    samples ranked worst); with ``method="sobol"`` also SALib's first-order and
    total Sobol indices (only when no sample diverged: the estimator needs
    finite values).
Linear robust stability
    For each sample: the plant linearised at rest and sampled as the run integrates
    it (:func:`mpcsmc_cli.plant.sampled_model`: forward Euler, or the RK4 sub-steps;
    in speed mode the (ω, i) subsystem, θ not fed back), closed with the nominal
    controller's linear part —
    PID: C(z) as simulated (:func:`~mpcsmc_cli.analysis.linear.pid_discrete_tf`);
    MPC: the unconstrained gain at rest (:func:`~mpcsmc_cli.analysis.linear.mpc_gain`);
    SMC: its gain inside the boundary layer at k = k0; hybrid: α K_mpc + (1 − α) K_smc(k0);
    open-loop: none (u = 0 is no feedback; ``stable_fraction`` null, shown n/a).
    ``stable_fraction`` is the fraction with spectral radius < 1; ``None`` for
    controllers without a known linear part.
"""

from __future__ import annotations

import itertools
import math
import warnings
from dataclasses import dataclass
from typing import Any, Callable, ClassVar, Sequence

import numpy as np

from pydantic import Field

from mpcsmc_cli.errors import InputError
from mpcsmc_cli.record import OmitNone
from mpcsmc_cli.scenario import PlantParams, Scenario, Uncertain, uncertainty_nominal
# the one spec type and its rules (home: specs.py; the study's callers import them from here too)
from mpcsmc_cli.specs import MetricSpec, parse_spec, scenario_specs, spec_applies, spec_metric_names  # noqa: F401
from mpcsmc_cli.stats import quantile_with_inf

METHODS = ("lhs", "sobol", "mc", "corners")
DEFAULT_SAMPLES = 64
DEFAULT_WORST_EVALS = 40
OBJECTIVE_DEFAULT = "ISE"
MAX_SAMPLES = 100_000
"""Most plants one study may sample (the payload keeps every per-sample value of every metric)."""
MAX_WORST_EVALS = 10_000
_PLANT_KEYS = tuple(PlantParams.model_fields)


# ---------------------------------------------------------------------------
# Sampling
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Parameter:
    """One uncertain parameter: its name, distribution and nominal value."""

    name: str
    uncertain: Uncertain
    nominal: float

    @property
    def bounds(self) -> tuple[float, float]:
        return self.uncertain.bounds(self.nominal)

    def from_unit(self, u: np.ndarray) -> np.ndarray:
        """The parameter values at unit coordinates u ∈ [0, 1] (inverse CDF)."""
        u = np.asarray(u, dtype=float)
        lo, hi = self.bounds
        if self.uncertain.dist == "integer":  # u in [0, 1) -> low..high, each integer as likely
            n = int(hi - lo) + 1
            return lo + np.minimum(np.floor(np.clip(u, 0.0, 1.0) * n), n - 1)
        if self.uncertain.dist == "choice":
            vals = np.asarray(self.uncertain.values, dtype=float)
            return vals[np.minimum(np.floor(np.clip(u, 0.0, 1.0) * len(vals)), len(vals) - 1).astype(int)]
        if self.uncertain.dist == "normal":
            from scipy.stats import truncnorm

            t = self.uncertain.trunc
            z = truncnorm.ppf(np.clip(u, 0.0, 1.0), -t, t)
            return self.nominal + abs(self.nominal) * self.uncertain.rel_std * z
        return lo + (hi - lo) * u


def parameters(scenario: Scenario) -> list[Parameter]:
    """The uncertain parameters of a scenario, in ``[uncertainty]`` order (InputError if none)."""
    entries = scenario.uncertainty.entries()
    if not entries:
        raise InputError(scenario.source, "uncertainty", None,
                         "the scenario has no [uncertainty] entries; add e.g. K = { rel = 0.2 } "
                         "(or --set 'uncertainty.K={rel=0.2}')")
    return [Parameter(name, unc, uncertainty_nominal(scenario, name)) for name, unc in entries.items()]


def unit_samples(method: str, n: int, d: int, seed: int) -> np.ndarray:
    """``(n_actual, d)`` points in the unit cube; ``n_actual`` differs from n for sobol and corners."""
    from scipy.stats import qmc

    if method == "lhs":
        return qmc.LatinHypercube(d=d, seed=seed).random(n)
    if method == "mc":
        return np.random.default_rng(seed).random((n, d))
    if method == "corners":
        return np.array(list(itertools.product((0.0, 1.0), repeat=d)))
    if method == "sobol":
        from SALib.sample import sobol as salib_sobol

        base = max(1, n // (d + 2))
        problem = {"num_vars": d, "names": [f"x{i}" for i in range(d)], "bounds": [[0.0, 1.0]] * d}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # N not a power of two: the balance warning of scipy/SALib
            return np.asarray(salib_sobol.sample(problem, base, calc_second_order=False, scramble=True, seed=seed))
    raise InputError("--method", "method", method, "must be one of " + ", ".join(METHODS))


def sample_scenario(scenario: Scenario, names: Sequence[str], values: Sequence[float]) -> Scenario:
    """The scenario of one sample: the plant (and disturbance amplitude) set to ``values``,
    the ``[model]`` pinned at the nominal model so the controllers keep believing in it."""
    plant = {n: float(v) for n, v in zip(names, values) if n in _PLANT_KEYS}
    model = scenario.model_plant.model_dump()
    updates: dict[str, dict[str, Any]] = {"plant": plant, "model": model}
    dist = {key: float(values[list(names).index(name)])
            for name, key in (("disturbance_amplitude", "amplitude"), ("disturbance_offset", "offset"))
            if name in names}
    if dist:
        updates["disturbance"] = dist
    implementation = {n.split(".", 1)[1]: int(round(float(v))) for n, v in zip(names, values)
                      if n.startswith("implementation.")}
    if implementation:  # an implementation we may ship: the delay, the encoder
        updates["implementation"] = implementation
    return scenario.with_updates(**updates)


# ---------------------------------------------------------------------------
# The records of a study (``robust.json``, ``robust --json``)
# ---------------------------------------------------------------------------


class SampleRun(OmitNone):
    """One closed loop of one sample (:func:`run_sample`): its status and metrics (None where not meaningful)."""

    status: str = Field(description='"ok", or how the run ended (e.g. "diverged")')
    metrics: dict[str, float | None] = Field(description="metric name (step figures as step.<name>) -> value")
    message: str | None = Field(None, description="why the run did not complete")


class MetricDistribution(OmitNone):
    """One metric over the samples (:func:`metric_summary`); a diverged sample counts as +∞."""

    mean: float | None = Field(None, description="mean over the samples (None when a diverged sample reaches it)")
    p05: float | None = Field(None, description="5 % quantile (numpy linear)")
    p50: float | None = Field(None, description="median")
    p95: float | None = Field(None, description="95 % quantile")
    max: float | None = Field(None, description="largest value")
    values: tuple[float | None, ...] = Field((), description="per sample (None: diverged or undefined)")


class UncertainParameter(OmitNone):
    """One sampled parameter: its range, distribution and the value of every sample."""

    nominal: float | int = Field(description="the scenario's value")
    low: float | int | None = Field(None, description="lower end of its range")
    high: float | int | None = Field(None, description="upper end of its range")
    dist: str = Field("", description="uniform, normal, integer or choice")
    values: tuple[float, ...] = Field((), description="the value of each sample")


class WorstSample(OmitNone):
    """The worst sample of one controller by the objective (the first diverged one if any)."""

    sample: int = Field(ge=0, description="its index")
    parameters: dict[str, float] = Field(description="its parameter values")
    metrics: dict[str, float | None] = Field(description="its metrics")
    diverged: bool = Field(description="its run diverged")
    objective: str = Field(description="the metric it is worst by")


class WorstSearch(OmitNone):
    """The local worst-case search (:func:`worst_case_search`, :func:`worst_case_from_samples`)."""

    method: str = Field(description="the search, as a sentence")
    evaluations: int = Field(ge=0, description="closed-loop runs spent")
    max_evaluations: int = Field(ge=0, description="the budget")
    objective: str = Field(description="the metric made worse")
    start_value: float | None = Field(None, description="the objective at the (first) start")
    value: float | None = Field(None, description="the objective at the worst plant found (None: diverged)")
    diverged: bool = Field(False, description="the worst plant found diverges")
    improved: bool = Field(False, description="worse than the worst sample")
    parameters: dict[str, float] = Field(default_factory=dict, description="the worst plant found")
    metrics: dict[str, float | None] | None = Field(None, description="its metrics (None: none better than the start)")
    starts: tuple[int, ...] | None = Field(None, description="the samples searched from (absent for one search)")

    omit_when_none: ClassVar[tuple[str, ...]] = ("starts",)


class SobolIndex(OmitNone):
    """SALib's first-order and total Sobol indices of one parameter, with their 95 % confidence."""

    S1: float = Field(description="first-order index")
    ST: float = Field(description="total index")
    S1_conf: float = Field(description="95 % confidence of S1")
    ST_conf: float = Field(description="95 % confidence of ST")


class RobustRow(OmitNone):
    """One controller of a robustness study.

    ``metrics``: per metric, :func:`metric_summary` over the samples; ``worst``: the worst sample;
    ``worst_search``: the local worst-case search from it (:func:`worst_case_from_samples`; None in
    files written before it); ``stable_fraction`` / ``spectral_radius``: the linear robust stability
    (None for the open loop).
    """

    controller: str = Field(description="the controller")
    metrics: dict[str, MetricDistribution] = Field(description="metric name -> distribution over the samples")
    diverged: int = Field(ge=0, description="samples whose run diverged")
    spec_probability: float | None = Field(None, description="share of samples meeting every spec (None: n/a)")
    worst: WorstSample = Field(description="the worst sample")
    worst_search: WorstSearch | None = Field(None, description="the worst plant the local search found")
    stable_fraction: float | None = Field(None, description="share of sampled plants the linear part stabilises")
    spectral_radius: tuple[float, ...] | None = Field(None, description="per sample, of the linear closed loop")


class RobustStudy(OmitNone):
    """A robustness study (:func:`run_robust`): the samples, one :class:`RobustRow` per controller,
    the sensitivities; ``to_json()`` is ``robust.json`` / the ``--json`` object.

    ``sobol_indices`` is there with ``method="sobol"`` only (None per controller where a sample
    diverged); ``sobol_note`` says why no index is estimated (None when they are); neither is in the
    JSON of another method, nor an empty note.
    """

    scenario: str = Field(description="the scenario's name")
    method: str = Field(description="lhs, sobol, mc or corners")
    samples: int = Field(ge=1, description="plants sampled")
    seed: int = Field(ge=0, description="seed of the sampling")
    noise_seed: int = Field(description="the disturbance noise seed every run uses")
    objective: str = Field("ISE", description="the metric the worst case and the sensitivity are of")
    specs: tuple[str, ...] = Field((), description="the specs, as written")
    parameters: dict[str, UncertainParameter] = Field(description="parameter name -> its samples")
    rows: tuple[RobustRow, ...] = Field(description="one row per controller")
    sensitivity: dict[str, dict[str, float | None]] = Field(
        default_factory=dict, description="controller -> parameter -> Spearman rank correlation with the objective")
    notes: tuple[str, ...] = Field((), description="how to read the study")
    sobol_indices: dict[str, dict[str, SobolIndex] | None] | None = Field(
        None, description="controller -> parameter -> Sobol indices (method sobol)")
    sobol_note: str | None = Field(None, description="why no Sobol index is estimated")

    def omitted(self) -> tuple[str, ...]:
        if self.method != "sobol":
            return ("sobol_indices", "sobol_note")
        return () if self.sobol_note else ("sobol_note",)

    def row(self, controller: str) -> RobustRow | None:
        """The row of ``controller`` (None when it was not studied)."""
        return next((r for r in self.rows if r.controller == controller), None)


# ---------------------------------------------------------------------------
# Running
# ---------------------------------------------------------------------------


def run_sample(scenario: Scenario, controller: str, names: Sequence[str], values: Sequence[float]) -> SampleRun:
    """One closed loop of one sample: its status and metrics (None where not meaningful)."""
    from mpcsmc_cli.simulation import simulate

    return _sample_result(simulate(sample_scenario(scenario, names, values), controller))


def _sample_result(res) -> SampleRun:
    """The :class:`SampleRun` of one run (metrics None where not meaningful)."""
    ok = res.status == "ok"
    metrics = {k: (float(v) if ok and v is not None and math.isfinite(v) else None)
               for k, v in flat_metrics(res.metrics).items()}
    return SampleRun(status=res.status, metrics=metrics, message=res.message)


def flat_metrics(metrics: dict[str, Any]) -> dict[str, Any]:
    """A run's metrics with the ``step`` block of a step experiment flattened to ``step.<name>``."""
    out: dict[str, Any] = {}
    for k, v in metrics.items():
        if isinstance(v, dict):
            out.update({f"{k}.{kk}": vv for kk, vv in v.items()})
        else:
            out[k] = v
    return out


metric_names = spec_metric_names
"""Every metric a robust study can summarise or a ``--spec`` can name (:func:`mpcsmc_cli.specs.spec_metric_names`)."""


def evaluate_batch(scenario: Scenario, controller: str, names: Sequence[str],
                   rows: Sequence[Sequence[float]]) -> list[SampleRun]:
    """One task: a batch of samples (rows of parameter values) under one controller, :func:`run_sample` each.

    From :data:`~mpcsmc_cli.simulation.BATCH_MIN_RUNS` samples on (a ``--batch-size`` that large, or
    a cluster's batches) they advance together (:func:`mpcsmc_cli.simulation.simulate_batch`, one
    plant per run; the same results as :func:`run_sample` one by one, to the bit, the MPC laws' too:
    with or without the C solve, :mod:`mpcsmc_cli.controllers.mpc`), unless the disturbance amplitude
    is sampled too (the batch shares the disturbance): then one after the other.
    """
    from mpcsmc_cli.simulation import BATCH_MIN_RUNS, simulate_batch

    # one run after the other: cheaper below BATCH_MIN_RUNS; and a batch shares the disturbance and the
    # implementation, so samples of those run alone
    if len(rows) < BATCH_MIN_RUNS or any(n in ("disturbance_amplitude", "disturbance_offset")
                                         or n.startswith("implementation.") for n in names):
        return [run_sample(scenario, controller, names, row) for row in rows]

    samples = [sample_scenario(scenario, names, row) for row in rows]
    # every sample differs from the first in [plant] alone (the model is pinned at the nominal one)
    runs = simulate_batch(samples[0], controller, [scenario.disturbance.seed] * len(samples),
                          plants=[sc.plant for sc in samples], keep_trajectory=False)
    return [_sample_result(res) for res in runs]


#: Most samples in one task. A task of BATCH_MIN_RUNS samples or more advances them as one batch
#: (:func:`evaluate_batch`), whose per-sample numpy calls are paid once a task: locally up to 250 (the
#: paper-like 10 s runs of a hybrid batch of 250 take about a second, so Ctrl-C, which waits for the
#: running tasks, stays quick); on a cluster 50, so the scheduler spreads the work.
LOCAL_BATCH_MAX = 250
CLUSTER_BATCH_MAX = 50
#: Tasks per worker and controller the samples are cut into (below the caps): enough to balance the
#: workers, few enough that each task is a large batch.
TASKS_PER_WORKER = 2


def _batches(n: int, workers: int, batch_size: int | None, cap: int) -> list[slice]:
    size = batch_size or max(1, min(cap, math.ceil(n / max(1, TASKS_PER_WORKER * workers))))
    return [slice(i, min(n, i + size)) for i in range(0, n, size)]


# ---------------------------------------------------------------------------
# Statistics
# ---------------------------------------------------------------------------


def metric_summary(values: Sequence[float | None], diverged: Sequence[bool]) -> MetricDistribution:
    """mean, p05, p50, p95, max and the values; diverged samples count as +∞ (see the module docstring)."""
    vals = [None if d else v for v, d in zip(values, diverged)]
    defined = [v for v, d in zip(vals, diverged) if not d and v is not None]
    if not defined:
        return MetricDistribution(values=vals)
    arr = np.array([math.inf if v is None else v for v in vals], dtype=float)
    quantiles = {}
    for key, q in (("p05", 0.05), ("p50", 0.5), ("p95", 0.95)):
        x = quantile_with_inf(arr, q)
        quantiles[key] = x if math.isfinite(x) else None
    finite = bool(np.all(np.isfinite(arr)))
    return MetricDistribution(mean=float(np.mean(arr)) if finite else None, **quantiles,
                              max=float(np.max(arr)) if finite else None, values=vals)


def _objective_values(results: Sequence[SampleRun], metric: str, sense: int = 1) -> np.ndarray:
    """The badness per sample, ``sense`` × the objective (larger is worse), +∞ for diverged or undefined."""
    return np.array([sense * r.metrics.get(metric) if r.status == "ok" and r.metrics.get(metric) is not None
                     else math.inf for r in results], dtype=float)


def spearman(params: np.ndarray, y: np.ndarray) -> list[float | None]:
    """Spearman's ρ of each column of ``params`` with ``y`` (None when either is constant)."""
    from scipy.stats import rankdata

    ry = rankdata(y)
    out: list[float | None] = []
    for j in range(params.shape[1]):
        rx = rankdata(params[:, j])
        if np.std(rx) == 0 or np.std(ry) == 0:
            out.append(None)
            continue
        out.append(float(np.corrcoef(rx, ry)[0, 1]))
    return out


SOBOL_MIN_BASE = 32
"""Fewest base samples N (``samples`` = N (p + 2)) for which Sobol indices are estimated at all: below it
SALib's estimates range far outside [0, 1] (−1.1 and 3.8 from N = 7) with confidence intervals as wide;
the sample is then too small to say anything, and no index is shown."""


def sobol_note(n_samples: int, d: int) -> str:
    """Why no Sobol index is estimated from ``n_samples`` runs of ``d`` parameters, or "" when they are."""
    base = n_samples // (d + 2)
    if base >= SOBOL_MIN_BASE:
        return ""
    return (f"no Sobol indices: {n_samples} samples are N = {base} base samples of {d} parameters, fewer than "
            f"{SOBOL_MIN_BASE}; the estimates would not be meaningful (use --samples {SOBOL_MIN_BASE * (d + 2)} "
            "or more)")


def sobol_indices(y: np.ndarray, names: Sequence[str], seed: int) -> dict[str, SobolIndex] | None:
    """First-order and total Sobol indices (SALib) of y over the Saltelli sample, each with its 95 %
    bootstrap confidence half-width (``S1_conf``, ``ST_conf``); None if y is not finite, or when the
    sample has fewer than :data:`SOBOL_MIN_BASE` base samples (:func:`sobol_note`)."""
    if sobol_note(len(y), len(names)):
        return None
    if not np.all(np.isfinite(y)) or np.std(y) == 0:
        return None
    from SALib.analyze import sobol as salib_sobol

    d = len(names)
    problem = {"num_vars": d, "names": list(names), "bounds": [[0.0, 1.0]] * d}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        si = salib_sobol.analyze(problem, y, calc_second_order=False, num_resamples=100, seed=seed,
                                 print_to_console=False)
    return {n: SobolIndex(**{k: float(si[k][j]) for k in SobolIndex.model_fields}) for j, n in enumerate(names)}


# ---------------------------------------------------------------------------
# Linear robust stability
# ---------------------------------------------------------------------------


def linear_feedback(scenario: Scenario, controller: str):
    """The nominal controller's linear part at rest: ``("state", K)`` (u = −K x), ``("pid", C_ss)``
    (C(z) as a discrete state space), or None when it has none known or none at all (the open
    loop, u = 0: its stability is the plant's, not a loop's)."""
    from mpcsmc_cli.analysis import linear as lin

    x_rest = lin.operating_point(0.0)
    if controller == "pid":
        import control

        return "pid", control.ss(lin.pid_discrete_tf(scenario))
    if controller == "open-loop":
        return None  # u = 0 is no feedback: θ integrates ω, so "linearly stable" does not apply (n/a)
    if controller in ("mpc", "smc", "hybrid"):
        k_smc = lin.smc_linear_gain(scenario, x_rest, scenario.smc.k0)
        if controller == "smc":
            return "state", k_smc
        k_mpc = np.asarray(lin.mpc_gain(scenario, x_rest)["K"], dtype=float)
        if controller == "mpc":
            return "state", k_mpc
        a = scenario.hybrid.alpha
        return "state", a * k_mpc + (1 - a) * k_smc
    return None


def spectral_radius(plant: PlantParams, simulation, feedback, quantity: str = "position") -> float:
    """max |eig| of the sampled plant at rest closed with ``feedback``.

    The plant is sampled as the run integrates it (:func:`mpcsmc_cli.plant.sampled_model` of
    ``simulation``, the scenario's ``[simulation]``: forward Euler, or the RK4 sub-steps).
    The PID closes on the tracked output (θ, or ω when ``quantity = "speed"``). In speed
    mode the loop is the (ω, i) subsystem: θ is not fed back (it only integrates ω), so its
    integrator's eigenvalue 1 belongs to no loop and is left out, as ``analyze`` does.
    """
    from mpcsmc_cli.plant import linearize, sampled_model
    from mpcsmc_cli.tracking import output_row

    A, B, _, _ = linearize(np.zeros(3), plant, with_friction=True)
    C = output_row(quantity)
    keep = slice(1, None) if quantity == "speed" else slice(None)
    A, B, C = A[keep, keep], B[keep], C[:, keep]
    Ad, Bd, _ = sampled_model(A, B, simulation)
    if not (np.all(np.isfinite(Ad)) and np.all(np.isfinite(Bd))):
        return math.inf  # a sampled parameter so extreme the linearisation overflows: not shown as stable
    if feedback[0] == "state":
        feedback = ("state", np.asarray(feedback[1], dtype=float).ravel()[keep])
    kind, gain = feedback
    if kind == "state":
        ev = np.linalg.eigvals(Ad - Bd @ np.atleast_2d(gain))
    else:
        # u = C(z) e, e = r − y = −C x: controller state x_c, u = Cc x_c + Dc e, x_c+ = Ac x_c + Bc e
        Ac, Bc, Cc, Dc = (np.asarray(m, dtype=float) for m in (gain.A, gain.B, gain.C, gain.D))
        n_c = Ac.shape[0]
        top = np.hstack([Ad - Bd @ Dc @ C, Bd @ Cc])
        bottom = np.hstack([-Bc @ C, Ac])
        ev = np.linalg.eigvals(np.vstack([top, bottom])) if n_c else np.linalg.eigvals(Ad - Bd @ Dc @ C)
    return float(np.max(np.abs(ev)))


# ---------------------------------------------------------------------------
# Worst-case search
# ---------------------------------------------------------------------------


def worst_case_search(scenario: Scenario, controller: str, params: Sequence[Parameter], start_unit: np.ndarray,
                      start_value: float, objective: str, max_evals: int,
                      start_diverged: bool = False, sense: int = 1) -> WorstSearch:
    """Make the objective worse from the worst sample by a bounded Nelder-Mead on the unit box.

    ``sense`` says which way is worse: +1 a larger value (an ISE, a ``<=`` spec), −1 a smaller
    one (a ``>=`` spec: the worst plant is the one closest to failing it, or failing most);
    ``start_value`` is the start's badness, sense × value. At most ``max_evals`` closed-loop runs
    (``options={"maxfev": max_evals}``); the initial simplex is the start and a step of 0.1 along
    each axis towards the interior. A diverged run scores +∞ badness (the search stops there).
    """
    from scipy.optimize import minimize

    names = [p.name for p in params]
    d = len(params)
    # a diverged start is itself the worst case found: marked diverged, not an unknown '-' (an infinite
    # start value can also be an undefined metric, e.g. a settling time never reached: not a divergence)
    best_value, best_unit = start_value, np.asarray(start_unit, dtype=float)
    best_metrics: dict[str, float | None] | None = None
    best_status = "diverged" if start_diverged else "ok"
    evals = 0

    class _Diverged(Exception):
        pass

    def run(u: np.ndarray) -> float:
        nonlocal evals, best_value, best_unit, best_metrics, best_status
        evals += 1
        u = np.clip(u, 0.0, 1.0)
        values = [float(p.from_unit(u[j])) for j, p in enumerate(params)]
        r = run_sample(scenario, controller, names, values)
        v = r.metrics.get(objective) if r.status == "ok" else None
        v = math.inf if v is None else sense * float(v)  # badness: larger is worse
        if v > best_value or best_metrics is None and v >= best_value:
            best_value, best_unit, best_metrics, best_status = v, u.copy(), r.metrics, r.status
        if not math.isfinite(v):
            raise _Diverged
        return -v

    if max_evals > 0 and math.isfinite(start_value):
        x0 = np.asarray(start_unit, dtype=float)
        simplex = [x0]
        for j in range(d):
            step = np.zeros(d)
            step[j] = -0.1 if x0[j] > 0.5 else 0.1
            simplex.append(np.clip(x0 + step, 0.0, 1.0))
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                minimize(run, x0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * d,
                         options={"maxfev": max_evals, "initial_simplex": np.array(simplex),
                                  "xatol": 1e-3, "fatol": 1e-9})
        except _Diverged:
            pass
    u = best_unit
    improved = best_metrics is not None and best_value > start_value
    return WorstSearch(
        method=("Nelder-Mead on the unit box (scipy.optimize.minimize), "
                + ("maximising " if sense > 0 else "minimising ") + objective),
        evaluations=evals,
        max_evaluations=max_evals,
        objective=objective,
        start_value=sense * start_value if math.isfinite(start_value) else None,
        value=sense * best_value if math.isfinite(best_value) else None,
        diverged=best_status != "ok",
        improved=bool(improved or best_status != "ok"),
        parameters={p.name: float(p.from_unit(u[j])) for j, p in enumerate(params)},
        metrics=best_metrics,
    )


SEARCH_STARTS = 2
"""The worst-case search starts from this many of the worst samples, splitting its budget."""


def worst_case_from_samples(scenario: Scenario, controller: str, params: Sequence[Parameter], unit: np.ndarray,
                            y: np.ndarray, objective: str, max_evals: int,
                            diverged: Sequence[bool] | None = None, sense: int = 1) -> WorstSearch:
    """:func:`worst_case_search` from the :data:`SEARCH_STARTS` worst samples (budget split evenly).

    ``y`` is each sample's badness, ``sense`` × its value (+∞ where diverged or undefined).

    If a sample diverged there is nothing to search for (the worst case is
    divergence): no runs are spent. The result is the worst plant over all starts,
    with ``starts`` the sample indices searched from.
    """
    order = [int(i) for i in np.argsort(-y, kind="stable")]
    if not len(order):
        raise ValueError("no samples")
    starts = order[: max(1, min(SEARCH_STARTS, len(order)))] if math.isfinite(y[order[0]]) else order[:1]
    per_start = max_evals // len(starts) if max_evals > 0 else 0
    results = []
    for k, i in enumerate(starts):
        budget = per_start + (max_evals - per_start * len(starts) if k == 0 else 0)
        results.append(worst_case_search(scenario, controller, params, unit[i], float(y[i]), objective, budget,
                                         start_diverged=bool(diverged[i]) if diverged is not None else False,
                                         sense=sense))
    best = max(results, key=lambda r: math.inf if r.diverged else
               (sense * r.value if r.value is not None else -math.inf))
    worst_sampled = float(y[starts[0]])
    if best.diverged:
        improved = math.isfinite(worst_sampled)  # found a diverging plant where no sample diverged
    else:
        improved = best.value is not None and sense * best.value > worst_sampled
    return best.model_copy(update=dict(
        starts=tuple(starts), evaluations=sum(r.evaluations for r in results), max_evaluations=max_evals,
        start_value=results[0].start_value, improved=bool(improved)))


# ---------------------------------------------------------------------------
# The whole study
# ---------------------------------------------------------------------------


def check_controllers(names: Sequence[str]) -> list[str]:
    """The controllers' names, checked against every controller the package has (nmpc and dsmc too)."""
    from mpcsmc_cli.controllers import ALL_CONTROLLER_NAMES as CONTROLLER_NAMES

    out = []
    for n in names:
        if n not in CONTROLLER_NAMES:
            from mpcsmc_cli.scenario import _suggest

            raise InputError("--controllers", "controllers", n, "unknown controller" + _suggest(n, CONTROLLER_NAMES)
                             + " (known: " + ", ".join(CONTROLLER_NAMES) + ")")
        if n not in out:
            out.append(n)
    if not out:
        raise InputError("--controllers", "controllers", "", "needs at least one controller")
    return out


def run_robust(
    scenario: Scenario,
    samples: int = DEFAULT_SAMPLES,
    controllers: Sequence[str] = ("hybrid", "mpc", "smc", "pid", "open-loop"),
    method: str = "lhs",
    seed: int = 0,
    jobs: int = 1,
    address: str | None = None,
    specs: Sequence[MetricSpec] = (),
    worst_evals: int = DEFAULT_WORST_EVALS,
    batch_size: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> RobustStudy:
    """Run the robustness study (see the module docstring); ``.to_json()`` is the ``--json`` payload.

    Parameters
    ----------
    scenario : Scenario
        With an ``[uncertainty]`` section.
    samples : int
        Number of plants (``corners``: ignored, 2^p; ``sobol``: rounded down to N (p + 2)).
    controllers : sequence of str
    method : {"lhs", "sobol", "mc", "corners"}
    seed : int
        Seed of the sampling (the noise seed is ``scenario.disturbance.seed``).
    jobs : int
        Local worker processes (1: in this process).
    address : str, optional
        A Dask scheduler; the result is the local run's (its larger batches can move mpc and
        hybrid metrics in their last digits: :func:`evaluate_batch`).
    specs : sequence of MetricSpec
        The ``--spec`` requirements (default: the scenario's ``[specs]``). A spec applies to the
        controllers whose runs have its metric (:func:`spec_applies`); a row's ``spec_probability``
        is the fraction of samples meeting every spec that applies to it, None when none does
        (n/a). A ``--spec`` on a step figure that applies to no controller is an InputError.
    worst_evals : int
        Closed-loop runs the local worst-case search may spend per controller (0: none).
    batch_size : int, optional
        Samples per task, one controller per task (default: about four tasks per
        worker, at most :data:`LOCAL_BATCH_MAX` locally, :data:`CLUSTER_BATCH_MAX` on a cluster).
    progress : callable, optional
        ``progress(done, total)`` in tasks: the batches, then one worst-case search per controller.
    """
    from mpcsmc_cli.exec.tasks import run_tasks

    if method not in METHODS:
        raise InputError("--method", "method", method, "must be one of " + ", ".join(METHODS))
    if not 1 <= samples <= MAX_SAMPLES:
        raise InputError("--samples", "samples", samples, f"must be between 1 and {MAX_SAMPLES}")
    if not 0 <= seed < 2**32:
        raise InputError("--seed", "seed", seed, "must be between 0 and 2^32 - 1")
    if not 0 <= worst_evals <= MAX_WORST_EVALS:
        raise InputError("--worst-evals", "worst-evals", worst_evals, f"must be between 0 and {MAX_WORST_EVALS}")
    controllers = check_controllers(controllers)
    for sp in specs:  # a step figure asked of runs none of which is a step experiment: nothing could meet it
        if not any(spec_applies(sp, scenario, c) for c in controllers):
            raise InputError("--spec", "spec", sp.text(),
                             f"a step figure needs a step experiment (reference.kind = 'step', or open-loop "
                             f"with open_loop.kind = 'step' and open_loop.u != 0); {scenario.name}'s reference is {scenario.reference.kind!r}"
                             f" and the controllers are {', '.join(controllers)}")
    if not specs:
        specs = scenario_specs(scenario)
    params = parameters(scenario)
    names = [p.name for p in params]
    d = len(params)
    if method == "corners" and d > 12:
        raise InputError("--method", "method", method, f"corners of {d} parameters are 2^{d} runs; use lhs")
    unit = unit_samples(method, samples, d, seed)
    values = np.column_stack([p.from_unit(unit[:, j]) for j, p in enumerate(params)])
    n = values.shape[0]
    rows = [tuple(float(v) for v in values[i]) for i in range(n)]

    # every law batches: a batch equals its single runs to the bit (the MPC laws' too, with or without C)
    slices = _batches(n, 1, batch_size, CLUSTER_BATCH_MAX) if address else _batches(n, jobs, batch_size,
                                                                                     LOCAL_BATCH_MAX)
    tasks = [(evaluate_batch, (scenario, c, names, rows[s])) for c in controllers for s in slices]
    n_search = len(controllers) if worst_evals > 0 else 0
    total = len(tasks) + n_search

    def phase(offset: int):
        if progress is None:
            return None
        return lambda done, _total: progress(offset + done, total)

    batched = run_tasks(tasks, jobs=jobs, address=address, progress=phase(0))
    # back in sample order: {controller: [result of sample 0, 1, ...]} (tasks: controller-major, then slices)
    by_controller: dict[str, list[SampleRun]] = {c: [] for c in controllers}
    for (_fn, (_sc, c, _names, _rows)), results in zip(tasks, batched):
        by_controller[c].extend(results)

    # the first spec that applies to some controller (a step figure of no step experiment measures nothing)
    first = next((sp for sp in specs if any(spec_applies(sp, scenario, c) for c in controllers)), None)
    objective = first.metric if first is not None else OBJECTIVE_DEFAULT
    # which way is worse: a larger value, but for a '>=' / '>' spec a smaller one (closest to failing it)
    sense = -1 if first is not None and first.op in (">=", ">") else 1
    Ts = scenario.simulation.Ts
    # each sample's badness (larger is worse; +inf where diverged or undefined)
    objectives = {c: _objective_values(by_controller[c], objective, sense) for c in controllers}
    # the local worst-case searches: one task per controller, on the same engine (a search is serial inside)
    search_tasks = [(worst_case_from_samples, (scenario, c, params, unit, objectives[c], objective, worst_evals,
                                               [r.status != "ok" for r in by_controller[c]], sense))
                    for c in controllers]
    if n_search:
        searches = dict(zip(controllers, run_tasks(search_tasks, jobs=jobs, address=address,
                                                   progress=phase(len(tasks)))))
    else:
        searches = {c: worst_case_from_samples(*args) for c, (_fn, args) in zip(controllers, search_tasks)}
    out_rows, sensitivity, sobol = [], {}, {}
    for c in controllers:
        res = by_controller[c]
        diverged = [r.status != "ok" for r in res]
        wanted = {objective, *(sp.metric for sp in specs)}  # shown even where undefined (no step block)
        present = [m for m in metric_names() if m in wanted or any(m in r.metrics for r in res)]
        metrics = {m: metric_summary([r.metrics.get(m) for r in res], diverged) for m in present}
        spec_probability = None  # no spec, or none applies to this controller (n/a)
        applied = [sp for sp in specs if spec_applies(sp, scenario, c)]
        if applied:
            spec_probability = float(np.mean([all(s.met(r.metrics.get(s.metric)) if r.status == "ok" else False
                                                  for s in applied) for r in res]))
        y = objectives[c]
        worst_i = int(np.argmax(y))  # the first maximum: the first diverged sample if any
        worst = WorstSample(sample=worst_i, parameters=dict(zip(names, rows[worst_i])),
                            metrics=res[worst_i].metrics, diverged=diverged[worst_i], objective=objective)
        search = searches[c]
        feedback = linear_feedback(scenario, c)
        if feedback is None:
            radii, stable_fraction = None, None
        else:
            radii = [spectral_radius(sample_scenario(scenario, names, row).plant, scenario.simulation, feedback,
                                     scenario.reference.quantity) for row in rows]
            stable_fraction = float(np.mean([r < 1.0 for r in radii]))
        rho = spearman(values, sense * y)  # of the metric itself (a diverged sample ranked worst either way)
        sensitivity[c] = dict(zip(names, rho))
        if method == "sobol":
            sobol[c] = sobol_indices(sense * y, names, seed)
        out_rows.append(RobustRow(
            controller=c, metrics=metrics, diverged=int(sum(diverged)), spec_probability=spec_probability,
            worst=worst, worst_search=search, stable_fraction=stable_fraction,
            spectral_radius=None if radii is None else tuple(radii),
        ))
    notes = [
            "every controller runs on the same samples with the nominal [model] and the noise seed "
            f"{scenario.disturbance.seed}; values[i] of every metric belongs to sample i of parameters",
            "a diverged sample's metrics are null and it counts as +inf in the quantiles, the max and the mean "
            "(null when reached); it never meets a spec",
            "sensitivity: Spearman rank correlation of each parameter with " + objective
            + " (diverged samples ranked worst)",
            "stable_fraction: the fraction of samples whose plant, linearised at rest and sampled as the run "
            "integrates it (forward Euler, or the RK4 sub-steps), is stable under the nominal controller's linear "
            "part (in speed mode the (ω, i) loop: θ is not fed back); null (n/a) for the open loop, which has "
            "no feedback",
    ]
    note = sobol_note(n, len(names)) if method == "sobol" else ""
    if note:
        notes.append(note)
    return RobustStudy(
        scenario=scenario.name, method=method, samples=n, seed=seed, noise_seed=scenario.disturbance.seed,
        objective=objective, specs=tuple(s.text() for s in specs),
        parameters={p.name: UncertainParameter(nominal=p.nominal, low=p.bounds[0], high=p.bounds[1],
                                               dist=p.uncertain.dist, values=[float(v) for v in values[:, j]])
                    for j, p in enumerate(params)},
        rows=tuple(out_rows), sensitivity=sensitivity, notes=tuple(notes),
        sobol_indices=sobol if method == "sobol" else None, sobol_note=note or None,
    )


def save_robust(study: RobustStudy, scenario: Scenario, dest, argv: list[str] | None = None,
                force: bool = False) -> None:
    """Write ``robust.json``, the resolved ``scenario.toml`` and ``provenance.json`` atomically to ``dest``.

    ``dest`` is replaced only when an earlier ``robust`` wrote it, or with ``force``
    (:func:`mpcsmc_cli.results.check_output_destination`).
    """
    from pathlib import Path

    from mpcsmc_cli.results import atomic_folder, dumps_json, provenance
    from mpcsmc_cli.scenario import dump_scenario

    with atomic_folder(Path(dest), "robust", force) as tmp:
        (tmp / "robust.json").write_text(dumps_json(study.to_json()), encoding="utf-8")
        (tmp / "scenario.toml").write_text(dump_scenario(scenario), encoding="utf-8")
        (tmp / "provenance.json").write_text(dumps_json(provenance(study.seed, argv)), encoding="utf-8")


__all__ = ["METHODS", "MetricDistribution", "MetricSpec", "Parameter", "RobustRow", "RobustStudy", "SampleRun", "WorstSearch", "evaluate_batch", "linear_feedback", "metric_summary",
           "parameters", "parse_spec", "run_robust", "run_sample", "sample_scenario", "save_robust",
           "spec_applies", "spearman", "spectral_radius", "unit_samples", "worst_case_search"]
