"""Benchmark of ``mpcsmc compare``: this tree against v0.1, and the per-seed loop against the batched one.

Run from the repository root::

    python3 benchmarks/bench_compare.py --v01 git                          # the outside check, 100 seeds
    MPCSMC_V01=/path/to/v01/bin/mpcsmc python3 benchmarks/bench_compare.py --seeds 20 --repeat 3
    python3 benchmarks/bench_compare.py --no-cli                           # the in-process part only
    python3 benchmarks/bench_compare.py --seeds 1000 --v01 PATH --against OTHER_CHECKOUT --no-in-process  # issue 26
    python3 benchmarks/bench_compare.py --seeds 1000 --v01 PATH --tree-repeat 3 --no-in-process  # v0.1 once, this tree 3x

Two measurements, each interleaved (A, B, A, B, ...) and reported as the best
of ``--repeat`` rounds, so that a busy shared machine slows both alike:

1. The command ``compare SCENARIO --baseline pid --seeds N --no-bound
   --jobs 1 --json`` as a separate process: its CPU time (user + sys, from
   ``os.wait4``, what ``/usr/bin/time`` reports) for v0.1 (``--v01`` or the
   environment variable ``MPCSMC_V01``: its ``mpcsmc`` executable) and for
   this tree (``python -m mpcsmc_cli`` with this tree on ``PYTHONPATH``), and
   the ratio. The per-seed ISE, IAE and ITAE of every controller in the two
   JSON payloads are checked against each other (relative 1e-9; the worst
   relative difference is printed, and whether they are bit-identical).
2. In this process, per controller: the seeds run one after the other
   (``simulate(sc, c, seed=s)`` for each s, the loop v0.1's compare ran) against
   one :func:`~mpcsmc_cli.simulation.simulate_batch` call, CPU time and ratio,
   and a check that the batch's metrics equal the single runs' to the bit (every law, the MPCs
   too: on the C solve and on numpy alike, issue 25).

``MPCSMC_COMPILED=0 python3 benchmarks/bench_compare.py --v01 ...`` (or ``CC=/nonexistent``) measures
the numpy path, what a machine without a C compiler runs: the same results, more CPU.

Exit status 1 when a check fails.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CONTROLLERS = ("hybrid", "mpc", "smc", "pid", "open-loop")
TRACKING = ("ISE", "IAE", "ITAE")


def run_cpu(cmd: list[str], env: dict[str, str]) -> tuple[float, dict]:
    """CPU seconds (user + sys) of one command and its JSON stdout."""
    with tempfile.TemporaryFile() as out:
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.PIPE, env=env, cwd=tempfile.gettempdir())
        _, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)
        err = proc.stderr.read().decode(errors="replace")
        proc.stderr.close()
        if proc.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}): {err.strip()[-400:]}")
        out.seek(0)
        return usage.ru_utime + usage.ru_stime, json.loads(out.read())


def per_seed(payload: dict) -> dict[tuple[str, str], list[float]]:
    return {(row["controller"], m): row["metrics"][m]["values"] for row in payload["rows"] for m in TRACKING}


def check_same(a: dict, b: dict, rel: float) -> tuple[bool, float, bool]:
    """(within rel, worst relative difference, bit-identical) of the per-seed ISE/IAE/ITAE of two payloads."""
    va, vb = per_seed(a), per_seed(b)
    if va.keys() != vb.keys():
        return False, math.inf, False
    worst, bitwise = 0.0, True
    for key in va:
        if len(va[key]) != len(vb[key]):
            return False, math.inf, False
        for x, y in zip(va[key], vb[key]):
            if x is None or y is None:
                if x is not y:
                    return False, math.inf, False
                continue
            bitwise &= x == y
            worst = max(worst, abs(x - y) / max(abs(x), abs(y), 1e-300))
    return worst <= rel, worst, bitwise


def bench_cli(args) -> bool:
    common = ["compare", args.scenario, "--baseline", "pid", "--seeds", str(args.seeds), "--no-bound", "--jobs", "1",
              "--json"]
    env_tree = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    commands = {"this tree": ([sys.executable, "-m", "mpcsmc_cli", *common], env_tree)}
    if args.v01:
        cmd01, env01 = v01(args.v01)
        commands = {"v0.1": ([*cmd01, *common], env01), **commands}
    if args.against:  # another checkout (say main), its per-seed metrics held against this tree's
        env_other = {**os.environ, "PYTHONPATH": str(Path(args.against).resolve())}
        commands["against"] = ([sys.executable, "-m", "mpcsmc_cli", *common], env_other)
    best = {name: math.inf for name in commands}
    times: dict[str, list[float]] = {name: [] for name in commands}
    payloads = {}
    for _ in range(args.repeat):
        for name, (cmd, env) in commands.items():
            # v0.1 once a round (it takes some 95 s); this tree and --against tree_repeat times, in turn
            for _ in range(1 if name == "v0.1" else args.tree_repeat):
                cpu, payloads[name] = run_cpu(cmd, env)
                best[name] = min(best[name], cpu)
                times[name].append(cpu)
    print(f"`mpcsmc {' '.join(common)}`: CPU time (user + sys), best of {args.repeat} round(s) "
          f"(this tree and --against {args.tree_repeat} run(s) a round), interleaved")
    for name, cpu in best.items():
        runs = sorted(times[name])
        print(f"  {name:10s} {cpu:7.2f} s   (median {runs[len(runs) // 2]:.2f} s of {len(runs)}: "
              f"{', '.join(f'{t:.2f}' for t in times[name])})")
    ok = True
    if "v0.1" in best:
        print(f"  ratio v0.1 / this tree: {best['v0.1'] / best['this tree']:.2f}x (issue 26: >= 15 at 1000 seeds)")
        within, worst, bitwise = check_same(payloads["v0.1"], payloads["this tree"], 1e-9)
        n = sum(len(v) for v in per_seed(payloads["this tree"]).values())
        print(f"  per-seed ISE/IAE/ITAE ({n} values) vs v0.1: worst relative difference {worst:.3g} "
              f"({'bit-identical' if bitwise else 'not bit-identical'}); within 1e-9: {within}")
        ok &= within
    if "against" in best:
        print(f"  ratio {args.against} / this tree: {best['against'] / best['this tree']:.2f}x")
        a, b = payloads["against"], payloads["this tree"]
        for c in CONTROLLERS:
            rows_a = {"rows": [r for r in a["rows"] if r["controller"] == c]}
            rows_b = {"rows": [r for r in b["rows"] if r["controller"] == c]}
            # every law to the bit (issue 25; a checkout from before it batched mpc/hybrid at round-off
            # without a C compiler, which this check then reports)
            _, worst, bitwise = check_same(rows_a, rows_b, 1e-12)
            print(f"  {c:10s} per-seed ISE/IAE/ITAE vs {args.against}: worst relative difference {worst:.3g} "
                  f"({'bit-identical' if bitwise else 'not bit-identical'}; needs bit-identity)")
            ok &= bitwise
    return ok


def bench_in_process(args) -> bool:
    from mpcsmc_cli.scenario import load_scenario
    from mpcsmc_cli.simulation import simulate, simulate_batch

    sc = load_scenario(args.scenario)
    seeds = list(range(args.seeds))
    print(f"in process, {args.scenario}, {len(seeds)} seeds of {sc.n_steps} samples: CPU time, best of "
          f"{args.repeat}, interleaved")
    print(f"  {'controller':10s} {'per seed':>9s} {'batched':>9s} {'ratio':>7s}  metrics vs the per-seed runs")
    ok = True
    simulate_batch(sc, "hybrid", seeds[:1])  # first-call costs (imports, the C library) outside the timing
    tot_single = tot_batch = 0.0
    for c in CONTROLLERS:
        t_single = t_batch = math.inf
        for _ in range(args.repeat):
            t0 = time.process_time()
            single = [simulate(sc, c, seed=s) for s in seeds]
            t1 = time.process_time()
            batch = simulate_batch(sc, c, seeds, keep_trajectory=False)
            t2 = time.process_time()
            t_single, t_batch = min(t_single, t1 - t0), min(t_batch, t2 - t1)
        bitwise = all(repr(a.metrics) == repr(b.metrics) and a.status == b.status for a, b in zip(single, batch))
        worst = max((abs(a.metrics[m] - b.metrics[m]) / max(abs(a.metrics[m]), 1e-300)
                     for a, b in zip(single, batch) for m in TRACKING if a.status == "ok"), default=0.0)
        ok &= bitwise
        tot_single += t_single
        tot_batch += t_batch
        print(f"  {c:10s} {t_single:8.2f}s {t_batch:8.2f}s {t_single / t_batch:6.2f}x  "
              f"{'bit-identical' if bitwise else f'worst rel diff {worst:.2g}'}")
    print(f"  {'all':10s} {tot_single:8.2f}s {tot_batch:8.2f}s {tot_single / tot_batch:6.2f}x")
    return ok


def v01(spec: str) -> tuple[list[str], dict[str, str]]:
    """v0.1's command line (``tests/history.py``: ``git`` builds it from this repository's history)."""
    sys.path.insert(0, str(ROOT / "tests"))
    from history import v01_for_benchmark

    return v01_for_benchmark(spec)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=100, help="seeds 0..N-1 (default 100)")
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--repeat", type=int, default=1, help="rounds; the best of them is reported (default 1)")
    ap.add_argument("--v01", default=os.environ.get("MPCSMC_V01"),
                    help="v0.1: 'git' builds it from this repository's history (tests/history.py, commit "
                         "f6293c7, into a temporary folder), or the path of its mpcsmc executable (default: "
                         "$MPCSMC_V01; without either only this tree is timed)")
    ap.add_argument("--against", metavar="TREE",
                    help="also time another checkout (say a worktree of the previous commit) and check this tree's per-seed metrics "
                         "against its: bit-identical for pid/smc/open-loop, relative 1e-12 for mpc/hybrid")
    ap.add_argument("--tree-repeat", type=int, default=1,
                    help="runs of this tree (and of --against) in each round of the command-line timing, v0.1 "
                         "running once a round (default 1)")
    ap.add_argument("--no-cli", action="store_true", help="skip the command-line timing")
    ap.add_argument("--no-in-process", action="store_true", help="skip the in-process per-seed/batched timing")
    args = ap.parse_args(argv)
    print(f"cores: {os.cpu_count()}; load average: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    ok = True
    if not args.no_cli:
        ok &= bench_cli(args)
    if not args.no_in_process:
        sys.path.insert(0, str(ROOT))
        ok &= bench_in_process(args)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
