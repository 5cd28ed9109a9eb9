"""gpulf.reference: the FFT filter and shift-sum against independent oracles.

Oracles: NumPy's complex FFT (a different code path from the real FFT used), direct spatial
convolution by scipy.signal, explicit per-view loops, and analytic properties of planes.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal
from hypothesis import given, settings
from hypothesis import strategies as st

from gpulf import LightField, design, reference
from gpulf.errors import ParameterError, ParameterTypeError

from ._synth import gain_db, plane_lf, projection_db

RNG = np.random.default_rng(7)


def rand_lf(shape, seed=0):
    return np.random.default_rng(seed).random(shape).astype(np.float32)


def complex_fft_filter(x, H, w):
    """real(ifftn(fftn(w x) H)) / real(ifftn(fftn(w) H)) with NumPy's complex FFT."""
    num = np.stack([np.fft.ifftn(np.fft.fftn(x[..., c] * w) * H).real for c in range(x.shape[-1])], -1)
    den = np.fft.ifftn(np.fft.fftn(w) * H).real
    return num / den[..., None], den


def test_circular_equals_complex_fft_with_weights():
    shape = (5, 4, 9, 8)
    x = rand_lf(shape + (3,))
    w = RNG.random(shape).astype(np.float32) * 0.5 + 0.5
    H = design.hyperfan(shape, 0, 1, 0.1, precision="double")
    out, wout = reference.filter_fft(x, H, w, clamp=False, precision="double", return_weight=True)
    ref, den = complex_fft_filter(x.astype(np.float64), H, w.astype(np.float64))
    np.testing.assert_allclose(out, ref, atol=1e-10)
    np.testing.assert_allclose(wout, den, atol=1e-12)


def test_a_lightfield_brings_its_weight_and_comes_back_as_one():
    shape = (5, 4, 9, 8)
    x = rand_lf(shape + (3,), seed=2)
    w = RNG.random(shape).astype(np.float32) * 0.5 + 0.5
    src = LightField(x, w, meta={"k": 1})
    H = design.hyperfan(shape, 0, 1, 0.1, precision="double")
    for res, (want, wwant) in (
        (reference.filter_fft(src, H, clamp=False, precision="double"),
         complex_fft_filter(x.astype(np.float64), H, w.astype(np.float64))),
        (reference.convolve_fft(src, np.ones((3, 3, 3, 3))),
         reference.convolve_fft(x, np.ones((3, 3, 3, 3)), weight=w, return_weight=True)),
    ):
        assert isinstance(res, LightField) and res.meta == {"k": 1}
        np.testing.assert_allclose(res.data, want, atol=1e-6)
        np.testing.assert_allclose(res.weight, wwant, atol=1e-6)
    # shift_sum takes one too (its weight), and returns the refocused image
    img = reference.shift_sum(src, 0.0)
    np.testing.assert_allclose(img, reference.shift_sum(x, 0.0, w), atol=1e-7)


@settings(max_examples=40, deadline=None)
@given(n=st.tuples(*[st.integers(1, 9)] * 4), k=st.tuples(*[st.integers(1, 11)] * 4), data=st.data())
def test_box_weight_is_the_filtered_ones(n, k, data):
    """The filtered weight of a uniform weight, from the kernel's summed-area table, equals
    the linear convolution of the ones (the FFT oracle, float64) on every output sample and
    on any block of them."""
    origin = tuple(data.draw(st.integers(0, kk - 1)) for kk in k)
    kernel = np.random.default_rng(sum(n) * 13 + sum(k)).standard_normal(k)
    # unnormalised, the ones' channel is their filtered value: by FFT, the oracle
    want = reference.convolve_fft(np.ones(n + (1,)), kernel, origin, normalize=False, precision="double")[..., 0]
    box = reference.BoxWeight(kernel, origin, n, np.float64)
    got = box()
    assert got.shape == n
    np.testing.assert_allclose(got, want, atol=1e-9 * max(1.0, np.abs(kernel).sum()))
    lo = [data.draw(st.integers(0, m - 1)) for m in n]
    hi = [data.draw(st.integers(a + 1, m)) for a, m in zip(lo, n)]
    rng_ = tuple(slice(a, b) for a, b in zip(lo, hi))
    np.testing.assert_allclose(box(rng_), got[rng_], atol=1e-12)


def test_half_spectrum_path_equals_the_whole_H():
    shape = (5, 4, 9, 8)
    x = rand_lf(shape + (3,), seed=9)
    w = RNG.random(shape).astype(np.float32) * 0.5 + 0.5
    pb = design.passband("hyperfan", slope1=0, slope2=1, bw=0.1)
    for weight in (None, w):
        want, wwant = reference.filter_fft(x, pb(shape), weight, return_weight=True)
        got, wgot = reference.filter_half(x, design.half_spectrum(pb, shape), None, weight, return_weight=True)
        np.testing.assert_allclose(got, want, atol=1e-6)
        np.testing.assert_allclose(wgot, wwant, atol=1e-6)
    # the toolbox's padding: H larger than the light field
    big = (6, 6, 12, 10)
    np.testing.assert_allclose(reference.filter_half(x, design.half_spectrum(pb, big), big),
                               reference.filter_fft(x, pb(big)), atol=1e-6)
    with pytest.raises(ParameterError, match="half must have shape"):
        reference.filter_half(x, pb(shape), None)


def test_uniform_weight_needs_no_transform_and_equals_the_transformed_ones():
    """Circular: the filtered ones are H's value at zero frequency; linear: the box sums.
    Both equal filtering the ones by FFT (the old path, which a weight of ones still takes)."""
    shape = (5, 4, 9, 8)
    x = rand_lf(shape + (2,), seed=10)
    H = design.hyperfan(shape, 0, 1, 0.1)
    ones = np.ones(shape, np.float32)
    for kw in ({}, {"linear": True}):
        a, wa = reference.filter_fft(x, H, return_weight=True, clamp=False, **kw)
        b, wb = reference.filter_fft(x, H, ones, return_weight=True, clamp=False, **kw)
        np.testing.assert_allclose(a, b, atol=1e-6)
        np.testing.assert_allclose(wa, wb, atol=1e-6)
    _, wc = reference.filter_fft(x, H, return_weight=True, clamp=False)
    assert np.all(wc == np.float32(H[0, 0, 0, 0]))


def test_every_core_by_default_and_workers_or_engine():
    import os

    x = rand_lf((3, 3, 8, 8, 1), seed=11)
    H = design.plane((3, 3, 8, 8), 0.5, 0.2)
    base = reference.filter_fft(x, H)
    assert reference._engine(None, None).workers == (os.cpu_count() or 1)
    np.testing.assert_allclose(reference.filter_fft(x, H, workers=1), base, atol=1e-6)
    np.testing.assert_allclose(reference.filter_fft(x, H, engine="numpy"), base, atol=1e-6)
    with pytest.raises(ParameterTypeError, match="workers .* or engine, not both"):
        reference.filter_fft(x, H, workers=1, engine="numpy")


def test_impulse_response_is_the_real_part_of_the_inverse():
    H = np.random.default_rng(12).random((4, 5, 6, 7))  # not symmetric: its symmetric part is used
    want = np.fft.fftshift(np.fft.ifftn(H).real)
    np.testing.assert_allclose(reference.impulse_response(H), want, atol=1e-14)
    h = reference.half_of(H, np.float64)
    sym = (H + np.roll(np.flip(H), 1, (0, 1, 2, 3))) / 2
    np.testing.assert_allclose(h, sym[..., :4], atol=1e-15)


def test_nonsymmetric_H_filters_by_its_real_part_like_octave():
    shape = (3, 4, 5, 6)
    x = rand_lf(shape + (1,))
    H = RNG.random(shape)  # not Hermitian symmetric
    out = reference.filter_fft(x, H, normalize=False, clamp=False, precision="double")
    ref = np.fft.ifftn(np.fft.fftn(x[..., 0].astype(np.float64)) * H).real
    np.testing.assert_allclose(out[..., 0], ref, atol=1e-12)


def test_ones_passband_is_identity_float32():
    x = rand_lf((3, 5, 7, 6, 2))
    out = reference.filter_fft(x, np.ones((3, 5, 7, 6), np.float32))
    assert out.dtype == np.float32
    np.testing.assert_allclose(out, x, atol=2e-6)


@pytest.mark.parametrize("ksize", [(3, 3, 5, 5), (2, 3, 4, 5)])
def test_linear_equals_direct_spatial_convolution(ksize):
    shape = (4, 5, 9, 10)
    x = rand_lf(shape + (1,))
    H = design.plane(ksize, 0.5, 0.2, precision="double")
    out = reference.filter_fft(x, H, linear=True, normalize=False, clamp=False, precision="double")
    k = reference.impulse_response(H)
    full = scipy.signal.convolve(x[..., 0].astype(np.float64), k, mode="full", method="direct")
    o = [s // 2 for s in ksize]
    ref = full[o[0]:o[0] + 4, o[1]:o[1] + 5, o[2]:o[2] + 9, o[3]:o[3] + 10]
    np.testing.assert_allclose(out[..., 0], ref, atol=1e-12)


def test_linear_normalised_equals_ratio_of_direct_convolutions():
    shape = (3, 4, 8, 7)
    x = rand_lf(shape + (2,))
    w = (RNG.random(shape) > 0.2).astype(np.float32)
    H = design.hypercone((5, 5, 7, 7), 0.2, precision="double")
    out, wout = reference.filter_fft(x, H, w, linear=True, clamp=False, precision="double", return_weight=True)
    k = reference.impulse_response(H)

    def conv(a):
        return scipy.signal.convolve(a, k, mode="full", method="direct")[2:5, 2:6, 3:11, 3:10]

    den = conv(w.astype(np.float64))
    for c in range(2):
        ref = conv(x[..., c] * w) / den
        ok = den > reference._checks.MIN_WEIGHT
        np.testing.assert_allclose(out[..., c][ok], ref[ok], atol=1e-9)
    np.testing.assert_allclose(wout[den > 1e-6], den[den > 1e-6], atol=1e-12)


def test_nan_and_inf_samples_get_weight_zero_and_do_not_spread():
    shape = (4, 4, 8, 8)
    x = rand_lf(shape + (3,))
    bad = x.copy()
    bad[1, 2, 3, 4, 0] = np.nan
    bad[2, 1, 5, 5, 2] = np.inf
    bad[0, 0, 0, 0, 1] = -np.inf
    H = design.hyperfan(shape, 0, 1, 0.1)
    out = reference.filter_fft(bad, H)
    assert np.isfinite(out).all()
    w = np.ones(shape, np.float32)
    w[1, 2, 3, 4] = w[2, 1, 5, 5] = w[0, 0, 0, 0] = 0
    clean = x.copy()
    clean[w == 0] = 0.123  # any value: weight 0 means the value is never used
    np.testing.assert_allclose(out, reference.filter_fft(clean, H, w), atol=2e-6)


def test_invalid_where_filtered_weight_vanishes():
    shape = (3, 3, 16, 16)
    x = rand_lf(shape + (1,))
    w = np.ones(shape, np.float32)
    w[:, :, :, :8] = 0  # left half missing: far from the data, nothing can be estimated
    H = design.plane((3, 3, 5, 5), 0, 0.3)  # short kernel (linear: no wrap from the right half)
    out, wout = reference.filter_fft(x, H, w, linear=True, return_weight=True)
    assert (out[:, :, :, :4] == 0).all() and (wout[:, :, :, :4] == 0).all()
    assert (wout[:, :, :, 12:] > 0.5).all()


def test_clamp_and_precision_and_integer_inputs():
    shape = (3, 3, 6, 6)
    u8 = (rand_lf(shape + (1,)) * 255).astype(np.uint8)
    H = design.hyperfan(shape, 0, 1, 0.05)
    a = reference.filter_fft(u8, H)
    b = reference.filter_fft(u8.astype(np.float32) / 255, H)
    np.testing.assert_allclose(a, b, atol=1e-6)
    assert a.min() >= 0 and a.max() <= 1
    u16 = (rand_lf(shape) * 65535).astype(np.uint16)
    c = reference.filter_fft(u16, H, clamp=False)
    assert c.shape == shape  # 4D in, 4D out
    d = reference.filter_fft(u16.astype(np.float64) / 65535, H, clamp=False)
    assert d.dtype == np.float64
    np.testing.assert_allclose(c, d, atol=1e-5)


def test_toolbox_style_padding_crops_back():
    shape = (3, 4, 6, 5)
    x = rand_lf(shape + (1,))
    H = design.plane((5, 6, 10, 9), 0.3, 0.1)
    out = reference.filter_fft(x, H, clamp=False, precision="double")
    xp = np.zeros((5, 6, 10, 9))
    xp[:3, :4, :6, :5] = x[..., 0]
    wp = np.zeros_like(xp)
    wp[:3, :4, :6, :5] = 1
    num = np.fft.ifftn(np.fft.fftn(xp) * H).real
    den = np.fft.ifftn(np.fft.fftn(wp) * H).real
    np.testing.assert_allclose(out[..., 0], (num / den)[:3, :4, :6, :5], atol=1e-9)


# --- the "must show": planes pass or are rejected ---------------------------------


@pytest.mark.parametrize("m", [0.0, 0.5, 1.0, -1.3])
def test_plane_filter_passes_its_plane_and_rejects_m_plus_2(m):
    nt = ns = 9
    n = 64
    H = design.plane((2 * nt - 1, 2 * ns - 1, n, n), m, 0.06)  # linear: no wrap in t, s
    x = plane_lf(nt, ns, n, m, seed=1)
    y = reference.filter_fft(x, H, linear=True, clamp=False)
    assert abs(gain_db(x, y)) < 0.1
    x2 = plane_lf(nt, ns, n, m + 2, seed=2)
    y2 = reference.filter_fft(x2, H, linear=True, clamp=False)
    assert gain_db(x2, y2) < -20


def test_hyperfan_passes_every_slope_in_range_within_1db():
    nt = ns = 17
    n = 48
    m1, m2 = 0.0, 2.0
    H = design.hyperfan((nt, ns, n, n), m1, m2, 0.06)
    Hlin = design.hyperfan((2 * nt - 1, 2 * ns - 1, n, n), m1, m2, 0.06)
    for k, m in enumerate(np.linspace(m1, m2, 5)):
        x = plane_lf(nt, ns, n, m, seed=10 + k, band=(0.05, 0.22))
        y = reference.filter_fft(x, H, clamp=False)  # circular, as the toolbox filters
        assert abs(gain_db(x, y)) < 1.0, m
        ylin = reference.filter_fft(x, Hlin, linear=True, clamp=False)
        assert abs(projection_db(x, ylin)) < 1.0, m
    x = plane_lf(nt, ns, n, -2.0, seed=3, band=(0.1, 0.22))
    assert gain_db(x, reference.filter_fft(x, H, clamp=False)) < -10  # out of range: rejected


# --- shift-sum -----------------------------------------------------------------------------


def test_shift_sum_slope_zero_is_view_mean():
    x = rand_lf((3, 4, 5, 6, 2))
    np.testing.assert_allclose(reference.shift_sum(x, 0.0), x.mean(axis=(0, 1)), atol=1e-6)


def test_shift_sum_integer_slope_against_explicit_loop():
    nt, ns, nv, nu = 3, 5, 10, 12
    x = rand_lf((nt, ns, nv, nu))
    m = 1.0
    num = np.zeros((nv, nu))
    den = np.zeros((nv, nu))
    for t in range(nt):
        for s in range(ns):
            dv, du = int(m * (t - 1)), int(m * (s - 2))
            for v in range(nv):
                for u in range(nu):
                    if 0 <= v + dv < nv and 0 <= u + du < nu:
                        num[v, u] += x[t, s, v + dv, u + du]
                        den[v, u] += 1
    got, wsum = reference.shift_sum(x, m, return_weight=True)
    np.testing.assert_allclose(got, num / den, atol=1e-6)
    np.testing.assert_allclose(wsum, den)


def test_shift_sum_focuses_a_plane_at_its_slope():
    x = plane_lf(7, 7, 48, 0.6, seed=4, band=(0.02, 0.06))  # bilinear is exact only for slow textures
    focused = reference.shift_sum(x, 0.6)[8:-8, 8:-8]
    centre = x[3, 3, 8:-8, 8:-8]
    np.testing.assert_allclose(focused, centre, atol=2e-3)  # bilinear on a band-limited texture
    assert np.abs(reference.shift_sum(x, -0.6)[8:-8, 8:-8] - centre).max() > 10 * np.abs(focused - centre).max()


@settings(max_examples=20, deadline=None)
@given(
    shape=st.tuples(st.integers(1, 4), st.integers(1, 4), st.integers(1, 9), st.integers(1, 9), st.integers(1, 3)),
    linear=st.booleans(),
)
def test_property_shapes_finite_and_clamped(shape, linear):
    x = rand_lf(shape)
    H = design.hyperfan(shape[:4], 0, 1, 0.1)
    out = reference.filter_fft(x, H, linear=linear)
    assert out.shape == shape and out.dtype == np.float32
    assert np.isfinite(out).all() and out.min() >= 0 and out.max() <= 1


@pytest.mark.parametrize(
    "call, exc, words",
    [
        (lambda: reference.filter_fft(np.zeros((2, 2, 2)), np.ones((2, 2, 2, 2))), ParameterError, "dimensions"),
        (lambda: reference.filter_fft(np.zeros((2, 2, 4, 4)), np.ones((2, 2, 3, 4))), ParameterError, "smaller"),
        (lambda: reference.filter_fft(np.zeros((2, 2, 4, 4)), np.ones((2, 2, 4, 4)) * 1j), ParameterTypeError, "complex"),
        (lambda: reference.filter_fft(np.zeros((2, 2, 4, 4)), np.ones((2, 2, 4, 4)), np.ones((2, 2, 4))), ParameterError, "weight"),
        (lambda: reference.filter_fft(np.zeros((2, 2, 4, 4)), np.ones((2, 2, 4, 4)), np.full((2, 2, 4, 4), 2.0)), ParameterError, r"\[0, 1\]"),
        (lambda: reference.filter_fft(np.zeros((2, 2, 4, 4)), np.ones((2, 2, 4, 4)), precision="half"), ParameterError, "precision"),
        (lambda: reference.filter_fft(np.array([["a"]]), np.ones((2, 2, 4, 4))), ParameterTypeError, "numeric"),
        (lambda: reference.shift_sum(np.zeros((2, 2, 4, 4)), float("inf")), ParameterError, "slope"),
        (lambda: reference.shift_sum(np.zeros((2, 2, 4, 4)), 0.1, extrapolate="wrap"), ParameterError, "extrapolate"),
    ],
)
def test_bad_input_is_refused(call, exc, words):
    with pytest.raises(exc, match=words):
        call()
