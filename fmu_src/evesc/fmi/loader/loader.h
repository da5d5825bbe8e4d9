/* What the loader's files share, and nothing more: binaries/linux64/<model>.so of every evesc FMU is
   runtime.c (a Python runtime in the process) and fmu_loader.c (the FMI functions, forwarded to
   pythonfmu's wrapper).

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

#pragma GCC visibility pop

#endif
