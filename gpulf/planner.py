"""The memory planner: peak memory and time of each filtering method, and a choice among them.

A pure function of shapes, item sizes, the kernel support, the memory limit, the device
(FFT engine, this machine's measured throughputs) and the output kind: it imports no
filtering method and runs none. :func:`gpulf.plan` (in :mod:`gpulf.filtering`, the entry)
measures the throughputs and the kernel support and asks :func:`plan`; :func:`gpulf.filter`
runs what it chose. The methods (one vocabulary, :data:`METHODS`, used by the API, the CLI,
the plan and the batch manifest):

- ``frequency``: :func:`gpulf.reference.filter_fft` with ``linear=True`` (the whole light
  field zero-padded to ``S = N + K - 1`` rounded up to fast lengths, one spectrum per
  channel);
- ``hybrid``: :func:`gpulf.hybrid.filter` at the fastest block that fits (overlap-save over
  (v, u) blocks);
- ``spatial``: the gather kernels on sparse taps, :func:`gpulf.render_slice` for one output
  view, :func:`gpulf.convolve` for the whole light field;
- ``circular``: :func:`gpulf.reference.filter_fft` with ``H`` designed at the light field's
  size, the MATLAB toolbox's ``LFFilt4DFFT`` (wraps around at the borders: a different
  filter, so ``auto`` never picks it).

The first three compute the same filter (the linear convolution with the passband's kernel
of support ``K``); :func:`plan` recommends the fastest of them whose peak fits
``memory_limit``, and :meth:`Plan.choose` refuses, with the numbers, a request that nothing
fits, before any heavy work: a job is never left for the operating system to kill.

Memory is counted from the arrays each method allocates (formulas in each estimator's
docstring), beyond the input the caller already holds; a memory-mapped input costs only the
pages a method keeps resident, a memory-mapped output only a slab of its pages. Time is
counted in floating-point operations of the transforms (5 n log2 n per complex FFT of
length n, half that for real ones) and the tap sums (one multiply-add per tap, output
sample and channel, the weight's included), plus the bytes that the elementwise passes
move, turned into seconds by this machine's measured :class:`Rates`.
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from . import _checks, overlap
from .errors import ParameterError, ParameterTypeError, ResourceError
from .fftengine import Engine, get_engine

__all__ = [
    "plan", "Plan", "Estimate", "Rates", "METHODS", "OUTPUTS", "method_name", "parse_bytes", "format_bytes",
    "available_memory", "limit_bytes", "tap_count", "frequency_footprint", "frequency_seconds",
    "circular_footprint", "circular_seconds", "hybrid_footprint", "hybrid_flops", "hybrid_seconds", "hybrid_batch",
    "box_weight_bytes",
    "spatial_footprint", "spatial_seconds", "best_block", "smallest_block",
]

#: The filtering methods, in the order a plan lists them.
METHODS = ("frequency", "hybrid", "spatial", "circular")
#: What a filter computes: one output view, or the whole light field.
OUTPUTS = ("slice", "full")
#: Spellings of earlier versions, refused with the name to use instead.
_RENAMED = {"spatial-slice": "spatial", "spatial-full": "spatial", "fft": "frequency", "toolbox": "circular"}
#: Share of the available physical memory a call may use by default.
DEFAULT_FRACTION = 0.8
#: Peak bytes per kernel sample of designing the kernel (:func:`gpulf.fir.design_kernel`):
#: ``H`` and its impulse response (``H_BYTES + IMPULSE_BYTES``).
DESIGN_BYTES = 27
#: Peak bytes per sample of designing ``H`` alone (or its half): H itself and the builders'
#: per-slab temporaries (tracemalloc: 4.0 to 4.6).
H_BYTES = 5
#: Peak bytes per kernel sample of its impulse response beside ``H``: the float64 half
#: spectrum, its complex copy for the real inverse, the inverse and its shifted copy
#: (tracemalloc: 20.9).
IMPULSE_BYTES = 22
#: Peak bytes per kernel sample of designing the kernel and turning it into sorted sparse
#: taps (np.nonzero's four int64 index arrays, the offsets, the sort; tracemalloc: 168-188).
TAP_DESIGN_BYTES = 192
#: Bytes per stored tap: 4 int32 offsets and one float32 weight.
TAP_BYTES = 20
#: Allowance for the small arrays a run makes besides the big ones (block lists, masks of
#: reductions, FFT plan caches), bytes.
SMALL_BYTES = 256 * 1024
#: Bytes of a page of a memory map.
PAGE = 4096
#: The largest allocation glibc's malloc may serve from its heap (its mmap threshold rises
#: with the blocks freed, up to 32 MiB on 64-bit systems); the heap keeps freed pages, so
#: intermediates below it stay resident after they are freed.
HEAP_THRESHOLD = 32 * 2**20
#: Elementwise passes of the time model (:class:`Rates`, ``stream``), per sample and channel
#: unless stated, counted from the code and fitted to runs on the development machine
#: (bench/memory.py prints the estimates beside the measured times).
#: frequency: the checks, the uniform weight's spread, the normalisation into a new array,
#: the clamp (the product over the padded spectrum is in the flops)
FREQUENCY_PASSES = 8.0
#: circular: the checks, the normalisation and the clamp, in place
CIRCULAR_PASSES = 5.0
#: per tile sample and channel
HYBRID_PASSES = 8.0
#: an extending angular boundary (:mod:`gpulf.boundary`), per byte of the extension and of
#: the input: each source view prepared and weighted, up to four bilinear terms summed and
#: normalised per extended view (not fitted: an upper count)
BOUNDARY_PASSES = 8.0
#: per input sample and channel (checks, the contiguous float32 copy)
SPATIAL_PASSES = 4.0
#: passes over each array a transform pass allocates (page faults, and the copy into a padded one)
ALLOC_PASSES = 2.0
#: float32 passes per passband sample of a passband's design
DESIGN_PASSES = 16.0
#: complex128 passes per kernel sample and log2 of its size: the impulse response (the real
#: float64 inverse of the half spectrum, on every core)
IMPULSE_PASSES = 1.0
#: 8-byte passes per kernel sample and log2 of its size: the sparse taps (their checks and
#: sorts, by offset and by magnitude)
TAP_DESIGN_PASSES = 30.0

_UNITS = {"": 1, "b": 1, "k": 2**10, "m": 2**20, "g": 2**30, "t": 2**40,
          "kb": 10**3, "mb": 10**6, "gb": 10**9, "tb": 10**12,
          "kib": 2**10, "mib": 2**20, "gib": 2**30, "tib": 2**40}


def method_name(method: Any, *, auto: bool = True) -> str:
    """Check a method name (one of :data:`METHODS`, or ``"auto"``) and return it lower-cased;
    an old spelling is refused with the name that replaced it."""
    if isinstance(method, str) and method.lower() in _RENAMED:
        new = _RENAMED[method.lower()]
        hint = (" (the output kind, one view or the whole light field, is the output/view argument)"
                if new == "spatial" else "")
        raise ParameterError(f"method {method!r} is now called {new!r}{hint}")
    return _checks.choice("method", method, (("auto",) if auto else ()) + METHODS)


# --------------------------------------------------------------------------------------
# bytes
# --------------------------------------------------------------------------------------
def parse_bytes(value: int | float | str, name: str = "memory_limit") -> int:
    """Bytes from a number or a string: ``"2GiB"``, ``"1.5 GB"``, ``"512M"``, ``"1e9"``.

    ``KiB/MiB/GiB/TiB`` and bare ``K/M/G/T`` are powers of 1024; ``KB/MB/GB/TB`` powers of
    1000 (case-insensitive).
    """
    if isinstance(value, str):
        m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*([A-Za-z]*)\s*", value)
        unit = m.group(2).lower() if m else None
        if m is None or unit not in _UNITS:
            raise ParameterError(
                f"{name} must be a number of bytes or a size such as '2GiB', '500MB', '4G'; got {value!r}"
            )
        value = float(m.group(1)) * _UNITS[unit]
    v = _checks.number(name, value, lo=1)
    return int(v)


def format_bytes(n: float) -> str:
    """``1536 -> '1.5 KiB'``."""
    n = float(n)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.0f} B" if unit == "B" else f"{n:.2f} {unit}"
        n /= 1024
    raise AssertionError("unreachable")


def available_memory() -> int | None:
    """Physical memory available to new allocations (``MemAvailable`` of /proc/meminfo; psutil
    where that file does not exist), bytes; None if neither can tell."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        import psutil
    except ImportError:
        return None
    return int(psutil.virtual_memory().available)


def limit_bytes(value: int | float | str | None = None) -> int:
    """The memory limit in bytes: ``value`` parsed, or 80 % of :func:`available_memory`."""
    if value is not None:
        return parse_bytes(value)
    avail = available_memory()
    if avail is None:
        raise ResourceError("cannot tell the available memory on this system; pass memory_limit explicitly")
    return int(DEFAULT_FRACTION * avail)



# --------------------------------------------------------------------------------------
# throughput and operation counts
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Rates:
    """This machine's throughputs, measured by :func:`gpulf.filtering.rates`.

    Attributes
    ----------
    fft : float
        Flop/s of the FFT engine's transforms (a mid-size 4D real transform pair).
    host_fft : float
        Flop/s of ``scipy.fft`` on the host, all cores (the frequency and circular methods).
    stream : float
        Bytes/s that an elementwise NumPy pass moves (read plus write).
    spatial : float
        Multiply-adds/s of the spatial kernels on the chosen backend (tap x output sample x
        channel, the weight channel counted).
    spatial_gpu : bool
        Whether that backend's device is a GPU (it launches bigger chunks of views).
    """

    fft: float
    host_fft: float
    stream: float
    spatial: float
    spatial_gpu: bool = False


def _log2(n: int) -> float:
    return math.log2(n) if n > 1 else 0.0


def _c2c(lines: int, n: int) -> float:
    return 5.0 * lines * n * _log2(n)


def _r2c(lines: int, n: int) -> float:
    """Flops of ``lines`` real transforms of length n: half a complex one."""
    return 2.5 * lines * n * _log2(n)


def _transform_flops(F) -> float:
    """Flops of a full (unpruned) forward plus inverse real 4D transform of size F."""
    fh = F[3] // 2 + 1
    half = math.prod(F[:3]) * fh
    one = _r2c(math.prod(F[:3]), F[3]) + sum(_c2c(half // F[ax], F[ax]) for ax in range(3))
    return 2 * one


def _shape5(shape) -> tuple[int, int, int, int, int]:
    s = tuple(int(x) for x in shape)
    return s if len(s) == 5 else (*s, 1)


def _double(precision: str) -> bool:
    """Whether ``precision`` asks for float64 (validated)."""
    return _checks.choice("precision", precision, ("single", "double")) == "double"


def tap_count(taps: int | float | None, support: Sequence[int]) -> int:
    """Taps the spatial method sums: all of the support (None), a count, or a fraction in (0, 1]."""
    total = math.prod(support)
    if taps is None:
        return total
    if isinstance(taps, (bool, np.bool_)):
        raise ParameterTypeError(f"taps must be None, a count or a fraction, got {taps!r}")
    if isinstance(taps, (int, np.integer)):
        return min(total, _checks.number("taps", taps, lo=1, integer=True))
    f = _checks.number("taps", taps, lo=0, lo_open=True, hi=1)
    return max(1, math.ceil(f * total - 1e-9))


# --------------------------------------------------------------------------------------
# hybrid (gpulf.hybrid) cost model
# --------------------------------------------------------------------------------------
def _forward_flops(nt: int, ns: int, lv: int, F) -> float:
    """Pruned forward transform of an (nt, ns, lv, .) tile: u (real, the tile's rows only),
    then v, s, t, each on the rows the previous axes produced."""
    ft, fs, fv, fu = F
    fh = fu // 2 + 1
    return _r2c(nt * ns * lv, fu) + _c2c(nt * ns * fh, fv) + _c2c(nt * fv * fh, fs) + _c2c(fs * fv * fh, ft)


def _block_flops(nts, kept, lv: int, bv: int, F) -> float:
    """Flops of one channel of one block (tile of ``lv`` rows, ``bv`` output rows): pruned
    forward, product, pruned inverse (t, s, v cropped to the ``kept`` views and rows as they
    go, u real). Affine in lv and bv; the tile's width never enters (it is zero-padded to
    ``Fu``)."""
    nt, ns = nts
    kt, ks = kept
    ft, fs, fv, fu = F
    fh = fu // 2 + 1
    inv = _c2c(fs * fv * fh, ft) + _c2c(kt * fv * fh, fs) + _c2c(kt * ks * fh, fv) + _r2c(kt * ks * bv, fu)
    return _forward_flops(nt, ns, lv, F) + inv + 6.0 * ft * fs * fv * fh


@functools.lru_cache(maxsize=4096)
def _axis_blocks(n: int, b: int, k: int) -> tuple[int, int, int, int]:
    """(blocks, summed tile lengths, interior blocks, longest tile) of one axis; interior
    tiles are ``b + k - 1`` long, unclipped."""
    tiles = [(overlap.tile(b0, b1, n, k), b1 - b0) for b0, b1 in overlap.blocks(n, b)]
    lengths = [e - a for (a, e, _), _ in tiles]
    interior = sum(1 for (a, e, _), m in tiles if e - a == m + k - 1 and m == b)
    return len(tiles), sum(lengths), interior, max(lengths)


def _block_sizes(shape, support, block, eng):
    nt, ns, nv, nu, nc = _shape5(shape)
    bv, bu = min(block[0], nv), min(block[1], nu)
    return (bv, bu), overlap.fft_shape((nt, ns, nv, nu), support, (bv, bu), eng)


def _chain(lengths: Sequence[int], F: Sequence[int], kept: Sequence[int], cb: int, rb: int) -> tuple[int, int]:
    """Peak bytes of the engine's forward and inverse passes (:mod:`gpulf.fftengine`) for an
    input of ``lengths`` (Lt, Ls, Lv, Lu) at transform size ``F``, keeping ``kept`` (Kt', Ks',
    Kv', Ku') of the inverse, per channel: the forward's real pass makes a new spectrum, each
    padded pass a bigger one beside its input (a pass that pads nothing runs in place); the
    inverse runs in place and crops as it goes, its last (real) pass making the output
    beside the spectrum."""
    lt, ls, lv, _ = lengths
    ft, fs, fv, fu = F
    fh = fu // 2 + 1
    u, v, s_, t = lt * ls * lv * fh, lt * ls * fv * fh, lt * fs * fv * fh, ft * fs * fv * fh
    fwd = max(u, u + v if lv != fv else v, v + s_ if ls != fs else s_, s_ + t if lt != ft else t)
    return cb * fwd, cb * t + rb * kept[0] * kept[1] * kept[2] * fu


def _chain_moved(lengths: Sequence[int], F: Sequence[int], kept: Sequence[int], cb: int, rb: int) -> int:
    """Bytes one channel's product moves besides the transforms' passes (which the flops
    count): each array a pass allocates (the forward's spectrum, each padded pass's bigger
    one, the inverse's output) is faulted in and written, ``ALLOC_PASSES`` times its size,
    and the product reads and writes the spectrum and reads the filter's, three times it."""
    lt, ls, lv, _ = lengths
    ft, fs, fv, fu = F
    fh = fu // 2 + 1
    made = lt * ls * lv * fh + (lt * ls * fv * fh if lv != fv else 0) + (lt * fs * fv * fh if ls != fs else 0) \
        + (ft * fs * fv * fh if lt != ft else 0)
    return int(ALLOC_PASSES * (cb * made + rb * kept[0] * kept[1] * kept[2] * fu) + 3 * cb * ft * fs * fv * fh)


def hybrid_flops(shape: Sequence[int], support: Sequence[int], block: Sequence[int],
                 engine: Engine | str | None = None, *, normalize: bool = True, view: bool = False,
                 weighted: bool = False) -> float:
    """Flops of :func:`gpulf.hybrid.filter`: every block (edge tiles are shorter), every
    channel, the weight too if one is given (a uniform weight's filtered value needs no
    transform), and the kernel's forward transform. ``view``: one output view is kept (the
    inverse is pruned to it)."""
    eng = get_engine(engine)
    nt, ns, nv, nu, nc = _shape5(shape)
    kv, ku = support[2], support[3]
    (bv, bu), F = _block_sizes(shape, support, block, eng)
    nbv, lsum, _, _ = _axis_blocks(nv, bv, kv)
    nbu, _, _, _ = _axis_blocks(nu, bu, ku)
    kept = (1, 1) if view else (nt, ns)
    # _block_flops is affine in (lv, bv): sum over the grid of blocks in closed form
    const = _block_flops((nt, ns), kept, 0, 0, F)
    slope_l = _block_flops((nt, ns), kept, 1, 0, F) - const
    slope_b = _block_flops((nt, ns), kept, 0, 1, F) - const
    every = nbv * nbu * const + nbu * (slope_l * lsum + slope_b * nv)
    total = (nc + (1 if normalize and weighted else 0)) * every
    return total + _forward_flops(support[0], support[1], kv, F)  # + the kernel spectrum


@functools.lru_cache(maxsize=4096)
def _box_classes(n: int, k: int, o: int) -> int:
    """Distinct tap ranges of one axis in :class:`gpulf.reference.BoxWeight`'s table."""
    return len({(min(max(p + o - n + 1, 0), k), max(min(max(p + o + 1, 0), k), min(max(p + o - n + 1, 0), k)))
                for p in range(n)})


def box_weight_bytes(shape: Sequence[int], support: Sequence[int], itemsize: int = 4) -> tuple[int, int]:
    """(peak while built, kept) bytes of :class:`gpulf.reference.BoxWeight`: the float64
    summed-area table of the kernel, its float64 table of sums (and a corner's gather), the
    kept table in the compute type."""
    q = math.prod(_box_classes(n, k, k // 2) for n, k in zip(_shape5(shape)[:4], support))
    return 8 * math.prod(k + 1 for k in support) + 16 * q + itemsize * q, itemsize * q


def hybrid_footprint(
    shape: Sequence[int],
    support: Sequence[int],
    block: Sequence[int],
    engine: Engine | str | None = None,
    *,
    precision: str = "single",
    in_itemsize: int = 4,
    weighted: bool = False,
    normalize: bool = True,
    return_weight: bool = False,
    output_in_memory: bool = True,
    weight_in_memory: bool = True,
    input_mapped: bool = False,
    view: bool = False,
    batch: int = 1,
) -> dict[str, Any]:
    """Peak memory of :func:`gpulf.hybrid.filter`, from the arrays it allocates (bytes).

    Parameters
    ----------
    shape : (Nt, Ns, Nv, Nu[, C])
    support, block : kernel support ``K`` and block ``(Bv, Bu)``
    engine : the FFT engine; a GPU engine's spectra count in ``device``, not ``host``
    in_itemsize : bytes per input sample (the tile is read in the input's type)
    weighted : a weight is given (one more tile, its product with the channels, and its
        own transform: a uniform weight's filtered value needs none)
    return_weight : the filtered weight is kept (returned, or part of a LightField result)
    output_in_memory, weight_in_memory : the output (the kept weight) is an in-RAM array
        (counted), not a memmap (one slab of its pages counted)
    input_mapped : the input is a memmap (one view slab of its pages is resident at a time)
    view : one output view is kept (output (Nv, Nu, C), the inverse pruned to that view)
    batch : channels per transform, 1 or C (:func:`hybrid_batch`)

    Returns
    -------
    dict
        ``host`` and ``device`` peak bytes (``device`` is 0 for host engines), ``fft_shape``,
        ``block`` (as used), ``batch`` and ``phases`` (host bytes live in each phase).

    Notes
    -----
    With ``r`` and ``c = 2 r`` the real and complex item sizes, ``b`` the channels per
    transform, ``T = Nt Ns Lv Lu`` tile samples (``L = B + K - 1``, clipped to the image),
    ``Bsz = Nt' Ns' Bv Bu`` kept block samples (``Nt' Ns'`` the kept views: all, or 1),
    ``X = Ft Fs Fv (Fu/2+1)`` spectrum samples and ``R = Nt' Ns' Bv Fu`` (the inverse's real
    output), the phases hold:

    - design: ``44 Kt Ks Kv Ku`` (passband and its float64 inverse DFT), then the kernel
      spectrum's transform and the uniform weight's table (:func:`box_weight_bytes`);
    - base, from then on: the kernel spectrum ``c X``, the weight table, and the outputs if
      in RAM (``r P C``, ``r P``, ``P`` the kept samples) as far as written: their pages
      become resident block by block, so all but one block's while the last block is
      computed;
    - channels: base + the tile ``T C in`` (+ ``T C r`` converted; weighted: + the weight tile
      ``r T`` and the product, ``r T b``) + the block sums (``r Bsz C``; batched: the inverse's
      output ``r R C``) + ``b`` times the passes' peak (:func:`_chain`);
    - weight channel (weighted only): base + the sums + the weight tile + a transform's peak;
    - normalisation: base + the sums + the weight ``r Bsz`` + the result ``r Bsz C`` + its
      clipped weight ``r Bsz`` + two masks ``2 Bsz``;
    - the last write: base with all outputs + the block's result ``r Bsz (C + 1)``;

    plus, for memmaps, one view slab of mapped pages (``Ns L`` rows of the input, or ``Ns Bv``
    rows of an output): pages are dropped after each slab; plus the heap's slack
    (:func:`_heap_slack`).
    """
    eng = get_engine(engine)
    rb = 8 if _double(precision) else 4
    cb = 2 * rb
    nt, ns, nv, nu, nc = _shape5(shape)
    kt, ks, kv, ku = support
    b = nc if batch >= nc else 1
    (bv, bu), F = _block_sizes(shape, support, block, eng)
    ft, fs, fv, fu = F
    fh = fu // 2 + 1
    lv, lu = _axis_blocks(nv, bv, kv)[3], _axis_blocks(nu, bu, ku)[3]
    kept_t, kept_s = (1, 1) if view else (nt, ns)
    T, Bsz = nt * ns * lv * lu, kept_t * kept_s * bv * bu
    X, R = ft * fs * fv * fh, kept_t * kept_s * bv * fu
    P = kept_t * kept_s * nv * nu
    kp = kt * ks * kv * ku
    host_fft = 1 if eng.on_host else 0
    keep_w = return_weight and normalize
    box_peak, box_kept = box_weight_bytes(shape, support, rb) if normalize else (0, 0)

    fwd, inv = _chain((nt, ns, lv, lu), F, (kept_t, kept_s, bv, bu), cb, rb)
    spectra = b * max(fwd, inv)
    kernel_fwd = _chain((kt, ks, kv, ku), F, F, cb, rb)[0]
    base = host_fft * cb * X + box_kept
    # the outputs' pages become resident as blocks are written: all but the last block's
    # while it is computed, all of them once it is written
    outs = (rb * P * nc if output_in_memory else 0) + (rb * P if keep_w and weight_in_memory else 0)
    written = outs - outs * Bsz // P
    # read tile (converted when not already in the compute type), the weight tile
    tile = T * nc * in_itemsize + (T * nc * rb if in_itemsize != rb else 0) + (T * rb if weighted else 0)
    sums = rb * (R if b > 1 else Bsz) * nc
    on_host = host_fft * spectra
    phases = {
        "design": max(DESIGN_BYTES * kp, rb * kp + host_fft * kernel_fwd + box_peak),
        "channels": base + written + tile + (sums if b == 1 else 0) + (T * rb * b if weighted else 0) + on_host,
        "normalise": base + written + sums + rb * Bsz * (nc + 2) + 2 * Bsz,
        "write": base + outs + rb * Bsz * (nc + 1),
    }
    if normalize and weighted:  # the colour tile is freed; the weight is transformed
        phases["weight"] = base + written + sums + T * rb + host_fft * max(fwd, inv)
    # a memmap's pages are dropped after each view slab: one slab is resident at a time
    # (a row of the slab touches its bytes and a page more, or the whole image row)
    slabs = [ns * lv * min(nu * nc * in_itemsize, lu * nc * in_itemsize + PAGE) if input_mapped else 0,
             kept_s * bv * min(nu * nc * rb, bu * nc * rb + PAGE) if not output_in_memory else 0,
             kept_s * bv * min(nu * rb, bu * rb + PAGE) if keep_w and not weight_in_memory else 0]
    host = max(phases.values()) + max(slabs) + SMALL_BYTES + host_fft * _heap_slack(
        [cb * b * nt * ns * lv * fh, cb * b * nt * ns * fv * fh, cb * b * kept_t * kept_s * fv * fh, rb * b * R,
         rb * T])
    device = 0 if eng.on_host else cb * X + rb * T * b + max(spectra, kernel_fwd)
    return {"host": int(host), "device": int(device), "fft_shape": F, "block": (bv, bu), "batch": b, "phases": phases}


def hybrid_batch(shape: Sequence[int], support: Sequence[int], block: Sequence[int], limit: int,
                 engine: Engine | str | None = None, *, device_limit: int | None = None, **kw) -> int:
    """Channels per transform for the hybrid at ``block``: all of them (one batched transform
    per block) when that fits ``limit``, else one at a time. The batch costs no more
    operations, only memory, so it never takes a smaller block (:func:`best_block` sizes the
    block for one channel)."""
    nc = _shape5(shape)[4]
    fp = hybrid_footprint(shape, support, block, engine, batch=nc, **kw)
    fits = fp["host"] <= limit and (device_limit is None or fp["device"] <= device_limit)
    return nc if fits else 1


def _heap_slack(sizes: Sequence[int]) -> int:
    """Freed heap pages still resident: the two largest of a block's transform
    intermediates (the real transform along u, the pass along v, the inverse after the s
    crop, the inverse's real output, a tile) that are small enough for the heap
    (:data:`HEAP_THRESHOLD`); measured on glibc, where a block's run fragments the heap by
    about that much."""
    small = sorted((s for s in sizes if s < HEAP_THRESHOLD), reverse=True)
    return int(sum(small[:2]))


def hybrid_seconds(shape: Sequence[int], support: Sequence[int], block: Sequence[int], rates: Rates,
                   engine: Engine | str | None = None, *, normalize: bool = True, weighted: bool = False,
                   in_itemsize: int = 4, view: bool = False, precision: str = "single") -> float:
    """Time of :func:`gpulf.hybrid.filter`: its flops at ``rates.fft`` plus the bytes it moves
    at ``rates.stream``: per block the tile read and prepared (``HYBRID_PASSES`` passes over
    its samples of all channels), each channel's product (:func:`_chain_moved`), six passes
    over the kept samples (normalisation and write); the kernel's design first."""
    eng = get_engine(engine)
    rb = 8 if _double(precision) else 4
    nt, ns, nv, nu, nc = _shape5(shape)
    (bv, bu), F = _block_sizes(shape, support, block, eng)
    _, lsum_v, _, _ = _axis_blocks(nv, bv, support[2])
    _, lsum_u, _, _ = _axis_blocks(nu, bu, support[3])
    tiles = nt * ns * lsum_v * lsum_u  # tile samples over all blocks
    kept = nv * nu * (1 if view else nt * ns)
    moved = tiles * (nc * (in_itemsize + HYBRID_PASSES * rb) + (2 * rb if weighted else 0)) + kept * (nc + 1) * rb * 6
    nblocks = _axis_blocks(nv, bv, support[2])[0] * _axis_blocks(nu, bu, support[3])[0]
    lv, lu = _axis_blocks(nv, bv, support[2])[3], _axis_blocks(nu, bu, support[3])[3]
    kt, ks = (1, 1) if view else (nt, ns)
    moved += nblocks * (nc + (1 if normalize and weighted else 0)) * _chain_moved((nt, ns, lv, lu), F, (kt, ks, bv),
                                                                                  2 * rb, rb)
    flops = hybrid_flops(shape, support, block, eng, normalize=normalize, view=view, weighted=weighted)
    return design_seconds(support, rates, kernel=True) + flops / rates.fft + moved / rates.stream


def _candidates(n: int, k: int, eng: Engine) -> list[int]:
    """Block lengths ``F - K + 1`` for fast lengths F (no transform wasted), up to the whole axis."""
    out, f = [], eng.fast_len(k)
    while True:
        b = f - k + 1
        if b >= n:
            out.append(n)
            return out
        if b >= 1:
            out.append(b)
        f = eng.fast_len(f + 1)


def best_block(
    shape: Sequence[int],
    support: Sequence[int],
    limit: int,
    engine: Engine | str | None = None,
    *,
    device_limit: int | None = None,
    **kw,
) -> tuple[int, int] | None:
    """The block with the fewest flops among those whose :func:`hybrid_footprint` fits.

    Candidates make ``B + K - 1`` a fast transform length, plus the whole image. The
    overlap-save trade-off: a block spends ``(B + K - 1)^2 / B^2`` of a transform's work per
    output pixel, which falls with B until the ``log F`` of bigger transforms wins; in
    practice memory decides first. Per block count the shortest block is the one to try
    (:func:`_per_count`); the widths that fit are found by bisection. None when no block
    fits.
    """
    eng = get_engine(engine)
    _, _, nv, nu, _ = _shape5(shape)

    def fits(bv: int, bu: int) -> bool:
        fp = hybrid_footprint(shape, support, (bv, bu), eng, **kw)
        return fp["host"] <= limit and (device_limit is None or fp["device"] <= device_limit)

    best, best_cost = None, math.inf
    wide = _per_count(_candidates(nu, support[3], eng), nu)
    for bv in _per_count(_candidates(nv, support[2], eng), nv):
        if not fits(bv, wide[0]):
            break  # taller blocks need more memory still
        # memory grows with the width: the widest that fit by bisection (checked again near
        # the boundary, where fast lengths make small steps back), the operations of each
        lo, hi = 0, len(wide)
        while lo < hi:
            mid = (lo + hi) // 2
            lo, hi = (mid + 1, hi) if fits(bv, wide[mid]) else (lo, mid)
        for i, bu in enumerate(wide[:lo + _NEAR]):
            if i >= lo - _NEAR and not fits(bv, bu):
                continue
            cost = hybrid_flops(shape, support, (bv, bu), eng, normalize=kw.get("normalize", True),
                                view=kw.get("view", False), weighted=kw.get("weighted", False))
            if cost < best_cost:
                best, best_cost = (bv, bu), cost
    return best


#: Block widths on either side of the bisected memory boundary that :func:`best_block`
#: checks one by one.
_NEAR = 4


def _per_count(blocks: list[int], n: int) -> list[int]:
    """The smallest block of each block count ``ceil(n / b)``: for a count, a longer block
    only pads the transform (more memory and operations)."""
    first: dict[int, int] = {}
    for b in blocks:
        first.setdefault(-(-n // b), b)
    return sorted(first.values())


def smallest_block(shape, support, engine=None) -> tuple[int, int]:
    """The smallest candidate block (the least memory the hybrid can run in)."""
    eng = get_engine(engine)
    _, _, nv, nu, _ = _shape5(shape)
    return _candidates(nv, support[2], eng)[0], _candidates(nu, support[3], eng)[0]


# --------------------------------------------------------------------------------------
# frequency and circular (gpulf.reference) cost models
# --------------------------------------------------------------------------------------
def design_seconds(size: Sequence[int], rates: Rates, *, kernel: bool = False) -> float:
    """Time to build a passband of ``size`` samples (``DESIGN_PASSES`` passes of float32 at
    ``rates.stream``) and, with ``kernel``, its float64 impulse response (``IMPULSE_PASSES``
    complex128 passes times ``log2`` of the size)."""
    n = math.prod(size)
    t = DESIGN_PASSES * 4 * n / rates.stream
    if kernel:
        t += IMPULSE_PASSES * 16 * n * _log2(n) / rates.stream
    return t


def frequency_footprint(
    shape: Sequence[int],
    support: Sequence[int],
    *,
    precision: str = "single",
    weighted: bool = False,
    normalize: bool = True,
    input_bytes: int = 0,
    return_weight: bool = True,
) -> dict[str, Any]:
    """Peak memory of ``reference.filter_fft(lf, builder(K), linear=True)`` (bytes).

    The light field is zero-padded to ``S = overlap.linear_size(N, K)`` per axis, all ``C``
    channels in one batched transform pair (:func:`_chain`). With ``r`` and ``c = 2 r`` the
    item sizes, ``N`` samples per channel, ``R = N3 Su`` the inverse's output per channel
    and ``K`` kernel samples, the phases hold:

    - design: ``H`` at ``K`` (``H_BYTES K``), then its impulse response: the float64 half
      spectrum, its complex copy, the inverse and its shifted copy (``IMPULSE_BYTES K``);
    - kernel spectrum: ``H``, the kernel ``r K`` and the kernel's pruned forward pass;
    - base, from then on: ``H``, the kernel and its spectrum ``c S'``;
    - channels: base (+ the weighted input ``r N C``) + the passes' peak, ``C`` times;
    - weight: uniform: the inverse's output ``r R C`` + the table of
      :func:`box_weight_bytes` + the spread weight, twice ``r N`` (the last two spreads);
      weighted: its own transform pair;
    - normalisation: base + ``r R C`` + the weight ``r N`` + the result ``r N C`` + a mask
      ``2 N`` + the clipped weight ``r N``.

    ``input_bytes`` (a memory-mapped input, read whole: its pages stay resident) is added.
    The output (and weight) are in RAM whatever ``out`` is: a memmap target gets a copy.
    """
    rb = 8 if _double(precision) else 4
    cb = 2 * rb
    nt, ns, nv, nu, nc = _shape5(shape)
    n4 = (nt, ns, nv, nu)
    S = overlap.linear_size(n4, support)
    N, kp = math.prod(n4), math.prod(support)
    X = math.prod(S[:3]) * (S[3] // 2 + 1)
    R = nt * ns * nv * S[3]
    fwd, inv = _chain(n4, S, n4, cb, rb)
    base = (4 + rb) * kp + cb * X
    phases = {
        "design": H_BYTES * kp + IMPULSE_BYTES * kp,
        "kernel spectrum": (4 + rb) * kp + _chain(support, S, S, cb, rb)[0],
        "channels": base + (rb * N * nc if weighted else 0) + nc * max(fwd, inv),
    }
    if normalize:
        box_peak, box_kept = box_weight_bytes(shape, support, rb)
        phases["weight"] = base + rb * R * nc + (max(fwd, inv) + rb * N if weighted else box_peak + 2 * rb * N)
        phases["normalise"] = base + rb * R * nc + rb * N * (nc + 2) + 2 * N
    host = max(phases.values()) + input_bytes
    return {"host": int(host), "device": 0, "fft_shape": S, "phases": phases}


def frequency_seconds(shape: Sequence[int], support: Sequence[int], rates: Rates, *, normalize: bool = True,
                      weighted: bool = False, precision: str = "single") -> float:
    """Time of the frequency method: the kernel's design, the pruned transforms of one block
    of the whole light field (:func:`hybrid_flops`) at ``rates.host_fft``, and the bytes
    it moves at ``rates.stream``: its products (:func:`_chain_moved`, the kernel's forward
    pass too) and elementwise passes (``FREQUENCY_PASSES`` per sample and channel)."""
    nt, ns, nv, nu, nc = _shape5(shape)
    rb = 8 if _double(precision) else 4
    n4 = (nt, ns, nv, nu)
    S = overlap.linear_size(n4, support)
    flops = hybrid_flops(shape, support, (nv, nu), "scipy", normalize=normalize, weighted=weighted)
    chans = nc + (1 if normalize and weighted else 0)
    moved = FREQUENCY_PASSES * rb * math.prod(n4) * chans + chans * _chain_moved(n4, S, n4, 2 * rb, rb) \
        + _chain_moved(support, S, (0, 0, 0), 2 * rb, rb)  # + the kernel's forward pass
    return design_seconds(support, rates, kernel=True) + flops / rates.host_fft + moved / rates.stream


def circular_footprint(shape: Sequence[int], *, precision: str = "single", weighted: bool = False,
                       normalize: bool = True, input_bytes: int = 0, return_weight: bool = True,
                       half: bool = True) -> dict[str, Any]:
    """Peak memory of the circular method (bytes): ``reference.filter_half(lf, hh)`` with the
    half spectrum ``hh`` designed directly (``half``; else ``filter_fft(lf, H)``, ``H`` whole).

    With ``N`` samples per channel, ``C`` channels, ``r`` the real item size and
    ``N' = Nt Ns Nv (Nu/2+1)`` half-spectrum samples, all channels in one batched transform
    pair (no padding: every pass in place, the inverse's real output beside the spectrum):

    - design: the half spectrum built, ``H_BYTES N'`` (whole ``H``: ``H_BYTES N``, then the
      symmetric part's half from ``H``: ``4 N + 3 r N'``);
    - base, from then on: the half spectrum ``r N'`` (and ``4 N`` for a whole ``H``);
    - channels: base (+ the weighted input ``r N C``) + ``C`` times the spectrum ``2 r N'``
      and the output ``r N``;
    - weight (weighted only): the same for one channel, beside the output;
    - normalisation, in place on the output ``r N C``: base + a weight's filtered value, its
      clipped copy ``r N`` each and two masks ``N`` (a uniform weight's is one number, spread
      out to ``r N`` only to be returned).

    ``input_bytes`` (a memory-mapped input, read whole) is added.
    """
    rb = 8 if _double(precision) else 4
    nt, ns, nv, nu, nc = _shape5(shape)
    N = nt * ns * nv * nu
    half_n = nt * ns * nv * (nu // 2 + 1)
    fwd, inv = _chain((nt, ns, nv, nu), (nt, ns, nv, nu), (nt, ns, nv, nu), 2 * rb, rb)
    base = rb * half_n + (0 if half else 4 * N)
    phases = {
        "design": H_BYTES * half_n if half else max(H_BYTES * N, 4 * N + 3 * rb * half_n),
        "channels": base + (rb * N * nc if weighted else 0) + nc * max(fwd, inv),
    }
    if normalize:
        if weighted:
            phases["weight"] = base + rb * N * nc + max(fwd, inv)
        # in place on the output; a weight's filtered value, its masks and its clipped copy, or
        # a uniform weight's one number spread out to be returned
        phases["normalise"] = base + rb * N * nc + (2 * rb * N + 2 * N if weighted else rb * N if return_weight else 0)
    host = max(phases.values()) + input_bytes
    return {"host": int(host), "device": 0, "fft_shape": (nt, ns, nv, nu), "phases": phases}


def circular_seconds(shape: Sequence[int], rates: Rates, *, normalize: bool = True, weighted: bool = False,
                     precision: str = "single") -> float:
    """Time of the circular method: the half spectrum's design, a transform pair of all
    channels (and a weight's) at ``rates.host_fft``, their products (:func:`_chain_moved`)
    and ``CIRCULAR_PASSES`` elementwise passes at ``rates.stream``."""
    nt, ns, nv, nu, nc = _shape5(shape)
    rb = 8 if _double(precision) else 4
    n4 = (nt, ns, nv, nu)
    chans = nc + (1 if normalize and weighted else 0)
    half = nt * ns * nv * (nu // 2 + 1)
    flops = chans * (_transform_flops(n4) + 6.0 * half)
    moved = chans * (CIRCULAR_PASSES * rb * math.prod(n4) + _chain_moved(n4, n4, n4, 2 * rb, rb))
    return design_seconds(n4[:3] + (nu // 2 + 1,), rates) + flops / rates.host_fft + moved / rates.stream


# --------------------------------------------------------------------------------------
# spatial (gpulf.ops) cost model
# --------------------------------------------------------------------------------------
#: Taps per kernel launch that the OpenCL minimum constant buffer (64 KiB) holds; past one
#: launch the kernels keep Kahan compensations, a second buffer of sums.
_TAPS_PER_LAUNCH = (64 * 1024 - 1024) // TAP_BYTES
#: Resident memory of the first spatial call in a process beyond its arrays: the OpenCL
#: program build (PoCL's LLVM), measured on this project's CI machine.
BACKEND_BYTES = 40 * 2**20


def spatial_footprint(shape, support, taps: int, *, output: str, views_per_chunk: int, precision: str = "single",
                      normalize: bool = True, return_weight: bool = False, weighted: bool = False,
                      input_bytes: int = 0, streamed_bytes: int | None = None) -> dict[str, Any]:
    """Peak memory of the spatial method (:mod:`gpulf.ops`, OpenCL backend; bytes).

    ``output`` is ``"slice"`` (:func:`gpulf.render_slice`) or ``"full"``
    (:func:`gpulf.convolve`); ``views_per_chunk`` is the output views per kernel launch (the
    backend's chunking, :func:`gpulf.backends.base.view_chunks`, which the entry passes).

    - design: ``192 K`` (``K`` support samples): the kernel and its sorted sparse taps,
      ``20`` bytes per tap kept;
    - checks: the input's finiteness mask, one byte per sample (and per weight sample);
    - run: per chunk of ``V`` views the sums ``4 V Nv Nu (C + 1)`` on the device (host
      memory on a CPU device) and their host copy (and compensations when the taps take more
      than one launch); the output ``O = r P C`` (``P`` output pixels: ``Nv Nu`` for a slice,
      ``N`` for the whole light field) is zero-filled lazily, so its pages count as chunks
      are written. The peak is the larger of a chunk's normalisation
      (``V Nv Nu (1 + r (C + 3))``, with the output written so far and the previous chunk's
      result ``r V Nv Nu (C + 1)`` still held) and the last chunk's copy into the output
      (``O + r V Nv Nu (C + 1)``);
    - plus ``BACKEND_BYTES`` (the OpenCL program build) from the start, and ``input_bytes``
      (the pages of a memory-mapped input the method reads).

    With ``streamed_bytes`` (a memory-mapped input read band by band, :mod:`gpulf.stream`,
    whose ``footprint`` the entry passes) the run holds the taps, the output and those bytes;
    the input is neither checked nor held whole.
    """
    rb = 8 if _double(precision) else 4
    nt, ns, nv, nu, nc = _shape5(shape)
    views = 1 if output == "slice" else nt * ns
    v = max(1, min(int(views_per_chunk), views))
    chunk = v * nv * nu
    sums = 4 * chunk * (nc + 1) * (2 if taps <= _TAPS_PER_LAUNCH else 3)
    out = rb * views * nv * nu * (nc + (1 if return_weight and normalize else 0))
    result = rb * chunk * (nc + 1)
    norm = out * (1 - v / views) + chunk * (1 + rb * (nc + 3)) + (result if views > v else 0)
    kept = TAP_BYTES * taps + BACKEND_BYTES
    phases = {
        "design": TAP_DESIGN_BYTES * math.prod(support),
        "checks": kept + nt * ns * nv * nu * (nc + (1 if weighted else 0)),
        "run": int(kept + sums + max(norm, out + result)),
    }
    if streamed_bytes is not None:
        phases = {"design": phases["design"], "run": int(kept + out + streamed_bytes)}
        return {"host": int(max(phases.values())), "device": 0, "taps": taps, "views_per_chunk": 1, "phases": phases}
    host = max(phases.values()) + input_bytes
    return {"host": int(host), "device": 0, "taps": taps, "views_per_chunk": v, "phases": phases}


def spatial_seconds(shape, support, taps: int, rates: Rates, *, output: str, weighted: bool = False,
                    in_itemsize: int = 4) -> float:
    """Time of the spatial method: the design of its taps (the kernel, then the checks and
    sorts of its ``K`` samples: ``TAP_DESIGN_PASSES`` passes of 8 bytes times ``log2 K``),
    the tap sums at ``rates.spatial`` and the input's checks and preparation
    (``SPATIAL_PASSES`` passes over it) at ``rates.stream``.

    One view (the centre) sums only the taps that land on a camera of the grid: of the whole
    kernel, ``Kt`` views tall, ``u = (Nt / Kt) (Ns / Ks)`` of them (``Kt >= 2 Nt - 1``); the
    largest taps crowd near offset 0, so of a kept fraction ``f`` about ``u ** (f ** 0.25)``
    (fitted to the hyperfan: 0.55 of 5 % of the taps on a 9x9 grid, where ``u = 0.28``). The
    whole light field sums every tap at every view (each is tested against the grid).
    """
    nt, ns, nv, nu, nc = _shape5(shape)
    views = 1 if output == "slice" else nt * ns
    if output == "slice":
        u = min(1.0, nt / support[0]) * min(1.0, ns / support[1])
        in_view = u ** ((taps / math.prod(support)) ** 0.25)
    else:
        in_view = 1.0
    mads = taps * in_view * views * nv * nu * (nc + 1)
    moved = nt * ns * nv * nu * (nc * (in_itemsize + SPATIAL_PASSES * 4) + (8 if weighted else 0))
    kp = math.prod(support)
    design = design_seconds(support, rates, kernel=True) + TAP_DESIGN_PASSES * 8 * kp * _log2(kp) / rates.stream
    return design + mads / rates.spatial + moved / rates.stream


# --------------------------------------------------------------------------------------
# the plan
# --------------------------------------------------------------------------------------
@dataclass
class Estimate:
    """One method's estimate.

    Attributes
    ----------
    method : str
        One of :data:`METHODS`.
    memory : int
        Peak host memory, bytes, beyond the input the caller holds.
    flops : float
        Floating-point operations of the transforms or tap sums.
    seconds : float
        The estimated time at this machine's measured :class:`Rates`.
    fits : bool
        ``memory <= limit`` (and the device memory fits, for GPU engines), and the method
        can compute what was asked (precision, normalisation).
    params : dict
        What the estimate assumed: block, FFT size, taps...
    device_memory : int
        Peak GPU memory, bytes (0 for host engines).
    candidate : bool
        Whether ``auto`` may pick it: False for ``circular`` (a different filter).
    """

    method: str
    memory: int
    flops: float
    seconds: float
    fits: bool
    params: dict = field(default_factory=dict)
    device_memory: int = 0
    candidate: bool = True


@dataclass
class Plan:
    """What :func:`plan` found: every method's estimate and the recommended one."""

    shape: tuple[int, ...]
    support: tuple[int, ...] | None
    output: str
    memory_limit: int
    estimates: list[Estimate]
    recommended: str | None
    engine: str = "scipy"
    output_in_memory: bool = True

    def __getitem__(self, method: str) -> Estimate:
        name = method_name(method, auto=False)
        for e in self.estimates:
            if e.method == name:
                return e
        raise KeyError(method)

    def choose(self, method: str = "auto") -> Estimate:
        """The estimate to run: the recommended one for ``"auto"``. Refuses
        (:class:`~gpulf.errors.ResourceError`, with the table) a method, or any method for
        ``"auto"``, that does not fit, and (:class:`~gpulf.errors.ParameterError`) one that
        cannot compute what was asked."""
        method = method_name(method)
        if method == "auto":
            if self.recommended is None:
                raise ResourceError(
                    f"no method fits memory_limit={format_bytes(self.memory_limit)} for a light field of "
                    f"shape {self.shape} (kernel support {self.support}, output {self.output}, "
                    f"{'in memory' if self.output_in_memory else 'to a memmap'}):\n{self.table()}"
                )
            return self[self.recommended]
        est = self[method]
        if est.params.get("normalize") == "always":
            raise ParameterError(f"method {method!r} always normalises; use normalize=True or an FFT method")
        if est.params.get("precision") == "single":
            raise ParameterError(f"method {method!r} computes in float32 only; use precision='single' or an FFT method")
        if not est.fits:
            raise ResourceError(
                f"method {method!r} needs about {format_bytes(est.memory)}, over memory_limit="
                f"{format_bytes(self.memory_limit)}:\n{self.table()}"
            )
        return est

    def table(self) -> str:
        """A markdown table of the estimates."""
        rows = ["| method | peak memory | fits | GFLOP | est. time (s) | parameters |",
                "| --- | ---: | :---: | ---: | ---: | --- |"]
        for e in self.estimates:
            mark = ("**yes** (recommended)" if e.method == self.recommended else "yes") if e.fits else "no"
            if e.fits and not e.candidate:
                mark += " (not for auto: wraps at the borders)"
            mem = format_bytes(e.memory) + (f" + {format_bytes(e.device_memory)} GPU" if e.device_memory else "")
            par = ", ".join(f"{k}={_fmt(v)}" for k, v in e.params.items())
            rows.append(f"| {e.method} | {mem} | {mark} | {e.flops / 1e9:.1f} | {e.seconds:.3g} | {par} |")
        return "\n".join(rows)

    def to_dict(self) -> dict:
        return asdict(self)


def _fmt(v) -> str:
    if isinstance(v, (tuple, list)):
        return "x".join(str(x) for x in v)
    return str(v)


def plan(
    shape: Sequence[int],
    support: Sequence[int],
    output: str = "full",
    memory_limit: int | str | None = None,
    taps: int | float | None = None,
    *,
    rates: Rates,
    engine: Engine | str | None = None,
    precision: str = "single",
    in_itemsize: int = 4,
    input_mapped: bool = False,
    weighted: bool = False,
    normalize: bool = True,
    return_weight: bool = False,
    output_in_memory: bool = True,
    weight_in_memory: bool = True,
    views_per_chunk: int = 1,
    spatial_stream_bytes: int | None = None,
    extension: Sequence[int] | None = None,
) -> Plan:
    """Estimate peak memory and time of each method, and recommend one that fits.

    Parameters
    ----------
    shape : (Nt, Ns, Nv, Nu[, C])
        The light field's shape.
    support : (Kt, Ks, Kv, Ku) or None
        Kernel support of the linear methods (:func:`gpulf.fir.kernel_support`); None
        estimates the circular method only (it has none).
    output : {"slice", "full"}
        One output view or the whole light field.
    memory_limit : int or str, optional
        Bytes or ``"2GiB"``; default 80 % of the available physical memory.
    taps : None, int or float, optional
        Spatial method: all taps of the support (None), a count, or a fraction in (0, 1].
    rates : Rates
        This machine's throughputs (:func:`gpulf.filtering.rates` measures them).
    engine : FFT engine of the hybrid method (GPU engines: spectra counted on the device;
        the frequency method is then the hybrid's single block on the device).
    in_itemsize : bytes per input sample; input_mapped : the input is a memmap.
    weighted : a weight array will be given (or the light field has non-finite samples).
    return_weight : the filtered weight is kept (returned, or part of a LightField result).
    output_in_memory, weight_in_memory : the output (the kept weight) is an in-RAM array,
        not written to a memmap. Only the hybrid streams into a memmap; the other methods
        compute in RAM, then copy.
    spatial_stream_bytes : the spatial method's working memory on a mapped input, which it
        reads band by band (``gpulf.stream.footprint``); None counts the input as read whole.
    views_per_chunk : output views per launch of the spatial kernels (the backend's
        chunking of this job).
    extension : (pt, ps, mv, mu), optional
        An angular boundary treatment that extends the grid (:mod:`gpulf.boundary`): the
        views and pixels added on each side. The FFT methods then filter the extended light
        field, weighted, in the compute type: held in RAM beside them (or in temporary files
        where the input is mapped or an output streamed), their output cropped into a copy
        of the light field's size; it is built one view at a time (``BOUNDARY_PASSES``
        passes over it). The spatial
        method folds its taps instead and is estimated as without.

    Returns
    -------
    Plan
        ``plan.table()`` prints it; ``plan.recommended`` is the fastest candidate that fits
        (None if none does); ``plan.choose()`` raises :class:`~gpulf.errors.ResourceError`.
    """
    if len(shape) not in (4, 5):
        raise ParameterError(f"shape must have 4 (t, s, v, u) or 5 (t, s, v, u, c) entries, got {len(shape)}: {shape}")
    shape = _shape5(_checks.shape("shape", shape, len(shape)))
    K = None if support is None else _checks.shape("support", support, 4)
    output = _checks.choice("output", output, OUTPUTS)
    limit = limit_bytes(memory_limit)
    eng = get_engine(engine)
    nt, ns, nv, nu, nc = shape
    view = output == "slice"
    in_bytes = nt * ns * nv * nu * nc * in_itemsize if input_mapped else 0
    dev = eng.memory()
    dev_limit = None if dev is None else int(0.9 * dev[0])
    kw = dict(precision=precision, normalize=normalize)
    hkw = dict(weighted=weighted, return_weight=return_weight, output_in_memory=output_in_memory,
               weight_in_memory=weight_in_memory, in_itemsize=in_itemsize, input_mapped=input_mapped, view=view, **kw)
    tkw = dict(normalize=normalize, weighted=weighted, in_itemsize=in_itemsize, view=view, precision=precision)
    keep = dict(weighted=weighted, input_bytes=in_bytes, return_weight=return_weight, **kw)
    est = []
    if K is not None:  # the linear methods
        ntaps = tap_count(taps, K)
        # an extending boundary: the FFT methods run on the extended light field (held beside
        # them, unless mapped), weighted, in the compute type; their output is cropped into a copy
        fshape, held, fheld, fhkw, ftkw, fkeep = shape, 0, 0, hkw, tkw, keep
        if extension is not None and any(extension):
            pt, ps, mv, mu = (int(p) for p in extension)
            fshape = (nt + 2 * pt, ns + 2 * ps, nv + 2 * mv, nu + 2 * mu, nc)
            rb = 8 if _double(precision) else 4
            ext = rb * math.prod(fshape[:4]) * (nc + 1)
            # the cropped copy in RAM (a streamed output is copied into slab by slab)
            crop = rb * (1 if view else nt * ns) * nv * nu * (nc + 1) if output_in_memory else 0
            # on disk (temporary files) when the input or an output is not in RAM
            on_disk = input_mapped or not output_in_memory or not weight_in_memory
            held = (0 if on_disk else ext) + crop  # the hybrid reads a mapped extension slab by slab
            fheld = ext + crop + in_bytes  # the frequency method reads it whole, and the source was read
            fhkw = {**hkw, "weighted": True, "in_itemsize": rb}
            if on_disk:  # the hybrid reads the mapped extension and streams into a file beside it
                fhkw.update(input_mapped=True, output_in_memory=False, weight_in_memory=False)
            ftkw = {**tkw, "weighted": True, "in_itemsize": rb}
            fkeep = {**keep, "weighted": True, "input_bytes": 0}
            ext_seconds = BOUNDARY_PASSES * (ext + in_bytes + nt * ns * nv * nu * nc * in_itemsize) / rates.stream
        fv, fu = fshape[2], fshape[3]
        if eng.on_host:
            fq = frequency_footprint(fshape, K, **fkeep)
            fl = hybrid_flops(fshape, K, (fv, fu), "scipy", normalize=normalize, weighted=fkeep["weighted"])
            seconds = frequency_seconds(fshape, K, rates, weighted=fkeep["weighted"], **kw)
            est.append(Estimate("frequency", fq["host"] + fheld, fl, seconds, fq["host"] + fheld <= limit,
                                {"fft_shape": fq["fft_shape"]}))
        else:  # on a GPU engine the frequency method is the hybrid's single block
            one = hybrid_footprint(fshape, K, (fv, fu), eng,
                                   batch=hybrid_batch(fshape, K, (fv, fu), limit - held, eng, **fhkw), **fhkw)
            fl = hybrid_flops(fshape, K, (fv, fu), eng, normalize=normalize, view=view, weighted=fhkw["weighted"])
            fits = one["host"] + held <= limit and (dev_limit is None or one["device"] <= dev_limit)
            est.append(Estimate("frequency", one["host"] + held, fl,
                                hybrid_seconds(fshape, K, (fv, fu), rates, eng, **ftkw), fits,
                                {"fft_shape": one["fft_shape"], "engine": eng.name}, one["device"]))

        blk = best_block(fshape, K, limit - held, eng, device_limit=dev_limit, **fhkw)
        fits = blk is not None
        if blk is None:
            blk = smallest_block(fshape, K, eng)
        batch = hybrid_batch(fshape, K, blk, limit - held, eng, device_limit=dev_limit, **fhkw)
        hf = hybrid_footprint(fshape, K, blk, eng, batch=batch, **fhkw)
        est.append(Estimate("hybrid", hf["host"] + held,
                            hybrid_flops(fshape, K, blk, eng, normalize=normalize, view=view,
                                         weighted=fhkw["weighted"]),
                            hybrid_seconds(fshape, K, blk, rates, eng, **ftkw), fits,
                            {"block": hf["block"], "batch": batch, "fft_shape": hf["fft_shape"], "engine": eng.name},
                            hf["device"]))
        if fshape is not shape:
            for e in est:
                e.seconds += ext_seconds
                e.params["extended"] = fshape[:4]

        sp = spatial_footprint(shape, K, ntaps, output=output, views_per_chunk=views_per_chunk, input_bytes=in_bytes,
                               weighted=weighted, return_weight=return_weight,
                               streamed_bytes=spatial_stream_bytes if input_mapped else None, **kw)
        views = 1 if view else nt * ns
        est.append(Estimate("spatial", sp["host"], 2.0 * ntaps * views * nv * nu * (nc + 1),
                            spatial_seconds(shape, K, ntaps, rates, output=output, weighted=weighted,
                                            in_itemsize=in_itemsize),
                            sp["host"] <= limit,
                            {"taps": ntaps, "output": output, "views_per_chunk": sp["views_per_chunk"]}))
        # the spatial kernels always normalise and compute in float32
        unsupported = (("normalize", "always") if not normalize
                       else ("precision", "single") if _double(precision) else None)
        if unsupported:
            est[-1].fits = False
            est[-1].params[unsupported[0]] = unsupported[1]

    cf = circular_footprint(shape, **keep)
    est.append(Estimate("circular", cf["host"], (nc + (normalize and weighted)) * _transform_flops(shape[:4]),
                        circular_seconds(shape, rates, weighted=weighted, **kw), cf["host"] <= limit,
                        {"fft_shape": shape[:4]},
                        candidate=False))

    fitting = [e for e in est if e.fits and e.candidate]
    rec = min(fitting, key=lambda e: e.seconds).method if fitting else None
    return Plan(shape, None if K is None else tuple(K), output, limit, est, rec, eng.name, output_in_memory)
