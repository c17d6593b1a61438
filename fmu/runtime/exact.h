/*
 * exact.h -- exact propagation of an affine configuration for the Co-Simulation step.
 *
 * For a model with model_exact != 0, every configuration (fixed modes and effective
 * inputs) is affine, dx/dt = A x + b, apart from the ledger states
 * (model_energy_states), whose rates are quadratic forms of the others. Between events
 * the Co-Simulation step then uses the closed form, as the in-process engine
 * (cosim.engines.propagator) does: with Y = [x_r, 1] over the states anything depends on
 * and M = V diag(lam) V^-1, Y(s) = V (e^{lam s} o w), w = V^-1 Y(0); the guards are sums
 * of exponentials (events are their roots), integrator states (e.g. a shaft angle) are
 * quadratures of Y, and every ledger rate Y^T Q Y integrates to
 * sum_ij (V^T Q V)_ij w_i w_j phi1(lam_i + lam_j, s). No step-size control: the result
 * does not depend on the importer's tolerance. An event is the in-process engine's: the
 * first sample of the grid model_exact_fractions where a guard is <= 0, refined in the
 * grid interval before it; windows of the grid that a lower bound of the guard clears
 * are not sampled (the native core's event.h).
 *
 * A, b, the guard rows and the quadratic forms are read from the model's own functions
 * (model_jacobian, model_derivatives, model_event_indicators) at the configuration's
 * first use and cached with their modal form; they are checked to be affine (quadratic
 * for the ledger), else the configuration is integrated as before.
 */
#ifndef COSIM_EXACT_H
#define COSIM_EXACT_H

#include "instance.h"

typedef struct CosimExact CosimExact;

/* Cache of modal forms for one instance (NULL if out of memory). */
CosimExact *cosim_exact_new(CosimAllocate allocate);
void cosim_exact_free(CosimExact *cache, CosimRelease release);

/* Advance inst->x from inst->time in the current configuration to t_target, or to the
 * first event indicator (with hysteresis) that reaches 0 from above: then *state_event
 * = 1 and inst->time, inst->x are at the event, on the crossed side. Returns 0 on
 * success, 1 if this configuration has no exact form (the caller integrates it), -1 on
 * a model failure (logged). */
int cosim_exact_advance(CosimInstance *inst, CosimExact *cache, const char *function,
                        double t_target, int *state_event);

#endif /* COSIM_EXACT_H */
