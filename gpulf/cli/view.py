"""``gpulf view``: explore focus interactively in the browser.

Example::

    gpulf view scene.npz --port 8765 --backend opencl

reads the light field, serves the explorer on http://127.0.0.1:8765/ (loopback only) and
opens it in the default browser (not with ``--no-browser``); Ctrl-C stops it.
"""

from __future__ import annotations

import argparse
import sys
import threading


def add_parser(sub) -> None:
    p = sub.add_parser(
        "view",
        help="explore focus interactively in the browser (a local web app)",
        description="Serve an interactive focus explorer for IN on 127.0.0.1: the input and the filtered "
                    "view side by side, the passband as controls, click-to-focus, rendered on the device "
                    "as you drag. Ctrl-C stops it.",
    )
    p.add_argument("input", metavar="IN", help="light field (any format gpulf.io.read reads)")
    p.add_argument("--port", type=int, default=0, metavar="P",
                   help="TCP port on 127.0.0.1 (default: a free one, printed)")
    p.add_argument("--no-browser", action="store_true", help="do not open a browser; just print the address")
    p.add_argument("--backend", choices=("opencl", "warp", "numpy"), default=None,
                   help="spatial method's default backend (default: $GPULF_BACKEND, else the first usable)")
    p.add_argument("--device", default=None, help="device name substring or index within the backend")
    p.add_argument("--verbose", action="store_true", help="log every request to stderr")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from ..errors import ParameterError
    from ..view import Session, ViewServer

    if not 0 <= args.port <= 65535:
        raise ParameterError(f"--port must be in [0, 65535], got {args.port}")
    session = Session(args.input, backend=args.backend, device=args.device)
    server = ViewServer(session, args.port, verbose=args.verbose)
    sys.stderr.write(f"gpulf view: {session.source} ({'x'.join(map(str, session.lf.shape))}) at {server.url} "
                     "(Ctrl-C stops)\n")
    sys.stderr.flush()
    if not args.no_browser:
        import webbrowser

        threading.Thread(target=webbrowser.open, args=(server.url,), daemon=True).start()
    try:
        server.serve_forever()
    except KeyboardInterrupt as exc:
        if type(exc) is not KeyboardInterrupt:
            raise  # SIGTERM/SIGHUP: the CLI's usual exit status
        sys.stderr.write("gpulf view: stopped\n")
        return 0
    finally:
        server.close()
    return 0
