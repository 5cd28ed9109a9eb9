"""The local web server of ``gpulf view``: the page, its assets and a small JSON/PNG API.

It listens on 127.0.0.1 only and answers only requests addressed to it by a loopback name
(the ``Host`` header; a page elsewhere cannot reach it by DNS rebinding). It serves the
files of :data:`STATIC` and the routes below, nothing else: no path is ever mapped to the
file system.

=========================  ====================================================================
``GET /``                  the page
``GET /static/NAME``       its script and style sheet
``GET /api/info``          the light field's shape, geometry, devices and a starting slope range
``GET /api/input.png``     input view ``t, s``
``GET /api/render.png``    the filtered view for the settings in the query
                           (:class:`~gpulf.view.settings.Settings`); how it was made, as JSON,
                           in the ``X-Gpulf-Info`` header
``GET /api/focus``         the slope at pixel ``v, u`` of view ``t, s`` (click-to-focus), among
                           slopes within ``limit`` (default 4) px/view, window ``radius`` 6
``GET /api/commands``      the equivalent ``gpulf render`` / ``gpulf filter`` lines, as JSON
                           (:meth:`~gpulf.view.settings.Settings.commands`)
``GET /api/settings.sh``   the same, as a file to download
=========================  ====================================================================

A mistake (a bad parameter, an input the method cannot take) is answered with status 400
and ``{"error": message}``, which the page shows; an unexpected failure with 500 and the
exception's one-line message; the server keeps running either way.

Renders run one at a time (the device is one); a render request that arrives while another
runs waits, and is answered 409 ``superseded`` as soon as a newer one of the same page arrives
(the page numbers its requests: ``client`` and ``seq`` in the query): only the newest waiting
request is ever rendered next, so dragging a slider never builds a queue. A render already
running finishes (a kernel or an FFT cannot be stopped half-way); the page has dropped its
answer by then.
"""

from __future__ import annotations

import json
import sys
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any
from urllib.parse import parse_qsl, urlsplit

from .. import _checks
from ..errors import GpulfError, ParameterError
from .session import Session, png
from .settings import Settings, query_number

__all__ = ["ViewServer", "Superseded", "Latest", "STATIC", "HOST"]

#: The only address the server binds.
HOST = "127.0.0.1"
#: URL path -> (file in gpulf/view/static, content type): everything the server serves from disk.
STATIC = {
    "/": ("index.html", "text/html; charset=utf-8"),
    "/static/app.js": ("app.js", "text/javascript; charset=utf-8"),
    "/static/app.css": ("app.css", "text/css; charset=utf-8"),
}
_LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")


class Superseded(Exception):
    """A newer render request arrived while this one waited."""


class Latest:
    """Run jobs one at a time, each client's newest waiting job only; older ones give up.

    A client (one page) numbers its requests; they may reach the server out of order (the
    browser sends them on several connections), so the order is the client's number, not the
    arrival. :meth:`run` blocks until the job has run (and returns its result) or a newer job
    of the same client has arrived (and raises :class:`Superseded`), whichever comes first.
    """

    #: Clients remembered (a page load is one); the oldest are forgotten beyond this.
    CLIENTS = 256

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._busy = False
        self._newest: dict[str, int] = {}
        self._arrivals = 0
        self.ran = 0  # jobs run and jobs given up: what a burst of requests cost
        self.superseded = 0

    def run(self, job, client: str = "", seq: int | None = None):
        """Run ``job()`` when the device is free, unless superseded first.

        Parameters
        ----------
        job : callable
        client : str
            Who asks (requests of different clients never supersede each other).
        seq : int, optional
            The client's number for this request (default: the order of arrival).
        """
        with self._cond:
            self._arrivals += 1
            me = self._arrivals if seq is None else seq
            if me < self._newest.get(client, -1):
                self.superseded += 1
                raise Superseded  # an old request that arrived late
            self._newest.pop(client, None)
            self._newest[client] = me
            while len(self._newest) > self.CLIENTS:
                self._newest.pop(next(iter(self._newest)))
            self._cond.notify_all()  # wake this client's older waiters: they are superseded now
            while self._busy and self._newest.get(client) == me:
                self._cond.wait()
            if self._newest.get(client) != me:
                self.superseded += 1
                raise Superseded
            self._busy = True
            self.ran += 1
        try:
            return job()
        finally:
            with self._cond:
                self._busy = False
                self._cond.notify_all()


def _static(name: str) -> bytes:
    return resources.files("gpulf.view").joinpath("static", name).read_bytes()


def _pair(q: dict, a: str, b: str, grid: tuple[int, int]) -> tuple[int, int]:
    """Two required indices ``q[a] < grid[0]``, ``q[b] < grid[1]``."""
    return (query_number(q, a, integer=True, lo=0, hi=grid[0] - 1),
            query_number(q, b, integer=True, lo=0, hi=grid[1] - 1))


class _Handler(BaseHTTPRequestHandler):
    server: _HTTPServer
    protocol_version = "HTTP/1.1"
    server_version = "gpulf-view"

    def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - the base class's name
        if self.server.verbose:
            sys.stderr.write("gpulf view: " + (format % args) + "\n")

    # --- answers -------------------------------------------------------------------------

    def _send(self, status: int, body: bytes, ctype: str, headers: dict | None = None) -> None:
        try:
            self.send_response(status)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            for k, v in (headers or {}).items():
                self.send_header(k, v)
            self.end_headers()
            if self.command != "HEAD":
                self.wfile.write(body)
        except (BrokenPipeError, ConnectionResetError):
            pass  # the page gave up on this answer (a newer request replaced it)

    def _json(self, obj: Any, status: int = 200) -> None:
        self._send(status, json.dumps(obj).encode(), "application/json")

    def _error(self, status: int, message: str, **extra: Any) -> None:
        self._json({"error": message, **extra}, status)

    # --- requests ------------------------------------------------------------------------

    def do_HEAD(self) -> None:  # noqa: N802 - http.server's name
        self.do_GET()

    def do_POST(self) -> None:  # noqa: N802
        self._error(HTTPStatus.METHOD_NOT_ALLOWED, "only GET requests are served")

    do_PUT = do_DELETE = do_PATCH = do_POST

    def do_GET(self) -> None:  # noqa: N802
        host = (self.headers.get("Host") or "").rsplit(":", 1)[0]
        if host not in _LOOPBACK_NAMES:
            return self._error(HTTPStatus.FORBIDDEN, f"gpulf view answers only requests to {HOST}, not to {host!r}")
        url = urlsplit(self.path)
        q = dict(parse_qsl(url.query, keep_blank_values=True))
        route = _ROUTES.get(url.path)
        if route is None and url.path not in STATIC:
            return self._error(HTTPStatus.NOT_FOUND, f"not found: {url.path} (gpulf view serves only its page and API)")
        try:
            if route is None:
                name, ctype = STATIC[url.path]
                return self._send(200, _static(name), ctype)
            route(self, q)
        except Superseded:
            self._error(HTTPStatus.CONFLICT, "superseded by a newer request", superseded=True)
        except GpulfError as exc:
            self._error(HTTPStatus.BAD_REQUEST, str(exc))
        except MemoryError:
            self._error(HTTPStatus.INSUFFICIENT_STORAGE, "out of memory: try the spatial method or fewer kept taps")
        except Exception as exc:  # a bug must not take the server down: say what it was
            first = str(exc).splitlines()[0] if str(exc) else ""
            self._error(HTTPStatus.INTERNAL_SERVER_ERROR, f"internal error: {type(exc).__name__}: {first}")

    # --- routes ------------------------------------------------------------------------

    @property
    def session(self) -> Session:
        return self.server.session

    def _info(self, q: dict) -> None:
        self._json(self.session.info())

    def _input(self, q: dict) -> None:
        view = _pair(q, "t", "s", self.session.lf.views)
        self._send(200, png(self.session.input_view(view)), "image/png")

    def _render(self, q: dict) -> None:
        settings = Settings.parse(q, self.session.lf.views, also=("client", "seq"))
        seq = query_number(q, "seq", None, integer=True, lo=0)
        done = self.server.latest.run(lambda: self.session.render(settings), q.get("client", ""), seq)
        info = {**done.info, "view": list(settings.view), "passband": settings.passband().describe()}
        self._send(200, png(done.image), "image/png", {"X-Gpulf-Info": json.dumps(info)})

    def _focus(self, q: dict) -> None:
        lf = self.session.lf
        view = _pair(q, "t", "s", lf.views)
        point = _pair(q, "v", "u", lf.shape[2:4])
        limit = query_number(q, "limit", 4.0, lo=0.05, hi=100)
        radius = query_number(q, "radius", 6, integer=True, lo=1, hi=64)
        self._json(self.session.focus(view, point, radius=radius, limit=limit).to_dict())

    def _commands(self, q: dict) -> None:
        self._json(self.session.commands(Settings.parse(q, self.session.lf.views)))

    def _script(self, q: dict) -> None:
        settings = Settings.parse(q, self.session.lf.views)
        c = self.session.commands(settings)
        text = (f"# gpulf view: {settings.passband().describe()}, view {tuple(settings.view)}\n"
                f"# the {settings.method} method, as shown:\n{c['current']}\n"
                f"# spatial (FIR taps):\n{c['spatial']}\n# exact (the view by 2D FFTs):\n{c['exact']}\n"
                f"# exact, the whole light field filtered (the same view to float32 round-off):\n{c['filter']}\n")
        self._send(200, text.encode(), "text/x-shellscript; charset=utf-8",
                   {"Content-Disposition": 'attachment; filename="gpulf-view-settings.sh"'})


_ROUTES = {
    "/api/info": _Handler._info,
    "/api/input.png": _Handler._input,
    "/api/render.png": _Handler._render,
    "/api/focus": _Handler._focus,
    "/api/commands": _Handler._commands,
    "/api/settings.sh": _Handler._script,
}


class _HTTPServer(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = False

    def __init__(self, port: int, session: Session, verbose: bool):
        self.session = session
        self.latest = Latest()
        self.verbose = verbose
        super().__init__((HOST, port), _Handler)


class ViewServer:
    """``gpulf view``'s server for one :class:`~gpulf.view.session.Session`, bound on creation.

    Parameters
    ----------
    session : Session
    port : int
        TCP port on 127.0.0.1; 0 picks a free one (see :attr:`url`).
    verbose : bool
        Log each request to stderr.

    Examples
    --------
    >>> srv = ViewServer(Session("scene.npz"))      # doctest: +SKIP
    >>> srv.start(); print(srv.url); ...; srv.close()  # doctest: +SKIP
    """

    def __init__(self, session: Session, port: int = 0, *, verbose: bool = False):
        port = _checks.number("port", port, lo=0, hi=65535, integer=True)
        try:
            self._httpd = _HTTPServer(port, session, verbose)
        except OSError as exc:
            raise ParameterError(f"cannot listen on {HOST}:{port}: {exc.strerror or exc} (choose another --port)") from None
        self._thread: threading.Thread | None = None

    @property
    def port(self) -> int:
        return int(self._httpd.server_address[1])

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.port}/"

    @property
    def latest(self) -> Latest:
        return self._httpd.latest

    def serve_forever(self) -> None:
        """Serve in this thread until :meth:`close` (from another thread) or Ctrl-C."""
        self._httpd.serve_forever(poll_interval=0.2)

    def start(self) -> ViewServer:
        """Serve in a background thread; returns self."""
        self._thread = threading.Thread(target=self.serve_forever, name="gpulf-view", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """Stop serving and release the port."""
        if self._thread is not None:
            self._httpd.shutdown()
            self._thread.join()
            self._thread = None
        self._httpd.server_close()

    def __enter__(self) -> ViewServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
