"""Controllers side by side over seeds, against a baseline and the paper's table.

:func:`run_comparison` runs every controller on one scenario for every seed,
each seed giving the *same* disturbance realisation to every controller
(``simulate(..., seed=s)``), in parallel over processes, and summarises the
runs into a JSON-able payload (the ``mpcsmc compare --json`` output);
:func:`save_comparison` / :func:`load_comparison` write and read a comparison
folder::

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

The paper's table (scenario ``paper`` only) is described in :func:`paper_table`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from mpcsmc_cli.controllers import ALL_CONTROLLER_NAMES, CONTROLLER_NAMES
from mpcsmc_cli.errors import InputError
from mpcsmc_cli.metrics import METRIC_NAMES
from mpcsmc_cli.results import SimResult, atomic_folder, dumps_json, load_result, provenance, write_result_files
from mpcsmc_cli.scenario import Scenario, readings

DEFAULT_CONTROLLERS = CONTROLLER_NAMES
"""hybrid, mpc, smc, pid, open-loop."""

OPEN_LOOP = "open-loop"

COMPARED_METRICS = METRIC_NAMES
"""Every metric of a run is summarised (mean, ci95, per-seed values)."""

TRACKING_METRICS = ("ISE", "IAE", "ITAE", "ITSE", "RMS_e", "peak_abs_e")
EFFORT_METRICS = ("int_u2", "peak_abs_u", "time_in_saturation", "TV_u")
LOWER_IS_BETTER = TRACKING_METRICS + EFFORT_METRICS + ("mpc_fallbacks",)
"""Metrics ranked for a winner; k_final and k_peak are informational."""

BOUND_METRICS = ("ISE", "IAE", "ITAE")

# the paper's figures and tolerances live in mpcsmc_cli.paper; the names stay importable from here
from mpcsmc_cli.paper import (  # noqa: E402
    CONSISTENCY_TOLERANCE_PP, PAPER_REDUCTIONS, PAPER_SOURCE, PAPER_VALUES, REDUCTION_TOLERANCE_PP, VALUE_TOLERANCE,
    differences_from_paper, names_the_paper,
)

ProgressFn = Callable[[int, int], None]


# ---------------------------------------------------------------------------
# Inputs
# ---------------------------------------------------------------------------


#: Most seeds one comparison runs (each seed is one run per controller).
MAX_SEEDS = 10_000
#: Largest seed (as the scenario's disturbance.seed: a 64-bit signed integer).
MAX_SEED = 2**63 - 1


def parse_name_list(text: str, option: str = "--controllers") -> list[str]:
    """Split ``"hybrid, pid"`` into names (empty items are an :class:`InputError`)."""
    names = [part.strip() for part in str(text).split(",")]
    if not names or any(not n for n in names):
        raise InputError(option, option.lstrip("-"), text, "expected a comma-separated list of names")
    return names


def parse_seed_list(text: str) -> list[int]:
    """Split ``"1,2,3"`` into distinct non-negative integer seeds."""
    seeds = []
    for part in str(text).split(","):
        part = part.strip()
        try:
            seed = int(part)
        except ValueError:
            raise InputError("--seed-list", "seed", part, "expected comma-separated integers, e.g. 1,2,3") from None
        seeds.append(seed)
    return check_seeds(seeds, "--seed-list")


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


def seeds_from_options(n_seeds: int | None = None, seed_list: str | None = None, default: int = 10) -> list[int]:
    """``--seeds N`` gives 0..N−1; ``--seed-list 1,2,3`` gives those; not both."""
    if n_seeds is not None and seed_list is not None:
        raise InputError("--seeds", "seeds", n_seeds, "give either --seeds N or --seed-list, not both")
    if seed_list is not None:
        return parse_seed_list(seed_list)
    n = default if n_seeds is None else n_seeds
    if n < 1:
        raise InputError("--seeds", "seeds", n, "must be >= 1")
    if n > MAX_SEEDS:
        raise InputError("--seeds", "seeds", n, f"at most {MAX_SEEDS} seeds per comparison")
    return list(range(n))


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


def check_jobs(jobs: int | None) -> int:
    """``None`` → the number of cores; otherwise an integer >= 1."""
    if jobs is None:
        return max(1, os.cpu_count() or 1)
    if isinstance(jobs, bool) or not isinstance(jobs, (int, np.integer)) or jobs < 1:
        raise InputError("--jobs", "jobs", jobs, "must be an integer >= 1")
    return int(jobs)


# ---------------------------------------------------------------------------
# Statistics
# ---------------------------------------------------------------------------


def _t975(dof: int) -> float:
    """The 97.5 % quantile of Student's t with ``dof`` degrees of freedom."""
    # scipy.special, not scipy.stats: the latter costs ~1.4 s to import.
    from scipy.special import stdtrit

    return float(stdtrit(dof, 0.975))


def mean_ci95(values: Sequence[float | None]) -> dict[str, Any]:
    """Mean, two-sided 95 % Student-t interval of the mean, and the values.

    Parameters
    ----------
    values : sequence of float or None
        One value per seed; ``None`` or NaN (a diverged run) makes the mean
        and interval ``None``.

    Returns
    -------
    dict
        ``{"mean": float|None, "ci95": [lo, hi]|None, "values": [...]}``;
        ``ci95`` is ``None`` for a single value (undefined).
    """
    vals = [None if v is None or not math.isfinite(float(v)) else float(v) for v in values]
    out: dict[str, Any] = {"mean": None, "ci95": None, "values": vals}
    if not vals or any(v is None for v in vals):
        return out
    x = np.asarray(vals, dtype=float)
    mean = float(np.mean(x))
    out["mean"] = mean
    if len(x) >= 2:
        half = _t975(len(x) - 1) * float(np.std(x, ddof=1)) / math.sqrt(len(x))
        out["ci95"] = [mean - half, mean + half]
    return out


def relative_change(mean: float | None, base_mean: float | None) -> float | None:
    """100 · (mean − base_mean) / base_mean, or None when undefined."""
    if mean is None or base_mean is None or base_mean == 0:
        return None
    return 100.0 * (mean - base_mean) / base_mean


def paired_relative_ci95(values: Sequence[float | None], base_values: Sequence[float | None]) -> list[float] | None:
    """Paired 95 % interval of the relative change, percent (see the module docstring).

    The Student-t interval of the per-seed differences x_s − b_s, scaled by
    100 / mean(b). None with fewer than two seeds, a missing value, or mean(b) = 0.
    """
    if len(values) != len(base_values) or len(values) < 2:
        return None
    if any(v is None or not math.isfinite(v) for v in [*values, *base_values]):
        return None
    x = np.asarray(values, dtype=float)
    b = np.asarray(base_values, dtype=float)
    base_mean = float(np.mean(b))
    if base_mean == 0:
        return None
    diff = x - b
    centre = float(np.mean(diff))
    half = _t975(len(diff) - 1) * float(np.std(diff, ddof=1)) / math.sqrt(len(diff))
    lo, hi = 100.0 * (centre - half) / base_mean, 100.0 * (centre + half) / base_mean
    return [min(lo, hi), max(lo, hi)]


def paired_difference_ci95(values: Sequence[float], base_values: Sequence[float]) -> list[float] | None:
    """Student-t 95 % interval of mean(x_s − b_s) in the metric's unit (None if undefined)."""
    if len(values) != len(base_values) or len(values) < 2:
        return None
    if any(v is None or not math.isfinite(v) for v in [*values, *base_values]):
        return None
    diff = np.asarray(values, dtype=float) - np.asarray(base_values, dtype=float)
    centre = float(np.mean(diff))
    half = _t975(len(diff) - 1) * float(np.std(diff, ddof=1)) / math.sqrt(len(diff))
    return [centre - half, centre + half]


# ---------------------------------------------------------------------------
# Running
# ---------------------------------------------------------------------------


def _worker_init() -> None:
    # Ctrl-C reaches the whole process group; the parent alone handles it and
    # stops the pool, so workers do not die mid-pickle with tracebacks.
    # SIGTERM and SIGHUP end a worker at once (the parent stops its workers with SIGTERM).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for name in ("SIGTERM", "SIGHUP"):
        if hasattr(signal, name):
            signal.signal(getattr(signal, name), signal.SIG_DFL)


def _preload(controllers: Sequence[str]) -> None:
    """Import the simulation and controller modules once in the parent, so forked workers inherit them."""
    import mpcsmc_cli.simulation  # noqa: F401
    from mpcsmc_cli.controllers import make_controller

    for name in controllers:
        make_controller(name)


def _run_one(scenario: Scenario, controller: str, seed: int, overrides: list[str],
             label: str | None = None, keep_trajectory: bool = True) -> SimResult:
    return _run_batch(scenario, controller, [seed], overrides, label, keep_trajectory)[0]


def _run_batch(scenario: Scenario, controller: str, seeds: Sequence[int], overrides: list[str],
               label: str | None = None, keep_trajectory: bool = True) -> list[SimResult]:
    """The runs of one controller over ``seeds``, advanced together (:func:`mpcsmc_cli.simulation.simulate_many`;
    each result is the one ``simulate(..., seed=s)`` gives)."""
    from mpcsmc_cli.simulation import simulate_many

    # metrics only (keep_trajectory False): a comparison of many long runs must not hold (or pickle) every trajectory
    results = simulate_many(scenario, controller, seeds, overrides=overrides, keep_trajectory=keep_trajectory)
    if label is not None:
        for result in results:
            result.controller = label  # a tuned variant's row: its label, not the controller's name
    return results


#: Most seeds of one controller advanced together in one task (bounds the memory of a batch).
BATCH_SEEDS_MAX = 128


def _seed_chunks(seeds: Sequence[int], jobs: int) -> list[list[int]]:
    """``seeds`` cut into consecutive batches of at most :data:`BATCH_SEEDS_MAX` (and at least two per worker)."""
    seeds = list(seeds)
    size = max(1, min(BATCH_SEEDS_MAX, math.ceil(len(seeds) / max(1, jobs))))
    return [seeds[i:i + size] for i in range(0, len(seeds), size)]


def tuned_variant(scenario: Scenario, controller: str, tuned: Scenario) -> tuple[str, tuple[Scenario, str]]:
    """(label, (scenario, controller)) of a tuned scenario's controller, compared beside the others.

    The label is ``<controller>-tuned``. The tuned scenario must describe the
    same experiment (plant, model, actuator, reference, disturbance,
    simulation) as the compared one, so the seeds give the same realisations
    and the same bound; else :class:`InputError`.
    """
    for section in ("plant", "actuator", "reference", "disturbance", "simulation", "model"):
        a, b = getattr(scenario, section, None), getattr(tuned, section, None)
        if section == "disturbance" and a is not None and b is not None:
            a, b = dataclasses.replace(a, seed=0), dataclasses.replace(b, seed=0)
        if a != b:
            raise InputError("--tuned", "tuned", tuned.source,
                             f"[{section}] differs from the compared scenario {scenario.name!r}; "
                             "a tuned row must run the same experiment")
    return f"{controller}-tuned", (tuned, controller)


def compute_bound(scenario: Scenario) -> tuple[dict | None, str]:
    """The preview-optimal bound of ``mpcsmc_cli.analysis`` and a note on it.

    Returns ``(bound, "")`` or ``(None, why)`` when the analysis package is not
    available (ImportError) or the bound could not be computed.
    """
    try:
        from mpcsmc_cli.analysis import preview_optimal_bound
    except ImportError as exc:
        return None, f"preview-optimal bound not available: mpcsmc_cli.analysis cannot be imported ({exc})"
    try:
        bound = preview_optimal_bound(scenario)
    except ImportError as exc:
        return None, f"preview-optimal bound not available: {exc}"
    except Exception as exc:  # noqa: BLE001 - the comparison stands without the bound; the note says why
        return None, f"preview-optimal bound failed: {exc.__class__.__name__}: {' '.join(str(exc).split())}"
    if not isinstance(bound, Mapping):
        return None, f"preview-optimal bound returned {type(bound).__name__}, not a dict"
    return dict(bound), ""


def run_all(
    scenario: Scenario,
    controllers: Sequence[str],
    seeds: Sequence[int],
    jobs: int | None = None,
    overrides: Sequence[str] = (),
    progress: ProgressFn | None = None,
    with_bound: bool = False,
    address: str | None = None,
    variants: Mapping[str, tuple[Scenario, str]] | None = None,
    keep_trajectories: bool = True,
) -> tuple[dict[str, list[SimResult]], dict | None, str]:
    """Run every controller for every seed, serially (jobs = 1) or over processes.

    Returns ``({controller: [SimResult per seed, in seed order]}, bound, note)``.
    The seeds of one controller advance together, in batches of at most
    :data:`BATCH_SEEDS_MAX` (one task each; :func:`_run_batch`). The result does
    not depend on ``jobs`` nor on the batches: each run is a pure function of
    (scenario, controller, seed), equal to the bit to ``simulate(..., seed=s)``,
    and is put back in its place. ``progress(done, total)`` counts runs and is
    called after each finished batch (the bound counts as one).
    ``variants`` maps a label to (scenario, controller): that row runs the
    controller on its own (tuned) scenario.
    """
    jobs = check_jobs(jobs)
    overrides = list(overrides)
    variants = dict(variants or {})

    def job(c: str, chunk: list[int]) -> tuple:
        if c in variants:
            vs, vc = variants[c]
            return vs, vc, chunk, [], c, keep_trajectories
        return scenario, c, chunk, overrides, None, keep_trajectories

    # one task per controller and batch of seeds: the seeds of a batch advance together
    tasks = [(c, chunk) for c in controllers for chunk in _seed_chunks(seeds, jobs if address is None else 8)]
    total = len(controllers) * len(seeds) + (1 if with_bound else 0)
    done = 0
    out: dict[tuple[str, int], SimResult] = {}
    bound, note = None, "preview-optimal bound skipped (--no-bound)"

    def put(c: str, chunk: list[int], runs: list[SimResult]) -> None:
        for s, run in zip(chunk, runs):
            out[(c, s)] = run

    if address is not None:  # an existing Dask cluster (mpcsmc_cli.runner); same results as locally
        from mpcsmc_cli.runner import run_tasks

        runs = [(_run_batch, job(c, chunk)) for c, chunk in tasks]
        done_tasks = run_tasks(([(compute_bound, (scenario,))] if with_bound else []) + runs,
                               address=address, progress=progress)
        if with_bound:
            (bound, note), done_tasks = done_tasks[0], done_tasks[1:]
        for (c, chunk), batch in zip(tasks, done_tasks):
            put(c, chunk, batch)
        return {c: [out[(c, s)] for s in seeds] for c in controllers}, bound, note
    if progress is not None:
        progress(0, total)

    if jobs == 1 or len(tasks) + (1 if with_bound else 0) == 1:
        if with_bound:
            bound, note = compute_bound(scenario)
            done += 1
            if progress is not None:
                progress(done, total)
        for c, chunk in tasks:
            put(c, chunk, _run_batch(*job(c, chunk)))
            done += len(chunk)
            if progress is not None:
                progress(done, total)
    else:
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        _preload([variants[c][1] if c in variants else c for c in controllers])
        executor = ProcessPoolExecutor(max_workers=min(jobs, len(tasks) + (1 if with_bound else 0)),
                                       initializer=_worker_init)
        futures: dict = {}
        try:
            if with_bound:  # possibly the longest task: start it first
                futures[executor.submit(compute_bound, scenario)] = None
            for c, chunk in tasks:
                futures[executor.submit(_run_batch, *job(c, chunk))] = (c, chunk)
            pending = set(futures)
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in finished:
                    key = futures[fut]
                    if key is None:
                        bound, note = fut.result()
                        done += 1
                    else:
                        put(*key, fut.result())
                        done += len(key[1])
                    if progress is not None:
                        progress(done, total)
        except BaseException:
            # Ctrl-C (or a failed run): stop the workers, do not wait for them. A graceful
            # shutdown hung: a worker blocked writing its result to a pipe that the pool's
            # thread no longer read (the interrupt can land while that thread waits on a
            # lock the main thread held), and queued runs were worked off before exit.
            # The futures are not cancelled first: the pool marks them broken itself, and
            # cancelling them races with that (InvalidStateError in the pool's thread).
            from mpcsmc_cli.signals import stop_child_processes

            stop_child_processes()
            executor.shutdown(wait=False)
            raise
        executor.shutdown(wait=True)

    results = {c: [out[(c, s)] for s in seeds] for c in controllers}
    return results, bound, note


# ---------------------------------------------------------------------------
# Summary
# ---------------------------------------------------------------------------


def _metric_values(runs: Sequence[SimResult], name: str) -> list[float | None]:
    vals: list[float | None] = []
    for r in runs:
        v = r.metrics.get(name, math.nan)
        vals.append(None if r.status != "ok" or v is None or not math.isfinite(v) else float(v))
    return vals


def summarize(
    scenario: Scenario,
    results: Mapping[str, Sequence[SimResult]],
    baseline: str,
    seeds: Sequence[int],
    bound: Mapping[str, Any] | None = None,
    bound_note: str = "",
    overrides: Sequence[str] = (),
) -> dict[str, Any]:
    """The comparison payload from finished runs (pure; see the module docstring).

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
    rows = []
    stats: dict[str, dict[str, dict[str, Any]]] = {}
    for c in controllers:
        runs = results[c]
        metrics = {name: mean_ci95(_metric_values(runs, name)) for name in COMPARED_METRICS}
        stats[c] = metrics
        rows.append({
            "controller": c,
            "n_ok": sum(r.status == "ok" for r in runs),
            "diverged_seeds": [r.seed for r in runs if r.status != "ok"],
            # "ok" when every seed completed; else the first run's status that did not
            "status": next((r.status for r in runs if r.status != "ok"), "ok"),
            "metrics": metrics,
        })

    relative: dict[str, dict[str, float | None]] = {}
    relative_ci: dict[str, dict[str, list[float] | None]] = {}
    base = stats[baseline]
    for c in controllers:
        relative[c] = {}
        relative_ci[c] = {}
        for name in COMPARED_METRICS:
            relative[c][name] = relative_change(stats[c][name]["mean"], base[name]["mean"])
            relative_ci[c][name] = paired_relative_ci95(stats[c][name]["values"], base[name]["values"])

    winners: dict[str, list[str]] = {}
    for name in LOWER_IS_BETTER:
        pool = controllers if name in TRACKING_METRICS else [c for c in controllers if c != OPEN_LOOP]
        means = {c: stats[c][name]["mean"] for c in pool if stats[c][name]["mean"] is not None}
        if means:
            best = min(means.values())
            winners[name] = [c for c in pool if means.get(c) == best]
        else:
            winners[name] = []

    flags: list[dict[str, Any]] = []
    for c in controllers:
        for r in results[c]:
            if r.status != "ok":
                flags.append({"kind": "diverged", "controller": c, "seed": r.seed, "detail": r.message})
    if OPEN_LOOP in stats:
        ol = stats[OPEN_LOOP]
        for c in controllers:
            if c == OPEN_LOOP:
                continue
            for name in TRACKING_METRICS:
                m, m_ol = stats[c][name]["mean"], ol[name]["mean"]
                if m is None or m_ol is None or not m > m_ol:
                    continue
                diff_ci = paired_difference_ci95(stats[c][name]["values"], ol[name]["values"])
                significant = diff_ci is not None and diff_ci[0] > 0
                flags.append({
                    "kind": "worse_than_open_loop",
                    "controller": c,
                    "metric": name,
                    "mean": m,
                    "open_loop_mean": m_ol,
                    "significant": significant,
                    "detail": f"{c} {name} {m:.4g} > open-loop (u = {scenario.open_loop.u:g}) {m_ol:.4g}"
                              + (" (paired 95 % CI of the difference excludes 0)" if significant else
                                 " (within the seed-to-seed noise)" if diff_ci is not None else ""),
                })

    bound_summary = None
    bound_ratio = None
    if bound is not None:
        # the scalars (ISE, IAE, ITAE, iterations, final_change, ...); its trajectory stays in analysis.json
        bound_summary = {k: v for k, v in bound.items() if not isinstance(v, (list, tuple, dict, np.ndarray))}
        bound_ratio = {}
        for c in controllers:
            bound_ratio[c] = {}
            for name in BOUND_METRICS:
                b = bound.get(name)
                m = stats[c][name]["mean"]
                ok = m is not None and isinstance(b, (int, float)) and math.isfinite(b) and b > 0
                bound_ratio[c][name] = m / b if ok else None

    payload: dict[str, Any] = {
        "scenario": scenario.name,
        "source": scenario.source,
        "overrides": list(overrides),
        "readings": readings(scenario),
        "baseline": baseline,
        "controllers": controllers,
        "seeds": [int(s) for s in seeds],
        "metrics": list(COMPARED_METRICS),
        "lower_is_better": list(LOWER_IS_BETTER),
        "tracking_metrics": list(TRACKING_METRICS),
        "rows": rows,
        "relative": relative,
        "relative_ci95": relative_ci,
        "winners": winners,
        "bound": bound_summary,
        "bound_note": bound_note,
        "bound_ratio": bound_ratio,
        "flags": flags,
        "paper": None,
        "definitions": {
            "ci95": "Student-t 95 % interval of the mean over seeds (ddof = 1); null with one seed",
            "relative": "100 (mean_controller - mean_baseline) / mean_baseline, percent",
            "relative_ci95": "paired: Student-t 95 % interval of the per-seed differences, "
                             "times 100 / mean_baseline (baseline mean taken as fixed); null with one seed",
            "winners": "lowest mean; every ranked metric is lower-is-better; open-loop excluded "
                       "from effort metrics and mpc_fallbacks",
            "bound_ratio": "mean / preview-optimal bound (ISE, IAE, ITAE); the bound leaves the noise out",
            "seeds": "seed s gives the same disturbance noise to every controller",
        },
    }
    step = step_summary(results)
    if step is not None:  # only for step experiments, so other comparisons keep their content
        payload["step"] = step
        payload["definitions"]["step"] = ("step-response figures (python-control step_info definitions, times "
                                          "from the step instant): mean and 95 % CI over seeds")
    specs = specs_summary(scenario, results)
    if specs is not None:
        payload["specs"] = specs
        payload["definitions"]["specs"] = ("a controller passes a spec when every seed's value is below the limit "
                                           "(a missing value, e.g. a diverged run, fails; a step spec on a run that "
                                           "is not a step experiment is null: n/a); worst = largest value")
    if names_the_paper(scenario):
        payload["paper"] = paper_table(scenario, payload)
    # JSON-normal in memory too (NaN -> None, tuples -> lists), so a loaded
    # comparison equals the computed one.
    return json.loads(dumps_json(payload))


def step_summary(results: Mapping[str, Sequence[SimResult]]) -> dict[str, dict[str, Any]] | None:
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
            out[c][name] = mean_ci95(vals)
    return out or None


def specs_summary(scenario: Scenario, results: Mapping[str, Sequence[SimResult]]) -> dict[str, Any] | None:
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
            specs[key] = {
                "passed": None if all(p is None for p in passed) else all(p is True for p in passed),
                "worst": None if any(v is None for v in vals) or not vals else max(vals),
                "seeds_passed": sum(p is True for p in passed),
            }
        verdicts[c] = {"passed": verdict([v["passed"] for v in specs.values()]), "specs": specs}
    return {"limits": limits, "controllers": verdicts}


# ---------------------------------------------------------------------------
# The paper's table
# ---------------------------------------------------------------------------


def authority_summary(scenario: Scenario) -> dict[str, Any]:
    """How much the actuator can do against what the reference asks (paper-notes item 8).

    ``stall_torque`` = K u_max / R; ``max_speed`` = the steady speed at u_max
    without disturbance (:func:`mpcsmc_cli.plant.steady_speed`);
    ``reference_peak_speed`` = max |ṙ| over the run. ``sufficient`` when the
    motor can reach the reference's peak speed and its stall torque exceeds
    friction plus the disturbance amplitude.
    """
    from mpcsmc_cli.plant import steady_speed
    from mpcsmc_cli.reference import sample_reference

    p, u_max = scenario.plant, scenario.actuator.u_max
    ref = sample_reference(scenario.reference, scenario.simulation.Ts, scenario.n_steps,
                           base_dir=scenario.base_dir, source=scenario.source)
    stall = p.K * u_max / p.R
    load = p.friction_coulomb + abs(scenario.disturbance.amplitude)
    w_max = steady_speed(u_max, p, 0.0)
    w_ref = float(np.max(np.abs(ref.rd))) if len(ref.rd) else 0.0
    return {
        "stall_torque": stall,
        "friction_plus_disturbance": load,
        "max_speed": w_max,
        "reference_peak_speed": w_ref,
        "sufficient": bool(w_max >= w_ref and stall > load),
    }


def paper_table(scenario: Scenario, payload: Mapping[str, Any]) -> dict[str, Any]:
    """The paper's reported figures beside the reproduced ones.

    Entries (``kind`` "value"): hybrid and PID ISE, IAE, ITAE; the reproduced
    value is the mean over seeds, ``reproduced`` is true when it is within
    :data:`VALUE_TOLERANCE` (10 %) of the paper's figure. Entries (``kind``
    "reduction"): the hybrid's reduction against PID, 100 (1 − hybrid/PID) of
    the means, with the paired interval; reproduced within
    :data:`REDUCTION_TOLERANCE_PP` (5 percentage points). Each reduction also
    carries ``implied_by_paper``, 100 (1 − hybrid/PID) of the paper's own
    values, and ``paper_consistent`` (within 0.1 pp, rounding). ``reason``
    names why a figure does not reproduce where that can be named: actuator
    authority (an unpowered motor scores about as well as the paper's hybrid),
    and the readings of the paper the run used. When the scenario differs from
    the bundled ``paper`` one (``--set``), ``comparable`` is false, the
    differences are listed and ``reproduced`` is None throughout.
    """
    stats = {row["controller"]: row["metrics"] for row in payload["rows"]}
    auth = authority_summary(scenario)
    differs = differences_from_paper(scenario)
    not_comparable = (
        "this scenario is not the paper's setup (differs in " + ", ".join(differs)
        + "), so the paper's figures do not apply to it" if differs else ""
    )
    rd = payload["readings"]

    open_loop = None
    if OPEN_LOOP in stats:
        open_loop = {}
        for name in BOUND_METRICS:
            m = stats[OPEN_LOOP][name]["mean"]
            paper_h = PAPER_VALUES["hybrid"][name]
            open_loop[name] = {
                "mean": m,
                "vs_paper_hybrid_percent": None if m is None else 100.0 * (m - paper_h) / paper_h,
            }

    authority_note = None
    authority_reason = None
    if not auth["sufficient"]:
        authority_note = (
            f"Actuator authority (paper-notes item 8): at u_max = {scenario.actuator.u_max:g} V the stall torque "
            f"K u_max/R = {auth['stall_torque']:.3g} N m is below friction plus disturbance amplitude "
            f"{auth['friction_plus_disturbance']:.3g} N m and the motor reaches at most {auth['max_speed']:.3g} rad/s, "
            f"while the reference needs {auth['reference_peak_speed']:.3g} rad/s: no controller can track r(t), "
            "so the metrics measure how the controllers fail, not how they track."
        )
        authority_reason = "actuator authority (paper-notes item 8): no controller can track r(t) on this plant"
        if open_loop is not None and open_loop["ISE"]["mean"] is not None:
            authority_note += (
                f" The unpowered motor (u = 0) scores ISE {open_loop['ISE']['mean']:.4g}, "
                f"IAE {open_loop['IAE']['mean']:.4g}, ITAE {open_loop['ITAE']['mean']:.4g} against the paper's "
                "hybrid 806.68, 82.61, 390.40."
            )
            authority_reason += f"; open-loop (u = 0) scores ISE {open_loop['ISE']['mean']:.4g} vs the paper's hybrid 806.68"
    hybrid_reading = (
        "the paper leaves the sliding surface, MPC cost and linearisation open (paper-notes items 1, 3, 4); "
        f"this run: smc.surface = {rd['smc.surface']}, mpc.tracking = {rd['mpc.tracking']}, "
        f"mpc.linearization = {rd['mpc.linearization']}"
    )
    pid_reading = (
        "the paper does not give the PID discretisation (paper-notes item 7); this run: "
        f"pid.anti_windup = {rd['pid.anti_windup']}, pid.derivative_filter = {rd['pid.derivative_filter']}"
    )

    def value_entry(controller: str, name: str) -> dict[str, Any]:
        paper = PAPER_VALUES[controller][name]
        entry: dict[str, Any] = {
            "quantity": f"{controller} {name}",
            "kind": "value",
            "controller": controller,
            "metric": name,
            "paper": paper,
            "paper_approximate": controller == "pid",
            "ours": None,
            "ci95": None,
            "deviation_percent": None,
            "reproduced": None,
            "reason": "",
        }
        if controller not in stats or stats[controller][name]["mean"] is None:
            entry["reason"] = f"{controller} was not compared (or diverged)"
            return entry
        m = stats[controller][name]
        entry["ours"] = m["mean"]
        entry["ci95"] = m["ci95"]
        entry["deviation_percent"] = 100.0 * (m["mean"] - paper) / paper
        if not_comparable:
            entry["reason"] = not_comparable
            return entry
        entry["reproduced"] = bool(abs(m["mean"] - paper) <= VALUE_TOLERANCE * abs(paper))
        if not entry["reproduced"]:
            reasons = [r for r in (authority_reason, hybrid_reading if controller == "hybrid" else pid_reading) if r]
            entry["reason"] = "; ".join(reasons)
        return entry

    entries = [value_entry(c, name) for c in ("hybrid", "pid") for name in BOUND_METRICS]

    consistency = []
    for name in BOUND_METRICS:
        implied = 100.0 * (1.0 - PAPER_VALUES["hybrid"][name] / PAPER_VALUES["pid"][name])
        consistent = abs(implied - PAPER_REDUCTIONS[name]) <= CONSISTENCY_TOLERANCE_PP
        consistency.append(
            f"{name}: 1 - {PAPER_VALUES['hybrid'][name]:g}/{PAPER_VALUES['pid'][name]:g} = {implied:.2f} % "
            f"vs reported {PAPER_REDUCTIONS[name]:g} % ({'consistent' if consistent else 'INCONSISTENT'})"
        )
        entry: dict[str, Any] = {
            "quantity": f"{name} reduction hybrid vs PID [%]",
            "kind": "reduction",
            "controller": "hybrid",
            "metric": name,
            "paper": PAPER_REDUCTIONS[name],
            "implied_by_paper": implied,
            "paper_consistent": consistent,
            "ours": None,
            "ci95": None,
            "deviation_pp": None,
            "reproduced": None,
            "reason": "",
        }
        if "hybrid" in stats and "pid" in stats and stats["pid"][name]["mean"] not in (None, 0.0) \
                and stats["hybrid"][name]["mean"] is not None:
            h, p = stats["hybrid"][name], stats["pid"][name]
            ours = -relative_change(h["mean"], p["mean"])
            ci = paired_relative_ci95(h["values"], p["values"])
            entry["ours"] = ours
            entry["ci95"] = None if ci is None else [-ci[1], -ci[0]]
            entry["deviation_pp"] = ours - PAPER_REDUCTIONS[name]
            entry["reproduced"] = None if not_comparable else \
                bool(abs(ours - PAPER_REDUCTIONS[name]) <= REDUCTION_TOLERANCE_PP)
            if not_comparable:
                entry["reason"] = not_comparable
            elif not entry["reproduced"]:
                entry["reason"] = (
                    f"follows from the reproduced values, hybrid {h['mean']:.4g} vs PID {p['mean']:.4g}"
                    + (f"; {authority_reason}" if authority_reason else "")
                )
        else:
            entry["reason"] = "needs both hybrid and pid in the comparison"
        entries.append(entry)

    all_consistent = all("INCONSISTENT" not in c for c in consistency)
    notes = [
        "The paper's reductions " + ("agree" if all_consistent else "do NOT all agree")
        + " with its own values within rounding: " + "; ".join(consistency)
        + ". The PID values are given only as 'approximately', so this consistency says little about them.",
    ]
    if not_comparable:
        notes.insert(0, not_comparable[0].upper() + not_comparable[1:] + ": no figure is marked reproduced or not.")
    if authority_note:
        notes.append(authority_note)
    n_rep = sum(1 for e in entries if e["reproduced"])
    n_known = sum(1 for e in entries if e["reproduced"] is not None)
    return {
        "source": PAPER_SOURCE,
        "tolerance": (
            f"a value is reproduced within {VALUE_TOLERANCE * 100:g} % of the paper's figure (the mean over seeds); "
            f"a reduction within {REDUCTION_TOLERANCE_PP:g} percentage points"
        ),
        "value_tolerance_rel": VALUE_TOLERANCE,
        "reduction_tolerance_pp": REDUCTION_TOLERANCE_PP,
        "entries": entries,
        "reproduced_count": n_rep,
        "checked_count": n_known,
        "comparable": not differs,
        "differences": differs,
        "paper_consistent": all_consistent,
        "consistency": consistency,
        "open_loop": open_loop,
        "authority": auth,
        "notes": notes,
    }


# ---------------------------------------------------------------------------
# The one entry point, save and load
# ---------------------------------------------------------------------------


class ComparisonPayload(dict):
    """The comparison payload (a plain JSON-able dict) that also carries its runs.

    ``.results`` is ``{controller: [SimResult per seed]}`` and ``.bound_full``
    the full bound dict (with its trajectory) or None; neither is part of the
    JSON. :func:`save_comparison` uses ``.results`` when no results are passed.
    """

    results: dict[str, list[SimResult]]
    bound_full: dict | None


def run_comparison(
    scenario: Scenario,
    controllers: Iterable[str] = DEFAULT_CONTROLLERS,
    baseline: str = "pid",
    seeds: Iterable[int] | int = 10,
    jobs: int | None = None,
    overrides: Sequence[str] = (),
    progress: ProgressFn | None = None,
    with_bound: bool = True,
    bound: Mapping[str, Any] | None = None,
    address: str | None = None,
    variants: Mapping[str, tuple[Scenario, str]] | None = None,
    keep_trajectories: bool = True,
) -> ComparisonPayload:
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
    address : str, optional
        A Dask scheduler address: the runs go to that cluster
        (:mod:`mpcsmc_cli.runner`) instead of local processes; same payload.
    variants : mapping, optional
        label → (scenario, controller) from :func:`tuned_variant`: rows of a
        controller on its tuned scenario, beside the others (add the label to
        ``controllers``).
    keep_trajectories : bool
        Keep every run's trajectory in ``.results`` (needed to save the runs);
        False keeps the metrics only (``compare`` without ``--out``).

    Returns
    -------
    ComparisonPayload
        The ``--json`` payload (see the module docstring) with ``.results``.

    Raises
    ------
    InputError
        Unknown controller or baseline, bad seeds or jobs.
    """
    controllers = resolve_controllers(controllers, baseline, variants)
    if isinstance(seeds, (int, np.integer)) and not isinstance(seeds, bool):
        seeds = seeds_from_options(int(seeds))
    seeds = check_seeds(seeds)
    jobs = check_jobs(jobs)
    if keep_trajectories:
        check_kept_memory(scenario, len(controllers) * len(seeds))
    results, computed, note = run_all(scenario, controllers, seeds, jobs=jobs, overrides=overrides,
                                      progress=progress, with_bound=with_bound and bound is None,
                                      address=address, variants=variants,
                                      keep_trajectories=keep_trajectories)
    if bound is not None:
        computed, note = dict(bound), ""
    payload = ComparisonPayload(summarize(scenario, results, baseline, seeds, bound=computed,
                                          bound_note=note, overrides=overrides))
    payload.results = results
    payload.bound_full = computed
    return payload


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


def run_folder_name(seed: int) -> str:
    """``seed-<seed>``: the folder of one run under ``runs/<controller>/``."""
    return f"seed-{int(seed)}"


def save_comparison(
    payload: Mapping[str, Any],
    results: Mapping[str, Sequence[SimResult]] | None,
    dest: Path,
    analysis: Mapping[str, Any] | None = None,
    argv: list[str] | None = None,
    force: bool = False,
    analysis_note: str = "",
) -> Path:
    """Write a comparison folder atomically (layout in the module docstring; an output of kind ``compare``).

    Parameters
    ----------
    payload : dict
        From :func:`run_comparison`.
    results : mapping controller -> list of SimResult, or None
        The runs, in ``payload["seeds"]`` order; None takes ``payload.results``.
    dest : path
        The folder; replaced as a whole, never left half-written (also on Ctrl-C).
    analysis : dict, optional
        An ``analyze`` dict, saved as ``analysis.json``.
    force : bool
        Replace a non-empty folder that is not an earlier ``compare`` output (``--force``).
    analysis_note : str, optional
        Why the analysis is missing (saved as ``analysis-error.txt`` when
        ``analysis`` is None), so a report of the folder says why.
    """
    if results is None:
        results = getattr(payload, "results", None)
        if results is None:
            raise ValueError("save_comparison needs the runs: pass results or a payload from run_comparison")
    seeds = list(payload["seeds"])
    controllers = [row["controller"] for row in payload["rows"]]
    for c in controllers:
        runs = results.get(c)
        if runs is None or [r.seed for r in runs] != seeds:
            raise ValueError(f"results for {c!r} do not match the payload's seeds {seeds}")
    first = results[controllers[0]][0]
    dest = Path(dest)
    if dest.exists() and not dest.is_dir():
        raise InputError("--out", None, str(dest), "exists and is not a folder")
    with atomic_folder(dest, "compare", force) as tmp:
        (tmp / "comparison.json").write_text(dumps_json(dict(payload)), encoding="utf-8")
        (tmp / "scenario.toml").write_text(first.scenario_toml, encoding="utf-8")
        if analysis is not None:
            (tmp / "analysis.json").write_text(dumps_json(dict(analysis)), encoding="utf-8")
        elif analysis_note:
            (tmp / "analysis-error.txt").write_text(analysis_note + "\n", encoding="utf-8")
        prov = provenance(seeds[0], argv)
        prov["seeds"] = seeds
        (tmp / "provenance.json").write_text(dumps_json(prov), encoding="utf-8")
        for c in controllers:
            for r in results[c]:
                folder = tmp / "runs" / c / run_folder_name(r.seed)
                folder.mkdir(parents=True)
                write_result_files(r, folder, argv)
    return dest


def load_comparison(folder: Path) -> tuple[dict[str, Any], dict[str, list[SimResult]], dict[str, Any] | None]:
    """Read a folder written by :func:`save_comparison` (no re-simulation).

    Returns
    -------
    (payload, {controller: [SimResult per seed]}, analysis or None)

    Raises
    ------
    InputError
        Not a comparison folder, unreadable JSON, a missing run.
    """
    folder = Path(folder)
    src = str(folder)
    if not folder.is_dir():
        raise InputError(src, None, None, "comparison folder not found")
    path = folder / "comparison.json"
    if not path.is_file():
        raise InputError(src, None, None, "not a comparison folder: comparison.json missing")
    try:
        payload = json.loads(path.read_text(encoding="utf-8"))
        controllers = [row["controller"] for row in payload["rows"]]
        seeds = [int(s) for s in payload["seeds"]]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(str(path), None, None, f"cannot read comparison: {exc.__class__.__name__}: {exc}") from None
    results = {}
    for c in controllers:
        runs = []
        for s in seeds:
            run_dir = folder / "runs" / c / run_folder_name(s)
            if not run_dir.is_dir():
                raise InputError(src, None, None, f"run missing: runs/{c}/{run_folder_name(s)}")
            runs.append(load_result(run_dir))
        results[c] = runs
    analysis = None
    a_path = folder / "analysis.json"
    if a_path.is_file():
        try:
            analysis = json.loads(a_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise InputError(str(a_path), None, None, f"cannot read analysis: {exc}") from None
    return payload, results, analysis


__all__ = [
    "BOUND_METRICS", "COMPARED_METRICS", "ComparisonPayload", "DEFAULT_CONTROLLERS", "EFFORT_METRICS",
    "LOWER_IS_BETTER", "PAPER_REDUCTIONS", "PAPER_VALUES", "REDUCTION_TOLERANCE_PP", "TRACKING_METRICS",
    "VALUE_TOLERANCE", "authority_summary", "check_seeds", "compute_bound", "load_comparison", "mean_ci95",
    "paired_relative_ci95", "paper_table", "parse_name_list", "parse_seed_list", "relative_change",
    "resolve_controllers", "run_all", "tuned_variant", "run_comparison", "save_comparison", "seeds_from_options", "summarize",
]
