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

/* What fmi_layer.h, the part shared with FMI 3.0, needs to know of FMI 2.0. */
typedef fmi2Status FmiStatus;
typedef fmi2Boolean FmiBoolean;
typedef fmi2Byte FmiByte;
#define FMI_FN(Name) fmi2##Name
#define FMI_STATE_FN(Verb, Rest) fmi2##Verb##FMUstate##Rest
#define FMI_DESERIALIZE_FN fmi2DeSerializeFMUstate
#include "fmi_layer.h"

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

void fmi2FreeInstance(fmi2Component instance)
{
    CosimInstance *inst = as_instance(instance);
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

fmi2Status fmi2SetDebugLogging(fmi2Component instance, fmi2Boolean loggingOn,
                               size_t nCategories, const fmi2String categories[])
{
    return CORE(cosim_set_debug_logging(as_instance(instance), "fmi2SetDebugLogging",
                                        loggingOn, nCategories, categories));
}

fmi2Status fmi2SetupExperiment(fmi2Component instance, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    CosimInstance *inst = as_instance(instance);

    if (inst == NULL) {
        return fmi2Error;
    }
    if (!cosim_allowed(inst, "fmi2SetupExperiment", COSIM_STATE_INSTANTIATED)) {
        return fmi2Error;
    }
    return status_of(cosim_setup_experiment(inst, "fmi2SetupExperiment", toleranceDefined,
                                            tolerance, startTime, stopTimeDefined, stopTime));
}

FMI_FORWARD(EnterInitializationMode, cosim_enter_initialization_mode)

/* ---- getters and setters ------------------------------------------------------------ */

fmi2Status fmi2GetReal(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[])
{
    return CORE(cosim_get_real(as_instance(instance), "fmi2GetReal", vr, nvr, value));
}

fmi2Status fmi2GetInteger(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[])
{
    return CORE(cosim_get_integer(as_instance(instance), "fmi2GetInteger", vr, nvr, value));
}

fmi2Status fmi2SetReal(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[])
{
    return CORE(cosim_set_real(as_instance(instance), "fmi2SetReal", vr, nvr, value));
}

fmi2Status fmi2SetInteger(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[])
{
    CosimInstance *inst = as_instance(instance);

    if (inst == NULL) {
        return fmi2Error;
    }
    if (cosim_null_array(inst, "fmi2SetInteger", "value[]", value, nvr)) {
        return fmi2Error;
    }
    return status_of(cosim_set_integer(inst, "fmi2SetInteger", vr, nvr));
}

/* fmi2Get<T> and fmi2Set<T> (IO = Get or Set, QUALIFIER empty or const) of a type this FMU
 * has no variables of: only empty calls succeed. */
#define NO_VARIABLES(IO, T, QUALIFIER)                                                        \
    fmi2Status fmi2##IO##T(fmi2Component instance, const fmi2ValueReference vr[], size_t nvr, \
                           QUALIFIER fmi2##T value[])                                         \
    {                                                                                         \
        (void)value;                                                                          \
        return CORE(cosim_no_variables_of_type(as_instance(instance), "fmi2" #IO #T, vr, nvr, \
                                               #T));                                          \
    }

NO_VARIABLES(Get, Boolean, )
NO_VARIABLES(Get, String, )
NO_VARIABLES(Set, Boolean, const)
NO_VARIABLES(Set, String, const)

/* ---- derivatives ---------------------------------------------------------------------- */

fmi2Status fmi2GetDirectionalDerivative(fmi2Component instance,
                                        const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[])
{
    return CORE(cosim_directional_derivative(as_instance(instance),
                                             "fmi2GetDirectionalDerivative", vUnknown_ref,
                                             nUnknown, vKnown_ref, nKnown, dvKnown, dvUnknown));
}

/* ---- Model Exchange ------------------------------------------------------------------- */

fmi2Status fmi2NewDiscreteStates(fmi2Component instance, fmi2EventInfo *fmi2eventInfo)
{
    fmi2EventInfo *info = fmi2eventInfo;

    if (instance == NULL) {
        return fmi2Error;
    }
    if (info == NULL) {
        return status_of(cosim_log_error(as_instance(instance),
                                         "fmi2NewDiscreteStates: eventInfo is NULL"));
    }
    return update_discrete_states(instance, "fmi2NewDiscreteStates",
                                  &info->newDiscreteStatesNeeded, &info->terminateSimulation,
                                  &info->nominalsOfContinuousStatesChanged,
                                  &info->valuesOfContinuousStatesChanged,
                                  &info->nextEventTimeDefined, &info->nextEventTime);
}

FMI_FORWARD_VECTOR(GetDerivatives, cosim_get_derivatives, )

/* ---- Co-Simulation -------------------------------------------------------------------- */

/* The fmi2SetRealInputDerivatives / fmi2GetRealOutputDerivatives this FMU does not
 * provide: an empty call succeeds, any other is refused with `message`. */
static fmi2Status no_derivatives(fmi2Component instance, size_t nvr, const char *message)
{
    if (instance == NULL) {
        return fmi2Error;
    }
    return nvr == 0 ? fmi2OK : refuse(instance, message);
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component instance, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[])
{
    (void)vr;
    (void)order;
    (void)value;
    return no_derivatives(instance, nvr, "fmi2SetRealInputDerivatives: this FMU cannot "
                                         "interpolate inputs (canInterpolateInputs=false)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component instance, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[])
{
    (void)vr;
    (void)order;
    (void)value;
    return no_derivatives(instance, nvr, "fmi2GetRealOutputDerivatives: this FMU provides "
                                         "no output derivatives (maxOutputDerivativeOrder=0)");
}

fmi2Status fmi2DoStep(fmi2Component instance, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    (void)noSetFMUStatePriorToCurrentPoint;
    return CORE(cosim_do_step(as_instance(instance), "fmi2DoStep", currentCommunicationPoint,
                              communicationStepSize));
}

fmi2Status fmi2CancelStep(fmi2Component instance)
{
    return refuse(instance, "fmi2CancelStep: doStep always completes synchronously "
                            "(canRunAsynchronuously=false)");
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

/* fmi2Get<Kind>Status(c, s, value) of value type T: answers ANSWER to the status kind
 * PROVIDED (-1: to none). */
#define STATUS_QUERY(Kind, T, PROVIDED, ANSWER)                                              \
    fmi2Status fmi2Get##Kind##Status(fmi2Component c, const fmi2StatusKind s, T *value)      \
    {                                                                                        \
        fmi2Status status;                                                                   \
                                                                                             \
        if (status_query(c, "fmi2Get" #Kind "Status", s, PROVIDED, value, &status)) {        \
            *value = ANSWER;                                                                 \
        }                                                                                    \
        return status;                                                                       \
    }

STATUS_QUERY(, fmi2Status, fmi2DoStepStatus, fmi2OK)
STATUS_QUERY(Real, fmi2Real, fmi2LastSuccessfulTime, as_instance(c)->time)
STATUS_QUERY(Integer, fmi2Integer, -1, 0)
STATUS_QUERY(Boolean, fmi2Boolean, fmi2Terminated, fmi2False)
STATUS_QUERY(String, fmi2String, -1, NULL)
