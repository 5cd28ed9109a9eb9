"""Time per render of ``gpulf view``: one filtered view of a 9x9x512x512x3 light field.

What the page shows as "render": :meth:`gpulf.ops.Renderer.render_slice` with the light field
resident on the device, at each ``--keep`` fraction of the hyperfan's taps (slopes 0 to 1,
bw 0.035; ``fir.design(passband, views=(9, 9)).keep(fraction=...)``). Beside it, in the same
run and for the same taps:

- ``page``: the whole request as the page makes it, ``GET /api/render.png`` on a running
  ``ViewServer`` (render, 8-bit sRGB PNG encoding, the HTTP round trip; taps cached);
- ``one-shot``: ``gpulf.render_slice`` (input checked, prepared and uploaded inside each call):
  the baseline of the ratio, what each render would cost without a resident light field;
- the taps' design and selection, once per setting (the page caches both);
- the exact method of the page, the same view by 2D FFTs (``render_slice(method="fft")`` on
  the same Renderer): the first view (every view's spectra, kept: ``prepare_s`` of its rows),
  the same passband again, and a new passband each call (as when dragging a control).

Input: the HCI "antinous" scene (9x9x512x512x3, from ../shared/data) where present, else the
built-in demo scene rendered at that size with three channels.

    python bench/view.py                          # OpenCL (PoCL on this machine's CPU)
    python bench/view.py --backend warp --device cuda:0 --keep 0.002 0.02 0.1   # on a GPU
"""

from __future__ import annotations

import os
import statistics
import sys
import time
import urllib.request
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import RunClock, machine, markdown, parser, write_results  # noqa: E402

import gpulf  # noqa: E402
from gpulf import backends, io, simulate  # noqa: E402
from gpulf.view import Session, Settings, ViewServer  # noqa: E402

HCI = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "hci-antinous"
SHAPE = (9, 9, 512, 512, 3)


def light_field(clock: RunClock) -> tuple[gpulf.LightField, str]:
    if HCI.is_dir():
        lf = io.read(HCI)
        if lf.shape == SHAPE:
            return lf, "HCI antinous (9x9x512x512x3, ../shared/data)"
        clock.log(f"{HCI} has shape {lf.shape}, not {SHAPE}: using the demo scene")
    scene = simulate.demo_scene(geometry={"size": list(SHAPE[2:4]), "channels": SHAPE[4]})
    return simulate.render(scene).lightfield(), "gpulf demo scene rendered at 9x9x512x512x3"


def interleaved(fns: dict, reps: int, warmup: int = 1) -> dict:
    """Median, min and max time of each of ``fns``, called in turn in each round, so that a
    change of the machine's load falls on all of them alike."""
    times: dict[str, list[float]] = {name: [] for name in fns}
    for i in range(warmup + reps):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            if i >= warmup:
                times[name].append(time.perf_counter() - t0)
    return {name: {"median_s": statistics.median(ts), "min_s": min(ts), "max_s": max(ts)} for name, ts in times.items()}


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--keep", type=float, nargs="+", default=[0.002, 0.02], help="kept tap fractions")
    ap.add_argument("--backend", default="opencl")
    ap.add_argument("--device", default=None)
    ap.add_argument("--reps", type=int, default=3, help="rounds (default 3)")
    args = ap.parse_args()
    clock = RunClock()
    lf, source = light_field(clock)
    clock.log(f"input: {source}")
    be = backends.get(args.backend, args.device)
    session = Session(lf, backend=be.name, device=args.device)
    rows = []
    with ViewServer(session).start() as srv:
        for keep in args.keep:
            q = f"slope1=0&slope2=1&bw=0.035&keep={keep}&backend={be.name}"
            if session.default_device is not None:
                q += f"&device={session.default_device}"
            settings = Settings.parse(dict(x.split("=") for x in q.split("&")), lf.views)
            taps, total, design_s = session.taps(settings)
            renderer, prepare_s = session.renderer(settings.backend, settings.device)
            view = lf.centre
            clock.log(f"keep {keep}: {len(taps)} of {total} taps (design + keep {design_s:.2f} s); "
                      f"light field to the device {prepare_s:.2f} s")

            def page():
                with urllib.request.urlopen(srv.url + "api/render.png?" + q, timeout=600) as r:
                    return r.read()

            t = interleaved({"render": lambda: renderer.render_slice(taps, view), "page": page,
                             "one_shot": lambda: gpulf.render_slice(lf, taps, view, backend=be)}, args.reps)
            clock.log(f"keep {keep}: render {t['render']['min_s']:.3f} s, page {t['page']['min_s']:.3f} s, "
                      f"one-shot {t['one_shot']['min_s']:.3f} s (best of {args.reps})")
            row = {"keep": keep, "taps": len(taps), "of": total, "backend": be.name, "device": be.label}
            for name, times in t.items():
                row.update({f"{name}_min_s": times["min_s"], f"{name}_median_s": times["median_s"],
                            f"{name}_max_s": times["max_s"]})
            row.update({"one_shot_over_render": t["one_shot"]["min_s"] / t["render"]["min_s"],
                        "design_s": design_s, "prepare_s": prepare_s, "reps": args.reps})
            rows.append(row)
        pb = settings.passband()
        t0 = time.perf_counter()
        renderer.render_slice(pb, view, method="fft")  # the views' spectra, once per light field
        first = time.perf_counter() - t0
        same = interleaved({"render": lambda: renderer.render_slice(pb, view, method="fft")}, args.reps)["render"]
        bws = iter(0.035 + 1e-4 * (i + 1) for i in range(args.reps + 1))  # a new passband each call (a drag)
        new = interleaved({"render": lambda: renderer.render_slice(
            Settings(slope1=0, slope2=1, bw=next(bws)).passband(), view, method="fft")}, args.reps)["render"]
        clock.log(f"exact (2D FFTs): first view {first:.2f} s, again {same['min_s']:.3f} s, "
                  f"new passband {new['min_s']:.3f} s (best of {args.reps})")
        for what, t in (("exact (2D FFTs), same passband", same), ("exact (2D FFTs), new passband", new)):
            rows.append({"keep": what, "taps": "-", "backend": "fft", "render_min_s": t["min_s"],
                         "render_median_s": t["median_s"], "render_max_s": t["max_s"], "prepare_s": first,
                         "reps": args.reps})
    cols = ["keep", "taps", "render_min_s", "render_median_s", "page_min_s", "one_shot_min_s", "one_shot_over_render",
            "design_s", "prepare_s"]
    table = markdown(rows, cols, {c: ".3f" for c in cols[2:6]} | {"one_shot_over_render": ".2f", "design_s": ".2f",
                                                                   "prepare_s": ".2f"})
    head = (f"gpulf view, time per render of the centre view: {source}; hyperfan slopes 0..1, bw 0.035; "
            f"{be.name} on {be.label}; {args.reps} rounds after one warm-up, the three calls interleaved "
            f"in each round (load average {clock.load0:.1f} at the start, {os.getloadavg()[0]:.1f} at the end)\n\n")
    print(head + table)
    meta = {"machine": machine(), "source": source, "shape": list(lf.shape), "passband": "hyperfan 0..1 bw 0.035",
            **clock.summary(), "date": time.strftime("%Y-%m-%d")}
    stem = write_results(f"view-{be.name}", rows, meta, head + table)
    print(f"wrote {stem}.*")


if __name__ == "__main__":
    main()
