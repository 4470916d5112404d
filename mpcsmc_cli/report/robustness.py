"""The report's robustness section: drawn from a saved ``robust.json`` (:mod:`mpcsmc_cli.robust`).

Present when the report's data folder holds ``robust.json`` (``mpcsmc report``
writes it for a scenario with an ``[uncertainty]`` section). Two figures, the
ECDF of the objective (ISE unless a spec names another metric) per controller
with the spec line, and a tornado chart of the Spearman rank correlations;
and a table of the diverged count, quantiles, spec probability, the fraction of
sampled plants the nominal controller's linear part stabilises, and the worst
plant found. Nothing here computes a statistic: it formats the payload.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from mpcsmc_cli.robust import RobustStudy

ROBUST_FILE = "robust.json"


def load_robust(data_dir: str | Path) -> RobustStudy | None:
    """The saved robustness study of a data folder, or None when there is none (or it is unreadable, or not
    a study: the section is optional, a file that cannot be read leaves it out)."""
    from mpcsmc_cli.textfiles import read_json_object

    payload = read_json_object(Path(data_dir) / ROBUST_FILE)
    if payload is None:
        return None
    try:
        return RobustStudy.from_json(payload)
    except ValidationError:
        return None


def _spec_bound(payload: RobustStudy, metric: str) -> list[tuple[str, float]]:
    from mpcsmc_cli.specs import parse_spec

    out = []
    for text in payload.specs:
        s = parse_spec(text)
        if s.metric == metric:
            out.append((s.op, s.bound))
    return out


def ecdf_figure(payload: RobustStudy):
    """Empirical CDF of the objective per controller over the samples; diverged samples never reach 1."""
    import mpcsmc_cli.report.figures as F

    @F._styled
    def draw():
        plt = F._plt()
        obj = payload.objective
        fig, ax = plt.subplots(figsize=(7.0, 3.2))
        n = payload.samples
        for row in payload.rows:
            vals = np.sort([v for v in row.metrics[obj].values if v is not None])
            if not len(vals):
                continue
            y = np.arange(1, len(vals) + 1) / n  # fraction of ALL samples: a diverged one never counts as met
            ax.step(vals, y, where="post", color=F.color(row.controller), label=row.controller)
        for op, bound in _spec_bound(payload, obj):
            ax.axvline(bound, color="k", ls="--", lw=1, label=f"spec {obj} {op} {bound:g}")
        ax.set_xscale("log")
        from mpcsmc_cli.metrics import METRIC_LABELS

        ax.set_xlabel(METRIC_LABELS.get(obj, obj))
        ax.set_ylabel("fraction of samples")
        ax.set_ylim(0, 1.02)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, ncol=3)
        fig.tight_layout()
        return F.figure_svg(fig, "robust-ecdf")

    return draw()


def tornado_figure(payload: RobustStudy):
    """Spearman rank correlation of each parameter with the objective, one bar group per controller."""
    import mpcsmc_cli.report.figures as F

    @F._styled
    def draw():
        plt = F._plt()
        sens = payload.sensitivity
        params = list(payload.parameters)
        # the unpowered motor's sensitivity is the plant's, not a design's: left out
        ctrls = [c for c in sens if c != "open-loop" and any(v is not None for v in sens[c].values())]
        fig, ax = plt.subplots(figsize=(7.0, 1.0 + 0.25 * len(params) * max(1, len(ctrls)) ** 0.5))
        height = 0.8 / max(1, len(ctrls))
        for k, c in enumerate(ctrls):
            vals = [sens[c].get(p) for p in params]
            y = np.arange(len(params)) + (k - (len(ctrls) - 1) / 2) * height
            ax.barh(y, [0.0 if v is None else v for v in vals], height=height, color=F.color(c), label=c)
        ax.set_yticks(np.arange(len(params)))
        ax.set_yticklabels(params)
        ax.axvline(0, color="k", lw=0.8)
        ax.set_xlim(-1, 1)
        ax.set_xlabel(f"Spearman rank correlation with {payload.objective}")
        ax.grid(True, axis="x", alpha=0.3)
        ax.legend(fontsize=7, ncol=3)
        fig.tight_layout()
        return F.figure_svg(fig, "robust-tornado")

    return draw()


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{v:.4g}"


def robust_section(data_dir: str | Path) -> dict[str, Any] | None:
    """The template context of the section (None without ``robust.json``)."""
    payload = load_robust(data_dir)
    if payload is None:
        return None
    obj = payload.objective
    rows = []
    for r in payload.rows:
        m = r.metrics[obj]
        search, worst = r.worst_search, r.worst
        worst_params = (search.parameters if search is not None else None) or worst.parameters
        if search is not None:
            worst_value = "diverged" if search.diverged else _fmt(search.value)
        else:  # a file written before the search: the worst sample
            worst_value = "diverged" if worst.diverged else _fmt(worst.metrics.get(obj))
        rows.append({
            "controller": r.controller,
            "diverged": r.diverged,
            "p50": _fmt(m.p50), "p95": _fmt(m.p95), "max": _fmt(m.max),
            "spec": (("n/a" if payload.specs else "–") if r.spec_probability is None
                     else f"{100 * r.spec_probability:.0f} %"),
            "stable": "n/a" if r.stable_fraction is None else f"{100 * r.stable_fraction:.0f} %",
            "worst": worst_value,
            "worst_plant": ", ".join(f"{k} = {v:.4g}" for k, v in worst_params.items()),
        })
    figures = [
        {"id": "robust-ecdf", "title": f"Distribution of {obj} over the sampled plants (ECDF)",
         "caption": (f"{payload.samples} plants ({payload.method}); the curve of a controller stops below 1 "
                     "by the fraction of diverged samples" + ("; dashed: the spec" if payload.specs else "")),
         "svg": ecdf_figure(payload)},
        {"id": "robust-tornado", "title": "Which parameters matter",
         "caption": f"Spearman rank correlation of each parameter with {obj} (diverged samples ranked worst; "
                    "positive: a larger value makes it worse); open-loop left out",
         "svg": tornado_figure(payload)},
    ]
    return {
        "objective": obj,
        "samples": payload.samples,
        "method": payload.method,
        "seed": payload.seed,
        "specs": list(payload.specs),
        "parameters": [{"name": k, "nominal": _fmt(v.nominal), "low": _fmt(v.low), "high": _fmt(v.high),
                        "dist": v.dist} for k, v in payload.parameters.items()],
        "rows": rows,
        "figures": figures,
    }
