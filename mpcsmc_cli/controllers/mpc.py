"""The constrained linear MPC of the paper (paper-notes items 3-5).

At sample k, with the measured state x_k, the prediction model is
x_{j+1} = A_d x_j + B_d v_j + c, A_d = I + A(x_k) Ts, B_d = B Ts and
c = Ts (f(x_k, 0, 0) − A(x_k) x_k) (``linearization = "online"``; exact to
first order at x_k), or the paper's printed A without friction and c = 0
(``"constant"``). The moves are U = (u_k, …, u_{k+Nc−1}); v_j = u_{k+j} for
j < Nc and the last move is held to Np. The cost is

    Σ_{i=1..Np} (x̂_{k+i} − x_ref,k+i)ᵀ W (x̂_{k+i} − x_ref,k+i) + R Σ_{j<Nc} u_{k+j}²

with |u| ≤ u_max. ``tracking = "output"``: W weights θ only, by Q[0]
(x_ref = r). ``tracking = "state"``: W = diag(Q) and
x_ref = [r, ṙ, i_ref] with i_ref = (J r̈ + b ṙ + f_nl(ṙ))/K, the current the
model needs to follow r exactly when d = 0. The MPC does not know d.

Two solvers of the same problem (``mpc.solver``):

``cvxpy``  The source of truth: a DPP-parametrised CVXPY problem, compiled
           once and re-solved by Clarabel every sample.
``fast``   The same QP condensed to the moves with numpy (½ Uᵀ H U + gᵀ U),
           solved exactly: the unconstrained minimiser when it lies in the box
           (it then satisfies the KKT conditions), else a primal-dual
           active-set method whose KKT conditions are verified; if they are
           not met the CVXPY problem is solved instead.

A failed solve (status not optimal, or declared failed by the fault injection
``mpc.fail_every``) falls back to the previous plan shifted by one sample;
when that plan is used up, :class:`MPCController` applies the SMC law alone
and the hybrid applies its SMC part alone. Every fallback is counted.
"""

from __future__ import annotations

import time

import numpy as np
from scipy.linalg import solve_triangular

from mpcsmc_cli.controllers.base import StepOutput, saturate
from mpcsmc_cli.plant import euler_discretize, friction, input_matrix, linearize
from mpcsmc_cli.reference import ReferenceSamples
from mpcsmc_cli.scenario import MPCParams, PlantParams, Scenario

# ---------------------------------------------------------------------------
# The problem data
# ---------------------------------------------------------------------------


def reference_current(rd, rdd, p: PlantParams):
    """i_ref = (J r̈ + b ṙ + f_nl(ṙ))/K, for ``tracking = "state"``."""
    return (p.J * rdd + p.b * rd + friction(rd, p)) / p.K


def prediction_model(x, p: PlantParams, mpc: MPCParams, Ts: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A_d, B_d, c) of the prediction model at the measured state x."""
    online = mpc.linearization == "online"
    A, B, _, c0 = linearize(np.asarray(x, dtype=float), p, with_friction=online)
    Ad, Bd = euler_discretize(A, B, Ts)
    c = Ts * c0 if online else np.zeros(3)
    return Ad, Bd, c


def state_weights(mpc: MPCParams) -> np.ndarray:
    """Diagonal of W: (Q[0], 0, 0) for output tracking, Q for state tracking."""
    if mpc.tracking == "output":
        return np.array([mpc.Q[0], 0.0, 0.0])
    return np.array(mpc.Q, dtype=float)


def reference_targets(reference: ReferenceSamples, p: PlantParams) -> np.ndarray:
    """x_ref at every sample, shape (n, 3): [r, ṙ, i_ref]."""
    return np.column_stack([reference.r, reference.rd, reference_current(reference.rd, reference.rdd, p)])


def _move_index(Np: int, Nc: int) -> np.ndarray:
    """Index into [h_0..h_{Np-1}, 0, S_0..S_{Np-1}] giving G[i-1, j] (S_q = Σ_{m≤q} h_m)."""
    zero = Np
    idx = np.full((Np, Nc), zero, dtype=np.intp)
    for i in range(1, Np + 1):
        for j in range(Nc - 1):
            if i - 1 - j >= 0:
                idx[i - 1, j] = i - 1 - j
        if i >= Nc:
            idx[i - 1, Nc - 1] = Np + 1 + (i - Nc)
    return idx


class CondensedQP:
    """Builds ½ Uᵀ H U + gᵀ U of the MPC cost for given (A_d, B_d, c, x0, x_ref window).

    Everything that does not change between samples (indices, weights) is
    prepared once in the constructor.
    """

    def __init__(self, Np: int, Nc: int, weights: np.ndarray, R: float):
        self.Np, self.Nc = Np, Nc
        self.idx = _move_index(Np, Nc)
        self.w = np.asarray(weights, dtype=float)
        self.rows = np.flatnonzero(self.w > 0)  # only weighted state rows enter the cost
        self.wflat = np.tile(self.w[self.rows], Np)
        self.R2 = 2.0 * R * np.eye(Nc)
        self._P = np.empty((Np + 1, 3, 3))
        self._P[0] = np.eye(3)

    def powers(self, Ad: np.ndarray) -> np.ndarray:
        """A_d^0 .. A_d^Np by doubling (a few batched matmuls instead of Np)."""
        P = self._P
        n_total = self.Np + 1
        P[1] = Ad
        n, An = 2, Ad @ Ad
        while n < n_total:
            m = min(n, n_total - n)
            np.matmul(An, P[:m], out=P[n : n + m])
            n += m
            if n < n_total:
                An = An @ An
        return P

    def build(self, Ad, Bd, c, x0, xref) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return (H, g, G, F): predictions X = F + G U (rows of weighted states), cost data.

        xref : array (Np, 3), the targets x_ref at samples k+1..k+Np.
        """
        Np = self.Np
        P = self.powers(Ad)
        h = P[:Np] @ Bd[:, 0]  # Markov parameters A^m B_d, (Np, 3)
        table = np.concatenate([h, np.zeros((1, 3)), np.cumsum(h, axis=0)])
        G = table[self.idx]  # (Np, Nc, 3)
        F = P[1:] @ x0 + np.cumsum(P[:Np] @ c, axis=0)  # free response, (Np, 3)
        rows = self.rows
        Gw = G[:, :, rows].transpose(0, 2, 1).reshape(-1, self.Nc)  # (Np*len(rows), Nc)
        err = (F[:, rows] - xref[:, rows]).reshape(-1)
        WG = Gw * self.wflat[:, None]
        H = 2.0 * (Gw.T @ WG) + self.R2
        g = 2.0 * (WG.T @ err)
        return H, g, Gw, err


def solve_box_qp(H: np.ndarray, g: np.ndarray, lb: float, ub: float, max_iter: int = 50, tol: float = 1e-9):
    """Exact minimiser of ½ xᵀ H x + gᵀ x subject to lb ≤ x ≤ ub (H positive definite).

    The unconstrained minimiser when it is inside the box; otherwise the
    primal-dual active-set method (Hintermüller, Ito & Kunisch 2002), whose
    result is accepted only if it satisfies the KKT conditions.

    Returns
    -------
    x : ndarray or None
        None when the method did not reach a KKT point within ``max_iter``.
    iterations : int
    """
    L = np.linalg.cholesky(H)
    x = _chol_solve(L, -g)
    if x.min() >= lb and x.max() <= ub:
        return x, 0
    n = len(g)
    lam = np.zeros(n)  # H x + g + lam = 0: lam > 0 at the upper bound, < 0 at the lower
    upper_prev = lower_prev = None
    scale = float(np.max(np.diag(H)))
    for it in range(1, max_iter + 1):
        upper = lam + scale * (x - ub) > 0
        lower = lam + scale * (x - lb) < 0
        if upper_prev is not None and np.array_equal(upper, upper_prev) and np.array_equal(lower, lower_prev):
            break
        upper_prev, lower_prev = upper, lower
        free = ~(upper | lower)
        x = np.where(upper, ub, np.where(lower, lb, 0.0))
        if free.any():
            Hf = H[np.ix_(free, free)]
            rhs = -g[free] - H[np.ix_(free, ~free)] @ x[~free]
            x[free] = np.linalg.solve(Hf, rhs)
        lam = -(H @ x + g)
        lam[free] = 0.0
    grad = H @ x + g
    gtol = tol * max(1.0, float(np.abs(g).max()))
    feasible = x.min() >= lb - 1e-12 and x.max() <= ub + 1e-12
    at_ub = x >= ub - 1e-12
    at_lb = x <= lb + 1e-12
    inside = ~(at_ub | at_lb)
    kkt = (
        feasible
        and np.all(np.abs(grad[inside]) <= gtol)
        and np.all(grad[at_ub] <= gtol)
        and np.all(grad[at_lb] >= -gtol)
    )
    return (np.clip(x, lb, ub) if kkt else None), it


def _chol_solve(L: np.ndarray, b: np.ndarray) -> np.ndarray:
    y = solve_triangular(L, b, lower=True, check_finite=False)
    return solve_triangular(L.T, y, lower=False, check_finite=False)


class CvxpyMPC:
    """The MPC as a DPP-parametrised CVXPY problem solved by Clarabel (the source of truth)."""

    def __init__(self, Np: int, Nc: int, weights, R: float, Bd: np.ndarray, u_max: float):
        import cvxpy as cp

        self.Np, self.Nc = Np, Nc
        w = np.asarray(weights, dtype=float)
        self.rows = [j for j in range(3) if w[j] > 0]
        self.U = cp.Variable(Nc, name="U")
        self.X = cp.Variable((3, Np + 1), name="X")
        self.Ad = cp.Parameter((3, 3), name="A_d")
        self.c = cp.Parameter(3, name="c")
        self.x0 = cp.Parameter(3, name="x0")
        self.ref = cp.Parameter((len(self.rows), Np), name="x_ref")
        b = np.asarray(Bd, dtype=float)[:, 0]
        cons = [self.X[:, 0] == self.x0]
        for i in range(Np):
            v = self.U[min(i, Nc - 1)]
            cons.append(self.X[:, i + 1] == self.Ad @ self.X[:, i] + b * v + self.c)
        cons += [self.U <= u_max, self.U >= -u_max]
        cost = R * cp.sum_squares(self.U)
        for n, j in enumerate(self.rows):
            cost = cost + w[j] * cp.sum_squares(self.X[j, 1:] - self.ref[n])
        self.problem = cp.Problem(cp.Minimize(cost), cons)
        assert self.problem.is_dpp()

    def solve(self, Ad, c, x0, xref) -> tuple[np.ndarray | None, str]:
        """Moves U and the solver status (U is None unless the status is optimal)."""
        import cvxpy as cp

        self.Ad.value = np.asarray(Ad)
        self.c.value = np.asarray(c)
        self.x0.value = np.asarray(x0, dtype=float)
        self.ref.value = np.asarray(xref)[:, self.rows].T
        try:
            self.problem.solve(solver=cp.CLARABEL)
        except cp.error.SolverError:
            return None, "solver_error"
        status = self.problem.status
        if status != cp.OPTIMAL or self.U.value is None:
            return None, str(status)
        return np.array(self.U.value), status


class MPCCore:
    """Solves the MPC at each sample and handles failures; shared by ``mpc`` and ``hybrid``."""

    def __init__(self, scenario: Scenario, reference: ReferenceSamples):
        m = scenario.mpc
        self.m = m
        self.p = scenario.plant
        self.Ts = scenario.simulation.Ts
        self.u_max = scenario.actuator.u_max
        self.targets = reference_targets(reference, self.p)
        self.weights = state_weights(m)
        self.Bd = input_matrix(self.p) * self.Ts
        self.qp = CondensedQP(m.Np, m.Nc, self.weights, m.R)
        self._cvx: CvxpyMPC | None = None
        if m.solver == "cvxpy":
            self._cvx = self.cvxpy_problem()
        self._online = m.linearization == "online"
        if not self._online:
            self._Ad_const, _, self._c_const = prediction_model(np.zeros(3), self.p, m, self.Ts)
        self.plan: np.ndarray | None = None
        self.plan_age = 0
        self.solves = 0
        self.fallbacks = 0
        self.active_set_fallbacks = 0

    def cvxpy_problem(self) -> CvxpyMPC:
        if self._cvx is None:
            self._cvx = CvxpyMPC(self.m.Np, self.m.Nc, self.weights, self.m.R, self.Bd, self.u_max)
        return self._cvx

    def model(self, x) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._online:
            return prediction_model(x, self.p, self.m, self.Ts)
        return self._Ad_const, self.Bd, self._c_const

    def solve_moves(self, k: int, x) -> np.ndarray | None:
        """The optimal moves U at sample k (None if the solve failed)."""
        x0 = np.array(x, dtype=float)
        Ad, Bd, c = self.model(x0)
        xref = self.targets[k + 1 : k + 1 + self.m.Np]
        if self.m.solver == "cvxpy":
            U, _status = self._cvx.solve(Ad, c, x0, xref)
            return U
        H, g, _, _ = self.qp.build(Ad, Bd, c, x0, xref)
        U, _ = solve_box_qp(H, g, -self.u_max, self.u_max)
        if U is None:
            self.active_set_fallbacks += 1
            U, _status = self.cvxpy_problem().solve(Ad, c, x0, xref)
        return U

    def step(self, k: int, x) -> tuple[float | None, bool, float]:
        """(u_mpc or None when no plan is left, fallback used, wall time in s)."""
        t0 = time.perf_counter()
        self.solves += 1
        injected = self.m.fail_every > 0 and self.solves % self.m.fail_every == 0
        U = None if injected else self.solve_moves(k, x)
        elapsed = time.perf_counter() - t0
        if U is not None:
            self.plan, self.plan_age = U, 0
            return float(U[0]), False, elapsed
        self.fallbacks += 1
        if self.plan is not None and self.plan_age + 1 < len(self.plan):
            self.plan_age += 1
            return float(self.plan[self.plan_age]), True, elapsed
        self.plan = None
        return None, True, elapsed


class MPCController:
    """MPC alone: u = u_MPC (within the box by construction)."""

    name = "mpc"

    def reset(self, scenario: Scenario, reference: ReferenceSamples) -> None:
        from mpcsmc_cli.controllers.smc import AdaptiveSMC

        self.core = MPCCore(scenario, reference)
        self.u_max = scenario.actuator.u_max
        self.backup = AdaptiveSMC()  # applied only when the MPC has no plan left
        self.backup.reset(scenario, reference)

    def step(self, k: int, t: float, x) -> StepOutput:
        u_mpc, fallback, elapsed = self.core.step(k, x)
        if u_mpc is None:
            u_smc, s, gain = self.backup.control(k, x)
            return StepOutput(u=saturate(u_smc, self.u_max), u_smc=u_smc, s=s, k=gain, fallback=True, solve_s=elapsed)
        return StepOutput(u=saturate(u_mpc, self.u_max), u_mpc=u_mpc, fallback=fallback, solve_s=elapsed)
