"""``[model]``, ``[uncertainty]``, ``reference.fade_in`` and ``mpcsmc robust`` (local and on a real Dask cluster)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mpcsmc_cli.errors import InputError
from mpcsmc_cli.reference import sample_reference
from mpcsmc_cli.robust import linear_feedback, metric_summary, parse_spec, run_robust, spectral_radius
from mpcsmc_cli.scenario import dump_scenario, load_scenario, scenario_from_dict
from mpcsmc_cli.simulation import simulate
from forked_cli import run_mpcsmc  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
# the outside check of issue 12: the authority motor with K ±20 % and J ±30 %, noise off (short T: fast)
UNCERTAIN = ["uncertainty.K={rel=0.2}", "uncertainty.J={rel=0.3}", "disturbance.noise_std=0", "simulation.T=2"]
K_NOM, J_NOM = 0.5, 0.01  # scenarios/authority.toml


def cli(*args, timeout=600, env=None):
    return run_mpcsmc(args, timeout=timeout, env=env)


def set_args(overrides):
    return [a for o in overrides for a in ("--set", o)]


# ---------------------------------------------------------------------------
# [model]
# ---------------------------------------------------------------------------


def test_model_equal_to_plant_is_bit_identical():
    sc = load_scenario("authority", ["simulation.T=2"])
    pinned = load_scenario("authority", ["simulation.T=2", "model.K=0.5", "model.J=0.01", "model.L=0.5"])
    for c in ("hybrid", "mpc", "smc", "pid"):
        a, b = simulate(sc, c), simulate(pinned, c)
        assert a.metrics == b.metrics or all(
            (math.isnan(a.metrics[k]) and math.isnan(b.metrics[k])) or a.metrics[k] == b.metrics[k] for k in a.metrics)
        np.testing.assert_array_equal(a.trajectory["u"], b.trajectory["u"])
        np.testing.assert_array_equal(a.trajectory["V_dot"], b.trajectory["V_dot"])


def test_model_is_what_the_controllers_believe_and_plant_what_is_integrated():
    base = ["simulation.T=2", "disturbance.noise_std=0"]
    nominal = load_scenario("authority", base)
    wrong_model = load_scenario("authority", base + ["model.K=0.4"])
    assert wrong_model.plant.K == 0.5 and wrong_model.model_plant.K == 0.4 and wrong_model.model_plant.J == 0.01
    # PID and open-loop have no model: identical; MPC and SMC believe another motor: different u
    for c in ("pid", "open-loop"):
        np.testing.assert_array_equal(simulate(nominal, c).trajectory["u"], simulate(wrong_model, c).trajectory["u"])
    for c in ("mpc", "smc"):
        assert not np.array_equal(simulate(nominal, c).trajectory["u"], simulate(wrong_model, c).trajectory["u"])
    # the plant is the truth: the same applied u through the model's motor would move differently, so a
    # [plant] changed to the model's values (the controllers then believe that too) is a different run
    swapped = load_scenario("authority", base + ["plant.K=0.4"])
    assert not np.array_equal(simulate(wrong_model, "mpc").trajectory["theta"],
                              simulate(swapped, "mpc").trajectory["theta"])


def test_lyapunov_trace_uses_true_dynamics_with_model_surface():
    """V̇ = s ṡ + ...: ṡ is the time derivative of the recorded s (model surface) along the TRUE motion.

    Independent check: a central difference of the recorded s over the Euler steps agrees with ṡ
    to first order in Ts (the plant moves by the truth; the model only defines s).
    """
    sc = load_scenario("authority", ["simulation.T=1", "disturbance.noise_std=0", "model.K=0.45",
                                     "model.J=0.012", "simulation.Ts=0.0005", "smc.k0=0", "smc.gamma=0.01"])
    res = simulate(sc, "smc")
    tr = res.trajectory
    s = tr["s"]
    Ts = sc.simulation.Ts
    # recover ṡ from V̇ = s ṡ + (k − k*) k̇/γ: V̇ − (k − k*)·k̇/γ, with the integral law k̇/γ = |s| (k < k_max)
    s_dot = (tr["V_dot"] - (tr["k"] - sc.smc.k_star) * np.abs(s)) / s
    fd = (s[2:] - s[:-2]) / (2 * Ts)
    mid = slice(1, len(s) - 1)
    sel = np.abs(s[mid]) > 1e-3
    assert np.median(np.abs(fd - s_dot[mid])[sel] / (np.abs(fd[sel]) + 1.0)) < 0.05


def test_dump_round_trips_model_and_uncertainty(tmp_path):
    sc = load_scenario("authority", ["model.K=0.45", "uncertainty.K={rel=0.2}",
                                     "uncertainty.J={rel_std=0.1,dist='normal',trunc=2}",
                                     "uncertainty.disturbance_amplitude={low=0,high=1}"])
    text = dump_scenario(sc)
    assert "[model]\nK = 0.45\n" in text  # only the keys set: the others are the plant's
    import tomllib

    assert scenario_from_dict(tomllib.loads(text)) == sc
    # a scenario without them dumps without the sections (the dump of paper/authority is unchanged)
    assert "[model]" not in dump_scenario(load_scenario("authority"))
    assert "[uncertainty]" not in dump_scenario(load_scenario("paper"))
    out = tmp_path / "run"
    r = cli("simulate", "authority", "-c", "pid", "--set", "model.K=0.45", "--set", "simulation.T=0.5",
            "--out", str(out))
    assert r.returncode == 0, r.stderr
    again = load_scenario(str(out / "scenario.toml"))
    assert again.model_plant.K == 0.45 and again.model.J is None


# ---------------------------------------------------------------------------
# [uncertainty] validation
# ---------------------------------------------------------------------------


@pytest.mark.parametrize("override, key", [
    ("uncertainty.K={rel=-0.1}", "uncertainty.K.rel"),
    ("uncertainty.J={rel=1.2}", "uncertainty.J"),               # J would reach -0.002: unphysical
    ("uncertainty.K={rel_std=0.5,dist='normal'}", "uncertainty.K"),  # 3 std of 50 % crosses zero
    ("uncertainty.K={low=0.6,high=0.4}", "uncertainty.K.high"),
    ("uncertainty.K={foo=1}", "uncertainty.K.foo"),
    ("uncertainty.K=0.2", "uncertainty.K"),
    ("uncertainty.K={rel=nan}", "uncertainty.K.rel"),
    ("uncertainty.K={rel=0.1,dist='gauss'}", "uncertainty.K.dist"),
    ("uncertainty.K={rel=0.1,low=1,high=2}", "uncertainty.K"),
    ("uncertainty.Q={rel=0.1}", "uncertainty.Q"),
    ("model.K=-1", "model.K"),
    ("model.R=true", "model.R"),
])
def test_bad_uncertainty_and_model_one_line_exit_2(override, key):
    r = cli("simulate", "authority", "--set", override, "--set", "simulation.T=0.1")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0] and "Traceback" not in r.stderr


def test_robust_needs_uncertainty_and_valid_options():
    r = cli("robust", "authority", "--samples", "2")
    assert r.returncode == 2 and "uncertainty" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    for args, word in ((["--spec", "ISE=<1"], "--spec"), (["--spec", "FOO<=1"], "FOO"),
                       (["--method", "grid"], "--method"), (["--controllers", "pidd"], "pidd")):
        r = cli("robust", "authority", *set_args(UNCERTAIN), "--samples", "2", *args)
        assert r.returncode == 2 and word in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


# ---------------------------------------------------------------------------
# reference.fade_in
# ---------------------------------------------------------------------------


def test_fade_in_starts_at_rest_with_consistent_derivatives():
    sc = load_scenario("authority", ["reference.fade_in=2"])
    Ts = 1e-4
    ref = sample_reference(sc.reference, Ts, 40001)
    assert ref.r[0] == 0.0 and ref.rd[0] == 0.0 and ref.rdd[0] == 0.0
    # independent: central differences of each signal against the next derivative (error O(Ts))
    for f, df in ((ref.r, ref.rd), (ref.rd, ref.rdd), (ref.rdd, ref.rddd)):
        fd = (f[2:] - f[:-2]) / (2 * Ts)
        assert np.max(np.abs(fd - df[1:-1])) < 1e-3 * np.max(np.abs(df))
    # after the fade the reference is the paper's sines exactly
    plain = sample_reference(load_scenario("authority").reference, Ts, 40001)
    np.testing.assert_array_equal(ref.r[20000:], plain.r[20000:])
    np.testing.assert_array_equal(plain.r, sample_reference(load_scenario("authority", ["reference.fade_in=0"]).reference,
                                                            Ts, 40001).r)
    assert load_scenario("servo-uncertain").reference.fade_in > 0


# ---------------------------------------------------------------------------
# Statistics and linear stability
# ---------------------------------------------------------------------------


def test_metric_summary_counts_diverged_as_worst_never_small():
    s = metric_summary([1.0, 2.0, 0.001], [False, False, True])
    assert s.values == (1.0, 2.0, None)
    # numpy 'linear' quantiles of [1, 2, +inf]: p05 = 1 + 0.1·(2 − 1), p50 = 2, p95 between 2 and +inf
    assert s.p05 == pytest.approx(1.1, rel=1e-12) and s.p50 == 2.0
    assert s.p95 is None and s.max is None and s.mean is None
    ok = metric_summary([3.0, 1.0, 2.0], [False] * 3)
    assert ok.mean == 2.0 and ok.max == 3.0 and ok.p50 == 2.0
    assert metric_summary([None, None], [False, False]).p50 is None  # undefined metric (k for PID)


def test_linear_stability_matches_python_control_at_nominal():
    from mpcsmc_cli.analysis import linear as lin

    sc = load_scenario("authority")
    m = lin.model_at(np.zeros(3), sc.plant, sc.simulation.Ts)
    pid_poles = lin.pid_analysis(sc, m)["discrete"]["closed_loop_poles"]  # control.feedback of C(z) P(z)
    assert spectral_radius(sc.plant, sc.simulation, linear_feedback(sc, "pid")) == pytest.approx(
        float(np.max(np.abs(pid_poles))), rel=1e-9)
    K = lin.mpc_gain(sc, np.zeros(3))["K"]
    ev = lin.closed_loop_eigenvalues(m["Ad_euler"], m["Bd_euler"], K)
    assert spectral_radius(sc.plant, sc.simulation, linear_feedback(sc, "mpc")) == pytest.approx(
        float(np.max(np.abs(ev))), rel=1e-12)
    assert linear_feedback(sc, "open-loop") is None  # u = 0 is no feedback: n/a, not "0 % stable"


# ---------------------------------------------------------------------------
# robust: the outside check, determinism, diverged samples, Sobol
# ---------------------------------------------------------------------------


def robust_json(*extra, env=None):
    r = cli("robust", "authority", *set_args(UNCERTAIN), "--controllers", "pid,mpc", "--samples", "5",
            "--worst-evals", "0", "--json", *extra, env=env)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


@pytest.fixture(scope="module")
def local_payload():
    return robust_json("--jobs", "1")


def test_robust_sample_equals_plain_simulate(local_payload):
    p = local_payload
    assert p["samples"] == 5 and p["method"] == "lhs"
    Ks, Js = p["parameters"]["K"]["values"], p["parameters"]["J"]["values"]
    assert all(0.4 <= k <= 0.6 for k in Ks) and all(0.007 <= j <= 0.013 for j in Js)
    assert p["parameters"]["K"]["nominal"] == K_NOM and p["parameters"]["J"]["nominal"] == J_NOM
    rows = {r["controller"]: r for r in p["rows"]}
    for i in (0, 2, 4):
        for c in ("pid", "mpc"):
            r = cli("simulate", "authority", "-c", c, *set_args(UNCERTAIN[2:]), "--set", f"plant.K={Ks[i]!r}",
                    "--set", f"plant.J={Js[i]!r}", "--set", f"model.K={K_NOM}", "--set", f"model.J={J_NOM}", "--json")
            assert r.returncode == 0, r.stderr
            plain = json.loads(r.stdout)["metrics"]
            for name in ("ISE", "IAE", "ITAE", "peak_abs_u"):
                assert rows[c]["metrics"][name]["values"][i] == pytest.approx(plain[name], rel=1e-9, abs=0)


def test_robust_is_reproducible_and_independent_of_jobs(local_payload):
    again = robust_json("--jobs", "2")
    assert again["rows"] == local_payload["rows"] and again["parameters"] == local_payload["parameters"]
    other = robust_json("--jobs", "1", "--seed", "1")
    assert other["parameters"]["K"]["values"] != local_payload["parameters"]["K"]["values"]


def test_robust_payload_contract(local_payload):
    p = local_payload
    for key in ("scenario", "method", "samples", "seed", "parameters", "rows", "sensitivity"):
        assert key in p
    for row in p["rows"]:
        for key in ("controller", "metrics", "diverged", "spec_probability", "worst", "stable_fraction"):
            assert key in row
        ise = row["metrics"]["ISE"]
        assert set(ise) >= {"mean", "p05", "p50", "p95", "max", "values"} and len(ise["values"]) == 5
        assert ise["p05"] <= ise["p50"] <= ise["p95"] <= ise["max"] == max(ise["values"])
        assert row["worst"]["sample"] == int(np.argmax(ise["values"]))
        assert row["worst"]["parameters"]["K"] == p["parameters"]["K"]["values"][row["worst"]["sample"]]
        assert 0.0 <= row["stable_fraction"] <= 1.0
        assert set(p["sensitivity"][row["controller"]]) == {"K", "J"}


def test_robust_spec_and_diverged_samples():
    # divergence_bound 12 rad: PID follows r (peaks near 15 rad) and is stopped as diverged in every sample
    payload = run_robust(load_scenario("authority", UNCERTAIN[:3] + ["simulation.T=6", "simulation.divergence_bound=12"]),
                         samples=4, controllers=["pid", "open-loop"], specs=[parse_spec("ISE<=1e9")],
                         worst_evals=0).to_json()
    pid, ol = payload["rows"]
    assert pid["diverged"] == 4 and pid["spec_probability"] == 0.0
    assert all(v is None for v in pid["metrics"]["ISE"]["values"]) and pid["metrics"]["ISE"]["p50"] is None
    assert pid["worst"]["diverged"] and pid["worst"]["sample"] == 0
    assert ol["diverged"] == 0 and ol["spec_probability"] == 1.0


def test_robust_worst_case_search_and_corners_and_sobol():
    sc = load_scenario("authority", UNCERTAIN)
    corners = run_robust(sc, controllers=["pid"], method="corners", worst_evals=6).to_json()
    assert corners["samples"] == 4
    assert sorted(zip(corners["parameters"]["K"]["values"], corners["parameters"]["J"]["values"])) == [
        pytest.approx((0.4, 0.007)), pytest.approx((0.4, 0.013)), pytest.approx((0.6, 0.007)), pytest.approx((0.6, 0.013))]
    row = corners["rows"][0]
    search = row["worst_search"]
    assert 1 <= search["evaluations"] <= 6
    assert search["value"] >= row["metrics"]["ISE"]["max"]  # never worse than where it started
    sob = run_robust(sc, samples=16, controllers=["pid"], method="sobol", worst_evals=0).to_json()
    assert sob["samples"] == 16  # N (p + 2) with N = 16 // 4
    # N = 4 base samples: too few for any meaningful index (SALib gave -1.1 and 3.8 from N = 7): none, and why
    assert sob["sobol_indices"]["pid"] is None and "no Sobol indices" in sob["sobol_note"]
    sob = run_robust(sc.with_updates(simulation={"T": 0.5}), samples=128, controllers=["pid"], method="sobol",
                     worst_evals=0).to_json()
    idx = sob["sobol_indices"]["pid"]
    assert set(idx) == {"K", "J"} and all(math.isfinite(v["ST"]) and v["ST_conf"] > 0 for v in idx.values())
    assert "sobol_note" not in sob


# ---------------------------------------------------------------------------
# A real Dask cluster (scheduler + two workers, started with the dask CLI)
# ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    folder = tmp_path_factory.mktemp("dask")
    sched_file = folder / "scheduler.json"
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    procs = [subprocess.Popen(dask + ["--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                      "--scheduler-file", str(sched_file)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)]
    try:
        deadline = time.time() + 60
        while not sched_file.exists() or not sched_file.read_text().strip():
            assert time.time() < deadline, "the Dask scheduler did not start"
            time.sleep(0.2)
        time.sleep(0.3)
        address = json.loads(sched_file.read_text())["address"]
        for _ in range(2):
            procs.append(subprocess.Popen(
                [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers", "1", "--nthreads", "1",
                 "--no-dashboard", "--local-directory", str(folder)],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env))
        from distributed import Client

        with Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
        yield address, env
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()


def test_robust_on_dask_cluster_equals_local(dask_cluster, local_payload):
    address, env = dask_cluster
    remote = robust_json("--scheduler-address", address, env=env)
    assert remote["rows"] == local_payload["rows"] and remote["parameters"] == local_payload["parameters"]
    # the address from the environment, as Dask itself honours it
    from_env = robust_json(env=dict(env, DASK_SCHEDULER_ADDRESS=address))
    assert from_env["rows"] == local_payload["rows"]
    # the worst-case searches run as tasks on the cluster too: the same plants found
    searched_local = robust_json("--jobs", "1", "--worst-evals", "3")
    searched_remote = robust_json("--scheduler-address", address, "--worst-evals", "3", env=env)
    assert searched_remote["rows"] == searched_local["rows"]
    assert all(r["worst_search"]["evaluations"] >= 1 for r in searched_local["rows"])


def test_compare_on_dask_cluster_equals_local(dask_cluster):
    address, env = dask_cluster
    args = ["compare", "authority", "--controllers", "pid,mpc", "--seeds", "2", "--set", "simulation.T=1",
            "--no-bound", "--json"]
    local = cli(*args, "--jobs", "1")
    remote = cli(*args, "--scheduler-address", address, env=env)
    assert local.returncode == 0 and remote.returncode == 0, remote.stderr
    assert json.loads(local.stdout)["rows"] == json.loads(remote.stdout)["rows"]


def test_unreachable_scheduler_is_one_line_exit_2():
    # robust and compare at once (each waits out the 10 s connection timeout)
    t0 = time.time()
    procs = [subprocess.Popen([sys.executable, "-m", "mpcsmc_cli", *args], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for args in (
        ["robust", "authority", *set_args(UNCERTAIN), "--samples", "2", "--scheduler-address", "tcp://127.0.0.1:9"],
        ["compare", "authority", "--seeds", "1", "--no-bound", "--scheduler-address", "tcp://127.0.0.1:9"])]
    for p in procs:
        _, err = p.communicate(timeout=120)
        assert p.returncode == 2
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "tcp://127.0.0.1:9" in lines[0] and "within 10 s" in lines[0]
    assert time.time() - t0 < 10 + 20  # the stated 10 s timeout plus the interpreters' start-up on a busy machine


def test_input_error_type_for_bad_address():
    from mpcsmc_cli.exec.cluster import connect

    with pytest.raises(InputError):
        connect("not-an-address", timeout=2)


def test_quantile_with_inf_matches_numpy_on_finite_values():
    from mpcsmc_cli.stats import quantile_with_inf

    rng = np.random.default_rng(3)
    for n in (1, 2, 5, 20, 101):
        x = rng.standard_normal(n)
        for q in (0.05, 0.5, 0.95):
            assert quantile_with_inf(x, q) == pytest.approx(float(np.quantile(x, q)), rel=1e-12, abs=1e-15)
    assert quantile_with_inf(np.array([1.0, 2.0, np.inf]), 0.5) == 2.0
    assert quantile_with_inf(np.array([1.0, 2.0, np.inf]), 0.95) == np.inf


def test_ctrl_c_on_dask_cancels_everything(dask_cluster):
    import signal

    address, env = dask_cluster
    proc = subprocess.Popen(
        [sys.executable, "-m", "mpcsmc_cli", "robust", "authority", *set_args(UNCERTAIN[:3]), "--controllers", "mpc",
         "--samples", "60", "--worst-evals", "0", "--json", "--scheduler-address", address],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    from distributed import Client

    with Client(address, timeout=30) as client:
        def n_tasks(dask_scheduler=None):
            return len(dask_scheduler.tasks)

        deadline = time.time() + 60
        while client.run_on_scheduler(n_tasks) == 0:  # wait until the run has submitted its batches
            assert time.time() < deadline and proc.poll() is None
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == 130 and out == "" and "Traceback" not in err
        deadline = time.time() + 20
        while client.run_on_scheduler(n_tasks) > 0:  # the cancelled futures are released by the scheduler
            assert time.time() < deadline, "tasks left on the cluster after Ctrl-C"
            time.sleep(0.2)


def test_report_has_robustness_section(tmp_path):
    from mpcsmc_cli.results import dumps_json

    data = tmp_path / "cmp"
    r = cli("compare", "authority", "--controllers", "pid,mpc", "--seeds", "1", "--set", "simulation.T=1",
            "--no-bound", "--jobs", "1", "--out", str(data))
    assert r.returncode == 0, r.stderr
    payload = run_robust(load_scenario("authority", UNCERTAIN), samples=4, controllers=["pid", "mpc"],
                         specs=[parse_spec("ISE<=0.5")], worst_evals=0).to_json()
    (data / "robust.json").write_text(dumps_json(payload), encoding="utf-8")
    out = tmp_path / "rep"
    r = cli("report", "--from", str(data), "--out", str(out), "--no-pdf")
    assert r.returncode == 0, r.stderr
    html = (out / "report.html").read_text(encoding="utf-8")
    assert 'id="robustness"' in html and 'id="svg-robust-ecdf"' in html and 'id="svg-robust-tornado"' in html
    assert "spec ISE &lt;= 0.5" in html or "ISE&lt;=0.5" in html
    assert (out / "figures" / "robust-ecdf.svg").is_file()
    # without robust.json there is no such section
    plain = tmp_path / "rep2"
    (data / "robust.json").unlink()
    assert cli("report", "--from", str(data), "--out", str(plain), "--no-pdf").returncode == 0
    assert 'id="robustness"' not in (plain / "report.html").read_text(encoding="utf-8")


def test_ctrl_c_local_leaves_nothing_behind(tmp_path):
    import signal

    out = tmp_path / "robust-out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mpcsmc_cli", "robust", "authority", *set_args(UNCERTAIN[:3]), "--controllers", "mpc",
         "--samples", "20000", "--worst-evals", "0", "--jobs", "2", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # imports done, the pool busy: 20 000 batched MPC runs of 10 s take about a minute on two cores (1000
    # took 3.5 s in all on a quiet machine, so 1000 could end before the signal)
    time.sleep(4.0)
    assert proc.poll() is None
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130 and "Traceback" not in err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_analyze_designs_on_the_model_and_checks_feasibility_on_the_plant():
    from mpcsmc_cli.analysis import analyze

    nominal = analyze(load_scenario("authority"), bound=False, short_sim=False).to_json()
    mismatch = analyze(load_scenario("authority", ["model.K=0.4"]), bound=False, short_sim=False).to_json()
    # A[1][2] = K/J of the linearised motor (plant.py): 0.4/0.01 for the model the design believes in
    assert mismatch["model"]["rest"]["A"][1][2] == pytest.approx(0.4 / 0.01, rel=1e-12)
    assert nominal["model"]["rest"]["A"][1][2] == pytest.approx(0.5 / 0.01, rel=1e-12)
    assert mismatch["mpc"]["rest"]["K"] != nominal["mpc"]["rest"]["K"]
    # the voltage the reference needs is a property of the real motor: unchanged by [model]
    assert mismatch["feasibility"] == nominal["feasibility"]


def test_robust_on_a_step_experiment_with_scenario_specs():
    """ctms-speed (a speed step): step figures are summarised, and [specs] are the default specs."""
    sc = load_scenario("ctms-speed", ["uncertainty.K={rel=0.1}", "specs.settling_time=1.0", "specs.ISE=0.05"])
    payload = run_robust(sc, samples=3, controllers=["pid"], worst_evals=0).to_json()
    assert "step.settling_time<1" in payload["specs"] and "ISE<0.05" in payload["specs"]
    row = payload["rows"][0]
    settle = row["metrics"]["step.settling_time"]["values"]
    plain = simulate(sample_scenario_for_test(sc, payload, 1), "pid").metrics
    assert settle[1] == pytest.approx(plain["step"]["settling_time"], rel=1e-12)
    specs = [parse_spec(t) for t in payload["specs"]]
    met = [all(s.met(row["metrics"][s.metric]["values"][i]) for s in specs) for i in range(3)]
    assert row["spec_probability"] == pytest.approx(sum(met) / 3)


def sample_scenario_for_test(sc, payload, i):
    from mpcsmc_cli.robust import sample_scenario

    names = list(payload["parameters"])
    return sample_scenario(sc, names, [payload["parameters"][n]["values"][i] for n in names])


@pytest.mark.parametrize("how", ["backend", "switch"])
def test_without_the_c_solve_mpc_samples_batch_and_equal_simulate(monkeypatch, how):
    """Every law's local samples batch (tasks of BATCH_MIN_RUNS or more), the MPC laws' too where the C solve is
    unavailable (no compiler: mpc_c's backend None; or MPCSMC_COMPILED=0): the batch's cores then solve one by
    one with numpy, and each sample's metrics equal its simulate to the bit (before issue 25 such a batch took a
    vectorised QP, round-off that the hybrid's switching amplified to 2.8e-7 relative on servo-uncertain, so
    these samples ran one by one instead)."""
    from mpcsmc_cli import robust, simulation
    from mpcsmc_cli.controllers import mpc_c
    from mpcsmc_cli.simulation import BATCH_MIN_RUNS

    batches = []
    real = simulation.simulate_batch
    monkeypatch.setattr(simulation, "simulate_batch", lambda sc, c, seeds, **kw: batches.append(len(seeds))
                        or real(sc, c, seeds, **kw))
    if how == "backend":
        monkeypatch.setattr(mpc_c, "_BACKEND", [None])
    else:
        monkeypatch.setenv("MPCSMC_COMPILED", "0")
    batched = robust._batches(1000, 2, None, robust.LOCAL_BATCH_MAX)
    assert min(s.stop - s.start for s in batched) >= BATCH_MIN_RUNS
    sc = load_scenario("servo-uncertain", ["simulation.T=2", "uncertainty.R={rel=0.2}", "uncertainty.J={rel=0.2}"])
    n = BATCH_MIN_RUNS + 2
    payload = run_robust(sc, samples=n, controllers=["hybrid"], worst_evals=0, jobs=1, batch_size=n).to_json()
    assert batches == [n]
    names = list(payload["parameters"])
    ises = payload["rows"][0]["metrics"]["ISE"]["values"]
    for i in range(n):
        one = sample_scenario_for_test(sc, payload, i)
        run = simulate(one, "hybrid")
        assert run.timing["mpc_backend"] == "numpy"
        assert ises[i] == run.metrics["ISE"], (i, names)
