"""Benchmark of ``mpcsmc analyze``: this tree against v0.1 (issue 11's outside check), whole command.

Run from the repository root::

    python3 benchmarks/bench_analyze.py --v01 git                              # paper, T = 100 s, 3 pairs
    python3 benchmarks/bench_analyze.py --v01 V01/bin/mpcsmc --mpcsmc VENV/bin/mpcsmc --pairs 5
    MPCSMC_V01=/path/to/v01/bin/mpcsmc python3 benchmarks/bench_analyze.py --pairs 5
    python3 benchmarks/bench_analyze.py --T 10                                  # this tree alone, quick

The command a user types, ``mpcsmc analyze SCENARIO --set simulation.T=T``
(its tables on stdout; ``--json`` times the JSON output instead), runs as a
separate process, v0.1 (``--v01`` or ``MPCSMC_V01``: its ``mpcsmc``
executable) and this tree in turn, pair after pair, so a busy shared machine
slows both alike. This tree is ``--mpcsmc`` (the ``mpcsmc`` of an install of
it, e.g. ``pip install --no-deps .`` into a venv: compiled once, as a user
runs it) or else ``python -m mpcsmc_cli`` with this tree on ``PYTHONPATH``
(which recompiles its sources at every run where ``PYTHONDONTWRITEBYTECODE``
is set). Printed per pair: wall and CPU seconds (user + sys of the process and
its children, from ``os.wait4``) of each and the ratios; then the medians of
the pair ratios, the load average before and after, and the bound of both
(ISE, IAE, ITAE from one more ``--json`` run of each, untimed; relative
difference, which must stay within ``--rel``, default 1e-6: the exit status
says whether it did). The analysis computes the bound in a forked process
while the linear analysis and the short simulation run, so with a free core
the wall time falls more than the CPU time. Not a test.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BOUND_METRICS = ("ISE", "IAE", "ITAE")


def run(cmd: list[str], env: dict[str, str]) -> tuple[float, float, bytes]:
    """(wall s, CPU s, stdout) of one command; analyze exits 1 on a failed check, which is not an error."""
    with tempfile.TemporaryFile() as out:
        w0 = time.perf_counter()
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.PIPE, env=env, cwd=tempfile.gettempdir())
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - w0
        code = os.waitstatus_to_exitcode(status)
        err = proc.stderr.read().decode(errors="replace")
        proc.stderr.close()
        if code not in (0, 1):
            raise SystemExit(f"{' '.join(cmd)} failed ({code}): {err.strip()[-400:]}")
        out.seek(0)
        return wall, usage.ru_utime + usage.ru_stime, out.read()


def v01(spec: str) -> tuple[list[str], dict[str, str]]:
    """v0.1's command line (``tests/history.py``: ``git`` builds it from this repository's history)."""
    sys.path.insert(0, str(ROOT / "tests"))
    from history import v01_for_benchmark

    return v01_for_benchmark(spec)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--T", type=float, default=100.0, help="simulation.T [s] (default 100)")
    ap.add_argument("--pairs", type=int, default=3, help="timed pairs (default 3)")
    ap.add_argument("--rel", type=float, default=1e-6, help="largest relative difference of the bound's metrics")
    ap.add_argument("--v01", default=os.environ.get("MPCSMC_V01"),
                    help="v0.1: 'git' builds it from this repository's history (tests/history.py, commit "
                         "f6293c7, into a temporary folder), or the path of its mpcsmc executable (default: "
                         "$MPCSMC_V01; without either only this tree is timed)")
    ap.add_argument("--mpcsmc", default=None,
                    help="this tree as installed: the path of its mpcsmc executable (default: python -m "
                         "mpcsmc_cli with this tree on PYTHONPATH)")
    ap.add_argument("--json", action="store_true", help="time analyze --json (default: the tables)")
    args = ap.parse_args(argv)

    common = ["analyze", args.scenario, "--set", f"simulation.T={args.T:g}"] + (["--json"] if args.json else [])
    if args.mpcsmc:
        commands = {"this tree": ([args.mpcsmc, *common],
                                  {k: v for k, v in os.environ.items() if k != "PYTHONPATH"})}
    else:
        env_tree = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
        commands = {"this tree": ([sys.executable, "-m", "mpcsmc_cli", *common], env_tree)}
    if args.v01:
        cmd01, env01 = v01(args.v01)
        commands = {"v0.1": ([*cmd01, *common], env01), **commands}
    print(f"`mpcsmc {' '.join(common)}`; this tree: {' '.join(commands['this tree'][0][:-len(common)])}; cores: "
          f"{os.cpu_count()}; load average before: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    walls = {name: [] for name in commands}
    cpus = {name: [] for name in commands}
    for k in range(args.pairs):
        row = []
        for name, (cmd, env) in commands.items():
            wall, cpu, _ = run(cmd, env)
            walls[name].append(wall)
            cpus[name].append(cpu)
            row.append(f"{name} {wall:6.2f} s wall {cpu:6.2f} s CPU")
        if "v0.1" in commands:
            row.append(f"ratio wall {walls['v0.1'][-1] / walls['this tree'][-1]:.2f}x, "
                       f"CPU {cpus['v0.1'][-1] / cpus['this tree'][-1]:.2f}x")
        print(f"  pair {k + 1}: " + "; ".join(row))
    print(f"  load average after: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    for name in commands:
        print(f"  {name:10s} median {statistics.median(walls[name]):6.2f} s wall, "
              f"{statistics.median(cpus[name]):6.2f} s CPU")
    ok = True
    if "v0.1" in commands:
        wall_ratios = [a / b for a, b in zip(walls["v0.1"], walls["this tree"])]
        cpu_ratios = [a / b for a, b in zip(cpus["v0.1"], cpus["this tree"])]
        print(f"  v0.1 / this tree, median of the pairs: wall {statistics.median(wall_ratios):.2f}x (issue 26: >= 5), "
              f"CPU {statistics.median(cpu_ratios):.2f}x")
        payloads = {name: json.loads(run(cmd if "--json" in cmd else [*cmd, "--json"], env)[2])
                    for name, (cmd, env) in commands.items()}  # the bound of each, untimed
        a, b = payloads["v0.1"].get("bound") or {}, payloads["this tree"].get("bound") or {}
        worst = 0.0
        for m in BOUND_METRICS:
            x, y = a.get(m), b.get(m)
            if not (isinstance(x, (int, float)) and isinstance(y, (int, float))):
                print(f"  bound {m}: v0.1 {x!r}, this tree {y!r}: not comparable")
                ok = False
                continue
            rel = abs(x - y) / max(abs(x), abs(y), 1e-300)
            worst = max(worst, rel)
            print(f"  bound {m}: v0.1 {x:.10g}, this tree {y:.10g}, relative difference {rel:.2g}")
        ok &= worst <= args.rel and math.isfinite(worst)
        print(f"  the same bound (within {args.rel:g}): {ok}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
