"""Angular boundary treatments measured against each other: what gpulf.filter reads beyond the
edge views (:mod:`gpulf.boundary`), chosen by this comparison.

Treatments:

- ``zero``: zero padding, normalised (the linear filter of the toolbox's border handling);
- ``reflect``: the grid mirrored about its edges;
- ``slope``: mirrored and displaced along the passband's central slope (gpulf's default);
- ``circular``: the passband designed at the light field's own angular size and applied
  circularly (the toolbox's ``LFFilt4DFFT``, :func:`gpulf.reference.filter_fft`): edge views
  wrap onto the opposite edge;
- ``window``: ``circular`` with an angular window as the sample weight (``sin^2`` over t and
  s, normalised filtering), which de-weights the edge views instead of wrapping them fully.

Three measurements:

1. **Passthrough**: content inside the passband must come back intact. A clean textured plane
   at slope 0 through a hyperfan of slopes -0.2..0.2 (the case of issue 17), and at slope
   0.6 through a hyperfan of 0.4..0.8; PSNR against the input over all views and over the
   edge views (first and last row and column).
2. **Denoising**: the light fields of bench/real_data.py at 14 dB input (crops ``--crop``,
   synthetic scenes 9x9x``--synthetic-size``), a hyperfan with its spatial band tuned by
   SURE *for that treatment* (``gpulf.tune.auto(boundary=...)``: the circular and windowed
   filters on the circular objective), applied with it; PSNR over all views, of the centre
   view and of the edge views, with the tuning and filtering times.
3. **Cost**: one filtering of a 9x9x128x128x3 and a 10x10x128x128x3 light field by each
   treatment, ``gpulf.filter`` frequency and hybrid methods, best of ``--repeat``, as a ratio
   to ``zero`` measured in the same run.

``--parts`` runs a subset; the result file then holds only those parts (``-partial``).

Writes ``bench/results/boundary-<machine>.{md,json}``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _common import machine  # noqa: E402
from _common import slug as machine_slug  # noqa: E402
from real_data import DATA, NAMES, load  # noqa: E402  (the same light fields)

import gpulf  # noqa: E402
from gpulf import metrics, reference, simulate, tune  # noqa: E402
from gpulf.design import passband  # noqa: E402

MODES = ("zero", "reflect", "slope", "circular", "window")


def _psnr(a, b) -> float:
    return float(metrics.psnr(a, b))


def _edges(a: np.ndarray) -> np.ndarray:
    """The edge views: first and last row and column of the grid, each once."""
    nt, ns = a.shape[:2]
    keep = np.zeros((nt, ns), bool)
    keep[[0, -1], :] = True
    keep[:, [0, -1]] = True
    return a[keep]


def _window(shape) -> np.ndarray:
    nt, ns, nv, nu = shape[:4]
    wt = np.sin(np.pi * (np.arange(nt) + 0.5) / nt) ** 2
    ws = np.sin(np.pi * (np.arange(ns) + 0.5) / ns) ** 2
    return np.broadcast_to((wt[:, None] * ws[None, :])[:, :, None, None], (nt, ns, nv, nu)).astype(np.float32)


def apply(x: np.ndarray, pb, mode: str) -> np.ndarray:
    if mode == "circular":
        return reference.filter_fft(x, pb(x.shape))
    if mode == "window":
        return reference.filter_fft(x, pb(x.shape), _window(x.shape))
    return gpulf.filter(x, pb, method="frequency", boundary=mode)


def scores(y: np.ndarray, ref: np.ndarray) -> dict:
    return {"psnr": _psnr(y, ref), "psnr_cv": _psnr(metrics.central_view(y), metrics.central_view(ref)),
            "psnr_edge": _psnr(_edges(y), _edges(ref))}


def passthrough() -> list[dict]:
    cases = [
        ("plane at 0 through hyperfan -0.2..0.2", 0.0, passband("hyperfan", slope1=-0.2, slope2=0.2, bw=0.05,
                                                               hypercone_bw=0.03)),
        ("plane at 0.6 through hyperfan 0.4..0.8", 0.6, passband("hyperfan", slope1=0.4, slope2=0.8, bw=0.05,
                                                                hypercone_bw=0.03)),
    ]
    rows = []
    for label, slope, pb in cases:
        lf = simulate.plane_lf((9, 9, 96, 96), slope, seed=3, contrast=0.2)
        for mode in MODES:
            apply(lf[:, :, :16, :16], pb, mode)  # warm-up (plans, FFT caches)
            t0 = time.perf_counter()
            y = apply(lf, pb, mode)
            dt = time.perf_counter() - t0
            r = {"case": label, "mode": mode, **scores(y, lf), "filter_s": dt}
            rows.append(r)
            print(f"  {label:40s} {mode:9s} all {r['psnr']:7.1f}  edge {r['psnr_edge']:7.1f}  {dt:5.2f} s", flush=True)
    return rows


def denoising(args) -> list[dict]:
    rows = []
    for case in load(Path(args.data), args.light_fields, args.crop, args.synthetic_size):
        ref = case.data
        noisy = (ref + 10 ** (-14 / 20) * np.random.default_rng(0).standard_normal(ref.shape)).astype(np.float32)
        for mode in MODES:
            t0 = time.perf_counter()
            res = tune.auto(noisy, "hyperfan", boundary="circular" if mode in ("circular", "window") else mode)
            t_tune = time.perf_counter() - t0
            t0 = time.perf_counter()
            y = apply(noisy, res.passband, mode)
            t_filter = time.perf_counter() - t0
            r = {"light_field": case.name, "mode": mode, **scores(y, ref), "input_psnr": _psnr(noisy, ref),
                 "tune_s": t_tune, "filter_s": t_filter, "params": res.params}
            rows.append(r)
            print(f"  {case.name:16s} {mode:9s} all {r['psnr']:6.2f}  centre {r['psnr_cv']:6.2f}  edge "
                  f"{r['psnr_edge']:6.2f}  tune {t_tune:5.0f} s  filter {t_filter:5.2f} s  {res.passband.describe()}",
                  flush=True)
    return rows


def cost(repeat: int) -> list[dict]:
    pb = passband("hyperfan", slope1=0.4, slope2=0.8, bw=0.05, hypercone_bw=0.03, spatial_bw=0.3)
    rows = []
    for shape in ((9, 9, 128, 128, 3), (10, 10, 128, 128, 3)):
        x = np.random.default_rng(1).random(shape).astype(np.float32)
        for method in ("frequency", "hybrid"):
            base = None
            for mode in MODES:
                if mode in ("circular", "window") and method == "hybrid":
                    continue
                apply(x[:, :, :16, :16], pb, mode)  # warm-up
                best = np.inf
                for _ in range(repeat):
                    t0 = time.perf_counter()
                    if mode in ("circular", "window"):
                        apply(x, pb, mode)
                    else:
                        gpulf.filter(x, pb, method=method, boundary=mode)
                    best = min(best, time.perf_counter() - t0)
                base = best if mode == "zero" else base
                rows.append({"shape": "x".join(map(str, shape)), "method": method if mode not in ("circular", "window")
                             else "filter_fft", "mode": mode, "seconds": best, "vs_zero": best / base})
                print(f"  {rows[-1]['shape']:16s} {rows[-1]['method']:10s} {mode:9s} {best:7.2f} s  "
                      f"x{best / base:5.2f} of zero", flush=True)
    return rows


def markdown(pt: list[dict], dn: list[dict], meta: dict, co: list[dict] | None = None) -> str:
    m = meta["machine"]
    lines = [
        "# Angular boundary treatments",
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores; gpulf {m['gpulf']} (commit {meta['git_head']}). {meta['date']}; "
        f"load average {meta['load_start']} at the start, {meta['load_end']} at the end.",
        "",
    ]
    if pt:
        lines += ["Passthrough (clean input, 9x9x96x96): PSNR (dB) against the input, all views / edge views; "
                  "filter time (s).", "", "| case | " + " | ".join(MODES) + " |", "|---|" + "---|" * len(MODES)]
    for case in dict.fromkeys(r["case"] for r in pt):
        cells = []
        for mode in MODES:
            r = next(x for x in pt if x["case"] == case and x["mode"] == mode)
            cells.append(f"{min(r['psnr'], 999):.1f} / {min(r['psnr_edge'], 999):.1f} ({r['filter_s']:.2f} s)")
        lines.append(f"| {case} | " + " | ".join(cells) + " |")
    if dn:
        lines += ["", "Denoising at 14 dB input, hyperfan tuned by SURE for each treatment: PSNR all views / centre "
                  "view / edge views (dB); tune + filter time (s). **Bold**: best over all views.", "",
                  "| light field | " + " | ".join(MODES) + " |", "|---|" + "---|" * len(MODES)]
    for lf in dict.fromkeys(r["light_field"] for r in dn):
        res = {mode: next(x for x in dn if x["light_field"] == lf and x["mode"] == mode) for mode in MODES}
        best = max(MODES, key=lambda k: res[k]["psnr"])
        cells = []
        for mode in MODES:
            r = res[mode]
            c = f"{r['psnr']:.2f} / {r['psnr_cv']:.2f} / {r['psnr_edge']:.2f} ({r['tune_s']:.0f} + {r['filter_s']:.1f} s)"
            cells.append(f"**{c}**" if mode == best else c)
        lines.append(f"| {lf} | " + " | ".join(cells) + " |")
    if co:
        lines += ["", f"Cost: one filtering (best of {meta['repeat']}), seconds and ratio to `zero` in the same run; "
                  "a hyperfan 0.4..0.8, bw 0.05, hypercone_bw 0.03, spatial_bw 0.3.", "",
                  "| light field | method | " + " | ".join(MODES) + " |", "|---|---|" + "---|" * len(MODES)]
        for shape, method in dict.fromkeys((r["shape"], r["method"]) for r in co):
            cells = []
            for mode in MODES:
                r = next((x for x in co if x["shape"] == shape and x["method"] == method and x["mode"] == mode), None)
                cells.append("-" if r is None else f"{r['seconds']:.2f} s (x{r['vs_zero']:.2f})")
            lines.append(f"| {shape} | {method} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--data", default=str(DATA))
    ap.add_argument("--crop", type=int, default=96, help="central crop of the real views, pixels")
    ap.add_argument("--synthetic-size", type=int, default=64)
    ap.add_argument("--light-fields", nargs="+", default=list(NAMES), choices=NAMES)
    ap.add_argument("--parts", nargs="+", default=["passthrough", "denoising", "cost"],
                    choices=("passthrough", "denoising", "cost"))
    ap.add_argument("--repeat", type=int, default=3, help="cost: best of N")
    ap.add_argument("--machine", default=None)
    ap.add_argument("--results", default=str(ROOT / "bench" / "results"))
    args = ap.parse_args(argv)
    import subprocess

    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    info = machine()
    load_start = [round(x, 2) for x in os.getloadavg()]
    pt = passthrough() if "passthrough" in args.parts else []
    dn = denoising(args) if "denoising" in args.parts else []
    co = cost(args.repeat) if "cost" in args.parts else []
    meta = {"machine": info, "git_head": head.stdout.strip(), "date": time.strftime("%Y-%m-%d %H:%M:%S"),
            "load_start": load_start, "load_end": [round(x, 2) for x in os.getloadavg()], "crop": args.crop,
            "synthetic_size": args.synthetic_size, "repeat": args.repeat, "parts": args.parts}
    out = Path(args.results)
    out.mkdir(parents=True, exist_ok=True)
    name = (args.machine or machine_slug(info)) + ("-partial" if len(args.parts) < 3 else "")
    stem = out / f"boundary-{name}"
    with open(f"{stem}.json", "w") as f:
        json.dump({"meta": meta, "passthrough": pt, "denoising": dn, "cost": co}, f, indent=2, default=str)
    md = markdown(pt, dn, meta, co)
    Path(f"{stem}.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
