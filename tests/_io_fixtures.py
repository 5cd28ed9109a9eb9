"""Test fixtures for gpulf.io: view folders, PFM files, MATLAB v7.3 files, real-data paths."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from gpulf.io.png import encode_png

from ._data import data_folder  # noqa: F401  (re-exported for test_io)


def view_codes(nt: int, ns: int, h: int = 3, w: int = 4) -> np.ndarray:
    """uint16 (nt, ns, h, w): every sample says where it is, so a misplaced view shows."""
    t, s, v, u = np.meshgrid(np.arange(nt), np.arange(ns), np.arange(h), np.arange(w), indexing="ij")
    return (1 + 1000 * t + 100 * s + 10 * v + u).astype(np.uint16)


def write_views(folder: Path, name_of, codes: np.ndarray) -> None:
    """Write ``codes[t, s]`` (uint8/uint16, (H, W[, C])) to ``folder / name_of(t, s)`` as PNG."""
    folder.mkdir(parents=True, exist_ok=True)
    for t in range(codes.shape[0]):
        for s in range(codes.shape[1]):
            (folder / name_of(t, s)).write_bytes(encode_png(codes[t, s]))


def write_pfm(path: Path, img: np.ndarray, little_endian: bool = True) -> None:
    """PFM writer: scale -1 (little-endian) or +1 (big-endian), bottom row first."""
    kind = b"PF" if img.ndim == 3 else b"Pf"
    h, w = img.shape[:2]
    body = np.ascontiguousarray(img[::-1], "<f4" if little_endian else ">f4").tobytes()
    path.write_bytes(kind + b"\n%d %d\n%s\n" % (w, h, b"-1.0" if little_endian else b"1.0") + body)


def write_mat73(path: Path, name: str, arr: np.ndarray, matlab_class: str) -> None:
    """A MATLAB v7.3 MAT file as MATLAB lays it out: a 512-byte user block with the 128-byte
    MAT header (version 0x0200, 'IM'), then HDF5 holding the array with its axes reversed."""
    import h5py

    with h5py.File(path, "w", userblock_size=512) as f:
        ds = f.create_dataset(name, data=np.ascontiguousarray(arr.transpose()))
        ds.attrs["MATLAB_class"] = np.bytes_(matlab_class)
    text = b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Jan  1 00:00:00 2024 HDF5 schema 1.00 ."
    header = text.ljust(116, b" ") + b"\x00" * 8 + struct.pack("<H", 0x0200) + b"IM"
    with open(path, "r+b") as f:
        f.write(header)
