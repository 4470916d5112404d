"""The report's identification section: drawn from a saved ``identification.json``.

Present when the report's data folder holds ``identification.json``: ``mpcsmc report identified.toml``
copies the ``identified.identification.json`` that ``mpcsmc identify --out identified.toml`` wrote
beside the scenario. Two figures (the measured against the simulated signals, the residual's
autocorrelation with the ±1.96/√N band) and the tables of the estimates with their 95 % intervals, the
correlation matrix, the fit % per signal and the residual tests. Nothing here computes a statistic: it
formats the payload of :func:`mpcsmc_cli.ident.fit.identify`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from mpcsmc_cli.ident.records import IdentResult, IdentSeries, ResidualSeries

IDENT_FILE = "identification.json"
#: The keys the section reads from a sidecar (a file missing one is refused before any work).
REQUIRED_KEYS = ("parameters", "correlation", "fit", "residual_tests", "data", "method")
SIDECAR_SUFFIX = ".identification.json"


def read_identification(path: str | Path) -> dict[str, Any]:
    """The saved identification of ``report --identification PATH``: the ``X.identification.json`` that
    ``mpcsmc identify --out X.toml`` wrote, given as the file, as the identified scenario ``X.toml`` beside
    it, or as the folder holding it (exactly one sidecar there). :class:`InputError` otherwise."""
    from mpcsmc_cli.errors import InputError
    from mpcsmc_cli.ident.scenario_out import SIDECAR_MARK, result_of_sidecar, sidecar_path

    given = Path(path)
    p = given
    if p.is_dir():
        found = sorted(p.glob("*" + SIDECAR_SUFFIX))
        if not found:
            raise InputError("--identification", "DIR", str(given), f"holds no *{SIDECAR_SUFFIX} (the file that "
                             "mpcsmc identify --out writes beside the identified scenario)")
        if len(found) > 1:
            raise InputError("--identification", "DIR", str(given), "holds several identifications ("
                             + ", ".join(f.name for f in found) + "); give one of the files")
        p = found[0]
    elif p.suffix == ".toml" and not p.name.endswith(SIDECAR_SUFFIX):
        p = sidecar_path(p)
        if not p.is_file():
            raise InputError("--identification", "DIR", str(given), f"no {p.name} beside it (written by "
                             "mpcsmc identify --out)")
    if not p.is_file():
        raise InputError("--identification", "DIR", str(given), "no such folder or file")
    import json

    try:
        payload = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(str(p), None, None, f"cannot read as JSON: {exc.__class__.__name__}: {exc}") from None
    if not isinstance(payload, dict) or payload.get(SIDECAR_MARK) is not True:
        raise InputError(str(p), SIDECAR_MARK, None, "not an identification written by mpcsmc identify --out")
    for key in REQUIRED_KEYS:
        if not isinstance(payload.get(key), dict):
            raise InputError(str(p), key, payload.get(key), "missing or not an object (an incomplete sidecar)")
    try:
        identification_section_of(result_of_sidecar(payload), figures=False)
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        # (a pydantic ValidationError is a ValueError: its first line names the count, the next the key)
        what = " ".join(str(exc).split("\n")[1:2]).strip() or str(exc)
        raise InputError(str(p), None, None, f"an incomplete identification: {exc.__class__.__name__}: {what}") from None
    return payload
UNITS = {"theta": "rad", "omega": "rad/s", "i": "A"}


def _fmt(v, digits: int = 5) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:.{digits}g}"


def signals_figure(series: "IdentSeries"):
    import mpcsmc_cli.report.figures as F

    signals = series.signals()
    names = list(signals)

    @F._styled
    def draw():
        plt = F._plt()
        fig, axes = plt.subplots(len(names), 1, figsize=(7.0, 1.0 + 1.6 * len(names)), sharex=True, squeeze=False)
        for ax, s in zip(axes[:, 0], names):
            d = signals[s]
            ax.plot(d.t, d.measured, color="k", lw=0.9, label="measured")
            ax.plot(d.t, [np.nan if v is None else v for v in d.simulated], color="#d62728", lw=0.9, ls="--",
                    label="simulated")
            ax.set_ylabel(f"{s} [{UNITS[s]}]")
            ax.grid(True, alpha=0.3)
        axes[0, 0].legend(fontsize=7, ncol=2)
        axes[-1, 0].set_xlabel("t [s]")
        fig.tight_layout()
        return F.figure_svg(fig, "ident-signals")

    return draw()


def acf_figure(residual: "ResidualSeries"):
    import mpcsmc_cli.report.figures as F

    @F._styled
    def draw():
        plt = F._plt()
        ac = residual.autocorrelation
        band = residual.band
        fig, ax = plt.subplots(figsize=(7.0, 2.6))
        lags = np.arange(1, len(ac) + 1)
        ax.bar(lags, ac, color=["#d62728" if abs(r) > band else "#1f77b4" for r in ac], width=0.7)
        ax.axhline(band, color="k", ls="--", lw=0.8)
        ax.axhline(-band, color="k", ls="--", lw=0.8, label=f"±1.96/√N = ±{band:.3g}")
        ax.axhline(0, color="k", lw=0.6)
        ax.set_xlabel("lag [decimated samples]")
        ax.set_ylabel("autocorrelation")
        ax.legend(fontsize=7)
        ax.grid(True, alpha=0.3)
        fig.tight_layout()
        return F.figure_svg(fig, "ident-acf")

    return draw()


def identification_section(data_dir: str | Path) -> dict[str, Any] | None:
    """The template context of the section (None without ``identification.json``)."""
    from mpcsmc_cli.ident.scenario_out import load_sidecar, result_of_sidecar

    payload = load_sidecar(Path(data_dir) / IDENT_FILE)
    if payload is None:
        return None
    return identification_section_of(result_of_sidecar(payload))


def identification_section_of(result: "IdentResult", figures: bool = True) -> dict[str, Any]:
    """:func:`identification_section` of a saved identification (``figures=False``: the tables only, a check)."""
    figures_wanted = figures
    params = [{"name": k, "value": _fmt(v.value), "std": _fmt(v.std, 3), "low": _fmt(v.ci95[0]),
               "high": _fmt(v.ci95[1])} for k, v in result.parameters.items()]
    corr = result.correlation
    matrix = [{"name": n, "cells": [{"v": f"{r:+.2f}", "flag": i != j and abs(r) > 0.95}
                                    for j, r in enumerate(row)]}
              for i, (n, row) in enumerate(zip(corr.names, corr.matrix))]
    fits = []
    for which, block in (("estimation", result.fit.estimation), ("validation", result.fit.validation)):
        for s, v in (block or {}).items():
            fits.append({"log": which, "signal": s, "fit": "n/a" if v is None else f"{v:.2f} %"})
    rt = result.residual_tests
    series = result.series
    figures = []
    if not figures_wanted or series is None:
        pass
    else:
        if series.signals():
            kind = "simulation" if result.method.refinement is None else result.method.refinement.kind
            figures.append({"id": "ident-signals", "title": "Measured against simulated signals",
                            "caption": f"the identified model driven by the logged input ({kind})",
                            "svg": signals_figure(series)})
        figures.append({"id": "ident-acf", "title": "Residual autocorrelation",
                        "caption": f"{series.residual.equation} equation error of the inverse model, lags 1.."
                                   f"{len(series.residual.autocorrelation)}; red: outside the band",
                        "svg": acf_figure(series.residual)})
    return {
        "data": result.data.to_json(),
        "estimates_from": result.method.estimates_from,
        "parameters": params,
        "fixed": [{"name": k, "value": _fmt(v)} for k, v in result.fixed.items()],
        "names": list(corr.names),
        "matrix": matrix,
        "fits": fits,
        "tests": {"N": rt.N, "band": _fmt(rt.band, 3), "ac_out": rt.autocorrelation_outside,
                  "lags": rt.lags, "xc_out": rt.cross_correlation_outside, "white": rt.white,
                  "independent": rt.independent_of_input, "equation": rt.equation},
        "residual_std": {k: _fmt(v, 4) for k, v in result.residual_std.items()},
        "warnings": list(result.warnings),
        "figures": figures,
    }
