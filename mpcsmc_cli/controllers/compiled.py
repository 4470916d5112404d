"""Whether a run of the fast MPC uses the numba-compiled solve (:mod:`.mpc_kernel`) or numpy.

Both paths solve the same QP by the same algorithm; they agree to round-off
(the order of the sums inside the matrix products differs). The compiled
solve costs a few µs a sample against tens of µs, but importing numba and
loading the kernel from numba's on-disk cache costs about a second per
process, and compiling it (no cache yet) about ten. So, per run:

(any other value is bad input: a one-line error, exit 2)

``MPCSMC_COMPILED=0``     numpy, always (neither the C solve of :mod:`.mpc_c` nor numba: a diagnosis switch).
``MPCSMC_COMPILED=1``     compiled by numba, always (compiled now, in this process, if the cache is cold;
                          an error if numba is not installed).
``MPCSMC_COMPILED=auto``  (the default) the C solve of :mod:`.mpc_c` (the numpy path's arithmetic to the
                          bit: the same results, a fifth of the cost a sample) wherever it loads; where it
                          does not (no C compiler, another BLAS), the rule below:
                          compiled when the cache is warm and the run has at least
                          ``MPCSMC_COMPILED_MIN_SAMPLES`` samples (default 20000, about where the
                          second of loading is paid back; a batch that numpy solves vectorised
                          counts a twentieth of its samples: ``mpc.NUMPY_BATCH_SAVING_RATIO``);
                          when the cache is cold, compiled in this process only when the run has
                          at least :data:`COMPILE_MIN_SAMPLES` samples (about where ten seconds of
                          compiling are paid back at ~20 µs saved a sample), so a cold first run
                          is never slower than the numpy path; otherwise numpy.

No process is started behind the user's back, and nothing is written beside the sources: numba's
cache (``cache=True``) goes to :func:`numba_cache_dir` (``$NUMBA_CACHE_DIR`` when set, else
``$XDG_CACHE_HOME/mpcsmc/numba``, ``~/.cache/mpcsmc/numba``), set in numba's configuration before
the kernel is decorated. ``python -m mpcsmc_cli.controllers.compiled`` compiles the kernel in the
foreground, for whoever wants the cache warm ahead of a run (or ``MPCSMC_COMPILED=1`` once).

"Warm" is known without importing numba (which alone costs a third of a
second): once the kernel is compiled and cached, a marker file naming numba's
cache index files is written; the marker's name is a hash of the kernel's
source, its path, the Python version, numba's installed ``__init__.py`` (path,
size, mtime) and the numba cache folder, so any change of these makes the cache
cold again. It lives in ``$XDG_CACHE_HOME/mpcsmc`` (``~/.cache/mpcsmc``); where
that cannot be written the auto mode simply stays on numpy.

Nothing here imports numba; :func:`load_kernel` does, on demand.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import os
import sys
import time
from pathlib import Path

from mpcsmc_cli.exec import environment

ENV_SWITCH = environment.COMPILED.name
ENV_MIN_SAMPLES = environment.COMPILED_MIN_SAMPLES.name
DEFAULT_MIN_SAMPLES = 20000
_KERNEL_MODULE = "mpcsmc_cli.controllers.mpc_kernel"
_KERNEL_FILE = Path(__file__).with_name("mpc_kernel.py")
#: Samples from which a run on a cold cache compiles the kernel in-process: about ten seconds of
#: compiling against ~20 µs saved per sample (tens of µs numpy, a few compiled) are paid back there.
COMPILE_MIN_SAMPLES = 500_000


def mode() -> str:
    """``"0"``, ``"1"`` or ``"auto"`` from ``MPCSMC_COMPILED`` (anything else is an error)."""
    raw = environment.COMPILED.read("auto")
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


def cache_base() -> Path:
    """``$XDG_CACHE_HOME/mpcsmc``, else ``~/.cache/mpcsmc``: the user's cache, never the package's folder."""
    return Path(environment.XDG_CACHE_HOME.read() or Path.home() / ".cache") / "mpcsmc"


def numba_cache_dir() -> Path:
    """Where numba caches the compiled kernel: ``$NUMBA_CACHE_DIR`` if set, else ``cache_base()/numba``."""
    explicit = environment.NUMBA_CACHE_DIR.read().strip()
    return Path(explicit) if explicit else cache_base() / "numba"


def marker_path() -> Path:
    """The marker file that says the kernel's numba cache is warm for this interpreter and source."""
    base = cache_base()
    where = (str(base), str(numba_cache_dir()))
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


def load_kernel():
    """Import :mod:`.mpc_kernel` (numba; loads the cache or compiles) and return it.

    numba's cache folder is set to :func:`numba_cache_dir` first: numba's default is a
    ``__pycache__`` beside the source, that is, inside the installed package or a clone.
    """
    import importlib

    if _KERNEL_MODULE not in sys.modules:
        from numba.core import config

        config.CACHE_DIR = str(numba_cache_dir())  # read when the kernel's @njit(cache=True) are decorated
    return importlib.import_module(_KERNEL_MODULE)


def min_samples() -> int:
    """``MPCSMC_COMPILED_MIN_SAMPLES`` (default :data:`DEFAULT_MIN_SAMPLES`)."""
    raw = environment.COMPILED_MIN_SAMPLES.read()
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
        if n_samples < max(least, COMPILE_MIN_SAMPLES):
            return None  # compiling would cost more than the run saves: numpy, and no process left behind
        try:
            warm_cache()  # in this process: the run pays for it and the next run finds it warm
        except OSError:  # the user's cache cannot be written: numpy, as documented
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


def main(argv: list[str] | None = None) -> None:
    """``python -m mpcsmc_cli.controllers.compiled``: compile (or load) the kernel now, in the foreground,
    and write the marker, so that later runs in auto mode find the cache warm."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m mpcsmc_cli.controllers.compiled", description=main.__doc__)
    ap.parse_args(argv)
    path = warm_cache()
    print(f"compiled kernel cached in {numba_cache_dir()}; marker {path}")


if __name__ == "__main__":
    main()
