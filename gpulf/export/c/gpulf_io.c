/* Command-line support of gpulf_io.h (POSIX: fseeko for files over 2 GiB, clock_gettime). */
#define _POSIX_C_SOURCE 200809L
#define _FILE_OFFSET_BITS 64

#include "gpulf_io.h"

#include <errno.h>
#include <limits.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>
#include <sys/types.h>
#include <time.h>

static const char USAGE[] =
    "usage: %s IN.raw OUT.pfm|OUT.ppm|OUT.pgm --shape NT NS NV NU NC --dtype uint8|uint16|float32\n"
    "       --view T0 S0 [--no-clamp] [--bits 8|16] [--repeat N] [--time] [--info]%s\n";
static const char USAGE_CL[] = " [--kernels DIR] [--platform N] [--device N]";

void gpulf_fail(const gpulf_options *opt, int code, const char *fmt, ...)
{
    va_list ap;
    fprintf(stderr, "%s: error: ", opt->prog);
    va_start(ap, fmt);
    vfprintf(stderr, fmt, ap);
    va_end(ap);
    if (code == 2)
        fprintf(stderr, " (see %s --help)", opt->prog);
    fputc('\n', stderr);
    exit(code);
}

static int to_int(const gpulf_options *opt, const char *name, const char *text, int lo)
{
    char *end;
    long v;
    errno = 0;
    v = strtol(text, &end, 10);
    if (errno || *end || end == text || v < lo || v > 2147483647L)
        gpulf_fail(opt, 2, "%s must be an integer >= %d, got '%s'", name, lo, text);
    return (int)v;
}

static const char *base_name(const char *path)
{
    const char *slash = strrchr(path, '/');
    return slash ? slash + 1 : path;
}

void gpulf_parse(gpulf_options *opt, int argc, char **argv, int opencl)
{
    int i, npos = 0, have_shape = 0, have_dtype = 0, have_view = 0;
    memset(opt, 0, sizeof *opt);
    opt->prog = base_name(argc > 0 ? argv[0] : "gpulf_render");
    opt->clamp = 1;
    opt->bits = 8;
    opt->repeat = 1;
    opt->kernels = NULL;
    for (i = 1; i < argc; ++i) {
        const char *a = argv[i];
#define NEED(n)                                                                   \
    do {                                                                          \
        if (i + (n) >= argc)                                                      \
            gpulf_fail(opt, 2, "%s takes %d value%s", a, (n), (n) > 1 ? "s" : ""); \
    } while (0)
        if (!strcmp(a, "-h") || !strcmp(a, "--help")) {
            printf(USAGE, opt->prog, opencl ? USAGE_CL : "");
            exit(0);
        } else if (!strcmp(a, "--shape")) {
            NEED(5);
            opt->shape.nt = to_int(opt, "--shape NT", argv[++i], 1);
            opt->shape.ns = to_int(opt, "--shape NS", argv[++i], 1);
            opt->shape.nv = to_int(opt, "--shape NV", argv[++i], 1);
            opt->shape.nu = to_int(opt, "--shape NU", argv[++i], 1);
            opt->shape.nc = to_int(opt, "--shape NC", argv[++i], 1);
            have_shape = 1;
        } else if (!strcmp(a, "--dtype")) {
            NEED(1);
            ++i;
            if (!strcmp(argv[i], "uint8"))
                opt->dtype = GPULF_UINT8;
            else if (!strcmp(argv[i], "uint16"))
                opt->dtype = GPULF_UINT16;
            else if (!strcmp(argv[i], "float32"))
                opt->dtype = GPULF_FLOAT32;
            else
                gpulf_fail(opt, 2, "--dtype must be uint8, uint16 or float32, got '%s'", argv[i]);
            have_dtype = 1;
        } else if (!strcmp(a, "--view")) {
            NEED(2);
            opt->t0 = to_int(opt, "--view T0", argv[++i], 0);
            opt->s0 = to_int(opt, "--view S0", argv[++i], 0);
            have_view = 1;
        } else if (!strcmp(a, "--no-clamp")) {
            opt->clamp = 0;
        } else if (!strcmp(a, "--bits")) {
            NEED(1);
            opt->bits = to_int(opt, "--bits", argv[++i], 8);
            if (opt->bits != 8 && opt->bits != 16)
                gpulf_fail(opt, 2, "--bits must be 8 or 16, got %d", opt->bits);
        } else if (!strcmp(a, "--repeat")) {
            NEED(1);
            opt->repeat = to_int(opt, "--repeat", argv[++i], 1);
        } else if (!strcmp(a, "--time")) {
            opt->timing = 1;
        } else if (!strcmp(a, "--info")) {
            opt->info = 1;
        } else if (opencl && !strcmp(a, "--kernels")) {
            NEED(1);
            opt->kernels = argv[++i];
        } else if (opencl && !strcmp(a, "--platform")) {
            NEED(1);
            opt->platform = to_int(opt, "--platform", argv[++i], 0);
        } else if (opencl && !strcmp(a, "--device")) {
            NEED(1);
            opt->device = to_int(opt, "--device", argv[++i], 0);
        } else if (a[0] == '-' && a[1] != '\0') {
            gpulf_fail(opt, 2, "unknown option %s", a);
        } else if (npos == 0) {
            opt->input = a;
            ++npos;
        } else if (npos == 1) {
            opt->output = a;
            ++npos;
        } else {
            gpulf_fail(opt, 2, "unexpected argument '%s'", a);
        }
#undef NEED
    }
    if (!have_shape)
        gpulf_fail(opt, 2, "--shape NT NS NV NU NC is required");
    if (!have_dtype)
        gpulf_fail(opt, 2, "--dtype uint8|uint16|float32 is required");
    if (!have_view)
        gpulf_fail(opt, 2, "--view T0 S0 is required");
    if (opt->t0 >= opt->shape.nt || opt->s0 >= opt->shape.ns)
        gpulf_fail(opt, 2, "--view (%d, %d) is outside the %d x %d camera grid", opt->t0, opt->s0,
                   opt->shape.nt, opt->shape.ns);
    if (opt->info)
        return;
    if (npos < 2)
        gpulf_fail(opt, 2, "IN.raw and OUT are required");
    if (opt->shape.nc != 1 && opt->shape.nc != 3)
        gpulf_fail(opt, 2, "the output image holds 1 or 3 channels, the light field has NC = %d", opt->shape.nc);
}

void gpulf_raw_open(gpulf_raw *raw, const gpulf_options *opt)
{
    const gpulf_shape *sh = &opt->shape;
    long long want, size;
    raw->shape = *sh;
    raw->row_bytes = (size_t)sh->nu * (size_t)sh->nc * (size_t)opt->dtype; /* < 2^31: checked by the renderer */
    want = (long long)raw->row_bytes;
    if (want > LLONG_MAX / sh->nv || want * sh->nv > LLONG_MAX / sh->ns || want * sh->nv * sh->ns > LLONG_MAX / sh->nt)
        gpulf_fail(opt, 2, "--shape %d %d %d %d %d describes more bytes than a file can hold", sh->nt, sh->ns, sh->nv,
                   sh->nu, sh->nc);
    want = want * sh->nv * sh->ns * sh->nt;
    raw->f = fopen(opt->input, "rb");
    if (!raw->f)
        gpulf_fail(opt, 1, "cannot open %s: %s", opt->input, strerror(errno));
    if (fseeko(raw->f, 0, SEEK_END) != 0 || (size = (long long)ftello(raw->f)) < 0)
        gpulf_fail(opt, 1, "%s is not a seekable file", opt->input);
    if (size != want)
        gpulf_fail(opt, 1, "%s has %lld bytes; --shape %d %d %d %d %d --dtype with %d-byte samples needs %lld",
                   opt->input, size, sh->nt, sh->ns, sh->nv, sh->nu, sh->nc, (int)opt->dtype, want);
    raw->pos = -1;
}

int gpulf_raw_read_row(void *ctx, int t, int s, int v, void *samples)
{
    gpulf_raw *raw = (gpulf_raw *)ctx;
    const long long at = (((long long)t * raw->shape.ns + s) * raw->shape.nv + v) * (long long)raw->row_bytes;
    if (at != raw->pos && fseeko(raw->f, (off_t)at, SEEK_SET) != 0)
        return -1;
    if (fread(samples, 1, raw->row_bytes, raw->f) != raw->row_bytes)
        return -1;
    raw->pos = at + (long long)raw->row_bytes;
    return 0;
}

void gpulf_raw_close(gpulf_raw *raw)
{
    if (raw->f)
        fclose(raw->f);
    raw->f = NULL;
}

static int ends_with(const char *s, const char *suffix)
{
    const size_t n = strlen(s), k = strlen(suffix);
    return n >= k && !strcmp(s + n - k, suffix);
}

void gpulf_image_open(gpulf_image *img, const gpulf_options *opt)
{
    const gpulf_shape *sh = &opt->shape;
    int n;
    memset(img, 0, sizeof *img);
    img->path = opt->output;
    img->pfm = ends_with(opt->output, ".pfm") || ends_with(opt->output, ".PFM");
    if (!img->pfm && !ends_with(opt->output, ".ppm") && !ends_with(opt->output, ".pgm") &&
        !ends_with(opt->output, ".PPM") && !ends_with(opt->output, ".PGM"))
        gpulf_fail(opt, 2, "OUT must end in .pfm, .ppm or .pgm, got %s", opt->output);
    img->nv = sh->nv;
    img->nu = sh->nu;
    img->nc = sh->nc;
    img->bits = img->pfm ? 32 : opt->bits;
    img->row_bytes = (size_t)sh->nu * (size_t)sh->nc * (size_t)(img->pfm ? 4 : opt->bits / 8);
    img->tmp = (char *)malloc(strlen(opt->output) + 6);
    img->row = (unsigned char *)malloc(img->row_bytes);
    if (!img->tmp || !img->row)
        gpulf_fail(opt, 1, "out of memory");
    sprintf(img->tmp, "%s.part", opt->output);
    img->f = fopen(img->tmp, "wb");
    if (!img->f)
        gpulf_fail(opt, 1, "cannot write %s: %s", img->tmp, strerror(errno));
    if (img->pfm) /* negative scale: little-endian floats */
        n = fprintf(img->f, "%s\n%d %d\n-1.0\n", sh->nc == 3 ? "PF" : "Pf", sh->nu, sh->nv);
    else
        n = fprintf(img->f, "%s\n%d %d\n%d\n", sh->nc == 3 ? "P6" : "P5", sh->nu, sh->nv, (1 << opt->bits) - 1);
    if (n < 0) {
        gpulf_image_close(img, 0);
        gpulf_fail(opt, 1, "cannot write %s", img->tmp);
    }
    img->header = n;
}

static int little_endian(void)
{
    const uint16_t one = 1;
    unsigned char first;
    memcpy(&first, &one, 1);
    return first == 1;
}

int gpulf_image_write_row(void *ctx, int v, gpulf_out_row row)
{
    gpulf_image *img = (gpulf_image *)ctx;
    const size_t n = (size_t)img->nu * (size_t)img->nc;
    const int at_row = img->pfm ? img->nv - 1 - v : v;
    size_t j;
    if (img->pfm) {
        const int swap = !little_endian();
        for (j = 0; j < n; ++j) {
            float f = row.value ? row.value[j] : (float)row.q16[j] / 65536.0f;
            unsigned char b[4];
            memcpy(b, &f, 4);
            if (swap) {
                unsigned char c = b[0];
                b[0] = b[3];
                b[3] = c;
                c = b[1];
                b[1] = b[2];
                b[2] = c;
            }
            memcpy(img->row + 4 * j, b, 4);
        }
    } else {
        const uint32_t top = (1u << img->bits) - 1u;
        for (j = 0; j < n; ++j) {
            uint32_t q; /* round(clip(value, 0, 1) * top) */
            if (row.value) {
                const float f = row.value[j] < 0.0f ? 0.0f : row.value[j] > 1.0f ? 1.0f : row.value[j];
                q = (uint32_t)(f * (float)top + 0.5f);
            } else {
                const int32_t x = row.q16[j] < 0 ? 0 : row.q16[j] > 65536 ? 65536 : row.q16[j];
                q = (uint32_t)(((uint64_t)x * top + 32768u) >> 16);
            }
            if (img->bits == 8)
                img->row[j] = (unsigned char)q;
            else { /* 16-bit PNM samples are big-endian */
                img->row[2 * j] = (unsigned char)(q >> 8);
                img->row[2 * j + 1] = (unsigned char)(q & 0xffu);
            }
        }
    }
    if (fseeko(img->f, (off_t)(img->header + (long long)at_row * (long long)img->row_bytes), SEEK_SET) != 0)
        return -1;
    return fwrite(img->row, 1, img->row_bytes, img->f) == img->row_bytes ? 0 : -1;
}

int gpulf_image_close(gpulf_image *img, int commit)
{
    int ok = commit;
    if (img->f && fclose(img->f) != 0)
        ok = 0;
    img->f = NULL;
    if (ok && rename(img->tmp, img->path) != 0)
        ok = 0;
    if (!ok)
        remove(img->tmp);
    free(img->tmp);
    free(img->row);
    img->tmp = NULL;
    img->row = NULL;
    return ok ? 0 : -1;
}

double gpulf_now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

long long gpulf_peak_rss(void)
{
    char line[256];
    long long kib = -1;
    FILE *f = fopen("/proc/self/status", "r");
    if (!f)
        return -1;
    while (fgets(line, sizeof line, f))
        if (!strncmp(line, "VmHWM:", 6)) {
            kib = strtoll(line + 6, NULL, 10);
            break;
        }
    fclose(f);
    return kib < 0 ? -1 : kib * 1024;
}
