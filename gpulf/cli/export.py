"""``gpulf export``: write a self-contained C / OpenCL renderer of one filter.

Example::

    gpulf export hyperfan-c --hyperfan 0 2 --bw 0.035 --views 9 9 --keep 0.05 --precision int16
    make -C hyperfan-c && hyperfan-c/gpulf_render lf.raw out.pfm --shape 9 9 512 512 3 \\
        --dtype uint8 --view 4 4

The filter comes from the passband options of ``gpulf filter`` (designed for ``--views`` or
the ``--sample`` light field's grid), from ``--auto`` (tuned by SURE to ``--sample``), or
from a saved ``--taps`` file; ``--keep`` keeps the largest taps.
"""

from __future__ import annotations

import argparse
import sys

from ..errors import ParameterError
from ._options import add_filter_options, passband_from_args
from .filter import spec_from_args
from .render import _keep


def add_parser(sub) -> None:
    p = sub.add_parser(
        "export",
        help="write a self-contained C / OpenCL renderer of a filter (fixed point optional)",
        description="Write OUT_DIR: the filter's taps as a C header, a streaming C99 renderer (gpulf_render), "
                    "an OpenCL 1.2 host running gpulf's kernels (gpulf_cl), a Makefile and a README. "
                    "`make -C OUT_DIR` builds gpulf_render; see OUT_DIR/README.md.",
    )
    p.add_argument("output", metavar="OUT_DIR", help="the folder to write (an earlier export there is replaced)")
    add_filter_options(p, required=False)
    g = p.add_argument_group("taps")
    g.add_argument("--auto", action="store_true",
                   help="tune the passband by SURE to --sample: with a passband option only its bandwidths "
                        "(its slopes stay), alone a whole hyperfan")
    g.add_argument("--sample", metavar="LF", default=None,
                   help="a light field (any format gpulf reads): what --auto tunes to; its camera grid is the "
                        "default of --views")
    g.add_argument("--taps", metavar="FILE.npz", default=None,
                   help="export saved taps (gpulf.fir.Taps.save) instead of designing them")
    g.add_argument("--views", nargs=2, type=int, metavar=("NT", "NS"), default=None,
                   help="camera grid the taps are designed for")
    g.add_argument("--keep", type=_keep, default=None, metavar="F",
                   help="keep the largest taps: a fraction in (0, 1] (e.g. 0.05) or a count; default all")
    g.add_argument("--precision", choices=("float32", "float16", "int16"), default="float32",
                   help="weights and arithmetic of the renderer; int16: fixed point with 32-bit sums, for "
                        "devices without an FPU (default float32)")
    # spec_from_args (shared with gpulf filter) reads the method options, which an export has no use for;
    # the exported renderer sums its taps as they are (zero angular padding): --auto tunes for that
    p.set_defaults(run=run, method="spatial", memory_limit=None, backend=None, device=None, engine=None,
                   backscatter=None, backscatter_sigma=None, no_clamp=False, boundary="zero", transpose=False)


def _filter(args: argparse.Namespace):
    """The taps or passband to export, and the camera grid to design for."""
    from .. import io
    from ..design import Passband

    views = None if args.views is None else tuple(args.views)
    if args.taps is not None:
        if passband_from_args(args) is not None or args.auto:
            raise ParameterError("--taps exports saved taps: drop the passband options and --auto")
        if args.sample is not None:
            raise ParameterError("--taps exports saved taps: --sample has nothing to tune or size")
        from ..fir import Taps

        return Taps.load(args.taps), views
    if passband_from_args(args) is None and not args.auto:
        raise ParameterError("choose a passband (--hyperfan S1 S2, --plane S, ...), --auto with --sample LF, "
                             "or --taps FILE.npz")
    if args.auto and args.sample is None:
        raise ParameterError("--auto tunes to a sample light field: give --sample LF")
    spec = spec_from_args(args)
    sample = None
    if args.sample is not None:
        sample = io.read(args.sample)
        if views is None:
            views = sample.views
    if views is None:
        raise ParameterError("give --views NT NS (the camera grid to design for) or --sample LF")
    if spec.passband is not None:
        return Passband.from_dict(spec.passband), views
    from ..tune import auto

    return auto(sample, family=spec.auto, fixed=spec.fixed).passband, views


def run(args: argparse.Namespace) -> int:
    from ..export import export

    what, views = _filter(args)
    result = export(args.output, what, views=views, keep=args.keep, precision=args.precision)
    if not args.quiet:
        s = result.stored
        extra = f", samples up to {s.sample_bits_max} bits" if s.precision == "int16" else ""
        print(f"gpulf export: {len(s)} taps at {s.precision} (weights x 2^{s.shift}{extra}) -> {result.path} "
              f"(build: make -C {result.path})", file=sys.stderr)
    return 0
