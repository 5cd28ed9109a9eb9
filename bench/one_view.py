"""One view against the whole light field, on this machine: what a user of ``gpulf render``
pays for one view against ``gpulf filter``.

For each light field size (default 10x10x256x256x3 and 17x17x512x512x3: the demo scene
rendered at 128x128 per view and tiled in (v, u), noisy input) and the demo's hyperfan
(slopes 0..1.4, bandwidth 0.05, hypercone 0.03):

- the baseline: ``gpulf.filter(lf, passband)`` of every view (method auto), passband design
  included;
- one view (the centre) by ``gpulf.render_slice(lf, passband, method=...)``, design included:
  the exact slice FFT, the spatial kernels at the smallest kept fraction that reaches 40 dB
  against the exact view, and ``auto`` (what ``gpulf render`` runs), with the method it chose;
- a further view from a ``Renderer`` that keeps the view spectra;
- the same two commands as a user types them (``gpulf filter``, ``gpulf render``), wall time
  of the whole process on an ``.npy`` input.

Every ratio is to the baseline measured in the same run. Writes
``bench/results/one_view-<machine>.{csv,json,md}``.

    python bench/one_view.py              # about 5 minutes on 2 cores
    python bench/one_view.py --sizes 10x256
"""

from __future__ import annotations

import os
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
from gpulf import design, metrics, progress, simulate  # noqa: E402
from gpulf.ops import Renderer  # noqa: E402

PB = dict(slope1=0.0, slope2=1.4, bw=0.05, hypercone_bw=0.03)
FRACTIONS = (0.001, 0.002, 0.005, 0.01, 0.02, 0.05)


def scene(views: int, size: int) -> np.ndarray:
    sc = simulate.demo_scene(geometry={"views": [views, views], "size": [128, 128], "channels": 3})
    lf = simulate.render(sc).observed
    k = size // 128
    return np.ascontiguousarray(np.tile(lf, (1, 1, k, k, 1))) if k > 1 else lf


def cli(args: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "gpulf", *args, "--quiet"], check=True, capture_output=True)
    return time.perf_counter() - t0


def bench_size(views: int, size: int, reps: int, clock: RunClock) -> list[dict]:
    lf = scene(views, size)
    pb = design.passband("hyperfan", **PB)
    c = ((views - 1) // 2,) * 2
    rows = []
    base, ref = timeit(lambda: gpulf.filter(lf, pb), reps=reps, warmup=0, result=True)
    b = base["median_s"]
    rows.append({"size": f"{views}x{views}x{size}x{size}x3", "what": "gpulf.filter, every view (auto)", **base,
                 "ratio_to_filter": 1.0, "psnr_exact": None})
    exact = gpulf.render_slice(lf, pb, c, method="fft", clamp=False)
    clock.log(f"{views}x{size}: baseline {b:.2f} s")

    def one(label, **kw):
        tm, img = timeit(lambda: gpulf.render_slice(lf, pb, c, return_info=True, **kw), reps=reps, warmup=1,
                         result=True)
        img, info = img
        rows.append({"size": rows[0]["size"], "what": label, **tm, "ratio_to_filter": b / tm["median_s"],
                     "method": info["method"], "psnr_exact": metrics.psnr(np.clip(exact, 0, 1), img)})

    one("render_slice exact (fft), design included", method="fft")
    keep = None
    for f in sorted(FRACTIONS, reverse=True):  # the smallest fraction from which all larger reach 40 dB
        img = gpulf.render_slice(lf, pb, c, method="spatial", keep=f, clamp=False)
        if metrics.psnr(exact, img) < 40:
            break
        keep = f
    if keep is not None:
        one(f"render_slice spatial, {keep:.1%} of the taps (>= 40 dB)", method="spatial", keep=keep)
    one("render_slice auto (what gpulf render runs)", keep=keep)
    r = Renderer(lf, upload=False)
    r.render_slice(pb, c, method="fft")
    tm = timeit(lambda: r.render_slice(pb, (c[0], c[1] + 1), method="fft"), reps=reps)
    rows.append({"size": rows[0]["size"], "what": "Renderer, a further view (fft, spectra resident)", **tm,
                 "ratio_to_filter": b / tm["median_s"], "method": "fft", "psnr_exact": None})
    clock.log(f"{views}x{size}: one view done")
    with tempfile.TemporaryDirectory() as d:
        src = os.path.join(d, "lf.npy")
        np.save(src, lf)
        opts = ["--hyperfan", "0", "1.4", "--bw", "0.05", "--hypercone-bw", "0.03"]
        f = cli(["filter", src, os.path.join(d, "out.npz"), *opts])
        v = cli(["render", src, os.path.join(d, "v.png"), *opts])
        rows.append({"size": rows[0]["size"], "what": "command: gpulf filter IN OUT.npz (whole process)", "median_s": f,
                     "reps": 1, "ratio_to_filter": None})
        rows.append({"size": rows[0]["size"], "what": "command: gpulf render IN OUT.png (whole process)", "median_s": v,
                     "reps": 1, "ratio_to_filter": f / v})
    clock.log(f"{views}x{size}: commands done")
    return rows


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--sizes", default="10x256,17x512", help="views x pixels per side (default 10x256,17x512)")
    ap.add_argument("--reps", type=int, default=3, help="timed repetitions (median reported)")
    ap.add_argument("--name", default="one_view", help="result file name")
    ap.add_argument("--out", default=None, help="result folder (default bench/results)")
    args = ap.parse_args()
    progress.set_quiet(True)
    clock = RunClock()
    rows = []
    for spec in args.sizes.split(","):
        v, n = (int(x) for x in spec.split("x"))
        rows += bench_size(v, n, args.reps, clock)
    meta = {"machine": machine(), "args": vars(args), "passband": PB, **clock.summary()}
    table = markdown(rows, ["size", "what", "median_s", "ratio_to_filter", "method", "psnr_exact"],
                     {"median_s": ".3f", "ratio_to_filter": ".1f", "psnr_exact": ".1f"})
    print(table)
    stem = write_results(args.name, rows, meta, table, args.out)
    print(f"wrote {stem}.json/.csv/.md")


if __name__ == "__main__":
    main()
