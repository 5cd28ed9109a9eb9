"""Export a filter as a self-contained C / OpenCL renderer (``gpulf export``).

:func:`export` writes a folder that builds with a C compiler and needs nothing from gpulf:
the taps as a C header, a portable C99 renderer that streams the input rows it needs
(memory bounded by the taps' row support x the views they reach x the width, never the whole
light field), its command-line front end ``gpulf_render``, an OpenCL 1.2 host program running
gpulf's own ``kernels/convolve.cl``, a Makefile (cross-compilers through ``CC=``) and a
README. Weights are stored at float32, float16 or int16 (fixed point with 32-bit sums, for
devices without an FPU); :mod:`gpulf.precision` derives the error bound of each.

Modules: :mod:`~gpulf.precision` (weights, scaling, bounds),
:mod:`~gpulf.export.layout` (tap groups, workspace formula), :mod:`~gpulf.export.header`
(the generated C), :mod:`~gpulf.export.folder` (the folder), :mod:`~gpulf.export.toolchain`
(building and running an export from Python: compilers, qemu, an ICD for a pip PoCL).
"""

from __future__ import annotations

from .folder import Export, export
from .layout import workspace_bytes
from ..precision import PRECISIONS, StoredTaps, error_bound, quantise

__all__ = ["export", "Export", "PRECISIONS", "StoredTaps", "quantise", "error_bound", "workspace_bytes"]
