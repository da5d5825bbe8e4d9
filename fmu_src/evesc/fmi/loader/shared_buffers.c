/* The shared-buffer fast path: fmi2GetReal, fmi2SetReal and fmi2DoStep of a stepping evesc slave answered
   from the slave's own Python objects, without pythonfmu, and the value-reference checks that protect a
   usable instance from pythonfmu's fatal answer to a wrong value reference.

   It answers pythonfmu 0.7.0's wrapper (NTNU-IHB/PythonFMU, src/pythonfmu/PySlaveInstance.cpp):
   PySlaveInstance::GetReal and SetReal build a Python list with a Py_BuildValue("i") per value reference
   and a Py_BuildValue("d") per value (which parses its format string each time), call the slave's
   get_real or set_real by name (PyObject_CallMethod) and then flush its log (clearLogBuffer);
   PySlaveInstance::Step calls the slave's "do_step" by name the same way. Those calls cost more than the
   work they carry in a co-simulation step. An evesc slave keeps its Reals in one Python list indexed by value
   reference (evesc/fmi/slave.py), so while it is stepping this loader reads and writes that list itself,
   under the GIL, through Python's stable C API. The day pythonfmu exchanges Reals without building Python
   objects per value, and rejects an unknown value reference with fmi2Error, this file can go.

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
   reference to Python as a C int (Py_BuildValue("i", vr[i]): 0xFFFFFFFF, a common "no variable", becomes
   -1, a valid index from the end of a list), and any exception the slave raises for it becomes fmi2Fatal
   (PySlaveInstance::handle_py_exception throws pythonfmu::fatal_error, which src/pythonfmu/fmi2.cpp returns
   as fmi2Fatal), which ends the instance. FMI 2.0 asks for fmi2Error and a usable instance. A check is one
   comparison per value reference.

   fmi2DoStep of such an instance in the stepping state calls the do_step the slave offered here (its compiled
   step, evesc/fmi/stepping.py; in another state pythonfmu's call reaches the slave's checks, which refuse
   it), without pythonfmu's PyObject_CallMethod by name and log flush: only when
   do_step left messages in the slave's log queue is pythonfmu asked to flush them to the host's logger (by
   an fmi2GetReal of no variables, which calls the slave and then flushes). The loader then also keeps what
   pythonfmu's fmi2DoStep (src/pythonfmu/fmi2.cpp: Fmi2Component's lastSuccessfulTime and wantsToTerminate)
   keeps for fmi2GetRealStatus (fmi2LastSuccessfulTime) and fmi2GetBooleanStatus
   (fmi2Terminated), with pythonfmu's values, for the steps it makes and those it forwards, and answers those
   two itself. Those values: after fmi2OK the step's end; after fmi2Discard (a step the slave refused, the
   instance unchanged and usable) the step's start, and fmi2Terminated true from then on. FMI 2.0 lets
   fmi2Terminated be asked after a discard; true tells the master that the slave goes no further by itself,
   and a binary without this loader (pythonfmu's wrapper alone) answers the same. The loader holds a
   reference to the objects it was given until fmi2FreeInstance (or fmi2Reset).
*/

#define _GNU_SOURCE
#include <dlfcn.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "loader.h"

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
static void forget_entry(fmi2Component c, shared_t *kept)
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


/* 1 if the call of a get or set of the type was refused here (*status), for a NULL array or a value reference
   of no variable of its type; 0: forward it. */
int refused_references(fmi2Component c, const char *function, int type, const fmi2ValueReference vr[],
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
int shared_get(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[], fmi2Status *status)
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
void note_step(fmi2Component c, double last_successful_time, int wants_to_terminate)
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
int shared_do_step(fmi2Component c, double t, double h, fmi2Status *status)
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
int shared_set(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[],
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

void forget_shared(fmi2Component c)
{
    forget_entry(c, NULL);
}

fmi2Status refuse_instance(fmi2Component c, const char *function, const char *format, ...)
{
    char why[512];
    shared_t s;
    va_list args;
    va_start(args, format);
    vsnprintf(why, sizeof why, format, args);
    va_end(args);
    return refuse(c != NULL && find_shared(c, &s) ? &s : NULL, function, "%s", why);
}

fmi2Component instantiate_sharing(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                  fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                                  fmi2Boolean visible, fmi2Boolean loggingOn)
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

/* pythonfmu's fmi2Reset replaces the slave by a new Python instance of its class: the shared Reals of the
   old one are dropped first, and the new one may offer its own, as at fmi2Instantiate. */
fmi2Status reset_sharing(fmi2Component c)
{
    shared_t offer = { 0 };
    fmi2Status status;
    open_offer(&offer, NULL, NULL);
    forget_entry(c, &offer);   /* pythonfmu keeps its step status over a reset */
    status = ((fmi2ResetTYPE *)forwarded[SLOT_fmi2Reset])(c);
    close_offer(c, status <= fmi2Warning, &offer);
    return status;
}

/* fmi2GetRealStatus and fmi2GetBooleanStatus: the step status this file keeps, as pythonfmu's. */
int shared_real_status(fmi2Component c, fmi2StatusKind kind, fmi2Real *v)
{
    shared_t s;
    if (kind != fmi2LastSuccessfulTime || !find_shared(c, &s)) return 0;
    *v = s.last_successful_time;
    return 1;
}

int shared_boolean_status(fmi2Component c, fmi2StatusKind kind, fmi2Boolean *v)
{
    shared_t s;
    if (kind != fmi2Terminated || !find_shared(c, &s)) return 0;
    *v = s.wants_to_terminate ? fmi2True : fmi2False;
    return 1;
}
