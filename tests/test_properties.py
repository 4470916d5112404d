"""Property-based tests over valid scenarios (issue 7), with hypothesis.

For any scenario the loader accepts (short runs: at most 30 samples):

* |u_k| <= u_max at every sample, for every controller;
* the adaptive gain stays within [k0, k_max] wherever the SMC law runs;
* every metric is finite and non-negative where it is defined (k_final and
  k_peak only with an SMC law), and ISE/IAE/ITAE equal the paper's sums over
  the recorded trajectory (recomputed here);
* the loader round-trips: dump_scenario(sc) loaded again (from the text and
  from a file) gives an equal scenario, for values well outside the paper's.

Examples per property: 25 (``MPCSMC_HYPOTHESIS_EXAMPLES=400`` for a longer hunt).
The MPC uses the ``fast`` solver here (the CVXPY path compiles a problem per
run; it is compared against the fast one in tests/test_mpc.py).
"""

from __future__ import annotations

import math
import os
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from mpcsmc_cli.controllers import CONTROLLER_NAMES, USES_SMC
from mpcsmc_cli.metrics import METRIC_NAMES
from mpcsmc_cli.scenario import (MAX_RATE_PER_SAMPLE, MAX_RK4_STEPS, dump_scenario, load_scenario, scenario_from_dict,
                                 scenario_to_dict)
from mpcsmc_cli.simulation import simulate

DATA = Path(__file__).parent / "data"
SETTINGS = settings(max_examples=int(os.environ.get("MPCSMC_HYPOTHESIS_EXAMPLES", 25)), deadline=None, suppress_health_check=[HealthCheck.too_slow])


def fl(lo, hi):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@st.composite
def sim_scenarios(draw):
    """Raw scenario mappings inside the validated ranges, with physically plausible magnitudes
    (forward Euler may still be unstable for some draws: a diverged run must obey the same rules)."""
    Ts = draw(st.sampled_from([0.005, 0.01, 0.02]))
    n = draw(st.integers(1, 30))
    Np = draw(st.integers(1, 15))
    kind = draw(st.sampled_from(["sines", "step", "csv"]))
    n_sines = draw(st.integers(1, 3))
    k0 = draw(fl(0.0, 40.0))
    ref = {"kind": kind}
    if kind == "sines":
        ref["amplitudes"] = draw(st.lists(fl(-20, 20), min_size=n_sines, max_size=n_sines))
        ref["frequencies"] = draw(st.lists(fl(0, 5), min_size=n_sines, max_size=n_sines))
    elif kind == "step":
        ref["step_value"] = draw(fl(-10, 10))
        ref["step_time"] = draw(fl(0, 0.2))
    else:
        ref["file"] = "reference_ok.csv"
    return {
        "name": "prop",
        "plant": {"J": draw(fl(0.002, 0.1)), "b": draw(fl(0, 0.5)), "K": draw(fl(0.005, 1.0)),
                  "R": draw(fl(0.2, 5.0)), "L": draw(fl(0.05, 1.0)),
                  "friction_coulomb": draw(fl(0, 0.5)), "friction_slope": draw(fl(0, 10))},
        "actuator": {"u_max": draw(fl(0.5, 48.0))},
        "reference": ref,
        "disturbance": {"amplitude": draw(fl(-1, 1)), "frequency": draw(fl(0, 10)),
                        "noise_std": draw(fl(0, 0.5)), "seed": draw(st.integers(0, 2**32))},
        "simulation": {"Ts": Ts, "T": n * Ts, "integrator": draw(st.sampled_from(["euler", "rk4"])),
                       "substeps": draw(st.integers(1, 4)),
                       "x0": draw(st.lists(fl(-2, 2), min_size=3, max_size=3))},
        "mpc": {"Np": Np, "Nc": draw(st.integers(1, Np)), "Q": [draw(fl(1e-3, 200)), draw(fl(0, 50)), draw(fl(0, 5))],
                "R": draw(fl(0.01, 2.0)), "tracking": draw(st.sampled_from(["output", "state"])),
                "linearization": draw(st.sampled_from(["online", "constant"])), "solver": "fast",
                "fail_every": draw(st.integers(0, 4))},
        "smc": {"lambda": draw(st.lists(fl(-10, 10), min_size=3, max_size=3)), "eta": draw(fl(0.01, 2.0)),
                "gamma": draw(fl(0.1, 20.0)), "k0": k0, "k_max": k0 + draw(fl(1e-3, 60.0)),
                "k_star": draw(fl(0, 100.0)), "surface": draw(st.sampled_from(["error-derivatives", "paper-literal"])),
                "adaptation": draw(st.sampled_from(["integral", "sigma"])), "sigma": draw(fl(0, 5.0))},
        "hybrid": {"alpha": draw(fl(0, 1))},
        "pid": {"kp": draw(fl(-100, 200)), "ki": draw(fl(-50, 100)), "kd": draw(fl(-10, 20)),
                "anti_windup": draw(st.sampled_from(["none", "clamp"])), "derivative_filter": draw(fl(0, 0.1))},
    }


# found by hypothesis: forward Euler unstable (1 - Ts b/J = -4), the state leaves the bound after the last sample
_EULER_UNSTABLE = {
    "name": "prop", "plant": {"J": 0.002, "b": 0.5, "K": 1.0, "R": 1.0, "L": 1.0, "friction_coulomb": 0.0,
                              "friction_slope": 0.0},
    "actuator": {"u_max": 1.0}, "reference": {"kind": "csv", "file": "reference_ok.csv"},
    "disturbance": {"amplitude": 0.0, "frequency": 0.0, "noise_std": 0.0, "seed": 0},
    "simulation": {"Ts": 0.02, "T": 0.2, "integrator": "euler", "substeps": 1, "x0": [0.0, 0.0, 1.0]},
    "mpc": {"Np": 1, "Nc": 1, "Q": [1.0, 0.0, 0.0], "R": 1.0, "tracking": "output", "linearization": "online",
            "solver": "fast", "fail_every": 0},
    "smc": {"lambda": [0.0, 0.0, 0.0], "eta": 1.0, "gamma": 1.0, "k0": 0.0, "k_max": 1.0, "k_star": 0.0,
            "surface": "error-derivatives", "adaptation": "integral", "sigma": 0.0},
    "hybrid": {"alpha": 0.0}, "pid": {"kp": 0.0, "ki": 0.0, "kd": 0.0, "anti_windup": "none", "derivative_filter": 0.0},
}


@SETTINGS
@given(raw=sim_scenarios())
@example(raw=_EULER_UNSTABLE)
def test_every_controller_respects_the_box_the_gain_limits_and_gives_sound_metrics(raw):
    sc = scenario_from_dict(raw, source="<hypothesis>", base_dir=str(DATA))
    u_max, smc = sc.actuator.u_max, sc.smc
    for controller in CONTROLLER_NAMES:
        with np.errstate(all="ignore"):  # an Euler-unstable draw may overflow on its way out
            res = simulate(sc, controller)
        tr = res.trajectory
        n = len(tr["t"])
        assert res.status in ("ok", "diverged")
        # a run that completes keeps every sample; one that diverges keeps those before it left the
        # bound, all of them when it left after the last (the state after sample N-1 is checked too)
        assert n == sc.n_steps if res.status == "ok" else n <= sc.n_steps
        u = tr["u"]
        assert np.all(np.isfinite(u)), controller
        assert np.all(np.abs(u) <= u_max), (controller, float(np.abs(u).max()), u_max)
        k = tr["k"]
        if controller in USES_SMC:
            assert np.all(np.isfinite(k)), controller
        k = k[np.isfinite(k)]  # the mpc controller runs the SMC law only as its fallback
        assert np.all(k >= smc.k0) and np.all(k <= smc.k_max), (controller, k.min(), k.max())
        if len(k):
            assert k[0] == smc.k0
        m = res.metrics
        assert set(METRIC_NAMES) <= set(m)
        if res.status != "ok":  # not meaningful: NaN (never a small figure), but for the fallback count
            assert all(math.isnan(m[name]) for name in METRIC_NAMES if name != "mpc_fallbacks"), controller
            assert m["mpc_fallbacks"] == int(np.count_nonzero(tr["fallback"]))
            continue
        for name in METRIC_NAMES:
            if name in ("k_final", "k_peak") and controller not in USES_SMC and not len(k):
                assert math.isnan(m[name]), (controller, name)
                continue
            assert math.isfinite(m[name]) and m[name] >= 0, (controller, name, m[name])
        e = tr["r"] - tr["theta"]
        Ts = sc.simulation.Ts
        assert math.isclose(m["ISE"], float(np.sum(e * e)) * Ts, rel_tol=1e-12, abs_tol=1e-300)
        assert math.isclose(m["IAE"], float(np.sum(np.abs(e))) * Ts, rel_tol=1e-12, abs_tol=1e-300)
        assert math.isclose(m["ITAE"], float(np.sum(tr["t"] * np.abs(e))) * Ts, rel_tol=1e-12, abs_tol=1e-300)
        assert m["time_in_saturation"] <= n * Ts * (1 + 1e-12)
        assert m["mpc_fallbacks"] == int(np.count_nonzero(tr["fallback"]))


# ---------------------------------------------------------------------------
# Loader round trip, over wide ranges of every key
# ---------------------------------------------------------------------------

TEXT = st.text(st.characters(blacklist_categories=("Cs",)), max_size=30)


@st.composite
def any_valid_scenarios(draw):
    """Any mapping the loader must accept: extreme magnitudes, odd strings, subsets of sections."""
    big = 1e300
    pos = st.floats(1e-300, big, allow_nan=False, allow_infinity=False)
    nonneg = st.one_of(st.just(0.0), pos)
    anyf = fl(-big, big)
    Ts = draw(st.sampled_from([0.001, 0.01, 0.1, 0.25]))
    Np = draw(st.integers(1, 200))
    k0 = draw(st.floats(0, 1e6))
    bound = draw(st.floats(1e-3, 1e300))
    # issue 10: the loader refuses a motor whose fastest rate times Ts overflows the arithmetic
    # (rate * Ts > MAX_RATE_PER_SAMPLE): J and L are raised to what the other values allow
    mid = st.one_of(st.just(0.0), st.floats(1e-300, 1e100))
    b_, K_, R_, fc, fs = draw(mid), draw(st.floats(1e-300, 1e100)), draw(st.floats(1e-300, 1e100)), draw(mid), draw(mid)
    Ts_any = max(Ts, 0.01)  # the drawn Ts, or the default one if [simulation] is left out
    J_ = max(draw(pos), 1.01 * (b_ + fc * fs + K_) * Ts_any / MAX_RATE_PER_SAMPLE)
    L_ = max(draw(pos), 1.01 * (K_ + R_) * Ts_any / MAX_RATE_PER_SAMPLE)
    integrator = draw(st.sampled_from(["euler", "rk4"]))
    substeps = draw(st.integers(1, 1000))
    n_max = 10**6 if integrator == "euler" else MAX_RK4_STEPS // substeps  # the RK4 work budget
    sections = {
        "plant": {"J": J_, "b": b_, "K": K_, "R": R_, "L": L_, "friction_coulomb": fc, "friction_slope": fs},
        "actuator": {"u_max": draw(pos)},
        "reference": {"kind": draw(st.sampled_from(["sines", "step"])),
                      # |a| w^3 (the third derivative the SMC uses) must be a float
                      "amplitudes": [draw(fl(-1e150, 1e150))], "frequencies": [draw(st.floats(0, 1e50))],
                      "step_value": draw(anyf), "step_time": draw(nonneg),
                      "file": draw(TEXT.filter(lambda f: "\x00" not in f))},  # NUL: InputError
        "disturbance": {"amplitude": draw(anyf), "frequency": draw(nonneg), "noise_std": draw(nonneg),
                        "seed": draw(st.integers(0, 2**63 - 1))},
        "simulation": {"Ts": Ts, "T": Ts * draw(st.integers(1, n_max)),
                       "integrator": integrator, "substeps": substeps,
                       "x0": draw(st.lists(st.floats(-bound, bound), min_size=3, max_size=3)),
                       "divergence_bound": bound},
        "mpc": {"Np": Np, "Nc": draw(st.integers(1, Np)), "Q": [draw(pos), draw(nonneg), draw(nonneg)],
                "R": draw(pos), "tracking": draw(st.sampled_from(["output", "state"])),
                "linearization": draw(st.sampled_from(["online", "constant"])),
                "solver": draw(st.sampled_from(["fast", "cvxpy"])), "fail_every": draw(st.integers(0, 10**9))},
        "smc": {"lambda": draw(st.lists(anyf, min_size=3, max_size=3)), "eta": draw(pos), "gamma": draw(pos),
                "k0": k0, "k_max": k0 + draw(st.floats(1e-9, 1e6)), "k_star": draw(nonneg),
                "surface": draw(st.sampled_from(["error-derivatives", "paper-literal"])),
                "adaptation": draw(st.sampled_from(["integral", "sigma"])), "sigma": draw(nonneg)},
        "hybrid": {"alpha": draw(st.floats(0, 1))},
        "pid": {"kp": draw(anyf), "ki": draw(anyf), "kd": draw(anyf),
                "anti_windup": draw(st.sampled_from(["none", "clamp"])), "derivative_filter": draw(nonneg)},
    }
    keep = draw(st.sets(st.sampled_from(sorted(sections))))
    raw = {name: sections[name] for name in sorted(keep)}
    raw["name"] = draw(TEXT)
    if draw(st.booleans()):
        raw["description"] = draw(TEXT)
    return raw


@SETTINGS
@given(raw=any_valid_scenarios())
def test_loader_round_trips(raw, tmp_path_factory):
    sc = scenario_from_dict(raw, source="<hypothesis>")
    text = dump_scenario(sc)
    again = scenario_from_dict(tomllib.loads(text), source="<dump>")
    assert again == sc
    assert scenario_to_dict(again) == scenario_to_dict(sc)
    assert dump_scenario(again) == text  # dumping is a fixed point
    # and through a file and the public loader (which reads UTF-8)
    path = tmp_path_factory.mktemp("rt") / "s.toml"
    path.write_text(text, encoding="utf-8")
    assert load_scenario(str(path)) == sc


def test_round_trip_of_the_bundled_scenarios():
    for name in ("paper", "authority"):
        sc = load_scenario(name)
        assert scenario_from_dict(tomllib.loads(dump_scenario(sc))) == sc


def test_a_nul_character_in_a_path_is_rejected_by_the_loader():
    from mpcsmc_cli.errors import InputError

    for kind in ("sines", "csv"):
        with pytest.raises(InputError, match="reference.file"):
            scenario_from_dict({"reference": {"kind": kind, "file": "a\x00b"}})


def test_a_cost_that_tracks_nothing_is_rejected_by_the_loader():
    from mpcsmc_cli.errors import InputError

    for q, tracking in (([0.0, 0.0, 0.0], "state"), ([0.0, 10.0, 1.0], "output")):
        with pytest.raises(InputError, match="mpc.Q"):
            scenario_from_dict({"mpc": {"Q": q, "tracking": tracking}})


def test_mpc_core_builds_when_no_state_is_weighted():
    """With W = 0 the cost is R Σ u² alone, so the optimal moves are U = 0 (analytic). The loader
    refuses such a cost (it tracks nothing), but the core must still build (fixed in 8c48f9d)."""
    from mpcsmc_cli.controllers.mpc import MPCCore
    from mpcsmc_cli.reference import sample_reference

    sc = load_scenario("paper", ["simulation.T=0.1"]).with_updates(mpc={"Q": (0.0, 0.0, 0.0)})  # not re-validated
    ref = sample_reference(sc.reference, sc.simulation.Ts, sc.n_steps + sc.mpc.Np + 1)
    core = MPCCore(sc, ref)
    U = core.solve_moves(0, (0.1, 0.2, 0.3))
    np.testing.assert_allclose(U, np.zeros(sc.mpc.Nc), atol=1e-12)
