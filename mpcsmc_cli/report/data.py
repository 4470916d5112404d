"""Load what a report shows: saved runs, the comparison and the analysis.

The report reads results, it never recomputes them. Two kinds of folder are
understood:

``compare --out DIR``  ``DIR/comparison.json``, ``DIR/scenario.toml``,
                       ``DIR/analysis.json`` (optional) and every run as
                       ``DIR/runs/<controller>/seed-<seed>/``.
``simulate --out DIR`` one run folder (``trajectory.csv``, ``metrics.json``, ...).

Where ``comparison.json`` is missing (a single run, or a folder of runs
only), the per-controller summary (mean, 95 % interval over seeds, relative
change against the baseline) is aggregated here from the saved per-run
metrics; no closed loop is run.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mpcsmc_cli.errors import InputError
from mpcsmc_cli.analysis.records import Analysis, read_analysis_file
from mpcsmc_cli.results import Comparison, SimResult, load_result, read_comparison_file

#: Controllers in the order the report shows them.
CONTROLLER_ORDER = ("hybrid", "mpc", "smc", "pid", "open-loop")


@dataclass
class ReportData:
    """Everything one report shows, as loaded from a folder.

    Attributes
    ----------
    source : str
        The folder the data came from.
    kind : str
        ``"compare"`` or ``"simulate"``.
    runs : dict
        ``{controller: [SimResult, ...]}`` (one per seed, seeds ascending).
    comparison : Comparison
        The comparison (from ``comparison.json`` or aggregated here).
    analysis : Analysis or None
        The ``analyze`` output, when it was saved.
    scenario_toml : str
        The resolved scenario the runs used.
    scenario : Scenario or None
        ``scenario_toml`` parsed (None if it cannot be parsed).
    provenance : dict
        ``provenance.json`` of the folder or of its first run.
    """

    source: str
    kind: str
    runs: dict[str, list[SimResult]]
    comparison: Comparison
    analysis: Analysis | None
    scenario_toml: str
    scenario: Any
    provenance: dict[str, Any] = field(default_factory=dict)
    analysis_note: str = ""

    @property
    def controllers(self) -> list[str]:
        return list(self.runs)

    @property
    def baseline(self) -> str | None:
        return self.comparison.baseline

    @property
    def Ts(self) -> float:
        """The runs' sample period: the scenario's, else the first run's time step (1 without two samples)."""
        if self.scenario is not None:
            return float(self.scenario.simulation.Ts)
        t = next(iter(self.runs.values()))[0].trajectory["t"]
        return float(t[1] - t[0]) if len(t) > 1 else 1.0

    @property
    def T(self) -> float:
        """The runs' duration: the scenario's T, else the longest first run's last sample plus Ts (the time
        axis of every time plot, also when a run diverged early)."""
        if self.scenario is not None:
            return float(self.scenario.simulation.T)
        return max(float(r.trajectory["t"][-1]) + self.Ts for rs in self.runs.values() for r in rs[:1])

    @property
    def seeds(self) -> list[int]:
        first = next(iter(self.runs.values()))
        return [r.seed for r in first]

    @property
    def scenario_name(self) -> str:
        return next(iter(self.runs.values()))[0].scenario_name

    @property
    def readings(self) -> dict[str, str]:
        return next(iter(self.runs.values()))[0].readings

    def first_run(self, controller: str) -> SimResult | None:
        runs = self.runs.get(controller)
        return runs[0] if runs else None


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(str(path), None, None, f"cannot read JSON: {exc}") from None


def _order(names) -> list[str]:
    names = list(names)
    known = [c for c in CONTROLLER_ORDER if c in names]
    return known + sorted(c for c in names if c not in CONTROLLER_ORDER)


def _seed_of(folder: Path) -> int:
    try:
        return int(folder.name.split("-", 1)[1])
    except (IndexError, ValueError):
        raise InputError(str(folder), None, None, "run folders must be named seed-<integer>") from None


def load_runs(runs_dir: Path) -> dict[str, list[SimResult]]:
    """Every ``runs/<controller>/seed-<seed>/`` folder, controllers in report order."""
    runs: dict[str, list[SimResult]] = {}
    for ctrl_dir in sorted(p for p in Path(runs_dir).iterdir() if p.is_dir()):
        seed_dirs = sorted((p for p in ctrl_dir.glob("seed-*") if p.is_dir()), key=_seed_of)
        if seed_dirs:
            runs[ctrl_dir.name] = [load_result(p) for p in seed_dirs]
    return {c: runs[c] for c in _order(runs)}


def _parse_scenario(text: str, source: str):
    if not text.strip():
        return None
    try:
        from mpcsmc_cli.scenario import scenario_from_dict

        return scenario_from_dict(tomllib.loads(text), source=source, base_dir=str(Path(source).parent))
    except (InputError, tomllib.TOMLDecodeError, ValueError, TypeError, KeyError):
        return None


_NUMBER = (int, float)


def _bad(path: Path, key: str, reason: str) -> InputError:
    return InputError(str(path), key, None, reason)


def _numbers(values: Any) -> bool:
    return isinstance(values, list) and all(v is None or (isinstance(v, _NUMBER) and not isinstance(v, bool))
                                            for v in values)


#: Relative tolerance of the consistency checks (JSON keeps every digit; this only absorbs
#: the rounding of a mean recomputed in another order).
CONSISTENCY_RTOL = 1e-9


def _close(a: float, b: float) -> bool:
    return abs(a - b) <= CONSISTENCY_RTOL * max(abs(a), abs(b), 1e-300)


def check_consistency(comparison: Comparison, runs: dict[str, list[SimResult]], folder: Path) -> None:
    """``comparison.json`` against itself and the saved runs; InputError naming the file and the problem.

    The baseline is one of the rows; every row's controller and every seed has
    its run folder; each metric's per-seed values are the runs' own
    (``metrics.json``) and its mean is the mean of those values.
    """
    path = folder / "comparison.json"
    rows = comparison.rows
    controllers = [row.controller for row in rows]
    if not rows:
        raise _bad(path, "rows", "no controller rows")
    seeds = list(comparison.seeds)
    if not seeds or not all(isinstance(x, int) and not isinstance(x, bool) for x in seeds):
        raise _bad(path, "seeds", "must be a non-empty list of integer seeds")
    if comparison.baseline not in controllers:
        raise _bad(path, "baseline", f"{comparison.baseline!r} is not among the compared controllers {controllers}")
    for i, row in enumerate(rows):
        c = row.controller
        saved = {r.seed: r for r in runs.get(c, [])}
        for s in seeds:
            if s not in saved:
                raise InputError(str(folder), None, None, f"run missing: runs/{c}/seed-{s} (listed in comparison.json)")
        for name, m in row.metrics.items():
            values = list(m.values)
            if not values:
                continue
            where = f"rows[{i}].metrics.{name}"
            if not _numbers(values) or len(values) != len(seeds):
                raise _bad(path, f"{where}.values", f"must be {len(seeds)} numbers or null, one per seed")
            for s, v in zip(seeds, values):
                run_v = saved[s].metrics.get(name)
                if not isinstance(run_v, (int, float)):  # absent, or a block such as ``step``
                    continue
                run_ok = saved[s].status == "ok" and math.isfinite(run_v)
                if (v is None) != (not run_ok) or (v is not None and not _close(float(v), run_v)):
                    raise _bad(path, f"{where}.values", f"seed {s}: {v!r} disagrees with "
                                                        f"runs/{c}/seed-{s}/metrics.json ({run_v!r})")
            if m.mean is not None:
                if any(v is None for v in values):
                    raise _bad(path, f"{where}.mean", "is a number although some per-seed values are null")
                if not _close(float(m.mean), math.fsum(values) / len(values)):
                    raise _bad(path, f"{where}.mean", f"{m.mean!r} is not the mean of its per-seed values "
                                                      f"({math.fsum(values) / len(values)!r})")
    for key, table in (("relative", comparison.relative), ("relative_ci95", comparison.relative_ci95),
                       ("bound_ratio", comparison.bound_ratio)):
        for c in (table or {}):
            if c not in controllers:
                raise _bad(path, f"{key}.{c}", "is not among the compared controllers")


def load_report_data(folder: Path) -> ReportData:
    """Read a saved ``compare --out`` or ``simulate --out`` folder.

    Raises
    ------
    InputError
        When the folder does not exist or holds neither kind of result.
    """
    folder = Path(folder)
    src = str(folder)
    if not folder.is_dir():
        raise InputError(src, None, None, "no such results folder")
    analysis = None
    provenance: dict[str, Any] = {}
    if (folder / "runs").is_dir():
        kind = "compare"
        runs = load_runs(folder / "runs")
        if not runs:
            raise InputError(src, None, None, "runs/ holds no runs/<controller>/seed-<seed>/ folders")
        comparison = None
        if (folder / "comparison.json").is_file():
            comparison = read_comparison_file(folder / "comparison.json")
        if (folder / "analysis.json").is_file():
            analysis = read_analysis_file(folder / "analysis.json")
        toml_path = folder / "scenario.toml"
        scenario_toml = toml_path.read_text(encoding="utf-8") if toml_path.is_file() else ""
        for p in (folder / "provenance.json",):
            if p.is_file():
                provenance = _read_json(p)
    elif (folder / "trajectory.csv").is_file() and (folder / "metrics.json").is_file():
        kind = "simulate"
        result = load_result(folder)
        runs = {result.controller: [result]}
        comparison = None
        scenario_toml = ""
    else:
        raise InputError(src, None, None,
                         "not a saved result: expected comparison.json + runs/ (compare --out) "
                         "or trajectory.csv + metrics.json (simulate --out)")
    first = next(iter(runs.values()))[0]
    if not scenario_toml:
        scenario_toml = first.scenario_toml
    if not provenance:
        run_dir = folder if kind == "simulate" else folder / "runs" / first.controller / f"seed-{first.seed}"
        if (run_dir / "provenance.json").is_file():
            provenance = _read_json(run_dir / "provenance.json")
    scenario = _parse_scenario(scenario_toml, str(folder / "scenario.toml"))
    if comparison is not None:
        check_consistency(comparison, runs, folder)
        comparison = comparison.with_runs(runs)
    if comparison is None:
        comparison = summarize_saved_runs(runs, scenario, src)
    note = ""
    if analysis is None and (folder / "analysis-error.txt").is_file():
        note = (folder / "analysis-error.txt").read_text(encoding="utf-8").strip()
    return ReportData(source=src, kind=kind, runs=runs, comparison=comparison, analysis=analysis,
                      scenario_toml=scenario_toml, scenario=scenario, provenance=provenance, analysis_note=note)


# ---------------------------------------------------------------------------
# Aggregation of saved per-run metrics (used only when comparison.json is absent)
# ---------------------------------------------------------------------------


def summarize_saved_runs(runs: dict[str, list[SimResult]], scenario, source: str) -> Comparison:
    """The comparison of saved runs, by :func:`mpcsmc_cli.comparison.summarize`.

    For a ``simulate --out`` folder (one run) or a ``runs/`` folder saved
    without ``comparison.json``: the same statistics ``compare`` computes, with
    ``pid`` as the baseline when it ran (else the first controller).
    """
    from mpcsmc_cli.comparison import summarize

    if scenario is None:
        raise InputError(source, None, None, "scenario.toml missing or not a valid scenario: cannot summarise the runs")
    baseline = "pid" if "pid" in runs else next(iter(runs))
    seeds = [r.seed for r in next(iter(runs.values()))]
    if any([r.seed for r in results] != seeds for results in runs.values()):
        raise InputError(source, None, None, "the controllers' runs/ folders hold different seeds")
    return summarize(scenario, runs, baseline, seeds).replace(aggregated_by_report=True, runs=runs)
