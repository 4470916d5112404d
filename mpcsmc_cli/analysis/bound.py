"""The preview-optimal bound: the best tracking any controller could reach.

With perfect knowledge of the reference and of the deterministic part of the
disturbance, over the scenario's own horizon and discretisation, the bound is
the whole-horizon optimal-control problem

    minimise    Σ_{k=0..N−1} (r(t_k) − θ_k)² Ts      (ω_k in place of θ_k in speed mode)
    subject to  x_{k+1} = x_k + Ts f(x_k, u_k, d_k),   k = 0..N−1
                x_0 = simulation.x0,   |u_k| ≤ u_max

with N = T/Ts, f the nonlinear motor (:func:`mpcsmc_cli.plant.dynamics`) and
d_k = amplitude sin(frequency t_k) (the noise is left out: no controller can
know it in advance). This is exactly the metric window of
:func:`mpcsmc_cli.metrics.tracking_metrics` (paper-notes item 6).

The only nonlinearity is the friction f_nl(ω) = c tanh(a ω). It is handled by
sequential convexification: f_nl is replaced by its tangent about the last
trajectory ω̄, f_nl(ω̄_k) + f_nl'(ω̄_k)(ω_k − ω̄_k); the resulting convex QP
(≈ 4N variables) is solved by CVXPY + Clarabel; ω̄ is updated and the QP
re-solved until the largest change of the speed trajectory, max_k |ω_k − ω̄_k|,
is below ``tol``. At that fixed point the tangent model coincides with the
nonlinear one along the trajectory, so the solution satisfies the first-order
optimality conditions of the nonlinear problem. Where the plain iteration
stalls after ``PLAIN_ITER`` iterations (the tangent of tanh flipping back and
forth about ω = 0, e.g. for a step reference held against the disturbance), a
proximal term μ Ts Σ (ω_k − ω̄_k)² damps the step; μ starts at ``PROX_START``,
grows by ``PROX_GROWTH`` (at most to ``PROX_MAX``) while the iteration stalls
and falls again while it progresses. The term vanishes at a fixed point
(ω = ω̄), and convergence is only declared after an undamped solve (μ = 0)
whose change is below ``tol``, so damping changes how the fixed point is
reached, not which point counts as converged.

The problem is not convex (the friction), so the result is a local optimum:
its metrics are achievable (u* is a feasible input of the nonlinear model),
and the tests check it against an independent single-shooting solve. The QP is
rebuilt with the tangents' slopes and offsets as constants at every iteration
(a DPP parameter of length N multiplying a variable would make CVXPY's
parameter tensor O(N²)).

Reported metrics (``ISE``, ``IAE``, ``ITAE``) are those of the optimal input
sequence u* applied to the NONLINEAR forward-Euler model (re-simulated, not the
QP's own state prediction), so they are achievable by construction. u* is the
last iterate when the iteration converged, else the iterate whose u gave the
smallest nonlinear ISE (``best_iteration`` says which). The QP's own
tracking objective for that iterate is reported beside them as ``ISE_qp``
(the two agree to within the final change).
"""

from __future__ import annotations

from typing import Callable

import time
import warnings

import numpy as np

from mpcsmc_cli.disturbance import deterministic_part
from mpcsmc_cli.metrics import tracking_metrics
from mpcsmc_cli.plant import friction, friction_slope_at
from mpcsmc_cli.reference import sample_reference
from mpcsmc_cli.scenario import Scenario


def euler_rollout(x0, u, d, p, Ts) -> np.ndarray:
    """States x_0..x_N of the nonlinear forward-Euler motor under inputs u_0..u_{N−1}, shape (N+1, 3)."""
    n = len(u)
    X = np.empty((n + 1, 3))
    theta, omega, current = (float(v) for v in x0)
    J, b, K, R, L = p.J, p.b, p.K, p.R, p.L
    fc, fs = p.friction_coulomb, p.friction_slope
    tanh = np.tanh
    X[0] = theta, omega, current
    for k in range(n):
        domega = (K * current - b * omega - fc * float(tanh(fs * omega)) + d[k]) / J
        dcurrent = (u[k] - R * current - K * omega) / L
        theta, omega, current = theta + Ts * omega, omega + Ts * domega, current + Ts * dcurrent
        X[k + 1] = theta, omega, current
    return X


PROX_START = 1e-2
"""First proximal weight μ [s²/rad² · rad²] once the plain iteration stalls."""
PROX_GROWTH = 10.0
"""Factor by which μ grows while the iteration keeps stalling (and falls while it progresses)."""
PROX_MAX = 1.0
"""Largest μ: a larger one would make the steps, and so the change, small without convergence."""
PLAIN_ITER = 10
"""Undamped iterations before the proximal term may be switched on."""


Progress = Callable[[int, int, float], None]
"""``progress(iteration, max_iter, change)``: called after every successful QP solve."""


def preview_optimal_bound(scenario: Scenario, tol: float = 1e-6, max_iter: int = 50,
                          progress: Progress | None = None) -> dict:
    """The preview-optimal tracking bound of a scenario (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
    tol : float
        Stop when max_k |ω_k − ω̄_k| (rad/s), the change of the linearisation
        trajectory between two iterations, is below ``tol``.
    max_iter : int
        Most QP solves.
    progress : callable, optional
        ``progress(iteration, max_iter, change)`` after every successful QP
        solve (``change`` in rad/s, to be compared with ``tol``), e.g. for a
        progress bar; its return value is ignored.

    Returns
    -------
    dict
        ``ISE``, ``IAE``, ``ITAE`` of u* on the nonlinear Euler model;
        ``ISE_qp`` (the last QP's tracking objective); ``iterations`` (QP
        solves); ``final_change`` (rad/s) and ``changes`` (every iteration's);
        ``ISE_history`` (the nonlinear-model ISE of every iterate's u);
        ``proximal_weight`` (μ at the end, 0 if never needed); ``converged``; ``status`` (Clarabel's, last
        solve); ``solve_s`` (wall time of each solve); ``N``, ``Ts``; the
        traces ``t``, ``r``, ``theta``, ``omega``, ``current``, ``u``
        (length N: samples k = 0..N−1; u_{N−1} does not enter the cost).
    """
    import cvxpy as cp

    p = scenario.plant
    Ts, N = scenario.simulation.Ts, scenario.n_steps
    u_max = scenario.actuator.u_max
    ref = sample_reference(scenario.reference, Ts, N, base_dir=scenario.base_dir, source=scenario.source)
    t, r = ref.t, ref.r
    d = deterministic_part(scenario.disturbance, t)
    x0 = np.asarray(scenario.simulation.x0, dtype=float)

    th = cp.Variable(N + 1, name="theta")
    om = cp.Variable(N + 1, name="omega")
    cu = cp.Variable(N + 1, name="current")
    u = cp.Variable(N, name="u")
    speed = scenario.reference.quantity == "speed"
    tracking = Ts * cp.sum_squares(r - (om if speed else th)[:-1])  # e = r − θ, or r − ω in speed mode
    fixed = [
        th[0] == x0[0], om[0] == x0[1], cu[0] == x0[2],
        th[1:] == th[:-1] + Ts * om[:-1],
        cu[1:] == cu[:-1] + (Ts / p.L) * (u - p.R * cu[:-1] - p.K * om[:-1]),
        cp.abs(u) <= u_max,
    ]

    def linearised_problem(slope: np.ndarray, offset: np.ndarray, mu: float, omega_bar: np.ndarray):
        """The QP with f_nl(ω) ≈ slope ω + offset about ω̄ and the proximal term μ Ts Σ (ω_k − ω̄_k)².

        Rebuilt with constants each iteration rather than as a DPP problem: a
        length-N parameter multiplying a variable makes CVXPY's parameter
        tensor O(N²) (27 GB at N = 60 000), while a fresh compile is linear in N.
        """
        speed = om[1:] == om[:-1] + (Ts / p.J) * (p.K * cu[:-1] - p.b * om[:-1]
                                                   - cp.multiply(slope, om[:-1]) - offset + d)
        cost = tracking if mu == 0.0 else tracking + mu * Ts * cp.sum_squares(om[:-1] - omega_bar)
        return cp.Problem(cp.Minimize(cost), [*fixed, speed])

    # first linearisation trajectory: the motor without input
    omega_bar = euler_rollout(x0, np.zeros(N), d, p, Ts)[:-1, 1]
    change = np.inf
    changes: list[float] = []
    ise_history: list[float] = []
    best: tuple | None = None  # (nonlinear ISE, u, QP tracking objective, iteration)
    solve_s: list[float] = []
    status = "not solved"
    mu = 0.0
    converged = False
    it = 0
    for it in range(1, max_iter + 1):
        s_k = friction_slope_at(omega_bar, p)
        t0 = time.perf_counter()
        problem = linearised_problem(s_k, friction(omega_bar, p) - s_k * omega_bar, mu, omega_bar)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "may be inaccurate": the status says so
            problem.solve(solver=cp.CLARABEL)
        solve_s.append(time.perf_counter() - t0)
        status = str(problem.status)
        if problem.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or om.value is None:
            break
        new = np.asarray(om.value)[:-1]
        change = float(np.max(np.abs(new - omega_bar)))
        changes.append(change)
        if progress is not None:
            progress(it, max_iter, change)
        u_it = np.clip(np.asarray(u.value), -u_max, u_max)
        e_it = r - euler_rollout(x0, u_it, d, p, Ts)[:-1, 1 if speed else 0]
        ise_history.append(float(np.sum(e_it * e_it) * Ts))
        if best is None or ise_history[-1] <= best[0] or (change < tol and mu == 0.0):
            best = (ise_history[-1], u_it, float(tracking.value), it)  # at convergence: the last iterate
        omega_bar = new
        if change < tol:
            if mu == 0.0:
                converged = True
                break
            mu = 0.0  # confirm the fixed point with one undamped solve
            continue
        if len(changes) >= 3 and change >= 0.9 * changes[-3] and it > PLAIN_ITER:
            # no progress over two iterations (the tangent of tanh flips back and forth):
            # damp the next steps with a proximal weight
            mu = min(PROX_MAX, PROX_START if mu == 0.0 else PROX_GROWTH * mu)
        elif len(changes) >= 2 and change < 0.5 * changes[-2] and mu > 0.0:
            mu = mu / PROX_GROWTH if mu > PROX_START else 0.0

    if best is None:
        nan = float("nan")
        return {"ISE": nan, "IAE": nan, "ITAE": nan, "ISE_qp": nan, "best_iteration": None, "changes": changes,
                "ISE_history": ise_history, "proximal_weight": mu, "iterations": it, "final_change": change,
                "converged": False, "status": status, "solve_s": solve_s, "N": N, "Ts": Ts,
                "t": [], "r": [], "theta": [], "omega": [], "current": [], "u": []}
    _, u_opt, ise_qp, best_it = best
    X = euler_rollout(x0, u_opt, d, p, Ts)[:-1]
    metrics = tracking_metrics(t, r - X[:, 1 if speed else 0], u_opt, Ts, u_max)
    out = {name: metrics[name] for name in ("ISE", "IAE", "ITAE")}
    out.update(
        ISE_qp=ise_qp,
        best_iteration=best_it,
        changes=changes,
        ISE_history=ise_history,
        proximal_weight=mu,
        iterations=it,
        final_change=change,
        converged=converged,
        status=status,
        solve_s=solve_s,
        N=N,
        Ts=Ts,
        t=t.tolist(),
        r=r.tolist(),
        theta=X[:, 0].tolist(),
        omega=X[:, 1].tolist(),
        current=X[:, 2].tolist(),
        u=u_opt.tolist(),
    )
    return out
