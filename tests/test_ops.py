"""The public operations (gpulf.render_slice, convolve, shift_sum) and the ``gpulf render``
command: argument checks, normalisation semantics, outputs against the FFT oracle."""

from __future__ import annotations

import numpy as np
import pytest

import gpulf
from gpulf import LightField, backends, design, fir, io, reference
from gpulf.backends import base
from gpulf.cli import main
from gpulf.errors import ParameterError, ParameterTypeError


@pytest.fixture(scope="module")
def taps():
    return fir.design(lambda sh: design.hyperfan(sh, 0, 1, 0.1), pad=(5, 5, 64, 64), views=(3, 3))


@pytest.fixture(scope="module")
def lf():
    return np.random.default_rng(0).random((3, 3, 6, 7, 3), dtype=np.float32)


def _oracle(x, taps, w=None, **kw):
    k, o = taps.to_kernel()
    return reference.convolve_fft(np.asarray(x, np.float64), k, o, w, **kw)


def test_reexported_from_package(lf, taps):
    assert gpulf.render_slice is gpulf.ops.render_slice
    assert gpulf.convolve is gpulf.ops.convolve
    assert gpulf.shift_sum is gpulf.ops.shift_sum


def test_default_view_is_the_centre(lf, taps):
    ref = _oracle(lf, taps)
    out = gpulf.render_slice(lf, taps, backend="numpy", clamp=False)
    assert np.abs(out - ref[1, 1]).max() <= 1e-6


def test_numpy_double_precision_is_tight(lf, taps):
    ref = _oracle(lf, taps)
    out = gpulf.convolve(lf.astype(np.float64), taps, backend="numpy", precision="double", clamp=False)
    assert out.dtype == np.float64
    assert np.abs(out - ref).max() <= 1e-12


def test_clamp_default_clips_like_the_reference(lf, taps):
    ref = _oracle(lf, taps, clamp=True)
    out = gpulf.convolve(lf, taps, backend="numpy")
    assert out.min() >= 0 and out.max() <= 1
    assert np.abs(out - ref).max() <= 1e-6


def test_invalid_samples_get_zero_output_and_zero_weight(taps):
    x = np.full((3, 3, 6, 7, 1), 0.5, np.float32)
    w = np.ones((3, 3, 6, 7), np.float32)
    w[:, :, :, :4] = 0  # left part missing everywhere
    x[0, 0, 0, 5] = np.nan  # and one NaN sample
    ref, rw = _oracle(x, taps, w, return_weight=True)
    for name, _ in backends.available():
        out, wout = gpulf.convolve(x, taps, w, backend=name, return_weight=True, clamp=False)
        invalid = ~(rw > gpulf.ops.MIN_WEIGHT)
        assert invalid.any()
        assert np.all(out[invalid] == 0) and np.all(wout[invalid] == 0)
        assert np.abs(out - ref).max() <= 1e-5


def test_taps_that_never_land_give_an_invalid_image(lf):
    far = fir.Taps([[2, 2, 0, 0]], [1.0])
    img, w = gpulf.render_slice(lf, far, (1, 1), backend="numpy", return_weight=True)
    assert np.all(img == 0) and np.all(w == 0)


def test_lightfield_brings_its_weight(lf, taps):
    w = np.random.default_rng(1).uniform(0.5, 1, lf.shape[:4]).astype(np.float32)
    ref = _oracle(lf, taps, w)
    out = gpulf.render_slice(LightField(lf, w), taps, (2, 0), backend="numpy", clamp=False)
    assert np.abs(out - ref[2, 0]).max() <= 1e-6


def test_uint8_input_is_scaled(taps):
    x8 = np.random.default_rng(2).integers(0, 256, (3, 3, 5, 5), dtype=np.uint8)
    ref = _oracle(x8.astype(np.float64) / 255, taps)
    out = gpulf.convolve(x8, taps, backend="numpy", clamp=False)
    assert out.shape == (3, 3, 5, 5)
    assert np.abs(out - ref).max() <= 1e-6


def test_convolve_reports_progress_over_chunks(lf, taps, monkeypatch):
    seen = []

    def record(iterable, total=None, desc="", unit=""):
        seen.append((total, desc))
        return iterable

    monkeypatch.setattr(base, "progress", record)
    monkeypatch.setattr(base, "_WORK_PER_CHUNK", 1)
    monkeypatch.setattr(base, "_WORK_PER_CHUNK_GPU", 1)
    gpulf.convolve(lf, taps, backend="numpy")
    assert seen == [(9, "convolve (numpy)")]


# --- argument checks, before any work ---------------------------------------------------------


@pytest.mark.parametrize(
    "call, error, message",
    [
        (lambda lf, t: gpulf.render_slice(lf[0, 0], t, backend="numpy"), ParameterError, "lf must have 4 .* or 5"),
        (lambda lf, t: gpulf.render_slice(lf, t, (3, 0), backend="numpy"), ParameterError, r"view\[0\] must be in \[0, 2\], got 3"),
        (lambda lf, t: gpulf.render_slice(lf, t, (0, -1), backend="numpy"), ParameterError, r"view\[1\] must be in \[0, 2\]"),
        (lambda lf, t: gpulf.render_slice(lf, t, 4, backend="numpy"), ParameterTypeError, "view must be a pair"),
        (lambda lf, t: gpulf.render_slice(lf, t, weight=np.ones((3, 3, 6)), backend="numpy"), ParameterError,
         r"weight must have shape \(Nt, Ns, Nv, Nu\) = \(3, 3, 6, 7\), got \(3, 3, 6\)"),
        (lambda lf, t: gpulf.convolve(lf, t, np.full((3, 3, 6, 7), 2.0), backend="numpy"), ParameterError,
         r"weight values must be in \[0, 1\]"),
        (lambda lf, t: gpulf.convolve(lf, t.offsets, backend="numpy"), ParameterTypeError, "taps must be gpulf.fir.Taps"),
        (lambda lf, t: gpulf.convolve(lf, t, backend="numpy", precision="half"), ParameterError, "precision must be one of"),
        (lambda lf, t: gpulf.convolve(lf, t, backend="numpy", min_weight=-1), ParameterError, r"min_weight must be in \[0, inf\)"),
        (lambda lf, t: gpulf.convolve(lf, t, backend="numpy", clamp="yes"), ParameterTypeError, "clamp must be True or False"),
        (lambda lf, t: gpulf.convolve(lf, t, backend="gpu"), ParameterError, "unknown backend 'gpu'"),
        (lambda lf, t: gpulf.shift_sum(lf, "1", backend="numpy"), ParameterTypeError, "slope must be a real number"),
        (lambda lf, t: gpulf.shift_sum(lf, 0.5, extrapolate="wrap", backend="numpy"), ParameterError, "extrapolate must be one of"),
    ],
)
def test_bad_arguments(lf, taps, call, error, message):
    with pytest.raises(error, match=message):
        call(lf, taps)


@pytest.mark.parametrize("name", [n for n, _ in backends.available()])
def test_half_precision_taps_are_the_half_rounded_weights(lf, taps, name):
    """taps_precision="float16": each weight scaled by the power of two that puts the largest
    in [2^14, 2^15), rounded to binary16 and scaled back; the output is the FFT oracle's for
    those weights, and differs from float32 taps by at most the rounding of the weights."""
    w = taps.weights.astype(np.float64)
    shift = 14 - int(np.floor(np.log2(np.abs(w).max())))
    w16 = np.ldexp(np.ldexp(w, shift).astype(np.float16).astype(np.float64), -shift)
    assert np.any(w16 != w) and np.all(np.abs(w16 - w) <= 2.0**-11 * np.abs(w) + 2.0**(-shift - 25))
    half = fir.Taps(taps.offsets[w16 != 0], w16[w16 != 0])
    out = gpulf.convolve(lf, taps, backend=name, clamp=False, taps_precision="float16")
    assert np.abs(out - _oracle(lf, half)).max() <= 2e-6
    one = gpulf.render_slice(lf, taps, (2, 0), backend=name, clamp=False, taps_precision="float16")
    assert np.abs(one - _oracle(lf, half)[2, 0]).max() <= 2e-6
    assert np.abs(out - _oracle(lf, taps)).max() <= 1e-3


def test_half_precision_taps_are_a_spatial_option(lf, taps):
    with pytest.raises(ParameterError, match="taps_precision must be one of"):
        gpulf.render_slice(lf, taps, backend="numpy", taps_precision="int8")
    pb = design.passband("hyperfan", slope1=0, slope2=1, bw=0.1)
    with pytest.raises(ParameterError, match="taps_precision apply to the spatial method"):
        gpulf.render_slice(lf, pb, method="fft", taps_precision="float16")


def test_double_precision_needs_numpy(lf, taps):
    for name, _ in backends.available():
        if name != "numpy":
            with pytest.raises(ParameterError, match=f"precision='double' is not supported by the {name} backend"):
                gpulf.render_slice(lf, taps, backend=name, precision="double")


# --- gpulf render ---------------------------------------------------------------------------


@pytest.fixture()
def scene(tmp_path, lf, monkeypatch):
    from gpulf import progress

    monkeypatch.setattr(progress, "_QUIET", [False])  # main(--quiet) sets it process-wide
    path = tmp_path / "scene.npz"
    io.write(path, lf)
    return path


def _expected_png(lf, taps, view, keep):
    kept = taps.keep(fraction=keep)
    img = np.clip(_oracle(lf, kept)[view], 0, 1)
    return np.round(io.srgb_encode(img) * 255).astype(np.int64)


def test_cli_render_designs_saves_and_reloads_taps(tmp_path, scene, lf, taps, capsys):
    out, tapfile = tmp_path / "out.png", tmp_path / "taps.npz"
    argv = ["render", str(scene), str(out), "--hyperfan", "0", "1", "--bw", "0.1", "--pad", "5", "5", "64", "64",
            "--view", "2", "1", "--keep", "0.05", "--taps", str(tapfile), "--backend", "numpy"]
    assert main(argv) == 0
    summary = capsys.readouterr().err
    assert "gpulf render: view (2, 1)" in summary and f"of {len(taps)} taps" in summary and "numpy on cpu" in summary
    assert tapfile.exists() and len(fir.Taps.load(tapfile)) == len(taps)
    png = io.read_image(out).astype(np.int64)
    assert png.shape == (6, 7, 3)
    assert np.abs(png - _expected_png(lf, taps, (2, 1), 0.05)).max() <= 1

    # the saved taps are loaded on the next run; a passband option then is refused
    out2 = tmp_path / "again.png"
    for name, _ in backends.available():
        assert main(["--quiet", "render", str(scene), str(out2), "--taps", str(tapfile), "--view", "2", "1",
                     "--keep", "0.05", "--backend", name]) == 0
        assert "gpulf render:" not in capsys.readouterr().err
        assert np.abs(io.read_image(out2).astype(np.int64) - png).max() <= 1
    assert main(["render", str(scene), str(out2), "--taps", str(tapfile), "--plane", "1"]) == 2
    assert "exists and is loaded" in capsys.readouterr().err


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--view", "3", "0"], r"view\[0\] must be in \[0, 2\], got 3"),
        (["--pad", "5", "5"], "--pad takes 1 or 4 integers"),
        ([], "choose a passband"),
        (["--hyperfan", "0", "1", "--pad", "5", "5", "16", "16"], "pad=.* is too small for this passband"),
    ],
)
def test_cli_render_usage_errors(tmp_path, scene, capsys, extra, message):
    if "--pad" in extra and "--hyperfan" not in extra:
        extra = ["--hyperfan", "0", "1", *extra]
    assert main(["render", str(scene), str(tmp_path / "x.png"), "--backend", "numpy", *extra]) == 2
    assert __import__("re").search(message, capsys.readouterr().err)


def test_cli_render_keep_parses_fraction_or_count(tmp_path, scene, capsys):
    from gpulf.cli.render import _keep

    assert _keep("0.05") == 0.05 and _keep("300") == 300
    assert main(["render", str(scene), str(tmp_path / "x.png"), "--hyperfan", "0", "1", "--bw", "0.1",
                 "--pad", "5", "5", "64", "64", "--keep", "0", "--backend", "numpy"]) == 2
    assert main(["render", str(scene), str(tmp_path / "x.png"), "--hyperfan", "0", "1", "--bw", "0.1",
                 "--pad", "5", "5", "64", "64", "--keep", "300", "--backend", "numpy"]) == 0
    assert "300 of" in capsys.readouterr().err


# --- a light field resident on the device ------------------------------------------------


@pytest.mark.parametrize("name", sorted({b for b, _ in gpulf.backends.available()}))
def test_renderer_reuses_the_upload_and_equals_the_functions(name, monkeypatch):
    from gpulf.ops import Renderer

    rng = np.random.default_rng(5)
    x = rng.random((3, 4, 11, 9, 3)).astype(np.float32)
    x[1, 1, 2, 3, 0] = np.nan
    taps = fir.design(design.passband("hyperfan", slope1=0, slope2=1, bw=0.2), support=(5, 7, 5, 5)).keep(count=300)
    r = Renderer(x, backend=name)
    uploads = []
    monkeypatch.setattr(r.backend, "upload", lambda *a: uploads.append(a))  # a second upload would show
    got = [r.render_slice(taps, view) for view in ((0, 0), (2, 3))] + [r.convolve(taps)]
    assert uploads == []
    monkeypatch.undo()
    for view, g in zip(((0, 0), (2, 3)), got):
        np.testing.assert_allclose(g, gpulf.render_slice(x, taps, view, backend=name), atol=1e-6)
    np.testing.assert_allclose(got[2], gpulf.convolve(x, taps, backend=name), atol=1e-6)
