"""``mpcsmc scenario show|schema``: the schema is the loader's, and a partial file inherits the paper.

Expected values come from the loader itself (it must accept the default and
refuse a value past every listed bound), from the bundled files as bytes, and
from ``scenarios/authority.toml``'s own statement that only ``plant.K``
differs from the paper.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mpcsmc_cli.errors import InputError
from mpcsmc_cli.resources import bundled_scenario_path
from mpcsmc_cli.scenario import SECTIONS, Scenario, _toml_value, load_scenario, scenario_from_dict
from mpcsmc_cli.schema import key_specs, scenario_schema, unit_of
from forked_cli import run_mpcsmc  # noqa: E402


def run_cli(*args, cwd=None):
    env = dict(os.environ, COLUMNS="200")
    return run_mpcsmc(["scenario", *args], cwd=cwd, env=env, timeout=120)


def test_schema_lists_every_field_of_every_section_with_its_default():
    sch = scenario_schema()["sections"]
    assert list(sch) == list(SECTIONS)
    defaults = Scenario()
    for name, cls in SECTIONS.items():
        fields = cls.model_fields
        assert list(sch[name]["keys"]) == [f.alias or field for field, f in fields.items()]
        for field, f in fields.items():
            entry = sch[name]["keys"][f.alias or field]
            value = getattr(getattr(defaults, name), field)
            assert entry["default"] == (list(value) if isinstance(value, tuple) else value)
            assert entry["doc"], f"{name}.{field} has no doc"


def _past(bound: float, kind: str, strict: bool):
    """A value just outside a bound (the bound itself when the bound is strict)."""
    if strict:
        return int(bound) if kind == "int" else bound
    step = 1 if kind == "int" else max(1e-6, abs(bound) * 1e-6)
    return bound - step


@pytest.mark.parametrize("section", list(SECTIONS))
def test_every_listed_range_is_what_the_loader_enforces(section):
    """A value on the wrong side of each listed bound, or not among the choices, is refused naming the key."""
    for key, e in scenario_schema()["sections"][section]["keys"].items():
        spec = key_specs(SECTIONS[section])[list(scenario_schema()["sections"][section]["keys"]).index(key)]
        bad = []
        if spec.gt is not None:
            bad.append(_past(spec.gt, spec.kind, strict=True))
            assert f"> {spec.gt:g}" in e["range"]
        if spec.ge is not None:
            bad.append(_past(spec.ge, spec.kind, strict=False))
            assert f">= {spec.ge:g}" in e["range"]
        if spec.le is not None:
            bad.append(spec.le + 1)
            assert f"<= {spec.le:g}" in e["range"]
        if spec.choices:
            bad.append("no-such-choice")
            assert all(repr(c) in e["range"] for c in spec.choices)
        for v in bad:
            if spec.kind == "floats":
                v = [v] * (spec.length or 1)
            with pytest.raises(InputError) as err:
                scenario_from_dict({section: {key: v}})
            assert f"{section}.{key}" in str(err.value)


def test_units_come_from_the_docs():
    assert unit_of("inertia [kg m^2]") == "kg m^2"
    assert unit_of("duration [s]; N = T/Ts samples") == "s"
    assert unit_of("plant integrator") == ""
    keys = scenario_schema()["sections"]
    assert keys["plant"]["keys"]["J"]["unit"] == "kg m^2"
    assert keys["smc"]["keys"]["gamma"]["unit"] == "V/(rad s)"


def test_cli_schema_text_and_json():
    out = run_cli("schema")
    assert out.returncode == 0, out.stderr
    for name in SECTIONS:
        assert f"[{name}]" in out.stdout
    assert "step_value" in out.stdout and "paper's value" in out.stdout
    js = run_cli("schema", "--json")
    assert js.returncode == 0, js.stderr
    assert json.loads(js.stdout) == json.loads(json.dumps(scenario_schema()))


@pytest.mark.parametrize("name", ["paper", "authority"])
def test_show_prints_the_bundled_file(name):
    out = run_cli("show", name)
    assert out.returncode == 0, out.stderr
    assert out.stdout == bundled_scenario_path(name).read_text(encoding="utf-8")


def test_show_resolved_loads_to_the_same_scenario(tmp_path):
    out = run_cli("show", "authority", "--resolved")
    assert out.returncode == 0, out.stderr
    (tmp_path / "a.toml").write_text(out.stdout, encoding="utf-8")
    assert load_scenario(str(tmp_path / "a.toml")) == load_scenario("authority")


def test_show_unknown_is_one_line_exit_2():
    out = run_cli("show", "no-such-scenario")
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and "Traceback" not in out.stderr


def test_a_partial_file_inherits_the_papers_values(tmp_path):
    """authority.toml says only plant.K differs from the paper: a file with just that key is the same scenario."""
    auth = load_scenario("authority")
    text = (f"name = {_toml_value(auth.name)}\ndescription = {_toml_value(auth.description)}\n"
            "[plant]\nK = 0.5\n")
    (tmp_path / "partial.toml").write_text(text, encoding="utf-8")
    assert load_scenario(str(tmp_path / "partial.toml")) == auth
