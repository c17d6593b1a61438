/*
 * variables.c -- the variable table, start values, get and set. See instance.h and model.h.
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
/* variables                                                                            */
/* ==================================================================================== */

const ModelVariable *cosim_find_variable(unsigned int vr)
{
    int i;

    if (vr < (unsigned int)model_n_variables && model_variables[vr].value_reference == vr) {
        return &model_variables[vr];
    }
    for (i = 0; i < model_n_variables; i++) {
        if (model_variables[i].value_reference == vr) {
            return &model_variables[i];
        }
    }
    return NULL;
}

const char *cosim_role_name(ModelRole role)
{
    /* in the order of ModelRole (model.h) */
    static const char *const names[] = {"independent variable", "parameter", "input",
                                        "output", "state", "state derivative",
                                        "event indicator", "discrete mode"};

    if ((int)role < 0 || (int)role >= (int)(sizeof names / sizeof names[0])) {
        return "variable";
    }
    return names[role];
}

static const char *type_name(CosimInstance *inst, ModelType type)
{
    if (type == MODEL_TYPE_INTEGER) {
        return inst->fmi_version == 3 ? "Int32" : "Integer";
    }
    return inst->fmi_version == 3 ? "Float64" : "Real";
}

const ModelVariable *cosim_lookup(CosimInstance *inst, const char *function, unsigned int vr,
                                   ModelType type)
{
    const ModelVariable *v = cosim_find_variable(vr);

    if (v == NULL) {
        cosim_log_error(inst, "%s: unknown value reference %u (the model has value references "
                        "0 to %d)", function, vr, model_n_variables - 1);
        return NULL;
    }
    if (v->type != type) {
        cosim_log_error(inst, "%s: value reference %u is '%s', a variable of type %s, not %s",
                        function, vr, v->name, type_name(inst, v->type),
                        type_name(inst, type));
        return NULL;
    }
    return v;
}

void cosim_load_start_values(CosimInstance *inst)
{
    int i;

    for (i = 0; i < model_n_variables; i++) {
        const ModelVariable *v = &model_variables[i];
        switch (v->role) {
        case MODEL_ROLE_PARAMETER:
            inst->p[v->index] = v->start;
            break;
        case MODEL_ROLE_INPUT:
            inst->u_set[v->index] = v->start;
            inst->u[v->index] = v->start;
            break;
        case MODEL_ROLE_STATE:
            inst->x[v->index] = v->start;
            break;
        default:
            break;
        }
    }
    for (i = 0; i < model_n_switches; i++) {
        inst->mode[i] = model_switch_start[i];
    }
    inst->time = 0.0;
    inst->start_time = 0.0;
    inst->stop_time = INFINITY;
    inst->stop_time_defined = 0;
    inst->rtol = DEFAULT_RTOL;
    inst->next_sample = INFINITY;
    inst->next_time_event = INFINITY;
    inst->step_proposal = 0.0;
    inst->parameters_changed = 0;
    inst->n_steps = 0;
    inst->n_rejected = 0;
    inst->n_time_events = 0;
    inst->n_state_events = 0;
    inst->n_late_events = 0;
    inst->max_lateness = 0.0;
}

/* ==================================================================================== */
/* get and set                                                                          */
/* ==================================================================================== */

/* The checks of a get (state, arrays, every reference of the type), then the initial
 * values are brought up to date; 1 if the get may go on. */
static int get_allowed(CosimInstance *inst, const char *function, const unsigned int vr[],
                       size_t nvr, const void *values, ModelType type)
{
    size_t i;

    if (!cosim_allowed(inst, function, ANY_STATE)) {
        return 0;
    }
    if (cosim_null_array(inst, function, "vr[]", vr, nvr)
        || cosim_null_array(inst, function, "value[]", values, nvr)) {
        return 0;
    }
    for (i = 0; i < nvr; i++) {
        if (cosim_lookup(inst, function, vr[i], type) == NULL) {
            return 0;
        }
    }
    if (nvr > 0) {
        cosim_prepare_initial_values(inst);
    }
    return 1;
}

/* The derived values a role reads (state derivatives, outputs, event indicators) at the
 * current point, computed once per call of cosim_get_real (*computed marks it). */
static const double *derived(CosimInstance *inst, const char *function, ModelRole role,
                             int *computed, CosimStatus *status)
{
    double *values = role == MODEL_ROLE_DERIVATIVE ? inst->dx
                     : role == MODEL_ROLE_OUTPUT   ? inst->y
                                                   : inst->z;

    *status = COSIM_OK;
    if (!*computed) {
        if (role == MODEL_ROLE_DERIVATIVE) {
            *status = cosim_derivatives_at(inst, function, inst->time, inst->x, values);
        } else if (role == MODEL_ROLE_OUTPUT) {
            *status = cosim_outputs_now(inst, function);
        } else {
            *status = cosim_indicators_at(inst, function, inst->time, inst->x, values);
        }
        *computed = *status == COSIM_OK;
    }
    return *status == COSIM_OK ? values : NULL;
}

CosimStatus cosim_get_real(CosimInstance *inst, const char *function, const unsigned int vr[],
                           size_t nvr, double values[])
{
    int computed[MODEL_ROLE_MODE + 1] = {0};
    size_t i;
    CosimStatus status;

    if (!get_allowed(inst, function, vr, nvr, values, MODEL_TYPE_REAL)) {
        return COSIM_ERROR;
    }
    for (i = 0; i < nvr; i++) {
        const ModelVariable *v = cosim_find_variable(vr[i]);
        const double *source;
        switch (v->role) {
        case MODEL_ROLE_TIME:
            values[i] = inst->time;
            break;
        case MODEL_ROLE_PARAMETER:
            values[i] = inst->p[v->index];
            break;
        case MODEL_ROLE_INPUT:
            values[i] = inst->u_set[v->index];
            break;
        case MODEL_ROLE_STATE:
            values[i] = inst->x[v->index];
            break;
        case MODEL_ROLE_DERIVATIVE:
        case MODEL_ROLE_OUTPUT:
        case MODEL_ROLE_INDICATOR:
            source = derived(inst, function, v->role, &computed[v->role], &status);
            if (source == NULL) {
                return status;
            }
            values[i] = source[v->index];
            break;
        default:
            return cosim_log_error(inst, "%s: value reference %u cannot be read", function,
                                   vr[i]);
        }
    }
    return COSIM_OK;
}

/* Checks that variable v may be set to value now; logs and returns 0 if not. */
/* 1 if value lies outside the range of the variable vr (model.h's range tables); then
 * *accepted is the range as text. */
static int out_of_range(unsigned int vr, double value, const char **accepted)
{
    int k;

    for (k = 0; k < model_n_ranges; k++) {
        if (model_range_vr[k] == (int)vr) {
            const int open = model_range_open[k];
            const double lower = model_range_lower[k];
            const double upper = model_range_upper[k];
            const int below = (open & 1) ? !(value > lower) : !(value >= lower);
            const int above = (open & 2) ? !(value < upper) : !(value <= upper);
            *accepted = model_range_text[k];
            return below || above;
        }
    }
    return 0;
}

static int settable(CosimInstance *inst, const char *function, const ModelVariable *v,
                    double value)
{
    const char *accepted = NULL;
    char states[256];
    int allowed;

    switch (v->role) {
    case MODEL_ROLE_PARAMETER:
        /* Tunable parameters also between steps (CS) and in Event Mode (ME). */
        allowed = v->variability == MODEL_VARIABILITY_TUNABLE
                      ? BEFORE_INIT_DONE | COSIM_STATE_EVENT | COSIM_STATE_STEP
                      : BEFORE_INIT_DONE;
        break;
    case MODEL_ROLE_STATE:
        allowed = BEFORE_INIT_DONE;
        break;
    case MODEL_ROLE_INPUT:
        allowed = INPUT_SETTABLE;
        break;
    default:
        cosim_log_error(inst, "%s: '%s' (value reference %u) is a %s and cannot be set",
                        function, v->name, v->value_reference, cosim_role_name(v->role));
        return 0;
    }
    if (!(inst->state & allowed)) {
        cosim_describe_states(allowed, states, sizeof states);
        cosim_log_error(inst, "%s: %s '%s' (value reference %u) cannot be set in state %s "
                        "(only in: %s)", function, cosim_role_name(v->role), v->name,
                        v->value_reference, cosim_state_name(inst->state), states);
        return 0;
    }
    if (!isfinite(value)) {
        cosim_log_error(inst, "%s: %s '%s' (value reference %u) = %g is not finite", function,
                        cosim_role_name(v->role), v->name, v->value_reference, value);
        return 0;
    }
    if (out_of_range(v->value_reference, value, &accepted)) {
        cosim_log_error(inst, "%s: %s '%s' (value reference %u) = %.17g is rejected; "
                        "accepted: %s", function, cosim_role_name(v->role), v->name,
                        v->value_reference, value, accepted != NULL ? accepted : "?");
        return 0;
    }
    return 1;
}

CosimStatus cosim_set_real(CosimInstance *inst, const char *function, const unsigned int vr[],
                           size_t nvr, const double values[])
{
    size_t i;

    if (!cosim_allowed(inst, function, INPUT_SETTABLE)) {
        return COSIM_ERROR;
    }
    if (cosim_null_array(inst, function, "vr[]", vr, nvr)
        || cosim_null_array(inst, function, "value[]", values, nvr)) {
        return COSIM_ERROR;
    }
    /* Validate everything first: a refused call changes nothing. */
    for (i = 0; i < nvr; i++) {
        const ModelVariable *v = cosim_lookup(inst, function, vr[i], MODEL_TYPE_REAL);
        if (v == NULL || !settable(inst, function, v, values[i])) {
            return COSIM_ERROR;
        }
    }
    for (i = 0; i < nvr; i++) {
        const ModelVariable *v = cosim_find_variable(vr[i]);
        switch (v->role) {
        case MODEL_ROLE_PARAMETER:
            inst->p[v->index] = values[i];
            if (!(inst->state & BEFORE_INIT_DONE)) {
                inst->parameters_changed = 1;
            }
            break;
        case MODEL_ROLE_STATE:
            inst->x[v->index] = values[i];
            break;
        case MODEL_ROLE_INPUT:
            inst->u_set[v->index] = values[i];
            if (!model_input_sampled[v->index] || (inst->state & BEFORE_INIT_DONE)) {
                inst->u[v->index] = values[i];
            }
            break;
        default:
            break;
        }
    }
    return COSIM_OK;
}

CosimStatus cosim_get_integer(CosimInstance *inst, const char *function,
                              const unsigned int vr[], size_t nvr, int values[])
{
    size_t i;

    if (!get_allowed(inst, function, vr, nvr, values, MODEL_TYPE_INTEGER)) {
        return COSIM_ERROR;
    }
    for (i = 0; i < nvr; i++) {
        const ModelVariable *v = cosim_find_variable(vr[i]);
        values[i] = v->role == MODEL_ROLE_MODE ? inst->mode[v->index] : 0;
    }
    return COSIM_OK;
}

CosimStatus cosim_set_integer(CosimInstance *inst, const char *function,
                              const unsigned int vr[], size_t nvr)
{
    size_t i;

    if (!cosim_allowed(inst, function, INPUT_SETTABLE)) {
        return COSIM_ERROR;
    }
    if (cosim_null_array(inst, function, "vr[]", vr, nvr)) {
        return COSIM_ERROR;
    }
    for (i = 0; i < nvr; i++) {
        const ModelVariable *v = cosim_lookup(inst, function, vr[i], MODEL_TYPE_INTEGER);
        if (v == NULL) {
            return COSIM_ERROR;
        }
        return cosim_log_error(inst, "%s: '%s' (value reference %u) is a %s and cannot be set",
                               function, v->name, v->value_reference, cosim_role_name(v->role));
    }
    return COSIM_OK;
}

CosimStatus cosim_no_variables_of_type(CosimInstance *inst, const char *function,
                                       const unsigned int vr[], size_t nvr,
                                       const char *type)
{
    const ModelVariable *v;

    if (!cosim_allowed(inst, function, ANY_STATE)) {
        return COSIM_ERROR;
    }
    if (nvr == 0) {
        return COSIM_OK;
    }
    if (vr == NULL) {
        return cosim_log_error(inst, "%s: argument vr[] is NULL but its length is %zu",
                               function, nvr);
    }
    v = cosim_find_variable(vr[0]);
    if (v == NULL) {
        return cosim_log_error(inst, "%s: unknown value reference %u (the model has value "
                               "references 0 to %d)", function, vr[0], model_n_variables - 1);
    }
    return cosim_log_error(inst, "%s: value reference %u is '%s', a variable of type %s, not "
                           "%s (the model has no %s variables)", function, vr[0], v->name,
                           type_name(inst, v->type), type, type);
}

