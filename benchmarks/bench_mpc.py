"""Speed and memory of the closed loop (issues 3, 11 and 26), measured side by side in one run.

Run from the repository root::

    python3 benchmarks/bench_mpc.py            # full: includes the 3600-second run (~1 min)
    python3 benchmarks/bench_mpc.py --quick    # skips the 3600-second run

What it prints:

1. The ``paper`` hybrid for 10 s (1000 samples), in this process, with
   (a) the plain CVXPY loop: the DPP-parametrised CVXPY problem re-solved by
       ``problem.solve(solver=CLARABEL)`` every sample at Clarabel's default
       tolerances (what issue 3 calls the plain approach),
   (b) the same CVXPY loop at the tolerances the project uses for it (1e-12),
   (c) the project's fast path in numpy (the C solve taken away: what runs without a compiler),
   (d) the same fast path in C (``controllers/mpc_c.c``, the default: the numpy path's arithmetic
       to the bit, so (c) and (d) must give the same u, byte for byte),
   each the best of several repeats ((c) and (d) interleaved); wall time of the closed
   loop alone, the ratios (a)/(c) and (a)/(d), the MPC solve time median/p99.
2. The issue's measure (issue 26 item 2): ``mpcsmc simulate paper -c hybrid --json``'s own
   ``timing.loop_s`` in fresh processes, the median of several, (i) with the C library cached,
   (ii) with an empty cache (``XDG_CACHE_HOME``: the first run on a machine compiles the C
   library, before the loop's clock starts), (iii) without a compiler (``CC`` pointing nowhere:
   the numpy path); the ratio of (a) to each. Target: (a)/(i) and (a)/(ii) >= 150.
3. ``mpcsmc --help`` start-up time (best of 5 subprocesses). Target <= 0.3 s.
4. Cold start: the whole command's wall and CPU time in fresh processes, (i) C cached, (ii) empty
   cache (compiling the C library: its cost), (iii) no compiler (numpy), pairs interleaved, medians.
5. The hybrid for 360 s and 3600 s in fresh subprocesses: wall time, peak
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
backend = r.timing.get("mpc_backend")
del r
gc.collect(); after = len(gc.get_objects())
print(json.dumps({"T": T, "wall_s": wall, "backend": backend, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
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
    """(numpy, C): the best of ``repeats`` runs of each, interleaved."""
    from mpcsmc_cli.controllers import mpc_c
    from mpcsmc_cli.simulation import simulate

    c_backend = mpc_c.backend()
    best = {}
    for _ in range(repeats):
        for label, backend in (("numpy", None), ("c", c_backend)):
            mpc_c._BACKEND[:] = [backend]
            r = simulate(scenario, "hybrid")
            if label not in best or r.timing["loop_s"] < best[label].timing["loop_s"]:
                best[label] = r
    mpc_c._BACKEND[:] = [c_backend]
    return best["numpy"], best["c"]


def fresh_command(env, args=("simulate", "paper", "-c", "hybrid", "--json")):
    """(wall s, CPU s, the command's JSON) of one fresh ``mpcsmc`` process."""
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "mpcsmc_cli", *args], check=True, capture_output=True, cwd=ROOT,
                         env=env, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, json.loads(out.stdout)


def fresh_runs(repeats=5):
    """Sections 2 and 4: per case (C cached, empty cache, no compiler), lists of (wall, CPU, loop_s, backend),
    the cases interleaved; each empty-cache run gets a new cache folder."""
    base = {**os.environ, "PYTHONPATH": str(ROOT)}
    base.pop("MPCSMC_COMPILED", None)
    rows = {"cached": [], "empty": [], "nocc": []}
    tmp = Path(tempfile.mkdtemp(prefix="mpcsmc-bench-"))
    try:
        warm = {**base, "XDG_CACHE_HOME": str(tmp / "warm")}
        fresh_command(warm)  # compiles the library into the warm cache
        for i in range(repeats):
            cases = (("cached", warm), ("empty", {**base, "XDG_CACHE_HOME": str(tmp / f"empty-{i}")}),
                     ("nocc", {**base, "XDG_CACHE_HOME": str(tmp / f"nocc-{i}"), "CC": "/nonexistent/cc"}))
            for label, env in cases:
                wall, cpu, out = fresh_command(env)
                rows[label].append((wall, cpu, out["timing"]["loop_s"], out["timing"].get("mpc_backend")))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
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
    fast, cfast = fast_paths(paper, 5)

    import numpy as np
    from statistics import median

    u_np, u_c = (np.asarray(r.trajectory["u"]) for r in (fast, cfast))
    print("1. paper hybrid, 10 s (1000 samples), closed loop wall time (in this process, best of 5)")
    print(f"   (a) plain CVXPY + Clarabel (default tol) : {plain.timing['loop_s'] * 1e3:9.1f} ms"
          f"   MPC median {plain.timing['mpc_solve_us']['median']:8.1f} us")
    print(f"   (b) CVXPY + Clarabel at 1e-12            : {plain_tight.timing['loop_s'] * 1e3:9.1f} ms"
          f"   MPC median {plain_tight.timing['mpc_solve_us']['median']:8.1f} us")
    for label, r in (("(c) fast path, numpy", fast), ("(d) fast path, C    ", cfast)):
        t = r.timing["mpc_solve_us"]
        print(f"   {label} [{r.timing.get('mpc_backend')}]{' ' * (14 - len(str(r.timing.get('mpc_backend'))))}: "
              f"{r.timing['loop_s'] * 1e3:9.1f} ms   MPC median {t['median']:8.1f} us, p99 {t['p99']:8.1f} us")
    for label, r in (("(c)", fast), ("(d)", cfast)):
        print(f"   ratio (a)/{label} = {plain.timing['loop_s'] / r.timing['loop_s']:6.1f}x", end="")
    print()
    print(f"   u of (d) == u of (c), byte for byte: {u_c.tobytes() == u_np.tobytes()};  "
          f"ISE (a) {plain.metrics['ISE']:.9g}  (c) {fast.metrics['ISE']:.9g}  (d) {cfast.metrics['ISE']:.9g}")

    rows = fresh_runs(5)
    print("2. issue 26 item 2: `mpcsmc simulate paper -c hybrid --json` timing.loop_s, fresh processes, median of",
          len(rows["cached"]))
    for label, key in (("(i)   C library cached      ", "cached"), ("(ii)  empty cache (compiles)", "empty"),
                       ("(iii) no compiler (numpy)   ", "nocc")):
        loop = median(r[2] for r in rows[key])
        backends = sorted({str(r[3]) for r in rows[key]})
        print(f"   {label}: loop_s {loop * 1e3:7.2f} ms  [{', '.join(backends)}]   ratio (a)/loop_s = "
              f"{plain.timing['loop_s'] / loop:6.1f}x   (target >= 150)")

    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "mpcsmc_cli", "--help"], check=True, capture_output=True, cwd=ROOT)
        times.append(time.perf_counter() - t0)
    print(f"3. mpcsmc --help start-up: best {min(times):.3f} s, median {sorted(times)[2]:.3f} s   (target <= 0.3 s)")

    print("4. cold start: the whole command (simulate paper -c hybrid --json) in fresh processes, median wall / CPU")
    nocc_w, nocc_c = median(r[0] for r in rows["nocc"]), median(r[1] for r in rows["nocc"])
    for label, key in (("(i)   C library cached      ", "cached"), ("(ii)  empty cache (compiles)", "empty"),
                       ("(iii) no compiler (numpy)   ", "nocc")):
        w, c = median(r[0] for r in rows[key]), median(r[1] for r in rows[key])
        print(f"   {label}: {w:6.2f} s / {c:6.2f} s CPU   ratio to (iii) {w / nocc_w:.2f} / {c / nocc_c:.2f} CPU")

    if args.quick:
        return
    rows = []
    for T in (360.0, 3600.0):
        out = subprocess.run([sys.executable, "-c", _CHILD, str(T)], check=True, capture_output=True, text=True, cwd=ROOT)
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    print("5. long runs of the paper hybrid (fresh subprocess each)")
    for r in rows:
        path = r["backend"]
        print(f"   T = {r['T']:6.0f} s ({path:8s}): {r['wall_s']:7.2f} s wall, peak RSS {r['peak_rss_mb']:7.1f} MB, "
              f"live objects {r['objects_before']} -> {r['objects_after']}")
    a, b = rows
    print(f"   ratios 3600/360: time {b['wall_s'] / a['wall_s']:.2f} (linear: 10), "
          f"peak RSS {b['peak_rss_mb'] / a['peak_rss_mb']:.2f}, "
          f"object growth {b['objects_after'] - b['objects_before']} vs {a['objects_after'] - a['objects_before']}")


if __name__ == "__main__":
    main()
