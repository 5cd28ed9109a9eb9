"""Angular boundary treatment: what a filter reads beyond the edge views of the camera grid.

A 4D filter's kernel spans ``2N - 1`` views in ``t`` and ``s`` (:func:`gpulf.fir.kernel_support`),
so every output view reads views that do not exist. What it finds there decides what happens
to the content the passband is meant to keep:

``"zero"``
    Nothing (zero samples of weight 0), normalised by the weight actually read: the linear
    convolution of DESIGN.md. Each output view sums only part of each tap row, and the partial
    sums of a fan-shaped kernel are not a delta: a plane inside the passband comes back
    blurred (36 dB for a plane at slope 0 through a hyperfan of slopes -0.2..0.2).
``"reflect"``
    The grid mirrored about its edges (half-sample symmetric: view ``-1`` is view ``0``,
    ``-2`` is ``1``, ``N`` is ``N - 1``). Exact for content at slope 0; content at slope ``m``
    reappears beyond the edge at ``-m``.
``"slope"``
    The mirrored views shifted so that a plane at the passband's central slope ``mc``
    continues across the edge: beyond the edge, view ``te`` is view ``t' = mirror(te)``
    displaced by ``mc (te - t')`` pixels along ``v`` (``u`` for ``s``), bilinearly, zero
    outside the image. A plane at slope ``m`` reappears at ``2 mc - m``: inside a passband
    symmetric about ``mc`` whenever ``m`` is. For passbands without a slope (hypercone,
    Gaussian) ``mc = 0``, i.e. ``"reflect"``.

The circular alternative (the toolbox's ``LFFilt4DFFT``, :func:`gpulf.reference.filter_fft`
without ``linear``) mixes each edge view with the opposite edge; it is not offered here.
``bench/boundary.py`` measures the treatments against each other: ``"slope"`` is the most
accurate, ``"zero"`` (:data:`DEFAULT`) the cheapest by far for the FFT methods.

Every treatment is a linear map ``E`` from the grid to the extended grid (each extended sample
a combination of at most four samples of one view, with non-negative coefficients), applied
to the weighted samples ``W x`` and to the weight ``W`` alike, so normalised filtering stays
normalised. The FFT methods filter ``E`` of the light field (:func:`extend`, then
:func:`crop`); the spatial kernels keep the light field and fold each output view's taps onto
in-grid views instead (:func:`fold`): ``sum_i w_i (E x)[p_i]`` regrouped by the in-grid
sample it reads, so the kernels need no change and both give the same numbers.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import _checks, fir, reference
from .errors import ParameterError, ParameterTypeError
from .fir import Taps

__all__ = [
    "MODES", "DEFAULT", "Boundary", "resolve", "pad_for", "extend", "extend_input", "extended_shape", "crop",
    "filter_reference", "fold", "fold_view", "self_weights",
]

#: The treatments, see the module docstring.
MODES = ("zero", "reflect", "slope")
#: The default of :func:`gpulf.filter` (and of ``boundary=None`` anywhere): zero padding,
#: the plain gather sum of the taps in every method. ``"slope"`` passes in-passband content
#: intact and denoises best (bench/boundary.py), but its extended grid costs the FFT methods
#: 8x to 12x the time and puts a 17x17x1024x1024x3 memmap out of reach of a 400 MB limit
#: (docs/boundary.md): it is asked for, not assumed.
DEFAULT = "zero"


@dataclass(frozen=True)
class Boundary:
    """A resolved angular boundary treatment.

    Attributes
    ----------
    mode : {"zero", "reflect", "slope"}
    slope : float
        Pixels per view step the mirrored views are displaced by (``"slope"`` only; 0 otherwise).
    """

    mode: str
    slope: float = 0.0

    @property
    def extends(self) -> bool:
        """Whether the filter reads anything beyond the grid (every mode but ``"zero"``)."""
        return self.mode != "zero"

    def to_dict(self) -> dict:
        return {"mode": self.mode, "slope": self.slope}


def resolve(boundary, passband=None) -> Boundary:
    """The treatment for ``boundary`` (a mode name, a :class:`Boundary` or None for
    :data:`DEFAULT`) and a passband.

    ``"slope"`` takes the passband's central slope: the mean of
    :attr:`gpulf.design.Passband.slopes`; for :class:`~gpulf.fir.Taps`, of the passband their
    ``meta`` records (:func:`gpulf.fir.design` keeps it); 0 for a passband without slopes.
    """
    if isinstance(boundary, Boundary):
        return boundary
    mode = _checks.choice("boundary", DEFAULT if boundary is None else boundary, MODES)
    if mode != "slope":
        return Boundary(mode)
    if isinstance(passband, Taps):
        desc = passband.meta.get("passband") or {}
        lo, hi = desc.get("slope", desc.get("slope1")), desc.get("slope", desc.get("slope2"))
        slopes = None if lo is None or hi is None else (lo, hi)
    else:
        slopes = getattr(passband, "slopes", None)
    mc = 0.0 if slopes is None else (float(slopes[0]) + float(slopes[1])) / 2.0
    return Boundary(mode, mc)


def pad_for(support: Sequence[int], grid: Sequence[int], boundary: Boundary) -> tuple[int, int, int, int]:
    """Samples :func:`extend` adds on each side, ``(pt, ps, mv, mu)``.

    ``pt, ps``: views, the kernel's half support, at most ``N - 1`` (no output view reads
    farther; 0 for ``"zero"``). ``mv, mu``: pixels, the largest displacement of a mirrored
    view (``"slope"``: ``ceil(|mc| (2 p - 1))``), so that an extended view keeps the scene
    points its displacement brings in from inside the source view, as the folded taps of
    the spatial kernels read them; at most the kernel's half support in v, u (no output
    pixel reads farther).
    """
    K = _checks.shape("support", support, 4)
    nt, ns = _checks.shape("grid", grid, 2)
    if not boundary.extends:
        return (0, 0, 0, 0)
    pt, ps = min(K[0] // 2, nt - 1), min(K[1] // 2, ns - 1)

    def margin(p: int, k: int) -> int:
        if boundary.mode != "slope" or not p:
            return 0
        return min(k // 2, int(math.ceil(abs(boundary.slope) * (2 * p - 1) - 1e-9)))

    return pt, ps, margin(pt, K[2]), margin(ps, K[3])


def _mirror(te: np.ndarray, n: int) -> np.ndarray:
    """Half-sample symmetric index: ``-1 -> 0``, ``n -> n - 1`` (valid for ``-n <= te < 2n``)."""
    return np.where(te < 0, -1 - te, np.where(te >= n, 2 * n - 1 - te, te))


def _axis_terms(te: np.ndarray, n: int, b: Boundary) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where extended angular indices ``te`` read: ``(source, shift, coefficient)``, each
    ``te.shape + (2,)``. ``E x (te, v) = sum_j c_j x(source_j, v + shift_j)`` along the
    paired spatial axis; a coefficient 0 marks an unused term. Indices farther than ``n - 1``
    views beyond the grid (which no extension reaches, :func:`pad_for`) read nothing."""
    te = np.asarray(te, dtype=np.int64)
    reach = (te >= -(n - 1)) & (te <= 2 * n - 2)
    src = _mirror(np.clip(te, -(n - 1), 2 * n - 2), n)
    disp = b.slope * (te - src) if b.mode == "slope" else np.zeros(te.shape)
    # E x(te, v) = x(src, v - disp): bilinear between shifts floor(-disp) and floor(-disp) + 1
    k0 = np.floor(-disp)
    frac = -disp - k0
    shift = np.stack([k0, k0 + 1], axis=-1).astype(np.int64)
    coef = np.stack([1.0 - frac, frac], axis=-1) * reach[..., None]
    return np.stack([src, src], axis=-1), shift, coef


def _place(dst: np.ndarray, src: np.ndarray, c: float, kv: int, ku: int) -> None:
    """``dst[v, u] += c * src[v + kv, u + ku]`` where ``v + kv``, ``u + ku`` are in range
    (``dst`` and ``src`` of one shape, leading axes v, u)."""
    nv, nu = dst.shape[:2]
    v0, v1, u0, u1 = max(0, -kv), min(nv, nv - kv), max(0, -ku), min(nu, nu - ku)
    if v1 > v0 and u1 > u0:
        part = src[v0 + kv:v1 + kv, u0 + ku:u1 + ku]
        dst[v0:v1, u0:u1] += part if c == 1 else src.dtype.type(c) * part


def extend(lf: np.ndarray, weight: np.ndarray | None, pad: Sequence[int], boundary: Boundary, *,
           out: np.ndarray | None = None, wout: np.ndarray | None = None):
    """The light field and weight on the extended grid, for the FFT methods.

    Parameters
    ----------
    lf : ndarray (Nt, Ns, Nv, Nu, C), float (a memmap is read one view at a time)
        Samples (non-finite ones already given weight 0 and set to 0,
        :func:`gpulf.reference.prepare`).
    weight : ndarray (Nt, Ns, Nv, Nu) or None
        Per-sample weight (None: all 1).
    pad : (pt, ps, mv, mu)
        Views and pixels added on each side (:func:`pad_for`).
    boundary : Boundary
    out, wout : ndarray, optional
        Arrays of the extended shape to fill (e.g. memmaps: the extension is built one view
        at a time); default new in-RAM arrays.

    Returns
    -------
    x : ndarray (Nt + 2 pt, Ns + 2 ps, Nv + 2 mv, Nu + 2 mu, C), the input's dtype
        ``E(W x) / E(W)`` where ``E(W) > 0``, else 0 (the spatial margin of in-grid views is
        empty, weight 0).
    w : ndarray, the extended shape without C
        ``E(W)``.

    Filtering ``(x, w)`` normalised and cropping (:func:`crop`) is the treatment's filter.
    """
    if not isinstance(boundary, Boundary):
        raise ParameterTypeError(f"boundary must be a gpulf.boundary.Boundary, got {type(boundary).__name__}")
    pt, ps, mv, mu = (int(p) for p in pad)
    nt, ns, nv, nu, nc = lf.shape
    for name, n, p in (("t", nt, pt), ("s", ns, ps)):
        if not 0 <= p <= max(n - 1, 0):
            raise ParameterError(f"pad in {name} must be in [0, {n - 1}] (a mirror of {n} views), got {p}")
    shape = extended_shape(lf.shape, pad)
    if out is None:
        out, wout = _allocate(shape, lf.dtype, boundary)

    def view(t: int, s: int):
        return lf[t, s], None if weight is None else weight[t, s]

    return _extend_views(view, lf.shape, lf.dtype, (pt, ps, mv, mu), boundary, out, wout)


def _extend_views(view, shape5: Sequence[int], dtype, pad: Sequence[int], boundary: Boundary, out: np.ndarray,
                  wout: np.ndarray):
    """Fill ``out``/``wout`` with :func:`extend` one extended view at a time; ``view(t, s)``
    gives a prepared source view and its weight (or None)."""
    pt, ps, mv, mu = pad
    nt, ns, nv, nu, nc = shape5
    shape = extended_shape(shape5, pad)
    rows = _axis_terms(np.arange(-pt, nt + pt), nt, boundary)
    cols = _axis_terms(np.arange(-ps, ns + ps), ns, boundary)
    dt = np.dtype(dtype).type
    acc = np.empty(shape[2:], dtype)
    wacc = np.empty(shape[2:4], dtype)
    sx = np.zeros(shape[2:], dtype)  # one source view (weighted) and its weight, with margins
    sw = np.zeros(shape[2:4], dtype)
    for i in range(shape[0]):
        for j in range(shape[1]):
            acc[...] = 0
            wacc[...] = 0
            for a in range(2):
                for b in range(2):
                    c = rows[2][i, a] * cols[2][j, b]
                    if c == 0:
                        continue
                    x, w = view(int(rows[0][i, a]), int(cols[0][j, b]))
                    x = np.asarray(x, dtype=dtype)
                    sx[mv:mv + nv, mu:mu + nu] = x if w is None else x * np.asarray(w, dtype=dtype)[..., None]
                    sw[mv:mv + nv, mu:mu + nu] = dt(1) if w is None else w
                    kv, ku = int(rows[1][i, a]), int(cols[1][j, b])
                    _place(acc, sx, c, kv, ku)
                    _place(wacc, sw, c, kv, ku)
            ok = wacc > 0
            acc /= np.where(ok, wacc, dt(1))[..., None]
            acc[~ok] = 0
            np.minimum(wacc, dt(1), out=wacc)  # coefficients summing to 1 may round a weight past it
            out[i, j] = acc
            wout[i, j] = wacc
    return out, wout


def extended_shape(shape: Sequence[int], pad: Sequence[int]) -> tuple[int, ...]:
    """The shape :func:`extend` returns for a light field of ``shape`` (4 or 5 entries)."""
    pt, ps, mv, mu = (int(p) for p in pad)
    ext = (shape[0] + 2 * pt, shape[1] + 2 * ps, shape[2] + 2 * mv, shape[3] + 2 * mu)
    return ext + tuple(shape[4:])


def _allocate(shape: Sequence[int], dtype, boundary: Boundary, directory: str | os.PathLike | None = None):
    """Empty extended arrays ``(x, w)``: in RAM (refused, before any work, where they do
    not fit), or ``x.npy`` and ``w.npy`` memmaps in ``directory``."""
    if directory is not None:
        d = Path(directory)
        return (np.lib.format.open_memmap(d / "x.npy", mode="w+", dtype=dtype, shape=tuple(shape)),
                np.lib.format.open_memmap(d / "w.npy", mode="w+", dtype=dtype, shape=tuple(shape[:4])))
    _checks.fits_in_memory(
        f"the light field extended to {tuple(shape[:4])} ({boundary.mode} boundary)",
        float(math.prod(shape[:4]) * (shape[4] + 1) * np.dtype(dtype).itemsize),
        "use boundary='zero' (no extension) or the spatial method (it folds taps instead)",
    )
    return np.empty(shape, dtype), np.empty(shape[:4], dtype)


def extend_input(lf, weight, pad: Sequence[int], boundary: Boundary, precision: str = "single",
                 directory: str | os.PathLike | None = None):
    """:func:`extend` of an unprepared light field (array, memmap, 4D or 5D) and weight, in
    the arithmetic of ``precision``: the FFT methods' input for the treatment. Non-finite
    samples get weight 0 (:func:`gpulf.reference.prepare`), one source view at a time, so
    nothing but the extension is held whole.

    ``directory``: write the extension to ``x.npy`` and ``w.npy`` memmaps there (bounded
    memory, for inputs or outputs that do not live in RAM); default in-RAM arrays. Returns
    ``(x, w)``, 5D.
    """
    dtype = np.float64 if _checks.choice("precision", precision, ("single", "double")) == "double" else np.float32
    src = lf if isinstance(lf, np.ndarray) else np.asarray(lf)
    src = src[..., None] if src.ndim == 4 else src
    if weight is not None and not isinstance(weight, np.ndarray):
        weight = np.asarray(weight)
    shape = extended_shape(src.shape, pad)
    out, wout = _allocate(shape, dtype, boundary, directory)

    def view(t: int, s: int):
        w = None if weight is None else np.asarray(weight[t, s])[None, None]
        x, wp, _ = reference.prepare(np.asarray(src[t, s])[None, None], w, dtype=dtype)
        return x[0, 0], None if wp is None else wp[0, 0]

    return _extend_views(view, src.shape, dtype, pad, boundary, out, wout)


def filter_reference(lf, passband, weight=None, *, boundary=None, support: Sequence[int] | None = None,
                     precision: str = "single", return_weight: bool = False, **options):
    """The filter :func:`gpulf.filter` applies, computed the plain way: the light field
    extended by the treatment (:func:`extend_input`), filtered by
    ``reference.filter_fft(..., linear=True)`` with the passband designed at the kernel
    support ``K`` (default :func:`gpulf.fir.kernel_support`), cropped. The oracle of the
    methods. ``options``: those of :func:`gpulf.reference.filter_fft` (``normalize``,
    ``clamp``, ``min_weight``). Returns ``out`` (the input's shape) and, with
    ``return_weight``, the filtered weight."""
    arr = np.asarray(lf)
    was_4d = arr.ndim == 4
    K = fir.kernel_support(passband, arr.shape[:2]) if support is None else _checks.shape("support", support, 4)
    b = resolve(boundary, passband)
    pad = pad_for(K, arr.shape[:2], b)
    x, w = extend_input(arr, weight, pad, b, precision)
    out, wout = reference.filter_fft(x, passband(tuple(K)), w, linear=True, precision=precision, return_weight=True,
                                     **options)
    out = np.ascontiguousarray(crop(out, pad))
    out = out[..., 0] if was_4d else out
    return (out, None if wout is None else np.ascontiguousarray(crop(wout, pad))) if return_weight else out


def crop(a: np.ndarray, pad: Sequence[int]) -> np.ndarray:
    """The original samples of an extended array (:func:`extend`'s layout), a view."""
    pt, ps, mv, mu = (int(p) for p in pad)
    return a[pt:a.shape[0] - pt, ps:a.shape[1] - ps, mv:a.shape[2] - mv, mu:a.shape[3] - mu]


def _fold_arrays(offsets: np.ndarray, weights: np.ndarray, view: tuple[int, int], grid: tuple[int, int],
                 b: Boundary) -> tuple[np.ndarray, np.ndarray]:
    """Folded (offsets, weights) of one output view; weights float64, duplicates merged."""
    t0, s0 = view
    nt, ns = grid
    off = offsets.astype(np.int64)
    st, kt, ct = _axis_terms(t0 + off[:, 0], nt, b)
    ss, ks, cs = _axis_terms(s0 + off[:, 1], ns, b)
    parts_o, parts_w = [], []
    for i in range(2):
        for j in range(2):
            c = ct[:, i] * cs[:, j]
            use = c != 0
            if not use.any():
                continue
            o = np.stack([st[use, i] - t0, ss[use, j] - s0, off[use, 2] + kt[use, i], off[use, 3] + ks[use, j]], axis=1)
            parts_o.append(o)
            parts_w.append(weights[use].astype(np.float64) * c[use])
    o = np.concatenate(parts_o)
    w = np.concatenate(parts_w)
    # merge taps that land on one sample: a key per offset row (offsets are bounded)
    lo = o.min(axis=0)
    span = o.max(axis=0) - lo + 1
    key = np.ravel_multi_index(tuple((o - lo).T), tuple(int(x) for x in span))
    uniq, inv = np.unique(key, return_inverse=True)
    merged = np.bincount(inv.ravel(), weights=w, minlength=uniq.size)
    offs = np.stack(np.unravel_index(uniq, tuple(int(x) for x in span)), axis=1) + lo
    return offs, merged


def fold(taps: Taps, view: Sequence[int], grid: Sequence[int], boundary: Boundary) -> Taps:
    """One output view's taps, folded onto in-grid views: the spatial kernels' form of the
    treatment.

    A tap ``w`` at ``(dt, ds, dv, du)`` of output view ``(t0, s0)`` reads the extended sample
    ``(t0 + dt, s0 + ds, v + dv, u + du)``; off the grid that sample is
    ``sum_j c_j x(t', s', v + dv + kv_j, u + du + ku_j)`` (:func:`extend`'s map), so the tap
    becomes taps ``c_j w`` at ``(t' - t0, s' - s0, dv + kv_j, du + ku_j)``; taps landing on one
    sample are merged. In-grid taps are unchanged; ``"zero"`` returns ``taps`` as they are
    (the kernels skip off-grid taps).

    Parameters
    ----------
    taps : gpulf.fir.Taps
        Taps whose angular offsets stay within the mirror's reach (``|dt| < 2 Nt`` ...; the
        kernel's own support, ``2 N - 1``, always does).
    view : (t0, s0)
        The output view.
    grid : (Nt, Ns)
    boundary : Boundary

    Returns
    -------
    Taps
        Every offset lands on the grid for this view; float32 weights (merged in float64).
    """
    if not isinstance(taps, Taps):
        raise ParameterTypeError(f"taps must be gpulf.fir.Taps, got {type(taps).__name__}")
    if not isinstance(boundary, Boundary):
        raise ParameterTypeError(f"boundary must be a gpulf.boundary.Boundary, got {type(boundary).__name__}")
    nt, ns = _checks.shape("grid", grid, 2)
    t0, s0 = _checks.view_index("view", view, (nt, ns))
    if not boundary.extends:
        return taps
    offs, w = _fold_arrays(taps.offsets, taps.weights, (t0, s0), (nt, ns), boundary)
    keep = w != 0
    return Taps(offs[keep], w[keep], {**taps.meta, "boundary": boundary.to_dict(), "view": [t0, s0]})


def fold_view(taps: Taps, shape: Sequence[int], view: Sequence[int] | None, boundary) -> Taps:
    """:func:`fold` for a light field of ``shape`` (5D or 4D) and an output ``view``
    (default: the centre view), ``boundary`` resolved by :func:`resolve` from the taps."""
    nt, ns = int(shape[0]), int(shape[1])
    view = ((nt - 1) // 2, (ns - 1) // 2) if view is None else view
    return fold(taps, view, (nt, ns), resolve(boundary, taps))


def self_weights(taps: Taps, grid: Sequence[int], boundary: Boundary) -> np.ndarray:
    """Weight with which each output view's folded taps read the output sample itself
    (offset 0), ``(Nt, Ns)`` float64: the diagonal of the filter before normalisation, which
    SURE's trace needs (:mod:`gpulf.tune`). The same for every pixel of a view: a tap at
    offset 0 is never out of bounds.

    A tap folds onto offset 0 of view ``(t0, s0)`` only from the (at most three) angular
    offsets whose mirror is ``t0`` (``0``, ``-1 - 2 t0``, ``2 Nt - 1 - 2 t0``; likewise in
    ``s``) and the spatial offsets that cancel the displacement's bilinear shifts, so each
    view sums a few kernel values instead of folding every tap.
    """
    if not isinstance(taps, Taps):
        raise ParameterTypeError(f"taps must be gpulf.fir.Taps, got {type(taps).__name__}")
    nt, ns = _checks.shape("grid", grid, 2)
    g, origin = taps.to_dense()
    out = np.zeros((nt, ns))

    def sources(t0: int, n: int) -> list[tuple[int, int, float]]:
        """(angular offset, spatial offset, coefficient) of every term landing on ``t0``."""
        dts = np.array(sorted({0, -1 - 2 * t0, 2 * n - 1 - 2 * t0} if boundary.extends else {0}))
        src, shift, coef = _axis_terms(t0 + dts, n, boundary)
        return [(int(d), -int(shift[i, j]), float(coef[i, j]))
                for i, d in enumerate(dts) for j in range(2) if src[i, j] == t0 and coef[i, j] != 0]

    def at(d: tuple[int, int, int, int]) -> float:
        idx = tuple(o + x for o, x in zip(origin, d))
        return float(g[idx]) if all(0 <= i < n for i, n in zip(idx, g.shape)) else 0.0

    rows = [sources(t0, nt) for t0 in range(nt)]
    cols = [sources(s0, ns) for s0 in range(ns)]
    for t0 in range(nt):
        for s0 in range(ns):
            out[t0, s0] = sum(ct * cs * at((dt, ds, dv, du)) for dt, dv, ct in rows[t0] for ds, du, cs in cols[s0])
    return out
