"""Build and run an exported renderer from Python: compilers, qemu, an ICD for a pip PoCL.

The tests and ``bench/embedded.py`` drive exports through these; a user can too
(``build(folder)`` is ``make -C folder``). Nothing here is needed by the exported folder.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import BackendError, ParameterError

__all__ = ["CROSS_CC", "EMULATOR", "find", "pocl_library", "pocl_env", "build", "run", "write_raw", "render"]

#: The Debian cross-compiler and user-mode emulator for 64-bit Arm.
CROSS_CC, EMULATOR = "aarch64-linux-gnu-gcc", "qemu-aarch64"
#: Strict flags the tests build with (the issue's).
STRICT = "-std=c99 -O2 -Wall -Wextra -Werror"


def find(tool: str) -> str | None:
    """The path of an executable on ``$PATH``, or None."""
    return shutil.which(tool)


def pocl_library() -> Path | None:
    """The PoCL library of the pip package ``pocl-binary-distribution`` (it lives in
    pyopencl's wheel folder ``.libs``, or in the package's own), or None."""
    folders = []
    for name in ("pyopencl", "pocl_binary_distribution"):
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.submodule_search_locations:
            folders += [Path(p) for p in spec.submodule_search_locations]
    for folder in folders:
        for lib in sorted(folder.glob(".libs/libpocl*.so*")) + sorted(folder.glob("**/libpocl*.so*")):
            if lib.is_file():
                return lib
    return None


def pocl_env(folder: str | os.PathLike) -> dict[str, str]:
    """Environment for a C host program (linked with the system ICD loader, ``-lOpenCL``) to
    see the pip PoCL: ``OCL_ICD_VENDORS`` naming an ``.icd`` file (written into ``folder``)
    that holds the library's absolute path. Raises BackendError without one."""
    lib = pocl_library()
    if lib is None:
        raise BackendError("no pip PoCL library found: pip install pocl-binary-distribution (extra gpulf[opencl])")
    icd = Path(folder) / "pocl.icd"
    icd.write_text(f"{lib.resolve()}\n")
    return {**os.environ, "OCL_ICD_VENDORS": str(icd.resolve())}


def build(folder: str | os.PathLike, *, cc: str = "gcc", cflags: str | None = None, ldflags: str = "",
          target: str = "gpulf_render", extra: Sequence[str] = ()) -> Path:
    """``make -C folder clean TARGET CC=cc [CFLAGS=...] LDFLAGS=...``; returns the binary.

    ``target`` is ``gpulf_render`` or ``gpulf_cl``. Raises BackendError with the compiler's
    output when the build fails.
    """
    if target not in ("gpulf_render", "gpulf_cl"):
        raise ParameterError(f"target must be gpulf_render or gpulf_cl, got {target!r}")
    cmd = ["make", "-s", "-C", str(folder), "clean", target, f"CC={cc}", f"LDFLAGS={ldflags}", *extra]
    if cflags is not None:
        cmd.append(f"CFLAGS={cflags}")
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise BackendError(f"building {target} with {cc} failed:\n{p.stdout}{p.stderr}")
    return Path(folder) / target


def run(binary: str | os.PathLike, args: Sequence[str], *, emulator: str | None = None,
        env: dict | None = None, timeout: float = 600) -> subprocess.CompletedProcess:
    """Run an exported program (under ``emulator``, e.g. qemu-aarch64, if given)."""
    cmd = ([emulator] if emulator else []) + [str(binary), *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)


def write_raw(path: str | os.PathLike, lf: np.ndarray) -> list[str]:
    """Write ``lf`` (Nt, Ns, Nv, Nu, C) as the renderer's raw input; returns the matching
    ``--shape ... --dtype ...`` arguments."""
    a = np.asarray(lf)
    if a.ndim != 5 or a.dtype not in (np.uint8, np.uint16, np.float32):
        raise ParameterError(f"lf must be 5D uint8, uint16 or float32, got {a.ndim}D {a.dtype}")
    np.ascontiguousarray(a).tofile(path)
    return ["--shape", *map(str, a.shape), "--dtype", a.dtype.name]


def render(binary: str | os.PathLike, lf: np.ndarray, view: tuple[int, int], *, emulator: str | None = None,
           env: dict | None = None, args: Sequence[str] = ()) -> tuple[np.ndarray, str]:
    """Render ``view`` of ``lf`` with an exported program through a temporary raw file and
    PFM; returns the image (Nv, Nu, C) float32 and the program's stderr."""
    from ..io.pfm import read_pfm

    with tempfile.TemporaryDirectory(prefix="gpulf-render-") as tmp:
        raw, pfm = Path(tmp) / "in.raw", Path(tmp) / "out.pfm"
        shape = write_raw(raw, lf)
        p = run(binary, [raw, pfm, *shape, "--view", *map(str, view), *args], emulator=emulator, env=env)
        if p.returncode != 0:
            raise BackendError(f"{Path(binary).name} failed ({p.returncode}): {p.stderr.strip()}")
        img = read_pfm(pfm)
    return (img[..., None] if img.ndim == 2 else img), p.stderr
