"""Synthetic light fields: declarative scenes, exact subpixel rendering, camera effects.

A scene (a dict, a TOML file or a JSON file of the same structure) describes the camera
grid, a stack of layers from back to front and an ordered list of effects (docs/design.md;
the paper's Sections 6-7). ``docs/scenes.md`` documents every key with its unit and default;
in brief::

    name = "example"
    seed = 0                       # default render seed: drives the effects' noise only
    background = 0.0               # colour where no layer covers a pixel (at infinity)

    [geometry]
    views = [9, 9]                 # (Nt, Ns)
    size = [128, 128]              # (Nv, Nu) pixels
    channels = 1                   # 1 or 3
    slope_range = [-0.1, 1.5]      # the slopes in focus: what a focus filter should keep
    # optional physical geometry (gpulf.geometry.Geometry): spacing, focal, pitch, focus_depth

    [[layers]]                     # back to front
    type = "plane"
    slope = 1.4
    seed = 3

    [[effects]]                    # applied in this order
    type = "gaussian"
    sigma = 0.2

Layer types (:data:`LAYERS`) and effect types (:data:`EFFECTS`) describe their keys in
their ``doc`` attributes; unknown keys are a :class:`~gpulf.errors.ParameterTypeError` that
names the allowed ones, and every value is range-checked when the :class:`Scene` is built,
before anything renders.

Rendering is exact at subpixel slopes: a texture is a band-limited sum of sinusoids
evaluated analytically at each view's exact coordinates (no interpolation and no rounding);
an affine warp (a tilted plane, a plane seen through a refracting patch) keeps each sinusoid
separable in ``(v, u)``, so every view is one matrix product. A checkerboard is its
band-limited (truncated, Lanczos-weighted) Fourier series; particles and extents are
anti-aliased edges at exact subpixel positions.

Slopes follow docs/design.md: a point at slope ``m`` appears at ``u = u0 + m (s - sc)``,
``v = v0 + m (t - tc)``, ``sc = (Ns-1)/2``, ``tc = (Nt-1)/2``; ``(v0, u0)`` are a layer's own
coordinates, those it has in a (virtual) view at the grid centre. Larger slopes are farther
away (:mod:`gpulf.geometry`).

Effects come in two stages. The medium (``backscatter``: turbid water, :mod:`gpulf.medium`)
acts on the light of each layer before layers are composited, at that layer's own depth, so
a far layer seen past a semi-transparent particle or an anti-aliased edge keeps its own
attenuation; it must be listed before the camera effects (noise, low light, quantisation,
vignetting), which act in order on the composited light field.

What a focus filter is scored against, :attr:`Rendered.reference`, is defined here once:
the layers in focus (a layer whose slope or slope range meets ``geometry.slope_range``) as
the camera would record them without what focus should reject, noise (and quantisation),
the layers out of focus and the light the water scatters, but with the deterministic part
of the chain kept: the water's attenuation of each layer, the low-light camera's gain and
saturation, vignetting.

Randomness: each layer's texture or particle draws come from its own ``seed`` key (part of
the scene; default: the layer's index), the effects' draws from the render seed. Each
effect's generator is ``numpy.random.SeedSequence(seed, spawn_key=(crc32(type), k,
crc32(component)))`` for the ``k``-th effect of that type and each of its noise components
(shot, read, salt and pepper get separate streams, so a signal-dependent Poisson draw never
shifts the others). Adding, removing or reordering effects of other types therefore leaves an
effect's draws bit for bit unchanged; an effect that is not listed is never called and
draws nothing, and the deterministic effects (the medium, quantisation, vignetting) create
no generator at all.
"""

from __future__ import annotations

import copy
import json
import math
import numbers
import os
import time
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import special

from . import _checks, medium, metrics, scenes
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


def _texture_views(tex: _Texture, na: int, nb: int, p, q, r, w, swap: bool, scale: float = 1.0) -> np.ndarray:
    """Evaluate a texture in every view under an axis-separable affine map.

    In view ``(t, s)`` the pixel ``(a, b)`` shows the texture at ``a0 = scale a + p b + q``,
    ``b0 = r b + w`` (``p, q, r, w`` arrays of shape (Nt, Ns), ``scale`` the same in every
    view). The argument of each sinusoid is then a sum of a term in ``a`` and a term in
    ``b``, so ``cos(A + B) = cos A cos B - sin A sin B`` makes each view one matrix product.
    ``swap=False``: ``(a, b) = (v, u)``; ``swap=True``: ``(a, b) = (u, v)`` (the result is
    still returned as ``(Nt, Ns, Nv, Nu)``).

    Returns
    -------
    ndarray, shape (Nt, Ns, Nv, Nu), float64
    """
    fa, fb = (tex.fu, tex.fv) if swap else (tex.fv, tex.fu)
    k = fa.size
    a = _TWO_PI * scale * fa[:, None] * np.arange(na)[None, :]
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

_ALL = (slice(None),) * 4


class _Light:
    """The scene's medium effects, applied to the light of each layer as it is composited.

    ``light(colour, idx, slope, layer)`` returns the light reaching the camera and its
    attenuated part alone (for the reference); the depth of the samples comes from the
    layer's ``depth`` key or from ``slope`` through the geometry (``layer = -1``: the
    background, at infinity), their rays from ``idx`` when an effect asks for them.
    """

    def __init__(self, effects, grid: Grid, layers):
        self.effects = effects  # [(index in the scene's effects, type, params)]
        self.grid = grid
        self.depths = tuple(p["depth"] for _, p in layers)
        self.seconds = [0.0] * len(effects)

    def depth(self, slope, layer: int):
        if layer < 0:
            return math.inf
        if self.depths[layer] is not None:
            return self.depths[layer]
        return depth_from_slope(slope, self.grid.geometry)

    def __call__(self, colour, idx, slope, layer: int):
        z = self.depth(slope, layer)
        rays = _rays(self.grid, idx)
        lit = att = colour
        for i, (_, kind, p) in enumerate(self.effects):
            t0 = time.perf_counter()
            eff = EFFECTS[kind]
            lit = eff.apply(lit, p, z, rays)
            att = eff.reference(att, p, z)
            self.seconds[i] += time.perf_counter() - t0
        return lit, att


def _rays(grid: Grid, idx) -> Callable[[], tuple]:
    """The rays of the samples ``idx`` (``_ALL`` or index arrays), computed when first asked."""
    cache = []

    def rays():
        if not cache:
            if idx is _ALL:
                nt, ns, nv, nu = grid.shape[:4]
                tsvu = (np.arange(nt)[:, None, None, None], np.arange(ns)[None, :, None, None],
                        np.arange(nv)[None, None, :, None], np.arange(nu)[None, None, None, :])
            else:
                tsvu = idx
            cache.append(medium.rays(grid.geometry, grid.views, grid.size, *tsvu))
        return cache[0]

    return rays


class _Compositor:
    """Back-to-front "over" compositing of three light fields, with the ground truth.

    ``clean`` composites every layer as it is; ``lit`` (only with a medium) each layer's light
    after the medium; ``ref`` (only with a focus range) the layers in ``kept`` after the
    medium's attenuation alone. Per sample it also keeps the slope and layer index of the
    contributor with the largest weight ``alpha_k prod_{j in front of k} (1 - alpha_j)`` (the
    background counts as a contributor of alpha 1 behind everything). Adding a layer scales
    every earlier weight by the same ``1 - alpha``, so a running maximum is exact.
    """

    def __init__(self, grid: Grid, background: np.ndarray, light: _Light | None, kept: frozenset | None,
                 layers=()):
        self.grid, self.background, self.light, self.kept, self.layers = grid, background, light, kept, layers
        nt, ns, nv, nu, nc = grid.shape
        bg = np.broadcast_to(background.astype(np.float32), grid.shape)
        self.clean = bg.copy()
        self.lit = None
        ref = bg
        if light is not None:
            lit, ref = light(bg, _ALL, math.nan, -1)
            self.lit = np.broadcast_to(np.asarray(lit, np.float32), grid.shape).copy()
        self.ref = None if kept is None else np.broadcast_to(np.asarray(ref, np.float32), grid.shape).copy()
        self.best = np.ones((nt, ns, nv, nu), dtype=np.float32)
        self.slopes = np.full((nt, ns, nv, nu), np.nan, dtype=np.float32)
        self.visible = np.full((nt, ns, nv, nu), -1, dtype=np.int16)

    def over(self, idx, colour, alpha, slope, layer: int, reference=None) -> None:
        """Composite ``colour`` (..., C) with ``alpha`` (...) at ``slope`` over the samples ``idx``.

        ``reference`` replaces ``colour`` in the reference (a refracting patch passes what it
        shows of the layers in focus).
        """
        alpha = np.asarray(alpha, dtype=np.float32)
        keep = np.float32(1) - alpha
        a, k = alpha[..., None], keep[..., None]
        colour = np.clip(np.asarray(colour, np.float32), 0.0, 1.0)  # a surface's radiance
        self.clean[idx] = self.clean[idx] * k + colour * a
        ref = colour if reference is None else reference
        if self.light is not None:
            lit, ref = self.light(colour, idx, slope, layer)
            self.lit[idx] = self.lit[idx] * k + np.asarray(lit, np.float32) * a
        if self.ref is not None and layer in self.kept:
            self.ref[idx] = self.ref[idx] * k + np.asarray(ref, np.float32) * a
        best = self.best[idx] * keep
        win = (alpha >= best) & (alpha > 0)
        self.best[idx] = np.where(win, alpha, best)
        self.slopes[idx] = np.where(win, np.asarray(slope, np.float32), self.slopes[idx])
        self.visible[idx] = np.where(win, np.int16(layer), self.visible[idx])

    @property
    def light_field(self) -> np.ndarray:
        """The light reaching the camera."""
        return self.clean if self.lit is None else self.lit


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
    """A layer type: its keys, a checker (spec -> validated params) and a renderer.

    ``render(params, grid, comp, layer, lens)`` composites the layer; ``lens`` is None, or
    the refracting patch the layer is seen through (only for the types in :data:`REFRACTED`).
    """

    name: str
    keys: tuple[str, ...]
    check: Callable[[str, Mapping[str, Any], Grid, int], dict]
    render: Callable[..., None]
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
        if "slope" in d:
            raise ParameterError(f"{where}: give 'slope' or 'slope_range', not both")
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


@dataclass(frozen=True)
class _Lens:
    """A thin refracting patch at ``slope``: a ray crossing it at ``(v_l, u_l)`` of its own
    coordinates leaves towards the camera offset ``(dt, ds) + power ((v_l, u_l) - center)``."""

    slope: float
    power: float
    center: tuple[float, float]

    def squeeze(self, m: float) -> float:
        """``A = 1 + (m_l - m) power``: a layer at slope ``m`` appears magnified ``1 / A``."""
        return 1.0 + (self.slope - m) * self.power

    def apparent(self, m: float) -> float:
        """The slope at which a plane at slope ``m`` behind the patch appears through it."""
        return self.slope - (self.slope - m) / self.squeeze(m)


def _plane_maps(grid: Grid, slope: float, lens: _Lens | None = None):
    """``(p, q, r, w), scale`` of :func:`_texture_views` for a fronto-parallel plane at ``slope``.

    Directly, ``(v0, u0) = (v - m dt, u - m ds)``. Through a lens at slope ``m_l`` (lens
    coordinates ``v_l = v - m_l dt``, refracted offset ``dt' = dt + k (v_l - c_v)``) the
    plane is met at ``v0 = v_l + (m_l - m) dt' = A v + (m_l - m - A m_l) dt - (m_l - m) k c_v``
    with ``A`` = :meth:`_Lens.squeeze`, and likewise along ``u``.
    """
    dt, ds = grid.offsets()
    if lens is None:
        a, ct, cs = 1.0, -slope, -slope
        ov = ou = 0.0
    else:
        a = lens.squeeze(slope)
        ct = cs = lens.slope - slope - a * lens.slope
        ov, ou = (-(lens.slope - slope) * lens.power * c for c in lens.center)
    q = np.broadcast_to(ct * dt[:, None] + ov, grid.views).astype(np.float64)
    w = np.broadcast_to(cs * ds[None, :] + ou, grid.views).astype(np.float64)
    return (np.zeros(grid.views), q, np.full(grid.views, a), w), a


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


def _layer_coords(grid: Grid, p, q, r, w, swap: bool, scale: float = 1.0):
    """Full ``(v0, u0)`` layer coordinates of every sample, shapes broadcastable to 4D."""
    nv, nu = grid.size
    a = np.arange(nu if swap else nv, dtype=np.float64)
    b = np.arange(nv if swap else nu, dtype=np.float64)
    P, Q, R, W = (x[:, :, None, None] for x in (p, q, r, w))
    if swap:  # a = u along the last axis, b = v along the third
        return R * b[:, None] + W, scale * a[None, :] + P * b[:, None] + Q
    return scale * a[:, None] + P * b[None, :] + Q, R * b[None, :] + W


def _gradient(params: dict, grid: Grid) -> float:
    """Slope change per pixel of a tilted surface along its axis."""
    a, b = params["slope_range"]
    n = grid.size[1] if params["axis"] == "u" else grid.size[0]
    return 0.0 if n == 1 else (b - a) / (n - 1)


def _surface(params: dict, grid: Grid, lens: _Lens | None = None):
    """How a flat layer (fronto-parallel at ``slope``, or tilted over ``slope_range``) maps
    onto the views: ``maps, swap, scale, slope``, ``slope`` a number or a per-sample array
    (broadcastable to 4D) of the slope it appears at."""
    if "slope_range" not in params:
        maps, scale = _plane_maps(grid, params["slope"], lens)
        return maps, False, scale, params["slope"] if lens is None else lens.apparent(params["slope"])
    a, axis = params["slope_range"][0], params["axis"]
    gradient = _gradient(params, grid)
    maps = _tilted_maps(grid, a, gradient, axis)
    v0, u0 = _layer_coords(grid, *maps, swap=axis == "v")
    return maps, axis == "v", 1.0, a + gradient * (u0 if axis == "u" else v0)


def _view_offsets(grid: Grid, lens: _Lens | None):
    """``(dt, ds)`` each sample's ray leaves towards, shapes broadcastable to 4D: the view's
    own offset, or through a lens the refracted one."""
    dt, ds = grid.offsets()
    dt, ds = dt[:, None, None, None], ds[None, :, None, None]
    if lens is None:
        return dt, ds
    nv, nu = grid.size
    v_l = np.arange(nv)[None, None, :, None] - lens.slope * dt
    u_l = np.arange(nu)[None, None, None, :] - lens.slope * ds
    return dt + lens.power * (v_l - lens.center[0]), ds + lens.power * (u_l - lens.center[1])


def _paint_texture(params: dict, grid: Grid, comp: _Compositor, layer: int, lens: _Lens | None, extra=None) -> None:
    """Composite a textured layer (:func:`_surface`), plus ``extra`` (broadcastable to 4D)."""
    maps, swap, scale, slope = _surface(params, grid, lens)
    tex_p = params["texture"]
    tex = _make_texture(_layer_rng("texture", tex_p["seed"]), tex_p["components"], tex_p["beta"], tex_p["cutoff"])
    na, nb = (grid.size[1], grid.size[0]) if swap else grid.size
    value = tex_p["mean"] + tex_p["contrast"] * _texture_views(tex, na, nb, *maps, swap, scale)
    if extra is not None:
        value += extra
    value = value.astype(np.float32)
    alpha = np.full(value.shape, params["opacity"], dtype=np.float32)
    if params["extent"] is not None:
        alpha *= _extent_alpha(params["extent"], *_layer_coords(grid, *maps, swap, scale))
    comp.over(_ALL, value[..., None] * params["color"].astype(np.float32), alpha,
              np.broadcast_to(slope, value.shape), layer)


def _check_plane(where, d, grid, index):
    out = _check_common(where, d, grid, ranged=False)
    out["texture"] = _check_texture(where, d, index)
    out["extent"] = _check_extent(f"{where}.extent", d.get("extent"), grid)
    return out


def _render_textured(params, grid, comp, layer, lens=None):
    """A plane or a tilted plane."""
    _paint_texture(params, grid, comp, layer, lens)


def _check_specular(where, d, grid, index):
    out = _check_plane(where, d, grid, index)
    tc, sc = grid.centre
    out["highlight"] = _checks.number(f"{where}.highlight", d.get("highlight", 0.5), lo=-10, hi=10)
    out["peak"] = _pair(f"{where}.peak", d.get("peak", [tc, sc]), lo=-1e3, hi=1e3)
    out["width"] = _checks.number(f"{where}.width", d.get("width", 1.0), lo=0, lo_open=True, hi=1e3)
    return out


def _render_specular(params, grid, comp, layer, lens=None):
    dt, ds = _view_offsets(grid, lens)
    tc, sc = grid.centre
    t, s = tc + dt - params["peak"][0], sc + ds - params["peak"][1]
    lobe = params["highlight"] * np.exp(-(t**2 + s**2) / (2.0 * params["width"] ** 2))
    _paint_texture(params, grid, comp, layer, lens, extra=lobe)


def _check_ramp(where: str, d, grid: Grid, out: dict, cutoff: float) -> None:
    """The axis of a tilted surface, and that its slope ramp neither folds it over itself
    nor compresses a pattern of frequency ``cutoff`` beyond Nyquist in any view."""
    out["axis"] = _checks.choice(f"{where}.axis", d.get("axis", "u"), ("u", "v"))
    gradient = _gradient(out, grid)
    da, db = grid.offsets() if out["axis"] == "u" else grid.offsets()[::-1]
    stretch = 1.0 + gradient * db  # along the warped axis, per view
    if np.any(stretch <= 0):
        raise ParameterError(
            f"{where}: slope_range {list(d['slope_range'])} folds the plane over itself in the outer "
            "views (1 + gradient * view offset <= 0); use a smaller slope change across the image"
        )
    worst = cutoff * math.sqrt(1 + (gradient * np.abs(da).max()) ** 2) / stretch.min()
    if worst >= 0.5:
        raise ParameterError(
            f"{where}: with slope_range {list(d['slope_range'])} the pattern's cutoff "
            f"{cutoff:g} is compressed to {worst:.3g} cycles/pixel in some view, "
            "beyond Nyquist (0.5); lower 'cutoff' or the slope change"
        )


def _check_tilted(where, d, grid, index):
    if "slope_range" not in d:
        raise ParameterError(f"{where}: missing required key 'slope_range' = [slope at the first pixel, at the last]")
    out = _check_common(where, d, grid, ranged=True, ordered=False)  # [at pixel 0, at the last pixel]
    out["texture"] = _check_texture(where, d, index)
    out["extent"] = _check_extent(f"{where}.extent", d.get("extent"), grid)
    _check_ramp(where, d, grid, out, out["texture"]["cutoff"])
    return out


def _check_checkerboard(where, d, grid, index):
    tilted = "slope_range" in d
    out = _check_common(where, d, grid, ranged=tilted, ordered=False)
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
    if tilted:
        _check_ramp(where, d, grid, out, out["cutoff"])
    elif "axis" in d:
        raise ParameterError(f"{where}: 'axis' belongs to a tilted checkerboard (one with 'slope_range')")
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


def _render_checkerboard(params, grid, comp, layer, lens=None):
    maps, swap, scale, slope = _surface(params, grid, lens)
    v0, u0 = _layer_coords(grid, *maps, swap, scale)
    ov, ou = params["origin"]
    sq, cut = params["square"], params["cutoff"]
    pattern = _square_wave(v0 - ov, sq, cut) * _square_wave(u0 - ou, sq, cut)
    mid, amp = (params["white"] + params["black"]) / 2.0, (params["white"] - params["black"]) / 2.0
    value = np.broadcast_to(mid + amp * pattern, grid.shape[:4])
    alpha = params["opacity"] * np.broadcast_to(_extent_alpha(params["extent"], v0, u0), value.shape)
    comp.over(_ALL, value[..., None] * params["color"], alpha, np.broadcast_to(slope, value.shape), layer)


def checker_masks(params: dict, grid: Grid, view: tuple[int, int], margin: float | None = None):
    """Ideal white and black squares of a checkerboard layer in one view, away from edges.

    Parameters
    ----------
    params : dict
        The validated checkerboard layer (``Scene.layers[i]``), flat or tilted.
    view : (int, int)
        ``(t, s)``.
    margin : float, optional
        Pixels (of the layer's own coordinates) kept clear of every square edge (default a
        quarter square, at least 1).

    Returns
    -------
    white, black : ndarray of bool, shape (Nv, Nu)
    """
    sq = params["square"]
    margin = max(1.0, sq / 4.0) if margin is None else margin
    maps, swap, scale, _ = _surface(params, grid)
    v0, u0 = (np.broadcast_to(c, grid.shape[:4])[view] for c in _layer_coords(grid, *maps, swap, scale))
    ov, ou = params["origin"]

    def axis(x):
        pos = np.mod(x, 2.0 * sq)
        sign = np.where(pos < sq, 1, -1)
        edge = np.minimum(np.mod(x, sq), sq - np.mod(x, sq))
        return sign, edge > margin

    sv, okv = axis(v0 - ov)
    su, oku = axis(u0 - ou)
    ok = okv & oku & (np.broadcast_to(_extent_alpha(params["extent"], v0, u0), v0.shape) >= 1.0)
    sign = sv * su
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


def _render_particles(params, grid, comp, layer, lens=None):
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


def _check_refractor(where, d, grid, index):
    out = _check_common(where, d, grid, ranged=False)
    if d.get("extent") is None:
        raise ParameterError(f"{where}: a refractor needs an 'extent' (its outline)")
    out["extent"] = _check_extent(f"{where}.extent", d["extent"], grid)
    out["power"] = _checks.number(f"{where}.power", d.get("power", 0.02), lo=-1, hi=1)
    out["center"] = _pair(f"{where}.center", d.get("center", out["extent"]["center"]), lo=-1e6, hi=1e6)
    return out


def _render_refractor(params, grid, comp, layer, lens=None):
    """The layers behind, re-rendered as seen through the patch, composited within its extent."""
    lens = _Lens(params["slope"], params["power"], params["center"])
    behind = comp.layers[:layer]
    kept = None
    if comp.kept is not None:  # what the patch shows is in focus if it appears in focus
        kept = frozenset(j for j, (_, p) in enumerate(behind)
                         if _meets(comp.grid.slope_range, (lens.apparent(p["slope"]),) * 2))
    sub = _Compositor(grid, comp.background, None, kept, behind)
    for j, (kind, p) in enumerate(behind):
        LAYERS[kind].render(p, grid, sub, j, lens)
    own, _ = _plane_maps(grid, params["slope"])  # the patch's own coordinates
    alpha = params["opacity"] * np.broadcast_to(_extent_alpha(params["extent"], *_layer_coords(grid, *own, False)),
                                                grid.shape[:4])
    tint = params["color"].astype(np.float32)
    comp.over(_ALL, sub.clean * tint, alpha, sub.slopes, layer, reference=None if sub.ref is None else sub.ref * tint)


#: Layer types a refracting patch can show behind it (their maps stay affine through it).
REFRACTED = ("plane", "specular", "checkerboard")

_SLOPED = ("slope",)
_TEX_KEYS = tuple(_TEXTURE)

#: Layer types by name.
LAYERS: dict[str, LayerType] = {
    "plane": LayerType(
        "plane", _COMMON + _SLOPED + _TEX_KEYS + ("extent",), _check_plane, _render_textured,
        "Textured Lambertian fronto-parallel plane at 'slope' (or 'depth' with a physical geometry). "
        "Texture: seed, mean (0.5), contrast (std, 0.2), beta (amplitude spectrum 1/f**beta, 1.0), "
        "cutoff (cycles/px, 0.4), components (256). Optional color (per channel), opacity, extent "
        "{shape='rect'|'disc', center=[v,u], size=[h,w] | radius, softness=1} in the layer's own pixels.",
    ),
    "tilted": LayerType(
        "tilted", _COMMON + ("slope_range", "axis") + _TEX_KEYS + ("extent",), _check_tilted, _render_textured,
        "Textured plane whose slope varies linearly along 'axis' ('u' or 'v') of its own coordinates: "
        "slope_range = [slope at pixel 0, slope at the last pixel]. Texture and extent as for 'plane'.",
    ),
    "checkerboard": LayerType(
        "checkerboard", _COMMON + ("slope", "slope_range", "axis", "square", "origin", "white", "black", "cutoff",
                                   "extent"),
        _check_checkerboard, _render_checkerboard,
        "Band-limited checkerboard at 'slope', or tilted like 'tilted' (slope_range, axis): square (px, 8), "
        "origin=[v,u] (a square corner, default the image centre), white (0.9), black (0.1), cutoff "
        "(cycles/px, 0.45), extent.",
    ),
    "particles": LayerType(
        "particles", _COMMON + ("slope_range", "count", "density", "radius", "intensity", "shape", "seed"),
        _check_particles, _render_particles,
        "Opaque discs (erf edge of std 0.6 px) or Gaussian blobs, each at its own slope uniform in "
        "slope_range=[lo,hi]: "
        "count or density (per pixel), radius (px, number or [lo,hi], [1,3]), intensity "
        "(number or [lo,hi], [0.6,1]), shape ('disc'|'blob'), seed, color, opacity.",
    ),
    "specular": LayerType(
        "specular", _COMMON + _SLOPED + _TEX_KEYS + ("extent", "highlight", "peak", "width"),
        _check_specular, _render_specular,
        "Non-Lambertian plane: a 'plane' plus highlight * exp(-|(t,s) - peak|^2 / (2 width^2)), "
        "a brightness that changes from view to view (peak in view indices, default the centre).",
    ),
    "refractor": LayerType(
        "refractor", _COMMON + _SLOPED + ("extent", "power", "center"), _check_refractor, _render_refractor,
        "Thin refracting patch (a lens) at 'slope' within 'extent' (required): the layers behind it "
        "(plane, specular, checkerboard) are seen through it, a ray crossing it at (v_l, u_l) bent by "
        "power * ((v_l, u_l) - center) camera steps (power per pixel, 0.02; center default the extent's). "
        "A plane at slope m behind appears magnified 1/A at slope m_l - (m_l - m)/A, A = 1 + (m_l - m) power. "
        "color tints what it shows.",
    ),
}

# --------------------------------------------------------------------------------------
# effects
# --------------------------------------------------------------------------------------

Streams = Callable[[str], np.random.Generator]


@dataclass(frozen=True, eq=False)
class Context:
    """What a camera effect may know about the scene besides the signal.

    Attributes
    ----------
    grid : Grid
    slopes : ndarray (Nt, Ns, Nv, Nu), float32
        Slope of the visible surface (NaN where only the background shows).
    visible : ndarray (Nt, Ns, Nv, Nu), int16
        Index of the visible layer (-1: background).
    """

    grid: Grid
    slopes: np.ndarray
    visible: np.ndarray


#: The default of an effect key that has none: the scene must give it.
REQUIRED = type("Required", (), {"__repr__": lambda self: "REQUIRED"})()

@dataclass(frozen=True)
class Effect:
    """An effect type: its keys with defaults (:data:`REQUIRED`: no default), a checker and the model.

    A ``camera`` effect's ``apply(x, params, streams, ctx)`` gets the signal ``x`` (Nt, Ns,
    Nv, Nu, C) float32 and returns the new one; ``streams(component)`` gives the random
    generator of one noise component of this effect occurrence. A ``medium`` effect's
    ``apply(colour, params, z, rays)`` gets one layer's light (..., C) at depths ``z``
    (broadcastable to ...), ``rays()`` their rays (:func:`gpulf.medium.rays`).

    ``reference`` is the part of the effect that :attr:`Rendered.reference` keeps, with the
    same arguments but no streams (``None``: the effect is left out of it entirely, as noise is).
    """

    name: str
    defaults: Mapping[str, Any]
    check: Callable[[str, dict, Grid], dict]
    apply: Callable[..., np.ndarray]
    doc: str = ""
    stage: str = "camera"
    reference: Callable[..., np.ndarray] | None = None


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
    return {
        "photons": _checks.number(f"{where}.photons", d["photons"], lo=0, lo_open=True, hi=1e9),
        "read_noise": _checks.number(f"{where}.read_noise", d["read_noise"], lo=0, hi=1e9),
        "gain": _checks.number(f"{where}.gain", d["gain"], lo=0, lo_open=True, hi=1e6),
        "salt_pepper": _checks.number(f"{where}.salt_pepper", d["salt_pepper"], lo=0, hi=1),
    }


def _apply_lowlight(x, p, streams, ctx):
    """Fig. 14 camera: shot noise, read noise, gain, saturation, salt and pepper.

    Expected electrons are ``photons * x`` (``x`` clipped at 0); Poisson shot noise, then
    Gaussian read noise of ``read_noise`` electrons; the digital value ``gain * e / photons``
    (full scale 1 at gain 1) saturates to [0, 1], and a fraction ``salt_pepper`` of samples
    becomes 0 or 1 with equal odds. Quantisation is the ``quantise`` effect after it.
    """
    photons = p["photons"]
    electrons = streams("shot").poisson(photons * np.maximum(x, 0.0).astype(np.float64))
    if p["read_noise"] > 0:
        electrons = electrons + p["read_noise"] * streams("read").standard_normal(x.shape)
    y = np.clip(p["gain"] * electrons / photons, 0.0, 1.0)
    if p["salt_pepper"] > 0:
        rng = streams("salt_pepper")
        hit = rng.random(x.shape) < p["salt_pepper"]
        salt = rng.random(x.shape) < 0.5
        y = np.where(hit, salt.astype(np.float64), y)
    return y.astype(np.float32)


def _reference_lowlight(x, p, ctx):
    """The camera's deterministic response: gain, then saturation at full scale."""
    return np.clip(np.float32(p["gain"]) * np.maximum(x, 0.0), 0.0, 1.0).astype(np.float32)


def _check_quantise(where, d, grid):
    return {"levels": _checks.number(f"{where}.levels", d["levels"], lo=2, hi=2**24, integer=True)}


def _apply_quantise(x, p, streams, ctx):
    """An ADC of ``levels`` levels over [0, 1]: clip, then round to the nearest level."""
    q = p["levels"] - 1
    return (np.round(np.clip(x.astype(np.float64), 0.0, 1.0) * q) / q).astype(np.float32)


def _check_backscatter(where, d, grid):
    out = {
        "attenuation": _channels_value(f"{where}.attenuation", d["attenuation"], grid.channels, lo=0, hi=1e6),
        "veil": _channels_value(f"{where}.veil", d["veil"], grid.channels, lo=0, hi=1),
        "light": None,
    }
    if d["light"] is not None:
        out["light"] = _check_lamp(f"{where}.light", d["light"], grid)
    return out


_LAMP_KEYS = ("position", "direction", "half_angle", "edge", "strength")


def _check_lamp(where: str, d: Any, grid: Grid) -> medium.Lamp:
    d = _table(where, d)
    _keys(where, d, _LAMP_KEYS, required=("position", "strength"))
    if grid.geometry is None:
        raise ParameterError(
            f"{where}: a lamp needs the rays of the views: give [geometry] spacing, focal and pitch"
        )
    position = _checks.vector(f"{where}.position", d["position"], 3, lo=-1e6, hi=1e6)
    direction = np.asarray(_checks.vector(f"{where}.direction", d.get("direction", [0.0, 0.0, 1.0]), 3,
                                          lo=-1e6, hi=1e6))
    norm = float(np.linalg.norm(direction))
    if norm == 0:
        raise ParameterError(f"{where}.direction must not be the zero vector")
    lamp = medium.Lamp(
        position=position,
        direction=tuple(float(x) for x in direction / norm),
        half_angle=math.radians(_checks.number(f"{where}.half_angle", d.get("half_angle", 30.0), lo=0.5, hi=80)),
        edge=math.radians(_checks.number(f"{where}.edge", d.get("edge", 3.0), lo=0.1, hi=30)),
        strength=_channels_value(f"{where}.strength", d["strength"], grid.channels, lo=0, hi=1e6),
    )
    medium.check_clear(lamp, grid.geometry, grid.views, where)
    return lamp


def _apply_backscatter(colour, p, z, rays):
    """Turbid water in front of a layer: ``colour T(z) + veil (1 - T(z)) + S(z)`` (:mod:`gpulf.medium`)."""
    c = p["attenuation"]
    out = colour * medium.transmittance(c, z) + medium.ambient(c, p["veil"], z)
    if p["light"] is not None:
        out = out + medium.lamp_scatter(p["light"], c, rays(), z)
    return out.astype(np.float32)


def _reference_backscatter(colour, p, z):
    """The water's attenuation alone: what it scatters is rejected, not content."""
    return (colour * medium.transmittance(p["attenuation"], z)).astype(np.float32)


def _check_vignetting(where, d, grid):
    return {
        "strength": _checks.number(f"{where}.strength", d["strength"], lo=0, hi=1),
        "power": _checks.number(f"{where}.power", d["power"], lo=0, lo_open=True, hi=100),
        "view_strength": _checks.number(f"{where}.view_strength", d["view_strength"], lo=0, hi=1),
    }


def _vignetting(x, p, ctx):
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


def _apply_vignetting(x, p, streams, ctx):
    return _vignetting(x, p, ctx)


#: Effect types by name.
EFFECTS: dict[str, Effect] = {
    "gaussian": Effect(
        "gaussian", {"sigma": REQUIRED, "clip": False}, _check_gaussian, _apply_gaussian,
        "Additive white Gaussian noise: sigma (fraction of full scale, scalar or per channel); "
        "clip (false) clips the result to [0, 1].",
    ),
    "lowlight": Effect(
        "lowlight", {"photons": REQUIRED, "read_noise": 0.0, "gain": 1.0, "salt_pepper": 0.0},
        _check_lowlight, _apply_lowlight,
        "Low-light camera (Fig. 14): photons (electrons at full scale), read_noise (electrons), gain, "
        "salt_pepper (density in [0, 1]); follow it with 'quantise' for the ADC. The reference keeps "
        "the gain and the saturation.",
        reference=_reference_lowlight,
    ),
    "quantise": Effect(
        "quantise", {"levels": REQUIRED}, _check_quantise, _apply_quantise,
        "Quantisation to 'levels' levels over [0, 1] (e.g. 2**bits), clipping first. No randomness.",
    ),
    "backscatter": Effect(
        "backscatter", {"attenuation": REQUIRED, "veil": 0.0, "light": None}, _check_backscatter, _apply_backscatter,
        "Turbid water (Figs. 22-24), applied to each layer at its own depth before compositing: "
        "attenuation c (per unit length, per channel), veil (ambient light scattered by the water, its "
        "level at infinite depth, per channel, 0), light (optional lamp lighting the water column: "
        "position [x,y,z], direction [0,0,1], half_angle (deg, 30), edge (deg, 3), strength per channel; "
        "needs the physical geometry). Depths come from each layer's 'depth' or the geometry. The "
        "reference keeps the attenuation. No randomness.",
        stage="medium", reference=_reference_backscatter,
    ),
    "vignetting": Effect(
        "vignetting", {"strength": 0.3, "power": 2.0, "view_strength": 0.0}, _check_vignetting, _apply_vignetting,
        "Radial falloff: strength (at the image corner), power, view_strength (extra falloff of the "
        "outer views, as in lenslet cameras). Kept in the reference. No randomness.",
        reference=_vignetting,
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
    """A validated scene. Build it with :meth:`from_dict`, :meth:`from_file` or :func:`load_scene`.

    Attributes
    ----------
    grid : Grid
    layers : tuple of (str, dict)
        ``(type, validated parameters)``, back to front.
    effects : tuple of (str, dict)
        ``(type, validated parameters)``, in the order they apply (the medium first).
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
        """Validate a scene spec (the structure of the TOML or JSON file) and build the scene.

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
        effects = _check_effects(spec.get("effects", []), grid)
        if any(EFFECTS[kind].stage == "medium" for kind, _ in effects):
            _check_depths(layers, grid)
        _check_refractors(layers, effects, grid)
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
    def from_file(cls, path: str | os.PathLike) -> Scene:
        """Read a scene from a JSON (``.json``) or TOML (any other name) file (``docs/scenes.md``)."""
        return cls.from_dict(_read_scene(Path(path)))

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
    _keys(where, d, ("type", *eff.defaults), required=[k for k, v in eff.defaults.items() if v is REQUIRED])
    merged = {**eff.defaults, **{k: v for k, v in d.items() if k != "type"}}
    return kind, eff.check(where, merged, grid)


def _check_effects(effects: Any, grid: Grid) -> list:
    """Each effect, and their order: the medium acts on the light before the camera records it."""
    checked = _check_list("effects", effects, lambda w, d, i: _check_effect(w, d, grid))
    camera = [kind for kind, _ in checked if EFFECTS[kind].stage == "camera"]
    first = next((i for i, (kind, _) in enumerate(checked) if EFFECTS[kind].stage == "camera"), len(checked))
    for i, (kind, _) in enumerate(checked[first:], first):
        if EFFECTS[kind].stage == "medium":
            raise ParameterError(
                f"effects[{i}] ({kind}): the medium acts on the light before the camera records it; "
                f"list it before the camera effects ({', '.join(camera)})"
            )
    return checked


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


def _check_refractors(layers: list, effects: list, grid: Grid) -> None:
    """What a refracting patch may show: flat layers, neither inverted nor aliased, no water."""
    for i, (kind, p) in enumerate(layers):
        if kind != "refractor":
            continue
        where = f"layers[{i}] (refractor)"
        if any(EFFECTS[e].stage == "medium" for e, _ in effects):
            raise ParameterError(f"{where}: a refracting patch in a participating medium is not modelled")
        lens = _Lens(p["slope"], p["power"], p["center"])
        for j, (behind, q) in enumerate(layers[:i]):
            if behind not in REFRACTED or "slope_range" in q:
                raise ParameterError(
                    f"{where}: layers[{j}] ({behind}) lies behind it; a refractor shows only flat "
                    f"{', '.join(REFRACTED)} layers behind it (list the others in front of it)"
                )
            a = lens.squeeze(q["slope"])
            cutoff = q["texture"]["cutoff"] if "texture" in q else q["cutoff"]
            if not 0.2 <= a <= 5.0 or cutoff * a >= 0.5:
                raise ParameterError(
                    f"{where}: through power {p['power']:g}, layers[{j}] at slope {q['slope']:g} would appear "
                    f"magnified {1 / a if a else math.inf:.3g}x (its pattern at {cutoff * a:.3g} cycles/px); "
                    "allowed: magnification 0.2x to 5x, patterns below Nyquist (0.5)"
                )


def _read_scene(path: Path) -> dict:
    if not path.is_file():
        raise InputFileNotFoundError(f"scene file not found: {path}")
    json_file = path.suffix.lower() == ".json"
    kind = "JSON" if json_file else "TOML"
    try:
        if json_file:
            return json.loads(path.read_text(encoding="utf-8"))
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise FormatError(f"{path}: not valid {kind}: {exc}") from None
    except UnicodeDecodeError as exc:
        raise FormatError(f"{path}: not valid {kind} (not UTF-8 text: {exc.reason} at byte {exc.start})") from None


def builtin_scenes() -> list[str]:
    """Names of the scenes shipped with gpulf (``gpulf/scenes/*.toml``)."""
    return scenes.names()


def _builtin(name: str) -> dict:
    with scenes.path(name) as real:
        return _read_scene(real)


def load_scene(source: str | os.PathLike | Mapping[str, Any] | Scene) -> Scene:
    """A :class:`Scene` from a dict, a TOML or JSON path, or the name of a built-in scene.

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
        return Scene.from_dict(_builtin(source))
    if not path.exists():
        raise InputFileNotFoundError(
            f"scene file not found: {path} (nor a built-in scene: {', '.join(builtin_scenes())})"
        )
    return Scene.from_file(path)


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
    return Scene.from_dict(_merge(_builtin("demo"), overrides))


# --------------------------------------------------------------------------------------
# rendering
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Rendered:
    """A rendered scene.

    Attributes
    ----------
    clean : ndarray (Nt, Ns, Nv, Nu, C), float32
        Every layer composited as it is, without any effect, in [0, 1].
    observed : ndarray (Nt, Ns, Nv, Nu, C), float32
        What the camera records: the medium applied to each layer, then the camera effects
        (unclipped Gaussian noise may leave [0, 1]).
    reference : ndarray (Nt, Ns, Nv, Nu, C), float32, or None
        What a focus filter is scored against (module docstring): the layers in focus through
        the deterministic part of the effects. None when the scene has no
        ``geometry.slope_range``.
    slopes : ndarray (Nt, Ns, Nv, Nu), float32
        Ground truth: slope of the visible surface (NaN where only the background shows;
        through a refracting patch, the slope at which what it shows appears).
    visible : ndarray (Nt, Ns, Nv, Nu), int16
        Index of the visible layer (-1: background).
    scene : Scene
    seed : int
        The seed the effects drew with.
    meta : dict
        ``layer_names``; ``checker_masks``: for each checkerboard layer index, the
        ``(white, black)`` boolean masks (Nv, Nu) of the centre view where it is visible,
        clear of square edges (for :func:`gpulf.metrics.cnr`); ``timings``: wall seconds of
        the layers (``layers_s``) and of each effect (``effects``: ``index, type, seconds``).
    """

    clean: np.ndarray
    observed: np.ndarray
    reference: np.ndarray | None
    slopes: np.ndarray
    visible: np.ndarray
    scene: Scene
    seed: int
    meta: dict = field(default_factory=dict)

    def depth(self) -> np.ndarray:
        """Distance of the visible surface per sample (``inf`` for the background), float64.

        Needs a ``depth`` on every layer or a physical geometry (else ``ParameterError``).
        """
        layers = list(self.scene.layers)
        _check_depths(layers, self.scene.grid, "a depth map")
        z = np.full(self.slopes.shape, np.inf)
        for i, (_, p) in enumerate(layers):
            sel = (self.visible == i) & np.isfinite(self.slopes)
            if p["depth"] is not None:
                z[sel] = p["depth"]
            elif sel.any():
                z[sel] = depth_from_slope(self.slopes[sel].astype(np.float64), self.scene.grid.geometry)
        return z

    def cnr(self, img) -> float | None:
        """Contrast-to-noise ratio (:func:`gpulf.metrics.cnr`) of a centre-view image over the
        squares of every checkerboard shown there, pooled; None when no checkerboard is shown.

        Parameters
        ----------
        img : array_like (Nv, Nu) or (Nv, Nu, C)
        """
        white = black = None
        for w, b in self.meta["checker_masks"].values():
            white = w if white is None else white | w
            black = b if black is None else black | b
        if white is None or not white.any() or not black.any():
            return None
        return metrics.cnr(img, white, black)

    def lightfield(self, which: str = "observed") -> LightField:
        """A :class:`~gpulf.lightfield.LightField` of the observed (or clean, or reference) samples.

        ``meta["slopes"]`` holds the centre view's ground-truth slope map (Nv, Nu).
        """
        which = _checks.choice("which", which, ("observed", "clean", "reference"))
        data = getattr(self, which)
        if data is None:
            raise ParameterError("lightfield('reference'): the scene has no geometry.slope_range")
        ct, cs = ((n - 1) // 2 for n in self.scene.grid.views)
        meta = {"source": f"gpulf.simulate scene {self.scene.name!r}", "seed": self.seed,
                "slopes": self.slopes[ct, cs], "scene": self.scene.to_dict()}
        return LightField(data=data, geometry=self.scene.grid.geometry, meta=meta)


def _meets(slope_range, slopes) -> bool:
    lo, hi = slope_range
    return slopes[1] >= lo and slopes[0] <= hi


def render(scene: Scene | Mapping[str, Any] | str | os.PathLike, seed: int | None = None) -> Rendered:
    """Render a scene: composite its layers through the medium, then apply the camera effects.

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
    staged = [(i, kind, p) for i, (kind, p) in enumerate(scene.effects)]
    water = [e for e in staged if EFFECTS[e[1]].stage == "medium"]
    light = _Light(water, grid, scene.layers) if water else None
    kept = None
    if grid.slope_range is not None:
        kept = frozenset(i for i, (kind, p) in enumerate(scene.layers)
                         if _meets(grid.slope_range, _layer_slopes(kind, p)))
    t0 = time.perf_counter()
    comp = _Compositor(grid, scene.background, light, kept, scene.layers)
    for i, (kind, params) in enumerate(scene.layers):
        LAYERS[kind].render(params, grid, comp, i)
    timings = {"layers_s": time.perf_counter() - t0 - (sum(light.seconds) if light else 0.0), "effects": []}
    for (i, kind, _), t in zip(water, light.seconds if light else ()):
        timings["effects"].append({"index": i, "type": kind, "seconds": t})
    clean = np.clip(comp.clean, 0.0, 1.0)
    ctx = Context(grid, comp.slopes, comp.visible)
    camera = [e for e in staged if EFFECTS[e[1]].stage == "camera"]
    observed = _run_effects(comp.light_field, camera, seed, ctx, timings["effects"])
    if observed is comp.clean:  # no effect: never the same array as clean
        observed = clean.copy()
    reference = None
    if comp.ref is not None:
        reference = comp.ref
        for _, kind, p in camera:
            if EFFECTS[kind].reference is not None:
                reference = EFFECTS[kind].reference(reference, p, ctx)
    return Rendered(clean=clean, observed=observed, reference=reference, slopes=comp.slopes, visible=comp.visible,
                    scene=scene, seed=seed, meta={**_meta(scene, comp.visible), "timings": timings})


def _run_effects(x: np.ndarray, effects, seed: int, ctx: Context, timings: list | None = None) -> np.ndarray:
    """Apply validated camera effects ``(index, type, params)`` in order, each on its own streams."""
    seen: dict[str, int] = {}
    for i, kind, params in effects:
        k = seen.get(kind, 0)
        seen[kind] = k + 1
        t0 = time.perf_counter()
        x = EFFECTS[kind].apply(x, params, _effect_streams(seed, kind, k), ctx)
        if timings is not None:
            timings.append({"index": i, "type": kind, "seconds": time.perf_counter() - t0})
    return x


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
    """Per-sample distance for the medium, from ``depth`` or ``slopes`` + geometry."""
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
    """Apply scene effects (noise, low light, quantisation, water, vignetting) to an existing light field.

    The effects are those of a scene's ``[[effects]]`` (:data:`EFFECTS`), validated the same
    way and drawing from the same per-effect streams as :func:`render`: for a render ``r`` of
    a scene without a medium, ``apply_effects(r.clean, effects, r.seed)`` equals
    ``r.observed`` bit for bit. This is how a real capture is degraded in a controlled way.
    A capture has one surface per sample, so the medium acts on each sample at that
    surface's distance; a render, whose samples can mix layers at edges, applies it to each
    layer first (the two agree wherever a sample sees one opaque layer).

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
        ignoring parallax. With a geometry it gives the distances of the medium.
    depth : array_like (Nv, Nu) or (Nt, Ns, Nv, Nu), optional
        Distance of the visible surface per sample, > 0, in the unit of the medium's
        attenuation (``inf``: open water). Instead of ``slopes``.
    geometry : Geometry, optional
        Camera geometry relating slope and depth (and, for a lamp, giving the rays).

    Returns
    -------
    ndarray, the input's shape, float32
        A new array, also when ``effects`` is empty.

    Raises
    ------
    ParameterTypeError, ParameterError
        A bad effect spec (unknown key, value out of range, the medium after a camera
        effect), a map of the wrong shape, or a medium without ``depth`` or ``slopes`` and a
        geometry.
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
    staged = [(i, kind, p) for i, (kind, p) in enumerate(_check_effects(effects, grid))]
    shape4 = x.shape[:4]
    water = [(kind, p) for _, kind, p in staged if EFFECTS[kind].stage == "medium"]
    z = _capture_depth(shape4, geometry, slopes, depth) if water else None
    m = np.broadcast_to(np.float32(np.nan), shape4) if slopes is None else _sample_map("slopes", slopes, shape4)
    out = x
    rays = _rays(grid, _ALL)
    for kind, p in water:
        out = EFFECTS[kind].apply(out, p, z, rays)
    visible = np.where(np.isfinite(m), np.int16(0), np.int16(-1))  # layer 0: the capture itself
    camera = [e for e in staged if EFFECTS[e[1]].stage == "camera"]
    out = _run_effects(out, camera, seed, Context(grid, m, visible))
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
