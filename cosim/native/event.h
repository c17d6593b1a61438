/*
 * event.h -- the event search of a modal segment, native core (cosim/native): the rule
 * of the in-process kernel and the FMU's Co-Simulation step alike (the NumPy oracle is
 * cosim/engines/propagator.py). Static functions only; C99.
 *
 * The rule: a guard g(s) = g0 + Re sum_i cv_i (e^{lam_i s} - 1) fires at the first
 * sample of the grid s_i = fractions[i-1] span (i = 1..nf) where it is negative, its
 * time refined in the grid interval before that sample (pa_refine); of the guards
 * negative at the same first sample the earliest root wins; a guard already negative
 * at s = 0 fires at once.
 *
 * Instead of evaluating every guard at every grid point, a window of grid points is
 * skipped as a whole when a lower bound of the guard over it is positive: a mode with a
 * real eigenvalue is monotone in s, so its term's minimum over a window is at one of
 * its ends; a complex one is bounded from both ends by its largest rate. A segment
 * without an event then costs the samples at its end only. At an event the guard's root
 * is found from the whole segment and the grid point at or after it confirmed as the
 * first negative sample (the window before it cleared); only when that fails do the
 * windows halve the grid. The event found is the one the full grid finds: a window is
 * skipped only when no sample in it is negative.
 */
#ifndef COSIM_EVENT_H
#define COSIM_EVENT_H

#include "modal.h"

/* A bound of |e^{lam_i s} - 1| over s in [0, h] per mode, into B:
 * min(1 + e^{max(0, Re lam h)}, |lam| h e^{max(0, Re lam h)}). A guard with
 * g0 > sum_i |cv_i| B_i cannot reach zero within h and is not searched. */
static inline void pa_mode_reach(int m, const la_cplx *lam, double h, double *B)
{
    int i;

    for (i = 0; i < m; i++) {
        const double rh = creal(lam[i]) * h;
        const double grow = rh > 0.0 ? exp(rh) : 1.0; /* e^{max(0, Re lam h)}, no call */
        B[i] = fmin(1.0 + grow, pa_mag(lam[i]) * h * grow);
    }
}

/* Whether a guard at g0 may fire, from the magnitudes of its modal coefficients scaled
 * by the reach: sum_i mag_i B_i (the caller may fold |w_i| into B and keep |gV|). */
static inline int pa_may_fire_abs(int m, const double *mag, double g0, const double *B)
{
    double reach = 0.0;
    int i;

    for (i = 0; i < m; i++) {
        reach += mag[i] * B[i];
    }
    return !(g0 > reach * (1.0 + 1e-9));
}

static inline int pa_may_fire(int m, const la_cplx *cv, double g0, const double *B)
{
    double mag[m];
    int i;

    for (i = 0; i < m; i++) {
        mag[i] = pa_mag(cv[i]);
    }
    return pa_may_fire_abs(m, mag, g0, B);
}

/* One search: the modes, the grid and its samples e^{lam s_i} - 1 (computed at first
 * use), the guards' coefficients and start values. */
typedef struct {
    int m;
    const la_cplx *lam;
    const double *abs_lam;
    int nf;
    const double *fractions;
    double span;
    la_cplx *grid_e;      /* (nf + 1) x m */
    unsigned char *known; /* nf + 1: row i of grid_e computed */
    const la_cplx *cv;    /* nc x m */
    const double *g0;     /* nc */
} PaSearch;

static inline double pa_grid_at(const PaSearch *S, int i)
{
    return i == 0 ? 0.0 : S->fractions[i - 1] * S->span;
}

/* e^{lam s_i} - 1 at grid point i; a mode decayed below rounding is exactly -1. */
static inline const la_cplx *pa_grid_sample(PaSearch *S, int i)
{
    la_cplx *e = S->grid_e + i * S->m;
    int a;

    if (!S->known[i]) {
        const double s = pa_grid_at(S, i);
        for (a = 0; a < S->m; a++) {
            const la_cplx z = S->lam[a] * s;
            e[a] = creal(z) < -40.0 ? -1.0 : pa_cexpm1(z);
        }
        S->known[i] = 1;
    }
    return e;
}

static inline double pa_guard_sample(PaSearch *S, int k, int i)
{
    const la_cplx *cv = S->cv + k * S->m;
    const la_cplx *e = pa_grid_sample(S, i);
    double g = S->g0[k];
    int a;

    for (a = 0; a < S->m; a++) {
        g += pa_re_mul(cv[a], e[a]);
    }
    return g;
}

/* Whether guard k stays positive between grid points lo and hi (a lower bound of it
 * there exceeds its rounding). */
static inline int pa_window_positive(PaSearch *S, int k, int lo, int hi)
{
    const la_cplx *cv = S->cv + k * S->m;
    const la_cplx *e1 = pa_grid_sample(S, lo);
    const la_cplx *e2 = pa_grid_sample(S, hi);
    const double s1 = pa_grid_at(S, lo);
    const double s2 = pa_grid_at(S, hi);
    double low = S->g0[k];
    double size = fabs(low);
    int a;

    for (a = 0; a < S->m; a++) {
        const double t1 = pa_re_mul(cv[a], e1[a]);
        const double t2 = pa_re_mul(cv[a], e2[a]);
        size += fabs(t1) + fabs(t2);
        if (cimag(S->lam[a]) == 0.0) {
            low += t1 < t2 ? t1 : t2; /* monotone */
        } else {
            /* |d/ds Re(cv e^{lam s})| <= |cv lam| e^{Re lam s}: down from both ends */
            const double re = creal(S->lam[a]);
            const double rate = pa_mag(cv[a]) * S->abs_lam[a] * exp(fmax(re * s1, re * s2));
            low += fmin(fmin(t1, t2), 0.5 * (t1 + t2 - rate * (s2 - s1)));
        }
    }
    return low > 1e-12 * size;
}

/* First grid point in (lo, hi] where guard k is negative, or -1. */
static int pa_first_negative(PaSearch *S, int k, int lo, int hi)
{
    int mid;
    int r;

    if (pa_window_positive(S, k, lo, hi)) {
        return -1;
    }
    if (hi == lo + 1) {
        return pa_guard_sample(S, k, hi) < 0.0 ? hi : -1;
    }
    mid = lo + (hi - lo) / 2;
    r = pa_first_negative(S, k, lo, mid);
    return r >= 0 ? r : pa_first_negative(S, k, mid, hi);
}

/* pa_first_negative over (0, hi] with a shortcut for the usual case, one zero of the
 * guard in the window: its root r from the whole bracket [0, s_hi]; the grid point i at
 * or after r is the first negative one if the guard is negative there and provably
 * positive on [0, s_{i-1}]: then *root = r, else the halving search runs (*root < 0). */
static inline int pa_first_negative_root(PaSearch *S, int k, int hi, double *root)
{
    const la_cplx *cv = S->cv + k * S->m;
    double g_hi;
    int lo;
    int i;

    *root = -1.0;
    if (pa_window_positive(S, k, 0, hi)) {
        return -1;
    }
    g_hi = pa_guard_sample(S, k, hi);
    if (g_hi < 0.0) {
        const double r = pa_refine(cv, S->g0[k], S->lam, S->m, 0.0, pa_grid_at(S, hi),
                                   S->g0[k], g_hi);
        lo = 0; /* grid_at(lo) < r <= grid_at(i) */
        i = hi;
        while (i - lo > 1) {
            const int mid = lo + (i - lo) / 2;
            if (pa_grid_at(S, mid) < r) {
                lo = mid;
            } else {
                i = mid;
            }
        }
        if (pa_guard_sample(S, k, i) < 0.0 && (lo == 0 || pa_window_positive(S, k, 0, lo))) {
            *root = r;
            return i;
        }
    }
    return pa_first_negative(S, k, 0, hi);
}

/* The first event among nc guards (coefficients cv, nc x m; start values g0) over
 * [0, span] by the rule at the top: the index of the guard that fires, or -1; its
 * offset into *s_event (span if none). */
static inline int pa_first_event(int m, const la_cplx *lam, int nf, const double *fractions,
                                 double span, int nc, const la_cplx *cv, const double *g0,
                                 double *s_event)
{
    la_cplx grid_e[(nf + 1) * m];
    unsigned char known[nf + 1];
    double abs_lam[m];
    double roots[nc > 0 ? nc : 1];
    int tied[nc > 0 ? nc : 1];
    PaSearch S = {m, lam, abs_lam, nf, fractions, span, grid_e, known, cv, g0};
    int best = nf + 1;
    int n_tied = 0;
    int hit = -1;
    int a;
    int k;

    *s_event = span;
    memset(known, 0, sizeof known);
    for (a = 0; a < m; a++) {
        grid_e[a] = 0.0;
        abs_lam[a] = pa_mag(lam[a]);
    }
    known[0] = 1;
    for (k = 0; k < nc; k++) {
        const int r = pa_first_negative_root(&S, k, best <= nf ? best : nf, roots + k);
        if (r < 0) {
            continue;
        }
        if (r < best) {
            best = r;
            n_tied = 0;
        }
        tied[n_tied++] = k;
    }
    for (a = 0; a < n_tied; a++) {
        const int j = tied[a];
        double root = roots[j];
        if (root < 0.0) {
            root = pa_refine(cv + j * m, g0[j], lam, m, pa_grid_at(&S, best - 1),
                             pa_grid_at(&S, best), pa_guard_sample(&S, j, best - 1),
                             pa_guard_sample(&S, j, best));
        }
        if (hit < 0 || root < *s_event) {
            hit = j;
            *s_event = root;
        }
    }
    return hit;
}

#endif /* COSIM_EVENT_H */
