"""The exact 2D slice by 2D FFTs: one output view of the linear filter, no taps dropped.

One view ``(t0, s0)`` of the exact linear filter (the frequency method of
:func:`gpulf.filter`: the linear convolution with the kernel ``k = impulse_response(H(K))``
of support ``K``, normalised) is a sum over the source views of 2D convolutions,

    out[t0, s0] = IFFT2( sum_(t, s) FFT2(w x[t, s]) * FFT2(k[t0 - t + ot, s0 - s + os]) ) / (the same for w),

over the source views whose kernel slice exists (``0 <= t0 - t + ot < Kt``), each 2D
transform zero-padded in (v, u) so that nothing wraps into the cropped view (the (v, u)
sizes of :func:`gpulf.reference.linear_size`). :class:`SliceFFT` keeps the light field and
the spectra of every view resident on its FFT engine (host for scipy/numpy, the GPU for
cupy), one array per camera row, and the kernel slices' spectra as views need them
(transformed in batches; on the host only the rows that hold taps), so a further view costs the spectra
of its new kernel slices, one multiply-accumulate per camera row (batched over the row's
views; on the host in cache-sized bands shared among the cores) and one inverse transform
per channel. Without a weight map the filtered weight needs no view spectra: it is the
inverse of ``FFT2(image indicator) * sum of the kernel slices' spectra``. The passband's
support and kernel are designed once per named passband (:func:`gpulf.fir.kernel_support`,
:func:`gpulf.fir.reused_kernel`).

Cost (``V`` = in-grid source views, ``C'`` = channels plus the weight if a map is given,
``F = Lv Lu`` the padded view size): the first view ``V C'`` forward 2D transforms and ``V``
kernel-slice transforms; every view ``V C' F / 2`` complex multiply-adds and ``C'`` inverse
transforms. The result equals ``gpulf.filter(lf, passband, method="frequency", boundary="zero")[t0, s0]``
(zero angular padding: it folds no taps) to float32 round-off of the transforms (tests/test_slice_fft.py).
"""

from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np

from . import _checks, reference
from .backends.base import _unpack
from .errors import ParameterError, ParameterTypeError
from .fftengine import Engine, get_engine
from .fir import Taps, design_key, kernel_support, reused_kernel

__all__ = ["SliceFFT", "render_slice_fft", "slice_fft_flops", "fft_rate", "filter_kernel"]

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
    kernel, origin = reused_kernel(filt, K)
    name = design_key(filt)  # a plain callable keys by itself (held, so its id is not reused)
    return (filt if name is None else name, tuple(K)), kernel, origin


class SliceFFT:
    """A light field prepared for exact single views by 2D FFTs.

    Parameters
    ----------
    lf : array_like (Nt, Ns, Nv, Nu, C) or (Nt, Ns, Nv, Nu), or LightField
        Non-finite samples get weight 0 (:func:`gpulf.reference.prepare`).
    weight : array_like (Nt, Ns, Nv, Nu), optional
    engine : {"scipy", "numpy", "cupy"} or Engine, optional
        Where the transforms run (default scipy, every core). A GPU engine holds the light
        field and the spectra from the first render on (one upload) until :meth:`release`.
    precision : {"single", "double"}
        Transforms in complex64 or complex128.

    Notes
    -----
    Memory on the engine: the light field (a GPU engine only), the spectra of every view,
    ``Nt Ns C' Lv (Lu // 2 + 1)`` complex, and the kernel slices' spectra as views need
    them, up to ``Kt Ks Lv (Lu // 2 + 1)`` complex (``C'`` the channels, plus one with a
    weight map; ``L`` the padded view size).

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
        if not self.engine.transforms_2d:
            raise ParameterError(f"engine {self.engine.name!r} has no 2D transforms for the exact slice; "
                                 "use 'scipy', 'numpy' or 'cupy'")
        self._resident: tuple | None = None  # the light field and weight on the engine
        self._spectra: dict[tuple[int, int], list] = {}
        self._kspec: dict[Any, _KernelSpectra] = {}
        self._ones: dict[tuple[int, int], Any] = {}

    @property
    def shape(self) -> tuple[int, int, int, int, int]:
        return tuple(self._x.shape)

    def upload(self) -> tuple:
        """Copy the light field (and weight) to the engine now, once: the first render does
        it otherwise. Returns the engine's arrays (the host arrays for a host engine)."""
        if self._resident is None:
            eng = self.engine
            self._resident = (eng.upload(self._x), None if self._w is None else eng.upload(self._w))
        return self._resident

    def _sizes(self, K, origin) -> tuple[tuple[int, int], tuple[slice, slice]]:
        nv, nu = self._x.shape[2:4]
        sizes, crops = [], []
        for n, k, o in zip((nv, nu), K[2:], origin[2:]):
            sizes.append(self.engine.fast_len(n + max(o, k - 1 - o), real=len(sizes) == 1))
            crops.append(slice(o, o + n))
        return tuple(sizes), tuple(crops)

    def _view_spectra(self, L) -> list:
        """Spectra of every view (channels, then the weight if a map is given), resident:
        one engine array (Ns, C', Lv, Lu // 2 + 1) per camera row t."""
        if L not in self._spectra:
            self._spectra.clear()  # one padded size at a time: the memory is the light field's
            eng = self.engine
            x, w = self.upload()
            nt, ns, nv, nu, nc = self._x.shape
            planes = nc + (w is not None)
            # one zero-padded real buffer, refilled per camera row: the transforms then pad
            # nothing (no padded copies) and the channel axis moves in the same copy
            buf = eng.zeros((ns, planes, L[0], L[1]), self.dtype)
            rows = []
            for t in range(nt):
                view = eng.xp.moveaxis(x[t], -1, 1)  # (Ns, C, Nv, Nu)
                if w is None:
                    buf[:, :, :nv, :nu] = view
                else:
                    buf[:, :nc, :nv, :nu] = view * w[t][:, None]
                    buf[:, nc, :nv, :nu] = w[t]
                rows.append(eng.rfft2(buf, L))
            self._spectra[L] = rows
        return self._spectra[L]

    def _kernel_spectra(self, key, kernel, L) -> _KernelSpectra:
        k = (key, L)
        if k not in self._kspec:
            self._kspec.clear()  # one filter at a time: a full set is as large as the view spectra
            self._kspec[k] = _KernelSpectra(self.engine, kernel, L, self.dtype)
        return self._kspec[k]

    def _ones_spectrum(self, L) -> Any:
        if L not in self._ones:
            nv, nu = self._x.shape[2:4]
            self._ones = {L: self.engine.rfft2(_padded_ones(self.engine, (nv, nu), L, self.dtype), L)}
        return self._ones[L]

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
        # the source views whose kernel slice exists: t in [tl, th], slice a = t0 - t + ot
        tl, th = max(0, t0 + origin[0] - K[0] + 1), min(nt - 1, t0 + origin[0])
        sl, sh = max(0, s0 + origin[1] - K[1] + 1), min(ns - 1, s0 + origin[1])
        if tl > th or sl > sh:  # no kernel slice reaches this view: every pixel is invalid
            return _finish(np.zeros((nv, nu, nc), self.dtype), np.zeros((nv, nu), self.dtype), self._was_4d,
                           return_weight)
        with self.engine.active():
            y, wacc = self._sums(key, kernel, origin, (t0, s0), (tl, th), (sl, sh))
        out, wout = reference.normalise(np.moveaxis(y, 0, -1), wacc, clamp, min_weight)
        return _finish(out.astype(self.dtype, copy=False), wout.astype(self.dtype, copy=False), self._was_4d,
                       return_weight)

    def _sums(self, key, kernel, origin, view, t_range, s_range) -> tuple[np.ndarray, np.ndarray]:
        """The view's channel sums (C, Nv, Nu) and weight sum (Nv, Nu), on the host."""
        (t0, s0), (tl, th), (sl, sh) = view, t_range, s_range
        nc = self._x.shape[4]
        L, crop = self._sizes(kernel.shape, origin)
        X = self._view_spectra(L)
        kf = self._kernel_spectra(key, kernel, L)
        b_hi = s0 + origin[1] - sl  # slices b_hi down to b_lo for s = sl .. sh
        b_lo = s0 + origin[1] - sh
        kf.ensure(range(t0 + origin[0] - th, t0 + origin[0] - tl + 1), range(b_lo, b_hi + 1))
        eng = self.engine
        rows = [(X[t][sl:sh + 1], kf.row(t0 - t + origin[0], b_lo, b_hi + 1)[::-1])  # s ascending
                for t in range(tl, th + 1)]
        planes, lv, lh = X[tl].shape[1:]
        acc = eng.zeros((planes, lv, lh), X[tl].dtype)
        ksum = eng.zeros((lv, lh), X[tl].dtype) if self._w is None else None

        def accumulate(v: slice) -> None:
            # acc[:, v] += sum over the source views of X * K, one camera row at a time
            for xs, krow in rows:
                acc[:, v] += (xs[:, :, v] * krow[:, None, v]).sum(axis=0)
                if ksum is not None:
                    ksum[v] += krow[:, v].sum(axis=0)

        bands = _bands(lv, rows[0][0].shape[0] * planes * lh * X[tl].itemsize, eng)
        if len(bands) == 1 or eng.workers == 1:
            for band in bands:
                accumulate(band)
        else:
            with ThreadPoolExecutor(min(len(bands), eng.workers)) as pool:
                list(pool.map(accumulate, bands))
        y = eng.download(eng.irfft2(acc, L, crop))  # (C', Nv, Nu)
        if self._w is None:
            wacc = eng.download(eng.irfft2(self._ones_spectrum(L) * ksum, L, crop))
        else:
            y, wacc = y[:nc], y[nc]
        return y, wacc

    def release(self) -> None:
        """Drop the resident light field and spectra (and the engine's caches)."""
        self._resident = None
        self._spectra.clear()
        self._kspec.clear()
        self._ones.clear()
        self.engine.release()


class _KernelSpectra:
    """The 2D spectra of one kernel's view slices ``k[a, b]`` at the padded size ``L``,
    computed as views need them (in batches) and kept: a further view needs only the
    slices of its new offsets.

    Storage: one engine array (Kt, Ks, Lv, Lu // 2 + 1), left unwritten where no view
    needed a slice (a host array's untouched pages take no memory).
    """

    #: kernel slices per batched transform (bounds the transform's temporaries)
    BATCH = 64

    def __init__(self, engine: Engine, kernel: np.ndarray, L, dtype):
        self.engine, self.kernel, self.L, self.dtype = engine, kernel, tuple(L), dtype
        kt, ks = kernel.shape[:2]
        cdtype = np.complex64 if dtype == np.float32 else np.complex128
        self.spectra = engine.empty((kt, ks, L[0], L[1] // 2 + 1), cdtype)
        self.have = np.zeros((kt, ks), bool)

    def ensure(self, a_range: range, b_range: range) -> None:
        """Compute the missing spectra of the slices ``a`` in a_range, ``b`` in b_range."""
        sub = self.have[a_range.start:a_range.stop, b_range.start:b_range.stop]
        a_idx, b_idx = np.nonzero(~sub)
        a_idx, b_idx = a_idx + a_range.start, b_idx + b_range.start
        kv, ku = self.kernel.shape[2:]
        eng = self.engine
        # padded in u only: the transform along v pads (or cuts) the kernel's rows itself.
        # Columns past L are cut, not wrapped: they reach no pixel of the crop.
        cols = min(ku, self.L[1])
        for i in range(0, len(a_idx), self.BATCH):
            a, b = a_idx[i:i + self.BATCH], b_idx[i:i + self.BATCH]
            buf = np.zeros((len(a), kv, self.L[1]), self.dtype)
            buf[:, :, :cols] = self.kernel[a, b][..., :cols]
            spec = eng.rfft2(buf, self.L)
            self.spectra[eng.xp.asarray(a), eng.xp.asarray(b)] = spec
            self.have[a, b] = True

    def row(self, a: int, b0: int, b1: int) -> Any:
        """Spectra of slices ``(a, b0 .. b1 - 1)``: (b1 - b0, Lv, Lu // 2 + 1), a view."""
        return self.spectra[a, b0:b1]


#: bytes of one band's product temporary on a host engine (within a core's cache)
_BAND_BYTES = 1 << 20


def _bands(lv: int, row_bytes: int, engine: Engine) -> list[slice]:
    """Bands of spectrum rows for the multiply-accumulate: on a host engine small enough
    that a band's product stays in cache (NumPy writes it whole before summing), shared
    among the engine's threads; on a device one band (each operation is one launch)."""
    if not engine.on_host:
        return [slice(0, lv)]
    step = max(1, min(lv, _BAND_BYTES // max(row_bytes, 1)))
    return [slice(v, min(v + step, lv)) for v in range(0, lv, step)]


def _padded_ones(engine: Engine, n, L, dtype) -> Any:
    a = engine.zeros(tuple(L), dtype)
    a[:n[0], :n[1]] = 1
    return a


def _finish(out: np.ndarray, wout: np.ndarray, was_4d: bool, return_weight: bool):
    if was_4d:
        out = out[..., 0]
    return (out, wout) if return_weight else out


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
