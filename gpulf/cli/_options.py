"""Command-line options shared by the commands that read and filter light fields.

Options that do not apply are refused, never ignored: an option given where it has no
effect (``--order`` with the Gaussian rolloff, ``--backscatter-sigma`` without
``--backscatter``, ``--keep`` with the frequency method, ``--pattern`` for an ``.npz``
input ...) is a usage error (exit status 2) whose message says where it applies. Options
whose default is a value (``--rolloff gaussian``) are therefore parsed with the default
None and given their value here, so that "given" and "left at the default" differ.
"""

from __future__ import annotations

import argparse
from collections.abc import Iterable

from ..design import Passband, passband
from ..errors import ParameterError
from ..planner import METHODS

#: Values of the options parsed with default None (see the module docstring).
DEFAULTS = {"rolloff": "gaussian", "order": 3, "hypercone_method": "rotated"}
#: Methods (``--method``) that may run the spatial kernels / the FFT engines.
SPATIAL_METHODS = ("spatial", "auto")
FFT_METHODS = ("frequency", "hybrid", "auto")


def not_applicable(option: str, where: str) -> ParameterError:
    """The usage error for an option given where it has no effect."""
    return ParameterError(f"{option} applies only {where}: drop it")


def add_input_options(parser: argparse.ArgumentParser) -> None:
    """How to read the input, for the formats that need telling: ``--pattern``, ``--grid``
    (view folders, RAW files) and ``--lenslet-size`` (ESLF images)."""
    g = parser.add_argument_group("input")
    g.add_argument("--pattern", default=None, metavar="PATTERN",
                   help="a folder of views (or RAW files): their file names, with {t} and {s} (camera row and "
                        "column) or {k} (view number) fields and * wildcards, e.g. 'cam_{t}-{s}.png' "
                        "(default: the Stanford, '*_{t}_{s}' and HCI names)")
    g.add_argument("--grid", nargs=2, type=int, default=None, metavar=("NT", "NS"),
                   help="a folder of views named by {k}: the camera grid, rows and columns (default square)")
    g.add_argument("--lenslet-size", nargs="+", type=int, default=None, metavar="L",
                   help="an ESLF image: pixels per lenslet tile, L or LT LS, which is also the grid of views "
                        "(default 14, the Lytro Illum)")


#: (flag, reader option, where it applies)
_INPUT_OPTIONS = (
    ("--pattern", "pattern", "to a folder of view images or RAW files"),
    ("--grid", "grid", "to a folder of view images"),
    ("--lenslet-size", "lenslet_size", "to an ESLF image (.png, .tif ...)"),
)


def read_options(args: argparse.Namespace, inputs: Iterable[str]) -> dict:
    """The :func:`gpulf.io.read` options the input options describe, each checked to apply
    to every one of ``inputs``."""
    from ..io import reader_options

    inputs = list(inputs)
    opts = {}
    for flag, name, where in _INPUT_OPTIONS:
        value = getattr(args, name, None)
        if value is None:
            continue
        if name == "lenslet_size":
            if len(value) not in (1, 2):
                raise ParameterError(f"--lenslet-size takes 1 or 2 integers (LT LS), got {len(value)}: {value}")
            value = value[0] if len(value) == 1 else tuple(value)
        elif name == "grid":
            value = tuple(value)
        for src in inputs:
            if name not in reader_options(src):
                raise not_applicable(flag, f"{where}; {src} is not one")
        opts[name] = value
    return opts


def add_filter_options(parser: argparse.ArgumentParser, required: bool = True) -> None:
    """Add the passband choice (``--hyperfan S1 S2`` | ``--plane S`` | ``--dualfan S1 S2`` |
    ``--hypercone`` | ``--gaussian``) and its parameters (``--bw``, ``--hypercone-bw``,
    ``--hypercone-method``, ``--rolloff``, ``--order``, ``--spatial-bw``)."""
    g = parser.add_argument_group("passband")
    kind = g.add_mutually_exclusive_group(required=required)
    kind.add_argument("--hyperfan", nargs=2, type=float, metavar=("SLOPE1", "SLOPE2"),
                      help="hyperfan focused on slopes SLOPE1..SLOPE2 (pixels per view)")
    kind.add_argument("--plane", type=float, metavar="SLOPE", help="planar focus at SLOPE")
    kind.add_argument("--dualfan", nargs=2, type=float, metavar=("SLOPE1", "SLOPE2"),
                      help="dual-fan between SLOPE1 and SLOPE2")
    kind.add_argument("--hypercone", action="store_true", help="hypercone (all Lambertian depths)")
    kind.add_argument("--gaussian", action="store_true", help="4D Gaussian lowpass baseline")
    g.add_argument("--bw", type=float, default=None,
                   help="bandwidth (-3 dB distance, cycles/sample); default 0.035 for hyperfan/"
                        "dual-fan/hypercone/plane, 0.1 for gaussian")
    g.add_argument("--hypercone-bw", type=float, default=None,
                   help="hyperfan only: hypercone bandwidth (default: --bw)")
    g.add_argument("--hypercone-method", choices=("rotated", "direct"), default=None,
                   help="hyperfan and hypercone: the hypercone's form (default rotated, the toolbox's)")
    g.add_argument("--rolloff", choices=("gaussian", "butter"), default=None,
                   help="passband edge: gaussian (default) or butter (Butterworth)")
    g.add_argument("--order", type=float, default=None, help="with --rolloff butter: the order (default 3)")
    g.add_argument("--spatial-bw", type=float, default=None, metavar="BW",
                   help="spatial band: also attenuate spatial frequencies beyond BW cycles/sample (-3 dB), "
                        "any passband; with --auto: held at BW (default: --auto tunes it)")


def _given(args: argparse.Namespace, name: str) -> bool:
    return getattr(args, name, None) is not None


def passband_from_args(args: argparse.Namespace) -> Passband | None:
    """The :class:`~gpulf.design.Passband` the options describe, or None if none was chosen.

    Refuses the parameters that do not apply to the chosen passband (module docstring);
    with ``--auto`` (where the command has it), those SURE does not take.
    """
    if getattr(args, "auto", False):
        for flag, name in (("--rolloff", "rolloff"), ("--order", "order"), ("--hypercone-method", "hypercone_method")):
            if _given(args, name):
                raise not_applicable(flag, "to a passband given in full (--auto tunes the default form)")
    if _given(args, "order") and args.rolloff != "butter":
        raise not_applicable("--order", "with --rolloff butter")
    if _given(args, "hypercone_bw") and args.hyperfan is None:
        raise not_applicable("--hypercone-bw", "to --hyperfan")
    if _given(args, "hypercone_method") and args.hyperfan is None and not args.hypercone:
        raise not_applicable("--hypercone-method", "to --hyperfan and --hypercone")
    opts = {"rolloff": args.rolloff or DEFAULTS["rolloff"]}
    if opts["rolloff"] == "butter":
        opts["order"] = DEFAULTS["order"] if args.order is None else args.order
    if _given(args, "spatial_bw"):
        opts["spatial_bw"] = args.spatial_bw
    method = args.hypercone_method or DEFAULTS["hypercone_method"]
    bw = args.bw
    if args.hyperfan is not None:
        s1, s2 = args.hyperfan
        return passband("hyperfan", slope1=s1, slope2=s2, bw=0.035 if bw is None else bw,
                        hypercone_bw=args.hypercone_bw, hypercone_method=method, **opts)
    if args.plane is not None:
        return passband("plane", slope=args.plane, bw=0.035 if bw is None else bw, **opts)
    if args.dualfan is not None:
        s1, s2 = args.dualfan
        return passband("dualfan", slope1=s1, slope2=s2, bw=0.035 if bw is None else bw, **opts)
    if args.hypercone:
        return passband("hypercone", bw=0.035 if bw is None else bw, method=method, **opts)
    if args.gaussian:
        return passband("gaussian", bw=0.1 if bw is None else bw, **opts)
    return None


def add_method_options(parser: argparse.ArgumentParser, *, batch: bool = False) -> None:
    """The options besides the passband that :func:`gpulf.cli.filter.spec_from_args` reads:
    ``--auto``, the method and its resources, clamping, backscatter (``gpulf filter`` and
    ``gpulf batch`` share them)."""
    parser.add_argument("--auto", action="store_true",
                        help="choose the parameters by SURE from the noisy input alone: with a passband "
                             "option, only its bandwidths (its slopes stay); alone, a whole hyperfan")
    g = parser.add_argument_group("method")
    g.add_argument("--method", default="auto", choices=("auto", *METHODS),
                   help="auto: the fastest that fits in memory (see gpulf plan); circular: the MATLAB "
                        "toolbox's LFFilt4DFFT (wraps at the borders)")
    g.add_argument("--memory-limit", default=None,
                   help=("per job, " if batch else "") + "e.g. 2GiB (default: 80%% of available memory)")
    g.add_argument("--keep", type=float, default=None,
                   help="spatial (and auto): kept taps, a fraction (<= 1) or a count")
    g.add_argument("--backend", default=None, help="spatial (and auto): opencl, warp or numpy")
    g.add_argument("--device", default=None,
                   help="spatial (and auto): device name or index"
                        + (" (warp cuda:N asks for a GPU worker)" if batch else ""))
    g.add_argument("--engine", default=None, choices=("scipy", "numpy", "cupy", "pyvkfft"),
                   help="frequency, hybrid (and auto): FFT engine (cupy, pyvkfft: on a GPU)")
    g.add_argument("--no-clamp", action="store_true", help="keep values outside [0, 1]")
    g.add_argument("--boundary", default=None, choices=("slope", "reflect", "zero"),
                   help="what the filter reads beyond the edge views: zero (default) pads; slope mirrors them "
                        "along the passband's central slope and passes in-range content intact (8-12x slower "
                        "for the FFT methods, more memory); reflect mirrors them; not with --method circular, "
                        "which wraps around")
    parser.add_argument("--transpose", action="store_true",
                        help="swap the input's camera rows and columns (t and s), for sources that name the "
                             "column first (gpulf warns when the views look transposed)")
    b = parser.add_argument_group("backscatter (turbid media)")
    b.add_argument("--backscatter", choices=("before", "after"), default=None,
                   help="remove the low-frequency veil before or after filtering")
    b.add_argument("--backscatter-sigma", type=float, default=None,
                   help="with --backscatter: the veil lowpass width, pixels (default 16)")


def check_method_options(args: argparse.Namespace) -> None:
    """Refuse the method options that do not apply to ``--method`` (module docstring)."""
    method = args.method
    if method not in SPATIAL_METHODS:
        for flag, name in (("--keep", "keep"), ("--backend", "backend"), ("--device", "device")):
            if _given(args, name):
                raise not_applicable(flag, f"to --method spatial (and auto, which may choose it), not {method}")
    if method not in FFT_METHODS and _given(args, "engine"):
        raise not_applicable("--engine", f"to --method frequency, hybrid (and auto), not {method}")
    if method == "circular" and _given(args, "memory_limit"):
        raise not_applicable("--memory-limit", "to the linear methods (--method circular computes in memory)")
    if _given(args, "backscatter_sigma") and not _given(args, "backscatter"):
        raise not_applicable("--backscatter-sigma", "with --backscatter before|after")
