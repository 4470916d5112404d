"""The typed results and their JSON: round trips, and the files' shape kept from before the typing.

``tests/data/keys-*-paper-T2.json`` are the key paths (``.a.b``, ``[]`` for the
elements of a list) of ``comparison.json`` and ``analysis.json`` written by
``mpcsmc compare paper --baseline pid --seeds 2 --set simulation.T=2 --out DIR``
on main c469db1, before the comparison and the analysis were typed: other
tools read these files, so the typed results must write the same keys.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from mpcsmc_cli.analysis import analyze
from mpcsmc_cli.comparison import run_comparison
from mpcsmc_cli.analysis.records import Analysis, read_analysis_file
from mpcsmc_cli.results import (
    Check, Comparison, Flag, MetricStats, PaperTable, dumps_json, read_comparison_file, save_comparison,
)
from mpcsmc_cli.studies.compare import load_comparison
from mpcsmc_cli.scenario import load_scenario

DATA = Path(__file__).parent / "data"


def key_paths(obj, prefix: str = "") -> set[str]:
    """Every key path of a JSON value (list elements under ``[]``)."""
    out: set[str] = set()
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.add(f"{prefix}.{k}")
            out |= key_paths(v, f"{prefix}.{k}")
    elif isinstance(obj, list):
        for v in obj:
            if isinstance(v, (dict, list)):
                out |= key_paths(v, prefix + "[]")
    return out


def round_trip_json(x):
    """to_json, through the JSON text the files hold, and back."""
    return type(x).from_json(json.loads(dumps_json(x.to_json())))


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """The fixture's command, as a library call: comparison, analysis, and their folder."""
    sc = load_scenario("paper", ["simulation.T=2"])
    analysis = analyze(sc)
    comparison = run_comparison(sc, ["hybrid", "mpc", "smc", "pid", "open-loop"], "pid", 2, jobs=1,
                                overrides=["simulation.T=2"], bound=analysis.bound)
    dest = tmp_path_factory.mktemp("cmp") / "out"
    save_comparison(comparison, None, dest, analysis=analysis)
    return comparison, analysis, dest


def test_comparison_round_trips(saved):
    comparison, _, _ = saved
    assert comparison.paper is not None and comparison.bound is not None
    back = round_trip_json(comparison)
    assert back == comparison
    assert back.to_json() == comparison.to_json()
    assert back.runs is None and comparison.runs is not None  # the runs are not part of the JSON


def test_analysis_round_trips(saved):
    _, analysis, _ = saved
    assert analysis.bound is not None and analysis.checks and isinstance(analysis.checks[0], Check)
    assert round_trip_json(analysis) == analysis


def test_parts_round_trip():
    m = MetricStats(mean=1.5, ci95=(1.0, 2.0), values=(1.0, 2.0))
    assert MetricStats.from_json(m.to_json()) == m
    assert MetricStats.from_json({"mean": None, "ci95": None, "values": [None]}).to_json() == \
        {"mean": None, "ci95": None, "values": [None]}
    for f in (Flag(kind="diverged", controller="pid", detail="left the bound", seed=3),
              Flag(kind="worse_than_open_loop", controller="smc", detail="smc ISE 2 > 1", metric="ISE", mean=2.0, open_loop_mean=1.0,
                   significant=True)):
        assert Flag.from_json(f.to_json()) == f
    assert list(Flag(kind="diverged", controller="pid", detail="x", seed=1).to_json()) == ["kind", "controller", "seed", "detail"]
    assert Analysis.from_json(Analysis().to_json()) == Analysis()


def test_saved_files_keep_the_keys_of_main(saved):
    _, _, dest = saved
    for name in ("comparison", "analysis"):
        expected = set(json.loads((DATA / f"keys-{name}-paper-T2.json").read_text()))
        got = key_paths(json.loads((dest / f"{name}.json").read_text()))
        assert got == expected, (name, sorted(got ^ expected)[:10])


def test_saved_folder_reads_back_as_the_same_typed_results(saved):
    comparison, analysis, dest = saved
    loaded, runs, loaded_analysis = load_comparison(dest)
    assert loaded == comparison and loaded_analysis == analysis
    assert loaded.runs is runs and [r.seed for r in runs["pid"]] == [0, 1]
    assert read_comparison_file(dest / "comparison.json") == comparison
    assert read_analysis_file(dest / "analysis.json") == analysis


def test_a_value_that_does_not_fit_its_field_is_one_input_error_naming_the_key(saved, tmp_path):
    """check_comparison looks at the structure the report reads; the typed record refuses the rest
    (here a count that is not a number) with the same one-line InputError naming file and key."""
    from mpcsmc_cli.errors import InputError

    _, _, dest = saved
    payload = json.loads((dest / "comparison.json").read_text())
    payload["rows"][1]["n_ok"] = "many"
    path = tmp_path / "comparison.json"
    path.write_text(json.dumps(payload))
    with pytest.raises(InputError) as err:
        read_comparison_file(path)
    text = str(err.value)
    assert str(path) in text and "rows[1].n_ok" in text and "\n" not in text


def test_comparison_key_order_is_the_files(saved):
    comparison, _, _ = saved
    assert list(comparison.to_json()) == [
        "scenario", "source", "overrides", "readings", "baseline", "controllers", "seeds", "metrics",
        "lower_is_better", "tracking_metrics", "rows", "relative", "relative_ci95", "winners", "bound",
        "bound_note", "bound_ratio", "flags", "paper", "definitions"]
    assert isinstance(comparison.paper, PaperTable)
    # step / specs / aggregated_by_report appear only when set
    more = comparison.replace(aggregated_by_report=True)
    assert list(more.to_json())[-1] == "aggregated_by_report"
    assert Comparison.from_json(more.to_json()) == more


def _json_safe_by_element(obj):
    """The element-by-element definition json_safe's fast paths must agree with."""
    import math

    if isinstance(obj, dict):
        return {k: _json_safe_by_element(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe_by_element(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _json_safe_by_element(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    return None if isinstance(obj, float) and not math.isfinite(obj) else obj


@pytest.mark.parametrize("value", [
    [1.0, 2.5], [1.0, float("nan")], [float("inf"), -float("inf")], [1e308, 1e308],  # a sum that overflows
    [1, 2.0], (0.5, 1.5), [np.float64(1.0), 2.0], [], [[1.0], [float("nan")]],
    np.array([1.0, np.nan]), np.array([[1.0, 2.0], [3.0, np.inf]]), np.array([1, 2]), np.array([True, False]),
    np.zeros(0), np.array([1e308, 1e308]), {"a": np.arange(3.0), "b": [0.1, -0.0]},
], ids=lambda v: repr(v)[:30])
def test_json_safe_fast_paths_agree_with_the_element_by_element_definition(value):
    """json_safe returns finite float lists and finite numeric arrays whole; what it returns must be
    what converting element by element gives (NaN and inf to None), types included."""
    import json

    from mpcsmc_cli.results import json_safe

    got, want = json_safe(value), _json_safe_by_element(value)
    assert json.dumps(got, allow_nan=False) == json.dumps(want, allow_nan=False)
    assert got == want
