"""The Warp backend: NVIDIA Warp kernels on ``cpu`` and ``cuda:N`` (extra ``gpulf[warp]``).

The kernels mirror ``kernels/convolve.cl`` and ``kernels/shift_sum.cl``: one thread per
few output rows of one column (gather) or per output pixel (shift-sum), all channels and
the weight accumulated together in one Kahan-compensated pass (blocked: plain partial sums
over :attr:`~gpulf.backends.base.Backend.block` taps; the bound of
:mod:`gpulf.backends.base`), float32, FP contraction off. Warp compiles
each kernel once per channel count and row count (one module each, cached by Warp under
``~/.cache/warp``). The taps stay in global memory, read uniformly by every thread of a
block (cached). Warp arrays use 32-bit byte strides, so one view may hold at most 2^31
bytes (checked before any work, :attr:`WarpBackend.max_view_bytes`); the light field as
a whole may be larger.

Importing this module initialises nothing; the first :meth:`WarpBackend.devices` call
initialises Warp, lowering its log level to warnings if it was left at the default, so
that a library call prints nothing on stdout, and dropping the notice Warp's native code
prints on machines without a CUDA driver (:mod:`gpulf._stderr`; other messages pass).
"""

from __future__ import annotations

import contextlib
import functools
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .._stderr import native_stderr_without
from ..errors import BackendError, missing_extra
from . import tiles
from .base import INT32_MAX, GatherJob, KernelBackend, ShiftJob

__all__ = ["WarpBackend"]

try:
    import warp as wp
except ImportError:  # reported when the backend is asked for
    wp = None

_OPTIONS = {"fuse_fp": False, "enable_backward": False}
#: The tiled kernel's plain partial sums are meant to be fused multiply-adds; its Kahan steps
#: add and subtract partial sums (no products), which contraction cannot change.
_TILED_OPTIONS = {"fuse_fp": True, "enable_backward": False, "max_unroll": 64}
#: CPU tiled launches run one logical thread per work-item as cooperative fibers.
_CPU_BLOCKS = threading.Lock()
#: What Warp's native code prints at initialisation on a machine without a GPU, where its CPU
#: device works all the same: dropped (any other output of the initialisation is shown).
_NO_CUDA_NOTICE = r"Warp CUDA warning: Could not find or load the NVIDIA CUDA driver"


def _require() -> None:
    if wp is None:
        raise missing_extra("warp", "warp", "the Warp backend")


@functools.lru_cache(maxsize=None)
def _sums_type(nc: int) -> Any:
    """The vector of one pixel's sums: ``nc`` channels and the weight."""
    return wp.types.vector(length=nc + 1, dtype=wp.float32)


@functools.lru_cache(maxsize=None)
def _gather_kernel(nc: int, rows: int, taps_per_block: int) -> Any:
    """The gather kernel for ``nc`` channels, ``rows`` output rows per thread, and blocked
    accumulation over ``taps_per_block`` taps (1: every term compensated, since a block of
    one tap has the term itself as its exact partial sum)."""
    vec = _sums_type(nc)
    block = wp.types.matrix(shape=(rows, nc + 1), dtype=wp.float32)

    @wp.kernel(enable_backward=False, module="unique", module_options=_OPTIONS)
    def convolve_views(
        x: wp.array4d(dtype=wp.float32),  # (Nt*Ns, Nv, Nu, C)
        wmap: wp.array3d(dtype=wp.float32),  # (Nt*Ns, Nv, Nu); unused unless has_weight
        has_weight: int,
        off: wp.array(dtype=wp.vec4i),  # (K): dt, ds, dv, du
        wt: wp.array(dtype=wp.float32),  # (K)
        nt: int,
        ns: int,
        view0: int,
        out: wp.array3d(dtype=vec),  # (V, Nv, Nu)
    ):
        k, vb, u = wp.tid()
        v0 = vb * wp.static(rows)
        view = view0 + k
        t0 = view // ns
        s0 = view - t0 * ns
        nv = x.shape[1]
        nu = x.shape[2]
        s = block()  # one row of sums per output row
        c = block()
        ntaps = off.shape[0]
        for i0 in range(0, ntaps, wp.static(taps_per_block)):
            p = block()  # the block's plain float32 partial sums
            for i in range(i0, wp.min(i0 + wp.static(taps_per_block), ntaps)):
                d = off[i]
                tt = t0 + d[0]
                ss = s0 + d[1]
                uu = u + d[3]
                # the view and column tests are shared by the thread's rows
                if tt >= 0 and tt < nt and ss >= 0 and ss < ns and uu >= 0 and uu < nu:
                    src = tt * ns + ss
                    w = wt[i]
                    for j in range(wp.static(rows)):
                        vv = v0 + j + d[2]
                        if vv >= 0 and vv < nv:
                            a = w
                            if has_weight != 0:
                                a = w * wmap[src, vv, uu]
                            term = vec()
                            for ch in range(wp.static(nc)):
                                term[ch] = a * x[src, vv, uu, ch]
                            term[wp.static(nc)] = a
                            p[j] = p[j] + term
            for j in range(wp.static(rows)):
                # Kahan: c carries what the last addition lost
                y = p[j] - c[j]
                tot = s[j] + y
                c[j] = (tot - s[j]) - y
                s[j] = tot
        for j in range(wp.static(rows)):
            if v0 + j < nv:
                out[k, v0 + j, u] = s[j]

    return convolve_views


@functools.lru_cache(maxsize=None)
def _tiled_kernel(nc: int, has_weight: bool, host_weight: bool, half: bool, clamp: bool, cfg: tiles.TileConfig) -> Any:
    """The tiled gather (the algorithm of ``kernels/tiled.cl``, :mod:`gpulf.backends.tiles`)
    for one layout. The source tile is staged by ``tile_load`` from a copy of the light
    field with a zero margin above and left of each view (``tile_load`` reads zeros past a
    view's far edges itself); the work-item ``lane`` owns rows ``ty R ..`` and columns
    ``tx Q ..`` of the tile."""
    np_ = nc + (0 if host_weight and not has_weight else 1)
    vb, r_, q_ = cfg.vb, cfg.r, cfg.q
    acc = wp.types.matrix(shape=(vb * r_ * q_, np_), dtype=wp.float32)
    win_t = wp.types.vector(length=q_ + tiles.QUAD - 1, dtype=wp.float32)
    store = wp.float16 if half else wp.float32
    rows_, ntu, tv, tu, qb, ql = cfg.rows, cfg.tu // cfg.q, cfg.tv, cfg.tu, cfg.qb, cfg.ql
    # staged columns, padded so that a warp's first window load hits distinct banks (the
    # tile interleaves the channels: a work-item's columns are q nc floats apart)
    ws = tiles.row_pitch(cfg.tu + cfg.hu, ntu, cfg.q * nc, cfg.r * nc)

    def convolve_tiled(
        x: Any,  # (Nt*Ns, M + Nv, M + Nu, C) of `store`: zero margin M above and left
        wmap: Any,  # (Nt*Ns, M + Nv, M + Nu, 1) of `store`, if has_weight
        margin: int,
        groups: wp.array(dtype=wp.vec4i),
        starts: wp.array2d(dtype=wp.int32),
        quads: wp.array(dtype=wp.int32),
        qw: wp.array(dtype=wp.vec4),
        sets: wp.array(dtype=wp.vec2i),
        nt: int,
        ns: int,
        nv: int,
        nu: int,
        btab: wp.array(dtype=wp.float32),
        bboxes: wp.array(dtype=wp.vec4i),
        boffs: wp.array(dtype=wp.int32),
        min_weight: float,
        out: wp.array4d(dtype=wp.float32),  # (Z vb, Nv, Nu, C)
        wout: wp.array3d(dtype=wp.float32),  # (Z vb, Nv, Nu)
    ):
        bu, bv, z, lane = wp.tid()
        tx = lane % wp.static(ntu)
        ty = lane // wp.static(ntu)
        u_t = bu * wp.static(tu)
        v_t = bv * wp.static(tv)
        first = sets[z]
        s = acc()
        c = acc()
        p = acc()
        in_block = int(0)
        for g in range(groups.shape[0]):
            gi = groups[g]
            tt = first[0] + gi[0]
            ss = first[1] + gi[1]
            if tt >= 0 and tt < nt and ss >= 0 and ss < ns:  # the same for the whole block
                src = tt * ns + ss
                xt = wp.tile_load(x, shape=(1, rows_, ws, nc), offset=(src, margin + v_t + gi[2], margin + u_t + gi[3], 0),
                                  storage="shared")
                if wp.static(has_weight):
                    wt = wp.tile_load(wmap, shape=(1, rows_, ws, 1),
                                      offset=(src, margin + v_t + gi[2], margin + u_t + gi[3], 0), storage="shared")
                # the group's quads (at most ql) staged in shared memory beside its samples:
                # read from there they cost no global-memory latency per quad
                q_0 = starts[g, 0]
                qt = wp.tile_load(quads, shape=(ql,), offset=(q_0,), storage="shared")
                wt4 = wp.tile_load(qw, shape=(ql,), offset=(q_0,), storage="shared")
                for j in range(wp.static(vb)):
                    for qi in range(starts[g, j] - q_0, starts[g, j + 1] - q_0):
                        qo = wp.tile_extract(qt, qi)
                        w = wp.tile_extract(wt4, qi)
                        row0 = ty * wp.static(r_) + (qo >> 16)
                        col0 = tx * wp.static(q_) + (qo & 0xFFFF)
                        for r in range(wp.static(r_)):
                            if wp.static(has_weight):
                                wv = win_t()
                                for k in range(wp.static(q_ + 3)):
                                    wv[k] = float(wp.tile_extract(wt, 0, row0 + r, col0 + k, 0))
                            for ch in range(wp.static(np_)):
                                win = win_t()
                                for k in range(wp.static(q_ + 3)):
                                    if wp.static(ch < nc):
                                        win[k] = float(wp.tile_extract(xt, 0, row0 + r, col0 + k, ch))
                                        if wp.static(has_weight):
                                            win[k] = win[k] * wv[k]
                                    elif wp.static(has_weight):
                                        win[k] = wv[k]
                                    else:  # the indicator: 1 inside the image
                                        vv = v_t + gi[2] + row0 + r
                                        uu = u_t + gi[3] + col0 + k
                                        win[k] = wp.where(vv >= 0 and vv < nv and uu >= 0 and uu < nu, 1.0, 0.0)
                                for q in range(wp.static(q_)):
                                    p[wp.static((j * r_ + r) * q_ + q), ch] = (
                                        p[wp.static((j * r_ + r) * q_ + q), ch] + w[0] * win[q] + w[1] * win[q + 1]
                                        + w[2] * win[q + 2] + w[3] * win[q + 3])
                        in_block += 1
                        if in_block == wp.static(qb):  # uniform: every work-item counts the same quads
                            in_block = 0
                            y = p - c
                            tot = s + y
                            c = (tot - s) - y
                            s = tot
                            p = acc()
        y = p - c
        tot = s + y
        c = (tot - s) - y
        s = tot
        for j in range(wp.static(vb)):
            slot = z * wp.static(vb) + j
            if first[1] + j < ns:
                for r in range(wp.static(r_)):
                    v = v_t + ty * wp.static(r_) + r
                    for q in range(wp.static(q_)):
                        u = u_t + tx * wp.static(q_) + q
                        if v < nv and u < nu:
                            b = float(0.0)
                            if wp.static(np_ > nc):
                                b = s[wp.static((j * r_ + r) * q_ + q), nc]
                            else:
                                box = bboxes[z]
                                a0 = wp.clamp(-v - box[0], 0, box[2])
                                a1 = wp.clamp(nv - v - box[0], 0, box[2])
                                b0 = wp.clamp(-u - box[1], 0, box[3])
                                b1 = wp.clamp(nu - u - box[1], 0, box[3])
                                tw = box[3] + 1
                                o = boffs[z]
                                if a1 > a0 and b1 > b0:
                                    b = (btab[o + a1 * tw + b1] - btab[o + a0 * tw + b1]) - (
                                        btab[o + a1 * tw + b0] - btab[o + a0 * tw + b0])
                            valid = b > min_weight
                            for ch in range(wp.static(nc)):
                                yv = float(0.0)
                                if valid:
                                    yv = s[wp.static((j * r_ + r) * q_ + q), ch] / b
                                if wp.static(clamp):
                                    yv = wp.clamp(yv, 0.0, 1.0)
                                out[slot, v, u, ch] = yv
                            if not valid:
                                b = 0.0
                            if wp.static(clamp):
                                b = wp.clamp(b, 0.0, 1.0)
                            wout[slot, v, u] = b

    # the storage type is a parameter of this factory: give the annotations as objects
    convolve_tiled.__annotations__.update(x=wp.array4d(dtype=store), wmap=wp.array4d(dtype=store))
    return wp.kernel(enable_backward=False, module="unique", module_options=_TILED_OPTIONS)(convolve_tiled)


@functools.lru_cache(maxsize=None)
def _pad_kernel(half: bool) -> Any:
    """Copy views into an array with a zero margin above and left of each view."""
    store = wp.array4d(dtype=wp.float16 if half else wp.float32)

    def pad(src, margin: int, dst):
        i, v, u = wp.tid()
        for ch in range(src.shape[3]):
            dst[i, v + margin, u + margin, ch] = src[i, v, u, ch]

    # annotations as objects: the storage type is a parameter of this factory
    pad.__annotations__ = {"src": store, "margin": int, "dst": store}
    return wp.kernel(enable_backward=False, module="unique", module_options=_OPTIONS)(pad)


@dataclass
class _Resident:
    """A light field on a Warp device: ``x`` (views, Nv, Nu, C) and ``w`` (or a dummy), as
    plain arrays or as views into copies with a zero margin (:attr:`margin`), which the
    tiled kernel stages from."""

    x: Any
    w: Any
    has_w: int
    half: bool
    margin: int = 0
    padded: tuple = field(default=())


if wp is not None:

    @wp.func
    def _edge_fraction(i: int, f: float, n: int) -> float:
        """Nearest extrapolation: the bilinear fraction at sample ``i`` of ``n``, 0 where ``i``
        is clamped to the first or last sample (the interpolation then stays on it)."""
        if i < 0 or i >= n - 1:
            return 0.0
        return f


@functools.lru_cache(maxsize=None)
def _shift_kernel(nc: int) -> Any:
    """The shift-and-sum kernel for ``nc`` channels."""
    vec = _sums_type(nc)

    @wp.kernel(enable_backward=False, module="unique", module_options=_OPTIONS)
    def shift_sum(
        x: wp.array4d(dtype=wp.float32),
        wmap: wp.array3d(dtype=wp.float32),
        has_weight: int,
        row0: wp.array(dtype=wp.int32),
        rowf: wp.array(dtype=wp.float32),
        col0: wp.array(dtype=wp.int32),
        colf: wp.array(dtype=wp.float32),
        nt: int,
        ns: int,
        nearest: int,
        out: wp.array2d(dtype=vec),  # (Nv, Nu)
    ):
        v, u = wp.tid()
        nv = x.shape[1]
        nu = x.shape[2]
        s = vec()
        c = vec()
        for t in range(nt):
            r = v + row0[t]
            fr = rowf[t]
            if nearest != 0:
                fr = _edge_fraction(r, fr, nv)
                r = wp.clamp(r, 0, nv - 1)
            for sv in range(ns):
                q = u + col0[sv]
                fc = colf[sv]
                if nearest != 0:
                    fc = _edge_fraction(q, fc, nu)
                    q = wp.clamp(q, 0, nu - 1)
                src = t * ns + sv
                for a in range(2):
                    rr = r + a
                    br = 1.0 - fr
                    if a == 1:
                        br = fr
                    if rr >= 0 and rr < nv and br != 0.0:
                        for b in range(2):
                            qq = q + b
                            bc = 1.0 - fc
                            if b == 1:
                                bc = fc
                            if qq >= 0 and qq < nu and bc != 0.0:
                                kw = br * bc
                                if has_weight != 0:
                                    kw = kw * wmap[src, rr, qq]
                                term = vec()
                                for ch in range(wp.static(nc)):
                                    term[ch] = kw * x[src, rr, qq, ch]
                                term[wp.static(nc)] = kw
                                y = term - c
                                tot = s + y
                                c = (tot - s) - y
                                s = tot
        out[v, u] = s

    return shift_sum


class WarpBackend(KernelBackend):
    """One Warp device; the handle is its alias (``"cpu"``, ``"cuda:0"``, ...)."""

    name = "warp"
    max_view_bytes = INT32_MAX
    #: On Warp's CPU device blocks of 32 taps ran about 1.3x faster than Kahan per term
    #: (bench/results/kernels-cpu-*: 9x9x128x128x3, 2 cores, rows 2 to 8); the GPU default
    #: waits for a measurement (bench/gpu.py).
    blocks = (32, 1)

    @classmethod
    def devices(cls) -> list[tuple[str, Any]]:
        _require()
        if wp.config.log_level == wp.LOG_INFO:
            wp.config.log_level = wp.LOG_WARNING
        try:
            with native_stderr_without(_NO_CUDA_NOTICE):
                wp.init()
            found = [(f"{d.alias} ({d.name})", d.alias) for d in wp.get_cuda_devices()]
            if wp.is_cpu_available():
                found.append(("cpu", "cpu"))
        except Exception as exc:  # Warp raises plain exceptions when its runtime is broken
            raise BackendError(f"Warp failed to initialise: {exc}") from None
        return found

    def __init__(self, device: Any, label: str):
        super().__init__(device, label, gpu=device != "cpu")

    def _array(self, a: np.ndarray, dtype: Any = None) -> Any:
        """A device array of a host array (the host memory itself on the CPU device)."""
        return wp.array(a, dtype=dtype, device=self.device, copy=self.device != "cpu")

    def upload(self, x: np.ndarray, w: np.ndarray | None, half: bool = False) -> _Resident:
        nt, ns, nv, nu, nc = x.shape
        dtype = wp.float16 if half else wp.float32
        host = np.float16 if half else np.float32
        xa = self._array(np.ascontiguousarray(x.reshape(nt * ns, nv, nu, nc), dtype=host), dtype)
        if w is None:
            return _Resident(xa, wp.zeros((1, 1, 1), dtype=dtype, device=self.device), 0, half)
        return _Resident(xa, self._array(np.ascontiguousarray(w.reshape(nt * ns, nv, nu), dtype=host), dtype), 1, half)

    def _launch(self, kernel: Any, dim: tuple[int, ...], inputs: list, block_dim: int | None = None) -> None:
        try:
            if block_dim is None:
                wp.launch(kernel, dim=dim, inputs=inputs, device=self.device)
            elif self.device == "cpu":  # the block's work-items as cooperative fibers
                with _CPU_BLOCKS:
                    was, wp.config.enable_cpu_blocks = wp.config.enable_cpu_blocks, True
                    try:
                        wp.launch(kernel, dim=dim, inputs=inputs, device=self.device, block_dim=block_dim)
                    finally:
                        wp.config.enable_cpu_blocks = was
            else:
                wp.launch(kernel, dim=dim, inputs=inputs, device=self.device, block_dim=block_dim)
        except Exception as exc:
            raise BackendError(f"Warp kernel launch on {self.label} failed: {exc}") from None

    def gather(self, job: GatherJob) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        nt, ns, nv, nu, nc = job.shape
        rows = self.rows
        kernel, vec = _gather_kernel(nc, rows, self.block), _sums_type(nc)
        res = job.resident or self.upload(job.x, job.w)
        off = self._array(job.offsets, wp.vec4i)
        wt = self._array(job.weights, wp.float32)
        for lo, hi in job.chunks:
            out = wp.empty((hi - lo, nv, nu), dtype=vec, device=self.device)
            self._launch(kernel, (hi - lo, -(-nv // rows), nu), [res.x, res.w, res.has_w, off, wt, nt, ns, lo, out])
            host = out.numpy()
            yield host[..., :nc], host[..., nc]

    #: Shared memory the tiled kernel may stage per block (Warp's default dynamic limit).
    tiled_local_bytes = 48 * 1024
    #: Smallest zero margin given to the tiled kernel's copy of the light field.
    tiled_margin = 32

    def tiled_limits(self) -> tuple[int, int]:
        return self.tiled_local_bytes, 1024

    def tiled_bytes(self, cfg: tiles.TileConfig, nc: int, weighted: bool, host_weight: bool) -> int:
        # the Warp kernel stages interleaved channels at its own pitch, the weight map (if
        # any) as a second tile (an indicator is computed, not staged) and the group's quads
        ws = tiles.row_pitch(cfg.tu + cfg.hu, cfg.tu // cfg.q, cfg.q * nc, cfg.r * nc)
        return 4 * cfg.rows * ws * (nc + (1 if weighted else 0)) + (4 + 4 * tiles.QUAD) * cfg.ql

    def _padded(self, res: _Resident, need: int) -> tuple[Any, Any]:
        """The resident light field (and weight) with a zero margin of at least ``need``
        rows and columns above and left of each view, made once on the device; the plain
        arrays become views into it."""
        if res.padded and res.margin >= need:
            return res.padded
        m = max(need, self.tiled_margin)
        m = -(-m // 16) * 16
        pad = _pad_kernel(res.half)
        dtype = wp.float16 if res.half else wp.float32
        n, nv, nu, nc = res.x.shape
        xp = wp.zeros((n, nv + m, nu + m, nc), dtype=dtype, device=self.device)
        self._launch(pad, (n, nv, nu), [res.x, m, xp])
        if res.has_w:
            w4 = res.padded[1][:, res.margin:, res.margin:, :] if res.padded else res.w.reshape((n, nv, nu, 1))
            wpd = wp.zeros((n, nv + m, nu + m, 1), dtype=dtype, device=self.device)
            self._launch(pad, (n, nv, nu), [w4, m, wpd])
            res.w = wpd[:, m:, m:, 0]
        else:
            wpd = wp.zeros((1, 1, 1, 1), dtype=dtype, device=self.device)
        res.x = xp[:, m:, m:, :]
        res.margin, res.padded = m, (xp, wpd)
        return res.padded

    def plan_array(self, a: np.ndarray, kind: str) -> Any:
        types = {"int": wp.int32, "int2": wp.vec2i, "int4": wp.vec4i, "float": wp.float32, "float4": wp.vec4}
        return self._array(a, types[kind])

    @contextlib.contextmanager
    def _timed(self) -> Iterator[None]:
        """Time the launches inside on the device while :attr:`profile` is on (CUDA events;
        on the CPU device the launch is synchronous)."""
        if not self.profile:
            yield
            return
        if self.device == "cpu":
            t0 = time.perf_counter()
            yield
            self.kernel_seconds.append(time.perf_counter() - t0)
            return
        start, end = (wp.Event(self.device, enable_timing=True) for _ in range(2))
        wp.record_event(start)
        yield
        wp.record_event(end)
        self.kernel_seconds.append(wp.get_event_elapsed_time(start, end) * 1e-3)

    def gather_tiled(self, job: GatherJob, plan: tiles.TiledPlan, *, clamp: bool, min_weight: float,
                     return_weight: bool, half: bool) -> Iterator[tuple[np.ndarray, np.ndarray | None]]:
        nt, ns, nv, nu, nc = job.shape
        cfg = plan.config
        res = job.resident or self.upload(job.x, job.w, half=half)
        p = plan.pack
        need = max(0, -int(p.groups[:, 2].min()), -int(p.groups[:, 3].min()))
        xp, wpd = self._padded(res, need)
        kernel = _tiled_kernel(nc, job.w is not None, plan.host_weight, half, clamp, cfg)
        d = self.plan_copies(plan)
        small, table = [d["groups"], d["starts"], d["quads"], d["weights"]], d["tables"]
        gu, gv = tiles.launch_grid(nv, nu, cfg)
        for (sets, _, _, slots), chunk_arrays in zip(plan.chunks, d["chunks"]):
            zc = len(sets)
            out = wp.empty((zc * cfg.vb, nv, nu, nc), dtype=wp.float32, device=self.device)
            wout = wp.empty((zc * cfg.vb, nv, nu), dtype=wp.float32, device=self.device)
            sets_a, boxes_a, toffs_a = chunk_arrays
            with self._timed():
                self._launch(kernel, (gu, gv, zc, cfg.threads), [
                    xp, wpd, res.margin, *small, sets_a, nt, ns, nv, nu, table, boxes_a, toffs_a,
                    float(min_weight), out, wout,
                ], block_dim=cfg.threads)
            host = out.numpy()
            hw = wout.numpy() if return_weight else None
            yield tiles.in_view_order(host, hw, slots)

    def shift_sums(self, job: ShiftJob) -> tuple[np.ndarray, np.ndarray]:
        nt, ns, nv, nu, nc = job.x.shape
        kernel, vec = _shift_kernel(nc), _sums_type(nc)
        res = self.upload(job.x, job.w)
        small = [self._array(a, t) for a, t in ((job.row0, wp.int32), (job.rowf, wp.float32),
                                                (job.col0, wp.int32), (job.colf, wp.float32))]
        out = wp.empty((nv, nu), dtype=vec, device=self.device)
        self._launch(kernel, (nv, nu), [res.x, res.w, res.has_w, *small, nt, ns, int(job.extrapolate == "nearest"), out])
        host = out.numpy()
        return host[..., :nc], host[..., nc]
