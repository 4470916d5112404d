"""The one closed-loop function: it alone advances time.

:func:`simulate` samples the reference (with Np samples of preview past the
end) and the seeded disturbance, then for k = 0..N−1: measures x_k, asks the
controller for u_k (``step(k, t_k, x_k)``), records both, and advances the
plant over [t_k, t_k + Ts) with u_k and d_k held:

``euler``  x_{k+1} = x_k + Ts f(x_k, u_k, d_k)   (the paper)
``rk4``    ``substeps`` classical Runge-Kutta steps of Ts/substeps; the
           sinusoidal part of d is evaluated continuously, its noise held.

If the state becomes NaN/inf or leaves ``simulation.divergence_bound``, or a
controller returns a non-finite u, the run stops there: what was computed is
kept (the samples whose u was applied) and the result is flagged
``status = "diverged"`` with a diagnostic. A run whose samples are finite but
whose metric sums overflow is flagged ``status = "overflow"``. Either way its
metrics are NaN (null in JSON; the fallback count stays).

e = r − θ, or r − ω when ``reference.quantity = "speed"``. A step
experiment (:func:`step_instant`) adds a ``step`` block to the metrics
(:func:`mpcsmc_cli.metrics.step_metrics`; all NaN for a diverged run).
"""

from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np

from mpcsmc_cli.controllers import Controller, make_controller
from mpcsmc_cli.disturbance import deterministic_part, noise_samples
from mpcsmc_cli.metrics import (STEP_METRIC_NAMES, solve_time_summary, step_metrics, tracking_metrics,
                               unfinished_metrics)
from mpcsmc_cli.plant import motor_rates
from mpcsmc_cli.reference import first_sample_at, sample_reference
from mpcsmc_cli.results import SimResult
from mpcsmc_cli.scenario import Scenario, dump_scenario, readings
from mpcsmc_cli.tracking import TRAJECTORY_COLUMN


def simulate(
    scenario: Scenario,
    controller: str | Controller = "hybrid",
    seed: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    overrides: list[str] | None = None,
) -> SimResult:
    """Run one closed loop and return its :class:`SimResult`.

    Parameters
    ----------
    scenario : Scenario
    controller : str or Controller
        ``hybrid``, ``mpc``, ``smc``, ``pid``, ``open-loop``, ``nmpc`` or
        ``dsmc``, or a controller object (:mod:`mpcsmc_cli.controllers.base`:
        ``name``, ``reset``, ``step`` and the optional ``preview_samples`` and
        ``diagnostics``, which give its post-processing: Lyapunov traces,
        solver statistics, design figures). The result records its ``name``.
    seed : int, optional
        Seed of the disturbance noise; default ``scenario.disturbance.seed``.
    progress : callable, optional
        Called as ``progress(k, N)`` about a hundred times during the run.
    overrides : list of str, optional
        The ``--set`` strings that made the scenario (recorded only).
    """
    if isinstance(controller, str):
        ctrl = make_controller(controller)
    else:
        ctrl, controller = controller, controller.name
    sim = scenario.simulation
    Ts, N = sim.Ts, scenario.n_steps
    seed = scenario.disturbance.seed if seed is None else int(seed)
    p = scenario.plant  # the truth the loop integrates; the controllers read scenario.model_plant
    u_max = scenario.actuator.u_max

    reference = sample_reference(scenario.reference, Ts, N + _preview(ctrl, scenario) + 1,
                                 base_dir=scenario.base_dir, source=scenario.source)
    t = reference.t[:N]
    noise = noise_samples(scenario.disturbance, N, seed)
    d = deterministic_part(scenario.disturbance, t) + noise

    X = np.empty((N, 3))
    # the recorded columns as lists (cheaper per sample than numpy item stores), arrays after the loop
    cols = {name: [math.nan] * N for name in ("u", "u_mpc", "u_smc", "s", "k", "solve_s", "d_hat")}
    fallback = [False] * N
    ctrl.reset(scenario, reference)

    theta, omega, current = (float(v) for v in sim.x0)
    bound = sim.divergence_bound
    tanh = math.tanh  # the plant's friction on floats (:func:`mpcsmc_cli.plant.motor_rates`)
    use_rk4 = sim.integrator == "rk4"
    dist = scenario.disturbance
    every = max(1, N // 100)
    status, message, n = "ok", "", N
    u_col, um_col, us_col, s_col, k_col, st_col, dh_col = (
        cols[c] for c in ("u", "u_mpc", "u_smc", "s", "k", "solve_s", "d_hat"))

    t_list, d_list = t.tolist(), d.tolist()  # floats, cheaper than numpy scalars per sample
    # the measured states, as floats in lists (cheaper per sample than stores into X)
    thetas, omegas, currents = [math.nan] * N, [math.nan] * N, [math.nan] * N
    t_start = time.perf_counter()
    for k in range(N):
        thetas[k] = theta
        omegas[k] = omega
        currents[k] = current
        out = ctrl.step(k, t_list[k], (theta, omega, current))
        u = out.u
        if not math.isfinite(u):
            # a state within the bound can still overflow a controller's arithmetic (NaN u);
            # applying it would poison the plant and the metrics: stop, keep samples 0..k-1
            status = "diverged"
            message = (
                f"the {controller} controller returned u = {float(u)!r} at t = {t[k]:.4g} s "
                f"(theta={theta:.4g}, omega={omega:.4g}, i={current:.4g}); the run stops, "
                f"{k} of {N} samples kept"
            )
            n = k
            break
        u_col[k] = u
        um_col[k] = out.u_mpc
        us_col[k] = out.u_smc
        s_col[k] = out.s
        k_col[k] = out.k
        st_col[k] = out.solve_s
        dh_col[k] = out.d_hat
        fallback[k] = out.fallback
        dk = d_list[k]
        if use_rk4:
            theta, omega, current = _rk4(theta, omega, current, u, t[k], noise[k], dist, p, Ts, sim.substeps)
        else:
            domega, dcurrent = motor_rates(omega, current, u, dk, p, tanh)
            theta, omega, current = theta + Ts * omega, omega + Ts * domega, current + Ts * dcurrent
        if not (abs(theta) <= bound and abs(omega) <= bound and abs(current) <= bound):
            # not (… <= bound) is also true for NaN
            status = "diverged"
            message = (
                f"state left the bound {bound:g} (or became NaN/inf) after t = {t[k]:.4g} s: "
                f"theta={theta:.4g}, omega={omega:.4g}, i={current:.4g}; the run stops, "
                f"{k + 1} of {N} samples kept"
            )
            n = k + 1
            break
        if progress is not None and k % every == 0:
            progress(k, N)
    loop_s = time.perf_counter() - t_start
    if progress is not None:
        progress(N if status == "ok" else n, N)

    sl = slice(0, n)
    cols = {name: np.array(values, dtype=float) for name, values in cols.items()}
    fallback = np.array(fallback, dtype=bool)
    X[:, 0], X[:, 1], X[:, 2] = thetas, omegas, currents
    X = X[sl]
    traj = {
        "t": t[sl].copy(),
        "r": reference.r[sl].copy(),
        "theta": X[:, 0].copy(),
        "omega": X[:, 1].copy(),
        "current": X[:, 2].copy(),
    }
    quantity = scenario.reference.quantity
    traj["e"] = traj["r"] - traj[TRAJECTORY_COLUMN[quantity]]  # e = r − θ, or r − ω in speed mode
    for c in ("u", "u_mpc", "u_smc", "s", "k"):
        traj[c] = cols[c][sl]
    traj["d"] = d[sl].copy()
    traj["V"] = np.full(n, np.nan)
    traj["V_dot"] = np.full(n, np.nan)
    traj["fallback"] = fallback[sl]
    traj["solve_s"] = cols["solve_s"][sl]
    traj["d_hat"] = cols["d_hat"][sl]
    # the controller's own post-processing (the SMC's Lyapunov traces, the MPC's solver statistics, ...)
    diagnostics = getattr(ctrl, "diagnostics", None)
    diag = diagnostics(traj, p) if diagnostics is not None else {}
    for c in ("V", "V_dot"):
        if c in diag:
            traj[c] = np.asarray(diag[c], dtype=float)

    with np.errstate(all="ignore"):
        metrics = tracking_metrics(traj["t"], traj["e"], traj["u"], Ts, u_max,
                                   k=traj["k"], fallback=traj["fallback"])
    if status == "ok":
        bad = [name for name in ("ISE", "IAE", "ITAE", "ITSE", "int_u2", "TV_u") if not math.isfinite(metrics[name])]
        if bad:  # every sample finite, but a sum of them overflows (say r = 1e200 rad)
            status = "overflow"
            message = (f"the metrics {', '.join(bad)} overflow a float (the error or the voltage is too large "
                       f"to square and sum); the run is not meaningful")
    if status != "ok":
        metrics = unfinished_metrics(metrics)
    t_step = step_instant(scenario, controller)
    if t_step is not None:
        t_step = first_sample_at(t_step, Ts) * Ts  # the sample the step acts at (the reference's and open-loop's rule)
        metrics["step"] = (step_metrics(traj["t"], traj[TRAJECTORY_COLUMN[quantity]], t_step, float(traj["r"][-1]))
                           if status == "ok" and n else {name: math.nan for name in STEP_METRIC_NAMES})
    stats = diag.get("solver_statistics")
    timing = {"loop_s": loop_s, "mpc_solve_us": solve_time_summary(traj["solve_s"]) if stats is not None else None}
    if stats is not None:
        timing["active_set_fallbacks"] = stats.get("active_set_fallbacks", 0)
    if "controller_info" in diag:  # a controller's design figures (the dsmc's quasi-sliding band)
        timing["controller_info"] = diag["controller_info"]
    return SimResult(
        scenario_name=scenario.name,
        controller=controller,
        seed=seed,
        readings=readings(scenario),
        trajectory=traj,
        metrics=metrics,
        timing=timing,
        status=status,
        message=message,
        # the seed actually used, so that the saved scenario.toml reruns this very run
        scenario_toml=dump_scenario(scenario.with_updates(disturbance={"seed": seed})),
        overrides=list(overrides or []),
        solver_failures=dict(sorted(stats.get("failures", {}).items())) if stats is not None else {},
    )


def preview_samples(scenario: Scenario, controller: str | Controller) -> int:
    """Reference samples past the end the controller reads: mpc.Np, or what it asks (the nmpc's horizon)."""
    return _preview(make_controller(controller) if isinstance(controller, str) else controller, scenario)


def _preview(ctrl: Controller, scenario: Scenario) -> int:
    ask = getattr(ctrl, "preview_samples", None)
    return scenario.mpc.Np if ask is None else int(ask(scenario))


def step_instant(scenario: Scenario, controller: str) -> float | None:
    """The step time of a step experiment, or None when the run is not one.

    A run is a step experiment when the ``open-loop`` controller applies a
    voltage step (``open_loop.u`` ≠ 0: the instant is ``open_loop.step_time``)
    or, for any other controller, when the reference is a ``step`` (the
    instant is ``reference.step_time``). Its metrics then carry a ``step`` block.
    """
    if controller == "open-loop":
        return scenario.open_loop.step_time if scenario.open_loop.u != 0 else None
    if scenario.reference.kind == "step":
        return scenario.reference.step_time
    return None


def _rk4(theta, omega, current, u, t0, noise_k, dist, p, Ts, substeps):
    """Advance the plant over one sample with ``substeps`` RK4 steps (u and noise held)."""
    h = Ts / substeps
    amp, freq = dist.amplitude, dist.frequency
    tanh, sin = math.tanh, math.sin

    def f(t, w, i):
        d = amp * sin(freq * t) + noise_k
        return (w, *motor_rates(w, i, u, d, p, tanh))

    x1, x2, x3 = theta, omega, current
    tt = t0
    for _ in range(substeps):
        a1, a2, a3 = f(tt, x2, x3)
        b1, b2, b3 = f(tt + h / 2, x2 + h / 2 * a2, x3 + h / 2 * a3)
        c1, c2, c3 = f(tt + h / 2, x2 + h / 2 * b2, x3 + h / 2 * b3)
        d1, d2, d3 = f(tt + h, x2 + h * c2, x3 + h * c3)
        x1 += h / 6 * (a1 + 2 * b1 + 2 * c1 + d1)
        x2 += h / 6 * (a2 + 2 * b2 + 2 * c2 + d2)
        x3 += h / 6 * (a3 + 2 * b3 + 2 * c3 + d3)
        tt += h
    return x1, x2, x3
