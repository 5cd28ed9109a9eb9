"""The compute backends: discovery, selection, and every backend's kernels against the
float64 FFT oracle (gpulf.reference.convolve_fft with the same taps)."""

from __future__ import annotations

import functools
import os

import numpy as np
import pytest

import gpulf
from gpulf import backends, design, fir, reference
from gpulf.backends import base
from gpulf.errors import (
    BackendError,
    MissingDependencyError,
    ParameterError,
    ParameterTypeError,
)

from ._synth import shift_sum_oracle

PAIRS = backends.available()
IDS = [f"{b}:{d.split()[0]}" for b, d in PAIRS]


def _device_index(name: str, label: str) -> int:
    return [d for b, d in PAIRS if b == name].index(label)


@pytest.fixture(params=PAIRS, ids=IDS)
def be(request):
    name, label = request.param
    return backends.get(name, _device_index(name, label))


@functools.lru_cache(maxsize=None)
def hyperfan_taps(nt: int, ns: int) -> fir.Taps:
    """All taps of a hyperfan designed for an (nt, ns) camera grid (both signs, asymmetric
    in the slopes 0..1)."""
    return fir.design(lambda sh: design.hyperfan(sh, 0, 1, 0.1), pad=(2 * nt - 1, 2 * ns - 1, 64, 64), views=(nt, ns))


def make_input(shape, seed: int, weighted: bool):
    """Samples in [0, 1] with 5 % NaN samples; with ``weighted`` also a weight in [0.5, 1]
    with 5 % zeros."""
    rng = np.random.default_rng(seed)
    lf = rng.random(shape, dtype=np.float32)
    flat = lf.reshape(-1, shape[-1])
    flat[rng.choice(flat.shape[0], flat.shape[0] // 20, replace=False), -1] = np.nan
    if not weighted:
        return lf, None
    w = rng.uniform(0.5, 1.0, shape[:4]).astype(np.float32)
    w.ravel()[rng.choice(w.size, w.size // 20, replace=False)] = 0
    return lf, w


def oracle(lf, taps, w):
    k, origin = taps.to_kernel()
    return reference.convolve_fft(lf.astype(np.float64), k, origin, w, return_weight=True)


# --- discovery and selection ------------------------------------------------------------------


def test_available_lists_pairs_and_numpy():
    assert ("numpy", "cpu") in PAIRS
    assert all(b in backends.names() for b, _ in PAIRS)
    assert backends.available() == PAIRS  # cached, stable


REQUIRED = [n.strip() for n in os.environ.get("GPULF_REQUIRE_BACKENDS", "").split(",") if n.strip()]


@pytest.mark.parametrize("name", REQUIRED or ["(none required)"])
def test_required_backends_present_and_running(name):
    """CI sets GPULF_REQUIRE_BACKENDS=opencl,warp: then a missing backend FAILS here, and
    each one must have compiled and run its kernel to match the oracle."""
    if not REQUIRED:
        return
    assert name in backends.names(), f"GPULF_REQUIRE_BACKENDS names unknown backend {name!r}"
    found = [d for b, d in PAIRS if b == name]
    assert found, f"required backend {name!r} is not usable here; available: {PAIRS}"
    if name == "warp":
        assert "cpu" in found, f"Warp's CPU device is required, found {found}"
    be = backends.get(name, "cpu" if name == "warp" else None)
    assert be.name == name
    lf, _ = make_input((3, 3, 6, 5, 1), 11, False)
    taps = hyperfan_taps(3, 3)
    ref, _ = oracle(lf, taps, None)
    out = gpulf.render_slice(lf, taps, (1, 1), backend=be, clamp=False)
    assert np.abs(out - ref[1, 1]).max() <= 1e-5
    if name == "opencl":
        from gpulf.backends import opencl

        assert any(key[0] is be.context for key in opencl._PROGRAMS), "no OpenCL program was built"
    if name == "warp":
        from gpulf.backends import warp

        assert warp._gather_kernel.cache_info().currsize > 0, "no Warp kernel was made"


def test_get_default_order(monkeypatch):
    monkeypatch.delenv("GPULF_BACKEND", raising=False)
    monkeypatch.delenv("GPULF_DEVICE", raising=False)
    assert backends.get().name == PAIRS[0][0]  # opencl, else warp, else numpy
    order = [n for n in ("opencl", "warp", "numpy") if any(b == n for b, _ in PAIRS)]
    assert PAIRS[0][0] == order[0]


def test_get_by_environment(monkeypatch):
    monkeypatch.setenv("GPULF_BACKEND", "numpy")
    assert backends.get().name == "numpy"
    monkeypatch.setenv("GPULF_DEVICE", "0")
    assert backends.get().label == "cpu"
    monkeypatch.setenv("GPULF_BACKEND", "nosuch")
    with pytest.raises(ParameterError, match="unknown backend 'nosuch'.*opencl, warp, numpy"):
        backends.get()


def test_get_device_by_index_and_substring(be):
    assert backends.get(be.name, 0) is backends.get(be.name, None)
    assert backends.get(be.name, be.label[:3].upper()) is backends.get(be.name, be.label[:3])
    assert backends.get(be) is be


def test_unknown_backend_and_device_list_what_exists():
    with pytest.raises(ParameterError, match="known backends are opencl, warp, numpy"):
        backends.get("cuda")
    with pytest.raises(ParameterError, match=r"no device matching 'tpu' for backend 'numpy': devices are \[0\] cpu"):
        backends.get("numpy", "tpu")
    with pytest.raises(ParameterError, match="device index 3 is out of range"):
        backends.get("numpy", 3)
    with pytest.raises(ParameterTypeError):
        backends.get("numpy", 1.5)


@pytest.mark.parametrize("name, module, extra", [("opencl", "opencl", "opencl"), ("warp", "warp", "warp")])
def test_missing_extra(monkeypatch, name, module, extra):
    mod = __import__(f"gpulf.backends.{module}", fromlist=["x"])
    monkeypatch.setattr(mod, "cl" if name == "opencl" else "wp", None)
    monkeypatch.setattr(backends, "_DEVICES", {})
    monkeypatch.setattr(backends, "_INSTANCES", {})
    with pytest.raises(MissingDependencyError, match=rf"gpulf\[{extra}\]"):
        backends.get(name)
    assert all(b != name for b, _ in backends.available())


def test_kernel_dir_holds_sources():
    folder = backends.kernel_dir()
    assert {"convolve.cl", "shift_sum.cl", "compensated.cl"} <= {p.name for p in folder.glob("*.cl")}


# --- kernels against the oracle -----------------------------------------------------------------

SHAPES = [(3, 4, 7, 8, 3), (3, 3, 6, 5, 1)]  # odd and even sizes, 3 and 1 channels


@pytest.mark.parametrize("shape", SHAPES, ids=["3x4x7x8x3", "3x3x6x5x1"])
@pytest.mark.parametrize("weighted", [False, True], ids=["W=1", "weighted"])
def test_convolve_and_slice_match_fft_oracle(be, shape, weighted):
    lf, w = make_input(shape, 1, weighted)
    taps = hyperfan_taps(*shape[:2])
    ref, rw = oracle(lf, taps, w)
    out, wout = gpulf.convolve(lf, taps, w, backend=be, clamp=False, return_weight=True)
    assert out.shape == lf.shape and out.dtype == np.float32
    assert np.abs(out - ref).max() <= 1e-5
    assert np.abs(wout - rw).max() <= 1e-5
    for view in [(0, 0), (shape[0] - 1, shape[1] - 1), (1, 2)]:
        img, wimg = gpulf.render_slice(lf, taps, view, w, backend=be, clamp=False, return_weight=True)
        assert img.shape == shape[2:]
        assert np.abs(img - ref[view]).max() <= 1e-5
        assert np.abs(wimg - rw[view]).max() <= 1e-5


def test_slice_equals_the_same_view_of_convolve(be):
    lf, w = make_input((3, 4, 7, 8, 3), 2, True)
    taps = hyperfan_taps(3, 4).keep(fraction=0.3)
    full = gpulf.convolve(lf, taps, w, backend=be)
    for t in range(3):
        for s in range(4):
            # bit for bit with Kahan per term; blocked accumulation groups the taps differently
            # (a slice drops the taps that miss its view first), so then to float32 round-off
            if be.block == 1:
                np.testing.assert_array_equal(gpulf.render_slice(lf, taps, (t, s), w, backend=be), full[t, s])
            else:
                np.testing.assert_allclose(gpulf.render_slice(lf, taps, (t, s), w, backend=be), full[t, s], atol=2e-6)


def test_random_asymmetric_taps_4d_input(be):
    rng = np.random.default_rng(3)
    lf = rng.random((2, 3, 9, 6), dtype=np.float32)  # 4D: no channel axis
    grid = np.stack(np.meshgrid(*(np.arange(-n + 1, n) for n in (2, 3, 9, 6)), indexing="ij"), -1).reshape(-1, 4)
    off = grid[rng.choice(len(grid), 300, replace=False)]
    taps = fir.Taps(off, rng.uniform(-0.3, 1.0, 300))  # both signs, weight sums well above 0
    ref, rw = oracle(lf, taps, None)
    assert rw.min() > 1.0
    out, wout = gpulf.convolve(lf, taps, backend=be, clamp=False, return_weight=True)
    assert out.shape == lf.shape
    assert np.abs(out - ref).max() <= 1e-5
    assert np.abs(wout - rw).max() <= 1e-5
    img = gpulf.render_slice(lf, taps, (1, 0), backend=be, clamp=False)
    assert img.shape == (9, 6)
    assert np.abs(img - ref[1, 0]).max() <= 1e-5


def test_chunked_views_match_oracle(be, monkeypatch):
    monkeypatch.setattr(base, "_WORK_PER_CHUNK", 1)  # one view per launch
    monkeypatch.setattr(base, "_WORK_PER_CHUNK_GPU", 1)
    lf, w = make_input((3, 4, 7, 8, 3), 4, True)
    taps = hyperfan_taps(3, 4).keep(fraction=0.2)
    job, _ = base.plan_gather(lf, taps, w, be, slice_only=False)
    assert len(job.chunks) == 12
    ref, _ = oracle(lf, taps, w)
    assert np.abs(gpulf.convolve(lf, taps, w, backend=be, clamp=False) - ref).max() <= 1e-5


def test_opencl_tap_chunks_carry_the_compensation_exactly(monkeypatch):
    """Taps split over many __constant chunks give bit-identical sums: the Kahan state is
    carried unchanged between launches. On the hard 40,000-tap sum (413 chunks) those sums
    are also the compensated ones, 100 times closer to the exact value than plain float32
    accumulation: without the compensation, chunked and whole would agree as well."""
    from gpulf.backends import opencl

    be = _opencl_backend()
    lf, w = make_input((3, 4, 7, 8, 3), 5, True)
    taps = hyperfan_taps(3, 4)
    monkeypatch.setattr(be, "block", 1)  # blocks of plain sums restart at each chunk
    whole = gpulf.convolve(lf, taps, w, backend=be, clamp=False)
    hard, hard_taps, y, *_ = _hard_sum()
    hard_whole = gpulf.render_slice(hard, hard_taps, (2, 2), backend=be, clamp=False, min_weight=0)
    monkeypatch.setattr(opencl, "_MAX_CHUNK_TAPS", 97)
    np.testing.assert_array_equal(gpulf.convolve(lf, taps, w, backend=be, clamp=False), whole)
    hard_chunked = gpulf.render_slice(hard, hard_taps, (2, 2), backend=be, clamp=False, min_weight=0)
    np.testing.assert_array_equal(hard_chunked, hard_whole)
    centre = [(v, u) for v in range(20, 24) for u in range(20, 24)]
    naive = max(abs(_naive_float32(hard, hard_taps, v, u)[0] - y[v, u]) for v, u in centre)
    ours = max(abs(hard_chunked[v, u] - y[v, u]) for v, u in centre)
    assert ours * 100 < naive, (ours, naive)


def _opencl_backend():
    if not any(b == "opencl" for b, _ in PAIRS):
        pytest.skip("no OpenCL device")
    return backends.get("opencl")


@pytest.mark.parametrize("shape", [(3, 4, 7, 21, 3), (3, 3, 9, 5, 1), (2, 3, 4, 3, 2), (3, 3, 5, 17, 4)],
                         ids=["Nu21-C3", "Nu5-C1", "Nu3-C2", "Nu17-C4"])
@pytest.mark.parametrize("weighted", [False, True], ids=["W=1", "weighted"])
@pytest.mark.parametrize("block", [1, 16])
def test_opencl_one_and_eight_column_kernels_are_bit_identical(shape, weighted, block, monkeypatch):
    """convolve_views_u8 adds the same terms in the same order as convolve_views, with the
    columns past the image edge (Nu not a multiple of 8, or under 8) left untouched, also
    when the taps take several __constant chunks; and both agree with the FFT oracle."""
    from gpulf.backends import opencl

    be = _opencl_backend()
    lf, w = make_input(shape, 11, weighted)
    taps = hyperfan_taps(*shape[:2])
    monkeypatch.setattr(be, "block", block)
    outs = {}
    for chunk in (opencl._MAX_CHUNK_TAPS, 61):
        monkeypatch.setattr(opencl, "_MAX_CHUNK_TAPS", chunk)
        for lanes in (1, 8):
            monkeypatch.setattr(be, "lanes", lanes)
            outs[chunk, lanes] = gpulf.convolve(lf, taps, w, backend=be, clamp=False, return_weight=True)
    # blocks restart at each chunk: chunking keeps the sums bit for bit only for block 1
    same = list(outs) if block == 1 else [[k for k in outs if k[0] == c] for c in (opencl._MAX_CHUNK_TAPS, 61)]
    for group in ([same] if block == 1 else same):
        for key in group[1:]:
            np.testing.assert_array_equal(outs[key][0], outs[group[0]][0], err_msg=str(key))
            np.testing.assert_array_equal(outs[key][1], outs[group[0]][1], err_msg=str(key))
    ref, _ = oracle(lf, taps, w)
    for y, _ in outs.values():
        assert np.abs(y - ref).max() <= 1e-5


def test_opencl_lanes_is_checked(monkeypatch):
    be = _opencl_backend()
    lf, _ = make_input((3, 3, 6, 5, 1), 6, False)
    monkeypatch.setattr(be, "lanes", 4)
    with pytest.raises(ParameterError, match="lanes must be one of"):
        gpulf.render_slice(lf, hyperfan_taps(3, 3), backend=be)


def test_opencl_programs_built_once():
    if not any(b == "opencl" for b, _ in PAIRS):
        pytest.skip("no OpenCL device")
    from gpulf.backends import opencl

    lf, _ = make_input((3, 3, 6, 5, 1), 6, False)
    taps = hyperfan_taps(3, 3)
    gpulf.render_slice(lf, taps, backend="opencl")
    n = len(opencl._PROGRAMS)
    gpulf.render_slice(lf * 0.5, taps, (0, 1), backend="opencl")
    assert len(opencl._PROGRAMS) == n


# --- shift-and-sum ----------------------------------------------------------------------------


@pytest.mark.parametrize("extrapolate", ["none", "nearest"])
@pytest.mark.parametrize("slope", [0.37, (-1.25, 2.0), 40.0])
def test_shift_sum_equals_reference(be, extrapolate, slope):
    lf, w = make_input((3, 4, 7, 8, 3), 7, True)
    ref, rw = shift_sum_oracle(lf, slope, w, extrapolate)  # scipy.ndimage, not gpulf's own
    out, wout = gpulf.shift_sum(lf, slope, w, extrapolate=extrapolate, return_weight=True, backend=be)
    assert out.shape == ref.shape and out.dtype == np.float32
    assert np.abs(out - ref).max() <= 1e-5
    assert np.abs(wout - rw).max() <= 1e-5


def test_shift_sum_4d_unweighted_clamped(be):
    lf, _ = make_input((4, 3, 6, 9, 1), 8, False)
    lf4 = lf[..., 0]
    ref = np.clip(shift_sum_oracle(lf4, 0.8)[0][..., 0], 0, 1)
    out = gpulf.shift_sum(lf4, 0.8, clamp=True, backend=be)
    assert out.shape == (6, 9)
    assert np.abs(out - ref).max() <= 1e-5


# --- the float32 accumulation bound at K = 40,000 taps ---------------------------------------------


@functools.lru_cache(maxsize=None)
def _hard_sum():
    """40,000 taps of both signs, all positive first in storage order and all negative
    after, so the partial sums grow large: the hard case for float32 accumulation."""
    rng = np.random.default_rng(7)
    k = 40_000
    grid = np.stack(np.meshgrid(np.arange(-2, 3), np.arange(-2, 3), np.arange(-20, 21), np.arange(-20, 21),
                                indexing="ij"), -1).reshape(-1, 4)
    off = grid[np.sort(rng.choice(len(grid), k, replace=False))]
    w = np.where(np.arange(k) < k // 2, 1.0, -1.0) * rng.uniform(0.5, 1.5, k)
    w[k // 2] += 1.0
    taps = fir.Taps(off, w)
    assert np.all(np.diff(np.sign(taps.weights)) <= 0)  # storage order kept the sign split
    lf = rng.random((5, 5, 44, 44), dtype=np.float32)
    k64, origin = taps.to_kernel()
    y, b = reference.convolve_fft(lf.astype(np.float64), k64, origin, return_weight=True)
    sa = reference.convolve_fft(lf.astype(np.float64), np.abs(k64), origin, normalize=False)
    sb = reference.convolve_fft(np.ones(lf.shape), np.abs(k64), origin, normalize=False)
    return lf, taps, y[2, 2], b[2, 2], sa[2, 2], sb[2, 2]


def _naive_float32(lf, taps, v, u):
    """What an uncompensated kernel computes: float32 sums in tap order, then the ratio."""
    d = taps.offsets
    vv, uu = v + d[:, 2], u + d[:, 3]
    assert vv.min() >= 0 and uu.min() >= 0 and vv.max() < lf.shape[2] and uu.max() < lf.shape[3]
    x = lf[2 + d[:, 0], 2 + d[:, 1], vv, uu]
    a = np.cumsum(taps.weights * x, dtype=np.float32)[-1]
    b = np.cumsum(taps.weights, dtype=np.float32)[-1]
    return np.float32(a) / np.float32(b), b


def test_accumulation_bound_at_40000_taps(be):
    lf, taps, y, b, sa, sb = _hard_sum()
    assert len(taps) == 40_000
    out, b_hat = gpulf.render_slice(lf, taps, (2, 2), backend=be, clamp=False, return_weight=True, min_weight=0)
    valid = (b_hat != 0) & (b > 1e-6)
    assert valid[20:24, 20:24].all()  # where all 40,000 taps are in bounds
    c = base.accumulation_c(be.block) if be.name != "numpy" else base.ACCUMULATION_C
    bound = base.accumulation_bound(sa[..., None], sb, np.where(valid, b_hat, 1), y[..., None], c=c)[..., 0]
    err = np.abs(out - y)
    assert (err <= bound)[valid].all(), f"worst err/bound {(err / bound)[valid].max():.3g}"

    # naive float32 accumulation of the same sums breaks even the per-term (Kahan) bound,
    # c = 4.1; the kernels' errors stay far below naive's: compensation matters
    kahan = base.accumulation_bound(sa[..., None], sb, np.where(valid, b_hat, 1), y[..., None])[..., 0]
    centre = [(v, u) for v in range(20, 24) for u in range(20, 24)]
    naive = np.array([abs(_naive_float32(lf, taps, v, u)[0] - y[v, u]) for v, u in centre])
    ours = np.array([err[v, u] for v, u in centre])
    worst = (naive / np.array([kahan[v, u] for v, u in centre])).max()
    assert worst > 1.0, f"naive float32 stayed within the bound ({worst:.3g}): test too easy"
    assert ours.max() * (100 if c == base.ACCUMULATION_C else 10) < naive.max()


# --- planning checks ------------------------------------------------------------------------------


def test_index_range_checks_before_any_work():
    numpy_be = backends.get("numpy")
    with pytest.raises(ParameterError, match="32-bit coordinate range"):
        base.check_index_range((1, 1, 2**30, 4, 1), 4, numpy_be)
    with pytest.raises(ParameterError, match="Nt \\* Ns"):
        base.check_index_range((2**16, 2**16, 4, 4, 1), 4, numpy_be)
    with pytest.raises(ParameterError, match="samples in one row"):
        base.check_index_range((1, 1, 4, 2**29, 7), 4, numpy_be)

    class Strided(type(numpy_be)):
        max_view_bytes = 2**31 - 1

    with pytest.raises(ParameterError, match="one view of the light field is 12884901888 bytes"):
        base.check_index_range((1, 1, 2**16, 2**14, 3), 4, Strided(None, "cpu"))
    base.check_index_range((1, 1, 2**13, 2**14, 3), 4, Strided(None, "cpu"))


def test_tap_ranges_and_view_chunks():
    assert base.tap_ranges(10, 4) == [(0, 4), (4, 8), (8, 10)]
    assert base.tap_ranges(3, 100) == [(0, 3)]
    chunks = base.view_chunks(0, 81, 512 * 512, 40_000 * 4)
    assert chunks[0] == (0, 1) and chunks[-1] == (80, 81)
    assert base.view_chunks(0, 12, 7 * 8, 100) == ((0, 12),)
    gpu = base.view_chunks(0, 81, 256 * 256, 40_000 * 4, gpu=True, channels=3)
    assert len(gpu) == 7 and gpu[0] == (0, 13)  # 2^37 of work per launch
    big = base.view_chunks(0, 81, 2048 * 2048, 4, gpu=True, channels=3)
    assert big[0] == (0, 16)  # at most 2^30 bytes of sums per chunk


def test_slice_plan_drops_taps_that_cannot_land():
    be = backends.get("numpy")
    taps = fir.Taps([[0, 0, 0, 0], [-1, 0, 0, 0], [0, 2, 0, 0], [0, 0, 9, 0], [1, 1, -3, 2]], [1, 2, 3, 4, 5])
    lf = np.zeros((2, 3, 5, 5, 1), np.float32)
    job, _ = base.plan_gather(lf, taps, None, be, view=(0, 0), slice_only=True)
    assert sorted(map(tuple, job.offsets.tolist())) == [(0, 0, 0, 0), (0, 2, 0, 0), (1, 1, -3, 2)]
    job, _ = base.plan_gather(lf, taps, None, be, slice_only=False)
    assert len(job.offsets) == 4  # only |dv| = 9 >= Nv can never land


def test_backend_errors_are_gpulf_errors():
    assert issubclass(BackendError, gpulf.GpulfError)


@pytest.mark.parametrize("block", [4, 32])
def test_blocked_accumulation_within_its_bound(be, block, monkeypatch):
    if be.name == "numpy":
        pytest.skip("the numpy backend sums in float64: no blocks")
    monkeypatch.setattr(be, "block", block)
    lf, taps, y, b, sa, sb = _hard_sum()
    out, b_hat = gpulf.render_slice(lf, taps, (2, 2), backend=be, clamp=False, return_weight=True, min_weight=0)
    valid = (b_hat != 0) & (b > 1e-6)
    bound = base.accumulation_bound(sa[..., None], sb, np.where(valid, b_hat, 1), y[..., None],
                                    c=base.accumulation_c(block))[..., 0]
    err = np.abs(out - y)
    assert (err <= bound)[valid].all(), f"worst err/bound {(err / bound)[valid].max():.3g}"


@pytest.mark.parametrize("name", sorted({b for b, _ in PAIRS}))
def test_a_slice_and_its_weight_are_contiguous_arrays_of_their_own(name):
    """One view (gpulf.backends.base.execute_gather): the gather kernels' weight comes out of
    the raw sums' last channel, and is handed over as an array of its own, not a strided view
    keeping the sums alive."""
    be = backends.get(name)
    lf = np.random.default_rng(11).random((3, 3, 8, 9, 2), dtype=np.float32)
    taps = fir.design(design.passband("hyperfan", slope1=0, slope2=1, bw=0.1), views=(3, 3)).keep(fraction=0.1)
    out, w = gpulf.render_slice(lf, taps, (1, 1), backend=be, clamp=False, return_weight=True)
    for a in (out, w):
        assert a.flags.c_contiguous and (a.base is None or a.base.nbytes == a.nbytes)
