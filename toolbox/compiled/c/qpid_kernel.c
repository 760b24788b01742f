/* fmu-qpid: the entry point of the generated controller step (qpid_kernel.h). */
#include <stdint.h>
#include <string.h>

#include "qpid_kernel.h"

/* whether n doubles are all finite: no exponent field all ones (a branch-free loop
 * the compiler can vectorise) */
static int all_finite(const double *x, int n) {
    uint64_t bits, bad = 0;
    int i;
    for (i = 0; i < n; i++) {
        memcpy(&bits, &x[i], sizeof bits);
        bad |= (uint64_t)((bits & 0x7ff0000000000000ull) == 0x7ff0000000000000ull);
    }
    return bad == 0;
}

int qpid_kernel_step(const double *in, double *out) {
    const casadi_real *arg[KERNEL_SZ_ARG];
    casadi_real *res[KERNEL_SZ_RES];
    casadi_int iw[KERNEL_SZ_IW];
    casadi_real w[KERNEL_SZ_W];
    const double *par = in + KI_PARAMETERS;
    if (!all_finite(in, KERNEL_N_IN)) return QPID_KERNEL_BAD_INPUT;
    arg[0] = in;
    res[0] = out;
    /* one generated function per discretisation: the explicit step pays for one test */
    if (par[KP_DISCRETIZATION] == 0.0) {
        if (KERNEL_FN(arg, res, iw, w, 0)) return QPID_KERNEL_FAILED;
    } else {
#if KERNEL_HAS_SEMI_IMPLICIT
        if (par[KP_DISCRETIZATION] != KERNEL_DISCRETIZATION_SEMI_IMPLICIT
            || !(par[KP_SAMPLE_TIME] > 0.0))
            return QPID_KERNEL_BAD_PARAMETERS;
        if (KERNEL_FN_SEMI_IMPLICIT(arg, res, iw, w, 0)) return QPID_KERNEL_FAILED;
#else
        return QPID_KERNEL_BAD_PARAMETERS;
#endif
    }
    if (!all_finite(out, KERNEL_N_OUT)) return QPID_KERNEL_NOT_FINITE;
    if (!(out[KO_V_ERROR] <= KERNEL_V_ERROR_LIMIT)) return QPID_KERNEL_NOT_CONVERGED;
    return QPID_KERNEL_OK;
}

int qpid_kernel_advance(double *in, double *out) {
    int i, status = qpid_kernel_step(in, out);
    if (status == QPID_KERNEL_OK) {
        for (i = 0; i < 4; i++) {
            in[KI_ZETA_I + i] = out[KO_ZETA_I_NEXT + i];
            in[KI_ZETA_I_DOT + i] = out[KO_ZETA_I_DOT_NEXT + i];
        }
    }
    return status;
}

const char *qpid_kernel_info(void) { return KERNEL_INFO; }
