"""FFT engines: one interface over NumPy, SciPy, CuPy (cuFFT) and pyvkfft (VkFFT on OpenCL).

The hybrid and frequency-domain filters need four operations on a 4D block: a zero-padded
real forward transform, a pointwise product with a kernel spectrum, and an inverse transform
of which only a cropped part is kept. :class:`Engine` provides them as :meth:`Engine.rfftn`
and :meth:`Engine.irfftn`; arrays live where the engine computes (host memory for
``numpy``/``scipy``, device memory for ``cupy``/``pyvkfft``), and :meth:`Engine.upload` /
:meth:`Engine.download` move them.

The host and CUDA engines transform *axis by axis* instead of calling ``rfftn``: the forward
pass starts on the unpadded axes (the real transform along ``u`` only touches the input's
rows), and the inverse pass crops each axis right after transforming it, so later axes
transform only the rows that are kept. This is exactly ``irfftn(rfftn(x, s) * K, s)[crop]``
(the transforms along different axes commute) at about half the operations, and the inverse
works in place, so the peak is about two spectra instead of four.

:meth:`Engine.filter` is the whole product, the one operation both the frequency method
(:mod:`gpulf.reference`, the whole light field) and the hybrid's blocks
(:mod:`gpulf.hybrid`) run: a trailing axis of the input (the colour channels) is batched
into the same transforms, single precision stays single, and the stages are marked for
profiling (:mod:`gpulf._stages`).

Optional engines import lazily; asking for one that is not installed raises
:class:`~gpulf.errors.MissingDependencyError` naming the extra.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from . import _checks
from ._stages import stage
from .errors import BackendError, MissingDependencyError, ParameterTypeError, missing_extra

__all__ = ["Engine", "get_engine", "available_engines", "ENGINES"]

#: Engine names, in the order :func:`available_engines` lists them.
ENGINES = ("scipy", "numpy", "cupy", "pyvkfft")

#: Forward: real transform along u first, then v, s, t (the axes that pad most come last,
#: so intermediates stay small). Inverse: t, s first (they crop most), v, then u (real).
_FORWARD_C2C = (2, 1, 0)
_INVERSE_C2C = (0, 1, 2)


def _smooth_len(n: int, primes: Sequence[int], even: bool = False) -> int:
    """Smallest m >= n whose prime factors are all in ``primes`` (and even, if asked)."""
    m = max(int(n), 1)
    while True:
        k = m
        for p in primes:
            while k % p == 0:
                k //= p
        if k == 1 and (not even or m % 2 == 0):
            return m
        m += 1


class Engine:
    """An FFT implementation: the operations the block filters need.

    Attributes
    ----------
    name : str
        ``"numpy"``, ``"scipy"``, ``"cupy"`` or ``"pyvkfft"``; reported by the filters.
    device : str
        Where it computes, in words (``"cpu"``, the GPU's name).
    on_host : bool
        True when arrays live in host memory (then upload/download are no-ops).
    """

    name = "engine"
    device = "cpu"
    on_host = True

    # -- memory movement -------------------------------------------------------------
    def upload(self, a: np.ndarray) -> Any:
        """Host array -> engine array (no copy for host engines)."""
        return a

    def download(self, a: Any) -> np.ndarray:
        """Engine array -> host ndarray."""
        return np.asarray(a)

    #: Host threads the engine's transforms (and its callers' host loops) may use.
    workers = 1

    #: Whether :meth:`rfft2` / :meth:`irfft2` (the exact slice's transforms) are available.
    transforms_2d = True

    @property
    def xp(self):
        """The array module of this engine's arrays (numpy on the host)."""
        return np

    def active(self):
        """A context in which array operations run on this engine's device."""
        return contextlib.nullcontext()

    def zeros(self, shape: Sequence[int], dtype) -> Any:
        """A zero-filled engine array."""
        return np.zeros(shape, dtype)

    def empty(self, shape: Sequence[int], dtype) -> Any:
        """An uninitialised engine array."""
        return np.empty(shape, dtype)

    def memory(self) -> tuple[int, int] | None:
        """``(free, total)`` bytes of device memory, or None for host engines."""
        return None

    def release(self) -> None:
        """Give cached memory (plans, pools) back; called when a filter finishes."""

    def describe(self) -> dict:
        """Name, device and version, for results metadata."""
        return {"engine": self.name, "device": self.device}

    # -- sizes -------------------------------------------------------------------------
    def fast_len(self, n: int, real: bool = False) -> int:
        """Smallest transform length >= ``n`` this engine computes fast."""
        return _smooth_len(n, (2, 3, 5))

    # -- transforms --------------------------------------------------------------------
    def filter(self, a: Any, spectrum: Any, shape: Sequence[int], crop: Sequence[slice]) -> Any:
        """``irfftn(rfftn(a, shape) * spectrum, shape)[crop]`` over the first four axes.

        Parameters
        ----------
        a : host ndarray or engine array, (Lt, Ls, Lv, Lu) or (Lt, Ls, Lv, Lu, C), ``L <= shape``
            A fifth axis (channels) is batched: every channel goes through the same
            transforms and the same spectrum.
        spectrum : engine array, (Ft, Fs, Fv, Fu // 2 + 1), real or complex
            The filter's half spectrum (a kernel's ``rfftn``, or a passband's half).
        shape, crop : the transform size ``F`` and the part of the inverse to keep (4 slices)

        Returns
        -------
        engine array, the cropped shape (and the channels), real
        """
        with stage("forward"):
            X = self.rfftn(a, shape)
        with stage("product"):
            if spectrum.dtype.kind == "f" and X.flags.c_contiguous:  # scales re and im alike: a real product
                X.view(spectrum.dtype).reshape(X.shape[:4] + (-1,))[...] *= spectrum[..., None]
            else:
                X *= spectrum if X.ndim == 4 else spectrum[..., None]
        with stage("inverse"):
            return self.irfftn(X, shape, crop)

    def rfftn(self, a: Any, shape: Sequence[int]) -> Any:
        """Spectrum of a real 4D array zero-padded at the high end to ``shape``.

        Parameters
        ----------
        a : host ndarray or engine array, shape (Lt, Ls, Lv, Lu[, C]), float32 or float64, ``L <= shape``
            Host arrays are uploaded first; a fifth axis is a batch (not transformed).
        shape : 4 ints
            Transform size ``F``.

        Returns
        -------
        engine array, shape (Ft, Fs, Fv, Fu // 2 + 1[, C]), complex
            ``rfftn(a, s=shape)``.
        """
        x = self._rfft(self.upload(a), shape[3], 3)
        for ax in _FORWARD_C2C:
            x = self._fft(x, shape[ax], ax)
        return x

    def irfftn(self, X: Any, shape: Sequence[int], crop: Sequence[slice]) -> Any:
        """The cropped part of ``irfftn(X, s=shape)``; ``X`` is overwritten.

        Parameters
        ----------
        X : engine array, shape (Ft, Fs, Fv, Fu // 2 + 1[, C]), complex
        shape : 4 ints
            Transform size ``F`` (``Fu`` resolves the real axis' length).
        crop : 4 slices
            The part of the inverse to keep, per axis.

        Returns
        -------
        engine array of the cropped shape (and the batch axis), real
        """
        x = X
        for ax in _INVERSE_C2C:
            x = self._ifft(x, ax)
            x = x[(slice(None),) * ax + (crop[ax],)]
        return self._irfft(x, shape[3], 3)[:, :, :, crop[3]]

    def rfft2(self, a: Any, shape: Sequence[int]) -> Any:
        """2D spectra over the last two axes of a real array zero-padded to ``shape``
        (``rfft2(a, s=shape)``), for the exact slice (:mod:`gpulf.slice_fft`)."""
        x = self._rfft(self.upload(a), shape[1], -1)
        return self._fft(x, shape[0], -2)

    def irfft2(self, X: Any, shape: Sequence[int], crop: Sequence[slice]) -> Any:
        """The cropped part of ``irfft2(X, s=shape)`` over the last two axes; ``X`` is
        overwritten."""
        x = self._ifft(X, -2)[..., crop[0], :]
        return self._irfft(x, shape[1], -1)[..., crop[1]]

    # 1D primitives of the axis-by-axis transforms. _fft may and _ifft must reuse the
    # memory of their input, which always belongs to the engine.
    def _rfft(self, a, n: int, axis: int):
        raise NotImplementedError

    def _fft(self, a, n: int, axis: int):
        raise NotImplementedError

    def _ifft(self, a, axis: int):
        raise NotImplementedError

    def _irfft(self, a, n: int, axis: int):
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"<gpulf FFT engine {self.name} on {self.device}>"


class ScipyEngine(Engine):
    """``scipy.fft`` (pocketfft), multithreaded with ``workers``; the default engine.

    Parameters
    ----------
    workers : int, optional
        Threads per transform; default all cores (``os.cpu_count()``).
    """

    name = "scipy"

    def __init__(self, workers: int | None = None):
        import scipy.fft

        self._sfft = scipy.fft
        if workers is None:
            workers = os.cpu_count() or 1
        self.workers = _checks.number("workers", workers, lo=1, integer=True)

    def describe(self) -> dict:
        import scipy

        return {**super().describe(), "version": scipy.__version__, "workers": self.workers}

    def fast_len(self, n: int, real: bool = False) -> int:
        return int(self._sfft.next_fast_len(int(n), real=real))

    # Nothing to prune (no padding, as in the circular filter): pocketfft's own multi-axis
    # forward transform (measured a little faster here). Its multi-axis inverse is not used:
    # it holds a second spectrum (even with overwrite_x) and ran slower than the passes in place.
    def rfftn(self, a, shape):
        if tuple(a.shape[:4]) != tuple(shape):
            return super().rfftn(a, shape)
        return self._sfft.rfftn(a, axes=(0, 1, 2, 3), workers=self.workers)

    # An input already at the transform size: one multi-axis call (measured about 15 %
    # faster here); a smaller one (a kernel's few rows) per axis, the zero rows skipped.
    def rfft2(self, a, shape):
        if tuple(a.shape[-2:]) != tuple(shape):
            return super().rfft2(a, shape)
        return self._sfft.rfft2(a, workers=self.workers)

    def _rfft(self, a, n, axis):
        return self._sfft.rfft(a, n=n, axis=axis, workers=self.workers)

    def _fft(self, a, n, axis):
        return self._sfft.fft(a, n=n, axis=axis, overwrite_x=True, workers=self.workers)

    def _ifft(self, a, axis):
        return self._sfft.ifft(a, axis=axis, overwrite_x=True, workers=self.workers)

    def _irfft(self, a, n, axis):
        return self._sfft.irfft(a, n=n, axis=axis, workers=self.workers)


class NumpyEngine(Engine):
    """``numpy.fft``: single-threaded; single precision and in-place inverses need NumPy 2."""

    name = "numpy"

    def __init__(self):
        self._inplace = int(np.__version__.split(".")[0]) >= 2

    def describe(self) -> dict:
        return {**super().describe(), "version": np.__version__}

    def _rfft(self, a, n, axis):
        return np.fft.rfft(a, n=n, axis=axis)

    def _fft(self, a, n, axis):
        if self._inplace and a.shape[axis] == n:
            return np.fft.fft(a, axis=axis, out=a)
        return np.fft.fft(a, n=n, axis=axis)

    def _ifft(self, a, axis):
        if self._inplace:
            return np.fft.ifft(a, axis=axis, out=a)
        return np.fft.ifft(a, axis=axis)

    def _irfft(self, a, n, axis):
        return np.fft.irfft(a, n=n, axis=axis)


class CupyEngine(Engine):
    """cuFFT through CuPy (``cupyx.scipy.fft``) on a CUDA GPU.

    Arrays are ``cupy.ndarray`` from CuPy's default memory pool; :meth:`release` frees the
    pool's cached blocks and the cuFFT plan cache, so a long-running process gives device
    memory back after each filter call.

    Parameters
    ----------
    device : int
        CUDA device index.
    """

    name = "cupy"
    on_host = False

    def __init__(self, device: int = 0):
        try:
            import cupy
            import cupyx.scipy.fft
        except ImportError:
            raise missing_extra("cupy", "cuda", "the cupy FFT engine") from None
        self._cp = cupy
        self._fft_mod = cupyx.scipy.fft
        self._index = _checks.number("device", device, lo=0, integer=True)
        try:
            self._dev = cupy.cuda.Device(self._index)
            self._dev.use()
            props = cupy.cuda.runtime.getDeviceProperties(self._index)
        except Exception as exc:  # no driver, no device
            raise BackendError(f"the cupy FFT engine found no usable CUDA device {self._index}: {exc}") from None
        name = props["name"]
        self.device = f"cuda:{self._index} ({name.decode() if isinstance(name, bytes) else name})"

    def describe(self) -> dict:
        return {**super().describe(), "version": self._cp.__version__}

    def upload(self, a):
        with self._dev:
            return self._cp.asarray(np.ascontiguousarray(a) if isinstance(a, np.ndarray) else a)

    def download(self, a):
        with self._dev:
            return self._cp.asnumpy(a)

    @property
    def xp(self):
        return self._cp

    def active(self):
        return self._dev

    def zeros(self, shape, dtype):
        with self._dev:
            return self._cp.zeros(shape, dtype)

    def empty(self, shape, dtype):
        with self._dev:
            return self._cp.empty(shape, dtype)

    def memory(self):
        with self._dev:
            free, total = self._cp.cuda.runtime.memGetInfo()
        # blocks cached by CuPy's pool are free for this process too
        pool = self._cp.get_default_memory_pool()
        return int(free + pool.free_bytes()), int(total)

    def release(self):
        with self._dev:
            self._cp.fft.config.get_plan_cache().clear()
            self._cp.get_default_memory_pool().free_all_blocks()

    def fast_len(self, n, real=False):
        # cuFFT's fast radices are 2, 3, 5, 7
        return _smooth_len(n, (2, 3, 5, 7))

    def rfftn(self, a, shape):
        with self._dev:
            return super().rfftn(a, shape)

    def irfftn(self, X, shape, crop):
        with self._dev:
            return super().irfftn(X, shape, crop)

    def rfft2(self, a, shape):
        # one batched 2D cuFFT plan over the leading axes
        with self._dev:
            return self._fft_mod.rfft2(self.upload(a), s=tuple(shape))

    def irfft2(self, X, shape, crop):
        with self._dev:
            return super().irfft2(X, shape, crop)

    def _rfft(self, a, n, axis):
        return self._fft_mod.rfft(a, n=n, axis=axis)

    def _fft(self, a, n, axis):
        return self._fft_mod.fft(a, n=n, axis=axis, overwrite_x=True)

    def _ifft(self, a, axis):
        return self._fft_mod.ifft(a, axis=axis, overwrite_x=True)

    def _irfft(self, a, n, axis):
        return self._fft_mod.irfft(a, n=n, axis=axis)


class VkfftEngine(Engine):
    """VkFFT through pyvkfft on an OpenCL device (pyopencl arrays).

    VkFFT transforms whole arrays (no zero-padding, no pruning), so this engine pads the
    block on the host, uploads it, transforms every axis in full and crops on the host.
    Real axes get an even length (VkFFT's out-of-place C2R infers ``2 (m - 1)``).

    Parameters
    ----------
    platform, device : int
        OpenCL platform and device index (default: the first GPU, else the first device).
    """

    name = "pyvkfft"
    on_host = False
    transforms_2d = False  # whole 4D blocks only (see filter)

    def __init__(self, platform: int | None = None, device: int | None = None):
        try:
            import pyopencl as cl
            import pyopencl.array as cla
            import pyvkfft.fft as vkfft
        except ImportError:
            raise missing_extra("pyvkfft", "vkfft", "the pyvkfft FFT engine") from None
        self._cla, self._vk = cla, vkfft
        try:
            dev = _pick_opencl_device(cl, platform, device)
            self._ctx = cl.Context([dev])
            self._queue = cl.CommandQueue(self._ctx)
        except Exception as exc:
            raise BackendError(f"the pyvkfft FFT engine found no usable OpenCL device: {exc}") from None
        self._dev = dev
        self.device = f"opencl ({dev.name.strip()})"

    def describe(self) -> dict:
        return {**super().describe(), "version": self._vk.vkfft_version()}

    def upload(self, a):
        return self._cla.to_device(self._queue, np.ascontiguousarray(a))

    def download(self, a):
        return a.get(queue=self._queue) if hasattr(a, "get") else np.asarray(a)

    def memory(self):
        total = int(self._dev.global_mem_size)
        return None if total <= 0 else (total, total)  # OpenCL reports no free memory

    def release(self):
        self._vk.clear_vkfftapp_cache()

    def fast_len(self, n, real=False):
        return _smooth_len(n, (2, 3, 5, 7, 11, 13), even=real)

    # A batch (channel) axis goes first on the device: VkFFT's real transforms run along the
    # last axis, batched over the leading ones.
    def rfftn(self, a, shape):
        host = a if isinstance(a, np.ndarray) else self.download(a)
        batch = host.shape[4:]
        padded = np.zeros(batch + tuple(shape), dtype=host.dtype)
        padded[(...,) + tuple(slice(0, m) for m in host.shape[:4])] = np.moveaxis(host, 4, 0) if batch else host
        X = self._vk.rfftn(self.upload(padded), ndim=1)
        for ax in _FORWARD_C2C:
            X = self._vk.fftn(X, X, axes=(ax + len(batch),))
        return X

    def irfftn(self, X, shape, crop):
        batch = X.ndim - 4
        for ax in _INVERSE_C2C:
            X = self._vk.ifftn(X, X, axes=(ax + batch,))
        x = self.download(self._vk.irfftn(X, ndim=1))[(...,) + tuple(crop)]  # cropped on the host
        return np.moveaxis(x, 0, 4) if batch else x

    def filter(self, a, spectrum, shape, crop):
        with stage("forward"):
            X = self.rfftn(a, shape)
        with stage("product"):
            if spectrum.dtype.kind == "f":  # pyopencl multiplies arrays of one kind
                spectrum = spectrum.astype(X.dtype)
            for x in (X,) if X.ndim == 4 else (X[i] for i in range(X.shape[0])):
                x *= spectrum  # pyopencl arrays do not broadcast: one channel at a time
        with stage("inverse"):
            return self.irfftn(X, shape, crop)


def _pick_opencl_device(cl, platform, device):
    platforms = cl.get_platforms()
    if platform is not None:
        platforms = [platforms[platform]]
    devices = [d for p in platforms for d in p.get_devices()]
    if not devices:
        raise BackendError("no OpenCL device")
    if device is not None:
        return devices[device]
    gpus = [d for d in devices if d.type & cl.device_type.GPU]
    return (gpus or devices)[0]


_CLASSES = {"scipy": ScipyEngine, "numpy": NumpyEngine, "cupy": CupyEngine, "pyvkfft": VkfftEngine}


def get_engine(engine: str | Engine | None = None, **options) -> Engine:
    """An :class:`Engine` by name (default ``"scipy"``), or ``engine`` itself if it is one.

    Parameters
    ----------
    engine : {"scipy", "numpy", "cupy", "pyvkfft"} or Engine, optional
    **options
        Passed to the engine: ``workers`` (scipy), ``device`` (cupy), ``platform``/``device``
        (pyvkfft).
    """
    if isinstance(engine, Engine):
        if options:
            raise ParameterTypeError("engine options apply to an engine given by name, not to an Engine instance")
        return engine
    name = _checks.choice("engine", "scipy" if engine is None else engine, ENGINES)
    try:
        return _CLASSES[name](**options)
    except TypeError as exc:
        raise ParameterTypeError(f"engine {name!r}: {exc}") from None


def available_engines() -> list[str]:
    """Names of the engines that can run here (installed, with a device where one is needed)."""
    out = []
    for name in ENGINES:
        try:
            get_engine(name).release()
        except (MissingDependencyError, BackendError):
            continue
        out.append(name)
    return out
