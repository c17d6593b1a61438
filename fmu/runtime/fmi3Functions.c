/*
 * fmi3Functions.c -- the FMI 3.0 function layer (Model Exchange and Co-Simulation with
 * optional Event Mode and early return, no intermediate update, no Scheduled Execution,
 * no Clocks) over the shared instance core (instance.c).
 */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "fmi3Functions.h"
#include "instance.h"
#include "model.h"

typedef struct {
    fmi3InstanceEnvironment environment;
    fmi3LogMessageCallback log_message;
} Fmi3Layer;

static void layer_logger(void *environment, const char *instance_name, CosimStatus status,
                         const char *category, const char *message)
{
    Fmi3Layer *layer = (Fmi3Layer *)environment;

    (void)instance_name;
    if (layer == NULL || layer->log_message == NULL) {
        return;
    }
    layer->log_message(layer->environment, (fmi3Status)status, category, message);
}

/* What fmi_layer.h, the part shared with FMI 2.0, needs to know of FMI 3.0. */
typedef fmi3Status FmiStatus;
typedef fmi3Boolean FmiBoolean;
typedef fmi3Byte FmiByte;
#define FMI_FN(Name) fmi3##Name
#define FMI_STATE_FN(Verb, Rest) fmi3##Verb##FMUState##Rest
#define FMI_DESERIALIZE_FN fmi3DeserializeFMUState
#include "fmi_layer.h"

static fmi3Instance instantiate(const char *function, fmi3String instanceName,
                                CosimInterface interface_type, fmi3String instantiationToken,
                                fmi3Boolean loggingOn, fmi3InstanceEnvironment environment,
                                fmi3LogMessageCallback logMessage)
{
    Fmi3Layer *layer = (Fmi3Layer *)calloc(1, sizeof(Fmi3Layer));
    CosimInstance *inst;

    if (layer == NULL) {
        return NULL;
    }
    layer->environment = environment;
    layer->log_message = logMessage;
    inst = cosim_instantiate(function, instanceName, interface_type, instantiationToken, 3,
                             layer_logger, layer, calloc, free, loggingOn ? 1 : 0);
    if (inst == NULL) {
        free(layer);
        return NULL;
    }
    inst->layer = layer;
    return inst;
}

/* ---- inquire version, logging ------------------------------------------------------ */

const char *fmi3GetVersion(void)
{
    return fmi3Version;
}

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn,
                               size_t nCategories, const fmi3String categories[])
{
    return CORE(cosim_set_debug_logging(as_instance(instance), "fmi3SetDebugLogging",
                                        loggingOn ? 1 : 0, nCategories, categories));
}

/* ---- instantiation ----------------------------------------------------------------- */

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName,
                                          fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    (void)resourcePath;
    (void)visible;
    return instantiate("fmi3InstantiateModelExchange", instanceName, COSIM_MODEL_EXCHANGE,
                       instantiationToken, loggingOn, instanceEnvironment, logMessage);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName,
                                         fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible,
                                         fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    fmi3Instance instance;

    (void)resourcePath;
    (void)visible;
    /* providesIntermediateUpdate = false: the callback is never called and no
     * intermediate variables exist. */
    (void)requiredIntermediateVariables;
    (void)nRequiredIntermediateVariables;
    (void)intermediateUpdate;
    instance = instantiate("fmi3InstantiateCoSimulation", instanceName, COSIM_CO_SIMULATION,
                           instantiationToken, loggingOn, instanceEnvironment, logMessage);
    /* hasEventMode = true, mightReturnEarlyFromDoStep = true: early returns happen only
     * with eventModeUsed (without it every event is handled inside fmi3DoStep, as in
     * FMI 2.0). */
    cosim_configure_event_mode(as_instance(instance), eventModeUsed ? 1 : 0,
                               earlyReturnAllowed ? 1 : 0);
    return instance;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName,
                                               fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible,
                                               fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)instanceName;
    (void)instantiationToken;
    (void)resourcePath;
    (void)visible;
    (void)loggingOn;
    (void)clockUpdate;
    (void)lockPreemption;
    (void)unlockPreemption;
    if (logMessage != NULL) {
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateScheduledExecution: this FMU does not provide Scheduled "
                   "Execution");
    }
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance)
{
    CosimInstance *inst = as_instance(instance);
    void *layer;

    if (inst == NULL) {
        return;
    }
    layer = inst->layer;
    cosim_free_instance(inst);
    free(layer);
}

/* ---- life cycle ---------------------------------------------------------------------- */

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    CosimInstance *inst = as_instance(instance);
    CosimStatus status;

    if (inst == NULL) {
        return fmi3Error;
    }
    if (!cosim_allowed(inst, "fmi3EnterInitializationMode", COSIM_STATE_INSTANTIATED)) {
        return fmi3Error;
    }
    status = cosim_setup_experiment(inst, "fmi3EnterInitializationMode",
                                    toleranceDefined ? 1 : 0, tolerance, startTime,
                                    stopTimeDefined ? 1 : 0, stopTime);
    if (status != COSIM_OK) {
        return status_of(status);
    }
    return status_of(cosim_enter_initialization_mode(inst, "fmi3EnterInitializationMode"));
}

/* ---- getters and setters ------------------------------------------------------------ */

/* 1 if `inst` is an instance and `nValues` matches `nvr` (all variables of this FMU are
 * scalars), else 0 (the mismatch is logged). */
static int value_count_ok(CosimInstance *inst, const char *function, size_t nvr,
                          size_t nValues)
{
    if (inst == NULL) {
        return 0;
    }
    if (nValues != nvr) {
        cosim_log_error(inst, "%s: nValues = %zu but nValueReferences = %zu (all variables "
                        "of this FMU are scalars)", function, nValues, nvr);
        return 0;
    }
    return 1;
}

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Float64 values[], size_t nValues)
{
    if (!value_count_ok(as_instance(instance), "fmi3GetFloat64", nValueReferences, nValues)) {
        return fmi3Error;
    }
    return status_of(cosim_get_real(as_instance(instance), "fmi3GetFloat64", valueReferences,
                                    nValueReferences, values));
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Float64 values[], size_t nValues)
{
    if (!value_count_ok(as_instance(instance), "fmi3SetFloat64", nValueReferences, nValues)) {
        return fmi3Error;
    }
    return status_of(cosim_set_real(as_instance(instance), "fmi3SetFloat64", valueReferences,
                                    nValueReferences, values));
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Int32 values[], size_t nValues)
{
    CosimInstance *inst = as_instance(instance);
    size_t i;

    if (inst == NULL) {
        return fmi3Error;
    }
    if (!value_count_ok(inst, "fmi3GetInt32", nValueReferences, nValues)
        || cosim_null_array(inst, "fmi3GetInt32", "valueReferences[]", valueReferences,
                            nValueReferences)
        || cosim_null_array(inst, "fmi3GetInt32", "values[]", values, nValues)) {
        return fmi3Error;
    }
    for (i = 0; i < nValueReferences; i++) {
        int value = 0;
        CosimStatus status =
            cosim_get_integer(inst, "fmi3GetInt32", &valueReferences[i], 1, &value);
        if (status != COSIM_OK) {
            return status_of(status);
        }
        values[i] = (fmi3Int32)value;
    }
    if (nValueReferences == 0) {
        return status_of(cosim_get_integer(inst, "fmi3GetInt32", NULL, 0, NULL));
    }
    return fmi3OK;
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Int32 values[], size_t nValues)
{
    CosimInstance *inst = as_instance(instance);

    if (inst == NULL) {
        return fmi3Error;
    }
    if (!value_count_ok(inst, "fmi3SetInt32", nValueReferences, nValues)
        || cosim_null_array(inst, "fmi3SetInt32", "values[]", values, nValues)) {
        return fmi3Error;
    }
    return status_of(cosim_set_integer(inst, "fmi3SetInt32", valueReferences, nValueReferences));
}

/* Types of which the model has no variables: only empty calls succeed. */
static fmi3Status no_variables(fmi3Instance instance, const char *function,
                               const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const char *type)
{
    return CORE(cosim_no_variables_of_type(as_instance(instance), function, valueReferences,
                                           nValueReferences, type));
}

/* fmi3<Name>(instance, valueReferences, nValueReferences, <the further arguments>) of a
 * type this FMU has no variables of (Type: "Float32", ..., "Clock"): only empty calls
 * succeed. */
#define EMPTY_ONLY(Type, Name, ...)                                                           \
    fmi3Status fmi3##Name(fmi3Instance instance, const fmi3ValueReference valueReferences[], \
                          size_t nValueReferences, __VA_ARGS__)                             \
    {                                                                                         \
        return no_variables(instance, "fmi3" #Name, valueReferences, nValueReferences, Type); \
    }

/* fmi3Get<T> and fmi3Set<T> (IO = Get or Set, QUALIFIER empty or const) of a scalar type. */
#define NO_VARIABLES(IO, T, QUALIFIER) \
    EMPTY_ONLY(#T, IO##T, QUALIFIER fmi3##T values[], size_t nValues)

NO_VARIABLES(Get, Float32, )
NO_VARIABLES(Get, Int8, )
NO_VARIABLES(Get, UInt8, )
NO_VARIABLES(Get, Int16, )
NO_VARIABLES(Get, UInt16, )
NO_VARIABLES(Get, UInt32, )
NO_VARIABLES(Get, Int64, )
NO_VARIABLES(Get, UInt64, )
NO_VARIABLES(Get, Boolean, )
NO_VARIABLES(Get, String, )
NO_VARIABLES(Set, Float32, const)
NO_VARIABLES(Set, Int8, const)
NO_VARIABLES(Set, UInt8, const)
NO_VARIABLES(Set, Int16, const)
NO_VARIABLES(Set, UInt16, const)
NO_VARIABLES(Set, UInt32, const)
NO_VARIABLES(Set, Int64, const)
NO_VARIABLES(Set, UInt64, const)
NO_VARIABLES(Set, Boolean, const)
NO_VARIABLES(Set, String, const)
EMPTY_ONLY("Binary", GetBinary, size_t valueSizes[], fmi3Binary values[], size_t nValues)
EMPTY_ONLY("Binary", SetBinary, const size_t valueSizes[], const fmi3Binary values[],
           size_t nValues)
EMPTY_ONLY("Clock", GetClock, fmi3Clock values[])
EMPTY_ONLY("Clock", SetClock, const fmi3Clock values[])

/* ---- dependencies --------------------------------------------------------------------- */

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance,
                                               fmi3ValueReference valueReference,
                                               size_t *nDependencies)
{
    (void)valueReference;
    (void)nDependencies;
    return refuse(instance, "fmi3GetNumberOfVariableDependencies: not provided "
                            "(providesPerElementDependencies=false)");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies)
{
    (void)dependent;
    (void)elementIndicesOfDependent;
    (void)independents;
    (void)elementIndicesOfIndependents;
    (void)dependencyKinds;
    (void)nDependencies;
    return refuse(instance, "fmi3GetVariableDependencies: not provided "
                            "(providesPerElementDependencies=false)");
}

/* ---- derivatives ---------------------------------------------------------------------- */

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                        size_t nUnknowns, const fmi3ValueReference knowns[],
                                        size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                        fmi3Float64 sensitivity[], size_t nSensitivity)
{
    CosimInstance *inst = as_instance(instance);

    if (inst == NULL) {
        return fmi3Error;
    }
    if (nSeed != nKnowns || nSensitivity != nUnknowns) {
        return status_of(cosim_log_error(inst, "fmi3GetDirectionalDerivative: nSeed = %zu must "
                                         "equal nKnowns = %zu and nSensitivity = %zu must equal "
                                         "nUnknowns = %zu (scalar variables)", nSeed, nKnowns,
                                         nSensitivity, nUnknowns));
    }
    return status_of(cosim_directional_derivative(inst, "fmi3GetDirectionalDerivative",
                                                  unknowns, nUnknowns, knowns, nKnowns, seed,
                                                  sensitivity));
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                    size_t nUnknowns, const fmi3ValueReference knowns[],
                                    size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                    fmi3Float64 sensitivity[], size_t nSensitivity)
{
    (void)unknowns;
    (void)nUnknowns;
    (void)knowns;
    (void)nKnowns;
    (void)seed;
    (void)nSeed;
    (void)sensitivity;
    (void)nSensitivity;
    return refuse(instance, "fmi3GetAdjointDerivative: not provided "
                            "(providesAdjointDerivatives=false)");
}

/* ---- configuration, clocks (not provided) ---------------------------------------- */

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance)
{
    return refuse(instance, "fmi3EnterConfigurationMode: this FMU has no structural "
                            "parameters");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance)
{
    return refuse(instance, "fmi3ExitConfigurationMode: this FMU has no structural "
                            "parameters");
}

EMPTY_ONLY("Clock", GetIntervalDecimal, fmi3Float64 intervals[],
           fmi3IntervalQualifier qualifiers[])
EMPTY_ONLY("Clock", GetIntervalFraction, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
           fmi3IntervalQualifier qualifiers[])
EMPTY_ONLY("Clock", GetShiftDecimal, fmi3Float64 shifts[])
EMPTY_ONLY("Clock", GetShiftFraction, fmi3UInt64 counters[], fmi3UInt64 resolutions[])
EMPTY_ONLY("Clock", SetIntervalDecimal, const fmi3Float64 intervals[])
EMPTY_ONLY("Clock", SetIntervalFraction, const fmi3UInt64 counters[],
           const fmi3UInt64 resolutions[])
EMPTY_ONLY("Clock", SetShiftDecimal, const fmi3Float64 shifts[])
EMPTY_ONLY("Clock", SetShiftFraction, const fmi3UInt64 counters[],
           const fmi3UInt64 resolutions[])

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance)
{
    return refuse(instance, "fmi3EvaluateDiscreteStates: not provided "
                            "(providesEvaluateDiscreteStates=false)");
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined,
                                    fmi3Float64 *nextEventTime)
{
    return update_discrete_states(instance, "fmi3UpdateDiscreteStates", discreteStatesNeedUpdate,
                                  terminateSimulation, nominalsOfContinuousStatesChanged,
                                  valuesOfContinuousStatesChanged, nextEventTimeDefined,
                                  nextEventTime);
}

/* ---- Model Exchange ------------------------------------------------------------------- */

FMI_FORWARD_VECTOR(GetContinuousStateDerivatives, cosim_get_derivatives, )

/* Writes the count `value` to `*count` (the output argument `argument` of `function`). */
static fmi3Status answer_count(fmi3Instance instance, const char *function,
                               const char *argument, size_t *count, int value)
{
    if (instance == NULL) {
        return fmi3Error;
    }
    if (count == NULL) {
        return status_of(
            cosim_log_error(as_instance(instance), "%s: %s is NULL", function, argument));
    }
    *count = (size_t)value;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators)
{
    return answer_count(instance, "fmi3GetNumberOfEventIndicators", "nEventIndicators",
                        nEventIndicators, model_n_indicators);
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates)
{
    return answer_count(instance, "fmi3GetNumberOfContinuousStates", "nContinuousStates",
                        nContinuousStates, model_n_states);
}

/* ---- Co-Simulation -------------------------------------------------------------------- */

FMI_FORWARD(EnterStepMode, cosim_enter_step_mode)

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance,
                                    const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[],
                                    fmi3Float64 values[], size_t nValues)
{
    (void)valueReferences;
    (void)orders;
    (void)values;
    (void)nValues;
    if (instance == NULL) {
        return fmi3Error;
    }
    if (nValueReferences == 0) {
        return fmi3OK;
    }
    return refuse(instance, "fmi3GetOutputDerivatives: not provided "
                            "(maxOutputDerivativeOrder=0)");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime)
{
    CosimInstance *inst = as_instance(instance);
    CosimStatus status;
    int event_handling_needed = 0;
    int early_return = 0;

    (void)noSetFMUStatePriorToCurrentPoint;
    if (inst == NULL) {
        return fmi3Error;
    }
    if (eventHandlingNeeded == NULL || terminateSimulation == NULL || earlyReturn == NULL
        || lastSuccessfulTime == NULL) {
        return status_of(cosim_log_error(inst, "fmi3DoStep: output arguments must not be "
                                         "NULL"));
    }
    status = cosim_do_step_events(inst, "fmi3DoStep", currentCommunicationPoint,
                                  communicationStepSize, &event_handling_needed,
                                  &early_return);
    /* Without eventModeUsed both flags stay false (events handled inside). */
    *eventHandlingNeeded = event_handling_needed ? fmi3True : fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = early_return ? fmi3True : fmi3False;
    *lastSuccessfulTime = inst->time;
    return status_of(status);
}

/* ---- Scheduled Execution (not provided) ------------------------------------------- */

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime)
{
    (void)clockReference;
    (void)activationTime;
    return refuse(instance, "fmi3ActivateModelPartition: this FMU does not provide Scheduled "
                            "Execution");
}
