"""The fast MPC's per-sample solve in C (``mpc_c.c``), bit-identical to the numpy path.

``mpc_c.c`` is :meth:`FastCondensedQP.build <mpcsmc_cli.controllers.mpc.FastCondensedQP.build>` and
:func:`~mpcsmc_cli.controllers.qp.solve_box_qp` written in C with the same arithmetic: the scalar
recurrences in the order Python evaluates them (no fused multiply-add), the accumulations as
sequential sums, and every matrix product and Cholesky solve through the very BLAS/LAPACK routine,
with the same arguments, that numpy's ``@`` and ``scipy.linalg.lapack.dposv`` call (numpy's and
scipy's OpenBLAS, found in the libraries they loaded and passed in as function pointers). The moves,
and so every run, are the numpy path's to the bit; what changes is the per-sample cost (one C call
instead of some forty numpy calls), the primal active-set fallback of the box QP included.

The library is compiled with the system C compiler (``$CC``, else ``cc``) on first use, before any
closed loop starts, and cached in the user's cache (:func:`mpcsmc_cli.controllers.compiled.cache_base`,
``~/.cache/mpcsmc/cmpc``, never beside the sources), keyed by the C source, the flags, the compiler
and the two libraries' paths. Without a compiler, without numpy's and scipy's OpenBLAS (another
BLAS build), or if a self-check of the loaded library against the numpy path fails, :func:`backend`
returns None and the MPC solves with numpy: the same results either way.

Two products, ``G.T @ G`` (numpy: OpenBLAS dsyrk) and ``coef @ basis`` (dgemm), run in the library's own
AVX2/FMA loops (``mpc_c_gram_fma``, ``mpc_c_gemm_fma``): OpenBLAS's Haswell dgemm kernel sums each
element sequentially with fused multiply-adds from zero when the inner dimension is at most its
GEMM_Q (256), and so do they, without the library call's fixed cost. They are used for a problem only
where :meth:`Backend.kernels_agree` finds them equal to numpy's ``@`` to the bit on random matrices of
its shapes (another CPU, another OpenBLAS kernel: the OpenBLAS calls stay). The library also has
libm's tanh over an array (:func:`tanh_kernel`, for :func:`mpcsmc_cli.controllers.base.libm_tanh`).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np

SOURCE = Path(__file__).with_name("mpc_c.c")
FLAGS = ("-std=c99", "-O2", "-ffp-contract=off", "-fno-fast-math", "-fPIC", "-shared")
STATUS_FAILED, STATUS_SOLVED = 0, 1
#: The OpenBLAS symbols numpy's matmul and scipy's f2py dposv call (numpy >= 2 wheels: ILP64 with the
#: ``64_`` suffix; scipy's wheels: LP64).
NUMPY_SYMBOLS = ("scipy_cblas_dgemm64_", "scipy_cblas_dgemv64_", "scipy_cblas_dsyrk64_", "scipy_cblas_ddot64_")
SCIPY_SYMBOL = "scipy_dposv_"

#: ``mpc_c_args`` of ``mpc_c.c``: θ, ω, i, the held c1 term, k (written every sample), then the problem,
#: the warm start and the moves (written once)
ARGS = struct.Struct("@4dq3P")
SAMPLE = struct.Struct("@4dq")
_P = ctypes.POINTER
_d, _i64 = ctypes.c_double, ctypes.c_int64


class Problem(ctypes.Structure):
    """``mpc_c_problem`` of ``mpc_c.c`` (the same fields in the same order)."""

    _fields_ = ([(name, ctypes.c_void_p) for name in ("dgemm", "dgemv", "dsyrk", "ddot", "dposv")]
                + [(name, _i64) for name in ("Np", "Nc", "nr", "ncol", "nG", "max_iter", "max_primal", "online",
                                                 "ntargets")]
                + [(name, _d) for name in ("Ts", "m01", "m10", "m11", "st", "so", "si", "u_max", "fc", "fs", "b", "J",
                                           "m00_const", "c1_const")]
                + [(name, _P(_d)) for name in ("coef", "basis")]
                + [(name, _P(_i64)) for name in ("flat_G", "flat_F")]
                + [(name, _P(_d)) for name in ("R2", "targets", "Z", "G", "err", "H", "g", "x", "y", "rhs", "a", "hx",
                                               "sub", "state", "newstate", "target", "step", "xfix")]
                + [(name, _P(_i64)) for name in ("idx", "fixed")]
                + [("own_kernels", _i64), ("Hwork", _P(_d))])


def _loaded_library_with(symbol: str) -> str | None:
    """The path of the shared library loaded in this process that exports ``symbol`` (Linux), or None."""
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        return None
    seen = []
    for line in maps.splitlines():
        path = line.split(None, 5)[-1] if line.count(" ") >= 5 else ""
        if "openblas" in path and path.endswith(".so") or ".so." in path and "openblas" in path:
            if path not in seen:
                seen.append(path)
    for path in seen:
        try:
            if hasattr(ctypes.CDLL(path), symbol):
                return path
        except OSError:
            continue
    return None


def routines() -> tuple[dict[str, int], str, str] | None:
    """The addresses of the routines numpy and scipy call, and the two libraries' paths (None: not found)."""
    import scipy.linalg.lapack  # noqa: F401 (loads scipy's OpenBLAS, as qp.prepare does)

    np_lib, sp_lib = _loaded_library_with(NUMPY_SYMBOLS[0]), _loaded_library_with(SCIPY_SYMBOL)
    if np_lib is None or sp_lib is None:
        return None
    npl, spl = ctypes.CDLL(np_lib), ctypes.CDLL(sp_lib)
    names = ("dgemm", "dgemv", "dsyrk", "ddot")
    try:
        addr = {n: ctypes.cast(getattr(npl, s), ctypes.c_void_p).value for n, s in zip(names, NUMPY_SYMBOLS)}
        addr["dposv"] = ctypes.cast(getattr(spl, SCIPY_SYMBOL), ctypes.c_void_p).value
    except AttributeError:
        return None
    return addr, np_lib, sp_lib


def _compiler() -> list[str] | None:
    from mpcsmc_cli.errors import InputError
    from mpcsmc_cli.exec.toolchain import compiler

    try:
        return compiler()
    except InputError:
        return None


def library_path(cc: list[str], np_lib: str, sp_lib: str) -> Path:
    """Where the compiled library is cached for this source, these flags, this compiler and these libraries."""
    from mpcsmc_cli.controllers.compiled import cache_base

    key = hashlib.sha256()
    exe = shutil.which(cc[0]) or cc[0]
    try:
        st = os.stat(exe)
        stamp = f"{st.st_size}:{st.st_mtime_ns}"
    except OSError:
        stamp = ""
    for part in (SOURCE.read_bytes(), " ".join(FLAGS).encode(), " ".join(cc).encode(), exe.encode(), stamp.encode(),
                 np_lib.encode(), sp_lib.encode(), sys.platform.encode()):
        key.update(part)
        key.update(b"\0")
    return cache_base() / "cmpc" / f"mpc-c-{key.hexdigest()[:24]}.so"


def compile_library(cc: list[str], out: Path) -> Path | None:
    """Compile ``mpc_c.c`` into ``out`` (written to a temporary name, then moved); None when it fails."""
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(f"{out.stem}.{os.getpid()}.tmp.so")
        proc = subprocess.run([*cc, *FLAGS, "-o", str(tmp), str(SOURCE), "-lm"], capture_output=True, text=True,
                              timeout=120)
        if proc.returncode != 0 or not tmp.exists():
            tmp.unlink(missing_ok=True)
            return None
        os.replace(tmp, out)
    except (OSError, subprocess.SubprocessError):
        return None
    return out


class Backend:
    """The loaded library and the routines' addresses (one per process)."""

    def __init__(self, lib: ctypes.CDLL, addr: dict[str, int], path: Path):
        self.lib, self.addr, self.path = lib, addr, path
        self.step = lib.mpc_c_step
        self.step.argtypes = [ctypes.c_void_p, _d, _d, _d, _i64, _d, ctypes.c_void_p, ctypes.c_void_p]
        self.step.restype = ctypes.c_int
        self.step_args = lib.mpc_c_step_args
        self.step_args.argtypes = [ctypes.c_void_p]
        self.step_args.restype = ctypes.c_int
        self.build = lib.mpc_c_build
        self.build.argtypes = [ctypes.c_void_p, _d, _d, _d, _i64, _d]
        self.build.restype = None
        self.solve = lib.mpc_c_solve
        self.solve.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
        self.solve.restype = ctypes.c_int
        self.batch = lib.mpc_c_batch
        self.batch.argtypes = [ctypes.c_void_p, _i64, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, _i64,
                               ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
        self.batch.restype = None
        self.gemm_fma = lib.mpc_c_gemm_fma
        self.gemm_fma.argtypes = [_i64, _i64, _i64, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
        self.gemm_fma.restype = None
        self.gram_fma = lib.mpc_c_gram_fma
        self.gram_fma.argtypes = [_i64, _i64, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
        self.gram_fma.restype = None
        self.tanh = lib.mpc_c_tanh
        self.tanh.argtypes = [_i64, ctypes.c_void_p, ctypes.c_void_p]
        self.tanh.restype = None
        #: whether the CPU has the AVX2 and fused multiply-add of gemm_fma and gram_fma (else they are never used)
        self.has_fma = bool(lib.mpc_c_has_fma())
        self._kernels_ok: dict[tuple[int, int, int], bool] = {}

    def kernels_agree(self, nG: int, Nc: int, ncol: int) -> bool:
        """Whether ``mpc_c_gram_fma`` and ``mpc_c_gemm_fma`` give numpy's ``G.T @ G`` (G: nG x Nc) and
        ``coef @ basis`` ((9, 7) @ (7, ncol)) to the bit here, on random matrices of those shapes (entries
        of both signs over twelve decades: a summation order other than OpenBLAS's shows at once).

        False without FMA, and for nG above 256 (OpenBLAS's Haswell GEMM_Q: its dsyrk then sums G in
        blocks of rows, which a sequential sum does not give); one check per shape and process.
        """
        key = (nG, Nc, ncol)
        if key not in self._kernels_ok:
            self._kernels_ok[key] = self.has_fma and 2 <= nG <= GEMM_Q and Nc >= 2 and \
                _kernels_agree(self, nG, Nc, ncol)
        return self._kernels_ok[key]


#: OpenBLAS's DGEMM_DEFAULT_Q for Haswell (param.h): the longest inner dimension its dgemm kernel sums in one pass
GEMM_Q = 256
KERNEL_CHECKS = 64
#: how far the kernels' buffers (basis, Z, G) extend past their data (``SLACK`` of mpc_c.c)
SLACK = 8


def padded_row(Nc: int) -> int:
    """The row length of ``mpc_c_gram_fma``'s tiles: Nc rounded up to a multiple of 8."""
    return -(-Nc // 8) * 8


def _kernels_agree(be: Backend, nG: int, Nc: int, ncol: int) -> bool:
    rng = np.random.default_rng(20261225)

    def rand(*shape):
        return rng.standard_normal(shape) * 10.0 ** rng.uniform(-6.0, 6.0, shape)

    for _ in range(KERNEL_CHECKS):
        G, coef, basis = rand(nG, Nc), rand(9, 7), rand(7, ncol)
        if gram(be, G).tobytes() != (G.T @ G).tobytes() or gemm(be, coef, basis).tobytes() != (coef @ basis).tobytes():
            return False
    return True


def slack(a: np.ndarray) -> np.ndarray:
    """A C-contiguous copy of ``a`` in a buffer :data:`SLACK` doubles longer (what the kernels read past an end)."""
    buf = np.zeros(a.size + SLACK)
    buf[: a.size] = a.ravel()
    return buf


def gram(be: Backend, G: np.ndarray) -> np.ndarray:
    """``mpc_c_gram_fma``'s G.T @ G (for the checks)."""
    nG, Nc = G.shape
    H, work, Gs = np.empty((Nc, Nc)), np.empty(padded_row(Nc) ** 2), slack(G)
    be.gram_fma(nG, Nc, Gs.ctypes.data, H.ctypes.data, work.ctypes.data)
    return H


def gemm(be: Backend, A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``mpc_c_gemm_fma``'s A @ B (for the checks)."""
    (m, kk), n = A.shape, B.shape[1]
    C, As, Bs = np.empty(m * n + SLACK), np.ascontiguousarray(A, dtype=float), slack(B)
    be.gemm_fma(m, n, kk, As.ctypes.data, Bs.ctypes.data, C.ctypes.data)
    return C[: m * n].reshape(m, n)


_BACKEND: list = []  # [Backend or None] once looked up


def backend() -> Backend | None:
    """The C backend of this process (compiled or loaded from the cache on first call), or None for numpy."""
    if _BACKEND:
        return _BACKEND[0]
    _BACKEND.append(_make_backend())
    return _BACKEND[0]


def _make_backend() -> Backend | None:
    if not sys.platform.startswith("linux"):
        return None
    cc = _compiler()
    if cc is None:
        return None
    found = routines()
    if found is None:
        return None
    addr, np_lib, sp_lib = found
    path = library_path(cc, np_lib, sp_lib)
    if not path.exists() and compile_library(cc, path) is None:
        return None
    try:
        lib = ctypes.CDLL(str(path))
    except OSError:
        return None
    return Backend(lib, addr, path)


class CProblem:
    """One fast MPC's QP data in the C struct, with its work arrays (kept alive here)."""

    def __init__(self, be: Backend, qp, u_max: float, scaled_targets: np.ndarray, max_iter: int, max_primal: int):
        self.be = be
        Np, Nc = qp.Np, qp.Nc
        nr = len(qp.rows)
        self.Np, self.Nc = Np, Nc
        arrays = self._arrays = {}

        def arr(name, shape, dtype=float, value=None):
            a = np.zeros(shape, dtype=dtype) if value is None else np.ascontiguousarray(value, dtype=dtype).copy()
            arrays[name] = a
            return a

        self.coef = arr("coef", (9, 7), value=qp._coef)
        # basis, Z and G in buffers SLACK doubles longer: the kernels' last vectors run past their ends
        basis = arrays["basis"] = slack(np.asarray(qp._basis, dtype=float))
        self.basis = basis[: basis.size - SLACK].reshape(7, qp.ncol)
        arr("flat_G", None, np.int64, np.ravel(qp.flat_G))
        arr("flat_F", None, np.int64, np.ravel(qp.flat_F))
        arr("R2", None, float, qp.R2)
        self.targets = arr("targets", None, float, scaled_targets)
        nG = qp.flat_G.size // Nc if Nc else 0
        for name, size in (("Z", 9 * qp.ncol + SLACK), ("G", max(nG * Nc, 1) + SLACK), ("err", max(nr * Np, 1)), ("H", Nc * Nc),
                           ("g", Nc), ("x", Nc), ("y", Nc), ("rhs", Nc), ("a", Nc * Nc), ("hx", Nc),
                           ("sub", Nc * Nc), ("state", Nc), ("newstate", Nc), ("target", Nc), ("step", Nc),
                           ("xfix", Nc)):
            arr(name, size)
        arr("Hwork", max(padded_row(Nc) ** 2, 1))
        arr("idx", Nc, np.int64)
        arr("fixed", Nc, np.int64)
        p = qp.p
        online = qp.online
        m00c, c1c = (0.0, 0.0) if online else qp._speed_row(0.0, None)
        st, so, si = (float(v) for v in qp.scale)
        fields = dict(be.addr, Np=Np, Nc=Nc, nr=nr, ncol=qp.ncol, nG=nG, max_iter=max_iter, max_primal=max_primal,
                      online=int(online),
                      ntargets=self.targets.shape[1] if self.targets.ndim == 2 else 0, Ts=qp.Ts, m01=qp.m01,
                      m10=qp.m10, m11=qp.m11, st=st, so=so, si=si, u_max=float(u_max),
                      fc=float(p.friction_coulomb), fs=float(p.friction_slope), b=float(p.b), J=float(p.J),
                      m00_const=float(m00c), c1_const=float(c1c))
        # G.T @ G and coef @ basis without the OpenBLAS calls where their bits are OpenBLAS's here
        fields.update(own_kernels=int(be.kernels_agree(nG, Nc, qp.ncol)))
        s = self.struct = Problem(**fields)
        for name, a in arrays.items():
            setattr(s, name, a.ctypes.data_as(_P(_i64) if a.dtype == np.int64 else _P(_d)))
        self.ptr = ctypes.addressof(s)
        self.H = arrays["H"].reshape(Nc, Nc)
        self.g = arrays["g"]


def tanh_kernel():
    """``mpc_c_tanh`` (libm's tanh over an array, :func:`math.tanh`'s bits) of this process's backend, or None
    (no backend, or ``MPCSMC_COMPILED=0`` before it was made)."""
    if not _BACKEND:
        import mpcsmc_cli.controllers.compiled as compiled

        if not compiled.use_c():
            return None
    be = backend()
    return be.tanh if be is not None else None


def self_check(cp: CProblem, qp, u_max: float, scaled_targets: np.ndarray, max_iter: int, max_primal: int,
               states) -> bool:
    """True when the C build and solve equal numpy's to the bit at the given (θ, ω, i, k) samples."""
    from mpcsmc_cli.controllers.qp import solve_box_qp

    be, Nc = cp.be, cp.Nc
    Np = qp.Np
    U = np.zeros(Nc)
    state = np.zeros(Nc)
    for theta, omega, current, k in states:
        H, g = qp.build((theta, omega, current), scaled_targets[:, k + 1 : k + 1 + Np], 0.0)
        be.build(cp.ptr, theta, omega, current, k, 0.0)
        if H.tobytes() != cp.H.tobytes() or g.tobytes() != cp.g.tobytes():
            return False
        x, _, st = solve_box_qp(H, g, u_max, max_iter=max_iter, warm=None, primal_max_iter=max_primal)
        status = be.solve(cp.ptr, None, U.ctypes.data, state.ctypes.data)
        if (status == STATUS_SOLVED) != (x is not None):
            return False
        if x is not None and (x.tobytes() != U.tobytes() or st.tobytes() != state.tobytes()):
            return False
    return True


def check_samples(qp, scaled_targets: np.ndarray, u_max: float, n: int = 4) -> list[tuple[float, float, float, int]]:
    """A few (θ, ω, i, k) samples for :func:`self_check`: fixed pseudo-random states over the range a run
    visits, some far enough out that bounds are active."""
    rng = np.random.default_rng(2026)
    klast = max(scaled_targets.shape[1] - 1 - qp.Np, 0)
    out = []
    for j in range(n):
        theta, omega, current = rng.uniform(-1.0, 1.0, 3) * [15.0, 15.0, 30.0] * (0.1 if j % 2 else 1.0)
        out.append((float(theta), float(omega), float(current), int(rng.integers(0, klast + 1))))
    return out
