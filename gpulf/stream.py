"""Spatial gathers that stream from a memory-mapped light field in bounded memory.

A slice needs, for every band of ``B`` output rows, only the rows ``v0 + min dv ..
v1 - 1 + max dv`` of the source views its taps reach: :func:`render_slice_streamed` reads
those rows of a few source views at a time (a chunk of about :data:`CHUNK_BYTES`), prepares
them (non-finite samples get weight 0), sums their taps' contributions with the backend's
gather kernel (raw sums, :meth:`gpulf.backends.base.Backend.gather`) and adds them to the
band's float64 accumulators; the band is normalised once all its source views are in. Peak
memory is one chunk, its sums, the band's accumulators and the output view, whatever the
light field's size. The float64 addition of per-chunk float32 partial sums keeps the
accumulation bound of :mod:`gpulf.backends.base` (each chunk's partial is within
``c u`` of its own absolute sum).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from . import _arrays, _checks, reference
from .backends import base as _base
from .fir import Taps

__all__ = ["render_slice_streamed", "convolve_streamed", "footprint", "CHUNK_BYTES", "is_mapped"]

#: Bytes of light-field rows read (and prepared) at a time.
CHUNK_BYTES = 8 * 2**20


def is_mapped(a: Any) -> bool:
    """A memory map (or a view of one), which the spatial methods read band by band."""
    while a is not None:
        if isinstance(a, np.memmap):
            return True
        a = getattr(a, "base", None)
    return False


def _band_rows(nv: int, nu: int, nc: int, halo: int) -> int:
    row = nu * nc * 4
    return int(max(16, min(nv, CHUNK_BYTES // row - halo)))


def footprint(shape, halo: int) -> int:
    """Bytes a streamed gather holds besides its output and taps, for taps reaching ``halo``
    rows: one chunk of rows (``B + halo`` rows of a view, ``B`` from :data:`CHUNK_BYTES`) as
    read, as prepared, as the kernel's contiguous input and its copy on the device (PoCL's
    buffers are host memory); its sums on the device, as returned and as sliced; the band's
    float64 accumulators and their normalised copy. Measured for a view of a
    17x17x1024x1024x3 map (bench/memory.py): within 5 % of the peak."""
    nt, ns, nv, nu, nc = (int(x) for x in shape)
    band = min(nv, _band_rows(nv, nu, nc, halo))
    rows = min(nv, band + halo)
    chunk = rows * nu * nc * 4
    sums = rows * nu * (nc + 1) * 4
    return int(4 * chunk + 3 * sums + band * nu * (nc + 1) * (8 + 4))


def render_slice_streamed(src: np.ndarray, wsrc: np.ndarray | None, taps: Taps, view: tuple[int, int],
                          backend: _base.Backend, *, clamp: bool, min_weight: float, return_weight: bool):
    """One view of a mapped light field ``src`` (Nt, Ns, Nv, Nu, C), band by band.

    Returns ``(out (Nv, Nu, C) float32, weight (Nv, Nu) or None)``, the same as
    :func:`gpulf.render_slice` on the whole array to the accumulation bound.
    """
    nt, ns, nv, nu, nc = src.shape
    t0, s0 = view
    off, w = taps.offsets, taps.weights
    keep = ((off[:, 0] + t0 >= 0) & (off[:, 0] + t0 < nt) & (off[:, 1] + s0 >= 0) & (off[:, 1] + s0 < ns)
            & (np.abs(off[:, 2]) < nv) & (np.abs(off[:, 3]) < nu))
    off, w = off[keep], w[keep]
    out = np.zeros((nv, nu, nc), dtype=np.float32)
    wout = np.zeros((nv, nu), dtype=np.float32) if return_weight else None
    if not len(w):
        return out, wout
    views = np.unique(off[:, :2], axis=0)
    per_view = {tuple(v): (off[(off[:, 0] == v[0]) & (off[:, 1] == v[1])], w[(off[:, 0] == v[0]) & (off[:, 1] == v[1])])
                for v in views}
    halo = int(off[:, 2].max() - min(0, off[:, 2].min()))
    band = _band_rows(nv, nu, nc, halo)
    pages, wpages = _arrays.Pages(src), _arrays.Pages(wsrc)  # rows read leave the resident set
    for v0 in range(0, nv, band):
        v1 = min(nv, v0 + band)
        acc = np.zeros((v1 - v0, nu, nc))
        wacc = np.zeros((v1 - v0, nu))
        for (dt, ds), (o, ww) in per_view.items():
            r0 = max(0, min(v0, v0 + int(o[:, 2].min())))
            r1 = min(nv, max(v1, v1 + int(o[:, 2].max())))
            x = np.array(src[t0 + dt, s0 + ds, r0:r1])[None, None]
            pages.release(src[t0 + dt, s0 + ds, r0:r1])
            wx = None
            if wsrc is not None:
                wx = np.array(wsrc[t0 + dt, s0 + ds, r0:r1])[None, None]
                wpages.release(wsrc[t0 + dt, s0 + ds, r0:r1])
            x, wx, _ = reference.prepare(x, wx, dtype=np.float32)
            x = np.ascontiguousarray(x)
            wx = None if wx is None else np.ascontiguousarray(wx, dtype=np.float32)
            sub = np.column_stack([np.zeros((len(o), 2), np.int32), o[:, 2:]])
            job = _base.GatherJob(x, wx, np.ascontiguousarray(sub, dtype=np.int32),
                                  np.ascontiguousarray(ww, dtype=np.float32), ((0, 1),))
            a, b = next(iter(backend.gather(job)))
            acc += a[0, v0 - r0 : v1 - r0]
            wacc += b[0, v0 - r0 : v1 - r0]
        o_band, w_band = reference.normalise(acc, wacc, clamp, min_weight)
        out[v0:v1] = o_band
        if wout is not None:
            wout[v0:v1] = w_band
    return out, wout


def convolve_streamed(src: np.ndarray, wsrc: np.ndarray | None, taps: Taps, backend: _base.Backend, *,
                      clamp: bool, min_weight: float, return_weight: bool, out: np.ndarray | None = None):
    """Every view of a mapped light field, view by view (:func:`render_slice_streamed`),
    into ``out`` (a new array by default; a memmap keeps the whole run in bounded memory)."""
    nt, ns, nv, nu, nc = src.shape
    if out is None:
        out = np.zeros(src.shape, dtype=np.float32)
    wout = np.zeros((nt, ns, nv, nu), dtype=np.float32) if return_weight else None
    for t in range(nt):
        for s in range(ns):
            o, wo = render_slice_streamed(src, wsrc, taps, (t, s), backend, clamp=clamp, min_weight=min_weight,
                                          return_weight=return_weight)
            out[t, s] = o
            if wout is not None:
                wout[t, s] = wo
    return out, wout


def source(lf: Any, weight: Any) -> tuple[np.ndarray, np.ndarray | None, bool] | None:
    """``(src (Nt, Ns, Nv, Nu, C), weight or None, was_4d)`` when ``lf`` (or a LightField's
    data) is memory-mapped in float32 or float64, else None (the whole input is prepared)."""
    lf, weight = _base._unpack(lf, weight)
    if not is_mapped(lf):
        return None
    arr, was_4d = _checks.lightfield(lf)
    if not is_mapped(arr):  # an integer map scaled to float: it was read whole
        return None
    if weight is not None and tuple(np.shape(weight)) != arr.shape[:4]:
        from .errors import ParameterError

        raise ParameterError(f"weight must have shape (Nt, Ns, Nv, Nu) = {arr.shape[:4]}, got {tuple(np.shape(weight))}")
    return arr, weight, was_4d
