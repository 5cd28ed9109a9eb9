"""The light field being explored and everything that renders it, for one ``gpulf view``.

A :class:`Session` reads the input once (:func:`gpulf.io.read`: every format ``gpulf filter``
reads; an ``.npy`` stays memory-mapped, and the input views and click-to-focus read only what
they show), then answers the page:

- the spatial method designs the taps with :func:`gpulf.fir.design` (``views=`` the grid),
  keeps the largest with :meth:`gpulf.fir.Taps.keep` (both cached: dragging back to a setting
  costs nothing) and renders one view with :meth:`gpulf.ops.Renderer.render_slice`, the light
  field resident on the device (one :class:`~gpulf.ops.Renderer` at a time: a new backend
  replaces the old one and its device copy);
- the exact method renders the view by 2D FFTs on the same :class:`~gpulf.ops.Renderer`
  (``method="fft"``: equal to ``gpulf.filter(lf, passband, method="frequency",
  boundary="zero")[t, s]``, no
  taps dropped; the views' spectra stay resident for the next render);
- :meth:`Session.focus` estimates the slope at a clicked pixel (:func:`~gpulf.view.focus.local_slope`).

Images are for display: the first channel of a 2-channel light field, the first three of one
with more, sRGB-encoded and quantised to 8 bits by :func:`gpulf.figures.to_uint8`.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import backends, io
from ..errors import GpulfError
from ..figures import to_uint8
from ..fir import Taps
from ..fir import design as fir_design
from ..io.png import encode_png
from ..lightfield import LightField
from ..ops import Renderer
from ..fftengine import get_engine
from .focus import LocalSlope, local_slope
from .settings import Settings

__all__ = ["Session", "Rendered", "png", "display"]

#: Designs kept (each holds every tap of the support: ~23 MB for a 9x9 grid's 17x17x63x63).
_DESIGNS = 4
#: Kept-tap selections kept.
_KEPT = 16
#: Samples per channel of the central crop the initial slope range is estimated on.
_ESTIMATE_SAMPLES = 9 * 9 * 64 * 64
#: Multiply-adds (kept taps x pixels x channels) of the first render: about a second on a
#: 2-core CPU (bench/view.py: 2,295 taps of a 512x512x3 view, 1.8e9, took 1.3 to 2.0 s on
#: PoCL with the machine shared, load average 8 to 10).
_FIRST_RENDER = 1e9
#: Kept fraction of the first render at most (the paper: < 5 % suffices).
_FIRST_KEEP = 0.02


class _Cache:
    """A small least-recently-used map (thread-safe)."""

    def __init__(self, size: int):
        self.size = size
        self._d: OrderedDict = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key):
        with self._lock:
            if key in self._d:
                self._d.move_to_end(key)
                return self._d[key]
            return None

    def put(self, key, value) -> None:
        with self._lock:
            self._d[key] = value
            self._d.move_to_end(key)
            while len(self._d) > self.size:
                self._d.popitem(last=False)


def display(img: np.ndarray) -> np.ndarray:
    """The channels of an image ``(H, W, C)`` the page shows: grey (1), RGB (3), else the
    first channel (C = 2) or the first three (C > 3)."""
    c = img.shape[-1]
    if c == 1:
        return img[..., 0]
    if c == 3:
        return img
    return img[..., 0] if c == 2 else img[..., :3]


def png(img: np.ndarray) -> bytes:
    """PNG bytes of a linear image ``(H, W, C)`` as the page shows it (8-bit sRGB)."""
    return encode_png(to_uint8(display(img)), srgb=True)


@dataclass(frozen=True)
class Rendered:
    """One filtered view and how it was made.

    Attributes
    ----------
    image : ndarray (Nv, Nu, C), float32, linear
    info : dict
        ``method``, ``backend``, ``device``, ``taps``, ``of`` (spatial), ``render_s``,
        ``design_s`` (0 when the taps were cached), ``prepare_s`` (preparing the light field
        and moving it to the device, 0 when resident).
    """

    image: np.ndarray
    info: dict


def _key(settings: Settings) -> str:
    return json.dumps(settings.passband().to_dict(), sort_keys=True, default=str)


class Session:
    """A light field opened for ``gpulf view``.

    Parameters
    ----------
    source : path-like or LightField
        Anything :func:`gpulf.io.read` reads, or a light field in memory.
    backend, device : optional
        The spatial method's default backend and device (:func:`gpulf.backends.get`);
        checked now, so a wrong name fails before the server starts.
    """

    def __init__(self, source: Any, *, backend: str | None = None, device: str | int | None = None):
        if isinstance(source, LightField):
            self.lf, self.source = source, str(source.meta.get("source", "light field"))
        else:
            self.lf, self.source = io.read(source), os.fspath(source)
        be = backends.get(backend, device)
        devices = [label for name, label in backends.available() if name == be.name]
        self.default_backend = be.name
        self.default_device = devices.index(be.label) if be.label in devices else None
        self._designs = _Cache(_DESIGNS)
        self._kept = _Cache(_KEPT)
        self._renderer: tuple[tuple[str, int | None], Renderer] | None = None
        self._suggested: tuple[float, float] | None = None

    # --- what the page shows before any render --------------------------------------------

    def suggested_range(self) -> tuple[float, float]:
        """An initial slope range: a simulated scene's ``slope_range``, else
        :func:`gpulf.tune.estimate_slopes` on a central crop of the views, else (0, 1)."""
        if self._suggested is None:
            self._suggested = self._estimate_range()
        return self._suggested

    def _estimate_range(self) -> tuple[float, float]:
        scene = self.lf.meta.get("scene")
        rng = scene.get("geometry", {}).get("slope_range") if isinstance(scene, dict) else None
        if rng is not None and len(rng) == 2:
            return (float(min(rng)), float(max(rng)))
        from ..tune import estimate_slopes  # only here: the first page load

        nt, ns, nv, nu, _ = self.lf.shape
        side = max(8, int(math.sqrt(_ESTIMATE_SAMPLES / (nt * ns))))
        v0, u0 = max(0, (nv - side) // 2), max(0, (nu - side) // 2)
        crop = np.asarray(self.lf.data[:, :, v0:v0 + side, u0:u0 + side], dtype=np.float32)
        try:
            est = estimate_slopes(np.nan_to_num(crop))
        except (GpulfError, ValueError, FloatingPointError):
            return (0.0, 1.0)
        return (round(est.slope1, 2), round(est.slope2, 2))

    def info(self) -> dict:
        """What the page needs to build its controls; the first render's kept fraction is at
        most 2 % and small enough for about a second's work on a CPU (and its taps are
        designed here)."""
        nt, ns, nv, nu, nc = self.lf.shape
        g = self.lf.geometry
        geometry = None
        if g is not None:
            geometry = {**g.to_dict(), "scale": g.scale, "inv0": 0.0 if g.focus_depth == math.inf else 1.0 / g.focus_depth}
        per_backend: dict[str, int] = {}
        devices = []
        for name, label in backends.available():
            i = per_backend.get(name, 0)
            per_backend[name] = i + 1
            devices.append({"backend": name, "device": i, "label": label})
        lo, hi = self.suggested_range()
        total = len(self.design(Settings(slope1=lo, slope2=hi)))  # the first render finds it cached
        keep = min(_FIRST_KEEP, _FIRST_RENDER / (total * nv * nu * nc))
        keep = float(f"{max(keep, 1.0 / total):.2g}")
        return {
            "source": os.path.basename(self.source.rstrip("/")) or self.source, "shape": [nt, ns, nv, nu, nc],
            "centre": list(self.lf.centre), "geometry": geometry, "devices": devices,
            "backend": self.default_backend, "device": self.default_device, "slope_range": [lo, hi], "keep": keep,
            "weighted": self.lf.weight is not None,
        }

    def input_view(self, view: tuple[int, int]) -> np.ndarray:
        """View ``(t, s)`` of the input ``(Nv, Nu, C)`` (only that view is read)."""
        return self.lf.view(*view)

    def focus(self, view: tuple[int, int], point: tuple[int, int], radius: int = 6, limit: float = 4.0) -> LocalSlope:
        """The slope at pixel ``point`` of ``view`` (:func:`~gpulf.view.focus.local_slope`)."""
        return local_slope(self.lf, view, point, radius=radius, limit=limit)

    def commands(self, settings: Settings) -> dict[str, str]:
        """The command lines that compute ``settings``' view from this session's input."""
        return settings.commands(self.source)

    # --- rendering --------------------------------------------------------------------------

    def design(self, settings: Settings) -> Taps:
        """Every tap of ``settings``' passband: ``fir.design(passband, views=grid)`` (cached)."""
        key = _key(settings)
        full = self._designs.get(key)
        if full is None:
            full = fir_design(settings.passband(), views=self.lf.views)
            self._designs.put(key, full)
        return full

    def taps(self, settings: Settings) -> tuple[Taps, int, float]:
        """The kept taps of ``settings`` (``design(settings).keep(fraction=keep)``, cached),
        the design's tap count and the seconds designing and keeping took (0 when cached)."""
        key = (_key(settings), settings.keep)
        kept = self._kept.get(key)
        t0 = time.perf_counter()
        full = self.design(settings)
        if kept is not None:
            return kept, len(full), 0.0
        kept = full.keep(fraction=settings.keep)
        self._kept.put(key, kept)
        return kept, len(full), time.perf_counter() - t0

    def renderer(self, backend: str | None, device: int | None) -> tuple[Renderer, float]:
        """The resident light field on ``backend``/``device`` and the seconds it took to put
        it there (0 when it already was)."""
        name = backend or self.default_backend
        dev = device if backend is not None else self.default_device
        key = (name, dev)
        if self._renderer is not None and self._renderer[0] == key:
            return self._renderer[1], 0.0
        self._renderer = None  # free the old device copy before making the new one
        t0 = time.perf_counter()
        r = Renderer(self.lf, backend=name, device=dev)
        self._renderer = (key, r)
        return r, time.perf_counter() - t0

    def render(self, settings: Settings) -> Rendered:
        """The filtered view ``settings.view`` by ``settings.method``."""
        if settings.method == "spatial":
            return self._spatial(settings)
        return self._exact_view(settings)

    def _spatial(self, settings: Settings) -> Rendered:
        taps, total, design_s = self.taps(settings)
        r, prepare_s = self.renderer(settings.backend, settings.device)
        t0 = time.perf_counter()
        img = r.render_slice(taps, settings.view)
        render_s = time.perf_counter() - t0
        be = r.backend
        return Rendered(img, {"method": "spatial", "backend": be.name, "device": be.label, "taps": len(taps),
                              "of": total, "render_s": render_s, "design_s": design_s, "prepare_s": prepare_s})

    def _exact_view(self, settings: Settings) -> Rendered:
        r, prepare_s = self.renderer(settings.backend, settings.device)
        t0 = time.perf_counter()
        img = r.render_slice(settings.passband(), settings.view, method="fft")
        return Rendered(img, {"method": "exact", "backend": "fft", "device": f"{get_engine(None).name} FFT on the host",
                              "render_s": time.perf_counter() - t0, "design_s": 0.0, "prepare_s": prepare_s})
