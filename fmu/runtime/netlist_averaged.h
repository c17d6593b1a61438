/*
 * netlist_averaged.h -- included by the model files that cosim.fmu.export generates from a cosim
 * System (never by the runtime itself), after the tables and generated functions it
 * reads (see export.py, generate_system_model).
 *
 * The averaged fidelity of a netlist model (cosim.engines.averaged_forms: L -> 0,
 * pattern-weighted). The generated tables carry the L -> 0 circuit itself: every inductor
 * is a short (cc_branch_kind 3, v = 0, its current a tableau unknown), so a configuration's
 * tableau solution is its settled solution (the engine's PatternForm) and its tangent is
 * circuit_tangent's. This header only searches the diodes, weights the PWM patterns and
 * carries the slow model (derivatives, outputs, stick/slip guards, Jacobian).
 */
#ifndef COSIM_NETLIST_AVERAGED_H
#define COSIM_NETLIST_AVERAGED_H

/* The cycle fidelity (netlist_cycle.h) defines COSIM_CYCLE_AVERAGE and its own average()
 * (the cycle tables instead of the L -> 0 patterns); the slow model below (derivatives,
 * outputs, stick/slip guards, Jacobian) is the same for both. */
#ifndef COSIM_CYCLE_AVERAGE
/* The settled inductor currents (or their tangents) i of an L -> 0 solution into X. */
static void settled_currents(const double *i, double *X)
{
    int k;

    for (k = 0; k < CC_NB; k++) {
        if (cc_branch_kind[k] == 3) {
            X[cc_branch_state[k]] = i[k];
        }
    }
}

/* The most violated diode or clamp of the evaluated point (diode_rule.h), -1 if none; its
 * violation in *worst (0 if none). */
static int worst_diode(const double *p, const double *u, const double *X, double t,
                       unsigned long diodes, const CcEval *ev, double *worst)
{
    double e_off[CC_NB];
    double e_on[CC_NB];
    int worst_d = -1;
    int dd;

    *worst = 0.0;
    cc_branch_emf(p, u, X, t, e_off, e_on);
    for (dd = 0; dd < ND; dd++) {
        const int kb = diode_branch[dd];
        const double violation = diode_violation((int)((diodes >> dd) & 1UL), ev->i[kb],
                                                  ev->v[kb] - e_on[kb], DIODE_CURRENT_UNIT);
        if (violation > *worst) {
            *worst = violation;
            worst_d = dd;
        }
    }
    return worst_d;
}

/* The memo key of the last pattern settled (a gate pattern's keys are far smaller). */
#define SETTLED_LAST (~0UL)

/* The diodes of one gate pattern consistent in the L -> 0 limit, as
 * cosim.engines.averaged_forms.AveragedModel.settle finds them: each candidate judged by
 * its own settled solution, the most violated diode flipped first, the search ended by
 * the native rule (diode_rule.h); from the pattern last found for these gates, then from
 * all blocking; if both give up, the least violated pattern met. ev is left at the
 * result, *key_out is its configuration. */
static int settle(const double *p, const double *u, double t, int dir, const int *channel_on,
                  const double *X, CcEval *ev, unsigned long *key_out)
{
    const int limit = diode_flip_limit(ND);
    double best_violation = INFINITY;
    unsigned long memo_key = (unsigned long)dir;
    unsigned long seed = 0UL;
    unsigned long best;
    int pass;
    int c;

    for (c = 0; c < NCH; c++) {
        memo_key |= (unsigned long)(channel_on[c] ? 1 : 0) << (c + 1);
    }
    /* A pattern not met yet starts from the last one settled, as the engine's does. */
    if (!cc_memo_get(p, memo_key, &seed)) {
        cc_memo_get(p, SETTLED_LAST, &seed);
    }
    best = seed;
    for (pass = 0; pass < 2; pass++) {
        uint64_t seen[MAX_DIODE_FLIPS];
        unsigned long d = pass == 0 ? seed : 0UL;
        int n_seen = 0;
        for (;;) {
            double worst;
            int j;
            const int rc = cc_evaluate(p, u, X, t, make_key(dir, channel_on, d), ev);
            if (rc != 0) {
                return rc;
            }
            j = worst_diode(p, u, X, t, d, ev, &worst);
            if (j < 0) { /* consistent: ev holds its solution */
                cc_memo_put(p, memo_key, d);
                cc_memo_put(p, SETTLED_LAST, d);
                *key_out = make_key(dir, channel_on, d);
                return 0;
            }
            if (worst < best_violation) {
                best_violation = worst;
                best = d;
            }
            if (diode_search_gives_up(seen, &n_seen, d, limit)) {
                break;
            }
            d ^= 1UL << j;
        }
    }
    cc_memo_put(p, memo_key, best);
    cc_memo_put(p, SETTLED_LAST, best);
    *key_out = make_key(dir, channel_on, best);
    return cc_evaluate(p, u, X, t, *key_out, ev);
}

/* Tangent of the on interval (pwm_interval) along a duty tangent dduty: a quantised or
 * saturated duty is locally constant. */
static void pwm_interval_tangent(double duty, double dduty, double period, double *don,
                                 double *doff)
{
    double on;
    double off;

    pwm_interval(duty, period, &on, &off);
    if (PWM_QUANTISED || !(duty > 0.0) || duty >= 1.0) {
        *don = 0.0;
        *doff = 0.0;
        return;
    }
    *doff = PWM_CENTRED ? 0.5 * dduty * period : dduty * period;
    *don = on >= off ? *doff : (PWM_CENTRED ? -0.5 * dduty * period : 0.0);
}

#endif /* COSIM_CYCLE_AVERAGE */

#define NSEED (NX + NIN)

/* The full state X (zero where the FMU keeps no state) of the FMU's states x. */
static void full_state(const double *x, double *X)
{
    int k;

    memset(X, 0, sizeof(double) * NZ1(NXF));
    for (k = 0; k < (int)(sizeof fmu_state_x / sizeof fmu_state_x[0]) && k < E0; k++) {
        X[fmu_state_x[k]] = x[k];
    }
}

#ifdef COSIM_CYCLE_AVERAGE
static int average(const double *p, const double *u, const int *mode, double t,
                   const double *x, double *Xa, double *va, double *ia, double *pa, int ns,
                   const double *S, double *dXa, double *dva, double *dia, double *dpa);
/* The cycle outputs (y[NY - NCYCLE_Y ...]) and their tangent along the argument seed s. */
static void cycle_outputs(const double *p, const double *u, const int *mode, const double *x,
                          double *yc);
static void cycle_outputs_tangent(const double *p, const double *u, const int *mode,
                                  const double *x, const double *s, double *tyc);
#else
/* The PWM period's cut points, sorted (cuts[order[a]]): 0, the period and every channel's
 * on and off instants, from the duties; with their tangents along the ns seeds S
 * (dcuts[q], same order). Between two cuts the gates hold: one pattern. */
typedef struct {
    double on[NZ1(NCH)];
    double off[NZ1(NCH)];
    double cuts[2 * NCH + 2];
    double dcuts[NSEED][2 * NCH + 2];
    int order[2 * NCH + 2];
} PwmCuts;

static void pwm_cuts(const double *p, const double *u, int ns, const double *S, const SymJac *J,
                     PwmCuts *c)
{
    double duty[NZ1(NCH)];
    const double period = PWM_PERIOD(p);
    int a;
    int k;
    int q;

    channel_duties(p, u, duty);
    c->cuts[0] = 0.0;
    c->cuts[1] = period;
    for (k = 0; k < NCH; k++) {
        pwm_interval(duty[k], period, &c->on[k], &c->off[k]);
        c->cuts[2 + 2 * k] = c->on[k];
        c->cuts[3 + 2 * k] = c->off[k];
    }
    for (q = 0; q < ns; q++) {
        c->dcuts[q][0] = 0.0;
        c->dcuts[q][1] = 0.0;
        for (k = 0; k < NCH; k++) {
            pwm_interval_tangent(duty[k], jac_dot(J->duty, k, S + q * NA), period,
                                 &c->dcuts[q][2 + 2 * k], &c->dcuts[q][3 + 2 * k]);
        }
    }
    for (a = 0; a < 2 * NCH + 2; a++) {
        int b = a - 1;
        c->order[a] = a; /* insertion sort of the cut indices by time */
        while (b >= 0 && c->cuts[c->order[b]] > c->cuts[a]) {
            c->order[b + 1] = c->order[b];
            b--;
        }
        c->order[b + 1] = a;
    }
}

/* Cycle averages at x: full state with mean currents, mean branch v, i and power; and,
 * for ns argument seeds S (ns x NA, inductor entries ignored), their tangents dXa
 * (ns x NXF), dva, dia, dpa (ns x CC_NB). Each pattern's L -> 0 solution is weighted by
 * its fraction of the period (cosim.engines.averaged_forms.AveragedModel.average). */
static int average(const double *p, const double *u, const int *mode, double t,
                   const double *x, double *Xa, double *va, double *ia, double *pa, int ns,
                   const double *S, double *dXa, double *dva, double *dia, double *dpa)
{
    PwmCuts c;
    double X[NZ1(NXF)];
    SymJac J;
    const double period = PWM_PERIOD(p);
    int a;
    int k;

    full_state(x, X);
    memset(Xa, 0, sizeof(double) * NZ1(NXF));
    memset(va, 0, sizeof(double) * CC_NB);
    memset(ia, 0, sizeof(double) * CC_NB);
    memset(pa, 0, sizeof(double) * CC_NB);
    if (ns > 0) {
        memset(dXa, 0, sizeof(double) * ns * NZ1(NXF));
        memset(dva, 0, sizeof(double) * ns * CC_NB);
        memset(dia, 0, sizeof(double) * ns * CC_NB);
        memset(dpa, 0, sizeof(double) * ns * CC_NB);
        circuit_jacobians(p, u, X, &J);
    }
    pwm_cuts(p, u, ns, S, &J, &c);
    for (a = 0; a + 1 < 2 * NCH + 2; a++) {
        const int i0 = c.order[a];
        const int i1 = c.order[a + 1];
        const double frac = (c.cuts[i1] - c.cuts[i0]) / period;
        const double mid = 0.5 * (c.cuts[i0] + c.cuts[i1]);
        int channel_on[NZ1(NCH)];
        double Xs[NZ1(NXF)];
        CcEval ev;
        unsigned long key;
        int q;
        int rc;
        if (!(c.cuts[i1] > c.cuts[i0])) {
            continue;
        }
        for (k = 0; k < NCH; k++) {
            channel_on[k] = c.on[k] <= mid && mid < c.off[k];
        }
        rc = settle(p, u, t, mode[MODE_DIR], channel_on, X, &ev, &key);
        if (rc != 0) {
            return rc;
        }
        memcpy(Xs, X, sizeof Xs);
        settled_currents(ev.i, Xs);
        for (k = 0; k < NXF; k++) {
            Xa[k] += frac * Xs[k];
        }
        for (k = 0; k < CC_NB; k++) {
            va[k] += frac * ev.v[k];
            ia[k] += frac * ev.i[k];
            pa[k] += frac * ev.v[k] * ev.i[k];
        }
        if (ns > 0) {
            circuit_jacobians(p, u, Xs, &J); /* EMFs at this pattern's settled state */
        }
        for (q = 0; q < ns; q++) {
            double s[NA];
            double dv[CC_NB];
            double di[CC_NB];
            const double dfrac = (c.dcuts[q][i1] - c.dcuts[q][i0]) / period;
            memcpy(s, S + q * NA, sizeof s);
            circuit_tangent(key, &ev, &J, s, dv, di);
            settled_currents(di, s);
            for (k = 0; k < NXF; k++) {
                dXa[q * NZ1(NXF) + k] += dfrac * Xs[k] + frac * s[k];
            }
            for (k = 0; k < CC_NB; k++) {
                dva[q * CC_NB + k] += dfrac * ev.v[k] + frac * dv[k];
                dia[q * CC_NB + k] += dfrac * ev.i[k] + frac * di[k];
                dpa[q * CC_NB + k] += dfrac * ev.v[k] * ev.i[k]
                                      + frac * (dv[k] * ev.i[k] + ev.v[k] * di[k]);
            }
        }
    }
    return 0;
}
#endif /* COSIM_CYCLE_AVERAGE */

/* Motor currents, EMF powers and ledger powers of cycle averages (Xa, pa). */
static void average_powers(const double *Xa, const double *pa, LinkPowers *w)
{
    double ones[CC_NB];
    int k;

    for (k = 0; k < CC_NB; k++) {
        ones[k] = 1.0; /* pa already holds the mean power v i of each branch */
    }
    motor_currents(Xa, w->I);
    branch_powers(pa, ones, w);
}

static int evaluate(const double *p, const double *u, const int *mode, double t,
                    const double *x, double *dx, double *y)
{
    double Xa[NXF > 0 ? NXF : 1];
    double va[CC_NB];
    double ia[CC_NB];
    double pa[CC_NB];
    LinkPowers w;
    double lt[2];
    const double dirn = mode[MODE_DIR] ? 1.0 : -1.0;
    const double *X = Xa;
    int k;
    int rc = average(p, u, mode, t, x, Xa, va, ia, pa, 0, NULL, NULL, NULL, NULL, NULL);

    if (rc != 0) {
        return rc;
    }
    average_powers(Xa, pa, &w);
    ledger_terms(p, u, Xa, w.I, w.Pemf, dirn, lt);
    if (dx != NULL) {
        double dX[NXF > 0 ? NXF : 1];
        memset(dX, 0, sizeof dX);
        circuit_rates(p, va, ia, dX);
        mech_rhs(p, u, Xa, w.I, w.Pemf, dirn, dX + NXC);
        if (IS_HELD(mode)) {
            dX[NXC + SHAFT_M] = 0.0; /* held by friction: no acceleration */
        }
        for (k = 0; k < E0; k++) {
            dx[k] = dX[fmu_state_x[k]];
        }
        ledger_rates(&w, lt, dx);
    }
    if (y != NULL) {
        fill_outputs(p, u, X, w.I, w.Pemf, dirn, x, va, w.rege, w.res + lt[1], w.src + lt[0], y);
#ifdef COSIM_CYCLE_AVERAGE
        cycle_outputs(p, u, mode, x, y + NY - NCYCLE_Y);
#endif
    }
    return 0;
}

int model_initialize(const double *p, const double *u, const int *mode, double t, double *x)
{
    double X[NZ1(NXF)];
    double I[NZ1(NMOT)];
    int k;

    (void)mode;
    (void)t;
    full_state(x, X);
    for (k = 0; k < NMOT; k++) {
        I[k] = 0.0;
    }
    store_initial_energy(p, u, X, I, x);
    return 0;
}

int model_event_indicators(const double *p, const double *u, const int *mode, double t,
                           const double *x, double *g)
{
    double X[NZ1(NXF)];
    double w;

    (void)p;
    (void)t;
    full_state(x, X);
    w = SHAFT_SPEED(u, X);
    g[0] = !IS_HELD(mode) && mode[MODE_DIR] == 1 ? w : 1.0;
    g[1] = !IS_HELD(mode) && mode[MODE_DIR] == 0 ? -w : 1.0;
#if HAS_STICK
    g[NZI - 2] = 1.0;
    g[NZI - 1] = 1.0;
    if (IS_HELD(mode)) {
        /* Break-away accelerations, each with the bridge logic and the friction of that
         * direction (cosim.engines.averaged: accel(dirn)). */
        int md[NSWITCH];
        int s;
        for (s = 0; s < 2; s++) {
            double Xa[NXF > 0 ? NXF : 1];
            double va[CC_NB];
            double ia[CC_NB];
            double pa[CC_NB];
            LinkPowers lw;
            double dm[NZ1(NM)];
            int rc;
            memcpy(md, mode, sizeof md);
            md[MODE_DIR] = s == 0 ? 1 : 0;
            rc = average(p, u, md, t, x, Xa, va, ia, pa, 0, NULL, NULL, NULL, NULL, NULL);
            if (rc != 0) {
                return rc;
            }
            average_powers(Xa, pa, &lw);
            mech_rhs(p, u, Xa, lw.I, lw.Pemf, s == 0 ? 1.0 : -1.0, dm);
            g[NZI - 2 + s] = s == 0 ? A_HYST - dm[SHAFT_M] : dm[SHAFT_M] + A_HYST;
        }
    }
#endif
    return 0;
}

int model_update_modes(const double *p, const double *u, int *mode, double t,
                       double *x, const double *band, int max_passes)
{
    double g[NZI];
    int total = 0;
    int pass;

    if (!modes_valid(mode)) {
        return -2;
    }
    total += shaft_unpin(mode, x);
    for (pass = 0; pass < max_passes; pass++) {
        if (model_event_indicators(p, u, mode, t, x, g) != 0) {
            return -3;
        }
        if (!shaft_transition(mode, x, g, band)) {
            return total;
        }
        total++;
    }
    return -1;
}

double model_next_time_event(const double *p, const double *u, double t)
{
    (void)p;
    (void)u;
    (void)t;
    return INFINITY;
}

/* Jacobian by forward tangents through the averages (see circuit_tangent and
 * settled_currents): one seed per state and input, all carried through one pass over
 * the gate patterns. */
int model_jacobian(const double *p, const double *u, const int *mode, double t,
                   const double *x, double *dfdx, double *dfdu, double *dydx, double *dydu)
{
    double S[NSEED * NA];
    double dXa[NSEED * NZ1(NXF)];
    double dva[NSEED * CC_NB];
    double dia[NSEED * CC_NB];
    double dpa[NSEED * CC_NB];
    double Xa[NZ1(NXF)];
    double va[CC_NB];
    double ia[CC_NB];
    double pa[CC_NB];
    LinkPowers w;
    SymJac J;
    const double dirn = mode[MODE_DIR] ? 1.0 : -1.0;
    int c;
    int k;
    int rc;

    if (dfdx == NULL && dfdu == NULL && dydx == NULL && dydu == NULL) {
        return 0;
    }
    memset(S, 0, sizeof S);
    for (c = 0; c < E0; c++) {
        /* Held or not, the derivatives depend on the speed (the motors' emf): only its
         * own derivative is pinned at 0 (link_tangent). */
        S[c * NA + fmu_state_x[c]] = 1.0;
    }
    for (c = 0; c < NIN; c++) {
        if (!model_input_sampled[c]) { /* a held input acts at its next sampling instant only */
            S[(NX + c) * NA + A_U + c] = 1.0;
        }
    }
    rc = average(p, u, mode, t, x, Xa, va, ia, pa, NSEED, S, dXa, dva, dia, dpa);
    if (rc != 0) {
        return rc;
    }
    average_powers(Xa, pa, &w);
    link_jacobians(p, u, Xa, w.I, w.Pemf, dirn, &J);
    for (c = 0; c < NSEED; c++) {
        double sx[NZ1(NX)];
        double s[NA];
        double dX[NZ1(NXF)];
        double tf[NZ1(NX)];
        double ty[NZ1(NY)];
        const int want_y = c < NX ? dydx != NULL : dydu != NULL;
        if (c < NX ? (dfdx == NULL && dydx == NULL) : (dfdu == NULL && dydu == NULL)) {
            continue;
        }
        memset(sx, 0, sizeof sx);
        if (c < NX) {
            sx[c] = 1.0;
        }
        memcpy(s, S + c * NA, sizeof s);
        memcpy(s, dXa + c * NZ1(NXF), sizeof(double) * NXF);
        for (k = 0; k < NMOT; k++) {
            s[A_I + k] = s[motor_state[k]];
            s[A_P + k] = dpa[c * CC_NB + motor_emf[k]];
        }
        memset(dX, 0, sizeof dX);
        circuit_rates(p, dva + c * CC_NB, dia + c * CC_NB, dX);
        link_tangent(&J, mode, s, sx, dpa + c * CC_NB, dva + c * CC_NB, dX + NXC, tf + E0,
                     want_y ? ty : NULL);
#ifdef COSIM_CYCLE_AVERAGE
        if (want_y) {
            cycle_outputs_tangent(p, u, mode, x, S + c * NA, ty + NY - NCYCLE_Y);
        }
#endif
        for (k = 0; k < E0; k++) {
            tf[k] = dX[fmu_state_x[k]];
        }
        jacobian_column(c, tf, ty, dfdx, dfdu, dydx, dydu);
    }
    return 0;
}

#endif /* COSIM_NETLIST_AVERAGED_H */
