"""Automatic tuning without ground truth: noise level, slope range, SURE-optimal passbands.

The filter being tuned is the exact one gpulf applies: :func:`gpulf.reference.filter_fft`
(circular, ``normalize=True``, no weight, ``clamp=False``). Without a weight its normalising
channel is ``H(0)``, which is 1 for every designed passband, so the filter is the linear
shift-invariant operator ``A = F^-1 diag(H) F`` (``N = Nt Ns Nv Nu`` samples per channel, H
real and point-symmetric, so ``A`` is real and symmetric).

**SURE.** For ``y = x + n`` with independent zero-mean noise of variances ``v_i``,
``E ||A y - y||^2 = ||(A - I) x||^2 + sum_i v_i sum_j (A - I)_ji^2`` and
``E ||A y - x||^2 = ||(A - I) x||^2 + sum_i v_i sum_j A_ji^2``, hence

    SURE = ||A y - y||^2 - sum_i v_i + 2 sum_i A_ii v_i.

A circulant ``A`` has the constant diagonal ``A_ii = tr(A) / N = sum_k H_k / N``, so only the
total noise variance ``sum_i v_i`` enters: ``N sigma^2`` for white Gaussian noise, and for
Poisson-Gaussian noise (``v_i = a x_i + b``) its unbiased estimate ``a sum_i y_i + N b``.
This is the Poisson-Gaussian choice made here: no variance-stabilising transform, the
unbiased risk of the linear filter applied to the raw data, exact in expectation for any
independent noise with that mean variance (it needs second moments only). By Parseval
(numpy's unnormalised DFT), per channel ``c``:

    SURE_c = (1/N) sum_k (H_k - 1)^2 |Y_ck|^2 - N s_c + 2 s_c sum_k H_k,    s_c = mean variance,

and the reported ``predicted_mse = sum_c SURE_c / (N C)``: the mean squared error per sample
of the **whole 4D light field** (every view, every channel) after filtering.

**Cost.** Written per frequency bin, ``SURE = (1/N) sum_k (A_k H_k^2 - 2 B_k H_k) + const``
with ``A_k = sum_c |Y_ck|^2`` and ``B_k = sum_c (|Y_ck|^2 - N s_c)``; the true squared error
against a clean ``x`` has the same form with ``B_k = sum_c Re(Y_ck conj X_ck)`` (that is what
:func:`oracle` minimises). After one real FFT per channel the sum runs over a quarter of the
spectrum: the ``rfftn`` half (multiplicity 2 except at ``Omega_u = 0`` and the even-length
Nyquist plane) folded once more by the ``(t, v)`` reflection, under which every designed
passband is symmetric (``design`` enforces it). The DC term is exact by hand
(``H(0) = 1``). Every passband family factors:

- plane, dual-fan, 4D Gaussian: ``F_tv(Omega_t, Omega_v) F_su(Omega_s, Omega_u)``, two 2D
  arrays from the :mod:`gpulf.design` builders (``fan2d`` for the dual-fan, which is its
  definition; ``line2d`` for the plane and ``gaussian`` on a ``(N, 1, N, 1)`` shape, exact for
  the Gaussian rolloff), so a batch of K candidates is two matrix products
  ``(Nt Nv/2) x (Ns Nu/2) x K``;
- hypercone: built once by :func:`gpulf.design.hypercone` at a reference bandwidth ``b0``;
  the Gaussian rolloff ``exp(-d2 ln(sqrt 2) / bw^2)`` gives every other bandwidth exactly as
  ``H0 ** ((b0 / bw)^2)``;
- hyperfan = hypercone(``hypercone_bw``) x dual-fan(``slope1, slope2, bw``).

The search is a coarse grid (slopes around :func:`estimate_slopes`' range, bandwidths a factor
2 apart) followed by compass searches over all parameters from the best grid points, in
float32; for a boundary other than ``circular`` a pattern search (:func:`_pattern`) on the
applied filter's SURE refines the best of them, whose SURE over the whole light field is
``predicted_mse`` (float64). The noise level and slope range come from :mod:`gpulf.noise` and :func:`estimate_slopes` on at most
``estimate_samples`` samples per channel (a central crop of the views). The tuned passbands
use design's default Gaussian rolloff.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import replace, dataclass, field
from typing import Any

import numpy as np
import scipy.fft as sfft

from . import _checks, design, fir, noise
from .errors import ParameterError, ParameterTypeError
from .noise import NoiseModel, Spectrum

__all__ = [
    "FAMILIES",
    "bandwidth_floor",
    "SlopeEstimate",
    "TuneResult",
    "estimate_sigma",
    "estimate_slopes",
    "sure",
    "sure_applied",
    "auto",
    "oracle",
]

#: Passband families :func:`auto` can tune, and the parameters it chooses for each.
FAMILIES: dict[str, tuple[str, ...]] = {
    "hyperfan": ("slope1", "slope2", "bw", "hypercone_bw"),
    "plane": ("slope", "bw"),
    "dualfan": ("slope1", "slope2", "bw"),
    "hypercone": ("bw",),
    "gaussian": ("bw",),
}

#: Default bandwidth search range, cycles/sample (-3 dB distance). The lower end is the
#: floor :func:`bandwidth_floor` unless a ``bw_range`` is given.
BW_RANGE = (0.002, 0.32)
#: Default search range of the spatial band, cycles/sample: from a strong blur to about no
#: band (-3 dB beyond the Nyquist radius along an axis).
SPATIAL_RANGE = (0.02, 0.64)
#: The slopes are searched within the estimated range widened on each side by
#: ``max(fraction x its width, pixels per view step)``.
SLOPE_MARGIN = (0.25, 0.25)
#: Least ``slope2 - slope1`` of a tuned fan (pixels per view step) unless degenerate shapes
#: are allowed: a narrower fan is a plane, which the plane family covers.
MIN_FAN = 0.1

_AXES = (0, 1, 2, 3)
_KERNEL_BINS = 0.6  # std, in angular bins, of a Hann-windowed plane's main lobe (power)
_COHERENT_BINS = 1.5  # a bin this close to a plane counts as explained by it
_NOISE_WIDEN = 0.5  # pixels per view: margin around the slope estimate for the noise region
_CACHE_BYTES = 256 * 2**20  # hypercone factors kept for reuse


def _prepare(lf: Any, name: str = "lf") -> np.ndarray:
    """The light field's samples (Nt, Ns, Nv, Nu, C); non-finite ones take the channel mean."""
    x, valid = noise._data(lf, name)
    if valid is not None and not valid.all():
        x = np.where(valid[..., None], x, noise._channel_means(x, valid).astype(x.dtype))
    return x


def _check_views(shape: Sequence[int], what: str) -> None:
    if max(shape[0], shape[1]) < 3:
        raise ParameterError(
            f"{what} needs at least 3 views along t or s (the angular axes carry the slope), "
            f"got a {shape[0]}x{shape[1]} grid"
        )


def _variances(sigma: Any, nchan: int) -> np.ndarray:
    """Per-channel mean noise variance from a NoiseModel, a number or one number per channel."""
    if isinstance(sigma, NoiseModel):
        if sigma.channels != nchan:
            raise ParameterError(f"sigma: the noise model has {sigma.channels} channel(s), the light field {nchan}")
        vals = sigma.sigma
    else:
        vals = _checks.vector("sigma", sigma, nchan, lo=0, hi=1e3)
    return np.asarray(vals, dtype=np.float64) ** 2


# --- noise level and slope range -----------------------------------------------------------


def estimate_sigma(lf: Any) -> float:
    """White Gaussian noise level of a light field, ``sqrt(mean_c sigma_c^2)``, intensity units.

    :func:`gpulf.noise.estimate` over the slope range :func:`estimate_slopes` finds (widened
    by 0.5 pixel per view step) rather than the default +-4: several times more noise-only
    frequencies, half the spread. The slope estimate's own noise floor is the quick
    ``method="spectral"`` level.
    """
    x = _prepare(lf)
    _check_views(x.shape, "estimate_sigma")
    return _two_stage_noise(x, "gaussian", noise._spectrum(x, None), 4.0)[0].rms_sigma


def _two_stage_noise(x: np.ndarray, model: str, spec: Spectrum, slope_limit: float):
    """(NoiseModel, SlopeEstimate): a quick spectral level for the slope estimate's noise
    floor, then the noise model over the slope range found."""
    first = noise.estimate(x, "gaussian", method="spectral", spectrum=spec, slope_range=(-slope_limit, slope_limit))
    est = estimate_slopes(x, sigma=first, slope_limit=slope_limit, spectrum=spec)
    lo, hi = est.range
    try:
        rng = (lo - _NOISE_WIDEN, hi + _NOISE_WIDEN)
        return noise.estimate(x, model, spectrum=spec, slope_range=rng), est
    except ParameterError:  # the widening pushed past slope_limit and left no noise-only frequency
        return noise.estimate(x, model, spectrum=spec, slope_range=(-slope_limit, slope_limit)), est


@dataclass(frozen=True)
class SlopeEstimate:
    """The slope range holding most of a light field's (above-noise) spectral energy.

    Attributes
    ----------
    slope1, slope2 : float
        The range, pixels per view step, ascending: the central ``coverage`` of the energy.
    confidence : float
        ``signal_fraction * lambertian_fraction``, in [0, 1].
    signal_fraction : float
        ``1 - (expected noise energy) / (energy)`` over the analysed frequencies, clipped at 0.
    lambertian_fraction : float
        Fraction of the above-noise energy within 1.5 angular bins of a plane whose slope lies
        in ``[slope1, slope2]``.
    mode : float
        Slope of the largest energy.
    slopes : ndarray (M,)
        Candidate slopes.
    histogram : ndarray (M,)
        Energy fraction per candidate slope (sums to 1), deconvolved from the angular
        resolution of each frequency.
    coverage : float
    bins : int
        Frequency bins the estimate used.
    """

    slope1: float
    slope2: float
    confidence: float
    signal_fraction: float
    lambertian_fraction: float
    mode: float
    slopes: np.ndarray = field(repr=False)
    histogram: np.ndarray = field(repr=False)
    coverage: float = 0.95
    bins: int = 0

    @property
    def range(self) -> tuple[float, float]:
        return (self.slope1, self.slope2)

    def interval(self, coverage: float) -> tuple[float, float]:
        """The central ``coverage`` of the histogram (``range`` is ``interval(self.coverage)``)."""
        cov = _checks.number("coverage", coverage, lo=0, lo_open=True, hi=1)
        return _central(self.slopes, self.histogram, cov)

    def to_dict(self) -> dict:
        return {
            "slope1": self.slope1, "slope2": self.slope2, "confidence": self.confidence,
            "signal_fraction": self.signal_fraction, "lambertian_fraction": self.lambertian_fraction,
            "mode": self.mode, "coverage": self.coverage, "bins": self.bins,
        }


def estimate_slopes(
    lf: Any,
    *,
    sigma: Any = None,
    slope_limit: float = 4.0,
    step: float = 0.05,
    coverage: float = 0.95,
    max_bins: int = 6000,
    iterations: int = 40,
    seed: int = 0,
    spectrum: Spectrum | None = None,
) -> SlopeEstimate:
    """Estimate the slope range of a light field from its windowed 4D spectrum (one FFT).

    Every frequency bin ``k`` well above the noise floor (``|X_k|^2 > 8`` times the noise's
    expected power) and of spatial frequency above 1.5 bins votes for the slopes whose plane
    passes near it: its likelihood for slope ``m`` is a Gaussian in the (aliased) angular
    distance ``wrap(Omega_ang + m Omega_spatial)``, in bins, of width the Hann main lobe. A
    high spatial frequency pins the slope down, a low one hardly at all; an EM deconvolution
    (a mixture over the slope grid, weighted by the bins' energy above the noise) turns the
    votes into a slope histogram whose central ``coverage`` is the range.

    Parameters
    ----------
    lf : LightField or array_like, shape (Nt, Ns, Nv, Nu[, C])
    sigma : NoiseModel, float or per-channel sequence, optional
        Noise level (default: :func:`gpulf.noise.estimate`).
    slope_limit : float
        Candidate slopes span ``[-slope_limit, slope_limit]`` pixels per view step.
    step : float
        Slope grid spacing.
    coverage : float
        Fraction of the energy the range holds, in (0, 1].
    max_bins : int
        At most this many bins (a fixed random subset) enter the deconvolution.
    iterations : int
        EM iterations.
    seed : int
        Seed of that subset (the result is deterministic).
    spectrum : Spectrum, optional
        A precomputed :func:`gpulf.noise.spectrum` of ``lf``.

    Returns
    -------
    SlopeEstimate
    """
    limit = _checks.number("slope_limit", slope_limit, lo=0.05, hi=100)
    step = _checks.number("step", step, lo=1e-3, hi=limit)
    coverage = _checks.number("coverage", coverage, lo=0, lo_open=True, hi=1)
    max_bins = _checks.number("max_bins", max_bins, lo=100, hi=10**7, integer=True)
    iterations = _checks.number("iterations", iterations, lo=1, hi=10**4, integer=True)
    seed = _checks.number("seed", seed, lo=0, integer=True)
    if spectrum is not None and not isinstance(spectrum, Spectrum):
        raise ParameterTypeError(f"spectrum must be a gpulf.noise.Spectrum, got {type(spectrum).__name__}")
    spec = spectrum if spectrum is not None else noise.spectrum(lf)
    nt, ns, nv, nu = spec.shape
    _check_views(spec.shape, "estimate_slopes")
    nchan = spec.X.shape[0]
    if sigma is None:
        sigma = noise.estimate(lf, spectrum=spec)
    floor = float(_variances(sigma, nchan).sum()) * spec.sum_w2

    power = np.zeros(spec.X.shape[1:])
    for c in range(nchan):
        power += spec.X[c].real.astype(np.float64) ** 2 + spec.X[c].imag.astype(np.float64) ** 2
    ft, fs, fv = (np.fft.fftfreq(n) for n in (nt, ns, nv))
    fu = np.fft.rfftfreq(nu)
    mult = _rfft_multiplicity(nu)
    radius = np.hypot(fv[:, None], fu[None, :])  # (Nv, Nuh)
    analysed = np.broadcast_to(radius > 1.5 / min(nv, nu), power.shape)
    total = float((power * mult)[analysed].sum())
    noise_total = floor * float(np.broadcast_to(mult, power.shape)[analysed].sum())
    signal_fraction = max(0.0, 1.0 - noise_total / total) if total > 0 else 0.0
    excess = np.maximum(power - floor, 0.0) * mult
    strong = np.flatnonzero((analysed & (power > 8.0 * floor)).ravel())
    grid = np.arange(-limit, limit + step / 2, step)
    if strong.size == 0:
        flat = np.full(grid.size, 1.0 / grid.size)
        return SlopeEstimate(-limit, limit, 0.0, signal_fraction, 0.0, 0.0, grid, flat, coverage, 0)
    if strong.size > max_bins:
        strong = np.sort(np.random.default_rng(seed).choice(strong, max_bins, replace=False))
    wk = excess.ravel()[strong]
    it, is_, iv, iu = np.unravel_index(strong, power.shape)
    like = _plane_likelihood(grid, ft[it], fs[is_], fv[iv], fu[iu], nt, ns)
    p = np.full(grid.size, 1.0 / grid.size)
    wsum = wk.sum()
    for _ in range(iterations):  # einsum, not BLAS: a small product, where threads only contend
        p *= np.einsum("mk,k->m", like, wk / np.maximum(np.einsum("m,mk->k", p, like), 1e-300)) / wsum
    p /= p.sum()
    lo, hi = _central(grid, p, coverage)
    inside = (grid >= lo - 1e-12) & (grid <= hi + 1e-12)
    near = like[inside].max(axis=0) >= math.exp(-(_COHERENT_BINS**2) / (2 * _KERNEL_BINS**2))
    lam = float(wk[near].sum() / wsum)
    return SlopeEstimate(
        slope1=lo, slope2=hi, confidence=signal_fraction * lam, signal_fraction=signal_fraction,
        lambertian_fraction=lam, mode=float(grid[np.argmax(p)]), slopes=grid, histogram=p,
        coverage=coverage, bins=int(strong.size),
    )


def _central(grid: np.ndarray, p: np.ndarray, coverage: float) -> tuple[float, float]:
    """Slopes between which the central ``coverage`` of a histogram lies."""
    cdf = np.cumsum(p) / p.sum()
    tail = (1.0 - coverage) / 2.0
    lo = float(grid[min(np.searchsorted(cdf, tail), grid.size - 1)])
    hi = float(grid[min(np.searchsorted(cdf, 1.0 - tail), grid.size - 1)])
    return lo, hi


def _plane_likelihood(grid, at, as_, bv, bu, nt: int, ns: int) -> np.ndarray:
    """(M, K): Gaussian in the aliased angular distance (bins) of K bins from M planes."""
    like = np.empty((grid.size, at.size))
    for i, m in enumerate(grid):
        et = at + m * bv
        et -= np.floor(et + 0.5)
        es = as_ + m * bu
        es -= np.floor(es + 0.5)
        like[i] = -((et * nt) ** 2 + (es * ns) ** 2) / (2 * _KERNEL_BINS**2)
    return np.exp(like, out=like)


def _rfft_multiplicity(n: int) -> np.ndarray:
    """How often each rfft bin of an n-length axis stands in the full spectrum: 1 or 2."""
    m = np.full(n // 2 + 1, 2.0)
    m[0] = 1.0
    if n % 2 == 0:
        m[-1] = 1.0
    return m


# --- the objective on the reduced spectrum --------------------------------------------------


def _reflect4(h: np.ndarray) -> np.ndarray:
    """``h(-Omega)`` for an FFT-order 4D array."""
    return np.roll(np.flip(h, _AXES), 1, _AXES)


class _Objective:
    """``total(H) = (1/N) sum_k m_k (A_k H_k^2 - 2 B_k H_k) + const`` over the reduced spectrum.

    ``total`` is the summed squared error over all samples and channels. Arrays are stored as
    matrices ``(Nt * Nvh, Ns * Nuh)``: rows ``(t, v)``, columns ``(s, u)``, so a factored
    passband ``F_tv F_su`` needs two matrix-vector products. The search runs on float32
    copies (half the memory traffic; its relative error, about 1e-5 of the MSE, only matters
    for steps far below any PSNR difference); ``exact=True`` evaluates in float64.
    """

    def __init__(self, shape: tuple[int, int, int, int], A: np.ndarray, B: np.ndarray | float, const: float,
                 channels: int, hypercone_method: str, b0: float):
        """``A`` and ``B``: half spectra (Nt, Ns, Nv, Nu//2+1); a number ``B`` means ``A - B``."""
        self.shape = shape
        nt, ns, nv, nu = shape
        self.nvh, self.nuh = nv // 2 + 1, nu // 2 + 1
        self.N = nt * ns * nv * nu
        self.channels = channels
        self.A = self._reduce(A)
        self.B = self.A - B * self._multiplicity() if np.isscalar(B) else self._reduce(B)
        self._A32, self._B32 = self.A.astype(np.float32), self.B.astype(np.float32)
        self.const = const
        self._method = hypercone_method
        self._b0 = b0
        self._log_hc: np.ndarray | None = None
        self._log_hc32: np.ndarray | None = None
        self._hc_cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._factor_cache: dict[tuple, np.ndarray] = {}
        self.evaluations = 0

    def _inner(self) -> np.ndarray:
        """v rows whose (t, v) mirror lies outside 0..Nv/2 (they are folded onto)."""
        return np.arange(1, (self.shape[2] + 1) // 2)

    def _reduce(self, a: np.ndarray) -> np.ndarray:
        """Half spectrum (Nt, Ns, Nv, Nuh) -> weighted, (t, v)-folded matrix; DC zeroed."""
        nt, ns, nv, nu = self.shape
        out = a[:, :, : self.nvh].copy()
        inner = self._inner()
        if inner.size:
            neg_t = (-np.arange(nt)) % nt
            out[:, :, inner] += a[:, :, nv - inner][neg_t]
        out *= _rfft_multiplicity(nu)
        out[0, 0, 0, 0] = 0.0  # H(0) = 1 always: its term is in const
        return np.ascontiguousarray(out.transpose(0, 2, 1, 3)).reshape(nt * self.nvh, ns * self.nuh)

    def _multiplicity(self) -> np.ndarray:
        """How many full-spectrum bins each reduced bin stands for (DC: 0, as in _reduce)."""
        nt, ns = self.shape[:2]
        fold = np.ones(self.nvh)
        fold[self._inner()] = 2.0
        m = np.outer(np.tile(fold, nt), np.tile(_rfft_multiplicity(self.shape[3]), ns))
        m[0, 0] = 0.0
        return m

    def cut4(self, H: np.ndarray) -> np.ndarray:
        """A full (Nt, Ns, Nv, Nu) FFT-order passband on the reduced domain (matrix)."""
        nt, ns = self.shape[:2]
        return np.ascontiguousarray(H[:, :, : self.nvh, : self.nuh].transpose(0, 2, 1, 3)).reshape(
            nt * self.nvh, ns * self.nuh)

    # factors -------------------------------------------------------------------------

    def factor(self, kind: str | None, params: tuple, pair: str, spatial_bw: float | None = None) -> np.ndarray:
        """The (t, v) or (s, u) factor of a separable passband, reduced and flattened.

        ``design.dualfan`` is by definition ``fan2d(t, v) x fan2d(s, u)``; ``design.plane``
        with the Gaussian rolloff is ``line2d(t, v) x line2d(s, u)`` (``exp`` of a sum, and
        the symmetrisation of a product of two nonnegative factors is the product of their
        symmetrisations); ``design.gaussian`` likewise, built on a shape whose other pair
        of axes has length 1. The spatial band with the Gaussian rolloff is
        ``spatial_band(v) x spatial_band(u)`` (``exp`` of a sum again), so each factor takes
        its axis' share; ``kind=None`` is that share alone. Square grids with square views
        share one factor.
        """
        nt, ns, nv, nu = self.shape
        na, nx, keep = (nt, nv, self.nvh) if pair == "tv" else (ns, nu, self.nuh)
        key = (kind, params, spatial_bw, na, nx, keep)
        f = self._factor_cache.get(key)
        if f is None:
            if kind == "dualfan":
                full = design.fan2d((na, nx), *params, precision="double")
            elif kind == "plane":
                full = design.line2d((na, nx), *params, precision="double")
            elif kind == "gaussian":
                full = design.gaussian((na, 1, nx, 1), *params, precision="double")[:, 0, :, 0]
            else:
                full = np.ones((na, nx))
            if spatial_bw is not None:
                full = full * design.spatial_band((nx,), spatial_bw, precision="double")[None, :]
            f = np.ascontiguousarray(full[:, :keep]).ravel()
            self._factor_cache[key] = f
        return f

    def hypercone(self, bw: float, exact: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """``(A H_hc^2, B H_hc)`` for a hypercone bandwidth (float32 ones kept in a cache)."""
        if not exact:
            hit = self._hc_cache.pop(bw, None)
            if hit is not None:
                self._hc_cache[bw] = hit  # most recently used last
                return hit
        if self._log_hc is None:
            # single precision, as design's own filters: at the smallest bandwidth of the
            # search the rescaled response is within 4e-4 of a direct double-precision build
            # (1e-5 on its sum), for half the cost of a double build
            h0 = self.cut4(design.hypercone(self.shape, self._b0, method=self._method)).astype(np.float64)
            with np.errstate(divide="ignore"):
                self._log_hc = np.log(h0)  # ln H0 = -d2 ln(sqrt 2) / b0^2
            self._log_hc32 = self._log_hc.astype(np.float32)
        scale = (self._b0 / bw) ** 2
        if exact:
            hc = np.exp(self._log_hc * scale)
            return self.A * (hc * hc), self.B * hc
        hc = self._log_hc32 * np.float32(scale)
        np.exp(hc, out=hc)
        out = (self._A32 * (hc * hc), self._B32 * hc)
        if len(self._hc_cache) >= max(4, _CACHE_BYTES // (out[0].nbytes + out[1].nbytes)):
            self._hc_cache.pop(next(iter(self._hc_cache)))
        self._hc_cache[bw] = out
        return out

    # evaluation ----------------------------------------------------------------------

    def totals(self, hc_bw: float | None, ftv: np.ndarray | None, fsu: np.ndarray | None,
               exact: bool = False) -> np.ndarray:
        """Total squared error for K candidates sharing one hypercone factor (or none).

        ``ftv`` (K, Nt*Nvh) and ``fsu`` (K, Ns*Nuh) are the separable factors, or None for 1.
        """
        if hc_bw is not None:
            qa, qb = self.hypercone(hc_bw, exact)
        else:
            qa, qb = (self.A, self.B) if exact else (self._A32, self._B32)
        if ftv is None:
            vals = np.array([qa.sum(dtype=np.float64) - 2.0 * qb.sum(dtype=np.float64)])
        else:
            fsu = fsu.astype(qa.dtype)
            ra = (qa @ (fsu * fsu).T).astype(np.float64)  # (rows, K)
            rb = (qb @ fsu.T).astype(np.float64)
            vals = np.einsum("kr,rk->k", ftv * ftv, ra) - 2.0 * np.einsum("kr,rk->k", ftv, rb)
        self.evaluations += vals.size
        return vals / self.N + self.const


def _spectra(x: np.ndarray):
    """rfftn of each channel (input precision)."""
    for c in range(x.shape[-1]):
        yield sfft.rfftn(x[..., c], axes=_AXES)


def _power(Y: np.ndarray) -> np.ndarray:
    return Y.real.astype(np.float64) ** 2 + Y.imag.astype(np.float64) ** 2


def _sure_objective(x: np.ndarray, var: np.ndarray, method: str, b0: float) -> _Objective:
    """SURE (per-bin A = |Y|^2, B = |Y|^2 - N s) summed over channels."""
    shape = x.shape[:4]
    N = math.prod(shape)
    A = None
    const = 0.0
    mult = _rfft_multiplicity(shape[3])
    for c, Y in enumerate(_spectra(x)):
        P = _power(Y)
        if A is None:
            A = P
        else:
            A += P
        # sum over k != 0 of (P_k - N s) / N (Parseval: sum (y - mean)^2 - (N - 1) s),
        # plus the DC bin's exact N s / N (H(0) = 1)
        const += _ac_energy(P, mult, N) - (N - 2) * var[c]
    return _Objective(shape, A, N * float(np.sum(var)), const, x.shape[-1], method, b0)


def _ac_energy(P: np.ndarray, mult: np.ndarray, N: int) -> float:
    """``sum_{k != 0} |Y_k|^2 / N`` from a half-spectrum power (= sum (y - mean)^2)."""
    return (float(np.dot(P.reshape(-1, P.shape[-1]).sum(axis=0), mult)) - float(P[0, 0, 0, 0])) / N


def _true_objective(x: np.ndarray, clean: np.ndarray, method: str, b0: float) -> _Objective:
    """True squared error against ``clean`` (A = |Y|^2, B = Re(Y conj X))."""
    shape = x.shape[:4]
    N = math.prod(shape)
    A = B = None
    const = 0.0
    mult = _rfft_multiplicity(shape[3])
    for c, (Y, X) in enumerate(zip(_spectra(x), _spectra(clean))):
        P = _power(Y)
        A = P if A is None else A + P
        Bc = Y.real.astype(np.float64) * X.real + Y.imag.astype(np.float64) * X.imag
        B = Bc if B is None else B + Bc
        # sum_{k != 0} |X_k|^2 / N, and the DC bin's |Y_0 - X_0|^2 / N
        const += _ac_energy(_power(X), mult, N) + abs(complex(Y[0, 0, 0, 0]) - complex(X[0, 0, 0, 0])) ** 2 / N
    return _Objective(shape, A, B, const, x.shape[-1], method, b0)


def sure(lf: Any, H: np.ndarray, sigma: Any) -> float:
    """Stein's unbiased estimate of the per-sample MSE of ``filter_fft(lf, H, clamp=False)``.

    Parameters
    ----------
    lf : LightField or array_like, shape (Nt, Ns, Nv, Nu[, C])
        The noisy light field.
    H : ndarray (Nt, Ns, Nv, Nu)
        Passband in FFT order, the light field's size (no padding). Like ``filter_fft`` this
        uses its symmetric part and the normalised filter divides by ``H(0)``.
    sigma : NoiseModel, float or per-channel sequence
        Noise standard deviation (for a Poisson-Gaussian model, the root-mean-square level).

    Returns
    -------
    float
        Predicted mean squared error per sample of the whole 4D light field, all channels.
    """
    x = _prepare(lf)
    h = np.asarray(H)
    if h.dtype.kind not in "biuf" or h.shape != x.shape[:4]:
        raise ParameterError(f"H must be a real array of the light field's shape {x.shape[:4]}, got {h.shape} {h.dtype}")
    h = h.astype(np.float64)
    h = (h + _reflect4(h)) / 2.0
    if not np.isfinite(h).all() or h[0, 0, 0, 0] <= _checks.MIN_WEIGHT:
        raise ParameterError(f"H must be finite with H(0) > {_checks.MIN_WEIGHT:g} (the normalised filter divides by it)")
    var = _variances(sigma, x.shape[-1])
    nuh = x.shape[3] // 2 + 1
    heff = h[..., :nuh] / h[0, 0, 0, 0]
    mult = _rfft_multiplicity(x.shape[3])
    N = math.prod(x.shape[:4])
    trace = float((heff * mult).sum())
    total = 0.0
    for c, Y in enumerate(_spectra(x)):
        total += float((mult * (heff - 1.0) ** 2 * _power(Y)).sum()) / N - N * var[c] + 2.0 * var[c] * trace
    return total / (N * x.shape[-1])


def sure_applied(lf: Any, passband: design.Passband, sigma: Any, boundary: str | None = None) -> float:
    """Stein's unbiased estimate of the per-sample MSE of ``gpulf.filter(lf, passband,
    boundary=boundary, clamp=False)``: the filter gpulf applies, with its angular boundary
    treatment (:mod:`gpulf.boundary`; None: the default), not the circular one :func:`sure`
    scores.

    Parameters
    ----------
    lf : LightField or array_like, shape (Nt, Ns, Nv, Nu[, C])
        The noisy light field.
    passband : gpulf.design.Passband
    sigma : NoiseModel, float or per-channel sequence
        Noise standard deviation (root-mean-square level for a Poisson-Gaussian model).
    boundary : {None, "slope", "reflect", "zero"}

    Returns
    -------
    float
        Predicted mean squared error per sample of the whole 4D light field, all channels.
        One filtering pass (frequency method) and the filter's diagonal, from the kernel's
        folded self weights (:func:`gpulf.boundary.self_weights`).
    """
    if not isinstance(passband, design.Passband):
        raise ParameterTypeError(f"passband must be a gpulf.design.Passband, got {type(passband).__name__}")
    x = _prepare(lf)
    var = _variances(sigma, x.shape[-1])
    return _applied_total(x, passband, boundary, var) / x.size


# --- the search --------------------------------------------------------------------------


@dataclass(frozen=True)
class TuneResult:
    """A tuned passband.

    Attributes
    ----------
    family : str
    passband : gpulf.design.Passband
        ``design.passband(family, **params)``: call it with the light field's shape for H.
    params : dict
        The chosen parameters (slopes in pixels per view step, bandwidths in cycles/sample).
    predicted_mse : float
        Mean squared error per sample of the whole 4D light field (all views and channels)
        after the filter tuned for (``boundary``; unclamped): SURE for :func:`auto`, the true
        error against the clean light field for :func:`oracle`. Clamping to [0, 1] can only
        lower it when the clean light field lies in [0, 1].
    sigma : tuple of float
        Noise level per channel used (root-mean-square for a Poisson-Gaussian model).
    objective : {"sure", "true"}
    time_s : float
        Wall time of the whole call (noise and slope estimation included).
    evaluations : int
        Candidate passbands scored.
    noise : NoiseModel or None
        The estimated noise model (None when ``sigma`` was given).
    slopes : SlopeEstimate or None
        The slope estimate that placed the grid (None when ``slopes`` was given).
    timings : dict
        Seconds per stage.
    on_bound : dict
        Parameters that ended on a bound of their search, ``{name: "lower 0.026"}``: the best
        value may lie beyond it (widen ``bw_range``, ``spatial_range`` or the slope range, or
        allow degenerate shapes) or the family does not fit the data there.
    boundary : str
        What the parameters were tuned for (:data:`BOUNDARIES`).
    """

    family: str
    passband: design.Passband
    params: dict
    predicted_mse: float
    sigma: tuple[float, ...]
    objective: str
    time_s: float
    evaluations: int
    noise: NoiseModel | None = None
    slopes: SlopeEstimate | None = None
    timings: dict = field(default_factory=dict)
    on_bound: dict = field(default_factory=dict)
    boundary: str = "default"

    @property
    def predicted_psnr(self) -> float:
        """``10 log10(1 / predicted_mse)`` dB (peak 1)."""
        return float(10 * math.log10(1.0 / self.predicted_mse)) if self.predicted_mse > 0 else math.inf

    def to_dict(self) -> dict:
        """JSON-ready description, for output metadata."""
        return {
            "family": self.family,
            "passband": self.passband.to_dict(),
            "params": dict(self.params),
            "predicted_mse": self.predicted_mse,
            "predicted_psnr": self.predicted_psnr,
            "predicted_for": "whole 4D light field, all channels, clamp=False, "
                             + ("filter_fft (circular)" if self.boundary == "circular" else
                                f"gpulf.filter boundary={self.boundary}"),
            "sigma": list(self.sigma),
            "objective": self.objective,
            "time_s": self.time_s,
            "evaluations": self.evaluations,
            "noise": None if self.noise is None else self.noise.to_dict(),
            "slopes": None if self.slopes is None else self.slopes.to_dict(),
            "timings": dict(self.timings),
            "on_bound": dict(self.on_bound),
            "boundary": self.boundary,
        }


#: Bandwidths live on a log lattice of this many points per coarse-grid step: the compass
#: search's steps are lattice multiples, so revisited hypercone bandwidths hit the cache.
_LATTICE = 64


@dataclass(frozen=True)
class _Space:
    """A family's search space in internal coordinates (slopes linear, bandwidths ln).

    Bandwidth coordinates are snapped to the lattice ``ln bw_lo + k * unit``.
    """

    family: str
    names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    steps: np.ndarray  # initial compass steps
    tol: np.ndarray  # the compass stops once every step is at most this
    unit: float  # bandwidth lattice spacing (ln units)
    bw_points: int  # coarse-grid bandwidths, about a factor 2 apart
    min_fan: float = 0.0  # least slope2 - slope1 of a fan (0: a plane-thin fan is allowed)

    def valid(self, q: np.ndarray) -> bool:
        """Whether ``q`` is a shape the search may return (fans at least ``min_fan`` wide)."""
        if self.min_fan <= 0 or "slope2" not in self.names:
            return True
        return abs(q[self.names.index("slope2")] - q[self.names.index("slope1")]) >= self.min_fan - 1e-9

    def value(self, i: int, v: float) -> float:
        """Coordinate ``i`` at internal value ``v`` as a passband parameter."""
        if "bw" not in self.names[i]:
            return float(v)
        if self.lower[i] == self.upper[i]:  # held fixed: exactly the given value
            return float(math.exp(self.lower[i]))
        k = round((v - self.lower[i]) / self.unit)
        return float(math.exp(self.lower[i] + k * self.unit))

    def params(self, q: np.ndarray) -> dict:
        out = {n: self.value(i, v) for i, (n, v) in enumerate(zip(self.names, q))}
        if "slope1" in out and out["slope1"] > out["slope2"]:
            out["slope1"], out["slope2"] = out["slope2"], out["slope1"]
        return out


def _separable(family: str, p: dict) -> tuple[float | None, tuple | None]:
    """A candidate's hypercone bandwidth (or None) and its separable factor
    ``(kind, params, spatial_bw)`` (or None: no separable factor)."""
    bs = p.get("spatial_bw")
    if family == "hypercone":
        return p["bw"], (None if bs is None else (None, (), bs))
    if family == "hyperfan":
        return p["hypercone_bw"], ("dualfan", (p["slope1"], p["slope2"], p["bw"]), bs)
    if family == "dualfan":
        return None, ("dualfan", (p["slope1"], p["slope2"], p["bw"]), bs)
    if family == "plane":
        return None, ("plane", (p["slope"], p["bw"]), bs)
    return None, ("gaussian", (p["bw"],), bs)


def _totals(obj: _Objective, family: str, plist: list[dict], exact: bool = False) -> np.ndarray:
    """Total squared error of each candidate (parameter dicts) on the reduced spectrum."""
    groups: dict[Any, list[int]] = {}
    factors: list[tuple | None] = []
    for i, p in enumerate(plist):
        hc, sep = _separable(family, p)
        groups.setdefault(hc, []).append(i)
        factors.append(sep)
    out = np.empty(len(plist))
    for hc, idx in groups.items():
        if factors[idx[0]] is None:
            out[idx] = obj.totals(hc, None, None, exact)[0]
            obj.evaluations += len(idx) - 1
            continue
        ftv = np.stack([obj.factor(*factors[i][:2], "tv", factors[i][2]) for i in idx])
        fsu = np.stack([obj.factor(*factors[i][:2], "su", factors[i][2]) for i in idx])
        out[idx] = obj.totals(hc, ftv, fsu, exact)
    return out


def _scorer(obj: _Objective, space: _Space, exact: bool = False) -> Callable[[list[np.ndarray]], np.ndarray]:
    """Score a list of internal-coordinate vectors: total squared error of each (inf for a
    degenerate candidate, :meth:`_Space.valid`)."""
    return _guarded(space, lambda qs: _totals(obj, space.family, [space.params(q) for q in qs], exact))


def _guarded(space: _Space, score: Callable[[list[np.ndarray]], np.ndarray]) -> Callable[[list[np.ndarray]], np.ndarray]:
    def run(qs: list[np.ndarray]) -> np.ndarray:
        out = np.full(len(qs), np.inf)
        ok = [i for i, q in enumerate(qs) if space.valid(q)]
        if ok:
            out[ok] = score([qs[i] for i in ok])
        return out

    return run


def _space(family: str, slopes: tuple[float, float], bw_range: tuple[float, float], slope_limit: float,
           spatial_range: tuple[float, float] | None = None, min_fan: float = 0.0) -> _Space:
    """The search space: slopes within the estimated range plus :data:`SLOPE_MARGIN`,
    bandwidths in ``bw_range``, the spatial band (when ``spatial_range``) in its own range."""
    lo, hi = slopes
    width = max(hi - lo, 0.2)
    margin = max(SLOPE_MARGIN[0] * (hi - lo), SLOPE_MARGIN[1])
    smin, smax = max(lo - margin, -slope_limit), min(hi + margin, slope_limit)
    lb, ub = math.log(bw_range[0]), math.log(bw_range[1])
    points = max(3, round((ub - lb) / math.log(2.0)) + 1)
    unit = (ub - lb) / ((points - 1) * _LATTICE)
    names = FAMILIES[family] + (("spatial_bw",) if spatial_range is not None else ())

    def bounds(n: str) -> tuple[float, float]:
        if n == "spatial_bw":
            return math.log(spatial_range[0]), math.log(spatial_range[1])
        return (lb, ub) if "bw" in n else (smin, smax)

    lower = np.array([bounds(n)[0] for n in names])
    upper = np.array([bounds(n)[1] for n in names])
    steps = np.array([_LATTICE / 2 * unit if "bw" in n else width / 6 for n in names])
    tol = np.array([unit / 2 if "bw" in n else 0.005 for n in names])
    fan = min_fan if "slope2" in names else 0.0
    return _Space(family, names, lower, upper, steps, tol, unit, points, min(fan, smax - smin))


def _grid(space: _Space, slopes: tuple[float, float], bw_range: tuple[float, float], exhaustive: bool):
    """Coarse candidates and their integer grid indices.

    Slopes around the estimate, bandwidths about a factor 2 apart. The fast grid ties a
    hyperfan's two bandwidths (the toolbox default); the exhaustive grid, for the oracle,
    takes every combination.
    """
    base = _base_grid(space, slopes, bw_range, exhaustive)
    if "spatial_bw" not in space.names:
        return base
    i = space.names.index("spatial_bw")
    ls = space.lower[i] + np.arange(int((space.upper[i] - space.lower[i]) / (space.unit * _LATTICE) + 1e-9) + 1) \
        * space.unit * _LATTICE
    return [(np.append(q, b), ix + (k,)) for (q, ix), (k, b) in itertools.product(base, enumerate(ls))]


def _base_grid(space: _Space, slopes: tuple[float, float], bw_range: tuple[float, float], exhaustive: bool):
    """:func:`_grid` without the spatial band."""
    fam = space.family
    lb = math.log(bw_range[0])
    if fam in ("hypercone", "gaussian"):
        return [(np.array([lb + k * space.unit * _LATTICE / 2]), (k,)) for k in range(2 * space.bw_points - 1)]
    lbw = lb + np.arange(space.bw_points) * space.unit * _LATTICE
    lo, hi = slopes
    width = max(hi - lo, 0.2)
    n = 13 if fam == "plane" else 7
    ms = np.clip(np.linspace(lo - width / 2, hi + width / 2, n), space.lower[0], space.upper[0])
    if fam == "plane":
        return [(np.array([m, b]), (i, k)) for (i, m), (k, b) in itertools.product(enumerate(ms), enumerate(lbw))]
    out = []
    for (i, j), (k, b) in itertools.product(itertools.combinations_with_replacement(range(n), 2), enumerate(lbw)):
        if abs(ms[j] - ms[i]) < space.min_fan - 1e-9:
            continue  # degenerate: narrower than a fan may be
        if fam == "dualfan":
            out.append((np.array([ms[i], ms[j], b]), (i, j, k)))
        elif exhaustive:
            out.extend((np.array([ms[i], ms[j], b, h]), (i, j, k, l)) for l, h in enumerate(lbw))
        else:
            out.append((np.array([ms[i], ms[j], b, b]), (i, j, k)))
    return out


def _starts(index: list[tuple], vals: np.ndarray, slopes: int, count: int) -> list[int]:
    """Grid points to refine from: distinct slope basins first.

    Several layers make a surface with one basin per slope (range) they sit at, while the
    bandwidths are smooth. So each grid point's value is first refined by a parabola through
    its bandwidth neighbours (the bandwidth grid is coarse: a factor 2), the grid is profiled
    over its ``slopes`` slope indices (the best bandwidths for each slope choice), and the
    profile's local minima (no axis neighbour lower) start first, best first, then the best
    remaining points.
    """
    at = {ix: v for ix, v in zip(index, vals)}
    refined = np.array(vals, dtype=np.float64)
    for j, ix in enumerate(index):
        for d in range(slopes, len(ix)):
            lo = at.get(ix[:d] + (ix[d] - 1,) + ix[d + 1:])
            hi = at.get(ix[:d] + (ix[d] + 1,) + ix[d + 1:])
            if lo is None or hi is None:
                continue
            curv = lo - 2 * vals[j] + hi
            if curv > 0 and abs(lo - hi) <= 2 * curv:  # the vertex lies within one step
                refined[j] -= (hi - lo) ** 2 / (8 * curv)
    best: dict[tuple, int] = {}
    for j, ix in enumerate(index):
        key = ix[:slopes]
        if key not in best or refined[j] < refined[best[key]]:
            best[key] = j
    minima = []
    for key, j in best.items():
        around = [key[:d] + (key[d] + o,) + key[d + 1:] for d in range(slopes) for o in (-1, 1)]
        if all(refined[best[n]] >= refined[j] for n in around if n in best):
            minima.append(j)
    minima.sort(key=lambda j: refined[j])
    chosen = set(minima)
    rest = [int(j) for j in np.argsort(refined, kind="stable") if int(j) not in chosen]
    return (minima + rest)[:count]


def _compass(score, space: _Space, q0: np.ndarray, f0: float, max_evals: int) -> tuple[np.ndarray, float]:
    """Compass search: try +-step along each coordinate, and a fan's two slopes moved together
    (a fan at its least width can move no other way), move to the best, else halve steps."""
    q, f = q0.copy(), f0
    steps = space.steps.copy()
    evals = 0
    fan = [space.names.index(n) for n in ("slope1", "slope2") if n in space.names]
    while evals < max_evals and np.any(steps > space.tol):
        cands = []
        for i in range(q.size):
            if steps[i] <= space.tol[i]:
                continue
            for sgn in (1.0, -1.0):
                c = q.copy()
                c[i] = np.clip(c[i] + sgn * steps[i], space.lower[i], space.upper[i])
                if c[i] != q[i]:
                    cands.append(c)
        if len(fan) == 2 and min(steps[fan]) > space.tol[fan[0]]:
            for sgn in (1.0, -1.0):
                c = q.copy()
                c[fan] += sgn * min(steps[fan])
                if all(space.lower[i] <= c[i] <= space.upper[i] for i in fan):
                    cands.append(c)
        if not cands:
            break
        vals = score(cands)
        evals += len(cands)
        j = int(np.argmin(vals))
        if vals[j] < f:
            q, f = cands[j], float(vals[j])
        else:
            steps /= 2.0
    return q, f


def _check_family(family: Any) -> str:
    return _checks.choice("family", family, tuple(FAMILIES))


def _slope_range(slopes: Any, slope_limit: float) -> tuple[float, float]:
    """A user's slope range (a pair or a SlopeEstimate), checked."""
    if isinstance(slopes, SlopeEstimate):
        return slopes.range
    lo, hi = _checks.vector("slopes", slopes, 2, lo=-slope_limit, hi=slope_limit)
    if hi < lo:
        raise ParameterError(f"slopes must be ascending (low, high), got {slopes!r}")
    return (lo, hi)


def _central_crop(x: np.ndarray, cap: int) -> np.ndarray:
    """The central part of every view, so that at most ``cap`` samples per channel remain."""
    nt, ns, nv, nu = x.shape[:4]
    total = nt * ns * nv * nu
    if total <= cap:
        return x
    scale = math.sqrt(cap / total)
    cv, cu = max(16, min(nv, int(nv * scale))), max(16, min(nu, int(nu * scale)))
    v0, u0 = (nv - cv) // 2, (nu - cu) // 2
    return np.ascontiguousarray(x[:, :, v0:v0 + cv, u0:u0 + cu])


def _estimate(x: np.ndarray, model: str, slope_limit: float, cap: int, sigma: np.ndarray | None):
    """(NoiseModel or None, SlopeEstimate) on at most ``cap`` samples per channel; the noise
    is estimated only when ``sigma`` (per channel) is None."""
    xe = _central_crop(x, cap)
    spec = noise._spectrum(xe, None)
    if sigma is None:
        return _two_stage_noise(xe, model, spec, slope_limit)
    return None, estimate_slopes(xe, sigma=sigma, slope_limit=slope_limit, spectrum=spec)


def _fix(space: _Space, grid: list, fixed: dict) -> tuple[_Space, list]:
    """Hold the ``fixed`` parameters at their values: bounds pinned, no compass steps, the
    grid collapsed onto them (duplicates dropped, their grid indices set to 0)."""
    if not fixed:
        return space, grid
    pin = {space.names.index(n): float(v) for n, v in fixed.items()}
    lower, upper, steps = space.lower.copy(), space.upper.copy(), space.steps.copy()
    for i, v in pin.items():
        iv = math.log(v) if "bw" in space.names[i] else v
        lower[i] = upper[i] = iv
        steps[i] = 0.0
    space = replace(space, lower=lower, upper=upper, steps=steps)
    seen: dict[tuple, tuple] = {}
    for q, ix in grid:
        q = q.copy()
        for i in pin:
            q[i] = lower[i]
        seen.setdefault(tuple(q), (q, ix))  # the first grid index of each distinct candidate
    return space, list(seen.values())


def _check_fixed(family: str, fixed: Any, slope_limit: float) -> dict:
    """The parameters to hold fixed, checked against the family's names and ranges."""
    if fixed is None:
        return {}
    if not isinstance(fixed, dict):
        raise ParameterTypeError(f"fixed must be a dict of parameter values, got {type(fixed).__name__}")
    names = FAMILIES[family] + ("spatial_bw",)
    bad = [k for k in fixed if k not in names]
    if bad:
        raise ParameterTypeError(f"fixed: {', '.join(map(repr, bad))} not parameters of {family}; they are {', '.join(names)}")
    out = {}
    for k, v in fixed.items():
        if "bw" in k:
            out[k] = _checks.number(f"fixed[{k!r}]", v, lo=0, lo_open=True)
        else:
            out[k] = _checks.number(f"fixed[{k!r}]", v, lo=-slope_limit, hi=slope_limit)
    if len(set(out) - {"spatial_bw"}) == len(FAMILIES[family]):
        raise ParameterError(f"fixed holds every parameter of {family}: nothing left to tune")
    return out


def bandwidth_floor(grid: Sequence[int]) -> float:
    """Smallest bandwidth the tuner considers by default on a ``(Nt, Ns)`` grid, cycles/sample:
    half the angular frequency spacing of the kernel's design, ``0.5 / (2 max(Nt, Ns) - 1)``.
    A narrower passband is not resolved by the ``2 N - 1`` views the kernel spans: its
    sampled response passes only the exact planes of the design grid (a degenerate shape)."""
    nt, ns = _checks.shape("grid", grid, 2)
    return 0.5 / (2 * max(nt, ns) - 1)


def _search(obj: _Objective, space: _Space, rng: tuple[float, float], bw_range, exhaustive: bool, max_evals: int,
            starts: int, fixed: dict) -> tuple[_Space, list[np.ndarray], float]:
    """Coarse grid, then a compass search from each of the ``starts`` best grid minima.

    Returns the space (the spatial band dropped when no band beats its widest), the compass
    results of the distinct starts in internal coordinates, best first, and the best total
    (search precision)."""
    space, grid = _fix(space, _grid(space, rng, bw_range, exhaustive), fixed)
    score = _scorer(obj, space)
    cands = [q for q, _ in grid]
    vals = score(cands)
    found: list[tuple[float, np.ndarray]] = []
    nslopes = sum("slope" in n for n in space.names)
    for j in _starts([ix for _, ix in grid], vals, nslopes, starts):
        if not math.isfinite(vals[j]):
            continue
        q, f = _compass(score, space, cands[j], float(vals[j]), max_evals)
        if not any(np.array_equal(q, p) for _, p in found):
            found.append((f, q))
    if not found:
        raise ParameterError(
            f"SURE is not finite for any {space.family} candidate (grid of {len(cands)}): the light field's "
            "values or the noise level are out of the range the tuning can score"
        )
    found.sort(key=lambda fq: fq[0])
    best_f, best_q = found[0]
    qs = [q for _, q in found]
    if "spatial_bw" in space.names and "spatial_bw" not in fixed:
        i = space.names.index("spatial_bw")
        if best_q[i] >= space.upper[i] - space.tol[i]:  # the widest band: try none at all
            off = _drop(space, i)
            q_off = np.delete(best_q, i)
            f_off = float(_scorer(obj, off)([q_off])[0])
            if f_off <= best_f:
                return off, [np.delete(q, i) for q in qs], f_off
    return space, qs, best_f


def _drop(space: _Space, i: int) -> _Space:
    """``space`` without coordinate ``i``."""
    return replace(space, names=space.names[:i] + space.names[i + 1:], lower=np.delete(space.lower, i),
                   upper=np.delete(space.upper, i), steps=np.delete(space.steps, i), tol=np.delete(space.tol, i))


def _on_bound(space: _Space, q: np.ndarray) -> dict:
    """Parameters that ended on a bound of their search: ``{name: "lower 0.026"}`` (fixed ones
    are not searched and never listed), and ``fan_width`` when a fan is as thin as it may be
    (:data:`MIN_FAN`)."""
    out = {}
    for i, n in enumerate(space.names):
        if space.lower[i] == space.upper[i]:
            continue
        for side, b in (("lower", space.lower[i]), ("upper", space.upper[i])):
            if abs(q[i] - b) <= space.tol[i]:
                v = math.exp(b) if "bw" in n else b
                out[n] = f"{side} {_round_value(n, v):g}"
    if space.min_fan > 0:
        width = abs(q[space.names.index("slope2")] - q[space.names.index("slope1")])
        if width <= space.min_fan + space.tol[space.names.index("slope1")]:
            out["fan_width"] = f"lower {space.min_fan:g}"
    return out


def _round_value(name: str, v: float) -> float:
    """A parameter as reported and used: slopes to 3 decimals, bandwidths to 3 significant
    digits (the search resolves neither finer)."""
    if "bw" in name:
        return float(f"{v:.3g}")
    r = round(float(v), 3)
    return 0.0 if r == 0 else r


def _rounded(params: dict) -> dict:
    out = {k: _round_value(k, v) for k, v in params.items()}
    if "slope2" in out:  # round the fan's width, not each slope: a fan at its least width stays there
        out["slope2"] = _round_value("slope2", out["slope1"] + _round_value("slope", params["slope2"] - params["slope1"]))
    return out


def _applied_total(x: np.ndarray, pb: design.Passband, bnd: Any, var: np.ndarray | None = None,
                   clean: np.ndarray | None = None) -> float:
    """Total squared error over every sample and channel of the filter gpulf applies,
    ``gpulf.filter(x, pb, boundary=bnd)`` (frequency method, unclamped): against ``clean``,
    or its SURE estimate for noise of per-channel mean variances ``var``.

    The filter is ``y = A x`` with ``A = D^-1 F``: ``F`` the (extended, cropped) convolution,
    ``D`` the filtered weight. Its diagonal is the self weight of each view's folded taps
    (:func:`gpulf.boundary.self_weights`) over ``D``, so
    ``SURE = ||y - x||^2 - sum_c N s_c + 2 sum_c s_c tr(A)``; with signal-dependent noise the
    mean variance ``s_c`` stands for the per-sample one (exact where ``A_ii`` is constant).
    """
    from . import boundary as _boundary
    from .filtering import filter as _filter

    grid = x.shape[:2]
    K = fir.kernel_support(pb, grid)
    b = _boundary.resolve(bnd, pb)
    y, D = _filter(x, pb, method="frequency", boundary=b, support=K, clamp=False, return_weight=True)
    err = y.astype(np.float64)
    err -= x if clean is None else clean
    total = float(np.vdot(err.ravel(), err.ravel()))
    if clean is not None:
        return total
    reach = int(math.ceil(abs(b.slope) * 2 * max(grid))) + 1 if b.mode == "slope" else 0
    kernel, origin = fir.design_kernel(pb, K, dtype=np.float64)
    rv, ru = min(reach, K[2] // 2), min(reach, K[3] // 2)
    near = kernel[:, :, origin[2] - rv:origin[2] + rv + 1, origin[3] - ru:origin[3] + ru + 1]
    sw = _boundary.self_weights(fir.Taps.from_kernel(near, (origin[0], origin[1], rv, ru)), grid, b)
    inv = np.zeros(D.shape)
    ok = D > _checks.MIN_WEIGHT
    inv[ok] = 1.0 / D[ok]
    trace = float((sw[:, :, None, None] * inv).sum())
    n = math.prod(x.shape[:4])
    return total - n * float(var.sum()) + 2.0 * float(var.sum()) * trace


def _refine(score: Callable[[list[np.ndarray]], np.ndarray], space: _Space, starts: list[np.ndarray],
            budget: int) -> np.ndarray:
    """On the applied filter's objective: score the reduced spectrum's results of every start
    (distinct basins: the circular objective may rank them otherwise), then a pattern search
    (:func:`_pattern`) from the best, within ``budget`` evaluations in all."""
    vals = score(starts)
    j = int(np.argmin(vals))
    if not math.isfinite(vals[j]) or budget <= len(starts):
        return starts[j]
    q, _ = _pattern(score, space, starts[j], float(vals[j]), budget - len(starts))
    return q


def _pattern(score: Callable[[list[np.ndarray]], np.ndarray], space: _Space, q0: np.ndarray, f0: float,
             max_evals: int) -> tuple[np.ndarray, float]:
    """Hooke-Jeeves pattern search, one candidate per evaluation (each applied evaluation is a
    whole filter): exploratory moves take each coordinate's first improving step (and a fan's
    two slopes together), then the pattern move repeats the whole improvement while it keeps
    improving; steps halve when nothing improves. The point returned is the best one scored,
    wherever the budget ends (in an exploration or after a pattern move).

    The reduced spectrum's optimum can lie several grid steps from the applied one: it scores
    the circular filter, which wraps each view's spatial borders onto each other and the edge
    views onto the opposite edge, and on 48x48 crops those wrap-around errors outweigh the
    applied filter's whole error (not the sampling of ``H``: the applied kernel, designed at
    ``2N - 1`` views and wrapped onto ``N``, scores within 0.8 % of ``H`` sampled at ``N``).
    On a 10x10 Lytro capture the applied optimum's bandwidths were 2x to 4x narrower. A
    compass search pays ``2 d + 2`` evaluations per step on such a path; this pays about one
    per improving step."""
    q, f = q0.copy(), f0
    steps = space.steps.copy()
    evals = 0
    fan = [space.names.index(n) for n in ("slope1", "slope2") if n in space.names]

    def trial(c: np.ndarray) -> float:
        nonlocal evals
        evals += 1
        return float(score([c])[0])

    def explore(base: np.ndarray, fb: float) -> tuple[np.ndarray, float]:
        moves = [np.eye(q.size)[i] * steps[i] for i in range(q.size) if steps[i] > space.tol[i]]
        if len(fan) == 2 and min(steps[fan]) > space.tol[fan[0]]:
            both = np.zeros(q.size)
            both[fan] = min(steps[fan])
            moves.append(both)
        for d in moves:
            for sgn in (1.0, -1.0):
                if evals >= max_evals:
                    return base, fb
                c = np.clip(base + sgn * d, space.lower, space.upper)
                if np.array_equal(c, base) or not space.valid(c):
                    continue
                fc = trial(c)
                if fc < fb:
                    base, fb = c, fc
                    break
        return base, fb

    while evals < max_evals and np.any(steps > space.tol):
        qn, fn = explore(q, f)
        if fn >= f:
            steps /= 2.0
            continue
        while True:  # pattern moves along the improvement, repeated while they pay
            jump = np.clip(qn + (qn - q), space.lower, space.upper)
            q, f = qn, fn  # before any budget check: the best point found is the one returned
            if evals >= max_evals or np.array_equal(jump, qn) or not space.valid(jump):
                break
            fj = trial(jump)
            if fj >= fn:
                break
            qn, fn = jump, fj
    return q, f


def _check_common(family, bw_range, slope_limit, search, hypercone_method, max_evaluations, starts, boundary,
                  refine_evaluations, spatial_range, fixed, refine_samples, spatial, allow_degenerate):
    """Every search option of :func:`auto` and :func:`oracle`, checked, as one tuple."""
    fam = _check_family(family)
    lim = _checks.number("slope_limit", slope_limit, lo=0.05, hi=100)
    bw = None
    if bw_range is not None:
        bw = _checks.vector("bw_range", bw_range, 2, lo=1e-4, hi=10)
        if bw[1] <= bw[0]:
            raise ParameterError(f"bw_range must be ascending (low, high), got {bw_range!r}")
    sp = None
    if spatial_range is not None:
        sp = _checks.vector("spatial_range", spatial_range, 2, lo=1e-4, hi=10)
        if sp[1] <= sp[0]:
            raise ParameterError(f"spatial_range must be ascending (low, high), got {spatial_range!r}")
    mode = _checks.choice("search", search, ("fast", "exhaustive"))
    method = _checks.choice("hypercone_method", hypercone_method, ("rotated", "direct"))
    maxe = _checks.number("max_evaluations", max_evaluations, lo=1, hi=10**7, integer=True)
    nst = _checks.number("starts", starts, lo=1, hi=100, integer=True)
    bnd = _checks.choice("boundary", "default" if boundary is None else boundary, BOUNDARIES)
    ref = _checks.number("refine_evaluations", refine_evaluations, lo=0, hi=10**5, integer=True)
    fixed = _check_fixed(fam, fixed, lim)
    rcap = _checks.number("refine_samples", refine_samples, lo=4096, integer=True)
    spatial = _checks.boolean("spatial", spatial) or "spatial_bw" in fixed
    degenerate = _checks.boolean("allow_degenerate", allow_degenerate)
    return fam, lim, bw, mode == "exhaustive", method, maxe, nst, bnd, ref, sp, fixed, rcap, spatial, degenerate


#: What :func:`auto` and :func:`oracle` tune for: ``circular`` is
#: :func:`gpulf.reference.filter_fft` (the toolbox's circular filter, for which the reduced
#: spectrum is exact); the others are :func:`gpulf.filter` with that angular boundary
#: (``default``: :data:`gpulf.boundary.DEFAULT`), refined on the applied filter itself.
BOUNDARIES = ("default", "slope", "reflect", "zero", "circular")


def _tune(x: np.ndarray, obj: _Objective, fam: str, rng, bw, lim, exhaustive, maxe, nst, fixed, spatial,
          spatial_range, allow_degenerate, bnd, refine, refine_samples, method, var=None, clean=None):
    """The shared search of :func:`auto` and :func:`oracle`: fast grid and compass on the
    reduced spectrum, then (for a boundary other than ``circular``) the compass on the
    applied filter, rounding, and the final total. Returns ``(params, total, space, q)``."""
    bw = bw if bw is not None else (bandwidth_floor(x.shape[:2]), BW_RANGE[1])
    sp = (spatial_range or SPATIAL_RANGE) if spatial else None
    space = _space(fam, rng, bw, lim, sp, 0.0 if allow_degenerate else MIN_FAN)
    timings = {}
    t = time.perf_counter()
    space, qs, f = _search(obj, space, rng, bw, exhaustive, maxe, nst, fixed)
    timings["search"] = time.perf_counter() - t
    if bnd == "circular":
        q = qs[0]
        params = _rounded(space.params(q))
        return params, float(_totals(obj, fam, [params], exact=True)[0]), space, q, timings
    b = None if bnd == "default" else bnd
    extra = _extra(fam, method)
    part = _central_crop(x, refine_samples)
    ref = None if clean is None else _central_crop(clean, refine_samples)

    def applied(data, truth):
        def score(qs):
            return np.array([_applied_total(data, design.passband(fam, **space.params(q), **extra), b, var, truth)
                             for q in qs])
        return _guarded(space, score)

    t = time.perf_counter()
    q = _refine(applied(part, ref), space, qs, refine)
    params = _rounded(space.params(q))
    total = _applied_total(x, design.passband(fam, **params, **extra), b, var, clean)
    timings["refine"] = time.perf_counter() - t
    return params, total, space, q, timings


def _extra(family: str, method: str) -> dict:
    """The hypercone form as the family's passband parameter (only when not the default)."""
    if method == "rotated" or family not in ("hyperfan", "hypercone"):
        return {}
    return {"hypercone_method" if family == "hyperfan" else "method": method}


def _result(family, params, total, obj, sigma, objective, t0, nm, est, timings, method, space, q, bnd) -> TuneResult:
    pb = design.passband(family, **params, **_extra(family, method))
    return TuneResult(
        family=family, passband=pb, params=dict(params), predicted_mse=float(total / (obj.N * obj.channels)),
        sigma=tuple(float(s) for s in sigma), objective=objective, time_s=time.perf_counter() - t0,
        evaluations=obj.evaluations, noise=nm, slopes=est, timings=timings, on_bound=_on_bound(space, q),
        boundary=bnd,
    )


def auto(
    lf: Any,
    family: str = "hyperfan",
    sigma: Any = None,
    *,
    noise_model: str = "gaussian",
    slopes: Any = None,
    slope_limit: float = 4.0,
    bw_range: tuple[float, float] | None = None,
    search: str = "fast",
    hypercone_method: str = "rotated",
    max_evaluations: int = 400,
    starts: int = 2,
    estimate_samples: int = 2**21,
    fixed: dict | None = None,
    spatial: bool = True,
    spatial_range: tuple[float, float] | None = None,
    allow_degenerate: bool = False,
    boundary: str | None = None,
    refine_evaluations: int = 24,
    refine_samples: int = 2**18,
) -> TuneResult:
    """Tune a passband to a noisy light field by minimising SURE, without ground truth.

    Parameters
    ----------
    lf : LightField or array_like, shape (Nt, Ns, Nv, Nu[, C])
        The noisy light field (non-finite samples are replaced by the channel mean).
    family : {"hyperfan", "plane", "dualfan", "hypercone", "gaussian"}
        Passband family; its parameters are :data:`FAMILIES` ``[family]`` (and ``spatial_bw``).
    sigma : NoiseModel, float or per-channel sequence, optional
        Noise level (intensity units). Default: estimated with :func:`gpulf.noise.estimate`.
    noise_model : {"gaussian", "poisson-gaussian"}
        Model estimated when ``sigma`` is None. Poisson-Gaussian noise enters SURE through its
        mean variance, which keeps SURE unbiased for these linear filters (module docstring).
    slopes : (float, float) or SlopeEstimate, optional
        Slope range that centres the search grid (default: :func:`estimate_slopes`). The
        slopes are searched within it widened by :data:`SLOPE_MARGIN`.
    slope_limit : float
        Largest slope magnitude considered (pixels per view step).
    bw_range : (float, float), optional
        Bandwidth bounds, cycles/sample. Default: :func:`bandwidth_floor` of the grid to
        ``BW_RANGE[1]``; a range given here is searched as given (a lower floor is asked for).
    search : {"fast", "exhaustive"}
        Coarse grid with a hyperfan's two bandwidths tied (fast) or all combinations,
        followed in both cases by a compass search over every parameter.
    hypercone_method : {"rotated", "direct"}
        Hypercone form for the hyperfan and hypercone families.
    max_evaluations : int
        Budget of each compass refinement (candidate passbands).
    starts : int
        Compass refinements, from the best local minima of the coarse grid over the slopes
        first (the surface has one basin per layer a passband can favour), then from the
        best other grid points.
    estimate_samples : int
        The noise and slope estimates use at most this many samples per channel: a central
        crop of every view when the light field is larger (global properties; this bounds
        their cost).
    fixed : dict, optional
        Parameters held at given values, e.g. ``{"slope1": 0, "slope2": 1.4}`` to tune only
        the bandwidths of a hyperfan focused on a chosen depth range (``spatial_bw`` too).
        SURE scores the error against the noise-free light field *with every layer*: left
        free, the slopes go where denoising is best, which need not be the range a user
        wants in focus.
    spatial : bool
        Also tune the spatial band ``spatial_bw`` (:mod:`gpulf.design`) in ``spatial_range``
        (default :data:`SPATIAL_RANGE`); when its widest value wins, the passband without
        a band is scored too and kept if no worse.
    allow_degenerate : bool
        Let a fan's two slopes meet (default: at least :data:`MIN_FAN` apart; a thinner fan
        is a plane).
    boundary : {None, "slope", "reflect", "zero", "circular"}
        The filter the parameters are for. ``"circular"``: :func:`gpulf.reference.filter_fft`
        (the toolbox's, wrapping at the borders), whose SURE the reduced spectrum gives
        exactly. Otherwise :func:`gpulf.filter` with that angular boundary (None:
        :data:`gpulf.boundary.DEFAULT`): the search on the reduced spectrum is followed by a
        pattern search (Hooke-Jeeves) of ``refine_evaluations`` candidates scored by the
        exact SURE of the applied filter, on a central crop of at most ``refine_samples``
        samples per channel, and ``predicted_mse`` is that filter's SURE on the whole light
        field.

    Returns
    -------
    TuneResult
        ``result.passband`` is the filter to apply (``gpulf.filter(lf, result.passband)``,
        or ``filter_fft(lf, result.passband(lf.shape))`` for ``boundary="circular"``);
        ``result.predicted_mse`` the SURE estimate of its MSE per sample over the whole 4D
        light field; ``result.on_bound`` the parameters that ended on a bound of the search.
    """
    t0 = time.perf_counter()
    fam, lim, bw, exhaustive, method, maxe, nst, bnd, ref, sp, fixed, rcap, spatial, allow_degenerate = _check_common(
        family, bw_range, slope_limit, search, hypercone_method, max_evaluations, starts, boundary,
        refine_evaluations, spatial_range, fixed, refine_samples, spatial, allow_degenerate)
    noise_model = _checks.choice("noise_model", noise_model, noise.MODELS)
    cap = _checks.number("estimate_samples", estimate_samples, lo=4096, integer=True)
    x = _prepare(lf)
    _check_views(x.shape, "auto")
    nchan = x.shape[-1]
    if sigma is not None:
        var = _variances(sigma, nchan)
    timings: dict[str, float] = {}
    nm = est = None
    if sigma is None or slopes is None:
        t = time.perf_counter()
        nm, est = _estimate(x, noise_model, lim, cap, None if sigma is None else np.sqrt(var))
        timings["noise_and_slopes"] = time.perf_counter() - t
    if sigma is None:
        var = _variances(nm, nchan)
    if slopes is not None:
        rng, est = _slope_range(slopes, lim), None
    else:
        rng = est.range
    t = time.perf_counter()
    obj = _sure_objective(x, var, method, (bw or BW_RANGE)[1])
    timings["sure_setup"] = time.perf_counter() - t
    params, total, space, q, more = _tune(x, obj, fam, rng, bw, lim, exhaustive, maxe, nst, fixed, spatial, sp,
                                          allow_degenerate, bnd, ref, rcap, method, var=var)
    timings.update(more)
    return _result(fam, params, total, obj, np.sqrt(var), "sure", t0, nm, est, timings, method, space, q, bnd)


def oracle(
    lf_noisy: Any,
    clean: Any,
    family: str = "hyperfan",
    *,
    slopes: Any = None,
    slope_limit: float = 4.0,
    bw_range: tuple[float, float] | None = None,
    search: str = "exhaustive",
    hypercone_method: str = "rotated",
    max_evaluations: int = 2000,
    starts: int = 5,
    fixed: dict | None = None,
    spatial: bool = True,
    spatial_range: tuple[float, float] | None = None,
    allow_degenerate: bool = False,
    boundary: str | None = None,
    refine_evaluations: int = 24,
    refine_samples: int = 2**18,
) -> TuneResult:
    """The best passband of a family by the TRUE error against the clean light field.

    The parameter space of :func:`auto`, searched harder by default (every combination of the
    coarse grid, then five compass refinements), scored by the exact squared error against
    ``clean`` of the filter ``boundary`` names (as for :func:`auto`: the reduced spectrum for
    the search, the applied filter for the refinement and ``predicted_mse``). ``slopes``
    defaults to the estimate :func:`auto` makes from the noisy light field, so both search
    the same grid. Parameters as for :func:`auto`.

    Returns
    -------
    TuneResult
        ``objective="true"``; ``predicted_mse`` is the true MSE per sample of the whole 4D
        light field; ``sigma`` the realised noise level per channel.
    """
    t0 = time.perf_counter()
    fam, lim, bw, exhaustive, method, maxe, nst, bnd, ref_evals, sp, fixed, rcap, spatial, allow_degenerate = \
        _check_common(family, bw_range, slope_limit, search, hypercone_method, max_evaluations, starts, boundary,
                      refine_evaluations, spatial_range, fixed, refine_samples, spatial, allow_degenerate)
    x = _prepare(lf_noisy, "lf_noisy")
    ref = _prepare(clean, "clean")
    if ref.shape != x.shape:
        raise ParameterError(f"clean must have the noisy light field's shape {x.shape}, got {ref.shape}")
    _check_views(x.shape, "oracle")
    if slopes is None:  # the estimate auto makes, so that both search the same grid
        est = _estimate(x, "gaussian", lim, 2**21, None)[1]
        rng = est.range
    else:
        rng, est = _slope_range(slopes, lim), None
    obj = _true_objective(x, ref, method, (bw or BW_RANGE)[1])
    params, total, space, q, timings = _tune(x, obj, fam, rng, bw, lim, exhaustive, maxe, nst, fixed, spatial, sp,
                                             allow_degenerate, bnd, ref_evals, rcap, method,
                                             clean=ref.astype(np.float64))
    rms = np.sqrt(((x.astype(np.float64) - ref) ** 2).mean(axis=(0, 1, 2, 3)))
    return _result(fam, params, total, obj, rms, "true", t0, None, est, timings, method, space, q, bnd)
