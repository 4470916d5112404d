"""``python -m mpcsmc_cli ARGS`` for the tests, each run a process of its own, forked from a warm one.

Most of a short CLI run is the interpreter importing numpy, scipy, python-control,
CVXPY, matplotlib, WeasyPrint, typer and rich: about half a second, paid by every
one of the suite's several hundred runs. :func:`run_mpcsmc` runs the command
instead in a process forked (twice) from a server that has imported those
libraries once (:data:`PRELOAD`; not mpcsmc itself: each run imports it, as a
fresh interpreter does). The run is still a process of its own: ``runpy`` runs the
package's ``__main__`` as ``-m`` does (signal handlers, ``sys.argv``, exit
code, interpreter exit with its thread joins and ``atexit`` handlers), in its
own working folder and environment, with stdout and stderr captured from its
file descriptors, and it returns what :func:`subprocess.run` returns.

A plain ``subprocess.run`` is used instead whenever the environment of the run
differs from the suite's in anything but the keys of :data:`SAFE_ENV_KEYS`
(libraries read the others when they are imported: locale, HOME, thread
counts), when it is given standard input or another keyword of
:func:`subprocess.run` (a ``preexec_fn`` setting a umask or a resource limit,
which the server's process would not have), and for every run when
``MPCSMC_TEST_SUBPROCESS=1``: the strict way to run the whole suite. Tests of
what happens when the interpreter starts (imports, ``--help`` time, signals
sent to a process group) call ``subprocess`` themselves.
"""

from __future__ import annotations

import atexit
import contextlib
import json
import locale
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

#: Environment keys a forked run may set differently from the suite (read when the command runs, not at import).
SAFE_ENV_KEYS = frozenset({"COLUMNS", "LINES", "PYTHONUNBUFFERED", "MPCSMC_DEBUG", "MPCSMC_COMPILED",
                           "DASK_SCHEDULER_ADDRESS", "NO_COLOR", "FORCE_COLOR"})

PRELOAD = ("numpy", "scipy.sparse", "scipy.linalg", "scipy.signal", "scipy.special", "scipy.stats", "control",
           "cvxpy", "clarabel", "matplotlib", "jinja2", "weasyprint", "pypdf", "typer", "rich.console", "rich.table",
           "rich.progress", "rich.markup")

_SERVER = r'''
import importlib, json, os, runpy, signal, socket, sys, threading, atexit

preload, path = json.loads(sys.argv[1]), sys.argv[2]
for name in preload:
    try:
        importlib.import_module(name)
    except Exception:
        pass
import gc
gc.collect()
gc.freeze()  # the preloaded objects out of the collector's sight: a run's collections do not copy their pages
parent = os.getppid()
srv = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
srv.bind(path)
srv.listen(64)
srv.settimeout(1.0)
signal.signal(signal.SIGCHLD, signal.SIG_IGN)  # the handler processes are reaped by the kernel
sys.stdout.flush(); sys.stderr.flush()
print("ready", flush=True)
os.dup2(os.open(os.devnull, os.O_WRONLY), 1)  # nothing more for the client's pipe, which nobody reads now


def run(req):
    os.setpgid(0, 0)  # a group of its own, as the client kills it (with its workers) on a timeout
    os.chdir(req["cwd"])
    os.environ.clear()
    os.environ.update(req["env"])
    fd_in = os.open(os.devnull, os.O_RDONLY)
    fd_out = os.open(req["stdout"], os.O_WRONLY | os.O_TRUNC)
    fd_err = os.open(req["stderr"], os.O_WRONLY | os.O_TRUNC)
    for fd, target in ((fd_in, 0), (fd_out, 1), (fd_err, 2)):
        os.dup2(fd, target)
        os.close(fd)
    sys.argv = ["mpcsmc_cli", *req["args"]]
    code = 0
    try:
        runpy.run_module("mpcsmc_cli", run_name="__main__", alter_sys=True)
    except SystemExit as exc:
        if exc.code is None:
            code = 0
        elif isinstance(exc.code, int):
            code = exc.code
        else:
            print(exc.code, file=sys.stderr)
            code = 1
    except BaseException:
        sys.excepthook(*sys.exc_info())
        code = 1
    try:
        threading._shutdown()  # what the interpreter does at exit: join the threads, then atexit
        atexit._run_exitfuncs()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:
                pass
        os._exit(code & 0xFF)


while True:
    try:
        conn, _ = srv.accept()
    except socket.timeout:
        if os.getppid() != parent:
            break  # the test session is gone
        continue
    if os.fork():
        conn.close()
        continue
    srv.close()
    signal.signal(signal.SIGCHLD, signal.SIG_DFL)
    fh = conn.makefile("rwb")
    req = json.loads(fh.readline())
    pid = os.fork()
    if pid == 0:
        fh.close()
        conn.close()
        run(req)
    fh.write(f"{pid}\n".encode()); fh.flush()
    _, status = os.waitpid(pid, 0)
    fh.write(f"{os.waitstatus_to_exitcode(status)}\n".encode()); fh.flush()
    os._exit(0)
'''

_lock = threading.Lock()
_server: dict = {}


def _start_server() -> str:
    with _lock:
        if _server.get("proc") is not None and _server["proc"].poll() is None:
            return _server["path"]
        folder = tempfile.mkdtemp(prefix="mpcsmc-forked-cli-")
        path = os.path.join(folder, "socket")
        proc = subprocess.Popen([sys.executable, "-c", _SERVER, json.dumps(PRELOAD), path],
                                stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        if proc.stdout.readline().strip() != b"ready":
            raise RuntimeError("the forked-CLI server did not start")

        def stop() -> None:
            proc.terminate()
            proc.wait(10)
            for p in Path(folder).iterdir():
                p.unlink()
            os.rmdir(folder)

        atexit.register(stop)
        _server.update(proc=proc, path=path, folder=folder)
        return path


def _needs_a_real_process(env: dict | None, input) -> bool:
    if os.environ.get("MPCSMC_TEST_SUBPROCESS", "") not in ("", "0") or input is not None:
        return True
    if env is None:
        return False
    keys = set(env) | set(os.environ)
    return any(env.get(k) != os.environ.get(k) for k in keys - SAFE_ENV_KEYS)


def run_mpcsmc(args, cwd=None, env: dict | None = None, timeout: float | None = 300,
               input: str | None = None, **popen) -> subprocess.CompletedProcess:
    """``subprocess.run([sys.executable, "-m", "mpcsmc_cli", *args], cwd, env, capture_output=True, text=True,
    timeout)``, run in a process forked from a warm server (see the module docstring). Any other
    keyword (``preexec_fn``: a umask, a resource limit) is :func:`subprocess.run`'s, in a real process."""
    args = [str(a) for a in args]
    argv = [sys.executable, "-m", "mpcsmc_cli", *args]
    if popen or _needs_a_real_process(env, input):
        return subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout, input=input,
                              **popen)
    path = _start_server()
    with tempfile.TemporaryDirectory(prefix="mpcsmc-run-") as tmp:
        out, err = os.path.join(tmp, "stdout"), os.path.join(tmp, "stderr")
        for p in (out, err):
            Path(p).touch()
        req = {"args": args, "cwd": os.path.abspath(cwd or os.getcwd()), "env": dict(os.environ if env is None else env),
               "stdout": out, "stderr": err}
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
            sock.connect(path)
            sock.settimeout(timeout)
            fh = sock.makefile("rwb")
            fh.write((json.dumps(req) + "\n").encode())
            fh.flush()
            pid = int(fh.readline())
            try:
                line = fh.readline()
            except (socket.timeout, TimeoutError):
                with contextlib.suppress(OSError):  # the group may have ended meanwhile
                    os.killpg(pid, signal.SIGKILL)
                raise subprocess.TimeoutExpired(argv, timeout) from None
        rc = int(line)
        enc = locale.getpreferredencoding(False)
        text = [Path(p).read_bytes().decode(enc).replace("\r\n", "\n") for p in (out, err)]
    return subprocess.CompletedProcess(argv, rc, text[0], text[1])

