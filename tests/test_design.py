"""gpulf.design: passbands against an independent point-by-point oracle and analytic values.

The toolbox's own numbers are checked in test_toolbox_vectors.py; here every formula of
docs/design.md is re-evaluated one frequency point at a time with plain Python math.
"""

from __future__ import annotations

import itertools
import math
import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gpulf import design
from gpulf.errors import ParameterError, ParameterTypeError

LN_SQRT2 = math.log(math.sqrt(2))


def freq(n):
    return [k / n - (1 - (n % 2) / n) / 2 for k in range(n)]


def oracle(shape, d2fn, bw, rolloff="gaussian", order=3):
    """Point-by-point: centred d2 -> response -> FFT order -> Hermitian max (explicit loops)."""
    axes = [freq(n) for n in shape]
    hc = np.empty(shape)
    for idx in itertools.product(*(range(n) for n in shape)):
        d2 = d2fn(*(axes[i][k] for i, k in enumerate(idx)))
        if rolloff == "gaussian":
            hc[idx] = math.exp(-d2 * LN_SQRT2 / bw**2)
        else:
            hc[idx] = math.sqrt(1 / (1 + (math.sqrt(d2) / bw) ** (2 * order)))
    h = np.fft.ifftshift(hc)
    nd = len(shape)

    def refl(a, dims):
        out = np.empty_like(a)
        for idx in itertools.product(*(range(n) for n in shape)):
            j = tuple((-k) % shape[i] if i in dims else k for i, k in enumerate(idx))
            out[idx] = a[j]
        return out

    h = np.maximum(h, refl(h, set(range(nd))))
    if nd == 4:
        h = np.maximum(h, refl(h, {1, 3}))
        h = np.maximum(h, refl(h, {0, 2}))
    return h


def fan_d2(m1, m2):
    def d2(s, u):
        sig = 1 if u >= 0 else -1
        return max(max(0, sig * (s + m1 * u)), max(0, -sig * (s + m2 * u))) ** 2

    return d2


SHAPES = [(3, 4, 5, 6), (4, 3, 6, 5), (1, 5, 4, 7)]


@pytest.mark.parametrize("shape", SHAPES)
def test_plane_matches_oracle(shape):
    m, bw = 0.7, 0.08
    ref = oracle(shape, lambda t, s, v, u: (t + m * v) ** 2 + (s + m * u) ** 2, bw)
    np.testing.assert_allclose(design.plane(shape, m, bw, precision="double"), ref, atol=1e-12)


@pytest.mark.parametrize("shape", SHAPES)
def test_hypercone_both_methods_match_oracle(shape):
    r = 1 / math.sqrt(2)

    def rot(t, s, v, u):
        q1, q2, q3, q4 = r * (t + u), r * (s + v), r * (s - v), r * (t - u)
        return (math.hypot(q1, q3) - math.hypot(q2, q4)) ** 2 / 2

    ref = oracle(shape, rot, 0.1)
    np.testing.assert_allclose(design.hypercone(shape, 0.1, precision="double"), ref, atol=1e-12)
    ref = oracle(shape, lambda t, s, v, u: 4 * (t * u - s * v) ** 2, 0.1)
    np.testing.assert_allclose(design.hypercone(shape, 0.1, method="direct", precision="double"), ref, atol=1e-12)


def test_fan2d_and_dualfan_match_oracle():
    m1, m2, bw = -0.5, 1.2, 0.07
    ref2 = oracle((5, 8), fan_d2(m1, m2), bw)
    np.testing.assert_allclose(design.fan2d((5, 8), m1, m2, bw, precision="double"), ref2, atol=1e-12)
    shape = (3, 5, 4, 8)
    hsu = oracle((5, 8), fan_d2(m1, m2), bw)
    htv = oracle((3, 4), fan_d2(m1, m2), bw)
    ref4 = htv[:, None, :, None] * hsu[None, :, None, :]
    np.testing.assert_allclose(design.dualfan(shape, m1, m2, bw, precision="double"), ref4, atol=1e-12)


def test_hyperfan_is_hypercone_times_dualfan_and_butter():
    shape = (3, 4, 6, 5)
    h = design.hyperfan(shape, 0, 2, 0.05, hypercone_bw=0.09, rolloff="butter", order=2, precision="double")
    ref = design.hypercone(shape, 0.09, rolloff="butter", order=2, precision="double") * design.dualfan(
        shape, 0, 2, 0.05, rolloff="butter", order=2, precision="double"
    )
    np.testing.assert_allclose(h, ref, atol=0)
    bref = oracle(shape, lambda t, s, v, u: t * t + s * s + v * v + u * u, 0.2, rolloff="butter", order=2)
    np.testing.assert_allclose(design.gaussian(shape, 0.2, rolloff="butter", order=2, precision="double"), bref, atol=1e-12)


def test_frequency_axis():
    np.testing.assert_allclose(design.frequency_axis(4), [-0.5, -0.25, 0, 0.25])
    np.testing.assert_allclose(design.frequency_axis(5), [-0.4, -0.2, 0, 0.2, 0.4])
    assert design.frequency_axis(1).tolist() == [0.0]


@pytest.mark.parametrize("rolloff", ["gaussian", "butter"])
def test_minus_3db_at_bw(rolloff):
    # plane at slope 0: d2 = Ot^2 + Os^2; at Ot = 0.1 (t index 1 of N=10 in FFT order), d = bw.
    h = design.plane((10, 4, 4, 4), 0.0, 0.1, rolloff=rolloff, precision="double")
    assert h[1, 0, 0, 0] == pytest.approx(2**-0.5, rel=1e-12)
    assert h[0, 0, 0, 0] == 1.0


def test_fan_sign_at_zero_u():
    # At Omega_u = 0 sigma = +1: the fan between 0.5 and 1 passes only Omega_s = 0 there; a
    # point (Os, 0) has d = |Os| on both sides, symmetric.
    h = design.fan2d((8, 8), 0.5, 1.0, 0.05, precision="double")
    col = h[:, 0]
    assert col[0] == 1.0
    np.testing.assert_allclose(col[1:], col[1:][::-1], atol=0)
    assert col[2] == pytest.approx(math.exp(-(0.25**2) * LN_SQRT2 / 0.05**2))


def test_every_plane_slope_in_range_on_hyperfan_passband():
    # H = 1 on the spectrum of every Lambertian plane in [m1, m2] (continuous points).
    nt = ns = 5
    n = 40
    h = np.fft.fftshift(design.hyperfan((nt, ns, n, n), -1, 1, 0.02, precision="double"))
    f_u = design.frequency_axis(n)
    f_s = design.frequency_axis(ns)
    for m in (-1, -0.5, 0, 0.5, 1):
        for iu, fu in enumerate(f_u):
            for i_s, fs in enumerate(f_s):
                if abs(fs + m * fu) < 1e-12:  # on the plane in (s, u) with Ot = Ov = 0
                    assert h[nt // 2, i_s, n // 2, iu] == pytest.approx(1.0, abs=1e-9)


def test_hermitian_symmetry_and_range():
    for h in (
        design.plane((4, 5, 6, 7), 1.3, 0.05),
        design.hyperfan((5, 4, 7, 6), -1, 2, 0.04),
        design.hypercone((4, 4, 8, 8), 0.03, method="direct"),
        design.dualfan((3, 6, 5, 8), 0, 1, 0.1, aliased=True, extent=2),
    ):
        ax = (0, 1, 2, 3)
        refl = np.roll(np.flip(h, ax), 1, ax)
        np.testing.assert_array_equal(h, refl)
        assert h.dtype == np.float32 and h.min() >= 0 and h.max() <= 1


@settings(max_examples=25, deadline=None)
@given(
    shape=st.tuples(*(st.integers(1, 7) for _ in range(4))),
    m1=st.floats(-3, 3),
    m2=st.floats(-3, 3),
    bw=st.floats(1e-3, 1.0),
)
def test_property_hyperfan_shapes_and_bounds(shape, m1, m2, bw):
    h = design.hyperfan(shape, m1, m2, bw)
    assert h.shape == shape and h.dtype == np.float32
    assert np.isfinite(h).all() and h.min() >= 0 and h.max() <= 1
    assert h[0, 0, 0, 0] == 1.0  # DC always passes
    # swapped slopes give the same passband (documented)
    np.testing.assert_array_equal(h, design.hyperfan(shape, m2, m1, bw))


def test_aliased_extends_passband():
    shape = (5, 5, 8, 8)
    plain = design.hyperfan(shape, 0, 2, 0.05)
    ali = design.hyperfan(shape, 0, 2, 0.05, aliased=True, extent=(2, 2, 1, 1), window=True)
    assert (ali >= plain - 1e-7).all() and ali.sum() > plain.sum()


def aliased_oracle(shape, d2fn, bw, extent, window):
    """The aliased passband point by point: the least d2 over the integer tiles P + k,
    k = 0 .. ceil(extent / 2) per axis, inside the box |P + k| <= extent / 2 or, with
    window, anywhere with each axis' squared excess beyond the box added."""
    box = [e / 2 for e in extent]
    tiles = [range(math.ceil(b) + 1) for b in box]

    def d2(*p):
        best = math.inf
        for k in itertools.product(*tiles):
            q = [x + ki for x, ki in zip(p, k)]
            excess = [max(abs(x) - b, 0.0) for x, b in zip(q, box)]
            if window:
                best = min(best, d2fn(*q) + sum(e * e for e in excess))
            elif not any(excess):
                best = min(best, d2fn(*q))
        return best

    return oracle(shape, d2, bw)


@pytest.mark.parametrize("window", [False, True])
def test_aliased_passband_matches_oracle(window):
    """Section 5.2: a plane beyond the Nyquist box (slope 1.5), tiles of extent (1, 2, 2, 3)."""
    shape, m, bw, extent = (3, 4, 5, 6), 1.5, 0.08, (1, 2, 2, 3)
    ref = aliased_oracle(shape, lambda t, s, v, u: (t + m * v) ** 2 + (s + m * u) ** 2, bw, extent, window)
    got = design.plane(shape, m, bw, aliased=True, extent=extent, window=window, precision="double")
    np.testing.assert_allclose(got, ref, atol=1e-12)
    assert (got > design.plane(shape, m, bw, precision="double") + 1e-3).any()  # the tiles do pass more


def test_combine_and_selectivity():
    shape = (9, 9, 32, 32)
    p = design.plane(shape, 0, 0.035)
    hf = design.hyperfan(shape, 0, 1, 0.035)
    hc = design.hypercone(shape, 0.035)
    c = design.combine(p, hf)
    np.testing.assert_array_equal(c, np.maximum(p, hf))
    sp, sf, sc = (design.selectivity(x, threshold=2**-0.5) for x in (p, hf, hc))
    assert 0 < sp < sf < sc < 1
    assert design.selectivity(np.ones((2, 2, 2, 2))) == 1.0
    assert design.selectivity(p) == pytest.approx(float(p.mean(dtype=np.float64)))


def test_builds_by_axis_without_coordinate_matrix():
    # A 4 x N coordinate matrix of float32 alone would be 4x the output; the broadcast build
    # stays within a few output-sized temporaries.
    shape = (9, 9, 48, 48)
    out_bytes = int(np.prod(shape)) * 4
    tracemalloc.start()
    design.hyperfan(shape, 0, 2, 0.035)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 4 * out_bytes, f"peak {peak / out_bytes:.1f} x output size"


def test_passband_spec_roundtrip_and_validation():
    pb = design.passband("hyperfan", slope1=0, slope2=2, bw=0.035, rolloff="butter")
    assert design.Passband.from_dict(pb.to_dict()) == pb
    np.testing.assert_array_equal(pb((3, 3, 8, 8)), design.hyperfan((3, 3, 8, 8), 0, 2, 0.035, rolloff="butter"))
    assert pb.slopes == (0.0, 2.0)
    with pytest.raises(ParameterTypeError, match="slop1"):
        design.passband("hyperfan", slop1=0, slope2=2, bw=0.035)
    with pytest.raises(ParameterTypeError):
        design.passband("hyperfan", slope2=2, bw=0.035)  # slope1 missing
    with pytest.raises(ParameterError, match="kind"):
        design.passband("hyperfun", bw=1)


@pytest.mark.parametrize(
    "call, exc, words",
    [
        (lambda: design.plane((4, 4, 4, 4), 0, 0), ParameterError, "bw"),
        (lambda: design.plane((4, 4, 4, 4), 0, -1), ParameterError, "bw"),
        (lambda: design.plane((4, 4, 4, 4), float("nan"), 0.1), ParameterError, "slope"),
        (lambda: design.plane((4, 4, 4, 4), 0, 0.1, rollof="butter"), ParameterTypeError, "rollof"),
        (lambda: design.plane((4, 4, 4, 4), 0, 0.1, rolloff="sinc"), ParameterError, "rolloff"),
        (lambda: design.plane((4, 4, 0, 4), 0, 0.1), ParameterError, "shape"),
        (lambda: design.plane((4, 4, 4), 0, 0.1), ParameterError, "shape"),
        (lambda: design.hypercone((4, 4, 4, 4), 0.1, method="diagonal"), ParameterError, "method"),
        (lambda: design.plane((4, 4, 4, 4), 0, 0.1, aspect=(1, 1)), ParameterError, "aspect"),
        (lambda: design.plane((4, 4, 4, 4), 0, 0.1, precision="half"), ParameterError, "precision"),
        (lambda: design.combine(np.ones((2, 2, 2, 2)), np.ones((2, 2, 2, 3))), ParameterError, "shape"),
    ],
)
def test_bad_input_is_refused_with_named_parameter(call, exc, words):
    with pytest.raises(exc, match=words):
        call()


def test_five_tuple_shape_ignores_channels():
    np.testing.assert_array_equal(design.plane((3, 3, 4, 4, 3), 0.5, 0.1), design.plane((3, 3, 4, 4), 0.5, 0.1))


HALF_CASES = [
    ("hyperfan", {"slope1": 0, "slope2": 2, "bw": 0.035}),
    ("hyperfan", {"slope1": -1, "slope2": 0.5, "bw": 0.1, "hypercone_bw": 0.05, "hypercone_method": "direct"}),
    ("plane", {"slope": 0.7, "bw": 0.1, "precision": "double", "rolloff": "butter"}),
    ("hypercone", {"bw": 0.03, "aspect": (1, 1, 0.5, 0.5)}),
    ("gaussian", {"bw": 0.2}),
    ("dualfan", {"slope1": 0, "slope2": 1.4, "bw": 0.05}),
    ("hyperfan", {"slope1": 0, "slope2": 1, "bw": 0.1, "aliased": True, "extent": (2, 2, 1, 1)}),
    ("hyperfan", {"slope1": -0.2, "slope2": 0.4, "bw": 0.05, "spatial_bw": 0.2}),
    ("plane", {"slope": 0.3, "bw": 0.08, "spatial_bw": 0.15, "rolloff": "butter"}),
    ("dualfan", {"slope1": 0, "slope2": 1, "bw": 0.06, "spatial_bw": 0.3, "aliased": True, "extent": (2, 2, 1, 1)}),
]


@pytest.mark.parametrize("kind, params", HALF_CASES)
@pytest.mark.parametrize("shape", [(4, 6, 8, 10), (5, 5, 7, 9), (6, 4, 9, 8), (3, 5, 8, 7), (2, 2, 2, 2), (1, 2, 3, 4)])
def test_half_spectrum_is_the_whole_builds_half_bit_for_bit(kind, params, shape):
    """Built on the real FFT's half grid (the Nyquist faces whole where the symmetry step
    needs them), the values are exactly the whole build's first Nu // 2 + 1 columns."""
    pb = design.passband(kind, **params)
    half = design.half_spectrum(pb, shape)
    assert half.shape == (*shape[:3], shape[3] // 2 + 1) and half.flags.c_contiguous
    assert np.array_equal(half, pb(shape)[..., : shape[3] // 2 + 1])


def test_half_spectrum_of_any_callable_and_its_memory():
    shape = (9, 9, 64, 64)
    fn = design.passband("plane", slope=0.5, bw=0.1)
    assert np.array_equal(design.half_spectrum(lambda s: fn(s), shape), fn(shape)[..., :33])
    with pytest.raises(ParameterTypeError, match="passband must be a Passband or a callable"):
        design.half_spectrum("plane", shape)
    hf = design.passband("hyperfan", slope1=0, slope2=1, bw=0.05)
    tracemalloc.start()
    try:
        design.half_spectrum(hf, shape)
        half_peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.reset_peak()
        hf(shape)
        whole_peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert half_peak < 0.65 * whole_peak


# --------------------------------------------------------------------------- spatial band


def spatial_oracle(shape, bs, rolloff="gaussian", order=3):
    """The spatial factor point by point: the rolloff of Omega_v^2 + Omega_u^2 (FFT order)."""
    nv, nu = shape[-2:]
    fv, fu = np.fft.ifftshift(freq(nv)), np.fft.ifftshift(freq(nu))
    s = np.empty((nv, nu))
    for i, j in itertools.product(range(nv), range(nu)):
        d2 = fv[i] ** 2 + fu[j] ** 2
        if rolloff == "gaussian":
            s[i, j] = math.exp(-d2 * LN_SQRT2 / bs**2)
        else:
            s[i, j] = math.sqrt(1 / (1 + (math.sqrt(d2) / bs) ** (2 * order)))
    return s


@pytest.mark.parametrize("rolloff", ["gaussian", "butter"])
@pytest.mark.parametrize("kind, args", [
    ("plane", dict(slope=0.7, bw=0.08)),
    ("dualfan", dict(slope1=-0.5, slope2=1.2, bw=0.07)),
    ("hypercone", dict(bw=0.1)),
    ("hyperfan", dict(slope1=0, slope2=2, bw=0.05, hypercone_bw=0.09)),
    ("gaussian", dict(bw=0.2)),
])
def test_spatial_band_multiplies_every_family(kind, args, rolloff):
    shape, bs = (3, 4, 6, 5), 0.12
    base = design.passband(kind, **args, rolloff=rolloff, precision="double")(shape)
    banded = design.passband(kind, **args, rolloff=rolloff, precision="double", spatial_bw=bs)(shape)
    np.testing.assert_allclose(banded, base * spatial_oracle(shape, bs, rolloff), atol=1e-12)


def test_spatial_band_in_a_2d_slice_is_the_rolloff_of_omega_u():
    bs = 0.1
    fu = np.fft.ifftshift(freq(8))
    su = np.exp(-(fu**2) * LN_SQRT2 / bs**2)
    ref = design.fan2d((5, 8), -0.5, 1.2, 0.07, precision="double") * su[None, :]
    np.testing.assert_allclose(design.fan2d((5, 8), -0.5, 1.2, 0.07, precision="double", spatial_bw=bs), ref, atol=1e-12)


def test_spatial_band_is_minus_3db_at_spatial_bw_and_leaves_dc():
    # a plane at slope 0: at (0, 0, Omega_v = 0.1, 0) the angular distance is 0, so H is the
    # spatial factor alone: 1/sqrt(2) at radius spatial_bw
    h = design.plane((4, 4, 10, 10), 0.0, 0.05, spatial_bw=0.1, precision="double")
    assert h[0, 0, 1, 0] == pytest.approx(2**-0.5, rel=1e-12)
    assert h[0, 0, 0, 0] == 1.0


def test_spatial_band_none_is_the_toolbox_passband_bit_for_bit():
    shape = (5, 5, 16, 16)
    a = design.hyperfan(shape, 0, 1, 0.04)
    b = design.hyperfan(shape, 0, 1, 0.04, spatial_bw=None)
    assert np.array_equal(a, b)


@pytest.mark.parametrize("bad", [0, -0.1, float("nan"), "wide"])
def test_spatial_band_refuses_bad_values(bad):
    with pytest.raises((ParameterError, ParameterTypeError), match="spatial_bw"):
        design.passband("hyperfan", slope1=0, slope2=1, bw=0.05, spatial_bw=bad)


def test_spatial_band_round_trips_and_is_described():
    pb = design.passband("hyperfan", slope1=-0.2, slope2=0.2, bw=0.05, spatial_bw=0.25)
    assert design.Passband.from_dict(pb.to_dict()) == pb
    assert "spatial_bw=0.25" in pb.describe()
    assert 0.25 in pb.bandwidths
