/* fmu-qpid: a generic FMI 2.0 co-simulation layer over one model (qpid_fmu.h).
 *
 * It keeps the FMI 2.0 state machine, the variables by value reference with
 * their causality and Modelica min/max, the FMU state (get/set/serialize) and
 * the log; the model does the arithmetic. Every misuse is answered with
 * fmi2Error and a logged message, and leaves the instance as it was:
 *   - a call out of the order the standard allows;
 *   - an unknown value reference, or one of another type;
 *   - setting an output, or a parameter after fmi2ExitInitializationMode;
 *   - a parameter outside its min/max (the value in force stays);
 *   - a non-finite input (stored, so that no step runs on a stale value:
 *     fmi2DoStep fails until a finite value is set);
 *   - fmi2DoStep at a time other than the FMU's, or with a step that is not
 *     finite and >= 0;
 *   - a serialized state that is not one of this FMU's.
 */
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "qpid_fmu.h"

#define STATE_MAGIC 0x51504944u /* "QPID" */
#define SERIALIZED_SIZE (4 * sizeof(unsigned) + sizeof(FmuState))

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

static void reset_state(Instance *p) {
    int i;
    memset(&p->s, 0, sizeof p->s);
    for (i = 0; i < NR; i++) p->s.r[i] = REAL_START[i];
    for (i = 0; i < NB; i++) p->s.b[i] = BOOL_START[i];
    p->s.mode = MODE_INSTANTIATED;
}

static int in_range(int i, double v) { return v >= REAL_MIN[i] && v <= REAL_MAX[i]; }

static int settable(const Instance *p, int kind) {
    if (kind == KIND_INPUT) return 1;
    if (kind == KIND_PARAMETER) return p->s.mode == MODE_INSTANTIATED || p->s.mode == MODE_INIT;
    return 0;
}

static const char *const KIND_WORD[] = {"input", "output", "parameter", "calculated parameter",
                                        "constant"};

static fmi2Status check_parameters(Instance *p, const char *where) {
    int i;
    for (i = 0; i < NR; i++) {
        if (REAL_KIND[i] != KIND_PARAMETER) continue;
        if (!isfinite(p->s.r[i]) || !in_range(i, p->s.r[i])) {
            LOG(p, fmi2Error, "%s: parameter %s = %g; expected a finite value in [%g, %g]", where,
                REAL_NAME[i], p->s.r[i], REAL_MIN[i], REAL_MAX[i]);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

static fmi2Status update_outputs(Instance *p) {
    if (p->s.outputs_valid) return fmi2OK;
    if (model_outputs(p) != fmi2OK) return fmi2Error;
    p->s.outputs_valid = 1;
    return fmi2OK;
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
    if (p->s.mode != MODE_INIT) {
        LOG(p, fmi2Error, "fmi2ExitInitializationMode: not in initialization mode");
        return fmi2Error;
    }
    if (check_parameters(p, "fmi2ExitInitializationMode") != fmi2OK) return fmi2Error;
    if (model_initialize(p) != fmi2OK) return fmi2Error;
    p->s.mode = MODE_STEP;
    p->s.outputs_valid = 0;
    return fmi2OK;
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
    size_t i;
    CHECK_INSTANCE(c)
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        int k = vr[i] < NVR ? VR_REAL[vr[i]] : -1;
        if (k < 0) {
            LOG(p, fmi2Error, "fmi2GetReal: value reference %u is not a Real variable of this FMU",
                (unsigned)vr[i]);
            return fmi2Error;
        }
        if (REAL_KIND[k] == KIND_OUTPUT && update_outputs(p) != fmi2OK) return fmi2Error;
        value[i] = p->s.r[k];
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    size_t i;
    fmi2Status status = fmi2OK;
    CHECK_INSTANCE(c)
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        int k = vr[i] < NVR ? VR_REAL[vr[i]] : -1;
        if (k < 0) {
            LOG(p, fmi2Error, "fmi2SetReal: value reference %u is not a Real variable of this FMU",
                (unsigned)vr[i]);
            return fmi2Error;
        }
        if (!settable(p, REAL_KIND[k])) {
            LOG(p, fmi2Error, REAL_KIND[k] == KIND_PARAMETER
                ? "fmi2SetReal: parameter %s is fixed after fmi2ExitInitializationMode (the value "
                  "in force stays; fmi2Reset to change it)"
                : "fmi2SetReal: %s is an %s and cannot be set", REAL_NAME[k], KIND_WORD[REAL_KIND[k]]);
            return fmi2Error;
        }
        if (isfinite(value[i]) && !in_range(k, value[i])) {
            LOG(p, fmi2Error, "fmi2SetReal: %s = %g; expected a value in [%g, %g] (the value in "
                "force stays %g)", REAL_NAME[k], value[i], REAL_MIN[k], REAL_MAX[k], p->s.r[k]);
            status = fmi2Error;
            continue;
        }
        /* stored even if non-finite, so that no later step runs on a stale value */
        p->s.r[k] = value[i];
        p->s.outputs_valid = 0;
        if (!isfinite(value[i])) {
            LOG(p, fmi2Error, "fmi2SetReal: %s = %g is not finite; fmi2DoStep fails until it is",
                REAL_NAME[k], value[i]);
            status = fmi2Error;
        }
    }
    return status;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[]) {
    size_t i;
    CHECK_INSTANCE(c)
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        int k = vr[i] < NVR ? VR_BOOL[vr[i]] : -1;
        if (k < 0) {
            LOG(p, fmi2Error, "fmi2GetBoolean: value reference %u is not a Boolean variable of "
                "this FMU", (unsigned)vr[i]);
            return fmi2Error;
        }
        if (BOOL_KIND[k] == KIND_OUTPUT && update_outputs(p) != fmi2OK) return fmi2Error;
        value[i] = p->s.b[k] ? fmi2True : fmi2False;
    }
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    size_t i;
    CHECK_INSTANCE(c)
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        int k = vr[i] < NVR ? VR_BOOL[vr[i]] : -1;
        if (k < 0) {
            LOG(p, fmi2Error, "fmi2SetBoolean: value reference %u is not a Boolean variable of "
                "this FMU", (unsigned)vr[i]);
            return fmi2Error;
        }
        if (!settable(p, BOOL_KIND[k])) {
            LOG(p, fmi2Error, BOOL_KIND[k] == KIND_PARAMETER
                ? "fmi2SetBoolean: parameter %s is fixed after fmi2ExitInitializationMode (the "
                  "value in force stays; fmi2Reset to change it)"
                : "fmi2SetBoolean: %s is an %s and cannot be set", BOOL_NAME[k], KIND_WORD[BOOL_KIND[k]]);
            return fmi2Error;
        }
        p->s.b[k] = value[i] ? 1 : 0;
        p->s.outputs_valid = 0;
    }
    return fmi2OK;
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
NO_VARIABLES(fmi2GetString, fmi2String, )
NO_VARIABLES(fmi2SetInteger, fmi2Integer, const)
NO_VARIABLES(fmi2SetString, fmi2String, const)

/* ------------------------------------------------------------------ FMU state */

static int state_valid(const FmuState *st) {
    int i, ok = st->mode >= MODE_INSTANTIATED && st->mode <= MODE_TERMINATED
                && isfinite(st->time) && (st->outputs_valid == 0 || st->outputs_valid == 1);
    for (i = 0; ok && i < NR; i++)
        if (REAL_KIND[i] == KIND_PARAMETER) ok = isfinite(st->r[i]) && in_range(i, st->r[i]);
    for (i = 0; ok && i < NB; i++) ok = st->b[i] == 0 || st->b[i] == 1;
    return ok && model_state_valid(st);
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    CHECK_INSTANCE(c)
    if (!FMUstate) return fmi2Error;
    if (!*FMUstate) {
        *FMUstate = calloc(1, sizeof(FmuState));
        if (!*FMUstate) {
            LOG(p, fmi2Error, "fmi2GetFMUstate: out of memory");
            return fmi2Error;
        }
    }
    memcpy(*FMUstate, &p->s, sizeof(FmuState));
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    CHECK_INSTANCE(c)
    if (!FMUstate) {
        LOG(p, fmi2Error, "fmi2SetFMUstate: state is NULL");
        return fmi2Error;
    }
    memcpy(&p->s, FMUstate, sizeof(FmuState));
    return fmi2OK;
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
    unsigned head[4] = {STATE_MAGIC, NR, NB, (unsigned)sizeof(ModelState)};
    CHECK_INSTANCE(c)
    if (!FMUstate || !serializedState || size < SERIALIZED_SIZE) {
        LOG(p, fmi2Error, "fmi2SerializeFMUstate: need a state and %u bytes", (unsigned)SERIALIZED_SIZE);
        return fmi2Error;
    }
    memcpy(serializedState, head, sizeof head);
    memcpy(serializedState + sizeof head, FMUstate, sizeof(FmuState));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    unsigned head[4];
    FmuState st;
    CHECK_INSTANCE(c)
    if (!serializedState || !FMUstate || size != SERIALIZED_SIZE) {
        LOG(p, fmi2Error, "fmi2DeSerializeFMUstate: expected %u bytes", (unsigned)SERIALIZED_SIZE);
        return fmi2Error;
    }
    memcpy(head, serializedState, sizeof head);
    if (head[0] != STATE_MAGIC || head[1] != NR || head[2] != NB || head[3] != sizeof(ModelState)) {
        LOG(p, fmi2Error, "fmi2DeSerializeFMUstate: the bytes are not a state of this FMU");
        return fmi2Error;
    }
    memcpy(&st, serializedState + sizeof head, sizeof st);
    if (!state_valid(&st)) {
        LOG(p, fmi2Error, "fmi2DeSerializeFMUstate: the bytes hold no valid state of this FMU "
            "(a mode, time, state or parameter out of range)");
        return fmi2Error;
    }
    if (!*FMUstate) {
        *FMUstate = calloc(1, sizeof(FmuState));
        if (!*FMUstate) return fmi2Error;
    }
    memcpy(*FMUstate, &st, sizeof st);
    return fmi2OK;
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
    double t = currentCommunicationPoint, h = communicationStepSize;
    int i;
    CHECK_INSTANCE(c)
    (void)noSetFMUStatePriorToCurrentPoint;
    if (p->s.mode != MODE_STEP) {
        LOG(p, fmi2Error, "fmi2DoStep: call fmi2ExitInitializationMode first");
        return fmi2Error;
    }
    if (!(h >= 0) || !isfinite(h) || !isfinite(t)) {
        LOG(p, fmi2Error, "fmi2DoStep: step size %g at t = %g; expected a finite h >= 0", h, t);
        return fmi2Error;
    }
    if (fabs(t - p->s.time) > 1e-9 * fmax(1.0, fabs(p->s.time))) {
        LOG(p, fmi2Error, "fmi2DoStep at t = %.17g, but the FMU is at t = %.17g; the step is "
            "not taken (restore a saved FMU state to go back)", t, p->s.time);
        return fmi2Error;
    }
    for (i = 0; i < NR; i++) {
        if (REAL_KIND[i] == KIND_INPUT && !isfinite(p->s.r[i])) {
            LOG(p, fmi2Error, "fmi2DoStep at t = %g: input %s = %g is not finite; the step is not "
                "taken", t, REAL_NAME[i], p->s.r[i]);
            return fmi2Error;
        }
    }
    if (check_parameters(p, "fmi2DoStep") != fmi2OK) return fmi2Error;
    if (model_do_step(p, t, h) != fmi2OK) return fmi2Error;
    p->s.time = t + h;
    p->s.outputs_valid = 0;
    return fmi2OK;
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
