"""The backend interface, and the planning every backend shares.

A backend does one thing: it evaluates planned sums on its device. Everything else lives
here, once: checking the arguments, preparing the input (non-finite samples get weight 0,
:func:`gpulf.reference.prepare`), dropping taps that can never land in bounds, chunking the
output views, the index-range checks, and dividing the sums (the normalised convolution of
docs/design.md, :func:`normalise`).

Gather sums
-----------
For an output view ``(t0, s0)`` and pixel ``(v, u)``, with ``p_i = (t0 + dt_i, s0 + ds_i,
v + dv_i, u + du_i)`` over the in-bounds taps only (zero padding),

    A_c = sum_i w_i W[p_i] x[p_i, c],     B = sum_i w_i W[p_i],     out_c = A_c / B,

and ``out = 0`` (invalid, weight 0) where ``B <= min_weight``.

Accumulation and its error bound
--------------------------------
The kernels (OpenCL, Warp) accumulate ``A_c`` and ``B`` in float32 with Kahan compensated
summation, one running sum and one correction per channel, carried unchanged between tap
chunks (so chunking never changes a bit). Let ``u = 2**-24`` (float32 unit roundoff), ``n``
the number of in-bounds taps, ``t_i = w_i W[p_i] x[p_i, c]``, ``S_A = sum_i |t_i|`` and
``S_B = sum_i |w_i W[p_i]|``.

- Terms: ``a_i = fl(w_i W)`` and ``fl(a_i x)`` are 2 roundings (1 without a weight map),
  so each term is off by at most ``2u |t_i|`` (``u |w_i W|`` for ``B``'s terms).
- Sum: Kahan's sum of the computed terms equals ``sum t_i' (1 + d_i)`` with
  ``|d_i| <= 2u + O(n u^2)`` (Knuth, TAOCP 2, 4.2.2 ex. 19; Goldberg 1991, Theorem 8).
  For ``n u <= 0.01`` (n <= 167,000 taps) we allow the second-order term 0.1 u.

Hence ``|A^ - A| <= c u S_A`` and ``|B^ - B| <= c u S_B`` with ``c = 4.1``
(:data:`ACCUMULATION_C`).

Blocked accumulation (``BLOCK = b > 1``, :attr:`Backend.block`) sums each run of ``b``
taps in plain float32 (OpenCL: fused multiply-adds; Warp: multiply, then add) and adds the
block's partial to the running sum with Kahan compensation. A term then meets at most
``b`` roundings in its block's chain, ``u`` from its product and ``u`` from
``a_i = fl(w_i W)``, and the Kahan sum of the partials adds ``2u`` as above:
``c = b + 4.1`` (:func:`accumulation_c`). It trades a bound about ``b`` times looser, still
independent of ``n``, for about one instruction per term instead of four.

After the one (correctly rounded) division,

    |out^ - out| <= (1 + u) c u (S_A + |out| S_B) / |B^| + u |out|,

independent of ``n`` to first order (:func:`accumulation_bound`). Naive float32
accumulation only guarantees ``(n - 1) u`` in place of ``c u``, 10,000 times more at
``n = 40,000``, and a filter with taps of both signs has partial sums large enough to
reach it: in ``tests/test_backends.py`` (40,000 taps, positive then negative) naive
float32 breaks this bound 11-fold while the kernels stay below 1 % of it. The NumPy
backend sums in float64 and rounds once, well inside it.
"""

from __future__ import annotations

import weakref
from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .. import _checks, reference
from ..errors import ParameterError, ParameterTypeError
from ..fir import Taps
from ..lightfield import LightField
from ..progress import progress
from . import tiles
from .bound import ACCUMULATION_C, accumulation_bound, accumulation_c

__all__ = [
    "Backend",
    "KernelBackend",
    "GatherJob",
    "ShiftJob",
    "plan_gather",
    "prepare_gather_input",
    "prepare_input",
    "plan_taps",
    "plan_shift",
    "execute_gather",
    "normalise",
    "tap_ranges",
    "accumulation_bound",
    "accumulation_c",
    "kernel_c",
    "ACCUMULATION_C",
    "INT32_MAX",
]

INT32_MAX = 2**31 - 1
#: Output rows each work-item of the gather kernels computes (OpenCL ``ROWS``, Warp
#: ``rows``): the rows share each tap's load, view and column tests and address, at the
#: cost of registers. On 2 PoCL cores 8 rows ran 2x faster than 2 (Warp CPU: 1.6x;
#: bench/results/kernels-cpu-*). The GPU value is a starting point that no recorded
#: benchmark has checked yet: bench/gpu.py sweeps it.
ROWS_CPU, ROWS_GPU = 8, 4
#: Taps summed in plain float32 before each compensated addition (see the module docstring),
#: per device kind; a backend may override it (:attr:`Backend.blocks`).
BLOCK_CPU, BLOCK_GPU = 1, 1
#: Work per launch of a chunk of views (pixels x taps x (channels + 1)): on a CPU device about
#: a second, so that progress moves; on a GPU (~600 G tap-pixels/s on an H100) enough views
#: to fill it (one 256 x 256 view per launch ran at a third of the speed).
_WORK_PER_CHUNK, _WORK_PER_CHUNK_GPU = 2**31, 2**37
#: Largest output chunk, bytes: the device holds one chunk of sums (and their corrections).
_CHUNK_BYTES = 2**30


# --- jobs -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class GatherJob:
    """A planned gather convolution: everything a backend needs, already checked.

    Attributes
    ----------
    x : ndarray, shape (Nt, Ns, Nv, Nu, C), C-contiguous, float32 (or float64)
        Samples, non-finite ones set to 0.
    w : ndarray, shape (Nt, Ns, Nv, Nu), C-contiguous, same dtype, or None
        Sample weights (None: all 1).
    offsets : ndarray, shape (K, 4), int32
        ``(dt, ds, dv, du)`` of the taps that can land in bounds, in the taps' sorted order.
    weights : ndarray, shape (K,), float32
    chunks : list of (int, int)
        Ranges ``[lo, hi)`` of linear output view indices ``t0 * Ns + s0``; the backend
        yields one result per chunk, in this order.
    """

    x: np.ndarray
    w: np.ndarray | None
    offsets: np.ndarray
    weights: np.ndarray
    chunks: tuple[tuple[int, int], ...]
    #: Device copies of ``x`` and ``w`` from :meth:`Backend.upload`, reused instead of a new
    #: upload (a :class:`gpulf.ops.Renderer` keeps them between renders); None: upload now.
    resident: Any = None
    #: Samples and weights on the device as IEEE half (``"half"``: half the bytes moved, a
    #: relative rounding of 2^-11 per sample) or float32 (``"single"``).
    storage: str = "single"

    @property
    def shape(self) -> tuple[int, int, int, int, int]:
        return tuple(self.x.shape)

    @property
    def ntaps(self) -> int:
        return int(self.weights.shape[0])


@dataclass(frozen=True)
class ShiftJob:
    """A planned shift-and-sum refocus.

    Attributes
    ----------
    x, w : as in :class:`GatherJob`
    slope : (float, float)
        ``(m_v, m_u)``, pixels per camera step.
    extrapolate : {"none", "nearest"}
    row0, col0 : ndarray (Nt,), (Ns,), int32
        Floor of each view's shift in v (by t) and u (by s), clipped to ``[-(N+1), N+1]``
        (beyond that every sample is out of range anyway, so the kernels' ``int``
        arithmetic cannot overflow).
    rowf, colf : ndarray (Nt,), (Ns,), float32
        The fractions ``shift - floor(shift)``, computed in float64.
    min_weight, clamp : as in :func:`gpulf.reference.shift_sum`
    """

    x: np.ndarray
    w: np.ndarray | None
    slope: tuple[float, float]
    extrapolate: str
    row0: np.ndarray
    rowf: np.ndarray
    col0: np.ndarray
    colf: np.ndarray
    min_weight: float
    clamp: bool


# --- the interface --------------------------------------------------------------------------


class Backend(ABC):
    """One compute device of one backend.

    Subclasses set :attr:`name`, list their devices with :meth:`devices`, and evaluate
    planned jobs; they never validate or normalise (this module does).

    Parameters
    ----------
    device : object
        One of the handles :meth:`devices` returned.
    label : str
        Its display name.
    """

    #: Backend name: "numpy", "opencl", "warp".
    name: ClassVar[str]
    #: Sample dtypes the backend computes in.
    dtypes: ClassVar[tuple[type, ...]] = (np.float32,)
    #: Largest byte stride between views the backend can address, or None for no limit.
    max_view_bytes: ClassVar[int | None] = None
    #: Default taps per accumulation block ``(CPU device, GPU device)``.
    blocks: ClassVar[tuple[int, int]] = (BLOCK_CPU, BLOCK_GPU)

    def __init__(self, device: Any, label: str, gpu: bool = False):
        self.device = device
        self.label = label
        #: A GPU: more work per launch, fewer rows per work-item.
        self.gpu = gpu
        #: Tuning of the gather kernels (the benchmarks vary them): output rows per
        #: work-item (:data:`ROWS_CPU`, :data:`ROWS_GPU`) and taps per plain-float block of
        #: the blocked accumulation (:attr:`blocks`; 1: Kahan per term).
        self.rows = ROWS_GPU if gpu else ROWS_CPU
        self.block = self.blocks[1] if gpu else self.blocks[0]

    def __repr__(self) -> str:
        return f"<gpulf backend {self.name} on {self.label}>"

    @classmethod
    @abstractmethod
    def devices(cls) -> list[tuple[str, Any]]:
        """``(display name, handle)`` of every usable device, preferred first.

        Raises :class:`~gpulf.errors.MissingDependencyError` when the backend's Python
        package is not installed.
        """

    def upload(self, x: np.ndarray, w: np.ndarray | None, half: bool = False) -> Any:
        """Device copies of prepared samples and weights, for :attr:`GatherJob.resident`
        (as IEEE half with ``half``, :attr:`GatherJob.storage`).

        The default (host backends) keeps nothing: the arrays are the device memory.
        """
        return None

    @abstractmethod
    def gather(self, job: GatherJob) -> Iterator[tuple[np.ndarray, np.ndarray]]:
        """Raw sums per chunk of views: yields ``(A, B)`` for each ``job.chunks`` entry,
        ``A`` of shape ``(V, Nv, Nu, C)`` and ``B`` of shape ``(V, Nv, Nu)`` (V views in the
        chunk). Device memory is set up once, before the first chunk."""

    @abstractmethod
    def shift_sum(self, job: ShiftJob) -> tuple[np.ndarray, np.ndarray]:
        """Shift-and-sum refocus exactly as :func:`gpulf.reference.shift_sum` returns it
        with ``return_weight=True``: ``(image (Nv, Nu, C), summed weight (Nv, Nu))``."""


class KernelBackend(Backend):
    """A backend that runs compiled kernels returning raw sums (OpenCL, Warp).

    Implements :meth:`shift_sum` by :meth:`shift_sums` and the shared normalisation. Its
    gathers run either the gather kernels (:meth:`gather`: raw sums, normalised on the host)
    or the tiled kernels (:meth:`gather_tiled`, :mod:`gpulf.backends.tiles`: finished
    pixels), by :attr:`tiled`.
    """

    #: Default tile layouts ``(CPU device, GPU device)``. On an NVIDIA H100 40x16 pixels per
    #: work-group, 5x1 per work-item, was Warp's fastest layout (of four) at 40,000 taps of
    #: 17x17x1024x1024x3: the kernel at 1.8e12 multiply-adds/s (at 2,000 taps 24x32, 3x2
    #: was 4 % faster; bench/results/gpu-tiled4-warp-partial-h100); OpenCL has its own.
    tiles: ClassVar[tuple[tiles.TileConfig, tiles.TileConfig]] = (tiles.TileConfig(),
                                                                  tiles.TileConfig(tu=40, q=5, r=1))

    def __init__(self, device: Any, label: str, gpu: bool = False):
        super().__init__(device, label, gpu)
        #: Gathers by the tiled kernels (True on GPUs) or by the gather kernels.
        self.tiled = gpu
        #: The tiled kernels' layout (:class:`~gpulf.backends.tiles.TileConfig`).
        self.tile = self.tiles[1] if gpu else self.tiles[0]
        #: While True, each tiled kernel launch waits for its end and appends its device time
        #: in seconds to :attr:`kernel_seconds` (benchmarks: the kernel apart from the host's
        #: share of a render).
        self.profile = False
        self.kernel_seconds: list[float] = []
        #: Device copies of the arrays of each tiled plan used (:meth:`plan_copies`).
        self._plan_copies: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

    @abstractmethod
    def plan_array(self, a: np.ndarray, kind: str) -> Any:
        """A read-only device copy of one array of a tiled plan; ``kind`` names its element
        type: ``"int"``, ``"int2"``, ``"int4"``, ``"float"`` or ``"float4"``."""

    def plan_copies(self, plan: tiles.TiledPlan) -> dict:
        """Device copies of a tiled plan's arrays (:meth:`plan_array`), made at the plan's
        first use on this backend and kept while the plan lives (:func:`tiles.plan` returns
        the same plan for the same taps): ``groups``, ``rows``, ``starts``, ``quads``,
        ``weights``, ``tables``, and ``chunks``: per chunk ``(sets, boxes, table offsets)``."""
        if plan not in self._plan_copies:
            p, c = plan.pack, self.plan_array
            self._plan_copies[plan] = {
                "groups": c(p.groups, "int4"), "rows": c(p.rows, "int"), "starts": c(p.starts, "int"),
                "quads": c(p.quads, "int"), "weights": c(p.weights, "float4"), "tables": c(plan.tables, "float"),
                "chunks": [(c(sets, "int2"), c(boxes, "int4"), c(toffs, "int"))
                           for sets, boxes, toffs, _ in plan.chunks],
            }
        return self._plan_copies[plan]

    @abstractmethod
    def tiled_limits(self) -> tuple[int, int]:
        """``(local memory bytes, most work-items)`` of one work-group on the device."""

    def tiled_bytes(self, cfg: tiles.TileConfig, nc: int, weighted: bool, host_weight: bool) -> int:
        """Local memory one work-group of the tiled kernel stages: ``nc`` channel planes and
        a weight plane unless the weight comes from prefix tables (``kernels/tiled.cl``)."""
        return cfg.local_bytes(nc + (0 if host_weight and not weighted else 1), nc)

    @abstractmethod
    def gather_tiled(self, job: GatherJob, plan: tiles.TiledPlan, *, clamp: bool, min_weight: float,
                     return_weight: bool, half: bool) -> Iterator[tuple[np.ndarray, np.ndarray | None]]:
        """Finished (normalised) pixels per chunk by the tiled kernel: yields ``(out (V,
        Nv, Nu, C), weight (V, Nv, Nu) or None)`` for each ``job.chunks`` entry."""

    @abstractmethod
    def shift_sums(self, job: ShiftJob) -> tuple[np.ndarray, np.ndarray]:
        """Raw shift-and-sum sums: ``A (Nv, Nu, C)``, ``B (Nv, Nu)``."""

    def shift_sum(self, job: ShiftJob) -> tuple[np.ndarray, np.ndarray]:
        acc, wacc = self.shift_sums(job)
        out, _ = normalise(acc, wacc, job.clamp, job.min_weight)
        return out, wacc


# --- shared planning ------------------------------------------------------------------------


def _unpack(lf: Any, weight: Any) -> tuple[Any, Any]:
    """A :class:`LightField` brings its own weight (an explicit ``weight`` wins)."""
    if isinstance(lf, LightField):
        return lf.data, (lf.weight if weight is None else weight)
    return lf, weight


def _dtype(precision: str, backend: Backend) -> type:
    p = _checks.choice("precision", precision, ("single", "double"))
    dtype = np.float32 if p == "single" else np.float64
    if dtype not in backend.dtypes:
        raise ParameterError(
            f"precision={precision!r} is not supported by the {backend.name} backend "
            f"(it computes in {', '.join(np.dtype(d).name for d in backend.dtypes)}); "
            "use precision='single' or backend='numpy'"
        )
    return dtype


def check_index_range(shape: Sequence[int], itemsize: int, backend: Backend, halo: Sequence[int] = (0, 0, 0, 0)) -> None:
    """Refuse a problem the kernels' index arithmetic cannot address, before any work.

    Coordinates (``v + dv`` etc.) are 32-bit ``int`` in every kernel, so each dimension plus
    the largest offset that reaches it must stay below 2^31, and so must the samples of
    one row (a row step); linear indices are 64-bit.
    A backend with a per-view stride limit (Warp: 32-bit byte strides) states it in
    :attr:`Backend.max_view_bytes`.
    """
    nt, ns, nv, nu, nc = shape
    for name, n, h in zip(("Nt", "Ns", "Nv", "Nu"), (nt, ns, nv, nu), halo):
        if 2 * n + h > INT32_MAX:
            raise ParameterError(
                f"light field dimension {name} = {n} with tap offsets up to {h} exceeds the "
                f"kernels' 32-bit coordinate range (2 {name} + offset must be < 2^31)"
            )
    if nt * ns > INT32_MAX:
        raise ParameterError(f"Nt * Ns = {nt * ns} views exceeds 2^31 - 1")
    if nu * (nc + 1) > INT32_MAX:
        raise ParameterError(f"Nu * (C + 1) = {nu * (nc + 1)} samples in one row exceeds 2^31 - 1")
    if backend.max_view_bytes is not None:
        view_bytes = nv * nu * nc * itemsize
        if view_bytes > backend.max_view_bytes:
            raise ParameterError(
                f"one view of the light field is {view_bytes} bytes (Nv * Nu * C * {itemsize}), more "
                f"than the {backend.name} backend can address ({backend.max_view_bytes} bytes); "
                "use backend='opencl' or 'numpy'"
            )


def check_storage(storage: Any, backend: Backend) -> str:
    """``storage`` is "single" or "half"; half needs a kernel backend (its tiled kernels)."""
    st = _checks.choice("storage", storage, ("single", "half"))
    if st == "half" and not isinstance(backend, KernelBackend):
        raise ParameterError(f"storage='half' needs a kernel backend (opencl or warp), not {backend.name!r}")
    return st


def _check_taps(taps: Any) -> Taps:
    if not isinstance(taps, Taps):
        raise ParameterTypeError(
            f"taps must be gpulf.fir.Taps (from gpulf.fir.design or Taps.load), got {type(taps).__name__}"
        )
    if len(taps) > INT32_MAX:
        raise ParameterError(f"taps has {len(taps)} taps, more than the kernels' 2^31 - 1")
    return taps


def view_chunks(lo: int, hi: int, pixels: int, work_per_view: int, *, gpu: bool = False,
                channels: int = 1) -> tuple[tuple[int, int], ...]:
    """Split the linear view range ``[lo, hi)`` into launches of about ``_WORK_PER_CHUNK``
    (``_WORK_PER_CHUNK_GPU`` on a GPU) of work, each with at most ``_CHUNK_BYTES`` of sums."""
    work = _WORK_PER_CHUNK_GPU if gpu else _WORK_PER_CHUNK
    per = min(work // max(1, pixels * work_per_view), _CHUNK_BYTES // (pixels * (channels + 1) * 4))
    per = max(1, min(hi - lo, per))
    return tuple((a, min(a + per, hi)) for a in range(lo, hi, per))


def _check_gather_options(clamp: Any, min_weight: Any, return_weight: Any) -> None:
    _checks.boolean("clamp", clamp)
    _checks.boolean("return_weight", return_weight)
    _checks.number("min_weight", min_weight, lo=0)


def prepare_gather_input(lf: Any, weight: Any, backend: Backend, precision: str = "single"):
    """Check and prepare a light field for gathers on ``backend``: ``(x, w, was_4d)``.

    ``x`` (Nt, Ns, Nv, Nu, C) and ``w`` (or None) are C-contiguous in the backend's dtype,
    non-finite samples set to 0 with weight 0 (:func:`gpulf.reference.prepare`).
    """
    dtype = _dtype(precision, backend)
    x, w, was_4d = prepare_input(lf, weight, dtype)
    check_index_range(x.shape, np.dtype(dtype).itemsize, backend)
    return x, w, was_4d


def prepare_input(lf: Any, weight: Any, dtype: type):
    """A light field (array or :class:`LightField`) and weight, checked and prepared for any
    method: ``(x, w, was_4d)``, C-contiguous in ``dtype``, non-finite samples set to 0 with
    weight 0 (:func:`gpulf.reference.prepare`)."""
    lf, weight = _unpack(lf, weight)
    arr, was_4d = _checks.lightfield(lf)
    nt, ns, nv, nu, _ = arr.shape
    if weight is not None:
        wshape = np.shape(weight)
        if tuple(wshape) != (nt, ns, nv, nu):
            raise ParameterError(f"weight must have shape (Nt, Ns, Nv, Nu) = {(nt, ns, nv, nu)}, got {tuple(wshape)}")
    x, w, _ = reference.prepare(arr, weight, dtype=dtype)
    x = np.ascontiguousarray(x)
    if w is not None:
        w = np.ascontiguousarray(w, dtype=dtype)
    return x, w, was_4d


def plan_taps(
    x: np.ndarray,
    w: np.ndarray | None,
    taps: Any,
    backend: Backend,
    *,
    view: Any = None,
    clamp: bool = True,
    min_weight: float = _checks.MIN_WEIGHT,
    return_weight: bool = False,
    slice_only: bool,
    resident: Any = None,
    storage: str = "single",
) -> GatherJob:
    """Plan a gather over prepared input (:func:`prepare_gather_input`): one view
    (``slice_only``) or all of them.

    For a slice, taps whose ``(t0 + dt, s0 + ds)`` falls off the camera grid are dropped
    here; for the full output the kernels test each tap's view per output view. Either way
    taps with ``|offset| >= N`` in some dimension, which can never land in bounds, are dropped.
    """
    taps = _check_taps(taps)
    _check_gather_options(clamp, min_weight, return_weight)
    storage = check_storage(storage, backend)
    nt, ns, nv, nu, nc = x.shape
    if slice_only:
        if view is None:
            view = ((nt - 1) // 2, (ns - 1) // 2)
        t0, s0 = _checks.view_index("view", view, (nt, ns))
    off = taps.offsets
    keep = (np.abs(off[:, 2]) < nv) & (np.abs(off[:, 3]) < nu)
    if slice_only:
        keep &= (off[:, 0] >= -t0) & (off[:, 0] < nt - t0) & (off[:, 1] >= -s0) & (off[:, 1] < ns - s0)
    else:
        keep &= (np.abs(off[:, 0]) < nt) & (np.abs(off[:, 1]) < ns)
    offsets = np.ascontiguousarray(off[keep])
    weights = np.ascontiguousarray(taps.weights[keep])
    halo = tuple(int(h) for h in np.abs(offsets).max(axis=0)) if len(weights) else (0, 0, 0, 0)
    check_index_range(x.shape, x.dtype.itemsize, backend, halo)
    if slice_only:
        lo = t0 * ns + s0
        chunks = ((lo, lo + 1),)
    else:
        chunks = view_chunks(0, nt * ns, nv * nu, max(1, len(weights)) * (nc + 1), gpu=backend.gpu, channels=nc)
    return GatherJob(x, w, offsets, weights, chunks, resident, storage)


def plan_gather(
    lf: Any,
    taps: Any,
    weight: Any,
    backend: Backend,
    *,
    view: Any = None,
    precision: str = "single",
    clamp: bool = True,
    min_weight: float = _checks.MIN_WEIGHT,
    return_weight: bool = False,
    slice_only: bool,
    storage: str = "single",
) -> tuple[GatherJob, bool]:
    """Check everything and plan a gather (:func:`prepare_gather_input` + :func:`plan_taps`).

    Returns the job and whether the input had no channel axis.
    """
    _check_taps(taps)
    _check_gather_options(clamp, min_weight, return_weight)
    x, w, was_4d = prepare_gather_input(lf, weight, backend, precision)
    job = plan_taps(x, w, taps, backend, view=view, clamp=clamp, min_weight=min_weight,
                    return_weight=return_weight, slice_only=slice_only, storage=storage)
    return job, was_4d


def plan_shift(
    lf: Any,
    slope: Any,
    weight: Any,
    backend: Backend,
    *,
    extrapolate: str = "none",
    min_weight: float = _checks.MIN_WEIGHT,
    clamp: bool = False,
) -> tuple[ShiftJob, bool]:
    """Check everything and plan a shift-and-sum (see :func:`gpulf.reference.shift_sum`)."""
    mv, mu = reference._shift_slope(slope)
    mode = _checks.choice("extrapolate", extrapolate, ("none", "nearest"))
    min_weight = _checks.number("min_weight", min_weight, lo=0)
    clamp = _checks.boolean("clamp", clamp)
    lf, weight = _unpack(lf, weight)
    arr, was_4d = _checks.lightfield(lf)
    check_index_range(arr.shape, 4, backend, (1, 1, 1, 1))
    # a backend that cannot compute in the input's dtype computes in its first (float32)
    x, w, _ = reference.prepare(arr, weight, dtype=None if arr.dtype in backend.dtypes else backend.dtypes[0])
    nt, ns, nv, nu, _ = x.shape

    def split(m: float, n_views: int, n: int) -> tuple[np.ndarray, np.ndarray]:
        shift = m * (np.arange(n_views, dtype=np.float64) - (n_views - 1) / 2.0)
        whole = np.floor(shift)
        frac = (shift - whole).astype(np.float32)
        return np.clip(whole, -(n + 1), n + 1).astype(np.int32), frac

    row0, rowf = split(mv, nt, nv)
    col0, colf = split(mu, ns, nu)
    x = np.ascontiguousarray(x)
    w = None if w is None else np.ascontiguousarray(w)
    return ShiftJob(x, w, (mv, mu), mode, row0, rowf, col0, colf, min_weight, clamp), was_4d


def tap_ranges(ntaps: int, per_chunk: int) -> list[tuple[int, int]]:
    """Split ``ntaps`` taps into consecutive ranges of at most ``per_chunk`` (at least one)."""
    per = max(1, int(per_chunk))
    return [(a, min(a + per, ntaps)) for a in range(0, max(ntaps, 1), per)]


def normalise(acc: np.ndarray, wacc: np.ndarray, clamp: bool, min_weight: float) -> tuple[np.ndarray, np.ndarray]:
    """Divide the sums: ``acc / wacc`` where ``wacc > min_weight``, else 0 (weight 0 too);
    clip both to [0, 1] with ``clamp``. Exactly the reference's normalisation."""
    return reference.normalise(acc, wacc, clamp, min_weight)


def execute_gather(
    backend: Backend,
    job: GatherJob,
    *,
    clamp: bool,
    min_weight: float,
    return_weight: bool,
    desc: str = "",
) -> tuple[np.ndarray, np.ndarray | None]:
    """Run a planned gather on a backend, normalise, and assemble the output.

    Returns ``out (V, Nv, Nu, C)`` and, with ``return_weight``, ``weight (V, Nv, Nu)``, for
    the ``V`` views the chunks cover, in the input's dtype. Shows progress over chunks when
    there is more than one.
    """
    nt, ns, nv, nu, nc = job.shape
    lo, hi = job.chunks[0][0], job.chunks[-1][1]
    if job.ntaps == 0:  # no tap lands anywhere: every sample is invalid
        return (np.zeros((hi - lo, nv, nu, nc), dtype=job.x.dtype),
                np.zeros((hi - lo, nv, nu), dtype=job.x.dtype) if return_weight else None)
    if uses_tiled(backend, job):
        tp = tiled_plan(backend, job)
        results = backend.gather_tiled(job, tp, clamp=clamp, min_weight=min_weight, return_weight=return_weight,
                                       half=job.storage == "half")
    else:
        results = (normalise(acc, wacc, clamp, min_weight) for acc, wacc in backend.gather(job))
    if len(job.chunks) == 1:  # one chunk (a slice): its arrays are the output, copied only if
        o, wo = next(iter(results))  # strided (a weight read out of the raw sums) or of another dtype
        return (np.ascontiguousarray(o, dtype=job.x.dtype),
                None if wo is None else np.ascontiguousarray(wo, dtype=job.x.dtype))
    results = progress(results, total=len(job.chunks), desc=desc or "views", unit="chunk")
    out = np.zeros((hi - lo, nv, nu, nc), dtype=job.x.dtype)
    wout = np.zeros((hi - lo, nv, nu), dtype=job.x.dtype) if return_weight else None
    for (a, b), (o, wo) in zip(job.chunks, results):
        out[a - lo : b - lo] = o
        if wout is not None:
            wout[a - lo : b - lo] = wo
    return out, wout


def uses_tiled(backend: Backend, job: GatherJob) -> bool:
    """Whether a gather runs on the tiled kernels (half storage always does)."""
    return isinstance(backend, KernelBackend) and (backend.tiled or job.storage == "half")


def tiled_plan(backend: KernelBackend, job: GatherJob) -> tiles.TiledPlan:
    """The tiled layout of a gather job: the backend's tile, one view per work-group for a
    slice, prefix-table weights when there is no weight map and one view per work-group.

    A layout whose staging buffer does not fit the device's local memory for this job (a
    weight map stages one more plane) is shrunk, halo first, then tile rows
    (:func:`gpulf.backends.tiles.fitting`); the layout in use is the plan's ``config``.
    """
    nt, ns, nv, nu, nc = job.shape
    cfg = backend.tile
    if job.chunks[-1][1] - job.chunks[0][0] == 1 and cfg.vb != 1:
        cfg = cfg.with_(vb=1)
    host_weight = job.w is None and cfg.vb == 1
    local, threads = backend.tiled_limits()
    cfg = tiles.fitting(cfg, lambda c: backend.tiled_bytes(c, nc, job.w is not None, host_weight) <= local)
    if cfg.threads > threads:
        raise ParameterError(f"tile layout {cfg} needs {cfg.threads} work-items per work-group; "
                             f"{backend.label} allows {threads}")
    return tiles.plan(job.offsets, job.weights, job.chunks, (nt, ns), cfg, host_weight)


def kernel_c(backend: Backend) -> float:
    """The bound's constant ``c`` for the gathers ``backend`` runs now: the tiled kernels'
    (:func:`gpulf.backends.tiles.accumulation_c` of its tile's quads per block), the gather
    kernels' (:func:`accumulation_c` of its block), or :data:`ACCUMULATION_C` for the NumPy
    backend's float64 sums."""
    if isinstance(backend, KernelBackend):
        return tiles.accumulation_c(backend.tile.qb) if backend.tiled else accumulation_c(backend.block)
    return ACCUMULATION_C
