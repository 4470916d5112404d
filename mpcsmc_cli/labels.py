"""Names shown to a reader for keys of the results, one copy each (the console and the report share them).

A light module: the CLI imports it at start-up, so it imports nothing.
"""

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
