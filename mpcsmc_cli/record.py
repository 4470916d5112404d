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

from typing import Any, Mapping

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
