"""Automatic tuning without ground truth: SURE-tuned passbands against the oracle.

For each light field (simulated scenes, and the real ones in ``../shared/data`` with added
white Gaussian noise) and each input PSNR:

- ``auto``: :func:`gpulf.tune.auto` with the noise level and slope range estimated from the
  noisy data (the ``gpulf filter --auto`` path);
- ``auto_known``: the same with the true sigma (isolates SURE from the noise estimate);
- ``oracle``: :func:`gpulf.tune.oracle`, the same parameter space searched exhaustively (every
  grid combination, five compass refinements) by the TRUE error against the clean data.

Every tuned passband is applied as it was tuned for (``--boundary``: default gpulf.filter with
its default angular boundary, frequency method; ``circular``: ``reference.filter_fft``, the
toolbox's filter), unclamped, and scored against the clean light field: PSNR of the whole 4D
light field (what SURE predicts) and of the central view. ``pred_err`` compares SURE's
predicted 4D MSE with the measured one. Speed is the wall time of ``tune.auto`` over one
filtering pass (that filter with the tuned passband, best of ``--repeat``) measured in the
same run; BLAS
and FFT are single-threaded for both (set before numpy loads), so the ratio compares like
with like. Also tabulated: the noise estimate against the true sigma (AWGN on every scene and
real light field, Poisson-Gaussian on the low-light camera model) and the slope estimate
against the ground-truth slope maps (simulated scenes, HCI disparity with gpulf's sign).

Real light fields are cropped to their central ``--crop`` pixels per view (default 128, to
stay within a few minutes) and use all three colour channels; the Lytro folders are read
with ``RR`` as ``s`` (``transpose=True`` of the default pattern, see gpulf.io.parallax). For real light fields the
"clean" reference is the captured light field itself (its own noise included), so the
oracle and the MSEs refer to it, and ``auto_known`` uses the added sigma.

Writes ``bench/results/tuning-<machine>.csv``, ``.json``, ``.md`` and ``.png``; prints the
markdown tables.
"""

from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import csv  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _common import machine  # noqa: E402  (the machine description every bench shares)
from _common import slug as _slug  # noqa: E402

import gpulf  # noqa: E402
from gpulf import metrics, noise, reference, simulate, tune  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
FAMILIES = tuple(tune.FAMILIES)
#: What the passbands are tuned for and applied with (set by --boundary).
BOUNDARY = "default"


def scenes(views: int, size: int) -> dict[str, dict]:
    """Three layers with depth edges, a tilted plane, and the layers behind a near occluder."""
    c = size / 64.0
    geometry = {"views": [views, views], "size": [size, size]}
    layers = [
        {"type": "plane", "slope": 1.4, "seed": 11, "mean": 0.45, "contrast": 0.18},
        {"type": "plane", "slope": 0.7, "seed": 12, "mean": 0.55, "contrast": 0.18,
         "extent": {"shape": "rect", "center": [22 * c, 38 * c], "size": [38 * c, 46 * c]}},
        {"type": "plane", "slope": 0.0, "seed": 13, "mean": 0.5, "contrast": 0.18,
         "extent": {"shape": "disc", "center": [43 * c, 21 * c], "radius": 17 * c}},
    ]
    occluder = {"type": "plane", "slope": -1.5, "seed": 14, "mean": 0.3, "contrast": 0.1,
                "extent": {"shape": "rect", "center": [32 * c, 45 * c], "size": [400 * c, 6 * c]}}
    return {
        "layers": {"geometry": geometry, "layers": layers},
        "tilted": {"geometry": geometry, "layers": [
            {"type": "tilted", "slope_range": [-0.5, 1.5], "seed": 21, "mean": 0.5, "contrast": 0.2,
             "cutoff": 0.3}]},  # 17 views compress the texture up to 1.8x
        "occluder": {"geometry": geometry, "layers": layers + [occluder]},
    }


def real_lightfields(crop: int) -> dict[str, tuple[np.ndarray, np.ndarray | None]]:
    """Central crops of the real light fields: name -> (data, ground-truth slopes or None)."""
    from gpulf import io

    out = {}
    for name in ("lytro-flowers-1", "lytro-flowers-2"):
        if (DATA / name).is_dir():
            out[name] = (_crop(io.read(DATA / name, transpose=True).data, crop), None)
    if (DATA / "hci-antinous").is_dir():
        lf = io.read_hci(DATA / "hci-antinous")
        out["hci-antinous"] = (_crop(lf.data, crop), _crop(lf.meta["slopes"][None, None, ..., None], crop)[0, 0, ..., 0])
    return out


def _crop(a: np.ndarray, n: int) -> np.ndarray:
    nv, nu = a.shape[2:4]
    n = min(n, nv, nu)
    v0, u0 = (nv - n) // 2, (nu - n) // 2
    return np.ascontiguousarray(a[:, :, v0:v0 + n, u0:u0 + n])


def _psnr(mse: float) -> float:
    return 10 * math.log10(1.0 / mse) if mse > 0 else math.inf


def _best_time(fn, repeat: int, *args) -> float:
    """Best wall time of ``fn(*args)`` over ``repeat`` calls."""
    best = math.inf
    for _ in range(repeat):
        t = time.perf_counter()
        fn(*args)
        best = min(best, time.perf_counter() - t)
    return best


def _apply(y: np.ndarray, passband, clamp: bool = True) -> np.ndarray:
    """The filter the passband was tuned for (:data:`BOUNDARY`)."""
    if BOUNDARY == "circular":
        return reference.filter_fft(y, passband(y.shape), clamp=clamp)
    return gpulf.filter(y, passband, method="frequency", clamp=clamp,
                        boundary=None if BOUNDARY == "default" else BOUNDARY)


def _filter_pass(y: np.ndarray, passband) -> None:
    """One filtering pass as `gpulf filter` runs it."""
    _apply(y, passband)


def _score(y, result, clean) -> dict:
    """Filter with the tuned passband: MSE of the 4D light field, PSNR of the central view,
    and ``tr(A) / N``, the passband's mean response."""
    out = _apply(y, result.passband, clamp=False).astype(np.float64)
    mse = float(((out - clean) ** 2).mean())
    if BOUNDARY == "circular":
        trace = float(result.passband(y.shape).mean(dtype=np.float64))
    else:  # SURE is linear in sigma^2 with slope 2 tr(A)/N - 1
        b = None if BOUNDARY == "default" else BOUNDARY
        trace = (tune.sure_applied(y, result.passband, 1.0, b) - tune.sure_applied(y, result.passband, 0.0, b) + 1) / 2
    return {"mse": mse, "psnr": _psnr(mse), "psnr_cv": metrics.psnr(metrics.central_view(out), metrics.central_view(clean)),
            "trace": trace}


def run_case(kind: str, name: str, grid: str, clean: np.ndarray, psnr_in: float, seed: int,
             families, repeat: int, tune_repeat: int, ref_var: float = 0.0) -> list[dict]:
    """One light field at one input PSNR, every family. ``ref_var``: the reference's own noise
    variance (real light fields), which the estimated sigma includes and the added one not."""
    sigma = 10 ** (-psnr_in / 20)
    y = (clean + sigma * np.random.default_rng(seed).standard_normal(clean.shape)).astype(np.float32)
    realised = float(np.sqrt(((y - clean) ** 2).mean()))
    rows = []
    for fam in families:
        auto = tune.auto(y, fam, boundary=BOUNDARY)
        known = tune.auto(y, fam, sigma=sigma, boundary=BOUNDARY)
        orc = tune.oracle(y, clean, fam, boundary=BOUNDARY)
        s_auto, s_known, s_orc = _score(y, auto, clean), _score(y, known, clean), _score(y, orc, clean)
        filt = _best_time(_filter_pass, repeat, y, auto.passband)
        tune_s = min([auto.time_s] + [tune.auto(y, fam, boundary=BOUNDARY).time_s for _ in range(tune_repeat - 1)])
        rows.append({
            "kind": kind, "scene": name, "grid": grid, "shape": "x".join(map(str, y.shape)),
            "family": fam, "psnr_in": psnr_in, "sigma": sigma, "sigma_realised": realised,
            "sigma_est": auto.noise.rms_sigma,
            "auto_psnr": s_auto["psnr"], "oracle_psnr": s_orc["psnr"], "delta_db": s_orc["psnr"] - s_auto["psnr"],
            "auto_psnr_cv": s_auto["psnr_cv"], "oracle_psnr_cv": s_orc["psnr_cv"],
            "known_psnr": s_known["psnr"],
            "pred_mse": auto.predicted_mse, "true_mse": s_auto["mse"],
            "pred_err": auto.predicted_mse / s_auto["mse"] - 1,
            # SURE with the estimated sigma predicts the error against the noise-free scene;
            # against a reference carrying noise of variance v it is v (1 - 2 tr(A)/N) more
            "pred_err_ref": (auto.predicted_mse + ref_var * (1 - 2 * s_auto["trace"])) / s_auto["mse"] - 1,
            "pred_known_err": known.predicted_mse / s_known["mse"] - 1,
            "tune_s": tune_s, "filter_s": filt, "tune_over_filter": tune_s / filt,
            "evaluations": auto.evaluations,
            "slope1_est": auto.slopes.slope1, "slope2_est": auto.slopes.slope2,
            "auto_params": auto.params, "oracle_params": orc.params, "timings": auto.timings,
        })
        print(f"  {name:16s} {grid:18s} {fam:9s} {psnr_in:4.0f} dB  auto {s_auto['psnr']:6.2f}  "
              f"oracle {s_orc['psnr']:6.2f}  pred {100 * rows[-1]['pred_err']:+5.1f}%  "
              f"tune/filter {rows[-1]['tune_over_filter']:5.2f}", flush=True)
    return rows


def timing_rows(repeat: int, tune_repeat: int) -> list[dict]:
    """Tuning against one filtering pass on the full-size real light fields (no oracle)."""
    from gpulf import io

    rows = []
    for name in ("lytro-flowers-1", "hci-antinous"):
        if not (DATA / name).is_dir():
            continue
        data = (io.read_hci(DATA / name) if name.startswith("hci") else io.read(DATA / name, transpose=True)).data
        y = (data + 0.1 * np.random.default_rng(3).standard_normal(data.shape)).astype(np.float32)
        del data
        res = [tune.auto(y, boundary=BOUNDARY) for _ in range(tune_repeat)]
        best = min(res, key=lambda r: r.time_s)
        filt = _best_time(_filter_pass, repeat, y, best.passband)
        rows.append({"data": name, "shape": "x".join(map(str, y.shape)), "tune_s": best.time_s, "filter_s": filt,
                     "tune_over_filter": best.time_s / filt, "evaluations": best.evaluations,
                     "timings": best.timings, "params": best.params})
        print(f"  {name:16s} {rows[-1]['shape']:18s} tune {best.time_s:.2f} s  filter {filt:.2f} s  "
              f"ratio {rows[-1]['tune_over_filter']:.2f}", flush=True)
        del y
    return rows


def noise_rows(cases: dict[str, np.ndarray], sigmas, seed: int) -> list[dict]:
    rows = []
    for name, clean in cases.items():
        base = noise.estimate(clean.astype(np.float32)).rms_sigma
        for s in sigmas:
            n = s * np.random.default_rng(seed).standard_normal(clean.shape)
            y = (clean + n).astype(np.float32)
            realised = float(np.sqrt((n * n).mean()))
            t0 = time.perf_counter()
            est = tune.estimate_sigma(y)
            dt = time.perf_counter() - t0
            mad = noise.estimate(y, method="mad").rms_sigma
            rows.append({"data": name, "model": "gaussian", "true": s, "realised": realised,
                         "clean_floor": base, "estimate": est, "mad": mad,
                         "err": est / math.hypot(realised, base) - 1, "mad_err": mad / math.hypot(realised, base) - 1,
                         "time_s": dt})
    return rows


def lowlight_rows(views: int, size: int) -> list[dict]:
    spec = scenes(views, size)["layers"]
    rows = []
    for photons, read in ((20.0, 2.0), (100.0, 5.0), (400.0, 3.0)):
        r = simulate.render({**spec, "effects": [{"type": "lowlight", "photons": photons, "read_noise": read}]})
        est = noise.estimate(r.observed, "poisson-gaussian")
        rms = float(np.sqrt(((r.observed.astype(np.float64) - r.clean) ** 2).mean()))
        rows.append({"data": f"layers lowlight photons={photons:g} read={read:g}", "model": "poisson-gaussian",
                     "true": rms, "realised": rms, "clean_floor": 0.0, "estimate": est.rms_sigma, "mad": math.nan,
                     "err": est.rms_sigma / rms - 1, "mad_err": math.nan, "time_s": math.nan,
                     "gain_true": 1 / photons, "gain_est": est.gain[0],
                     "read_true": (read / photons) ** 2, "read_est": est.read_variance[0]})
    return rows


def slope_rows(sim: dict[str, tuple[np.ndarray, np.ndarray]], real: dict, psnrs) -> list[dict]:
    rows = []
    items = [(n, c, s) for n, (c, s) in sim.items()] + [(n, c, s) for n, (c, s) in real.items() if s is not None]
    for name, clean, gt in items:
        q = np.nanquantile(gt, [0.0, 0.05, 0.95, 1.0])
        for p in psnrs:
            sigma = 10 ** (-p / 20)
            y = (clean + sigma * np.random.default_rng(1).standard_normal(clean.shape)).astype(np.float32)
            est = tune.estimate_slopes(y, sigma=sigma)
            rows.append({"data": name, "psnr_in": p, "slope1": est.slope1, "slope2": est.slope2,
                         "confidence": est.confidence, "gt_min": q[0], "gt_q05": q[1], "gt_q95": q[2], "gt_max": q[3],
                         "covers_q05_q95": bool(est.slope1 <= q[1] + 0.2 and est.slope2 >= q[2] - 0.2)})
    return rows


def _fmt(v, nd=2):
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.{nd}f}"
    return str(v)


def markdown(results: dict) -> str:
    m = results["machine"]
    out = [f"# Tuning benchmark ({results['machine_slug']})", "",
           f"Machine: {m['cpu']}, {m['cores']} cores; Python {m['python']}, numpy {m['numpy']}, scipy {m['scipy']}, "
           f"gpulf {m['gpulf']}; BLAS/FFT threads: 1. Command: `{results['command']}`.", "",
           "PSNR in dB of the whole 4D light field (what SURE predicts; `cv`: central view) after "
           "`filter_fft(..., clamp=False)`; auto: sigma and slopes estimated; oracle: exhaustive search by the "
           "true error; `pred err`: SURE's predicted 4D MSE over the measured one, minus 1 (with the estimated "
           "sigma, and with the true sigma); `tune/filter`: `tune.auto` wall time over one filtering pass "
           "(design + `filter_fft`) of the same light field, both best of N wall times.", ""]
    head = ("| data | grid | family | in dB | auto | oracle | oracle-auto | auto cv | oracle cv | "
            "pred err (est. sigma) | pred err (true sigma) | sigma est/true | tune s | filter s | tune/filter |")
    note = ("Real light fields: the reference is the captured light field, with its own noise (variance v, "
            "estimated on it); the estimated sigma includes that noise, so SURE then predicts the error against "
            "the noise-free scene; the `est. sigma` column adds v (1 - 2 tr(A)/N) to compare it with the error "
            "against the captured reference. The true-sigma column uses the added sigma alone.")
    out += [note, ""]
    out += [head, "|" + "---|" * (head.count("|") - 1)]
    for r in results["tuning"]:
        out.append(f"| {r['scene']} | {r['grid']} | {r['family']} | {r['psnr_in']:.0f} | {r['auto_psnr']:.2f} | "
                   f"{r['oracle_psnr']:.2f} | {r['delta_db']:+.2f} | {r['auto_psnr_cv']:.2f} | {r['oracle_psnr_cv']:.2f} | "
                   f"{100 * r['pred_err_ref']:+.1f}% | {100 * r['pred_known_err']:+.1f}% | "
                   f"{r['sigma_est'] / r['sigma']:.3f} | {r['tune_s']:.3f} | {r['filter_s']:.3f} | {r['tune_over_filter']:.2f} |")
    out += ["", summary_text(results), ""]
    if results["timing"]:
        out += ["## Tuning time on the full-size real light fields", "",
                "Hyperfan, sigma and slopes estimated (at most 2^21 samples per channel for those), 20 dB input; "
                "one filtering pass is design + `filter_fft` of the same light field.", "",
                "| data | shape | tune s | filter s | tune/filter | evaluations | stages (s) |", "|---|---|---|---|---|---|---|"]
        for r in results["timing"]:
            st = ", ".join(f"{k} {v:.2f}" for k, v in r["timings"].items())
            out.append(f"| {r['data']} | {r['shape']} | {r['tune_s']:.2f} | {r['filter_s']:.2f} | "
                       f"{r['tune_over_filter']:.2f} | {r['evaluations']} | {st} |")
        out.append("")
    out += ["## Noise estimate", "",
            "`estimate` is `tune.estimate_sigma` (hypercone method, two stages); `mad`: Donoho's wavelet MAD per view; "
            "`err` relative to sqrt(realised^2 + floor^2), the floor being the estimate on the data without added noise "
            "(real light fields carry their own noise). Poisson-Gaussian rows: the low-light camera model (clipped "
            "to [0, 1]); `true` is the realised RMS noise.", "",
            "| data | model | true sigma | floor | estimate | err | mad | mad err | gain a true/est | read var b true/est |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for r in results["noise"]:
        ab = (f"{r['gain_true']:.4g} / {r['gain_est']:.4g} | {r['read_true']:.3g} / {r['read_est']:.3g}"
              if "gain_true" in r else " | ")
        out.append(f"| {r['data']} | {r['model']} | {r['true']:.4f} | {r['clean_floor']:.4f} | {r['estimate']:.4f} | "
                   f"{100 * r['err']:+.2f}% | {_fmt(r['mad'], 4)} | {_fmt(100 * r['mad_err'])}% | {ab} |")
    out += ["", "## Slope range estimate", "",
            "`tune.estimate_slopes` (95 % of the above-noise energy) against the ground-truth slope map of the "
            "central view (HCI: `io.read_hci(...).meta['slopes']` = -disparity, the sign the estimate confirms).", "",
            "| data | in dB | slope1 | slope2 | confidence | gt min | gt q05 | gt q95 | gt max | covers q05..q95 (+-0.2) |",
            "|---|---|---|---|---|---|---|---|---|---|"]
    for r in results["slopes"]:
        out.append(f"| {r['data']} | {r['psnr_in']:.0f} | {r['slope1']:.2f} | {r['slope2']:.2f} | {r['confidence']:.2f} | "
                   f"{r['gt_min']:.2f} | {r['gt_q05']:.2f} | {r['gt_q95']:.2f} | {r['gt_max']:.2f} | {r['covers_q05_q95']} |")
    return "\n".join(out) + "\n"


def summary(results: dict) -> dict:
    rows = results["tuning"]
    hf = [r for r in rows if r["family"] == "hyperfan"]
    out = {}
    for label, sel in (("hyperfan", hf), ("all families", rows)):
        if not sel:
            continue
        out[label] = {
            "cases": len(sel),
            "max_oracle_minus_auto_db": max(r["delta_db"] for r in sel),
            "within_0.5_db": sum(r["delta_db"] <= 0.5 for r in sel),
            "max_abs_pred_err_est_sigma": max(abs(r["pred_err_ref"]) for r in sel),
            "within_10pct_est_sigma": sum(abs(r["pred_err_ref"]) <= 0.10 for r in sel),
            "max_abs_pred_err_true_sigma": max(abs(r["pred_known_err"]) for r in sel),
            "within_10pct_true_sigma": sum(abs(r["pred_known_err"]) <= 0.10 for r in sel),
            "median_tune_over_filter": float(np.median([r["tune_over_filter"] for r in sel])),
            "max_tune_over_filter": max(r["tune_over_filter"] for r in sel),
        }
    return out


def summary_text(results: dict) -> str:
    lines = []
    for label, s in results["summary"].items():
        lines.append(
            f"**{label}** ({s['cases']} cases): oracle - auto at most {s['max_oracle_minus_auto_db']:.2f} dB "
            f"({s['within_0.5_db']}/{s['cases']} within 0.5 dB); |pred err| at most "
            f"{100 * s['max_abs_pred_err_est_sigma']:.1f}% with the estimated sigma ({s['within_10pct_est_sigma']}/{s['cases']} "
            f"within 10 %), {100 * s['max_abs_pred_err_true_sigma']:.1f}% with the true sigma "
            f"({s['within_10pct_true_sigma']}/{s['cases']}); tune/filter median {s['median_tune_over_filter']:.2f}, "
            f"max {s['max_tune_over_filter']:.2f}.")
    return "\n\n".join(lines)


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = results["tuning"]
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.6))
    marks = {"hyperfan": "o", "plane": "s", "dualfan": "^", "hypercone": "D", "gaussian": "v"}
    for fam, mk in marks.items():
        sel = [r for r in rows if r["family"] == fam]
        if not sel:
            continue
        ax[0].scatter([r["oracle_psnr"] for r in sel], [r["auto_psnr"] for r in sel], marker=mk, label=fam, s=22)
        ax[1].scatter([r["true_mse"] for r in sel], [r["true_mse"] * (1 + r["pred_err_ref"]) for r in sel],
                      marker=mk, label=fam, s=22)
    lo = min(min(r["oracle_psnr"], r["auto_psnr"]) for r in rows) - 0.5
    hi = max(max(r["oracle_psnr"], r["auto_psnr"]) for r in rows) + 0.5
    ax[0].plot([lo, hi], [lo, hi], "k-", lw=0.8)
    ax[0].plot([lo, hi], [lo - 0.5, hi - 0.5], "k:", lw=0.8, label="-0.5 dB")
    ax[0].set(xlabel="oracle-tuned PSNR (dB, 4D)", ylabel="SURE-tuned PSNR (dB, 4D)", title="auto vs oracle")
    ax[0].legend(fontsize=8)
    m = [r["true_mse"] for r in rows]
    a, b = min(m) * 0.8, max(m) * 1.25
    ax[1].plot([a, b], [a, b], "k-", lw=0.8)
    ax[1].plot([a, b], [1.1 * a, 1.1 * b], "k:", lw=0.8)
    ax[1].plot([a, b], [0.9 * a, 0.9 * b], "k:", lw=0.8)
    ax[1].set(xscale="log", yscale="log", xlabel="measured MSE (4D)", ylabel="SURE-predicted MSE (estimated sigma)",
              title="SURE prediction (+-10 %)")
    hf = [r for r in rows if r["family"] == "hyperfan"]
    labels = [f"{r['scene'][:10]} {r['grid'].split(' ')[0]} {r['psnr_in']:.0f}dB" for r in hf]
    ratios = [r["tune_over_filter"] for r in hf]
    colours = ["tab:blue"] * len(hf)
    for r in results["timing"]:
        labels.append(f"{r['data'][:10]} {r['shape']} full")
        ratios.append(r["tune_over_filter"])
        colours.append("tab:orange")
    ax[2].barh(range(len(labels)), ratios, color=colours)
    ax[2].axvline(3.0, color="k", ls=":", lw=0.8, label="goal: 3 filter passes")
    ax[2].set_yticks(range(len(labels)))
    ax[2].set_yticklabels(labels, fontsize=6)
    ax[2].set(xlabel="hyperfan tuning time / one filtering pass", title="tuning cost")
    ax[2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog=__doc__.split("\n\n", 1)[1])
    ap.add_argument("--views", type=int, nargs="+", default=[9, 17], help="grid sizes (square), default 9 17")
    ap.add_argument("--size", type=int, default=64, help="simulated view size in pixels (square), default 64")
    ap.add_argument("--psnr", type=float, nargs="+", default=[10, 14, 20], help="input PSNRs in dB")
    ap.add_argument("--scenes", nargs="+", default=["layers", "tilted", "occluder"], help="simulated scenes")
    ap.add_argument("--families", nargs="+", default=list(FAMILIES), choices=FAMILIES)
    ap.add_argument("--crop", type=int, default=128, help="real light fields: central crop in pixels per view")
    ap.add_argument("--no-real", action="store_true", help="skip the real light fields")
    ap.add_argument("--repeat", type=int, default=3, help="filter pass timing: best of N")
    ap.add_argument("--tune-repeat", type=int, default=2, help="tuning timing: best of N")
    ap.add_argument("--quick", action="store_true", help="one scene, one grid, one PSNR, hyperfan only")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results", help="output folder")
    ap.add_argument("--name", default=None, help="machine name in the file names (default: from the CPU)")
    ap.add_argument("--boundary", default="default", choices=tune.BOUNDARIES,
                    help="the filter tuned for and applied: gpulf.filter with this angular boundary (default: "
                         "its default), or circular (reference.filter_fft, the toolbox's)")
    args = ap.parse_args(argv)
    global BOUNDARY
    BOUNDARY = args.boundary
    if args.quick:
        args.views, args.psnr, args.scenes, args.families, args.crop = [9], [14], ["layers"], ["hyperfan"], 64
    mach = machine()
    slug = args.name or _slug(mach)
    results = {"machine": mach, "machine_slug": slug, "command": " ".join(["python bench/tuning.py", *(argv or sys.argv[1:])]),
               "tuning": [], "timing": [], "noise": [], "slopes": []}
    sim_clean, sim_slopes = {}, {}
    print("tuning (simulated)")
    for views in args.views:
        for name in args.scenes:
            r = simulate.render(scenes(views, args.size)[name])
            clean = r.clean.astype(np.float64)
            grid = f"{views}x{views}x{args.size}x{args.size}"
            sim_clean[f"{name} {grid}"] = clean
            ct = (views - 1) // 2
            sim_slopes[f"{name} {grid}"] = (clean, r.slopes[ct, ct])
            for k, p in enumerate(args.psnr):
                results["tuning"] += run_case("simulated", name, grid, clean, p, 1000 + k, args.families,
                                              args.repeat, args.tune_repeat)
    real = {} if args.no_real else real_lightfields(args.crop)
    if real:
        print(f"tuning (real, central {args.crop}x{args.crop} crop, RGB)")
    for name, (data, _) in real.items():
        clean = data.astype(np.float64)
        grid = "x".join(map(str, data.shape[:4])) + " (crop)"
        ref_var = noise.estimate(data).rms_sigma ** 2
        for k, p in enumerate(args.psnr):
            results["tuning"] += run_case("real", name, grid, clean, p, 2000 + k, args.families,
                                          args.repeat, args.tune_repeat, ref_var)
    if not args.no_real:
        print("timing (full-size real light fields, 20 dB input, hyperfan)")
        results["timing"] = timing_rows(args.repeat, args.tune_repeat)
    print("noise estimate")
    results["noise"] = noise_rows({**sim_clean, **{n: d.astype(np.float64) for n, (d, _) in real.items()}},
                                  (0.02, 0.05, 0.1, 0.2, 0.3), seed=7)
    results["noise"] += lowlight_rows(args.views[0], args.size)
    print("slope estimate")
    results["slopes"] = slope_rows(sim_slopes, {n: (d.astype(np.float64), s) for n, (d, s) in real.items()}, args.psnr)
    results["summary"] = summary(results)
    args.out.mkdir(parents=True, exist_ok=True)
    stem = args.out / f"tuning-{slug}"
    fields = [k for k in results["tuning"][0] if k not in ("auto_params", "oracle_params", "timings")]
    with open(f"{stem}.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=fields + ["auto_params", "oracle_params"], extrasaction="ignore")
        w.writeheader()
        for r in results["tuning"]:
            w.writerow({**r, "auto_params": json.dumps(r["auto_params"]), "oracle_params": json.dumps(r["oracle_params"])})
    with open(f"{stem}.json", "w") as fh:
        json.dump(results, fh, indent=1, default=float)
    md = markdown(results)
    with open(f"{stem}.md", "w") as fh:
        fh.write(md)
    plot(results, Path(f"{stem}.png"))
    print(md)
    print(f"wrote {stem}.csv .json .md .png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
