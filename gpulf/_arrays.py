"""Light-field arrays in and out of the filters, in bounded memory: sources, slabs, targets.

The filters that stream (the hybrid method, the block-parallel batch filter, the filtering
entry's output writing) share these:

- :func:`source`: the input as a 5D array, checked without reading it (a ``numpy.memmap``
  stays one; :func:`gpulf._checks.weight` checks a weight slab by slab);
- :class:`Pages`, :func:`read_slab`, :func:`write_slab`: copies of a part of a memmap that
  drop its pages from the resident set as they go;
- :func:`out_target`, :func:`write_output`, :func:`write_all`: where a result goes (a new
  array, the caller's array or memmap, or a ``.npy`` path written atomically);
- :func:`count`: a count over a (mapped) array, slab by slab.
"""

from __future__ import annotations

import mmap
import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from ._atomic import atomic_memmap
from .errors import ParameterError, ParameterTypeError

__all__ = ["source", "Pages", "read_slab", "write_slab", "out_target", "write_output", "write_outputs", "write_all",
           "count", "is_stream"]

_byte_bounds = getattr(getattr(np.lib, "array_utils", None), "byte_bounds", None) or getattr(np, "byte_bounds", None)


def source(lf, name: str = "lf") -> tuple[np.ndarray, bool]:
    """The input as a 5D array view without reading it (memmaps stay memmaps), and whether it
    had no channel axis."""
    arr = lf if isinstance(lf, np.ndarray) else np.asarray(lf)
    if arr.dtype == object or arr.dtype.kind not in "biuf":
        raise ParameterTypeError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    if arr.ndim not in (4, 5):
        raise ParameterError(
            f"{name} must have 4 (t, s, v, u) or 5 (t, s, v, u, c) dimensions, got {arr.ndim} (shape {arr.shape})")
    if min(arr.shape) < 1:
        raise ParameterError(f"{name} has an empty dimension: shape {arr.shape}")
    return (arr[..., None] if arr.ndim == 4 else arr), arr.ndim == 4


# --------------------------------------------------------------------------------------
# mapped memory: keep the resident set bounded while streaming through memmaps
# --------------------------------------------------------------------------------------
class Pages:
    """Drops the mapped pages of a shared ``numpy.memmap`` once a slab has been used.

    Pages read from (or written to) a memory map count in the process' resident set until
    the kernel reclaims them, so streaming through a file larger than RAM would still look
    like (and, under a cgroup limit, be charged as) using all of it. ``MADV_DONTNEED`` on a
    shared file mapping only unmaps: written pages stay dirty in the page cache and reach the
    file. Private (copy-on-write, ``mode="c"``) maps are left alone — dropping their pages
    would discard the caller's changes. A no-op for ordinary arrays (and for None).
    """

    def __init__(self, arr: np.ndarray | None):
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


def read_slab(src: np.ndarray, pages: Pages, sl: tuple) -> np.ndarray:
    """Copy ``src[:, :, sl...]`` into RAM one view row ``t`` at a time, dropping mapped pages."""
    first = np.asarray(src[(0, slice(None)) + sl])
    out = np.empty((src.shape[0],) + first.shape, dtype=first.dtype)
    out[0] = first
    pages.release(src[0])
    for t in range(1, src.shape[0]):
        out[t] = src[(t, slice(None)) + sl]
        pages.release(src[t])
    return out


def write_slab(dst: np.ndarray, pages: Pages, sl: tuple, blk: np.ndarray) -> None:
    """``dst[:, :, sl...] = blk`` one view row ``t`` at a time, dropping mapped pages."""
    for t in range(dst.shape[0]):
        dst[(t, slice(None)) + sl] = blk[t]
        pages.release(dst[(t, slice(None)) + sl])


def count(arr: np.ndarray, fn: Callable[[np.ndarray], np.ndarray]) -> int:
    """``count_nonzero(fn(arr))``, one view row at a time (a memmap's pages dropped after each)."""
    pages = Pages(arr)
    n = 0
    for t in range(arr.shape[0]):
        n += int(np.count_nonzero(fn(np.asarray(arr[t]))))
        pages.release(arr[t])
    return n


# --------------------------------------------------------------------------------------
# outputs
# --------------------------------------------------------------------------------------
def is_stream(out) -> bool:
    """Whether ``out`` is written outside RAM: a ``numpy.memmap`` or a path (a ``.npy`` file)."""
    return isinstance(out, (np.memmap, str, os.PathLike))


def out_target(out, shape: Sequence[int], dtype, name: str = "out"):
    """``(array to write, path or None)``; a path gets an atomic .npy memmap later."""
    if out is None:
        return None, None
    if isinstance(out, (str, os.PathLike)):
        p = os.fspath(out)
        if not p.endswith(".npy"):
            raise ParameterError(f"{name} must be an array or a path ending in .npy, got {p!r}")
        return None, p
    if not isinstance(out, np.ndarray):
        raise ParameterTypeError(
            f"{name} must be None, an ndarray, a numpy.memmap or a .npy path, got {type(out).__name__}")
    if out.shape != tuple(shape):
        raise ParameterError(f"{name} must have the result's shape {tuple(shape)} (the light field's shape, "
                             f"or one view's), got {out.shape}")
    if out.dtype.kind != "f" or not out.flags.writeable:
        raise ParameterError(
            f"{name} must be a writeable float array, got dtype {out.dtype}, writeable={out.flags.writeable}")
    return out, None


def write_output(out, shape: Sequence[int], dtype, fill: Callable[[np.ndarray], None], name: str = "out") -> np.ndarray:
    """Run ``fill(target)`` on the array ``out`` names and return it.

    ``out`` None: a new in-RAM array; an ndarray or memmap: itself (flushed afterwards); a
    ``.npy`` path: a memmap under a temporary name in the same folder, renamed onto the path
    only once ``fill`` has returned (then reopened read-only).
    """
    dst, path = out_target(out, shape, dtype, name)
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


def write_outputs(targets: Sequence[tuple], fill: Callable[..., None]) -> list[np.ndarray]:
    """:func:`write_output` of several results filled together: ``fill(*arrays)``.

    ``targets`` lists ``(out, shape, dtype, name)``; the returned arrays are in that order.
    No path is renamed into place before ``fill`` has returned; should a rename fail after
    another has been made, every target path is removed (the outputs are a pair: a new one
    beside an old one would be read as a whole).
    """
    made: list[np.ndarray] = []
    renamed: list[str] = []

    def nest(i: int, arrays: list) -> None:
        if i == len(targets):
            fill(*arrays)
            return
        out, shape, dtype, name = targets[i]
        made.append(write_output(out, shape, dtype, lambda a: nest(i + 1, [*arrays, a]), name))
        if isinstance(out, (str, os.PathLike)):
            renamed.append(os.fspath(out))

    try:
        nest(0, [])
    except BaseException:
        if renamed:  # a later rename failed after an earlier one: no pair is left half new
            for t in targets:
                if isinstance(t[0], (str, os.PathLike)):
                    Path(t[0]).unlink(missing_ok=True)
        raise
    return made[::-1]  # the innermost target finishes first


def write_all(dst: np.ndarray, res: np.ndarray) -> None:
    """``dst[...] = res`` one view row at a time, dropping a memmap's written pages as it goes."""
    pages = Pages(dst)
    for t in range(dst.shape[0]):
        dst[t] = res[t]
        pages.release(dst[t])
