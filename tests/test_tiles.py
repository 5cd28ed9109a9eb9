"""The tiled gather layout (gpulf.backends.tiles) and the tiled kernels of every kernel
backend (OpenCL on PoCL, Warp on its CPU device) against the float64 FFT oracle."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import gpulf
from gpulf import backends, design, fir, reference
from gpulf.backends import base, tiles
from gpulf.errors import ParameterError

KERNEL_BACKENDS = sorted({b for b, _ in backends.available()} - {"numpy"})
HF = design.passband("hyperfan", slope1=0, slope2=1, bw=0.1)


def unpack(p: tiles.TilePack, cfg: tiles.TileConfig) -> dict:
    """Every packed tap as ``{(j, dt, ds, dv, du): w}``, checking the layout's limits."""
    out = {}
    for g, (dt, dsr, dv0, du0) in enumerate(p.groups.tolist()):
        assert 0 < p.starts[g, -1] - p.starts[g, 0] <= cfg.ql
        for j in range(cfg.vb):
            for qi in range(p.starts[g, j], p.starts[g, j + 1]):
                dvr, dur = int(p.quads[qi]) >> 16, int(p.quads[qi]) & 0xFFFF
                assert 0 <= dvr <= cfg.hv and 0 <= dur <= cfg.hu - 3
                assert cfg.tv + dvr <= p.rows[g] <= cfg.tv + cfg.hv
                for k in range(4):
                    if p.weights[qi, k] != 0:
                        key = (j, dt, dsr - j, dv0 + dvr, du0 + dur + k)
                        assert key not in out
                        out[key] = float(p.weights[qi, k])
    return out


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 400), st.integers(0, 2**31 - 1), st.integers(1, 3), st.integers(3, 20), st.integers(0, 12),
       st.integers(1, 200))
def test_pack_holds_every_tap_once(n, seed, vb, hu, hv, ql):
    rng = np.random.default_rng(seed)
    off = np.unique(rng.integers(-15, 16, (n, 4)), axis=0)
    w = rng.standard_normal(len(off)).astype(np.float32)
    w[w == 0] = 1
    cfg = tiles.TileConfig(tu=15, tv=4, q=5, r=2, hu=hu, hv=hv, vb=vb, ql=ql)
    p = tiles.pack(off, w, cfg)
    assert unpack(p, cfg) == {(j, *map(int, o)): float(x) for j in range(vb) for o, x in zip(off, w)}
    assert p.taps == vb * len(w) and 0 < p.fill <= 1
    # a quad starts at a tap and its width ends at one: no multiply-add of a zero at either end
    assert np.all(p.weights[:, 0] != 0)
    assert np.all(p.weights[np.arange(p.nquads), p.widths - 1] != 0)


def test_quads_cover_each_row_with_the_fewest():
    # columns 0, 5..8, 12 of one row: greedy from the first uncovered tap takes three quads
    # (0; 5..8; 12), where quads aligned to the row's first tap would take four
    off = np.array([[0, 0, 0, u] for u in (0, 5, 6, 7, 8, 12)])
    p = tiles.pack(off, np.ones(len(off), np.float32), tiles.TileConfig())
    assert p.nquads == 3 and list(p.widths) == [1, 4, 1] and p.fill == 1


def test_pack_of_a_hyperfan_fills_its_quads():
    taps = fir.design(HF, views=(7, 7)).keep(count=3000)
    p = tiles.pack(taps.offsets, taps.weights, tiles.TileConfig())
    assert p.fill > 0.4  # adjacent columns of a row: most quad slots are real taps


def test_border_table_is_the_in_image_weight_sum():
    rng = np.random.default_rng(4)
    off = np.unique(rng.integers(-6, 7, (300, 4)), axis=0)
    w = rng.standard_normal(len(off))
    nv, nu = 9, 7
    table, box = tiles.border_table(off, w)
    got = tiles.border_weight(table, box, nv, nu)
    v, u = np.arange(nv)[:, None, None], np.arange(nu)[None, :, None]
    inside = (v + off[:, 2] >= 0) & (v + off[:, 2] < nv) & (u + off[:, 3] >= 0) & (u + off[:, 3] < nu)
    want = (inside * w).sum(axis=-1)
    sb = np.abs(w).sum()
    assert np.abs(got - want).max() <= 7 * 2**-24 * sb  # the bound of gpulf.backends.tiles


def test_row_pitch_spreads_a_warp_over_the_banks():
    for width, threads_u, q, r in [(96, 16, 5, 2), (72, 8, 7, 1), (112, 32, 3, 2), (60, 8, 5, 2)]:
        p = tiles.row_pitch(width, threads_u, q, r)
        assert width <= p < width + 32
        lanes = np.arange(32)
        banks = ((lanes // threads_u) * r * p + (lanes % threads_u) * q) % 32
        assert np.bincount(banks).max() == 1


def test_plane_stride_spreads_a_staging_store_over_the_banks():
    # rows of nc interleaved channels staged into nc planes: 32 consecutive floats of a row
    # go to 32 distinct banks (a stride that is a multiple of 32 would put the planes on the
    # same banks: an nc-way conflict)
    for size, width, nc in [(1792, 56, 3), (2304, 72, 3), (1000, 40, 2), (512, 16, 4)]:
        stride = tiles.plane_stride(size, width, nc, 32)
        assert size <= stride < size + 32
        f = np.arange(width * nc)
        banks = ((f % nc) * stride + f // nc) % 32
        assert max(np.bincount(banks[k:k + 32]).max() for k in range(0, len(f), 32)) == 1


def test_plane_offsets_are_the_quads_in_a_staged_plane():
    off = np.array([[0, 0, 0, 0], [0, 0, 0, 2], [0, 0, 3, 5], [0, 0, 3, 6], [0, 0, 3, 7], [0, 0, 3, 8]])
    p = tiles.pack(off, np.ones(len(off), np.float32), tiles.TileConfig())
    # (0, 0) width 3; (3, 5) width 4 (5..8): dv_rel 57 + du_rel, width - 1 in the low bits
    assert list(p.plane_offsets(57)) == [(0 << 2) | 2, ((3 * 57 + 5) << 2) | 3]


def test_config_checks():
    with pytest.raises(ParameterError, match="must be odd"):
        tiles.TileConfig(q=4, tu=80, r=1)
    with pytest.raises(ParameterError, match="not a multiple"):
        tiles.TileConfig(tu=81, q=5)
    with pytest.raises(ParameterError, match="at least 3"):
        tiles.TileConfig(hu=2)  # quads need three columns of halo
    big = tiles.TileConfig(tu=406, tv=64, hu=64, hv=64)
    small = tiles.fitting(big, lambda c: c.local_bytes(4, 3) <= 48 * 1024)
    assert small.local_bytes(4, 3) <= 48 * 1024 and small.tu == 406 and small.hv == small.hu == 3
    assert tiles.fitting(tiles.TileConfig(), lambda c: True) == tiles.TileConfig()
    with pytest.raises(ParameterError, match="local memory"):
        tiles.fitting(big, lambda c: False)
    with pytest.raises(ParameterError, match="vb = 1"):
        tiles.plan(np.zeros((1, 4), int), np.ones(1, np.float32), [(0, 1)], (1, 1), tiles.TileConfig(vb=2), True)


def test_plans_are_shared_by_equal_taps_and_read_only():
    taps = fir.design(HF, views=(5, 5)).keep(count=400)
    cfg = tiles.TileConfig(tu=10, tv=4, q=5, r=1)
    a = tiles.plan(taps.offsets, taps.weights, [(12, 13)], (5, 5), cfg, True)
    assert tiles.plan(taps.offsets.copy(), taps.weights.copy(), [(12, 13)], (5, 5), cfg, True) is a
    for arr in (a.tables, a.pack.quads, a.pack.weights, a.pack.groups, a.chunks[0][0]):
        assert not arr.flags.writeable
    # anything a plan depends on makes another one
    w = taps.weights.copy()
    w[0] *= 2
    others = [tiles.plan(taps.offsets, w, [(12, 13)], (5, 5), cfg, True),
              tiles.plan(taps.offsets, taps.weights, [(11, 12)], (5, 5), cfg, True),
              tiles.plan(taps.offsets, taps.weights, [(12, 13)], (5, 6), cfg, True),
              tiles.plan(taps.offsets, taps.weights, [(12, 13)], (5, 5), cfg.with_(qb=4), True),
              tiles.plan(taps.offsets, taps.weights, [(12, 13)], (5, 5), cfg, False)]
    assert all(o is not a for o in others) and len({id(o) for o in others}) == len(others)
    # and a shared plan packs exactly the taps given (the layout's own oracle, unpack)
    assert unpack(others[0].pack, cfg) == {(0, *map(int, o)): float(x) for o, x in zip(taps.offsets, w)}


def test_accumulation_constant_counts_the_quads_taps():
    assert tiles.accumulation_c(8) == base.accumulation_c(32)
    assert tiles.accumulation_c(1) == base.accumulation_c(4)


# --- the tiled kernels ------------------------------------------------------------------------


@pytest.fixture(params=KERNEL_BACKENDS)
def tiled(request):
    b = backends.get(request.param)
    was = b.tiled, b.tile
    b.tiled = True
    try:
        yield b
    finally:
        b.tiled, b.tile = was


def bound(lf, taps, w, y, b_hat, c):
    """The accumulation bound (gpulf.backends.base) for every output sample."""
    k, o = taps.to_kernel()
    xa = np.abs(np.nan_to_num(lf)).astype(np.float64)
    W = np.ones(lf.shape[:4]) if w is None else w.astype(np.float64)
    sa = reference.convolve_fft(xa, np.abs(k), o, W, normalize=False)
    sb = reference.convolve_fft(W, np.abs(k), o, normalize=False)
    with np.errstate(divide="ignore", invalid="ignore"):
        return base.accumulation_bound(sa, sb, np.where(b_hat == 0, np.inf, b_hat), y, c) + 1e-9


LAYOUTS = [
    tiles.TileConfig(tu=6, tv=4, q=3, r=2, hu=4, hv=3, qb=2),  # many tiles and split groups
    tiles.TileConfig(tu=10, tv=3, q=5, r=1, hu=8, hv=8, qb=8, vb=2),
    tiles.TileConfig(tu=7, tv=2, q=7, r=2, hu=16, hv=16, qb=1, vb=3, ql=3),  # groups split at 3 quads
    # work-groups of whole warps (rows staged a warp each, fewer rows than warps at times)
    # and of 48 work-items (no whole number of warps: all of them stage each row)
    tiles.TileConfig(tu=32, tv=4, q=1, r=1, hu=5, hv=2, qb=3),
    tiles.TileConfig(tu=15, tv=16, q=5, r=1, hu=6, hv=5, qb=4),
]


def test_the_gpu_default_layouts_against_the_oracle(tiled):
    """Each backend's GPU layout (set from the H100 sweep) runs here too, on a light field
    larger than its tile."""
    tiled.tile = type(tiled).tiles[1]
    lf = np.random.default_rng(8).random((3, 3, 40, 170, 3), dtype=np.float32)
    taps = fir.design(HF, pad=(5, 5, 64, 64), views=(3, 3)).keep(fraction=0.05)
    k, o = taps.to_kernel()
    ref = reference.convolve_fft(lf.astype(np.float64), k, o)
    out, wout = gpulf.convolve(lf, taps, backend=tiled, clamp=False, return_weight=True)
    assert (np.abs(out - ref) <= bound(lf, taps, None, ref, wout, base.kernel_c(tiled))).all()


@pytest.mark.parametrize("layout", LAYOUTS, ids=["small", "vb2", "vb3", "warps", "48"])
@pytest.mark.parametrize("weighted", [False, True], ids=["ones", "weights"])
def test_tiled_kernels_against_the_oracle(tiled, layout, weighted):
    tiled.tile = layout
    rng = np.random.default_rng(7)
    lf = rng.random((4, 5, 13, 17, 2), dtype=np.float32)
    lf.reshape(-1)[rng.choice(lf.size, 40, replace=False)] = np.nan
    w = rng.uniform(0.5, 1, lf.shape[:4]).astype(np.float32) if weighted else None
    taps = fir.design(HF, pad=(7, 9, 64, 64), views=(4, 5)).keep(fraction=0.05)
    k, o = taps.to_kernel()
    ref, wref = reference.convolve_fft(lf.astype(np.float64), k, o, w, return_weight=True)
    out, wout = gpulf.convolve(lf, taps, w, backend=tiled, clamp=False, return_weight=True)
    valid = wout != 0
    assert (out[~valid] == 0).all() and np.isfinite(out).all()
    lim = bound(lf, taps, w, ref, wout, base.kernel_c(tiled))
    assert (np.abs(out - ref) <= lim)[valid].all()
    for view in [(0, 0), (3, 2), (1, 4)]:
        sl, ws = gpulf.render_slice(lf, taps, view, w, backend=tiled, clamp=False, return_weight=True)
        np.testing.assert_allclose(sl, out[view], rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(ws, wout[view], rtol=1e-6, atol=1e-7)


def test_tiled_half_storage_is_the_half_rounded_input(tiled):
    tiled.tile = LAYOUTS[0]
    rng = np.random.default_rng(8)
    lf = rng.random((3, 3, 11, 9, 3), dtype=np.float32)
    taps = fir.design(HF, views=(3, 3)).keep(fraction=0.2)
    half = lf.astype(np.float16).astype(np.float64)
    k, o = taps.to_kernel()
    ref = reference.convolve_fft(half, k, o)
    out = gpulf.convolve(lf, taps, backend=tiled, clamp=False, storage="half")
    lim = bound(half, taps, None, ref, np.ones(ref.shape[:4]), base.kernel_c(tiled))
    assert (np.abs(out - ref) <= lim).all()
    r = gpulf.ops.Renderer(lf, backend=tiled, storage="half")
    np.testing.assert_allclose(r.render_slice(taps, (1, 2), clamp=False), out[1, 2], rtol=1e-6, atol=1e-7)
    # the half rounding is the whole difference from float32 storage: up to 2^-11 relative
    full = gpulf.convolve(lf, taps, backend=tiled, clamp=False)
    assert 1e-6 < np.abs(out - full).max() < 2**-10


def test_half_storage_needs_a_kernel_backend():
    with pytest.raises(ParameterError, match="needs a kernel backend"):
        gpulf.render_slice(np.zeros((2, 2, 4, 4), np.float32), fir.Taps([[0, 0, 0, 0]], [1.0]), backend="numpy",
                           storage="half")


def test_tiled_weight_table_equals_the_weight_plane(tiled):
    """Prefix-table weights (a slice without a weight map) equal the weight plane the
    kernel sums with a weight map of ones, within the bound."""
    tiled.tile = LAYOUTS[0]
    rng = np.random.default_rng(9)
    lf = rng.random((3, 4, 10, 12, 1), dtype=np.float32)
    taps = fir.design(HF, views=(3, 4)).keep(fraction=0.1)
    a, wa = gpulf.render_slice(lf, taps, (1, 1), backend=tiled, clamp=False, return_weight=True)
    b, wb = gpulf.render_slice(lf, taps, (1, 1), np.ones(lf.shape[:4], np.float32), backend=tiled, clamp=False,
                               return_weight=True)
    sb = np.abs(taps.weights).sum()
    assert np.abs(wa - wb).max() <= 2 * base.kernel_c(tiled) * 2**-24 * sb


def test_profile_records_each_tiled_launch(tiled):
    tiled.tile = LAYOUTS[0]
    lf = np.random.default_rng(10).random((3, 3, 8, 9, 1), dtype=np.float32)
    taps = fir.design(HF, views=(3, 3)).keep(fraction=0.1)
    tiled.profile, tiled.kernel_seconds = True, []
    try:
        gpulf.render_slice(lf, taps, (1, 1), backend=tiled)
    finally:
        tiled.profile = False
    assert len(tiled.kernel_seconds) == 1 and 0 < tiled.kernel_seconds[0] < 60
    gpulf.render_slice(lf, taps, (1, 1), backend=tiled)  # profiling off: nothing recorded
    assert len(tiled.kernel_seconds) == 1


def test_device_copies_of_a_plan_are_made_once(tiled):
    taps = fir.design(HF, views=(3, 3)).keep(fraction=0.1)
    plan = tiles.plan(taps.offsets, taps.weights, [(4, 5)], (3, 3), LAYOUTS[0], True)
    copies = tiled.plan_copies(plan)
    assert tiled.plan_copies(plan) is copies and len(copies["chunks"]) == len(plan.chunks)
    assert tiled.plan_copies(tiles.plan(taps.offsets, taps.weights, [(3, 4)], (3, 3), LAYOUTS[0], True)) is not copies

