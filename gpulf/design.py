"""Passband design: every frequency-domain shape of the paper, in one place.

All builders return the magnitude response ``H`` in FFT order (``ifftshift`` applied), shape
``(Nt, Ns, Nv, Nu)``, so that ``ifftn(fftn(x) * H)`` filters, following docs/design.md:

- normalized frequency per dimension ``f = arange(N)/N - (1 - (N % 2)/N)/2`` cycles/sample,
  scaled by ``aspect``;
- a squared distance ``d2`` from each frequency point to the ideal passband, turned into a
  response by the Gaussian rolloff ``exp(-d2 ln(sqrt 2) / bw**2)`` (-3 dB at distance ``bw``)
  or the Butterworth-like ``(1 + (sqrt(d2)/bw)**(2 order))**-1/2``;
- Hermitian symmetry enforced by ``H = max(H, H(-Omega))`` over the point reflection and the
  (s, u) and (t, v) pair reflections;
- an optional spatial band (``spatial_bw``, every family): the passband times the same rolloff
  of the spatial radius, ``H * exp(-ln(sqrt 2) (Omega_v^2 + Omega_u^2) / spatial_bw**2)``
  (Butterworth: ``(1 + (|Omega_vu| / spatial_bw)**(2 order))**-1/2``), evaluated on the
  principal spatial frequencies (no aliased tiles). The factor is symmetric under every
  reflection above, so it is applied after the symmetry step; in an (s, u) slice it is the
  rolloff of ``Omega_u`` alone. The toolbox has no such factor: ``spatial_bw=None`` (default)
  leaves every passband exactly the toolbox's.

This reproduces the MATLAB Light Field Toolbox v0.5 (``LFBuild4DFreq*``, ``LFBuild2DFreq*``)
number for number, including its treatment of aliased components: with ``aliased=True`` the
distance is the minimum over the tile offsets ``0 .. ceil(extent*aspect/2)`` in each
dimension (the symmetry step then mirrors them), evaluated inside the extended box
``|Omega| <= extent*aspect/2`` (or everywhere, with a squared-distance penalty beyond it, when
``window=True``).

The builders are broadcast per axis: no ``4 x N`` coordinate matrix is ever formed, only a
few arrays of the output's size.

Slopes follow docs/design.md: a Lambertian point at slope ``m`` (pixels per camera step) has its
spectrum on ``Omega_s + m Omega_u = 0, Omega_t + m Omega_v = 0``. A fan between ``slope1``
and ``slope2`` with ``slope1 > slope2`` is built with the two swapped, as the toolbox does.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import _checks
from .errors import ParameterError, ParameterTypeError

__all__ = [
    "plane",
    "line2d",
    "fan2d",
    "dualfan",
    "hypercone",
    "hyperfan",
    "gaussian",
    "spatial_band",
    "combine",
    "selectivity",
    "frequency_axis",
    "half_spectrum",
    "Passband",
    "passband",
    "OPTIONS",
]

#: Option names shared by every builder (and their defaults).
OPTIONS: dict[str, Any] = {
    "rolloff": "gaussian",
    "order": 3,
    "precision": "single",
    "aspect": 1.0,
    "extent": 1.0,
    "aliased": False,
    "window": False,
    "spatial_bw": None,
}

_LN_SQRT2 = math.log(math.sqrt(2.0))
_MAX_SLOPE = 1e12  # beyond this, slope * Omega overflows float32 before it means anything


@dataclass(frozen=True)
class _Options:
    rolloff: str
    order: float
    dtype: type
    aspect: tuple[float, ...]
    extent: tuple[float, ...]
    aliased: bool
    window: bool
    spatial_bw: float | None


def _options(func: str, opts: Mapping[str, Any], ndim: int) -> _Options:
    _checks.no_unknown(func, opts, OPTIONS)
    o = {**OPTIONS, **opts}
    precision = _checks.choice("precision", o["precision"], ("single", "double"))
    return _Options(
        rolloff=_checks.choice("rolloff", o["rolloff"], ("gaussian", "butter")),
        order=_checks.number("order", o["order"], lo=0, lo_open=True, hi=1e3),
        dtype=np.float32 if precision == "single" else np.float64,
        aspect=_checks.vector("aspect", o["aspect"], ndim, lo=0, lo_open=True, hi=1e6),
        extent=_checks.vector("extent", o["extent"], ndim, lo=0, lo_open=True, hi=64),
        aliased=_checks.boolean("aliased", o["aliased"]),
        window=_checks.boolean("window", o["window"]),
        spatial_bw=None if o["spatial_bw"] is None else _bw("spatial_bw", o["spatial_bw"]),
    )


def _shape(shape: Any, ndim: int) -> tuple[int, ...]:
    """Accept ``ndim`` sizes, or for 4D also a 5-tuple light-field shape (channels ignored)."""
    if ndim == 4 and not isinstance(shape, int):
        try:
            if len(shape) == 5:
                shape = tuple(shape)[:4]
        except TypeError:
            pass
    return _checks.shape("shape", shape, ndim)


def _slope(name: str, m: Any) -> float:
    return _checks.number(name, m, lo=-_MAX_SLOPE, hi=_MAX_SLOPE)


def _bw(name: str, bw: Any) -> float:
    return _checks.number(name, bw, lo=0, lo_open=True)


def frequency_axis(n: int, dtype: type = np.float64) -> np.ndarray:
    """Centred normalized frequencies of an ``n``-sample axis, cycles/sample (Nyquist = 0.5).

    ``f = arange(n)/n - (1 - (n % 2)/n)/2``: for even ``n`` from -0.5 to 0.5 - 1/n, for odd
    ``n`` symmetric about 0. The order is fftshift order (zero frequency at index ``n // 2``).
    """
    n = _checks.number("n", n, lo=1, integer=True)
    # the same value as an exact integer numerator over 2n: zero frequency is exactly 0 and
    # the axis exactly antisymmetric (k/n - (1 - 1/n)/2 leaves 5.6e-17 at DC for n = 3)
    f = (2 * np.arange(n, dtype=np.int64) - (n - n % 2)) / (2.0 * n)
    return f.astype(dtype)


def _broadcast(axes: list[np.ndarray]) -> list[np.ndarray]:
    """Views of 1D axes shaped to broadcast against each other (no copies)."""
    nd = len(axes)
    out = []
    for i, a in enumerate(axes):
        shp = [1] * nd
        shp[i] = a.size
        out.append(a.reshape(shp))
    return out


#: Samples per slab when a distance is evaluated: the temporaries of one slab stay in cache.
_SLAB = 1 << 18


def _evaluate(dist: Callable[..., np.ndarray], axes: list[np.ndarray], shape: tuple[int, ...], dt) -> np.ndarray:
    """``dist`` over the whole grid, slab by slab along the first axis (same values, fewer
    trips through memory than whole-array temporaries)."""
    out = np.empty(shape, dtype=dt)
    per = max(1, _SLAB // max(1, math.prod(shape[1:])))
    grid = _broadcast(axes)
    for a in range(0, shape[0], per):
        part = dist(grid[0][a:a + per], *grid[1:])
        out[a:a + per] = part  # broadcasts a part that does not depend on every axis
    return out


def _distance(shape: tuple[int, ...], opts: _Options, dist: Callable[..., np.ndarray],
              keep: tuple[slice, ...] = ()) -> np.ndarray:
    """Squared distance to the ideal passband over the (possibly extended) frequency domain.

    ``dist`` receives one broadcastable coordinate array per dimension and returns ``d2``.
    Returns the array of shape ``shape`` in FFT order: ``d2`` is a pointwise function of the
    coordinates, so building it on FFT-ordered axes equals ``ifftshift`` of the centred one.
    ``keep`` (a slice per leading axis, e.g. one Nyquist index) evaluates only that part of
    the grid: the same values as slicing the whole result.
    """
    dt = opts.dtype
    aspect = np.asarray(opts.aspect, dtype=dt)
    box = np.asarray(opts.extent, dtype=dt) * aspect / dt(2)
    base = [np.fft.ifftshift(frequency_axis(n, dt)) * aspect[i] for i, n in enumerate(shape)]
    if keep:
        base = [a[k] for a, k in zip(base, tuple(keep) + (slice(None),) * (len(shape) - len(keep)))]
        shape = tuple(a.size for a in base)
    tiles = [int(math.ceil(float(b))) for b in box] if opts.aliased else [0] * len(shape)
    best = None
    for offset in itertools.product(*(range(t + 1) for t in tiles)):
        axes = [base[i] + dt(k) * aspect[i] if k else base[i] for i, k in enumerate(offset)]
        d2 = _evaluate(dist, axes, shape, dt)
        excess = [np.maximum(np.abs(a) - box[i], 0) for i, a in enumerate(axes)]
        if opts.window:
            for e in _broadcast([x * x for x in excess]):
                if e.any():
                    d2 += e
        else:
            outside = [e > 0 for e in excess]
            if any(o.any() for o in outside):
                mask = np.zeros(shape, dtype=bool)
                for o in _broadcast(outside):
                    mask |= o
                d2[mask] = np.inf
        best = d2 if best is None else np.minimum(best, d2, out=best)
    return best


def _rolloff(d2: np.ndarray, bw: float, opts: _Options) -> np.ndarray:
    """Turn a squared distance into a magnitude response, in place; never NaN for bw > 0."""
    big = float(np.finfo(opts.dtype).max)
    if opts.rolloff == "gaussian":
        c = opts.dtype(min(_LN_SQRT2 / (bw * bw) if bw * bw > 0 else math.inf, big))
        with np.errstate(over="ignore"):
            d2 *= c  # c is finite, so d2 = 0 stays 0 and never becomes NaN
        np.negative(d2, out=d2)
        np.exp(d2, out=d2)
        return d2
    inv = opts.dtype(min(1.0 / bw, big))
    with np.errstate(over="ignore", invalid="ignore"):
        np.sqrt(d2, out=d2)
        d2 *= inv
        np.power(d2, opts.dtype(2 * opts.order), out=d2)
        d2 += 1
        np.reciprocal(d2, out=d2)
        np.sqrt(d2, out=d2)
    return d2


def _reflect(h: np.ndarray, axes: tuple[int, ...]) -> np.ndarray:
    """``h(-Omega)`` along ``axes`` for an FFT-order array: index k -> (-k) mod N."""
    return np.roll(np.flip(h, axes), 1, axes)


def _reflections(nd: int) -> list[tuple[int, ...]]:
    """The reflections the symmetry step maxes over: the point reflection, and in 4D the
    (s, u) and (t, v) pair reflections (together they generate the group it closes over)."""
    return [tuple(range(nd))] + ([(1, 3), (0, 2)] if nd == 4 else [])


def _finish(d2: np.ndarray, bw: float, opts: _Options, symmetric: bool = False) -> np.ndarray:
    """Rolloff, then enforce Hermitian symmetry: ``H = max`` over ``H`` and its reflections.

    ``symmetric``: the distance is exactly (bit for bit) invariant under the reflections at
    every grid point whose reflected coordinates are the exact negations, i.e. off the
    Nyquist index of even axes (the plane, hypercone, line and Gaussian distances negate
    exactly with their coordinates; aliased tiles, offsets ``0 .. T`` only, break it). Then
    only the Nyquist faces, where the grid's ``-0.5`` stands for ``+0.5``, can change, and
    only they are computed: the same result as the full step (the toolbox's) at a fraction
    of its cost. The fans' sign convention at ``Omega_u = 0`` always needs the full step.
    """
    h = _rolloff(d2, bw, opts)
    groups = _reflections(h.ndim)
    if symmetric and not opts.aliased:
        for ax in (a for a in range(h.ndim) if h.shape[a] % 2 == 0):
            _symmetrise_face(h[_at(h.ndim, ax, h.shape[ax] // 2)], ax, groups)
        return h
    sym = h.copy()
    for g in groups:
        np.maximum(sym, _reflect(h, g), out=sym)
    return sym


def _at(ndim: int, ax: int, index) -> tuple:
    """The index tuple selecting ``index`` along ``ax`` of an ``ndim``-array."""
    return tuple(index if a == ax else slice(None) for a in range(ndim))


def _symmetrise_face(face: np.ndarray, ax: int, groups) -> None:
    """Max a Nyquist face of axis ``ax`` over the reflections, in place (a reflection maps the
    Nyquist index to itself, so the face, ``ax`` removed, maps onto itself)."""
    new = face.copy()
    for g in groups:
        axes = tuple(b - (b > ax) for b in g if b != ax)
        if axes:
            np.maximum(new, _reflect(face, axes), out=new)
    face[...] = new


def _finish_half(shape: tuple[int, ...], d2: np.ndarray, bw: float, opts: _Options, dist) -> np.ndarray:
    """:func:`_finish` (symmetric) built on the real FFT's half of the last axis only, ``d2``
    the distance there: equal, bit for bit, to the full build's ``[..., :Nu // 2 + 1]``.

    Off the Nyquist faces the values are pointwise. The faces of even axes are symmetrised
    in the full build's order; those of ``t, s, v`` over reflections that flip ``u``, so each
    is evaluated whole (``1 / N`` of the volume), takes the edges the faces before it set,
    is symmetrised as in the full build, and its half is written back; the ``u`` face lies
    in the half already.
    """
    h = _rolloff(d2, bw, opts)
    nd, groups = h.ndim, _reflections(h.ndim)
    done: dict[int, np.ndarray] = {}
    for ax in (a for a in range(nd) if shape[a] % 2 == 0):
        if ax == nd - 1:
            _symmetrise_face(h[_at(nd, ax, shape[ax] // 2)], ax, groups)
            continue
        face = _rolloff(_distance(shape, opts, dist, _at(nd - 1, ax, slice(shape[ax] // 2, shape[ax] // 2 + 1))),
                        bw, opts)[_at(nd, ax, 0)]
        for b, fb in done.items():  # the common edge, as face b left it (b < ax)
            face[_at(nd - 1, b, shape[b] // 2)] = fb[_at(nd - 1, ax - 1, shape[ax] // 2)]
        _symmetrise_face(face, ax, groups)
        done[ax] = face
        h[_at(nd, ax, shape[ax] // 2)] = face[..., : h.shape[-1]]
    return h


def _spatial_factor(shape: Sequence[int], aspect: Sequence[float], opts: _Options) -> np.ndarray:
    """The rolloff of the squared spatial radius over ``shape`` (1 or 2 spatial axes), FFT order."""
    dt = opts.dtype
    axes = [np.fft.ifftshift(frequency_axis(n, dt)) * dt(a) for n, a in zip(shape, aspect)]
    d2 = sum(a * a for a in _broadcast(axes))
    return _rolloff(np.array(d2, dtype=dt), opts.spatial_bw, opts)


def _spatial(h: np.ndarray, opts: _Options, shape: tuple[int, ...]) -> np.ndarray:
    """Multiply ``h`` in place by the spatial band of ``opts.spatial_bw`` (no-op for None).

    The rolloff of ``d2 = Omega_v^2 + Omega_u^2`` (4D) or ``Omega_u^2`` (an (s, u) slice):
    one ``(Nv, Nu)`` (or ``(Nu,)``) array broadcast over the angular axes. ``shape`` is the
    passband's whole shape; ``h`` may hold only the real FFT's half of its last axis.
    """
    if opts.spatial_bw is None:
        return h
    spatial = range(h.ndim - 2, h.ndim) if h.ndim == 4 else (h.ndim - 1,)
    h *= _spatial_factor([shape[i] for i in spatial], [opts.aspect[i] for i in spatial], opts)[..., : h.shape[-1]]
    return h


def spatial_band(shape, spatial_bw: float, **opts) -> np.ndarray:
    """The spatial band alone: the rolloff of ``|Omega|^2`` over 1 or 2 spatial axes.

    ``shape`` is ``(Nu,)`` or ``(Nv, Nu)``; options as for :func:`plane` (``aspect`` with one
    entry per axis given). Every passband built with ``spatial_bw`` is its
    ``spatial_bw=None`` self times this (broadcast over t, s). Returns FFT order.
    """
    n = 1 if isinstance(shape, (int, np.integer)) else len(shape)
    if n not in (1, 2):
        raise ParameterError(f"spatial_band(): shape must have 1 or 2 entries (v, u), got {shape!r}")
    shp = _checks.shape("shape", shape, n)
    o = _options("spatial_band", {**opts, "spatial_bw": _bw("spatial_bw", spatial_bw)}, n)
    return _spatial_factor(shp, o.aspect, o)


# --- squared distances (broadcast coordinates P = (t, s, v, u) or (s, u)) -----------------


def _d2_plane(m: float):
    def d2(t, s, v, u):
        a = t + m * v
        b = s + m * u
        return a * a + b * b

    return d2


def _d2_line(m: float):
    def d2(s, u):
        a = s + m * u
        return a * a

    return d2


def _d2_fan(m1: float, m2: float):
    def d2(s, u):
        sigma = np.where(u < 0, -1, 1).astype(u.dtype)
        a1 = np.maximum(sigma * (s + m1 * u), 0)
        a2 = np.maximum(-sigma * (s + m2 * u), 0)
        d = np.maximum(a1, a2)
        return d * d

    return d2


def _d2_hypercone(method: str):
    r = 1.0 / math.sqrt(2.0)

    def rotated(t, s, v, u):
        dt = t.dtype.type
        q1, q4 = (t + u) * dt(r), (t - u) * dt(r)
        q2, q3 = (s + v) * dt(r), (s - v) * dt(r)
        a = q1 * q1 + q3 * q3
        np.sqrt(a, out=a)
        b = q2 * q2 + q4 * q4
        np.sqrt(b, out=b)
        a -= b
        del b
        a *= a
        a /= 2
        return a

    def direct(t, s, v, u):
        a = t * u - s * v
        a = a * a
        a *= 4
        return a

    return rotated if method == "rotated" else direct


def _d2_gaussian(t, s, v, u):
    return t * t + s * s + v * v + u * u


# --- public builders ----------------------------------------------------------------------


def _check_size(func: str, shape: tuple[int, ...], dtype) -> None:
    """About four arrays of the output's size are alive while a passband is built."""
    _checks.fits_in_memory(f"{func}() at shape {shape}", 4.0 * math.prod(shape) * np.dtype(dtype).itemsize)


def _build4(func: str, shape, bw: float, dist, opts: Mapping[str, Any], half: bool = False) -> np.ndarray:
    """A 4D passband whose distance is exactly symmetric (plane, hypercone, Gaussian); with
    ``half`` only its real-FFT half ``[..., :Nu // 2 + 1]`` (see :func:`half_spectrum`)."""
    shp = _shape(shape, 4)
    o = _options(func, opts, 4)
    m = shp[3] // 2 + 1
    if not half:
        _check_size(func, shp, o.dtype)
        return _spatial(_finish(_distance(shp, o, dist), bw, o, symmetric=True), o, shp)
    if o.aliased:  # the tiles' symmetry step needs the whole domain
        return np.ascontiguousarray(_build4(func, shp, bw, dist, opts)[..., :m])
    _check_size(func, shp[:3] + (m,), o.dtype)
    return _spatial(_finish_half(shp, _distance(shp, o, dist, (slice(None),) * 3 + (slice(0, m),)), bw, o, dist), o,
                    shp)


def plane(shape, slope: float, bw: float, **opts) -> np.ndarray:
    """Planar passband at one slope: planar focus (paper eq. 2).

    Parameters
    ----------
    shape : tuple of int
        ``(Nt, Ns, Nv, Nu)`` (a 5-tuple light-field shape is accepted; channels are ignored).
    slope : float
        Slope ``m`` in pixels per camera step.
    bw : float
        Bandwidth (-3 dB distance) in cycles/sample, > 0.
    **opts
        Shared options, see :data:`OPTIONS`: ``rolloff``, ``order``, ``precision``,
        ``aspect``, ``extent``, ``aliased``, ``window``, ``spatial_bw`` (cycles/sample, > 0:
        the spatial band of the module docstring; None: none).

    Returns
    -------
    H : ndarray, shape (Nt, Ns, Nv, Nu), float32 or float64, FFT order, values in [0, 1].
    """
    return _plane(shape, slope, bw, opts)


def _plane(shape, slope, bw, opts, half: bool = False) -> np.ndarray:
    return _build4("plane", shape, _bw("bw", bw), _d2_plane(_slope("slope", slope)), opts, half)


def _build2(func: str, shape, bw: float, dist, opts: Mapping[str, Any], symmetric: bool) -> np.ndarray:
    shp = _shape(shape, 2)
    o = _options(func, opts, 2)
    _check_size(func, shp, o.dtype)
    return _spatial(_finish(_distance(shp, o, dist), bw, o, symmetric), o, shp)


def line2d(shape2, slope: float, bw: float, **opts) -> np.ndarray:
    """2D line passband in an (s, u) slice at one slope: ``d2 = (Omega_s + m Omega_u)**2``.

    ``shape2`` is ``(Ns, Nu)``; options as for :func:`plane` (``aspect``/``extent`` take 2
    entries). Returns ``(Ns, Nu)`` in FFT order.
    """
    m = _slope("slope", slope)
    return _build2("line2d", shape2, _bw("bw", bw), _d2_line(m), opts, symmetric=True)


def _ordered(slope1, slope2) -> tuple[float, float]:
    m1, m2 = _slope("slope1", slope1), _slope("slope2", slope2)
    return (m1, m2) if m1 <= m2 else (m2, m1)


def fan2d(shape2, slope1: float, slope2: float, bw: float, **opts) -> np.ndarray:
    """2D fan passband in (s, u) between two slopes (paper eq. 4).

    ``d2 = max(max(0, sigma a1), max(0, -sigma a2))**2`` with ``a_k = Omega_s + m_k Omega_u``
    and ``sigma = sign(Omega_u)`` (+1 at ``Omega_u = 0``). ``slope1 > slope2`` is accepted
    and the two are swapped (toolbox behaviour). Returns ``(Ns, Nu)`` in FFT order.
    """
    m1, m2 = _ordered(slope1, slope2)
    return _build2("fan2d", shape2, _bw("bw", bw), _d2_fan(m1, m2), opts, symmetric=False)


def _split2(value, a: int, b: int):
    if isinstance(value, (list, tuple, np.ndarray)):
        v = _checks.vector("option", value, 4)
        return (v[a], v[b])
    return value


def _fans(shape, slope1, slope2, bw, opts) -> tuple[np.ndarray, np.ndarray, _Options]:
    """The dual-fan's two factors: the (t, v) fan shaped (Nt, 1, Nv, 1) and the (s, u) fan
    shaped (1, Ns, 1, Nu), ready to broadcast (without the spatial band, which the caller
    applies once in 4D), and the checked 4D options."""
    nt, ns, nv, nu = _shape(shape, 4)
    o4 = _options("dualfan", opts, 4)  # validate all options with 4D semantics first
    _check_size("dualfan", (nt, ns, nv, nu), o4.dtype)
    m1, m2 = _ordered(slope1, slope2)
    bw = _bw("bw", bw)

    def sub(a: int, b: int) -> dict:
        o = {k: v for k, v in opts.items() if k != "spatial_bw"}
        for k in ("aspect", "extent"):
            if k in o:
                o[k] = _split2(o[k], a, b)
        return o

    hsu = fan2d((ns, nu), m1, m2, bw, **sub(1, 3))
    htv = fan2d((nt, nv), m1, m2, bw, **sub(0, 2))
    return htv[:, None, :, None], hsu[None, :, None, :], o4


def dualfan(shape, slope1: float, slope2: float, bw: float, **opts) -> np.ndarray:
    """Dual-fan passband (paper eq. 9): the (s, u) fan times the same fan in (t, v).

    Parameters are as for :func:`fan2d` with a 4D ``shape``; ``aspect`` and ``extent`` take
    4 entries ``(t, s, v, u)``. Returns ``(Nt, Ns, Nv, Nu)`` in FFT order.
    """
    return _dualfan(shape, slope1, slope2, bw, opts)


def _dualfan(shape, slope1, slope2, bw, opts, half: bool = False) -> np.ndarray:
    htv, hsu, o4 = _fans(shape, slope1, slope2, bw, opts)
    return _spatial(htv * (hsu[..., : hsu.shape[-1] // 2 + 1] if half else hsu), o4, _shape(shape, 4))


def hypercone(shape, bw: float, method: str = "rotated", **opts) -> np.ndarray:
    """Hypercone passband (paper eqs. 6-8, 11): passes every Lambertian slope.

    Parameters
    ----------
    method : {"rotated", "direct"}
        ``rotated`` (toolbox default): ``Q = R P``,
        ``d2 = (sqrt(Q1^2+Q3^2) - sqrt(Q2^2+Q4^2))^2 / 2``; ``direct`` (eq. 11):
        ``d2 = 4 (Omega_t Omega_u - Omega_s Omega_v)^2``.

    Other parameters as for :func:`plane`.
    """
    return _hypercone(shape, bw, method, opts)


def _hypercone(shape, bw, method, opts, half: bool = False) -> np.ndarray:
    meth = _checks.choice("method", method, ("rotated", "direct"))
    return _build4("hypercone", shape, _bw("bw", bw), _d2_hypercone(meth), opts, half)


def hyperfan(
    shape,
    slope1: float,
    slope2: float,
    bw: float,
    hypercone_bw: float | None = None,
    hypercone_method: str = "rotated",
    **opts,
) -> np.ndarray:
    """Hyperfan passband (paper eq. 13): hypercone(``hypercone_bw``) x dual-fan(``bw``).

    Passes the depth range between ``slope1`` and ``slope2``, rejects the rest. Parameters
    as for :func:`dualfan` and :func:`hypercone`; ``hypercone_bw`` defaults to ``bw``.
    """
    return _hyperfan(shape, slope1, slope2, bw, hypercone_bw, hypercone_method, opts)


def _hyperfan(shape, slope1, slope2, bw, hypercone_bw, hypercone_method, opts, half: bool = False) -> np.ndarray:
    bw = _bw("bw", bw)
    hbw = bw if hypercone_bw is None else _bw("hypercone_bw", hypercone_bw)
    htv, hsu, o4 = _fans(shape, slope1, slope2, bw, opts)  # checks everything before the 4D build
    h = _hypercone(shape, hbw, hypercone_method, {k: v for k, v in opts.items() if k != "spatial_bw"}, half)
    h *= htv  # in place, broadcast: no 4D dual-fan array
    h *= hsu[..., : h.shape[-1]]
    return _spatial(h, o4, _shape(shape, 4))


def gaussian(shape, bw: float, **opts) -> np.ndarray:
    """4D Gaussian lowpass baseline: ``d2 = |Omega|^2`` (-3 dB at radius ``bw``)."""
    return _gaussian(shape, bw, opts)


def _gaussian(shape, bw, opts, half: bool = False) -> np.ndarray:
    return _build4("gaussian", shape, _bw("bw", bw), _d2_gaussian, opts, half)


def half_spectrum(passband, shape) -> np.ndarray:
    """The half of a 4D passband that a real FFT uses: ``H[..., :Nu // 2 + 1]`` of
    ``H = passband(shape)``, built directly, in about half the time and memory of ``H``.

    Parameters
    ----------
    passband : Passband or callable ``shape -> H``
        A :class:`Passband` is built on the half grid (its values equal the whole build's,
        bit for bit: the formulas are pointwise and the symmetry step is done on the Nyquist
        faces, whole where it needs them; aliased components fall back to the whole build);
        any other callable is called for the whole ``H`` and cut.
    shape : (Nt, Ns, Nv, Nu)

    Returns
    -------
    ndarray, shape (Nt, Ns, Nv, Nu // 2 + 1), FFT order: since every designed ``H`` is
    Hermitian-symmetric, ``irfftn(rfftn(x) * half_spectrum(pb, x.shape), x.shape)`` filters
    ``x`` exactly as ``ifftn(fftn(x) * pb(x.shape))`` does.
    """
    shp = _shape(shape, 4)
    if isinstance(passband, Passband):
        return _HALF[passband.kind](shp, **passband.params, opts=passband.options, half=True)
    if not callable(passband):
        raise ParameterTypeError(f"passband must be a Passband or a callable shape -> H, got {type(passband).__name__}")
    return np.ascontiguousarray(np.asarray(passband(shp))[..., : shp[3] // 2 + 1])


def combine(*hs: np.ndarray) -> np.ndarray:
    """Multi-passband (paper Fig. 19): the elementwise maximum of passbands of one shape."""
    if not hs:
        raise ParameterError("combine() needs at least one passband")
    arrs = [np.asarray(h) for h in hs]
    for i, a in enumerate(arrs):
        if a.shape != arrs[0].shape:
            raise ParameterError(f"combine(): passband {i} has shape {a.shape}, expected {arrs[0].shape}")
        if a.dtype.kind != "f":
            raise ParameterTypeError(f"combine(): passband {i} must be a float array, got {a.dtype}")
    out = arrs[0].copy()
    for a in arrs[1:]:
        np.maximum(out, a, out=out)
    return out


def selectivity(H: np.ndarray, threshold: float | None = None) -> float:
    """Fraction of the Nyquist volume a passband passes (paper eqs. 10, 12, 14).

    Parameters
    ----------
    H : ndarray
        A magnitude response (any order: the measure is order-independent).
    threshold : float, optional
        If given (e.g. ``2**-0.5`` for -3 dB), the fraction of samples with ``H >= threshold``;
        otherwise the mean response ``H.sum() / H.size``.
    """
    h = np.asarray(H)
    if h.size == 0:
        raise ParameterError("selectivity(): H is empty")
    if threshold is None:
        return float(h.sum(dtype=np.float64) / h.size)
    thr = _checks.number("threshold", threshold, lo=0, hi=1)
    return float(np.count_nonzero(h >= thr) / h.size)


# --- declarative passband specs -----------------------------------------------------------

_KINDS: dict[str, tuple[Callable[..., np.ndarray], tuple[str, ...]]] = {
    "plane": (plane, ("slope", "bw")),
    "dualfan": (dualfan, ("slope1", "slope2", "bw")),
    "hypercone": (hypercone, ("bw", "method")),
    "hyperfan": (hyperfan, ("slope1", "slope2", "bw", "hypercone_bw", "hypercone_method")),
    "gaussian": (gaussian, ("bw",)),
}


#: The builders of :func:`half_spectrum`, by kind (the public builders' parameters).
_HALF: dict[str, Callable[..., np.ndarray]] = {
    "plane": lambda shp, slope, bw, opts, half: _plane(shp, slope, bw, opts, half),
    "dualfan": lambda shp, slope1, slope2, bw, opts, half: _dualfan(shp, slope1, slope2, bw, opts, half),
    "hypercone": lambda shp, bw, opts, half, method="rotated": _hypercone(shp, bw, method, opts, half),
    "hyperfan": lambda shp, slope1, slope2, bw, opts, half, hypercone_bw=None, hypercone_method="rotated":
        _hyperfan(shp, slope1, slope2, bw, hypercone_bw, hypercone_method, opts, half),
    "gaussian": lambda shp, bw, opts, half: _gaussian(shp, bw, opts, half),
}


@dataclass(frozen=True)
class Passband:
    """A named, serialisable passband: a callable ``shape -> H``.

    Build one with :func:`passband`; ``Passband.from_dict(p.to_dict()) == p``. Being a plain
    description (not a closure) it can be stored in output metadata and sent to worker
    processes.
    """

    kind: str
    params: dict = field(default_factory=dict)
    options: dict = field(default_factory=dict)

    def __call__(self, shape) -> np.ndarray:
        func = _KINDS[self.kind][0]
        return func(shape, **self.params, **self.options)

    @property
    def slopes(self) -> tuple[float, float] | None:
        """The slope range the passband focuses on, or None (hypercone, Gaussian)."""
        p = self.params
        if "slope" in p:
            return (float(p["slope"]), float(p["slope"]))
        if "slope1" in p:
            a, b = float(p["slope1"]), float(p["slope2"])
            return (min(a, b), max(a, b))
        return None

    @property
    def bandwidths(self) -> tuple[float, ...]:
        """Every bandwidth the passband uses (for support estimates)."""
        p = self.params
        out = [float(p["bw"])]
        if p.get("hypercone_bw") is not None:
            out.append(float(p["hypercone_bw"]))
        if self.options.get("spatial_bw") is not None:
            out.append(float(self.options["spatial_bw"]))
        return tuple(out)

    def to_dict(self) -> dict:
        return {"kind": self.kind, **self.params, **({"options": dict(self.options)} if self.options else {})}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Passband:
        d = dict(d)
        kind = d.pop("kind", None)
        options = d.pop("options", {}) or {}
        return passband(kind, **d, **options)

    def describe(self) -> str:
        """``kind(name=value, ...)``: the parameters, and the spatial band if any, to 4 digits."""
        shown = {**self.params, **({"spatial_bw": self.options["spatial_bw"]}
                                   if self.options.get("spatial_bw") is not None else {})}
        p = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in shown.items())
        return f"{self.kind}({p})"


def passband(kind: str, **kwargs) -> Passband:
    """Describe a passband by name, validated now, built later for any shape.

    Parameters
    ----------
    kind : {"plane", "dualfan", "hypercone", "hyperfan", "gaussian"}
    **kwargs
        The builder's parameters (e.g. ``slope1, slope2, bw`` for a hyperfan) and any shared
        option of :data:`OPTIONS`.

    Examples
    --------
    >>> hf = passband("hyperfan", slope1=0, slope2=2, bw=0.035)
    >>> H = hf((9, 9, 64, 64))
    """
    k = _checks.choice("kind", kind, tuple(_KINDS))
    names = _KINDS[k][1]
    params = {n: kwargs.pop(n) for n in names if n in kwargs}
    options = {n: kwargs.pop(n) for n in list(kwargs) if n in OPTIONS}
    if kwargs:
        raise ParameterTypeError(
            f"passband({k!r}) got unknown parameter(s) {', '.join(map(repr, kwargs))}; "
            f"known: {', '.join(names + tuple(OPTIONS))}"
        )
    for n in params:
        if isinstance(params[n], (np.floating, np.integer)):
            params[n] = params[n].item()
    pb = Passband(k, params, options)
    try:
        pb((1, 1, 1, 1))  # validates every parameter and option at no cost
    except TypeError as exc:
        if isinstance(exc, ParameterTypeError):
            raise
        raise ParameterTypeError(f"passband({k!r}): {exc}; parameters: {', '.join(names)}") from None
    return pb
