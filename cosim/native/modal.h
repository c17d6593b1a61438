/*
 * modal.h -- the native core's scalar numerics of the modal (closed-form) propagation,
 * static functions only, included by the in-process kernel (cosim/engines/kernel) and
 * the FMU's Co-Simulation step (fmu/runtime/exact.c):
 *
 *   pa_cexpm1        e^z - 1 for complex z, with no cancellation (series branch);
 *   pa_phi1_minus_h  (e^{lam s} - 1 - lam s) / lam, the quadrature of a mode in
 *                    increment form;
 *   pa_guard_at      a guard g(s) = g0 + Re sum_i cv_i (e^{lam_i s} - 1) and its rate;
 *   pa_refine        the zero of a guard in a bracket: the one root refinement.
 *
 * A guard fires when it is negative (g < 0; an FMU's event indicator carries its
 * hysteresis inside g): pa_refine returns a point where the guard is negative, within
 * PA_REFINE_TOL of its zero, so the state after an event is on the crossed side.
 */
#ifndef COSIM_MODAL_H
#define COSIM_MODAL_H

#include <math.h>

#include "linalg.h"

/* At most this many Newton / bisection steps of pa_refine (it needs a handful: the
 * bracket halves at worst, 1e-12 of the span is reached in about 40). */
#define PA_REFINE_ITERATIONS 100

/* Re(a b) and a b without the NaN / infinity recovery of C99's complex product (hot
 * loops; the magnitudes here are far from overflow). */
static inline double pa_re_mul(la_cplx a, la_cplx b)
{
    return creal(a) * creal(b) - cimag(a) * cimag(b);
}

/* re + i im without arithmetic (x + LA_I * y multiplies by the complex unit, and without
 * -ffast-math 0 * y is not folded away). C99 lays a complex out as two doubles. */
static inline la_cplx pa_cplx(double re, double im)
{
    la_cplx z;

    ((double *)(void *)&z)[0] = re;
    ((double *)(void *)&z)[1] = im;
    return z;
}

static inline la_cplx pa_mul(la_cplx a, la_cplx b)
{
    return pa_cplx(creal(a) * creal(b) - cimag(a) * cimag(b),
                   creal(a) * cimag(b) + cimag(a) * creal(b));
}

/* |z| without hypot's overflow guard. */
static inline double pa_mag(la_cplx z)
{
    return sqrt(creal(z) * creal(z) + cimag(z) * cimag(z));
}

/* e^z - 1 without cancellation (C99 has expm1 for reals only). Real z: expm1. Small |z|
 * (the slow modes over a PWM piece): the series to z^8/8!, relative error below
 * |z|^8 / 9! < 3e-22, no transcendental call. Else
 * e^{a+ib} - 1 = (expm1(a) cos b - 2 sin^2(b/2)) + i e^a sin b. Complex products go
 * through pa_mul everywhere in the native core: C99's product checks for NaN and
 * infinity (a library call) unless the compiler is told otherwise (the kernel is, the
 * FMU sources are not). */
static inline la_cplx pa_cexpm1(la_cplx z)
{
    const double a = creal(z);
    const double b = cimag(z);
    double sh;

    if (b == 0.0) {
        return a == 0.0 ? 0.0 : expm1(a); /* a lam = 0 mode: no call */
    }
    if (fabs(a) + fabs(b) < 1e-2) { /* Horner: z (1 + z/2 (1 + z/3 (... (1 + z/8)))) */
        la_cplx t = 1.0 + z / 8.0;
        int k;
        for (k = 7; k >= 2; k--) {
            t = 1.0 + pa_mul(z / (double)k, t);
        }
        return pa_mul(z, t);
    }
    sh = sin(0.5 * b);
    return pa_cplx(expm1(a) * cos(b) - 2.0 * sh * sh, exp(a) * sin(b));
}

/* phi1(lam, s) - s = (e^{lam s} - 1 - lam s) / lam without cancellation (0 at lam = 0);
 * xm1 = e^{lam s} - 1, inv_lam = 1 / lam (0 at lam = 0). */
static inline la_cplx pa_phi1_minus_h(la_cplx lam, la_cplx inv_lam, double s, la_cplx xm1)
{
    const la_cplx x = lam * s;

    if (cimag(x) == 0.0 && cimag(xm1) == 0.0) { /* a real mode: the same real parts */
        const double xr = creal(x);
        if (fabs(xr) < 1e-3) {
            return s * xr * (0.5 + xr * (1.0 / 6.0 + xr * (1.0 / 24.0 + xr / 120.0)));
        }
        return (creal(xm1) - xr) * creal(inv_lam);
    }
    if (pa_mag(x) < 1e-3) {
        return pa_mul(s * x, 0.5 + pa_mul(x, 1.0 / 6.0 + pa_mul(x, 1.0 / 24.0 + x / 120.0)));
    }
    return pa_mul(xm1 - x, inv_lam);
}

/* Guard at offset s in increment form, g0 + Re sum_i cv_i (e^{lam_i s} - 1): exactly g0
 * at s = 0 (the plain sum cv_i e^{lam_i s} carries a rounding of eps |cv|, large where
 * nearly defective modes cancel: enough to cross a hysteresis of 1e-12 right after an
 * event and fire it again). Its rate ds into *rate. */
static inline double pa_guard_at(const la_cplx *cv, double g0, const la_cplx *lam, int m,
                                 double s, double *rate)
{
    double sum = g0;
    double d = 0.0;
    int a;

    for (a = 0; a < m; a++) {
        if (cimag(lam[a]) == 0.0) { /* the same sums without the zero imaginary parts */
            const double lr = creal(lam[a]);
            const double em1 = lr == 0.0 ? 0.0 : expm1(lr * s);
            sum += creal(cv[a]) * em1;
            d += creal(cv[a]) * lr * (1.0 + em1);
        } else {
            const la_cplx em1 = pa_cexpm1(lam[a] * s);
            sum += pa_re_mul(cv[a], em1);
            d += pa_re_mul(pa_mul(cv[a], lam[a]), 1.0 + em1);
        }
    }
    *rate = d;
    return sum;
}

/* The zero of a guard in [lo, hi], g_lo = g(lo) >= 0 > g_hi = g(hi): safeguarded Newton
 * steps from the secant point, each kept inside the bracket (else bisection); when
 * Newton has converged from one side a step across the zero closes the bracket. Returns
 * hi of the final bracket: the guard is negative there, within PA_REFINE_TOL of the
 * zero. Already negative at lo: lo (the event is due at once, e.g. a shaft that reaches
 * zero speed under a net torque breaks away at the same instant; a secant through two
 * negative values would extrapolate to a time before lo). */
#define PA_REFINE_TOL(hi) (1e-12 * (hi) + 1e-18)
static inline double pa_refine(const la_cplx *cv, double g0, const la_cplx *lam, int m,
                               double lo, double hi, double g_lo, double g_hi)
{
    const double tol = PA_REFINE_TOL(hi);
    double x;
    int it;

    if (g_lo < 0.0) {
        return lo;
    }
    x = g_hi != g_lo ? hi - g_hi * (hi - lo) / (g_hi - g_lo) : 0.5 * (lo + hi);
    if (!(x > lo && x < hi)) {
        x = 0.5 * (lo + hi);
    }
    for (it = 0; it < PA_REFINE_ITERATIONS && hi - lo > tol; it++) {
        double dg;
        const double g = pa_guard_at(cv, g0, lam, m, x, &dg);
        double next;
        if (g < 0.0) {
            hi = x;
        } else {
            lo = x;
        }
        if (hi - lo <= tol) {
            break;
        }
        next = dg != 0.0 ? x - g / dg : 0.5 * (lo + hi);
        /* Converged (Newton stays at x, as where g is exactly 0 and x is an end of the
         * bracket): the step across closes the bracket at once, before the bisection
         * fallback would take the far half (20-odd halvings of a PWM piece). */
        if (fabs(next - x) < 0.5 * tol) {
            next = g < 0.0 ? fmax(x - tol, 0.5 * (lo + x)) : fmin(x + tol, 0.5 * (x + hi));
        } else if (!(next > lo && next < hi)) {
            next = 0.5 * (lo + hi);
        }
        x = next;
    }
    return hi;
}

#endif /* COSIM_MODAL_H */
