/*
 * instance.c -- the FMI-version independent instance core: state machine, variable
 * access, event handling, the Co-Simulation integrator with event location, FMU state
 * and directional derivatives. See instance.h and model.h.
 */
#include <float.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "exact.h"
#include "instance.h"
#include "model.h"
#include "solver.h"

/* ---- sets of states in which calls are accepted ------------------------------------- */

static const int ANY_STATE = COSIM_STATE_INSTANTIATED | COSIM_STATE_INITIALIZATION
                             | COSIM_STATE_EVENT | COSIM_STATE_CONTINUOUS | COSIM_STATE_STEP
                             | COSIM_STATE_TERMINATED | COSIM_STATE_ERROR;
static const int BEFORE_INIT_DONE = COSIM_STATE_INSTANTIATED | COSIM_STATE_INITIALIZATION;
static const int RUNNING = COSIM_STATE_EVENT | COSIM_STATE_CONTINUOUS | COSIM_STATE_STEP;
static const int INPUT_SETTABLE = COSIM_STATE_INSTANTIATED | COSIM_STATE_INITIALIZATION
                                  | COSIM_STATE_EVENT | COSIM_STATE_CONTINUOUS
                                  | COSIM_STATE_STEP;
static const int AFTER_INSTANTIATION = COSIM_STATE_INITIALIZATION | COSIM_STATE_EVENT
                                       | COSIM_STATE_CONTINUOUS | COSIM_STATE_STEP
                                       | COSIM_STATE_TERMINATED | COSIM_STATE_ERROR;
static const int ME_QUERY = COSIM_STATE_INSTANTIATED | COSIM_STATE_INITIALIZATION
                            | COSIM_STATE_EVENT | COSIM_STATE_CONTINUOUS
                            | COSIM_STATE_TERMINATED | COSIM_STATE_ERROR;

/* ---- limits of the Co-Simulation integrator ---------------------------------------- */

static const double DEFAULT_RTOL = 1e-9;
static const unsigned long MAX_STEPS_PER_CALL = 50000000UL;
static const unsigned long MAX_EVENTS_PER_CALL = 1000000UL;
static const int MAX_LOCATE_ITERATIONS = 200;

/* ---- serialized FMU state ------------------------------------------------------------ */

static const unsigned int SNAPSHOT_MAGIC = 0x53464d43u; /* "CMFS" */
static const char SERIAL_MAGIC[4] = {'C', 'S', 'F', 'S'};
static const uint32_t SERIAL_FORMAT = 2u;

typedef struct {
    unsigned int magic;
    int state;
    int stop_time_defined;
    double time;
    double start_time;
    double stop_time;
    double rtol;
    double next_sample;
    double next_time_event;
    double step_proposal;
    unsigned long counters[4];
    double *p;
    double *u_set;
    double *u;
    double *x;
    double *pm;
    int *mode;
} CosimSnapshot;

#define PM_DOUBLES (2 * model_n_period_means + 2)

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

void cosim_log_event(CosimInstance *inst, const char *format, ...)
{
    va_list args;

    if (inst == NULL || !inst->logging_on || !inst->log_events) {
        return;
    }
    va_start(args, format);
    emit(inst, COSIM_OK, "logEvents", format, args);
    va_end(args);
}

void cosim_log_warning(CosimInstance *inst, const char *format, ...)
{
    va_list args;

    if (inst == NULL || !inst->log_warnings) {
        return;
    }
    va_start(args, format);
    emit(inst, COSIM_WARNING, "logStatusWarning", format, args);
    va_end(args);
}

CosimStatus cosim_log_error(CosimInstance *inst, const char *format, ...)
{
    va_list args;

    if (inst == NULL || !inst->log_errors) {
        return COSIM_ERROR;
    }
    va_start(args, format);
    emit(inst, COSIM_ERROR, "logStatusError", format, args);
    va_end(args);
    return COSIM_ERROR;
}

/* A computation failed: the instance cannot continue. */
static CosimStatus fail(CosimInstance *inst)
{
    inst->state = COSIM_STATE_ERROR;
    return COSIM_ERROR;
}

static const char *state_name(int state)
{
    switch (state) {
    case COSIM_STATE_INSTANTIATED:
        return "Instantiated";
    case COSIM_STATE_INITIALIZATION:
        return "Initialization Mode";
    case COSIM_STATE_EVENT:
        return "Event Mode";
    case COSIM_STATE_CONTINUOUS:
        return "Continuous-Time Mode";
    case COSIM_STATE_STEP:
        return "Step Mode";
    case COSIM_STATE_TERMINATED:
        return "Terminated";
    case COSIM_STATE_ERROR:
        return "Error";
    default:
        return "unknown";
    }
}

static void describe_states(int states, char *buffer, size_t size)
{
    static const int all[] = {COSIM_STATE_INSTANTIATED, COSIM_STATE_INITIALIZATION,
                              COSIM_STATE_EVENT,        COSIM_STATE_CONTINUOUS,
                              COSIM_STATE_STEP,         COSIM_STATE_TERMINATED,
                              COSIM_STATE_ERROR};
    size_t used = 0;
    size_t i;

    buffer[0] = '\0';
    for (i = 0; i < sizeof all / sizeof all[0]; i++) {
        if (states & all[i]) {
            int written = snprintf(buffer + used, size - used, "%s%s", used ? ", " : "",
                                   state_name(all[i]));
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
    describe_states(allowed, states, sizeof states);
    cosim_log_error(inst, "%s: not allowed in state %s (allowed in: %s)", function,
                    state_name(inst->state), states);
    return 0;
}

static int require_interface(CosimInstance *inst, const char *function, CosimInterface wanted)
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

static int check_length(CosimInstance *inst, const char *function, const char *argument,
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
/* variables                                                                            */
/* ==================================================================================== */

static const ModelVariable *find_variable(unsigned int vr)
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

static const char *role_name(ModelRole role)
{
    switch (role) {
    case MODEL_ROLE_TIME:
        return "independent variable";
    case MODEL_ROLE_PARAMETER:
        return "parameter";
    case MODEL_ROLE_INPUT:
        return "input";
    case MODEL_ROLE_OUTPUT:
        return "output";
    case MODEL_ROLE_STATE:
        return "state";
    case MODEL_ROLE_DERIVATIVE:
        return "state derivative";
    case MODEL_ROLE_INDICATOR:
        return "event indicator";
    case MODEL_ROLE_MODE:
        return "discrete mode";
    default:
        return "variable";
    }
}

static const char *type_name(CosimInstance *inst, ModelType type)
{
    if (type == MODEL_TYPE_INTEGER) {
        return inst->fmi_version == 3 ? "Int32" : "Integer";
    }
    return inst->fmi_version == 3 ? "Float64" : "Real";
}

static const ModelVariable *lookup(CosimInstance *inst, const char *function, unsigned int vr,
                                   ModelType type)
{
    const ModelVariable *v = find_variable(vr);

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

static void load_start_values(CosimInstance *inst)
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
}

/* ==================================================================================== */
/* model evaluation                                                                     */
/* ==================================================================================== */

static int rhs(void *context, double t, const double *x, double *dx)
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

static CosimStatus derivatives_at(CosimInstance *inst, const char *function, double t,
                                  const double *x, double *dx)
{
    int rc = model_derivatives(inst->p, inst->u, inst->mode, t, x, dx);
    int i;

    if (rc != 0) {
        cosim_log_error(inst, "%s: model_derivatives failed (code %d) at t = %.17g", function,
                        rc, t);
        return fail(inst);
    }
    for (i = 0; i < model_n_states; i++) {
        if (!isfinite(dx[i])) {
            cosim_log_error(inst, "%s: the derivative of state '%s' is %g at t = %.17g",
                            function, state_variable_name(i), dx[i], t);
            return fail(inst);
        }
    }
    return COSIM_OK;
}

/* Reported event indicators z = g + hysteresis at (t, x). */
static CosimStatus indicators_at(CosimInstance *inst, const char *function, double t,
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
        return fail(inst);
    }
    for (j = 0; j < model_n_indicators; j++) {
        if (isnan(inst->g[j])) {
            cosim_log_error(inst, "%s: event indicator '%s' is NaN at t = %.17g", function,
                            model_indicator_names[j], t);
            return fail(inst);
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

static CosimStatus outputs_now(CosimInstance *inst, const char *function)
{
    const int n = model_n_period_means;
    const double *pm = inst->pm;
    int rc = model_outputs(inst->p, inst->u, inst->mode, inst->time, inst->x, inst->y);
    int k;

    if (rc != 0) {
        cosim_log_error(inst, "%s: model_outputs failed (code %d) at t = %.17g", function, rc,
                        inst->time);
        return fail(inst);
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
static CosimStatus settle_modes(CosimInstance *inst, const char *function, int quiet)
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
        inst->states_reset = 1; /* e.g. a shaft caught by friction set exactly to rest */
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
        return fail(inst);
    }
    if (!quiet && rc > 0) {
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

static void refresh_event_times(CosimInstance *inst)
{
    inst->next_sample = model_next_sample_time(inst->p, inst->time);
    inst->next_time_event = model_next_time_event(inst->p, inst->u, inst->time);
}

static double next_event_time(const CosimInstance *inst)
{
    return inst->next_sample < inst->next_time_event ? inst->next_sample
                                                      : inst->next_time_event;
}

/* Event at the current time: latch due samples, settle the modes, plan the next time
 * events. */
static CosimStatus handle_event(CosimInstance *inst, const char *function)
{
    const double tol = cosim_time_tolerance(inst->time);
    CosimStatus status;
    int i;

    if (inst->next_sample <= inst->time + tol) {
        for (i = 0; i < model_n_inputs; i++) {
            if (model_input_sampled[i]) {
                inst->u[i] = inst->u_set[i];
            }
        }
        sample_period_means(inst);
        cosim_log_event(inst, "t = %.17g: held inputs sampled", inst->time);
    }
    status = settle_modes(inst, function, 0);
    if (status != COSIM_OK) {
        return status;
    }
    refresh_event_times(inst);
    return COSIM_OK;
}

/* Before initialization is done, getters see modes consistent with the start values. */
static void prepare_initial_values(CosimInstance *inst)
{
    if (inst->state & BEFORE_INIT_DONE) {
        inst->time = inst->start_time;
        settle_modes(inst, "initialization", 1);
    }
}

/* ==================================================================================== */
/* life cycle                                                                           */
/* ==================================================================================== */

static double *alloc_doubles(CosimInstance *inst, int n)
{
    return (double *)inst->allocate((size_t)(n > 0 ? n : 1), sizeof(double));
}

static int *alloc_ints(CosimInstance *inst, int n)
{
    return (int *)inst->allocate((size_t)(n > 0 ? n : 1), sizeof(int));
}

CosimInstance *cosim_instantiate(const char *function, const char *instance_name,
                                 CosimInterface interface_type, const char *token,
                                 int fmi_version, CosimLogger logger, void *logger_environment,
                                 CosimAllocate allocate, CosimRelease release, int logging_on)
{
    CosimInstance probe;
    CosimInstance *inst;
    const int nx = model_n_states;
    const int nu = model_n_inputs;
    const int ny = model_n_outputs;
    const int nz = model_n_indicators;
    const int ns = model_n_switches;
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
    if (instance_name == NULL || instance_name[0] == '\0') {
        cosim_log_error(&probe, "%s: the instance name must be a non-empty string", function);
        return NULL;
    }
    if (token == NULL || strcmp(token, model_instantiation_token) != 0) {
        cosim_log_error(&probe, "%s: instantiation token '%s' does not match the model's '%s' "
                        "(modelDescription.xml and binary from different builds?)", function,
                        token != NULL ? token : "(null)", model_instantiation_token);
        return NULL;
    }
    if (interface_type == COSIM_MODEL_EXCHANGE && !model_provides_model_exchange) {
        cosim_log_error(&probe, "%s: this FMU does not provide Model Exchange", function);
        return NULL;
    }
    if (interface_type == COSIM_CO_SIMULATION && !model_provides_co_simulation) {
        cosim_log_error(&probe, "%s: this FMU does not provide Co-Simulation", function);
        return NULL;
    }
    for (i = 0; i < model_n_variables; i++) {
        if (model_variables[i].value_reference != (unsigned int)i) {
            cosim_log_error(&probe, "%s: corrupt model: variable table not ordered by value "
                            "reference at entry %d", function, i);
            return NULL;
        }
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

    /* The model's workspace follows the parameters in the same block (model.h). */
    inst->p = alloc_doubles(inst, model_n_params + model_workspace_doubles);
    inst->u_set = alloc_doubles(inst, nu);
    inst->u = alloc_doubles(inst, nu);
    inst->x = alloc_doubles(inst, nx);
    inst->pm = alloc_doubles(inst, PM_DOUBLES);
    inst->mode = alloc_ints(inst, ns);
    inst->dx = alloc_doubles(inst, nx);
    inst->y = alloc_doubles(inst, ny);
    inst->g = alloc_doubles(inst, nz);
    inst->z = alloc_doubles(inst, nz);
    inst->band = alloc_doubles(inst, nz);
    inst->hysteresis = alloc_doubles(inst, nz);
    inst->atol = alloc_doubles(inst, nx);
    inst->x_trial = alloc_doubles(inst, nx);
    inst->x_error = alloc_doubles(inst, nx);
    inst->x_event = alloc_doubles(inst, nx);
    inst->x_settle = alloc_doubles(inst, nx);
    inst->z_start = alloc_doubles(inst, nz);
    inst->z_end = alloc_doubles(inst, nz);
    inst->crossed = alloc_ints(inst, ns > nz ? ns : nz);
    inst->jac_fx = alloc_doubles(inst, nx * nx);
    inst->jac_fu = alloc_doubles(inst, nx * nu);
    inst->jac_yx = alloc_doubles(inst, ny * nx);
    inst->jac_yu = alloc_doubles(inst, ny * nu);
    inst->rk.n = nx;
    for (i = 0; i < 7; i++) {
        inst->rk.k[i] = alloc_doubles(inst, nx);
    }
    inst->rk.stage = alloc_doubles(inst, nx);
    inst->ros.n = nx;
    inst->ros.W = alloc_doubles(inst, nx * nx);
    inst->ros.pivot = alloc_ints(inst, nx);
    inst->ros.k1 = alloc_doubles(inst, nx);
    inst->ros.k2 = alloc_doubles(inst, nx);
    inst->ros.k3 = alloc_doubles(inst, nx);
    inst->ros.f1 = alloc_doubles(inst, nx);
    inst->ros.f2 = alloc_doubles(inst, nx);
    inst->ros.stage = alloc_doubles(inst, nx);
    inst->exact = NULL;
    if (model_exact && interface_type == COSIM_CO_SIMULATION) {
        inst->exact = cosim_exact_new(allocate);
        if (inst->exact == NULL) {
            cosim_log_error(&probe, "%s: out of memory", function);
            cosim_free_instance(inst);
            return NULL;
        }
    }

    if (inst->name == NULL || inst->p == NULL || inst->u_set == NULL || inst->u == NULL
        || inst->x == NULL || inst->pm == NULL || inst->mode == NULL || inst->dx == NULL || inst->y == NULL
        || inst->g == NULL || inst->z == NULL || inst->band == NULL || inst->hysteresis == NULL
        || inst->atol == NULL || inst->x_trial == NULL || inst->x_error == NULL
        || inst->x_event == NULL || inst->x_settle == NULL || inst->z_start == NULL
        || inst->z_end == NULL
        || inst->crossed == NULL || inst->jac_fx == NULL || inst->jac_fu == NULL
        || inst->jac_yx == NULL || inst->jac_yu == NULL || inst->rk.stage == NULL
        || inst->rk.k[0] == NULL || inst->rk.k[1] == NULL || inst->rk.k[2] == NULL
        || inst->rk.k[3] == NULL || inst->rk.k[4] == NULL || inst->rk.k[5] == NULL
        || inst->rk.k[6] == NULL || inst->ros.W == NULL || inst->ros.pivot == NULL
        || inst->ros.k1 == NULL || inst->ros.k2 == NULL || inst->ros.k3 == NULL
        || inst->ros.f1 == NULL || inst->ros.f2 == NULL || inst->ros.stage == NULL) {
        cosim_log_error(&probe, "%s: out of memory", function);
        cosim_free_instance(inst);
        return NULL;
    }
    for (i = 0; i < nz; i++) {
        inst->hysteresis[i] = cosim_hysteresis_relative * fabs(model_indicator_nominals[i]);
        inst->band[i] = 0.5 * inst->hysteresis[i];
    }
    load_start_values(inst);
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
    for (i = 0; i < model_n_states; i++) {
        inst->atol[i] = inst->rtol * fabs(model_state_nominals[i]);
        if (!(inst->atol[i] > 0.0)) {
            inst->atol[i] = inst->rtol;
        }
    }
    if (model_initialize(inst->p, inst->u, inst->mode, inst->time, inst->x) != 0) {
        cosim_log_error(inst, "%s: model_initialize failed at t = %.17g", function, inst->time);
        return fail(inst);
    }
    status = settle_modes(inst, function, 0);
    if (status != COSIM_OK) {
        return status;
    }
    refresh_event_times(inst);
    inst->step_proposal = 0.0;
    inst->pm[2 * model_n_period_means + 1] = 0.0;
    if (isfinite(inst->next_sample)) {
        sample_period_means(inst); /* the start is a sampling instant */
    }
    cosim_log_event(inst, "t = %.17g: initialized, next time event at %.17g", inst->time,
                    next_event_time(inst));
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
    inst->state = COSIM_STATE_TERMINATED;
    return COSIM_OK;
}

CosimStatus cosim_reset(CosimInstance *inst, const char *function)
{
    if (!cosim_allowed(inst, function, ANY_STATE)) {
        return COSIM_ERROR;
    }
    load_start_values(inst);
    inst->state = COSIM_STATE_INSTANTIATED;
    return COSIM_OK;
}

/* ==================================================================================== */
/* get and set                                                                          */
/* ==================================================================================== */

CosimStatus cosim_get_real(CosimInstance *inst, const char *function, const unsigned int vr[],
                           size_t nvr, double values[])
{
    int have_dx = 0;
    int have_y = 0;
    int have_z = 0;
    size_t i;
    CosimStatus status;

    if (!cosim_allowed(inst, function, ANY_STATE)) {
        return COSIM_ERROR;
    }
    if (cosim_null_array(inst, function, "vr[]", vr, nvr)
        || cosim_null_array(inst, function, "value[]", values, nvr)) {
        return COSIM_ERROR;
    }
    for (i = 0; i < nvr; i++) {
        if (lookup(inst, function, vr[i], MODEL_TYPE_REAL) == NULL) {
            return COSIM_ERROR;
        }
    }
    if (nvr > 0) {
        prepare_initial_values(inst);
    }
    for (i = 0; i < nvr; i++) {
        const ModelVariable *v = find_variable(vr[i]);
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
            if (!have_dx) {
                status = derivatives_at(inst, function, inst->time, inst->x, inst->dx);
                if (status != COSIM_OK) {
                    return status;
                }
                have_dx = 1;
            }
            values[i] = inst->dx[v->index];
            break;
        case MODEL_ROLE_OUTPUT:
            if (!have_y) {
                status = outputs_now(inst, function);
                if (status != COSIM_OK) {
                    return status;
                }
                have_y = 1;
            }
            values[i] = inst->y[v->index];
            break;
        case MODEL_ROLE_INDICATOR:
            if (!have_z) {
                status = indicators_at(inst, function, inst->time, inst->x, inst->z);
                if (status != COSIM_OK) {
                    return status;
                }
                have_z = 1;
            }
            values[i] = inst->z[v->index];
            break;
        default:
            return cosim_log_error(inst, "%s: value reference %u cannot be read", function,
                                   vr[i]);
        }
    }
    return COSIM_OK;
}

/* Checks that variable v may be set to value now; logs and returns 0 if not. */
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
                        function, v->name, v->value_reference, role_name(v->role));
        return 0;
    }
    if (!(inst->state & allowed)) {
        describe_states(allowed, states, sizeof states);
        cosim_log_error(inst, "%s: %s '%s' (value reference %u) cannot be set in state %s "
                        "(only in: %s)", function, role_name(v->role), v->name,
                        v->value_reference, state_name(inst->state), states);
        return 0;
    }
    if (!isfinite(value)) {
        cosim_log_error(inst, "%s: %s '%s' (value reference %u) = %g is not finite", function,
                        role_name(v->role), v->name, v->value_reference, value);
        return 0;
    }
    if (model_check_parameter((int)v->value_reference, value, &accepted) != 0) {
        cosim_log_error(inst, "%s: %s '%s' (value reference %u) = %.17g is rejected; "
                        "accepted: %s", function, role_name(v->role), v->name,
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
        const ModelVariable *v = lookup(inst, function, vr[i], MODEL_TYPE_REAL);
        if (v == NULL || !settable(inst, function, v, values[i])) {
            return COSIM_ERROR;
        }
    }
    for (i = 0; i < nvr; i++) {
        const ModelVariable *v = find_variable(vr[i]);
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

    if (!cosim_allowed(inst, function, ANY_STATE)) {
        return COSIM_ERROR;
    }
    if (cosim_null_array(inst, function, "vr[]", vr, nvr)
        || cosim_null_array(inst, function, "value[]", values, nvr)) {
        return COSIM_ERROR;
    }
    for (i = 0; i < nvr; i++) {
        if (lookup(inst, function, vr[i], MODEL_TYPE_INTEGER) == NULL) {
            return COSIM_ERROR;
        }
    }
    if (nvr > 0) {
        prepare_initial_values(inst);
    }
    for (i = 0; i < nvr; i++) {
        const ModelVariable *v = find_variable(vr[i]);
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
        const ModelVariable *v = lookup(inst, function, vr[i], MODEL_TYPE_INTEGER);
        if (v == NULL) {
            return COSIM_ERROR;
        }
        return cosim_log_error(inst, "%s: '%s' (value reference %u) is a %s and cannot be set",
                               function, v->name, v->value_reference, role_name(v->role));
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
    v = find_variable(vr[0]);
    if (v == NULL) {
        return cosim_log_error(inst, "%s: unknown value reference %u (the model has value "
                               "references 0 to %d)", function, vr[0], model_n_variables - 1);
    }
    return cosim_log_error(inst, "%s: value reference %u is '%s', a variable of type %s, not "
                           "%s (the model has no %s variables)", function, vr[0], v->name,
                           type_name(inst, v->type), type, type);
}

/* ==================================================================================== */
/* Model Exchange                                                                       */
/* ==================================================================================== */

/* FMI 3.0 Co-Simulation Event Mode is available only to instances created with
 * eventModeUsed = true; logs and returns 0 otherwise. */
static int cs_event_mode(CosimInstance *inst, const char *function)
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

static int is_fmi3_cs(const CosimInstance *inst)
{
    return inst->interface_type == COSIM_CO_SIMULATION && inst->fmi_version == 3;
}

CosimStatus cosim_enter_event_mode(CosimInstance *inst, const char *function)
{
    if (is_fmi3_cs(inst)) {
        /* FMI 3.0 CS: from Step Mode, after eventHandlingNeeded or when the importer
         * has an event of its own (e.g. new inputs at a communication point). */
        if (!cs_event_mode(inst, function) || !cosim_allowed(inst, function, COSIM_STATE_STEP)) {
            return COSIM_ERROR;
        }
        inst->state = COSIM_STATE_EVENT;
        cosim_log_event(inst, "t = %.17g: Event Mode entered", inst->time);
        return COSIM_OK;
    }
    if (!cosim_allowed(inst, function, COSIM_STATE_EVENT | COSIM_STATE_CONTINUOUS)
        || !require_interface(inst, function, COSIM_MODEL_EXCHANGE)) {
        return COSIM_ERROR;
    }
    inst->state = COSIM_STATE_EVENT;
    return COSIM_OK;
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

    if (is_fmi3_cs(inst)) {
        if (!cs_event_mode(inst, function)) {
            return COSIM_ERROR;
        }
    } else if (!require_interface(inst, function, COSIM_MODEL_EXCHANGE)) {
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
        inst->parameters_changed = 0; /* handle_event replans the time events */
    }
    if (is_fmi3_cs(inst)) {
        inst->states_reset = 0; /* report only what this event changes */
    }
    status = handle_event(inst, function);
    if (status != COSIM_OK) {
        return status;
    }
    next = next_event_time(inst);
    if (discrete_states_need_update != NULL) {
        *discrete_states_need_update = 0;
    }
    if (terminate_simulation != NULL) {
        *terminate_simulation = 0;
    }
    if (nominals_changed != NULL) {
        *nominals_changed = 0;
    }
    if (values_changed != NULL) {
        *values_changed = inst->states_reset;
    }
    inst->states_reset = 0;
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
    if (!cosim_allowed(inst, function, COSIM_STATE_EVENT)
        || !require_interface(inst, function, COSIM_MODEL_EXCHANGE)) {
        return COSIM_ERROR;
    }
    inst->state = COSIM_STATE_CONTINUOUS;
    return COSIM_OK;
}

CosimStatus cosim_completed_integrator_step(CosimInstance *inst, const char *function,
                                            int *enter_event_mode, int *terminate_simulation)
{
    if (!cosim_allowed(inst, function, COSIM_STATE_CONTINUOUS)
        || !require_interface(inst, function, COSIM_MODEL_EXCHANGE)) {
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
    if (!cosim_allowed(inst, function, COSIM_STATE_EVENT | COSIM_STATE_CONTINUOUS)
        || !require_interface(inst, function, COSIM_MODEL_EXCHANGE)) {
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

    if (!cosim_allowed(inst, function, COSIM_STATE_CONTINUOUS)
        || !require_interface(inst, function, COSIM_MODEL_EXCHANGE)
        || !check_length(inst, function, "nx", nx, model_n_states)
        || cosim_null_array(inst, function, "x[]", x, nx)) {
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

CosimStatus cosim_get_continuous_states(CosimInstance *inst, const char *function, double x[],
                                        size_t nx)
{
    if (!cosim_allowed(inst, function, ME_QUERY)
        || !require_interface(inst, function, COSIM_MODEL_EXCHANGE)
        || !check_length(inst, function, "nx", nx, model_n_states)
        || cosim_null_array(inst, function, "x[]", x, nx)) {
        return COSIM_ERROR;
    }
    if (nx > 0) {
        memcpy(x, inst->x, nx * sizeof(double));
    }
    return COSIM_OK;
}

CosimStatus cosim_get_derivatives(CosimInstance *inst, const char *function, double dx[],
                                  size_t nx)
{
    if (!cosim_allowed(inst, function, ME_QUERY)
        || !require_interface(inst, function, COSIM_MODEL_EXCHANGE)
        || !check_length(inst, function, "nx", nx, model_n_states)
        || cosim_null_array(inst, function, "derivatives[]", dx, nx)) {
        return COSIM_ERROR;
    }
    if (nx == 0) {
        return COSIM_OK;
    }
    prepare_initial_values(inst);
    return derivatives_at(inst, function, inst->time, inst->x, dx);
}

CosimStatus cosim_get_event_indicators(CosimInstance *inst, const char *function, double z[],
                                       size_t nz)
{
    if (!cosim_allowed(inst, function, ME_QUERY)
        || !require_interface(inst, function, COSIM_MODEL_EXCHANGE)
        || !check_length(inst, function, "nz", nz, model_n_indicators)
        || cosim_null_array(inst, function, "eventIndicators[]", z, nz)) {
        return COSIM_ERROR;
    }
    if (nz == 0) {
        return COSIM_OK;
    }
    prepare_initial_values(inst);
    return indicators_at(inst, function, inst->time, inst->x, z);
}

CosimStatus cosim_get_nominals(CosimInstance *inst, const char *function, double nominals[],
                               size_t nx)
{
    if (!cosim_allowed(inst, function, ME_QUERY)
        || !require_interface(inst, function, COSIM_MODEL_EXCHANGE)
        || !check_length(inst, function, "nx", nx, model_n_states)
        || cosim_null_array(inst, function, "nominals[]", nominals, nx)) {
        return COSIM_ERROR;
    }
    if (nx > 0) {
        memcpy(nominals, model_state_nominals, nx * sizeof(double));
    }
    return COSIM_OK;
}

/* ==================================================================================== */
/* Co-Simulation: adaptive Dormand-Prince between events                                */
/* ==================================================================================== */

static double min_crossed(const CosimInstance *inst, const double *z)
{
    double m = INFINITY;
    int j;

    for (j = 0; j < model_n_indicators; j++) {
        if (inst->crossed[j] && z[j] < m) {
            m = z[j];
        }
    }
    return m;
}

/* Initial step size guess from the scaled state and derivative (Hairer et al.). */
static double initial_step(CosimInstance *inst, double span)
{
    double d0 = 0.0;
    double d1 = 0.0;
    double h;
    int i;

    for (i = 0; i < model_n_states; i++) {
        double scale = inst->atol[i] + inst->rtol * fabs(inst->x[i]);
        d0 += (inst->x[i] / scale) * (inst->x[i] / scale);
        d1 += (inst->rk.k[0][i] / scale) * (inst->rk.k[0][i] / scale);
    }
    if (model_n_states > 0) {
        d0 = sqrt(d0 / model_n_states);
        d1 = sqrt(d1 / model_n_states);
    }
    if (d0 < 1e-5 || d1 < 1e-5) {
        h = 1e-6 * span;
        if (d1 >= 1e-5) {
            h = 0.01 / d1;
        }
    } else {
        h = 0.01 * d0 / d1;
    }
    if (!(h > 0.0) || h > span) {
        h = span;
    }
    return h;
}

/* One trial step of size h from (t, inst->x) into x_trial / x_error: Dormand-Prince, or
 * for stiff models Rosenbrock-W with the Jacobian in jac_fx; k[0] holds f(t, x). */
static int trial_step(CosimInstance *inst, double t, double h)
{
    if (model_stiff) {
        return cosim_ros_step(rhs, inst, &inst->ros, t, inst->x, inst->rk.k[0], inst->jac_fx,
                              h, inst->x_trial, inst->x_error);
    }
    return cosim_rk_step(rhs, inst, &inst->rk, t, inst->x, h, inst->x_trial, inst->x_error);
}

static double step_factor(double err, double min_factor, double max_factor)
{
    return model_stiff ? cosim_ros_step_factor(err, min_factor, max_factor)
                       : cosim_rk_step_factor(err, min_factor, max_factor);
}

/* Jacobian df/dx at (t, inst->x) into jac_fx for the stiff integrator. */
static CosimStatus stiff_jacobian(CosimInstance *inst, const char *function, double t)
{
    int rc;

    if (!model_stiff) {
        return COSIM_OK;
    }
    rc = model_jacobian(inst->p, inst->u, inst->mode, t, inst->x, inst->jac_fx, NULL, NULL,
                        NULL);
    if (rc != 0) {
        cosim_log_error(inst, "%s: model_jacobian failed (code %d) at t = %.17g", function, rc,
                        t);
        return fail(inst);
    }
    return COSIM_OK;
}

/* Locate the first zero of min(z_j, j crossed) in (0, h] after the step from (t, x).
 * Illinois (modified regula falsi) with a bisection safeguard; each trial point is a
 * fresh Dormand-Prince step of the trial size from (t, x), so the located state is
 * fifth-order accurate. On return inst->x_event holds the state at t + *s_event, on
 * the far (crossed) side of the zero. */
static CosimStatus locate_event(CosimInstance *inst, const char *function, double t, double h,
                                double *s_event)
{
    const int n = model_n_states;
    double a = 0.0;
    double b = h;
    double fa = min_crossed(inst, inst->z_start);
    double fb = min_crossed(inst, inst->z_end);
    double tol = fmax(1e-12 * h, 8.0 * DBL_EPSILON * fabs(t + h));
    double width_before = h;
    int side = 0;
    int iter;
    CosimStatus status;

    if (n > 0) {
        memcpy(inst->x_event, inst->x_trial, (size_t)n * sizeof(double));
    }
    for (iter = 0; iter < MAX_LOCATE_ITERATIONS && b - a > tol; iter++) {
        double s;
        double fs;
        int rc;

        if (fb - fa < 0.0) {
            s = b - fb * (b - a) / (fb - fa);
        } else {
            s = 0.5 * (a + b);
        }
        if (iter % 4 == 3) {
            /* Safeguard: if the last four trials did not halve the bracket, bisect. */
            if (b - a > 0.5 * width_before) {
                s = 0.5 * (a + b);
            }
            width_before = b - a;
        }
        if (s < a + 0.5 * tol) {
            s = a + 0.5 * tol;
        }
        if (s > b - 0.5 * tol) {
            s = b - 0.5 * tol;
        }
        rc = trial_step(inst, t, s);
        if (rc != 0) {
            cosim_log_error(inst, "%s: model_derivatives failed while locating an event near "
                            "t = %.17g", function, t + s);
            return fail(inst);
        }
        status = indicators_at(inst, function, t + s, inst->x_trial, inst->z_end);
        if (status != COSIM_OK) {
            return status;
        }
        fs = min_crossed(inst, inst->z_end);
        if (fs <= 0.0) {
            b = s;
            fb = fs;
            if (n > 0) {
                memcpy(inst->x_event, inst->x_trial, (size_t)n * sizeof(double));
            }
            if (side == -1) {
                fa *= 0.5;
            }
            side = -1;
        } else {
            a = s;
            fa = fs;
            if (side == 1) {
                fb *= 0.5;
            }
            side = 1;
        }
    }
    *s_event = b;
    return COSIM_OK;
}

static void swap_pointers(double **a, double **b)
{
    double *tmp = *a;
    *a = *b;
    *b = tmp;
}

/* Integrate from inst->time towards t_target; stops early at a located state event
 * (*state_event = 1, inst->time and inst->x at the event). */
static CosimStatus integrate(CosimInstance *inst, const char *function, double t_target,
                             int *state_event)
{
    const int n = model_n_states;
    const int nz = model_n_indicators;
    double t = inst->time;
    double h;
    unsigned long steps = 0;
    CosimStatus status;
    int j;

    *state_event = 0;
    if (!(t_target > t)) {
        return COSIM_OK;
    }
    if (inst->exact != NULL) {
        int rc = cosim_exact_advance(inst, inst->exact, function, t_target, state_event);
        if (rc < 0) {
            return fail(inst);
        }
        if (rc == 0) {
            return COSIM_OK;
        }
    }
    status = derivatives_at(inst, function, t, inst->x, inst->rk.k[0]);
    if (status != COSIM_OK) {
        return status;
    }
    status = indicators_at(inst, function, t, inst->x, inst->z_start);
    if (status != COSIM_OK) {
        return status;
    }
    h = inst->step_proposal;
    if (!(h > 0.0)) {
        h = initial_step(inst, t_target - t);
    }
    status = stiff_jacobian(inst, function, t);
    if (status != COSIM_OK) {
        return status;
    }

    while (t < t_target) {
        double remaining = t_target - t;
        double h_try = h;
        double t_new;
        double err;
        int last = 0;
        int n_crossed = 0;
        int rc;

        if (++steps > MAX_STEPS_PER_CALL) {
            cosim_log_error(inst, "%s: more than %lu integrator steps in one call at t = %.17g",
                            function, MAX_STEPS_PER_CALL, t);
            return fail(inst);
        }
        if (h_try >= remaining) {
            h_try = remaining;
            last = 1;
        }
        rc = trial_step(inst, t, h_try);
        if (rc != 0) {
            err = INFINITY; /* treat as a rejected step: retry smaller */
        } else {
            err = cosim_rk_error_norm(n, inst->x, inst->x_trial, inst->x_error, inst->rtol,
                                      inst->atol);
        }
        if (!(err <= 1.0)) {
            inst->n_rejected++;
            h = h_try * step_factor(err, 0.2, 1.0);
            if (!(h > 16.0 * DBL_EPSILON * fmax(fabs(t), 1e-300))) {
                cosim_log_error(inst, "%s: step size underflow at t = %.17g (non-finite or "
                                "too stiff derivatives?)", function, t);
                return fail(inst);
            }
            continue;
        }
        t_new = last ? t_target : t + h_try;
        status = indicators_at(inst, function, t_new, inst->x_trial, inst->z_end);
        if (status != COSIM_OK) {
            return status;
        }
        for (j = 0; j < nz; j++) {
            inst->crossed[j] = inst->z_start[j] > 0.0 && inst->z_end[j] <= 0.0;
            n_crossed += inst->crossed[j];
        }
        inst->n_steps++;
        if (n_crossed > 0) {
            double s_event = h_try;
            status = locate_event(inst, function, t, h_try, &s_event);
            if (status != COSIM_OK) {
                return status;
            }
            inst->time = (s_event >= h_try) ? t_new : t + s_event;
            if (n > 0) {
                memcpy(inst->x, inst->x_event, (size_t)n * sizeof(double));
            }
            inst->step_proposal = h_try * step_factor(err, 0.2, 5.0);
            *state_event = 1;
            return COSIM_OK;
        }
        t = t_new;
        if (n > 0) {
            memcpy(inst->x, inst->x_trial, (size_t)n * sizeof(double));
        }
        if (model_stiff) {
            /* f(t_new, x_new) from the last stage. The Jacobian of the start of this
             * call is kept: the modes are fixed here, a W-method keeps its order with
             * any matrix, and the stiff (electrical) part is affine. */
            if (n > 0) {
                memcpy(inst->rk.k[0], inst->ros.f2, (size_t)n * sizeof(double));
            }
        } else {
            swap_pointers(&inst->rk.k[0], &inst->rk.k[6]); /* first same as last */
        }
        if (nz > 0) {
            memcpy(inst->z_start, inst->z_end, (size_t)nz * sizeof(double));
        }
        {
            double h_next = h_try * step_factor(err, 0.2, 5.0);
            if (last && h_next < h) {
                h_next = h; /* a step clipped to the target does not shrink the proposal */
            }
            h = h_next;
        }
    }
    inst->time = t_target;
    inst->step_proposal = h;
    return COSIM_OK;
}

void cosim_configure_event_mode(CosimInstance *inst, int event_mode_used,
                                int early_return_allowed)
{
    if (inst == NULL) {
        return;
    }
    inst->event_mode_used = event_mode_used ? 1 : 0;
    inst->early_return_allowed = early_return_allowed ? 1 : 0;
}

CosimStatus cosim_enter_step_mode(CosimInstance *inst, const char *function)
{
    if (!is_fmi3_cs(inst)) {
        return cosim_log_error(inst, "%s is a Co-Simulation function but this instance is "
                               "Model Exchange", function);
    }
    if (!cs_event_mode(inst, function) || !cosim_allowed(inst, function, COSIM_STATE_EVENT)) {
        return COSIM_ERROR;
    }
    inst->state = COSIM_STATE_STEP;
    return COSIM_OK;
}

CosimStatus cosim_do_step(CosimInstance *inst, const char *function,
                          double current_communication_point, double communication_step_size)
{
    return cosim_do_step_events(inst, function, current_communication_point,
                                communication_step_size, NULL, NULL);
}

/*
 * Event handling with FMI 3.0 Event Mode (inst->event_mode_used), following FMI 3.0
 * section 4.2 (Co-Simulation state machine: fmi3DoStep with eventHandlingNeeded,
 * earlyReturn and lastSuccessfulTime in Step Mode; Event Mode entered with
 * fmi3EnterEventMode, left with fmi3EnterStepMode) and the FMI Implementers' Guide,
 * section "Event-Handling in Co-Simulation":
 *   - early return allowed: stop at the first event (located exactly as without Event
 *     Mode), leave it unhandled, report eventHandlingNeeded and earlyReturn with
 *     lastSuccessfulTime = event time;
 *   - early return not allowed: the FMU must still reach the end of the communication
 *     step, so events strictly inside it are handled internally (the importer cannot
 *     act at their instant anyway) and reported through eventHandlingNeeded; an event
 *     at the step end is left for the Event Mode that follows.
 * Without Event Mode every event is handled here, as in FMI 2.0.
 */
CosimStatus cosim_do_step_events(CosimInstance *inst, const char *function,
                                 double current_communication_point,
                                 double communication_step_size, int *event_handling_needed,
                                 int *early_return)
{
    const int event_mode = inst != NULL && inst->event_mode_used;
    const int stop_at_events = event_mode && inst->early_return_allowed;
    int met_event = 0;
    double t_end;
    unsigned long events = 0;
    CosimStatus status;

    if (event_handling_needed != NULL) {
        *event_handling_needed = 0;
    }
    if (early_return != NULL) {
        *early_return = 0;
    }

    if (!cosim_allowed(inst, function, COSIM_STATE_STEP)
        || !require_interface(inst, function, COSIM_CO_SIMULATION)) {
        return COSIM_ERROR;
    }
    if (!isfinite(current_communication_point) || !isfinite(communication_step_size)
        || communication_step_size < 0.0) {
        return cosim_log_error(inst, "%s: currentCommunicationPoint = %g and "
                               "communicationStepSize = %g must be finite, the step size >= 0",
                               function, current_communication_point, communication_step_size);
    }
    if (fabs(current_communication_point - inst->time)
        > 1e3 * cosim_time_tolerance(inst->time)) {
        return cosim_log_error(inst, "%s: currentCommunicationPoint = %.17g but the FMU is at "
                               "t = %.17g (use fmi*SetFMUState to go back)", function,
                               current_communication_point, inst->time);
    }
    t_end = current_communication_point + communication_step_size;
    if (inst->stop_time_defined
        && t_end > inst->stop_time + cosim_time_tolerance(inst->stop_time)) {
        return cosim_log_error(inst, "%s: step to t = %.17g goes beyond the stop time %.17g",
                               function, t_end, inst->stop_time);
    }

    /* Inputs set since the last step may have moved guards across zero (e.g. a shaft
     * speed input changing sign): settle the modes before integrating. */
    status = settle_modes(inst, function, 0);
    if (status != COSIM_OK) {
        return status;
    }
    if (inst->parameters_changed) {
        refresh_event_times(inst); /* a tunable parameter (e.g. the PWM period) changed */
        inst->parameters_changed = 0;
    }
    while (inst->time < t_end) {
        double t_event = next_event_time(inst);
        double target = t_event < t_end ? t_event : t_end;
        int state_event = 0;

        if (++events > MAX_EVENTS_PER_CALL) {
            cosim_log_error(inst, "%s: more than %lu events in one step at t = %.17g", function,
                            MAX_EVENTS_PER_CALL, inst->time);
            return fail(inst);
        }
        if (t_event <= inst->time + cosim_time_tolerance(inst->time)) {
            /* Due at the start of the step (an event left pending without a following
             * Event Mode is handled here, so nothing is lost), or after another event. */
            inst->n_time_events++;
            status = handle_event(inst, function);
            if (status != COSIM_OK) {
                return status;
            }
            met_event |= event_mode;
            continue;
        }
        status = integrate(inst, function, target, &state_event);
        if (status != COSIM_OK) {
            return status;
        }
        if (state_event || target == t_event) {
            int at_end = inst->time >= t_end;
            if (state_event) {
                inst->n_state_events++;
                cosim_log_event(inst, "t = %.17g: state event", inst->time);
            } else {
                inst->n_time_events++;
            }
            if (event_mode && (stop_at_events || at_end)) {
                /* Left for Event Mode: fmi3UpdateDiscreteStates handles it. */
                if (event_handling_needed != NULL) {
                    *event_handling_needed = 1;
                }
                if (early_return != NULL) {
                    *early_return = !at_end;
                }
                if (at_end) {
                    inst->time = t_end;
                }
                cosim_log_event(inst, "t = %.17g: %s event, Event Mode needed", inst->time,
                                state_event ? "state" : "time");
                return COSIM_OK;
            }
            status = handle_event(inst, function);
            if (status != COSIM_OK) {
                return status;
            }
            met_event |= event_mode;
        }
    }
    inst->time = t_end;
    if (event_mode && next_event_time(inst) <= t_end + cosim_time_tolerance(t_end)) {
        met_event = 1; /* due at the step end (e.g. just after a clipped target) */
    }
    if (event_handling_needed != NULL) {
        *event_handling_needed = met_event;
    }
    return COSIM_OK;
}

/* ==================================================================================== */
/* FMU state                                                                            */
/* ==================================================================================== */

static size_t snapshot_bytes(void)
{
    return sizeof(CosimSnapshot)
           + sizeof(double)
                 * (size_t)(model_n_params + 2 * model_n_inputs + model_n_states + PM_DOUBLES + 4)
           + sizeof(int) * (size_t)(model_n_switches + 1);
}

static CosimSnapshot *new_snapshot(CosimInstance *inst)
{
    unsigned char *block = (unsigned char *)inst->allocate(1, snapshot_bytes());
    CosimSnapshot *s = (CosimSnapshot *)block;
    double *d;

    if (block == NULL) {
        return NULL;
    }
    d = (double *)(block + sizeof(CosimSnapshot));
    s->magic = SNAPSHOT_MAGIC;
    s->p = d;
    s->u_set = s->p + model_n_params;
    s->u = s->u_set + model_n_inputs;
    s->x = s->u + model_n_inputs;
    s->pm = s->x + model_n_states + 1;
    s->mode = (int *)(s->pm + PM_DOUBLES);
    return s;
}

static void copy_arrays(int to_snapshot, CosimSnapshot *s, CosimInstance *inst)
{
    const size_t np = sizeof(double) * (size_t)model_n_params;
    const size_t nu = sizeof(double) * (size_t)model_n_inputs;
    const size_t nx = sizeof(double) * (size_t)model_n_states;
    const size_t nm = sizeof(int) * (size_t)model_n_switches;
    const size_t npm = sizeof(double) * (size_t)PM_DOUBLES;

    if (to_snapshot) {
        memcpy(s->p, inst->p, np);
        memcpy(s->u_set, inst->u_set, nu);
        memcpy(s->u, inst->u, nu);
        memcpy(s->x, inst->x, nx);
        memcpy(s->pm, inst->pm, npm);
        memcpy(s->mode, inst->mode, nm);
    } else {
        memcpy(inst->p, s->p, np);
        memcpy(inst->u_set, s->u_set, nu);
        memcpy(inst->u, s->u, nu);
        memcpy(inst->x, s->x, nx);
        memcpy(inst->pm, s->pm, npm);
        memcpy(inst->mode, s->mode, nm);
    }
}

static void take_snapshot(CosimInstance *inst, CosimSnapshot *s)
{
    s->state = (int)inst->state;
    s->stop_time_defined = inst->stop_time_defined;
    s->time = inst->time;
    s->start_time = inst->start_time;
    s->stop_time = inst->stop_time;
    s->rtol = inst->rtol;
    s->next_sample = inst->next_sample;
    s->next_time_event = inst->next_time_event;
    s->step_proposal = inst->step_proposal;
    s->counters[0] = inst->n_steps;
    s->counters[1] = inst->n_rejected;
    s->counters[2] = inst->n_time_events;
    s->counters[3] = inst->n_state_events;
    copy_arrays(1, s, inst);
}

static int valid_snapshot(CosimInstance *inst, const char *function, const void *state)
{
    const CosimSnapshot *s = (const CosimSnapshot *)state;

    if (s == NULL) {
        cosim_log_error(inst, "%s: the FMU state is NULL", function);
        return 0;
    }
    if (s->magic != SNAPSHOT_MAGIC) {
        cosim_log_error(inst, "%s: the FMU state was not created by this FMU", function);
        return 0;
    }
    return 1;
}

CosimStatus cosim_get_fmu_state(CosimInstance *inst, const char *function, void **state)
{
    CosimSnapshot *s;

    if (!cosim_allowed(inst, function, ANY_STATE)) {
        return COSIM_ERROR;
    }
    if (state == NULL) {
        return cosim_log_error(inst, "%s: FMUState pointer is NULL", function);
    }
    s = (CosimSnapshot *)*state;
    if (s != NULL && !valid_snapshot(inst, function, s)) {
        return COSIM_ERROR;
    }
    if (s == NULL) {
        s = new_snapshot(inst);
        if (s == NULL) {
            return cosim_log_error(inst, "%s: out of memory", function);
        }
    }
    take_snapshot(inst, s);
    *state = s;
    return COSIM_OK;
}

CosimStatus cosim_set_fmu_state(CosimInstance *inst, const char *function, const void *state)
{
    const CosimSnapshot *s = (const CosimSnapshot *)state;

    if (!cosim_allowed(inst, function, ANY_STATE) || !valid_snapshot(inst, function, state)) {
        return COSIM_ERROR;
    }
    if (s->state == COSIM_STATE_EVENT && is_fmi3_cs(inst) && !inst->event_mode_used) {
        return cosim_log_error(inst, "%s: the FMU state was taken in Event Mode but this "
                               "instance was instantiated with eventModeUsed = false",
                               function);
    }
    inst->state = (CosimState)s->state;
    inst->stop_time_defined = s->stop_time_defined;
    inst->time = s->time;
    inst->start_time = s->start_time;
    inst->stop_time = s->stop_time;
    inst->rtol = s->rtol;
    inst->next_sample = s->next_sample;
    inst->next_time_event = s->next_time_event;
    inst->step_proposal = s->step_proposal;
    inst->n_steps = s->counters[0];
    inst->n_rejected = s->counters[1];
    inst->n_time_events = s->counters[2];
    inst->n_state_events = s->counters[3];
    copy_arrays(0, (CosimSnapshot *)s, inst);
    {
        int i;
        for (i = 0; i < model_n_states; i++) {
            inst->atol[i] = inst->rtol * fabs(model_state_nominals[i]);
            if (!(inst->atol[i] > 0.0)) {
                inst->atol[i] = inst->rtol;
            }
        }
    }
    return COSIM_OK;
}

CosimStatus cosim_free_fmu_state(CosimInstance *inst, const char *function, void **state)
{
    if (!cosim_allowed(inst, function, ANY_STATE)) {
        return COSIM_ERROR;
    }
    if (state == NULL) {
        return cosim_log_error(inst, "%s: FMUState pointer is NULL", function);
    }
    if (*state == NULL) {
        return COSIM_OK;
    }
    if (!valid_snapshot(inst, function, *state)) {
        return COSIM_ERROR;
    }
    ((CosimSnapshot *)*state)->magic = 0u;
    inst->release(*state);
    *state = NULL;
    return COSIM_OK;
}

/* FNV-1a hash of the instantiation token: ties a serialized state to its model. */
static uint64_t token_hash(void)
{
    uint64_t h = 1469598103934665603ULL;
    const unsigned char *c = (const unsigned char *)model_instantiation_token;

    while (*c) {
        h ^= (uint64_t)*c++;
        h *= 1099511628211ULL;
    }
    return h;
}

static size_t serial_bytes(void)
{
    return 4 + sizeof(uint32_t) + sizeof(uint64_t) + 6 * sizeof(int32_t) + 7 * sizeof(double)
           + 4 * sizeof(uint64_t)
           + sizeof(double) * (size_t)(model_n_params + 2 * model_n_inputs + model_n_states)
           + sizeof(double) * (size_t)PM_DOUBLES + sizeof(int32_t) * (size_t)model_n_switches;
}

typedef struct {
    unsigned char *out;
    const unsigned char *in;
    size_t pos;
} Cursor;

static void put(Cursor *c, const void *data, size_t n)
{
    memcpy(c->out + c->pos, data, n);
    c->pos += n;
}

static void get(Cursor *c, void *data, size_t n)
{
    memcpy(data, c->in + c->pos, n);
    c->pos += n;
}

static void put_i32(Cursor *c, int value)
{
    int32_t v = (int32_t)value;
    put(c, &v, sizeof v);
}

static int get_i32(Cursor *c)
{
    int32_t v;
    get(c, &v, sizeof v);
    return (int)v;
}

static void put_u64(Cursor *c, uint64_t value)
{
    put(c, &value, sizeof value);
}

static uint64_t get_u64(Cursor *c)
{
    uint64_t v;
    get(c, &v, sizeof v);
    return v;
}

CosimStatus cosim_serialized_size(CosimInstance *inst, const char *function, const void *state,
                                  size_t *size)
{
    if (!cosim_allowed(inst, function, ANY_STATE) || !valid_snapshot(inst, function, state)) {
        return COSIM_ERROR;
    }
    if (size == NULL) {
        return cosim_log_error(inst, "%s: size pointer is NULL", function);
    }
    *size = serial_bytes();
    return COSIM_OK;
}

CosimStatus cosim_serialize(CosimInstance *inst, const char *function, const void *state,
                            unsigned char buffer[], size_t size)
{
    const CosimSnapshot *s = (const CosimSnapshot *)state;
    const uint32_t format = SERIAL_FORMAT;
    Cursor c;
    int i;

    if (!cosim_allowed(inst, function, ANY_STATE) || !valid_snapshot(inst, function, state)) {
        return COSIM_ERROR;
    }
    if (buffer == NULL) {
        return cosim_log_error(inst, "%s: serializedState buffer is NULL", function);
    }
    if (size != serial_bytes()) {
        return cosim_log_error(inst, "%s: size = %zu but the serialized state takes %zu bytes",
                               function, size, serial_bytes());
    }
    c.out = buffer;
    c.in = NULL;
    c.pos = 0;
    put(&c, SERIAL_MAGIC, 4);
    put(&c, &format, sizeof format);
    put_u64(&c, token_hash());
    put_i32(&c, model_n_params);
    put_i32(&c, model_n_inputs);
    put_i32(&c, model_n_states);
    put_i32(&c, model_n_switches);
    put_i32(&c, s->state);
    put_i32(&c, s->stop_time_defined);
    put(&c, &s->time, sizeof(double));
    put(&c, &s->start_time, sizeof(double));
    put(&c, &s->stop_time, sizeof(double));
    put(&c, &s->rtol, sizeof(double));
    put(&c, &s->next_sample, sizeof(double));
    put(&c, &s->next_time_event, sizeof(double));
    put(&c, &s->step_proposal, sizeof(double));
    for (i = 0; i < 4; i++) {
        put_u64(&c, (uint64_t)s->counters[i]);
    }
    put(&c, s->p, sizeof(double) * (size_t)model_n_params);
    put(&c, s->u_set, sizeof(double) * (size_t)model_n_inputs);
    put(&c, s->u, sizeof(double) * (size_t)model_n_inputs);
    put(&c, s->x, sizeof(double) * (size_t)model_n_states);
    put(&c, s->pm, sizeof(double) * (size_t)PM_DOUBLES);
    for (i = 0; i < model_n_switches; i++) {
        put_i32(&c, s->mode[i]);
    }
    return COSIM_OK;
}

CosimStatus cosim_deserialize(CosimInstance *inst, const char *function,
                              const unsigned char buffer[], size_t size, void **state)
{
    CosimSnapshot *s;
    char magic[4];
    uint32_t format;
    Cursor c;
    int i;
    int allocated = 0;
    int st;

    if (!cosim_allowed(inst, function, ANY_STATE)) {
        return COSIM_ERROR;
    }
    if (buffer == NULL || state == NULL) {
        return cosim_log_error(inst, "%s: serializedState or FMUState pointer is NULL",
                               function);
    }
    if (size != serial_bytes()) {
        return cosim_log_error(inst, "%s: size = %zu but a serialized state of this model "
                               "takes %zu bytes", function, size, serial_bytes());
    }
    c.out = NULL;
    c.in = buffer;
    c.pos = 0;
    get(&c, magic, 4);
    get(&c, &format, sizeof format);
    if (memcmp(magic, SERIAL_MAGIC, 4) != 0 || format != SERIAL_FORMAT) {
        return cosim_log_error(inst, "%s: not a serialized state of this runtime (format %u)",
                               function, (unsigned int)format);
    }
    if (get_u64(&c) != token_hash()) {
        return cosim_log_error(inst, "%s: the serialized state belongs to another model",
                               function);
    }
    if (get_i32(&c) != model_n_params || get_i32(&c) != model_n_inputs
        || get_i32(&c) != model_n_states || get_i32(&c) != model_n_switches) {
        return cosim_log_error(inst, "%s: the serialized state has other dimensions",
                               function);
    }
    st = get_i32(&c);
    if (!(st & ANY_STATE) || (st & (st - 1)) != 0) {
        return cosim_log_error(inst, "%s: corrupt serialized state (state %d)", function, st);
    }
    s = (CosimSnapshot *)*state;
    if (s != NULL && !valid_snapshot(inst, function, s)) {
        return COSIM_ERROR;
    }
    if (s == NULL) {
        s = new_snapshot(inst);
        if (s == NULL) {
            return cosim_log_error(inst, "%s: out of memory", function);
        }
        allocated = 1;
    }
    s->state = st;
    s->stop_time_defined = get_i32(&c);
    get(&c, &s->time, sizeof(double));
    get(&c, &s->start_time, sizeof(double));
    get(&c, &s->stop_time, sizeof(double));
    get(&c, &s->rtol, sizeof(double));
    get(&c, &s->next_sample, sizeof(double));
    get(&c, &s->next_time_event, sizeof(double));
    get(&c, &s->step_proposal, sizeof(double));
    for (i = 0; i < 4; i++) {
        s->counters[i] = (unsigned long)get_u64(&c);
    }
    get(&c, s->p, sizeof(double) * (size_t)model_n_params);
    get(&c, s->u_set, sizeof(double) * (size_t)model_n_inputs);
    get(&c, s->u, sizeof(double) * (size_t)model_n_inputs);
    get(&c, s->x, sizeof(double) * (size_t)model_n_states);
    get(&c, s->pm, sizeof(double) * (size_t)PM_DOUBLES);
    for (i = 0; i < model_n_switches; i++) {
        s->mode[i] = get_i32(&c);
        if (s->mode[i] < 0 || s->mode[i] >= model_switch_n_modes[i]) {
            if (allocated) {
                inst->release(s);
            }
            return cosim_log_error(inst, "%s: corrupt serialized state (mode of %s = %d)",
                                   function, model_switch_names[i], s->mode[i]);
        }
    }
    *state = s;
    return COSIM_OK;
}

/* ==================================================================================== */
/* directional derivatives                                                              */
/* ==================================================================================== */

CosimStatus cosim_directional_derivative(CosimInstance *inst, const char *function,
                                         const unsigned int unknowns[], size_t n_unknowns,
                                         const unsigned int knowns[], size_t n_knowns,
                                         const double seed[], double sensitivity[])
{
    const int nx = model_n_states;
    const int nu = model_n_inputs;
    size_t i;
    size_t j;
    int rc;

    if (!cosim_allowed(inst, function, AFTER_INSTANTIATION)) {
        return COSIM_ERROR;
    }
    if (cosim_null_array(inst, function, "unknowns[]", unknowns, n_unknowns)
        || cosim_null_array(inst, function, "knowns[]", knowns, n_knowns)
        || cosim_null_array(inst, function, "seed[]", seed, n_knowns)
        || cosim_null_array(inst, function, "sensitivity[]", sensitivity, n_unknowns)) {
        return COSIM_ERROR;
    }
    for (i = 0; i < n_unknowns; i++) {
        const ModelVariable *v = lookup(inst, function, unknowns[i], MODEL_TYPE_REAL);
        if (v == NULL) {
            return COSIM_ERROR;
        }
        if (v->role != MODEL_ROLE_DERIVATIVE && v->role != MODEL_ROLE_OUTPUT
            && v->role != MODEL_ROLE_STATE) {
            return cosim_log_error(inst, "%s: unknown '%s' is a %s; directional derivatives "
                                   "are provided for outputs, state derivatives and states",
                                   function, v->name, role_name(v->role));
        }
    }
    for (j = 0; j < n_knowns; j++) {
        const ModelVariable *v = lookup(inst, function, knowns[j], MODEL_TYPE_REAL);
        if (v == NULL) {
            return COSIM_ERROR;
        }
        if (v->role != MODEL_ROLE_STATE && v->role != MODEL_ROLE_INPUT) {
            return cosim_log_error(inst, "%s: known '%s' is a %s; directional derivatives are "
                                   "provided with respect to states and inputs", function,
                                   v->name, role_name(v->role));
        }
    }
    prepare_initial_values(inst);
    rc = model_jacobian(inst->p, inst->u, inst->mode, inst->time, inst->x, inst->jac_fx,
                        inst->jac_fu, inst->jac_yx, inst->jac_yu);
    if (rc != 0) {
        cosim_log_error(inst, "%s: model_jacobian failed (code %d) at t = %.17g", function, rc,
                        inst->time);
        return fail(inst);
    }
    for (i = 0; i < n_unknowns; i++) {
        const ModelVariable *v = find_variable(unknowns[i]);
        double sum = 0.0;
        for (j = 0; j < n_knowns; j++) {
            const ModelVariable *k = find_variable(knowns[j]);
            double d = 0.0;
            if (v->role == MODEL_ROLE_STATE) {
                d = (k->role == MODEL_ROLE_STATE && k->index == v->index) ? 1.0 : 0.0;
            } else if (v->role == MODEL_ROLE_DERIVATIVE) {
                d = k->role == MODEL_ROLE_STATE ? inst->jac_fx[v->index * nx + k->index]
                                                : inst->jac_fu[v->index * nu + k->index];
            } else {
                d = k->role == MODEL_ROLE_STATE ? inst->jac_yx[v->index * nx + k->index]
                                                : inst->jac_yu[v->index * nu + k->index];
            }
            sum += d * seed[j];
        }
        sensitivity[i] = sum;
    }
    return COSIM_OK;
}
