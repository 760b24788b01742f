/* fmu-qpid: a generic FMI 2.0 co-simulation layer over one model (qpid_fmu.h).
 *
 * It keeps the FMI 2.0 state machine, the variables by value reference with
 * their causality and Modelica min/max, the FMU state (get/set/serialize) and
 * the log; the model does the arithmetic. Every misuse is answered with
 * fmi2Error and a logged message, and leaves the instance as it was:
 *   - a call out of the order the standard allows;
 *   - an unknown value reference, or one of another type;
 *   - setting an output, or a parameter after fmi2ExitInitializationMode;
 *   - a parameter outside its min/max, or a String that is not one of its
 *     accepted values (the value in force stays);
 *   - a non-finite input (stored, so that no step runs on a stale value:
 *     fmi2DoStep fails until a finite value is set);
 *   - fmi2DoStep at a time other than the FMU's, or with a step that is not
 *     finite and >= 0;
 *   - a serialized state that is not one of this FMU's.
 */
#include <stdarg.h>
#include <stdio.h>

#include "fmu_core.h"

void fmu_log(const Instance *p, fmi2Status status, const char *fmt, ...) {
    char msg[768], esc[1536];
    size_t i, j = 0;
    va_list ap;
    if (!p->logger || (status < fmi2Error && !p->logging_on)) return;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    /* the logger's message is a printf format: escape '%' */
    for (i = 0; msg[i] && j + 2 < sizeof esc; i++) {
        if (msg[i] == '%') esc[j++] = '%';
        esc[j++] = msg[i];
    }
    esc[j] = '\0';
    p->logger(p->env, p->name ? p->name : INSTANCE_NAME, status,
              status >= fmi2Error ? "logStatusError" : "logAll", esc);
}

#define CHECK_INSTANCE(c) \
    if (!(c)) return fmi2Error; \
    Instance *p = (Instance *)(c);

/* ------------------------------------------------------------------ common */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    CHECK_INSTANCE(c)
    (void)nCategories; (void)categories;
    p->logging_on = loggingOn ? 1 : 0;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    Instance probe, *p;
    (void)fmuResourceLocation; (void)visible;
    memset(&probe, 0, sizeof probe);
    probe.logger = functions ? functions->logger : NULL;
    probe.env = functions ? functions->componentEnvironment : NULL;
    probe.name = (char *)(instanceName && *instanceName ? instanceName : INSTANCE_NAME);
    probe.logging_on = 1;
    if (fmuType != fmi2CoSimulation) {
        LOG(&probe, fmi2Error, "fmi2Instantiate: this FMU supports co-simulation only");
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, GUID) != 0) {
        LOG(&probe, fmi2Error, "fmi2Instantiate: GUID %s does not match this binary's %s",
            fmuGUID ? fmuGUID : "(null)", GUID);
        return NULL;
    }
    p = (Instance *)calloc(1, sizeof(Instance));
    if (!p) return NULL;
    p->logger = probe.logger;
    p->env = probe.env;
    p->logging_on = loggingOn ? 1 : 0;
    p->name = (char *)malloc(strlen(probe.name) + 1);
    if (!p->name) { free(p); return NULL; }
    strcpy(p->name, probe.name);
    reset_state(p);
    return (fmi2Component)p;
}

void fmi2FreeInstance(fmi2Component c) {
    Instance *p = (Instance *)c;
    if (!p) return;
    free(p->name);
    free(p);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    CHECK_INSTANCE(c)
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (p->s.mode != MODE_INSTANTIATED) {
        LOG(p, fmi2Error, "fmi2SetupExperiment: only allowed right after fmi2Instantiate or fmi2Reset");
        return fmi2Error;
    }
    if (!isfinite(startTime)) {
        LOG(p, fmi2Error, "fmi2SetupExperiment: startTime = %g is not finite", startTime);
        return fmi2Error;
    }
    p->s.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    CHECK_INSTANCE(c)
    if (p->s.mode != MODE_INSTANTIATED) {
        LOG(p, fmi2Error, "fmi2EnterInitializationMode: not in the instantiated state");
        return fmi2Error;
    }
    p->s.mode = MODE_INIT;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    CHECK_INSTANCE(c)
    return exit_initialization(p, "fmi2ExitInitializationMode");
}

fmi2Status fmi2Terminate(fmi2Component c) {
    CHECK_INSTANCE(c)
    p->s.mode = MODE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    CHECK_INSTANCE(c)
    reset_state(p);
    return fmi2OK;
}

/* ------------------------------------------------------------------ variables */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    CHECK_INSTANCE(c)
    return get_reals(p, "fmi2GetReal", "Real", vr, nvr, value);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    CHECK_INSTANCE(c)
    return set_reals(p, "fmi2SetReal", "Real", vr, nvr, value);
}

/* (fmi2Boolean is an int: the core's Booleans as they are) */
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[]) {
    CHECK_INSTANCE(c)
    return get_bools(p, "fmi2GetBoolean", vr, nvr, value);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    CHECK_INSTANCE(c)
    return set_bools(p, "fmi2SetBoolean", vr, nvr, value);
}

#define NO_VARIABLES(fname, type, qual)                                                       \
    fmi2Status fname(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, qual type value[]) { \
        CHECK_INSTANCE(c)                                                                     \
        (void)vr; (void)value;                                                                \
        if (nvr == 0) return fmi2OK;                                                          \
        LOG(p, fmi2Error, #fname ": this FMU has no variables of this type");                 \
        return fmi2Error;                                                                     \
    }

NO_VARIABLES(fmi2GetInteger, fmi2Integer, )
NO_VARIABLES(fmi2SetInteger, fmi2Integer, const)

/* (fmi2String is a const char *: the value is copied in, the getter's points to a constant) */
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
    CHECK_INSTANCE(c)
    return get_strings(p, "fmi2GetString", vr, nvr, value);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    CHECK_INSTANCE(c)
    return set_strings(p, "fmi2SetString", vr, nvr, value);
}

/* ------------------------------------------------------------------ FMU state */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    CHECK_INSTANCE(c)
    return get_state(p, "fmi2GetFMUstate", FMUstate);
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    CHECK_INSTANCE(c)
    return set_state(p, "fmi2SetFMUstate", FMUstate);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    CHECK_INSTANCE(c)
    (void)p;
    if (FMUstate) { free(*FMUstate); *FMUstate = NULL; }
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    CHECK_INSTANCE(c)
    (void)p; (void)FMUstate;
    if (!size) return fmi2Error;
    *size = SERIALIZED_SIZE;
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size) {
    CHECK_INSTANCE(c)
    return serialize_state(p, "fmi2SerializeFMUstate", FMUstate, (unsigned char *)serializedState,
                           size);
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    CHECK_INSTANCE(c)
    return deserialize_state(p, "fmi2DeSerializeFMUstate", (const unsigned char *)serializedState,
                             size, FMUstate);
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                        size_t nKnown, const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    CHECK_INSTANCE(c)
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    LOG(p, fmi2Error, "fmi2GetDirectionalDerivative is not provided");
    return fmi2Error;
}

/* ------------------------------------------------------------------ co-simulation */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    CHECK_INSTANCE(c)
    (void)vr; (void)order; (void)value;
    if (nvr == 0) return fmi2OK;
    LOG(p, fmi2Error, "fmi2SetRealInputDerivatives: inputs are held constant (canInterpolateInputs=false)");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    CHECK_INSTANCE(c)
    (void)vr; (void)order; (void)value;
    if (nvr == 0) return fmi2OK;
    LOG(p, fmi2Error, "fmi2GetRealOutputDerivatives: not provided (maxOutputDerivativeOrder=0)");
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    CHECK_INSTANCE(c)
    (void)noSetFMUStatePriorToCurrentPoint;
    return do_step(p, "fmi2DoStep", currentCommunicationPoint, communicationStepSize);
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    CHECK_INSTANCE(c)
    LOG(p, fmi2Error, "fmi2CancelStep: fmi2DoStep always completes synchronously");
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    CHECK_INSTANCE(c)
    (void)p; (void)s; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    CHECK_INSTANCE(c)
    if (s == fmi2LastSuccessfulTime && value) {
        *value = p->s.time;
        return fmi2OK;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    CHECK_INSTANCE(c)
    (void)p; (void)s; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    CHECK_INSTANCE(c)
    (void)p;
    if (s == fmi2Terminated && value) {
        *value = fmi2False;
        return fmi2OK;
    }
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    CHECK_INSTANCE(c)
    (void)p; (void)s; (void)value;
    return fmi2Discard;
}
