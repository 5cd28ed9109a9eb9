"""The paper's scenarios: planar focus against the hyperfan on every built-in scene.

For each scene of ``gpulf.simulate.builtin_scenes()`` (``docs/scenes.md``: AWGN at 13.9 dB,
the low-light chain at 12.9 dB, lamp-lit turbid water with particles, occluders alone, a
specular patch, a refracting patch, and the demo) the noisy render is filtered by a planar
passband at the middle of the scene's declared slope range and by a hyperfan over all of
it, with bandwidths chosen two ways, neither of which looks at the ground truth:

- ``generic``: the demo's fixed bandwidths (``gpulf.cli.demo.FILTERS``: planar 0.1, hyperfan
  0.05 with hypercone 0.03), the same for every scene;
- ``sure``: :func:`gpulf.tune.auto` with the slopes held on the declared range, SURE picking
  the bandwidths from the noisy light field alone (Poisson-Gaussian noise model for the
  low-light scene, Gaussian otherwise). SURE scores the error against the noise-free light
  field with every layer, so it keeps what focus should reject (occluders, scattered light)
  when the noise is weak: the ``generic`` rule is the one that tests rejection.

Filtering is :func:`gpulf.filter` (linear, no wrap-around, clamped to [0, 1]). Every output
is scored against the scene's reference (:attr:`gpulf.simulate.Rendered.reference`: the
layers in focus as the camera would record them, without noise, out-of-range layers or
scattered light, with gain, saturation, attenuation and vignetting kept): PSNR over all
views and on the centre view, SSIM and (where the scene shows a checkerboard) CNR on the
centre view. Times: the render (layers and each effect separately, from
``Rendered.meta["timings"]``), SURE, and the filter (design + filtering, median of
``--reps``), with the hyperfan's filter time as a ratio to planar's measured in the same run.

Writes ``bench/results/scenarios-<machine>.{csv,json,md,png}`` (the PNG: centre views of the
input, both ``generic`` outputs and the reference for each scene) and prints the tables.

    python bench/scenarios.py            # every scene (~5 min on 2 cores)
    python bench/scenarios.py --quick    # two scenes, one repetition: a check, not a benchmark
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import RunClock, machine, markdown, parser, timeit, write_results  # noqa: E402

import gpulf  # noqa: E402
from gpulf import figures, metrics, progress, simulate, tune  # noqa: E402
from gpulf.cli.demo import FILTERS, focus_slopes  # noqa: E402
from gpulf.design import passband  # noqa: E402
from gpulf.io import write_image  # noqa: E402

#: The two filters compared: label and passband family.
COMPARED = (("planar", "plane"), ("hyperfan", "hyperfan"))
#: Where the paper shows the hyperfan ahead of planar focus (the margin is reported for all).
PAPER_AHEAD = ("occluders", "lowlight", "turbid")
QUICK = ("awgn", "turbid")


def _passbands(r: simulate.Rendered, rule: str) -> dict:
    """``label -> (Passband, SURE result or None)`` for one rule."""
    out = {}
    slope_range = r.scene.grid.slope_range
    model = "poisson-gaussian" if any(k == "lowlight" for k, _ in r.scene.effects) else "gaussian"
    for label, family in COMPARED:
        slopes = focus_slopes(family, slope_range)
        if rule == "generic":
            params = next(p for _, kind, p in FILTERS if kind == family)
            out[label] = (passband(family, **params, **slopes), None)
        else:
            res = tune.auto(r.observed, family, noise_model=model, fixed=slopes)
            out[label] = (res.passband, res)
    return out


def _scores(y: np.ndarray, r: simulate.Rendered) -> dict:
    ct = tuple((n - 1) // 2 for n in y.shape[:2])
    ref = r.reference
    per_view = [metrics.psnr(y[t, s], ref[t, s]) for t in range(y.shape[0]) for s in range(y.shape[1])]
    row = {"psnr_all": metrics.psnr(y, ref), "psnr_centre": metrics.psnr(y[ct], ref[ct]),
           "psnr_view_min": min(per_view), "psnr_view_max": max(per_view),
           "ssim_centre": metrics.ssim(y[ct], ref[ct])}
    cnr = r.cnr(y[ct])
    if cnr is not None:
        row["cnr_centre"] = cnr
    return row


def _render(name: str, reps: int) -> tuple[simulate.Rendered, dict]:
    """The scene rendered ``reps`` times: the last render, and the median of each timing."""
    runs = []
    for _ in range(reps):
        t0 = time.perf_counter()
        r = simulate.render(name)
        runs.append((time.perf_counter() - t0, r.meta["timings"]))
    med = {"render_s": statistics.median(t for t, _ in runs),
           "layers_s": statistics.median(t["layers_s"] for _, t in runs)}
    for kind in dict.fromkeys(e["type"] for e in runs[0][1]["effects"]):  # each type, its occurrences summed
        med[f"{kind}_s"] = statistics.median(sum(e["seconds"] for e in t["effects"] if e["type"] == kind)
                                             for _, t in runs)
    return r, med


def scatter_rejected(r: simulate.Rendered, pbs: dict) -> dict:
    """For a scene in water: the fraction of the variance of the scattered light alone (the
    scene's medium over open water, no layers) that each passband removes, away from the
    borders."""
    water = [e for e in r.scene.to_dict()["effects"] if simulate.EFFECTS[e["type"]].stage == "medium"]
    x = simulate.render({**r.scene.to_dict(), "layers": [], "effects": water}).observed.astype(np.float64)
    inner = tuple(slice(n // 8, n - n // 8) for n in x.shape[2:4])
    mean = x.mean(axis=(0, 1, 2, 3))
    before = ((x - mean)[:, :, inner[0], inner[1]] ** 2).mean()
    out = {}
    for label, (pb, _) in pbs.items():
        y = gpulf.filter(x.astype(np.float32), pb, clamp=False)
        out[f"scatter_rejected_{label}"] = 1.0 - ((y - mean)[:, :, inner[0], inner[1]] ** 2).mean() / before
    return out


def scene_rows(name: str, reps: int, log) -> tuple[list[dict], dict, list]:
    r, timing = _render(name, reps)
    log(f"{name}: {r.observed.shape}, render {timing['render_s']:.2f} s")
    ct = tuple((n - 1) // 2 for n in r.observed.shape[:2])
    base = {"scene": name, "shape": "x".join(map(str, r.observed.shape)),
            "slope_range": list(r.scene.grid.slope_range)}
    rows = [{**base, "rule": "-", "filter": "input", "passband": "-", **_scores(r.observed, r)}]
    images = [r.observed[ct]]
    extra = {}
    for rule in ("generic", "sure"):
        outs = {}
        pbs = _passbands(r, rule)
        if rule == "generic" and any(simulate.EFFECTS[k].stage == "medium" for k, _ in r.scene.effects):
            extra = scatter_rejected(r, pbs)
            log(f"  scattered light rejected: {extra}")
        for label, (pb, tuned) in pbs.items():
            tm, y = timeit(lambda pb=pb: gpulf.filter(r.observed, pb), reps=reps, warmup=1, result=True)
            outs[label] = {**base, "rule": rule, "filter": label, "passband": pb.describe(), **_scores(y, r),
                           "filter_s": tm["median_s"], "filter_min_s": tm["min_s"], "filter_max_s": tm["max_s"],
                           "sure_s": None if tuned is None else tuned.time_s}
            if rule == "generic":
                images.append(y[ct])
        outs["hyperfan"]["time_vs_planar"] = outs["hyperfan"]["filter_s"] / outs["planar"]["filter_s"]
        for key in ("psnr_all", "psnr_centre", "cnr_centre"):
            if key in outs["hyperfan"]:
                outs["hyperfan"][f"margin_{key}"] = outs["hyperfan"][key] - outs["planar"][key]
        rows += [outs["planar"], outs["hyperfan"]]
        hf = outs["hyperfan"]
        log(f"  {rule}: planar {outs['planar']['psnr_centre']:.2f} dB, hyperfan {hf['psnr_centre']:.2f} dB "
            f"(centre); {hf['margin_psnr_all']:+.2f} dB all views")
    images.append(r.reference[ct])
    timing = {"scene": name, **timing, "effects": [k for k, _ in r.scene.effects],
              "input_psnr_all": rows[0]["psnr_all"], **extra}
    return rows, timing, images


def summarise(res: dict) -> str:
    m = res["machine"]
    fmt = {k: ".2f" for k in ("psnr_all", "psnr_centre", "cnr_centre", "margin_psnr_all", "margin_psnr_centre",
                              "margin_cnr_centre", "time_vs_planar")}
    fmt.update({"ssim_centre": ".3f", "filter_s": ".3f", "sure_s": ".2f"})
    fmt.update({"psnr_view_min": ".2f", "psnr_view_max": ".2f"})
    cols = ["scene", "rule", "filter", "passband", "psnr_all", "psnr_centre", "psnr_view_min", "psnr_view_max",
            "ssim_centre", "cnr_centre", "filter_s", "time_vs_planar", "sure_s"]
    lines = [
        f"Machine: {m['cpu']}, {m['cores']} cores; Python {m['python']}, NumPy {m['numpy']}, SciPy {m['scipy']}, "
        f"gpulf {m['gpulf']}. {res['date']}; load average {res['load_average_start_end'][0]:.2f} at the start, "
        f"{res['load_average_start_end'][1]:.2f} at the end; {res['run_seconds']:.0f} s.",
        "",
        "PSNR (dB) against each scene's reference, over all views, on the centre view, and the worst and "
        "best single view; SSIM and CNR on the centre view. Filters: gpulf.filter (linear, clamped). "
        "Rules: generic = the demo's fixed bandwidths, sure = gpulf.tune.auto with the slopes on the scene's "
        f"range. filter_s: design + filtering, median of {res['args']['reps']}; time_vs_planar: the "
        "hyperfan's filter time over planar's, same run.",
        "",
        markdown(res["rows"], cols, fmt),
        "",
        "Hyperfan minus planar (dB; CNR as a difference), both rules:",
        "",
        markdown([r for r in res["rows"] if r["filter"] == "hyperfan"],
                 ["scene", "rule", "margin_psnr_all", "margin_psnr_centre", "margin_cnr_centre"], fmt),
        "",
        "Render times (s, median of the repetitions): the whole render, the layers, and each effect "
        "(the medium's time is spent while the layers are composited).",
        "",
    ]
    effect_cols = [f"{kind}_s" for kind in simulate.EFFECTS if any(f"{kind}_s" in t for t in res["timings"])]
    lines.append(markdown(res["timings"], ["scene", "render_s", "layers_s", *effect_cols],
                          {k: ".3f" for k in ("render_s", "layers_s", *effect_cols)}))
    water = [t for t in res["timings"] if "scatter_rejected_planar" in t]
    if water:
        lines += ["", "Fraction of the variance of the water's scattered light alone (no layers) that the generic "
                      "passbands remove:", "",
                  markdown(water, ["scene", "scatter_rejected_planar", "scatter_rejected_hyperfan"],
                           {"scatter_rejected_planar": ".4f", "scatter_rejected_hyperfan": ".4f"})]
    return "\n".join(lines)


def main(argv=None) -> None:
    p = parser(__doc__)
    p.add_argument("--scenes", nargs="*", default=None, help="scene names (default: every built-in scene)")
    p.add_argument("--reps", type=int, default=3, help="timed repetitions of each render and filter")
    p.add_argument("--quick", action="store_true", help="two scenes, one repetition")
    p.add_argument("--out", default=None, help="results folder (default bench/results)")
    args = p.parse_args(argv)
    if args.quick:
        args.scenes, args.reps = args.scenes or list(QUICK), 1
    names = args.scenes or simulate.builtin_scenes()
    progress.set_quiet(True)
    clock = RunClock()
    res = {"machine": machine(), "args": vars(args), "date": time.strftime("%Y-%m-%d %H:%M:%S"),
           "paper_ahead": list(PAPER_AHEAD), "rows": [], "timings": []}
    sheet, labels = [], []
    for name in names:
        rows, timing, images = scene_rows(name, args.reps, clock.log)
        res["rows"] += rows
        res["timings"].append(timing)
        sheet += [np.clip(im, 0, 1) for im in images]
        labels += [f"{name} input", "planar", "hyperfan", "reference"]
    res.update(clock.summary())
    text = summarise(res)
    print(text)
    stem = write_results("scenarios" + ("-quick" if args.quick else ""), res["rows"], res, text, args.out)
    write_image(f"{stem}.png", figures.contact_sheet(sheet, labels, columns=4, scale=1), srgb=False)
    print(f"wrote {stem}.json/.csv/.md/.png", flush=True)


if __name__ == "__main__":
    main()
