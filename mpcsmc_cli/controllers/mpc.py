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
model needs to follow r exactly when d = 0. The MPC does not know d, unless
``mpc.observer = "on"``: then the [observer]'s current estimate d̂_k is added
to the affine term (Ts d̂_k/J in the speed row) and held over the horizon (the
cost's i_ref stays the d = 0 current); off by default, as the paper.

Speed mode (``reference.quantity = "speed"``, :mod:`mpcsmc_cli.tracking`):
output tracking weights ω alone by Q[1] (x_ref = r); state tracking weights
(ω, i) by (Q[1], Q[2]) against [r, i_ref], i_ref = (J ṙ + b r + f_nl(r))/K,
and leaves θ unweighted (it is not regulated). The cost still penalises u²,
not u − u_ref, and has no integral action, so a speed held against the viscous
friction (u_ss = (bR + K²)/K · r on the linear motor) settles short of r: the
moves barely change ω within a short horizon, so R u² competes with a small
tracking gradient. Keep R small against Q: on ``ctms-speed`` (Np = 20 at
Ts = 1 ms) R = 1e-6 leaves 5e-7 rad/s of a 1 rad/s step, the paper's R = 0.1
leaves 0.7 rad/s.

Two solvers of the same problem (``mpc.solver``):

``cvxpy``  The source of truth: a DPP-parametrised CVXPY problem, compiled
           once and re-solved by Clarabel every sample.
``fast``   The same QP condensed to the moves with numpy (½ Uᵀ H U + gᵀ U),
           solved exactly: the unconstrained minimiser when it lies in the box
           (it then satisfies the KKT conditions), else a primal-dual
           active-set method whose KKT conditions are verified; if they are
           not met the CVXPY problem is solved instead. By default the very
           same arithmetic runs in C (:mod:`.mpc_c`, :class:`CSolve`; a batch
           of runs in one C call a sample, :class:`CBatch`), bit-identical to
           numpy, which is the fallback without a C compiler (a batch's cores
           then solve one after another, each exactly as its single run).
           Every run is thus the numpy single run's to the bit, with or
           without a compiler, alone or in a batch of any size.

A failed solve (status not optimal, or declared failed by the fault injection
``mpc.fail_every``) falls back to the previous plan shifted by one sample;
when that plan is used up, :class:`MPCController` applies the SMC law alone
and the hybrid applies its SMC part alone. Every fallback is counted.
"""

from __future__ import annotations

import copy
import ctypes
import math
import time

import numpy as np

from mpcsmc_cli import tracking
from mpcsmc_cli.controllers.base import NAN, StepOutput, batch_ops, step_output
from mpcsmc_cli.controllers.qp import _primal_active_set, solve_box_qp  # noqa: F401 (home: qp.py)
from mpcsmc_cli.controllers.qp import solve_box_qp_soft
from mpcsmc_cli.controllers.qp import prepare as prepare_qp
from mpcsmc_cli.plant import discrete_model
from mpcsmc_cli.reference import ReferenceSamples
from mpcsmc_cli.scenario import MPCParams, PlantParams, Scenario

# ---------------------------------------------------------------------------
# The problem data
# ---------------------------------------------------------------------------


def reference_current(rd, rdd, p: PlantParams):
    """i_ref = (J r̈ + b ṙ + f_nl(ṙ))/K, for ``tracking = "state"`` of the position."""
    return tracking.reference_current(None, rd, rdd, p, "position")


def prediction_model(x, p: PlantParams, mpc: MPCParams, Ts: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A_d, B_d, c) of the prediction model at the measured state x
    (:meth:`mpcsmc_cli.plant.EulerModel.prediction`)."""
    return discrete_model(p, Ts).prediction(x, mpc.linearization == "online")


def state_weights(mpc: MPCParams, quantity: str = "position") -> np.ndarray:
    """Diagonal of W (:func:`mpcsmc_cli.tracking.state_weights`): (Q[0], 0, 0) for output
    tracking of θ, Q for state tracking; in speed mode (0, Q[1], 0) and (0, Q[1], Q[2])."""
    return tracking.state_weights(mpc, quantity)


def reference_targets(reference: ReferenceSamples, p: PlantParams, quantity: str = "position") -> np.ndarray:
    """x_ref at every sample, shape (n, 3): [r, ṙ, i_ref] (speed: [0, r, i_ref])."""
    return tracking.state_targets(reference, p, quantity)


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

    def predictions(self, Ad, Bd, c, x0) -> tuple[np.ndarray, np.ndarray]:
        """(G, F): every state's predictions x_{k+1..k+Np} = F + G U, shapes (Np, Nc, 3) and (Np, 3)."""
        Np = self.Np
        P = self.powers(Ad)
        h = P[:Np] @ Bd[:, 0]  # Markov parameters A^m B_d, (Np, 3)
        table = np.concatenate([h, np.zeros((1, 3)), np.cumsum(h, axis=0)])
        G = table[self.idx]  # (Np, Nc, 3)
        F = P[1:] @ x0 + np.cumsum(P[:Np] @ c, axis=0)  # free response, (Np, 3)
        return G, F

    def build(self, Ad, Bd, c, x0, xref) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Return (H, g, G, F): predictions X = F + G U (rows of weighted states), cost data.

        xref : array (Np, 3), the targets x_ref at samples k+1..k+Np.
        """
        G, F = self.predictions(Ad, Bd, c, x0)
        rows = self.rows
        Gw = G[:, :, rows].transpose(0, 2, 1).reshape(-1, self.Nc)  # (Np*len(rows), Nc)
        err = (F[:, rows] - xref[:, rows]).reshape(-1)
        WG = Gw * self.wflat[:, None]
        H = 2.0 * (Gw.T @ WG) + self.R2
        g = 2.0 * (WG.T @ err)
        return H, g, Gw, err


class FastCondensedQP:
    """The same ½ Uᵀ H U + gᵀ U as :class:`CondensedQP`, built from scalars for this plant.

    It uses the motor's structure: θ_{m+1} = θ_m + Ts ω_m, and (ω, i) evolve by
    the 2×2 block M of A_d, whose powers follow from Cayley-Hamilton as
    M^m = a_m M + b_m I with a_{m+1} = tr(M) a_m + b_m, b_{m+1} = −det(M) a_m
    (a_0 = 0, b_0 = 1). Every prediction quantity (free response, Markov
    parameters A_d^m B_d and their partial sums) is then a fixed linear
    combination of the sequences 1, a, b and their first and second partial
    sums, so one small matrix product and two gathers give G and the free
    response. Only M[0,0] (the damping, through the friction slope) and the
    affine term c = (0, c1, 0) change between samples. Tests check it against
    the generic :class:`CondensedQP` at many states.
    """

    # basis rows: 0: 1, 1: a, 2: b, 3: A1, 4: B1, 5: A2, 6: B2 (A1_i = Σ_{m<i} a_m, A2_i = Σ_{m<i} A1_m)
    def __init__(self, scenario: Scenario):
        p, m, Ts = scenario.model_plant, scenario.mpc, scenario.simulation.Ts
        Np, Nc = m.Np, m.Nc
        self.Np, self.Nc, self.Ts = Np, Nc, Ts
        self.p = p
        self.online = m.linearization == "online"
        self.model = model = discrete_model(p, Ts)  # the (ω, i) block M of A_d and B_d's Ts/L
        self.m01, self.m10, self.m11 = model.a01, model.a10, model.a11
        beta = model.beta
        w = state_weights(m, scenario.reference.quantity)
        rows = np.flatnonzero(w > 0)
        self.rows = rows
        # The cost is |√(2W) (F + G U − x_ref)|² / 2 + R |U|²: the rows of Z are scaled
        # by √(2 w) so that G and F come out weighted and H = GᵀG + 2R I, g = Gᵀ(F − x_ref).
        self.scale = np.sqrt(2.0 * w)
        self.R2 = 2.0 * m.R * np.eye(Nc)
        self.ncol = Np + 3  # columns i = 0..Np+1 and a final zero column
        self._basis = np.zeros((7, self.ncol))
        self._basis[0, : Np + 2] = 1.0
        # Z = coef @ basis has rows 0-2: free θ, ω, i at column i; 3-5: h_θ, h_ω, h_i at
        # column m (h_m = A_d^m B_d); 6-8: S_θ, S_ω, S_i with S_q = Σ_{m≤q} h_m at column q+1.
        C = np.zeros((9, 7))
        bm01, bm11 = beta * self.m01, beta * self.m11
        C[3, 3] = Ts * bm01
        C[4, 1] = bm01
        C[5, 1], C[5, 2] = bm11, beta
        C[6, 5] = Ts * bm01
        C[7, 3] = bm01
        C[8, 3], C[8, 4] = bm11, beta
        C[3:6] *= self.scale[:, None]
        C[6:9] *= self.scale[:, None]
        self._coef = C
        zero = self.ncol - 1
        idx = _move_index(Np, Nc)  # into [h_0..h_{Np-1}, 0, S_0..S_{Np-1}]
        flat_G, flat_F = [], []
        for c in rows:
            col = np.where(idx < Np, idx, np.where(idx == Np, zero, idx - Np))  # S_q at column q+1
            row = np.where(idx < Np, 3 + c, np.where(idx == Np, 0, 6 + c))
            flat_G.append(row * self.ncol + col)
            flat_F.append(c * self.ncol + np.arange(1, Np + 1))
        # no weighted row (Q = 0): G and F are empty and the cost is R Σ u² alone
        self.flat_G = np.concatenate(flat_G) if flat_G else np.zeros(0, dtype=np.intp)
        self.flat_F = np.concatenate(flat_F) if flat_F else np.zeros(0, dtype=np.intp)

    def scaled_targets(self, targets: np.ndarray) -> np.ndarray:
        """√(2w)-scaled targets of the weighted rows, shape (len(rows), n), for :meth:`build`."""
        return np.ascontiguousarray((targets * self.scale)[:, self.rows].T)

    def _speed_row(self, omega0, tanh):
        """(m00, c1) of the prediction model at speed ω0 (float, or an array of runs): 1 + Ts A(x0)[1, 1]
        and the affine term Ts (f(x0, 0, 0) − A(x0) x0)[1] (online linearisation), or the constant model's
        (:meth:`~mpcsmc_cli.plant.EulerModel.speed_row`)."""
        return self.model.speed_row(omega0, tanh, self.online)

    def _partial_sums(self, B) -> None:
        """Rows 3-6 of the basis B (shape (7, ncol)): the first and second partial sums of a and b
        (rows 1-2), in place."""
        Np = self.Np
        np.add.accumulate(B[1:3, : Np + 1], axis=1, out=B[3:5, 1 : Np + 2])
        np.add.accumulate(B[3:5, : Np + 1], axis=1, out=B[5:7, 1 : Np + 2])

    #: The basis rows each channel's free response is made of (θ: the constant row 0, A1, B1, A2, B2;
    #: ω: a, b, A1, B1; i: a, b, A1): where :meth:`_free_coefficients` has no zero.
    FREE_TERMS = ((0, 3, 4, 5, 6), (1, 2, 3, 4), (1, 2, 3))

    def _free_coefficients(self, theta0, omega0, i0, m00, c1):
        """The √(2w)-scaled coefficients of the 7 basis rows in the free response of θ, ω and i at the
        measured state (three rows of 7; floats, or arrays of runs): the only ones that depend on it."""
        mv0, mv1 = m00 * omega0 + self.m01 * i0, self.m10 * omega0 + self.m11 * i0  # (M x0)[0], (M x0)[1]
        mc0 = m00 * c1
        st, so, si = self.scale
        Ts = self.Ts
        return (
            (st * theta0, 0.0, 0.0, st * Ts * mv0, st * Ts * omega0, st * Ts * mc0, st * Ts * c1),
            (0.0, so * mv0, so * omega0, so * mc0, so * c1, 0.0, 0.0),
            (0.0, si * mv1, si * i0, si * self.m10 * c1, 0.0, 0.0, 0.0),
        )

    def build(self, x0, scaled_xref, c1_extra: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(H, g) at the measured state x0 = (θ, ω, i).

        scaled_xref : array (len(rows), Np), the columns k+1..k+Np of :meth:`scaled_targets`.
        c1_extra : float
            Added to the affine term of the speed row (Ts d̂/J: a disturbance estimate held over Np).
        """
        Np = self.Np
        theta0, omega0, i0 = x0
        m00, c1 = self._speed_row(omega0, math.tanh)
        if c1_extra:
            c1 = c1 + c1_extra
        m01, m10, m11 = self.m01, self.m10, self.m11
        tr = m00 + m11
        det = m00 * m11 - m01 * m10
        a = [0.0] * (Np + 2)
        b = [0.0] * (Np + 2)
        b[0] = 1.0
        am, bm = 0.0, 1.0
        for j in range(1, Np + 2):
            am, bm = tr * am + bm, -det * am
            a[j] = am
            b[j] = bm
        B = self._basis
        B[1:3, : Np + 2] = (a, b)
        self._partial_sums(B)
        self._coef[0:3] = self._free_coefficients(theta0, omega0, i0, m00, c1)
        Z = (self._coef @ B).ravel()
        G = Z[self.flat_G].reshape(-1, self.Nc)
        err = Z[self.flat_F] - scaled_xref.ravel()
        H = G.T @ G
        H += self.R2
        return H, G.T @ err


CLARABEL_TIGHT = {"tol_gap_abs": 1e-12, "tol_gap_rel": 1e-12, "tol_feas": 1e-12, "tol_ktratio": 1e-10}
"""Clarabel tolerances of the CVXPY solve. With Clarabel's defaults (1e-8) the
moves differ from the exact optimum by up to several mV here (late moves barely
change the cost, so the Hessian is ill-conditioned), and the closed loop
amplifies that; at 1e-12 they agree with the exact solve to about 1e-7 V."""


CURRENT_PENALTY_RATIO = 1e4
"""The soft current limit's penalty rho [1/A²] over the cost's largest weight: rho = 1e4 max(max W, R)
(:func:`current_penalty`). A sample whose predicted |î| exceeds the limit by v costs rho v²: at the
paper's weights (Q = 100) a violation of 0.01 A costs as much as a 0.1 rad error over one sample."""

CURRENT_LIMIT_PASSES = 30
"""Most penalty passes of :meth:`MPCCore._limit_current` before the CVXPY problem is solved instead."""


def current_penalty(m: MPCParams, weights) -> float:
    """rho of the soft current limit: :data:`CURRENT_PENALTY_RATIO` times the largest of the cost's weights."""
    return CURRENT_PENALTY_RATIO * max(float(np.max(weights)), float(m.R))


class CvxpyMPC:
    """The MPC as a DPP-parametrised CVXPY problem solved by Clarabel (the source of truth)."""

    def __init__(self, Np: int, Nc: int, weights, R: float, Bd: np.ndarray, u_max: float,
                 current_limit: float = 0.0, current_penalty: float = 0.0):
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
        # the cost divided by its largest weight: the same minimiser, but Clarabel's absolute
        # tolerances stay meaningful (with Q = [1e8, 0, 0] every solve failed unscaled)
        scale = max(float(R), float(w.max()))
        cost = (R / scale) * cp.sum_squares(self.U)
        for n, j in enumerate(self.rows):
            cost = cost + (w[j] / scale) * cp.sum_squares(self.X[j, 1:] - self.ref[n])
        if current_limit > 0:  # the soft current limit: |î| <= limit + s, s >= 0, penalty rho Σ s²
            slack = cp.Variable(Np, name="current_slack", nonneg=True)
            cons += [self.X[2, 1:] <= current_limit + slack, self.X[2, 1:] >= -current_limit - slack]
            cost = cost + (current_penalty / scale) * cp.sum_squares(slack)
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
            self.problem.solve(solver=cp.CLARABEL, **CLARABEL_TIGHT)
        except cp.error.SolverError:
            return None, "solver_error"
        status = self.problem.status
        if status != cp.OPTIMAL or self.U.value is None:
            return None, str(status)
        return np.array(self.U.value), status


class CSolve:
    """One core's handle on the C solve of :mod:`.mpc_c` (:meth:`MPCCore.solve_moves`' first branch).

    The problem data and work arrays (a :class:`.mpc_c.CProblem`) are shared by the cores of a batch
    (they solve one after another); each core has its own warm start (``warm``: the active bounds, then a
    flag, nonzero when they are used) and moves buffer.
    """

    def __init__(self, problem, Nc: int):
        from mpcsmc_cli.controllers.mpc_c import ARGS, SAMPLE

        self.problem = problem
        self.klast = problem.targets.shape[1] - 1 - problem.Np  # the last k whose window lies in the targets
        self.warm = np.zeros(Nc + 1)
        self.U = np.zeros(Nc)
        # the call's argument block: the sample's (θ, ω, i, c1, k) packed into it, one pointer passed
        self.args = bytearray(ARGS.size)
        ARGS.pack_into(self.args, 0, 0.0, 0.0, 0.0, 0.0, 0, problem.ptr, self.warm.ctypes.data, self.U.ctypes.data)
        self.args_ptr = ctypes.addressof((ctypes.c_char * ARGS.size).from_buffer(self.args))
        self.pack, self.call = SAMPLE.pack_into, problem.be.step_args

    @staticmethod
    def make(core: MPCCore) -> CSolve | None:
        """The C solve for this core's QP, or None (no compiler, another BLAS, or the self-check failed)."""
        from mpcsmc_cli.controllers import mpc_c

        be = mpc_c.backend()
        if be is None:
            return None
        problem = mpc_c.CProblem(be, core.qp, core.u_max, core.scaled_targets, core.qp_max_iter, core.qp_max_primal)
        if not mpc_c.self_check(problem, core.qp, core.u_max, core.scaled_targets, core.qp_max_iter,
                                core.qp_max_primal, mpc_c.check_samples(core.qp, core.scaled_targets, core.u_max)):
            return None
        return CSolve(problem, core.m.Nc)

    def use_warm(self, warm: np.ndarray) -> None:
        """Keep the warm start in ``warm`` (Nc + 1 floats, e.g. a row of a :class:`CBatch`'s array) from now on."""
        from mpcsmc_cli.controllers.mpc_c import ARGS

        warm[:] = self.warm
        self.warm = warm
        ARGS.pack_into(self.args, 0, 0.0, 0.0, 0.0, 0.0, 0, self.problem.ptr, warm.ctypes.data, self.U.ctypes.data)


class MPCCore:
    """Solves the MPC at each sample and handles failures; shared by ``mpc`` and ``hybrid``.

    ``like``: a core of the same scenario and reference (a batch's first) whose problem data
    (targets, weights, the condensed QP, the C problem) this one shares, read only, instead of
    making its own.
    """

    #: The box-QP solve's iteration bounds on the numpy path (:func:`~.qp.solve_box_qp`'s ``max_iter`` and
    #: ``primal_max_iter``) and what a failed solve does: CVXPY (the product), or, False, fail the sample
    #: (the previous plan, then the SMC: what the exported C does, ``mpcsmc export --qp-max-iter``).
    qp_max_iter = 8
    qp_max_primal = 200
    qp_failure_to_cvxpy = True

    def __init__(self, scenario: Scenario, reference: ReferenceSamples, like: MPCCore | None = None):
        self._c = None
        m = scenario.mpc
        self.m = m
        self.p = scenario.model_plant
        self.Ts = scenario.simulation.Ts
        self.u_max = scenario.actuator.u_max
        if like is not None:
            self.targets, self.weights, self.Bd = like.targets, like.weights, like.Bd
            self.qp, self.scaled_targets = like.qp, like.scaled_targets
        else:
            quantity = scenario.reference.quantity
            self.targets = reference_targets(reference, self.p, quantity)
            self.weights = state_weights(m, quantity)
            self.qp = FastCondensedQP(scenario)
            self.Bd = self.qp.model.input_column()
            self.scaled_targets = self.qp.scaled_targets(self.targets)
        self._warm: np.ndarray | None = None
        #: the soft current limit of ``implementation.current_limit`` (0: none) and its penalty
        self.i_limit = scenario.implementation.current_limit
        self.i_penalty = current_penalty(m, self.weights) if self.i_limit > 0 else 0.0
        if self.i_limit > 0:
            self._cqp = CondensedQP(m.Np, m.Nc, np.ones(3), m.R)  # its predictions give the current rows
        #: the C solve of :mod:`.mpc_c` (the numpy path's arithmetic to the bit) when available, else None
        self._c: CSolve | None = None
        if m.solver == "fast" and self.i_limit == 0:  # the C solve has no current limit: numpy then
            import mpcsmc_cli.controllers.compiled as compiled

            if like is not None:  # a batch's cores share the first one's problem
                self._c = CSolve(like._c.problem, self.m.Nc) if like._c is not None else None
            elif compiled.use_c():
                self._c = CSolve.make(self)
            prepare_qp()  # LAPACK bound now, not by the first solve inside the timed loop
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
        from mpcsmc_cli.controllers.observer import make_observer

        self.observer = make_observer(scenario, m.observer == "on")
        self.d_hat = float("nan")  # the estimate used at this sample (NaN without an observer)
        self._c1_extra = 0.0
        #: failed solves by solver status (``injected`` for mpc.fail_every)
        self.failures: dict[str, int] = {}

    def observe(self, t: float, x, u_prev: float | None) -> None:
        """Update the disturbance observer (when on) with the measured x and the last applied u."""
        if self.observer is None:
            return
        self.observer.update(t, x, u_prev)
        self.d_hat = self.observer.estimate(t)
        self._c1_extra = self.qp.model.disturbance_term(self.d_hat)

    def cvxpy_problem(self) -> CvxpyMPC:
        if self._cvx is None:
            self._cvx = CvxpyMPC(self.m.Np, self.m.Nc, self.weights, self.m.R, self.Bd, self.u_max,
                                 self.i_limit, self.i_penalty)
        return self._cvx

    def model(self, x) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self._online:
            return prediction_model(x, self.p, self.m, self.Ts)
        return self._Ad_const, self.Bd, self._c_const

    def _with_d(self, c: np.ndarray) -> np.ndarray:
        """The affine term with the held disturbance estimate in the speed row (c itself without one)."""
        if not self._c1_extra:
            return c
        c = np.array(c, dtype=float)
        c[1] += self._c1_extra
        return c

    @property
    def _warm(self) -> np.ndarray | None:
        """The next solve's warm start (the previous sample's active bounds, shifted), None for none."""
        c = self._c
        if c is None:
            return self._warm_np
        return c.warm[:-1].copy() if c.warm[-1] != 0.0 else None

    @_warm.setter
    def _warm(self, value: np.ndarray | None) -> None:
        c = self._c
        if c is None:
            self._warm_np = value
        elif value is None:
            c.warm[-1] = 0.0
        else:
            c.warm[:-1] = value
            c.warm[-1] = 1.0

    def backend(self) -> str:
        """Which solve this core runs: ``"c"`` (:mod:`.mpc_c`), ``"numpy"`` (the same moves to the bit)
        or ``"cvxpy"``."""
        if self.m.solver == "cvxpy":
            return "cvxpy"
        return "c" if self._c is not None else "numpy"

    def solve_moves(self, k: int, x) -> np.ndarray | None:
        """The optimal moves U at sample k (None if the solve failed)."""
        c = self._c
        if c is not None and k <= c.klast:  # the C solve: the numpy path's arithmetic below, to the bit
            theta, omega, current = x
            c.pack(c.args, 0, theta, omega, current, self._c1_extra, k)
            status = c.call(c.args_ptr)
            if status == 1:
                return c.U.copy()
            return self._c_unsolved(k, x)
        if self.m.solver == "cvxpy":
            x0 = np.array(x, dtype=float)
            Ad, Bd, c = self.model(x0)
            U, status = self._cvx.solve(Ad, self._with_d(c), x0, self.targets[k + 1 : k + 1 + self.m.Np])
            if U is None:
                self.failures[status] = self.failures.get(status, 0) + 1
            return U
        H, g = self.qp.build(x, self.scaled_targets[:, k + 1 : k + 1 + self.m.Np], self._c1_extra)
        # warm start: the previous sample's active bounds, shifted by one move
        U, _, state = solve_box_qp(H, g, self.u_max, max_iter=self.qp_max_iter, warm=self._warm,
                                   primal_max_iter=self.qp_max_primal)
        if U is None:
            self._warm = None
            return self._cvxpy_fallback(k, x) if self.qp_failure_to_cvxpy else None
        if self.i_limit > 0:
            U = self._limit_current(x, H, g, U)
            if U is None:  # the penalty passes did not settle: the CVXPY problem with its slack
                return self._cvxpy_fallback(k, x) if self.qp_failure_to_cvxpy else None
        if np.count_nonzero(state):
            warm = np.empty_like(state)
            warm[:-1] = state[1:]
            warm[-1] = state[-1]
            self._warm = warm
        else:
            self._warm = None
        return U

    def _c_unsolved(self, k: int, x) -> np.ndarray | None:
        """:meth:`solve_moves` after a C solve that failed (a singular solve, or no end of the primal
        active-set method): what the numpy path does then."""
        return self._cvxpy_fallback(k, x) if self.qp_failure_to_cvxpy else None

    def current_rows(self, x) -> tuple[np.ndarray, np.ndarray]:
        """(G_i, F_i): the predicted currents î_{k+1..k+Np} = F_i + G_i U of the prediction model at x
        (with the held disturbance estimate), shapes (Np, Nc) and (Np,)."""
        x0 = np.array(x, dtype=float)
        Ad, Bd, c = self.model(x0)
        G, F = self._cqp.predictions(Ad, Bd, self._with_d(c), x0)
        return G[:, :, 2], F[:, 2]

    def _limit_current(self, x, H, g, U) -> np.ndarray | None:
        """The minimiser of the cost plus rho Σ_j max(0, |î_j| − limit)² over the box, from the box QP's U
        (:func:`~mpcsmc_cli.controllers.qp.solve_box_qp_soft`: exact box-QP solves on the violating predicted
        samples, damped, until the violating set repeats; the problem the CVXPY reference states with a
        slack). None when it does not settle within :data:`CURRENT_LIMIT_PASSES` passes (the caller then
        solves the CVXPY problem)."""
        Gi, Fi = self.current_rows(x)
        return solve_box_qp_soft(H, g, self.u_max, Gi, Fi, self.i_limit, self.i_penalty, U, CURRENT_LIMIT_PASSES)

    def _cvxpy_fallback(self, k: int, x) -> np.ndarray | None:
        """The CVXPY solve at sample k when the exact box-QP solver failed (an active-set fallback)."""
        self.active_set_fallbacks += 1
        x0 = np.array(x, dtype=float)
        Ad, Bd, c = self.model(x0)
        U, status = self.cvxpy_problem().solve(Ad, self._with_d(c), x0, self.targets[k + 1 : k + 1 + self.m.Np])
        if U is None:
            self.failures[status] = self.failures.get(status, 0) + 1
        return U

    def solver_statistics(self) -> dict:
        """Active-set fallbacks and failed solves by status, for ``diagnostics``."""
        return {"active_set_fallbacks": self.active_set_fallbacks, "failures": dict(self.failures),
                "backend": self.backend()}

    def step(self, k: int, x) -> tuple[float | None, bool, float]:
        """(u_mpc or None when no plan is left, fallback used, wall time in s)."""
        t0 = time.perf_counter()
        self.solves += 1
        fail_every = self.m.fail_every
        if fail_every > 0 and self.solves % fail_every == 0:
            self.failures["injected"] = self.failures.get("injected", 0) + 1
            U = None
        elif self._c is not None and k <= self._c.klast:  # solve_moves' C branch, inlined
            c = self._c
            c.pack(c.args, 0, x[0], x[1], x[2], self._c1_extra, k)
            status = c.call(c.args_ptr)
            U = c.U.copy() if status == 1 else self._c_unsolved(k, x)
        else:
            U = self.solve_moves(k, x)
        return self.settle(U, time.perf_counter() - t0)

    def settle_by_cvxpy(self, k: int, x, elapsed: float) -> tuple[float | None, bool, float]:
        """:meth:`settle` after solving sample k by CVXPY (the exact box-QP solve of a batch failed for
        this run, as :meth:`step` does for one run); ``elapsed`` is the batch's share before it."""
        t0 = time.perf_counter()
        U = self._cvxpy_fallback(k, x)
        return self.settle(U, elapsed + time.perf_counter() - t0)

    def settle(self, U: np.ndarray | None, elapsed: float) -> tuple[float | None, bool, float]:
        """What :meth:`step` returns once the moves U of this sample are known (None: the solve failed):
        the new plan, else the previous plan shifted by one sample, else None (no plan left)."""
        if U is not None:
            self.plan, self.plan_age = U, 0
            return float(U[0]), False, elapsed
        self.fallbacks += 1
        if self.plan is not None and self.plan_age + 1 < len(self.plan):
            self.plan_age += 1
            return float(self.plan[self.plan_age]), True, elapsed
        self.plan = None
        return None, True, elapsed


class MPCBased:
    """What the controllers that solve the MPC (``mpc``, ``hybrid``) share: the MPC of their n runs
    (:class:`MPCRuns`), the voltages they applied at the previous sample (for the observers) and the batch
    operations (:func:`~mpcsmc_cli.controllers.base.batch_ops`)."""

    batch_axis = True

    def _reset_mpc(self, scenario: Scenario, reference: ReferenceSamples, n: int) -> None:
        self.mpc = MPCRuns(scenario, reference, n)
        self._mpc_step = self.mpc.step
        self.u_max = scenario.actuator.u_max
        self._u_prev = None
        self._n = n
        self._ops = ops = batch_ops(n)
        self._saturate = ops.saturate

    @property
    def core(self) -> MPCCore:
        """The MPC core of the first run (of the only one, for a single run)."""
        return self.mpc.cores[0]


class MPCController(MPCBased):
    """MPC alone: u = u_MPC (within the box by construction)."""

    name = "mpc"

    def reset(self, scenario: Scenario, reference: ReferenceSamples, n: int = 1) -> None:
        """n runs, each its own MPCCore (plan, warm start, observer: :class:`MPCRuns`) and SMC backup."""
        from mpcsmc_cli.controllers.smc import AdaptiveSMC

        self._reset_mpc(scenario, reference, n)
        # applied only to a run whose MPC has no plan left (each its own gain): each run's backup made when
        # the run first needs it, a copy of this freshly reset one (whose reference lists, read only, it
        # shares); most runs never do (AdaptiveSMC.reset of 1000 runs costs more than their MPC cores)
        self._backup0 = AdaptiveSMC()
        self._backup0.reset(scenario, reference)
        self.backups: list[AdaptiveSMC | None] = [None] * n

    def _backup(self, b: int):
        """Run b's SMC backup (made on first use: :meth:`reset`)."""
        backup = self.backups[b]
        if backup is None:
            backup = self.backups[b] = copy.copy(self._backup0)
        return backup

    def step(self, k: int, t: float, x, active=None) -> StepOutput:
        u_mpc, fallback, elapsed, d_hat, no_plan = self._mpc_step(k, t, x, active, self._u_prev)
        u = self._saturate(u_mpc, self.u_max)
        u_smc = s = gain = NAN
        if no_plan:  # the SMC backup of those runs alone (their fallback is already True)
            ops = self._ops
            rows = [self._backup(b).control(k, ops.item(x, b)) for b in no_plan]
            u_smc, s, gain = (ops.scatter(self._n, no_plan, col) for col in zip(*rows))
            u = ops.put(u, no_plan, self._saturate(u_smc, self.u_max))
        self._u_prev = u
        return step_output((u, u_mpc, u_smc, s, gain, fallback, elapsed, d_hat))  # StepOutput's field order

    def diagnostics(self, trajectory: dict, plant: PlantParams, b: int = 0) -> dict:
        """Run b's solver statistics, and V, V̇ where its SMC backup ran."""
        release_batch(self.mpc.cores)
        # V, V̇ depend on the run's trajectory alone: any backup's (the shared one when run b never needed its own)
        return {**(self.backups[b] or self._backup0).diagnostics(trajectory, plant),
                "solver_statistics": self.mpc.cores[b].solver_statistics()}


#: ``no_plan`` of a batch of one whose run has no plan left
_THE_RUN = (0,)


class MPCRuns:
    """The MPC of a batch's n runs: one :class:`MPCCore` per run (:func:`batch_cores`), each its own plan,
    warm start and observer; shared by the hybrid and the MPC alone.

    :meth:`step` gives (u_mpc, fallback, solve_s, d_hat, no_plan) of every run: floats for a batch of one
    (its core's own step), arrays of shape (n,) otherwise (:func:`solve_cores`); u_mpc is NaN where a run
    has no plan left, d_hat NaN without observers, ``no_plan`` the runs without a plan.
    """

    def __init__(self, scenario: Scenario, reference: ReferenceSamples, n: int = 1):
        self.cores = batch_cores(scenario, reference, n)
        self.observed = any(core.observer is not None for core in self.cores)
        self._one = self.cores[0] if n == 1 else None

    def step(self, k: int, t: float, x, active, u_prev):
        """The MPC of sample k at the measured states x; ``u_prev`` the voltages the runs applied at k − 1
        (None at k = 0), for the observers."""
        core = self._one
        if core is not None:  # a batch of one: its core on floats
            if core.observer is not None:  # mpc.observer = "on"
                core.observe(t, x, u_prev)
            u, fallback, elapsed = core.step(k, x)
            if u is None:
                return NAN, fallback, elapsed, core.d_hat, _THE_RUN
            return u, fallback, elapsed, core.d_hat, ()
        n = len(self.cores)
        u_prevs = ([None] * n if u_prev is None else u_prev.tolist()) if self.observed else None
        u_mpc, fallback, solve_s, d_hat, no_plan = solve_cores(self.cores, k, t, x, active, self.observed,
                                                                u_prevs)
        return u_mpc, fallback, solve_s, NAN if d_hat is None else d_hat, no_plan


def solve_cores(cores: list[MPCCore], k: int, t: float, X, active, observed: bool, u_prevs: list):
    """``MPCCore.step`` of every active run's core at its state (and its observer first, when on).

    Returns (u_mpc, fallback, solve_s, d_hat, no_plan): arrays of shape (n,) (u_mpc NaN where a run
    has no plan, d_hat None without observers) and the runs without a plan. Shared by the hybrid and
    the MPC alone.
    """
    nan = float("nan")
    batch = getattr(cores[0], "batch_solve", None) if cores else None
    if batch is not None:
        if not observed and k <= batch.klast and active.all():
            return batch.solve(cores, k, X)
        batch.release(cores)  # from here on core by core
    th, om, cu = X[0].tolist(), X[1].tolist(), X[2].tolist()
    if not observed and active.all():  # the common case: one pass, no bookkeeping per run
        steps = [core.step(k, (a, b, c)) for core, a, b, c in zip(cores, th, om, cu)]
        u_mpc, fallback, solve_s = (list(col) for col in zip(*steps))
        no_plan = [b for b, v in enumerate(u_mpc) if v is None] if None in u_mpc else []
        for b in no_plan:
            u_mpc[b] = nan
        return np.array(u_mpc), np.array(fallback), np.array(solve_s), None, no_plan
    n = len(cores)
    u_mpc, fallback, solve_s, d_hat = [nan] * n, [False] * n, [nan] * n, [nan] * n
    no_plan = []
    for b in np.flatnonzero(active).tolist():
        core = cores[b]
        x = (th[b], om[b], cu[b])
        if observed and core.observer is not None:
            core.observe(t, x, u_prevs[b])
        ub, fallback[b], solve_s[b] = core.step(k, x)
        if ub is None:
            no_plan.append(b)
        else:
            u_mpc[b] = ub
        d_hat[b] = core.d_hat
    return (np.array(u_mpc), np.array(fallback), np.array(solve_s), np.array(d_hat) if observed else None,
            no_plan)


def release_batch(cores: list[MPCCore]) -> None:
    """The cores' own state handed back by their :class:`CBatch` (if any), before it is read after the loop."""
    batch = getattr(cores[0], "batch_solve", None) if cores else None
    if batch is not None:
        batch.release(cores)


def batch_cores(scenario: Scenario, reference: ReferenceSamples, n: int) -> list[MPCCore]:
    """n independent :class:`MPCCore` objects, one per run of a batch (the hybrid's and the MPC's),
    sharing the first one's problem data; on the C solve they are linked to one :class:`CBatch`, else
    each solves its own QP by numpy, one after another (:func:`solve_cores`): either way each run
    equals its single run to the bit."""
    first = MPCCore(scenario, reference)
    cores = [first] + [MPCCore(scenario, reference, like=first) for _ in range(n - 1)]
    CBatch.link(cores)
    return cores


class CBatch:
    """The C solves of a batch's MPC cores, one C call a sample (``mpc_c_batch`` of :mod:`.mpc_c`).

    The call loops over the runs in C, each row exactly the arithmetic of :meth:`MPCCore.solve_moves`' C
    branch (the same function, the row's own warm start), so a batched run equals its single run to the
    bit. Linked when every core is on the C solve, sharing one problem, with no fault injection
    (``mpc.fail_every`` counts per core) and no observer; :func:`solve_cores` uses it at the samples where
    every run is going (the other samples go core by core); each core keeps its warm start in a row of
    :attr:`warms` (a view), so the samples that go core by core carry on from the same state. A row whose
    solve failed is finished through its own core (CVXPY), as :meth:`MPCCore.step` does.
    """

    def __init__(self, cores: list[MPCCore]):
        c0 = cores[0]._c
        n, nc = len(cores), cores[0].m.Nc
        self.problem, self.klast = c0.problem, c0.klast
        self.warms = np.zeros((n, nc + 1))
        for b, core in enumerate(cores):
            core._c.use_warm(self.warms[b])
        self.status = np.zeros(n, dtype=np.int64)
        self.Us = np.zeros((n, nc))
        #: the moves of the last sample every run solved, not yet handed to the cores, and how many such
        #: samples since the last hand-over (:meth:`flush`)
        self._pending: np.ndarray | None = None
        self._pending_solves = 0

    @staticmethod
    def link(cores: list[MPCCore]) -> None:
        """Give the cores a shared :class:`CBatch` when they qualify (see the class doc)."""
        if len(cores) < 2 or getattr(cores[0], "batch_solve", None) is not None:
            return
        c0 = cores[0]
        first = getattr(c0, "_c", None)
        if first is None or not all(getattr(core, "_c", None) is not None and core._c.problem is first.problem
                                    for core in cores):
            return
        if c0.m.fail_every > 0 or any(core.observer is not None for core in cores):
            return
        batch = CBatch(cores)
        for core in cores:
            core.batch_solve = batch

    def release(self, cores: list[MPCCore]) -> None:
        """Hand the cores their state (:meth:`flush`); their warm starts are rows of :attr:`warms` throughout."""
        self.flush(cores)

    def flush(self, cores: list[MPCCore]) -> None:
        """``MPCCore.settle`` of the samples every run solved since the last flush: each core's solve count
        and its plan (the last such sample's moves). :meth:`solve` defers this while every run solves (a
        Python pass over the cores per sample otherwise); it flushes before a sample where some run
        failed, and :meth:`release` and the controllers' ``diagnostics`` flush, so a core's state
        is exact wherever it is read."""
        n, rows = self._pending_solves, self._pending
        if not n:
            return
        self._pending, self._pending_solves = None, 0
        for core, row in zip(cores, rows):
            core.solves += n
            core.plan, core.plan_age = row, 0

    def solve(self, cores: list[MPCCore], k: int, X):
        """:func:`solve_cores`' answer at sample k for all runs of the batch (all going, no observer)."""
        theta, omega, current = (np.ascontiguousarray(v, dtype=float) for v in X)
        problem, status, Us = self.problem, self.status, self.Us
        t0 = time.perf_counter()
        problem.be.batch(problem.ptr, len(cores), theta.ctypes.data, omega.ctypes.data, current.ctypes.data, k,
                         self.warms.ctypes.data, Us.ctypes.data, status.ctypes.data)
        share = (time.perf_counter() - t0) / len(cores)
        u_mpc = Us[:, 0].copy()
        fallback = np.zeros(len(cores), dtype=bool)
        solve_s = np.full(len(cores), share)
        no_plan = []
        solved = status == 1
        self.Us = np.empty_like(Us)  # the plans keep their rows of this one
        if solved.all():  # every run a new plan: handed to the cores later (flush)
            self._pending, self._pending_solves = Us, self._pending_solves + 1
            return u_mpc, fallback, solve_s, None, no_plan
        self.flush(cores)
        for core, row, ok in zip(cores, Us, solved.tolist()):  # MPCCore.settle of the solved runs: a new plan
            core.solves += 1
            if ok:
                core.plan, core.plan_age = row, 0
        for b in np.flatnonzero(~solved).tolist():  # finished through the run's own core, as MPCCore.step
            core = cores[b]
            t1 = time.perf_counter()
            x = (float(theta[b]), float(omega[b]), float(current[b]))
            U = core._c_unsolved(k, x)
            u, fallback[b], solve_s[b] = core.settle(U, share + time.perf_counter() - t1)
            if u is None:
                no_plan.append(b)
                u = float("nan")
            u_mpc[b] = u
        return u_mpc, fallback, solve_s, None, no_plan
