"""The frequency-domain reference: exact filtering by FFT (NumPy/SciPy only).

This is the oracle every other path in gpulf is checked against.

- :func:`filter_fft` multiplies the light field's 4D spectrum by a designed passband ``H``
  (the toolbox's ``LFFilt4DFFT``), circularly by default, or as a *linear* (zero-padded)
  convolution with the passband's impulse response when ``linear=True``;
  :func:`filter_half` takes the passband as the half spectrum a real FFT uses
  (:func:`gpulf.design.half_spectrum` builds it directly).
- :func:`convolve_fft` is the linear convolution with an explicit spatial kernel (dense
  array), the oracle for the spatial-domain kernels and the hybrid method.
- :func:`shift_sum` is planar refocus by shifting and averaging the views (the toolbox's
  ``LFFiltShiftSum``), bilinear and normalised.

Filtering is *normalised* (docs/design.md): with a per-sample weight ``w`` (default 1, and 0 for
every non-finite sample, so a NaN never spreads), each colour channel of ``w * lf`` and ``w``
itself are filtered, and the output is their ratio. Where the filtered weight is at most
``min_weight`` the output is 0 and the returned weight is 0: the sample is invalid.

The work is the transforms' and little else: all colour channels go through one batched
real transform pair (:meth:`gpulf.fftengine.Engine.filter`, all cores by default), in float32
for a float32 result; the passband's half spectrum is all a real transform needs; and the
filtered weight of a uniform weight needs no transform at all: under circular filtering it
is the passband's value at zero frequency, under linear convolution the sum of the kernel
over the taps that land inside the light field (:class:`BoxWeight`, from a summed-area
table of the kernel). Besides the transforms' own arrays, a call holds the result and the
filtered weight.
"""

from __future__ import annotations

import itertools
import os

import numpy as np
import scipy.fft as sfft

from . import _checks
from ._stages import stage
from .errors import ParameterError, ParameterTypeError
from .fftengine import Engine, get_engine
from .lightfield import like, unpack
from .overlap import linear_size

__all__ = ["filter_fft", "filter_half", "convolve_fft", "shift_sum", "impulse_response", "half_of", "prepare",
           "normalise", "linear_size", "BoxWeight"]


def _dtype(precision: str | None, lf: np.ndarray) -> type:
    if precision is None:
        return np.float64 if lf.dtype == np.float64 else np.float32
    p = _checks.choice("precision", precision, ("single", "double"))
    return np.float32 if p == "single" else np.float64


def _engine(engine: Engine | str | None, workers) -> Engine:
    """The FFT engine: ``engine``, or scipy on ``workers`` threads (default: every core)."""
    if workers is not None:
        w = _checks.number("workers", workers, integer=True)
        if w == 0:
            raise ParameterError("workers must be None or a non-zero integer (threads for scipy.fft), got 0")
        if engine is not None:
            raise ParameterTypeError("give workers (threads for scipy.fft) or engine, not both")
        return get_engine("scipy", workers=w if w > 0 else max(1, (os.cpu_count() or 1) + 1 + w))
    return get_engine(engine)


#: Samples per piece of :func:`_finite_range`: its min and max read the piece from cache.
_PIECE = 1 << 18


def _finite_range(a: np.ndarray) -> bool:
    """Whether every sample is finite and within +-MAX_SAMPLE: a min and a max per piece of
    the array, the second from cache, no temporary (a NaN propagates through both)."""
    big = _checks.MAX_SAMPLE
    flat = a.reshape(-1) if a.flags.c_contiguous else None
    for part in ([a] if flat is None else (flat[i:i + _PIECE] for i in range(0, flat.size, _PIECE))):
        if part.size and not (-big <= part.min() and part.max() <= big):
            return False
    return True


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
    if not _finite_range(x):
        ok = (np.abs(x) <= _checks.MAX_SAMPLE).all(axis=-1)  # False for NaN, +-inf, out of range
        x = np.where(ok[..., None], x, 0).astype(x.dtype)
        w = ok.astype(x.dtype) if w is None else (w * ok).astype(w.dtype)
    return x, w, was_4d


def normalise(acc: np.ndarray, wacc, clamp: bool, min_weight: float, *, in_place: bool = False):
    """Divide channel sums by the weight sum; zero (and flag) samples at or below min_weight.

    Parameters
    ----------
    acc : ndarray (..., C)
        The filtered channels. The result is a new contiguous array (so that a view into a
        bigger transform lets it go), or ``acc`` itself with ``in_place`` when it is
        contiguous (a transform's own output, which nobody else holds).
    wacc : ndarray (...), a number (a uniform filtered weight), or None (no normalisation)

    Returns
    -------
    out : ndarray (..., C)
    wout : ndarray (...) (0 where invalid), the number (or 0), or None
    """
    dst = acc if in_place and acc.flags.c_contiguous else None
    with stage("normalise"):
        if wacc is None:
            out, wout = (acc if dst is not None else np.array(acc, order="C")), None
        elif np.ndim(wacc) == 0:
            valid = float(wacc) > min_weight
            out = np.divide(acc, acc.dtype.type(wacc), out=dst) if valid else np.zeros(acc.shape, acc.dtype)
            wout = wacc if valid else acc.dtype.type(0)
        else:
            invalid = np.logical_not(np.greater(wacc, min_weight))  # NaN-safe
            if invalid.any():
                out = np.divide(acc, np.where(invalid, 1, wacc)[..., None], out=dst)
                out[invalid] = 0
                wout = np.where(invalid, 0, wacc)
            else:
                out = np.divide(acc, wacc[..., None], out=dst)
                wout = wacc
    if clamp:
        with stage("clamp"):
            np.clip(out, 0, 1, out=out)
            if np.ndim(wout):
                wout = np.clip(wout, 0, 1, out=wout if wout is not wacc else None)
            elif wout is not None:
                wout = min(max(wout, 0), 1)
    return out, wout


def _check_H(H, finite: bool = True) -> np.ndarray:
    h = np.asarray(H)
    if h.dtype.kind == "c":
        raise ParameterTypeError("H must be a real magnitude response, got a complex array")
    if h.dtype.kind not in "biuf":
        raise ParameterTypeError(f"H must be a real numeric array, got dtype {h.dtype}")
    if h.ndim != 4:
        raise ParameterError(f"H must have 4 dimensions (t, s, v, u), got shape {h.shape}")
    if finite and not _finite_range(h):
        raise ParameterError("H contains non-finite values (or magnitudes above 1e15)")
    return h


def half_of(H: np.ndarray, dtype: type = np.float32) -> np.ndarray:
    """The half ``[..., :Ku // 2 + 1]`` of the Hermitian-symmetric part of a real ``H``.

    ``real(ifftn(fftn(x) H))`` for any real ``H`` equals filtering by its symmetric part
    ``(H(Omega) + H(-Omega)) / 2``, whose half spectrum is all a real transform needs. For a
    designed (symmetric) ``H`` this is exactly ``H[..., :Ku // 2 + 1]``. The reflection
    ``k -> -k mod K`` of each axis is index 0 and the rest reversed, so the mirrored half is
    sixteen strided views of ``H``, added in one pass each: no index arrays, no copy of
    ``H``.
    """
    h = np.asarray(H)
    m = h.shape[3] // 2 + 1
    out = np.empty(h.shape[:3] + (m,), dtype=dtype)
    ku = h.shape[3]
    # per axis: (the output's part, the source of its mirror): index 0, then the rest reversed
    pieces = [((slice(0, 1), slice(0, 1)), (slice(1, None), slice(None, 0, -1))) for _ in range(3)]
    pieces.append(((slice(0, 1), slice(0, 1)), (slice(1, m), slice(ku - 1, ku - m, -1))))
    for parts in itertools.product(*pieces):
        dst = tuple(p[0] for p in parts)
        if all(d.start is None or d.stop is None or d.stop > d.start for d in dst) and out[dst].size:
            np.add(h[dst], h[tuple(p[1] for p in parts)], out=out[dst], dtype=dtype)
    out *= dtype(0.5)
    return out


def impulse_response(H: np.ndarray, dtype: type = np.float64) -> np.ndarray:
    """The centred impulse response of a passband: ``fftshift(real(ifftn(H)))``.

    Offset 0 sits at index ``K // 2`` in each dimension (``K = H.shape``), so the kernel
    covers offsets ``-(K//2) .. (K-1)//2``. Computed in float64 as the real inverse of the
    symmetric part's half (:func:`half_of`), on every core.
    """
    h = _check_H(H)
    k = sfft.irfftn(half_of(h, np.float64), s=h.shape, axes=(0, 1, 2, 3), workers=-1)
    return np.fft.fftshift(k).astype(dtype, copy=False)


class BoxWeight:
    """The filtered weight of a uniform weight under linear convolution, without a transform.

    With every sample of an ``n``-sample light field weighted 1, the linear convolution of
    the weight with a kernel (``y[p] = sum_j kernel[j] w[p - j + origin]``, zero outside) is
    the sum of the kernel over the taps that land inside the light field: along each axis
    the taps ``max(0, p + o - N + 1) .. min(K - 1, p + o)``. Those ranges take few distinct
    values (one for the interior, one per border sample), so the sums come from float64
    running sums of the kernel, axis by axis, differenced at the distinct ranges (each axis
    shrinks to them before the next), and are spread over the output samples by indexing:
    exact to float64 rounding (a transform gives float32's).

    Parameters
    ----------
    kernel : ndarray (Kt, Ks, Kv, Ku)
    origin : 4 ints, the index of offset 0
    n : (Nt, Ns, Nv, Nu), the light field's size
    dtype : of the result
    """

    def __init__(self, kernel: np.ndarray, origin, n, dtype: type = np.float32):
        self._index = []
        table = np.asarray(kernel, dtype=np.float64)
        for ax, (K, o, N) in enumerate(zip(table.shape, origin, n)):
            p = np.arange(N)
            lo = np.clip(p + o - N + 1, 0, K)
            hi = np.maximum(np.clip(p + o + 1, 0, K), lo)
            pairs, index = np.unique(np.stack([lo, hi], axis=1), axis=0, return_inverse=True)
            self._index.append(index.reshape(-1))
            # the sums over [lo, hi) along this axis: differences of the running sum (a 0
            # first), which shrinks the axis to its distinct ranges before the next one
            run = np.concatenate([np.zeros_like(table.take([0], axis=ax)), np.cumsum(table, axis=ax)], axis=ax)
            table = np.take(run, pairs[:, 1], axis=ax) - np.take(run, pairs[:, 0], axis=ax)
        self._table = table.astype(dtype)

    def __call__(self, ranges=None) -> np.ndarray:
        """The filtered weight on the output samples ``ranges`` (4 slices; default all)."""
        out = self._table
        for ax, index in enumerate(self._index):
            out = np.take(out, index[ranges[ax]] if ranges is not None else index, axis=ax)
        return out


def _filter(eng: Engine, x, w, spectrum, size, crop, dtype, normalize, clamp, min_weight, uniform):
    """Every channel of ``w x`` and (normalised) the weight through ``eng.filter``;
    ``uniform()`` gives the filtered weight of a uniform weight (no transform)."""
    with stage("weighting"):
        src = x.astype(dtype, copy=False) if w is None else x * w.astype(dtype, copy=False)[..., None]
    acc = eng.download(eng.filter(src, spectrum, size, crop))
    del src
    if not normalize:
        return normalise(acc, None, clamp, min_weight, in_place=True)
    if w is None:
        with stage("weight"):
            wacc = uniform()
    else:
        wacc = eng.download(eng.filter(w.astype(dtype, copy=False), spectrum, size, crop))
    return normalise(acc, wacc, clamp, min_weight, in_place=True)


def _options(normalize, clamp, min_weight, return_weight):
    return (_checks.boolean("normalize", normalize), _checks.boolean("clamp", clamp),
            _checks.number("min_weight", min_weight, lo=0), _checks.boolean("return_weight", return_weight))


def _result(out, wout, was_4d, template, shape4, return_weight):
    if np.ndim(wout) == 0 and wout is not None and (return_weight or template is not None):
        wout = np.full(shape4, wout, dtype=out.dtype)
    if was_4d:
        out = out[..., 0]
    out = like(template, out, wout)
    return (out, wout) if return_weight else out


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
    engine: Engine | str | None = None,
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
        Threads for ``scipy.fft`` (default: every core; negative counts back from them).
    engine : {"scipy", "numpy", "cupy", "pyvkfft"} or Engine, optional
        FFT engine (:func:`gpulf.fftengine.get_engine`); GPU engines transform on the device.

    Returns
    -------
    out : ndarray (the input's shape, float32 or float64) or LightField
    weight : ndarray (Nt, Ns, Nv, Nu), only if ``return_weight``
    """
    linear = _checks.boolean("linear", linear)
    with stage("checks"):
        lf, weight, template = unpack(lf, weight)
        x, w, was_4d = prepare(lf, weight)
        h = _check_H(H, finite=linear)  # circular: the symmetric part, which is all that is used, is checked
    opts = _options(normalize, clamp, min_weight, return_weight)
    eng = _engine(engine, workers)
    dtype = _dtype(precision, x)
    n = x.shape[:4]
    if linear:
        with stage("kernel"):
            kernel = impulse_response(h, dtype=dtype)
        out, wout = _convolve(eng, x, w, kernel, tuple(k // 2 for k in h.shape), dtype, *opts[:3])
        return _result(out, wout, was_4d, template, n, opts[3])
    if any(k < m for k, m in zip(h.shape, n)):
        raise ParameterError(
            f"H has shape {h.shape}, smaller than the light field's {n} in some dimension; "
            "design H at the light field's size (or larger, to pad), or use linear=True"
        )
    with stage("half spectrum"):
        hh = half_of(h, dtype)
        _check_H(hh)
    return _circular(eng, x, w, hh, h.shape, dtype, opts, was_4d, template)


def _circular(eng, x, w, hh, size, dtype, opts, was_4d, template):
    n = x.shape[:4]
    crop = tuple(slice(0, m) for m in n)
    spectrum = eng.upload(hh)
    if tuple(size) == n:
        def uniform():  # circular filtering of ones: the passband's response at zero frequency
            return float(hh[0, 0, 0, 0])
    else:
        def uniform():  # padded (toolbox): the box of ones, filtered
            return eng.download(eng.filter(np.ones(n, dtype), spectrum, size, crop))
    out, wout = _filter(eng, x, w, spectrum, size, crop, dtype, *opts[:3], uniform)
    return _result(out, wout, was_4d, template, n, opts[3])


def filter_half(
    lf,
    half,
    size=None,
    weight=None,
    *,
    normalize: bool = True,
    clamp: bool = True,
    min_weight: float = _checks.MIN_WEIGHT,
    precision: str | None = None,
    return_weight: bool = False,
    workers: int | None = None,
    engine: Engine | str | None = None,
):
    """Circular :func:`filter_fft` by a passband given as the half spectrum a real FFT uses.

    Parameters
    ----------
    half : ndarray, shape (Kt, Ks, Kv, Ku // 2 + 1)
        ``H[..., :Ku // 2 + 1]`` of a Hermitian-symmetric passband ``H`` in FFT order, as
        :func:`gpulf.design.half_spectrum` builds it (about half the cost of ``H``); taken
        as it is (no symmetrisation: a designed ``H`` is symmetric).
    size : (Kt, Ks, Kv, Ku), optional
        The passband's full shape; default the light field's ``(Nt, Ns, Nv, Nu)``.

    Other parameters and returns as for :func:`filter_fft` (circular).
    """
    with stage("checks"):
        lf, weight, template = unpack(lf, weight)
        x, w, was_4d = prepare(lf, weight)
        hh = _check_H(half)
    opts = _options(normalize, clamp, min_weight, return_weight)
    eng = _engine(engine, workers)
    dtype = _dtype(precision, x)
    n = x.shape[:4]
    size = n if size is None else _checks.shape("size", size, 4)
    if any(k < m for k, m in zip(size, n)) or hh.shape != (*size[:3], size[3] // 2 + 1):
        raise ParameterError(f"half must have shape {(*size[:3], size[3] // 2 + 1)} (size {size}, at least the light "
                             f"field's {n}), got {hh.shape}")
    return _circular(eng, x, w, hh.astype(dtype, copy=False), size, dtype, opts, was_4d, template)


def _convolve(eng, x, w, kernel, origin, dtype, normalize, clamp, min_weight):
    n = x.shape[:4]
    size = linear_size(n, kernel.shape, origin)
    with stage("kernel spectrum"):
        spectrum = eng.rfftn(np.ascontiguousarray(kernel, dtype=dtype), size)
    crop = tuple(slice(o, o + m) for o, m in zip(origin, n))
    return _filter(eng, x, w, spectrum, size, crop, dtype, normalize, clamp, min_weight,
                   lambda: BoxWeight(kernel, origin, n, dtype)())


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
    engine: Engine | str | None = None,
):
    """Linear 4D convolution ``y = kernel * (w lf)`` by zero-padded FFT, normalised.

    ``y[n] = sum_k kernel[k + origin] x[n - k]`` over in-bounds samples only (zero padding),
    so no sample wraps around. The output has the input's shape (the "same" part). The
    transforms run at the smallest fast size without wrap-around in the kept samples
    (:func:`gpulf.overlap.linear_size`), pruned to the rows that hold data (the forward) or
    are kept (the inverse).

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
    with stage("checks"):
        lf, weight, template = unpack(lf, weight)
        x, w, was_4d = prepare(lf, weight)
    opts = _options(normalize, clamp, min_weight, return_weight)
    eng = _engine(engine, workers)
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
    out, wout = _convolve(eng, x, w, k, origin, dtype, *opts[:3])
    return _result(out, wout, was_4d, template, x.shape[:4], opts[3])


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
