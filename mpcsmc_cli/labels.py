"""Names shown to a reader for keys of the results, and the report's number format: one copy each (the console and
the report share them).

A light module: the CLI imports it at start-up, so it imports only ``math`` and ``typing``.
"""

import math
from typing import Any

#: The linear loops of ``analyze`` (``Analysis.loops``), broken at the plant input.
LOOP_LABELS = {"pid": "PID C(z)P(z)", "mpc": "MPC (unconstrained) K(zI−A)⁻¹B",
               "hybrid_k0": "hybrid linear part, k = k0", "hybrid_k_max": "hybrid linear part, k = k_max",
               "smc_k0": "SMC alone, k = k0", "smc_k_max": "SMC alone, k = k_max"}

#: Column heads of the metrics in ``compare``'s console tables (the report uses the longer
#: :data:`mpcsmc_cli.metrics.METRIC_LABELS`, with units).
SHORT_LABELS = {
    "ISE": "ISE", "IAE": "IAE", "ITAE": "ITAE", "peak_abs_e": "peak |e|", "int_u2": "∫u² dt",
    "TV_u": "TV(u)", "peak_abs_u": "peak |u|", "mpc_fallbacks": "fallbacks",
}


def fmt(x: Any, digits: int = 4) -> str:
    """A number as the report and the paper's claims show it: ``digits`` significant digits; '–' for missing
    or NaN, ±∞ for an infinity."""
    if x is None:
        return "–"
    if isinstance(x, str):
        return x
    try:
        x = float(x)
    except (TypeError, ValueError):
        return str(x)
    if not math.isfinite(x):
        return "–" if math.isnan(x) else ("∞" if x > 0 else "−∞")
    if x == 0:
        return "0"
    if abs(x) >= 1e7 or abs(x) < 1e-3:
        return f"{x:.{digits - 1}e}"
    return f"{x:.{digits}g}" if abs(x) < 10 ** (digits - 1) else f"{x:.0f}"
