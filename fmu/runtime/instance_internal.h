/*
 * instance_internal.h -- what the runtime's files (instance.c, variables.c,
 * model_exchange.c, cosimulation.c, fmu_state.c, derivatives.c) share and the FMI layers
 * do not see: sets of states, integrator limits and helpers.
 */
#ifndef COSIM_INSTANCE_INTERNAL_H
#define COSIM_INSTANCE_INTERNAL_H

#include <stddef.h>

#include "instance.h"
#include "model.h"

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

/* Doubles of the period-mean block (instance.h, pm). */
#define PM_DOUBLES (2 * model_n_period_means + 2)


CosimStatus cosim_fail(CosimInstance *inst);
/* The integrator's absolute tolerances from rtol and the state nominals (rtol where a
 * nominal is 0). */
void cosim_set_absolute_tolerances(CosimInstance *inst);
const char *cosim_state_name(int state);
void cosim_describe_states(int states, char *buffer, size_t size);
int cosim_require_interface(CosimInstance *inst, const char *function, CosimInterface wanted);
int cosim_check_length(CosimInstance *inst, const char *function, const char *argument,
                        size_t given, int expected);
int cosim_rhs(void *context, double t, const double *x, double *dx);
CosimStatus cosim_derivatives_at(CosimInstance *inst, const char *function, double t,
                                  const double *x, double *dx);
CosimStatus cosim_indicators_at(CosimInstance *inst, const char *function, double t,
                                 const double *x, double *z);
CosimStatus cosim_outputs_now(CosimInstance *inst, const char *function);
CosimStatus cosim_settle_modes(CosimInstance *inst, const char *function, int quiet);
void cosim_refresh_event_times(CosimInstance *inst);
double cosim_next_event_time(const CosimInstance *inst);
CosimStatus cosim_handle_event(CosimInstance *inst, const char *function);
void cosim_prepare_initial_values(CosimInstance *inst);
const ModelVariable *cosim_find_variable(unsigned int vr);
const char *cosim_role_name(ModelRole role);
const ModelVariable *cosim_lookup(CosimInstance *inst, const char *function, unsigned int vr,
                                   ModelType type);
void cosim_load_start_values(CosimInstance *inst);
int cosim_cs_event_mode(CosimInstance *inst, const char *function);
int cosim_is_fmi3_cs(const CosimInstance *inst);

#endif /* COSIM_INSTANCE_INTERNAL_H */
