"""The cluster's error paths (issue 24, class 6): one line within the stated timeout, no traceback,
the source of a bad address named, a scheduler lost mid-run an environment failure (exit 4)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
ENV.pop("DASK_SCHEDULER_ADDRESS", None)
COMPARE = ["compare", "paper", "--seeds", "1", "--no-bound", "--controllers", "pid", "--set", "simulation.T=0.1"]


def run(args, env=None, timeout=60):
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "mpcsmc_cli", *args], capture_output=True, text=True,
                          env={**ENV, **(env or {})}, timeout=timeout, cwd=ROOT / "tests")
    return proc, time.monotonic() - t0


@pytest.mark.parametrize("address,fragment", [
    ("http://127.0.0.1:9", "unknown scheme http://"),
    ("tls://127.0.0.1:9", "needs TLS settings"),
    ("tcp://127.0.0.1:9", "no Dask scheduler reachable"),  # port 9 (discard): nothing listens
])
def test_a_bad_scheduler_address_is_one_line_at_once(address, fragment):
    from mpcsmc_cli.exec.cluster import SCHEDULER_TIMEOUT_S

    proc, elapsed = run([*COMPARE, "--scheduler-address", address])
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and fragment in lines[0], proc.stderr
    assert lines[0].startswith("mpcsmc: error: --scheduler-address")
    assert "Traceback" not in proc.stderr and "Exception ignored" not in proc.stderr
    # within the stated timeout (before: the line, then 20 s of a half-made Client's __del__)
    assert elapsed < SCHEDULER_TIMEOUT_S, elapsed


def test_a_bad_address_from_the_environment_names_the_variable():
    proc, _ = run(COMPARE, env={"DASK_SCHEDULER_ADDRESS": "garbage"})
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith("mpcsmc: error: $DASK_SCHEDULER_ADDRESS") and "--scheduler-address" not in lines[0]


@pytest.fixture
def cluster(tmp_path):
    """A real scheduler and one worker (the dask CLI); yields (address, scheduler process)."""
    sched_file = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                               "--port", "0", "--no-dashboard", "--scheduler-file", str(sched_file)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV)]
    try:
        deadline = time.time() + 60
        while not sched_file.exists() or not sched_file.read_text().strip():
            assert time.time() < deadline, "the Dask scheduler did not start"
            time.sleep(0.1)
        address = json.loads(sched_file.read_text())["address"]
        procs.append(subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers", "1", "--nthreads", "1",
             "--no-dashboard", "--local-directory", str(tmp_path)],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=ENV))
        yield address, procs[0]
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def test_a_scheduler_lost_mid_run_is_an_environment_failure(cluster, tmp_path):
    from mpcsmc_cli.errors import EXIT_ENVIRONMENT

    address, scheduler = cluster
    # 2 x 8 runs of 60 s of the paper (the hybrid's QPs): tens of seconds on one worker, far longer than the wait
    proc = subprocess.Popen([sys.executable, "-m", "mpcsmc_cli", "compare", "paper", "--seeds", "8", "--no-bound",
                             "--controllers", "pid,hybrid", "--set", "simulation.T=60", "--scheduler-address",
                             address, "--out", str(tmp_path / "out")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    from distributed import Client

    with Client(address, timeout=30) as watcher:  # wait until the command's tasks are on the scheduler
        deadline = time.time() + 60
        while not watcher.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks)):
            assert time.time() < deadline and proc.poll() is None, proc.communicate()
            time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()
    scheduler.kill()
    out, err = proc.communicate(timeout=60)
    lines = err.strip().splitlines()
    assert proc.returncode == EXIT_ENVIRONMENT, err
    assert len(lines) == 1 and "lost during the run" in lines[0] and address in lines[0], err
    assert "internal error" not in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_a_server_that_is_not_a_scheduler_is_one_line_within_the_timeout():
    """Something listens but never speaks Dask (a plain TCP server): the Client waited forever."""
    import socket
    import threading

    from mpcsmc_cli.exec.cluster import SCHEDULER_TIMEOUT_S

    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    held = []
    stop = threading.Event()

    def accept():
        server.settimeout(0.2)
        while not stop.is_set():
            try:
                held.append(server.accept()[0])  # accept, read nothing, answer nothing
            except OSError:
                continue

    thread = threading.Thread(target=accept, daemon=True)
    thread.start()
    try:
        proc, elapsed = run([*COMPARE, "--scheduler-address", f"tcp://127.0.0.1:{port}"],
                            timeout=SCHEDULER_TIMEOUT_S + 30)
    finally:
        stop.set()
        thread.join()
        for conn in held:
            conn.close()
        server.close()
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "no Dask scheduler answered" in lines[0], proc.stderr
    assert elapsed < SCHEDULER_TIMEOUT_S + 8, elapsed  # the stated timeout, plus the interpreter's start
