/*
 * Generic FMI 2.0 layer (Co-Simulation and Model Exchange from one source), in the manner
 * of the Modelica Reference-FMUs: everything model specific is behind model.h.
 *
 * docs/design.md §3 fixes the contract:
 *  - Co-Simulation doStep integrates with the Dormand-Prince 5(4) pair under step-size
 *    control (rel_tol > 0, steps <= h_max), or with classic RK4 in n = ceil(H / h_max)
 *    equal sub-steps (rel_tol = 0); inputs held constant over the communication step;
 *  - Model Exchange exposes the N_STATES continuous states and their derivatives;
 *  - get/set/serialize FMU state (exact round trip);
 *  - bad calls return fmi2Error and log a message naming the problem through the
 *    logger callback.  A rejected call leaves the instance unchanged, so the master
 *    may correct it and continue (more lenient than the standard requires);
 *  - instances are independent; the only process-wide state is the table of live
 *    instances that lets a second fmi2FreeInstance be refused with a message.
 */
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"
#include "model.h"

/* Subnormal numbers (|v| < 2.2e-308, reached when friction brings a free robot to rest)
   make x86 arithmetic about ten times slower.  doStep therefore flushes them to zero
   (FTZ/DAZ), restoring the caller's floating-point control word on return. */
#if defined(__SSE2__) || defined(_M_X64)
#include <xmmintrin.h>
#define FLUSH_DENORMALS_BEGIN const unsigned int saved_csr_ = _mm_getcsr(); \
    _mm_setcsr(saved_csr_ | 0x8040u)
#define FLUSH_DENORMALS_END _mm_setcsr(saved_csr_)
#else
#define FLUSH_DENORMALS_BEGIN do { } while (0)
#define FLUSH_DENORMALS_END do { } while (0)
#endif

/* ---------------------------------------------------------------- instance */

typedef enum {
    MODE_INSTANTIATED = 1 << 0,
    MODE_INIT = 1 << 1,
    MODE_STEP_COMPLETE = 1 << 2,   /* CS: slave initialized, between doStep calls */
    MODE_EVENT = 1 << 3,           /* ME */
    MODE_CONTINUOUS = 1 << 4,      /* ME */
    MODE_TERMINATED = 1 << 5
} Mode;

#define MODE_ANY (MODE_INSTANTIATED | MODE_INIT | MODE_STEP_COMPLETE | MODE_EVENT | \
                  MODE_CONTINUOUS | MODE_TERMINATED)
#define MODE_SIMULATING (MODE_STEP_COMPLETE | MODE_EVENT | MODE_CONTINUOUS)

enum {
    CAT_EVENTS = 1 << 0,
    CAT_WARNING = 1 << 1,
    CAT_ERROR = 1 << 2,
    CAT_CALLS = 1 << 3,
    CAT_ALL = CAT_EVENTS | CAT_WARNING | CAT_ERROR | CAT_CALLS
};

static const struct { const char *name; int bit; } log_categories[] = {
    {"logEvents", CAT_EVENTS},
    {"logStatusWarning", CAT_WARNING},
    {"logStatusError", CAT_ERROR},
    {"logCalls", CAT_CALLS},
    {"logAll", CAT_ALL},
};
#define N_LOG_CATEGORIES (sizeof(log_categories) / sizeof(log_categories[0]))

/* The adaptive integrator's state, carried from one doStep to the next (part of the FMU
   state, §3.5; the switching rules are at integrate_adaptive). */
#define STIFF_STEPS 15   /* steps found stiff that switch to the Rosenbrock method */
#define CALM_STEPS 6     /* steps in a row found not stiff that clear the count / switch back */
typedef struct {
    int32_t stiff;      /* 0: Dormand-Prince 5(4); 1: the Rosenbrock method */
    int32_t n_stiff;    /* Dormand-Prince: steps found stiff, 0..STIFF_STEPS - 1 */
    int32_t n_calm;     /* steps in a row found not stiff, 0..CALM_STEPS */
    int32_t pad;        /* 0: no padding bytes of undefined value in a snapshot */
    double h;           /* the step to try first (0: none yet) */
} Stepper;

typedef struct {
    char *name;
    fmi2Type type;
    fmi2CallbackFunctions cb;
    fmi2Boolean logging_on;
    int categories;
    Mode mode;
    double time;
    int dirty;            /* calculated variables are out of date */
    Stepper stepper;      /* CS: the adaptive integrator's state */
    ModelData data;
} Instance;

/* The FMU state a master may save and restore (fmi2GetFMUstate & co.). */
#define SNAPSHOT_MAGIC 0x4d574d52u   /* "MWMR" */
#define SNAPSHOT_VERSION 3u

typedef struct {
    uint32_t magic;
    uint32_t version;
    int32_t type;
    int32_t mode;
    double time;
    ModelData data;
    Stepper stepper;      /* the integrator's state; its step size h is the last 8 bytes */
} Snapshot;

/* ------------------------------------------------------------------ logging */

static void vlog_message(const fmi2CallbackFunctions *cb, const char *instance_name,
                         fmi2Status status, const char *category, const char *fmt,
                         va_list args) {
    char raw[1024], escaped[2048];
    size_t j = 0;
    if (!cb || !cb->logger) return;
    vsnprintf(raw, sizeof(raw), fmt, args);
    /* the message is itself a printf format for the logger, and '#' starts a variable
       reference (FMI 2.0 section 2.1.5): escape both */
    for (size_t i = 0; raw[i] != '\0' && j + 2 < sizeof(escaped); i++) {
        if (raw[i] == '%' || raw[i] == '#') escaped[j++] = raw[i];
        escaped[j++] = raw[i];
    }
    escaped[j] = '\0';
    cb->logger(cb->componentEnvironment, instance_name ? instance_name : MODEL_IDENTIFIER,
               status, category, escaped);
}

/* Errors are always logged; other messages only with logging on and the category enabled. */
static void log_msg(const Instance *inst, fmi2Status status, int category, const char *fmt,
                    ...) {
    const char *cat_name = status >= fmi2Error ? "logStatusError"
                         : status == fmi2Warning ? "logStatusWarning"
                         : category == CAT_CALLS ? "logCalls" : "logEvents";
    va_list args;
    if (status < fmi2Error && (!inst->logging_on || !(inst->categories & category))) return;
    va_start(args, fmt);
    vlog_message(&inst->cb, inst->name, status, cat_name, fmt, args);
    va_end(args);
}

#define log_error(inst, ...) log_msg((inst), fmi2Error, CAT_ERROR, __VA_ARGS__)

static const char *mode_name(Mode mode) {
    switch (mode) {
        case MODE_INSTANTIATED: return "Instantiated";
        case MODE_INIT: return "InitializationMode";
        case MODE_STEP_COMPLETE: return "StepComplete";
        case MODE_EVENT: return "EventMode";
        case MODE_CONTINUOUS: return "ContinuousTimeMode";
        case MODE_TERMINATED: return "Terminated";
    }
    return "unknown";
}

/* Reject a call made in the wrong mode (and a null instance, which cannot log). */
static int allowed(const Instance *inst, const char *fname, int modes) {
    if (!inst) return 0;
    if (!(inst->mode & modes)) {
        log_error(inst, "%s: not allowed in state %s", fname, mode_name(inst->mode));
        return 0;
    }
    log_msg(inst, fmi2OK, CAT_CALLS, "%s", fname);
    return 1;
}

static int only_for(const Instance *inst, const char *fname, fmi2Type type) {
    if (inst->type != type) {
        log_error(inst, "%s: only available for %s", fname,
                  type == fmi2CoSimulation ? "Co-Simulation" : "Model Exchange");
        return 0;
    }
    return 1;
}

#define CHECK(fname, modes) \
    Instance *inst = (Instance *)c; \
    if (!allowed(inst, fname, modes)) return fmi2Error

#define CHECK_PTR(ptr, fname, what) \
    if (!(ptr)) { log_error(inst, "%s: %s is NULL", fname, what); return fmi2Error; }

/* ------------------------------------------------------------------ helpers */

static void *alloc_mem(const fmi2CallbackFunctions *cb, size_t size) {
    return cb->allocateMemory ? cb->allocateMemory(1, size) : calloc(1, size);
}

static void free_mem(const fmi2CallbackFunctions *cb, void *p) {
    if (!p) return;
    if (cb->freeMemory) cb->freeMemory(p); else free(p);
}

/* ------------------------------------------------------------ live instances */

/* The one piece of process-wide state (docs/design.md §3.5): which instances are live, and
   the most recently freed ones with their callbacks, so that a second fmi2FreeInstance of
   the same instance is refused with a message instead of freeing its memory twice. It is
   guarded by a spin lock (GCC/Clang builtins): instances may live in several threads. */
#define N_FREED 64
typedef struct {
    const void *ptr;
    fmi2CallbackFunctions cb;
    char name[64];
} Freed;
static const void **live = NULL;
static size_t n_live = 0, cap_live = 0;
static Freed freed[N_FREED];
static size_t next_freed = 0;
static volatile int registry_lock = 0;

static void lock_registry(void) { while (__sync_lock_test_and_set(&registry_lock, 1)) { } }
static void unlock_registry(void) { __sync_lock_release(&registry_lock); }

/* Record a new instance as live; 0 when out of memory. */
static int register_instance(const void *p) {
    lock_registry();
    if (n_live == cap_live) {
        size_t cap = cap_live ? 2 * cap_live : 16;
        const void **grown = (const void **)realloc((void *)live, cap * sizeof(*live));
        if (!grown) {
            unlock_registry();
            return 0;
        }
        live = grown;
        cap_live = cap;
    }
    live[n_live++] = p;
    for (size_t i = 0; i < N_FREED; i++) {
        if (freed[i].ptr == p) freed[i].ptr = NULL;  /* the allocator reused the address */
    }
    unlock_registry();
    return 1;
}

/* Take a live instance off the table (1), or find it among the freed ones (0, with
   earlier->ptr set if it was freed recently, else NULL). */
static int release_instance(const Instance *inst, Freed *earlier) {
    int found = 0;
    lock_registry();
    earlier->ptr = NULL;
    for (size_t i = 0; i < n_live; i++) {
        if (live[i] == inst) {
            live[i] = live[--n_live];
            found = 1;
            break;
        }
    }
    if (found) {
        Freed *slot = &freed[next_freed];
        next_freed = (next_freed + 1) % N_FREED;
        slot->ptr = inst;
        slot->cb = inst->cb;
        snprintf(slot->name, sizeof(slot->name), "%s", inst->name);
    } else {
        for (size_t i = 0; i < N_FREED; i++) {
            if (freed[i].ptr == inst) *earlier = freed[i];
        }
    }
    unlock_registry();
    return found;
}

/* Bring the calculated variables (initial states during initialization, wheel speeds,
   derivatives) up to date. */
static void update(Instance *inst) {
    if (!inst->dirty) return;
    if (inst->mode & (MODE_INSTANTIATED | MODE_INIT)) model_initial_states(&inst->data);
    model_calculate_values(&inst->data);
    inst->dirty = 0;
}

static int settable(VarKind kind, Mode mode) {
    switch (kind) {
        case KIND_INPUT: return mode != MODE_TERMINATED;
        case KIND_PARAMETER:
        case KIND_STATE_EXACT: return (mode & (MODE_INSTANTIATED | MODE_INIT)) != 0;
        default: return 0;
    }
}

static const char *kind_name(VarKind kind) {
    switch (kind) {
        case KIND_PARAMETER: return "fixed parameter";
        case KIND_INPUT: return "input";
        case KIND_STATE_EXACT: return "state";
        case KIND_STATE_CALC: return "state calculated from its start parameter";
        case KIND_CALCULATED: return "calculated variable";
    }
    return "variable";
}

/* ----------------------------------------------- inquiry, logging, lifecycle */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    CHECK("fmi2SetDebugLogging", MODE_ANY);
    int mask = 0;
    if (nCategories > 0) CHECK_PTR(categories, "fmi2SetDebugLogging", "categories");
    for (size_t i = 0; i < nCategories; i++) {
        int found = 0;
        for (size_t k = 0; k < N_LOG_CATEGORIES; k++) {
            if (categories[i] && strcmp(categories[i], log_categories[k].name) == 0) {
                mask |= log_categories[k].bit;
                found = 1;
            }
        }
        if (!found) {
            log_error(inst, "fmi2SetDebugLogging: unknown log category '%s'",
                      categories[i] ? categories[i] : "(null)");
            return fmi2Error;
        }
    }
    inst->logging_on = loggingOn;
    inst->categories = nCategories > 0 ? mask : CAT_ALL;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation,
                              const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                              fmi2Boolean loggingOn) {
    Instance tmp;
    Instance *inst;
    (void)fmuResourceLocation;
    (void)visible;
    if (!functions) return NULL;
    memset(&tmp, 0, sizeof(tmp));
    tmp.cb = *functions;
    tmp.name = (char *)(instanceName ? instanceName : MODEL_IDENTIFIER);
    if (!instanceName || instanceName[0] == '\0') {
        log_error(&tmp, "fmi2Instantiate: instanceName must be a non-empty string");
        return NULL;
    }
    if (!fmuGUID || strcmp(fmuGUID, MODEL_GUID) != 0) {
        log_error(&tmp, "fmi2Instantiate: GUID %s does not match this binary's %s",
                  fmuGUID ? fmuGUID : "(null)", MODEL_GUID);
        return NULL;
    }
    if (fmuType != fmi2CoSimulation && fmuType != fmi2ModelExchange) {
        log_error(&tmp, "fmi2Instantiate: unknown fmuType %d", (int)fmuType);
        return NULL;
    }
    inst = (Instance *)alloc_mem(functions, sizeof(Instance));
    if (!inst) {
        log_error(&tmp, "fmi2Instantiate: out of memory");
        return NULL;
    }
    memset(inst, 0, sizeof(*inst));
    inst->cb = *functions;
    inst->name = (char *)alloc_mem(functions, strlen(instanceName) + 1);
    if (!inst->name) {
        free_mem(functions, inst);
        log_error(&tmp, "fmi2Instantiate: out of memory");
        return NULL;
    }
    strcpy(inst->name, instanceName);
    if (!register_instance(inst)) {
        free_mem(functions, inst->name);
        free_mem(functions, inst);
        log_error(&tmp, "fmi2Instantiate: out of memory");
        return NULL;
    }
    inst->type = fmuType;
    inst->logging_on = loggingOn;
    inst->categories = CAT_ALL;
    inst->mode = MODE_INSTANTIATED;
    inst->time = 0.0;
    model_set_start_values(&inst->data);
    inst->dirty = 1;
    log_msg(inst, fmi2OK, CAT_EVENTS, "instantiated %s as %s", instanceName,
            fmuType == fmi2CoSimulation ? "Co-Simulation" : "Model Exchange");
    return inst;
}

static void log_freed(const Freed *earlier, const char *fmt, ...) {
    va_list args;
    va_start(args, fmt);
    vlog_message(&earlier->cb, earlier->name, fmi2Error, "logStatusError", fmt, args);
    va_end(args);
}

void fmi2FreeInstance(fmi2Component c) {
    Instance *inst = (Instance *)c;
    Freed earlier;
    if (!inst) return;
    if (!release_instance(inst, &earlier)) {
        if (earlier.ptr) {
            log_freed(&earlier, "fmi2FreeInstance: instance %s was freed already; this "
                      "call is ignored", earlier.name);
        }
        return;
    }
    fmi2CallbackFunctions cb = inst->cb;
    free_mem(&cb, inst->name);
    free_mem(&cb, inst);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                               fmi2Real tolerance, fmi2Real startTime,
                               fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    CHECK("fmi2SetupExperiment", MODE_INSTANTIATED);
    (void)toleranceDefined;
    (void)tolerance;
    (void)stopTimeDefined;
    (void)stopTime;
    if (!isfinite(startTime)) {
        log_error(inst, "fmi2SetupExperiment: startTime = %g is not finite", startTime);
        return fmi2Error;
    }
    inst->time = startTime;
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    CHECK("fmi2EnterInitializationMode", MODE_INSTANTIATED);
    inst->mode = MODE_INIT;
    inst->dirty = 1;
    return fmi2OK;
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    char msg[256];
    CHECK("fmi2ExitInitializationMode", MODE_INIT);
    if (model_check_parameters(&inst->data, msg, sizeof(msg)) != 0) {
        log_error(inst, "fmi2ExitInitializationMode: invalid parameter: %s", msg);
        return fmi2Error;
    }
    model_initial_states(&inst->data);
    inst->stepper = (Stepper){0};
    inst->mode = inst->type == fmi2CoSimulation ? MODE_STEP_COMPLETE : MODE_EVENT;
    inst->dirty = 1;
    update(inst);
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) {
    CHECK("fmi2Terminate", MODE_SIMULATING | MODE_TERMINATED);
    inst->mode = MODE_TERMINATED;
    return fmi2OK;
}

fmi2Status fmi2Reset(fmi2Component c) {
    CHECK("fmi2Reset", MODE_ANY);
    inst->mode = MODE_INSTANTIATED;
    inst->time = 0.0;
    inst->stepper = (Stepper){0};
    model_set_start_values(&inst->data);
    inst->dirty = 1;
    return fmi2OK;
}

/* --------------------------------------------------------- get/set values */

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       fmi2Real value[]) {
    CHECK("fmi2GetReal", MODE_ANY);
    if (nvr == 0) return fmi2OK;
    CHECK_PTR(vr, "fmi2GetReal", "vr");
    CHECK_PTR(value, "fmi2GetReal", "value");
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= N_REAL) {
            log_error(inst, "fmi2GetReal: unknown Real value reference %u", vr[i]);
            return fmi2Error;
        }
    }
    update(inst);
    for (size_t i = 0; i < nvr; i++) value[i] = inst->data.real[vr[i]];
    return fmi2OK;
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Integer value[]) {
    CHECK("fmi2GetInteger", MODE_ANY);
    if (nvr == 0) return fmi2OK;
    CHECK_PTR(vr, "fmi2GetInteger", "vr");
    CHECK_PTR(value, "fmi2GetInteger", "value");
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= N_INTEGER) {
            log_error(inst, "fmi2GetInteger: unknown Integer value reference %u", vr[i]);
            return fmi2Error;
        }
    }
    for (size_t i = 0; i < nvr; i++) value[i] = inst->data.integer[vr[i]];
    return fmi2OK;
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          fmi2Boolean value[]) {
    CHECK("fmi2GetBoolean", MODE_ANY);
    (void)value;
    if (nvr == 0) return fmi2OK;
    log_error(inst, "fmi2GetBoolean: the model has no Boolean variables (value reference %u)",
              vr ? vr[0] : 0u);
    return fmi2Error;
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         fmi2String value[]) {
    CHECK("fmi2GetString", MODE_ANY);
    (void)value;
    if (nvr == 0) return fmi2OK;
    log_error(inst, "fmi2GetString: the model has no String variables (value reference %u)",
              vr ? vr[0] : 0u);
    return fmi2Error;
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                       const fmi2Real value[]) {
    CHECK("fmi2SetReal", MODE_ANY & ~MODE_TERMINATED);
    if (nvr == 0) return fmi2OK;
    CHECK_PTR(vr, "fmi2SetReal", "vr");
    CHECK_PTR(value, "fmi2SetReal", "value");
    /* validate everything first: a rejected call changes nothing */
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= N_REAL) {
            log_error(inst, "fmi2SetReal: unknown Real value reference %u", vr[i]);
            return fmi2Error;
        }
        const VarInfo *v = &model_real_vars[vr[i]];
        if (!settable(v->kind, inst->mode)) {
            log_error(inst, "fmi2SetReal: %s (%s) cannot be set in state %s", v->name,
                      kind_name(v->kind), mode_name(inst->mode));
            return fmi2Error;
        }
        if (!isfinite(value[i])) {
            log_error(inst, "fmi2SetReal: value of %s is not finite (%g)", v->name, value[i]);
            return fmi2Error;
        }
    }
    for (size_t i = 0; i < nvr; i++) inst->data.real[vr[i]] = value[i];
    inst->dirty = 1;
    return fmi2OK;
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Integer value[]) {
    CHECK("fmi2SetInteger", MODE_ANY & ~MODE_TERMINATED);
    if (nvr == 0) return fmi2OK;
    CHECK_PTR(vr, "fmi2SetInteger", "vr");
    CHECK_PTR(value, "fmi2SetInteger", "value");
    for (size_t i = 0; i < nvr; i++) {
        if (vr[i] >= N_INTEGER) {
            log_error(inst, "fmi2SetInteger: unknown Integer value reference %u", vr[i]);
            return fmi2Error;
        }
        const VarInfo *v = &model_integer_vars[vr[i]];
        if (!settable(v->kind, inst->mode)) {
            log_error(inst, "fmi2SetInteger: %s (%s) cannot be set in state %s", v->name,
                      kind_name(v->kind), mode_name(inst->mode));
            return fmi2Error;
        }
    }
    for (size_t i = 0; i < nvr; i++) inst->data.integer[vr[i]] = value[i];
    inst->dirty = 1;
    return fmi2OK;
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                          const fmi2Boolean value[]) {
    CHECK("fmi2SetBoolean", MODE_ANY);
    (void)value;
    if (nvr == 0) return fmi2OK;
    log_error(inst, "fmi2SetBoolean: the model has no Boolean variables (value reference %u)",
              vr ? vr[0] : 0u);
    return fmi2Error;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                         const fmi2String value[]) {
    CHECK("fmi2SetString", MODE_ANY);
    (void)value;
    if (nvr == 0) return fmi2OK;
    log_error(inst, "fmi2SetString: the model has no String variables (value reference %u)",
              vr ? vr[0] : 0u);
    return fmi2Error;
}

/* ---------------------------------------------------------------- FMU state */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    CHECK("fmi2GetFMUstate", MODE_ANY);
    CHECK_PTR(FMUstate, "fmi2GetFMUstate", "FMUstate");
    Snapshot *s = (Snapshot *)*FMUstate;
    if (s && s->magic != SNAPSHOT_MAGIC) {
        log_error(inst, "fmi2GetFMUstate: *FMUstate is not a state of this FMU");
        return fmi2Error;
    }
    if (!s) {
        s = (Snapshot *)alloc_mem(&inst->cb, sizeof(Snapshot));
        if (!s) {
            log_error(inst, "fmi2GetFMUstate: out of memory");
            return fmi2Error;
        }
    }
    memset(s, 0, sizeof(*s));
    s->magic = SNAPSHOT_MAGIC;
    s->version = SNAPSHOT_VERSION;
    s->type = (int32_t)inst->type;
    s->mode = (int32_t)inst->mode;
    s->time = inst->time;
    memcpy(&s->data, &inst->data, sizeof(ModelData));
    s->stepper = inst->stepper;
    *FMUstate = s;
    return fmi2OK;
}

static int check_snapshot(const Instance *inst, const Snapshot *s, const char *fname) {
    if (!s || s->magic != SNAPSHOT_MAGIC || s->version != SNAPSHOT_VERSION) {
        log_error(inst, "%s: not a state of this FMU (bad magic or version)", fname);
        return 0;
    }
    if (s->type != (int32_t)inst->type) {
        log_error(inst, "%s: state was taken from a %s instance", fname,
                  s->type == fmi2CoSimulation ? "Co-Simulation" : "Model Exchange");
        return 0;
    }
    if (!(s->mode & MODE_ANY) || (s->mode & (s->mode - 1)) != 0) {
        log_error(inst, "%s: state holds an invalid mode %d", fname, (int)s->mode);
        return 0;
    }
    /* a restored state passes the checks of initialization: parameters, finite states */
    char msg[256];
    if (model_check_parameters(&s->data, msg, sizeof(msg))) {
        log_error(inst, "%s: the state's parameters are invalid: %s", fname, msg);
        return 0;
    }
    if (!isfinite(s->time)) {
        log_error(inst, "%s: the state's time %g is not finite", fname, s->time);
        return 0;
    }
    for (int i = 0; i < N_STATES; i++) {
        if (!isfinite(s->data.real[VR_STATE0 + i])) {
            log_error(inst, "%s: the state's %s is not finite", fname,
                      model_real_vars[VR_STATE0 + i].name);
            return 0;
        }
    }
    const Stepper *st = &s->stepper;
    if (!(st->h >= 0.0 && st->h <= MODEL_MAX_STEP(&s->data))) {
        log_error(inst, "%s: the state's integrator step %g s is not in [0, h_max = %g s]",
                  fname, st->h, MODEL_MAX_STEP(&s->data));
        return 0;
    }
    if ((st->stiff != 0 && st->stiff != 1) || st->n_stiff < 0 || st->n_stiff >= STIFF_STEPS ||
        st->n_calm < 0 || st->n_calm > CALM_STEPS) {
        log_error(inst, "%s: the state's integrator mode (stiff %d, counts %d, %d) is invalid",
                  fname, (int)st->stiff, (int)st->n_stiff, (int)st->n_calm);
        return 0;
    }
    return 1;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    CHECK("fmi2SetFMUstate", MODE_ANY);
    const Snapshot *s = (const Snapshot *)FMUstate;
    if (!check_snapshot(inst, s, "fmi2SetFMUstate")) return fmi2Error;
    inst->mode = (Mode)s->mode;
    inst->time = s->time;
    memcpy(&inst->data, &s->data, sizeof(ModelData));
    inst->stepper = s->stepper;
    inst->dirty = 1;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    CHECK("fmi2FreeFMUstate", MODE_ANY);
    if (!FMUstate || !*FMUstate) return fmi2OK;
    free_mem(&inst->cb, *FMUstate);
    *FMUstate = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    CHECK("fmi2SerializedFMUstateSize", MODE_ANY);
    CHECK_PTR(size, "fmi2SerializedFMUstateSize", "size");
    if (!check_snapshot(inst, (const Snapshot *)FMUstate, "fmi2SerializedFMUstateSize")) {
        return fmi2Error;
    }
    *size = sizeof(Snapshot);
    return fmi2OK;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serialized[],
                                 size_t size) {
    CHECK("fmi2SerializeFMUstate", MODE_ANY);
    CHECK_PTR(serialized, "fmi2SerializeFMUstate", "serializedState");
    if (!check_snapshot(inst, (const Snapshot *)FMUstate, "fmi2SerializeFMUstate")) {
        return fmi2Error;
    }
    if (size < sizeof(Snapshot)) {
        log_error(inst, "fmi2SerializeFMUstate: buffer of %zu bytes is smaller than %zu", size,
                  sizeof(Snapshot));
        return fmi2Error;
    }
    memcpy(serialized, FMUstate, sizeof(Snapshot));
    return fmi2OK;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serialized[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    Snapshot tmp;
    CHECK("fmi2DeSerializeFMUstate", MODE_ANY);
    CHECK_PTR(serialized, "fmi2DeSerializeFMUstate", "serializedState");
    CHECK_PTR(FMUstate, "fmi2DeSerializeFMUstate", "FMUstate");
    if (size != sizeof(Snapshot)) {
        log_error(inst, "fmi2DeSerializeFMUstate: %zu bytes given, a state has %zu", size,
                  sizeof(Snapshot));
        return fmi2Error;
    }
    memcpy(&tmp, serialized, sizeof(Snapshot));
    if (!check_snapshot(inst, &tmp, "fmi2DeSerializeFMUstate")) return fmi2Error;
    Snapshot *s = (Snapshot *)*FMUstate;
    if (s && s->magic != SNAPSHOT_MAGIC) {
        log_error(inst, "fmi2DeSerializeFMUstate: *FMUstate is not a state of this FMU");
        return fmi2Error;
    }
    if (!s) {
        s = (Snapshot *)alloc_mem(&inst->cb, sizeof(Snapshot));
        if (!s) {
            log_error(inst, "fmi2DeSerializeFMUstate: out of memory");
            return fmi2Error;
        }
    }
    memcpy(s, &tmp, sizeof(Snapshot));
    *FMUstate = s;
    return fmi2OK;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown[],
                                        size_t nUnknown, const fmi2ValueReference vKnown[],
                                        size_t nKnown, const fmi2Real dvKnown[],
                                        fmi2Real dvUnknown[]) {
    CHECK("fmi2GetDirectionalDerivative", MODE_ANY);
    (void)vUnknown; (void)nUnknown; (void)vKnown; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    log_error(inst, "fmi2GetDirectionalDerivative: not provided "
                    "(providesDirectionalDerivative=false)");
    return fmi2Error;
}

/* ------------------------------------------------------------ Co-Simulation */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t nvr, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    CHECK("fmi2SetRealInputDerivatives", MODE_ANY);
    (void)vr; (void)order; (void)value;
    if (nvr == 0) return fmi2OK;
    log_error(inst, "fmi2SetRealInputDerivatives: not supported (canInterpolateInputs=false); "
                    "inputs are held constant over a step");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t nvr, const fmi2Integer order[],
                                        fmi2Real value[]) {
    CHECK("fmi2GetRealOutputDerivatives", MODE_ANY);
    (void)vr; (void)order; (void)value;
    if (nvr == 0) return fmi2OK;
    log_error(inst, "fmi2GetRealOutputDerivatives: not supported (maxOutputDerivativeOrder=0)");
    return fmi2Error;
}

/* One classic Runge-Kutta step of length h on x (inputs held constant): the fixed-step
   integrator of rel_tol = 0 (docs/design.md §3.3). */
static void rk4_step(const ModelData *d, double *x, double h) {
    double k1[N_STATES], k2[N_STATES], k3[N_STATES], k4[N_STATES], xt[N_STATES];
    int i;
    model_derivatives(d, x, k1);
    for (i = 0; i < N_STATES; i++) xt[i] = x[i] + 0.5 * h * k1[i];
    model_derivatives(d, xt, k2);
    for (i = 0; i < N_STATES; i++) xt[i] = x[i] + 0.5 * h * k2[i];
    model_derivatives(d, xt, k3);
    for (i = 0; i < N_STATES; i++) xt[i] = x[i] + h * k3[i];
    model_derivatives(d, xt, k4);
    for (i = 0; i < N_STATES; i++) {
        x[i] += (h / 6.0) * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
}

#define MAX_SUBSTEPS 1.0e6 /* a doStep returns within a fraction of a second */

/* Fixed-step RK4 in n = ceil(H / h_max) equal sub-steps; returns n. */
static long integrate_fixed(const ModelData *d, double *x, double H, double h_max) {
    /* the factor absorbs rounding (0.1 / 0.001 = 100.00000000000001) */
    long n = (long)ceil(H / h_max * (1.0 - 1e-12));
    if (n < 1) n = 1;
    const double h = H / (double)n;
    for (long k = 0; k < n; k++) rk4_step(d, x, h);
    return n;
}

/* Embedded explicit Runge-Kutta pair, first same as last (docs/design.md §3.3).  The nodes c
   are not needed: with inputs held, the right-hand side does not depend on time. */
#define ERK_STAGES 7
typedef struct {
    double a[ERK_STAGES][ERK_STAGES];  /* a[i][j], j < i; the last row is b (FSAL) */
    double e[ERK_STAGES];              /* b - b_hat: the local error estimate */
    double order;                      /* of the error estimate (the lower order) */
} Tableau;

/* Dormand & Prince (1980), RK5(4)7FM: the 5th-order solution is propagated. */
static const Tableau DOPRI5 = {
    .a = {{0},
          {1.0 / 5},
          {3.0 / 40, 9.0 / 40},
          {44.0 / 45, -56.0 / 15, 32.0 / 9},
          {19372.0 / 6561, -25360.0 / 2187, 64448.0 / 6561, -212.0 / 729},
          {9017.0 / 3168, -355.0 / 33, 46732.0 / 5247, 49.0 / 176, -5103.0 / 18656},
          {35.0 / 384, 0.0, 500.0 / 1113, 125.0 / 192, -2187.0 / 6784, 11.0 / 84}},
    .e = {71.0 / 57600, 0.0, -71.0 / 16695, 71.0 / 1920, -17253.0 / 339200, 22.0 / 525,
          -1.0 / 40},
    .order = 4.0,
};

/* Rosenbrock method (linearly implicit; Hairer & Wanner, Solving ODE II, 2nd ed. 1996,
   section IV.7), in the form of the authors' codes, free of matrix-vector products, and
   without the time derivative (the inputs are held):
       (I / (h gamma) - J) K_i = f(x + sum_j a_ij K_j) + sum_j (c_ij / h) K_j,   j < i,
       x_new = x + sum_i m_i K_i,   local error estimate sum_i e_i K_i,
   with J = df/dx at x, exact (model_jacobian): a Rosenbrock method's order needs it.  The
   coefficients are those of the L-stable method of order 4 with an embedded method of order 3,
   gamma = 0.57282, given in the same section (the "L-stable" set of the authors' code ROS4).
   Its fourth stage evaluates f where the third did (a_4j = a_3j), so a step costs one
   evaluation with the Jacobian, two more evaluations, one LU and four solves. */
#define ROS_STAGES 4
typedef struct {
    double gamma;
    double a[ROS_STAGES][ROS_STAGES];  /* a[i][j], j < i */
    double c[ROS_STAGES][ROS_STAGES];  /* c[i][j], j < i */
    double m[ROS_STAGES];              /* the solution */
    double e[ROS_STAGES];              /* the local error estimate */
    int new_f[ROS_STAGES];             /* 0: the stage reuses the previous stage's f */
    double order;                      /* of the error estimate (the lower order) */
} RosTableau;

static const RosTableau ROS4 = {
    .gamma = 0.57282,
    .a = {{0},
          {2.0},
          {1.867943637803922, 0.2344449711399156},
          {1.867943637803922, 0.2344449711399156, 0.0}},
    .c = {{0},
          {-7.137615036412310},
          {2.580708087951457, 0.6515950076447975},
          {-2.137148994382534, -0.3214669691237626, -0.6949742501781779}},
    .m = {2.255570073418735, 0.2870493262186792, 0.4353179431840180, 1.093502252409163},
    .e = {-0.2815431932141155, -0.07276199124938920, -0.1082196201495311, -1.093502252409163},
    .new_f = {1, 1, 1, 0},
    .order = 3.0,
};

/* Step-size controller (Hairer, Norsett & Wanner, Solving ODE I, II.4): h grows by at most
   FAC_MAX and shrinks by at least FAC_MIN per step, with safety factor SAFETY. */
#define SAFETY 0.9
#define FAC_MIN 0.2
#define FAC_MAX 5.0

/* Switching between the two (docs/design.md §3.3).  Dormand-Prince's stability region reaches
   about -3.3 on the negative real axis.  Hairer's stiffness test of dopri5 (Solving ODE II,
   IV.2): after each accepted step h lambda ~ h |k7 - k6| / |x7 - x6| (both stages at the step's
   end); STIFF_STEPS steps above STIFF_LIMIT switch to the Rosenbrock method, CALM_STEPS
   non-stiff ones in a row clear the count.  Back: CALM_STEPS Rosenbrock steps in a row whose next
   step h satisfies h |J| <= STIFF_LIMIT (|J| the infinity norm of the dense block, at least the
   spectral radius of df/dx), i.e. that Dormand-Prince could take stably. */
#define STIFF_LIMIT 3.25

/* What one doStep did (logged under logEvents). */
typedef struct {
    long accepted, rejected, rosenbrock, evaluations, jacobians, switches;
} StepStats;

typedef enum { INTEGRATE_OK, INTEGRATE_TOO_MANY_STEPS, INTEGRATE_STEP_UNDERFLOW } IntegrateStatus;

/* sqrt(mean_i (e_i / (rel_tol (1 + max(|x_i|, |xn_i|))))^2): the absolute tolerance is
   rel_tol times the states' nominal value 1. */
static double error_norm(const double *x, const double *xn, const double *e, double rel_tol) {
    double sum = 0.0;
    for (int i = 0; i < N_STATES; i++) {
        const double q = e[i] / (rel_tol * (1.0 + fmax(fabs(x[i]), fabs(xn[i]))));
        sum += q * q;
    }
    return sqrt(sum / N_STATES);
}

/* One Dormand-Prince step of h from x, k[0] = f(x): xn, the error estimate e, k[6] = f(xn),
   and Hairer's estimate of h lambda (0 if the last two stage points coincide). */
static void dopri5_step(const ModelData *d, const double *x, double h,
                        double k[ERK_STAGES][N_STATES], double *xn, double *e, double *hlamb) {
    const Tableau *tb = &DOPRI5;
    double x6[N_STATES];
    for (int s = 1; s < ERK_STAGES; s++) {
        if (s == ERK_STAGES - 1) memcpy(x6, xn, sizeof(x6));
        for (int i = 0; i < N_STATES; i++) {
            double acc = 0.0;
            for (int j = 0; j < s; j++) acc += tb->a[s][j] * k[j][i];
            xn[i] = x[i] + h * acc;
        }
        model_derivatives(d, xn, k[s]);
    }
    /* FSAL: the last stage point is the new state */
    double num = 0.0, den = 0.0;
    for (int i = 0; i < N_STATES; i++) {
        double acc = 0.0;
        for (int s = 0; s < ERK_STAGES; s++) acc += tb->e[s] * k[s][i];
        e[i] = h * acc;
        const double dk = k[ERK_STAGES - 1][i] - k[ERK_STAGES - 2][i], dx = xn[i] - x6[i];
        num += dk * dk;
        den += dx * dx;
    }
    *hlamb = den > 0.0 ? h * sqrt(num / den) : 0.0;
}

/* LU factorization with partial pivoting, P a = L U, of the N_DENSE x N_DENSE matrix a, in
   place (L below the diagonal, U above it, the diagonal holding 1 / U_kk); perm[i] is the row
   of a that became row i.  0 if a is singular. */
static int lu_factor(double a[N_DENSE][N_DENSE], int perm[N_DENSE]) {
    for (int i = 0; i < N_DENSE; i++) perm[i] = i;
    for (int k = 0; k < N_DENSE; k++) {
        int p = k;
        for (int i = k + 1; i < N_DENSE; i++) {
            if (fabs(a[i][k]) > fabs(a[p][k])) p = i;
        }
        if (!(a[p][k] != 0.0) || !isfinite(a[p][k])) return 0;
        if (p != k) {
            for (int j = 0; j < N_DENSE; j++) {
                const double tmp = a[k][j];
                a[k][j] = a[p][j];
                a[p][j] = tmp;
            }
            const int tmp = perm[k];
            perm[k] = perm[p];
            perm[p] = tmp;
        }
        const double inv = 1.0 / a[k][k];
        a[k][k] = inv;
        for (int i = k + 1; i < N_DENSE; i++) {
            const double l = a[i][k] * inv;
            a[i][k] = l;
            for (int j = k + 1; j < N_DENSE; j++) a[i][j] -= l * a[k][j];
        }
    }
    return 1;
}

/* Solve (I / hg - J) k = b in place (b in, k out).  The dense states by the LU of the dense
   block; the others, on which nothing depends (model.h), then follow row by row:
   k_i = hg (b_i + sum_j J_ij k_j). */
static void ros_solve(const double lu[N_DENSE][N_DENSE], const int perm[N_DENSE],
                      const double *jac, double hg, double *b) {
    double z[N_DENSE];
    for (int i = 0; i < N_DENSE; i++) {
        double acc = b[DENSE0 + perm[i]];
        for (int j = 0; j < i; j++) acc -= lu[i][j] * z[j];
        z[i] = acc;
    }
    for (int i = N_DENSE - 1; i >= 0; i--) {
        double acc = z[i];
        for (int j = i + 1; j < N_DENSE; j++) acc -= lu[i][j] * z[j];
        z[i] = acc * lu[i][i];
    }
    for (int i = 0; i < N_STATES; i++) {
        double acc = b[i];
        for (int j = 0; j < N_DENSE; j++) acc += jac[i * N_DENSE + j] * z[j];
        b[i] = hg * acc;
    }
    memcpy(&b[DENSE0], z, sizeof(z));
}

/* One Rosenbrock step of h from x: xn, the error estimate e and *norm_j, the infinity norm of
   the dense block of J.  Returns 0 (nothing computed but *norm_j) if I / (h gamma) - J is
   singular. */
static int ros_step(const ModelData *d, const double *x, double h, double *xn, double *e,
                    double *norm_j, StepStats *n) {
    const RosTableau *tb = &ROS4;
    double jac[N_STATES * N_DENSE], f[N_STATES], k[ROS_STAGES][N_STATES];
    double lu[N_DENSE][N_DENSE];
    int perm[N_DENSE];
    const double hg = h * tb->gamma;
    model_jacobian(d, x, f, jac);
    n->evaluations++;
    n->jacobians++;
    *norm_j = 0.0;
    for (int i = 0; i < N_DENSE; i++) {
        double row = 0.0;
        for (int j = 0; j < N_DENSE; j++) {
            const double jij = jac[(DENSE0 + i) * N_DENSE + j];
            lu[i][j] = (i == j ? 1.0 / hg : 0.0) - jij;
            row += fabs(jij);
        }
        *norm_j = fmax(*norm_j, row);
    }
    if (!lu_factor(lu, perm)) return 0;
    for (int s = 0; s < ROS_STAGES; s++) {
        if (s > 0 && tb->new_f[s]) {
            for (int i = 0; i < N_STATES; i++) {
                double acc = x[i];
                for (int j = 0; j < s; j++) acc += tb->a[s][j] * k[j][i];
                xn[i] = acc;
            }
            model_derivatives(d, xn, f);
            n->evaluations++;
        }
        for (int i = 0; i < N_STATES; i++) {
            double acc = f[i];
            for (int j = 0; j < s; j++) acc += (tb->c[s][j] / h) * k[j][i];
            k[s][i] = acc;
        }
        ros_solve((const double (*)[N_DENSE])lu, perm, jac, hg, k[s]);
    }
    for (int i = 0; i < N_STATES; i++) {
        double acc = x[i], err = 0.0;
        for (int s = 0; s < ROS_STAGES; s++) {
            acc += tb->m[s] * k[s][i];
            err += tb->e[s] * k[s][i];
        }
        xn[i] = acc;
        e[i] = err;
    }
    return 1;
}

/* Integrate x over H with error control, Dormand-Prince 5(4) or, while the friction makes the
   problem stiff, the Rosenbrock method: each accepted step has error_norm <= 1.  *st is the
   integrator's state (method, stiffness counts, the step to try first), updated for the next
   doStep; *n counts what was done. */
static IntegrateStatus integrate_adaptive(const ModelData *d, double *x, double H,
                                          double h_max, double rel_tol, Stepper *st,
                                          StepStats *n) {
    double k[ERK_STAGES][N_STATES], xn[N_STATES], e[N_STATES];
    double t = 0.0;
    long steps = 0;   /* accepted and rejected */
    int have_f = 0;   /* k[0] = f(x), Dormand-Prince's first stage */
    double hh = st->h > 0.0 ? fmin(st->h, h_max) : fmin(h_max, 0.01 * H);
    for (;;) {
        const double rest = H - t;
        const int last = hh >= rest * (1.0 - 1e-12);
        const double hs = last ? rest : hh;
        const int stiff = st->stiff;
        double err, stiffness;   /* h lambda (Dormand-Prince) or |J| (Rosenbrock) */
        if (++steps > (long)MAX_SUBSTEPS) return INTEGRATE_TOO_MANY_STEPS;
        if (stiff) {
            err = ros_step(d, x, hs, xn, e, &stiffness, n) ? error_norm(x, xn, e, rel_tol)
                                                              : INFINITY;
        } else {
            if (!have_f) {
                model_derivatives(d, x, k[0]);
                n->evaluations++;
                have_f = 1;
            }
            dopri5_step(d, x, hs, k, xn, e, &stiffness);
            n->evaluations += ERK_STAGES - 1;
            err = error_norm(x, xn, e, rel_tol);
        }
        const double expo = -1.0 / ((stiff ? ROS4.order : DOPRI5.order) + 1.0);
        double fac = err > 0.0 ? SAFETY * pow(err, expo) : FAC_MAX;
        if (!(fac >= FAC_MIN)) fac = FAC_MIN;   /* also catches a NaN or infinite error */
        if (!(err <= 1.0)) {
            n->rejected++;
            hh = fac * hs;
            if (hh <= 1e-14 * H) return INTEGRATE_STEP_UNDERFLOW;
            continue;
        }
        memcpy(x, xn, sizeof(xn));
        n->accepted++;
        t = last ? H : t + hs;
        /* a truncated last step says little about the step to come */
        const double proposed = fmin(fac, FAC_MAX) * hs;
        hh = fmin(h_max, last ? fmax(proposed, hh) : proposed);
        if (stiff) {
            n->rosenbrock++;
            st->n_calm = hh * stiffness <= STIFF_LIMIT ? st->n_calm + 1 : 0;
            if (st->n_calm >= CALM_STEPS) {
                *st = (Stepper){.stiff = 0, .h = st->h};
                n->switches++;
            }
        } else {
            memcpy(k[0], k[ERK_STAGES - 1], sizeof(k[0]));
            if (stiffness > STIFF_LIMIT) {
                st->n_calm = 0;
                if (++st->n_stiff >= STIFF_STEPS) {
                    *st = (Stepper){.stiff = 1, .h = st->h};
                    n->switches++;
                }
            } else {
                if (st->n_calm < CALM_STEPS) st->n_calm++;
                if (st->n_calm == CALM_STEPS) st->n_stiff = 0;
            }
        }
        have_f = have_f && !st->stiff;
        if (last) break;
    }
    st->h = hh;
    return INTEGRATE_OK;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                      fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    Instance *inst = (Instance *)c;
    (void)noSetFMUStatePriorToCurrentPoint;
    if (!inst) return fmi2Error;
    if (!only_for(inst, "fmi2DoStep", fmi2CoSimulation)) return fmi2Error;
    if (!allowed(inst, "fmi2DoStep", MODE_STEP_COMPLETE)) return fmi2Error;
    const double tc = currentCommunicationPoint, H = communicationStepSize;
    if (!(H > 0.0) || !isfinite(H)) {
        log_error(inst, "fmi2DoStep: communicationStepSize = %g s must be positive and finite",
                  H);
        return fmi2Error;
    }
    if (!isfinite(tc) || fabs(tc - inst->time) > 1e-9 * fmax(1.0, fabs(inst->time))) {
        log_error(inst, "fmi2DoStep: currentCommunicationPoint = %.17g s differs from the FMU "
                        "time %.17g s (steps must be contiguous; roll back with fmi2SetFMUstate)",
                  tc, inst->time);
        return fmi2Error;
    }
    const double h_max = MODEL_MAX_STEP(&inst->data);
    const double rel_tol = MODEL_REL_TOL(&inst->data);
    if (H / h_max > MAX_SUBSTEPS) {
        log_error(inst, "fmi2DoStep: step %g s needs more than %g sub-steps of h_max = %g s", H,
                  MAX_SUBSTEPS, h_max);
        return fmi2Error;
    }
    double x[N_STATES];
    Stepper stepper = inst->stepper;   /* committed with the new state only */
    StepStats stats = {0};
    IntegrateStatus status = INTEGRATE_OK;
    memcpy(x, &inst->data.real[VR_STATE0], sizeof(x));
    {
        FLUSH_DENORMALS_BEGIN;
        if (rel_tol > 0.0) {
            status = integrate_adaptive(&inst->data, x, H, h_max, rel_tol, &stepper, &stats);
        } else {
            stats.accepted = integrate_fixed(&inst->data, x, H, h_max);
            stats.evaluations = 4 * stats.accepted;
            stepper.h = H / (double)stats.accepted;
        }
        FLUSH_DENORMALS_END;
    }
    if (status == INTEGRATE_TOO_MANY_STEPS) {
        log_error(inst, "fmi2DoStep: step %g s needs more than %g sub-steps at rel_tol = %g "
                        "(the motion is too fast for the tolerance)", H, MAX_SUBSTEPS, rel_tol);
        return fmi2Error;
    }
    if (status == INTEGRATE_STEP_UNDERFLOW) {
        log_error(inst, "fmi2DoStep: the step size fell below %g s at t = %g s, rel_tol = %g "
                        "cannot be met", 1e-14 * H, tc, rel_tol);
        return fmi2Error;
    }
    for (int i = 0; i < N_STATES; i++) {
        if (!isfinite(x[i])) {
            log_error(inst, "fmi2DoStep: state %s became non-finite during [%g, %g] s",
                      model_real_vars[VR_STATE0 + i].name, tc, tc + H);
            return fmi2Error;
        }
    }
    memcpy(&inst->data.real[VR_STATE0], x, sizeof(x));
    log_msg(inst, fmi2OK, CAT_EVENTS, "fmi2DoStep: [%g, %g] s: %ld steps accepted (%ld "
            "Rosenbrock), %ld rejected, %ld evaluations, %ld Jacobians, %ld switches; next %s, "
            "h = %g s", tc, tc + H, stats.accepted, stats.rosenbrock, stats.rejected,
            stats.evaluations, stats.jacobians, stats.switches,
            rel_tol == 0.0 ? "RK4" : stepper.stiff ? "Rosenbrock" : "Dormand-Prince",
            stepper.h);
    if (rel_tol > 0.0) inst->stepper = stepper;
    inst->time = tc + H;
    inst->dirty = 1;
    update(inst);
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    CHECK("fmi2CancelStep", MODE_ANY);
    log_error(inst, "fmi2CancelStep: doStep never returns fmi2Pending, nothing to cancel");
    return fmi2Error;
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    CHECK("fmi2GetStatus", MODE_ANY);
    (void)value;
    log_error(inst, "fmi2GetStatus: status kind %d not available (no asynchronous doStep)",
              (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    CHECK("fmi2GetRealStatus", MODE_ANY);
    CHECK_PTR(value, "fmi2GetRealStatus", "value");
    if (s == fmi2LastSuccessfulTime) {
        *value = inst->time;
        return fmi2OK;
    }
    log_error(inst, "fmi2GetRealStatus: status kind %d not available", (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s, fmi2Integer *value) {
    CHECK("fmi2GetIntegerStatus", MODE_ANY);
    (void)value;
    log_error(inst, "fmi2GetIntegerStatus: status kind %d not available", (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s, fmi2Boolean *value) {
    CHECK("fmi2GetBooleanStatus", MODE_ANY);
    CHECK_PTR(value, "fmi2GetBooleanStatus", "value");
    if (s == fmi2Terminated) {
        *value = fmi2False;
        return fmi2OK;
    }
    log_error(inst, "fmi2GetBooleanStatus: status kind %d not available", (int)s);
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    CHECK("fmi2GetStringStatus", MODE_ANY);
    (void)value;
    log_error(inst, "fmi2GetStringStatus: status kind %d not available", (int)s);
    return fmi2Discard;
}

/* ----------------------------------------------------------- Model Exchange */

#define CHECK_ME(fname, modes) \
    Instance *inst = (Instance *)c; \
    if (!inst) return fmi2Error; \
    if (!only_for(inst, fname, fmi2ModelExchange)) return fmi2Error; \
    if (!allowed(inst, fname, modes)) return fmi2Error

fmi2Status fmi2EnterEventMode(fmi2Component c) {
    CHECK_ME("fmi2EnterEventMode", MODE_EVENT | MODE_CONTINUOUS);
    inst->mode = MODE_EVENT;
    return fmi2OK;
}

fmi2Status fmi2NewDiscreteStates(fmi2Component c, fmi2EventInfo *eventInfo) {
    CHECK_ME("fmi2NewDiscreteStates", MODE_EVENT);
    CHECK_PTR(eventInfo, "fmi2NewDiscreteStates", "eventInfo");
    /* no discrete states, no time or state events */
    eventInfo->newDiscreteStatesNeeded = fmi2False;
    eventInfo->terminateSimulation = fmi2False;
    eventInfo->nominalsOfContinuousStatesChanged = fmi2False;
    eventInfo->valuesOfContinuousStatesChanged = fmi2False;
    eventInfo->nextEventTimeDefined = fmi2False;
    eventInfo->nextEventTime = 0.0;
    return fmi2OK;
}

fmi2Status fmi2EnterContinuousTimeMode(fmi2Component c) {
    CHECK_ME("fmi2EnterContinuousTimeMode", MODE_EVENT);
    inst->mode = MODE_CONTINUOUS;
    return fmi2OK;
}

fmi2Status fmi2CompletedIntegratorStep(fmi2Component c,
                                       fmi2Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi2Boolean *enterEventMode,
                                       fmi2Boolean *terminateSimulation) {
    CHECK_ME("fmi2CompletedIntegratorStep", MODE_CONTINUOUS);
    (void)noSetFMUStatePriorToCurrentPoint;
    CHECK_PTR(enterEventMode, "fmi2CompletedIntegratorStep", "enterEventMode");
    CHECK_PTR(terminateSimulation, "fmi2CompletedIntegratorStep", "terminateSimulation");
    *enterEventMode = fmi2False;
    *terminateSimulation = fmi2False;
    return fmi2OK;
}

fmi2Status fmi2SetTime(fmi2Component c, fmi2Real time) {
    CHECK_ME("fmi2SetTime", MODE_EVENT | MODE_CONTINUOUS);
    if (!isfinite(time)) {
        log_error(inst, "fmi2SetTime: time = %g is not finite", time);
        return fmi2Error;
    }
    inst->time = time;
    return fmi2OK;
}

static int check_nx(const Instance *inst, const char *fname, size_t nx) {
    if (nx != N_STATES) {
        log_error(inst, "%s: nx = %zu, the model has %d continuous states", fname, nx, N_STATES);
        return 0;
    }
    return 1;
}

fmi2Status fmi2SetContinuousStates(fmi2Component c, const fmi2Real x[], size_t nx) {
    CHECK_ME("fmi2SetContinuousStates", MODE_EVENT | MODE_CONTINUOUS);
    if (!check_nx(inst, "fmi2SetContinuousStates", nx)) return fmi2Error;
    CHECK_PTR(x, "fmi2SetContinuousStates", "x");
    for (size_t i = 0; i < nx; i++) {
        if (!isfinite(x[i])) {
            log_error(inst, "fmi2SetContinuousStates: value of %s is not finite (%g)",
                      model_real_vars[VR_STATE0 + i].name, x[i]);
            return fmi2Error;
        }
    }
    memcpy(&inst->data.real[VR_STATE0], x, nx * sizeof(double));
    inst->dirty = 1;
    return fmi2OK;
}

fmi2Status fmi2GetDerivatives(fmi2Component c, fmi2Real derivatives[], size_t nx) {
    CHECK_ME("fmi2GetDerivatives", MODE_INIT | MODE_SIMULATING | MODE_TERMINATED);
    if (!check_nx(inst, "fmi2GetDerivatives", nx)) return fmi2Error;
    CHECK_PTR(derivatives, "fmi2GetDerivatives", "derivatives");
    update(inst);
    memcpy(derivatives, &inst->data.real[VR_DER0], nx * sizeof(double));
    return fmi2OK;
}

fmi2Status fmi2GetEventIndicators(fmi2Component c, fmi2Real eventIndicators[], size_t ni) {
    CHECK_ME("fmi2GetEventIndicators", MODE_INIT | MODE_SIMULATING | MODE_TERMINATED);
    (void)eventIndicators;
    if (ni != 0) {
        log_error(inst, "fmi2GetEventIndicators: ni = %zu, the model has no event indicators",
                  ni);
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2GetContinuousStates(fmi2Component c, fmi2Real x[], size_t nx) {
    CHECK_ME("fmi2GetContinuousStates", MODE_INIT | MODE_SIMULATING | MODE_TERMINATED);
    if (!check_nx(inst, "fmi2GetContinuousStates", nx)) return fmi2Error;
    CHECK_PTR(x, "fmi2GetContinuousStates", "x");
    update(inst);
    memcpy(x, &inst->data.real[VR_STATE0], nx * sizeof(double));
    return fmi2OK;
}

fmi2Status fmi2GetNominalsOfContinuousStates(fmi2Component c, fmi2Real x_nominal[], size_t nx) {
    CHECK_ME("fmi2GetNominalsOfContinuousStates", MODE_ANY);
    if (!check_nx(inst, "fmi2GetNominalsOfContinuousStates", nx)) return fmi2Error;
    CHECK_PTR(x_nominal, "fmi2GetNominalsOfContinuousStates", "x_nominal");
    for (size_t i = 0; i < nx; i++) x_nominal[i] = 1.0;
    return fmi2OK;
}
