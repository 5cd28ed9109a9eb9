"""Fill a light-field array from a grid of per-view files, one view in memory at a time."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .. import _checks
from ..errors import FormatError, ParameterError, ParameterTypeError
from ..progress import progress
from .grid import ViewGrid
from .npz import atomic_npy, weight_path

#: A loader returns the view (H, W, C) float32, its weight (H, W) or None, and a short text
#: describing the file's own layout (size, channels, sample type) to compare views by.
Loader = Callable[[Path], tuple[np.ndarray, "np.ndarray | None", str]]


def check_out(out) -> None:
    """Refuse an ``out`` that is neither None, a path nor an array, before any reading."""
    if out is None or isinstance(out, (str, os.PathLike, np.ndarray)):
        return
    raise ParameterTypeError(f"out must be None, a path (.npy) or a numpy array, got {type(out).__name__}")


def stream_grid(grid: ViewGrid, load: Loader, out, desc: str) -> tuple[np.ndarray, np.ndarray | None]:
    """Read every view of ``grid`` with ``load`` into one array.

    Parameters
    ----------
    out : None, path-like or ndarray
        None: a new in-memory array. A path: an ``.npy`` memory map created atomically
        (:func:`gpulf.io.atomic_npy`), the weight (if any) beside it in ``NAME.weight.npy``.
        An array: filled in place; it must be float32 of the light field's shape.

    Returns
    -------
    data : ndarray (Nt, Ns, Nv, Nu, C) float32
    weight : ndarray (Nt, Ns, Nv, Nu) float32 or None
    """
    check_out(out)
    files = list(grid.positions())
    _, _, first = files[0]
    img0, w0, layout0 = load(first)
    shape = grid.shape + img0.shape
    with contextlib.ExitStack() as stack:
        data = _target(out, shape, stack)
        weight = None
        if w0 is not None:
            wout = weight_path(out) if isinstance(out, (str, os.PathLike)) else None
            weight = _target(wout, shape[:4], stack)
        for t, s, f in progress(files, total=len(files), desc=desc, unit="view"):
            img, w, layout = (img0, w0, layout0) if f == first else load(f)
            if layout != layout0:
                raise FormatError(
                    f"view (t, s) = ({t}, {s}) {f} is {layout}, but the first view {first.name} is {layout0}"
                )
            data[t, s] = img
            if weight is not None:
                weight[t, s] = w
    return data, weight


def _target(out, shape: tuple[int, ...], stack: contextlib.ExitStack) -> np.ndarray:
    if isinstance(out, np.ndarray):
        if out.shape != shape or out.dtype != np.float32:
            raise ParameterError(f"out must be a float32 array of shape {shape}, got {out.dtype} {out.shape}")
        return out
    if out is not None:
        return stack.enter_context(atomic_npy(out, shape, np.float32))
    _checks.fits_in_memory(f"the light field {shape}", int(np.prod(shape)) * 4,
                           "pass out='file.npy' to read it into a memory-mapped file")
    return np.empty(shape, np.float32)
