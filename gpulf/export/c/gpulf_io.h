/* Command-line support shared by gpulf_render and gpulf_cl: options, the raw input file
 * (lf[t, s, v, u, c] interleaved, native byte order), the PFM / PPM / PGM output image.
 *
 * Errors print one line on stderr; usage errors exit with 2, runtime errors with 1, as the
 * gpulf command does.
 */
#ifndef GPULF_IO_H
#define GPULF_IO_H

#include <stdio.h>

#include "gpulf_render.h"

typedef struct {
    const char *prog;
    const char *input, *output;
    gpulf_shape shape;
    gpulf_dtype dtype;
    int t0, s0;
    int clamp;   /* 1 unless --no-clamp */
    int bits;    /* PPM / PGM bits per sample: 8 (default) or 16 */
    int repeat;  /* --repeat N: render N times (timing) */
    int timing;  /* --time: print the timings as one JSON line on stderr */
    int info;    /* --info: print the filter and the workspace, then exit */
    /* gpulf_cl only */
    const char *kernels; /* folder of compensated.cl and convolve.cl */
    int platform, device;
} gpulf_options;

/* Parse the command line (`opencl`: also accept gpulf_cl's options); exits 2 on a usage error. */
void gpulf_parse(gpulf_options *opt, int argc, char **argv, int opencl);

#if defined(__GNUC__) || defined(__clang__)
#define GPULF_NORETURN __attribute__((noreturn, format(printf, 3, 4)))
#else
#define GPULF_NORETURN
#endif

/* Print one line "PROG: error: ..." and exit with `code`. */
void gpulf_fail(const gpulf_options *opt, int code, const char *fmt, ...) GPULF_NORETURN;

/* The raw input: open it and check its size against the shape (exits 1 if it does not fit). */
typedef struct {
    FILE *f;
    gpulf_shape shape;
    size_t row_bytes;
    long long pos; /* file position, to seek only when reading out of order */
} gpulf_raw;

void gpulf_raw_open(gpulf_raw *raw, const gpulf_options *opt);
/* gpulf_read_fn over a gpulf_raw */
int gpulf_raw_read_row(void *raw, int t, int s, int v, void *samples);
void gpulf_raw_close(gpulf_raw *raw);

/* The output image, written to OUT.part and renamed onto OUT by gpulf_image_commit: PFM by the
 * suffix .pfm (float32, rows stored bottom first as the format says), else binary PPM (P6,
 * 3 channels) or PGM (P5, 1 channel) of `bits` bits, linear values (no sRGB curve). */
typedef struct {
    FILE *f;
    char *tmp;
    const char *path;
    int pfm, nv, nu, nc, bits;
    long long header;
    size_t row_bytes;
    unsigned char *row;
} gpulf_image;

void gpulf_image_open(gpulf_image *img, const gpulf_options *opt);
/* gpulf_write_fn over a gpulf_image */
int gpulf_image_write_row(void *img, int v, gpulf_out_row row);
/* finish: 0 on success; on failure (or commit == 0) the partial file is removed */
int gpulf_image_close(gpulf_image *img, int commit);

/* Seconds on a monotonic clock. */
double gpulf_now(void);

/* The process's peak resident set since it started (Linux: VmHWM of /proc/self/status),
 * bytes; -1 where unknown. */
long long gpulf_peak_rss(void);

#endif
