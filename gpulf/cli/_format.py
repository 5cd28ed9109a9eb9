"""Numbers as the command line prints them: 6 significant digits, no binary round-off tails.

``-2.8000000000000043`` prints as ``-2.8``, ``0.30000000000000004`` as ``0.3``; integers and
whole numbers stored as floats print without a fraction (``3.0`` -> ``3``); a result's
files keep the full values.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from typing import Any

__all__ = ["number", "values"]


def number(x: Any, digits: int = 6) -> str:
    """``x`` (a real number) rounded to ``digits`` significant digits, as short as it gets."""
    if isinstance(x, bool) or not isinstance(x, numbers.Real):
        return str(x)
    if isinstance(x, numbers.Integral):
        return str(int(x))
    v = float(x)
    if not math.isfinite(v):
        return str(v)
    text = f"{v:.{digits}g}"
    return "0" if text == "-0" else text


def values(obj: Any, digits: int = 6) -> str:
    """A parameter record (dicts, lists, numbers, strings) as one line, numbers by :func:`number`:
    ``{"slope1": -2.8000000000000043, "bw": 0.05}`` -> ``slope1=-2.8, bw=0.05``."""
    if isinstance(obj, Mapping):
        return ", ".join(f"{k}={_item(v, digits)}" for k, v in obj.items())
    return _item(obj, digits)


def _item(v: Any, digits: int) -> str:
    if isinstance(v, Mapping):
        return "{" + values(v, digits) + "}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_item(x, digits) for x in v) + "]"
    return number(v, digits)
