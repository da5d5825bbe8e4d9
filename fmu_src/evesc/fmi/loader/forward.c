/* The forwarding: the FMI 2.0 functions this library exports, each forwarded to pythonfmu's wrapper (beside
   this file in the FMU as binaries/linux64/<model>_pythonfmu.so), with the guards that keep pythonfmu from
   crashing the host. At the first fmi2Instantiate (when the host's logger is known) runtime.c makes sure a
   Python runtime is there, then the wrapper is loaded, RTLD_LOCAL (every copy has the same SONAME) by its
   absolute path, found from this library's own. On a failure the host's logger and stderr get what was tried
   and why, and fmi2Instantiate returns NULL. fmi2GetVersion and fmi2GetTypesPlatform answer without Python.
   Some calls are answered from the slave's own buffers first (shared_buffers.c).

   It answers three behaviours of pythonfmu 0.7.0's wrapper (NTNU-IHB/PythonFMU), each of which can go the
   day pythonfmu fixes it:

   - the exit order of its interpreter state (src/pythonfmu/PySlaveInstance.cpp: the static
     std::shared_ptr pyState, finalizePythonInterpreter and the library destructor onLibraryUnload), which
     frees the same block twice when the library is still loaded at exit(): see finalize_wrapper below;
   - its fatal answer (PySlaveInstance::handle_py_exception calls cleanPyObject, which releases pClass_,
     pInstance_ and pMessages_ but keeps pointing to them, and fmi2.cpp returns fmi2Fatal): any later call of
     the instance, its fmi2FreeInstance too (~PySlaveInstance calls cleanPyObject again), reaches freed
     Python objects. Such an instance is quarantined here: see the fatal list below;
   - its missing argument checks (src/pythonfmu/fmi2.cpp casts the instance and calls through it,
     fmi2SetDebugLogging reads categories[i], the FMU-state functions read or write through their
     pointers, fmi2SetupExperiment passes a non-finite time on to Python): such calls are refused here with
     fmi2Error, the instance left usable, as FMI 2.0 asks.
*/

#define _GNU_SOURCE
#include <dlfcn.h>
#include <limits.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "loader.h"

#define WRAPPER_SUFFIX "_pythonfmu.so"

#define NAME(name) #name,
static const char *const forwarded_names[SLOT_COUNT] = { EVESC_FORWARDED(NAME) };

void *forwarded[SLOT_COUNT];               /* the wrapper's functions, once loaded */
static int loaded;                         /* forwarded[] is complete */
static pthread_mutex_t load_lock = PTHREAD_MUTEX_INITIALIZER;
static char self_path[PATH_MAX];           /* this library's absolute path */
static char self_error[PATH_MAX + 128];    /* why self_path is unknown */

/* The library's own path, taken when it is loaded: a relative name the host gave dlopen is resolved
   against the working directory of that moment. */
__attribute__((constructor)) static void find_self(void)
{
    Dl_info info;
    if (!dladdr((void *)&find_self, &info) || info.dli_fname == NULL) {
        snprintf(self_error, sizeof self_error, "dladdr() cannot name the loader library itself");
    } else if (realpath(info.dli_fname, self_path) == NULL) {
        self_path[0] = '\0';
        snprintf(self_error, sizeof self_error, "cannot resolve the loader's path %s", info.dli_fname);
    }
}

/* pythonfmu's finalizePythonInterpreter (exported since 0.6.9), called once before its library's static
   destructors run.

   The wrapper (src/pythonfmu/PySlaveInstance.cpp) keeps its PyState in a static std::shared_ptr pyState that
   two things release: its C++ static
   destructor, registered with __cxa_atexit when the library is loaded, and a library destructor
   (__attribute__((destructor)) onLibraryUnload) that calls finalizePythonInterpreter(), `pyState = nullptr`.
   At dlclose the library destructor runs first and the static destructor finds an empty pointer. But the
   wrapper is loaded RTLD_NODELETE here, so it is still loaded at exit(), where every __cxa_atexit handler
   runs before _dl_fini calls the library destructors: the static destructor frees the PyState block, then
   finalizePythonInterpreter reads the destroyed shared_ptr and decrements the reference count inside the
   freed block (valgrind: an invalid read in finalizePythonInterpreter inside a block already freed). When
   that block sits in a malloc bin, those bytes are its list pointer, and a later free aborts with
   "corrupted double-linked list" (at the end of `evesc run`, in OpenBLAS's gotoblas_quit -> pthread_join ->
   _dl_deallocate_tls -> free).

   So this loader calls finalizePythonInterpreter itself, from an exit handler registered after the wrapper
   is loaded: exit handlers run last-registered first, so it runs before the wrapper's static destructor, and
   glibc also runs it when this library is unloaded (dlclose). pyState is then empty for both of the
   wrapper's own releases. The PyState owns nothing here: Python is initialised before the wrapper is used,
   so its thread ended at once (finalizing only joins it), and the wrapper makes a new one if an instance is
   created after. */
typedef void (*finalize_t)(void);
static finalize_t wrapper_finalize;

static void finalize_wrapper(void)
{
    finalize_t finalize;
    pthread_mutex_lock(&load_lock);
    finalize = wrapper_finalize;
    wrapper_finalize = NULL;
    pthread_mutex_unlock(&load_lock);
    if (finalize != NULL) finalize();
}

static int load_wrapper(message_t *m)
{
    char path[PATH_MAX + 32];
    size_t n;
    void *wrapper;
    int i;
    if (self_path[0] == '\0') {
        say(m, "%s", self_error);
        return -1;
    }
    n = strlen(self_path);
    if (n < 3 || strcmp(self_path + n - 3, ".so") != 0) {
        say(m, "the loader %s is not named <model>.so", self_path);
        return -1;
    }
    snprintf(path, sizeof path, "%.*s%s", (int)(n - 3), self_path, WRAPPER_SUFFIX);
    wrapper = dlopen(path, RTLD_NOW | RTLD_LOCAL | RTLD_NODELETE);
    if (wrapper == NULL) {
        say(m, "cannot load the pythonfmu wrapper: %s", last_dlerror());
        return -1;
    }
    if (wrapper_finalize == NULL) {
        wrapper_finalize = (finalize_t)dlsym(wrapper, "finalizePythonInterpreter");
        if (wrapper_finalize != NULL && atexit(finalize_wrapper) != 0) wrapper_finalize = NULL;
    }
    for (i = 0; i < SLOT_COUNT; i++) {
        forwarded[i] = dlsym(wrapper, forwarded_names[i]);
        if (forwarded[i] == NULL) {
            say(m, "the pythonfmu wrapper %s has no %s", path, forwarded_names[i]);
            return -1;
        }
    }
    return 0;
}

/* A message to the host's logger. FMI 2.0's logger takes a printf format and its arguments, but a host may
   print the format as it is (fmpy's ctypes callbacks cannot take the arguments): the message is formatted
   here and passed as the format, its '%' doubled, with no arguments. */
void log_to(fmi2CallbackLogger logger, fmi2ComponentEnvironment environment, fmi2String instance,
            fmi2Status status, const char *category, const char *format, ...)
{
    char text[sizeof ((message_t *)0)->text + 1024], escaped[2 * sizeof text];
    size_t i, j = 0;
    va_list args;
    if (logger == NULL) return;
    va_start(args, format);
    vsnprintf(text, sizeof text, format, args);
    va_end(args);
    for (i = 0; text[i] != '\0' && j < sizeof escaped - 2; i++) {
        if (text[i] == '%') escaped[j++] = '%';
        escaped[j++] = text[i];
    }
    escaped[j] = '\0';
    logger(environment, instance ? instance : "", status, category, escaped);
}

static void report(const fmi2CallbackFunctions *functions, fmi2String instance, const char *model,
                   const char *text)
{
    fprintf(stderr, "%s: the FMU cannot start its Python runtime: %s\n", model, text);
    fflush(stderr);
    if (functions == NULL) return;
    log_to(functions->logger, functions->componentEnvironment, instance, fmi2Error, "logStatusError",
           "%s: the FMU cannot start its Python runtime: %s", model, text);
}

const char *model_name(char *buffer, size_t size)
{
    const char *base = strrchr(self_path, '/');
    size_t n;
    base = base ? base + 1 : (self_path[0] ? self_path : "evesc FMU");
    n = strlen(base);
    if (n > 3 && strcmp(base + n - 3, ".so") == 0) n -= 3;
    snprintf(buffer, size, "%.*s", (int)n, base);
    return buffer;
}

static fmi2Status not_loaded(const char *function)
{
    fprintf(stderr, "evesc FMU loader: %s called without a successfully instantiated FMU\n", function);
    return fmi2Error;
}

/* A growing array of `count` items of `size` bytes: the array with room for one more (grown if need be), or
   NULL if memory ran out (the array is then unchanged). */
void *with_room_for_one(void *items, size_t *capacity, size_t count, size_t size)
{
    if (count == *capacity) {
        size_t wanted = *capacity ? 2 * *capacity : 16;
        void *grown = realloc(items, wanted * size);
        if (grown == NULL) return NULL;
        *capacity = wanted;
        return grown;
    }
    return items;
}

/* Instances that returned fmi2Fatal. FMI 2.0 allows nothing but fmi2FreeInstance after it, and pythonfmu 0.7
   has by then released objects the instance still points to (PySlaveInstance::handle_py_exception ->
   cleanPyObject, which ~PySlaveInstance runs again): such an instance gets no further call forwarded, not
   even its free (its memory is left to the end of the process). */
static pthread_mutex_t fatal_lock = PTHREAD_MUTEX_INITIALIZER;
static fmi2Component *fatal_list;
static size_t fatal_count, fatal_capacity;

static int is_fatal(fmi2Component c)
{
    size_t i;
    int found = 0;
    pthread_mutex_lock(&fatal_lock);
    for (i = 0; i < fatal_count && !found; i++) found = fatal_list[i] == c;
    pthread_mutex_unlock(&fatal_lock);
    return found;
}

static void mark_fatal(fmi2Component c)
{
    fmi2Component *grown;
    pthread_mutex_lock(&fatal_lock);
    grown = with_room_for_one(fatal_list, &fatal_capacity, fatal_count, sizeof *fatal_list);
    if (grown != NULL) {
        fatal_list = grown;
        fatal_list[fatal_count++] = c;
    }
    pthread_mutex_unlock(&fatal_lock);
}

static void forget_fatal(fmi2Component c)
{
    size_t i;
    pthread_mutex_lock(&fatal_lock);
    for (i = 0; i < fatal_count; i++)
        if (fatal_list[i] == c) {
            fatal_list[i] = fatal_list[--fatal_count];
            break;
        }
    pthread_mutex_unlock(&fatal_lock);
}

static fmi2Status refused(const char *function)
{
    fprintf(stderr, "evesc FMU loader: %s refused: this instance returned fmi2Fatal before (FMI 2.0: only "
                    "fmi2FreeInstance may follow)\n", function);
    return fmi2Fatal;
}

/* ---- the exported FMI 2.0 functions ---- */

FMI2_Export const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }

FMI2_Export const char *fmi2GetVersion(void) { return fmi2Version; }

FMI2_Export fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                          fmi2String fmuResourceLocation,
                                          const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                                          fmi2Boolean loggingOn)
{
    static message_t m, tried;   /* under load_lock */
    char model[256];
    int ok;
    pthread_mutex_lock(&load_lock);
    if (!loaded) {
        m.used = tried.used = 0;
        m.text[0] = tried.text[0] = '\0';
        loaded = find_python(&m, &tried) == 0 && load_wrapper(&m) == 0;
        if (!loaded) report(functions, instanceName, model_name(model, sizeof model), m.text);
    }
    ok = loaded;
    pthread_mutex_unlock(&load_lock);
    if (!ok) return NULL;
    if (loggingOn && functions != NULL && functions->logger != NULL)
        log_to(functions->logger, functions->componentEnvironment, instanceName, fmi2OK, "logAll",
               "Python %s from %s%s%s", python_version, python_from, tried.used ? "; not loaded before it:" : "",
               tried.text);
    return instantiate_sharing(instanceName, fmuType, fmuGUID, fmuResourceLocation, functions, visible, loggingOn);
}

FMI2_Export void fmi2FreeInstance(fmi2Component c)
{
    if (!loaded) return;
    forget_shared(c);
    if (is_fatal(c)) {
        forget_fatal(c);
        fprintf(stderr, "evesc FMU loader: fmi2FreeInstance not forwarded: the instance returned fmi2Fatal "
                        "before; its memory is left to the end of the process\n");
        return;
    }
    ((fmi2FreeInstanceTYPE *)forwarded[SLOT_fmi2FreeInstance])(c);
}

/* 1 if a pointer argument the wrapper would read or write through is NULL (refused: *status). */
static int null_argument(fmi2Component c, const char *function, int is_null, const char *what, fmi2Status *status)
{
    if (!is_null) return 0;
    *status = refuse_instance(c, function, "%s is NULL", what);
    return 1;
}

/* Every other function: the wrapper's; fmi2Error before the wrapper is loaded or for a NULL instance (the
   wrapper would read through it); fmi2Fatal, not forwarded, for an instance that returned fmi2Fatal before.
   Some first try the slave's shared objects or check their arguments: `answered` is nonzero if the loader
   answered the call itself (with fmi2OK, unless it set `status`). */
#define FORWARD_UNLESS(answered, name, params, args) \
    FMI2_Export fmi2Status name params \
    { \
        fmi2Status status = fmi2OK; \
        if (!loaded) return not_loaded(#name); \
        if (c == NULL) return refuse_instance(NULL, #name, "the instance is NULL"); \
        if (is_fatal(c)) return refused(#name); \
        if (!(answered)) status = ((name##TYPE *)forwarded[SLOT_##name]) args; \
        if (status == fmi2Fatal) mark_fatal(c); \
        return status; \
    }
#define FORWARD(name, params, args) FORWARD_UNLESS(0, name, params, args)

FORWARD_UNLESS(null_argument(c, "fmi2SetDebugLogging", n > 0 && categories == NULL, "the category array",
                             &status),
               fmi2SetDebugLogging, (fmi2Component c, fmi2Boolean on, size_t n, const fmi2String categories[]),
               (c, on, n, categories))
/* 1 if a time or tolerance the experiment defines is not finite (refused: *status): pythonfmu passes it on. */
static int refused_experiment(fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol, fmi2Real start,
                              fmi2Boolean stopDefined, fmi2Real stop, fmi2Status *status)
{
    const char *name;
    double value;
    if (!isfinite(start)) name = "startTime", value = start;
    else if (stopDefined && !isfinite(stop)) name = "stopTime", value = stop;
    else if (tolDefined && !isfinite(tol)) name = "tolerance", value = tol;
    else return 0;
    *status = refuse_instance(c, "fmi2SetupExperiment", "%s = %s is not finite", name,
                              isnan(value) ? "nan" : value > 0 ? "inf" : "-inf");
    return 1;
}

FORWARD_UNLESS(refused_experiment(c, tolDefined, tol, start, stopDefined, stop, &status), fmi2SetupExperiment,
               (fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol, fmi2Real start, fmi2Boolean stopDefined,
                fmi2Real stop),
               (c, tolDefined, tol, start, stopDefined, stop))
FORWARD(fmi2EnterInitializationMode, (fmi2Component c), (c))
FORWARD(fmi2ExitInitializationMode, (fmi2Component c), (c))
FORWARD(fmi2Terminate, (fmi2Component c), (c))
FMI2_Export fmi2Status fmi2Reset(fmi2Component c)
{
    fmi2Status status;
    if (!loaded) return not_loaded("fmi2Reset");
    if (is_fatal(c)) return refused("fmi2Reset");
    status = reset_sharing(c);
    if (status == fmi2Fatal) mark_fatal(c);
    return status;
}
FORWARD_UNLESS(shared_get(c, vr, n, v, &status), fmi2GetReal,
               (fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[]), (c, vr, n, v))
#define CHECKED(name, type, value_type) \
    FORWARD_UNLESS(refused_references(c, #name, type, vr, n, v, &status), name, \
                   (fmi2Component c, const fmi2ValueReference vr[], size_t n, value_type v[]), (c, vr, n, v))
CHECKED(fmi2GetInteger, TYPE_INTEGER, fmi2Integer)
CHECKED(fmi2GetBoolean, TYPE_BOOLEAN, fmi2Boolean)
CHECKED(fmi2GetString, TYPE_STRING, fmi2String)
FORWARD_UNLESS(shared_set(c, vr, n, v, &status), fmi2SetReal,
               (fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[]), (c, vr, n, v))
CHECKED(fmi2SetInteger, TYPE_INTEGER, const fmi2Integer)
CHECKED(fmi2SetBoolean, TYPE_BOOLEAN, const fmi2Boolean)
CHECKED(fmi2SetString, TYPE_STRING, const fmi2String)
#undef CHECKED
FORWARD_UNLESS(null_argument(c, "fmi2GetFMUstate", s == NULL, "the FMU state pointer", &status),
               fmi2GetFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s))
FORWARD_UNLESS(null_argument(c, "fmi2SetFMUstate", s == NULL, "the FMU state", &status),
               fmi2SetFMUstate, (fmi2Component c, fmi2FMUstate s), (c, s))
FORWARD_UNLESS(null_argument(c, "fmi2FreeFMUstate", s == NULL, "the FMU state pointer", &status),
               fmi2FreeFMUstate, (fmi2Component c, fmi2FMUstate *s), (c, s))
FORWARD_UNLESS(null_argument(c, "fmi2SerializedFMUstateSize", s == NULL || size == NULL,
                             s == NULL ? "the FMU state" : "the size pointer", &status),
               fmi2SerializedFMUstateSize, (fmi2Component c, fmi2FMUstate s, size_t *size), (c, s, size))
FORWARD_UNLESS(null_argument(c, "fmi2SerializeFMUstate", s == NULL || (size > 0 && bytes == NULL),
                             s == NULL ? "the FMU state" : "the byte array", &status),
               fmi2SerializeFMUstate, (fmi2Component c, fmi2FMUstate s, fmi2Byte bytes[], size_t size),
               (c, s, bytes, size))
FORWARD_UNLESS(null_argument(c, "fmi2DeSerializeFMUstate", s == NULL || (size > 0 && bytes == NULL),
                             s == NULL ? "the FMU state pointer" : "the byte array", &status),
               fmi2DeSerializeFMUstate, (fmi2Component c, const fmi2Byte bytes[], size_t size, fmi2FMUstate *s),
               (c, bytes, size, s))
FORWARD(fmi2GetDirectionalDerivative, (fmi2Component c, const fmi2ValueReference unknown[], size_t nu,
                                       const fmi2ValueReference known[], size_t nk, const fmi2Real dv_known[],
                                       fmi2Real dv_unknown[]),
        (c, unknown, nu, known, nk, dv_known, dv_unknown))
FORWARD(fmi2SetRealInputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                      const fmi2Integer order[], const fmi2Real value[]),
        (c, vr, n, order, value))
FORWARD(fmi2GetRealOutputDerivatives, (fmi2Component c, const fmi2ValueReference vr[], size_t n,
                                       const fmi2Integer order[], fmi2Real value[]),
        (c, vr, n, order, value))
/* A step pythonfmu makes for a shared instance (out of the stepping state, where the slave refuses it with
   fmi2Discard) is recorded as pythonfmu's fmi2DoStep records it: the status queries answered here must give
   pythonfmu's answers whichever made the step. */
static fmi2Status forwarded_do_step(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior)
{
    fmi2Status status = ((fmi2DoStepTYPE *)forwarded[SLOT_fmi2DoStep])(c, t, h, noSetPrior);
    if (status == fmi2OK) note_step(c, t + h, 0);
    else if (status == fmi2Discard) note_step(c, t, 1);
    return status;
}

FMI2_Export fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior)
{
    fmi2Status status = fmi2OK;
    if (!loaded) return not_loaded("fmi2DoStep");
    if (c == NULL) return refuse_instance(NULL, "fmi2DoStep", "the instance is NULL");
    if (is_fatal(c)) return refused("fmi2DoStep");
    if (!shared_do_step(c, t, h, &status)) status = forwarded_do_step(c, t, h, noSetPrior);
    if (status == fmi2Fatal) mark_fatal(c);
    return status;
}
FORWARD(fmi2CancelStep, (fmi2Component c), (c))
FORWARD(fmi2GetStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Status *v), (c, s, v))
FORWARD_UNLESS(null_argument(c, "fmi2GetRealStatus", v == NULL, "the value pointer", &status) ||
                   shared_real_status(c, s, v), fmi2GetRealStatus,
               (fmi2Component c, const fmi2StatusKind s, fmi2Real *v), (c, s, v))
FORWARD(fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Integer *v), (c, s, v))
FORWARD_UNLESS(null_argument(c, "fmi2GetBooleanStatus", v == NULL, "the value pointer", &status) ||
                   shared_boolean_status(c, s, v), fmi2GetBooleanStatus,
               (fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v), (c, s, v))
FORWARD(fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind s, fmi2String *v), (c, s, v))
