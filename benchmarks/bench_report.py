"""Benchmark of ``mpcsmc report paper`` on 2 cores: wall time of the whole command and of its stages.

Run from the repository root::

    python3 benchmarks/bench_report.py                       # report paper --baseline pid (10 seeds), jobs = 2
    python3 benchmarks/bench_report.py --seeds 2             # the issue's outside check: --seeds 2
    python3 benchmarks/bench_report.py --repeat 3 --jobs 2   # best of 3

Each repeat runs the real command line in a fresh process,
``python3 -m mpcsmc_cli report paper --baseline pid --seeds N --jobs J --out DIR``
(analysis with the preview-optimal bound, N x 5 closed loops of 10 s, 12
figures, HTML and PDF), and prints its wall time; then, in this process, the
stages of the same work separately: ``analyze``, ``run_comparison``, the
figures, the HTML and the PDF rendered from the saved data. The target is
"well under a minute" on a 2-core machine; the load average is printed too,
since a shared CI box makes it worth knowing. Not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1 (default 10, the report's default)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--repeat", type=int, default=1, help="runs of the whole command (best is printed)")
    ap.add_argument("--no-stages", action="store_true", help="skip the per-stage timing")
    args = ap.parse_args(argv)

    tmp = Path(tempfile.mkdtemp(prefix="bench-report-"))
    try:
        cmd = [sys.executable, "-m", "mpcsmc_cli", "report", args.scenario, "--baseline", "pid",
               "--seeds", str(args.seeds), "--jobs", str(args.jobs)]
        times = []
        for i in range(args.repeat):
            out = tmp / f"rep{i}"
            t0 = time.perf_counter()
            proc = subprocess.run([*cmd, "--out", str(out)], capture_output=True, text=True)
            times.append(time.perf_counter() - t0)
            if proc.returncode != 0:
                print(proc.stderr, file=sys.stderr)
                return proc.returncode
        pages = _pdf_pages(tmp / "rep0" / "report.pdf")
        print(f"mpcsmc report {args.scenario} --baseline pid --seeds {args.seeds} --jobs {args.jobs}: "
              f"best {min(times):.2f} s of {len(times)} (all: {', '.join(f'{t:.2f}' for t in times)}); "
              f"{len(list((tmp / 'rep0' / 'figures').glob('*.svg')))} figures, PDF {pages} pages, "
              f"HTML {(tmp / 'rep0' / 'report.html').stat().st_size / 1e6:.2f} MB")
        if not args.no_stages:
            _stages(args, tmp)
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


def _stages(args, tmp: Path) -> None:
    from mpcsmc_cli.report.data import load_report_data
    from mpcsmc_cli.report.render import html_to_pdf, make_figures, render_html, report_context

    data_dir = tmp / "rep0" / "data"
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
