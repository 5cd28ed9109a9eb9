"""Backscatter compensation for imaging through turbid water (the paper's Section 7.1).

Light scattered back towards the camera by the water adds a veil to every pixel: ambient
light, ``B_inf (1 - exp(-c z))`` for a surface at distance ``z``, and the light of a lamp
beside the camera, gathered mostly close to the camera where its beam enters the view
(:mod:`gpulf.medium`; the ``backscatter`` effect of :mod:`gpulf.simulate`). The veil follows
depth and lighting, not texture, so it is smooth across the image: it is estimated as the low-frequency part of
each view, a wide Gaussian lowpass in ``(v, u)`` (:func:`estimate`), and subtracted
(:func:`remove`). :func:`compensate` does both; :func:`filter_with_compensation` wraps a focus
filter (e.g. the hyperfan) with the compensation before or after it.

What it can and cannot do: subtracting a bias that is the same over a whole region leaves
the contrast-to-noise ratio there (:func:`gpulf.metrics.cnr`) unchanged, whatever the
bias; what the compensation removes is the bias's *variation* (uneven lighting, a veil that
changes with distance across the image), which inflates the spread of each checkerboard
class. The estimate also contains the local mean of the scene itself, so structure larger
than about ``sigma_px`` is flattened with the veil, and near the edge of a bright object
the estimate blends object and surroundings, a smooth error that a focus filter, having
removed the noise, leaves as the dominant spread: where the veil is uniform the
compensation can only lose. ``sigma_px`` should be several times the largest texture worth
keeping and smaller than the scale over which the veil changes.

Both steps are linear, as are the frequency-domain focus filters, so "before" and "after"
give nearly the same result: they differ only where the filter clamps its output to [0, 1]
and at image borders (the lowpass is normalized at the borders, the filter circular).

Shapes and units: light fields are ``(Nt, Ns, Nv, Nu, C)`` or ``(Nt, Ns, Nv, Nu)``, linear
intensity; ``sigma_px`` is the standard deviation of the Gaussian in pixels, one value for
``v`` and ``u`` or a pair ``(sigma_v, sigma_u)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import scipy.fft as sfft

from . import _checks
from .errors import ParameterError, ParameterTypeError
from .lightfield import LightField
from .reference import prepare

__all__ = ["estimate", "remove", "compensate", "filter_with_compensation", "WHERE", "DEFAULT_SIGMA_PX"]

#: Where the compensation goes relative to the focus filter.
WHERE = ("before", "after")
#: A lowpass width for 256-pixel views whose textures span a few pixels (a default for a CLI option).
DEFAULT_SIGMA_PX = 32.0
#: The Gaussian is cut at this many standard deviations (relative weight exp(-18) ~ 1.5e-8).
_TRUNCATE = 6.0
_MAX_SIGMA = 1e6


def _sigma(sigma_px) -> tuple[float, float]:
    return _checks.vector("sigma_px", sigma_px, 2, lo=0, lo_open=True, hi=_MAX_SIGMA)


def _unpack(lf, weight):
    """A LightField's samples and (unless one is given) its weight, or the array itself."""
    if isinstance(lf, LightField):
        return lf.data, lf.weight if weight is None else weight
    return lf, weight


def _kernel_spectrum(n: int, sigma: float, dtype) -> tuple[np.ndarray, int]:
    """DFT of a unit-sum Gaussian along an axis of ``n`` samples, padded so nothing wraps.

    The kernel is cut at 6 sigma (weights below 1.5e-8 of the peak) or at ``n - 1``, the
    farthest two samples of the axis lie apart; a transform length ``L >= n + cut`` makes the
    circular convolution of the zero-padded axis equal to the linear one on the ``n``
    samples kept. The kernel is symmetric, so its DFT is real.
    """
    cut = min(n - 1, math.ceil(_TRUNCATE * sigma))
    length = sfft.next_fast_len(n + cut, real=True)
    d = np.arange(length)
    d = np.minimum(d, length - d)
    g = np.where(d <= cut, np.exp(-0.5 * (d / sigma) ** 2), 0.0)
    g /= g.sum()
    return sfft.fft(g).real.astype(dtype), length


def estimate(lf, sigma_px, *, weight=None, workers: int | None = None) -> np.ndarray:
    """Low-frequency bias of each view: a normalized Gaussian lowpass in ``(v, u)``.

    ``bias = G * (w x) / G * w`` per view and channel, with ``G`` a Gaussian of standard
    deviation ``sigma_px`` and ``w`` the sample weight (0 for missing and non-finite
    samples). Only samples inside the image count (no reflection at the borders), so a
    region of constant value estimates that value right up to the image's edge.

    Parameters
    ----------
    lf : array_like (Nt, Ns, Nv, Nu, C) or (Nt, Ns, Nv, Nu), or LightField
        Linear intensity.
    sigma_px : float or (float, float)
        Gaussian standard deviation in pixels, ``> 0``: one for both axes or
        ``(sigma_v, sigma_u)``.
    weight : array_like (Nt, Ns, Nv, Nu), optional
        Per-sample weight in [0, 1] (default: a LightField's own, else all 1).
    workers : int, optional
        Threads for ``scipy.fft``.

    Returns
    -------
    ndarray, the input's shape, float32 (float64 for float64 input)
        The bias; where a view has no valid sample within reach, the channel's weighted
        mean over the whole light field.
    """
    sv, su = _sigma(sigma_px)
    x, w, was_4d = prepare(*_unpack(lf, weight))
    dtype = x.dtype
    nt, ns, nv, nu, nc = x.shape
    gv, lv = _kernel_spectrum(nv, sv, dtype)
    gu, lu = _kernel_spectrum(nu, su, dtype)
    spec = gv[:, None] * gu[None, : lu // 2 + 1]

    def blur(a: np.ndarray) -> np.ndarray:  # one view, (Nv, Nu) or (Nv, Nu, C)
        f = sfft.rfftn(a, s=(lv, lu), axes=(0, 1), workers=workers)
        f *= spec if a.ndim == 2 else spec[:, :, None]
        return sfft.irfftn(f, s=(lv, lu), axes=(0, 1), workers=workers)[:nv, :nu]

    bias = np.empty(x.shape, dtype=dtype)
    if w is None:
        norm = blur(np.ones((nv, nu), dtype))[..., None]  # the same for every view
        for t in range(nt):
            for s in range(ns):
                bias[t, s] = blur(x[t, s]) / norm
    else:
        total = max(float(w.sum(dtype=np.float64)), 1e-300)
        fill = ((x * w[..., None]).sum(axis=(0, 1, 2, 3), dtype=np.float64) / total).astype(dtype)
        for t in range(nt):
            for s in range(ns):
                wv = w[t, s].astype(dtype, copy=False)
                norm = blur(wv)[..., None]
                ok = norm > _checks.MIN_WEIGHT
                bias[t, s] = np.where(ok, blur(x[t, s] * wv[..., None]) / np.where(ok, norm, 1), fill)
    return bias[..., 0] if was_4d else bias


def _offset(offset, nchan: int) -> str | np.ndarray:
    if isinstance(offset, str):
        return _checks.choice("offset", offset, ("mean",))
    return np.asarray(_checks.vector("offset", offset, nchan, lo=-1e6, hi=1e6))


def remove(lf, bias, *, offset: str | float | Sequence[float] = "mean") -> np.ndarray:
    """Subtract an estimated bias and add back a constant: ``lf - bias + offset``.

    Parameters
    ----------
    lf : array_like (Nt, Ns, Nv, Nu, C) or (Nt, Ns, Nv, Nu), or LightField
        Linear intensity.
    bias : array_like, the same shape
        E.g. from :func:`estimate`.
    offset : "mean", float or sequence of C floats
        ``"mean"`` (default): the bias's mean per channel over the whole light field, so only
        the bias's variation across pixels and views goes and the overall level stays
        (what a display needs; the result stays near [0, 1]). A number (per channel): that
        constant, e.g. 0 for the plain difference.

    Returns
    -------
    ndarray, the input's shape and float type
        Non-finite samples of ``lf`` stay non-finite.
    """
    x, was_4d = _checks.lightfield(_unpack(lf, None)[0])
    b = np.asarray(bias)
    want = x.shape[:4] if was_4d else x.shape
    if b.shape != want:
        raise ParameterError(f"bias must have the light field's shape {want}, got {b.shape}")
    if b.dtype.kind not in "biuf":
        raise ParameterTypeError(f"bias must be a real numeric array, got dtype {b.dtype}")
    b = b.reshape(x.shape).astype(x.dtype, copy=False)
    if not np.isfinite(b).all():
        raise ParameterError("bias contains non-finite values")
    off = _offset(offset, x.shape[-1])
    if isinstance(off, str):
        off = b.mean(axis=(0, 1, 2, 3), dtype=np.float64)
    out = x - b
    out += off.astype(x.dtype)
    return out[..., 0] if was_4d else out


def compensate(
    lf,
    sigma_px,
    *,
    offset: str | float | Sequence[float] = "mean",
    weight=None,
    workers: int | None = None,
) -> np.ndarray:
    """Remove the low-frequency bias (backscatter veil) of a light field.

    ``remove(lf, estimate(lf, sigma_px, weight=weight), offset=offset)``; see
    :func:`estimate` and :func:`remove` for the parameters.

    Returns
    -------
    ndarray, the input's shape, float32 (float64 for float64 input)
    """
    _sigma(sigma_px)
    x, w = _unpack(lf, weight)
    arr, _ = _checks.lightfield(x)
    _offset(offset, arr.shape[-1])
    return remove(x, estimate(x, sigma_px, weight=w, workers=workers), offset=offset)


def filter_with_compensation(
    lf,
    filter_fn: Callable[[np.ndarray], np.ndarray],
    where: str,
    sigma_px,
    *,
    offset: str | float | Sequence[float] = "mean",
    workers: int | None = None,
) -> np.ndarray:
    """Run a focus filter with backscatter compensation before or after it.

    Parameters
    ----------
    lf : array_like (Nt, Ns, Nv, Nu, C) or (Nt, Ns, Nv, Nu), or LightField
    filter_fn : callable
        Maps a light field array to the filtered one of the same shape, e.g.
        ``lambda x: gpulf.reference.filter_fft(x, H)``.
    where : {"before", "after"}
        Compensate the input (then filter) or the filter's output.
    sigma_px, offset, workers :
        As for :func:`compensate`. A LightField's weight, if any, weighs the estimate on
        the input ("before"); the filter's output is estimated with its non-finite samples
        left out.

    Returns
    -------
    ndarray, the filter's output shape

    Raises
    ------
    ParameterError, ParameterTypeError
        A bad ``where``, ``sigma_px`` or ``offset``, a ``filter_fn`` that is not callable or
        changes the shape; all but the last before any work.
    """
    where = _checks.choice("where", where, WHERE)
    if not callable(filter_fn):
        raise ParameterTypeError(f"filter_fn must be callable, got {type(filter_fn).__name__}")
    x, w = _unpack(lf, None)
    arr, was_4d = _checks.lightfield(x)
    _sigma(sigma_px)
    _offset(offset, arr.shape[-1])
    want = arr.shape[:4] if was_4d else arr.shape
    opts = {"offset": offset, "workers": workers}
    if where == "before":
        return _checked(filter_fn(compensate(x, sigma_px, weight=w, **opts)), want)
    return compensate(_checked(filter_fn(x), want), sigma_px, **opts)


def _checked(out, want: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(out)
    if a.shape != want:
        raise ParameterError(f"filter_fn returned shape {a.shape}; it must keep the light field's shape {want}")
    return a
