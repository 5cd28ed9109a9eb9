"""Volumetric focus on real light fields: five passband families side by side, tuned two ways.

Inputs (``../shared/data``, see its README; the script exits with a message when absent):
the two Lytro captures ``lytro-flowers-1`` and ``lytro-flowers-2`` (10x10x256x256x3, read
with :func:`gpulf.io.read_views`; slope range -0.5..0.6 pixels per view, the README's local
estimates) and the HCI scene ``hci-antinous`` (9x9x512x512x3, :func:`gpulf.io.read_hci`),
cropped to its central ``--hci-crop`` pixels (default 256x256, to keep the run short), with
the slope range from its ground truth (gpulf slope = -HCI disparity; 1st..99th percentile
over the crop).

Degradations, through :func:`gpulf.simulate.apply_effects`:

- ``gaussian``: white Gaussian noise of sigma 10**(-14/20) = 0.2 (input PSNR 14 dB),
  scored against the capture;
- ``lowlight``: the camera of the paper's Fig. 14 with the parameters :data:`LOWLIGHT` (shot
  and read noise, gain, salt and pepper, then 6-bit quantization; milder than the
  ``gpulf/scenes/lowlight.toml`` scene, which is at the paper's severity). The camera's output has mean ``gain x`` (up to saturation), so it is fed
  ``capture / gain`` (``photons / gain`` electrons at the capture's full scale) and its
  output, of the capture's mean, is scored against the capture like the other setting.

Filters: plane, dual-fan, hypercone, hyperfan and 4D Gaussian passbands
(:mod:`gpulf.design`) applied by :func:`gpulf.reference.filter_fft` (circular, passband
at the light field's size, output clamped to [0, 1]). Each family is tuned twice with
:mod:`gpulf.tune`: ``sure`` (:func:`gpulf.tune.auto`: SURE, noise estimated from the noisy
data, Gaussian or Poisson-Gaussian model; no ground truth) and ``oracle``
(:func:`gpulf.tune.oracle`: the least true squared error against the reference over the
same search space, the fair upper bound of each family). Both search slopes too, starting
from the data's slope range. Note that both minimise the error over the whole 4D light
field while the scores below are on the centre view.

Metrics: PSNR (peak 1) and SSIM (:mod:`gpulf.metrics`) of the centre view against the
reference. The Lytro reference is itself a capture, with its own noise and demosaicing
artefacts: a score measures closeness to it, not to the true scene, and saturates once the
filtered image is as close as the capture's own noise allows. The HCI scene is rendered,
so its reference is clean. Times are wall seconds on this machine, and as a ratio to the
planar filter of the same light field in the same run.

Writes ``bench/results/real_data-<machine>.csv``, ``.json`` and ``.md`` (the markdown is
also printed; ``-quick`` and ``-partial`` are appended to ``<machine>`` for small runs) and
one contact sheet per light field and setting, ``real_data-<machine>-<light field>-<setting>.png``:
reference, input and the five SURE-tuned outputs (centre view, sRGB), labelled with their PSNR.
"""

from __future__ import annotations

import argparse
import hashlib
import json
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

from gpulf import figures, io, metrics, reference, tune  # noqa: E402
from gpulf import simulate as sm  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
FAMILIES = ("plane", "dualfan", "hypercone", "hyperfan", "gaussian")
SETTINGS = ("gaussian", "lowlight")
#: The low-light camera chain of the ``lowlight`` setting (about 25 electrons per sample).
LOWLIGHT = [{"type": "lowlight", "photons": 200, "read_noise": 3.0, "gain": 4.0, "salt_pepper": 0.005},
            {"type": "quantise", "levels": 64}]
TUNINGS = ("sure", "oracle")
SIGMA_14DB = 10 ** (-14 / 20)
LYTRO_SLOPES = (-0.5, 0.6)
NAMES = ("lytro-flowers-1", "lytro-flowers-2", "hci-antinous")


@dataclass
class Capture:
    name: str
    data: np.ndarray  # (Nt, Ns, Nv, Nu, 3) float32, linear
    slopes: tuple[float, float]  # pixels per view step, ascending
    note: str


def _centre_crop(nv: int, nu: int, size: int) -> tuple[slice, slice]:
    """The central ``size x size`` pixels (all of an axis shorter than that; 0: everything)."""
    sv, su = (min(size, nv), min(size, nu)) if size else (nv, nu)
    return slice((nv - sv) // 2, (nv - sv) // 2 + sv), slice((nu - su) // 2, (nu - su) // 2 + su)


def load(data: Path, names, hci_crop: int, crop: int | None) -> list[Capture]:
    """The light fields ``names``, optionally cropped to ``crop`` pixels (``--quick``)."""
    out = []
    for name in [n for n in names if n.startswith("lytro")]:
        x = io.read_views(data / name).data
        cv, cu = _centre_crop(*x.shape[2:4], crop or 0)
        out.append(Capture(name, np.ascontiguousarray(x[:, :, cv, cu]), LYTRO_SLOPES,
                           "slopes: README's local estimates"))
    if "hci-antinous" not in names:
        return out
    hci = io.read_hci(data / "hci-antinous")
    cv, cu = _centre_crop(*hci.shape[2:4], crop or hci_crop)
    gt = hci.meta["slopes"][cv, cu]
    lo, hi = (float(p) for p in np.percentile(gt, [1, 99]))
    out.append(Capture("hci-antinous", np.ascontiguousarray(hci.data[:, :, cv, cu]), (lo, hi),
                       f"crop {gt.shape[0]}x{gt.shape[1]}; slopes: ground truth P1..P99"))
    return out


def degrade(x: np.ndarray, setting: str, seed: int) -> tuple[np.ndarray, dict]:
    """The noisy light field of one setting, and what was done (the reference is ``x``)."""
    if setting == "gaussian":
        effects = [{"type": "gaussian", "sigma": SIGMA_14DB}]
        return sm.apply_effects(x, effects, seed), {"effects": effects}
    effects = LOWLIGHT
    params = effects[0]
    # the camera sees capture / gain, so that its gained output has the capture's mean
    dim = x / np.float32(params["gain"])
    return sm.apply_effects(dim, effects, seed), {
        "effects": effects, "exposure": 1.0 / params["gain"],
        "mean_electrons": float(params["photons"] * dim.mean(dtype=np.float64))}


def scores(out: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
    a, b = metrics.central_view(out), metrics.central_view(ref)
    return metrics.psnr(a, b), metrics.ssim(a, b)


def _timed(fn, *args, repeat: int):
    """(best wall time of ``repeat`` calls, the result): the minimum is the least disturbed
    by other work on a shared machine."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn(*args)
        best = min(best, time.perf_counter() - t0)
    return best, out


def run_setting(cap: Capture, setting: str, args) -> tuple[list[dict], dict, np.ndarray]:
    ref = cap.data
    noisy, info = degrade(ref, setting, args.seed)
    in_psnr, in_ssim = scores(noisy, ref)
    model = "gaussian" if setting == "gaussian" else "poisson-gaussian"
    rows, images = [], {}
    for family in FAMILIES:
        for tuning in TUNINGS:
            t0 = time.perf_counter()
            if tuning == "sure":
                res = tune.auto(noisy, family=family, noise_model=model, slopes=cap.slopes)
            else:
                res = tune.oracle(noisy, ref, family=family, slopes=cap.slopes, search=args.oracle_search)
            t_tune = time.perf_counter() - t0
            t_design, H = _timed(res.passband, noisy.shape, repeat=args.repeat)
            t_filter, out = _timed(reference.filter_fft, noisy, H, repeat=args.repeat)
            psnr, ssim = scores(out, ref)
            rows.append({
                "light_field": cap.name, "setting": setting, "family": family, "tuning": tuning,
                "psnr": psnr, "ssim": ssim, "input_psnr": in_psnr, "input_ssim": in_ssim,
                "params": {k: round(float(v), 5) if isinstance(v, float) else v for k, v in res.params.items()},
                "predicted_mse_4d": res.predicted_mse, "sigma": [round(s, 5) for s in res.sigma],
                "tune_s": t_tune, "design_s": t_design, "filter_s": t_filter,
            })
            if tuning == "sure":
                images[family] = (metrics.central_view(out), psnr)
            print(f"  {cap.name} {setting} {family:9s} {tuning:6s} {psnr:6.2f} dB  SSIM {ssim:.3f}  "
                  f"tune {t_tune:5.1f} s  filter {t_filter:5.2f} s  {res.passband.describe()}", flush=True)
    plane = {r["tuning"]: r for r in rows if r["family"] == "plane"}
    for r in rows:
        r["design_vs_plane"] = r["design_s"] / plane[r["tuning"]]["design_s"]
        r["filter_vs_plane"] = r["filter_s"] / plane[r["tuning"]]["filter_s"]
    tiles = [metrics.central_view(ref), metrics.central_view(noisy)] + [images[f][0] for f in FAMILIES]
    labels = ["reference (capture)", f"input {in_psnr:.2f} dB"] + [f"{f} SURE {images[f][1]:.2f} dB" for f in FAMILIES]
    scale = max(1, 192 // tiles[0].shape[1])  # room for the labels on --quick's small views
    sheet = figures.contact_sheet(tiles, labels, columns=len(tiles), scale=scale, text_scale=1)
    info = {**info, "input_psnr": in_psnr, "input_ssim": in_ssim, "shape": list(noisy.shape)}
    return rows, info, sheet


def provenance() -> dict:
    """The commit and the digests of the tuning sources (uncommitted work changes results).

    Call it at the start: the modules imported then are what the run uses."""
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    digests = {f: hashlib.sha256((ROOT / "gpulf" / f).read_bytes()).hexdigest()[:12] for f in ("tune.py", "noise.py")}
    return {"git_head": head.stdout.strip() or None, "sha256": digests}


def _get(rows, **key) -> dict:
    return next(r for r in rows if all(r[k] == v for k, v in key.items()))


def markdown(rows: list[dict], meta: dict) -> str:
    m = meta["machine"]
    lines = [
        f"# Volumetric focus on real light fields ({meta['mode']})",
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores; Python {m['python']}, NumPy {m['numpy']}, "
        f"SciPy {m['scipy']}, gpulf {m['gpulf']} (commit {meta['provenance']['git_head']}, tune.py "
        f"{meta['provenance']['sha256']['tune.py']}, noise.py {meta['provenance']['sha256']['noise.py']}). "
        f"{meta['date']}.",
        "",
        "Centre-view PSNR (dB) / SSIM against the capture (gaussian: sigma 0.2 noise; lowlight: the "
        "LOWLIGHT camera fed capture / gain, whose output has the capture's mean). The Lytro "
        "reference is a capture with its own noise and demosaicing artefacts; HCI is rendered. "
        "Tuning: SURE = gpulf.tune.auto (no ground truth), oracle = gpulf.tune.oracle (true 4D error "
        "against the reference). Filters: gpulf.reference.filter_fft, circular, clamped.",
        "",
        "| light field | setting | input | tuning | " + " | ".join(FAMILIES) + " |",
        "|---|---|---|---|" + "---|" * len(FAMILIES),
    ]
    keys = list(dict.fromkeys((r["light_field"], r["setting"]) for r in rows))
    for lf, st in keys:
        for tuning in TUNINGS:
            res = {f: _get(rows, light_field=lf, setting=st, family=f, tuning=tuning) for f in FAMILIES}
            best = max(FAMILIES, key=lambda f: res[f]["psnr"])
            cells = [f"{res[f]['psnr']:.2f} / {res[f]['ssim']:.3f}" for f in FAMILIES]
            cells = [f"**{c}**" if f == best else c for f, c in zip(FAMILIES, cells)]
            first = res["plane"]
            lines.append(f"| {lf} | {st} | {first['input_psnr']:.2f} / {first['input_ssim']:.3f} | {tuning} | "
                         + " | ".join(cells) + " |")
    lines += [
        "",
        f"Hyperfan gain (dB, centre view) and times (best of {meta['repeat']}: design = building H, "
        "filter = filter_fft with it; x = ratio to the planar passband of the same light field in the "
        "same run; tune = the whole gpulf.tune call, noise and slope estimation included):",
        "",
        "| light field | setting | tuning | hyperfan PSNR | gain over input | gain over plane | "
        "design s | x plane | filter s | x plane | tune s |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for lf, st in keys:
        for tuning in TUNINGS:
            hf = _get(rows, light_field=lf, setting=st, family="hyperfan", tuning=tuning)
            pl = _get(rows, light_field=lf, setting=st, family="plane", tuning=tuning)
            lines.append(f"| {lf} | {st} | {tuning} | {hf['psnr']:.2f} | {hf['psnr'] - hf['input_psnr']:+.2f} | "
                         f"{hf['psnr'] - pl['psnr']:+.2f} | {hf['design_s']:.3f} | {hf['design_vs_plane']:.2f} | "
                         f"{hf['filter_s']:.2f} | {hf['filter_vs_plane']:.2f} | "
                         f"{hf['tune_s']:.1f} |")
    lines += ["", "Chosen parameters (slopes in pixels per view step, bandwidths in cycles/sample):", "",
              "| light field | setting | family | SURE | oracle |", "|---|---|---|---|---|"]
    for lf, st in keys:
        for f in FAMILIES:
            p = [", ".join(f"{k}={v:.3g}" for k, v in _get(rows, light_field=lf, setting=st, family=f,
                                                         tuning=t)["params"].items()) for t in TUNINGS]
            lines.append(f"| {lf} | {st} | {f} | {p[0]} | {p[1]} |")
    lines += ["", "Inputs:", ""]
    for name, d in meta["inputs"].items():
        lines.append(f"- {name}: {d['note']}; slope range {d['slopes'][0]:.2f}..{d['slopes'][1]:.2f}")
        for st, s in d["settings"].items():
            extra = (f": camera input = capture x {s['exposure']:g}, mean {s['mean_electrons']:.1f} "
                     "electrons per sample") if "exposure" in s else ""
            lines.append(f"  - {st}: shape {tuple(s['shape'])}{extra}")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--quick", action="store_true",
                    help="a small run: views cropped to 64x64, fast oracle search; results named *-quick")
    ap.add_argument("--data", default=str(DATA), help="the shared data folder (default ../shared/data)")
    ap.add_argument("--hci-crop", type=int, default=256, help="centre crop of the HCI views, pixels (0: full)")
    ap.add_argument("--light-fields", nargs="+", default=list(NAMES), choices=NAMES,
                    help="a subset (results named *-partial)")
    ap.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=SETTINGS,
                    help="a subset (results named *-partial)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the simulated noise")
    ap.add_argument("--repeat", type=int, default=3, help="timed repetitions of each design and filter (best kept)")
    ap.add_argument("--oracle-search", default=None, choices=("fast", "exhaustive"),
                    help="gpulf.tune.oracle's search (default exhaustive, fast with --quick)")
    ap.add_argument("--machine", default=None, help="name in the result files (default: CPU model and cores)")
    ap.add_argument("--results", default=str(ROOT / "bench" / "results"))
    args = ap.parse_args(argv)
    data = Path(args.data)
    if not data.is_dir():
        print(f"real_data: no data folder {data} (see ../shared/data/README.md); nothing to do", file=sys.stderr)
        return 1
    args.oracle_search = args.oracle_search or ("fast" if args.quick else "exhaustive")
    source = provenance()
    info = machine()
    partial = set(args.light_fields) != set(NAMES) or set(args.settings) != set(SETTINGS)
    name = (args.machine or machine_slug(info)) + ("-quick" if args.quick else "") + ("-partial" if partial else "")
    out = Path(args.results)
    out.mkdir(parents=True, exist_ok=True)
    rows, inputs = [], {}
    t_all = time.perf_counter()
    for cap in load(data, args.light_fields, args.hci_crop, 64 if args.quick else None):
        inputs[cap.name] = {"note": cap.note, "slopes": cap.slopes, "settings": {}}
        for setting in args.settings:
            r, desc, sheet = run_setting(cap, setting, args)
            rows += r
            inputs[cap.name]["settings"][setting] = desc
            figures.save_png(out / f"real_data-{name}-{cap.name}-{setting}.png", sheet)
    meta = {"machine": info, "mode": "quick" if args.quick else "full", "date": time.strftime("%Y-%m-%d %H:%M:%S"),
            "provenance": source, "seed": args.seed, "repeat": args.repeat, "oracle_search": args.oracle_search,
            "inputs": inputs, "total_s": time.perf_counter() - t_all}
    stem = out / f"real_data-{name}"
    keys = [k for k in rows[0] if k not in ("params", "sigma")]
    with open(f"{stem}.csv", "w") as f:
        f.write(",".join(keys + ["params"]) + "\n")
        for r in rows:
            vals = [f"{r[k]:.6g}" if isinstance(r[k], float) else str(r[k]) for k in keys]
            f.write(",".join(vals + ['"' + json.dumps(r["params"]).replace('"', "'") + '"']) + "\n")
    with open(f"{stem}.json", "w") as f:
        json.dump({"meta": meta, "rows": rows}, f, indent=2, default=str)
    md = markdown(rows, meta)
    Path(f"{stem}.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
