/* The streaming renderer of gpulf_render.h for the taps of gpulf_taps.h.
 *
 * Per output row v, for each tap group (a view offset (dt, ds)) and each of its rows dv, the
 * input row v + dv of view (t0 + dt, s0 + ds) is read from that view's ring of rows; each
 * tap (du, w) of the row then adds w times the whole row, shifted by du, to the row of sums
 * (one loop over Nu * Nc contiguous samples, which a compiler vectorises), and w times the
 * validity row to the weight sums. Rows are stored with zero columns on both sides, so the
 * shifted loop needs no bounds test: those columns are the zero padding.
 *
 * Summation order per output sample is the taps' order (gpulf's sorted order, as in the
 * OpenCL kernel); only the zero-padding terms differ from the kernel, which skips them.
 *
 * Float32 / float16 weights: float sums; GPULF_BLOCK (default 16) consecutive taps are summed
 * plainly (a multiply, then an add) into a partial row, which is then added to the running
 * row with Kahan compensation (GPULF_BLOCK 1: every term compensated). The error bound is
 * gpulf's (gpulf.backends.base): c = GPULF_BLOCK + 4.1 units of float32 roundoff times
 * (S_A + |out| S_B) / |B|, c = 4.1 with GPULF_BLOCK 1. Compile without -ffast-math and with
 * FP contraction off (the Makefile passes -ffp-contract=off): Kahan's correction must not be
 * optimised away.
 *
 * Int16 weights: samples are held as b-bit integers (b = gpulf_sample_bits), products and
 * sums in int32: the sum of |w_q| times 2^b - 1 is at most 2^31 - 1 (the header's budget), so
 * no partial sum can overflow. The output is round(A * 65536 / (B * (2^b - 1))) in int64,
 * once per pixel.
 */
#include "gpulf_render.h"
#include "gpulf_taps.h"

#include <limits.h>
#include <string.h>

#ifdef __clang__
#pragma STDC FP_CONTRACT OFF /* GCC ignores it (and warns): the Makefile's -ffp-contract=off */
#endif

#ifndef GPULF_BLOCK
#define GPULF_BLOCK 16
#endif
#if GPULF_BLOCK < 1
#error "GPULF_BLOCK must be >= 1"
#endif

#define MAX_SAMPLE 1e15f /* gpulf: finite samples beyond this count as invalid */

#if GPULF_PRECISION == GPULF_P_INT16
typedef uint16_t sample_t; /* b-bit fixed-point sample */
typedef uint8_t valid_t;   /* 1: a sample inside the light field with finite channels */
typedef int32_t acc_t;
#else
typedef float sample_t;
typedef float valid_t;
typedef float acc_t;
#endif

/* One view's ring of input rows. */
typedef struct {
    int32_t t, s;    /* the view, inside the grid, or t = -1: the group reads nothing */
    int32_t rows;    /* ring length: min(dv_max - dv_min + 1, Nv) */
    int32_t next;    /* the next input row to load */
    size_t first;    /* index of its first ring row among all ring rows */
} ring_t;

/* Where each part of the workspace lies (byte offsets), and the row geometry. */
typedef struct {
    size_t rings, x, w, sum, comp, part, out, raw, total;
    int pad;         /* zero columns on each side of a ring row: max |du| */
    size_t len;      /* ring row length in pixels: Nu + 2 pad */
    size_t ring_rows;
} layout_t;

static const char *const ERRORS[] = {
    "ok",
    "invalid argument (a shape dimension < 1, the view outside the grid, or an unknown dtype)",
    "the light field is too large for the renderer's 32-bit indices",
    "the workspace is smaller than gpulf_workspace_bytes()",
    "reading the input failed",
    "writing the output failed",
};

const char *gpulf_strerror(int code)
{
    return code >= 0 && code <= GPULF_EWRITE ? ERRORS[code] : "unknown error";
}

const char *gpulf_precision(void)
{
#if GPULF_PRECISION == GPULF_P_INT16
    return "int16";
#elif GPULF_PRECISION == GPULF_P_FLOAT16
    return "float16";
#else
    return "float32";
#endif
}

double gpulf_min_weight(void)
{
    return GPULF_MIN_WEIGHT;
}

int gpulf_ntaps(void)
{
    return GPULF_NTAPS;
}

/* 2^e as a float, for -126 <= e <= 127 (built from its bits: no libm). */
static float pow2f(int e)
{
    const uint32_t bits = (uint32_t)(e + 127) << 23;
    float f;
    memcpy(&f, &bits, sizeof f);
    return f;
}

#if GPULF_PRECISION == GPULF_P_FLOAT16
/* An IEEE binary16 bit pattern as a float (exact; the export writes no inf or NaN). */
static float half_to_float(uint16_t h)
{
    const uint32_t sign = (uint32_t)(h & 0x8000u) << 16;
    const uint32_t e = (h >> 10) & 0x1fu, m = h & 0x3ffu;
    uint32_t bits;
    float f;
    if (e == 0) { /* zero or subnormal: m * 2^-24 */
        f = (float)m * pow2f(-24);
        return sign ? -f : f;
    }
    bits = sign | ((e - 15u + 127u) << 23) | (m << 13);
    memcpy(&f, &bits, sizeof f);
    return f;
}
#define STORED_WEIGHT(i) half_to_float(GPULF_W[i])
#elif GPULF_PRECISION == GPULF_P_INT16
#define STORED_WEIGHT(i) ((int32_t)GPULF_W[i])
#else
#define STORED_WEIGHT(i) (GPULF_W[i])
#endif

/* w_i * 2^-shift for any shift the export writes (|shift| <= 252). */
static float unscale(float w)
{
    int e = -GPULF_WEIGHT_SHIFT;
    while (e < -126) {
        w *= pow2f(-126);
        e += 126;
    }
    while (e > 127) {
        w *= pow2f(127);
        e -= 127;
    }
    return w * pow2f(e);
}

void gpulf_taps(int32_t (*offsets)[4], float *weights)
{
    int g, r, i;
    for (g = 0; g < GPULF_NGROUPS; ++g)
        for (r = GPULF_GROUPS[g].row_first; r < GPULF_GROUPS[g].row_first + GPULF_GROUPS[g].row_count; ++r)
            for (i = GPULF_ROWS[r].tap_first; i < GPULF_ROWS[r].tap_first + GPULF_ROWS[r].tap_count; ++i) {
                offsets[i][0] = GPULF_GROUPS[g].dt;
                offsets[i][1] = GPULF_GROUPS[g].ds;
                offsets[i][2] = GPULF_ROWS[r].dv;
                offsets[i][3] = GPULF_DU[i];
                weights[i] = unscale((float)STORED_WEIGHT(i));
            }
}

int gpulf_sample_bits(gpulf_dtype dtype)
{
#if GPULF_PRECISION == GPULF_P_INT16
    const int native = dtype == GPULF_UINT8 ? 8 : 16;
    return native < GPULF_SAMPLE_BITS_MAX ? native : GPULF_SAMPLE_BITS_MAX;
#else
    (void)dtype;
    return 0;
#endif
}

static size_t align(size_t n)
{
    return (n + 15u) & ~(size_t)15u;
}

/* a * b, or 0 with *ok cleared when it overflows size_t */
static size_t mul(size_t a, size_t b, int *ok)
{
    if (b && a > (size_t)-1 / b) {
        *ok = 0;
        return 0;
    }
    return a * b;
}

static size_t add(size_t a, size_t b, int *ok)
{
    if (a > (size_t)-1 - b) {
        *ok = 0;
        return 0;
    }
    return a + b;
}

static int check(const gpulf_shape *sh, gpulf_dtype dtype, int t0, int s0)
{
    if (!sh || sh->nt < 1 || sh->ns < 1 || sh->nv < 1 || sh->nu < 1 || sh->nc < 1)
        return GPULF_EINVAL;
    if (dtype != GPULF_UINT8 && dtype != GPULF_UINT16 && dtype != GPULF_FLOAT32)
        return GPULF_EINVAL;
    if (t0 < 0 || t0 >= sh->nt || s0 < 0 || s0 >= sh->ns)
        return GPULF_EINVAL;
    /* coordinates v + dv, u + du and row lengths stay in int (the offsets are int16) */
    if (sh->nv > INT_MAX - 65536 || sh->nc > INT_MAX / 4 ||
        (size_t)sh->nu + 2 * 65536 > (size_t)INT_MAX / ((size_t)sh->nc + 1))
        return GPULF_ERANGE;
    return GPULF_OK;
}

static int plan(const gpulf_shape *sh, gpulf_dtype dtype, int t0, int s0, layout_t *L, ring_t *rings)
{
    int g, ok = 1;
    const size_t nu = (size_t)sh->nu, nc = (size_t)sh->nc;
    size_t acc = add(mul(nu, nc, &ok), nu, &ok); /* one row of channel sums and weight sums */
    size_t n;
    L->pad = -GPULF_DU_MIN > GPULF_DU_MAX ? -GPULF_DU_MIN : GPULF_DU_MAX;
    L->len = nu + 2 * (size_t)L->pad;
    L->ring_rows = 0;
    for (g = 0; g < GPULF_NGROUPS; ++g) {
        const gpulf_group *gr = &GPULF_GROUPS[g];
        const int t = t0 + gr->dt, s = s0 + gr->ds;
        const int span = gr->dv_max - gr->dv_min + 1;
        ring_t ring;
        ring.t = -1;
        ring.s = -1;
        ring.rows = 0;
        ring.next = 0;
        ring.first = L->ring_rows;
        if (t >= 0 && t < sh->nt && s >= 0 && s < sh->ns) {
            ring.t = t;
            ring.s = s;
            ring.rows = span < sh->nv ? span : sh->nv;
            ring.next = gr->dv_min > 0 ? gr->dv_min : 0;
            L->ring_rows = add(L->ring_rows, (size_t)ring.rows, &ok);
        }
        if (rings)
            rings[g] = ring;
    }
    n = 0;
    L->rings = n;
    n = add(n, align(mul(GPULF_NGROUPS, sizeof(ring_t), &ok)), &ok);
    L->x = n;
    n = add(n, align(mul(mul(L->ring_rows, L->len, &ok), nc * sizeof(sample_t), &ok)), &ok);
    L->w = n;
    n = add(n, align(mul(mul(L->ring_rows, L->len, &ok), sizeof(valid_t), &ok)), &ok);
    L->sum = n;
    n = add(n, align(mul(acc, sizeof(acc_t), &ok)), &ok);
#if GPULF_PRECISION == GPULF_P_INT16
    L->comp = L->part = n; /* exact integer sums: no corrections, no partials */
    L->out = n;
    n = add(n, align(mul(mul(nu, nc, &ok), sizeof(int32_t), &ok)), &ok);
#else
    L->comp = n;
    n = add(n, align(mul(acc, sizeof(acc_t), &ok)), &ok);
    L->part = n;
    if (GPULF_BLOCK > 1)
        n = add(n, align(mul(acc, sizeof(acc_t), &ok)), &ok);
    L->out = n;
    n = add(n, align(mul(mul(nu, nc, &ok), sizeof(float), &ok)), &ok);
#endif
    L->raw = n;
    n = add(n, align(mul(mul(nu, nc, &ok), (size_t)dtype, &ok)), &ok);
    L->total = n;
    return ok ? GPULF_OK : GPULF_ERANGE;
}

size_t gpulf_workspace_bytes(const gpulf_shape *shape, gpulf_dtype dtype, int t0, int s0)
{
    layout_t L;
    if (check(shape, dtype, t0, s0) != GPULF_OK || plan(shape, dtype, t0, s0, &L, NULL) != GPULF_OK)
        return 0;
    return L.total;
}

/* One input row (raw samples of `dtype`) into a ring row: samples and validity. */
static void convert_row(const void *raw, gpulf_dtype dtype, int nu, int nc, int bits, sample_t *x, valid_t *w)
{
    int u, c;
#if GPULF_PRECISION == GPULF_P_INT16
    const uint32_t top = (1u << bits) - 1u; /* the largest b-bit sample, 2^b - 1 */
    if (dtype == GPULF_UINT8) {
        const uint8_t *p = (const uint8_t *)raw;
        for (u = 0; u < nu * nc; ++u)
            x[u] = (sample_t)(bits == 8 ? p[u] : (p[u] * top + 127u) / 255u);
        memset(w, 1, (size_t)nu);
    } else if (dtype == GPULF_UINT16) {
        const uint16_t *p = (const uint16_t *)raw;
        for (u = 0; u < nu * nc; ++u)
            x[u] = (sample_t)(bits == 16 ? p[u] : ((uint32_t)p[u] * top + 32767u) / 65535u);
        memset(w, 1, (size_t)nu);
    } else {
        const float *p = (const float *)raw;
        const float scale = (float)top;
        for (u = 0; u < nu; ++u) {
            int ok = 1;
            for (c = 0; c < nc; ++c)
                ok &= p[u * nc + c] <= MAX_SAMPLE && p[u * nc + c] >= -MAX_SAMPLE; /* NaN: false */
            w[u] = (valid_t)ok;
            for (c = 0; c < nc; ++c) {
                float v = ok ? p[u * nc + c] : 0.0f;
                v = v < 0.0f ? 0.0f : v > 1.0f ? 1.0f : v; /* the fixed-point range is [0, 1] */
                x[u * nc + c] = (sample_t)(v * scale + 0.5f);
            }
        }
    }
#else
    (void)bits;
    if (dtype == GPULF_UINT8) {
        const uint8_t *p = (const uint8_t *)raw;
        for (u = 0; u < nu * nc; ++u)
            x[u] = (float)p[u] / 255.0f;
        for (u = 0; u < nu; ++u)
            w[u] = 1.0f;
    } else if (dtype == GPULF_UINT16) {
        const uint16_t *p = (const uint16_t *)raw;
        for (u = 0; u < nu * nc; ++u)
            x[u] = (float)p[u] / 65535.0f;
        for (u = 0; u < nu; ++u)
            w[u] = 1.0f;
    } else {
        const float *p = (const float *)raw;
        for (u = 0; u < nu; ++u) {
            int ok = 1;
            for (c = 0; c < nc; ++c)
                ok &= p[u * nc + c] <= MAX_SAMPLE && p[u * nc + c] >= -MAX_SAMPLE;
            w[u] = ok ? 1.0f : 0.0f;
            for (c = 0; c < nc; ++c)
                x[u * nc + c] = ok ? p[u * nc + c] : 0.0f;
        }
    }
#endif
}

#if GPULF_PRECISION != GPULF_P_INT16
/* s += p with Kahan's correction c, element by element (Knuth, TAOCP 2, 4.2.2) */
static void kahan_row(float *s, float *c, const float *p, size_t n)
{
    size_t j;
    for (j = 0; j < n; ++j) {
        const float y = p[j] - c[j];
        const float t = s[j] + y;
        c[j] = (t - s[j]) - y;
        s[j] = t;
    }
}
#endif

/* a[j] += w[0] x[0][j] + ... + w[n-1] x[n-1][j] for j < len, n <= TAPS_PER_PASS, each term
 * added in turn: the roundings of n separate passes, with one load and store of a[j]. */
#define TAPS_PER_PASS 4
#define ADD_TERMS(a, x, w, n, len)                                                                        \
    do {                                                                                                  \
        size_t j_;                                                                                        \
        switch (n) {                                                                                      \
        case 4:                                                                                           \
            for (j_ = 0; j_ < (len); ++j_)                                                                \
                a[j_] = a[j_] + w[0] * x[0][j_] + w[1] * x[1][j_] + w[2] * x[2][j_] + w[3] * x[3][j_];    \
            break;                                                                                        \
        case 3:                                                                                           \
            for (j_ = 0; j_ < (len); ++j_)                                                                \
                a[j_] = a[j_] + w[0] * x[0][j_] + w[1] * x[1][j_] + w[2] * x[2][j_];                      \
            break;                                                                                        \
        case 2:                                                                                           \
            for (j_ = 0; j_ < (len); ++j_)                                                                \
                a[j_] = a[j_] + w[0] * x[0][j_] + w[1] * x[1][j_];                                        \
            break;                                                                                        \
        default:                                                                                          \
            for (j_ = 0; j_ < (len); ++j_)                                                                \
                a[j_] = a[j_] + w[0] * x[0][j_];                                                          \
        }                                                                                                 \
    } while (0)

static void add_samples(acc_t *restrict a, const sample_t *const *x, const acc_t *w, int n, size_t len)
{
    ADD_TERMS(a, x, w, n, len);
}

static void add_valid(acc_t *restrict a, const valid_t *const *x, const acc_t *w, int n, size_t len)
{
    ADD_TERMS(a, x, w, n, len);
}

int gpulf_render_view(const gpulf_shape *sh, gpulf_dtype dtype, int t0, int s0, int clamp,
                      gpulf_read_fn read, void *read_ctx, gpulf_write_fn write, void *write_ctx,
                      void *work, size_t work_bytes)
{
    layout_t L;
    ring_t *rings;
    unsigned char *base = (unsigned char *)work;
    sample_t *ring_x;
    valid_t *ring_w;
    acc_t *sum;
    int rc, v, g, r, i, n, end, bits;
    int nu, nc;
    size_t nx;

    rc = check(sh, dtype, t0, s0);
    if (rc != GPULF_OK)
        return rc;
    if (!read || !write || !work)
        return GPULF_EINVAL;
    rc = plan(sh, dtype, t0, s0, &L, NULL);
    if (rc != GPULF_OK)
        return rc;
    if (work_bytes < L.total)
        return GPULF_ENOSPACE;
    rings = (ring_t *)(void *)(base + L.rings); /* the rings' state lives in the checked workspace */
    plan(sh, dtype, t0, s0, &L, rings);
    ring_x = (sample_t *)(void *)(base + L.x);
    ring_w = (valid_t *)(void *)(base + L.w);
    sum = (acc_t *)(void *)(base + L.sum);
    nu = sh->nu;
    nc = sh->nc;
    nx = (size_t)nu * (size_t)nc;
    bits = gpulf_sample_bits(dtype);
    /* the padding columns stay zero: rows only ever write their Nu interior pixels */
    memset(ring_x, 0, L.ring_rows * L.len * (size_t)nc * sizeof(sample_t));
    memset(ring_w, 0, L.ring_rows * L.len * sizeof(valid_t));

    for (v = 0; v < sh->nv; ++v) {
#if GPULF_PRECISION != GPULF_P_INT16
        float *comp = (float *)(void *)(base + L.comp);
        float *part = GPULF_BLOCK > 1 ? (float *)(void *)(base + L.part) : sum;
        int in_block = 0;
#endif
        /* load the rows this output row needs that are not in the rings yet */
        for (g = 0; g < GPULF_NGROUPS; ++g) {
            ring_t *ring = &rings[g];
            const int last = v + GPULF_GROUPS[g].dv_max < sh->nv - 1 ? v + GPULF_GROUPS[g].dv_max : sh->nv - 1;
            for (; ring->t >= 0 && ring->next <= last; ++ring->next) {
                const size_t slot = ring->first + (size_t)(ring->next % ring->rows);
                void *raw = base + L.raw;
                if (read(read_ctx, ring->t, ring->s, ring->next, raw) != 0)
                    return GPULF_EREAD;
                convert_row(raw, dtype, nu, nc, bits, ring_x + (slot * L.len + (size_t)L.pad) * (size_t)nc,
                            ring_w + slot * L.len + (size_t)L.pad);
            }
        }
        memset(sum, 0, (nx + (size_t)nu) * sizeof(acc_t));
#if GPULF_PRECISION != GPULF_P_INT16
        memset(comp, 0, (nx + (size_t)nu) * sizeof(float));
        if (GPULF_BLOCK > 1)
            memset(part, 0, (nx + (size_t)nu) * sizeof(float));
#endif
        for (g = 0; g < GPULF_NGROUPS; ++g) {
            const ring_t *ring = &rings[g];
            if (ring->t < 0)
                continue;
            for (r = GPULF_GROUPS[g].row_first; r < GPULF_GROUPS[g].row_first + GPULF_GROUPS[g].row_count; ++r) {
                const int row = v + GPULF_ROWS[r].dv;
                size_t slot;
                const sample_t *xr;
                const valid_t *wr;
                if (row < 0 || row >= sh->nv)
                    continue; /* zero padding in v */
                slot = ring->first + (size_t)(row % ring->rows);
                xr = ring_x + slot * L.len * (size_t)nc;
                wr = ring_w + slot * L.len;
                end = GPULF_ROWS[r].tap_first + GPULF_ROWS[r].tap_count;
                for (i = GPULF_ROWS[r].tap_first; i < end; i += n) {
                    const sample_t *xs[TAPS_PER_PASS];
                    const valid_t *ws[TAPS_PER_PASS];
                    acc_t w[TAPS_PER_PASS];
                    int k;
                    n = end - i < TAPS_PER_PASS ? end - i : TAPS_PER_PASS;
#if GPULF_PRECISION != GPULF_P_INT16
                    if (GPULF_BLOCK == 1)
                        n = 1;
                    else if (n > GPULF_BLOCK - in_block)
                        n = GPULF_BLOCK - in_block; /* a pass never crosses a block's end */
#endif
                    for (k = 0; k < TAPS_PER_PASS; ++k) {
                        const int q = i + (k < n ? k : 0);
                        xs[k] = xr + (size_t)(L.pad + GPULF_DU[q]) * (size_t)nc;
                        ws[k] = wr + L.pad + GPULF_DU[q];
                        w[k] = STORED_WEIGHT(q);
                    }
#if GPULF_PRECISION == GPULF_P_INT16
                    add_samples(sum, xs, w, n, nx);
                    add_valid(sum + nx, ws, w, n, (size_t)nu);
#else
                    if (GPULF_BLOCK > 1) {
                        add_samples(part, xs, w, n, nx);
                        add_valid(part + nx, ws, w, n, (size_t)nu);
                        in_block += n;
                        if (in_block == GPULF_BLOCK) {
                            kahan_row(sum, comp, part, nx + (size_t)nu);
                            memset(part, 0, (nx + (size_t)nu) * sizeof(float));
                            in_block = 0;
                        }
                    } else {
                        float *a = sum, *b = sum + nx, *ca = comp, *cb = comp + nx;
                        size_t j;
                        for (j = 0; j < nx; ++j) {
                            const float y = w[0] * xs[0][j] - ca[j];
                            const float t = a[j] + y;
                            ca[j] = (t - a[j]) - y;
                            a[j] = t;
                        }
                        for (j = 0; j < (size_t)nu; ++j) {
                            const float y = w[0] * ws[0][j] - cb[j];
                            const float t = b[j] + y;
                            cb[j] = (t - b[j]) - y;
                            b[j] = t;
                        }
                    }
#endif
                }
            }
        }
        {
            gpulf_out_row out;
            int u, c;
#if GPULF_PRECISION == GPULF_P_INT16
            int32_t *q = (int32_t *)(void *)(base + L.out);
            const int64_t top = ((int64_t)1 << bits) - 1;
            for (u = 0; u < nu; ++u) {
                const int32_t b = sum[nx + (size_t)u];
                for (c = 0; c < nc; ++c) {
                    int64_t o = 0;
                    if (b > GPULF_THRESHOLD) {
                        /* round(A 65536 / (B (2^b - 1))), to nearest, symmetric in the sign */
                        const int64_t num = (int64_t)sum[(size_t)u * nc + c] * 65536;
                        const int64_t den = (int64_t)b * top;
                        o = num >= 0 ? (num + den / 2) / den : -((-num + den / 2) / den);
                    }
                    if (clamp)
                        o = o < 0 ? 0 : o > 65536 ? 65536 : o;
                    q[(size_t)u * nc + c] = (int32_t)o;
                }
            }
            out.value = NULL;
            out.q16 = q;
#else
            float *o = (float *)(void *)(base + L.out);
            if (GPULF_BLOCK > 1 && in_block)
                kahan_row(sum, comp, part, nx + (size_t)nu);
            for (u = 0; u < nu; ++u) {
                const float b = sum[nx + (size_t)u];
                const int valid = b > (float)GPULF_THRESHOLD; /* NaN-safe */
                for (c = 0; c < nc; ++c) {
                    float y = valid ? sum[(size_t)u * nc + c] / b : 0.0f;
                    if (clamp)
                        y = y < 0.0f ? 0.0f : y > 1.0f ? 1.0f : y;
                    o[(size_t)u * nc + c] = y;
                }
            }
            out.value = o;
            out.q16 = NULL;
#endif
            if (write(write_ctx, v, out) != 0)
                return GPULF_EWRITE;
        }
    }
    return GPULF_OK;
}
