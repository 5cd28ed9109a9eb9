"""GPU benchmark: one view and the whole light field by the spatial kernels and by the exact
slice FFT, against cuFFT filtering the whole light field on the same GPU.

For one light field (default 17x17x1024x1024x3: the demo scene rendered at 128x128 per view
and tiled 8x8 in (v, u), noisy input) and two hyperfans, a narrow one (slopes 0.6..0.8,
bandwidth 0.03) and a wide one (slopes 0..1.4, bandwidth 0.05, hypercone 0.03), with the
light field resident on the device, on each kernel backend given (OpenCL on the first OpenCL
GPU, Warp on cuda:0; without a GPU the same code runs on the CPU devices, for checking):

1. the 2D slice kernels at each passband's tap count (``--narrow-taps``, ``--wide-taps``):
   the gather kernel (rows swept) and the tiled kernel over a sweep of layouts
   (:class:`gpulf.backends.tiles.TileConfig`), each with its tap multiply-adds per second
   and its fraction of the card's FP32 FMA peak; the best layout becomes the one used below;
2. the slice over kept tap counts: time, PSNR and max error against the exact view
   (float64 slice FFT), and the smallest count from which every larger one reaches 40 dB;
3. half-precision storage of the light field and half-precision taps at that count;
4. the full 4D spatial convolution by the tiled kernel at that count (PSNR on three views), with
   one, two and three output views per work-group (``vb``);

and on the GPU the exact slice by 2D FFTs on cupy (:mod:`gpulf.slice_fft`): the first view
(every view's spectra) and each further view. Baseline of every speed ratio: the full 4D
linear normalised filter by cuFFT (cupy, float32, light field resident: the three channels
and the weight, each an rfftn / multiply / irfftn of the zero-padded light field); for
context also one channel's bare circular rfftn * H * irfftn.

Prints markdown tables and writes ``bench/results/NAME-<machine>.{csv,json,md}``;
``--plot FILE.json`` draws the PNG (run where matplotlib is installed).

    python bench/gpu.py                                   # on the GPU machine
    python bench/gpu.py --quick --backends opencl,warp    # a small check on any machine
    python bench/gpu.py --plot bench/results/gpu-<machine>.json
"""

from __future__ import annotations

import json
import statistics
import sys
import time
import traceback
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import RunClock, machine, markdown, parser, save_png, timeit, write_results  # noqa: E402

from gpulf import backends, design, fir, metrics, progress, reference, simulate, slice_fft  # noqa: E402
from gpulf.backends import tiles  # noqa: E402
from gpulf.ops import Renderer  # noqa: E402

PASSBANDS = {
    "narrow": dict(kind="hyperfan", slope1=0.6, slope2=0.8, bw=0.03, hypercone_bw=0.03),
    "wide": dict(kind="hyperfan", slope1=0.0, slope2=1.4, bw=0.05, hypercone_bw=0.03),
}
#: Tiled layouts swept (columns x rows per work-group, per work-item, halo, quads per block).
LAYOUTS = [dict(tu=tu, tv=tv, q=q, r=r, hu=h, hv=h, qb=qb) for tu, tv, q, r, h, qb in [
    (40, 16, 5, 1, 16, 8), (40, 32, 5, 2, 16, 8), (56, 16, 7, 1, 16, 8), (24, 32, 3, 2, 16, 8),
    (80, 16, 5, 1, 16, 8), (56, 32, 7, 1, 16, 8), (40, 32, 5, 1, 16, 8), (56, 16, 7, 1, 16, 16),
    (80, 16, 5, 2, 16, 8), (96, 16, 3, 2, 16, 8), (80, 8, 5, 1, 16, 8), (56, 16, 7, 1, 12, 8),
    (84, 16, 7, 2, 12, 8), (80, 16, 5, 2, 16, 2),
]]
#: Warp compiles each layout with NVRTC: fewer of them.
WARP_LAYOUTS = 4
COUNTS = (500, 1000, 2000, 5000, 10000, 20000, 40000, 80000)
#: FP32 lanes per SM by compute capability (NVIDIA's tables): Hopper, Ada, GA10x 128; GA100, Volta 64.
LANES = {(9, 0): 128, (8, 9): 128, (8, 6): 128, (8, 7): 128, (8, 0): 64, (7, 0): 64, (7, 5): 64}


def scene_lf(views: int, size: int, tile: int) -> np.ndarray:
    """The demo scene's noisy light field at ``size`` pixels per view, tiled ``tile`` x ``tile``
    in (v, u) (a large view without rendering one)."""
    sc = simulate.demo_scene(geometry={"views": [views, views], "size": [size, size], "channels": 3})
    lf = simulate.render(sc).observed
    return np.ascontiguousarray(np.tile(lf, (1, 1, tile, tile, 1))) if tile > 1 else lf


def gpu_peak() -> dict:
    """FP32 FMA peak of GPU 0 from its own properties (SMs x FP32 lanes x boost clock)."""
    try:
        import cupy as cp

        p = cp.cuda.runtime.getDeviceProperties(0)
    except Exception:  # no cupy or no GPU: a CPU run reports no GPU peak
        return {}
    cc = (int(p["major"]), int(p["minor"]))
    lanes = LANES.get(cc, 128)
    sms, mhz = int(p["multiProcessorCount"]), p["clockRate"] / 1e3
    name = p["name"].decode() if isinstance(p["name"], bytes) else str(p["name"])
    return {"device": name, "sms": sms, "fp32_lanes_per_sm": lanes, "clock_mhz": mhz, "compute_capability": cc,
            "peak_fma_per_s": sms * lanes * mhz * 1e6,
            "source": "cupy device properties (multiProcessorCount, clockRate = max boost clock) x FP32 lanes/SM"}


class CupyLinear:
    """The baseline: full 4D linear (zero-padded) normalised filter by cuFFT, data resident."""

    def __init__(self, x: np.ndarray, kernel: np.ndarray):
        import cupy as cp

        self.cp = cp
        n = x.shape[:4]
        self.size = reference.linear_size(n, kernel.shape)
        o = tuple(k // 2 for k in kernel.shape)
        self.crop = tuple(slice(a, a + m) for a, m in zip(o, n))
        self.x = cp.asarray(x)
        self.K = cp.fft.rfftn(cp.asarray(kernel.astype(np.float32)), s=self.size, axes=(0, 1, 2, 3))

    def _filter(self, a):
        X = self.cp.fft.rfftn(a, s=self.size, axes=(0, 1, 2, 3))
        X *= self.K
        return self.cp.fft.irfftn(X, s=self.size, axes=(0, 1, 2, 3))[self.crop]

    def run(self):
        cp = self.cp
        w = self._filter(cp.ones(self.x.shape[:4], dtype=cp.float32))
        out = cp.stack([self._filter(self.x[..., c]) for c in range(self.x.shape[-1])], axis=-1)
        out /= w[..., None]
        return out


def cuda_time(fn, reps: int) -> dict:
    """Median of ``reps`` runs of ``fn`` timed by CUDA events, after one warm-up."""
    import cupy as cp

    fn()
    cp.cuda.Device().synchronize()
    ts = []
    for _ in range(reps):
        a, b = cp.cuda.Event(), cp.cuda.Event()
        a.record()
        fn()
        b.record()
        b.synchronize()
        ts.append(cp.cuda.get_elapsed_time(a, b) / 1e3)
    return {"median_s": statistics.median(ts), "min_s": min(ts), "max_s": max(ts), "reps": reps}


def baselines(lf: np.ndarray, kernels: dict, reps: int) -> dict:
    """cuFFT over the whole light field per passband, and one channel's bare circular pair."""
    import cupy as cp

    out = {}
    for name, kernel in kernels.items():
        try:
            b = CupyLinear(lf, kernel)
            out[name] = {"name": "cupy/cuFFT float32, linear normalised, 3 channels + weight", **cuda_time(b.run, reps)}
            del b
        except Exception as exc:  # out of device memory: record it, measure the rest
            out[name] = {"name": "cupy/cuFFT float32", "error": f"{type(exc).__name__}: {exc}", "median_s": float("nan")}
        cp.get_default_memory_pool().free_all_blocks()
    x = cp.asarray(lf[..., 0])
    H = cp.asarray(np.ones(lf.shape[:3] + (lf.shape[3] // 2 + 1,), dtype=np.float32))
    out["bare"] = {"name": "cupy/cuFFT float32, one channel, circular rfftn * H * irfftn",
                   **cuda_time(lambda: cp.fft.irfftn(cp.fft.rfftn(x, axes=(0, 1, 2, 3)) * H, s=lf.shape[:4],
                                                     axes=(0, 1, 2, 3)), reps)}
    del x, H
    cp.get_default_memory_pool().free_all_blocks()
    return out


def in_view(t: fir.Taps, view, grid) -> int:
    o = t.offsets
    return int(((o[:, 0] + view[0] >= 0) & (o[:, 0] + view[0] < grid[0])
                & (o[:, 1] + view[1] >= 0) & (o[:, 1] + view[1] < grid[1])).sum())


def bench_backend(name: str, lf: np.ndarray, sets: dict, exact: dict, base: dict, peak: dict, args, clock,
                  run_state: dict) -> dict:
    be = backends.get(name, "cuda" if name == "warp" and peak else None)
    nt, ns, nv, nu, nc = lf.shape
    c = ((nt - 1) // 2, (ns - 1) // 2)
    res = {"backend": name, "device": be.label, "sweep": [], "slice": [], "full": [], "precision": []}
    r = Renderer(lf, backend=be)
    rh = rt = None
    fma = peak.get("peak_fma_per_s")

    def row(kind, setname, taps, seconds, kernel_s=None, **extra):
        mads = in_view(taps, c, (nt, ns)) * nv * nu * nc
        d = {"kind": kind, "set": setname, "taps": len(taps), "median_s": seconds, "mad_per_s": mads / seconds,
             "speedup_vs_cufft": base[setname]["median_s"] / seconds if base else None, **extra}
        if kernel_s:
            d["kernel_s"], d["kernel_mad_per_s"] = kernel_s, mads / kernel_s
        if fma:
            d["fraction_of_fp32_peak"] = d["mad_per_s"] / fma
            if kernel_s:
                d["kernel_fraction_of_fp32_peak"] = d["kernel_mad_per_s"] / fma
        return d

    def timed(fn):
        """Wall time of a render (median) and, for the tiled kernels, the kernel's own device
        time (median over the launches; None for the gather kernels)."""
        be.profile, be.kernel_seconds = True, []
        try:
            tm = timeit(fn, reps=args.reps)
        finally:
            be.profile = False
        return tm, (statistics.median(be.kernel_seconds) if be.kernel_seconds else None)

    layouts = (LAYOUTS if name != "warp" else LAYOUTS[:WARP_LAYOUTS]) if not args.quick else LAYOUTS[:2]
    layouts = layouts[: args.layouts or None]
    best = {}
    for setname, (pb, all_taps, count) in sets.items():
        t = all_taps.keep(count=min(count, len(all_taps)))
        be.tiled = False
        for rows in ((4, 8) if not args.quick else (8,)):
            be.rows = rows
            tm = timeit(lambda: r.render_slice(t, c, method="spatial"), reps=args.reps)
            res["sweep"].append(row("sweep", setname, t, tm["median_s"], kernel=f"gather, rows {rows}"))
        be.tiled = True
        for lay in layouts:
            be.tile = tiles.TileConfig(**lay)
            try:
                tm, ks = timed(lambda: r.render_slice(t, c, method="spatial"))
            except Exception as exc:  # one failing layout must not end the run
                res["sweep"].append({"kind": "sweep", "set": setname, "kernel": f"tiled {lay}", "error": str(exc)})
                continue
            fill = tiles.pack(t.offsets, t.weights, be.tile).fill
            res["sweep"].append(row("sweep", setname, t, tm["median_s"], ks, kernel=f"tiled {lay}", fill=fill,
                                    layout=lay))
        ok = [s for s in res["sweep"] if s["set"] == setname and "layout" in s]
        best[setname] = min(ok, key=lambda s: s["median_s"])["layout"]
        clock.log(f"{name} {setname}: best layout {best[setname]}")
    # one layout for both passbands: the best summed time
    tot = {}
    for s in res["sweep"]:
        if "layout" in s:
            tot.setdefault(json.dumps(s["layout"], sort_keys=True), []).append(s["median_s"])
    layout = json.loads(min((k for k, v in tot.items() if len(v) == len(sets)), key=lambda k: sum(tot[k])))
    be.tile, be.tiled = tiles.TileConfig(**layout), True
    res["layout"] = layout
    for setname, (pb, all_taps, count) in sets.items():
        ex = exact[setname]
        counts = [k for k in (args.counts or COUNTS) if k <= len(all_taps)] if not args.quick else [count // 4, count,
                                                                                                     count * 4]
        for k in counts:
            t = all_taps.keep(count=k)
            img = r.render_slice(t, c, method="spatial", clamp=False)
            tm, ks = timed(lambda: r.render_slice(t, c, method="spatial"))
            res["slice"].append(row("slice", setname, t, tm["median_s"], ks, psnr_exact=metrics.psnr(img, ex),
                                    max_err=float(np.abs(img - ex).max())))
        keep40 = keep_for([s for s in res["slice"] if s["set"] == setname], 40.0)
        res.setdefault("keep40", {})[setname] = keep40["taps"] if keep40 else None
        n40 = keep40["taps"] if keep40 else count
        t = all_taps.keep(count=n40)
        # reduced precision at that count: half storage, half taps
        if rh is None:
            rh = Renderer(lf, backend=be, storage="half")
            rt = Renderer(lf, backend=be, taps_precision="float16")
        for label, rr, tt in (("float32 storage, float32 taps", r, t), ("half storage", rh, t), ("half taps", rt, t)):
            img = rr.render_slice(tt, c, method="spatial", clamp=False)
            tm = timeit(lambda: rr.render_slice(tt, c, method="spatial"), reps=args.reps)
            res["precision"].append(row("precision", setname, tt, tm["median_s"], variant=label,
                                        psnr_exact=metrics.psnr(img, ex)))
        # the full 4D output, one and several output views per work-group (vb: each staged
        # source tile serves vb adjacent output views)
        views = [(0, 0), c, (nt - 1, ns // 3)]
        for vb in (1, 2, 3):
            be.tile = tiles.TileConfig(**{**layout, "vb": vb})
            try:
                y = r.convolve(t, clamp=False)
                tm = timeit(lambda: r.convolve(t), reps=max(1, args.reps // 3), warmup=0)
            except Exception as exc:  # a layout the device cannot hold must not end the run
                res["full"].append({"kind": "full", "set": setname, "vb": vb, "error": str(exc)})
                continue
            full = {"kind": "full", "set": setname, "vb": vb, "taps": len(t), "median_s": tm["median_s"],
                    "speedup_vs_cufft": base[setname]["median_s"] / tm["median_s"] if base else None,
                    "psnr_exact_views": {str(v): metrics.psnr(y[v], exact_views[setname][v]) for v in views
                                         if v in exact_views[setname]}}
            res["full"].append(full)
            del y
        be.tile = tiles.TileConfig(**layout)
        clock.log(f"{name} {setname}: slice, precision and full done")
        dump(args, {**run_state, "kernels": [*run_state.get("kernels", []), {**res, "partial": True}]})
    return res


def keep_for(rows: list[dict], psnr: float) -> dict | None:
    """The row of the smallest tap count from which every larger count reaches ``psnr``."""
    best = None
    for r in sorted(rows, key=lambda r: -r["taps"]):
        if r["psnr_exact"] < psnr:
            break
        best = r
    return best


exact_views: dict = {}


def dump(args, res: dict) -> None:
    """What has been measured so far, in case the run is cut short."""
    out = Path(args.out or Path(__file__).resolve().parent / "results")
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{args.name}-partial.json").write_text(json.dumps(res, indent=1, default=str))


def run(args) -> None:
    progress.set_quiet(True)
    clock = RunClock()
    res: dict = {"machine": machine(), "args": vars(args)}
    views, size, tile = (9, 32, 2) if args.quick else (args.views, args.scene_size, args.size // args.scene_size)
    lf = scene_lf(views, size, tile)
    nt, ns, nv, nu, nc = lf.shape
    c = ((nt - 1) // 2, (ns - 1) // 2)
    clock.log(f"light field {lf.shape}")
    peak = gpu_peak()
    res["peak"] = peak
    on_gpu = bool(peak)
    sets, kernels = {}, {}
    counts = {"narrow": args.narrow_taps, "wide": args.wide_taps}
    for name, spec in PASSBANDS.items():
        spec = dict(spec)
        pb = design.passband(spec.pop("kind"), **spec)
        K = fir.kernel_support(pb, (nt, ns))
        kernel, _ = fir.design_kernel(pb, K, dtype=np.float64)
        all_taps = fir.Taps.from_kernel(kernel, tuple(k // 2 for k in K))
        sets[name] = (pb, all_taps, counts[name] if not args.quick else max(50, counts[name] // 20))
        kernels[name] = kernel
    res["setup"] = {"shape": list(lf.shape), "passbands": PASSBANDS, "taps": {k: len(v[1]) for k, v in sets.items()}}
    # the exact views (float64 slice FFT: the frequency method's filter)
    eng = "cupy" if on_gpu else "scipy"
    exact = {}
    for name, (pb, _, _) in sets.items():
        fast = slice_fft.SliceFFT(lf, engine=eng, precision="double")
        exact_views[name] = {v: fast.render(pb, v, clamp=False) for v in [(0, 0), c, (nt - 1, ns // 3)]}
        exact[name] = exact_views[name][c]
        fast.release()
        del fast
    clock.log("exact views done")
    res["baseline"] = baselines(lf, kernels, args.reps) if on_gpu else {}
    if not on_gpu:  # a CPU check: the SciPy linear filter over the whole light field
        for name, (pb, _, _) in sets.items():
            res["baseline"][name] = {"name": "scipy.fft linear normalised (all threads)",
                                     **timeit(lambda: reference.filter_fft(lf, pb(fir.kernel_support(pb, (nt, ns))),
                                                                           linear=True, workers=-1), reps=1)}
    clock.log("baselines done")
    dump(args, res)
    # the exact slice by 2D FFTs on the engine
    res["slice_fft"] = []
    for name, (pb, _, _) in sets.items():
        # once per process, as for the baseline: the engine's element-wise kernels compile and
        # its FFT plans are made on their first use (five camera rows: the transforms' shapes
        # and full batches of the whole light field)
        slice_fft.SliceFFT(lf[:5], engine=eng).render(pb, (2, c[1]))
        fast = slice_fft.SliceFFT(lf, engine=eng)
        fast.upload()  # the light field resident, as for cuFFT
        t0 = time.perf_counter()
        img = fast.render(pb, c, clamp=False)  # its kernel designed above, as the baseline's
        first = time.perf_counter() - t0
        further = []
        for v in [(c[0], c[1] + 1), (c[0] + 1, c[1]), (c[0] + 1, c[1] + 1), (c[0], c[1] - 1), (c[0] - 1, c[1])]:
            t0 = time.perf_counter()
            fast.render(pb, v)
            further.append(time.perf_counter() - t0)
        fast.release()
        fir.forget_designs()  # the same first view with the passband's support and kernel designed in it
        fast = slice_fft.SliceFFT(lf, engine=eng)
        fast.upload()
        t0 = time.perf_counter()
        fast.render(pb, c, clamp=False)
        first_design = time.perf_counter() - t0
        b = res["baseline"][name]["median_s"]
        res["slice_fft"].append({"set": name, "engine": eng, "first_s": first, "further_s": statistics.median(further),
                                 "first_with_design_s": first_design,
                                 "first_over_cufft": first / b, "further_over_cufft": statistics.median(further) / b,
                                 "max_err_vs_float64": float(np.abs(img - exact[name]).max())})
        fast.release()
        del fast
    clock.log("slice fft done")
    dump(args, res)
    done: list = []
    for name in [b for b in args.backends.split(",") if b not in ("", "none")]:  # none: the FFT rows only
        try:
            # what is done so far is dumped with the run's other rows as each passband ends
            done.append(bench_backend(name, lf, sets, exact, res["baseline"], peak, args, clock,
                                      {**res, "kernels": done}))
        except Exception as exc:
            traceback.print_exc()
            done.append({"backend": name, "error": f"{type(exc).__name__}: {exc}"})
        clock.log(f"{name} done")
    res["kernels"] = done
    res["clock"] = clock.summary()
    text = summarise(res)
    print(text)
    rows = [{"backend": b["backend"], **row} for b in res["kernels"] if "error" not in b
            for kind in ("sweep", "slice", "precision", "full") for row in b[kind]]
    stem = write_results(args.name, rows, res, text, args.out)
    print(f"wrote {stem}.json/.csv/.md", flush=True)


def summarise(res: dict) -> str:
    lines = [f"light field {res['setup']['shape']}; taps in the support: {res['setup']['taps']}"]
    for k, b in res["baseline"].items():
        lines.append(f"baseline {k}: {b['name']}: median {b['median_s'] * 1e3:.2f} ms")
    if res.get("peak"):
        p = res["peak"]
        lines.append(f"FP32 peak: {p['sms']} SMs x {p['fp32_lanes_per_sm']} lanes x {p['clock_mhz']:.0f} MHz = "
                     f"{p['peak_fma_per_s'] / 1e12:.1f} T FMA/s ({p['device']})")
    lines.append("\nexact slice by 2D FFTs:\n")
    lines.append(markdown(res["slice_fft"], ["set", "engine", "first_s", "first_with_design_s", "further_s", "first_over_cufft",
                                             "further_over_cufft", "max_err_vs_float64"],
                          {"first_s": ".4f", "first_with_design_s": ".4f", "further_s": ".4f", "first_over_cufft": ".3f", "further_over_cufft": ".4f",
                           "max_err_vs_float64": ".1e"}))
    f3 = {"median_s": ".5f", "mad_per_s": ".3g", "fraction_of_fp32_peak": ".3f", "speedup_vs_cufft": ".2f",
          "psnr_exact": ".1f", "max_err": ".1e", "fill": ".2f", "kernel_s": ".5f", "kernel_fraction_of_fp32_peak": ".3f"}
    for b in res["kernels"]:
        if "error" in b:
            lines.append(f"\n{b['backend']}: failed: {b['error']}")
            continue
        lines.append(f"\n### {b['backend']} on {b['device']}\n\nkernel sweep (one slice):\n")
        lines.append(markdown(b["sweep"], ["set", "kernel", "taps", "median_s", "mad_per_s", "fraction_of_fp32_peak",
                                           "kernel_s", "kernel_fraction_of_fp32_peak", "fill", "speedup_vs_cufft"], f3))
        lines.append(f"\nslice by the tiled kernel, layout {b['layout']}:\n")
        lines.append(markdown(b["slice"], ["set", "taps", "median_s", "psnr_exact", "max_err", "mad_per_s",
                                           "fraction_of_fp32_peak", "kernel_s", "kernel_fraction_of_fp32_peak",
                                           "speedup_vs_cufft"], f3))
        lines.append(f"\ntap counts from which every larger count keeps >= 40 dB: {b.get('keep40')}\n")
        lines.append(markdown(b["precision"], ["set", "variant", "taps", "median_s", "psnr_exact", "speedup_vs_cufft"],
                              f3))
        lines.append("\nfull 4D by the tiled kernel:\n")
        lines.append(markdown(b["full"], ["set", "vb", "taps", "median_s", "speedup_vs_cufft", "psnr_exact_views",
                                          "error"],
                              {"median_s": ".3f", "speedup_vs_cufft": ".3f"}))
    return "\n".join(lines)


def plot(path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = json.loads(Path(path).read_text())
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for b in res["kernels"]:
        if "error" in b:
            continue
        for setname in PASSBANDS:
            s = [r for r in b["slice"] if r["set"] == setname]
            axes[0].loglog([r["median_s"] for r in s], [10 ** (-r["psnr_exact"] / 20) for r in s], "o-",
                           label=f"{b['backend']} slice, {setname}")
    for setname, base in res["baseline"].items():
        if setname in PASSBANDS:
            axes[0].axvline(base["median_s"], ls="--", color="k" if setname == "wide" else "grey",
                            label=f"cuFFT whole light field ({setname})")
    for r in res["slice_fft"]:
        axes[0].plot([r["further_s"]], [1e-7], "s", label=f"exact slice FFT, further view ({r['set']})")
    axes[0].set_xlabel("time per 2D slice (s)")
    axes[0].set_ylabel("RMS error vs exact (10^(-PSNR/20))")
    axes[0].legend(fontsize=7)
    axes[0].set_title("accuracy vs time, one view")
    for b in res["kernels"]:
        if "error" in b:
            continue
        sw = [r for r in b["sweep"] if "median_s" in r]
        axes[1].bar([f"{b['backend'][:2]} {r['set'][:1]} {i}" for i, r in enumerate(sw)],
                    [r.get("fraction_of_fp32_peak", 0) for r in sw])
    axes[1].set_ylabel("fraction of FP32 FMA peak")
    axes[1].tick_params(axis="x", labelrotation=90, labelsize=6)
    axes[1].set_title(res["machine"].get("gpu") or res["machine"]["cpu"])
    fig.tight_layout()
    print(f"wrote {save_png(fig, path)}")


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--backends", default="opencl,warp", help="comma-separated kernel backends (default opencl,warp; none: the cuFFT and slice-FFT rows only)")
    ap.add_argument("--views", type=int, default=17, help="views per side (default 17)")
    ap.add_argument("--size", type=int, default=1024, help="pixels per side of a view (default 1024)")
    ap.add_argument("--scene-size", type=int, default=128, help="rendered view size, tiled up to --size (default 128)")
    ap.add_argument("--narrow-taps", type=int, default=2000, help="taps of the narrow hyperfan's sweep (default 2000)")
    ap.add_argument("--wide-taps", type=int, default=40000, help="taps of the wide hyperfan's sweep (default 40000)")
    ap.add_argument("--reps", type=int, default=5, help="timed repetitions (median reported)")
    ap.add_argument("--layouts", type=int, default=0, help="sweep only the first N tiled layouts (default all)")
    ap.add_argument("--counts", type=lambda t: [int(x) for x in t.split(",")], default=None,
                    help="comma-separated tap counts of the slice sweep (default 500 .. 80000)")
    ap.add_argument("--quick", action="store_true", help="9x9x64x64x3, two layouts: a check, not a benchmark")
    ap.add_argument("--name", default="gpu", help="result file name (default gpu)")
    ap.add_argument("--out", default=None, help="result folder (default bench/results)")
    ap.add_argument("--plot", metavar="JSON", help="only draw the PNG of a results file")
    args = ap.parse_args()
    if args.plot:
        plot(args.plot)
    else:
        run(args)


if __name__ == "__main__":
    main()
