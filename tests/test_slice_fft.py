"""The exact slice by 2D FFTs (gpulf.slice_fft) against the frequency method over the whole
light field, and the one-view entry render_slice(method=...) with its plan."""

from __future__ import annotations

import numpy as np
import pytest

import gpulf
from gpulf import design, fir, ops, slice_fft
from gpulf.errors import ParameterError, ParameterTypeError

HF = design.passband("hyperfan", slope1=0, slope2=1.4, bw=0.05, hypercone_bw=0.03)


def noisy(shape, seed, nan=5):
    rng = np.random.default_rng(seed)
    lf = rng.random(shape, dtype=np.float32)
    lf.reshape(-1)[rng.choice(lf.size, nan, replace=False)] = np.nan
    return lf


@pytest.mark.parametrize("shape, weighted, view", [
    ((5, 7, 33, 41, 3), False, (2, 3)),
    ((5, 7, 33, 41, 1), True, (0, 6)),
    ((4, 3, 20, 21, 2), True, (3, 0)),
    ((1, 1, 9, 8), False, (0, 0)),
    ((2, 9, 5, 3, 1), False, (1, 8)),
])
def test_equals_the_frequency_method(shape, weighted, view):
    lf = noisy(shape, 1)
    w = np.random.default_rng(2).uniform(0.5, 1, shape[:4]).astype(np.float32) if weighted else None
    ref, wref = gpulf.filter(lf, HF, "frequency", weight=w, return_weight=True, clamp=False, boundary="zero")
    out, wout = gpulf.render_slice(lf, HF, view, w, method="fft", clamp=False, return_weight=True)
    assert out.shape == ref.shape[2:] and out.dtype == np.float32
    np.testing.assert_allclose(out, ref[view], atol=1e-5, rtol=0)
    np.testing.assert_allclose(wout, wref[view], atol=1e-5, rtol=0)
    clamped = gpulf.render_slice(lf, HF, view, w, method="fft")
    np.testing.assert_allclose(clamped, gpulf.filter(lf, HF, "frequency", weight=w, boundary="zero")[view], atol=1e-5, rtol=0)


def test_double_precision_and_every_view_of_a_renderer():
    lf = noisy((4, 4, 16, 18, 2), 3)
    ref = gpulf.filter(lf.astype(np.float64), HF, "frequency", precision="double", clamp=False, boundary="zero")
    r = ops.Renderer(lf.astype(np.float64), precision="double", backend="numpy", upload=False)
    for view in [(t, s) for t in range(4) for s in range(4)]:
        np.testing.assert_allclose(r.render_slice(HF, view, method="fft", clamp=False), ref[view], atol=1e-12, rtol=0)


def test_taps_by_fft_equal_the_kernels():
    lf = noisy((5, 5, 20, 23, 2), 4)
    taps = fir.design(lambda sh: design.hyperfan(sh, 0, 1, 0.1), pad=(9, 9, 64, 64), views=(5, 5)).keep(fraction=0.03)
    a = gpulf.render_slice(lf, taps, (1, 4), method="fft", clamp=False)
    b = gpulf.render_slice(lf, taps, (1, 4), backend="numpy", clamp=False)
    np.testing.assert_allclose(a, b, atol=1e-6, rtol=0)


def test_a_view_no_kernel_slice_reaches_is_invalid():
    lf = noisy((1, 5, 6, 6, 1), 5, nan=0)
    far = fir.Taps([[0, 4, 0, 0]], [1.0])  # reads the view 4 steps to the right
    out, w = gpulf.render_slice(lf, far, (0, 2), method="fft", return_weight=True)
    assert not out.any() and not w.any()


def test_spectra_stay_resident_between_views():
    lf = noisy((3, 3, 12, 12, 1), 6, nan=0)
    fast = slice_fft.SliceFFT(lf)
    fast.render(HF, (1, 1))
    spectra = next(iter(fast._spectra.values()))
    fast.render(HF, (0, 2))
    assert next(iter(fast._spectra.values())) is spectra
    x, w = fast.upload()
    assert x is fast.upload()[0] and w is None  # a host engine reads the prepared light field itself
    fast.release()
    assert not fast._spectra and fast._resident is None


def test_kernel_slice_spectra_are_computed_once_as_views_need_them():
    lf = noisy((5, 5, 12, 12, 1), 9, nan=0)
    fast = slice_fft.SliceFFT(lf)
    fast.render(HF, (0, 0))
    kspec = next(iter(fast._kspec.values()))
    first = kspec.have.sum()
    assert 0 < first < kspec.have.size  # only the slices the corner view reads
    have = kspec.have.copy()
    kept = kspec.spectra[have].copy()
    fast.render(HF, (4, 4))  # the opposite corner: new slices, the old ones kept as they were
    assert kspec.have.sum() > first and (kspec.have >= have).all()
    np.testing.assert_array_equal(kspec.spectra[have], kept)
    # each slice's spectrum is its zero-padded 2D transform
    kernel, L = kspec.kernel, kspec.L
    a, b = np.argwhere(kspec.have)[0]
    np.testing.assert_allclose(kspec.spectra[a, b], np.fft.rfft2(kernel[a, b], L), atol=1e-6)


def test_a_support_wider_than_the_view_cuts_nothing_that_reaches_it():
    lf = noisy((3, 3, 6, 5, 1), 10, nan=0)
    taps = fir.Taps([[1, 0, 0, 0], [0, 1, 7, -6], [0, 0, -9, 8], [-1, -1, 2, 2]], [0.5, 0.2, 0.2, 0.1])
    ref = gpulf.render_slice(lf, taps, (1, 1), backend="numpy", clamp=False)
    np.testing.assert_allclose(gpulf.render_slice(lf, taps, (1, 1), method="fft", clamp=False), ref,
                               atol=1e-6, rtol=0)


def test_an_engine_without_2d_transforms_is_refused():
    from gpulf.fftengine import NumpyEngine

    class Whole4D(NumpyEngine):
        transforms_2d = False

    with pytest.raises(ParameterError, match="no 2D transforms"):
        slice_fft.SliceFFT(np.zeros((2, 2, 4, 4), np.float32), engine=Whole4D())


def test_auto_picks_the_faster_estimate_and_says_why():
    lf = noisy((5, 5, 24, 24, 3), 7, nan=0)
    out, info = gpulf.render_slice(lf, HF, (2, 2), return_info=True)
    assert info["method"] == info["choice"] in ("spatial", "fft")
    chosen = info[info["choice"]]["seconds"]
    other = info["spatial" if info["choice"] == "fft" else "fft"]
    assert other is None or chosen <= other["seconds"]
    assert "estimated" in info["reason"]
    ref = gpulf.filter(lf, HF, "frequency", boundary="zero")[2, 2]
    np.testing.assert_allclose(out, ref, atol=1e-5)
    # taps are a spatial filter: auto runs the kernels
    _, info = gpulf.render_slice(lf, fir.Taps([[0, 0, 0, 0]], [1.0]), return_info=True)
    assert info["method"] == "spatial"


def test_plan_view_counts_the_work():
    p = ops.plan_view((9, 9, 64, 64, 3), HF, (4, 4), backend="numpy", keep=0.05)
    K = fir.kernel_support(HF, (9, 9))
    assert p["spatial"]["taps"] == round(int(np.ceil(0.05 * np.prod(K))) * 81 / (K[0] * K[1]))
    assert p["spatial"]["multiply_adds"] == p["spatial"]["taps"] * 64 * 64 * 3
    assert p["fft"]["flops"] == slice_fft.slice_fft_flops((9, 9, 64, 64, 3), K, weighted=False, resident=False,
                                                          views=81)
    assert p["fft"]["seconds"] > 0 and p["spatial"]["seconds"] > 0


def test_bad_arguments():
    lf = np.zeros((2, 2, 4, 4), np.float32)
    with pytest.raises(ParameterError, match="method"):
        gpulf.render_slice(lf, HF, method="fast")
    with pytest.raises(ParameterTypeError, match="filter must be"):
        gpulf.render_slice(lf, "hyperfan", method="fft")
    with pytest.raises(ParameterError, match="keep"):
        gpulf.render_slice(lf, HF, keep=1.5)
    with pytest.raises(ParameterError, match="keep applies to a passband"):
        gpulf.render_slice(lf, fir.Taps([[0, 0, 0, 0]], [1.0]), keep=0.5, method="spatial")
    with pytest.raises(ParameterError, match="view"):
        gpulf.render_slice(lf, HF, (2, 0), method="fft")


def test_plan_command_shows_both_one_view_methods(capsys):
    from gpulf.cli import main

    assert main(["plan", "5x5x32x32x3", "--hyperfan", "0", "1.4", "--bw", "0.05", "--taps", "0.02"]) == 0
    out = capsys.readouterr().out
    assert "one view (gpulf render):" in out and "spatial " in out and "exact slice by 2D FFTs" in out
    assert "gpulf render --method auto picks" in out


def test_fft_filters_by_the_whole_kernel():
    lf = noisy((3, 3, 12, 12, 1), 8, nan=0)
    with pytest.raises(ParameterError, match="keep applies to the spatial method"):
        gpulf.render_slice(lf, HF, method="fft", keep=0.1)
    # with auto, keep sizes the spatial candidate; an fft pick is still exact
    out, info = gpulf.render_slice(lf, HF, (1, 1), keep=0.1, return_info=True)
    if info["method"] == "fft":
        np.testing.assert_allclose(out, gpulf.filter(lf, HF, "frequency", boundary="zero")[1, 1], atol=1e-5)


def test_gpu_engine_equals_the_frequency_method():
    from gpulf.errors import BackendError, MissingDependencyError
    from gpulf.fftengine import get_engine

    try:
        eng = get_engine("cupy")
    except (MissingDependencyError, BackendError) as exc:  # only a missing package or device skips
        pytest.skip(f"cupy engine not usable here (needs cupy and a CUDA device): {exc}")
    for shape, weighted, view in [((5, 7, 33, 41, 3), False, (2, 3)), ((4, 3, 20, 21, 2), True, (3, 0))]:
        lf = noisy(shape, 11)
        w = np.random.default_rng(12).uniform(0.5, 1, shape[:4]).astype(np.float32) if weighted else None
        ref, wref = gpulf.filter(lf, HF, "frequency", weight=w, return_weight=True, clamp=False, boundary="zero")
        fast = slice_fft.SliceFFT(lf, w, engine=eng)
        for v in (view, (0, 0)):  # a second view reuses the resident spectra
            out, wout = fast.render(HF, v, clamp=False, return_weight=True)
            np.testing.assert_allclose(out, ref[v], atol=1e-5, rtol=0)
            np.testing.assert_allclose(wout, wref[v], atol=1e-5, rtol=0)
        fast.release()
