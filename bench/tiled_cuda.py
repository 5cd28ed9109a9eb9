"""The tiled OpenCL kernel compiled as CUDA, to profile it with NVIDIA Nsight Compute.

Nsight Compute does not profile OpenCL kernels, so this script turns ``kernels/tiled.cl`` into
CUDA C by a few textual substitutions (address-space qualifiers, work-item functions, vector
literals), builds it with cupy (NVRTC, FMA contraction off as in OpenCL) and launches it on the
light field and hyperfans of ``bench/gpu.py`` (17x17x1024x1024x3, one view) with the same
packed taps as the OpenCL backend. It checks that the CUDA slice equals the OpenCL one (where
pyopencl sees the GPU) and prints each launch's time by CUDA events. For diagnosis only: the
product runs the OpenCL source.

    ncu --section WarpStateStats --section Occupancy ... python bench/tiled_cuda.py
    python bench/tiled_cuda.py --source old_tiled.cl    # an earlier kernel
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gpu  # noqa: E402
from _common import parser  # noqa: E402

from gpulf import design, fir, progress  # noqa: E402
from gpulf.backends import opencl, tiles  # noqa: E402

#: OpenCL C as CUDA C++ (address spaces, work-item functions, the compensated sum).
PRELUDE = r"""
typedef unsigned int uint;
#define __kernel extern "C" __global__
#define __global
#define restrict __restrict__
#define get_local_id(d) ((int)threadIdx.x)
#define get_group_id(d) ((int)((d) == 0 ? blockIdx.x : (d) == 1 ? blockIdx.y : blockIdx.z))
#define barrier(f) __syncthreads()
#define CLK_LOCAL_MEM_FENCE 0
template <typename T> __device__ inline T clamp(T x, T a, T b) { return x < a ? a : (x > b ? b : x); }
__device__ inline void kahan_add(float *s, float *c, const float x)
{
    const float y = x - *c;
    const float t = *s + y;
    *c = (t - *s) - y;
    *s = t;
}
"""


def cuda_source(cl_source: str) -> str:
    """``tiled.cl`` as CUDA C."""
    s = re.sub(r"__attribute__\(\(reqd_work_group_size\((\w+), 1, 1\)\)\)", r"__launch_bounds__(\1)", cl_source)
    s = re.sub(r"__local (\w+) (\w+)\[", r"__shared__ \1 \2[", s)
    s = s.replace("__local ", "")
    s = s.replace("(float4)(0.0f)", "make_float4(0.0f, 0.0f, 0.0f, 0.0f)")
    s = s.replace("static inline __attribute__((always_inline))", "static __device__ __forceinline__")
    s = s.replace("#pragma OPENCL FP_CONTRACT OFF", "")
    return PRELUDE + s


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--source", help="a tiled.cl to build instead of kernels/tiled.cl")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--tile", default="40,16,5,1", help="tu,tv,q,r")
    ap.add_argument("--sets", default="narrow,wide")
    args = ap.parse_args()
    import cupy as cp

    progress.set_quiet(True)
    src = Path(args.source).read_text() if args.source else (opencl.kernel_dir() / "tiled.cl").read_text()
    tu, tv, q, r = map(int, args.tile.split(","))
    cfg = tiles.TileConfig(tu=tu, tv=tv, q=q, r=r)
    lf = gpu.scene_lf(17, 128, 8)
    nt, ns, nv, nu, nc = lf.shape
    c = (nt // 2, ns // 2)
    x = cp.asarray(lf.reshape(-1))
    defines = opencl.tiled_defines(cfg, nc, has_weight=False, host_weight=True)
    module = cp.RawModule(code=cuda_source(src), options=("--fmad=false", "-std=c++14",
                                                          *(f"-D{k}={int(v)}" for k, v in defines.items())))
    kernel = module.get_function("convolve_tiled")
    print(f"registers {kernel.num_regs}, local bytes {kernel.shared_size_bytes}", flush=True)
    for name in args.sets.split(","):
        spec = dict(gpu.PASSBANDS[name])
        pb = design.passband(spec.pop("kind"), **spec)
        K = fir.kernel_support(pb, (nt, ns))
        kern, _ = fir.design_kernel(pb, K, dtype=np.float64)
        t = fir.Taps.from_kernel(kern, tuple(k // 2 for k in K)).keep(count=2000 if name == "narrow" else 40000)
        lo = c[0] * ns + c[1]
        plan = tiles.plan(t.offsets, t.weights, [(lo, lo + 1)], (nt, ns), cfg, True)
        p = plan.pack
        sets, boxes, toffs, _ = plan.chunks[0]
        d = {k: cp.asarray(np.ascontiguousarray(v)) for k, v in dict(
            groups=p.groups, rows=p.rows, starts=p.starts, quads=p.quads, weights=p.weights, sets=sets,
            tables=plan.tables, boxes=boxes, toffs=toffs).items()}
        out = cp.zeros((1, nv, nu, nc), cp.float32)
        wout = cp.zeros((1, nv, nu), cp.float32)
        gu, gv = tiles.launch_grid(nv, nu, cfg)
        quads = p.quads if args.source else p.plane_offsets(cfg.pitch)  # an earlier kernel: its own form
        d["quads"] = cp.asarray(quads)
        argv = (x, x, d["groups"], d["rows"], d["starts"], np.int32(len(p.rows)), d["quads"], d["weights"],
                d["sets"], np.int32(nt), np.int32(ns), np.int32(nv), np.int32(nu), d["tables"], d["boxes"],
                d["toffs"], np.float32(0), out, wout)
        times = []
        for _ in range(args.reps):
            a, b = cp.cuda.Event(), cp.cuda.Event()
            a.record()
            kernel((gu, gv, 1), (cfg.threads, 1, 1), argv)
            b.record()
            b.synchronize()
            times.append(cp.cuda.get_elapsed_time(a, b) * 1e-3)
        ms = 1e3 * float(np.median(times))
        line = f"{name}: {len(t)} taps, CUDA kernel {ms:.2f} ms"
        try:
            from gpulf import backends
            from gpulf.ops import Renderer

            be = backends.get("opencl")
            be.tiled, be.tile = True, cfg
            ref = Renderer(lf, backend=be).render_slice(t, c, method="spatial", clamp=False)
            line += f", max |CUDA - OpenCL| {float(np.abs(cp.asnumpy(out[0]) - ref).max()):.2e}"
        except Exception as exc:  # no OpenCL GPU here: the timing alone
            line += f" (no OpenCL check: {exc})"
        print(line, flush=True)


if __name__ == "__main__":
    main()
