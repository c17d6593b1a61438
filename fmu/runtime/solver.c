/*
 * solver.c -- Dormand-Prince 5(4) step, error norm and step size control.
 */
#include <math.h>

#include "linalg.h"
#include "solver.h"

/* Butcher tableau of Dormand & Prince (1980): the nodes C, the stage rows A (row s weighs
 * k[0..s-1] for stage s; the last row holds the fifth-order weights, so that stage 6 is
 * the new point and its slope the first of the next step: FSAL) and the fifth- minus
 * fourth-order weights E. */
#define RK_STAGES 7
static const double C[RK_STAGES] = {0.0, 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0, 1.0, 1.0};
static const double A[RK_STAGES][RK_STAGES - 1] = {
    {0.0},
    {1.0 / 5.0},
    {3.0 / 40.0, 9.0 / 40.0},
    {44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0},
    {19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0},
    {9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0, 49.0 / 176.0, -5103.0 / 18656.0},
    {35.0 / 384.0, 0.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0},
};
static const double E[RK_STAGES] = {71.0 / 57600.0,      0.0,          -71.0 / 16695.0,
                                    71.0 / 1920.0,       -17253.0 / 339200.0,
                                    22.0 / 525.0,        -1.0 / 40.0};

/* sum_j w[j] k[j][i] over the nonzero weights, in stage order (the sums of the written-out
 * stages, to the bit). */
static double weighted(const double *w, int stages, double *const *k, int i)
{
    double sum = 0.0;
    int j;

    for (j = 0; j < stages; j++) {
        if (w[j] != 0.0) {
            sum += w[j] * k[j][i];
        }
    }
    return sum;
}

int cosim_rk_step(CosimRhs f, void *context, CosimRkWork *work, double t, const double *x,
                  double h, double *x_new, double *error)
{
    const int n = work->n;
    double **k = work->k;
    int stage;
    int i;
    int rc;

    for (stage = 1; stage < RK_STAGES; stage++) {
        double *point = stage == RK_STAGES - 1 ? x_new : work->stage;
        for (i = 0; i < n; i++) {
            point[i] = x[i] + h * weighted(A[stage], stage, k, i);
        }
        if ((rc = f(context, t + C[stage] * h, point, k[stage])) != 0) {
            return rc;
        }
    }
    for (i = 0; i < n; i++) {
        error[i] = h * weighted(E, RK_STAGES, k, i);
    }
    return 0;
}

double cosim_rk_error_norm(int n, const double *x, const double *x_new, const double *error,
                           double rtol, const double *atol)
{
    double sum = 0.0;
    int i;

    if (n <= 0) {
        return 0.0;
    }
    for (i = 0; i < n; i++) {
        double scale = atol[i] + rtol * fmax(fabs(x[i]), fabs(x_new[i]));
        double r = error[i] / scale;
        sum += r * r;
    }
    return sqrt(sum / n);
}

double cosim_rk_step_factor(double err, double min_factor, double max_factor)
{
    double factor;

    if (!(err > 0.0)) {
        return max_factor;
    }
    if (!isfinite(err)) {
        return min_factor;
    }
    factor = 0.9 * pow(err, -0.2);
    if (factor < min_factor) {
        factor = min_factor;
    }
    if (factor > max_factor) {
        factor = max_factor;
    }
    return factor;
}

/* ---- Rosenbrock-W (ode23s) -------------------------------------------------------- */

int cosim_ros_step(CosimRhs f, void *context, CosimRosWork *work, double t, const double *x,
                   const double *f0, const double *J, double h, double *x_new, double *error)
{
    const int n = work->n;
    const double d = 1.0 / (2.0 + sqrt(2.0));
    const double e32 = 6.0 + sqrt(2.0);
    int i;
    int j;
    int rc;

    for (i = 0; i < n; i++) {
        for (j = 0; j < n; j++) {
            work->W[i * n + j] = (i == j ? 1.0 : 0.0) - h * d * J[i * n + j];
        }
    }
    if (la_lu(n, work->W, work->pivot) != 0) {
        return 2;
    }
    for (i = 0; i < n; i++) {
        work->k1[i] = f0[i];
    }
    la_lu_solve(n, work->W, work->pivot, work->k1);
    for (i = 0; i < n; i++) {
        work->stage[i] = x[i] + 0.5 * h * work->k1[i];
    }
    rc = f(context, t + 0.5 * h, work->stage, work->f1);
    if (rc != 0) {
        return rc;
    }
    for (i = 0; i < n; i++) {
        work->k2[i] = work->f1[i] - work->k1[i];
    }
    la_lu_solve(n, work->W, work->pivot, work->k2);
    for (i = 0; i < n; i++) {
        work->k2[i] += work->k1[i];
        x_new[i] = x[i] + h * work->k2[i];
    }
    rc = f(context, t + h, x_new, work->f2);
    if (rc != 0) {
        return rc;
    }
    for (i = 0; i < n; i++) {
        work->k3[i] = work->f2[i] - e32 * (work->k2[i] - work->f1[i])
                      - 2.0 * (work->k1[i] - f0[i]);
    }
    la_lu_solve(n, work->W, work->pivot, work->k3);
    for (i = 0; i < n; i++) {
        error[i] = h / 6.0 * (work->k1[i] - 2.0 * work->k2[i] + work->k3[i]);
    }
    return 0;
}

double cosim_ros_step_factor(double err, double min_factor, double max_factor)
{
    double factor;

    if (!(err > 0.0)) {
        return max_factor;
    }
    factor = 0.9 * pow(err, -1.0 / 3.0);
    if (factor < min_factor) {
        return min_factor;
    }
    if (factor > max_factor) {
        return max_factor;
    }
    return factor;
}
