"""The torque disturbance d(t) = offset + step + amplitude sin(frequency t) + noise_std n_k.

step = step_amplitude from ``step_time`` on (0 before), offset a constant load
torque. d is added to the motor torque (ω̇ = (K i − b ω − f_nl(ω) + d)/J), so a
load that opposes positive speed has a negative offset. The load terms enter
only when they are non-zero, so a scenario without them computes d with exactly
the arithmetic it had before they existed (bit-identical results).

n_k ~ N(0, 1) is drawn once per sample from ``numpy.random.default_rng(seed)``
and held over the sample, so one seed gives every controller the same
realisation.
"""

from __future__ import annotations

import threading

import numpy as np

from mpcsmc_cli.scenario import DisturbanceParams


def noise_samples(params: DisturbanceParams, n: int, seed: int | None = None) -> np.ndarray:
    """The held noise part, n samples (zeros when noise_std = 0; the generator is still seeded)."""
    return params.noise_std * standard_normal(params.seed if seed is None else seed, n)


#: Most values :func:`standard_normal` keeps (8 bytes each: 32 MB), the oldest draws dropped first.
NORMAL_CACHE_VALUES = 4_000_000
_normal_cache: dict[tuple, np.ndarray] = {}
_normal_held = [0]  # the values in _normal_cache
_normal_lock = threading.Lock()  # runs on threads share the cache


def standard_normal(seed, n: int) -> np.ndarray:
    """``np.random.default_rng(seed).standard_normal(n)``, read only, kept for the next call with the same
    seed and n: a comparison draws every seed's noise once per controller, and making a generator costs
    more than the draw (tens of µs a seed, thousands of seeds)."""
    key = (seed, n)
    z = _normal_cache.get(key)
    if z is None:
        z = np.random.default_rng(seed).standard_normal(n)
        z.flags.writeable = False
        if n <= NORMAL_CACHE_VALUES:
            with _normal_lock:
                _normal_keep(key, z)
    return z


def _normal_keep(key: tuple, z: np.ndarray) -> None:
    """Keep ``z`` in the cache of :func:`standard_normal` (the caller holds the lock)."""
    n = len(z)
    if key not in _normal_cache:
        while _normal_cache and _normal_held[0] + n > NORMAL_CACHE_VALUES:
            _normal_held[0] -= len(_normal_cache.pop(next(iter(_normal_cache))))
        _normal_cache[key] = z
        _normal_held[0] += n


def has_load(params: DisturbanceParams) -> bool:
    """Whether the constant or step load torque is non-zero."""
    return params.offset != 0 or params.step_amplitude != 0


def load_part(params: DisturbanceParams, t):
    """offset + step_amplitude [t >= step_time]; works on arrays and on a Python float (returns a float).

    The step starts at the first instant at or after ``step_time`` (the sample
    rule of :func:`mpcsmc_cli.reference.first_sample_at`, tolerance 1e-9 s·Ts
    absorbed by comparing t >= step_time − 1e-12).
    """
    if isinstance(t, float):
        return params.offset + (params.step_amplitude if t >= params.step_time - 1e-12 else 0.0)
    t = np.asarray(t, dtype=float)
    return params.offset + np.where(t >= params.step_time - 1e-12, params.step_amplitude, 0.0)


def peak_deterministic(params: DisturbanceParams) -> float:
    """The largest |d| of the deterministic part: |amplitude| + max(|offset|, |offset + step_amplitude|)
    (just |amplitude| without load terms)."""
    if not has_load(params):
        return abs(params.amplitude)
    return abs(params.amplitude) + max(abs(params.offset), abs(params.offset + params.step_amplitude))


def deterministic_part(params: DisturbanceParams, t):
    """offset + step + amplitude · sin(frequency · t) (the load terms only when non-zero); works on arrays."""
    d = params.amplitude * np.sin(params.frequency * np.asarray(t, dtype=float))
    if has_load(params):
        d = d + load_part(params, t)
    return d


def disturbance_samples(params: DisturbanceParams, t: np.ndarray, seed: int | None = None) -> np.ndarray:
    """d_k at the sample times t (deterministic part plus held noise)."""
    return deterministic_part(params, t) + noise_samples(params, len(t), seed)
