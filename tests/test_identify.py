"""mpcsmc identify / validate, mostly as subprocess CLI runs on logs with known parameters.

Sources: the logs' true parameters (trajectory.csv files that mpcsmc simulate --out writes for the
authority motor: J = 0.01, b = 0.1, K = 0.5, R = 1, L = 0.5, friction 0.2 tanh(5 w)); the EMPS-like
axis of tests/emps_like.py (written without mpcsmc_cli, with the EMPS reference values) and an
independent transcription of the EMPS IDIM-LS script there; the issue's tolerance (2 % on the simulate
log); for noisy logs, the estimates' own standard deviations (the tolerance derived from the noise).
"""

from __future__ import annotations

import csv
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).parent))
import emps_like  # noqa: E402
from forked_cli import run_mpcsmc  # noqa: E402

TRUTH = {"plant.J": 0.01, "plant.b": 0.1, "plant.K": 0.5, "plant.R": 1.0, "plant.L": 0.5,
         "plant.friction_coulomb": 0.2, "disturbance.offset": 0.0}


def cli(*args, cwd=None):
    """``python -m mpcsmc_cli ARGS`` of this tree, a process of its own forked from a warm one (forked_cli)."""
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return run_mpcsmc(args, cwd=cwd, env=env, timeout=300)


def one_error_line(res, *words):
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("mpcsmc: error:")]
    assert len(lines) == 1, res.stderr
    for w in words:
        assert w in lines[0], lines[0]


def simulated(folder, *sets, controller="open-loop"):
    res = cli("simulate", "authority", "-c", controller, "--set", "simulation.Ts=0.001",
              *[a for s in sets for a in ("--set", s)], "--out", folder)
    assert res.returncode == 0, res.stderr
    return Path(folder) / "trajectory.csv"


@pytest.fixture(scope="module")
def identified(tmp_path_factory):
    """A PRBS open-loop log with the disturbance noise on, identified once (--json --out)."""
    d = tmp_path_factory.mktemp("sim")
    log = simulated(d / "run", "open_loop.kind=prbs", "open_loop.u=12", "open_loop.period=200", "simulation.T=4")
    val = simulated(d / "val", "open_loop.kind=chirp", "open_loop.u=12", "open_loop.f1=5", "simulation.T=2")
    out = d / "identified.toml"
    res = cli("identify", log, "--json", "--out", out, "--validate", val)
    assert res.returncode == 0, res.stderr
    assert "closed-loop" not in res.stderr  # an open-loop experiment (the feedback F test stays below 0.1 %)
    return log, val, out, json.loads(res.stdout)


def test_simulate_log_recovers_the_motor(identified):
    log, _, out, d = identified
    for k in ("plant.J", "plant.b", "plant.K", "plant.R", "plant.L"):
        assert d["parameters"][k]["value"] == pytest.approx(TRUTH[k], rel=0.02), k
    assert d["parameters"]["plant.friction_coulomb"]["value"] == pytest.approx(0.2, rel=0.02) and d["data"]["Ts"] == pytest.approx(1e-3)
    assert len(d["data"]["sha256"]) == 64
    assert all(f > 95 for f in d["fit"]["estimation"].values())
    assert set(d["fit"]["validation"]) == {"theta", "omega", "i"}
    assert all(f > 95 for f in d["fit"]["validation"].values())  # the held-out chirp log
    assert set(d["residual_tests"]) >= {"autocorrelation", "cross_correlation", "band"}
    names = d["correlation"]["names"]
    assert len(d["correlation"]["matrix"]) == len(names) == len(d["parameters"])
    text = out.read_text()
    assert text.startswith("# written by mpcsmc identify") and d["data"]["sha256"] in text
    assert 'name = "identified"' in text


def test_out_runs_robust_then_validate_on_a_second_log(identified):
    _, val, out, d = identified
    rob = cli("robust", out, "--samples", "4", "--controllers", "pid", "--worst-evals", "0", "--set",
              "simulation.T=1", "--json")
    assert rob.returncode == 0, rob.stderr
    params = json.loads(rob.stdout)["parameters"]
    assert params["J"]["low"] == pytest.approx(d["parameters"]["plant.J"]["ci95"][0])
    assert params["J"]["high"] == pytest.approx(d["parameters"]["plant.J"]["ci95"][1])
    v = cli("validate", out, val, "--json", "--min-fit", "95")
    assert v.returncode == 0, v.stderr
    sig = json.loads(v.stdout)["signals"]
    assert set(sig) == {"theta", "omega", "i"} and all(s["fit"] > 95 for s in sig.values())
    bad = cli("validate", "paper", val, "--min-fit", "95")  # K = 0.01 does not explain this motor
    assert bad.returncode == 1 and "min-fit" in bad.stderr


def test_emps_like_closed_loop_position_log_replicates_the_idim_ls_script(tmp_path):
    log = emps_like.emps_log(tmp_path / "emps.csv", T=12.0)
    res = cli("identify", log, "--columns", "t=t,theta=qm,i=vir", "--scale", "i=35.15", "--fix", "plant.K=1",
              "--json")
    assert res.returncode == 0, res.stderr
    d = json.loads(res.stdout)
    p = {k: v["value"] for k, v in d["parameters"].items()}
    assert d["method"]["estimates_from"] == "IDIM-LS"
    assert d["method"]["friction_model"]["chosen"] == "sign"  # the axis' own Coulomb friction, as the script's
    assert any("closed-loop" in w for w in d["warnings"])  # the PD's command follows the measured position
    t, qm, _, vir = np.loadtxt(log, delimiter=",", skiprows=1).T
    M, Fv, Fc, OF = emps_like.idim_ls_reference(t, qm, vir)
    # the script's numbers (this log is written with %.10g, as the CSV the CLI reads)
    assert p["plant.J"] == pytest.approx(M, rel=1e-6)
    assert p["plant.b"] == pytest.approx(Fv, rel=1e-6)
    assert p["plant.friction_coulomb"] == pytest.approx(Fc, rel=1e-6)
    assert p["disturbance.offset"] == pytest.approx(-OF, rel=1e-6)  # d adds to the torque: offset = -OF
    # and near the axis' truth (this synthetic axis sticks at reversals: b is 2.8 % low at T = 24 s)
    assert p["plant.J"] == pytest.approx(emps_like.M, rel=0.01)
    assert p["plant.b"] == pytest.approx(emps_like.FV, rel=0.05)
    assert p["plant.friction_coulomb"] == pytest.approx(emps_like.FC, rel=0.03)


def _quantised_closed_loop(folder: Path, counts: int, current_std: float) -> Path:
    traj = simulated(folder / "run", "simulation.T=4", "disturbance.amplitude=0", "disturbance.noise_std=0.05",
                     "reference.kind=trapezoid", "reference.move_distance=20", "reference.move_speed=10",
                     "reference.move_accel=40", controller="pid")
    rows = list(csv.DictReader(traj.open()))
    col = {k: np.array([float(r[k]) for r in rows]) for k in ("t", "u", "current", "theta")}
    q = 2 * np.pi / counts
    rng = np.random.default_rng(1)
    out = folder / "encoder.csv"
    np.savetxt(out, np.column_stack([col["t"], col["u"], col["current"] + current_std * rng.standard_normal(len(rows)),
                                     np.round(col["theta"] / q) * q]),
               delimiter=",", header="t,u,i,theta", comments="", fmt="%.12g")
    return out


def test_closed_loop_pid_with_encoder_quantisation_and_current_noise(tmp_path):
    # a 14-bit encoder (16384 counts/turn) and 0.01 A of current noise; the Butterworth cut-off lowered to
    # 0.1 x Nyquist against the quantisation noise of the twice-differentiated position
    log = _quantised_closed_loop(tmp_path, 16384, 0.01)
    res = cli("identify", log, "--columns", "t=t,u=u,i=i,theta=theta", "--base", "authority", "--cutoff", "0.1",
              "--json")
    assert res.returncode == 0, res.stderr
    d = json.loads(res.stdout)
    assert d["method"]["estimates_from"] == "IDIM-LS"  # theta only: multiple shooting is a check
    assert d["method"]["refinement"]["kind"].startswith("multiple shooting")
    assert any("closed-loop" in w for w in d["warnings"])
    for k, e in d["parameters"].items():
        tol = 4 * e["std"] + (0.03 * abs(TRUTH[k]))  # measured: every error within 1.5 std and 1.5 %
        assert abs(e["value"] - TRUTH[k]) <= tol, (k, e)


def test_interval_coverage_and_shrinking_spread():
    """IDIM-IV on open-loop PRBS logs (torque noise 0.3 N m, no load sinusoid, d not logged), seeds 0..11.

    Measured coverage of the 95 % intervals over 20 seeds: T = 2 s: J 0.85, b 0.75, K 0.9, R 0.95, L 1.0,
    friction 0.85, offset 0.95; T = 8 s: J 0.9, b 0.95, K 0.95, R 0.95, L 1.0, friction 1.0, offset 0.85.
    """
    from mpcsmc_cli.ident.fit import identify
    from mpcsmc_cli.ident.log import LogData
    from mpcsmc_cli.ident.scenario_out import base_values
    from mpcsmc_cli.scenario import load_scenario
    from mpcsmc_cli.simulation import simulate

    truth = base_values(load_scenario("authority"))
    errors, hits = {}, {}
    for T, seeds in ((2.0, range(12)), (6.0, range(4))):
        for seed in seeds:
            sc = load_scenario("authority", ["simulation.Ts=0.001", f"simulation.T={T}", "disturbance.amplitude=0",
                                             "open_loop.kind=prbs", "open_loop.u=12", "open_loop.period=100",
                                             f"open_loop.seed={seed}"])
            tr = simulate(sc, "open-loop", seed=seed).trajectory
            log = LogData(path="sim", t=tr["t"], Ts=1e-3, rows=len(tr["t"]), columns={}, sha256="",
                          signals={"u": tr["u"], "i": tr["current"], "omega": tr["omega"]})
            r = identify(log, None, {}, truth, refine="iv")
            assert r.method.estimates_from == "IDIM-IV"
            for k, e in r.parameters.items():
                errors.setdefault((T, k), []).append(e.value - truth[k])
                if T == 2.0:
                    hits.setdefault(k, []).append(e.ci95[0] <= truth[k] <= e.ci95[1])
    for k, h in hits.items():
        assert np.mean(h) >= 0.65, (k, np.mean(h))  # most seeds covered (measured 0.75-1.0 over 20 seeds)
    for k in hits:  # the spread shrinks with the log's length (about 1/sqrt(T): 0.58 from 2 s to 6 s)
        assert np.sqrt(np.mean(np.square(errors[(6.0, k)]))) < np.sqrt(np.mean(np.square(errors[(2.0, k)]))), k


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    d = tmp_path_factory.mktemp("small")
    t = np.arange(1200) * 1e-3
    th = np.sin(7 * t) + 0.1 * np.sin(31 * t)
    i = np.cos(5 * t)
    u = np.sin(11 * t)
    np.savetxt(d / "ok.csv", np.column_stack([t, th, i, u]), delimiter=",", header="t,q,i,u", comments="")
    return d, t, th, i, u


def test_identifiability_refusals(small):
    d, *_ = small
    one_error_line(cli("identify", d / "ok.csv", "--columns", "t=t,theta=q,i=i"), "--fix plant.K")
    one_error_line(cli("identify", d / "ok.csv", "--columns", "t=t,theta=q,i=i", "--free", "plant.L",
                       "--fix", "plant.K=1"), "plant.L", "u, i")
    one_error_line(cli("identify", d / "ok.csv", "--columns", "t=t,theta=q,i=i", "--free",
                       "plant.J,plant.b,plant.K,plant.friction_coulomb"), "scale")
    one_error_line(cli("identify", d / "ok.csv", "--columns", "t=t,theta=q,u=u", "--fix", "plant.K=1"),
                   "current column i")


def test_hygiene_cases(small):
    d, t, th, i, u = small
    args = ("--columns", "t=t,theta=q,i=i", "--fix", "plant.K=1")

    def write(name, *cols):
        np.savetxt(d / name, np.column_stack(cols), delimiter=",", header="t,q,i", comments="")
        return d / name

    rep = t.copy()
    rep[100] = rep[99]
    one_error_line(cli("identify", write("rep.csv", rep, th, i), *args), "line 102", "repeated")
    back = t.copy()
    back[100] = back[98]
    one_error_line(cli("identify", write("back.csv", back, th, i), *args), "earlier")
    nan = th.copy()
    nan[::10] = np.nan
    one_error_line(cli("identify", write("nan.csv", t, nan, i), *args), "NaN")
    one_error_line(cli("identify", write("const.csv", t, th, np.ones_like(t)), *args), "constant")
    jit = t.copy()
    jit[200:] += 0.0007
    one_error_line(cli("identify", write("jit.csv", jit, th, i), *args), "irregular")
    one_error_line(cli("identify", d / "ok.csv", "--columns", "t=t,theta=nosuch"), "no such column")
    # warnings, not errors: a few NaN cells interpolated, a small jitter resampled, an encoder in counts
    few = th.copy()
    few[50] = np.nan
    small_jitter = t + np.where(np.arange(len(t)) % 7 == 3, 5e-5, 0.0)
    counts = np.round(th * 4096 / (2 * np.pi))
    for name, cols, word in (("few.csv", (t, few, i), "interpolated"), ("sj.csv", (small_jitter, th, i), "resampled"),
                             ("counts.csv", (t, counts, i), "counts")):
        res = cli("identify", write(name, *cols), *args)
        assert res.returncode == 0 and "Traceback" not in res.stderr, res.stderr
        assert any(ln.startswith("mpcsmc: warning:") and word in ln for ln in res.stderr.splitlines()), res.stderr


def test_row_budget_is_a_one_line_error(small):
    from mpcsmc_cli.errors import InputError
    from mpcsmc_cli.ident.log import MAX_LOG_SAMPLES, read_log

    d, *_ = small
    assert 1_000_000 < MAX_LOG_SAMPLES < 10_000_000  # millions of rows are read (streamed, 8 bytes a value)
    with pytest.raises(InputError, match="memory budget"):
        read_log(d / "ok.csv", {"t": "t", "theta": "q", "i": "i"}, max_samples=100)


def test_report_of_an_identified_scenario_has_the_identification_section(identified, tmp_path):
    _, _, out, d = identified
    assert (out.parent / "identified.identification.json").is_file()
    res = cli("report", out, "--no-pdf", "--seeds", "1", "--controllers", "pid", "--no-bound", "--set",
              "simulation.T=0.5", "--out", tmp_path / "rep")
    assert res.returncode == 0, res.stderr
    html = (tmp_path / "rep" / "report.html").read_text()
    assert 'id="identification"' in html and d["data"]["sha256"] in html
    assert (tmp_path / "rep" / "figures" / "ident-signals.svg").is_file()
    assert (tmp_path / "rep" / "figures" / "ident-acf.svg").is_file()
    for k in d["parameters"]:
        assert f"<code>{k}</code>" in html


def test_default_simulate_log_at_ts_10ms(tmp_path):
    # mpcsmc simulate's own defaults (Ts = 0.01 s, T = 10 s: 1000 samples, decimation lowered to keep 100)
    res = cli("simulate", "authority", "-c", "open-loop", "--set", "open_loop.kind=prbs", "--set", "open_loop.u=12",
              "--out", tmp_path / "run")
    assert res.returncode == 0, res.stderr
    d = json.loads(cli("identify", tmp_path / "run" / "trajectory.csv", "--json").stdout)
    for k in ("plant.J", "plant.b", "plant.K", "plant.R", "plant.L"):
        assert d["parameters"][k]["value"] == pytest.approx(TRUTH[k], rel=0.02), k


def test_friction_shape_chosen_by_the_residual(tmp_path):
    """Without --base or --fix plant.friction_slope the friction's shape is chosen by the torque equation's
    residual: a PRBS that switches every sample keeps the motor near zero speed, where the authority motor's
    friction 0.2 tanh(5 w) (scenarios/authority.toml, the paper's shape) and the sign-like limit differ; the
    sign-like model left b 3 % and friction_coulomb 6 % off on this log (measured), the chosen tanh(5 w) 0.1 %."""
    log = simulated(tmp_path / "run", "open_loop.kind=prbs", "open_loop.u=10", "simulation.T=2")
    d = json.loads(cli("identify", log, "--json").stdout)
    assert d["method"]["friction_model"]["chosen"] == "tanh(5 w)"
    for k in ("plant.J", "plant.b", "plant.K", "plant.R", "plant.L", "plant.friction_coulomb"):
        assert d["parameters"][k]["value"] == pytest.approx(TRUTH[k], rel=0.02), k


def test_the_sidecar_reads_back_into_the_record_the_report_formats(identified):
    """identify --out writes IdentResult.to_json(series=True); the report reads it back into IdentResult:
    the round trip keeps every key and value (a field the record lost, or one it renamed, fails here)."""
    from mpcsmc_cli.ident.records import IdentResult
    from mpcsmc_cli.ident.scenario_out import SIDECAR_MARK, result_of_sidecar, sidecar_path

    _, _, out, d = identified
    payload = json.loads(sidecar_path(out).read_text())
    rec = result_of_sidecar(payload)
    assert isinstance(rec, IdentResult)
    assert rec.to_json(series=True) == {k: v for k, v in payload.items() if k != SIDECAR_MARK}
    assert rec.to_json() == {k: v for k, v in d.items() if k != "out"}  # the --json without the series
    assert rec.series is not None and set(rec.series.signals()) == {"omega", "theta", "i"}
    assert rec.method.refinement is not None and rec.fit.validation is not None  # (this log: OE and --validate)


def test_every_identification_field_is_described():
    """The records' JSON schema is their documentation: no field without a description (the identification's,
    and the implementation sweep's and the C export's verification, typed in the same change)."""
    import mpcsmc_cli.ident.records as R
    from mpcsmc_cli.export.verify import Verification
    from mpcsmc_cli.implementation_sweep import ImplementationSweep

    for cls in (R.IdentResult, R.ValidationResult, Verification, ImplementationSweep):
        schema = cls.model_json_schema()
        for name, sub in [(cls.__name__, schema), *schema.get("$defs", {}).items()]:
            for field, spec in sub.get("properties", {}).items():
                assert spec.get("description"), (name, field)
