"""What limits the tiled OpenCL kernel: its own device time beside variants of its source.

On the light field and the two hyperfans of ``bench/gpu.py`` (17x17x1024x1024x3, one view),
for each variant and layout: the tiled kernel's own device time (OpenCL profiling events,
:attr:`gpulf.backends.base.KernelBackend.profile`), the whole ``Renderer.render_slice`` call,
the fraction of the card's FP32 peak of each, and the registers the NVIDIA compiler reports.

The variants are textual edits of ``kernels/tiled.cl`` made here, for diagnosis only (their
output is wrong): ``no-loads`` stages constants instead of reading the light field (what the
staging's memory latency costs), ``no-mac`` drops three of each quad's four multiply-adds
(what the arithmetic costs), ``one-lds`` loads one staged sample per window instead of
``Q + n - 1`` (what the local-memory loads cost), ``no-desc`` applies the group's first quad
throughout (what reading each quad's offset and weights costs). ``--old FILE`` adds a whole earlier kernel source as ``old`` (one that reads the
quads as packed, ``dv << 16 | du``: the kernel of commit 1397a89 and before).
Run on the GPU machine from the repository root:

    python bench/tiled_variants.py --old old_tiled.cl
    python bench/tiled_variants.py --quick          # a check on PoCL

Prints a markdown table and writes ``bench/results/tiled-variants[-NAME]-<machine>.{md,json,csv}``.
bench/results/tiled-variants-{1..4}-h200.json are four runs of an earlier state of this
script (NVIDIA H200, 2026-12-22) while the staging was rebuilt, each the kernel of that step
against the one before it; run 4 had the variants above and a register cap (no effect).
"""

from __future__ import annotations

import re
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gpu  # noqa: E402
from _common import machine, markdown, parser, write_results  # noqa: E402

from gpulf import backends, design, fir, progress  # noqa: E402
from gpulf.backends import opencl, tiles  # noqa: E402
from gpulf.ops import Renderer  # noqa: E402

EDITS = {
    "no-loads": [("? LOAD(xr, TW * k) : 0.0f;", "? (float)k : 0.0f;")],
    "no-mac": [(f"if (n > {k})\n                    a = fma(w.{c}, win[q + {k}], a);", "") for k, c in ((1, "y"), (2, "z"), (3, "w"))],
    "width-4": [("switch (qo & 3) {", "switch (3) {")],
    "unroll-4": [("#pragma unroll 2 /* two rows' loads in flight */", "#pragma unroll 4")],
    "one-lds": [("win[k] = row[k];", "win[k] = k ? win[0] + (float)k : row[0];")],
    "no-desc": [("qo_next = lq[qi + 1];\n                w_next = lw[qi + 1];", "")],
}
LAYOUTS = [dict(tu=40, tv=16, q=5, r=1, hu=16, hv=16, qb=8), dict(tu=40, tv=32, q=5, r=2, hu=16, hv=16, qb=8),
           dict(tu=56, tv=16, q=7, r=1, hu=16, hv=16, qb=8), dict(tu=24, tv=32, q=3, r=2, hu=16, hv=16, qb=8)]


_PLAIN_SOURCE = opencl._source
_PLAIN_PROGRAM = opencl.program


def edited_source(variant: str, old: str | None):
    """``opencl._source`` with the variant's edits applied to tiled.cl."""

    def source(name: str) -> str:
        s = _PLAIN_SOURCE(name)
        if name != "tiled.cl" or variant == "new":
            return s
        if variant == "old":
            return s[: s.index("/* Tiled gather")] + old
        for a, b in EDITS[variant]:
            if a not in s:
                raise SystemExit(f"variant {variant}: kernels/tiled.cl no longer holds {a!r}")
            s = s.replace(a, b)
        return s

    return source


def registers(be) -> str:
    """Registers and spills of the last tiled program built (the NVIDIA compiler's log)."""
    logs = []
    for (_, name, _), (prg, _) in list(opencl._PROGRAMS.items()):
        try:
            logs.append(prg.get_build_info(be.cl_device, opencl.cl.program_build_info.LOG))
        except Exception:  # a device without build logs
            pass
    found = re.findall(r"Used (\d+) registers", " ".join(logs))
    return found[-1] if found else "-"


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--old", help="an earlier kernels/tiled.cl to time beside the current one")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--name", default="")
    ap.add_argument("--quick", action="store_true", help="a 9x9x32x32x3 check on any OpenCL device")
    args = ap.parse_args()
    progress.set_quiet(True)
    old = Path(args.old).read_text() if args.old else None
    lf = gpu.scene_lf(9, 32, 1) if args.quick else gpu.scene_lf(17, 128, 8)
    nt, ns, nv, nu, nc = lf.shape
    c = (nt // 2, ns // 2)
    be = backends.get("opencl")
    be.tiled = True
    peak = gpu.gpu_peak().get("peak_fma_per_s")
    sets = {}
    for name, n in (("narrow", 100), ("wide", 2000)) if args.quick else (("narrow", 2000), ("wide", 40000)):
        spec = dict(gpu.PASSBANDS[name])
        pb = design.passband(spec.pop("kind"), **spec)
        K = fir.kernel_support(pb, (nt, ns))
        kernel, _ = fir.design_kernel(pb, K, dtype=np.float64)
        t = fir.Taps.from_kernel(kernel, tuple(k // 2 for k in K)).keep(count=n)
        sets[name] = (t, gpu.in_view(t, c, (nt, ns)) * nv * nu * nc)
    r = Renderer(lf, backend=be)
    nvidia = "NVIDIA" in be.label
    rows = []
    plane_offsets = tiles.TilePack.plane_offsets
    for variant in ["new", *(["old"] if old else []), *EDITS]:
        opencl._source = edited_source(variant, old)
        # an earlier kernel reads the quads as packed, (dv << 16 | du); the device copies are remade
        tiles.TilePack.plane_offsets = (lambda self, pitch: self.quads) if variant == "old" else plane_offsets
        be._plan_copies.clear()
        opencl.program = (lambda ctx, f, d, extra=(): _PLAIN_PROGRAM(ctx, f, d, (*extra, "-cl-nv-verbose"))) \
            if nvidia else _PLAIN_PROGRAM
        for lay in (LAYOUTS if variant in ("new", "old") else LAYOUTS[:2])[: 1 if args.quick else None]:
            opencl._PROGRAMS.clear()
            be.tile = tiles.TileConfig(**lay)
            for setname, (t, mads) in sets.items():
                r.render_slice(t, c, method="spatial")  # the build
                be.profile, be.kernel_seconds, walls = True, [], []
                for _ in range(args.reps):
                    t0 = time.perf_counter()
                    r.render_slice(t, c, method="spatial")
                    walls.append(time.perf_counter() - t0)
                be.profile = False
                k, w = statistics.median(be.kernel_seconds), statistics.median(walls)
                row = {"variant": variant, "layout": f"{lay['tu']}x{lay['tv']}, {lay['q']}x{lay['r']}", "set": setname,
                       "taps": len(t), "kernel_ms": 1e3 * k, "render_ms": 1e3 * w, "registers": registers(be)}
                if peak:
                    row["kernel_fraction_of_fp32_peak"], row["render_fraction_of_fp32_peak"] = mads / k / peak, mads / w / peak
                print(row, flush=True)
                rows.append(row)
    opencl._source, opencl.program, tiles.TilePack.plane_offsets = _PLAIN_SOURCE, _PLAIN_PROGRAM, plane_offsets
    cols = ["variant", "layout", "set", "taps", "kernel_ms", "render_ms", "kernel_fraction_of_fp32_peak",
            "render_fraction_of_fp32_peak", "registers"]
    fmt = {"kernel_ms": ".2f", "render_ms": ".2f", "kernel_fraction_of_fp32_peak": ".3f",
           "render_fraction_of_fp32_peak": ".3f"}
    table = f"tiled kernel variants on {be.label}\n\n" + markdown(rows, cols, fmt)
    print(table)
    write_results("tiled-variants" + (f"-{args.name}" if args.name else ""), rows,
                  {"machine": machine(), "device": be.label, "peak": peak, "args": vars(args)}, table)


if __name__ == "__main__":
    main()
