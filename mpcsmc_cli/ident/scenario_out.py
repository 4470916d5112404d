"""The identified scenario: ``[plant]``/``[disturbance]`` = the estimates, the rest from the base,
``[uncertainty]`` = each estimate's 95 % interval as ``{ low, high }``."""

from __future__ import annotations

import shlex

from mpcsmc_cli.errors import InputError
from mpcsmc_cli.ident.records import IdentResult
from mpcsmc_cli.scenario import PlantParams, Scenario, Uncertain, dump_scenario, scenario_from_dict
from mpcsmc_cli.schema import key_spec


def base_values(sc: Scenario) -> dict[str, float]:
    """The base scenario's values of the identifiable and fixable keys."""
    out = {"plant." + name: float(getattr(sc.plant, name)) for name in PlantParams.model_fields}
    out["disturbance.offset"] = float(sc.disturbance.offset)
    return out


def identified_scenario(base: Scenario, result: IdentResult, scenario_name: str | None = None) -> Scenario:
    """The base with the estimates (and the fixes) in place and their intervals in [uncertainty]
    (``scenario_name``: its name, default the base's)."""
    plant = {}
    dist = {}
    unc = {}
    values = {k: e.value for k, e in result.parameters.items()} | result.fixed
    if "plant.friction_slope" not in result.fixed:
        values["plant.friction_slope"] = result.method.idim_ls.friction_slope
    for key, v in values.items():
        sec, name = key.split(".")
        (plant if sec == "plant" else dist)[name] = float(v)
    specs = {name: key_spec(PlantParams, name) for name in PlantParams.model_fields}
    for key, e in result.parameters.items():
        sec, name = key.split(".")
        lo, hi = e.ci95
        if sec == "plant":
            spec = specs[name]
            if spec.gt is not None and not e.value > spec.gt or spec.ge is not None and not e.value >= spec.ge:
                raise InputError("--out", f"plant.{name}", e.value, "estimated outside what [plant] accepts: the "
                                 "log does not support the model; --fix it or log a richer experiment")
            if spec.gt is not None and lo <= spec.gt:
                # [uncertainty] must stay inside (gt, ..): the interval's lower end is cut at value / 10
                lo = max(lo, e.value / 10)
            elif spec.ge is not None and lo < spec.ge:
                lo = spec.ge
            plant[name] = float(e.value)
            if hi > lo:  # (a zero-width interval is no uncertainty: the key stays unset)
                unc[name] = Uncertain(low=float(lo), high=float(hi))
        elif hi > lo:
            unc["disturbance_offset"] = Uncertain(low=float(lo), high=float(hi))
    sc = base.with_updates(plant=plant, disturbance=dist, model=dict.fromkeys(type(base.model).model_fields),
                           uncertainty=dict.fromkeys(type(base.uncertainty).model_fields) | unc)
    if scenario_name:
        sc = sc.model_copy(update=dict(name=scenario_name, description=f"{base.name} with [plant]/[disturbance] "
                                       f"identified from {result.data.file} ({result.method.estimates_from})"))
    return sc


def scenario_text(sc: Scenario, result: IdentResult, argv: list[str]) -> str:
    """The TOML of ``sc`` after a comment block naming the log, its hash and the command."""
    d = result.data
    head = [
        f"# identified from {d.file} ({d.samples} samples, Ts = {d.Ts:g} s)",
        f"# sha256 {d.sha256}",
        f"# command: {shlex.join(argv)}",
        f"# estimates from {result.method.estimates_from}; [uncertainty] holds each estimate's 95 % interval",
        "# disturbance.offset is added to the torque (a load opposing +omega is negative)",
    ]
    text = dump_scenario(sc)
    # validate what we write (the loader's rules): a file robust/report cannot read is never written
    import tomllib

    scenario_from_dict(tomllib.loads(text), source="the identified scenario", base_dir=sc.base_dir)
    return "\n".join(head) + "\n" + text


#: The key that marks an identification sidecar as written by mpcsmc identify.
SIDECAR_MARK = "mpcsmc_identify"


def sidecar_path(scenario_file) -> "Path":
    """``identified.toml`` → ``identified.identification.json`` (beside it): the identification's results."""
    from pathlib import Path

    p = Path(scenario_file)
    return p.with_name(p.stem + ".identification.json")


def check_sidecar(path, force: bool) -> None:
    """Refuse to replace a file at the sidecar's path that mpcsmc identify did not write (unless --force)."""
    import json
    from pathlib import Path

    path = Path(path)
    if force or not (path.exists() or path.is_symlink()):
        return
    try:
        ours = json.loads(path.read_text(encoding="utf-8")).get(SIDECAR_MARK) is True
    except (OSError, ValueError, AttributeError):
        ours = False
    if not ours:
        raise InputError(str(path), None, None, "exists and was not written by mpcsmc identify; refusing to "
                         "replace it (--force replaces it)")


def write_sidecar(path, result: IdentResult, force: bool) -> None:
    from mpcsmc_cli.results import dumps_json, write_file_atomic

    check_sidecar(path, force)
    write_file_atomic(path, dumps_json({SIDECAR_MARK: True} | result.to_json(series=True)), None, True)


def load_sidecar(path) -> dict | None:
    """The saved identification of a scenario file (None when there is none or it is not ours)."""
    from mpcsmc_cli.textfiles import read_json_object

    payload = read_json_object(path)
    return payload if payload is not None and payload.get(SIDECAR_MARK) is True else None


def result_of_sidecar(payload: dict) -> IdentResult:
    """The :class:`IdentResult` of a loaded sidecar (ValueError, a pydantic ValidationError, when incomplete)."""
    return IdentResult.from_json({k: v for k, v in payload.items() if k != SIDECAR_MARK})
