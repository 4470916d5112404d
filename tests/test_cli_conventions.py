"""CLI conventions (issue 24, class 8): --version, -h, scenario list, help from the bundled scenarios,
tables that wrap instead of cutting words, a plain-text schema, distinct exit codes."""

from __future__ import annotations

import io
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from forked_cli import run_mpcsmc  # noqa: E402  (a run forked from a warm process: the libraries imported once)

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = sorted(p.stem for p in (ROOT / "scenarios").glob("*.toml"))


def run(*args, env=None, timeout=120):
    full = {**os.environ, "PYTHONPATH": str(ROOT), **(env or {})}
    return run_mpcsmc(args, env=full, timeout=timeout, cwd=ROOT / "tests")


def test_version_is_the_package_metadata_or_the_module_version():
    from importlib.metadata import PackageNotFoundError, version

    import mpcsmc_cli

    try:
        expected = version("mpcsmc")
    except PackageNotFoundError:
        expected = mpcsmc_cli.__version__
    proc = run("--version")
    assert proc.returncode == 0 and proc.stdout == f"mpcsmc {expected}\n" and proc.stderr == "", proc


def _commands():
    from mpcsmc_cli.cli import app
    import typer.main

    group = typer.main.get_command(app)
    paths = []
    for name, cmd in group.commands.items():
        paths.append([name])
        for sub in getattr(cmd, "commands", {}) or {}:
            paths.append([name, sub])
    return paths


def test_dash_h_is_help_on_every_command():
    from typer.testing import CliRunner

    from mpcsmc_cli.cli import app

    paths = _commands()
    assert ["scenario", "list"] in paths and ["simulate"] in paths
    runner = CliRunner()
    for path in [[]] + paths:
        short, long = runner.invoke(app, [*path, "-h"]), runner.invoke(app, [*path, "--help"])
        assert short.exit_code == 0 and short.output == long.output and "Usage:" in short.output, (path, short.output)
    assert run("simulate", "-h").returncode == 0  # and through the real entry point


def test_scenario_list_names_every_bundled_scenario_with_its_description():
    proc = run("scenario", "list", env={"COLUMNS": "200"})
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert [ln.split()[0] for ln in lines] == SCENARIOS
    for name, line in zip(SCENARIOS, lines):
        desc = tomllib.loads((ROOT / "scenarios" / f"{name}.toml").read_text())["description"]
        assert " ".join(line.split()[1:]) == " ".join(desc.split())
    js = run("scenario", "list", "--json")
    import json

    assert [s["name"] for s in json.loads(js.stdout)["scenarios"]] == SCENARIOS


def test_help_names_the_bundled_scenarios_from_the_folder():
    text = " ".join(run("simulate", "--help").stdout.split()).replace("- ", "-")  # click wraps at hyphens
    for name in SCENARIOS:
        assert name in text, name
    from mpcsmc_cli.cli.common import scenario_help

    assert all(name in scenario_help() for name in SCENARIOS)


def test_schema_text_is_plain_and_never_splits_a_key():
    from mpcsmc_cli.schema import scenario_schema

    proc = run("scenario", "schema", env={"COLUMNS": "60"})
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert "``" not in out and not re.search(r":[a-z]+:`", out) and "┃" not in out
    starts = {ln.strip() for ln in out.splitlines() if ln.startswith("  ") and not ln.startswith("   ")}
    for name, sec in scenario_schema()["sections"].items():
        assert any(ln.startswith(f"[{name}]") for ln in out.splitlines()), name
        for key in sec["keys"]:
            assert key in starts, (name, key)  # the whole key name on its own line
    assert all(len(ln) <= 60 or " " not in ln.strip() for ln in out.splitlines())


def test_a_table_keeps_whole_words_at_80_columns():
    from rich.console import Console

    from mpcsmc_cli.cli.tables import Table

    # eight columns of words up to 9 characters: 8 x 9 + 7 rules = 79 fit in 80 columns side by side
    words = ["UNSTABLE", "simulated", "INFEASIBLE"[:9], "crossover", "stable", "margin", "(0.593)", "k_max"]
    t = Table(title="t")
    for i in range(8):
        t.add_column(f"col {i} [dB]")
    for _ in range(3):
        t.add_row(*[f"{w} {w}" for w in (words * 2)[:8]])
    buf = io.StringIO()
    Console(file=buf, width=80).print(t)
    text = buf.getvalue()
    assert "…" not in text and max(len(ln) for ln in text.splitlines()) <= 80
    for w in words:
        assert w in text, w  # not folded to UNSTA / BLE
    # rich's own table cuts the same words: the test can fail
    from rich.table import Table as RichTable

    r = RichTable(title="t")
    for i in range(8):
        r.add_column(f"col {i} [dB]")
    r.add_row(*[f"{w} {w}" for w in (words * 2)[:8]])
    buf = io.StringIO()
    Console(file=buf, width=80).print(r)
    assert "…" in buf.getvalue()


def test_piped_analyze_at_80_columns_cuts_no_cell():
    proc = run("analyze", "paper", "--no-bound", "--no-sim", env={"COLUMNS": "80"})
    assert proc.returncode == 1, proc.stderr  # the paper's SMC at k_max fails a check: the gate's code
    assert "…" not in proc.stdout and "UNSTABLE" in proc.stdout and "INFEASIBLE" in proc.stdout
    assert max(len(ln) for ln in proc.stdout.splitlines()) <= 80


def test_exit_codes_are_distinct_and_documented():
    from mpcsmc_cli import errors

    codes = [errors.EXIT_OK, errors.EXIT_GATE, errors.EXIT_INPUT, errors.EXIT_DIVERGED, errors.EXIT_ENVIRONMENT,
             errors.EXIT_INTERNAL, errors.EXIT_INTERRUPT]
    assert len(set(codes)) == len(codes)
    top = " ".join(run("--help", env={"COLUMNS": "300"}).stdout.split())
    for code in codes[1:]:
        assert f"{code} " in top and f" {code} " in " " + errors.__doc__.replace("\n", " "), code
    # each code from a real run
    assert run("simulate", "no-such-scenario").returncode == errors.EXIT_INPUT
    diverged = run("simulate", "paper", "-c", "pid", "--set", "simulation.T=0.5", "--set",
                   "simulation.divergence_bound=1")
    assert diverged.returncode == errors.EXIT_DIVERGED, diverged.stderr
    if Path("/dev/full").exists():  # a full disk on stdout: the environment, not the input
        with open("/dev/full", "w") as full:
            env_fail = subprocess.run([sys.executable, "-m", "mpcsmc_cli", "simulate", "paper", "-c", "pid", "--set",
                                       "simulation.T=0.1", "--json"], stdout=full, stderr=subprocess.PIPE, text=True,
                                      env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120)
        assert env_fail.returncode == errors.EXIT_ENVIRONMENT, env_fail.stderr


def test_help_imports_nothing_heavy():
    code = ("import sys; import mpcsmc_cli.cli; "
            "print(sorted(m for m in ('numpy', 'scipy', 'cvxpy', 'dask', 'matplotlib') if m in sys.modules))")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.stdout.strip() == "[]", proc
