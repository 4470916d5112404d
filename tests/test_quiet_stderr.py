"""Nothing raw reaches stderr (issue 24, class 7): numpy's overflow warnings of a diverging loop,
integers beyond Python's int-string limit, loadtxt's empty-file warning."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# forward Euler with Ts = 0.01 s and L/R = 1e-5 s: |1 - Ts R/L| = 999 per sample, the loop overflows within
# 0.6 s; the bound 1e300 lets the states reach the range where the controllers' arithmetic overflows
DIVERGING = ["simulation.T=0.6", "plant.L=1e-5", "simulation.divergence_bound=1e300"]


def run(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "mpcsmc_cli", *args], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT)}, timeout=120, cwd=cwd or ROOT / "tests")


@pytest.fixture(scope="module")
def diverging():
    from mpcsmc_cli.scenario import load_scenario

    return load_scenario("paper", DIVERGING)


@pytest.mark.parametrize("controller", ["hybrid", "smc", "nmpc"])
def test_a_diverging_run_raises_no_floating_point_warning(diverging, controller):
    from mpcsmc_cli.simulation import simulate, simulate_batch

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any warning is an exception here
        one = simulate(diverging, controller)
        batch = simulate_batch(diverging, controller, seeds=[0, 1]) if controller != "nmpc" else [one]
    assert one.status != "ok" and all(r.status != "ok" for r in batch)
    if controller == "nmpc":  # its runs step one by one in Python floats: nothing numpy could warn about
        return
    # the same batch without the guard warns: the test can fail (simulate is simulate_batch's batch of one)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        simulate_batch.__wrapped__(diverging, controller, seeds=[0, 1])
    assert any(issubclass(w.category, RuntimeWarning) for w in caught)


def test_the_cli_prints_only_its_own_lines_for_a_diverging_run():
    proc = run("simulate", "paper", "-c", "hybrid", *sum((["--set", s] for s in DIVERGING), []), "--json")
    assert proc.returncode == 3, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert lines and all(ln.startswith("mpcsmc: ") for ln in lines), lines


def test_an_integer_beyond_the_int_string_limit_is_a_one_line_input_error(tmp_path):
    digits = "1" * 5000  # Python refuses int() of more than 4300 digits (sys.get_int_max_str_digits)
    path = tmp_path / "huge.toml"
    path.write_text(f"[plant]\nJ = 0.01\nK = {digits}\n", encoding="utf-8")
    proc = run("simulate", str(path))
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("mpcsmc: error: "), proc.stderr
    assert "internal error" not in lines[0] and "thousands of digits" in lines[0] and "line 3: K" in lines[0], lines
    from mpcsmc_cli.errors import InputError
    from mpcsmc_cli.scenario import load_scenario

    for overrides in ([f"mpc.Np={digits}"], [f"uncertainty.K=[{digits}, 0.1]"]):
        with pytest.raises(InputError, match="thousands of digits") as info:
            load_scenario("servo-uncertain", overrides)
        assert info.value.source == "--set" and "\n" not in info.value.one_line()


def test_a_header_only_trajectory_raises_no_loadtxt_warning(tmp_path):
    import numpy as np

    from mpcsmc_cli.results import _read_trajectory

    path = tmp_path / "trajectory.csv"
    path.write_text("t,r,theta\n", encoding="utf-8")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cols = _read_trajectory(path, ["t", "r", "theta"])
    assert all(np.asarray(cols[c]).size == 0 for c in ("t", "r", "theta"))
    with pytest.warns(UserWarning):  # numpy's own call warns: the test can fail
        np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


@pytest.fixture(scope="module")
def saved_run(tmp_path_factory):
    saved = tmp_path_factory.mktemp("saved") / "run"
    proc = run("simulate", "paper", "-c", "pid", "--set", "simulation.T=0.2", "--out", str(saved))
    assert proc.returncode == 0, proc.stderr
    return saved


@pytest.mark.parametrize("make_link", [
    lambda d: (d / "loop").symlink_to("loop"),  # x -> x
    lambda d: ((d / "a").symlink_to("b"), (d / "b").symlink_to("a")),  # a -> b -> a
    lambda d: (d / "up").symlink_to(".."),  # a folder that contains the link: copytree would never end
], ids=["self", "pair", "ancestor"])
def test_a_symlink_loop_under_report_from_is_one_line(tmp_path, make_link, saved_run):
    import shutil

    saved = tmp_path / "run"
    shutil.copytree(saved_run, saved)
    make_link(saved)
    proc = run("report", "--from", str(saved), "--out", str(tmp_path / "rep"), "--no-pdf")
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "symbolic link" in lines[0], proc.stderr
    assert not (tmp_path / "rep").exists() and sorted(p.name for p in tmp_path.iterdir()) == ["run"]


def test_a_library_warning_reaches_the_user_as_one_tool_line():
    """A warning no filter silences (here scipy.signal's BadCoefficients, which a transfer function of a
    badly scaled loop raises) is printed by the entry point as one 'mpcsmc: warning:' line naming its
    category and library, not as Python's two-line 'file:line: Category: message' plus the source line."""
    code = ("import sys, warnings; from mpcsmc_cli.numerics import install_warning_policy; "
            "install_warning_policy(); from scipy.signal import BadCoefficients; "
            "import scipy.signal._filter_design as m; "
            "warnings.warn_explicit('Badly conditioned filter coefficients (numerator): the results may be meaningless', "
            "BadCoefficients, m.__file__, 1233)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    lines = proc.stderr.splitlines()
    assert proc.returncode == 0 and len(lines) == 1, proc.stderr
    assert lines[0] == ("mpcsmc: warning: Badly conditioned filter coefficients (numerator): the results may be "
                        "meaningless (BadCoefficients from scipy)"), lines
