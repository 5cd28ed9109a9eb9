"""Input validation shared by every public function.

Each check raises a :mod:`gpulf.errors` exception whose message names the parameter, the
value it got and the allowed range, before any heavy work starts.
"""

from __future__ import annotations

import math
import numbers
import os
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from ._arrays import Pages
from .errors import DataError, ParameterError, ParameterTypeError, ResourceError

#: Default threshold below which a filtered weight marks an output sample invalid
#: (docs/design.md: 10 * eps(float32), the toolbox's ``MinWeight``).
MIN_WEIGHT = float(10 * np.finfo(np.float32).eps)
#: Largest sample magnitude the filters use. A larger (finite) sample is treated like a
#: non-finite one: weight 0. Beyond it float32 sums over a light field (an FFT over up to
#: 10^12 samples, a tap sum divided by a weight of MIN_WEIGHT) could overflow to inf and,
#: against taps of both signs, to NaN. Intensities are nominally in [0, 1].
MAX_SAMPLE = 1e15


def number(
    name: str,
    value: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    integer: bool = False,
) -> float:
    """Check that ``value`` is a finite real number in a range and return it as a float/int.

    Parameters
    ----------
    name : str
        Parameter name used in the message.
    value : object
        The value to check.
    lo, hi : float, optional
        Bounds; ``None`` means unbounded on that side.
    lo_open, hi_open : bool
        Whether the bound itself is excluded.
    integer : bool
        Require an integral value and return an ``int``.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ParameterTypeError(
            f"{name} must be a real number, got {value!r} of type {type(value).__name__}"
        )
    v = float(value)
    if not math.isfinite(v):
        raise ParameterError(f"{name} must be finite, got {value!r}")
    if integer:
        if v != int(v):
            raise ParameterError(f"{name} must be an integer, got {value!r}")
    rng = _range_text(lo, hi, lo_open, hi_open)
    if lo is not None and (v < lo or (lo_open and v == lo)):
        raise ParameterError(f"{name} must be in {rng}, got {value!r}")
    if hi is not None and (v > hi or (hi_open and v == hi)):
        raise ParameterError(f"{name} must be in {rng}, got {value!r}")
    return int(v) if integer else v


def _range_text(lo, hi, lo_open, hi_open) -> str:
    left = "(" if (lo is None or lo_open) else "["
    right = ")" if (hi is None or hi_open) else "]"
    a = "-inf" if lo is None else f"{lo:g}"
    b = "inf" if hi is None else f"{hi:g}"
    return f"{left}{a}, {b}{right}"


def vector(name: str, value: Any, n: int, **kw) -> tuple[float, ...]:
    """Broadcast a scalar or a length-``n`` sequence of numbers, each checked by :func:`number`."""
    if isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)):
        return (number(name, value, **kw),) * n
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, Sequence) or isinstance(value, str):
        raise ParameterTypeError(f"{name} must be a number or a sequence of {n} numbers, got {value!r}")
    if len(value) != n:
        raise ParameterError(f"{name} must have {n} entries, got {len(value)}: {value!r}")
    return tuple(number(f"{name}[{i}]", x, **kw) for i, x in enumerate(value))


def choice(name: str, value: Any, choices: Iterable[str]) -> str:
    """Check a case-insensitive string option and return it lower-cased."""
    choices = tuple(choices)
    if not isinstance(value, str):
        raise ParameterTypeError(f"{name} must be one of {', '.join(choices)}; got {value!r}")
    v = value.lower()
    if v not in choices:
        raise ParameterError(f"{name} must be one of {', '.join(choices)}; got {value!r}")
    return v


def boolean(name: str, value: Any) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ParameterTypeError(f"{name} must be True or False, got {value!r}")
    return bool(value)


def physical_memory() -> int | None:
    """This machine's physical memory in bytes, or None where the OS does not say."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return None


def fits_in_memory(what: str, nbytes: float, hint: str = "") -> None:
    """Refuse, before allocating, work whose arrays need more than the physical memory
    (it could only fail with a bare MemoryError, or be killed)."""
    have = physical_memory()
    if have and nbytes > have:
        raise ResourceError(
            f"{what} needs about {nbytes / 2**30:.1f} GiB, more than this machine's {have / 2**30:.1f} GiB"
            + (f"; {hint}" if hint else "")
        )


def no_unknown(func: str, opts: Mapping[str, Any], allowed: Iterable[str]) -> None:
    """Refuse option names a function does not know, so a typo is never silently ignored."""
    allowed = sorted(allowed)
    bad = [k for k in opts if k not in allowed]
    if bad:
        raise ParameterTypeError(
            f"{func}() got unknown option(s) {', '.join(map(repr, bad))}; "
            f"known options: {', '.join(allowed)}"
        )


def shape(name: str, value: Any, ndim: int) -> tuple[int, ...]:
    """Check a shape: ``ndim`` positive integers."""
    if isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_)):
        value = (int(value),) * ndim
    try:
        items = tuple(value)
    except TypeError:
        raise ParameterTypeError(f"{name} must be a tuple of {ndim} positive integers, got {value!r}") from None
    if len(items) != ndim:
        raise ParameterError(f"{name} must have {ndim} entries, got {len(items)}: {value!r}")
    return tuple(number(f"{name}[{i}]", x, lo=1, integer=True) for i, x in enumerate(items))


def lightfield(lf: Any, name: str = "lf", *, allow_4d: bool = True) -> tuple[np.ndarray, bool]:
    """Bring a light field to the gpulf layout ``(Nt, Ns, Nv, Nu, C)`` as float32 or float64.

    Integer inputs are scaled by their type's range (uint8 by 1/255, uint16 by 1/65535, other
    integer types by their maximum) so that they land in [0, 1]; float64 stays float64, every
    other float becomes float32. Non-finite samples, and samples of magnitude above
    :data:`MAX_SAMPLE`, are kept: the filters give them weight 0.

    Returns
    -------
    lf5 : ndarray, shape (Nt, Ns, Nv, Nu, C)
    was_4d : bool
        True if the input had no channel axis (the caller drops it again on output).
    """
    if isinstance(lf, np.memmap):
        arr = lf
    else:
        try:
            arr = np.asarray(lf)
        except Exception as exc:  # e.g. ragged nested lists
            raise ParameterTypeError(f"{name} must be an array, got {type(lf).__name__}: {exc}") from None
    if arr.dtype == object or arr.dtype.kind not in "biuf":
        raise ParameterTypeError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    if arr.ndim == 4 and allow_4d:
        arr = arr[..., None]
        was_4d = True
    elif arr.ndim == 5:
        was_4d = False
    else:
        want = "4 (t, s, v, u) or 5 (t, s, v, u, c)" if allow_4d else "5 (t, s, v, u, c)"
        raise ParameterError(f"{name} must have {want} dimensions, got {arr.ndim} (shape {arr.shape})")
    if min(arr.shape) < 1:
        raise ParameterError(f"{name} has an empty dimension: shape {arr.shape}")
    if arr.dtype.kind == "b":
        arr = arr.astype(np.float32)
    elif arr.dtype.kind in "iu":
        scale = float(np.iinfo(arr.dtype).max)
        arr = arr.astype(np.float32) / np.float32(scale)
    elif arr.dtype != np.float64 and arr.dtype != np.float32:
        arr = arr.astype(np.float32)
    return arr, was_4d


def weight(w: Any, lf_shape: Sequence[int], name: str = "weight", *, zero_nonfinite: bool = True
           ) -> np.ndarray | None:
    """Check an optional per-sample weight ``(Nt, Ns, Nv, Nu)`` in [0, 1].

    Non-finite weights are treated as 0 (missing): with ``zero_nonfinite`` they are set to 0
    in a copy, otherwise left for the caller (the streaming filters zero them tile by tile).
    Values are not clipped silently: a weight outside [0, 1] is an error. The check runs one
    view row at a time, so a ``numpy.memmap`` weight stays mapped (its pages dropped as it
    goes) and is returned as it is unless a copy is needed.
    """
    if w is None:
        return None
    arr = w if isinstance(w, np.ndarray) else np.asarray(w)
    if arr.dtype.kind not in "biuf":
        raise ParameterTypeError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    want = tuple(lf_shape[:4])
    if arr.shape != want:
        raise ParameterError(f"{name} must have shape (Nt, Ns, Nv, Nu) = {want}, got {arr.shape}")
    if zero_nonfinite:
        arr = arr.astype(np.float64 if arr.dtype == np.float64 else np.float32, copy=False)
    pages, lo, hi, finite = Pages(arr), math.inf, -math.inf, True
    for t in range(arr.shape[0]):
        slab = np.asarray(arr[t])
        ok = np.isfinite(slab)
        vals = slab if ok.all() else slab[ok]
        finite = finite and vals.size == slab.size
        if vals.size:
            lo, hi = min(lo, float(vals.min())), max(hi, float(vals.max()))
        pages.release(arr[t])
    if not finite and zero_nonfinite:
        arr = np.where(np.isfinite(arr), arr, 0).astype(arr.dtype)
        lo, hi = min(lo, 0.0), max(hi, 0.0)
    if lo < 0 or hi > 1:
        raise ParameterError(f"{name} values must be in [0, 1], got range [{lo:g}, {hi:g}]")
    return arr


def view_index(name: str, view: Any, grid: Sequence[int]) -> tuple[int, int]:
    """Check a camera index ``(t0, s0)`` against the grid ``(Nt, Ns)``."""
    try:
        t0, s0 = view
    except (TypeError, ValueError):
        raise ParameterTypeError(f"{name} must be a pair (t0, s0), got {view!r}") from None
    t0 = number(f"{name}[0]", t0, lo=0, hi=grid[0] - 1, integer=True)
    s0 = number(f"{name}[1]", s0, lo=0, hi=grid[1] - 1, integer=True)
    return t0, s0


#: :func:`samples`: a valid sample above this lies far outside the nominal [0, 1] scale, and
#: more than :data:`SCALE_FRACTION` of them say that the scale is another one.
SCALE_LIMIT = 2.0
SCALE_FRACTION = 0.01


def samples(data: np.ndarray, weight: np.ndarray | None, *, clamp: bool, name: str = "the light field") -> None:
    """Refuse samples that cannot be filtered as asked (:class:`~gpulf.errors.DataError`).

    - No valid sample (every one non-finite or of weight 0): the output would be all
      invalid (zeros).
    - With ``clamp``: more than :data:`SCALE_FRACTION` of the valid samples above
      :data:`SCALE_LIMIT`, i.e. a light field in another scale than linear [0, 1] (a float
      file in 0..255, say): clamping the output to [0, 1] would flatten it. Noise on [0, 1]
      data stays far below that. Integer samples are scaled by their type's range when
      filtered and are not checked for scale.

    One pass over the samples, one view (``data[t, s]``) at a time and no copy of it, so that
    a memory-mapped light field is read, never loaded whole.
    """
    clamp = clamp and data.dtype.kind == "f"
    valid = above = 0
    top = -math.inf
    pages, wpages = Pages(data), Pages(weight)  # a memmap's pages are dropped view by view
    for t in range(data.shape[0]):
        for s in range(data.shape[1]):
            x = np.asarray(data[t, s])
            ok = np.isfinite(x)
            if weight is not None:
                w = np.asarray(weight[t, s]) > 0
                ok &= w[..., None] if x.ndim == w.ndim + 1 else w
                wpages.release(weight[t, s])
            valid += int(np.count_nonzero(ok))
            if clamp:
                far = (x > SCALE_LIMIT) & ok
                above += int(np.count_nonzero(far))
                if far.any():
                    top = max(top, float(x[far].max()))
            pages.release(data[t, s])
    if valid == 0:
        raise DataError(f"{name} has no valid sample (every sample is NaN or infinite, or has weight 0): "
                        "nothing to filter")
    if clamp and above > SCALE_FRACTION * valid:
        raise DataError(
            f"{name} is not in the linear [0, 1] scale: {100.0 * above / valid:.3g} % of its samples exceed "
            f"{SCALE_LIMIT:g} (largest {top:.6g}), and clamping the output to [0, 1] would flatten them; rescale "
            "it (a float file in 0..255: divide by 255) or filter it as it is without clamping (--no-clamp, clamp=False)"
        )
