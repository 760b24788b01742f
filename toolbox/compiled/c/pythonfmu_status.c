/* fmu-qpid: the FMI 2.0 binary of the Python controller FMU, around PythonFMU's.
 *
 * PythonFMU 0.7 (its binary, renamed to QPID_pythonfmu.so beside this one) returns
 * fmi2OK from every call whose Python method returns, fmi2Discard from a doStep that
 * returns False and fmi2Fatal (the instance destroyed) from a Python exception: it has
 * no way for the Python side to answer fmi2Error. The Python slave
 * (fmu_qpid/fmu/pythonfmu_slave.py) logs every refusal with the status it means; this
 * layer forwards each call and returns the worse of PythonFMU's status and the worst
 * status logged during the call, so a refused call answers fmi2Error with its log line,
 * as the C FMUs' (fmi2_cs.c) do.
 *
 * To see every log line PythonFMU's own logger must be on: it is, always; this layer
 * forwards to the host errors always and other messages only with logging on (the
 * rule of fmi2_cs.c). A serialized FMU state carries a header (magic, length and
 * FNV-1a hash of PythonFMU's bytes): bytes that are not one of this FMU's are refused
 * by fmi2DeSerializeFMUstate with fmi2Error, before PythonFMU reads them.
 *
 * PythonFMU 0.7 frees its interpreter holder (a static std::shared_ptr) twice at process
 * exit: once as a C++ static destructor, then again from its ELF destructor
 * onLibraryUnload, which assigns to the destroyed pointer (a use after free that glibc
 * reports as "corrupted double-linked list" on some machines; PythonFMU issue #228).
 * This layer releases the holder first, through PythonFMU's exported
 * finalizePythonInterpreter, from an exit handler registered after PythonFMU's library
 * is loaded (exit handlers run in reverse order), so both later destructors see an
 * empty pointer. This library pins itself (RTLD_NODELETE) so that the handler outlives
 * a host's dlclose.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#define INNER_NAME "QPID_pythonfmu.so"
#define STATE_MAGIC "QPIDPYS1"
#define HEADER_SIZE 24 /* magic (8), length (8), hash (8) */

typedef struct {
    void *lib;
    fmi2Component inner;
    fmi2CallbackFunctions host, mine;
    int logging_on;
    int worst;                 /* the worst status logged during the current call */
    char name[128];
} Shim;

/* PythonFMU's functions, looked up once per instance's library handle */
#define INNER(c, fn) ((fn##TYPE *)dlsym((c)->lib, #fn))

static void emit(Shim *s, fmi2Status status, fmi2String category, const char *msg) {
    char esc[2048];
    size_t i, j = 0;
    if (!s->host.logger || (status < fmi2Error && !s->logging_on)) return;
    for (i = 0; msg && msg[i] && j + 2 < sizeof esc; i++) {   /* a printf format: escape '%' */
        if (msg[i] == '%') esc[j++] = '%';
        esc[j++] = msg[i];
    }
    esc[j] = '\0';
    s->host.logger(s->host.componentEnvironment, s->name, status,
                   category ? category : (status >= fmi2Error ? "logStatusError" : "logAll"), esc);
}

/* PythonFMU calls its logger with the message as the format and no arguments */
static void on_log(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    Shim *s = (Shim *)env;
    (void)instance;
    if ((int)status > s->worst) s->worst = (int)status;
    emit(s, status, category, message);
}

static fmi2Status worse(Shim *s, fmi2Status st) {
    return (int)st > s->worst ? st : (fmi2Status)s->worst;
}

typedef void release_fn(void);
static release_fn *release_python_state = NULL;

static void release_at_exit(void) {
    if (release_python_state) release_python_state();
    release_python_state = NULL;
}

/* once per process and copy of this library: pin it and register release_at_exit */
static void guard_exit(void *lib) {
    Dl_info info;
    if (release_python_state) return;
    release_python_state = (release_fn *)dlsym(lib, "finalizePythonInterpreter");
    if (!release_python_state) return;
    if (!dladdr((void *)&guard_exit, &info) || !info.dli_fname
        || !dlopen(info.dli_fname, RTLD_NOW | RTLD_NOLOAD | RTLD_NODELETE)
        || atexit(release_at_exit) != 0)
        release_python_state = NULL;
}

static void *inner_library(void) {
    Dl_info info;
    char path[4096];
    char *slash;
    if (!dladdr((void *)&inner_library, &info) || !info.dli_fname) return NULL;
    snprintf(path, sizeof path, "%s", info.dli_fname);
    slash = strrchr(path, '/');
    if (slash) slash[1] = '\0'; else path[0] = '\0';
    strncat(path, INNER_NAME, sizeof path - strlen(path) - 1);
    return dlopen(path, RTLD_NOW | RTLD_LOCAL);
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    Shim *s = calloc(1, sizeof *s);
    fmi2InstantiateTYPE *inst;
    if (!s) return NULL;
    if (functions) s->host = *functions;
    s->logging_on = loggingOn ? 1 : 0;
    snprintf(s->name, sizeof s->name, "%s", instanceName ? instanceName : "QPID");
    s->lib = inner_library();
    if (!s->lib) {
        emit(s, fmi2Error, NULL, "fmi2Instantiate: cannot load PythonFMU's binary "
                                 INNER_NAME " beside this one");
        free(s);
        return NULL;
    }
    s->mine = s->host;
    s->mine.logger = on_log;
    s->mine.componentEnvironment = s;
    inst = INNER(s, fmi2Instantiate);
    s->inner = inst ? inst(instanceName, fmuType, fmuGUID, fmuResourceLocation, &s->mine,
                           visible, fmi2True) : NULL;
    if (!s->inner) {
        dlclose(s->lib);
        free(s);
        return NULL;
    }
    guard_exit(s->lib);
    return s;
}

void fmi2FreeInstance(fmi2Component c) {
    Shim *s = (Shim *)c;
    if (!s) return;
    INNER(s, fmi2FreeInstance)(s->inner);
    /* (PythonFMU's library stays loaded: its interpreter state is per process) */
    free(s);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    Shim *s = (Shim *)c;
    (void)nCategories; (void)categories;
    if (!s) return fmi2Error;
    s->logging_on = loggingOn ? 1 : 0;   /* (PythonFMU's own logger stays on: see above) */
    return fmi2OK;
}

/* forward a call and return the worse of PythonFMU's status and the worst logged */
#define FORWARD(fn, params, args)                                                 \
    fmi2Status fn params {                                                        \
        Shim *s = (Shim *)c;                                                      \
        fmi2Status st;                                                            \
        if (!s) return fmi2Error;                                                 \
        s->worst = fmi2OK;                                                        \
        st = INNER(s, fn) args;                                                   \
        return worse(s, st);                                                      \
    }

#define VR_CALL(fn, T)                                                            \
    FORWARD(fn, (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, T value[]), \
            (s->inner, vr, nvr, value))

FORWARD(fmi2SetupExperiment, (fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                              fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime),
        (s->inner, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime))
FORWARD(fmi2EnterInitializationMode, (fmi2Component c), (s->inner))
FORWARD(fmi2ExitInitializationMode, (fmi2Component c), (s->inner))
FORWARD(fmi2Terminate, (fmi2Component c), (s->inner))
FORWARD(fmi2Reset, (fmi2Component c), (s->inner))
VR_CALL(fmi2GetReal, fmi2Real)
VR_CALL(fmi2GetInteger, fmi2Integer)
VR_CALL(fmi2GetBoolean, fmi2Boolean)
VR_CALL(fmi2GetString, fmi2String)
VR_CALL(fmi2SetReal, const fmi2Real)
VR_CALL(fmi2SetInteger, const fmi2Integer)
VR_CALL(fmi2SetBoolean, const fmi2Boolean)
VR_CALL(fmi2SetString, const fmi2String)
FORWARD(fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate *FMUstate), (s->inner, FMUstate))
FORWARD(fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate FMUstate), (s->inner, FMUstate))
FORWARD(fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate *FMUstate), (s->inner, FMUstate))
FORWARD(fmi2GetDirectionalDerivative,
        (fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
         const fmi2ValueReference vKnown_ref[], size_t nKnown, const fmi2Real dvKnown[],
         fmi2Real dvUnknown[]),
        (s->inner, vUnknown_ref, nUnknown, vKnown_ref, nKnown, dvKnown, dvUnknown))
FORWARD(fmi2SetRealInputDerivatives,
        (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[],
         const fmi2Real value[]),
        (s->inner, vr, nvr, order, value))
FORWARD(fmi2GetRealOutputDerivatives,
        (fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer order[],
         fmi2Real value[]),
        (s->inner, vr, nvr, order, value))
FORWARD(fmi2DoStep, (fmi2Component c, fmi2Real currentCommunicationPoint,
                     fmi2Real communicationStepSize, fmi2Boolean noSetFMUStatePriorToCurrentPoint),
        (s->inner, currentCommunicationPoint, communicationStepSize,
         noSetFMUStatePriorToCurrentPoint))
FORWARD(fmi2CancelStep, (fmi2Component c), (s->inner))
FORWARD(fmi2GetStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Status *value),
        (s->inner, k, value))
FORWARD(fmi2GetRealStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Real *value),
        (s->inner, k, value))
FORWARD(fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Integer *value),
        (s->inner, k, value))
FORWARD(fmi2GetBooleanStatus, (fmi2Component c, const fmi2StatusKind k, fmi2Boolean *value),
        (s->inner, k, value))
FORWARD(fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind k, fmi2String *value),
        (s->inner, k, value))

/* -- serialized FMU state: a header around PythonFMU's bytes ------------------------- */
static uint64_t fnv1a(const unsigned char *p, size_t n) {
    uint64_t h = 1469598103934665603ULL;
    size_t i;
    for (i = 0; i < n; i++) { h ^= p[i]; h *= 1099511628211ULL; }
    return h;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    Shim *s = (Shim *)c;
    fmi2Status st;
    if (!s || !size) return fmi2Error;
    s->worst = fmi2OK;
    st = worse(s, INNER(s, fmi2SerializedFMUstateSize)(s->inner, FMUstate, size));
    if (st <= fmi2Warning) *size += HEADER_SIZE;
    return st;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte bytes[],
                                 size_t size) {
    Shim *s = (Shim *)c;
    fmi2Status st;
    uint64_t n, h;
    if (!s) return fmi2Error;
    s->worst = fmi2OK;
    if (!bytes || size < HEADER_SIZE) {
        emit(s, fmi2Error, NULL, "fmi2SerializeFMUstate: the buffer is smaller than the size "
                                 "fmi2SerializedFMUstateSize gave");
        return fmi2Error;
    }
    st = worse(s, INNER(s, fmi2SerializeFMUstate)(s->inner, FMUstate, bytes + HEADER_SIZE,
                                                  size - HEADER_SIZE));
    if (st > fmi2Warning) return st;
    n = (uint64_t)(size - HEADER_SIZE);
    h = fnv1a((const unsigned char *)bytes + HEADER_SIZE, (size_t)n);
    memcpy(bytes, STATE_MAGIC, 8);
    memcpy(bytes + 8, &n, 8);
    memcpy(bytes + 16, &h, 8);
    return st;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    Shim *s = (Shim *)c;
    uint64_t n, h;
    if (!s) return fmi2Error;
    s->worst = fmi2OK;
    if (!bytes || size < HEADER_SIZE || memcmp(bytes, STATE_MAGIC, 8) != 0) {
        emit(s, fmi2Error, NULL, "fmi2DeSerializeFMUstate: these bytes are not a state this "
                                 "FMU serialized (no " STATE_MAGIC " header); nothing changed");
        return fmi2Error;
    }
    memcpy(&n, bytes + 8, 8);
    memcpy(&h, bytes + 16, 8);
    if (n != (uint64_t)(size - HEADER_SIZE)
        || h != fnv1a((const unsigned char *)bytes + HEADER_SIZE, size - HEADER_SIZE)) {
        emit(s, fmi2Error, NULL, "fmi2DeSerializeFMUstate: the serialized state is damaged "
                                 "(its length or hash does not match); nothing changed");
        return fmi2Error;
    }
    return worse(s, INNER(s, fmi2DeSerializeFMUstate)(s->inner, bytes + HEADER_SIZE,
                                                      size - HEADER_SIZE, FMUstate));
}
