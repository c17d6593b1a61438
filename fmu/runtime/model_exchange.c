/*
 * model_exchange.c -- Model Exchange, and the Event Mode calls of FMI 3.0 Co-Simulation.
 * See instance.h and model.h.
 */
#include <float.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "exact.h"
#include "solver.h"
#include "instance_internal.h"

/* ==================================================================================== */
/* Model Exchange                                                                       */
/* ==================================================================================== */

/* FMI 3.0 Co-Simulation Event Mode is available only to instances created with
 * eventModeUsed = true; logs and returns 0 otherwise. */
int cosim_cs_event_mode(CosimInstance *inst, const char *function)
{
    if (inst->event_mode_used) {
        return 1;
    }
    cosim_log_error(inst, "%s: this Co-Simulation instance was instantiated with "
                    "eventModeUsed = false, so it has no Event Mode: fmi3DoStep handles every "
                    "event internally (instantiate with eventModeUsed = true to handle them "
                    "in Event Mode)", function);
    return 0;
}

int cosim_is_fmi3_cs(const CosimInstance *inst)
{
    return inst->interface_type == COSIM_CO_SIMULATION && inst->fmi_version == 3;
}

/* 1 if a Model Exchange call is allowed now (in one of `states`), else 0 (logged). */
static int me_call(CosimInstance *inst, const char *function, int states)
{
    return cosim_allowed(inst, function, states)
           && cosim_require_interface(inst, function, COSIM_MODEL_EXCHANGE);
}

/* me_call, and the vector argument `array` has the length `expected`. */
static int me_vector_call(CosimInstance *inst, const char *function, int states,
                          const char *length_name, size_t n, int expected,
                          const char *array_name, const void *array)
{
    return me_call(inst, function, states)
           && cosim_check_length(inst, function, length_name, n, expected)
           && !cosim_null_array(inst, function, array_name, array, n);
}

CosimStatus cosim_enter_event_mode(CosimInstance *inst, const char *function)
{
    if (cosim_is_fmi3_cs(inst)) {
        /* FMI 3.0 CS: from Step Mode, after eventHandlingNeeded or when the importer
         * has an event of its own (e.g. new inputs at a communication point). */
        if (!cosim_cs_event_mode(inst, function)
            || !cosim_allowed(inst, function, COSIM_STATE_STEP)) {
            return COSIM_ERROR;
        }
        inst->state = COSIM_STATE_EVENT;
        cosim_log_event(inst, "t = %.17g: Event Mode entered", inst->time);
        return COSIM_OK;
    }
    if (!me_call(inst, function, COSIM_STATE_EVENT | COSIM_STATE_CONTINUOUS)) {
        return COSIM_ERROR;
    }
    inst->state = COSIM_STATE_EVENT;
    return COSIM_OK;
}

/* Model Exchange: an importer that enters Event Mode after the time event it was given
 * (e.g. one that takes times closer than its own resolution as equal and steps past a
 * PWM edge to an output point) switches the configuration late, and its trajectory is
 * no longer the model's. Said at the first one, counted for cosim_terminate. */
static void note_late_time_event(CosimInstance *inst, const char *function)
{
    const double planned = cosim_next_event_time(inst);
    const double late = inst->time - planned;

    if (!isfinite(planned) || late <= cosim_time_tolerance(planned)) {
        return;
    }
    if (inst->n_late_events++ == 0) {
        cosim_log_warning(inst, "%s: t = %.17g: the time event at t = %.17g (nextEventTime) "
                          "is handled %.3g s late, so the result is not the model's: enter "
                          "Event Mode at nextEventTime", function, inst->time, planned, late);
    }
    if (late > inst->max_lateness) {
        inst->max_lateness = late;
    }
}

CosimStatus cosim_update_discrete_states(CosimInstance *inst, const char *function,
                                         int *discrete_states_need_update,
                                         int *terminate_simulation,
                                         int *nominals_changed, int *values_changed,
                                         int *next_event_time_defined,
                                         double *next_event_time_out)
{
    CosimStatus status;
    double next;

    if (cosim_is_fmi3_cs(inst)) {
        if (!cosim_cs_event_mode(inst, function)) {
            return COSIM_ERROR;
        }
    } else if (!cosim_require_interface(inst, function, COSIM_MODEL_EXCHANGE)) {
        return COSIM_ERROR;
    }
    if (!cosim_allowed(inst, function, COSIM_STATE_EVENT)) {
        return COSIM_ERROR;
    }
    /* The pending event at inst->time: held inputs latched if it is a sampling instant
     * (inputs set in this Event Mode included), modes settled (PWM gates to their right
     * limits, commutations fired), next time events planned. One call reaches the fixed
     * point, so discreteStatesNeedUpdate is always false. */
    if (inst->parameters_changed) {
        inst->parameters_changed = 0; /* cosim_handle_event replans the time events */
    }
    if (cosim_is_fmi3_cs(inst)) {
        inst->restart_needed = 0; /* report only what this event changes */
    } else {
        note_late_time_event(inst, function);
    }
    status = cosim_handle_event(inst, function);
    if (status != COSIM_OK) {
        return status;
    }
    next = cosim_next_event_time(inst);
    if (discrete_states_need_update != NULL) {
        *discrete_states_need_update = 0;
    }
    if (terminate_simulation != NULL) {
        *terminate_simulation = 0;
    }
    if (nominals_changed != NULL) {
        *nominals_changed = 0;
    }
    /* valuesOfContinuousStatesChanged at every configuration change, not only when x was
     * set: the right-hand side jumps there, and importers (e.g. CVODE in fmusim) restart
     * their integrator only on this flag; integrating on with the old history across the
     * jump gives wrong trajectories. */
    if (values_changed != NULL) {
        *values_changed = inst->restart_needed;
    }
    inst->restart_needed = 0;
    if (next_event_time_defined != NULL) {
        *next_event_time_defined = isfinite(next) ? 1 : 0;
    }
    if (next_event_time_out != NULL) {
        *next_event_time_out = isfinite(next) ? next : 0.0;
    }
    return COSIM_OK;
}

CosimStatus cosim_enter_continuous_time_mode(CosimInstance *inst, const char *function)
{
    if (!me_call(inst, function, COSIM_STATE_EVENT)) {
        return COSIM_ERROR;
    }
    inst->state = COSIM_STATE_CONTINUOUS;
    return COSIM_OK;
}

CosimStatus cosim_completed_integrator_step(CosimInstance *inst, const char *function,
                                            int *enter_event_mode, int *terminate_simulation)
{
    if (!me_call(inst, function, COSIM_STATE_CONTINUOUS)) {
        return COSIM_ERROR;
    }
    if (enter_event_mode == NULL || terminate_simulation == NULL) {
        return cosim_log_error(inst, "%s: output arguments must not be NULL", function);
    }
    *enter_event_mode = 0;
    *terminate_simulation = 0;
    return COSIM_OK;
}

CosimStatus cosim_set_time(CosimInstance *inst, const char *function, double time)
{
    if (!me_call(inst, function, COSIM_STATE_EVENT | COSIM_STATE_CONTINUOUS)) {
        return COSIM_ERROR;
    }
    if (!isfinite(time)) {
        return cosim_log_error(inst, "%s: time = %g is not finite", function, time);
    }
    inst->time = time;
    return COSIM_OK;
}

CosimStatus cosim_set_continuous_states(CosimInstance *inst, const char *function,
                                        const double x[], size_t nx)
{
    size_t i;

    if (!me_vector_call(inst, function, COSIM_STATE_CONTINUOUS, "nx", nx, model_n_states,
                        "x[]", x)) {
        return COSIM_ERROR;
    }
    for (i = 0; i < nx; i++) {
        if (!isfinite(x[i])) {
            return cosim_log_error(inst, "%s: state %zu = %g is not finite", function, i,
                                   x[i]);
        }
    }
    memcpy(inst->x, x, nx * sizeof(double));
    return COSIM_OK;
}

/* A copy of `source` (the states or their nominals) into the importer's x[]. */
static CosimStatus copy_out_states(CosimInstance *inst, const char *function,
                                   const char *array_name, double x[], size_t nx,
                                   const double *source)
{
    if (!me_vector_call(inst, function, ME_QUERY, "nx", nx, model_n_states, array_name, x)) {
        return COSIM_ERROR;
    }
    if (nx > 0) {
        memcpy(x, source, nx * sizeof(double));
    }
    return COSIM_OK;
}

/* The derivatives (indicators = 0) or the event indicators (1) at the current point. */
static CosimStatus point_values(CosimInstance *inst, const char *function, int indicators,
                                double values[], size_t n)
{
    if (!me_vector_call(inst, function, ME_QUERY, indicators ? "nz" : "nx", n,
                        indicators ? model_n_indicators : model_n_states,
                        indicators ? "eventIndicators[]" : "derivatives[]", values)) {
        return COSIM_ERROR;
    }
    if (n == 0) {
        return COSIM_OK;
    }
    cosim_prepare_initial_values(inst);
    if (indicators) {
        return cosim_indicators_at(inst, function, inst->time, inst->x, values);
    }
    return cosim_derivatives_at(inst, function, inst->time, inst->x, values);
}

CosimStatus cosim_get_continuous_states(CosimInstance *inst, const char *function, double x[],
                                        size_t nx)
{
    return copy_out_states(inst, function, "x[]", x, nx, inst->x);
}

CosimStatus cosim_get_derivatives(CosimInstance *inst, const char *function, double dx[],
                                  size_t nx)
{
    return point_values(inst, function, 0, dx, nx);
}

CosimStatus cosim_get_event_indicators(CosimInstance *inst, const char *function, double z[],
                                       size_t nz)
{
    return point_values(inst, function, 1, z, nz);
}

CosimStatus cosim_get_nominals(CosimInstance *inst, const char *function, double nominals[],
                               size_t nx)
{
    return copy_out_states(inst, function, "nominals[]", nominals, nx, model_state_nominals);
}
