"""Controllers side by side over seeds, against a baseline and the paper's table.

:func:`run_comparison` runs every controller on one scenario for every seed,
each seed giving the *same* disturbance realisation to every controller
(``simulate(..., seed=s)``), through :func:`mpcsmc_cli.runner.run_all` (in
parallel over processes), and :func:`summarize` turns the runs into the
comparison (the ``mpcsmc compare --json`` output). The statistics are
:mod:`mpcsmc_cli.stats`', the paper's table :func:`mpcsmc_cli.paper.paper_table`;
:func:`mpcsmc_cli.results.save_comparison` / :func:`~mpcsmc_cli.studies.compare.load_comparison`
write and read a comparison folder::

    DIR/comparison.json               the payload
    DIR/scenario.toml                 the fully resolved scenario
    DIR/analysis.json                 the ``analyze`` dict, when one was computed
    DIR/provenance.json               package versions, command line, time
    DIR/runs/<controller>/seed-<s>/   every run, a ``simulate --out`` run folder

Statistics (n = number of seeds, x_s the metric of seed s)
---------------------------------------------------------
mean
    (1/n) Σ x_s.
ci95
    Two-sided 95 % Student-t interval of the mean over seeds,
    mean ± t_{0.975, n−1} · sd / √n with the sample standard deviation
    (ddof = 1). Undefined (``null``) with a single seed.
relative (percent)
    100 · (mean_c − mean_b) / mean_b, c the controller, b the baseline;
    negative means the controller has the lower (better) value. ``null`` where
    mean_b = 0.
relative_ci95 (percent, paired)
    The seeds pair the runs (same disturbance), so the interval is that of
    the per-seed differences D_s = x_{c,s} − x_{b,s}: mean(D) ± t · sd(D) / √n,
    expressed relative to the baseline *mean*: 100 · [lo, hi] / mean_b.
    mean(D) = mean_c − mean_b, so the interval is centred on ``relative``.
    The baseline mean is treated as a fixed scale (its own uncertainty is not
    propagated). ``null`` with one seed or mean_b = 0.
winners
    Every metric in :data:`LOWER_IS_BETTER` is "lower is better"
    (all metrics except the adaptive-gain values ``k_final`` and ``k_peak``,
    which are reported but not ranked). The winner is the controller with the
    lowest mean, as a list (ties share). For tracking metrics every row
    competes, the unpowered ``open-loop`` row included; for effort metrics and
    ``mpc_fallbacks`` open-loop is left out (u ≡ 0 wins those trivially).
flags
    ``worse_than_open_loop``: a controller whose mean on a tracking metric
    (:data:`TRACKING_METRICS`) is above the open-loop mean; ``significant``
    says whether the paired 95 % interval of the difference excludes zero.
    ``diverged``: a run that left the divergence bound (its metrics are
    ``null``: a truncated run is not comparable, and so is the mean).
bound_ratio
    mean_c / bound for ISE, IAE, ITAE, where the bound is
    ``mpcsmc_cli.analysis.preview_optimal_bound(scenario)`` (the best any
    controller could do with perfect preview). ``null`` when the analysis
    package is not available or the bound was skipped. The bound leaves the
    disturbance noise out (no controller can know it in advance), so a mean
    slightly below 1 can occur by chance, mostly on short runs.

The paper's table (scenario ``paper`` only) is described in :func:`mpcsmc_cli.paper.paper_table`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from mpcsmc_cli.controllers import ALL_CONTROLLER_NAMES, CONTROLLER_NAMES
from mpcsmc_cli.errors import InputError
from mpcsmc_cli.analysis.feasibility import authority_summary  # noqa: F401 (home: analysis/feasibility.py)
from mpcsmc_cli.metrics import (
    BOUND_METRICS, LOWER_IS_BETTER, METRIC_NAMES, OPEN_LOOP, TRACKING_METRICS,
)
from mpcsmc_cli.results import (
    BoundSummary, Comparison, ComparisonRow, ControllerSpecs, Flag, MetricStats, SimResult, SpecsSummary, SpecVerdict,
    json_safe, solver_fallbacks,
)
from mpcsmc_cli.scenario import Scenario, readings
from mpcsmc_cli.stats import (
    DEFAULT_SEEDS, best_of, mean_ci95, paired_difference_ci95, paired_relative_ci95, relative_change,
)

DEFAULT_CONTROLLERS = CONTROLLER_NAMES
"""hybrid, mpc, smc, pid, open-loop."""

COMPARED_METRICS = METRIC_NAMES
"""Every metric of a run is summarised (mean, ci95, per-seed values)."""

from mpcsmc_cli.paper import names_the_paper, paper_table  # noqa: E402

ProgressFn = Callable[[int, int], None]


# ---------------------------------------------------------------------------
# Inputs
# ---------------------------------------------------------------------------


#: Most seeds one comparison runs (each seed is one run per controller).
MAX_SEEDS = 10_000
#: Largest seed (as the scenario's disturbance.seed: a 64-bit signed integer).
MAX_SEED = 2**63 - 1


def check_seeds(seeds: Iterable[int], source: str = "seeds") -> list[int]:
    """Validate seeds: at least one, integers >= 0, no duplicates."""
    seeds = list(seeds)
    if not seeds:
        raise InputError(source, "seeds", seeds, "at least one seed is needed")
    for s in seeds:
        if isinstance(s, bool) or not isinstance(s, (int, np.integer)):
            raise InputError(source, "seed", s, "must be an integer")
        if s < 0:
            raise InputError(source, "seed", int(s), "must be >= 0")
        if s > MAX_SEED:
            raise InputError(source, "seed", int(s), f"must be <= {MAX_SEED} (2^63 - 1)")
    if len(seeds) > MAX_SEEDS:
        raise InputError(source, "seeds", len(seeds), f"at most {MAX_SEEDS} seeds per comparison")
    if len(set(seeds)) != len(seeds):
        raise InputError(source, "seeds", [int(s) for s in seeds], "seeds must be distinct")
    return [int(s) for s in seeds]


def resolve_controllers(controllers: Iterable[str], baseline: str,
                        variants: Mapping[str, Any] | None = None) -> list[str]:
    """Validated controller names in the given order, duplicates dropped.

    The baseline is appended when missing, and so is ``open-loop`` (its row is
    always present). Unknown names raise :class:`InputError`. ``nmpc`` and
    ``dsmc`` are accepted but not in the default list; the labels of
    ``variants`` (a tuned scenario's controller, :func:`tuned_variant`) are
    accepted too.
    """
    import difflib

    known = (*ALL_CONTROLLER_NAMES, *(variants or {}))

    def check(name: str, source: str) -> str:
        if name not in known:
            close = difflib.get_close_matches(name, known, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise InputError(source, "controller", name,
                             "unknown controller; one of " + ", ".join(known) + hint)
        return name

    check(baseline, "--baseline")
    out: list[str] = []
    for name in controllers:
        if check(name, "--controllers") not in out:
            out.append(name)
    for extra in (baseline, OPEN_LOOP):
        if extra not in out:
            out.append(extra)
    return out


def tuned_variant(scenario: Scenario, controller: str, tuned: Scenario) -> tuple[str, tuple[Scenario, str]]:
    """(label, (scenario, controller)) of a tuned scenario's controller, compared beside the others.

    The label is ``<controller>-tuned``. The tuned scenario must describe the
    same experiment (plant, model, actuator, reference, disturbance,
    simulation) as the compared one, so the seeds give the same realisations
    and the same bound; else :class:`InputError`.
    """
    if controller == OPEN_LOOP:  # u is fixed: nothing of it is tuned, a row labelled tuned would not be
        raise InputError("--tuned", "tuned", f"{controller}={tuned.source}",
                         "open-loop has no tunable parameter (u is fixed by open_loop.u): a tuned row of it "
                         "would not be tuned")
    for section in ("plant", "actuator", "reference", "disturbance", "simulation", "model"):
        a, b = getattr(scenario, section, None), getattr(tuned, section, None)
        if section == "disturbance" and a is not None and b is not None:
            a, b = a.model_copy(update={"seed": 0}), b.model_copy(update={"seed": 0})
        if a != b:
            raise InputError("--tuned", "tuned", tuned.source,
                             f"[{section}] differs from the compared scenario {scenario.name!r}; "
                             "a tuned row must run the same experiment")
    return f"{controller}-tuned", (tuned, controller)


# ---------------------------------------------------------------------------
# Summary
# ---------------------------------------------------------------------------


def _metric_values(runs: Sequence[SimResult], name: str) -> list[float | None]:
    vals: list[float | None] = []
    for r in runs:
        v = r.metrics.get(name, math.nan)
        vals.append(None if r.status != "ok" or v is None or not math.isfinite(v) else float(v))
    return vals


def unpowered_effort(scenario: Scenario, controller: str, metric: str) -> bool:
    """Whether ``metric`` is an effort figure of the unpowered motor (open-loop with u = 0): zero by construction,
    so its change against a baseline (−100 %) is not meaningful."""
    return controller == OPEN_LOOP and scenario.open_loop.u == 0.0 and metric not in TRACKING_METRICS


def summarize(
    scenario: Scenario,
    results: Mapping[str, Sequence[SimResult]],
    baseline: str,
    seeds: Sequence[int],
    bound: Mapping[str, Any] | None = None,
    bound_note: str = "",
    overrides: Sequence[str] = (),
) -> Comparison:
    """The comparison of finished runs (pure; see the module docstring).

    Parameters
    ----------
    scenario : Scenario
    results : mapping controller -> list of SimResult, one per seed in ``seeds`` order
    baseline : str
        One of the keys of ``results``.
    seeds : sequence of int
    bound : dict, optional
        The ``preview_optimal_bound`` dict (ISE, IAE, ITAE, ...).
    """
    controllers = list(results)
    if baseline not in results:
        raise InputError("--baseline", "controller", baseline, "is not among the compared controllers")
    stats = {c: {name: metric_stats(_metric_values(results[c], name)) for name in COMPARED_METRICS}
             for c in controllers}
    rows = tuple(ComparisonRow(
        controller=c,
        n_ok=sum(r.status == "ok" for r in results[c]),
        diverged_seeds=tuple(int(r.seed) for r in results[c] if r.status != "ok"),
        # "ok" when every seed completed; else the first run's status that did not
        status=next((r.status for r in results[c] if r.status != "ok"), "ok"),
        metrics=stats[c],
    ) for c in controllers)

    relative: dict[str, dict[str, float | None]] = {}
    relative_ci: dict[str, dict[str, tuple[float, float] | None]] = {}
    base = stats[baseline]
    for c in controllers:
        relative[c] = {}
        relative_ci[c] = {}
        for name in COMPARED_METRICS:
            if unpowered_effort(scenario, c, name):
                # the unpowered motor (u ≡ 0) spends nothing by construction: "−100 %" would read as a
                # saving; not meaningful (null)
                relative[c][name] = relative_ci[c][name] = None
                continue
            relative[c][name] = _number(relative_change(stats[c][name].mean, base[name].mean))
            relative_ci[c][name] = _interval(paired_relative_ci95(stats[c][name].values, base[name].values))

    # a winner only where the data show one: the lowest mean whose paired 95 % interval against every
    # other controller excludes 0 (a -0.1 % difference within the seed-to-seed noise, a tie, one seed: none)
    winners: dict[str, tuple[str, ...]] = {}
    for name in LOWER_IS_BETTER:
        pool = controllers if name in TRACKING_METRICS else [c for c in controllers if c != OPEN_LOOP]
        win, _tied = best_of({c: list(stats[c][name].values) for c in pool if stats[c][name].mean is not None})
        winners[name] = () if win is None else (win,)

    flags: list[Flag] = []
    for c in controllers:
        for r in results[c]:
            if r.status != "ok":
                flags.append(Flag(kind="diverged", controller=c, seed=int(r.seed), detail=r.message or ""))
    if OPEN_LOOP in stats:
        ol = stats[OPEN_LOOP]
        for c in controllers:
            if c == OPEN_LOOP:
                continue
            for name in TRACKING_METRICS:
                m, m_ol = stats[c][name].mean, ol[name].mean
                if m is None or m_ol is None or not m > m_ol:
                    continue
                diff_ci = paired_difference_ci95(list(stats[c][name].values), list(ol[name].values))
                significant = bool(diff_ci is not None and diff_ci[0] > 0)
                flags.append(Flag(
                    kind="worse_than_open_loop", controller=c, metric=name, mean=m, open_loop_mean=m_ol,
                    significant=significant,
                    detail=f"{c} {name} {m:.4g} > open-loop (u = {scenario.open_loop.u:g}) {m_ol:.4g}"
                           + (" (paired 95 % CI of the difference excludes 0)" if significant else
                              " (within the seed-to-seed noise)" if diff_ci is not None else ""),
                ))

    bound_summary = None
    bound_ratio = None
    if bound is not None:
        # the scalars (ISE, IAE, ITAE, iterations, final_change, ...); its trajectory stays in analysis.json
        bound_summary = BoundSummary(**json_safe({k: v for k, v in bound.items()
                                                  if not isinstance(v, (list, tuple, dict, np.ndarray))}))
        from mpcsmc_cli.analysis.bound import ratio_not_meaningful_reason

        why = ratio_not_meaningful_reason(bound)
        bound_ratio = None if why else {}
        if why:
            bound_note = why
    if bound_ratio is not None:
        for c in controllers:
            bound_ratio[c] = {}
            for name in BOUND_METRICS:
                b = bound.get(name)
                m = stats[c][name].mean
                ok = m is not None and isinstance(b, (int, float)) and math.isfinite(b) and b > 0
                bound_ratio[c][name] = _number(m / b) if ok else None

    definitions = dict(DEFINITIONS)
    step = step_summary(results)
    if step is not None:  # only for step experiments, so other comparisons keep their content
        definitions["step"] = ("step-response figures (python-control step_info definitions, times "
                               "from the step instant): mean and 95 % CI over seeds")
    specs = specs_summary(scenario, results)
    if specs is not None:
        definitions["specs"] = ("a controller passes a spec when every seed's value is below the limit "
                                "(a missing value, e.g. a diverged run, fails; a step spec on a run that "
                                "is not a step experiment is null: n/a); worst = largest value")
    the_readings = readings(scenario)
    paper = None
    if names_the_paper(scenario):
        from mpcsmc_cli.analysis.feasibility import authority

        one = authority(scenario)
        paper = paper_table(scenario, stats, the_readings, authority_summary(scenario, one), one)
    # every number a plain JSON one (NaN and inf None, no numpy scalars), so that this record equals
    # the one a saved comparison.json reads back
    n_fallbacks, failures = solver_fallbacks(results)
    return Comparison(
        scenario=scenario.name, source=scenario.source, overrides=tuple(overrides), readings=the_readings,
        baseline=baseline, controllers=tuple(controllers), seeds=tuple(int(s) for s in seeds),
        metrics=tuple(COMPARED_METRICS), lower_is_better=tuple(LOWER_IS_BETTER),
        tracking_metrics=tuple(TRACKING_METRICS), rows=rows, relative=relative, relative_ci95=relative_ci,
        winners=winners, bound=bound_summary, bound_note=bound_note, bound_ratio=bound_ratio, flags=tuple(flags),
        paper=paper, definitions=definitions, step=step, specs=specs,
        mpc_fallbacks=n_fallbacks, solver_failures=failures,
    )


DEFINITIONS = {
    "ci95": "Student-t 95 % interval of the mean over seeds (ddof = 1); null with one seed",
    "relative": "100 (mean_controller - mean_baseline) / mean_baseline, percent; null where not "
                "meaningful (the unpowered open loop's effort, u = 0 by construction)",
    "relative_ci95": "paired: Student-t 95 % interval of the per-seed differences, "
                     "times 100 / mean_baseline (baseline mean taken as fixed); null with one seed",
    "winners": "the lowest mean when its paired 95 % interval of the difference to every other "
               "controller excludes 0 (else none: a tie within the seed-to-seed noise, or one seed); "
               "every ranked metric is lower-is-better; open-loop excluded from effort metrics and "
               "mpc_fallbacks",
    "bound_ratio": "mean / preview-optimal bound (ISE, IAE, ITAE); the bound leaves the noise out",
    "seeds": "seed s gives the same disturbance noise to every controller",
}
"""What each figure of a comparison means (``comparison.json``'s ``definitions``; ``step`` and ``specs``
are added when the comparison has them)."""


def _number(v: Any) -> float | None:
    """A plain finite float, else None (as JSON holds it)."""
    return None if v is None or not math.isfinite(v) else float(v)


def _interval(ci: Sequence[float] | None) -> tuple[Any, Any] | None:
    """An interval ``[lo, hi]`` as a tuple of plain numbers (an end that is not finite: None)."""
    return None if ci is None else tuple(_number(v) for v in ci)


def metric_stats(values: Sequence[float | None]) -> MetricStats:
    """:func:`mpcsmc_cli.stats.mean_ci95` of one metric over the seeds, as the typed record."""
    d = mean_ci95(values)
    return MetricStats(mean=_number(d["mean"]), ci95=_interval(d["ci95"]),
                       values=tuple(_number(v) for v in d["values"]))


def step_summary(results: Mapping[str, Sequence[SimResult]]) -> dict[str, dict[str, MetricStats]] | None:
    """Mean and 95 % CI over seeds of each step figure, per controller with a ``step`` block (None if none has)."""
    from mpcsmc_cli.metrics import STEP_METRIC_NAMES

    out = {}
    for c, runs in results.items():
        blocks = [r.metrics.get("step") for r in runs]
        if not any(isinstance(b, Mapping) for b in blocks):
            continue
        out[c] = {}
        for name in STEP_METRIC_NAMES:
            vals: list[float | None] = []
            for r, b in zip(runs, blocks):
                v = b.get(name) if isinstance(b, Mapping) else None
                ok = r.status == "ok" and isinstance(v, (int, float)) and math.isfinite(v)
                vals.append(float(v) if ok else None)
            out[c][name] = metric_stats(vals)
    return out or None


def specs_summary(scenario: Scenario, results: Mapping[str, Sequence[SimResult]]) -> SpecsSummary | None:
    """Pass/fail of the ``[specs]`` per controller over every seed (None without specs).

    A controller passes a spec when it passes on every seed (:func:`mpcsmc_cli.specs.evaluate_specs`);
    ``worst`` is the largest value over the seeds (None if some seed has none). ``passed`` is None
    where a step spec does not apply (no seed is a step experiment), for a spec and for the verdict
    when no spec applies.
    """
    from mpcsmc_cli.specs import active_specs, evaluate_specs, verdict

    limits = active_specs(scenario.specs)
    if not limits:
        return None
    verdicts = {}
    for c, runs in results.items():
        per_seed = [evaluate_specs(scenario.specs, r.metrics, r.status) for r in runs]
        specs = {}
        for j, key in enumerate(limits):
            vals = [rows[j]["value"] for rows in per_seed]
            passed = [rows[j]["passed"] for rows in per_seed]
            specs[key] = SpecVerdict(
                passed=None if all(p is None for p in passed) else all(p is True for p in passed),
                # a plain JSON number (NaN and inf None), as the file holds it
                worst=None if any(v is None for v in vals) or not vals else json_safe(max(vals)),
                seeds_passed=sum(p is True for p in passed),
            )
        verdicts[c] = ControllerSpecs(passed=verdict([v.passed for v in specs.values()]), specs=specs)
    return SpecsSummary(limits=json_safe(dict(limits)), controllers=verdicts)


# ---------------------------------------------------------------------------
# The paper's table
# ---------------------------------------------------------------------------


# ---------------------------------------------------------------------------
# The one entry point, save and load
# ---------------------------------------------------------------------------


def run_comparison(
    scenario: Scenario,
    controllers: Iterable[str] = DEFAULT_CONTROLLERS,
    baseline: str = "pid",
    seeds: Iterable[int] | int = DEFAULT_SEEDS,
    jobs: int | None = None,
    overrides: Sequence[str] = (),
    progress: ProgressFn | None = None,
    with_bound: bool = True,
    bound: Mapping[str, Any] | None = None,
    address: str | None = None,
    variants: Mapping[str, tuple[Scenario, str]] | None = None,
    keep_trajectories: bool = True,
    results: Mapping[str, Sequence[SimResult]] | None = None,
) -> Comparison:
    """Run and summarise a comparison of controllers over seeds.

    Parameters
    ----------
    scenario : Scenario
    controllers : iterable of str
        Controller names; the baseline and ``open-loop`` are added if missing.
    baseline : str
        The controller the relative changes are computed against.
    seeds : iterable of int, or int
        Disturbance seeds; an int N means seeds 0..N−1. Seed s gives the same
        noise realisation to every controller.
    jobs : int, optional
        Worker processes (default: the number of cores; 1 runs in-process).
        The payload does not depend on it.
    overrides : sequence of str
        The ``--set`` strings that made the scenario (recorded).
    progress : callable, optional
        ``progress(done, total)`` after every finished run.
    with_bound : bool
        Compute the preview-optimal bound (``mpcsmc_cli.analysis``) for the
        bound ratios; ``bound_ratio`` is null when the package is missing.
    bound : dict, optional
        A bound already computed (``analyze(...)["bound"]``); used as is.
    results : mapping controller -> list of SimResult, optional
        The runs, already made (the ``.runs`` of a comparison of the same arguments): only summarised
        (``report`` makes them in a process beside the analysis); the bound, if wanted, is computed here.
    address : str, optional
        A Dask scheduler address: the runs go to that cluster
        (:mod:`mpcsmc_cli.runner`) instead of local processes; same payload.
    variants : mapping, optional
        label → (scenario, controller) from :func:`tuned_variant`: rows of a
        controller on its tuned scenario, beside the others (add the label to
        ``controllers``).
    keep_trajectories : bool
        Keep every run's trajectory in ``.runs`` (needed to save the runs);
        False keeps the metrics only (``compare`` without ``--out``).

    Returns
    -------
    Comparison
        With its runs (``.runs``); ``to_json()`` is the ``--json`` object (see the module docstring).

    Raises
    ------
    InputError
        Unknown controller or baseline, bad seeds or jobs.
    """
    controllers = resolve_controllers(controllers, baseline, variants)
    from mpcsmc_cli.exec.tasks import check_jobs
    from mpcsmc_cli.runner import run_all

    if isinstance(seeds, (int, np.integer)) and not isinstance(seeds, bool):
        seeds = range(int(seeds))  # seeds 0..N-1
    seeds = check_seeds(seeds)
    jobs = check_jobs(jobs)
    if keep_trajectories:
        check_kept_memory(scenario, len(controllers) * len(seeds))
    side_task = None
    if with_bound and bound is None:  # the bound as one more task beside the runs
        from mpcsmc_cli.analysis import compute_bound

        side_task = (compute_bound, (scenario,))
    if results is None:
        results, side = run_all(scenario, controllers, seeds, jobs=jobs, overrides=overrides, progress=progress,
                                side_task=side_task, address=address, variants=variants,
                                keep_trajectories=keep_trajectories)
    else:
        results = {c: list(rs) for c, rs in results.items()}
        side = None if side_task is None else side_task[0](*side_task[1])
    if bound is not None:
        computed, note = dict(bound), ""
    elif side is not None:
        computed, note = side
    else:
        computed, note = None, "preview-optimal bound skipped (--no-bound)"
    comparison = summarize(scenario, results, baseline, seeds, bound=computed, bound_note=note, overrides=overrides)
    return comparison.with_runs(results)


#: Memory per sample of a run whose trajectory is kept for saving [bytes]: its 16 columns and overhead.
KEPT_BYTES_PER_SAMPLE = 160


def check_kept_memory(scenario: Scenario, n_runs: int) -> None:
    """Refuse, before any run, a comparison whose kept trajectories would exceed the memory budget."""
    from mpcsmc_cli.scenario import MEMORY_BUDGET_BYTES

    need = n_runs * scenario.n_steps * KEPT_BYTES_PER_SAMPLE
    if need > MEMORY_BUDGET_BYTES:
        raise InputError("--seeds", "seeds", None,
                         f"{n_runs} runs of {scenario.n_steps} samples kept for --out need about "
                         f"{need / 2**30:.3g} GiB; at most {MEMORY_BUDGET_BYTES / 2**30:g} GiB (fewer seeds or "
                         "controllers, a shorter simulation.T, or no --out)")


__all__ = [
    "COMPARED_METRICS", "DEFAULT_CONTROLLERS", "KEPT_BYTES_PER_SAMPLE", "MAX_SEED", "MAX_SEEDS",
    "authority_summary", "check_kept_memory", "check_seeds", "resolve_controllers", "run_comparison", "specs_summary",
    "step_summary", "summarize", "tuned_variant",
]
