/* One controller step in C: the generated kernel (qpid_kernel_advance, the V solve
 * cold every sample) along recorded closed-loop measurements, against an LQR-style
 * step (u = K x + z, the 4 x 12 mat-vec) over the same measurements, in one run.
 * Built and run by benchmarks/bench_compiled.py:
 *
 *   bench_kernel STATES.bin N_STATES REPEATS
 *
 * STATES.bin: N_STATES rows of 12 doubles (sigma); bench_data.h (generated) gives
 * BENCH_K[4][12] and the parameter vector BENCH_PARAMETERS. Prints the best of
 * REPEATS passes, ns per step, for both.
 */
#define _POSIX_C_SOURCE 200809L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "qpid_kernel.h"
#include "bench_data.h"

static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

int main(int argc, char **argv) {
    double in[KERNEL_N_IN] = {0}, out[KERNEL_N_OUT], u[4], z[4] = {0}, sink = 0.0;
    double best_kernel = 1e30, best_lqr = 1e30, *states;
    long n, k, repeats, r;
    int i, j;
    FILE *f;
    if (argc != 4) return 2;
    n = atol(argv[2]);
    repeats = atol(argv[3]);
    states = (double *)malloc(sizeof(double) * 12 * (size_t)n);
    f = fopen(argv[1], "rb");
    if (!f || !states || fread(states, sizeof(double), 12 * (size_t)n, f) != 12 * (size_t)n) return 3;
    fclose(f);
    for (i = 0; i < KERNEL_N_PARAMETERS; i++) in[KI_PARAMETERS + i] = BENCH_PARAMETERS[i];
    for (r = 0; r < repeats; r++) {
        double t0, t1;
        for (i = 0; i < 8; i++) in[KI_ZETA_I + i] = 0.0;
        in[KI_H] = 0.0;
        t0 = now();
        for (k = 0; k < n; k++) {
            for (i = 0; i < 12; i++) in[KI_SIGMA + i] = states[12 * k + i];
            if (qpid_kernel_advance(in, out) != QPID_KERNEL_OK) return 4;
            in[KI_H] = 1e-3;
            sink += out[KO_U1];
        }
        t1 = now();
        if (t1 - t0 < best_kernel) best_kernel = t1 - t0;
        t0 = now();
        for (k = 0; k < n; k++) {
            const double *x = states + 12 * k;
            for (j = 0; j < 4; j++) {
                double s = z[j];
                for (i = 0; i < 12; i++) s += BENCH_K[j][i] * x[i];
                u[j] = s;
            }
            sink += u[0] + u[1] + u[2] + u[3];
        }
        t1 = now();
        if (t1 - t0 < best_lqr) best_lqr = t1 - t0;
    }
    printf("kernel_ns %.2f lqr_ns %.2f sink %g\n", 1e9 * best_kernel / n, 1e9 * best_lqr / n, sink);
    free(states);
    return 0;
}
