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
           numpy, which is the fallback without a C compiler. A batch of runs solves
           it compiled for all runs in one call a sample (:class:`KernelBatch`,
           :mod:`.compiled`), or, on numpy, vectorised along the runs from
           :data:`NUMPY_BATCH_MIN_RUNS` runs on (:class:`NumpyBatch`).

A failed solve (status not optimal, or declared failed by the fault injection
``mpc.fail_every``) falls back to the previous plan shifted by one sample;
when that plan is used up, :class:`MPCController` applies the SMC law alone
and the hybrid applies its SMC part alone. Every fallback is counted.
"""

from __future__ import annotations

import ctypes
import math
import time

import numpy as np

from mpcsmc_cli import tracking
from mpcsmc_cli.controllers.base import StepOutput, saturate
from mpcsmc_cli.controllers.qp import _primal_active_set, solve_box_qp, solve_box_qp_batch  # noqa: F401 (home: qp.py)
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

    def build_batch(self, theta0, omega0, i0, scaled_xref) -> tuple[np.ndarray, np.ndarray]:
        """(H, g) of n runs at once, shapes (n, Nc, Nc) and (n, Nc): :meth:`build` along a leading axis.

        theta0, omega0, i0 : arrays (n,)
            The measured states of the runs.
        scaled_xref : array (len(rows), Np)
            The window of :meth:`scaled_targets` the runs share (sample k + 1 .. k + Np).

        The quantities of :meth:`build` (the Cayley-Hamilton recursion, the
        partial sums, the coefficients of the basis rows), with no held
        disturbance estimate (c1_extra = 0: a batch without observers), the
        runs along the last axis. H = GᵀG + 2R I and g = Gᵀ err are formed
        from G's structure instead of from G: column j < Nc − 1 of G is the
        Markov sequence h delayed by j, the last column the partial sums S
        delayed by Nc − 1, so

        * H[j, k] (j ≤ k < Nc − 1) = Σ_{m < Np−k} h_m·h_{m+k−j}: the lag-(k − j)
          products of h summed up to Np − k;
        * H[j, Nc − 1] = Σ_q h_{q+Nc−1−j}·S_q and H[Nc−1, Nc−1] = Σ_q S_q²
          (q < Np − Nc + 1);
        * g[j] = Σ_{m < Np−j} h_m·err_{m+j}, g[Nc − 1] = Σ_q S_q·err_{q+Nc−1}

        (· sums over the weighted rows): about 2/Nc of the products of GᵀG, in
        a few array operations on all runs. numpy's tanh, and sums in another
        order, so H and g agree with :meth:`build`'s to round-off, not to the
        bit.
        """
        Np, Nc = self.Np, self.Nc
        n = len(omega0)
        if not len(self.rows):  # no weighted row (Q = 0): the cost is R Σ u² alone
            return np.broadcast_to(self.R2, (n, Nc, Nc)).copy(), np.zeros((n, Nc))
        m00, c1 = self._speed_row(omega0, np.tanh)
        buf = self._batch_buffers(n)
        multiply, add = np.multiply, np.add
        # (a_j, b_j) = (tr a_{j−1} + b_{j−1}, −det a_{j−1}) and the partial sums of a, b and of those
        # (rows 3-6: A1_j = A1_{j−1} + a_{j−1}, …): three operations a column, on views made once
        coef_ab = buf.coef_ab
        add(m00, self.m11, out=coef_ab[0])
        multiply(m00, -self.m11, out=coef_ab[1])
        coef_ab[1] += self.m01 * self.m10
        for ab_j, a_prev, a_j, b_prev, sums_j, sums_prev, parts_prev in buf.recursion:
            multiply(coef_ab, a_prev, out=ab_j)
            add(a_j, b_prev, out=a_j)
            add(sums_prev, parts_prev, out=sums_j)
        # the Markov parameters h_m (column m) and their sums S_q (column q + 1) of the weighted rows,
        # build()'s constant coefficients of the basis rows
        for out, terms, tmp in buf.markov_jobs:
            if not terms:  # (K = 0: no input reaches this row)
                out[...] = 0.0
                continue
            (b0, c0), *rest = terms
            multiply(b0, c0, out=out)
            for b, c in rest:
                multiply(b, c, out=tmp)
                add(out, tmp, out=out)
        # the free response minus the targets, from build()'s per-run coefficients of the basis rows
        # (θ's constant term added last)
        free = self._free_coefficients(theta0, omega0, i0, m00, c1)
        tmp, free_basis = buf.tmp, buf.free_basis
        err = buf.err  # (nr, Np + Nc − 1, n): err_i, zeros past Np (the lags' tail)
        for r, c in enumerate(self.rows):
            coef, used = free[c], self.FREE_TERMS[c]
            e = err[r, :Np]
            k0, *rest = (k for k in used if k)
            multiply(free_basis[k0], coef[k0], out=e)
            for k in rest:
                multiply(free_basis[k], coef[k], out=tmp)
                add(e, tmp, out=e)
            if used[0] == 0:
                add(e, coef[0], out=e)
            e -= scaled_xref[r][:, None]
        h, S = buf.h[:, :Np], buf.S
        # H's lag sums: cum[t, d] = Σ_{m < Lmin + t} h_m·h_{m+d}, Lmin = Np − Nc + 2 (the shortest needed)
        # (einsum sums the products as it forms them: no (rows, Np, Nc − 1, n) array of products written
        # and read back, the bulk of this function's memory traffic for a large batch)
        reduce, einsum = np.add.reduce, np.einsum
        lmin, cum = Np - Nc + 2, buf.cum
        h_lags = buf.h_lags
        if Nc > 1:
            einsum("cmn,cmdn->dn", h[:, :lmin], h_lags[:, :lmin], out=cum[0])
            tail = einsum("cmn,cmdn->mdn", h[:, lmin:], h_lags[:, lmin:])
            for t in range(1, Nc - 1):
                add(cum[t - 1], tail[t - 1], out=cum[t])
        Q = Np - Nc + 1
        einsum("cqn,cqen->en", S, buf.h_tail, out=buf.R)  # Σ_q h_{q+e}·S_q
        reduce(S * S, axis=(0, 1), out=buf.SS)
        einsum("cmn,cmdn->dn", h, buf.err_lags, out=buf.g_lead)  # Σ_m h_m·err_{m+j}
        reduce(S * err[:, Nc - 1 : Np], axis=(0, 1), out=buf.g_last)
        H = np.take(buf.src, buf.h_index, axis=0)  # (Nc², n)
        H += buf.ridge
        g = np.take(buf.src, buf.g_index, axis=0)
        return np.ascontiguousarray(H.T).reshape(n, Nc, Nc), np.ascontiguousarray(g.T)

    def _batch_buffers(self, n: int) -> "_BatchBuffers":
        """The arrays and views :meth:`build_batch` writes into for a batch of n runs, made once per n."""
        bufs = self.__dict__.setdefault("_batch_bufs", {})
        if n not in bufs:
            bufs[n] = _BatchBuffers(self, n)
        return bufs[n]


class _BatchBuffers:
    """The work arrays of :meth:`FastCondensedQP.build_batch` for n runs (the runs along the last axis),
    with their constant entries set, the views its loops use, and where H's and g's entries lie."""

    def __init__(self, qp: FastCondensedQP, n: int):
        from numpy.lib.stride_tricks import as_strided

        Np, Nc, nr = qp.Np, qp.Nc, len(qp.rows)
        Q = Np - Nc + 1  # the partial sums S_q the last move sees, q < Q
        # build()'s basis, column by column (ncol, 7, n): a column's rows are contiguous for the recursion
        self.basis = Bt = np.zeros((qp.ncol, 7, n))
        Bt[: Np + 2, 0] = 1.0
        Bt[0, 2] = 1.0  # b_0 = 1 (a_0 = 0)
        self.coef_ab = np.empty((2, n))  # (tr, −det) of each run
        # column j: (a_j, b_j), a_{j−1}, a_j, b_{j−1}; rows 3-6 at j and at j − 1, rows 1-4 at j − 1
        self.recursion = [(Bt[j, 1:3], Bt[j - 1, 1], Bt[j, 1], Bt[j - 1, 2], Bt[j, 3:7], Bt[j - 1, 3:7],
                           Bt[j - 1, 1:5]) for j in range(1, Np + 2)]
        self.h = np.zeros((nr, Np + Nc - 1, n))  # h_m, zeros past Np (the lags' tail)
        self.S = np.empty((nr, Q, n))
        self.err = np.zeros((nr, Np + Nc - 1, n))  # err_i the same way
        self.tmp = np.empty((Np, n))
        self.free_basis = [Bt[1 : Np + 1, k] for k in range(7)]  # the basis rows at the predicted samples
        jobs = []
        for r, c in enumerate(qp.rows):
            for out, row, cols, tmp in ((self.h[r, :Np], 3 + c, slice(0, Np), self.tmp),
                                        (self.S[r], 6 + c, slice(1, Q + 1), self.tmp[:Q])):
                terms = [(Bt[cols, k], float(v)) for k, v in enumerate(qp._coef[row]) if v != 0.0]
                jobs.append((out, terms, tmp))
        self.markov_jobs = jobs

        def lags(a, d0, m):  # [c, m', d] = a[c, m' + d0 + d], m' < m, d < Nc − 1
            a = a[:, d0:]
            return as_strided(a, (nr, m, Nc - 1, n), (a.strides[0], a.strides[1], a.strides[1], a.strides[2]),
                              writeable=False)

        self.h_lags, self.err_lags = lags(self.h, 0, Np), lags(self.err, 0, Np)
        self.h_tail = lags(self.h, 1, Q)  # [c, q, e − 1] = h_{q+e}, e = 1..Nc−1
        self.prod = np.empty((nr, Np, Nc - 1, n))
        # src rows: cum[t, d] ((Nc−1)²), Σ_q h_{q+e}·S_q (e = 1..Nc−1), Σ S², g[j] (j < Nc−1), g[Nc−1]
        c_rows = (Nc - 1) ** 2
        r0, ss, g0 = c_rows, c_rows + Nc - 1, c_rows + Nc
        self.src = np.empty((g0 + Nc, n))
        self.cum = self.src[:c_rows].reshape(Nc - 1, Nc - 1, n)
        self.R, self.SS = self.src[r0:ss], self.src[ss]
        self.g_lead, self.g_last = self.src[g0 : g0 + Nc - 1], self.src[g0 + Nc - 1]

        def entry(j, k):
            j, k = min(j, k), max(j, k)
            if k < Nc - 1:  # Σ_{m < Np−k} h_m·h_{m+k−j}: cum[t, k − j] with Lmin + t = Np − k
                return (Nc - 2 - k) * (Nc - 1) + (k - j)
            return ss if j == Nc - 1 else r0 + (Nc - 1 - j) - 1

        self.h_index = np.array([entry(j, k) for j in range(Nc) for k in range(Nc)], dtype=np.intp)
        self.g_index = np.arange(g0, g0 + Nc, dtype=np.intp)
        self.ridge = qp.R2.reshape(-1, 1)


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

    ``expected_samples``: how many MPC samples the caller will solve with this scenario
    in this process (default: this run's T/Ts), which decides, in the default auto mode of
    :mod:`.compiled`, whether the compiled solve pays for its loading; a runner that
    advances many runs together passes their total. ``like``: a core of the same scenario and
    reference (a batch's first) whose problem data (targets, weights, the condensed QP) this one
    shares, read only, instead of making its own. ``bind_lapack`` False: LAPACK's Cholesky solve
    is not bound ahead (:func:`.qp.prepare`, importing scipy.linalg, ~0.3 s); the cores of a batch
    that :class:`NumpyBatch` solves pass it, and a core that then solves alone binds it on first use.
    """

    #: The box-QP solve's iteration bounds on the numpy path (:func:`~.qp.solve_box_qp`'s ``max_iter`` and
    #: ``primal_max_iter``) and what a failed solve does: CVXPY (the product), or, False, fail the sample
    #: (the previous plan, then the SMC: what the exported C does, ``mpcsmc export --qp-max-iter``).
    qp_max_iter = 8
    qp_max_primal = 200
    qp_failure_to_cvxpy = True

    def __init__(self, scenario: Scenario, reference: ReferenceSamples, expected_samples: int | None = None,
                 like: MPCCore | None = None, bind_lapack: bool = True):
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
        #: the compiled solve of :mod:`.mpc_kernel` when :mod:`.compiled` chooses it for this run, else None
        self.kernel = None
        #: the C solve of :mod:`.mpc_c` (the numpy path's arithmetic to the bit) when available, else None
        self._c: CSolve | None = None
        if m.solver == "fast" and self.i_limit == 0:  # the compiled solves have no current limit: numpy then
            import mpcsmc_cli.controllers.compiled as compiled

            if like is not None:  # a batch's cores share the first one's choice (the same scenario and count)
                self.kernel = like.kernel
                self._c = CSolve(like._c.problem, self.m.Nc) if like._c is not None else None
            elif compiled.mode() == "auto":
                self._c = CSolve.make(self)
            if self._c is None and self.kernel is None and like is None:
                n_samples = int(round(scenario.simulation.T / self.Ts)) if expected_samples is None else expected_samples
                self.kernel = compiled.kernel_for_run(n_samples)
            if self.kernel is not None:
                self._prepare_kernel()
            elif bind_lapack or self._c is not None:  # (a NumpyBatch needs no LAPACK binding: its cores skip it)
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

    def _prepare_kernel(self) -> None:
        """The constants and the warm-start buffer of :func:`.mpc_kernel.solve_mpc_sample`, once per run."""
        self._kconsts, self._kindex = self.kernel.pack_constants(self.qp, self.u_max)
        self._ktargets = np.ascontiguousarray(self.scaled_targets, dtype=float)
        self._klast = self._ktargets.shape[1] - 1 - self.m.Np  # the last k whose window lies in the targets
        self._kwarm = np.zeros(self.m.Nc + 1)  # active bounds in [:Nc], [Nc] != 0: use them
        self._ksolve = self.kernel.solve_mpc_sample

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
        """Which solve this core runs: ``"c"`` (:mod:`.mpc_c`), ``"numba"`` (:mod:`.mpc_kernel`), ``"numpy"``
        or ``"cvxpy"``."""
        if self.m.solver == "cvxpy":
            return "cvxpy"
        return "c" if self._c is not None else "numba" if self.kernel is not None else "numpy"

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
        if self.kernel is not None and k <= self._klast:  # the compiled solve of the same QP
            theta, omega, current = x
            ok, U = self._ksolve(self._kconsts, self._kindex, self._ktargets, self._kwarm, theta, omega, current,
                                 k, self._c1_extra)
            return U if ok else self._cvxpy_fallback(k, x)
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
        elif self.kernel is not None and k <= self._klast:  # solve_moves' compiled branch, inlined
            theta, omega, current = x
            ok, U = self._ksolve(self._kconsts, self._kindex, self._ktargets, self._kwarm, theta, omega, current,
                                 k, self._c1_extra)
            if not ok:
                U = self._cvxpy_fallback(k, x)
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


class MPCController:
    """MPC alone: u = u_MPC (within the box by construction)."""

    name = "mpc"

    def reset(self, scenario: Scenario, reference: ReferenceSamples) -> None:
        from mpcsmc_cli.controllers.smc import AdaptiveSMC

        self.core = MPCCore(scenario, reference)
        self.u_max = scenario.actuator.u_max
        self.backup = AdaptiveSMC()  # applied only when the MPC has no plan left
        self.backup.reset(scenario, reference)
        self._u_prev: float | None = None

    def step(self, k: int, t: float, x) -> StepOutput:
        core = self.core
        if core.observer is not None:
            core.observe(t, x, self._u_prev)
        u_mpc, fallback, elapsed = core.step(k, x)
        if u_mpc is None:
            u_smc, s, gain = self.backup.control(k, x)
            out = StepOutput(u=saturate(u_smc, self.u_max), u_smc=u_smc, s=s, k=gain, fallback=True,
                             solve_s=elapsed, d_hat=core.d_hat)
        else:
            out = StepOutput(u=saturate(u_mpc, self.u_max), u_mpc=u_mpc, fallback=fallback, solve_s=elapsed,
                             d_hat=core.d_hat)
        self._u_prev = out.u
        return out

    def diagnostics(self, trajectory: dict, plant: PlantParams) -> dict:
        """The solver statistics, and V, V̇ where the SMC backup ran."""
        return {**self.backup.diagnostics(trajectory, plant), "solver_statistics": self.core.solver_statistics()}

    # -- the batch of runs (mpcsmc_cli.controllers.base): one MPCCore and one SMC backup per run --

    def reset_batch(self, scenario: Scenario, reference: ReferenceSamples, n: int) -> None:
        """n runs, each its own MPCCore (plan, warm start, observer) and SMC backup."""
        from mpcsmc_cli.controllers.smc import AdaptiveSMC

        self.cores = batch_cores(scenario, reference, n)
        self._observed = any(core.observer is not None for core in self.cores)
        self.u_max = scenario.actuator.u_max
        self.backups = []
        for _ in range(n):
            backup = AdaptiveSMC()
            backup.reset(scenario, reference)
            self.backups.append(backup)
        self._u_prevs: list[float | None] = [None] * n

    def step_batch(self, k: int, t: float, X, active):
        """:meth:`step` of every active run (the MPC is solved per run: ``MPCCore.step``)."""
        from mpcsmc_cli.controllers.base import BatchOutput, saturate_batch

        u_mpc, fallback, solve_s, d_hat, no_plan = solve_cores(self.cores, k, t, X, active, self._observed,
                                                                self._u_prevs)
        u = saturate_batch(u_mpc, self.u_max)
        u_smc = s = gain = None
        if no_plan:  # the SMC backup of those runs alone (it keeps its own gain per run)
            nan = float("nan")
            n = len(self.cores)
            u_smc, s, gain = np.full(n, nan), np.full(n, nan), np.full(n, nan)
            th, om, cu = X[0].tolist(), X[1].tolist(), X[2].tolist()
            for b in no_plan:
                u_smc[b], s[b], gain[b] = self.backups[b].control(k, (th[b], om[b], cu[b]))
                u[b] = saturate(float(u_smc[b]), self.u_max)
                fallback[b] = True
        if self._observed:
            self._u_prevs = u.tolist()
        return BatchOutput(u=u, u_mpc=u_mpc, u_smc=u_smc, s=s, k=gain, fallback=fallback, solve_s=solve_s,
                           d_hat=d_hat)

    def diagnostics_batch(self, b: int, trajectory: dict, plant: PlantParams) -> dict:
        """:meth:`diagnostics` of run b: its solver statistics, and V, V̇ where its SMC backup ran."""
        return {**self.backups[b].diagnostics(trajectory, plant),
                "solver_statistics": self.cores[b].solver_statistics()}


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


def batch_equals_single_runs() -> bool:
    """Whether a batch of fast-MPC runs (:func:`batch_cores`) equals each run's single run to the bit in
    this process: on the C solve (the auto mode where :mod:`.mpc_c` loads; :class:`CBatch`) or the numba
    one forced on (``MPCSMC_COMPILED=1``: :class:`KernelBatch`, single runs compiled too). Otherwise a
    large batch takes :class:`NumpyBatch` (round-off of its single runs), or the numba batch while the
    single runs stay on numpy."""
    import mpcsmc_cli.controllers.compiled as compiled
    from mpcsmc_cli.controllers import mpc_c

    m = compiled.mode()
    return m == "1" or (m == "auto" and mpc_c.backend() is not None)


def batch_cores(scenario: Scenario, reference: ReferenceSamples, n: int) -> list[MPCCore]:
    """n independent :class:`MPCCore` objects, one per run of a batch (the hybrid's and the MPC's).

    Each core is told the batch's total of n runs of N samples as its ``expected_samples`` (the
    compiled solve's choice in auto mode weighs how many samples will be solved): a batch of many
    short runs repays loading the compiled solve as one long run does. A batch the numpy path would
    solve as a :class:`NumpyBatch` counts :data:`NUMPY_BATCH_SAVING_RATIO` times fewer: there the
    compiled solve saves that much less a sample; from :data:`NUMPY_BATCH_OVER_COMPILED_RUNS` runs on
    such a batch stays on numpy (the vectorised solve is then the cheaper one). Then the batch's shared solve
    is linked: compiled (:class:`KernelBatch`) or vectorised numpy (:class:`NumpyBatch`), where the
    cores qualify.
    """
    total = n * scenario.n_steps
    from mpcsmc_cli.controllers.observer import observer_wanted

    observed = observer_wanted(scenario, scenario.mpc.observer == "on")  # what each MPCCore will hold
    served = NumpyBatch.serves(scenario.mpc, observed, n)
    if served:  # on numpy a NumpyBatch: compiled saves ~20x less a sample
        total //= NUMPY_BATCH_SAVING_RATIO
        if n >= NUMPY_BATCH_OVER_COMPILED_RUNS:  # and from there on it saves nothing: numpy
            total = 0
    lazy = {"bind_lapack": False} if served else {}  # the vectorised solve needs no LAPACK binding
    first = MPCCore(scenario, reference, expected_samples=total, **lazy)
    cores = [first] + [MPCCore(scenario, reference, expected_samples=total, like=first, **lazy)
                       for _ in range(n - 1)]
    KernelBatch.link(cores)
    CBatch.link(cores)
    NumpyBatch.link(cores)
    return cores


class KernelBatch:
    """The compiled solves of a batch's MPC cores, one kernel call a sample (:func:`.mpc_kernel.solve_mpc_batch`).

    Linked only when every core of the batch took the compiled solve and no fault is injected
    (``mpc.fail_every`` counts per core); :func:`solve_cores` uses it at the samples where
    every run is going and no observer is on (the other samples go core by core, with the same
    warm starts: each core's buffer is a row of :attr:`warms`). Each core then settles its
    own result (:meth:`MPCCore.settle`: plan, fallbacks) and falls back to CVXPY alone where its
    box QP failed, exactly as :meth:`MPCCore.step` does; the wall time of the kernel call is
    shared equally among the runs (their ``solve_s``).
    """

    def __init__(self, cores: list[MPCCore]):
        c0 = cores[0]
        n, nc = len(cores), c0.m.Nc
        self.kernel_solve = c0.kernel.solve_mpc_batch
        self.consts, self.index, self.targets, self.klast = c0._kconsts, c0._kindex, c0._ktargets, c0._klast
        self.warms = np.zeros((n, nc + 1))
        for b, core in enumerate(cores):
            self.warms[b] = core._kwarm
            core._kwarm = self.warms[b]  # the core's own warm start is this row (a view): one state either way
        self.oks = np.zeros(n, dtype=np.int64)
        self.Us = np.zeros((n, nc))

    @staticmethod
    def link(cores: list[MPCCore]) -> None:
        """Give the cores a shared :class:`KernelBatch` when they qualify (see the class doc)."""
        if len(cores) < 2:
            return
        c0 = cores[0]
        if not all(hasattr(getattr(core, "kernel", None), "solve_mpc_batch") for core in cores):
            return
        if c0.m.fail_every > 0 or any(core.observer is not None for core in cores):
            return
        same = all(np.array_equal(core._kconsts, c0._kconsts) and np.array_equal(core._ktargets, c0._ktargets)
                   for core in cores[1:])
        if not same:  # different problem data per run: core by core
            return
        batch = KernelBatch(cores)
        for core in cores:
            core.batch_solve = batch

    def release(self, cores: list[MPCCore]) -> None:
        """Nothing to hand back: the cores' state is theirs throughout (their warm starts are rows of
        :attr:`warms`, their plans settled by themselves)."""

    def solve(self, cores: list[MPCCore], k: int, X):
        """:func:`solve_cores`' answer at sample k for all runs of the batch (all going, no observer)."""
        theta, omega, current = (np.ascontiguousarray(v, dtype=float) for v in X)
        t0 = time.perf_counter()
        self.kernel_solve(self.consts, self.index, self.targets, self.warms, theta, omega, current, k,
                          self.oks, self.Us)
        share = (time.perf_counter() - t0) / len(cores)
        Us = self.Us.copy()  # each core's plan keeps its row
        u_mpc, fallback, solve_s, no_plan = [], [], [], []
        nan = float("nan")
        for b, (core, ok) in enumerate(zip(cores, self.oks.tolist())):
            core.solves += 1
            if ok:
                u, fb, el = core.settle(Us[b], share)
            else:  # this run's box QP failed: CVXPY for it alone, as MPCCore.step does
                u, fb, el = core.settle_by_cvxpy(k, (float(theta[b]), float(omega[b]), float(current[b])), share)
            if u is None:
                no_plan.append(b)
                u = nan
            u_mpc.append(u)
            fallback.append(fb)
            solve_s.append(el)
        return np.array(u_mpc), np.array(fallback), np.array(solve_s), None, no_plan


class CBatch:
    """The C solves of a batch's MPC cores, one C call a sample (``mpc_c_batch`` of :mod:`.mpc_c`).

    The call loops over the runs in C, each row exactly the arithmetic of :meth:`MPCCore.solve_moves`' C
    branch (the same function, the row's own warm start), so a batched run equals its single run to the
    bit. Linked as :class:`KernelBatch` is (every core on the C solve, sharing one problem, no fault
    injection, no observer) and used at the same samples; each core keeps its warm start in a row of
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
        """Nothing to hand back: the cores' state is theirs throughout (as :meth:`KernelBatch.release`)."""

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
        for core, row, ok in zip(cores, Us, solved.tolist()):  # MPCCore.settle of the solved runs: a new plan
            core.solves += 1
            if ok:
                core.plan, core.plan_age = row, 0
        if solved.all():
            return u_mpc, fallback, solve_s, None, no_plan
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


NUMPY_BATCH_BYTES = 256 << 20
"""Most memory the work arrays of one :class:`NumpyBatch` may take (:func:`numpy_batch_bytes`): a
long horizon's batch that would need more solves its runs core by core (a single QP may take up
to the scenario's memory budget; a batch holds n of its lag products)."""


def numpy_batch_bytes(m: MPCParams, n: int) -> int:
    """About the bytes of :meth:`FastCondensedQP.build_batch`'s and the batched QP's arrays for n runs:
    the lag products (3 Np (Nc − 1) a run), h, err, the basis, H with its LU copies and g."""
    Np, Nc = m.Np, m.Nc
    return 8 * n * (3 * Np * max(Nc - 1, 1) + 6 * (Np + Nc) + 7 * (Np + 3) + 4 * Nc * Nc + 4 * Nc)


NUMPY_BATCH_MIN_RUNS = 16
"""Fewest runs a :class:`NumpyBatch` is linked for. Its vectorised solve costs about 0.65 ms a sample
at 16 runs and 1.2 ms at 100 (numpy's per-call overhead, then the work), the cores' own solves
about 0.085 ms a run (the paper's hybrid, measured): below about eight runs the batch would not pay,
and a smaller batch keeps each run equal to its single run to the bit. (Its answers are round-off of the
single runs', which a sliding loop can amplify: ~3e-7 relative on servo-uncertain's hybrid; so ``robust``
batches mpc and hybrid samples only where :class:`CBatch` serves them, and runs them one by one here.)"""


NUMPY_BATCH_OVER_COMPILED_RUNS = 250
"""Runs from which a batch that a :class:`NumpyBatch` serves stays on numpy whatever its samples: the
vectorised solve's cost a run falls with the batch, the compiled solve's does not. Measured on the
paper's hybrid (1000 seeds of 1000 samples, CPU, warm numba cache, 2 shared cores): batches of 125
runs 6.9 s on numpy against 5.7 s compiled, of 250 5.3 s on numpy (about even), one batch of 1000
4.1 s on numpy against 5.4 s compiled."""


NUMPY_BATCH_SAVING_RATIO = 20
"""How many times less CPU a sample of the compiled solve saves against a :class:`NumpyBatch` than
against a single numpy run. Measured on the paper scenario (2 shared cores): a single run costs
105 µs a sample on numpy and 16 µs compiled (89 µs saved); a batch of 100 runs 10.5 µs a sample
on numpy and 6.2 µs compiled (4.3 µs saved). With the compiled choice at 20 000 single-run samples
(about the second it takes to import numba and load the kernel), a numpy batch needs about 400 000."""


class NumpyBatch:
    """The numpy solves of a batch's MPC cores, all runs at once (:meth:`FastCondensedQP.build_batch`,
    :func:`~mpcsmc_cli.controllers.qp.solve_box_qp_batch`): what :class:`KernelBatch` is for the
    compiled solve, for the cores that took the numpy one (``mpc.solver = "fast"`` without the compiled
    kernel: a cold cache, ``MPCSMC_COMPILED=0``, or a batch too small to repay loading it).

    Linked under the same conditions as :class:`KernelBatch` (no fault injection, no observer, the
    same targets in every run), for batches of at least :data:`NUMPY_BATCH_MIN_RUNS` runs, and used
    at the same samples (every run going). While it is used it
    holds the runs' plans and warm starts as arrays (what :meth:`MPCCore.settle` and
    :meth:`MPCCore.solve_moves` keep per core, updated by the same rules); at the first sample that
    goes core by core (a run stopped, or the end of the targets) :meth:`release` hands them back to
    the cores, for good. A run whose box QP failed falls back to CVXPY alone, through its own core.

    The moves agree with each core's own solve to round-off (one batched LU solve against one
    Cholesky solve per run; the QP's minimiser is unique), not to the bit: a run of a batch then
    differs from its single run by a few ulps of its metrics.
    """

    def __init__(self, cores: list[MPCCore]):
        c0 = cores[0]
        n = len(cores)
        self.qp, self.u_max, self.Np, self.Nc = c0.qp, c0.u_max, c0.m.Np, c0.m.Nc
        self.targets = c0.scaled_targets
        self.klast = self.targets.shape[1] - 1 - self.Np  # a full window of targets (the kernel's limit)
        self.eig_floor = 2.0 * c0.m.R  # H = GᵀG + 2R I
        self.plans = np.zeros((n, self.Nc))  # each run's plan (rows without one: has_plan False)
        self.has_plan = np.zeros(n, dtype=bool)
        self.ages = np.zeros(n, dtype=np.int64)
        self.warm = np.full((n, self.Nc), np.nan)  # NaN rows: no warm start
        self.steps = 0
        self.released = False

    @staticmethod
    def serves(m: MPCParams, observed: bool, n: int) -> bool:
        """Whether n runs of an MPC with these settings (``observed``: the cores have a disturbance
        observer) are a batch this class takes on the numpy path: enough runs, the fast solve, no
        fault injection, no observer, and work arrays within :data:`NUMPY_BATCH_BYTES`."""
        return (n >= NUMPY_BATCH_MIN_RUNS and m.solver == "fast" and m.fail_every == 0 and not observed
                and numpy_batch_bytes(m, n) <= NUMPY_BATCH_BYTES)

    @staticmethod
    def link(cores: list[MPCCore]) -> None:
        """Give the cores a shared :class:`NumpyBatch` when they qualify (see the class doc)."""
        if len(cores) < NUMPY_BATCH_MIN_RUNS or getattr(cores[0], "batch_solve", None) is not None:
            return
        c0 = cores[0]
        if not NumpyBatch.serves(c0.m, any(core.observer is not None for core in cores), len(cores)):
            return
        if any(core.kernel is not None or core._c is not None or core.i_limit > 0 for core in cores):
            # (the compiled solves have their batch; this one has no current limit)
            return
        if not all(np.array_equal(core.scaled_targets, c0.scaled_targets) for core in cores[1:]):
            return
        if any(core.plan is not None or core._warm is not None for core in cores):
            return  # fresh cores only: the batch starts from their (empty) state
        batch = NumpyBatch(cores)
        for core in cores:
            core.batch_solve = batch

    def _to_core(self, b: int, core: MPCCore) -> None:
        core.plan = self.plans[b].copy() if self.has_plan[b] else None
        core.plan_age = int(self.ages[b])
        core._warm = None if math.isnan(self.warm[b, 0]) else self.warm[b].copy()

    def _from_core(self, b: int, core: MPCCore) -> None:
        self.has_plan[b] = core.plan is not None
        if core.plan is not None:
            self.plans[b] = core.plan
        self.ages[b] = core.plan_age
        self.warm[b] = np.nan if core._warm is None else core._warm

    def release(self, cores: list[MPCCore]) -> None:
        """Hand the plans, warm starts and solve counts back to the cores, which go on alone."""
        if self.released:
            return
        self.released = True
        for b, core in enumerate(cores):
            self._to_core(b, core)
            core.solves += self.steps
            core.batch_solve = None

    def solve(self, cores: list[MPCCore], k: int, X):
        """:func:`solve_cores`' answer at sample k for all runs of the batch (all going, no observer)."""
        theta, omega, current = (np.asarray(v, dtype=float) for v in X)
        t0 = time.perf_counter()
        H, g = self.qp.build_batch(theta, omega, current, self.targets[:, k + 1 : k + 1 + self.Np])
        warm = self.warm
        Us, oks, states = solve_box_qp_batch(H, g, self.u_max, None if np.isnan(warm[:, 0]).all() else warm,
                                             eig_floor=self.eig_floor)
        # the next warm starts: the active bounds shifted by one move, none where no bound is active
        warm[:, :-1] = states[:, 1:]
        warm[:, -1] = states[:, -1]
        warm[~states.any(axis=1)] = np.nan
        self.steps += 1
        share = (time.perf_counter() - t0) / len(cores)
        # MPCCore.settle of the solved runs: a new plan
        self.plans[oks] = Us[oks]
        self.has_plan[oks] = True
        self.ages[oks] = 0
        u_mpc = Us[:, 0].copy()
        fallback = np.zeros(len(cores), dtype=bool)
        solve_s = np.full(len(cores), share)
        no_plan = []
        if not oks.all():  # those runs' box QPs failed: CVXPY for each alone, through its core
            for b in np.flatnonzero(~oks).tolist():
                core = cores[b]
                self._to_core(b, core)
                core._warm = None
                x = (float(theta[b]), float(omega[b]), float(current[b]))
                u, fallback[b], solve_s[b] = core.settle_by_cvxpy(k, x, share)
                self._from_core(b, core)
                if u is None:
                    no_plan.append(b)
                    u = float("nan")
                u_mpc[b] = u
        return u_mpc, fallback, solve_s, None, no_plan
