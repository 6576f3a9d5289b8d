/*
 * A tiny FMI 2.0 co-simulation FMU for the tests of `cosim check` (tests/test_check_native.py builds
 * it, once per defect, and writes its modelDescription.xml).
 *
 * x' = 1 + u - x (explicit Euler inside fmi2DoStep), y = x; value references 0 y (output),
 * 1 u (input), 2 x (local). The defects, one -D macro each:
 *   USE_LIBM            y = acos(cos(x)) (= x for 0 <= x <= pi): needs libm, to be linked with -lm or not
 *   NULL_ENV_LOGGER     the logger gets NULL instead of the componentEnvironment given to fmi2Instantiate
 *   CRASH_IN_DESERIALIZE, CRASH_IN_RESET   a NULL dereference in that function
 *   HANG_IN_RESET       fmi2Reset never returns
 *   BROKEN_SET_STATE    fmi2SetFMUstate restores x + 1 instead of x
 *   NO_REFUSE           fmi2DoStep outside the stepping state returns fmi2OK instead of fmi2Error
 *   HANG_WRONG_STATE    fmi2DoStep outside the stepping state never returns
 *   LEAK_IN_FREE        fmi2FreeInstance does not give its allocateMemory block back to freeMemory
 */
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#ifdef USE_LIBM
#include <math.h>
#endif

enum { INSTANTIATED, INIT_MODE, STEPPING, TERMINATED };

typedef struct {
    double y, u, x;
    int phase;
    fmi2CallbackFunctions cb;
    fmi2String name;
    fmi2Boolean logging;
    char *scratch; /* from the host's allocateMemory, to be given back by fmi2FreeInstance */
} Inst;

static void say(Inst *m, fmi2Status status, const char *text)
{
#ifdef NULL_ENV_LOGGER
    m->cb.logger(NULL, m->name, status, "logAll", "%s", text);
#else
    m->cb.logger(m->cb.componentEnvironment, m->name, status, "logAll", "%s", text);
#endif
}

static void crash(void)
{
    volatile int *volatile p = NULL; /* volatile both: the compiler may not drop the store as undefined */
    *p = 1;
}

static void outputs(Inst *m)
{
#ifdef USE_LIBM
    m->y = acos(cos(m->x));
#else
    m->y = m->x;
#endif
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid, fmi2String uri,
                              const fmi2CallbackFunctions *cb, fmi2Boolean visible, fmi2Boolean logging)
{
    (void)guid; (void)uri; (void)visible;
    if (type != fmi2CoSimulation || !cb || !cb->logger) return NULL;
    Inst *m = calloc(1, sizeof *m);
    m->cb = *cb;
    m->name = name;
    m->logging = logging;
    m->scratch = cb->allocateMemory(16, 1);
    if (logging) say(m, fmi2OK, "instantiated");
    return m;
}

void fmi2FreeInstance(fmi2Component c)
{
    Inst *m = c;
#ifndef LEAK_IN_FREE
    m->cb.freeMemory(m->scratch);
#endif
    free(m);
}

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[])
{
    (void)n; (void)cat;
    ((Inst *)c)->logging = on;
    return fmi2OK;
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol_def, fmi2Real tol, fmi2Real start,
                               fmi2Boolean stop_def, fmi2Real stop)
{
    (void)c; (void)tol_def; (void)tol; (void)start; (void)stop_def; (void)stop;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    Inst *m = c;
    m->phase = INIT_MODE;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    Inst *m = c;
    m->phase = STEPPING;
    outputs(m);
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    ((Inst *)c)->phase = TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c)
{
#ifdef CRASH_IN_RESET
    crash();
#endif
#ifdef HANG_IN_RESET
    for (volatile int forever = 1; forever;) {
    }
#endif
    Inst *m = c;
    m->x = m->u = m->y = 0.0;
    m->phase = INSTANTIATED;
    return fmi2OK;
}

static double *slot(Inst *m, fmi2ValueReference vr)
{
    return vr == 0 ? &m->y : vr == 1 ? &m->u : vr == 2 ? &m->x : NULL;
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[])
{
    for (size_t i = 0; i < n; i++) {
        double *p = slot(c, vr[i]);
        if (!p) return fmi2Error;
        v[i] = *p;
    }
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[])
{
    for (size_t i = 0; i < n; i++) {
        if (vr[i] != 1) return fmi2Error;
        ((Inst *)c)->u = v[i];
    }
    return fmi2OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior)
{
    Inst *m = c;
    (void)t; (void)no_prior;
    if (m->phase != STEPPING) {
#ifdef HANG_WRONG_STATE
        for (volatile int forever = 1; forever;) {
        }
#endif
#ifndef NO_REFUSE
        say(m, fmi2Error, "fmi2DoStep: not allowed outside the stepping state");
        return fmi2Error;
#endif
    }
    m->x += h * (1.0 + m->u - m->x);
    outputs(m);
    return fmi2OK;
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *s)
{
    Inst *copy = *s ? *s : malloc(sizeof *copy);
    memcpy(copy, c, sizeof *copy);
    *s = copy;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate s)
{
    Inst *m = c;
    m->x = ((Inst *)s)->x;
    m->u = ((Inst *)s)->u;
    m->phase = ((Inst *)s)->phase;
#ifdef BROKEN_SET_STATE
    m->x += 1.0;
#endif
    outputs(m);
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *s)
{
    (void)c;
    free(*s);
    *s = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate s, size_t *size)
{
    (void)c; (void)s;
    *size = 3 * sizeof(double) + sizeof(int);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate s, fmi2Byte buf[], size_t size)
{
    (void)c; (void)size;
    Inst *m = s;
    memcpy(buf, &m->y, 3 * sizeof(double));
    memcpy(buf + 3 * sizeof(double), &m->phase, sizeof(int));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte buf[], size_t size, fmi2FMUstate *s)
{
    (void)size;
#ifdef CRASH_IN_DESERIALIZE
    crash();
#endif
    Inst *copy = malloc(sizeof *copy);
    memcpy(copy, c, sizeof *copy);
    memcpy(&copy->y, buf, 3 * sizeof(double));
    memcpy(&copy->phase, buf + 3 * sizeof(double), sizeof(int));
    *s = copy;
    return fmi2OK;
}

/* Not supported by this FMU (its modelDescription says so); present because FMI 2.0 requires every function. */
fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[])
{ (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[])
{ (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[])
{ (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[])
{ (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[])
{ (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[])
{ (void)c; (void)vr; (void)v; return n ? fmi2Error : fmi2OK; }
fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu,
                                        const fmi2ValueReference z[], size_t nz, const fmi2Real du[], fmi2Real dz[])
{ (void)c; (void)u; (void)nu; (void)z; (void)nz; (void)du; (void)dz; return fmi2Error; }
fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], const fmi2Real v[])
{ (void)c; (void)vr; (void)n; (void)order; (void)v; return fmi2Error; }
fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                        const fmi2Integer order[], fmi2Real v[])
{ (void)c; (void)vr; (void)n; (void)order; (void)v; return fmi2Error; }
fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }
fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *v)
{ (void)c; (void)s; (void)v; return fmi2Discard; }
fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *v)
{ (void)c; (void)s; (void)v; return fmi2Discard; }
fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *v)
{ (void)c; (void)s; (void)v; return fmi2Discard; }
fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v)
{ (void)c; (void)s; (void)v; return fmi2Discard; }
fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *v)
{ (void)c; (void)s; (void)v; return fmi2Discard; }
