"""Methods, backends and peers against light-field size: time, peak memory, agreement.

For the demo scene (three textured planes, an occluder, Gaussian noise sigma 0.2) rendered at
light-field sizes from 9x9x128x128x3 to 17x17x1024x1024x3 and the hyperfan of
``bench/memory.py`` (slopes 0 to 2, bw 0.035), each method runs in its own subprocess:

- ``frequency``: the numpy/SciPy FFT reference, ``reference.filter_fft(lf, pb(K), linear=True)``
  float32 on all threads (the baseline of the ratios);
- ``hybrid``: ``gpulf.hybrid.filter`` (overlap-save over (v, u) blocks, block planned for
  ``--hybrid-limit``);
- ``spatial-slice`` / ``spatial-full``: ``gpulf.render_slice`` (centre view) and
  ``gpulf.convolve`` with the largest ``--fraction`` of the canonical kernel's taps, on each
  backend and device (numpy, OpenCL on PoCL, Warp CPU), one call as a user makes it (input
  prepared and uploaded inside the call);
- ``oaconvolve``: the peer ``scipy.signal.oaconvolve`` (4D, ``mode="same"``) of each channel
  and of the weight of ones with the same kernel, then divided (the normalised filter).

Each child loads the light field (``.npy`` written by this parent), resets its peak resident
set (``/proc/self/clear_refs``: a child's ``ru_maxrss`` starts from its parent's resident set,
so it cannot be used here), and reports its resident set before the method and its peak
(``VmHWM``) after: the method's peak memory is the difference (as in ``bench/memory.py``). A method is skipped, with the reason, when ``gpulf.plan`` (or, for
oaconvolve, 3x the frequency method's footprint, as measured) says it needs more than ``--max-memory``, or when
its time, estimated from the same method at the largest smaller size measured (scaled by the
planner's operation counts; at the first size, the full output from the slice's time times the
views), exceeds ``--max-seconds``. A frequency-method run over the memory limit is not
attempted where ``bench/memory.py``'s results on this machine hold the same size and support:
that row is reused, marked as such (at 17x17x512x512x3 the current frequency method needs
7.6 GiB and runs; memory.py's 13.6 GiB row predates the tighter FFT size). Ratios are to the
frequency method measured in this run at the same size, else to the hybrid (which equals it to
round-off), never to a reused row.

Agreement: each child saves its output's centre view; the parent reports max abs difference
and PSNR against the size's reference method, and PSNR against the clean scene.

Peer: the MATLAB Light Field Toolbox under GNU Octave (when ``octave`` is installed and
``GPULF_TOOLBOX`` points at a toolbox checkout; skipped with a message otherwise):
``LFBuild4DFreqHyperfan`` + ``LFFilt4DFFT`` (circular, single precision, its defaults) on the
same light field (one channel), timed inside Octave (tic/toc, design and filter separately),
against gpulf's same operation (``design.hyperfan`` + ``reference.filter_fft`` circular,
single), with the outputs' max abs difference. ``bench/octave/ifftn.m`` (placed first on the
path) stands in for MATLAB's ``ifftn(X, 'symmetric')``.

Writes ``bench/results/backends-<machine>.{csv,json,md,png}``.

    python bench/backends.py                  # the full run (load permitting; ~30 min)
    python bench/backends.py --quick          # small sizes, seconds
    GPULF_TOOLBOX=/tmp/lftoolbox python bench/backends.py --peer-only
    python bench/backends.py --plot bench/results/backends-<machine>.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

from _common import (RESULTS, RunClock, _rss, _status, machine, markdown, parser, reset_peak,  # noqa: E402
                     save_png, slug, write_results)

import gpulf  # noqa: E402
from gpulf import design, fir, metrics, planner, progress, reference, simulate  # noqa: E402
from gpulf.backends.base import view_chunks  # noqa: E402

PASSBAND = {"kind": "hyperfan", "slope1": 0.0, "slope2": 2.0, "bw": 0.035}
SIZES = ("9x9x128x128x3", "17x17x128x128x3", "17x17x256x256x3", "17x17x512x512x3", "17x17x1024x1024x3")
QUICK_SIZES = ("5x5x32x32x3", "5x5x64x64x3")
PEER_SIZES = ("17x17x128x128x1", "17x17x300x300x1")
BACKENDS = ("opencl", "warp", "numpy")
#: oaconvolve's peak over the frequency method's estimate, measured on the 2-core machine (3.0 at
#: 17x17x128x128x3, 2.7 at 17x17x256x256x3): the memory skip of oaconvolve uses it.
OACONVOLVE_OVER_FREQUENCY = 3.0


def parse_shape(s: str) -> tuple[int, ...]:
    return tuple(int(x) for x in s.lower().split("x"))


def sname(shape) -> str:
    return "x".join(map(str, shape))


def fmt_bytes(n) -> str:
    return "-" if n is None else planner.format_bytes(n)


# ------------------------------------------------------------------------------------------
# child: one method on one light field
# ------------------------------------------------------------------------------------------


def oaconvolve_filter(lf: np.ndarray, kernel: np.ndarray, min_weight: float = 10 * np.finfo(np.float32).eps):
    """The normalised filter by ``scipy.signal.oaconvolve``: each channel and the weight of ones."""
    from scipy.signal import oaconvolve

    w = oaconvolve(np.ones(lf.shape[:4], lf.dtype), kernel, mode="same")
    out = np.empty(lf.shape, lf.dtype)
    for c in range(lf.shape[-1]):
        out[..., c] = oaconvolve(lf[..., c], kernel, mode="same")
    bad = ~(w > min_weight)
    out /= np.where(bad, 1, w)[..., None]
    out[bad] = 0
    return out


def child(args) -> None:
    progress.set_quiet(True)
    spec = json.loads(args.child)
    lf = np.load(spec["input"])
    pb = design.Passband.from_dict(PASSBAND)
    K = tuple(spec["support"])
    method, backend = spec["method"], spec.get("backend")
    taps = fir.Taps.load(spec["taps"]) if spec.get("taps") else None
    kernel = np.load(spec["kernel"]) if spec.get("kernel") else None
    H = pb(K) if method == "frequency" else None
    workers = os.cpu_count()
    nt, ns = lf.shape[:2]
    ct = ((nt - 1) // 2, (ns - 1) // 2)

    def call():
        if method == "frequency":
            return reference.filter_fft(lf, H, linear=True, workers=workers)
        if method == "hybrid":
            out = spec.get("hybrid_out")
            if out:
                Path(out).unlink(missing_ok=True)
            return gpulf.hybrid.filter(lf, pb, memory_limit=spec["hybrid_limit"], support=K, out=out)
        if method == "spatial-slice":
            return gpulf.render_slice(lf, taps, backend=backend)
        if method == "spatial-full":
            return gpulf.convolve(lf, taps, backend=backend)
        if method == "oaconvolve":
            return np.clip(oaconvolve_filter(lf, kernel), 0, 1)
        raise SystemExit(f"unknown method {method}")

    was_reset = reset_peak()
    rss0, max0 = _rss(), _status("VmHWM")
    ts = []
    t = time.perf_counter()
    y = call()
    ts.append(time.perf_counter() - t)
    max1 = _status("VmHWM")
    view = y if method == "spatial-slice" else y[ct]
    np.save(spec["view_out"], np.asarray(view, np.float32))
    del y
    if ts[0] < spec["repeat_below_s"]:
        for _ in range(spec["reps"]):
            t = time.perf_counter()
            call()
            ts.append(time.perf_counter() - t)
    timed = ts[1:] if len(ts) > 1 else ts
    print(json.dumps({"rss_before": rss0, "maxrss_before": max0, "maxrss_after": max1, "peak_reset": was_reset,
                      "first_s": ts[0],
                      "median_s": statistics.median(timed), "min_s": min(timed), "max_s": max(timed),
                      "reps": len(timed), "first_call_included": len(ts) == 1}))


def run_child(spec: dict, timeout: float) -> dict:
    """One method in a fresh interpreter (killed past ``timeout`` s); its report."""
    cmd = [sys.executable, __file__, "--child", json.dumps(spec)]
    env = {**os.environ, "GPULF_QUIET": "1"}
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        p = subprocess.Popen(cmd, stdout=out, stderr=err, env=env)
        t0 = time.perf_counter()
        while True:
            pid, status, ru = os.wait4(p.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() - t0 > timeout:
                p.kill()
                pid, status, ru = os.wait4(p.pid, 0)
                raise TimeoutError(f"killed after {timeout:.0f} s")
            time.sleep(0.05)
        p.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        so, se = out.read(), err.read()
    if p.returncode != 0:
        raise RuntimeError(f"exit {p.returncode}: {se[-2000:]}")
    return json.loads(so.strip().splitlines()[-1])


# ------------------------------------------------------------------------------------------
# parent: sizes x methods
# ------------------------------------------------------------------------------------------


def make_scene(shape, folder: Path, max_render: int, keep: set) -> tuple[Path, np.ndarray, np.ndarray, str]:
    """The demo scene at ``shape`` as ``.npy`` (noisy), and its clean and noisy centre views.

    Views larger than ``max_render`` pixels per side are the scene rendered at ``max_render``
    tiled in (v, u) (rendering 17x17x1024x1024x3 directly peaks near 21 GB); the rendered base
    is kept for later sizes when ``keep`` names its shape."""
    nt, ns, nv, nu, nc = shape
    path = folder / f"lf-{sname(shape)}.npy"
    if nv <= max_render and nu <= max_render:
        r = simulate.render(simulate.demo_scene(geometry={"views": [nt, ns], "size": [nv, nu], "channels": nc}))
        np.save(path, r.observed)
        centre = ((nt - 1) // 2, (ns - 1) // 2)
        clean, noisy = r.clean[centre].copy(), r.observed[centre].copy()
        np.save(folder / f"clean-{sname(shape)}.npy", clean)
        del r
        return path, clean, noisy, "rendered"
    if nv % max_render or nu % max_render:
        raise ValueError(f"{sname(shape)}: views larger than --max-render {max_render} must be a multiple of it")
    base = (nt, ns, max_render, max_render, nc)
    bpath = folder / f"lf-{sname(base)}.npy"
    if not bpath.exists():
        make_scene(base, folder, max_render, keep)
    reps = (1, 1, nv // max_render, nu // max_render, 1)
    big = np.tile(np.load(bpath), reps)
    np.save(path, big)
    centre = ((nt - 1) // 2, (ns - 1) // 2)
    noisy = big[centre].copy()
    del big
    clean = np.tile(np.load(folder / f"clean-{sname(base)}.npy"), reps[2:])
    if sname(base) not in keep:
        bpath.unlink(missing_ok=True)
    return path, clean, noisy, f"the {sname(base)} scene tiled {reps[2]}x{reps[3]} in (v, u)"


def reused_rows(mach: dict, K, shape) -> dict | None:
    """The frequency row of ``bench/memory.py``'s results on this machine for ``shape``, if any."""
    p = RESULTS / f"memory-{slug(mach)}.json"
    if not p.exists():
        return None
    d = json.loads(p.read_text())
    if d.get("meta", {}).get("passband") != PASSBAND:
        return None
    for r in d.get("rows", []):
        if r["method"] == "frequency" and r["shape"] == sname(shape) and r["support"] == sname(K):
            return {**r, "date": d["meta"].get("date"), "file": str(p.relative_to(HERE.parent))}
    return None


def add_run_estimate(row: dict, shape, K) -> None:
    """``estimate_run_bytes``: what the child measures. For the spatial methods, the planner's
    checks and run phases (the child loads taps designed by the parent, so the design phase,
    192 bytes per support sample, which ``gpulf.plan`` includes, is not part of it, as in
    ``bench/memory.py``); else the plan's estimate."""
    if row["method"].startswith("spatial"):
        output = row["method"].split("-")[1]
        nt, ns, nv, nu, nc = shape
        chunks = view_chunks(0, 1 if output == "slice" else nt * ns, nv * nu, row["taps"] * (nc + 1), channels=nc)
        sp = planner.spatial_footprint(shape, K, row["taps"], output=output,
                                       views_per_chunk=max(b - a for a, b in chunks))
        row["estimate_run_bytes"] = max(sp["phases"]["checks"], sp["phases"]["run"])
    elif row["method"] == "oaconvolve":
        row["estimate_bytes"] = row["estimate_run_bytes"] = int(
            OACONVOLVE_OVER_FREQUENCY * planner.frequency_footprint(shape, K)["host"])
    else:
        row["estimate_run_bytes"] = row["estimate_bytes"]


def methods_for(backends: list[str]) -> list[tuple[str, str | None]]:
    out = [("frequency", None), ("hybrid", None), ("oaconvolve", None)]
    out += [("spatial-slice", b) for b in backends]
    out += [("spatial-full", b) for b in backends]
    return out


def run_sizes(args, mach, res, log) -> list[dict]:
    pb = design.Passband.from_dict(PASSBAND)
    folder = Path(tempfile.mkdtemp(prefix="gpulf-bench-backends-", dir=args.work_dir))
    rows: list[dict] = []
    last: dict = {}  # (method, backend) -> (flops, seconds, size) at the largest smaller size measured
    if args.merge:  # time estimates from the earlier run's sizes, as if it were one run
        prev = json.loads(Path(args.merge).read_text())
        mine = set(args.sizes)
        for r in sorted((r for r in prev["rows"] if r.get("status") == "ran" and r["shape"] not in mine),
                        key=lambda r: r["plan_flops"]):
            last[(r["method"], None if r["backend"] == "scipy" else r["backend"])] = (r["plan_flops"], r["median_s"],
                                                                                    r["shape"] + " (earlier run)")
    avail0 = planner.available_memory() or 0
    max_mem = planner.parse_bytes(args.max_memory)
    try:
        for sz in args.sizes:
            shape = parse_shape(sz)
            nt, ns = shape[:2]
            K = fir.kernel_support(pb, (nt, ns))
            t0 = time.perf_counter()
            later = {sname((*parse_shape(x)[:2], args.max_render, args.max_render, parse_shape(x)[4]))
                     for x in args.sizes[args.sizes.index(sz) + 1:] if parse_shape(x)[2] > args.max_render}
            lf_path, clean, noisy, how = make_scene(shape, folder, args.max_render, later)
            log(f"{sz}: scene ({how}) in {time.perf_counter() - t0:.0f} s, support {K}")
            canon = fir.design(pb, support=K)
            taps = canon.keep(fraction=args.fraction)
            taps_path = folder / f"taps-{sz}.npz"
            taps.save(taps_path)
            kernel, _ = fir.design_kernel(pb, K, dtype=np.float32)
            kernel_path = folder / f"kernel-{sz}.npy"
            np.save(kernel_path, kernel)
            del canon, kernel
            avail = min(avail0, planner.available_memory() or avail0)
            limit = min(max_mem, int(0.8 * avail))
            pl = {o: gpulf.plan(shape, pb, output=o, memory_limit=limit, taps=len(taps), support=K)
                  for o in ("slice", "full")}
            views = {}
            size_times = {}  # (method, backend) -> median s at this size
            size_rows = []
            for method, backend in methods_for(args.backends):
                if method not in args.methods:
                    continue
                est = pl["slice" if method != "spatial-full" else "full"][
                    "frequency" if method == "oaconvolve" else "spatial" if method.startswith("spatial") else method]
                row = {"shape": sz, "method": method, "backend": backend or "scipy", "support": sname(K),
                       "taps": len(taps) if method.startswith("spatial") else None,
                       "estimate_bytes": est.memory, "plan_flops": est.flops}
                hybrid_out = None
                if method == "hybrid":
                    hl = planner.parse_bytes(args.hybrid_limit)
                    blk = planner.best_block(shape, K, hl)
                    if blk is None:  # the output alone exceeds the limit: stream it to a .npy memmap
                        hybrid_out = str(folder / "hybrid-out.npy")
                        blk = planner.best_block(shape, K, hl, output_in_memory=False)
                    row["params"] = (f"block {blk}, limit {args.hybrid_limit}"
                                     + (", output to a .npy memmap" if hybrid_out else ""))
                    if blk is not None:
                        row["estimate_bytes"] = planner.hybrid_footprint(shape, K, blk,
                                                                         output_in_memory=hybrid_out is None)["host"]
                add_run_estimate(row, shape, K)
                size_rows.append(row)
                key = (method, backend)
                reuse = reused_rows(mach, K, shape) if (method == "frequency" and args.reuse) else None
                if method == "frequency" and reuse and row["estimate_bytes"] > limit:
                    row.update({"status": "reused", "median_s": reuse["seconds"], "min_s": None, "max_s": None,
                                "reps": 1, "measured_bytes": reuse["measured_bytes"],
                                "note": f"from {reuse['file']} ({reuse['date']}), not this run: "
                                        f"estimate {fmt_bytes(row['estimate_bytes'])} > limit {fmt_bytes(limit)}"})
                    log(f"  {method}: reused from memory.py ({reuse['seconds']:.1f} s, {fmt_bytes(reuse['measured_bytes'])})")
                    continue
                if row["estimate_bytes"] > limit:
                    row.update({"status": "skipped", "note": f"memory: estimate {fmt_bytes(row['estimate_bytes'])} "
                                                              f"> limit {fmt_bytes(limit)}"})
                    log(f"  {method} {backend or ''}: skipped ({row['note']})")
                    continue
                if key in last:
                    f0, s0, at = last[key]
                    guess = s0 * est.flops / f0
                    basis = f"{s0:.1f} s at {at} x operation ratio {est.flops / f0:.1f}"
                elif method == "spatial-full" and ("spatial-slice", backend) in size_times:
                    s0 = size_times[("spatial-slice", backend)]
                    guess, basis = s0 * nt * ns, f"the slice's {s0:.2f} s x {nt * ns} views"
                else:
                    guess, basis = None, "no smaller size measured"
                row["estimate_s"] = guess
                if guess is not None and guess > args.max_seconds:
                    row.update({"status": "skipped", "note": f"time: estimated {guess:.0f} s ({basis}) "
                                                              f"> --max-seconds {args.max_seconds:.0f}"})
                    log(f"  {method} {backend or ''}: skipped ({row['note']})")
                    continue
                spec = {"input": str(lf_path), "support": list(K), "method": method, "backend": backend,
                        "taps": str(taps_path) if method.startswith("spatial") else None,
                        "kernel": str(kernel_path) if method == "oaconvolve" else None,
                        "hybrid_limit": args.hybrid_limit, "hybrid_out": hybrid_out, "reps": args.reps,
                        "repeat_below_s": args.repeat_below, "view_out": str(folder / f"view-{method}-{backend}.npy")}
                try:
                    r = run_child(spec, timeout=max(3 * args.max_seconds, 60) * (args.reps + 1))
                except Exception as exc:  # noqa: BLE001 - one failing method must not end the run
                    row.update({"status": "failed", "note": f"{type(exc).__name__}: {str(exc)[:300]}"})
                    log(f"  {method} {backend or ''}: FAILED {row['note']}")
                    continue
                measured = r["maxrss_after"] - r["rss_before"]
                row.update({"status": "ran", "load_1min": os.getloadavg()[0],
                            "median_s": r["median_s"], "min_s": r["min_s"], "max_s": r["max_s"],
                            "reps": r["reps"], "first_s": r["first_s"], "measured_bytes": measured,
                            "child_peak_bytes": r["maxrss_after"],
                            "note": "; ".join(n for n in (
                                "one run (the first call)" if r["first_call_included"] else "",
                                "" if r["peak_reset"] else "peak not reset (no /proc/self/clear_refs): an upper bound",
                                "" if r["maxrss_after"] > r["maxrss_before"] else "the peak was before the method: "
                                                                                  "an upper bound") if n)})
                views[key] = np.load(spec["view_out"])
                last[key] = (est.flops, r["median_s"], sz)
                size_times[key] = r["median_s"]
                log(f"  {method} {backend or ''}: {r['median_s']:.3f} s (min {r['min_s']:.3f}, max {r['max_s']:.3f}, "
                    f"{r['reps']} runs), peak {fmt_bytes(measured)} (estimate {fmt_bytes(row['estimate_run_bytes'])})")
            # agreement and ratios within this size
            ref_key = ("frequency", None) if ("frequency", None) in views else ("hybrid", None)
            ref_view = views.get(ref_key)
            base = next((r for r in size_rows if (r["method"], None) == ref_key and r.get("status") == "ran"), None)
            for r in size_rows:
                r["baseline"] = f"{ref_key[0]} (this run)" if base else None
                key = (r["method"], None if r["backend"] == "scipy" else r["backend"])
                if r.get("status") == "ran":
                    if base:
                        r["time_vs_baseline"] = r["median_s"] / base["median_s"]
                        r["speedup_vs_baseline"] = base["median_s"] / r["median_s"]
                    v = views[key]
                    if ref_view is not None:
                        r["max_abs_diff_vs_ref"] = float(np.abs(v.astype(np.float64) - ref_view).max())
                        r["psnr_vs_ref"] = metrics.psnr(v, ref_view)
                    r["psnr_clean_centre"] = metrics.psnr(np.clip(v, 0, 1), clean)
                    r["estimate_over_measured"] = r["estimate_run_bytes"] / max(r["measured_bytes"], 1)
            res["inputs"].append({"shape": sz, "scene": how, "support": list(K), "taps": len(taps), "of": math.prod(K),
                                  "psnr_noisy_vs_clean_centre": metrics.psnr(noisy, clean), "reference": ref_key[0]})
            rows += size_rows
            if sz not in later:
                lf_path.unlink(missing_ok=True)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return rows


# ------------------------------------------------------------------------------------------
# the toolbox peer under Octave
# ------------------------------------------------------------------------------------------


OCTAVE_SCRIPT = r"""
addpath('{toolbox}'); addpath('{support}'); addpath('{shims}');
fprintf('GPULF_FFTW_THREADS %d\n', fftw('threads'));
load('{inp}');
fid = fopen('/proc/self/clear_refs', 'w'); if fid >= 0, fprintf(fid, '5'); fclose(fid); end
st = fileread('/proc/self/status');
fprintf('GPULF_RSS_BEFORE %s\n', regexp(st, 'VmRSS:\s*(\d+)', 'tokens', 'once'){{1}});
for i = 1:{reps}
  tic; H = LFBuild4DFreqHyperfan(size(LF), {s1}, {s2}, {bw}); td = toc;
  tic; O = LFFilt4DFFT(LF, H); tf = toc;
  fprintf('GPULF_TIME %d %.6f %.6f\n', i, td, tf);
end
st = fileread('/proc/self/status');
fprintf('GPULF_HWM %s\n', regexp(st, 'VmHWM:\s*(\d+)', 'tokens', 'once'){{1}});
O = O(:,:,:,:,1);
save('-v6', '{out}', 'O');
"""


def gpulf_peer_child(args) -> None:
    """gpulf's version of the toolbox's operation: design.hyperfan + filter_fft (circular)."""
    spec = json.loads(args.peer_child)
    lf = np.load(spec["input"])
    p = PASSBAND
    ts = []
    y = None
    reset_peak()
    rss0 = _rss()
    for _ in range(spec["reps"]):
        t = time.perf_counter()
        H = design.hyperfan(lf.shape[:4], p["slope1"], p["slope2"], p["bw"])
        td = time.perf_counter() - t
        t = time.perf_counter()
        y = reference.filter_fft(lf, H, workers=spec["workers"])
        ts.append((td, time.perf_counter() - t))
    hwm = _status("VmHWM")
    np.save(spec["out"], y[..., 0])
    print(json.dumps({"times": ts, "rss_before": rss0, "hwm": hwm}))


def toolbox_available() -> tuple[str | None, str]:
    """``(octave, toolbox folder)`` when the toolbox peer can run, else ``(None, why not)``."""
    toolbox = os.environ.get("GPULF_TOOLBOX")
    octave = shutil.which("octave")
    if not octave or not toolbox or not Path(toolbox, "LFBuild4DFreqHyperfan.m").exists():
        msg = ("skipped: " + ("octave is not installed (apt-get install -y octave); " if not octave else "")
               + ("GPULF_TOOLBOX does not point at a Light Field Toolbox checkout" if not toolbox or not
                  Path(toolbox, "LFBuild4DFreqHyperfan.m").exists() else ""))
        return None, msg
    return octave, toolbox


def run_toolbox(lf: np.ndarray, reps: int, folder: Path, octave: str, toolbox: str) -> dict:
    """``LFBuild4DFreqHyperfan`` + ``LFFilt4DFFT`` of ``lf`` under Octave, ``reps`` times: the
    times of both steps (median, min, max), the peak resident set and the output."""
    import scipy.io

    ver = subprocess.run([octave, "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    mat, out_mat = folder / "lf.mat", folder / "out.mat"
    scipy.io.savemat(mat, {"LF": lf})
    script = OCTAVE_SCRIPT.format(toolbox=toolbox, support=Path(toolbox, "SupportFunctions"), shims=HERE / "octave",
                                  inp=mat, reps=reps, s1=PASSBAND["slope1"], s2=PASSBAND["slope2"],
                                  bw=PASSBAND["bw"], out=out_mat)
    t0 = time.perf_counter()
    with tempfile.TemporaryFile("w+") as so:
        p = subprocess.Popen([octave, "--no-gui", "--quiet", "--eval", script], stdout=so, stderr=subprocess.STDOUT)
        _, status, _ = os.wait4(p.pid, 0)
        so.seek(0)
        text = so.read()
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0 or "GPULF_TIME" not in text:
        raise RuntimeError(f"octave failed:\n{text[-2000:]}")
    tt = [tuple(float(x) for x in line.split()[2:4]) for line in text.splitlines() if line.startswith("GPULF_TIME")]

    def tag(name):
        return next((int(line.split()[1]) for line in text.splitlines() if line.startswith(name)), None)

    thr = tag("GPULF_FFTW_THREADS")
    mem = (tag("GPULF_HWM") - tag("GPULF_RSS_BEFORE")) * 1024 if tag("GPULF_HWM") else None
    O = scipy.io.loadmat(out_mat)["O"]
    row = {"who": f"toolbox LFToolbox under {ver} (FFTW threads {thr})", "octave": ver, "reps": len(tt),
           "peak_bytes": mem, "wall_s": wall, "output": O[..., 0] if O.ndim == 5 else O}
    tb = {"design": [a for a, _ in tt], "filter": [b for _, b in tt], "total": [a + b for a, b in tt]}
    for k, v in tb.items():
        row[f"{k}_median_s"], row[f"{k}_min_s"], row[f"{k}_max_s"] = statistics.median(v), min(v), max(v)
    return row


def run_peer(args, res, log) -> list[dict]:
    octave, toolbox = toolbox_available()
    if octave is None:
        log(f"toolbox peer {toolbox}")
        res["peer_note"] = toolbox
        return []
    folder = Path(tempfile.mkdtemp(prefix="gpulf-bench-peer-", dir=args.work_dir))
    rows = []
    try:
        for sz in args.peer_sizes:
            shape = parse_shape(sz)
            nt, ns, nv, nu, nc = shape
            r = simulate.render(simulate.demo_scene(geometry={"views": [nt, ns], "size": [nv, nu], "channels": nc}))
            lf = r.observed
            del r
            npy = folder / "lf.npy"
            np.save(npy, lf)
            row = run_toolbox(lf, args.peer_reps, folder, octave, toolbox)
            O = row.pop("output")
            res["octave"] = row.pop("octave")
            row = {"shape": sz, **row}
            rows.append(row)
            log(f"peer {sz}: toolbox design {row['design_median_s']:.3f} s + filter {row['filter_median_s']:.3f} s")
            for workers in sorted({1, os.cpu_count()}):
                spec = {"input": str(npy), "reps": args.peer_reps, "workers": workers, "out": str(folder / "g.npy")}
                cmd = [sys.executable, __file__, "--peer-child", json.dumps(spec)]
                with tempfile.TemporaryFile("w+") as so:
                    p = subprocess.Popen(cmd, stdout=so, stderr=subprocess.DEVNULL, env={**os.environ, "GPULF_QUIET": "1"})
                    _, status, ru = os.wait4(p.pid, 0)
                    so.seek(0)
                    text = so.read()
                if os.waitstatus_to_exitcode(status) != 0:
                    raise RuntimeError(f"gpulf peer child failed: {text[-1000:]}")
                rep = json.loads(text.strip().splitlines()[-1])
                ts = rep["times"]
                g = np.load(spec["out"])
                gv = {"design": [a for a, _ in ts], "filter": [b for _, b in ts], "total": [a + b for a, b in ts]}
                grow = {"shape": sz, "who": f"gpulf design.hyperfan + reference.filter_fft circular (scipy.fft, {workers} "
                                            f"thread{'s' if workers > 1 else ''})", "reps": len(ts),
                        "peak_bytes": rep["hwm"] - rep["rss_before"],
                        "max_abs_diff_vs_toolbox": float(np.abs(g.astype(np.float64) - O).max())}
                for k, v in gv.items():
                    grow[f"{k}_median_s"], grow[f"{k}_min_s"], grow[f"{k}_max_s"] = statistics.median(v), min(v), max(v)
                for k in ("design", "filter", "total"):
                    grow[f"{k}_ratio_gpulf_over_toolbox"] = grow[f"{k}_median_s"] / row[f"{k}_median_s"]
                rows.append(grow)
                log(f"peer {sz}: gpulf ({workers} threads) design {grow['design_median_s']:.3f} s + filter "
                    f"{grow['filter_median_s']:.3f} s; ratio gpulf/toolbox {grow['total_ratio_gpulf_over_toolbox']:.3f}; "
                    f"max |diff| {grow['max_abs_diff_vs_toolbox']:.2e}")
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return rows


# ------------------------------------------------------------------------------------------
# report
# ------------------------------------------------------------------------------------------


def summarise(res: dict) -> str:
    m = res["machine"]
    la = res["load_average_start_end"]
    lines = [f"Machine: {m['cpu']}, {m['cores']} cores, {m['ram_bytes'] / 2**30:.1f} GiB RAM; numpy {m['numpy']}, "
             f"scipy {m['scipy']}, pyopencl {m.get('pyopencl', '-')}, warp {m.get('warp', '-')}; load average "
             f"{la[0]:.2f} at the start, {la[1]:.2f} at the end; run {res['run_seconds']:.0f} s.",
             f"Passband {res['passband']}; spatial methods keep the largest {res['args']['fraction']:.1%} of the canonical "
             f"kernel's taps. Times: median of the timed runs in the child (min-max); the first call is a warm-up "
             f"unless it took over {res['args']['repeat_below']:.0f} s (then it is the one run). Peak = the child's peak "
             "resident set minus its resident set before the method (input loaded); estimate = the planner's for what "
             "the child runs (spatial: checks and run phases; the taps come designed); plan = gpulf.plan's figure, "
             "which for the spatial methods includes designing the taps (192 B per support sample); oaconvolve has no "
             "model of its own: 3 x the frequency method's estimate (as measured at 128 and 256) stands in. "
             "Ratios: time / the baseline's time at the same size in the same run.", ""]
    for mg in res.get("merged_from", []):
        la2 = mg.get("load_average_start_end") or [float("nan")] * 2
        what = f"Sizes {', '.join(mg['sizes'])} come" if mg["sizes"] else "The toolbox comparison comes"
        lines.insert(1, f"{what} from the run of {mg['date']} ({mg['file']}; load "
                        f"{la2[0]:.2f} at its start, {la2[1]:.2f} at its end; {mg.get('run_seconds') or 0:.0f} s); the "
                        f"others from this run ({res['date']}).")
    for inp in res["inputs"]:
        lines.append(f"- {inp['shape']} ({inp.get('scene', 'rendered')}): support {'x'.join(map(str, inp['support']))} ({inp['of']} taps, "
                     f"{inp['taps']} kept), noisy input {inp['psnr_noisy_vs_clean_centre']:.2f} dB vs clean (centre view); "
                     f"agreement reference: {inp['reference']}")
    cols = ["shape", "method", "backend", "params", "status", "median_s", "min_s", "max_s", "reps", "time_vs_baseline",
            "peak", "estimate", "plan (with design)", "max_abs_diff_vs_ref", "psnr_clean_centre", "note"]
    rows = [{**r, "peak": fmt_bytes(r.get("measured_bytes")), "estimate": fmt_bytes(r.get("estimate_run_bytes")),
             "plan (with design)": fmt_bytes(r.get("estimate_bytes"))} for r in res["rows"]]
    lines += ["", "### methods x backends x sizes", "",
              markdown(rows, cols, {"median_s": ".3f", "min_s": ".3f", "max_s": ".3f", "time_vs_baseline": ".3f",
                                    "max_abs_diff_vs_ref": ".1e", "psnr_clean_centre": ".2f"})]
    if res.get("peer"):
        lines += ["", f"### peer: the MATLAB Light Field Toolbox under GNU Octave ({res.get('octave', '')})", "",
                  "Design = LFBuild4DFreqHyperfan / design.hyperfan at the light field's size; filter = LFFilt4DFFT / "
                  "reference.filter_fft (circular, single precision, normalised, clamped). Ratio = gpulf median / "
                  "toolbox median (below 1: gpulf is faster).", ""]
        peer = [{**r, "peak": fmt_bytes(r.get("peak_bytes"))} for r in res["peer"]]
        lines.append(markdown(peer, ["shape", "who", "reps", "design_median_s", "filter_median_s", "total_median_s",
                                            "total_min_s", "total_max_s", "total_ratio_gpulf_over_toolbox",
                                            "design_ratio_gpulf_over_toolbox", "filter_ratio_gpulf_over_toolbox",
                                            "max_abs_diff_vs_toolbox", "peak"],
                              {"design_median_s": ".3f", "filter_median_s": ".3f", "total_median_s": ".3f",
                               "total_min_s": ".3f", "total_max_s": ".3f", "total_ratio_gpulf_over_toolbox": ".3f",
                               "design_ratio_gpulf_over_toolbox": ".3f", "filter_ratio_gpulf_over_toolbox": ".3f",
                               "max_abs_diff_vs_toolbox": ".1e"}))
    elif res.get("peer_note"):
        lines += ["", f"Toolbox peer: {res['peer_note']}"]
    return "\n".join(lines)


def merge(res: dict, path: str, log) -> None:
    """Add the sizes (and the peer rows) of an earlier results file that this run did not run.

    Each size's rows, its baseline included, come from one run (``run`` names its start), so
    every ratio still compares methods measured in the same run."""
    old = json.loads(Path(path).read_text())
    mine = {r["shape"] for r in res["rows"]}
    kept = [r for r in old["rows"] if r.get("kind") != "peer" and r["shape"] not in mine]
    for r in kept:
        r.setdefault("run", old.get("date"))
        add_run_estimate(r, parse_shape(r["shape"]), parse_shape(r["support"]))
        if r.get("status") == "ran" and r.get("measured_bytes"):
            r["estimate_over_measured"] = r["estimate_run_bytes"] / max(r["measured_bytes"], 1)
    order = {s: i for i, s in enumerate(dict.fromkeys([r["shape"] for r in old["rows"] if r.get("kind") != "peer"]
                                                      + [r["shape"] for r in res["rows"]]))}
    res["rows"] = sorted(kept + res["rows"], key=lambda r: order[r["shape"]])
    res["inputs"] = sorted([i for i in old.get("inputs", []) if i["shape"] not in mine] + res["inputs"],
                           key=lambda i: order.get(i["shape"], 0))
    if not res["peer"] and old.get("peer"):
        res["peer"], res["octave"] = old["peer"], old.get("octave")
        for r in res["peer"]:
            r.setdefault("run", old.get("date"))
    res.setdefault("merged_from", []).append({"file": path, "date": old.get("date"),
                                              "load_average_start_end": old.get("load_average_start_end"),
                                              "run_seconds": old.get("run_seconds"),
                                              "sizes": sorted({r["shape"] for r in kept})})
    log(f"merged {len(kept)} rows of {sorted({r['shape'] for r in kept})} from {path} ({old.get('date')})")


def remake(path: str) -> None:
    """Re-derive the estimates (``add_run_estimate``) and rewrite ``path``'s .json/.csv/.md/.png."""
    res = json.loads(Path(path).read_text())
    res["rows"] = [r for r in res["rows"] if r.get("kind") != "peer"]  # the file's rows hold the peer's too
    for r in res["rows"]:
        add_run_estimate(r, parse_shape(r["shape"]), parse_shape(r["support"]))
        if r.get("measured_bytes") and r.get("status") == "ran":
            r["estimate_over_measured"] = r["estimate_run_bytes"] / max(r["measured_bytes"], 1)
    text = summarise(res)
    print(text)
    stem = Path(path).with_suffix("")
    name, out = stem.name[: -len(slug(res["machine"])) - 1], stem.parent
    write_results(name, res["rows"] + [{"kind": "peer", **r} for r in res["peer"]], res, text, out)
    if res["rows"]:
        plot(f"{stem}.json")


def plot(path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = json.loads(Path(path).read_text())
    rows = [r for r in res["rows"] if r.get("status") in ("ran", "reused")]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.6))
    px = {r["shape"]: math.prod(parse_shape(r["shape"])[:4]) for r in rows}
    for key in sorted({(r["method"], r["backend"]) for r in rows}):
        pts = sorted([r for r in rows if (r["method"], r["backend"]) == key], key=lambda r: px[r["shape"]])
        lab = f"{key[0]} ({key[1]})"
        ls = "--" if key[0] == "spatial-slice" else "-"
        axes[0].loglog([px[r["shape"]] for r in pts], [r["median_s"] for r in pts], "o" + ls, label=lab, ms=4)
        mp = [r for r in pts if r.get("measured_bytes")]
        axes[1].loglog([px[r["shape"]] for r in mp], [r["measured_bytes"] / 2**30 for r in mp], "o" + ls, label=lab, ms=4)
    axes[0].set_ylabel("time (s, median)")
    axes[1].set_ylabel("peak memory beyond the input (GiB)")
    for ax in axes:
        ax.set_xlabel("light-field samples per channel (Nt Ns Nv Nu)")
        ax.legend(fontsize=6)
    axes[0].set_title(f"{res['machine']['cpu']} ({res['machine']['cores']} cores)", fontsize=8)
    axes[1].set_title("measured in a subprocess per method", fontsize=8)
    fig.tight_layout()
    save_png(fig, path)


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--sizes", default=",".join(SIZES), help=f"comma-separated NtxNsxNvxNuxC (default {','.join(SIZES)})")
    ap.add_argument("--backends", default=",".join(BACKENDS), help="spatial backends (default opencl,warp,numpy)")
    ap.add_argument("--methods", default="frequency,hybrid,oaconvolve,spatial-slice,spatial-full",
                    help="methods to run (default all)")
    ap.add_argument("--fraction", type=float, default=0.05,
                    help="kept tap fraction of the spatial methods (default 0.05: the smallest keeping the slice within "
                         "40 dB of exact in bench/accuracy_vs_time.py)")
    ap.add_argument("--reps", type=int, default=3, help="timed runs per method after the warm-up (default 3)")
    ap.add_argument("--repeat-below", type=float, default=20.0,
                    help="repeat a method only when its first call took less than this (s; default 20)")
    ap.add_argument("--max-seconds", type=float, default=240.0,
                    help="skip a method whose estimated time exceeds this (s; default 240)")
    ap.add_argument("--max-memory", default="8GiB", help="skip a method whose estimate exceeds this (default 8GiB)")
    ap.add_argument("--hybrid-limit", default="2GiB", help="memory_limit the hybrid's block is planned for (default 2GiB)")
    ap.add_argument("--no-reuse", dest="reuse", action="store_false",
                    help="run the frequency method even where bench/memory.py's result could be reused")
    ap.add_argument("--peer-sizes", default=",".join(PEER_SIZES), help="light fields of the toolbox comparison")
    ap.add_argument("--peer-reps", type=int, default=3, help="runs of the toolbox comparison (default 3)")
    ap.add_argument("--peer-only", action="store_true", help="only the toolbox comparison")
    ap.add_argument("--no-peer", action="store_true", help="skip the toolbox comparison")
    ap.add_argument("--max-render", type=int, default=512,
                    help="largest view size rendered directly; larger views tile it (default 512)")
    ap.add_argument("--work-dir", default=None, help="folder for the temporary light fields (default the system temp)")
    ap.add_argument("--quick", action="store_true", help="two small sizes and a small peer: a check, not a benchmark")
    ap.add_argument("--name", default="backends", help="result file name (default backends)")
    ap.add_argument("--out", default=None, help="result folder (default bench/results)")
    ap.add_argument("--plot", metavar="JSON", help="only draw the PNG of a results file")
    ap.add_argument("--merge", metavar="JSON", help="also keep the sizes (and peer rows) of an earlier results file "
                                                    "that this run does not run (each size stays from one run); its "
                                                    "measurements seed the time estimates")
    ap.add_argument("--remake", metavar="JSON", help="recompute the planner's estimates and rewrite the tables and PNG "
                                                     "of a results file (nothing is re-measured)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--peer-child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args)
        return
    if args.peer_child:
        gpulf_peer_child(args)
        return
    if args.plot:
        plot(args.plot)
        return
    if args.remake:
        remake(args.remake)
        return
    args.sizes = [s for s in args.sizes.split(",") if s]
    args.backends = [s for s in args.backends.split(",") if s]
    args.methods = [s for s in args.methods.split(",") if s]
    args.peer_sizes = [s for s in args.peer_sizes.split(",") if s]
    if args.quick:
        args.sizes, args.peer_sizes, args.reps, args.peer_reps = list(QUICK_SIZES), ["9x9x32x32x1"], 2, 2
        args.max_render, args.fraction = 32, 0.02
    progress.set_quiet(True)
    clock = RunClock()
    log = clock.log

    mach = machine()
    res: dict = {"machine": mach, "args": vars(args), "passband": PASSBAND, "date": time.strftime("%Y-%m-%d %H:%M:%S"),
                 "inputs": [], "rows": [], "peer": []}
    if not args.peer_only:
        res["rows"] = run_sizes(args, mach, res, log)
        for r in res["rows"]:
            r["run"] = res["date"]
    if args.merge:
        merge(res, args.merge, log)
    if not args.no_peer:
        try:
            res["peer"] = run_peer(args, res, log)
        except Exception as exc:  # noqa: BLE001
            traceback.print_exc()
            res["peer_note"] = f"failed: {type(exc).__name__}: {str(exc)[:500]}"
    res.update(clock.summary())
    text = summarise(res)
    print(text)
    name = args.name + ("-quick" if args.quick else "") + ("-peer" if args.peer_only else "")
    stem = write_results(name, res["rows"] + [{"kind": "peer", **r} for r in res["peer"]], res, text, args.out)
    if res["rows"]:
        plot(f"{stem}.json")
    print(f"wrote {stem}.json/.csv/.md" + ("/.png" if res["rows"] else ""), flush=True)


if __name__ == "__main__":
    main()
