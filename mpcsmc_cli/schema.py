"""The scenario schema, read from the sections' pydantic declarations.

:func:`scenario_schema` walks :data:`mpcsmc_cli.scenario.SECTIONS` and the ``Field`` of every key
(:func:`key_spec`: its type, range, default, unit and doc), so ``mpcsmc scenario schema`` lists exactly
what :func:`~mpcsmc_cli.scenario.load_scenario` accepts and cannot drift from it: a key added to a
section (with its ``description`` and unit) appears here without any other edit.
"""

from __future__ import annotations

import types
import typing
from dataclasses import dataclass
from typing import Any

from mpcsmc_cli.scenario import unit_of  # noqa: F401  (the unit of a doc: part of this module's interface)

INHERITANCE = ("A scenario file may be partial: a section or key it leaves out takes the default shown here, "
               "which is the paper's value (scenarios/paper.toml). Unknown sections or keys are errors.")
"""How a partial scenario file is completed (the README says the same)."""

KIND_TYPES = {"float": "number", "int": "integer", "str": "string", "bool": "boolean",
              "floats": "list of numbers", "range": "inline table", "irange": "inline table",
              "ivalues": "inline table"}
"""How each :class:`KeySpec` kind is written in a TOML file."""


@dataclass(frozen=True)
class KeySpec:
    """One key as the schema describes it, read from its pydantic ``Field`` (:func:`key_spec`).

    kind: ``float``, ``int``, ``str``, ``floats`` (a list of floats) or an ``[uncertainty]`` inline table
    (``range``, ``irange``, ``ivalues``); ``gt``/``ge``/``le`` its range (a list's: each element's);
    ``optional``: unset (None) has a meaning of its own.
    """

    name: str
    toml: str
    kind: str
    default: Any
    doc: str
    unit: str
    gt: float | None = None
    ge: float | None = None
    le: float | None = None
    choices: tuple[str, ...] | None = None
    length: int | None = None
    optional: bool = False


def _strip(tp: Any) -> tuple[Any, list]:
    """The base type under Optional[...] and Annotated[...], and the metadata found on the way."""
    meta: list = []
    while True:
        origin = typing.get_origin(tp)
        if origin is typing.Annotated:
            tp, *more = typing.get_args(tp)
            for m in more:
                meta.extend(getattr(m, "metadata", None) or [m])
        elif origin in (typing.Union, types.UnionType):
            tp = next(a for a in typing.get_args(tp) if a is not type(None))
        else:
            return tp, meta


def key_spec(cls: type, name: str) -> KeySpec:
    """The :class:`KeySpec` of field ``name`` of section ``cls``."""
    from mpcsmc_cli.scenario import TABLE_KINDS, Uncertain, bounds_of

    f = cls.model_fields[name]
    tp, inner = _strip(f.annotation)
    meta = [*f.metadata, *inner]
    choices = length = None
    if tp is Uncertain:
        funcs = [getattr(m, "func", None) for m in meta]
        kind = next(k for k, fn in TABLE_KINDS.items() if fn in funcs)
    elif typing.get_origin(tp) is typing.Literal:
        kind, choices = "str", typing.get_args(tp)
    elif typing.get_origin(tp) is tuple:
        kind = "floats"
        item, item_meta = _strip(typing.get_args(tp)[0])
        meta = [*meta, *item_meta]
        length = next((m.min_length for m in meta if hasattr(m, "min_length")), None)
    else:
        kind = {float: "float", int: "int", str: "str", bool: "bool"}[tp]
    extra = f.json_schema_extra or {}
    return KeySpec(name=name, toml=f.alias or name, kind=kind, default=f.default, doc=f.description or "",
                   unit=extra.get("unit", unit_of(f.description or "")), choices=choices, length=length,
                   optional=bool(extra.get("optional", False)), **bounds_of(meta).given())


def key_specs(cls: type) -> list[KeySpec]:
    """Every key of a section, in file order."""
    return [key_spec(cls, name) for name in cls.model_fields]


def range_of(spec: KeySpec) -> str:
    """The accepted range of a number (``> 0``, ``>= 0, <= 1``), the choices of a string, or ""."""
    if spec.choices is not None:
        return "one of " + ", ".join(repr(c) for c in spec.choices)
    parts = []
    if spec.gt is not None:
        parts.append(f"> {spec.gt:g}")
    if spec.ge is not None:
        parts.append(f">= {spec.ge:g}")
    if spec.le is not None:
        parts.append(f"<= {spec.le:g}")
    if spec.kind in ("float", "floats"):
        parts.append("finite")
    return ", ".join(parts)


def _plain(value: Any) -> Any:
    return [_plain(v) for v in value] if isinstance(value, tuple) else value


def _section_doc(cls: type) -> str:
    doc = (cls.__doc__ or "").strip()
    if doc.startswith(cls.__name__ + "("):  # a generated signature is no documentation
        return ""
    return " ".join(doc.split("\n\n", 1)[0].split())


def scenario_schema() -> dict[str, Any]:
    """Every section and key the scenario loader accepts, JSON-able.

    Returns
    -------
    dict
        ``{"inheritance": str, "top_level": {key: {...}}, "sections": {section:
        {"doc": str, "keys": {key: {"type", "kind", "unit", "range", "length",
        "default", "optional", "doc"}}}}}``; ``default`` is the value a key
        left out takes (the paper's).
    """
    from mpcsmc_cli.scenario import SECTIONS, TOP_LEVEL, Scenario

    sections: dict[str, Any] = {}
    for name, cls in SECTIONS.items():
        keys = {}
        for spec in key_specs(cls):
            keys[spec.toml] = {
                "type": KIND_TYPES.get(spec.kind, spec.kind) + (f" of {spec.length}" if spec.length else ""),
                "kind": spec.kind,
                "unit": spec.unit,
                "range": range_of(spec),
                "length": spec.length,
                "default": _plain(spec.default),
                "optional": spec.optional,
                "doc": spec.doc,
            }
        sections[name] = {"doc": _section_doc(cls), "keys": keys}
    top = {key: {"type": "string", "kind": "str", "unit": "", "range": "", "length": None,
                 "default": {"name": "the file's stem"}.get(key, Scenario.model_fields[key].default),
                 "optional": True, "doc": Scenario.model_fields[key].description}
           for key in TOP_LEVEL}
    return {"inheritance": INHERITANCE, "top_level": top, "sections": sections}


def format_default(value: Any) -> str:
    """A default as it would be written in TOML (``[100.0, 10.0, 1.0]``, ``"state"``), "unset" for None."""
    from mpcsmc_cli.scenario import _toml_value

    if value is None:
        return "unset"
    try:
        return _toml_value(value)
    except TypeError:
        return str(value)
