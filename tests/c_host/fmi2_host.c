/* A small, generic FMI 2.0 co-simulation importer in C, as a third-party tool would be: no Python in it.

   fmi2_host [--step H] [--stop T] [--set [MODEL.]NAME=VALUE ...] [--step-order MODEL,MODEL,...]
             [--log] [--maps] FMU_DIR ...

   Each FMU_DIR is an unzipped FMU (unzip X.fmu -d X). Its modelDescription.xml gives the GUID, the model
   identifier and the variables; binaries/linux64/<modelIdentifier>.so is loaded with dlopen(RTLD_LOCAL).
   Every Real input is connected to the Real output of the same name in another FMU, if there is one
   (unconnected inputs keep their start values). --set sets a parameter (or any variable) before
   initialisation, in every FMU that has it, or in MODEL only.

   The run: instantiate, setupExperiment (start 0), the --set values, enterInitializationMode, for every
   FMU; then in the order given, each FMU gets its connected inputs from the outputs so far and leaves
   initialisation mode; then at t = k H, k = 0 .. T/H - 1, the FMUs in --step-order (default: the order
   given) each get their connected inputs from the latest outputs and step from t to t + H (Gauss-Seidel).

   Printed on stdout: a header line "#MODEL,time,output,..." per FMU, then "MODEL,t,value,..." lines (%.17g):
   each FMU's Real outputs after initialisation (t = 0) and after each of its doSteps (t = its end).
   Messages of the FMUs (warnings and errors; all with --log) go to stderr, "[instance] STATUS category:
   message". --maps lists on stderr the mapped libraries whose path holds "libpython" or "/_native/".
   Exit status: 0, 1 if an FMI call failed (stderr names it), 2 for bad arguments or files.
*/

#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

#define MAX_FMUS 8
#define MAX_SETS 512

typedef struct {
    char *name;
    unsigned vr;
    char causality[16];
    char type[16];   /* Real, Integer, Boolean, String, Enumeration */
} variable_t;

typedef struct {
    const char *dir;
    char *guid, *model;
    variable_t *vars;
    int nvars;
    int *outputs, noutputs;          /* indices into vars of the Real outputs */
    double *out_values;
    int *inputs, ninputs;            /* connected Real inputs: index into vars */
    int *source_fmu, *source_slot;   /* and their source: FMU and position in its outputs */
    void *lib;
    fmi2Component c;
    fmi2InstantiateTYPE *instantiate;
    fmi2FreeInstanceTYPE *free_instance;
    fmi2SetupExperimentTYPE *setup;
    fmi2EnterInitializationModeTYPE *enter_init;
    fmi2ExitInitializationModeTYPE *exit_init;
    fmi2TerminateTYPE *terminate;
    fmi2GetRealTYPE *get_real;
    fmi2SetRealTYPE *set_real;
    fmi2SetIntegerTYPE *set_integer;
    fmi2SetBooleanTYPE *set_boolean;
    fmi2SetStringTYPE *set_string;
    fmi2DoStepTYPE *do_step;
} fmu_t;

static fmu_t fmus[MAX_FMUS];
static int nfmus;
static int verbose_log;

static void fail(int code, const char *format, ...)
{
    va_list args;
    va_start(args, format);
    fprintf(stderr, "fmi2_host: ");
    vfprintf(stderr, format, args);
    fprintf(stderr, "\n");
    va_end(args);
    exit(code);
}

static char *read_file(const char *path)
{
    FILE *f = fopen(path, "rb");
    long n;
    char *text;
    if (!f) fail(2, "cannot open %s", path);
    fseek(f, 0, SEEK_END);
    n = ftell(f);
    fseek(f, 0, SEEK_SET);
    text = malloc((size_t)n + 1);
    if (!text || fread(text, 1, (size_t)n, f) != (size_t)n) fail(2, "cannot read %s", path);
    text[n] = '\0';
    fclose(f);
    return text;
}

/* The end of the tag starting at p (its '>'), quotes respected. */
static const char *tag_end(const char *p)
{
    char quote = 0;
    for (; *p; p++) {
        if (quote) { if (*p == quote) quote = 0; }
        else if (*p == '"' || *p == '\'') quote = *p;
        else if (*p == '>') return p;
    }
    return p;
}

/* The value of attribute `name` in the tag [p, end), malloc'ed, or NULL. */
static char *attribute(const char *p, const char *end, const char *name)
{
    size_t n = strlen(name);
    const char *q;
    for (q = p; q && q < end; q++) {
        q = strstr(q, name);
        if (!q || q >= end) return NULL;
        if ((q[-1] == ' ' || q[-1] == '\t' || q[-1] == '\n' || q[-1] == '\r') && q[n] == '=' && q[n + 1] == '"') {
            const char *v = q + n + 2, *close = strchr(v, '"');
            char *out = malloc((size_t)(close - v) + 1);
            memcpy(out, v, (size_t)(close - v));
            out[close - v] = '\0';
            return out;
        }
    }
    return NULL;
}

static void read_model_description(fmu_t *f)
{
    char path[4096];
    char *xml, *s;
    const char *p, *end;
    int capacity = 64;
    snprintf(path, sizeof path, "%s/modelDescription.xml", f->dir);
    xml = read_file(path);
    p = strstr(xml, "<fmiModelDescription");
    if (!p) fail(2, "%s: no <fmiModelDescription>", path);
    f->guid = attribute(p, tag_end(p), "guid");
    p = strstr(xml, "<CoSimulation");
    if (!p) fail(2, "%s: not a co-simulation FMU", path);
    f->model = attribute(p, tag_end(p), "modelIdentifier");
    if (!f->guid || !f->model) fail(2, "%s: no guid or modelIdentifier", path);
    f->vars = malloc(sizeof(variable_t) * (size_t)capacity);
    for (p = strstr(xml, "<ScalarVariable"); p; p = strstr(end, "<ScalarVariable")) {
        variable_t *v;
        const char *child;
        end = tag_end(p);
        if (f->nvars == capacity) f->vars = realloc(f->vars, sizeof(variable_t) * (size_t)(capacity *= 2));
        v = &f->vars[f->nvars++];
        v->name = attribute(p, end, "name");
        s = attribute(p, end, "valueReference");
        if (!v->name || !s) fail(2, "%s: a ScalarVariable without name or valueReference", path);
        v->vr = (unsigned)strtoul(s, NULL, 10);
        free(s);
        s = attribute(p, end, "causality");
        snprintf(v->causality, sizeof v->causality, "%s", s ? s : "local");
        free(s);
        child = strchr(end, '<');
        v->type[0] = '\0';
        if (child) sscanf(child + 1, "%15[A-Za-z]", v->type);
    }
    free(xml);
}

static void *symbol(fmu_t *f, const char *name)
{
    void *s = dlsym(f->lib, name);
    if (!s) fail(2, "%s: the binary has no %s", f->model, name);
    return s;
}

static void load(fmu_t *f)
{
    char path[4096];
    snprintf(path, sizeof path, "%s/binaries/linux64/%s.so", f->dir, f->model);
    f->lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (!f->lib) fail(1, "cannot load %s: %s", path, dlerror());
    f->instantiate = (fmi2InstantiateTYPE *)symbol(f, "fmi2Instantiate");
    f->free_instance = (fmi2FreeInstanceTYPE *)symbol(f, "fmi2FreeInstance");
    f->setup = (fmi2SetupExperimentTYPE *)symbol(f, "fmi2SetupExperiment");
    f->enter_init = (fmi2EnterInitializationModeTYPE *)symbol(f, "fmi2EnterInitializationMode");
    f->exit_init = (fmi2ExitInitializationModeTYPE *)symbol(f, "fmi2ExitInitializationMode");
    f->terminate = (fmi2TerminateTYPE *)symbol(f, "fmi2Terminate");
    f->get_real = (fmi2GetRealTYPE *)symbol(f, "fmi2GetReal");
    f->set_real = (fmi2SetRealTYPE *)symbol(f, "fmi2SetReal");
    f->set_integer = (fmi2SetIntegerTYPE *)symbol(f, "fmi2SetInteger");
    f->set_boolean = (fmi2SetBooleanTYPE *)symbol(f, "fmi2SetBoolean");
    f->set_string = (fmi2SetStringTYPE *)symbol(f, "fmi2SetString");
    f->do_step = (fmi2DoStepTYPE *)symbol(f, "fmi2DoStep");
}

static const char *status_name(fmi2Status s)
{
    static const char *names[] = {"OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"};
    return (unsigned)s < 6 ? names[s] : "?";
}

static void logger(fmi2ComponentEnvironment env, fmi2String instance, fmi2Status status, fmi2String category,
                   fmi2String message, ...)
{
    va_list args;
    (void)env;
    if (status < fmi2Warning && !verbose_log) return;
    fprintf(stderr, "[%s] %s %s: ", instance ? instance : "", status_name(status), category ? category : "");
    va_start(args, message);
    vfprintf(stderr, message ? message : "", args);
    va_end(args);
    fprintf(stderr, "\n");
}

static const fmi2CallbackFunctions callbacks = {logger, calloc, free, NULL, NULL};

static void check(fmi2Status s, fmu_t *f, const char *what)
{
    if (s > fmi2Warning) fail(1, "%s: %s returned %s", f->model, what, status_name(s));
}

static void set_value(fmu_t *f, variable_t *v, const char *value)
{
    fmi2ValueReference vr = v->vr;
    if (!strcmp(v->type, "Real")) {
        fmi2Real x = strtod(value, NULL);
        check(f->set_real(f->c, &vr, 1, &x), f, "fmi2SetReal");
    } else if (!strcmp(v->type, "Integer") || !strcmp(v->type, "Enumeration")) {
        fmi2Integer x = (fmi2Integer)strtol(value, NULL, 10);
        check(f->set_integer(f->c, &vr, 1, &x), f, "fmi2SetInteger");
    } else if (!strcmp(v->type, "Boolean")) {
        fmi2Boolean x = !strcmp(value, "true") || !strcmp(value, "True") || !strcmp(value, "1");
        check(f->set_boolean(f->c, &vr, 1, &x), f, "fmi2SetBoolean");
    } else {
        fmi2String x = value;
        check(f->set_string(f->c, &vr, 1, &x), f, "fmi2SetString");
    }
}

static void wire(void)
{
    int i, j, k, m;
    for (i = 0; i < nfmus; i++) {
        fmu_t *f = &fmus[i];
        f->outputs = malloc(sizeof(int) * (size_t)(f->nvars + 1));
        f->inputs = malloc(sizeof(int) * (size_t)(f->nvars + 1));
        f->source_fmu = malloc(sizeof(int) * (size_t)(f->nvars + 1));
        f->source_slot = malloc(sizeof(int) * (size_t)(f->nvars + 1));
        for (j = 0; j < f->nvars; j++)
            if (!strcmp(f->vars[j].causality, "output") && !strcmp(f->vars[j].type, "Real"))
                f->outputs[f->noutputs++] = j;
        f->out_values = calloc((size_t)f->noutputs + 1, sizeof(double));
    }
    for (i = 0; i < nfmus; i++) {
        fmu_t *f = &fmus[i];
        for (j = 0; j < f->nvars; j++) {
            if (strcmp(f->vars[j].causality, "input") || strcmp(f->vars[j].type, "Real")) continue;
            for (k = 0; k < nfmus; k++) {
                if (k == i) continue;
                for (m = 0; m < fmus[k].noutputs; m++)
                    if (!strcmp(fmus[k].vars[fmus[k].outputs[m]].name, f->vars[j].name)) {
                        f->inputs[f->ninputs] = j;
                        f->source_fmu[f->ninputs] = k;
                        f->source_slot[f->ninputs++] = m;
                    }
            }
        }
    }
}

static void push_inputs(fmu_t *f)
{
    int i;
    for (i = 0; i < f->ninputs; i++) {
        fmi2ValueReference vr = f->vars[f->inputs[i]].vr;
        check(f->set_real(f->c, &vr, 1, &fmus[f->source_fmu[i]].out_values[f->source_slot[i]]), f, "fmi2SetReal");
    }
}

static void pull_and_print(fmu_t *f, double t)
{
    int i;
    for (i = 0; i < f->noutputs; i++) {
        fmi2ValueReference vr = f->vars[f->outputs[i]].vr;
        check(f->get_real(f->c, &vr, 1, &f->out_values[i]), f, "fmi2GetReal");
    }
    printf("%s,%.17g", f->model, t);
    for (i = 0; i < f->noutputs; i++) printf(",%.17g", f->out_values[i]);
    printf("\n");
}

static void print_maps(void)
{
    FILE *maps = fopen("/proc/self/maps", "r");
    char line[8192], seen[64][1024];
    int nseen = 0, i;
    if (!maps) return;
    while (fgets(line, sizeof line, maps)) {
        char *path = strchr(line, '/');
        if (!path || (!strstr(path, "libpython") && !strstr(path, "/_native/"))) continue;
        path[strcspn(path, "\n")] = '\0';
        for (i = 0; i < nseen && strcmp(seen[i], path); i++) {}
        if (i == nseen && nseen < 64) {
            snprintf(seen[nseen++], sizeof seen[0], "%s", path);
            fprintf(stderr, "mapped: %s\n", path);
        }
    }
    fclose(maps);
}

int main(int argc, char **argv)
{
    double step = 0.001, stop = 1.0;
    const char *sets[MAX_SETS], *order = NULL;
    int nsets = 0, maps = 0, i, j, k, n, order_index[MAX_FMUS];
    for (i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--step") && i + 1 < argc) step = strtod(argv[++i], NULL);
        else if (!strcmp(argv[i], "--stop") && i + 1 < argc) stop = strtod(argv[++i], NULL);
        else if (!strcmp(argv[i], "--set") && i + 1 < argc && nsets < MAX_SETS) sets[nsets++] = argv[++i];
        else if (!strcmp(argv[i], "--step-order") && i + 1 < argc) order = argv[++i];
        else if (!strcmp(argv[i], "--log")) verbose_log = 1;
        else if (!strcmp(argv[i], "--maps")) maps = 1;
        else if (argv[i][0] == '-') fail(2, "unknown option %s", argv[i]);
        else if (nfmus < MAX_FMUS) fmus[nfmus++].dir = argv[i];
        else fail(2, "at most %d FMUs", MAX_FMUS);
    }
    if (nfmus == 0 || !(step > 0) || !(stop >= 0)) fail(2, "usage: fmi2_host [--step H] [--stop T] [--set "
                                                          "[MODEL.]NAME=VALUE] [--step-order M,...] [--log] "
                                                          "[--maps] FMU_DIR ...");
    for (i = 0; i < nfmus; i++) {
        read_model_description(&fmus[i]);
        load(&fmus[i]);
    }
    wire();
    for (i = 0; i < nfmus; i++) {
        fmu_t *f = &fmus[i];
        char resources[4200];
        printf("#%s,time", f->model);
        for (j = 0; j < f->noutputs; j++) printf(",%s", f->vars[f->outputs[j]].name);
        printf("\n");
        snprintf(resources, sizeof resources, "file://%s/resources", f->dir);
        f->c = f->instantiate(f->model, fmi2CoSimulation, f->guid, resources, &callbacks, fmi2False, fmi2True);
        if (!f->c) fail(1, "%s: fmi2Instantiate returned NULL", f->model);
        check(f->setup(f->c, fmi2False, 0.0, 0.0, fmi2False, 0.0), f, "fmi2SetupExperiment");
        for (k = 0; k < nsets; k++) {
            const char *eq = strchr(sets[k], '='), *dot = strchr(sets[k], '.');
            const char *name = sets[k];
            size_t len;
            if (!eq) fail(2, "--set %s: expected NAME=VALUE", sets[k]);
            if (dot && dot < eq) {
                if ((size_t)(dot - sets[k]) != strlen(f->model) || strncmp(sets[k], f->model, strlen(f->model)))
                    continue;
                name = dot + 1;
            }
            len = (size_t)(eq - name);
            for (j = 0; j < f->nvars; j++)
                if (strlen(f->vars[j].name) == len && !strncmp(f->vars[j].name, name, len))
                    set_value(f, &f->vars[j], eq + 1);
        }
        check(f->enter_init(f->c), f, "fmi2EnterInitializationMode");
    }
    for (i = 0; i < nfmus; i++) {
        push_inputs(&fmus[i]);
        check(fmus[i].exit_init(fmus[i].c), &fmus[i], "fmi2ExitInitializationMode");
        pull_and_print(&fmus[i], 0.0);
    }
    for (i = 0; i < nfmus; i++) order_index[i] = i;
    if (order) {
        const char *p = order;
        for (i = 0; i < nfmus; i++) {
            size_t len = strcspn(p, ",");
            for (j = 0; j < nfmus && !(strlen(fmus[j].model) == len && !strncmp(fmus[j].model, p, len)); j++) {}
            if (j == nfmus) fail(2, "--step-order: %.*s is not one of the FMUs given", (int)len, p);
            order_index[i] = j;
            p += len + (p[len] == ',');
        }
    }
    n = (int)(stop / step + 0.5);
    for (k = 0; k < n; k++) {
        double t = k * step;
        for (i = 0; i < nfmus; i++) {
            fmu_t *f = &fmus[order_index[i]];
            char what[64];
            push_inputs(f);
            snprintf(what, sizeof what, "fmi2DoStep at t = %.6g s", t);
            check(f->do_step(f->c, t, step, fmi2True), f, what);
            pull_and_print(f, (k + 1) * step);
        }
    }
    if (maps) print_maps();
    for (i = 0; i < nfmus; i++) {
        check(fmus[i].terminate(fmus[i].c), &fmus[i], "fmi2Terminate");
        fmus[i].free_instance(fmus[i].c);
    }
    return 0;
}
