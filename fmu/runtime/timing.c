/*
 * timing.c -- the time-event arithmetic of model.h (PWM gates and sample clocks) for the
 * runtime and the generated models: the rules are the native core's (pwm.h).
 */
#include "model.h"
#include "pwm.h"

const double cosim_hysteresis_relative = 1e-9;

double cosim_time_tolerance(double t)
{
    return pwm_time_tolerance(t);
}

int cosim_pwm_gate(double t, double period, double phase, double on, double off)
{
    return pwm_gate(t, period, phase, on, off);
}

double cosim_pwm_next_edge(double t, double period, double phase, double on, double off)
{
    return pwm_next_edge(t, period, phase, on, off);
}

double cosim_clock_next(double t, double period, double phase)
{
    return pwm_clock_next(t, period, phase);
}
