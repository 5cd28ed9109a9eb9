"""Image quality metrics (docs/design.md): PSNR, SSIM, M-SVD, CNR, linear-filter scores.

All metrics take linear images in [0, 1] (data range 1) and compute in float64. Images are
``(H, W)`` or ``(H, W, C)``; a colour metric is the mean of the per-channel values. The
paper reports metrics on the central view of a light field: pass ``lf[tc, sc]``
(:func:`central_view` picks it).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy import ndimage

from . import _checks
from .errors import ParameterError, ParameterTypeError

__all__ = [
    "psnr",
    "mse",
    "ssim",
    "svd_measure",
    "cnr",
    "filter_energy",
    "edge_content",
    "noise_rejection",
    "linear_filter_scores",
    "central_view",
]


def _array(name: str, x) -> np.ndarray:
    a = np.asarray(x)
    if a.dtype.kind not in "biuf":
        raise ParameterTypeError(f"{name} must be a real numeric array, got dtype {a.dtype}")
    if a.size == 0:
        raise ParameterError(f"{name} is empty (shape {a.shape})")
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise ParameterError(f"{name} contains {int(np.sum(~np.isfinite(a)))} non-finite values")
    return a


def _pair(x, ref, names=("x", "ref")) -> tuple[np.ndarray, np.ndarray]:
    a, b = _array(names[0], x), _array(names[1], ref)
    if a.shape != b.shape:
        raise ParameterError(f"{names[0]} and {names[1]} must have the same shape, got {a.shape} and {b.shape}")
    return a, b


def _image(name: str, a: np.ndarray) -> np.ndarray:
    """View an (H, W) or (H, W, C) image as (H, W, C)."""
    if a.ndim == 2:
        return a[..., None]
    if a.ndim == 3:
        return a
    raise ParameterError(f"{name} must be an image (H, W) or (H, W, C), got shape {a.shape}")


def central_view(lf) -> np.ndarray:
    """The central view ``lf[(Nt-1)//2, (Ns-1)//2]`` of a 4D or 5D light field."""
    a = np.asarray(lf)
    if a.ndim not in (4, 5):
        raise ParameterError(f"lf must have 4 or 5 dimensions (t, s, v, u[, c]), got shape {a.shape}")
    return a[(a.shape[0] - 1) // 2, (a.shape[1] - 1) // 2]


def mse(x, ref) -> float:
    """Mean squared error over all samples."""
    a, b = _pair(x, ref)
    return float(np.mean((a - b) ** 2))


def psnr(x, ref, peak: float = 1.0) -> float:
    """Peak signal-to-noise ratio ``10 log10(peak**2 / MSE)`` in dB (``inf`` if identical).

    Parameters
    ----------
    x, ref : array_like, same shape (any)
    peak : float > 0
        Full-scale value (1 for gpulf's [0, 1] intensities).
    """
    peak = _checks.number("peak", peak, lo=0, lo_open=True)
    err = mse(x, ref)
    return math.inf if err == 0 else 10.0 * math.log10(peak**2 / err)


def _gauss_window(size: int, sigma: float) -> np.ndarray:
    x = np.arange(size) - (size - 1) / 2.0
    g = np.exp(-(x**2) / (2.0 * sigma**2))
    return g / g.sum()


def ssim(
    x,
    ref,
    *,
    window: int = 11,
    sigma: float = 1.5,
    k1: float = 0.01,
    k2: float = 0.03,
    data_range: float = 1.0,
    full: bool = False,
):
    """Structural similarity (Wang, Bovik, Sheikh, Simoncelli, IEEE TIP 2004).

    Local means, variances and covariance are weighted by a normalized ``window x window``
    Gaussian of std ``sigma`` (the paper's 11 x 11, 1.5), evaluated only where the window
    fits inside the image (MATLAB ``filter2(..., 'valid')``, as in the authors'
    ``ssim_index.m``; no automatic downsampling). With ``C1 = (k1 L)**2``,
    ``C2 = (k2 L)**2``, ``L = data_range``::

        SSIM = (2 mu_x mu_y + C1)(2 sigma_xy + C2) / ((mu_x^2 + mu_y^2 + C1)(sigma_x^2 + sigma_y^2 + C2))

    Parameters
    ----------
    x, ref : array_like (H, W) or (H, W, C), same shape, H and W >= ``window``
    full : bool
        Also return the SSIM map, shape (H - window + 1, W - window + 1[, C]).

    Returns
    -------
    float
        Mean of the map (over channels too); with ``full``, ``(mean, map)``.
    """
    a, b = _pair(x, ref)
    a3, b3 = _image("x", a), _image("ref", b)
    window = _checks.number("window", window, lo=1, hi=1001, integer=True)
    sigma = _checks.number("sigma", sigma, lo=0, lo_open=True)
    k1 = _checks.number("k1", k1, lo=0)
    k2 = _checks.number("k2", k2, lo=0)
    L = _checks.number("data_range", data_range, lo=0, lo_open=True)
    h, w = a3.shape[:2]
    if h < window or w < window:
        raise ParameterError(f"ssim needs images of at least {window}x{window} pixels (the window), got {h}x{w}")
    g = _gauss_window(window, sigma)

    def filt(img):  # separable 'valid' correlation over (H, W), per channel
        out = ndimage.correlate1d(img, g, axis=0, mode="constant")
        out = ndimage.correlate1d(out, g, axis=1, mode="constant")
        lo = window // 2
        return out[lo : lo + h - window + 1, lo : lo + w - window + 1]

    c1, c2 = (k1 * L) ** 2, (k2 * L) ** 2
    mu_a, mu_b = filt(a3), filt(b3)
    saa = filt(a3 * a3) - mu_a**2
    sbb = filt(b3 * b3) - mu_b**2
    sab = filt(a3 * b3) - mu_a * mu_b
    smap = ((2 * mu_a * mu_b + c1) * (2 * sab + c2)) / ((mu_a**2 + mu_b**2 + c1) * (saa + sbb + c2))
    value = float(smap.mean())
    if not full:
        return value
    return value, (smap[..., 0] if a.ndim == 2 else smap)


def svd_measure(x, ref, block: int = 8, *, return_map: bool = False):
    """SVD-based grayscale quality measure M-SVD (Shnayderman, Gusev, Eskicioglu, IEEE TIP 2006).

    The image is cut into non-overlapping ``block x block`` blocks (a partial row or column of
    blocks at the bottom/right is left out). For block ``i``, ``D_i`` is the Euclidean
    distance between the singular values of ``ref``'s block and ``x``'s block;
    ``M-SVD = sum_i |D_i - median(D)| / (number of blocks)``. 0 for identical images, larger
    for stronger and less uniform distortion. For colour images, the mean over channels.

    Parameters
    ----------
    x, ref : array_like (H, W) or (H, W, C), same shape, H and W >= ``block``
    block : int >= 1
    return_map : bool
        Also return the global distortion map ``D``, shape (H // block, W // block[, C]).

    Returns
    -------
    float, or ``(float, ndarray)`` with ``return_map``
    """
    a, b = _pair(x, ref)
    a3, b3 = _image("x", a), _image("ref", b)
    block = _checks.number("block", block, lo=1, hi=4096, integer=True)
    h, w, c = a3.shape
    nb_v, nb_u = h // block, w // block
    if nb_v == 0 or nb_u == 0:
        raise ParameterError(f"svd_measure needs images of at least {block}x{block} pixels (one block), got {h}x{w}")

    def blocks(img):  # (nb_v, nb_u, C, block, block)
        cut = img[: nb_v * block, : nb_u * block]
        return cut.reshape(nb_v, block, nb_u, block, c).transpose(0, 2, 4, 1, 3)

    sa = np.linalg.svd(blocks(a3), compute_uv=False)
    sb = np.linalg.svd(blocks(b3), compute_uv=False)
    d = np.sqrt(np.sum((sb - sa) ** 2, axis=-1))  # (nb_v, nb_u, C)
    med = np.median(d.reshape(-1, c), axis=0)
    value = float(np.mean(np.abs(d - med).mean(axis=(0, 1))))
    if not return_map:
        return value
    return value, (d[..., 0] if a.ndim == 2 else d)


def cnr(img, white_mask, black_mask) -> float:
    """Contrast-to-noise ratio over a checkerboard mask (the paper's Section 7.1).

    ``CNR = |mu_w - mu_b| / sqrt((var_w + var_b) / 2)``: the difference of the mean values of
    the white and the black squares over their pooled standard deviation, pooled as the
    unweighted mean of the two variances, each the population variance (``ddof = 0``) of
    its mask's pixels, whatever the two masks' sizes. For colour images, the mean of the
    per-channel CNRs. Two noiseless flat regions of different values give ``inf``.

    Parameters
    ----------
    img : array_like (H, W) or (H, W, C)
    white_mask, black_mask : array_like of bool (H, W)
        Disjoint, non-empty (e.g. :func:`gpulf.simulate.render`'s ``meta["checker_masks"]``).
    """
    a = _image("img", _array("img", img))
    masks = []
    for name, m in (("white_mask", white_mask), ("black_mask", black_mask)):
        mm = np.asarray(m)
        if mm.dtype != bool:
            raise ParameterTypeError(f"{name} must be a boolean array, got dtype {mm.dtype}")
        if mm.shape != a.shape[:2]:
            raise ParameterError(f"{name} must have the image's shape {a.shape[:2]}, got {mm.shape}")
        if not mm.any():
            raise ParameterError(f"{name} selects no pixels")
        masks.append(mm)
    if np.any(masks[0] & masks[1]):
        raise ParameterError("white_mask and black_mask overlap")
    w, k = a[masks[0]], a[masks[1]]  # (n, C)
    diff = np.abs(w.mean(axis=0) - k.mean(axis=0))
    pooled = np.sqrt((w.var(axis=0) + k.var(axis=0)) / 2.0)
    # a flat region's variance is not exactly 0 in floating point (its mean is rounded):
    # a pooled deviation at rounding level (1e-12 of the values' magnitude) counts as none
    scale = np.maximum(np.abs(w).max(axis=0), np.abs(k).max(axis=0))
    pooled = np.where(pooled <= 1e-12 * scale, 0.0, pooled)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(pooled > 0, diff / np.where(pooled > 0, pooled, 1.0), np.where(diff > 0, np.inf, 0.0))
    return float(np.mean(ratio))


def filter_energy(filtered_clean) -> float:
    """Energy of the filtered clean signal: the mean of its squared samples (per sample).

    Higher means more of the signal survives the filter (Fig. 16b); multiply by the sample
    count for the total energy.
    """
    a = _array("filtered_clean", filtered_clean)
    return float(np.mean(a**2))


def edge_content(img) -> float:
    """Mean gradient magnitude of an image, intensity per pixel.

    The gradient is ``numpy.gradient`` along rows and columns (central differences inside,
    one-sided at the borders), so a linear ramp of slope ``g`` per pixel scores exactly
    ``|g|``. For colour images, the mean over channels.
    """
    a = _image("img", _array("img", img))
    if min(a.shape[:2]) < 2:
        raise ParameterError(f"edge_content needs at least 2x2 pixels, got shape {a.shape}")
    gv, gu = np.gradient(a, axis=(0, 1))
    return float(np.mean(np.hypot(gv, gu)))


def noise_rejection(filtered_noise) -> float:
    """Inverse energy of the filtered noise: ``1 / mean(n**2)`` (``inf`` if all zero).

    For white noise of variance ``s**2`` left unfiltered this is ``1 / s**2``; a filter that
    passes a fraction ``f`` of the noise's spectrum raises it to about ``1 / (f s**2)``.
    """
    a = _array("filtered_noise", filtered_noise)
    e = float(np.mean(a**2))
    return math.inf if e == 0 else 1.0 / e


def linear_filter_scores(
    filter_fn: Callable[[np.ndarray], np.ndarray], clean, noise, *, view: bool = True
) -> dict[str, float]:
    """The three linear-filter scores of the paper's Fig. 16b for one filter.

    A linear filter acts separately on signal and noise, so it is run on ``clean`` and on
    ``noise`` alone.

    Parameters
    ----------
    filter_fn : callable
        Maps a light field (or image) to its filtered version. It must be linear: no clipping
        (e.g. ``lambda x: filter_fft(x, H, clamp=False)``).
    clean, noise : array_like, same shape
        The noiseless input and a noise field (e.g. ``observed - clean``).
    view : bool
        Score a 4D/5D output on its central view (docs/design.md: metrics on the central view);
        2D/3D outputs are scored as they are.

    Returns
    -------
    dict
        ``energy`` (:func:`filter_energy` of the filtered clean), ``edge_content``
        (:func:`edge_content` of the filtered clean) and ``noise_rejection``
        (:func:`noise_rejection` of the filtered noise).
    """
    if not callable(filter_fn):
        raise ParameterTypeError(f"filter_fn must be callable, got {type(filter_fn).__name__}")
    c, n = _pair(clean, noise, ("clean", "noise"))
    fc = np.asarray(filter_fn(c.astype(np.float32)))
    fn = np.asarray(filter_fn(n.astype(np.float32)))
    if view and fc.ndim in (4, 5):
        fc, fn = central_view(fc), central_view(fn)
    if fc.ndim in (4, 5):
        raise ParameterError(f"filter output has shape {fc.shape}, not an image; pass view=True to score its central view")
    return {"energy": filter_energy(fc), "edge_content": edge_content(fc), "noise_rejection": noise_rejection(fn)}
