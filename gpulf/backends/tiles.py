"""The tiled gather layout shared by the OpenCL and Warp tiled kernels.

Within one source view ``(t0 + dt, s0 + ds)`` the gather of a slice is a 2D correlation, so
the tiled kernels (``kernels/tiled.cl``, :mod:`gpulf.backends.warp`) let a work-group own a
``TV x TU`` tile of output pixels, stage the source tile plus its halo in local (shared)
memory once per source view, and accumulate every tap of that view from there, each
work-item holding ``R x Q`` output pixels (all channels) in registers. This module packs a
tap set for them, once per tap set and layout, on the host:

- **Groups.** Taps are grouped by source view. A group's taps span a box of rows
  ``dv0 .. dv0 + HV`` and columns ``du0 .. du0 + HU`` and make at most ``ql`` quads; a view
  whose taps spread wider or make more is split into several groups (the view is staged
  once per group).
- **Quads.** Within a group the taps of one row ``dv`` are cut into runs of up to four
  adjacent columns ``du .. du + 3`` (missing taps weigh 0), each starting at the row's first
  tap not yet covered: a work-item loads ``Q + n - 1`` adjacent staged samples into registers
  and applies the quad's ``n`` columns (its width: the last non-zero weight) to its ``Q``
  columns, up to four multiply-adds per load instead of one. A quad is stored as
  ``(dv - dv0) << 16 | (du - du0)`` and a ``float4`` of weights. Hyperfan kernels are sparse
  (a view's taps lie along a cross or a diagonal streak, about two taps per row at 2,000 taps
  over 17x17 views), so most quads are narrower than four.
- **Views per group** (``VB``). For the full 4D output a work-group renders ``VB``
  adjacent output views ``(t0, s0 .. s0 + VB - 1)`` and stages each source view once for
  all of them: group ``(dt, ds_rel)`` holds, for each output view ``j``, the taps with
  ``ds = ds_rel - j``.
- **Border weights.** Without a weight map the filtered weight of a slice,
  ``B[v, u] = sum_i w_i [v + dv_i in range] [u + du_i in range]``, depends only on which
  taps fall inside the image: it is a rectangle sum of the per-offset weight sums
  ``W2[dv, du]``, read from a 2D prefix table (:func:`border_table`) computed in float64
  and rounded once, instead of a weight channel accumulated by the kernel.

Accumulation error: each quad adds four products to a plain float32 partial sum per
output (fused multiply-adds), ``QB`` quads per block, and each block's partial is added to
the running sum with Kahan compensation: the bound of :mod:`gpulf.backends.base` with a
block of ``b = 4 QB`` taps (zero weights add exact zeros), :func:`accumulation_c`. A
prefix-table weight is a signed sum of four table entries, each rounded once from float64,
each at most ``S_B`` in magnitude: ``|B^ - B| <= 7 u S_B``, inside ``c u S_B`` for every
``QB >= 1`` (``c >= 8.1``).
"""

from __future__ import annotations

import hashlib
import math
import threading
from collections import OrderedDict
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np

from .. import _checks
from ..errors import ParameterError
from .bound import accumulation_c as block_c

__all__ = ["TileConfig", "TilePack", "TiledPlan", "pack", "plan", "border_table", "border_weight", "accumulation_c",
           "row_pitch", "plane_stride", "fitting", "in_view_order", "QUAD"]

#: Taps per quad: adjacent columns applied from one register window.
QUAD = 4


@dataclass(frozen=True)
class TileConfig:
    """Compile-time layout of the tiled kernels.

    The default (56 x 16 pixels per work-group, 7 columns per work-item) is, among the
    layouts ``bench/kernel_resources.py`` compiles for an H100 (sm_90), one that keeps every
    sum in registers with the most multiply-adds per local load (28 per 10) and room for
    five work-groups per SM (OpenCL: 101 registers; Warp: 178). On GPUs OpenCL defaults to
    it with 16 quads per block and Warp to 40 x 16 with 5 x 1 per work-item, each backend's
    fastest at 40,000 taps on an NVIDIA H100 (``bench/gpu.py``, the backends' ``tiles``).

    Attributes
    ----------
    tu, tv : int
        Output tile of one work-group, columns x rows (``tu`` a multiple of ``q``, ``tv`` of ``r``).
    q, r : int
        Output columns and rows per work-item. ``q`` odd (1, 3, 5, 7): the staged row read
        by a warp's work-items then spreads over distinct local-memory banks.
    hu, hv : int
        Largest column and row extent of one group's taps beyond the tile (``hu >= 3``).
    qb : int
        Quads per plain-float32 accumulation block (Kahan between blocks).
    vb : int
        Output views per work-group (1 for a slice).
    ql : int
        Most quads of one group (all its output views): the OpenCL kernel stages a group's
        quads in local memory beside its samples; a piece of a view with more is split.
    """

    tu: int = 56
    tv: int = 16
    q: int = 7
    r: int = 1
    hu: int = 16
    hv: int = 16
    qb: int = 8
    vb: int = 1
    ql: int = 128

    def __post_init__(self):
        for name in ("tu", "tv", "q", "r", "hu", "hv", "qb", "vb", "ql"):
            _checks.number(name, getattr(self, name), lo=0 if name == "hv" else 1, hi=1024, integer=True)
        if self.q % 2 == 0:
            raise ParameterError(f"tile q (columns per work-item) must be odd, got {self.q}")
        if self.tu % self.q or self.tv % self.r:
            raise ParameterError(f"tile {self.tu}x{self.tv} is not a multiple of the work-item's {self.q}x{self.r}")
        if self.hu < QUAD - 1:
            raise ParameterError(f"tile hu must be at least {QUAD - 1} (a quad's width), got {self.hu}")

    @property
    def threads(self) -> int:
        """Work-items per work-group."""
        return (self.tu // self.q) * (self.tv // self.r)

    @property
    def rows(self) -> int:
        """Staged rows (tile plus the largest row halo)."""
        return self.tv + self.hv

    @property
    def pitch(self) -> int:
        """Staged row pitch in floats (:func:`row_pitch`)."""
        return row_pitch(self.tu + self.hu, self.tu // self.q, self.q, self.r)

    def plane(self, nc: int) -> int:
        """Floats per staged plane (:func:`plane_stride`) when a row of ``nc`` interleaved
        channels is staged into ``nc`` planes."""
        return plane_stride(self.rows * self.pitch, self.tu + self.hu, nc, min(32, self.threads))

    def local_bytes(self, planes: int, nc: int) -> int:
        """Local memory of one work-group staging ``planes`` float planes (``nc`` of them
        channels) and ``ql`` quads."""
        return 4 * planes * self.plane(nc) + (4 + 4 * QUAD) * (self.ql + 1)

    def with_(self, **changes) -> TileConfig:
        return replace(self, **changes)


@lru_cache(maxsize=256)
def row_pitch(width: int, threads_u: int, q: int, r: int, banks: int = 32, warp: int = 32) -> int:
    """The smallest row pitch ``>= width`` (floats) under which one warp's first window load,
    ``(ty r) pitch + tx q`` for its work-items ``(tx, ty)``, hits the fewest banks twice."""
    lanes = np.arange(warp)
    tx, ty = lanes % threads_u, lanes // threads_u
    best, best_degree = width, None
    for p in range(width, width + banks):
        degree = np.bincount(((ty * r) * p + tx * q) % banks, minlength=banks).max()
        if best_degree is None or degree < best_degree:
            best, best_degree = p, degree
        if degree == 1:
            break
    return best


@lru_cache(maxsize=256)
def plane_stride(size: int, width: int, nc: int, lanes: int, banks: int = 32) -> int:
    """The smallest plane stride ``>= size`` (floats) under which one staging store of a warp,
    lane ``l`` writing float ``f = l + lanes k`` of a row of ``width`` pixels of ``nc``
    interleaved channels to plane ``f % nc``, column ``f // nc``, hits the fewest banks twice
    (with a stride that is a multiple of the banks, every plane lands on the same banks: an
    ``nc``-way conflict)."""
    f = np.arange(width * nc)
    best, best_degree = size, None
    for stride in range(size, size + banks):
        addr = (f % nc) * stride + f // nc
        degree = max(np.bincount(addr[k:k + lanes] % banks, minlength=banks).max() for k in range(0, len(f), lanes))
        if best_degree is None or degree < best_degree:
            best, best_degree = stride, degree
        if degree == 1:
            break
    return best


def accumulation_c(qb: int) -> float:
    """The bound's constant for blocks of ``qb`` quads: ``4 qb`` taps per plain-float block."""
    return block_c(QUAD * _checks.number("qb", qb, lo=1, integer=True))


@dataclass(frozen=True)
class TilePack:
    """A tap set packed for the tiled kernels (:func:`pack`).

    Attributes
    ----------
    groups : ndarray (G, 4), int32
        ``(dt, ds_rel, dv0, du0)``: source view offset (``ds_rel = ds + j`` for output view
        ``j`` of the work-group) and the box origin of the group's taps.
    rows : ndarray (G,), int32
        Staged rows of the group: ``tv`` plus its row extent.
    starts : ndarray (G, vb + 1), int32
        Quads of output view ``j`` of group ``g``: ``starts[g, j] .. starts[g, j + 1]``.
    quads : ndarray (Nq,), int32
        ``dv_rel << 16 | du_rel`` per quad.
    weights : ndarray (Nq, 4), float32
        The quad's weights for columns ``du_rel .. du_rel + 3``.
    taps : int
        Taps packed (non-zero weights).
    """

    groups: np.ndarray
    rows: np.ndarray
    starts: np.ndarray
    quads: np.ndarray
    weights: np.ndarray
    taps: int

    @property
    def nquads(self) -> int:
        return int(self.quads.shape[0])

    def plane_offsets(self, pitch: int) -> np.ndarray:
        """(Nq,) int32: each quad as the OpenCL kernel reads it, its offset in a staged plane of
        row pitch ``pitch`` and its width, ``(dv_rel pitch + du_rel) << 2 | (width - 1)``."""
        q = self.quads.astype(np.int64)
        out = (((q >> 16) * pitch + (q & 0xFFFF)) << 2) | (np.maximum(self.widths, 1) - 1)
        return np.ascontiguousarray(out.astype(np.int32))

    @property
    def widths(self) -> np.ndarray:
        """(Nq,) int: each quad's width, the column of its last non-zero weight plus one (the
        kernels apply only that many columns)."""
        nz = self.weights != 0
        return np.where(nz.any(axis=1), QUAD - np.argmax(nz[:, ::-1], axis=1), 0)

    @property
    def fill(self) -> float:
        """Fraction of the multiply-adds the kernels issue (each quad's :attr:`widths`) that
        are real taps (the rest weigh 0)."""
        return self.taps / max(1, int(self.widths.sum()))


def _runs(*keys: np.ndarray) -> np.ndarray:
    """Run index of each element of key arrays that are sorted together (0, 0, 1, 2, 2, ...)."""
    n = len(keys[0])
    new = np.zeros(n, dtype=bool)
    if n:
        new[0] = True
        for k in keys:
            new[1:] |= k[1:] != k[:-1]
    return np.cumsum(new) - 1


def _greedy_quads(row: np.ndarray, du: np.ndarray) -> np.ndarray:
    """The quad of each tap of rows sorted by ``(row, du)``, numbered from 0 in each row: a
    quad starts at the row's first tap not yet covered and covers ``QUAD`` columns from there
    (the fewest quads that cover a row)."""
    quad = np.full(len(du), -1, dtype=np.int64)
    it = 0
    while True:
        open_ = np.flatnonzero(quad < 0)
        if not len(open_):
            return quad
        rows, first = np.unique(row[open_], return_index=True)
        start = np.zeros(int(row[-1]) + 1, dtype=np.int64)
        start[rows] = du[open_[first]]
        covered = open_[du[open_] - start[row[open_]] < QUAD]
        quad[covered] = it
        it += 1


def pack(offsets: np.ndarray, weights: np.ndarray, config: TileConfig) -> TilePack:
    """Pack gather taps ``(dt, ds, dv, du), w`` for the tiled kernels (module docstring).

    Parameters
    ----------
    offsets : ndarray (K, 4), int
    weights : ndarray (K,), float32
    config : TileConfig

    Returns
    -------
    TilePack
    """
    off = np.asarray(offsets, dtype=np.int64).reshape(-1, 4)
    w = np.asarray(weights, dtype=np.float32).reshape(-1)
    if not len(w):
        raise ParameterError("no taps to pack")
    vb, span = config.vb, config.hu - (QUAD - 1)
    # every tap serves output view j of the work-group from source view ds + j
    j = np.repeat(np.arange(vb), len(w))
    dt = np.tile(off[:, 0], vb)
    dsr = np.tile(off[:, 1], vb) + j
    dv, du, ww = np.tile(off[:, 2], vb), np.tile(off[:, 3], vb), np.tile(w, vb)
    # pieces: a source view's taps in bands of hv + 1 rows and span + 1 quad starts
    order = np.lexsort((du, dv, dsr, dt))
    dt, dsr, j, dv, du, ww = (a[order] for a in (dt, dsr, j, dv, du, ww))
    view = _runs(dt, dsr)
    first = np.r_[0, np.flatnonzero(np.diff(view)) + 1]
    vmin = np.minimum.reduceat(dv, first)[view]
    umin = np.minimum.reduceat(du, first)[view]
    band_v = (dv - vmin) // (config.hv + 1)
    band_u = (du - umin) // (span + 1)
    order = np.lexsort((du, dv, j, band_u, band_v, dsr, dt))
    dt, dsr, j, dv, du, ww, band_v, band_u = (a[order] for a in (dt, dsr, j, dv, du, ww, band_v, band_u))
    piece = _runs(dt, dsr, band_v, band_u)
    row = _runs(piece, j, dv)
    quad = _runs(row, _greedy_quads(row, du))
    q_first = np.r_[0, np.flatnonzero(np.diff(quad)) + 1]
    nq = len(q_first)
    q_start = du[q_first]
    qweights = np.zeros((nq, QUAD), dtype=np.float32)
    qweights[quad, du - q_start[quad]] = ww
    q_piece, q_view, q_dv = piece[q_first], j[q_first], dv[q_first]
    # a group holds at most ql quads: a piece with more becomes several groups
    p_first = np.r_[0, np.flatnonzero(np.diff(q_piece)) + 1]
    rank = np.arange(nq) - np.repeat(p_first, np.diff(np.r_[p_first, nq]))
    q_piece = _runs(q_piece, rank // config.ql)
    p_first = np.r_[0, np.flatnonzero(np.diff(q_piece)) + 1]
    dv0 = np.minimum.reduceat(q_dv, p_first)
    du0 = np.minimum.reduceat(q_start, p_first)
    rows = config.tv + np.maximum.reduceat(q_dv, p_first) - dv0
    groups = np.stack([dt[q_first][p_first], dsr[q_first][p_first], dv0, du0], axis=1)
    # quads of (piece g, view j) run from starts[g, j] to starts[g, j + 1]
    key = q_piece * vb + q_view
    starts = np.searchsorted(key, np.arange(len(p_first))[:, None] * vb + np.arange(vb + 1)[None, :])
    quads = ((q_dv - dv0[q_piece]) << 16) | (q_start - du0[q_piece])
    return TilePack(
        groups=np.ascontiguousarray(groups.astype(np.int32)),
        rows=np.ascontiguousarray(rows.astype(np.int32)),
        starts=np.ascontiguousarray(starts.astype(np.int32)),
        quads=np.ascontiguousarray(quads.astype(np.int32)),
        weights=np.ascontiguousarray(qweights),
        taps=int(np.count_nonzero(ww)),
    )


def border_table(offsets: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, tuple[int, int, int, int]]:
    """The prefix table of the per-offset weight sums, for the weight of an unweighted slice.

    With ``W2[a, b] = sum of w_i over the taps at (dv, du) = (dv0 + a, du0 + b)`` (every
    tap given, i.e. those of one output view's in-grid source views), ``T[a, b] = sum of
    W2[:a, :b]`` (float64, rounded once to float32), and for output pixel ``(v, u)`` the
    in-image rows ``a0 = max(0, -v - dv0)``, ``a1 = min(nv, Nv - v - dv0)`` (columns
    likewise):

        B[v, u] = T[a1, b1] - T[a0, b1] - T[a1, b0] + T[a0, b0]   (0 where a1 <= a0 or b1 <= b0)

    Returns
    -------
    table : ndarray (nv + 1, nu + 1), float32
    box : (dv0, du0, nv, nu)
    """
    off = np.asarray(offsets, dtype=np.int64).reshape(-1, 4)
    dv0, du0 = int(off[:, 2].min()), int(off[:, 3].min())
    nv, nu = int(off[:, 2].max()) - dv0 + 1, int(off[:, 3].max()) - du0 + 1
    w2 = np.zeros((nv, nu), dtype=np.float64)
    np.add.at(w2, (off[:, 2] - dv0, off[:, 3] - du0), np.asarray(weights, dtype=np.float64))
    table = np.zeros((nv + 1, nu + 1), dtype=np.float64)
    table[1:, 1:] = w2.cumsum(axis=0).cumsum(axis=1)
    return np.ascontiguousarray(table.astype(np.float32)), (dv0, du0, nv, nu)


def border_weight(table: np.ndarray, box: tuple[int, int, int, int], nv: int, nu: int) -> np.ndarray:
    """:func:`border_table`'s formula evaluated on the host, (Nv, Nu) float32 (the kernels'
    oracle for the table lookup)."""
    dv0, du0, bv, bu = box
    v, u = np.arange(nv), np.arange(nu)
    a0, a1 = np.clip(-v - dv0, 0, bv), np.clip(nv - v - dv0, 0, bv)
    b0, b1 = np.clip(-u - du0, 0, bu), np.clip(nu - u - du0, 0, bu)
    t = table.astype(np.float32)
    out = (t[a1][:, b1] - t[a0][:, b1]) - (t[a1][:, b0] - t[a0][:, b0])
    empty = (a1 <= a0)[:, None] | (b1 <= b0)[None, :]
    out[empty] = 0
    return out


@dataclass(frozen=True, eq=False)
class TiledPlan:
    """Everything a tiled launch needs besides the light field (:func:`plan`).

    Plans are shared (:func:`plan` returns the same object for the same taps, views and
    layout) and hashed by identity, so that a backend can keep its device copies of a plan's
    arrays (:attr:`tables`, :attr:`pack`) between renders; their arrays are read-only.

    Attributes
    ----------
    pack : TilePack
    config : TileConfig
    host_weight : bool
        The weight comes from prefix tables (no weight plane is staged).
    tables : ndarray (T,), float32
        Every set's prefix table, concatenated (one zero when ``host_weight`` is False).
    chunks : list of (sets, boxes, toffs, slots)
        Per chunk of the job: ``sets`` (Z, 2) int32, the first output view ``(t0, s0)`` of
        each work-group row; ``boxes`` (Z, 4) int32, the box ``(dv0, du0, nv, nu)`` of each
        set's prefix table and ``toffs`` (Z,) int32 its offset in ``tables``; ``slots``
        (V,) int64, the output slot ``z vb + j`` of each of the chunk's views, in order.
    """

    pack: TilePack
    config: TileConfig
    host_weight: bool
    tables: np.ndarray
    chunks: tuple


def _view_table(offsets: np.ndarray, weights: np.ndarray, view: tuple[int, int], grid: tuple[int, int]):
    t0, s0 = view
    ok = ((offsets[:, 0] + t0 >= 0) & (offsets[:, 0] + t0 < grid[0])
          & (offsets[:, 1] + s0 >= 0) & (offsets[:, 1] + s0 < grid[1]))
    if not ok.any():
        return np.zeros((1, 1), dtype=np.float32), (0, 0, 0, 0)
    return border_table(offsets[ok], weights[ok])


def plan(offsets: np.ndarray, weights: np.ndarray, chunks, grid: tuple[int, int], config: TileConfig,
         host_weight: bool) -> TiledPlan:
    """Pack taps and lay out the work-group rows of each chunk of output views.

    Parameters
    ----------
    offsets, weights : the job's taps
    chunks : sequence of (lo, hi)
        Linear output view ranges ``t0 Ns + s0``, as :attr:`~gpulf.backends.base.GatherJob.chunks`.
    grid : (Nt, Ns)
    config : TileConfig
    host_weight : bool
        Use prefix tables for the weight (no weight map; only with ``config.vb == 1``).

    Returns
    -------
    TiledPlan
        The same (read-only) object as an earlier call with equal taps, chunks, grid, layout
        and weight mode, while it is among the last 16 made.
    """
    if host_weight and config.vb != 1:
        raise ParameterError("prefix-table weights need one output view per work-group (vb = 1)")
    key = _plan_key(offsets, weights, chunks, grid, config, host_weight)
    with _PLAN_LOCK:
        if key in _PLANS:
            _PLANS.move_to_end(key)
            return _PLANS[key]
    made = _make_plan(offsets, weights, chunks, grid, config, host_weight)
    with _PLAN_LOCK:
        _PLANS[key] = made
        while len(_PLANS) > _PLANS_KEPT:
            _PLANS.popitem(last=False)
    return made


#: Plans kept for reuse (:func:`plan`): planning 40,000 taps took 15 ms on a core of a 2-core
#: AMD EPYC, half the tiled kernel's 29 ms for that 17x17x1024x1024x3 slice on an NVIDIA H200.
_PLANS_KEPT = 16
_PLANS: OrderedDict[bytes, TiledPlan] = OrderedDict()
_PLAN_LOCK = threading.Lock()


def _plan_key(offsets, weights, chunks, grid, config, host_weight) -> bytes:
    """A digest of everything a plan depends on (the taps by content)."""
    h = hashlib.blake2b(digest_size=20)
    for a in (np.ascontiguousarray(offsets), np.ascontiguousarray(weights, dtype=np.float32),
              np.asarray(chunks, dtype=np.int64)):
        h.update(repr((a.shape, a.dtype.str)).encode())
        h.update(memoryview(a).cast("B"))
    h.update(repr((tuple(grid), config, bool(host_weight))).encode())
    return h.digest()


def _make_plan(offsets, weights, chunks, grid, config, host_weight) -> TiledPlan:
    nt, ns = grid
    packed = pack(offsets, weights, config)
    tables, used, out = [], 0, []
    for lo, hi in chunks:
        views = [divmod(i, ns) for i in range(lo, hi)]
        sets, slots, index = [], [], {}
        for t0, s0 in views:
            if (t0, s0) not in index:
                base = (t0, s0 - (s0 % config.vb))
                z = len(sets)
                sets.append(base)
                for j in range(config.vb):
                    index[(t0, base[1] + j)] = z * config.vb + j
            slots.append(index[(t0, s0)])
        boxes = np.zeros((len(sets), 4), dtype=np.int32)
        toffs = np.zeros(len(sets), dtype=np.int32)
        if host_weight:
            for z, v in enumerate(sets):
                table, box = _view_table(offsets, weights, v, grid)
                boxes[z], toffs[z] = box, used
                tables.append(table.ravel())
                used += table.size
        out.append((np.array(sets, dtype=np.int32).reshape(-1, 2), boxes, toffs, np.array(slots, dtype=np.int64)))
    flat = np.ascontiguousarray(np.concatenate(tables) if tables else np.zeros(1), dtype=np.float32)
    for a in (flat, packed.groups, packed.rows, packed.starts, packed.quads, packed.weights,
              *(b for chunk in out for b in chunk)):
        a.flags.writeable = False
    return TiledPlan(packed, config, host_weight, flat, tuple(out))


def in_view_order(out: np.ndarray, wout: np.ndarray | None, slots: np.ndarray):
    """A chunk's finished pixels ``(Z vb, ...)`` in the order of its views (``slots`` of
    :attr:`TiledPlan.chunks`): work-group rows of ``vb`` views may hold views of no chunk."""
    if len(slots) == len(out) and np.all(slots == np.arange(len(slots))):
        return out, wout
    return out[slots], None if wout is None else wout[slots]


def fitting(config: TileConfig, fits) -> TileConfig:
    """``config``, or the first smaller layout for which ``fits(layout)`` holds: the halo
    shrinks first (4 rows, then 4 columns at a time, down to 3 each), then the tile's rows
    (down to ``r``). Raises :class:`~gpulf.errors.ParameterError` when none fits."""
    cfg = config
    while not fits(cfg):
        if cfg.hv > 3:
            cfg = cfg.with_(hv=max(3, cfg.hv - 4))
        elif cfg.hu > 3:
            cfg = cfg.with_(hu=max(3, cfg.hu - 4))
        elif cfg.tv > cfg.r:
            cfg = cfg.with_(tv=max(cfg.r, cfg.tv - cfg.r * max(1, cfg.tv // cfg.r // 2)))
        else:
            raise ParameterError(f"no tile layout from {config} fits the device's local memory: use a smaller tile")
    return cfg


def launch_grid(nv: int, nu: int, config: TileConfig) -> tuple[int, int]:
    """Work-groups along u and v that cover an ``Nv x Nu`` view."""
    return math.ceil(nu / config.tu), math.ceil(nv / config.tv)
