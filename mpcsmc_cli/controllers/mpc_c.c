/* The fast MPC's per-sample build and box-QP solve in C, bit for bit the numpy path's arithmetic.
 *
 * FastCondensedQP.build and qp.solve_box_qp (mpcsmc_cli/controllers/mpc.py, qp.py) written out:
 * the scalar recurrences in double arithmetic in the order Python evaluates them (compiled with
 * -ffp-contract=off: no fused multiply-add), np.add.accumulate as sequential sums, the gathers,
 * and every matrix product and Cholesky solve through the very routine numpy or scipy calls for
 * that shape, with the same arguments: numpy's matmul calls its OpenBLAS (cblas dgemm, dsyrk for
 * G.T @ G with the upper triangle copied down, dgemv for a matrix times a vector, ddot added to a
 * zero for a 1 x n times n, a plain loop for the degenerate shapes), scipy.linalg.lapack.dposv
 * calls scipy's OpenBLAS dposv on a column-major copy with uplo "U". The routines come in as
 * function pointers (mpc_c.py finds them in the libraries numpy and scipy loaded), so this file
 * links nothing but libm (tanh, as math.tanh calls it). Two of the products, G.T @ G and
 * coef @ basis, have their own vector loops below with OpenBLAS's Haswell kernel's bits (used where
 * mpc_c.py's check against numpy's matmul agrees, own_kernels): the library calls' fixed cost was
 * most of a sample's solve in a batch.
 *
 * The primal active-set fallback of solve_box_qp (qp._primal_active_set, where the primal-dual
 * iteration did not settle) is here too, with numpy's semantics for what it uses: np.clip, the
 * NaN-propagating max of |p| and |g|, argmin's first minimum (or first NaN), Python's max(1.0, v).
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

typedef int64_t bint64;  /* numpy's OpenBLAS is ILP64 */

typedef void (*dgemm_t)(int, int, int, bint64, bint64, bint64, double, const double *, bint64, const double *,
                        bint64, double, double *, bint64);
typedef void (*dgemv_t)(int, int, bint64, bint64, double, const double *, bint64, const double *, bint64, double,
                        double *, bint64);
typedef void (*dsyrk_t)(int, int, int, bint64, bint64, double, const double *, bint64, double, double *, bint64);
typedef double (*ddot_t)(bint64, const double *, bint64, const double *, bint64);
typedef void (*dposv_t)(const char *, const int *, const int *, double *, const int *, double *, const int *, int *);

enum { ROW_MAJOR = 101, COL_MAJOR = 102, NO_TRANS = 111, TRANS = 112, UPPER = 121 };
enum { MPC_C_FAILED = 0, MPC_C_SOLVED = 1 };

typedef struct {
    /* routines */
    dgemm_t dgemm;
    dgemv_t dgemv;
    dsyrk_t dsyrk;
    ddot_t ddot;
    dposv_t dposv;
    /* sizes */
    int64_t Np, Nc, nr, ncol, nG, max_iter, max_primal, online, ntargets;
    /* scalars */
    double Ts, m01, m10, m11, st, so, si, u_max;
    double fc, fs, b, J;        /* friction_coulomb, friction_slope, b, J (online model) */
    double m00_const, c1_const; /* the constant model's */
    /* constant data (owned by the caller) */
    double *coef;      /* (9, 7): rows 3-8 constant, rows 0-2 written every sample */
    double *basis;     /* (7, ncol): row 0 constant, rows 1-6 written every sample */
    const int64_t *flat_G, *flat_F;  /* (nG * Nc), (nr * Np) */
    const double *R2;  /* (Nc, Nc) */
    const double *targets;  /* (nr, ntargets): scaled targets of the weighted rows */
    /* work (owned by the caller) */
    double *Z, *G, *err, *H, *g, *x, *y, *rhs, *a, *hx, *sub, *state, *newstate, *target, *step, *xfix;
    int64_t *idx, *fixed;
    /* 1: G.T @ G and coef @ basis by gram_fma and gemm_fma below (OpenBLAS's Haswell kernel's bits, checked
     * against it when the problem is made), 0: through the OpenBLAS calls */
    int64_t own_kernels;
    double *Hwork;       /* mpc_c_gram_fma's tiles (Nc rounded up to a multiple of 8, squared) */
} mpc_c_problem;

/* The products of OpenBLAS's Haswell dgemm kernel (dgemm_kernel_4x8_haswell.S, which its dsyrk drives
 * too), without the library call's fixed cost (the argument checks, the buffer, the packing copies):
 * for a K below OpenBLAS's GEMM_Q (256), one pass of the kernel, which keeps one accumulator per
 * element of C, starts it at zero and adds a[k] * b[k] for k = 0, 1, ... with a fused multiply-add
 * (vfmadd231pd), then stores alpha * acc + C, here 1 * acc + 0 (beta = 0 zeroed C first). So each
 * element is the sequential fused sum below, the same bits whatever the blocking. Whether this
 * machine's OpenBLAS does that is not assumed: mpc_c.py turns these on (own_kernels) only where
 * its check against numpy's matmul on random matrices of the problem's shapes agrees to the bit. */
#if defined(__x86_64__) && defined(__GNUC__)
#include <immintrin.h>
#define HAVE_FMA_KERNELS 1
#define FMA_TARGET __attribute__((target("avx2,fma")))
/* how far the buffers of basis, Z and G extend past their data (mpc_c.py's SLACK) */
#define SLACK 8

/* C (m x n, C-contiguous) = A (m x kk, C-contiguous) @ B (kk x n, C-contiguous): four columns at a time in
 * one vector accumulator, lane by lane the sequential fused sum. The last vector of a row runs past n: B's
 * and C's buffers extend SLACK doubles past their ends (B's extra lanes are read, never used; C's row i
 * spills into row i + 1, which is written after it, and the last into the slack). */
FMA_TARGET void mpc_c_gemm_fma(int64_t m, int64_t n, int64_t kk, const double *A, const double *B, double *C)
{
    int64_t i, j, k;
    for (i = 0; i < m; i++) {
        const double *a = A + i * kk;
        double *c = C + i * n;
        for (j = 0; j + 4 < n; j += 8) {
            __m256d acc0 = _mm256_setzero_pd(), acc1 = acc0;
            for (k = 0; k < kk; k++) {
                const __m256d ak = _mm256_broadcast_sd(a + k);
                acc0 = _mm256_fmadd_pd(ak, _mm256_loadu_pd(B + k * n + j), acc0);
                acc1 = _mm256_fmadd_pd(ak, _mm256_loadu_pd(B + k * n + j + 4), acc1);
            }
            _mm256_storeu_pd(c + j, acc0);
            _mm256_storeu_pd(c + j + 4, acc1);
        }
        if (j < n) {
            __m256d acc = _mm256_setzero_pd();
            for (k = 0; k < kk; k++)
                acc = _mm256_fmadd_pd(_mm256_broadcast_sd(a + k), _mm256_loadu_pd(B + k * n + j), acc);
            _mm256_storeu_pd(c + j, acc);
        }
    }
}

/* H (nc x nc) = G.T @ G for G (ng x nc, C-contiguous, its buffer SLACK doubles longer): tiles of 4 rows by
 * 8 columns of H on or above the diagonal, eight vector accumulators each, lane by lane the sequential
 * fused sum; lanes past nc read the next row of G (or the slack) and are never used. The lower triangle
 * copied from the upper (as numpy's dsyrk call and its copy). work: ldp * ldp doubles, ldp nc rounded up
 * to a multiple of 8. */
FMA_TARGET void mpc_c_gram_fma(int64_t ng, int64_t nc, const double *G, double *H, double *work)
{
    const int64_t ldp = (nc + 7) / 8 * 8;
    int64_t i0, j0, i, j, k;
    for (i0 = 0; i0 < nc; i0 += 4)
        for (j0 = (i0 / 8) * 8; j0 < nc; j0 += 8) {
            __m256d c00 = _mm256_setzero_pd(), c01 = c00, c10 = c00, c11 = c00, c20 = c00, c21 = c00, c30 = c00,
                    c31 = c00;
            for (k = 0; k < ng; k++) {
                const double *g = G + k * nc;
                const __m256d b0 = _mm256_loadu_pd(g + j0), b1 = _mm256_loadu_pd(g + j0 + 4);
                __m256d a = _mm256_broadcast_sd(g + i0);
                c00 = _mm256_fmadd_pd(a, b0, c00);
                c01 = _mm256_fmadd_pd(a, b1, c01);
                a = _mm256_broadcast_sd(g + i0 + 1);
                c10 = _mm256_fmadd_pd(a, b0, c10);
                c11 = _mm256_fmadd_pd(a, b1, c11);
                a = _mm256_broadcast_sd(g + i0 + 2);
                c20 = _mm256_fmadd_pd(a, b0, c20);
                c21 = _mm256_fmadd_pd(a, b1, c21);
                a = _mm256_broadcast_sd(g + i0 + 3);
                c30 = _mm256_fmadd_pd(a, b0, c30);
                c31 = _mm256_fmadd_pd(a, b1, c31);
            }
            {
                double *w = work + i0 * ldp + j0;
                _mm256_storeu_pd(w, c00);
                _mm256_storeu_pd(w + 4, c01);
                _mm256_storeu_pd(w + ldp, c10);
                _mm256_storeu_pd(w + ldp + 4, c11);
                _mm256_storeu_pd(w + 2 * ldp, c20);
                _mm256_storeu_pd(w + 2 * ldp + 4, c21);
                _mm256_storeu_pd(w + 3 * ldp, c30);
                _mm256_storeu_pd(w + 3 * ldp + 4, c31);
            }
        }
    for (i = 0; i < nc; i++) {
        for (j = 0; j < i; j++)
            H[i * nc + j] = work[j * ldp + i];
        for (j = i; j < nc; j++)
            H[i * nc + j] = work[i * ldp + j];
    }
}
#else
#define HAVE_FMA_KERNELS 0
void mpc_c_gemm_fma(int64_t m, int64_t n, int64_t kk, const double *A, const double *B, double *C)
{
    (void)m, (void)n, (void)kk, (void)A, (void)B, (void)C;
}
void mpc_c_gram_fma(int64_t ng, int64_t nc, const double *G, double *H, double *work)
{
    (void)ng, (void)nc, (void)G, (void)H, (void)work;
}
#endif

/* Whether this CPU has the AVX2 and fused multiply-add the two functions above need (else they are never used) */
int mpc_c_has_fma(void)
{
#if HAVE_FMA_KERNELS
    __builtin_cpu_init();
    return __builtin_cpu_supports("fma") && __builtin_cpu_supports("avx2");
#else
    return 0;
#endif
}

/* math.tanh (libm's tanh) of n doubles: what controllers.base.libm_tanh computes element by element */
void mpc_c_tanh(int64_t n, const double *x, double *out)
{
    int64_t i;
    for (i = 0; i < n; i++)
        out[i] = tanh(x[i]);
}

/* numpy's A @ v for an A (m x n) and a contiguous v (n): the dispatch of matmul.c.src. A is C-contiguous
 * (fortran 0), or in Fortran order (fortran 1: given as its transpose, n x m C-contiguous), which is what
 * H[free][:, fixed] is (numpy's advanced index on the second axis returns it so). Either way A's m = 1 and
 * n = 1 cases read the same memory. */
static void matvec(const mpc_c_problem *P, const double *A, int64_t m, int64_t n, const double *v, double *out,
                   int fortran)
{
    int64_t i;
    if (m == 0)
        return;
    if (n == 0) { /* any_zero_dim: the plain loop, zeros */
        for (i = 0; i < m; i++)
            out[i] = 0.0;
        return;
    }
    if (m == 1) { /* scalar_out: DOUBLE_dot, a zero plus cblas_ddot */
        double sum = 0.0;
        sum += P->ddot(n, A, 1, v, 1);
        out[0] = sum;
        return;
    }
    if (n == 1) { /* scalar_vec: the plain loop */
        for (i = 0; i < m; i++) {
            out[i] = 0.0;
            out[i] += A[i] * v[0];
        }
        return;
    }
    if (fortran)
        P->dgemv(ROW_MAJOR, TRANS, n, m, 1.0, A, m, v, 1, 0.0, out, 1);
    else
        P->dgemv(COL_MAJOR, TRANS, n, m, 1.0, A, n, v, 1, 0.0, out, 1);
}

/* numpy's G.T @ G (G C-contiguous, nG x Nc) into H (Nc x Nc) */
static void gram(const mpc_c_problem *P, const double *G, int64_t nG, int64_t Nc, double *H)
{
    int64_t i, j;
    if (nG == 0) {
        for (i = 0; i < Nc * Nc; i++)
            H[i] = 0.0;
        return;
    }
    if (Nc == 1) { /* scalar_out */
        double sum = 0.0;
        sum += P->ddot(nG, G, 1, G, 1);
        H[0] = sum;
        return;
    }
    if (nG == 1) { /* column @ row: the plain loop */
        for (i = 0; i < Nc; i++)
            for (j = 0; j < Nc; j++) {
                H[i * Nc + j] = 0.0;
                H[i * Nc + j] += G[i] * G[j];
            }
        return;
    }
    if (P->own_kernels) {
        mpc_c_gram_fma(nG, Nc, G, H, P->Hwork);
        return;
    }
    P->dsyrk(ROW_MAJOR, UPPER, TRANS, Nc, nG, 1.0, G, Nc, 0.0, H, Nc);
    for (i = 0; i < Nc; i++)
        for (j = i + 1; j < Nc; j++)
            H[j * Nc + i] = H[i * Nc + j];
}

/* FastCondensedQP.build: H (Nc x Nc) and g (Nc) into P->H, P->g */
void mpc_c_build(mpc_c_problem *P, double theta0, double omega0, double i0, int64_t k, double c1_extra)
{
    const int64_t Np = P->Np, Nc = P->Nc, ncol = P->ncol, nr = P->nr, nG = P->nG;
    double m00, c1, tr, det, am, bm, anew, bnew;
    double *B = P->basis, *C = P->coef, *Z = P->Z;
    int64_t j, r;
    if (P->online) { /* _speed_row with friction_tangent(omega0, p, math.tanh) */
        double th = tanh(P->fs * omega0);
        double fric = P->fc * th;
        double slope = P->fc * P->fs * (1.0 - th * th);
        m00 = 1.0 - P->Ts * (P->b + slope) / P->J;
        c1 = P->Ts * (slope * omega0 - fric) / P->J;
    } else {
        m00 = P->m00_const;
        c1 = P->c1_const;
    }
    if (c1_extra != 0.0)
        c1 = c1 + c1_extra;
    tr = m00 + P->m11;
    det = m00 * P->m11 - P->m01 * P->m10;
    /* rows 1, 2: a, b (Cayley-Hamilton) */
    B[ncol + 0] = 0.0;
    B[2 * ncol + 0] = 1.0;
    am = 0.0;
    bm = 1.0;
    for (j = 1; j < Np + 2; j++) {
        anew = tr * am + bm;
        bnew = -det * am;
        am = anew;
        bm = bnew;
        B[ncol + j] = am;
        B[2 * ncol + j] = bm;
    }
    /* rows 3-6: np.add.accumulate of rows 1-2 and then of rows 3-4 (columns 0..Np into 1..Np+1) */
    for (r = 0; r < 4; r++) {  /* rows 1, 2 into 3, 4; then rows 3, 4 (just written) into 5, 6 */
        const double *in = B + (1 + r) * ncol;
        double *out = B + (3 + r) * ncol + 1;
        out[0] = in[0];
        for (j = 1; j < Np + 1; j++)
            out[j] = out[j - 1] + in[j];
    }
    /* coefficient rows 0-2: _free_coefficients */
    {
        double mv0 = m00 * omega0 + P->m01 * i0, mv1 = P->m10 * omega0 + P->m11 * i0;
        double mc0 = m00 * c1;
        double st = P->st, so = P->so, si = P->si, Ts = P->Ts;
        double *c0 = C, *c1r = C + 7, *c2 = C + 14;
        c0[0] = st * theta0; c0[1] = 0.0; c0[2] = 0.0;
        c0[3] = st * Ts * mv0; c0[4] = st * Ts * omega0; c0[5] = st * Ts * mc0; c0[6] = st * Ts * c1;
        c1r[0] = 0.0; c1r[1] = so * mv0; c1r[2] = so * omega0; c1r[3] = so * mc0; c1r[4] = so * c1;
        c1r[5] = 0.0; c1r[6] = 0.0;
        c2[0] = 0.0; c2[1] = si * mv1; c2[2] = si * i0; c2[3] = si * P->m10 * c1; c2[4] = 0.0;
        c2[5] = 0.0; c2[6] = 0.0;
    }
    /* Z = coef @ basis: (9, 7) @ (7, ncol), both C-contiguous */
    if (P->own_kernels)
        mpc_c_gemm_fma(9, ncol, 7, C, B, Z);
    else
        P->dgemm(ROW_MAJOR, NO_TRANS, NO_TRANS, 9, ncol, 7, 1.0, C, 7, B, ncol, 0.0, Z, ncol);
    for (j = 0; j < nG * Nc; j++)
        P->G[j] = Z[P->flat_G[j]];
    for (r = 0; r < nr; r++) {
        const double *t = P->targets + r * P->ntargets + k + 1;
        for (j = 0; j < Np; j++)
            P->err[r * Np + j] = Z[P->flat_F[r * Np + j]] - t[j];
    }
    gram(P, P->G, nG, Nc, P->H);
    for (j = 0; j < Nc * Nc; j++)
        P->H[j] += P->R2[j];
    matvec(P, P->G, Nc, nG, P->err, P->g, 1);  /* G.T @ err: G.T is G in Fortran order */
}

/* scipy.linalg.lapack.dposv(M, rhs) on the principal submatrix of H at idx[:m]: f2py's column-major copy,
 * uplo "U", lda = ldb = m; the solution overwrites rhs. Returns LAPACK's info. */
static int posv(mpc_c_problem *P, const double *H, int64_t n, const int64_t *idx, int64_t m, double *rhs)
{
    int nn = (int)m, nrhs = 1, info = 0;
    int64_t i, j;
    double *a = P->a;
    for (j = 0; j < m; j++)
        for (i = 0; i < m; i++)
            a[j * m + i] = H[idx[i] * n + idx[j]];
    P->dposv("U", &nn, &nrhs, a, &nn, rhs, &nn, &info);
    return info;
}

/* The free variables' solve of both active-set methods: out[free] = dposv(H[free][:, free], -g[free] - A @ v),
 * A (nfree x ncols, in the layout matvec's fortran says) the coupling to the variables held at a bound.
 * 0 when LAPACK reports the block not positive definite. */
static int reduced_solve(mpc_c_problem *P, const double *A, int64_t ncols, const double *v, int fortran,
                         const int64_t *free_, int64_t nfree, double *out)
{
    double *hx = P->hx, *rhs = P->rhs;
    int64_t i;
    matvec(P, A, nfree, ncols, v, hx, fortran);
    for (i = 0; i < nfree; i++)
        rhs[i] = -P->g[free_[i]] - hx[i];
    if (posv(P, P->H, P->Nc, free_, nfree, rhs) != 0)
        return 0;
    for (i = 0; i < nfree; i++)
        out[free_[i]] = rhs[i];
    return 1;
}

static int same_state(const double *s, const double *t, int64_t n)
{
    int64_t i;
    for (i = 0; i < n; i++)
        if (s[i] != t[i])
            return 0;
    return 1;
}

static double fmax_np(const double *v, int64_t n, int absolute)
{
    /* np.abs(v).max() (absolute) or v.max(): NaN when any entry is NaN (n > 0) */
    double m = absolute ? fabs(v[0]) : v[0];
    int64_t i;
    for (i = 0; i < n; i++) {
        double t = absolute ? fabs(v[i]) : v[i];
        if (t != t)
            return t;
        if (t > m)
            m = t;
    }
    return m;
}

static double py_max1(double v)
{
    /* Python's max(1.0, v): 1.0 unless v > 1.0 */
    return v > 1.0 ? v : 1.0;
}

/* qp._primal_active_set(H, g, bound, np.clip(x, -bound, bound), max_primal) on P->H, P->g, from x
 * (overwritten: the minimiser); state: its active bounds. MPC_C_SOLVED or MPC_C_FAILED. */
static int primal_active_set(mpc_c_problem *P, double *x, double *state)
{
    const int64_t n = P->Nc;
    const double bound = P->u_max, *H = P->H, *g = P->g;
    double *target = P->target, *p = P->step, *lam = P->y, *hx = P->hx, *xfix = P->xfix;
    double *Hfix = P->sub;
    int64_t *free_ = P->idx, *fixed = P->fixed;
    int64_t i, j, it, nfree, nfix;
    for (i = 0; i < n; i++) { /* np.clip: NaN stays, else the minimum of the maximum */
        double v = x[i];
        if (v == v) {
            v = v > -bound ? v : -bound;
            v = v < bound ? v : bound;
        }
        x[i] = v;
    }
    for (i = 0; i < n; i++)
        state[i] = x[i] >= bound ? 1.0 : (x[i] <= -bound ? -1.0 : 0.0);
    for (it = 1; it <= P->max_primal; it++) {
        nfree = nfix = 0;
        for (i = 0; i < n; i++) {
            if (state[i] == 0.0)
                free_[nfree++] = i;
            else
                fixed[nfix++] = i;
        }
        memcpy(target, x, (size_t)n * sizeof(double));
        if (nfree) { /* Hf[:, fixed] @ x[fixed] (Hf[:, fixed] in Fortran order), then dposv(Hf[:, free], -g[free] - that) */
            for (j = 0; j < nfix; j++)
                for (i = 0; i < nfree; i++)
                    Hfix[j * nfree + i] = H[free_[i] * n + fixed[j]];
            for (j = 0; j < nfix; j++)
                xfix[j] = x[fixed[j]];
            if (!reduced_solve(P, Hfix, nfix, xfix, 1, free_, nfree, target))
                return MPC_C_FAILED;
        }
        for (i = 0; i < n; i++)
            p[i] = target[i] - x[i];
        if (fmax_np(p, n, 1) <= 1e-13 * py_max1(bound)) {
            int64_t jmin = 0;
            matvec(P, H, n, n, x, hx, 0);
            for (i = 0; i < n; i++)
                lam[i] = -(hx[i] + g[i]) * state[i];
            for (i = 0; i < nfree; i++)
                lam[free_[i]] = INFINITY;
            /* np.argmin: the first minimum, or the first NaN */
            for (i = 1; i < n && lam[jmin] == lam[jmin]; i++)
                if (!(lam[i] >= lam[jmin]))
                    jmin = i;
            if (lam[jmin] >= -1e-12 * py_max1(fmax_np(g, n, 1)))
                return MPC_C_SOLVED;
            state[jmin] = 0.0;
            continue;
        }
        {
            double alpha = 1.0;
            int64_t block = -1;
            for (j = 0; j < nfree; j++) {
                double lim;
                i = free_[j];
                if (!(p[i] != 0.0))
                    continue;
                lim = p[i] > 0.0 ? (bound - x[i]) / p[i] : (-bound - x[i]) / p[i];
                if (lim < alpha) {
                    alpha = lim;
                    block = i;
                }
            }
            for (i = 0; i < n; i++)
                x[i] = x[i] + alpha * p[i];
            if (block >= 0) {
                x[block] = p[block] > 0.0 ? bound : -bound;
                state[block] = p[block] > 0.0 ? 1.0 : -1.0;
            }
        }
    }
    return MPC_C_FAILED;
}

/* qp.solve_box_qp(H, g, u_max, max_iter, warm) on P->H, P->g (warm: NULL for none).
 * MPC_C_SOLVED: the minimiser in x, the active bounds in state; MPC_C_FAILED: a singular solve, or the
 * primal active-set method did not finish within max_primal iterations (None). */
int mpc_c_solve(mpc_c_problem *P, const double *warm, double *x, double *state)
{
    const int64_t n = P->Nc;
    const double bound = P->u_max;
    const double *H = P->H, *g = P->g;
    double *y = P->y, *hx = P->hx, *ns = P->newstate;
    int64_t *idx = P->idx;
    int64_t i, j, it, nfree;
    if (warm == NULL) {
        int any = 0;
        for (i = 0; i < n; i++)
            x[i] = -g[i];
        for (i = 0; i < n; i++)
            idx[i] = i;
        if (posv(P, H, n, idx, n, x) != 0)
            return MPC_C_FAILED;
        for (i = 0; i < n; i++) {
            state[i] = (double)(x[i] > bound) - (double)(x[i] < -bound);
            any |= state[i] != 0.0;
        }
        if (!any)
            return MPC_C_SOLVED;
    } else {
        for (i = 0; i < n; i++)
            state[i] = warm[i];
    }
    for (it = 1; it <= P->max_iter; it++) {
        nfree = 0;
        for (i = 0; i < n; i++)
            if (state[i] == 0.0)
                idx[nfree++] = i;
        for (i = 0; i < n; i++)
            x[i] = state[i] * bound;
        if (nfree == n) {
            for (i = 0; i < n; i++)
                x[i] = -g[i];
            if (posv(P, H, n, idx, n, x) != 0)
                return MPC_C_FAILED;
        } else if (nfree) {
            double *Hf = P->sub;  /* H[free]: (nfree, n) */
            for (i = 0; i < nfree; i++)
                memcpy(Hf + i * n, H + idx[i] * n, (size_t)n * sizeof(double));
            if (!reduced_solve(P, Hf, n, x, 0, idx, nfree, x))
                return MPC_C_FAILED;
        }
        matvec(P, H, n, n, x, hx, 0);
        for (i = 0; i < n; i++)
            y[i] = x[i] - (hx[i] + g[i]);
        for (j = 0; j < nfree; j++)
            y[idx[j]] = x[idx[j]];
        for (i = 0; i < n; i++)
            ns[i] = (double)(y[i] > bound) * 1.0 - (double)(y[i] < -bound);
        if (same_state(ns, state, n))
            return MPC_C_SOLVED;
        memcpy(state, ns, (size_t)n * sizeof(double));
    }
    return primal_active_set(P, x, state);
}

/* MPCCore.solve_moves' fast branch for one run: build, solve from the warm start, shift the warm start.
 * warm: Nc active bounds and a flag warm[Nc] (nonzero: use them). The moves into U. */
int mpc_c_step(mpc_c_problem *P, double theta0, double omega0, double i0, int64_t k, double c1_extra,
               double *warm, double *U)
{
    const int64_t n = P->Nc;
    int64_t i;
    int status, any = 0;
    mpc_c_build(P, theta0, omega0, i0, k, c1_extra);
    status = mpc_c_solve(P, warm[n] != 0.0 ? warm : NULL, U, P->state);
    if (status != MPC_C_SOLVED) {
        warm[n] = 0.0;
        return status;
    }
    for (i = 0; i < n; i++)
        any |= P->state[i] != 0.0;
    if (any) {
        for (i = 0; i + 1 < n; i++)
            warm[i] = P->state[i + 1];
        warm[n - 1] = P->state[n - 1];
        warm[n] = 1.0;
    } else {
        warm[n] = 0.0;
    }
    return status;
}

/* mpc_c_step with its arguments in one block (one pointer to pass: a call from Python costs far less) */
typedef struct {
    double theta, omega, current, c1_extra;
    int64_t k;
    mpc_c_problem *P;
    double *warm, *U;
} mpc_c_args;

int mpc_c_step_args(mpc_c_args *a)
{
    return mpc_c_step(a->P, a->theta, a->omega, a->current, a->k, a->c1_extra, a->warm, a->U);
}

/* mpc_c_step for n runs at the same sample k (the same targets): row b's warm start warms[b], moves U[b],
 * status status[b]. Each row is exactly its single run's arithmetic. */
void mpc_c_batch(mpc_c_problem *P, int64_t nruns, const double *theta, const double *omega, const double *current,
                 int64_t k, double *warms, double *U, int64_t *status)
{
    const int64_t n = P->Nc;
    int64_t b;
    for (b = 0; b < nruns; b++)
        status[b] = mpc_c_step(P, theta[b], omega[b], current[b], k, 0.0, warms + b * (n + 1), U + b * n);
}
