/* fmu-qpid: the contract between the generic FMI co-simulation layers
 * (fmi2_cs.c, fmi3_cs.c, sharing fmu_core.h) and one model (plant_model.c: a
 * plant integrated by fixed-step RK4; controller_model.c: the compiled
 * controller).
 *
 * The generated header model_data.h gives the model's variables as tables:
 *   NVR                      value references 0 .. NVR-1
 *   NR, NB, NS               Real, Boolean and String variables (NB_ALLOC = max(NB, 1),
 *                            NS_ALLOC = max(NS, 1))
 *   VR_REAL[NVR], VR_BOOL[NVR], VR_STRING[NVR]  the Real / Boolean / String index of a
 *                            value reference, or -1
 *   REAL_NAME/START/MIN/MAX/KIND[NR], BOOL_NAME/START/KIND[NB_ALLOC]
 *   STRING_NAME/START/KIND/N_CHOICES[NS_ALLOC], STRING_CHOICE[NS_ALLOC][STRING_MAX_CHOICES]
 *                            a String variable takes one of its accepted values
 *                            STRING_CHOICE[k][0 .. STRING_N_CHOICES[k] - 1] (START: an index)
 *   GUID, INSTANCE_NAME      the FMU's GUID and default instance name
 *   ModelState               the model's own memory (saved with the FMU state)
 *   ModelWork                its scratch space (not saved)
 * and whatever the model's own source needs (sizes, CasADi function names).
 */
#ifndef QPID_FMU_H
#define QPID_FMU_H

#include <stddef.h>

/* The model's hooks speak fmi2Status (its values are fmi3Status's too): an FMI 3.0
 * build (-DQPID_FMI3, fmi3_cs.c) takes the FMI 2.0 types only, not its functions. */
#ifdef QPID_FMI3
#include "fmi2FunctionTypes.h"
#else
#include "fmi2Functions.h"
#endif

enum { MODE_INSTANTIATED, MODE_INIT, MODE_STEP, MODE_TERMINATED };
/* causality of a variable: inputs and parameters can be set (parameters until
 * fmi2ExitInitializationMode), outputs and calculated parameters are computed */
enum { KIND_INPUT, KIND_OUTPUT, KIND_PARAMETER, KIND_CALCULATED, KIND_CONSTANT };

#include "model_data.h"

/* everything fmi2GetFMUstate saves: plain data, serialized by memcpy */
typedef struct {
    double r[NR];          /* Real variables by index */
    int b[NB_ALLOC];       /* Boolean variables by index */
    int str[NS_ALLOC];     /* String variables by index: the index of the value in force */
    ModelState m;          /* the model's own memory */
    double time;
    int mode;
    int outputs_valid;     /* the outputs in r/b belong to the current inputs */
} FmuState;

typedef struct {
    FmuState s;
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment env;
    char *name;
    int logging_on;
    ModelWork work;
} Instance;

void fmu_log(const Instance *p, fmi2Status status, const char *fmt, ...);
#define LOG(p, status, ...) fmu_log((p), (status), __VA_ARGS__)

/* ---- implemented by the model ---------------------------------------------------- */

/* fmi2ExitInitializationMode, after the parameters are checked against their
 * min/max: set up p->s.m from the parameters (fmi2Error, logged, if it cannot) */
fmi2Status model_initialize(Instance *p);

/* the outputs for the current inputs and state, written into p->s.r / p->s.b
 * (also before initialization ends, from the start values) */
fmi2Status model_outputs(Instance *p);

/* fmi2DoStep over [t, t + h], the inputs (finite, checked) held; on fmi2Error
 * the model leaves p->s.m as it was */
fmi2Status model_do_step(Instance *p, double t, double h);

/* whether a deserialized state is one this model can continue from */
int model_state_valid(const FmuState *s);

#endif
