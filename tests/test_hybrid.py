"""Hybrid overlap-save filtering against the linear frequency-domain reference."""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gpulf import LightField, design, fftengine, fir, hybrid, planner
from gpulf.errors import ParameterError, ParameterTypeError, ResourceError
from gpulf.reference import filter_fft

HYPERFAN = design.passband("hyperfan", slope1=0, slope2=1, bw=0.08)
K = (9, 7, 11, 13)  # odd, different per axis; v, u larger than the small blocks below


def lf_and_weight(shape, seed=0, nans=0):
    rng = np.random.default_rng(seed)
    lf = rng.random(shape, dtype=np.float32)
    w = rng.uniform(0.3, 1.0, shape[:4]).astype(np.float32)
    for _ in range(nans):
        lf[tuple(rng.integers(0, n) for n in shape)] = np.nan
    return lf, w


def oracle(lf, weight=None, support=K, **kw):
    """filter_fft(linear=True) in float64: the definition of the filter."""
    return filter_fft(np.asarray(lf, dtype=np.float64), HYPERFAN(support), weight, linear=True,
                      precision="double", return_weight=True, **kw)


# blocks: whole image, dividing, not dividing, smaller than the support, 1x1, lopsided
BLOCKS = [(40, 33), (8, 11), (7, 9), (3, 5), (1, 1), (40, 4)]


@pytest.mark.parametrize("block", BLOCKS)
@pytest.mark.parametrize("nc", [1, 3])
def test_equals_linear_reference_with_weights_and_nans(block, nc):
    lf, w = lf_and_weight((5, 4, 40, 33, nc), seed=nc, nans=6)
    want, wwant = oracle(lf, w)
    got, wgot = hybrid.filter(lf, HYPERFAN, block, support=K, weight=w, return_weight=True)
    assert got.dtype == np.float32 and got.shape == lf.shape
    assert np.abs(got - want).max() <= 1e-5
    assert np.abs(wgot - wwant).max() <= 1e-5


@pytest.mark.parametrize("block", [(40, 33), (7, 9), (3, 5)])
def test_double_precision_is_exact(block):
    lf, _ = lf_and_weight((4, 5, 40, 33, 2), seed=5, nans=3)
    want, _ = oracle(lf)
    got = hybrid.filter(lf, HYPERFAN, block, support=K, precision="double")
    assert got.dtype == np.float64
    assert np.abs(got - want).max() <= 1e-12


@settings(max_examples=15, deadline=None)
@given(
    shape=st.tuples(st.integers(1, 3), st.integers(1, 3), st.integers(1, 14), st.integers(1, 14), st.integers(1, 2)),
    support=st.tuples(*[st.integers(1, 7)] * 4),
    block=st.tuples(st.integers(2, 16), st.integers(2, 16)),
    normalize=st.booleans(),
)
def test_any_geometry_matches(shape, support, block, normalize):
    """Any support (even or odd, longer than the light field: folded), any block."""
    lf, w = lf_and_weight(shape, seed=sum(shape))
    want, _ = oracle(lf, w, support=support, normalize=normalize, clamp=False)
    got = hybrid.filter(lf, HYPERFAN, block, support=support, weight=w, normalize=normalize, clamp=False,
                        precision="double")
    assert np.abs(got - want).max() <= 1e-9 * max(1.0, np.abs(want).max())


def test_4d_and_integer_input():
    lf = (np.random.default_rng(2).random((3, 3, 20, 22)) * 255).astype(np.uint8)
    want = filter_fft(lf, HYPERFAN(K), linear=True)
    got = hybrid.filter(lf, HYPERFAN, 6, support=K)
    assert got.shape == lf.shape
    assert np.abs(got - want).max() <= 1e-5


def test_unnormalised_and_unclamped():
    lf, w = lf_and_weight((3, 4, 25, 21, 3), seed=3)
    want, _ = oracle(lf, w, normalize=False, clamp=False)
    got, wgot = hybrid.filter(lf, HYPERFAN, (6, 8), support=K, weight=w, normalize=False, clamp=False,
                              return_weight=True)
    assert wgot is None
    assert np.abs(got - want).max() <= 1e-5


@pytest.mark.parametrize("engine", ["numpy", fftengine.get_engine("scipy", workers=1)])
def test_engines_agree_and_are_reported(engine):
    lf, _ = lf_and_weight((3, 3, 24, 20, 1), seed=4)
    want, _ = oracle(lf)
    got, info = hybrid.filter(lf, HYPERFAN, (10, 7), support=K, engine=engine, return_info=True)
    assert np.abs(got - want).max() <= 1e-5
    assert info["engine"] == fftengine.get_engine(engine).name
    assert info["blocks"] == 3 * 3 and info["support"] == K and info["halo"] == (4, 3, 5, 6)


def test_transform_is_smaller_than_the_references_in_t_and_s():
    eng = fftengine.get_engine()
    F = hybrid.fft_shape((17, 17, 512, 512), (33, 33, 63, 63), (130, 258), eng)
    assert F[:2] == (33, 33)  # N + K//2 = 33 (the reference pads to 49 -> 50)
    assert F[2] >= 130 + 62 and F[3] >= 258 + 62


def test_memmap_in_memmap_out(tmp_path):
    lf, w = lf_and_weight((4, 3, 30, 27, 3), seed=6, nans=2)
    src = np.lib.format.open_memmap(tmp_path / "in.npy", mode="w+", dtype=np.float32, shape=lf.shape)
    src[:] = lf
    src.flush()
    del src
    src = np.load(tmp_path / "in.npy", mmap_mode="r")
    wmm = np.lib.format.open_memmap(tmp_path / "w.npy", mode="w+", dtype=np.float32, shape=w.shape)
    wmm[:] = w
    want, _ = oracle(lf, w)
    out = hybrid.filter(src, HYPERFAN, (7, 8), support=K, weight=wmm, out=tmp_path / "out.npy")
    assert isinstance(out, np.memmap)
    assert sorted(os.listdir(tmp_path)) == ["in.npy", "out.npy", "w.npy"]  # no temporary left
    assert np.abs(np.load(tmp_path / "out.npy") - want).max() <= 1e-5
    # an existing memmap as out: written in place, pages dropped as it goes, data kept
    dst = np.lib.format.open_memmap(tmp_path / "dst.npy", mode="w+", dtype=np.float32, shape=lf.shape)
    res = hybrid.filter(src, HYPERFAN, (9, 9), support=K, weight=w, out=dst)
    assert res is dst
    del res, dst
    assert np.abs(np.load(tmp_path / "dst.npy") - want).max() <= 1e-5


def test_weight_out_streams_the_filtered_weight(tmp_path):
    lf, w = lf_and_weight((4, 3, 30, 27, 3), seed=9, nans=2)
    want, wwant = oracle(lf, w)
    out, wout = hybrid.filter(lf, HYPERFAN, (7, 8), support=K, weight=w, out=tmp_path / "o.npy",
                              weight_out=tmp_path / "w.npy", return_weight=True)
    assert isinstance(out, np.memmap) and isinstance(wout, np.memmap)
    assert np.abs(np.load(tmp_path / "w.npy") - wwant).max() <= 1e-5
    assert np.abs(np.load(tmp_path / "o.npy") - want).max() <= 1e-5
    # without return_weight the weight is still written, and only the output returned
    only = hybrid.filter(lf, HYPERFAN, (7, 8), support=K, weight=w, weight_out=tmp_path / "w2.npy")
    assert only.shape == lf.shape and np.abs(np.load(tmp_path / "w2.npy") - wwant).max() <= 1e-5
    assert sorted(os.listdir(tmp_path)) == ["o.npy", "w.npy", "w2.npy"]


def test_interrupted_run_writes_neither_output(tmp_path):
    lf, _ = lf_and_weight((3, 3, 20, 20, 1), seed=8)
    with pytest.raises(KeyboardInterrupt):
        hybrid.filter(lf, HYPERFAN, 5, support=K, out=tmp_path / "o.npy", weight_out=tmp_path / "w.npy",
                      engine=FailingEngine(after=5))
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("block", [(40, 33), (7, 9)])
@pytest.mark.parametrize("view", [(0, 0), (2, 3), (4, 1)])
def test_one_view_equals_that_view_of_the_whole(block, view):
    lf, w = lf_and_weight((5, 4, 40, 33, 2), seed=10, nans=3)
    want, wwant = oracle(lf, w)
    got, wgot = hybrid.filter(lf, HYPERFAN, block, support=K, weight=w, view=view, return_weight=True)
    assert got.shape == (40, 33, 2) and wgot.shape == (40, 33)
    assert np.abs(got - want[view]).max() <= 1e-5
    assert np.abs(wgot - wwant[view]).max() <= 1e-5
    # one view of a 4D light field is an image without a channel axis
    assert hybrid.filter(lf[..., 0], HYPERFAN, block, support=K, view=view).shape == (40, 33)


@pytest.mark.parametrize("weighted", [False, True])
def test_batched_and_channel_by_channel_blocks_agree(weighted):
    """The hybrid batches the channels in one transform when that fits, one at a time when
    not: the same result either way, the reference's."""
    lf, w = lf_and_weight((4, 3, 30, 27, 3), seed=12, nans=2)
    w = w if weighted else None
    want, wwant = oracle(lf, w)
    one = planner.hybrid_footprint(lf.shape, K, (10, 9), weighted=w is not None, return_weight=True)["host"]
    for limit, batch in (("1GiB", 3), (one, 1)):
        got, wgot, info = hybrid.filter(lf, HYPERFAN, (10, 9), limit, support=K, weight=w, return_weight=True,
                                        return_info=True)
        assert info["batch"] == batch
        assert np.abs(got - want).max() <= 1e-5 and np.abs(wgot - wwant).max() <= 1e-5


def test_one_view_costs_fewer_flops():
    shape, sup = (9, 9, 128, 128, 3), (17, 17, 31, 31)
    assert planner.hybrid_flops(shape, sup, (64, 64), view=True) < 0.8 * planner.hybrid_flops(shape, sup, (64, 64))


def test_a_lightfield_in_gives_a_lightfield_out():
    lf, w = lf_and_weight((4, 3, 30, 27, 3), seed=11, nans=2)
    want, wwant = oracle(lf, w)
    src = LightField(lf, w, meta={"scene": "x"})
    res = hybrid.filter(src, HYPERFAN, (7, 8), support=K)
    assert isinstance(res, LightField) and res.meta == {"scene": "x"}
    assert np.abs(res.data - want).max() <= 1e-5 and np.abs(res.weight - wwant).max() <= 1e-5
    # an explicit weight wins over the LightField's own
    ones = hybrid.filter(src, HYPERFAN, (7, 8), support=K, weight=np.ones_like(w))
    assert np.abs(ones.data - oracle(lf)[0]).max() <= 1e-5


def test_copy_on_write_input_keeps_the_callers_changes():
    """A private (mode 'c') memmap must not have its pages dropped: edits would be lost."""
    import tempfile

    lf, _ = lf_and_weight((3, 3, 20, 20, 1), seed=7)
    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "lf.npy")
        np.save(p, np.zeros_like(lf))
        cow = np.load(p, mmap_mode="c")
        cow[:] = lf  # only in this process' private pages
        got = hybrid.filter(cow, HYPERFAN, 5, support=K)
        assert np.abs(got - oracle(lf)[0]).max() <= 1e-5
        assert np.array_equal(cow, lf)
        del cow


class FailingEngine(fftengine.ScipyEngine):
    """Fails after a few inverse transforms, as a crash or Ctrl-C would mid-run."""

    def __init__(self, after: int):
        super().__init__(workers=1)
        self.left = after

    def irfftn(self, X, shape, crop):
        self.left -= 1
        if self.left < 0:
            raise KeyboardInterrupt
        return super().irfftn(X, shape, crop)


def test_interrupted_run_leaves_no_output_file(tmp_path):
    lf, _ = lf_and_weight((3, 3, 20, 20, 1), seed=8)
    target = tmp_path / "out.npy"
    with pytest.raises(KeyboardInterrupt):
        hybrid.filter(lf, HYPERFAN, 5, support=K, out=target, engine=FailingEngine(after=5))
    assert os.listdir(tmp_path) == []
    np.save(target, np.ones(3))  # an existing file survives a failed run untouched
    with pytest.raises(KeyboardInterrupt):
        hybrid.filter(lf, HYPERFAN, 5, support=K, out=target, engine=FailingEngine(after=5))
    assert os.listdir(tmp_path) == ["out.npy"] and np.load(target).tolist() == [1, 1, 1]


class CountingBuilder:
    def __init__(self):
        self.calls = 0

    def __call__(self, shape):
        self.calls += 1
        return HYPERFAN(shape)


def test_refused_up_front_when_the_block_does_not_fit():
    lf, _ = lf_and_weight((4, 4, 64, 64, 3), seed=9)
    b = CountingBuilder()
    with pytest.raises(ResourceError, match=r"block \(64, 64\) needs about .* over memory_limit=1.00 MiB"):
        hybrid.filter(lf, b, 64, memory_limit="1MiB", support=K)
    with pytest.raises(ResourceError, match="no block fits memory_limit"):
        hybrid.filter(lf, b, None, memory_limit=100_000, support=K)
    assert b.calls == 0  # nothing designed, nothing read


def test_block_chosen_from_the_memory_limit():
    lf, _ = lf_and_weight((4, 4, 64, 64, 3), seed=10)
    want, _ = oracle(lf)
    whole = planner.hybrid_footprint(lf.shape, K, (64, 64))["host"]
    small, info = hybrid.filter(lf, HYPERFAN, None, whole // 2, support=K, return_info=True)
    assert info["memory_estimate"] <= whole // 2 and info["blocks"] > 1
    big, info_big = hybrid.filter(lf, HYPERFAN, None, "1GiB", support=K, return_info=True)
    assert info_big["block"] == (64, 64)
    for got in (small, big):
        assert np.abs(got - want).max() <= 1e-5


def test_default_support_follows_fir():
    """t, s: 2N - 1; v, u: what gpulf.fir.design's rule finds (it designs at more views)."""
    b = design.passband("hyperfan", slope1=0, slope2=2, bw=0.035)
    K2 = fir.kernel_support(b, (3, 2))
    assert K2[:2] == (5, 3)
    assert K2 == tuple(fir.design(b, views=(3, 2)).meta["support"])
    assert all(k % 2 == 1 and k <= fir.MAX_SUPPORT_PAD for k in K2)


def test_default_support_is_used():
    lf, _ = lf_and_weight((2, 3, 16, 16, 1), seed=11)
    K2 = fir.kernel_support(HYPERFAN, (2, 3))
    got, info = hybrid.filter(lf, HYPERFAN, 8, return_info=True)
    assert info["support"] == K2
    assert np.abs(got - oracle(lf, support=K2)[0]).max() <= 1e-5


def test_fold_keeps_the_whole_kernel():
    k = np.arange(2 * 7 * 3 * 5, dtype=float).reshape(2, 7, 3, 5)
    f = hybrid._fold(k, (2, 3, 3, 4))
    assert f.shape == (2, 3, 3, 4) and f.sum() == k.sum()
    assert f[0, 0, 0, 0] == k[0, 0, 0, 0] + k[0, 3, 0, 0] + k[0, 6, 0, 0] + k[0, 0, 0, 4] + k[0, 3, 0, 4] + k[0, 6, 0, 4]


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        ({"block": 0}, ParameterError, r"block\[0\] must be in \[1, inf\)"),
        ({"block": (4, 4, 4)}, ParameterError, "block must have 2 entries"),
        ({"block": "big"}, ParameterError, "block must have 2 entries"),
        ({"out": "result.tif"}, ParameterError, r"ending in \.npy"),
        ({"out": np.zeros((2, 2, 12, 12, 2), np.float32)}, ParameterError, "light field's shape"),
        ({"out": np.zeros((2, 2, 12, 12, 1), np.int16)}, ParameterError, "writeable float array"),
        ({"out": [1, 2]}, ParameterTypeError, "out must be None"),
        ({"weight": np.ones((2, 2, 12, 11))}, ParameterError, r"weight must have shape"),
        ({"weight": np.full((2, 2, 12, 12), 1.5)}, ParameterError, r"weight values must be in \[0, 1\]"),
        ({"precision": "half"}, ParameterError, "precision must be one of"),
        ({"support": (3, 3, 0, 3)}, ParameterError, r"support\[2\]"),
        ({"memory_limit": "lots"}, ParameterError, "memory_limit must be"),
        ({"engine": "fftw"}, ParameterError, "engine must be one of"),
        ({"normalize": 1}, ParameterTypeError, "normalize must be True or False"),
    ],
)
def test_bad_arguments_are_refused(kwargs, exc, match):
    lf = np.zeros((2, 2, 12, 12, 1), np.float32)
    args = {"block": 4, "support": (3, 3, 5, 5), **kwargs}
    with pytest.raises(exc, match=match):
        hybrid.filter(lf, HYPERFAN, **args)


def test_bad_inputs_and_builders():
    with pytest.raises(ParameterError, match="4 .* or 5 .* dimensions"):
        hybrid.filter(np.zeros((3, 3, 3)), HYPERFAN, 2, support=K)
    with pytest.raises(ParameterTypeError, match="real numeric"):
        hybrid.filter(np.zeros((2, 2, 4, 4), complex), HYPERFAN, 2, support=K)
    with pytest.raises(ParameterTypeError, match="callable"):
        hybrid.filter(np.zeros((2, 2, 4, 4)), "hyperfan", 2)
    with pytest.raises(ParameterError, match="builder returned shape"):
        hybrid.filter(np.zeros((2, 2, 4, 4)), lambda s: np.ones((3, 3, 3, 3)), 2, support=(3, 3, 5, 5))
