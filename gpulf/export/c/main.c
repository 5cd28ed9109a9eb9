/* gpulf_render: one filtered view of a raw light field, by the streaming renderer.
 *
 *   gpulf_render IN.raw OUT.pfm --shape NT NS NV NU NC --dtype uint8|uint16|float32 --view T0 S0
 *
 * IN.raw holds lf[t, s, v, u, c] interleaved in native byte order (as numpy's tofile writes
 * it). The output equals gpulf.render_slice(lf, taps, (T0, S0)) with the exported taps, to
 * the bound README.md states for the precision. --info prints the filter and the workspace
 * this light field needs, --time the render times as one JSON line on stderr.
 */
#include <stdio.h>
#include <stdlib.h>

#include "gpulf_io.h"
#include "gpulf_render.h"

static const char *dtype_name(gpulf_dtype d)
{
    return d == GPULF_UINT8 ? "uint8" : d == GPULF_UINT16 ? "uint16" : "float32";
}

int main(int argc, char **argv)
{
    gpulf_options opt;
    gpulf_raw raw;
    gpulf_image img;
    size_t bytes;
    void *work;
    double *times;
    int k, rc = GPULF_OK;

    gpulf_parse(&opt, argc, argv, 0);
    bytes = gpulf_workspace_bytes(&opt.shape, opt.dtype, opt.t0, opt.s0);
    if (bytes == 0)
        gpulf_fail(&opt, 2, "%s", gpulf_strerror(GPULF_ERANGE));
    if (opt.info) {
        printf("{\"precision\": \"%s\", \"taps\": %d, \"dtype\": \"%s\", \"sample_bits\": %d, "
               "\"min_weight\": %.9g, \"workspace_bytes\": %lu}\n",
               gpulf_precision(), gpulf_ntaps(), dtype_name(opt.dtype), gpulf_sample_bits(opt.dtype),
               gpulf_min_weight(), (unsigned long)bytes);
        return 0;
    }
    work = malloc(bytes);
    times = (double *)malloc(sizeof(double) * (size_t)opt.repeat);
    if (!work || !times)
        gpulf_fail(&opt, 1, "cannot allocate the %lu-byte workspace", (unsigned long)bytes);
    gpulf_raw_open(&raw, &opt);
    gpulf_image_open(&img, &opt);
    for (k = 0; k < opt.repeat && rc == GPULF_OK; ++k) {
        const double t = gpulf_now();
        rc = gpulf_render_view(&opt.shape, opt.dtype, opt.t0, opt.s0, opt.clamp, gpulf_raw_read_row, &raw,
                               gpulf_image_write_row, &img, work, bytes);
        times[k] = gpulf_now() - t;
    }
    gpulf_raw_close(&raw);
    if (rc != GPULF_OK) {
        gpulf_image_close(&img, 0);
        gpulf_fail(&opt, 1, "%s", gpulf_strerror(rc));
    }
    if (gpulf_image_close(&img, 1) != 0)
        gpulf_fail(&opt, 1, "cannot write %s", opt.output);
    if (opt.timing) {
        fprintf(stderr, "{\"precision\": \"%s\", \"taps\": %d, \"workspace_bytes\": %lu, \"render_s\": [",
                gpulf_precision(), gpulf_ntaps(), (unsigned long)bytes);
        for (k = 0; k < opt.repeat; ++k)
            fprintf(stderr, "%s%.9f", k ? ", " : "", times[k]);
        fprintf(stderr, "], \"peak_rss_bytes\": %lld}\n", gpulf_peak_rss());
    }
    free(times);
    free(work);
    return 0;
}
