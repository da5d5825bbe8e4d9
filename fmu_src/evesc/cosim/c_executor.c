/* The C executor of evesc's step plans (cosim/plan.py; cosim/c_executor.py loads it with ctypes).

   A plan is an ordered list of operations on FMUs given by index, each at the step's start point k h or its
   end point (k + 1) h, and only where round(t / H) is a multiple of its decimation: route an FMU's inputs
   from the outputs that feed it, set them, doStep over its decimation, get its outputs, record the row.
   The couplings (coupling.py) build the plans; this file knows no coupling, only the operations, and makes
   the same calls in the same order on the same buffers as the Python executor (plan.py). The FMI calls go
   through the function pointers of the libraries fmpy loaded, with the caller's GIL held, as the Python
   executor's ctypes calls do: only the interpreter's work between them is gone.

   Standard C99; no Python headers. */

#include <stddef.h>
#include <math.h>

#define FMI2_WARNING 1   /* fmi2Warning: a status above it is a failed call */

typedef int (*real_access_t)(void *component, const unsigned int vr[], size_t n, double values[]);
typedef int (*do_step_t)(void *component, double current_time, double step_size, int no_set_prior_state);

/* One FMU instance as the executor sees it (cosim/c_executor.py: Fmu, field for field; evesc_layout). */
typedef struct {
    void *component;
    real_access_t set_real, get_real;
    do_step_t do_step;
    const unsigned int *in_vr;
    size_t n_in;
    double *in_buf;
    const unsigned int *out_vr;
    size_t n_out;
    double *out_buf;
    const double **sources;   /* n_in: the output each input is routed from */
    long steps;               /* doSteps made */
} evesc_fmu;

/* One operation of a plan (cosim/c_executor.py: Op; the kinds are plan.py's). */
typedef struct {
    int kind;     /* OP_ROUTE ... OP_RECORD */
    int fmu;      /* index into the FMUs (OP_RECORD: unused) */
    long every;   /* at the points where round(t / H) % every == 0 */
} evesc_op;

enum { OP_ROUTE = 1, OP_SET = 2, OP_STEP = 3, OP_GET = 4, OP_RECORD = 5 };

/* Where the executor stopped on a failed call. */
typedef struct {
    long k;          /* the step */
    int fmu;         /* its index */
    int call;        /* 1: fmi2SetReal, 2: fmi2DoStep, 3: fmi2GetReal */
    int status;
    double time;     /* the point the operation was at */
} evesc_failure;

enum { CALL_SET = 1, CALL_STEP = 2, CALL_GET = 3 };

static void route(evesc_fmu *b)
{
    size_t i;
    for (i = 0; i < b->n_in; i++) b->in_buf[i] = *b->sources[i];
}

static int set_inputs(evesc_fmu *b)
{
    int status = b->set_real(b->component, b->in_vr, b->n_in, b->in_buf);
    return status > FMI2_WARNING ? status : 0;
}

static int get_outputs(evesc_fmu *b)
{
    int status = b->get_real(b->component, b->out_vr, b->n_out, b->out_buf);
    return status > FMI2_WARNING ? status : 0;
}

static int step_fmu(evesc_fmu *b, double t, double h)
{
    int status;
    b->steps++;
    status = b->do_step(b->component, t, h, 1);
    return status > FMI2_WARNING ? status : 0;
}

/* Python's round(t / grid) for t >= 0: nearbyint rounds half to even, as round() does. */
static long long point_index(double t, double grid)
{
    return (long long)nearbyint(t / grid);
}

static void write_row(double **rows, double t, evesc_fmu *fmus, const size_t recorded[], size_t n_recorded)
{
    size_t i, j;
    double *row = *rows;
    *row++ = t;
    for (i = 0; i < n_recorded; i++)
        for (j = 0; j < fmus[recorded[i]].n_out; j++) *row++ = fmus[recorded[i]].out_buf[j];
    *rows = row;
}

static int failed(evesc_failure *failure, long k, int fmu, int call, int status, double t)
{
    failure->k = k;
    failure->fmu = fmu;
    failure->call = call;
    failure->status = status;
    failure->time = t;
    return status;
}

/* The operations at the point t of step k (h: the communication step, grid: H, which the decimations
   count); 0, or the status of the call that failed (where: *failure). */
static int run_ops(evesc_fmu *fmus, const evesc_op *ops, size_t n_ops, const size_t recorded[],
                   size_t n_recorded, long k, double t, double h, double grid, double **rows, long *n_rows,
                   evesc_failure *failure)
{
    size_t n;
    int status = 0, call = 0;
    long long point = -1;   /* round(t / grid), once the first decimated operation needs it */
    for (n = 0; n < n_ops; n++) {
        const evesc_op *op = &ops[n];
        evesc_fmu *b = op->kind == OP_RECORD ? NULL : &fmus[op->fmu];
        if (op->every != 1) {   /* due where round(t / H) % every == 0, as the Python executor tests it */
            if (point < 0) point = point_index(t, grid);
            if (point % op->every != 0) continue;
        }
        switch (op->kind) {
        case OP_ROUTE: route(b); break;
        case OP_SET: call = CALL_SET; status = set_inputs(b); break;
        case OP_STEP: call = CALL_STEP; status = step_fmu(b, t, h * (double)op->every); break;
        case OP_GET: call = CALL_GET; status = get_outputs(b); break;
        case OP_RECORD: write_row(rows, t, fmus, recorded, n_recorded); ++*n_rows; break;
        }
        if (status != 0) return failed(failure, k, op->fmu, call, status, t);
    }
    return 0;
}

/* Steps k0 <= k < k1 of size h: the start operations at k h, then the end operations at (k + 1) h; the rows
   of the RECORD operations into rows (width = 1 + the recorded FMUs' outputs), their count into *n_rows.
   0, or the status of the call that failed (where: *failure; the rows before it are written). */
__attribute__((visibility("default")))
int evesc_run_plan(evesc_fmu *fmus, const evesc_op *start, size_t n_start, const evesc_op *end, size_t n_end,
                   const size_t recorded[], size_t n_recorded, long k0, long k1, double h, double grid,
                   double *rows, long *n_rows, evesc_failure *failure)
{
    long k;
    int status;
    *n_rows = 0;
    for (k = k0; k < k1; k++) {
        status = run_ops(fmus, start, n_start, recorded, n_recorded, k, (double)k * h, h, grid, &rows, n_rows,
                         failure);
        if (status == 0)
            status = run_ops(fmus, end, n_end, recorded, n_recorded, k, (double)(k + 1) * h, h, grid, &rows,
                             n_rows, failure);
        if (status != 0) return status;
    }
    return 0;
}

/* Each record's size and its fields' offsets, in the order of c_executor.py's ctypes records, which
   compares them before it calls anything here: the two definitions cannot drift apart unnoticed. Writes
   at most `capacity` figures into out; returns how many there are. */
__attribute__((visibility("default")))
size_t evesc_layout(size_t out[], size_t capacity)
{
    const size_t layout[] = {
        sizeof(evesc_fmu), offsetof(evesc_fmu, component), offsetof(evesc_fmu, set_real),
        offsetof(evesc_fmu, get_real), offsetof(evesc_fmu, do_step), offsetof(evesc_fmu, in_vr),
        offsetof(evesc_fmu, n_in), offsetof(evesc_fmu, in_buf), offsetof(evesc_fmu, out_vr),
        offsetof(evesc_fmu, n_out), offsetof(evesc_fmu, out_buf), offsetof(evesc_fmu, sources),
        offsetof(evesc_fmu, steps),
        sizeof(evesc_op), offsetof(evesc_op, kind), offsetof(evesc_op, fmu), offsetof(evesc_op, every),
        sizeof(evesc_failure), offsetof(evesc_failure, k), offsetof(evesc_failure, fmu),
        offsetof(evesc_failure, call), offsetof(evesc_failure, status), offsetof(evesc_failure, time),
    };
    size_t n = sizeof layout / sizeof layout[0], i;
    for (i = 0; i < n && i < capacity; i++) out[i] = layout[i];
    return n;
}
