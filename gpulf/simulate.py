"""Synthetic light fields: declarative scenes, exact subpixel rendering, camera effects.

A scene (a dict, or a TOML file) describes the camera grid, a stack of layers from back to
front and an ordered list of effects (docs/design.md; the paper's Sections 6-7)::

    name = "example"
    seed = 0                       # default render seed: drives the effects' noise only
    background = 0.0               # colour where no layer covers a pixel (at infinity)

    [geometry]
    views = [9, 9]                 # (Nt, Ns)
    size = [128, 128]              # (Nv, Nu) pixels
    channels = 1                   # 1 or 3
    slope_range = [-0.1, 1.5]      # optional: the slopes of interest (the demo's passband)
    # optional physical geometry (gpulf.geometry.Geometry): spacing, focal, pitch, focus_depth

    [[layers]]                     # back to front
    type = "plane"
    slope = 1.4
    seed = 3

    [[effects]]                    # applied in this order
    type = "gaussian"
    sigma = 0.2

Layer types (:data:`LAYERS`) and effect types (:data:`EFFECTS`) describe their keys in
their ``doc`` attributes; unknown keys are a :class:`~gpulf.errors.ParameterTypeError` that names the
allowed ones, and every value is range-checked when the :class:`Scene` is built, before
anything renders.

Rendering is exact at subpixel slopes: a texture is a band-limited sum of sinusoids
evaluated analytically at each view's exact coordinates (no interpolation and no rounding);
an affine warp (a tilted plane) keeps each sinusoid separable in ``(v, u)``, so every view is
one matrix product. A checkerboard is its band-limited (truncated, Lanczos-weighted) Fourier
series; particles and extents are anti-aliased edges at exact subpixel positions.

Slopes follow docs/design.md: a point at slope ``m`` appears at ``u = u0 + m (s - sc)``,
``v = v0 + m (t - tc)``, ``sc = (Ns-1)/2``, ``tc = (Nt-1)/2``; ``(v0, u0)`` are a layer's own
coordinates, those it has in a (virtual) view at the grid centre. Larger slopes are farther
away (:mod:`gpulf.geometry`).

Randomness: each layer's texture or particle draws come from its own ``seed`` key (part of
the scene; default: the layer's index), the effects' draws from the render seed. Each
effect's generator is ``numpy.random.SeedSequence(seed, spawn_key=(crc32(type), k,
crc32(component)))`` for the ``k``-th effect of that type and each of its noise components
(shot, read, salt and pepper get separate streams, so a signal-dependent Poisson draw never
shifts the others). Adding, removing or reordering effects of other types therefore leaves an
effect's draws bit for bit unchanged, and an effect that is not listed is never called and
draws nothing.
"""

from __future__ import annotations

import copy
import math
import numbers
import os
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
from scipy import special

from . import _checks
from .errors import FormatError, InputFileNotFoundError, ParameterError, ParameterTypeError
from .geometry import Geometry, depth_from_slope, slope_from_depth
from .lightfield import LightField

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

__all__ = [
    "Scene",
    "Rendered",
    "render",
    "apply_effects",
    "load_scene",
    "demo_scene",
    "builtin_scenes",
    "plane_lf",
    "focus_target",
    "checker_masks",
    "Grid",
    "Context",
    "LayerType",
    "Effect",
    "LAYERS",
    "EFFECTS",
]

_TWO_PI = 2.0 * math.pi
_MAX_SLOPE = 1e3
_MAX_VIEWS = 256
_MAX_SIZE = 16384
_MAX_SAMPLES = 2**31  # Nt*Ns*Nv*Nu*C: refuse a scene that cannot fit before allocating it


# --------------------------------------------------------------------------------------
# spec checking
# --------------------------------------------------------------------------------------


def _table(where: str, value: Any) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ParameterTypeError(f"{where} must be a table (dict), got {type(value).__name__}: {value!r}")
    return value


def _keys(where: str, d: Mapping[str, Any], allowed, required=()) -> None:
    """Refuse unknown keys (naming the allowed ones) and missing required keys."""
    allowed = sorted(allowed)
    bad = [k for k in d if k not in allowed]
    if bad:
        raise ParameterTypeError(
            f"{where}: unknown key(s) {', '.join(map(repr, bad))}; allowed keys: {', '.join(allowed)}"
        )
    missing = [k for k in required if k not in d]
    if missing:
        raise ParameterError(f"{where}: missing required key(s) {', '.join(map(repr, missing))}")


def _pair(name: str, value: Any, *, ordered: bool = False, **kw) -> tuple[float, float]:
    """A pair of numbers ``[a, b]``, each checked by :func:`gpulf._checks.number`."""
    if _is_number(value):
        raise ParameterTypeError(f"{name} must be a pair [a, b], got {value!r}")
    a, b = _checks.vector(name, value, 2, **kw)
    if ordered and b < a:
        raise ParameterError(f"{name} must be ascending ([low, high]), got {value!r}")
    return a, b


def _is_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def _range_or_number(name: str, value: Any, **kw) -> tuple[float, float]:
    """A number ``x`` (meaning ``[x, x]``) or an ascending pair ``[lo, hi]``."""
    if _is_number(value):
        x = _checks.number(name, value, **kw)
        return x, x
    return _pair(name, value, ordered=True, **kw)


def _seed(name: str, value: Any) -> int:
    return _checks.number(name, value, lo=0, hi=2**63 - 1, integer=True)


def _channels_value(name: str, value: Any, nchan: int, **kw) -> np.ndarray:
    """A scalar or one value per channel, as a float64 array of length ``nchan``."""
    return np.asarray(_checks.vector(name, value, nchan, **kw), dtype=np.float64)


def _string(name: str, value: Any) -> str:
    if not isinstance(value, str):
        raise ParameterTypeError(f"{name} must be a string, got {value!r}")
    return value


@dataclass(frozen=True)
class Grid:
    """The camera grid and image size of a scene.

    Attributes
    ----------
    views : (int, int)
        ``(Nt, Ns)``.
    size : (int, int)
        ``(Nv, Nu)`` pixels.
    channels : int
        1 or 3.
    geometry : Geometry or None
        Physical geometry (slope <-> depth), when the scene gives it.
    slope_range : (float, float) or None
        The slopes of interest (e.g. the passband a demo filters with), ascending.
    """

    views: tuple[int, int]
    size: tuple[int, int]
    channels: int
    geometry: Geometry | None = None
    slope_range: tuple[float, float] | None = None

    @property
    def shape(self) -> tuple[int, int, int, int, int]:
        return (*self.views, *self.size, self.channels)

    @property
    def centre(self) -> tuple[float, float]:
        """Continuous centre of the grid ``(tc, sc)``."""
        return ((self.views[0] - 1) / 2.0, (self.views[1] - 1) / 2.0)

    def offsets(self) -> tuple[np.ndarray, np.ndarray]:
        """``(t - tc, s - sc)`` for every view, arrays of length Nt and Ns."""
        tc, sc = self.centre
        return np.arange(self.views[0]) - tc, np.arange(self.views[1]) - sc


_GEOMETRY_KEYS = ("views", "size", "channels", "slope_range", "spacing", "focal", "pitch", "focus_depth")
_PHYSICAL = ("spacing", "focal", "pitch", "focus_depth")


def _check_grid(g: Any) -> Grid:
    g = _table("geometry", g)
    _keys("geometry", g, _GEOMETRY_KEYS, required=("views", "size"))
    views = _checks.shape("geometry.views", g["views"], 2)
    size = _checks.shape("geometry.size", g["size"], 2)
    for name, val, hi in (("views", views, _MAX_VIEWS), ("size", size, _MAX_SIZE)):
        for i, n in enumerate(val):
            _checks.number(f"geometry.{name}[{i}]", n, lo=1, hi=hi, integer=True)
    chan = g.get("channels", 1)
    if chan not in (1, 3) or isinstance(chan, bool):
        raise ParameterError(f"geometry.channels must be 1 or 3, got {chan!r}")
    total = math.prod(views) * math.prod(size) * chan
    if total > _MAX_SAMPLES:
        raise ParameterError(
            f"geometry: {views[0]}x{views[1]} views of {size[0]}x{size[1]}x{chan} make {total} "
            f"samples, more than the {_MAX_SAMPLES} a scene may have"
        )
    sr = g.get("slope_range")
    if sr is not None:
        sr = _pair("geometry.slope_range", sr, ordered=True, lo=-_MAX_SLOPE, hi=_MAX_SLOPE)
    phys = {k: g[k] for k in _PHYSICAL if k in g}
    geom = None
    if phys:
        missing = [k for k in ("spacing", "focal", "pitch") if k not in phys]
        if missing:
            raise ParameterError(
                f"geometry: a physical geometry needs spacing, focal and pitch; missing {', '.join(missing)}"
            )
        try:
            geom = Geometry.from_dict(phys)
        except TypeError as exc:
            raise ParameterTypeError(f"geometry: {exc}") from None
    return Grid(views=views, size=size, channels=int(chan), geometry=geom, slope_range=sr)


# --------------------------------------------------------------------------------------
# textures: band-limited sums of sinusoids, evaluated exactly
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Texture:
    """``n(v0, u0) = sum_k amp_k cos(2 pi (fv_k v0 + fu_k u0) + phase_k)``, unit variance."""

    fv: np.ndarray
    fu: np.ndarray
    phase: np.ndarray
    amp: np.ndarray


def _make_texture(rng: np.random.Generator, components: int, beta: float, cutoff: float) -> _Texture:
    """Random sinusoids with an isotropic ``1/f**beta`` amplitude spectrum below ``cutoff``.

    Frequencies are uniform over the disc of radius ``cutoff`` (cycles/pixel) above a floor
    of ``cutoff/64``; a raised-cosine taper over the top fifth of the band keeps the spectrum
    smooth at the cutoff. Amplitudes are scaled so the texture has unit variance exactly (a
    sinusoid of amplitude A has variance A**2/2), whatever the seed.
    """
    fmin = cutoff / 64.0
    r = np.sqrt(rng.uniform(fmin**2, cutoff**2, components))
    theta = rng.uniform(0.0, math.pi, components)  # half-plane suffices: cos is even
    phase = rng.uniform(0.0, _TWO_PI, components)
    x = np.clip((r / cutoff - 0.8) / 0.2, 0.0, 1.0)
    amp = r ** (-beta) * (0.5 + 0.5 * np.cos(math.pi * x))
    amp /= math.sqrt(float(np.sum(amp**2)) / 2.0)
    return _Texture(fv=r * np.sin(theta), fu=r * np.cos(theta), phase=phase, amp=amp)


def _texture_views(tex: _Texture, na: int, nb: int, p, q, r, w, swap: bool) -> np.ndarray:
    """Evaluate a texture in every view under an axis-separable affine map.

    In view ``(t, s)`` the pixel ``(a, b)`` shows the texture at ``a0 = a + p b + q``,
    ``b0 = r b + w`` (``p, q, r, w`` arrays of shape (Nt, Ns)). The argument of each
    sinusoid is then a sum of a term in ``a`` and a term in ``b``, so
    ``cos(A + B) = cos A cos B - sin A sin B`` makes each view one matrix product.
    ``swap=False``: ``(a, b) = (v, u)``; ``swap=True``: ``(a, b) = (u, v)`` (the result is
    still returned as ``(Nt, Ns, Nv, Nu)``).

    Returns
    -------
    ndarray, shape (Nt, Ns, Nv, Nu), float64
    """
    fa, fb = (tex.fu, tex.fv) if swap else (tex.fv, tex.fu)
    k = fa.size
    a = _TWO_PI * fa[:, None] * np.arange(na)[None, :]
    left = np.concatenate([np.cos(a), np.sin(a)]).T  # (na, 2K)
    bpix = np.arange(nb, dtype=np.float64)
    nt, ns = p.shape
    out = np.empty((nt, ns, na, nb))
    for t in range(nt):
        freq = fa[:, None] * p[t][None, :] + fb[:, None] * r[t][None, :]  # (K, Ns)
        off = fa[:, None] * q[t][None, :] + fb[:, None] * w[t][None, :]
        arg = _TWO_PI * (freq[:, :, None] * bpix + off[:, :, None]) + tex.phase[:, None, None]
        right = np.empty((2 * k, ns, nb))
        right[:k] = tex.amp[:, None, None] * np.cos(arg)
        right[k:] = -tex.amp[:, None, None] * np.sin(arg)
        out[t] = (left @ right.reshape(2 * k, ns * nb)).reshape(na, ns, nb).transpose(1, 0, 2)
    return out.transpose(0, 1, 3, 2) if swap else out


# --------------------------------------------------------------------------------------
# compositing
# --------------------------------------------------------------------------------------


class _Compositor:
    """Back-to-front "over" compositing with the ground truth of the visible surface.

    Per sample it keeps the colour, the slope and the layer index of the contributor with
    the largest weight ``alpha_k prod_{j in front of k} (1 - alpha_j)`` (the background
    counts as a contributor of alpha 1 behind everything). Adding a layer scales every
    earlier weight by the same ``1 - alpha``, so a running maximum is exact.
    """

    def __init__(self, grid: Grid, background: np.ndarray):
        nt, ns, nv, nu, nc = grid.shape
        self.colour = np.empty(grid.shape, dtype=np.float32)
        self.colour[...] = background.astype(np.float32)
        self.best = np.ones((nt, ns, nv, nu), dtype=np.float32)
        self.slopes = np.full((nt, ns, nv, nu), np.nan, dtype=np.float32)
        self.visible = np.full((nt, ns, nv, nu), -1, dtype=np.int16)

    def over(self, idx, colour, alpha, slope, layer: int) -> None:
        """Composite ``colour`` (..., C) with ``alpha`` (...) at slope ``slope`` over ``idx``."""
        alpha = np.asarray(alpha, dtype=np.float32)
        keep = np.float32(1) - alpha
        self.colour[idx] = self.colour[idx] * keep[..., None] + np.asarray(colour, np.float32) * alpha[..., None]
        best = self.best[idx] * keep
        win = (alpha >= best) & (alpha > 0)
        self.best[idx] = np.where(win, alpha, best)
        self.slopes[idx] = np.where(win, np.asarray(slope, np.float32), self.slopes[idx])
        self.visible[idx] = np.where(win, np.int16(layer), self.visible[idx])


_ALL = (slice(None),) * 4


# --------------------------------------------------------------------------------------
# extents (alpha masks in a layer's own coordinates)
# --------------------------------------------------------------------------------------

_EXTENT_KEYS = ("shape", "center", "size", "radius", "softness")


def _check_extent(where: str, e: Any, grid: Grid) -> dict | None:
    if e is None:
        return None
    e = _table(where, e)
    _keys(where, e, _EXTENT_KEYS, required=("shape",))
    shape = _checks.choice(f"{where}.shape", e["shape"], ("rect", "disc"))
    nv, nu = grid.size
    centre = e.get("center", [(nv - 1) / 2.0, (nu - 1) / 2.0])
    out = {
        "shape": shape,
        "center": _pair(f"{where}.center", centre, lo=-1e6, hi=1e6),
        "softness": _checks.number(f"{where}.softness", e.get("softness", 1.0), lo=0, lo_open=True, hi=1e6),
    }
    if shape == "rect":
        if "radius" in e:
            raise ParameterTypeError(f"{where}: 'radius' belongs to shape 'disc'; a rect takes 'size'")
        if "size" not in e:
            raise ParameterError(f"{where}: a rect needs 'size' = [height, width] (pixels)")
        out["size"] = _pair(f"{where}.size", e["size"], lo=0, lo_open=True, hi=1e6)
    else:
        if "size" in e:
            raise ParameterTypeError(f"{where}: 'size' belongs to shape 'rect'; a disc takes 'radius'")
        if "radius" not in e:
            raise ParameterError(f"{where}: a disc needs 'radius' (pixels)")
        out["radius"] = _checks.number(f"{where}.radius", e["radius"], lo=0, lo_open=True, hi=1e6)
    return out


def _extent_alpha(ext: dict | None, v0: np.ndarray, u0: np.ndarray) -> np.ndarray | float:
    """Coverage in [0, 1] of the extent at layer coordinates ``(v0, u0)`` (broadcastable)."""
    if ext is None:
        return 1.0
    cv, cu = ext["center"]
    if ext["shape"] == "rect":
        h, w = ext["size"]
        inside = np.minimum(h / 2.0 - np.abs(v0 - cv), w / 2.0 - np.abs(u0 - cu))
    else:
        inside = ext["radius"] - np.hypot(v0 - cv, u0 - cu)
    return np.clip(inside / ext["softness"] + 0.5, 0.0, 1.0)


# --------------------------------------------------------------------------------------
# layers
# --------------------------------------------------------------------------------------

_COMMON = ("type", "name", "color", "opacity", "depth")
_TEXTURE = {"seed": None, "mean": 0.5, "contrast": 0.2, "beta": 1.0, "cutoff": 0.4, "components": 256}


@dataclass(frozen=True)
class LayerType:
    """A layer type: its keys, a checker (spec -> validated params) and a renderer."""

    name: str
    keys: tuple[str, ...]
    check: Callable[[str, Mapping[str, Any], Grid, int], dict]
    render: Callable[[dict, Grid, _Compositor, int], None]
    doc: str = ""


def _check_common(where: str, d: Mapping[str, Any], grid: Grid, ranged: bool, ordered: bool = True) -> dict:
    """Keys every layer shares; resolves slope <-> depth through the physical geometry."""
    out = {
        "name": _string(f"{where}.name", d.get("name", "")),
        "color": _channels_value(f"{where}.color", d.get("color", 1.0), grid.channels, lo=0, hi=1e3),
        "opacity": _checks.number(f"{where}.opacity", d.get("opacity", 1.0), lo=0, hi=1),
    }
    depth = d.get("depth")
    phys = grid.geometry is not None
    if ranged:
        if depth is not None and phys:
            raise ParameterError(
                f"{where}: 'depth' is only for scenes without a physical geometry; here depth "
                "follows each pixel's slope"
            )
        out["slope_range"] = _pair(
            f"{where}.slope_range", d["slope_range"], ordered=ordered, lo=-_MAX_SLOPE, hi=_MAX_SLOPE
        )
    elif phys and "depth" in d:
        if "slope" in d:
            raise ParameterError(f"{where}: give 'slope' or 'depth', not both (the geometry relates them)")
        z = _checks.number(f"{where}.depth", depth, lo=0, lo_open=True)
        out["slope"] = _checks.number(f"{where}.slope (from depth {z:g})", slope_from_depth(z, grid.geometry),
                                      lo=-_MAX_SLOPE, hi=_MAX_SLOPE)
        depth = None  # the geometry gives it back exactly from the slope
    else:
        if "slope" not in d:
            raise ParameterError(f"{where}: missing required key 'slope' (pixels per camera step)")
        out["slope"] = _checks.number(f"{where}.slope", d["slope"], lo=-_MAX_SLOPE, hi=_MAX_SLOPE)
    out["depth"] = None if depth is None else _checks.number(f"{where}.depth", depth, lo=0, lo_open=True)
    return out


def _check_texture(where: str, d: Mapping[str, Any], index: int) -> dict:
    t = {k: d.get(k, v) for k, v in _TEXTURE.items()}
    return {
        "seed": _seed(f"{where}.seed", index if t["seed"] is None else t["seed"]),
        "mean": _checks.number(f"{where}.mean", t["mean"], lo=0, hi=1),
        "contrast": _checks.number(f"{where}.contrast", t["contrast"], lo=0, hi=10),
        "beta": _checks.number(f"{where}.beta", t["beta"], lo=0, hi=4),
        "cutoff": _checks.number(f"{where}.cutoff", t["cutoff"], lo=0, lo_open=True, hi=0.5, hi_open=True),
        "components": _checks.number(f"{where}.components", t["components"], lo=1, hi=4096, integer=True),
    }


def _layer_rng(kind: str, seed: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(_key(kind),)))


def _key(name: str) -> int:
    """A stable integer for a name (``hash`` is salted per process; crc32 is not)."""
    return zlib.crc32(name.encode("utf-8"))


def _shift_maps(grid: Grid, slope: float):
    """``p, q, r, w`` of :func:`_texture_views` for a fronto-parallel plane at ``slope``."""
    dt, ds = grid.offsets()
    q = np.broadcast_to(-slope * dt[:, None], grid.views).astype(np.float64)
    w = np.broadcast_to(-slope * ds[None, :], grid.views).astype(np.float64)
    return np.zeros(grid.views), q, np.ones(grid.views), w


def _layer_coords(grid: Grid, p, q, r, w, swap: bool):
    """Full ``(v0, u0)`` layer coordinates of every sample, shapes broadcastable to 4D."""
    nv, nu = grid.size
    a = np.arange(nu if swap else nv, dtype=np.float64)
    b = np.arange(nv if swap else nu, dtype=np.float64)
    P, Q, R, W = (x[:, :, None, None] for x in (p, q, r, w))
    if swap:  # a = u along the last axis, b = v along the third
        return R * b[:, None] + W, a[None, :] + P * b[:, None] + Q
    return a[:, None] + P * b[None, :] + Q, R * b[None, :] + W


def _paint_texture(params: dict, grid: Grid, comp: _Compositor, layer: int, maps, swap: bool,
                   slope, extra=None) -> None:
    """Composite a textured layer seen through the per-view maps ``(p, q, r, w)``."""
    tex_p = params["texture"]
    tex = _make_texture(_layer_rng("texture", tex_p["seed"]), tex_p["components"], tex_p["beta"], tex_p["cutoff"])
    na, nb = (grid.size[1], grid.size[0]) if swap else grid.size
    value = tex_p["mean"] + tex_p["contrast"] * _texture_views(tex, na, nb, *maps, swap)
    if extra is not None:
        value += extra
    value = value.astype(np.float32)
    alpha = np.full(value.shape, params["opacity"], dtype=np.float32)
    if params["extent"] is not None:
        alpha *= _extent_alpha(params["extent"], *_layer_coords(grid, *maps, swap))
    comp.over(_ALL, value[..., None] * params["color"].astype(np.float32), alpha,
              np.broadcast_to(slope, value.shape), layer)


def _check_plane(where, d, grid, index):
    out = _check_common(where, d, grid, ranged=False)
    out["texture"] = _check_texture(where, d, index)
    out["extent"] = _check_extent(f"{where}.extent", d.get("extent"), grid)
    return out


def _render_plane(params, grid, comp, layer):
    _paint_texture(params, grid, comp, layer, _shift_maps(grid, params["slope"]), False, params["slope"])


def _check_specular(where, d, grid, index):
    out = _check_plane(where, d, grid, index)
    tc, sc = grid.centre
    out["highlight"] = _checks.number(f"{where}.highlight", d.get("highlight", 0.5), lo=-10, hi=10)
    out["peak"] = _pair(f"{where}.peak", d.get("peak", [tc, sc]), lo=-1e3, hi=1e3)
    out["width"] = _checks.number(f"{where}.width", d.get("width", 1.0), lo=0, lo_open=True, hi=1e3)
    return out


def _render_specular(params, grid, comp, layer):
    t = np.arange(grid.views[0])[:, None] - params["peak"][0]
    s = np.arange(grid.views[1])[None, :] - params["peak"][1]
    lobe = params["highlight"] * np.exp(-(t**2 + s**2) / (2.0 * params["width"] ** 2))
    _paint_texture(params, grid, comp, layer, _shift_maps(grid, params["slope"]), False, params["slope"],
                   extra=lobe[:, :, None, None])


def _check_tilted(where, d, grid, index):
    if "slope_range" not in d:
        raise ParameterError(f"{where}: missing required key 'slope_range' = [slope at the first pixel, at the last]")
    out = _check_common(where, d, grid, ranged=True, ordered=False)  # [at pixel 0, at the last pixel]
    out["axis"] = _checks.choice(f"{where}.axis", d.get("axis", "u"), ("u", "v"))
    out["texture"] = _check_texture(where, d, index)
    out["extent"] = _check_extent(f"{where}.extent", d.get("extent"), grid)
    a, b = out["slope_range"]
    n = grid.size[1] if out["axis"] == "u" else grid.size[0]
    gradient = 0.0 if n == 1 else (b - a) / (n - 1)
    da, db = grid.offsets() if out["axis"] == "u" else grid.offsets()[::-1]
    stretch = 1.0 + gradient * db  # along the warped axis, per view
    if np.any(stretch <= 0):
        raise ParameterError(
            f"{where}: slope_range {list(d['slope_range'])} folds the plane over itself in the outer "
            "views (1 + gradient * view offset <= 0); use a smaller slope change across the image"
        )
    worst = out["texture"]["cutoff"] * math.sqrt(1 + (gradient * np.abs(da).max()) ** 2) / stretch.min()
    if worst >= 0.5:
        raise ParameterError(
            f"{where}: with slope_range {list(d['slope_range'])} the texture's cutoff "
            f"{out['texture']['cutoff']:g} is compressed to {worst:.3g} cycles/pixel in some view, "
            "beyond Nyquist (0.5); lower 'cutoff' or the slope change"
        )
    return out


def _tilted_maps(grid: Grid, a: float, gradient: float, axis: str):
    """Inverse affine map of a plane whose slope is ``a + gradient * x0`` along ``axis``.

    Along ``u``: ``u = u0 + m(u0) ds`` gives ``u0 = (u - a ds) / (1 + g ds)`` and then
    ``v0 = v - m(u0) dt``; along ``v`` the roles of ``(t, v)`` and ``(s, u)`` swap.
    """
    dt, ds = grid.offsets()
    # DA: view offsets along the plain axis, DB: along the warped one, shaped (Nt, Ns)
    DA, DB = (dt[:, None], ds[None, :]) if axis == "u" else (ds[None, :], dt[:, None])
    r = 1.0 / (1.0 + gradient * DB)
    w = -a * DB * r
    p = -gradient * DA * r
    q = -a * DA - gradient * DA * w
    return tuple(np.broadcast_to(x, grid.views).astype(np.float64) for x in (p, q, r, w))


def _render_tilted(params, grid, comp, layer):
    a, b = params["slope_range"]
    axis = params["axis"]
    n = grid.size[1] if axis == "u" else grid.size[0]
    gradient = 0.0 if n == 1 else (b - a) / (n - 1)
    maps = _tilted_maps(grid, a, gradient, axis)
    v0, u0 = _layer_coords(grid, *maps, swap=axis == "v")
    slope = a + gradient * (u0 if axis == "u" else v0)
    _paint_texture(params, grid, comp, layer, maps, axis == "v", slope)


def _check_checkerboard(where, d, grid, index):
    out = _check_common(where, d, grid, ranged=False)
    nv, nu = grid.size
    out["square"] = _checks.number(f"{where}.square", d.get("square", 8.0), lo=1, hi=1e6)
    out["origin"] = _pair(f"{where}.origin", d.get("origin", [(nv - 1) / 2.0, (nu - 1) / 2.0]), lo=-1e6, hi=1e6)
    out["white"] = _checks.number(f"{where}.white", d.get("white", 0.9), lo=0, hi=1)
    out["black"] = _checks.number(f"{where}.black", d.get("black", 0.1), lo=0, hi=1)
    out["cutoff"] = _checks.number(f"{where}.cutoff", d.get("cutoff", 0.45), lo=0, lo_open=True, hi=0.5, hi_open=True)
    if 1.0 / (2.0 * out["square"]) > out["cutoff"]:
        raise ParameterError(
            f"{where}: square {out['square']:g} px has its fundamental above cutoff {out['cutoff']:g}"
        )
    out["extent"] = _check_extent(f"{where}.extent", d.get("extent"), grid)
    return out


def _square_wave(x: np.ndarray, square: float, cutoff: float) -> np.ndarray:
    """Band-limited square wave of period ``2 square``: +1 on ``[0, square)``, -1 after.

    Its Fourier series keeps the odd harmonics up to ``cutoff`` cycles/pixel, weighted by the
    Lanczos sigma factors to tame the Gibbs overshoot.
    """
    kmax = int(math.floor(cutoff * 2.0 * square))
    k = np.arange(1, kmax + 1, 2, dtype=np.float64)
    sigma = np.sinc(k / (kmax + 2))
    terms = (4.0 / math.pi) * (sigma / k)[:, None] * np.sin(math.pi * k[:, None] * np.ravel(x)[None, :] / square)
    return terms.sum(axis=0).reshape(np.shape(x))


def _render_checkerboard(params, grid, comp, layer):
    dt, ds = grid.offsets()
    m = params["slope"]
    nv, nu = grid.size
    ov, ou = params["origin"]
    v0 = np.arange(nv)[None, :] - m * dt[:, None] - ov  # (Nt, Nv)
    u0 = np.arange(nu)[None, :] - m * ds[:, None] - ou  # (Ns, Nu)
    sq, cut = params["square"], params["cutoff"]
    pattern = _square_wave(v0, sq, cut)[:, None, :, None] * _square_wave(u0, sq, cut)[None, :, None, :]
    mid, amp = (params["white"] + params["black"]) / 2.0, (params["white"] - params["black"]) / 2.0
    value = mid + amp * pattern
    colour = value[..., None] * params["color"]
    alpha = params["opacity"] * np.broadcast_to(
        _extent_alpha(params["extent"], (v0 + ov)[:, None, :, None], (u0 + ou)[None, :, None, :]), value.shape
    )
    comp.over(_ALL, colour, alpha, np.full(value.shape, m), layer)


def checker_masks(params: dict, grid: Grid, view: tuple[int, int], margin: float | None = None):
    """Ideal white and black squares of a checkerboard layer in one view, away from edges.

    Parameters
    ----------
    params : dict
        The validated checkerboard layer (``Scene.layers[i]``).
    view : (int, int)
        ``(t, s)``.
    margin : float, optional
        Pixels kept clear of every square edge (default a quarter square, at least 1).

    Returns
    -------
    white, black : ndarray of bool, shape (Nv, Nu)
    """
    dt, ds = grid.offsets()
    m = params["slope"]
    sq = params["square"]
    margin = max(1.0, sq / 4.0) if margin is None else margin
    ov, ou = params["origin"]
    v0 = np.arange(grid.size[0]) - m * dt[view[0]] - ov
    u0 = np.arange(grid.size[1]) - m * ds[view[1]] - ou

    def axis(x):
        pos = np.mod(x, 2.0 * sq)
        sign = np.where(pos < sq, 1, -1)
        edge = np.minimum(np.mod(x, sq), sq - np.mod(x, sq))
        return sign, edge > margin

    sv, okv = axis(v0)
    su, oku = axis(u0)
    ok = okv[:, None] & oku[None, :]
    ext = _extent_alpha(params["extent"], (v0 + ov)[:, None], (u0 + ou)[None, :])
    ok &= np.broadcast_to(np.asarray(ext) >= 1.0, ok.shape)
    sign = sv[:, None] * su[None, :]
    return ok & (sign > 0), ok & (sign < 0)


def _check_particles(where, d, grid, index):
    if "slope_range" not in d:
        raise ParameterError(f"{where}: missing required key 'slope_range' = [low, high]")
    out = _check_common(where, d, grid, ranged=True)
    if ("count" in d) == ("density" in d):
        raise ParameterError(f"{where}: give exactly one of 'count' (particles) or 'density' (per pixel)")
    if "count" in d:
        out["count"] = _checks.number(f"{where}.count", d["count"], lo=0, hi=1e5, integer=True)
        out["density"] = None
    else:
        out["density"] = _checks.number(f"{where}.density", d["density"], lo=0, hi=1)
        out["count"] = None
    out["radius"] = _range_or_number(f"{where}.radius", d.get("radius", [1.0, 3.0]), lo=0, lo_open=True, hi=1e3)
    out["intensity"] = _range_or_number(f"{where}.intensity", d.get("intensity", [0.6, 1.0]), lo=0, hi=1)
    out["shape"] = _checks.choice(f"{where}.shape", d.get("shape", "disc"), ("disc", "blob"))
    out["seed"] = _seed(f"{where}.seed", d.get("seed", index))
    return out


#: Edge blur of a particle disc (pixels, Gaussian std): an erf edge this smooth is nearly
#: band-limited, so a disc's centroid lands within 1e-3 px of its exact subpixel position.
_EDGE = 0.6


def _render_particles(params, grid, comp, layer):
    """Each particle is a disc (or Gaussian blob of std radius/2) at its own slope, far to near."""
    rng = _layer_rng("particles", params["seed"])
    (m1, m2), (r1, r2), (i1, i2) = params["slope_range"], params["radius"], params["intensity"]
    nv, nu = grid.size
    dt, ds = grid.offsets()
    reach = max(abs(m1), abs(m2)) * max(abs(dt).max(), abs(ds).max()) + r2 + 1.0
    lo_v, hi_v, lo_u, hi_u = -reach, nv - 1 + reach, -reach, nu - 1 + reach
    count = params["count"]
    if count is None:  # density counts per pixel of the whole region any view can see
        count = int(round(params["density"] * (hi_v - lo_v) * (hi_u - lo_u)))
    pv = rng.uniform(lo_v, hi_v, count)
    pu = rng.uniform(lo_u, hi_u, count)
    pm = rng.uniform(m1, m2, count)
    pr = rng.uniform(r1, r2, count)
    pi = rng.uniform(i1, i2, count)
    half = int(math.ceil(r2 * 1.5 if params["shape"] == "blob" else r2 + 4.0 * _EDGE)) + 1
    off = np.arange(-half, half + 1)
    for j in np.argsort(-pm, kind="stable"):  # larger slope = farther: paint it first
        cv = pv[j] + pm[j] * dt  # (Nt,)
        cu = pu[j] + pm[j] * ds  # (Ns,)
        iv = np.floor(cv).astype(int)[:, None] + off  # (Nt, P)
        iu = np.floor(cu).astype(int)[:, None] + off  # (Ns, P)
        okv, oku = (iv >= 0) & (iv < nv), (iu >= 0) & (iu < nu)
        if not (okv.any() and oku.any()):
            continue
        d2 = (iv - cv[:, None])[:, None, :, None] ** 2 + (iu - cu[:, None])[None, :, None, :] ** 2
        if params["shape"] == "disc":
            a = 0.5 * special.erfc((np.sqrt(d2) - pr[j]) / (math.sqrt(2.0) * _EDGE))
        else:
            a = np.exp(-d2 / (2.0 * (pr[j] / 2.0) ** 2))
        a = params["opacity"] * a * (okv[:, None, :, None] & oku[None, :, None, :])
        sel = a > 0
        if not sel.any():
            continue
        T, S, A, B = np.nonzero(sel)
        idx = (T, S, iv[T, A], iu[S, B])
        comp.over(idx, np.full((T.size, 1), pi[j]) * params["color"], a[sel], pm[j], layer)


_SLOPED = ("slope",)
_TEX_KEYS = tuple(_TEXTURE)

#: Layer types by name.
LAYERS: dict[str, LayerType] = {
    "plane": LayerType(
        "plane", _COMMON + _SLOPED + _TEX_KEYS + ("extent",), _check_plane, _render_plane,
        "Textured Lambertian fronto-parallel plane at 'slope' (or 'depth' with a physical geometry). "
        "Texture: seed, mean (0.5), contrast (std, 0.2), beta (amplitude spectrum 1/f**beta, 1.0), "
        "cutoff (cycles/px, 0.4), components (256). Optional color (per channel), opacity, extent "
        "{shape='rect'|'disc', center=[v,u], size=[h,w] | radius, softness=1} in the layer's own pixels.",
    ),
    "tilted": LayerType(
        "tilted", _COMMON + ("slope_range", "axis") + _TEX_KEYS + ("extent",), _check_tilted, _render_tilted,
        "Textured plane whose slope varies linearly along 'axis' ('u' or 'v') of its own coordinates: "
        "slope_range = [slope at pixel 0, slope at the last pixel]. Texture and extent as for 'plane'.",
    ),
    "checkerboard": LayerType(
        "checkerboard", _COMMON + _SLOPED + ("square", "origin", "white", "black", "cutoff", "extent"),
        _check_checkerboard, _render_checkerboard,
        "Band-limited checkerboard at 'slope': square (px, 8), origin=[v,u] (a square corner, "
        "default the image centre), white (0.9), black (0.1), cutoff (cycles/px, 0.45), extent.",
    ),
    "particles": LayerType(
        "particles", _COMMON + ("slope_range", "count", "density", "radius", "intensity", "shape", "seed"),
        _check_particles, _render_particles,
        "Opaque discs (erf edge of std 0.6 px) or Gaussian blobs, each at its own slope uniform in slope_range=[lo,hi]: "
        "count or density (per pixel), radius (px, number or [lo,hi], [1,3]), intensity "
        "(number or [lo,hi], [0.6,1]), shape ('disc'|'blob'), seed, color, opacity.",
    ),
    "specular": LayerType(
        "specular", _COMMON + _SLOPED + _TEX_KEYS + ("extent", "highlight", "peak", "width"),
        _check_specular, _render_specular,
        "Non-Lambertian plane: a 'plane' plus highlight * exp(-|(t,s) - peak|^2 / (2 width^2)), "
        "a brightness that changes from view to view (peak in view indices, default the centre).",
    ),
}


# --------------------------------------------------------------------------------------
# effects
# --------------------------------------------------------------------------------------

Streams = Callable[[str], np.random.Generator]


@dataclass(frozen=True, eq=False)
class Context:
    """What an effect may know about the scene besides the signal.

    Attributes
    ----------
    grid : Grid
    slopes : ndarray (Nt, Ns, Nv, Nu), float32
        Slope of the visible surface (NaN where only the background shows).
    visible : ndarray (Nt, Ns, Nv, Nu), int16
        Index of the visible layer (-1: background).
    layer_depths : tuple of (float or None)
        Each layer's ``depth`` key (None: from its slope through ``grid.geometry``).
    """

    grid: Grid
    slopes: np.ndarray
    visible: np.ndarray
    layer_depths: tuple

    def depth(self) -> np.ndarray:
        """Distance of the visible surface per sample, float64; ``inf`` for the background."""
        z = np.full(self.slopes.shape, np.inf)
        for i, d in enumerate(self.layer_depths):
            sel = self.visible == i
            if not sel.any():
                continue
            if d is not None:
                z[sel] = d
            else:
                z[sel] = depth_from_slope(self.slopes[sel].astype(np.float64), self.grid.geometry)
        return z


@dataclass(frozen=True)
class Effect:
    """An effect type: its keys with defaults (``None``: required), a checker and the model.

    ``apply(x, params, streams, ctx)`` gets the signal ``x`` (Nt, Ns, Nv, Nu, C) float32 and
    returns the new one; ``streams(component)`` gives the random generator of one noise
    component of this effect occurrence.
    """

    name: str
    defaults: Mapping[str, Any]
    check: Callable[[str, dict, Grid], dict]
    apply: Callable[[np.ndarray, dict, Streams, Context], np.ndarray]
    doc: str = ""


def _check_gaussian(where, d, grid):
    return {
        "sigma": _channels_value(f"{where}.sigma", d["sigma"], grid.channels, lo=0, hi=100),
        "clip": _checks.boolean(f"{where}.clip", d["clip"]),
    }


def _apply_gaussian(x, p, streams, ctx):
    noise = streams("noise").standard_normal(x.shape, dtype=np.float32)
    out = x + noise * p["sigma"].astype(np.float32)
    return np.clip(out, 0.0, 1.0, out=out) if p["clip"] else out


def _check_lowlight(where, d, grid):
    levels = d["levels"]
    return {
        "photons": _checks.number(f"{where}.photons", d["photons"], lo=0, lo_open=True, hi=1e9),
        "read_noise": _checks.number(f"{where}.read_noise", d["read_noise"], lo=0, hi=1e9),
        "gain": _checks.number(f"{where}.gain", d["gain"], lo=0, lo_open=True, hi=1e6),
        "levels": None if levels == 0 else _checks.number(f"{where}.levels", levels, lo=2, hi=2**24, integer=True),
        "salt_pepper": _checks.number(f"{where}.salt_pepper", d["salt_pepper"], lo=0, hi=1),
    }


def _apply_lowlight(x, p, streams, ctx):
    """Fig. 14 camera: shot noise, read noise, gain, saturation, quantization, salt and pepper.

    Expected electrons are ``photons * x`` (``x`` clipped at 0); Poisson shot noise, then
    Gaussian read noise of ``read_noise`` electrons; the digital value ``gain * e / photons``
    (full scale 1 at gain 1) saturates to [0, 1], is quantized to ``levels`` levels, and a
    fraction ``salt_pepper`` of samples becomes 0 or 1 with equal odds.
    """
    photons = p["photons"]
    electrons = streams("shot").poisson(photons * np.maximum(x, 0.0).astype(np.float64))
    if p["read_noise"] > 0:
        electrons = electrons + p["read_noise"] * streams("read").standard_normal(x.shape)
    y = np.clip(p["gain"] * electrons / photons, 0.0, 1.0)
    if p["levels"] is not None:
        q = p["levels"] - 1
        y = np.round(y * q) / q
    if p["salt_pepper"] > 0:
        rng = streams("salt_pepper")
        hit = rng.random(x.shape) < p["salt_pepper"]
        salt = rng.random(x.shape) < 0.5
        y = np.where(hit, salt.astype(np.float64), y)
    return y.astype(np.float32)


def _check_backscatter(where, d, grid):
    out = {
        "attenuation": _channels_value(f"{where}.attenuation", d["attenuation"], grid.channels, lo=0, hi=1e6),
        "veil": _channels_value(f"{where}.veil", d["veil"], grid.channels, lo=0, hi=1),
    }
    return out


def _apply_backscatter(x, p, streams, ctx):
    """Turbid medium: ``x exp(-c z) + veil (1 - exp(-c z))`` with ``z`` the surface's distance."""
    c = p["attenuation"]
    if not np.any(c > 0):
        return x
    z = ctx.depth()[..., None]
    with np.errstate(invalid="ignore"):
        att = np.where(c > 0, np.exp(-c * z), 1.0)  # c = 0 and z = inf: no medium, no loss
    return (x * att + p["veil"] * (1.0 - att)).astype(np.float32)


def _check_vignetting(where, d, grid):
    return {
        "strength": _checks.number(f"{where}.strength", d["strength"], lo=0, hi=1),
        "power": _checks.number(f"{where}.power", d["power"], lo=0, lo_open=True, hi=100),
        "view_strength": _checks.number(f"{where}.view_strength", d["view_strength"], lo=0, hi=1),
    }


def _apply_vignetting(x, p, streams, ctx):
    """Gain ``(1 - strength rho^power)(1 - view_strength sigma^2)``.

    ``rho`` is the pixel's distance from the image centre over the corner's distance, and
    ``sigma`` the view's distance from the grid centre over the corner view's: outer views of
    a lenslet camera are darker as well as more vignetted.
    """
    grid = ctx.grid
    nv, nu = grid.size
    yv = np.arange(nv) - (nv - 1) / 2.0
    xu = np.arange(nu) - (nu - 1) / 2.0
    rho = np.hypot(yv[:, None], xu[None, :]) / max(math.hypot((nv - 1) / 2.0, (nu - 1) / 2.0), 1e-12)
    dt, ds = grid.offsets()
    sig = np.hypot(dt[:, None], ds[None, :]) / max(math.hypot(abs(dt).max(), abs(ds).max()), 1e-12)
    gain = (1.0 - p["strength"] * rho**p["power"])[None, None] * (1.0 - p["view_strength"] * sig**2)[:, :, None, None]
    return (x * gain[..., None]).astype(np.float32)


#: Effect types by name.
EFFECTS: dict[str, Effect] = {
    "gaussian": Effect(
        "gaussian", {"sigma": None, "clip": False}, _check_gaussian, _apply_gaussian,
        "Additive white Gaussian noise: sigma (fraction of full scale, scalar or per channel); "
        "clip (false) clips the result to [0, 1].",
    ),
    "lowlight": Effect(
        "lowlight", {"photons": None, "read_noise": 0.0, "gain": 1.0, "levels": 0, "salt_pepper": 0.0},
        _check_lowlight, _apply_lowlight,
        "Low-light camera (Fig. 14): photons (electrons at full scale), read_noise (electrons), gain, "
        "levels (quantization levels, e.g. 2**bits; 0 = none), salt_pepper (density in [0, 1]).",
    ),
    "backscatter": Effect(
        "backscatter", {"attenuation": None, "veil": None}, _check_backscatter, _apply_backscatter,
        "Turbid medium (Figs. 22-24): attenuation c (per unit depth) and veil B_inf (scalar or per "
        "channel); each pixel's depth comes from its visible layer's 'depth' or the geometry.",
    ),
    "vignetting": Effect(
        "vignetting", {"strength": 0.3, "power": 2.0, "view_strength": 0.0}, _check_vignetting, _apply_vignetting,
        "Radial falloff: strength (at the image corner), power, view_strength (extra falloff of the "
        "outer views, as in lenslet cameras). No randomness.",
    ),
}


def _effect_streams(seed: int, name: str, occurrence: int) -> Streams:
    def streams(component: str) -> np.random.Generator:
        key = (_key(name), occurrence, _key(component))
        return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))

    return streams


# --------------------------------------------------------------------------------------
# the scene
# --------------------------------------------------------------------------------------

_SCENE_KEYS = ("name", "description", "seed", "background", "geometry", "layers", "effects")


@dataclass(frozen=True, eq=False)
class Scene:
    """A validated scene. Build it with :meth:`from_dict`, :meth:`from_toml` or :func:`load_scene`.

    Attributes
    ----------
    grid : Grid
    layers : tuple of (str, dict)
        ``(type, validated parameters)``, back to front.
    effects : tuple of (str, dict)
        ``(type, validated parameters)``, in the order they apply.
    background : ndarray (C,)
    seed : int
        Default render seed.
    name, description : str
    spec : dict
        The spec it was built from (a deep copy), for :meth:`to_dict` and provenance.
    """

    grid: Grid
    layers: tuple
    effects: tuple
    background: np.ndarray
    seed: int = 0
    name: str = ""
    description: str = ""
    spec: dict = field(default_factory=dict, repr=False, compare=False)

    @classmethod
    def from_dict(cls, spec: Mapping[str, Any]) -> Scene:
        """Validate a scene spec (the structure of the TOML file) and build the scene.

        Raises
        ------
        ParameterTypeError
            An unknown key (the message lists the allowed ones) or a value of the wrong type.
        ParameterError
            A missing required key or a value out of range.
        """
        spec = _table("scene", spec)
        _keys("scene", spec, _SCENE_KEYS, required=("geometry",))
        grid = _check_grid(spec["geometry"])
        layers = _check_list("layers", spec.get("layers", []), lambda w, d, i: _check_layer(w, d, grid, i))
        effects = _check_list("effects", spec.get("effects", []), lambda w, d, i: _check_effect(w, d, grid))
        if any(kind == "backscatter" for kind, _ in effects):
            _check_depths(layers, grid)
        return cls(
            grid=grid,
            layers=tuple(layers),
            effects=tuple(effects),
            background=_channels_value("background", spec.get("background", 0.0), grid.channels, lo=0, hi=1),
            seed=_seed("seed", spec.get("seed", 0)),
            name=_string("name", spec.get("name", "")),
            description=_string("description", spec.get("description", "")),
            spec=copy.deepcopy(dict(spec)),
        )

    @classmethod
    def from_toml(cls, path: str | os.PathLike) -> Scene:
        """Read a scene from a TOML file (see the module docstring for the format)."""
        return cls.from_dict(_read_toml(Path(path)))

    def to_dict(self) -> dict:
        """The spec this scene was built from (a copy)."""
        return copy.deepcopy(self.spec)

    @property
    def shape(self) -> tuple[int, int, int, int, int]:
        """``(Nt, Ns, Nv, Nu, C)`` of a render."""
        return self.grid.shape


def _check_list(section: str, items: Any, check) -> list:
    if not isinstance(items, (list, tuple)):
        raise ParameterTypeError(f"{section} must be a list of tables ([[{section}]]), got {type(items).__name__}")
    return [check(f"{section}[{i}]", _table(f"{section}[{i}]", d), i) for i, d in enumerate(items)]


def _check_layer(where: str, d: Mapping[str, Any], grid: Grid, index: int) -> tuple[str, dict]:
    if "type" not in d:
        raise ParameterError(f"{where}: missing required key 'type' (one of {', '.join(LAYERS)})")
    kind = _checks.choice(f"{where}.type", d["type"], LAYERS)
    lt = LAYERS[kind]
    where = f"{where} ({kind})"
    _keys(where, d, lt.keys)
    return kind, lt.check(where, d, grid, index)


def _check_effect(where: str, d: Mapping[str, Any], grid: Grid) -> tuple[str, dict]:
    if "type" not in d:
        raise ParameterError(f"{where}: missing required key 'type' (one of {', '.join(EFFECTS)})")
    kind = _checks.choice(f"{where}.type", d["type"], EFFECTS)
    eff = EFFECTS[kind]
    where = f"{where} ({kind})"
    _keys(where, d, ("type", *eff.defaults), required=[k for k, v in eff.defaults.items() if v is None])
    merged = {**eff.defaults, **{k: v for k, v in d.items() if k != "type"}}
    return kind, eff.check(where, merged, grid)


def _check_depths(layers: list, grid: Grid, purpose: str = "the backscatter effect") -> None:
    """Every layer needs a distance: its 'depth' key or, from its slope, the physical geometry."""
    for i, (kind, p) in enumerate(layers):
        if p["depth"] is not None:
            continue
        if grid.geometry is None:
            raise ParameterError(
                f"layers[{i}] ({kind}): {purpose} needs its distance: give the layer a "
                "'depth', or give [geometry] spacing, focal and pitch"
            )
        try:
            depth_from_slope(np.asarray(_layer_slopes(kind, p), dtype=np.float64), grid.geometry)
        except ParameterError as exc:
            raise ParameterError(f"layers[{i}] ({kind}): {exc}") from None


def _read_toml(path: Path) -> dict:
    if not path.is_file():
        raise InputFileNotFoundError(f"scene file not found: {path}")
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise FormatError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise FormatError(f"{path}: not valid TOML (not UTF-8 text: {exc.reason} at byte {exc.start})") from None


def _scene_dir():
    return resources.files("gpulf") / "scenes"


def builtin_scenes() -> list[str]:
    """Names of the scenes shipped with gpulf (``gpulf/scenes/*.toml``)."""
    return sorted(p.name[:-5] for p in _scene_dir().iterdir() if p.name.endswith(".toml"))


def load_scene(source: str | os.PathLike | Mapping[str, Any] | Scene) -> Scene:
    """A :class:`Scene` from a dict, a TOML path, or the name of a built-in scene.

    A string that is not an existing file but names a built-in scene (``"demo"``,
    see :func:`builtin_scenes`) loads that scene.
    """
    if isinstance(source, Scene):
        return source
    if isinstance(source, Mapping):
        return Scene.from_dict(source)
    if not isinstance(source, (str, os.PathLike)):
        raise ParameterTypeError(f"scene must be a dict, a path or a built-in name, got {type(source).__name__}")
    path = Path(source)
    if not path.exists() and isinstance(source, str) and source in builtin_scenes():
        res = _scene_dir() / f"{source}.toml"
        with resources.as_file(res) as real:
            return Scene.from_toml(real)
    if not path.exists():
        raise InputFileNotFoundError(
            f"scene file not found: {path} (nor a built-in scene: {', '.join(builtin_scenes())})"
        )
    return Scene.from_toml(path)


def _merge(base: dict, over: Mapping[str, Any]) -> dict:
    """Deep-merge tables; any other value (lists included) replaces the base's."""
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) else copy.deepcopy(v)
    return out


def demo_scene(**overrides: Any) -> Scene:
    """The built-in demo scene (``gpulf/scenes/demo.toml``), with top-level keys overridden.

    Tables merge key by key and lists replace: ``demo_scene(geometry={"size": [64, 64]})``
    keeps the demo's views; ``demo_scene(effects=[])`` renders it without noise.
    """
    with resources.as_file(_scene_dir() / "demo.toml") as real:
        spec = _read_toml(real)
    return Scene.from_dict(_merge(spec, overrides))


# --------------------------------------------------------------------------------------
# rendering
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Rendered:
    """A rendered scene.

    Attributes
    ----------
    clean : ndarray (Nt, Ns, Nv, Nu, C), float32
        The noiseless light field, in [0, 1].
    observed : ndarray (Nt, Ns, Nv, Nu, C), float32
        After the scene's effects (unclipped Gaussian noise may leave [0, 1]).
    slopes : ndarray (Nt, Ns, Nv, Nu), float32
        Ground truth: slope of the visible surface (NaN where only the background shows).
    visible : ndarray (Nt, Ns, Nv, Nu), int16
        Index of the visible layer (-1: background).
    scene : Scene
    seed : int
        The seed the effects drew with.
    meta : dict
        ``layer_names``; ``checker_masks``: for each checkerboard layer index, the
        ``(white, black)`` boolean masks (Nv, Nu) of the centre view where it is visible,
        clear of square edges (for :func:`gpulf.metrics.cnr`).
    """

    clean: np.ndarray
    observed: np.ndarray
    slopes: np.ndarray
    visible: np.ndarray
    scene: Scene
    seed: int
    meta: dict = field(default_factory=dict)

    def depth(self) -> np.ndarray:
        """Distance of the visible surface per sample (``inf`` for the background), float64.

        Needs a ``depth`` on every layer or a physical geometry (else ``ParameterError``).
        """
        _check_depths(list(self.scene.layers), self.scene.grid, "a depth map")
        return _context(self.scene, self.slopes, self.visible).depth()

    def lightfield(self, which: str = "observed") -> LightField:
        """A :class:`~gpulf.lightfield.LightField` of the observed (or clean) samples.

        ``meta["slopes"]`` holds the centre view's ground-truth slope map (Nv, Nu).
        """
        which = _checks.choice("which", which, ("observed", "clean"))
        data = self.observed if which == "observed" else self.clean
        ct, cs = ((n - 1) // 2 for n in self.scene.grid.views)
        meta = {"source": f"gpulf.simulate scene {self.scene.name!r}", "seed": self.seed,
                "slopes": self.slopes[ct, cs], "scene": self.scene.to_dict()}
        return LightField(data=data, geometry=self.scene.grid.geometry, meta=meta)


def _context(scene: Scene, slopes: np.ndarray, visible: np.ndarray) -> Context:
    return Context(scene.grid, slopes, visible, tuple(p["depth"] for _, p in scene.layers))


def render(scene: Scene | Mapping[str, Any] | str | os.PathLike, seed: int | None = None) -> Rendered:
    """Render a scene: composite its layers, then apply its effects in order.

    Parameters
    ----------
    scene : Scene, dict, path or built-in name
        See :func:`load_scene`.
    seed : int >= 0, optional
        Seed of the effects' noise (default: the scene's ``seed`` key, else 0). Textures and
        particles come from their layers' own ``seed`` keys, so one scene rendered with two
        seeds differs only in its noise.

    Returns
    -------
    Rendered
    """
    scene = load_scene(scene)
    seed = scene.seed if seed is None else _seed("seed", seed)
    grid = scene.grid
    comp = _Compositor(grid, scene.background)
    for i, (kind, params) in enumerate(scene.layers):
        LAYERS[kind].render(params, grid, comp, i)
    clean = np.clip(comp.colour, 0.0, 1.0)
    ctx = _context(scene, comp.slopes, comp.visible)
    observed = _run_effects(clean, scene.effects, seed, ctx)
    if observed is clean:
        observed = clean.copy()
    return Rendered(clean=clean, observed=observed, slopes=comp.slopes, visible=comp.visible, scene=scene,
                    seed=seed, meta=_meta(scene, comp.visible))


def _run_effects(x: np.ndarray, effects, seed: int, ctx: Context) -> np.ndarray:
    """Apply validated ``(type, params)`` effects in order, each on its own seed streams."""
    seen: dict[str, int] = {}
    for kind, params in effects:
        k = seen.get(kind, 0)
        seen[kind] = k + 1
        x = EFFECTS[kind].apply(x, params, _effect_streams(seed, kind, k), ctx)
    return x


@dataclass(frozen=True, eq=False)
class _DepthMap(Context):
    """A context whose depth is a given per-sample map: a capture has no layers to ask."""

    depth_map: np.ndarray | None = None

    def depth(self) -> np.ndarray:
        return self.depth_map


def _sample_map(name: str, value: Any, shape4: tuple[int, ...]) -> np.ndarray:
    """A per-sample map given for the centre view (Nv, Nu) or for every view (Nt, Ns, Nv, Nu)."""
    a = np.asarray(value)
    if a.dtype.kind not in "biuf":
        raise ParameterTypeError(f"{name} must be a real numeric array, got dtype {a.dtype}")
    if a.shape not in (shape4[2:], shape4):
        raise ParameterError(
            f"{name} must have shape (Nv, Nu) = {shape4[2:]} or (Nt, Ns, Nv, Nu) = {shape4}, got {a.shape}"
        )
    return np.broadcast_to(a.astype(np.float64), shape4)


def _capture_depth(shape4, geometry: Geometry | None, slopes, depth) -> np.ndarray:
    """Per-sample distance for the backscatter effect, from ``depth`` or ``slopes`` + geometry."""
    if depth is not None:
        if slopes is not None:
            raise ParameterError("apply_effects: give depth or slopes (with a geometry), not both")
        z = _sample_map("depth", depth, shape4)
        if np.isnan(z).any() or np.any(z <= 0):
            raise ParameterError(
                f"depth must be > 0 (inf for open water), got range [{np.nanmin(z):g}, {np.nanmax(z):g}]"
                + (" and NaN" if np.isnan(z).any() else "")
            )
        return z
    if slopes is None or geometry is None:
        raise ParameterError(
            "apply_effects: the backscatter effect needs each sample's distance: pass depth=, or "
            "slopes= together with a geometry (geometry= or a LightField's)"
        )
    m = _sample_map("slopes", slopes, shape4)
    finite = np.isfinite(m)
    z = np.full(shape4, np.inf)
    z[finite] = depth_from_slope(m[finite], geometry)  # NaN slope: background at infinity
    return z


def apply_effects(
    lf: np.ndarray | LightField,
    effects,
    seed: int = 0,
    *,
    slopes=None,
    depth=None,
    geometry: Geometry | None = None,
) -> np.ndarray:
    """Apply scene effects (noise, low light, backscatter, vignetting) to an existing light field.

    The effects are those of a scene's ``[[effects]]`` (:data:`EFFECTS`), validated the same
    way and drawing from the same per-effect streams as :func:`render`: for a render ``r`` of
    a scene whose layers give depths, ``apply_effects(r.clean, effects, r.seed,
    depth=r.depth())`` equals ``r.observed``. This is how a real capture is degraded in a
    controlled way.

    Parameters
    ----------
    lf : array_like (Nt, Ns, Nv, Nu, C) or (Nt, Ns, Nv, Nu), or LightField
        Linear intensity, nominally in [0, 1] (integers are scaled by their type's maximum).
        A LightField's geometry is used when ``geometry`` is not given.
    effects : sequence of dict
        Effect specs, each with its ``type`` (e.g. ``{"type": "gaussian", "sigma": 0.2}``);
        per-channel values have C entries. All are checked before any effect runs.
    seed : int >= 0
        Render seed of the effects' noise.
    slopes : array_like (Nv, Nu) or (Nt, Ns, Nv, Nu), optional
        Slope (pixels per camera step) of the visible surface, NaN for open background at
        infinity. A (Nv, Nu) map (e.g. ground truth of the centre view) serves every view,
        ignoring parallax. With a geometry it gives the distances of the backscatter effect.
    depth : array_like (Nv, Nu) or (Nt, Ns, Nv, Nu), optional
        Distance of the visible surface per sample, > 0, in the unit of the effects'
        attenuation (``inf``: open water). Instead of ``slopes``.
    geometry : Geometry, optional
        Camera geometry relating slope and depth.

    Returns
    -------
    ndarray, the input's shape, float32
        A new array, also when ``effects`` is empty.

    Raises
    ------
    ParameterTypeError, ParameterError
        A bad effect spec (unknown key, value out of range), a map of the wrong shape, or a
        backscatter effect without ``depth`` or ``slopes`` and a geometry.
    """
    if isinstance(lf, LightField):
        geometry = lf.geometry if geometry is None else geometry
        lf = lf.data
    x, was_4d = _checks.lightfield(lf)
    x = x.astype(np.float32, copy=False)
    seed = _seed("seed", seed)
    if geometry is not None and not isinstance(geometry, Geometry):
        raise ParameterTypeError(f"geometry must be a gpulf.geometry.Geometry, got {type(geometry).__name__}")
    nt, ns, nv, nu, nc = x.shape
    grid = Grid(views=(nt, ns), size=(nv, nu), channels=nc, geometry=geometry)
    checked = _check_list("effects", effects, lambda w, d, i: _check_effect(w, d, grid))
    shape4 = x.shape[:4]
    z = None
    if any(kind == "backscatter" for kind, _ in checked):
        z = _capture_depth(shape4, geometry, slopes, depth)
    m = np.broadcast_to(np.float32(np.nan), shape4) if slopes is None else _sample_map("slopes", slopes, shape4)
    visible = np.where(np.isfinite(m), np.int16(0), np.int16(-1))  # layer 0: the capture itself
    ctx = _DepthMap(grid, m, visible, (None,), depth_map=z)
    out = _run_effects(x, checked, seed, ctx)
    if out is x:  # no effect changed it: never hand back (a view of) the caller's array
        out = out.copy()
    return out[..., 0] if was_4d else out


def _meta(scene: Scene, visible: np.ndarray) -> dict:
    ct, cs = ((n - 1) // 2 for n in scene.grid.views)
    masks = {}
    for i, (kind, params) in enumerate(scene.layers):
        if kind == "checkerboard":
            white, black = checker_masks(params, scene.grid, (ct, cs))
            shown = visible[ct, cs] == i
            masks[i] = (white & shown, black & shown)
    return {"layer_names": [p["name"] for _, p in scene.layers], "checker_masks": masks}


def _layer_slopes(kind: str, params: dict) -> tuple[float, float]:
    return tuple(sorted(params["slope_range"])) if "slope_range" in params else (params["slope"],) * 2


def focus_target(scene: Scene | Mapping[str, Any] | str | os.PathLike, slope_range=None) -> Scene:
    """The ideal result of volumetric focus: the scene's in-range layers, without effects.

    A layer stays if its slope (or slope range) meets ``slope_range`` (default the scene's
    ``geometry.slope_range``); the others (occluders, distractors) and every effect go.
    ``render(focus_target(scene)).clean`` is the reference a focus filter is scored against.
    """
    scene = load_scene(scene)
    if slope_range is None:
        if scene.grid.slope_range is None:
            raise ParameterError("focus_target: the scene has no geometry.slope_range; pass slope_range")
        lo, hi = scene.grid.slope_range
    else:
        lo, hi = _pair("slope_range", slope_range, ordered=True, lo=-_MAX_SLOPE, hi=_MAX_SLOPE)
    spec = scene.to_dict()
    kept = []
    for d, (kind, p) in zip(spec.get("layers", []), scene.layers):
        m1, m2 = _layer_slopes(kind, p)
        if m2 >= lo and m1 <= hi:
            seed = p["texture"]["seed"] if "texture" in p else p.get("seed")
            kept.append(d if seed is None else {**d, "seed": seed})  # defaults follow the index
    spec["layers"] = kept
    spec["effects"] = []
    spec["name"] = f"{scene.name} (in focus)"
    return Scene.from_dict(spec)


def plane_lf(shape, slope: float, seed: int = 0, **texture: Any) -> np.ndarray:
    """A textured Lambertian plane at ``slope``, rendered exactly (no noise).

    Parameters
    ----------
    shape : (Nt, Ns, Nv, Nu) or (Nt, Ns, Nv, Nu, C)
        A 4-tuple returns a 4D array, a 5-tuple (C = 1 or 3) a 5D one.
    slope : float
        Pixels per camera step.
    seed : int
        Texture seed.
    **texture
        Texture keys of a 'plane' layer: mean, contrast, beta, cutoff, components, color.

    Returns
    -------
    ndarray, float32, in [0, 1]
    """
    try:
        n = len(shape)
    except TypeError:
        raise ParameterTypeError(f"shape must be a 4- or 5-tuple, got {shape!r}") from None
    if n not in (4, 5):
        raise ParameterError(f"shape must have 4 (t, s, v, u) or 5 (t, s, v, u, c) entries, got {shape!r}")
    shp = _checks.shape("shape", shape, n)
    _checks.no_unknown("plane_lf", texture, ("mean", "contrast", "beta", "cutoff", "components", "color"))
    spec = {
        "geometry": {"views": list(shp[:2]), "size": list(shp[2:4]), "channels": shp[4] if n == 5 else 1},
        "layers": [{"type": "plane", "slope": slope, "seed": seed, **texture}],
    }
    clean = render(Scene.from_dict(spec)).clean
    return clean if n == 5 else clean[..., 0]
