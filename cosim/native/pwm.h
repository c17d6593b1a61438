/*
 * pwm.h -- the PWM gate and edge rules of the native core (cosim/native), static
 * functions only; the Python home of the same rules is cosim.control.PWM. Included by
 * the in-process kernel (its gate bits within a period) and the FMU runtime (timing.c
 * exports them to the generated models; netlist_*.h take a channel's on interval).
 *
 * A gate is on at offset s into its period when on <= s < off. Edges are computed from
 * the carrier, never searched; an edge within pwm_time_tolerance(t) of t is due now.
 */
#ifndef COSIM_PWM_H
#define COSIM_PWM_H

#include <math.h>

static inline double pwm_time_tolerance(double t)
{
    return 1e-12 * (1.0 + fabs(t));
}

/* On interval [*on, *off) of a channel within the period (cosim.control.PWM.on_interval):
 * the duty rounded half-to-even to `steps` levels (2^bits - 1; 0: not quantised), edge-
 * aligned from the period start or centred, the switch-on edge delayed by the dead time
 * (never past the switch-off edge). on == off: off all period. */
static inline void pwm_on_interval(double duty, double period, double steps, int centred,
                                   double dead_time, double *on, double *off)
{
    double a;
    double b;

    if (steps > 0.0) {
        duty = nearbyint(duty * steps) / steps;
    }
    if (!(duty > 0.0)) {
        *on = 0.0;
        *off = 0.0;
        return;
    }
    if (duty >= 1.0) {
        *on = 0.0;
        *off = period;
        return;
    }
    a = centred ? 0.5 * (1.0 - duty) * period : 0.0;
    b = centred ? 0.5 * (1.0 + duty) * period : duty * period;
    a += dead_time;
    *on = a > b ? b : a;
    *off = b;
}

/* The gate at offset s into its period. */
static inline int pwm_gate_at(double s, double on, double off)
{
    return on <= s && s < off;
}

/* Clip the on/off offsets into the period; returns 0 if the gate never changes (its
 * value is then *constant_value; 0 for a period that is not positive and finite). */
static inline int pwm_normalize(double period, double *on, double *off, int *constant_value)
{
    double a = *on;
    double b = *off;

    *constant_value = 0;
    if (!(period > 0.0) || !isfinite(period)) {
        return 0;
    }
    a = a > 0.0 ? (a > period ? period : a) : 0.0;
    b = b > a ? (b > period ? period : b) : a;
    *on = a;
    *off = b;
    if (b <= a) {
        return 0;
    }
    if (a <= 0.0 && b >= period) {
        *constant_value = 1;
        return 0;
    }
    return 1;
}

/* The gate at time t of a carrier with this period and phase [s] (an edge within the
 * time tolerance after t counts as passed). */
static inline int pwm_gate(double t, double period, double phase, double on, double off)
{
    int constant_value;
    double probe;
    double s;

    if (!pwm_normalize(period, &on, &off, &constant_value)) {
        return constant_value;
    }
    probe = t + pwm_time_tolerance(t);
    s = probe - (phase + floor((probe - phase) / period) * period);
    if (s < 0.0) {
        s += period;
    } else if (s >= period) {
        s -= period;
    }
    return pwm_gate_at(s, on, off);
}

/* The next tick phase + k period strictly later than t + pwm_time_tolerance(t). */
static inline double pwm_clock_next(double t, double period, double phase)
{
    double limit;
    double k;
    int j;

    if (!(period > 0.0) || !isfinite(period)) {
        return INFINITY;
    }
    limit = t + pwm_time_tolerance(t);
    k = floor((t - phase) / period);
    for (j = 0; j <= 3; j++) { /* in increasing order; floor() may be off by one */
        const double tick = phase + (k + j) * period;
        if (tick > limit) {
            return tick;
        }
    }
    return phase + (k + 4.0) * period;
}

/* The first edge of the gate strictly later than t + pwm_time_tolerance(t); INFINITY if
 * the gate never changes: the earlier of the next on edge and the next off edge, each a
 * tick of a clock at phase + on (phase + off). */
static inline double pwm_next_edge(double t, double period, double phase, double on,
                                   double off)
{
    int constant_value;

    if (!pwm_normalize(period, &on, &off, &constant_value)) {
        return INFINITY;
    }
    return fmin(pwm_clock_next(t, period, phase + on), pwm_clock_next(t, period, phase + off));
}

#endif /* COSIM_PWM_H */
