"""``gpulf simulate``: render a declarative scene (TOML or JSON) to a light field file."""

from __future__ import annotations

import argparse
import os
import sys
import time


def add_parser(sub) -> None:
    from ..scenes import names

    p = sub.add_parser(
        "simulate",
        help="render a scene (TOML, JSON or built-in name) to a .npz light field",
        description="Render a declarative scene: the observed light field goes to OUT (.npz, with the "
                    "ground-truth slope map in its metadata); --clean also writes the noise-free one "
                    "(every layer, no effect), --reference what a focus filter is scored against.",
    )
    p.add_argument("scene", metavar="SCENE",
                   help=f"scene file (.toml or .json) or built-in name ({', '.join(names())})")
    p.add_argument("out", metavar="OUT.npz", help="observed light field")
    p.add_argument("--clean", metavar="CLEAN.npz", help="also write the noise-free light field")
    p.add_argument("--reference", metavar="REF.npz", help="also write the scoring reference (needs a slope_range)")
    p.add_argument("--seed", type=int, default=None, help="noise seed (default: the scene's)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from .. import simulate
    from .._atomic import check_outputs
    from ..errors import ParameterError
    from ..io import write

    outputs = [("OUT", args.out), ("--clean", args.clean), ("--reference", args.reference)]
    outputs = [(o, p) for o, p in outputs if p is not None]
    for option, path in outputs:
        if not path.endswith(".npz"):
            raise ParameterError(f"{option}: output files must end in .npz, got {path!r}")
    check_outputs([p for _, p in outputs], [args.scene] if os.path.exists(args.scene) else [])  # before any work
    scene = simulate.load_scene(args.scene)
    if args.reference is not None and scene.grid.slope_range is None:
        raise ParameterError("--reference: the scene has no geometry.slope_range, so no reference")
    t0 = time.perf_counter()
    r = simulate.render(scene, seed=args.seed)
    dt = time.perf_counter() - t0
    meta = {"scene": scene.to_dict(), "seed": r.seed, "slopes": r.slopes, "source": "gpulf simulate"}
    data = {"OUT": (r.observed, {}), "--clean": (r.clean, {"clean": True}),
            "--reference": (r.reference, {"reference": True})}
    for option, path in outputs:
        lf, extra = data[option]
        write(path, lf, geometry=scene.grid.geometry, meta={**meta, **extra})
    nt, ns, nv, nu, nc = r.observed.shape
    if not args.quiet:
        print(f"rendered '{scene.name}' ({nt}x{ns}x{nv}x{nu}x{nc}) in {dt:.2f} s -> {args.out}", file=sys.stderr)
    return 0
