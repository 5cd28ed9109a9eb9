"""The GPUs of this host, and the one a worker process is pinned to.

GPUs are found without importing a GPU library where possible: ``nvidia-smi -L`` lists the
host's NVIDIA GPUs (index as nvidia-smi numbers them, name, UUID); where it cannot run, cupy
counts the CUDA devices (if installed). ``CUDA_VISIBLE_DEVICES``, where set, limits them as
CUDA does: its entries (a GPU index, a UUID or a UUID's prefix) in their order, up to the
first that names no GPU of the list (``-1`` or an empty value hide every GPU). MIG instances
are not counted.

A worker is pinned to one GPU by ``CUDA_VISIBLE_DEVICES`` in its process: the caller's entry
for that GPU where ``CUDA_VISIBLE_DEVICES`` was set (so CUDA reads it as the caller's CUDA
does), else the GPU's UUID (which names it whatever ``CUDA_DEVICE_ORDER`` says). Inside the
worker that GPU is then the only CUDA device, device 0: cupy device 0, warp ``cuda:0``. An
index entry is matched to nvidia-smi's numbering, which is CUDA's own where the GPUs are
alike or ``CUDA_DEVICE_ORDER=PCI_BUS_ID`` is set.
"""

from __future__ import annotations

import functools
import importlib.util
import os
import re
import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import asdict, dataclass

from ..errors import BackendError, ParameterError, ParameterTypeError

__all__ = ["GpuDevice", "GPU_ENGINES", "visible_gpus", "select_gpus", "pinned_gpu", "check_pinned_device"]

#: FFT engines that compute on a GPU (:mod:`gpulf.fftengine`).
GPU_ENGINES = ("cupy", "pyvkfft")
#: ``GPU 0: NVIDIA H100 80GB HBM3 (UUID: GPU-5f3e...)``, one line per GPU of ``nvidia-smi -L``.
_SMI_LINE = re.compile(r"^GPU (\d+): (.+?) \(UUID: (GPU-[0-9A-Za-z-]+)\)\s*$", re.M)
_SMI_TIMEOUT_S = 30


@dataclass(frozen=True)
class GpuDevice:
    """One GPU a worker can be pinned to.

    Attributes
    ----------
    index : int or None
        Its index as ``nvidia-smi`` numbers it (None where unknown).
    name : str or None
        Its name, e.g. ``"NVIDIA H100 80GB HBM3"``.
    uuid : str or None
        ``GPU-...``, where ``nvidia-smi`` gives it.
    pin : str
        The ``CUDA_VISIBLE_DEVICES`` value that shows this GPU alone to a process.
    """

    index: int | None
    name: str | None
    uuid: str | None
    pin: str

    def describe(self) -> str:
        """``GPU 1: NVIDIA H100 80GB HBM3``."""
        where = f"GPU {self.index}" if self.index is not None else f"CUDA_VISIBLE_DEVICES={self.pin}"
        return f"{where}: {self.name}" if self.name else where


def _nvidia_smi() -> tuple[list[tuple[int, str, str]] | None, str]:
    """``(index, name, uuid)`` of every GPU ``nvidia-smi -L`` lists (None where it cannot run),
    and what happened, in words."""
    exe = shutil.which("nvidia-smi")
    if exe is None:
        return None, "nvidia-smi is not on PATH"
    try:
        p = subprocess.run([exe, "-L"], capture_output=True, text=True, timeout=_SMI_TIMEOUT_S)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return None, f"nvidia-smi -L failed ({exc})"
    if p.returncode != 0:
        said = (p.stdout.strip() or p.stderr.strip()).splitlines()
        return None, f"nvidia-smi -L exited with {p.returncode}" + (f" ({said[0]})" if said else "")
    gpus = [(int(m[1]), m[2].strip(), m[3]) for m in _SMI_LINE.finditer(p.stdout)]
    return gpus, f"nvidia-smi -L lists {len(gpus)}"


def _cupy(entries: list[str] | None) -> tuple[list[GpuDevice] | None, str]:
    """The CUDA devices cupy sees (it applies ``CUDA_VISIBLE_DEVICES`` itself)."""
    if importlib.util.find_spec("cupy") is None:
        return None, "cupy is not installed"
    try:
        import cupy

        n = cupy.cuda.runtime.getDeviceCount()
        names = [cupy.cuda.runtime.getDeviceProperties(i)["name"] for i in range(n)]
    except Exception as exc:  # no driver, no device: cupy raises its own CUDA errors
        return None, f"cupy finds no CUDA device ({exc})"
    out = []
    for i, name in enumerate(names):
        pin = entries[i] if entries is not None else str(i)
        out.append(GpuDevice(int(pin) if pin.isdigit() else None,
                             name.decode() if isinstance(name, bytes) else str(name), None, pin))
    return out, f"cupy counts {n}"


def _match(entry: str, host: list[tuple[int, str, str]]) -> tuple[int, str, str] | None:
    if entry.isdigit():
        return next((g for g in host if g[0] == int(entry)), None)
    want = entry.lower() if entry.lower().startswith("gpu-") else f"gpu-{entry.lower()}"
    found = [g for g in host if g[2].lower().startswith(want)]
    return found[0] if len(found) == 1 else None


def _entries(env: str | None) -> list[str] | None:
    return None if env is None else [e.strip() for e in env.split(",")]


@functools.lru_cache(maxsize=16)
def _detect(env: str | None, path: str) -> tuple[tuple[GpuDevice, ...], str]:
    """The GPUs visible under ``CUDA_VISIBLE_DEVICES=env`` (None: unset), and how they were
    found, in words. ``path`` (``$PATH``) is part of the cache key only: it decides which
    nvidia-smi runs."""
    entries = _entries(env)
    host, how = _nvidia_smi()
    if not host:
        found, how_cupy = _cupy(entries)
        how = f"{how}; {how_cupy}"
        if found is not None:
            return tuple(found), how
        host = []
    out: list[GpuDevice] = []
    for entry in entries if entries is not None else [g[2] for g in host]:
        g = _match(entry, host)
        if g is None or any(d.uuid == g[2] for d in out):
            break  # CUDA sees the devices before the first entry that names none
        out.append(GpuDevice(g[0], g[1], g[2], entry))
    cvd = "unset" if env is None else repr(env)
    return tuple(out), f"{how}; CUDA_VISIBLE_DEVICES is {cvd}"


def _detected() -> tuple[tuple[GpuDevice, ...], str]:
    return _detect(os.environ.get("CUDA_VISIBLE_DEVICES"), os.environ.get("PATH", ""))


def visible_gpus() -> tuple[GpuDevice, ...]:
    """The GPUs a process started from here may use, in ``CUDA_VISIBLE_DEVICES`` order (see
    the module docstring for how they are found); () where there is none."""
    return _detected()[0]


def select_gpus(gpus: int | str | Sequence[GpuDevice]) -> tuple[GpuDevice, ...]:
    """The GPUs ``gpus`` asks for: a count N (the first N visible ones), ``"all"`` (every
    visible one) or the devices themselves (e.g. a part of :func:`visible_gpus`).

    Raises
    ------
    ParameterError
        A count below 1, more GPUs than are visible (the message says how many are), an empty
        or repeating device list.
    ParameterTypeError
        Anything else.
    BackendError
        No GPU is visible (the message says how gpulf looked).
    """
    if isinstance(gpus, str) and gpus.strip().lower() == "all":
        count = None
    elif isinstance(gpus, int) and not isinstance(gpus, bool):
        if gpus < 1:
            raise ParameterError(f"gpus must be a count of at least 1 or 'all', got {gpus}")
        count = gpus
    elif isinstance(gpus, Sequence) and not isinstance(gpus, str):
        devices = tuple(gpus)
        if not devices:
            raise ParameterError("gpus is an empty list of devices: give at least one")
        if not all(isinstance(d, GpuDevice) for d in devices):
            raise ParameterTypeError("a gpus list holds gpulf.batch.GpuDevice objects (from gpulf.batch.visible_gpus())")
        if len({d.pin for d in devices}) != len(devices):
            raise ParameterError(f"gpus lists a GPU twice: {', '.join(d.describe() for d in devices)}")
        return devices
    else:
        raise ParameterTypeError(f"gpus must be a count, 'all' or a list of gpulf.batch.GpuDevice, got {gpus!r}")
    visible, how = _detected()
    if not visible:
        raise BackendError(f"no GPU is visible here: gpulf counts GPUs with nvidia-smi -L, else cupy ({how})")
    if count is not None and count > len(visible):
        raise ParameterError(
            f"gpus={count} asks for more GPUs than are visible: {len(visible)} "
            f"({', '.join(d.describe() for d in visible)}; {how})"
        )
    return visible[:count]


def pinned_gpu() -> dict | None:
    """The GPU this process is pinned to, for the batch manifest: ``cuda_visible_devices``
    (its value here), and ``index``, ``name``, ``uuid`` of the one GPU it shows (None where it
    shows none or several, or they are unknown); None where ``CUDA_VISIBLE_DEVICES`` is unset."""
    env = os.environ.get("CUDA_VISIBLE_DEVICES")
    if env is None:
        return None
    found = _detected()[0]
    one = asdict(found[0]) if len(found) == 1 else {}
    return {"cuda_visible_devices": env, **{k: one.get(k) for k in ("index", "name", "uuid")}}


def check_pinned_device(backend: str | None, device: str | int | None) -> None:
    """Refuse a spatial-method device that a pinned worker cannot see: its one GPU is warp
    ``cuda:0``, so ``cuda:N`` with N > 0 (from the spec or ``$GPULF_BACKEND``/``$GPULF_DEVICE``,
    which the workers read) names no device there."""
    backend = backend if backend is not None else os.environ.get("GPULF_BACKEND")
    device = device if device is not None else os.environ.get("GPULF_DEVICE")
    m = re.fullmatch(r"\s*cuda:(\d+)\s*", device.lower()) if isinstance(device, str) else None
    if m and int(m[1]) > 0 and (backend or "").strip().lower() == "warp":
        raise ParameterError(
            f"device {device!r}: each GPU worker sees only its own GPU, as cuda:0; give device 'cuda:0' or none"
        )
