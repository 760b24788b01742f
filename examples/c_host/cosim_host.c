/* A C host for the compiled controller FMU and a plant FMU (FMI 2.0 co-simulation),
 * with no Python in the process: both shared libraries are loaded with dlopen and
 * stepped with the timing rule of `qpid cosim` (toolbox/fmi/cosim/master.py), at every
 * communication point t_k = t0 + k dt:
 *
 *   1. read the plant's outputs;  2. set the controller's inputs from them;
 *   3. read the controller's outputs;  4. set the plant's inputs from them;
 *   5. doStep(t_k, dt) on the controller, then on the plant (zero-order hold).
 *
 * Build and run:
 *   gcc -O2 -std=c99 -I<fmpy>/c-code cosim_host.c -o cosim_host -ldl
 *   ./cosim_host host.cfg result.csv
 *
 * host.cfg is plain text, one item per line (toolbox.fmi.cosim.write_host_config
 * writes it from the FMUs' model descriptions and a map file):
 *   fmu controller|plant LIBRARY.so GUID RESOURCE_URI
 *   time T0 DT STEPS
 *   set controller|plant real|bool|string VR VALUE (before initialisation; a string
 *                                                   value is one word)
 *   read_plant VR                                  (plant outputs read each step)
 *   read_controller real|bool VR NAME              (controller outputs, recorded)
 *   to_controller VR SOURCE GAIN OFFSET NAME       (input = GAIN * plant read #SOURCE + OFFSET)
 *   to_plant VR SOURCE GAIN OFFSET                 (input = GAIN * controller real #SOURCE + OFFSET)
 *   record_input INDEX                             (a to_controller value to record)
 *
 * The CSV holds time, the recorded controller inputs and every controller output
 * at each communication point; stdout gets the loop's wall time and steps/s (the
 * loop only: loading, initialisation and writing the CSV excluded).
 */
#define _POSIX_C_SOURCE 200809L
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "fmi2Functions.h"

#define MAXV 256

typedef struct {
    void *lib;
    fmi2Component c;
    fmi2InstantiateTYPE *instantiate;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter_init;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2GetRealTYPE *get_real;
    fmi2SetRealTYPE *set_real;
    fmi2GetBooleanTYPE *get_bool;
    fmi2SetBooleanTYPE *set_bool;
    fmi2SetStringTYPE *set_string;
    fmi2DoStepTYPE *do_step;
    fmi2TerminateTYPE *terminate;
    fmi2FreeInstanceTYPE *free_instance;
    char path[1024], guid[128], uri[1024];
} Fmu;

static void die(const char *fmt, ...) {
    va_list ap;
    va_start(ap, fmt);
    vfprintf(stderr, fmt, ap);
    va_end(ap);
    fputc('\n', stderr);
    exit(1);
}

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status,
                   fmi2String category, fmi2String message, ...) {
    va_list ap;
    (void)env; (void)category;
    fprintf(stderr, "[%s status %d] ", name, (int)status);
    va_start(ap, message);
    vfprintf(stderr, message, ap);
    va_end(ap);
    fputc('\n', stderr);
}

static void *symbol(Fmu *f, const char *name) {
    void *s = dlsym(f->lib, name);
    if (!s) die("%s: no symbol %s", f->path, name);
    return s;
}

static void load(Fmu *f, const char *role) {
    static const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};
    f->lib = dlopen(f->path, RTLD_NOW | RTLD_LOCAL);
    if (!f->lib) die("dlopen %s: %s", f->path, dlerror());
    f->instantiate = (fmi2InstantiateTYPE *)symbol(f, "fmi2Instantiate");
    f->setup = (fmi2SetupExperimentTYPE *)symbol(f, "fmi2SetupExperiment");
    f->enter_init = (fmi2EnterInitializationModeTYPE *)symbol(f, "fmi2EnterInitializationMode");
    f->exit_init = (fmi2ExitInitializationModeTYPE *)symbol(f, "fmi2ExitInitializationMode");
    f->get_real = (fmi2GetRealTYPE *)symbol(f, "fmi2GetReal");
    f->set_real = (fmi2SetRealTYPE *)symbol(f, "fmi2SetReal");
    f->get_bool = (fmi2GetBooleanTYPE *)symbol(f, "fmi2GetBoolean");
    f->set_bool = (fmi2SetBooleanTYPE *)symbol(f, "fmi2SetBoolean");
    f->set_string = (fmi2SetStringTYPE *)symbol(f, "fmi2SetString");
    f->do_step = (fmi2DoStepTYPE *)symbol(f, "fmi2DoStep");
    f->terminate = (fmi2TerminateTYPE *)symbol(f, "fmi2Terminate");
    f->free_instance = (fmi2FreeInstanceTYPE *)symbol(f, "fmi2FreeInstance");
    f->c = f->instantiate(role, fmi2CoSimulation, f->guid, f->uri, &callbacks, fmi2False,
                          fmi2False);
    if (!f->c) die("%s: fmi2Instantiate failed", f->path);
}

#define CHECK(call, what) do { if ((call) > fmi2Warning) die("%s failed at t = %g", what, t); } while (0)

int main(int argc, char **argv) {
    Fmu fmu[2];                                   /* 0: controller, 1: plant */
    double t0 = 0.0, dt = 0.0, t = 0.0;
    long steps = -1, k;
    /* before initialisation */
    int n_set = 0, set_fmu[MAXV], set_kind[MAXV];      /* kind: 0 real, 1 bool, 2 string */
    fmi2ValueReference set_vr[MAXV];
    double set_value[MAXV];
    char set_text[MAXV][64];
    /* the loop's arrays */
    fmi2ValueReference plant_out_vr[MAXV], ctrl_real_vr[MAXV], ctrl_bool_vr[MAXV];
    fmi2ValueReference to_c_vr[MAXV], to_p_vr[MAXV];
    int n_plant_out = 0, n_ctrl_real = 0, n_ctrl_bool = 0, n_to_c = 0, n_to_p = 0, n_rec = 0;
    int to_c_src[MAXV], to_p_src[MAXV], rec[MAXV];
    double to_c_gain[MAXV], to_c_off[MAXV], to_p_gain[MAXV], to_p_off[MAXV];
    char ctrl_real_name[MAXV][64], ctrl_bool_name[MAXV][64], to_c_name[MAXV][64];
    double y[MAXV], uc[MAXV], ur[MAXV], up[MAXV];
    fmi2Boolean ub[MAXV];
    double *rows;
    int width, i;
    char line[2048];
    FILE *cfg, *out;
    struct timespec a, b;
    double wall;

    if (argc != 3) die("usage: %s host.cfg result.csv", argv[0]);
    memset(fmu, 0, sizeof fmu);
    cfg = fopen(argv[1], "r");
    if (!cfg) die("cannot open %s", argv[1]);
    while (fgets(line, sizeof line, cfg)) {
        char w1[64] = "", w2[64] = "", w3[1024] = "", w4[1024] = "", w5[1024] = "";
        if (sscanf(line, "%63s", w1) != 1 || w1[0] == '#') continue;
        if (!strcmp(w1, "fmu")) {
            if (sscanf(line, "%*s %63s %1023s %127s %1023s", w2, w3, w4, w5) != 4) die("bad: %s", line);
            i = !strcmp(w2, "plant");
            strcpy(fmu[i].path, w3); strcpy(fmu[i].guid, w4); strcpy(fmu[i].uri, w5);
        } else if (!strcmp(w1, "time")) {
            if (sscanf(line, "%*s %lf %lf %ld", &t0, &dt, &steps) != 3) die("bad: %s", line);
        } else if (!strcmp(w1, "set")) {
            unsigned vr;
            if (n_set >= MAXV || sscanf(line, "%*s %63s %63s %u %63s", w2, w3, &vr,
                                        set_text[n_set]) != 4) die("bad: %s", line);
            set_fmu[n_set] = !strcmp(w2, "plant");
            set_kind[n_set] = !strcmp(w3, "string") ? 2 : !strcmp(w3, "bool");
            if (set_kind[n_set] != 2 && sscanf(set_text[n_set], "%lf", &set_value[n_set]) != 1)
                die("bad: %s", line);
            set_vr[n_set++] = vr;
        } else if (!strcmp(w1, "read_plant")) {
            unsigned vr;
            if (n_plant_out >= MAXV || sscanf(line, "%*s %u", &vr) != 1) die("bad: %s", line);
            plant_out_vr[n_plant_out++] = vr;
        } else if (!strcmp(w1, "read_controller")) {
            unsigned vr;
            if (sscanf(line, "%*s %63s %u %63s", w2, &vr, w3) != 3) die("bad: %s", line);
            if (!strcmp(w2, "bool")) { ctrl_bool_vr[n_ctrl_bool] = vr; strcpy(ctrl_bool_name[n_ctrl_bool++], w3); }
            else { ctrl_real_vr[n_ctrl_real] = vr; strcpy(ctrl_real_name[n_ctrl_real++], w3); }
        } else if (!strcmp(w1, "to_controller")) {
            unsigned vr;
            if (sscanf(line, "%*s %u %d %lf %lf %63s", &vr, &to_c_src[n_to_c], &to_c_gain[n_to_c],
                       &to_c_off[n_to_c], to_c_name[n_to_c]) != 5) die("bad: %s", line);
            to_c_vr[n_to_c++] = vr;
        } else if (!strcmp(w1, "to_plant")) {
            unsigned vr;
            if (sscanf(line, "%*s %u %d %lf %lf", &vr, &to_p_src[n_to_p], &to_p_gain[n_to_p],
                       &to_p_off[n_to_p]) != 4) die("bad: %s", line);
            to_p_vr[n_to_p++] = vr;
        } else if (!strcmp(w1, "record_input")) {
            if (sscanf(line, "%*s %d", &rec[n_rec++]) != 1) die("bad: %s", line);
        } else {
            die("unknown line: %s", line);
        }
    }
    fclose(cfg);
    if (steps < 0 || !(dt > 0)) die("%s: no 'time T0 DT STEPS' line", argv[1]);

    load(&fmu[0], "controller");
    load(&fmu[1], "plant");
    for (i = 0; i < 2; i++) CHECK(fmu[i].setup(fmu[i].c, fmi2False, 0.0, t0, fmi2True, t0 + steps * dt), "fmi2SetupExperiment");
    for (i = 0; i < n_set; i++) {
        Fmu *f = &fmu[set_fmu[i]];
        if (set_kind[i] == 2) {
            fmi2String v = set_text[i];
            CHECK(f->set_string(f->c, &set_vr[i], 1, &v), "fmi2SetString");
        } else if (set_kind[i] == 1) {
            fmi2Boolean v = set_value[i] != 0.0;
            CHECK(f->set_bool(f->c, &set_vr[i], 1, &v), "fmi2SetBoolean");
        } else {
            CHECK(f->set_real(f->c, &set_vr[i], 1, &set_value[i]), "fmi2SetReal");
        }
    }
    for (i = 1; i >= 0; i--) {                    /* the plant first, as qpid cosim */
        CHECK(fmu[i].enter_init(fmu[i].c), "fmi2EnterInitializationMode");
        CHECK(fmu[i].exit_init(fmu[i].c), "fmi2ExitInitializationMode");
    }

    width = n_rec + n_ctrl_real + n_ctrl_bool;
    rows = (double *)malloc(sizeof(double) * (size_t)width * (size_t)(steps + 1));
    if (!rows) die("out of memory");
    clock_gettime(CLOCK_MONOTONIC, &a);
    for (k = 0; k <= steps; k++) {
        double *row = rows + (size_t)k * (size_t)width;
        t = t0 + (double)k * dt;
        CHECK(fmu[1].get_real(fmu[1].c, plant_out_vr, (size_t)n_plant_out, y), "plant fmi2GetReal");
        for (i = 0; i < n_to_c; i++) uc[i] = to_c_gain[i] * y[to_c_src[i]] + to_c_off[i];
        CHECK(fmu[0].set_real(fmu[0].c, to_c_vr, (size_t)n_to_c, uc), "controller fmi2SetReal");
        CHECK(fmu[0].get_real(fmu[0].c, ctrl_real_vr, (size_t)n_ctrl_real, ur), "controller fmi2GetReal");
        CHECK(fmu[0].get_bool(fmu[0].c, ctrl_bool_vr, (size_t)n_ctrl_bool, ub), "controller fmi2GetBoolean");
        for (i = 0; i < n_rec; i++) row[i] = uc[rec[i]];
        for (i = 0; i < n_ctrl_real; i++) row[n_rec + i] = ur[i];
        for (i = 0; i < n_ctrl_bool; i++) row[n_rec + n_ctrl_real + i] = ub[i] ? 1.0 : 0.0;
        if (k == steps) break;
        for (i = 0; i < n_to_p; i++) up[i] = to_p_gain[i] * ur[to_p_src[i]] + to_p_off[i];
        CHECK(fmu[1].set_real(fmu[1].c, to_p_vr, (size_t)n_to_p, up), "plant fmi2SetReal");
        CHECK(fmu[0].do_step(fmu[0].c, t, dt, fmi2True), "controller fmi2DoStep");
        CHECK(fmu[1].do_step(fmu[1].c, t, dt, fmi2True), "plant fmi2DoStep");
    }
    clock_gettime(CLOCK_MONOTONIC, &b);
    wall = (double)(b.tv_sec - a.tv_sec) + 1e-9 * (double)(b.tv_nsec - a.tv_nsec);
    printf("steps %ld wall_s %.9f steps_per_s %.1f\n", steps, wall, steps / wall);

    out = fopen(argv[2], "w");
    if (!out) die("cannot write %s", argv[2]);
    fprintf(out, "time");
    for (i = 0; i < n_rec; i++) fprintf(out, ",%s", to_c_name[rec[i]]);
    for (i = 0; i < n_ctrl_real; i++) fprintf(out, ",%s", ctrl_real_name[i]);
    for (i = 0; i < n_ctrl_bool; i++) fprintf(out, ",%s", ctrl_bool_name[i]);
    fprintf(out, "\n");
    for (k = 0; k <= steps; k++) {
        fprintf(out, "%.17g", t0 + (double)k * dt);
        for (i = 0; i < width; i++) fprintf(out, ",%.17g", rows[(size_t)k * (size_t)width + i]);
        fprintf(out, "\n");
    }
    fclose(out);
    free(rows);
    for (i = 0; i < 2; i++) {
        fmu[i].terminate(fmu[i].c);
        fmu[i].free_instance(fmu[i].c);
        dlclose(fmu[i].lib);
    }
    return 0;
}
