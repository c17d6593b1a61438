/*
 * fmi2Functions.c -- the FMI 2.0 function layer (Model Exchange and Co-Simulation) over
 * the shared instance core (instance.c). Types and callbacks are translated here; the
 * logic lives in the core.
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "instance.h"
#include "model.h"

/* Per-instance data of this layer: a copy of the importer's callbacks. */
typedef struct {
    fmi2CallbackFunctions callbacks;
} Fmi2Layer;

static void layer_logger(void *environment, const char *instance_name, CosimStatus status,
                         const char *category, const char *message)
{
    Fmi2Layer *layer = (Fmi2Layer *)environment;

    if (layer == NULL || layer->callbacks.logger == NULL) {
        return;
    }
    /* The FMI 2.0 logger takes a format string: never pass the message as one. */
    layer->callbacks.logger(layer->callbacks.componentEnvironment, instance_name,
                            (fmi2Status)status, category, "%s", message);
}

static CosimInstance *as_instance(fmi2Component c)
{
    return (CosimInstance *)c;
}

static fmi2Status status_of(CosimStatus status)
{
    return (fmi2Status)status;
}

/* The status of a call of the core on the layer's instance; a NULL instance is an error
 * (there is no logger to tell). The call is not evaluated then. */
#define CORE(call) (c == NULL ? fmi2Error : status_of(call))

/* ---- common functions ----------------------------------------------------------------- */

const char *fmi2GetTypesPlatform(void)
{
    return fmi2TypesPlatform;
}

const char *fmi2GetVersion(void)
{
    return fmi2Version;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn)
{
    CosimAllocate allocate = calloc;
    CosimRelease release = free;
    CosimInterface interface_type;
    Fmi2Layer *layer;
    CosimInstance *inst;

    (void)fmuResourceLocation;
    (void)visible;
    if (functions != NULL && functions->allocateMemory != NULL
        && functions->freeMemory != NULL) {
        allocate = functions->allocateMemory;
        release = functions->freeMemory;
    }
    layer = (Fmi2Layer *)allocate(1, sizeof(Fmi2Layer));
    if (layer == NULL) {
        return NULL;
    }
    if (functions != NULL) {
        layer->callbacks = *functions;
    }
    if (fmuType == fmi2ModelExchange) {
        interface_type = COSIM_MODEL_EXCHANGE;
    } else if (fmuType == fmi2CoSimulation) {
        interface_type = COSIM_CO_SIMULATION;
    } else {
        if (layer->callbacks.logger != NULL) {
            layer->callbacks.logger(layer->callbacks.componentEnvironment,
                                    instanceName != NULL ? instanceName : "?", fmi2Error,
                                    "logStatusError", "fmi2Instantiate: unknown fmuType %d",
                                    (int)fmuType);
        }
        release(layer);
        return NULL;
    }
    inst = cosim_instantiate("fmi2Instantiate", instanceName, interface_type, fmuGUID, 2,
                             layer_logger, layer, allocate, release, loggingOn);
    if (inst == NULL) {
        release(layer);
        return NULL;
    }
    inst->layer = layer;
    return inst;
}

void fmi2FreeInstance(fmi2Component c)
{
    CosimInstance *inst = as_instance(c);
    CosimRelease release;
    void *layer;

    if (inst == NULL) {
        return;
    }
    release = inst->release;
    layer = inst->layer;
    cosim_free_instance(inst);
    release(layer);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    return CORE(cosim_set_debug_logging(as_instance(c), "fmi2SetDebugLogging", loggingOn,
                                        nCategories, categories));
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    CosimInstance *inst = as_instance(c);

    if (inst == NULL) {
        return fmi2Error;
    }
    if (!cosim_allowed(inst, "fmi2SetupExperiment", COSIM_STATE_INSTANTIATED)) {
        return fmi2Error;
    }
    return status_of(cosim_setup_experiment(inst, "fmi2SetupExperiment", toleranceDefined,
                                            tolerance, startTime, stopTimeDefined, stopTime));
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    return CORE(cosim_enter_initialization_mode(as_instance(c), "fmi2EnterInitializationMode"));
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    return CORE(cosim_exit_initialization_mode(as_instance(c), "fmi2ExitInitializationMode"));
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    return CORE(cosim_terminate(as_instance(c), "fmi2Terminate"));
}

fmi2Status fmi2Reset(fmi2Component c)
{
    return CORE(cosim_reset(as_instance(c), "fmi2Reset"));
}

/* ---- getters and setters ------------------------------------------------------------ */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[])
{
    return CORE(cosim_get_real(as_instance(c), "fmi2GetReal", vr, nvr, value));
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[])
{
    return CORE(cosim_get_integer(as_instance(c), "fmi2GetInteger", vr, nvr, value));
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[])
{
    (void)value;
    return CORE(cosim_no_variables_of_type(as_instance(c), "fmi2GetBoolean", vr, nvr, "Boolean"));
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[])
{
    (void)value;
    return CORE(cosim_no_variables_of_type(as_instance(c), "fmi2GetString", vr, nvr, "String"));
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[])
{
    return CORE(cosim_set_real(as_instance(c), "fmi2SetReal", vr, nvr, value));
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[])
{
    CosimInstance *inst = as_instance(c);

    if (inst == NULL) {
        return fmi2Error;
    }
    if (cosim_null_array(inst, "fmi2SetInteger", "value[]", value, nvr)) {
        return fmi2Error;
    }
    return status_of(cosim_set_integer(inst, "fmi2SetInteger", vr, nvr));
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[])
{
    (void)value;
    return CORE(cosim_no_variables_of_type(as_instance(c), "fmi2SetBoolean", vr, nvr, "Boolean"));
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[])
{
    (void)value;
    return CORE(cosim_no_variables_of_type(as_instance(c), "fmi2SetString", vr, nvr, "String"));
}

/* ---- FMU state ------------------------------------------------------------------------ */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    return CORE(cosim_get_fmu_state(as_instance(c), "fmi2GetFMUstate", FMUstate));
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    return CORE(cosim_set_fmu_state(as_instance(c), "fmi2SetFMUstate", FMUstate));
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    return CORE(cosim_free_fmu_state(as_instance(c), "fmi2FreeFMUstate", FMUstate));
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    return CORE(cosim_serialized_size(as_instance(c), "fmi2SerializedFMUstateSize", FMUstate,
                                      size));
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate,
                                 fmi2Byte serializedState[], size_t size)
{
    return CORE(cosim_serialize(as_instance(c), "fmi2SerializeFMUstate", FMUstate,
                                (unsigned char *)serializedState, size));
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[],
                                   size_t size, fmi2FMUstate *FMUstate)
{
    return CORE(cosim_deserialize(as_instance(c), "fmi2DeSerializeFMUstate",
                                  (const unsigned char *)serializedState, size, FMUstate));
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[])
{
    return CORE(cosim_directional_derivative(as_instance(c), "fmi2GetDirectionalDerivative",
                                             vUnknown_ref, nUnknown, vKnown_ref, nKnown, dvKnown,
                                             dvUnknown));
}

/* ---- Model Exchange ------------------------------------------------------------------- */

fmi2Status fmi2EnterEventMode(fmi2Component c)
{
    return CORE(cosim_enter_event_mode(as_instance(c), "fmi2EnterEventMode"));
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *fmi2eventInfo)
{
    CosimInstance *inst = as_instance(c);
    int need_update = 0;
    int terminate = 0;
    int nominals_changed = 0;
    int values_changed = 0;
    int next_defined = 0;
    double next_time = 0.0;
    CosimStatus status;

    if (inst == NULL) {
        return fmi2Error;
    }
    if (fmi2eventInfo == NULL) {
        return status_of(cosim_log_error(inst, "fmi2NewDiscreteStates: eventInfo is NULL"));
    }
    status = cosim_update_discrete_states(inst, "fmi2NewDiscreteStates", &need_update,
                                          &terminate, &nominals_changed, &values_changed,
                                          &next_defined, &next_time);
    if (status != COSIM_OK) {
        return status_of(status);
    }
    fmi2eventInfo->newDiscreteStatesNeeded = need_update ? fmi2True : fmi2False;
    fmi2eventInfo->terminateSimulation = terminate ? fmi2True : fmi2False;
    fmi2eventInfo->nominalsOfContinuousStatesChanged = nominals_changed ? fmi2True : fmi2False;
    fmi2eventInfo->valuesOfContinuousStatesChanged = values_changed ? fmi2True : fmi2False;
    fmi2eventInfo->nextEventTimeDefined = next_defined ? fmi2True : fmi2False;
    fmi2eventInfo->nextEventTime = next_time;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c)
{
    return CORE(cosim_enter_continuous_time_mode(as_instance(c), "fmi2EnterContinuousTimeMode"));
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c,
                                       fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode,
                                       fmi2Boolean *terminateSimulation)
{
    int enter = 0;
    int terminate = 0;
    CosimStatus status;

    (void)noSetFMUStatePriorToCurrentPoint;
    if (c == NULL) {
        return fmi2Error;
    }
    if (enterEventMode == NULL || terminateSimulation == NULL) {
        return status_of(cosim_log_error(as_instance(c), "fmi2CompletedIntegratorStep: "
                                         "output arguments must not be NULL"));
    }
    status = cosim_completed_integrator_step(as_instance(c), "fmi2CompletedIntegratorStep",
                                             &enter, &terminate);
    if (status == COSIM_OK) {
        *enterEventMode = enter ? fmi2True : fmi2False;
        *terminateSimulation = terminate ? fmi2True : fmi2False;
    }
    return status_of(status);
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time)
{
    return CORE(cosim_set_time(as_instance(c), "fmi2SetTime", time));
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx)
{
    return CORE(cosim_set_continuous_states(as_instance(c), "fmi2SetContinuousStates", x, nx));
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx)
{
    return CORE(cosim_get_derivatives(as_instance(c), "fmi2GetDerivatives", derivatives, nx));
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni)
{
    return CORE(cosim_get_event_indicators(as_instance(c), "fmi2GetEventIndicators",
                                           eventIndicators, ni));
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx)
{
    return CORE(cosim_get_continuous_states(as_instance(c), "fmi2GetContinuousStates", x, nx));
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx)
{
    return CORE(cosim_get_nominals(as_instance(c), "fmi2GetNominalsOfContinuousStates", x_nominal,
                                   nx));
}

/* ---- Co-Simulation -------------------------------------------------------------------- */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[])
{
    (void)vr;
    (void)order;
    (void)value;
    if (c == NULL) {
        return fmi2Error;
    }
    if (nvr == 0) {
        return fmi2OK;
    }
    return status_of(cosim_log_error(as_instance(c), "fmi2SetRealInputDerivatives: this FMU "
                                     "cannot interpolate inputs (canInterpolateInputs=false)"));
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[])
{
    (void)vr;
    (void)order;
    (void)value;
    if (c == NULL) {
        return fmi2Error;
    }
    if (nvr == 0) {
        return fmi2OK;
    }
    return status_of(cosim_log_error(as_instance(c), "fmi2GetRealOutputDerivatives: this FMU "
                                     "provides no output derivatives "
                                     "(maxOutputDerivativeOrder=0)"));
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    return CORE(cosim_do_step(as_instance(c), "fmi2DoStep", currentCommunicationPoint,
                              communicationStepSize));
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    return CORE(cosim_log_error(as_instance(c), "fmi2CancelStep: doStep always completes "
                                                "synchronously (canRunAsynchronuously=false)"));
}

static int status_query_allowed(CosimInstance *inst, const char *function)
{
    return cosim_allowed(inst, function, COSIM_STATE_STEP | COSIM_STATE_TERMINATED)
           && inst->interface_type == COSIM_CO_SIMULATION;
}

/* The part common to the fmi2Get*Status functions. ``provided`` is the one status kind the
 * function answers (-1: none), ``value`` its output. Returns 1 if the caller is to write
 * the answer (*status is then fmi2OK), else 0 with *status set. */
static int status_query(fmi2Component c, const char *function, fmi2StatusKind s, int provided,
                        const void *value, fmi2Status *status)
{
    CosimInstance *inst = as_instance(c);

    *status = fmi2Error;
    if (inst == NULL || !status_query_allowed(inst, function)) {
        return 0;
    }
    if (provided >= 0 && value == NULL) {
        *status = status_of(cosim_log_error(inst, "%s: value is NULL", function));
        return 0;
    }
    if ((int)s == provided) {
        *status = fmi2OK;
        return 1;
    }
    cosim_log_warning(inst, "%s: status kind %d is not provided", function, (int)s);
    *status = fmi2Discard;
    return 0;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value)
{
    fmi2Status status;

    if (status_query(c, "fmi2GetStatus", s, fmi2DoStepStatus, value, &status)) {
        *value = fmi2OK;
    }
    return status;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value)
{
    fmi2Status status;

    if (status_query(c, "fmi2GetRealStatus", s, fmi2LastSuccessfulTime, value, &status)) {
        *value = as_instance(c)->time;
    }
    return status;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value)
{
    fmi2Status status;

    status_query(c, "fmi2GetIntegerStatus", s, -1, value, &status);
    return status;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value)
{
    fmi2Status status;

    if (status_query(c, "fmi2GetBooleanStatus", s, fmi2Terminated, value, &status)) {
        *value = fmi2False;
    }
    return status;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value)
{
    fmi2Status status;

    status_query(c, "fmi2GetStringStatus", s, -1, value, &status);
    return status;
}
