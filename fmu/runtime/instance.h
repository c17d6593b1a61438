/*
 * instance.h -- the FMI-version independent instance core.
 *
 * fmi2Functions.c and fmi3Functions.c are thin layers over these functions: they
 * translate types, callbacks and status codes; the state machine, the variable access,
 * the event handling and the Co-Simulation integrator live here, once.
 *
 * Errors. A call refused because of its arguments or of the state machine has no
 * effect and leaves the instance in its state. A failure while computing (non-finite
 * derivatives, chattering modes, step size underflow, a model function failing) puts
 * the instance into COSIM_STATE_ERROR, from which only getters, fmi*SetFMUState,
 * fmi*Reset and fmi*FreeInstance are accepted. Every error is logged through the
 * callback, whatever the debug-logging setting.
 */
#ifndef COSIM_INSTANCE_H
#define COSIM_INSTANCE_H

#include <stddef.h>

#include "solver.h"

/* Same numbering as fmi2Status and fmi3Status. */
typedef enum {
    COSIM_OK = 0,
    COSIM_WARNING = 1,
    COSIM_DISCARD = 2,
    COSIM_ERROR = 3,
    COSIM_FATAL = 4
} CosimStatus;

typedef enum {
    COSIM_MODEL_EXCHANGE = 0,
    COSIM_CO_SIMULATION = 1
} CosimInterface;

/* States of the FMI state machine (bit flags so that a set of states is one int). */
typedef enum {
    COSIM_STATE_INSTANTIATED = 1,
    COSIM_STATE_INITIALIZATION = 2,
    COSIM_STATE_EVENT = 4,       /* Event Mode (ME; FMI 3.0 CS with eventModeUsed) */
    COSIM_STATE_CONTINUOUS = 8,  /* Model Exchange continuous-time mode */
    COSIM_STATE_STEP = 16,       /* Co-Simulation step mode (FMI 2.0 stepComplete) */
    COSIM_STATE_TERMINATED = 32,
    COSIM_STATE_ERROR = 64
} CosimState;

typedef void (*CosimLogger)(void *environment, const char *instance_name, CosimStatus status,
                            const char *category, const char *message);
typedef void *(*CosimAllocate)(size_t count, size_t size);
typedef void (*CosimRelease)(void *pointer);

typedef struct CosimInstance {
    char *name;
    CosimInterface interface_type;
    CosimState state;
    int fmi_version; /* 2 or 3: messages, and FMI 3.0 Co-Simulation Event Mode */
    int event_mode_used;      /* FMI 3.0 CS: instantiated with eventModeUsed = true */
    int early_return_allowed; /* FMI 3.0 CS: instantiated with earlyReturnAllowed = true */

    CosimLogger logger;
    void *logger_environment;
    CosimAllocate allocate;
    CosimRelease release;
    void *layer; /* owned by the FMI layer */
    int logging_on;
    int log_events;
    int log_warnings;
    int log_errors;

    double time;
    double start_time;
    double stop_time;
    int stop_time_defined;
    double rtol;

    double *p;     /* parameters */
    double *u_set; /* inputs as set by the importer */
    double *u;     /* effective inputs passed to the model (held inputs latched) */
    double *x;     /* continuous states */
    int *mode;     /* discrete configuration */

    double next_sample;     /* next sample instant of held inputs (INFINITY: none) */
    double next_time_event; /* next PWM edge (INFINITY: none) */
    double step_proposal;   /* CS integrator step size proposal (0: none yet) */
    int parameters_changed; /* a tunable parameter was set after initialization */
    /* The configuration (modes, latched inputs) or x changed since the last report: the
     * right-hand side jumped, so an importer's integrator must restart (FMI
     * valuesOfContinuousStatesChanged, reported by cosim_update_discrete_states) */
    int restart_needed;
    unsigned long n_late_events; /* ME: time events the importer handled after their time */
    double max_lateness;         /* ME: the largest such delay [s] */
    /* period means (model.h): [0, n) the integrals at the last sample instant, [n, 2n)
     * the last completed period's means, [2n] that instant, [2n + 1] 0 before the
     * first instant, 1 after it, 2 once a period has completed */
    double *pm;

    unsigned long n_steps;
    unsigned long n_rejected;
    unsigned long n_time_events;
    unsigned long n_state_events;

    /* work arrays, never part of the FMU state */
    double *dx;
    double *y;
    double *g;
    double *z;
    double *band;
    double *hysteresis;
    double *atol;
    double *x_trial;
    double *x_error;
    double *x_event;
    double *x_settle; /* x before model_update_modes, to detect a state reset */
    double *z_start;
    double *z_end;
    int *crossed;
    double *jac_fx;
    double *jac_fu;
    double *jac_yx;
    double *jac_yu;
    CosimRkWork rk;
    CosimRosWork ros; /* stiff models (model_stiff): Rosenbrock-W work arrays */
    struct CosimExact *exact; /* model_exact, Co-Simulation: cached modal forms */
} CosimInstance;

/* ---- life cycle ----------------------------------------------------------------- */

CosimInstance *cosim_instantiate(const char *function, const char *instance_name,
                                 CosimInterface interface_type, const char *token,
                                 int fmi_version, CosimLogger logger, void *logger_environment,
                                 CosimAllocate allocate, CosimRelease release, int logging_on);
void cosim_free_instance(CosimInstance *inst);

/* Logging helpers (printf-style). cosim_log_error always logs. */
void cosim_log_event(CosimInstance *inst, const char *format, ...)
    __attribute__((format(printf, 2, 3)));
CosimStatus cosim_log_error(CosimInstance *inst, const char *format, ...)
    __attribute__((format(printf, 2, 3)));
void cosim_log_warning(CosimInstance *inst, const char *format, ...)
    __attribute__((format(printf, 2, 3)));

/* Returns nonzero if inst->state is in `allowed`; otherwise logs and returns 0. */
int cosim_allowed(CosimInstance *inst, const char *function, int allowed);

CosimStatus cosim_set_debug_logging(CosimInstance *inst, const char *function, int logging_on,
                                    size_t n_categories, const char *const categories[]);
CosimStatus cosim_setup_experiment(CosimInstance *inst, const char *function,
                                   int tolerance_defined, double tolerance, double start_time,
                                   int stop_time_defined, double stop_time);
CosimStatus cosim_enter_initialization_mode(CosimInstance *inst, const char *function);
CosimStatus cosim_exit_initialization_mode(CosimInstance *inst, const char *function);
CosimStatus cosim_terminate(CosimInstance *inst, const char *function);
CosimStatus cosim_reset(CosimInstance *inst, const char *function);

/* ---- variables ---------------------------------------------------------------------- */

CosimStatus cosim_get_real(CosimInstance *inst, const char *function, const unsigned int vr[],
                           size_t nvr, double values[]);
CosimStatus cosim_set_real(CosimInstance *inst, const char *function, const unsigned int vr[],
                           size_t nvr, const double values[]);
CosimStatus cosim_get_integer(CosimInstance *inst, const char *function,
                              const unsigned int vr[], size_t nvr, int values[]);
CosimStatus cosim_set_integer(CosimInstance *inst, const char *function,
                              const unsigned int vr[], size_t nvr);
/* For variable types the model has none of: accept nvr == 0, else name the culprit. */
CosimStatus cosim_no_variables_of_type(CosimInstance *inst, const char *function,
                                       const unsigned int vr[], size_t nvr,
                                       const char *type_name);
/* Checks an array argument: NULL with a nonzero length is an error. */
int cosim_null_array(CosimInstance *inst, const char *function, const char *argument,
                     const void *pointer, size_t length);

/* ---- Model Exchange --------------------------------------------------------------- */

CosimStatus cosim_enter_event_mode(CosimInstance *inst, const char *function);
CosimStatus cosim_update_discrete_states(CosimInstance *inst, const char *function,
                                         int *discrete_states_need_update,
                                         int *terminate_simulation,
                                         int *nominals_changed, int *values_changed,
                                         int *next_event_time_defined,
                                         double *next_event_time);
CosimStatus cosim_enter_continuous_time_mode(CosimInstance *inst, const char *function);
CosimStatus cosim_completed_integrator_step(CosimInstance *inst, const char *function,
                                            int *enter_event_mode, int *terminate_simulation);
CosimStatus cosim_set_time(CosimInstance *inst, const char *function, double time);
CosimStatus cosim_set_continuous_states(CosimInstance *inst, const char *function,
                                        const double x[], size_t nx);
CosimStatus cosim_get_continuous_states(CosimInstance *inst, const char *function, double x[],
                                        size_t nx);
CosimStatus cosim_get_derivatives(CosimInstance *inst, const char *function, double dx[],
                                  size_t nx);
CosimStatus cosim_get_event_indicators(CosimInstance *inst, const char *function, double z[],
                                       size_t nz);
CosimStatus cosim_get_nominals(CosimInstance *inst, const char *function, double nominals[],
                               size_t nx);

/* ---- Co-Simulation -------------------------------------------------------------------- */

/* Steps with all events handled inside (FMI 2.0, FMI 3.0 without Event Mode). */
CosimStatus cosim_do_step(CosimInstance *inst, const char *function,
                          double current_communication_point, double communication_step_size);

/*
 * FMI 3.0 Co-Simulation Event Mode. cosim_configure_event_mode records the
 * eventModeUsed / earlyReturnAllowed arguments of fmi3InstantiateCoSimulation (call it
 * right after cosim_instantiate). With event mode used:
 *   - cosim_exit_initialization_mode enters Event Mode (the importer calls
 *     fmi3UpdateDiscreteStates, then fmi3EnterStepMode);
 *   - cosim_do_step_events stops at events instead of handling them: with early return
 *     allowed at the first event in the step (*early_return = 1, inst->time = event
 *     time); otherwise events strictly inside the step are handled internally and only
 *     an event at the step end is left for Event Mode. *event_handling_needed is 1 if an
 *     event was met in the step (FMI 3.0 eventHandlingNeeded);
 *   - cosim_enter_event_mode / cosim_update_discrete_states / cosim_enter_step_mode
 *     accept a Co-Simulation instance: the pending event (held-input sampling, PWM edge,
 *     commutation) is processed by cosim_update_discrete_states.
 * Without event mode cosim_do_step_events behaves exactly like cosim_do_step.
 * Either output pointer may be NULL.
 */
void cosim_configure_event_mode(CosimInstance *inst, int event_mode_used,
                                int early_return_allowed);
CosimStatus cosim_do_step_events(CosimInstance *inst, const char *function,
                                 double current_communication_point,
                                 double communication_step_size, int *event_handling_needed,
                                 int *early_return);
CosimStatus cosim_enter_step_mode(CosimInstance *inst, const char *function);

/* ---- FMU state ------------------------------------------------------------------------ */

CosimStatus cosim_get_fmu_state(CosimInstance *inst, const char *function, void **state);
CosimStatus cosim_set_fmu_state(CosimInstance *inst, const char *function, const void *state);
CosimStatus cosim_free_fmu_state(CosimInstance *inst, const char *function, void **state);
CosimStatus cosim_serialized_size(CosimInstance *inst, const char *function, const void *state,
                                  size_t *size);
CosimStatus cosim_serialize(CosimInstance *inst, const char *function, const void *state,
                            unsigned char buffer[], size_t size);
CosimStatus cosim_deserialize(CosimInstance *inst, const char *function,
                              const unsigned char buffer[], size_t size, void **state);

/* ---- derivatives -------------------------------------------------------------------- */

CosimStatus cosim_directional_derivative(CosimInstance *inst, const char *function,
                                         const unsigned int unknowns[], size_t n_unknowns,
                                         const unsigned int knowns[], size_t n_knowns,
                                         const double seed[], double sensitivity[]);

#endif /* COSIM_INSTANCE_H */
