/*
 * timing.c -- time-event arithmetic shared by the runtime and the generated models:
 * PWM gates and sample clocks. Edges are computed from the carrier, never searched.
 */
#include <math.h>

#include "model.h"

const double cosim_hysteresis_relative = 1e-9;

double cosim_time_tolerance(double t)
{
    return 1e-12 * (1.0 + fabs(t));
}

/* Clip the on/off offsets into the period; returns 0 if the gate never changes (its
 * value is then *constant_value; 0 for a period that is not positive and finite). */
static int normalize_pulse(double period, double *on, double *off, int *constant_value)
{
    double a = *on;
    double b = *off;

    if (!(period > 0.0) || !isfinite(period)) {
        *constant_value = 0;
        return 0;
    }
    if (!(a > 0.0)) {
        a = 0.0;
    }
    if (a > period) {
        a = period;
    }
    if (!(b > a)) {
        b = a;
    }
    if (b > period) {
        b = period;
    }
    *on = a;
    *off = b;
    if (b <= a) {
        *constant_value = 0;
        return 0;
    }
    if (a <= 0.0 && b >= period) {
        *constant_value = 1;
        return 0;
    }
    return 1;
}

int cosim_pwm_gate(double t, double period, double phase, double on, double off)
{
    int constant_value = 0;
    double probe;
    double k;
    double s;

    if (!normalize_pulse(period, &on, &off, &constant_value)) {
        return constant_value;
    }
    probe = t + cosim_time_tolerance(t);
    k = floor((probe - phase) / period);
    s = probe - (phase + k * period);
    if (s < 0.0) {
        s += period;
    } else if (s >= period) {
        s -= period;
    }
    return (s >= on && s < off) ? 1 : 0;
}

double cosim_pwm_next_edge(double t, double period, double phase, double on, double off)
{
    int constant_value = 0;
    double limit;
    double k;
    int j;

    if (!normalize_pulse(period, &on, &off, &constant_value)) {
        return INFINITY;
    }
    limit = t + cosim_time_tolerance(t);
    k = floor((t - phase) / period);
    /* Candidates in increasing order; floor() may be off by one either way. */
    for (j = -1; j <= 2; j++) {
        double base = phase + (k + j) * period;
        if (base + on > limit) {
            return base + on;
        }
        if (base + off > limit) {
            return base + off;
        }
    }
    return phase + (k + 3.0) * period + on;
}

double cosim_clock_next(double t, double period, double phase)
{
    double limit;
    double k;
    int j;

    if (!(period > 0.0) || !isfinite(period)) {
        return INFINITY;
    }
    limit = t + cosim_time_tolerance(t);
    k = floor((t - phase) / period);
    for (j = 0; j <= 3; j++) {
        double tick = phase + (k + j) * period;
        if (tick > limit) {
            return tick;
        }
    }
    return phase + (k + 4.0) * period;
}
