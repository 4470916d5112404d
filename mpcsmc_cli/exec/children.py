"""The child processes of this process: found, and stopped so that none outlives an interrupt."""

from __future__ import annotations

import contextlib
import os
import sys


def stop_child_processes(timeout: float = 3.0) -> None:
    """Terminate (then kill) the multiprocessing children of this process: no worker outlives an interrupt."""
    import multiprocessing  # (already loaded wherever there are such children; ``--help`` need not load it)

    children = multiprocessing.active_children()
    for p in children:
        with contextlib.suppress(Exception):
            p.terminate()
    for p in children:
        with contextlib.suppress(Exception):
            p.join(timeout)
            if p.is_alive():
                p.kill()
                p.join(1.0)


def child_pids() -> list[int]:
    """This process's children in its own process group (pool workers; not a detached process),
    read from ``/proc`` and from multiprocessing's own list. Imports nothing (called from a thread
    that must not take an import lock)."""
    me, group, pids = os.getpid(), os.getpgid(0), []
    try:
        entries = os.listdir("/proc")
    except OSError:
        entries = []
    for name in entries:
        if not name.isdigit():
            continue
        try:
            with open(f"/proc/{name}/stat", "rb") as fh:
                fields = fh.read().rsplit(b")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if int(fields[1]) == me and int(fields[2]) == group:
            pids.append(int(name))
    mp = sys.modules.get("multiprocessing.process")
    for proc in list(getattr(mp, "_children", ())):
        pid = getattr(proc, "pid", None)
        if pid and pid not in pids:
            pids.append(pid)
    return pids


__all__ = ["child_pids", "stop_child_processes"]
