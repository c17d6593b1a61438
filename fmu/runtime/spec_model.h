/*
 * spec_model.h -- included by the model files that cosim.fmu.generate writes from a
 * SwitchedModelSpec (never by the runtime itself), after the tables and functions it
 * reads: SPEC_NS, SPEC_NT, SPEC_NG, SPEC_SAMPLED; the transition table spec_tr_switch[],
 * spec_tr_source[], spec_tr_target[]; the gated switches spec_gate_switch[];
 * spec_guards(p, u, mode, t, x, g) (every transition's guard, its switch at the source
 * mode), spec_gates(p, u, period, phase, on, off) (each gate's PWM numbers) and
 * spec_sample(p, period, phase) (the sampling clock); SPEC_NX, SPEC_NU, SPEC_NY and the
 * tables of functions per configuration spec_f[SPEC_N_F] (derivatives), spec_y[SPEC_N_Y]
 * (outputs), spec_jac[SPEC_N_JAC] (the four Jacobian blocks, row-major), one entry if the
 * expressions are the same in every configuration.
 *
 * The switching rules of such a model: a transition's indicator is its guard while its
 * switch is in the source mode (else 1, inactive); a PWM gate follows its carrier; a
 * switch leaves its mode where its guard is below minus its band, unless its gate moved
 * it in the same pass; passes repeat until no switch changes.
 */
#ifndef COSIM_SPEC_MODEL_H
#define COSIM_SPEC_MODEL_H

#include <math.h>
#include <string.h>

/* Index of the configuration of mode among n (first switch fastest; 0 if n is 1), -1 if
 * a switch is in none of its modes. */
static int spec_configuration(const int *mode, int n)
{
    int index = 0;
    int stride = 1;
    int k;

    for (k = 0; k < SPEC_NS; k++) {
        if (mode[k] < 0 || mode[k] >= model_switch_n_modes[k]) {
            return -1;
        }
        index += stride * mode[k];
        stride *= model_switch_n_modes[k];
    }
    return n == 1 ? 0 : index;
}

/* The entry of table (n functions: one per configuration, or one for all) for mode,
 * called at (p, u, t, x) into out; -2 if a switch is in none of its modes. */
static int spec_call(SpecF *const *table, int n, const double *p, const double *u,
                     const int *mode, double t, const double *x, double *out)
{
    const int c = spec_configuration(mode, n);

    if (c < 0) {
        return -2;
    }
    table[c](p, u, mode, t, x, out);
    return 0;
}

int model_derivatives(const double *p, const double *u, const int *mode, double t,
                      const double *x, double *dx)
{
    return spec_call(spec_f, SPEC_N_F, p, u, mode, t, x, dx);
}

int model_outputs(const double *p, const double *u, const int *mode, double t,
                  const double *x, double *y)
{
    return spec_call(spec_y, SPEC_N_Y, p, u, mode, t, x, y);
}

/* The blocks asked for (not NULL) of the Jacobian [df/dx df/du; dy/dx dy/du]. */
int model_jacobian(const double *p, const double *u, const int *mode, double t,
                   const double *x, double *dfdx, double *dfdu, double *dydx, double *dydu)
{
    double fx[SPEC_NX * SPEC_NX + 1];
    double fu[SPEC_NX * SPEC_NU + 1];
    double yx[SPEC_NY * SPEC_NX + 1];
    double yu[SPEC_NY * SPEC_NU + 1];
    const int c = spec_configuration(mode, SPEC_N_JAC);

    if (c < 0) {
        return -2;
    }
    memset(fx, 0, sizeof fx);
    memset(fu, 0, sizeof fu);
    memset(yx, 0, sizeof yx);
    memset(yu, 0, sizeof yu);
    spec_jac[c](p, u, mode, t, x, fx, fu, yx, yu);
    if (dfdx != NULL) {
        memcpy(dfdx, fx, sizeof(double) * SPEC_NX * SPEC_NX);
    }
    if (dfdu != NULL) {
        memcpy(dfdu, fu, sizeof(double) * SPEC_NX * SPEC_NU);
    }
    if (dydx != NULL) {
        memcpy(dydx, yx, sizeof(double) * SPEC_NY * SPEC_NX);
    }
    if (dydu != NULL) {
        memcpy(dydu, yu, sizeof(double) * SPEC_NY * SPEC_NU);
    }
    return 0;
}

int model_event_indicators(const double *p, const double *u, const int *mode, double t,
                           const double *x, double *g)
{
    int j;

    spec_guards(p, u, mode, t, x, g);
    for (j = 0; j < SPEC_NT; j++) {
        if (mode[spec_tr_switch[j]] != spec_tr_source[j]) {
            g[j] = 1.0;
        }
    }
    return 0;
}

int model_update_modes(const double *p, const double *u, int *mode, double t, double *x,
                       const double *band, int max_passes)
{
    double g[SPEC_NT > 0 ? SPEC_NT : 1];
    double period[SPEC_NG > 0 ? SPEC_NG : 1];
    double phase[SPEC_NG > 0 ? SPEC_NG : 1];
    double on[SPEC_NG > 0 ? SPEC_NG : 1];
    double off[SPEC_NG > 0 ? SPEC_NG : 1];
    int next[SPEC_NS > 0 ? SPEC_NS : 1];
    int total = 0;
    int pass;
    int k;
    int j;

    if (spec_configuration(mode, 1) < 0) {
        return -2;
    }
    spec_gates(p, u, period, phase, on, off);
    for (pass = 0; pass < max_passes; pass++) {
        int changes = 0;
        for (k = 0; k < SPEC_NS; k++) {
            next[k] = mode[k];
        }
        for (j = 0; j < SPEC_NG; j++) {
            next[spec_gate_switch[j]] = cosim_pwm_gate(t, period[j], phase[j], on[j], off[j]);
        }
        if (SPEC_NT > 0 && model_event_indicators(p, u, mode, t, x, g) != 0) {
            return -3;
        }
        for (j = 0; j < SPEC_NT; j++) {
            k = spec_tr_switch[j];
            if (mode[k] == spec_tr_source[j] && next[k] == spec_tr_source[j] && g[j] < -band[j]) {
                next[k] = spec_tr_target[j];
            }
        }
        for (k = 0; k < SPEC_NS; k++) {
            if (next[k] != mode[k]) {
                mode[k] = next[k];
                changes++;
            }
        }
        if (changes == 0) {
            return total;
        }
        total += changes;
    }
    return -1;
}

double model_next_time_event(const double *p, const double *u, double t)
{
    double period[SPEC_NG > 0 ? SPEC_NG : 1];
    double phase[SPEC_NG > 0 ? SPEC_NG : 1];
    double on[SPEC_NG > 0 ? SPEC_NG : 1];
    double off[SPEC_NG > 0 ? SPEC_NG : 1];
    double next = INFINITY;
    int j;

    spec_gates(p, u, period, phase, on, off);
    for (j = 0; j < SPEC_NG; j++) {
        const double edge = cosim_pwm_next_edge(t, period[j], phase[j], on[j], off[j]);
        if (edge < next) {
            next = edge;
        }
    }
    return next;
}

double model_next_sample_time(const double *p, double t)
{
    double period;
    double phase;

    if (!SPEC_SAMPLED) {
        return INFINITY;
    }
    spec_sample(p, &period, &phase);
    return cosim_clock_next(t, period, phase);
}

#endif /* COSIM_SPEC_MODEL_H */
