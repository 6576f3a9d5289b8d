/*
 * A minimal FMI 2.0 co-simulation host in C, for tests: no Python in the process.
 *
 *   fmi2_host LIBRARY RESOURCE_URI GUID STEP N_STEPS [s VR=VALUE ...] [o VR ...]
 *
 * Loads LIBRARY (the FMU's binaries/<platform>/<id>.so) with dlopen, instantiates a
 * co-simulation slave, sets the Real start values "s VR=VALUE" in initialization mode, runs
 * N_STEPS doSteps of STEP seconds from t = 0 and prints one CSV row per communication point
 * (t, then the Real outputs "o VR" in the order given), the first after initialization.
 * Exit status: 0, 1 on an FMI error (the message on stderr), 2 on bad arguments.
 */
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...)
{
    va_list ap;
    (void)env;
    fprintf(stderr, "[%s %d %s] ", name, (int)status, category);
    va_start(ap, message);
    vfprintf(stderr, message, ap);
    va_end(ap);
    fputc('\n', stderr);
}

#define LOAD(name)                                                                    \
    name##TYPE *name = (name##TYPE *)dlsym(lib, #name);                              \
    if (!name) { fprintf(stderr, "missing symbol %s\n", #name); return 1; }

#define CHECK(call)                                                                   \
    if ((call) > fmi2Warning) { fprintf(stderr, "%s failed\n", #call); return 1; }

int main(int argc, char **argv)
{
    if (argc < 6) { fprintf(stderr, "usage: %s LIBRARY RESOURCE_URI GUID STEP N_STEPS [s VR=VALUE ...] [o VR ...]\n", argv[0]); return 2; }
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { fprintf(stderr, "dlopen: %s\n", dlerror()); return 1; }
    LOAD(fmi2Instantiate) LOAD(fmi2SetupExperiment) LOAD(fmi2EnterInitializationMode)
    LOAD(fmi2ExitInitializationMode) LOAD(fmi2SetReal) LOAD(fmi2GetReal) LOAD(fmi2DoStep)
    LOAD(fmi2Terminate) LOAD(fmi2FreeInstance)
    const double h = atof(argv[4]);
    const long n = atol(argv[5]);
    fmi2ValueReference set_vr[256], out_vr[256];
    fmi2Real set_value[256], out_value[256];
    size_t n_set = 0, n_out = 0;
    for (int i = 6; i + 1 < argc; i += 2) {
        if (n_set >= 256 || n_out >= 256) return 2;
        if (strcmp(argv[i], "s") == 0) {
            char *eq = strchr(argv[i + 1], '=');
            if (!eq) return 2;
            set_vr[n_set] = (fmi2ValueReference)strtoul(argv[i + 1], NULL, 10);
            set_value[n_set++] = strtod(eq + 1, NULL);
        } else if (strcmp(argv[i], "o") == 0) {
            out_vr[n_out++] = (fmi2ValueReference)strtoul(argv[i + 1], NULL, 10);
        } else {
            return 2;
        }
    }
    fmi2CallbackFunctions cb = {logger, calloc, free, NULL, NULL};
    fmi2Component c = fmi2Instantiate("host", fmi2CoSimulation, argv[3], argv[2], &cb, fmi2False, fmi2False);
    if (!c) { fprintf(stderr, "fmi2Instantiate failed\n"); return 1; }
    CHECK(fmi2SetupExperiment(c, fmi2False, 0.0, 0.0, fmi2False, 0.0))
    CHECK(fmi2EnterInitializationMode(c))
    if (n_set) CHECK(fmi2SetReal(c, set_vr, n_set, set_value))
    CHECK(fmi2ExitInitializationMode(c))
    for (long k = 0; k <= n; ++k) {
        if (k > 0) CHECK(fmi2DoStep(c, (k - 1) * h, h, fmi2True))
        if (n_out) CHECK(fmi2GetReal(c, out_vr, n_out, out_value))
        printf("%.17g", k * h);
        for (size_t j = 0; j < n_out; ++j) printf(",%.17g", out_value[j]);
        putchar('\n');
    }
    CHECK(fmi2Terminate(c))
    fmi2FreeInstance(c);
    return 0;
}
