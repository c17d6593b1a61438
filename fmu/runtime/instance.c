/*
 * instance.c -- the FMI-version independent instance core: logging, the state machine,
 * model evaluation and event handling, life cycle. The rest of the core: variables.c,
 * model_exchange.c, cosimulation.c, fmu_state.c, derivatives.c (instance_internal.h).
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
/* logging                                                                              */
/* ==================================================================================== */

static void emit(CosimInstance *inst, CosimStatus status, const char *category,
                 const char *format, va_list args)
{
    char message[2048];

    if (inst == NULL || inst->logger == NULL) {
        return;
    }
    vsnprintf(message, sizeof message, format, args);
    inst->logger(inst->logger_environment, inst->name, status, category, message);
}

/* Logs at `status` if the instance logs that kind of message (events only with logging
 * on); the category is the FMI one of the status. */
static void log_at(CosimInstance *inst, CosimStatus status, const char *format, va_list args)
{
    if (inst == NULL) {
        return;
    }
    if (status == COSIM_OK && inst->logging_on && inst->log_events) {
        emit(inst, status, "logEvents", format, args);
    } else if (status == COSIM_WARNING && inst->log_warnings) {
        emit(inst, status, "logStatusWarning", format, args);
    } else if (status == COSIM_ERROR && inst->log_errors) {
        emit(inst, status, "logStatusError", format, args);
    }
}

void cosim_log_event(CosimInstance *inst, const char *format, ...)
{
    va_list args;
    va_start(args, format);
    log_at(inst, COSIM_OK, format, args);
    va_end(args);
}

void cosim_log_warning(CosimInstance *inst, const char *format, ...)
{
    va_list args;
    va_start(args, format);
    log_at(inst, COSIM_WARNING, format, args);
    va_end(args);
}

CosimStatus cosim_log_error(CosimInstance *inst, const char *format, ...)
{
    va_list args;
    va_start(args, format);
    log_at(inst, COSIM_ERROR, format, args);
    va_end(args);
    return COSIM_ERROR;
}

/* A computation failed: the instance cannot continue. */
CosimStatus cosim_fail(CosimInstance *inst)
{
    inst->state = COSIM_STATE_ERROR;
    return COSIM_ERROR;
}

/* The states of the state machine, in their order, and their names. */
static const int ALL_STATES[] = {COSIM_STATE_INSTANTIATED, COSIM_STATE_INITIALIZATION,
                                 COSIM_STATE_EVENT,        COSIM_STATE_CONTINUOUS,
                                 COSIM_STATE_STEP,         COSIM_STATE_TERMINATED,
                                 COSIM_STATE_ERROR};
static const char *const STATE_NAMES[] = {"Instantiated", "Initialization Mode", "Event Mode",
                                          "Continuous-Time Mode", "Step Mode", "Terminated",
                                          "Error"};
#define N_STATES ((int)(sizeof ALL_STATES / sizeof ALL_STATES[0]))

const char *cosim_state_name(int state)
{
    int i;

    for (i = 0; i < N_STATES; i++) {
        if (ALL_STATES[i] == state) {
            return STATE_NAMES[i];
        }
    }
    return "unknown";
}

void cosim_describe_states(int states, char *buffer, size_t size)
{
    size_t used = 0;
    int i;

    buffer[0] = '\0';
    for (i = 0; i < N_STATES; i++) {
        if (states & ALL_STATES[i]) {
            int written = snprintf(buffer + used, size - used, "%s%s", used ? ", " : "",
                                   STATE_NAMES[i]);
            if (written < 0 || (size_t)written >= size - used) {
                return;
            }
            used += (size_t)written;
        }
    }
}

int cosim_allowed(CosimInstance *inst, const char *function, int allowed)
{
    char states[256];

    if (inst == NULL) {
        return 0;
    }
    if (inst->state & allowed) {
        return 1;
    }
    cosim_describe_states(allowed, states, sizeof states);
    cosim_log_error(inst, "%s: not allowed in state %s (allowed in: %s)", function,
                    cosim_state_name(inst->state), states);
    return 0;
}

int cosim_require_interface(CosimInstance *inst, const char *function, CosimInterface wanted)
{
    if (inst->interface_type == wanted) {
        return 1;
    }
    cosim_log_error(inst, "%s is a %s function but this instance is %s", function,
                    wanted == COSIM_MODEL_EXCHANGE ? "Model Exchange" : "Co-Simulation",
                    inst->interface_type == COSIM_MODEL_EXCHANGE ? "Model Exchange"
                                                                 : "Co-Simulation");
    return 0;
}

int cosim_null_array(CosimInstance *inst, const char *function, const char *argument,
                     const void *pointer, size_t length)
{
    if (pointer == NULL && length > 0) {
        cosim_log_error(inst, "%s: argument %s is NULL but its length is %zu", function,
                        argument, length);
        return 1;
    }
    return 0;
}

int cosim_check_length(CosimInstance *inst, const char *function, const char *argument,
                        size_t given, int expected)
{
    if (given != (size_t)expected) {
        cosim_log_error(inst, "%s: %s = %zu but the model has %d", function, argument, given,
                        expected);
        return 0;
    }
    return 1;
}

/* ==================================================================================== */
/* model evaluation                                                                     */
/* ==================================================================================== */

int cosim_rhs(void *context, double t, const double *x, double *dx)
{
    CosimInstance *inst = (CosimInstance *)context;
    int i;
    int rc = model_derivatives(inst->p, inst->u, inst->mode, t, x, dx);

    if (rc != 0) {
        return rc;
    }
    for (i = 0; i < model_n_states; i++) {
        if (!isfinite(dx[i])) {
            return 1;
        }
    }
    return 0;
}

static void format_modes(CosimInstance *inst, char *buffer, size_t size)
{
    size_t used = 0;
    int k;

    buffer[0] = '\0';
    for (k = 0; k < model_n_switches; k++) {
        int m = inst->mode[k];
        const char *mode_name = (m >= 0 && m < model_switch_n_modes[k])
                                    ? model_mode_names[model_switch_mode_offset[k] + m]
                                    : "?";
        int written = snprintf(buffer + used, size - used, "%s%s=%s", k ? ", " : "",
                               model_switch_names[k], mode_name);
        if (written < 0 || (size_t)written >= size - used) {
            return;
        }
        used += (size_t)written;
    }
}

static const char *state_variable_name(int index)
{
    int i;

    for (i = 0; i < model_n_variables; i++) {
        if (model_variables[i].role == MODEL_ROLE_STATE && model_variables[i].index == index) {
            return model_variables[i].name;
        }
    }
    return "?";
}

CosimStatus cosim_derivatives_at(CosimInstance *inst, const char *function, double t,
                                  const double *x, double *dx)
{
    int rc = model_derivatives(inst->p, inst->u, inst->mode, t, x, dx);
    int i;

    if (rc != 0) {
        cosim_log_error(inst, "%s: model_derivatives failed (code %d) at t = %.17g", function,
                        rc, t);
        return cosim_fail(inst);
    }
    for (i = 0; i < model_n_states; i++) {
        if (!isfinite(dx[i])) {
            cosim_log_error(inst, "%s: the derivative of state '%s' is %g at t = %.17g",
                            function, state_variable_name(i), dx[i], t);
            return cosim_fail(inst);
        }
    }
    return COSIM_OK;
}

/* Reported event indicators z = g + hysteresis at (t, x). */
CosimStatus cosim_indicators_at(CosimInstance *inst, const char *function, double t,
                                 const double *x, double *z)
{
    int j;
    int rc;

    if (model_n_indicators == 0) {
        return COSIM_OK;
    }
    rc = model_event_indicators(inst->p, inst->u, inst->mode, t, x, inst->g);
    if (rc != 0) {
        cosim_log_error(inst, "%s: model_event_indicators failed (code %d) at t = %.17g",
                        function, rc, t);
        return cosim_fail(inst);
    }
    for (j = 0; j < model_n_indicators; j++) {
        if (isnan(inst->g[j])) {
            cosim_log_error(inst, "%s: event indicator '%s' is NaN at t = %.17g", function,
                            model_indicator_names[j], t);
            return cosim_fail(inst);
        }
        z[j] = inst->g[j] + inst->hysteresis[j];
    }
    return COSIM_OK;
}

/* Period means at a sample instant: close the period that ends now, open the next. */
static void sample_period_means(CosimInstance *inst)
{
    const int n = model_n_period_means;
    double *pm = inst->pm;
    int k;

    if (n == 0) {
        return;
    }
    if (pm[2 * n + 1] > 0.0 && inst->time > pm[2 * n] + cosim_time_tolerance(inst->time)) {
        for (k = 0; k < n; k++) {
            pm[n + k] = (inst->x[model_period_mean_state[k]] - pm[k]) / (inst->time - pm[2 * n]);
        }
        pm[2 * n + 1] = 2.0;
    } else if (pm[2 * n + 1] > 0.0) {
        return; /* the same instant again (e.g. after Event Mode) */
    } else {
        pm[2 * n + 1] = 1.0;
    }
    for (k = 0; k < n; k++) {
        pm[k] = inst->x[model_period_mean_state[k]];
    }
    pm[2 * n] = inst->time;
}

CosimStatus cosim_outputs_now(CosimInstance *inst, const char *function)
{
    const int n = model_n_period_means;
    const double *pm = inst->pm;
    int rc = model_outputs(inst->p, inst->u, inst->mode, inst->time, inst->x, inst->y);
    int k;

    if (rc != 0) {
        cosim_log_error(inst, "%s: model_outputs failed (code %d) at t = %.17g", function, rc,
                        inst->time);
        return cosim_fail(inst);
    }
    for (k = 0; k < n; k++) {
        double mean = 0.0;
        if (pm[2 * n + 1] == 2.0) {
            mean = pm[n + k];
        } else if (pm[2 * n + 1] == 1.0 && inst->time > pm[2 * n]) {
            mean = (inst->x[model_period_mean_state[k]] - pm[k]) / (inst->time - pm[2 * n]);
        }
        inst->y[model_period_mean_output[k]] = mean;
    }
    return COSIM_OK;
}

/* Settle the discrete modes at the current time and state. */
CosimStatus cosim_settle_modes(CosimInstance *inst, const char *function, int quiet)
{
    const int max_passes = 4 * model_n_switches + 4;
    int *before = inst->crossed; /* scratch of length max(n_switches, n_indicators) */
    int k;
    int rc;

    for (k = 0; k < model_n_switches; k++) {
        before[k] = inst->mode[k];
    }
    memcpy(inst->x_settle, inst->x, sizeof(double) * (size_t)model_n_states);
    rc = model_update_modes(inst->p, inst->u, inst->mode, inst->time, inst->x, inst->band,
                            max_passes);
    if (memcmp(inst->x_settle, inst->x, sizeof(double) * (size_t)model_n_states) != 0) {
        inst->restart_needed = 1; /* e.g. a shaft caught by friction set exactly to rest */
    }
    if (rc < 0) {
        char modes[512];
        if (quiet) {
            for (k = 0; k < model_n_switches; k++) {
                inst->mode[k] = before[k];
            }
            memcpy(inst->x, inst->x_settle, sizeof(double) * (size_t)model_n_states);
            return COSIM_OK;
        }
        format_modes(inst, modes, sizeof modes);
        if (rc == -1) {
            cosim_log_error(inst, "%s: chattering: the discrete modes did not settle after %d "
                            "passes at t = %.17g (modes: %s)", function, max_passes,
                            inst->time, modes);
        } else {
            cosim_log_error(inst, "%s: model_update_modes failed (code %d) at t = %.17g "
                            "(modes: %s)", function, rc, inst->time, modes);
        }
        return cosim_fail(inst);
    }
    if (!quiet && rc > 0) {
        inst->restart_needed = 1; /* a PWM edge, a commutation, stick or slip */
        for (k = 0; k < model_n_switches; k++) {
            if (before[k] != inst->mode[k]) {
                cosim_log_event(inst, "t = %.17g: switch %s: %s -> %s", inst->time,
                                model_switch_names[k],
                                model_mode_names[model_switch_mode_offset[k] + before[k]],
                                model_mode_names[model_switch_mode_offset[k] + inst->mode[k]]);
            }
        }
    }
    return COSIM_OK;
}

void cosim_refresh_event_times(CosimInstance *inst)
{
    inst->next_sample = model_next_sample_time(inst->p, inst->time);
    inst->next_time_event = model_next_time_event(inst->p, inst->u, inst->time);
}

double cosim_next_event_time(const CosimInstance *inst)
{
    return inst->next_sample < inst->next_time_event ? inst->next_sample
                                                      : inst->next_time_event;
}

/* Event at the current time: latch due samples, settle the modes, plan the next time
 * events. */
CosimStatus cosim_handle_event(CosimInstance *inst, const char *function)
{
    const double tol = cosim_time_tolerance(inst->time);
    CosimStatus status;
    int i;

    if (inst->next_sample <= inst->time + tol) {
        for (i = 0; i < model_n_inputs; i++) {
            if (model_input_sampled[i]) {
                if (inst->u[i] != inst->u_set[i]) {
                    inst->restart_needed = 1; /* a held input steps the right-hand side */
                }
                inst->u[i] = inst->u_set[i];
            }
        }
        sample_period_means(inst);
        cosim_log_event(inst, "t = %.17g: held inputs sampled", inst->time);
    }
    status = cosim_settle_modes(inst, function, 0);
    if (status != COSIM_OK) {
        return status;
    }
    cosim_refresh_event_times(inst);
    return COSIM_OK;
}

/* Before initialization is done, getters see modes consistent with the start values. */
void cosim_prepare_initial_values(CosimInstance *inst)
{
    if (inst->state & BEFORE_INIT_DONE) {
        inst->time = inst->start_time;
        cosim_settle_modes(inst, "initialization", 1);
    }
}

/* ==================================================================================== */
/* life cycle                                                                           */
/* ==================================================================================== */

/* Work arrays of at least one element; a failed allocation clears *ok. */
static double *alloc_doubles(CosimInstance *inst, int n, int *ok)
{
    double *a = (double *)inst->allocate((size_t)(n > 0 ? n : 1), sizeof(double));
    *ok = *ok && a != NULL;
    return a;
}

static int *alloc_ints(CosimInstance *inst, int n, int *ok)
{
    int *a = (int *)inst->allocate((size_t)(n > 0 ? n : 1), sizeof(int));
    *ok = *ok && a != NULL;
    return a;
}

/* The instance's arrays (the state and the work arrays); 0 if one could not be had. */
static int allocate_arrays(CosimInstance *inst)
{
    const int nx = model_n_states;
    const int nu = model_n_inputs;
    const int ny = model_n_outputs;
    const int nz = model_n_indicators;
    const int ns = model_n_switches;
    int ok = 1;
    int i;

    /* The model's workspace follows the parameters in the same block (model.h). */
    inst->p = alloc_doubles(inst, model_n_params + model_workspace_doubles, &ok);
    inst->u_set = alloc_doubles(inst, nu, &ok);
    inst->u = alloc_doubles(inst, nu, &ok);
    inst->x = alloc_doubles(inst, nx, &ok);
    inst->pm = alloc_doubles(inst, PM_DOUBLES, &ok);
    inst->mode = alloc_ints(inst, ns, &ok);
    inst->dx = alloc_doubles(inst, nx, &ok);
    inst->y = alloc_doubles(inst, ny, &ok);
    inst->g = alloc_doubles(inst, nz, &ok);
    inst->z = alloc_doubles(inst, nz, &ok);
    inst->band = alloc_doubles(inst, nz, &ok);
    inst->hysteresis = alloc_doubles(inst, nz, &ok);
    inst->atol = alloc_doubles(inst, nx, &ok);
    inst->x_trial = alloc_doubles(inst, nx, &ok);
    inst->x_error = alloc_doubles(inst, nx, &ok);
    inst->x_event = alloc_doubles(inst, nx, &ok);
    inst->x_settle = alloc_doubles(inst, nx, &ok);
    inst->z_start = alloc_doubles(inst, nz, &ok);
    inst->z_end = alloc_doubles(inst, nz, &ok);
    inst->crossed = alloc_ints(inst, ns > nz ? ns : nz, &ok);
    inst->jac_fx = alloc_doubles(inst, nx * nx, &ok);
    inst->jac_fu = alloc_doubles(inst, nx * nu, &ok);
    inst->jac_yx = alloc_doubles(inst, ny * nx, &ok);
    inst->jac_yu = alloc_doubles(inst, ny * nu, &ok);
    inst->rk.n = nx;
    for (i = 0; i < 7; i++) {
        inst->rk.k[i] = alloc_doubles(inst, nx, &ok);
    }
    inst->rk.stage = alloc_doubles(inst, nx, &ok);
    inst->ros.n = nx;
    inst->ros.W = alloc_doubles(inst, nx * nx, &ok);
    inst->ros.pivot = alloc_ints(inst, nx, &ok);
    inst->ros.k1 = alloc_doubles(inst, nx, &ok);
    inst->ros.k2 = alloc_doubles(inst, nx, &ok);
    inst->ros.k3 = alloc_doubles(inst, nx, &ok);
    inst->ros.f1 = alloc_doubles(inst, nx, &ok);
    inst->ros.f2 = alloc_doubles(inst, nx, &ok);
    inst->ros.stage = alloc_doubles(inst, nx, &ok);
    return ok;
}

/* The checks before an instance is made: name, token, interface, variable table. Logs
 * through `probe` and returns 0 on the first that fails. */
static int instantiation_allowed(CosimInstance *probe, const char *function,
                                 const char *instance_name, CosimInterface interface_type,
                                 const char *token)
{
    int i;

    if (instance_name == NULL || instance_name[0] == '\0') {
        cosim_log_error(probe, "%s: the instance name must be a non-empty string", function);
        return 0;
    }
    if (token == NULL || strcmp(token, model_instantiation_token) != 0) {
        cosim_log_error(probe, "%s: instantiation token '%s' does not match the model's '%s' "
                        "(modelDescription.xml and binary from different builds?)", function,
                        token != NULL ? token : "(null)", model_instantiation_token);
        return 0;
    }
    if (interface_type == COSIM_MODEL_EXCHANGE && !model_provides_model_exchange) {
        cosim_log_error(probe, "%s: this FMU does not provide Model Exchange", function);
        return 0;
    }
    if (interface_type == COSIM_CO_SIMULATION && !model_provides_co_simulation) {
        cosim_log_error(probe, "%s: this FMU does not provide Co-Simulation", function);
        return 0;
    }
    for (i = 0; i < model_n_variables; i++) {
        if (model_variables[i].value_reference != (unsigned int)i) {
            cosim_log_error(probe, "%s: corrupt model: variable table not ordered by value "
                            "reference at entry %d", function, i);
            return 0;
        }
    }
    return 1;
}

CosimInstance *cosim_instantiate(const char *function, const char *instance_name,
                                 CosimInterface interface_type, const char *token,
                                 int fmi_version, CosimLogger logger, void *logger_environment,
                                 CosimAllocate allocate, CosimRelease release, int logging_on)
{
    CosimInstance probe;
    CosimInstance *inst;
    const int nz = model_n_indicators;
    int arrays_ok;
    int i;

    /* A stack instance to log through before allocation succeeded. */
    memset(&probe, 0, sizeof probe);
    probe.name = (char *)(instance_name != NULL ? instance_name : "?");
    probe.logger = logger;
    probe.logger_environment = logger_environment;
    probe.log_errors = 1;
    probe.fmi_version = fmi_version;

    if (allocate == NULL || release == NULL) {
        allocate = calloc;
        release = free;
    }
    if (!instantiation_allowed(&probe, function, instance_name, interface_type, token)) {
        return NULL;
    }

    inst = (CosimInstance *)allocate(1, sizeof(CosimInstance));
    if (inst == NULL) {
        cosim_log_error(&probe, "%s: out of memory", function);
        return NULL;
    }
    inst->allocate = allocate;
    inst->release = release;
    inst->logger = logger;
    inst->logger_environment = logger_environment;
    inst->interface_type = interface_type;
    inst->fmi_version = fmi_version;
    inst->event_mode_used = 0;
    inst->early_return_allowed = 0;
    inst->logging_on = logging_on ? 1 : 0;
    inst->log_events = 1;
    inst->log_warnings = 1;
    inst->log_errors = 1;
    inst->name = (char *)allocate(strlen(instance_name) + 1, 1);
    if (inst->name != NULL) {
        memcpy(inst->name, instance_name, strlen(instance_name) + 1);
    }
    arrays_ok = allocate_arrays(inst);

    inst->exact = NULL;
    if (model_exact && interface_type == COSIM_CO_SIMULATION) {
        inst->exact = cosim_exact_new(allocate);
        if (inst->exact == NULL) {
            cosim_log_error(&probe, "%s: out of memory", function);
            cosim_free_instance(inst);
            return NULL;
        }
    }

    if (!arrays_ok || inst->name == NULL) {
        cosim_log_error(&probe, "%s: out of memory", function);
        cosim_free_instance(inst);
        return NULL;
    }
    for (i = 0; i < nz; i++) {
        inst->hysteresis[i] = cosim_hysteresis_relative * fabs(model_indicator_nominals[i]);
        inst->band[i] = 0.5 * inst->hysteresis[i];
    }
    cosim_load_start_values(inst);
    inst->state = COSIM_STATE_INSTANTIATED;
    return inst;
}

void cosim_free_instance(CosimInstance *inst)
{
    CosimRelease release;
    int i;

    if (inst == NULL) {
        return;
    }
    release = inst->release;
    cosim_exact_free(inst->exact, release);
    release(inst->name);
    release(inst->p);
    release(inst->u_set);
    release(inst->u);
    release(inst->x);
    release(inst->pm);
    release(inst->mode);
    release(inst->dx);
    release(inst->y);
    release(inst->g);
    release(inst->z);
    release(inst->band);
    release(inst->hysteresis);
    release(inst->atol);
    release(inst->x_trial);
    release(inst->x_error);
    release(inst->x_event);
    release(inst->x_settle);
    release(inst->z_start);
    release(inst->z_end);
    release(inst->crossed);
    release(inst->jac_fx);
    release(inst->jac_fu);
    release(inst->jac_yx);
    release(inst->jac_yu);
    for (i = 0; i < 7; i++) {
        release(inst->rk.k[i]);
    }
    release(inst->rk.stage);
    release(inst->ros.W);
    release(inst->ros.pivot);
    release(inst->ros.k1);
    release(inst->ros.k2);
    release(inst->ros.k3);
    release(inst->ros.f1);
    release(inst->ros.f2);
    release(inst->ros.stage);
    release(inst);
}

CosimStatus cosim_set_debug_logging(CosimInstance *inst, const char *function, int logging_on,
                                    size_t n_categories, const char *const categories[])
{
    size_t i;
    int events = 0;
    int warnings = 0;

    if (!cosim_allowed(inst, function, ANY_STATE)) {
        return COSIM_ERROR;
    }
    if (cosim_null_array(inst, function, "categories", categories, n_categories)) {
        return COSIM_ERROR;
    }
    for (i = 0; i < n_categories; i++) {
        const char *c = categories[i];
        if (c == NULL) {
            return cosim_log_error(inst, "%s: category %zu is NULL", function, i);
        }
        if (strcmp(c, "logEvents") == 0) {
            events = 1;
        } else if (strcmp(c, "logStatusWarning") == 0) {
            warnings = 1;
        } else if (strcmp(c, "logStatusError") == 0) {
            /* errors are always reported */
        } else {
            return cosim_log_error(inst, "%s: unknown log category '%s' (known: logEvents, "
                                   "logStatusWarning, logStatusError)", function, c);
        }
    }
    inst->logging_on = logging_on ? 1 : 0;
    if (n_categories == 0) {
        inst->log_events = 1;
        inst->log_warnings = 1;
    } else {
        inst->log_events = events;
        inst->log_warnings = warnings;
    }
    inst->log_errors = 1; /* errors are always reported */
    return COSIM_OK;
}

CosimStatus cosim_setup_experiment(CosimInstance *inst, const char *function,
                                   int tolerance_defined, double tolerance, double start_time,
                                   int stop_time_defined, double stop_time)
{
    if (!cosim_allowed(inst, function, COSIM_STATE_INSTANTIATED | COSIM_STATE_INITIALIZATION)) {
        return COSIM_ERROR;
    }
    if (!isfinite(start_time)) {
        return cosim_log_error(inst, "%s: startTime = %g is not finite", function, start_time);
    }
    if (stop_time_defined && !(stop_time >= start_time)) {
        return cosim_log_error(inst, "%s: stopTime = %.17g is before startTime = %.17g",
                               function, stop_time, start_time);
    }
    if (tolerance_defined) {
        if (!(tolerance > 0.0) || !isfinite(tolerance)) {
            return cosim_log_error(inst, "%s: tolerance = %g must be positive and finite",
                                   function, tolerance);
        }
        inst->rtol = tolerance < 1e-14 ? 1e-14 : tolerance;
    }
    inst->start_time = start_time;
    inst->time = start_time;
    inst->stop_time_defined = stop_time_defined ? 1 : 0;
    inst->stop_time = stop_time_defined ? stop_time : INFINITY;
    return COSIM_OK;
}

CosimStatus cosim_enter_initialization_mode(CosimInstance *inst, const char *function)
{
    if (!cosim_allowed(inst, function, COSIM_STATE_INSTANTIATED)) {
        return COSIM_ERROR;
    }
    inst->time = inst->start_time;
    inst->state = COSIM_STATE_INITIALIZATION;
    return COSIM_OK;
}

void cosim_set_absolute_tolerances(CosimInstance *inst)
{
    int i;

    for (i = 0; i < model_n_states; i++) {
        inst->atol[i] = inst->rtol * fabs(model_state_nominals[i]);
        if (!(inst->atol[i] > 0.0)) {
            inst->atol[i] = inst->rtol;
        }
    }
}

CosimStatus cosim_exit_initialization_mode(CosimInstance *inst, const char *function)
{
    CosimStatus status;
    int i;

    if (!cosim_allowed(inst, function, COSIM_STATE_INITIALIZATION)) {
        return COSIM_ERROR;
    }
    inst->time = inst->start_time;
    for (i = 0; i < model_n_inputs; i++) {
        inst->u[i] = inst->u_set[i];
    }
    cosim_set_absolute_tolerances(inst);
    if (model_initialize(inst->p, inst->u, inst->mode, inst->time, inst->x) != 0) {
        cosim_log_error(inst, "%s: model_initialize failed at t = %.17g", function, inst->time);
        return cosim_fail(inst);
    }
    status = cosim_settle_modes(inst, function, 0);
    if (status != COSIM_OK) {
        return status;
    }
    cosim_refresh_event_times(inst);
    inst->step_proposal = 0.0;
    inst->pm[2 * model_n_period_means + 1] = 0.0;
    if (isfinite(inst->next_sample)) {
        sample_period_means(inst); /* the start is a sampling instant */
    }
    cosim_log_event(inst, "t = %.17g: initialized, next time event at %.17g", inst->time,
                    cosim_next_event_time(inst));
    if (inst->interface_type == COSIM_MODEL_EXCHANGE) {
        inst->state = COSIM_STATE_EVENT;
    } else if (inst->event_mode_used) {
        /* FMI 3.0 CS with eventModeUsed: Event Mode follows initialization (FMI 3.0
         * section 4.2, fmi3ExitInitializationMode), then fmi3EnterStepMode. The start
         * time is a sampling instant of the held inputs (all inputs were latched above):
         * mark it due, so that a command set now in Event Mode is latched by
         * fmi3UpdateDiscreteStates, as at every later sampling instant. */
        if (isfinite(inst->next_sample)) {
            inst->next_sample = inst->time;
        }
        inst->state = COSIM_STATE_EVENT;
    } else {
        inst->state = COSIM_STATE_STEP;
    }
    return COSIM_OK;
}

CosimStatus cosim_terminate(CosimInstance *inst, const char *function)
{
    if (!cosim_allowed(inst, function, RUNNING)) {
        return COSIM_ERROR;
    }
    if (inst->n_late_events > 0) {
        cosim_log_warning(inst, "%s: %lu time events were handled late, by up to %.3g s: the "
                          "result is not the model's", function, inst->n_late_events,
                          inst->max_lateness);
    }
    inst->state = COSIM_STATE_TERMINATED;
    return COSIM_OK;
}

CosimStatus cosim_reset(CosimInstance *inst, const char *function)
{
    if (!cosim_allowed(inst, function, ANY_STATE)) {
        return COSIM_ERROR;
    }
    cosim_load_start_values(inst);
    inst->state = COSIM_STATE_INSTANTIATED;
    return COSIM_OK;
}

