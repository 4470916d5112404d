"""Long-horizon real-time-iteration MPC with growing move blocks (``nmpc``, the ``[nmpc]`` section).

At sample k, with the measured state x_k, the motor the controller believes in
(``scenario.model_plant``, forward Euler over Ts) is linearised along a
*trajectory* ω̄_0..ω̄_{H−1} over the whole horizon H = horizon/Ts, not at one
point: the friction f_nl(ω) is replaced by its tangent at ω̄_j in step j,

    θ_{j+1} = θ_j + Ts ω_j
    ω_{j+1} = m_j ω_j + (Ts K/J) i_j + c_j,   m_j = 1 − Ts (b + f_nl'(ω̄_j))/J,
              c_j = (Ts/J) (f_nl'(ω̄_j) ω̄_j − f_nl(ω̄_j) + d̂_{k+j})
    i_{j+1} = −(Ts K/L) ω_j + (1 − Ts R/L) i_j + (Ts/L) u_j

with d̂ the disturbance observer's forecast (:mod:`.observer`; zero without
it). ω̄ is the speed the previous sample's plan predicted, shifted by one
sample, with ω̄_0 = ω_k measured (real-time iteration: one Gauss-Newton step
per sample from a shifted warm start; ``iterations`` > 1 re-linearises about
the new prediction and solves again). At the first sample, with no previous
plan, :data:`FIRST_ITERATIONS` iterations start from ω̄ = ω_0.

The inputs are blocked: u_j = v_b for j in block b, with block lengths
``blocks`` (1, 1, 2, 2, 4, 4, … by default, the last block held to the end of
the horizon), so a horizon of seconds has only a few moves. The blocks are in
samples of Ts, or with ``block_unit = "seconds"`` in seconds, each max(1,
round(b/Ts)) samples (:func:`block_samples`), so that a scenario at a finer Ts
keeps the same move timing (and so the same number of moves). The cost per
sample grows with H = horizon/Ts (the banded solve is O(H · n_moves), the
condensed Hessian O(H · n_moves²)): a scenario at a fine Ts sets a horizon
suited to its plant's time constants (``ctms-speed``: 0.5 s at Ts = 1 ms).
With ``reference_preview = "off"`` the plan tracks r_k held over the horizon
instead of the reference's future samples (a step the controller does not see
coming, as the specs of a step response assume). The cost is

    Σ_{j=1..H} Q (y_j − y_ref,k+j)² + R Σ_{j=0..H−1} u_j²,   |v_b| ≤ u_max,

y = C x the tracked output (θ, or ω when ``reference.quantity = "speed"``;
:func:`mpcsmc_cli.tracking.output_row`) and y_ref its reference samples
(:func:`tracked_reference`).

Two solvers of the same QP (``nmpc.solver``):

``cvxpy``  The source of truth: the linearised problem above written out in
           CVXPY (states as variables, the dynamics as equality constraints)
           and solved by Clarabel with tight tolerances.
``fast``   The condensed QP over the moves. The expensive part is the
           prediction over H ≈ 700 samples: the (ω, i) rows of the linearised
           dynamics form one block-bidiagonal lower-triangular system in
           (ω_1, i_1, …, ω_H, i_H), banded with bandwidth 3, so the free
           response and the response to every move come from ONE banded
           triangular solve (LAPACK ``dtbtrs``, O(H · n_moves)) instead of
           matrix powers; θ is then a cumulative sum of ω. The small box QP is
           solved exactly by :func:`mpcsmc_cli.controllers.qp.solve_box_qp`
           (active-set, KKT verified); if it fails, CVXPY solves it.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.linalg.lapack import dtbtrs

from mpcsmc_cli.controllers.base import StepOutput, saturate
from mpcsmc_cli.controllers.mpc import CLARABEL_TIGHT, CURRENT_LIMIT_PASSES, CURRENT_PENALTY_RATIO
from mpcsmc_cli.controllers.qp import solve_box_qp, solve_box_qp_soft
from mpcsmc_cli.controllers.observer import make_observer
from mpcsmc_cli import tracking
from mpcsmc_cli.plant import discrete_model
from mpcsmc_cli.reference import ReferenceSamples
from mpcsmc_cli.scenario import Scenario, nmpc_block_samples

FIRST_ITERATIONS = 10
"""Re-linearisations at the first sample, where no previous plan gives a trajectory."""


def horizon_samples(scenario: Scenario) -> int:
    """H = nmpc.horizon / Ts, the samples the nmpc predicts (and the reference preview it needs)."""
    return max(1, int(round(scenario.nmpc.horizon / scenario.simulation.Ts)))


def block_samples(scenario: Scenario) -> tuple[int, ...]:
    """``nmpc.blocks`` in samples of Ts: as written (``block_unit = "samples"``), or
    max(1, round(b / Ts)) for blocks b in seconds (``block_unit = "seconds"``: the same move timing at any Ts)."""
    return nmpc_block_samples(scenario.nmpc, scenario.simulation.Ts)


def tracked_reference(reference: ReferenceSamples) -> np.ndarray:
    """The samples of the tracked output's reference (r, in θ's or ω's unit). The one place the nmpc reads them."""
    return reference.r


def block_lengths(blocks, H: int) -> np.ndarray:
    """Integer block lengths covering exactly H samples: truncated at H, the last one held to H."""
    out, total = [], 0
    for n in blocks:
        n = int(n)
        if total + n >= H:
            break
        out.append(n)
        total += n
    if total < H and len(out) == len(blocks):
        out[-1] += H - total  # every block fits: the last one is held to the end
    else:
        out.append(H - total)  # the block that reached H, cut at H
    return np.array(out, dtype=np.intp)


class Linearisation:
    """The linearised prediction model of one sample: everything both solvers need."""

    def __init__(self, m: np.ndarray, c: np.ndarray, x0, y_ref: np.ndarray):
        self.m = m  # (H,) speed coefficients m_j
        self.c = c  # (H,) affine terms c_j
        self.x0 = np.asarray(x0, dtype=float)
        self.y_ref = y_ref  # (H,) y_ref at k+1..k+H


class NMPCProblem:
    """The QP of one sample for a given :class:`Linearisation`, condensed (fast) or in CVXPY."""

    def __init__(self, scenario: Scenario):
        p = scenario.model_plant
        nm = scenario.nmpc
        self.p = p
        self.Ts = Ts = scenario.simulation.Ts
        self.u_max = scenario.actuator.u_max
        self.H = H = horizon_samples(scenario)
        self.lengths = block_lengths(block_samples(scenario), H)
        self.n_moves = len(self.lengths)
        self.block_of = np.repeat(np.arange(self.n_moves), self.lengths)  # (H,) block of sample j
        self.Q, self.R = nm.Q, nm.R
        self.C = tracking.output_row(scenario.reference.quantity)[0]  # y = C x: θ or ω
        self.model = model = discrete_model(p, Ts)  # the coefficients of the rows above
        self.a01, self.a10, self.a11, self.beta = model.a01, model.a10, model.a11, model.beta
        if self.C[2] != 0.0:
            raise ValueError("the nmpc tracks a combination of theta and omega only")
        # Eliminating i (its row is linear time-invariant: a01 i_j = ω_{j+1} − m_j ω_j − c_j) gives
        # ω_{j+2} = α_j ω_{j+1} + γ_j ω_j + a01 β u_j + e_j, α_j = m_{j+1} + a11,
        # γ_j = a01 a10 − a11 m_j, e_j = c_{j+1} − a11 c_j; with ω_j = (θ_{j+1} − θ_j)/Ts:
        # θ_{j+3} − (1 + α_j) θ_{j+2} + (α_j − γ_j) θ_{j+1} + γ_j θ_j = Ts (a01 β u_j + e_j),
        # a lower-triangular banded system (bandwidth 3, unit diagonal) in θ_1..θ_{H+1} whose first
        # two rows fix the known θ_1 = θ_0 + Ts ω_0 and θ_2 = θ_1 + Ts ω_1 (θ_{H+1} gives ω_H exactly).
        self._ab = np.zeros((4, H + 1), order="F")
        self._ab[0] = 1.0
        self._a0110 = self.a01 * self.a10
        # right-hand sides: column 0 the free response, column 1 + b the response to v_b = 1
        rhs = np.zeros((H + 1, 1 + self.n_moves), order="F")
        j = np.arange(max(0, H - 1))
        rhs[j + 2, 1 + self.block_of[j]] = Ts * self.a01 * self.beta
        self._rhs = rhs
        self.Rdiag = 2.0 * self.R * self.lengths.astype(float)
        #: the soft current limit (``implementation.current_limit``, 0: none) and its penalty rho [1/A²]
        self.i_limit = scenario.implementation.current_limit
        self.i_penalty = CURRENT_PENALTY_RATIO * max(self.Q, self.R)
        if self.i_limit > 0:
            self._u_sel = np.zeros((H, self.n_moves))  # u_j = v_{b(j)}: the one-hot selection
            self._u_sel[np.arange(H), self.block_of] = 1.0

    # -- the linearisation ---------------------------------------------------------------
    def linearise(self, omega_bar: np.ndarray, d_hat: np.ndarray, x0, y_ref: np.ndarray) -> Linearisation:
        """Tangent model along ω̄ (length H) with the disturbance forecast d̂ (length H)
        (:meth:`~mpcsmc_cli.plant.EulerModel.speed_rows_along`)."""
        m, c = self.model.speed_rows_along(omega_bar, d_hat)
        return Linearisation(m, c, x0, y_ref)

    # -- the fast path ---------------------------------------------------------------------
    def predict(self, lin: Linearisation) -> tuple[np.ndarray, np.ndarray]:
        """Free response and move sensitivities of θ at samples 1..H+1.

        One banded triangular solve (``dtbtrs``) with 1 + n_moves right-hand
        sides of the third-order recursion in θ (see the constructor); the
        sample H+1 gives ω_H = (θ_{H+1} − θ_H)/Ts.

        Returns
        -------
        free : ndarray (H + 1,)
        sens : ndarray (H + 1, n_moves)
        """
        H, Ts = self.H, self.Ts
        theta0, omega0, i0 = lin.x0
        m, c = lin.m, lin.c
        a11 = self.a11
        alpha = m[1:] + a11  # α_j, j = 0..H−2
        gamma = self._a0110 - a11 * m[:-1]  # γ_j, j = 0..H−2
        ab = self._ab
        ab[1, 1:H] = -1.0 - alpha  # column q ≥ 1: row q+1 = the equation of j = q−1
        ab[2, : H - 1] = alpha - gamma  # column q: row q+2 = the equation of j = q
        ab[3, : max(0, H - 2)] = gamma[1:]  # column q: row q+3 = the equation of j = q+1
        rhs = self._rhs
        theta1 = theta0 + Ts * omega0
        omega1 = m[0] * omega0 + self.a01 * i0 + c[0]
        rhs[0, 0] = theta1
        rhs[1, 0] = theta1 + Ts * omega1
        if H > 1:
            rhs[2:, 0] = Ts * (c[1:] - a11 * c[:-1])
            rhs[2, 0] -= gamma[0] * theta0
        theta, info = dtbtrs(ab, rhs, uplo="L", diag="U")
        if info != 0:
            raise np.linalg.LinAlgError(f"dtbtrs info {info}")
        return theta[:, 0], theta[:, 1:]

    def speeds(self, theta: np.ndarray) -> np.ndarray:
        """ω_1..ω_H of a predicted θ_1..θ_{H+1}: (θ_{j+1} − θ_j)/Ts."""
        return np.diff(theta, axis=0) / self.Ts

    def output_prediction(self, lin: Linearisation) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(f, G, θ_free, θ_sens): y over 1..H is f + G v (y = C x, C a combination of θ and ω)."""
        th, ths = self.predict(lin)
        ct, co = self.C[0], self.C[1]
        if co == 0.0:
            return ct * th[:-1], ct * ths[:-1], th, ths
        w, ws = self.speeds(th), self.speeds(ths)
        if ct == 0.0:
            return co * w, co * ws, th, ths
        return ct * th[:-1] + co * w, ct * ths[:-1] + co * ws, th, ths

    def condensed(self, lin: Linearisation):
        """(H_qp, g, f, G, θ_free, θ_sens) of ½ vᵀ H_qp v + gᵀ v (the cost up to a constant)."""
        f, G, wf, ws = self.output_prediction(lin)
        Hq = (2.0 * self.Q) * (G.T @ G)
        Hq.flat[:: self.n_moves + 1] += self.Rdiag  # the diagonal
        g = (2.0 * self.Q) * (G.T @ (f - lin.y_ref))
        return Hq, g, f, G, wf, ws

    def current_prediction(self, lin: Linearisation, th: np.ndarray, ths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(f_i, G_i): the predicted currents i_1..i_H = f_i + G_i v, from the predicted speeds (θ's differences)
        and the current's own row i_{j+1} = a10 ω_j + a11 i_j + β u_j, run forward for every column at once."""
        H = self.H
        w = np.empty((H, 1 + self.n_moves))  # ω_0..ω_{H−1}: the measured ω_0, then the prediction
        w[0, 0], w[0, 1:] = lin.x0[1], 0.0
        w[1:, 0] = self.speeds(th[:H])
        w[1:, 1:] = self.speeds(ths[:H])
        x = self.a10 * w
        x[:, 1:] += self.beta * self._u_sel
        y = np.empty_like(x)
        prev = np.zeros(1 + self.n_moves)
        prev[0] = lin.x0[2]  # i_0 in the free column
        a11 = self.a11
        for j in range(H):
            prev = a11 * prev + x[j]
            y[j] = prev
        return y[:, 0], y[:, 1:]

    def solve_fast(self, lin: Linearisation, warm=None):
        """(v, active state, ω_1..ω_H predicted) from the condensed QP; v None if the active set failed.

        With a current limit: the cost plus rho Σ_j max(0, |i_j| − limit)² (the MPC's soft constraint,
        :meth:`mpcsmc_cli.controllers.mpc.MPCCore._limit_current`), by re-solving the exact box QP with the
        violating samples' rows until their set repeats (:func:`~mpcsmc_cli.controllers.qp.solve_box_qp_soft`;
        None when it does not settle: CVXPY then)."""
        Hq, g, _f, _G, th, ths = self.condensed(lin)
        v, _, state = solve_box_qp(Hq, g, self.u_max, warm=warm)
        if v is None:
            return None, None, None
        if self.i_limit > 0:
            fi, Gi = self.current_prediction(lin, th, ths)
            v = solve_box_qp_soft(Hq, g, self.u_max, Gi, fi, self.i_limit, self.i_penalty, v, CURRENT_LIMIT_PASSES)
            if v is None:
                return None, None, None
            state = (v >= self.u_max) * 1.0 - (v <= -self.u_max)  # the active bounds, for the next warm start
        return v, state, self.speeds(th + ths @ v)

    # -- the source of truth -----------------------------------------------------------------
    def solve_cvxpy(self, lin: Linearisation):
        """(v, ω prediction, status) of the same QP written out in CVXPY and solved by Clarabel."""
        import cvxpy as cp

        H, Ts, p = self.H, self.Ts, self.p
        th = cp.Variable(H + 1)
        om = cp.Variable(H + 1)
        cu = cp.Variable(H + 1)
        v = cp.Variable(self.n_moves)
        # u_j = v_{b(j)} as a sparse selection
        import scipy.sparse as sp

        S = sp.csr_matrix((np.ones(H), (np.arange(H), self.block_of)), shape=(H, self.n_moves))
        u = S @ v
        x0 = lin.x0
        cons = [
            th[0] == x0[0], om[0] == x0[1], cu[0] == x0[2],
            th[1:] == th[:-1] + Ts * om[:-1],
            om[1:] == cp.multiply(lin.m, om[:-1]) + self.a01 * cu[:-1] + lin.c,
            cu[1:] == self.a10 * om[:-1] + self.a11 * cu[:-1] + self.beta * u,
            v <= self.u_max, v >= -self.u_max,
        ]
        C = self.C
        y = C[0] * th[1:] + C[1] * om[1:]
        cost = self.Q * cp.sum_squares(y - lin.y_ref) + self.R * cp.sum_squares(u)
        if self.i_limit > 0:  # the soft current limit: |i| <= limit + s, s >= 0, penalty rho Σ s²
            slack = cp.Variable(H, nonneg=True)
            cons += [cu[1:] <= self.i_limit + slack, cu[1:] >= -self.i_limit - slack]
            cost = cost + self.i_penalty * cp.sum_squares(slack)
        prob = cp.Problem(cp.Minimize(cost), cons)
        try:
            import warnings

            with warnings.catch_warnings():  # "Solution may be inaccurate" and the like: the status says it
                warnings.simplefilter("ignore", UserWarning)
                prob.solve(solver=cp.CLARABEL, **CLARABEL_TIGHT)
        except cp.error.SolverError:
            return None, None, "solver_error"
        if prob.status != cp.OPTIMAL or v.value is None:
            return None, None, str(prob.status or "no_solution")
        return np.array(v.value), np.array(om.value)[1:], prob.status


class NMPC:
    """The ``nmpc`` controller: u_k = v_0 of the plan (within ±u_max by the QP's box)."""

    name = "nmpc"

    def reset(self, scenario: Scenario, reference: ReferenceSamples) -> None:
        self.problem = NMPCProblem(scenario)
        self.H = self.problem.H
        self.Ts = scenario.simulation.Ts
        self.u_max = scenario.actuator.u_max
        self.iterations = scenario.nmpc.iterations
        self.use_cvxpy = scenario.nmpc.solver == "cvxpy"
        self.preview = scenario.nmpc.reference_preview == "on"
        self.y_ref = np.asarray(tracked_reference(reference), dtype=float)
        need = scenario.n_steps + self.H + 1
        if len(self.y_ref) < need:  # preview past the end: hold the last sample
            self.y_ref = np.concatenate([self.y_ref, np.full(need - len(self.y_ref), self.y_ref[-1])])
        self.t_grid = np.arange(len(self.y_ref)) * self.Ts
        self.observer = make_observer(scenario, scenario.nmpc.observer == "on")
        if self.observer is not None:
            self._phi = self.observer.regressor(self.t_grid)  # φ(t) on the grid, for the forecasts
        self.omega_plan: np.ndarray | None = None  # predicted ω_1..ω_H of the last plan
        self.u_prev: float | None = None
        self._warm = None
        self.active_set_fallbacks = 0
        self.fallbacks = 0
        self.failures: dict[str, int] = {}  # failed solves by the solver's status
        self._plan_u: np.ndarray | None = None
        self._plan_age = 0

    def preview_samples(self, scenario: Scenario) -> int:
        """Reference samples past the end it reads: its horizon, or mpc.Np if longer."""
        return max(scenario.mpc.Np, horizon_samples(scenario))

    def diagnostics(self, trajectory: dict, plant) -> dict:
        """Its solver statistics: active-set fallbacks and failed solves by the solver's status."""
        return {"solver_statistics": {"active_set_fallbacks": self.active_set_fallbacks,
                                      "failures": dict(self.failures)}}

    def linearisation_trajectory(self, omega_k: float) -> np.ndarray:
        """ω̄_0..ω̄_{H−1}: ω_k, then the last plan's prediction shifted by one sample (last held)."""
        wb = np.empty(self.H)
        wb[0] = omega_k
        if self.omega_plan is None:
            wb[1:] = omega_k
        else:
            wb[1:] = self.omega_plan[1:]
        return wb

    def plan(self, k: int, x, omega_bar: np.ndarray, d_hat: np.ndarray, iterations: int):
        """Moves v and the predicted ω after ``iterations`` re-linearisations (v None on failure)."""
        pr = self.problem
        if self.preview:
            y_ref = self.y_ref[k + 1 : k + 1 + self.H]
        else:  # the reference's future unknown: r_k held over the horizon
            y_ref = np.full(self.H, self.y_ref[k])
        v = wpred = None
        for _ in range(iterations):
            lin = pr.linearise(omega_bar, d_hat, x, y_ref)
            v = None
            if not self.use_cvxpy:
                v, state, wpred = pr.solve_fast(lin, warm=self._warm)
                if v is None:
                    self.active_set_fallbacks += 1
                    self._warm = None
                else:
                    self._warm = state if np.count_nonzero(state) else None
            if v is None:
                v, wpred, status = pr.solve_cvxpy(lin)
                if v is None:
                    self.failures[status] = self.failures.get(status, 0) + 1  # the reason, for solver_failures
                    return None, None
            omega_bar = np.concatenate([[x[1]], wpred[:-1]])
        return v, wpred

    def step(self, k: int, t: float, x) -> StepOutput:
        t0 = time.perf_counter()
        d_now = float("nan")
        if self.observer is not None:
            self.observer.update(t, x, self.u_prev)
            d_hat = self._phi[k : k + self.H] @ self.observer.c
            d_now = float(d_hat[0])
        else:
            d_hat = np.zeros(self.H)
        omega_bar = self.linearisation_trajectory(float(x[1]))
        iterations = FIRST_ITERATIONS if self.omega_plan is None else self.iterations
        v, wpred = self.plan(k, x, omega_bar, d_hat, iterations)
        fallback = v is None
        if v is not None:
            self.omega_plan = wpred
            self._plan_u = np.repeat(v, self.problem.lengths)
            self._plan_age = 0
            u = float(v[0])
        else:  # the previous plan, shifted; nothing left: the motor unpowered
            self.fallbacks += 1
            self._plan_age += 1
            if self._plan_u is not None and self._plan_age < len(self._plan_u):
                u = float(self._plan_u[self._plan_age])
            else:
                u = 0.0
            if self.omega_plan is not None:
                self.omega_plan = np.concatenate([self.omega_plan[1:], self.omega_plan[-1:]])
        u = saturate(u, self.u_max)
        self.u_prev = u
        return StepOutput(u=u, u_mpc=u, fallback=fallback, solve_s=time.perf_counter() - t0, d_hat=d_now)
