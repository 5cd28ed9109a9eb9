"""The frequency-domain reference: exact filtering by FFT (NumPy/SciPy only).

This is the oracle every other path in gpulf is checked against.

- :func:`filter_fft` multiplies the light field's 4D spectrum by a designed passband ``H``
  (the toolbox's ``LFFilt4DFFT``), circularly by default, or as a *linear* (zero-padded)
  convolution with the passband's impulse response when ``linear=True``.
- :func:`convolve_fft` is the linear convolution with an explicit spatial kernel (dense
  array), the oracle for the spatial-domain kernels and the hybrid method.
- :func:`shift_sum` is planar refocus by shifting and averaging the views (the toolbox's
  ``LFFiltShiftSum``), bilinear and normalised.

Filtering is *normalised* (docs/design.md): with a per-sample weight ``w`` (default 1, and 0 for
every non-finite sample, so a NaN never spreads), each colour channel of ``w * lf`` and ``w``
itself are filtered, and the output is their ratio. Where the filtered weight is at most
``min_weight`` the output is 0 and the returned weight is 0: the sample is invalid.
"""

from __future__ import annotations

import numpy as np
import scipy.fft as sfft

from . import _checks
from ._stages import stage
from .errors import ParameterError, ParameterTypeError
from .lightfield import like, unpack
from .overlap import linear_size

__all__ = ["filter_fft", "convolve_fft", "shift_sum", "impulse_response", "prepare", "normalise", "linear_size"]


def _dtype(precision: str | None, lf: np.ndarray) -> type:
    if precision is None:
        return np.float64 if lf.dtype == np.float64 else np.float32
    p = _checks.choice("precision", precision, ("single", "double"))
    return np.float32 if p == "single" else np.float64


def _workers(workers) -> int | None:
    """``workers`` for scipy.fft: None, or a non-zero integer (negative counts back from the cores)."""
    if workers is None:
        return None
    w = _checks.number("workers", workers, integer=True)
    if w == 0:
        raise ParameterError("workers must be None or a non-zero integer (threads for scipy.fft), got 0")
    return w


def prepare(lf, weight=None, name: str = "lf", dtype: type | None = None):
    """Validate a light field and weight; give non-finite samples weight 0.

    A finite sample of magnitude above :data:`gpulf._checks.MAX_SAMPLE` (1e15) counts as
    non-finite: float32 sums could overflow on it.

    Returns
    -------
    x : ndarray (Nt, Ns, Nv, Nu, C)
        The light field with non-finite samples set to 0 (a copy only where needed).
    w : ndarray (Nt, Ns, Nv, Nu) or None
        The weight, 0 where any channel of a sample is non-finite; None means all ones.
    was_4d : bool
        The input had no channel axis.
    """
    x, was_4d = _checks.lightfield(lf, name)
    if dtype is not None and x.dtype != dtype:
        x = x.astype(dtype)
    w = _checks.weight(weight, x.shape)
    finite = np.isfinite(x)
    big = _checks.MAX_SAMPLE
    if not finite.all() or float(x.max()) > big or float(x.min()) < -big:
        finite = np.abs(x) <= big  # False for NaN, +-inf and finite samples out of range
    if not finite.all():
        ok = finite.all(axis=-1)
        x = np.where(ok[..., None], x, 0).astype(x.dtype)
        w = ok.astype(x.dtype) if w is None else (w * ok).astype(w.dtype)
    return x, w, was_4d


def normalise(acc: np.ndarray, wacc: np.ndarray | None, clamp: bool, min_weight: float):
    """Divide channel sums by the weight sum; zero (and flag) samples below min_weight."""
    with stage("normalise"):
        if wacc is None:
            out = acc
            wout = None
        else:
            invalid = ~(wacc > min_weight)  # NaN-safe
            safe = np.where(invalid, 1, wacc)
            out = acc / safe[..., None]
            out[invalid] = 0
            wout = np.where(invalid, 0, wacc).astype(wacc.dtype)
    if clamp:
        with stage("clamp"):
            np.clip(out, 0, 1, out=out)
            if wout is not None:
                np.clip(wout, 0, 1, out=wout)
    return out, wout


def _check_H(H) -> np.ndarray:
    h = np.asarray(H)
    if h.dtype.kind == "c":
        raise ParameterTypeError("H must be a real magnitude response, got a complex array")
    if h.dtype.kind not in "biuf":
        raise ParameterTypeError(f"H must be a real numeric array, got dtype {h.dtype}")
    if h.ndim != 4:
        raise ParameterError(f"H must have 4 dimensions (t, s, v, u), got shape {h.shape}")
    if not np.isfinite(h).all():
        raise ParameterError("H contains non-finite values")
    return h


def impulse_response(H: np.ndarray, dtype: type = np.float64) -> np.ndarray:
    """The centred impulse response of a passband: ``fftshift(real(ifftn(H)))``.

    Offset 0 sits at index ``K // 2`` in each dimension (``K = H.shape``), so the kernel
    covers offsets ``-(K//2) .. (K-1)//2``.
    """
    h = _check_H(H)
    k = np.fft.ifftn(h.astype(np.float64)).real
    return np.fft.fftshift(k).astype(dtype)


def _run(x, w, spectra_for, crop, dtype, normalize, clamp, min_weight):
    """Filter every channel (and the weight) through ``spectra_for``; normalise; crop."""
    nchan = x.shape[-1]
    acc = np.empty(x.shape, dtype=dtype)
    ones = w is None
    for c in range(nchan):
        with stage("weighting"):
            xc = np.asarray(x[..., c] if ones else x[..., c] * w, dtype=dtype)
        y = spectra_for(xc)
        with stage("copies"):
            acc[..., c] = y[crop]
    if not normalize:
        return normalise(acc, None, clamp, min_weight)
    with stage("weight channel"):
        wsrc = np.ones(x.shape[:4], dtype=dtype) if ones else np.asarray(w, dtype=dtype)
        wacc = spectra_for(wsrc)[crop]
    return normalise(acc, wacc, clamp, min_weight)


def filter_fft(
    lf,
    H,
    weight=None,
    *,
    normalize: bool = True,
    clamp: bool = True,
    linear: bool = False,
    min_weight: float = _checks.MIN_WEIGHT,
    precision: str | None = None,
    return_weight: bool = False,
    workers: int | None = None,
):
    """Filter a light field by a passband in the frequency domain (toolbox ``LFFilt4DFFT``).

    Parameters
    ----------
    lf : array_like (Nt, Ns, Nv, Nu, C) or (Nt, Ns, Nv, Nu), or LightField
        Linear intensities, nominally in [0, 1]. uint8/uint16 are scaled by 1/255, 1/65535.
        A LightField brings its weight and gets a LightField back (filtered samples and
        weight, its geometry and metadata).
    H : ndarray, shape (Kt, Ks, Kv, Ku)
        Magnitude response in FFT order (:mod:`gpulf.design`). Circular mode (default):
        ``K >= N`` per dimension; a larger ``H`` zero-pads the light field at the high end
        (toolbox behaviour), the result is cropped back. Linear mode: any ``K``; the
        passband's centred impulse response (:func:`impulse_response`) is convolved linearly
        with the zero-padded input, so nothing wraps around.
    weight : array_like, shape (Nt, Ns, Nv, Nu), optional
        Per-sample weight in [0, 1]; non-finite samples always get weight 0.
    normalize : bool
        Normalised filtering (divide by the filtered weight). If False, ``w * lf`` is
        filtered as is.
    clamp : bool
        Clip the output (and the returned weight) to [0, 1], as the toolbox does.
    linear : bool
        Linear instead of circular convolution (see ``H``).
    min_weight : float
        Filtered weights at or below this mark invalid samples (output 0).
    precision : {None, "single", "double"}
        Arithmetic precision; None follows the input (float64 in gives double).
    return_weight : bool
        Also return the filtered weight (0 where invalid).
    workers : int, optional
        Threads for ``scipy.fft``.

    Returns
    -------
    out : ndarray (the input's shape, float32 or float64) or LightField
    weight : ndarray (Nt, Ns, Nv, Nu), only if ``return_weight``
    """
    lf, weight, template = unpack(lf, weight)
    with stage("checks"):
        x, w, was_4d = prepare(lf, weight)
        h = _check_H(H)
    linear = _checks.boolean("linear", linear)
    normalize, clamp = _checks.boolean("normalize", normalize), _checks.boolean("clamp", clamp)
    return_weight = _checks.boolean("return_weight", return_weight)
    workers = _workers(workers)
    dtype = _dtype(precision, x)
    min_weight = _checks.number("min_weight", min_weight, lo=0)
    n = x.shape[:4]
    if linear:
        with stage("kernel"):
            kernel = impulse_response(h, dtype=dtype)
        origin = tuple(k // 2 for k in h.shape)
        out, wout = convolve_fft(
            x, kernel, origin, w, normalize=normalize, clamp=clamp, min_weight=min_weight,
            precision=None if precision is None else precision, return_weight=True, workers=workers,
            _prepared=True,
        )
    else:
        if any(k < m for k, m in zip(h.shape, n)):
            raise ParameterError(
                f"H has shape {h.shape}, smaller than the light field's {n} in some dimension; "
                "design H at the light field's size (or larger, to pad), or use linear=True"
            )
        size = h.shape
        # real(ifftn(fftn(x) H)) for any real H equals filtering by its symmetric part, whose
        # half spectrum is all the real FFT needs (a no-op for designed, symmetric H).
        with stage("half spectrum"):
            hs = h.astype(dtype, copy=False)
            axes = (0, 1, 2, 3)
            half = size[3] // 2 + 1
            hh = (hs[..., :half] + np.roll(np.flip(hs, axes), 1, axes)[..., :half]) * dtype(0.5)

        def spectra_for(a):
            with stage("forward"):
                X = sfft.rfftn(a, s=size, axes=axes, workers=workers)
            with stage("product"):
                X *= hh
            with stage("inverse"):
                return sfft.irfftn(X, s=size, axes=axes, workers=workers)

        crop = tuple(slice(0, m) for m in n)
        out, wout = _run(x, w, spectra_for, crop, dtype, normalize, clamp, min_weight)
    if was_4d:
        out = out[..., 0]
    out = like(template, out, wout)
    return (out, wout) if return_weight else out


def convolve_fft(
    lf,
    kernel: np.ndarray,
    origin=None,
    weight=None,
    *,
    normalize: bool = True,
    clamp: bool = False,
    min_weight: float = _checks.MIN_WEIGHT,
    precision: str | None = None,
    return_weight: bool = False,
    workers: int | None = None,
    _prepared: bool = False,
):
    """Linear 4D convolution ``y = kernel * (w lf)`` by zero-padded FFT, normalised.

    ``y[n] = sum_k kernel[k + origin] x[n - k]`` over in-bounds samples only (zero padding),
    so no sample wraps around. The output has the input's shape (the "same" part).

    Parameters
    ----------
    kernel : ndarray, shape (Kt, Ks, Kv, Ku)
        Convolution kernel; ``kernel[origin]`` is the weight of offset 0.
    origin : tuple of 4 int, optional
        Index of offset 0 in ``kernel``; default ``K // 2``.
    clamp : bool
        Clip output to [0, 1] (default False: the oracle keeps every digit).

    Other parameters and returns as for :func:`filter_fft` (a LightField in, a LightField out).
    """
    lf, weight, template = unpack(lf, weight)
    if _prepared:
        x, w, was_4d = lf, weight, False
    else:
        x, w, was_4d = prepare(lf, weight)
    normalize, clamp = _checks.boolean("normalize", normalize), _checks.boolean("clamp", clamp)
    return_weight = _checks.boolean("return_weight", return_weight)
    min_weight = _checks.number("min_weight", min_weight, lo=0)
    workers = _workers(workers)
    k = np.asarray(kernel)
    if k.ndim != 4 or k.dtype.kind not in "iuf":
        raise ParameterError(f"kernel must be a real 4D array, got shape {k.shape}, dtype {k.dtype}")
    if not np.isfinite(k).all():
        raise ParameterError(f"kernel contains {int(np.count_nonzero(~np.isfinite(k)))} non-finite values")
    if origin is None:
        origin = tuple(s // 2 for s in k.shape)
    if isinstance(origin, str) or np.ndim(origin) != 1:
        raise ParameterTypeError(f"origin must be 4 integer indices into the kernel of shape {k.shape}, got {origin!r}")
    if len(origin) != 4:
        raise ParameterError(f"origin must have 4 entries (indices into the kernel of shape {k.shape}), got {origin!r}")
    origin = tuple(_checks.number(f"origin[{i}]", o, lo=0, hi=s - 1, integer=True)
                   for i, (o, s) in enumerate(zip(origin, k.shape)))
    dtype = _dtype(precision, x)
    n = x.shape[:4]
    size = linear_size(n, k.shape, origin)
    axes = (0, 1, 2, 3)
    with stage("kernel spectrum"):
        K = sfft.rfftn(k.astype(dtype), s=size, axes=axes, workers=workers)

    def spectra_for(a):
        with stage("forward"):
            X = sfft.rfftn(a, s=size, axes=axes, workers=workers)
        with stage("product"):
            X *= K
        with stage("inverse"):
            return sfft.irfftn(X, s=size, axes=axes, workers=workers)

    crop = tuple(slice(o, o + m) for o, m in zip(origin, n))
    out, wout = _run(x, w, spectra_for, crop, dtype, normalize, clamp, min_weight)
    if was_4d:
        out = out[..., 0]
    out = like(template, out, wout)
    return (out, wout) if return_weight else out


def _shift_slope(slope) -> tuple[float, float]:
    if isinstance(slope, (tuple, list, np.ndarray)):
        vals = _checks.vector("slope", slope, 2, lo=-1e6, hi=1e6)
        return vals[0], vals[1]
    m = _checks.number("slope", slope, lo=-1e6, hi=1e6)
    return m, m


def shift_sum(
    lf,
    slope,
    weight=None,
    *,
    extrapolate: str = "none",
    min_weight: float = _checks.MIN_WEIGHT,
    clamp: bool = False,
    return_weight: bool = False,
):
    """Planar refocus: shift each view by the slope and average (bilinear, normalised).

    Output pixel ``(v, u)`` averages ``lf[t, s]`` sampled at
    ``(v + m_v (t - tc), u + m_u (s - sc))`` with ``tc = (Nt-1)/2, sc = (Ns-1)/2``: a point
    at slope ``m`` comes into focus. gpulf shifts by exactly ``m`` per camera step; the
    toolbox's ``LFFiltShiftSum`` uses ``m N/(N-1)`` per step, which a caller can pass as
    ``slope=(m Nt/(Nt-1), m Ns/(Ns-1))`` to reproduce it.

    Parameters
    ----------
    lf : array_like (Nt, Ns, Nv, Nu, C) or (Nt, Ns, Nv, Nu), or LightField (with its weight)
    slope : float or (float, float)
        ``m`` or ``(m_v, m_u)``, pixels per camera step.
    weight : array_like (Nt, Ns, Nv, Nu), optional
    extrapolate : {"none", "nearest"}
        Samples falling outside a view: ``none`` gives them weight 0 (the normalised
        convolution of docs/design.md); ``nearest`` clamps to the view's edge (the toolbox).
    clamp : bool
        Clip the output to [0, 1].
    return_weight : bool
        Also return the summed weight per pixel (at most ``Nt * Ns``; the toolbox's last
        channel).

    Returns
    -------
    img : ndarray (Nv, Nu, C) (or (Nv, Nu) for a 4D input)
    wsum : ndarray (Nv, Nu), only if ``return_weight``
    """
    lf, weight, _ = unpack(lf, weight)
    x, w, was_4d = prepare(lf, weight)
    mv, mu = _shift_slope(slope)
    mode = _checks.choice("extrapolate", extrapolate, ("none", "nearest"))
    min_weight = _checks.number("min_weight", min_weight, lo=0)
    clamp, return_weight = _checks.boolean("clamp", clamp), _checks.boolean("return_weight", return_weight)
    nt, ns, nv, nu, nc = x.shape
    dtype = x.dtype
    acc = np.zeros((nv, nu, nc), dtype=np.float64)
    wacc = np.zeros((nv, nu), dtype=np.float64)
    tc, sc = (nt - 1) / 2.0, (ns - 1) / 2.0
    for t in range(nt):
        dv = mv * (t - tc)
        rows = _interp_rows(nv, dv, mode)
        for s in range(ns):
            du = mu * (s - sc)
            cols = _interp_rows(nu, du, mode)
            xv = x[t, s] if w is None else x[t, s] * w[t, s][..., None]
            wv = np.ones((nv, nu), dtype) if w is None else w[t, s]
            for ri, rw in rows:
                for ci, cw in cols:
                    c = rw[:, None] * cw[None, :]
                    acc += c[..., None] * xv[np.ix_(ri, ci)]
                    wacc += c * wv[np.ix_(ri, ci)]
    out, _ = normalise(acc, wacc, clamp, min_weight)
    out = out.astype(dtype)
    if was_4d:
        out = out[..., 0]
    return (out, wacc.astype(dtype)) if return_weight else out


def _interp_rows(n: int, shift: float, mode: str):
    """Bilinear sampling of positions ``arange(n) + shift``: two (index, weight) terms.

    Out-of-range samples get weight 0 (``none``) or are clamped to the edge (``nearest``).
    """
    pos = np.arange(n, dtype=np.float64) + shift
    if mode == "nearest":
        pos = np.clip(pos, 0, n - 1)
    i0 = np.floor(pos).astype(np.int64)
    f = pos - i0
    terms = []
    for idx, wt in ((i0, 1.0 - f), (i0 + 1, f)):
        ok = (idx >= 0) & (idx < n)
        terms.append((np.clip(idx, 0, n - 1), np.where(ok, wt, 0.0)))
    return terms
