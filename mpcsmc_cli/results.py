"""Results as data, and their files: the one place of every result's JSON.

:class:`SimResult` (one run) and :class:`Comparison` (``compare``: controllers over
seeds; ``analyze``'s :class:`~mpcsmc_cli.analysis.records.Analysis` is in its own module), each frozen, with ``to_json()`` /
``from_json()`` (the shape of ``comparison.json`` / ``analysis.json`` and of the
``--json`` outputs, which other tools read); :func:`save_comparison` for a comparison folder
(:func:`mpcsmc_cli.studies.compare.load_comparison` reads one back), :func:`read_comparison_file` for the
saved JSON with its structure checked (:func:`mpcsmc_cli.analysis.records.read_analysis_file` the analysis's).

A saved run is a folder holding

``trajectory.csv``   one row per sample k: t, r, theta, omega, current, e, u,
                     u_mpc, u_smc, s, k, V, V_dot, d, d_hat (``nan`` where a column
                     does not apply). Row k holds t_k, the state at t_k and what
                     the controller computed at t_k; with ``[implementation]``
                     effects the last columns theta_meas, omega_meas,
                     current_meas (what it saw) and u_applied (what the motor got).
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
import threading
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, ClassVar, Iterator, Mapping, Sequence

import numpy as np
from pydantic import ConfigDict, Field, ValidationError, model_validator

from mpcsmc_cli.errors import InputError
from mpcsmc_cli.record import OmitNone

TRAJECTORY_COLUMNS = ("t", "r", "theta", "omega", "current", "e", "u", "u_mpc", "u_smc", "s", "k", "V", "V_dot", "d",
                      "d_hat")
#: Columns added after the first saved runs: a folder without them still loads (as NaN).
OPTIONAL_COLUMNS = ("d_hat",)
#: The last columns of a loop with ``[implementation]`` effects (:mod:`mpcsmc_cli.implementation`), only then.
MEASURED_COLUMNS = ("theta_meas", "omega_meas", "current_meas", "u_applied")


@dataclass(frozen=True)
class SimResult:
    """One closed-loop run (frozen: a changed copy is ``dataclasses.replace(result, ...)``).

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
        if obj and all(type(v) is float for v in obj) and math.isfinite(sum(obj, 0.0)):
            return list(obj)  # finite floats already (a finite sum has no NaN or inf term): the long traces
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind in "biu" or (obj.dtype.kind == "f" and np.isfinite(obj).all()):
            return obj.tolist()  # plain Python numbers, nothing to replace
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
    parent = dest.parent if str(dest.parent) else Path(".")
    if not parent.is_dir():
        return  # created by the run: nothing there to replace
    # under the parent's lock: a concurrent writer replaces dest under it (atomic_folder), so dest is
    # never seen half-replaced (gone between exists() and iterdir(), or present without its marker)
    with _locked(parent):
        _check_existing(dest, kind, force)


def _check_existing(dest: Path, kind: str, force: bool) -> None:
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


_held = threading.local()  # the folders this thread holds the lock of (flock is per open file: not reentrant)


@contextlib.contextmanager
def _locked(folder: Path) -> Iterator[None]:
    """An exclusive advisory lock on a folder (flock on its descriptor: no lock file is left behind).

    Reentrant within a thread: :func:`check_output_destination` takes it, and so does
    :func:`atomic_folder` around the same check at the replacement.
    """
    try:
        import fcntl
    except ImportError:  # not POSIX
        yield
        return
    held = _held.__dict__.setdefault("folders", {})
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # an unreadable folder cannot be locked; the checks still run, as before
        yield
        return
    key = os.fstat(fd).st_dev, os.fstat(fd).st_ino
    if held.get(key):
        os.close(fd)
        held[key] += 1
        try:
            yield
        finally:
            held[key] -= 1
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        held[key] = 1
        try:
            yield
        finally:
            held.pop(key, None)
    finally:
        os.close(fd)  # releases the lock


@contextlib.contextmanager
def atomic_folder(dest: Path, kind: str | None = None, force: bool = False) -> Iterator[Path]:
    """Yield a temporary folder next to ``dest``; on success rename it to ``dest``.

    The folder is marked as an mpcsmc output of ``kind`` (:data:`MARKER_FILE`),
    and gets the permissions the umask gives a new folder. An existing
    ``dest`` is replaced only if :func:`check_output_destination` allows it
    (checked before anything is written, and again when it is replaced).

    On any exception, and on SIGINT, SIGTERM or SIGHUP (:mod:`mpcsmc_cli.exec.signals`),
    the temporary folder and any parent folders created for it are removed and
    ``dest`` is left as it was. The replacement itself runs with the folder's
    parent locked and signals held back, so concurrent writers of the same
    folder and a signal at any moment leave either the old or the new output,
    never a ``.DIR.tmp-*`` or ``.DIR.old-*`` sibling.
    """
    from mpcsmc_cli import __version__
    from mpcsmc_cli.exec.signals import interrupts

    dest = Path(dest)
    kind = kind or "output"
    check_output_destination(dest, kind, force)
    parent = dest.parent if str(dest.parent) else Path(".")
    created: list[Path] = []
    tmp: Path | None = None
    try:
        with interrupts.deferred():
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
        with interrupts.temporary(tmp, tuple(reversed(created))):  # removed even if the command must be ended (signals)
            os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes it 0700
            (tmp / MARKER_FILE).write_text(json.dumps({"kind": kind, "version": __version__}) + "\n", encoding="utf-8")
            yield tmp
            with interrupts.deferred(), _locked(parent):
                interrupts.raise_if_interrupted()  # a signal whose KeyboardInterrupt was swallowed somewhere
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

    :func:`numpy.savetxt` writes the rows (``'%.17g' % x`` is the same text as
    ``format(x, '.17g')``, so the bytes are v0.1's); the chunks keep a run of
    10^7 samples from stacking all its columns into one array at once.
    """
    names = TRAJECTORY_COLUMNS + tuple(c for c in MEASURED_COLUMNS if c in traj)  # measured: a non-ideal loop
    cols = [np.asarray(traj[c], dtype=float) for c in names]
    n = len(cols[0])
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(",".join(names) + "\n")
        for start in range(0, n, chunk):
            np.savetxt(fh, np.column_stack([c[start:start + chunk] for c in cols]), fmt="%.17g", delimiter=",")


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
        import warnings

        with warnings.catch_warnings():  # a header-only file: loadtxt's "Empty input file" UserWarning; handled below
            warnings.simplefilter("ignore", UserWarning)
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
    out = {c: (np.ascontiguousarray(data[:, header.index(c)]) if c in header else np.full(len(data), np.nan))
           for c in TRAJECTORY_COLUMNS}  # an optional column missing from an older run: NaN
    for c in MEASURED_COLUMNS:  # the measured signals of a loop with [implementation] effects, when saved
        if c in header:
            out[c] = np.ascontiguousarray(data[:, header.index(c)])
    return out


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
    _check_writable_parent(dest)  # a path under a regular file, a read-only place: refused before the work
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
    from mpcsmc_cli.exec.signals import interrupts

    try:
        with interrupts.temporary(tmp):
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
    comparison: "Comparison",
    results: Mapping[str, Sequence[SimResult]] | None,
    dest: Path,
    analysis: "Analysis | None" = None,
    argv: list[str] | None = None,
    force: bool = False,
    analysis_note: str = "",
) -> Path:
    """Write a comparison folder atomically (an output of kind ``compare``)::

        DIR/comparison.json               the comparison (:meth:`Comparison.to_json`)
        DIR/scenario.toml                 the fully resolved scenario
        DIR/analysis.json                 the analysis (:meth:`Analysis.to_json`), when one was computed
        DIR/analysis-error.txt            why the analysis is missing, when it failed
        DIR/provenance.json               package versions, command line, time
        DIR/runs/<controller>/seed-<s>/   every run, a ``simulate --out`` run folder

    Parameters
    ----------
    comparison : Comparison
        From :func:`mpcsmc_cli.comparison.run_comparison`.
    results : mapping controller -> list of SimResult, or None
        The runs, in ``comparison.seeds`` order; None takes ``comparison.runs``.
    dest : path
        The folder; replaced as a whole, never left half-written (also on Ctrl-C).
    analysis : Analysis, optional
        Saved as ``analysis.json``.
    force : bool
        Replace a non-empty folder that is not an earlier ``compare`` output (``--force``).
    analysis_note : str, optional
        Why the analysis is missing (saved as ``analysis-error.txt`` when
        ``analysis`` is None), so a report of the folder says why.
    """
    if results is None:
        results = comparison.runs
        if results is None:
            raise ValueError("save_comparison needs the runs: pass results or a comparison from run_comparison")
    seeds = list(comparison.seeds)
    controllers = [row.controller for row in comparison.rows]
    for c in controllers:
        runs = results.get(c)
        if runs is None or [r.seed for r in runs] != seeds:
            raise ValueError(f"results for {c!r} do not match the comparison's seeds {seeds}")
    first = results[controllers[0]][0]
    dest = Path(dest)
    if dest.exists() and not dest.is_dir():
        raise InputError("--out", None, str(dest), "exists and is not a folder")
    with atomic_folder(dest, "compare", force) as tmp:
        (tmp / "comparison.json").write_text(dumps_json(comparison.to_json()), encoding="utf-8")
        (tmp / "scenario.toml").write_text(first.scenario_toml, encoding="utf-8")
        if analysis is not None:
            (tmp / "analysis.json").write_text(dumps_json(analysis.to_json()), encoding="utf-8")
        elif analysis_note:
            (tmp / "analysis-error.txt").write_text(analysis_note + "\n", encoding="utf-8")
        prov = provenance(seeds[0], argv)
        prov["seeds"] = seeds
        (tmp / "provenance.json").write_text(dumps_json(prov), encoding="utf-8")
        write_run_folders([(c, r) for c in controllers for r in results[c]], tmp / "runs", argv)
    return dest


def write_run_folders(runs: Sequence[tuple[str, SimResult]], runs_dir: Path, argv: list[str] | None = None) -> None:
    """``runs_dir/<controller>/seed-<s>/`` of every ``(controller, run)``, half of them written by a forked
    copy of this process beside this one (:func:`mpcsmc_cli.exec.beside.beside`): a run's files are
    mostly its trajectory formatted as ``%.17g`` text, single-threaded numpy (a report's 50 runs: about
    1 s of CPU). The files are the same whichever process writes them."""
    from mpcsmc_cli.exec.beside import beside

    folders = []
    for c, r in runs:
        folder = Path(runs_dir) / c / run_folder_name(r.seed)
        folder.mkdir(parents=True)
        folders.append((r, folder))

    def write(share: Sequence[tuple[SimResult, Path]]) -> None:
        for r, folder in share:
            write_result_files(r, folder, argv)

    if len(folders) < 4:  # not worth a process
        write(folders)
        return
    with beside(write, folders[1::2]) as theirs:
        write(folders[0::2])
        theirs()


# ---------------------------------------------------------------------------
# Typed results <-> JSON: the comparison (``comparison.json``, ``compare --json``)
# ---------------------------------------------------------------------------
#
# Every class below is a frozen :class:`mpcsmc_cli.record.Record`: built by the
# code that computes it (:func:`mpcsmc_cli.comparison.summarize`,
# :func:`mpcsmc_cli.paper.paper_table`), read by attribute, ``to_json()`` the JSON
# object (keys in the order the files have always had; a few keys appear only
# where they apply, as before the typing) and ``from_json(obj)`` its inverse:
# ``from_json(x.to_json()) == x``. Sequences are tuples in memory and lists in
# JSON. Where the keys of a table are data (metric or controller names) the
# field is a ``dict`` keyed by them.


class _Read(OmitNone):
    """A record read leniently from a saved file: a key written as null takes the field's default
    (``"diverged_seeds": null`` reads as ``()``), as the hand-written readers before the typing did."""

    @model_validator(mode="before")
    @classmethod
    def _nulls_take_defaults(cls, obj: Any) -> Any:
        if isinstance(obj, Mapping):
            fields = cls.model_fields
            return {k: v for k, v in obj.items()
                    if v is not None or k not in fields or fields[k].is_required() or fields[k].default is None}
        return obj


Interval = tuple[float | None, float | None]
"""A 95 % interval ``[lo, hi]`` (an end that is not finite: None)."""


class MetricStats(_Read):
    """One metric of one controller over the seeds: mean, 95 % Student-t interval, per-seed values.

    ``mean`` and ``ci95`` are None where undefined (a diverged seed; ``ci95`` with one seed)
    (:func:`mpcsmc_cli.stats.mean_ci95`).
    """

    mean: float | None = Field(None, description="mean over the seeds; None where a seed has no value")
    ci95: Interval | float | None = Field(
        None, description="Student-t 95 % interval of the mean [lo, hi] (a half-width in older files); None with one seed")
    values: tuple[float | None, ...] = Field((), description="the value of each seed, in the seeds' order")


class ComparisonRow(_Read):
    """One controller of a comparison: how many seeds completed, and every metric's statistics."""

    controller: str = Field(description="the controller (or a tuned variant's label)")
    n_ok: int = Field(0, ge=0, description="seeds whose run completed")
    diverged_seeds: tuple[int, ...] = Field((), description="seeds whose run left the divergence bound")
    status: str = Field("ok", description='"ok" when every seed completed, else the first failed run\'s status')
    metrics: dict[str, MetricStats] = Field(default_factory=dict, description="metric name -> statistics")


class Flag(_Read):
    """A warning of a comparison: ``kind`` ``"diverged"`` (a run, by seed) or ``"worse_than_open_loop"``
    (a controller's mean on a tracking metric above the unpowered motor's; ``significant``: the paired
    95 % interval of the difference excludes 0). A diverged flag's JSON has no metric keys, the other
    no seed."""

    kind: str = Field("", description='"diverged" or "worse_than_open_loop" ("" for a hand-written flag)')
    controller: str = Field("", description="the controller flagged")
    seed: int | None = Field(None, description="the diverged run's seed")
    metric: str | None = Field(None, description="the tracking metric worse than open-loop")
    mean: float | None = Field(None, description="the controller's mean of that metric")
    open_loop_mean: float | None = Field(None, description="the open-loop mean of that metric")
    significant: bool | None = Field(None, description="the paired 95 % interval of the difference excludes 0")
    detail: str = Field("", description="the flag as a sentence")

    @model_validator(mode="before")
    @classmethod
    def _text_flag(cls, obj: Any) -> Any:
        return obj if isinstance(obj, Mapping) else {"detail": str(obj)}  # a hand-written flag: its text

    def omitted(self) -> tuple[str, ...]:
        return ("metric", "mean", "open_loop_mean", "significant") if self.kind == "diverged" else ("seed",)


class PaperEntry(_Read):
    """One figure of the paper's table beside ours (:func:`mpcsmc_cli.paper.paper_table`).

    ``kind`` ``"value"`` (a metric of hybrid or PID; ``deviation_percent``, ``paper_approximate``)
    or ``"reduction"`` (the hybrid's reduction against PID, percent; ``implied_by_paper``,
    ``paper_consistent``, ``deviation_pp``); the JSON of each kind has only its own keys.
    ``reproduced`` is None where not judged.
    """

    quantity: str = Field("", description='the figure, e.g. "hybrid ISE"')
    kind: str = Field("", description='"value" or "reduction"')
    controller: str = Field("", description="the controller the figure is of")
    metric: str = Field("", description="the metric (ISE, IAE, ITAE)")
    paper: float | None = Field(None, description="the paper's figure")
    paper_approximate: bool | None = Field(None, description='value: the paper gives it as "approximately"')
    implied_by_paper: float | None = Field(None, description="reduction: 100 (1 - hybrid/PID) of the paper's values")
    paper_consistent: bool | None = Field(None, description="reduction: the paper's reduction agrees with its values")
    ours: float | None = Field(None, description="the reproduced figure (mean over seeds)")
    ci95: Interval | None = Field(None, description="its 95 % interval (paired for a reduction)")
    deviation_percent: float | None = Field(None, description="value: 100 (ours - paper) / paper")
    deviation_pp: float | None = Field(None, description="reduction: ours - paper, percentage points")
    reproduced: bool | None = Field(None, description="within the tolerance; None where not judged")
    reason: str = Field("", description="why it is not reproduced, where that can be named")

    def omitted(self) -> tuple[str, ...]:
        return (("implied_by_paper", "paper_consistent", "deviation_pp") if self.kind == "value"
                else ("paper_approximate", "deviation_percent"))


class OpenLoopFigure(_Read):
    """The unpowered motor's mean of one metric against the paper's hybrid."""

    mean: float | None = Field(None, description="open-loop mean over the seeds")
    vs_paper_hybrid_percent: float | None = Field(None, description="100 (mean - paper hybrid) / paper hybrid")


class Authority(_Read):
    """What the actuator can do against what the reference asks (paper-notes item 8;
    :func:`mpcsmc_cli.analysis.feasibility.authority_summary`)."""

    stall_torque: float | None = Field(None, description="K u_max / R [N m]")
    friction_plus_disturbance: float | None = Field(None, description="friction plus disturbance amplitude [N m]")
    max_speed: float | None = Field(None, description="the most speed the motor reaches at u_max [rad/s]")
    reference_peak_speed: float | None = Field(None, description="the reference's peak speed [rad/s]")
    sufficient: bool | None = Field(None, description="the flatness verdict: the actuator can follow r(t)")


class PaperTable(_Read):
    """The paper's reported figures beside the reproduced ones (:func:`mpcsmc_cli.paper.paper_table`)."""

    source: str = Field("", description="where the paper gives its figures")
    tolerance: str = Field("", description="the tolerances, as a sentence")
    value_tolerance_rel: float | None = Field(None, description="a value is reproduced within this share")
    reduction_tolerance_pp: float | None = Field(None, description="a reduction within these percentage points")
    entries: tuple[PaperEntry, ...] = Field((), description="every figure")
    reproduced_count: int = Field(0, description="entries reproduced")
    checked_count: int = Field(0, description="entries judged")
    comparable: bool = Field(True, description="the scenario is the paper's setup")
    differences: tuple[str, ...] = Field((), description="section.key = value where it is not")
    paper_consistent: bool | None = Field(None, description="the paper's reductions agree with its values")
    consistency: tuple[str, ...] = Field((), description="that check per metric, as sentences")
    open_loop: dict[str, OpenLoopFigure] | None = Field(None, description="metric -> the unpowered motor's figure")
    authority: Authority | None = Field(None, description="the actuator authority of the scenario")
    notes: tuple[str, ...] = Field((), description="notes shown under the table")

    def entry(self, kind: str, controller: str, metric: str) -> PaperEntry | None:
        """The entry of one figure (None when the table has none)."""
        return next((e for e in self.entries if (e.kind, e.controller, e.metric) == (kind, controller, metric)), None)


class BoundSummary(_Read):
    """The scalars of the preview-optimal bound (:func:`mpcsmc_cli.analysis.bound.preview_optimal_bound`):
    ISE, IAE, ITAE, then the solver's own figures (iterations, status, ...) as it gives them; its
    trajectory stays in ``analysis.json``."""

    model_config = ConfigDict(extra="allow")

    ISE: float | None = Field(None, description="the bound's ISE (None when the bound failed)")
    IAE: float | None = Field(None, description="the bound's IAE")
    ITAE: float | None = Field(None, description="the bound's ITAE")

    def scalars(self) -> dict[str, Any]:
        """Every scalar, by name, in the bound's order."""
        return self.to_json()


class SpecVerdict(_Read):
    """One ``[specs]`` limit of one controller over every seed (:func:`mpcsmc_cli.comparison.specs_summary`)."""

    passed: bool | None = Field(None, description="below the limit on every seed; None where it does not apply")
    worst: float | int | None = Field(None, description="the largest value over the seeds (None if a seed has none)")
    seeds_passed: int = Field(0, ge=0, description="seeds below the limit")


class ControllerSpecs(_Read):
    """Every ``[specs]`` limit of one controller, and its verdict."""

    passed: bool | None = Field(None, description="every applicable spec passed; None when none applies")
    specs: dict[str, SpecVerdict] = Field(default_factory=dict, description="spec key -> verdict")


class SpecsSummary(_Read):
    """Pass/fail of the scenario's ``[specs]`` per controller (:func:`mpcsmc_cli.comparison.specs_summary`)."""

    limits: dict[str, float | int] = Field(default_factory=dict, description="spec key -> limit")
    controllers: dict[str, ControllerSpecs] = Field(default_factory=dict, description="controller -> verdicts")


def solver_fallbacks(runs: Mapping[str, Sequence[SimResult]]) -> tuple[int, dict[str, int]]:
    """(MPC solves that failed over every run, {solver status: count}) of a comparison's runs."""
    n = 0
    failures: dict[str, int] = {}
    for rs in runs.values():
        for r in rs:
            n += int(r.metrics.get("mpc_fallbacks") or 0)
            for status, k in r.solver_failures.items():
                failures[status] = failures.get(status, 0) + k
    return n, failures


#: Fields of a :class:`Comparison` that come from its runs, neither in its JSON nor in its equality.
_OF_THE_RUNS = ("runs", "mpc_fallbacks", "solver_failures")


class Comparison(_Read):
    """Controllers side by side over seeds (:func:`mpcsmc_cli.comparison.summarize`; the statistics in
    :mod:`mpcsmc_cli.comparison`'s docstring).

    ``runs`` (``{controller: [SimResult per seed]}``) and the fallback counts taken from them
    (``mpc_fallbacks``, ``solver_failures``) are not part of the JSON nor of equality: they are
    there when the comparison was run or loaded with its runs (:meth:`with_runs`).
    ``step`` and ``specs`` are None outside a step experiment / without ``[specs]``
    (and then absent from the JSON); ``aggregated_by_report`` is True when the
    report summarised saved runs that had no ``comparison.json`` (absent from the JSON when False).
    """

    scenario: str = Field("", description="the scenario's name")
    source: str = Field("", description="the scenario file")
    overrides: tuple[str, ...] = Field((), description="the --set strings that made the scenario")
    readings: dict[str, str] = Field(default_factory=dict, description="the readings of the paper the runs used")
    baseline: str | None = Field(None, description="the controller the relative changes are against")
    controllers: tuple[str, ...] = Field((), description="the compared controllers, in order")
    seeds: tuple[int, ...] = Field((), description="the disturbance seeds")
    metrics: tuple[str, ...] = Field((), description="the summarised metrics")
    lower_is_better: tuple[str, ...] = Field((), description="the ranked metrics (all lower is better)")
    tracking_metrics: tuple[str, ...] = Field((), description="the tracking metrics (open-loop competes)")
    rows: tuple[ComparisonRow, ...] = Field((), description="one row per controller")
    relative: dict[str, dict[str, float | None]] = Field(
        default_factory=dict, description="controller -> metric -> change against the baseline [%]")
    relative_ci95: dict[str, dict[str, Interval | float | None]] = Field(
        default_factory=dict, description="controller -> metric -> its paired 95 % interval [%]")
    winners: dict[str, tuple[str, ...]] = Field(default_factory=dict, description="metric -> the clear best (or none)")
    bound: BoundSummary | None = Field(None, description="the preview-optimal bound's scalars")
    bound_note: str = Field("", description="why there is no bound (ratio), or empty")
    bound_ratio: dict[str, dict[str, float | None]] | None = Field(
        None, description="controller -> metric -> mean / bound (ISE, IAE, ITAE)")
    flags: tuple[Flag, ...] = Field((), description="warnings: diverged runs, worse than open-loop")
    paper: PaperTable | None = Field(None, description="the paper's table (scenario paper only)")
    definitions: dict[str, str] = Field(default_factory=dict, description="what each figure means")
    step: dict[str, dict[str, MetricStats]] | None = Field(
        None, description="controller -> step figure -> statistics (step experiments only)")
    specs: SpecsSummary | None = Field(None, description="the [specs] verdicts (with [specs] only)")
    aggregated_by_report: bool = Field(False, description="summarised by the report from saved runs")
    runs: Any = Field(None, exclude=True, repr=False,
                      description="{controller: [SimResult per seed]} when run or loaded with its runs")
    mpc_fallbacks: int = Field(0, ge=0, exclude=True, description="MPC solves that failed over every run")
    solver_failures: dict[str, int] = Field(
        default_factory=dict, exclude=True, description="solver status -> failed solves over every run")

    @model_validator(mode="before")
    @classmethod
    def _no_empty_paper(cls, obj: Any) -> Any:
        if isinstance(obj, Mapping) and obj.get("paper") == {}:  # an empty table read as none, as before
            obj = {**obj, "paper": None}
        return obj

    omit_when_none: ClassVar[tuple[str, ...]] = ("step", "specs")

    def omitted(self) -> tuple[str, ...]:
        return super().omitted() + (() if self.aggregated_by_report else ("aggregated_by_report",))

    def __eq__(self, other: Any) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        mine = {k: v for k, v in self.__dict__.items() if k not in _OF_THE_RUNS}
        return mine == {k: v for k, v in other.__dict__.items() if k not in _OF_THE_RUNS}

    __hash__ = None  # type: ignore[assignment]

    # --- the runs
    def with_runs(self, runs: Mapping[str, Sequence[SimResult]] | None) -> "Comparison":
        """This comparison with its runs attached, and the fallback counts taken from them."""
        n, failures = solver_fallbacks(runs or {})
        return self.model_copy(update={"runs": runs, "mpc_fallbacks": n, "solver_failures": failures})

    def replace(self, **changes: Any) -> "Comparison":
        """A copy with ``changes`` (``runs`` through :meth:`with_runs`, so the fallback counts follow)."""
        out = self.model_copy(update={k: v for k, v in changes.items() if k != "runs"})
        return out.with_runs(changes["runs"]) if "runs" in changes else out

    # --- reading
    def row(self, controller: str) -> ComparisonRow | None:
        """The row of ``controller`` (None when it was not compared)."""
        return next((r for r in self.rows if r.controller == controller), None)

    def stats(self, controller: str, metric: str) -> MetricStats | None:
        """One metric's statistics of one controller (None when absent)."""
        row = self.row(controller)
        return None if row is None else row.metrics.get(metric)

    def mean(self, controller: str, metric: str) -> float:
        """The mean over seeds (NaN when absent or undefined)."""
        m = self.stats(controller, metric)
        return math.nan if m is None or m.mean is None else float(m.mean)

    # --- JSON
    @classmethod
    def from_json(cls, obj: Mapping[str, Any], runs: Mapping[str, Sequence[SimResult]] | None = None) -> "Comparison":
        """The comparison of a JSON object (``comparison.json``); ``runs`` attached when given."""
        out = cls.model_validate(obj)
        return out if runs is None else out.with_runs(runs)


# ---------------------------------------------------------------------------
# Typed results <-> JSON: the analysis (``analysis.json``, ``analyze --json``)
# ---------------------------------------------------------------------------


CHECK_STATUSES = ("pass", "warn", "fail", "info")
"""The statuses of a checklist row; ``info``: a measured figure shown for information, never a verdict
(a wall-clock time, which varies with the machine and its load), so no gate fails on it."""


@dataclass(frozen=True)
class Check:
    """One row of the review checklist (:mod:`mpcsmc_cli.analysis.checks`)."""

    name: str
    status: str
    detail: str

    def to_json(self) -> dict[str, Any]:
        return {"name": self.name, "status": self.status, "detail": self.detail}

    @classmethod
    def from_json(cls, obj: Mapping[str, Any]) -> "Check":
        return cls(name=obj["name"], status=obj["status"], detail=obj.get("detail") or "")


# ---------------------------------------------------------------------------
# Reading saved comparison.json / analysis.json: the structure the typed results need
# ---------------------------------------------------------------------------


JSON_NUMBER = (int, float)

#: The parts of ``comparison.json`` the report reads, and the JSON type each must have (None allowed).
COMPARISON_TYPES = {"rows": list, "baseline": str, "seeds": list, "relative": dict, "relative_ci95": dict,
                    "winners": dict, "flags": list, "bound": dict, "bound_ratio": dict, "paper": dict}
def bad_json(path: Path, key: str, reason: str) -> InputError:
    return InputError(str(path), key, None, reason)


def json_numbers(values: Any) -> bool:
    return isinstance(values, list) and all(v is None or (isinstance(v, JSON_NUMBER) and not isinstance(v, bool))
                                            for v in values)


def check_comparison(payload: Any, path: Path) -> dict[str, Any]:
    """The saved comparison, checked for the structure the report reads (InputError naming the key)."""
    if not isinstance(payload, dict):
        raise bad_json(path, "comparison", f"must be a JSON object, not {type(payload).__name__}")
    for key, kind in COMPARISON_TYPES.items():
        if payload.get(key) is not None and not isinstance(payload[key], kind):
            raise bad_json(path, key, f"must be a JSON {kind.__name__}, not {type(payload[key]).__name__}")
    for i, row in enumerate(payload.get("rows") or []):
        if not isinstance(row, dict) or not isinstance(row.get("controller"), str) \
                or not isinstance(row.get("metrics"), dict):
            raise bad_json(path, f"rows[{i}]", "each row must be {\"controller\": name, \"metrics\": {...}}")
        for name, m in row["metrics"].items():
            if not isinstance(m, dict) or not (m.get("mean") is None or isinstance(m.get("mean"), JSON_NUMBER)):
                raise bad_json(path, f"rows[{i}].metrics.{name}", "must be {\"mean\": number|null, \"ci95\": ..., \"values\": [...]}")
            ci = m.get("ci95")
            if not (ci is None or isinstance(ci, JSON_NUMBER) or json_numbers(ci)):
                raise bad_json(path, f"rows[{i}].metrics.{name}.ci95", "must be null, a number or [lo, hi]")
    for key in ("relative", "relative_ci95", "winners", "bound_ratio"):
        for ctrl, v in (payload.get(key) or {}).items():
            if key == "winners":
                if not (isinstance(v, list) and all(isinstance(c, str) for c in v)):
                    raise bad_json(path, f"winners.{ctrl}", "must be a list of controller names")
            elif not (v is None or isinstance(v, dict)):
                raise bad_json(path, f"{key}.{ctrl}", "must be an object of metric values")
    return payload


def read_json_file(path: Path) -> Any:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(str(path), None, None, f"cannot read JSON: {exc}") from None


def read_comparison_file(path: Path) -> Comparison:
    """A saved ``comparison.json`` as a :class:`Comparison` (InputError naming the file and key when malformed)."""
    return comparison_from_payload(check_comparison(read_json_file(path), Path(path)), Path(path))


def comparison_from_payload(payload: Mapping[str, Any], path: Path, runs: Any = None) -> Comparison:
    """:meth:`Comparison.from_json`, a value that does not fit its field an InputError naming the file and key."""
    try:
        return Comparison.from_json(payload, runs=runs)
    except ValidationError as exc:  # a value check_comparison does not look at: the first bad key, in one line
        err = exc.errors()[0]
        # the key as check_comparison names it: rows[0].metrics.ISE
        key = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in err["loc"]).lstrip(".") or "comparison"
        raise bad_json(Path(path), key, err["msg"]) from None


