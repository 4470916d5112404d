"""Errors a user can cause and fix: reported as one line, exit code 2."""

from __future__ import annotations


class InputError(Exception):
    """Bad user input: a scenario file, an override, a CLI option or a results folder.

    Parameters
    ----------
    source : str
        Where the value came from: a file path, ``--set``, or an option name.
    key : str or None
        The dotted key (``plant.J``) or option the value belongs to.
    value : object
        The offending value (shown with ``repr``); ``None`` when there is none.
    reason : str
        What is wrong, and where possible what would be right.
    """

    def __init__(self, source: str, key: str | None, value: object, reason: str):
        self.source = source
        self.key = key
        self.value = value
        self.reason = reason
        super().__init__(self.one_line())

    def __reduce__(self):
        # rebuilt from its four fields: raised in a worker process (compare --jobs 2, a Dask task), it must reach
        # the parent as the same one-line error, not as a pickling failure that breaks the pool
        return (type(self), (self.source, self.key, self.value, self.reason))

    def one_line(self) -> str:
        parts = [str(self.source)]
        if self.key is not None:
            parts.append(f"{self.key} = {_short_repr(self.value)}" if self.value is not None else str(self.key))
        elif self.value is not None:  # an option's own value (--fail-on FOO): the line still names it
            parts.append(_short_repr(self.value))
        parts.append(self.reason)
        return ": ".join(parts).replace("\n", " ")


def _short_repr(value: object, limit: int = 120) -> str:
    """``repr`` of a value, cut in the middle when long (a 400-digit integer, a huge list)."""
    try:
        text = repr(value)
    except (RecursionError, ValueError):  # deeply nested; an int beyond Python's str limit
        text = f"<{type(value).__name__}>"
    if len(text) > limit:
        text = f"{text[:limit // 2]}...{text[-limit // 4:]} ({len(text)} characters)"
    return text


class SimulationDiverged(Exception):
    """The closed loop left the documented state bound or produced NaN/inf."""
