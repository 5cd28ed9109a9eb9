"""``gpulf demo``: simulate a built-in scene, filter it five ways, score and show the results.

The default scene is the paper's Fig. 13 experiment: three textured planes inside the focus
range plus a near occluder outside it, with additive Gaussian noise (about 14 dB input
PSNR); --scene picks another of the paper's cases or a scene file. Planar, 4D Gaussian,
dual-fan, hypercone and hyperfan filters run through gpulf.filter (no wrap-around: its
default angular boundary, docs/boundary.md), each scored on the centre view (and, PSNR,
over all views) against the scene's reference: the layers in focus as the camera would
record them, without noise, out-of-range layers or scattered light.

The reference is ``gpulf.simulate.Rendered.reference``; the scenes are listed by
``gpulf.simulate.builtin_scenes`` and described in ``docs/scenes.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from ..design import passband

#: Default filters: (label, kind, parameters); slopes come from the scene's slope range.
#: The bandwidths are generic values (planar and Gaussian wide enough to be fair to them),
#: not tuned against the demo's ground truth; ``--auto`` picks them by SURE instead.
FILTERS = (
    ("planar", "plane", {"bw": 0.1}),
    ("gaussian 4D", "gaussian", {"bw": 0.2}),
    ("dual-fan", "dualfan", {"bw": 0.05}),
    ("hypercone", "hypercone", {"bw": 0.03}),
    ("hyperfan", "hyperfan", {"bw": 0.05, "hypercone_bw": 0.03}),
)


def _scene_names() -> str:
    from ..scenes import names

    return ", ".join(names())


def add_parser(sub) -> None:
    p = sub.add_parser(
        "demo",
        help="simulate a scene, filter it five ways, print PSNR/SSIM, write a contact sheet",
        description=__doc__.split("\n\n")[1],
    )
    p.add_argument("--out", default="gpulf-demo", help="output folder (default: ./gpulf-demo)")
    p.add_argument("--scene", default="demo",
                   help=f"built-in scene name ({_scene_names()}) or a scene file (.toml or .json)")
    p.add_argument("--seed", type=int, default=None, help="noise seed (default: the scene's)")
    p.add_argument("--auto", action="store_true",
                   help="choose every filter's bandwidths by SURE from the noisy light field alone "
                        "(the slopes stay on the scene's focus range)")
    p.set_defaults(run=run)


def focus_slopes(kind: str, slope_range: tuple[float, float]) -> dict:
    """The slope parameters of a passband family focused on ``slope_range``: a plane at its
    middle, fans over all of it, none for the slope-free families."""
    lo, hi = slope_range
    if kind == "plane":
        return {"slope": (lo + hi) / 2}
    if kind in ("dualfan", "hyperfan"):
        return {"slope1": lo, "slope2": hi}
    return {}


def _passbands(scene, lf, auto: bool):
    """(label, Passband, tuning info or None) for each filter of the comparison."""
    out = []
    for label, kind, params in FILTERS:
        slopes = focus_slopes(kind, scene.grid.slope_range)
        if auto:  # the focus range is the scene's; SURE picks the bandwidths
            from ..tune import auto as tune_auto

            res = tune_auto(lf, family=kind, fixed=slopes or None)
            out.append((label, res.passband, res))
        else:
            out.append((label, passband(kind, **params, **slopes), None))
    return out


def run(args: argparse.Namespace) -> int:
    import gpulf

    from .. import figures, metrics, simulate
    from ..errors import ParameterError
    from ..io import write_image

    scene = simulate.load_scene(args.scene)
    if scene.grid.slope_range is None:
        raise ParameterError(f"scene {scene.name or args.scene!r} has no geometry.slope_range: nothing to focus on")
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rendered = simulate.render(scene, seed=args.seed)
    t_sim = time.perf_counter() - t0
    noisy = rendered.observed
    ct = ((noisy.shape[0] - 1) // 2, (noisy.shape[1] - 1) // 2)
    ref = rendered.reference[ct]

    def score(img):
        row = {"psnr": metrics.psnr(img, ref), "ssim": metrics.ssim(img, ref)}
        if rendered.meta["checker_masks"]:
            row["cnr"] = rendered.cnr(img)
        return row

    rows = [{"filter": "noisy input", "passband": "-", **score(noisy[ct]),
             "psnr_all": metrics.psnr(noisy, rendered.reference), "time_s": 0.0}]
    images = [noisy[ct]]
    labels = ["input"]
    passbands = _passbands(scene, noisy, args.auto)
    gpulf.filter(noisy[:, :, :8, :8], passbands[0][1])  # one-time costs (imports, set-up) stay out of the times
    for label, pb, tuned in passbands:
        t1 = time.perf_counter()
        y = gpulf.filter(noisy, pb)
        dt = time.perf_counter() - t1
        row = {"filter": label, "passband": pb.describe(), **score(y[ct]),
               "psnr_all": metrics.psnr(y, rendered.reference), "time_s": dt}
        if tuned is not None:
            row["predicted_psnr"] = float(10 * np.log10(1.0 / max(tuned.predicted_mse, 1e-30)))
            row["tune_time_s"] = tuned.time_s
        rows.append(row)
        images.append(y[ct])
        labels.append(f"{label} {row['psnr']:.1f}dB")
    images += [ref, rendered.clean[ct]]
    labels += ["reference", "clean (all layers)"]
    images = [np.clip(im, 0, 1) for im in images]
    labels[0] = f"input {rows[0]['psnr']:.1f}dB"

    sheet = figures.contact_sheet(images, labels, columns=4, scale=2 if ref.shape[0] <= 160 else 1)
    write_image(out_dir / "contact_sheet.png", sheet, srgb=False)
    _write_json(out_dir / "results.json", {
        "scene": scene.to_dict(), "seed": rendered.seed, "view": list(ct),
        "reference": "layers in focus through the deterministic effects (gpulf.simulate.Rendered.reference)",
        "simulate_s": t_sim, "timings": rendered.meta["timings"], "rows": rows,
    })
    _print_table(rows, scene, noisy.shape, ct, out_dir)
    best = max(rows[1:], key=lambda r: r["psnr"])
    hf = next(r for r in rows if r["filter"] == "hyperfan")
    planar = next(r for r in rows if r["filter"] == "planar")
    print(f"hyperfan vs planar focus: {hf['psnr'] - planar['psnr']:+.2f} dB PSNR, "
          f"{hf['ssim'] - planar['ssim']:+.3f} SSIM; best: {best['filter']}")
    return 0


def _write_json(path: Path, obj) -> None:
    from .._atomic import atomic_path

    with atomic_path(path) as tmp:
        Path(tmp).write_text(json.dumps(obj, indent=2, default=str))


def _print_table(rows, scene, shape, ct, out_dir: Path) -> None:
    nt, ns, nv, nu, nc = shape
    print(f"scene '{scene.name}': {nt}x{ns} views of {nv}x{nu}x{nc}; scored on view {ct} "
          "against the scene's reference (the layers in focus, noise-free)")
    auto = any("predicted_psnr" in r for r in rows)
    cnr = any(r.get("cnr") is not None for r in rows)
    head = ("| filter | passband | PSNR (dB) | SSIM | PSNR all views (dB) |" + (" CNR |" if cnr else "") + " time (s) |"
            + (" SURE PSNR (dB) |" if auto else ""))
    print(head)
    print("|" + "---|" * (head.count("|") - 1))
    for r in rows:
        line = f"| {r['filter']} | {r['passband']} | {r['psnr']:.2f} | {r['ssim']:.3f} | {r['psnr_all']:.2f} |"
        if cnr:
            line += f" {r['cnr']:.2f} |"
        line += f" {r['time_s']:.3f} |"
        if auto:
            line += f" {r['predicted_psnr']:.2f} |" if "predicted_psnr" in r else " - |"
        print(line)
    print(f"wrote {out_dir / 'contact_sheet.png'} and {out_dir / 'results.json'}", file=sys.stderr)
