"""The exact frequency path at the speed of its FFTs: stage profile and ratios to bare transforms.

For each size (default 17x17x128x128x1 and 17x17x300x300x1, the toolbox comparison's sizes;
the demo scene rendered by ``gpulf.simulate``, float32) and one FFT engine (``--engine``:
scipy on all cores, or cupy / pyvkfft on a GPU), all in one run, each time the median of
``--reps``, round-robin over the cases after a warm-up (so a drifting load weighs on all):

- ``pair``: a bare ``rfftn`` + ``irfftn`` of the light field's channels (batched over the
  channel axis): ``scipy.fft`` on every core (``cupyx.scipy.fft`` for cupy), the baseline of
  every ratio;
- ``circular (H given)``: ``reference.filter_fft(lf, H)``, normalised with the weight channel
  and clamped as the toolbox's ``LFFilt4DFFT`` does;
- ``design + filter``: ``gpulf.filter(lf, passband, "circular")``, the passband designed
  for the light field (the toolbox's ``LFBuild4DFreqHyperfan`` + ``LFFilt4DFFT``);
- ``linear``: ``reference.filter_fft(lf, passband(K), linear=True)`` (the frequency method,
  H given at the kernel support ``K``), against a bare pair at its padded size ``S``;
- the toolbox under Octave (``GPULF_TOOLBOX=<LFToolbox checkout>``, ``octave`` installed; else
  the earlier run's toolbox times from ``bench/results/backends-<machine>.json``, marked so).

Each gpulf row also gets its stage profile (``gpulf._stages``: the named stages the code
marks, summed over a run) and its outputs' max difference to the float64 filter and to the
toolbox's output. Writes ``bench/results/exact[-NAME]-<machine>.{csv,json,md}``.

GPU (lead): ``python bench/exact.py --engine cupy --name exact-gpu``.
"""

from __future__ import annotations

import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

from _common import RESULTS, RunClock, machine, markdown, parser, slug, write_results  # noqa: E402
from backends import PASSBAND, run_toolbox, toolbox_available  # noqa: E402

import gpulf  # noqa: E402
from gpulf import _stages, design, fftengine, fir, overlap, progress, reference, simulate  # noqa: E402


def interleaved(fns: dict, reps: int) -> dict:
    """Time every function ``reps`` times, round-robin after one warm-up call each (a load
    that drifts during the run then weighs on every case alike): per name the median, min
    and max seconds, the stage totals of the median call, and the last call's result."""
    out = {name: fn() for name, fn in fns.items()}
    runs: dict[str, list] = {name: [] for name in fns}
    for _ in range(reps):
        for name, fn in fns.items():
            with _stages.recording() as log:
                t0 = time.perf_counter()
                out[name] = fn()
                dt = time.perf_counter() - t0
            stages: dict[str, float] = {}
            for stage_name, sec in log:
                stages[stage_name] = stages.get(stage_name, 0.0) + sec
            runs[name].append((dt, stages))
    res = {}
    for name, rs in runs.items():
        rs.sort(key=lambda r: r[0])
        ts = [r[0] for r in rs]
        res[name] = ({"median_s": statistics.median(ts), "min_s": ts[0], "max_s": ts[-1], "reps": reps,
                      "stages": rs[len(rs) // 2][1]}, out[name])
    return res


def bare_pair(eng, x: np.ndarray, size):
    """A bare ``rfftn`` + ``irfftn`` pair of ``x``'s channels (over the first four axes,
    batched over the channels) at ``size``: ``scipy.fft`` on the engine's threads, or
    ``cupyx.scipy.fft`` on the GPU (input on the device, result back on the host), or the
    engine's own transforms; no product, no crop."""
    axes = (0, 1, 2, 3)
    if eng.name == "scipy":
        import scipy.fft as sfft

        def run():
            X = sfft.rfftn(x, s=size, axes=axes, workers=eng.workers)
            return sfft.irfftn(X, s=size, axes=axes, workers=eng.workers)
    elif eng.name == "cupy":
        import cupyx.scipy.fft as cfft

        a = eng.upload(x)

        def run():
            return eng.download(cfft.irfftn(cfft.rfftn(a, s=size, axes=axes), s=size, axes=axes))
    else:
        a = eng.upload(np.ascontiguousarray(x))
        full = [slice(0, n) for n in size]

        def run():
            return eng.download(eng.irfftn(eng.rfftn(a, size), size, full))

    return run


def toolbox_times(mach) -> dict:
    """The toolbox rows of the earlier backends run on this machine, by shape."""
    p = RESULTS / f"backends-{slug(mach)}.json"
    if not p.exists():
        return {}
    d = json.loads(p.read_text())
    return {r["shape"]: {**r, "from": f"{p.name} ({r.get('run', d.get('date'))})"}
            for r in d.get("peer", []) if r["who"].startswith("toolbox")}


def main(argv=None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--sizes", nargs="+", default=["17x17x128x128x1", "17x17x300x300x1"])
    ap.add_argument("--engine", default="scipy", help="scipy (all cores), numpy, cupy, pyvkfft")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--toolbox-reps", type=int, default=3)
    ap.add_argument("--name", default="exact", help="result file name (exact-before, exact-gpu, ...)")
    ap.add_argument("--results", default=str(RESULTS))
    args = ap.parse_args(argv)
    progress.set_quiet(True)
    clock = RunClock()
    mach = machine()
    eng = fftengine.get_engine(args.engine)
    pb = design.Passband.from_dict(PASSBAND)
    kw = {} if args.engine == "scipy" else {"engine": eng}  # the default engine as a user gets it
    octave, toolbox = toolbox_available()
    earlier = {} if octave else toolbox_times(mach)
    clock.log(f"engine {eng!r}; toolbox: {'under ' + octave if octave else toolbox + '; earlier times: ' + str(sorted(earlier))}")
    folder = Path(tempfile.mkdtemp(prefix="gpulf-bench-exact-"))
    rows, profiles = [], []
    try:
        for sz in args.sizes:
            shape = tuple(int(v) for v in sz.split("x"))
            nt, ns, nv, nu, nc = shape
            lf = simulate.render(simulate.demo_scene(geometry={"views": [nt, ns], "size": [nv, nu],
                                                              "channels": nc})).observed
            K = fir.kernel_support(pb, (nt, ns))
            S = overlap.linear_size(shape[:4], K)
            H, HK = pb(shape[:4]), pb(K)
            exact = reference.filter_fft(lf.astype(np.float64), H.astype(np.float64), precision="double")
            exact_lin = reference.filter_fft(lf.astype(np.float64), HK.astype(np.float64), linear=True,
                                             precision="double")
            tb = None
            if octave:
                clock.log(f"{sz}: the toolbox under Octave ...")
                tb = run_toolbox(lf, args.toolbox_reps, folder, octave, toolbox)
                tb["from"] = "this run"
            elif sz in earlier:
                tb = earlier[sz]
            cases = [
                ("pair", "bare rfftn + irfftn of the channels", bare_pair(eng, lf, shape[:4]), None, None),
                ("circular (H given)", "reference.filter_fft(lf, H)",
                 lambda: reference.filter_fft(lf, H, **kw), exact, "pair"),
                ("design + filter", 'gpulf.filter(lf, pb, "circular")',
                 lambda: gpulf.filter(lf, pb, "circular", **kw), exact, "pair"),
                ("pair at S", f"bare rfftn + irfftn at the padded size {'x'.join(map(str, S))}",
                 bare_pair(eng, lf, S), None, None),
                ("linear (H given)", "reference.filter_fft(lf, pb(K), linear=True)",
                 lambda: reference.filter_fft(lf, HK, linear=True, **kw), exact_lin, "pair at S"),
            ]
            timings = interleaved({name: fn for name, _, fn, _, _ in cases}, args.reps)
            base = {name: timings[name][0]["median_s"] for name, *_ in cases}
            for name, what, _, want, vs in cases:
                t, out = timings[name]
                row = {"shape": sz, "case": name, "what": what, "engine": eng.name, **{k: t[k] for k in
                                                                                      ("median_s", "min_s", "max_s", "reps")}}
                if vs is not None:
                    row["ratio_to_baseline"] = t["median_s"] / base[vs]
                    row["baseline"] = vs
                    res = out.data if isinstance(out, gpulf.LightField) else out
                    row["max_abs_diff_vs_float64"] = float(np.abs(res.astype(np.float64) - want).max())
                    if tb is not None and name != "linear (H given)":
                        O = tb.get("output")
                        if O is not None:
                            row["max_abs_diff_vs_toolbox"] = float(np.abs(res[..., 0].astype(np.float64) - O).max())
                        if name == "design + filter":
                            row["toolbox_s"] = tb["total_median_s"]
                            row["toolbox_over_gpulf"] = tb["total_median_s"] / t["median_s"]
                            row["toolbox_from"] = tb["from"]
                    profiles.append({"shape": sz, "case": name, "total_s": t["median_s"], "stages": t["stages"]})
                clock.log(f"{sz} {name}: {t['median_s']:.4f} s" + (f" = {row['ratio_to_baseline']:.2f} x {vs}"
                                                                   if vs else ""))
                rows.append(row)
            if tb is not None:
                rows.append({"shape": sz, "case": "toolbox", "what": tb["who"], "engine": "Octave FFTW",
                             "median_s": tb["total_median_s"], "min_s": tb.get("total_min_s"),
                             "max_s": tb.get("total_max_s"), "reps": tb.get("reps"), "toolbox_from": tb["from"],
                             "design_s": tb["design_median_s"], "filter_s": tb["filter_median_s"]})
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    meta = {"machine": mach, "engine": eng.describe(), "passband": PASSBAND, "date": time.strftime("%Y-%m-%d %H:%M:%S"),
            **clock.summary(), "profiles": profiles}
    table = summary(rows, profiles, meta)
    write_results(args.name, rows, meta, table, Path(args.results))
    print(table)
    return 0


def summary(rows, profiles, meta) -> str:
    m = meta["machine"]
    la = meta["load_average_start_end"]
    head = (f"Machine: {m['cpu']}, {m['cores']} cores; numpy {m['numpy']}, scipy {m['scipy']}; engine "
            f"{meta['engine']}; load average {la[0]:.1f} at the start, {la[1]:.1f} at the end. Median of the timed "
            "runs after a warm-up; every ratio is to a baseline of this run.")
    cols = ["shape", "case", "median_s", "min_s", "max_s", "baseline", "ratio_to_baseline", "toolbox_over_gpulf",
            "max_abs_diff_vs_toolbox", "max_abs_diff_vs_float64", "toolbox_from"]
    table = markdown(rows, cols, {"median_s": ".4f", "min_s": ".4f", "max_s": ".4f", "ratio_to_baseline": ".2f",
                                  "toolbox_over_gpulf": ".1f", "max_abs_diff_vs_toolbox": ".1e",
                                  "max_abs_diff_vs_float64": ".1e"})
    lines = [head, "", table, "", "Stage profile (seconds of the median run; stages as the code marks them):", ""]
    for p in profiles:
        parts = ", ".join(f"{k} {v:.4f}" for k, v in sorted(p["stages"].items(), key=lambda kv: -kv[1]))
        rest = p["total_s"] - sum(p["stages"].values())
        lines.append(f"- {p['shape']} {p['case']} ({p['total_s']:.4f} s): {parts}; unmarked {rest:.4f}")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
