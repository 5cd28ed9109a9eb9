"""Noise level of a light field, estimated from the data alone.

A Lambertian scene whose slopes lie in ``[m1, m2]`` has its 4D spectrum on the planes
``(Omega_t, Omega_s) = -m (Omega_v, Omega_u)`` (docs/design.md), so every frequency far from all
of those planes holds noise only. :func:`estimate` keeps exactly those frequencies (the
complement of the union of planes, a superset of the hyperfan's stopband), transforms them
back, and measures the noise there:

- ``model="gaussian"``: ``sigma`` from the median absolute value of the residual, each
  sample normalised by its own exact noise gain (below), so localised leftovers of the scene
  (occlusion edges, specularities) do not bias it the way a mean would;
- ``model="poisson-gaussian"``: ``var(x) = a x + b`` fitted (weighted least squares) to the
  robust residual variance in intensity bins (Foi et al. 2008 style), where each sample's
  intensity is the noisy light field averaged with exactly the weights that make up its
  residual, so the fit is unbiased for this linear model.

Details that make it exact rather than approximate:

- Spectral leakage: the views are few (9 to 17), so the angular DFT of an off-grid frequency
  leaks across every angular bin. A Hann window across ``(t, s)`` (a Tukey taper across
  ``(v, u)``) confines the leakage to about 2 bins, and frequencies closer than ``margin``
  angular bins to any plane in the slope range are dropped. Slope 0 is always in the range:
  the window and the image borders sit at fixed pixels, i.e. at slope 0.
- Aliasing: the distance to a plane is measured modulo 1 cycle/sample, so slopes beyond 1
  pixel per view (whose planes wrap around the angular axes) are handled.
- Noise gain: with window ``w`` and the kept-frequency mask ``M`` (impulse response ``h``),
  the residual ``r = h * (w y)`` has, for independent noise of variance ``v(j)``,
  ``E r(n)^2 = sum_j h(n-j)^2 w(j)^2 v(j)``. The mask is ``1 - A_tv (x) A_su`` with 2D
  indicator arrays, so ``h^2`` and its convolution with ``w^2`` factor into 2D pieces: the
  per-sample gain ``V(n)`` costs no 4D transform. For ``v = a x + b`` the expectation is
  ``a S(n) + b V(n)`` with ``S = h^2 * (w^2 x)``, estimated without bias by
  ``h^2 * (w^2 y)`` (one more 4D transform).

``method="spectral"`` skips the inverse transform: ``sigma^2`` is the median of the kept
frequencies' power over ``ln 2 sum(w^2)`` (their power is exponentially distributed with mean
``sigma^2 sum(w^2)``). It is the cheapest, but leaked scene energy is spread over all pixels
there, so it is less robust than the per-pixel median (a rough level, e.g. for a noise floor).

``method="mad"`` is Donoho's wavelet estimator instead: per view, the median absolute
finest-scale diagonal Haar coefficient over 0.6745 (biased upward by fine texture; kept as a
fallback and for comparison). Its Poisson-Gaussian variant bins the Haar coefficients by the
local 2x2 mean.

Noise correlated between samples (demosaicing, compression) is outside both models: the
estimate is then the level of the white noise that would have the same power in the kept
frequencies. Clipped data (saturation, a black level at 0) shrinks the variance of the
clipped samples: the Poisson-Gaussian gain ``a`` then comes out low, while the overall level
``sigma`` stays close to the realised one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.fft as sfft
from scipy import ndimage

from . import _checks
from .errors import ParameterError, ParameterTypeError
from .lightfield import LightField
from .reference import prepare

__all__ = ["NoiseModel", "Spectrum", "spectrum", "estimate", "MODELS", "METHODS"]

MODELS = ("gaussian", "poisson-gaussian")
METHODS = ("hypercone", "spectral", "mad")

#: Default slope range the estimator assumes the scene may occupy (pixels per view step).
DEFAULT_SLOPES = (-4.0, 4.0)

_MAD = 0.6744897501960817  # median |N(0, 1)|
_PROXY = 5  # pixels: box that smooths the intensity proxy the Poisson-Gaussian fit bins by
_AXES = (0, 1, 2, 3)


@dataclass(frozen=True)
class NoiseModel:
    """A fitted noise model, per colour channel.

    Attributes
    ----------
    model : {"gaussian", "poisson-gaussian"}
    sigma : tuple of float, one per channel
        Noise standard deviation, intensity units (fraction of full scale). For the
        Poisson-Gaussian model, the root-mean-square noise over the light field,
        ``sqrt(a mean(y) + b)``: the level a per-sample-average criterion such as SURE needs.
    gain : tuple of float or None
        Poisson-Gaussian ``a`` per channel (variance per unit intensity), else None.
    read_variance : tuple of float or None
        Poisson-Gaussian ``b`` per channel (variance at zero intensity), else None.
    method : {"hypercone", "spectral", "mad"}
    slope_range : (float, float) or None
        Slopes assumed possible when choosing the noise-only frequencies (hypercone and
        spectral methods), slope 0 included.
    fraction : float
        Fraction of the 4D spectrum used (hypercone, spectral) or of samples (mad).
    samples : int
        Residual samples the statistics used, per channel.
    """

    model: str
    sigma: tuple[float, ...]
    gain: tuple[float, ...] | None = None
    read_variance: tuple[float, ...] | None = None
    method: str = "hypercone"
    slope_range: tuple[float, float] | None = None
    fraction: float = 0.0
    samples: int = 0

    @property
    def channels(self) -> int:
        return len(self.sigma)

    @property
    def rms_sigma(self) -> float:
        """``sqrt(mean_c sigma_c^2)``: one level for all channels."""
        return float(math.sqrt(sum(s * s for s in self.sigma) / len(self.sigma)))

    def variance(self, x, channel: int = 0) -> np.ndarray:
        """Noise variance at intensity ``x`` (array, intensity units) for one channel."""
        c = _checks.number("channel", channel, lo=0, hi=self.channels - 1, integer=True)
        x = np.asarray(x, dtype=np.float64)
        if self.model == "gaussian":
            return np.full(x.shape, self.sigma[c] ** 2)
        return np.maximum(self.gain[c] * x + self.read_variance[c], 0.0)

    def to_dict(self) -> dict:
        d = {"model": self.model, "method": self.method, "sigma": list(self.sigma)}
        if self.gain is not None:
            d["gain"] = list(self.gain)
            d["read_variance"] = list(self.read_variance)
        if self.slope_range is not None:
            d["slope_range"] = list(self.slope_range)
        d["fraction"] = self.fraction
        d["samples"] = self.samples
        return d


@dataclass(frozen=True, eq=False)
class Spectrum:
    """Windowed 4D real spectrum of a light field, shared by noise and slope estimation.

    Attributes
    ----------
    X : ndarray, complex, shape (C, Nt, Ns, Nv, Nu//2 + 1)
        ``rfftn(w (y_c - mean_c))`` per channel over ``(t, s, v, u)``.
    windows : tuple of 4 ndarrays
        The separable window ``w = w_t (x) w_s (x) w_v (x) w_u``.
    mean : ndarray (C,)
        Channel means of the valid samples.
    valid : ndarray (Nt, Ns, Nv, Nu) of bool, or None
        Samples with positive weight (None: all).
    data : ndarray (Nt, Ns, Nv, Nu, C)
        The samples the spectrum was taken of (non-finite ones set to 0).
    """

    X: np.ndarray
    windows: tuple
    mean: np.ndarray
    valid: np.ndarray | None
    data: np.ndarray = field(repr=False)

    @property
    def shape(self) -> tuple[int, int, int, int]:
        return tuple(len(w) for w in self.windows)

    @property
    def sum_w2(self) -> float:
        """``sum_n w(n)^2``: the expected ``|X(k)|^2`` of unit-variance white noise."""
        return float(np.prod([np.sum(w * w) for w in self.windows]))

    def window(self, power: int = 1) -> np.ndarray:
        """The 4D window ``w ** power`` (Nt, Ns, Nv, Nu), in the data's precision."""
        return _window(self.windows, self.data.dtype, power)


def _window(windows, dtype, power: int = 1) -> np.ndarray:
    """``w_t^p (x) w_s^p (x) w_v^p (x) w_u^p`` built from two 2D factors (one 4D pass)."""
    wt, ws, wv, wu = (w**power for w in windows)
    tv = np.outer(wt, wv).astype(dtype)
    su = np.outer(ws, wu).astype(dtype)
    return tv[:, None, :, None] * su[None, :, None, :]


def _hann(n: int) -> np.ndarray:
    """A Hann window whose DFT has exactly three non-zero bins (leakage confined to +-1 bin)."""
    if n < 3:
        return np.ones(n)
    return 0.5 - 0.5 * np.cos(2 * np.pi * (np.arange(n) + 0.5) / n)


def _tukey(n: int) -> np.ndarray:
    """Flat with cosine ramps over the outer eighth on each side (image borders)."""
    w = np.ones(n)
    r = n // 8
    if r >= 1:
        ramp = 0.5 - 0.5 * np.cos(np.pi * (np.arange(r) + 0.5) / r)
        w[:r] = ramp
        w[n - r:] = ramp[::-1]
    return w


def _data(lf: Any, name: str = "lf") -> tuple[np.ndarray, np.ndarray | None]:
    """(x (Nt, Ns, Nv, Nu, C), valid mask or None) from a LightField or an array."""
    if isinstance(lf, LightField):
        x, w, _ = prepare(lf.data, lf.weight, name=name)
    else:
        x, w, _ = prepare(lf, None, name=name)
    valid = None if w is None else w > 0
    if valid is not None and not valid.any():
        raise ParameterError(
            f"{name} has no valid sample: all {valid.size} are non-finite (or beyond +-{_checks.MAX_SAMPLE:g}) "
            "or have weight 0"
        )
    return x, valid


def spectrum(lf: Any) -> Spectrum:
    """The windowed 4D spectrum of a light field (one real FFT per channel).

    Parameters
    ----------
    lf : LightField or array_like, shape (Nt, Ns, Nv, Nu[, C])

    Returns
    -------
    Spectrum
    """
    return _spectrum(*_data(lf))


def _channel_means(x: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    """Mean of each channel over the valid samples, float64 (C,)."""
    if valid is None:
        return x.mean(axis=(0, 1, 2, 3), dtype=np.float64)
    return x[valid].mean(axis=0, dtype=np.float64)


def _spectrum(x: np.ndarray, valid: np.ndarray | None) -> Spectrum:
    nt, ns, nv, nu, nc = x.shape
    windows = (_hann(nt), _hann(ns), _tukey(nv), _tukey(nu))
    dtype = x.dtype
    w = _window(windows, dtype)
    mean = _channel_means(x, valid)
    X = np.empty((nc, nt, ns, nv, nu // 2 + 1), dtype=np.complex64 if dtype == np.float32 else np.complex128)
    for c in range(nc):
        d = x[..., c] - dtype.type(mean[c])
        if valid is not None:  # missing samples take the mean: a zero there would be a broadband impulse
            d[~valid] = 0
        d *= w
        X[c] = sfft.rfftn(d, axes=_AXES)
    return Spectrum(X, windows, mean, valid, x)


def _near_planes(na: int, nx: int, slope_range: tuple[float, float], margin: float) -> np.ndarray:
    """Frequencies of an (angular, spatial) pair of axes within ``margin`` bins of a plane.

    Parameters
    ----------
    na, nx : int
        Lengths of the angular axis (``t`` or ``s``) and of its spatial partner (``v``, ``u``).
    slope_range : (float, float)
        Slopes (pixels per view step); 0 is added if outside.
    margin : float
        Half-width in angular bins (``1/na`` cycles/sample).

    Returns
    -------
    ndarray (na, nx) of bool, FFT order: True where ``|wrap(Omega_a + m Omega_x)| na <= margin``
    for some slope ``m`` in the range (``wrap`` to [-1/2, 1/2): aliased planes count).
    """
    m1, m2 = min(slope_range[0], 0.0), max(slope_range[1], 0.0)
    fa = np.fft.fftfreq(na)[:, None]
    fx = np.fft.fftfreq(nx)[None, :]
    # sample m finely enough that |dm * Omega_x| * na stays below 1/8 bin at Nyquist
    count = math.ceil((m2 - m1) * na * 4.0) + 2
    out = np.zeros((na, nx), dtype=bool)
    for m in np.linspace(m1, m2, count):
        e = fa + m * fx
        e -= np.floor(e + 0.5)
        out |= np.abs(e) * na <= margin
    return out


def _check_slope_range(value: Any, name: str = "slope_range") -> tuple[float, float]:
    lo, hi = _checks.vector(name, value, 2, lo=-1e3, hi=1e3)
    if hi < lo:
        raise ParameterError(f"{name} must be ascending (low, high), got {value!r}")
    return (lo, hi)


def _with_zero(rng: tuple[float, float]) -> tuple[float, float]:
    return (min(rng[0], 0.0), max(rng[1], 0.0))


def _check_angular(shape, method: str) -> None:
    if max(shape[0], shape[1]) < 3:
        raise ParameterError(
            f"method={method!r} needs at least 3 views along t or s, got {shape[0]}x{shape[1]}; use method='mad'"
        )


def _keep_mask(shape, slope_range, margin: float, dtype):
    """(keep, a_tv, a_su, fraction): the noise-only mask on the rfft half spectrum."""
    nt, ns, nv, nu = shape
    a_tv = _near_planes(nt, nv, slope_range, margin).astype(np.float64)
    a_su = _near_planes(ns, nu, slope_range, margin).astype(np.float64)
    fraction = float(1.0 - a_tv.mean() * a_su.mean())
    if fraction < 1e-3:
        raise ParameterError(
            f"noise estimation: no frequency of a {nt}x{ns}-view light field lies {margin:g} angular bins "
            f"away from every slope in {list(slope_range)}; narrow slope_range or margin, or use method='mad'"
        )
    keep = 1 - a_tv.astype(dtype)[:, None, :, None] * a_su[:, : nu // 2 + 1].astype(dtype)[None, :, None, :]
    return keep, a_tv, a_su, fraction


def _spectral_sigma(spec: Spectrum, slope_range, margin: float):
    """Per-channel sigma from the median power of the kept frequencies (no inverse FFT)."""
    keep, _, _, fraction = _keep_mask(spec.shape, slope_range, margin, np.float32)
    sel = keep > 0
    sig = []
    for c in range(spec.X.shape[0]):
        Xk = spec.X[c][sel]
        power = Xk.real * Xk.real + Xk.imag * Xk.imag
        sig.append(math.sqrt(float(np.median(power)) / (math.log(2.0) * spec.sum_w2)))
    return tuple(sig), fraction, int(np.count_nonzero(sel))


def _residual_hypercone(spec: Spectrum, slope_range, margin: float, need_intensity: bool):
    """Per channel ``(z, mu, proxy)`` over the usable samples, and the kept fraction.

    ``z = r / sqrt(V)`` has variance ``sigma^2`` (Gaussian) or ``a mu_true + b`` where ``mu``
    is the local mean intensity with the residual's own weights; ``proxy`` is ``mu`` smoothed
    (None unless ``need_intensity``).
    """
    nuh = spec.shape[3] // 2 + 1
    dtype = spec.data.dtype
    keep, a_tv, a_su, fraction = _keep_mask(spec.shape, slope_range, margin, dtype)
    g_tv = np.fft.ifft2(a_tv).real  # impulse responses of the 2D indicators
    g_su = np.fft.ifft2(a_su).real
    centre = 1.0 - 2.0 * g_tv[0, 0] * g_su[0, 0]  # h = delta - g_tv (x) g_su, h^2 at offset 0
    wt, ws, wv, wu = spec.windows
    k_tv = np.fft.fft2(g_tv * g_tv).real  # g^2 is real and even: its spectrum is real
    k_su = np.fft.fft2(g_su * g_su).real
    w2_tv, w2_su = np.outer(wt * wt, wv * wv), np.outer(ws * ws, wu * wu)
    v_tv = np.fft.ifft2(k_tv * np.fft.fft2(w2_tv)).real
    v_su = np.fft.ifft2(k_su * np.fft.fft2(w2_su)).real
    # V = centre w^2 + (g_tv^2 * w2_tv) (x) (g_su^2 * w2_su), both terms products of 2D pieces
    c_tv = (centre * w2_tv).astype(dtype)
    V = c_tv[:, None, :, None] * w2_su.astype(dtype)[None, :, None, :]
    V += v_tv.astype(dtype)[:, None, :, None] * v_su.astype(dtype)[None, :, None, :]
    ok = V > 0.05 * V.max()
    if spec.valid is not None:
        ok &= spec.valid
    np.maximum(V, np.finfo(dtype).tiny, out=V)
    inv_sd = np.sqrt(V)
    np.reciprocal(inv_sd, out=inv_sd)
    if need_intensity:
        w2 = spec.window(2)
        kern = (k_tv[:, None, :, None] * k_su[None, :, None, :nuh]).astype(dtype)  # h^2 - centre delta
    out = []
    for c in range(spec.X.shape[0]):
        r = sfft.irfftn(spec.X[c] * keep, s=spec.shape, axes=_AXES)
        r *= inv_sd
        z = r[ok]
        mu = proxy = None
        if need_intensity:
            xc = spec.data[..., c]
            if spec.valid is not None:
                xc = np.where(spec.valid, xc, dtype.type(spec.mean[c]))
            S = sfft.irfftn(sfft.rfftn(xc * w2, axes=_AXES) * kern, s=spec.shape, axes=_AXES)
            mu_full = (dtype.type(centre) * w2 * xc + S) / V
            mu = mu_full[ok]
            proxy = ndimage.uniform_filter(mu_full, size=(1, 1, _PROXY, _PROXY), mode="wrap")[ok]
        out.append((z, mu, proxy))
    return out, fraction


def _residual_mad(x: np.ndarray, valid, need_intensity: bool):
    """Per channel ``(d, mu, proxy)``: finest diagonal Haar coefficients of every view, their
    2x2 means, and those smoothed; and the fraction of samples kept."""
    nv2, nu2 = (x.shape[2] // 2) * 2, (x.shape[3] // 2) * 2
    if nv2 == 0 or nu2 == 0:
        raise ParameterError(f"method='mad' needs views of at least 2x2 pixels, got {x.shape[2]}x{x.shape[3]}")
    q = [x[:, :, i:nv2:2, j:nu2:2].astype(np.float64) for i in (0, 1) for j in (0, 1)]
    d = (q[0] - q[1] - q[2] + q[3]) / 2.0  # variance: the mean of the four samples' variances
    ok = None
    if valid is not None:
        vq = [valid[:, :, i:nv2:2, j:nu2:2] for i in (0, 1) for j in (0, 1)]
        ok = vq[0] & vq[1] & vq[2] & vq[3]
    out = []
    for c in range(x.shape[-1]):
        dc = d[..., c]
        mu = proxy = None
        if need_intensity:
            mu = (q[0] + q[1] + q[2] + q[3])[..., c] / 4.0
            proxy = ndimage.uniform_filter(mu, size=(1, 1, _PROXY, _PROXY), mode="nearest")
        if ok is not None:
            dc = dc[ok]
            mu = None if mu is None else mu[ok]
            proxy = None if proxy is None else proxy[ok]
        out.append((dc.ravel(), None if mu is None else mu.ravel(), None if proxy is None else proxy.ravel()))
    return out, float(d[..., 0].size / x[..., 0].size)


def _robust_var(z: np.ndarray) -> float:
    """``(median |z| / 0.6745)^2``: the variance of a zero-mean Gaussian, robust to outliers."""
    return float((np.median(np.abs(z)) / _MAD) ** 2)


def _fit_affine(z: np.ndarray, mu: np.ndarray, proxy: np.ndarray, bins: int) -> tuple[float, float]:
    """Fit ``var(z) = a mu + b``, a, b >= 0, by weighted least squares over intensity bins.

    Samples are binned by ``proxy``, a smoother (hence almost noise-free) intensity: binning
    by the noisy ``mu`` itself would select on its noise and flatten the fitted slope
    (regression dilution). Each bin's variance is the robust (MAD) one, its intensity the
    mean ``mu``, its weight ``count / var^2`` (the inverse variance of a variance estimate).
    """
    edges = np.unique(np.quantile(proxy, np.linspace(0, 1, bins + 1)))
    idx = np.clip(np.searchsorted(edges, proxy, side="right") - 1, 0, len(edges) - 2)
    m, v, n = [], [], []
    for b in range(len(edges) - 1):
        sel = idx == b
        cnt = int(sel.sum())
        if cnt < 50:
            continue
        m.append(float(mu[sel].mean()))
        v.append(_robust_var(z[sel]))
        n.append(cnt)
    return _wls_line(np.array(m), np.array(v), np.array(n, dtype=np.float64))


def _wls_line(m: np.ndarray, v: np.ndarray, n: np.ndarray) -> tuple[float, float]:
    """``v ~ a m + b`` with a, b >= 0, weights ``n / fitted^2`` (iteratively reweighted)."""
    if len(m) < 2 or np.ptp(m) <= 0:
        return 0.0, float(np.average(v, weights=n)) if len(v) else 0.0
    wgt = n / np.maximum(v, 1e-30) ** 2
    a = b = 0.0
    for _ in range(3):
        sw = np.sqrt(wgt)
        a, b = np.linalg.lstsq(np.stack([m, np.ones_like(m)], axis=1) * sw[:, None], v * sw, rcond=None)[0]
        if b < 0:
            a, b = float(np.sum(wgt * m * v) / np.sum(wgt * m * m)), 0.0
        if a < 0:
            a, b = 0.0, float(np.sum(wgt * v) / np.sum(wgt))
        wgt = n / np.maximum(a * m + b, 1e-30) ** 2
    return float(a), float(b)


def estimate(
    lf: Any,
    model: str = "gaussian",
    *,
    method: str = "hypercone",
    slope_range: tuple[float, float] = DEFAULT_SLOPES,
    margin: float = 2.5,
    bins: int = 16,
    spectrum: Spectrum | None = None,
) -> NoiseModel:
    """Estimate the noise of a light field without ground truth.

    Parameters
    ----------
    lf : LightField or array_like, shape (Nt, Ns, Nv, Nu[, C])
        Intensities (nominally [0, 1]); samples with weight 0 or non-finite are ignored.
    model : {"gaussian", "poisson-gaussian"}
        White Gaussian noise of one ``sigma`` per channel, or signal-dependent noise of
        variance ``a x + b`` (shot noise with gain ``a`` plus read noise ``b``).
    method : {"hypercone", "spectral", "mad"}
        Noise-only frequencies outside every plane in ``slope_range``, measured per pixel
        after an inverse transform (default) or directly in the frequency domain
        (``spectral``: Gaussian model only, cheaper, less robust); or Donoho's per-view
        wavelet MAD (biased upward by fine texture).
    slope_range : (float, float)
        Slopes (pixels per view step) the scene may occupy; frequencies near their planes
        are not used. Wider is safer but keeps fewer frequencies. Default (-4, 4).
    margin : float
        Distance, in angular bins, a kept frequency must have from every plane (>= 0.5).
    bins : int
        Intensity bins for the Poisson-Gaussian fit (2 .. 256).
    spectrum : Spectrum, optional
        A precomputed :func:`spectrum` of the same light field (saves one FFT per channel).

    Returns
    -------
    NoiseModel

    Raises
    ------
    ParameterError
        Bad parameter, or no frequency is far enough from every plane (too few views for
        ``slope_range`` and ``margin``).
    """
    model = _checks.choice("model", model, MODELS)
    method = _checks.choice("method", method, METHODS)
    rng = _check_slope_range(slope_range)
    margin = _checks.number("margin", margin, lo=0.5, hi=64)
    bins = _checks.number("bins", bins, lo=2, hi=256, integer=True)
    if spectrum is not None and not isinstance(spectrum, Spectrum):
        raise ParameterTypeError(f"spectrum must be a gpulf.noise.Spectrum, got {type(spectrum).__name__}")
    pg = model == "poisson-gaussian"
    if pg and method == "spectral":
        raise ParameterError("method='spectral' estimates a Gaussian level only; use method='hypercone' or 'mad'")
    x, valid = (spectrum.data, spectrum.valid) if spectrum is not None else _data(lf)
    if method == "spectral":
        spec = spectrum if spectrum is not None else _spectrum(x, valid)
        _check_angular(spec.shape, method)
        sig, fraction, count = _spectral_sigma(spec, rng, margin)
        return NoiseModel(model=model, sigma=sig, method=method, slope_range=_with_zero(rng),
                          fraction=fraction, samples=count)
    if method == "hypercone":
        spec = spectrum if spectrum is not None else _spectrum(x, valid)
        _check_angular(spec.shape, method)
        parts, fraction = _residual_hypercone(spec, rng, margin, pg)
        means = spec.mean
    else:
        parts, fraction = _residual_mad(x, valid, pg)
        means = _channel_means(x, valid)
    sig, gains, reads = [], [], []
    for c, (z, mu, proxy) in enumerate(parts):
        if z.size < 16:
            raise ParameterError(f"noise estimation: only {z.size} usable residual samples; the light field is too small")
        if pg:
            a, b = _fit_affine(z, mu, proxy, bins)
            gains.append(a)
            reads.append(b)
            sig.append(math.sqrt(max(a * means[c] + b, 0.0)))
        else:
            sig.append(math.sqrt(_robust_var(z)))
    return NoiseModel(
        model=model,
        sigma=tuple(sig),
        gain=tuple(gains) if pg else None,
        read_variance=tuple(reads) if pg else None,
        method=method,
        slope_range=_with_zero(rng) if method == "hypercone" else None,
        fraction=fraction,
        samples=int(parts[0][0].size),
    )
