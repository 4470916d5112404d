"""Benchmark of ``mpcsmc compare``: 20 seeds x 5 controllers of the ``paper`` scenario on 2 cores.

Run from the repository root::

    python3 benchmarks/bench_compare.py                 # jobs = 2, no bound (the target case)
    python3 benchmarks/bench_compare.py --serial        # also jobs = 1: speed-up and identical payload
    python3 benchmarks/bench_compare.py --with-bound    # plus the preview-optimal bound in a worker
    python3 benchmarks/bench_compare.py --seeds 40 --jobs 4

It prints the wall time of :func:`mpcsmc_cli.comparison.run_comparison` (all
100 closed loops of 10 s, Ts = 0.01 s, and the summary) twice: cold (the first
call in the process, imports and first-call costs included, as one ``mpcsmc
compare`` sees it) and warm (modules already loaded), the time per run, and
the load average of the machine, which a shared CI box makes worth knowing.
Not a test: nothing is asserted except, with ``--serial``, that the parallel
and serial payloads are identical.
"""

from __future__ import annotations

import argparse
import os
import sys
import time


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20, help="seeds 0..N-1 (default 20)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--serial", action="store_true", help="also run with jobs = 1 and compare the payloads")
    ap.add_argument("--with-bound", action="store_true", help="include the preview-optimal bound")
    args = ap.parse_args(argv)

    from mpcsmc_cli.comparison import DEFAULT_CONTROLLERS, run_comparison
    from mpcsmc_cli.scenario import load_scenario

    sc = load_scenario(args.scenario)
    controllers = list(DEFAULT_CONTROLLERS)
    n_runs = args.seeds * len(controllers)
    print(f"{args.scenario}: {len(controllers)} controllers x {args.seeds} seeds = {n_runs} runs of "
          f"{sc.simulation.T:g} s ({sc.n_steps} steps); cores: {os.cpu_count()}; "
          f"load average before: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")

    def timed(jobs: int):
        t0 = time.perf_counter()
        payload = run_comparison(sc, controllers, "pid", args.seeds, jobs=jobs, with_bound=args.with_bound)
        return payload, time.perf_counter() - t0

    cold, wall_cold = timed(args.jobs)  # first call in this process: imports and first-call costs included
    print(f"jobs = {args.jobs}, cold (as one `mpcsmc compare` call sees it): wall {wall_cold:.2f} s")
    parallel, wall = timed(args.jobs)  # modules loaded in the parent, inherited by the forked workers
    print(f"jobs = {args.jobs}, warm: wall {wall:.2f} s ({wall / n_runs * 1e3:.1f} ms per run)")
    print("  mean ISE: " + ", ".join(f"{r.controller} {r.metrics['ISE'].mean:.1f}" for r in parallel.rows))
    if cold != parallel:
        print("cold and warm payloads differ")
        return 1
    if args.serial:
        serial, wall1 = timed(1)
        same = serial == parallel
        print(f"jobs = 1, warm: wall {wall1:.2f} s; speed-up {wall1 / wall:.2f}x; identical payload: {same}")
        if not same:
            return 1
    print(f"load average after: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
