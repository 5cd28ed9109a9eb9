"""``gpulf render``: one filtered view of a light field, by the spatial kernels or the exact
slice FFT, whichever is estimated faster (``--method``).

Example::

    gpulf render scene.npz out.png --hyperfan 0 2 --bw 0.035 --view 4 4 --keep 0.05 \\
        --backend opencl --taps hyperfan.npz

designs the hyperfan's FIR taps (or loads them from ``--taps`` when that file exists, and
saves them there otherwise), keeps the largest 5 %, renders view (4, 4) with
:func:`gpulf.render_slice` and writes an 8-bit sRGB PNG. With a passband and no ``--taps``
or ``--pad``, ``--method auto`` (the default) renders by the spatial kernels or by the
exact slice FFT (:mod:`gpulf.slice_fft`), whichever :func:`gpulf.ops.plan_view` estimates
faster on this machine, and says which and why. A one-line summary goes to stderr
unless ``--quiet``. ``gpulf render scene.npz view.png --view 4 4 --no-filter`` writes the
input view itself, unfiltered.

The output (and a ``--taps`` file to be saved) is checked before any work: its suffix, its
folder, and that it is not the input.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

from .. import progress
from ..errors import ParameterError
from ._options import add_filter_options, add_input_options, not_applicable, passband_from_args, read_options

#: What ``--no-filter`` leaves out: (flag, attribute) of every option that would filter.
_FILTER_OPTIONS = (("--hyperfan", "hyperfan"), ("--plane", "plane"), ("--dualfan", "dualfan"),
                   ("--hypercone", "hypercone"), ("--gaussian", "gaussian"), ("--bw", "bw"),
                   ("--hypercone-bw", "hypercone_bw"), ("--hypercone-method", "hypercone_method"),
                   ("--rolloff", "rolloff"), ("--order", "order"), ("--keep", "keep"), ("--pad", "pad"),
                   ("--taps", "taps"), ("--backend", "backend"), ("--device", "device"))
_IMAGE_SUFFIXES = (".png", ".tif", ".tiff")


def _keep(text: str) -> float | int:
    """``--keep``: a fraction in (0, 1] or a tap count > 1."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--keep must be a fraction in (0, 1] or a tap count, got {text!r}") from None
    if value > 1:
        if value != int(value):
            raise argparse.ArgumentTypeError(f"--keep above 1 is a tap count and must be an integer, got {text!r}")
        return int(value)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"--keep must be > 0, got {text!r}")
    return value


def add_parser(sub) -> None:
    p = sub.add_parser(
        "render",
        help="render one filtered view (spatial kernels or the exact slice FFT)",
        description="Filter one view of a light field, by sparse FIR taps (the paper's Section 5.4) on a "
                    "compute backend or exactly by 2D FFTs, and write it as an image.",
    )
    p.add_argument("input", metavar="IN", help="light field (any format gpulf.io.read reads)")
    p.add_argument("output", metavar="OUT", help="output image (.png, or .tif/.tiff)")
    p.add_argument("--no-filter", action="store_true",
                   help="write the input view itself, unfiltered (no passband, FIR or compute option then)")
    add_input_options(p)
    add_filter_options(p, required=False)
    g = p.add_argument_group("FIR")
    g.add_argument("--view", nargs=2, type=int, metavar=("T", "S"), default=None,
                   help="output view (camera row, column); default the centre view")
    g.add_argument("--keep", type=_keep, default=None, metavar="F",
                   help="keep the largest taps: a fraction in (0, 1] (e.g. 0.05) or a count (e.g. 40000); "
                        "default all")
    g.add_argument("--pad", nargs="+", type=int, metavar="P", default=None,
                   help="design size: 1 or 4 integers (t s v u); default automatic")
    g.add_argument("--taps", metavar="FILE.npz", default=None,
                   help="load the taps from FILE if it exists (no passband option then), "
                        "else design them and save them there")
    g = p.add_argument_group("compute")
    g.add_argument("--method", choices=("auto", "spatial", "fft"), default="auto",
                   help="spatial kernels, the exact slice by 2D FFTs, or (default) the one estimated faster; "
                        "taps (--taps, --pad) are rendered by the spatial kernels unless fft is asked for")
    g.add_argument("--engine", choices=("scipy", "numpy", "cupy"), default=None,
                   help="FFT engine of the fft method (default scipy, every core)")
    g.add_argument("--backend", choices=("opencl", "warp", "numpy"), default=None,
                   help="compute backend (default: $GPULF_BACKEND, else the first usable)")
    g.add_argument("--device", default=None, help="device name substring or index within the backend")
    g.add_argument("--bits", type=int, choices=(8, 16), default=8, help="bits per image sample (default 8)")
    p.set_defaults(run=run)


def _status(text: str) -> None:
    if progress.enabled():
        sys.stderr.write(f"\rgpulf render: {text}\033[K")
        sys.stderr.flush()


def _taps(args: argparse.Namespace, views: tuple[int, int]):
    from ..fir import Taps, design

    pb = passband_from_args(args)
    if args.taps is not None and os.path.exists(args.taps):
        if pb is not None or args.pad is not None:
            raise ParameterError(
                f"--taps {args.taps} exists and is loaded; a passband option or --pad would be ignored: "
                "drop them, or name a new --taps file to design into"
            )
        return Taps.load(args.taps), f"loaded from {args.taps}"
    if pb is None:
        raise ParameterError("choose a passband (--hyperfan S1 S2, --plane S, ...) or an existing --taps file")
    pad = None if args.pad is None else (args.pad[0] if len(args.pad) == 1 else tuple(args.pad))
    _status(f"designing {pb.describe()} taps ...")
    taps = design(pb, pad=pad, views=views)
    if args.taps is not None:
        taps.save(args.taps)
        return taps, f"designed, saved to {args.taps}"
    return taps, "designed"


def _check_outputs(args: argparse.Namespace) -> None:
    """Before any work: the image suffix, the output and a --taps file to be written."""
    from .._atomic import check_outputs

    if not args.output.lower().endswith(_IMAGE_SUFFIXES):
        raise ParameterError(f"output {args.output!r} must end in {', '.join(_IMAGE_SUFFIXES)}")
    outputs, inputs = [args.output], [args.input]
    if args.taps is not None:
        if not args.taps.lower().endswith(".npz"):
            raise ParameterError(f"--taps {args.taps!r} must end in .npz")
        (inputs if os.path.exists(args.taps) else outputs).append(args.taps)
    check_outputs(outputs, inputs)


def _read(args: argparse.Namespace):
    """The light field and the view to write, checked to fit an image."""
    from .. import _checks, io

    lf = io.read(args.input, **read_options(args, [args.input]))
    if lf.shape[-1] not in (1, 3):
        raise ParameterError(f"an image holds 1 or 3 channels, the light field has {lf.shape[-1]}")
    view = _checks.view_index("view", tuple(args.view), lf.views) if args.view is not None else lf.centre
    return lf, view


def _unfiltered(args: argparse.Namespace) -> int:
    from .. import io

    for flag, name in _FILTER_OPTIONS:
        value = getattr(args, name, None)
        if value is not None and value is not False:  # --plane 0 is given (0 == False)
            raise not_applicable(flag, "when filtering (without --no-filter)")
    lf, view = _read(args)
    io.write_image(args.output, lf.view(*view), bits=args.bits, srgb=True)
    if not args.quiet:
        sys.stderr.write(f"gpulf render: view {view}, unfiltered -> {args.output}\n")
    return 0


def _check_method(args: argparse.Namespace, by_taps: bool) -> None:
    if args.method == "fft":
        for flag, name in (("--keep", "keep"), ("--backend", "backend"), ("--device", "device")):
            if getattr(args, name) is not None and not (name == "keep" and by_taps):
                raise not_applicable(flag, "to the spatial method (not --method fft)")
    if args.method == "spatial" and args.engine is not None:
        raise not_applicable("--engine", "to the fft method")


def run(args: argparse.Namespace) -> int:
    from .. import backends, io
    from ..ops import render_slice

    _check_outputs(args)
    if args.no_filter:
        return _unfiltered(args)
    if args.pad is not None and len(args.pad) not in (1, 4):
        raise ParameterError(f"--pad takes 1 or 4 integers (t s v u), got {len(args.pad)}: {args.pad}")
    by_taps = args.taps is not None or args.pad is not None
    _check_method(args, by_taps)
    be = backends.get(args.backend, args.device)
    _status(f"reading {args.input} ...")
    lf, view = _read(args)
    nt, ns = lf.views
    start = time.perf_counter()
    if by_taps:
        taps, origin = _taps(args, (nt, ns))
        total = len(taps)
        if args.keep is not None:
            taps = taps.keep(fraction=args.keep) if isinstance(args.keep, float) else taps.keep(count=args.keep)
        filt, keep = taps, None
        what = f"{len(taps)} of {total} taps ({100.0 * len(taps) / total:.3g} %, {origin})"
    else:
        filt, keep = passband_from_args(args), args.keep
        if filt is None:
            raise ParameterError("choose a passband (--hyperfan S1 S2, --plane S, ...) or an existing --taps file")
        what = filt.describe() + ("" if keep is None else f", keeping {keep} of its taps for the spatial method")
    designed = time.perf_counter()
    _status(f"rendering view {view} ({args.method}) ...")
    img, info = render_slice(lf, filt, view, method="spatial" if by_taps and args.method == "auto" else args.method,
                             keep=keep, backend=be, engine=args.engine, return_info=True)
    done = time.perf_counter()
    io.write_image(args.output, img, bits=args.bits, srgb=True)
    if progress.enabled():
        sys.stderr.write("\r\033[K")
    if not args.quiet:
        how = f"{be.name} on {be.label}" if info["method"] == "spatial" else f"exact slice fft ({info['fft']['engine']})"
        sys.stderr.write(
            f"gpulf render: view {view}, {what}, {info['method']} by {how} ({info['reason']}): "
            f"design {designed - start:.2f} s, render {done - designed:.2f} s -> {args.output}\n"
        )
    return 0
