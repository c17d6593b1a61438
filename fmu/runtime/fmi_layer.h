/*
 * fmi_layer.h -- the functions FMI 2.0 and FMI 3.0 spell alike, written once over the
 * instance core. Included by exactly one FMI layer (fmi2Functions.c or fmi3Functions.c)
 * after its FMI header, once the layer has named what differs between the versions:
 *
 *   FmiStatus, FmiBoolean, FmiByte   typedefs of fmi<N>Status, fmi<N>Boolean, fmi<N>Byte
 *   FMI_FN(Name)                     fmi<N>Name
 *   FMI_STATE_FN(Verb, Rest)         fmi2<Verb>FMUstate<Rest> or fmi3<Verb>FMUState<Rest>
 *   FMI_DESERIALIZE_FN               fmi2DeSerializeFMUstate or fmi3DeserializeFMUState
 *
 * Instances and FMU states are `void *` in both versions (fmi2Component, fmi3Instance,
 * fmi2FMUstate, fmi3FMUState); the compiler checks every definition here against the
 * prototype of the FMI header.
 */
#ifndef COSIM_FMI_LAYER_H
#define COSIM_FMI_LAYER_H

#include <stddef.h>

#include "instance.h"

/* The name of an FMI function as a string, for messages ("fmi2SetTime"). */
#define FMI_STR_(x) #x
#define FMI_STR(x) FMI_STR_(x)
#define FMI_NAME(Name) FMI_STR(FMI_FN(Name))

static CosimInstance *as_instance(void *instance)
{
    return (CosimInstance *)instance;
}

/* CosimStatus has the numbering of fmi2Status and fmi3Status. */
static FmiStatus status_of(CosimStatus status)
{
    return (FmiStatus)status;
}

static FmiBoolean as_boolean(int flag)
{
    return (FmiBoolean)(flag != 0);
}

/* The status of a call of the core on the layer's instance; a NULL instance is an error
 * (there is no logger to tell). The call is not evaluated then. */
#define CORE(call) (instance == NULL ? status_of(COSIM_ERROR) : status_of(call))

/* An error with `message`: the call is not provided by this FMU. */
static FmiStatus refuse(void *instance, const char *message)
{
    return CORE(cosim_log_error(as_instance(instance), "%s", message));
}

/* fmi<N>Name(instance): a mode change or life-cycle call of the core. */
#define FMI_FORWARD(Name, core_function)                                              \
    FmiStatus FMI_FN(Name)(void *instance)                                            \
    {                                                                                 \
        return CORE(core_function(as_instance(instance), FMI_NAME(Name)));            \
    }

/* fmi<N>Name(instance, x[], n): a vector of the Model Exchange interface (QUALIFIER:
 * const for a setter, empty for a getter). */
#define FMI_FORWARD_VECTOR(Name, core_function, QUALIFIER)                            \
    FmiStatus FMI_FN(Name)(void *instance, QUALIFIER double x[], size_t n)            \
    {                                                                                 \
        return CORE(core_function(as_instance(instance), FMI_NAME(Name), x, n));      \
    }

FMI_FORWARD(ExitInitializationMode, cosim_exit_initialization_mode)
FMI_FORWARD(EnterEventMode, cosim_enter_event_mode)
FMI_FORWARD(Terminate, cosim_terminate)
FMI_FORWARD(Reset, cosim_reset)
FMI_FORWARD(EnterContinuousTimeMode, cosim_enter_continuous_time_mode)
FMI_FORWARD_VECTOR(SetContinuousStates, cosim_set_continuous_states, const)
FMI_FORWARD_VECTOR(GetEventIndicators, cosim_get_event_indicators, )
FMI_FORWARD_VECTOR(GetContinuousStates, cosim_get_continuous_states, )
FMI_FORWARD_VECTOR(GetNominalsOfContinuousStates, cosim_get_nominals, )

FmiStatus FMI_FN(SetTime)(void *instance, double time)
{
    return CORE(cosim_set_time(as_instance(instance), FMI_NAME(SetTime), time));
}

FmiStatus FMI_FN(CompletedIntegratorStep)(void *instance,
                                         FmiBoolean noSetFMUStatePriorToCurrentPoint,
                                         FmiBoolean *enterEventMode,
                                         FmiBoolean *terminateSimulation)
{
    const char *function = FMI_NAME(CompletedIntegratorStep);
    int enter = 0;
    int terminate = 0;
    CosimStatus status;

    (void)noSetFMUStatePriorToCurrentPoint;
    if (instance == NULL) {
        return status_of(COSIM_ERROR);
    }
    if (enterEventMode == NULL || terminateSimulation == NULL) {
        return status_of(cosim_log_error(as_instance(instance),
                                         "%s: output arguments must not be NULL", function));
    }
    status = cosim_completed_integrator_step(as_instance(instance), function, &enter,
                                             &terminate);
    if (status == COSIM_OK) {
        *enterEventMode = as_boolean(enter);
        *terminateSimulation = as_boolean(terminate);
    }
    return status_of(status);
}

/* The core's discrete-state update with its answers as FMI booleans; every output is
 * checked for NULL (FMI 2.0 passes the fields of its eventInfo). */
static FmiStatus update_discrete_states(void *instance, const char *function,
                                        FmiBoolean *need_update, FmiBoolean *terminate,
                                        FmiBoolean *nominals_changed,
                                        FmiBoolean *values_changed, FmiBoolean *next_defined,
                                        double *next_time)
{
    int flags[5] = {0, 0, 0, 0, 0};
    double time = 0.0;
    CosimStatus status;

    if (instance == NULL) {
        return status_of(COSIM_ERROR);
    }
    if (need_update == NULL || terminate == NULL || nominals_changed == NULL
        || values_changed == NULL || next_defined == NULL || next_time == NULL) {
        return status_of(cosim_log_error(as_instance(instance),
                                         "%s: output arguments must not be NULL", function));
    }
    status = cosim_update_discrete_states(as_instance(instance), function, &flags[0],
                                          &flags[1], &flags[2], &flags[3], &flags[4], &time);
    if (status != COSIM_OK) {
        return status_of(status);
    }
    *need_update = as_boolean(flags[0]);
    *terminate = as_boolean(flags[1]);
    *nominals_changed = as_boolean(flags[2]);
    *values_changed = as_boolean(flags[3]);
    *next_defined = as_boolean(flags[4]);
    *next_time = time;
    return status_of(COSIM_OK);
}

/* ---- FMU state ------------------------------------------------------------------------ */

FmiStatus FMI_STATE_FN(Get, )(void *instance, void **FMUState)
{
    return CORE(cosim_get_fmu_state(as_instance(instance), FMI_STR(FMI_STATE_FN(Get, )),
                                    FMUState));
}

FmiStatus FMI_STATE_FN(Set, )(void *instance, void *FMUState)
{
    return CORE(cosim_set_fmu_state(as_instance(instance), FMI_STR(FMI_STATE_FN(Set, )),
                                    FMUState));
}

FmiStatus FMI_STATE_FN(Free, )(void *instance, void **FMUState)
{
    return CORE(cosim_free_fmu_state(as_instance(instance), FMI_STR(FMI_STATE_FN(Free, )),
                                     FMUState));
}

FmiStatus FMI_STATE_FN(Serialized, Size)(void *instance, void *FMUState, size_t *size)
{
    return CORE(cosim_serialized_size(as_instance(instance),
                                      FMI_STR(FMI_STATE_FN(Serialized, Size)), FMUState, size));
}

FmiStatus FMI_STATE_FN(Serialize, )(void *instance, void *FMUState, FmiByte serializedState[],
                                   size_t size)
{
    return CORE(cosim_serialize(as_instance(instance), FMI_STR(FMI_STATE_FN(Serialize, )),
                                FMUState, (unsigned char *)serializedState, size));
}

FmiStatus FMI_DESERIALIZE_FN(void *instance, const FmiByte serializedState[], size_t size,
                             void **FMUState)
{
    return CORE(cosim_deserialize(as_instance(instance), FMI_STR(FMI_DESERIALIZE_FN),
                                  (const unsigned char *)serializedState, size, FMUState));
}

#endif /* COSIM_FMI_LAYER_H */
