"""Benchmark of the preview-optimal bound (issue 11, item 6): the direct Clarabel path against the CVXPY one.

Run from the repository root::

    python3 benchmarks/bench_bound.py                       # paper, T = 100 s, 3 pairs
    python3 benchmarks/bench_bound.py --T 10 --pairs 5
    python3 benchmarks/bench_bound.py --scenario authority

Both paths run in this one process, in turn (CVXPY, direct, CVXPY, direct,
…), after one untimed call of each (imports, first-call costs): the previous
path is :func:`mpcsmc_cli.analysis.bound.preview_optimal_bound_cvxpy` (the
v0.1 formulation, a CVXPY problem rebuilt and compiled at every iteration),
the new one :func:`mpcsmc_cli.analysis.bound.preview_optimal_bound` (the
sparse multiple-shooting QP handed to Clarabel, one solver updated in place).
Printed per pair: wall and CPU seconds of each and their ratio
(previous / new); then the medians, the iterations, the metrics of both and
their relative difference, and the machine's load average, which a shared
box makes worth knowing. Not a test: nothing is asserted except that both
paths converged to the same bound (relative difference of ISE, IAE, ITAE at
most ``--rel``, default 1e-6); the exit status says whether they did.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--T", type=float, default=100.0, help="simulation.T [s] (default 100)")
    ap.add_argument("--pairs", type=int, default=3, help="timed pairs (default 3)")
    ap.add_argument("--rel", type=float, default=1e-6, help="largest relative difference of the metrics")
    args = ap.parse_args(argv)

    from mpcsmc_cli.analysis.bound import preview_optimal_bound, preview_optimal_bound_cvxpy
    from mpcsmc_cli.scenario import load_scenario

    sc = load_scenario(args.scenario, [f"simulation.T={args.T:g}"])
    print(f"{args.scenario}, T = {args.T:g} s ({sc.n_steps} steps); cores: {os.cpu_count()}; "
          f"load average before: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")

    def timed(fn):
        w0, c0 = time.perf_counter(), time.process_time()
        result = fn(sc)
        return result, time.perf_counter() - w0, time.process_time() - c0

    paths = {"cvxpy (v0.1)": preview_optimal_bound_cvxpy, "direct": preview_optimal_bound}
    results = {name: timed(fn)[0] for name, fn in paths.items()}  # untimed: imports, first calls
    walls = {name: [] for name in paths}
    cpus = {name: [] for name in paths}
    for k in range(args.pairs):
        for name, fn in paths.items():
            results[name], wall, cpu = timed(fn)
            walls[name].append(wall)
            cpus[name].append(cpu)
        old, new = "cvxpy (v0.1)", "direct"
        print(f"pair {k + 1}: cvxpy {walls[old][-1]:.2f} s wall / {cpus[old][-1]:.2f} s cpu, "
              f"direct {walls[new][-1]:.2f} s / {cpus[new][-1]:.2f} s; ratio wall "
              f"{walls[old][-1] / walls[new][-1]:.2f}x, cpu {cpus[old][-1] / cpus[new][-1]:.2f}x")
    ratio_wall = [a / b for a, b in zip(walls["cvxpy (v0.1)"], walls["direct"])]
    ratio_cpu = [a / b for a, b in zip(cpus["cvxpy (v0.1)"], cpus["direct"])]
    print(f"median: cvxpy {statistics.median(walls['cvxpy (v0.1)']):.2f} s wall, direct "
          f"{statistics.median(walls['direct']):.2f} s wall; ratio (pair by pair) wall "
          f"{statistics.median(ratio_wall):.2f}x [{min(ratio_wall):.2f}, {max(ratio_wall):.2f}], "
          f"cpu {statistics.median(ratio_cpu):.2f}x [{min(ratio_cpu):.2f}, {max(ratio_cpu):.2f}]")
    same = True
    a, b = results["direct"], results["cvxpy (v0.1)"]
    for name, r in results.items():
        print(f"  {name}: iterations {r['iterations']}, converged {r['converged']}, "
              + ", ".join(f"{m} {r[m]:.10g}" for m in ("ISE", "IAE", "ITAE")))
    for m in ("ISE", "IAE", "ITAE"):
        rel = abs(a[m] - b[m]) / abs(b[m])
        same = same and rel <= args.rel
        print(f"  {m}: relative difference {rel:.2e}")
    print(f"same bound (rel {args.rel:g}): {same}; load average after: "
          f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0 if same and a["converged"] and b["converged"] else 1


if __name__ == "__main__":
    sys.exit(main())
