/* gpulf exported renderer: one view of a light field filtered by a sparse 4D FIR, streamed.
 *
 * The filter is the gather convolution of gpulf (gpulf.render_slice), normalised:
 *
 *   out[v, u, c] = sum_i w_i W[p_i] x[p_i, c] / sum_i w_i W[p_i],
 *   p_i = (t0 + dt_i, s0 + ds_i, v + dv_i, u + du_i),
 *
 * over the samples p_i inside the light field (zero padding). W is 1, or 0 for a sample with a
 * non-finite (or |x| > 1e15) channel, whose channels then count as 0. Where the weight sum is
 * at or below the filter's min_weight the output is 0 (invalid). With clamp, outputs are
 * clipped to [0, 1]. The taps w_i, (dt, ds, dv, du)_i live in gpulf_taps.h, written by
 * `gpulf export`.
 *
 * Memory: the renderer never holds the light field. It reads, through a callback, the rows of
 * the views the taps reach, keeps per view a ring of the rows one output row needs (the taps'
 * row support), and writes each output row through another callback as soon as it is done.
 * Its whole workspace is gpulf_workspace_bytes() (the formula is in README.md); it does not
 * depend on Nv. The caller provides the workspace: the renderer allocates nothing.
 *
 * Plain C99, no floating point library calls; with GPULF_PRECISION int16 the arithmetic of the
 * sums and the division is integer only (for devices without an FPU; float32 input samples are
 * converted with one float multiply each).
 */
#ifndef GPULF_RENDER_H
#define GPULF_RENDER_H

#include <stddef.h>
#include <stdint.h>

/* Weight precisions of gpulf_taps.h (GPULF_PRECISION): float32, float16 (IEEE binary16 bit
 * patterns, converted to float per tap) or int16 (fixed point, 32-bit integer sums). */
#define GPULF_P_FLOAT32 0
#define GPULF_P_FLOAT16 1
#define GPULF_P_INT16 2

/* Sample type of the input; the value is its size in bytes. Integers are scaled by 1/255
 * and 1/65535 to [0, 1], as gpulf does. */
typedef enum { GPULF_UINT8 = 1, GPULF_UINT16 = 2, GPULF_FLOAT32 = 4 } gpulf_dtype;

/* A light field lf[t, s, v, u, c]: Nt x Ns views of Nv rows of Nu pixels of Nc channels. */
typedef struct {
    int nt, ns, nv, nu, nc;
} gpulf_shape;

/* The taps of one view offset (dt, ds): rows GPULF_ROWS[row_first .. row_first + row_count). */
typedef struct {
    int32_t dt, ds, dv_min, dv_max, row_first, row_count;
} gpulf_group;

/* The taps of one row offset dv: GPULF_DU / GPULF_W[tap_first .. tap_first + tap_count). */
typedef struct {
    int32_t dv, tap_first, tap_count;
} gpulf_row;

/* Reads row v of view (t, s), Nu * Nc interleaved samples of the input's dtype, into
 * `samples`. Returns 0 on success. */
typedef int (*gpulf_read_fn)(void *ctx, int t, int s, int v, void *samples);

/* One finished output row, Nu * Nc interleaved values: `value` (float) for the float32 and
 * float16 precisions, `q16` (fixed point, 65536 = 1.0) for int16; the other is NULL. */
typedef struct {
    const float *value;
    const int32_t *q16;
} gpulf_out_row;

/* Receives output row v (rows come in order 0 .. Nv - 1). Returns 0 on success. */
typedef int (*gpulf_write_fn)(void *ctx, int v, gpulf_out_row row);

enum {
    GPULF_OK = 0,
    GPULF_EINVAL = 1,  /* a shape dimension < 1, a view outside the grid, an unknown dtype */
    GPULF_ERANGE = 2,  /* sizes beyond the renderer's 32-bit indices or size_t */
    GPULF_ENOSPACE = 3, /* the workspace is smaller than gpulf_workspace_bytes() */
    GPULF_EREAD = 4,   /* the read callback failed */
    GPULF_EWRITE = 5   /* the write callback failed */
};

/* Bytes of workspace gpulf_render_view() needs for this light field and view; 0 when the
 * arguments are invalid. */
size_t gpulf_workspace_bytes(const gpulf_shape *shape, gpulf_dtype dtype, int t0, int s0);

/* Render view (t0, s0). `work` must hold gpulf_workspace_bytes() bytes, aligned for a double.
 * Returns GPULF_OK or an error code (gpulf_strerror). */
int gpulf_render_view(const gpulf_shape *shape, gpulf_dtype dtype, int t0, int s0, int clamp,
                      gpulf_read_fn read, void *read_ctx, gpulf_write_fn write, void *write_ctx,
                      void *work, size_t work_bytes);

const char *gpulf_strerror(int code);

/* The filter, as the OpenCL host hands it to the kernels: the number of taps and each tap's
 * offsets (dt, ds, dv, du) and weight, in the header's order, the stored weights converted
 * back to float (exactly: stored * 2^-GPULF_WEIGHT_SHIFT). */
int gpulf_ntaps(void);
void gpulf_taps(int32_t (*offsets)[4], float *weights);

/* "float32", "float16" or "int16". */
const char *gpulf_precision(void);

/* int16: bits per fixed-point sample for input of this dtype (the 32-bit accumulators'
 * budget, see README.md); 0 for the float precisions. */
int gpulf_sample_bits(gpulf_dtype dtype);

/* The weight-sum threshold min_weight the filter was exported with. */
double gpulf_min_weight(void);

#endif
