"""Synthetic light fields for tests, built independently of gpulf.simulate.

A Lambertian plane at slope ``m`` is rendered exactly (band-limited): view ``(t, s)`` is the
periodic texture shifted by ``m (t - tc), m (s - sc)`` pixels through a Fourier phase ramp.
"""

from __future__ import annotations

import numpy as np


def texture_spectrum(n: int, seed: int, lo: float, hi: float) -> np.ndarray:
    """2D spectrum of white noise kept only in the radial band ``lo <= |f| <= hi`` (cycles/px)."""
    rng = np.random.default_rng(seed)
    spec = np.fft.fft2(rng.standard_normal((n, n)))
    f = np.fft.fftfreq(n)
    rad = np.hypot(f[:, None], f[None, :])
    spec[(rad < lo) | (rad > hi)] = 0
    return spec


def plane_lf(nt: int, ns: int, n: int, slope: float, seed: int = 0, band=(0.1, 0.22), contrast: float = 0.12):
    """A textured plane at ``slope`` as an (nt, ns, n, n) float32 light field, mean 0.5."""
    spec = texture_spectrum(n, seed, *band)
    f = np.fft.fftfreq(n)
    tc, sc = (nt - 1) / 2, (ns - 1) / 2
    out = np.empty((nt, ns, n, n))
    for t in range(nt):
        for s in range(ns):
            ramp = np.exp(-2j * np.pi * (f[:, None] * slope * (t - tc) + f[None, :] * slope * (s - sc)))
            out[t, s] = np.fft.ifft2(spec * ramp).real
    out *= contrast / out.std()
    return (out + 0.5).astype(np.float32)


def gain_db(x: np.ndarray, y: np.ndarray, crop: int = 8) -> float:
    """Energy of ``y - mean(x)`` over that of ``x - mean(x)``, dB, on an interior (v, u) crop."""
    c = (slice(None), slice(None), slice(crop, -crop), slice(crop, -crop))
    mu = x.mean()
    return float(10 * np.log10(((y - mu)[c] ** 2).sum() / ((x - mu)[c] ** 2).sum()))


def projection_db(x: np.ndarray, y: np.ndarray, crop: int = 8) -> float:
    """Gain of ``y`` along ``x`` (both less the mean of x): ``<y, x> / <x, x>`` in dB."""
    c = (slice(None), slice(None), slice(crop, -crop), slice(crop, -crop))
    mu = x.mean()
    xm, ym = (x - mu)[c], (y - mu)[c]
    return float(10 * np.log10((xm * ym).sum() / (xm * xm).sum()))


def shift_sum_oracle(lf, slope, weight=None, extrapolate: str = "none"):
    """Shift-and-sum by scipy.ndimage, independent of gpulf: each view sampled bilinearly at
    ``(v + m_v (t - tc), u + m_u (s - sc))`` (``map_coordinates``, order 1), ``w x`` and ``w``
    summed over the views and divided; a neighbour outside the view counts 0 (``none``:
    ``grid-constant`` mode) or the position is clamped to the edge (``nearest``). Non-finite
    samples (and those beyond 1e15) get weight 0; where the summed weight is at most
    10 eps(float32) the output is 0. Returns (img (Nv, Nu, C) float64, weight (Nv, Nu))."""
    from scipy import ndimage

    x = np.asarray(lf, dtype=np.float64)
    x = x[..., None] if x.ndim == 4 else x
    nt, ns, nv, nu, nc = x.shape
    mv, mu = (slope, slope) if np.ndim(slope) == 0 else slope
    w = np.ones((nt, ns, nv, nu)) if weight is None else np.asarray(weight, dtype=np.float64).copy()
    bad = ~(np.isfinite(x) & (np.abs(x) <= 1e15)).all(axis=-1)
    w[bad] = 0
    x = np.where(np.isfinite(x) & (np.abs(x) <= 1e15), x, 0) * w[..., None]
    acc, wacc = np.zeros((nv, nu, nc)), np.zeros((nv, nu))
    vv, uu = np.meshgrid(np.arange(nv, dtype=np.float64), np.arange(nu, dtype=np.float64), indexing="ij")
    mode = "nearest" if extrapolate == "nearest" else "grid-constant"
    for t in range(nt):
        for s in range(ns):
            pv, pu = vv + mv * (t - (nt - 1) / 2), uu + mu * (s - (ns - 1) / 2)
            if extrapolate == "nearest":
                pv, pu = np.clip(pv, 0, nv - 1), np.clip(pu, 0, nu - 1)
            coords = np.stack([pv, pu])
            wacc += ndimage.map_coordinates(w[t, s], coords, order=1, mode=mode, cval=0.0)
            for c in range(nc):
                acc[..., c] += ndimage.map_coordinates(x[t, s, ..., c], coords, order=1, mode=mode, cval=0.0)
    valid = wacc > 10 * np.finfo(np.float32).eps
    out = np.where(valid[..., None], acc / np.where(valid, wacc, 1)[..., None], 0.0)
    return out, np.where(valid, wacc, 0.0)
