/* fmu-qpid: what the FMI 2.0 and FMI 3.0 co-simulation layers (fmi2_cs.c,
 * fmi3_cs.c) share, as static functions: the instance's start state, the
 * variables by value reference with their causality and min/max (Reals), or
 * their list of accepted values (Strings), the parameters' check, the
 * outputs' cache, exitInitializationMode and doStep around the model's hooks,
 * and the FMU state's validation and byte format.
 * Each layer adds its own API, logger and type conversions (fmi3Boolean is a
 * bool, fmi2Boolean an int); statuses are fmi2Status, whose values are
 * fmi3Status's.
 *
 * Every misuse is answered with fmi2Error and a logged message naming the
 * call (``fn``, whose first four letters, fmi2 or fmi3, name the other calls
 * a message mentions), and leaves the instance as it was (see fmi2_cs.c).
 */
#ifndef QPID_FMU_CORE_H
#define QPID_FMU_CORE_H

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "qpid_fmu.h"

#define STATE_MAGIC 0x51504944u /* "QPID" */
#define SERIALIZED_SIZE (4 * sizeof(unsigned) + sizeof(FmuState))
/* the third word of a serialized state's header: the Boolean and String counts */
#define STATE_COUNTS ((unsigned)NB + 0x10000u * (unsigned)NS)

static void reset_state(Instance *p) {
    int i;
    memset(&p->s, 0, sizeof p->s);
    for (i = 0; i < NR; i++) p->s.r[i] = REAL_START[i];
    for (i = 0; i < NB; i++) p->s.b[i] = BOOL_START[i];
    for (i = 0; i < NS; i++) p->s.str[i] = STRING_START[i];
    p->s.mode = MODE_INSTANTIATED;
}

static int in_range(int i, double v) { return v >= REAL_MIN[i] && v <= REAL_MAX[i]; }

static int settable(const Instance *p, int kind) {
    if (kind == KIND_INPUT) return p->s.mode != MODE_TERMINATED;   /* (FMI: not after Terminate) */
    if (kind == KIND_PARAMETER) return p->s.mode == MODE_INSTANTIATED || p->s.mode == MODE_INIT;
    return 0;
}

static const char *const KIND_WORD[] = {"input", "output", "parameter", "calculated parameter",
                                        "constant"};

/* whether a variable can be set now; if not, the reason is logged (``in_force``: the
 * value a fixed String parameter keeps, NULL for the other types) */
static int can_set(const Instance *p, const char *fn, const char *name, int kind,
                   const char *in_force) {
    if (settable(p, kind)) return 1;
    if (kind == KIND_PARAMETER && in_force)
        LOG(p, fmi2Error, "%s: parameter %s is fixed after %.4sExitInitializationMode (the "
            "value in force stays \"%s\"; %.4sReset to change it)", fn, name, fn, in_force, fn);
    else if (kind == KIND_PARAMETER)
        LOG(p, fmi2Error, "%s: parameter %s is fixed after %.4sExitInitializationMode (the "
            "value in force stays; %.4sReset to change it)", fn, name, fn, fn);
    else if (kind == KIND_INPUT)
        LOG(p, fmi2Error, "%s: input %s set after %.4sTerminate (allowed only before it)", fn,
            name, fn);
    else
        LOG(p, fmi2Error, "%s: %s is an %s and cannot be set", fn, name, KIND_WORD[kind]);
    return 0;
}

/* the index of value reference vr among the variables of one type (``index``: VR_REAL,
 * VR_BOOL or VR_STRING; ``type`` their name in the layer's words), or -1, logged */
static int variable(const Instance *p, const char *fn, unsigned int vr, const int index[],
                    const char *type) {
    int k = vr < NVR ? index[vr] : -1;
    if (k < 0)
        LOG(p, fmi2Error, "%s: value reference %u is not a %s variable of this FMU", fn, vr, type);
    return k;
}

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

/* ---- variables: ``type`` names the variables' type in the layer's words ------------ */

static fmi2Status get_reals(Instance *p, const char *fn, const char *type,
                            const unsigned int vr[], size_t nvr, double value[]) {
    size_t i;
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        int k = variable(p, fn, vr[i], VR_REAL, type);
        if (k < 0) return fmi2Error;
        if (REAL_KIND[k] == KIND_OUTPUT && update_outputs(p) != fmi2OK) return fmi2Error;
        value[i] = p->s.r[k];
    }
    return fmi2OK;
}

static fmi2Status set_reals(Instance *p, const char *fn, const char *type,
                            const unsigned int vr[], size_t nvr, const double value[]) {
    size_t i;
    fmi2Status status = fmi2OK;
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        int k = variable(p, fn, vr[i], VR_REAL, type);
        if (k < 0) return fmi2Error;
        if (!can_set(p, fn, REAL_NAME[k], REAL_KIND[k], NULL)) return fmi2Error;
        if (isfinite(value[i]) && !in_range(k, value[i])) {
            LOG(p, fmi2Error, "%s: %s = %g; expected a value in [%g, %g] (the value in "
                "force stays %g)", fn, REAL_NAME[k], value[i], REAL_MIN[k], REAL_MAX[k], p->s.r[k]);
            status = fmi2Error;
            continue;
        }
        /* stored even if non-finite, so that no later step runs on a stale value */
        p->s.r[k] = value[i];
        p->s.outputs_valid = 0;
        if (!isfinite(value[i])) {
            LOG(p, fmi2Error, "%s: %s = %g is not finite; %.4sDoStep fails until it is", fn,
                REAL_NAME[k], value[i], fn);
            status = fmi2Error;
        }
    }
    return status;
}

/* Booleans as ints 0/1 */
static fmi2Status get_bools(Instance *p, const char *fn, const unsigned int vr[], size_t nvr,
                            int value[]) {
    size_t i;
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        int k = variable(p, fn, vr[i], VR_BOOL, "Boolean");
        if (k < 0) return fmi2Error;
        if (BOOL_KIND[k] == KIND_OUTPUT && update_outputs(p) != fmi2OK) return fmi2Error;
        value[i] = p->s.b[k] ? 1 : 0;
    }
    return fmi2OK;
}

static fmi2Status set_bools(Instance *p, const char *fn, const unsigned int vr[], size_t nvr,
                            const int value[]) {
    size_t i;
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        int k = variable(p, fn, vr[i], VR_BOOL, "Boolean");
        if (k < 0) return fmi2Error;
        if (!can_set(p, fn, BOOL_NAME[k], BOOL_KIND[k], NULL)) return fmi2Error;
        p->s.b[k] = value[i] ? 1 : 0;
        p->s.outputs_valid = 0;
    }
    return fmi2OK;
}

/* Strings by value: a String variable holds one of its accepted values
 * (STRING_CHOICE[k][0 .. STRING_N_CHOICES[k] - 1]), kept as its index; a getter
 * hands out the constant string itself (valid for the life of the library). */
static fmi2Status get_strings(Instance *p, const char *fn, const unsigned int vr[], size_t nvr,
                              const char *value[]) {
    size_t i;
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        int k = variable(p, fn, vr[i], VR_STRING, "String");
        if (k < 0) return fmi2Error;
        if (STRING_KIND[k] == KIND_OUTPUT && update_outputs(p) != fmi2OK) return fmi2Error;
        value[i] = STRING_CHOICE[k][p->s.str[k]];
    }
    return fmi2OK;
}

/* the index of ``value`` among the accepted values of String k, or -1 */
static int string_index(int k, const char *value) {
    int j;
    if (!value) return -1;
    for (j = 0; j < STRING_N_CHOICES[k]; j++)
        if (strcmp(value, STRING_CHOICE[k][j]) == 0) return j;
    return -1;
}

static void string_choices(int k, char *out, size_t size) {
    size_t n = 0;
    int j;
    out[0] = '\0';
    for (j = 0; j < STRING_N_CHOICES[k] && n + 4 < size; j++)
        n += (size_t)snprintf(out + n, size - n, "%s\"%s\"", j ? ", " : "", STRING_CHOICE[k][j]);
}

static fmi2Status set_strings(Instance *p, const char *fn, const unsigned int vr[], size_t nvr,
                              const char *const value[]) {
    size_t i;
    fmi2Status status = fmi2OK;
    char choices[256];
    if (nvr > 0 && (!vr || !value)) return fmi2Error;
    for (i = 0; i < nvr; i++) {
        int j, k = variable(p, fn, vr[i], VR_STRING, "String");
        if (k < 0) return fmi2Error;
        if (!can_set(p, fn, STRING_NAME[k], STRING_KIND[k], STRING_CHOICE[k][p->s.str[k]]))
            return fmi2Error;
        j = string_index(k, value[i]);
        if (j < 0) {
            string_choices(k, choices, sizeof choices);
            if (value[i])
                LOG(p, fmi2Error, "%s: %s = \"%.80s\"; expected one of %s (the value in force "
                    "stays \"%s\")", fn, STRING_NAME[k], value[i], choices,
                    STRING_CHOICE[k][p->s.str[k]]);
            else
                LOG(p, fmi2Error, "%s: %s = NULL; expected one of %s (the value in force stays "
                    "\"%s\")", fn, STRING_NAME[k], choices, STRING_CHOICE[k][p->s.str[k]]);
            status = fmi2Error;
            continue;
        }
        p->s.str[k] = j;
        p->s.outputs_valid = 0;
    }
    return status;
}

/* ---- the lifecycle around the model's hooks ------------------------------------------ */

static fmi2Status exit_initialization(Instance *p, const char *fn) {
    if (p->s.mode != MODE_INIT) {
        LOG(p, fmi2Error, "%s: not in initialization mode", fn);
        return fmi2Error;
    }
    if (check_parameters(p, fn) != fmi2OK) return fmi2Error;
    if (model_initialize(p) != fmi2OK) return fmi2Error;
    p->s.mode = MODE_STEP;
    p->s.outputs_valid = 0;
    return fmi2OK;
}

static fmi2Status do_step(Instance *p, const char *fn, double t, double h) {
    int i;
    if (p->s.mode != MODE_STEP) {
        LOG(p, fmi2Error, "%s: call %.4sExitInitializationMode first", fn, fn);
        return fmi2Error;
    }
    if (!(h >= 0) || !isfinite(h) || !isfinite(t)) {
        LOG(p, fmi2Error, "%s: step size %g at t = %g; expected a finite h >= 0", fn, h, t);
        return fmi2Error;
    }
    if (fabs(t - p->s.time) > 1e-9 * fmax(1.0, fabs(p->s.time))) {
        LOG(p, fmi2Error, "%s at t = %.17g, but the FMU is at t = %.17g; the step is "
            "not taken (restore a saved FMU state to go back)", fn, t, p->s.time);
        return fmi2Error;
    }
    for (i = 0; i < NR; i++) {
        if (REAL_KIND[i] == KIND_INPUT && !isfinite(p->s.r[i])) {
            LOG(p, fmi2Error, "%s at t = %g: input %s = %g is not finite; the step is not "
                "taken", fn, t, REAL_NAME[i], p->s.r[i]);
            return fmi2Error;
        }
    }
    if (check_parameters(p, fn) != fmi2OK) return fmi2Error;
    if (model_do_step(p, t, h) != fmi2OK) return fmi2Error;
    p->s.time = t + h;
    p->s.outputs_valid = 0;
    return fmi2OK;
}

/* ---- the FMU state -------------------------------------------------------------------- */

static int state_valid(const FmuState *st) {
    int i, ok = st->mode >= MODE_INSTANTIATED && st->mode <= MODE_TERMINATED
                && isfinite(st->time) && (st->outputs_valid == 0 || st->outputs_valid == 1);
    for (i = 0; ok && i < NR; i++)
        if (REAL_KIND[i] == KIND_PARAMETER) ok = isfinite(st->r[i]) && in_range(i, st->r[i]);
    for (i = 0; ok && i < NB; i++) ok = st->b[i] == 0 || st->b[i] == 1;
    for (i = 0; ok && i < NS; i++) ok = st->str[i] >= 0 && st->str[i] < STRING_N_CHOICES[i];
    return ok && model_state_valid(st);
}

static fmi2Status get_state(Instance *p, const char *fn, void **state) {
    if (!state) return fmi2Error;
    if (!*state) {
        *state = calloc(1, sizeof(FmuState));
        if (!*state) {
            LOG(p, fmi2Error, "%s: out of memory", fn);
            return fmi2Error;
        }
    }
    memcpy(*state, &p->s, sizeof(FmuState));
    return fmi2OK;
}

static fmi2Status set_state(Instance *p, const char *fn, const void *state) {
    if (!state) {
        LOG(p, fmi2Error, "%s: state is NULL", fn);
        return fmi2Error;
    }
    memcpy(&p->s, state, sizeof(FmuState));
    return fmi2OK;
}

static fmi2Status serialize_state(Instance *p, const char *fn, const void *state,
                                  unsigned char *bytes, size_t size) {
    unsigned head[4] = {STATE_MAGIC, NR, STATE_COUNTS, (unsigned)sizeof(ModelState)};
    if (!state || !bytes || size < SERIALIZED_SIZE) {
        LOG(p, fmi2Error, "%s: need a state and %u bytes", fn, (unsigned)SERIALIZED_SIZE);
        return fmi2Error;
    }
    memcpy(bytes, head, sizeof head);
    memcpy(bytes + sizeof head, state, sizeof(FmuState));
    return fmi2OK;
}

static fmi2Status deserialize_state(Instance *p, const char *fn, const unsigned char *bytes,
                                    size_t size, void **state) {
    unsigned head[4];
    FmuState st;
    if (!bytes || !state || size != SERIALIZED_SIZE) {
        LOG(p, fmi2Error, "%s: expected %u bytes", fn, (unsigned)SERIALIZED_SIZE);
        return fmi2Error;
    }
    memcpy(head, bytes, sizeof head);
    if (head[0] != STATE_MAGIC || head[1] != NR || head[2] != STATE_COUNTS
        || head[3] != sizeof(ModelState)) {
        LOG(p, fmi2Error, "%s: the bytes are not a state of this FMU", fn);
        return fmi2Error;
    }
    memcpy(&st, bytes + sizeof head, sizeof st);
    if (!state_valid(&st)) {
        LOG(p, fmi2Error, "%s: the bytes hold no valid state of this FMU "
            "(a mode, time, state or parameter out of range)", fn);
        return fmi2Error;
    }
    if (!*state) {
        *state = calloc(1, sizeof(FmuState));
        if (!*state) return fmi2Error;
    }
    memcpy(*state, &st, sizeof st);
    return fmi2OK;
}

#endif
