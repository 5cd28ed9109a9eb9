"""Spatial-domain FIR design (paper Section 5.4): sparse taps from a designed passband.

A passband ``H`` designed at a padded size ``P`` has the centred impulse response
``h = fftshift(real(ifftn(H)))``; the filter ``y = h * x`` is, in *gather* form,

    out[t0, s0, v, u] = sum_i w_i lf[t0 + dt_i, s0 + ds_i, v + dv_i, u + du_i]

with offsets ``d_i = -k`` and weights ``w_i = h[k]`` (docs/design.md). :func:`design`
crops ``h`` to a support and returns :class:`Taps`; :meth:`Taps.keep` keeps the largest
magnitudes (the paper finds < 5 % suffices).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from . import _checks
from ._atomic import atomic_path
from .errors import FormatError, GpulfError, InputFileNotFoundError, ParameterError, ParameterTypeError
from .reference import impulse_response

__all__ = ["Taps", "design", "kernel_support", "design_kernel", "design_key", "reused_kernel", "forget_designs",
           "FORMAT_VERSION"]

#: Version of the ``.npz`` tap file layout written by :meth:`Taps.save`.
FORMAT_VERSION = 1

#: Fraction of the kernel's L1 mass a default support may leave out.
SUPPORT_TOL = 1e-6
#: Fraction of the impulse response's energy allowed on the outer shell of the padded domain
#: before the padding counts as too small (the response would wrap around). Energy, not L1
#: mass: the hyperfan's response decays slowly (its L1 edge fraction falls only as 1/P, so
#: an L1 test grew the pad until memory ran out), while the energy fraction, which bounds
#: the response error by Parseval, falls as 1/P^2 (hyperfan: 2e-3 at P = 32, 5e-4 at 64).
EDGE_TOL = 1e-3
_MAX_PAD = 2048
#: Largest v/u size at which :func:`kernel_support` designs the passband by default.
MAX_SUPPORT_PAD = 128
_FIRST_PAD = 64


class Taps:
    """A sparse 4D FIR filter in gather form.

    Parameters
    ----------
    offsets : array_like of int, shape (K, 4)
        ``(dt, ds, dv, du)`` per tap.
    weights : array_like of float, shape (K,)
        Weight per tap (stored as float32).
    meta : dict, optional
        Free-form description (passband, padding), kept by :meth:`save`.

    Taps are stored sorted by ``(dt, ds, dv, du)`` so that consecutive taps read nearby
    memory. Duplicate offsets are refused.
    """

    __slots__ = ("offsets", "weights", "meta")

    def __init__(self, offsets, weights, meta: dict | None = None):
        off = np.asarray(offsets)
        w = np.asarray(weights)
        if off.ndim != 2 or off.shape[1] != 4:
            raise ParameterError(f"offsets must have shape (K, 4), got {off.shape}")
        if off.dtype.kind not in "iu":
            if off.dtype.kind == "f" and np.all(off == np.round(off)):
                off = off.astype(np.int64)
            else:
                raise ParameterTypeError(f"offsets must be integers, got dtype {off.dtype}")
        if w.shape != (off.shape[0],):
            raise ParameterError(f"weights must have shape ({off.shape[0]},), got {w.shape}")
        if off.shape[0] == 0:
            raise ParameterError("Taps needs at least one tap")
        if w.dtype.kind not in "iuf":
            raise ParameterTypeError(f"weights must be real numbers, got dtype {w.dtype}")
        if not np.all(np.isfinite(w)):
            raise ParameterError("weights must be finite")
        lim = np.iinfo(np.int32).max
        if np.abs(off.astype(np.int64)).max() > lim:
            raise ParameterError("offsets must fit in int32")
        off = off.astype(np.int32)
        order = np.lexsort(off.T[::-1])
        off = off[order]
        if off.shape[0] > 1 and np.any(np.all(off[1:] == off[:-1], axis=1)):
            raise ParameterError("offsets contain duplicates")
        self.offsets = np.ascontiguousarray(off)
        self.weights = np.ascontiguousarray(w[order].astype(np.float32))
        self.meta = dict(meta or {})

    def __len__(self) -> int:
        return int(self.weights.shape[0])

    def __repr__(self) -> str:
        lo, hi = self.bounds
        return f"Taps(K={len(self)}, offsets {tuple(lo)}..{tuple(hi)}, sum={float(self.weights.sum(dtype=np.float64)):.6g})"

    @property
    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Smallest and largest offset per dimension, each shape (4,)."""
        return self.offsets.min(axis=0), self.offsets.max(axis=0)

    @property
    def support(self) -> tuple[int, int, int, int]:
        """Extent ``(Kt, Ks, Kv, Ku)`` of the box holding every tap."""
        lo, hi = self.bounds
        return tuple(int(x) for x in hi - lo + 1)

    @property
    def halo(self) -> tuple[int, int, int, int]:
        """Largest ``|offset|`` per dimension: how far an output sample reads."""
        return tuple(int(x) for x in np.abs(self.offsets).max(axis=0))

    def keep(self, fraction: float | None = None, count: int | None = None) -> Taps:
        """The largest-magnitude taps, as new :class:`Taps`.

        Give exactly one of ``fraction`` (in (0, 1]; at least one tap is kept) or ``count``
        (>= 1; capped at ``len(self)``). Ties keep the earlier tap in storage order.
        """
        if (fraction is None) == (count is None):
            raise ParameterTypeError("keep() needs exactly one of fraction= or count=")
        n = len(self)
        if fraction is not None:
            f = _checks.number("fraction", fraction, lo=0, lo_open=True, hi=1)
            k = max(1, int(math.ceil(f * n - 1e-9)))
        else:
            k = min(n, _checks.number("count", count, lo=1, integer=True))
        idx = np.argsort(-np.abs(self.weights), kind="stable")[:k]
        meta = {**self.meta, "kept": k, "of": self.meta.get("of", n)}
        return Taps(self.offsets[idx], self.weights[idx], meta)

    def to_dense(self, dtype=np.float64) -> tuple[np.ndarray, tuple[int, int, int, int]]:
        """Dense gather array ``g`` and the index of offset 0: ``g[d + origin] = w``.

        The box spans every tap and offset 0 (so ``origin`` is always an index of ``g``, as
        :func:`gpulf.reference.convolve_fft` needs, even when no tap sits at offset 0).
        """
        lo, hi = self.bounds
        lo, hi = np.minimum(lo, 0), np.maximum(hi, 0)
        g = np.zeros(tuple(int(x) for x in hi - lo + 1), dtype=dtype)
        g[tuple((self.offsets - lo).T)] = self.weights
        return g, tuple(int(-x) for x in lo)

    def to_kernel(self, dtype=np.float64) -> tuple[np.ndarray, tuple[int, int, int, int]]:
        """Convolution kernel ``h`` (``h[k] = w`` at ``k = -d``) and the index of ``k = 0``,
        as :func:`gpulf.reference.convolve_fft` takes them."""
        g, origin = self.to_dense(dtype)
        flipped = g[::-1, ::-1, ::-1, ::-1]
        return np.ascontiguousarray(flipped), tuple(s - 1 - o for s, o in zip(g.shape, origin))

    @classmethod
    def from_kernel(cls, kernel: np.ndarray, origin, meta: dict | None = None) -> Taps:
        """Gather taps of a convolution kernel (the inverse of :meth:`to_kernel`): every
        non-zero ``kernel[k + origin]`` becomes a tap at offset ``-k``."""
        k = np.asarray(kernel)
        if k.ndim != 4:
            raise ParameterError(f"kernel must be 4D, got shape {k.shape}")
        idx = np.nonzero(k)
        if not idx[0].size:
            raise ParameterError("the kernel is all zeros: no taps")
        offs = np.stack(idx, axis=1) - np.asarray(origin, dtype=np.int64)
        return cls(-offs, k[idx], {**(meta or {}), "of": int(idx[0].size)})

    def save(self, path: str | os.PathLike) -> None:
        """Write a plain ``.npz``: ``offsets`` int32 (K, 4), ``weights`` float32 (K,),
        ``meta`` a JSON string; readable by any C/OpenCL host program with an npz reader.
        Written atomically (temporary file, then rename)."""
        meta = json.dumps({"format_version": FORMAT_VERSION, **self.meta}, default=str)
        with atomic_path(path, suffix=".npz") as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, offsets=self.offsets, weights=self.weights, meta=np.array(meta))

    @classmethod
    def load(cls, path: str | os.PathLike) -> Taps:
        """Read taps written by :meth:`save`."""
        from .io.npz import _DAMAGED  # what a damaged .npz raises

        p = os.fspath(path)
        if not os.path.exists(p):
            raise InputFileNotFoundError(f"tap file not found: {p}")
        try:
            with np.load(p, allow_pickle=False) as d:
                off, w = d["offsets"], d["weights"]
                meta = json.loads(str(d["meta"])) if "meta" in d.files else {}
        except (*_DAMAGED, MemoryError) as exc:
            raise FormatError(f"{p} is not a gpulf tap file: {type(exc).__name__}: {exc}") from None
        if not isinstance(meta, dict):
            raise FormatError(f"{p} is not a gpulf tap file: its meta is not a JSON object")
        try:
            return cls(off, w, meta)
        except GpulfError as exc:
            raise FormatError(f"{p} is not a gpulf tap file: {exc}") from None


def _pad_shape(pad, views) -> tuple[int, int, int, int]:
    if isinstance(pad, (int, np.integer)) and not isinstance(pad, bool):
        p = [int(pad)] * 4
    else:
        p = list(_checks.shape("pad", pad, 4))
    for i, x in enumerate(p):
        _checks.number(f"pad[{i}]", x, lo=1, hi=_MAX_PAD, integer=True)
    if views is not None:
        nt, ns = views
        p[0] = max(p[0], 2 * nt - 1)
        p[1] = max(p[1], 2 * ns - 1)
    return tuple(p)


def _edge_mass(h: np.ndarray, axis: int) -> float:
    """Energy fraction in the outermost two slices along ``axis`` (ends of the padded domain)."""
    a = np.square(np.moveaxis(h, axis, 0))
    n = a.shape[0]
    if n < 5:
        return 1.0  # every slice is one of the outermost two: nothing shows the response fits
    edge = a[:2].sum() + a[-2:].sum()
    return float(edge / max(a.sum(), 1e-300))


def _centred_support(h: np.ndarray, axis: int, tol: float) -> int:
    """Smallest odd width, centred on offset 0, leaving out at most ``tol`` of the L1 mass."""
    a = np.abs(np.moveaxis(h, axis, 0)).reshape(h.shape[axis], -1).sum(axis=1)
    n = a.size
    c = n // 2
    total = a.sum()
    if total <= 0:
        return 1
    rmax = min(c, n - 1 - c)
    inside = a[c]
    for r in range(rmax + 1):
        if r:
            inside += a[c - r] + a[c + r]
        if total - inside <= tol * total:
            return 2 * r + 1
    return 2 * rmax + 1


def design_key(builder: Any) -> str | None:
    """A key that names a passband by its parameters (a :class:`gpulf.design.Passband` or
    anything with ``to_dict``), for caches of what its design costs; None for a plain callable,
    whose output the key could not vouch for."""
    to_dict = getattr(builder, "to_dict", None)
    return repr(sorted(to_dict().items())) if callable(to_dict) else None


#: kernel_support's results by (design_key, views, max_pad, tol): each costs a 4D design
_SUPPORTS: dict = {}


def kernel_support(
    builder: Callable[[tuple[int, int, int, int]], np.ndarray],
    views: Sequence[int],
    *,
    max_pad: int = MAX_SUPPORT_PAD,
    tol: float = SUPPORT_TOL,
) -> tuple[int, int, int, int]:
    """Default kernel support ``K`` of a passband on a ``(Nt, Ns)`` camera grid.

    ``t, s``: ``2 N - 1`` (every output view sees every camera; more taps only ever meet
    zero padding). ``v, u``: design at ``(2Nt-1, 2Ns-1, 64, 64)``, double v/u (up to
    ``max_pad``) while more than :data:`EDGE_TOL` of the impulse response's energy lies at
    the edge of the design domain, then take the smallest odd centred width leaving out at
    most ``tol`` of its L1 mass. A support of ``max_pad - 1`` is the cap's choice; pass an
    explicit support for another.

    Returns
    -------
    (Kt, Ks, Kv, Ku) : odd ints
    """
    if not callable(builder):
        raise ParameterTypeError(f"builder must be a callable shape -> H, got {type(builder).__name__}")
    nt, ns = _checks.shape("views", views, 2)
    max_pad = _checks.number("max_pad", max_pad, lo=3, hi=_MAX_PAD, integer=True)
    tol = _checks.number("tol", tol, lo=0, hi=0.5)
    key = design_key(builder)
    key = None if key is None else (key, nt, ns, max_pad, tol)
    if key not in _SUPPORTS:
        support = _support(builder, nt, ns, max_pad, tol)
        if key is None:
            return support
        if len(_SUPPORTS) >= 64:
            _SUPPORTS.pop(next(iter(_SUPPORTS)))
        _SUPPORTS[key] = support
    return _SUPPORTS[key]


def _support(builder, nt: int, ns: int, max_pad: int, tol: float) -> tuple[int, int, int, int]:
    kt, ks = 2 * nt - 1, 2 * ns - 1
    pad = [min(_FIRST_PAD, max_pad)] * 2
    while True:
        h = impulse_response(_build(builder, (kt, ks, *pad)))
        bad = [i for i, ax in enumerate((2, 3)) if _edge_mass(h, ax) > EDGE_TOL and 2 * pad[i] <= max_pad]
        if not bad:
            break
        for i in bad:
            pad[i] *= 2
    return (kt, ks, _centred_support(h, 2, tol), _centred_support(h, 3, tol))


def _build(builder, shape) -> np.ndarray:
    # H (float32), its float64 copy, the complex128 inverse transform, the real impulse response
    _checks.fits_in_memory(
        f"designing the kernel at {tuple(shape)}", 36.0 * math.prod(shape),
        "give an explicit (smaller) support, or fewer views",
    )
    H = np.asarray(builder(tuple(shape)))
    if H.shape != tuple(shape):
        raise ParameterError(f"builder returned shape {H.shape} for requested shape {tuple(shape)}")
    return H


def design_kernel(builder, support: Sequence[int], dtype=np.float32) -> tuple[np.ndarray, tuple[int, ...]]:
    """The filter's kernel: ``impulse_response(builder(K))`` and the index of offset 0 (``K // 2``).

    This is the kernel that ``reference.filter_fft(lf, builder(K), linear=True)``,
    :func:`gpulf.hybrid.filter` and :func:`gpulf.filter` convolve with.
    """
    K = _checks.shape("support", support, 4)
    return impulse_response(_build(builder, K), dtype=dtype), tuple(k // 2 for k in K)


#: reused_kernel's float64 kernels by (design_key, support), the last few
_KERNELS: dict = {}


def reused_kernel(builder, support: Sequence[int]) -> tuple[np.ndarray, tuple[int, ...]]:
    """:func:`design_kernel` in float64, kept for the last few passbands named by
    :func:`design_key` (a plain callable is designed anew each time): the kernel of a view
    renderer, which renders one passband many times. Treat the array as read-only."""
    K = tuple(_checks.shape("support", support, 4))
    name = design_key(builder)
    if name is None:
        return design_kernel(builder, K, dtype=np.float64)
    key = (name, K)
    if key not in _KERNELS:
        if len(_KERNELS) >= 4:
            _KERNELS.pop(next(iter(_KERNELS)))
        kernel, origin = design_kernel(builder, K, dtype=np.float64)
        kernel.setflags(write=False)  # shared by every caller
        _KERNELS[key] = kernel, origin
    return _KERNELS[key]


def forget_designs() -> None:
    """Drop the supports and kernels kept by :func:`kernel_support` and :func:`reused_kernel`
    (memory, or to time a design)."""
    _SUPPORTS.clear()
    _KERNELS.clear()


def _odd_support(support: Sequence[int], limit: Sequence[int] | None = None) -> list[int]:
    K = list(_checks.shape("support", support, 4))
    for i, k in enumerate(K):
        if k % 2 == 0:
            raise ParameterError(f"support[{i}] must be odd (centred on offset 0), got {k}")
        if limit is not None and k > limit[i] - (1 - limit[i] % 2):
            raise ParameterError(f"support[{i}] = {k} exceeds the padded design size {limit[i]}; raise pad")
    return K


def design(
    builder: Callable[[tuple[int, int, int, int]], np.ndarray],
    support: Sequence[int] | None = None,
    pad: int | Sequence[int] | None = None,
    *,
    views: Sequence[int] | None = None,
    tol: float = SUPPORT_TOL,
) -> Taps:
    """Design FIR taps from a passband builder.

    Two designs, by ``pad``:

    - ``pad=None`` (default): the filter's own kernel, the passband designed at the support
      ``K`` itself (:func:`design_kernel`): exactly the filter that
      ``reference.filter_fft(lf, builder(K), linear=True)``, :func:`gpulf.hybrid.filter`
      and :func:`gpulf.filter` apply, so every method agrees.
    - ``pad`` given (the paper's Section 5.4 design): the passband designed at the padded
      size, its impulse response cropped to the support. A pad too small for the passband
      (its impulse response would wrap around) is an error, never a silent truncation.

    Parameters
    ----------
    builder : callable ``shape -> H``
        E.g. ``lambda sh: gpulf.design.hyperfan(sh, 0, 2, 0.035)`` or a
        :class:`gpulf.design.Passband`. ``H`` must have the requested shape, FFT order.
    support : (Kt, Ks, Kv, Ku), optional
        Odd extents of the kept box, centred on offset 0. Default: :func:`kernel_support`
        with ``views`` (``2N - 1`` in t, s); with ``pad`` and no ``views``, the whole padded
        size in t, s; in v, u with ``pad``, the smallest odd width leaving out at most ``tol``
        of the L1 mass.
    pad : int or 4 ints, optional
        Design size per dimension, at least ``2N - 1`` in t and s when ``views`` is given.
    views : (Nt, Ns), optional
        The camera grid the taps will filter (needed unless ``support`` or ``pad`` is given).
    tol : float
        L1 mass fraction the default v, u support may leave out.

    Returns
    -------
    Taps
        Every tap in the support with a non-zero weight, float32 weights; ``meta`` records
        ``pad``, ``support`` and the passband (for a :class:`~gpulf.design.Passband`).
    """
    if not callable(builder):
        raise ParameterTypeError(f"builder must be a callable shape -> H, got {type(builder).__name__}")
    if views is not None:
        views = tuple(_checks.shape("views", views, 2))
    tol = _checks.number("tol", tol, lo=0, hi=0.5)
    meta: dict[str, Any] = {"passband": builder.to_dict()} if hasattr(builder, "to_dict") else {}
    if pad is None:
        if support is None:
            if views is None:
                raise ParameterError("fir.design() needs support=, pad= or views= to size the kernel")
            support = kernel_support(builder, views, tol=tol)
        K = _odd_support(support)
        kernel, origin = design_kernel(builder, K, dtype=np.float64)
        return Taps.from_kernel(kernel, origin, {**meta, "pad": list(K), "support": list(K)})
    P = list(_pad_shape(pad, views))
    h = impulse_response(_build(builder, P))
    edges = {ax: _edge_mass(h, ax) for ax in (2, 3)}
    worst = max(edges.values())
    if worst > EDGE_TOL:
        bigger = tuple(min(2 * p, _MAX_PAD) if edges.get(i, 0) > EDGE_TOL else p for i, p in enumerate(P))
        raise ParameterError(
            f"pad={tuple(P)} is too small for this passband: {worst:.2%} of its impulse "
            f"response's energy lies at the edge of the padded domain in v/u, so it would wrap around; "
            f"use a larger pad (e.g. {bigger}), a wider bandwidth, or pad=None for the filter's own kernel"
        )
    odd = [p - (1 - p % 2) for p in P]
    if support is None:
        ks = [2 * v - 1 for v in views] if views is not None else odd[:2]
        K = [min(ks[0], odd[0]), min(ks[1], odd[1]), *(_centred_support(h, ax, tol) for ax in (2, 3))]
    else:
        K = _odd_support(support, P)
    c = [p // 2 for p in P]
    block = h[tuple(slice(ci - k // 2, ci + k // 2 + 1) for ci, k in zip(c, K))]
    return Taps.from_kernel(block, tuple(k // 2 for k in K), {**meta, "pad": P, "support": K})
