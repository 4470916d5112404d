"""Issue 10, property: random valid and near-valid scenarios, driven through all four
commands (in process, Typer's CliRunner), never let an exception escape.

Every outcome must be a documented one: exit 0 (ran), 2 (refused with one line: bad
input) or 3 (`simulate`: the run diverged). Runs are short (T <= 0.1 s) and examples few,
so this stays cheap; MPCSMC_HYPOTHESIS_EXAMPLES scales them.
"""

from __future__ import annotations

import os
import tempfile

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from mpcsmc_cli.cli import app
from mpcsmc_cli.scenario import SECTIONS, section_keys
from mpcsmc_cli.schema import key_specs

N = int(os.environ.get("MPCSMC_HYPOTHESIS_EXAMPLES", 25))
FAST = settings(max_examples=max(3, N // 2), deadline=None, suppress_health_check=list(HealthCheck))
SLOW = settings(max_examples=max(2, N // 8), deadline=None, suppress_health_check=list(HealthCheck))

#: keys whose size sets the cost of a run: drawn from small sets only
COSTLY = {
    "simulation.T": ["0.02", "0.05", "0.1", "0", "-1", "0.013"],
    "simulation.Ts": ["0.001", "0.01", "0.05", "0.1", "0", "1e-9"],
    "simulation.substeps": ["1", "4", "0", "1e9", "2.5"],
    "mpc.Np": ["1", "5", "20", "200", "10000", "0", "1.5"],
    "mpc.Nc": ["1", "3", "10", "10000", "0"],
    "reference.file": ['""', '"nope.csv"', '"/dev/zero"', '"/"'],
}
SKIP = {"name", "description"}

numbers = st.one_of(
    st.sampled_from(["0", "-0.0", "1", "-1", "1e-300", "1e300", "-1e300", "1e308", "5e-324", "1" + "0" * 400,
                     "nan", "inf", "-inf", "0.5", "24", "100"]),
    st.floats(-1e6, 1e6, allow_nan=False).map(repr),
    st.floats(1e-12, 1e12).map(lambda x: f"{x:.3g}"),
    st.integers(-10, 10**20).map(str),
)
values = st.one_of(
    numbers,
    st.lists(numbers, min_size=0, max_size=4).map(lambda xs: "[" + ",".join(xs) + "]"),
    st.sampled_from(['"x"', "true", "[[1]]", "[1,[2]]", '"rk4"', '"cvxpy"', '"output"', '"sigma"', '"clamp"',
                     '"paper-literal"', '"step"', '"constant"', "{a=1}"]),
)
KEYS = [f"{s}.{k}" for s in SECTIONS for k in section_keys(s)]


def _field(key: str):
    """The :class:`~mpcsmc_cli.schema.KeySpec` behind ``section.key`` (read from its pydantic field)."""
    section, name = key.split(".", 1)
    for spec in key_specs(SECTIONS[section]):
        if spec.toml == name:
            return spec
    raise KeyError(key)


@st.composite
def plausible(draw, key: str) -> str:
    """A valid-looking value: the paper's default scaled by a power of ten, or another choice."""
    f = spec = _field(key)
    if spec.kind == "str":
        return '"' + draw(st.sampled_from(list(spec.choices or [f.default]))) + '"'
    scale = 10.0 ** draw(st.integers(-4, 4))
    sign = draw(st.sampled_from([1.0, 1.0, 1.0, -1.0]))
    if spec.kind == "floats":
        return "[" + ",".join(repr(sign * scale * v if v else scale - 1) for v in f.default) + "]"
    if spec.kind == "int":
        return str(max(0, int(f.default) + draw(st.integers(-2, 3))))
    return repr(sign * scale * (f.default or 1.0))


@st.composite
def overrides(draw):
    out = []
    for key in draw(st.lists(st.sampled_from(KEYS), min_size=1, max_size=5, unique=True)):
        if key in COSTLY:
            value = draw(st.sampled_from(COSTLY[key]))
        else:
            value = draw(st.one_of(plausible(key), plausible(key), values))  # mostly valid, some near-valid
        out += ["--set", f"{key}={value}"]
    if not any(a.startswith("simulation.T=") for a in out):
        out += ["--set", "simulation.T=0.05"]
    return out


def check(result, allowed=(0, 2)):
    from hypothesis import event

    event(f"exit {result.exit_code}")
    exc = result.exception
    assert exc is None or isinstance(exc, SystemExit), (type(exc), exc, result.output)
    assert result.exit_code in allowed, (result.exit_code, result.output)
    if result.exit_code == 2:
        err = result.stderr if hasattr(result, "stderr") else result.output
        assert "mpcsmc: error: " in err, err


runner = CliRunner()


@FAST
@given(sets=overrides(), controller=st.sampled_from(["hybrid", "mpc", "smc", "pid", "open-loop"]))
def test_simulate_never_raises(sets, controller):
    check(runner.invoke(app, ["simulate", "-c", controller, *sets, "--json"]), allowed=(0, 2, 3))


@FAST
@given(sets=overrides())
def test_analyze_never_raises(sets):
    check(runner.invoke(app, ["analyze", "--no-bound", *sets]), allowed=(0, 1, 2))  # 1: a check failed (the gate)


@SLOW
@given(sets=overrides())
def test_compare_never_raises(sets):
    check(runner.invoke(app, ["compare", "--seeds", "2", "--no-bound", "-j", "1", "--controllers", "hybrid,pid",
                              *sets]))


@SLOW
@given(sets=overrides())
def test_report_never_raises(sets):
    with tempfile.TemporaryDirectory() as d:
        check(runner.invoke(app, ["report", "--seeds", "1", "--no-pdf", "-j", "1", "--controllers", "pid",
                                  *sets, "--out", os.path.join(d, "rep")]))
