/*
 * segment.h -- the modal segment of the native core (cosim/native): the tables of a
 * modal form and its closed-form advance, for the in-process kernel and the FMU's
 * Co-Simulation step (fmu/runtime/exact.c). Static functions only; C99 (the work arrays
 * are sized by the modal size m).
 *
 * A configuration's states that anything depends on, with a trailing 1, Y = [x_r, 1],
 * obey dY/dt = M Y with M = V diag(lam) V^-1; w = V^-1 Y0 are its modal coordinates.
 * Everything is in increment form, Y(s) = Y0 + D(s), D(s) = V ((e^{lam s} - 1) o w), so
 * that a far equilibrium (a slow mode, w huge, lam tiny) cancels to no rounding of w.
 * The power forms Y^T Q Y (the closed-form ledger) integrate to
 *   h Y0^T Q Y0 + Y0^T (Q + Q^T) int D + int D^T Q D,
 * the last as T = V^T Q V against w_i w_j psi_ij, psi_ij = int (e^{lam_i s} - 1)
 * (e^{lam_j s} - 1) ds, in closed form or, where both |lam h| are below the series limit
 * (the closed form cancels), as the double series
 *   psi(x, y) / h = sum_{k,l >= 1} x^k y^l / (k! l! (k + l + 1)).
 * The NumPy oracle of the same formulas is cosim/engines/propagator.py.
 */
#ifndef COSIM_SEGMENT_H
#define COSIM_SEGMENT_H

#include <string.h>

#include "modal.h"

/* The series of psi: its order and where it takes over (cosim.engines.propagator's
 * _ORDER and SERIES_LIMIT; a test checks they agree). */
#define PA_PSI_ORDER 10
#define PA_SERIES_LIMIT 0.1

/* The increment integrals' double series: coefficients and where they are used. */
typedef struct {
    const double *series; /* order x order, row major: 1 / (k! l! (k + l + 1)) */
    int order;
    double limit;
} PaPsi;

/* The tables of one modal form the advance reads (the kernel's Modal holds the same). */
typedef struct {
    int m;
    const la_cplx *lam, *V, *inv_lam, *inv_pair;
    const double *pair_zero;
    int ne;             /* power forms */
    const la_cplx *T;   /* ne x m x m: V^T Q V folded onto its upper triangle */
    const double *Q2;   /* ne x m x m: Q + Q^T */
} PaForms;

/* The coefficients of the psi series, order x order (see the top of this file). */
static inline void pa_psi_series(double *out, int order)
{
    double fk = 1.0;
    int k;
    int l;

    for (k = 1; k <= order; k++) {
        double fl = 1.0;
        fk *= k;
        for (l = 1; l <= order; l++) {
            fl *= l;
            out[(k - 1) * order + l - 1] = 1.0 / (fk * fl * (double)(k + l + 1));
        }
    }
}

/* The tables of a modal form from its eigen-decomposition (lam, V): 1 / lam and
 * 1 / (lam_i + lam_j) (0 where the sum is 0, flagged in lam_zero and pair_zero), the
 * guards G (ng x m on Y) on the modes, gV = G V, and per power form Q (nq x m x m on Y;
 * `more`, if not NULL, adds to each) T = V^T Q V folded onto its upper triangle and
 * Q2 = Q + Q^T. work: m x m. Zero entries of Q are skipped (most forms are sparse). */
static inline void pa_modal_tables(int m, const la_cplx *lam, const la_cplx *V, int ng,
                                   const double *G, int nq, const double *Q,
                                   const double *more, la_cplx *inv_lam, la_cplx *inv_pair,
                                   double *lam_zero, double *pair_zero, la_cplx *gV,
                                   la_cplx *T, double *Q2, la_cplx *work)
{
    int i;
    int j;
    int k;
    int q;

    for (i = 0; i < m; i++) {
        lam_zero[i] = lam[i] == 0.0;
        inv_lam[i] = lam[i] == 0.0 ? 0.0 : 1.0 / lam[i];
        for (j = 0; j < m; j++) {
            const la_cplx p = lam[i] + lam[j];
            pair_zero[i * m + j] = p == 0.0;
            inv_pair[i * m + j] = p == 0.0 ? 0.0 : 1.0 / p;
        }
    }
    for (j = 0; j < ng; j++) {
        for (i = 0; i < m; i++) {
            la_cplx a = 0.0;
            for (k = 0; k < m; k++) {
                a += G[j * m + k] * V[k * m + i];
            }
            gV[j * m + i] = a;
        }
    }
    for (q = 0; q < nq; q++) {
        const double *Qs = Q + (long)q * m * m;
        const double *Qa = more != NULL ? more + (long)q * m * m : NULL;
        la_cplx *Tq = T + (long)q * m * m;
        double *Q2q = Q2 + (long)q * m * m;
        la_cplx *QV = work;
        int rows[m];
        int nrow = 0;
        int a;
        int b;
        memset(QV, 0, sizeof(la_cplx) * (size_t)(m * m));
        for (a = 0; a < m; a++) {
            int nonzero = 0;
            for (b = 0; b < m; b++) {
                const double v = Qs[a * m + b] + (Qa ? Qa[a * m + b] : 0.0);
                Q2q[a * m + b] = v + Qs[b * m + a] + (Qa ? Qa[b * m + a] : 0.0);
                if (v == 0.0) {
                    continue;
                }
                nonzero = 1;
                for (j = 0; j < m; j++) {
                    QV[a * m + j] += v * V[b * m + j];
                }
            }
            if (nonzero) {
                rows[nrow++] = a;
            }
        }
        for (i = 0; i < m; i++) {
            for (j = 0; j < m; j++) {
                la_cplx acc = 0.0;
                for (k = 0; k < nrow; k++) {
                    acc += pa_mul(V[rows[k] * m + i], QV[rows[k] * m + j]);
                }
                Tq[i * m + j] = acc;
            }
        }
        for (i = 0; i < m; i++) { /* folded onto the upper triangle */
            for (j = 0; j < i; j++) {
                Tq[j * m + i] += Tq[i * m + j];
                Tq[i * m + j] = 0.0;
            }
        }
    }
}

/* Whether a segment's modal form is real: every eigenvalue, eigenvector and modal
 * coordinate with a zero imaginary part (an RL network's modes, the mechanics of a
 * moving shaft). Then every term of the advance is real, and its real branch computes
 * the same real parts without the zero imaginary ones: the same numbers in about a
 * third of the arithmetic (the complex products in the psi series and the power forms
 * are most of a segment's cost). */
static inline int pa_modes_real(const PaForms *f, const la_cplx *w)
{
    const int m = f->m;
    int i;

    for (i = 0; i < m; i++) {
        if (cimag(f->lam[i]) != 0.0 || cimag(w[i]) != 0.0) {
            return 0;
        }
    }
    for (i = 0; i < m * m; i++) {
        if (cimag(f->V[i]) != 0.0) {
            return 0;
        }
    }
    return 1;
}

/* out_j = sum_{k < n} S_kj v_k, j < P: the psi series' coefficients S (order P) against
 * the first n powers v of a mode (a complex mode's real and imaginary parts each). */
static inline void pa_psi_dot(const PaPsi *psi, int n, const double *v, double *out)
{
    const int P = psi->order;
    int j;
    int k;

    for (j = 0; j < P; j++) {
        double a = 0.0;
        for (k = 0; k < n; k++) {
            a += psi->series[k * P + j] * v[k];
        }
        out[j] = a;
    }
}

/* The psi series of mode i as powers xp_i = (x_i^k), k = 1..n, and S^T xp_i (see
 * pa_power_integrals); a real mode's in real arithmetic (re, sr), a complex one's in xp,
 * sx. Returns n: the powers from x^(n+1) on are left out, each below 2^-56 of the first
 * relative to it, |x|^n / (n+1)! (the coefficients fall as 1 / (k+1)!), so the sum
 * moves by less than its rounding; a slow mode needs 3 or 4 of the P terms. */
static inline int pa_psi_powers(const PaPsi *psi, la_cplx x, int real, double *re, double *sr,
                                la_cplx *xp, la_cplx *sx)
{
    static const double inv[] = {1.0 / 2,  1.0 / 3,  1.0 / 4,  1.0 / 5,  1.0 / 6,  1.0 / 7,
                                 1.0 / 8,  1.0 / 9,  1.0 / 10, 1.0 / 11, 1.0 / 12, 1.0 / 13,
                                 1.0 / 14, 1.0 / 15, 1.0 / 16, 1.0 / 17};
    const int P = psi->order;
    const double mag = pa_mag(x);
    double bound = 1.0; /* |x|^k / (k + 1)! */
    int n = 0;
    int k;

    while (n < P) {
        bound *= mag * (n < 16 ? inv[n] : 1.0 / (double)(n + 2));
        n++;
        if (bound < 0x1p-56) {
            break;
        }
    }
    if (real) {
        double xk = 1.0;
        for (k = 0; k < n; k++) {
            re[k] = xk = xk * creal(x);
        }
        pa_psi_dot(psi, n, re, sr);
    } else { /* S is real: the real and imaginary parts apart, the same sums */
        double pr[P];
        double pi[P];
        double si[P];
        la_cplx xk = 1.0;
        for (k = 0; k < n; k++) {
            xp[k] = xk = pa_mul(xk, x);
            pr[k] = creal(xk);
            pi[k] = cimag(xk);
        }
        pa_psi_dot(psi, n, pr, sr);
        pa_psi_dot(psi, n, pi, si);
        for (k = 0; k < P; k++) {
            sx[k] = pa_cplx(sr[k], si[k]);
        }
    }
    return n;
}

/* int_0^h Y^T Q_k Y for every power form, added to dE[k]: q = phi1 - h per mode,
 * iD = int D (see the top of this file); real: pa_modes_real (then e, q and w are read
 * by their real parts only). */
static inline void pa_power_integrals(const PaForms *f, const PaPsi *psi, const la_cplx *w,
                                      const double *y, const la_cplx *e, const la_cplx *q,
                                      const double *iD, double h, int real, double *dE)
{
    const int m = f->m;
    const int P = psi->order;
    la_cplx W[m * m];
    double Wr[m * m];
    la_cplx xp[m][P];
    la_cplx sx[m][P];
    double xr[m][P];
    double sr[m][P];
    double u[m];
    double yu[m * m];
    int small[m];
    int nk[m]; /* powers of each small mode's series (pa_psi_powers) */
    int i;
    int j;
    int k;

    /* The series as xp_i^T S xp_j with xp_i = (x_i^k), k = 1..P: the powers and S^T xp_i
     * once per mode, then P products per pair (not P^2). A mode at lam = 0 (the constant
     * of Y, a held shaft) has x = 0: its series terms are zero, and are left out. */
    for (i = 0; i < m; i++) {
        const la_cplx x = f->lam[i] * h;
        small[i] = pa_mag(x) < psi->limit ? (x == 0.0 ? 2 : 1) : 0;
        if (small[i] == 1) {
            nk[i] = pa_psi_powers(psi, x, real, xr[i], sr[i], xp[i], sx[i]);
        }
    }
    for (i = 0; i < m; i++) {
        for (j = i; j < m; j++) { /* psi is symmetric: the upper triangle, as T */
            const int ij = i * m + j;
            la_cplx p;
            if (small[i] && small[j]) {
                if (small[i] == 2 || small[j] == 2) {
                    p = 0.0;
                } else if (real) {
                    double acc = 0.0;
                    for (k = 0; k < nk[j]; k++) {
                        acc += sr[i][k] * xr[j][k];
                    }
                    p = h * acc;
                } else {
                    la_cplx acc = 0.0;
                    for (k = 0; k < nk[j]; k++) {
                        acc += pa_mul(sx[i][k], xp[j][k]);
                    }
                    p = h * acc;
                }
            } else {
                la_cplx pair = h;
                if (f->pair_zero[ij] == 0.0) {
                    /* two decaying real modes: e_i, e_j in [-1, 0], so the pair's
                     * e^{(lam_i + lam_j) h} - 1 = e_i + e_j + e_i e_j has no cancellation */
                    const int decaying = cimag(f->lam[i]) == 0.0 && creal(f->lam[i]) <= 0.0
                                         && cimag(f->lam[j]) == 0.0 && creal(f->lam[j]) <= 0.0;
                    pair = pa_mul(decaying ? e[i] + e[j] + pa_mul(e[i], e[j])
                                           : pa_cexpm1((f->lam[i] + f->lam[j]) * h),
                                  f->inv_pair[ij]);
                }
                p = pair - (q[i] + h) - q[j];
            }
            if (real) {
                Wr[ij] = creal(w[i]) * creal(w[j]) * creal(p);
            } else {
                W[ij] = pa_mul(pa_mul(w[i], w[j]), p);
            }
        }
    }
    /* Y0^T (Q + Q^T) (h Y0 / 2 + iD) = h Y0^T Q Y0 + Y0^T (Q + Q^T) iD, on the upper
     * triangle of the symmetric Q + Q^T: yu_ij = y_i u_j + y_j u_i (i < j), y_i u_i. */
    for (j = 0; j < m; j++) {
        u[j] = 0.5 * h * y[j] + iD[j];
    }
    for (i = 0; i < m; i++) {
        for (j = i; j < m; j++) {
            yu[i * m + j] = i == j ? y[i] * u[i] : y[i] * u[j] + y[j] * u[i];
        }
    }
    for (k = 0; k < f->ne; k++) {
        const la_cplx *Tk = f->T + (long)k * m * m;
        const double *Qk = f->Q2 + (long)k * m * m;
        double a = 0.0;
        for (i = 0; i < m; i++) {
            for (j = i; j < m; j++) {
                const int ij = i * m + j;
                a += (real ? creal(Tk[ij]) * Wr[ij] : pa_re_mul(Tk[ij], W[ij]))
                     + Qk[ij] * yu[ij];
            }
        }
        dE[k] += a;
    }
}

/* The closed-form advance over [0, h] from Y0 = y with modal coordinates w: Y(h) into
 * Yh, int_0^h Y into iY, and, where not NULL, int_0^h int_0^s Y into iiY (the
 * quadratures of integrator states) and the power integrals added to dE. A real modal
 * form (pa_modes_real) takes the same sums in real arithmetic. */
static inline void pa_advance(const PaForms *f, const PaPsi *psi, const la_cplx *w,
                              const double *y, double h, double *Yh, double *iY,
                              double *iiY, double *dE)
{
    const int m = f->m;
    const int real = pa_modes_real(f, w);
    la_cplx e[m];
    la_cplx q[m];
    la_cplx p2[m];
    double iD[m];
    int i;
    int k;

    for (i = 0; i < m; i++) {
        const la_cplx x = f->lam[i] * h;
        const la_cplx xm1 = pa_cexpm1(x);
        e[i] = xm1;
        q[i] = pa_phi1_minus_h(f->lam[i], f->inv_lam[i], h, xm1);
        if (iiY == NULL) {
            p2[i] = 0.0;
        } else if (pa_mag(x) < 1e-3) { /* (e^x - 1 - x) / lam^2 without cancellation */
            p2[i] = h * h * (0.5 + pa_mul(x, 1.0 / 6.0 + pa_mul(x, 1.0 / 24.0 + x / 120.0)));
        } else {
            p2[i] = pa_mul(pa_mul(xm1 - x, f->inv_lam[i]), f->inv_lam[i]);
        }
    }
    for (k = 0; k < m; k++) {
        double a = 0.0;
        double b = 0.0;
        double d = 0.0;
        for (i = 0; i < m; i++) {
            if (real) {
                const double v = creal(f->V[k * m + i]) * creal(w[i]);
                a += v * creal(e[i]);
                b += v * creal(q[i]);
                d += v * creal(p2[i]);
            } else {
                const la_cplx v = pa_mul(f->V[k * m + i], w[i]);
                a += pa_re_mul(v, e[i]);
                b += pa_re_mul(v, q[i]);
                d += pa_re_mul(v, p2[i]);
            }
        }
        Yh[k] = y[k] + a;
        iY[k] = y[k] * h + b;
        iD[k] = b;
        if (iiY != NULL) {
            iiY[k] = d;
        }
    }
    if (dE != NULL && f->ne > 0) {
        pa_power_integrals(f, psi, w, y, e, q, iD, h, real, dE);
    }
}

#endif /* COSIM_SEGMENT_H */
