/* fmu-qpid: a generic FMI 3.0 co-simulation layer over one model (qpid_fmu.h),
 * the FMI 3.0 face of what fmi2_cs.c is for FMI 2.0, over the same core
 * (fmu_core.h): variables by value reference (Float64, Boolean and String) with
 * their causality and min/max (or accepted values), FMU state get/set/serialize, every misuse answered
 * with fmi3Error and a logged message, the instance left as it was.
 *
 * Co-simulation only, without event mode: fmi3InstantiateCoSimulation with
 * eventModeUsed = false; Instantiated -> fmi3EnterInitializationMode (which
 * sets the start time) -> fmi3ExitInitializationMode -> step mode, where
 * fmi3DoStep advances; fmi3Terminate, fmi3Reset. Model exchange, scheduled
 * execution, clocks, event and configuration modes and derivatives are
 * refused with fmi3Error. Compiled with -DQPID_FMI3 (qpid_fmu.h then takes the
 * FMI 2.0 types only: the model speaks fmi2Status, whose values are
 * fmi3Status's).
 */
#include <stdarg.h>
#include <stdio.h>

#include "fmu_core.h"
#include "fmi3Functions.h"

typedef char fmi3_status_values_agree[(int)fmi2OK == (int)fmi3OK && (int)fmi2Warning == (int)fmi3Warning
                                      && (int)fmi2Discard == (int)fmi3Discard
                                      && (int)fmi2Error == (int)fmi3Error
                                      && (int)fmi2Fatal == (int)fmi3Fatal ? 1 : -1];

/* an FMI 3.0 instance: the core's Instance first, then this layer's logger */
typedef struct {
    Instance base;
    fmi3LogMessageCallback log_message;
    fmi3InstanceEnvironment environment;
} Instance3;

void fmu_log(const Instance *p, fmi2Status status, const char *fmt, ...) {
    const Instance3 *q = (const Instance3 *)p;
    char msg[768];
    va_list ap;
    if (!q->log_message || (status < fmi2Error && !p->logging_on)) return;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    q->log_message(q->environment, (fmi3Status)status,
                   status >= fmi2Error ? "logStatusError" : "logAll", msg);
}

#define CHECK_INSTANCE(c) \
    if (!(c)) return fmi3Error; \
    Instance *p = (Instance *)(c);

#define REFUSE(fname, ...) \
    do { LOG(p, fmi2Error, fname ": " __VA_ARGS__); return fmi3Error; } while (0)

/* ------------------------------------------------------------------ common */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    CHECK_INSTANCE(instance)
    (void)nCategories; (void)categories;
    p->logging_on = loggingOn ? 1 : 0;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateModelExchange: this FMU supports co-simulation only");
    (void)instanceName;
    return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible,
                                         fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    Instance3 probe, *q;
    const char *name = instanceName && *instanceName ? instanceName : INSTANCE_NAME;
    (void)resourcePath; (void)visible; (void)earlyReturnAllowed;
    (void)requiredIntermediateVariables; (void)nRequiredIntermediateVariables;
    (void)intermediateUpdate;
    memset(&probe, 0, sizeof probe);
    probe.log_message = logMessage;
    probe.environment = instanceEnvironment;
    probe.base.logging_on = 1;
    probe.base.name = (char *)name;
    if (eventModeUsed) {
        LOG(&probe.base, fmi2Error, "fmi3InstantiateCoSimulation: this FMU has no event mode "
            "(eventModeUsed must be false)");
        return NULL;
    }
    if (!instantiationToken || strcmp(instantiationToken, GUID) != 0) {
        LOG(&probe.base, fmi2Error, "fmi3InstantiateCoSimulation: instantiation token %s does "
            "not match this binary's %s", instantiationToken ? instantiationToken : "(null)", GUID);
        return NULL;
    }
    q = (Instance3 *)calloc(1, sizeof(Instance3));
    if (!q) return NULL;
    q->log_message = logMessage;
    q->environment = instanceEnvironment;
    q->base.logging_on = loggingOn ? 1 : 0;
    q->base.name = (char *)malloc(strlen(name) + 1);
    if (!q->base.name) { free(q); return NULL; }
    strcpy(q->base.name, name);
    reset_state(&q->base);
    return (fmi3Instance)q;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName,
                                               fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible,
                                               fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible;
    (void)loggingOn; (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                   "fmi3InstantiateScheduledExecution: this FMU supports co-simulation only");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    Instance3 *q = (Instance3 *)instance;
    if (!q) return;
    free(q->base.name);
    free(q);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    CHECK_INSTANCE(instance)
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (p->s.mode != MODE_INSTANTIATED)
        REFUSE("fmi3EnterInitializationMode", "not in the instantiated state");
    if (!isfinite(startTime))
        REFUSE("fmi3EnterInitializationMode", "startTime = %g is not finite", startTime);
    p->s.time = startTime;
    p->s.mode = MODE_INIT;
    return fmi3OK;
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    CHECK_INSTANCE(instance)
    return (fmi3Status)exit_initialization(p, "fmi3ExitInitializationMode");
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    CHECK_INSTANCE(instance)
    REFUSE("fmi3EnterEventMode", "this FMU has no event mode");
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    CHECK_INSTANCE(instance)
    p->s.mode = MODE_TERMINATED;
    return fmi3OK;
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    CHECK_INSTANCE(instance)
    reset_state(p);
    return fmi3OK;
}

/* ------------------------------------------------------------------ variables */

/* the independent variable ``time`` has the value reference after the others (NVR) */
#define VR_TIME NVR

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Float64 values[], size_t nValues) {
    size_t i;
    CHECK_INSTANCE(instance)
    if (nValues != nValueReferences)
        REFUSE("fmi3GetFloat64", "%u values for %u value references (this FMU has scalars only)",
               (unsigned)nValues, (unsigned)nValueReferences);
    if (nValueReferences > 0 && (!valueReferences || !values)) return fmi3Error;
    for (i = 0; i < nValueReferences; i++) {
        if (valueReferences[i] == VR_TIME) {
            values[i] = p->s.time;
        } else if (get_reals(p, "fmi3GetFloat64", "Float64", &valueReferences[i], 1,
                             &values[i]) != fmi2OK) {
            return fmi3Error;
        }
    }
    return fmi3OK;
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Float64 values[], size_t nValues) {
    CHECK_INSTANCE(instance)
    if (nValues != nValueReferences)
        REFUSE("fmi3SetFloat64", "%u values for %u value references (this FMU has scalars only)",
               (unsigned)nValues, (unsigned)nValueReferences);
    for (size_t i = 0; i < nValueReferences && valueReferences; i++)
        if (valueReferences[i] == VR_TIME)
            REFUSE("fmi3SetFloat64", "time is the independent variable and cannot be set");
    return (fmi3Status)set_reals(p, "fmi3SetFloat64", "Float64", valueReferences,
                                 nValueReferences, values);
}

fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, fmi3Boolean values[], size_t nValues) {
    int v[NVR > 0 ? NVR : 1];
    size_t i;
    fmi2Status status;
    CHECK_INSTANCE(instance)
    if (nValues != nValueReferences || nValueReferences > NVR)
        REFUSE("fmi3GetBoolean", "%u values for %u value references (this FMU has %u variables, "
               "scalars only)", (unsigned)nValues, (unsigned)nValueReferences, (unsigned)NVR);
    if (nValueReferences > 0 && !values) return fmi3Error;
    status = get_bools(p, "fmi3GetBoolean", valueReferences, nValueReferences, v);
    if (status == fmi2OK)
        for (i = 0; i < nValueReferences; i++) values[i] = v[i] != 0;
    return (fmi3Status)status;
}

fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                          size_t nValueReferences, const fmi3Boolean values[], size_t nValues) {
    int v[NVR > 0 ? NVR : 1];
    size_t i;
    CHECK_INSTANCE(instance)
    if (nValues != nValueReferences || nValueReferences > NVR)
        REFUSE("fmi3SetBoolean", "%u values for %u value references (this FMU has %u variables, "
               "scalars only)", (unsigned)nValues, (unsigned)nValueReferences, (unsigned)NVR);
    if (nValueReferences > 0 && !values) return fmi3Error;
    for (i = 0; i < nValueReferences; i++) v[i] = values[i] ? 1 : 0;
    return (fmi3Status)set_bools(p, "fmi3SetBoolean", valueReferences, nValueReferences, v);
}

/* the types this FMU has no variables of */
#define NO_VARIABLES(fname, type, qual)                                                          \
    fmi3Status fname(fmi3Instance instance, const fmi3ValueReference valueReferences[],         \
                     size_t nValueReferences, qual type values[], size_t nValues) {             \
        CHECK_INSTANCE(instance)                                                                 \
        (void)valueReferences; (void)values; (void)nValues;                                      \
        if (nValueReferences == 0) return fmi3OK;                                                \
        REFUSE(#fname, "this FMU has no variables of this type");                               \
    }

NO_VARIABLES(fmi3GetFloat32, fmi3Float32, )
NO_VARIABLES(fmi3GetInt8, fmi3Int8, )
NO_VARIABLES(fmi3GetUInt8, fmi3UInt8, )
NO_VARIABLES(fmi3GetInt16, fmi3Int16, )
NO_VARIABLES(fmi3GetUInt16, fmi3UInt16, )
NO_VARIABLES(fmi3GetInt32, fmi3Int32, )
NO_VARIABLES(fmi3GetUInt32, fmi3UInt32, )
NO_VARIABLES(fmi3GetInt64, fmi3Int64, )
NO_VARIABLES(fmi3GetUInt64, fmi3UInt64, )
NO_VARIABLES(fmi3SetFloat32, fmi3Float32, const)
NO_VARIABLES(fmi3SetInt8, fmi3Int8, const)
NO_VARIABLES(fmi3SetUInt8, fmi3UInt8, const)
NO_VARIABLES(fmi3SetInt16, fmi3Int16, const)
NO_VARIABLES(fmi3SetUInt16, fmi3UInt16, const)
NO_VARIABLES(fmi3SetInt32, fmi3Int32, const)
NO_VARIABLES(fmi3SetUInt32, fmi3UInt32, const)
NO_VARIABLES(fmi3SetInt64, fmi3Int64, const)
NO_VARIABLES(fmi3SetUInt64, fmi3UInt64, const)

/* (fmi3String is a const char *: the value is copied in, the getter's points to a constant) */
fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, fmi3String values[], size_t nValues) {
    CHECK_INSTANCE(instance)
    if (nValues != nValueReferences)
        REFUSE("fmi3GetString", "%u values for %u value references (this FMU has scalars only)",
               (unsigned)nValues, (unsigned)nValueReferences);
    return (fmi3Status)get_strings(p, "fmi3GetString", valueReferences, nValueReferences, values);
}

fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, const fmi3String values[], size_t nValues) {
    CHECK_INSTANCE(instance)
    if (nValues != nValueReferences)
        REFUSE("fmi3SetString", "%u values for %u value references (this FMU has scalars only)",
               (unsigned)nValues, (unsigned)nValueReferences);
    return (fmi3Status)set_strings(p, "fmi3SetString", valueReferences, nValueReferences, values);
}

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, size_t valueSizes[], fmi3Binary values[],
                         size_t nValues) {
    CHECK_INSTANCE(instance)
    (void)valueReferences; (void)valueSizes; (void)values; (void)nValues;
    if (nValueReferences == 0) return fmi3OK;
    REFUSE("fmi3GetBinary", "this FMU has no variables of this type");
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                         size_t nValueReferences, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues) {
    CHECK_INSTANCE(instance)
    (void)valueReferences; (void)valueSizes; (void)values; (void)nValues;
    if (nValueReferences == 0) return fmi3OK;
    REFUSE("fmi3SetBinary", "this FMU has no variables of this type");
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, fmi3Clock values[]) {
    CHECK_INSTANCE(instance)
    (void)valueReferences; (void)values;
    if (nValueReferences == 0) return fmi3OK;
    REFUSE("fmi3GetClock", "this FMU has no clocks");
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                        size_t nValueReferences, const fmi3Clock values[]) {
    CHECK_INSTANCE(instance)
    (void)valueReferences; (void)values;
    if (nValueReferences == 0) return fmi3OK;
    REFUSE("fmi3SetClock", "this FMU has no clocks");
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance,
                                               fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    CHECK_INSTANCE(instance)
    (void)valueReference; (void)nDependencies;
    REFUSE("fmi3GetNumberOfVariableDependencies", "not provided (the model description lists "
           "the dependencies)");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[],
                                       fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies) {
    CHECK_INSTANCE(instance)
    (void)dependent; (void)elementIndicesOfDependent; (void)independents;
    (void)elementIndicesOfIndependents; (void)dependencyKinds; (void)nDependencies;
    REFUSE("fmi3GetVariableDependencies", "not provided (the model description lists the "
           "dependencies)");
}

/* ------------------------------------------------------------------ FMU state */

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    CHECK_INSTANCE(instance)
    return (fmi3Status)get_state(p, "fmi3GetFMUState", FMUState);
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    CHECK_INSTANCE(instance)
    return (fmi3Status)set_state(p, "fmi3SetFMUState", FMUState);
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    CHECK_INSTANCE(instance)
    (void)p;
    if (FMUState) { free(*FMUState); *FMUState = NULL; }
    return fmi3OK;
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    CHECK_INSTANCE(instance)
    (void)p; (void)FMUState;
    if (!size) return fmi3Error;
    *size = SERIALIZED_SIZE;
    return fmi3OK;
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState,
                                 fmi3Byte serializedState[], size_t size) {
    CHECK_INSTANCE(instance)
    return (fmi3Status)serialize_state(p, "fmi3SerializeFMUState", FMUState, serializedState, size);
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[],
                                   size_t size, fmi3FMUState *FMUState) {
    CHECK_INSTANCE(instance)
    return (fmi3Status)deserialize_state(p, "fmi3DeserializeFMUState", serializedState, size,
                                         FMUState);
}

/* ------------------------------------------------------------------ not provided */

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                        size_t nUnknowns, const fmi3ValueReference knowns[],
                                        size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                        fmi3Float64 sensitivity[], size_t nSensitivity) {
    CHECK_INSTANCE(instance)
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;
    (void)sensitivity; (void)nSensitivity;
    REFUSE("fmi3GetDirectionalDerivative", "not provided");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                    size_t nUnknowns, const fmi3ValueReference knowns[],
                                    size_t nKnowns, const fmi3Float64 seed[], size_t nSeed,
                                    fmi3Float64 sensitivity[], size_t nSensitivity) {
    CHECK_INSTANCE(instance)
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;
    (void)sensitivity; (void)nSensitivity;
    REFUSE("fmi3GetAdjointDerivative", "not provided");
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    CHECK_INSTANCE(instance)
    REFUSE("fmi3EnterConfigurationMode", "this FMU has no structural parameters");
}

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    CHECK_INSTANCE(instance)
    REFUSE("fmi3ExitConfigurationMode", "this FMU has no structural parameters");
}

#define NO_CLOCKS(fname, ...)                                                                     \
    fmi3Status fname(fmi3Instance instance, const fmi3ValueReference valueReferences[],          \
                     size_t nValueReferences, __VA_ARGS__) {                                       \
        CHECK_INSTANCE(instance)                                                                  \
        (void)valueReferences;                                                                    \
        if (nValueReferences == 0) return fmi3OK;                                                 \
        REFUSE(#fname, "this FMU has no clocks");                                                \
    }

NO_CLOCKS(fmi3GetIntervalDecimal, fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[])
NO_CLOCKS(fmi3GetIntervalFraction, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
          fmi3IntervalQualifier qualifiers[])
NO_CLOCKS(fmi3GetShiftDecimal, fmi3Float64 shifts[])
NO_CLOCKS(fmi3GetShiftFraction, fmi3UInt64 counters[], fmi3UInt64 resolutions[])
NO_CLOCKS(fmi3SetIntervalDecimal, const fmi3Float64 intervals[])
NO_CLOCKS(fmi3SetIntervalFraction, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
NO_CLOCKS(fmi3SetShiftDecimal, const fmi3Float64 shifts[])
NO_CLOCKS(fmi3SetShiftFraction, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    CHECK_INSTANCE(instance)
    REFUSE("fmi3EvaluateDiscreteStates", "this FMU has no event mode");
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime) {
    CHECK_INSTANCE(instance)
    (void)discreteStatesNeedUpdate; (void)terminateSimulation;
    (void)nominalsOfContinuousStatesChanged; (void)valuesOfContinuousStatesChanged;
    (void)nextEventTimeDefined; (void)nextEventTime;
    REFUSE("fmi3UpdateDiscreteStates", "this FMU has no event mode");
}

/* model exchange */
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    CHECK_INSTANCE(instance)
    REFUSE("fmi3EnterContinuousTimeMode", "this FMU supports co-simulation only");
}

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance,
                                       fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode,
                                       fmi3Boolean *terminateSimulation) {
    CHECK_INSTANCE(instance)
    (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation;
    REFUSE("fmi3CompletedIntegratorStep", "this FMU supports co-simulation only");
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    CHECK_INSTANCE(instance)
    (void)time;
    REFUSE("fmi3SetTime", "this FMU supports co-simulation only");
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    CHECK_INSTANCE(instance)
    (void)continuousStates; (void)nContinuousStates;
    REFUSE("fmi3SetContinuousStates", "this FMU supports co-simulation only");
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
    CHECK_INSTANCE(instance)
    (void)derivatives; (void)nContinuousStates;
    REFUSE("fmi3GetContinuousStateDerivatives", "this FMU supports co-simulation only");
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[],
                                  size_t nEventIndicators) {
    CHECK_INSTANCE(instance)
    (void)eventIndicators; (void)nEventIndicators;
    REFUSE("fmi3GetEventIndicators", "this FMU supports co-simulation only");
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    CHECK_INSTANCE(instance)
    (void)continuousStates; (void)nContinuousStates;
    REFUSE("fmi3GetContinuousStates", "this FMU supports co-simulation only");
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates) {
    CHECK_INSTANCE(instance)
    (void)nominals; (void)nContinuousStates;
    REFUSE("fmi3GetNominalsOfContinuousStates", "this FMU supports co-simulation only");
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    CHECK_INSTANCE(instance)
    (void)p;
    if (!nEventIndicators) return fmi3Error;
    *nEventIndicators = 0;
    return fmi3OK;
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    CHECK_INSTANCE(instance)
    (void)p;
    if (!nContinuousStates) return fmi3Error;
    *nContinuousStates = 0;
    return fmi3OK;
}

/* ------------------------------------------------------------------ co-simulation */

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    CHECK_INSTANCE(instance)
    REFUSE("fmi3EnterStepMode", "this FMU has no event mode: it is in step mode after "
           "fmi3ExitInitializationMode");
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                    size_t nValueReferences, const fmi3Int32 orders[],
                                    fmi3Float64 values[], size_t nValues) {
    CHECK_INSTANCE(instance)
    (void)valueReferences; (void)orders; (void)values; (void)nValues;
    if (nValueReferences == 0) return fmi3OK;
    REFUSE("fmi3GetOutputDerivatives", "not provided (maxOutputDerivativeOrder = 0)");
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize,
                      fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    fmi2Status status;
    CHECK_INSTANCE(instance)
    (void)noSetFMUStatePriorToCurrentPoint;
    status = do_step(p, "fmi3DoStep", currentCommunicationPoint, communicationStepSize);
    if (eventHandlingNeeded) *eventHandlingNeeded = false;
    if (terminateSimulation) *terminateSimulation = false;
    if (earlyReturn) *earlyReturn = false;
    if (lastSuccessfulTime) *lastSuccessfulTime = p->s.time;
    return (fmi3Status)status;
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    CHECK_INSTANCE(instance)
    (void)clockReference; (void)activationTime;
    REFUSE("fmi3ActivateModelPartition", "this FMU supports co-simulation only");
}
