/*
 * The FMI 2.0 co-simulation functions, written once for every native model of this project.
 *
 * A model is one file implementing the hooks of fmi2_model.h; this file does everything FMI asks
 * around them: instances and their modes, logging, checks of value references, types,
 * causalities and call sequence, FMU states, doStep guards (mode, step size, communication point,
 * finite inputs, finite outputs). Nothing here knows which model it is built with, except through
 * model_vars.h (generated) and the hooks.
 *
 * Every refusal returns fmi2Error and logs why, in the words of the project's Python FMUs
 * (fmu_common/slavebase.py, fmu_common/guards.py), which refuse the same calls.
 *
 * No globals are written: every instance owns its state.
 */

#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define MODEL_VARS_DEFINE /* model_vars.h emits the MODEL_VARS table in this file only */
#include "fmi2_model.h"

#define MODEL MODEL_IDENTIFIER
#define MSG_LEN 512
#define STATE_MAGIC "FMI2Stat"
#define STATE_VERSION 1u
/* A doStep's communication point may differ from the instance's time by this much, relative to
 * the larger of |time| and the step size (fmu_common/guards.py: TIME_TOLERANCE): rounding of
 * t0 + k*h, of a running sum or of integer nanoseconds, never a lost or repeated step. */
#define TIME_TOLERANCE 1e-9

/* ------------------------------------------------------------------ instance */

typedef enum { MODE_INSTANTIATED, MODE_INIT, MODE_STEP, MODE_TERMINATED, MODE_ERROR } Mode;

static const char *mode_name(int mode)
{
    switch (mode) {
    case MODE_INSTANTIATED: return "instantiated";
    case MODE_INIT: return "initialization mode";
    case MODE_STEP: return "step mode";
    case MODE_TERMINATED: return "terminated";
    default: return "error (refused to initialize)";
    }
}

/* What the layer itself keeps of an FMU state (the model keeps the rest in its ModelData). */
typedef struct {
    int mode;
    double time; /* the start time, then the end of the last successful doStep: where the next starts */
    char refused[MSG_LEN]; /* why exitInitializationMode refused, or "" */
} LayerState;

/* An FMU state is this header followed by model_data_size bytes of ModelData, in one block
 * without pointers, so that it serializes as it is. */
typedef struct {
    char magic[8];
    uint32_t version;
    uint32_t size; /* of the whole block */
    char guid[64];
    LayerState s;
} StateHeader;

enum { CAT_WARNING = 1, CAT_DISCARD = 2, CAT_ERROR = 4, CAT_FATAL = 8, CAT_ALL = 16 };
static const char *const CATEGORIES[] = {"logStatusWarning", "logStatusDiscard", "logStatusError",
                                         "logStatusFatal", "logAll"};
#define N_CATEGORIES 5

typedef struct {
    LayerState s;
    ModelData *m;
    ModelData *saved; /* m before a call that may fail half-way: restored if it does */
    char *name;
    fmi2CallbackLogger logger;
    fmi2ComponentEnvironment env;
    int logging_on;
    unsigned categories;
} Instance;

static size_t state_size(void) { return sizeof(StateHeader) + model_data_size; }

static void default_state(Instance *c)
{
    memset(&c->s, 0, sizeof c->s); /* also the padding: serialized states are then deterministic */
    c->s.mode = MODE_INSTANTIATED;
    c->s.time = 0.0;
    memset(c->m, 0, model_data_size);
    model_set_start_values(c->m);
}

static void save_model(Instance *c) { memcpy(c->saved, c->m, model_data_size); }

static void restore_model(Instance *c) { memcpy(c->m, c->saved, model_data_size); }

/* ------------------------------------------------------------------ logging */

/* Python's repr(float): shortest round-trip digits, "1e-09", "0.0063", "20.0", "nan". */
void fmi2_py_repr(double v, char *out, size_t n)
{
    char buf[48], digits[24];
    int prec, exp10, nd = 0, neg;
    const char *q;
    size_t len = 0;
    if (isnan(v)) { snprintf(out, n, "nan"); return; }
    if (isinf(v)) { snprintf(out, n, v > 0 ? "inf" : "-inf"); return; }
    if (v == 0.0) { snprintf(out, n, signbit(v) ? "-0.0" : "0.0"); return; }
    for (prec = 1; prec <= 17; ++prec) {
        snprintf(buf, sizeof buf, "%.*e", prec - 1, v);
        if (strtod(buf, NULL) == v) break;
    }
    neg = buf[0] == '-';
    for (q = buf + neg; *q && *q != 'e'; ++q)
        if (*q >= '0' && *q <= '9') digits[nd++] = *q;
    digits[nd] = '\0';
    exp10 = atoi(q + 1);
    char res[64];
    if (neg) res[len++] = '-';
    if (exp10 < -4 || exp10 >= 16) {
        res[len++] = digits[0];
        if (nd > 1) {
            res[len++] = '.';
            memcpy(res + len, digits + 1, (size_t)(nd - 1));
            len += (size_t)(nd - 1);
        }
        len += (size_t)snprintf(res + len, sizeof res - len, "e%c%02d", exp10 < 0 ? '-' : '+', abs(exp10));
    } else if (exp10 >= 0) {
        int i;
        for (i = 0; i <= exp10; ++i) res[len++] = i < nd ? digits[i] : '0';
        res[len++] = '.';
        if (nd > exp10 + 1) {
            memcpy(res + len, digits + exp10 + 1, (size_t)(nd - exp10 - 1));
            len += (size_t)(nd - exp10 - 1);
        } else {
            res[len++] = '0';
        }
    } else {
        int i;
        res[len++] = '0';
        res[len++] = '.';
        for (i = 0; i < -exp10 - 1; ++i) res[len++] = '0';
        memcpy(res + len, digits, (size_t)nd);
        len += (size_t)nd;
    }
    res[len] = '\0';
    snprintf(out, n, "%s", res);
}

static unsigned category_bit(const char *category)
{
    int i;
    for (i = 0; i < N_CATEGORIES; ++i)
        if (strcmp(category, CATEGORIES[i]) == 0) return 1u << i;
    return 0;
}

/* Messages at warning level and above are always passed on (an error without its reason helps
 * nobody); others only with debug logging on and their category (or logAll) enabled. */
static void log_msg(const Instance *c, fmi2Status status, const char *fmt, ...)
{
    char msg[MSG_LEN], escaped[2 * MSG_LEN];
    const char *category;
    size_t i, j = 0;
    va_list ap;
    if (c == NULL || c->logger == NULL) return;
    switch (status) {
    case fmi2Warning: category = CATEGORIES[0]; break;
    case fmi2Discard: category = CATEGORIES[1]; break;
    case fmi2Error: category = CATEGORIES[2]; break;
    case fmi2Fatal: category = CATEGORIES[3]; break;
    default: category = CATEGORIES[4]; break;
    }
    if (status < fmi2Warning && !(c->logging_on && (c->categories & (category_bit(category) | CAT_ALL)))) return;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    /* The logger is printf-like: a '%' of the text must not be read as a conversion. */
    for (i = 0; msg[i] && j + 2 < sizeof escaped; ++i) {
        if (msg[i] == '%') escaped[j++] = '%';
        escaped[j++] = msg[i];
    }
    escaped[j] = '\0';
    c->logger(c->env, c->name, status, category, escaped);
}

#define CHECK_INSTANCE(c)                                                                                        \
    do {                                                                                                         \
        if ((c) == NULL) return fmi2Error;                                                                       \
    } while (0)

static fmi2Status bad_mode(const Instance *c, const char *function)
{
    log_msg(c, fmi2Error, MODEL ": %s is not allowed when the instance is %s", function, mode_name(c->s.mode));
    return fmi2Error;
}

/* ------------------------------------------------------------------ common functions */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component comp, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    Instance *c = (Instance *)comp;
    size_t i;
    unsigned mask = 0;
    CHECK_INSTANCE(c);
    if (nCategories > 0 && categories == NULL) {
        log_msg(c, fmi2Error, MODEL ": fmi2SetDebugLogging: %u categories but no array", (unsigned)nCategories);
        return fmi2Error;
    }
    for (i = 0; i < nCategories; ++i) {
        const unsigned bit = categories[i] ? category_bit(categories[i]) : 0;
        if (!bit) {
            log_msg(c, fmi2Error, MODEL ": fmi2SetDebugLogging: unknown log category \"%s\"",
                    categories[i] ? categories[i] : "(null)");
            return fmi2Error;
        }
        mask |= bit;
    }
    if (nCategories == 0) mask = CAT_WARNING | CAT_DISCARD | CAT_ERROR | CAT_FATAL | CAT_ALL;
    c->logging_on = loggingOn ? 1 : 0;
    if (loggingOn)
        c->categories = nCategories ? (c->categories | mask) : mask;
    else
        c->categories = nCategories ? (c->categories & ~mask) : 0;
    return fmi2OK;
}

static void free_instance(Instance *c)
{
    if (c == NULL) return;
    free(c->name);
    free(c->m);
    free(c->saved);
    free(c);
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    Instance tmp, *c;
    size_t len;
    (void)fmuResourceLocation;
    (void)visible;
    memset(&tmp, 0, sizeof tmp);
    tmp.name = (char *)(instanceName ? instanceName : MODEL);
    if (functions != NULL) {
        tmp.logger = functions->logger;
        tmp.env = functions->componentEnvironment;
    }
    if (instanceName == NULL || instanceName[0] == '\0') {
        log_msg(&tmp, fmi2Error, MODEL ": fmi2Instantiate: instanceName is missing");
        return NULL;
    }
    if (fmuType != fmi2CoSimulation) {
        log_msg(&tmp, fmi2Error, MODEL ": fmi2Instantiate: this FMU implements co-simulation only");
        return NULL;
    }
    if (fmuGUID == NULL || strcmp(fmuGUID, MODEL_GUID) != 0) {
        log_msg(&tmp, fmi2Error, MODEL ": fmi2Instantiate: GUID %s does not match this binary (%s)",
                fmuGUID ? fmuGUID : "(null)", MODEL_GUID);
        return NULL;
    }
    c = (Instance *)calloc(1, sizeof *c);
    len = strlen(instanceName);
    if (c != NULL) {
        c->name = (char *)malloc(len + 1);
        c->m = (ModelData *)calloc(1, model_data_size);
        c->saved = (ModelData *)calloc(1, model_data_size);
    }
    if (c == NULL || c->name == NULL || c->m == NULL || c->saved == NULL) {
        free_instance(c);
        log_msg(&tmp, fmi2Fatal, MODEL ": fmi2Instantiate: out of memory");
        return NULL;
    }
    memcpy(c->name, instanceName, len + 1);
    c->logger = tmp.logger;
    c->env = tmp.env;
    c->logging_on = loggingOn ? 1 : 0;
    c->categories = loggingOn ? (CAT_WARNING | CAT_DISCARD | CAT_ERROR | CAT_FATAL | CAT_ALL) : 0;
    default_state(c);
    log_msg(c, fmi2OK, MODEL ": instantiated (GUID %s)", MODEL_GUID);
    return c;
}

void fmi2FreeInstance(fmi2Component comp) { free_instance((Instance *)comp); }

fmi2Status fmi2SetupExperiment(fmi2Component comp, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    Instance *c = (Instance *)comp;
    (void)toleranceDefined; /* a model's tolerances, if any, are its own parameters */
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    CHECK_INSTANCE(c);
    if (c->s.mode != MODE_INSTANTIATED) return bad_mode(c, "fmi2SetupExperiment");
    if (!isfinite(startTime)) {
        char r[40];
        fmi2_py_repr(startTime, r, sizeof r);
        log_msg(c, fmi2Error, MODEL ": fmi2SetupExperiment: start time must be finite, got %s", r);
        return fmi2Error;
    }
    c->s.time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component comp)
{
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    if (c->s.mode != MODE_INSTANTIATED) return bad_mode(c, "fmi2EnterInitializationMode");
    c->s.mode = MODE_INIT;
    return fmi2OK;
}

static long non_finite_output(const Instance *c, double *value);

/* Refuse to initialize (until fmi2Reset) for the reason in msg. */
static fmi2Status refuse(Instance *c, const char *msg)
{
    snprintf(c->s.refused, sizeof c->s.refused, MODEL " refuses to initialize: %s", msg);
    c->s.mode = MODE_ERROR;
    log_msg(c, fmi2Error, "%s", c->s.refused);
    return fmi2Error;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component comp)
{
    Instance *c = (Instance *)comp;
    char msg[MODEL_MSG_LEN], r[40];
    double y;
    long bad;
    int rc;
    CHECK_INSTANCE(c);
    if (c->s.mode != MODE_INIT) return bad_mode(c, "fmi2ExitInitializationMode");
    msg[0] = '\0';
    save_model(c);
    rc = model_exit_initialization(c->m, c->s.time, msg, sizeof msg);
    if (rc != 0 && rc != MODEL_WARNING) return refuse(c, msg);
    if ((bad = non_finite_output(c, &y)) >= 0) { /* initial outputs the model computed */
        restore_model(c);
        fmi2_py_repr(y, r, sizeof r);
        snprintf(msg, sizeof msg, "output %s is %s", MODEL_VARS[bad].name, r);
        return refuse(c, msg);
    }
    c->s.mode = MODE_STEP;
    if (rc == MODEL_WARNING) {
        log_msg(c, fmi2Warning, MODEL ": %s", msg);
        log_msg(c, fmi2OK, MODEL ": initialized");
    } else {
        log_msg(c, fmi2OK, MODEL ": initialized%s%s", msg[0] ? ", " : "", msg);
    }
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component comp)
{
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    if (c->s.mode != MODE_STEP && c->s.mode != MODE_TERMINATED) return bad_mode(c, "fmi2Terminate");
    c->s.mode = MODE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component comp)
{
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    default_state(c);
    return fmi2OK;
}

/* ------------------------------------------------------------------ variables */

static fmi2Status check_vr(const Instance *c, fmi2ValueReference vr, char type, const char *function)
{
    if (vr >= MODEL_N_VARS) {
        log_msg(c, fmi2Error, MODEL ": %s: no variable with value reference %u", function, (unsigned)vr);
        return fmi2Error;
    }
    if (MODEL_VARS[vr].type != type) {
        log_msg(c, fmi2Error, MODEL ": %s: value reference %u (%s) is not of this type", function, (unsigned)vr,
                MODEL_VARS[vr].name);
        return fmi2Error;
    }
    return fmi2OK;
}

static fmi2Status check_array(const Instance *c, size_t nvr, const void *vr, const void *value, const char *fn)
{
    if (nvr > 0 && (vr == NULL || value == NULL)) {
        log_msg(c, fmi2Error, MODEL ": %s: NULL array for %u values", fn, (unsigned)nvr);
        return fmi2Error;
    }
    return fmi2OK;
}

/* May variable vr be set now? Inputs in any mode before termination; fixed parameters only
 * before exitInitializationMode, tunable ones also between steps (FMI 2.0 section 3.2.3);
 * anything else never. */
static fmi2Status check_settable(const Instance *c, fmi2ValueReference vr, const char *function)
{
    const char causality = MODEL_VARS[vr].causality;
    const int mode = c->s.mode;
    if (causality == 'i') {
        if (mode == MODE_INSTANTIATED || mode == MODE_INIT || mode == MODE_STEP) return fmi2OK;
    } else if (causality == 'p') {
        if (mode == MODE_INSTANTIATED || mode == MODE_INIT) return fmi2OK;
        if (MODEL_VARS[vr].variability == 't') {
            if (mode == MODE_STEP) return fmi2OK;
        } else {
            log_msg(c, fmi2Error, MODEL ": %s: parameter %s is fixed and can only be set before "
                    "fmi2ExitInitializationMode (the instance is %s)", function, MODEL_VARS[vr].name,
                    mode_name(mode));
            return fmi2Error;
        }
    } else {
        log_msg(c, fmi2Error, MODEL ": %s: %s is an output and cannot be set", function, MODEL_VARS[vr].name);
        return fmi2Error;
    }
    log_msg(c, fmi2Error, MODEL ": %s: %s cannot be set when the instance is %s", function,
            MODEL_VARS[vr].name, mode_name(mode));
    return fmi2Error;
}

fmi2Status fmi2GetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    Instance *c = (Instance *)comp;
    size_t k;
    CHECK_INSTANCE(c);
    if (check_array(c, nvr, vr, value, "fmi2GetReal") != fmi2OK) return fmi2Error;
    for (k = 0; k < nvr; ++k) {
        if (check_vr(c, vr[k], 'R', "fmi2GetReal") != fmi2OK) return fmi2Error;
        if (model_get_real(c->m, vr[k], &value[k]) != 0) {
            log_msg(c, fmi2Error, MODEL ": fmi2GetReal: value reference %u is not readable", (unsigned)vr[k]);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    Instance *c = (Instance *)comp;
    size_t k;
    CHECK_INSTANCE(c);
    if (check_array(c, nvr, vr, value, "fmi2GetInteger") != fmi2OK) return fmi2Error;
    for (k = 0; k < nvr; ++k) {
        if (check_vr(c, vr[k], 'I', "fmi2GetInteger") != fmi2OK) return fmi2Error;
        if (model_get_integer(c->m, vr[k], &value[k]) != 0) {
            log_msg(c, fmi2Error, MODEL ": fmi2GetInteger: value reference %u is not readable", (unsigned)vr[k]);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    Instance *c = (Instance *)comp;
    size_t k;
    CHECK_INSTANCE(c);
    if (check_array(c, nvr, vr, value, "fmi2GetBoolean") != fmi2OK) return fmi2Error;
    for (k = 0; k < nvr; ++k) {
        if (check_vr(c, vr[k], 'B', "fmi2GetBoolean") != fmi2OK) return fmi2Error;
        if (model_get_boolean(c->m, vr[k], &value[k]) != 0) {
            log_msg(c, fmi2Error, MODEL ": fmi2GetBoolean: value reference %u is not readable", (unsigned)vr[k]);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

/* No model has String variables (the generator refuses them): this only reports a wrong value
 * reference or type, as FMI asks. */

fmi2Status fmi2GetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    Instance *c = (Instance *)comp;
    size_t k;
    CHECK_INSTANCE(c);
    if (check_array(c, nvr, vr, value, "fmi2GetString") != fmi2OK) return fmi2Error;
    for (k = 0; k < nvr; ++k)
        if (check_vr(c, vr[k], 'S', "fmi2GetString") != fmi2OK) return fmi2Error;
    return fmi2OK;
}

fmi2Status fmi2SetReal(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    Instance *c = (Instance *)comp;
    size_t k;
    CHECK_INSTANCE(c);
    if (check_array(c, nvr, vr, value, "fmi2SetReal") != fmi2OK) return fmi2Error;
    for (k = 0; k < nvr; ++k) { /* check all first: a refused call changes nothing */
        if (check_vr(c, vr[k], 'R', "fmi2SetReal") != fmi2OK) return fmi2Error;
        if (check_settable(c, vr[k], "fmi2SetReal") != fmi2OK) return fmi2Error;
    }
    save_model(c);
    for (k = 0; k < nvr; ++k) {
        if (model_set_real(c->m, vr[k], value[k]) != 0) {
            restore_model(c);
            log_msg(c, fmi2Error, MODEL ": fmi2SetReal: value reference %u is not settable", (unsigned)vr[k]);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    Instance *c = (Instance *)comp;
    size_t k;
    CHECK_INSTANCE(c);
    if (check_array(c, nvr, vr, value, "fmi2SetInteger") != fmi2OK) return fmi2Error;
    for (k = 0; k < nvr; ++k) {
        if (check_vr(c, vr[k], 'I', "fmi2SetInteger") != fmi2OK) return fmi2Error;
        if (check_settable(c, vr[k], "fmi2SetInteger") != fmi2OK) return fmi2Error;
    }
    save_model(c);
    for (k = 0; k < nvr; ++k) {
        if (model_set_integer(c->m, vr[k], value[k]) != 0) {
            restore_model(c);
            log_msg(c, fmi2Error, MODEL ": fmi2SetInteger: value reference %u is not settable", (unsigned)vr[k]);
            return fmi2Error;
        }
    }
    return fmi2OK;
}

/* Boolean variables are outputs or locals only (the generator refuses Boolean inputs and
 * parameters), so no Boolean is ever settable: this reports why. */
fmi2Status fmi2SetBoolean(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    Instance *c = (Instance *)comp;
    size_t k;
    CHECK_INSTANCE(c);
    if (check_array(c, nvr, vr, value, "fmi2SetBoolean") != fmi2OK) return fmi2Error;
    for (k = 0; k < nvr; ++k) {
        if (check_vr(c, vr[k], 'B', "fmi2SetBoolean") != fmi2OK) return fmi2Error;
        if (check_settable(c, vr[k], "fmi2SetBoolean") != fmi2OK) return fmi2Error;
    }
    if (nvr > 0) {
        log_msg(c, fmi2Error, MODEL ": fmi2SetBoolean: value reference %u is not settable", (unsigned)vr[0]);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2SetString(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    Instance *c = (Instance *)comp;
    size_t k;
    CHECK_INSTANCE(c);
    if (check_array(c, nvr, vr, value, "fmi2SetString") != fmi2OK) return fmi2Error;
    for (k = 0; k < nvr; ++k)
        if (check_vr(c, vr[k], 'S', "fmi2SetString") != fmi2OK) return fmi2Error;
    return fmi2OK;
}

/* ------------------------------------------------------------------ FMU state */

static StateHeader *new_state(void) { return (StateHeader *)calloc(1, state_size()); }

static unsigned char *payload(StateHeader *h) { return (unsigned char *)h + sizeof *h; }

static int state_ok(const StateHeader *h)
{
    return memcmp(h->magic, STATE_MAGIC, sizeof h->magic) == 0 && h->version == STATE_VERSION &&
           h->size == (uint32_t)state_size() && strncmp(h->guid, MODEL_GUID, sizeof h->guid) == 0;
}

fmi2Status fmi2GetFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate)
{
    Instance *c = (Instance *)comp;
    StateHeader *h;
    CHECK_INSTANCE(c);
    if (FMUstate == NULL) {
        log_msg(c, fmi2Error, MODEL ": fmi2GetFMUstate: NULL pointer");
        return fmi2Error;
    }
    h = (StateHeader *)*FMUstate; /* non-NULL: a state of ours to overwrite */
    if (h == NULL) h = new_state();
    if (h == NULL) {
        log_msg(c, fmi2Error, MODEL ": fmi2GetFMUstate: out of memory");
        return fmi2Error;
    }
    memset(h, 0, state_size());
    memcpy(h->magic, STATE_MAGIC, sizeof h->magic);
    h->version = STATE_VERSION;
    h->size = (uint32_t)state_size();
    snprintf(h->guid, sizeof h->guid, "%s", MODEL_GUID);
    memcpy(&h->s, &c->s, sizeof h->s);
    memcpy(payload(h), c->m, model_data_size); /* copied, never read in place: no alignment needed */
    *FMUstate = h;
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component comp, fmi2FMUstate FMUstate)
{
    Instance *c = (Instance *)comp;
    StateHeader *h = (StateHeader *)FMUstate;
    CHECK_INSTANCE(c);
    if (h == NULL || !state_ok(h)) {
        log_msg(c, fmi2Error, MODEL ": fmi2SetFMUstate: not a state of this FMU");
        return fmi2Error;
    }
    memcpy(&c->s, &h->s, sizeof c->s);
    memcpy(c->m, payload(h), model_data_size);
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component comp, fmi2FMUstate *FMUstate)
{
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    if (FMUstate == NULL) return fmi2OK;
    free(*FMUstate);
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component comp, fmi2FMUstate FMUstate, size_t *size)
{
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    if (FMUstate == NULL || size == NULL) {
        log_msg(c, fmi2Error, MODEL ": fmi2SerializedFMUstateSize: NULL pointer");
        return fmi2Error;
    }
    *size = state_size();
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component comp, fmi2FMUstate FMUstate, fmi2Byte serializedState[],
                                 size_t size)
{
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    if (FMUstate == NULL || serializedState == NULL || size < state_size() ||
        !state_ok((const StateHeader *)FMUstate)) {
        log_msg(c, fmi2Error, MODEL ": fmi2SerializeFMUstate: bad state or buffer of %u bytes (need %u)",
                (unsigned)size, (unsigned)state_size());
        return fmi2Error;
    }
    memcpy(serializedState, FMUstate, state_size());
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component comp, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    Instance *c = (Instance *)comp;
    StateHeader *h;
    CHECK_INSTANCE(c);
    if (serializedState == NULL || FMUstate == NULL || size != state_size()) {
        log_msg(c, fmi2Error, MODEL ": fmi2DeSerializeFMUstate: %u bytes are not a state of this FMU (%u)",
                (unsigned)size, (unsigned)state_size());
        return fmi2Error;
    }
    h = (StateHeader *)malloc(state_size());
    if (h == NULL) {
        log_msg(c, fmi2Error, MODEL ": fmi2DeSerializeFMUstate: out of memory");
        return fmi2Error;
    }
    memcpy(h, serializedState, state_size());
    if (!state_ok(h)) {
        free(h);
        log_msg(c, fmi2Error, MODEL ": fmi2DeSerializeFMUstate: not a state of this FMU (other build or version)");
        return fmi2Error;
    }
    if (*FMUstate != NULL) free(*FMUstate);
    *FMUstate = h;
    return fmi2OK;
}

/* ------------------------------------------------------------------ co-simulation */

/* The first non-finite Real input, or -1. Inputs are checked here, once for all models, as the
 * project's Python FMUs check theirs: a NaN torque would otherwise integrate into a NaN state. */
static long non_finite_input(const Instance *c, double *value)
{
    size_t k;
    for (k = 0; k < MODEL_N_REAL_INPUTS; ++k) { /* ascending: the first, as a scan of all would find */
        const fmi2ValueReference vr = MODEL_REAL_INPUTS[k];
        if (model_get_real(c->m, vr, value) == 0 && !isfinite(*value)) return (long)vr;
    }
    return -1;
}

/* The first non-finite Real output, or -1: no step (and no initialization) may end with one, as
 * in the Python FMUs (a NaN or inf passed on with fmi2OK would only fail somewhere else). */
static long non_finite_output(const Instance *c, double *value)
{
    size_t k;
    for (k = 0; k < MODEL_N_REAL_OUTPUTS; ++k) { /* ascending: the first, as a scan of all would find */
        const fmi2ValueReference vr = MODEL_REAL_OUTPUTS[k];
        if (model_get_real(c->m, vr, value) == 0 && !isfinite(*value)) return (long)vr;
    }
    return -1;
}

/* Is t the instance's time, within the rounding of TIME_TOLERANCE (fmu_common/guards.py: on_time)? */
static int on_time(double t, double expected, double h)
{
    const double a = fabs(expected);
    return fabs(t - expected) <= TIME_TOLERANCE * (a > h ? a : h);
}

fmi2Status fmi2DoStep(fmi2Component comp, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    Instance *c = (Instance *)comp;
    char r[40], r2[40], msg[MODEL_MSG_LEN];
    double u;
    long bad;
    int rc;
    (void)noSetFMUStatePriorToCurrentPoint;
    CHECK_INSTANCE(c);
    if (c->s.refused[0]) {
        log_msg(c, fmi2Error, "%s", c->s.refused);
        return fmi2Error;
    }
    if (c->s.mode != MODE_STEP) return bad_mode(c, "fmi2DoStep");
    if (!(isfinite(communicationStepSize) && communicationStepSize > 0.0)) {
        fmi2_py_repr(communicationStepSize, r, sizeof r);
        log_msg(c, fmi2Error, MODEL ": step size must be > 0 s, got %s", r);
        return fmi2Error;
    }
    if (!on_time(currentCommunicationPoint, c->s.time, communicationStepSize)) {
        fmi2_py_repr(currentCommunicationPoint, r, sizeof r);
        fmi2_py_repr(c->s.time, r2, sizeof r2);
        log_msg(c, fmi2Error, MODEL ": fmi2DoStep from t = %s s, but the instance is at t = %s s (the end of the "
                "last step, or the start time)", r, r2);
        return fmi2Error;
    }
    if ((bad = non_finite_input(c, &u)) >= 0) {
        fmi2_py_repr(u, r, sizeof r);
        log_msg(c, fmi2Error, MODEL ": input %s is %s at t = %g s", MODEL_VARS[bad].name, r,
                currentCommunicationPoint);
        return fmi2Error;
    }
    save_model(c);
    msg[0] = '\0';
    rc = model_do_step(c->m, currentCommunicationPoint, communicationStepSize, msg, sizeof msg);
    if (rc != 0 && rc != MODEL_WARNING) {
        restore_model(c);
        log_msg(c, fmi2Error, MODEL ": %s", msg);
        return fmi2Error;
    }
    if ((bad = non_finite_output(c, &u)) >= 0) {
        restore_model(c);
        fmi2_py_repr(u, r, sizeof r);
        log_msg(c, fmi2Error, MODEL ": output %s is %s after the step at t = %g s", MODEL_VARS[bad].name, r,
                currentCommunicationPoint);
        return fmi2Error;
    }
    c->s.time = currentCommunicationPoint + communicationStepSize;
    if (rc == MODEL_WARNING) log_msg(c, fmi2Warning, MODEL ": %s", msg); /* status fmi2OK, as in the Python FMUs */
    return fmi2OK;
}

fmi2Status fmi2GetRealStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Real *value)
{
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    if (s == fmi2LastSuccessfulTime && value != NULL) {
        *value = c->s.time;
        return fmi2OK;
    }
    log_msg(c, fmi2Error, MODEL ": fmi2GetRealStatus: only fmi2LastSuccessfulTime is supported");
    return fmi2Error;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Boolean *value)
{
    Instance *c = (Instance *)comp;
    CHECK_INSTANCE(c);
    if (s == fmi2Terminated && value != NULL) {
        *value = fmi2False; /* no model asks to stop */
        return fmi2OK;
    }
    log_msg(c, fmi2Error, MODEL ": fmi2GetBooleanStatus: only fmi2Terminated is supported");
    return fmi2Error;
}

/* ------------------------------------------------------------------ not supported */

#define UNSUPPORTED(fn)                                                                                          \
    do {                                                                                                         \
        Instance *c_ = (Instance *)comp;                                                                         \
        CHECK_INSTANCE(c_);                                                                                      \
        log_msg(c_, fmi2Error, MODEL ": " fn " is not supported by this co-simulation FMU");                    \
        return fmi2Error;                                                                                        \
    } while (0)

fmi2Status fmi2GetStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Status *value)
{
    (void)s; (void)value;
    UNSUPPORTED("fmi2GetStatus (no asynchronous doStep)");
}

fmi2Status fmi2GetIntegerStatus(fmi2Component comp, const fmi2StatusKind s, fmi2Integer *value)
{
    (void)s; (void)value;
    UNSUPPORTED("fmi2GetIntegerStatus");
}

fmi2Status fmi2GetStringStatus(fmi2Component comp, const fmi2StatusKind s, fmi2String *value)
{
    (void)s; (void)value;
    UNSUPPORTED("fmi2GetStringStatus");
}

fmi2Status fmi2CancelStep(fmi2Component comp) { UNSUPPORTED("fmi2CancelStep (no asynchronous doStep)"); }

fmi2Status fmi2SetRealInputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    UNSUPPORTED("fmi2SetRealInputDerivatives (canInterpolateInputs is false)");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component comp, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    (void)vr; (void)nvr; (void)order; (void)value;
    UNSUPPORTED("fmi2GetRealOutputDerivatives (maxOutputDerivativeOrder is 0)");
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component comp, const fmi2ValueReference vUnknown_ref[],
                                        size_t nUnknown, const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    UNSUPPORTED("fmi2GetDirectionalDerivative");
}

/* Model Exchange only */
fmi2Status fmi2EnterEventMode(fmi2Component comp) { UNSUPPORTED("fmi2EnterEventMode (Model Exchange)"); }

fmi2Status fmi2NewDiscreteStates(fmi2Component comp, fmi2EventInfo *eventInfo)
{
    (void)eventInfo;
    UNSUPPORTED("fmi2NewDiscreteStates (Model Exchange)");
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component comp)
{
    UNSUPPORTED("fmi2EnterContinuousTimeMode (Model Exchange)");
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component comp, fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode, fmi2Boolean *terminateSimulation)
{
    (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation;
    UNSUPPORTED("fmi2CompletedIntegratorStep (Model Exchange)");
}

fmi2Status fmi2SetTime(fmi2Component comp, fmi2Real time)
{
    (void)time;
    UNSUPPORTED("fmi2SetTime (Model Exchange)");
}

fmi2Status fmi2SetContinuousStates(fmi2Component comp, const fmi2Real x[], size_t nx)
{
    (void)x; (void)nx;
    UNSUPPORTED("fmi2SetContinuousStates (Model Exchange)");
}

fmi2Status fmi2GetDerivatives(fmi2Component comp, fmi2Real derivatives[], size_t nx)
{
    (void)derivatives; (void)nx;
    UNSUPPORTED("fmi2GetDerivatives (Model Exchange)");
}

fmi2Status fmi2GetEventIndicators(fmi2Component comp, fmi2Real eventIndicators[], size_t ni)
{
    (void)eventIndicators; (void)ni;
    UNSUPPORTED("fmi2GetEventIndicators (Model Exchange)");
}

fmi2Status fmi2GetContinuousStates(fmi2Component comp, fmi2Real x[], size_t nx)
{
    (void)x; (void)nx;
    UNSUPPORTED("fmi2GetContinuousStates (Model Exchange)");
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component comp, fmi2Real x_nominal[], size_t nx)
{
    (void)x_nominal; (void)nx;
    UNSUPPORTED("fmi2GetNominalsOfContinuousStates (Model Exchange)");
}
