"""Speed and memory of the closed loop (issues 3 and 11), measured side by side in one run.

Run from the repository root::

    python3 benchmarks/bench_mpc.py            # full: includes the 3600-second run (~1 min)
    python3 benchmarks/bench_mpc.py --quick    # skips the 3600-second run

What it prints:

1. The ``paper`` hybrid for 10 s (1000 samples), in this process, with
   (a) the plain CVXPY loop: the DPP-parametrised CVXPY problem re-solved by
       ``problem.solve(solver=CLARABEL)`` every sample at Clarabel's default
       tolerances (what issue 3 calls the plain approach),
   (b) the same CVXPY loop at the tolerances the project uses for it (1e-12),
   (c) the project's fast path in numpy (``mpc.solver = "fast"``, ``MPCSMC_COMPILED=0``),
   (d) the same fast path compiled by numba (``MPCSMC_COMPILED=1``, the kernel loaded
       before the timing),
   each the best of several repeats ((c) and (d) interleaved); wall time of the closed
   loop alone, the ratios (a)/(c) and (a)/(d), the MPC solve time median/p99, and the
   largest relative difference of u between (c) and (d).
   Targets: (a)/(c) >= 50, (a)/(d) >= 150 (issue 11).
2. ``mpcsmc --help`` start-up time (best of 5 subprocesses). Target <= 0.3 s.
3. Cold start (issue 11: a cold first run must not become slower): wall time of a whole
   fresh process running the paper hybrid, (i) on the numpy path (``MPCSMC_COMPILED=0``,
   today's path), (ii) in the default auto mode with an empty ``NUMBA_CACHE_DIR`` and
   marker directory (a first run on a new machine: numpy for this run, the cache
   compiled by a detached background process, whose duration is printed), (iii) the
   compiled path loading that now-warm cache (``MPCSMC_COMPILED=1``): what a process pays
   to import numba and load the kernel.
4. The hybrid for 360 s and 3600 s in fresh subprocesses: wall time, peak
   resident memory and the count of live Python objects after the run, with
   the ratios 3600/360 (linear cost: time ratio about 10; no per-step object
   growth: the object counts equal).

The machine is shared and noisy: compare the numbers of one run with each
other, not with another run's.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

_COLD_CHILD = r"""
from mpcsmc_cli.scenario import load_scenario
from mpcsmc_cli.simulation import simulate
simulate(load_scenario("paper"), "hybrid")
"""

_WARM_CHILD = _COLD_CHILD + r"""
import sys
k = sys.modules.get("mpcsmc_cli.controllers.mpc_kernel")
hits = dict(k.solve_mpc_sample.stats.cache_hits) if k else {}
misses = dict(k.solve_mpc_sample.stats.cache_misses) if k else {}
print(sum(hits.values()), sum(misses.values()))
"""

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
print(json.dumps({"T": T, "wall_s": wall, "compiled": "mpcsmc_cli.controllers.mpc_kernel" in sys.modules, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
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


def fast_paths(scenario, repeats):
    """(numpy, compiled): the best of ``repeats`` runs of each, interleaved."""
    from mpcsmc_cli.simulation import simulate

    best = {}
    for _ in range(repeats):
        for mode in ("0", "1"):
            os.environ["MPCSMC_COMPILED"] = mode
            r = simulate(scenario, "hybrid")
            if mode not in best or r.timing["loop_s"] < best[mode].timing["loop_s"]:
                best[mode] = r
    os.environ.pop("MPCSMC_COMPILED")
    return best["0"], best["1"]


def process_wall(env, script=_COLD_CHILD):
    """((wall, CPU) time of a fresh process running ``script``, its stdout). The CPU time
    (user + system) is the steadier number on a shared machine."""
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", script], check=True, capture_output=True, cwd=ROOT, env=env, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return (wall, cpu), out.stdout


def cold_start(repeats=2, timeout=300.0):
    """Section 3: rows of (numpy, cold auto, warm compiled) as (wall, CPU) s, and the warmer's wall s."""
    rows = []
    for _ in range(repeats):
        tmp = Path(tempfile.mkdtemp(prefix="mpcsmc-bench-"))
        env = {**os.environ, "PYTHONPATH": str(ROOT), "NUMBA_CACHE_DIR": str(tmp / "numba"),
               "XDG_CACHE_HOME": str(tmp / "xdg")}
        env.pop("MPCSMC_COMPILED", None)
        try:
            numpy_s, _ = process_wall({**env, "MPCSMC_COMPILED": "0"})
            t0 = time.perf_counter()
            cold_s, _ = process_wall(env)
            # the background warmer started by the cold run: wait for its marker
            probe = [sys.executable, "-c", "from mpcsmc_cli.controllers import compiled; "
                     "raise SystemExit(0 if compiled.cache_is_warm() else 1)"]
            while subprocess.run(probe, cwd=ROOT, env=env).returncode != 0:
                if time.perf_counter() - t0 > timeout:
                    raise RuntimeError("the background compilation did not finish")
                time.sleep(0.5)
            warmer_s = time.perf_counter() - t0
            warm_s, out = process_wall({**env, "MPCSMC_COMPILED": "1"}, _WARM_CHILD)
            hits, misses = (int(v) for v in out.split()[-2:])
            if hits != 1 or misses != 0:
                raise RuntimeError(f"the warm run did not load the kernel from the cache: {hits} hits, {misses} misses")
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        rows.append((numpy_s, cold_s, warm_s, warmer_s))
    return rows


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
    os.environ["MPCSMC_COMPILED"] = "1"
    best_loop(load_scenario("paper", ["simulation.T=0.2"]), "hybrid", 1)  # load (or compile) the kernel
    fast, comp = fast_paths(paper, 5)

    import numpy as np

    u_c, u_d = np.asarray(fast.trajectory["u"]), np.asarray(comp.trajectory["u"])
    u_rel = float(np.max(np.abs(u_d - u_c) / np.maximum(np.abs(u_c), 1e-300)))
    print("1. paper hybrid, 10 s (1000 samples), closed loop wall time")
    print(f"   (a) plain CVXPY + Clarabel (default tol) : {plain.timing['loop_s'] * 1e3:9.1f} ms"
          f"   MPC median {plain.timing['mpc_solve_us']['median']:8.1f} us")
    print(f"   (b) CVXPY + Clarabel at 1e-12            : {plain_tight.timing['loop_s'] * 1e3:9.1f} ms"
          f"   MPC median {plain_tight.timing['mpc_solve_us']['median']:8.1f} us")
    for label, r in (("(c) mpcsmc fast path, numpy   ", fast), ("(d) mpcsmc fast path, compiled", comp)):
        s = r.timing["mpc_solve_us"]
        print(f"   {label}           : {r.timing['loop_s'] * 1e3:9.1f} ms"
              f"   MPC median {s['median']:8.1f} us, p99 {s['p99']:8.1f} us, max {s['max']:8.1f} us")
    print(f"   ratio (a)/(c) = {plain.timing['loop_s'] / fast.timing['loop_s']:.1f}x   (target >= 50)")
    print(f"   ratio (a)/(d) = {plain.timing['loop_s'] / comp.timing['loop_s']:.1f}x   (target >= 150)")
    print(f"   ratio (b)/(c) = {plain_tight.timing['loop_s'] / fast.timing['loop_s']:.1f}x, "
          f"(b)/(d) = {plain_tight.timing['loop_s'] / comp.timing['loop_s']:.1f}x, "
          f"(c)/(d) = {fast.timing['loop_s'] / comp.timing['loop_s']:.1f}x")
    print(f"   ISE (a) {plain.metrics['ISE']:.9g}  (b) {plain_tight.metrics['ISE']:.9g}  (c) {fast.metrics['ISE']:.9g}"
          f"  (d) {comp.metrics['ISE']:.9g};  max |u_d - u_c| / |u_c| = {u_rel:.2e}")

    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "mpcsmc_cli", "--help"], check=True, capture_output=True, cwd=ROOT)
        times.append(time.perf_counter() - t0)
    print(f"2. mpcsmc --help start-up: best {min(times):.3f} s, median {sorted(times)[2]:.3f} s   (target <= 0.3 s)")

    rows = cold_start(3)
    print("3. cold start: a whole fresh process running the paper hybrid (10 s); best of", len(rows),
          "(wall / CPU = user + system)")
    best = [min(r[i][0] for r in rows) for i in range(3)], [min(r[i][1] for r in rows) for i in range(3)]
    (numpy_w, cold_w, warm_w), (numpy_c, cold_c, warm_c) = best
    warmer_s = min(r[3] for r in rows)
    print(f"   (i)   numpy path (MPCSMC_COMPILED=0)                  : {numpy_w:6.2f} s / {numpy_c:6.2f} s CPU")
    print(f"   (ii)  auto, empty NUMBA_CACHE_DIR (first run)          : {cold_w:6.2f} s / {cold_c:6.2f} s CPU"
          f"   ratio (ii)/(i) = {cold_w / numpy_w:.2f} / {cold_c / numpy_c:.2f} CPU   (target <= 1: not slower)")
    print(f"         after it, the background compilation until warm  : {warmer_s:6.2f} s")
    print(f"   (iii) compiled, warm cache (MPCSMC_COMPILED=1)          : {warm_w:6.2f} s / {warm_c:6.2f} s CPU"
          f"   (+{warm_c - numpy_c:.2f} s CPU: importing numba and loading the kernel)")

    if args.quick:
        return
    rows = []
    for T in (360.0, 3600.0):
        out = subprocess.run([sys.executable, "-c", _CHILD, str(T)], check=True, capture_output=True, text=True, cwd=ROOT)
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    print("4. long runs of the paper hybrid (fresh subprocess each)")
    for r in rows:
        path = "compiled" if r["compiled"] else "numpy"
        print(f"   T = {r['T']:6.0f} s ({path:8s}): {r['wall_s']:7.2f} s wall, peak RSS {r['peak_rss_mb']:7.1f} MB, "
              f"live objects {r['objects_before']} -> {r['objects_after']}")
    a, b = rows
    print(f"   ratios 3600/360: time {b['wall_s'] / a['wall_s']:.2f} (linear: 10), "
          f"peak RSS {b['peak_rss_mb'] / a['peak_rss_mb']:.2f}, "
          f"object growth {b['objects_after'] - b['objects_before']} vs {a['objects_after'] - a['objects_before']}")


if __name__ == "__main__":
    main()
