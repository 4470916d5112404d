"""Reference signals r(t) and their first three derivatives, sampled on the grid.

``sines``: r = Σ A_j sin(w_j t), derivatives analytic. ``step``: r = step_value
for t >= step_time (derivatives zero). ``csv``: a file of (t, r) rows,
interpolated linearly onto the grid, held after its last sample; derivatives
by central differences on the grid (``numpy.gradient``).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mpcsmc_cli.errors import InputError
from mpcsmc_cli.scenario import ReferenceParams


#: Largest reference CSV read (bytes): about a million rows of t, r.
MAX_REFERENCE_BYTES = 64 << 20


@dataclass(frozen=True)
class ReferenceSamples:
    """r and its derivatives at t_k = k Ts, k = 0 .. n-1 (arrays of length n)."""

    t: np.ndarray
    r: np.ndarray
    rd: np.ndarray
    rdd: np.ndarray
    rddd: np.ndarray


def load_reference_csv(path: Path, source: str) -> tuple[np.ndarray, np.ndarray]:
    """Read and validate a (t, r) CSV file; a header row is allowed.

    Raises
    ------
    InputError
        Missing file, non-numeric or empty cells (gaps), fewer than two rows,
        time not strictly increasing, or a file that starts after t = 0.
    """
    key = "reference.file"
    from mpcsmc_cli.scenario import read_text_limited

    try:
        text = read_text_limited(Path(path), MAX_REFERENCE_BYTES)  # drops a byte-order mark
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(source, key, str(path), f"cannot read reference CSV: {exc.__class__.__name__}") from None
    except ValueError as exc:  # too large
        raise InputError(source, key, str(path), f"reference CSV {exc}") from None
    ts, rs = [], []
    for lineno, row in enumerate(csv.reader(text.splitlines()), start=1):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) < 2:
            raise InputError(source, key, str(path), f"line {lineno}: expected two columns t, r")
        try:
            t, r = float(row[0]), float(row[1])
        except ValueError:
            if lineno == 1 and not ts:
                continue  # header
            raise InputError(source, key, str(path), f"line {lineno}: gap or non-numeric value {row[:2]!r}") from None
        if not (math.isfinite(t) and math.isfinite(r)):
            raise InputError(source, key, str(path), f"line {lineno}: NaN or infinite value {row[:2]!r}")
        if ts and t <= ts[-1]:
            raise InputError(source, key, str(path), f"line {lineno}: time {t:g} not after {ts[-1]:g} (must increase)")
        ts.append(t)
        rs.append(r)
    if len(ts) < 2:
        raise InputError(source, key, str(path), "needs at least two rows t, r")
    if ts[0] > 0:
        raise InputError(source, key, str(path), f"starts at t = {ts[0]:g}; must start at or before 0")
    return np.array(ts), np.array(rs)


def sample_reference(params: ReferenceParams, Ts: float, n: int, base_dir: str = ".", source: str = "") -> ReferenceSamples:
    """Sample the reference and its derivatives at t_k = k Ts for k = 0..n-1."""
    t = np.arange(n) * Ts
    if params.kind == "sines":
        r = np.zeros(n)
        rd = np.zeros(n)
        rdd = np.zeros(n)
        rddd = np.zeros(n)
        for a, w in zip(params.amplitudes, params.frequencies):
            s, c = np.sin(w * t), np.cos(w * t)
            r += a * s
            rd += a * w * c
            rdd -= a * w * w * s
            rddd -= a * w**3 * c
        return ReferenceSamples(t, r, rd, rdd, rddd)
    if params.kind == "step":
        r = np.where(t >= params.step_time, params.step_value, 0.0)
        z = np.zeros(n)
        return ReferenceSamples(t, r, z, z.copy(), z.copy())
    if params.kind == "csv":
        tf, rf = load_reference_csv(Path(base_dir) / params.file, source=source)
        r = np.interp(t, tf, rf)
        if n < 2:
            z = np.zeros(n)
            return ReferenceSamples(t, r, z, z.copy(), z.copy())
        rd = np.gradient(r, Ts)
        rdd = np.gradient(rd, Ts)
        rddd = np.gradient(rdd, Ts)
        return ReferenceSamples(t, r, rd, rdd, rddd)
    raise AssertionError(params.kind)
