"""gpulf.plan's estimates of memory and time beside what each method measures when it runs.

For each light-field size (``--sizes``, default two) and each method of ``gpulf.filter``
(frequency, hybrid, circular on the whole light field; spatial on one view with the largest
``--slice-taps`` of the taps and on the whole light field with ``--full-taps`` taps), the
parent asks ``gpulf.plan`` for the estimate (its throughputs measured once in the parent),
then runs exactly that call, ``gpulf.filter(lf, pb, method, ...)``, in a fresh subprocess on
a random float32 light field built there slab by slab. The child reports its resident set
just before the call (``/proc/self/statm``) and its peak afterwards
(``VmHWM``, reset to the current size just before the call with ``/proc/self/clear_refs``:
a child's ``ru_maxrss`` starts from its parent's resident set): the method's peak is the difference, next to the
plan's memory (which counts what a method allocates beyond its input). Time is the call's
wall time next to the plan's seconds, and a ratio to the frequency method measured in the
same run.

``--big`` adds the out-of-core job of the paper: a 17x17x1024x1024x3 float32 light field
(3.6 GB) as a ``.npy`` memmap under ``--big-dir``, filtered by ``gpulf.filter(..., "auto",
--big-limit, out=OUT.npy, weight_out=OUT.weight.npy)`` (default limit 400 MB; the paper's
hybrid needed 603 MB), its method, peak and time measured, and a crop of the output checked
against ``filter_fft`` on the same crop. ``--big-slice`` adds one view of the same memmap by
the spatial method at ``--big-slice-taps`` of the taps, designed in the call and, as the paper
counts it (20 MB), designed beforehand and loaded from a taps file.

Writes ``bench/results/memory-<machine>.{csv,json,md}`` and prints the markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import gpulf  # noqa: E402
from _common import RunClock, _rss, _status, machine, markdown, parser, reset_peak, write_results  # noqa: E402
from gpulf import _arrays, design, filtering, fir, planner, progress, stream  # noqa: E402

PASSBAND = {"kind": "hyperfan", "slope1": 0.0, "slope2": 2.0, "bw": 0.035}
#: The paper's figures for a 17x17x1024x1024x3 light field (Section 5.5, Table 2).
PAPER_HYBRID_MB, PAPER_SLICE_MB = 603, 20


def _fill(arr: np.ndarray, seed: int) -> None:
    """Random values in [0, 1) slab by slab (no full-size temporary; mapped pages dropped)."""
    rng = np.random.default_rng(seed)
    pages = _arrays.Pages(arr)
    for t in range(arr.shape[0]):
        arr[t] = rng.random(arr.shape[1:], dtype=np.float32)
        pages.release(arr[t])


# --------------------------------------------------------------------------------------
# child: run one call and report
# --------------------------------------------------------------------------------------
def child(spec: dict) -> None:
    progress.set_quiet(True)
    pb = design.Passband.from_dict(PASSBAND)
    filtering.rates()  # from the cache the parent filled: the call plans without measuring
    if spec.get("input"):
        lf = np.load(spec["input"], mmap_mode="r")
    else:
        lf = np.empty(spec["shape"], np.float32)
        _fill(lf, 0)
    kw = {k: spec[k] for k in ("out", "weight_out", "view", "taps") if spec.get(k) is not None}
    if "view" in kw:
        kw["view"] = tuple(kw["view"])
    taps = fir.Taps.load(spec["taps_file"]) if spec.get("taps_file") else None
    reset = reset_peak()  # the peak so far (and the parent's, inherited through exec) is not the call's
    rss0, max0 = _rss(), _status("VmHWM")
    t0 = time.perf_counter()
    if taps is not None:  # the paper's case: taps designed beforehand, one view rendered
        gpulf.render_slice(lf, taps, kw["view"], method="spatial")
        info = {"method": "spatial (designed taps)"}
    else:
        _, info = filtering.filter(lf, pb, spec["method"], spec["memory_limit"], support=tuple(spec["support"]),
                                   return_info=True, **kw)
    seconds = time.perf_counter() - t0
    print(json.dumps({"rss_before": rss0, "maxrss_before": max0, "maxrss_after": _status("VmHWM"),
                      "seconds": seconds, "method": info["method"], "peak_reset": reset}))


def run_child(spec: dict) -> dict:
    """Run one call in a fresh interpreter; its resident set before and its peak after."""
    res = subprocess.run([sys.executable, __file__, "--child", json.dumps(spec)], capture_output=True, text=True,
                         env={**os.environ, "GPULF_QUIET": "1"})
    if res.returncode != 0:
        raise RuntimeError(f"{spec['method']} failed:\n{res.stderr[-3000:]}")
    r = json.loads(res.stdout.strip().splitlines()[-1])
    if r["maxrss_before"] > r["rss_before"] + 64 * 2**20:
        print(f"warning: {spec['method']}: the peak before the run ({fmt(r['maxrss_before'])}) exceeds the "
              f"baseline ({fmt(r['rss_before'])}): the measurement is an upper bound", file=sys.stderr)
    return r


# --------------------------------------------------------------------------------------
# parent
# --------------------------------------------------------------------------------------
def fmt(n: float) -> str:
    return planner.format_bytes(n)


#: (method, output, taps option) of each row at each size
CASES = [("frequency", "full", None), ("hybrid", "full", None), ("circular", "full", None),
         ("spatial", "slice", "slice_taps"), ("spatial", "full", "full_taps")]


def measure(clock, pb, shape, method, output, taps, limit, *, inp=None, out=None, taps_file=None) -> dict:
    """The plan's estimate for one call, then the call in a subprocess; one result row."""
    K = fir.kernel_support(pb, shape[:2])
    view = None if output == "full" else [shape[0] // 2, shape[1] // 2]
    wout = None if out is None else str(Path(out).with_name(Path(out).stem + ".weight.npy"))
    lf_or_shape = shape if inp is None else np.load(inp, mmap_mode="r")
    p = gpulf.plan(lf_or_shape, pb, output, limit, taps, support=K, out=out, weight_out=wout)
    est = p.choose(method)
    if taps_file is not None:  # no design in the call: the plan's run phase is the estimate
        n = len(fir.Taps.load(taps_file))
        fp = planner.spatial_footprint(shape, K, n, output="slice", views_per_chunk=1,
                                       streamed_bytes=stream.footprint(shape, K[2] - 1))
        est = replace(est, memory=fp["phases"]["run"], params={**est.params, "taps": n, "designed": "beforehand"})
    label = f"{est.method}" + (f" ({output}, {est.params['taps']:,} taps)" if est.method == "spatial" else "")
    clock.log(f"{'x'.join(map(str, shape))} {label}{' (auto)' if method == 'auto' else ''}: "
              f"estimate {fmt(est.memory)}, {est.seconds:.1f} s ...")
    spec = {"shape": list(shape), "support": list(K), "method": method, "memory_limit": limit, "taps": taps,
            "view": view, "input": inp, "out": out, "weight_out": wout, "taps_file": taps_file}
    r = run_child(spec)
    measured = r["maxrss_after"] - r["rss_before"]
    clock.log(f"  measured {fmt(measured)}, {r['seconds']:.1f} s ({r['method']})")
    return {"method": r["method"], "chosen_by": "auto" if method == "auto" else "named", "output": output,
            "shape": "x".join(map(str, shape)), "support": "x".join(map(str, K)),
            "params": json.dumps(est.params, default=list), "memory_limit": limit,
            "estimate_bytes": est.memory, "measured_bytes": measured, "measured_over_estimate": measured / est.memory,
            "estimate_s": est.seconds, "seconds": r["seconds"], "measured_over_estimate_s": r["seconds"] / est.seconds,
            "baseline_rss_bytes": r["rss_before"], "label": label}


def main(argv=None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--sizes", nargs="+", default=["9x9x256x256x3", "17x17x256x256x3"])
    ap.add_argument("--cases", nargs="+", default=None, metavar="METHOD:OUTPUT",
                    help="only these, e.g. hybrid:full spatial:slice (default: every method)")
    ap.add_argument("--memory-limit", default="16GiB", help="memory_limit of every call but the big ones")
    ap.add_argument("--slice-taps", type=float, default=0.05, help="taps of the spatial slice: a fraction or count")
    ap.add_argument("--full-taps", type=float, default=64,
                    help="taps of the spatial full output (all taps would take hours here; memory depends on "
                         "them only through 20 B each)")
    ap.add_argument("--big", action="store_true", help="also run the 17x17x1024x1024x3 memmap job")
    ap.add_argument("--big-only", action="store_true", help="run only the memmap job(s)")
    ap.add_argument("--big-slice", action="store_true", help="also render one view of the big memmap (spatial)")
    ap.add_argument("--big-slice-taps", type=float, default=0.05)
    ap.add_argument("--big-dir", default=tempfile.gettempdir(), help="folder for the 3.6 GB input and output memmaps")
    ap.add_argument("--big-limit", default="400MB")
    ap.add_argument("--keep", action="store_true", help="keep the big memmaps")
    ap.add_argument("--results", default=str(ROOT / "bench" / "results"))
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        child(json.loads(args.child))
        return 0

    clock = RunClock()
    pb = design.Passband.from_dict(PASSBAND)
    rates = filtering.rates(refresh=True)  # measured now, kept for the children
    clock.log(f"rates: {rates}")
    taps_of = {"slice_taps": _count(args.slice_taps), "full_taps": _count(args.full_taps)}
    wanted = None if args.cases is None else {tuple(c.split(":")) for c in args.cases}
    rows = []
    if not args.big_only:
        for sz in args.sizes:
            shape = tuple(int(v) for v in sz.split("x"))
            for method, output, tkey in CASES:
                if wanted is not None and (method, output) not in wanted:
                    continue
                rows.append(measure(clock, pb, shape, method, output, taps_of.get(tkey), args.memory_limit))
    if args.big or args.big_only or args.big_slice:
        rows += big(args, clock, pb)

    for r in rows:  # a ratio only to the frequency method on the same light field
        base = next((b for b in rows if b["method"] == "frequency" and b["shape"] == r["shape"]), None)
        r["time_vs_frequency"] = None if base is None else r["seconds"] / base["seconds"]
    meta = {"machine": machine(), "passband": PASSBAND, "date": time.strftime("%Y-%m-%d %H:%M:%S"),
            "rates": {k: getattr(rates, k) for k in ("fft", "host_fft", "stream", "spatial")}, **clock.summary(),
            "notes": ("measured = peak resident set (VmHWM, reset before the call) minus the resident set just before the call "
                      "(interpreter, libraries and the input light field); estimate = gpulf.plan's for the same "
                      "call, times from the rates measured once in the parent at the start")}
    table = summary(rows, meta)
    write_results("memory", rows, meta, table, Path(args.results))
    print(table)
    return 0


def _count(v: float):
    return int(v) if v >= 1 else v


def summary(rows, meta) -> str:
    m = meta["machine"]
    la = meta["load_average_start_end"]
    head = (f"Machine: {m['cpu']}, {m['cores']} cores, {fmt(m['ram_bytes'] or 0)} RAM; numpy {m['numpy']}, scipy "
            f"{m['scipy']}; load average {la[0]:.1f} at the start, {la[1]:.1f} at the end. Passband: "
            f"{meta['passband']}. {meta['notes']}.")
    cols = ["label", "chosen_by", "shape", "memory_limit", "estimate", "measured", "measured/estimate",
            "estimate (s)", "time (s)", "time/estimate", "time / frequency"]
    view = [{"label": r["label"], "chosen_by": r["chosen_by"], "shape": r["shape"], "memory_limit": r["memory_limit"],
             "estimate": fmt(r["estimate_bytes"]), "measured": fmt(r["measured_bytes"]),
             "measured/estimate": r["measured_over_estimate"], "estimate (s)": r["estimate_s"],
             "time (s)": r["seconds"], "time/estimate": r["measured_over_estimate_s"],
             "time / frequency": r.get("time_vs_frequency")} for r in rows]
    table = markdown(view, cols, {"measured/estimate": ".2f", "estimate (s)": ".1f", "time (s)": ".1f",
                                  "time/estimate": ".2f", "time / frequency": ".3f"})
    extra = [f"- {r['label']} {r['shape']}: {r['params']}" for r in rows if r.get("crop_max_abs_error") is not None
             or r["shape"].startswith("17x17x1024")]
    return "\n".join([head, "", table] + ([""] + extra if extra else []))


def big(args, clock, pb) -> list[dict]:
    """The out-of-core jobs: build the memmap, filter it streamed under the limit (auto), check
    a crop; optionally render one view of it."""
    shape = (17, 17, 1024, 1024, 3)
    folder = Path(args.big_dir)
    src, dst = folder / "gpulf-bench-big-in.npy", folder / "gpulf-bench-big-out.npy"
    wdst = dst.with_name(dst.stem + ".weight.npy")
    clock.log(f"building {src} ({fmt(np.prod(shape) * 4)}) ...")
    mm = np.lib.format.open_memmap(src, mode="w+", dtype=np.float32, shape=shape)
    _fill(mm, 7)
    mm.flush()
    del mm
    rows = []
    try:
        if args.big or args.big_only:
            row = measure(clock, pb, shape, "auto", "full", None, args.big_limit, inp=str(src), out=str(dst))
            row["crop_max_abs_error"] = _check_crop(src, dst, pb, tuple(int(k) for k in row["support"].split("x")))
            row["paper_mb"] = PAPER_HYBRID_MB
            row["params"] = json.dumps({**json.loads(row["params"]), "crop_max_abs_error": row["crop_max_abs_error"],
                                        "paper": f"{PAPER_HYBRID_MB} MB"})
            rows.append(row)
        if args.big_slice:
            n = _count(args.big_slice_taps)
            row = measure(clock, pb, shape, "spatial", "slice", n, "16GiB", inp=str(src))
            row["paper_mb"] = PAPER_SLICE_MB
            rows.append(row)
            tf = folder / "gpulf-bench-big-taps.npz"
            taps = fir.design(pb, fir.kernel_support(pb, shape[:2]), views=shape[:2])
            (taps.keep(fraction=n) if n < 1 else taps.keep(count=n)).save(tf)
            try:
                row = measure(clock, pb, shape, "spatial", "slice", n, "16GiB", inp=str(src), taps_file=str(tf))
            finally:
                tf.unlink(missing_ok=True)
            row["paper_mb"] = PAPER_SLICE_MB
            row["label"] += ", taps designed beforehand"
            rows.append(row)
    finally:
        if not args.keep:
            for p in (src, dst, wdst):
                p.unlink(missing_ok=True)
    return rows


def _check_crop(src, dst, pb, K, n: int = 160) -> float:
    """Max |result - filter_fft| on the interior of a centred (v, u) crop (edge effects of
    the crop excluded by the halo)."""
    from gpulf.reference import filter_fft

    a, o = np.load(src, mmap_mode="r"), np.load(dst, mmap_mode="r")
    c0 = (a.shape[2] - n) // 2
    sl = (slice(None), slice(None), slice(c0, c0 + n), slice(c0, c0 + n))
    ref = filter_fft(np.array(a[sl]), pb(K), linear=True)
    hv, hu = K[2] // 2, K[3] // 2
    inner = (slice(None), slice(None), slice(hv, n - hv), slice(hu, n - hu))
    return float(np.abs(np.asarray(o[sl])[inner] - ref[inner]).max())


if __name__ == "__main__":
    sys.exit(main())
