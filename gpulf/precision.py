"""Tap weights at reduced precisions, their scaling, and what each costs in accuracy.

Used by :mod:`gpulf.export` (the renderer it writes stores the weights so) and by the
renderers' ``taps_precision`` (:func:`gpulf.render_slice`: the same rounded weights run by
gpulf's kernels, to price a device's half-precision taps before exporting).

Three precisions, by what the target computes with:

- ``float32``: the taps as gpulf designs them; float32 sums (blocked Kahan, as the OpenCL
  kernel).
- ``float16``: weights stored as IEEE binary16 (half the table), scaled by ``2**shift`` so
  that the largest lands in [2^14, 2^15) and small ones stay normal; float32 sums. The scale
  is a power of two and cancels in the normalised output.
- ``int16``: fixed point for devices without an FPU. ``w_q = round(w 2**shift)`` in
  [-32767, 32767]; samples become ``b``-bit integers; products and sums are int32. No partial
  sum can overflow when ``L1_q (2**b - 1) <= 2**31 - 1`` with ``L1_q = sum |w_q|`` (every term
  is at most ``|w_q| (2**b - 1)`` in magnitude, sample weights being 0 or 1), so the exporter
  records ``b_max``, the largest such ``b`` (at most 16); the renderer uses ``min(native
  bits, b_max)``. ``shift`` is chosen per filter to minimise the worst-case error below.

Error bound
-----------
With exact output ``y = A / B`` (``A = sum w_i W_i x_i``, ``B = sum w_i W_i`` over the
in-bounds taps), stored weights ``ŵ_i = w_i + δ_i`` and samples ``x̂_i = x_i + ε_i``, the
identity ``sum w_i W_i (x_i - y) = 0`` gives exactly

    Â / B̂ - y = [sum δ_i W_i (x_i - y) + sum ŵ_i W_i ε_i] / B̂,

so ``|Â/B̂ - y| <= [sum |δ_i| W_i |x_i - y| + e_x sum |ŵ_i| W_i] / |B̂|``, with
``|δ_i| <= 2**-(shift+1)`` (int16) or ``<= 2**-11 |w_i|`` plus half a subnormal step (float16)
and ``|ε_i| <= e_x`` (:func:`sample_error`). To that add the arithmetic: for the float
precisions gpulf's float32 accumulation bound (:func:`gpulf.backends.bound.accumulation_bound`,
``c = BLOCK + 4.1``) over the stored weights; for int16 the sums are exact and the one
rounding division adds ``2**-17``. Clamping to [0, 1] only shrinks the error.
:func:`error_bound` evaluates it per output sample; ``tests/test_export.py`` checks the
exported C against it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import _checks, reference
from .backends.bound import accumulation_bound, accumulation_c
from .errors import ParameterError
from .fir import Taps

__all__ = ["PRECISIONS", "BLOCK", "StoredTaps", "quantise", "sample_bits", "sample_error", "error_bound"]

PRECISIONS = ("float32", "float16", "int16")
#: Taps the exported float renderer sums plainly before each compensated addition (its
#: GPULF_BLOCK, written into the taps header): the OpenCL CPU default of gpulf.
BLOCK = 16
_INT16_MAX = 32767
_ACC_MAX = 2**31 - 1
_MAX_BITS = 16
#: Native bits of the input sample types (float32 samples are quantised to at most 16 bits).
NATIVE_BITS = {"uint8": 8, "uint16": 16, "float32": 16}
#: Weight scalings the C renderer's exact power-of-two conversion covers.
_MAX_SHIFT = 250


@dataclass(frozen=True)
class StoredTaps:
    """Taps as the exported renderer stores them.

    Attributes
    ----------
    precision : {"float32", "float16", "int16"}
    offsets : ndarray (K, 4) int32
        ``(dt, ds, dv, du)`` in gpulf's sorted order (taps whose stored weight is 0 left out).
    stored : ndarray (K,)
        float32 weights; binary16 bit patterns (uint16); or int16 ``w_q``.
    shift : int
        The stored value is ``w * 2**shift`` (0 for float32).
    sample_bits_max : int
        int16: the largest sample width ``b`` (<= 16) the 32-bit sums allow; 0 otherwise.
    kept : ndarray (N,) bool
        Which of the source taps are stored (False: rounded to 0).
    """

    precision: str
    offsets: np.ndarray
    stored: np.ndarray
    shift: int
    sample_bits_max: int
    kept: np.ndarray

    def __len__(self) -> int:
        return int(self.stored.shape[0])

    @property
    def values(self) -> np.ndarray:
        """The stored weights as numbers, float64 (still scaled by ``2**shift``)."""
        if self.precision == "float16":
            return self.stored.view(np.float16).astype(np.float64)
        return self.stored.astype(np.float64)

    @property
    def weights(self) -> np.ndarray:
        """The weights the renderer applies, ``stored * 2**-shift``, float64 (exact in float32)."""
        return np.ldexp(self.values, -self.shift)

    @property
    def l1_q(self) -> int:
        """``sum |stored|`` (int16: the budget's ``L1_q``)."""
        return int(np.abs(self.values).sum())

    @property
    def dropped(self) -> int:
        return int(self.kept.size - np.count_nonzero(self.kept))

    def taps(self, meta: dict | None = None) -> Taps:
        """The stored filter as :class:`~gpulf.fir.Taps` (for :func:`gpulf.render_slice`)."""
        return Taps(self.offsets, self.weights.astype(np.float32), meta)

    def threshold(self, min_weight: float) -> float | int:
        """The weight-sum threshold in stored units: ``float32(min_weight) 2**shift`` (float
        precisions: the float32 comparison of :func:`gpulf.reference.normalise`), or
        ``floor(min_weight 2**shift)`` (int16: the integer sums are compared)."""
        if self.precision == "int16":
            return min(_ACC_MAX, math.floor(math.ldexp(min_weight, self.shift)))
        return float(np.ldexp(np.float32(min_weight), self.shift).astype(np.float32))


def _int16(w: np.ndarray) -> tuple[int, np.ndarray, int]:
    """``(shift, w_q, b_max)`` minimising the worst-case error numerator for 16-bit samples,
    ``sum |δ_i| + e_x(b) sum |ŵ_i|`` (samples and output in [0, 1])."""
    m = float(np.abs(w).max())
    top = math.floor(math.log2(_INT16_MAX / m))
    while np.rint(abs(math.ldexp(m, top))) > _INT16_MAX:
        top -= 1
    best = None
    for shift in range(top, top - 24, -1):
        q = np.rint(np.ldexp(w, shift))
        l1 = int(np.abs(q).sum())
        if l1 == 0:
            break
        bits = min(_MAX_BITS, int(math.floor(math.log2(_ACC_MAX // l1 + 1))))
        while bits > 0 and l1 * (2**bits - 1) > _ACC_MAX:
            bits -= 1
        if bits < 1:
            continue
        what = np.ldexp(q, -shift)
        score = float(np.abs(what - w).sum()) + _quantisation_step(bits) * float(np.abs(what).sum())
        if best is None or score < best[0]:
            best = (score, shift, q.astype(np.int16), bits)
    if best is None:
        raise ParameterError(
            f"precision='int16': the taps' L1 norm ({float(np.abs(w).sum()):.3g} for a largest weight of {m:.3g}) "
            "leaves no sample bits in 32-bit sums; keep fewer taps or use float16"
        )
    return best[1], best[2], best[3]


def quantise(taps: Taps, precision: str) -> StoredTaps:
    """Store ``taps`` at ``precision`` (see the module docstring for each scaling)."""
    if not isinstance(taps, Taps):
        raise ParameterError(f"taps must be gpulf.fir.Taps, got {type(taps).__name__}")
    p = _checks.choice("precision", precision, PRECISIONS)
    w = taps.weights.astype(np.float64)
    if p == "float32":
        shift, stored, bits = 0, taps.weights.astype(np.float32), 0
    elif p == "float16":
        m = float(np.abs(w).max())
        if m == 0:
            raise ParameterError("the taps are all zero: nothing to export")
        shift = 14 - math.floor(math.log2(m))  # the largest weight lands in [2^14, 2^15)
        stored, bits = np.ldexp(w, shift).astype(np.float16).view(np.uint16), 0
    else:
        if not np.any(w):
            raise ParameterError("the taps are all zero: nothing to export")
        shift, stored, bits = _int16(w)
    if abs(shift) > _MAX_SHIFT:
        raise ParameterError(f"the taps' weights need a scaling of 2^{shift}, beyond 2^±{_MAX_SHIFT}")
    kept = (stored & 0x7FFF) != 0 if p == "float16" else stored != 0  # binary16: +0 and -0
    if not kept.any():
        raise ParameterError(f"every tap rounds to 0 at precision={p!r}")
    return StoredTaps(p, np.ascontiguousarray(taps.offsets[kept]), np.ascontiguousarray(stored[kept]), int(shift),
                      int(bits), kept)


def _quantisation_step(bits: int) -> float:
    """Half a step of a ``bits``-bit sample in [0, 1], plus float32 rounding of ``x (2**b-1)``."""
    return (0.5 + 2.0**-7) / (2**bits - 1)


def sample_bits(stored: StoredTaps, dtype: str) -> int:
    """Bits per fixed-point sample the int16 renderer uses for input of ``dtype``; 0 for floats."""
    d = _checks.choice("dtype", dtype, tuple(NATIVE_BITS))
    return min(NATIVE_BITS[d], stored.sample_bits_max) if stored.precision == "int16" else 0


def sample_error(stored: StoredTaps, dtype: str) -> float:
    """``e_x``: the largest ``|x̂ - x|`` of a sample in [0, 1] as the renderer holds it.

    0 for the float precisions; for int16 0 when the samples keep their native bits (uint8
    at 8, uint16 at 16), else half a ``b``-bit step (and the float multiply of float32
    input). 2^-24 is added for the float32 rounding of ``v / 255`` in the reference.
    """
    b = sample_bits(stored, dtype)
    exact = stored.precision != "int16" or (dtype != "float32" and b == NATIVE_BITS[dtype])
    return 2.0**-24 + (0.0 if exact else _quantisation_step(b))


def error_bound(lf, taps: Taps, stored: StoredTaps, view: tuple[int, int], dtype: str,
                block: int = BLOCK, min_weight: float = _checks.MIN_WEIGHT) -> tuple[np.ndarray, np.ndarray]:
    """The exported renderer's largest error against the exact filter, per output sample.

    Parameters
    ----------
    lf : array_like (Nt, Ns, Nv, Nu, C)
        The light field as the renderer reads it (uint8, uint16 or float32).
    taps : Taps
        The source taps (the exact filter: float64 sums of these weights).
    stored : StoredTaps
        ``quantise(taps, precision)``.
    view : (int, int)
    dtype : {"uint8", "uint16", "float32"}
        The input's sample type (sets ``e_x``).
    block : int
        The float renderer's GPULF_BLOCK.
    min_weight : float
        Weight sums at or below it make the exact output 0.

    Returns
    -------
    exact : ndarray (Nv, Nu, C), float64
        ``y``, unclamped (0 where the exact weight sum is at most ``min_weight``).
    bound : ndarray (Nv, Nu, C), float64
        The bound of the module docstring, inf where ``B̂ = 0``. Cost: one pass over the
        image per tap.
    """
    x, w, _ = reference.prepare(lf, dtype=np.float32)
    nt, ns, nv, nu, nc = x.shape
    t0, s0 = _checks.view_index("view", view, (nt, ns))
    W = np.ones(x.shape[:4]) if w is None else w.astype(np.float64)
    source = taps.weights.astype(np.float64)
    hat = np.zeros_like(source)
    hat[stored.kept] = stored.weights
    off = taps.offsets
    inside = (off[:, 0] + t0 >= 0) & (off[:, 0] + t0 < nt) & (off[:, 1] + s0 >= 0) & (off[:, 1] + s0 < ns)
    inside &= (np.abs(off[:, 2]) < nv) & (np.abs(off[:, 3]) < nu)
    hv, hu = (int(np.abs(off[inside, k]).max(initial=0)) for k in (2, 3))
    xp = np.pad(x.astype(np.float64), ((0, 0), (0, 0), (hv, hv), (hu, hu), (0, 0)))
    wp = np.pad(W, ((0, 0), (0, 0), (hv, hv), (hu, hu)))

    def shifted(i):
        dt, ds, dv, du = (int(d) for d in off[i])
        sl = (t0 + dt, s0 + ds, slice(hv + dv, hv + dv + nv), slice(hu + du, hu + du + nu))
        return xp[sl], wp[sl]

    A, B = np.zeros((nv, nu, nc)), np.zeros((nv, nu))
    for i in np.flatnonzero(inside):
        xs, ws = shifted(i)
        B += source[i] * ws
        A += source[i] * ws[..., None] * xs
    valid = B > min_weight
    y = np.where(valid[..., None], A / np.where(valid, B, 1)[..., None], 0.0)
    dev, s_w = np.zeros((nv, nu, nc)), np.zeros((nv, nu))
    A_hat, B_hat, s_a = np.zeros((nv, nu, nc)), np.zeros((nv, nu)), np.zeros((nv, nu, nc))
    for i in np.flatnonzero(inside):
        xs, ws = shifted(i)
        dev += abs(hat[i] - source[i]) * ws[..., None] * np.abs(xs - y)
        s_w += abs(hat[i]) * ws
        s_a += abs(hat[i]) * ws[..., None] * np.abs(xs)
        B_hat += hat[i] * ws
        A_hat += hat[i] * ws[..., None] * xs
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = np.abs(B_hat)[..., None]
        bound = (dev + sample_error(stored, dtype) * s_w[..., None]) / denom
        if stored.precision == "int16":
            bound = bound + 2.0**-17
        else:
            y_hat = A_hat / B_hat[..., None]
            bound = bound + accumulation_bound(s_a, s_w, B_hat, y_hat, accumulation_c(block))
    return y, np.where(denom > 0, bound, np.inf)
