"""Benchmark of ``mpcsmc robust``: 1000 samples x 5 controllers of ``servo-uncertain``, locally.

Run from the repository root::

    python3 benchmarks/bench_robust.py                  # 1000 samples, jobs = number of cores
    python3 benchmarks/bench_robust.py --samples 50     # a quick run
    python3 benchmarks/bench_robust.py --jobs 1

It prints the wall time of :func:`mpcsmc_cli.robust.run_robust` (the sampled
closed loops, 10 s each at Ts = 0.01 s, plus the statistics and the linear
stability; the worst-case search is off so the count of runs is exact), the
CPU seconds of this process and its worker processes, and closed-loop runs per
CPU-second and per wall second, with the load average (a shared machine makes
it worth knowing). Not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import resource
import time


def _cpu_seconds() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)  # worker processes, once they have exited
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1000, help="sampled plants (default 1000)")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="worker processes (default: cores)")
    ap.add_argument("--scenario", default="servo-uncertain")
    ap.add_argument("--method", default="lhs")
    args = ap.parse_args(argv)

    from mpcsmc_cli.robust import run_robust
    from mpcsmc_cli.scenario import load_scenario

    sc = load_scenario(args.scenario)
    controllers = ["hybrid", "mpc", "smc", "pid", "open-loop"]
    print(f"{args.scenario}: {len(controllers)} controllers x {args.samples} samples ({args.method}), "
          f"{sc.simulation.T:g} s runs ({sc.n_steps} steps); jobs {args.jobs}; cores {os.cpu_count()}; "
          f"load average before: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    cpu0, t0 = _cpu_seconds(), time.perf_counter()
    payload = run_robust(sc, samples=args.samples, controllers=controllers, method=args.method, jobs=args.jobs,
                         worst_evals=0)
    wall, cpu = time.perf_counter() - t0, _cpu_seconds() - cpu0
    runs = payload["samples"] * len(controllers)
    print(f"runs: {runs}; wall {wall:.1f} s; CPU {cpu:.1f} s (this process and its workers)")
    print(f"runs per CPU-second: {runs / cpu:.1f}; runs per wall second: {runs / wall:.1f}")
    for row in payload["rows"]:
        ise = row["metrics"]["ISE"]
        fmt = (lambda v: "-" if v is None else f"{v:.4g}")
        print(f"  {row['controller']:>9}: ISE p50 {fmt(ise['p50'])}, p95 {fmt(ise['p95'])}, diverged {row['diverged']}, "
              f"stable (linear) {fmt(row['stable_fraction'])}")
    print(f"load average after: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
