"""Speed and memory of the closed loop (issue 3), measured side by side in one run.

Run from the repository root::

    python3 benchmarks/bench_mpc.py            # full: includes the 3600-second run (~1 min)
    python3 benchmarks/bench_mpc.py --quick    # skips the 3600-second run

What it prints:

1. The ``paper`` hybrid for 10 s (1000 samples), in this process, with
   (a) the plain CVXPY loop: the DPP-parametrised CVXPY problem re-solved by
       ``problem.solve(solver=CLARABEL)`` every sample at Clarabel's default
       tolerances (what issue 3 calls the plain approach),
   (b) the same CVXPY loop at the tolerances the project uses for it (1e-12),
   (c) the project's loop (``mpc.solver = "fast"``),
   each the best of several repeats; wall time of the closed loop alone, the
   ratio (a)/(c), and the MPC solve time median/p99 of (c).
   Targets: ratio >= 50, median <= 30 us.
2. ``mpcsmc --help`` start-up time (best of 5 subprocesses). Target <= 0.3 s.
3. The hybrid for 360 s and 3600 s in fresh subprocesses: wall time, peak
   resident memory and the count of live Python objects after the run, with
   the ratios 3600/360 (linear cost: time ratio about 10; no per-step object
   growth: the object counts equal).

The machine is shared and noisy: compare the numbers of one run with each
other, not with another run's.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

_CHILD = r"""
import gc, json, resource, sys, time
from mpcsmc_cli.scenario import load_scenario
from mpcsmc_cli.simulation import simulate
T = float(sys.argv[1])
sc = load_scenario("paper", [f"simulation.T={T}"])
simulate(load_scenario("paper", ["simulation.T=0.1"]), "hybrid")  # imports and first-call costs
gc.collect(); before = len(gc.get_objects())
t0 = time.perf_counter()
r = simulate(sc, "hybrid")
wall = time.perf_counter() - t0
del r
gc.collect(); after = len(gc.get_objects())
print(json.dumps({"T": T, "wall_s": wall, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "objects_before": before, "objects_after": after}))
"""


def best_loop(scenario, controller, repeats):
    from mpcsmc_cli.simulation import simulate

    best = None
    for _ in range(repeats):
        r = simulate(scenario, controller)
        if best is None or r.timing["loop_s"] < best.timing["loop_s"]:
            best = r
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the 3600-second run")
    args = ap.parse_args()

    import mpcsmc_cli.controllers.mpc as mpc_module
    from mpcsmc_cli.scenario import load_scenario

    paper = load_scenario("paper")
    plain_sc = load_scenario("paper", ["mpc.solver=cvxpy"])
    best_loop(load_scenario("paper", ["simulation.T=0.2"]), "hybrid", 1)  # warm imports

    tight = dict(mpc_module.CLARABEL_TIGHT)
    mpc_module.CLARABEL_TIGHT.clear()  # (a): Clarabel's default tolerances
    try:
        plain = best_loop(plain_sc, "hybrid", 2)
    finally:
        mpc_module.CLARABEL_TIGHT.update(tight)
    plain_tight = best_loop(plain_sc, "hybrid", 2)
    fast = best_loop(paper, "hybrid", 5)

    print("1. paper hybrid, 10 s (1000 samples), closed loop wall time")
    print(f"   (a) plain CVXPY + Clarabel (default tol) : {plain.timing['loop_s'] * 1e3:9.1f} ms"
          f"   MPC median {plain.timing['mpc_solve_us']['median']:8.1f} us")
    print(f"   (b) CVXPY + Clarabel at 1e-12            : {plain_tight.timing['loop_s'] * 1e3:9.1f} ms"
          f"   MPC median {plain_tight.timing['mpc_solve_us']['median']:8.1f} us")
    s = fast.timing["mpc_solve_us"]
    print(f"   (c) mpcsmc fast path                     : {fast.timing['loop_s'] * 1e3:9.1f} ms"
          f"   MPC median {s['median']:8.1f} us, p99 {s['p99']:8.1f} us, max {s['max']:8.1f} us")
    print(f"   ratio (a)/(c) = {plain.timing['loop_s'] / fast.timing['loop_s']:.1f}x   (target >= 50)")
    print(f"   ratio (b)/(c) = {plain_tight.timing['loop_s'] / fast.timing['loop_s']:.1f}x")
    print(f"   ISE (a) {plain.metrics['ISE']:.9g}  (b) {plain_tight.metrics['ISE']:.9g}  (c) {fast.metrics['ISE']:.9g}")

    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "mpcsmc_cli", "--help"], check=True, capture_output=True, cwd=ROOT)
        times.append(time.perf_counter() - t0)
    print(f"2. mpcsmc --help start-up: best {min(times):.3f} s, median {sorted(times)[2]:.3f} s   (target <= 0.3 s)")

    if args.quick:
        return
    rows = []
    for T in (360.0, 3600.0):
        out = subprocess.run([sys.executable, "-c", _CHILD, str(T)], check=True, capture_output=True, text=True, cwd=ROOT)
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    print("3. long runs of the paper hybrid (fresh subprocess each)")
    for r in rows:
        print(f"   T = {r['T']:6.0f} s: {r['wall_s']:7.2f} s wall, peak RSS {r['peak_rss_mb']:7.1f} MB, "
              f"live objects {r['objects_before']} -> {r['objects_after']}")
    a, b = rows
    print(f"   ratios 3600/360: time {b['wall_s'] / a['wall_s']:.2f} (linear: 10), "
          f"peak RSS {b['peak_rss_mb'] / a['peak_rss_mb']:.2f}, "
          f"object growth {b['objects_after'] - b['objects_before']} vs {a['objects_after'] - a['objects_before']}")


if __name__ == "__main__":
    main()
