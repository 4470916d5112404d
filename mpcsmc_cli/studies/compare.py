"""The comparison study: analyse, compare over seeds, save — the one pipeline behind ``compare`` and ``report``.

``mpcsmc compare --out DIR`` and ``mpcsmc report`` both save a comparison folder
(:func:`mpcsmc_cli.results.save_comparison`) that carries its analysis, so a
report renders every figure from the folder without re-simulating. The
analysis' preview-optimal bound is the comparison's (computed once); without an
analysis the bound runs as one more task beside the runs
(:func:`mpcsmc_cli.comparison.run_comparison`). A failing analysis does not cost
the runs: the folder then holds why (``analysis-error.txt``).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
import json
from pathlib import Path
from typing import Callable, Mapping, Sequence

from mpcsmc_cli.analysis import analyze_or_note, bound_time_estimate
from mpcsmc_cli.exec.beside import beside
from mpcsmc_cli.comparison import check_kept_memory, resolve_controllers, run_comparison
from mpcsmc_cli.analysis.records import Analysis
from mpcsmc_cli.errors import InputError
from mpcsmc_cli.results import (Comparison, SimResult, check_output_destination, comparison_from_payload, load_result,
                                run_folder_name, save_comparison)
from mpcsmc_cli.scenario import Scenario

StageProgress = Callable[[str, int, int], None]
"""``progress(stage, done, total)``: stage ``"analyze"`` (0/1, then 1/1), the analysis' own stages
(``"bound"``, ``"short simulation"``), then ``"simulate"`` after every finished run."""


@dataclass(frozen=True)
class CompareStudy:
    """What :func:`compare_study` gives: the comparison (with its runs), and its analysis or why there is none."""

    comparison: Comparison
    analysis: Analysis | None
    analysis_note: str


def compare_study(
    scenario: Scenario,
    controllers: Sequence[str],
    baseline: str,
    seeds: Sequence[int] | int,
    *,
    variants: Mapping[str, tuple[Scenario, str]] | None = None,
    overrides: Sequence[str] = (),
    jobs: int | None = None,
    address: str | None = None,
    bound: bool = True,
    analyse: bool = True,
    dest: Path | None = None,
    argv: list[str] | None = None,
    force: bool = False,
    announce: Callable[[dict], None] | None = None,
    progress: StageProgress | None = None,
    runs_beside: bool = False,
) -> CompareStudy:
    """Analyse ``scenario`` (when ``analyse``), compare ``controllers`` over ``seeds``, save to ``dest``.

    Parameters
    ----------
    scenario : Scenario
    controllers, baseline, seeds, variants, overrides, jobs, address
        As :func:`mpcsmc_cli.comparison.run_comparison`.
    bound : bool
        Compute the preview-optimal bound (``--no-bound`` gives False): the analysis' when it is
        computed, else a task beside the runs.
    analyse : bool
        Run :func:`mpcsmc_cli.analysis.analyze_or_note` first and save it with the comparison.
    dest : Path, optional
        The comparison folder (:func:`~mpcsmc_cli.results.save_comparison`, replaced only when an
        earlier ``compare`` wrote it, or with ``force``); checked, and the memory its kept runs need,
        before any work. None: nothing is saved and the runs keep their metrics only.
    argv : list of str, optional
        The command line, recorded in the folder's provenance.
    announce : callable, optional
        Given :func:`mpcsmc_cli.analysis.bound_time_estimate` before the analysis computes its bound
        (the command line says when that will take long).
    progress : callable, optional
        ``progress(stage, done, total)`` (:data:`StageProgress`).
    runs_beside : bool
        With ``analyse`` and no cluster: make the runs in a forked copy of this process
        (:func:`mpcsmc_cli.exec.beside.beside`) while the analysis runs here, so both cores work and the
        libraries the analysis imports (python-control, scipy.signal, matplotlib) stay this process's for
        what follows (the report's figures). The runs come back through a pipe, trajectories included,
        so it suits a report's few seeds, not a large ``compare --out``. Same runs, same payload.
    """
    if dest is not None:
        check_output_destination(dest, "compare", force)  # a bad destination fails before the runs, not after them
        n_runs = len(resolve_controllers(controllers, baseline, variants)) * (
            seeds if isinstance(seeds, int) else len(list(seeds)))
        # before the analysis (and its bound) too: a run that cannot be kept fails in a second, not after minutes
        check_kept_memory(scenario, n_runs)
    analysis, note, runs = None, "", None

    run_progress = _simulate_progress(progress)
    if analyse:
        if bound and announce is not None:
            announce(bound_time_estimate(scenario))
        if progress is not None:
            progress("analyze", 0, 1)
        beside_runs = runs_beside and address is None
        with (beside(_runs, scenario, controllers, baseline, seeds, jobs, list(overrides), variants,
                     dest is not None, progress=progress) if beside_runs else contextlib.nullcontext()) as later:
            analysis, note = analyze_or_note(scenario, bound=bound, progress=progress)
            if progress is not None:
                progress("analyze", 1, 1)
            if later is not None:
                runs = later()

    comparison = run_comparison(
        scenario, controllers, baseline, seeds, jobs=jobs, overrides=list(overrides), progress=run_progress,
        with_bound=bound and analysis is None, bound=None if analysis is None else analysis.bound,
        address=address, variants=variants, keep_trajectories=dest is not None, results=runs,
    )
    if dest is not None:
        save_comparison(comparison, comparison.runs, dest, analysis=analysis, argv=argv, force=force,
                        analysis_note=note)
    return CompareStudy(comparison=comparison, analysis=analysis, analysis_note=note)


def _runs(scenario, controllers, baseline, seeds, jobs, overrides, variants, keep_trajectories,
          progress: StageProgress | None = None):
    """The comparison's runs alone (``run_comparison(...).runs``), in the forked copy of ``runs_beside``."""
    import scipy.linalg.lapack  # noqa: F401 - the QP's LAPACK binding, imported once here, not in each worker

    return run_comparison(scenario, controllers, baseline, seeds, jobs=jobs, overrides=overrides,
                          progress=_simulate_progress(progress), with_bound=False, variants=variants,
                          keep_trajectories=keep_trajectories).runs


def _simulate_progress(progress: StageProgress | None) -> Callable[[int, int], None]:
    """``run_comparison``'s ``progress(done, total)`` as the ``"simulate"`` stage of ``progress``."""

    def run_progress(done: int, total: int) -> None:
        if progress is not None:
            progress("simulate", int(done), int(total))

    return run_progress


def load_comparison(folder: Path) -> tuple["Comparison", dict[str, list[SimResult]], "Analysis | None"]:
    """Read a folder written by :func:`mpcsmc_cli.results.save_comparison` (no re-simulation).

    Returns
    -------
    (Comparison with its runs, {controller: [SimResult per seed]}, Analysis or None)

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
        try:  # a pydantic ValidationError is a ValueError
            analysis = Analysis.from_json(json.loads(a_path.read_text(encoding="utf-8")))
        except (OSError, ValueError) as exc:
            raise InputError(str(a_path), None, None, f"cannot read analysis: {exc}") from None
    return comparison_from_payload(payload, path, runs=results), results, analysis


__all__ = ["CompareStudy", "StageProgress", "compare_study", "load_comparison"]
