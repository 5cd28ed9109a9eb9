"""FFT engines: the pruned axis-by-axis transforms against NumPy's full rfftn/irfftn."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gpulf import fftengine
from gpulf.errors import BackendError, MissingDependencyError, ParameterError, ParameterTypeError

HOST = ["scipy", "numpy"]


def _is_smooth(n: int, primes) -> bool:
    for p in primes:
        while n % p == 0:
            n //= p
    return n == 1


@pytest.mark.parametrize("name", HOST)
def test_rfftn_is_zero_padded_rfftn(name):
    eng = fftengine.get_engine(name)
    a = np.random.default_rng(0).random((3, 4, 5, 6), dtype=np.float32)
    F = (5, 7, 8, 10)
    X = eng.rfftn(eng.upload(a), F)
    assert X.dtype == np.complex64 and X.shape == (5, 7, 8, 6)
    np.testing.assert_allclose(eng.download(X), np.fft.rfftn(a.astype(np.float64), s=F, axes=(0, 1, 2, 3)), atol=2e-5)


@pytest.mark.parametrize("name", HOST)
def test_double_precision_stays_double(name):
    eng = fftengine.get_engine(name)
    a = np.random.default_rng(1).random((2, 3, 4, 5))
    X = eng.rfftn(a, (2, 3, 6, 8))
    assert X.dtype == np.complex128
    np.testing.assert_allclose(X, np.fft.rfftn(a, s=(2, 3, 6, 8), axes=(0, 1, 2, 3)), atol=1e-12)


@settings(max_examples=25, deadline=None)
@given(
    F=st.tuples(*[st.integers(1, 9)] * 4),
    lo=st.tuples(*[st.integers(0, 8)] * 4),
    n=st.tuples(*[st.integers(1, 9)] * 4),
    name=st.sampled_from(HOST),
)
def test_irfftn_crop_equals_full_inverse_cropped(F, lo, n, name):
    eng = fftengine.get_engine(name)
    rng = np.random.default_rng(sum(F) + sum(lo))
    fh = F[3] // 2 + 1
    X = (rng.standard_normal((*F[:3], fh)) + 1j * rng.standard_normal((*F[:3], fh))).astype(np.complex128)
    crop = tuple(slice(min(a, f - 1), min(a, f - 1) + m) for a, m, f in zip(lo, n, F))
    want = np.fft.irfftn(X, s=F, axes=(0, 1, 2, 3))[crop]
    got = eng.download(eng.irfftn(X.copy(), F, crop))
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, atol=1e-12)


@pytest.mark.parametrize("name", HOST)
def test_round_trip_product_is_circular_convolution(name):
    """irfftn(rfftn(x) rfftn(k)) is the circular convolution, checked by direct summation."""
    eng = fftengine.get_engine(name)
    rng = np.random.default_rng(2)
    F = (3, 4, 5, 6)
    x, k = rng.random(F), rng.random(F)
    y = eng.irfftn(eng.rfftn(x, F) * eng.rfftn(k, F), F, [slice(None)] * 4)
    want = np.zeros(F)
    for m in np.ndindex(*F):  # y[n] = sum_m x[m] k[(n - m) mod F]
        want += x[m] * np.roll(k, m, axis=(0, 1, 2, 3))
    np.testing.assert_allclose(y, want, atol=1e-10)


@pytest.mark.parametrize("name", HOST)
@pytest.mark.parametrize("real", [True, False])
def test_filter_batches_channels_and_equals_numpy(name, real):
    """Engine.filter: forward, product, cropped inverse; a fifth axis is a batch of channels,
    each filtered alike (a real spectrum through the real-product view of the spectrum)."""
    eng = fftengine.get_engine(name)
    rng = np.random.default_rng(5)
    a = rng.random((3, 4, 10, 12, 3), dtype=np.float32)
    F = (4, 6, 12, 16)
    crop = (slice(1, 4), slice(0, 4), slice(2, 9), slice(3, 14))
    shape = (*F[:3], F[3] // 2 + 1)
    spec = rng.random(shape).astype(np.float32)
    if not real:
        spec = (spec + 1j * rng.random(shape)).astype(np.complex64)
    got = eng.download(eng.filter(a, spec, F, crop))
    for c in range(3):
        want = np.fft.irfftn(np.fft.rfftn(a[..., c].astype(np.float64), F, axes=(0, 1, 2, 3)) * spec, F,
                             axes=(0, 1, 2, 3))[crop]
        np.testing.assert_allclose(got[..., c], want, atol=2e-5)
    one = eng.download(eng.filter(np.ascontiguousarray(a[..., 1]), spec, F, crop))
    np.testing.assert_allclose(one, got[..., 1], atol=1e-6)


@pytest.mark.parametrize("name", HOST)
def test_fast_len(name):
    eng = fftengine.get_engine(name)
    for n in (1, 7, 13, 97, 1000, 1031):
        m = eng.fast_len(n)
        assert m >= n and _is_smooth(m, (2, 3, 5, 7, 11))
        assert eng.fast_len(n, real=True) >= n


def test_smooth_len_even_for_vkfft_real_axes():
    assert fftengine._smooth_len(13, (2, 3, 5, 7, 11, 13), even=True) == 14
    assert fftengine._smooth_len(17, (2, 3, 5)) == 18


def test_get_engine_arguments():
    eng = fftengine.get_engine()
    assert eng.name == "scipy" and eng.on_host and eng.memory() is None
    assert fftengine.get_engine(eng) is eng
    assert fftengine.get_engine("SciPy", workers=1).workers == 1
    assert fftengine.get_engine("numpy").describe()["engine"] == "numpy"
    with pytest.raises(ParameterError, match="engine must be one of"):
        fftengine.get_engine("fftw")
    with pytest.raises(ParameterError, match="workers"):
        fftengine.get_engine("scipy", workers=0)
    with pytest.raises(ParameterTypeError, match="Engine instance"):
        fftengine.get_engine(eng, workers=2)
    with pytest.raises(ParameterTypeError, match="numpy"):
        fftengine.get_engine("numpy", workers=2)


def test_available_engines_lists_host_engines():
    names = fftengine.available_engines()
    assert names[:2] == ["scipy", "numpy"]
    assert set(names) <= set(fftengine.ENGINES)


@pytest.mark.parametrize("name, module", [("cupy", "cupy"), ("pyvkfft", "pyvkfft")])
def test_optional_engine_missing_names_the_extra(name, module):
    if importlib.util.find_spec(module) is not None:
        pytest.skip(f"{module} is installed here; its missing-extra message cannot be exercised")
    with pytest.raises(MissingDependencyError, match=r"pip install 'gpulf\["):
        fftengine.get_engine(name)


@pytest.mark.parametrize("name", ["cupy", "pyvkfft"])
def test_gpu_engine_matches_scipy(name):
    try:
        eng = fftengine.get_engine(name)
    except (MissingDependencyError, BackendError) as exc:  # only a missing package or device skips
        pytest.skip(f"{name} engine not usable here (needs the package and a device): {exc}")
    rng = np.random.default_rng(3)
    a = rng.random((3, 4, 10, 12), dtype=np.float32)
    F = (4, 6, 12, 16)
    crop = (slice(1, 4), slice(0, 4), slice(2, 9), slice(3, 14))
    ref = fftengine.get_engine("scipy")
    want = ref.irfftn(ref.rfftn(a, F), F, crop)
    got = eng.download(eng.irfftn(eng.rfftn(eng.upload(a), F), F, crop))
    np.testing.assert_allclose(got, want, atol=1e-5)
    # the shared product, channels batched
    a5 = rng.random((3, 4, 10, 12, 2), dtype=np.float32)
    spec = rng.random((*F[:3], F[3] // 2 + 1)).astype(np.float32)
    want = ref.download(ref.filter(a5, spec, F, crop))
    np.testing.assert_allclose(eng.download(eng.filter(a5, eng.upload(spec), F, crop)), want, atol=1e-5)
    eng.release()
