"""The OpenCL backend: the kernels of ``kernels/*.cl`` through pyopencl (extra ``gpulf[opencl]``).

OpenCL C 1.2, float32 only (devices without fp64 work), 64-bit linear indices. Programs
are built once per context, source and options, and kept in a module-level cache.

Memory on the device: the light field (on a CPU device the host array itself is used,
``USE_HOST_PTR``), the weight map if any, the taps in ``__constant`` chunks sized to the
device's constant buffer, and one chunk of output sums (plus their Kahan corrections when
the taps take more than one chunk). See ``kernels/convolve.cl`` for the parallel structure
and :mod:`gpulf.backends.base` for the accumulation bound.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from typing import Any

import numpy as np

from ..errors import BackendError, ParameterError, ResourceError, missing_extra
from . import kernel_dir
from . import tiles
from .base import GatherJob, KernelBackend, ShiftJob, tap_ranges

__all__ = ["LANES", "OpenCLBackend", "program"]

try:
    import pyopencl as cl
except ImportError:  # the backend reports it when asked for; gpulf works without it
    cl = None

#: (context, source, options) -> (program, {kernel name: kernel}).
_PROGRAMS: dict[tuple[Any, str, tuple[str, ...]], tuple[Any, dict[str, Any]]] = {}
_LOCK = threading.Lock()
#: Bytes of __constant memory per tap: an int4 of offsets and a float weight.
_TAP_BYTES = 20
#: Most taps per __constant chunk (devices with large constant memory, e.g. CPUs).
_MAX_CHUNK_TAPS = 65536
#: Work-group shape (u, v) of the one-column kernel: 128 work-items, a row of 32 along u
#: for coalesced reads.
_GROUP = (32, 4)
#: Work-group shape of the 8-column kernel: small groups keep a CPU's cores evenly loaded.
_GROUP_U8 = (8, 1)
#: Columns per work-item of the gather kernels: 1 (``convolve_views``) or 8
#: (``convolve_views_u8``, explicit float8 vectors).
LANES = (1, 8)


def _require() -> None:
    if cl is None:
        raise missing_extra("pyopencl", "opencl", "the OpenCL backend")


def _source(name: str) -> str:
    """An operation's source with the shared compensated-summation code in front."""
    folder = kernel_dir()
    return (folder / "compensated.cl").read_text() + "\n" + (folder / name).read_text()


def tiled_defines(cfg: tiles.TileConfig, nc: int, *, has_weight: bool, host_weight: bool, half: bool = False,
                  clamp: bool = False) -> dict[str, int]:
    """The compile-time constants of ``kernels/tiled.cl`` for a layout and ``nc`` channels."""
    return {"NC": nc, "HAS_WEIGHT": has_weight, "HOST_WEIGHT": host_weight, "HALF": half, "CLAMP": clamp,
            "TU": cfg.tu, "TV": cfg.tv, "Q": cfg.q, "R": cfg.r, "HU": cfg.hu, "HV": cfg.hv, "RP": cfg.pitch,
            "PS": cfg.plane(nc), "QB": cfg.qb, "VB": cfg.vb, "QL": cfg.ql}


def program(context: Any, filename: str, defines: dict[str, int], extra: tuple[str, ...] = ()) -> tuple[Any, dict[str, Any]]:
    """The built program of ``kernels/<filename>`` for a context, from the cache if built.

    Returns the program and a dict of its kernels by name (created once: retrieving a
    kernel from a program makes a new object each time).
    """
    _require()
    source = _source(filename)
    options = ("-cl-std=CL1.2", *extra, *(f"-D{k}={int(v)}" for k, v in sorted(defines.items())))
    key = (context, source, options)
    with _LOCK:
        if key not in _PROGRAMS:
            try:
                prg = cl.Program(context, source).build(options=list(options))
            except cl.Error as exc:
                raise BackendError(f"building kernels/{filename} failed: {exc}") from None
            _PROGRAMS[key] = (prg, {k.function_name: k for k in prg.all_kernels()})
        return _PROGRAMS[key]


def _round_up(n: int, m: int) -> int:
    return -(-n // m) * m


class OpenCLBackend(KernelBackend):
    """One OpenCL device; the handle is ``(device, context)``."""

    name = "opencl"
    #: On PoCL the 8-column kernel ran 1.16x faster with blocks of 16 taps than with Kahan
    #: per term (bench/results/kernels-cpu-*: 9x9x128x128x3, 2 cores, rows 8); the GPU
    #: default waits for a measurement (bench/gpu.py).
    blocks = (16, 1)
    #: Tile layouts ``(CPU, GPU)``: on an NVIDIA H100 56x16 pixels per work-group, 7x1 per
    #: work-item, 16 quads per plain-float block was the fastest of eight layouts at 40,000
    #: taps (17x17x1024x1024x3): the kernel 15.0 ms, 7.2e12 multiply-adds/s, 21.5 % of the
    #: FP32 peak (bench/results/gpu-tiled4-*-h100).
    tiles = (tiles.TileConfig(), tiles.TileConfig(qb=16))

    @classmethod
    def devices(cls) -> list[tuple[str, Any]]:
        _require()
        try:
            platforms = cl.get_platforms()
        except cl.Error as exc:
            raise BackendError(
                f"no OpenCL platform found ({exc}); on Linux, pip install pocl-binary-distribution "
                "gives a CPU device"
            ) from None
        found = []
        for platform in platforms:
            try:
                devices = platform.get_devices()
            except cl.Error:
                continue
            for device in devices:
                try:
                    context = cl.Context([device])
                except cl.Error:
                    continue
                gpu = bool(device.type & cl.device_type.GPU)
                found.append((not gpu, f"{device.name.strip()} [{platform.name.strip()}]", (device, context)))
        found.sort(key=lambda item: item[0])  # GPUs first, otherwise in platform order
        return [(label, handle) for _, label, handle in found]

    def __init__(self, device: Any, label: str):
        cl_device, context = device
        super().__init__(device, label, gpu=bool(cl_device.type & cl.device_type.GPU))
        self.cl_device, self.context = cl_device, context
        # profiling costs a time stamp per command; the tiled kernels report their time from it
        self.queue = cl.CommandQueue(self.context, properties=cl.command_queue_properties.PROFILING_ENABLE)
        self._cpu = bool(self.cl_device.type & cl.device_type.CPU)
        #: Output columns per work-item of the gather (:data:`LANES`): 8 on a CPU device,
        #: whose OpenCL compiler does not vectorise across work-items (on PoCL 1.7x faster
        #: unweighted, 1.3x weighted: bench/results/kernels-cpu-*), 1 on a GPU (adjacent
        #: work-items, coalesced reads). Both give identical sums.
        self.lanes = 1 if self.gpu else 8

    # --- memory -------------------------------------------------------------------------

    def _input(self, a: np.ndarray | None) -> Any:
        """A read-only device buffer of a host array (the array itself on a CPU device)."""
        mf = cl.mem_flags
        if a is None:
            return cl.Buffer(self.context, mf.READ_ONLY, size=4)  # never read: HAS_WEIGHT=0
        if a.nbytes > self.cl_device.max_mem_alloc_size:
            raise ResourceError(
                f"an array of {a.nbytes} bytes exceeds the largest allocation of OpenCL device "
                f"{self.label} ({self.cl_device.max_mem_alloc_size} bytes)"
            )
        flags = mf.READ_ONLY | (mf.USE_HOST_PTR if self._cpu else mf.COPY_HOST_PTR)
        return cl.Buffer(self.context, flags, hostbuf=a)

    def _output(self, nbytes: int) -> Any:
        if nbytes > self.cl_device.max_mem_alloc_size:
            raise ResourceError(
                f"an output chunk of {nbytes} bytes exceeds the largest allocation of OpenCL device {self.label}"
            )
        return cl.Buffer(self.context, cl.mem_flags.READ_WRITE, size=max(nbytes, 4))

    def _launch(self, kernel: Any, nu: int, nv: int, nviews: int, args: list, group: tuple[int, int] = _GROUP) -> None:
        """Launch over ``nu`` x ``nv`` work-items (rounded up to work-groups) x ``nviews``."""
        limit = min(self.cl_device.max_work_group_size,
                    kernel.get_work_group_info(cl.kernel_work_group_info.WORK_GROUP_SIZE, self.cl_device))
        gu, gv = group
        while gu * gv > limit and gv > 1:
            gv //= 2
        while gu * gv > limit and gu > 1:
            gu //= 2
        gsize = (_round_up(nu, gu), _round_up(nv, gv), nviews)
        try:
            kernel.set_args(*args)
            cl.enqueue_nd_range_kernel(self.queue, kernel, gsize, (gu, gv, 1))
        except cl.Error as exc:
            raise BackendError(f"OpenCL kernel launch on {self.label} failed: {exc}") from None

    def upload(self, x: np.ndarray, w: np.ndarray | None, half: bool = False) -> tuple[Any, Any]:
        if half:
            x, w = (None if a is None else np.ascontiguousarray(a, dtype=np.float16) for a in (x, w))
        return self._input(x), self._input(w)

    # --- operations ---------------------------------------------------------------------

    def gather(self, job: GatherJob) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        nt, ns, nv, nu, nc = job.shape
        rows = self.rows
        if self.lanes not in LANES:
            raise ParameterError(
                f"OpenCL backend: lanes must be one of {LANES} (columns per work-item), got {self.lanes!r}")
        _, kernels = program(self.context, "convolve.cl",
                             {"NC": nc, "HAS_WEIGHT": job.w is not None, "ROWS": rows, "BLOCK": self.block})
        kernel = kernels["convolve_views" if self.lanes == 1 else "convolve_views_u8"]
        group = _GROUP if self.lanes == 1 else _GROUP_U8
        x_buf, w_buf = job.resident or self.upload(job.x, job.w)
        per_chunk = min(_MAX_CHUNK_TAPS, (self.cl_device.max_constant_buffer_size - 1024) // _TAP_BYTES)
        mf = cl.mem_flags
        taps = []
        for a, b in tap_ranges(job.ntaps, per_chunk):
            off = np.ascontiguousarray(job.offsets[a:b])
            wt = np.ascontiguousarray(job.weights[a:b])
            taps.append((cl.Buffer(self.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=off),
                         cl.Buffer(self.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=wt), b - a))
        vmax = max(b - a for a, b in job.chunks)
        nbytes = vmax * nv * nu * (nc + 1) * 4
        sums = self._output(nbytes)
        comp = self._output(nbytes if len(taps) > 1 else 4)
        i32 = np.int32
        for lo, hi in job.chunks:
            for k, (off_buf, wt_buf, n) in enumerate(taps):
                self._launch(kernel, -(-nu // self.lanes), -(-nv // rows), hi - lo, [
                    x_buf, w_buf, off_buf, wt_buf, i32(n), i32(nt), i32(ns), i32(nv), i32(nu), i32(lo),
                    sums, comp, i32(k == 0), i32(k == len(taps) - 1),
                ], group)
            host = np.empty((hi - lo, nv, nu, nc + 1), dtype=np.float32)
            cl.enqueue_copy(self.queue, host, sums)
            yield host[..., :nc], host[..., nc]

    def tiled_limits(self) -> tuple[int, int]:
        return int(self.cl_device.local_mem_size), int(self.cl_device.max_work_group_size)

    def gather_tiled(self, job: GatherJob, tp: tiles.TiledPlan, *, clamp: bool, min_weight: float,
                     return_weight: bool, half: bool) -> Iterator[tuple[np.ndarray, np.ndarray | None]]:
        nt, ns, nv, nu, nc = job.shape
        cfg = tp.config
        defines = tiled_defines(cfg, nc, has_weight=job.w is not None, host_weight=tp.host_weight, half=half,
                                clamp=clamp)
        _, kernels = program(self.context, "tiled.cl", defines, ("-cl-fp32-correctly-rounded-divide-sqrt",))
        kernel = kernels["convolve_tiled"]
        x_buf, w_buf = job.resident or self.upload(job.x, job.w, half=half)
        d = self.plan_copies(tp)
        if "plane_offsets" not in d:  # this kernel's form of the quads, kept with the plan's copies
            d["plane_offsets"] = self.plan_array(tp.pack.plane_offsets(cfg.pitch), "int")
        bufs = [d["groups"], d["rows"], d["starts"], np.int32(len(tp.pack.rows)), d["plane_offsets"], d["weights"]]
        table = d["tables"]
        gu, gv = tiles.launch_grid(nv, nu, cfg)
        for (sets, _, _, slots), (sets_b, boxes_b, toffs_b) in zip(tp.chunks, d["chunks"]):
            z = len(sets)
            out = self._output(z * cfg.vb * nv * nu * nc * 4)
            wout = self._output(z * cfg.vb * nv * nu * 4)
            args = [x_buf, w_buf, *bufs, sets_b, np.int32(nt), np.int32(ns), np.int32(nv), np.int32(nu),
                    table, boxes_b, toffs_b, np.float32(min_weight), out, wout]
            try:
                kernel.set_args(*args)
                event = cl.enqueue_nd_range_kernel(self.queue, kernel, (gu * cfg.threads, gv, z), (cfg.threads, 1, 1))
            except cl.Error as exc:
                raise BackendError(f"OpenCL tiled kernel launch on {self.label} failed: {exc}") from None
            if self.profile:
                event.wait()
                self.kernel_seconds.append((event.profile.end - event.profile.start) * 1e-9)
            host = np.empty((z * cfg.vb, nv, nu, nc), dtype=np.float32)
            cl.enqueue_copy(self.queue, host, out)
            hw = None
            if return_weight:
                hw = np.empty((z * cfg.vb, nv, nu), dtype=np.float32)
                cl.enqueue_copy(self.queue, hw, wout)
            yield tiles.in_view_order(host, hw, slots)

    def plan_array(self, a: np.ndarray, kind: str) -> Any:
        flags = cl.mem_flags.READ_ONLY | cl.mem_flags.COPY_HOST_PTR
        return cl.Buffer(self.context, flags, hostbuf=np.ascontiguousarray(a))

    def shift_sums(self, job: ShiftJob) -> tuple[np.ndarray, np.ndarray]:
        nt, ns, nv, nu, nc = job.x.shape
        _, kernels = program(self.context, "shift_sum.cl", {"NC": nc, "HAS_WEIGHT": job.w is not None})
        mf = cl.mem_flags
        small = [cl.Buffer(self.context, mf.READ_ONLY | mf.COPY_HOST_PTR, hostbuf=np.ascontiguousarray(a))
                 for a in (job.row0, job.rowf, job.col0, job.colf)]
        sums = self._output(nv * nu * (nc + 1) * 4)
        i32 = np.int32
        self._launch(kernels["shift_sum"], nu, nv, 1, [
            self._input(job.x), self._input(job.w), *small, i32(nt), i32(ns), i32(nv), i32(nu),
            i32(job.extrapolate == "nearest"), sums,
        ])
        host = np.empty((nv, nu, nc + 1), dtype=np.float32)
        cl.enqueue_copy(self.queue, host, sums)
        return host[..., :nc], host[..., nc]
