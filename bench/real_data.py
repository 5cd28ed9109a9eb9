"""Volumetric focus on real and synthetic light fields: the hyperfan family against the planar
passband, the 4D Gaussian and BM3D, every linear filter tuned without ground truth.

Inputs (real ones from ``../shared/data``, see its README; absent ones are skipped with a note):

- ``lytro-flowers-1``, ``lytro-flowers-2``: first-generation Lytro captures, 10x10 views, read
  as ``IMG_000N_{n}_{s}_{t}.png`` (the ``RR`` field steps ``s``: the README's measurement and
  tests/test_io.py), central ``--crop`` pixels (default 128), RGB;
- ``hci-antinous``: the HCI benchmark scene, 9x9 views, central ``--crop`` pixels, RGB;
- ``layers``, ``tilted``, ``occluder``: the synthetic scenes of bench/tuning.py at 9x9x96x96,
  grey (three textured planes at slopes 0, 0.7 and 1.4; a plane tilted from -0.5 to 1.5; the
  three planes behind an occluder at -1.5).

Each is degraded by white Gaussian noise at input PSNR 20, 14 and 10 dB (sigma 0.1, 0.2,
0.316; ``--levels``) and scored against the noise-free light field (for the Lytro captures the
capture itself, with its own noise and demosaicing artefacts).

Filters, each tuned by :func:`gpulf.tune.auto` (SURE with the noise level and slope range
estimated from the noisy light field: no ground truth) and applied by :func:`gpulf.filter`
(frequency method, the angular boundary ``slope``, output clamped to [0, 1]):

- ``hyperfan``: the hyperfan with its spatial band tuned (``spatial_bw``; none where none is
  better);
- ``hyperfan-nb``: the hyperfan without a spatial band (the toolbox's passband);
- ``plane``: the planar passband, spatial band tuned;
- ``gaussian``: the 4D Gaussian lowpass (one isotropic bandwidth), the paper's baseline;
- ``bm3d``: BM3D (the ``bm3d`` package, ``bm3d_rgb`` or ``bm3d``) on each view separately with
  the noise level the tuner estimated: the non-linear single-image denoiser a user would try
  instead. BM3D treats every view alike, so its error per view does not depend on the view;
  to keep the run short it runs on ``--bm3d-views`` views (default: every other view in t
  and s, corners and centre included) and its "all views" PSNR is over those.

Metrics: PSNR (peak 1) over all views and of the centre view. Times are wall seconds on this
machine: ``tune`` the whole tune.auto call, ``filter`` one gpulf.filter call, ``bm3d`` per view.

BM3D costs minutes per light field and does not depend on the tuner: ``--bm3d-from JSON`` takes
its rows (PSNR and time) from an earlier result file of the same seed, crop and BM3D views,
refused unless the tuner's noise estimate, which BM3D is given, is the one that run used.

Writes ``bench/results/real_data-<machine>.csv``, ``.json`` and ``.md`` (printed too;
``-quick``/``-partial`` appended for small runs, ``-<name>`` instead of ``-partial`` with
``--name``) and one contact sheet per light field at 14 dB,
``real_data-<machine>-<light field>.png``: reference, input, the filters' centre views.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _common import machine  # noqa: E402  (the benchmarks' shared machine description)
from _common import slug as machine_slug  # noqa: E402
from tuning import scenes as synthetic_scenes  # noqa: E402  (the tuning benchmark's scenes)

import gpulf  # noqa: E402
from gpulf import figures, io, metrics, simulate, tune  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
FILTERS = ("hyperfan", "hyperfan-nb", "plane", "gaussian", "bm3d")
#: The angular boundary every linear filter is tuned for and applied with (docs/boundary.md):
#: the most accurate treatment, asked for by name (gpulf.filter's default is "zero").
BOUNDARY = "slope"
LINEAR = {"hyperfan": ("hyperfan", True), "hyperfan-nb": ("hyperfan", False), "plane": ("plane", True),
          "gaussian": ("gaussian", False)}
LEVELS = (20.0, 14.0, 10.0)
REAL = ("lytro-flowers-1", "lytro-flowers-2", "hci-antinous")
SYNTHETIC = ("layers", "tilted", "occluder")
NAMES = REAL + SYNTHETIC


@dataclass
class Case:
    name: str
    kind: str  # "real" or "synthetic"
    data: np.ndarray  # clean (reference), (Nt, Ns, Nv, Nu, C) float32
    note: str


def _centre_crop(x: np.ndarray, size: int) -> np.ndarray:
    nv, nu = x.shape[2:4]
    sv, su = min(size, nv), min(size, nu)
    v0, u0 = (nv - sv) // 2, (nu - su) // 2
    return np.ascontiguousarray(x[:, :, v0:v0 + sv, u0:u0 + su])


def load(data: Path, names, crop: int, synth_size: int) -> list[Case]:
    out = []
    for name in names:
        if name.startswith("lytro"):
            if not (data / name).is_dir():
                print(f"real_data: {data / name} absent, skipped", file=sys.stderr)
                continue
            number = int(name[-1])
            x = io.read_views(data / name, f"IMG_{number:04d}_{{n}}_{{s}}_{{t}}.png").data
            out.append(Case(name, "real", _centre_crop(x, crop), f"Lytro capture, RR is s, crop {crop}"))
        elif name == "hci-antinous":
            if not (data / name).is_dir():
                print(f"real_data: {data / name} absent, skipped", file=sys.stderr)
                continue
            out.append(Case(name, "real", _centre_crop(io.read_hci(data / name).data, crop), f"HCI, crop {crop}"))
        else:
            spec = synthetic_scenes(9, synth_size)[name]
            out.append(Case(name, "synthetic", simulate.render(spec).clean.astype(np.float32),
                            f"bench/tuning.py scene, 9x9x{synth_size}x{synth_size}"))
    return out


def _psnr(a: np.ndarray, b: np.ndarray) -> float:
    return float(metrics.psnr(a, b))


def _scores(out: np.ndarray, ref: np.ndarray) -> dict:
    return {"psnr": _psnr(out, ref), "psnr_cv": _psnr(metrics.central_view(out), metrics.central_view(ref))}


def _bm3d_views(nt: int, ns: int, which: str) -> list[tuple[int, int]]:
    if which == "all":
        return [(t, s) for t in range(nt) for s in range(ns)]
    sub = {(t, s) for t in range(0, nt, 2) for s in range(0, ns, 2)}
    sub |= {(t, ns - 1) for t in range(0, nt, 2)} | {(nt - 1, s) for s in range(0, ns, 2)} | {(nt - 1, ns - 1)}
    sub.add(((nt - 1) // 2, (ns - 1) // 2))
    return sorted(sub)


def bm3d_per_view(noisy: np.ndarray, ref: np.ndarray, sigma: float, which: str) -> dict:
    """BM3D on each chosen view: PSNR over those views and of the centre view, seconds per view."""
    try:
        import bm3d
    except ImportError:
        return {"skipped": "the bm3d package is not installed (pip install 'gpulf[bench]')"}
    nt, ns = noisy.shape[:2]
    views = _bm3d_views(nt, ns, which)
    err, n = 0.0, 0
    cv = ((nt - 1) // 2, (ns - 1) // 2)
    t0 = time.perf_counter()
    centre = None
    for t, s in views:
        img = noisy[t, s].astype(np.float64)
        den = bm3d.bm3d_rgb(img, sigma) if img.shape[-1] == 3 else bm3d.bm3d(img[..., 0], sigma)[..., None]
        den = np.clip(den, 0, 1)
        e = float(((den - ref[t, s]) ** 2).sum())
        err, n = err + e, n + den.size
        if (t, s) == cv:
            centre = den
    per_view = (time.perf_counter() - t0) / len(views)
    return {"psnr": float(10 * np.log10(n / err)), "psnr_cv": _psnr(centre, ref[cv]), "views": len(views),
            "bm3d_s_per_view": per_view, "centre": centre}


def run_case(case: Case, level: float, args) -> tuple[list[dict], dict]:
    ref = case.data
    sigma = 10 ** (-level / 20)
    noisy = (ref + sigma * np.random.default_rng(args.seed).standard_normal(ref.shape)).astype(np.float32)
    base = {"light_field": case.name, "kind": case.kind, "level": level, "sigma": sigma,
            "shape": "x".join(map(str, ref.shape)), "input": _scores(noisy, ref)}
    rows, images = [], {"reference": metrics.central_view(ref), "input": metrics.central_view(noisy)}
    est_sigma = None
    for name in args.filters:
        if name == "bm3d" and args.bm3d_from is not None:
            rows.append(_reused_bm3d(args.bm3d_from, base, est_sigma))
        elif name == "bm3d":
            res = bm3d_per_view(noisy, ref, est_sigma if est_sigma is not None else tune.estimate_sigma(noisy),
                                args.bm3d_views)
            if "skipped" in res:
                print(f"  {case.name} {level:g} dB bm3d: {res['skipped']}", flush=True)
                continue
            images[name] = res.pop("centre")
            rows.append({**base, "filter": name, "psnr": res["psnr"], "psnr_cv": res["psnr_cv"],
                         "time_s": res["bm3d_s_per_view"], "bm3d_views": res["views"], "params": {"sigma": est_sigma}})
        else:
            family, spatial = LINEAR[name]
            t0 = time.perf_counter()
            budget = {} if args.refine_evaluations is None else {"refine_evaluations": args.refine_evaluations}
            res = tune.auto(noisy, family, spatial=spatial, boundary=BOUNDARY, **budget)
            t_tune = time.perf_counter() - t0
            est_sigma = res.noise.rms_sigma if res.noise is not None else est_sigma
            t0 = time.perf_counter()
            out = gpulf.filter(noisy, res.passband, method="frequency", boundary=BOUNDARY)
            t_filter = time.perf_counter() - t0
            sc = _scores(out, ref)
            images[name] = metrics.central_view(out)
            rows.append({**base, "filter": name, **sc, "tune_s": t_tune, "time_s": t_filter,
                         "params": res.params, "on_bound": res.on_bound, "predicted_psnr": res.predicted_psnr,
                         "sigma_est": est_sigma, "slopes_est": None if res.slopes is None else list(res.slopes.range)})
        r = rows[-1]
        print(f"  {case.name:16s} {level:4.0f} dB  {name:11s} all {r['psnr']:6.2f}  centre {r['psnr_cv']:6.2f}  "
              f"(input {base['input']['psnr']:5.2f})  {r['time_s']:6.2f} s  "
              f"{json.dumps(r.get('params'), default=str)} {r.get('on_bound') or ''}", flush=True)
    return rows, images


def _reused_bm3d(source: tuple[Path, dict], base: dict, est_sigma: float | None) -> dict:
    """The BM3D row of an earlier result file for the same light field, level and shape.

    BM3D depends only on the noisy input (same seed and crop, checked in :func:`main`) and on
    the noise level the tuner estimated, which the search does not change: that level must be
    the earlier one (to 1e-9) or the row is refused."""
    path, old = source
    r = _get(old["rows"], light_field=base["light_field"], level=base["level"], filter="bm3d")
    if r is None or r["shape"] != base["shape"]:
        raise SystemExit(f"real_data: {path} has no BM3D row for {base['light_field']} at {base['level']:g} dB "
                         f"of shape {base['shape']}")
    used = r["params"]["sigma"]
    if est_sigma is None or abs(used - est_sigma) > 1e-9:
        raise SystemExit(f"real_data: {path} ran BM3D on {base['light_field']} at {base['level']:g} dB with sigma "
                         f"{used}, this run estimates {est_sigma} (list bm3d after a linear filter)")
    return {**base, "filter": "bm3d", "psnr": r["psnr"], "psnr_cv": r["psnr_cv"], "time_s": r["time_s"],
            "bm3d_views": r["bm3d_views"], "params": r["params"], "reused_from": path.name}


def _sheet(images: dict, rows: list[dict]):
    names = ["reference", "input"] + [r["filter"] for r in rows if r["filter"] in images]
    labels = ["reference", f"input {rows[0]['input']['psnr_cv']:.2f} dB"] + [
        f"{r['filter']} {r['psnr_cv']:.2f} dB" for r in rows if r["filter"] in images]
    tiles = [images[n] for n in names]
    scale = max(1, 192 // tiles[0].shape[1])
    return figures.contact_sheet(tiles, labels, columns=len(tiles), scale=scale, text_scale=1)


def provenance() -> dict:
    """The commit and the digests of the sources the results depend on."""
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "gpulf"], capture_output=True, text=True)
    files = ("tune.py", "noise.py", "design.py", "boundary.py", "filtering.py")
    digests = {f: hashlib.sha256((ROOT / "gpulf" / f).read_bytes()).hexdigest()[:12] for f in files}
    return {"git_head": head.stdout.strip() or None, "dirty": bool(dirty.stdout.strip()), "sha256": digests}


def _get(rows, **key):
    return next((r for r in rows if all(r[k] == v for k, v in key.items())), None)


def markdown(rows: list[dict], meta: dict) -> str:
    m = meta["machine"]
    filters = [f for f in FILTERS if any(r["filter"] == f for r in rows)]
    lines = [
        f"# Volumetric focus on real and synthetic light fields ({meta['mode']})",
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores; Python {m['python']}, NumPy {m['numpy']}, SciPy {m['scipy']}, "
        f"gpulf {m['gpulf']} (commit {meta['provenance']['git_head']}"
        f"{' + uncommitted changes' if meta['provenance']['dirty'] else ''}). {meta['date']}; load average "
        f"{meta['load_start']} at the start, {meta['load_end']} at the end; {meta['total_s'] / 60:.0f} min in all.",
        "",
        "PSNR (dB) over all views / of the centre view against the noise-free light field. Every linear "
        "filter tuned by gpulf.tune.auto (SURE, noise and slopes estimated: no ground truth) and applied by "
        "gpulf.filter (boundary slope, clamped). BM3D: per view, with the estimated sigma"
        + (f", on {meta['bm3d_views']} views" if meta["bm3d_views"] != "all" else "")
        + (f" (not rerun: its rows and times are those of {meta['bm3d_from']}, the same noisy input and noise "
           "estimate)" if meta.get("bm3d_from") else "") + ". **Bold**: the best "
        "linear filter; margin: hyperfan minus the 4D Gaussian, all views / centre.",
        "",
        "| light field | input | " + " | ".join(filters) + " | margin over gaussian |",
        "|---|---|" + "---|" * len(filters) + "---|",
    ]
    keys = list(dict.fromkeys((r["light_field"], r["level"]) for r in rows))
    for lf, level in keys:
        res = {f: _get(rows, light_field=lf, level=level, filter=f) for f in filters}
        lin = [f for f in filters if f != "bm3d" and res[f] is not None]
        best = max(lin, key=lambda f: res[f]["psnr"]) if lin else None
        first = next(r for r in res.values() if r is not None)
        cells = []
        for f in filters:
            r = res[f]
            c = "-" if r is None else f"{r['psnr']:.2f} / {r['psnr_cv']:.2f}"
            cells.append(f"**{c}**" if f == best else c)
        hf, g = res.get("hyperfan"), res.get("gaussian")
        margin = "-" if hf is None or g is None else f"{hf['psnr'] - g['psnr']:+.2f} / {hf['psnr_cv'] - g['psnr_cv']:+.2f}"
        lines.append(f"| {lf} at {level:g} dB | {first['input']['psnr']:.2f} / {first['input']['psnr_cv']:.2f} | "
                     + " | ".join(cells) + f" | {margin} |")
    lines += ["", "Times (seconds on this machine): tune = the whole gpulf.tune.auto call; filter = one "
              "gpulf.filter call; BM3D = per view (x the views for a light field).", "",
              "| light field | " + " | ".join(f"{f} tune / filter" if f != "bm3d" else "bm3d per view" for f in filters)
              + " |", "|---|" + "---|" * len(filters)]
    for lf, level in keys:
        cells = []
        for f in filters:
            r = _get(rows, light_field=lf, level=level, filter=f)
            cells.append("-" if r is None else (f"{r['time_s']:.1f}" if f == "bm3d" else f"{r['tune_s']:.0f} / {r['time_s']:.1f}"))
        lines.append(f"| {lf} at {level:g} dB | " + " | ".join(cells) + " |")
    lines += ["", "Tuned parameters (slopes in pixels per view step, bandwidths in cycles/sample; a parameter "
              "that ended on a bound of its search is marked with the bound):", "",
              "| light field | filter | parameters | on a bound |", "|---|---|---|---|"]
    for lf, level in keys:
        for f in filters:
            r = _get(rows, light_field=lf, level=level, filter=f)
            if r is None or f == "bm3d":
                continue
            p = ", ".join(f"{k}={v:g}" for k, v in r["params"].items())
            b = ", ".join(f"{k} {v}" for k, v in (r.get("on_bound") or {}).items()) or "-"
            lines.append(f"| {lf} at {level:g} dB | {f} | {p} | {b} |")
    lines += ["", "Inputs:", ""] + [f"- {n}: {d}" for n, d in meta["inputs"].items()]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--quick", action="store_true",
                    help="a small run: 48x48 crops, 32x32 synthetic views, 14 dB only; results named *-quick")
    ap.add_argument("--data", default=str(DATA), help="the shared data folder (default ../shared/data)")
    ap.add_argument("--crop", type=int, default=128, help="central crop of the real views, pixels")
    ap.add_argument("--synthetic-size", type=int, default=96, help="view size of the synthetic scenes, pixels")
    ap.add_argument("--light-fields", nargs="+", default=list(NAMES), choices=NAMES,
                    help="a subset (results named *-partial)")
    ap.add_argument("--levels", nargs="+", type=float, default=list(LEVELS), help="input PSNRs, dB")
    ap.add_argument("--filters", nargs="+", default=list(FILTERS), choices=FILTERS)
    ap.add_argument("--bm3d-views", default="subset", choices=("subset", "all"),
                    help="BM3D on every other view in t and s (and the corners, the centre), or on all views")
    ap.add_argument("--bm3d-from", default=None, metavar="JSON",
                    help="take the BM3D rows from an earlier result file of the same seed, crop and BM3D views "
                         "instead of running BM3D (it does not depend on the tuner; minutes per light field)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the noise")
    ap.add_argument("--refine-evaluations", type=int, default=None,
                    help="tune.auto's budget on the applied filter (default: its own, 24)")
    ap.add_argument("--machine", default=None, help="name in the result files (default: CPU model and cores)")
    ap.add_argument("--name", default=None, help="suffix of the result files (default: -partial for a subset)")
    ap.add_argument("--results", default=str(ROOT / "bench" / "results"))
    args = ap.parse_args(argv)
    if args.quick:
        args.crop, args.synthetic_size, args.levels = 48, 32, [14.0]
    if args.bm3d_from is not None:
        path = Path(args.bm3d_from)
        old = json.loads(path.read_text())
        same = {k: (old["meta"].get(k), v) for k, v in (("seed", args.seed), ("crop", args.crop),
                                                          ("bm3d_views", args.bm3d_views))}
        if any(a != b for a, b in same.values()):
            ap.error(f"--bm3d-from {path}: its (seed, crop, BM3D views) {same} differ from this run's")
        args.bm3d_from = (path, old)
    data = Path(args.data)
    source = provenance()
    info = machine()
    partial = (set(args.light_fields) != set(NAMES) or set(args.levels) != set(LEVELS)
               or set(args.filters) != set(FILTERS)) and not args.quick
    suffix = f"-{args.name}" if args.name else ("-partial" if partial else "")
    name = (args.machine or machine_slug(info)) + ("-quick" if args.quick else "") + suffix
    out = Path(args.results)
    out.mkdir(parents=True, exist_ok=True)
    rows, inputs = [], {}
    load_start = [round(x, 2) for x in os.getloadavg()]
    t_all = time.perf_counter()
    for case in load(data, args.light_fields, args.crop, args.synthetic_size):
        inputs[case.name] = f"{case.note}; shape {case.data.shape}"
        for level in args.levels:
            r, images = run_case(case, level, args)
            rows += r
            if level == 14.0 or len(args.levels) == 1:
                figures.save_png(out / f"real_data-{name}-{case.name}.png", _sheet(images, r))
    meta = {"machine": info, "mode": "quick" if args.quick else "full", "date": time.strftime("%Y-%m-%d %H:%M:%S"),
            "provenance": source, "seed": args.seed, "inputs": inputs, "total_s": time.perf_counter() - t_all,
            "load_start": load_start, "load_end": [round(x, 2) for x in os.getloadavg()],
            "bm3d_views": args.bm3d_views, "crop": args.crop, "refine_evaluations": args.refine_evaluations,
            "bm3d_from": None if args.bm3d_from is None else args.bm3d_from[0].name}
    stem = out / f"real_data-{name}"
    flat = [{k: v for k, v in r.items() if k != "input"} | {"input_psnr": r["input"]["psnr"],
                                                              "input_psnr_cv": r["input"]["psnr_cv"]} for r in rows]
    keys = [k for k in flat[0] if k not in ("params", "on_bound", "slopes_est")] if flat else []
    with open(f"{stem}.csv", "w") as f:
        f.write(",".join(keys + ["params"]) + "\n")
        for r in flat:
            vals = [f"{r.get(k):.6g}" if isinstance(r.get(k), float) else str(r.get(k, "")) for k in keys]
            f.write(",".join(vals + ['"' + json.dumps(r.get("params"), default=str).replace('"', "'") + '"']) + "\n")
    with open(f"{stem}.json", "w") as f:
        json.dump({"meta": meta, "rows": rows}, f, indent=2, default=str)
    md = markdown(rows, meta)
    Path(f"{stem}.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
