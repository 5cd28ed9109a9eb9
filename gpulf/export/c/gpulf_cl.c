/* gpulf_cl: the same view rendered by gpulf's OpenCL kernel, on any OpenCL 1.2 device.
 *
 *   gpulf_cl IN.raw OUT.pfm --shape NT NS NV NU NC --dtype uint8|uint16|float32 --view T0 S0
 *            [--kernels DIR] [--platform N] [--device N]
 *
 * It builds kernels/compensated.cl followed by kernels/convolve.cl (the sources gpulf ships,
 * copied here by `gpulf export`) exactly as gpulf.backends.opencl does, and runs the
 * `convolve_views` kernel (one output column per work-item) over the one view: its arguments
 * are the kernel's GATHER_ARGS. The taps are the exported ones, their stored weights
 * converted back to float, summed in float32 by the kernel whatever the export's precision.
 * Only the views the taps reach are read and uploaded. The host divides the sums as gpulf
 * does (weight sum at or below min_weight: 0; clamp to [0, 1]).
 */
#define CL_TARGET_OPENCL_VERSION 120
#ifdef __APPLE__
#include <OpenCL/opencl.h>
#else
#include <CL/cl.h>
#endif

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "gpulf_io.h"
#include "gpulf_cl_tuning.h"
#include "gpulf_render.h"

#define MAX_SAMPLE 1e15f

static gpulf_options opt;

#define CHECK(call, what)                                                           \
    do {                                                                            \
        cl_int err_ = (call);                                                       \
        if (err_ != CL_SUCCESS)                                                     \
            gpulf_fail(&opt, 1, "OpenCL: %s failed (error %d)", (what), (int)err_); \
    } while (0)

static char *read_text(const char *dir, const char *name, size_t *len)
{
    char path[4096];
    FILE *f;
    char *text;
    long n = 0;
    snprintf(path, sizeof path, "%s/%s", dir, name);
    f = fopen(path, "rb");
    if (!f)
        gpulf_fail(&opt, 1, "cannot open the kernel source %s (--kernels DIR names its folder)", path);
    if (fseek(f, 0, SEEK_END) != 0 || (n = ftell(f)) < 0 || fseek(f, 0, SEEK_SET) != 0)
        gpulf_fail(&opt, 1, "cannot read %s", path);
    text = (char *)malloc((size_t)n + 1);
    if (!text || fread(text, 1, (size_t)n, f) != (size_t)n)
        gpulf_fail(&opt, 1, "cannot read %s", path);
    text[n] = '\0';
    fclose(f);
    *len = (size_t)n;
    return text;
}

/* The kernel folder: --kernels, else `kernels` beside the program. */
static const char *kernel_dir(const char *argv0, char *buf, size_t size)
{
    const char *slash = strrchr(argv0, '/');
    if (opt.kernels)
        return opt.kernels;
    if (!slash)
        return "kernels";
    snprintf(buf, size, "%.*s/kernels", (int)(slash - argv0), argv0);
    return buf;
}

static size_t round_up(size_t n, size_t m)
{
    return (n + m - 1) / m * m;
}

int main(int argc, char **argv)
{
    const gpulf_shape *sh;
    gpulf_raw raw;
    gpulf_image img;
    cl_platform_id platforms[16];
    cl_device_id devices[16];
    cl_uint nplat = 0, ndev = 0;
    cl_device_id dev;
    cl_device_type type;
    cl_context ctx;
    cl_command_queue queue;
    cl_program prog;
    cl_kernel kernel;
    cl_mem xbuf, wbuf, sums, comp;
    cl_ulong max_const;
    size_t max_group, kernel_group, len_a, len_b, gu, gv;
    char dirbuf[4096], options[256], name[256];
    const char *dir, *sources[3];
    size_t lengths[3];
    int32_t (*off)[4];
    float *wt, *x, *wmap, *host, *outrow;
    int ntaps, kept, i, tlo, thi, slo, shi, nt, ns, k, has_weight = 0, rows, block, gpu, chunk;
    size_t per_view, nx, j;
    unsigned char *rawrow;
    double t_start, t_build, t_upload, *times;

    gpulf_parse(&opt, argc, argv, 1);
    sh = &opt.shape;
    if (opt.info) {
        printf("{\"precision\": \"%s\", \"taps\": %d, \"kernel\": \"convolve_views\"}\n", gpulf_precision(), gpulf_ntaps());
        return 0;
    }
    if (gpulf_workspace_bytes(sh, opt.dtype, opt.t0, opt.s0) == 0) /* the kernels' 32-bit coordinates, as gpulf */
        gpulf_fail(&opt, 2, "the light field is too large for 32-bit coordinates (2 Nv + 2^16 and Nu (NC + 1) < 2^31)");
    t_start = gpulf_now();

    /* the taps that can land in bounds from this view, and the views they reach */
    ntaps = gpulf_ntaps();
    off = (int32_t(*)[4])malloc(sizeof *off * (size_t)ntaps);
    wt = (float *)malloc(sizeof *wt * (size_t)ntaps);
    if (!off || !wt)
        gpulf_fail(&opt, 1, "out of memory");
    gpulf_taps(off, wt);
    tlo = sh->nt, thi = -1, slo = sh->ns, shi = -1;
    for (i = 0, kept = 0; i < ntaps; ++i) {
        const int t = opt.t0 + off[i][0], s = opt.s0 + off[i][1];
        if (t < 0 || t >= sh->nt || s < 0 || s >= sh->ns || abs(off[i][2]) >= sh->nv || abs(off[i][3]) >= sh->nu)
            continue;
        memmove(off[kept], off[i], sizeof off[i]);
        wt[kept++] = wt[i];
        tlo = t < tlo ? t : tlo;
        thi = t > thi ? t : thi;
        slo = s < slo ? s : slo;
        shi = s > shi ? s : shi;
    }
    if (kept == 0) { /* no tap lands anywhere: every pixel is invalid */
        tlo = thi = opt.t0;
        slo = shi = opt.s0;
    }
    nt = thi - tlo + 1;
    ns = shi - slo + 1;

    /* read those views as float32, non-finite samples 0 with weight 0 (gpulf.reference.prepare) */
    per_view = (size_t)sh->nv * (size_t)sh->nu;
    nx = per_view * (size_t)sh->nc;
    if (nx > (size_t)-1 / sizeof(float) / (size_t)(nt * ns))
        gpulf_fail(&opt, 1, "the %d x %d views the taps reach exceed the address space", nt, ns);
    x = (float *)malloc(sizeof(float) * nx * (size_t)nt * (size_t)ns);
    wmap = (float *)malloc(sizeof(float) * per_view * (size_t)nt * (size_t)ns);
    rawrow = (unsigned char *)malloc((size_t)sh->nu * (size_t)sh->nc * (size_t)opt.dtype);
    if (!x || !wmap || !rawrow)
        gpulf_fail(&opt, 1, "cannot hold the %d x %d views the taps reach", nt, ns);
    gpulf_raw_open(&raw, &opt);
    for (k = 0; k < nt * ns; ++k) {
        int v, u, c;
        for (v = 0; v < sh->nv; ++v) {
            float *xr = x + (size_t)k * nx + (size_t)v * (size_t)sh->nu * (size_t)sh->nc;
            float *wr = wmap + (size_t)k * per_view + (size_t)v * (size_t)sh->nu;
            if (gpulf_raw_read_row(&raw, tlo + k / ns, slo + k % ns, v, rawrow) != 0)
                gpulf_fail(&opt, 1, "reading %s failed", opt.input);
            for (u = 0; u < sh->nu; ++u) {
                int ok = 1;
                for (c = 0; c < sh->nc; ++c) {
                    const size_t q = (size_t)u * (size_t)sh->nc + (size_t)c;
                    float f;
                    if (opt.dtype == GPULF_UINT8)
                        f = (float)rawrow[q] / 255.0f;
                    else if (opt.dtype == GPULF_UINT16)
                        f = (float)((const uint16_t *)(void *)rawrow)[q] / 65535.0f;
                    else
                        f = ((const float *)(void *)rawrow)[q];
                    xr[q] = f;
                    ok &= f <= MAX_SAMPLE && f >= -MAX_SAMPLE;
                }
                wr[u] = ok ? 1.0f : 0.0f;
                if (!ok) {
                    has_weight = 1;
                    for (c = 0; c < sh->nc; ++c)
                        xr[(size_t)u * (size_t)sh->nc + (size_t)c] = 0.0f;
                }
            }
        }
    }
    gpulf_raw_close(&raw);

    /* the device */
    CHECK(clGetPlatformIDs(16, platforms, &nplat), "clGetPlatformIDs");
    if ((cl_uint)opt.platform >= nplat)
        gpulf_fail(&opt, 1, "--platform %d: there are %u OpenCL platforms", opt.platform, nplat);
    CHECK(clGetDeviceIDs(platforms[opt.platform], CL_DEVICE_TYPE_ALL, 16, devices, &ndev), "clGetDeviceIDs");
    if ((cl_uint)opt.device >= ndev)
        gpulf_fail(&opt, 1, "--device %d: platform %d has %u devices", opt.device, opt.platform, ndev);
    dev = devices[opt.device];
    CHECK(clGetDeviceInfo(dev, CL_DEVICE_TYPE, sizeof type, &type, NULL), "clGetDeviceInfo");
    CHECK(clGetDeviceInfo(dev, CL_DEVICE_NAME, sizeof name, name, NULL), "clGetDeviceInfo");
    CHECK(clGetDeviceInfo(dev, CL_DEVICE_MAX_CONSTANT_BUFFER_SIZE, sizeof max_const, &max_const, NULL), "clGetDeviceInfo");
    CHECK(clGetDeviceInfo(dev, CL_DEVICE_MAX_WORK_GROUP_SIZE, sizeof max_group, &max_group, NULL), "clGetDeviceInfo");
    gpu = (type & CL_DEVICE_TYPE_GPU) != 0;
    rows = gpu ? GPULF_CL_ROWS_GPU : GPULF_CL_ROWS_CPU;
    block = gpu ? GPULF_CL_BLOCK_GPU : GPULF_CL_BLOCK_CPU;
    {
        cl_int err;
        ctx = clCreateContext(NULL, 1, &dev, NULL, NULL, &err);
        CHECK(err, "clCreateContext");
        queue = clCreateCommandQueue(ctx, dev, 0, &err);
        CHECK(err, "clCreateCommandQueue");

        /* the program: compensated.cl, a newline, convolve.cl (gpulf.backends.opencl._source) */
        dir = kernel_dir(argv[0], dirbuf, sizeof dirbuf);
        sources[0] = read_text(dir, "compensated.cl", &len_a);
        sources[1] = "\n";
        sources[2] = read_text(dir, "convolve.cl", &len_b);
        lengths[0] = len_a;
        lengths[1] = 1;
        lengths[2] = len_b;
        prog = clCreateProgramWithSource(ctx, 3, sources, lengths, &err);
        CHECK(err, "clCreateProgramWithSource");
        snprintf(options, sizeof options, "-cl-std=CL1.2 -DBLOCK=%d -DHAS_WEIGHT=%d -DNC=%d -DROWS=%d", block,
                 has_weight, sh->nc, rows);
        if (clBuildProgram(prog, 1, &dev, options, NULL, NULL) != CL_SUCCESS) {
            char log[8192];
            clGetProgramBuildInfo(prog, dev, CL_PROGRAM_BUILD_LOG, sizeof log, log, NULL);
            log[sizeof log - 1] = '\0';
            fprintf(stderr, "%s\n", log);
            gpulf_fail(&opt, 1, "OpenCL: building kernels/convolve.cl failed (log above)");
        }
        kernel = clCreateKernel(prog, "convolve_views", &err);
        CHECK(err, "clCreateKernel(convolve_views)");
        t_build = gpulf_now();

        xbuf = clCreateBuffer(ctx, CL_MEM_READ_ONLY | CL_MEM_COPY_HOST_PTR, sizeof(float) * nx * (size_t)(nt * ns), x, &err);
        CHECK(err, "clCreateBuffer(x)");
        wbuf = has_weight ? clCreateBuffer(ctx, CL_MEM_READ_ONLY | CL_MEM_COPY_HOST_PTR,
                                           sizeof(float) * per_view * (size_t)(nt * ns), wmap, &err)
                          : clCreateBuffer(ctx, CL_MEM_READ_ONLY, 4, NULL, &err); /* never read */
        CHECK(err, "clCreateBuffer(wmap)");
        sums = clCreateBuffer(ctx, CL_MEM_READ_WRITE, sizeof(float) * per_view * (size_t)(sh->nc + 1), NULL, &err);
        CHECK(err, "clCreateBuffer(sum)");
        comp = clCreateBuffer(ctx, CL_MEM_READ_WRITE, sizeof(float) * per_view * (size_t)(sh->nc + 1), NULL, &err);
        CHECK(err, "clCreateBuffer(comp)");
        t_upload = gpulf_now();
    }
    CHECK(clGetKernelWorkGroupInfo(kernel, dev, CL_KERNEL_WORK_GROUP_SIZE, sizeof kernel_group, &kernel_group, NULL),
          "clGetKernelWorkGroupInfo");
    if (kernel_group < max_group)
        max_group = kernel_group;
    gu = 32; /* gpulf.backends.opencl._GROUP: (32, 4), halved to the device's limit */
    gv = 4;
    while (gu * gv > max_group && gv > 1)
        gv /= 2;
    while (gu * gv > max_group && gu > 1)
        gu /= 2;
    /* taps per __constant chunk: an int4 and a float each (gpulf.backends.opencl) */
    chunk = (int)((max_const - 1024) / 20);
    chunk = chunk > 65536 ? 65536 : chunk < 1 ? 1 : chunk;

    times = (double *)malloc(sizeof(double) * (size_t)opt.repeat);
    host = (float *)malloc(sizeof(float) * per_view * (size_t)(sh->nc + 1));
    outrow = (float *)malloc(sizeof(float) * (size_t)sh->nu * (size_t)sh->nc);
    if (!times || !host || !outrow)
        gpulf_fail(&opt, 1, "out of memory");
    for (k = 0; k < opt.repeat; ++k) {
        const double t = gpulf_now();
        const cl_int view0 = (cl_int)((opt.t0 - tlo) * ns + (opt.s0 - slo));
        const cl_int cnt = nt, cns = ns, cnv = sh->nv, cnu = sh->nu;
        const size_t global[3] = {round_up((size_t)sh->nu, gu), round_up((size_t)(sh->nv + rows - 1) / (size_t)rows, gv), 1};
        const size_t local[3] = {gu, gv, 1};
        int a;
        if (kept == 0)
            memset(host, 0, sizeof(float) * per_view * (size_t)(sh->nc + 1));
        for (a = 0; a < kept; a += chunk) {
            const cl_int n = (cl_int)(kept - a < chunk ? kept - a : chunk);
            const cl_int first = a == 0, last = a + chunk >= kept;
            cl_int err;
            cl_mem obuf = clCreateBuffer(ctx, CL_MEM_READ_ONLY | CL_MEM_COPY_HOST_PTR, 16 * (size_t)n, off[a], &err);
            cl_mem tbuf;
            CHECK(err, "clCreateBuffer(off)");
            tbuf = clCreateBuffer(ctx, CL_MEM_READ_ONLY | CL_MEM_COPY_HOST_PTR, 4 * (size_t)n, wt + a, &err);
            CHECK(err, "clCreateBuffer(wt)");
            /* GATHER_ARGS: x, wmap, off, wt, ntaps, Nt, Ns, Nv, Nu, view0, sum, comp, first, last */
            CHECK(clSetKernelArg(kernel, 0, sizeof xbuf, &xbuf), "clSetKernelArg");
            CHECK(clSetKernelArg(kernel, 1, sizeof wbuf, &wbuf), "clSetKernelArg");
            CHECK(clSetKernelArg(kernel, 2, sizeof obuf, &obuf), "clSetKernelArg");
            CHECK(clSetKernelArg(kernel, 3, sizeof tbuf, &tbuf), "clSetKernelArg");
            CHECK(clSetKernelArg(kernel, 4, sizeof n, &n), "clSetKernelArg");
            CHECK(clSetKernelArg(kernel, 5, sizeof cnt, &cnt), "clSetKernelArg");
            CHECK(clSetKernelArg(kernel, 6, sizeof cns, &cns), "clSetKernelArg");
            CHECK(clSetKernelArg(kernel, 7, sizeof cnv, &cnv), "clSetKernelArg");
            CHECK(clSetKernelArg(kernel, 8, sizeof cnu, &cnu), "clSetKernelArg");
            CHECK(clSetKernelArg(kernel, 9, sizeof view0, &view0), "clSetKernelArg");
            CHECK(clSetKernelArg(kernel, 10, sizeof sums, &sums), "clSetKernelArg");
            CHECK(clSetKernelArg(kernel, 11, sizeof comp, &comp), "clSetKernelArg");
            CHECK(clSetKernelArg(kernel, 12, sizeof first, &first), "clSetKernelArg");
            CHECK(clSetKernelArg(kernel, 13, sizeof last, &last), "clSetKernelArg");
            CHECK(clEnqueueNDRangeKernel(queue, kernel, 3, NULL, global, local, 0, NULL, NULL), "clEnqueueNDRangeKernel");
            CHECK(clFinish(queue), "clFinish");
            clReleaseMemObject(obuf);
            clReleaseMemObject(tbuf);
        }
        if (kept)
            CHECK(clEnqueueReadBuffer(queue, sums, CL_TRUE, 0, sizeof(float) * per_view * (size_t)(sh->nc + 1), host, 0,
                                      NULL, NULL),
                  "clEnqueueReadBuffer");
        times[k] = gpulf_now() - t;
    }

    /* divide as gpulf.reference.normalise, write */
    gpulf_image_open(&img, &opt);
    {
        const float threshold = (float)gpulf_min_weight();
        int v, u, c;
        for (v = 0; v < sh->nv; ++v) {
            gpulf_out_row row;
            for (u = 0; u < sh->nu; ++u) {
                const float *p = host + ((size_t)v * (size_t)sh->nu + (size_t)u) * (size_t)(sh->nc + 1);
                const float b = p[sh->nc];
                for (c = 0; c < sh->nc; ++c) {
                    float y = b > threshold ? p[c] / b : 0.0f;
                    if (opt.clamp)
                        y = y < 0.0f ? 0.0f : y > 1.0f ? 1.0f : y;
                    outrow[(size_t)u * (size_t)sh->nc + (size_t)c] = y;
                }
            }
            row.value = outrow;
            row.q16 = NULL;
            if (gpulf_image_write_row(&img, v, row) != 0) {
                gpulf_image_close(&img, 0);
                gpulf_fail(&opt, 1, "cannot write %s", opt.output);
            }
        }
    }
    if (gpulf_image_close(&img, 1) != 0)
        gpulf_fail(&opt, 1, "cannot write %s", opt.output);
    if (opt.timing) {
        fprintf(stderr, "{\"device\": \"%s\", \"taps\": %d, \"views_uploaded\": %d, \"read_build_s\": %.6f, "
                "\"upload_s\": %.6f, \"kernel_s\": [", name, kept, nt * ns, t_build - t_start, t_upload - t_build);
        for (k = 0; k < opt.repeat; ++k)
            fprintf(stderr, "%s%.9f", k ? ", " : "", times[k]);
        fprintf(stderr, "], \"peak_rss_bytes\": %lld}\n", gpulf_peak_rss());
    }
    for (j = 0; j < 3; j += 2)
        free((void *)sources[j]);
    clReleaseMemObject(xbuf);
    clReleaseMemObject(wbuf);
    clReleaseMemObject(sums);
    clReleaseMemObject(comp);
    clReleaseKernel(kernel);
    clReleaseProgram(prog);
    clReleaseCommandQueue(queue);
    clReleaseContext(ctx);
    free(off);
    free(wt);
    free(x);
    free(wmap);
    free(rawrow);
    free(times);
    free(host);
    free(outrow);
    return 0;
}
