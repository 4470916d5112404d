"""Bounded and recorded work (issue 24, class 5): every --out checked before the first run, the nmpc's
size checked before anything is allocated, every failed solve recorded with its reason."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from forked_cli import run_mpcsmc  # noqa: E402  (a run forked from a warm process: the libraries imported once)

ROOT = Path(__file__).resolve().parents[1]
# work that takes minutes if it runs (10^5 samples of the hybrid, or of every tune evaluation):
# a --out refused after the work would hit the 60 s timeout
LONG = ["--set", "simulation.T=1000"]
COMMANDS = {
    "simulate": ["simulate", "paper", "-c", "hybrid", *LONG],
    "compare": ["compare", "paper", "--seeds", "2", "--no-bound", "--controllers", "hybrid", *LONG],
    "robust": ["robust", "servo-uncertain", "--samples", "8", *LONG],
    "tune": ["tune", "paper", "-c", "pid", "--budget", "10", *LONG],
    "report": ["report", "paper", "--controllers", "hybrid", "--seeds", "1", "--no-bound", "--no-pdf", *LONG],
}


def run(args, timeout=60):
    return run_mpcsmc(args, timeout=timeout, env={**os.environ, "PYTHONPATH": str(ROOT)}, cwd=ROOT / "tests")


def test_every_command_with_out_is_listed():
    import typer.main

    from mpcsmc_cli.cli import app

    group = typer.main.get_command(app)
    with_out = {name for name, cmd in group.commands.items()
                if any("--out" in getattr(p, "opts", []) for p in cmd.params)}
    assert set(COMMANDS) <= with_out, with_out


@pytest.mark.parametrize("command,where", [(c, "under-file-deeper") for c in sorted(COMMANDS)]
                         + [("tune", "under-file")])  # tune's file output: the case
def test_out_under_a_regular_file_fails_before_the_work(command, where, tmp_path):
    (tmp_path / "file").write_text("a user's file\n")
    out = tmp_path / "file" / ("x" if where == "under-file" else "sub/x")
    proc = run([*COMMANDS[command], "--out", str(out)])
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and str(out) in lines[0], proc.stderr
    assert (tmp_path / "file").read_text() == "a user's file\n"


def test_nmpc_moves_is_the_count_of_block_lengths():
    from mpcsmc_cli.controllers.nmpc import block_lengths
    from mpcsmc_cli.scenario import nmpc_moves

    cases = [((1, 1, 2, 2, 4), 5), ((1, 1, 2, 2, 4), 6), ((1, 1, 2, 2, 4), 10), ((1, 1, 2, 2, 4), 11),
             ((1, 1, 2, 2, 4), 100), ((3,), 1), ((3,), 3), ((3,), 4), ((1,) * 1000, 700), ((5, 5), 10)]
    for blocks, H in cases:
        assert nmpc_moves(blocks, H) == len(block_lengths(blocks, H)), (blocks, H)


def test_an_oversized_nmpc_is_refused_before_anything_is_allocated():
    blocks = "[" + ",".join(["1"] * 1000) + "]"  # 700 one-sample moves over the default 7 s horizon
    proc = run(["simulate", "paper", "-c", "nmpc", "--set", f"nmpc.blocks={blocks}"], timeout=30)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "nmpc.blocks" in lines[0] and "700 moves" in lines[0], \
        proc.stderr
    from mpcsmc_cli.scenario import MAX_NMPC_MOVES, MEMORY_BUDGET_BYTES, load_scenario, nmpc_bytes

    # the largest plan the loader accepts (the horizon's 10^5 samples, MAX_NMPC_MOVES moves) fits the budget
    assert nmpc_bytes(100_000, MAX_NMPC_MOVES) <= MEMORY_BUDGET_BYTES
    load_scenario("paper", ["nmpc.blocks=[" + ",".join(["1"] * (MAX_NMPC_MOVES - 1)) + "]"])  # 400 moves: accepted
    load_scenario("paper")  # the default nmpc


def test_every_failed_nmpc_solve_is_recorded_with_its_reason():
    # Q = 1e15 against R = 1e-6: Clarabel cannot solve the CVXPY problem on any of the 5 samples
    proc = run(["simulate", "paper", "-c", "nmpc", "--set", "simulation.T=0.05", "--set", "nmpc.Q=1e15",
                "--set", 'nmpc.solver="cvxpy"', "--json"])
    assert proc.returncode == 0, proc.stderr
    payload = json.loads(proc.stdout)
    failures = payload["solver_failures"]
    assert failures and all(name and n > 0 for name, n in failures.items()), failures
    assert sum(failures.values()) == payload["metrics"]["mpc_fallbacks"] == 5
    for name, n in failures.items():
        assert f"{name} x {n}" in proc.stderr, proc.stderr
