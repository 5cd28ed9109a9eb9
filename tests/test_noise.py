"""gpulf.noise: noise level estimated without ground truth, checked against known noise."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gpulf import LightField, noise, simulate
from gpulf.errors import ParameterError, ParameterTypeError

from ._data import data_folder
from ._scenes import THREE_PLANES

SCENE = THREE_PLANES


@pytest.fixture(scope="module")
def clean() -> np.ndarray:
    return simulate.render(SCENE).clean.astype(np.float64)


def _noisy(clean, sigma, seed):
    n = sigma * np.random.default_rng(seed).standard_normal(clean.shape)
    return (clean + n).astype(np.float32), float(np.sqrt((n * n).mean()))


@pytest.mark.parametrize("sigma", [0.05, 0.1, 0.2, 0.3])
def test_gaussian_sigma_within_10_percent_on_texture(clean, sigma):
    y, realised = _noisy(clean, sigma, seed=int(sigma * 100))
    est = noise.estimate(y)
    assert est.model == "gaussian" and est.channels == 1
    assert abs(est.sigma[0] / realised - 1) < 0.10
    assert 0 < est.fraction < 1 and est.samples > 10_000


@pytest.mark.parametrize("sigma", [0.1, 0.3])
def test_spectral_method(clean, sigma):
    y, realised = _noisy(clean, sigma, seed=21)
    est = noise.estimate(y, method="spectral")
    assert est.method == "spectral" and abs(est.sigma[0] / realised - 1) < 0.10
    with pytest.raises(ParameterError, match="spectral"):
        noise.estimate(y, "poisson-gaussian", method="spectral")


def test_hypercone_method_is_less_biased_by_texture_than_wavelet_mad(clean):
    y, realised = _noisy(clean, 0.03, seed=3)
    hc = noise.estimate(y).sigma[0]
    mad = noise.estimate(y, method="mad").sigma[0]
    assert abs(hc / realised - 1) < 0.10
    assert mad > 1.3 * realised  # fine texture inflates the Haar detail coefficients
    assert abs(hc - realised) < abs(mad - realised)


def test_per_channel_sigma_and_lightfield_input(clean):
    rgb = np.repeat(clean, 3, axis=-1)
    sig = np.array([0.05, 0.1, 0.2])
    n = np.random.default_rng(7).standard_normal(rgb.shape) * sig
    lf = LightField((rgb + n).astype(np.float32))
    est = noise.estimate(lf)
    realised = np.sqrt((n * n).mean(axis=(0, 1, 2, 3)))
    np.testing.assert_allclose(est.sigma, realised, rtol=0.10)
    assert est.rms_sigma == pytest.approx(np.sqrt(np.mean(np.square(est.sigma))))
    json.dumps(est.to_dict())


def test_missing_samples_are_ignored(clean):
    y, realised = _noisy(clean, 0.1, seed=5)
    y[2, 3, 10:14, 20:30] = np.nan
    est = noise.estimate(y)
    assert abs(est.sigma[0] / realised - 1) < 0.10


def _poisson_gaussian(clean, a, b, seed):
    rng = np.random.default_rng(seed)
    y = a * rng.poisson(clean / a) + np.sqrt(b) * rng.standard_normal(clean.shape)
    return y.astype(np.float32)


@pytest.mark.parametrize("a,b", [(0.02, 0.0025), (0.05, 0.0004)])
def test_poisson_gaussian_fit(clean, a, b):
    y = _poisson_gaussian(clean, a, b, seed=11)
    est = noise.estimate(y, "poisson-gaussian")
    assert est.gain[0] == pytest.approx(a, rel=0.2)
    # the scene's local means span about 0.3..0.7: the variance is pinned down there, the
    # intercept b (an extrapolation to 0) only loosely
    for x in (0.35, 0.5, 0.65):
        assert est.variance(x) == pytest.approx(a * x + b, rel=0.1)
    realised = float(np.sqrt(((y - clean) ** 2).mean()))
    assert est.sigma[0] == pytest.approx(realised, rel=0.05)


def test_lowlight_camera_rms_noise():
    spec = {**SCENE, "effects": [{"type": "lowlight", "photons": 200, "read_noise": 3.0}]}
    r = simulate.render(spec)
    est = noise.estimate(r.observed, "poisson-gaussian")
    realised = float(np.sqrt(((r.observed.astype(np.float64) - r.clean) ** 2).mean()))
    assert est.sigma[0] == pytest.approx(realised, rel=0.10)
    assert est.gain[0] == pytest.approx(1 / 200, rel=0.3)


def test_noise_gain_normalisation_is_exact_on_white_noise():
    """On pure white noise every kept sample's residual has variance sigma^2 exactly."""
    rng = np.random.default_rng(0)
    y = 0.1 * rng.standard_normal((9, 9, 48, 48)).astype(np.float32)
    spec = noise.spectrum(y)
    (z, _, _), = noise._residual_hypercone(spec, (-2.0, 2.0), 2.5, False)[0]
    assert np.mean(z * z) == pytest.approx(0.01, rel=0.02)


def test_bad_inputs_name_the_parameter(clean):
    y = clean.astype(np.float32)
    with pytest.raises(ParameterError, match="model"):
        noise.estimate(y, "laplace")
    with pytest.raises(ParameterError, match="method"):
        noise.estimate(y, method="pca")
    with pytest.raises(ParameterError, match="slope_range"):
        noise.estimate(y, slope_range=(2.0, -2.0))
    with pytest.raises(ParameterError, match="margin"):
        noise.estimate(y, margin=0.1)
    with pytest.raises(ParameterError, match="bins"):
        noise.estimate(y, "poisson-gaussian", bins=1)
    with pytest.raises(ParameterTypeError, match="spectrum"):
        noise.estimate(y, spectrum=np.zeros(3))
    with pytest.raises(ParameterError, match="views"):
        noise.estimate(y[:2, :2])
    with pytest.raises(ParameterError, match="angular bins"):
        noise.estimate(y[:3, :3], margin=2.5)  # 3 views: every angular bin is within 1.5 bins
    with pytest.raises(ParameterError, match="dimensions"):
        noise.estimate(y[0, 0])


def test_real_light_field_with_added_noise():
    from gpulf import io

    lf = io.read_hci(data_folder("hci-antinous"))
    x = lf.data[:, :, 192:320, 192:320, 1:2].astype(np.float64)  # 128x128 crop, green
    base = noise.estimate(x.astype(np.float32)).sigma[0]  # rendering + 8-bit noise, about 0.002
    for sigma in (0.05, 0.2):
        y, realised = _noisy(x, sigma, seed=1)
        est = noise.estimate(y).sigma[0]
        assert abs(est / np.hypot(realised, base) - 1) < 0.05
