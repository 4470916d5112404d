"""Results as data: :class:`SimResult`, saved to and loaded from a folder.

A saved run is a folder holding

``trajectory.csv``   one row per sample k: t, r, theta, omega, current, e, u,
                     u_mpc, u_smc, s, k, V, V_dot, d (``nan`` where a column
                     does not apply). Row k holds t_k, the state the controller
                     saw at t_k and what it computed from it.
``metrics.json``     scenario, controller, seed, readings, status, metrics
                     (deterministic: byte-identical for the same scenario and seed).
``timing.json``      wall time of the loop and MPC solve times (varies run to run).
``scenario.toml``    the fully resolved scenario.
``provenance.json``  package versions, seed, command line, time.

Folders are written atomically: into a temporary sibling, then renamed.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import shutil
import sys
import tempfile
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from mpcsmc_cli.errors import InputError

TRAJECTORY_COLUMNS = ("t", "r", "theta", "omega", "current", "e", "u", "u_mpc", "u_smc", "s", "k", "V", "V_dot", "d")


@dataclass
class SimResult:
    """One closed-loop run.

    ``trajectory`` maps each of :data:`TRAJECTORY_COLUMNS` (plus ``fallback``
    and ``solve_s``) to an array of length n (n = N unless the run diverged).
    """

    scenario_name: str
    controller: str
    seed: int
    readings: dict[str, str]
    trajectory: dict[str, np.ndarray]
    metrics: dict[str, float]
    timing: dict[str, Any]
    status: str = "ok"
    message: str = ""
    scenario_toml: str = ""
    overrides: list[str] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """The deterministic part (what ``metrics.json`` holds)."""
        return {
            "scenario": self.scenario_name,
            "controller": self.controller,
            "seed": self.seed,
            "readings": self.readings,
            "overrides": self.overrides,
            "status": self.status,
            "message": self.message,
            "metrics": self.metrics,
        }


def json_safe(obj: Any) -> Any:
    """Plain JSON values: arrays to lists, numpy scalars to Python ones, NaN/inf to None (recursively)."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def dumps_json(obj: Any) -> str:
    """JSON with NaN/inf as null, keys in insertion order, stable formatting."""
    return json.dumps(json_safe(obj), indent=2, allow_nan=False) + "\n"


def trajectory_csv(traj: dict[str, np.ndarray]) -> str:
    """The trajectory as CSV text with round-trip float formatting (``%.17g``)."""
    cols = [np.asarray(traj[c], dtype=float) for c in TRAJECTORY_COLUMNS]
    n = len(cols[0])
    lines = [",".join(TRAJECTORY_COLUMNS)]
    stacked = np.column_stack(cols) if n else np.zeros((0, len(cols)))
    for row in stacked:
        lines.append(",".join(format(v, ".17g") for v in row))
    return "\n".join(lines) + "\n"


def provenance(seed: int, argv: list[str] | None = None) -> dict[str, Any]:
    """Versions of Python and the numerical packages, the seed, the command line, the time."""
    from importlib import metadata

    versions = {}
    for pkg in ("mpcsmc", "numpy", "scipy", "control", "cvxpy", "clarabel", "matplotlib", "jinja2", "weasyprint"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = None
    return {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "packages": versions,
        "seed": seed,
        "command": argv if argv is not None else sys.argv,
        "created": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }


#: Files by which an existing folder is recognised as an earlier mpcsmc output
#: (a run, a comparison or a report) that ``atomic_folder`` may replace.
OUTPUT_MARKERS = ("metrics.json", "provenance.json", "comparison.json", "report.html", "index.html")


def check_output_destination(dest: Path) -> None:
    """Raise :class:`InputError` unless ``dest`` may be (re)written as an output folder.

    Allowed: a path that does not exist, an empty folder, or a folder holding
    one of :data:`OUTPUT_MARKERS` (an earlier output). Refused: an existing
    file, or a non-empty folder mpcsmc did not write (``--out ~`` must not
    delete a home folder).
    """
    dest = Path(dest)
    if dest.name in ("", ".", "..") or Path.cwd().resolve().is_relative_to(dest.resolve()):
        # '.', '..', '/' or a folder holding the current one: it cannot be renamed into place
        raise InputError(str(dest), None, None, "is the current folder or one of its parents; choose a new folder")
    if not dest.exists() and not dest.is_symlink():
        return
    if not dest.is_dir():
        raise InputError(str(dest), None, None, "exists and is not a folder; refusing to replace it")
    try:
        empty = not any(dest.iterdir())
    except OSError as exc:
        raise InputError(str(dest), None, None, f"cannot read the existing output folder: {exc}") from None
    if not empty and not any((dest / m).is_file() for m in OUTPUT_MARKERS):
        raise InputError(str(dest), None, None,
                         "is a non-empty folder that is not an mpcsmc output; refusing to replace it")


@contextlib.contextmanager
def atomic_folder(dest: Path) -> Iterator[Path]:
    """Yield a temporary folder next to ``dest``; on success rename it to ``dest``.

    On any exception (including KeyboardInterrupt) the temporary folder is
    removed and ``dest`` is left as it was. An existing ``dest`` is replaced
    only if :func:`check_output_destination` allows it (else InputError, before
    anything is written); a parent that cannot be created is an InputError too.
    """
    dest = Path(dest)
    check_output_destination(dest)
    parent = dest.parent if str(dest.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.tmp-", dir=parent))
    except OSError as exc:
        raise InputError(str(dest), None, None, f"cannot create the output folder: {exc}") from None
    try:
        yield tmp
        if dest.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{dest.name}.old-", dir=parent))
            try:
                os.replace(dest, old / dest.name)
            except BaseException:
                shutil.rmtree(old, ignore_errors=True)  # dest untouched; leave no .old- sibling
                raise
            try:
                os.replace(tmp, dest)
            except BaseException:
                os.replace(old / dest.name, dest)  # put the earlier output back
                shutil.rmtree(old, ignore_errors=True)
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def write_result_files(result: SimResult, folder: Path, argv: list[str] | None = None) -> None:
    """Write a run's files into an existing folder (not atomic by itself)."""
    folder = Path(folder)
    (folder / "trajectory.csv").write_text(trajectory_csv(result.trajectory), encoding="utf-8")
    (folder / "metrics.json").write_text(dumps_json(result.summary()), encoding="utf-8")
    (folder / "timing.json").write_text(dumps_json(result.timing), encoding="utf-8")
    (folder / "scenario.toml").write_text(result.scenario_toml, encoding="utf-8")
    (folder / "provenance.json").write_text(dumps_json(provenance(result.seed, argv)), encoding="utf-8")


def save_result(result: SimResult, dest: Path, argv: list[str] | None = None) -> Path:
    """Save a run to ``dest`` atomically; returns ``dest``."""
    with atomic_folder(Path(dest)) as tmp:
        write_result_files(result, tmp, argv)
    return Path(dest)


def _nan_floats(d: dict[str, Any]) -> dict[str, Any]:
    # nested blocks (the step experiment's ``step``) keep their shape
    return {k: (_nan_floats(v) if isinstance(v, dict) else math.nan if v is None else float(v)) for k, v in d.items()}


def load_result(folder: Path) -> SimResult:
    """Read a folder written by :func:`save_result` (no re-simulation).

    Raises
    ------
    InputError
        A file missing, a trajectory without the columns of
        :data:`TRAJECTORY_COLUMNS` (naming ``trajectory.csv`` and the columns), or
        any file that does not parse.
    """
    folder = Path(folder)
    src = str(folder)
    for name in ("trajectory.csv", "metrics.json"):
        if not (folder / name).is_file():
            raise InputError(src, None, None, f"not a saved run: {name} missing")
    path = folder / "trajectory.csv"
    try:
        with path.open(encoding="utf-8") as fh:
            header = fh.readline().strip().split(",")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(str(path), None, None, f"cannot read: {exc}") from None
    missing = [c for c in TRAJECTORY_COLUMNS if c not in header]
    if missing:
        raise InputError(str(path), None, None, "not a saved trajectory: columns " + ", ".join(missing) + " missing")
    try:
        summary = json.loads((folder / "metrics.json").read_text(encoding="utf-8"))
        timing = json.loads((folder / "timing.json").read_text(encoding="utf-8")) if (folder / "timing.json").is_file() else {}
        data = np.genfromtxt(folder / "trajectory.csv", delimiter=",", names=True, dtype=float)
        data = np.atleast_1d(data)
        traj = {c: np.asarray(data[c], dtype=float) for c in TRAJECTORY_COLUMNS}
        toml_text = (folder / "scenario.toml").read_text(encoding="utf-8") if (folder / "scenario.toml").is_file() else ""
        return SimResult(
            scenario_name=summary["scenario"],
            controller=summary["controller"],
            seed=int(summary["seed"]),
            readings=summary.get("readings", {}),
            trajectory=traj,
            metrics=_nan_floats(summary["metrics"]),
            timing=timing,
            status=summary.get("status", "ok"),
            message=summary.get("message", ""),
            scenario_toml=toml_text,
            overrides=summary.get("overrides", []),
        )
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(src, None, None, f"cannot read saved run: {exc.__class__.__name__}: {exc}") from None
