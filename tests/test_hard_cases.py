"""Hard cases stay numerically stable.

Extreme parameters (bandwidths of 1e-300 and 1e6, slopes of 1e-9 and 1e3, equal and swapped
slopes, slopes beyond the Nyquist box), degenerate sizes (one camera, one pixel, prime
sizes), degenerate taps (one, all, weight sums of zero or below), degenerate inputs (zero,
one, constant, saturated, denormal, NaN, +-Inf, finite beyond float32's useful range,
integer types) and light fields whose linear index passes 2^31, through every path: design,
reference (circular and linear), FIR, the kernels of every available backend, hybrid,
planner, metrics, tuning, noise estimation and simulation.

Each case asserts one of: the output is finite; it lies in the range the clamp promises;
it equals the analytic answer or the float64 oracle within a stated tolerance; or it raises
the documented error. docs/numerics.md lists the guarantees and points here.
"""

from __future__ import annotations

import math
import sys
import warnings

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import gpulf
from gpulf import _checks, backends, boundary, design, fir, hybrid, metrics, noise, ops, reference, simulate, tune
from gpulf.backends import base, tiles
from gpulf.errors import ParameterError, ResourceError

from ._synth import shift_sum_oracle

NAMES = sorted({b for b, _ in backends.available()}, key=["opencl", "warp", "numpy"].index)
#: The kernel backends again with their tiled kernels (gpulf.backends.tiles), in a layout
#: small enough that these tiny light fields span several tiles and split tap groups.
TILED = [f"{n}-tiled" for n in NAMES if n != "numpy"]
SMALL_TILE = tiles.TileConfig(tu=6, tv=4, q=3, r=2, hu=4, hv=3, qb=2)
LN_SQRT2 = math.log(math.sqrt(2.0))
HF = design.passband("hyperfan", slope1=0, slope2=1, bw=0.1)
F32_TOL = 1e-5  # float32 paths against the float64 oracle, inputs in [0, 1]


@pytest.fixture(params=NAMES + TILED)
def be(request):
    name, _, mode = request.param.partition("-")
    b = backends.get(name)
    if not mode:
        yield b
        return
    was = b.tiled, b.tile
    b.tiled, b.tile = True, SMALL_TILE
    try:
        yield b
    finally:
        b.tiled, b.tile = was


def rand(shape, seed=0, dtype=np.float32):
    return np.random.default_rng(seed).random(shape).astype(dtype)


def reflect(h, axes):
    return np.roll(np.flip(h, axes), 1, axes)


def axes_of(shape, dtype=np.float64):
    """Broadcast frequency coordinates in FFT order (what the builders return)."""
    out = []
    for i, n in enumerate(shape):
        f = np.fft.ifftshift(design.frequency_axis(n, dtype))
        sh = [1] * len(shape)
        sh[i] = n
        out.append(f.reshape(sh))
    return out


def gauss(d2, bw):
    return np.exp(-d2 * LN_SQRT2 / bw**2)


# =========================================================================================
# design
# =========================================================================================

BUILDERS = {
    "plane": lambda sh, bw, **o: design.plane(sh, 0.7, bw, **o),
    "dualfan": lambda sh, bw, **o: design.dualfan(sh, -0.5, 1.2, bw, **o),
    "hypercone": lambda sh, bw, **o: design.hypercone(sh, bw, **o),
    "hypercone-direct": lambda sh, bw, **o: design.hypercone(sh, bw, method="direct", **o),
    "hyperfan": lambda sh, bw, **o: design.hyperfan(sh, 0, 1, bw, **o),
    "gaussian": lambda sh, bw, **o: design.gaussian(sh, bw, **o),
}


@pytest.mark.parametrize("kind", sorted(BUILDERS))
@pytest.mark.parametrize("bw", [1e-12, 1e-300, 5e-324])
@pytest.mark.parametrize("rolloff", ["gaussian", "butter"])
def test_bandwidth_to_zero_is_finite_and_at_most_one(kind, bw, rolloff):
    for precision in ("single", "double"):
        H = BUILDERS[kind]((3, 4, 5, 6), bw, rolloff=rolloff, precision=precision)
        assert np.isfinite(H).all() and H.min() >= 0 and H.max() <= 1
        assert H.max() == 1.0  # the ideal passband itself always passes


def test_bandwidth_to_zero_analytic():
    """bw -> 0: a plane at slope 0 passes only Omega_t = Omega_s = 0 (the mean over views),
    a Gaussian only DC (the global mean): the circular filter gives those means."""
    x = rand((3, 4, 5, 6, 1), 1).astype(np.float64)
    H = design.plane(x.shape, 0.0, 1e-300, precision="double")
    want = np.zeros(x.shape[:4])
    want[0, 0] = 1
    np.testing.assert_array_equal(H, want)
    y = reference.filter_fft(x, H, clamp=False)
    np.testing.assert_allclose(y, np.broadcast_to(x.mean(axis=(0, 1)), x.shape), atol=1e-12)
    y = reference.filter_fft(x, design.gaussian(x.shape, 1e-12, precision="double"), clamp=False)
    np.testing.assert_allclose(y, x.mean(), atol=1e-12)


@pytest.mark.parametrize("kind", sorted(BUILDERS))
@pytest.mark.parametrize("rolloff", ["gaussian", "butter"])
def test_bandwidth_huge_passes_everything(kind, rolloff):
    H = BUILDERS[kind]((3, 3, 8, 8), 1e6, rolloff=rolloff)
    np.testing.assert_allclose(H, 1.0, atol=1e-6)
    x = rand((3, 3, 8, 8, 1), 2)
    np.testing.assert_allclose(reference.filter_fft(x, H), x, atol=2e-6)


@pytest.mark.parametrize("m", [0.0, 0.5, -1.3, 2.5])
@pytest.mark.parametrize("shape", [(3, 4, 5, 6), (5, 5, 16, 16), (1, 2, 3, 1)])
def test_equal_slopes_dualfan_is_the_plane(m, shape):
    """m1 == m2: each fan's d2 is the line's, (Omega_s + m Omega_u)^2, so dualfan(m, m) is
    line2d(s, u) x line2d(t, v) = exp(-c a^2) exp(-c b^2) = exp(-c (a^2 + b^2)) = plane(m);
    and hyperfan(m, m) = hypercone x plane(m)."""
    bw = 0.08
    df = design.dualfan(shape, m, m, bw, precision="double")
    pl = design.plane(shape, m, bw, precision="double")
    np.testing.assert_allclose(df, pl, rtol=1e-12, atol=1e-300)
    nt, ns, nv, nu = shape
    lines = design.line2d((nt, nv), m, bw, precision="double")[:, None, :, None] * \
        design.line2d((ns, nu), m, bw, precision="double")[None, :, None, :]
    np.testing.assert_allclose(df, lines, rtol=1e-12, atol=1e-300)
    hf = design.hyperfan(shape, m, m, bw, precision="double")
    np.testing.assert_allclose(hf, design.hypercone(shape, bw, precision="double") * pl, rtol=1e-12, atol=1e-300)
    # single precision: same within float32 rounding of exp
    np.testing.assert_allclose(design.dualfan(shape, m, m, bw), design.plane(shape, m, bw), rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("pair", [(0, 1), (-2, 0.5), (3.0, -3.0)])
def test_swapped_slopes_are_the_same_passband(pair):
    a, b = pair
    for fn in (lambda s1, s2: design.dualfan((3, 3, 8, 9), s1, s2, 0.05),
               lambda s1, s2: design.hyperfan((3, 3, 8, 9), s1, s2, 0.05),
               lambda s1, s2: design.fan2d((5, 9), s1, s2, 0.05)):
        np.testing.assert_array_equal(fn(a, b), fn(b, a))
    assert design.passband("hyperfan", slope1=a, slope2=b, bw=0.1).slopes == (min(a, b), max(a, b))


@pytest.mark.parametrize("m", [1e3, -1e3])
def test_slope_1e3_only_the_zero_pixel_frequency_passes(m):
    sh = (3, 4, 16, 16)
    bw = 0.1
    H = design.plane(sh, m, bw, precision="double")
    t, s, _, _ = axes_of(sh)
    np.testing.assert_allclose(H[:, :, 0, 0], gauss(t[..., 0, 0] ** 2 + s[..., 0, 0] ** 2, bw), rtol=1e-12)
    rest = H.copy()
    rest[:, :, 0, 0] = 0
    assert rest.max() < 1e-30
    for fn in (design.dualfan, design.hyperfan):
        h = fn(sh, -m, m, bw)
        assert np.isfinite(h).all() and 0 <= h.min() and h.max() <= 1


@pytest.mark.parametrize("eps", [1e-9, -1e-9])
def test_tiny_slopes_equal_slope_zero(eps):
    sh = (5, 5, 12, 12)
    np.testing.assert_allclose(design.plane(sh, eps, 0.05, precision="double"),
                               design.plane(sh, 0.0, 0.05, precision="double"), atol=1e-7)
    np.testing.assert_allclose(design.dualfan(sh, -abs(eps), abs(eps), 0.05, precision="double"),
                               design.dualfan(sh, 0, 0, 0.05, precision="double"), atol=1e-7)
    np.testing.assert_allclose(design.hyperfan(sh, eps, 1.0, 0.05), design.hyperfan(sh, 0.0, 1.0, 0.05), atol=1e-6)


@pytest.mark.parametrize("m", [1.5, -3.0])
def test_slopes_outside_nyquist_aliased_components(m):
    """|m| > 1 puts part of a plane's spectrum in aliased tiles: the aliased passband takes the
    nearest tile, so it passes at least what the plain one does, and more with a wider extent."""
    sh = (5, 5, 16, 16)
    plain = design.plane(sh, m, 0.05)
    e2 = design.plane(sh, m, 0.05, aliased=True, extent=2)
    e3 = design.plane(sh, m, 0.05, aliased=True, extent=3)
    for h in (e2, e3):
        assert np.isfinite(h).all() and 0 <= h.min() and h.max() <= 1
    assert (e2 >= plain).all() and (e3 >= e2).all()
    assert e3.sum() > plain.sum()
    hf = design.hyperfan(sh, 0, m, 0.05, aliased=True, extent=(1, 1, 2, 3))
    assert np.isfinite(hf).all() and (hf >= design.hyperfan(sh, 0, m, 0.05) - 1e-7).all()
    wf = design.hyperfan(sh, 0, m, 0.05, aliased=True, extent=2, window=True)
    assert np.isfinite(wf).all() and 0 <= wf.min() and wf.max() <= 1


def _fan_d2(s, u, m1, m2):
    sigma = np.where(u < 0, -1.0, 1.0)
    a1 = np.maximum(sigma * (s + m1 * u), 0)
    a2 = np.maximum(-sigma * (s + m2 * u), 0)
    return np.maximum(a1, a2) ** 2


@pytest.mark.parametrize("shape2", [(5, 9), (7, 7), (1, 3), (11, 13)])
def test_fan_matches_eq4_and_sign_at_zero_frequency(shape2):
    """Odd sizes: the reflection is exact, so the fan equals eq. 4 at every point; at
    Omega_u = 0 (sigma = +1) d2 = Omega_s^2 whatever the slopes."""
    m1, m2, bw = -0.4, 1.3, 0.07
    H = design.fan2d(shape2, m1, m2, bw, precision="double")
    s, u = axes_of(shape2)
    np.testing.assert_allclose(H, gauss(_fan_d2(s, u, m1, m2), bw), rtol=1e-13, atol=1e-300)
    np.testing.assert_allclose(H[:, 0], gauss(s[:, 0] ** 2, bw), rtol=1e-13)
    assert H[0, 0] == 1.0


def test_hypercone_direct_near_origin():
    """eq. 11: d2 = 4 (Ot Ou - Os Ov)^2 <= 4 r^4 inside radius r (|Ot Ou - Os Ov| <= r^2 / 2
    ... <= r^2), so H >= exp(-4 r^4 ln sqrt2 / bw^2); exactly 1 where Ou = Ov = 0, and at DC."""
    sh = (9, 9, 33, 33)
    bw = 0.02
    H = design.hypercone(sh, bw, method="direct", precision="double")
    t, s, v, u = axes_of(sh)
    r2 = t**2 + s**2 + v**2 + u**2
    assert H[0, 0, 0, 0] == 1.0
    np.testing.assert_array_equal(H[:, :, 0, 0], 1.0)
    np.testing.assert_array_equal(H[0, 0, :, :], 1.0)
    near = np.broadcast_to(r2 <= 0.15**2, sh)
    lower = np.exp(-4 * 0.15**4 * LN_SQRT2 / bw**2)
    assert (H[near] >= lower * (1 - 1e-12)).all()
    rot = design.hypercone(sh, bw, method="rotated", precision="double")
    np.testing.assert_array_equal(rot[:, :, 0, 0], 1.0)  # both forms vanish on Ou = Ov = 0


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    shape=st.tuples(*[st.integers(1, 7)] * 4),
    kind=st.sampled_from(sorted(BUILDERS)),
    bw=st.floats(1e-4, 2.0),
    aliased=st.booleans(),
    rolloff=st.sampled_from(["gaussian", "butter"]),
)
def test_property_any_size_is_finite_bounded_and_hermitian(shape, kind, bw, aliased, rolloff):
    """Sizes 1 .. 7 (so 1, 2, 3, odd, even and prime) in every dimension."""
    H = BUILDERS[kind](shape, bw, aliased=aliased, extent=2 if aliased else 1, rolloff=rolloff)
    assert H.shape == shape and H.dtype == np.float32
    assert np.isfinite(H).all() and H.min() >= 0 and H.max() <= 1
    for axes in ((0, 1, 2, 3), (1, 3), (0, 2)):
        np.testing.assert_array_equal(H, reflect(H, axes))
    x = rand(shape, 3).astype(np.float64)
    y = np.fft.ifftn(np.fft.fftn(x) * H)
    assert np.abs(y.imag).max() <= 1e-12


def test_single_sample_light_field_passes_unchanged():
    for kind in BUILDERS:
        np.testing.assert_array_equal(BUILDERS[kind]((1, 1, 1, 1), 0.01), 1.0)
    x = np.full((1, 1, 1, 1, 3), 0.25, np.float32)
    np.testing.assert_allclose(reference.filter_fft(x, HF((1, 1, 1, 1))), x, rtol=1e-6)


# =========================================================================================
# reference: circular and linear FFT, convolve_fft, shift_sum
# =========================================================================================

SHAPES = [(1, 1, 1, 1), (1, 5, 2, 3), (3, 1, 3, 2), (2, 3, 5, 7), (3, 3, 13, 11)]


def _invalid_samples(shape, seed, value):
    x = rand(shape + (1,), seed)
    mask = np.random.default_rng(seed + 1).random(shape) < 0.2
    x[mask] = value
    return x, mask


@pytest.mark.parametrize("linear", [False, True])
@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf, 3e38, -np.finfo(np.float32).max, 2e15])
def test_reference_nonfinite_and_out_of_range_samples_get_weight_zero(linear, value):
    """NaN, +-Inf and finite samples beyond MAX_SAMPLE (1e15: float32 sums could overflow
    on them, and against taps of both signs give NaN) are treated as missing: the result
    equals filtering with weight 0 there, and is finite everywhere."""
    sh = (3, 3, 8, 8)
    x, mask = _invalid_samples(sh, 4, value)
    H = HF(sh)
    y, w = reference.filter_fft(x, H, linear=linear, return_weight=True)
    clean = np.where(mask[..., None], 0, x).astype(np.float32)
    y0, w0 = reference.filter_fft(clean, H, (~mask).astype(np.float32), linear=linear, return_weight=True)
    assert np.isfinite(y).all() and 0 <= y.min() and y.max() <= 1
    np.testing.assert_array_equal(y, y0)
    np.testing.assert_array_equal(w, w0)
    yn = reference.filter_fft(x, H, linear=linear, clamp=False)
    assert np.isfinite(yn).all()


def test_reference_all_invalid_gives_zero_and_weight_zero():
    x = np.full((3, 3, 8, 8), np.nan, np.float32)
    for linear in (False, True):
        y, w = reference.filter_fft(x, HF(x.shape), linear=linear, return_weight=True)
        assert (y == 0).all() and (w == 0).all()


@pytest.mark.parametrize("linear", [False, True])
@pytest.mark.parametrize("c", [0.0, 1.0, 0.37, 1e-40])
def test_reference_constant_inputs(linear, c):
    """A constant passes a normalised filter unchanged where the weight is valid; invalid
    samples (filtered weight <= min_weight) are 0 with weight 0. Denormal constants stay
    finite and within float32's denormal precision."""
    sh = (3, 3, 9, 8)
    x = np.full(sh, c, np.float32)
    y, w = reference.filter_fft(x, HF(sh), linear=linear, return_weight=True)
    assert np.isfinite(y).all()
    valid = w > _checks.MIN_WEIGHT
    assert valid.any() and (y[~valid] == 0).all() and (w[~valid] == 0).all()
    tol = 1e-45 * 64 if c and c < 1e-38 else 2e-6
    np.testing.assert_allclose(y[valid], c, atol=tol, rtol=2e-6 if c >= 1e-38 else 1)


@pytest.mark.parametrize("linear", [False, True])
def test_reference_saturated_inputs_and_clamp(linear):
    sh = (3, 3, 8, 8)
    x = rand(sh, 5) * 4 + 1.0  # all in [1, 5]: saturated
    H = HF(sh)
    y = reference.filter_fft(x, H, linear=linear)
    assert 0 <= y.min() and y.max() <= 1
    yn, w = reference.filter_fft(x, H, linear=linear, clamp=False, return_weight=True)
    ref = reference.filter_fft(x.astype(np.float64), H.astype(np.float64), linear=linear, clamp=False)
    ok = w > 1e-3
    np.testing.assert_allclose(yn[ok], ref[ok], atol=5 * F32_TOL)
    np.testing.assert_array_equal(y, np.clip(yn, 0, 1))


@pytest.mark.parametrize("dtype, scale", [(np.uint8, 255), (np.uint16, 65535), (np.bool_, 1)])
def test_reference_integer_inputs_are_scaled_by_their_range(dtype, scale):
    sh = (3, 3, 8, 8)
    raw = (rand(sh, 6) * scale).astype(dtype)
    x = raw.astype(np.float32) / np.float32(scale)
    for linear in (False, True):
        a = reference.filter_fft(raw, HF(sh), linear=linear)
        assert a.dtype == np.float32
        np.testing.assert_array_equal(a, reference.filter_fft(x, HF(sh), linear=linear))
    assert _checks.lightfield(np.full((1, 1, 1, 1), scale, dtype))[0].max() == 1.0


@pytest.mark.parametrize("shape", SHAPES + [(7, 7, 17, 19)])
@pytest.mark.parametrize("linear", [False, True])
def test_reference_float32_vs_float64(shape, linear):
    """The same filter in float32 and float64 agree to 1e-5 (measured <= 5e-7) on [0, 1] input."""
    x = rand(shape + (1,), 7, np.float64)
    H64 = design.hyperfan(shape, 0, 1, 0.1, precision="double")
    y32 = reference.filter_fft(x.astype(np.float32), HF(shape), linear=linear)
    y64 = reference.filter_fft(x, H64, linear=linear)
    assert y32.dtype == np.float32 and y64.dtype == np.float64
    assert np.abs(y32 - y64).max() <= F32_TOL
    assert reference.filter_fft(x, H64, precision="single", linear=linear).dtype == np.float32


def test_convolve_fft_kernel_sums_to_zero_or_below():
    """A kernel whose in-bounds sum is 0 (or negative) marks those samples invalid: output 0
    and weight 0, never inf or NaN; where only one tap is in bounds the sum is +-1."""
    x = rand((3, 3, 6, 6, 1), 8)
    zero = np.zeros((1, 1, 1, 2))
    zero[0, 0, 0, :] = (1.0, -1.0)  # k[0] = 1 (offset 0), k[1] = -1 (offset +1)
    y, w = reference.convolve_fft(x, zero, (0, 0, 0, 0), return_weight=True)
    assert np.isfinite(y).all()
    np.testing.assert_array_equal(w[..., 1:], 0)  # both taps in bounds: sum 0 -> invalid
    np.testing.assert_array_equal(y[..., 1:, :], 0)
    np.testing.assert_allclose(w[..., 0], 1.0, atol=1e-6)  # only offset 0 in bounds
    neg = -np.ones((1, 1, 1, 1))
    y, w = reference.convolve_fft(x, neg, return_weight=True)
    assert (y == 0).all() and (w == 0).all()


@pytest.mark.parametrize("slope", [1e6, -1e6, 2e4])
def test_shift_sum_huge_slope_keeps_only_the_centre_view(slope):
    x = rand((3, 5, 6, 7, 2), 9)
    img, w = reference.shift_sum(x, slope, return_weight=True)
    np.testing.assert_array_equal(img, x[1, 2])
    np.testing.assert_array_equal(w, 1.0)


def test_shift_sum_tiny_slope_and_single_camera():
    x = rand((3, 3, 6, 7, 1), 10, np.float64)
    np.testing.assert_allclose(reference.shift_sum(x, 1e-9), x.mean(axis=(0, 1)), atol=1e-8)
    one = x[:1, :1]
    for m in (0.0, 0.5, -3.0, 1e6):
        np.testing.assert_allclose(reference.shift_sum(one, m), one[0, 0], atol=1e-15)


def test_shift_sum_nearest_never_leaves_the_view():
    x = rand((3, 3, 5, 5, 1), 11)
    img, w = reference.shift_sum(x, 1e3, extrapolate="nearest", return_weight=True)
    assert np.isfinite(img).all() and (w == 9).all()
    assert x.min() <= img.min() and img.max() <= x.max()


# =========================================================================================
# FIR taps and the kernels of every backend
# =========================================================================================


def test_fir_design_at_extreme_bandwidths(be):
    """bw 1e6: the kernel is a delta (the identity filter); bw -> 0 for a plane at slope 0:
    H passes only Omega_t = Omega_s = 0, so the kernel is 1/(Kt Ks) on every (dt, ds) at
    (dv, du) = 0 and the filter is the mean over the in-bounds views."""
    wide = fir.design(lambda sh: design.gaussian(sh, 1e6), support=(3, 3, 5, 5))
    w0 = wide.weights[np.all(wide.offsets == 0, axis=1)]
    assert w0.size == 1 and abs(w0[0] - 1) < 1e-5 and np.abs(wide.weights).sum() - abs(w0[0]) < 1e-4
    x = rand((3, 3, 6, 6, 1), 27)
    np.testing.assert_allclose(ops.convolve(x, wide, backend=be, clamp=False), x, atol=2e-5)
    narrow = fir.design(lambda sh: design.plane(sh, 0.0, 1e-300), support=(5, 5, 3, 3))
    assert len(narrow) == 25 and (narrow.offsets[:, 2:] == 0).all()
    np.testing.assert_allclose(narrow.weights, 1 / 25, rtol=1e-5)
    got = ops.convolve(x, narrow, backend=be, clamp=False)
    np.testing.assert_allclose(got, np.broadcast_to(x.mean(axis=(0, 1)), x.shape), atol=1e-6)
    with pytest.raises(ParameterError, match="too small for this passband"):
        fir.design(lambda sh: design.gaussian(sh, 1e-3), pad=(5, 5, 16, 16), views=(3, 3))


def kernel_oracle(x, taps, w=None):
    k, o = taps.to_kernel()
    return reference.convolve_fft(np.asarray(x, np.float64), k, o, w, return_weight=True)


def kahan_bound(x, taps, w, y, b_hat, c):
    """The float32 accumulation bound of gpulf.backends.base for every output sample."""
    k, o = taps.to_kernel()
    ka = np.abs(k)
    xa = np.abs(np.where(np.isfinite(x), x, 0)).astype(np.float64)
    W = np.ones(x.shape[:4]) if w is None else w.astype(np.float64)
    sa = reference.convolve_fft(xa, ka, o, W, normalize=False)
    sb = reference.convolve_fft(W, ka, o, normalize=False)
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = base.accumulation_bound(sa, sb, np.where(b_hat == 0, np.inf, b_hat), y, c)
    return bound + 1e-9 * (1 + np.abs(y))  # the float64 oracle's own error


def check_kernel(be, x, taps, w=None, min_weight=_checks.MIN_WEIGHT):
    """convolve and render_slice on ``be`` against the float64 oracle: within the
    accumulation bound where valid, exactly 0 (weight 0) where invalid, finite everywhere."""
    ref, wref = kernel_oracle(x, taps, w)
    out, wout = ops.convolve(x, taps, w, backend=be, clamp=False, min_weight=min_weight, return_weight=True)
    assert np.isfinite(out).all() and np.isfinite(wout).all()
    invalid = wout == 0
    assert (out[invalid] == 0).all()
    sure = (wref > 2 * min_weight) & (np.abs(wref) > 1e-4)
    assert not (invalid & sure).any()
    bound = kahan_bound(x, taps, w, ref, wout, base.kernel_c(be))
    err = np.abs(out - ref)
    assert (err[~invalid] <= bound[~invalid]).all(), float((err - bound)[~invalid].max())
    nt, ns = x.shape[:2]
    for view in {(0, 0), ((nt - 1) // 2, (ns - 1) // 2), (nt - 1, ns - 1)}:
        sl, ws = ops.render_slice(x, taps, view, w, backend=be, clamp=False, min_weight=min_weight,
                                  return_weight=True)
        np.testing.assert_allclose(sl, out[view], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(ws, wout[view], rtol=1e-6, atol=1e-7)
    clamped = ops.convolve(x, taps, w, backend=be, min_weight=min_weight)
    assert 0 <= clamped.min() and clamped.max() <= 1
    return out, wout


def _support(shape, cap=7):
    return tuple(2 * n - 1 if i < 2 else min(cap, 2 * n - 1) for i, n in enumerate(shape))


@pytest.mark.parametrize("shape", SHAPES)
def test_kernels_every_size_all_taps_one_tap(be, shape):
    """One camera, 1-3 pixel views, odd/prime sizes; all taps and the largest single tap."""
    x = rand(shape + (2,), 12)
    x.reshape(-1, 2)[::7, 0] = np.nan
    taps = fir.design(HF, support=_support(shape))
    check_kernel(be, x, taps)
    check_kernel(be, x, taps.keep(count=1))
    assert len(taps.keep(fraction=1.0)) == len(taps) and len(taps.keep(count=10**9)) == len(taps)


def test_kernels_identity_tap_is_exact(be):
    x = rand((2, 3, 5, 7, 1), 13)
    out = ops.convolve(x, fir.Taps([[0, 0, 0, 0]], [0.5]), backend=be, clamp=False)
    np.testing.assert_allclose(out, x, rtol=2.5e-7)  # (w x) / w: two float32 roundings


@pytest.mark.parametrize("weights", [(1.0, -1.0), (1.0, -(1 - 4e-6)), (1.0, -(1 - 1e-6)), (-1.0,), (-0.3, 0.1)])
def test_kernels_weight_sums_near_zero_or_negative(be, weights):
    """Taps whose in-bounds weight sum is ~0 or negative: where the sum is <= min_weight the
    sample is invalid (output 0, weight 0); a sum just above it gives a large but finite
    value within the accumulation bound (it grows as S_A / |B|), clamped to [0, 1] with clamp."""
    offs = [[0, 0, 0, 0], [0, 0, 0, 1], [0, 1, 0, 0]][: len(weights)]
    taps = fir.Taps(offs, weights)
    x = rand((3, 3, 6, 6, 1), 14)
    out, w = check_kernel(be, x, taps)
    if sum(weights) <= _checks.MIN_WEIGHT:
        interior = w[:, :-1, :, :-1] if len(weights) == 3 else w[..., :-1]
        assert (interior == 0).all()
    if all(v < 0 for v in weights):
        assert (w == 0).all() and (out == 0).all()


def test_kernels_taps_that_never_land_give_all_invalid(be):
    x = rand((3, 3, 4, 4, 1), 15)
    out, w = ops.convolve(x, fir.Taps([[0, 0, 100, 0], [5, 0, 0, 0]], [1.0, 1.0]), backend=be, return_weight=True)
    assert (out == 0).all() and (w == 0).all()


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf, 3e38, np.finfo(np.float32).max])
def test_kernels_nonfinite_and_out_of_range_samples(be, value):
    sh = (3, 3, 7, 6)
    x, mask = _invalid_samples(sh, 16, value)
    taps = fir.design(HF, support=(5, 5, 5, 5))
    out, w = ops.convolve(x, taps, backend=be, clamp=False, return_weight=True)
    clean = np.where(mask[..., None], 0, x).astype(np.float32)
    out0, w0 = ops.convolve(clean, taps, (~mask).astype(np.float32), backend=be, clamp=False, return_weight=True)
    assert np.isfinite(out).all()
    np.testing.assert_array_equal(out, out0)
    np.testing.assert_array_equal(w, w0)
    check_kernel(be, clean, taps, (~mask).astype(np.float32))


@pytest.mark.parametrize("c", [0.0, 1.0, 0.6, 5.0, 1e-40])
def test_kernels_constant_saturated_and_denormal(be, c):
    x = np.full((3, 3, 6, 5, 1), c, np.float32)
    taps = fir.design(HF, support=(5, 5, 5, 5))
    out, w = ops.convolve(x, taps, backend=be, clamp=False, return_weight=True)
    assert np.isfinite(out).all()
    ok = w > 1e-3
    tol = 1e-42 if c < 1e-38 else 2e-5 * max(c, 1)
    np.testing.assert_allclose(out[ok], c, atol=tol, rtol=0 if c < 1e-38 else 1e-5)
    clamped = ops.render_slice(x, taps, backend=be)
    assert 0 <= clamped.min() and clamped.max() <= 1
    if c >= 1:  # docs/numerics.md: the constant to 2e-6 relative (the tiled kernels' weight
        # comes from a prefix table, not the same sums as the channels: not always exactly 1)
        np.testing.assert_allclose(clamped[w[1, 1] > 1e-3], 1.0, rtol=2e-6)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float64, np.float16])
def test_kernels_input_types(be, dtype):
    """Integer inputs are scaled by their range, float64/float16 computed in float32: the
    result equals that of the converted float32 input bit for bit."""
    raw = rand((3, 3, 5, 5), 17)
    if dtype in (np.uint8, np.uint16):
        top = np.iinfo(dtype).max
        raw = (raw * top).astype(dtype)
        conv = raw.astype(np.float32) / np.float32(top)
    else:
        raw = raw.astype(dtype)
        conv = raw.astype(np.float32)
    taps = fir.design(HF, support=(5, 5, 3, 3))
    a = ops.convolve(raw, taps, backend=be)
    assert a.dtype == np.float32
    np.testing.assert_array_equal(a, ops.convolve(conv, taps, backend=be))


@pytest.mark.parametrize("shape", [(1, 1, 4, 4), (3, 3, 5, 7), (2, 5, 1, 3), (5, 2, 3, 1)])
@pytest.mark.parametrize("slope", [0.0, 1e-9, 0.5, -1.5, 1e3, -1e3, 1e6])
@pytest.mark.parametrize("extrapolate", ["none", "nearest"])
def test_shift_sum_kernels_match_the_reference(be, shape, slope, extrapolate):
    """Against scipy.ndimage's bilinear sampling, not gpulf's own: the NumPy backend's
    shift-sum is reference.shift_sum itself."""
    x = rand(shape + (1,), 18)
    x.reshape(-1)[::5] = np.nan
    ref, wref = shift_sum_oracle(x, slope, extrapolate=extrapolate)
    out, w = ops.shift_sum(x, slope, extrapolate=extrapolate, backend=be, return_weight=True)
    assert np.isfinite(out).all() and np.isfinite(w).all()
    np.testing.assert_allclose(w, wref, atol=1e-5)
    np.testing.assert_allclose(out, ref, atol=F32_TOL)
    assert (out[wref <= _checks.MIN_WEIGHT] == 0).all()


def test_shift_sum_kernels_saturated_and_huge(be):
    x = rand((3, 3, 5, 5, 1), 19) + 2.0
    x[0, 0, 0, 0] = 3e38
    out = ops.shift_sum(x, 0.5, backend=be)
    ref = shift_sum_oracle(x, 0.5)[0]
    assert np.isfinite(out).all()
    np.testing.assert_allclose(out, ref, rtol=1e-5)
    assert 0 <= ops.shift_sum(x, 0.5, backend=be, clamp=True).min() <= 1


# --- index arithmetic beyond 2^31 ----------------------------------------------------------


def _virtual(shape, dtype=np.float32):
    """A read-only array of any shape backed by one sample (every stride 0)."""
    return np.lib.stride_tricks.as_strided(np.zeros(1, dtype), shape=shape, strides=(0,) * len(shape),
                                           writeable=False)


def test_index_range_checks_on_virtual_light_fields():
    numpy_be = backends.get("numpy")
    big = (3, 3, 2**16, 2**16, 3)  # 1.2e11 samples
    base.check_index_range(big, 4, numpy_be, (2, 2, 100, 100))  # 64-bit linear indices: fine
    with pytest.raises(ParameterError, match=r"Nu = 1073741824 .*32-bit coordinate"):
        base.check_index_range((1, 1, 1, 2**30, 1), 4, numpy_be, (0, 0, 0, 2**30))
    with pytest.raises(ParameterError, match="Nt \\* Ns"):
        base.check_index_range((2**16, 2**16, 1, 1, 1), 4, numpy_be)
    with pytest.raises(ParameterError, match=r"Nu \* \(C \+ 1\)"):
        base.check_index_range((1, 1, 1, 2**29, 3), 4, numpy_be)

    class Narrow(base.Backend):
        name = "narrow"
        max_view_bytes = base.INT32_MAX

        @classmethod
        def devices(cls):
            return [("x", None)]

        def gather(self, job):
            raise AssertionError("never reached")

        def shift_sum(self, job):
            raise AssertionError("never reached")

    with pytest.raises(ParameterError, match="bytes.*opencl"):
        base.check_index_range((1, 1, 2**15, 2**15, 1), 4, Narrow(None, "x"))
    # planning a slice of a virtual 2^36-sample light field allocates nothing
    x = _virtual((4, 4, 2**16, 2**16, 1))
    job = base.plan_taps(x, None, fir.Taps([[0, 0, 0, 0], [0, 1, -1, 1]], [0.5, 0.5]), numpy_be,
                         view=(3, 2), slice_only=True)
    assert job.chunks == ((14, 15),) and job.ntaps == 2
    job = base.plan_taps(x, None, fir.Taps([[0, 0, 0, 0]], [1.0]), numpy_be, slice_only=False)
    assert job.chunks[-1][1] == 16
    with pytest.raises(ParameterError, match="view\\[0\\]"):
        base.plan_taps(x, None, fir.Taps([[0, 0, 0, 0]], [1.0]), numpy_be, view=(4, 0), slice_only=True)


def _lazy_zeros(shape):
    """A zero-filled array whose pages are mapped only when written (calloc/mmap on Linux)."""
    if not sys.platform.startswith("linux"):
        pytest.skip("relies on lazily mapped zero pages")
    try:
        return np.zeros(shape, np.float32)
    except MemoryError:
        pytest.skip("cannot reserve the virtual memory")


def _far_view_case(ns):
    """A (1, ns, 256, 256, 1) light field, zero except its last two views, a slice of the last
    view and its exact value."""
    x = _lazy_zeros((1, ns, 256, 256, 1))
    img = rand((256, 256), 20)
    x[0, ns - 1, :, :, 0] = img
    x[0, ns - 2, :, :, 0] = 0.5
    taps = fir.Taps([[0, 0, 0, 0], [0, -1, 0, 0], [0, 0, 1, 0]], [0.5, 0.25, 0.25])
    want = 0.5 * img + 0.125
    want[:-1] += 0.25 * img[1:]
    want[-1] /= 0.75
    return x, taps, want


@pytest.mark.parametrize("name", [n for n in NAMES if n != "opencl"])
def test_kernels_address_a_view_past_2_31_samples(name):
    """The last view of a 2^31 + 2^19 sample light field (8 GiB of lazily mapped zero pages:
    only the two views written use memory) rendered through the planned job on the kernel:
    a 32-bit linear index would wrap and read the wrong samples (or crash)."""
    be = backends.get(name)
    ns = 2**15 + 8
    x, taps, want = _far_view_case(ns)
    assert x.size > 2**31 and (ns - 1) * 256 * 256 > 2**31
    job = base.plan_taps(x, None, taps, be, view=(0, ns - 1), slice_only=True)
    out, w = base.execute_gather(be, job, clamp=False, min_weight=_checks.MIN_WEIGHT, return_weight=True)
    np.testing.assert_allclose(out[0, ..., 0], want, rtol=1e-6)
    assert w[0, :-1].min() == w[0, :-1].max() == 1.0


@pytest.mark.skipif("opencl" not in NAMES, reason="OpenCL not available")
def test_opencl_view_past_2_31_samples():
    """OpenCL: the last view of a light field of more than 2^31 samples, as on the other
    kernels. Only a device whose largest allocation holds 2^31 float32 samples and more can
    run it; on the others no buffer has an index past 2^31 for a 32-bit index to wrap."""
    be = backends.get("opencl")
    ns = 2**15 + 8
    need = ns * 256 * 256 * 4
    if be.cl_device.max_mem_alloc_size < need:
        pytest.skip(f"{be.label}: its largest allocation ({be.cl_device.max_mem_alloc_size / 2**30:.3f} GiB) is "
                    f"below the {need / 2**30:.3f} GiB of a light field past 2^31 samples")
    x, taps, want = _far_view_case(ns)
    assert (ns - 1) * 256 * 256 > 2**31  # the view's first sample lies past index 2^31
    job = base.plan_taps(x, None, taps, be, view=(0, ns - 1), slice_only=True)
    out = base.execute_gather(be, job, clamp=False, min_weight=_checks.MIN_WEIGHT, return_weight=False)[0]
    np.testing.assert_allclose(out[0, ..., 0], want, rtol=1e-6)


@pytest.mark.skipif("opencl" not in NAMES, reason="OpenCL not available")
def test_opencl_far_view_and_allocation_limit():
    """OpenCL: a view past byte offset 2^31 (as far as the device's largest allocation
    reaches, up to element index 2^31 - 2^17) renders right; a light field above that
    allocation is refused with ResourceError, not a crash."""
    be = backends.get("opencl")
    limit = be.cl_device.max_mem_alloc_size
    ns = min(2**15 - 1, limit // (256 * 256 * 4))
    if (ns - 1) * 256 * 256 * 4 <= 2**31:
        pytest.skip(f"{be.label}: its largest allocation ({limit / 2**30:.1f} GiB) ends before byte offset 2^31")
    x, taps, want = _far_view_case(ns)
    job = base.plan_taps(x, None, taps, be, view=(0, ns - 1), slice_only=True)
    out = base.execute_gather(be, job, clamp=False, min_weight=_checks.MIN_WEIGHT, return_weight=False)[0]
    np.testing.assert_allclose(out[0, ..., 0], want, rtol=1e-6)
    del x, job
    big = _lazy_zeros((1, limit // (256 * 256 * 4) + 1, 256, 256, 1))
    job = base.plan_taps(big, None, taps, be, view=(0, 0), slice_only=True)
    with pytest.raises(ResourceError, match="largest allocation"):
        base.execute_gather(be, job, clamp=False, min_weight=_checks.MIN_WEIGHT, return_weight=False)


def test_kernel_sources_use_64_bit_linear_indices():
    from gpulf.backends import kernel_dir

    conv = (kernel_dir() / "convolve.cl").read_text()
    shift = (kernel_dir() / "shift_sum.cl").read_text()
    assert "const long base = (((long)tt * Ns + ss) * Nv + v0 + d.z) * Nu + uu;" in conv
    assert "const long o0 = (((long)k * Nv + v0) * Nu + (U)) * (NC + 1);" in conv  # both kernels' setup
    assert conv.count("const long base = (((long)tt * Ns + ss) * Nv + v0 + d.z) * Nu + uu;") == 2
    assert "const long p = (((long)t * Ns + sv) * Nv + rr) * Nu + qq;" in shift
    assert "const long o = ((long)v * Nu + u) * (NC + 1);" in shift


# =========================================================================================
# hybrid and planner
# =========================================================================================


@pytest.mark.parametrize("shape", SHAPES)
def test_hybrid_and_planner_every_method_against_the_oracle(shape):
    x = rand(shape + (1,), 21)
    x.reshape(-1)[::6] = np.nan
    K = _support(shape, cap=5)
    ref, wref = reference.filter_fft(x.astype(np.float64), HF(K).astype(np.float64), linear=True, return_weight=True)
    for block in (1, 2, None):
        y, w = hybrid.filter(x, HF, block, support=K, return_weight=True)
        assert np.isfinite(y).all() and 0 <= y.min() and y.max() <= 1
        np.testing.assert_allclose(y, ref, atol=F32_TOL)
        np.testing.assert_array_equal(w == 0, wref == 0)
    # gpulf.filter applies its angular boundary treatment (gpulf.boundary) on top
    ref = boundary.filter_reference(x.astype(np.float64), HF, support=K, precision="double")
    for method in ("frequency", "hybrid", "spatial"):
        y = gpulf.filter(x, HF, method, support=K)
        np.testing.assert_allclose(y, ref, atol=F32_TOL, err_msg=method)
    y = gpulf.filter(x, HF, support=K, precision="double")
    assert y.dtype == np.float64
    np.testing.assert_allclose(y, ref, atol=1e-12)


def test_hybrid_degenerate_inputs():
    sh = (3, 3, 7, 5)
    K = (5, 5, 5, 5)
    for x in (np.zeros(sh, np.float32), np.ones(sh, np.float32), np.full(sh, np.nan, np.float32),
              np.full(sh, 3e38, np.float32), (rand(sh, 22) * 255).astype(np.uint8)):
        y, w = hybrid.filter(x, HF, 2, support=K, return_weight=True)
        ref, wref = reference.filter_fft(x, HF(K), linear=True, return_weight=True)
        assert np.isfinite(y).all()
        np.testing.assert_allclose(y, ref, atol=F32_TOL)


# =========================================================================================
# metrics, tuning, noise, simulation
# =========================================================================================


def _ssim_oracle(x, y, window=11, sigma=1.5, k1=0.01, k2=0.03):
    """Wang et al.'s SSIM, window by window with explicit sums (data range 1)."""
    g = np.exp(-((np.arange(window) - (window - 1) / 2) ** 2) / (2 * sigma**2))
    g = np.outer(g, g) / np.outer(g, g).sum()
    c1, c2 = k1**2, k2**2
    vals = []
    for i in range(x.shape[0] - window + 1):
        for j in range(x.shape[1] - window + 1):
            a, b = x[i:i + window, j:j + window], y[i:i + window, j:j + window]
            ma, mb = (g * a).sum(), (g * b).sum()
            va, vb, cab = (g * (a - ma) ** 2).sum(), (g * (b - mb) ** 2).sum(), (g * (a - ma) * (b - mb)).sum()
            vals.append((2 * ma * mb + c1) * (2 * cab + c2) / ((ma**2 + mb**2 + c1) * (va + vb + c2)))
    return float(np.mean(vals))


def test_metrics_degenerate_images():
    z, h = np.zeros((16, 16)), np.full((16, 16), 0.5)
    assert metrics.psnr(h, h) == math.inf and metrics.mse(h, h) == 0
    assert metrics.psnr(z, h) == pytest.approx(-10 * math.log10(0.25))
    assert metrics.ssim(z, z) == 1.0 and metrics.ssim(h, h) == 1.0
    assert metrics.svd_measure(h, h) == 0.0 and metrics.edge_content(h) == 0.0
    mask = np.zeros((16, 16), bool)
    mask[:8] = True
    assert metrics.cnr(np.where(mask, 0.8, 0.2), mask, ~mask) == math.inf  # noiseless: documented inf
    assert metrics.cnr(h, mask, ~mask) == 0.0
    assert metrics.noise_rejection(np.zeros((3, 3, 4, 4))) == math.inf
    x = rand((16, 16), 23, np.float64)
    # an inverted image: strongly negative (sigma_xy = -sigma_x^2), the value of the formula
    assert metrics.ssim(x, 1 - x) == pytest.approx(_ssim_oracle(x, 1 - x), abs=1e-12)
    assert -1 < metrics.ssim(x, 1 - x) < -0.9 and metrics.ssim(1 - x, x) == metrics.ssim(x, 1 - x)
    with pytest.raises(ParameterError, match="non-finite"):
        metrics.psnr(np.full((4, 4), np.nan), z[:4, :4])


def test_tune_tiny_constant_and_noise():
    rng = np.random.default_rng(24)
    with pytest.raises(ParameterError, match="noise estimation"):  # too few views for the noise estimate
        tune.auto(rng.random((3, 3, 4, 4)).astype(np.float32))
    r = tune.auto(rng.random((3, 3, 4, 4)).astype(np.float32), sigma=0.1, slopes=(0, 1), max_evaluations=20)
    assert math.isfinite(r.predicted_mse) and r.predicted_mse >= 0
    const = np.full((7, 7, 24, 24), 0.3, np.float32)
    r = tune.auto(const, max_evaluations=20)
    assert math.isfinite(r.predicted_mse) and r.sigma == (0.0,)
    H = r.passband(const.shape)
    np.testing.assert_allclose(reference.filter_fft(const, H), 0.3, atol=1e-6)
    noisy = rng.random((7, 7, 24, 24)).astype(np.float32)
    r = tune.auto(noisy, max_evaluations=20)
    lo, hi = tune.BW_RANGE
    assert math.isfinite(r.predicted_mse) and all(lo <= v <= hi for k, v in r.params.items() if "bw" in k)
    with pytest.raises(ParameterError, match="no valid sample"):
        tune.auto(np.full((5, 5, 8, 8), np.nan, np.float32), sigma=0.1, slopes=(0, 1))
    with pytest.raises(ParameterError, match="3 views"):
        tune.auto(noisy[:1, :2], sigma=0.1)


def test_noise_estimate_pure_noise_constant_and_invalid():
    rng = np.random.default_rng(25)
    sigma = 0.05
    x = (0.5 + sigma * rng.standard_normal((7, 7, 32, 32))).astype(np.float32)
    for method in ("hypercone", "spectral", "mad"):
        est = noise.estimate(x, method=method).sigma[0]
        assert abs(est - sigma) < 0.2 * sigma, (method, est)
    assert noise.estimate(np.full((7, 7, 32, 32), 0.4, np.float32)).sigma == (0.0,)
    x[::2] = np.nan
    assert math.isfinite(noise.estimate(x, method="mad").sigma[0])
    with pytest.raises(ParameterError, match="no valid sample"):
        noise.estimate(np.full((7, 7, 8, 8), np.inf, np.float32), method="mad")
    with pytest.raises(ParameterError, match="3 views"):
        noise.estimate(x[1:2, 1:2])


@pytest.mark.parametrize("spec", [
    {"geometry": {"views": [3, 3], "size": [8, 8]}},  # no layers: the background
    {"geometry": {"views": [1, 1], "size": [1, 1], "channels": 3}, "layers": [{"type": "checkerboard", "slope": 0.5}]},
    {"geometry": {"views": [3, 3], "size": [8, 8]}, "layers": [{"type": "plane", "slope": 1e3}]},
    {"geometry": {"views": [3, 3], "size": [8, 8]}, "layers": [{"type": "plane", "slope": -1e3, "contrast": 0}]},
    {"geometry": {"views": [3, 3], "size": [8, 8]}, "layers": [{"type": "particles", "slope_range": [0, 1], "density": 0}]},
    {"geometry": {"views": [3, 3], "size": [8, 8]}, "layers": [{"type": "particles", "slope_range": [0, 1], "density": 1}]},
    {"geometry": {"views": [1, 1], "size": [1, 1]}, "layers": [{"type": "plane", "slope": 0}],
     "effects": [{"type": "gaussian", "sigma": 0}, {"type": "vignetting"}]},
])
def test_simulate_degenerate_scenes(spec):
    r = simulate.render(spec, seed=0)
    assert r.observed.shape == r.clean.shape
    assert np.isfinite(r.observed).all() and np.isfinite(r.clean).all()
    assert r.clean.min() >= 0 and r.clean.max() <= 1


def test_no_runtime_warnings_on_hard_inputs(be):
    """The hard inputs above never emit a NumPy floating-point warning either."""
    x = rand((3, 3, 6, 6, 1), 26)
    x[0, 0, 0, 0] = np.nan
    x[1, 1, 1, 1] = 3e38
    x[2, 2, 2, 2] = 1e-40
    taps = fir.design(HF, support=(5, 5, 5, 5))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        reference.filter_fft(x, HF(x.shape[:4]))
        reference.filter_fft(x, HF((5, 5, 5, 5)), linear=True)
        ops.convolve(x, taps, backend=be, clamp=False)
        ops.shift_sum(x, 0.5, backend=be)
        hybrid.filter(x, HF, 2, support=(5, 5, 5, 5))
        design.hyperfan((3, 3, 8, 8), 0, 1, 1e-300)
        gpulf.filter(x, HF, support=(5, 5, 5, 5))
