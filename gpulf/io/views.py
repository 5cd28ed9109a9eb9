"""Light fields stored as a folder of view images, and the HCI benchmark's folders."""

from __future__ import annotations

import configparser
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .. import _checks
from ..errors import FormatError, ParameterError
from ..lightfield import LightField
from ._stream import Loader, check_out, stream_grid
from .grid import ViewGrid, find_grid
from .images import IMAGE_SUFFIXES, decode_image, read_image
from .parallax import check as _check_parallax
from .pfm import read_pfm

__all__ = ["read_views", "read_hci", "DEFAULT_PATTERNS", "HCI_PATTERN"]

#: The HCI 4D Light Field Benchmark's views: K = Ns * row + col.
HCI_PATTERN = "input_Cam{k}.png"
#: Tried in order by :func:`read_views` when no pattern is given: the Stanford light-field
#: archive (``out_RR_CC_<x>_<y>_.png``), names ending in ``_ROW_COL`` (the Lytro folders
#: ``IMG_0001_NNN_RR_CC.png``), the HCI benchmark.
DEFAULT_PATTERNS = tuple(
    stem + ext for stem in ("out_{t}_{s}_*", "*_{t}_{s}", "input_Cam{k}") for ext in (".png", ".tif", ".tiff")
)
#: Rec. 709 luminance weights, for channels=1 from RGB.
_LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)
#: HCI disparity -> gpulf slope. Measured, not assumed: tests/test_io.py aligns neighbouring
#: HCI views along both t and s and finds the best slope is the negated ground truth.
HCI_SLOPE_SIGN = -1.0


def read_views(
    folder: str | os.PathLike,
    pattern: str | None = None,
    *,
    linear: bool = True,
    out: str | os.PathLike | np.ndarray | None = None,
    channels: int | None = None,
    alpha: str = "weight",
    grid: Sequence[int] | None = None,
    transpose: bool = False,
) -> LightField:
    """Read a folder of view images, one view at a time, into a light field.

    Parameters
    ----------
    folder : path-like
        The folder holding one image per view (PNG or TIFF, 8 or 16 bits, or float TIFF;
        greyscale, grey+alpha, RGB or RGBA).
    pattern : str, optional
        File-name pattern with ``{t}`` and ``{s}`` fields, or ``{k}`` (see
        :mod:`gpulf.io.grid`), e.g. ``"IMG_0002_{n}_{t}_{s}.png"``. Default: the first of
        :data:`DEFAULT_PATTERNS` that matches a file.
    linear : bool
        Decode 8/16-bit samples from sRGB to linear intensity (default); False keeps the
        encoded values, scaled to [0, 1]. Floating-point images are taken as linear already.
    out : path-like or ndarray, optional
        A path: read into an ``.npy`` memory map there (created atomically; the weight, if
        any, goes to ``NAME.weight.npy``), so that a light field larger than memory can be
        read. An array: float32 of the light field's shape, filled in place.
    channels : {None, 1, 3}
        None keeps the files' colour channels; 1 converts RGB to luminance (Rec. 709
        weights, on the values as decoded), 3 repeats a grey channel.
    alpha : {"weight", "drop"}
        An alpha channel becomes the light field's weight (alpha / max, never sRGB-decoded):
        alpha 0 marks a missing sample. ``"drop"`` ignores it.
    grid : (Nt, Ns), optional
        The grid size for a ``{k}`` pattern (default: square).
    transpose : bool
        Swap the grid's rows and columns: the view the pattern places at ``(t, s)`` goes to
        ``(s, t)``. For folders whose names give the column first. After reading, the
        parallax across the grid is measured (:mod:`gpulf.io.parallax`): when stepping ``s``
        moves the image along ``v`` a :class:`~gpulf.io.parallax.TransposedGridWarning`
        names this fix.

    Returns
    -------
    LightField
        ``data`` (Nt, Ns, Nv, Nu, C) float32 (a memory map with ``out=`` a path); ``meta``
        holds ``source``, ``pattern``, ``files`` (names, [t][s]), ``t_values`` and
        ``s_values`` (the indices found in the names), ``linear``, ``transposed`` and
        ``parallax`` (the measured displacements, pixels).

    Raises
    ------
    FormatError
        No file matches; a grid position with no file or several; a view whose size,
        channel count or sample type differs from the first view's; an unreadable file.
        The message names the files or positions.
    """
    linear = _checks.boolean("linear", linear)
    alpha = _checks.choice("alpha", alpha, ("weight", "drop"))
    if channels is not None and (isinstance(channels, bool) or channels not in (1, 3)):
        raise ParameterError(f"channels must be None, 1 or 3, got {channels!r}")
    transpose = _checks.boolean("transpose", transpose)
    check_out(out)
    views = find_grid(folder, pattern, DEFAULT_PATTERNS, IMAGE_SUFFIXES, grid)
    return _read_grid(views, Path(folder), linear, out, channels, alpha, transpose)


def _transposed(views: ViewGrid) -> ViewGrid:
    """The grid with rows and columns swapped."""
    files = tuple(zip(*views.files))
    return ViewGrid(files=files, t_values=views.s_values, s_values=views.t_values, pattern=views.pattern)


def _read_grid(views: ViewGrid, folder: Path, linear, out, channels, alpha, transpose: bool) -> LightField:
    if transpose:
        views = _transposed(views)
    data, weight = stream_grid(views, _view_loader(linear, channels, alpha), out, f"reading {folder.name}")
    p = _check_parallax(data, str(folder))
    meta = {
        "source": str(folder),
        "pattern": views.pattern,
        "files": [[f.name for f in row] for row in views.files],
        "t_values": list(views.t_values),
        "s_values": list(views.s_values),
        "linear": linear,
        "transposed": transpose,
        "parallax": {"along_s": p.along_s, "along_t": p.along_t},
    }
    return LightField(data, weight, meta=meta)


def _view_loader(linear: bool, channels: int | None, alpha: str) -> Loader:
    def load(path: Path):
        raw = read_image(path)
        x, w = decode_image(raw, path, linear=linear, alpha=alpha)
        if channels == 1 and x.shape[2] == 3:
            x = (x @ _LUMA)[..., None]
        elif channels == 3 and x.shape[2] == 1:
            x = np.repeat(x, 3, axis=2)
        layout = f"{raw.shape[0]}x{raw.shape[1]} with {1 if raw.ndim == 2 else raw.shape[2]} channel(s) of {raw.dtype}"
        return x, w, layout

    return load


def read_hci(
    folder: str | os.PathLike,
    *,
    linear: bool = True,
    out: str | os.PathLike | np.ndarray | None = None,
    alpha: str = "weight",
    transpose: bool = False,
) -> LightField:
    """Read a scene folder of the HCI 4D Light Field Benchmark (Honauer et al., ACCV 2016).

    Views ``input_CamKKK.png`` with ``K = Ns * t + s`` (t = row, s = column, as gpulf's
    t and s: measured by the tests); the grid is ``num_cams_y x num_cams_x`` from
    ``parameters.cfg`` when present, else square.

    Parameters
    ----------
    folder : path-like
    linear, out, alpha, transpose :
        As for :func:`read_views` (the parallax check included).

    Returns
    -------
    LightField
        As :func:`read_views`, and in ``meta``: ``parameters`` (the ``parameters.cfg``
        sections as dicts of numbers and strings, if the file exists), ``disparity`` (the
        centre view's ground truth ``gt_disp_lowres.pfm``, (Nv, Nu) float32, pixels per view
        step, HCI's sign) and ``slopes`` (the same in gpulf's slope convention:
        ``slopes = -disparity``).
    """
    folder = Path(folder)
    linear = _checks.boolean("linear", linear)
    alpha = _checks.choice("alpha", alpha, ("weight", "drop"))
    transpose = _checks.boolean("transpose", transpose)
    check_out(out)
    params = _read_cfg(folder / "parameters.cfg")
    cams = params.get("extrinsics", {})
    grid = (cams["num_cams_y"], cams["num_cams_x"]) if {"num_cams_x", "num_cams_y"} <= set(cams) else None
    views = find_grid(folder, HCI_PATTERN, (), None, grid)
    lf = _read_grid(views, folder, linear, out, None, alpha, transpose)
    if params:
        lf.meta["parameters"] = params
    disp_file = folder / "gt_disp_lowres.pfm"
    if disp_file.is_file():
        disp = read_pfm(disp_file)
        if disp.shape != lf.shape[2:4]:
            raise FormatError(
                f"{disp_file} is {disp.shape[1]}x{disp.shape[0]} pixels, the views {lf.shape[3]}x{lf.shape[2]}"
            )
        lf.meta["disparity"] = disp
        lf.meta["slopes"] = (HCI_SLOPE_SIGN * disp).astype(np.float32)
    return lf


def _read_cfg(path: Path) -> dict:
    if not path.is_file():
        return {}
    cfg = configparser.ConfigParser()
    try:
        cfg.read(path, encoding="utf-8")
    except (configparser.Error, UnicodeError) as exc:
        raise FormatError(f"cannot read {path}: {exc}") from None
    return {name: {k: _number(v) for k, v in cfg[name].items()} for name in cfg.sections()}


def _number(text: str):
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text
