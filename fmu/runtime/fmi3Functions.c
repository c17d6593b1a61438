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

static CosimInstance *as_instance(fmi3Instance instance)
{
    return (CosimInstance *)instance;
}

static fmi3Status status_of(CosimStatus status)
{
    return (fmi3Status)status;
}

/* The status of a call of the core on the layer's instance; a NULL instance is an error
 * (there is no logger to tell). The call is not evaluated then. */
#define CORE(call) (instance == NULL ? fmi3Error : status_of(call))

static fmi3Status refuse(fmi3Instance instance, const char *message)
{
    return CORE(cosim_log_error(as_instance(instance), "%s", message));
}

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

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    return CORE(cosim_exit_initialization_mode(as_instance(instance),
                                               "fmi3ExitInitializationMode"));
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance)
{
    return CORE(cosim_enter_event_mode(as_instance(instance), "fmi3EnterEventMode"));
}

fmi3Status fmi3Terminate(fmi3Instance instance)
{
    return CORE(cosim_terminate(as_instance(instance), "fmi3Terminate"));
}

fmi3Status fmi3Reset(fmi3Instance instance)
{
    return CORE(cosim_reset(as_instance(instance), "fmi3Reset"));
}

/* ---- getters and setters ------------------------------------------------------------ */

static int value_count_ok(CosimInstance *inst, const char *function, size_t nvr,
                          size_t nValues)
{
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
    CosimInstance *inst = as_instance(instance);

    if (inst == NULL) {
        return fmi3Error;
    }
    if (!value_count_ok(inst, "fmi3GetFloat64", nValueReferences, nValues)) {
        return fmi3Error;
    }
    return status_of(
        cosim_get_real(inst, "fmi3GetFloat64", valueReferences, nValueReferences, values));
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Float64 values[], size_t nValues)
{
    CosimInstance *inst = as_instance(instance);

    if (inst == NULL) {
        return fmi3Error;
    }
    if (!value_count_ok(inst, "fmi3SetFloat64", nValueReferences, nValues)) {
        return fmi3Error;
    }
    return status_of(
        cosim_set_real(inst, "fmi3SetFloat64", valueReferences, nValueReferences, values));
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

/* fmi3Get<T> and fmi3Set<T> (IO = Get or Set, QUALIFIER empty or const) of a type this FMU
 * has no variables of: only empty calls succeed. */
#define NO_VARIABLES(IO, T, QUALIFIER)                                                        \
    fmi3Status fmi3##IO##T(fmi3Instance instance, const fmi3ValueReference valueReferences[], \
                           size_t nValueReferences, QUALIFIER fmi3##T values[], size_t nValues) \
    {                                                                                         \
        (void)values;                                                                         \
        (void)nValues;                                                                        \
        return no_variables(instance, "fmi3" #IO #T, valueReferences, nValueReferences, #T);  \
    }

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

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, size_t valueSizes[], fmi3Binary values[],
                         size_t nValues)
{
    (void)valueSizes;
    (void)values;
    (void)nValues;
    return no_variables(instance, "fmi3GetBinary", valueReferences, nValueReferences,
                        "Binary");
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Clock values[])
{
    (void)values;
    return no_variables(instance, "fmi3GetClock", valueReferences, nValueReferences, "Clock");
}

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

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues)
{
    (void)valueSizes;
    (void)values;
    (void)nValues;
    return no_variables(instance, "fmi3SetBinary", valueReferences, nValueReferences,
                        "Binary");
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Clock values[])
{
    (void)values;
    return no_variables(instance, "fmi3SetClock", valueReferences, nValueReferences, "Clock");
}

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

/* ---- FMU state ------------------------------------------------------------------------ */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    return CORE(cosim_get_fmu_state(as_instance(instance), "fmi3GetFMUState", FMUState));
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState)
{
    return CORE(cosim_set_fmu_state(as_instance(instance), "fmi3SetFMUState", FMUState));
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    return CORE(cosim_free_fmu_state(as_instance(instance), "fmi3FreeFMUState", FMUState));
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState,
                                      size_t *size)
{
    return CORE(cosim_serialized_size(as_instance(instance), "fmi3SerializedFMUStateSize", FMUState,
                                      size));
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState,
                                 fmi3Byte serializedState[], size_t size)
{
    return CORE(cosim_serialize(as_instance(instance), "fmi3SerializeFMUState", FMUState,
                                serializedState, size));
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[],
                                   size_t size, fmi3FMUState *FMUState)
{
    return CORE(cosim_deserialize(as_instance(instance), "fmi3DeserializeFMUState", serializedState,
                                  size, FMUState));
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

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance,
                                  const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, fmi3Float64 intervals[],
                                  fmi3IntervalQualifier qualifiers[])
{
    (void)intervals;
    (void)qualifiers;
    return no_variables(instance, "fmi3GetIntervalDecimal", valueReferences, nValueReferences,
                        "Clock");
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance,
                                   const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, fmi3UInt64 counters[],
                                   fmi3UInt64 resolutions[], fmi3IntervalQualifier qualifiers[])
{
    (void)counters;
    (void)resolutions;
    (void)qualifiers;
    return no_variables(instance, "fmi3GetIntervalFraction", valueReferences,
                        nValueReferences, "Clock");
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Float64 shifts[])
{
    (void)shifts;
    return no_variables(instance, "fmi3GetShiftDecimal", valueReferences, nValueReferences,
                        "Clock");
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance,
                                const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, fmi3UInt64 counters[],
                                fmi3UInt64 resolutions[])
{
    (void)counters;
    (void)resolutions;
    return no_variables(instance, "fmi3GetShiftFraction", valueReferences, nValueReferences,
                        "Clock");
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance,
                                  const fmi3ValueReference valueReferences[],
                                  size_t nValueReferences, const fmi3Float64 intervals[])
{
    (void)intervals;
    return no_variables(instance, "fmi3SetIntervalDecimal", valueReferences, nValueReferences,
                        "Clock");
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance,
                                   const fmi3ValueReference valueReferences[],
                                   size_t nValueReferences, const fmi3UInt64 counters[],
                                   const fmi3UInt64 resolutions[])
{
    (void)counters;
    (void)resolutions;
    return no_variables(instance, "fmi3SetIntervalFraction", valueReferences,
                        nValueReferences, "Clock");
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Float64 shifts[])
{
    (void)shifts;
    return no_variables(instance, "fmi3SetShiftDecimal", valueReferences, nValueReferences,
                        "Clock");
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance,
                                const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3UInt64 counters[],
                                const fmi3UInt64 resolutions[])
{
    (void)counters;
    (void)resolutions;
    return no_variables(instance, "fmi3SetShiftFraction", valueReferences, nValueReferences,
                        "Clock");
}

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
    CosimInstance *inst = as_instance(instance);
    int need_update = 0;
    int terminate = 0;
    int nominals_changed = 0;
    int values_changed = 0;
    int next_defined = 0;
    double next_time = 0.0;
    CosimStatus status;

    if (inst == NULL) {
        return fmi3Error;
    }
    if (discreteStatesNeedUpdate == NULL || terminateSimulation == NULL
        || nominalsOfContinuousStatesChanged == NULL || valuesOfContinuousStatesChanged == NULL
        || nextEventTimeDefined == NULL || nextEventTime == NULL) {
        return status_of(cosim_log_error(inst, "fmi3UpdateDiscreteStates: output arguments "
                                         "must not be NULL"));
    }
    status = cosim_update_discrete_states(inst, "fmi3UpdateDiscreteStates", &need_update,
                                          &terminate, &nominals_changed, &values_changed,
                                          &next_defined, &next_time);
    if (status != COSIM_OK) {
        return status_of(status);
    }
    *discreteStatesNeedUpdate = need_update ? fmi3True : fmi3False;
    *terminateSimulation = terminate ? fmi3True : fmi3False;
    *nominalsOfContinuousStatesChanged = nominals_changed ? fmi3True : fmi3False;
    *valuesOfContinuousStatesChanged = values_changed ? fmi3True : fmi3False;
    *nextEventTimeDefined = next_defined ? fmi3True : fmi3False;
    *nextEventTime = next_time;
    return fmi3OK;
}

/* ---- Model Exchange ------------------------------------------------------------------- */

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance)
{
    return CORE(cosim_enter_continuous_time_mode(as_instance(instance),
                                                 "fmi3EnterContinuousTimeMode"));
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance,
                                       fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode,
                                       fmi3Boolean *terminateSimulation)
{
    int enter = 0;
    int terminate = 0;
    CosimStatus status;

    (void)noSetFMUStatePriorToCurrentPoint;
    if (instance == NULL) {
        return fmi3Error;
    }
    if (enterEventMode == NULL || terminateSimulation == NULL) {
        return status_of(cosim_log_error(as_instance(instance), "fmi3CompletedIntegratorStep: "
                                         "output arguments must not be NULL"));
    }
    status = cosim_completed_integrator_step(as_instance(instance),
                                             "fmi3CompletedIntegratorStep", &enter, &terminate);
    if (status == COSIM_OK) {
        *enterEventMode = enter ? fmi3True : fmi3False;
        *terminateSimulation = terminate ? fmi3True : fmi3False;
    }
    return status_of(status);
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time)
{
    return CORE(cosim_set_time(as_instance(instance), "fmi3SetTime", time));
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates)
{
    return CORE(cosim_set_continuous_states(as_instance(instance), "fmi3SetContinuousStates",
                                            continuousStates, nContinuousStates));
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates)
{
    return CORE(cosim_get_derivatives(as_instance(instance), "fmi3GetContinuousStateDerivatives",
                                      derivatives, nContinuousStates));
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[],
                                  size_t nEventIndicators)
{
    return CORE(cosim_get_event_indicators(as_instance(instance), "fmi3GetEventIndicators",
                                           eventIndicators, nEventIndicators));
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[],
                                   size_t nContinuousStates)
{
    return CORE(cosim_get_continuous_states(as_instance(instance), "fmi3GetContinuousStates",
                                            continuousStates, nContinuousStates));
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates)
{
    return CORE(cosim_get_nominals(as_instance(instance), "fmi3GetNominalsOfContinuousStates",
                                   nominals, nContinuousStates));
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators)
{
    if (instance == NULL) {
        return fmi3Error;
    }
    if (nEventIndicators == NULL) {
        return refuse(instance, "fmi3GetNumberOfEventIndicators: nEventIndicators is NULL");
    }
    *nEventIndicators = (size_t)model_n_indicators;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates)
{
    if (instance == NULL) {
        return fmi3Error;
    }
    if (nContinuousStates == NULL) {
        return refuse(instance, "fmi3GetNumberOfContinuousStates: nContinuousStates is NULL");
    }
    *nContinuousStates = (size_t)model_n_states;
    return fmi3OK;
}

/* ---- Co-Simulation -------------------------------------------------------------------- */

fmi3Status fmi3EnterStepMode(fmi3Instance instance)
{
    return CORE(cosim_enter_step_mode(as_instance(instance), "fmi3EnterStepMode"));
}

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
