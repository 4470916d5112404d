"""The report's figures: matplotlib, one style, returned as inline SVG text.

Every function takes loaded data (:class:`~mpcsmc_cli.report.data.ReportData`
and the saved analysis, :class:`~mpcsmc_cli.analysis.records.Analysis`) and returns a :class:`Figure` (an id, a
title, a caption and the SVG markup), or ``None`` when the data it needs was
not saved. Text stays text in the SVG (``svg.fonttype = 'none'``) so the
HTML and the PDF made from it are searchable. Time plots all span the run's
[0, T] so they line up.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

#: One colour per controller, used by every figure.
CONTROLLER_COLORS = {
    "hybrid": "#1f77b4",
    "mpc": "#ff7f0e",
    "smc": "#2ca02c",
    "pid": "#d62728",
    "open-loop": "#7f7f7f",
}
REFERENCE_COLOR = "#000000"
LIMIT_COLOR = "#b2182b"

STYLE = {
    "svg.fonttype": "none",
    "font.family": "DejaVu Sans",
    "font.size": 9.0,
    "axes.titlesize": 9.5,
    "axes.labelsize": 9.0,
    "legend.fontsize": 8.0,
    "xtick.labelsize": 8.0,
    "ytick.labelsize": 8.0,
    "axes.grid": True,
    "grid.alpha": 0.35,
    "grid.linewidth": 0.6,
    "lines.linewidth": 1.2,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "legend.frameon": False,
    "figure.dpi": 100,
    "svg.image_inline": True,
}

WIDTH = 7.0  # inches; every figure has the same width


@dataclass
class Figure:
    """One figure of the report."""

    id: str
    title: str
    caption: str
    svg: str


def color(controller: str) -> str:
    return CONTROLLER_COLORS.get(controller, "#9467bd")


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


SVG_NS = "http://www.w3.org/2000/svg"
XLINK_NS = "http://www.w3.org/1999/xlink"
_SVG, _XLINK_HREF = f"{{{SVG_NS}}}", f"{{{XLINK_NS}}}href"


def figure_svg(fig, fig_id: str) -> str:
    """The figure as an ``<svg>`` element for inlining (no XML prolog, ids unique to ``fig_id``).

    The SVG matplotlib writes is parsed (:mod:`xml.etree.ElementTree`) and
    changed as a tree: the fixed width and height go (CSS sizes the figure by
    its viewBox), so does ``<metadata>``; the root gets the report's class, id
    and ARIA label; every id inside is prefixed with ``fig_id`` (figures of
    equal geometry never share a clip path), and so is every reference to one
    (``url(#..)`` in attributes and the ``<style>``, ``xlink:href`` and
    ``href``). It is written without namespace declarations, which an
    ``<svg>`` inside HTML implies (:func:`mpcsmc_cli.report.svgfile.standalone_svg`
    adds them back for a standalone file).
    """
    import xml.etree.ElementTree as ET

    plt = _plt()
    buf = io.StringIO()
    with plt.rc_context({"svg.hashsalt": fig_id}):
        fig.savefig(buf, format="svg", metadata={"Date": None, "Creator": None})
    plt.close(fig)
    root = ET.fromstring(buf.getvalue().encode("utf-8"))
    for meta in root.findall(f"{_SVG}metadata"):
        root.remove(meta)
    for key in ("width", "height"):
        root.attrib.pop(key, None)

    def local(ref: str) -> str:  # "#id" -> "#<fig_id>-id"
        return f"#{fig_id}-{ref[1:]}" if ref.startswith("#") else ref

    for el in root.iter():
        if el.tag.startswith(_SVG):
            el.tag = el.tag[len(_SVG):]
        attrib = {}
        for key, value in el.attrib.items():
            if key == "id":
                value = f"{fig_id}-{value}"
            elif key == _XLINK_HREF:
                key, value = "xlink:href", local(value)
            elif key == "href":
                value = local(value)
            attrib[key] = value.replace("url(#", f"url(#{fig_id}-")
        el.attrib.clear()
        el.attrib.update(attrib)
        if el.tag == "style" and el.text:
            el.text = el.text.replace("url(#", f"url(#{fig_id}-")
    root.attrib.update({"class": "figure-svg", "id": f"svg-{fig_id}", "role": "img",
                        "aria-labelledby": f"title-{fig_id}"})
    return ET.tostring(root, encoding="unicode") + "\n"


def _styled(fn: Callable[..., Any]) -> Callable[..., Any]:
    """Run a figure function inside the report's style (rc_context: the global rcParams stay untouched)."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        plt = _plt()
        with plt.rc_context(STYLE):
            return fn(*args, **kwargs)

    return wrapper


#: Most samples a time series is drawn with; longer runs keep each bucket's min and max (spikes stay visible).
MAX_POINTS = 4000


def envelope_indices(y: np.ndarray, max_points: int = MAX_POINTS) -> np.ndarray:
    """Indices that draw ``y`` with at most about ``max_points`` samples, keeping each bucket's extremes.

    Every sample is kept when there are few enough; otherwise the series is
    cut into ``max_points // 2`` buckets and the first, last, minimum and
    maximum sample of each is kept (in time order), so peaks and chattering
    still show in the figure while the SVG stays small.
    """
    y = np.asarray(y, dtype=float)
    n = len(y)
    if n <= max_points:
        return np.arange(n)
    buckets = max(1, max_points // 4)
    edges = np.linspace(0, n, buckets + 1).astype(int)
    keep = [0, n - 1]
    for a, b in zip(edges[:-1], edges[1:]):
        if b <= a:
            continue
        seg = np.nan_to_num(y[a:b], nan=0.0)
        keep += [a, b - 1, a + int(np.argmin(seg)), a + int(np.argmax(seg))]
    return np.unique(np.asarray(keep))


def _series(ax, t, y, **kw):
    """``_series(ax, t, y)`` of a time series, thinned by :func:`envelope_indices` for long runs."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    idx = envelope_indices(y)
    return ax.plot(t[idx], y[idx], **kw)


def _new(rows: int = 1, height: float = 2.8, sharex: bool = True, **kw):
    plt = _plt()
    fig, axes = plt.subplots(rows, 1, figsize=(WIDTH, height), sharex=sharex, squeeze=False, layout="constrained", **kw)
    return fig, list(axes[:, 0])


def _legend(ax, ncol: int = 4) -> None:
    """The legend above the axes, outside the data, so it never hides a curve."""
    handles, labels = ax.get_legend_handles_labels()
    if labels:
        ax.legend(handles, labels, loc="lower left", bbox_to_anchor=(0.0, 1.02, 1.0, 0.1), mode="expand",
                  ncol=ncol, borderaxespad=0.0, handlelength=2.2, columnspacing=1.2)


def _time_axes(axes, T: float) -> None:
    for ax in axes:
        ax.set_xlim(0.0, T)
    axes[-1].set_xlabel("time t [s]")


def _T(data) -> float:
    return data.T  # (ReportData.T: the one definition, shared with the report's content)


def _Ts(data) -> float:
    return data.Ts


def _seed_note(data) -> str:
    seeds = data.seeds
    if len(seeds) > 1:
        return f" Time plots show the disturbance realisation of seed {seeds[0]} (of {len(seeds)} seeds)."
    return f" Seed {seeds[0]}."


def _u_max(data) -> float | None:
    return float(data.scenario.actuator.u_max) if data.scenario is not None else None




# ---------------------------------------------------------------------------
# One panel per controller, zoom windows for long runs
# ---------------------------------------------------------------------------

LONG_RUN = 30.0
"""Runs longer than this [s] get zoom windows beside the whole (decimated) run."""
ZOOM = 5.0
"""Width [s] of each zoom window: the first seconds and a representative interval mid-run."""


def time_windows(T: float) -> list[tuple[str, float, float]]:
    """``(title, t0, t1)`` of each column of a time plot: the whole run, plus two zooms for long runs."""
    if T <= LONG_RUN:
        return [("", 0.0, T)]
    mid = 0.5 * T
    return [("whole run (min/max envelope)", 0.0, T), (f"first {ZOOM:g} s", 0.0, ZOOM),
            (f"t = {mid - ZOOM / 2:g} to {mid + ZOOM / 2:g} s", mid - ZOOM / 2, mid + ZOOM / 2)]


def _window(t, y, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    m = (t >= t0) & (t <= t1)
    return t[m], y[m]


def _panels(data, rows: list[str], height_per: float = 1.05, sharey: bool = True):
    """A grid of axes: one row per controller (shared axes), one column per :func:`time_windows` window."""
    plt = _plt()
    wins = time_windows(_T(data))
    ncol = len(wins)
    fig, axes = plt.subplots(len(rows), ncol, figsize=(WIDTH, max(1.8, height_per * len(rows) + 0.7)),
                             sharex="col", sharey=sharey, squeeze=False, layout="constrained",
                             gridspec_kw={"width_ratios": [2.0] + [1.0] * (ncol - 1)})
    for j, (title, t0, t1) in enumerate(wins):
        axes[0][j].set_xlim(t0, t1)
        if title:
            axes[0][j].set_title(title, fontsize=8)
        axes[-1][j].set_xlabel("time t [s]")
    return fig, axes, wins


def _row_label(ax, text: str, c: str) -> None:
    """The controller's name inside its panel (top left), in its colour."""
    ax.text(0.005, 0.97, text, transform=ax.transAxes, ha="left", va="top", fontsize=8, color=c,
            fontweight="bold", bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.8, "pad": 1.0})


def _fig_legend(fig, ax, ncol: int) -> None:
    """The legend of a grid of panels below it, so it never covers a column title or a trace."""
    handles, labels = ax.get_legend_handles_labels()
    if labels:
        fig.legend(handles, labels, loc="outside lower center", ncol=ncol, handlelength=2.2, columnspacing=1.2)


def _paper(data) -> dict | None:
    """The paper's marks to draw (None unless the runs are the paper's setup: :func:`mpcsmc_cli.paper.verdict`)."""
    from mpcsmc_cli.paper import paper_marks

    return paper_marks(data.scenario)


def _powered(data) -> list[str]:
    return [c for c in data.controllers if c != "open-loop"]


# ---------------------------------------------------------------------------
# Time responses
# ---------------------------------------------------------------------------


def _speed(data) -> bool:
    """The runs regulate the speed ω (``reference.quantity = "speed"``), not the angle θ."""
    return data.readings.get("reference.quantity") == "speed"


def _bound(analysis) -> dict:
    """The saved analysis' preview-optimal bound (its JSON object, shared with the comparison), or {}."""
    return (analysis.bound if analysis is not None else None) or {}


@_styled
def tracking_figure(data, analysis=None) -> Figure:
    fig, axes, wins = _panels(data, ["all"], height_per=2.4)
    first = next(iter(data.runs.values()))[0].trajectory
    bound = _bound(analysis)
    speed = _speed(data)
    col, sym = ("omega", "ω") if speed else ("theta", "θ")
    for j, (_, t0, t1) in enumerate(wins):
        ax = axes[0][j]
        lab = (lambda text: text) if j == 0 else (lambda text: None)
        _series(ax, *_window(first["t"], first["r"], t0, t1), color=REFERENCE_COLOR, ls="--", lw=1.6,
                label=lab("reference r"))
        for ctrl in data.controllers:
            tr = data.first_run(ctrl).trajectory
            _series(ax, *_window(tr["t"], tr[col], t0, t1), color=color(ctrl), label=lab(f"{sym}, {ctrl}"))
        if bound.get("t") and bound.get(col):
            _series(ax, *_window(bound["t"], bound[col], t0, t1), color="#444444", ls=":", lw=1.4,
                    label=lab(f"{sym}, preview-optimal bound"))
    axes[0][0].set_ylabel("speed [rad/s]" if speed else "angle [rad]")
    _fig_legend(fig, axes[0][0], 3)
    what = "speed ω" if speed else "angle θ"
    return Figure("tracking", f"Reference and {what}(t) of every controller",
                  f"The reference r(t) (dashed) and the measured {what} of each controller"
                  + (", with the trajectory of the preview-optimal bound (dotted)" if bound.get(col) else "")
                  + ("; beside the whole run, zooms on the first seconds and mid-run" if len(wins) > 1 else "")
                  + "." + _seed_note(data), figure_svg(fig, "tracking"))


@_styled
def error_figure(data, analysis=None) -> Figure:
    fig, axes, wins = _panels(data, ["all"], height_per=2.2)
    marks = _paper(data)
    speed = _speed(data)
    for j, (_, t0, t1) in enumerate(wins):
        ax = axes[0][j]
        for ctrl in data.controllers:
            tr = data.first_run(ctrl).trajectory
            _series(ax, *_window(tr["t"], tr["e"], t0, t1), color=color(ctrl), label=ctrl if j == 0 else None)
        if marks:
            band = marks.steady_state_error
            ax.axhspan(-band, band, color="#999999", alpha=0.15, lw=0,
                       label=f"paper's |e| < {band:g} rad" if j == 0 else None)
    axes[0][0].set_ylabel("error e = r − ω [rad/s]" if speed else "error e = r − θ [rad]")
    _fig_legend(fig, axes[0][0], 3)
    return Figure("error", "Tracking error e(t)",
                  ("Speed tracking error e = r − ω" if speed else "Tracking error e = r − θ") + " of each controller"
                  + (f"; the grey band is the paper's claimed steady-state error below {marks.steady_state_error:g} rad"
                     if marks else "")
                  + ("; beside the whole run, zooms on the first seconds and mid-run" if len(wins) > 1 else "")
                  + "." + _seed_note(data), figure_svg(fig, "error"))


@_styled
def step_figure(data, analysis=None) -> Figure | None:
    """The step experiment: the controlled quantity after the step, its 2 % band and the step figures."""
    blocks = {c: (data.first_run(c).metrics.get("step") or None) for c in data.controllers}
    blocks = {c: b for c, b in blocks.items() if isinstance(b, dict)}
    if not blocks:
        return None
    speed = _speed(data)
    col, unit = ("omega", "rad/s") if speed else ("theta", "rad")
    fig, (ax,) = _new(1, 3.0)
    first = next(iter(data.runs.values()))[0].trajectory
    _series(ax, first["t"], first["r"], color=REFERENCE_COLOR, ls="--", lw=1.6, label="reference r")
    for ctrl, b in blocks.items():
        tr = data.first_run(ctrl).trajectory
        _series(ax, tr["t"], tr[col], color=color(ctrl), label=ctrl)
        final = b.get("steady_state_value")
        if final is not None and math.isfinite(final) and final != 0:
            ax.axhspan(final - 0.02 * abs(final), final + 0.02 * abs(final), color=color(ctrl), alpha=0.12, lw=0)
    ax.set_ylabel(f"{'speed ω' if speed else 'angle θ'} [{unit}]")
    _legend(ax, 3)
    _time_axes([ax], _T(data))
    settle = [b.get("settling_time") for b in blocks.values()]
    settle = [v for v in settle if v is not None and math.isfinite(v)]
    if data.scenario is not None and settle:  # zoom on the transient: the step and 2.5 × the slowest settling
        from mpcsmc_cli.simulation import step_instant

        t_step = step_instant(data.scenario, next(iter(blocks))) or 0.0
        ax.set_xlim(0.0, min(_T(data), t_step + 2.5 * max(max(settle), 10 * _Ts(data))))
    parts = []
    for ctrl, b in blocks.items():
        def g(name, fmt=".3g"):
            v = b.get(name)
            return "–" if v is None or not math.isfinite(v) else format(v, fmt)

        parts.append(f"{ctrl}: rise {g('rise_time')} s, settling {g('settling_time')} s, "
                     f"overshoot {g('overshoot')} %, final {g('steady_state_value', '.4g')} {unit}")
    return Figure("step", "Step response", "The step experiment: each controller's response, its 2 % band about "
                  "its final value (shaded) and the reference (dashed); python-control step_info definitions, "
                  "times from the step instant. " + "; ".join(parts) + "." + _seed_note(data),
                  figure_svg(fig, "step"))


@_styled
def control_figure(data, analysis=None) -> Figure:
    ctrls = _powered(data) or data.controllers
    fig, axes, wins = _panels(data, ctrls)
    u_max = _u_max(data)
    marks = _paper(data)
    for i, ctrl in enumerate(ctrls):
        tr = data.first_run(ctrl).trajectory
        u = np.asarray(tr["u"], dtype=float)
        for j, (_, t0, t1) in enumerate(wins):
            ax = axes[i][j]
            if u_max is not None:
                # the saturation band lies outside the limits, so a trace at ±u_max runs along its edge
                # instead of hiding under a limit line of its own colour
                ax.axhspan(u_max, 1.3 * u_max, color=LIMIT_COLOR, alpha=0.12, lw=0,
                           label="saturation |u| ≥ u_max" if i == 0 and j == 0 else None)
                ax.axhspan(-1.3 * u_max, -u_max, color=LIMIT_COLOR, alpha=0.12, lw=0)
                if marks:
                    for sgn in (1, -1):
                        ax.axhline(sgn * marks.u_typical, color="#555555", ls=":", lw=0.9,
                                   label=f"paper's ±{marks.u_typical:g} V" if i == 0 and j == 0 and sgn > 0 else None)
            tw, uw = _window(tr["t"], u, t0, t1)
            _series(ax, tw, uw, color=color(ctrl), lw=0.9)
        if u_max is not None:
            axes[i][0].set_ylim(-1.3 * u_max, 1.3 * u_max)
            at = float(np.mean(np.abs(u) >= u_max * (1 - 1e-9))) if len(u) else math.nan
            _row_label(axes[i][0], f"{ctrl}: at ±u_max {100 * at:.0f} % of the run", color(ctrl))
        else:
            _row_label(axes[i][0], ctrl, color(ctrl))
        axes[i][0].set_ylabel("u [V]")
    _fig_legend(fig, axes[0][0], 2)
    lim = f" ±u_max = ±{u_max:g} V" if u_max is not None else ""
    return Figure("control", "Control voltage u(t) with the actuator limit",
                  f"Applied voltage, one panel per controller on shared axes (open-loop, u = 0, left out); "
                  f"shaded: the saturation band beyond{lim}"
                  + (f"; dotted: the paper's claim that |u| stays mostly within ±{marks.u_typical:g} V" if marks else "")
                  + (". Long runs: the whole run as a min/max envelope, and zooms on the first seconds and "
                     "mid-run" if len(wins) > 1 else "") + "." + _seed_note(data), figure_svg(fig, "control"))


@_styled
def hybrid_split_figure(data, analysis=None) -> Figure | None:
    run = data.first_run("hybrid")
    if run is None:
        return None
    tr = run.trajectory
    alpha = data.scenario.hybrid.alpha if data.scenario is not None else None
    fig, (ax,) = _new(1, 2.8)
    _series(ax, tr["t"], tr["u_mpc"], color="#ff7f0e", lw=1.0, label="u_MPC")
    _series(ax, tr["t"], tr["u_smc"], color="#2ca02c", lw=1.0, label="u_SMC")
    _series(ax, tr["t"], tr["u"], color=color("hybrid"), lw=1.4, label="u = sat(α u_MPC + (1 − α) u_SMC)")
    u_max = _u_max(data)
    if u_max is not None:
        for sgn in (1, -1):
            ax.axhline(sgn * u_max, color=LIMIT_COLOR, ls="--", lw=1.0, label="±u_max" if sgn > 0 else None)
    ax.set_ylabel("voltage [V]")
    _legend(ax, 2)
    _time_axes([ax], _T(data))
    a = f" (α = {alpha:g})" if alpha is not None else ""
    return Figure("hybrid-split", "The hybrid's two parts: u_MPC and u_SMC",
                  f"The MPC and sliding-mode parts of the hybrid law and the applied, saturated blend{a}."
                  + _seed_note(data), figure_svg(fig, "hybrid-split"))


def _smc_controllers(data) -> list[str]:
    out = []
    for ctrl in data.controllers:
        tr = data.first_run(ctrl).trajectory
        if np.isfinite(tr["k"]).any():
            out.append(ctrl)
    return out


@_styled
def gain_figure(data, analysis=None) -> Figure | None:
    ctrls = _smc_controllers(data)
    if not ctrls:
        return None
    fig, axes, wins = _panels(data, ctrls, height_per=1.2)
    marks = _paper(data)
    for i, ctrl in enumerate(ctrls):
        tr = data.first_run(ctrl).trajectory
        for j, (_, t0, t1) in enumerate(wins):
            ax = axes[i][j]
            if data.scenario is not None:
                smc = data.scenario.smc
                # above the curve (zorder): the gain rests on k_max for most of a run and hid the line
                ax.axhline(smc.k_max, color=LIMIT_COLOR, ls="--", lw=1.3, zorder=4,
                           label=f"k_max = {smc.k_max:g}" if i == 0 and j == 0 else None)
                ax.axhline(smc.k0, color="#555555", ls="-.", lw=1.0,
                           label=f"k(0) = {smc.k0:g}" if i == 0 and j == 0 else None)
            if marks:
                ax.axhline(marks.k_peak, color="#555555", ls=":", lw=1.0,
                           label=f"paper: peak ≈ {marks.k_peak:g}, then falls" if i == 0 and j == 0 else None)
            tw, kw = _window(tr["t"], tr["k"], t0, t1)
            _series(ax, tw, kw, color=color(ctrl))
        _row_label(axes[i][0], ctrl, color(ctrl))
        axes[i][0].set_ylabel("k [V]")
    if data.scenario is not None:  # room above k_max, so the line is not drawn on the panel's edge
        lo, hi = axes[0][0].get_ylim()
        k_max = data.scenario.smc.k_max
        if math.isfinite(k_max) and hi < k_max + 0.08 * (k_max - lo):
            axes[0][0].set_ylim(lo, k_max + 0.08 * (k_max - lo))
    _fig_legend(fig, axes[0][0], 3)
    return Figure("gain", "Adaptive gain k(t)",
                  "The sliding-mode gain under the adaptation law, one panel per sliding-mode controller "
                  "(shared axes, so the hybrid's gain is not hidden under the SMC's)"
                  + ("; the paper says it rises from 15 to about 35 and falls again" if marks else "")
                  + "." + _seed_note(data), figure_svg(fig, "gain"))


@_styled
def sliding_figure(data, analysis=None) -> Figure | None:
    ctrls = _smc_controllers(data)
    if not ctrls:
        return None
    eta = data.scenario.smc.eta if data.scenario is not None else None
    fig, axes, wins = _panels(data, ctrls, height_per=1.2)
    lim = 0.0
    for i, ctrl in enumerate(ctrls):
        tr = data.first_run(ctrl).trajectory
        sv = np.asarray(tr["s"], dtype=float)
        fin = np.abs(sv[np.isfinite(sv)])
        if len(fin):
            lim = max(lim, 1.1 * float(np.quantile(fin, 0.98)))
        for j, (_, t0, t1) in enumerate(wins):
            ax = axes[i][j]
            if eta is not None:  # the band and its edges drawn over the trace, so a thin layer stays visible
                ax.axhspan(-eta, eta, color="#9467bd", alpha=0.3, lw=0, zorder=3,
                           label=f"boundary layer ±η = ±{eta:g}" if i == 0 and j == 0 else None)
                for sgn in (1, -1):
                    ax.axhline(sgn * eta, color="#6a3d9a", lw=0.8, zorder=3)
            tw, sw = _window(tr["t"], sv, t0, t1)
            _series(ax, tw, sw, color=color(ctrl), lw=0.9)
        _row_label(axes[i][0], ctrl, color(ctrl))
    if eta is not None:
        lim = max(lim, 4 * eta)
    if lim > 0:
        axes[0][0].set_ylim(-lim, lim)
    # a layer thinner than a twentieth of the range would be a hairline: |s| <= eta linear, beyond it
    # logarithmic (symlog), so the band the legend names is seen
    symlog = eta is not None and eta > 0 and lim > 20 * eta
    if symlog:
        decades = [10.0 ** k for k in range(math.ceil(math.log10(eta)), math.floor(math.log10(lim)) + 1)]
        ticks = [-v for v in reversed(decades)] + [0.0] + decades
        for row in axes:
            for ax in row:
                ax.set_yscale("symlog", linthresh=eta, linscale=1.0)
                ax.set_yticks(ticks, [f"{v:g}" for v in ticks])
                ax.minorticks_off()
        axes[0][0].set_ylim(-lim, lim)
    unit = " [rad/s²]" if data.scenario is not None and data.scenario.smc.surface == "error-derivatives" else ""
    for i in range(len(ctrls)):
        axes[i][0].set_ylabel("s" + unit)
    _fig_legend(fig, axes[0][0], 2)
    return Figure("sliding", "Sliding variable s(t) and the boundary layer",
                  "The sliding variable, one panel per sliding-mode controller on shared axes, with the boundary "
                  "layer |s| ≤ η shaded; the vertical range covers 98 % of the samples (rarer spikes run off "
                  "the panel)" + ("; the vertical axis is linear inside ±η and logarithmic beyond (symlog), so "
                                  "the layer is visible beside the range of s" if symlog else "")
                  + "." + _seed_note(data), figure_svg(fig, "sliding"))


def _intervals(t: np.ndarray, mask: np.ndarray, dt: float) -> list[tuple[float, float]]:
    out = []
    idx = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(int), [0]])))
    for a, b in zip(idx[::2], idx[1::2]):
        out.append((float(t[a]), float(t[b - 1] + dt)))
    return out


def _shade(ax, t: np.ndarray, mask: np.ndarray, dt: float, color: str, alpha: float, label: str | None) -> None:
    """Shade the time intervals where ``mask`` holds (one path, however many intervals)."""
    spans = _intervals(t, mask, dt)
    if not spans:
        return
    # gaps narrower than ~1/2000 of the axis are invisible: merge across them (keeps long runs' SVG small)
    min_gap = (float(t[-1]) - float(t[0])) / 2000.0 if len(t) > 1 else 0.0
    merged = [spans[0]]
    for a, b in spans[1:]:
        if a - merged[-1][1] < min_gap:
            merged[-1] = (merged[-1][0], b)
        else:
            merged.append((a, b))
    spans = merged
    xs, ys = [], []
    for a, b in spans:
        xs += [a, a, b, b]
        ys += [0, 1, 1, 0]
    ax.fill_between(xs, 0, ys, color=color, alpha=alpha, lw=0, transform=ax.get_xaxis_transform(), label=label)


SIGN_COLORS = ("#1a9850", "#d7301f")
"""The sign strip of dV/dt: green where V falls, red where it rises."""
SIGN_BINS = 600
"""Most cells of a sign strip; a cell of several samples is coloured by its share of dV/dt > 0."""


SIGN_LEVELS = 5
"""Colour levels of a sign-strip cell (its share of samples with dV/dt > 0, rounded to quarters)."""


def _sign_strip(ax, t: np.ndarray, positive: np.ndarray, t0: float, t1: float) -> None:
    """The sign of dV/dt along [t0, t1] as a strip of at most :data:`SIGN_BINS` cells (vector, no image).

    Each cell is coloured from green (every sample dV/dt ≤ 0) through yellow
    (half) to red (every sample > 0) by its share of samples with dV/dt > 0,
    rounded to :data:`SIGN_LEVELS` levels; neighbouring cells of one level are
    drawn as one bar, so a long run shows where V rises as a density and the
    SVG stays small.
    """
    from matplotlib.colors import LinearSegmentedColormap

    n = len(positive)
    if n == 0:
        return
    cells = min(n, SIGN_BINS)
    edges = np.linspace(0, n, cells + 1).astype(int)
    share = np.array([positive[a:b].mean() if b > a else 0.0 for a, b in zip(edges[:-1], edges[1:])])
    level = np.rint(share * (SIGN_LEVELS - 1)).astype(int)
    dt = float(t[1] - t[0]) if n > 1 else float(t1 - t0)
    left = np.asarray(t, dtype=float)[np.minimum(edges[:-1], n - 1)]
    right = np.asarray(t, dtype=float)[np.minimum(edges[1:], n) - 1] + dt
    cmap = LinearSegmentedColormap.from_list("sign", [SIGN_COLORS[0], "#fee08b", SIGN_COLORS[1]])
    for lv in range(SIGN_LEVELS):
        idx = np.flatnonzero(level == lv)
        if not len(idx):
            continue
        runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
        bars = [(float(left[r[0]]), float(right[r[-1]] - left[r[0]])) for r in runs]
        ax.broken_barh(bars, (0.0, 1.0), facecolors=cmap(lv / (SIGN_LEVELS - 1)), lw=0)
    ax.set_ylim(0.0, 1.0)


@_styled
def lyapunov_figure(data, analysis=None) -> Figure | None:
    ctrls = [c for c in _smc_controllers(data) if np.isfinite(data.first_run(c).trajectory["V"]).any()]
    if not ctrls:
        return None
    plt = _plt()
    wins = time_windows(_T(data))
    ncol = len(wins)
    ratios = []
    for _ in ctrls:
        ratios += [1.0, 1.0, 0.22]
    fig, axes = plt.subplots(3 * len(ctrls), ncol, figsize=(WIDTH, 2.5 * len(ctrls) + 0.6), sharex="col",
                             squeeze=False, layout="constrained",
                             gridspec_kw={"height_ratios": ratios, "width_ratios": [2.0] + [1.0] * (ncol - 1)})
    dt = _Ts(data)
    fracs = []
    for i, ctrl in enumerate(ctrls):
        tr = data.first_run(ctrl).trajectory
        t = np.asarray(tr["t"], dtype=float)
        V = np.asarray(tr["V"], dtype=float)
        vdot = np.asarray(tr["V_dot"], dtype=float)
        pos = np.nan_to_num(vdot, nan=-1.0) > 0
        fracs.append(f"{ctrl} {100 * float(np.mean(pos)):.0f} %")
        for j, (title, t0, t1) in enumerate(wins):
            a_v, a_d, a_s = axes[3 * i][j], axes[3 * i + 1][j], axes[3 * i + 2][j]
            m = (t >= t0) & (t <= t1)
            tw = t[m]
            _series(a_v, tw, np.where(V[m] > 0, V[m], np.nan), color=color(ctrl))
            _series(a_d, tw, np.where(np.abs(vdot[m]) > 0, np.abs(vdot[m]), np.nan), color=color(ctrl), lw=0.7)
            for ax in (a_v, a_d):
                ax.set_yscale("log")
            _sign_strip(a_s, tw, pos[m], t0, t1)
            a_s.set_yticks([])
            a_s.grid(False)
            a_s.set_xlim(t0, t1)
            if i == 0 and title:
                a_v.set_title(title, fontsize=8)
        _row_label(axes[3 * i][0], ctrl, color(ctrl))
        axes[3 * i][0].set_ylabel("V (log)")
        axes[3 * i + 1][0].set_ylabel("|dV/dt| (log)")
        axes[3 * i + 2][0].set_ylabel("sign", rotation=0, ha="right", va="center")
    for j in range(ncol):
        axes[-1][j].set_xlabel("time t [s]")
    from matplotlib.patches import Patch

    fig.legend([Patch(color=SIGN_COLORS[1]), Patch(color="#fee08b"), Patch(color=SIGN_COLORS[0])],
               ["dV/dt > 0 (V rises)", "half of a cell's samples each", "dV/dt ≤ 0"],
               loc="outside lower center", ncol=3)
    return Figure("lyapunov", "Lyapunov function V(t) and its derivative dV/dt",
                  "Per sliding-mode controller: the Lyapunov candidate V = s²/2 + (k − k*)²/(2γ) and the magnitude "
                  "of its derivative dV/dt on log scales, with the sign of dV/dt as a strip (red: V rises, so the "
                  f"paper's Lyapunov argument does not hold there; {', '.join(fracs)} of the time; where a strip cell "
                  "spans several samples its colour is the share of them with dV/dt > 0)."
                  + _seed_note(data), figure_svg(fig, "lyapunov"))


def reference_rate(data) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """t, r and ṙ of the reference: exact from the saved scenario, else a central difference of the saved r."""
    tr = next(iter(data.runs.values()))[0].trajectory
    t, r = tr["t"], tr["r"]
    if data.scenario is not None and data.scenario.reference.kind == "sines":
        try:
            from mpcsmc_cli.reference import sample_reference

            ref = sample_reference(data.scenario.reference, data.scenario.simulation.Ts, len(t),
                                   base_dir=data.scenario.base_dir, source=data.scenario.source)
            return ref.t[: len(t)], ref.r[: len(t)], ref.rd[: len(t)]
        except Exception:  # noqa: BLE001 - fall back to the saved samples
            pass
    rd = np.gradient(r, t) if len(t) > 2 else np.zeros_like(r)
    return t, r, rd


@_styled
def phase_figure(data, analysis=None) -> Figure:
    plt = _plt()
    ctrls = data.controllers
    ncol = min(3, len(ctrls))
    nrow = int(math.ceil(len(ctrls) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(WIDTH, 2.3 * nrow + 0.5), sharex=True, sharey=True,
                             squeeze=False, layout="constrained")
    _, r, rd = reference_rate(data)
    step = max(1, len(r) // MAX_POINTS)
    for n, ctrl in enumerate(ctrls):
        ax = axes[n // ncol][n % ncol]
        if not _speed(data):  # in speed mode r is ω, not a point of the (θ, ω) plane
            ax.plot(r[::step], rd[::step], color=REFERENCE_COLOR, ls="--", lw=1.0,
                    label="reference orbit (r, ṙ)" if n == 0 else None)
            ax.plot(r[:1], rd[:1], marker=">", color=REFERENCE_COLOR, ms=5, ls="none",
                    label="reference at t = 0" if n == 0 else None)
        tr = data.first_run(ctrl).trajectory
        th, om = np.asarray(tr["theta"], dtype=float), np.asarray(tr["omega"], dtype=float)
        st = max(1, len(th) // MAX_POINTS)
        ax.plot(th[::st], om[::st], color=color(ctrl), lw=0.8)
        ax.plot(th[-1:], om[-1:], "o", color=color(ctrl), ms=3.5, label="final state" if n == 0 else None)
        _row_label(ax, ctrl, color(ctrl))
        if n // ncol == nrow - 1:
            ax.set_xlabel("angle θ [rad]")
        if n % ncol == 0:
            ax.set_ylabel("speed ω [rad/s]")
    for n in range(len(ctrls), nrow * ncol):
        axes[n // ncol][n % ncol].set_visible(False)
    handles, labels = axes[0][0].get_legend_handles_labels()
    if labels:
        fig.legend(handles, labels, loc="outside lower center", ncol=3)
    return Figure("phase", "Phase portrait θ–ω with the reference orbit",
                  "The phase portrait, one panel per controller on shared axes: the trajectory in the (θ, ω) plane "
                  "from x(0) (dot: final state) against the orbit (r, ṙ) the reference traces (triangle: its "
                  "start)." + _seed_note(data), figure_svg(fig, "phase"))


# ---------------------------------------------------------------------------
# Metrics
# ---------------------------------------------------------------------------

BAR_METRICS = ("ISE", "IAE", "ITAE", "peak_abs_e", "int_u2", "TV_u")
LOG_BARS_RATIO = 20.0
"""A metric whose largest and smallest positive means differ by more than this is drawn on a log axis."""


@_styled
def metric_bars_figure(data, analysis=None, paper: dict | None = None) -> Figure:
    from mpcsmc_cli.metrics import metric_labels

    METRIC_LABELS = metric_labels("rad/s" if _speed(data) else "rad")
    from mpcsmc_cli.stats import ci_halfwidth

    plt = _plt()
    fig, axes = plt.subplots(2, 3, figsize=(WIDTH, 4.4), layout="constrained")
    ctrls = data.controllers
    x = np.arange(len(ctrls))
    bound = _bound(analysis)
    for ax, name in zip(axes.ravel(), BAR_METRICS):
        means, errs = [], []
        for ctrl in ctrls:
            m = data.comparison.stats(ctrl, name)
            mean = None if m is None else m.mean
            means.append(math.nan if mean is None else float(mean))
            e = ci_halfwidth(None if m is None else m.ci95)
            errs.append(0.0 if not math.isfinite(e) else e)
        ax.bar(x, means, color=[color(c) for c in ctrls], alpha=0.85, width=0.65)
        ax.errorbar(x, means, yerr=errs, fmt="none", ecolor="#000000", capsize=3, lw=1.0)
        if paper and name in (paper.get("hybrid") or {}):
            for ctrl in ("hybrid", "pid"):
                val = (paper.get(ctrl) or {}).get(name)
                if ctrl in ctrls and val is not None:
                    ax.plot([ctrls.index(ctrl)], [val], marker="D", mfc="white", mec="#000000", ms=5,
                            ls="none", label="paper" if ctrl == "hybrid" else None)
        if bound.get(name) is not None:
            ax.axhline(float(bound[name]), color="#444444", ls=":", lw=1.2, label="preview-optimal bound")
        ax.set_title(METRIC_LABELS.get(name, name))
        ax.set_xticks(x)
        ax.set_xticklabels(ctrls, rotation=30, ha="right")
        ax.grid(axis="x", visible=False)
        pos = [v for v in means if math.isfinite(v) and v > 0]
        if len(pos) >= 2 and max(pos) / min(pos) > LOG_BARS_RATIO:
            # one bar (the unpowered motor, a diverging law) would squash the rest: a log axis keeps each readable
            ax.set_yscale("log")
            ax.set_title(METRIC_LABELS.get(name, name) + " (log)")
        else:
            ax.set_ylim(bottom=0.0)  # every metric is >= 0; a t-interval reaching below 0 is clipped
    handles, labels = {}, {}
    for ax in axes.ravel():
        for h, lab in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(lab, h)
    if handles:
        fig.legend(list(handles.values()), list(handles.keys()), loc="outside lower center", ncol=len(handles))
    n = len(data.seeds)
    return Figure("metric-bars", "Metrics with 95 % confidence intervals",
                  f"Mean over {n} seed{'s' if n > 1 else ''} with the 95 % confidence interval (error bars; "
                  "none with one seed)" + ("; white diamonds: the paper's reported values" if paper else "")
                  + f"; dotted: the preview-optimal bound where it was computed; panels marked (log) span more "
                  f"than a factor {LOG_BARS_RATIO:g} and use a log axis.", figure_svg(fig, "metric-bars"))


# ---------------------------------------------------------------------------
# Analysis-based figures (None when the analysis was not saved)
# ---------------------------------------------------------------------------


@_styled
def bode_figure(data, analysis=None) -> Figure | None:
    bode = analysis.bode if analysis is not None else None
    curves = {} if bode is None else {k: c for k, c in (("plant", bode.plant), ("pid_loop", bode.pid_loop)) if c.omega}
    if not curves:
        return None
    fig, axes = _new(2, 4.4)
    styles = {"plant": ("#333333", "plant θ/u"), "pid_loop": (color("pid"), "PID loop gain C·P")}
    for key, c in curves.items():
        col, label = styles.get(key, (None, key))
        w = np.asarray(c.omega, dtype=float)
        axes[0].semilogx(w, np.asarray(c.mag_db, dtype=float), color=col, label=label)
        axes[1].semilogx(w, np.asarray(c.phase_deg, dtype=float), color=col, label=label)
    axes[0].axhline(0.0, color="#000000", lw=0.8)
    axes[1].axhline(-180.0, color="#000000", lw=0.8)
    m = analysis.margins.pid if analysis.margins is not None else None
    notes = []
    gm, pm, wcg, wcp = (None, None, None, None) if m is None else (m.gm, m.pm, m.wcg, m.wcp)
    if pm is not None and wcp is not None and math.isfinite(wcp) and wcp > 0:
        axes[1].plot([wcp, wcp], [-180.0, -180.0 + pm], color=LIMIT_COLOR, lw=2.0)
        axes[0].axvline(wcp, color=LIMIT_COLOR, ls=":", lw=1.0)
        notes.append(f"phase margin {pm:.1f}° at ω = {wcp:.3g} rad/s")
    if gm is not None and wcg is not None and math.isfinite(gm) and gm > 0 and math.isfinite(wcg) and wcg > 0:
        gm_db = 20 * math.log10(gm)
        axes[0].plot([wcg, wcg], [0.0, -gm_db], color="#1a9850", lw=2.0)
        axes[1].axvline(wcg, color="#1a9850", ls=":", lw=1.0)
        notes.append(f"gain margin {gm_db:.1f} dB at ω = {wcg:.3g} rad/s")
    elif gm is None or (isinstance(gm, float) and not math.isfinite(gm)):
        notes.append("gain margin infinite (the phase never crosses −180°)")
    axes[0].set_ylabel("magnitude [dB]")
    axes[1].set_ylabel("phase [deg]")
    axes[1].set_xlabel("angular frequency ω [rad/s]")
    axes[0].legend(loc="lower left")
    if notes:
        axes[0].set_title("PID loop: " + "; ".join(notes))
    note = bode.note.strip()
    return Figure("bode", "Bode plots with the PID loop's margins",
                  "Frequency response of the linearised plant θ/u at rest and of the PID loop gain C·P, "
                  "with the gain and phase margins marked (bars) at their crossover frequencies."
                  + (f" From the analysis: {note}." if note else ""), figure_svg(fig, "bode"))


_POLE_STYLE = {
    "plant_rest": ("x", "#333333", "plant at rest"),
    "plant_peak": ("+", "#8c564b", "plant at peak speed"),
    "sliding_surface": ("o", color("smc"), "sliding dynamics (s = 0)"),
    "plant_rest_euler": ("x", "#333333", "plant at rest, forward Euler"),
    "plant_rest_zoh": ("+", "#8c564b", "plant at rest, ZOH"),
    "mpc_closed_loop": ("s", color("mpc"), "MPC closed loop at rest"),
    "mpc_closed_loop_peak": ("D", color("mpc"), "MPC closed loop at peak speed"),
    "hybrid_linear_k0": ("v", color("hybrid"), "hybrid linear part, k = k0"),
    "hybrid_linear_k_max": ("<", color("hybrid"), "hybrid linear part, k = k_max"),
    "smc_linear_k0": ("v", color("smc"), "SMC alone linear part, k = k0"),
    "smc_linear_k_max": ("<", color("smc"), "SMC alone linear part, k = k_max"),
    "pid_closed_loop": ("^", color("pid"), "PID closed loop"),
}
#: Eigenvalue sets of continuous-time models (s-plane); every other set is discrete (z-plane).
CONTINUOUS_POLES = ("plant_rest", "plant_peak", "sliding_surface")


def _is_discrete(name: str) -> bool:
    """Whether the eigenvalue set ``name`` is of a discrete-time model (z-plane)."""
    return not (name in CONTINUOUS_POLES or "continuous" in name)


def _analysed_poles(analysis) -> dict[str, tuple]:
    """Every eigenvalue set of the analysis (:class:`~mpcsmc_cli.analysis.records.Analysis`); the linear laws of
    ``mpc`` fill in sets an older ``poles`` lacks."""
    if analysis is None:
        return {}
    poles = analysis.poles.sets() if analysis.poles is not None else {}
    mpc = analysis.mpc
    for law in ("hybrid_linear", "smc_linear"):
        part = getattr(mpc, law) if mpc is not None else None
        for k in ("k0", "k_max"):
            ev = getattr(part, k).closed_loop_eigenvalues if part is not None else None
            if ev and f"{law}_{k}" not in poles:
                poles[f"{law}_{k}"] = ev
    return {k: v for k, v in poles.items() if v}


def _pole_label(k: str, z: np.ndarray, discrete: bool) -> str:
    label = _POLE_STYLE.get(k, ("d", None, k))[2]
    if discrete and len(z):
        rho = float(np.max(np.hypot(z[:, 0], z[:, 1])))
        state = ", on the unit circle" if abs(rho - 1) < 1e-9 else (", UNSTABLE" if rho > 1 else "")
        label += f" (|z|max {rho:.4f}{state})"
    return label


@_styled
def pole_figure(data, analysis=None) -> Figure | None:
    sets = _analysed_poles(analysis)
    if not sets:
        return None
    cont = {k: v for k, v in sets.items() if not _is_discrete(k)}
    disc = {k: v for k, v in sets.items() if _is_discrete(k)}
    plt = _plt()
    ncols = (1 if cont else 0) + (2 if disc else 0)
    fig, axes = plt.subplots(1, ncols, figsize=(WIDTH, 3.6), squeeze=False, layout="constrained")
    axes = list(axes[0])
    col = 0
    handles: dict[str, Any] = {}
    if cont:
        ax = axes[col]
        col += 1
        for k, v in cont.items():
            mk, c, _ = _POLE_STYLE.get(k, ("d", None, k))
            z = np.asarray(v, dtype=float)
            (h,) = ax.plot(z[:, 0], z[:, 1], mk, color=c, ms=7, mfc="none" if mk in "os^vD<" else c, mew=1.5)
            handles[_pole_label(k, z, False)] = h
        ax.axvline(0.0, color="#000000", lw=0.8)
        ax.axhline(0.0, color="#000000", lw=0.5)
        ax.set_xscale("symlog", linthresh=1.0)
        ax.set_xlabel("Re s [1/s] (symlog)")
        ax.set_ylabel("Im s [rad/s]")
        ax.set_title("continuous time (s-plane)")
    if disc:
        th = np.linspace(0, 2 * np.pi, 721)
        every = np.concatenate([np.asarray(v, dtype=float) for v in disc.values()])
        near = every[np.hypot(every[:, 0] - 1, every[:, 1]) < 0.08]
        w = max(0.01, 1.3 * float(np.max(np.hypot(near[:, 0] - 1, near[:, 1])))) if len(near) else 0.05
        for ax, zoom in ((axes[col], False), (axes[col + 1], True)):
            ax.plot(np.cos(th), np.sin(th), color="#000000", lw=0.8)
            for k, v in disc.items():
                mk, c, _ = _POLE_STYLE.get(k, ("d", None, k))
                z = np.asarray(v, dtype=float)
                (h,) = ax.plot(z[:, 0], z[:, 1], mk, color=c, ms=6, mfc="none", mew=1.4)
                handles.setdefault(_pole_label(k, z, True), h)
            ax.set_xlabel("Re z")
            if zoom:
                ax.set_xlim(1 - w, 1 + w)
                ax.set_ylim(-w, w)
                ax.set_aspect("equal", adjustable="box")
                ax.set_title(f"zoom near z = 1 (±{w:.2g})")
            else:
                r = max(1.1, 1.05 * float(np.max(np.abs(every))))
                ax.set_xlim(-r, r)
                ax.set_ylim(-r, r)
                ax.set_aspect("equal", adjustable="box")
                ax.set_ylabel("Im z")
                ax.set_title(f"z-plane, Ts = {_Ts(data):g} s")
    fig.legend(list(handles.values()), list(handles.keys()), loc="outside lower center", ncol=2, fontsize=7)
    return Figure("poles", "Pole and eigenvalue map",
                  "Poles of the linearised plant, eigenvalues of the sliding dynamics and of every analysed linear "
                  "law (MPC at rest and at peak speed, the hybrid's and the SMC's linear parts at k = k0 and "
                  "k = k_max, PID), unstable ones included; stable continuous-time eigenvalues lie left of the "
                  "imaginary axis, stable discrete-time ones inside the unit circle; the right panel zooms on "
                  "z = 1, where the sampled modes crowd.", figure_svg(fig, "poles"))


@_styled
def feasibility_figure(data, analysis=None) -> Figure | None:
    feas = analysis.feasibility if analysis is not None else None
    if feas is None or not (feas.t and feas.u_required):
        return None
    t = np.asarray(feas.t, dtype=float)
    u = np.asarray(feas.u_required, dtype=float)
    u_max = float(feas.u_max or (_u_max(data) or math.nan))
    fig, (ax,) = _new(1, 2.8)
    _series(ax, t, u, color="#000000", label="voltage the reference needs (flatness)")
    if math.isfinite(u_max):
        # over the red shading of the instants the reference asks for more (it covers the whole height)
        ax.axhspan(-u_max, u_max, color="#4daf4a", alpha=0.35, lw=0, zorder=1.5, label="reachable |u| ≤ u_max")
        for sgn in (1, -1):
            ax.axhline(sgn * u_max, color=LIMIT_COLOR, ls="--", lw=1.2, label="±u_max" if sgn > 0 else None)
        over = np.abs(u) > u_max
        _shade(ax, t, over, float(t[1] - t[0]) if len(t) > 1 else 0.0, LIMIT_COLOR, 0.08,
               "reference asks for more than u_max")
    ax.set_ylabel("voltage [V]")
    _legend(ax, 2)
    _time_axes([ax], max(_T(data), float(t[-1])))
    peak = feas.peak_voltage
    frac = feas.fraction_over
    extra = ""
    if peak is not None:
        extra += f" Peak {peak:.4g} V against ±{u_max:g} V"
        if frac is not None:
            extra += f"; over the limit {100 * frac:.0f} % of the time"
        extra += "."
    return Figure("feasibility", "Voltage the reference needs against the limit",
                  "The input voltage an exact tracking of r(t) requires (the plant is differentially flat in θ; "
                  "the deterministic part of the disturbance included), with the actuator limit." + extra,
                  figure_svg(fig, "feasibility"))


_LOOP_STYLE = {"pid": (color("pid"), "-", "PID"), "mpc": (color("mpc"), "-", "MPC"),
               "hybrid_k0": (color("hybrid"), "-", "hybrid, k = k0"), "hybrid_k_max": (color("hybrid"), "--", "hybrid, k = k_max"),
               "smc_k0": (color("smc"), "-", "SMC, k = k0"), "smc_k_max": (color("smc"), "--", "SMC, k = k_max")}


@_styled
def sensitivity_figure(data, analysis=None) -> Figure | None:
    loops = analysis.loops if analysis is not None else None
    if loops is None:
        return None
    curves = {name: lp for name, lp in loops.laws() if lp.omega and lp.S_db}
    if not curves:
        return None
    fig, axes = _new(2, 4.4)
    unstable = []
    for name, lp in curves.items():
        c, ls, label = _LOOP_STYLE.get(name, ("#9467bd", "-", name))
        if not lp.stable:
            unstable.append(label)
            continue
        w = np.asarray(lp.omega, dtype=float)
        axes[0].semilogx(w, np.asarray(lp.S_db, dtype=float), color=c, ls=ls,
                         label=f"{label} (peak |S| {lp.peak_S:.3g})" if _num(lp.peak_S) else label)
        axes[1].semilogx(w, np.asarray(lp.T_db, dtype=float), color=c, ls=ls)
    for ax in axes:
        ax.axhline(0.0, color="#000000", lw=0.6)
    axes[0].axhline(20 * math.log10(2.0), color="#555555", ls=":", lw=0.9, label="|S| = 2 (6 dB)")
    axes[0].set_ylabel("|S| [dB]")
    axes[1].set_ylabel("|T| [dB]")
    axes[1].set_xlabel("ω [rad/s] (up to the Nyquist frequency π/Ts)")
    _legend(axes[0], 2)
    note = (" Left out, their closed loop being unstable (no steady-state S or T): " + ", ".join(unstable) + "."
            if unstable else "")
    return Figure("sensitivity", "Sensitivity S and complementary sensitivity T of every loop",
                  "S = 1/(1 + L) and T = L/(1 + L) of the PID loop and of the unconstrained MPC and the hybrid's "
                  "and SMC's linear parts as state feedbacks, each broken at the plant input (discrete, at rest); "
                  "a peak |S| above 2 (dotted) means less than 6 dB of gain margin in the disk sense." + note,
                  figure_svg(fig, "sensitivity"))


def _num(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


@_styled
def spectrum_figure(data, analysis=None) -> Figure | None:
    from mpcsmc_cli.metrics import CHATTER_SPLIT_HZ, u_spectrum

    Ts = _Ts(data)
    ctrls = [c for c in _powered(data) if data.first_run(c).status == "ok" or len(data.first_run(c).trajectory["u"]) > 8]
    if not ctrls:
        return None
    fig, (ax,) = _new(1, 3.0)
    for ctrl in ctrls:
        f, p = u_spectrum(data.first_run(ctrl).trajectory["u"], Ts)
        keep = (f > 0) & (p > 0)
        if keep.any():
            ax.loglog(f[keep], p[keep], color=color(ctrl), lw=1.0, label=ctrl)
    ax.axvline(CHATTER_SPLIT_HZ, color="#555555", ls=":", lw=1.0, label=f"split {CHATTER_SPLIT_HZ:g} Hz")
    ax.set_xlabel("frequency f [Hz] (up to the Nyquist frequency 1/(2 Ts))")
    ax.set_ylabel("PSD of u [V²/Hz]")
    _legend(ax, 5)
    return Figure("spectrum", "Spectrum of the control voltage u",
                  "Welch power spectral density of u − mean(u) of each powered controller; power right of the "
                  f"dotted line ({CHATTER_SPLIT_HZ:g} Hz) counts as chattering in the table of section 2."
                  + _seed_note(data), figure_svg(fig, "spectrum"))


#: The figures in report order: (id, function).
FIGURES: tuple[tuple[str, Callable[..., Any]], ...] = (
    ("tracking", tracking_figure),
    ("error", error_figure),
    ("control", control_figure),
    ("hybrid-split", hybrid_split_figure),
    ("gain", gain_figure),
    ("sliding", sliding_figure),
    ("lyapunov", lyapunov_figure),
    ("spectrum", spectrum_figure),
    ("phase", phase_figure),
    ("metric-bars", metric_bars_figure),
    ("bode", bode_figure),
    ("sensitivity", sensitivity_figure),
    ("poles", pole_figure),
    ("feasibility", feasibility_figure),
    ("step", step_figure),
)
OPTIONAL_FIGURES = frozenset({"step"})
"""Figures left out (no placeholder) when they do not apply: ``step`` outside a step experiment."""

FIGURE_TITLES = {
    "tracking": "Reference and angle θ(t) of every controller",
    "error": "Tracking error e(t)",
    "control": "Control voltage u(t) with the actuator limit",
    "hybrid-split": "The hybrid's two parts: u_MPC and u_SMC",
    "gain": "Adaptive gain k(t)",
    "sliding": "Sliding variable s(t) and the boundary layer",
    "lyapunov": "Lyapunov function V(t) and its derivative dV/dt",
    "spectrum": "Spectrum of the control voltage u",
    "sensitivity": "Sensitivity S and complementary sensitivity T of every loop",
    "phase": "Phase portrait θ–ω with the reference orbit",
    "metric-bars": "Metrics with 95 % confidence intervals",
    "bode": "Bode plots with the PID loop's margins",
    "poles": "Pole and eigenvalue map",
    "feasibility": "Voltage the reference needs against the limit",
    "step": "Step response",
}

MISSING_REASON = {
    "hybrid-split": "no hybrid run in the data",
    "gain": "no sliding-mode controller (hybrid, smc) in the data",
    "sliding": "no sliding-mode controller (hybrid, smc) in the data",
    "lyapunov": "no sliding-mode controller (hybrid, smc) in the data",
    "bode": "the analysis (frequency response) was not saved with these results; `mpcsmc report SCENARIO` saves it",
    "spectrum": "no powered controller in the data",
    "sensitivity": "the analysis (loops) was not saved with these results; `mpcsmc report SCENARIO` or `compare --out` saves it",
    "poles": "the analysis (poles and eigenvalues) was not saved with these results; `mpcsmc report SCENARIO` saves it",
    "feasibility": "the analysis (required voltage) was not saved with these results; `mpcsmc report SCENARIO` saves it",
}
