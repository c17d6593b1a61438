/*
 * linalg.h -- small dense linear algebra of the native core (cosim/native), static
 * functions only: the one LU of the FMU runtime (the generated models' circuit tableau in
 * circuit_core.h, the Rosenbrock-W step in solver.c) and the one eigen-decomposition
 * (the FMU's exact.c and the in-process kernel).
 *
 * Sizes are a few dozen at most (a configuration's states), so plain O(n^3) loops with
 * row-major arrays are the fastest thing there is. What is here:
 *
 *   la_lu / la_lu_solve   LU with partial pivoting of a real matrix, and its solve;
 *   la_eig                eigenvalues and eigenvectors of a real matrix, A V = V diag(lam),
 *                         with V^-1: diagonal balancing (Parlett-Reinsch, powers of 2),
 *                         Householder reduction to Hessenberg form, complex shifted QR
 *                         (Wilkinson shifts, Givens rotations) to the Schur form A = Z T Z^H,
 *                         eigenvectors of T by back substitution, V^-1 by complex LU.
 *
 * la_eig returns the 1-norm condition number of V (INFINITY on failure), so a caller can
 * refuse a nearly defective matrix, as numpy-based code checks np.linalg.cond(V).
 */
#ifndef COSIM_LINALG_H
#define COSIM_LINALG_H

#include <complex.h>
#include <float.h>
#include <math.h>
#include <string.h>

/* Generated model code names arrays I (motor currents): complex.h's macro I is dropped,
 * LA_I is the imaginary unit. */
#undef I
#define LA_I _Complex_I

typedef double complex la_cplx;

/* Each file that includes this header uses some of these functions. */
#if defined(__GNUC__)
#define LA_STATIC static __attribute__((unused))
#else
#define LA_STATIC static
#endif

/* LU with partial pivoting of a (n x n, row major, overwritten); 0, or 1 if singular.
 * One template for the real and the complex matrices (ABS: fabs or cabs). */
#define LA_DEFINE_LU(NAME, T, ABS)                                                            \
    LA_STATIC int NAME(int n, T *a, int *piv)                                                 \
    {                                                                                         \
        int i;                                                                                \
        int j;                                                                                \
        int k;                                                                                \
        for (k = 0; k < n; k++) {                                                             \
            int best = k;                                                                     \
            for (i = k + 1; i < n; i++) {                                                     \
                if (ABS(a[i * n + k]) > ABS(a[best * n + k])) {                               \
                    best = i;                                                                 \
                }                                                                             \
            }                                                                                 \
            piv[k] = best;                                                                    \
            if (!(ABS(a[best * n + k]) > 0.0)) {                                              \
                return 1;                                                                     \
            }                                                                                 \
            if (best != k) {                                                                  \
                for (j = 0; j < n; j++) {                                                     \
                    T t = a[k * n + j];                                                       \
                    a[k * n + j] = a[best * n + j];                                           \
                    a[best * n + j] = t;                                                      \
                }                                                                             \
            }                                                                                 \
            for (i = k + 1; i < n; i++) {                                                     \
                T m = a[i * n + k] / a[k * n + k];                                            \
                a[i * n + k] = m;                                                             \
                if (m != 0.0) {                                                               \
                    for (j = k + 1; j < n; j++) {                                             \
                        a[i * n + j] -= m * a[k * n + j];                                     \
                    }                                                                         \
                }                                                                             \
            }                                                                                 \
        }                                                                                     \
        return 0;                                                                             \
    }

/* Solve with the factors of NAME's LU: b (n entries, stride apart) is overwritten by the
 * solution. */
#define LA_DEFINE_LU_SOLVE(NAME, T)                                                           \
    LA_STATIC void NAME(int n, const T *lu, const int *piv, T *b, int stride)                 \
    {                                                                                         \
        int i;                                                                                \
        int m;                                                                                \
        for (i = 0; i < n; i++) {                                                             \
            T t = b[piv[i] * stride];                                                         \
            b[piv[i] * stride] = b[i * stride];                                               \
            b[i * stride] = t;                                                                \
            for (m = 0; m < i; m++) {                                                         \
                b[i * stride] -= lu[i * n + m] * b[m * stride];                               \
            }                                                                                 \
        }                                                                                     \
        for (i = n - 1; i >= 0; i--) {                                                        \
            for (m = i + 1; m < n; m++) {                                                     \
                b[i * stride] -= lu[i * n + m] * b[m * stride];                               \
            }                                                                                 \
            b[i * stride] /= lu[i * n + i];                                                   \
        }                                                                                     \
    }

LA_DEFINE_LU(la_lu, double, fabs)
LA_DEFINE_LU_SOLVE(la_lu_solve_strided, double)
LA_DEFINE_LU(la_clu, la_cplx, cabs)
LA_DEFINE_LU_SOLVE(la_clu_solve_strided, la_cplx)

/* Solve with the factors of la_lu: b (n) is overwritten by the solution. */
LA_STATIC void la_lu_solve(int n, const double *lu, const int *piv, double *b)
{
    la_lu_solve_strided(n, lu, piv, b, 1);
}

/* Inverse of the complex matrix a (n x n, overwritten) into inv; 0, or 1 if singular. */
LA_STATIC int la_cinv(int n, la_cplx *a, la_cplx *inv, int *piv)
{
    int i;
    int j;

    if (la_clu(n, a, piv) != 0) {
        return 1;
    }
    for (j = 0; j < n; j++) {
        for (i = 0; i < n; i++) {
            inv[i * n + j] = i == j ? 1.0 : 0.0;
        }
    }
    for (j = 0; j < n; j++) { /* column j of the inverse, in place in column j of inv */
        la_clu_solve_strided(n, a, piv, inv + j, n);
    }
    return 0;
}

/* Diagonal balancing: a <- D^-1 a D with D = diag(d), powers of 2 (exact). */
LA_STATIC void la_balance(int n, la_cplx *a, double *d)
{
    int done = 0;
    int i;
    int j;
    int sweeps;

    for (i = 0; i < n; i++) {
        d[i] = 1.0;
    }
    for (sweeps = 0; !done && sweeps < 100; sweeps++) {
        done = 1;
        for (i = 0; i < n; i++) {
            double c = 0.0;
            double r = 0.0;
            double f = 1.0;
            double s;
            double g;
            for (j = 0; j < n; j++) {
                if (j != i) {
                    c += cabs(a[j * n + i]);
                    r += cabs(a[i * n + j]);
                }
            }
            if (c == 0.0 || r == 0.0) {
                continue;
            }
            s = c + r;
            g = r / 2.0;
            while (c < g) {
                f *= 2.0;
                c *= 4.0;
            }
            g = r * 2.0;
            while (c >= g) {
                f /= 2.0;
                c /= 4.0;
            }
            if ((c + r) / f < 0.95 * s) {
                done = 0;
                d[i] *= f;
                for (j = 0; j < n; j++) {
                    a[i * n + j] /= f;
                    a[j * n + i] *= f;
                }
            }
        }
    }
}

/* Householder reduction of t to upper Hessenberg form, accumulated in z (t = z h z^H). */
LA_STATIC void la_hessenberg(int n, la_cplx *t, la_cplx *z, la_cplx *v)
{
    int i;
    int j;
    int k;

    for (k = 0; k < n - 2; k++) {
        double norm = 0.0;
        la_cplx alpha;
        la_cplx x0 = t[(k + 1) * n + k];
        double vnorm = 0.0;
        for (i = k + 1; i < n; i++) {
            norm += creal(t[i * n + k] * conj(t[i * n + k]));
        }
        norm = sqrt(norm);
        if (norm == 0.0) {
            continue;
        }
        alpha = cabs(x0) > 0.0 ? -x0 / cabs(x0) * norm : -norm;
        for (i = k + 1; i < n; i++) {
            v[i] = t[i * n + k];
        }
        v[k + 1] -= alpha;
        for (i = k + 1; i < n; i++) {
            vnorm += creal(v[i] * conj(v[i]));
        }
        if (vnorm == 0.0) {
            continue;
        }
        vnorm = sqrt(vnorm);
        for (i = k + 1; i < n; i++) {
            v[i] /= vnorm;
        }
        /* t <- (I - 2 v v^H) t (I - 2 v v^H), z <- z (I - 2 v v^H) */
        for (j = 0; j < n; j++) {
            la_cplx s = 0.0;
            for (i = k + 1; i < n; i++) {
                s += conj(v[i]) * t[i * n + j];
            }
            for (i = k + 1; i < n; i++) {
                t[i * n + j] -= 2.0 * v[i] * s;
            }
        }
        for (i = 0; i < n; i++) {
            la_cplx s = 0.0;
            for (j = k + 1; j < n; j++) {
                s += t[i * n + j] * v[j];
            }
            for (j = k + 1; j < n; j++) {
                t[i * n + j] -= 2.0 * s * conj(v[j]);
            }
            s = 0.0;
            for (j = k + 1; j < n; j++) {
                s += z[i * n + j] * v[j];
            }
            for (j = k + 1; j < n; j++) {
                z[i * n + j] -= 2.0 * s * conj(v[j]);
            }
        }
        for (i = k + 2; i < n; i++) {
            t[i * n + k] = 0.0;
        }
    }
}

/* Complex Schur form of the Hessenberg matrix t (in place), accumulated in z; 0 or 1. */
LA_STATIC int la_schur(int n, la_cplx *t, la_cplx *z, la_cplx *rc, la_cplx *rs)
{
    int hi = n - 1;
    int iter = 0;
    int total = 0;

    while (hi > 0) {
        int l;
        int k;
        int i;
        la_cplx mu;
        for (l = hi; l > 0; l--) {
            double s = cabs(t[(l - 1) * n + l - 1]) + cabs(t[l * n + l]);
            if (cabs(t[l * n + l - 1]) <= DBL_EPSILON * s || cabs(t[l * n + l - 1]) < DBL_MIN) {
                t[l * n + l - 1] = 0.0;
                break;
            }
        }
        if (l == hi) {
            hi--;
            iter = 0;
            continue;
        }
        if (++total > 60 * n) {
            return 1;
        }
        {
            /* Wilkinson shift: the eigenvalue of the trailing 2 x 2 nearer its corner. */
            const la_cplx a = t[(hi - 1) * n + hi - 1];
            const la_cplx b = t[(hi - 1) * n + hi];
            const la_cplx c = t[hi * n + hi - 1];
            const la_cplx d = t[hi * n + hi];
            const la_cplx half = 0.5 * (a - d);
            la_cplx disc = csqrt(half * half + b * c);
            if (creal(conj(half) * disc) < 0.0) {
                disc = -disc;
            }
            mu = d - b * c / (half + disc == 0.0 ? DBL_MIN : half + disc);
            if (++iter % 11 == 10) {
                mu = d + cabs(c); /* exceptional shift against a stall */
            }
        }
        for (k = l; k <= hi; k++) {
            t[k * n + k] -= mu;
        }
        for (k = l; k < hi; k++) { /* left rotations: t <- G_k t, zeroing t[k+1][k] */
            const la_cplx x = t[k * n + k];
            const la_cplx y = t[(k + 1) * n + k];
            const double r = hypot(cabs(x), cabs(y));
            const la_cplx c = r > 0.0 ? x / r : 1.0;
            const la_cplx s = r > 0.0 ? y / r : 0.0;
            int j;
            rc[k] = c;
            rs[k] = s;
            for (j = k; j < n; j++) {
                const la_cplx p = t[k * n + j];
                const la_cplx q = t[(k + 1) * n + j];
                t[k * n + j] = conj(c) * p + conj(s) * q;
                t[(k + 1) * n + j] = -s * p + c * q;
            }
        }
        for (k = l; k < hi; k++) { /* right rotations: t <- t G_k^H, z <- z G_k^H */
            const la_cplx c = rc[k];
            const la_cplx s = rs[k];
            const int top = k + 2 <= hi ? k + 2 : hi;
            for (i = 0; i <= top; i++) {
                const la_cplx p = t[i * n + k];
                const la_cplx q = t[i * n + k + 1];
                t[i * n + k] = p * c + q * s;
                t[i * n + k + 1] = -p * conj(s) + q * conj(c);
            }
            for (i = 0; i < n; i++) {
                const la_cplx p = z[i * n + k];
                const la_cplx q = z[i * n + k + 1];
                z[i * n + k] = p * c + q * s;
                z[i * n + k + 1] = -p * conj(s) + q * conj(c);
            }
        }
        for (k = l; k <= hi; k++) {
            t[k * n + k] += mu;
        }
    }
    return 0;
}

/*
 * Eigen-decomposition of the real n x n matrix a (row major): lam[n], V and Vinv (n x n,
 * complex, row major, columns of V the eigenvectors). work: at least 4 n^2 + 4 n complex
 * values; iwork: n ints. Returns cond_1(V), or INFINITY if the QR iteration failed or V
 * is singular.
 */
LA_STATIC double la_eig(int n, const double *a, la_cplx *lam, la_cplx *V, la_cplx *Vinv,
                     la_cplx *work, int *iwork)
{
    la_cplx *t = work;
    la_cplx *z = t + n * n;
    la_cplx *y = z + n * n;
    la_cplx *lu = y + n * n;
    la_cplx *vec = lu + n * n;
    la_cplx *rc = vec + n;
    la_cplx *rs = rc + n;
    double *d = (double *)(void *)(rs + n);
    double norm = 0.0;
    double n1 = 0.0;
    double n2 = 0.0;
    int i;
    int j;
    int k;

    for (i = 0; i < n * n; i++) {
        t[i] = a[i];
        z[i] = 0.0;
    }
    for (i = 0; i < n; i++) {
        z[i * n + i] = 1.0;
    }
    la_balance(n, t, d);
    la_hessenberg(n, t, z, vec);
    if (la_schur(n, t, z, rc, rs) != 0) {
        return INFINITY;
    }
    for (i = 0; i < n; i++) {
        lam[i] = t[i * n + i];
        for (j = i; j < n; j++) {
            norm = fmax(norm, cabs(t[i * n + j]));
        }
    }
    /* Eigenvector k of T: y_k = 1, y_j = 0 below, back substitution above; a near-zero
     * pivot (repeated eigenvalue) is replaced by a small one, as LAPACK's trevc does. */
    for (k = 0; k < n; k++) {
        const double small = fmax(DBL_EPSILON * norm, DBL_MIN);
        for (i = 0; i < n; i++) {
            vec[i] = 0.0;
        }
        vec[k] = 1.0;
        for (i = k - 1; i >= 0; i--) {
            la_cplx s = 0.0;
            la_cplx piv = t[i * n + i] - t[k * n + k];
            for (j = i + 1; j <= k; j++) {
                s += t[i * n + j] * vec[j];
            }
            if (cabs(piv) < small) {
                piv = small;
            }
            vec[i] = -s / piv;
        }
        for (i = 0; i < n; i++) { /* V = D Z y, normalised to unit 2-norm */
            la_cplx s = 0.0;
            for (j = 0; j <= k; j++) {
                s += z[i * n + j] * vec[j];
            }
            y[i * n + k] = d[i] * s;
        }
        {
            double s2 = 0.0;
            for (i = 0; i < n; i++) {
                s2 += creal(y[i * n + k] * conj(y[i * n + k]));
            }
            s2 = sqrt(s2);
            for (i = 0; i < n; i++) {
                y[i * n + k] /= s2 > 0.0 ? s2 : 1.0;
            }
        }
    }
    memcpy(V, y, sizeof(la_cplx) * (size_t)(n * n));
    memcpy(lu, y, sizeof(la_cplx) * (size_t)(n * n));
    if (la_cinv(n, lu, Vinv, iwork) != 0) {
        return INFINITY;
    }
    for (j = 0; j < n; j++) {
        double c1 = 0.0;
        double c2 = 0.0;
        for (i = 0; i < n; i++) {
            c1 += cabs(V[i * n + j]);
            c2 += cabs(Vinv[i * n + j]);
        }
        n1 = fmax(n1, c1);
        n2 = fmax(n2, c2);
    }
    return isfinite(n1 * n2) ? n1 * n2 : INFINITY;
}

#endif /* COSIM_LINALG_H */
