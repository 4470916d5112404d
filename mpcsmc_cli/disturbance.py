"""The torque disturbance d(t) = amplitude sin(frequency t) + noise_std n_k.

n_k ~ N(0, 1) is drawn once per sample from ``numpy.random.default_rng(seed)``
and held over the sample, so one seed gives every controller the same
realisation.
"""

from __future__ import annotations

import numpy as np

from mpcsmc_cli.scenario import DisturbanceParams


def noise_samples(params: DisturbanceParams, n: int, seed: int | None = None) -> np.ndarray:
    """The held noise part, n samples (zeros when noise_std = 0; the generator is still seeded)."""
    rng = np.random.default_rng(params.seed if seed is None else seed)
    z = rng.standard_normal(n)
    return params.noise_std * z


def deterministic_part(params: DisturbanceParams, t):
    """amplitude · sin(frequency · t); works on arrays."""
    return params.amplitude * np.sin(params.frequency * np.asarray(t, dtype=float))


def disturbance_samples(params: DisturbanceParams, t: np.ndarray, seed: int | None = None) -> np.ndarray:
    """d_k at the sample times t (deterministic part plus held noise)."""
    return deterministic_part(params, t) + noise_samples(params, len(t), seed)
