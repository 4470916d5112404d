"""Scenarios: bundled names, the paper's values, --set overrides parsed as TOML,
validation, and the dump/load round trip.

Sources: the paper (Kien 2025, §2.1-§4.1) for the values of `paper`; the issue's
key contract (item 2); TOML semantics (tomllib, the standard library) for the
override parser; the bad-input table of tests/test_bad_input.py covers the CLI
error lines at large, here only the library behaviour is checked.
"""

from __future__ import annotations

import tomllib

import pytest

from mpcsmc_cli.errors import InputError
from mpcsmc_cli.resources import bundled_scenario_names, bundled_scenario_path
from mpcsmc_cli.scenario import (
    SECTIONS,
    Scenario,
    dump_scenario,
    load_scenario,
    parse_override,
    readings,
    scenario_from_dict,
    scenario_to_dict,
    section_keys,
)

CONTRACT = {
    "plant": ["J", "b", "K", "R", "L", "friction_coulomb", "friction_slope"],
    "actuator": ["u_max"],
    "reference": ["kind", "amplitudes", "frequencies"],
    "disturbance": ["amplitude", "frequency", "noise_std", "seed"],
    "simulation": ["Ts", "T", "integrator"],
    "mpc": ["Np", "Nc", "Q", "R", "tracking", "linearization"],
    "smc": ["lambda", "eta", "gamma", "k0", "k_max", "k_star", "surface", "adaptation"],
    "hybrid": ["alpha"],
    "pid": ["kp", "ki", "kd", "anti_windup", "derivative_filter"],
}


def test_bundled_names():
    names = bundled_scenario_names()
    assert "paper" in names and "authority" in names
    assert bundled_scenario_path("paper").name == "paper.toml"
    assert bundled_scenario_path("nope") is None


def test_section_and_key_contract():
    # issue item 2: these names are a contract
    assert set(CONTRACT) <= set(SECTIONS)
    for section, keys in CONTRACT.items():
        assert set(keys) <= set(section_keys(section)), section


def test_paper_scenario_holds_the_paper():
    sc = load_scenario("paper")
    assert sc.name == "paper"
    # §2.1
    p = sc.plant
    assert (p.J, p.b, p.K, p.R, p.L, p.friction_coulomb, p.friction_slope) == (0.01, 0.1, 0.01, 1.0, 0.5, 0.2, 5.0)
    # §2.2
    assert sc.actuator.u_max == 24.0
    assert (sc.reference.kind, sc.reference.amplitudes, sc.reference.frequencies) == ("sines", (10.0, 5.0), (0.5, 1.2))
    # §4.1: d = 0.5 sin(3t) + 0.3 randn(); Ts = 0.01, T = 10, forward Euler, x(0) = 0
    d = sc.disturbance
    assert (d.amplitude, d.frequency, d.noise_std) == (0.5, 3.0, 0.3)
    s = sc.simulation
    assert (s.Ts, s.T, s.integrator, s.x0) == (0.01, 10.0, "euler", (0.0, 0.0, 0.0))
    assert sc.n_steps == 1000
    # §3.1-3.3
    assert (sc.mpc.Np, sc.mpc.Nc, sc.mpc.Q, sc.mpc.R) == (20, 10, (100.0, 10.0, 1.0), 0.1)
    m = sc.smc
    assert (m.lam, m.eta, m.gamma, m.k0, m.k_max) == ((5.0, 3.0, 1.0), 0.5, 2.5, 15.0, 50.0)
    assert sc.hybrid.alpha == 0.7
    assert (sc.pid.kp, sc.pid.ki, sc.pid.kd) == (50.0, 20.0, 5.0)
    # every reading the paper leaves open is written in the file with a comment (issue item 2)
    lines = bundled_scenario_path("paper").read_text().splitlines()
    for key in ("tracking", "linearization", "surface", "adaptation", "anti_windup", "derivative_filter"):
        i = next(n for n, ln in enumerate(lines) if ln.startswith(key + " "))
        context = " ".join(lines[max(0, i - 6): i + 1]).lower()
        assert "#" in lines[i] or "reading" in context, key


def test_authority_differs_from_paper_only_in_K():
    a, p = load_scenario("authority"), load_scenario("paper")
    assert a.plant.K == 0.5
    assert a.model_copy(update=dict(name="paper", description=p.description, plant=p.plant)) == p


def test_load_by_path_and_defaults(tmp_path):
    f = tmp_path / "mine.toml"
    f.write_text("[plant]\nK = 0.2\n")
    sc = load_scenario(str(f))
    assert sc.name == "mine"  # file stem when no name is given
    assert sc.plant.K == 0.2
    assert sc.plant.J == 0.01  # left-out keys take the paper's values
    assert sc.mpc == load_scenario("paper").mpc


@pytest.mark.parametrize("text,expected", [
    ("mpc.Q=[100,10,1]", ("mpc", "Q", [100, 10, 1])),
    ("plant.K=0.5", ("plant", "K", 0.5)),
    ("mpc.Np=30", ("mpc", "Np", 30)),
    ("mpc.tracking=output", ("mpc", "tracking", "output")),  # bare word: a string
    ('mpc.tracking="state"', ("mpc", "tracking", "state")),  # TOML string
    ("simulation.x0 = [0.1, 0, 0]", ("simulation", "x0", [0.1, 0, 0])),
    ("disturbance.noise_std=0", ("disturbance", "noise_std", 0)),
    ("simulation.T=1e1", ("simulation", "T", 10.0)),
])
def test_override_values_parse_as_toml(text, expected):
    assert parse_override(text) == expected


def test_set_q_override_reaches_the_scenario():
    sc = load_scenario("paper", ["mpc.Q=[1,2,3]", "mpc.tracking=output", "plant.K=0.5", "smc.lambda=[1,2,3]"])
    assert sc.mpc.Q == (1.0, 2.0, 3.0)
    assert all(isinstance(q, float) for q in sc.mpc.Q)
    assert sc.mpc.tracking == "output"
    assert sc.plant.K == 0.5
    assert sc.smc.lam == (1.0, 2.0, 3.0)
    assert load_scenario("paper", ["mpc.Q=[100,10,1]"]).mpc.Q == (100.0, 10.0, 1.0)


@pytest.mark.parametrize("override,key", [
    ("plant.Kx=1", "plant.Kx"),
    ("plnt.K=1", "plnt.K"),
    ("plant.K=-1", "plant.K"),
    ("plant.K=nan", "plant.K"),
    ("plant.K=inf", "plant.K"),
    ("plant.K=abc", "plant.K"),
    ("mpc.Q=[1,2]", "mpc.Q"),
    ("mpc.Np=2.5", "mpc.Np"),
    ("mpc.Nc=30", "mpc.Nc"),  # Nc > Np
    ("mpc.tracking=outptu", "mpc.tracking"),
    ("simulation.T=0.015", "simulation.T"),  # T/Ts not an integer
    ("hybrid.alpha=1.5", "hybrid.alpha"),
    ("smc.k0=60", "smc.k0"),  # above k_max
    ("actuator.u_max=0", "actuator.u_max"),
])
def test_bad_values_are_input_errors_naming_the_key(override, key):
    with pytest.raises(InputError) as info:
        load_scenario("paper", [override])
    assert info.value.key == key
    assert "\n" not in info.value.one_line()


@pytest.mark.parametrize("text", ["plant.K", "K=1", "plant.K=", "a.b.c=1"])
def test_malformed_overrides(text):
    with pytest.raises(InputError):
        parse_override(text)


def test_unknown_section_and_key_in_a_file(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[plantt]\nK = 1\n")
    with pytest.raises(InputError, match="unknown section"):
        load_scenario(str(f))
    f.write_text("[plant]\nKK = 1\n")
    with pytest.raises(InputError, match="plant.KK"):
        load_scenario(str(f))
    f.write_text("[plant\nK = 1\n")
    with pytest.raises(InputError, match="TOML"):
        load_scenario(str(f))
    with pytest.raises(InputError):
        load_scenario(str(tmp_path / "missing.toml"))
    with pytest.raises(InputError, match="bundled"):
        load_scenario("papr")


@pytest.mark.parametrize("name,overrides", [
    ("paper", []),
    ("authority", []),
    ("paper", ["mpc.Q=[1,2,3]", "mpc.tracking=output", "smc.surface=paper-literal", "simulation.integrator=rk4",
               'reference.kind="step"', "reference.step_value=0.3", "pid.anti_windup=clamp", "smc.adaptation=sigma"]),
])
def test_dump_load_round_trip(name, overrides, tmp_path):
    sc = load_scenario(name, overrides)
    text = dump_scenario(sc)
    tomllib.loads(text)  # valid TOML
    f = tmp_path / "dumped.toml"
    f.write_text(text)
    back = load_scenario(str(f))
    assert back == sc
    assert dump_scenario(back) == text  # a fixed point
    assert scenario_to_dict(back) == scenario_to_dict(sc)
    assert "lambda" in scenario_to_dict(sc)["smc"]


def test_scenario_from_dict_and_readings():
    sc = scenario_from_dict({"mpc": {"tracking": "output"}, "smc": {"surface": "paper-literal"}})
    assert isinstance(sc, Scenario)
    r = readings(sc)
    assert r["mpc.tracking"] == "output"
    assert r["smc.surface"] == "paper-literal"
    assert r["smc.adaptation"] == "integral"
    assert r["simulation.integrator"] == "euler"


def test_round_trip_of_a_csv_reference_scenario_from_another_folder(tmp_path):
    (tmp_path / "sc").mkdir()
    (tmp_path / "sc" / "r.csv").write_text("t,r\n0,0\n1,1\n20,2\n")
    (tmp_path / "sc" / "s.toml").write_text('[reference]\nkind = "csv"\nfile = "r.csv"\n')
    sc = load_scenario(str(tmp_path / "sc" / "s.toml"))
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "scenario.toml").write_text(dump_scenario(sc))
    back = load_scenario(str(tmp_path / "run" / "scenario.toml"))
    from mpcsmc_cli.reference import sample_reference

    a = sample_reference(sc.reference, 0.01, 100, base_dir=sc.base_dir)
    b = sample_reference(back.reference, 0.01, 100, base_dir=back.base_dir)
    assert list(a.r) == list(b.r)


def test_a_horizon_of_1e308_is_a_one_line_error_not_an_overflow():
    """nmpc.horizon / Ts = inf: round() of it raised OverflowError (a traceback) before the range was checked."""
    with pytest.raises(InputError) as err:
        load_scenario("paper", ["nmpc.horizon=1e308"])
    assert err.value.key == "nmpc.horizon" and "must span 1 to 100000 samples" in err.value.reason


@pytest.mark.parametrize("override, key, value, reason", [
    # an element out of range: pydantic's location is the element, the message names the key and the list as written
    ("mpc.Q=[1,-2,3]", "mpc.Q", [1, -2, 3], "must be >= 0"),
    ("reference.frequencies=[1,nan]", "reference.frequencies", None, "must be a finite number"),
    # an integer key given 0.0 shows the integer it was read as (as the hand-written checks did)
    ("mpc.Np=0.0", "mpc.Np", 0, "must be >= 1"),
    # a rule of one section (a model_validator) names its key inside the section
    ("smc.k0=60", "smc.k0", 60.0, "must be <= smc.k_max = 50"),
    ("uncertainty.K={rel=0.2,low=1}", "uncertainty.K", {"rel": 0.2, "low": 1}, "give either rel or low and high"),
])
def test_validation_errors_map_to_the_key_and_the_value_as_written(override, key, value, reason):
    with pytest.raises(InputError) as err:
        load_scenario("paper", [override])
    assert err.value.key == key and err.value.reason.startswith(reason)
    if value is not None:
        assert err.value.value == value


def test_sections_are_frozen_records_that_refuse_unknown_keys():
    from pydantic import ValidationError

    from mpcsmc_cli.scenario import PlantParams

    p = PlantParams()
    with pytest.raises(ValidationError):
        p.J = 2.0
    with pytest.raises(ValidationError):
        PlantParams(j=0.02)
    assert p.model_copy(update={"J": 0.02}).J == 0.02 and p.J == 0.01
