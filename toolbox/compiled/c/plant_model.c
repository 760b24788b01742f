/* fmu-qpid: a plant model for fmi2_cs.c, from CasADi's C of a Modelica model in
 * explicit form (toolbox.fmi.plant_fmu): dx/dt = rhs(x, u, p), y = out(x, u, p),
 * x0 = init(p). Each fmi2DoStep of length h takes ceil(h / rk4_max_step) equal
 * fixed RK4 steps (at most MAX_SUBSTEPS).
 *
 * model_data.h gives, beside the tables of qpid_fmu.h: NX, the Real index
 * ranges VR_U (inputs, NU), VR_Y (outputs, NY), VR_P (parameters, NP), VR_STEP
 * (rk4_max_step), the CasADi functions FN_RHS, FN_OUT, FN_INIT and the work
 * sizes SZ_ARG, SZ_RES, SZ_IW, SZ_W.
 */
#include <math.h>
#include <string.h>

#include "qpid_fmu.h"

static int eval_rhs(Instance *p, const double *x, double *dx) {
    ModelWork *w = &p->work;
    w->arg[0] = x; w->arg[1] = p->s.r + VR_U; w->arg[2] = p->s.r + VR_P;
    w->res[0] = dx;
    return FN_RHS(w->arg, w->res, w->iw, w->w, 0);
}

static int eval_out(Instance *p, const double *x, double *y) {
    ModelWork *w = &p->work;
    w->arg[0] = x; w->arg[1] = p->s.r + VR_U; w->arg[2] = p->s.r + VR_P;
    w->res[0] = y;
    return FN_OUT(w->arg, w->res, w->iw, w->w, 0);
}

static int eval_init(Instance *p, double *x0) {
    ModelWork *w = &p->work;
    w->arg[0] = p->s.r + VR_P;
    w->res[0] = x0;
    return FN_INIT(w->arg, w->res, w->iw, w->w, 0);
}

static void rk4(Instance *p, double dt) {
    double k1[NX], k2[NX], k3[NX], k4[NX], xt[NX];
    double *x = p->s.m.x;
    int i;
    eval_rhs(p, x, k1);
    for (i = 0; i < NX; i++) xt[i] = x[i] + 0.5 * dt * k1[i];
    eval_rhs(p, xt, k2);
    for (i = 0; i < NX; i++) xt[i] = x[i] + 0.5 * dt * k2[i];
    eval_rhs(p, xt, k3);
    for (i = 0; i < NX; i++) xt[i] = x[i] + dt * k3[i];
    eval_rhs(p, xt, k4);
    for (i = 0; i < NX; i++) x[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
}

fmi2Status model_initialize(Instance *p) {
    int i;
    eval_init(p, p->s.m.x);
    for (i = 0; i < NX; i++) {
        if (!isfinite(p->s.m.x[i])) {
            LOG(p, fmi2Error, "fmi2ExitInitializationMode: initial state %d is not finite", i);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status model_outputs(Instance *p) {
    double x0[NX];
    const double *x = p->s.m.x;
    if (p->s.mode == MODE_INSTANTIATED || p->s.mode == MODE_INIT) {
        eval_init(p, x0);  /* before initialization ends the state is the start value */
        x = x0;
    }
    eval_out(p, x, p->s.r + VR_Y);
    return fmi2OK;
}

fmi2Status model_do_step(Instance *p, double t, double h) {
    double dt, nd, x_before[NX];
    long long n, k;
    int i;
    /* the 1e-12 keeps h = 10 * rk4_max_step from rounding up to 11 steps */
    nd = ceil(h / p->s.r[VR_STEP] * (1.0 - 1e-12));
    if (!(nd <= MAX_SUBSTEPS)) {
        LOG(p, fmi2Error, "fmi2DoStep at t = %g: the step %g s needs %g RK4 steps of at most "
            "rk4_max_step = %g s; at most %g are taken in one call - raise rk4_max_step or shorten "
            "the step", t, h, nd, p->s.r[VR_STEP], MAX_SUBSTEPS);
        return fmi2Error;
    }
    n = nd < 1.0 ? 1 : (long long)nd;
    dt = h / (double)n;
    memcpy(x_before, p->s.m.x, sizeof x_before);
    if (h > 0) {
        for (k = 0; k < n; k++) rk4(p, dt);
    }
    for (i = 0; i < NX; i++) {
        if (!isfinite(p->s.m.x[i])) {
            memcpy(p->s.m.x, x_before, sizeof x_before);
            LOG(p, fmi2Error, "fmi2DoStep: state %d became non-finite in [%g, %g]; the step is not "
                "taken", i, t, t + h);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

int model_state_valid(const FmuState *s) {
    int i;
    for (i = 0; i < NX; i++) if (!isfinite(s->m.x[i])) return 0;
    return 1;
}
