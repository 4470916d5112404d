"""mpc_c.c's own G.T @ G and coef @ basis (``mpc_c_gram_fma``, ``mpc_c_gemm_fma``) and its libm tanh over an
array, against what they stand in for, to the bit.

Sources of the reference values: numpy's ``@`` itself (its OpenBLAS dsyrk and dgemm, which the C build
called until issue 26 item 4 and which the numpy path of the fast MPC still calls) and ``math.tanh``
(libm's tanh, what ``controllers.base.libm_tanh`` computed element by element). The whole runs on the
C solve against the numpy path are in test_c_mpc.py (they run with these kernels on wherever the
check below turns them on).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mpcsmc_cli.controllers import mpc_c
from mpcsmc_cli.controllers.base import libm_tanh
from mpcsmc_cli.controllers.mpc import MPCCore
from mpcsmc_cli.reference import sample_reference
from mpcsmc_cli.scenario import load_scenario

BE = mpc_c.backend()
pytestmark = pytest.mark.skipif(BE is None, reason="no C compiler or no numpy/scipy OpenBLAS here")
needs_fma = pytest.mark.skipif(BE is None or not BE.has_fma, reason="no AVX2/FMA here: the kernels stay off")


def _rand(rng, *shape):
    return rng.standard_normal(shape) * 10.0 ** rng.uniform(-6.0, 6.0, shape)


@needs_fma
@pytest.mark.parametrize("ng,nc", [(60, 10), (20, 5), (3, 2), (21, 7), (40, 8), (40, 9), (100, 30), (256, 10),
                                   (120, 50)])
def test_gram_equals_numpys_gt_g_to_the_bit(ng, nc):
    """Entries of both signs over twelve decades, so that any other summation order shows."""
    rng = np.random.default_rng(ng * 1000 + nc)
    for _ in range(100):
        G = _rand(rng, ng, nc)
        assert mpc_c.gram(BE, G).tobytes() == (G.T @ G).tobytes()


@needs_fma
@pytest.mark.parametrize("ncol", [3, 4, 5, 9, 12, 22, 23, 102])
def test_gemm_equals_numpys_product_to_the_bit(ncol):
    rng = np.random.default_rng(ncol)
    for _ in range(100):
        A, B = _rand(rng, 9, 7), _rand(rng, 7, ncol)
        assert mpc_c.gemm(BE, A, B).tobytes() == (A @ B).tobytes()


@needs_fma
def test_the_check_refuses_a_shape_where_openblas_sums_otherwise():
    """Beyond GEMM_Q rows OpenBLAS's dsyrk sums G in two blocks: the sequential sum differs there, the
    check itself sees it (not only the size gate), and such a problem keeps the OpenBLAS calls."""
    assert not mpc_c._kernels_agree(BE, 300, 10, 22)
    assert not BE.kernels_agree(300, 10, 22)
    assert BE.kernels_agree(60, 10, 22)


@needs_fma
def test_the_paper_problem_takes_the_own_kernels():
    """The paper's MPC (Np 20, Nc 10, state tracking: G is 60 x 10) runs on them, so the whole-run tests of
    test_c_mpc.py exercise them."""
    sc = load_scenario("paper", [])
    ref = sample_reference(sc.reference, sc.simulation.Ts, sc.n_steps + sc.mpc.Np + 1)
    core = MPCCore(sc, ref)
    assert core._c is not None and core._c.problem.struct.own_kernels == 1


def test_libm_tanh_in_c_equals_math_tanh():
    rng = np.random.default_rng(26)
    x = np.concatenate([rng.standard_normal(200_000) * 10.0 ** rng.uniform(-12.0, 3.0, 200_000),
                        [0.0, -0.0, 5e-324, -5e-324, 1e-300, 19.0, 20.0, 22.0, -710.0, math.inf, -math.inf]])
    assert mpc_c.tanh_kernel() is not None
    got = libm_tanh(x)
    want = np.array([math.tanh(v) for v in x.tolist()])
    assert got.tobytes() == want.tobytes()
    assert math.isnan(libm_tanh(np.array([math.nan]))[0])
