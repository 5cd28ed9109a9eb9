"""Click-to-focus: the slope of the surface seen at one pixel, from the light field itself.

A Lambertian point at slope ``m`` seen at pixel ``(v, u)`` of view ``(t0, s0)`` appears in
view ``(t, s)`` at ``(v + m (t - t0), u + m (s - s0))`` (DESIGN.md's slope convention). At
the right slope every view samples the same surface, so the spread of those samples across
views is smallest. :func:`local_slope` minimises that spread over a small window around the
pixel:

    cost(m) = sum_p g_p sum_c sum_ts W_tsp (x_tsp(m) - mean_p(m))^2 / sum_p g_p sum_ts W_tsp

with ``x_tsp(m)`` the bilinear sample of view ``(t, s)`` (blurred by a Gaussian of
:data:`SMOOTH` pixels first) at window pixel ``p`` shifted by ``m``, ``W`` its interpolated
sample weight (0 where any of its four neighbours is out of bounds, non-finite or of weight
0), ``mean_p`` the weighted mean across views and ``g`` a Gaussian window of standard
deviation ``radius / 2``. The minimum is
found on a grid of ``step`` over ``[-limit, limit]`` and refined by golden-section search
within one step of the best grid slope. Only the window and the margin its shifts reach are
read, so a memory-mapped light field stays on disk.

This is a photo-consistency (block-matching) estimate, local where
:func:`gpulf.tune.estimate_slopes` is global: that one sees a whole light field's slope
range in its spectrum; here a pixel's window decides, so a click picks one layer out of many.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import ndimage

from .. import _checks
from ..errors import ParameterError
from ..lightfield import LightField

__all__ = ["LocalSlope", "local_slope"]

#: Golden-section iterations: the bracket of width 2 step shrinks by 0.618 each, to 1e-4 step.
_REFINE = 20
#: Gaussian blur of the views before comparing, pixels: bilinear interpolation lowers the
#: variance of noise most at half-pixel shifts, which would pull the minimum of a noisy view
#: towards slopes with many half-pixel offsets; blurred noise is smooth enough for the
#: interpolation to leave it alone.
SMOOTH = 1.0
#: Candidate slopes evaluated together (bounds the temporary arrays).
_BATCH = 16


@dataclass(frozen=True)
class LocalSlope:
    """The slope estimated at one pixel.

    Attributes
    ----------
    slope : float
        Pixels per view step.
    contrast : float
        ``1 - cost(slope) / median(cost)`` over the candidate grid, in [0, 1]: near 1 a
        clear minimum, near 0 a flat cost (no texture: the slope is a guess).
    point : (int, int)
        The pixel ``(v, u)`` in view ``view``.
    view : (int, int)
        The view ``(t0, s0)`` the pixel is in.
    """

    slope: float
    contrast: float
    point: tuple[int, int]
    view: tuple[int, int]

    def to_dict(self) -> dict:
        return {"slope": self.slope, "contrast": self.contrast, "point": list(self.point), "view": list(self.view)}


def _smooth(x: np.ndarray, ok: np.ndarray, sigma: float) -> np.ndarray:
    """Normalised Gaussian blur of each view over (v, u), invalid samples left out."""
    if sigma <= 0:
        return x
    okf = ok.astype(np.float64)
    sig = (0, 0, sigma, sigma)
    num = ndimage.gaussian_filter(x * okf[..., None], sig + (0,), mode="constant", truncate=3.0)
    den = ndimage.gaussian_filter(okf, sig, mode="constant", truncate=3.0)
    return num / np.maximum(den, 1e-12)[..., None]


class _Window:
    """The samples around one pixel that shifts of at most ``limit`` reach, and the cost."""

    def __init__(self, data: np.ndarray, weight: np.ndarray | None, view, point, radius: int, limit: float):
        nt, ns, nv, nu, _ = data.shape
        t0, s0 = view
        v0, u0 = point
        self.dt = (np.arange(nt) - t0).astype(np.float64)
        self.ds = (np.arange(ns) - s0).astype(np.float64)
        reach = int(math.ceil(limit * max(np.abs(self.dt).max(), np.abs(self.ds).max()))) + 1
        self.va, vb = max(0, v0 - radius - reach), min(nv, v0 + radius + reach + 1)
        self.ua, ub = max(0, u0 - radius - reach), min(nu, u0 + radius + reach + 1)
        x = np.asarray(data[:, :, self.va:vb, self.ua:ub], dtype=np.float64)
        self.w = (np.ones(x.shape[:4]) if weight is None
                  else np.asarray(weight[:, :, self.va:vb, self.ua:ub], dtype=np.float64))
        self.ok = np.all(np.isfinite(x), axis=-1) & (self.w > 0)
        self.x = _smooth(np.where(self.ok[..., None], x, 0.0), self.ok, SMOOTH)
        dv, du = np.mgrid[-radius:radius + 1, -radius:radius + 1]
        inside = (v0 + dv >= 0) & (v0 + dv < nv) & (u0 + du >= 0) & (u0 + du < nu)
        sigma = max(radius, 1) / 2.0
        self.pv = (v0 + dv[inside] - self.va).astype(np.float64)  # (P,) window rows, region coordinates
        self.pu = (u0 + du[inside] - self.ua).astype(np.float64)
        self.g = np.exp(-(dv[inside] ** 2 + du[inside] ** 2) / (2 * sigma**2))

    def cost(self, slopes: np.ndarray) -> np.ndarray:
        """``cost(m)`` for each of ``slopes`` (M,)."""
        out = np.empty(slopes.size)
        for a in range(0, slopes.size, _BATCH):
            m = slopes[a:a + _BATCH, None, None, None]  # (M, 1, 1, 1) against (t, s, P)
            yv = self.pv + m * self.dt[:, None, None]  # (M, Nt, 1, P)
            yu = self.pu + m * self.ds[None, :, None]  # (M, 1, Ns, P)
            yv, yu = np.broadcast_arrays(yv, yu)
            num, den = self._spread(yv, yu)
            out[a:a + _BATCH] = num / np.maximum(den, 1e-300)
        return out

    def _spread(self, yv: np.ndarray, yu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Weighted spread across views (summed over the window) and its weight, per slope."""
        nt, ns, hv, hu = self.w.shape
        iv, iu = np.floor(yv).astype(np.int64), np.floor(yu).astype(np.int64)
        fv, fu = yv - iv, yu - iu
        ti = np.arange(nt)[None, :, None, None]
        si = np.arange(ns)[None, None, :, None]
        val = 0.0
        wgt = 0.0
        known = 0.0
        for ov, ou, c in ((0, 0, (1 - fv) * (1 - fu)), (0, 1, (1 - fv) * fu), (1, 0, fv * (1 - fu)), (1, 1, fv * fu)):
            jv, ju = iv + ov, iu + ou
            inb = (jv >= 0) & (jv < hv) & (ju >= 0) & (ju < hu)
            jv, ju = np.clip(jv, 0, hv - 1), np.clip(ju, 0, hu - 1)
            ok = self.ok[ti, si, jv, ju] & inb
            val = val + (c * ok)[..., None] * self.x[ti, si, jv, ju]
            wgt = wgt + c * ok * self.w[ti, si, jv, ju]
            known = known + c * ok
        # a sample counts only where all four neighbours are in bounds and finite (else the
        # bilinear value would blend in zeros); its weight is the interpolated sample weight
        wgt = wgt * (known > 1 - 1e-9)
        n = wgt.sum(axis=(1, 2))  # (M, P)
        mean = (wgt[..., None] * val).sum(axis=(1, 2)) / np.maximum(n, 1e-300)[..., None]
        sq = (wgt[..., None] * (val - mean[:, None, None]) ** 2).sum(axis=(1, 2, 4))  # (M, P)
        g = self.g * (np.count_nonzero(wgt, axis=(1, 2)) >= 2)
        return (g * sq).sum(axis=1), (g * n).sum(axis=1)


def local_slope(
    lf: Any,
    view: tuple[int, int],
    point: tuple[int, int],
    *,
    radius: int = 5,
    limit: float = 4.0,
    step: float = 0.05,
) -> LocalSlope:
    """Estimate the slope of the surface seen at ``point`` of ``view``.

    Parameters
    ----------
    lf : LightField or array_like (Nt, Ns, Nv, Nu[, C])
        A LightField's weight (0 = invalid) is honoured; non-finite samples never count.
        May be memory-mapped: only the window and its shifted margin are read.
    view : (int, int)
        The view ``(t0, s0)`` the point is in.
    point : (int, int)
        The pixel ``(v, u)``, row and column.
    radius : int
        Half-width of the window, pixels (1 to 64).
    limit : float
        Candidate slopes span ``[-limit, limit]`` pixels per view step.
    step : float
        Grid spacing before refinement, pixels per view step.

    Returns
    -------
    LocalSlope

    Raises
    ------
    ParameterError
        A grid of one view (no parallax to measure), a point or view outside the light
        field, or no valid samples around the point.
    """
    if isinstance(lf, LightField):
        data, weight = lf.data, lf.weight
    else:
        data, _ = _checks.lightfield(lf)
        weight = None
    nt, ns, nv, nu, _ = data.shape
    if nt * ns < 2:
        raise ParameterError("click-to-focus needs at least 2 views: a single view shows no parallax")
    t0, s0 = _checks.view_index("view", view, (nt, ns))
    try:
        v0, u0 = point
    except (TypeError, ValueError):
        raise ParameterError(f"point must be a pair (v, u), got {point!r}") from None
    v0 = _checks.number("point[0] (v)", v0, lo=0, hi=nv - 1, integer=True)
    u0 = _checks.number("point[1] (u)", u0, lo=0, hi=nu - 1, integer=True)
    radius = _checks.number("radius", radius, lo=1, hi=64, integer=True)
    limit = _checks.number("limit", limit, lo=0.05, hi=100)
    step = _checks.number("step", step, lo=1e-3, hi=limit)
    win = _Window(data, weight, (t0, s0), (v0, u0), radius, limit)
    grid = np.arange(-limit, limit + step / 2, step)
    cost = win.cost(grid)
    if not np.any(win.ok):
        raise ParameterError(f"no valid samples around pixel ({v0}, {u0}) of view ({t0}, {s0})")
    k = int(np.argmin(cost))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
    best, fbest = _golden(win, lo, hi)
    if cost[k] < fbest:
        best, fbest = float(grid[k]), float(cost[k])
    med = float(np.median(cost))
    contrast = float(np.clip(1.0 - fbest / med, 0.0, 1.0)) if med > 0 else 0.0
    return LocalSlope(slope=float(best), contrast=contrast, point=(v0, u0), view=(t0, s0))


def _golden(win: _Window, lo: float, hi: float) -> tuple[float, float]:
    """Golden-section minimum of ``win.cost`` on ``[lo, hi]``: ``(slope, cost)``."""
    r = (math.sqrt(5) - 1) / 2
    a, b = lo, hi
    c, d = b - r * (b - a), a + r * (b - a)
    fc, fd = win.cost(np.array([c, d]))
    for _ in range(_REFINE):
        if fc <= fd:
            b, d, fd = d, c, fc
            c = b - r * (b - a)
            fc = float(win.cost(np.array([c]))[0])
        else:
            a, c, fc = c, d, fd
            d = a + r * (b - a)
            fd = float(win.cost(np.array([d]))[0])
    return (c, float(fc)) if fc <= fd else (d, float(fd))
