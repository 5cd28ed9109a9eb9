"""gpulf.medium: light through turbid water, against closed forms, adaptive quadrature and
the slope geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate

from gpulf import medium
from gpulf.errors import ParameterError
from gpulf.geometry import Geometry, slope_from_depth

GEO = Geometry(spacing=0.003, focal=0.01, pitch=1e-5, focus_depth=1.0)
C = np.array([0.6, 0.3, 0.25])


def _lamp(**kw):
    d = {"position": (0.12, -0.04, 0.0), "direction": tuple(np.array([-0.08, 0.03, 1.0]) / math.hypot(0.08, 0.03, 1.0)),
         "half_angle": math.radians(22), "edge": math.radians(2.5), "strength": np.array([0.02, 0.03, 0.035])}
    return medium.Lamp(**{**d, **kw})


def test_transmittance_and_ambient_closed_forms():
    z = np.array([0.0, 1.0, np.inf])
    t = medium.transmittance(np.array([0.5, 0.0]), z)
    np.testing.assert_allclose(t, [[1, 1], [math.exp(-0.5), 1], [0, 1]])  # clear water: no loss even at inf
    a = medium.ambient(np.array([0.5, 0.0]), np.array([0.2, 0.7]), z)
    np.testing.assert_allclose(a, [[0, 0], [0.2 * (1 - math.exp(-0.5)), 0], [0.2, 0]])


def test_rays_meet_a_point_with_the_geometry_slope():
    """A point at depth z seen from two views: the pixels whose rays pass through it differ
    by the slope of gpulf.geometry per view step."""
    z, views, size = 0.7, (5, 7), (40, 60)
    m = slope_from_depth(z, GEO)
    u = np.arange(60.0)
    x0, _, dx0, _ = medium.rays(GEO, views, size, 2, 3, 20, u)  # centre view
    x1, _, dx1, _ = medium.rays(GEO, views, size, 2, 4, 20, u + m)  # one view right, shifted by m
    np.testing.assert_allclose(x1 + z * dx1, x0 + z * dx0, atol=1e-12)


def _quad(lamp, ray, z, k):
    ox, oy, dx, dy = (float(r) for r in ray)
    lx, ly, lz = lamp.position
    axis = np.array(lamp.direction)

    def f(zeta):
        p = np.array([ox + zeta * dx - lx, oy + zeta * dy - ly, zeta - lz])
        d = float(np.linalg.norm(p))
        return lamp.strength[k] * float(lamp.lobe(p @ axis / d)) * math.exp(-C[k] * (zeta + d)) / d**2

    # the beam enters the views 0.15 m - 0.4 m away: help the adaptive rule find it
    return integrate.quad(f, 0, min(z, 200.0), limit=500, epsabs=0, epsrel=1e-11, points=[0.1, 0.2, 0.3, 0.5])[0]


@pytest.mark.parametrize("z", [0.3, 1.0, 3.0, np.inf])
def test_lamp_scatter_matches_adaptive_quadrature(z):
    lamp = _lamp()
    t, s, v, u = np.array([0, 4, 8, 2]), np.array([0, 4, 8, 7]), np.array([0, 48, 95, 10]), np.array([0, 48, 95, 80])
    ray = medium.rays(GEO, (9, 9), (96, 96), t, s, v, u)
    got = medium.lamp_scatter(lamp, C, ray, z)
    want = np.array([[_quad(lamp, [r[i] for r in ray], z, k) for k in range(3)] for i in range(4)])
    assert got.shape == (4, 3)
    np.testing.assert_allclose(got, want, rtol=1e-4)  # measured: 5e-5 at most


def test_lamp_scatter_grows_with_depth_and_broadcasts():
    lamp = _lamp()
    ray = medium.rays(GEO, (3, 3), (8, 8), np.arange(3)[:, None, None, None], np.arange(3)[None, :, None, None],
                      np.arange(8)[None, None, :, None], np.arange(8)[None, None, None, :])
    depths = [0.2, 0.5, 1.0, 2.0, np.inf]
    s = [medium.lamp_scatter(lamp, C, ray, z) for z in depths]
    assert s[0].shape == (3, 3, 8, 8, 3)
    for a, b in zip(s, s[1:]):
        assert np.all(b >= a)
    per_sample = medium.lamp_scatter(lamp, C, ray, np.full((3, 3, 8, 8), 1.0))
    np.testing.assert_allclose(per_sample, s[2], rtol=1e-6)
    # next to nothing from a film of water at the camera, nothing from a dark lamp
    assert medium.lamp_scatter(lamp, C, ray, 1e-6).max() < 1e-9
    dark = medium.lamp_scatter(_lamp(strength=np.zeros(3)), C, ray, 1.0)
    assert np.all(dark == 0)


def test_lamp_lobe_is_half_at_the_cone_edge():
    lamp = _lamp()
    a = lamp.half_angle
    np.testing.assert_allclose(lamp.lobe(np.cos([0.0, a, a + 10 * lamp.edge])), [1.0, 0.5, 0.0], atol=0.006)
    assert lamp.lobe(np.cos(0.0)) == 1.0


@pytest.mark.parametrize("position, words", [((0.1, 0.0, 0.01), "z <= 0"), ((0.0, 0.0, 0.0), "camera spacing")])
def test_lamp_must_be_clear_of_the_cameras(position, words):
    with pytest.raises(ParameterError, match=words):
        medium.check_clear(_lamp(position=position), GEO, (9, 9), "light")
    medium.check_clear(_lamp(), GEO, (9, 9), "light")
