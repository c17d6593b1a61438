/*
 * cycle_table.h -- evaluation of a table of bicubic patches, numbers only.
 *
 * The patches are written by cosim.engines.cycle_table.patch_table (PatchTable), which
 * holds the rule they come from (the cycle tables' interpolant at the effective
 * command); this file only locates a cell and evaluates its polynomial:
 *
 *   command interval j: the last with u_breaks[j] <= u (clamped to the first and last);
 *     patch piece[j], local coordinate t = t0[j] + dt[j] (u - u_breaks[j]);
 *   speed cell i: the last with speed[i] <= w (clamped to [0, n_speed - 2]);
 *     s = (w - speed[i]) / (speed[i + 1] - speed[i]), clamped to [0, 1];
 *   column k = sum over a, b < 4 of coef[((piece * (n_speed - 1) + i) * 16 + 4 a + b) * m + k]
 *              s^a t^b.
 */
#ifndef COSIM_CYCLE_TABLE_H
#define COSIM_CYCLE_TABLE_H

#include <math.h>

typedef struct {
    int n_speed;           /* speed nodes */
    const double *speed;   /* [n_speed] ascending [rad/s] */
    int n_u;               /* command intervals */
    const double *u_breaks; /* [n_u] ascending [1] */
    const double *t0;      /* [n_u] */
    const double *dt;      /* [n_u] [1/1] */
    const int *piece;      /* [n_u] */
    int m;                 /* columns */
    const double *coef;    /* [patches][n_speed - 1][4][4][m] */
} CyclePatches;

/* The last index i in [0, n - 2] with x[i] <= v (0 below x[0]; n - 2 from x[n - 1] on). */
static int cycle_cell(const double *x, int n, double v)
{
    int lo = 0;
    int hi = n - 1;

    while (hi - lo > 1) {
        const int mid = (lo + hi) / 2;
        if (x[mid] <= v) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    return lo;
}

/* Columns at speed w and command u into col[m]; their partial derivatives along w and u
 * into dw[m] and du[m] (either may be NULL; zero where w or u is clamped). */
static void cycle_patches_eval(const CyclePatches *tab, double w, double u, double *col,
                               double *dw, double *du)
{
    /* n_u + 1 "nodes": the search never reads past u_breaks[n_u - 1]. */
    const int jj = tab->n_u > 1 ? cycle_cell(tab->u_breaks, tab->n_u + 1, u) : 0;
    const double t = tab->t0[jj] + tab->dt[jj] * (u - tab->u_breaks[jj]);
    const int i = cycle_cell(tab->speed, tab->n_speed, w);
    const double h = tab->speed[i + 1] - tab->speed[i];
    const double s_raw = (w - tab->speed[i]) / h;
    const double s = s_raw < 0.0 ? 0.0 : (s_raw > 1.0 ? 1.0 : s_raw);
    const double *c = tab->coef + (size_t)(tab->piece[jj] * (tab->n_speed - 1) + i) * 16 * tab->m;
    const double sp[4] = {1.0, s, s * s, s * s * s};
    const double tp[4] = {1.0, t, t * t, t * t * t};
    const double dsp[4] = {0.0, 1.0, 2.0 * s, 3.0 * s * s};
    const double dtp[4] = {0.0, 1.0, 2.0 * t, 3.0 * t * t};
    const int clamped = s_raw != s;
    int k;
    int a;
    int b;

    for (k = 0; k < tab->m; k++) {
        double v = 0.0;
        double vs = 0.0;
        double vt = 0.0;
        for (a = 0; a < 4; a++) {
            for (b = 0; b < 4; b++) {
                const double cab = c[(4 * a + b) * tab->m + k];
                v += cab * sp[a] * tp[b];
                vs += cab * dsp[a] * tp[b];
                vt += cab * sp[a] * dtp[b];
            }
        }
        col[k] = v;
        if (dw != NULL) {
            dw[k] = clamped ? 0.0 : vs / h;
        }
        if (du != NULL) {
            du[k] = vt * tab->dt[jj];
        }
    }
}

#endif /* COSIM_CYCLE_TABLE_H */
