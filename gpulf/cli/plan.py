"""``gpulf plan``: estimated peak memory and cost of each filtering method, and the pick."""

from __future__ import annotations

import argparse
import json
import os
import re

from ..errors import InputFileNotFoundError, ParameterError
from ._options import add_filter_options, add_input_options, passband_from_args, read_options


def add_parser(sub) -> None:
    p = sub.add_parser(
        "plan", help="estimate memory and time of each method for a light field",
        description="Estimate the peak memory and the time of each filtering method (frequency, hybrid, "
                    "spatial, circular) for a light field or a shape, one output view or the whole light "
                    "field, in memory or written to a .npy memmap, and recommend the fastest linear method "
                    "that fits the memory limit: what gpulf filter runs with the same options.",
    )
    p.add_argument("lf", metavar="LF_OR_SHAPE",
                   help="a light field file (a .npy is only opened as a memmap) or a shape NtxNsxNvxNu[xC]")
    add_input_options(p)
    add_filter_options(p)
    p.add_argument("--output", choices=("slice", "full"), default="slice",
                   help="one output view (gpulf filter to an image) or the whole light field (default: slice)")
    p.add_argument("--out", default=None, metavar="OUT",
                   help="where the output would go, as gpulf filter's OUT: a .npy is a memmap the hybrid "
                        "streams into (with its weight beside it); anything else is held in memory")
    p.add_argument("--memory-limit", default=None, metavar="BYTES",
                   help="e.g. 2GiB, 500MB (default: 80%% of the available memory)")
    p.add_argument("--taps", default=None, help="spatial methods: a tap count, or a fraction in (0, 1]")
    p.add_argument("--support", type=int, nargs=4, default=None, metavar=("KT", "KS", "KV", "KU"),
                   help="kernel support (default: from the passband)")
    p.add_argument("--engine", default=None, help="FFT engine for the hybrid method (scipy, numpy, cupy, pyvkfft)")
    p.add_argument("--json", action="store_true", help="print the plan as JSON instead of a table")
    p.set_defaults(run=run)


def _shape(text: str, args: argparse.Namespace):
    """A shape string, or the array (or its shape) a file holds, read as little as possible."""
    if re.fullmatch(r"\s*\d+(\s*[x,]\s*\d+){3,4}\s*", text):
        if read_options(args, []):
            raise ParameterError("the input options (--pattern, --grid, --lenslet-size) apply to a light field file "
                                 f"or folder, not to a shape ({text})")
        return tuple(int(v) for v in re.split(r"[x,]", text.replace(" ", "")))
    if not os.path.exists(text):
        raise InputFileNotFoundError(f"no such light field file (nor a shape like 17x17x512x512x3): {text}")
    opts = read_options(args, [text])
    from .. import io  # a .npy is mapped, not read

    return io.read(text, **opts)


def _taps(text: str | None):
    if text is None:
        return None
    try:
        return int(text)
    except ValueError:
        try:
            return float(text)
        except ValueError:
            raise ParameterError(f"--taps must be a count or a fraction in (0, 1], got {text!r}") from None


def run(args: argparse.Namespace) -> int:
    from ..filtering import plan
    from ..io import weight_path

    stream = args.out is not None and args.out.endswith(".npy")
    p = plan(_shape(args.lf, args), passband_from_args(args), args.output, args.memory_limit, _taps(args.taps),
             support=args.support, engine=args.engine, out=args.out if stream else None,
             weight_out=weight_path(args.out) if stream else None)
    if args.json:
        print(json.dumps(p.to_dict(), indent=2, default=list))
        return 0
    from ..planner import format_bytes

    print(f"light field {'x'.join(map(str, p.shape))}, kernel support {'x'.join(map(str, p.support))}, "
          f"output {p.output} {'in memory' if p.output_in_memory else 'to a memmap'}, "
          f"memory limit {format_bytes(p.memory_limit)}")
    print(p.table())
    if p.recommended is None:
        print("no method fits the memory limit")
        return 1
    print(f"recommended: {p.recommended}")
    if p.output == "slice":
        _one_view(p, passband_from_args(args), _taps(args.taps), args)
    return 0


def _one_view(p, passband, taps, args: argparse.Namespace) -> None:
    """What ``gpulf render`` would run for the centre view: the spatial kernels (at
    ``--taps``, default all) or the exact slice FFT, by :func:`gpulf.ops.plan_view`."""
    from ..ops import plan_view

    v = plan_view(p.shape, passband, None, keep=taps, support=args.support,
                  engine=args.engine if args.engine in ("scipy", "numpy", "cupy") else None)
    print("one view (gpulf render):")
    if v["spatial"] is not None:
        s = v["spatial"]
        print(f"  spatial  {s['taps']} taps in view on {s['backend']}: about {s['seconds']:.3g} s "
              f"({s['rate'] / 1e9:.3g} G multiply-adds/s{'' if s['rate_measured'] else ', the peak rate'})")
    f = v["fft"]
    print(f"  fft      exact slice by 2D FFTs on {f['engine']}: about {f['seconds']:.3g} s")
    print(f"  gpulf render --method auto picks {v['choice']}: {v['reason']}")
