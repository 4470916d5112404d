"""The closed-loop runs of ``compare``: every (controller, seed), its seeds in batches, back in order.

:func:`run_all` cuts each controller's seeds into batches (one task each,
:func:`_run_batch`: the seeds of a batch advance together) and hands them, with
one more task of the caller's (``side_task``: ``compare``'s preview-optimal
bound), to :func:`mpcsmc_cli.exec.tasks.run_tasks`: serially, on a local
process pool or on a Dask cluster, with its one Ctrl-C policy. Each run is put
back in its (controller, seed) place.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

from mpcsmc_cli.exec.tasks import ProgressFn, check_jobs, run_tasks

if TYPE_CHECKING:
    from mpcsmc_cli.results import SimResult
    from mpcsmc_cli.scenario import Scenario


def _preload(controllers: Sequence[str]) -> None:
    """Import the simulation and controller modules once in the parent, so forked workers inherit them."""
    import mpcsmc_cli.simulation  # noqa: F401
    from mpcsmc_cli.controllers import make_controller

    for name in controllers:
        make_controller(name)


def _run_batch(scenario: Scenario, controller: str, seeds: Sequence[int], overrides: list[str],
               label: str | None = None, keep_trajectory: bool = True) -> list[SimResult]:
    """The runs of one controller over ``seeds``, advanced together (:func:`mpcsmc_cli.simulation.simulate_many`;
    each result is the one ``simulate(..., seed=s)`` gives)."""
    from mpcsmc_cli.simulation import simulate_many

    # metrics only (keep_trajectory False): a comparison of many long runs must not hold (or pickle) every trajectory
    results = simulate_many(scenario, controller, seeds, overrides=overrides, keep_trajectory=keep_trajectory)
    if label is not None:  # a tuned variant's row: its label, not the controller's name
        results = [dataclasses.replace(result, controller=label) for result in results]
    return results


#: Most seeds of one controller advanced together in one task. The batch's per-sample numpy calls are
#: paid once per batch, so larger batches cost less a run (the paper's hybrid, 1000 seeds: 7.0 s CPU in
#: batches of 125, 4.1 s in one batch); the memory of a batch is bounded by
#: :data:`mpcsmc_cli.simulation.BATCH_BYTES` (a longer run is cut into smaller batches there).
BATCH_SEEDS_MAX = 1024


def _seed_chunks(seeds: Sequence[int], jobs: int) -> list[list[int]]:
    """``seeds`` cut into consecutive batches of at most :data:`BATCH_SEEDS_MAX` (and at least two per worker)."""
    seeds = list(seeds)
    size = max(1, min(BATCH_SEEDS_MAX, math.ceil(len(seeds) / max(1, jobs))))
    return [seeds[i:i + size] for i in range(0, len(seeds), size)]


def run_all(
    scenario: Scenario,
    controllers: Sequence[str],
    seeds: Sequence[int],
    jobs: int | None = None,
    overrides: Sequence[str] = (),
    progress: ProgressFn | None = None,
    side_task: tuple[Callable[..., Any], tuple] | None = None,
    address: str | None = None,
    variants: Mapping[str, tuple[Scenario, str]] | None = None,
    keep_trajectories: bool = True,
) -> tuple[dict[str, list[SimResult]], Any]:
    """Run every controller for every seed, serially (jobs = 1) or over processes.

    Returns ``({controller: [SimResult per seed, in seed order]}, side)``: ``side`` is
    ``fn(*args)`` of ``side_task = (fn, args)`` (a picklable function, run as one more
    task, first, beside the runs; ``compare`` gives its preview-optimal bound), None without one.
    The seeds of one controller advance together, in batches of at most
    :data:`BATCH_SEEDS_MAX` (one task each; :func:`_run_batch`). Each run is a
    pure function of (scenario, controller, seed), equal to ``simulate(..., seed=s)``
    and put back in its place, to the bit (the MPC cores of a batch too, with or
    without the C solve), so ``jobs``, which sets the batch sizes, moves no
    result. ``progress(done, total)`` counts runs and is
    called after each finished batch (the side task counts as one).
    ``variants`` maps a label to (scenario, controller): that row runs the
    controller on its own (tuned) scenario.
    """
    jobs = check_jobs(jobs)
    with_side = side_task is not None
    overrides = list(overrides)
    variants = dict(variants or {})

    def job(c: str, chunk: list[int]) -> tuple:
        if c in variants:
            vs, vc = variants[c]
            return vs, vc, chunk, [], c, keep_trajectories
        return scenario, c, chunk, overrides, None, keep_trajectories

    # one task per controller and batch of seeds: the seeds of a batch advance together
    chunks = [(c, chunk) for c in controllers for chunk in _seed_chunks(seeds, jobs if address is None else 8)]
    tasks = ([side_task] if with_side else []) + [(_run_batch, job(c, chunk)) for c, chunk in chunks]
    weights = ([1] if with_side else []) + [len(chunk) for _c, chunk in chunks]  # progress counts runs
    done_tasks = run_tasks(tasks, jobs=jobs, address=address, progress=progress, weights=weights,
                           warm=lambda: _preload([variants[c][1] if c in variants else c for c in controllers]))
    side = done_tasks.pop(0) if with_side else None
    out: dict[tuple[str, int], SimResult] = {}
    for (c, chunk), runs in zip(chunks, done_tasks):
        for s, run in zip(chunk, runs):
            out[(c, s)] = run
    return {c: [out[(c, s)] for s in seeds] for c in controllers}, side


__all__ = ["BATCH_SEEDS_MAX", "run_all"]
