/* evesc's FMU loader: binaries/linux64/<model>.so of every evesc FMU (built by `evesc build`).

   pythonfmu's wrapper (beside this file as <model>_pythonfmu.so) calls the Python C API but links no
   libpython. This shim exports the FMI 2.0 co-simulation functions and, at the first fmi2Instantiate (when
   the host's logger is known), makes sure a Python runtime is loaded globally (runtime.c), then loads the
   wrapper and forwards every call to it. The wrapper is loaded RTLD_LOCAL (every copy has the same SONAME)
   by its absolute path, found from this library's own. On a failure the host's logger and stderr get what
   was tried and why (dlerror()), and fmi2Instantiate returns NULL. fmi2GetVersion and fmi2GetTypesPlatform
   answer without Python.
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

/* The functions forwarded to the wrapper, in one list: the enum of their slots and their names. */
#define EVESC_FORWARDED(X) \
    X(fmi2SetDebugLogging) X(fmi2Instantiate) X(fmi2FreeInstance) X(fmi2SetupExperiment) \
    X(fmi2EnterInitializationMode) X(fmi2ExitInitializationMode) X(fmi2Terminate) X(fmi2Reset) \
    X(fmi2GetReal) X(fmi2GetInteger) X(fmi2GetBoolean) X(fmi2GetString) \
    X(fmi2SetReal) X(fmi2SetInteger) X(fmi2SetBoolean) X(fmi2SetString) \
    X(fmi2GetFMUstate) X(fmi2SetFMUstate) X(fmi2FreeFMUstate) X(fmi2SerializedFMUstateSize) \
    X(fmi2SerializeFMUstate) X(fmi2DeSerializeFMUstate) X(fmi2GetDirectionalDerivative) \
    X(fmi2SetRealInputDerivatives) X(fmi2GetRealOutputDerivatives) X(fmi2DoStep) X(fmi2CancelStep) \
    X(fmi2GetStatus) X(fmi2GetRealStatus) X(fmi2GetIntegerStatus) X(fmi2GetBooleanStatus) \
    X(fmi2GetStringStatus)

#define SLOT(name) SLOT_##name,
enum { EVESC_FORWARDED(SLOT) SLOT_COUNT };
#define NAME(name) #name,
static const char *const forwarded_names[SLOT_COUNT] = { EVESC_FORWARDED(NAME) };

static void *forwarded[SLOT_COUNT];        /* the wrapper's functions, once loaded */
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

/* pythonfmu's finalizePythonInterpreter (exported by 0.6.9 and later), called once before its library's
   static destructors run.

   The wrapper keeps its PyState in a static std::shared_ptr that two things release: its C++ static
   destructor, registered with __cxa_atexit when the library is loaded, and a library destructor
   (__attribute__((destructor)) onLibraryUnload) that calls finalizePythonInterpreter(), `pyState = nullptr`.
   At dlclose the library destructor runs first and the static destructor finds an empty pointer. But the
   wrapper is loaded RTLD_NODELETE here, so it is still loaded at exit(), where every __cxa_atexit handler
   runs before _dl_fini calls the library destructors: the static destructor frees the PyState block, then
   finalizePythonInterpreter reads the destroyed shared_ptr and decrements the reference count inside the
   freed block (valgrind: "Invalid read of size 4 at finalizePythonInterpreter ... 8 bytes inside a block of
   size 128 free'd"). When that block sits in a malloc bin, those bytes are its list pointer, and a later free
   aborts with "corrupted double-linked list" (issue 12: at the end of `evesc run`, in OpenBLAS's
   gotoblas_quit -> pthread_join -> _dl_deallocate_tls -> free).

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
static void log_to(fmi2CallbackLogger logger, fmi2ComponentEnvironment environment, fmi2String instance,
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

static const char *model_name(char *buffer, size_t size)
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
static void *with_room_for_one(void *items, size_t *capacity, size_t count, size_t size)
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
   has by then released objects the instance still points to (issue 12): such an instance gets no further call
   forwarded, not even its free (its memory is left to the end of the process). */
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

/* ---- the Real exchange of a stepping instance, answered without pythonfmu (issue 15) ----

   pythonfmu's fmi2GetReal and fmi2SetReal build a Python int per value reference and a float per value
   (Py_BuildValue, which parses its format string each time), call the slave's Python method by name and then
   its log flush: for the plant's 44 outputs the most expensive call of a co-simulation step. An evesc slave
   keeps its Reals in one Python list indexed by value reference (evesc/fmi/slave.py), so while it is stepping
   this loader reads and writes that list itself, under the GIL, through Python's stable C API.

   The slave offers its list during fmi2Instantiate, from its constructor: it opens this library by its path
   (dlopen RTLD_NOLOAD: the host has loaded it) and calls evesc_share_buffers with the list, a ctypes int that
   is nonzero while it is in the stepping state, the value references of its inputs and those of each type.
   The offer is taken only while this thread is inside this library's fmi2Instantiate (or fmi2Reset, where
   pythonfmu makes a new slave), and kept only if the instance is created.
   Getting Reals, and setting inputs, are then answered here while the flag is set; anything else (another
   state, a parameter, a value reference out of range, an item that is not a number) goes to pythonfmu as
   before.

   Whatever the state, a get or set of such an instance naming a value reference that is no variable of its
   type is refused here with fmi2Error, logged to the host, before pythonfmu sees it: pythonfmu passes a value
   reference to Python as a C int (0xFFFFFFFF, a common "no variable", becomes -1, a valid index from the end
   of a list), and any exception the slave raises for it becomes fmi2Fatal, which ends the instance. FMI 2.0
   asks for fmi2Error and a usable instance. A check is one comparison per value reference.

   fmi2DoStep of such an instance in the stepping state calls the do_step the slave offered here (its compiled
   step, evesc/fmi/stepping.py; in another state pythonfmu's call reaches the slave's checks, which refuse
   it), without pythonfmu's PyObject_CallMethod by name and log flush: only when
   do_step left messages in the slave's log queue is pythonfmu asked to flush them to the host's logger (by
   an fmi2GetReal of no variables, which calls the slave and then flushes). The loader then also keeps what
   pythonfmu's fmi2DoStep keeps for fmi2GetRealStatus (fmi2LastSuccessfulTime) and fmi2GetBooleanStatus
   (fmi2Terminated), with pythonfmu's values, for the steps it makes and those it forwards, and answers those
   two itself. Those values: after fmi2OK the step's end; after fmi2Discard (a step the slave refused, the
   instance unchanged and usable) the step's start, and fmi2Terminated true from then on. FMI 2.0 lets
   fmi2Terminated be asked after a discard; true tells the master that the slave goes no further by itself,
   and a binary without this loader (pythonfmu's wrapper alone) answers the same. The loader holds a
   reference to the objects it was given until fmi2FreeInstance (or fmi2Reset). */
typedef int (*gil_ensure_t)(void);
typedef void (*gil_release_t)(int);
typedef void (*ref_t)(void *);
typedef long (*list_size_t)(void *);
typedef void *(*list_get_t)(void *, long);
typedef int (*list_set_t)(void *, long, void *);
typedef double (*as_double_t)(void *);
typedef void *(*from_double_t)(double);
typedef void *(*err_occurred_t)(void);
typedef void (*err_clear_t)(void);
typedef void *(*call_t)(void *, ...);
typedef int (*is_true_t)(void *);
typedef void (*write_unraisable_t)(void *);

static struct {
    gil_ensure_t gil_ensure;
    gil_release_t gil_release;
    ref_t incref, decref;
    list_size_t list_size;
    list_get_t list_get;
    list_set_t list_set;
    as_double_t as_double;
    from_double_t from_double;
    err_occurred_t err_occurred;
    err_clear_t err_clear;
    call_t call;
    is_true_t is_true;
    write_unraisable_t write_unraisable;
} py;

typedef struct {
    fmi2Component component;
    void *reals;                  /* the slave's Real buffer: a Python list, indexed by value reference */
    void *flag_owner;             /* the ctypes int holding `stepping` */
    const volatile int *stepping; /* nonzero while the slave is in the stepping state */
    size_t inputs_lo, inputs_hi;  /* the inputs' value references: [lo, hi) */
    void *do_step;                /* the slave's do_step(current_time, step_size) -> bool, while stepping */
    void *log_queue;              /* the slave's list of log messages, which pythonfmu flushes */
    double last_successful_time;  /* as pythonfmu's fmi2DoStep keeps them: NaN before the first step */
    int wants_to_terminate;
    struct shared_info *info;     /* what the checks and refusals need (owned; NULL: not offered) */
} shared_t;

/* Apart, so that the copy of shared_t each call makes stays small. */
typedef struct shared_info {
    size_t refs[4][2];            /* the value references of each type (TYPE_REAL...): [lo, hi) */
    fmi2CallbackLogger logger;    /* the host's, for the loader's own refusals (NULL: stderr) */
    fmi2ComponentEnvironment environment;
    char instance[];              /* the instance's name */
} shared_info_t;

enum { TYPE_REAL, TYPE_INTEGER, TYPE_BOOLEAN, TYPE_STRING };
static const char *const type_names[] = { "a Real", "an Integer", "a Boolean", "a String" };

static __thread shared_t *offered;   /* set while this thread is in fmi2Instantiate: where an offer goes */
static pthread_mutex_t shared_lock = PTHREAD_MUTEX_INITIALIZER;
static shared_t *shared_list;
static size_t shared_count, shared_capacity;

static int find_python_api(void)
{
    if (py.gil_ensure != NULL) return 0;
#define API(field, type, name) if ((py.field = (type)dlsym(RTLD_DEFAULT, name)) == NULL) return -1;
    API(gil_release, gil_release_t, "PyGILState_Release")
    API(incref, ref_t, "Py_IncRef")
    API(decref, ref_t, "Py_DecRef")
    API(list_size, list_size_t, "PyList_Size")
    API(list_get, list_get_t, "PyList_GetItem")
    API(list_set, list_set_t, "PyList_SetItem")
    API(as_double, as_double_t, "PyFloat_AsDouble")
    API(from_double, from_double_t, "PyFloat_FromDouble")
    API(err_occurred, err_occurred_t, "PyErr_Occurred")
    API(err_clear, err_clear_t, "PyErr_Clear")
    API(call, call_t, "PyObject_CallFunctionObjArgs")
    API(is_true, is_true_t, "PyObject_IsTrue")
    API(write_unraisable, write_unraisable_t, "PyErr_WriteUnraisable")
    API(gil_ensure, gil_ensure_t, "PyGILState_Ensure")   /* last: it marks the table complete */
#undef API
    return 0;
}

/* Called by the slave's constructor with the GIL held (ctypes.PyDLL). 1 if the offer is taken. refs: the
   value references of each type, [lo, hi), in the order Real, Integer, Boolean, String. */
__attribute__((visibility("default"))) int evesc_share_buffers(void *reals, void *flag_owner, const int *stepping,
                                                               size_t inputs_lo, size_t inputs_hi, void *do_step,
                                                               void *log_queue, const size_t refs[8])
{
    int i;
    if (offered == NULL || offered->reals != NULL || offered->info == NULL || reals == NULL || flag_owner == NULL ||
        stepping == NULL || do_step == NULL || log_queue == NULL || inputs_lo > inputs_hi || refs == NULL ||
        find_python_api() != 0)
        return 0;
    for (i = 0; i < 4; i++)
        if (refs[2 * i] > refs[2 * i + 1]) return 0;
    /* the Real list is indexed by value reference: the Reals' value references start at 0 */
    if (refs[0] != 0 || inputs_lo < refs[0] || inputs_hi > refs[1]) return 0;
    for (i = 0; i < 4; i++) {
        offered->info->refs[i][0] = refs[2 * i];
        offered->info->refs[i][1] = refs[2 * i + 1];
    }
    py.incref(reals);
    py.incref(flag_owner);
    py.incref(do_step);
    py.incref(log_queue);
    offered->reals = reals;
    offered->flag_owner = flag_owner;
    offered->stepping = stepping;
    offered->inputs_lo = inputs_lo;
    offered->inputs_hi = inputs_hi;
    offered->do_step = do_step;
    offered->log_queue = log_queue;
    return 1;
}

/* The entry of instance c in shared_list, or NULL; under shared_lock. */
static shared_t *entry_of(fmi2Component c)
{
    size_t i;
    for (i = 0; i < shared_count; i++)
        if (shared_list[i].component == c) return &shared_list[i];
    return NULL;
}

static void release_shared(shared_t *s)
{
    int gil;
    free(s->info);
    s->info = NULL;
    if (s->reals == NULL) return;
    gil = py.gil_ensure();
    py.decref(s->reals);
    py.decref(s->flag_owner);
    py.decref(s->do_step);
    py.decref(s->log_queue);
    py.gil_release(gil);
    s->reals = NULL;
}

static void keep_shared(fmi2Component c, shared_t *s)
{
    shared_t *grown;
    pthread_mutex_lock(&shared_lock);
    grown = with_room_for_one(shared_list, &shared_capacity, shared_count, sizeof *shared_list);
    if (grown != NULL) {
        shared_list = grown;
        s->component = c;
        shared_list[shared_count++] = *s;
        s->reals = NULL;   /* the list holds the references and the information now */
        s->info = NULL;
    }
    pthread_mutex_unlock(&shared_lock);
    release_shared(s);     /* not kept (no memory): pythonfmu answers every call */
}

/* Around a forwarded call in which pythonfmu constructs a slave (fmi2Instantiate, fmi2Reset): the slave's
   constructor may offer its Reals (evesc_share_buffers) into *offer; kept for instance c if the call made one.
   The host's logger and the instance's name (fmi2Instantiate; NULL: fmi2Reset, which keeps the old ones). */
static void open_offer(shared_t *offer, const fmi2CallbackFunctions *functions, fmi2String instance)
{
    offer->last_successful_time = NAN;   /* pythonfmu's, before the first step */
    if (instance != NULL) {   /* not kept if there is no memory for it: nothing is then shared */
        size_t n = strlen(instance) + 1;
        if ((offer->info = calloc(1, sizeof *offer->info + n)) != NULL) {
            memcpy(offer->info->instance, instance, n);
            if (functions != NULL) {
                offer->info->logger = functions->logger;
                offer->info->environment = functions->componentEnvironment;
            }
        }
    }
    offered = offer;
}

static void close_offer(fmi2Component c, int made, shared_t *offer)
{
    offered = NULL;
    if (made && offer->reals != NULL) keep_shared(c, offer);
    else release_shared(offer);
}

/* Drop the instance's entry; *kept (if given) gets its DoStep status, for fmi2Reset to carry over. */
static void forget_shared(fmi2Component c, shared_t *kept)
{
    shared_t s = { 0 }, *e;
    pthread_mutex_lock(&shared_lock);
    if ((e = entry_of(c)) != NULL) {
        s = *e;
        *e = shared_list[--shared_count];
    }
    pthread_mutex_unlock(&shared_lock);
    if (kept != NULL && s.reals != NULL) {
        kept->last_successful_time = s.last_successful_time;
        kept->wants_to_terminate = s.wants_to_terminate;
        kept->info = s.info;   /* moved */
        s.info = NULL;
    }
    release_shared(&s);
}

static int find_shared(fmi2Component c, shared_t *found)
{
    shared_t *e;
    pthread_mutex_lock(&shared_lock);
    if ((e = entry_of(c)) != NULL) *found = *e;
    pthread_mutex_unlock(&shared_lock);
    return e != NULL;
}

/* A call refused with fmi2Error, why logged to the host (stderr where the loader has no logger for it). */
static fmi2Status refuse(const shared_t *s, const char *function, const char *format, ...)
{
    char why[512], model[256];
    va_list args;
    va_start(args, format);
    vsnprintf(why, sizeof why, format, args);
    va_end(args);
    model_name(model, sizeof model);
    if (s != NULL && s->info != NULL && s->info->logger != NULL)
        log_to(s->info->logger, s->info->environment, s->info->instance, fmi2Error, "logStatusError",
               "%s %s: %s refused: %s", model, s->info->instance, function, why);
    else
        fprintf(stderr, "evesc FMU loader: %s: %s refused: %s\n", model, function, why);
    return fmi2Error;
}

/* fmi2OK if each of the n value references is a variable of the type; else the call is refused. */
static fmi2Status check_references(const shared_t *s, const char *function, int type,
                                   const fmi2ValueReference vr[], size_t n)
{
    size_t i, lo = s->info->refs[type][0], hi = s->info->refs[type][1];
    for (i = 0; i < n; i++) {
        if (vr[i] >= lo && vr[i] < hi) continue;
        if (lo == hi)
            return refuse(s, function, "value reference %lu is not %s variable (the model has none)",
                          (unsigned long)vr[i], type_names[type]);
        return refuse(s, function, "value reference %lu is not %s variable (those are %zu to %zu)",
                      (unsigned long)vr[i], type_names[type], lo, hi - 1);
    }
    return fmi2OK;
}

/* 1 if a get or set of n values has a NULL array (refused: *status); pythonfmu would read through it. */
static int null_arrays(const shared_t *s, const char *function, const void *vr, size_t n, const void *values,
                       fmi2Status *status)
{
    if (n == 0 || (vr != NULL && values != NULL)) return 0;
    *status = refuse(s, function, "%s is NULL with nvr = %zu", vr == NULL ? "the value reference array" :
                     "the value array", n);
    return 1;
}

/* 1 if a pointer argument the wrapper would read or write through is NULL (refused: *status). */
static int null_argument(fmi2Component c, const char *function, int is_null, const char *what, fmi2Status *status)
{
    shared_t s;
    if (!is_null) return 0;
    *status = refuse(find_shared(c, &s) ? &s : NULL, function, "%s is NULL", what);
    return 1;
}

/* 1 if the call of a get or set of the type was refused here (*status), for a NULL array or a value reference
   of no variable of its type; 0: forward it. */
static int refused_references(fmi2Component c, const char *function, int type, const fmi2ValueReference vr[],
                              size_t n, const void *values, fmi2Status *status)
{
    shared_t s;
    int found = find_shared(c, &s);
    if (null_arrays(found ? &s : NULL, function, vr, n, values, status)) return 1;
    if (!found) return 0;
    *status = check_references(&s, function, type, vr, n);
    return *status != fmi2OK;
}

/* 1 if the call was answered here: every value read from the shared list, or refused (*status); 0: ask
   pythonfmu (every value reference is then a Real's; v may be partly written). */
static int shared_get(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[], fmi2Status *status)
{
    shared_t s;
    int gil, ok = 1;
    long size;
    size_t i, limit;
    int found = find_shared(c, &s);
    if (null_arrays(found ? &s : NULL, "fmi2GetReal", vr, n, v, status)) return 1;
    if (!found) return 0;
    gil = py.gil_ensure();
    if (!*s.stepping) {
        ok = 0;
    } else {
        /* The value references' check, on the way: one compare each (the Reals start at 0 and are in the list). */
        size = py.list_size(s.reals);
        limit = size < 0 ? 0 : (size_t)size < s.info->refs[TYPE_REAL][1] ? (size_t)size : s.info->refs[TYPE_REAL][1];
        for (i = 0; i < n && ok; i++) {
            double x;
            if (vr[i] >= limit) {
                ok = 0;
                break;
            }
            x = py.as_double(py.list_get(s.reals, (long)vr[i]));
            if (x == -1.0 && py.err_occurred() != NULL) {
                py.err_clear();
                ok = 0;
            }
            v[i] = x;
        }
    }
    py.gil_release(gil);
    if (ok) return 1;
    /* Not answered here: refused if a value reference is no Real, else pythonfmu's. */
    *status = check_references(&s, "fmi2GetReal", TYPE_REAL, vr, n);
    return *status != fmi2OK;
}

/* The DoStep status of a shared instance, as pythonfmu's fmi2DoStep records it. */
static void note_step(fmi2Component c, double last_successful_time, int wants_to_terminate)
{
    shared_t *e;
    pthread_mutex_lock(&shared_lock);
    if ((e = entry_of(c)) != NULL) {
        e->last_successful_time = last_successful_time;
        if (wants_to_terminate) e->wants_to_terminate = 1;
    }
    pthread_mutex_unlock(&shared_lock);
}

/* 1 if the step was made here (its status in *status); 0: ask pythonfmu. */
static int shared_do_step(fmi2Component c, double t, double h, fmi2Status *status)
{
    shared_t s;
    int gil, pending = 0;
    void *t_object, *h_object, *result = NULL;
    if (!find_shared(c, &s)) return 0;
    gil = py.gil_ensure();
    if (!*s.stepping) {   /* the offered do_step makes steps only: pythonfmu's refuses out of the stepping state */
        py.gil_release(gil);
        return 0;
    }
    t_object = py.from_double(t);
    h_object = py.from_double(h);
    if (t_object != NULL && h_object != NULL) result = py.call(s.do_step, t_object, h_object, NULL);
    if (t_object != NULL) py.decref(t_object);
    if (h_object != NULL) py.decref(h_object);
    if (result == NULL) {
        /* do_step lets no exception out: this is out of memory, or an exception raised before its first line
           (a host's Ctrl-C). pythonfmu says fmi2Fatal too. Printed and cleared: nothing may reach the host's
           Python, and PyErr_Print would end the process on a SystemExit. */
        py.write_unraisable(s.do_step);
        *status = fmi2Fatal;
    } else {
        int ok = py.is_true(result);
        if (ok < 0) py.err_clear();   /* no exception may reach the host's Python: do_step said no step */
        *status = ok == 1 ? fmi2OK : fmi2Discard;
        py.decref(result);
    }
    pending = py.list_size(s.log_queue) > 0;
    py.gil_release(gil);
    if (*status == fmi2OK) note_step(c, t + h, 0);
    else if (*status == fmi2Discard) note_step(c, t, 1);
    if (pending) (void)((fmi2GetRealTYPE *)forwarded[SLOT_fmi2GetReal])(c, NULL, 0, NULL);   /* flush the log */
    return 1;
}

/* 1 if every value was an input and was set, or the call was refused (*status, nothing set); 0 (nothing
   set): ask pythonfmu (every value reference is then a Real's). */
static int shared_set(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[],
                      fmi2Status *status)
{
    shared_t s;
    int gil, ok = 1;
    size_t i;
    int found = find_shared(c, &s);
    if (null_arrays(found ? &s : NULL, "fmi2SetReal", vr, n, v, status)) return 1;
    if (!found) return 0;
    for (i = 0; i < n; i++)
        if (vr[i] < s.inputs_lo || vr[i] >= s.inputs_hi) {
            /* not only inputs: refused if one is no Real, else pythonfmu's (nothing is set here) */
            *status = check_references(&s, "fmi2SetReal", TYPE_REAL, vr, n);
            return *status != fmi2OK;
        }
    gil = py.gil_ensure();
    if (!*s.stepping || py.list_size(s.reals) < (long)s.inputs_hi) {
        ok = 0;
    } else {
        for (i = 0; i < n && ok; i++) {
            void *value = py.from_double(v[i]);
            if (value == NULL) {
                py.err_clear();
                ok = 0;   /* out of memory: pythonfmu will say so (the values before i are set) */
            } else {
                (void)py.list_set(s.reals, (long)vr[i], value);   /* steals the new value, drops the old */
            }
        }
    }
    py.gil_release(gil);
    return ok;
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
    {
        shared_t offer = { 0 };
        fmi2Component c;
        open_offer(&offer, functions, instanceName ? instanceName : "");
        c = ((fmi2InstantiateTYPE *)forwarded[SLOT_fmi2Instantiate])(instanceName, fmuType, fmuGUID,
                                                                     fmuResourceLocation, functions, visible,
                                                                     loggingOn);
        close_offer(c, c != NULL, &offer);
        return c;
    }
}

FMI2_Export void fmi2FreeInstance(fmi2Component c)
{
    if (!loaded) return;
    forget_shared(c, NULL);
    if (is_fatal(c)) {
        forget_fatal(c);
        fprintf(stderr, "evesc FMU loader: fmi2FreeInstance not forwarded: the instance returned fmi2Fatal "
                        "before; its memory is left to the end of the process\n");
        return;
    }
    ((fmi2FreeInstanceTYPE *)forwarded[SLOT_fmi2FreeInstance])(c);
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
        if (c == NULL) return refuse(NULL, #name, "the instance is NULL"); \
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
    shared_t s;
    if (!isfinite(start)) name = "startTime", value = start;
    else if (stopDefined && !isfinite(stop)) name = "stopTime", value = stop;
    else if (tolDefined && !isfinite(tol)) name = "tolerance", value = tol;
    else return 0;
    *status = refuse(find_shared(c, &s) ? &s : NULL, "fmi2SetupExperiment", "%s = %s is not finite", name,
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
/* pythonfmu's fmi2Reset replaces the slave by a new Python instance of its class: the shared Reals of the
   old one are dropped first, and the new one may offer its own, as at fmi2Instantiate. */
FMI2_Export fmi2Status fmi2Reset(fmi2Component c)
{
    shared_t offer = { 0 };
    fmi2Status status;
    if (!loaded) return not_loaded("fmi2Reset");
    if (is_fatal(c)) return refused("fmi2Reset");
    open_offer(&offer, NULL, NULL);
    forget_shared(c, &offer);   /* pythonfmu keeps its step status over a reset */
    status = ((fmi2ResetTYPE *)forwarded[SLOT_fmi2Reset])(c);
    close_offer(c, status <= fmi2Warning, &offer);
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
    if (c == NULL) return refuse(NULL, "fmi2DoStep", "the instance is NULL");
    if (is_fatal(c)) return refused("fmi2DoStep");
    if (!shared_do_step(c, t, h, &status)) status = forwarded_do_step(c, t, h, noSetPrior);
    if (status == fmi2Fatal) mark_fatal(c);
    return status;
}
FORWARD(fmi2CancelStep, (fmi2Component c), (c))
FORWARD(fmi2GetStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Status *v), (c, s, v))
static int shared_real_status(fmi2Component c, fmi2StatusKind kind, fmi2Real *v, fmi2Status *status)
{
    shared_t s;
    if (null_argument(c, "fmi2GetRealStatus", v == NULL, "the value pointer", status)) return 1;
    if (kind != fmi2LastSuccessfulTime || !find_shared(c, &s)) return 0;
    *v = s.last_successful_time;
    return 1;
}

static int shared_boolean_status(fmi2Component c, fmi2StatusKind kind, fmi2Boolean *v, fmi2Status *status)
{
    shared_t s;
    if (null_argument(c, "fmi2GetBooleanStatus", v == NULL, "the value pointer", status)) return 1;
    if (kind != fmi2Terminated || !find_shared(c, &s)) return 0;
    *v = s.wants_to_terminate ? fmi2True : fmi2False;
    return 1;
}

FORWARD_UNLESS(shared_real_status(c, s, v, &status), fmi2GetRealStatus,
               (fmi2Component c, const fmi2StatusKind s, fmi2Real *v), (c, s, v))
FORWARD(fmi2GetIntegerStatus, (fmi2Component c, const fmi2StatusKind s, fmi2Integer *v), (c, s, v))
FORWARD_UNLESS(shared_boolean_status(c, s, v, &status), fmi2GetBooleanStatus,
               (fmi2Component c, const fmi2StatusKind s, fmi2Boolean *v), (c, s, v))
FORWARD(fmi2GetStringStatus, (fmi2Component c, const fmi2StatusKind s, fmi2String *v), (c, s, v))
