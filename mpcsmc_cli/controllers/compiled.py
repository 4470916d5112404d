"""Whether a run of the fast MPC uses the numba-compiled solve (:mod:`.mpc_kernel`) or numpy.

Both paths solve the same QP by the same algorithm; they agree to round-off
(the order of the sums inside the matrix products differs). The compiled
solve costs a few µs a sample against tens of µs, but importing numba and
loading the kernel from numba's on-disk cache costs about a second per
process, and compiling it (no cache yet) about ten. So, per run:

(any other value is bad input: a one-line error, exit 2)

``MPCSMC_COMPILED=0``     numpy, always.
``MPCSMC_COMPILED=1``     compiled, always (compiled now, in this process, if the cache is cold;
                          an error if numba is not installed).
``MPCSMC_COMPILED=auto``  (the default) compiled when the cache is warm and the run has at least
                          ``MPCSMC_COMPILED_MIN_SAMPLES`` samples (default 20000, about where the
                          second of loading is paid back; a batch that numpy solves vectorised
                          counts a twentieth of its samples: ``mpc.NUMPY_BATCH_SAVING_RATIO``);
                          otherwise numpy. When the cache is
                          cold, a detached, low-priority background process compiles it
                          (``python -m mpcsmc_cli.controllers.compiled``) once the process that
                          started it has exited, so that a later run finds it warm; the run
                          itself never waits for, nor competes with, a compilation.

"Warm" is known without importing numba (which alone costs a third of a
second): the background process, once the kernel is compiled and cached,
writes a marker file naming numba's cache index files; the marker's name is
a hash of the kernel's source, its path, the Python version, numba's installed
``__init__.py`` (path, size, mtime) and ``NUMBA_CACHE_DIR``, so any change of these makes the cache cold again. It
lives in ``$XDG_CACHE_HOME/mpcsmc`` (``~/.cache/mpcsmc``); where that cannot be
written the auto mode simply stays on numpy.

Nothing here imports numba; :func:`load_kernel` does, on demand.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ENV_SWITCH = "MPCSMC_COMPILED"
ENV_MIN_SAMPLES = "MPCSMC_COMPILED_MIN_SAMPLES"
DEFAULT_MIN_SAMPLES = 20000
_KERNEL_MODULE = "mpcsmc_cli.controllers.mpc_kernel"
_KERNEL_FILE = Path(__file__).with_name("mpc_kernel.py")
_WARMER_STARTED = False


def mode() -> str:
    """``"0"``, ``"1"`` or ``"auto"`` from ``MPCSMC_COMPILED`` (anything else is an error)."""
    raw = os.environ.get(ENV_SWITCH, "auto")
    value = raw.strip().lower() or "auto"
    if value not in ("0", "1", "auto"):
        from mpcsmc_cli.errors import InputError

        raise InputError("environment", ENV_SWITCH, raw, "expected 0 (numpy), 1 (compiled) or auto")
    return value


def numba_installed() -> bool:
    """True when numba can be imported (found without importing it)."""
    return _numba_stamp() != ""


def _numba_stamp() -> str:
    """Where numba is installed and its ``__init__.py``'s size and mtime ("" when not installed):
    changes with any reinstall or upgrade, and costs a stat (importlib.metadata would cost ~0.1 s)."""
    spec = importlib.util.find_spec("numba")
    if spec is None or not spec.origin:
        return ""
    try:
        st = os.stat(spec.origin)
    except OSError:
        return ""
    return f"{spec.origin}:{st.st_size}:{st.st_mtime_ns}"


_MARKERS: dict[tuple, Path] = {}


def marker_path() -> Path:
    """The marker file that says the kernel's numba cache is warm for this interpreter and source."""
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "mpcsmc"
    where = (str(base), os.environ.get("NUMBA_CACHE_DIR", ""))
    if where not in _MARKERS:  # once per process (and cache location)
        key = hashlib.sha256()
        for part in (_KERNEL_FILE.read_bytes(), str(_KERNEL_FILE.resolve()).encode(), sys.version.encode(),
                     sys.executable.encode(), _numba_stamp().encode(), where[1].encode()):
            key.update(part)
            key.update(b"\0")
        _MARKERS[where] = base / f"mpc-kernel-{key.hexdigest()[:24]}.json"
    return _MARKERS[where]


def cache_is_warm() -> bool:
    """True when the marker exists and every numba cache index file it names still exists."""
    try:
        info = json.loads(marker_path().read_text())
        files = info["index_files"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return bool(files) and all(os.path.exists(f) for f in files)


_WARMER = """
import os, sys, time
try:
    os.nice(19)
except (AttributeError, OSError):
    pass
pid, lock = int(sys.argv[1]), sys.argv[2]
while True:  # wait for the run that started us, importing nothing heavy meanwhile
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        break
    except OSError:
        pass
    try:
        os.utime(lock)
    except OSError:
        pass
    time.sleep(0.5)
from mpcsmc_cli.controllers.compiled import main
main(["--lock", lock])
"""
"""The background warmer: it waits for its parent with the standard library alone (importing
mpcsmc and numpy first would take CPU from the very run it must not slow down)."""


def start_warmer() -> bool:
    """Start the background compilation once per process (and not while another one runs).

    Returns True when a process was started.
    """
    global _WARMER_STARTED
    if _WARMER_STARTED:
        return False
    _WARMER_STARTED = True
    lock = marker_path().with_suffix(".lock")  # beside the marker: where the warmer must write anyway
    try:
        lock.parent.mkdir(parents=True, exist_ok=True)
        if time.time() - lock.stat().st_mtime < 600:  # a warmer started in the last 10 minutes
            return False
        lock.unlink()
    except OSError:
        pass
    try:
        os.close(os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600))
    except OSError:
        return False
    try:
        subprocess.Popen([sys.executable, "-c", _WARMER, str(os.getpid()), str(lock)], stdin=subprocess.DEVNULL,
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                         close_fds=True, env={**os.environ, ENV_SWITCH: "1"})
    except OSError:
        return False
    return True


def load_kernel():
    """Import :mod:`.mpc_kernel` (numba; loads the cache or compiles) and return it."""
    import importlib

    return importlib.import_module(_KERNEL_MODULE)


def min_samples() -> int:
    """``MPCSMC_COMPILED_MIN_SAMPLES`` (default :data:`DEFAULT_MIN_SAMPLES`)."""
    raw = os.environ.get(ENV_MIN_SAMPLES, "")
    try:
        return int(raw) if raw.strip() else DEFAULT_MIN_SAMPLES
    except ValueError:
        from mpcsmc_cli.errors import InputError

        raise InputError("environment", ENV_MIN_SAMPLES, raw, "expected an integer number of samples") from None


def kernel_for_run(n_samples: int):
    """The compiled kernel module for a run of ``n_samples`` MPC samples, or None for numpy (see the module doc)."""
    m = mode()
    if m == "0":
        return None
    if m == "1":
        return load_kernel()
    least = min_samples()
    if not numba_installed():
        return None
    if not cache_is_warm():
        start_warmer()
        return None
    if n_samples < least:
        return None
    try:
        return load_kernel()
    except Exception:  # a numba that cannot load (say, a broken install): the numpy path, as without numba
        return None


def warm_cache() -> Path:
    """Compile (or load) the kernel, then write the marker naming its numba cache index files."""
    kernel = load_kernel()
    files = []
    for name in kernel.CACHED_ENTRY_POINTS:
        disp = getattr(kernel, name)
        files.append(disp._cache._cache_file._index_path)  # numba's own record of where it cached
    path = marker_path()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps({"index_files": files, "written": time.time()}))
    os.replace(tmp, path)
    return path


def _wait_for_exit(pid: int, lock: Path | None, poll_s: float = 0.5) -> None:
    """Sleep until process ``pid`` has exited, touching ``lock`` meanwhile (so no second warmer starts)."""
    while True:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        except OSError:  # exists, but not ours to signal: still running
            pass
        if lock is not None:
            try:
                os.utime(lock)
            except OSError:
                pass
        time.sleep(poll_s)


def main(argv: list[str] | None = None) -> None:
    """Entry of the background warmer: wait until the run that started it has exited (it must not
    compete with that run for the CPU), then compile at the lowest priority and write the marker."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m mpcsmc_cli.controllers.compiled", description=warm_cache.__doc__)
    ap.add_argument("--after-pid", type=int, default=None, help="wait until this process has exited")
    ap.add_argument("--lock", type=Path, default=None, help="the lock file to keep fresh while waiting")
    args = ap.parse_args(argv)
    try:
        os.nice(19)
    except (AttributeError, OSError):
        pass
    if args.after_pid is not None:
        _wait_for_exit(args.after_pid, args.lock)
    warm_cache()
    if args.lock is not None:  # done: a later cold cache (say, a new NUMBA_CACHE_DIR) may warm again
        try:
            args.lock.unlink()
        except OSError:
            pass


if __name__ == "__main__":
    main()
