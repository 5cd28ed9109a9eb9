"""Tests of gpulf.backscatter: the low-frequency veil estimate, its removal, and its use
around a focus filter on a flat checkerboard in turbid water (the paper's Section 7.1).

Oracles: analytic fields (constants, ramps, the vignetting formula), the CNR a perfect
subtraction would reach, and the same scene rendered without the degradation.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from gpulf import backscatter as bs
from gpulf import design, metrics, reference
from gpulf import simulate as sm
from gpulf.errors import ParameterError, ParameterTypeError
from gpulf.lightfield import LightField

from ._scenes import FLAT_TURBID

#: The scene's backscatter (per channel) and noise, and an uneven artificial light: the
#: registry's vignetting effect after the backscatter darkens target and veil alike.
BASE = FLAT_TURBID
BACKSCATTER, NOISE = BASE["effects"]
UNEVEN = {"type": "vignetting", "strength": 0.5, "power": 2.0}
SIGMA = 24.0  # px: 3 checker periods, a quarter of the 96-px view


def _spec(effects, **layer0):
    spec = copy.deepcopy(FLAT_TURBID)
    spec["layers"][0].update(layer0)
    spec["effects"] = effects
    return spec


def _gain(nv: int, nu: int) -> np.ndarray:
    """The vignetting gain of UNEVEN, from its formula (power 2, view_strength 0)."""
    yv, xu = np.arange(nv) - (nv - 1) / 2.0, np.arange(nu) - (nu - 1) / 2.0
    rho2 = (yv[:, None] ** 2 + xu[None, :] ** 2) / ((nv - 1) ** 2 / 4.0 + (nu - 1) ** 2 / 4.0)
    return 1.0 - UNEVEN["strength"] * rho2


# ----------------------------------------------------------------------------- the estimate


def test_estimate_of_a_constant_with_holes_is_the_constant_everywhere():
    x = np.full((2, 3, 20, 30, 2), 0.4, np.float32)
    x[..., 1] = 0.7
    x[0, 1, 5:9, 3:12] = np.nan  # missing samples must not spread
    w = np.ones(x.shape[:4], np.float32)
    w[1, 2, :, :10] = 0  # weight 0: ignored, whatever the value under it
    x[1, 2, :, :10] = 5.0
    b = bs.estimate(x, 6.0, weight=w)
    np.testing.assert_allclose(b[..., 0], 0.4, atol=5e-6)  # float32 FFT round-off
    np.testing.assert_allclose(b[..., 1], 0.7, atol=5e-6)


def test_estimate_keeps_a_linear_ramp_in_the_interior_and_kills_fine_texture():
    nv, nu = 64, 80
    v, u = np.meshgrid(np.arange(nv), np.arange(nu), indexing="ij")
    ramp = 0.2 + 0.003 * v - 0.002 * u  # a Gaussian's mean of a linear function is itself
    texture = 0.1 * np.cos(2 * np.pi * (v / 4.0 + u / 5.0))  # response exp(-2 pi^2 s^2 f^2) ~ 0
    x = np.broadcast_to((ramp + texture)[None, None, :, :, None], (1, 2, nv, nu, 1))
    b = bs.estimate(x, (5.0, 4.0))
    inner = (slice(None), slice(None), slice(20, -20), slice(20, -20), 0)
    np.testing.assert_allclose(b[inner], np.broadcast_to(ramp, (1, 2, nv, nu))[inner[:4]], atol=2e-5)
    # 4D input gives 4D output; a LightField is accepted
    assert bs.estimate(x[..., 0], 5.0).shape == (1, 2, nv, nu)
    np.testing.assert_array_equal(bs.estimate(LightField(np.ascontiguousarray(x)), (5.0, 4.0)), b)


def test_remove_offsets():
    x = np.random.default_rng(0).random((2, 2, 8, 8, 3)).astype(np.float32)
    bias = np.broadcast_to(np.array([0.1, 0.2, 0.3], np.float32), x.shape)
    np.testing.assert_allclose(bs.remove(x, bias), x, atol=1e-7)  # "mean" of a constant bias
    np.testing.assert_allclose(bs.remove(x, bias, offset=0.0), x - bias, atol=1e-7)
    np.testing.assert_allclose(bs.remove(x, bias, offset=[1, 2, 3]), x - bias + [1, 2, 3], atol=1e-6)


# ----------------------------------------------------------------------------- the turbid scene


def test_smooth_veil_is_removed():
    """Open water lit unevenly (no layers): only the veil, which compensation flattens."""
    spec = {"geometry": BASE["geometry"], "effects": [BACKSCATTER, UNEVEN]}
    veil = sm.render(spec).observed
    out = bs.compensate(veil, 8.0)
    inner = (4, 4, slice(24, 72), slice(24, 72))  # 3 sigma from the borders
    before = veil[inner].std(axis=(0, 1))
    assert np.all(before > 1e-3)
    assert np.all(out[inner].std(axis=(0, 1)) < 0.02 * before)
    mean = {"axis": (0, 1, 2, 3), "dtype": np.float64}  # "mean" offset: the overall level stays
    np.testing.assert_allclose(out.mean(**mean), veil.mean(**mean), atol=1e-6)


def test_zero_veil_leaves_the_interior_unchanged():
    """No veil, and a target filling the view: the lowpass is flat, nothing changes inside."""
    zero = {**BACKSCATTER, "veil": 0.0}
    obs = sm.render(_spec([zero, NOISE], extent=None)).observed
    out = bs.compensate(obs, 12.0)
    inner = (slice(None), slice(None), slice(16, -16), slice(16, -16))
    assert np.abs(out - obs)[inner].max() < 0.005  # contrast of the squares: ~0.25 to 0.55


def test_cnr_gain_matches_the_analytic_limit_without_noise():
    """Target alone, backscatter then uneven light, no noise: CNR against its closed form.

    Squares of level L_w, L_b (per channel) times the gain g give
    CNR = |L_w E_w g - L_b E_b g| / sqrt((L_w^2 V_w g + L_b^2 V_b g) / 2); removing the
    smooth part g (L_w + L_b) / 2 exactly would leave +-g (L_w - L_b) / 2, whose CNR is
    (E_w g + E_b g) / sqrt((V_w g + V_b g) / 2) whatever the levels.
    """
    target = sm.render({**_spec([]), "layers": BASE["layers"][:1]})  # the checkerboard only
    white, black = target.meta["checker_masks"][0]
    obs = sm.apply_effects(target.clean, [BACKSCATTER, UNEVEN], depth=target.depth())
    g = _gain(*white.shape)
    gw, gb = g[white], g[black]
    p = sm.load_scene(FLAT_TURBID).layers[0][1]
    att = np.exp(-np.asarray(BACKSCATTER["attenuation"]) * BASE["layers"][0]["depth"])
    veil = np.asarray(BACKSCATTER["veil"]) * (1 - att)
    lw, lb = p["white"] * p["color"] * att + veil, p["black"] * p["color"] * att + veil
    expect = np.mean(np.abs(lw * gw.mean() - lb * gb.mean()) / np.sqrt((lw**2 * gw.var() + lb**2 * gb.var()) / 2))
    limit = (gw.mean() + gb.mean()) / math.sqrt((gw.var() + gb.var()) / 2)
    raw = metrics.cnr(obs[4, 4], white, black)
    comp = metrics.cnr(bs.compensate(obs, SIGMA)[4, 4], white, black)
    assert raw == pytest.approx(expect, rel=0.02)  # the setup is what the formula says
    assert comp > 1.5 * raw  # measured: 36 vs 22
    assert 0.8 * limit < comp < 1.02 * limit  # the blend at the target's edge costs ~10 %


@pytest.fixture(scope="module")
def turbid():
    """The built-in scene as shipped (uniform veil on the target) and with uneven light."""
    uniform = sm.render(FLAT_TURBID)
    uneven = sm.render(_spec([BACKSCATTER, UNEVEN, NOISE]))
    H = design.hyperfan(uniform.observed.shape, *BASE["geometry"]["slope_range"], 0.06)
    return uniform, uneven, lambda x: reference.filter_fft(x, H)


def test_hyperfan_and_compensation_beat_either_alone(turbid):
    uniform, uneven, hyperfan = turbid
    white, black = uneven.meta["checker_masks"][0]

    def cnr(lf):
        return metrics.cnr(lf[4, 4], white, black)

    raw, hf = cnr(uneven.observed), cnr(hyperfan(uneven.observed))
    comp = cnr(bs.compensate(uneven.observed, SIGMA))
    before = cnr(bs.filter_with_compensation(uneven.observed, hyperfan, "before", SIGMA))
    after = cnr(bs.filter_with_compensation(uneven.observed, hyperfan, "after", SIGMA))
    assert comp > 1.05 * raw  # measured 12.2 vs 10.9: noise dominates without the hyperfan
    assert hf > 1.5 * comp  # the hyperfan rejects noise and the near particles
    assert before > 1.3 * hf and after > 1.3 * hf  # measured 31.4 vs 20.2
    assert before == pytest.approx(after, rel=0.02)  # both steps linear: they nearly commute
    # the oracle: the same scene lit evenly bounds what compensation can recover
    assert before < cnr(hyperfan(uniform.observed))


def test_uniform_veil_barely_changes_cnr(turbid):
    """A bias that is constant over the target cannot change CNR: only the edge blend does."""
    uniform, _, hyperfan = turbid
    white, black = uniform.meta["checker_masks"][0]
    raw = metrics.cnr(uniform.observed[4, 4], white, black)
    comp = metrics.cnr(bs.compensate(uniform.observed, SIGMA)[4, 4], white, black)
    assert comp == pytest.approx(raw, rel=0.1)


# ----------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    "kwargs, err, words",
    [
        ({"sigma_px": 0}, ParameterError, ["sigma_px", "(0, "]),
        ({"sigma_px": -2}, ParameterError, ["sigma_px"]),
        ({"sigma_px": math.nan}, ParameterError, ["sigma_px", "finite"]),
        ({"sigma_px": "8"}, ParameterTypeError, ["sigma_px"]),
        ({"sigma_px": (1, 2, 3)}, ParameterError, ["sigma_px", "2 entries"]),
        ({"where": "during"}, ParameterError, ["where", "before", "after"]),
        ({"offset": "median"}, ParameterError, ["offset", "mean"]),
        ({"offset": [0.1, 0.2]}, ParameterError, ["offset", "3 entries"]),
        ({"filter_fn": 3}, ParameterTypeError, ["filter_fn", "callable"]),
    ],
)
def test_bad_parameters_raise_before_any_work(kwargs, err, words):
    calls = []
    args = {"filter_fn": lambda x: calls.append(1) or x, "where": "after", "sigma_px": 4.0, **kwargs}
    with pytest.raises(err) as info:
        bs.filter_with_compensation(np.zeros((2, 2, 8, 8, 3), np.float32), **args)
    assert not calls
    for w in words:
        assert w in str(info.value)


def test_bad_arrays_raise():
    x = np.zeros((2, 2, 8, 8, 3), np.float32)
    with pytest.raises(ParameterError, match="dimensions"):
        bs.estimate(x[0, 0], 4.0)
    with pytest.raises(ParameterError, match="shape"):
        bs.remove(x, x[..., :2])
    with pytest.raises(ParameterError, match="non-finite"):
        bs.remove(x, np.full(x.shape, np.nan))
    with pytest.raises(ParameterError, match="weight"):
        bs.compensate(x, 4.0, weight=np.ones((2, 2, 8, 9)))
    with pytest.raises(ParameterError, match="keep the light field's shape"):
        bs.filter_with_compensation(x, lambda a: a[..., :1], "before", 4.0)
