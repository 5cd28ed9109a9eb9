"""``gpulf batch``: filter many light fields on Dask workers, resumably, with a manifest."""

from __future__ import annotations

import argparse
import sys

from ._options import add_filter_options, add_input_options, add_method_options, read_options


def add_parser(sub) -> None:
    p = sub.add_parser(
        "batch",
        help="filter many light fields on Dask workers (resumable, with a manifest)",
        description="Filter each INPUT (a file or folder gpulf filter reads) with the same filter options, "
                    "on a Dask cluster: a local one (--workers N processes, default the core count; or --gpus "
                    "N|all, one worker per GPU, each pinned to its GPU) or a running scheduler (--scheduler "
                    "ADDRESS; workers with --resources GPU=1 take GPU jobs). "
                    "Writes DIR/<name>-<hash>.npz (and .png with --png), the hash naming the input and every "
                    "option that shapes the result, so that runs with other options never replace earlier "
                    "results; appends one JSON line per input to DIR/manifest.jsonl. A rerun skips inputs "
                    "done before with the same options and unchanged since. Exit status 1 if any input failed.",
    )
    p.add_argument("inputs", nargs="+", metavar="INPUT")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
    add_input_options(p)
    add_filter_options(p, required=False)
    add_method_options(p, batch=True)
    c = p.add_argument_group("cluster").add_mutually_exclusive_group()
    c.add_argument("--scheduler", default=None, metavar="ADDRESS", help="a running Dask scheduler, e.g. tcp://host:8786")
    c.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local cluster: N worker processes (default: the core count; 1 for GPU jobs)")
    c.add_argument("--gpus", type=_gpus, default=None, metavar="N|all",
                   help="local cluster of one worker per GPU, the first N visible or all (found by nvidia-smi -L, "
                        "else cupy, within CUDA_VISIBLE_DEVICES), each pinned to its GPU by CUDA_VISIBLE_DEVICES "
                        "(its device 0, warp cuda:0); the FFT methods' --engine defaults to cupy; the manifest names "
                        "each job's GPU")
    o = p.add_argument_group("output")
    o.add_argument("--png", action="store_true", help="also write the centre view as an sRGB PNG")
    r = o.add_mutually_exclusive_group()
    r.add_argument("--resume", dest="force", action="store_false", default=False,
                   help="skip inputs done before with the same options (the default)")
    r.add_argument("--force", dest="force", action="store_true", help="filter every input again")
    p.set_defaults(run=run)


def _gpus(value: str) -> int | str:
    """``--gpus``: ``all`` or a count (checked by :func:`gpulf.batch.select_gpus`)."""
    if value.strip().lower() == "all":
        return "all"
    try:
        return int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"a number of GPUs or 'all', got {value!r}") from None


def run(args: argparse.Namespace) -> int:
    from .. import batch
    from .filter import spec_from_args

    spec = spec_from_args(args)
    result = batch.run(args.inputs, args.out, spec, workers=args.workers, scheduler=args.scheduler, gpus=args.gpus,
                       png=args.png, force=args.force, read_opts=read_options(args, args.inputs))
    for e in result.failures:  # errors print even with --quiet
        print(f"gpulf batch: failed: {e['input']}: {e['error']}", file=sys.stderr)
    if not args.quiet:
        print(result.summary(), file=sys.stderr)
    return 1 if result.failed else 0
