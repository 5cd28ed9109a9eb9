"""Tests of gpulf.simulate: exact subpixel rendering, compositing, effects, seeds, the spec,
the scoring reference and the built-in scenes of the paper's cases."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

import gpulf
from gpulf import metrics
from gpulf import simulate as sm
from gpulf.cli.demo import FILTERS, focus_slopes
from gpulf.design import passband
from gpulf.errors import InputFileNotFoundError, FormatError, ParameterError, ParameterTypeError
from gpulf.geometry import Geometry, depth_from_slope


def scene(views=(3, 3), size=(24, 24), channels=1, layers=(), effects=(), **top):
    return {"geometry": {"views": list(views), "size": list(size), "channels": channels, **top.pop("geometry", {})},
            "layers": list(layers), "effects": list(effects), **top}


GEO = {"spacing": 0.002, "focal": 0.01, "pitch": 1e-5, "focus_depth": 1.0}  # slope = 2 (1 - 1/z)


def flat(value=0.5, **kw):
    """No layers: every sample is the background value (a known constant signal)."""
    return scene(background=value, **kw)


# ----------------------------------------------------------------------------- rendering


def _taper(n, width=16):
    ramp = 0.5 - 0.5 * np.cos(np.pi * np.arange(width) / width)
    w = np.ones(n)
    w[:width], w[-width:] = ramp, ramp[::-1]
    return w


def fourier_shift(img, dv, du):
    """Band-limited shift of an image by (dv, du) pixels: tapered, then a phase ramp."""
    n0, n1 = img.shape
    win = _taper(n0)[:, None] * _taper(n1)[None, :]
    mean = img.mean()
    f0, f1 = np.fft.fftfreq(n0)[:, None], np.fft.fftfreq(n1)[None, :]
    spec = np.fft.fft2((img - mean) * win) * np.exp(-2j * np.pi * (f0 * dv + f1 * du))
    return np.real(np.fft.ifft2(spec)) + mean


def test_subpixel_plane_is_a_band_limited_shift_of_the_centre_view():
    m = 0.37
    lf = sm.plane_lf((5, 7, 96, 96), m, seed=3, contrast=0.1, cutoff=0.35).astype(np.float64)
    tc, sc = 2, 3
    crop = (slice(24, 72), slice(24, 72))  # where the taper is 1 and the shift cannot reach it
    worst = 0.0
    for t in range(5):
        for s in range(7):
            ref = fourier_shift(lf[tc, sc], m * (t - tc), m * (s - sc))
            worst = max(worst, np.abs(ref[crop] - lf[t, s][crop]).max())
    assert worst < 1e-4  # contrast 0.1: a slope off by 0.01 would err by ~1e-2
    # and a shift by a slightly different slope does not fit
    wrong = fourier_shift(lf[tc, sc], 0, 0.36 * 3)
    assert np.abs(wrong[crop] - lf[tc, 6][crop]).max() > 10 * worst


def test_integer_slope_is_an_exact_pixel_shift():
    lf = sm.plane_lf((3, 3, 32, 32), 2.0, seed=1)
    # slope 2: view (t, s) at (v, u) shows what the centre view shows at (v - 2dt, u - 2ds)
    np.testing.assert_allclose(lf[2, 2, 2:, 2:], lf[1, 1, :-2, :-2], atol=2e-6)
    np.testing.assert_allclose(lf[0, 1, :-2, :], lf[1, 1, 2:, :], atol=2e-6)


def _spectrum(lf):
    """Power spectrum of a Hann-windowed light field and its frequency grids (FFT order)."""
    win = 1.0
    for axis, n in enumerate(lf.shape):
        shape = [1] * 4
        shape[axis] = n
        win = win * np.hanning(n).reshape(shape)
    spec = np.abs(np.fft.fftn((lf - lf.mean()) * win)) ** 2
    return spec, np.meshgrid(*(np.fft.fftfreq(n) for n in lf.shape), indexing="ij")


def test_plane_spectrum_lies_on_its_plane():
    m = 0.37
    lf = sm.plane_lf((15, 15, 48, 48), m, seed=5, cutoff=0.35, beta=0.0).astype(np.float64)
    spec, (ft, fs, fv, fu) = _spectrum(lf)
    high = np.hypot(fv, fu) > 0.1  # near the origin every plane meets every other

    def fraction(slope, bins=2.0):
        near = (np.abs(fs + slope * fu) <= bins / 15) & (np.abs(ft + slope * fv) <= bins / 15)
        return spec[near & high].sum() / spec[high].sum()

    assert fraction(m) > 0.99
    assert fraction(-m) < 0.5 and fraction(1.2) < 0.5
    # the energy-weighted least-squares slope of the spectrum: argmin sum |X|^2 (Os + m Ou)^2
    m_su = -(spec * fs * fu).sum() / (spec * fu**2).sum()
    m_tv = -(spec * ft * fv).sum() / (spec * fv**2).sum()
    assert m_su == pytest.approx(m, abs=0.015) and m_tv == pytest.approx(m, abs=0.015)


def test_near_occluder_hides_far_layer_and_takes_the_slope_map():
    far = {"type": "plane", "slope": 1.0, "seed": 1}
    near = {"type": "plane", "slope": -0.5, "seed": 2,
            "extent": {"shape": "rect", "center": [15.5, 15.5], "size": [12.0, 12.0]}}
    both = sm.render(scene(views=(3, 3), size=(32, 32), layers=[far, near]))
    far_only = sm.render(scene(views=(3, 3), size=(32, 32), layers=[far]))
    near_full = sm.render(scene(views=(3, 3), size=(32, 32), layers=[{k: v for k, v in near.items() if k != "extent"}]))
    inside = (slice(12, 20), slice(12, 20))  # inside the rect in every view (shift <= 0.5 px)
    outside = (slice(0, 6), slice(0, 6))
    np.testing.assert_array_equal(both.clean[:, :, inside[0], inside[1]], near_full.clean[:, :, inside[0], inside[1]])
    np.testing.assert_array_equal(both.clean[:, :, outside[0], outside[1]], far_only.clean[:, :, outside[0], outside[1]])
    assert np.all(both.slopes[:, :, inside[0], inside[1]] == np.float32(-0.5))
    assert np.all(both.slopes[:, :, outside[0], outside[1]] == np.float32(1.0))
    assert np.all(both.visible[:, :, inside[0], inside[1]] == 1)
    # the same two layers the other way round: the full-frame plane in front hides the other
    swapped = sm.render(scene(views=(3, 3), size=(32, 32), layers=[near, far]))
    assert np.all(swapped.slopes == np.float32(1.0))
    np.testing.assert_array_equal(swapped.clean, far_only.clean)


def test_background_shows_where_no_layer_covers():
    disc = {"type": "plane", "slope": 0.0, "extent": {"shape": "disc", "center": [10.0, 10.0], "radius": 3.0}}
    r = sm.render(scene(size=(21, 21), layers=[disc], background=0.25))
    assert np.isnan(r.slopes[1, 1, 0, 0]) and r.visible[1, 1, 0, 0] == -1
    assert r.clean[1, 1, 0, 0, 0] == np.float32(0.25)
    assert r.slopes[1, 1, 10, 10] == 0.0


def test_tilted_plane_follows_its_slope_ramp():
    # slope -1 at u0 = 0, +1 at u0 = 32: in the view left of centre (ds = -1) the column u0 = 0
    # moves to u = 1 and the column u0 = 32 to u = 31, exactly (integer shifts there)
    spec = scene(views=(3, 3), size=(20, 33),
                 layers=[{"type": "tilted", "slope_range": [-1.0, 1.0], "axis": "u", "seed": 4, "cutoff": 0.2}])
    r = sm.render(spec)
    lf = r.clean[..., 0]
    np.testing.assert_allclose(lf[1, 0, :, 1], lf[1, 1, :, 0], atol=2e-6)
    np.testing.assert_allclose(lf[1, 0, :, 31], lf[1, 1, :, 32], atol=2e-6)
    # with dt = -1 as well, v moves by -m dt = +1 at u0 = 0 (m = -1)
    np.testing.assert_allclose(lf[0, 0, 1:, 1], lf[1, 1, :-1, 0], atol=2e-6)
    # ground truth slope: u = u0 + (a + k u0) ds  =>  u0 = (u - a ds) / (1 + k ds)
    a, k, ds = -1.0, 2.0 / 32, 1.0
    u = np.arange(33)
    np.testing.assert_allclose(r.slopes[1, 2, 5], a + k * (u - a * ds) / (1 + k * ds), atol=1e-6)


def test_tilted_with_equal_ends_is_a_plane():
    tex = {"seed": 9, "cutoff": 0.3}
    t = sm.render(scene(layers=[{"type": "tilted", "slope_range": [0.6, 0.6], "axis": "v", **tex}])).clean
    p = sm.render(scene(layers=[{"type": "plane", "slope": 0.6, **tex}])).clean
    np.testing.assert_allclose(t, p, atol=2e-6)


def test_tilted_along_v_is_tilted_along_u_transposed():
    # swapping the roles of (t, v) and (s, u) swaps the axes of the result, given a transposed
    # texture; so compare ground-truth slope maps, which do not depend on the texture
    a = sm.render(scene(views=(3, 5), size=(16, 24), layers=[{"type": "tilted", "slope_range": [0.0, 1.0], "axis": "u"}]))
    b = sm.render(scene(views=(5, 3), size=(24, 16), layers=[{"type": "tilted", "slope_range": [0.0, 1.0], "axis": "v"}]))
    np.testing.assert_allclose(a.slopes, b.slopes.transpose(1, 0, 3, 2), atol=1e-6)


def test_checkerboard_levels_masks_and_shift():
    layer = {"type": "checkerboard", "slope": 1.0, "square": 8, "white": 0.8, "black": 0.2}
    r = sm.render(scene(views=(3, 3), size=(48, 48), layers=[layer]))
    white, black = r.meta["checker_masks"][0]
    centre = r.clean[1, 1, ..., 0]
    assert white.sum() > 100 and black.sum() > 100
    assert abs(centre[white].mean() - 0.8) < 0.02 and abs(centre[black].mean() - 0.2) < 0.02
    assert np.abs(centre[white] - 0.8).max() < 0.08  # Lanczos-tamed ripple
    np.testing.assert_allclose(r.clean[2, 2, 1:, 1:], r.clean[1, 1, :-1, :-1], atol=2e-6)


def test_particle_moves_with_its_own_slope():
    layer = {"type": "particles", "count": 1, "slope_range": [0.6, 0.6], "radius": 2.5, "intensity": 1.0, "seed": 3}
    spec = scene(views=(1, 5), size=(40, 40), layers=[layer])
    # find a seed whose particle lands well inside every view
    for seed in range(50):
        layer["seed"] = seed
        r = sm.render(spec)
        img = r.clean[0, :, :, :, 0]
        if all(im.sum() > 15 and im[:4].sum() == im[-4:].sum() == im[:, :4].sum() == im[:, -4:].sum() == 0
               for im in img):
            break
    u = np.arange(40)
    cu = [(im.sum(axis=0) * u).sum() / im.sum() for im in img]
    np.testing.assert_allclose(np.diff(cu), 0.6, atol=2e-3)
    assert np.all(r.slopes[r.visible == 0] == np.float32(0.6))
    assert r.clean.max() > 0.99  # opaque in its middle


def test_specular_brightness_changes_with_view_lambertian_does_not():
    base = {"slope": 0.0, "seed": 2, "contrast": 0.05}
    spec = sm.render(scene(views=(3, 5), layers=[{"type": "specular", "highlight": 0.3, "width": 1.0, **base}])).clean
    lamb = sm.render(scene(views=(3, 5), layers=[{"type": "plane", **base}])).clean
    diff = (spec - lamb)[..., 0].mean(axis=(2, 3))
    expected = 0.3 * np.exp(-((np.arange(3)[:, None] - 1) ** 2 + (np.arange(5)[None, :] - 2) ** 2) / 2.0)
    np.testing.assert_allclose(diff, expected, atol=1e-5)


def test_tilted_checkerboard_with_equal_ends_is_the_flat_one_and_masks_hold():
    flat_ = {"type": "checkerboard", "slope": 0.4, "square": 6, "white": 0.8, "black": 0.2}
    tilted = {**{k: v for k, v in flat_.items() if k != "slope"}, "slope_range": [0.4, 0.4], "axis": "v"}
    a, b = sm.render(scene(size=(40, 40), layers=[flat_])), sm.render(scene(size=(40, 40), layers=[tilted]))
    np.testing.assert_allclose(a.clean, b.clean, atol=2e-6)
    ramp = sm.render(scene(size=(48, 48), layers=[{**tilted, "slope_range": [-0.5, 0.7], "axis": "u"}]))
    white, black = ramp.meta["checker_masks"][0]
    centre = ramp.clean[1, 1, ..., 0]
    assert white.sum() > 100 and black.sum() > 100
    assert np.abs(centre[white] - 0.8).max() < 0.08 and np.abs(centre[black] - 0.2).max() < 0.08
    # the slope ground truth follows the ramp along u
    np.testing.assert_allclose(ramp.slopes[1, 1, 0, [0, 47]], [-0.5, 0.7], atol=1e-6)


def _lens_scene(power, m_lens=0.0, m=0.8, **lens):
    return scene(views=(3, 5), size=(40, 40), geometry={"slope_range": [0.0, 2.0]},
                 layers=[{"type": "plane", "slope": m, "seed": 3, "components": 24, "cutoff": 0.3},
                         {"type": "refractor", "slope": m_lens, "power": power,
                          "extent": {"shape": "disc", "center": [20.0, 20.0], "radius": 12.0}, **lens}])


def test_refractor_of_zero_power_is_clear_glass():
    direct = sm.render({**_lens_scene(0.0), "layers": _lens_scene(0.0)["layers"][:1]})
    np.testing.assert_allclose(sm.render(_lens_scene(0.0)).clean, direct.clean, atol=1e-6)
    tinted = sm.render(_lens_scene(0.0, color=0.5)).clean
    np.testing.assert_allclose(tinted[:, :, 20, 20], 0.5 * direct.clean[:, :, 20, 20], atol=1e-6)


def test_refractor_shows_the_plane_behind_magnified_at_its_apparent_slope():
    """Lens at slope 0, power 0.25, plane at 0.8: A = 1 - 0.8 * 0.25 = 0.8, so the plane
    appears magnified 1.25x at slope 0.8 / 0.8 = 1 (an exact one-pixel shift per view)."""
    r = sm.render(_lens_scene(0.25))
    x = r.clean[1, :, :, :, 0]
    inner = (slice(15, 25), slice(15, 24))
    np.testing.assert_allclose(x[3][inner[0], 16:25], x[2][inner], atol=2e-6)  # 1 px per view
    assert np.all(r.slopes[1, 2, 16:24, 16:24] == np.float32(1.0))
    assert np.all(r.visible[1, 2, 16:24, 16:24] == 1)
    # the oracle: the texture evaluated where each ray meets the plane, u0 = A u + w
    p = r.scene.layers[0][1]["texture"]
    tex = sm._make_texture(sm._layer_rng("texture", p["seed"]), p["components"], p["beta"], p["cutoff"])
    a = 0.8
    v = u = np.arange(40.0)
    v0, u0 = a * v + 0.8 * 0.25 * 20.0, a * u + 0.8 * 0.25 * 20.0  # centre view: v0 = A v - (m_l - m) k c
    arg = 2 * np.pi * (tex.fv[:, None, None] * v0[None, :, None] + tex.fu[:, None, None] * u0[None, None, :])
    want = p["mean"] + p["contrast"] * (tex.amp[:, None, None] * np.cos(arg + tex.phase[:, None, None])).sum(0)
    np.testing.assert_allclose(x[2][14:26, 14:26], want[14:26, 14:26], atol=1e-5)


def test_reference_through_a_refractor_keeps_what_appears_in_focus():
    shown = sm.render(_lens_scene(0.25))  # appears at slope 1, in the focus range [0, 2]
    np.testing.assert_array_equal(shown.reference, shown.clean)
    out_of_range = sm.render(_lens_scene(0.25, m_lens=-1.0, m=0.8))  # the lens itself is out of range
    direct = sm.render({**_lens_scene(0.25), "layers": _lens_scene(0.25)["layers"][:1]})
    np.testing.assert_array_equal(out_of_range.reference, direct.clean)
    # through a stronger lens (A = 0.56) the plane appears at slope 1.43, beyond a range
    # [0, 1.2]: the reference drops it there, as it drops any layer out of focus
    gone = sm.render({**_lens_scene(0.55), "geometry": {"views": [3, 5], "size": [40, 40], "slope_range": [0, 1.2]}})
    assert gone.slopes[1, 2, 20, 20] == pytest.approx(0.8 / 0.56, abs=1e-5)
    assert np.all(gone.reference[:, :, 20, 20] == 0) and np.all(gone.clean[:, :, 20, 20] > 0)


def test_quantise_rounds_to_levels_and_clips():
    r = sm.render(flat(0.5, size=(16, 16), effects=[{"type": "gaussian", "sigma": 0.4},
                                                   {"type": "quantise", "levels": 5}]))
    y = r.observed.astype(np.float64)
    np.testing.assert_array_equal(y * 4, np.round(y * 4))
    assert y.min() == 0 and y.max() == 1
    noisy = sm.render(flat(0.5, size=(16, 16), effects=[{"type": "gaussian", "sigma": 0.4}])).observed
    np.testing.assert_array_equal(y, np.round(np.clip(noisy.astype(np.float64), 0, 1) * 4) / 4)


def test_timings_name_every_effect(turbid):
    t = turbid.meta["timings"]
    assert t["layers_s"] > 0 and [(e["index"], e["type"]) for e in t["effects"]] == [(0, "backscatter"),
                                                                                    (1, "gaussian")]
    assert all(e["seconds"] > 0 for e in t["effects"])


def test_colour_layers_scale_by_colour():
    r = sm.render(scene(channels=3, layers=[{"type": "plane", "slope": 0.2, "color": [1.0, 0.5, 0.0], "mean": 0.4}]))
    np.testing.assert_allclose(r.clean[..., 1], 0.5 * r.clean[..., 0], atol=1e-6)
    assert np.all(r.clean[..., 2] == 0)


def test_physical_geometry_relates_depth_and_slope():
    geo = {"spacing": 0.002, "focal": 0.01, "pitch": 1e-5, "focus_depth": 1.0}
    r = sm.render(scene(geometry=geo, layers=[{"type": "plane", "depth": 2.0}]))
    assert r.slopes[0, 0, 0, 0] == pytest.approx(2.0 * (1 - 1 / 2.0), abs=1e-6)  # scale (1/fd - 1/z)
    np.testing.assert_allclose(r.depth(), 2.0, rtol=1e-6)
    with pytest.raises(ParameterError, match="not both"):
        sm.Scene.from_dict(scene(geometry=geo, layers=[{"type": "plane", "depth": 2.0, "slope": 1.0}]))


# ----------------------------------------------------------------------------- effects


def _recording(monkeypatch, name, log):
    """Wrap an effect's apply to record its input, output and a stream's state."""
    eff = sm.EFFECTS[name]

    def apply(x, p, streams, ctx):
        out = eff.apply(x, p, streams, ctx)
        log.append({"in": x.copy(), "out": out.copy(),
                    "state": {c: streams(c).bit_generator.state for c in ("noise", "shot", "read", "salt_pepper")}})
        return out

    monkeypatch.setitem(sm.EFFECTS, name, dataclasses.replace(eff, apply=apply))


class _Recorded(np.random.SeedSequence):
    """A SeedSequence that records the spawn key of every instance made."""

    made: list = []

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        _Recorded.made.append(tuple(self.spawn_key))


@pytest.fixture
def generators(monkeypatch):
    """The spawn keys of every seeded generator created while the test runs: 3-key ones are
    effect streams ``(crc32(type), occurrence, crc32(component))``, 1-key ones layers'."""
    monkeypatch.setattr(np.random, "SeedSequence", _Recorded)
    _Recorded.made = []
    return _Recorded.made


def _effect_keys(made):
    return {k for k in made if len(k) == 3}


RANDOM = {"gaussian": ("noise",), "lowlight": ("shot", "read", "salt_pepper")}
ALL_EFFECTS = {
    "gaussian": {"type": "gaussian", "sigma": 0.05},
    "lowlight": {"type": "lowlight", "photons": 300, "read_noise": 2, "salt_pepper": 0.01},
    "quantise": {"type": "quantise", "levels": 32},
    "backscatter": {"type": "backscatter", "attenuation": 0.4, "veil": 0.1,
                    "light": {"position": [0.1, 0.0, 0.0], "strength": 0.05}},
    "vignetting": {"type": "vignetting", "strength": 0.2},
}


@settings(max_examples=20, deadline=None)
@given(listed=st.lists(st.sampled_from(sorted(ALL_EFFECTS)), max_size=4, unique=True))
def test_unlisted_effects_draw_nothing(listed):
    """Exactly the listed effects' own noise components get a generator, each its own; the
    deterministic effects and the unlisted ones create none, and numpy's global state is
    never touched."""
    listed = sorted(listed, key=lambda e: e != "backscatter")
    spec = scene(views=(3, 3), size=(12, 12), geometry=GEO,
                 layers=[{"type": "plane", "slope": 0.3, "components": 8},
                         {"type": "particles", "slope_range": [-1.0, -0.5], "count": 3}],
                 effects=[ALL_EFFECTS[e] for e in listed])
    before = np.random.get_state()[1].copy()
    old = np.random.SeedSequence
    np.random.SeedSequence = _Recorded
    _Recorded.made = []
    try:
        sm.render(spec, seed=3)
    finally:
        np.random.SeedSequence = old
    expect = {(sm._key(e), 0, sm._key(c)) for e in listed for c in RANDOM.get(e, ())}
    assert _effect_keys(_Recorded.made) == expect
    assert len([k for k in _Recorded.made if len(k) == 3]) == len(expect)  # one generator each
    np.testing.assert_array_equal(np.random.get_state()[1], before)


def test_deterministic_effects_create_no_generator(generators):
    spec = scene(geometry=GEO, layers=[{"type": "plane", "slope": 0.0}],
                 effects=[ALL_EFFECTS[e] for e in ("backscatter", "quantise", "vignetting")])
    sm.render(spec)
    assert _effect_keys(generators) == set() and generators  # the plane's texture did draw
    sm.render(scene(layers=[{"type": "plane", "slope": 0.0}]))
    assert _effect_keys(generators) == set()


def test_render_is_deterministic_across_processes():
    spec = sm.load_scene("lowlight").to_dict()
    spec["geometry"]["size"] = [24, 24]
    code = (f"import hashlib; from gpulf import simulate as sm; r = sm.render({spec!r}, seed=9); "
            "print(hashlib.sha256(r.observed.tobytes()).hexdigest())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == hashlib.sha256(sm.render(spec, seed=9).observed.tobytes()).hexdigest()


def test_unlisted_effect_is_never_called(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("an unlisted effect ran")

    for name in ("lowlight", "backscatter", "vignetting"):
        monkeypatch.setitem(sm.EFFECTS, name, dataclasses.replace(sm.EFFECTS[name], check=boom, apply=boom))
    r = sm.render(flat(effects=[{"type": "gaussian", "sigma": 0.1}]))
    assert r.observed.std() > 0.05
    with pytest.raises(AssertionError):  # and the patch is live: listing one calls it
        sm.render(flat(effects=[{"type": "vignetting"}]))


def test_no_effects_observed_equals_clean():
    r = sm.render(scene(layers=[{"type": "plane", "slope": 0.3}]))
    np.testing.assert_array_equal(r.observed, r.clean)
    assert r.observed is not r.clean


def test_removing_an_effect_leaves_other_draws_identical(monkeypatch):
    log = []
    _recording(monkeypatch, "gaussian", log)
    low = {"type": "lowlight", "photons": 1000, "salt_pepper": 0.01}
    gauss = {"type": "gaussian", "sigma": 0.05}
    sm.render(flat(effects=[low, gauss]), seed=7)
    sm.render(flat(effects=[gauss]), seed=7)
    a, b = log
    assert a["state"] == b["state"]  # the same generator, bit for bit
    na = a["out"].astype(np.float64) - a["in"]
    nb = b["out"].astype(np.float64) - b["in"]
    np.testing.assert_allclose(na, nb, atol=1e-6)  # float32 rounding of x + noise only
    assert na.std() > 0.04


def test_salt_and_pepper_positions_do_not_depend_on_earlier_effects():
    low = [{"type": "lowlight", "photons": 1e6, "salt_pepper": 0.02}, {"type": "quantise", "levels": 256}]
    plain = sm.render(flat(0.5, effects=low), seed=3).observed
    noisy = sm.render(flat(0.5, effects=[{"type": "gaussian", "sigma": 0.02}, *low]), seed=3).observed
    hit_a = (plain == 0) | (plain == 1)
    hit_b = (noisy == 0) | (noisy == 1)
    assert hit_a.sum() > 50
    np.testing.assert_array_equal(hit_a, hit_b)
    np.testing.assert_array_equal(plain[hit_a], noisy[hit_b])


def test_each_occurrence_has_its_own_stream():
    g = {"type": "gaussian", "sigma": 0.1}
    one = sm.render(flat(0.5, effects=[g]), seed=1).observed
    two = sm.render(flat(0.5, effects=[g, g]), seed=1).observed
    second = two.astype(np.float64) - one
    first = one.astype(np.float64) - 0.5
    assert abs(np.corrcoef(first.ravel(), second.ravel())[0, 1]) < 0.05
    assert second.std() == pytest.approx(0.1, rel=0.05)


def test_seed_changes_noise_only_and_render_is_deterministic():
    spec = scene(layers=[{"type": "plane", "slope": 0.5}], effects=[{"type": "gaussian", "sigma": 0.1}])
    a, b, c = sm.render(spec, seed=1), sm.render(spec, seed=1), sm.render(spec, seed=2)
    np.testing.assert_array_equal(a.observed, b.observed)
    np.testing.assert_array_equal(a.clean, c.clean)
    assert not np.array_equal(a.observed, c.observed)
    assert sm.render({**spec, "seed": 2}).seed == 2


def test_gaussian_sample_std_matches_sigma():
    n = 3 * 3 * 32 * 32
    r = sm.render(flat(0.5, size=(32, 32), channels=3, effects=[{"type": "gaussian", "sigma": [0.05, 0.1, 0.2]}]))
    noise = (r.observed.astype(np.float64) - 0.5).reshape(-1, 3)
    se = np.array([0.05, 0.1, 0.2]) / math.sqrt(2 * n)  # standard error of a sample std
    assert np.all(np.abs(noise.std(axis=0) - [0.05, 0.1, 0.2]) < 6 * se)
    assert np.all(np.abs(noise.mean(axis=0)) < 6 * np.array([0.05, 0.1, 0.2]) / math.sqrt(n))


def test_gaussian_clip_keeps_range():
    r = sm.render(flat(0.5, effects=[{"type": "gaussian", "sigma": 1.0, "clip": True}]))
    assert r.observed.min() == 0 and r.observed.max() == 1


def test_lowlight_follows_poisson_gaussian_theory():
    # DN = gain (Poisson(photons x) + read N(0,1)) / photons: mean gain x,
    # variance gain^2 (photons x + read^2) / photons^2
    x, photons, read, gain = 0.3, 100.0, 3.0, 1.5
    r = sm.render(flat(x, size=(48, 48), effects=[{"type": "lowlight", "photons": photons, "read_noise": read, "gain": gain}]))
    y = r.observed.astype(np.float64).ravel()
    n = y.size
    mean, var = gain * x, gain**2 * (photons * x + read**2) / photons**2
    assert abs(y.mean() - mean) < 5 * math.sqrt(var / n)
    assert abs(y.var() / var - 1) < 5 * math.sqrt(2 / n) + 0.01


def test_lowlight_then_quantise_quantizes_and_salts():
    r = sm.render(flat(0.5, size=(48, 48), effects=[{"type": "lowlight", "photons": 1e6, "salt_pepper": 0.05},
                                                    {"type": "quantise", "levels": 16}]))
    y = r.observed.astype(np.float64)
    np.testing.assert_allclose(y * 15, np.round(y * 15), atol=1e-5)
    hit = (y == 0) | (y == 1)
    n = y.size
    assert abs(hit.mean() - 0.05) < 5 * math.sqrt(0.05 * 0.95 / n)
    assert abs((y == 1).sum() / hit.sum() - 0.5) < 0.1
    assert np.all(np.abs(y[~hit] - 0.5) <= 1 / 15 + 1e-6)


def test_backscatter_zero_attenuation_is_identity():
    spec = scene(layers=[{"type": "plane", "slope": 0.2, "depth": 3.0}],
                 effects=[{"type": "backscatter", "attenuation": 0.0, "veil": 0.7}])
    r = sm.render(spec)
    np.testing.assert_array_equal(r.observed, r.clean)


def test_backscatter_formula_and_far_limit():
    c, veil = 0.5, [0.2, 0.4, 0.6]
    near = {"type": "plane", "slope": 0.0, "depth": 2.0, "extent": {"shape": "rect", "center": [5.5, 5.5], "size": [6.0, 6.0]}}
    far = {"type": "plane", "slope": 0.0, "depth": 1e4}
    r = sm.render(scene(size=(24, 24), channels=3, layers=[far, near], effects=[{"type": "backscatter", "attenuation": c, "veil": veil}]))
    att = math.exp(-c * 2.0)
    inside = (1, 1, slice(4, 8), slice(4, 8))
    np.testing.assert_allclose(r.observed[inside], r.clean[inside] * att + np.array(veil) * (1 - att), atol=1e-6)
    np.testing.assert_allclose(r.observed[1, 1, 16:, 16:], np.broadcast_to(veil, (8, 8, 3)), atol=1e-6)
    # open water (no layer at all) shows the veil alone
    bg = sm.render(scene(channels=3, effects=[{"type": "backscatter", "attenuation": c, "veil": veil}]))
    np.testing.assert_allclose(bg.observed, np.broadcast_to(veil, bg.observed.shape), atol=1e-7)


def test_backscatter_depth_from_geometry():
    geo = {"spacing": 0.002, "focal": 0.01, "pitch": 1e-5, "focus_depth": 1.0}
    r = sm.render(scene(geometry=geo, layers=[{"type": "plane", "slope": -1.0}],
                        effects=[{"type": "backscatter", "attenuation": 1.0, "veil": 0.5}]))
    z = 1.0 / (1.0 / 1.0 + 1.0 / 2.0)  # slope = 2 (1/fd - 1/z)
    assert z == pytest.approx(depth_from_slope(-1.0, Geometry(**geo)))
    att = math.exp(-z)
    np.testing.assert_allclose(r.observed, r.clean * att + 0.5 * (1 - att), atol=1e-6)


def test_medium_applies_per_layer_then_composites():
    """Behind a half-transparent near layer the far one keeps its own attenuation: the
    observed light is the composite of each layer through the water in front of it."""
    c, veil = 0.5, 0.3
    far = {"type": "plane", "slope": 0.0, "depth": 4.0, "seed": 1}
    near = {"type": "plane", "slope": 0.0, "depth": 1.0, "seed": 2, "opacity": 0.4}
    spec = scene(size=(16, 16), layers=[far, near], effects=[{"type": "backscatter", "attenuation": c, "veil": veil}])
    r = sm.render(spec)
    f = sm.render({**spec, "layers": [far], "effects": []}).clean.astype(np.float64)
    n = sm.render({**spec, "layers": [{**near, "opacity": 1.0}], "effects": []}).clean.astype(np.float64)

    def water(x, z):
        return x * math.exp(-c * z) + veil * (1 - math.exp(-c * z))

    np.testing.assert_allclose(r.observed, 0.6 * water(f, 4.0) + 0.4 * water(n, 1.0), atol=1e-6)
    # the medium applied after compositing, at the depth of the stronger layer, is off by ~0.1
    assert np.abs(water(r.clean, 4.0) - r.observed).max() > 0.05


def test_medium_at_anti_aliased_edges_and_particles():
    """Every sample's light is sum_k w_k (x_k T_k + A_k): the compositing weights w_k (from the
    clean render of each layer alone) against the per-layer medium, at soft edges too."""
    c, veil = 0.8, 0.25
    layers = [{"type": "plane", "slope": 0.0, "depth": 3.0, "seed": 1},
              {"type": "plane", "slope": 0.0, "depth": 1.0, "seed": 2, "mean": 0.8,
               "extent": {"shape": "disc", "center": [8.3, 8.1], "radius": 4.6, "softness": 2.0}}]
    spec = scene(views=(1, 1), size=(16, 16), layers=layers,
                 effects=[{"type": "backscatter", "attenuation": c, "veil": veil}])
    r = sm.render(spec)
    one = [sm.render({**spec, "layers": [dict(p, extent=None) if "extent" in p else p], "effects": []}).clean
           for p in layers]
    # the near disc's coverage, from a render of the disc alone in white over black
    alpha = sm.render({**spec, "layers": [dict(layers[1], mean=1.0, contrast=0.0)], "effects": []}).clean
    t = [math.exp(-c * 3.0), math.exp(-c * 1.0)]
    expect = (1 - alpha) * (one[0] * t[0] + veil * (1 - t[0])) + alpha * (one[1] * t[1] + veil * (1 - t[1]))
    soft = (alpha > 0.05) & (alpha < 0.95)
    assert soft.sum() > 20
    np.testing.assert_allclose(r.observed, expect, atol=2e-6)


def test_lamp_backscatter_is_gathered_at_near_depths():
    """A lamp beside the camera lights the water: open water shows the scattered light, it
    is view-dependent, and the views agree best when refocused at the near depths where the
    beam enters the view (slope far below the target's), not at the target."""
    lamp = {"position": [0.12, -0.04, 0.0], "direction": [-0.08, 0.03, 1.0], "half_angle": 22, "edge": 2.5,
            "strength": 0.05}
    spec = scene(views=(9, 9), size=(48, 48), geometry={**GEO, "spacing": 0.003},
                 effects=[{"type": "backscatter", "attenuation": 0.3, "light": lamp}])
    x = sm.render(spec).observed[..., 0].astype(np.float64)
    assert x.min() > 0.005
    assert np.abs(x[0, 0] - x[8, 8]).max() > 0.01  # the views differ

    def spread(m):  # disagreement of the views after shifting each by the slope m
        crop = (slice(12, 36), slice(12, 36))
        views = [np.roll(x[t, s], (-round(m * (t - 4)), -round(m * (s - 4))), (0, 1))[crop]
                 for t in range(9) for s in range(9)]
        return np.var(views, axis=0).mean()

    slopes = np.arange(-3.0, 1.01, 0.25)
    best = slopes[np.argmin([spread(m) for m in slopes])]
    assert best <= -1.0  # measured: -3, the slope of 0.5 m, where the beam fills the view ...
    assert spread(best) < 0.6 * spread(0.0)  # ... and the target's slope 0 aligns it worse (0.4x)


def test_vignetting_gain():
    r = sm.render(flat(0.8, views=(3, 3), size=(9, 9), effects=[{"type": "vignetting", "strength": 0.5, "power": 2, "view_strength": 0.2}]))
    o = r.observed[..., 0]
    assert o[1, 1, 4, 4] == pytest.approx(0.8)
    assert o[1, 1, 0, 0] == pytest.approx(0.8 * 0.5)
    assert o[0, 0, 4, 4] == pytest.approx(0.8 * 0.8)
    assert o[0, 1, 4, 4] == pytest.approx(0.8 * (1 - 0.2 * 0.5))


# ----------------------------------------------------------------------------- the spec


@pytest.mark.parametrize(
    "spec, err, words",
    [
        ({**scene(), "colour": 1}, ParameterTypeError, ["'colour'", "allowed keys", "background"]),
        (scene(geometry={"grid": 3}), ParameterTypeError, ["'grid'", "views"]),
        (scene(layers=[{"type": "plane", "slop": 0.3}]), ParameterTypeError, ["'slop'", "slope"]),
        (scene(effects=[{"type": "gaussian", "sigma": 0.1, "sgima": 2}]), ParameterTypeError, ["'sgima'", "sigma"]),
        (scene(layers=[{"type": "plane", "slope": 0, "extent": {"shape": "rect", "size": [2, 2], "radius": 1}}]),
         ParameterTypeError, ["radius"]),
        (scene(effects=[{"type": "gaussian", "sigma": -0.1}]), ParameterError, ["sigma", "-0.1", "[0, 100]"]),
        (scene(effects=[{"type": "gaussian"}]), ParameterError, ["sigma", "missing"]),
        (scene(effects=[{"type": "blur"}]), ParameterError, ["blur", "gaussian"]),
        (scene(layers=[{"type": "cube"}]), ParameterError, ["cube", "plane"]),
        (scene(layers=[{"type": "plane"}]), ParameterError, ["slope"]),
        (scene(layers=[{"type": "plane", "slope": "1"}]), ParameterTypeError, ["slope"]),
        (scene(layers=[{"type": "plane", "slope": 0, "cutoff": 0.6}]), ParameterError, ["cutoff", "0.6"]),
        (scene(layers=[{"type": "plane", "slope": 0, "color": [1, 1]}]), ParameterError, ["color", "1 entries"]),
        (scene(views=(0, 3)), ParameterError, ["views"]),
        (scene(channels=2), ParameterError, ["channels", "1 or 3"]),
        (scene(layers=[{"type": "tilted", "slope_range": [0, 80.0]}]), ParameterError, ["folds"]),
        (scene(layers=[{"type": "tilted", "slope_range": [0, 3.0], "cutoff": 0.45}]), ParameterError, ["Nyquist"]),
        (scene(layers=[{"type": "particles", "slope_range": [0, 1]}]), ParameterError, ["count", "density"]),
        (scene(layers=[{"type": "particles", "slope_range": [1, 0], "count": 3}]), ParameterError, ["ascending"]),
        (scene(layers=[{"type": "checkerboard", "slope": 0, "square": 1, "cutoff": 0.2}]), ParameterError, ["fundamental"]),
        (scene(layers=[{"type": "plane", "slope": 0}], effects=[{"type": "backscatter", "attenuation": 1, "veil": 0}]),
         ParameterError, ["backscatter", "depth"]),
        (scene(effects=[{"type": "quantise", "levels": 1}]), ParameterError, ["levels", "[2, "]),
        (scene(effects=[{"type": "lowlight", "photons": 10, "levels": 64}]), ParameterTypeError,
         ["'levels'", "salt_pepper"]),
        (scene(effects=[{"type": "gaussian", "sigma": 0.1}, {"type": "backscatter", "attenuation": 1}]),
         ParameterError, ["effects[1]", "before the camera effects", "gaussian"]),
        (scene(effects=[{"type": "backscatter", "attenuation": 1, "light": {"position": [0.1, 0, 0], "strength": 1}}]),
         ParameterError, ["lamp", "geometry"]),
        (scene(geometry=GEO, effects=[{"type": "backscatter", "attenuation": 1,
                                       "light": {"position": [0.1, 0, 0.05], "strength": 1}}]),
         ParameterError, ["lamp", "z <= 0"]),
        (scene(geometry=GEO, effects=[{"type": "backscatter", "attenuation": 1,
                                       "light": {"position": [0.001, 0, 0], "strength": 1}}]),
         ParameterError, ["lamp", "camera spacing"]),
        (scene(geometry=GEO, effects=[{"type": "backscatter", "attenuation": 1,
                                       "light": {"position": [0.1, 0, 0], "strength": 1, "colour": 1}}]),
         ParameterTypeError, ["'colour'", "half_angle"]),
        (scene(layers=[{"type": "checkerboard", "slope": 0, "slope_range": [0, 1]}]), ParameterError, ["not both"]),
        (scene(layers=[{"type": "checkerboard", "slope": 0, "axis": "v"}]), ParameterError, ["axis", "tilted"]),
        (scene(layers=[{"type": "refractor", "slope": 0}]), ParameterError, ["refractor", "extent"]),
        (scene(layers=[{"type": "particles", "slope_range": [1, 2], "count": 2},
                       {"type": "refractor", "slope": 0, "extent": {"shape": "disc", "radius": 4}}]),
         ParameterError, ["layers[0] (particles)", "plane, specular, checkerboard"]),
        (scene(layers=[{"type": "plane", "slope": 9.0},
                       {"type": "refractor", "slope": 0, "power": 0.2, "extent": {"shape": "disc", "radius": 4}}]),
         ParameterError, ["layers[0]", "magnified", "5x"]),
        (scene(layers=[{"type": "plane", "slope": 1.0, "depth": 2.0},
                       {"type": "refractor", "slope": 0, "depth": 1.0, "extent": {"shape": "disc", "radius": 4}}],
               effects=[{"type": "backscatter", "attenuation": 1}]),
         ParameterError, ["refracting patch", "medium"]),
        (scene(effects=[{"type": "lowlight", "photons": 10, "salt_pepper": 2}]), ParameterError, ["salt_pepper"]),
        ({"layers": []}, ParameterError, ["geometry"]),
        ({**scene(), "layers": {"type": "plane"}}, ParameterTypeError, ["layers", "list"]),
    ],
)
def test_bad_specs_raise_documented_errors(spec, err, words):
    with pytest.raises(err) as info:
        sm.Scene.from_dict(spec)
    for w in words:
        assert w in str(info.value)


def test_bad_spec_raises_before_any_rendering(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("rendered before validating")

    monkeypatch.setitem(sm.LAYERS, "plane", dataclasses.replace(sm.LAYERS["plane"], render=boom))
    with pytest.raises(ParameterError):
        sm.render(scene(layers=[{"type": "plane", "slope": 0}], effects=[{"type": "gaussian", "sigma": -1}]))


def test_toml_json_and_dict_give_identical_renders(tmp_path):
    text = """
seed = 4
[geometry]
views = [3, 5]
size = [20, 24]
channels = 3
[[layers]]
type = "plane"
slope = 0.4
seed = 2
color = [1.0, 0.8, 0.6]
[[layers]]
type = "particles"
slope_range = [-1.0, -0.5]
count = 12
[[effects]]
type = "gaussian"
sigma = 0.05
[[effects]]
type = "vignetting"
strength = 0.2
"""
    path = tmp_path / "s.toml"
    path.write_text(text)
    spec = {"seed": 4, "geometry": {"views": [3, 5], "size": [20, 24], "channels": 3},
            "layers": [{"type": "plane", "slope": 0.4, "seed": 2, "color": [1.0, 0.8, 0.6]},
                       {"type": "particles", "slope_range": [-1.0, -0.5], "count": 12}],
            "effects": [{"type": "gaussian", "sigma": 0.05}, {"type": "vignetting", "strength": 0.2}]}
    js = tmp_path / "s.json"
    js.write_text(json.dumps(spec))
    a, b, c, d = sm.render(path), sm.render(spec), sm.render(sm.load_scene(str(path))), sm.render(js)
    for x in (b, c, d):
        np.testing.assert_array_equal(a.observed, x.observed)
        np.testing.assert_array_equal(a.slopes, x.slopes)
    assert sm.Scene.from_file(path).to_dict() == spec == sm.Scene.from_file(js).to_dict()


def test_scene_files_errors(tmp_path):
    with pytest.raises(InputFileNotFoundError):
        sm.load_scene(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("[geometry\nviews = 3")
    with pytest.raises(FormatError, match="TOML"):
        sm.load_scene(bad)
    bad_json = tmp_path / "bad.json"
    bad_json.write_text('{"geometry": {"views": [3, 3],}')
    with pytest.raises(FormatError, match="not valid JSON"):
        sm.load_scene(bad_json)
    with pytest.raises(ParameterTypeError):
        sm.load_scene(3)


@settings(max_examples=25, deadline=None)
@given(
    views=st.tuples(st.integers(1, 4), st.integers(1, 4)),
    size=st.tuples(st.integers(1, 13), st.integers(1, 13)),
    channels=st.sampled_from([1, 3]),
    kinds=st.lists(st.sampled_from(["plane", "tilted", "checkerboard", "tilted checkerboard", "particles",
                                    "specular"]), max_size=3),
    effects=st.lists(st.sampled_from(["gaussian", "lowlight", "quantise", "backscatter", "vignetting"]), max_size=3),
    seed=st.integers(0, 2**32),
)
def test_render_shapes_and_ranges(views, size, channels, kinds, effects, seed):
    layer_specs = {
        "plane": {"type": "plane", "slope": 0.7, "depth": 2.0, "components": 16},
        "tilted": {"type": "tilted", "slope_range": [0.2, 0.1], "depth": 3.0, "components": 16, "cutoff": 0.3},
        "checkerboard": {"type": "checkerboard", "slope": -0.4, "depth": 1.0, "square": 3},
        "tilted checkerboard": {"type": "checkerboard", "slope_range": [-0.4, 0.2], "depth": 1.0, "square": 3,
                                "cutoff": 0.3},
        "particles": {"type": "particles", "slope_range": [-1.5, 0.5], "count": 5, "depth": 0.5},
        "specular": {"type": "specular", "slope": 0.1, "depth": 1.5, "components": 16, "highlight": 0.4},
    }
    effect_specs = {
        "gaussian": {"type": "gaussian", "sigma": 0.1, "clip": True},
        "lowlight": {"type": "lowlight", "photons": 50, "read_noise": 2, "salt_pepper": 0.01},
        "quantise": {"type": "quantise", "levels": 64},
        "backscatter": {"type": "backscatter", "attenuation": 0.3, "veil": 0.4},
        "vignetting": {"type": "vignetting", "strength": 0.3, "view_strength": 0.1},
    }
    effects = sorted(effects, key=lambda e: e != "backscatter")  # the medium comes first
    spec = scene(views=views, size=size, channels=channels, layers=[layer_specs[k] for k in kinds],
                 effects=[effect_specs[e] for e in effects], geometry={"slope_range": [0.0, 0.5]})
    try:
        r = sm.render(spec, seed=seed)
    except ParameterError as exc:  # a slope ramp too steep for so small a view is refused, and says so
        assert "slope_range" in str(exc) and min(size) <= 4, str(exc)
        assume(False)
    shape = (*views, *size, channels)
    assert r.clean.shape == r.observed.shape == shape
    assert r.slopes.shape == r.visible.shape == shape[:4]
    assert r.clean.dtype == r.observed.dtype == r.slopes.dtype == np.float32
    for a in (r.clean, r.observed, r.reference):
        assert a.shape == shape and a.dtype == np.float32
        assert np.all(np.isfinite(a)) and a.min() >= 0 and a.max() <= 1
    assert np.all(np.isnan(r.slopes) == (r.visible < 0))
    assert [e["index"] for e in r.meta["timings"]["effects"]] == list(range(len(effects)))


# ----------------------------------------------------------------------------- helpers


def test_plane_lf_shapes_and_errors():
    a = sm.plane_lf((2, 3, 8, 10), 0.5, seed=1)
    b = sm.plane_lf((2, 3, 8, 10, 3), 0.5, seed=1)
    assert a.shape == (2, 3, 8, 10) and b.shape == (2, 3, 8, 10, 3) and a.dtype == np.float32
    np.testing.assert_array_equal(a, b[..., 1])
    with pytest.raises(ParameterError):
        sm.plane_lf((2, 3, 8), 0.5)
    with pytest.raises(ParameterTypeError, match="contrats"):
        sm.plane_lf((2, 3, 8, 8), 0.5, contrats=0.1)


@pytest.fixture(scope="module")
def turbid():
    return sm.render("turbid")


def test_builtin_scenes_load_and_render(turbid):
    assert {"demo", "awgn", "lowlight", "turbid", "occluders", "specular", "refracting"} <= set(sm.builtin_scenes())
    for name in sm.builtin_scenes():
        sm.load_scene(name)
    r = turbid
    white, black = r.meta["checker_masks"][0]
    assert white.sum() > 100 and black.sum() > 100
    assert r.observed.shape == (9, 9, 96, 96, 3)
    lf = r.lightfield()
    assert lf.meta["slopes"].shape == (96, 96) and lf.geometry is not None
    np.testing.assert_array_equal(r.lightfield("reference").data, r.reference)


@pytest.fixture(scope="module")
def demo():
    sc = sm.demo_scene()
    return sc, sm.render(sc)


def test_demo_scene_renders_at_about_14_db(demo):
    sc, r = demo
    assert r.observed.shape == (9, 9, 128, 128, 1)
    mse = np.mean((r.observed.astype(np.float64) - r.clean) ** 2)
    assert 13.7 < 10 * np.log10(1 / mse) < 14.3
    shown = np.unique(r.slopes[4, 4]).astype(np.float64)
    assert all(np.isclose(shown, m, atol=1e-6).any() for m in (0.0, 0.7, 1.4))
    small = sm.demo_scene(geometry={"size": [32, 32]}, effects=[])
    assert small.shape == (9, 9, 32, 32, 1) and small.effects == ()


def test_demo_hyperfan_beats_planar_focus(demo):
    from gpulf import design, reference

    sc, r = demo
    target = r.reference[4, 4, ..., 0].astype(np.float64)

    def score(img):
        return 10 * np.log10(1 / np.mean((img[..., 0] - target) ** 2))

    pad = (18, 18, 144, 144)
    hyper = score(reference.filter_fft(r.observed, design.hyperfan(pad, 0.0, 1.4, 0.05))[4, 4])
    planar = score(reference.filter_fft(r.observed, design.plane(pad, 0.7, 0.065))[4, 4])
    shift = score(reference.shift_sum(r.observed, 0.7))
    noisy = score(r.observed[4, 4])
    assert hyper > planar + 1.5 and hyper > shift + 3.0 and hyper > noisy + 8  # measured: +2.6, +4.3, +10


# ----------------------------------------------------------------------------- the reference


def _without(spec, layers=(), effects=True):
    """The spec with the layers at the given indices made invisible and (by default) no effects."""
    out = json.loads(json.dumps(spec))
    for i in layers:
        out["layers"][i]["opacity"] = 0.0
    if effects:
        out["effects"] = []
    return out


def test_reference_drops_out_of_range_layers_and_noise_and_keeps_textures():
    spec = scene(views=(3, 3), size=(16, 16), geometry={"slope_range": [0.0, 1.0]},
                 layers=[{"type": "plane", "slope": 1.0},                   # seed 0 by default
                         {"type": "plane", "slope": -3.0},                  # out of range
                         {"type": "particles", "slope_range": [-2.0, -0.5], "count": 9},  # out of range
                         {"type": "particles", "slope_range": [-0.5, 0.5], "count": 9},   # meets it
                         {"type": "plane", "slope": 0.0, "extent": {"shape": "disc", "radius": 5.0}}],  # seed 4
                 effects=[{"type": "gaussian", "sigma": 0.1}, {"type": "quantise", "levels": 8}])
    r = sm.render(spec)
    np.testing.assert_array_equal(r.reference, sm.render(_without(spec, layers=(1, 2))).clean)
    assert not np.array_equal(r.reference, r.clean)  # the occluders did show
    with pytest.raises(ParameterError, match="slope_range"):
        sm.render(scene()).lightfield("reference")
    assert sm.render(scene()).reference is None


def test_reference_keeps_gain_saturation_and_vignetting():
    x = 0.3
    chain = [{"type": "lowlight", "photons": 400, "read_noise": 2, "gain": 4.0, "salt_pepper": 0.01},
             {"type": "quantise", "levels": 64}, {"type": "vignetting", "strength": 0.4, "view_strength": 0.2}]
    spec = flat(x, views=(3, 3), size=(64, 64), effects=chain, geometry={"slope_range": [0, 1]})
    r = sm.render(spec)
    gain = sm.render(flat(1.0, views=(3, 3), size=(64, 64), effects=chain[2:])).observed  # the vignetting gain
    np.testing.assert_allclose(r.reference, np.minimum(4.0 * x, 1.0) * gain, rtol=1e-6)
    # what the camera records is, on average, the reference (saturation clips the noise too)
    err = (r.observed.astype(np.float64) - r.reference).mean(axis=(0, 1, 4))
    assert abs(err.mean()) < 0.01
    # the old target (no effect at all) is the wrong one: 8 dB worse a score for the raw input
    assert metrics.psnr(r.observed, r.reference) > metrics.psnr(r.observed, r.clean) + 5


def test_reference_keeps_attenuation_drops_scattered_light():
    c, veil = np.array([0.4, 0.2, 0.1]), np.array([0.2, 0.3, 0.4])
    spec = scene(channels=3, geometry={"slope_range": [-1, 1]}, layers=[{"type": "plane", "slope": 0.0, "depth": 2.0}],
                 effects=[{"type": "backscatter", "attenuation": list(c), "veil": list(veil)}])
    r = sm.render(spec)
    att = np.exp(-c * 2.0)
    np.testing.assert_allclose(r.reference, r.clean * att, rtol=1e-6)
    np.testing.assert_allclose(r.observed, r.clean * att + veil * (1 - att), rtol=1e-6)


@pytest.mark.parametrize("name, psnr", [("awgn", 13.9), ("lowlight", 12.9)])
def test_paper_noise_levels_against_the_reference(name, psnr):
    r = sm.render(name)
    assert metrics.psnr(r.observed, r.reference) == pytest.approx(psnr, abs=0.15)


def _focus(r, kind):
    label, family, params = next(f for f in FILTERS if f[1] == kind)
    return gpulf.filter(r.observed, passband(family, **params, **focus_slopes(family, r.scene.grid.slope_range)))


@pytest.mark.parametrize("name", ["occluders", "lowlight", "turbid"])
def test_hyperfan_ahead_of_planar_where_the_paper_shows_it(name, turbid):
    """With the demo's generic bandwidths (not tuned here), on the centre view."""
    r = turbid if name == "turbid" else sm.render(name)
    hyper, planar = _focus(r, "hyperfan")[4, 4], _focus(r, "plane")[4, 4]
    ref = r.reference[4, 4]
    assert metrics.psnr(hyper, ref) > metrics.psnr(planar, ref)
    if name == "turbid":  # the paper scores it by CNR: measured 18.9 against 16.8
        assert r.cnr(hyper) > r.cnr(planar) + 1.0 > r.cnr(r.observed[4, 4]) + 1.0


# ----------------------------------------------------------------------------- apply_effects


@pytest.mark.parametrize("name", ["demo", "lowlight", "specular"])
def test_apply_effects_reproduces_render(name):
    r = sm.render(name, seed=5)
    out = sm.apply_effects(r.clean, r.scene.to_dict()["effects"], 5)
    np.testing.assert_array_equal(out, r.observed)  # same checks, same streams, bit for bit


def test_apply_effects_medium_on_one_opaque_layer_matches_render():
    """A capture sees one surface per sample; a render with one opaque layer agrees."""
    spec = sm.load_scene("turbid").to_dict()
    spec["geometry"]["size"] = [32, 32]
    r = sm.render({**spec, "layers": [{"type": "tilted", "slope_range": [-0.75, 0.6], "seed": 3}]}, seed=5)
    effects = r.scene.to_dict()["effects"]
    via_depth = sm.apply_effects(r.clean, effects, 5, depth=r.depth(), geometry=r.scene.grid.geometry)
    np.testing.assert_allclose(via_depth, r.observed, atol=2e-6)
    via_slopes = sm.apply_effects(r.lightfield("clean"), effects, 5, slopes=r.slopes)
    np.testing.assert_allclose(via_slopes, r.observed, atol=2e-6)


def test_apply_effects_on_a_capture_like_array():
    x = sm.plane_lf((3, 3, 16, 16, 3), 0.4, seed=2)
    keep = x.copy()
    none = sm.apply_effects(x, [])
    assert none is not x and not np.shares_memory(none, x)
    np.testing.assert_array_equal(none, x)
    g = sm.apply_effects(x[..., 0].astype(np.float64), [{"type": "gaussian", "sigma": 0.1}], seed=1)
    assert g.shape == (3, 3, 16, 16) and g.dtype == np.float32
    assert (g - x[..., 0]).std() == pytest.approx(0.1, rel=0.1)
    np.testing.assert_array_equal(x, keep)  # the input is never modified
    # a centre-view slope map serves every view; depth through the geometry
    geo = Geometry(spacing=0.002, focal=0.01, pitch=1e-5, focus_depth=1.0)
    slopes = np.full((16, 16), -1.0)
    slopes[:4] = np.nan  # open water: the veil alone
    c, veil = 0.8, [0.1, 0.2, 0.3]
    out = sm.apply_effects(x, [{"type": "backscatter", "attenuation": c, "veil": veil}], slopes=slopes, geometry=geo)
    att = math.exp(-c * depth_from_slope(-1.0, geo))
    np.testing.assert_allclose(out[:, :, 4:], x[:, :, 4:] * att + np.array(veil) * (1 - att), atol=1e-6)
    np.testing.assert_allclose(out[:, :, :4], np.broadcast_to(veil, out[:, :, :4].shape), atol=1e-7)


def test_apply_effects_streams_are_independent_of_other_effects():
    x = np.full((2, 2, 16, 16, 1), 0.5, np.float32)
    gauss = {"type": "gaussian", "sigma": 0.05}
    alone = sm.apply_effects(x, [gauss], 4) - x
    after_vignetting = sm.apply_effects(x, [{"type": "vignetting", "strength": 0.0}, gauss], 4) - x
    np.testing.assert_allclose(after_vignetting, alone, atol=1e-7)


@pytest.mark.parametrize(
    "effects, kwargs, err, words",
    [
        ([{"type": "backscatter", "attenuation": 1, "veil": 0.2}], {}, ParameterError, ["backscatter", "depth", "slopes"]),
        ([{"type": "backscatter", "attenuation": 1, "veil": 0.2}], {"slopes": np.zeros((8, 8))}, ParameterError,
         ["geometry"]),
        ([{"type": "backscatter", "attenuation": 1, "veil": 0.2}], {"depth": np.zeros((8, 8))}, ParameterError,
         ["depth", "> 0"]),
        ([{"type": "backscatter", "attenuation": 1, "veil": 0.2}], {"depth": np.ones((7, 8))}, ParameterError,
         ["depth", "(8, 8)"]),
        ([{"type": "backscatter", "attenuation": 1, "veil": 0.2}], {"depth": np.ones((8, 8)), "slopes": np.ones((8, 8))},
         ParameterError, ["not both"]),
        ([{"type": "gaussian", "sigma": [0.1, 0.2]}], {}, ParameterError, ["sigma", "3 entries"]),
        ([{"type": "gaussian", "sgima": 0.1}], {}, ParameterTypeError, ["'sgima'", "sigma"]),
        ([{"type": "fog"}], {}, ParameterError, ["fog", "lowlight"]),
        ({"type": "gaussian", "sigma": 0.1}, {}, ParameterTypeError, ["effects", "list"]),
        ([{"type": "gaussian", "sigma": 0.1}], {"geometry": {"spacing": 1}}, ParameterTypeError, ["geometry"]),
    ],
)
def test_apply_effects_errors(effects, kwargs, err, words):
    with pytest.raises(err) as info:
        sm.apply_effects(np.zeros((2, 2, 8, 8, 3), np.float32), effects, **kwargs)
    for w in words:
        assert w in str(info.value)


def test_apply_effects_checks_every_effect_before_running_any(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("an effect ran before all were checked")

    monkeypatch.setitem(sm.EFFECTS, "gaussian", dataclasses.replace(sm.EFFECTS["gaussian"], apply=boom))
    with pytest.raises(ParameterError, match="backscatter"):
        sm.apply_effects(np.zeros((2, 2, 8, 8, 1)), [{"type": "gaussian", "sigma": 0.1},
                                                     {"type": "backscatter", "attenuation": 1, "veil": 0}])
