"""Block-parallel filtering of one light field: ``dask.array.map_overlap`` over (v, u) blocks.

The filter is linear in every dimension, so a block of output pixels needs only its own
input pixels plus a halo of ``K // 2`` per side in v and u (``K`` the kernel support), over
the whole (t, s) extent. Each block (with its halo) runs the unnormalised linear convolution
of ``w * lf`` and of ``w`` with the kernel of support ``K`` as a single
:func:`gpulf.hybrid.filter` block; the halo is trimmed and only then are the two divided
(:func:`gpulf.reference.normalise`), so the result equals the in-memory
``reference.filter_fft(lf, builder(K), weight, linear=True)`` to float round-off. Samples
beyond the image are weight 0 in the normalised convolution, so the blocks at the image edge
get no halo there (``boundary="none"``) and the convolution's own zero padding is exact.

On a GPU engine (``engine="cupy"``, or ``gpus=N``: a cluster of one worker per GPU) every
task asks for one unit of the workers' ``GPU`` resource, so each GPU filters one block at a
time: one stream of blocks per GPU.
"""

from __future__ import annotations

import contextlib
import mmap
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from .. import _arrays, _checks, progress
from ..errors import ParameterError, ParameterTypeError, missing_extra
from ..fftengine import ENGINES, get_engine
from ..fir import kernel_support
from ..hybrid import _block_arg
from ..hybrid import filter as hybrid_filter
from ..lightfield import like, unpack
from ..reference import normalise
from ._cluster import GPU, check_target, gpu_cluster, require_gpu_workers
from ._gpus import GPU_ENGINES, GpuDevice, select_gpus

__all__ = ["filter_blocks"]


def _import_dask():
    try:
        import dask
        import dask.array as da
    except ImportError:
        raise missing_extra("dask", "dask", "gpulf.batch.filter_blocks") from None
    return dask, da


class _MappedFile:
    """A C-ordered array in a file, opened by each reader and writer on its own.

    Dask moves this (a path, an offset, a shape) to the workers instead of the data, so a
    ``.npy`` memmap larger than memory is read (and an output written) tile by tile where the
    tasks run, through a shared file system; each access maps the file afresh and unmaps it
    after, so no worker's resident set grows with the file.
    """

    def __init__(self, filename: str, dtype, shape: tuple[int, ...], offset: int):
        self.filename, self.dtype, self.shape, self.offset = filename, np.dtype(dtype), tuple(shape), int(offset)
        self.ndim = len(self.shape)

    @classmethod
    def of(cls, arr: np.ndarray) -> _MappedFile | None:
        """The file behind a C-contiguous ``numpy.memmap`` (or a view of one), else None."""
        base = arr
        while isinstance(base, np.memmap) and not isinstance(base.base, mmap.mmap):
            base = base.base
        if not (isinstance(base, np.memmap) and base.filename and arr.flags.c_contiguous):
            return None
        return cls(base.filename, arr.dtype, arr.shape, base.offset + (arr.ctypes.data - base.ctypes.data))

    def _map(self, mode: str) -> np.memmap:
        return np.memmap(self.filename, self.dtype, mode, self.offset, self.shape, order="C")

    def __getitem__(self, idx) -> np.ndarray:
        return np.array(self._map("r")[idx])

    def __setitem__(self, idx, value) -> None:
        mm = self._map("r+")
        mm[idx] = value
        mm.flush()


def _lazy(da, arr: np.ndarray, chunks: tuple[int, ...]):
    """A dask array over ``arr``: read from its file by the workers if it is a memmap."""
    src = _MappedFile.of(arr) or arr
    return da.from_array(src, chunks=chunks, asarray=True, lock=False, name=False,
                         meta=np.empty((0,) * arr.ndim, arr.dtype))


def _as_float(x, dtype):
    """Integer samples scaled by their type's range, as :func:`gpulf.reference.prepare` does."""
    if x.dtype.kind in "iu":
        return x.astype(dtype) / dtype(np.iinfo(x.dtype).max)
    return x.astype(dtype)


def _convolve_block(tile: np.ndarray, builder, support: tuple[int, ...], precision: str, engine: str) -> np.ndarray:
    """Every channel of a tile, the weight's included, through the plain linear convolution."""
    # Dask runs one block per thread: more FFT threads per block would only oversubscribe.
    # Quiet: a worker's stderr may be the user's terminal.
    eng = get_engine(engine, workers=1) if engine == "scipy" else get_engine(engine)
    with progress.quiet():
        return hybrid_filter(tile, builder, tile.shape[2:4], support=support, normalize=False, clamp=False,
                             precision=precision, engine=eng)


def _normalise_block(acc: np.ndarray, clamp: bool, min_weight: float) -> np.ndarray:
    y, wy = normalise(acc[..., :-1], acc[..., -1], clamp, min_weight)
    return np.concatenate([y, wy[..., None]], axis=-1)


def _compute(dask, client, resources, *objs):
    """Compute ``objs`` on ``client`` (every task asking for ``resources``), else on dask's
    current scheduler, or with ``resources`` one task at a time in this process."""
    if client is not None:
        return client.compute(list(objs), sync=True, resources=resources)
    return dask.compute(*objs, **({"scheduler": "sync"} if resources else {}))


def _inputs(lf, weight):
    """``(samples, weight, LightField or None)``: arrays (memmaps stay memmaps) from a path,
    a LightField or arrays; the LightField is the template of the result (a path's is not:
    its result stays an array, as before)."""
    if isinstance(lf, (str, os.PathLike)):
        from .. import io

        data, w, _ = unpack(io.read(lf), weight)
        return data, w, None
    return unpack(lf, weight)


def filter_blocks(
    lf,
    builder: Callable[[tuple[int, ...]], np.ndarray],
    block: int | Sequence[int],
    client=None,
    *,
    weight=None,
    support: Sequence[int] | None = None,
    clamp: bool = True,
    min_weight: float = _checks.MIN_WEIGHT,
    precision: str = "single",
    out: str | os.PathLike | None = None,
    return_weight: bool = False,
    engine: str | None = None,
    gpus: int | str | Sequence[GpuDevice] | None = None,
):
    """Filter one light field block-parallel on Dask: (v, u) blocks with a halo, full (t, s).

    Equal (to float round-off) to ``gpulf.reference.filter_fft(lf, builder(K), weight,
    linear=True)``, the same filter as :func:`gpulf.hybrid.filter`; the blocks run as
    parallel tasks (see the module docstring).

    Parameters
    ----------
    lf : array_like, numpy.memmap, LightField or path, shape (Nt, Ns, Nv, Nu[, C])
        Linear intensities (integer types scaled to [0, 1]). A path is read by
        :func:`gpulf.io.read` (a ``.npy`` file stays mapped, a view folder is read into
        memory). A memmap is read tile by tile from its file by the tasks; an in-RAM array
        travels to the workers with the task graph.
    builder : callable ``shape -> H``
        A :class:`gpulf.design.Passband` (or any function giving a passband in FFT order).
    block : int or (Bv, Bu)
        Output pixels per block (clipped to the image); any size. A block narrower than the
        halo is widened to it (dask's ``map_overlap`` needs a halo within the neighbour
        block), which changes the work split, not the result.
    client : distributed.Client, optional
        Where the blocks run; default: dask's current scheduler (a distributed client made
        default, else threads of this process), or with ``gpus`` a cluster of its own.
    weight : array_like or numpy.memmap (Nt, Ns, Nv, Nu), optional
        Per-sample weight in [0, 1] (default: a LightField's own, else 1); non-finite samples
        get weight 0.
    support : (Kt, Ks, Kv, Ku), optional
        Kernel support; default :func:`gpulf.fir.kernel_support`. The halo is ``K // 2``.
    clamp, min_weight : as for :func:`gpulf.reference.filter_fft`.
    precision : {"single", "double"}
    out : path to a ``.npy`` file, optional
        Write the result there (created under a temporary name, written block by block by
        the tasks, which must see the same file system, and renamed when complete) and return
        it as a read-only memmap.
    return_weight : bool
        Also return the filtered weight (Nt, Ns, Nv, Nu), in RAM, 0 where invalid.
    engine : {"scipy", "numpy", "cupy", "pyvkfft"}, optional
        FFT engine of each block's hybrid filter (:func:`gpulf.fftengine.get_engine`); default
        ``"cupy"`` with ``gpus``, else ``"scipy"``. On a GPU engine every task asks for one unit
        of the workers' ``GPU`` resource (so one block at a time runs on each GPU; without a
        client, one at a time in this process, on its GPU 0).
    gpus : int, "all" or sequence of GpuDevice, optional
        Run on a new local cluster of one worker per GPU (:func:`gpulf.batch.gpu_cluster`),
        closed on return, each task asking for one GPU: one stream of blocks per GPU (not with
        ``client``).

    Returns
    -------
    out : ndarray (or numpy.memmap with ``out``), the input's shape, float32 (float64 double);
        a LightField (the filtered samples and weight) for a LightField
    weight : ndarray (Nt, Ns, Nv, Nu), if ``return_weight``
    """
    dask, da = _import_dask()
    data, weight, template = _inputs(lf, weight)
    if not isinstance(data, np.ndarray):
        data = np.asarray(data)
    src, was_4d = _arrays.source(data)  # checks dtype and dimensions
    nt, ns, nv, nu, nc = src.shape
    w = _checks.weight(weight, src.shape[:4], zero_nonfinite=False)
    clamp = _checks.boolean("clamp", clamp)
    return_weight = _checks.boolean("return_weight", return_weight)
    min_weight = _checks.number("min_weight", min_weight, lo=0)
    dtype = np.float32 if _checks.choice("precision", precision, ("single", "double")) == "single" else np.float64
    if not callable(builder):
        raise ParameterTypeError(f"builder must be a callable shape -> H, got {type(builder).__name__}")
    K = kernel_support(builder, (nt, ns)) if support is None else _checks.shape("support", support, 4)
    bv, bu = _block_arg(block, src.shape[:4])
    if out is not None and not (isinstance(out, (str, os.PathLike)) and os.fspath(out).endswith(".npy")):
        raise ParameterError(f"out must be None or a path ending in .npy, got {out!r}")
    check_target(client, None, None, gpus)
    devices = None if gpus is None else select_gpus(gpus)
    engine = _checks.choice("engine", engine if engine is not None else ("cupy" if gpus is not None else "scipy"),
                            ENGINES)
    resources = {GPU: 1} if gpus is not None or engine in GPU_ENGINES else None
    if client is not None and resources:
        require_gpu_workers(client, f"filter_blocks with engine={engine!r}")

    chunks4 = (nt, ns, bv, bu)
    x = _as_float(_lazy(da, data, chunks4 + (() if was_4d else (nc,))), dtype)
    if was_4d:
        x = x[..., None]
    finite = da.isfinite(x).all(axis=-1)
    wx = finite.astype(dtype)
    if w is not None:
        wl = _as_float(_lazy(da, w, chunks4), dtype)
        wx = da.where(da.isfinite(wl), wl, 0) * wx
    x = da.where(finite[..., None], x, 0)
    stacked = da.concatenate([x * wx[..., None], wx[..., None]], axis=4).rechunk({4: -1})

    depth = {0: 0, 1: 0, 2: min(K[2] // 2, nv - 1), 3: min(K[3] // 2, nu - 1), 4: 0}
    meta = np.empty((0,) * 5, dtype)
    acc = stacked.map_overlap(_convolve_block, depth=depth, boundary="none", trim=True, dtype=dtype, meta=meta,
                              builder=builder, support=K, precision=precision, engine=engine)
    res = acc.map_blocks(_normalise_block, clamp, min_weight, dtype=dtype, meta=meta)
    y = res[..., 0] if was_4d else res[..., :nc]
    keep_weight = return_weight or template is not None
    extra = (res[..., nc],) if keep_weight else ()

    # quiet for the blocks on this process' threads (their progress state is process-wide)
    with progress.quiet(), (gpu_cluster(devices) if devices is not None else contextlib.nullcontext(client)) as client:
        if out is None:
            result, *wres = _compute(dask, client, resources, y, *extra)
        else:
            from ..io import atomic_npy

            with atomic_npy(out, y.shape, dtype) as mm:
                store = da.store(y, _MappedFile.of(mm), lock=False, compute=False)
                _, *wres = _compute(dask, client, resources, store, *extra)
            result = np.load(Path(out), mmap_mode="r")
    wres = wres[0] if keep_weight else None
    result = like(template, result, wres)
    return (result, wres) if return_weight else result
