"""The execution room (mpcsmc_cli/exec): one submit-and-cancel interface over this process, a local
pool and a real Dask cluster; the only module that talks to the operating system about processes;
the environment read in one place.

The commands' contract (exit 130, no worker left, no half-written output) is checked from outside in
test_faults.py, test_output_race.py and test_robust.py (Ctrl-C on a cluster); here the room itself.
"""

from __future__ import annotations

import ast
import multiprocessing
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mpcsmc_cli.exec import environment
from mpcsmc_cli.exec.background import BackgroundJob
from mpcsmc_cli.exec.tasks import PoolBackend, SerialBackend, open_backend, run_tasks

PACKAGE = Path(__file__).resolve().parents[1] / "mpcsmc_cli"
ROOM = PACKAGE / "exec"


def _square(x: int) -> int:
    return x * x


def _slow_square(x: int) -> int:
    time.sleep(0.01 * (x % 3))  # finishing out of order on a pool
    return x * x


def _fail_on(x: int, bad: int) -> int:
    if x == bad:
        raise ValueError(f"task {x} failed on purpose")
    time.sleep(0.2)
    return x


def _counting(n: int, report) -> int:
    for i in range(n):
        report("count", i + 1, n)
    return n * 10


TASKS = [(_slow_square, (i,)) for i in range(7)]
EXPECTED = [i * i for i in range(7)]


def _python_files(root: Path):
    return [p for p in root.rglob("*.py") if "__pycache__" not in p.parts]


# ---------------------------------------------------------------------------
# The room is the only place that forks, pools, signals or reads the environment
# ---------------------------------------------------------------------------

_OS_MODULES = ("signal", "multiprocessing", "concurrent.futures", "distributed", "dask", "_thread")


def test_only_the_room_forks_pools_installs_handlers_or_reads_the_environment():
    offenders = []
    for path in _python_files(PACKAGE):
        if ROOM in path.parents:
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            for name in names:
                if any(name == m or name.startswith(m + ".") for m in _OS_MODULES):
                    offenders.append(f"{path.relative_to(PACKAGE)}: import {name}")
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "os" \
                    and node.attr in ("fork", "environ", "getenv", "kill", "waitpid", "pipe"):
                offenders.append(f"{path.relative_to(PACKAGE)}:{node.lineno}: os.{node.attr}")
    assert offenders == []


def test_every_environment_variable_the_package_names_is_a_documented_switch():
    """Each MPCSMC_* variable named in the package's code is a Switch with its meaning, in the table of
    exec/environment.py's docstring (MPCSMC_PREVIEW is a C macro of the export, said so there)."""
    named = set()
    for path in _python_files(PACKAGE):
        named |= set(re.findall(r"\bMPCSMC_[A-Z_]+\b", path.read_text(encoding="utf-8")))
    switches = {s.name for s in environment.SWITCHES}
    assert named - switches == {"MPCSMC_PREVIEW"}
    doc = environment.__doc__
    for s in environment.SWITCHES:
        assert f"``{s.name}``" in doc and s.meaning, s.name
    assert "``MPCSMC_PREVIEW`` is not an environment variable" in doc


# ---------------------------------------------------------------------------
# One interface, three backends, the same results in task order
# ---------------------------------------------------------------------------


def test_the_backend_follows_jobs_and_the_number_of_tasks():
    assert isinstance(open_backend(1, None, 5), SerialBackend)
    assert isinstance(open_backend(4, None, 1), SerialBackend)
    pool = open_backend(2, None, 5, warm=lambda: None)
    try:
        assert isinstance(pool, PoolBackend)
    finally:
        pool.close()


@pytest.mark.parametrize("jobs", [1, 3])
def test_local_results_come_back_in_task_order_with_weighted_progress(jobs):
    calls = []
    weights = [1, 2, 3, 1, 1, 2, 5]
    assert run_tasks(TASKS, jobs=jobs, progress=lambda d, t: calls.append((d, t)), weights=weights) == EXPECTED
    assert calls[0] == (0, 15) and calls[-1] == (15, 15) and len(calls) == len(TASKS) + 1
    assert [d for d, _ in calls] == sorted(d for d, _ in calls)


def test_warm_runs_in_the_parent_before_a_pool_only():
    seen = []
    run_tasks(TASKS[:2], jobs=1, warm=lambda: seen.append("serial"))
    run_tasks(TASKS[:2], jobs=2, warm=lambda: seen.append("pool"))
    assert seen == ["pool"]


def test_a_failed_task_on_the_pool_stops_every_worker():
    """The one policy: an exception in the parent (here a task's) cancels the backend, whose workers
    are stopped at once, not worked off."""
    tasks = [(_fail_on, (i, 1)) for i in range(6)]
    t0 = time.monotonic()
    with pytest.raises(ValueError, match="task 1 failed on purpose"):
        run_tasks(tasks, jobs=2)
    assert time.monotonic() - t0 < 30
    deadline = time.monotonic() + 10
    while multiprocessing.active_children():
        assert time.monotonic() < deadline, "a pool worker outlived the failed run"
        time.sleep(0.05)


def test_a_progress_callback_that_raises_cancels_the_pool():
    """A KeyboardInterrupt arrives in the parent, wherever it is: here from the progress callback."""
    def interrupt(done, total):
        if done:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_tasks([(_fail_on, (i, -1)) for i in range(6)], jobs=2, progress=interrupt)
    deadline = time.monotonic() + 10
    while multiprocessing.active_children():
        assert time.monotonic() < deadline, "a pool worker outlived the interrupt"
        time.sleep(0.05)


@pytest.fixture(scope="module")
def local_cluster():
    """A real Dask scheduler and worker (distributed.LocalCluster) on a TCP port of this machine."""
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False, protocol="tcp://",
                                       host="127.0.0.1", dashboard_address=":0")
    try:
        yield cluster.scheduler_address
    finally:
        cluster.close()


def test_a_dask_cluster_gives_the_local_results(local_cluster):
    calls = []
    assert run_tasks(TASKS, address=local_cluster, progress=lambda d, t: calls.append((d, t))) == EXPECTED
    assert calls[0] == (0, 7) and calls[-1] == (7, 7)


def test_a_failed_task_on_dask_is_its_own_error_and_leaves_nothing_on_the_cluster(local_cluster):
    from distributed import Client

    with pytest.raises(ValueError, match="task 2 failed on purpose"):
        run_tasks([(_fail_on, (i, 2)) for i in range(6)], address=local_cluster)
    with Client(local_cluster, timeout=30) as client:
        deadline = time.monotonic() + 20
        while client.run_on_scheduler(lambda dask_scheduler=None: len(dask_scheduler.tasks)) > 0:
            assert time.monotonic() < deadline, "tasks left on the cluster after the failure"
            time.sleep(0.1)


# ---------------------------------------------------------------------------
# A job beside the caller: forked process or thread, same result
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("thread", ["1", ""])
def test_a_background_job_reports_and_returns_the_same_either_way(monkeypatch, thread):
    monkeypatch.setenv(environment.BOUND_THREAD.name, thread)
    seen = []
    job = BackgroundJob(_counting, (4,), lambda *p: seen.append(p))
    forked = job._pid is not None
    assert job.result() == 40
    assert seen == [("count", i, 4) for i in range(1, 5)]
    assert forked == (thread != "1" and hasattr(os, "fork") and os.uname().sysname == "Linux")


def _raises(what: str, report) -> None:
    report("start", 0, 1)
    raise ValueError(what)


@pytest.mark.parametrize("thread", ["1", ""])
def test_a_background_job_raises_its_error_in_the_caller(monkeypatch, thread):
    monkeypatch.setenv(environment.BOUND_THREAD.name, thread)
    with pytest.raises(ValueError, match="raised on purpose"):
        BackgroundJob(_raises, ("raised on purpose",)).result()


_FROZEN_IMPORT = """
import gc, sys
from mpcsmc_cli.exec.background import import_frozen
assert "xml.dom.minidom" not in sys.modules
gc.unfreeze()
{disable}
enabled = gc.isenabled()
(mod,) = import_frozen("xml.dom.minidom")
assert mod is sys.modules["xml.dom.minidom"] and hasattr(mod, "parseString")
assert gc.isenabled() == enabled, "the collector's state is restored"
frozen = gc.get_freeze_count()
assert frozen > 1000, frozen
keep = [[i] for i in range(5000)]  # made after: not frozen by a second call that imports nothing
assert import_frozen("xml.dom.minidom")[0] is mod and gc.get_freeze_count() == frozen
print("ok")
"""


@pytest.mark.parametrize("disable", ["", "gc.disable()"])
def test_import_frozen_imports_once_freezes_once_and_restores_the_collector(disable):
    out = subprocess.run([sys.executable, "-c", _FROZEN_IMPORT.format(disable=disable)], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
