/*
 * solver.h -- the embedded Runge-Kutta pair used by the Co-Simulation doStep.
 *
 * Dormand-Prince 5(4): seven stages, first-same-as-last, fifth-order solution with a
 * fourth-order embedded error estimate. The step function is pure (no hidden state):
 * the caller owns the work arrays, which keeps several instances independent.
 */
#ifndef COSIM_SOLVER_H
#define COSIM_SOLVER_H

/* Right-hand side: dx = f(t, x); returns 0 on success. */
typedef int (*CosimRhs)(void *context, double t, const double *x, double *dx);

typedef struct {
    int n;
    double *k[7]; /* stage derivatives; k[6] = f(t + h, x_new) after a step (FSAL) */
    double *stage; /* stage argument */
} CosimRkWork;

/* One step of size h from (t, x) with k1 = f(t, x) already in work->k[0]. Writes the
 * fifth-order solution to x_new and the difference between the fifth- and fourth-order
 * solutions to error. Returns the status of the first failing f call, else 0. */
int cosim_rk_step(CosimRhs f, void *context, CosimRkWork *work, double t, const double *x,
                  double h, double *x_new, double *error);

/* Weighted RMS norm of `error` with weights atol[i] + rtol * max(|x[i]|, |x_new[i]|);
 * a step is acceptable when the norm is <= 1. */
double cosim_rk_error_norm(int n, const double *x, const double *x_new, const double *error,
                           double rtol, const double *atol);

/* Step size factor for the next step after an error norm `err` (clamped to
 * [min_factor, max_factor]); order 5 with a safety factor of 0.9. */
double cosim_rk_step_factor(double err, double min_factor, double max_factor);

/* ---- Rosenbrock-W pair for stiff models ---------------------------------------------- */

/* Work arrays of cosim_ros_step (n states). */
typedef struct {
    int n;
    double *W;    /* n * n: I - h d J, LU-factorized in place */
    int *pivot;   /* n */
    double *k1, *k2, *k3, *f1, *f2, *stage;
} CosimRosWork;

/* One step of the L-stable Rosenbrock-W pair of Shampine & Reichelt (MATLAB's ode23s;
 * SIAM J. Sci. Comput. 18 (1997) 1-22), order 2 with an order-3 error estimate:
 * d = 1 / (2 + sqrt 2), W = I - h d J,
 * k1 = W^-1 f0, k2 = W^-1 (f(t + h/2, x + h k1 / 2) - k1) + k1, x_new = x + h k2,
 * k3 = W^-1 (f(t + h, x_new) - (6 + sqrt 2) (k2 - f1) - 2 (k1 - f0)),
 * error = h / 6 (k1 - 2 k2 + k3). J is any approximation of df/dx (row major; a
 * W-method keeps its order for any J); f0 = f(t, x). The model is taken autonomous
 * within a configuration (no df/dt term). Returns the first failing f status, 2 if W
 * is singular, else 0. On success work->f2 holds f(t + h, x_new). */
int cosim_ros_step(CosimRhs f, void *context, CosimRosWork *work, double t, const double *x,
                   const double *f0, const double *J, double h, double *x_new, double *error);

/* Step size factor after an error norm `err` for the order-2(3) pair (safety 0.9,
 * clamped to [min_factor, max_factor]). */
double cosim_ros_step_factor(double err, double min_factor, double max_factor);

#endif /* COSIM_SOLVER_H */
