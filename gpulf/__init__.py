"""gpulf: linear volumetric focus for light fields.

The 4D frequency hyperfan of Dansereau, Pizarro and Williams (ACM TOG 2015), exact in the
frequency domain (:mod:`gpulf.reference`, matching the MATLAB Light Field Toolbox) and fast
in the spatial domain as parallel kernels (:mod:`gpulf.backends`: OpenCL, Warp, NumPy).

Layout: a light field is ``lf[t, s, v, u, c]``, float32, linear intensity in [0, 1]; a
slope ``m`` is the disparity in pixels per camera step. See docs/design.md and the README.

``gpulf.filter`` and ``gpulf.plan`` are the filtering entry (:mod:`gpulf.filtering`): one
call filters an array, a memmap or a :class:`LightField` with the method that fits (or the
one named in :data:`gpulf.planner.METHODS`). Submodules load on first use: ``gpulf.design``,
``gpulf.reference``, ``gpulf.hybrid``, ``gpulf.fir``, ``gpulf.io``, ``gpulf.simulate``,
``gpulf.metrics``, ``gpulf.geometry``, ...
"""

from __future__ import annotations

import importlib

from .errors import (
    BackendError,
    FormatError,
    GpulfError,
    InputFileNotFoundError,
    MissingDependencyError,
    ParameterError,
    ParameterTypeError,
    ResourceError,
)
from .lightfield import LightField

__version__ = "0.1.0"

_SUBMODULES = {
    "backends", "batch", "design", "export", "figures", "fir", "fftengine", "geometry", "hybrid", "io",
    "metrics", "noise", "planner", "reference", "simulate", "tune", "backscatter", "view", "filtering", "overlap",
}
#: Functions re-exported from submodules, loaded on first use.
_FUNCTIONS = {
    "render_slice": "ops",
    "convolve": "ops",
    "shift_sum": "ops",
    "plan": "filtering",
    "filter": "filtering",
}

__all__ = [
    "GpulfError", "ParameterError", "ParameterTypeError", "InputFileNotFoundError", "FormatError",
    "MissingDependencyError", "BackendError", "ResourceError", "LightField", "__version__",
    *sorted(_FUNCTIONS),
]


def __getattr__(name: str):
    if name in _SUBMODULES:
        return importlib.import_module(f"{__name__}.{name}")
    if name in _FUNCTIONS:
        mod = importlib.import_module(f"{__name__}.{_FUNCTIONS[name]}")
        return getattr(mod, name)
    raise AttributeError(f"module 'gpulf' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | _SUBMODULES | set(_FUNCTIONS))
