"""gpulf.fir: FIR taps designed from passbands, against the frequency-domain reference."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import gpulf
from gpulf import design, fir, reference
from gpulf.errors import (
    FormatError,
    InputFileNotFoundError,
    ParameterError,
    ParameterTypeError,
)


def hyperfan(sh):
    return design.hyperfan(sh, 0, 1, 0.035)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    return float(10 * np.log10(1.0 / np.mean((np.asarray(a, np.float64) - b) ** 2)))


def multiplane_lf(nt=9, ns=9, nv=48, nu=48, slopes=(0.0, 0.6, 1.3), seed=0) -> np.ndarray:
    """Textured Lambertian planes, front (smallest slope) to back, each a sum of sinusoids
    evaluated at its exactly shifted coordinates (band-limited, |f| < 0.36 cycles/px), the
    front ones occluding the back through stripes fixed in their own coordinates."""
    rng = np.random.default_rng(seed)
    t = (np.arange(nt) - (nt - 1) / 2)[:, None, None, None]
    s = (np.arange(ns) - (ns - 1) / 2)[None, :, None, None]
    v = np.arange(nv)[None, None, :, None]
    u = np.arange(nu)[None, None, None, :]
    lf = np.zeros((nt, ns, nv, nu))
    free = np.ones(lf.shape, bool)
    for k, m in enumerate(slopes):
        vv, uu = v - m * t, u - m * s  # the layer's own coordinates in each view
        layer = np.full(lf.shape, 0.5)
        for _ in range(6):
            fv, fu = rng.uniform(-0.25, 0.25, 2)
            layer += rng.uniform(0.03, 0.08) * np.cos(2 * np.pi * (fv * vv + fu * uu) + rng.uniform(0, 2 * np.pi))
        here = free & (np.sin(2 * np.pi * uu / (nu / (k + 1.5)) + 0 * vv) > 0.3) if k < len(slopes) - 1 else free
        lf[here] = layer[here]
        free &= ~here
    return lf.astype(np.float32)


# --- the taps are the impulse response -----------------------------------------------------------


def test_full_support_reproduces_linear_filter_fft_exactly():
    P = (5, 5, 65, 65)  # odd: the full support holds every sample of the impulse response
    taps = fir.design(hyperfan, support=P, pad=P)
    k, origin = taps.to_kernel()
    assert origin == tuple(p // 2 for p in P)
    h = reference.impulse_response(hyperfan(P))
    np.testing.assert_array_equal(k, h.astype(np.float32).astype(np.float64))  # the same kernel
    lf = np.random.default_rng(0).random((3, 3, 10, 12, 1))
    ref = reference.filter_fft(lf, hyperfan(P), linear=True, clamp=False, precision="double")
    assert np.abs(reference.convolve_fft(lf, k, origin) - ref).max() <= 1e-6
    out = gpulf.render_slice(lf, taps, (2, 1), backend="numpy", clamp=False, precision="double")
    assert np.abs(out - ref[2, 1]).max() <= 1e-6


def test_gather_form_is_minus_the_convolution_offset():
    """An asymmetric passband: tap (d, w) reads lf[n + d] with w = h[-d]."""
    P = (3, 3, 65, 65)
    builder = lambda sh: design.plane(sh, 0.7, 0.2)  # noqa: E731
    taps = fir.design(builder, support=P, pad=P)
    h = reference.impulse_response(builder(P))
    c = np.array(P) // 2
    assert len(taps) == np.count_nonzero(h)
    for d, w in zip(taps.offsets, taps.weights):
        assert w == np.float32(h[tuple(c - d)])


# --- keep -----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def taps():
    return fir.design(hyperfan, pad=(5, 5, 64, 64), views=(3, 3))


def test_keep_fraction_and_count(taps):
    n = len(taps)
    kept = taps.keep(fraction=0.05)
    assert len(kept) == math.ceil(0.05 * n)
    assert kept.meta["kept"] == len(kept) and kept.meta["of"] == n
    assert len(taps.keep(count=123)) == 123
    assert len(taps.keep(count=10 * n)) == n
    assert len(taps.keep(fraction=1e-9)) == 1
    assert len(taps.keep(fraction=1.0)) == n


def test_keep_takes_the_largest_magnitudes(taps):
    kept = taps.keep(count=500)
    dropped = np.ones(len(taps), bool)
    index = {tuple(o): i for i, o in enumerate(taps.offsets.tolist())}
    for o, w in zip(kept.offsets.tolist(), kept.weights):
        i = index[tuple(o)]
        assert taps.weights[i] == w  # a subset, weights unchanged
        dropped[i] = False
    assert np.abs(kept.weights).min() >= np.abs(taps.weights[dropped]).max()
    assert np.all(np.diff(np.lexsort(kept.offsets.T[::-1])) > 0)  # still sorted for locality


@pytest.mark.parametrize(
    "kw, error",
    [({}, ParameterTypeError), ({"fraction": 0.5, "count": 3}, ParameterTypeError), ({"fraction": 0}, ParameterError),
     ({"fraction": 1.5}, ParameterError), ({"count": 0}, ParameterError), ({"count": 2.5}, ParameterError)],
)
def test_keep_rejects(taps, kw, error):
    with pytest.raises(error):
        taps.keep(**kw)


# --- save / load, dense forms -------------------------------------------------------------------


def test_save_load_round_trip(tmp_path, taps):
    pb = design.passband("hyperfan", slope1=0, slope2=1, bw=0.035)
    designed = fir.design(pb, pad=(3, 3, 64, 64), views=(2, 2)).keep(count=777)
    path = tmp_path / "taps.npz"
    designed.save(path)
    back = fir.Taps.load(path)
    np.testing.assert_array_equal(back.offsets, designed.offsets)
    np.testing.assert_array_equal(back.weights, designed.weights)
    assert back.meta["passband"] == pb.to_dict() and back.meta["kept"] == 777
    assert back.meta["format_version"] == fir.FORMAT_VERSION
    with np.load(path) as d:  # a plain npz any host program can read
        assert d["offsets"].dtype == np.int32 and d["weights"].dtype == np.float32
        json.loads(str(d["meta"]))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taps.npz"]  # nothing temporary left


def test_load_errors(tmp_path):
    with pytest.raises(InputFileNotFoundError):
        fir.Taps.load(tmp_path / "none.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(FormatError, match="not a gpulf tap file"):
        fir.Taps.load(bad)


def test_to_dense_and_to_kernel_agree_with_a_direct_gather():
    rng = np.random.default_rng(1)
    off = np.array([[0, 0, 0, 0], [1, -1, 2, 0], [-1, 0, -1, 3], [0, 1, 1, -2]])
    taps = fir.Taps(off, rng.normal(size=4))
    g, og = taps.to_dense()
    assert np.count_nonzero(g) == 4
    for d, w in zip(taps.offsets, taps.weights):
        assert g[tuple(d + og)] == w
    k, ok = taps.to_kernel()
    np.testing.assert_array_equal(k, g[::-1, ::-1, ::-1, ::-1])
    x = rng.random((3, 3, 5, 6))
    y = reference.convolve_fft(x, k, ok, normalize=False)
    direct = np.zeros_like(x)
    for idx in np.ndindex(x.shape):
        for d, w in zip(taps.offsets, taps.weights.astype(np.float64)):
            p = tuple(np.add(idx, d))
            if all(0 <= a < n for a, n in zip(p, x.shape)):
                direct[idx] += w * x[p]
    assert np.abs(y - direct).max() <= 1e-12


# --- support and padding --------------------------------------------------------------------------


@pytest.mark.parametrize(
    "builder",
    [lambda sh: design.gaussian(sh, 0.08), lambda sh: design.plane(sh, 0.5, 0.1), hyperfan],
    ids=["gaussian", "plane", "hyperfan"],
)
def test_default_support_is_never_too_small(builder):
    P = (5, 5, 65, 65)
    taps = fir.design(builder, pad=P)
    a = np.abs(reference.impulse_response(builder(P)))
    K = taps.meta["support"]
    assert all(k % 2 == 1 for k in K)
    c = [p // 2 for p in P]
    box = tuple(slice(ci - k // 2, ci + k // 2 + 1) for ci, k in zip(c, K))
    total = a.sum() * (1 + 1e-9)
    for ax in (2, 3):  # per axis, as documented: at most tol of the L1 mass left out
        keep = [slice(None)] * 4
        keep[ax] = box[ax]
        assert a.sum() - a[tuple(keep)].sum() <= fir.SUPPORT_TOL * total
    assert a.sum() - a[box].sum() <= 2 * fir.SUPPORT_TOL * total  # so the (v, u) box at most 2 tol
    assert len(taps) == np.count_nonzero(a[box])


def test_gaussian_support_is_compact():
    taps = fir.design(lambda sh: design.gaussian(sh, 0.08), pad=(9, 9, 65, 65))
    assert taps.meta["support"][2] < 21 and taps.meta["support"][3] < 21


def test_explicit_pad_too_small_raises():
    with pytest.raises(ParameterError, match=r"pad=\(5, 5, 16, 16\) is too small for this passband"):
        fir.design(hyperfan, pad=(5, 5, 16, 16))
    with pytest.raises(ParameterError, match="must be odd"):
        fir.design(hyperfan, support=(5, 5, 8, 9), pad=(5, 5, 64, 64))
    with pytest.raises(ParameterError, match="exceeds the padded design size"):
        fir.design(hyperfan, support=(7, 5, 9, 9), pad=(5, 5, 64, 64))


def test_views_raise_the_pad_to_reach_every_camera():
    taps = fir.design(hyperfan, pad=(3, 3, 64, 64), views=(4, 5))
    assert taps.meta["pad"][:2] == [7, 9] and taps.meta["support"][:2] == [7, 9]


@pytest.mark.parametrize(
    "off, w, message",
    [([[0, 0, 0]], [1.0], r"shape \(K, 4\)"), ([[0, 0, 0, 0.5]], [1.0], "integers"),
     ([[0, 0, 0, 0], [0, 0, 0, 0]], [1.0, 2.0], "duplicates"), ([[0, 0, 0, 0]], [np.nan], "finite"),
     (np.zeros((0, 4), int), [], "at least one tap"), ([[0, 0, 0, 0]], [1.0, 2.0], r"shape \(1,\)")],
)
def test_taps_validation(off, w, message):
    with pytest.raises((ParameterError, ParameterTypeError), match=message):
        fir.Taps(off, w)


# --- the FIR against the frequency-domain hyperfan --------------------------------------------


@pytest.fixture(scope="module")
def scene():
    lf = multiplane_lf()
    ref = reference.filter_fft(lf, hyperfan(lf.shape), linear=True, clamp=False, precision="double")
    return lf, ref, fir.design(hyperfan, pad=lf.shape)


def test_fir_reproduces_the_frequency_domain_hyperfan(scene):
    """All taps of the hyperfan designed at the light field's size: PSNR >= 45 dB against
    filter_fft (linear); the largest 5 % still >= 35 dB. Whole light field through the
    taps' kernel, centre view through the default backend's kernel."""
    lf, ref, taps = scene
    centre = (4, 4)
    for fraction, floor in ((1.0, 45.0), (0.05, 35.0)):
        kept = taps.keep(fraction=fraction)
        k, o = kept.to_kernel()
        assert psnr(reference.convolve_fft(lf.astype(np.float64), k, o), ref) >= floor
        img = gpulf.render_slice(lf, kept, centre, clamp=False)
        assert psnr(img, ref[centre]) >= floor


def test_spatial_band_taps_are_the_banded_impulse_response():
    """The FIR of a passband with a spatial band is the impulse response of that passband: its
    taps sum, per (dt, ds) slice, to the slice's response at Omega_v = Omega_u = 0, and summed
    over the angular offsets they are the spatial band's own 2D impulse response."""
    pb = design.passband("hyperfan", slope1=0, slope2=1, bw=0.08, hypercone_bw=0.06, spatial_bw=0.12)
    K = fir.kernel_support(pb, (5, 5))
    plain = fir.kernel_support(design.passband("hyperfan", slope1=0, slope2=1, bw=0.08, hypercone_bw=0.06), (5, 5))
    assert K[2] >= plain[2] and K[3] >= plain[3]  # a spatial lowpass has a wider spatial kernel
    taps = fir.design(pb, support=K)
    kernel, origin = taps.to_kernel()
    np.testing.assert_allclose(kernel, reference.impulse_response(pb(K)), atol=1e-7)
    # H at Omega_t = Omega_s = 0 is the spatial band times the (t, v), (s, u) fans and the
    # hypercone at zero angular frequency, all 1 there for a fan through slope 0: the angular
    # sum of the kernel is the band's 2D impulse response (DFT at the kernel's v, u size)
    band = np.fft.fftshift(np.fft.ifft2(design.spatial_band(K[2:], 0.12, precision="double")).real)
    np.testing.assert_allclose(kernel.sum(axis=(0, 1)), band, atol=1e-6)


def test_designs_are_kept_for_named_passbands_only():
    pb = design.passband("hyperfan", slope1=0, slope2=1, bw=0.1)
    fir.forget_designs()
    calls = []

    def plain(shape):  # a plain callable: nothing vouches it builds the same H twice
        calls.append(shape)
        return pb(shape)

    assert fir.kernel_support(plain, (3, 3)) == fir.kernel_support(pb, (3, 3))
    n = len(calls)
    fir.kernel_support(plain, (3, 3))
    assert len(calls) == 2 * n  # designed again
    assert fir.design_key(plain) is None
    K = fir.kernel_support(pb, (3, 3))
    assert fir._SUPPORTS  # kept under the passband's parameters
    same = design.passband("hyperfan", slope1=0, slope2=1, bw=0.1)
    assert fir.design_key(same) == fir.design_key(pb) != fir.design_key(design.passband("hyperfan", slope1=0, slope2=1, bw=0.2))
    kernel, origin = fir.reused_kernel(same, K)
    assert fir.reused_kernel(pb, K)[0] is kernel and not kernel.flags.writeable
    want, o = fir.design_kernel(pb, K, dtype=np.float64)
    np.testing.assert_array_equal(kernel, want)
    assert origin == o
    fir.forget_designs()
    assert not fir._SUPPORTS and not fir._KERNELS
