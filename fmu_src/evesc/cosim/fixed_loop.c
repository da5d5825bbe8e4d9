/* The fixed-step loops of evesc's master in C (cosim/fixed_loop.py loads them with ctypes).

   The same calls, in the same order, on the same buffers as the Python loop (master.run_fixed over
   coupling.GaussSeidel or coupling.Jacobi with zero-order hold, and the recorder). Gauss-Seidel: for each
   step k, the plant's inputs routed from the other blocks' outputs, set if they changed, its doStep(k h, h)
   and its outputs got; then at the communication point (k + 1) h each sampled block due there (its period
   in steps divides round(t / H)) routed, set, stepped over its period and got. Jacobi: every input routed
   and set from the outputs at k h (the plant's, then those of the blocks due at k h), every doStep from k h,
   then every output got. Then the row [t, outputs of the recorded blocks]. The FMI
   calls go through the function pointers of the libraries fmpy loaded, with the caller's GIL held, as the
   Python loop's ctypes calls do: only the interpreter's work between them is gone.

   Standard C99; no Python headers. */

#include <stddef.h>
#include <string.h>
#include <math.h>

#define FMI2_WARNING 1   /* fmi2Warning: a status above it is a failed call */

typedef int (*real_access_t)(void *component, const unsigned int vr[], size_t n, double values[]);
typedef int (*do_step_t)(void *component, double current_time, double step_size, int no_set_prior_state);

/* One FMU instance as the loop sees it (cosim/fixed_loop.py: Block, field for field). */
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
    double *inputs_set;       /* n_in: the inputs last set, valid if has_inputs_set */
    int has_inputs_set;
    long every;               /* a sampled block steps when its period of `every` steps begins */
    long steps;               /* doSteps made */
} evesc_block;

/* Where the loop stopped on a failed call. */
typedef struct {
    long k;          /* the step */
    int block;       /* 0: the plant, 1 + i: sampled[i] */
    int call;        /* 1: fmi2SetReal, 2: fmi2DoStep, 3: fmi2GetReal */
    int status;
    double time;     /* the doStep's current communication point */
} evesc_failure;

enum { CALL_SET = 1, CALL_STEP = 2, CALL_GET = 3 };

static void route(evesc_block *b)
{
    size_t i;
    for (i = 0; i < b->n_in; i++) b->in_buf[i] = *b->sources[i];
}

/* fmi2SetReal of the inputs unless they are the bytes set last (an FMU keeps its inputs: FMI 2.0). */
static int set_inputs(evesc_block *b)
{
    size_t bytes = b->n_in * sizeof(double);
    int status;
    if (b->has_inputs_set && memcmp(b->inputs_set, b->in_buf, bytes) == 0) return 0;
    status = b->set_real(b->component, b->in_vr, b->n_in, b->in_buf);
    if (status > FMI2_WARNING) return status;
    memcpy(b->inputs_set, b->in_buf, bytes);
    b->has_inputs_set = 1;
    return 0;
}

static int get_outputs(evesc_block *b)
{
    int status = b->get_real(b->component, b->out_vr, b->n_out, b->out_buf);
    return status > FMI2_WARNING ? status : 0;
}

static int step_block(evesc_block *b, double t, double h)
{
    int status;
    b->steps++;
    status = b->do_step(b->component, t, h, 1);
    return status > FMI2_WARNING ? status : 0;
}

/* Python's round(t / grid) % every == 0 for t >= 0: nearbyint rounds half to even, as round() does. */
static int due(long every, double t, double grid)
{
    return every == 1 || (long long)nearbyint(t / grid) % every == 0;
}

static void write_row(double **rows, double t, evesc_block *const recorded[], size_t n_recorded)
{
    size_t i, j;
    double *row = *rows;
    *row++ = t;
    for (i = 0; i < n_recorded; i++)
        for (j = 0; j < recorded[i]->n_out; j++) *row++ = recorded[i]->out_buf[j];
    *rows = row;
}

static int failed(evesc_failure *failure, long k, int block, int call, int status, double t)
{
    failure->k = k;
    failure->block = block;
    failure->call = call;
    failure->status = status;
    failure->time = t;
    return status;
}

/* A call of block `where` (0: the plant, 1 + i: sampled[i]) at time t; on failure, out of the loop with it. */
#define TRY(call, where, t, expression) \
    if ((status = (expression)) != 0) return failed(failure, k, (int)(where), (call), status, (t))

/* Steps k0 <= k < k1 of size h from k h (grid: the coupling's H, for the sampled blocks' periods); the rows
   of the points (k + 1) h, k0 <= k < k1, into rows (width = 1 + the recorded blocks' outputs). 0, or the
   status of the call that failed (where: *failure; the rows before it are written). */
__attribute__((visibility("default")))
int evesc_gauss_seidel_steps(evesc_block *plant, evesc_block *const sampled[], size_t n_sampled,
                             evesc_block *const recorded[], size_t n_recorded, long k0, long k1, double h,
                             double grid, double *rows, evesc_failure *failure)
{
    long k;
    size_t i;
    int status;
    for (k = k0; k < k1; k++) {
        double t = (double)k * h, t_next = (double)(k + 1) * h;
        route(plant);
        TRY(CALL_SET, 0, t, set_inputs(plant));
        TRY(CALL_STEP, 0, t, step_block(plant, t, h));
        TRY(CALL_GET, 0, t, get_outputs(plant));
        for (i = 0; i < n_sampled; i++) {   /* then each block due at t + h samples the plant's outputs there */
            evesc_block *b = sampled[i];
            if (!due(b->every, t_next, grid)) continue;
            route(b);
            TRY(CALL_SET, 1 + i, t_next, set_inputs(b));
            TRY(CALL_STEP, 1 + i, t_next, step_block(b, t_next, h * (double)b->every));
            TRY(CALL_GET, 1 + i, t_next, get_outputs(b));
        }
        write_row(&rows, t_next, recorded, n_recorded);
    }
    return 0;
}

/* As evesc_gauss_seidel_steps, in Jacobi order (coupling.Jacobi.do_step with zero-order hold): every input
   from the outputs at t, then every doStep from t, then every output. */
__attribute__((visibility("default")))
int evesc_jacobi_steps(evesc_block *plant, evesc_block *const sampled[], size_t n_sampled,
                       evesc_block *const recorded[], size_t n_recorded, long k0, long k1, double h,
                       double grid, double *rows, evesc_failure *failure)
{
    long k;
    size_t i;
    int status;
    for (k = k0; k < k1; k++) {
        double t = (double)k * h;
        route(plant);   /* the others' outputs at t, before any of them steps */
        for (i = 0; i < n_sampled; i++) {
            if (!due(sampled[i]->every, t, grid)) continue;
            route(sampled[i]);
            TRY(CALL_SET, 1 + i, t, set_inputs(sampled[i]));
        }
        TRY(CALL_SET, 0, t, set_inputs(plant));
        for (i = 0; i < n_sampled; i++)
            if (due(sampled[i]->every, t, grid))
                TRY(CALL_STEP, 1 + i, t, step_block(sampled[i], t, h * (double)sampled[i]->every));
        TRY(CALL_STEP, 0, t, step_block(plant, t, h));
        for (i = 0; i < n_sampled; i++)
            if (due(sampled[i]->every, t, grid)) TRY(CALL_GET, 1 + i, t, get_outputs(sampled[i]));
        TRY(CALL_GET, 0, t, get_outputs(plant));
        write_row(&rows, (double)(k + 1) * h, recorded, n_recorded);
    }
    return 0;
}
