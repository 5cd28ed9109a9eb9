"""Light through a participating medium: turbid water between the camera and each surface.

The radiance a camera sample records from a surface of radiance ``x`` at depth ``z``, seen
through water of attenuation coefficient ``c`` (per unit length, one value per channel), is
single-scattering radiative transfer along the sample's ray:

    y = x T(z) + A(z) + S(z),        T(z) = exp(-c z)

- ``T`` is the transmittance of the water column in front of the surface.
- ``A(z) = veil (1 - T(z))`` is ambient light (e.g. daylight from above) scattered towards
  the camera by the column, uniform in the water: ``veil`` is its level at infinite depth.
- ``S(z)`` is light from a lamp beside the camera scattered back by the column:

      S(z) = integral_0^z  strength lobe(phi) exp(-c (zeta + d)) / d**2  d zeta,

  where the point ``P(zeta)`` of the ray at depth ``zeta`` lies ``d`` away from the lamp and
  ``phi`` off its beam axis; light from the lamp is attenuated over ``d``, the scattered
  light over ``zeta`` on its way back. ``lobe`` is a cone of half-angle ``half_angle`` with a
  soft (logistic) edge of width ``edge`` (:meth:`Lamp.lobe`), ``strength`` folds the lamp's intensity and the
  water's scattering coefficient and phase function into one number per channel (isotropic
  scattering: over the few degrees a light-field camera sees, the phase function of water
  barely changes).

``S`` is what makes backscatter a volume: it is gathered over every depth in front of the
surface, mostly where the beam first crosses the view, near the camera. Seen from the views
of a light field, those near depths have a parallax of their own (a slope far below the
surfaces'), which is why a focus filter over the surfaces' depths can reject it; ``A`` on the
other hand is the same in every view.

Rays follow the rectified two-plane light field of :mod:`gpulf.geometry`: the camera of view
``(t, s)`` sits at ``(x, y) = spacing (s - sc, t - tc)`` on the plane ``z = 0``, and its pixel
``(v, u)`` looks along ``(dx, dy, 1)`` with ``dx = (u - uc) pitch / focal - x / focus_depth``
(``dy`` likewise from ``v`` and ``y``), ``(vc, uc)`` the image centre, so a point at depth
``z`` appears with the slope :func:`gpulf.geometry.slope_from_depth` gives. Distances along a
ray are measured as depths (paraxial: a light-field camera's field of view is narrow; at 5
degrees off axis the path is 0.4 % longer than the depth).

The integral is Gauss-Legendre quadrature in ``ln(1 + zeta / z0)``, ``z0`` the lamp's
distance from the grid centre, which resolves the near depths where the beam enters the
view, with :data:`NODES_PER_UNIT` nodes per unit of that variable (at most
:data:`MAX_NODES`); to infinity (open water) it runs to a depth where the remainder is below
1e-6 of ``S``. The relative error is below 1e-4 on the shipped scenes (tested against
adaptive quadrature).

Lengths are in the unit of the geometry (metres in the shipped scenes); ``c`` per that unit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import special

from .errors import ParameterError
from .geometry import Geometry

__all__ = ["Lamp", "transmittance", "ambient", "lamp_scatter", "rays", "check_clear", "NODES_PER_UNIT", "MAX_NODES"]

#: Gauss-Legendre nodes of the lamp integral per unit of ``ln(1 + zeta / z0)``, and at most.
NODES_PER_UNIT = 14
MAX_NODES = 128
_CHUNK = 1 << 16  # samples per block: keeps the per-node temporaries in cache


@dataclass(frozen=True, eq=False)
class Lamp:
    """A lamp lighting the water: a cone of light from a point.

    Attributes
    ----------
    position : (float, float, float)
        ``(x, y, z)`` in length units: ``x`` along ``u``, ``y`` along ``v``, ``z`` the depth;
        the grid centre is the origin. It must lie in or behind the camera plane (``z <= 0``)
        and clear of every camera.
    direction : (float, float, float)
        Unit vector of the beam axis.
    half_angle : float
        Radians: the cone's half-angle (the lobe is 1/2 there).
    edge : float
        Radians: the width of the cone's soft edge (:meth:`lobe`).
    strength : ndarray (C,)
        Scattered radiance per unit length at unit distance from the lamp, per channel.
    """

    position: tuple[float, float, float]
    direction: tuple[float, float, float]
    half_angle: float
    edge: float
    strength: np.ndarray

    def lobe(self, cos_phi, out: np.ndarray | None = None) -> np.ndarray:
        """The beam's relative intensity at angle ``phi`` off its axis (given ``cos phi``):
        ``L(phi) / L(0)`` with ``L = 1 / (1 + exp((cos half_angle - cos phi) / (edge sin half_angle)))``,
        near the edge ``1 / (1 + exp((phi - half_angle) / edge))``: 1 on the axis, 1/2 (to
        within 1 % for ``half_angle > 4 edge``) at ``half_angle``. ``out`` (float array of
        ``cos_phi``'s shape, may be ``cos_phi`` itself) receives the result."""
        cos_a, scale = math.cos(self.half_angle), math.sin(self.half_angle) * self.edge
        x = np.asarray(np.subtract(cos_phi, cos_a, out=out))
        x /= scale
        special.expit(x, out=x)
        x /= special.expit((1.0 - cos_a) / scale)
        return x


def transmittance(attenuation: np.ndarray, z) -> np.ndarray:
    """``exp(-c z)`` per channel: shape ``z.shape + (C,)``; 1 where ``c = 0`` (even at ``z = inf``)."""
    c = np.asarray(attenuation, dtype=np.float64)
    z = np.asarray(z, dtype=np.float64)[..., None]
    with np.errstate(invalid="ignore"):
        return np.where(c > 0, np.exp(-c * z), 1.0)


def ambient(attenuation: np.ndarray, veil: np.ndarray, z) -> np.ndarray:
    """``veil (1 - exp(-c z))``: ambient light scattered by the column in front of depth ``z``."""
    return np.asarray(veil, dtype=np.float64) * (1.0 - transmittance(attenuation, z))


def rays(geometry: Geometry, views: tuple[int, int], size: tuple[int, int], t, s, v, u):
    """Origin ``(x, y)`` and direction ``(dx, dy)`` (per unit depth) of samples' rays.

    ``t, s, v, u`` are index arrays (broadcastable together); the four results broadcast
    to their common shape.
    """
    (nt, ns), (nv, nu) = views, size
    x = (np.asarray(s, dtype=np.float64) - (ns - 1) / 2.0) * geometry.spacing
    y = (np.asarray(t, dtype=np.float64) - (nt - 1) / 2.0) * geometry.spacing
    inv0 = 0.0 if geometry.focus_depth == math.inf else 1.0 / geometry.focus_depth
    k = geometry.pitch / geometry.focal
    dx = (np.asarray(u, dtype=np.float64) - (nu - 1) / 2.0) * k - x * inv0
    dy = (np.asarray(v, dtype=np.float64) - (nv - 1) / 2.0) * k - y * inv0
    return x, y, dx, dy


def check_clear(lamp: Lamp, geometry: Geometry, views: tuple[int, int], where: str) -> None:
    """Refuse a lamp in front of the cameras or within one camera spacing of one: its rays
    would pass through the lamp, where the integrand has a pole."""
    lx, ly, lz = lamp.position
    if lz > 0:
        raise ParameterError(
            f"{where}: the lamp must be in or behind the camera plane (position z <= 0), got z = {lz:g}"
        )
    x, y, _, _ = rays(geometry, views, (1, 1), np.arange(views[0])[:, None], np.arange(views[1])[None, :], 0, 0)
    gap = float(np.sqrt((x - lx) ** 2 + (y - ly) ** 2 + lz**2).min())
    if gap < geometry.spacing:
        raise ParameterError(
            f"{where}: the lamp is {gap:g} from a camera, less than the camera spacing {geometry.spacing:g}; "
            "move it beside the camera grid"
        )


def lamp_scatter(lamp: Lamp, attenuation: np.ndarray, ray, z, nodes_per_unit: float = NODES_PER_UNIT) -> np.ndarray:
    """``S(z)``: lamp light scattered back by the water in front of depth ``z`` (module docstring).

    Parameters
    ----------
    lamp : Lamp
    attenuation : ndarray (C,)
        ``c`` per channel, >= 0.
    ray : (x, y, dx, dy)
        From :func:`rays`, broadcastable.
    z : float or ndarray
        Depth of the surface per sample, > 0; ``inf`` for open water.
    nodes_per_unit : float
        Gauss-Legendre nodes per unit of ``ln(1 + zeta / z0)`` (module docstring).

    Returns
    -------
    ndarray, ``broadcast(ray, z).shape + (C,)``, float64
    """
    c = np.asarray(attenuation, dtype=np.float64)
    arrays = [np.asarray(a, dtype=np.float32) for a in (*ray, z)]
    shape = np.broadcast_shapes(*(a.shape for a in arrays))
    full = shape or (1,)  # blocks split the first axis
    arrays = [a.reshape((1,) * (len(full) - a.ndim) + a.shape) for a in arrays]
    out = np.empty((c.size, *full), dtype=np.float32)
    rows = max(1, _CHUNK // max(1, math.prod(full[1:])))
    for lo in range(0, full[0], rows):
        part = [a[lo:lo + rows] if a.shape[0] > 1 else a for a in arrays]
        out[:, lo:lo + rows] = _scatter_block(lamp, c, *part, nodes_per_unit)
    return (np.moveaxis(out, 0, -1) * np.asarray(lamp.strength, dtype=np.float32)).reshape(*shape, c.size)


def _scatter_block(lamp: Lamp, c: np.ndarray, ox, oy, dx, dy, z, nodes_per_unit: float) -> np.ndarray:
    """The quadrature on broadcastable arrays (a fronto-parallel surface keeps the x and y
    terms separable, so most of the work is on small arrays); result ``(C, *shape)``."""
    lx, ly, lz = lamp.position
    ax, ay, az = lamp.direction
    z0 = max(math.sqrt(lx * lx + ly * ly + lz * lz), 1e-12)
    cmin = float(c.min())
    # open water: stop where exp(-2 c zeta) < 1e-7, or, in clear water, where the 1/zeta^2
    # tail beyond holds 1e-6 of the integral near the lamp
    far = 1e6 * z0 if cmin <= 0 else min(1e6 * z0, 8.0 / cmin)
    lam = np.log1p(np.minimum(z, far) / z0)
    shape = np.broadcast_shapes(ox.shape, oy.shape, dx.shape, dy.shape, z.shape)
    acc = np.zeros((c.size, *shape), dtype=np.float32)
    nodes = min(MAX_NODES, max(8, math.ceil(nodes_per_unit * float(lam.max()))))
    xg, wg = np.polynomial.legendre.leggauss(nodes)
    d2, d, w, t = (np.empty(shape, dtype=np.float32) for _ in range(4))  # reused: no allocation per node
    for xj, wj in zip(((xg + 1.0) / 2.0).tolist(), (wg / 2.0).tolist()):
        e = np.exp(xj * lam)
        zeta = z0 * (e - 1.0)
        px, py, pz = ox + zeta * dx - lx, oy + zeta * dy - ly, zeta - lz
        np.add(px * px, py * py, out=d2)
        d2 += pz * pz
        np.sqrt(d2, out=d)
        np.add(px * ax, py * ay, out=w)
        w += pz * az
        w /= d  # cos phi
        lamp.lobe(w, out=w)
        w *= (wj * z0) * lam * e
        w /= d2
        d += zeta  # the path: lamp to point to camera
        for k in range(c.size):
            np.multiply(d, -float(c[k]), out=t)
            np.exp(t, out=t)
            t *= w
            acc[k] += t
    return acc
