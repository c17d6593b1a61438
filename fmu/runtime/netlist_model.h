/*
 * netlist_model.h -- included by the model files that cosim.fmu.export generates from a cosim
 * System (never by the runtime itself), after the tables and generated functions it
 * reads (see export.py, generate_system_model).
 *
 * Shared by both fidelities of a netlist model: configuration keys, branch powers,
 * the shaft's stick/slip transitions and the forward tangents of the directional
 * derivatives.
 */
#ifndef COSIM_NETLIST_MODEL_H
#define COSIM_NETLIST_MODEL_H

#include "pwm.h"   /* the native core's PWM rules */
#include "shaft.h" /* the native core's stick/slip rule */

/* A channel's on interval within the period: the native rule with the model's numbers. */
static void pwm_interval(double duty, double period, double *on, double *off)
{
    pwm_on_interval(duty, period, PWM_STEPS, PWM_CENTRED, PWM_DEAD_TIME, on, off);
}
/* ---- shared by both fidelities ----------------------------------------------------- */

/* The outputs y: the symbolic ones (sym_outputs), then the C-side ones (the generated
 * c_outputs) of the stored energy, the storage voltage and the ledger powers. */
static void fill_outputs(const double *p, const double *u, const double *X, const double *I,
                         const double *Pemf, double dirn, const double *x, const double *v,
                         double P_rege, double P_loss, double P_in, double *y)
{
    double E_st;
    double V_store = 0.0;
    int k;

    sym_outputs(p, u, X, I, Pemf, dirn, y);
    stored_energy(p, u, X, I, Pemf, dirn, &E_st);
    for (k = 0; k < N_STORE_ALL; k++) {
        V_store += v[store_all_branches[k]];
    }
    c_outputs(x, P_rege, P_loss, P_in, E_st, V_store, y);
}

/* Tangent of fill_outputs along the argument seed s (FMU state seed sx), with the branch
 * voltage tangents dv and the ledger power tangents. */
static void outputs_tangent(const SymJac *J, const double *s, const double *sx, const double *dv,
                            double dP_rege, double dP_loss, double dP_in, double *ty)
{
    double dV_store = 0.0;
    int k;

    for (k = 0; k < NYS; k++) {
        ty[k] = jac_dot(J->sym, k, s);
    }
    for (k = 0; k < N_STORE_ALL; k++) {
        dV_store += dv[store_all_branches[k]];
    }
    c_outputs_tangent(sx, dP_rege, dP_loss, dP_in, jac_dot(J->stored, 0, s), dV_store, ty);
}

/* Configuration key: gates from the channels and the direction, diodes from their bits. */
static unsigned long make_key(int dir, const int *channel_on, unsigned long diodes)
{
    unsigned long key = 0UL;
    int s;

    for (s = 0; s < CC_NSW; s++) {
        int on;
        if (sw_gate[s] >= 0) {
            int g = gate_map[dir ? 1 : 0][sw_gate[s]];
            on = g == -1 ? 0 : (g == -2 ? 1 : channel_on[g]);
        } else {
            on = (int)((diodes >> sw_diode[s]) & 1UL);
        }
        if (on) {
            key |= 1UL << s;
        }
    }
    return key;
}

/* What the mechanics and the ledger take of one circuit solution: the motor currents I
 * and EMF powers Pemf, the branch powers summed by ledger role. */
typedef struct {
    double I[NZ1(NMOT)];
    double Pemf[NZ1(NMOT)];
    double rege;
    double res;
    double src;
} LinkPowers;

/* Branch powers summed by ledger role, and the EMF power of each motor, into w. */
static void branch_powers(const double *v, const double *i, LinkPowers *w)
{
    int k;

    w->rege = 0.0;
    w->res = 0.0;
    w->src = 0.0;
    for (k = 0; k < N_STORAGE; k++) {
        w->rege += v[storage_branches[k]] * i[storage_branches[k]];
    }
    for (k = 0; k < N_LOSS; k++) {
        w->res += v[loss_branches[k]] * i[loss_branches[k]];
    }
    for (k = 0; k < N_SOURCE; k++) {
        w->src -= v[source_branches[k]] * i[source_branches[k]];
    }
    for (k = 0; k < NMOT; k++) {
        w->Pemf[k] = v[motor_emf[k]] * i[motor_emf[k]];
    }
}

/* The circuit states' rates into dX at their states: v / L of an inductor, i / C of a
 * capacitor (a shorted inductor, the averaged L -> 0 circuit's, has none). */
static void circuit_rates(const double *p, const double *v, const double *i, double *dX)
{
    double val[NZ1(NXC)];
    int k;

    state_values(p, val);
    for (k = 0; k < CC_NB; k++) {
        const int s = cc_branch_state[k];
        if (s >= 0 && cc_branch_kind[k] != 3) {
            dX[s] = (cc_branch_kind[k] == 1 ? v[k] : i[k]) / val[s];
        }
    }
}

/* The motor currents I of the full state X. */
static void motor_currents(const double *X, double *I)
{
    int k;

    for (k = 0; k < NMOT; k++) {
        I[k] = X[motor_state[k]];
    }
}

/* The ledger rows of the derivatives: regenerated, lost and supplied power; the stored
 * energy's row is 0 (it is a start value). */
static void ledger_rates(const LinkPowers *w, const double *lt, double *dx)
{
    dx[E0] = w->rege;
    dx[E0 + 1] = w->res + lt[1];
    dx[E0 + 2] = w->src + lt[0];
    dx[E0 + 3] = 0.0;
}

/* model_initialize: the stored energy at the start (no EMF power), of the full state X
 * with motor currents I, into x. */
static void store_initial_energy(const double *p, const double *u, const double *X,
                                 const double *I, double *x)
{
    double Pemf[NZ1(NMOT)];
    double es;
    int k;

    for (k = 0; k < NMOT; k++) {
        Pemf[k] = 0.0;
    }
    stored_energy(p, u, X, I, Pemf, 1.0, &es);
    x[E0 + 3] = es;
}

/* 1 if every switch is in one of its modes. */
static int modes_valid(const int *mode)
{
    int k;

    for (k = 0; k < model_n_switches; k++) {
        if (mode[k] < 0 || mode[k] >= model_switch_n_modes[k]) {
            return 0;
        }
    }
    return 1;
}

/* A held shaft has speed exactly 0; a nonzero speed there was set by the importer (a
 * start value or a state it set): the shaft moves that way. Returns the mode changes. */
static int shaft_unpin(int *mode, const double *x)
{
    if (IS_HELD(mode) && x[SHAFT_X] != 0.0) {
        mode[MODE_HELD] = 0;
        mode[MODE_DIR] = x[SHAFT_X] > 0.0 ? 1 : 0;
        return 1;
    }
    return 0;
}

/* One shaft transition at guards g, if one is due (the native rule, shaft.h): moving ->
 * held when the speed crosses zero (the speed is set exactly to rest), held -> moving
 * when the net torque overcomes friction one way. Without a stick state the direction
 * flips with the sign of the speed. Returns 1 if the modes changed. */
static int shaft_transition(int *mode, double *x, const double *g, const double *band)
{
    const int direction = IS_HELD(mode) ? 0 : (mode[MODE_DIR] == 1 ? 1 : -1);
    const int g_fwd = direction == 0 ? NZI - 2 : 0; /* the guard of each side */
    const int g_rev = direction == 0 ? NZI - 1 : 1;
    int side;
    int next;

    if (direction >= 0 && g[g_fwd] < -band[g_fwd]) {
        side = 0;
    } else if (direction <= 0 && g[g_rev] < -band[g_rev]) {
        side = 1;
    } else {
        return 0;
    }
    if (!HAS_STICK) {
        mode[MODE_DIR] = !mode[MODE_DIR];
        return 1;
    }
    next = shaft_after_event(direction, side);
    mode[MODE_HELD] = next == 0;
    if (next == 0) {
        x[SHAFT_X] = 0.0;
    } else {
        mode[MODE_DIR] = next > 0;
    }
    return 1;
}

/* Everything at one point: derivatives dx (may be NULL) and outputs y (may be NULL). */
static int evaluate(const double *p, const double *u, const int *mode, double t,
                    const double *x, double *dx, double *y);

int model_derivatives(const double *p, const double *u, const int *mode, double t,
                      const double *x, double *dx)
{
    return evaluate(p, u, mode, t, x, dx, NULL);
}

int model_outputs(const double *p, const double *u, const int *mode, double t,
                  const double *x, double *y)
{
    return evaluate(p, u, mode, t, x, NULL, y);
}

double model_next_sample_time(const double *p, double t)
{
    return NCH > 0 && MODEL_SAMPLED ? cosim_clock_next(t, PWM_PERIOD(p), 0.0) : INFINITY;
}

/* ---- directional derivatives: forward tangents ----------------------------------------
 * Within a configuration the circuit solution is z = M^-1 b(X, u) with M fixed, so its
 * tangent is dz = M^-1 db, db from the sympy Jacobian of the branch EMFs and the state
 * seeds; the mechanics, ledger terms and outputs chain the sympy Jacobians of their
 * symbolic definitions (link_jacobians). The PWM edges and commutations are events, not
 * part of f, so these are the exact derivatives of f and y between events. */

/* Tangent along the argument seed s of the solution of configuration `key` (inverse
 * ev->minv): branch voltage and current tangents dv, di. */
static void circuit_tangent(unsigned long key, const CcEval *ev, const SymJac *J, const double *s,
                            double *dv, double *di)
{
    double db[CC_NB];
    double dz[CC_NZ];
    int r;
    int k;

    for (k = 0; k < CC_NB; k++) {
        if (cc_branch_kind[k] == 0) {
            db[k] = jac_dot(cc_branch_on(key, k) ? J->emf_on : J->emf_off, k, s);
        } else {
            db[k] = cc_branch_kind[k] == 3 ? 0.0 : s[cc_branch_state[k]];
        }
    }
    for (r = 0; r < CC_NZ; r++) {
        double sum = 0.0;
        for (k = 0; k < CC_NB; k++) {
            sum += ev->minv[r * CC_NZ + CC_NV + k] * db[k];
        }
        dz[r] = sum;
    }
    for (k = 0; k < CC_NB; k++) {
        dv[k] = (cc_branch_pos[k] >= 0 ? dz[cc_branch_pos[k]] : 0.0)
                - (cc_branch_neg[k] >= 0 ? dz[cc_branch_neg[k]] : 0.0);
        di[k] = dz[CC_NV + k];
    }
}

/* Mechanical rows (tf_mech, NM), ledger rows (tf_ledger, 4) and outputs (ty) of one
 * tangent, for both fidelities: s the argument seed with its I and Pemf entries filled,
 * sx the FMU state seed, dp the branch power tangents d(v i), dv the voltage tangents. */
static void link_tangent(const SymJac *J, const int *mode, const double *s, const double *sx,
                         const double *dp, const double *dv, double *tf_mech, double *tf_ledger,
                         double *ty)
{
    const double dl_in = jac_dot(J->ledger, 0, s);
    const double dl_loss = jac_dot(J->ledger, 1, s);
    double dP_rege = 0.0;
    double dP_res = 0.0;
    double dP_src = 0.0;
    int k;

    for (k = 0; k < N_STORAGE; k++) {
        dP_rege += dp[storage_branches[k]];
    }
    for (k = 0; k < N_LOSS; k++) {
        dP_res += dp[loss_branches[k]];
    }
    for (k = 0; k < N_SOURCE; k++) {
        dP_src -= dp[source_branches[k]];
    }
    for (k = 0; k < NM; k++) {
        tf_mech[k] = jac_dot(J->mech, k, s);
    }
    if (IS_HELD(mode)) {
        tf_mech[SHAFT_M] = 0.0; /* held by friction: no acceleration */
    }
    tf_ledger[0] = dP_rege;
    tf_ledger[1] = dP_res + dl_loss;
    tf_ledger[2] = dP_src + dl_in;
    tf_ledger[3] = 0.0;
    if (ty != NULL) {
        outputs_tangent(J, s, sx, dv, dP_rege, dP_res + dl_loss, dP_src + dl_in, ty);
    }
}

/* Scatter one tangent into column `c` of the Jacobian blocks (states first, then inputs). */
static void jacobian_column(int c, const double *tf, const double *ty, double *dfdx,
                            double *dfdu, double *dydx, double *dydu)
{
    double *f = c < NX ? dfdx : dfdu;
    double *y = c < NX ? dydx : dydu;
    const int n = c < NX ? NX : NIN;
    const int col = c < NX ? c : c - NX;
    int r;

    for (r = 0; r < NX && f != NULL; r++) {
        f[r * n + col] = tf[r];
    }
    for (r = 0; r < NY && y != NULL; r++) {
        y[r * n + col] = ty[r];
    }
}


#endif /* COSIM_NETLIST_MODEL_H */
