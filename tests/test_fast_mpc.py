"""The fast MPC path against the CVXPY formulation it replaces (issue 3).

Sources of the reference values:
- ``CvxpyMPC`` is the DPP CVXPY formulation (the source of truth), solved by
  Clarabel at tight tolerances; the fast u_mpc must equal it within 1e-6 V at
  many states, constrained cases included.
- The box-QP solver is checked against exhaustive enumeration of active sets
  (for n = 4 all 3^4 patterns), an independent exact method.
- ``FastCondensedQP`` is checked against the generic ``CondensedQP`` built from
  explicit matrix powers.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
import independent as ind  # noqa: E402

from mpcsmc_cli.controllers.mpc import (
    CondensedQP,
    CvxpyMPC,
    FastCondensedQP,
    MPCCore,
    _primal_active_set,
    prediction_model,
    reference_targets,
    solve_box_qp,
    state_weights,
)
from mpcsmc_cli.reference import sample_reference
from mpcsmc_cli.scenario import load_scenario

CASES = [
    ("paper", []),
    ("paper", ["mpc.tracking=output"]),
    ("authority", []),
    ("authority", ["mpc.tracking=output"]),
    ("paper", ["mpc.linearization=constant"]),
    ("paper", ["mpc.Np=7", "mpc.Nc=3", "mpc.R=0.001"]),
]


def _states(sc, n, rng):
    """Random states over the range the paper's runs visit (θ, ω in ±15, i in ±30 A) and sample indices."""
    xs = rng.uniform(-1, 1, size=(n, 3)) * [15.0, 15.0, 30.0]
    ks = rng.integers(0, sc.n_steps, size=n)
    return xs, ks


def _both_qps(name, overrides):
    """(scenario, targets, FastCondensedQP, its scaled targets, the generic CondensedQP) of a case."""
    sc = load_scenario(name, overrides)
    ref = sample_reference(sc.reference, sc.simulation.Ts, sc.n_steps + sc.mpc.Np + 1)
    targets = reference_targets(ref, sc.plant)
    fast = FastCondensedQP(sc)
    scaled = fast.scaled_targets(targets)
    generic = CondensedQP(sc.mpc.Np, sc.mpc.Nc, state_weights(sc.mpc), sc.mpc.R)
    return sc, targets, fast, scaled, generic


@pytest.mark.parametrize("name,overrides", CASES)
def test_fast_condensed_qp_equals_generic(name, overrides):
    sc, targets, fast, scaled, generic = _both_qps(name, overrides)
    rng = np.random.default_rng(0)
    for x0, k in zip(*_states(sc, 50, rng)):
        xref = targets[k + 1 : k + 1 + sc.mpc.Np]
        Ad, Bd, c = prediction_model(x0, sc.plant, sc.mpc, sc.simulation.Ts)
        H1, g1, _, _ = generic.build(Ad, Bd, c, x0, xref)
        H2, g2 = fast.build(tuple(x0), scaled[:, k + 1 : k + 1 + sc.mpc.Np])
        np.testing.assert_allclose(H2, H1, rtol=1e-10, atol=1e-12 * np.abs(H1).max())
        np.testing.assert_allclose(g2, g1, rtol=1e-10, atol=1e-10 * max(1.0, np.abs(g1).max()))


@pytest.mark.parametrize("name,overrides", CASES)
def test_fast_moves_equal_cvxpy_solve(name, overrides):
    sc = load_scenario(name, overrides)
    ref = sample_reference(sc.reference, sc.simulation.Ts, sc.n_steps + sc.mpc.Np + 1)
    core = MPCCore(sc, ref)
    cvx = CvxpyMPC(sc.mpc.Np, sc.mpc.Nc, state_weights(sc.mpc), sc.mpc.R, core.Bd, sc.actuator.u_max)
    rng = np.random.default_rng(1)
    xs, ks = _states(sc, 25, rng)
    xs = np.vstack([xs, np.zeros((1, 3))])  # the rest state too
    ks = np.append(ks, 0)
    n_constrained = n_free = 0
    for x0, k in zip(xs, ks):
        U_fast = core.solve_moves(int(k), tuple(x0))
        Ad, Bd, c = core.model(x0)
        U_ref, status = cvx.solve(Ad, c, x0, core.targets[k + 1 : k + 1 + sc.mpc.Np])
        assert status == "optimal"
        assert abs(U_fast[0] - U_ref[0]) <= 1e-6, (x0, k, U_fast[0], U_ref[0])
        # later moves barely change the cost (an ill-conditioned direction), so they are
        # compared through the objective: the exact solve is never worse than Clarabel's
        H, g = core.qp.build(tuple(x0), core.scaled_targets[:, k + 1 : k + 1 + sc.mpc.Np])
        J_fast = 0.5 * U_fast @ H @ U_fast + g @ U_fast
        J_ref = 0.5 * U_ref @ H @ U_ref + g @ U_ref
        assert J_fast <= J_ref + 1e-9 * max(1.0, abs(J_ref))
        if np.abs(U_fast).max() >= sc.actuator.u_max - 1e-9:
            n_constrained += 1
        else:
            n_free += 1
        core._warm = None  # each state on its own: no warm start from an unrelated state
    assert n_constrained > 0  # the box is active in some cases


def test_box_qp_matches_enumeration():
    rng = np.random.default_rng(2)
    for _ in range(200):
        A = rng.normal(size=(4, 4))
        H = A @ A.T + 0.05 * np.eye(4)
        g = rng.normal(size=4) * rng.choice([0.3, 3.0, 30.0])
        expected = ind.box_qp_by_enumeration(H, g, 1.0)
        x, _, _ = solve_box_qp(H, g, 1.0)
        np.testing.assert_allclose(x, expected, atol=1e-10)
        y, _, _ = _primal_active_set(H, g, 1.0, np.zeros(4))
        np.testing.assert_allclose(y, expected, atol=1e-10)
        # a deliberately wrong warm start must still give the optimum
        z, _, _ = solve_box_qp(H, g, 1.0, warm=np.array([1.0, -1.0, 1.0, -1.0]))
        np.testing.assert_allclose(z, expected, atol=1e-10)


def test_closed_loop_fast_equals_cvxpy_backend():
    """Two seconds of the paper hybrid with both solvers give the same trajectory."""
    from mpcsmc_cli.simulation import simulate

    fast = simulate(load_scenario("paper", ["simulation.T=2"]), "hybrid")
    slow = simulate(load_scenario("paper", ["simulation.T=2", "mpc.solver=cvxpy"]), "hybrid")
    assert np.abs(fast.trajectory["u_mpc"] - slow.trajectory["u_mpc"]).max() < 1e-5
    assert fast.metrics["ISE"] == pytest.approx(slow.metrics["ISE"], rel=1e-8)
