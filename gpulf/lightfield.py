"""The light-field container: samples, optional weight, geometry and metadata together.

Every public function that takes a light field takes a :class:`LightField` or an array: it
calls :func:`unpack` first (a LightField brings its own weight) and, where its result is a
light field, :func:`like` last, so a LightField in gives a LightField out (the filtered
samples and weight, the input's geometry and metadata) and an array in gives an array out.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from . import _checks
from .errors import ParameterTypeError
from .geometry import Geometry

__all__ = ["LightField", "unpack", "like"]


@dataclass
class LightField:
    """A 4D light field in the gpulf layout.

    Attributes
    ----------
    data : ndarray, shape (Nt, Ns, Nv, Nu, C), float32 (or float64)
        Linear intensity, nominally in [0, 1]; may be a ``numpy.memmap``.
    weight : ndarray, shape (Nt, Ns, Nv, Nu), optional
        Per-sample weight in [0, 1] (0 = missing/invalid); None means all valid.
    geometry : Geometry, optional
        Camera geometry (slope <-> depth), when known.
    meta : dict
        Everything else worth keeping: source files, exposure, filter parameters, ground
        truth (e.g. ``meta["slopes"]``, an (Nv, Nu) slope map of the centre view).
    """

    data: np.ndarray
    weight: np.ndarray | None = None
    geometry: Geometry | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        data, was_4d = _checks.lightfield(self.data, "data")
        self.data = data
        self.weight = _checks.weight(self.weight, data.shape)
        if self.geometry is not None and not isinstance(self.geometry, Geometry):
            raise ParameterTypeError(
                f"geometry must be a gpulf.geometry.Geometry or None, got {type(self.geometry).__name__}"
            )
        if not isinstance(self.meta, Mapping):
            raise ParameterTypeError(f"meta must be a dict, got {type(self.meta).__name__}")
        if not isinstance(self.meta, dict):
            self.meta = dict(self.meta)

    @property
    def shape(self) -> tuple[int, int, int, int, int]:
        return tuple(self.data.shape)

    @property
    def views(self) -> tuple[int, int]:
        """Camera grid ``(Nt, Ns)``."""
        return tuple(self.data.shape[:2])

    @property
    def centre(self) -> tuple[int, int]:
        """Index ``(t, s)`` of the centre view (the lower middle for even grids)."""
        nt, ns = self.views
        return ((nt - 1) // 2, (ns - 1) // 2)

    def view(self, t: int | None = None, s: int | None = None) -> np.ndarray:
        """One camera's image ``(Nv, Nu, C)``; the centre view by default."""
        ct, cs = self.centre
        t0, s0 = _checks.view_index("view", (ct if t is None else t, cs if s is None else s), self.views)
        return np.asarray(self.data[t0, s0])


def unpack(lf: Any, weight: Any = None) -> tuple[Any, Any, LightField | None]:
    """``(samples, weight, the LightField or None)`` of a light-field argument.

    A :class:`LightField` brings its own weight unless ``weight`` is given (an explicit
    weight wins); anything else is returned as it came, for the caller's own checks (a
    ``numpy.memmap`` stays one: nothing is read here).
    """
    if isinstance(lf, LightField):
        return lf.data, (lf.weight if weight is None else weight), lf
    return lf, weight, None


def like(template: LightField | None, data: np.ndarray, weight: np.ndarray | None):
    """A filter's result in the form its input had: ``data`` itself for an array input, else a
    :class:`LightField` of ``data`` and ``weight`` with ``template``'s geometry and (a copy
    of) its metadata.

    ``data`` (Nt, Ns, Nv, Nu, C) and ``weight`` (Nt, Ns, Nv, Nu) come from a gpulf filter,
    valid by construction, and are not checked again: a memmap output is not read back.
    """
    if template is None:
        return data
    out = object.__new__(LightField)  # no __post_init__: it would read a memmap weight whole
    out.data, out.weight, out.geometry, out.meta = data, weight, template.geometry, dict(template.meta)
    return out
