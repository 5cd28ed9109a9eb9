"""Linear-convolution geometry: padded sizes and overlap-save blocks, against direct convolution."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gpulf import fftengine, overlap


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 40), k=st.integers(1, 25), o=st.data())
def test_linear_size_has_no_wrap_in_the_kept_samples(n, k, o):
    """A circular convolution of the linear size equals the linear one on [o, o + n)."""
    origin = o.draw(st.integers(0, k - 1))
    (L,) = overlap.linear_size((n,), (k,), (origin,))
    rng = np.random.default_rng(n * 31 + k)
    x, h = rng.random(n), rng.random(k)
    full = np.convolve(x, h)  # length n + k - 1; output n sits at n + origin
    circ = np.fft.irfft(np.fft.rfft(x, L) * np.fft.rfft(h, L), L)
    np.testing.assert_allclose(circ[origin:origin + n], full[origin:origin + n], atol=1e-12)
    assert L >= n + max(origin, k - 1 - origin)


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 60), b=st.integers(1, 70), k=st.integers(1, 21))
def test_blocks_cover_the_axis_once_and_tiles_reach_every_tap(n, b, k):
    blocks = overlap.blocks(n, b)
    assert [i for a, e in blocks for i in range(a, e)] == list(range(n))
    o = k // 2
    for b0, b1 in blocks:
        a, e, need = overlap.tile(b0, b1, n, k)
        # the tile holds every in-bounds input sample the block's outputs reach
        assert a == max(0, b0 - (k - 1 - o)) and e == min(n, b1 + o)
        assert need <= overlap.axis_len(n, b, k)
        # overlap-save on this tile with a transform of `need` equals the direct convolution
        rng = np.random.default_rng(b0 + 7 * k)
        x, h = rng.random(n), rng.random(k)
        full = np.convolve(x, h)[o:o + n]
        circ = np.fft.ifft(np.fft.fft(x[a:e], need) * np.fft.fft(h, need)).real if need >= k else None
        if circ is not None:
            np.testing.assert_allclose(circ[b0 + o - a:b1 + o - a], full[b0:b1], atol=1e-12)


def test_fft_shape_rounds_to_the_engines_fast_lengths():
    eng = fftengine.get_engine("scipy")
    F = overlap.fft_shape((17, 17, 512, 512), (33, 33, 63, 63), (130, 258), eng)
    assert F == tuple(eng.fast_len(m, real=i == 3) for i, m in enumerate((33, 33, 130 + 62, 258 + 62)))
