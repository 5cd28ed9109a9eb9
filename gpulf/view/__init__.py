"""``gpulf view``: an interactive focus explorer in the browser, rendering on the device.

A local web app (standard library :mod:`http.server`, on 127.0.0.1 only) shows one input view
and its filtered version side by side; the passband, its slope range (px/view and, when the
light field's geometry is known, metres), bandwidths, kept taps, method and backend are
controls, and clicking a point focuses on the slope estimated there. The page, its script and
style sheet ship in this package (``static/``); nothing is fetched from elsewhere.

- :mod:`~gpulf.view.session`: the light field and what renders it (taps, the resident
  :class:`gpulf.ops.Renderer`, the exact method), :class:`Session`;
- :mod:`~gpulf.view.server`: the HTTP server and its API, :class:`ViewServer`;
- :mod:`~gpulf.view.settings`: one render's settings and the equivalent command lines;
- :mod:`~gpulf.view.focus`: the slope at a clicked pixel, :func:`local_slope`.

Examples
--------
>>> from gpulf.view import Session, ViewServer            # doctest: +SKIP
>>> with ViewServer(Session("scene.npz"), port=8765) as srv:  # doctest: +SKIP
...     srv.serve_forever()                                # open http://127.0.0.1:8765/
"""

from __future__ import annotations

from .focus import LocalSlope, local_slope
from .server import ViewServer
from .session import Session
from .settings import Settings

__all__ = ["Session", "ViewServer", "Settings", "LocalSlope", "local_slope"]
