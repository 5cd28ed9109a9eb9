"""The filtering entry: gpulf.filter and gpulf.plan, against the FFT reference."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest

import gpulf
from gpulf import LightField, design, filtering, fir, planner
from gpulf.cli import main
from gpulf.errors import ParameterError, ParameterTypeError, ResourceError
from gpulf.geometry import Geometry
from gpulf.boundary import filter_reference
from gpulf.reference import filter_fft

HYPERFAN = design.passband("hyperfan", slope1=0, slope2=1, bw=0.08)
K = (9, 9, 15, 15)
SMALL_K = (5, 5, 7, 7)
LINEAR = ("frequency", "hybrid", "spatial")
MEASURE = filtering.rates  # the real one (the fixture below replaces it)


@pytest.fixture(autouse=True)
def fixed_rates(monkeypatch):
    """Deterministic throughputs: the ranking must not depend on a timing."""
    rates = planner.Rates(fft=1e9, host_fft=1e9, stream=1e10, spatial=1e9)
    monkeypatch.setattr(filtering, "rates", lambda engine=None, backend=None, device=None: rates)


@pytest.fixture(scope="module")
def small():
    rng = np.random.default_rng(3)
    lf = rng.random((3, 3, 24, 20, 3), dtype=np.float32)
    lf[1, 1, 3, 4, 0] = np.nan
    w = (rng.random((3, 3, 24, 20)) > 0.1).astype(np.float32)
    # what the linear methods apply by default: the extension oracle at the default boundary (zero)
    ref, wref = filter_reference(lf, HYPERFAN, w, support=SMALL_K, return_weight=True)
    zero, wzero = filter_fft(lf, HYPERFAN(SMALL_K), w, linear=True, return_weight=True)
    circ, wcirc = filter_fft(lf, HYPERFAN(lf.shape[:4]), w, return_weight=True)
    return lf, w, {"linear": (ref, wref), "zero": (zero, wzero), "circular": (circ, wcirc)}


def _want(refs, method):
    return refs["circular" if method == "circular" else "linear"]


# -- this machine's throughputs ------------------------------------------------------------
def test_rates_are_measured_once_then_read_from_the_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("GPULF_CACHE_DIR", str(tmp_path))
    monkeypatch.setattr(filtering, "_RATES", {})
    r = MEASURE(backend="numpy")
    assert min(r.fft, r.host_fft, r.stream, r.spatial) > 0 and r.spatial_gpu is False
    cached = json.loads((tmp_path / "rates.json").read_text())
    assert len(cached) == 3 and all(v["measured"] <= time.time() for v in cached.values())
    # a new process reads them: it loads no kernel backend to plan a hybrid job
    code = ("import sys, gpulf; from gpulf import filtering; r = filtering.rates(backend='numpy'); "
            "print(r.spatial, 'gpulf.backends.numpy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "GPULF_CACHE_DIR": str(tmp_path)}).stdout.split()
    assert float(out[0]) == r.spatial and out[1] == "False"
    # a stale entry is measured again
    for v in cached.values():
        v["measured"] -= filtering.CACHE_SECONDS + 1
    (tmp_path / "rates.json").write_text(json.dumps(cached))
    monkeypatch.setattr(filtering, "_RATES", {})
    MEASURE(backend="numpy")
    assert all(v["measured"] > time.time() - 600 for v in json.loads((tmp_path / "rates.json").read_text()).values())


# -- gpulf.plan --------------------------------------------------------------------------
def test_plan_takes_arrays_memmaps_lightfields_and_shapes(tmp_path):
    shape = (3, 3, 32, 32, 3)
    mm = np.lib.format.open_memmap(tmp_path / "lf.npy", mode="w+", dtype=np.float32, shape=shape)
    by = {
        "shape": gpulf.plan(shape, HYPERFAN, support=K, memory_limit="1GiB"),
        "array": gpulf.plan(np.zeros(shape, np.float32), HYPERFAN, support=K, memory_limit="1GiB"),
        "memmap": gpulf.plan(mm, HYPERFAN, support=K, memory_limit="1GiB"),
        "lightfield": gpulf.plan(LightField(mm, np.ones(shape[:4], np.float32)), HYPERFAN, support=K,
                                 memory_limit="1GiB"),
    }
    assert {p.shape for p in by.values()} == {shape}
    assert by["shape"]["frequency"].memory == by["array"]["frequency"].memory
    # the frequency method reads a memmap whole: its pages count
    assert by["memmap"]["frequency"].memory - by["array"]["frequency"].memory == mm.nbytes
    # a LightField's weight is a weight: the spatial method reads it too
    assert by["lightfield"]["spatial"].seconds > by["memmap"]["spatial"].seconds


def test_plan_streams_the_spatial_slice_of_a_memmap(tmp_path):
    """A view of a mapped light field is read band by band (gpulf.stream): its estimate holds
    the taps, the view and one band, not the input, so it does not grow with the grid."""
    est = {}
    for n in (3, 9):
        shape = (n, n, 256, 256, 3)
        mm = np.lib.format.open_memmap(tmp_path / f"lf{n}.npy", mode="w+", dtype=np.float32, shape=shape)
        est[n] = gpulf.plan(mm, HYPERFAN, "slice", "1GiB", 500, support=K)["spatial"]
    held = gpulf.plan(np.zeros(shape, np.float32), HYPERFAN, "slice", "1GiB", 500, support=K)["spatial"]
    assert est[9].memory < held.memory
    assert est[3].memory == est[9].memory
    view = 256 * 256 * 3 * 4
    assert view < est[9].memory < 16 * view + planner.BACKEND_BYTES  # a bounded multiple of one view


def test_plan_knows_where_the_output_goes(tmp_path):
    """The hybrid streams into memmaps: told so, the plan finds it fits where held in RAM
    nothing does (the issue's 2 GiB case, scaled down)."""
    shape = (9, 9, 256, 256, 3)
    held = gpulf.plan(shape, HYPERFAN, "full", "40MiB", support=K, return_weight=True)
    streamed = gpulf.plan(shape, HYPERFAN, "full", "40MiB", support=K, out=tmp_path / "o.npy",
                          weight_out=tmp_path / "o.weight.npy")
    assert held.recommended is None and held.output_in_memory
    assert streamed.recommended == "hybrid" and not streamed.output_in_memory
    assert held["hybrid"].memory >= 4 * (math.prod(shape) + math.prod(shape[:4]))  # the output and weight
    assert streamed["hybrid"].memory <= 40 * 2**20


def test_plan_default_support_and_argument_errors():
    p = gpulf.plan((3, 3, 16, 16), HYPERFAN, memory_limit="1GiB")
    assert p.support == fir.kernel_support(HYPERFAN, (3, 3))
    with pytest.raises(ParameterTypeError, match="filter must be a callable"):
        gpulf.plan((3, 3, 8, 8))
    with pytest.raises(ParameterError, match=r"lf_shape\[2\]"):
        gpulf.plan((3, 3, 0, 8), HYPERFAN)
    with pytest.raises(ParameterError, match="lf_shape must have 4"):
        gpulf.plan((3, 3, 8), HYPERFAN)


# -- gpulf.filter ----------------------------------------------------------------------
@pytest.mark.parametrize("method", ["auto", *planner.METHODS])
def test_every_method_equals_the_reference(small, method):
    lf, w, refs = small
    got, wgot, info = gpulf.filter(lf, HYPERFAN, method, "1GiB", weight=w, support=SMALL_K, return_weight=True,
                                   return_info=True)
    want, wwant = _want(refs, method)
    tol = 1e-4 if info["method"] == "spatial" else 1e-5  # float32 sums of 1225 taps
    np.testing.assert_allclose(got, want, atol=tol)
    np.testing.assert_allclose(wgot, wwant, atol=tol)
    assert info["method"] == (method if method != "auto" else info["method"]) and info["support"] == SMALL_K
    assert "| circular |" in info["plan"]


@pytest.mark.parametrize("method", LINEAR)
def test_zero_boundary_is_the_zero_padded_linear_filter(small, method):
    """``boundary="zero"``: the plain linear convolution (DESIGN.md), every linear method,
    whole and one view."""
    lf, w, refs = small
    want, wwant = refs["zero"]
    got, wgot = gpulf.filter(lf, HYPERFAN, method, "1GiB", weight=w, support=SMALL_K, return_weight=True,
                             boundary="zero")
    np.testing.assert_allclose(got, want, atol=1e-4)
    np.testing.assert_allclose(wgot, wwant, atol=1e-4)
    img = gpulf.filter(lf, HYPERFAN, method, "1GiB", weight=w, support=SMALL_K, view=(0, 2), boundary="zero")
    np.testing.assert_allclose(img, want[0, 2], atol=1e-4)


@pytest.mark.parametrize("method", LINEAR)
def test_one_view_with_the_boundary_is_that_view_of_the_whole(small, method, tmp_path):
    lf, w, refs = small
    want, wwant = refs["linear"]
    img, wimg = gpulf.filter(lf, HYPERFAN, method, "1GiB", weight=w, support=SMALL_K, view=(2, 0),
                             return_weight=True)
    np.testing.assert_allclose(img, want[2, 0], atol=1e-4)
    np.testing.assert_allclose(wimg, wwant[2, 0], atol=1e-4)
    # a memmap in and out: the extension goes to temporary files, removed after
    mm = np.lib.format.open_memmap(tmp_path / "in.npy", mode="w+", dtype=np.float32, shape=lf.shape)
    mm[...] = np.nan_to_num(lf)
    mm.flush()
    x = np.load(tmp_path / "in.npy", mmap_mode="r")
    ref = filter_reference(x, HYPERFAN, w, support=SMALL_K)
    got = gpulf.filter(x, HYPERFAN, method, "1GiB", weight=w, support=SMALL_K, out=tmp_path / "out.npy")
    np.testing.assert_allclose(np.load(tmp_path / "out.npy"), ref, atol=1e-4)
    assert isinstance(got, np.memmap) and sorted(p.name for p in tmp_path.iterdir()) == ["in.npy", "out.npy"]


def test_the_plan_counts_the_extension(small):
    lf, _, _ = small
    zero = gpulf.plan(lf, HYPERFAN, "full", "1GiB", support=SMALL_K)  # the default
    slope = gpulf.plan(lf, HYPERFAN, "full", "1GiB", support=SMALL_K, boundary="slope")
    # slope 0.5 at the centre of the fan: 2 views on each side, and ceil(0.5 (2 2 - 1)) = 2 pixels
    ext = 4 * 7 * 7 * 28 * 24 * 4  # float32, (C + 1) channels
    for m in ("frequency", "hybrid"):
        assert slope[m].memory >= zero[m].memory + ext and slope[m].params["extended"] == (7, 7, 28, 24)
    assert slope["spatial"].memory == zero["spatial"].memory  # folded taps, no extension


def test_circular_refuses_a_boundary(small):
    lf, _, _ = small
    with pytest.raises(ParameterError, match="boundary='slope' applies to the linear methods"):
        gpulf.filter(lf, HYPERFAN, "circular", boundary="slope")


@pytest.mark.parametrize("method", planner.METHODS)
def test_a_lightfield_in_gives_a_lightfield_out(small, method):
    lf, w, refs = small
    geo = Geometry(spacing=0.1, focal=0.05, pitch=1e-5)
    src = LightField(lf, w, geo, {"source": "test"})
    res = gpulf.filter(src, HYPERFAN, method, "1GiB", support=SMALL_K)
    want, wwant = _want(refs, method)
    assert isinstance(res, LightField)
    assert res.geometry is geo and res.meta == {"source": "test"} and res.meta is not src.meta
    tol = 1e-4 if method == "spatial" else 1e-5
    np.testing.assert_allclose(res.data, want, atol=tol)
    np.testing.assert_allclose(res.weight, wwant, atol=tol)
    assert np.array_equal(src.weight, w)  # the input is untouched


@pytest.mark.parametrize("method", ["auto", *planner.METHODS])
def test_one_view_is_the_view_of_the_whole(small, method):
    lf, w, refs = small
    want, wwant = _want(refs, method)
    got, wgot = gpulf.filter(LightField(lf, w), HYPERFAN, method, "1GiB", support=SMALL_K, view=(1, 2),
                             return_weight=True)
    assert got.shape == (24, 20, 3) and wgot.shape == (24, 20)
    np.testing.assert_allclose(got, want[1, 2], atol=1e-4)
    np.testing.assert_allclose(wgot, wwant[1, 2], atol=1e-4)


def test_a_view_plans_a_slice(small):
    lf, _, _ = small
    _, info = gpulf.filter(lf, HYPERFAN, "spatial", "1GiB", support=SMALL_K, view=(0, 0), return_info=True)
    assert info["estimate"]["params"]["output"] == "slice"


@pytest.mark.parametrize("method", LINEAR + ("circular",))
def test_out_and_weight_out_are_written_atomically(small, tmp_path, method):
    lf, w, refs = small
    want, wwant = _want(refs, method)
    got, wgot = gpulf.filter(lf, HYPERFAN, method, "1GiB", weight=w, support=SMALL_K, out=tmp_path / "o.npy",
                             weight_out=tmp_path / "w.npy", return_weight=True)
    assert isinstance(got, np.memmap) and isinstance(wgot, np.memmap)
    np.testing.assert_allclose(np.load(tmp_path / "o.npy"), want, atol=1e-4)
    np.testing.assert_allclose(np.load(tmp_path / "w.npy"), wwant, atol=1e-4)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.npy", "w.npy"]


def test_a_lightfield_streamed_to_memmaps(small, tmp_path):
    lf, w, refs = small
    res = gpulf.filter(LightField(lf, w), HYPERFAN, "hybrid", "1GiB", support=SMALL_K, out=tmp_path / "o.npy",
                       weight_out=tmp_path / "w.npy")
    assert isinstance(res.data, np.memmap) and isinstance(res.weight, np.memmap)
    np.testing.assert_allclose(res.weight, refs["linear"][1], atol=1e-5)


def test_a_4d_light_field_keeps_no_channel_axis(small):
    lf, w, refs = small
    for method in planner.METHODS:
        got = gpulf.filter(lf[..., 1], HYPERFAN, method, "1GiB", support=SMALL_K)
        assert got.shape == lf.shape[:4], method


def test_unnormalised_filtering_never_picks_spatial(small):
    lf, _, _ = small
    p = gpulf.plan(lf, HYPERFAN, "full", "1GiB", support=SMALL_K, normalize=False)
    assert not p["spatial"].fits and p.recommended in ("frequency", "hybrid")
    with pytest.raises(ParameterError, match="'spatial' always normalises"):
        gpulf.filter(lf, HYPERFAN, "spatial", "1GiB", support=SMALL_K, normalize=False)


def test_double_precision_never_picks_the_float32_kernels(small):
    lf, _, _ = small
    ref = filter_reference(lf, HYPERFAN, support=SMALL_K)
    for out in ("slice", "full"):
        p = gpulf.plan(lf, HYPERFAN, out, "1GiB", support=SMALL_K, precision="double")
        assert not p["spatial"].fits and p.recommended in ("frequency", "hybrid")
    with pytest.raises(ParameterError, match="'spatial' computes in float32 only"):
        gpulf.filter(lf, HYPERFAN, "spatial", "1GiB", support=SMALL_K, precision="double")
    y = gpulf.filter(lf, HYPERFAN, memory_limit="1GiB", support=SMALL_K, precision="double")
    assert y.dtype == np.float64 and np.abs(y - ref).max() <= 1e-5  # ref: float32 reference


def test_taps_for_is_the_kernel():
    taps = filtering.taps_for(HYPERFAN, (3, 5, 5, 7))
    kernel, origin = fir.design_kernel(HYPERFAN, (3, 5, 5, 7))
    dense, o = taps.to_kernel(np.float32)
    assert o == origin and np.array_equal(dense, kernel)
    assert len(filtering.taps_for(HYPERFAN, (3, 5, 5, 7), 0.1)) == math.ceil(0.1 * 3 * 5 * 5 * 7)


def test_filter_refuses_before_any_work():
    calls = []

    def b(shape):  # a passband that counts its builds
        calls.append(shape)
        return HYPERFAN(shape)

    lf = np.zeros((9, 9, 128, 128, 3), np.float32)
    with pytest.raises(ResourceError, match="no method fits"):
        gpulf.filter(lf, b, memory_limit="1MiB", support=K)
    with pytest.raises(ResourceError, match="method 'frequency' needs about"):
        gpulf.filter(lf, b, "frequency", memory_limit="20MiB", support=K)
    with pytest.raises(ResourceError, match="method 'circular' needs about"):
        gpulf.filter(lf, b, "circular", memory_limit="20MiB", support=K)
    assert calls == []


def test_filter_argument_errors(small):
    lf, _, _ = small
    with pytest.raises(ParameterError, match="method must be one of auto, frequency, hybrid, spatial, circular"):
        gpulf.filter(lf, HYPERFAN, "fastest")
    with pytest.raises(ParameterError, match="'spatial-full' is now called 'spatial'"):
        gpulf.filter(lf, HYPERFAN, "spatial-full")
    with pytest.raises(ParameterTypeError, match="filter must be a callable"):
        gpulf.filter(lf, "hyperfan")
    with pytest.raises(ParameterError, match=r"view\[1\]"):
        gpulf.filter(lf, HYPERFAN, view=(0, 3))
    with pytest.raises(ParameterError, match="weight_out must be an array or a path ending in .npy"):
        gpulf.filter(lf, HYPERFAN, weight_out="w.tif")
    with pytest.raises(ParameterError, match="weight must have shape"):
        gpulf.filter(lf, HYPERFAN, weight=np.ones((3, 3, 24, 19)))


# -- gpulf plan --------------------------------------------------------------------------
def test_cli_plan_prints_the_table(capsys):
    rc = main(["plan", "9x9x64x64x3", "--hyperfan", "0", "1", "--bw", "0.08", "--memory-limit", "1GiB",
               "--support", "9", "9", "15", "15", "--taps", "300"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "| spatial |" in out and "| circular |" in out and "recommended:" in out and "memory limit 1.00 GiB" in out


def test_cli_plan_json_and_files(capsys, tmp_path):
    np.save(tmp_path / "lf.npy", np.zeros((3, 3, 16, 16, 1), np.float32))
    rc = main(["plan", str(tmp_path / "lf.npy"), "--hyperfan", "0", "1", "--output", "full", "--json",
               "--support", "5", "5", "7", "7"])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["shape"] == [3, 3, 16, 16, 1] and d["output"] == "full"
    assert [e["method"] for e in d["estimates"]] == list(planner.METHODS)


def test_cli_plan_out_npy_streams(capsys):
    args = ["plan", "9x9x256x256x3", "--hyperfan", "0", "1", "--output", "full", "--memory-limit", "40MiB",
            "--support", "9", "9", "15", "15"]
    assert main(args) == 1
    assert "no method fits" in capsys.readouterr().out
    assert main([*args, "--out", "result.npy"]) == 0
    out = capsys.readouterr().out
    assert "recommended: hybrid" in out and "to a memmap" in out


def test_cli_plan_errors(capsys):
    assert main(["plan", "9x9x64x64", "--hyperfan", "0", "1", "--memory-limit", "1KiB",
                 "--support", "9", "9", "15", "15"]) == 1
    assert "no method fits" in capsys.readouterr().out
    assert main(["plan", "9x9x64", "--hyperfan", "0", "1"]) == 1
    assert "no such light field file" in capsys.readouterr().err
    assert main(["plan", "9x9x64x64", "--hyperfan", "0", "1", "--memory-limit", "much"]) == 2
    assert main(["plan", "9x9x64x64", "--hyperfan", "0", "1", "--taps", "x", "--support", "3", "3", "3", "3"]) == 2
