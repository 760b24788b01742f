/* One controller step in C: the generated kernel (qpid_kernel_advance, the V solve
 * cold every sample) along recorded closed-loop measurements, with the explicit
 * law and with the semi-implicit law, against an LQR-style step (u = K x + z, the
 * 4 x 12 mat-vec) over the same measurements, in one run, the three interleaved
 * pass by pass. Built and run by benchmarks/bench_compiled.py:
 *
 *   bench_kernel STATES.bin N_STATES REPEATS DT
 *
 * STATES.bin: N_STATES rows of 12 doubles (sigma), DT the time between them (s);
 * bench_data.h (generated) gives BENCH_K[4][12] and the parameter vectors
 * BENCH_PARAMETERS (explicit) and BENCH_PARAMETERS_SEMI (semi-implicit, its
 * sample_time = DT). Prints the best of REPEATS passes, ns per step, for each.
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

/* one pass of the kernel over the states with a parameter vector; seconds, or -1 */
static double kernel_pass(const double *states, long n, double dt, const double *par,
                          double *sink) {
    double in[KERNEL_N_IN] = {0}, out[KERNEL_N_OUT], t0, t1;
    long k;
    int i;
    for (i = 0; i < KERNEL_N_PARAMETERS; i++) in[KI_PARAMETERS + i] = par[i];
    t0 = now();
    for (k = 0; k < n; k++) {
        for (i = 0; i < 12; i++) in[KI_SIGMA + i] = states[12 * k + i];
        if (qpid_kernel_advance(in, out) != QPID_KERNEL_OK) return -1.0;
        in[KI_H] = dt;
        *sink += out[KO_U1];
    }
    t1 = now();
    return t1 - t0;
}

int main(int argc, char **argv) {
    double u[4], z[4] = {0}, sink = 0.0, dt;
    double best_kernel = 1e30, best_semi = 1e30, best_lqr = 1e30, *states;
    long n, k, repeats, r;
    int i, j;
    FILE *f;
    if (argc != 5) return 2;
    n = atol(argv[2]);
    repeats = atol(argv[3]);
    dt = atof(argv[4]);
    states = (double *)malloc(sizeof(double) * 12 * (size_t)n);
    f = fopen(argv[1], "rb");
    if (!f || !states || fread(states, sizeof(double), 12 * (size_t)n, f) != 12 * (size_t)n) return 3;
    fclose(f);
    for (r = 0; r < repeats; r++) {
        double t0, t1, s;
        s = kernel_pass(states, n, dt, BENCH_PARAMETERS, &sink);
        if (s < 0) return 4;
        if (s < best_kernel) best_kernel = s;
        s = kernel_pass(states, n, dt, BENCH_PARAMETERS_SEMI, &sink);
        if (s < 0) return 5;
        if (s < best_semi) best_semi = s;
        t0 = now();
        for (k = 0; k < n; k++) {
            const double *x = states + 12 * k;
            for (j = 0; j < 4; j++) {
                double acc = z[j];
                for (i = 0; i < 12; i++) acc += BENCH_K[j][i] * x[i];
                u[j] = acc;
            }
            sink += u[0] + u[1] + u[2] + u[3];
        }
        t1 = now();
        if (t1 - t0 < best_lqr) best_lqr = t1 - t0;
    }
    printf("kernel_ns %.2f semi_ns %.2f lqr_ns %.2f sink %g\n", 1e9 * best_kernel / n,
           1e9 * best_semi / n, 1e9 * best_lqr / n, sink);
    free(states);
    return 0;
}
