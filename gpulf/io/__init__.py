"""Reading and writing light fields and images.

:func:`read` picks the reader from the path; each reader can also be called directly:

=======================  ===============================================================
reader                   input
=======================  ===============================================================
:func:`read_npz`         gpulf's own ``.npz`` (written by :func:`write`)
:func:`read_npy`         an ``.npy`` array (memory-mapped), e.g. from :func:`atomic_npy`
:func:`read_views`       a folder of view images named by a ``{t}``/``{s}`` pattern
:func:`read_hci`         an HCI 4D Light Field Benchmark scene folder, with ground truth
:func:`read_eslf`        the MATLAB toolbox's lenslet-tiled ESLF image
:func:`read_mat`         the MATLAB toolbox's ``.mat`` (v5 through scipy, v7.3 through h5py)
:func:`read_raw`         camera RAW files, one per camera (rawpy), kept linear
=======================  ===============================================================

Every light field comes back as a :class:`gpulf.LightField` in the layout
``lf[t, s, v, u, c]``, float32, linear intensity in [0, 1]. Writers (:func:`write`,
:func:`write_image`, :func:`atomic_npy`) are atomic: a failure leaves any existing file
untouched. Optional modules load only when a format needs them: imageio and tifffile
(extra ``images``), rawpy (``raw``), h5py (``mat``); PNG is written, and if need be read,
with numpy and zlib alone.
"""

from __future__ import annotations

import inspect
import os
from pathlib import Path

import numpy as np

from .. import _checks
from ..errors import InputFileNotFoundError, ParameterError
from ..geometry import Geometry
from ..lightfield import LightField
from .eslf import read_eslf
from .grid import compile_pattern
from .images import IMAGE_SUFFIXES, read_image, write_image
from .mat import read_mat
from .npz import FORMAT_VERSION, atomic_npy, read_npy, read_npz, weight_path, write_npz
from .parallax import TransposedGridWarning
from .parallax import check as _check_parallax
from .parallax import transpose as _swap_grid
from .pfm import read_pfm
from .raw import RAW_SUFFIXES, read_raw
from .srgb import srgb_decode, srgb_encode
from .views import DEFAULT_PATTERNS, HCI_PATTERN, read_hci, read_views

__all__ = [
    "read", "write", "read_views", "read_hci", "read_eslf", "read_mat", "read_raw", "read_npz",
    "read_npy", "write_npz", "write_image", "read_image", "read_pfm", "atomic_npy", "weight_path",
    "srgb_encode", "srgb_decode", "DEFAULT_PATTERNS", "FORMAT_VERSION", "reader_options", "TransposedGridWarning",
]


def _read_manifest(path, **opts) -> LightField:
    return read_raw(manifest=path, **opts)


#: reader -> the parameters that are not options (the path and what the path decides)
_NOT_OPTIONS = {
    read_npz: {"path"},
    read_npy: {"path"},
    read_mat: {"path"},
    read_eslf: {"path"},
    read_views: {"folder"},
    read_hci: {"folder"},
    read_raw: {"source", "manifest"},
    _read_manifest: {"path", "source", "manifest", "pattern"},
}


def _reader(p: Path):
    if p.is_dir():
        names = [n.name for n in p.iterdir() if not n.name.startswith(".")]
        hci, _ = compile_pattern(HCI_PATTERN)
        if any(hci.fullmatch(n) for n in names):
            return read_hci
        lower = [n.lower() for n in names]
        if any(n.endswith(RAW_SUFFIXES) for n in lower) and not any(n.endswith(IMAGE_SUFFIXES) for n in lower):
            return read_raw
        return read_views
    suffix = p.suffix.lower()
    by_suffix = {".npz": read_npz, ".npy": read_npy, ".mat": read_mat, ".csv": _read_manifest, ".toml": _read_manifest}
    if suffix in by_suffix:
        return by_suffix[suffix]
    if suffix in IMAGE_SUFFIXES:
        return read_eslf
    if suffix in RAW_SUFFIXES:
        return read_raw
    raise ParameterError(
        f"cannot tell the format of {p} from its suffix {suffix!r}: known are .npz, .npy, .mat, "
        f"images {', '.join(IMAGE_SUFFIXES)} (ESLF), RAW files, .csv/.toml manifests, or a folder"
    )


def read(path: str | os.PathLike, *, transpose: bool = False, **opts) -> LightField:
    """Read a light field, choosing the reader from the path.

    - a folder: HCI benchmark views (``input_CamKKK.png``) -> :func:`read_hci`; only RAW
      files -> :func:`read_raw`; otherwise view images -> :func:`read_views`;
    - ``.npz`` -> :func:`read_npz`; ``.npy`` -> :func:`read_npy`; ``.mat`` -> :func:`read_mat`;
    - an image (``.png``, ``.tif`` ...) -> :func:`read_eslf` (a lenslet-tiled image);
    - a RAW file -> :func:`read_raw` (one camera); ``.csv``/``.toml`` -> :func:`read_raw`
      with that manifest.

    Parameters
    ----------
    path : path-like
    transpose : bool
        Swap the camera grid's rows and columns (``t`` and ``s``), for sources that store the
        column first. Every reader's result is checked for a transposed grid from the views
        themselves (:mod:`gpulf.io.parallax`) and a
        :class:`~gpulf.io.parallax.TransposedGridWarning` names this fix.
    **opts
        Options of the chosen reader (e.g. ``pattern=``, ``out=``, ``lenslet_size=``).

    Raises
    ------
    InputFileNotFoundError
        ``path`` does not exist.
    ParameterTypeError
        An option the chosen reader does not have (a typo is never ignored).
    """
    p = Path(path)
    reader = _reader(_existing(p))
    public = read_raw if reader is _read_manifest else reader  # whose options apply
    options = reader_options(p)
    _checks.no_unknown(public.__name__, opts, options)
    transpose = _checks.boolean("transpose", transpose)
    if "transpose" in options:  # the folder readers transpose the grid of files (and check it)
        return reader(p, transpose=transpose, **opts)
    lf = reader(p, **opts)
    if transpose:
        weight = None if lf.weight is None else _swap_grid(lf.weight)
        lf = LightField(_swap_grid(lf.data), weight, lf.geometry, {**lf.meta, "transposed": True})
    _check_parallax(lf.data, str(p))
    return lf


def _existing(p: Path) -> Path:
    if not p.exists():
        raise InputFileNotFoundError(f"no such file or folder: {p}")
    return p


def reader_options(path: str | os.PathLike) -> frozenset[str]:
    """The option names :func:`read` accepts for ``path``: those of the reader it picks
    (e.g. ``pattern`` and ``grid`` for a view folder, ``lenslet_size`` for an ESLF image).

    Raises
    ------
    InputFileNotFoundError
        ``path`` does not exist.
    ParameterError
        Its format cannot be told from its suffix.
    """
    reader = _reader(_existing(Path(path)))
    public = read_raw if reader is _read_manifest else reader
    return frozenset(set(inspect.signature(public).parameters) - _NOT_OPTIONS[reader])


def write(
    path: str | os.PathLike,
    lf: LightField | np.ndarray,
    weight=None,
    geometry: Geometry | None = None,
    meta: dict | None = None,
    *,
    compress: bool = False,
) -> Path:
    """Write a light field (a :class:`LightField` or an array) to a gpulf ``.npz`` file.

    See :mod:`gpulf.io.npz` for the format; :func:`read` reads it back. ``weight``,
    ``geometry`` and ``meta`` replace a LightField's own when given. The write is atomic.
    For images use :func:`write_image`; for outputs larger than memory :func:`atomic_npy`.
    """
    p = Path(path)
    if p.suffix.lower() != ".npz":
        raise ParameterError(
            f"write() writes gpulf .npz files, got {str(p)!r}; use write_image() for .png/.tif images"
        )
    return write_npz(p, lf, weight, geometry, meta, compress=compress)
