"""The preview-optimal bound: the best tracking any controller could reach.

With perfect knowledge of the reference and of the deterministic part of the
disturbance, over the scenario's own horizon and discretisation, the bound is
the whole-horizon optimal-control problem

    minimise    Σ_{k=0..N−1} (r(t_k) − θ_k)² Ts      (ω_k in place of θ_k in speed mode)
    subject to  x_{k+1} = x_k + Ts f(x_k, u_k, d_k),   k = 0..N−1
                x_0 = simulation.x0,   |u_k| ≤ u_max

with N = T/Ts, f the nonlinear motor (:func:`mpcsmc_cli.plant.motor_rates`, in
forward-Euler form as the closed loop integrates it) and
d_k = amplitude sin(frequency t_k) (the noise is left out: no controller can
know it in advance). This is exactly the metric window of
:func:`mpcsmc_cli.metrics.tracking_metrics` (paper-notes item 6).

The only nonlinearity is the friction f_nl(ω) = c tanh(a ω). It is handled by
sequential convexification: f_nl is replaced by its tangent about the last
trajectory ω̄, f_nl(ω̄_k) + f_nl'(ω̄_k)(ω_k − ω̄_k); the resulting convex QP is
solved, ω̄ is updated and the QP re-solved until the largest change of the
speed trajectory, max_k |ω_k − ω̄_k|, is below ``tol``. At that fixed point the
tangent model coincides with the nonlinear one along the trajectory, so the
solution satisfies the first-order optimality conditions of the nonlinear
problem. Where the plain iteration stalls after ``PLAIN_ITER`` iterations (the
tangent of tanh flipping back and forth about ω = 0, e.g. for a step reference
held against the disturbance), a proximal term μ Ts Σ (ω_k − ω̄_k)² damps the
step; μ starts at ``PROX_START``, grows by ``PROX_GROWTH`` (at most to
``PROX_MAX``) while the iteration stalls and falls again while it progresses.
The term vanishes at a fixed point (ω = ω̄), and convergence is only declared
after an undamped solve (μ = 0) whose change is below ``tol``, so damping
changes how the fixed point is reached, not which point counts as converged.

The iteration starts from a warm-up (continuation in the friction's slope a):
the same tangent QPs with c tanh(a ω) replaced by c tanh(s a ω), for s in
``WARMUP_SLOPES`` in turn, each stage ended once its change is below
``WARMUP_TOL`` or after ``WARMUP_ITER`` solves; the iteration proper on the
motor itself then starts from the warm-up's last ω̄. Where the friction is as
large as the torque the motor can give (``paper``: 0.2 N·m against
K u_max/R = 0.24 N·m), the tangent of tanh(5 ω) about a speed of the wrong
sign is flat, and the plain iteration spends most of its solves moving the
zero crossings of ω a little per solve; a flatter tanh is tangent-linearised
well over a wider band, so its stages place them in a few coarse solves
(``paper`` at T = 100 s: 10 solves instead of 17, T = 10 s: 8 instead of 16).
Only the starting point changes: the fixed point, the stopping rule and every
switch of the iteration proper (coarse/precise, the proximal weight, its
iteration count ``PLAIN_ITER``) are as without it, and warm-up iterates
(which solve another problem) are never the result. Without friction
(``friction_coulomb`` = 0, e.g. ``qube-servo``) there is no warm-up.

Each QP is the sparse multiple-shooting problem in the states x_0..x_N and
inputs u_0..u_{N−1} (4N + 3 variables, with θ_k written as the tracking error
e_k = r_k − θ_k so that the objective is the ISE itself, in position mode;
3N + 3 equality rows
for x_0 and the tangent forward-Euler dynamics, the discretisation of the
closed loop; 2N rows for the box), handed to Clarabel directly as
scipy.sparse CSC data (:class:`TangentQP`, :class:`ClarabelTangentQP`).
Between iterations only N values of the constraint matrix (the ω_k
coefficient 1 − Ts (b + f_nl'(ω̄_k))/J of the speed rows), the speed rows'
right-hand side and, with the proximal term, N diagonal entries of the
objective change; the sparsity pattern is fixed, so one Clarabel solver is
built once and its data updated in place (``DefaultSolver.update``), keeping
its equilibration and symbolic factorisation. The first iterations, whose
changes are O(1), are solved coarsely (tolerance ``COARSE_TOL``, no iterative
refinement); from the first change below ``COARSE_ABOVE`` on, every solve uses
Clarabel's default settings, the same as v0.1 through CVXPY, so the iterate
that counts as converged is a precise one. Clarabel has no warm start (an
interior-point method); the reuse of its factorisation pattern is what is
kept from one iteration to the next.
:func:`preview_optimal_bound_cvxpy` runs the same iteration with each QP built
and solved through CVXPY (the formulation of v0.1, rebuilt with the tangents
as constants at every iteration); it is kept as the cross-check the tests hold
the direct path to.

The problem is not convex (the friction), so the result is a local optimum:
its metrics are achievable (u* is a feasible input of the nonlinear model),
and the tests check it against an independent single-shooting solve.

Reported metrics (``ISE``, ``IAE``, ``ITAE``) are those of the optimal input
sequence u* applied to the NONLINEAR forward-Euler model (re-simulated, not the
QP's own state prediction), so they are achievable by construction. u* is the
last iterate when the iteration converged, else the iterate whose u gave the
smallest nonlinear ISE (``best_iteration`` says which). The QP's own
tracking objective for that iterate is reported beside them as ``ISE_qp``
(the two agree to within the final change). The last inputs u_{N−3}..u_{N−1}
do not reach θ_0..θ_{N−1}; with μ = 0 the QP leaves them free within the box
and the solver returns values near the middle of it.

Precision: where the optimum tracks exactly over long stretches (a motor with
enough authority, e.g. ``authority``, or a step once reached), the error
there is zero up to the QP solver's tolerance (|e| ~ 1e-5), and IAE and ITAE
sum that noise: they are reproducible to about 1e-4 and 1e-2 (relative)
between solver set-ups, the ISE to about 1e-6. The optimal input itself is
then not unique to that precision either (flat directions of the start-up
transient: u can differ by volts between set-ups at the same ISE).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mpcsmc_cli.disturbance import deterministic_part
from mpcsmc_cli.metrics import tracking_metrics
from mpcsmc_cli.plant import EulerModel, discrete_model, friction, friction_slope_at, motor_rates, numpy_tanh
from mpcsmc_cli.reference import sample_reference
from mpcsmc_cli.scenario import PlantParams, Scenario


BOUND_NEAR_ZERO = 1e-4
"""A bound whose IAE is below this fraction of the reference's own (the IAE of e = r, the motor left at
rest) tracks to the QP solver's tolerance (|e| ~ 1e-5 over long stretches, the module doc): a run's ratio
to it measures the noise the bound leaves out and the solver's tolerance, not the distance to the best."""


def not_lower_bound_reason(simulation) -> str:
    """Why the bound is no lower bound for runs on this ``[simulation]``, or "" when it is one.

    The bound's problem is posed on the forward-Euler motor, the discretisation of an
    ``integrator = "euler"`` run; a run that RK4 integrates is another plant (on ``ctms-speed``
    controllers then score below the Euler "bound"), so the bound is not computed for it.
    """
    if simulation.integrator == "euler":
        return ""
    return (f"not meaningful for integrator = {simulation.integrator!r}: the bound is the optimum on the "
            "forward-Euler motor, and these runs integrate another discretisation, on which it is no lower "
            "bound; not computed")


def ratio_not_meaningful_reason(bound) -> str:
    """Why ratios to ``bound`` (the dict of :func:`preview_optimal_bound`) mean nothing, or "" when they do.

    Not meaningful when the bound is ≈ 0: its IAE below :data:`BOUND_NEAR_ZERO` times the
    reference's own IAE (Σ |r_k| Ts, from the bound's ``t``, ``r`` and ``Ts``). Then any
    controller's ratio is 1e2-1e10 whatever it does (``servo-uncertain``: ISE 1.3e-8).
    """
    r, Ts, iae = bound.get("r"), bound.get("Ts"), bound.get("IAE")
    if r is None or not len(r) or not isinstance(Ts, (int, float)) or not isinstance(iae, (int, float)):
        return ""
    scale = float(np.sum(np.abs(np.asarray(r, dtype=float)))) * Ts
    if not (scale > 0 and np.isfinite(iae)):
        return ""
    if iae <= BOUND_NEAR_ZERO * scale:
        return (f"ratios to the bound are not meaningful: the bound is ≈ 0 (ISE {bound.get('ISE', float('nan')):.3g}, "
                f"IAE {iae:.3g}, {iae / scale:.1e} of the reference's own IAE {scale:.4g}, below {BOUND_NEAR_ZERO:g}): "
                "it tracks to the QP solver's tolerance without the noise, so a run's ratio to it would measure the "
                "noise, not the distance to the best")
    return ""


def euler_rollout(x0, u, d, p, Ts) -> np.ndarray:
    """States x_0..x_N of the nonlinear forward-Euler motor under inputs u_0..u_{N−1}, shape (N+1, 3).

    The closed loop's Euler step (:func:`mpcsmc_cli.plant.motor_rates`),
    operation for operation, except the tanh: numpy's (as v0.1's bound, whose
    figures stay to the bit), which can differ from the closed loop's
    ``math.tanh`` in the last ulp. ω and i advance together in a scalar loop
    (the friction makes them a nonlinear recursion), θ_{k+1} = θ_k + Ts ω_k
    is then a running sum, which ``numpy.cumsum`` adds in the same order.
    """
    n = len(u)
    _, omega, current = (float(v) for v in x0)
    speeds = [omega] * (n + 1)
    currents = [current] * (n + 1)
    inputs = np.asarray(u, dtype=float).tolist()
    torques = np.asarray(d, dtype=float).tolist()
    for k in range(n):
        domega, dcurrent = motor_rates(omega, current, inputs[k], torques[k], p, numpy_tanh)
        omega, current = omega + Ts * domega, current + Ts * dcurrent
        speeds[k + 1] = omega
        currents[k + 1] = current
    X = np.empty((n + 1, 3))
    X[:, 1] = speeds
    X[:, 2] = currents
    X[0, 0] = float(x0[0])
    X[1:, 0] = Ts * X[:-1, 1]
    np.cumsum(X[:, 0], out=X[:, 0])
    return X


PROX_START = 1e-2
"""First proximal weight μ [s²/rad² · rad²] once the plain iteration stalls."""
PROX_GROWTH = 10.0
"""Factor by which μ grows while the iteration keeps stalling (and falls while it progresses)."""
PROX_MAX = 1.0
"""Largest μ: a larger one would make the steps, and so the change, small without convergence."""
PLAIN_ITER = 10
"""Undamped iterations before the proximal term may be switched on."""
COARSE_ABOVE = 1e-2
"""Change [rad/s] above which the next QP may be solved coarsely (only undamped, only before the first below)."""
COARSE_TOL = 1e-6
"""Clarabel's gap and feasibility tolerances for a coarse solve (its defaults, 1e-8, for a precise one)."""

WARMUP_SLOPES = (0.2, 0.5)
"""The warm-up's stages: the friction's slope a (friction_slope) scaled by these, in turn, before the motor itself.

Chosen on the bundled scenarios (solves of ``paper`` T = 10/30/100 s, ``authority``, ``servo-uncertain``, the
step and speed-mode cases of the tests): (0.2, 0.5) 8/9/10 against 16/17/17 without; one stage (0.2,) saved
nothing, (0.15, 0.4) left a held step unconverged after 50 solves; every setting tried reached the same bound."""
WARMUP_TOL = 1.0
"""Change [rad/s] below which a warm-up stage ends (it only has to place the zero crossings of ω roughly)."""
WARMUP_ITER = 2
"""Most solves of one warm-up stage."""

ACCEPTED = ("optimal", "optimal_inaccurate")
"""QP statuses (CVXPY's names) whose solution the iteration uses."""

CLARABEL_STATUS = {
    "Solved": "optimal",
    "AlmostSolved": "optimal_inaccurate",
    "PrimalInfeasible": "infeasible",
    "AlmostPrimalInfeasible": "infeasible_inaccurate",
    "DualInfeasible": "unbounded",
    "AlmostDualInfeasible": "unbounded_inaccurate",
    "MaxIterations": "user_limit",
    "MaxTime": "user_limit",
}
"""Clarabel's status names mapped to CVXPY's (the names v0.1 reported); anything else is ``solver_error``."""

Progress = Callable[[int, int, float], None]
"""``progress(iteration, max_iter, change)``: called after every successful QP solve."""


@dataclass(frozen=True)
class BoundProblem:
    """The data of the bound's optimal-control problem, sampled once.

    ``t``, ``r``, ``d`` have length N (samples k = 0..N−1); ``x0`` is the
    initial state; ``p`` the plant the bound is computed for; ``speed``: the
    tracked quantity is ω (``reference.quantity = "speed"``), else θ.
    """

    p: PlantParams
    Ts: float
    N: int
    u_max: float
    t: np.ndarray
    r: np.ndarray
    d: np.ndarray
    x0: np.ndarray
    speed: bool = False

    @property
    def tracked(self) -> int:
        """Index of the tracked state in x = (θ, ω, i)."""
        return 1 if self.speed else 0

    @property
    def model(self) -> EulerModel:
        """The forward-Euler coefficients of ``p`` over ``Ts`` (the tangent QP's dynamics rows)."""
        return discrete_model(self.p, self.Ts)

    @classmethod
    def of(cls, scenario: Scenario) -> "BoundProblem":
        """Sample the reference and the deterministic disturbance of ``scenario``."""
        Ts, N = scenario.simulation.Ts, scenario.n_steps
        ref = sample_reference(scenario.reference, Ts, N, base_dir=scenario.base_dir, source=scenario.source)
        # the best any controller could do on the real motor ([plant]), not on the [model] it believes in
        return cls(p=scenario.plant, Ts=Ts, N=N, u_max=scenario.actuator.u_max, t=ref.t, r=ref.r,
                   d=deterministic_part(scenario.disturbance, ref.t),
                   x0=np.asarray(scenario.simulation.x0, dtype=float),
                   speed=scenario.reference.quantity == "speed")


def import_solver_modules() -> None:
    """Import what :func:`preview_optimal_bound` imports on demand (scipy.sparse, Clarabel).

    :class:`mpcsmc_cli.analysis.BoundJob` calls it in the caller's thread before
    it starts the bound's: a thread that imports while the main thread does can
    be left waiting forever on a module lock that a Ctrl-C interrupted the main
    thread in the middle of taking.
    """
    from mpcsmc_cli.exec.background import import_frozen

    import_frozen("clarabel", "scipy.sparse")


class TangentQP:
    """The tangent QP of one iteration as sparse data with a fixed pattern (the multiple-shooting form).

    Variables z = (e_0, ω_0, i_0, u_0, e_1, …, u_{N−1}, θ_N, ω_N, i_N), stage
    by stage (4N + 3), where e_k = r_k − θ_k is the tracking error of the
    state θ_k (k < N), so that the objective is the tracking ISE itself and
    Clarabel's relative duality gap is relative to it (with θ_k as the
    variable the objective would be ISE − Ts Σ r_k², a large negative number
    for a small ISE). Constraints in Clarabel's form A z + s = b:

    - zero cone (3N + 3 rows): e_0 = r_0 − θ(0), ω_0, i_0 as simulation.x0; per k
      e_k − e_{k+1} − Ts ω_k = r_k − r_{k+1} (θ_{k+1} = θ_k + Ts ω_k; for
      k = N − 1: θ_N + e_{N−1} − Ts ω_{N−1} = r_{N−1}),
      ω_{k+1} − (1 − Ts (b + s_k)/J) ω_k − (Ts K/J) i_k = (Ts/J)(d_k − o_k),
      i_{k+1} − (1 − Ts R/L) i_k + (Ts K/L) ω_k − (Ts/L) u_k = 0,
      with the tangent f_nl(ω) ≈ s_k ω + o_k about ω̄_k: the forward-Euler
      step of the closed loop with the friction replaced by its tangent;
    - nonnegative cone (2N rows): u_k ≤ u_max, −u_k ≤ u_max.

    Objective ½ zᵀ P z + qᵀ z with P = diag(2 Ts on e_k, 2 μ Ts on ω_k) and
    q = −2 μ Ts ω̄_k on ω_k (k < N): Ts Σ e_k² + μ Ts Σ (ω_k − ω̄_k)² less the
    constant μ Ts Σ ω̄_k². The ω_k entries of P are stored even when μ = 0, so
    the pattern never changes and :meth:`set_tangent` only writes values.

    In speed mode the first variable of each stage is θ_k itself (rows
    θ_0 = θ(0), θ_{k+1} − θ_k − Ts ω_k = 0) and the tracking term is on ω:
    P = 2 Ts (1 + μ) on ω_k, q = −2 Ts (r_k + μ ω̄_k) on ω_k.
    """

    def __init__(self, prob: BoundProblem):
        import scipy.sparse as sp

        Ts, N, r, model = prob.Ts, prob.N, prob.r, prob.model
        self.prob = prob
        k = np.arange(N)
        self.error, self.omega, self.current, self.u = 4 * k, 4 * k + 1, 4 * k + 2, 4 * k + 3
        self.speed = speed = prob.speed  # then self.error holds θ_k, not r_k − θ_k
        self.theta_end = 4 * N
        n = 4 * N + 3
        row_theta, row_omega, row_current = 3 + 3 * k, 4 + 3 * k, 5 + 3 * k
        self.m_eq = m_eq = 3 * N + 3
        ones = np.ones(N)
        entries = [  # (rows, columns, values)
            (np.arange(3), np.arange(3), np.ones(3)),
            (row_theta, self.error, -ones if speed else ones),
            (row_theta, self.error + 4, ones if speed else np.where(k < N - 1, -1.0, 1.0)),
            (row_theta, self.omega, -Ts * ones),
            (row_omega, self.omega + 4, ones), (row_omega, self.omega, -ones),  # entry 5: the tangent's slope
            (row_omega, self.current, -model.a01 * ones),
            (row_current, self.current + 4, ones), (row_current, self.current, -model.a11 * ones),
            (row_current, self.omega, -model.a10 * ones), (row_current, self.u, -model.beta * ones),
            (m_eq + k, self.u, ones), (m_eq + N + k, self.u, -ones),
        ]
        rows = np.concatenate([e[0] for e in entries])
        cols = np.concatenate([e[1] for e in entries])
        vals = np.concatenate([e[2] for e in entries])
        first_slope = sum(len(e[0]) for e in entries[:5])
        # CSC order of the entries: convert their numbers 1..nnz, which no conversion drops or merges
        numbered = sp.csc_matrix((np.arange(1, len(rows) + 1, dtype=float), (rows, cols)), shape=(m_eq + 2 * N, n))
        numbered.sort_indices()
        order = numbered.data.astype(np.int64) - 1
        self.A = sp.csc_matrix((vals[order], numbered.indices, numbered.indptr), shape=numbered.shape)
        where = np.empty(len(order), dtype=np.int64)
        where[order] = np.arange(len(order))
        self._a_slope = where[first_slope:first_slope + N]  # positions of the ω_k coefficients in A.data
        self._row_omega = row_omega
        self.b = np.zeros(m_eq + 2 * N)
        self.b[:3] = prob.x0[0] if speed else r[0] - prob.x0[0], prob.x0[1], prob.x0[2]
        if not speed:
            self.b[row_theta] = np.where(k < N - 1, r - np.append(r[1:], 0.0), r[-1])
        self.b[m_eq:] = prob.u_max
        diag = np.sort(np.concatenate([self.error, self.omega]))
        indptr = np.zeros(n + 1, dtype=np.int64)
        indptr[diag + 1] = 1
        tracked = (diag % 4 == 1) if speed else (diag % 4 == 0)
        self.P = sp.csc_matrix((np.where(tracked, 2.0 * Ts, 0.0), diag, np.cumsum(indptr)), shape=(n, n))
        self._p_omega = np.searchsorted(diag, self.omega)
        self.q = np.zeros(n)
        if speed:
            self.q[self.omega] = -2.0 * Ts * r
        self.mu = 0.0

    def set_tangent(self, slope: np.ndarray, offset: np.ndarray, mu: float, omega_bar: np.ndarray) -> None:
        """Write the tangent f_nl(ω) ≈ slope ω + offset about ω̄ and the proximal weight μ."""
        prob = self.prob
        Ts = prob.Ts
        m, c = prob.model.speed_rows_tangent(slope, offset, prob.d)
        self.A.data[self._a_slope] = -m
        self.b[self._row_omega] = c
        if mu != 0.0 or self.mu != 0.0:
            w_bar = np.asarray(omega_bar, dtype=float)
            if self.speed:
                self.P.data[self._p_omega] = 2.0 * Ts * (1.0 + mu)
                self.q[self.omega] = -2.0 * Ts * (prob.r + mu * w_bar)
            else:
                self.P.data[self._p_omega] = 2.0 * mu * Ts
                self.q[self.omega] = -2.0 * mu * Ts * w_bar
            self.mu = mu

    def tracking(self, z: np.ndarray) -> float:
        """Ts Σ (r_k − θ_k)² (speed mode: (r_k − ω_k)²) of a solution z."""
        e = self.prob.r - z[self.omega] if self.speed else z[self.error]
        return float(self.prob.Ts * np.sum(e * e))


class ClarabelTangentQP:
    """The tangent QP (:class:`TangentQP`) handed to Clarabel: one solver, its data updated in place.

    Two settings of the same solver: *precise*, Clarabel's defaults (those
    CVXPY uses too), and *coarse*, tolerances ``COARSE_TOL`` and no iterative
    refinement of the Newton steps, for the first iterations, whose solutions
    only have to be accurate relative to their O(1) changes. The iteration
    switches to precise once the change falls below ``COARSE_ABOVE`` and
    stays there, so every iterate near the fixed point, and the one that
    counts as converged, comes from a precise solve. A coarse solve that ends
    neither ``Solved`` nor ``AlmostSolved`` is repeated precisely.

    One solver is kept for the whole iteration (its equilibration and
    symbolic factorisation too): the QP is flat in some directions (a
    saturated start-up transient), and a differently set up solver can land
    elsewhere along them, which the iteration would see as a change.
    """

    def __init__(self, prob: BoundProblem):
        import clarabel

        self._clarabel = clarabel
        self.data = TangentQP(prob)
        self.cones = [clarabel.ZeroConeT(self.data.m_eq), clarabel.NonnegativeConeT(2 * prob.N)]
        self._solver = None
        self._coarse: bool | None = None
        self.solves = {"coarse": 0, "precise": 0}
        """How many solves ran with each setting."""

    def settings(self, coarse: bool):
        """Quiet, data updates allowed; Clarabel's default tolerances, or coarse ones without refinement."""
        s = self._clarabel.DefaultSettings()
        s.verbose = False
        s.presolve_enable = False  # data updates need the problem exactly as given
        s.chordal_decomposition_enable = False
        s.input_sparse_dropzeros = False  # keep the explicit zeros of P (μ = 0): a fixed pattern
        s.direct_solve_method = "qdldl"
        if coarse:
            s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = COARSE_TOL
            s.iterative_refinement_enable = False
        return s

    def _solve(self, coarse: bool):
        d = self.data
        if self._solver is None:
            self._solver = self._clarabel.DefaultSolver(d.P, d.q, d.A, d.b, self.cones, self.settings(coarse))
        elif coarse != self._coarse:
            self._solver.update(settings=self.settings(coarse))
        self._coarse = coarse
        self.solves["coarse" if coarse else "precise"] += 1
        return self._solver.solve()

    def solve(self, slope: np.ndarray, offset: np.ndarray, mu: float, omega_bar: np.ndarray,
              coarse: bool = False):
        """Solve the QP with f_nl(ω) ≈ slope ω + offset about ω̄ and proximal weight μ.

        Parameters
        ----------
        slope, offset : ndarray
            The tangent's s_k and o_k (length N).
        mu : float
            Proximal weight.
        omega_bar : ndarray
            The linearisation trajectory ω̄_k (length N).
        coarse : bool
            Solve with the coarse setting (see the class docstring).

        Returns
        -------
        status : str
            CVXPY's name for Clarabel's status (``"optimal"``, …).
        omega, u : ndarray or None
            ω_0..ω_{N−1} and u_0..u_{N−1} of the solution (None unless accepted).
        tracking : float
            Ts Σ (r_k − θ_k)² of the solution.
        """
        d = self.data
        d.set_tangent(slope, offset, mu, omega_bar)
        if self._solver is not None:
            self._solver.update(P=d.P.data, q=d.q, A=d.A.data, b=d.b)
        sol = self._solve(coarse)
        if coarse and str(sol.status) not in ("Solved", "AlmostSolved"):
            sol = self._solve(coarse=False)
        status = CLARABEL_STATUS.get(str(sol.status), "solver_error")
        if status not in ACCEPTED:
            return status, None, None, float("nan")
        z = np.asarray(sol.x)
        return status, z[d.omega], z[d.u], d.tracking(z)


class CvxpyTangentQP:
    """The same tangent QP written in CVXPY and solved by Clarabel through it (the v0.1 formulation).

    Rebuilt with constants each iteration rather than as a DPP problem: a
    length-N parameter multiplying a variable makes CVXPY's parameter tensor
    O(N²) (27 GB at N = 60 000), while a fresh compile is linear in N.
    """

    def __init__(self, prob: BoundProblem):
        import cvxpy as cp

        self.cp = cp
        self.prob = prob
        p, Ts, N, x0 = prob.p, prob.Ts, prob.N, prob.x0
        self.th = th = cp.Variable(N + 1, name="theta")
        self.om = om = cp.Variable(N + 1, name="omega")
        self.cu = cu = cp.Variable(N + 1, name="current")
        self.u = u = cp.Variable(N, name="u")
        self.tracking = Ts * cp.sum_squares(prob.r - (om if prob.speed else th)[:-1])  # e = r − θ, or r − ω
        self.fixed = [
            th[0] == x0[0], om[0] == x0[1], cu[0] == x0[2],
            th[1:] == th[:-1] + Ts * om[:-1],
            cu[1:] == cu[:-1] + prob.model.beta * (u - p.R * cu[:-1] - p.K * om[:-1]),
            cp.abs(u) <= prob.u_max,
        ]

    def solve(self, slope: np.ndarray, offset: np.ndarray, mu: float, omega_bar: np.ndarray,
              coarse: bool = False):
        """As :meth:`ClarabelTangentQP.solve`; ``coarse`` is ignored (every solve with CVXPY's Clarabel defaults)."""
        cp, prob = self.cp, self.prob
        p, Ts, om = prob.p, prob.Ts, self.om
        speed = om[1:] == om[:-1] + prob.model.ts_over_j * (p.K * self.cu[:-1] - p.b * om[:-1]
                                                            - cp.multiply(slope, om[:-1]) - offset + prob.d)
        cost = self.tracking if mu == 0.0 else self.tracking + mu * Ts * cp.sum_squares(om[:-1] - omega_bar)
        problem = cp.Problem(cp.Minimize(cost), [*self.fixed, speed])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "may be inaccurate": the status says so
            problem.solve(solver=cp.CLARABEL)
        status = str(problem.status)
        if status not in ACCEPTED or om.value is None:
            return status, None, None, float("nan")
        return status, np.asarray(om.value)[:-1], np.asarray(self.u.value), float(self.tracking.value)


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
        Most QP solves (the warm-up's included).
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
        ``proximal_weight`` (μ at the end, 0 if never needed); ``converged``;
        ``status`` (the last solve's, in CVXPY's names: ``"optimal"``, …);
        ``solve_s`` (wall time of each QP: data update and solve); ``N``,
        ``Ts``; the traces ``t``, ``r``, ``theta``, ``omega``, ``current``,
        ``u`` (length N: samples k = 0..N−1; u_{N−1} does not enter the cost).
    """
    return sequential_convexification(BoundProblem.of(scenario), ClarabelTangentQP, tol, max_iter, progress)


def preview_optimal_bound_cvxpy(scenario: Scenario, tol: float = 1e-6, max_iter: int = 50,
                                progress: Progress | None = None) -> dict:
    """:func:`preview_optimal_bound` with every QP built and solved through CVXPY (the v0.1 path).

    The same iteration, the same QPs, the same result to the solver's
    tolerance; several times slower (a fresh CVXPY compile of ≈ 4N variables
    per iteration). Kept as the cross-check of the direct Clarabel path.
    """
    return sequential_convexification(BoundProblem.of(scenario), CvxpyTangentQP, tol, max_iter, progress)


def sequential_convexification(prob: BoundProblem, qp_class, tol: float = 1e-6, max_iter: int = 50,
                               progress: Progress | None = None) -> dict:
    """Iterate tangent QPs (``qp_class(prob).solve``) to a fixed point; the result of :func:`preview_optimal_bound`."""
    p, Ts, N, u_max = prob.p, prob.Ts, prob.N, prob.u_max
    t, r, d, x0 = prob.t, prob.r, prob.d, prob.x0
    qp = qp_class(prob)

    # first linearisation trajectory: the motor without input
    omega_bar = euler_rollout(x0, np.zeros(N), d, p, Ts)[:-1, 1]
    change = np.inf
    changes: list[float] = []  # every solve's, warm-up included (the result's)
    main: list[float] = []  # the iteration's on the motor itself (what its switches look at)
    ise_history: list[float] = []
    best: tuple | None = None  # (nonlinear ISE, u, QP tracking objective, iteration)
    solve_s: list[float] = []
    status = "not solved"
    mu = 0.0
    converged = False
    coarse = True
    it = 0
    # the warm-up: the friction's slope a scaled by WARMUP_SLOPES, each stage solved coarsely until its change
    # is below WARMUP_TOL (at most WARMUP_ITER solves); then the iteration proper on the motor itself
    stages = [p.model_copy(update={"friction_slope": p.friction_slope * scale}) for scale in WARMUP_SLOPES
              if p.friction_coulomb != 0.0 and p.friction_slope != 0.0]  # without friction: a linear problem
    stage_solves = 0
    for it in range(1, max_iter + 1):
        p_it = stages[0] if stages else p
        s_k = friction_slope_at(omega_bar, p_it)
        t0 = time.perf_counter()
        if stages:
            coarse = True
        else:
            coarse = coarse and mu == 0.0 and (not main or main[-1] > COARSE_ABOVE)  # once precise, precise
        status, new, u_qp, tracking = qp.solve(s_k, friction(omega_bar, p_it) - s_k * omega_bar, mu, omega_bar,
                                               coarse=coarse)
        solve_s.append(time.perf_counter() - t0)
        if new is None:
            break
        change = float(np.max(np.abs(new - omega_bar)))
        changes.append(change)
        u_it = np.clip(u_qp, -u_max, u_max)
        e_it = r - euler_rollout(x0, u_it, d, p, Ts)[:-1, prob.tracked]
        ise_history.append(float(np.sum(e_it * e_it) * Ts))
        omega_bar = new
        if stages:  # a warm-up iterate solves another problem: never the result
            if progress is not None:
                progress(it, max_iter, change)
            stage_solves += 1
            if change < WARMUP_TOL or stage_solves >= WARMUP_ITER:
                stages.pop(0)
                stage_solves = 0
            continue
        main.append(change)
        if best is None or ise_history[-1] <= best[0] or (change < tol and mu == 0.0):
            best = (ise_history[-1], u_it, tracking, it)  # at convergence: the last iterate
        if progress is not None:
            progress(it, max_iter, change)
        if change < tol:
            if mu == 0.0:
                converged = True
                break
            mu = 0.0  # confirm the fixed point with one undamped solve
            continue
        if len(main) >= 3 and change >= 0.9 * main[-3] and len(main) > PLAIN_ITER:
            # no progress over two iterations (the tangent of tanh flips back and forth):
            # damp the next steps with a proximal weight
            mu = min(PROX_MAX, PROX_START if mu == 0.0 else PROX_GROWTH * mu)
        elif len(main) >= 2 and change < 0.5 * main[-2] and mu > 0.0:
            mu = mu / PROX_GROWTH if mu > PROX_START else 0.0

    if best is None:
        nan = float("nan")
        return {"ISE": nan, "IAE": nan, "ITAE": nan, "ISE_qp": nan, "best_iteration": None, "changes": changes,
                "ISE_history": ise_history, "proximal_weight": mu, "iterations": it, "final_change": change,
                "converged": False, "status": status, "solve_s": solve_s, "N": N, "Ts": Ts,
                "t": [], "r": [], "theta": [], "omega": [], "current": [], "u": []}
    _, u_opt, ise_qp, best_it = best
    X = euler_rollout(x0, u_opt, d, p, Ts)[:-1]
    metrics = tracking_metrics(t, r - X[:, prob.tracked], u_opt, Ts, u_max)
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
