"""The closed loop: the only code that advances time, for a batch of runs (one run is a batch of one).

:func:`simulate_batch` samples the reference (with Np samples of preview past
the end) and each run's seeded disturbance, then for k = 0..N−1: measures x_k,
asks the controller for u_k (``step(k, t_k, x_k, active)``), records both,
and advances the plant over [t_k, t_k + Ts) with u_k and d_k held:

``euler``  x_{k+1} = x_k + Ts f(x_k, u_k, d_k)   (the paper)
``rk4``    ``substeps`` classical Runge-Kutta steps of Ts/substeps; the
           sinusoidal part of d is evaluated continuously, its noise held.

The B runs (many seeds of a ``compare``, many plants of a ``robust`` study)
advance together along a batch axis, each with its own controller state,
stopping at its own sample, and every result equal to the bit to the one
the same run gives alone (the MPC's too: a batch's cores solve in one C call
a sample or one by one with numpy, the single run's arithmetic either way,
:mod:`mpcsmc_cli.controllers.mpc`). :func:`simulate` is the batch of one. A
batch's values (the states, the controller's outputs) are floats when B = 1
and arrays of shape (B,) otherwise, through the same code
(:func:`mpcsmc_cli.controllers.base.batch_ops` gives the few operations that
are not arithmetic): one run through arrays of one element would cost over
ten times more per sample (numpy's per-call overhead), and a single run is
the common case of ``simulate`` and of the MPC benchmarks.

If a run's state becomes NaN/inf or leaves ``simulation.divergence_bound``,
or its controller returns a non-finite u, that run stops there (the others
go on): what was computed is kept (the samples whose u was applied) and the
result is flagged ``status = "diverged"`` with a diagnostic. A run whose
samples are finite but whose metric sums overflow is flagged ``status =
"overflow"``. Either way its metrics are NaN (null in JSON; the fallback
count stays).

With ``[implementation]`` effects (:mod:`mpcsmc_cli.implementation`) the
controller is given the measured state (encoder, speed by difference, current
sensor) instead of x_k, and the plant the voltage D(Q(c_{k−d})) of the delay
line instead of u_k; the recorded state and the metrics stay the true ones.
With every key at its default none of that code runs.

e = r − θ, or r − ω when ``reference.quantity = "speed"``. A step
experiment (:func:`step_instant`) adds a ``step`` block to the metrics
(:func:`mpcsmc_cli.metrics.step_metrics`; all NaN for a diverged run).
Every run is finished by the same code (:func:`_finish_run`: trajectory,
diagnostics, metrics, status).
"""

from __future__ import annotations

import copy
import math
import time
from typing import Callable, Sequence

import numpy as np

from mpcsmc_cli.controllers import Controller, make_controller
from mpcsmc_cli.controllers.base import StepOutput, batch_column, batch_ops
from mpcsmc_cli.disturbance import deterministic_part, has_load, load_part, noise_samples
from mpcsmc_cli.implementation import MEASURED_COLUMNS, loop_effects
from mpcsmc_cli.metrics import (STEP_METRIC_NAMES, current_limit_metrics, solve_time_summary, step_metrics,
                               tracking_metrics, unfinished_metrics)
from mpcsmc_cli.numerics import expected_overflow
from mpcsmc_cli.plant import motor_rates
from mpcsmc_cli.reference import first_sample_at, sample_reference
from mpcsmc_cli.results import SimResult
from mpcsmc_cli.scenario import PlantParams, Scenario, dump_scenario, readings
from mpcsmc_cli.tracking import TRAJECTORY_COLUMN


def simulate(
    scenario: Scenario,
    controller: str | Controller = "hybrid",
    seed: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    overrides: list[str] | None = None,
) -> SimResult:
    """Run one closed loop (a batch of one, :func:`simulate_batch`) and return its :class:`SimResult`.

    Parameters
    ----------
    scenario : Scenario
    controller : str or Controller
        ``hybrid``, ``mpc``, ``smc``, ``pid``, ``open-loop``, ``nmpc`` or
        ``dsmc``, or a controller object (:mod:`mpcsmc_cli.controllers.base`:
        ``name``, ``reset``, ``step`` and the optional ``preview_samples`` and
        ``diagnostics``, which give its post-processing: Lyapunov traces,
        solver statistics, design figures), used itself (not a copy). The result records its ``name``.
    seed : int, optional
        Seed of the disturbance noise; default ``scenario.disturbance.seed``.
    progress : callable, optional
        Called as ``progress(k, N)`` about a hundred times during the run.
    overrides : list of str, optional
        The ``--set`` strings that made the scenario (recorded only).
    """
    seed = scenario.disturbance.seed if seed is None else int(seed)
    return simulate_batch(scenario, controller, [seed], overrides=overrides, progress=progress)[0]


#: Most memory the recorded samples of one batch may take [bytes]; a larger batch is run in parts.
BATCH_BYTES = 256 << 20
#: Bytes recorded per sample and run: 13 float columns (states, controller outputs, d, noise) and a flag.
BATCH_BYTES_PER_SAMPLE = 13 * 8 + 1


@expected_overflow  # a diverging loop overflows; the loop reports it as diverged
def simulate_batch(
    scenario: Scenario,
    controller: str | Controller = "hybrid",
    seeds: Sequence[int] | None = None,
    plants: Sequence[PlantParams] | None = None,
    overrides: list[str] | None = None,
    keep_trajectory: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> list[SimResult]:
    """Run B closed loops together along a batch axis; element b equals the batch of one of run b to the bit
    (the MPC's too, on the C solve or numpy: see the module docstring).

    The runs share the scenario (reference, controller settings, integrator) and
    differ in the disturbance seed and, optionally, in the plant the loop
    integrates (``plants``: the truth of each run; the controllers still read
    ``scenario.model_plant``). The states are three batch values (floats for
    one run, arrays of shape (B,)), advanced by :func:`mpcsmc_cli.plant.motor_rates`
    (Euler or RK4) with the friction's tanh ``math.tanh`` of each element
    (:func:`mpcsmc_cli.controllers.base.libm_tanh`). Seed s draws the
    noise a single run with seed s draws. Each run stops at its own sample
    when its state leaves the divergence bound or its u is not finite; the
    others go on. A controller of this package (``batch_axis``) advances all
    runs at once; any other is run as one copy per element (for one run: itself).

    Parameters
    ----------
    scenario : Scenario
    controller : str or Controller
        As for :func:`simulate`; an object without ``batch_axis`` is deep-copied per run (when B > 1).
    seeds : sequence of int, optional
        One disturbance seed per run; default ``scenario.disturbance.seed`` for every plant.
    plants : sequence of PlantParams, optional
        One plant per run (the same length as ``seeds``); default ``scenario.plant``. Run b is
        the single run of :func:`plant_run_scenario` (``scenario``, ``plants[b]``).
    overrides : list of str, optional
        The ``--set`` strings that made the scenario (recorded only).
    keep_trajectory : bool
        False returns each result with empty trajectory columns (metrics only).
    progress : callable, optional
        Called as ``progress(k, N)`` about a hundred times.

    Returns
    -------
    list of SimResult
        In the order of ``seeds`` (and ``plants``). ``timing.loop_s`` is the
        loop's wall time divided by B.
    """
    if seeds is None:
        seeds = [scenario.disturbance.seed] * (1 if plants is None else len(plants))
    seeds = [int(s) for s in seeds]
    B = len(seeds)
    if plants is not None and len(plants) != B:
        raise ValueError(f"simulate_batch: {len(plants)} plants for {B} seeds")
    if B == 0:
        return []
    sim = scenario.simulation
    Ts, N = sim.Ts, scenario.n_steps
    most = max(1, BATCH_BYTES // (BATCH_BYTES_PER_SAMPLE * max(1, N)))
    if B > most:  # the recorded columns of B runs would exceed BATCH_BYTES: batches of `most` runs
        return [res for i in range(0, B, most)
                for res in simulate_batch(scenario, controller, seeds[i:i + most],
                                          None if plants is None else plants[i:i + most], overrides,
                                          keep_trajectory, progress)]
    if isinstance(controller, str):
        name = controller
        proto = make_controller(controller)
    else:
        name, proto = controller.name, controller
    if getattr(proto, "batch_axis", False):
        ctrl = proto
    elif B == 1:
        ctrl = _PerRun([proto])
    else:
        ctrl = _PerRun([make_controller(name) if isinstance(controller, str) else copy.deepcopy(proto)
                        for _ in range(B)])
    ops = batch_ops(B)
    dist = scenario.disturbance
    truth = [scenario.plant] * B if plants is None else list(plants)
    p = _plant_batch(truth)

    reference = sample_reference(scenario.reference, Ts, N + _preview(proto, scenario) + 1,
                                 base_dir=scenario.base_dir, source=scenario.source)
    t = reference.t[:N]
    noise = np.empty((N, B))
    for b, seed in enumerate(seeds):
        noise[:, b] = noise_samples(dist, N, seed)
    D = deterministic_part(dist, t)[:, None] + noise
    # the disturbance at each sample as a batch value: floats for one run (cheaper than numpy scalars)
    d_at, noise_at = (D[:, 0].tolist(), noise[:, 0]) if B == 1 else (D, noise)
    ctrl.reset(scenario, reference, B)

    # the record, one entry per sample: the state and the controller's StepOutput (columns after the loop)
    # the record, a column per quantity: lists of floats for one run (no object a sample for the garbage
    # collector to traverse), (N, B) arrays for a batch (a sample's row at a time)
    X = [batch_column(N, B) for _ in range(3)]
    cols = [batch_column(N, B, bool if f == "fallback" else float) for f in StepOutput._fields]
    th_col, om_col, cu_col = X
    u_col, um_col, us_col, s_col, k_col, fb_col, st_col, dh_col = cols
    theta, omega, current = (ops.full(B, float(v)) for v in sim.x0)
    bound = sim.divergence_bound
    use_rk4 = sim.integrator == "rk4"
    tanh, peak, finite = ops.tanh, ops.peak, ops.finite
    every = max(1, N // 100)
    active = np.ones(B, dtype=bool)
    n_kept = [N] * B
    status, message = ["ok"] * B, [""] * B
    t_list = t.tolist()
    step = ctrl.step

    def stop_runs(stop, kept: int, why) -> np.ndarray:
        """Mark the runs in ``stop`` diverged (message ``why(b)``, ``kept`` samples kept); the runs still going."""
        for b in np.flatnonzero(stop).tolist():
            status[b] = "diverged"
            message[b] = why(b)
            n_kept[b] = kept
        return active & ~stop

    effects = loop_effects(scenario)  # None: the ideal loop, its former operations alone
    if effects is not None:
        effects.start(N, B)
    t_start = time.perf_counter()
    with np.errstate(all="ignore"):  # a stopped run's row may overflow; it is never read
        for k in range(N):
            th_col[k] = theta
            om_col[k] = omega
            cu_col[k] = current
            if effects is None:
                out = step(k, t_list[k], (theta, omega, current), active)
            else:  # the controllers see the measured states
                out = step(k, t_list[k], effects.measure(k, theta, omega, current), active)
            u = out.u
            if not finite(u):  # (a batch: a sum of finite values can overflow, then look closer)
                uu, th, om, cu = (np.atleast_1d(v) for v in (u, theta, omega, current))
                bad = ~np.isfinite(uu)
                stop = active & bad
                if stop.any():
                    # a state within the bound can still overflow a controller's arithmetic (NaN u);
                    # applying it would poison the plant and the metrics: stop, keep samples 0..k-1
                    active = stop_runs(stop, k, lambda b: (
                        f"the {name} controller returned u = {float(uu[b])!r} at t = {t[k]:.4g} s "
                        f"(theta={th[b]:.4g}, omega={om[b]:.4g}, i={cu[b]:.4g}); the run stops, "
                        f"{k} of {N} samples kept"))
                    if not active.any():
                        break
                u = np.where(bad, 0.0, u)  # a stopped run's u is not applied: its motor rests (never read)
            u_col[k] = u
            um_col[k] = out.u_mpc
            us_col[k] = out.u_smc
            s_col[k] = out.s
            k_col[k] = out.k
            fb_col[k] = out.fallback
            st_col[k] = out.solve_s
            dh_col[k] = out.d_hat
            if effects is not None:  # the voltages the motors get: D(Q(c_{k-d}))
                u = effects.applied(k, u)
            if use_rk4:
                theta, omega, current = _rk4(theta, omega, current, u, t[k], noise_at[k], dist, p, Ts, sim.substeps,
                                             tanh)
            else:
                domega, dcurrent = motor_rates(omega, current, u, d_at[k], p, tanh)
                theta, omega, current = theta + Ts * omega, omega + Ts * domega, current + Ts * dcurrent
            # not (… <= bound) is also true for NaN (a batch's peak propagates it)
            if not (peak(theta) <= bound and peak(omega) <= bound and peak(current) <= bound):
                th, om, cu = (np.atleast_1d(v) for v in (theta, omega, current))
                inside = (np.abs(th) <= bound) & (np.abs(om) <= bound) & (np.abs(cu) <= bound)
                stop = active & ~inside
                if stop.any():
                    active = stop_runs(stop, k + 1, lambda b: (
                        f"state left the bound {bound:g} (or became NaN/inf) after t = {t[k]:.4g} s: "
                        f"theta={th[b]:.4g}, omega={om[b]:.4g}, i={cu[b]:.4g}; the run stops, "
                        f"{k + 1} of {N} samples kept"))
                    if not active.any():
                        break
                theta[~active], omega[~active], current[~active] = 0.0, 0.0, 0.0  # stopped runs rest
            if progress is not None and k % every == 0:
                progress(k, N)
    loop_s = (time.perf_counter() - t_start) / B
    if progress is not None:
        progress(N if all(st == "ok" for st in status) else max(n_kept), N)

    measured = effects.cols if effects is not None else None
    diagnostics = getattr(ctrl, "diagnostics", None)
    tomls = _scenario_tomls(scenario, seeds, plants)
    if B == 1:
        return [_finish_run(
            scenario, name, seeds[0], truth[0], reference, D[:, 0], n_kept[0], status[0], message[0], loop_s,
            states=X, cols=dict(zip(StepOutput._fields, cols)), fallback=cols[StepOutput._fields.index("fallback")],
            diagnostics=(lambda traj, plant: diagnostics(traj, plant, 0)) if diagnostics is not None else None,
            scenario_toml=tomls[0], overrides=overrides, keep_trajectory=keep_trajectory, measured=measured)]
    # the recorded (K, B) arrays transposed a block of runs at a time, so that each run's column is
    # contiguous (a strided column of a large batch touches a cache line per sample, for every copy
    # _finish_run makes); blocks, not whole arrays, so the copies reuse memory instead of faulting in
    # fresh pages
    rows = np.ascontiguousarray
    fields = StepOutput._fields
    results = []
    for b0 in range(0, B, FINISH_BLOCK):
        blk = slice(b0, min(B, b0 + FINISH_BLOCK))
        Db = rows(D[:, blk].T)
        Xb = [rows(a[:, blk].T) for a in X]
        colsb = {c: rows(v[:, blk].T) for c, v in zip(fields, cols)}
        measb = {c: rows(v[:, blk].T) for c, v in measured.items()} if measured is not None else None
        for j, b in enumerate(range(blk.start, blk.stop)):
            results.append(_finish_run(
                scenario, name, seeds[b], truth[b], reference, Db[j], n_kept[b], status[b], message[b], loop_s,
                states=[v[j] for v in Xb], cols={c: v[j] for c, v in colsb.items()}, fallback=colsb["fallback"][j],
                diagnostics=(lambda traj, plant, b=b: diagnostics(traj, plant, b)) if diagnostics is not None else None,
                scenario_toml=tomls[b], overrides=overrides, keep_trajectory=keep_trajectory,
                measured={c: v[j] for c, v in measb.items()} if measb is not None else None))
    return results


#: Runs of a batch whose recorded columns :func:`simulate_batch` transposes together before finishing them.
FINISH_BLOCK = 64


def plant_run_scenario(scenario: Scenario, plant: PlantParams) -> Scenario:
    """The scenario of a run on another plant: ``[plant]`` replaced, ``[model]`` pinned at
    ``scenario.model_plant``, so the controllers keep believing in the scenario's model (as a batch
    over plants runs them, and as ``robust`` samples plants); its TOML reruns that very run."""
    return scenario.with_updates(plant=plant.model_dump(), model=scenario.model_plant.model_dump())


#: Fewest runs :func:`simulate_many` advances as one batch: below it the float loop of :func:`simulate`
#: run after run costs less (the batch's per-sample numpy calls are paid once per sample, whatever B;
#: measured on the paper scenario, the two break even near 16 runs for pid, smc, open-loop and hybrid).
BATCH_MIN_RUNS = 16


def simulate_many(
    scenario: Scenario,
    controller: str | Controller,
    seeds: Sequence[int],
    plants: Sequence[PlantParams] | None = None,
    overrides: list[str] | None = None,
    keep_trajectory: bool = True,
) -> list[SimResult]:
    """Several runs, each equal to its own :func:`simulate` (as :func:`simulate_batch` says): :func:`simulate_batch` from
    :data:`BATCH_MIN_RUNS` runs on, else one :func:`simulate` after the other (the cheaper way there).

    ``plants`` gives each run its plant (:func:`plant_run_scenario`).
    """
    seeds = [int(s) for s in seeds]
    if len(seeds) >= BATCH_MIN_RUNS:
        return simulate_batch(scenario, controller, seeds, plants=plants, overrides=overrides,
                              keep_trajectory=keep_trajectory)
    results = []
    for b, seed in enumerate(seeds):
        sc = scenario if plants is None else plant_run_scenario(scenario, plants[b])
        ctrl = controller if isinstance(controller, str) else copy.deepcopy(controller)
        results += simulate_batch(sc, ctrl, [seed], overrides=overrides, keep_trajectory=keep_trajectory)
    return results


class _PerRun:
    """A controller without ``batch_axis`` run as one copy per element of the batch (for one run: itself)."""

    def __init__(self, controllers: list):
        self.controllers = controllers

    def reset(self, scenario: Scenario, reference, n: int) -> None:
        for c in self.controllers:
            c.reset(scenario, reference)

    def step(self, k: int, t: float, X, active) -> StepOutput:
        if len(self.controllers) == 1:
            return self.controllers[0].step(k, t, X)
        n = len(self.controllers)
        nan = math.nan
        u, u_mpc, u_smc, s, gain, solve_s, d_hat = ([nan] * n for _ in range(7))
        fallback = [False] * n
        th, om, cu = (v.tolist() for v in X)
        for b in np.flatnonzero(active).tolist():
            out = self.controllers[b].step(k, t, (th[b], om[b], cu[b]))
            u[b], u_mpc[b], u_smc[b], s[b], gain[b] = out.u, out.u_mpc, out.u_smc, out.s, out.k
            fallback[b], solve_s[b], d_hat[b] = out.fallback, out.solve_s, out.d_hat
        return StepOutput(u=np.array(u, dtype=float), u_mpc=np.array(u_mpc, dtype=float),
                          u_smc=np.array(u_smc, dtype=float), s=np.array(s, dtype=float),
                          k=np.array(gain, dtype=float), fallback=np.array(fallback, dtype=bool),
                          solve_s=np.array(solve_s, dtype=float), d_hat=np.array(d_hat, dtype=float))

    def diagnostics(self, trajectory: dict, plant, b: int = 0) -> dict:
        diagnostics = getattr(self.controllers[b], "diagnostics", None)
        return diagnostics(trajectory, plant) if diagnostics is not None else {}


class _PlantArrays:
    """The plants of a batch as one object with the attributes of PlantParams: a float where every
    run has the same value, else an array of shape (B,) (:func:`motor_rates` broadcasts either)."""

    def __init__(self, plants: Sequence[PlantParams]):
        for name in PlantParams.model_fields:
            values = [getattr(q, name) for q in plants]
            first = values[0]
            same = all(v == first for v in values)
            setattr(self, name, first if same else np.array(values, dtype=float))


def _plant_batch(plants: Sequence[PlantParams]):
    """The plant argument of the batch kernel: the one PlantParams when all runs share it."""
    first = plants[0]
    if all(q is first or q == first for q in plants):
        return first
    return _PlantArrays(plants)


def _scenario_tomls(scenario: Scenario, seeds: Sequence[int], plants: Sequence[PlantParams] | None) -> list[str]:
    """``dump_scenario`` of every run's scenario (its seed, its plant), dumped once when only the seed varies.

    The runs' TOML then differs only in the ``seed = ...`` line of ``[disturbance]``; that line is
    substituted and the result checked against a full dump for a second seed (any difference, and
    every run is dumped in full).
    """
    if plants is not None:
        return [dump_scenario(plant_run_scenario(scenario, q).with_updates(disturbance={"seed": s}))
                for s, q in zip(seeds, plants)]
    first = dump_scenario(scenario.with_updates(disturbance={"seed": seeds[0]}))
    if len(seeds) == 1:
        return [first]
    lines = first.split("\n")
    try:
        head = lines.index("[disturbance]")
        at = next(i for i in range(head + 1, len(lines))
                  if lines[i] == f"seed = {seeds[0]}" or lines[i].startswith("["))
    except (ValueError, StopIteration):
        at = None
    if at is None or lines[at] != f"seed = {seeds[0]}":
        return [dump_scenario(scenario.with_updates(disturbance={"seed": s})) for s in seeds]

    def fill(seed: int) -> str:
        return "\n".join([*lines[:at], f"seed = {seed}", *lines[at + 1:]])

    probe = seeds[1]
    if fill(probe) != dump_scenario(scenario.with_updates(disturbance={"seed": probe})):
        return [dump_scenario(scenario.with_updates(disturbance={"seed": s})) for s in seeds]
    return [first] + [fill(s) for s in seeds[1:]]


def _finish_run(scenario: Scenario, controller: str, seed: int, plant, reference, d: np.ndarray, n: int,
                status: str, message: str, loop_s: float, states, cols: dict, fallback,
                diagnostics: Callable[[dict, object], dict] | None, scenario_toml: str,
                overrides: list[str] | None, keep_trajectory: bool = True,
                measured: dict | None = None) -> SimResult:
    """The :class:`SimResult` of one run from its recorded samples (shared by :func:`simulate` and
    :func:`simulate_batch`, so both finish a run by the same code).

    ``states`` are the θ, ω, i samples and ``cols`` the controller's columns (sequences of at least
    ``n`` values; the first ``n`` are kept), ``d`` the disturbance samples, ``diagnostics`` the
    controller's post-processing of this run (or None), ``measured`` the columns of
    :data:`~mpcsmc_cli.implementation.MEASURED_COLUMNS` when the loop is not ideal (else None): added
    as the trajectory's last columns, and the effort metrics read the applied voltage.
    """
    Ts = scenario.simulation.Ts
    sl = slice(0, n)
    X = np.empty((n, 3))
    X[:, 0], X[:, 1], X[:, 2] = (v[:n] for v in states)
    traj = {
        "t": reference.t[sl].copy(),
        "r": reference.r[sl].copy(),
        "theta": X[:, 0].copy(),
        "omega": X[:, 1].copy(),
        "current": X[:, 2].copy(),
    }
    quantity = scenario.reference.quantity
    traj["e"] = traj["r"] - traj[TRAJECTORY_COLUMN[quantity]]  # e = r − θ, or r − ω in speed mode
    for c in ("u", "u_mpc", "u_smc", "s", "k"):
        traj[c] = np.array(cols[c][:n], dtype=float)
    traj["d"] = d[sl].copy()
    traj["V"] = np.full(n, np.nan)
    traj["V_dot"] = np.full(n, np.nan)
    traj["fallback"] = np.array(fallback[:n], dtype=bool)
    traj["solve_s"] = np.array(cols["solve_s"][:n], dtype=float)
    traj["d_hat"] = np.array(cols["d_hat"][:n], dtype=float)
    if measured is not None:
        for c in MEASURED_COLUMNS:
            traj[c] = np.array(measured[c][:n], dtype=float)
    # the controller's own post-processing (the SMC's Lyapunov traces, the MPC's solver statistics, ...)
    diag = diagnostics(traj, plant) if diagnostics is not None else {}
    for c in ("V", "V_dot"):
        if c in diag:
            traj[c] = np.asarray(diag[c], dtype=float)

    with np.errstate(all="ignore"):
        # the effort is the voltage the motor got: c_k itself in the ideal loop, D(Q(c_{k-d})) otherwise
        metrics = tracking_metrics(traj["t"], traj["e"], traj["u"] if measured is None else traj["u_applied"], Ts,
                                   scenario.actuator.u_max, k=traj["k"], fallback=traj["fallback"])
        metrics.update(current_limit_metrics(traj["current"], Ts, scenario.implementation.current_limit))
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
                           if status == "ok" and n else
                           {**{name: math.nan for name in STEP_METRIC_NAMES}, "final_window_settled": math.nan})
    stats = diag.get("solver_statistics")
    step_us = solve_time_summary(traj["solve_s"])
    timing = {"loop_s": loop_s, "mpc_solve_us": step_us if stats is not None else None}
    if stats is None and step_us is not None:  # a controller that times its step but solves no MPC (dsmc)
        timing["controller_step_us"] = step_us
    if stats is not None:
        timing["active_set_fallbacks"] = stats.get("active_set_fallbacks", 0)
        if "backend" in stats:  # which solve ran (the MPC's: c, numpy or cvxpy)
            timing["mpc_backend"] = stats["backend"]
    if "controller_info" in diag:  # a controller's design figures (the dsmc's quasi-sliding band)
        timing["controller_info"] = diag["controller_info"]
    if not keep_trajectory:
        # metrics only: a comparison of many long runs must not hold (or pickle) every trajectory
        traj = {name: np.zeros(0) for name in traj}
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
        scenario_toml=scenario_toml,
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
    voltage step (``open_loop.kind = "step"`` with ``open_loop.u`` ≠ 0: the instant is ``open_loop.step_time``;
    a chirp, PRBS or csv excitation is not a step experiment)
    or, for any other controller, when the reference is a ``step`` (the
    instant is ``reference.step_time``). Its metrics then carry a ``step`` block.
    """
    if controller == "open-loop":
        ol = scenario.open_loop
        return ol.step_time if ol.u != 0 and ol.kind == "step" else None
    if scenario.reference.kind == "step":
        return scenario.reference.step_time
    return None


def _rk4(theta, omega, current, u, t0, noise_k, dist, p, Ts, substeps, tanh=math.tanh):
    """Advance the plant over one sample with ``substeps`` RK4 steps (u and noise held).

    Floats (``tanh = math.tanh``) or arrays of a batch (``tanh = libm_tanh``): the same operations.
    """
    h = Ts / substeps
    amp, freq = dist.amplitude, dist.frequency
    sin = math.sin

    if has_load(dist):  # the load (offset, step) evaluated continuously, as the sinusoid
        def f(t, w, i):
            d = amp * sin(freq * t) + noise_k + load_part(dist, float(t))
            return (w, *motor_rates(w, i, u, d, p, tanh))
    else:  # no load terms: the arithmetic of before they existed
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
        # x = x + ..., not x += ...: the arrays of a batch are the caller's (recorded, seen by the controller)
        x1 = x1 + h / 6 * (a1 + 2 * b1 + 2 * c1 + d1)
        x2 = x2 + h / 6 * (a2 + 2 * b2 + 2 * c2 + d2)
        x3 = x3 + h / 6 * (a3 + 2 * b3 + 2 * c3 + d3)
        tt += h
    return x1, x2, x3
