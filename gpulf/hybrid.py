"""Hybrid filtering (paper Section 5.5): overlap-save FFT over (v, u) blocks, full (t, s).

The filter is the linear (zero-padded) convolution with a kernel of support ``K``: the
centred impulse response of the passband designed at ``K`` (:func:`gpulf.fir.design_kernel`), i.e.
exactly ``gpulf.reference.filter_fft(lf, builder(K), linear=True)``. The kernel is designed
once; its spectrum is taken once at the block transform size ``F``. Each block of
``B = (Bv, Bu)`` output pixels reads a tile of ``B + K - 1`` input pixels (the halo, clipped
at the image edge), all views ``(t, s)``; every colour channel and the weight channel go
through one zero-padded FFT product, and the block is normalised and written out before the
next one is read. Peak memory is set by the block, not by the light field, so input and
output can be ``numpy.memmap`` files larger than RAM.

Transform sizes are the smallest for which the circular convolution has no wrap-around in
the samples kept: along ``t`` and ``s`` (one block of the whole extent) that is
``N + max(o, K - 1 - o)`` with ``o = K // 2``, not ``N + K - 1``, because the zero padding
on both sides of the data may alias harmlessly into itself (:func:`fft_shape`).
"""

from __future__ import annotations

import functools
import math
import mmap
import os
import time
from collections.abc import Callable, Sequence

import numpy as np

from . import _checks, planner, progress
from ._atomic import atomic_memmap
from .errors import ParameterError, ParameterTypeError, ResourceError
from .fftengine import Engine, get_engine
from .fir import design_kernel, kernel_support
from .reference import normalise, prepare

__all__ = ["filter", "fft_shape", "write_output", "write_all"]



# --------------------------------------------------------------------------------------
# kernel
# --------------------------------------------------------------------------------------
# --------------------------------------------------------------------------------------
# block geometry
# --------------------------------------------------------------------------------------
def _blocks(n: int, b: int) -> list[tuple[int, int]]:
    return [(i, min(i + b, n)) for i in range(0, n, b)]


def _tile(b0: int, b1: int, n: int, k: int) -> tuple[int, int, int]:
    """Input range ``[a, e)`` that output ``[b0, b1)`` reads, clipped, and the FFT length it needs.

    The tile sits at index 0 of the circular buffer. Outputs land at ``b + o - a``; taps that
    leave the tile must wrap only onto zero padding: ``F >= e - (b0 + o - k + 1)`` (left
    wrap) and ``F >= b1 + o - a`` (right wrap), ``o = k // 2``.
    """
    o = k // 2
    a, e = max(0, b0 - (k - 1 - o)), min(n, b1 + o)
    return a, e, max(e - (b0 + o - k + 1), b1 + o - a)


@functools.lru_cache(maxsize=4096)
def _axis_len(n: int, b: int, k: int) -> int:
    """Longest linear length any block of an axis needs (cached: the planner asks often)."""
    return max(_tile(b0, b1, n, k)[2] for b0, b1 in _blocks(n, b))


def fft_shape(shape: Sequence[int], support: Sequence[int], block: Sequence[int], engine: Engine) -> tuple[int, ...]:
    """Block transform size ``F`` (4 ints): ``t, s`` whole, ``v, u`` per ``block``; real axis u."""
    nt, ns, nv, nu = shape[:4]
    bs = (nt, ns, min(block[0], nv), min(block[1], nu))
    lens = [_axis_len(n, b, k) for n, b, k in zip((nt, ns, nv, nu), bs, support)]
    return tuple(engine.fast_len(m, real=(i == 3)) for i, m in enumerate(lens))


def _fold(kernel: np.ndarray, F: Sequence[int]) -> np.ndarray:
    """Alias a kernel longer than the transform onto it (sum of its length-F pieces per axis);
    the circular product then equals the convolution with the whole kernel (see _tile)."""
    for ax, f in enumerate(F):
        k = kernel.shape[ax]
        if k > f:
            pad = [(0, 0)] * 4
            pad[ax] = (0, -k % f)
            shp = list(kernel.shape)
            shp[ax : ax + 1] = [-(-k // f), f]
            kernel = np.pad(kernel, pad).reshape(shp).sum(axis=ax)
    return kernel


# --------------------------------------------------------------------------------------
# mapped memory: keep the resident set bounded while streaming through memmaps
# --------------------------------------------------------------------------------------
_byte_bounds = getattr(getattr(np.lib, "array_utils", None), "byte_bounds", None) or getattr(np, "byte_bounds", None)


class _Pages:
    """Drops the mapped pages of a shared ``numpy.memmap`` once a slab has been used.

    Pages read from (or written to) a memory map count in the process' resident set until
    the kernel reclaims them, so streaming through a file larger than RAM would still look
    like (and, under a cgroup limit, be charged as) using all of it. ``MADV_DONTNEED`` on a
    shared file mapping only unmaps: written pages stay dirty in the page cache and reach the
    file. Private (copy-on-write, ``mode="c"``) maps are left alone — dropping their pages
    would discard the caller's changes. A no-op for ordinary arrays.
    """

    def __init__(self, arr: np.ndarray):
        self._mm = None
        if isinstance(arr, np.memmap) and getattr(arr, "mode", None) in ("r", "r+", "w+") and _byte_bounds:
            mm = getattr(arr, "_mmap", None)
            if isinstance(mm, mmap.mmap) and hasattr(mm, "madvise"):
                view = np.frombuffer(mm, dtype=np.uint8)
                self._base = view.ctypes.data
                del view  # no buffer export may outlive this (it would pin the map)
                self._mm, self._len = mm, len(mm)

    def release(self, part: np.ndarray) -> None:
        if self._mm is None or part.size == 0:
            return
        lo, hi = _byte_bounds(part)
        page = mmap.PAGESIZE
        start = max(0, (lo - self._base) // page * page)
        stop = min(self._len, -(-(hi - self._base) // page) * page)
        if stop > start:
            try:
                self._mm.madvise(mmap.MADV_DONTNEED, start, stop - start)
            except (OSError, ValueError):
                self._mm = None  # not supported here: stop trying


def _read(src: np.ndarray, pages: _Pages, sl: tuple) -> np.ndarray:
    """Copy ``src[:, :, sl...]`` into RAM one view row ``t`` at a time, dropping mapped pages."""
    first = np.asarray(src[(0, slice(None)) + sl])
    out = np.empty((src.shape[0],) + first.shape, dtype=first.dtype)
    out[0] = first
    pages.release(src[0])
    for t in range(1, src.shape[0]):
        out[t] = src[(t, slice(None)) + sl]
        pages.release(src[t])
    return out


def _write(dst: np.ndarray, pages: _Pages, sl: tuple, blk: np.ndarray) -> None:
    for t in range(dst.shape[0]):
        dst[(t, slice(None)) + sl] = blk[t]
        pages.release(dst[(t, slice(None)) + sl])


# --------------------------------------------------------------------------------------
# the filter
# --------------------------------------------------------------------------------------
def _source(lf) -> tuple[np.ndarray, bool]:
    """The input as a 5D array view without reading it (memmaps stay memmaps)."""
    arr = lf if isinstance(lf, np.ndarray) else np.asarray(lf)
    if arr.dtype == object or arr.dtype.kind not in "biuf":
        raise ParameterTypeError(f"lf must be a real numeric array, got dtype {arr.dtype}")
    if arr.ndim not in (4, 5):
        raise ParameterError(f"lf must have 4 (t, s, v, u) or 5 (t, s, v, u, c) dimensions, got {arr.ndim} (shape {arr.shape})")
    if min(arr.shape) < 1:
        raise ParameterError(f"lf has an empty dimension: shape {arr.shape}")
    return (arr[..., None] if arr.ndim == 4 else arr), arr.ndim == 4


def _weight_source(weight, shape4) -> np.ndarray | None:
    """Check a weight's shape and range in slabs (it may be a memmap) before any filtering."""
    if weight is None:
        return None
    w = weight if isinstance(weight, np.ndarray) else np.asarray(weight)
    if w.dtype.kind not in "biuf":
        raise ParameterTypeError(f"weight must be a real numeric array, got dtype {w.dtype}")
    if w.shape != tuple(shape4):
        raise ParameterError(f"weight must have shape (Nt, Ns, Nv, Nu) = {tuple(shape4)}, got {w.shape}")
    pages = _Pages(w)
    lo, hi = math.inf, -math.inf
    for t in range(w.shape[0]):
        slab = np.asarray(w[t])
        vals = slab[np.isfinite(slab)]
        if vals.size:
            lo, hi = min(lo, float(vals.min())), max(hi, float(vals.max()))
        pages.release(w[t])
    if lo < 0 or hi > 1:
        raise ParameterError(f"weight values must be in [0, 1], got range [{lo:g}, {hi:g}]")
    return w


def _block_arg(block, shape4) -> tuple[int, int]:
    if isinstance(block, (int, np.integer)) and not isinstance(block, bool):
        block = (block, block)
    bv, bu = _checks.shape("block", block, 2)
    return min(bv, shape4[2]), min(bu, shape4[3])


def _out_target(out, shape, dtype):
    """``(array to write, path or None)``; a path gets an atomic .npy memmap later."""
    if out is None:
        return None, None
    if isinstance(out, (str, os.PathLike)):
        p = os.fspath(out)
        if not p.endswith(".npy"):
            raise ParameterError(f"out must be an array or a path ending in .npy, got {p!r}")
        return None, p
    if not isinstance(out, np.ndarray):
        raise ParameterTypeError(f"out must be None, an ndarray, a numpy.memmap or a .npy path, got {type(out).__name__}")
    if out.shape != tuple(shape):
        raise ParameterError(f"out must have the light field's shape {tuple(shape)}, got {out.shape}")
    if out.dtype.kind != "f" or not out.flags.writeable:
        raise ParameterError(f"out must be a writeable float array, got dtype {out.dtype}, writeable={out.flags.writeable}")
    return out, None


def filter(
    lf,
    builder: Callable[[tuple[int, ...]], np.ndarray],
    block: int | Sequence[int] | None = None,
    memory_limit: int | str | None = None,
    out=None,
    *,
    weight=None,
    normalize: bool = True,
    clamp: bool = True,
    support: Sequence[int] | None = None,
    engine: Engine | str | None = None,
    precision: str = "single",
    min_weight: float = _checks.MIN_WEIGHT,
    return_weight: bool = False,
    return_info: bool = False,
):
    """Filter a light field block by block (overlap-save), in bounded memory.

    Equal (to float round-off) to ``gpulf.reference.filter_fft(lf, builder(K), weight,
    linear=True)``, normalised the same way.

    Parameters
    ----------
    lf : array_like or numpy.memmap, shape (Nt, Ns, Nv, Nu, C) or (Nt, Ns, Nv, Nu)
        Linear intensities; integer types are scaled to [0, 1] tile by tile. Read one tile at
        a time: a memmap is never loaded whole.
    builder : callable ``shape -> H``
        A :class:`gpulf.design.Passband` or any function giving a passband in FFT order.
    block : int or (Bv, Bu), optional
        Output pixels per block. Any size works (not dividing the image, smaller than the
        support). Default: the fastest block that fits ``memory_limit``
        (:func:`gpulf.planner.best_block`).
    memory_limit : int or str, optional
        Bytes (or ``"2GiB"``, ``"500MB"``) the call may use beyond its input; default 80 % of
        the available physical memory. A request whose estimate
        (:func:`gpulf.planner.hybrid_footprint`) exceeds
        it is refused with :class:`~gpulf.errors.ResourceError` before any work.
    out : None, ndarray, numpy.memmap or path to a ``.npy`` file
        Where to write the result. A path is created as a ``.npy`` memmap under a temporary
        name and renamed when complete, so an interrupted run leaves nothing under that name.
    weight : array_like or numpy.memmap (Nt, Ns, Nv, Nu), optional
        Per-sample weight in [0, 1]; non-finite samples always get weight 0.
    normalize, clamp, min_weight :
        As for :func:`gpulf.reference.filter_fft`.
    support : (Kt, Ks, Kv, Ku), optional
        Kernel support; default :func:`gpulf.fir.kernel_support`.
    engine : {"scipy", "numpy", "cupy", "pyvkfft"} or Engine, optional
        FFT engine (default scipy on all cores); GPU engines keep the spectra on the device.
    precision : {"single", "double"}
    return_weight : bool
        Also return the filtered weight, an in-RAM (Nt, Ns, Nv, Nu) array (None if not
        ``normalize``).
    return_info : bool
        Also return a dict: engine, block, fft_shape, support, blocks, seconds, the memory
        estimate.

    Returns
    -------
    out : ndarray or numpy.memmap, the input's shape, float32 (float64 for double)
    weight : ndarray (Nt, Ns, Nv, Nu) or None, if ``return_weight``
    info : dict, if ``return_info``
    """
    src, was_4d = _source(lf)
    nt, ns, nv, nu, nc = src.shape
    shape4 = (nt, ns, nv, nu)
    normalize = _checks.boolean("normalize", normalize)
    clamp = _checks.boolean("clamp", clamp)
    return_weight = _checks.boolean("return_weight", return_weight)
    min_weight = _checks.number("min_weight", min_weight, lo=0)
    dtype = np.float32 if _checks.choice("precision", precision, ("single", "double")) == "single" else np.float64
    eng = get_engine(engine)
    limit = planner.limit_bytes(memory_limit)
    out_shape = shape4 if was_4d else src.shape
    dst, path = _out_target(out, out_shape, dtype)
    if support is None:
        if not callable(builder):
            raise ParameterTypeError(f"builder must be a callable shape -> H, got {type(builder).__name__}")
        K = kernel_support(builder, (nt, ns))
    else:
        K = _checks.shape("support", support, 4)
    w = _weight_source(weight, shape4)
    fp_kw = dict(precision=precision, in_itemsize=src.dtype.itemsize, weighted=w is not None, normalize=normalize,
                 return_weight=return_weight, output_in_memory=dst is None and path is None,
                 input_mapped=isinstance(src, np.memmap))
    dev = eng.memory()
    dev_limit = None if dev is None else int(0.9 * dev[0])
    if block is None:
        blk = planner.best_block(src.shape, K, limit, eng, device_limit=dev_limit, **fp_kw)
        if blk is None:
            fp = planner.hybrid_footprint(src.shape, K, planner.smallest_block(src.shape, K, eng), eng, **fp_kw)
            raise ResourceError(
                f"no block fits memory_limit={planner.format_bytes(limit)}: even the smallest block "
                f"needs {planner.format_bytes(fp['host'])} (kernel support {K}, fft size {fp['fft_shape']}); "
                "raise memory_limit, give a smaller support, or write the output to a memmap (out=path)"
            )
    else:
        blk = _block_arg(block, shape4)
    fp = planner.hybrid_footprint(src.shape, K, blk, eng, **fp_kw)
    if fp["host"] > limit or (dev_limit is not None and fp["device"] > dev_limit):
        raise ResourceError(
            f"block {blk} needs about {planner.format_bytes(fp['host'])} of memory"
            + (f" and {planner.format_bytes(fp['device'])} on {eng.device}" if fp["device"] else "")
            + f", over memory_limit={planner.format_bytes(limit)}"
            + (f" / device {planner.format_bytes(dev_limit)}" if dev_limit is not None else "")
            + "; use a smaller block (or block=None to choose one)"
        )
    t0 = time.perf_counter()
    wout = np.empty(shape4, dtype) if (return_weight and normalize) else None

    def fill(target):
        _run(src=src, dst=target[..., None] if was_4d else target, wout=wout, builder=builder, K=K, blk=blk,
             eng=eng, w=w, dtype=dtype, normalize=normalize, clamp=clamp, min_weight=min_weight)

    try:
        result = write_output(out, out_shape, dtype, fill)
    finally:
        eng.release()
    info = {
        **eng.describe(), "block": blk, "fft_shape": fp["fft_shape"], "support": K,
        "halo": tuple(k // 2 for k in K), "blocks": math.ceil(nv / blk[0]) * math.ceil(nu / blk[1]),
        "seconds": time.perf_counter() - t0, "memory_estimate": fp["host"], "device_memory_estimate": fp["device"],
    }
    res = (result,) + ((wout,) if return_weight else ()) + ((info,) if return_info else ())
    return res[0] if len(res) == 1 else res


def write_output(out, shape: Sequence[int], dtype, fill: Callable[[np.ndarray], None]) -> np.ndarray:
    """Run ``fill(target)`` on the array ``out`` names and return it.

    ``out`` None: a new in-RAM array; an ndarray or memmap: itself (flushed afterwards); a
    ``.npy`` path: a memmap under a temporary name in the same folder, renamed onto the path
    only once ``fill`` has returned (then reopened read-only).
    """
    dst, path = _out_target(out, shape, dtype)
    if path is None:
        target = np.empty(tuple(shape), dtype) if dst is None else dst
        fill(target)
        if isinstance(target, np.memmap):
            target.flush()
        return target
    with atomic_memmap(path, tuple(shape), dtype) as mm:
        fill(mm)
    del mm
    return np.load(path, mmap_mode="r")


def write_all(dst: np.ndarray, res: np.ndarray) -> None:
    """``dst[...] = res`` one view row at a time, dropping a memmap's written pages as it goes."""
    pages = _Pages(dst)
    for t in range(dst.shape[0]):
        dst[t] = res[t]
        pages.release(dst[t])


def _spectrum(eng: Engine, a: np.ndarray, F, Kf):
    X = eng.rfftn(a if eng.on_host else np.ascontiguousarray(a), F)
    X *= Kf
    return X


def _run(*, src, dst, wout, builder, K, blk, eng, w, dtype, normalize, clamp, min_weight):
    nt, ns, nv, nu, nc = src.shape
    kernel, _ = design_kernel(builder, K, dtype)
    F = fft_shape(src.shape, K, blk, eng)
    Kf = eng.rfftn(_fold(kernel, F), F)
    del kernel
    src_pages, dst_pages = _Pages(src), _Pages(dst)
    w_pages = _Pages(w) if w is not None else None
    # t, s: one block of the whole extent; outputs sit at index o (the tile starts at 0)
    crop_ts = [slice(k // 2, k // 2 + n) for k, n in ((K[0], nt), (K[1], ns))]
    todo = [(v, u) for v in _blocks(nv, blk[0]) for u in _blocks(nu, blk[1])]
    shared_weight = None
    for (v0, v1), (u0, u1) in progress.progress(todo, total=len(todo), desc="hybrid", unit="block"):
        av, ev, _ = _tile(v0, v1, nv, K[2])
        au, eu, _ = _tile(u0, u1, nu, K[3])
        sl = (slice(av, ev), slice(au, eu))
        raw = _read(src, src_pages, sl)
        wt = _read(w, w_pages, sl) if w is not None else None
        x, wx, _ = prepare(raw, wt, dtype=dtype)
        if wx is not None:
            wx = wx.astype(dtype, copy=False)  # a float32 weight must not make double transforms single
        del raw, wt
        crop = (*crop_ts, slice(v0 + K[2] // 2 - av, v1 + K[2] // 2 - av),
                slice(u0 + K[3] // 2 - au, u1 + K[3] // 2 - au))
        acc = np.empty((nt, ns, v1 - v0, u1 - u0, nc), dtype)
        for c in range(nc):
            a = x[..., c] if wx is None else x[..., c] * wx
            acc[..., c] = eng.download(eng.irfftn(_spectrum(eng, a, F, Kf), F, crop))
            del a
        del x
        wacc = None
        if normalize:
            # every block whose tile lies wholly inside the image filters the same ones
            interior = wx is None and (ev - av, eu - au) == (v1 - v0 + K[2] - 1, u1 - u0 + K[3] - 1)
            if interior and shared_weight is not None and shared_weight.shape == acc.shape[:4]:
                wacc = shared_weight
            else:
                wsrc = np.ones((nt, ns, ev - av, eu - au), dtype) if wx is None else wx
                # a copy: the cropped view would keep the whole inverse transform alive
                wacc = np.ascontiguousarray(eng.download(eng.irfftn(_spectrum(eng, wsrc, F, Kf), F, crop)))
                del wsrc
                if interior:
                    shared_weight = wacc
        del wx
        res, wres = normalise(acc, wacc, clamp, min_weight)
        del acc
        _write(dst, dst_pages, (slice(v0, v1), slice(u0, u1)), res)
        if wout is not None:
            wout[:, :, v0:v1, u0:u1] = wres
        del res, wres, wacc  # before the next tile is read
