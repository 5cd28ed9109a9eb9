"""``gpulf filter``: filter a light field file with one passband (or one tuned by SURE)."""

from __future__ import annotations

import argparse
import sys

from ._format import values
from ._options import (
    add_filter_options,
    add_input_options,
    add_method_options,
    check_method_options,
    not_applicable,
    passband_from_args,
    read_options,
)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "filter",
        help="filter a light field (file or view folder) with a passband",
        description="Read IN (a gpulf .npz, a view folder, an HCI folder, a toolbox .mat/ESLF, RAW files), "
                    "filter it and write OUT: .npz (the light field, its weight and metadata), .npy "
                    "(a memory map, streamed by --method hybrid) or .png/.tif (one view).",
    )
    p.add_argument("input", metavar="IN")
    p.add_argument("output", metavar="OUT")
    add_input_options(p)
    add_filter_options(p, required=False)
    add_method_options(p)
    g = p.add_argument_group("output")
    g.add_argument("--view", nargs=2, type=int, default=None, metavar=("T", "S"),
                   help="image output: the view to write (default: the centre)")
    p.set_defaults(run=run)


def spec_from_args(args: argparse.Namespace):
    """The :class:`~gpulf.pipeline.FilterSpec` of the filter options (shared with gpulf batch)."""
    from ..errors import ParameterError
    from ..pipeline import FilterSpec

    check_method_options(args)
    pb = passband_from_args(args)
    if pb is None and not args.auto:
        raise ParameterError("choose a passband (--hyperfan S1 S2, --plane S, --dualfan S1 S2, --hypercone, --gaussian) or --auto")
    auto = fixed = None
    if args.auto:
        if args.bw is not None or args.hypercone_bw is not None:
            raise ParameterError("--auto chooses the bandwidths: drop --bw / --hypercone-bw")
        auto = "hyperfan" if pb is None else pb.kind
        fixed = None if pb is None else {k: v for k, v in pb.params.items() if k.startswith("slope")} or None
        if getattr(args, "spatial_bw", None) is not None:  # held; else --auto tunes the spatial band
            fixed = {**(fixed or {}), "spatial_bw": args.spatial_bw}
        pb = None
    keep = args.keep
    if keep is not None and keep > 1:
        if keep != int(keep):
            raise ParameterError(f"--keep must be a fraction in (0, 1] or a whole count, got {keep}")
        keep = int(keep)
    return FilterSpec(
        passband=None if pb is None else pb.to_dict(), auto=auto, fixed=fixed, method=args.method,
        memory_limit=args.memory_limit, taps=keep, backend=args.backend, device=args.device, engine=args.engine,
        backscatter=args.backscatter, clamp=not args.no_clamp,
        boundary=args.boundary, transpose=args.transpose,
        **({} if args.backscatter_sigma is None else {"backscatter_sigma": args.backscatter_sigma}),
    )


def run(args: argparse.Namespace) -> int:
    from ..pipeline import process

    spec = spec_from_args(args)
    if args.view is not None and not args.output.lower().endswith((".png", ".tif", ".tiff")):
        raise not_applicable("--view", "to an image output (.png, .tif, .tiff): a .npz or .npy holds every view")
    record = process(args.input, args.output, spec, view=None if args.view is None else tuple(args.view),
                     read_opts=read_options(args, [args.input]))
    if not args.quiet:
        tuned = record.get("tuned")
        if tuned:
            print("tuned parameters: " + values(tuned.get("params", tuned)), file=sys.stderr)
        print(f"{record['passband']['kind']} via {record.get('method')} in {record['time_filter_s']:.2f} s "
              f"-> {record['output']}", file=sys.stderr)
    return 0
