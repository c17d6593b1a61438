/*
 * netlist_cycle.h -- included by the model files that cosim.fmu.export generates with
 * fidelity "cycle" (never by the runtime itself), after the tables it reads:
 * cycle_tables[2] (CyclePatches of the reverse and forward shaft directions),
 * cycle_speed_top[2] [rad/s], cycle_table_error [1], cycle_inertia(p, u, X) [kg.m2],
 * NCYCLE_Y, CYCLE_SPEED_ARG and CYCLE_U_ARG (argument indices of the shaft speed and
 * the command).
 *
 * The cycle fidelity (cosim.engines.cycle): the circuit's exact cycle averages at the
 * frozen slow state, read from the patch tables the export wrote (cycle_table.h); the
 * slow model around them -- derivatives, ledger, outputs, stick/slip guards and
 * Jacobian -- is the averaged one (netlist_averaged.h), so the two fidelities differ
 * only in where the averages come from. No PWM time events: a smooth slow model.
 *
 * Columns of a table row (the export's order): the NXC circuit states' means, then the
 * mean power into the storage branches, into the loss branches, into the source
 * branches, each motor's EMF power, the mean voltage over the storage branches, and
 * the torque ripple [N.m.s]. The branch arrays pa and va this average() fills hold each
 * ledger role's total in the role's first branch (the roles' branches are disjoint, the
 * export checks): what branch_powers and fill_outputs sum is then the table's total.
 */
#ifndef COSIM_NETLIST_CYCLE_H
#define COSIM_NETLIST_CYCLE_H

#define COSIM_CYCLE_AVERAGE 1
#include "cycle_table.h"
#include "netlist_averaged.h"

#define CYC_P_REGE NXC
#define CYC_P_LOSS (NXC + 1)
#define CYC_P_SOURCE (NXC + 2)
#define CYC_PEMF (NXC + 3)
#define CYC_V_STORE (NXC + 3 + NMOT)
#define CYC_RIPPLE (NXC + 4 + NMOT)
#define CYC_M (NXC + 5 + NMOT)

/* Columns at the FMU state x under the held command, from the table of the bridge's
 * direction (partials along the speed and the command into dw, du unless NULL);
 * returns 1 if the shaft speed lies beyond the table (the speed is then clamped). */
static int cycle_columns(const double *u, const int *mode, const double *x, double *col,
                         double *dw, double *du)
{
    double X[NZ1(NXF)];
    const int side = mode[MODE_DIR] ? 1 : 0;
    double w;

    full_state(x, X);
    w = SHAFT_SPEED(u, X);
    cycle_patches_eval(&cycle_tables[side], w, u[NIN - 1], col, dw, du);
    return fabs(w) > cycle_speed_top[side] * (1.0 + 1e-12);
}

/* Scatter one row of columns (or of their tangents) into the branch arrays. */
static void cycle_scatter(const double *col, double *Xa, double *va, double *pa)
{
    int k;

    for (k = 0; k < NXC; k++) {
        Xa[k] = col[k];
    }
    if (N_STORAGE > 0) {
        pa[storage_branches[0]] += col[CYC_P_REGE];
    }
    if (N_LOSS > 0) {
        pa[loss_branches[0]] += col[CYC_P_LOSS];
    }
    if (N_SOURCE > 0) {
        pa[source_branches[0]] += col[CYC_P_SOURCE];
    }
    for (k = 0; k < NMOT; k++) {
        pa[motor_emf[k]] += col[CYC_PEMF + k];
    }
    if (N_STORE_ALL > 0) {
        va[store_all_branches[0]] += col[CYC_V_STORE];
    }
}

/* The averaged model's contract (netlist_averaged.h): cycle averages at x and, for ns
 * argument seeds S, their tangents. */
static int average(const double *p, const double *u, const int *mode, double t,
                   const double *x, double *Xa, double *va, double *ia, double *pa, int ns,
                   const double *S, double *dXa, double *dva, double *dia, double *dpa)
{
    double col[CYC_M];
    double dw[CYC_M];
    double du[CYC_M];
    double d[CYC_M];
    int q;
    int k;

    (void)p;
    (void)t;
    full_state(x, Xa);
    memset(va, 0, sizeof(double) * CC_NB);
    memset(ia, 0, sizeof(double) * CC_NB);
    memset(pa, 0, sizeof(double) * CC_NB);
    cycle_columns(u, mode, x, col, dw, du);
    cycle_scatter(col, Xa, va, pa);
    for (q = 0; q < ns; q++) {
        const double ds = S[q * NA + CYCLE_SPEED_ARG];
        const double dc = S[q * NA + CYCLE_U_ARG];
        double *dX = dXa + q * NZ1(NXF);
        for (k = 0; k < CYC_M; k++) {
            d[k] = dw[k] * ds + du[k] * dc;
        }
        for (k = 0; k < NXF; k++) {
            dX[k] = S[q * NA + k]; /* the slow states are their own seeds */
        }
        memset(dva + q * CC_NB, 0, sizeof(double) * CC_NB);
        memset(dia + q * CC_NB, 0, sizeof(double) * CC_NB);
        memset(dpa + q * CC_NB, 0, sizeof(double) * CC_NB);
        cycle_scatter(d, dX, dva + q * CC_NB, dpa + q * CC_NB);
    }
    return 0;
}

/* cycle.table_error [1], cycle.speed_ripple [rad/s] (the torque ripple over the shaft
 * inertia: the speed's peak-to-peak over a PWM period that the frozen model leaves out)
 * and cycle.out_of_table (1 where the speed lies beyond the tables: clamped, not to be
 * trusted). */
static void cycle_outputs(const double *p, const double *u, const int *mode, const double *x,
                          double *yc)
{
    double col[CYC_M];
    double X[NZ1(NXF)];
    const int out = cycle_columns(u, mode, x, col, NULL, NULL);

    full_state(x, X);
    yc[0] = cycle_table_error;
    yc[1] = col[CYC_RIPPLE] / cycle_inertia(p, u, X);
    yc[2] = out ? 1.0 : 0.0;
}

static void cycle_outputs_tangent(const double *p, const double *u, const int *mode,
                                  const double *x, const double *s, double *tyc)
{
    double col[CYC_M];
    double dw[CYC_M];
    double du[CYC_M];
    double X[NZ1(NXF)];

    cycle_columns(u, mode, x, col, dw, du);
    full_state(x, X);
    tyc[0] = 0.0;
    tyc[1] = (dw[CYC_RIPPLE] * s[CYCLE_SPEED_ARG] + du[CYC_RIPPLE] * s[CYCLE_U_ARG])
             / cycle_inertia(p, u, X);
    tyc[2] = 0.0;
}

#endif /* COSIM_NETLIST_CYCLE_H */
