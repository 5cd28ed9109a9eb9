"""Depth and slope: the camera geometry behind a slope (paper eq. 1, in pixel units).

A Lambertian point at distance ``z`` from the camera plane appears in view ``s`` at
``u = u0 + m (s - sc)`` (docs/design.md). For cameras a distance ``spacing`` apart, an image plane
(or lenslet-to-main-lens plane) at ``focal`` behind the camera plane, pixels of size
``pitch``, and a light field rectified so that the plane at ``focus_depth`` has slope 0,

    m = (focal * spacing / pitch) * (1 / focus_depth - 1 / z)      [pixels per camera step]

so points beyond the zero-slope plane have positive slope and nearer points negative slope;
``focus_depth = inf`` (a plain parallel camera array) makes every slope negative. All lengths
are in the same unit (e.g. metres).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numpy as np

from . import _checks
from .errors import ParameterError, ParameterTypeError

__all__ = ["Geometry", "slope_from_depth", "depth_from_slope", "slope_range"]


@dataclass(frozen=True)
class Geometry:
    """Camera geometry of a light field.

    Attributes
    ----------
    spacing : float
        Distance between neighbouring cameras (or sub-aperture centres), length units.
    focal : float
        Focal length / plane separation, same units.
    pitch : float
        Pixel pitch on the image plane, same units.
    focus_depth : float
        Distance of the plane rectified to slope 0 (``inf`` for a parallel array).
    """

    spacing: float = 0.01
    focal: float = 0.01
    pitch: float = 1e-5
    focus_depth: float = math.inf

    def __post_init__(self):
        for name in ("spacing", "focal", "pitch"):
            _checks.number(name, getattr(self, name), lo=0, lo_open=True)
        fd = self.focus_depth
        if not (isinstance(fd, (int, float)) and (fd == math.inf or (math.isfinite(fd) and fd > 0))):
            raise ParameterError(f"focus_depth must be > 0 or inf, got {fd!r}")

    @property
    def scale(self) -> float:
        """``focal * spacing / pitch``: slope change per unit of inverse depth (pixels x length)."""
        return self.focal * self.spacing / self.pitch

    def to_dict(self) -> dict:
        d = asdict(self)
        if d["focus_depth"] == math.inf:
            d["focus_depth"] = "inf"
        return d

    @classmethod
    def from_dict(cls, d: dict) -> Geometry:
        if not isinstance(d, Mapping):
            raise ParameterTypeError(f"geometry must be a dict, got {type(d).__name__}")
        _checks.no_unknown("Geometry.from_dict", d, ("spacing", "focal", "pitch", "focus_depth"))
        d = dict(d)
        if d.get("focus_depth") in ("inf", None):
            d["focus_depth"] = math.inf
        return cls(**d)


def _geometry(geometry) -> Geometry:
    if not isinstance(geometry, Geometry):
        raise ParameterTypeError(f"geometry must be a gpulf.geometry.Geometry, got {type(geometry).__name__}")
    return geometry


def _values(name: str, x) -> np.ndarray:
    try:
        return np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise ParameterTypeError(f"{name} must be a number or an array of numbers, got {x!r}") from None


def slope_from_depth(depth, geometry: Geometry):
    """Slope (pixels per camera step) of points at ``depth`` (scalar or array, > 0)."""
    geometry = _geometry(geometry)
    z = _values("depth", depth)
    if not np.all(np.isfinite(z) | (z == np.inf)) or np.any(z <= 0):
        bad = z[~((np.isfinite(z) | (z == np.inf)) & (z > 0))].ravel()[0]
        raise ParameterError(f"depth must be > 0 (inf allowed), got {bad!r}")
    inv0 = 0.0 if geometry.focus_depth == math.inf else 1.0 / geometry.focus_depth
    m = geometry.scale * (inv0 - 1.0 / z)
    return float(m) if m.ndim == 0 else m


def depth_from_slope(slope, geometry: Geometry):
    """Depth of points at ``slope``; ``inf`` where the slope maps to the plane at infinity.

    Slopes that would need a negative depth (beyond infinity) raise ``ParameterError``.
    """
    geometry = _geometry(geometry)
    m = _values("slope", slope)
    if not np.all(np.isfinite(m)):
        raise ParameterError(f"slope must be finite, got {m[~np.isfinite(m)].ravel()[0]!r}")
    inv0 = 0.0 if geometry.focus_depth == math.inf else 1.0 / geometry.focus_depth
    inv = inv0 - m / geometry.scale
    if np.any(inv < -1e-15 * max(inv0, 1e-300)):
        bad = float(m.max())
        raise ParameterError(
            f"slope {bad:g} lies beyond infinity for this geometry (the largest possible slope is "
            f"{geometry.scale * inv0:g})"
        )
    with np.errstate(divide="ignore"):
        z = np.where(inv > 0, 1.0 / np.maximum(inv, 1e-300), np.inf)
    return float(z) if z.ndim == 0 else z


def slope_range(near: float, far: float, geometry: Geometry) -> tuple[float, float]:
    """Slope range ``(slope1, slope2)``, ascending, of the depth range ``[near, far]``."""
    geometry = _geometry(geometry)
    near = _checks.number("near", near, lo=0, lo_open=True)
    if not (far == math.inf or (math.isfinite(far) and far > 0)):
        raise ParameterError(f"far must be > 0 or inf, got {far!r}")
    if far < near:
        raise ParameterError(f"far ({far:g}) must be >= near ({near:g})")
    a, b = slope_from_depth(near, geometry), slope_from_depth(far, geometry)
    return (min(a, b), max(a, b))
