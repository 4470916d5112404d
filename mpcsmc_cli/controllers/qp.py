"""The exact solver of the box-constrained QPs of the MPCs (``mpc``, ``nmpc``).

minimise ½ xᵀ H x + gᵀ x subject to |x_j| ≤ bound, H positive definite:
:func:`solve_box_qp` (unconstrained minimiser, primal-dual active set, then
the primal active-set method of :func:`_primal_active_set` as the safe
fallback). Moved here from ``mpc.py`` unchanged so both MPCs share it.
"""

from __future__ import annotations

import numpy as np


def _dposv(H, b):
    """LAPACK's Cholesky solve (``scipy.linalg.lapack.dposv``), bound by :func:`prepare`: scipy.linalg
    costs about a quarter of a second to import, which a run on the C MPC solve never needs.
    Called unprepared (a direct use of the solver), it binds itself here, on first use."""
    prepare()
    return _dposv(H, b)


def prepare() -> None:
    """Bind LAPACK's ``dposv`` now, so that no solve pays for importing ``scipy.linalg``.

    Called by a controller's set-up (``MPCCore``, the nmpc) before the closed loop's clock
    starts: the first QP solve of a run then costs what every other one costs, instead of
    the import (0.2-0.4 s) landing inside the timed loop and in the maximum solve time.
    Idempotent and cheap once bound.
    """
    global _dposv
    if _dposv is not _lazy_dposv:
        return
    from scipy.linalg.lapack import dposv

    _dposv = dposv  # every later call goes to LAPACK directly


_lazy_dposv = _dposv


def solve_box_qp(H: np.ndarray, g: np.ndarray, bound: float, max_iter: int = 8,
                 warm: np.ndarray | None = None,
                 primal_max_iter: int = 200) -> tuple[np.ndarray | None, int, np.ndarray | None]:
    """Exact minimiser of ½ xᵀ H x + gᵀ x subject to |x_j| ≤ bound (H positive definite).

    1. Without a warm start: the unconstrained minimiser, returned when it lies
       in the box (it then satisfies the KKT conditions exactly).
    2. The primal-dual active-set method (Hintermüller, Ito & Kunisch, SIAM J.
       Optim. 13(3):865-888, 2002) from the warm start (e.g. the previous
       sample's active bounds, shifted) or from the bounds the unconstrained
       minimiser violates. It stops when the predicted active set repeats,
       which is exactly the KKT conditions: the free variables solve
       H_FF x_F = −g_F − H_FA x_A and lie in the box, and the multipliers
       λ = −(H x + g) of the active bounds have the right sign (λ ≥ 0 at +bound,
       ≤ 0 at −bound).
    3. If it does not repeat within ``max_iter`` (it can cycle when H is not an
       M-matrix), the primal active-set method (:func:`_primal_active_set`)
       from the last iterate clipped to the box, which terminates for strictly
       convex QPs, within ``primal_max_iter`` iterations (else the solve fails).

    Returns
    -------
    x : ndarray or None
        None only if every method failed (a singular H).
    iterations : int
        Active-set iterations (0: the unconstrained minimiser was optimal).
    state : ndarray or None
        +1 / −1 where x is at ±bound, 0 where it is free (a warm start for the next solve).
    """
    if warm is None:
        _, x, info = _dposv(H, -g)
        if info != 0:
            return None, 0, None
        state = (x > bound).astype(float) - (x < -bound)
        if not state.any():
            return x, 0, state
    else:
        state = warm
    n = len(g)
    for it in range(1, max_iter + 1):
        free = state == 0.0
        nfree = np.count_nonzero(free)  # (cheaper than .any()/.all() on tiny arrays)
        x = state * bound
        if nfree == n:
            _, x, info = _dposv(H, -g)
            if info != 0:
                return None, it, None
        elif nfree:
            Hf = H[free]
            _, xf, info = _dposv(Hf[:, free], -g[free] - Hf @ x)
            if info != 0:
                return None, it, None
            x[free] = xf
        y = x - (H @ x + g)  # x + λ, with λ = −(H x + g) on the active bounds
        y[free] = x[free]  # λ = 0 on the free variables
        new_state = (y > bound) * 1.0 - (y < -bound)
        if new_state.tobytes() == state.tobytes():
            return x, it, state
        state = new_state
    return _primal_active_set(H, g, bound, np.clip(x, -bound, bound), primal_max_iter)


def _primal_active_set(H: np.ndarray, g: np.ndarray, bound: float, x: np.ndarray, max_iter: int = 200):
    """Primal active-set method for the box QP from a feasible x (Nocedal & Wright, Alg. 16.3).

    Finite for a strictly convex QP: every step either reaches the minimiser on
    the current working set or adds a blocking bound; a bound whose multiplier
    has the wrong sign is dropped only at such a minimiser.
    """
    state = np.where(x >= bound, 1.0, np.where(x <= -bound, -1.0, 0.0))
    for it in range(1, max_iter + 1):
        free = state == 0.0
        target = x.copy()
        if free.any():
            Hf = H[free]
            fixed = ~free
            _, xf, info = _dposv(Hf[:, free], -g[free] - Hf[:, fixed] @ x[fixed])
            if info != 0:
                return None, it, None
            target[free] = xf
        p = target - x
        if np.abs(p).max() <= 1e-13 * max(1.0, bound):
            lam = -(H @ x + g) * state  # ≥ 0 where the bound is rightly active
            lam[free] = np.inf
            j = int(np.argmin(lam))
            if lam[j] >= -1e-12 * max(1.0, float(np.abs(g).max())):
                return x, it, state
            state[j] = 0.0
            continue
        alpha, block = 1.0, -1
        for i in np.flatnonzero(free & (p != 0)):
            lim = (bound - x[i]) / p[i] if p[i] > 0 else (-bound - x[i]) / p[i]
            if lim < alpha:
                alpha, block = lim, i
        x = x + alpha * p
        if block >= 0:
            x[block] = bound if p[block] > 0 else -bound
            state[block] = 1.0 if p[block] > 0 else -1.0
    return None, max_iter, None


def solve_box_qp_soft(H: np.ndarray, g: np.ndarray, bound: float, A: np.ndarray, f: np.ndarray, limit: float,
                      rho: float, x: np.ndarray, max_passes: int = 30) -> np.ndarray | None:
    """Minimiser of ½ xᵀ H x + gᵀ x + rho Σ_j max(0, |a_jᵀ x + f_j| − limit)² subject to |x_i| ≤ bound.

    The soft output limit of the MPCs (``implementation.current_limit``: A x + f the predicted currents).
    The penalty is convex and piecewise quadratic: on the rows j that violate the limit (sign s_j) it is
    rho (a_jᵀ x + f_j − s_j limit)², elsewhere 0. From ``x`` (the box QP's minimiser without the penalty),
    each pass takes the violating rows S at x, solves the box QP of that quadratic exactly
    (:func:`solve_box_qp`) for x̂, and returns x̂ when its own violating rows are S (then x̂ satisfies the
    KKT conditions of the penalised problem); otherwise it moves from x toward x̂ by the longest step of
    1, 1/2, 1/4, ... that lowers the penalised cost (a damped semismooth Newton step: no cycling) and goes on.
    None when no pass settles within ``max_passes`` (or a box QP fails): the caller solves it otherwise.
    """
    def rows_of(z):
        r = A @ z + f
        return (r > limit) * 1.0 - (r < -limit)

    def cost(z):
        over = np.maximum(np.abs(A @ z + f) - limit, 0.0)
        return 0.5 * z @ (H @ z) + g @ z + rho * (over @ over)

    sign = rows_of(x)
    for _ in range(max_passes):
        rows = sign != 0
        if not rows.any():
            return x
        As = A[rows]
        xh, _, _ = solve_box_qp(H + (2.0 * rho) * (As.T @ As), g - (2.0 * rho) * (As.T @ (sign[rows] * limit - f[rows])),
                                bound)
        if xh is None:
            return None
        sign_h = rows_of(xh)
        if np.array_equal(sign_h, sign):
            return xh
        d, c0, t = xh - x, cost(x), 1.0
        while t > 1e-6 and cost(x + t * d) >= c0:
            t *= 0.5
        if t <= 1e-6:
            return None
        x = x + t * d
        sign = rows_of(x)
    return None
