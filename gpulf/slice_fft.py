"""The exact 2D slice by 2D FFTs: one output view of the linear filter, no taps dropped.

One view ``(t0, s0)`` of the exact linear filter (the frequency method of
:func:`gpulf.filter`: the linear convolution with the kernel ``k = impulse_response(H(K))``
of support ``K``, normalised) is a sum over the source views of 2D convolutions,

    out[t0, s0] = IFFT2( sum_(t, s) FFT2(w x[t, s]) * FFT2(k[t0 - t + ot, s0 - s + os]) ) / (the same for w),

over the source views whose kernel slice exists (``0 <= t0 - t + ot < Kt``), each 2D
transform zero-padded in (v, u) so that nothing wraps into the cropped view (the (v, u)
sizes of :func:`gpulf.reference.linear_size`). :class:`SliceFFT` keeps the spectra of every
view resident on its FFT engine (host for scipy/numpy, the GPU for cupy), so a further view
costs its kernel slices' spectra (cached), one multiply-accumulate over the views and one
inverse transform per channel. Without a weight map the filtered weight needs no view
spectra: it is the inverse of ``FFT2(image indicator) * sum of the kernel slices' spectra``.

Cost (``V`` = in-grid source views, ``C'`` = channels plus the weight if a map is given,
``F = Lv Lu`` the padded view size): the first view ``V C'`` forward 2D transforms and ``V``
kernel-slice transforms; every view ``V C' F / 2`` complex multiply-adds and ``C'`` inverse
transforms. The result equals ``gpulf.filter(lf, passband, method="frequency", boundary="zero")[t0, s0]``
(zero angular padding: it folds no taps) to float32 round-off of the transforms (tests/test_slice_fft.py).
"""

from __future__ import annotations

import math
import time
from collections import OrderedDict
from typing import Any

import numpy as np

from . import _checks, reference
from .backends.base import _unpack
from .errors import ParameterTypeError
from .fftengine import Engine, get_engine
from .fir import Taps, design_kernel, kernel_support

__all__ = ["SliceFFT", "render_slice_fft", "slice_fft_flops", "fft_rate", "filter_kernel"]

#: Kernel-slice spectra kept per SliceFFT (the views of a few output rows).
_KERNEL_CACHE = 4096


def _key(passband: Any) -> Any:
    to_dict = getattr(passband, "to_dict", None)
    return repr(sorted(to_dict().items())) if callable(to_dict) else id(passband)


def filter_kernel(filt: Any, grid: tuple[int, int], support=None) -> tuple[Any, np.ndarray, tuple[int, ...]]:
    """``(cache key, kernel, origin)`` of a passband (its kernel at ``support``, default
    :func:`gpulf.fir.kernel_support`) or of taps (their dense convolution kernel)."""
    if isinstance(filt, Taps):
        kernel, origin = filt.to_kernel()
        return ("taps", filt.offsets.tobytes(), filt.weights.tobytes()), kernel, origin
    if not callable(filt):
        raise ParameterTypeError(
            f"filter must be gpulf.fir.Taps or a callable shape -> H (a Passband), got {type(filt).__name__}")
    K = kernel_support(filt, grid) if support is None else _checks.shape("support", support, 4)
    kernel, origin = _kernel(filt, K)
    return (_key(filt), tuple(K)), kernel, origin


class SliceFFT:
    """A light field prepared for exact single views by 2D FFTs.

    Parameters
    ----------
    lf : array_like (Nt, Ns, Nv, Nu, C) or (Nt, Ns, Nv, Nu), or LightField
        Non-finite samples get weight 0 (:func:`gpulf.reference.prepare`).
    weight : array_like (Nt, Ns, Nv, Nu), optional
    engine : {"scipy", "numpy", "cupy"} or Engine, optional
        Where the transforms run (default scipy, every core).
    precision : {"single", "double"}
        Transforms in complex64 or complex128.

    Examples
    --------
    >>> fast = SliceFFT(lf, engine="cupy")                       # doctest: +SKIP
    >>> views = [fast.render(hf, (t, 4)) for t in range(9)]      # doctest: +SKIP
    """

    def __init__(self, lf: Any, weight: Any = None, *, engine: str | Engine | None = None,
                 precision: str = "single", _prepared: tuple | None = None):
        p = _checks.choice("precision", precision, ("single", "double"))
        self.dtype = np.float32 if p == "single" else np.float64
        if _prepared is None:
            lf, weight = _unpack(lf, weight)
            _prepared = reference.prepare(lf, weight, dtype=self.dtype)
        self._x, self._w, self._was_4d = _prepared
        self.engine = get_engine(engine)
        self._spectra: dict[tuple[int, int], Any] = {}
        self._kspec: OrderedDict = OrderedDict()

    @property
    def shape(self) -> tuple[int, int, int, int, int]:
        return tuple(self._x.shape)

    def _sizes(self, K, origin) -> tuple[tuple[int, int], tuple[slice, slice]]:
        nv, nu = self._x.shape[2:4]
        sizes, crops = [], []
        for n, k, o in zip((nv, nu), K[2:], origin[2:]):
            sizes.append(self.engine.fast_len(n + max(o, k - 1 - o), real=len(sizes) == 1))
            crops.append(slice(o, o + n))
        return tuple(sizes), tuple(crops)

    def _view_spectra(self, L) -> Any:
        """Spectra of every view (channels, then the weight if a map is given), resident:
        shape (Nt, Ns, C', Lv, Lu // 2 + 1)."""
        if L not in self._spectra:
            self._spectra.clear()  # one padded size at a time: the memory is the light field's
            x, w = self._x, self._w
            planes = np.moveaxis(x, -1, 2)  # (Nt, Ns, C, Nv, Nu), a view
            nt, ns = x.shape[:2]
            rows = []
            for t in range(nt):
                a = planes[t] if w is None else np.concatenate([planes[t] * w[t][:, None], w[t][:, None]], axis=1)
                rows.append(self.engine.rfft2(np.ascontiguousarray(a, dtype=self.dtype), L))
            self._spectra[L] = _stack(self.engine, rows)
        return self._spectra[L]

    def _kernel_spectrum(self, key, kernel, a: int, b: int, L) -> Any:
        k = (key, a, b, L)
        if k not in self._kspec:
            self._kspec[k] = self.engine.rfft2(np.ascontiguousarray(kernel[a, b], dtype=self.dtype), L)
            if len(self._kspec) > _KERNEL_CACHE:
                self._kspec.popitem(last=False)
        else:
            self._kspec.move_to_end(k)
        return self._kspec[k]

    def render(self, filter: Any, view: tuple[int, int] | None = None, *, support=None, clamp: bool = True,
               min_weight: float = _checks.MIN_WEIGHT, return_weight: bool = False):
        """One view of the exact linear filter.

        Parameters
        ----------
        filter : callable ``shape -> H`` (a :class:`gpulf.design.Passband`), or gpulf.fir.Taps
            A passband filters by its kernel at ``support`` (the frequency method of
            :func:`gpulf.filter`); taps by their dense kernel (:meth:`Taps.to_kernel`: the
            same sums as :func:`gpulf.render_slice` with those taps).
        view : (int, int), optional
            ``(t0, s0)``; default the centre view.
        support : (Kt, Ks, Kv, Ku), optional
            A passband's kernel support (default :func:`gpulf.fir.kernel_support`, as
            :func:`gpulf.filter`).
        clamp, min_weight, return_weight : as for :func:`gpulf.render_slice`.

        Returns
        -------
        img : ndarray (Nv, Nu, C) (or (Nv, Nu) for a 4D input)
        weight : ndarray (Nv, Nu), only with ``return_weight``
        """
        clamp = _checks.boolean("clamp", clamp)
        return_weight = _checks.boolean("return_weight", return_weight)
        min_weight = _checks.number("min_weight", min_weight, lo=0)
        nt, ns, nv, nu, nc = self._x.shape
        t0, s0 = _checks.view_index("view", ((nt - 1) // 2, (ns - 1) // 2) if view is None else view, (nt, ns))
        key, kernel, origin = filter_kernel(filter, (nt, ns), support)
        K = kernel.shape
        L, crop = self._sizes(K, origin)
        X = self._view_spectra(L)
        eng = self.engine
        acc = ksum = None
        for t in range(nt):
            a = t0 - t + origin[0]
            if not 0 <= a < K[0]:
                continue
            for s in range(ns):
                b = s0 - s + origin[1]
                if not 0 <= b < K[1]:
                    continue
                kf = self._kernel_spectrum(key, kernel, a, b, L)
                term = X[t, s] * kf
                acc = term if acc is None else _add(acc, term)
                if self._w is None:
                    ksum = kf.copy() if ksum is None else _add(ksum, kf)
        if acc is None:  # no kernel slice reaches this view: every pixel is invalid
            return _finish(np.zeros((nv, nu, nc), self.dtype), np.zeros((nv, nu), self.dtype), self._was_4d,
                           return_weight)
        y = eng.download(eng.irfft2(acc, L, crop))  # (C', Nv, Nu)
        if self._w is None:
            ones = eng.rfft2(np.ones((nv, nu), dtype=self.dtype), L)
            wacc = eng.download(eng.irfft2(ones * ksum, L, crop))
        else:
            y, wacc = y[:nc], y[nc]
        out, wout = reference.normalise(np.moveaxis(y, 0, -1), wacc, clamp, min_weight)
        return _finish(out.astype(self.dtype, copy=False), wout.astype(self.dtype, copy=False), self._was_4d,
                       return_weight)

    def release(self) -> None:
        """Drop the resident spectra (and the engine's caches)."""
        self._spectra.clear()
        self._kspec.clear()
        self.engine.release()


def _finish(out: np.ndarray, wout: np.ndarray, was_4d: bool, return_weight: bool):
    if was_4d:
        out = out[..., 0]
    return (out, wout) if return_weight else out


_KERNELS: OrderedDict = OrderedDict()


def _kernel(passband, K) -> tuple[np.ndarray, tuple[int, ...]]:
    """The filter's float64 kernel at support K (:func:`gpulf.fir.design_kernel`), cached:
    its design costs a 4D transform of the support."""
    key = (_key(passband), tuple(K))
    if key not in _KERNELS:
        _KERNELS[key] = design_kernel(passband, K, dtype=np.float64)
        if len(_KERNELS) > 4:
            _KERNELS.popitem(last=False)
    return _KERNELS[key]


def _stack(engine: Engine, rows: list) -> Any:
    if engine.on_host:
        return np.stack(rows)
    import cupy

    return cupy.stack(rows)


def _add(acc, term):
    acc += term
    return acc


def render_slice_fft(lf: Any, filter: Any, view: tuple[int, int] | None = None, weight: Any = None, *,
                     engine: str | Engine | None = None, precision: str = "single", support=None,
                     clamp: bool = True, min_weight: float = _checks.MIN_WEIGHT, return_weight: bool = False):
    """One exact view (:class:`SliceFFT` made and used once)."""
    return SliceFFT(lf, weight, engine=engine, precision=precision).render(
        filter, view, support=support, clamp=clamp, min_weight=min_weight, return_weight=return_weight)


def slice_fft_flops(shape, support, *, weighted: bool, resident: bool, views: int | None = None) -> float:
    """Floating-point operations of one exact view (2.5 n log2 n per real 2D transform of
    n samples): the view spectra unless ``resident``, the kernel slices of the ``views``
    in-grid source views (default all that the support reaches), the multiply-adds (8 flops
    per complex product and sum), the inverses."""
    nt, ns, nv, nu, nc = (int(x) for x in shape)
    kt, ks, kv, ku = (int(x) for x in support)
    f = (nv + kv // 2) * (nu + ku // 2)
    fft2 = 2.5 * f * math.log2(max(f, 2))
    if views is None:
        views = min(nt, kt) * min(ns, ks)
    planes = nc + (1 if weighted else 0)
    total = views * fft2 + views * planes * 4 * f + (planes + 1) * fft2
    if not resident:
        total += nt * ns * planes * fft2
    return total


_RATES: dict[str, float] = {}


def fft_rate(engine: Engine) -> float:
    """The engine's measured rate on batched 2D real transform pairs, flop/s (in the units
    of :func:`slice_fft_flops`; measured once per engine and process, about 0.1 s)."""
    key = repr(engine.describe())
    if key not in _RATES:
        shape, L = (8, 256, 256), (256, 256)
        a = engine.upload(np.random.default_rng(0).random(shape, dtype=np.float32))
        crop = (slice(0, 256), slice(0, 256))
        run = lambda: engine.download(engine.irfft2(engine.rfft2(a, L), L, crop))  # noqa: E731
        run()
        n, t0 = 0, time.perf_counter()
        while n < 3 or time.perf_counter() - t0 < 0.05:
            run()
            n += 1
        work = 2 * shape[0] * 2.5 * 65536 * 16
        _RATES[key] = n * work / (time.perf_counter() - t0)
    return _RATES[key]
