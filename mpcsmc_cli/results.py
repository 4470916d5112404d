"""Results as data: :class:`SimResult`, saved to and loaded from a folder.

A saved run is a folder holding

``trajectory.csv``   one row per sample k: t, r, theta, omega, current, e, u,
                     u_mpc, u_smc, s, k, V, V_dot, d, d_hat (``nan`` where a column
                     does not apply). Row k holds t_k, the state the controller
                     saw at t_k and what it computed from it.
``metrics.json``     scenario, controller, seed, readings, status, metrics
                     (deterministic: byte-identical for the same scenario and seed).
``timing.json``      wall time of the loop and MPC solve times (varies run to run).
``scenario.toml``    the fully resolved scenario.
``provenance.json``  package versions, seed, command line, time.

Folders are written atomically: into a temporary sibling, then renamed. Each
holds a hidden marker ``.mpcsmc.json`` ({"kind": the command, "version"}); an
existing folder is replaced only when it carries the marker of the same kind
(or with ``--force``); see :func:`check_output_destination`.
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
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from mpcsmc_cli.errors import InputError

TRAJECTORY_COLUMNS = ("t", "r", "theta", "omega", "current", "e", "u", "u_mpc", "u_smc", "s", "k", "V", "V_dot", "d",
                      "d_hat")
#: Columns added after the first saved runs: a folder without them still loads (as NaN).
OPTIONAL_COLUMNS = ("d_hat",)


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
    #: failed MPC solves by solver status (``injected``: mpc.fail_every); empty without MPC
    solver_failures: dict[str, int] = field(default_factory=dict)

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
            "solver_failures": self.solver_failures,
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


#: The hidden file by which mpcsmc recognises a folder it wrote itself, and which command wrote it.
MARKER_FILE = ".mpcsmc.json"


def read_marker(folder: Path) -> dict[str, Any] | None:
    """The marker of an mpcsmc output folder (``{"kind": ..., "version": ...}``), or None."""
    try:
        data = json.loads((Path(folder) / MARKER_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and isinstance(data.get("kind"), str) else None


def check_output_destination(dest: Path, kind: str | None = None, force: bool = False) -> None:
    """Raise :class:`InputError` unless ``dest`` may be (re)written as an output folder of ``kind``.

    Allowed: a path that does not exist, an empty folder, or a folder that an
    earlier mpcsmc command of the same kind wrote (it holds :data:`MARKER_FILE`
    with that kind; ordinary file names such as ``metrics.json`` do not count).
    Any other non-empty folder (a user's, or an mpcsmc output of another kind)
    is refused unless ``force``. A file, the current folder or one of its
    parents are refused always.

    Parameters
    ----------
    dest : path
    kind : str, optional
        The command writing the folder (``simulate``, ``compare``, ``report``,
        ``robust``, ``tune``...); None stands for ``output``.
    force : bool
        Replace a non-empty folder that is not an output of this kind (``--force``).
    """
    dest = Path(dest)
    kind = kind or "output"
    if dest.name in ("", ".", "..") or Path.cwd().resolve().is_relative_to(dest.resolve()):
        # '.', '..', '/' or a folder holding the current one: it cannot be renamed into place
        raise InputError(str(dest), None, None, "is the current folder or one of its parents; choose a new folder")
    _check_writable_parent(dest)
    if not dest.exists() and not dest.is_symlink():
        return
    if dest.is_symlink() or not dest.is_dir():
        raise InputError(str(dest), None, None, "exists and is not a folder; refusing to replace it")
    try:
        empty = not any(dest.iterdir())
    except OSError as exc:
        raise InputError(str(dest), None, None, f"cannot read the existing output folder: {exc}") from None
    if empty or force:
        return
    marker = read_marker(dest)
    if marker is None:
        raise InputError(str(dest), None, None, "is a non-empty folder that mpcsmc did not write; refusing to "
                         "replace it (choose a new folder, or --force to replace it)")
    if marker["kind"] != kind:
        raise InputError(str(dest), None, None, f"holds the output of mpcsmc {marker['kind']}, not of {kind}; "
                         "refusing to replace it (choose a new folder, or --force to replace it)")


def _check_writable_parent(dest: Path) -> None:
    """Refuse, before any work, an output whose folder cannot be created (a read-only place)."""
    p = (Path.cwd() / dest).parent
    while not p.exists() and p != p.parent:
        p = p.parent
    if not p.is_dir():
        raise InputError(str(dest), None, None, f"cannot create the output folder: {p} is not a folder")
    if not os.access(p, os.W_OK | os.X_OK):
        raise InputError(str(dest), None, None, f"cannot create the output folder: {p} is not writable")
    try:  # access() says yes to root on a read-only mount in some cases: try it
        os.rmdir(tempfile.mkdtemp(prefix=".mpcsmc-probe-", dir=p))
    except OSError as exc:
        raise InputError(str(dest), None, None,
                         f"cannot create the output folder in {p}: {exc.strerror or exc}") from None


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _make_parents(parent: Path) -> list[Path]:
    """Create ``parent`` and its missing ancestors; return those created (outermost first)."""
    missing = []
    p = parent
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    created = []
    try:
        for p in reversed(missing):
            p.mkdir()
            created.append(p)
    except FileExistsError:
        pass
    except BaseException:
        _remove_empty(created)
        raise
    return created


def _remove_empty(folders: list[Path]) -> None:
    for p in reversed(folders):
        try:
            p.rmdir()  # only if still empty: another writer may have put something there
        except OSError:
            break


@contextlib.contextmanager
def _locked(folder: Path) -> Iterator[None]:
    """An exclusive advisory lock on a folder (flock on its descriptor: no lock file is left behind)."""
    try:
        import fcntl
    except ImportError:  # not POSIX
        yield
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


@contextlib.contextmanager
def atomic_folder(dest: Path, kind: str | None = None, force: bool = False) -> Iterator[Path]:
    """Yield a temporary folder next to ``dest``; on success rename it to ``dest``.

    The folder is marked as an mpcsmc output of ``kind`` (:data:`MARKER_FILE`),
    and gets the permissions the umask gives a new folder. An existing
    ``dest`` is replaced only if :func:`check_output_destination` allows it
    (checked before anything is written, and again when it is replaced).

    On any exception, and on SIGINT, SIGTERM or SIGHUP (:mod:`mpcsmc_cli.signals`),
    the temporary folder and any parent folders created for it are removed and
    ``dest`` is left as it was. The replacement itself runs with the folder's
    parent locked and signals held back, so concurrent writers of the same
    folder and a signal at any moment leave either the old or the new output,
    never a ``.DIR.tmp-*`` or ``.DIR.old-*`` sibling.
    """
    from mpcsmc_cli import __version__
    from mpcsmc_cli.signals import deferred, raise_if_interrupted

    dest = Path(dest)
    kind = kind or "output"
    check_output_destination(dest, kind, force)
    parent = dest.parent if str(dest.parent) else Path(".")
    created: list[Path] = []
    tmp: Path | None = None
    try:
        with deferred():
            created = _make_parents(parent)
            tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.tmp-", dir=parent))
    except BaseException as exc:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        _remove_empty(created)
        if isinstance(exc, OSError):
            raise InputError(str(dest), None, None, f"cannot create the output folder: {exc}") from None
        raise
    try:
        os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes it 0700
        (tmp / MARKER_FILE).write_text(json.dumps({"kind": kind, "version": __version__}) + "\n", encoding="utf-8")
        yield tmp
        with deferred(), _locked(parent):
            raise_if_interrupted()  # a signal whose KeyboardInterrupt was swallowed somewhere
            check_output_destination(dest, kind, force)  # a concurrent writer may have put another kind there
            if dest.exists():
                old = Path(tempfile.mkdtemp(prefix=f".{dest.name}.old-", dir=parent))
                try:
                    os.replace(dest, old / dest.name)
                    try:
                        os.replace(tmp, dest)
                    except BaseException:
                        os.replace(old / dest.name, dest)  # put the earlier output back
                        raise
                finally:
                    shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(tmp, dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        _remove_empty(created)
        raise


def write_trajectory_csv(traj: dict[str, np.ndarray], path: Path, chunk: int = 20000) -> None:
    """Write the trajectory to ``path`` as CSV, round-trip float formatting (``%.17g``), in chunks of rows.

    A run of 10^7 samples would otherwise build gigabytes of Python strings at once.
    """
    cols = [np.asarray(traj[c], dtype=float) for c in TRAJECTORY_COLUMNS]
    n = len(cols[0])
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(",".join(TRAJECTORY_COLUMNS) + "\n")
        for start in range(0, n, chunk):
            block = np.column_stack([c[start:start + chunk] for c in cols])
            fh.write("".join(",".join(format(v, ".17g") for v in row) + "\n" for row in block.tolist()))


def write_result_files(result: SimResult, folder: Path, argv: list[str] | None = None) -> None:
    """Write a run's files into an existing folder (not atomic by itself)."""
    folder = Path(folder)
    write_trajectory_csv(result.trajectory, folder / "trajectory.csv")
    (folder / "metrics.json").write_text(dumps_json(result.summary()), encoding="utf-8")
    (folder / "timing.json").write_text(dumps_json(result.timing), encoding="utf-8")
    (folder / "scenario.toml").write_text(result.scenario_toml, encoding="utf-8")
    (folder / "provenance.json").write_text(dumps_json(provenance(result.seed, argv)), encoding="utf-8")


def save_result(result: SimResult, dest: Path, argv: list[str] | None = None, force: bool = False) -> Path:
    """Save a run to ``dest`` atomically (an output folder of kind ``simulate``); returns ``dest``."""
    with atomic_folder(Path(dest), "simulate", force) as tmp:
        write_result_files(result, tmp, argv)
    return Path(dest)


RUN_STATUSES = ("ok", "diverged", "overflow")


def _number(v: Any) -> bool:
    return v is None or (isinstance(v, (int, float)) and not isinstance(v, bool))


def check_summary(summary: Any, path: Path) -> dict[str, Any]:
    """A run's ``metrics.json``, checked for the types :func:`load_result` reads (InputError naming the key)."""
    def bad(key: str, reason: str) -> InputError:
        return InputError(str(path), key, None, reason)

    if not isinstance(summary, dict):
        raise bad("metrics.json", f"must be a JSON object, not {type(summary).__name__}")
    for key in ("scenario", "controller"):
        if not isinstance(summary.get(key), str):
            raise bad(key, "missing or not a string")
    seed = summary.get("seed")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise bad("seed", f"must be an integer >= 0, not {seed!r}")
    status = summary.get("status", "ok")
    if status not in RUN_STATUSES:
        raise bad("status", f"must be one of {', '.join(RUN_STATUSES)}, not {status!r}")
    metrics = summary.get("metrics")
    if not isinstance(metrics, dict):
        raise bad("metrics", "missing or not an object of metric values")
    for name, v in metrics.items():
        if isinstance(v, dict):  # a block of figures (the step experiment's ``step``)
            for inner, w in v.items():
                if not _number(w):
                    raise bad(f"metrics.{name}.{inner}", f"must be a number or null, not {w!r}")
            continue
        if not _number(v):
            raise bad(f"metrics.{name}", f"must be a number or null, not {v!r}")
        if status == "ok" and name != "mpc_fallbacks" and v is not None and not math.isfinite(v):
            raise bad(f"metrics.{name}", "must be finite")
    for key, kind in (("readings", dict), ("overrides", list), ("message", str), ("solver_failures", dict)):
        if summary.get(key) is not None and not isinstance(summary[key], kind):
            raise bad(key, f"must be a JSON {kind.__name__}")
    return summary


def _read_trajectory(path: Path, header: list[str]) -> dict[str, np.ndarray]:
    """The columns of ``trajectory.csv``; every cell must be a number (``nan``, ``inf`` included) or empty."""
    try:
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2, dtype=float, encoding="utf-8")
        if not data.size:
            data = data.reshape(0, len(header))
        elif data.shape[1] != len(header):
            raise ValueError("row length")
    except ValueError:
        rows = []
        with path.open(encoding="utf-8") as fh:
            fh.readline()
            for lineno, line in enumerate(fh, start=2):
                cells = line.rstrip("\r\n").split(",")
                if cells == [""]:
                    continue
                if len(cells) != len(header):
                    raise InputError(str(path), None, None,
                                     f"line {lineno}: {len(cells)} cells, the header has {len(header)}") from None
                row = []
                for col, cell in zip(header, cells):
                    cell = cell.strip()
                    try:
                        row.append(float(cell) if cell else math.nan)
                    except ValueError:
                        shown = cell if len(cell) <= 40 else cell[:40] + "..."
                        raise InputError(str(path), None, None,
                                         f"line {lineno}, column {col}: {shown!r} is not a number") from None
                rows.append(row)
        data = np.array(rows, dtype=float).reshape(len(rows), len(header))
    return {c: (np.ascontiguousarray(data[:, header.index(c)]) if c in header else np.full(len(data), np.nan))
            for c in TRAJECTORY_COLUMNS}  # an optional column missing from an older run: NaN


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
    missing = [c for c in TRAJECTORY_COLUMNS if c not in header and c not in OPTIONAL_COLUMNS]
    if missing:
        raise InputError(str(path), None, None, "not a saved trajectory: columns " + ", ".join(missing) + " missing")
    try:
        raw = json.loads((folder / "metrics.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(str(folder / "metrics.json"), None, None, f"cannot read: {exc.__class__.__name__}: {exc}") from None
    try:
        summary = check_summary(raw, folder / "metrics.json")
        timing = json.loads((folder / "timing.json").read_text(encoding="utf-8")) if (folder / "timing.json").is_file() else {}
        if not isinstance(timing, dict):
            raise InputError(str(folder / "timing.json"), None, None, "must be a JSON object")
        traj = _read_trajectory(path, [h.strip() for h in header])
        toml_text = (folder / "scenario.toml").read_text(encoding="utf-8") if (folder / "scenario.toml").is_file() else ""
        return SimResult(
            scenario_name=summary["scenario"],
            controller=summary["controller"],
            seed=int(summary["seed"]),
            readings=summary.get("readings") or {},
            trajectory=traj,
            metrics=_nan_floats(summary["metrics"]),
            timing=timing,
            status=summary.get("status", "ok"),
            message=summary.get("message", ""),
            scenario_toml=toml_text,
            overrides=summary.get("overrides") or [],
            solver_failures=summary.get("solver_failures") or {},
        )
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(src, None, None, f"cannot read saved run: {exc.__class__.__name__}: {exc}") from None


def file_marker(kind: str) -> str:
    """The first line of an output file written by ``mpcsmc KIND`` (a TOML comment)."""
    return f"# written by mpcsmc {kind}"


def check_output_file(dest: Path, kind: str | None = None, force: bool = False) -> None:
    """Raise :class:`InputError` unless ``dest`` may be written as an output file (not a folder).

    An existing file is replaced only when its first line is :func:`file_marker`
    of ``kind`` (an earlier output of the same command) or with ``force``: a
    user's file (say a hand-written scenario) is never overwritten silently.
    """
    dest = Path(dest)
    if dest.is_dir():
        raise InputError(str(dest), None, None, "is a folder; expected a file name")
    if dest.name in ("", ".", ".."):
        raise InputError(str(dest), None, None, "is not a file name")
    if force or not (dest.exists() or dest.is_symlink()):
        return
    first = b""
    if dest.is_file() and not dest.is_symlink():
        try:
            with dest.open("rb") as fh:
                first = fh.readline(200)
        except OSError:
            pass
    if kind is None or not first.decode("utf-8", "replace").startswith(file_marker(kind)):
        what = f"mpcsmc {kind}" if kind else "mpcsmc"
        raise InputError(str(dest), None, None,
                         f"exists and was not written by {what}; refusing to replace it (--force replaces it)")


def write_file_atomic(dest: Path, text: str, kind: str | None = None, force: bool = False) -> Path:
    """Write ``text`` to ``dest`` atomically: into a temporary sibling, then renamed into place.

    With ``kind`` the file starts with :func:`file_marker` (so a later run of the
    same command may replace it; see :func:`check_output_file`). On any
    exception (including KeyboardInterrupt) the temporary file is removed and
    ``dest`` is left as it was.
    """
    dest = Path(dest)
    check_output_file(dest, kind, force)
    if kind is not None:
        text = file_marker(kind) + "\n" + text
    parent = dest.parent if str(dest.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=f".{dest.name}.tmp-", dir=parent)
    except OSError as exc:
        raise InputError(str(dest), None, None, f"cannot create the output file: {exc}") from None
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it 0600; a new file gets what the umask gives
        os.replace(tmp, dest)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return dest


# ---------------------------------------------------------------------------
# A comparison folder (``compare --out``)
# ---------------------------------------------------------------------------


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
