"""gpulf.pipeline and ``gpulf filter``: one job end to end, checked against the reference."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from gpulf import LightField, design, io, reference
from gpulf.boundary import filter_reference
from gpulf.errors import ParameterError, ParameterTypeError
from gpulf.fir import kernel_support
from gpulf.pipeline import FilterSpec, process, run

PB = design.passband("hyperfan", slope1=0, slope2=1, bw=0.1)


@pytest.fixture(scope="module")
def lf():
    rng = np.random.default_rng(0)
    x = rng.random((3, 4, 20, 18, 3)).astype(np.float32)
    w = (rng.random((3, 4, 20, 18)) > 0.05).astype(np.float32)
    return LightField(x, w, meta={"source": "test"})


def test_spec_validation():
    with pytest.raises(ParameterError, match="exactly one"):
        FilterSpec()
    with pytest.raises(ParameterError, match="exactly one"):
        FilterSpec(passband=PB.to_dict(), auto="hyperfan")
    with pytest.raises(ParameterError, match="method"):
        FilterSpec(passband=PB.to_dict(), method="fast")
    with pytest.raises(ParameterError, match="taps"):
        FilterSpec(passband=PB.to_dict(), taps=-1)
    with pytest.raises(ParameterTypeError, match="slop1"):
        FilterSpec(passband={"kind": "hyperfan", "slop1": 0, "slope2": 1, "bw": 0.1})
    with pytest.raises(ParameterTypeError, match="colour"):
        FilterSpec.from_dict({"passband": PB.to_dict(), "colour": 1})
    spec = FilterSpec(passband=PB.to_dict(), method="hybrid", memory_limit="1GiB")
    assert FilterSpec.from_dict(spec.to_dict()) == spec


@pytest.mark.parametrize("method", ["frequency", "hybrid", "spatial"])
def test_linear_methods_equal_the_reference(lf, method):
    K = kernel_support(PB, lf.views)
    want, wwant = filter_reference(lf.data, PB, lf.weight, support=K, return_weight=True)  # gpulf.filter's
    out, rec = run(lf, FilterSpec(passband=PB.to_dict(), method=method, backend="numpy"))
    np.testing.assert_allclose(out.data, want, atol=1e-5)
    np.testing.assert_allclose(out.weight, wwant, atol=1e-5)
    assert rec["method"].startswith(method) and rec["passband"] == PB.to_dict()
    assert out.meta["source"] == "test" and out.meta["gpulf_filter"] is rec


def test_circular_is_the_toolbox_filter(lf):
    out, rec = run(lf, FilterSpec(passband=PB.to_dict(), method="circular"))
    np.testing.assert_allclose(out.data, reference.filter_fft(lf.data, PB(lf.shape), lf.weight), atol=1e-6)


def test_backscatter_composes_compensation_and_filter(lf):
    from gpulf import backscatter

    spec = FilterSpec(passband=PB.to_dict(), method="circular", backscatter="after", backscatter_sigma=4)
    out, _ = run(lf, spec)
    filt = reference.filter_fft(lf.data, PB(lf.shape), lf.weight)
    want = np.clip(backscatter.compensate(filt, 4), 0, 1)
    ok = out.weight > 0
    np.testing.assert_allclose(out.data[ok], want[ok], atol=1e-5)


def test_process_writes_npz_npy_and_png(lf, tmp_path):
    src = tmp_path / "in.npz"
    io.write(src, lf)
    spec = FilterSpec(passband=PB.to_dict(), method="hybrid")
    rec = process(src, tmp_path / "out.npz", spec)
    back = io.read(tmp_path / "out.npz")
    K = kernel_support(PB, lf.views)
    want, wwant = filter_reference(lf.data, PB, lf.weight, support=K, return_weight=True)
    np.testing.assert_allclose(back.data, want, atol=1e-5)
    assert back.meta["gpulf_filter"]["passband"] == PB.to_dict() and rec["output"].endswith("out.npz")
    process(src, tmp_path / "out.npy", spec)  # streamed block by block into the memmap
    np.testing.assert_allclose(np.load(tmp_path / "out.npy"), want, atol=1e-5)
    np.testing.assert_allclose(np.load(io.weight_path(tmp_path / "out.npy")), wwant, atol=1e-5)
    process(src, tmp_path / "view.png", spec, view=(0, 1))
    img = io.read_image(tmp_path / "view.png")
    expect = np.round(io.srgb_encode(np.clip(want[0, 1], 0, 1)) * 255)
    assert img.shape == (20, 18, 3)
    assert np.abs(img.astype(float) - expect).max() <= 1
    with pytest.raises(ParameterError, match="suffix"):
        process(src, tmp_path / "out.jpg", spec)


@pytest.mark.parametrize("method", ["auto", "frequency", "spatial", "circular"])
def test_every_method_streams_an_npy_with_its_weight(lf, tmp_path, method):
    src = tmp_path / "in.npz"
    io.write(src, lf)
    spec = FilterSpec(passband=PB.to_dict(), method=method, backend="numpy")
    rec = process(src, tmp_path / "out.npy", spec)
    K = kernel_support(PB, lf.views)
    if method == "circular":
        want, wwant = reference.filter_fft(lf.data, PB(lf.shape[:4]), lf.weight, return_weight=True)
    else:  # gpulf.filter's, with its angular boundary
        want, wwant = filter_reference(lf.data, PB, lf.weight, support=K, return_weight=True)
    np.testing.assert_allclose(np.load(tmp_path / "out.npy"), want, atol=1e-4)
    np.testing.assert_allclose(np.load(io.weight_path(tmp_path / "out.npy")), wwant, atol=1e-4)
    assert rec["invalid_fraction"] == pytest.approx(np.mean(wwant <= 0))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.npz", "out.npy", "out.weight.npy"]


def test_an_image_output_filters_only_its_view(lf, tmp_path):
    """A .png/.tif is one view: the plan is a slice's, the spatial method renders only it."""
    src = tmp_path / "in.npz"
    io.write(src, lf)
    spec = FilterSpec(passband=PB.to_dict(), method="spatial", backend="numpy")
    rec = process(src, tmp_path / "v.tif", spec, view=(2, 3))
    K = kernel_support(PB, lf.views)
    want, wwant = filter_reference(lf.data, PB, lf.weight, support=K, return_weight=True)
    np.testing.assert_allclose(io.read_image(tmp_path / "v.tif"), want[2, 3], atol=1e-4)
    assert rec["invalid_fraction"] == pytest.approx(np.mean(wwant[2, 3] <= 0))
    img, _ = run(lf, spec, view=(2, 3))
    np.testing.assert_allclose(img, want[2, 3], atol=1e-4)


def test_old_method_spellings_are_refused_by_name():
    with pytest.raises(ParameterError, match="'spatial-slice' is now called 'spatial'"):
        FilterSpec(passband=PB.to_dict(), method="spatial-slice")


def test_cli_filter_end_to_end(lf, tmp_path):
    src = tmp_path / "in.npz"
    io.write(src, lf)
    p = subprocess.run([sys.executable, "-m", "gpulf", "filter", str(src), str(tmp_path / "o.npz"),
                        "--hyperfan", "0", "1", "--bw", "0.1", "--method", "circular"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    np.testing.assert_allclose(io.read(tmp_path / "o.npz").data, reference.filter_fft(lf.data, PB(lf.shape), lf.weight), atol=1e-6)
    p = subprocess.run([sys.executable, "-m", "gpulf", "filter", str(src), str(tmp_path / "o.npz")],
                       capture_output=True, text=True)
    assert p.returncode == 2 and "choose a passband" in p.stderr
