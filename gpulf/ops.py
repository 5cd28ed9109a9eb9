"""Spatial-domain filtering on any backend: slice, full 4D output, shift-and-sum.

All three are normalised (docs/design.md): with a per-sample weight ``W`` (default 1, and 0 for
every non-finite sample), the sums of ``w_i W x`` and of ``w_i W`` over the in-bounds taps
are divided; where the weight sum is at most ``min_weight`` the output is 0 and the returned
weight 0 (invalid). The result does not depend on the backend beyond float32 round-off
(bounded in :mod:`gpulf.backends.base`).

Also re-exported as ``gpulf.render_slice``, ``gpulf.convolve``, ``gpulf.shift_sum``.
"""

from __future__ import annotations

import os
import time
from typing import Any

import numpy as np

from . import _checks
from . import backends as _backends
from . import boundary as _boundary
from . import precision as _precision
from .errors import ParameterError, ParameterTypeError
from . import slice_fft as _slice_fft
from . import stream as _stream
from .backends import base as _base
from .fir import Taps
from .fir import design as _design_taps
from .fir import design_key as _design_key
from .fir import kernel_support as _kernel_support
from .progress import progress

__all__ = ["render_slice", "convolve", "shift_sum", "Renderer", "plan_view", "MIN_WEIGHT", "VIEW_METHODS"]

#: How one view is rendered: ``spatial`` (the gather kernels of a backend, with the taps
#: given or designed and kept), ``fft`` (the exact slice by 2D FFTs, :mod:`gpulf.slice_fft`),
#: ``auto`` (the one estimated faster, :func:`plan_view`).
VIEW_METHODS = ("auto", "spatial", "fft")
#: The spatial method's tap weights: as designed, or rounded to IEEE half (gpulf.precision).
TAPS_PRECISIONS = ("float32", "float16")

MIN_WEIGHT = _checks.MIN_WEIGHT


def _finish(out: np.ndarray, wout: np.ndarray | None, was_4d: bool, return_weight: bool):
    if was_4d:
        out = out[..., 0]
    return (out, wout) if return_weight else out


def render_slice(
    lf: Any,
    filter: Any,
    view: tuple[int, int] | None = None,
    weight: Any = None,
    *,
    method: str = "auto",
    keep: float | int | None = None,
    support: Any = None,
    engine: Any = None,
    backend: str | None = None,
    device: str | int | None = None,
    clamp: bool = True,
    min_weight: float = MIN_WEIGHT,
    return_weight: bool = False,
    precision: str = "single",
    storage: str = "single",
    taps_precision: str = "float32",
    return_info: bool = False,
    boundary: str | None = "zero",
):
    """Filter one view of a light field: only the pixels of view ``(t0, s0)`` are computed.

    Two methods compute the view (``method``):

    - ``spatial``: the gather convolution with sparse taps on a kernel backend,
      ``out[v, u, c] = sum_i w_i W[p_i] x[p_i, c] / sum_i w_i W[p_i]`` with
      ``p_i = (t0 + dt_i, s0 + ds_i, v + dv_i, u + du_i)`` over in-bounds samples;
      memory beyond the input: the output image and the taps.
    - ``fft``: the exact slice by 2D FFTs (:mod:`gpulf.slice_fft`): for a passband, equal to
      ``gpulf.filter(lf, passband, method="frequency", boundary="zero")[t0, s0]`` to float32
      round-off (it takes no other angular boundary).
    - ``auto`` (default): for taps, ``spatial``; for a passband, the one :func:`plan_view`
      estimates faster on this machine.

    Parameters
    ----------
    lf : array_like (Nt, Ns, Nv, Nu, C) or (Nt, Ns, Nv, Nu), or LightField
        Linear intensities, nominally in [0, 1]; a LightField brings its weight.
    filter : gpulf.fir.Taps or callable ``shape -> H`` (a :class:`gpulf.design.Passband`)
        Taps in gather form (:func:`gpulf.fir.design`, :meth:`Taps.keep`), or a passband:
        the spatial method then designs its kernel's taps (:func:`gpulf.fir.design` at
        ``support``) and keeps the largest ``keep``.
    view : (int, int), optional
        Output camera ``(t0, s0)``; default the centre view ``((Nt-1)//2, (Ns-1)//2)``.
    weight : array_like (Nt, Ns, Nv, Nu), optional
        Per-sample weight in [0, 1].
    method : {"auto", "spatial", "fft"}
    keep : float or int, optional
        A passband's taps kept by the spatial method: a fraction in (0, 1] or a count
        (default all). The fft method always filters by the whole kernel (exact); with
        ``auto`` it is the spatial candidate's tap count.
    support : (Kt, Ks, Kv, Ku), optional
        A passband's kernel support (default :func:`gpulf.fir.kernel_support`).
    engine : {"scipy", "numpy", "cupy"} or Engine, optional
        The FFT engine of the ``fft`` method (default scipy on every core).
    backend : {"opencl", "warp", "numpy"}, optional
        The spatial method's backend, see :func:`gpulf.backends.get` (default:
        ``$GPULF_BACKEND``, else the first usable).
    device : str or int, optional
        Device name substring or index within the backend.
    clamp : bool
        Clip the output (and returned weight) to [0, 1].
    min_weight : float
        Weight sums at or below this mark a pixel invalid (output 0).
    return_weight : bool
        Also return the weight sum ``(Nv, Nu)``, 0 where invalid.
    precision : {"single", "double"}
        "double": the numpy backend or the fft method.
    storage : {"single", "half"}
        The samples (and weight) as the spatial kernels read them: float32, or IEEE half
        (half the bytes moved; each sample rounded to 11 significant bits, a relative error
        of at most 2^-11, before the float32 sums). "half" needs a kernel backend.
    taps_precision : {"float32", "float16"}
        The spatial method's tap weights: as designed, or rounded to IEEE half as a device
        storing its taps in half precision holds them (each weight times a power of two that
        puts the largest in [2^14, 2^15), so none underflows; :func:`gpulf.precision.quantise`,
        as ``gpulf export --precision float16``). gpulf's kernels still read them as float32:
        this prices the accuracy, the time is that of float32 taps.
    return_info : bool
        Also return a dict: the method run and why, and both estimates (:func:`plan_view`).
    boundary : {"zero", "reflect", "slope"} or None
        Angular boundary treatment (:mod:`gpulf.boundary`): ``"zero"`` (default) sums the
        in-grid taps as they are; the others fold the taps onto in-grid views first (the
        ``slope`` of the passband, or of the one the taps' ``meta`` records); None:
        :data:`gpulf.boundary.DEFAULT`, as :func:`gpulf.filter` uses. The spatial method
        only: ``method="fft"`` refuses a treatment other than ``"zero"``, and ``auto`` then
        runs ``spatial``.

    Returns
    -------
    img : ndarray (Nv, Nu, C) (or (Nv, Nu) for a 4D input), float32 (float64 for "double")
    weight : ndarray (Nv, Nu), only with ``return_weight``
    info : dict, only with ``return_info``
    """
    r = Renderer(lf, weight, backend=backend, device=device, precision=precision, storage=storage, engine=engine,
                 taps_precision=taps_precision, upload=False)
    return r.render_slice(filter, view, method=method, keep=keep, support=support, clamp=clamp,
                          min_weight=min_weight, return_weight=return_weight, return_info=return_info,
                          boundary=boundary)


def convolve(
    lf: Any,
    taps: Taps,
    weight: Any = None,
    *,
    backend: str | None = None,
    device: str | int | None = None,
    clamp: bool = True,
    min_weight: float = MIN_WEIGHT,
    return_weight: bool = False,
    precision: str = "single",
    storage: str = "single",
    taps_precision: str = "float32",
    boundary: str | None = "zero",
):
    """Filter a whole light field by the gather convolution: every view of
    :func:`render_slice` with taps, computed in chunks of views (progress shown on a
    terminal); a memory-mapped input is read band by band (:mod:`gpulf.stream`).

    Parameters are those of :func:`render_slice` without ``view``. With a ``boundary`` that
    folds taps, each view is its own launch with its own folded taps.

    Returns
    -------
    out : ndarray, the input's shape, float32 (float64 for "double")
    weight : ndarray (Nt, Ns, Nv, Nu), only with ``return_weight``
    """
    r = Renderer(lf, weight, backend=backend, device=device, precision=precision, storage=storage,
                 taps_precision=taps_precision, upload=False)
    return r.convolve(taps, clamp=clamp, min_weight=min_weight, return_weight=return_weight, boundary=boundary)


def shift_sum(
    lf: Any,
    slope: float | tuple[float, float],
    weight: Any = None,
    *,
    extrapolate: str = "none",
    min_weight: float = MIN_WEIGHT,
    clamp: bool = False,
    return_weight: bool = False,
    backend: str | None = None,
    device: str | int | None = None,
):
    """Planar refocus by shifting each view by the slope and averaging, on a backend.

    Exactly :func:`gpulf.reference.shift_sum` (which the numpy backend runs), as a kernel
    on the others: view ``(t, s)`` is sampled bilinearly at ``(v + m_v (t - tc),
    u + m_u (s - sc))``, ``tc = (Nt-1)/2``, ``sc = (Ns-1)/2``, and the samples are averaged
    with their weights.

    Parameters
    ----------
    lf : array_like (Nt, Ns, Nv, Nu, C) or (Nt, Ns, Nv, Nu), or LightField
    slope : float or (float, float)
        ``m`` or ``(m_v, m_u)``, pixels per camera step.
    weight : array_like (Nt, Ns, Nv, Nu), optional
    extrapolate : {"none", "nearest"}
        Out-of-view samples get weight 0, or are clamped to the edge (the toolbox).
    min_weight, clamp : as for :func:`render_slice` (``clamp`` defaults to False here, as
        in the reference).
    return_weight : bool
        Also return the summed weight ``(Nv, Nu)`` (at most ``Nt * Ns``).
    backend, device : as for :func:`render_slice`.

    Returns
    -------
    img : ndarray (Nv, Nu, C) (or (Nv, Nu) for a 4D input)
    wsum : ndarray (Nv, Nu), only with ``return_weight``
    """
    be = _backends.get(backend, device)
    rw = _checks.boolean("return_weight", return_weight)
    job, was_4d = _base.plan_shift(
        lf, slope, weight, be, extrapolate=extrapolate, min_weight=min_weight, clamp=clamp
    )
    out, wsum = be.shift_sum(job)
    out = out.astype(job.x.dtype, copy=False)
    return _finish(out, wsum.astype(job.x.dtype, copy=False), was_4d, rw)


class Renderer:
    """A light field prepared once for many renders: the interactive use.

    The input is checked and prepared once; the spatial method uploads it to its backend's
    device on first use and keeps it there (each render then moves only the taps and its
    output), the fft method keeps the spectra of every view on its engine
    (:class:`gpulf.slice_fft.SliceFFT`: each further view costs one multiply-accumulate
    over the views and one inverse transform per channel). Taps designed for a passband are
    cached. Results equal :func:`render_slice` / :func:`convolve` on the same arguments.

    Parameters
    ----------
    lf : array_like (Nt, Ns, Nv, Nu, C) or (Nt, Ns, Nv, Nu), or LightField
    weight : array_like (Nt, Ns, Nv, Nu), optional
    backend, device, precision, storage, taps_precision, engine : as for :func:`render_slice`.
    upload : bool
        Upload the light field to the spatial backend's device now (default), or at the
        first spatial render.

    Examples
    --------
    >>> r = Renderer(lf, backend="opencl")          # doctest: +SKIP
    >>> imgs = [r.render_slice(taps, (t, 4)) for t in range(9)]  # doctest: +SKIP
    >>> exact = r.render_slice(hyperfan, (4, 4), method="fft")   # doctest: +SKIP
    """

    def __init__(self, lf: Any, weight: Any = None, *, backend: str | None = None,
                 device: str | int | None = None, precision: str = "single", storage: str = "single",
                 engine: Any = None, taps_precision: str = "float32", upload: bool = True):
        self.backend = _backends.get(backend, device)
        self._storage = _base.check_storage(storage, self.backend)
        self._taps_precision = _checks.choice("taps_precision", taps_precision, TAPS_PRECISIONS)
        self._rounded_pair: tuple = (None, None)
        p = _checks.choice("precision", precision, ("single", "double"))
        self._precision = p
        self._dtype = np.float32 if p == "single" else np.float64
        #: a memory-mapped input is read band by band by the spatial method (gpulf.stream)
        self._mapped = _stream.source(lf, weight)
        if self._mapped is None:
            self._x, self._w, self._was_4d = _base.prepare_input(lf, weight, self._dtype)
        else:
            self._x = None
            self._src, self._wsrc, self._was_4d = self._mapped
        self._engine = engine
        self._resident, self._uploaded = None, False
        self._fft = None
        self._taps: dict = {}
        if _checks.boolean("upload", upload) and self._mapped is None:
            self._upload()

    @property
    def shape(self) -> tuple[int, int, int, int, int]:
        return tuple(self._src.shape if self._x is None else self._x.shape)

    def _upload(self):
        if not self._uploaded:
            _base._dtype(self._precision, self.backend)
            _base.check_index_range(self._x.shape, self._x.dtype.itemsize, self.backend)
            self._resident = self.backend.upload(self._x, self._w, half=self._storage == "half")
            self._uploaded = True  # host backends keep nothing (None): the arrays are their memory
        return self._resident

    def _slice_fft(self) -> _slice_fft.SliceFFT:
        if self._fft is None:
            if self._x is None:  # the fft method holds every view's spectra: read the map whole
                self._x, self._w, _ = _base.prepare_input(self._src, self._wsrc, self._dtype)
            self._fft = _slice_fft.SliceFFT(None, engine=self._engine, precision=self._precision,
                                            _prepared=(self._x, self._w, self._was_4d))
        return self._fft

    def _spatial_taps(self, filt: Any, keep: Any, support: Any) -> Taps:
        if isinstance(filt, Taps):
            if keep is not None:
                raise ParameterError("keep applies to a passband; keep taps with Taps.keep()")
            return filt
        if not callable(filt):
            raise ParameterTypeError(
                f"filter must be gpulf.fir.Taps or a callable shape -> H (a Passband), got {type(filt).__name__}")
        nt, ns = self.shape[:2]  # (a memmap input has no prepared copy)
        K = _kernel_support(filt, (nt, ns)) if support is None else tuple(_checks.shape("support", support, 4))
        name = _design_key(filt)  # a plain callable keys by itself (held, so its id is not reused)
        key = (filt if name is None else name, K, keep)
        if key not in self._taps:
            taps = _design_taps(filt, support=K)
            if isinstance(keep, float):
                taps = taps.keep(fraction=keep)
            elif keep is not None:
                taps = taps.keep(count=keep)
            self._taps = {key: taps}  # one design at a time: a full support's taps are large
        return self._taps[key]

    def _rounded(self, taps: Taps) -> Taps:
        """``taps`` at :attr:`taps_precision`, the last ones kept (a render loop reuses them)."""
        if self._rounded_pair[0] is not taps:
            q = _precision.quantise(_base._check_taps(taps), self._taps_precision).taps(taps.meta)
            self._rounded_pair = (taps, q)
        return self._rounded_pair[1]

    def _run(self, taps: Taps, view, slice_only: bool, clamp: bool, min_weight: float, return_weight: bool):
        if self._taps_precision != "float32":
            taps = self._rounded(taps)
        if self._x is None:
            return self._run_streamed(taps, view, slice_only, clamp, min_weight, return_weight)
        job = _base.plan_taps(self._x, self._w, taps, self.backend, view=view, clamp=clamp, min_weight=min_weight,
                              return_weight=return_weight, slice_only=slice_only, resident=self._upload(),
                              storage=self._storage)
        return _base.execute_gather(self.backend, job, clamp=clamp, min_weight=min_weight, return_weight=return_weight,
                                    desc=f"convolve ({self.backend.name})")

    def _run_streamed(self, taps: Taps, view, slice_only: bool, clamp: bool, min_weight: float, return_weight: bool):
        """:meth:`_run` for a memory-mapped input: only the rows the taps reach are read."""
        taps = _base._check_taps(taps)
        _base._check_gather_options(clamp, min_weight, return_weight)
        if self._precision != "single" or self._storage != "single":
            raise ParameterError("a memory-mapped light field streams in single precision and float32 storage")
        nt, ns, nv, nu, nc = self.shape
        _base.check_index_range(self.shape, 4, self.backend, taps.halo)
        if slice_only:
            t0, s0 = _checks.view_index("view", ((nt - 1) // 2, (ns - 1) // 2) if view is None else view, (nt, ns))
            out, wout = _stream.render_slice_streamed(self._src, self._wsrc, taps, (t0, s0), self.backend, clamp=clamp,
                                                      min_weight=min_weight, return_weight=return_weight)
            return out[None], None if wout is None else wout[None]
        out, wout = _stream.convolve_streamed(self._src, self._wsrc, taps, self.backend, clamp=clamp,
                                              min_weight=min_weight, return_weight=return_weight)
        return out.reshape(nt * ns, nv, nu, nc), None if wout is None else wout.reshape(nt * ns, nv, nu)

    def plan(self, filter: Any, view: tuple[int, int] | None = None, *, keep: Any = None, support: Any = None) -> dict:
        """Estimated seconds of one view by each method (:func:`plan_view`)."""
        keep = _check_keep(keep)
        taps = filter if isinstance(filter, Taps) else None
        return plan_view(self.shape, filter, view, backend=self.backend, engine=self._slice_fft().engine, keep=keep,
                         support=support, weighted=(self._w if self._x is not None else self._wsrc) is not None,
                         taps=taps,
                         spectra_resident=self._fft is not None and bool(self._fft._spectra),
                         precision=self._precision)

    def render_slice(self, filter: Any, view: tuple[int, int] | None = None, *, method: str = "auto",
                     keep: float | int | None = None, support: Any = None, clamp: bool = True,
                     min_weight: float = MIN_WEIGHT, return_weight: bool = False, return_info: bool = False,
                     boundary: str | None = "zero"):
        """One view, as :func:`render_slice`."""
        method = _checks.choice("method", method, VIEW_METHODS)
        if not isinstance(filter, Taps) and not callable(filter):
            raise ParameterTypeError(
                f"filter must be gpulf.fir.Taps or a callable shape -> H (a Passband), got {type(filter).__name__}")
        keep = _check_keep(keep)
        _checks.boolean("return_info", return_info)
        b = _boundary.resolve(boundary, filter)
        if b.extends and method == "fft":
            raise ParameterError(f"boundary={b.mode!r} folds the spatial method's taps; method='fft' (the exact "
                                 "slice) computes boundary='zero' only: use method='spatial' or boundary='zero'")
        info = None
        if method == "auto" and (isinstance(filter, Taps) or b.extends):
            method = "spatial"  # taps are a spatial filter; a folding boundary is the spatial method's
        if method == "auto" or return_info:
            info = self.plan(filter, view, keep=keep, support=support)
            if method == "auto":
                method = info["choice"]
            info = {**info, "method": method}
        if method == "fft":
            if self._storage == "half" or self._taps_precision != "float32":
                raise ParameterError("storage='half' and taps_precision apply to the spatial method, not method='fft'")
            if keep is not None and info is None:
                raise ParameterError("keep applies to the spatial method; method='fft' filters by the whole kernel")
            res = self._slice_fft().render(filter, view, support=support, clamp=clamp, min_weight=min_weight,
                                           return_weight=return_weight)
        else:
            taps = self._spatial_taps(filter, keep, support)
            if b.extends:  # angular boundary (gpulf.boundary)
                taps = _boundary.fold_view(taps, self.shape, view, b)
            out, wout = self._run(taps, view, True, clamp, min_weight, return_weight)
            res = _finish(out[0], None if wout is None else wout[0], self._was_4d, return_weight)
        if not return_info:
            return res
        return (*res, info) if isinstance(res, tuple) else (res, info)

    def convolve(self, taps: Taps, *, clamp: bool = True, min_weight: float = MIN_WEIGHT, return_weight: bool = False,
                 boundary: str | None = "zero"):
        """Every view, as :func:`convolve`."""
        nt, ns, nv, nu, nc = self.shape
        b = _boundary.resolve(boundary, taps)
        if b.extends:  # angular boundary (gpulf.boundary): every view with its own folded taps
            out = np.empty((nt * ns, nv, nu, nc), self._dtype)
            wout = np.empty((nt * ns, nv, nu), self._dtype) if return_weight else None
            for i in progress(range(nt * ns), total=nt * ns, desc=f"convolve ({self.backend.name})", unit="view"):
                view = divmod(i, ns)
                o, wo = self._run(_boundary.fold(taps, view, (nt, ns), b), view, True, clamp, min_weight,
                                  return_weight)
                out[i] = o[0]
                if wout is not None:
                    wout[i] = wo[0]
        else:
            out, wout = self._run(taps, None, False, clamp, min_weight, return_weight)
        out = out.reshape(nt, ns, nv, nu, nc)
        wout = None if wout is None else wout.reshape(nt, ns, nv, nu)
        return _finish(out, wout, self._was_4d, return_weight)


def _check_keep(keep: Any) -> float | int | None:
    if keep is None:
        return None
    if isinstance(keep, (float, np.floating)) and not isinstance(keep, bool):
        return float(_checks.number("keep", keep, lo=0, lo_open=True, hi=1))
    return int(_checks.number("keep", keep, lo=1, integer=True))


_SPATIAL_RATES: dict = {}


def spatial_rate(backend: _base.Backend) -> float:
    """The backend's measured rate of tap multiply-adds per second (taps x pixels x
    channels) on one slice, in its current kernel mode (measured once per backend, mode and
    layout; about 0.3 s on a 2-core CPU plus the first kernel build)."""
    tiled = isinstance(backend, _base.KernelBackend) and backend.tiled
    key = (backend.name, backend.label, tiled, getattr(backend, "tile", None), backend.rows, backend.block)
    if key not in _SPATIAL_RATES:
        n = 1024 if backend.gpu else 256  # 0.2 (CPU) to 3.6 (GPU) G multiply-adds: launch costs stay small
        rng = np.random.default_rng(3)
        lf = rng.random((3, 3, n, n, 3), dtype=np.float32)
        dv, du = np.meshgrid(np.arange(-4, 4), np.arange(-8, 8), indexing="ij")
        offs = np.stack([np.zeros(dv.size, int), np.zeros(dv.size, int), dv.ravel(), du.ravel()], axis=1)
        offs = np.concatenate([offs + [a, b, 0, 0] for a in (-1, 0, 1) for b in (-1, 0, 1)])
        taps = Taps(offs, rng.random(len(offs)))
        r = Renderer(lf, backend=backend)
        r.render_slice(taps, method="spatial")
        ts = []
        for _ in range(3):
            t0 = time.perf_counter()
            r.render_slice(taps, method="spatial")
            ts.append(time.perf_counter() - t0)
        _SPATIAL_RATES[key] = len(taps) * n * n * 3 / sorted(ts)[1]
    return _SPATIAL_RATES[key]


def peak_mad_rate(backend: _base.Backend) -> float:
    """An upper bound of a backend's multiply-add rate: FP32 lanes x clock (GPU: the device
    reports them through cupy; otherwise 128 lanes x 132 units x 2 GHz), or for a CPU 16
    lanes (AVX-512) x 2 FMA units x 4 GHz per core."""
    if backend.gpu:
        try:
            import cupy

            p = cupy.cuda.runtime.getDeviceProperties(0)
            return float(p["multiProcessorCount"]) * 128 * p["clockRate"] * 1e3
        except Exception:  # no cupy: a generous bound for any current GPU
            return 128 * 132 * 2e9
    return (os.cpu_count() or 1) * 16 * 2 * 4e9


def plan_view(shape: Any, filter: Any, view: tuple[int, int] | None = None, *, backend: Any = None,
              engine: Any = None, keep: float | int | None = None, support: Any = None, weighted: bool = False,
              taps: Taps | None = None, spectra_resident: bool = False, precision: str = "single") -> dict:
    """Estimate one view's time by the spatial kernels and by the exact slice FFT.

    Spatial: the taps that reach the view (counted for given taps; for a passband, ``keep``
    of its support's samples times the fraction of the support's views on the grid) x
    pixels x channels, over the backend's measured rate (:func:`spatial_rate`), which is
    measured only when the kernels could win even at the device's peak rate
    (:func:`peak_mad_rate`). FFT:
    :func:`gpulf.slice_fft.slice_fft_flops` over the engine's measured rate
    (:func:`gpulf.slice_fft.fft_rate`). Both leave out the passband's kernel design, which
    they share.

    Returns
    -------
    dict
        ``{"spatial": {"seconds", "taps", "multiply_adds", "rate"} or None (no kernel
        backend, or precision "double"), "fft": {"seconds", "flops", "rate", "resident"},
        "choice": "spatial" | "fft", "reason": str}``.
    """
    nt, ns, nv, nu, nc = _shape5(shape)
    be = _backends.get(backend)
    if view is None:
        view = ((nt - 1) // 2, (ns - 1) // 2)
    t0, s0 = _checks.view_index("view", view, (nt, ns))
    if isinstance(filter, Taps):
        K = filter.support
        off = filter.offsets
        inview = int(((off[:, 0] + t0 >= 0) & (off[:, 0] + t0 < nt) & (off[:, 1] + s0 >= 0) & (off[:, 1] + s0 < ns)).sum())
    else:
        K = _kernel_support(filter, (nt, ns)) if support is None else tuple(_checks.shape("support", support, 4))
        total = int(np.prod(K))
        n = total if keep is None else (max(1, int(np.ceil(keep * total))) if isinstance(keep, float) else int(keep))
        reach = sum(1 for a in range(K[0]) if 0 <= t0 + a - K[0] // 2 < nt) * \
            sum(1 for b in range(K[1]) if 0 <= s0 + b - K[1] // 2 < ns)
        inview = int(round(n * reach / (K[0] * K[1])))
    eng = _slice_fft.get_engine(engine)
    views = sum(1 for t in range(nt) if 0 <= t0 - t + K[0] // 2 < K[0]) * sum(1 for s in range(ns) if 0 <= s0 - s + K[1] // 2 < K[1])
    flops = _slice_fft.slice_fft_flops((nt, ns, nv, nu, nc), K, weighted=weighted, resident=spectra_resident, views=views)
    frate = _slice_fft.fft_rate(eng)
    fft = {"seconds": flops / frate, "flops": flops, "rate": frate, "resident": spectra_resident, "engine": eng.name}
    spatial = None
    if precision == "single" or np.float64 in be.dtypes:
        mads = inview * nv * nu * nc
        # measure the kernels' rate only where they could win at the device's peak rate
        peak = peak_mad_rate(be)
        measured = mads / peak < fft["seconds"]
        srate = spatial_rate(be) if measured else peak
        spatial = {"seconds": mads / srate, "taps": inview, "multiply_adds": mads, "rate": srate,
                   "rate_measured": measured, "backend": f"{be.name} ({be.label})"}
    if spatial is not None and spatial["seconds"] < fft["seconds"]:
        choice = "spatial"
        reason = (f"spatial ({spatial['taps']} taps on {spatial['backend']}) estimated {spatial['seconds']:.3g} s "
                  f"< exact fft {fft['seconds']:.3g} s")
    else:
        choice = "fft"
        reason = (f"exact fft estimated {fft['seconds']:.3g} s" + (
            f" <= spatial ({spatial['taps']} taps on {spatial['backend']}) {spatial['seconds']:.3g} s"
            + ("" if spatial["rate_measured"] else " even at the device's peak rate")
            if spatial is not None else " (no kernel backend computes in this precision)"))
    return {"spatial": spatial, "fft": fft, "choice": choice, "reason": reason}


def _shape5(shape) -> tuple[int, int, int, int, int]:
    sh = tuple(int(x) for x in shape)
    if len(sh) == 4:
        return (*sh, 1)
    if len(sh) != 5:
        raise ParameterError(f"a light field shape has 4 or 5 entries (Nt, Ns, Nv, Nu[, C]), got {shape!r}")
    return sh
