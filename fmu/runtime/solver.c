/*
 * solver.c -- Dormand-Prince 5(4) step, error norm and step size control.
 */
#include <math.h>

#include "linalg.h"
#include "solver.h"

/* Butcher tableau of Dormand & Prince (1980). */
static const double C2 = 1.0 / 5.0;
static const double C3 = 3.0 / 10.0;
static const double C4 = 4.0 / 5.0;
static const double C5 = 8.0 / 9.0;

static const double A21 = 1.0 / 5.0;
static const double A31 = 3.0 / 40.0;
static const double A32 = 9.0 / 40.0;
static const double A41 = 44.0 / 45.0;
static const double A42 = -56.0 / 15.0;
static const double A43 = 32.0 / 9.0;
static const double A51 = 19372.0 / 6561.0;
static const double A52 = -25360.0 / 2187.0;
static const double A53 = 64448.0 / 6561.0;
static const double A54 = -212.0 / 729.0;
static const double A61 = 9017.0 / 3168.0;
static const double A62 = -355.0 / 33.0;
static const double A63 = 46732.0 / 5247.0;
static const double A64 = 49.0 / 176.0;
static const double A65 = -5103.0 / 18656.0;

/* Fifth-order weights (also the last stage row: FSAL). */
static const double B1 = 35.0 / 384.0;
static const double B3 = 500.0 / 1113.0;
static const double B4 = 125.0 / 192.0;
static const double B5 = -2187.0 / 6784.0;
static const double B6 = 11.0 / 84.0;

/* Fifth- minus fourth-order weights. */
static const double E1 = 71.0 / 57600.0;
static const double E3 = -71.0 / 16695.0;
static const double E4 = 71.0 / 1920.0;
static const double E5 = -17253.0 / 339200.0;
static const double E6 = 22.0 / 525.0;
static const double E7 = -1.0 / 40.0;

int cosim_rk_step(CosimRhs f, void *context, CosimRkWork *work, double t, const double *x,
                  double h, double *x_new, double *error)
{
    const int n = work->n;
    double **k = work->k;
    double *s = work->stage;
    int i;
    int rc;

    for (i = 0; i < n; i++) {
        s[i] = x[i] + h * A21 * k[0][i];
    }
    if ((rc = f(context, t + C2 * h, s, k[1])) != 0) {
        return rc;
    }
    for (i = 0; i < n; i++) {
        s[i] = x[i] + h * (A31 * k[0][i] + A32 * k[1][i]);
    }
    if ((rc = f(context, t + C3 * h, s, k[2])) != 0) {
        return rc;
    }
    for (i = 0; i < n; i++) {
        s[i] = x[i] + h * (A41 * k[0][i] + A42 * k[1][i] + A43 * k[2][i]);
    }
    if ((rc = f(context, t + C4 * h, s, k[3])) != 0) {
        return rc;
    }
    for (i = 0; i < n; i++) {
        s[i] = x[i] + h * (A51 * k[0][i] + A52 * k[1][i] + A53 * k[2][i] + A54 * k[3][i]);
    }
    if ((rc = f(context, t + C5 * h, s, k[4])) != 0) {
        return rc;
    }
    for (i = 0; i < n; i++) {
        s[i] = x[i] + h * (A61 * k[0][i] + A62 * k[1][i] + A63 * k[2][i] + A64 * k[3][i]
                           + A65 * k[4][i]);
    }
    if ((rc = f(context, t + h, s, k[5])) != 0) {
        return rc;
    }
    for (i = 0; i < n; i++) {
        x_new[i] = x[i] + h * (B1 * k[0][i] + B3 * k[2][i] + B4 * k[3][i] + B5 * k[4][i]
                               + B6 * k[5][i]);
    }
    if ((rc = f(context, t + h, x_new, k[6])) != 0) {
        return rc;
    }
    for (i = 0; i < n; i++) {
        error[i] = h * (E1 * k[0][i] + E3 * k[2][i] + E4 * k[3][i] + E5 * k[4][i]
                        + E6 * k[5][i] + E7 * k[6][i]);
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
