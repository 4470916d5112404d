"""mpcsmc tune: seeded and reproducible; the written scenario reproduces the reported objective."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mpcsmc_cli.scenario import load_scenario
from mpcsmc_cli.simulation import simulate
from mpcsmc_cli.tune import PARAMETERS, tune
from forked_cli import run_mpcsmc  # noqa: E402


def test_same_seed_same_result_and_never_worse_than_the_start():
    sc = load_scenario("authority")
    a = tune(sc, "pid", seeds=[0, 1], budget=40, seed=3)
    b = tune(sc, "pid", seeds=[0, 1], budget=40, seed=3)
    assert a.params == b.params and a.objective == b.objective
    assert [h.penalised for h in a.history] == [h.penalised for h in b.history]
    assert a.evaluations == 40 == len(a.history)
    assert a.penalised <= a.start.penalised  # the start is a member of the search
    for name, v in a.params.items():
        assert PARAMETERS[name].low <= v <= PARAMETERS[name].high
    assert a.tuned_scenario.pid.anti_windup == "clamp"


def test_written_scenario_reproduces_the_objective_exactly(tmp_path):
    out = tmp_path / "tuned.toml"
    proc = run_mpcsmc(["tune", "authority", "-c", "pid", "--seeds", "0,2", "--budget", "30", "--out", str(out),
                       "--json"], timeout=300)
    assert proc.returncode == 0, proc.stderr
    payload = json.loads(proc.stdout)
    assert set(payload) >= {"controller", "params", "objective", "evaluations", "history"}
    assert payload["objective"]["name"] == "ISE"
    tuned = load_scenario(str(out))
    values = [simulate(tuned, "pid", seed=s).metrics["ISE"] for s in (0, 2)]
    assert float(np.mean(values)) == payload["objective"]["value"]  # bit for bit, as compare averages
    assert tuned.pid.kp == payload["params"]["pid.kp"]


def test_bad_tune_input_is_one_line_exit_2(tmp_path):
    for args in (["--params", "pid.nosuch"], ["--budget", "3"], ["--objective", "MSE"], ["--seeds", "a,b"],
                 ["-c", "open-loop"], ["--out", str(tmp_path)]):
        proc = run_mpcsmc(["tune", "authority", *args], timeout=60)
        assert proc.returncode == 2, (args, proc.stderr)
        assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_compare_shows_a_tuned_row_and_the_new_controllers(tmp_path):
    from mpcsmc_cli.comparison import run_comparison, tuned_variant

    sc = load_scenario("authority")
    res = tune(sc, "pid", seeds=[0, 1], budget=20)
    f = tmp_path / "t.toml"
    f.write_text(res.scenario_toml)
    label, variant = tuned_variant(sc, "pid", load_scenario(str(f)))
    assert label == "pid-tuned"
    payload = run_comparison(sc, ["pid", "dsmc", label], "pid", [0, 1], jobs=1, with_bound=False,
                             variants={label: variant}).to_json()
    assert payload["controllers"] == ["pid", "dsmc", "pid-tuned", "open-loop"]
    rows = {r["controller"]: r for r in payload["rows"]}
    assert rows["pid-tuned"]["metrics"]["ISE"]["mean"] == res.objective.value
    # a tuned scenario of another experiment is refused
    other = load_scenario(str(f), ["plant.K=0.4"])
    with pytest.raises(Exception, match="plant"):
        tuned_variant(sc, "pid", other)


def test_saved_run_without_d_hat_still_loads(tmp_path):
    from mpcsmc_cli.results import TRAJECTORY_COLUMNS, load_result, save_result

    assert TRAJECTORY_COLUMNS[-1] == "d_hat"  # appended: earlier columns keep their positions
    r = simulate(load_scenario("authority", ["simulation.T=0.05"]), "pid")
    save_result(r, tmp_path / "run")
    csv = tmp_path / "run" / "trajectory.csv"
    lines = [",".join(line.split(",")[:-1]) for line in csv.read_text().splitlines()]
    csv.write_text("\n".join(lines) + "\n")
    back = load_result(tmp_path / "run")
    assert np.isnan(back.trajectory["d_hat"]).all()
    np.testing.assert_array_equal(back.trajectory["u"], r.trajectory["u"])


def test_report_names_the_design_closest_to_the_bound(tmp_path):
    from mpcsmc_cli.comparison import run_comparison
    from mpcsmc_cli.results import save_comparison
    from mpcsmc_cli.report import content
    from mpcsmc_cli.report.data import load_report_data

    sc = load_scenario("authority", ["disturbance.noise_std=0"])
    payload = run_comparison(sc, ["pid", "dsmc"], "pid", [0], jobs=1, with_bound=True)
    save_comparison(payload, payload.runs, tmp_path / "cmp")
    data = load_report_data(tmp_path / "cmp")
    ratios = content.bound_ratios(data)
    ratio = payload.bound_ratio["dsmc"]["ISE"]
    assert ratio < payload.bound_ratio["pid"]["ISE"]
    assert ratios["closest"].startswith(f"Closest to the bound: dsmc, ISE {ratio:.3f}× the bound")
    assert "µs per step" in ratios["closest"] and "total variation" in ratios["closest"]


@pytest.mark.parametrize("setting", ["nmpc.blocks=[1.5]", "nmpc.blocks=[]", "nmpc.horizon=1e9", "nmpc.R=0",
                                     "dsmc.reaching_rate_Ts=1", "observer.kind=foo", "mpc.observer=yes",
                                     "observer.process_std=nan"])
def test_bad_new_keys_are_one_line_exit_2(setting):
    proc = run_mpcsmc(["simulate", "authority", "-c", "nmpc", "--set", setting], timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and setting.split("=")[0] in proc.stderr
