"""Cost per step of the ``nmpc`` against today's ``mpc``, and its ISE against the bound (issue 13).

Run from the repository root::

    python3 benchmarks/bench_nmpc.py            # paper and authority, noise off, with the bound
    python3 benchmarks/bench_nmpc.py --no-bound # the timing only

For each bundled scenario (``disturbance.noise_std = 0``), in this process
and interleaved (mpc, nmpc, mpc, nmpc, …, ``--repeats`` times each):

- the median over all samples of the controller's wall time per step
  (``solve_s``: for mpc the MPC build + solve, for nmpc the observer update,
  linearisation, banded prediction and QP), and the closed loop's wall time
  per sample (``loop_s / N``), each pooled over the repeats;
- the ratios nmpc / mpc of both (target: at most 8);
- with the bound: ISE of nmpc and the preview-optimal bound's ISE
  (:func:`mpcsmc_cli.analysis.bound.preview_optimal_bound`) and their ratio
  (target: at most 1.10).

The machine is shared and noisy: compare the numbers of one run with each
other, not with another run's.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from mpcsmc_cli.scenario import load_scenario  # noqa: E402
from mpcsmc_cli.simulation import simulate  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-bound", action="store_true")
    args = ap.parse_args()
    for name in ("paper", "authority"):
        sc = load_scenario(name, ["disturbance.noise_std=0"])
        step = {"mpc": [], "nmpc": []}
        loop = {"mpc": [], "nmpc": []}
        ise = {}
        for _ in range(args.repeats):
            for c in ("mpc", "nmpc"):
                r = simulate(sc, c)
                s = r.trajectory["solve_s"]
                step[c].append(s[np.isfinite(s)])
                loop[c].append(r.timing["loop_s"] / sc.n_steps)
                ise[c] = r.metrics["ISE"]
        med = {c: float(np.median(np.concatenate(step[c]))) * 1e6 for c in step}
        per = {c: float(np.median(loop[c])) * 1e6 for c in loop}
        print(f"{name}: median controller time per step  mpc {med['mpc']:.1f} us  nmpc {med['nmpc']:.1f} us  "
              f"ratio {med['nmpc'] / med['mpc']:.2f} (target <= 8)")
        print(f"{name}: closed loop per sample           mpc {per['mpc']:.1f} us  nmpc {per['nmpc']:.1f} us  "
              f"ratio {per['nmpc'] / per['mpc']:.2f} (target <= 8)")
        if not args.no_bound:
            from mpcsmc_cli.analysis.bound import preview_optimal_bound

            b = preview_optimal_bound(sc)["ISE"]
            print(f"{name}: ISE nmpc {ise['nmpc']:.6g}, mpc {ise['mpc']:.6g}, bound {b:.6g}; "
                  f"nmpc / bound {ise['nmpc'] / b:.4f} (target <= 1.10), mpc / bound {ise['mpc'] / b:.3f}")


if __name__ == "__main__":
    main()
