"""Geometry of the linear convolution by FFT: padded sizes, and overlap-save blocks.

Two filters convolve linearly by FFT (the light field zero-padded so that nothing wraps
around): the frequency method (:func:`gpulf.reference.convolve_fft`, one transform of the
whole light field) and the hybrid method (:func:`gpulf.hybrid.filter`, paper Section 5.5:
overlap-save over blocks of ``(v, u)`` pixels, whole ``(t, s)``). Both, and the planner that
estimates them (:mod:`gpulf.planner`), take their sizes from here:

- :func:`linear_size`: the transform size of the whole light field;
- :func:`blocks`, :func:`tile`: the output blocks of one axis and the input tile (the block
  with its halo, clipped at the image edge) each reads;
- :func:`fft_shape`: the block transform size.

A kernel of support ``K`` has its offset 0 at index ``o = K // 2``. A transform length ``L``
leaves the kept samples free of wrapped ones when ``L >= N + max(o, K - 1 - o)``, not the
full ``N + K - 1``: the zero padding on both sides of the data may alias harmlessly into
itself.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import scipy.fft as sfft

__all__ = ["linear_size", "blocks", "tile", "axis_len", "fft_shape"]


def linear_size(n: Sequence[int], kshape: Sequence[int], origin: Sequence[int] | None = None) -> tuple[int, ...]:
    """FFT size per axis for the linear ("same") convolution of ``n`` samples with a kernel.

    The crop ``[o, o + N)`` of the full linear result must receive no wrapped samples, which
    needs a circular length ``L >= N + max(o, K - 1 - o)``, rounded up to a fast real-FFT
    length (:func:`scipy.fft.next_fast_len`). ``origin`` defaults to ``K // 2``.
    """
    if origin is None:
        origin = tuple(k // 2 for k in kshape)
    return tuple(sfft.next_fast_len(m + max(o, k - 1 - o), real=True) for m, k, o in zip(n, kshape, origin))


def blocks(n: int, b: int) -> list[tuple[int, int]]:
    """Output ranges ``[b0, b1)`` of ``b`` samples (the last one shorter) covering ``[0, n)``."""
    return [(i, min(i + b, n)) for i in range(0, n, b)]


def tile(b0: int, b1: int, n: int, k: int) -> tuple[int, int, int]:
    """Input range ``[a, e)`` that output ``[b0, b1)`` reads, clipped, and the FFT length it needs.

    The tile sits at index 0 of the circular buffer. Outputs land at ``b + o - a``; taps that
    leave the tile must wrap only onto zero padding: ``F >= e - (b0 + o - k + 1)`` (left
    wrap) and ``F >= b1 + o - a`` (right wrap), ``o = k // 2``.
    """
    o = k // 2
    a, e = max(0, b0 - (k - 1 - o)), min(n, b1 + o)
    return a, e, max(e - (b0 + o - k + 1), b1 + o - a)


@functools.lru_cache(maxsize=4096)
def axis_len(n: int, b: int, k: int) -> int:
    """Longest linear length any block of an axis needs (cached: the planner asks often)."""
    return max(tile(b0, b1, n, k)[2] for b0, b1 in blocks(n, b))


def fft_shape(shape: Sequence[int], support: Sequence[int], block: Sequence[int], engine) -> tuple[int, ...]:
    """Block transform size ``F`` (4 ints): ``t, s`` whole, ``v, u`` per ``block``; real axis u.

    ``engine`` is a :class:`gpulf.fftengine.Engine`: its ``fast_len`` rounds each length up.
    """
    nt, ns, nv, nu = shape[:4]
    bs = (nt, ns, min(block[0], nv), min(block[1], nu))
    lens = [axis_len(n, b, k) for n, b, k in zip((nt, ns, nv, nu), bs, support)]
    return tuple(engine.fast_len(m, real=(i == 3)) for i, m in enumerate(lens))
