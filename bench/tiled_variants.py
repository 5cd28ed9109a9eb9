"""Diagnosis of the tiled OpenCL kernel: the kernel's own device time (OpenCL profiling
events), the host's planning time and the whole render, for variants of kernels/tiled.cl.

The variants are textual edits of the kernel's source made here (a register cap, the
multiply-adds or the staging loads replaced by constants): diagnostic only, not product code;
``GPULF_OLD_TILED=<file>`` adds a whole older kernel source as the variant "old". Run on the
GPU machine from the repository root:

    GPULF_OLD_TILED=old_tiled.cl OUT=bench/results python bench/tiled_variants.py

Writes ``$OUT/probe.json`` (one row per variant, layout and hyperfan) and prints a profile of
the host's share of one render. bench/results/tiled-variants-{1..4}-h200.json are four runs
of this script on an NVIDIA H200 (2026-12-22) while the staging was rebuilt: runs 1 to 3 with
earlier variant lists (the committed kernel of each step against the one before it), run 4
with the list below.
"""
import os, sys, time, json
import numpy as np
sys.path.insert(0, os.getcwd()); sys.path.insert(0, os.path.join(os.getcwd(), "bench"))
import pyopencl as cl
from gpulf import design, fir, backends, progress
from gpulf.backends import tiles, base, opencl as ocl
from gpulf.ops import Renderer
import gpu as G
progress.set_quiet(True)
EVENTS = []
_orig = cl.enqueue_nd_range_kernel
def rec(*a, **k):
    ev = _orig(*a, **k); EVENTS.append(ev); return ev
cl.enqueue_nd_range_kernel = rec
PLAN_T = []
_otp = base.tiled_plan
def tp(*a, **k):
    t = time.perf_counter(); r = _otp(*a, **k); PLAN_T.append(time.perf_counter() - t); return r
base.tiled_plan = tp
VARIANT = {"src": None}
_osrc = ocl._source
def src(name):
    s = _osrc(name)
    if name == "tiled.cl" and VARIANT["src"] == "HEAD":
        return s[: s.index("/* Tiled gather")] + HEAD
    if name == "tiled.cl" and isinstance(VARIANT["src"], list):
        for a, b in VARIANT["src"]:
            assert a in s, a
            s = s.replace(a, b)
    return s
ocl._source = src
lf = G.scene_lf(17, 128, 8)
nt, ns, nv, nu, nc = lf.shape
c = (8, 8)
be = backends.get("opencl")
print("device", be.label, flush=True)
be.tiled = True
be.queue = cl.CommandQueue(be.context, properties=cl.command_queue_properties.PROFILING_ENABLE)
r = Renderer(lf, backend=be)
sets = {}
for name, n in (("narrow", 2000), ("wide", 40000)):
    spec = dict(G.PASSBANDS[name]); pb = design.passband(spec.pop("kind"), **spec)
    K = fir.kernel_support(pb, (nt, ns)); kernel, _ = fir.design_kernel(pb, K, dtype=np.float64)
    t = fir.Taps.from_kernel(kernel, tuple(k // 2 for k in K)).keep(count=n)
    sets[name] = (t, G.in_view(t, c, (nt, ns)) * nv * nu * nc)
peak = G.gpu_peak().get("peak_fma_per_s", 33.5e12)
HEAD = open(os.environ["GPULF_OLD_TILED"]).read() if os.environ.get("GPULF_OLD_TILED") else None
ROWLOOP = "        for (int r = sw; r < rows; r += NSW) {\n            const int vin = (uint)(v_s + r) < (uint)Nv;\n            const long xrow"
QOLD = """            const int q1 = starts[g * (VB + 1) + j + 1];
            for (int qi = starts[g * (VB + 1) + j]; qi < q1; ++qi) {
                const int qo = quads[qi];
                const float4 w = qw[qi];
"""
QNEW = """            const int q0 = starts[g * (VB + 1) + j], q1 = starts[g * (VB + 1) + j + 1];
            int qo_next = q0 < q1 ? quads[q0] : 0;
            float4 w_next = q0 < q1 ? qw[q0] : (float4)(0.0f);
            for (int qi = q0; qi < q1; ++qi) {
                const int qo = qo_next;
                const float4 w = w_next;
                if (qi + 1 < q1) {
                    qo_next = quads[qi + 1];
                    w_next = qw[qi + 1];
                }
"""
VARIANTS = {
    "new": None,
    **({"old": "HEAD"} if HEAD else {}),
    "new-rreg96": "RREG96",
    "new-rreg80": "RREG80",
    "new-no-mac": [("a = fma(w.x, win[q], a);", "a += win[q] * 0.0f + w.x;"), ("a = fma(w.y, win[q + 1], a);", ""),
               ("a = fma(w.z, win[q + 2], a);", ""), ("a = fma(w.w, win[q + 3], a);", "")],
}
LAYS = [dict(tu=56, tv=16, q=7, r=1, hu=16, hv=16, qb=8), dict(tu=80, tv=16, q=5, r=1, hu=16, hv=16, qb=8),
        dict(tu=56, tv=8, q=7, r=1, hu=16, hv=16, qb=8), dict(tu=112, tv=16, q=7, r=1, hu=16, hv=16, qb=8),
        dict(tu=56, tv=32, q=7, r=1, hu=16, hv=16, qb=8), dict(tu=56, tv=16, q=7, r=1, hu=12, hv=12, qb=8),
        dict(tu=56, tv=16, q=7, r=1, hu=16, hv=16, qb=16), dict(tu=40, tv=16, q=5, r=1, hu=16, hv=16, qb=8)]
_oprog = ocl.program
def prog(ctx, fname, defines, extra=()):
    more = ()
    if fname == "tiled.cl" and be.gpu:
        more = ("-cl-nv-verbose",) + ((f"-cl-nv-maxrregcount={VARIANT['src'][4:]}",) if str(VARIANT["src"]).startswith("RREG") else ())
    return _oprog(ctx, fname, defines, tuple(extra) + more)
ocl.program = prog
def reglog():
    out = []
    for (ctx, src_, opts), (prg, _) in ocl._PROGRAMS.items():
        try:
            log = prg.get_build_info(be.cl_device, cl.program_build_info.LOG)
        except Exception as exc:
            log = repr(exc)
        out.append(" ".join(l.strip() for l in log.splitlines() if "registers" in l or "spill" in l or "smem" in l)[:300])
    return out
rows = []
for vname, v in VARIANTS.items():
    VARIANT["src"] = v
    for li, lay in enumerate(LAYS if vname == "new" else LAYS[:2]):
        ocl._PROGRAMS.clear()
        be.tile = tiles.TileConfig(**lay)
        for sname, (t, mads) in sets.items():
            try:
                r.render_slice(t, c, method="spatial")  # build
                EVENTS.clear(); PLAN_T.clear(); e2e = []
                for _ in range(5):
                    be.queue.finish(); t0 = time.perf_counter()
                    r.render_slice(t, c, method="spatial"); be.queue.finish()
                    e2e.append(time.perf_counter() - t0)
                kt = sorted((ev.profile.end - ev.profile.start) * 1e-9 for ev in EVENTS)
                k = kt[len(kt) // 2]
                row = dict(variant=vname, layout=lay, set=sname, kernel_ms=1e3 * k, e2e_ms=1e3 * sorted(e2e)[2],
                           plan_ms=1e3 * sorted(PLAN_T)[len(PLAN_T) // 2], kernel_frac=mads / k / peak, e2e_frac=mads / sorted(e2e)[2] / peak)
            except Exception as exc:
                row = dict(variant=vname, layout=lay, set=sname, error=repr(exc)[:300])
            row['regs'] = reglog(); print(json.dumps(row), flush=True); rows.append(row)
json.dump(rows, open(os.path.join(os.environ.get("OUT", "/tmp"), "probe.json"), "w"), indent=1)

import cProfile, pstats
be.tile = tiles.TileConfig(**LAYS[0]); VARIANT["src"] = None; ocl._PROGRAMS.clear()
t = sets["wide"][0]
r.render_slice(t, c, method="spatial")
cProfile.run("for _ in range(5): r.render_slice(t, c, method='spatial')", "/tmp/h.out")
pstats.Stats("/tmp/h.out").sort_stats("tottime").print_stats(14)
