"""Benchmark of ``mpcsmc report``: this tree against v0.1 side by side, the full report and ``report --from``.

Run from the repository root::

    python3 benchmarks/bench_report.py --v01 git              # v0.1 built from this repository's history
    python3 benchmarks/bench_report.py --v01 /path/to/v01/bin/mpcsmc --repeat 5
    python3 benchmarks/bench_report.py --stages               # also the stages of this tree's report, in-process

Each round runs, each a fresh process, one after the other (A, B, A, B ...):
v0.1's ``mpcsmc report SCENARIO --out DIR`` and this tree's
``python3 -m mpcsmc_cli report SCENARIO --out DIR`` (the analysis with the
bound, the runs, every figure, the HTML and the PDF), then ``report --from``
of the ``data/`` folder each of them saved, and this tree's ``report --from``
of a ``compare --out`` folder (made once, before the rounds, untimed). It
prints each command's wall time (median and all rounds), the ratio v0.1 / this
tree pair by pair (median; issue 26 item 3: >= 2 for the full report), and
this tree's ``report --from`` against its full report in the same round
(median; issue 26: <= 1/3). The load average is printed too: on a shared
machine only the ratios mean much. Not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def v01(spec: str) -> tuple[list[str], dict[str, str]]:
    """v0.1's command line (``tests/history.py``: ``git`` builds it from this repository's history)."""
    sys.path.insert(0, str(ROOT / "tests"))
    from history import v01_for_benchmark

    return v01_for_benchmark(spec)


def timed(cmd: list[str], env: dict[str, str]) -> tuple[float, float]:
    """(wall, CPU of the process and its children: user + sys, ``os.wait4``) of one run; exits on a failure."""
    t0 = time.perf_counter()
    with tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=err)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        if proc.returncode != 0:
            err.seek(0)
            raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}): {err.read().decode()[-400:]}")
    return wall, usage.ru_utime + usage.ru_stime


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--v01", default=os.environ.get("MPCSMC_V01"),
                    help="v0.1's mpcsmc executable, or 'git' to build it from history (default $MPCSMC_V01)")
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--repeat", type=int, default=3, help="rounds (default 3); medians are printed")
    ap.add_argument("--against", metavar="TREE", help="also another checkout's report (say main), side by side")
    ap.add_argument("--stages", action="store_true", help="then time this tree's stages in-process")
    ap.add_argument("--seeds", type=int, default=10, help="seeds for --stages (default 10, the report's default)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes for --stages (default 2)")
    args = ap.parse_args(argv)

    tmp = Path(tempfile.mkdtemp(prefix="bench-report-"))
    try:
        env_tree = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
        tree = [sys.executable, "-m", "mpcsmc_cli"]
        commands = {}  # name -> (argv without --out, env)
        if args.v01:
            cmd01, env01 = v01(args.v01)
            commands["v0.1 report"] = ([*cmd01, "report", args.scenario], env01)
        commands["report"] = ([*tree, "report", args.scenario], env_tree)
        if args.against:
            env_other = {**os.environ, "PYTHONPATH": str(Path(args.against).resolve())}
            commands["against report"] = ([*tree, "report", args.scenario], env_other)
        if args.v01:
            commands["v0.1 report --from its data/"] = ([*cmd01, "report", "--from", "@v0.1 report"], env01)
        commands["report --from its data/"] = ([*tree, "report", "--from", "@report"], env_tree)
        subprocess.run([*tree, "compare", args.scenario, "--out", str(tmp / "cmp")], env=env_tree, check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        commands["report --from compare --out"] = ([*tree, "report", "--from", str(tmp / "cmp")], env_tree)
        walls: dict[str, list[float]] = {name: [] for name in commands}
        cpus: dict[str, list[float]] = {name: [] for name in commands}
        last: dict[str, Path] = {}
        for i in range(args.repeat):
            for name, (cmd, env) in commands.items():
                out = tmp / f"{i}-{len(walls[name])}-{name.replace(' ', '_').replace('/', '')}"
                # "@NAME": the data/ folder the command NAME saved in this round
                cmd = [str(last[a[1:]] / "data") if a.startswith("@") else a for a in cmd]
                wall, cpu = timed([*cmd, "--out", str(out)], env)
                walls[name].append(wall)
                cpus[name].append(cpu)
                last[name] = out
        print(f"mpcsmc report {args.scenario}: wall time [s], {args.repeat} rounds, interleaved, fresh processes")
        for name, w in walls.items():
            print(f"  {name:30s} median {statistics.median(w):6.2f}   all: {', '.join(f'{x:.2f}' for x in w)}"
                  f"   (CPU median {statistics.median(cpus[name]):.2f})")
        if args.v01:
            for a, b, what in (("v0.1 report", "report", "full report (issue 26: >= 2)"),
                               ("v0.1 report --from its data/", "report --from its data/", "report --from")):
                pairs = [x / y for x, y in zip(walls[a], walls[b])]
                print(f"  ratio v0.1 / this tree, {what}: median {statistics.median(pairs):.2f}x "
                      f"(pairs: {', '.join(f'{x:.2f}' for x in pairs)})")
        if args.against:
            pairs = [x / y for x, y in zip(walls["against report"], walls["report"])]
            print(f"  ratio {args.against} / this tree, full report: median {statistics.median(pairs):.2f}x "
                  f"(pairs: {', '.join(f'{x:.2f}' for x in pairs)})")
        for name in ("report --from its data/", "report --from compare --out"):
            pairs = [x / y for x, y in zip(walls[name], walls["report"])]
            print(f"  {name} / full report, this tree: median {statistics.median(pairs):.2f} "
                  f"(issue 26: <= 0.33; pairs: {', '.join(f'{x:.2f}' for x in pairs)})")
        out0 = last["report"]
        print(f"  this tree's report: {len(list((out0 / 'figures').glob('*.svg')))} figures, PDF "
              f"{_pdf_pages(out0 / 'report.pdf')} pages, HTML {(out0 / 'report.html').stat().st_size / 1e6:.2f} MB")
        if args.stages:
            _stages(args, tmp, out0)
        print(f"cores: {os.cpu_count()}, load average: {', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


def _pdf_pages(path: Path) -> int | str:
    try:
        from pypdf import PdfReader
    except ImportError:
        return "?"
    return len(PdfReader(str(path)).pages)


def _stages(args, tmp: Path, report_dir: Path) -> None:
    from mpcsmc_cli.report.data import load_report_data
    from mpcsmc_cli.report.render import html_to_pdf, make_figures, render_html, report_context

    data_dir = report_dir / "data"
    stages = []
    try:
        from mpcsmc_cli.analysis import analyze
        from mpcsmc_cli.comparison import DEFAULT_CONTROLLERS, run_comparison
        from mpcsmc_cli.scenario import load_scenario

        sc = load_scenario(args.scenario)
        t = time.perf_counter()
        analysis = analyze(sc, bound=True)
        stages.append(("analyze (with bound)", time.perf_counter() - t))
        t = time.perf_counter()
        run_comparison(sc, list(DEFAULT_CONTROLLERS), "pid", args.seeds, jobs=args.jobs, bound=analysis.bound)
        stages.append((f"run_comparison ({args.seeds} seeds x 5)", time.perf_counter() - t))
    except ImportError as exc:
        print(f"(analysis/comparison stages skipped: {exc})")
    t = time.perf_counter()
    data = load_report_data(data_dir)
    stages.append(("load saved data", time.perf_counter() - t))
    t = time.perf_counter()
    figs = make_figures(data)
    stages.append((f"{len(figs)} figures (matplotlib SVG)", time.perf_counter() - t))
    t = time.perf_counter()
    html = render_html(report_context(data, figs))
    stages.append(("HTML (Jinja2)", time.perf_counter() - t))
    t = time.perf_counter()
    html_to_pdf(html, tmp / "stage.pdf")
    stages.append(("PDF (WeasyPrint)", time.perf_counter() - t))
    for name, s in stages:
        print(f"  {name:<34} {s:7.2f} s")


if __name__ == "__main__":
    raise SystemExit(main())
