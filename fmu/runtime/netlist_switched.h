/*
 * netlist_switched.h -- included by the model files that cosim.fmu.export generates from a cosim
 * System (never by the runtime itself), after the tables and generated functions it
 * reads (see export.py, generate_system_model).
 *
 * The switched fidelity of a netlist model: PWM channels as time-driven switches,
 * diodes and clamps as state-driven ones; derivatives, events and the Jacobian.
 */
#ifndef COSIM_NETLIST_SWITCHED_H
#define COSIM_NETLIST_SWITCHED_H
/* ---- switched fidelity ------------------------------------------------------------ */

static unsigned long mode_key(const int *mode)
{
    unsigned long diodes = 0UL;
    int d;

    for (d = 0; d < ND; d++) {
        if (mode[MODE_D0 + d]) {
            diodes |= 1UL << d;
        }
    }
    return make_key(mode[MODE_DIR], mode, diodes);
}

static int evaluate_circuit(const double *p, const double *u, const int *mode, double t,
                            const double *x, CcEval *ev)
{
    return cc_evaluate(p, u, x, t, mode_key(mode), ev);
}

static int evaluate(const double *p, const double *u, const int *mode, double t,
                    const double *x, double *dx, double *y)
{
    CcEval ev;
    LinkPowers w;
    double lt[2];
    const double *X = x; /* the full state leads the state vector */
    const double dirn = mode[MODE_DIR] ? 1.0 : -1.0;
    int j;
    int rc = evaluate_circuit(p, u, mode, t, x, &ev);

    if (rc != 0) {
        return rc;
    }
    motor_currents(X, w.I);
    branch_powers(ev.v, ev.i, &w);
    ledger_terms(p, u, X, w.I, w.Pemf, dirn, lt);
    if (dx != NULL) {
        circuit_rates(p, ev.v, ev.i, dx);
        mech_rhs(p, u, X, w.I, w.Pemf, dirn, dx + NXC);
        if (IS_HELD(mode)) {
            dx[SHAFT_X] = 0.0; /* held by friction: no acceleration */
        }
        ledger_rates(&w, lt, dx);
        if (NPM > 0) {
            double ys[NZ1(NYS)];
            sym_outputs(p, u, X, w.I, w.Pemf, dirn, ys);
            for (j = 0; j < NPM; j++) {
                dx[PM0 + j] = ys[pm_source[j]]; /* integrals of the period means */
            }
        }
    }
    if (y != NULL) {
        fill_outputs(p, u, X, w.I, w.Pemf, dirn, x, ev.v, w.rege, w.res + lt[1], w.src + lt[0],
                     y);
    }
    return 0;
}

int model_initialize(const double *p, const double *u, const int *mode, double t, double *x)
{
    double I[NZ1(NMOT)];

    (void)mode;
    (void)t;
    motor_currents(x, I);
    store_initial_energy(p, u, x, I, x);
    return 0;
}

int model_event_indicators(const double *p, const double *u, const int *mode, double t,
                           const double *x, double *g)
{
    double e_off[CC_NB];
    double e_on[CC_NB];
    CcEval ev;
    const double w = SHAFT_SPEED(u, x);
    int d;
    int rc = evaluate_circuit(p, u, mode, t, x, &ev);

    if (rc != 0) {
        return rc;
    }
    cc_branch_emf(p, u, x, t, e_off, e_on);
    g[0] = !IS_HELD(mode) && mode[MODE_DIR] == 1 ? w : 1.0;
    g[1] = !IS_HELD(mode) && mode[MODE_DIR] == 0 ? -w : 1.0;
    for (d = 0; d < ND; d++) {
        const int k = diode_branch[d];
        const int on = mode[MODE_D0 + d];
        g[2 + 2 * d] = on ? 1.0 : e_on[k] - ev.v[k];
        g[3 + 2 * d] = on ? ev.i[k] : 1.0;
    }
#if HAS_STICK
    if (IS_HELD(mode)) {
        LinkPowers lw;
        double dm[NZ1(NM)];
        motor_currents(x, lw.I);
        branch_powers(ev.v, ev.i, &lw);
        mech_rhs(p, u, x, lw.I, lw.Pemf, 1.0, dm); /* friction opposing forward motion */
        g[NZI - 2] = A_HYST - dm[SHAFT_M];
        mech_rhs(p, u, x, lw.I, lw.Pemf, -1.0, dm); /* friction opposing reverse motion */
        g[NZI - 1] = dm[SHAFT_M] + A_HYST;
    } else {
        g[NZI - 2] = 1.0;
        g[NZI - 1] = 1.0;
    }
#endif
    return 0;
}

/* The on and off offsets within the PWM period of every channel, from its duty. */
static void channel_pulses(const double *p, const double *u, double *on, double *off)
{
    double duty[NZ1(NCH)];
    int k;

    channel_duties(p, u, duty);
    for (k = 0; k < NCH; k++) {
        pwm_interval(duty[k], PWM_PERIOD(p), &on[k], &off[k]);
    }
}

int model_update_modes(const double *p, const double *u, int *mode, double t,
                       double *x, const double *band, int max_passes)
{
    double g[NZI];
    double on[NZ1(NCH)];
    double off[NZ1(NCH)];
    const double period = PWM_PERIOD(p);
    /* the diode rule's limit; the shaft's stop and break-away count as flips here */
    const int limit = diode_flip_limit(ND) + 2 * HAS_STICK;
    uint64_t seen[MAX_DIODE_FLIPS];
    int n_seen = 0;
    int total = 0;
    int k;

    (void)max_passes; /* the search ends by the native rule (diode_rule.h) */

    if (!modes_valid(mode)) {
        return -2;
    }
    channel_pulses(p, u, on, off);
    for (k = 0; k < NCH; k++) {
        const int next = cosim_pwm_gate(t, period, 0.0, on[k], off[k]);
        if (next != mode[k]) {
            mode[k] = next;
            total++;
        }
    }
    total += shaft_unpin(mode, x);
    /* Direction first (it reassigns the channels), then the diodes: flip the most
     * violated one at a time (currents weigh per mA, voltages per V), as the Python
     * engine's consistent_diodes does, until none is violated; the native rule ends a
     * search that cycles or does not settle (the pattern: diodes, direction, shaft). */
    for (;;) {
        uint64_t pattern = ((uint64_t)mode[MODE_DIR] << 1) | (uint64_t)IS_HELD(mode);
        double worst = 0.0;
        int worst_d = -1;
        int d;
        for (d = 0; d < ND; d++) {
            pattern |= (uint64_t)(mode[MODE_D0 + d] != 0) << (d + 2);
        }
        if (model_event_indicators(p, u, mode, t, x, g) != 0) {
            return -3;
        }
        if (shaft_transition(mode, x, g, band)) {
            if (diode_search_gives_up(seen, &n_seen, pattern, limit)) {
                return -1;
            }
            total++;
            continue;
        }
        for (d = 0; d < ND; d++) {
            double violation;
            violation = diode_violation(mode[MODE_D0 + d], g[3 + 2 * d] + band[3 + 2 * d],
                                        -g[2 + 2 * d] - band[2 + 2 * d], DIODE_CURRENT_UNIT);
            if (violation > worst) {
                worst = violation;
                worst_d = d;
            }
        }
        if (worst_d < 0) {
            return total;
        }
        if (diode_search_gives_up(seen, &n_seen, pattern, limit)) {
            return -1;
        }
        mode[MODE_D0 + worst_d] = !mode[MODE_D0 + worst_d];
        total++;
    }
}

double model_next_time_event(const double *p, const double *u, double t)
{
    double on[NZ1(NCH)];
    double off[NZ1(NCH)];
    const double period = PWM_PERIOD(p);
    double next = INFINITY;
    int c;

    channel_pulses(p, u, on, off);
    for (c = 0; c < NCH; c++) {
        const double edge = cosim_pwm_next_edge(t, period, 0.0, on[c], off[c]);
        if (edge < next) {
            next = edge;
        }
    }
    return next;
}

/* Jacobian by forward tangents (see circuit_tangent), one column per state and input. */
int model_jacobian(const double *p, const double *u, const int *mode, double t,
                   const double *x, double *dfdx, double *dfdu, double *dydx, double *dydu)
{
    SymJac J;
    CcEval ev;
    LinkPowers w;
    const double dirn = mode[MODE_DIR] ? 1.0 : -1.0;
    const unsigned long key = mode_key(mode);
    int c;
    int k;
    int rc;

    if (dfdx == NULL && dfdu == NULL && dydx == NULL && dydu == NULL) {
        return 0;
    }
    rc = cc_evaluate(p, u, x, t, key, &ev);
    if (rc != 0) {
        return rc;
    }
    motor_currents(x, w.I);
    branch_powers(ev.v, ev.i, &w);
    circuit_jacobians(p, u, x, &J);
    link_jacobians(p, u, x, w.I, w.Pemf, dirn, &J);
    for (c = 0; c < NX + NIN; c++) {
        double sx[NZ1(NX)];
        double s[NA];
        double tf[NZ1(NX)];
        double ty[NZ1(NY)];
        double dv[CC_NB];
        double di[CC_NB];
        double dp[CC_NB];
        const int want_y = c < NX ? dydx != NULL : dydu != NULL;
        if (c < NX ? (dfdx == NULL && dydx == NULL) : (dfdu == NULL && dydu == NULL)) {
            continue;
        }
        memset(sx, 0, sizeof sx);
        memset(s, 0, sizeof s);
        if (c < NX) {
            sx[c] = 1.0;
        } else if (!model_input_sampled[c - NX]) {
            s[A_U + c - NX] = 1.0; /* a held input acts at its next sampling instant only */
        }
        for (k = 0; k < NXF; k++) {
            s[k] = sx[k]; /* the full state leads the state vector */
        }
        circuit_tangent(key, &ev, &J, s, dv, di);
        for (k = 0; k < CC_NB; k++) {
            dp[k] = dv[k] * ev.i[k] + ev.v[k] * di[k];
        }
        circuit_rates(p, dv, di, tf);
        for (k = 0; k < NMOT; k++) {
            s[A_I + k] = s[motor_state[k]];
            s[A_P + k] = dp[motor_emf[k]];
        }
        link_tangent(&J, mode, s, sx, dp, dv, tf + NXC, tf + E0, want_y ? ty : NULL);
        for (k = 0; k < NPM; k++) {
            tf[PM0 + k] = jac_dot(J.sym, pm_source[k], s);
        }
        jacobian_column(c, tf, ty, dfdx, dfdu, dydx, dydu);
    }
    return 0;
}

#endif /* COSIM_NETLIST_SWITCHED_H */
