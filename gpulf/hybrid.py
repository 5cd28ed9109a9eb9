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

import math
import time
from collections.abc import Callable, Sequence

import numpy as np

from . import _arrays, _checks, overlap, planner, progress
from .errors import ParameterTypeError, ResourceError
from .fftengine import Engine, get_engine
from .fir import design_kernel, kernel_support
from .lightfield import like, unpack
from ._stages import stage
from .reference import BoxWeight, normalise, prepare

__all__ = ["filter", "fft_shape"]

#: The block transform size (:func:`gpulf.overlap.fft_shape`).
fft_shape = overlap.fft_shape


def _fold(kernel: np.ndarray, F: Sequence[int]) -> np.ndarray:
    """Alias a kernel longer than the transform onto it (sum of its length-F pieces per axis);
    the circular product then equals the convolution with the whole kernel (see
    :func:`gpulf.overlap.tile`)."""
    for ax, f in enumerate(F):
        k = kernel.shape[ax]
        if k > f:
            pad = [(0, 0)] * 4
            pad[ax] = (0, -k % f)
            shp = list(kernel.shape)
            shp[ax : ax + 1] = [-(-k // f), f]
            kernel = np.pad(kernel, pad).reshape(shp).sum(axis=ax)
    return kernel


def _block_arg(block, shape4) -> tuple[int, int]:
    if isinstance(block, (int, np.integer)) and not isinstance(block, bool):
        block = (block, block)
    bv, bu = _checks.shape("block", block, 2)
    return min(bv, shape4[2]), min(bu, shape4[3])


def filter(
    lf,
    builder: Callable[[tuple[int, ...]], np.ndarray],
    block: int | Sequence[int] | None = None,
    memory_limit: int | str | None = None,
    out=None,
    *,
    weight=None,
    weight_out=None,
    view: tuple[int, int] | None = None,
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
    lf : array_like, numpy.memmap or LightField, shape (Nt, Ns, Nv, Nu, C) or (Nt, Ns, Nv, Nu)
        Linear intensities; integer types are scaled to [0, 1] tile by tile. Read one tile at
        a time: a memmap is never loaded whole. A LightField brings its weight and gets a
        LightField back.
    builder : callable ``shape -> H``
        A :class:`gpulf.design.Passband` or any function giving a passband in FFT order.
    block : int or (Bv, Bu), optional
        Output pixels per block. Any size works (not dividing the image, smaller than the
        support). Default: the fastest block that fits ``memory_limit``
        (:func:`gpulf.planner.best_block`).
    memory_limit : int or str, optional
        Bytes (or ``"2GiB"``, ``"500MB"``) the call may use beyond its input; default 80 % of
        the available physical memory. A request whose estimate
        (:func:`gpulf.planner.hybrid_footprint`) exceeds it is refused with
        :class:`~gpulf.errors.ResourceError` before any work.
    out : None, ndarray, numpy.memmap or path to a ``.npy`` file
        Where to write the result. A path is created as a ``.npy`` memmap under a temporary
        name and renamed when complete, so an interrupted run leaves nothing under that name.
    weight : array_like or numpy.memmap (Nt, Ns, Nv, Nu), optional
        Per-sample weight in [0, 1]; non-finite samples always get weight 0.
    weight_out : None, ndarray, numpy.memmap or path to a ``.npy`` file
        Where to write the filtered weight (as ``out``; a LightField result holds it). With
        ``out`` and ``weight_out`` both on disk, memory is bounded by the block.
    view : (t0, s0), optional
        Compute one output view only: the output is (Nv, Nu, C) (and the weight (Nv, Nu));
        every block still transforms all views, but inverts only this one.
    normalize, clamp, min_weight :
        As for :func:`gpulf.reference.filter_fft`.
    support : (Kt, Ks, Kv, Ku), optional
        Kernel support; default :func:`gpulf.fir.kernel_support`.
    engine : {"scipy", "numpy", "cupy", "pyvkfft"} or Engine, optional
        FFT engine (default scipy on all cores); GPU engines keep the spectra on the device.
    precision : {"single", "double"}
    return_weight : bool
        Also return the filtered weight (Nt, Ns, Nv, Nu), in RAM unless ``weight_out`` says
        otherwise (None if not ``normalize``).
    return_info : bool
        Also return a dict: engine, block, batch (channels per transform: all of them when
        that fits the memory limit at this block, else one), fft_shape, support, blocks,
        seconds, the memory estimate.

    Returns
    -------
    out : ndarray, numpy.memmap or LightField, the input's shape, float32 (float64 for double)
    weight : ndarray (Nt, Ns, Nv, Nu) or None, if ``return_weight`` (or ``weight_out``)
    info : dict, if ``return_info``
    """
    data, weight, template = unpack(lf, weight)
    src, was_4d = _arrays.source(data)
    nt, ns, nv, nu, nc = src.shape
    shape4 = (nt, ns, nv, nu)
    normalize = _checks.boolean("normalize", normalize)
    clamp = _checks.boolean("clamp", clamp)
    return_weight = _checks.boolean("return_weight", return_weight)
    min_weight = _checks.number("min_weight", min_weight, lo=0)
    dtype = np.float32 if _checks.choice("precision", precision, ("single", "double")) == "single" else np.float64
    if view is not None:
        view = _checks.view_index("view", view, (nt, ns))
    eng = get_engine(engine)
    limit = planner.limit_bytes(memory_limit)
    # where the output goes: the whole light field, or one view
    lead = (1, 1) if view is not None else (nt, ns)
    full = (*lead, nv, nu, nc)
    out_shape = full[:4] if was_4d else full
    w_shape = full[:4] if view is None else (nv, nu)
    if view is not None:
        out_shape = out_shape[2:]
    _arrays.out_target(out, out_shape, dtype)
    # the filtered weight is kept when asked for, written to weight_out, or part of a LightField
    want_weight = normalize and (return_weight or weight_out is not None or (template is not None and view is None))
    _arrays.out_target(weight_out, w_shape, dtype, "weight_out")
    if support is None:
        if not callable(builder):
            raise ParameterTypeError(f"builder must be a callable shape -> H, got {type(builder).__name__}")
        K = kernel_support(builder, (nt, ns))
    else:
        K = _checks.shape("support", support, 4)
    w = _checks.weight(weight, shape4, zero_nonfinite=False)
    fp_kw = dict(precision=precision, in_itemsize=src.dtype.itemsize, weighted=w is not None, normalize=normalize,
                 return_weight=want_weight, output_in_memory=not _arrays.is_stream(out),
                 weight_in_memory=not _arrays.is_stream(weight_out), input_mapped=isinstance(src, np.memmap),
                 view=view is not None)
    dev = eng.memory()
    dev_limit = None if dev is None else int(0.9 * dev[0])
    if block is None:
        blk = planner.best_block(src.shape, K, limit, eng, device_limit=dev_limit, **fp_kw)
        if blk is None:
            fp = planner.hybrid_footprint(src.shape, K, planner.smallest_block(src.shape, K, eng), eng, **fp_kw)
            raise ResourceError(
                f"no block fits memory_limit={planner.format_bytes(limit)}: even the smallest block "
                f"needs {planner.format_bytes(fp['host'])} (kernel support {K}, fft size {fp['fft_shape']}); "
                "raise memory_limit, give a smaller support, or write the output (and its weight) to memmaps "
                "(out=path, weight_out=path)"
            )
    else:
        blk = _block_arg(block, shape4)
    batch = planner.hybrid_batch(src.shape, K, blk, limit, eng, device_limit=dev_limit, **fp_kw)
    fp = planner.hybrid_footprint(src.shape, K, blk, eng, batch=batch, **fp_kw)
    if fp["host"] > limit or (dev_limit is not None and fp["device"] > dev_limit):
        raise ResourceError(
            f"block {blk} needs about {planner.format_bytes(fp['host'])} of memory"
            + (f" and {planner.format_bytes(fp['device'])} on {eng.device}" if fp["device"] else "")
            + f", over memory_limit={planner.format_bytes(limit)}"
            + (f" / device {planner.format_bytes(dev_limit)}" if dev_limit is not None else "")
            + "; use a smaller block (or block=None to choose one)"
        )
    t0 = time.perf_counter()

    def fill(target, wtarget=None):
        dst = target.reshape(full)  # a view: one view's (Nv, Nu, C), or no channel axis
        wdst = None if wtarget is None else wtarget.reshape(full[:4])
        _run(src=src, dst=dst, wdst=wdst, view=view, builder=builder, K=K, blk=blk, batch=batch, eng=eng, w=w,
             dtype=dtype, normalize=normalize, clamp=clamp, min_weight=min_weight)

    targets = [(out, out_shape, dtype, "out")] + ([(weight_out, w_shape, dtype, "weight_out")] if want_weight else [])
    try:
        result, *wres = _arrays.write_outputs(targets, fill)
    finally:
        eng.release()
    info = {
        **eng.describe(), "block": blk, "batch": batch, "fft_shape": fp["fft_shape"], "support": K,
        "halo": tuple(k // 2 for k in K), "blocks": math.ceil(nv / blk[0]) * math.ceil(nu / blk[1]),
        "seconds": time.perf_counter() - t0, "memory_estimate": fp["host"], "device_memory_estimate": fp["device"],
    }
    wres = wres[0] if wres else None
    if view is None:
        result = like(template, result, wres)
    res = (result,) + ((wres,) if return_weight else ()) + ((info,) if return_info else ())
    return res[0] if len(res) == 1 else res


def _run(*, src, dst, wdst, view, builder, K, blk, batch, eng, w, dtype, normalize, clamp, min_weight):
    """Every block: read its tile, filter it (:meth:`Engine.filter`: ``batch`` channels per
    transform), normalise by the filtered weight (of a uniform weight: :class:`BoxWeight`,
    no transform), write. ``dst`` (and ``wdst``) have the shape (Nt', Ns', Nv, Nu, C) of what
    is kept: all views, or the one ``view`` (Nt' = Ns' = 1)."""
    nt, ns, nv, nu, nc = src.shape
    with stage("kernel"):
        kernel, origin = design_kernel(builder, K, dtype)
    F = fft_shape(src.shape, K, blk, eng)
    with stage("kernel spectrum"):
        Kf = eng.rfftn(_fold(kernel, F), F)
        box = BoxWeight(kernel, origin, (nt, ns, nv, nu), dtype) if normalize else None
    del kernel
    src_pages, dst_pages = _arrays.Pages(src), _arrays.Pages(dst)
    w_pages, wdst_pages = _arrays.Pages(w), _arrays.Pages(wdst)
    # t, s: one block of the whole extent; outputs sit at index o (the tile starts at 0)
    keep = (slice(0, nt), slice(0, ns)) if view is None else (slice(view[0], view[0] + 1),
                                                              slice(view[1], view[1] + 1))
    crop_ts = [slice(k // 2 + r.start, k // 2 + r.stop) for k, r in zip(K[:2], keep)]
    todo = [(v, u) for v in overlap.blocks(nv, blk[0]) for u in overlap.blocks(nu, blk[1])]
    for (v0, v1), (u0, u1) in progress.progress(todo, total=len(todo), desc="hybrid", unit="block"):
        av, ev, _ = overlap.tile(v0, v1, nv, K[2])
        au, eu, _ = overlap.tile(u0, u1, nu, K[3])
        sl = (slice(av, ev), slice(au, eu))
        with stage("read"):
            raw = _arrays.read_slab(src, src_pages, sl)
            wt = _arrays.read_slab(w, w_pages, sl) if w is not None else None
            x, wx, _ = prepare(raw, wt, dtype=dtype)
            if wx is not None:
                wx = wx.astype(dtype, copy=False)  # a float32 weight must not make double transforms single
            del raw, wt
        crop = (*crop_ts, slice(v0 + K[2] // 2 - av, v1 + K[2] // 2 - av),
                slice(u0 + K[3] // 2 - au, u1 + K[3] // 2 - au))
        if batch >= nc:
            a = x if wx is None else x * wx[..., None]
            del x
            acc = eng.download(eng.filter(a, Kf, F, crop))
        else:
            acc = np.empty((*dst.shape[:2], v1 - v0, u1 - u0, nc), dtype)
            for c in range(nc):
                a = x[..., c] if wx is None else x[..., c] * wx
                acc[..., c] = eng.download(eng.filter(a, Kf, F, crop))
            del x
        del a
        wacc = None
        if normalize:
            if wx is None:  # no weight, nothing missing: the tile's ones filtered, from the table
                with stage("weight"):
                    wacc = box((*keep, slice(v0, v1), slice(u0, u1)))
            else:
                wacc = eng.download(eng.filter(wx, Kf, F, crop))
        del wx
        res, wres = normalise(acc, wacc, clamp, min_weight, in_place=True)
        del acc, wacc
        with stage("write"):
            out_sl = (slice(v0, v1), slice(u0, u1))
            _arrays.write_slab(dst, dst_pages, out_sl, res)
            if wdst is not None:
                _arrays.write_slab(wdst, wdst_pages, out_sl, wres)
        del res, wres  # before the next tile is read
