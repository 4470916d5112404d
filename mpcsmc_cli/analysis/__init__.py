"""``mpcsmc analyze``: linear analysis, actuator authority, the best achievable tracking, review checks.

:func:`analyze` answers, before any long simulation, the questions of a design
review: is the design stable, can the actuator do what the reference asks, and
how good could any controller possibly be? It returns one
:class:`~mpcsmc_cli.analysis.records.Analysis` whose sections are typed records
built here (:mod:`.records`; non-finite numbers are ``None``, as the JSON writes
them; complex numbers ``(re, im)`` pairs); ``bound`` stays the JSON object the
comparison shares:

Linear parts (``model``, ``sliding_surface``, ``mpc``, ``margins``, ``bode``) analyse
the designed loop, on ``scenario.model_plant`` (the ``[model]``, equal to the plant
unless set); ``feasibility`` and ``bound`` are about the true ``[plant]``.

``model``            the plant linearised at rest and at the reference's peak speed:
                     A, B, C, poles of the continuous model and of its forward-Euler
                     (the paper) and ZOH (``control.c2d``) discretisations, DC gains.
``sliding_surface``  the dynamics s = 0 imposes, eigenvalues, verdict (:mod:`.linear`).
``feasibility``      voltage and current the reference needs by flatness (:mod:`.feasibility`).
``bound``            the preview-optimal bound (:mod:`.bound`), or None.
``margins``          PID loop gain/phase margins: ``pid`` is the discrete loop
                     C(z)·P(z) exactly as simulated (forward-Euler plant at rest),
                     ``pid_continuous`` its continuous equivalent C(s)·P(s).
``mpc``              the unconstrained MPC as u = −K x + feedforward, closed-loop
                     eigenvalues at rest and at peak speed, Hessian health, and the
                     linear part of the hybrid and of the SMC (inside the boundary layer).
``bode``             frequency responses of the plant θ/u and of the PID loop.
``loops``            every linear law (PID, MPC, hybrid and SMC linear parts at k0, k_max)
                     as a loop at the plant input: S, T, gain/phase and disk margins, peak |S|.
``poles``            the poles above, in one place.
``checks``           the review checklist (:mod:`.checks`); with a ``[specs]`` section
                     one pass/fail row per closed-loop controller, from its nominal run
                     (:func:`spec_runs`; key ``specs``). Absent without specs.
``quantity``         ``"speed"`` in speed mode (absent for position): every loop above is
                     then closed on ω.
``short_sim``        summary of the short hybrid simulation the last checks use, or None.
``load_step``        with a ``[disturbance]`` load step: the error each controller is left with after it
                     (:func:`load_step_errors`). Absent without a step.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from mpcsmc_cli.analysis.bound import (euler_rollout, import_solver_modules, not_lower_bound_reason,
                                      preview_optimal_bound)
from mpcsmc_cli.analysis.feasibility import feasibility, flatness_inputs
from mpcsmc_cli.exec.background import BackgroundJob
from mpcsmc_cli.analysis.records import Analysis, LoadStep, pairs
from mpcsmc_cli.results import json_safe
from mpcsmc_cli.scenario import Scenario

SHORT_SIM_T = 2.0
"""Duration [s] of the short hybrid simulation behind the simulation checks."""


def _model_point(m: dict, omega: float):
    from mpcsmc_cli.analysis.records import ModelPoint

    return ModelPoint(operating_point=(0.0, omega, 0.0), A=m["A"], B=m["B"], C=m["C"], Ad_euler=m["Ad_euler"],
                      Ad_zoh=m["Ad_zoh"], Bd_zoh=m["Bd_zoh"], poles=pairs(m["poles"]),
                      poles_euler=pairs(m["poles_euler"]), poles_zoh=pairs(m["poles_zoh"]),
                      dc_gain_theta=m["dc_gain_theta"], dc_gain_speed=m["dc_gain_speed"],
                      dc_gain_speed_analytic=m["dc_gain_speed_analytic"])


def _feedback_summary(Ad, Bd, K, speed: bool = False) -> dict:
    """u = −K x on (A_d, B_d); in speed mode on the (ω, i) subsystem (θ is not regulated:
    its integrator would add the eigenvalue 1 whatever the controller does). The fields
    ``K``, ``closed_loop_eigenvalues``, ``spectral_radius``, ``stable`` of a law's record."""
    from mpcsmc_cli.analysis.linear import closed_loop_eigenvalues

    if speed:
        K = np.asarray(K, dtype=float).ravel()
        ev = closed_loop_eigenvalues(Ad[1:, 1:], Bd[1:], K[1:])
    else:
        ev = closed_loop_eigenvalues(Ad, Bd, K)
    rho = float(np.max(np.abs(ev)))
    return dict(K=np.asarray(K, dtype=float).ravel(), closed_loop_eigenvalues=pairs(ev), spectral_radius=rho,
                stable=bool(rho < 1))


def compute_bound(scenario: Scenario, progress=None) -> tuple[dict | None, str]:
    """The preview-optimal bound, or ``(None, why)`` when its problem cannot be posed or solved.

    The one entry point for every command that needs the bound (``analyze``, and
    ``compare`` as a task of its runs, :func:`mpcsmc_cli.runner.run_all`). An
    unstable forward-Euler model (Ts beyond 2 L/R or 2 J/b') makes the rollout
    overflow; the rest of the analysis, or the comparison, stands without the bound.

    Parameters
    ----------
    scenario : Scenario
    progress : callable, optional
        As :func:`analyze`'s (stage ``"bound"``).
    """
    why = not_lower_bound_reason(scenario.simulation)
    if why:
        return None, "preview-optimal bound " + why
    try:
        with np.errstate(all="ignore"):
            return _bound(scenario, progress), ""
    except ImportError:
        raise
    except Exception as exc:  # noqa: BLE001 - said in the result, not hidden
        return None, f"preview-optimal bound failed: {exc.__class__.__name__}: {' '.join(str(exc).split())[:200]}"


BOUND_SECONDS_PER_SAMPLE = 3e-5
"""Wall time of one bound iteration per sample N [s], measured for the sparse-QP bound handed to
Clarabel on the paper scenario (T = 10 s: 20 µs, T = 40 s: 27 µs per sample and iteration, 2 shared
cores, under load): a rough guide, not a promise."""
BOUND_MAX_ITER = 50
"""Most QP solves of the bound (:func:`~mpcsmc_cli.analysis.bound.preview_optimal_bound`'s ``max_iter``)."""


class BoundJob(BackgroundJob):
    """:func:`compute_bound` beside the caller, started now, its result (``(bound, note)``) asked for
    later: a :class:`~mpcsmc_cli.exec.background.BackgroundJob` (a forked process on Linux, heard by
    a thread named ``mpcsmc-bound``, else that thread; the same numbers either way). The modules the
    bound needs are imported here, in the caller's thread, before the job starts: the job imports nothing."""

    def __init__(self, scenario: Scenario, progress: Callable[[str, int, int], None] | None = None):
        import_solver_modules()
        super().__init__(compute_bound, (scenario,), progress, name="mpcsmc-bound")


def bound_time_estimate(scenario: Scenario) -> dict:
    """A rough duration of the preview-optimal bound before it starts: per iteration and at most.

    Returns ``{"N", "per_iteration_s", "max_iterations", "worst_s"}`` from
    :data:`BOUND_SECONDS_PER_SAMPLE` (one QP of about 4N variables per iteration).
    """
    per = BOUND_SECONDS_PER_SAMPLE * scenario.n_steps
    return {"N": scenario.n_steps, "per_iteration_s": per, "max_iterations": BOUND_MAX_ITER,
            "worst_s": per * BOUND_MAX_ITER}


def analyze(scenario: Scenario, bound: bool = True, short_sim: bool = True,
            progress: Callable[[str, int, int], None] | None = None) -> Analysis:
    """Linear analysis, actuator authority, preview-optimal bound and review checks of a scenario.

    Parameters
    ----------
    scenario : Scenario
    bound : bool
        Compute the preview-optimal bound (a few sparse QPs handed to Clarabel of
        ≈ 4N variables); ``False`` gives ``"bound": None``.
    short_sim : bool
        Run a short hybrid simulation (``SHORT_SIM_T`` s) for the checks on the
        adaptive gain, the MPC solve time and fallbacks.
    progress : callable, optional
        ``progress(stage, done, total)``: stage ``"bound"`` after each of its
        QP solves (done = iteration, total = the most iterations; a last call
        with done = total when it ends), ``"short simulation"`` before and after it.

    Returns
    -------
    Analysis
        The sections of the module docstring (:class:`mpcsmc_cli.analysis.records.Analysis`;
        ``to_json()`` is the ``analyze --json`` object).

    Notes
    -----
    The bound is solved beside the rest from the start (:class:`BoundJob`: a
    forked process on Linux, else a thread), while the linear analysis, the
    short simulation and the spec runs are computed; its ``progress`` calls
    then come from the job's thread.
    """
    # the bound beside the rest, from the start: everything else below is computed while it solves
    job = BoundJob(scenario, progress) if bound else None
    try:
        return _analyze(scenario, job, short_sim, progress)
    finally:
        if job is not None:
            job.cancel()  # a no-op once its result was taken; otherwise the rest failed or was interrupted


def _analyze(scenario: Scenario, job: BoundJob | None, short_sim: bool,
             progress: Callable[[str, int, int], None] | None) -> Analysis:
    """:func:`analyze`'s sections around the bound ``job`` (None: no bound)."""
    from mpcsmc_cli.analysis import checks as chk
    from mpcsmc_cli.analysis import linear as lin

    from mpcsmc_cli.analysis import records as rec

    bound = job is not None
    # the designed loop: the motor the controllers believe in ([model]); feasibility and the
    # bound are about the motor itself ([plant], the truth the simulation integrates)
    p = scenario.model_plant
    Ts = scenario.simulation.Ts
    feas = feasibility(scenario)
    omega_peak = feas.peak_speed
    x_rest = lin.operating_point(0.0)
    x_peak = lin.operating_point(omega_peak)
    m_rest = lin.model_at(x_rest, p, Ts, scenario.simulation)
    m_peak = lin.model_at(x_peak, p, Ts, scenario.simulation)
    plant_name = m_rest["run_discretization"]  # the discretisation the run integrates (the loops' plant)

    quantity = scenario.reference.quantity
    speed = quantity == "speed"
    smc = scenario.smc
    ss = lin.sliding_dynamics(smc, p, x_rest, quantity)
    ds_du = ss["ds_du"]

    # --- the discrete quasi-sliding band: how far one sample of the switching term moves s
    eta = smc.eta

    def band(k):
        b = k * abs(ds_du) * Ts
        return rec.QuasiBand(k=k, band=b, band_over_eta=b / eta)

    quasi = rec.QuasiSliding(
        note=("one sample of u_SMC = k sat(s/η) moves s by up to k |∂ṡ/∂u| Ts (the band the discrete "
              "loop keeps s in once it switches); inside the boundary layer the loop gain per sample is "
              "k |∂ṡ/∂u| Ts / η, and s = 0 is reached without chattering only when it is below 2 (below 1: "
              "without overshoot)"),
        eta=eta, Ts=Ts, ds_du=ds_du, k0=band(smc.k0), k_max=band(smc.k_max))
    sliding = rec.SlidingSurface(
        surface=ss["surface"], eigenvalues=pairs(ss["eigenvalues"]), stable=ss["stable"], dynamics=ss["dynamics"],
        polynomial=ss["polynomial"], eigenvalues_equivalent_control=pairs(ss["eigenvalues_equivalent_control"]),
        ds_du=ds_du, surface_row_rest=ss["surface_row"], quasi_sliding=quasi)

    # --- MPC as a linear state feedback (its gain from its own Euler prediction model), closed on the
    # model's linearisation in the discretisation the run integrates
    mpc_at = {}
    for where, x_lin, m in (("rest", x_rest, m_rest), ("peak", x_peak, m_peak)):
        g = lin.mpc_gain(scenario, x_lin)
        mpc_at[where] = rec.MpcPoint(
            **_feedback_summary(m["Ad_run"], m["Bd_run"], g["K"], speed),
            operating_point=x_lin,
            feedforward_gain=g["K_ff"],
            hessian_pd=g["hessian_pd"],
            hessian_condition=g["hessian_condition"],
            hessian_eigenvalue_range=(float(g["hessian_eigenvalues"].min()), float(g["hessian_eigenvalues"].max())),
        )
    K_mpc = np.array(mpc_at["rest"].K)
    alpha = scenario.hybrid.alpha
    hybrid, smc_lin = {}, {}
    for label, k in (("k0", smc.k0), ("k_max", smc.k_max)):
        K_smc = lin.smc_linear_gain(scenario, x_rest, k)
        smc_lin[label] = rec.LinearLaw(k=k, **_feedback_summary(m_rest["Ad_run"], m_rest["Bd_run"], K_smc, speed))
        hybrid[label] = rec.LinearLaw(k=k, **_feedback_summary(m_rest["Ad_run"], m_rest["Bd_run"],
                                                               alpha * K_mpc + (1 - alpha) * K_smc, speed))
    note = ("inside the boundary layer |s| < η: u_SMC = sign·k·s/η with s = c x + reference terms linear in the "
            "state at rest; hybrid u = α(−K_mpc x) + (1 − α) u_SMC, before saturation, at k = k0 and k = k_max")
    mpc = rec.MpcSection(
        note=("unconstrained MPC (box inactive) at the linearisation point: u0 = −K x + K_ff x_ref; "
              f"closed loop A_d − B_d K with the {plant_name} discretisation of the linearisation (with "
              "friction) of the model the controllers believe in ([model]; the plant unless set)"),
        rest=mpc_at["rest"], peak=mpc_at["peak"],
        constraints="input box |u| ≤ u_max only (no state constraints): never infeasible",
        discretization=plant_name,
        hybrid_linear=rec.HybridLinear(alpha=alpha, note=note, **hybrid),
        smc_linear=rec.SmcLinear(note=note.split("; hybrid")[0], **smc_lin))

    # --- PID
    pid = lin.pid_analysis(scenario, m_rest)
    pid_d, pid_c = pid["discrete"], pid["continuous"]
    delay = scenario.implementation.delay_samples
    margins = rec.MarginsSection(
        pid=rec.PidMargins(
            **pid_d["margins"], closed_loop_stable=pid_d["stable"],
            **(lin.delay_margin(pid_d["loop"]) if pid_d["stable"] else
               dict(delay_margin_s=None, delay_margin_samples=None, delay_margin_infinite=False,
                    delay_margin_w=None)),
            delay_samples=delay,
            loop=(f"discrete: C(z) of the simulated PID times the {plant_name} plant at rest"
                  + (f" times the delay z^-{delay}" if delay else "") + ", "
                  "frequencies in rad/s on z = exp(jωTs); wcg = phase crossover (GM), wcp = gain crossover (PM)")),
        pid_continuous=rec.PidContinuousMargins(
            **pid_c["margins"], closed_loop_stable=pid_c["stable"],
            loop="continuous equivalent: (Kp + Ki/s + Kd s/(Tf s + 1)) times the plant at rest"),
    )

    # --- Bode
    w_nyq = math.pi / Ts
    omega = np.logspace(-2, math.log10(0.99 * w_nyq), 300)

    # --- the loops in frequency: every linear law broken at the plant input, beside the PID's
    omega_loops = np.logspace(-2, math.log10(0.999 * w_nyq), 800)
    Ad, Bd = m_rest["Ad_run"], m_rest["Bd_run"]
    keep = slice(1, None) if speed else slice(None)  # speed mode: the (ω, i) subsystem, θ is not fed back

    def state_loop(K):  # with the computation delay z^-d of [implementation] (none by default)
        return lin.with_delay(lin.state_feedback_loop(Ad[keep, keep], np.asarray(Bd)[keep],
                                                      np.asarray(K, dtype=float)[keep], Ts),
                              delay, Ts)

    loop_laws = {"pid": pid_d["loop"], "mpc": state_loop(K_mpc)}
    for label in ("k0", "k_max"):
        loop_laws[f"hybrid_{label}"] = state_loop(hybrid[label].K)
        loop_laws[f"smc_{label}"] = state_loop(smc_lin[label].K)
    loops = rec.LoopsSection(
        note=(f"discrete loops at rest on the {plant_name} plant"
              + (f", with {delay} sample(s) of computation delay z^-{delay}" if delay else "")
              + ", broken at the plant input: PID "
              "C(z)P(z); a state feedback u = −K x (the unconstrained MPC, the hybrid's and the SMC's "
              "linear parts inside the boundary layer) L(z) = K (zI − A_d)⁻¹ B_d. S = 1/(1 + L), "
              "T = L/(1 + L); disk margin balanced (skew 0): α = 1/max|S − T|/2; margins of an unstable "
              "closed loop are null"),
        **{name: lin.loop_properties(L, omega_loops) for name, L in loop_laws.items()})
    bode = rec.BodeSection(
        plant=lin.bode_data(m_rest["sys_speed" if speed else "sys"], omega),
        pid_loop=lin.bode_data(pid_d["loop"], omega),
        note=f"plant: continuous {'ω' if speed else 'θ'}/u at rest; pid_loop: the discrete loop C(z)P(z) at rest",
    )

    sections = dict(
        scenario=scenario.name,
        model=rec.ModelSection(
            Ts=Ts, rest=_model_point(m_rest, 0.0), peak=_model_point(m_peak, omega_peak),
            note="x = [θ, ω, i], input u, output θ; linearised with the friction tangent; "
                 "θ/u has an integrator (infinite DC gain), dc_gain_speed is ω/u"
                 + ("; speed mode: the loops are closed on ω (plant ω/u, the (ω, i) subsystem)" if speed else "")),
        sliding_surface=sliding,
        feasibility=feas,
        bound=None,
        bound_note="" if bound else "skipped",
        margins=margins,
        mpc=mpc,
        bode=bode,
        loops=loops,
        poles=rec.PolesSection(
            plant_rest=pairs(m_rest["poles"]),
            plant_peak=pairs(m_peak["poles"]),
            plant_rest_euler=pairs(m_rest["poles_euler"]),
            plant_rest_zoh=pairs(m_rest["poles_zoh"]),
            mpc_closed_loop=mpc.rest.closed_loop_eigenvalues,
            mpc_closed_loop_peak=mpc.peak.closed_loop_eigenvalues,
            hybrid_linear_k0=hybrid["k0"].closed_loop_eigenvalues,
            hybrid_linear_k_max=hybrid["k_max"].closed_loop_eigenvalues,
            smc_linear_k0=smc_lin["k0"].closed_loop_eigenvalues,
            smc_linear_k_max=smc_lin["k_max"].closed_loop_eigenvalues,
            pid_closed_loop=pairs(pid_d["closed_loop_poles"]),
            sliding_surface=sliding.eigenvalues,
        ),
    )
    # the short simulation and the spec runs while the bound may still be solving; the checks
    # then in their order: the model's (on the sections as computed, bound included), the simulation's, the specs'
    sim = spec_rows = statuses = None
    if short_sim:
        from mpcsmc_cli.simulation import simulate

        n = max(1, int(round(min(SHORT_SIM_T, scenario.simulation.T) / Ts)))
        if progress is not None:
            progress("short simulation", 0, 1)
        sim = simulate(scenario.with_updates(simulation={"T": n * Ts}), "hybrid")
        if progress is not None:
            progress("short simulation", 1, 1)
    from mpcsmc_cli.specs import active_specs

    if short_sim and active_specs(scenario.specs):
        spec_rows, statuses = spec_runs(scenario)
    if bound:
        sections["bound"], sections["bound_note"] = job.result()
    draft = Analysis(**sections)  # the sections as computed; the checks read them
    checks = chk.model_checks(draft)
    if sim is not None:
        checks += chk.simulation_checks(sim, scenario)
        sections["short_sim"] = rec.ShortSim(controller="hybrid", T=n * Ts, status=sim.status, metrics=sim.metrics,
                                             mpc_solve_us=sim.timing.get("mpc_solve_us"))
    if scenario.implementation.current_limit > 0:
        checks += chk.reference_current_check(feas, scenario.implementation.current_limit)
        if short_sim:
            checks += chk.current_limit_checks(current_runs(scenario), scenario.implementation.current_limit)
    if spec_rows is not None:
        checks += chk.spec_checks(spec_rows, statuses)
        sections["specs"] = rec.SpecsSection(limits=active_specs(scenario.specs), runs=spec_rows,
                                             note="each closed-loop controller on the scenario's own T and default seed")
    if speed:
        sections["quantity"] = quantity
    if short_sim and scenario.disturbance.step_amplitude != 0:
        sections["load_step"] = load_step_errors(scenario)
    return Analysis(**sections, checks=tuple(checks))


def spec_runs(scenario: Scenario) -> tuple[dict[str, list[dict]], dict[str, str]]:
    """The ``[specs]`` evaluated on a nominal run (the scenario's own T and seed) of every closed-loop controller.

    Returns ({controller: evaluate_specs rows}, {controller: run status}).
    """
    from mpcsmc_cli.controllers import CONTROLLER_NAMES
    from mpcsmc_cli.simulation import simulate
    from mpcsmc_cli.specs import evaluate_specs

    rows, statuses = {}, {}
    for c in CONTROLLER_NAMES:
        if c == "open-loop":
            continue
        sim = simulate(scenario, c)
        rows[c] = evaluate_specs(scenario.specs, sim.metrics, sim.status)
        statuses[c] = sim.status
    return rows, statuses


def current_runs(scenario: Scenario) -> dict[str, tuple[str, float, float]]:
    """(status, peak_abs_i, time_over_current_limit) of a nominal run (the scenario's T and seed) of every
    closed-loop controller, for the checklist's current-limit rows (``implementation.current_limit``)."""
    from mpcsmc_cli.controllers import CONTROLLER_NAMES
    from mpcsmc_cli.simulation import simulate

    out = {}
    for c in CONTROLLER_NAMES:
        if c != "open-loop":
            sim = simulate(scenario, c)
            out[c] = (sim.status, sim.metrics["peak_abs_i"], sim.metrics["time_over_current_limit"])
    return out


#: The window of the load-step figure: the last 10 % of the run (at least one sample after the step).
LOAD_STEP_WINDOW = 0.1


def load_step_errors(scenario: Scenario) -> "LoadStep":
    """The error each controller is left with after the ``[disturbance]`` load step (the integral-action question).

    Every controller runs twice on the scenario's own T and seed, with and without the step (the same noise:
    the runs are paired), and the section gives the mean of e_with − e_without over the last
    :data:`LOAD_STEP_WINDOW` of the run after the step, and at the last sample: what the step leaves behind once
    the controller has had the time it has. A controller with integral action drives it towards 0; a
    proportional-only law keeps a shift of about step / (its static gain). None where a run diverged.
    """
    from mpcsmc_cli.analysis.records import LoadStep, LoadStepRun
    from mpcsmc_cli.controllers import CONTROLLER_NAMES
    from mpcsmc_cli.simulation import simulate

    dist = scenario.disturbance
    without = scenario.with_updates(disturbance={"step_amplitude": 0.0})
    T = scenario.n_steps * scenario.simulation.Ts
    t0 = max(dist.step_time, T * (1 - LOAD_STEP_WINDOW))
    runs = {}
    for c in CONTROLLER_NAMES:
        a, b = simulate(scenario, c), simulate(without, c)
        if a.status != "ok" or b.status != "ok":
            runs[c] = LoadStepRun(mean_error_shift=None, final_error_shift=None,
                                  status=a.status if a.status != "ok" else b.status)
            continue
        t = a.trajectory["t"]
        shift = a.trajectory["e"] - b.trajectory["e"]
        window = t >= t0 - 1e-12
        runs[c] = LoadStepRun(mean_error_shift=float(np.mean(shift[window])) if window.any() else None,
                              final_error_shift=float(shift[-1]), status="ok")
    return LoadStep(step_amplitude=dist.step_amplitude, step_time=dist.step_time, window=(t0, T), runs=runs,
                    unit="rad/s" if scenario.reference.quantity == "speed" else "rad",
                    note="e with the load step minus e without it (same noise), mean over the window and at the end")


def _bound(scenario: Scenario, progress) -> dict:
    """The preview-optimal bound, reporting its iterations as stage ``"bound"``."""
    if progress is None:
        return preview_optimal_bound(scenario, max_iter=BOUND_MAX_ITER)
    progress("bound", 0, BOUND_MAX_ITER)
    out = preview_optimal_bound(scenario, max_iter=BOUND_MAX_ITER,
                                progress=lambda it, total, change: progress("bound", it, total))
    progress("bound", BOUND_MAX_ITER, BOUND_MAX_ITER)
    return out


def analyze_or_note(scenario: Scenario, bound: bool = True,
                    progress: Callable[[str, int, int], None] | None = None) -> tuple[Analysis | None, str]:
    """:func:`analyze` for saving beside a comparison: ``(analysis, "")``, or ``(None, why)`` when it failed.

    A failing analysis must not cost the runs of a ``compare --out`` or a
    ``report``: its sections then say "not available" with the reason. Bad
    input (:class:`~mpcsmc_cli.errors.InputError`) and Ctrl-C still stop.

    Parameters
    ----------
    scenario : Scenario
    bound : bool
        Compute the preview-optimal bound (``--no-bound`` gives ``False``).
    progress : callable, optional
        As :func:`analyze`'s.
    """
    from mpcsmc_cli.errors import InputError

    try:
        return analyze(scenario, bound=bound, progress=progress), ""
    except InputError:
        raise
    except Exception as exc:  # noqa: BLE001 - reported beside the results, not hidden
        return None, f"the analysis failed: {exc.__class__.__name__}: {' '.join(str(exc).split())}"


ANALYSIS_ERROR_FILE = "analysis-error.txt"
"""Where a saved comparison records why its analysis is missing."""


__all__ = ["ANALYSIS_ERROR_FILE", "BOUND_MAX_ITER", "BoundJob", "BOUND_SECONDS_PER_SAMPLE", "SHORT_SIM_T", "analyze",
           "analyze_or_note", "bound_time_estimate", "compute_bound", "euler_rollout", "feasibility", "flatness_inputs", "json_safe",
           "pairs", "preview_optimal_bound"]
