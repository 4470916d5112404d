"""Make a whole report folder atomically: the data, then the rendering from the saved data.

``report_from_scenario`` runs the comparison (and the analysis) and saves them
into ``DEST/data/`` in the ``compare --out`` layout; ``report_from_folder``
copies an existing saved folder into ``DEST/data/``. Both then render only
from ``DEST/data/``, inside :func:`mpcsmc_cli.results.atomic_folder`, so an
error or Ctrl-C leaves nothing behind.
"""

from __future__ import annotations

import json
import os
import shutil
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Sequence

from mpcsmc_cli.controllers import make_controller
from mpcsmc_cli.errors import InputError
from mpcsmc_cli.ident.scenario_out import load_sidecar, sidecar_path
from mpcsmc_cli.implementation_sweep import SWEEP_FILE, run_implementation_sweep
from mpcsmc_cli.report.data import load_report_data
from mpcsmc_cli.report.identification import IDENT_FILE, read_identification
from mpcsmc_cli.report.implementation import check_exports, copy_exports
from mpcsmc_cli.report.render import RenderedReport, render_loaded, render_report
from mpcsmc_cli.results import atomic_folder, check_output_destination, dumps_json
from mpcsmc_cli.robust import run_robust
from mpcsmc_cli.exec.tasks import check_jobs
from mpcsmc_cli.studies.compare import compare_study

Progress = Callable[[str, int, int], None]


def default_report_dir(scenario_name: str, now: datetime | None = None, base: Path = Path("reports")) -> Path:
    """``reports/<scenario>-<UTC timestamp>/`` relative to the current folder (``-2``, ``-3`` if taken)."""
    now = now or datetime.now(timezone.utc)
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in scenario_name) or "scenario"
    dest = base / f"{safe}-{now.strftime('%Y%m%d-%H%M%S')}"
    n = 2
    while dest.exists():  # two reports in the same second never share a folder
        dest = base / f"{safe}-{now.strftime('%Y%m%d-%H%M%S')}-{n}"
        n += 1
    return dest


def peek_scenario_name(folder: Path) -> str:
    """The scenario name of a saved folder (for the default report folder name), without loading the runs."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InputError("--from", "DIR", str(folder), "is a file, not a results folder")
    if not folder.is_dir():
        raise InputError("--from", "DIR", str(folder), "no such results folder")
    for name in ("comparison.json", "metrics.json"):
        p = folder / name
        if p.is_file():
            try:
                return str(json.loads(p.read_text(encoding="utf-8"))["scenario"])
            except (OSError, ValueError, KeyError, TypeError) as exc:
                raise InputError(str(p), None, None, f"cannot read: {exc.__class__.__name__}: {exc}") from None
    runs = sorted((folder / "runs").glob("*/seed-*/metrics.json")) if (folder / "runs").is_dir() else []
    if runs:
        return peek_scenario_name(runs[0].parent)
    raise InputError("--from", "DIR", str(folder), "not a saved result: no comparison.json, metrics.json or runs/")


def check_saved_baseline(folder: Path, baseline: str) -> None:
    """With ``--from``, ``--baseline`` can only name the baseline the saved results were compared against.

    A saved ``compare`` folder has one baseline (its relative changes and
    intervals are against it); a single ``simulate`` run has none, so only its
    own controller is accepted.
    """
    folder = Path(folder)
    saved = None
    where = "the saved comparison"
    if (folder / "comparison.json").is_file():
        try:
            saved = json.loads((folder / "comparison.json").read_text(encoding="utf-8")).get("baseline")
        except (OSError, ValueError, AttributeError) as exc:
            raise InputError(str(folder / "comparison.json"), None, None, f"cannot read: {exc}") from None
    elif (folder / "metrics.json").is_file():
        try:
            saved = json.loads((folder / "metrics.json").read_text(encoding="utf-8")).get("controller")
        except (OSError, ValueError, AttributeError) as exc:
            raise InputError(str(folder / "metrics.json"), None, None, f"cannot read: {exc}") from None
        where = "the saved run"
    elif (folder / "runs").is_dir() and (folder / "runs" / "pid").is_dir():
        saved = "pid"  # a folder of runs only: the report aggregates against pid
    if baseline != saved:
        raise InputError("--baseline", "controller", baseline,
                         f"{where} in {folder} is against {saved!r}; --baseline only chooses the baseline "
                         "when simulating (drop it, or use the saved one)")


def check_report_dest(dest: Path, source: Path | None = None, force: bool = False) -> None:
    """Refuse a destination that is a file, or a non-empty folder that is not an earlier report.

    A report folder is replaced as a whole, so it must not be, say, the
    current folder or a folder of other results: only a folder an earlier
    ``mpcsmc report`` wrote (its marker, see
    :func:`mpcsmc_cli.results.check_output_destination`) is replaced, unless ``force``.
    """
    dest = Path(dest)
    if source is not None:
        s, d = Path(source).resolve(), dest.resolve()
        if s == d or s in d.parents or d in s.parents:
            raise InputError("--out", None, str(dest), "must not be the --from folder, inside it, or contain it")
    check_output_destination(dest, "report", force)


def _moved(rendered: RenderedReport, tmp: Path, dest: Path) -> RenderedReport:
    def m(p):
        return None if p is None else dest / Path(p).relative_to(tmp)

    return RenderedReport(html=m(rendered.html), pdf=m(rendered.pdf), figures=[m(p) for p in rendered.figures],
                          missing=rendered.missing)


def check_links(folder: Path) -> None:
    """Refuse a results folder holding a symbolic link that cannot be copied into the report's ``data/``.

    A link that loops (``a -> b -> a``, ``x -> x``), points nowhere, or points at a folder that contains
    it (``runs/up -> ..``: copying would recurse without end) is an :class:`InputError` naming the link.
    """
    folder = Path(folder)
    for root, dirs, files in os.walk(folder, followlinks=False):
        for name in dirs + files:
            path = Path(root) / name
            if not path.is_symlink():
                continue
            try:
                target = path.resolve(strict=True)
            except RuntimeError:  # Python < 3.13 raises RuntimeError on a loop in resolve()
                target = None
            except OSError:
                target = None
            if target is None:
                raise InputError("--from", None, str(path), "a symbolic link that loops or points nowhere; "
                                 "remove it or give a folder without it")
            if target.is_dir() and (target == path.parent.resolve() or target in path.parent.resolve().parents):
                raise InputError("--from", None, str(path), f"a symbolic link to {target}, a folder that contains "
                                 "it: copying the results would never end; remove the link")


def report_from_folder(source: Path, dest: Path, *, pdf: bool = True, progress: Progress | None = None,
                       command: list[str] | None = None, force: bool = False,
                       exports: Sequence[Path] = (), identification: Path | None = None) -> RenderedReport:
    """Render a saved ``compare --out`` / ``simulate --out`` folder into the report folder ``dest``.

    The saved data are copied to ``dest/data/`` so the report folder holds the
    data behind its figures. Nothing is simulated. ``identification``: a saved ``identify --out``
    (:func:`mpcsmc_cli.report.identification.read_identification`), copied to ``data/identification.json``.
    """
    source = Path(source)
    if not source.is_dir():
        raise InputError("--from", "DIR", str(source), "no such results folder")
    dest = Path(dest)
    check_report_dest(dest, source, force)
    check_links(source)  # before reading: a looping link would fail copytree with a list of OSErrors, mid-render
    # read (and check) the folder the user named, so an error names its files, not the copy's
    data = load_report_data(source)
    exports = check_exports(exports)  # (the implementation section: verified C exports, report --export)
    ident = _read_identification(identification)
    with atomic_folder(dest, "report", force) as tmp:
        shutil.copytree(source, tmp / "data", ignore=shutil.ignore_patterns(".*.tmp-*", ".*.old-*"))
        copy_exports(exports, tmp / "data")
        _write_identification(ident, tmp / "data")
        rendered = render_loaded(data, tmp, pdf=pdf, progress=progress, command=command,
                                 source_label=f"data/ (a copy of {source})")
    return _moved(rendered, tmp, dest)


REPORT_ROBUST_SAMPLES = 32
"""Plants the report samples for its robustness section (``mpcsmc robust`` for a larger study)."""
REPORT_ROBUST_WORST_EVALS = 10
"""Closed-loop runs of the worst-case search per controller in the report."""


def _read_identification(path: Path | None) -> dict | None:
    """``report --identification PATH`` read and checked before any work (None without it)."""
    if path is None:
        return None
    return read_identification(path)


def _write_identification(payload: dict | None, data_dir: Path) -> None:
    if payload is None:
        return
    (Path(data_dir) / IDENT_FILE).write_text(dumps_json(payload), encoding="utf-8")


def _copy_identification(scenario, data_dir: Path) -> None:
    """The identification section's data: the ``<stem>.identification.json`` that ``mpcsmc identify --out``
    wrote beside the scenario file, copied to ``data/identification.json`` (nothing when there is none)."""
    src = str(scenario.source).removesuffix(" (with --set)")
    if not src or src.startswith("<"):
        return
    payload = load_sidecar(sidecar_path(Path(src)))
    if payload is not None:
        (data_dir / IDENT_FILE).write_text(dumps_json(payload), encoding="utf-8")


def report_from_scenario(scenario, *, controllers: Sequence[str], baseline: str, seeds: int,
                         overrides: Sequence[str] = (), dest: Path, pdf: bool = True,
                         progress: Progress | None = None, command: list[str] | None = None,
                         jobs: int | None = None, variants: dict | None = None,
                         force: bool = False, bound: bool = True, exports: Sequence[Path] = (),
                         identification: Path | None = None) -> RenderedReport:
    """Run the comparison and the analysis, save them to ``dest/data/``, render from there.

    Parameters
    ----------
    scenario : Scenario
        The resolved scenario (``load_scenario(name, overrides)``).
    controllers : sequence of str
        Controllers to compare; the baseline and ``open-loop`` are added if missing.
    baseline : str
        The controller the others are measured against.
    seeds : int
        Number of disturbance realisations.
    overrides : sequence of str
        The ``--set`` strings (recorded with the runs).
    dest : Path
        The report folder (written atomically).
    variants : dict, optional
        Tuned rows, label → (scenario, controller) (:func:`mpcsmc_cli.comparison.tuned_variant`).
    bound : bool
        Compute the preview-optimal bound (``report --no-bound`` gives ``False``:
        no bound ratios, no bound trace in the figures).
    exports : sequence of Path
        Verified ``mpcsmc export`` folders for the implementation section (copied to ``data/exports/``).
    identification : Path, optional
        A saved ``identify --out`` (folder, sidecar or identified scenario) for the identification section,
        instead of the sidecar beside the scenario file.
    """
    variants = dict(variants or {})
    ctrls = list(dict.fromkeys([*controllers, *variants, baseline, "open-loop"]))
    for c in ctrls:
        make_controller(variants[c][1] if c in variants else c)
    if seeds < 1:
        raise InputError("--seeds", "seeds", seeds, "must be >= 1")
    check_report_dest(Path(dest), force=force)
    exports = check_exports(exports)  # (the implementation section: verified C exports, report --export)
    ident = _read_identification(identification)
    with atomic_folder(Path(dest), "report", force) as tmp:
        data_dir = tmp / "data"
        # the analysis and the runs, saved as a `compare --out` folder (the analysis' bound used as is)
        compare_study(scenario, ctrls, baseline, seeds, variants=variants, overrides=overrides, jobs=jobs,
                      bound=bound, analyse=True, dest=data_dir, argv=command, progress=progress,
                      runs_beside=True)
        copy_exports(exports, data_dir)
        if scenario.uncertainty.entries():  # the robustness section (mpcsmc_cli.report.robustness)

            def robust_progress(done, total):
                if progress is not None:
                    progress("robust", int(done), int(total))

            robust = run_robust(scenario, samples=REPORT_ROBUST_SAMPLES, controllers=ctrls, jobs=check_jobs(jobs),
                                worst_evals=REPORT_ROBUST_WORST_EVALS, progress=robust_progress)
            (data_dir / "robust.json").write_text(dumps_json(robust.to_json()), encoding="utf-8")
        if not scenario.implementation.ideal_loop():  # the implementation sweep (mpcsmc_cli.implementation_sweep)

            def sweep_progress(done, total):
                if progress is not None:
                    progress("sweep", int(done), int(total))

            sweep = run_implementation_sweep(scenario, ctrls, variants=variants, jobs=check_jobs(jobs),
                                             progress=sweep_progress)
            (data_dir / SWEEP_FILE).write_text(dumps_json(sweep.to_json()), encoding="utf-8")
        if ident is not None:
            _write_identification(ident, data_dir)
        else:
            _copy_identification(scenario, data_dir)
        rendered = render_report(data_dir, tmp, pdf=pdf, progress=progress, command=command,
                                 source_label="data/ (simulated for this report)")
    return _moved(rendered, tmp, Path(dest))
