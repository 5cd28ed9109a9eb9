"""The exported C renderer (`gpulf export`): accuracy per precision, time, binary size, memory, Arm.

For the demo scene at 9x9x128x128x3 (as bench/accuracy_vs_time.py), quantised to uint8 as a
camera would deliver it, and its hyperfan (slopes 0 to 1.4, bw 0.05, hypercone bw 0.03), the
largest 5 % and 2 % of the canonical kernel's taps are exported at float32, float16 and int16
and built with gcc (``-std=c99 -O3``, and ``-O3 -march=native``). For the centre view:

- accuracy: PSNR and max error against the EXACT filter (float64, all taps:
  ``reference.filter_fft(linear=True, precision="double")``), and against the same kept taps
  summed in float64 (the precision's own cost), both clamped to [0, 1];
- time: single-thread time per view (median and min of ``--reps`` in-process renders after a
  warm-up, ``gpulf_render --repeat``: reading the rows from the page cache included; on a
  shared machine the min is the steadier figure), against gpulf's OpenCL kernel
  on the same CPU (``Renderer.render_slice``, PoCL limited to one thread by
  ``POCL_MAX_PTHREAD_COUNT=1``: the baseline of every ratio; and on all cores), and the
  exported OpenCL host ``gpulf_cl`` (``convolve_views``) on the one-thread PoCL, all in this run;
- size: text + data of ``gpulf_render.o`` (the renderer and its tap tables: what a firmware
  links) and the stripped executables (x86-64 dynamic, aarch64 static);
- Arm: the aarch64 build (``aarch64-linux-gnu-gcc -O3 -static``) under ``qemu-aarch64``: its
  output against the x86-64 build's and its time, an emulator's, not an Arm CPU's;
- memory: the renderer's peak resident set (VmHWM) and workspace for Nv = 128 to 2048 rows
  (Nu = 128, 3 channels, uint8, 5 % of the taps) against the light field's size.

Prints markdown tables, writes ``bench/results/embedded-<machine>.{csv,json,md}``.

    python bench/embedded.py            # about 5 minutes on 2 cores
    python bench/embedded.py --quick    # seconds: a check, not a benchmark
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
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import RunClock, machine, markdown, parser, timeit, write_results  # noqa: E402

import gpulf  # noqa: E402
from gpulf import design, fir, metrics, progress, reference, simulate  # noqa: E402
from gpulf.export import PRECISIONS, export, toolchain  # noqa: E402
from gpulf.precision import sample_bits  # noqa: E402

PASSBAND = {"kind": "hyperfan", "slope1": 0.0, "slope2": 1.4, "bw": 0.05, "hypercone_bw": 0.03}
FRACTIONS = (0.05, 0.02)
FLAGS = {"O3": "-std=c99 -O3", "O3-native": "-std=c99 -O3 -march=native"}
MEMORY_ROWS = (128, 512, 2048)


def child_opencl(args) -> None:
    """In a fresh process (PoCL reads its thread limit at start): time render_slice."""
    from gpulf.ops import Renderer

    progress.set_quiet(True)
    lf = np.load(args.input)
    taps = fir.Taps.load(args.taps_file)
    r = Renderer(lf, backend="opencl")
    view = tuple(args.view)
    tm = timeit(lambda: r.render_slice(taps, view), args.reps, warmup=1)
    print(json.dumps({**tm, "device": r.backend.label, "rows": r.backend.rows, "block": r.backend.block,
                      "lanes": getattr(r.backend, "lanes", None)}))


def opencl_time(lf_file: Path, taps: fir.Taps, view, reps: int, threads: int | None, tmp: Path) -> dict:
    taps_file = tmp / "taps.npz"
    taps.save(taps_file)
    env = {**os.environ, "GPULF_QUIET": "1"}
    if threads:
        env["POCL_MAX_PTHREAD_COUNT"] = str(threads)
    cmd = [sys.executable, __file__, "--child-opencl", "--input", str(lf_file), "--taps-file", str(taps_file),
           "--view", *map(str, view), "--reps", str(reps)]
    p = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if p.returncode != 0:
        raise RuntimeError(f"OpenCL child failed:\n{p.stderr[-3000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def timing(stderr: str) -> dict:
    return json.loads(stderr.strip().splitlines()[-1])


def section_sizes(tool: str, obj: Path) -> int:
    """text + data of an object file (binutils ``size``)."""
    out = subprocess.run([tool, str(obj)], capture_output=True, text=True, check=True).stdout.splitlines()
    text, data = (int(x) for x in out[1].split()[:2])
    return text + data


def stripped_size(tool: str, binary: Path) -> int:
    copy = binary.with_suffix(".stripped")
    shutil.copyfile(binary, copy)
    subprocess.run([tool, str(copy)], check=True)
    return copy.stat().st_size


def scores(img: np.ndarray, ref: np.ndarray, prefix: str) -> dict:
    ref = np.clip(ref, 0, 1)
    return {f"psnr_{prefix}": metrics.psnr(img, ref), f"maxerr_{prefix}": float(np.abs(img - ref).max())}


def run(args) -> None:
    progress.set_quiet(True)
    clock = RunClock()
    log = clock.log
    mach = machine()
    need = {"gcc": toolchain.find("gcc"), "make": toolchain.find("make"), "size": toolchain.find("size"),
            "strip": toolchain.find("strip")}
    missing = [k for k, v in need.items() if not v]
    if missing:
        raise SystemExit(f"embedded.py needs {', '.join(missing)}")
    arm = all(toolchain.find(t) for t in (toolchain.CROSS_CC, toolchain.EMULATOR, "aarch64-linux-gnu-size",
                                          "aarch64-linux-gnu-strip"))
    cl_host = toolchain.pocl_library() is not None and Path("/usr/include/CL/cl.h").is_file()
    views, size, chans = args.views, args.size, args.channels
    rnd = simulate.render(simulate.demo_scene(geometry={"views": [views, views], "size": [size, size], "channels": chans}))
    lf = np.round(np.clip(rnd.observed, 0, 1) * 255).astype(np.uint8)
    pb = design.Passband.from_dict(PASSBAND)
    K = fir.kernel_support(pb, (views, views))
    canonical = fir.design(pb, support=K)
    ct = ((views - 1) // 2, (views - 1) // 2)
    log(f"light field {lf.shape} uint8, support {K}, {len(canonical)} taps; exact filter ...")
    exact = reference.filter_fft(lf, pb(K), linear=True, precision="double", clamp=False)[ct]
    res: dict = {"machine": mach, "args": vars(args), "passband": PASSBAND, "support": K,
                 "date": time.strftime("%Y-%m-%d %H:%M:%S"), "light_field": list(lf.shape), "dtype": "uint8"}
    rows, size_rows, mem_rows = [], [], []
    tmp = Path(tempfile.mkdtemp(prefix="gpulf-embedded-"))
    try:
        lf_file = tmp / "lf.npy"
        np.save(lf_file, lf)
        for frac in args.fractions:
            taps = canonical.keep(fraction=frac)
            same = gpulf.render_slice(lf, taps, ct, backend="numpy", precision="double", clamp=False)
            base = opencl_time(lf_file, taps, ct, args.reps, 1, tmp)
            allc = opencl_time(lf_file, taps, ct, args.reps, None, tmp)
            log(f"{frac:.0%}: {len(taps)} taps; gpulf OpenCL 1 thread {base['median_s']:.3f} s, "
                f"all cores {allc['median_s']:.3f} s")
            common = {"fraction": frac, "taps_kept": len(taps), "baseline_s": base["median_s"]}
            kernel_img = gpulf.render_slice(lf, taps, ct, backend="opencl")
            kernel_scores = {**scores(kernel_img, exact, "exact"), **scores(kernel_img, same, "same_taps")}
            rows.append({**common, "renderer": "gpulf OpenCL (render_slice), 1 thread", "precision": "float32",
                         "flags": "PoCL", "time_s": base["median_s"], "min_s": base["min_s"], "ratio_vs_baseline": 1.0,
                         "ratio_min": 1.0, **kernel_scores,
                         "load_1min": os.getloadavg()[0]})
            rows.append({**common, "renderer": f"gpulf OpenCL (render_slice), {os.cpu_count()} threads",
                         "precision": "float32", "flags": "PoCL", "time_s": allc["median_s"],
                         "min_s": allc["min_s"], "ratio_vs_baseline": base["median_s"] / allc["median_s"],
                         "ratio_min": base["min_s"] / allc["min_s"], "load_1min": os.getloadavg()[0]})
            for p in PRECISIONS:
                e = export(tmp / f"{p}-{frac}", taps, precision=p)
                outputs = {}
                for flag_name, flags in FLAGS.items():
                    binary = toolchain.build(e.path, cflags=flags)
                    img, err = toolchain.render(binary, lf, ct, args=["--time", "--repeat", str(args.reps + 1)])
                    t = timing(err)
                    med = statistics.median(t["render_s"][1:])  # the first render warms the caches
                    outputs[flag_name] = img
                    rows.append({**common, "renderer": "gpulf_render (C99)", "precision": p, "flags": flags,
                                 "taps_stored": len(e.stored), "weight_shift": e.stored.shift,
                                 "sample_bits": sample_bits(e.stored, "uint8") or None, "time_s": med,
                                 "min_s": min(t["render_s"][1:]), "ratio_vs_baseline": base["median_s"] / med,
                                 "ratio_min": base["min_s"] / min(t["render_s"][1:]),
                                 "workspace_bytes": t["workspace_bytes"], "peak_rss_bytes": t["peak_rss_bytes"],
                                 **scores(img, exact, "exact"), **scores(img, same, "same_taps"),
                                 "load_1min": os.getloadavg()[0]})
                    r = rows[-1]
                    log(f"  {p:7s} {flag_name:9s}: {med:.3f} s ({r['ratio_vs_baseline']:.2f}x the 1-thread OpenCL), "
                        f"{r['psnr_exact']:.1f} dB vs exact, {r['psnr_same_taps']:.1f} dB vs the same taps")
                    if flag_name == "O3":
                        size_rows.append({"fraction": frac, "taps": len(e.stored), "precision": p, "target": "x86-64",
                                          "object_text_data": section_sizes("size", e.path / "gpulf_render.o"),
                                          "executable_stripped": stripped_size("strip", binary), "linking": "dynamic"})
                assert np.array_equal(outputs["O3"], outputs["O3-native"]) or p != "int16"
                if p == "float32" and cl_host:
                    binary = toolchain.build(e.path, cflags=FLAGS["O3"], target="gpulf_cl")
                    env = {**toolchain.pocl_env(tmp), "POCL_MAX_PTHREAD_COUNT": "1"}
                    img, err = toolchain.render(binary, lf, ct, env=env, args=["--time", "--repeat", str(args.reps + 1)])
                    kernel_s = timing(err)["kernel_s"][1:]
                    med = statistics.median(kernel_s)
                    rows.append({**common, "renderer": "gpulf_cl (exported OpenCL host, convolve_views), 1 thread",
                                 "precision": "float32", "flags": "PoCL", "time_s": med, "min_s": min(kernel_s),
                                 "ratio_vs_baseline": base["median_s"] / med, "ratio_min": base["min_s"] / min(kernel_s),
                                 **scores(img, exact, "exact"),
                                 **scores(img, same, "same_taps"), "load_1min": os.getloadavg()[0]})
                    log(f"  gpulf_cl 1 thread: {med:.3f} s, {rows[-1]['psnr_exact']:.1f} dB vs exact")
                if arm:
                    binary = toolchain.build(e.path, cc=toolchain.CROSS_CC, cflags=FLAGS["O3"], ldflags="-static")
                    img, err = toolchain.render(binary, lf, ct, emulator=toolchain.EMULATOR,
                                                args=["--time", "--repeat", "2"])
                    t = timing(err)
                    rows.append({**common, "renderer": "gpulf_render aarch64 under qemu-aarch64 (emulated)",
                                 "precision": p, "flags": FLAGS["O3"] + " -static", "time_s": min(t["render_s"]),
                                 "ratio_vs_baseline": base["median_s"] / min(t["render_s"]),
                                 "max_diff_vs_x86": float(np.abs(img - outputs["O3"]).max()),
                                 **scores(img, exact, "exact"), "load_1min": os.getloadavg()[0]})
                    log(f"  {p} aarch64/qemu: {min(t['render_s']):.3f} s, max diff vs x86-64 "
                        f"{rows[-1]['max_diff_vs_x86']:.3g}")
                    size_rows.append({"fraction": frac, "taps": len(e.stored), "precision": p, "target": "aarch64",
                                      "object_text_data": section_sizes("aarch64-linux-gnu-size", e.path / "gpulf_render.o"),
                                      "executable_stripped": stripped_size("aarch64-linux-gnu-strip", binary),
                                      "linking": "static"})
        # memory against Nv: the light field grows, the renderer's peak does not
        taps = canonical.keep(fraction=args.fractions[0])
        for p in PRECISIONS:
            e = export(tmp / f"mem-{p}", taps, precision=p)
            binary = toolchain.build(e.path, cflags=FLAGS["O3"])
            for nv in args.memory_rows:
                big = np.tile(lf, (1, 1, math.ceil(nv / size), 1, 1))[:, :, :nv]  # the scene repeated downwards
                _, err = toolchain.render(binary, big, ct, args=["--time"])
                t = timing(err)
                mem_rows.append({"precision": p, "shape": "x".join(map(str, big.shape)), "nv": nv,
                                 "light_field_bytes": big.nbytes, "workspace_bytes": t["workspace_bytes"],
                                 "peak_rss_bytes": t["peak_rss_bytes"], "time_s": t["render_s"][0],
                                 "load_1min": os.getloadavg()[0]})
                log(f"  memory {p} Nv={nv}: light field {big.nbytes / 2**20:.1f} MiB, peak RSS "
                    f"{t['peak_rss_bytes'] / 2**20:.2f} MiB, workspace {t['workspace_bytes'] / 2**20:.2f} MiB")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    res.update(clock.summary(), sizes=size_rows, memory=mem_rows, arm_available=arm, opencl_host_available=cl_host)
    fmt = {"time_s": ".3f", "min_s": ".3f", "ratio_vs_baseline": ".2f", "ratio_min": ".2f", "psnr_exact": ".1f", "psnr_same_taps": ".1f",
           "maxerr_exact": ".2e", "maxerr_same_taps": ".2e", "max_diff_vs_x86": ".2g"}
    table = "\n\n".join([
        markdown(rows, ["fraction", "taps_kept", "renderer", "precision", "flags", "sample_bits", "time_s", "min_s",
                        "ratio_vs_baseline", "ratio_min", "psnr_exact", "psnr_same_taps", "maxerr_exact", "max_diff_vs_x86"], fmt),
        markdown(size_rows, ["fraction", "taps", "precision", "target", "object_text_data", "executable_stripped",
                             "linking"]),
        markdown(mem_rows, ["precision", "shape", "light_field_bytes", "workspace_bytes", "peak_rss_bytes", "time_s"],
                 {"time_s": ".2f"}),
    ])
    print(table)
    name = "embedded-quick" if args.quick else "embedded"
    stem = write_results(name, rows, res, table)
    log(f"wrote {stem}.{{csv,json,md}}")


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--views", type=int, default=9)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--channels", type=int, default=3)
    ap.add_argument("--reps", type=int, default=3, help="timed renders per point (median; default 3)")
    ap.add_argument("--fractions", type=float, nargs="+", default=list(FRACTIONS))
    ap.add_argument("--memory-rows", type=int, nargs="+", default=list(MEMORY_ROWS))
    ap.add_argument("--quick", action="store_true", help="3x3x32x32x3, one repetition: a check")
    ap.add_argument("--child-opencl", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--input", help=argparse.SUPPRESS)
    ap.add_argument("--taps-file", help=argparse.SUPPRESS)
    ap.add_argument("--view", type=int, nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child_opencl:
        child_opencl(args)
        return
    if args.quick:
        args.views, args.size, args.reps, args.memory_rows = 3, 32, 1, [32, 128]
    run(args)


if __name__ == "__main__":
    main()
