/* What the loader's files share, and nothing more: binaries/linux64/<model>.so of every evesc FMU is
   runtime.c (a Python runtime in the process), forward.c (the FMI functions, forwarded to pythonfmu's
   wrapper) and shared_buffers.c (the Real exchange and steps answered from the slave's own buffers).

   Every declaration here is hidden: the library exports the FMI 2.0 functions and evesc_share_buffers
   only, whatever flags it is compiled with. */

#ifndef EVESC_LOADER_H
#define EVESC_LOADER_H

#include <stddef.h>

#include "fmi2Functions.h"   /* before the pragma: FMI2_Export keeps the FMI functions visible */

#pragma GCC visibility push(hidden)

/* ---- runtime.c ---- */

/* A growing message. */
typedef struct { char text[8192]; size_t used; } message_t;

void say(message_t *m, const char *format, ...) __attribute__((format(printf, 2, 3)));
const char *last_dlerror(void);

/* Find and start a runtime, 0 on success; else why in m. Candidates that failed are listed in `tried`. */
int find_python(message_t *m, message_t *tried);
extern char python_from[];      /* the runtime in use: where it came from, its version */
extern char python_version[];

/* ---- forward.c ---- */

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
#undef SLOT

extern void *forwarded[SLOT_COUNT];   /* the wrapper's functions, once loaded */

void log_to(fmi2CallbackLogger logger, fmi2ComponentEnvironment environment, fmi2String instance,
            fmi2Status status, const char *category, const char *format, ...) __attribute__((format(printf, 6, 7)));
const char *model_name(char *buffer, size_t size);
void *with_room_for_one(void *items, size_t *capacity, size_t count, size_t size);

/* ---- shared_buffers.c ---- */

enum { TYPE_REAL, TYPE_INTEGER, TYPE_BOOLEAN, TYPE_STRING };

/* pythonfmu's fmi2Instantiate and fmi2Reset, with the offer of the slave they construct taken. */
fmi2Component instantiate_sharing(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                  fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                                  fmi2Boolean visible, fmi2Boolean loggingOn);
fmi2Status reset_sharing(fmi2Component c);
void forget_shared(fmi2Component c);   /* at fmi2FreeInstance */
void note_step(fmi2Component c, double last_successful_time, int wants_to_terminate);

/* A call refused with fmi2Error, why logged to the instance's host (stderr where there is none). */
fmi2Status refuse_instance(fmi2Component c, const char *function, const char *format, ...)
    __attribute__((format(printf, 3, 4)));
int refused_references(fmi2Component c, const char *function, int type, const fmi2ValueReference vr[], size_t n,
                       const void *values, fmi2Status *status);

/* The fast path: 1 if answered here (its status in *status), 0: ask pythonfmu. */
int shared_get(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real v[], fmi2Status *status);
int shared_set(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real v[], fmi2Status *status);
int shared_do_step(fmi2Component c, double t, double h, fmi2Status *status);
int shared_real_status(fmi2Component c, fmi2StatusKind kind, fmi2Real *v);
int shared_boolean_status(fmi2Component c, fmi2StatusKind kind, fmi2Boolean *v);

#pragma GCC visibility pop

#endif
