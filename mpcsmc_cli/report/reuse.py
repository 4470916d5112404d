"""Figures an earlier render of the same data drew, reused by ``report --from`` instead of drawn again.

A report folder keeps, beside ``figures/*.svg``, an index (:data:`INDEX_FILE`) saying for each figure
what it was drawn from: the *units* of the saved data it read and a key, the SHA-256 of the figure's
id, the code version (:func:`code_version`: every source file of the package and the versions of
matplotlib, numpy and scipy) and the digest of each unit. ``report --from REPORT/data`` reads the index
of ``REPORT`` (the folder the data were rendered into) and takes a figure's SVG as it is when the key
computed from the data it renders now is the stored one; any other figure is drawn.

The units are recorded while the figure is drawn, by giving the figure function a view of the data
(:class:`RecordingData`) that notes every part it reads: one run (``run:<controller>/<seed>``, the
files of its folder), the list of controllers and seeds (``index``), the scenario (``scenario``, the
saved scenario.toml), the comparison (``comparison``: comparison.json and every run), one top-level
entry of the analysis (``analysis:<key>``), the paper's marks (``paper``). A figure is a function of
what it read: when none of it changed (and the code did not), drawing it again gives the same SVG
text, so reusing it is the same output as a fresh render, byte for byte. A figure that reads
anything else (an attribute this view does not know, a reference read from a file) is never reused.
No file outside the report folders is read or written: nothing is cached between full reports.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mpcsmc_cli.report.svgfile import inline_svg, standalone_svg

INDEX_FILE = ".mpcsmc-figures.json"
"""The figures' index in a report folder (hidden, like the folder's marker ``.mpcsmc.json``)."""
INDEX_VERSION = 1

_code_version: str | None = None


def code_version() -> str:
    """SHA-256 of every ``.py`` file of the package (path and bytes) and of the plotting libraries' versions."""
    global _code_version
    if _code_version is None:
        from importlib.metadata import PackageNotFoundError, version

        root = Path(__file__).resolve().parents[1]
        h = hashlib.sha256()
        for p in sorted(root.rglob("*.py")):
            h.update(str(p.relative_to(root)).encode() + b"\0" + p.read_bytes() + b"\0")
        for lib in ("matplotlib", "numpy", "scipy"):  # their versions without importing them (--from may not)
            try:
                h.update(f"{lib} {version(lib)}\0".encode())
            except PackageNotFoundError:
                h.update(f"{lib} ?\0".encode())
        _code_version = h.hexdigest()
    return _code_version


UNKEYED = "!"
"""Prefix of a unit that has no digest (something :class:`RecordingData` cannot key): never reused."""


class _Runs(Mapping):
    """``data.runs`` noting which controller's runs are read (``index`` for the set of controllers)."""

    def __init__(self, runs: dict, units: set):
        self._runs, self._units = runs, units

    def __getitem__(self, c):
        return _RunList(c, self._runs[c], self._units)

    def __contains__(self, c):
        self._units.add("index")
        return c in self._runs

    def __iter__(self):
        self._units.add("index")
        return iter(self._runs)

    def __len__(self):
        self._units.add("index")
        return len(self._runs)

    def get(self, c, default=None):
        self._units.add("index")
        return self[c] if c in self._runs else default


class _RunList(Sequence):
    """One controller's runs, noting each run read (``run:<controller>/<seed>``)."""

    def __init__(self, controller: str, runs: list, units: set):
        self._c, self._runs, self._units = controller, runs, units

    def _note(self, r):
        self._units.add(f"run:{self._c}/{r.seed}")
        return r

    def __getitem__(self, i):
        self._units.add("index")  # which run is the i-th depends on the saved seeds
        if isinstance(i, slice):
            return [self._note(r) for r in self._runs[i]]
        return self._note(self._runs[i])

    def __iter__(self):
        self._units.add("index")
        return iter([self._note(r) for r in self._runs])

    def __len__(self):
        self._units.add("index")
        return len(self._runs)


class RecordingAnalysis:
    """The typed analysis (:class:`mpcsmc_cli.analysis.records.Analysis`) noting each section read
    (``analysis:<section>``)."""

    def __init__(self, analysis, units: set):
        self._a, self._units = analysis, units

    def __getattr__(self, name):
        self._units.add(f"analysis:{name}")
        return getattr(self._a, name)


def _noted(unit: str, name: str) -> property:
    """An attribute of the data read as it is, noting ``unit``."""

    def get(self):
        self._units.add(unit)
        return getattr(self._data, name)

    return property(get)


class RecordingData:
    """A :class:`~mpcsmc_cli.report.data.ReportData` for a figure function, noting what it reads."""

    def __init__(self, data, units: set):
        self._data, self._units = data, units
        sc = data.scenario
        if sc is not None:
            for part in (getattr(sc, "reference", None), getattr(sc, "open_loop", None)):
                if getattr(part, "file", None):  # the figure may read a file beside the scenario
                    units.add(UNKEYED + "file")

    @property
    def runs(self):
        return _Runs(self._data.runs, self._units)

    controllers = _noted("index", "controllers")
    seeds = _noted("index", "seeds")
    scenario = _noted("scenario", "scenario")
    scenario_toml = _noted("scenario", "scenario_toml")
    comparison = _noted("comparison", "comparison")
    baseline = _noted("comparison", "baseline")

    def first_run(self, controller):
        runs = self.runs.get(controller)
        return runs[0] if runs else None

    @property
    def Ts(self):
        if self.scenario is None:
            self.first_run(next(iter(self.runs)))
        return self._data.Ts

    @property
    def T(self):
        if self.scenario is None:
            for rs in self.runs.values():
                rs[:1]
        return self._data.T

    @property
    def readings(self):
        self.first_run(next(iter(self.runs)))
        return self._data.readings

    @property
    def scenario_name(self):
        self.first_run(next(iter(self.runs)))
        return self._data.scenario_name

    def __getattr__(self, name):  # anything else: read, but not keyed, so the figure is never reused
        self._units.add(UNKEYED + name)
        return getattr(self._data, name)


class Digests:
    """The digest of each unit of one loaded data folder (each computed once)."""

    def __init__(self, data, analysis: Any, paper: Any):
        self._data, self._analysis, self._paper = data, analysis, paper
        self._done: dict[str, str] = {}
        self._files: dict[Path, str] = {}

    def _file(self, p: Path) -> str:
        if p not in self._files:
            self._files[p] = hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "-"
        return self._files[p]

    def _run_dir(self, c: str, seed: int) -> Path:
        root = Path(self._data.source)
        return root if self._data.kind == "simulate" else root / "runs" / c / f"seed-{seed}"

    def _run(self, c: str, seed: int) -> str:
        folder = self._run_dir(c, seed)
        files = sorted(p for p in folder.iterdir() if p.is_file()) if folder.is_dir() else []
        return _sha(*(f"{p.name}:{self._file(p)}" for p in files))

    def __call__(self, unit: str) -> str:
        if unit not in self._done:
            self._done[unit] = self._compute(unit)
        return self._done[unit]

    def _compute(self, unit: str) -> str:
        data = self._data
        kind, _, rest = unit.partition(":")
        if kind == "run":
            c, _, seed = rest.rpartition("/")
            if int(seed) not in [r.seed for r in data.runs.get(c, [])]:  # (an index names only runs of these data)
                return "-"
            return self._run(c, int(seed))
        if unit == "index":
            return _sha(json.dumps({c: [r.seed for r in rs] for c, rs in data.runs.items()}))
        if unit == "scenario":
            return _sha(data.scenario_toml)
        if unit == "comparison":
            runs = [self(f"run:{c}/{r.seed}") for c, rs in data.runs.items() for r in rs]
            return _sha(self._file(Path(data.source) / "comparison.json"), self("index"), *runs)
        if kind == "analysis":
            a = self._analysis
            if not rest:
                return _sha(repr(bool(a)))
            return _sha(json.dumps(None if a is None else getattr(a, rest, "<absent>"), sort_keys=True, default=_plain))
        if kind.startswith(UNKEYED):
            return UNKEYED
        if unit == "paper":
            return _sha(json.dumps(self._paper, sort_keys=True, default=_plain))
        raise ValueError(f"unknown unit {unit!r}")

    def key(self, fig_id: str, units) -> str:
        return _sha(code_version(), fig_id, *(f"{u}={self(u)}" for u in sorted(units)))


def _plain(obj: Any) -> Any:
    """A record (or a tuple of them) as its JSON object, for a digest; anything else by its repr."""
    return obj.model_dump(mode="json") if hasattr(obj, "model_dump") else repr(obj)


def _sha(*parts: str) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(p.encode("utf-8") + b"\0")
    return h.hexdigest()


def earlier_render(data_source: str) -> Path | None:
    """The report folder an earlier ``mpcsmc report`` rendered these data into (``REPORT`` for
    ``REPORT/data``, with its figures' index), or None."""
    from mpcsmc_cli.results import MARKER_FILE

    folder = Path(data_source)
    parent = folder.parent
    if folder.name != "data" or not (parent / INDEX_FILE).is_file():
        return None
    try:
        marker = json.loads((parent / MARKER_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return parent if isinstance(marker, dict) and marker.get("kind") == "report" else None


def read_index(report_dir: Path | None) -> dict[str, dict]:
    """``{figure id: entry}`` of an earlier render's index ({} when there is none or it is not this code's)."""
    if report_dir is None:
        return {}
    try:
        index = json.loads((Path(report_dir) / INDEX_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    if not isinstance(index, dict) or index.get("version") != INDEX_VERSION or index.get("code") != code_version():
        return {}
    figs = index.get("figures")
    return figs if isinstance(figs, dict) else {}


def reused_figure(report_dir: Path, entry: dict, fig_id: str, digests: Digests) -> dict[str, Any] | None:
    """The figure ``fig_id`` as the earlier render drew it, when its key is the one these data give."""

    try:
        units = entry["units"]
        if not isinstance(units, list) or any(str(u).startswith(UNKEYED) for u in units):
            return None
        if entry["key"] != digests.key(fig_id, units):
            return None
        if entry.get("absent"):
            return {"absent": True}
        fig = {"id": fig_id, "title": entry["title"], "caption": entry["caption"], "svg": None,
               "missing": entry["missing"]}
        if entry["missing"] is None:
            text = (Path(report_dir) / "figures" / f"{fig_id}.svg").read_text(encoding="utf-8")
            if hashlib.sha256(text.encode("utf-8")).hexdigest() != entry["svg_sha256"]:
                return None
            fig["svg"] = inline_svg(text)
            if standalone_svg(fig["svg"]) != text:
                return None
        return fig
    except (OSError, KeyError, TypeError, ValueError, AttributeError):
        return None


def index_entry(fig_id: str, fig: dict[str, Any] | None, units, digests: Digests) -> dict[str, Any]:
    """The index entry of a figure just drawn (or reused): its units, key and what it gave."""

    entry: dict[str, Any] = {"key": digests.key(fig_id, units), "units": sorted(units)}
    if fig is None:
        entry["absent"] = True
        return entry
    entry.update(title=fig["title"], caption=fig["caption"], missing=fig["missing"])
    if fig["svg"] is not None:
        entry["svg_sha256"] = hashlib.sha256(standalone_svg(fig["svg"]).encode("utf-8")).hexdigest()
    return entry


def write_index(report_dir: Path, entries: dict[str, dict]) -> None:
    """The figures' index of the report being written."""
    payload = {"version": INDEX_VERSION, "code": code_version(), "figures": entries}
    (Path(report_dir) / INDEX_FILE).write_text(json.dumps(payload, indent=1, sort_keys=True) + "\n",
                                               encoding="utf-8")
