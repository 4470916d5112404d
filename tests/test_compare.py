"""Tests of ``mpcsmc compare`` and :mod:`mpcsmc_cli.comparison`.

Short runs (``simulation.T`` = 1 or 2 s, 2-3 seeds) unless the paper's full
10 s setup is the point of the test. Expected numbers come from the paper, a
table of Student's t, or an independent computation inside the test.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np
import pytest

from mpcsmc_cli import comparison as cmp
from mpcsmc_cli import stats
from mpcsmc_cli.cli.options import seeds_from_options
from mpcsmc_cli.analysis.records import Analysis
from mpcsmc_cli.results import save_comparison
from mpcsmc_cli.studies.compare import load_comparison
from mpcsmc_cli.exec.tasks import check_jobs
from mpcsmc_cli.metrics import TRACKING_METRICS
from mpcsmc_cli.errors import InputError
from mpcsmc_cli.scenario import load_scenario
from mpcsmc_cli.simulation import simulate
from forked_cli import run_mpcsmc  # noqa: E402

SHORT = ["simulation.T=1"]


def short_paper(T: float = 1.0):
    return load_scenario("paper", [f"simulation.T={T:g}"])


@pytest.fixture(scope="module")
def small():
    """hybrid, pid, open-loop on the paper, T = 1 s, seeds 0..2, serial; no bound."""
    sc = short_paper(1.0)
    payload = cmp.run_comparison(sc, ["hybrid", "pid"], "pid", 3, jobs=1, overrides=SHORT, with_bound=False)
    return sc, payload


# ---------------------------------------------------------------------------
# statistics
# ---------------------------------------------------------------------------


def test_mean_ci95_matches_student_t_table():
    # t_{0.975, 3} = 3.182446 (standard table of Student's t); sd of 1,2,3,4 = sqrt(5/3)
    out = stats.mean_ci95([1.0, 2.0, 3.0, 4.0])
    half = 3.182446 * math.sqrt(5.0 / 3.0) / 2.0
    assert out["mean"] == pytest.approx(2.5, abs=1e-15)
    assert out["ci95"] == pytest.approx([2.5 - half, 2.5 + half], rel=1e-6)
    assert out["values"] == [1.0, 2.0, 3.0, 4.0]


def test_mean_ci95_one_seed_undefined_and_missing_value():
    assert stats.mean_ci95([3.0]) == {"mean": 3.0, "ci95": None, "values": [3.0]}
    out = stats.mean_ci95([1.0, None, float("nan")])
    assert out["mean"] is None and out["ci95"] is None and out["values"] == [1.0, None, None]


def test_paired_relative_ci_is_the_t_interval_of_the_differences_over_the_baseline_mean():
    x, b = [9.0, 11.0, 13.0], [10.0, 10.0, 12.0]
    d = np.array(x) - np.array(b)  # -1, 1, 1
    half = 4.302653 * np.std(d, ddof=1) / math.sqrt(3)  # t_{0.975, 2} = 4.302653 (table)
    scale = 100.0 / np.mean(b)
    ci = stats.paired_relative_ci95(x, b)
    assert ci == pytest.approx([scale * (d.mean() - half), scale * (d.mean() + half)], rel=1e-6)
    # centred on the relative change of the means
    rel = stats.relative_change(np.mean(x), np.mean(b))
    assert 0.5 * (ci[0] + ci[1]) == pytest.approx(rel, rel=1e-12)
    assert stats.paired_relative_ci95([1.0], [2.0]) is None
    assert stats.paired_relative_ci95([1.0, 2.0], [0.0, 0.0]) is None


def test_relative_change_definition():
    assert stats.relative_change(50.0, 200.0) == pytest.approx(-75.0)  # 100 (50 - 200)/200
    assert stats.relative_change(1.0, 0.0) is None
    assert stats.relative_change(None, 1.0) is None


# ---------------------------------------------------------------------------
# inputs
# ---------------------------------------------------------------------------


def test_controllers_baseline_and_open_loop_added_in_order():
    assert cmp.resolve_controllers(["hybrid", "hybrid"], "pid") == ["hybrid", "pid", "open-loop"]
    assert cmp.resolve_controllers(["open-loop", "smc"], "smc") == ["open-loop", "smc"]
    with pytest.raises(InputError, match="--controllers.*hybird.*did you mean 'hybrid'"):
        cmp.resolve_controllers(["hybird"], "pid")
    with pytest.raises(InputError, match="--baseline"):
        cmp.resolve_controllers(["hybrid"], "lqr")


def test_seed_options():
    assert seeds_from_options(3, None) == [0, 1, 2]
    assert seeds_from_options(None, " 7, 2,5") == [7, 2, 5]
    assert seeds_from_options(None, None, default=4) == [0, 1, 2, 3]
    for bad in ("1,1", "1,-2", "1,x", "1,,2"):
        with pytest.raises(InputError):
            seeds_from_options(None, bad)
    with pytest.raises(InputError, match="not both"):
        seeds_from_options(2, "1,2")
    with pytest.raises(InputError, match=">= 1"):
        seeds_from_options(0, None)
    with pytest.raises(InputError):
        check_jobs(0)


# ---------------------------------------------------------------------------
# the comparison
# ---------------------------------------------------------------------------


def test_rows_are_the_independent_runs_per_seed(small):
    sc, payload = small
    assert [r["controller"] for r in payload.to_json()["rows"]] == ["hybrid", "pid", "open-loop"]
    assert payload.to_json()["seeds"] == [0, 1, 2]
    for row in payload.to_json()["rows"]:
        for name in ("ISE", "IAE", "ITAE", "peak_abs_e", "int_u2", "TV_u", "peak_abs_u", "mpc_fallbacks"):
            # independent: a fresh simulate() per seed, and the mean / t-interval from numpy
            vals = [simulate(sc, row["controller"], seed=s).metrics[name] for s in (0, 1, 2)]
            m = row["metrics"][name]
            assert m["values"] == vals
            assert m["mean"] == pytest.approx(np.mean(vals), rel=1e-12, abs=1e-12)
            half = 4.302653 * np.std(vals, ddof=1) / math.sqrt(3)  # t_{0.975, 2} (table)
            assert m["ci95"] == pytest.approx([np.mean(vals) - half, np.mean(vals) + half], rel=1e-6, abs=1e-9)


def test_same_disturbance_for_every_controller_per_seed(small):
    _, payload = small
    res = payload.runs
    for i in range(3):
        d_h, d_p, d_o = (res[c][i].trajectory["d"] for c in ("hybrid", "pid", "open-loop"))
        assert np.array_equal(d_h, d_p) and np.array_equal(d_h, d_o)
    assert not np.array_equal(res["pid"][0].trajectory["d"], res["pid"][1].trajectory["d"])


def test_relative_agrees_with_the_means_and_paired_ci_contains_it(small):
    _, payload = small
    means = {r["controller"]: {k: v["mean"] for k, v in r["metrics"].items()} for r in payload.to_json()["rows"]}
    for c, rel in payload.to_json()["relative"].items():
        for name in ("ISE", "IAE", "ITAE", "int_u2"):
            if c == "open-loop" and name == "int_u2":
                continue  # the unpowered motor's effort: not meaningful (checked below)
            expected = 100.0 * (means[c][name] - means["pid"][name]) / means["pid"][name]
            assert rel[name] == pytest.approx(expected, rel=1e-12, abs=1e-12)
            ci = payload.to_json()["relative_ci95"][c][name]
            assert ci[0] <= rel[name] + 1e-9 and rel[name] <= ci[1] + 1e-9
    assert payload.to_json()["relative"]["pid"]["ISE"] == 0.0
    # open-loop spends no voltage by construction: its effort change (-100 %) is not meaningful (null)
    assert payload.to_json()["relative"]["open-loop"]["int_u2"] is None
    assert payload.to_json()["relative_ci95"]["open-loop"]["int_u2"] is None


def test_winners_and_open_loop_flags_follow_the_means(small):
    _, payload = small
    means = {r["controller"]: {k: v["mean"] for k, v in r["metrics"].items()} for r in payload.to_json()["rows"]}
    values = {r["controller"]: {k: v["values"] for k, v in r["metrics"].items()} for r in payload.to_json()["rows"]}
    from scipy.stats import t as student

    def clearly_lower(a, b):  # the paired 95 % Student-t interval of a − b (3 seeds) lies below 0
        d = np.asarray(a) - np.asarray(b)
        return d.mean() + student.ppf(0.975, len(d) - 1) * d.std(ddof=1) / np.sqrt(len(d)) < 0

    for name in cmp.LOWER_IS_BETTER:
        pool = list(means) if name in TRACKING_METRICS else ["hybrid", "pid"]
        best = min(pool, key=lambda c: means[c][name])
        clear = all(clearly_lower(values[best][name], values[c][name]) for c in pool if c != best)
        assert payload.to_json()["winners"][name] == ([best] if clear else []), name
    assert "k_final" not in payload.to_json()["winners"]
    flagged = {(f["controller"], f["metric"]) for f in payload.to_json()["flags"] if f["kind"] == "worse_than_open_loop"}
    expected = {(c, n) for c in ("hybrid", "pid") for n in TRACKING_METRICS
                if means[c][n] > means["open-loop"][n]}
    assert flagged == expected


def test_parallel_equals_serial(small):
    sc, serial = small
    parallel = cmp.run_comparison(sc, ["hybrid", "pid"], "pid", 3, jobs=2, overrides=SHORT, with_bound=False)
    assert parallel == serial and parallel.to_json() == serial.to_json()
    for c in serial.runs:
        for a, b in zip(serial.runs[c], parallel.runs[c]):
            # every column but solve_s (wall time of each MPC solve)
            for k in a.trajectory:
                if k != "solve_s":
                    assert np.array_equal(a.trajectory[k], b.trajectory[k], equal_nan=True), (c, k)


def test_progress_reports_every_run():
    seen = []
    cmp.run_comparison(short_paper(0.5), ["pid"], "pid", [4, 9], jobs=2, with_bound=False,
                       progress=lambda done, total: seen.append((done, total)))
    assert seen[0] == (0, 4) and seen[-1] == (4, 4)  # pid and open-loop x 2 seeds
    assert [d for d, _ in seen] == sorted(d for d, _ in seen)


def test_diverged_run_gives_null_mean_and_a_flag():
    sc = load_scenario("paper", ["simulation.T=1", "simulation.divergence_bound=2"])
    # PID drives the current past 2 A (u = 24 V over R = 1 ohm) within 1 s; open-loop stays put
    payload = cmp.run_comparison(sc, ["pid"], "pid", 2, jobs=1, with_bound=False)
    pid = payload.to_json()["rows"][0]
    assert pid["diverged_seeds"] == [0, 1] and pid["metrics"]["ISE"]["mean"] is None
    assert {f["seed"] for f in payload.to_json()["flags"] if f["kind"] == "diverged"} == {0, 1}


# ---------------------------------------------------------------------------
# the bound
# ---------------------------------------------------------------------------


def test_bound_ratio_with_a_stand_in_analysis_module(monkeypatch):
    fake = types.ModuleType("mpcsmc_cli.analysis")
    fake.compute_bound = lambda scenario: ({"ISE": 2.0, "IAE": 4.0, "ITAE": 8.0, "iterations": 3,
                                            "final_change": 0.0, "t": [0.0], "theta": [0.0], "u": [0.0]}, "")
    monkeypatch.setitem(sys.modules, "mpcsmc_cli.analysis", fake)
    payload = cmp.run_comparison(short_paper(0.5), ["pid"], "pid", 2, jobs=1)
    for row in payload.to_json()["rows"]:
        c = row["controller"]
        for name, b in (("ISE", 2.0), ("IAE", 4.0), ("ITAE", 8.0)):
            assert payload.to_json()["bound_ratio"][c][name] == pytest.approx(row["metrics"][name]["mean"] / b, rel=1e-12)
    assert payload.to_json()["bound"] == {"ISE": 2.0, "IAE": 4.0, "ITAE": 8.0, "iterations": 3, "final_change": 0.0}
    assert payload.to_json()["bound_note"] == ""


def test_failed_bound_leaves_bound_null_with_the_reason(monkeypatch):
    import mpcsmc_cli.analysis as analysis

    def broken(scenario, progress):
        raise RuntimeError("solver gave up")

    monkeypatch.setattr(analysis, "_bound", broken)  # the one bound entry point, compute_bound, says why
    payload = cmp.run_comparison(short_paper(0.5), ["pid"], "pid", 1, jobs=1)
    assert payload.to_json()["bound_ratio"] is None and payload.to_json()["bound"] is None
    assert payload.to_json()["bound_note"] == "preview-optimal bound failed: RuntimeError: solver gave up"
    skipped = cmp.run_comparison(short_paper(0.5), ["pid"], "pid", 1, jobs=1, with_bound=False)
    assert skipped.to_json()["bound_ratio"] is None and "skipped" in skipped.to_json()["bound_note"]


def test_the_real_bound_in_a_worker_is_the_direct_one():
    from mpcsmc_cli.analysis import preview_optimal_bound

    sc = short_paper(1.0)
    payload = cmp.run_comparison(sc, ["pid"], "pid", 2, jobs=2)  # the bound runs in a worker
    assert payload.to_json()["bound"] is not None, payload.to_json()["bound_note"]
    direct = preview_optimal_bound(sc)  # independent call in this process
    for name in ("ISE", "IAE", "ITAE"):
        assert payload.to_json()["bound"][name] == pytest.approx(direct[name], rel=1e-9)
    for row in payload.to_json()["rows"]:
        ratio = payload.to_json()["bound_ratio"][row["controller"]]["ISE"]
        assert ratio == pytest.approx(row["metrics"]["ISE"]["mean"] / direct["ISE"], rel=1e-9)
    assert "t" not in payload.to_json()["bound"]  # the trajectory is not part of the payload


# ---------------------------------------------------------------------------
# the paper's table
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def paper_full():
    """The paper's exact setup (10 s), hybrid and PID, 2 seeds."""
    return cmp.run_comparison(load_scenario("paper"), ["hybrid", "pid"], "pid", 2, jobs=2, with_bound=False).to_json()


def test_paper_figures_and_their_internal_consistency(paper_full):
    paper = paper_full["paper"]
    assert paper["comparable"] is True and paper["differences"] == []
    by = {e["quantity"]: e for e in paper["entries"]}
    # the paper's figures (results section)
    assert [by[f"hybrid {n}"]["paper"] for n in ("ISE", "IAE", "ITAE")] == [806.68, 82.61, 390.40]
    assert [by[f"pid {n}"]["paper"] for n in ("ISE", "IAE", "ITAE")] == [1450.0, 125.0, 680.0]
    implied = {"ISE": 1 - 806.68 / 1450, "IAE": 1 - 82.61 / 125, "ITAE": 1 - 390.40 / 680}  # from the paper's values
    for name, reported in (("ISE", 44.4), ("IAE", 33.9), ("ITAE", 42.6)):
        e = by[f"{name} reduction hybrid vs PID [%]"]
        assert e["paper"] == reported
        assert e["implied_by_paper"] == pytest.approx(100 * implied[name], rel=1e-12)
        assert e["paper_consistent"] == (abs(100 * implied[name] - reported) <= 0.1)
    assert paper["paper_consistent"] is True  # 44.37, 33.91, 42.59: consistent within rounding


def test_paper_entries_follow_the_stated_tolerances(paper_full):
    means = {r["controller"]: r["metrics"] for r in paper_full["rows"]}
    for e in paper_full["paper"]["entries"]:
        if e["kind"] == "value":
            ours = means[e["controller"]][e["metric"]]["mean"]
            assert e["ours"] == ours
            assert e["reproduced"] == (abs(ours - e["paper"]) <= 0.10 * e["paper"])
        else:
            h, p = means["hybrid"][e["metric"]]["mean"], means["pid"][e["metric"]]["mean"]
            assert e["ours"] == pytest.approx(100 * (1 - h / p), rel=1e-12)
            assert e["reproduced"] == (abs(e["ours"] - e["paper"]) <= 5.0)
        assert e["reproduced"] or "actuator authority" in e["reason"]


def test_authority_and_open_loop_reason_on_the_paper_plant(paper_full):
    auth = paper_full["paper"]["authority"]
    assert auth["stall_torque"] == pytest.approx(0.01 * 24 / 1.0)  # K u_max / R of the paper
    assert auth["reference_peak_speed"] == pytest.approx(10 * 0.5 + 5 * 1.2, rel=1e-3)  # max |r'| at t = 0
    assert auth["sufficient"] is False
    ol = paper_full["paper"]["open_loop"]
    ol_mean = [r for r in paper_full["rows"] if r["controller"] == "open-loop"][0]["metrics"]["ISE"]["mean"]
    assert ol["ISE"]["mean"] == ol_mean
    assert ol["ISE"]["vs_paper_hybrid_percent"] == pytest.approx(100 * (ol_mean - 806.68) / 806.68)
    assert any("Actuator authority" in n for n in paper_full["paper"]["notes"])


def test_authority_scenario_is_sufficient_and_gets_no_paper_table():
    sc = load_scenario("authority")
    assert cmp.authority_summary(sc)["sufficient"] is True  # K = 0.5: stall torque 12 N m
    payload = cmp.run_comparison(load_scenario("authority", SHORT), ["pid"], "pid", 1, jobs=1, with_bound=False)
    assert payload.to_json()["paper"] is None


def test_modified_paper_scenario_is_not_marked(small):
    paper = small[1].to_json()["paper"]
    assert paper["comparable"] is False and paper["differences"] == ["simulation.T = 1.0"]
    assert all(e["reproduced"] is None for e in paper["entries"])


# ---------------------------------------------------------------------------
# save / load
# ---------------------------------------------------------------------------


def test_save_and_load_round_trip(small, tmp_path):
    _, payload = small
    dest = tmp_path / "cmp"
    save_comparison(payload, payload.runs, dest, analysis=Analysis())
    assert (dest / "comparison.json").is_file() and (dest / "scenario.toml").is_file()
    assert Analysis.from_json(json.loads((dest / "analysis.json").read_text())) == Analysis()
    for c in ("hybrid", "pid", "open-loop"):
        for s in (0, 1, 2):
            assert (dest / "runs" / c / f"seed-{s}" / "trajectory.csv").is_file()
    loaded, results, analysis = load_comparison(dest)
    assert loaded == payload and loaded.to_json() == payload.to_json()
    assert analysis == Analysis()
    for c, runs in results.items():
        for a, b in zip(runs, payload.runs[c]):
            assert a.seed == b.seed and a.metrics == pytest.approx(b.metrics, nan_ok=True)
            assert np.array_equal(a.trajectory["theta"], b.trajectory["theta"])
    # no analysis -> no analysis.json; results default to the payload's own
    save_comparison(payload, None, dest)
    assert not (dest / "analysis.json").exists()
    assert load_comparison(dest)[2] is None


def test_interrupted_save_leaves_no_folder(small, tmp_path, monkeypatch):
    _, payload = small
    dest = tmp_path / "cmp"
    calls = []

    def interrupt(result, folder, argv=None):
        calls.append(folder)
        if len(calls) == 3:
            raise KeyboardInterrupt

    import mpcsmc_cli.results as results

    monkeypatch.setattr(results, "write_result_files", interrupt)
    with pytest.raises(KeyboardInterrupt):
        save_comparison(payload, payload.runs, dest)
    assert list(tmp_path.iterdir()) == []


def test_load_comparison_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_comparison(tmp_path / "nope")
    with pytest.raises(InputError, match="comparison.json missing"):
        load_comparison(tmp_path)
    (tmp_path / "comparison.json").write_text('{"rows": [{"controller": "pid"}], "seeds": [0]}')
    with pytest.raises(InputError, match="run missing"):
        load_comparison(tmp_path)
    (tmp_path / "comparison.json").write_text("{not json")
    with pytest.raises(InputError, match="cannot read"):
        load_comparison(tmp_path)


# ---------------------------------------------------------------------------
# the command line
# ---------------------------------------------------------------------------


def run_cli(*args, timeout=120):
    return run_mpcsmc(args, timeout=timeout)


def test_cli_json_from_outside_identical_twice():
    args = ("compare", "paper", "--baseline", "pid", "--seeds", "3", "--json", "--set", "simulation.T=1")
    first, second = run_cli(*args), run_cli(*args)
    assert first.returncode == 0, first.stderr
    a, b = json.loads(first.stdout), json.loads(second.stdout)
    names = [r["controller"] for r in a["rows"]]
    assert names == ["hybrid", "mpc", "smc", "pid", "open-loop"]
    assert a["rows"] == b["rows"]
    assert a["seeds"] == [0, 1, 2] and a["baseline"] == "pid"
    base = {k: v["mean"] for k, v in a["rows"][names.index("pid")]["metrics"].items()}
    for row in a["rows"]:
        for name in ("ISE", "IAE", "ITAE"):
            expected = 100 * (row["metrics"][name]["mean"] - base[name]) / base[name]
            assert a["relative"][row["controller"]][name] == pytest.approx(expected, rel=1e-12, abs=1e-12)
    assert set(a) >= {"scenario", "baseline", "seeds", "rows", "relative", "paper", "relative_ci95", "winners",
                      "bound_ratio", "flags"}


def test_cli_table_and_out(tmp_path):
    out = tmp_path / "c"
    r = run_cli("compare", "paper", "--controllers", "hybrid", "--seed-list", "3,5", "--set", "simulation.T=1",
                "--jobs", "2", "--out", str(out), "--no-bound")
    assert r.returncode == 0, r.stderr
    assert "hybrid" in r.stdout and "open-loop" in r.stdout and "change against pid" in r.stdout
    payload, results, _ = load_comparison(out)
    assert payload.to_json()["seeds"] == [3, 5] and list(results) == ["hybrid", "pid", "open-loop"]
    assert json.loads((out / "runs" / "pid" / "seed-5" / "metrics.json").read_text())["seed"] == 5


@pytest.mark.parametrize("args, needle", [
    (("--controllers", "hybrid,lqr"), "lqr"),
    (("--baseline", "pdi"), "--baseline"),
    (("--seeds", "0"), "--seeds"),
    (("--seeds", "2", "--seed-list", "1,2"), "not both"),
    (("--seed-list", "1,a"), "--seed-list"),
    (("--jobs", "0"), "--jobs"),
    (("--set", "plant.J=-1"), "plant.J"),
])
def test_cli_bad_input_is_one_line_exit_2(args, needle):
    r = run_cli("compare", "paper", *args, timeout=30)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr


def test_cli_out_onto_a_file_is_bad_input(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    r = run_cli("compare", "paper", "--seeds", "1", "--set", "simulation.T=0.5", "--out", str(f), timeout=30)
    assert r.returncode == 2 and "not a folder" in r.stderr and f.read_text() == "x"


@pytest.mark.skipif(os.name != "posix", reason="process groups and SIGINT")
def test_ctrl_c_during_parallel_runs_leaves_nothing(tmp_path):
    out = tmp_path / "c"
    proc = subprocess.Popen([sys.executable, "-m", "mpcsmc_cli", "compare", "paper", "--seeds", "300",
                             "--jobs", "2", "--no-bound", "--out", str(out)],
                            start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(2.0)  # well inside the ~60 s the 1500 runs would take
        os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does: the whole process group
        # prompt: the queued runs are cancelled, not worked off (that took 20-60 s before
        # the futures were cancelled explicitly)
        _, err = proc.communicate(timeout=20)
    finally:
        try:  # never leave the command or its workers running, whatever the outcome
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_one_default_seed_count_and_one_home_per_metric_list():
    """DEFAULT_SEEDS and the metric lists have one definition each, read by every user."""
    from mpcsmc_cli import metrics
    from mpcsmc_cli.cli import compare as cli_compare
    from mpcsmc_cli.cli import report as cli_report

    assert cli_compare.DEFAULT_SEEDS is stats.DEFAULT_SEEDS and cli_report.DEFAULT_SEEDS is stats.DEFAULT_SEEDS
    assert seeds_from_options() == list(range(stats.DEFAULT_SEEDS))
    assert cmp.TRACKING_METRICS is metrics.TRACKING_METRICS and cmp.LOWER_IS_BETTER is metrics.LOWER_IS_BETTER
    # every named list holds known metric names only
    for name in ("TRACKING_METRICS", "EFFORT_METRICS", "LOWER_IS_BETTER", "BOUND_METRICS",
                 "HEADLINE_TRACKING_METRICS", "HEADLINE_EFFORT_METRICS", "SUMMARY_METRICS"):
        assert set(getattr(metrics, name)) <= set(metrics.METRIC_NAMES), name


def test_paired_difference_ci95_against_a_hand_computed_t_interval():
    # differences 1, 2, 3: mean 2, sd 1, t_{0.975, 2} = 4.302652729749464 (Student-t table)
    ci = stats.paired_difference_ci95([2.0, 4.0, 6.0], [1.0, 2.0, 3.0])
    half = 4.302652729749464 * 1.0 / math.sqrt(3)
    assert ci == pytest.approx([2.0 - half, 2.0 + half], rel=1e-12)
    assert stats.paired_difference_ci95([1.0], [0.0]) is None
    assert stats.paired_difference_ci95([1.0, None], [0.0, 0.0]) is None
    assert stats.ci_halfwidth([1.0, 3.0]) == 1.0 and math.isnan(stats.ci_halfwidth(None))
