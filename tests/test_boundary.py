"""gpulf.boundary: the angular boundary treatments against an independent extension oracle.

The oracle builds the extended light field view by view with plain index arithmetic for the
mirror and scipy.ndimage.shift (order 1) for the displacement, then filters it with
reference.convolve_fft (the project's FFT oracle) and crops. Every method of gpulf.filter
(frequency, hybrid, spatial with all taps) and the spatial functions must equal it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.ndimage import shift as nd_shift

import gpulf
from gpulf import boundary as B
from gpulf import fir, ops, reference, simulate
from gpulf.design import passband
from gpulf.errors import ParameterError, ParameterTypeError


def psnr(a, b) -> float:
    return float(10 * np.log10(1 / np.mean((np.asarray(a, np.float64) - b) ** 2)))


def mirror(te: int, n: int) -> int:
    if te < 0:
        return -1 - te
    if te >= n:
        return 2 * n - 1 - te
    return te


def oracle(lf, pb, K, mode, mc):
    """Extend view by view (mirror + scipy shift of the weighted samples and of the weight,
    over zero-weight margins), filter with convolve_fft, crop."""
    x = np.asarray(lf, np.float64)
    nt, ns, nv, nu, nc = x.shape
    pt, ps = min(K[0] // 2, nt - 1), min(K[1] // 2, ns - 1)
    disp = mc if mode == "slope" else 0.0
    mv = min(K[2] // 2, math.ceil(abs(disp) * (2 * pt - 1))) if pt else 0
    mu = min(K[3] // 2, math.ceil(abs(disp) * (2 * ps - 1))) if ps else 0
    ext_wx = np.zeros((nt + 2 * pt, ns + 2 * ps, nv + 2 * mv, nu + 2 * mu, nc))
    ext_w = np.zeros(ext_wx.shape[:4])
    for i, te in enumerate(range(-pt, nt + pt)):
        for j, se in enumerate(range(-ps, ns + ps)):
            t, s = mirror(te, nt), mirror(se, ns)
            wx = np.zeros((nv + 2 * mv, nu + 2 * mu, nc))
            w = np.zeros((nv + 2 * mv, nu + 2 * mu))
            wx[mv:mv + nv, mu:mu + nu] = x[t, s]
            w[mv:mv + nv, mu:mu + nu] = 1
            dv, du = disp * (te - t), disp * (se - s)  # a plane at mc continues across the edge
            ext_w[i, j] = nd_shift(w, (dv, du), order=1, mode="constant", cval=0.0)
            for c in range(nc):
                ext_wx[i, j, ..., c] = nd_shift(wx[..., c], (dv, du), order=1, mode="constant", cval=0.0)
    ok = ext_w > 1e-12
    ext_x = np.where(ok[..., None], ext_wx / np.where(ok, ext_w, 1)[..., None], 0)
    kernel, origin = fir.design_kernel(pb, K, dtype=np.float64)
    y = reference.convolve_fft(ext_x, kernel, origin, np.where(ok, ext_w, 0), clamp=False)
    return y[pt:pt + nt, ps:ps + ns, mv:mv + nv, mu:mu + nu]


LF = np.random.default_rng(5).random((5, 6, 14, 16, 2)).astype(np.float32)
PB = passband("hyperfan", slope1=0.2, slope2=0.9, bw=0.12, hypercone_bw=0.1)
K = (9, 11, 7, 9)


@pytest.mark.parametrize("mode", ["reflect", "slope"])
def test_every_method_equals_the_extension_oracle(mode):
    mc = 0.55
    ref = oracle(LF, PB, K, mode, mc)
    for method in ("frequency", "hybrid", "spatial"):
        y = gpulf.filter(LF, PB, method=method, boundary=mode, support=K, clamp=False, precision="single")
        assert np.abs(y - ref).max() < 2e-5, (method, float(np.abs(y - ref).max()))
    taps = fir.design(PB, support=K)
    for be in ("numpy", "opencl"):
        full = ops.convolve(LF, taps, boundary=mode, backend=be, clamp=False)
        assert np.abs(full - ref).max() < 2e-5, be
        one = ops.render_slice(LF, taps, (4, 0), boundary=mode, backend=be, clamp=False)
        assert np.abs(one - ref[4, 0]).max() < 2e-5, be
    r = ops.Renderer(LF, backend="numpy")
    assert np.abs(r.convolve(taps, boundary=mode, clamp=False) - ref).max() < 2e-5
    assert np.abs(r.render_slice(taps, (0, 5), boundary=mode, clamp=False) - ref[0, 5]).max() < 2e-5


def test_memmaps_views_and_passbands_through_ops(tmp_path):
    """A memory-mapped input (read band by band) folds the same taps; a passband given to
    render_slice is designed and folded; the exact slice by FFTs refuses a folding boundary."""
    ref = oracle(LF, PB, K, "slope", 0.55)
    np.save(tmp_path / "lf.npy", LF)
    mm = np.load(tmp_path / "lf.npy", mmap_mode="r")
    taps = fir.design(PB, support=K)
    assert np.abs(ops.convolve(mm, taps, boundary="slope", backend="numpy", clamp=False) - ref).max() < 2e-5
    one = ops.render_slice(mm, PB, (1, 5), support=K, boundary="slope", backend="numpy", clamp=False)
    assert np.abs(one - ref[1, 5]).max() < 2e-5
    img, info = ops.render_slice(LF, PB, (1, 5), support=K, boundary="slope", backend="numpy", clamp=False,
                                 return_info=True)
    assert info["method"] == "spatial" and np.abs(img - ref[1, 5]).max() < 2e-5
    with pytest.raises(ParameterError, match="method='fft' .* computes boundary='zero' only"):
        ops.render_slice(LF, PB, (1, 5), method="fft", boundary="slope")


def test_zero_is_the_plain_linear_filter():
    y = gpulf.filter(LF, PB, method="frequency", boundary="zero", support=K, clamp=False)
    ref = reference.filter_fft(LF, PB(K), linear=True, clamp=False, precision="double")
    assert np.abs(y - ref).max() < 2e-5


def test_a_plane_inside_the_passband_passes_intact():
    """The issue's case: slope 0 through a hyperfan of slopes -0.2..0.2 (36 dB with zero
    padding: the partial sums of the fan kernel at every view are not a delta)."""
    lf = simulate.plane_lf((9, 9, 96, 96), 0, seed=3, contrast=0.2)
    hf = passband("hyperfan", slope1=-0.2, slope2=0.2, bw=0.05, hypercone_bw=0.03)
    for method in ("frequency", "hybrid"):
        y = gpulf.filter(lf, hf, method=method, boundary="slope")
        assert psnr(y[4, 4], lf[4, 4]) >= 60 and psnr(y, lf) >= 60, method
    assert psnr(gpulf.filter(lf, hf, method="frequency"), lf) < 40  # the default, zero padding


def test_a_plane_at_the_central_slope_keeps_its_edge_views():
    """A plane at 0.6 through a hyperfan 0.4..0.8: the slope-aware mirror continues it across
    the edge; the plain mirror turns it to -0.6 there (rejected), zero padding blurs it."""
    lf = simulate.plane_lf((9, 9, 64, 64), 0.6, seed=3, contrast=0.2)
    hf = passband("hyperfan", slope1=0.4, slope2=0.8, bw=0.05, hypercone_bw=0.03)
    edge = {m: psnr(gpulf.filter(lf, hf, method="frequency", boundary=m)[[0, -1]], lf[[0, -1]])
            for m in B.MODES}
    assert edge["slope"] > edge["zero"] + 4 and edge["slope"] > edge["reflect"] + 8, edge


def test_fold_lands_every_tap_on_the_grid_and_keeps_the_weight_sum():
    taps = fir.design(PB, support=K)
    b = B.resolve("slope", PB)
    for view in [(0, 0), (2, 3), (4, 5)]:
        f = B.fold(taps, view, (5, 6), b)
        t, s = view[0] + f.offsets[:, 0], view[1] + f.offsets[:, 1]
        assert t.min() >= 0 and t.max() < 5 and s.min() >= 0 and s.max() < 6
        assert np.unique(f.offsets, axis=0).shape[0] == len(f)
        # the bilinear coefficients sum to 1 per tap: the total weight is kept
        assert float(f.weights.sum(dtype=np.float64)) == pytest.approx(float(taps.weights.sum(dtype=np.float64)), abs=1e-5)
    assert B.fold(taps, (0, 0), (5, 6), B.resolve("zero")) is taps


def test_self_weights_are_the_filter_diagonal():
    """Filter unit impulses (normalize=False: the unnormalised operator) and read the output at
    the impulse: the diagonal that SURE's trace needs."""
    taps = fir.design(PB, support=K)
    for mode in ("zero", "reflect", "slope"):
        b = B.resolve(mode, PB)
        sw = B.self_weights(taps, (5, 6), b)
        for view in [(0, 0), (2, 3), (4, 5), (1, 0)]:
            x = np.zeros((5, 6, 14, 16, 1), np.float32)
            x[view + (7, 8)] = 1
            y = gpulf.filter(x, PB, method="frequency", boundary=b, support=K, normalize=False, clamp=False,
                             precision="double")
            assert y[view + (7, 8, 0)] == pytest.approx(sw[view], abs=1e-7), (mode, view)


def test_resolve_takes_the_central_slope():
    assert B.resolve("slope", PB) == B.Boundary("slope", 0.55)
    assert B.resolve("slope", passband("plane", slope=-1.5, bw=0.1)).slope == -1.5
    assert B.resolve("slope", passband("hypercone", bw=0.1)).slope == 0.0
    assert B.resolve("slope", fir.design(PB, support=K)).slope == pytest.approx(0.55)
    assert B.resolve(None, PB).mode == B.DEFAULT
    assert B.resolve("reflect", PB) == B.Boundary("reflect")
    with pytest.raises(ParameterError, match="boundary"):
        B.resolve("circular")
    with pytest.raises(ParameterTypeError, match="Taps"):
        B.fold("taps", (0, 0), (5, 6), B.Boundary("slope", 1.0))


@settings(max_examples=25, deadline=None)
@given(nt=st.integers(1, 4), ns=st.integers(1, 4), nv=st.integers(1, 9), nu=st.integers(1, 9),
       mc=st.floats(-3, 3, allow_nan=False), mode=st.sampled_from(["reflect", "slope"]))
def test_fold_equals_the_extension_on_any_grid(nt, ns, nv, nu, mc, mode):
    lf = np.random.default_rng(nt * 100 + ns * 10 + nv).random((nt, ns, nv, nu, 1))
    pb = passband("plane", slope=mc, bw=0.2)
    Kp = (2 * nt - 1, 2 * ns - 1, 5, 5)
    ref = oracle(lf, pb, Kp, mode, mc)
    taps = fir.design(pb, support=Kp)
    y = ops.convolve(lf.astype(np.float32), taps, boundary=mode, backend="numpy", clamp=False, precision="double")
    ok = np.isfinite(ref)
    assert np.abs(y[ok] - ref[ok]).max() < 1e-5


def test_hard_cases_stay_finite_and_bounded():
    # one view, a 1 x N grid, a huge central slope (margins capped at the kernel's reach), NaN
    rng = np.random.default_rng(1)
    for shape, pb in [((1, 1, 8, 8, 1), passband("hypercone", bw=0.1)),
                      ((1, 5, 8, 8, 1), passband("plane", slope=0.5, bw=0.1)),
                      ((3, 3, 8, 8, 1), passband("plane", slope=1e6, bw=0.1))]:
        x = rng.random(shape).astype(np.float32)
        x[0, 0, 2, 3, 0] = np.nan
        for method in ("frequency", "hybrid", "spatial"):
            y = gpulf.filter(x, pb, method=method, boundary="slope")
            assert y.shape == x.shape and np.isfinite(y).all() and y.min() >= 0 and y.max() <= 1, (shape, method)
    pad = B.pad_for((5, 5, 7, 7), (3, 3), B.Boundary("slope", 1e6))
    assert pad == (2, 2, 3, 3)
