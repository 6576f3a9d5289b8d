/*
 * The native probe of `cosim check`: loads an FMI 2.0 co-simulation FMU as a C host does and runs
 * the battery's binary rows on it, in one process per FMU.
 *
 *   cosim_check_probe PLAN
 *
 * PLAN is a text file written by cosim/check/battery.py, one "key<TAB>value..." a line:
 *   lib PATH | libpython PATH | uri URI | guid GUID | name NAME | start T | step H | nsteps N |
 *   get 0/1 | ser 0/1 | result PATH | out VR NAME | rec VR NAME | inp VR NAME (the inputs, before:) |
 *   intable N PATH (N rows of time and the inputs, float64) |
 *   limit S (seconds a row may take: the probe ends itself with exit status 124 after it; the wrong-state
 *   row gets at most WRONG_STATE_LIMIT) |
 *   row NAME (the rows to run, in order: load instantiate lifecycle reset state short-run wrong-state)
 * The output is JSON lines on stdout:
 *   {"call": "fmi2DoStep(t=0, h=0.01)"}     before every FMI call, flushed before the call is made,
 *                                           so a parent whose probe died knows the call it died in;
 *   {"row": NAME, "status": S, "rule": R, "time_s": T, "detail": D}   one per row run (R a key the
 *                                           parent maps, T the row's wall time in s);
 *   {"log": N, "bad_env": K, "first_bad": D, "allocs": A, "leaked": L, "first_leak": E}
 *                                           the logger's and allocateMemory's tally after every row
 *                                           (L blocks still allocated after fmi2FreeInstance);
 *   {"fatal": CALL}                                      an fmi2Fatal: nothing more is called here.
 * Linked with libc and libdl only (no libm): an FMU that needs libm without declaring it fails to
 * load here as in any C host. Exit status 0, 2 on a bad plan.
 */
#include <dlfcn.h>
#include <signal.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

#include "fmi2FunctionTypes.h"

enum { PASS, INFO, WARN, FAIL, SKIP };
static const char *STATUS[] = {"PASS", "INFO", "WARN", "FAIL", "SKIP"};

/* ------------------------------------------------------------------ the plan */

typedef struct {
    size_t n;
    fmi2ValueReference *vr;
    char **name;
} VarList;

static char *lib_path, *libpython, *uri = "", *guid = "", *inst_name = "cosim_check", *result_path;
static double t_start = 0.0, h_step = 1e-3;
static long n_short = 10;
static int can_get, can_ser;
static unsigned row_limit = 300;   /* s a row may take (alarm); 0: no limit */
enum { WRONG_STATE_LIMIT = 5 };    /* an FMU refuses such a call at once, or hangs in it */
static VarList outs, recs, inps;
static size_t n_in_rows;
static double *in_table; /* n_in_rows x (1 + inps.n) */
static char *rows[16];
static int n_rows;

static void add_var(VarList *l, char *rest)
{
    char *tab = strchr(rest, '\t');
    l->vr = realloc(l->vr, (l->n + 1) * sizeof *l->vr);
    l->name = realloc(l->name, (l->n + 1) * sizeof *l->name);
    l->vr[l->n] = (fmi2ValueReference)strtoul(rest, NULL, 10);
    l->name[l->n] = strdup(tab ? tab + 1 : rest);
    l->n++;
}

static int read_plan(const char *path)
{
    FILE *f = fopen(path, "r");
    char line[65536];
    if (!f) return 0;
    while (fgets(line, sizeof line, f)) {
        line[strcspn(line, "\r\n")] = 0;
        char *tab = strchr(line, '\t');
        if (!tab) continue;
        *tab = 0;
        char *key = line, *v = tab + 1;
        if (!strcmp(key, "lib")) lib_path = strdup(v);
        else if (!strcmp(key, "libpython")) libpython = strdup(v);
        else if (!strcmp(key, "uri")) uri = strdup(v);
        else if (!strcmp(key, "guid")) guid = strdup(v);
        else if (!strcmp(key, "name")) inst_name = strdup(v);
        else if (!strcmp(key, "start")) t_start = strtod(v, NULL);
        else if (!strcmp(key, "step")) h_step = strtod(v, NULL);
        else if (!strcmp(key, "nsteps")) n_short = strtol(v, NULL, 10);
        else if (!strcmp(key, "get")) can_get = atoi(v);
        else if (!strcmp(key, "ser")) can_ser = atoi(v);
        else if (!strcmp(key, "result")) result_path = strdup(v);
        else if (!strcmp(key, "limit")) row_limit = (unsigned)strtoul(v, NULL, 10);
        else if (!strcmp(key, "out")) add_var(&outs, v);
        else if (!strcmp(key, "rec")) add_var(&recs, v);
        else if (!strcmp(key, "inp")) add_var(&inps, v);
        else if (!strcmp(key, "intable")) { /* N<TAB>PATH: N rows of 1 + inputs float64, row by row */
            char *path_part = strchr(v, '\t');
            size_t n = strtoul(v, NULL, 10), w = 1 + inps.n;
            FILE *t = path_part ? fopen(path_part + 1, "rb") : NULL;
            in_table = malloc((n ? n : 1) * w * sizeof(double));
            n_in_rows = t ? fread(in_table, w * sizeof(double), n, t) : 0;
            if (t) fclose(t);
        } else if (!strcmp(key, "row") && n_rows < 16) rows[n_rows++] = strdup(v);
    }
    fclose(f);
    return lib_path != NULL;
}

/* ------------------------------------------------------------------ output */

static void json_str(FILE *f, const char *s)
{
    fputc('"', f);
    for (; s && *s; s++) {
        unsigned char c = (unsigned char)*s;
        if (c == '"' || c == '\\') fprintf(f, "\\%c", c);
        else if (c == '\n') fputs("\\n", f);
        else if (c == '\t') fputs("\\t", f);
        else if (c < 0x20) fprintf(f, "\\u%04x", c);
        else fputc(c, f);
    }
    fputc('"', f);
}

/* The shortest text that reads back as the same double, as Python's repr writes it ("7.0"). */
static const char *num(double x, char *buf)
{
    if (x != x) return "nan";
    for (int p = 1; p <= 17; p++) {
        snprintf(buf, 40, "%.*g", p, x);
        if (strtod(buf, NULL) == x) break;
    }
    if (!strpbrk(buf, ".eni")) strcat(buf, ".0");
    return buf;
}

static char g_call[512];           /* the call being made */
static long g_log_n, g_bad_env;     /* messages logged; how many with a wrong componentEnvironment */
static char g_first_bad[512];
static char g_last_msg[1024];       /* the last message of status fmi2Warning or worse */
static void *g_env;                 /* the componentEnvironment given to the instance alive */
static int g_fatal;

static void announce(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(g_call, sizeof g_call, fmt, ap);
    va_end(ap);
    fputs("{\"call\": ", stdout);
    json_str(stdout, g_call);
    fputs("}\n", stdout);
    fflush(stdout);
}

static void logger(fmi2ComponentEnvironment env, fmi2String name, fmi2Status status, fmi2String category,
                   fmi2String message, ...)
{
    (void)name;
    (void)category;
    g_log_n++;
    if (env != g_env) {
        if (!g_bad_env++)
            snprintf(g_first_bad, sizeof g_first_bad, "%p instead of %p, in %s", env, g_env, g_call);
    }
    if (status >= fmi2Warning && message) {
        va_list ap;
        va_start(ap, message);
        vsnprintf(g_last_msg, sizeof g_last_msg, message, ap);
        va_end(ap);
    }
}

/* ------------------------------------------------------------------ the FMU */

#define FMI_FUNCTIONS(X)                                                                                 \
    X(GetTypesPlatform) X(GetVersion) X(SetDebugLogging) X(Instantiate) X(FreeInstance)                  \
    X(SetupExperiment) X(EnterInitializationMode) X(ExitInitializationMode) X(Terminate) X(Reset)        \
    X(GetReal) X(GetInteger) X(GetBoolean) X(GetString) X(SetReal) X(SetInteger) X(SetBoolean)           \
    X(SetString) X(GetFMUstate) X(SetFMUstate) X(FreeFMUstate) X(SerializedFMUstateSize)                 \
    X(SerializeFMUstate) X(DeSerializeFMUstate) X(GetDirectionalDerivative) X(SetRealInputDerivatives)   \
    X(GetRealOutputDerivatives) X(DoStep) X(CancelStep) X(GetStatus) X(GetRealStatus)                    \
    X(GetIntegerStatus) X(GetBooleanStatus) X(GetStringStatus)

#define DECLARE(f) static fmi2##f##TYPE *f;
FMI_FUNCTIONS(DECLARE)

static const char *status_name(fmi2Status s)
{
    static const char *n[] = {"fmi2OK", "fmi2Warning", "fmi2Discard", "fmi2Error", "fmi2Fatal", "fmi2Pending"};
    return (s >= 0 && s <= 5) ? n[s] : "an unknown status";
}

typedef struct {
    const char *name;
    int status;
    const char *rule;
    char detail[2048];
} Row;

static void set(Row *r, int status, const char *rule, const char *fmt, ...)
{
    if (status < r->status && r->status != SKIP) return; /* the worst finding stays */
    if (status == r->status && r->detail[0]) return;     /* and the first of its kind */
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(r->detail, sizeof r->detail, fmt, ap);
    va_end(ap);
    r->status = status;
    r->rule = rule;
}

/* Judge the status of the call just announced: 1 to go on, 0 when it failed (the row's FAIL). */
static int judge(Row *r, fmi2Status st)
{
    if (st == fmi2OK) return 1;
    char extra[1100] = "";
    if (g_last_msg[0]) snprintf(extra, sizeof extra, "; FMU said: %s", g_last_msg);
    if (st == fmi2Warning) {
        set(r, WARN, "status_warning", "%s returned fmi2Warning%s", g_call, extra);
        g_last_msg[0] = 0;
        return 1;
    }
    if (st == fmi2Discard) { /* legal (FMI 2.0 §4.2.3: the step not completed), but this row cannot go on */
        set(r, WARN, "status_warning", "%s returned fmi2Discard (the rest of the row not run)%s", g_call, extra);
        return 0;
    }
    set(r, FAIL, "calls", "%s returned %s: expected fmi2OK%s", g_call, status_name(st), extra);
    if (st == fmi2Fatal) g_fatal = 1;
    return 0;
}

#define CALL(r, expr, ...) (g_last_msg[0] = 0, announce(__VA_ARGS__), judge((r), (expr)))

/* allocateMemory/freeMemory, counted: fmi2FreeInstance must free what the instance allocated (§2.1.5). */
static long g_allocs, g_live, g_leaked;
static char g_first_leak[512];

static void *counted_calloc(size_t n, size_t size)
{
    void *p = calloc(n, size);
    if (p) g_allocs++, g_live++;
    return p;
}

static void counted_free(void *p)
{
    if (p) g_live--;
    free(p);
}

static fmi2CallbackFunctions g_cb = {logger, counted_calloc, counted_free, NULL, NULL};
static long g_live_before;          /* blocks alive when the instance alive was made */
static const char *g_row_name = "";
static char g_env_tokens[64];
static int g_env_next;

static fmi2Component instantiate(Row *r, fmi2Boolean visible, fmi2Boolean logging_on)
{
    g_env = &g_env_tokens[g_env_next++ % 64]; /* a pointer unique to this instance */
    g_cb.componentEnvironment = g_env;
    g_live_before = g_live;
    announce("fmi2Instantiate(instanceName=%s, fmuType=fmi2CoSimulation, visible=%s, loggingOn=%s)", inst_name,
             visible ? "fmi2True" : "fmi2False", logging_on ? "fmi2True" : "fmi2False");
    fmi2Component c = Instantiate(inst_name, fmi2CoSimulation, guid, uri, &g_cb, visible, logging_on);
    if (!c) {
        char extra[1100] = "";
        if (g_last_msg[0]) snprintf(extra, sizeof extra, "; FMU said: %s", g_last_msg);
        set(r, FAIL, "instantiate", "%s returned NULL: expected an instance%s", g_call, extra);
    }
    return c;
}

static void free_instance(fmi2Component c)
{
    if (!c || g_fatal) return; /* after fmi2Fatal no call is allowed at all */
    announce("fmi2FreeInstance()");
    FreeInstance(c);
    if (g_live > g_live_before) {
        if (!g_leaked)
            snprintf(g_first_leak, sizeof g_first_leak, "%ld after fmi2FreeInstance of the %s row's instance",
                     g_live - g_live_before, g_row_name);
        g_leaked += g_live - g_live_before;
        g_live = g_live_before; /* counted once */
    }
}

/* Linear interpolation of the input table at t (held beyond its ends), set with fmi2SetReal. */
static int set_inputs(Row *r, fmi2Component c, double t)
{
    if (!inps.n || !n_in_rows) return 1;
    static double *v;
    size_t w = 1 + inps.n, k = 0;
    if (!v) v = malloc(inps.n * sizeof(double));
    while (k + 1 < n_in_rows && in_table[(k + 1) * w] <= t) k++;
    for (size_t j = 0; j < inps.n; j++) {
        double t0 = in_table[k * w], y0 = in_table[k * w + 1 + j];
        if (k + 1 < n_in_rows && t > t0) {
            double t1 = in_table[(k + 1) * w], y1 = in_table[(k + 1) * w + 1 + j];
            v[j] = t1 > t0 ? y0 + (y1 - y0) * (t - t0) / (t1 - t0) : y1;
        } else {
            v[j] = y0;
        }
    }
    char b[40];
    return CALL(r, SetReal(c, inps.vr, inps.n, v), "fmi2SetReal(nvr=%zu, t=%s)", inps.n, num(t, b));
}

static int initialize(Row *r, fmi2Component c)
{
    char b[40];
    return CALL(r, SetupExperiment(c, fmi2False, 0.0, t_start, fmi2False, 0.0),
                "fmi2SetupExperiment(toleranceDefined=fmi2False, startTime=%s, stopTimeDefined=fmi2False)",
                num(t_start, b))
        && CALL(r, EnterInitializationMode(c), "fmi2EnterInitializationMode()")
        && set_inputs(r, c, t_start)
        && CALL(r, ExitInitializationMode(c), "fmi2ExitInitializationMode()");
}

/* Steps k0 .. k1-1 of h from t_start (t = t_start + k*h, the same points in every run), reading
   the n Real values vr after each into vals[(k - k0) * n ...] when vals is not NULL. */
static int steps(Row *r, fmi2Component c, long k0, long k1, fmi2Boolean no_set_prior, const VarList *vars,
                 double *vals)
{
    char b1[40], b2[40];
    for (long k = k0; k < k1; k++) {
        double t = t_start + (double)k * h_step;
        if (k > k0 && !set_inputs(r, c, t)) return 0;
        if (!CALL(r, DoStep(c, t, h_step, no_set_prior), "fmi2DoStep(currentCommunicationPoint=%s, "
                  "communicationStepSize=%s)", num(t, b1), num(h_step, b2)))
            return 0;
        if (vals && vars->n && !CALL(r, GetReal(c, vars->vr, vars->n, vals + (k - k0) * vars->n),
                                     "fmi2GetReal(nvr=%zu)", vars->n))
            return 0;
    }
    return 1;
}

/* The first value of b that differs from a, bit for bit: "y at t = 0.03: expected 0.06, got 0.12". */
static int differs(const VarList *v, const double *a, const double *b, long n_steps, long k0, char *out, size_t size)
{
    for (long k = 0; k < n_steps; k++)
        for (size_t j = 0; j < v->n; j++) {
            size_t i = k * v->n + j;
            if (memcmp(&a[i], &b[i], sizeof(double)) != 0) {
                char b1[40], b2[40];
                snprintf(out, size, "%s at t = %.6g: expected %s, got %s", v->name[j],
                         t_start + (double)(k0 + k + 1) * h_step, num(a[i], b1), num(b[i], b2));
                return 1;
            }
        }
    return 0;
}

/* ------------------------------------------------------------------ the rows */

static void *g_lib;

static void row_load(Row *r)
{
    if (libpython && !dlopen(libpython, RTLD_NOW | RTLD_GLOBAL)) {
        set(r, FAIL, "load", "cannot load the host's libpython %s: %s", libpython, dlerror());
        return;
    }
    g_lib = dlopen(lib_path, RTLD_NOW | RTLD_LOCAL);
    if (!g_lib) {
        set(r, FAIL, "load", "dlopen(RTLD_NOW) failed: %s", dlerror());
        return;
    }
    char missing[1024] = "";
    int n_missing = 0, n_found = 0;
#define LOOKUP(f)                                                                                   \
    f = (fmi2##f##TYPE *)dlsym(g_lib, "fmi2" #f);                                                   \
    if (f) n_found++;                                                                               \
    else if (n_missing++ < 8) snprintf(missing + strlen(missing), sizeof missing - strlen(missing), \
                                       "%sfmi2" #f, n_missing > 1 ? ", " : "");
    FMI_FUNCTIONS(LOOKUP)
    if (n_missing) {
        set(r, FAIL, "functions", "%d FMI 2.0 co-simulation function%s not exported: %s%s", n_missing,
            n_missing > 1 ? "s" : "", missing, n_missing > 8 ? " ..." : "");
        return;
    }
    announce("fmi2GetVersion()");
    const char *version = GetVersion();
    announce("fmi2GetTypesPlatform()");
    const char *platform = GetTypesPlatform();
    if (!version || strcmp(version, "2.0")) {
        set(r, FAIL, "functions", "fmi2GetVersion() returned \"%s\": expected \"2.0\"", version ? version : "NULL");
        return;
    }
    if (!platform || strcmp(platform, "default")) {
        set(r, FAIL, "functions", "fmi2GetTypesPlatform() returned \"%s\": expected \"default\"",
            platform ? platform : "NULL");
        return;
    }
    if (libpython)
        set(r, INFO, "execution_tool", "loaded with the host's libpython (needsExecutionTool=\"true\"): "
            "%d FMI functions, fmi2GetVersion \"2.0\"", n_found);
    else
        set(r, PASS, "", "dlopen(RTLD_NOW|RTLD_LOCAL) in a C process: %d FMI functions, fmi2GetVersion \"2.0\"",
            n_found);
}

static void row_instantiate(Row *r)
{
    int n_ok = 0;
    for (int visible = 0; visible < 2; visible++)
        for (int logging = 0; logging < 2; logging++) {
            fmi2Component c = instantiate(r, visible, logging);
            if (!c) continue;
            n_ok++;
            free_instance(c);
        }
    if (n_ok == 4) set(r, PASS, "", "4 instances (visible x loggingOn), each instantiated and freed");
}

static void row_lifecycle(Row *r)
{
    fmi2Component c = instantiate(r, fmi2False, fmi2True);
    if (!c) return;
    double *v = calloc(3 * outs.n + 1, sizeof(double));
    if (initialize(r, c) && steps(r, c, 0, 3, fmi2True, &outs, v))
        CALL(r, Terminate(c), "fmi2Terminate()");
    free_instance(c);
    free(v);
    char b[40];
    set(r, PASS, "", "instantiated, initialized, 3 steps of %s s, terminated, freed", num(h_step, b));
}

#define RESET_STEPS 3

static void row_reset(Row *r)
{
    fmi2Component c = instantiate(r, fmi2False, fmi2True);
    if (!c) return;
    double *fresh = calloc(RESET_STEPS * outs.n + 1, sizeof(double));
    double *again = calloc(RESET_STEPS * outs.n + 1, sizeof(double));
    char diff[600];
    if (initialize(r, c) && steps(r, c, 0, RESET_STEPS, fmi2True, &outs, fresh)
        && CALL(r, Reset(c), "fmi2Reset()") && initialize(r, c)
        && steps(r, c, 0, RESET_STEPS, fmi2True, &outs, again) && CALL(r, Terminate(c), "fmi2Terminate()")) {
        if (differs(&outs, fresh, again, RESET_STEPS, 0, diff, sizeof diff))
            set(r, FAIL, "reset", "after fmi2Reset and re-initialization, %s (a fresh instance's value)", diff);
        else
            set(r, PASS, "", "fmi2Reset, re-initialized: %zu Real value%s equal to a fresh instance's bit for bit "
                "over %d steps", outs.n, outs.n == 1 ? "" : "s", RESET_STEPS);
    }
    free_instance(c);
    free(fresh);
    free(again);
}

#define STATE_STEPS 5

static void row_state(Row *r)
{
    if (!can_get) {
        set(r, SKIP, "", "canGetAndSetFMUstate is not \"true\"");
        return;
    }
    fmi2Component c = instantiate(r, fmi2False, fmi2True);
    if (!c) return;
    size_t n = STATE_STEPS * outs.n + 1;
    double *ref = calloc(n, sizeof(double)), *again = calloc(n, sizeof(double));
    fmi2FMUstate s = NULL, s2 = NULL;
    size_t size = 0;
    fmi2Byte *buf = NULL;
    char diff[600];
    int ok = initialize(r, c) && steps(r, c, 0, 2, fmi2False, &outs, NULL)
        && CALL(r, GetFMUstate(c, &s), "fmi2GetFMUstate()")
        && steps(r, c, 2, 2 + STATE_STEPS, fmi2False, &outs, ref)
        && CALL(r, SetFMUstate(c, s), "fmi2SetFMUstate(state saved at step 2)")
        && steps(r, c, 2, 2 + STATE_STEPS, fmi2False, &outs, again);
    if (ok && differs(&outs, ref, again, STATE_STEPS, 2, diff, sizeof diff)) {
        set(r, FAIL, "state", "after fmi2SetFMUstate, %s (the continuing run's value)", diff);
        ok = 0;
    }
    if (ok && can_ser) {
        ok = CALL(r, SerializedFMUstateSize(c, s, &size), "fmi2SerializedFMUstateSize()");
        if (ok) buf = malloc(size ? size : 1);
        ok = ok && CALL(r, SerializeFMUstate(c, s, buf, size), "fmi2SerializeFMUstate(size=%zu)", size)
            && CALL(r, DeSerializeFMUstate(c, buf, size, &s2), "fmi2DeSerializeFMUstate(size=%zu)", size)
            && CALL(r, SetFMUstate(c, s2), "fmi2SetFMUstate(deserialized state)")
            && steps(r, c, 2, 2 + STATE_STEPS, fmi2False, &outs, again);
        if (ok && differs(&outs, ref, again, STATE_STEPS, 2, diff, sizeof diff)) {
            set(r, FAIL, "state", "after fmi2DeSerializeFMUstate and fmi2SetFMUstate, %s (the continuing run's "
                "value)", diff);
            ok = 0;
        }
        if (s2 && !g_fatal) CALL(r, FreeFMUstate(c, &s2), "fmi2FreeFMUstate(deserialized state)");
    }
    if (s && !g_fatal) ok = CALL(r, FreeFMUstate(c, &s), "fmi2FreeFMUstate()") && ok;
    if (ok) ok = CALL(r, Terminate(c), "fmi2Terminate()");
    free_instance(c);
    if (ok) {
        if (can_ser)
            set(r, PASS, "", "get/set and serialize/deserialize (%zu bytes): %zu Real value%s equal to the "
                "continuing run's bit for bit over %d steps", size, outs.n, outs.n == 1 ? "" : "s", STATE_STEPS);
        else
            set(r, PASS, "", "get/set: %zu Real value%s equal to the continuing run's bit for bit over %d steps "
                "(canSerializeFMUstate is not \"true\": serialization not tried)", outs.n, outs.n == 1 ? "" : "s",
                STATE_STEPS);
    }
    free(ref);
    free(again);
    free(buf);
}

static void row_short_run(Row *r)
{
    fmi2Component c = instantiate(r, fmi2False, fmi2False);
    if (!c) return;
    size_t w = 1 + recs.n;
    double *res = calloc((size_t)(n_short + 1) * w, sizeof(double));
    long done = -1;
    if (initialize(r, c) && (!recs.n || CALL(r, GetReal(c, recs.vr, recs.n, res + 1), "fmi2GetReal(nvr=%zu)",
                                              recs.n))) {
        res[0] = t_start;
        done = 0;
        char b1[40], b2[40];
        for (long k = 0; k < n_short; k++) {
            double t = t_start + (double)k * h_step;
            double *row = res + (k + 1) * w;
            if (k > 0 && !set_inputs(r, c, t)) break;
            g_last_msg[0] = 0;
            announce("fmi2DoStep(currentCommunicationPoint=%s, communicationStepSize=%s)", num(t, b1), num(h_step, b2));
            fmi2Status st = DoStep(c, t, h_step, fmi2True);
            if (st == fmi2Discard) { /* the FMU may end the simulation so (FMI 2.0 §4.2.3) */
                fmi2Boolean terminated = fmi2False;
                if (CALL(r, GetBooleanStatus(c, fmi2Terminated, &terminated), "fmi2GetBooleanStatus(fmi2Terminated)")
                    && terminated) {
                    set(r, PASS, "", "ended by the FMU at t = %s s (fmi2DoStep returned fmi2Discard, "
                        "fmi2Terminated true)", b1);
                    CALL(r, Terminate(c), "fmi2Terminate()");
                    break;
                }
            }
            if (!judge(r, st)) break;
            if (recs.n && !CALL(r, GetReal(c, recs.vr, recs.n, row + 1), "fmi2GetReal(nvr=%zu)", recs.n)) break;
            row[0] = t_start + (double)(k + 1) * h_step;
            done = k + 1;
        }
        if (done == n_short) CALL(r, Terminate(c), "fmi2Terminate()");
    }
    free_instance(c);
    if (result_path && done >= 0) {
        FILE *f = fopen(result_path, "wb");
        if (f) {
            fwrite(res, sizeof(double), (size_t)(done + 1) * w, f);
            fclose(f);
        }
    }
    free(res);
    set(r, PASS, "", ""); /* the parent describes the result it reads */
}

/* A call the calling sequence forbids: refused with fmi2Error (or fmi2Fatal) is right, anything else a WARN. */
static int refused(Row *r, fmi2Status st, const char *when)
{
    if (st == fmi2Error || st == fmi2Fatal) {
        if (st == fmi2Fatal) g_fatal = 1;
        return 1;
    }
    set(r, WARN, "wrong_state", "%s %s returned %s: expected fmi2Error", g_call, when, status_name(st));
    return 0;
}

static void row_wrong_state(Row *r)
{
    int n_refused = 0;
    char b1[40], b2[40];
    fmi2Component c = instantiate(r, fmi2False, fmi2True);
    if (!c) return;
    announce("fmi2DoStep(currentCommunicationPoint=%s, communicationStepSize=%s)", num(t_start, b1), num(h_step, b2));
    n_refused += refused(r, DoStep(c, t_start, h_step, fmi2True), "before initialization (instantiated state)");
    free_instance(c);
    if (g_fatal) return;
    c = instantiate(r, fmi2False, fmi2True);
    if (!c) return;
    if (initialize(r, c) && steps(r, c, 0, 1, fmi2True, &outs, NULL) && CALL(r, Terminate(c), "fmi2Terminate()")) {
        announce("fmi2DoStep(currentCommunicationPoint=%s, communicationStepSize=%s)", num(t_start + h_step, b1),
                 num(h_step, b2));
        n_refused += refused(r, DoStep(c, t_start + h_step, h_step, fmi2True), "after fmi2Terminate");
    }
    free_instance(c);
    if (n_refused == 2)
        set(r, PASS, "", "fmi2DoStep before initialization and after fmi2Terminate: both refused with fmi2Error");
}

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

/* The row's time is up: say so (write(2) is async-signal-safe, stdio is not) and end the probe. */
static void on_alarm(int sig)
{
    static const char msg[] = "{\"hung\": 1}\n";
    (void)sig;
    if (write(STDOUT_FILENO, msg, sizeof msg - 1) < 0) _exit(124);
    _exit(124);
}

int main(int argc, char **argv)
{
    if (argc != 2 || !read_plan(argv[1])) {
        fprintf(stderr, "usage: %s PLAN (a plan with at least a lib line)\n", argv[0]);
        return 2;
    }
    for (int i = 0; i < n_rows && !g_fatal; i++) {
        Row r = {rows[i], -1, "", ""};
        double t0 = now();
        g_row_name = rows[i];
        signal(SIGALRM, on_alarm);
        alarm(!strcmp(rows[i], "wrong state") && (!row_limit || row_limit > WRONG_STATE_LIMIT) ? WRONG_STATE_LIMIT
                                                                                              : row_limit);
        if (!strcmp(rows[i], "load")) {
            row_load(&r);
        } else if (!g_lib) { /* the rows after a crash, in a new probe: loaded again, not reported */
            Row quiet = {"load", -1, "", ""};
            row_load(&quiet);
            if (!g_lib) set(&r, FAIL, "load", "not loaded: %s", quiet.detail);
        }
        if (r.status >= 0 || !strcmp(rows[i], "load")) {
        } else if (!strcmp(rows[i], "instantiate")) row_instantiate(&r);
        else if (!strcmp(rows[i], "lifecycle")) row_lifecycle(&r);
        else if (!strcmp(rows[i], "reset")) row_reset(&r);
        else if (!strcmp(rows[i], "state")) row_state(&r);
        else if (!strcmp(rows[i], "short run")) row_short_run(&r);
        else if (!strcmp(rows[i], "wrong state")) row_wrong_state(&r);
        if (r.status < 0) set(&r, FAIL, "plan", "unknown row %s", rows[i]);
        printf("{\"row\": ");
        json_str(stdout, r.name);
        printf(", \"status\": \"%s\", \"rule\": \"%s\", \"time_s\": %.6f, \"detail\": ", STATUS[r.status],
               r.rule, now() - t0);
        json_str(stdout, r.detail);
        alarm(0);
        printf("}\n{\"log\": %ld, \"bad_env\": %ld, \"first_bad\": ", g_log_n, g_bad_env);
        json_str(stdout, g_first_bad);
        printf(", \"allocs\": %ld, \"leaked\": %ld, \"first_leak\": ", g_allocs, g_leaked);
        json_str(stdout, g_first_leak);
        printf("}\n");
        if (g_fatal) {
            printf("{\"fatal\": ");
            json_str(stdout, g_call);
            printf("}\n");
        }
        fflush(stdout);
        if (r.status == FAIL && (!strcmp(rows[i], "load") || !strcmp(rows[i], "instantiate")
                                 || !strcmp(rows[i], "lifecycle")))
            break; /* the rows after need a working instance */
    }
    fflush(stdout);
    return 0;
}
