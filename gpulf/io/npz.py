"""gpulf's own files: the ``.npz`` light-field format and ``.npy`` memory maps.

The ``.npz`` format (version 1) is a NumPy zip archive (``numpy.savez``, no pickles) with

==========  =====================================  ==========================================
key         array                                  content
==========  =====================================  ==========================================
``lf``      float32 (Nt, Ns, Nv, Nu, C)            the samples (float64 is kept as float64)
``weight``  float32 (Nt, Ns, Nv, Nu), optional     per-sample weight in [0, 1]
``meta``    0-d unicode string                     JSON: ``{"format": "gpulf.lightfield",
                                                   "version": 1, "geometry": {...} | null,
                                                   "meta": {...}}``
``meta.N``  any numeric array, optional            an array inside ``meta``: the JSON holds
                                                   ``{"__ndarray__": "meta.N"}`` in its place
==========  =====================================  ==========================================

``geometry`` is :meth:`gpulf.geometry.Geometry.to_dict`. ``meta`` may hold dicts with string
keys, lists, tuples (read back as lists), strings, numbers, booleans, None, paths (read back
as strings) and numeric arrays (e.g. ``meta["slopes"]``).

An ``.npz`` is read whole into memory. Light fields larger than memory live in ``.npy``
files instead: :func:`atomic_npy` creates one as a memory map (atomically), :func:`read_npy`
maps one back; a weight travels beside it as ``NAME.weight.npy``.
"""

from __future__ import annotations

import contextlib
import json
import os
import struct
import zipfile
import zlib
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .. import _checks
from .._atomic import atomic_memmap, atomic_path
from ..errors import (
    FormatError,
    GpulfError,
    InputFileNotFoundError,
    ParameterError,
    ParameterTypeError,
    ResourceError,
)
from ..geometry import Geometry
from ..lightfield import LightField

__all__ = ["write_npz", "read_npz", "atomic_npy", "read_npy", "weight_path", "FORMAT_VERSION"]

#: Version of the ``.npz`` layout written by :func:`write_npz`.
FORMAT_VERSION = 1
_FORMAT = "gpulf.lightfield"
_ARRAY = "__ndarray__"
#: What reading a damaged archive can raise, from zipfile, zlib, numpy and json (zipfile:
#: NotImplementedError for an unknown zip version or compression, RuntimeError for an
#: "encrypted" member, struct.error / OverflowError for mangled header fields).
_DAMAGED = (zipfile.BadZipFile, zlib.error, ValueError, OSError, EOFError, KeyError, UnicodeError,
            NotImplementedError, RuntimeError, struct.error, OverflowError)


def as_lightfield(lf, weight=None, geometry=None, meta=None) -> LightField:
    """A :class:`LightField` from a LightField or an array; the other arguments, when given,
    replace the LightField's own."""
    if isinstance(lf, LightField):
        return LightField(
            lf.data,
            lf.weight if weight is None else weight,
            lf.geometry if geometry is None else geometry,
            dict(lf.meta) if meta is None else meta,
        )
    return LightField(lf, weight, geometry, {} if meta is None else meta)


def write_npz(
    path: str | os.PathLike,
    lf: LightField | np.ndarray,
    weight=None,
    geometry: Geometry | None = None,
    meta: Mapping[str, Any] | None = None,
    *,
    compress: bool = False,
) -> Path:
    """Write a light field to a gpulf ``.npz`` file, atomically (see the module docstring).

    Parameters
    ----------
    path : path-like
        Destination; its folder must exist. Any suffix is kept as given.
    lf : LightField or array_like (Nt, Ns, Nv, Nu[, C])
    weight, geometry, meta : optional
        Override (or, for an array, supply) the light field's own.
    compress : bool
        Deflate the arrays (smaller, slower; float samples rarely shrink much).

    Returns
    -------
    Path
    """
    if geometry is not None and not isinstance(geometry, Geometry):
        raise ParameterTypeError(f"geometry must be a gpulf.geometry.Geometry, got {type(geometry).__name__}")
    field = as_lightfield(lf, weight, geometry, meta)
    compress = _checks.boolean("compress", compress)
    arrays: dict[str, np.ndarray] = {}
    header = {
        "format": _FORMAT,
        "version": FORMAT_VERSION,
        "geometry": None if field.geometry is None else field.geometry.to_dict(),
        "meta": _encode(field.meta, arrays, "meta"),
    }
    arrays["meta"] = np.array(json.dumps(header))
    arrays["lf"] = field.data
    if field.weight is not None:
        arrays["weight"] = field.weight
    save = np.savez_compressed if compress else np.savez
    p = Path(path)
    with atomic_path(p, suffix=".npz") as tmp, open(tmp, "wb") as f:
        save(f, **arrays)
    return p


def _encode(value: Any, arrays: dict, where: str) -> Any:
    if isinstance(value, Mapping):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ParameterTypeError(f"{where} keys must be strings, got {k!r}")
            out[k] = _encode(v, arrays, f"{where}[{k!r}]")
        return out
    if isinstance(value, (list, tuple)):
        return [_encode(v, arrays, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in "biufcUS":
            raise ParameterTypeError(f"{where} is an array of dtype {value.dtype}, which cannot be stored")
        key = f"meta.{sum(k.startswith('meta.') for k in arrays)}"
        arrays[key] = np.asarray(value)
        return {_ARRAY: key}
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise ParameterTypeError(
        f"{where} has type {type(value).__name__}, which cannot be stored; allowed: dict, list, tuple, "
        "str, int, float, bool, None, path, numeric ndarray"
    )


def _decode(value: Any, arrays: Mapping[str, np.ndarray], name: str) -> Any:
    if isinstance(value, dict):
        if set(value) == {_ARRAY}:
            key = value[_ARRAY]
            if key not in arrays:
                raise FormatError(f"{name}: meta refers to array {key!r}, which the file does not hold")
            return arrays[key]
        return {k: _decode(v, arrays, name) for k, v in value.items()}
    if isinstance(value, list):
        return [_decode(v, arrays, name) for v in value]
    return value


def read_npz(path: str | os.PathLike) -> LightField:
    """Read a light field written by :func:`write_npz` (or any ``.npz`` with an ``lf`` key).

    Raises
    ------
    InputFileNotFoundError
        No such file.
    FormatError
        Not an ``.npz``, truncated or corrupt, no ``lf`` array, an unreadable header, a
        newer format version, or arrays of the wrong shape; the message names the file.
    """
    p = Path(path)
    if not p.is_file():
        raise InputFileNotFoundError(f"light-field file not found: {p}")
    try:
        with np.load(p, allow_pickle=False) as z:
            if "lf" not in z.files:
                raise FormatError(f"{p} holds no 'lf' array (keys: {', '.join(z.files) or 'none'})")
            header = json.loads(str(z["meta"][()])) if "meta" in z.files else {}
            data = z["lf"]
            weight = z["weight"] if "weight" in z.files else None
            arrays = {k: z[k] for k in z.files if k.startswith("meta.")}
    except FormatError:
        raise
    except MemoryError as exc:  # a (possibly damaged) header declaring an array larger than memory
        raise ResourceError(f"cannot read {p}: its arrays do not fit in memory ({exc})") from None
    except _DAMAGED as exc:
        raise FormatError(
            f"cannot read {p} as a gpulf .npz (corrupt or truncated?): {type(exc).__name__}: {exc}"
        ) from None
    if not isinstance(header, dict):
        raise FormatError(f"{p}: the 'meta' header is not a JSON object")
    version = header.get("version", FORMAT_VERSION)
    if header.get("format", _FORMAT) != _FORMAT or not isinstance(version, int):
        raise FormatError(f"{p}: header says format {header.get('format')!r}, version {version!r}")
    if version > FORMAT_VERSION:
        raise FormatError(f"{p} has format version {version}; this gpulf reads up to {FORMAT_VERSION}")
    try:
        geometry = Geometry.from_dict(header["geometry"]) if header.get("geometry") else None
        meta = _decode(header.get("meta", {}), arrays, str(p))
        return LightField(data, weight, geometry, meta)
    except FormatError:
        raise
    except (GpulfError, TypeError) as exc:
        raise FormatError(f"{p}: stored light field is invalid: {exc}") from None


def weight_path(path: str | os.PathLike) -> Path:
    """Where the weight of the ``.npy`` light field ``path`` lives: ``NAME.weight.npy``."""
    p = Path(path)
    return p.with_name(f"{p.stem}.weight.npy")


@contextlib.contextmanager
def atomic_npy(path: str | os.PathLike, shape, dtype=np.float32) -> Iterator[np.memmap]:
    """Create an ``.npy`` file as a writable memory map that appears at ``path`` only on success.

    The map is created (zero-filled) in a temporary file beside ``path`` and allocated on disk
    in full before it is yielded (:func:`gpulf._atomic.atomic_memmap`: a disk too small is an
    :class:`~gpulf.errors.OutputError` here, never a bus error later); when the ``with`` block
    ends without an exception it is flushed and renamed onto ``path``; on an exception the
    temporary file is removed and an existing file at ``path`` is left untouched. The yielded
    map stays valid after the block (it maps the renamed file).

    Parameters
    ----------
    path : path-like
        Destination (conventionally ``.npy``); its folder must exist.
    shape : tuple of int
        Array shape, each entry >= 1.
    dtype : numpy dtype
        Sample type (default float32).

    Examples
    --------
    >>> with atomic_npy("out.npy", (9, 9, 512, 512, 3)) as out:   # doctest: +SKIP
    ...     for t in range(9):
    ...         out[t] = compute_row(t)
    """
    try:
        items = tuple(shape)
    except TypeError:
        raise ParameterTypeError(f"shape must be a tuple of positive integers, got {shape!r}") from None
    shape = _checks.shape("shape", items, len(items))
    try:
        dt = np.dtype(dtype)
    except TypeError:
        raise ParameterTypeError(f"dtype must be a numpy dtype, got {dtype!r}") from None
    if dt.hasobject:
        raise ParameterError(f"dtype must not hold Python objects, got {dt}")
    with atomic_memmap(path, shape, dt) as mm:
        yield mm


def read_npy(path: str | os.PathLike, *, mmap: bool = True) -> LightField:
    """Map (or load) an ``.npy`` light field (Nt, Ns, Nv, Nu[, C]) and its weight file, if any.

    Parameters
    ----------
    path : path-like
    mmap : bool
        Map the file read-only instead of loading it (the default: it may exceed memory).
        A float32 or float64 file stays mapped; other types are converted, hence loaded.
    """
    p = Path(path)
    if not p.is_file():
        raise InputFileNotFoundError(f"light-field file not found: {p}")
    mode = "r" if _checks.boolean("mmap", mmap) else None
    wp = weight_path(p)
    try:
        data = np.load(p, mmap_mode=mode, allow_pickle=False)
        weight = np.load(wp, mmap_mode=mode, allow_pickle=False) if wp.is_file() else None
    except MemoryError as exc:
        raise ResourceError(f"cannot read {p}: it does not fit in memory ({exc}); keep mmap=True") from None
    except _DAMAGED as exc:
        raise FormatError(f"cannot read {p} as an .npy array: {type(exc).__name__}: {exc}") from None
    try:
        return LightField(data, weight, meta={"source": str(p)})
    except GpulfError as exc:
        raise FormatError(f"{p}: not a light field: {exc}") from None
