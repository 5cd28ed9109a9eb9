"""The float32 accumulation bound of the kernels (derived in :mod:`gpulf.backends.base`).

Kept below both :mod:`gpulf.backends.base` and :mod:`gpulf.backends.tiles`, which state
their kernels' constants from it.
"""

from __future__ import annotations

import numpy as np

from .. import _checks

__all__ = ["ACCUMULATION_C", "accumulation_c", "accumulation_bound"]

#: Constant ``c`` of the accumulation bound (gpulf.backends.base), valid for ``n u <= 0.01``.
ACCUMULATION_C = 4.1
_U32 = 2.0**-24


def accumulation_c(block: int = 1) -> float:
    """The bound's constant ``c`` for a kernel accumulating in blocks of ``block`` taps."""
    b = _checks.number("block", block, lo=1, integer=True)
    return ACCUMULATION_C if b == 1 else b + 4.1


def accumulation_bound(sa: np.ndarray, sb: np.ndarray, b_hat: np.ndarray, y: np.ndarray, c: float = ACCUMULATION_C) -> np.ndarray:
    """Evaluate the float32 accumulation bound of :mod:`gpulf.backends.base`, per sample.

    Parameters
    ----------
    sa : ndarray
        ``S_A = sum_i |w_i W x_c|`` per output sample and channel, shape (..., C).
    sb : ndarray
        ``S_B = sum_i |w_i W|``, shape (...).
    b_hat : ndarray
        The computed (returned) weight ``B^``, shape (...), nonzero where the bound is used.
    y : ndarray
        The exact output, shape (..., C).
    c : float
        The constant ``c`` (default :data:`ACCUMULATION_C`).

    Returns
    -------
    ndarray, shape (..., C): the largest ``|out^ - out|`` the bound allows.
    """
    u = _U32
    b = np.abs(b_hat)[..., None]
    return (1 + u) * c * u * (sa + np.abs(y) * sb[..., None]) / b + u * np.abs(y)
