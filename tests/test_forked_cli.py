"""The suite's forked CLI runs (tests/forked_cli.py) give what a fresh ``python -m mpcsmc_cli`` gives.

Each command below is run both ways, a real interpreter and a process forked from
the warm server, and must give the same exit code, stdout and stderr: usage
errors, bad input (exit 2), a table, JSON, and a written output folder.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from forked_cli import run_mpcsmc  # noqa: E402

COMMANDS = [
    ["--help"],
    ["simulate", "--nosuch-option"],
    ["simulate", "nosuch.toml"],
    ["compare", "paper", "--set", "plant.J=nan"],
    ["scenario", "show", "paper"],
    ["scenario", "schema"],
    ["simulate", "paper", "-c", "pid", "--set", "simulation.T=0.05", "--json"],
]


@pytest.mark.parametrize("args", COMMANDS, ids=lambda a: " ".join(a)[:40])
def test_a_forked_run_equals_a_fresh_interpreter(args, tmp_path):
    real = subprocess.run([sys.executable, "-m", "mpcsmc_cli", *args], cwd=tmp_path, capture_output=True, text=True,
                          timeout=300)
    forked = run_mpcsmc(args, cwd=tmp_path, timeout=300)
    assert forked.returncode == real.returncode, (forked.stderr, real.stderr)
    if "--json" in args:  # the closed loop's measured solve times differ from run to run
        import json

        a, b = json.loads(forked.stdout), json.loads(real.stdout)
        assert a["metrics"] == b["metrics"] and a.keys() == b.keys()
    else:
        assert forked.stdout == real.stdout
    assert forked.stderr == real.stderr


def test_a_forked_run_writes_its_folder_where_it_was_asked(tmp_path):
    proc = run_mpcsmc(["simulate", "paper", "-c", "pid", "--set", "simulation.T=0.05", "--out", "sub/run"],
                      cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "sub" / "run" / "trajectory.csv").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sub"]
