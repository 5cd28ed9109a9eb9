"""The taps grouped as the exported renderer walks them, and the memory that walk needs.

Taps are in gpulf's sorted order ``(dt, ds, dv, du)``; consecutive taps with the same view
offset ``(dt, ds)`` form a *group*, and within it consecutive taps with the same ``dv`` a
*row*. The renderer keeps, per group whose view lies in the camera grid, a ring of
``R_g = min(dv_max - dv_min + 1, Nv)`` input rows of ``Nu + 2 H`` pixels (``H = max |du|``,
zero columns on both sides), which is all one output row needs: memory grows with the
width, the taps' row support and the views they reach, never with ``Nv``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import _checks
from ..errors import ParameterError
from ..precision import NATIVE_BITS, StoredTaps

__all__ = ["Layout", "layout", "workspace_bytes", "SAMPLE_BYTES"]

#: Bytes per input sample of each dtype (the renderer's gpulf_dtype values).
SAMPLE_BYTES = {"uint8": 1, "uint16": 2, "float32": 4}
_INT16 = 2**15 - 1
#: sizeof(ring_t) in gpulf_render.c on an LP64 target (4 int32 and a size_t).
_RING_BYTES = 24


@dataclass(frozen=True)
class Layout:
    """Groups and rows of a tap list.

    Attributes
    ----------
    groups : ndarray (G, 6) int64
        ``dt, ds, dv_min, dv_max, row_first, row_count`` per group.
    rows : ndarray (R, 3) int64
        ``dv, tap_first, tap_count`` per row.
    du : ndarray (K,) int64
        Column offset per tap.
    """

    groups: np.ndarray
    rows: np.ndarray
    du: np.ndarray

    @property
    def halo(self) -> int:
        """``H = max |du|``: zero columns each side of a ring row."""
        return int(np.abs(self.du).max())

    def ring_rows(self, shape, view) -> int:
        """``sum_g R_g`` over the groups whose view is inside the grid of ``shape``."""
        nt, ns, nv = shape[:3]
        t0, s0 = view
        g = self.groups
        inside = (g[:, 0] + t0 >= 0) & (g[:, 0] + t0 < nt) & (g[:, 1] + s0 >= 0) & (g[:, 1] + s0 < ns)
        return int(np.minimum(g[inside, 3] - g[inside, 2] + 1, nv).sum())


def layout(stored: StoredTaps) -> Layout:
    """Group ``stored``'s taps (already in sorted order) by view offset, then by row offset."""
    off = stored.offsets.astype(np.int64)
    if np.abs(off).max() > _INT16:
        raise ParameterError(f"tap offsets beyond ±{_INT16} do not fit the renderer's int16 tables")
    k = off.shape[0]
    new_row = np.r_[True, np.any(off[1:, :3] != off[:-1, :3], axis=1)]
    new_group = np.r_[True, np.any(off[1:, :2] != off[:-1, :2], axis=1)]
    row_first = np.flatnonzero(new_row)
    rows = np.stack([off[row_first, 2], row_first, np.diff(np.r_[row_first, k])], axis=1)
    group_of_row = np.cumsum(new_group)[row_first] - 1
    first_row = np.flatnonzero(np.r_[True, group_of_row[1:] != group_of_row[:-1]])
    count = np.diff(np.r_[first_row, len(row_first)])
    tap_first = row_first[first_row]
    dv = off[:, 2]
    dv_min = np.minimum.reduceat(dv, tap_first)
    dv_max = np.maximum.reduceat(dv, tap_first)
    groups = np.stack([off[tap_first, 0], off[tap_first, 1], dv_min, dv_max, first_row, count], axis=1)
    return Layout(groups, rows, off[:, 3].copy())


def _align(n: int) -> int:
    return (n + 15) // 16 * 16


def workspace_bytes(lay: Layout, precision: str, shape, view, dtype: str, block: int) -> int:
    """Bytes of workspace the renderer needs (``gpulf_workspace_bytes`` of gpulf_render.c,
    on a 64-bit target), for a light field of ``shape = (Nt, Ns, Nv, Nu, C)`` and output ``view``.

    With ``L = Nu + 2 H`` and ``R = sum_g R_g`` (:meth:`Layout.ring_rows`), up to 16 bytes of
    alignment per part:

    - float32, float16: ``4 (C + 1) L R`` (rings) ``+ 4 (C + 1) Nu (2 + [block > 1])``
      (sums, corrections, partials) ``+ 4 C Nu`` (output row) ``+ e C Nu`` (raw input row);
    - int16: ``(2 C + 1) L R + 4 (C + 1) Nu + 4 C Nu + e C Nu``;

    plus 24 bytes per group; ``e`` is the input's bytes per sample.
    """
    nt, ns, nv, nu, nc = _checks.shape("shape", shape, 5)
    e = SAMPLE_BYTES[_checks.choice("dtype", dtype, tuple(NATIVE_BITS))]
    ring = lay.ring_rows((nt, ns, nv), view)
    length = nu + 2 * lay.halo
    acc = nu * nc + nu
    n = _align(len(lay.groups) * _RING_BYTES)
    if precision == "int16":
        n += _align(ring * length * nc * 2) + _align(ring * length) + _align(acc * 4) + _align(nu * nc * 4)
    else:
        n += _align(ring * length * nc * 4) + _align(ring * length * 4) + _align(acc * 4) * (2 + (block > 1))
        n += _align(nu * nc * 4)
    return n + _align(nu * nc * e)
