/* The runtime start: before the first fmi2Instantiate reaches pythonfmu's wrapper, a Python runtime is
   loaded into the process and initialised, or the one already there is used.

   It answers pythonfmu 0.7.0's wrapper (NTNU-IHB/PythonFMU, src/CMakeLists.txt: the pythonfmu-export
   library links Python3::Module), which calls the Python C API but links no libpython: a host that is not a
   Python process cannot load it ("undefined symbol: _Py_NoneStruct"), unless it preloads one. The wrapper's
   own start (src/pythonfmu/PyState.hpp, PyState::Worker) calls Py_Initialize only when Py_IsInitialized()
   is false, on a thread of its own, with Python's signal handlers and with the standard library found from
   the program name; once this file has started the runtime, that worker finds it initialised and ends.
   The day the wrapper links its libpython and starts it as below, this file can go (with EVESC_LIBPYTHON).

   Where the runtime comes from, in order:

   1. a Python already in the process (dlsym(RTLD_DEFAULT, "Py_IsInitialized")): fmpy, libcosimpy, any
      Python host; nothing is loaded;
   2. else the library named by the environment variable EVESC_LIBPYTHON; if it is set and fails, nothing
      else is tried;
   3. else the libpython of the interpreter that built the FMU (EVESC_BUILD_LIBPYTHON, recorded at build
      time), then the usual names libpython3.X.so.1.0, the build's minor version first, then 3.14 to 3.10,
      found by the dynamic linker (LD_LIBRARY_PATH, the ld.so cache, the system folders).

   The runtime is loaded RTLD_GLOBAL (compiled extension modules loaded later need its symbols), never
   unloaded, and initialised without Python's signal handlers (Py_InitializeEx(0): Ctrl-C stays the host's);
   the GIL is then released, so that the wrapper's PyGILState_Ensure works from any thread. On a failure
   the message says what was tried and why (dlerror()). Several FMUs in one process share one interpreter
   (the first one loaded or found).
*/

#define _GNU_SOURCE
#include <dlfcn.h>
#include <limits.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <wchar.h>

#include "loader.h"

#ifndef EVESC_BUILD_LIBPYTHON
#define EVESC_BUILD_LIBPYTHON ""   /* the build interpreter's libpython, absolute; "" if it has none */
#endif
#ifndef EVESC_BUILD_PYTHON_MINOR
#define EVESC_BUILD_PYTHON_MINOR 0 /* 11 for Python 3.11 */
#endif

#define LIBPYTHON_VARIABLE "EVESC_LIBPYTHON"
#define OLDEST_MINOR 10            /* the FMU sources need Python 3.10 or newer */
#define NEWEST_MINOR 14

char python_from[PATH_MAX + 64];   /* the runtime in use: where it came from, its version */
char python_version[32];

typedef int (*is_initialized_t)(void);
typedef void (*initialize_ex_t)(int);
typedef void *(*save_thread_t)(void);
typedef const char *(*get_version_t)(void);
typedef void (*set_python_home_t)(const wchar_t *);
typedef wchar_t *(*decode_locale_t)(const char *, size_t *);

void say(message_t *m, const char *format, ...)
{
    va_list args;
    int n;
    if (m->used >= sizeof m->text - 1) return;
    va_start(args, format);
    n = vsnprintf(m->text + m->used, sizeof m->text - m->used, format, args);
    va_end(args);
    if (n > 0) m->used += (size_t)n < sizeof m->text - m->used ? (size_t)n : sizeof m->text - 1 - m->used;
}

const char *last_dlerror(void)
{
    const char *e = dlerror();
    return e ? e : "(no dlerror message)";
}

/* "3.11.7 (main, ...)" -> 11, or -1 if it is not a Python 3. */
static int python_minor(const char *version)
{
    int major = 0, minor = -1;
    if (version == NULL || sscanf(version, "%d.%d", &major, &minor) != 2 || major != 3) return -1;
    return minor;
}

/* The installation a libpython belongs to: the folder above it holding lib/python3.M/os.py (a pyenv or
   /usr/local prefix, Debian's /usr), or "" (a Python linked into the host executable, say). */
static void find_home(void *lib, int minor, char *home, size_t size)
{
    Dl_info info;
    char path[PATH_MAX], probe[PATH_MAX + 64];
    struct stat st;
    int up;
    home[0] = '\0';
    if (!dladdr(dlsym(lib, "Py_GetVersion"), &info) || !info.dli_fname || !realpath(info.dli_fname, path)) return;
    for (up = 0; up < 4; up++) {
        char *slash = strrchr(path, '/');
        if (slash == NULL || slash == path) return;
        *slash = '\0';
        snprintf(probe, sizeof probe, "%s/lib/python3.%d/os.py", path, minor);
        if (stat(probe, &st) == 0) {
            snprintf(home, size, "%s", path);
            return;
        }
    }
}

/* Check a runtime (a dlopen handle or RTLD_DEFAULT) is a Python 3.10+ and make sure it is initialised,
   with the GIL released. 0 on success. */
static int start_python(void *lib, const char *where, message_t *m)
{
    is_initialized_t is_initialized = (is_initialized_t)dlsym(lib, "Py_IsInitialized");
    initialize_ex_t initialize_ex = (initialize_ex_t)dlsym(lib, "Py_InitializeEx");
    save_thread_t save_thread = (save_thread_t)dlsym(lib, "PyEval_SaveThread");
    get_version_t get_version = (get_version_t)dlsym(lib, "Py_GetVersion");
    const char *version;
    if (!is_initialized || !initialize_ex || !save_thread || !get_version) {
        say(m, "%s is not a Python runtime (it lacks Py_IsInitialized, Py_InitializeEx, PyEval_SaveThread or "
               "Py_GetVersion)", where);
        return -1;
    }
    version = get_version();
    if (python_minor(version) < OLDEST_MINOR) {
        say(m, "%s is Python %.*s; the FMU needs Python 3.%d or newer", where, (int)strcspn(version, " "),
            version, OLDEST_MINOR);
        return -1;
    }
    if (!is_initialized()) {
        /* Python finds its standard library from its program name, "python3" on PATH, which may be another
           installation (Debian's /usr/bin/python3 beside a pyenv libpython): name the library's own, unless
           the user chose one with PYTHONHOME. The string must outlive the interpreter. */
        static char home[PATH_MAX];
        static wchar_t *home_w;
        const char *chosen = getenv("PYTHONHOME");
        set_python_home_t set_home = (set_python_home_t)dlsym(lib, "Py_SetPythonHome");
        decode_locale_t decode = (decode_locale_t)dlsym(lib, "Py_DecodeLocale");
        if ((chosen == NULL || chosen[0] == '\0') && set_home && decode) {
            find_home(lib, python_minor(version), home, sizeof home);
            if (home[0] != '\0' && (home_w = decode(home, NULL)) != NULL) set_home(home_w);
        }
        initialize_ex(0);   /* no signal handlers: the host keeps its own */
        if (!is_initialized()) {
            say(m, "%s: Py_InitializeEx failed", where);
            return -1;
        }
        (void)save_thread();   /* release the GIL; the thread state is kept for the life of the process */
    }
    snprintf(python_from, sizeof python_from, "%s", where);
    snprintf(python_version, sizeof python_version, "%.*s", (int)strcspn(version, " "), version);
    return 0;
}

/* Load a candidate runtime: first locally, to check it without exporting its symbols, then made global and
   permanent. NULL with the reason in m. */
static void *open_python(const char *name, const char *label, const char *prefix, message_t *m)
{
    void *lib = dlopen(name, RTLD_NOW | RTLD_LOCAL);
    get_version_t get_version;
    if (lib == NULL) {
        say(m, "%s%s: %s", prefix, label, last_dlerror());
        return NULL;
    }
    get_version = (get_version_t)dlsym(lib, "Py_GetVersion");
    if (get_version == NULL) {
        say(m, "%s%s: %s is not a Python runtime (it has no Py_GetVersion)", prefix, label, name);
        dlclose(lib);
        return NULL;
    }
    if (python_minor(get_version()) < OLDEST_MINOR) {
        const char *version = get_version();
        say(m, "%s%s: %s is Python %.*s, not 3.%d or newer", prefix, label, name, (int)strcspn(version, " "),
            version, OLDEST_MINOR);
        dlclose(lib);
        return NULL;
    }
    /* The same object again (RTLD_NOLOAD), now global and never unloaded. */
    if (dlopen(name, RTLD_NOW | RTLD_GLOBAL | RTLD_NODELETE | RTLD_NOLOAD) == NULL) {
        say(m, "%s%s: %s cannot be made global: %s", prefix, label, name, last_dlerror());
        dlclose(lib);
        return NULL;
    }
    return lib;
}

/* Find and start a runtime. Candidates that failed are listed in `tried` (one "\n  name: reason" each). */
int find_python(message_t *m, message_t *tried)
{
    const char *chosen = getenv(LIBPYTHON_VARIABLE);
    char name[64], label[PATH_MAX + 64];
    void *lib;
    int i, minor;

    if (dlsym(RTLD_DEFAULT, "Py_IsInitialized") != NULL)
        return start_python(RTLD_DEFAULT, "the Python in this process", m);

    if (chosen != NULL && chosen[0] != '\0') {
        snprintf(label, sizeof label, "%s=%s", LIBPYTHON_VARIABLE, chosen);
        lib = open_python(chosen, label, "", m);
        if (lib == NULL) {
            say(m, " (%s is set, so no other library was tried)", LIBPYTHON_VARIABLE);
            return -1;
        }
        return start_python(lib, label, m);
    }

    if (EVESC_BUILD_LIBPYTHON[0] != '\0') {
        lib = open_python(EVESC_BUILD_LIBPYTHON, "the interpreter that built the FMU", "\n  ", tried);
        if (lib != NULL) return start_python(lib, EVESC_BUILD_LIBPYTHON, m);
    }
    /* the build's minor version first, then the newest to the oldest */
    for (i = 0; i <= NEWEST_MINOR - OLDEST_MINOR + 1; i++) {
        minor = i == 0 ? EVESC_BUILD_PYTHON_MINOR : NEWEST_MINOR + 1 - i;
        if (minor < OLDEST_MINOR || minor > NEWEST_MINOR || (i > 0 && minor == EVESC_BUILD_PYTHON_MINOR))
            continue;
        snprintf(name, sizeof name, "libpython3.%d.so.1.0", minor);
        lib = open_python(name, "by name", "\n  ", tried);
        if (lib != NULL) return start_python(lib, name, m);
    }
    say(m, "no Python in the process and none could be loaded; tried:%s\nSet %s to the path of a "
           "libpython3.X.so.1.0 (3.%d or newer) to choose one", tried->text, LIBPYTHON_VARIABLE, OLDEST_MINOR);
    return -1;
}
