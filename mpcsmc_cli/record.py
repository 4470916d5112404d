"""The base of every typed record: a frozen, validated pydantic model whose JSON is the file's shape.

A record is built directly by the code that computes it (never from a dict that
went through JSON), read by attribute everywhere inside the package, and turned
into JSON only where a file or ``--json`` is written (:meth:`Record.to_json`) or
read back (:meth:`Record.from_json`). Fields carry their meaning in
``Field(description=...)`` and their ranges in ``ge``/``le``/``gt``, so the JSON
schema (:meth:`pydantic.BaseModel.model_json_schema`) is the documentation.

Why pydantic: validation, frozen models, JSON and schema from one declaration
(typer already installs it), in place of hand-written ``to_json``/``from_json``
and checks that had to be kept in step by hand.
"""

from __future__ import annotations

from typing import Any, ClassVar, Mapping

from pydantic import BaseModel, ConfigDict


class Record(BaseModel):
    """A frozen record: unknown keys are refused (in code and when read from a file: a reader of older files
    says so in its own defaults and validators)."""

    model_config = ConfigDict(frozen=True, extra="forbid", arbitrary_types_allowed=True, protected_namespaces=())

    def to_json(self) -> dict[str, Any]:
        """The JSON object (tuples as lists; NaN/inf stay floats: ``results.dumps_json`` writes them as null)."""
        return self.model_dump(mode="json")

    @classmethod
    def from_json(cls, obj: Mapping[str, Any]):
        """The record of a JSON object as written by :meth:`to_json`."""
        return cls.model_validate(obj)


class OmitNone(Record):
    """A record whose JSON leaves out some keys where they do not apply (as the files always have):
    the fields named in ``omit_when_none`` while they are None, and whatever :meth:`omitted` adds.

    :meth:`to_json` prunes the records inside it too. (Not a pydantic ``model_serializer``: a wrapping
    serializer makes pydantic serialise everything below it some 30 times slower, 35 ms instead of 1 for a
    comparison of 1000 seeds.)
    """

    omit_when_none: ClassVar[tuple[str, ...]] = ()

    def omitted(self) -> tuple[str, ...]:
        """The keys this record's JSON leaves out."""
        return tuple(k for k in self.omit_when_none if getattr(self, k) is None)

    def to_json(self) -> dict[str, Any]:
        out = super().to_json()
        prune_omitted(self, out)
        return out


def prune_omitted(record: Record, out: dict[str, Any]) -> None:
    """Drop from ``out`` (``record``'s JSON, or part of it) the keys :meth:`OmitNone.omitted` names, in ``record`` and below."""
    if isinstance(record, OmitNone):
        for key in record.omitted():
            out.pop(key, None)
    for name in type(record).model_fields:
        if name not in out:
            continue
        v = getattr(record, name)
        if isinstance(v, Record):
            prune_omitted(v, out[name])
        elif isinstance(v, tuple) and v and isinstance(v[0], Record):
            for r, o in zip(v, out[name]):
                prune_omitted(r, o)
        elif isinstance(v, dict) and v and isinstance(next(iter(v.values())), (Record, dict)):
            for k, r in v.items():
                if isinstance(r, Record):
                    prune_omitted(r, out[name][k])
                elif isinstance(r, dict):
                    for kk, rr in r.items():
                        if isinstance(rr, Record):
                            prune_omitted(rr, out[name][k][kk])
