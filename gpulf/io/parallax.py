"""The direction of parallax across a camera grid, and transposed grids.

In gpulf's convention (``lf[t, s, v, u]``) a point at slope ``m`` appears at
``u = u0 + m (s - sc)``, ``v = v0 + m (t - tc)``: stepping ``s`` moves the image along ``u``,
stepping ``t`` along ``v``. A folder whose file names give the camera's column before its row
(common among published light fields) is read with the grid transposed: stepping ``s``
moves the image along ``v``. Every slope is then wrong: the passband's fans, the tuner's
range and a planar focus all look for parallax along the wrong axis.

:func:`parallax` measures the displacement between the two end views of the central row
and of the central column (phase correlation of their luminance, sub-pixel by a parabola
through the peak); :func:`looks_transposed` decides from it; :func:`check` warns
(:class:`TransposedGridWarning`) with the fix: ``transpose=True`` in the readers,
``--transpose`` on the command line.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

__all__ = ["Parallax", "TransposedGridWarning", "parallax", "looks_transposed", "check", "transpose"]

#: Least displacement (pixels, over the whole baseline) that counts as parallax.
MIN_SHIFT = 0.75
#: The dominant component must be this many times the other one.
DOMINANCE = 2.0
#: A correlation peak counts only this many standard deviations of the correlation surface
#: above its mean (the largest of 65,536 values of pure noise is about 4.5).
SIGNIFICANCE = 8.0
#: Largest central crop of the two views that is correlated, pixels per side.
_CROP = 256
_LUMA = np.array([0.2126, 0.7152, 0.0722])


class TransposedGridWarning(UserWarning):
    """A light field's views move along ``v`` when ``s`` steps (and ``u`` when ``t`` steps)."""


@dataclass(frozen=True)
class Parallax:
    """Displacements ``(dv, du)`` in pixels that align the far end view onto the near one.

    Attributes
    ----------
    along_s : (float, float) or None
        From view ``(tc, 0)`` to ``(tc, Ns - 1)``; None for a single column, or when the two
        views do not correlate clearly.
    along_t : (float, float) or None
        From view ``(0, sc)`` to ``(Nt - 1, sc)``; likewise.
    """

    along_s: tuple[float, float] | None
    along_t: tuple[float, float] | None


def _luma(view: np.ndarray) -> np.ndarray:
    x = np.asarray(view, dtype=np.float64)
    if x.ndim == 3:
        x = x @ _LUMA if x.shape[2] == 3 else x.mean(axis=2)
    x = np.where(np.isfinite(x), x, 0.0)
    nv, nu = x.shape
    cv, cu = min(nv, _CROP), min(nu, _CROP)
    v0, u0 = (nv - cv) // 2, (nu - cu) // 2
    return x[v0:v0 + cv, u0:u0 + cu]


def _peak(c: np.ndarray, i: int, axis: int) -> float:
    """Sub-pixel offset of a maximum at index ``i`` along ``axis`` of a circular surface."""
    n = c.shape[axis]
    idx = np.unravel_index(int(np.argmax(c)), c.shape)
    lo, hi = list(idx), list(idx)
    lo[axis], hi[axis] = (i - 1) % n, (i + 1) % n
    a, b, d = c[tuple(lo)], c[idx], c[tuple(hi)]
    curv = a - 2 * b + d
    return float(0.5 * (a - d) / curv) if curv < 0 else 0.0


def _shift(near: np.ndarray, far: np.ndarray) -> tuple[float, float] | None:
    """``(dv, du)`` with ``far(p) ~ near(p - d)``: phase correlation of Hann-windowed views;
    None when the peak does not stand out (:data:`SIGNIFICANCE`: unrelated or flat views)."""
    a, b = _luma(near), _luma(far)
    win = np.outer(np.hanning(a.shape[0]), np.hanning(a.shape[1]))
    A = np.fft.fft2((a - a.mean()) * win)
    B = np.fft.fft2((b - b.mean()) * win)
    cross = B * np.conj(A)
    cross /= np.maximum(np.abs(cross), 1e-12)
    c = np.fft.ifft2(cross).real
    spread = float(c.std())
    if not spread > 0 or float(c.max() - c.mean()) < SIGNIFICANCE * spread:
        return None
    iv, iu = np.unravel_index(int(np.argmax(c)), c.shape)
    dv = iv + _peak(c, iv, 0)
    du = iu + _peak(c, iu, 1)
    nv, nu = c.shape
    return (float(dv - nv if dv > nv / 2 else dv), float(du - nu if du > nu / 2 else du))


def parallax(data: np.ndarray) -> Parallax:
    """Measure the displacement across the central row and column of views.

    Parameters
    ----------
    data : ndarray (Nt, Ns, Nv, Nu[, C])

    Returns
    -------
    Parallax
        For a correctly oriented grid ``along_s`` is about ``(0, m (Ns - 1))`` and ``along_t``
        about ``(m (Nt - 1), 0)`` for the scene's dominant slope ``m``.
    """
    nt, ns = data.shape[:2]
    tc, sc = (nt - 1) // 2, (ns - 1) // 2
    along_s = _shift(data[tc, 0], data[tc, ns - 1]) if ns > 1 else None
    along_t = _shift(data[0, sc], data[nt - 1, sc]) if nt > 1 else None
    return Parallax(along_s, along_t)


def _dominant(d: tuple[float, float] | None) -> str | None:
    """``"v"``, ``"u"`` or None (too small, or no clear axis)."""
    if d is None:
        return None
    av, au = abs(d[0]), abs(d[1])
    if max(av, au) < MIN_SHIFT or max(av, au) < DOMINANCE * min(av, au):
        return None
    return "v" if av > au else "u"


def looks_transposed(p: Parallax) -> bool | None:
    """True when the parallax runs along the wrong axes (``s`` moves ``v`` and/or ``t``
    moves ``u``, and no measured pair says otherwise), False when it runs along the right
    ones, None when it cannot tell (no clear parallax: a scene near slope 0)."""
    s_axis, t_axis = _dominant(p.along_s), _dominant(p.along_t)
    votes = [x for x in (s_axis == "v" if s_axis else None, t_axis == "u" if t_axis else None) if x is not None]
    if not votes:
        return None
    if all(votes):
        return True
    if not any(votes):
        return False
    return None


def check(data: np.ndarray, source: str) -> Parallax:
    """Measure the parallax of a light field just read and warn when its grid looks
    transposed, naming the fix. Returns the measurement."""
    p = parallax(data)
    if looks_transposed(p):
        def text(d, axis):
            return "" if d is None else f"stepping {axis} moves the image by (v, u) = ({d[0]:+.1f}, {d[1]:+.1f}) px"

        said = "; ".join(t for t in (text(p.along_s, "s"), text(p.along_t, "t")) if t)
        warnings.warn(
            f"the camera grid of {source} looks transposed: {said} across the grid, where gpulf's "
            "convention moves u with s and v with t (lf[t, s, v, u]). Read it with transpose=True "
            "(command line: --transpose), or give the pattern with the fields swapped",
            TransposedGridWarning, stacklevel=4,
        )
    return p


def transpose(data: np.ndarray) -> np.ndarray:
    """``data`` with its camera axes ``t`` and ``s`` swapped (a view, no copy)."""
    return np.swapaxes(data, 0, 1)
