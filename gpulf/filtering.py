"""The filtering entry: :func:`gpulf.filter` and :func:`gpulf.plan`.

One call filters a light field by a passband with the method that fits (or the one named):

1. the input is normalised once (an array, a ``numpy.memmap`` or a :class:`~gpulf.LightField`
   with its weight; nothing is read yet);
2. the planner (:mod:`gpulf.planner`, a pure function of shapes, memory, device and output
   kind) estimates every method from this machine's measured throughputs (:func:`rates`)
   and chooses, or refuses before any heavy work;
3. the method runs: ``frequency`` and ``circular`` (:mod:`gpulf.reference`), ``hybrid``
   (:mod:`gpulf.hybrid`), ``spatial`` (:mod:`gpulf.ops`, the kernels of
   :mod:`gpulf.backends`);
4. the result is written where ``out`` (and ``weight_out``) say, and comes back in the
   input's form: a LightField for a LightField, an array for an array, an image for a view.

The methods never import this module; it sits on top of them.
"""

from __future__ import annotations

import json
import math
import os
import platform
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from . import _arrays, _checks, design, hybrid, ops, planner, reference, stream
from . import boundary as _boundary
from ._atomic import atomic_path
from ._stages import stage
from . import backends as _backends
from .backends import base as _backend_base
from .errors import OutputError, ParameterError, ParameterTypeError
from .fftengine import Engine, get_engine
from .fir import Taps, kernel_support
from .fir import design as fir_design
from .lightfield import LightField, like, unpack

__all__ = ["filter", "plan", "rates", "taps_for", "CACHE_SECONDS"]


# --------------------------------------------------------------------------------------
# this machine's throughputs
# --------------------------------------------------------------------------------------
_RATES: dict[str, Any] = {}
#: The calibration jobs: large enough to leave the caches like real light fields do, small
#: enough to take about half a second together.
_FFT_SHAPE = (16, 16, 128, 128)
_STREAM_SAMPLES = 2**22
_SPATIAL_SHAPE, _SPATIAL_TAPS = (3, 3, 128, 128, 3), 2048
#: Seconds a measured throughput is kept in the cache file before it is measured again.
CACHE_SECONDS = 7 * 24 * 3600


def _cache_file() -> Path:
    """``$GPULF_CACHE_DIR/rates.json`` (default ``$XDG_CACHE_HOME/gpulf``, ``~/.cache/gpulf``)."""
    base = os.environ.get("GPULF_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "gpulf")
    return Path(base) / "rates.json"


def _load_cache() -> dict:
    try:
        d = json.loads(_cache_file().read_text())
    except (OSError, ValueError):
        return {}
    return d if isinstance(d, dict) else {}


def _store_cache(key: str, value) -> None:
    """Keep a measurement for the next processes (best effort: an unwritable cache only
    means measuring again)."""
    path = _cache_file()
    d = _load_cache()
    d[key] = {"value": value, "measured": time.time()}
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            Path(tmp).write_text(json.dumps(d, indent=1))
    except OSError:
        pass


def _rate(key: str, measure: Callable[[], Any], refresh: bool = False):
    """A measurement from this process, else from the cache file (if recent), else made now
    (``refresh``: made now, whatever is kept)."""
    if refresh:
        _RATES.pop(key, None)
        _store_cache(key, None)
    if key not in _RATES:
        hit = _load_cache().get(key)
        try:
            fresh = time.time() - float(hit["measured"]) < CACHE_SECONDS and hit["value"] is not None
        except (TypeError, KeyError, ValueError):
            fresh = False
        _RATES[key] = hit["value"] if fresh else measure()
        if not fresh:
            _store_cache(key, _RATES[key])
    return _RATES[key]


def _machine_key(*parts) -> str:
    return "|".join([platform.node(), str(os.cpu_count()), np.__version__, *map(str, parts)])


def _timed(fn: Callable[[], Any], work: float, seconds: float = 0.1) -> float:
    """``work`` per call over the mean time of ``fn`` (after one warm-up call), per second."""
    fn()
    n, t0 = 0, time.perf_counter()
    while n < 1 or time.perf_counter() - t0 < seconds:
        fn()
        n += 1
    return n * work / (time.perf_counter() - t0)


def _fft_rate(eng: Engine, refresh: bool = False) -> float:
    def measure():
        F = _FFT_SHAPE
        a = eng.upload(np.random.default_rng(0).random(F, dtype=np.float32))
        crop = [slice(0, n) for n in F]
        return _timed(lambda: eng.download(eng.irfftn(eng.rfftn(a, F), F, crop)), planner._transform_flops(F))

    return _rate(_machine_key("fft", sorted(eng.describe().items())), measure, refresh)


def _stream_rate(refresh: bool = False) -> float:
    def measure():
        a = np.random.default_rng(2).random(_STREAM_SAMPLES, dtype=np.float32)
        b, c = a[::-1].copy(), np.empty_like(a)
        return _timed(lambda: np.multiply(a, b, out=c), 3.0 * a.nbytes)

    return _rate(_machine_key("stream"), measure, refresh)


def _spatial(backend, device, refresh: bool = False) -> dict:
    """``{"rate": multiply-adds/s, "gpu": bool}`` of the spatial kernels on ``backend`` and
    ``device``; from the cache, the backend is not even loaded (a device context costs
    tens of MB of resident memory, which a hybrid job should not pay)."""
    if not isinstance(backend, (str, type(None))) or not isinstance(device, (str, int, type(None))):
        raise ParameterTypeError(f"backend must be a name and device a name or index, got {backend!r}, {device!r}")
    names = (backend or os.environ.get("GPULF_BACKEND") or "default", device or os.environ.get("GPULF_DEVICE") or "")

    def measure():
        be = _backends.get(backend, device)
        rng = np.random.default_rng(1)
        lf = rng.random(_SPATIAL_SHAPE, dtype=np.float32)
        side = int(math.isqrt(_SPATIAL_TAPS))
        grid = np.stack(np.meshgrid(np.arange(side) - side // 2, np.arange(side) - side // 2, indexing="ij"),
                        -1).reshape(-1, 2)
        taps = Taps(np.concatenate([np.zeros_like(grid), grid], axis=1), rng.random(len(grid)))
        nt, ns, nv, nu, nc = _SPATIAL_SHAPE
        rate = _timed(lambda: ops.render_slice(lf, taps, backend=be), len(taps) * nv * nu * (nc + 1))
        return {"rate": rate, "gpu": bool(be.gpu), "backend": be.name, "device": be.label}

    return _rate(_machine_key("spatial", *names), measure, refresh)


def rates(engine: Engine | str | None = None, backend: str | None = None, device: str | int | None = None, *,
          refresh: bool = False) -> planner.Rates:
    """This machine's throughputs (:class:`gpulf.planner.Rates`).

    ``fft``: a (16, 16, 128, 128) real transform pair through ``engine`` (default scipy on all
    cores; ``host_fft`` always through scipy); ``stream``: a float32 multiply of 4 M samples;
    ``spatial``: :func:`gpulf.render_slice` of a (3, 3, 128, 128, 3) light field with 2,025
    taps, all in view, on ``backend`` and ``device`` (the first call, which compiles the
    kernel, is not timed). About a second the first time on a machine; then kept for the
    process and, for :data:`CACHE_SECONDS`, in ``rates.json`` under ``$GPULF_CACHE_DIR``
    (default ``~/.cache/gpulf``), so that later processes neither wait nor load a backend
    for it. ``refresh=True`` measures again now (the machine's load changes its speed).
    """
    eng = get_engine(engine)
    refresh = _checks.boolean("refresh", refresh)
    host = eng if (eng.on_host and eng.name == "scipy") else get_engine("scipy")
    sp = _spatial(backend, device, refresh)
    fft = _fft_rate(eng, refresh)
    return planner.Rates(fft=fft, host_fft=fft if host is eng else _fft_rate(host, refresh),
                         stream=_stream_rate(refresh), spatial=sp["rate"], spatial_gpu=sp["gpu"])


# --------------------------------------------------------------------------------------
# input and the plan
# --------------------------------------------------------------------------------------
def _described(lf) -> tuple[tuple[int, ...], int, bool, bool]:
    """(5D shape, input itemsize, is a memmap, has a weight) of an array, LightField or shape."""
    data, weight, _ = unpack(lf)
    if hasattr(data, "shape") and hasattr(data, "dtype"):
        shape, itemsize = tuple(data.shape), np.dtype(data.dtype).itemsize
        mapped = isinstance(data, np.memmap)
    else:
        shape, itemsize, mapped = data, 4, False
    try:
        n = len(shape)
    except TypeError:
        raise ParameterTypeError(
            f"lf_shape must be an array, a LightField or a shape of 4 or 5 ints, got {lf!r}") from None
    if n not in (4, 5):
        raise ParameterError(f"lf_shape must have 4 (t, s, v, u) or 5 (t, s, v, u, c) entries, got {n}: {shape}")
    shape = _checks.shape("lf_shape", shape, n)
    return (shape if n == 5 else (*shape, 1)), itemsize, mapped, weight is not None


def _support(filter, shape, support) -> tuple[int, ...]:
    if support is not None:
        return _checks.shape("support", support, 4)
    if not callable(filter):
        raise ParameterTypeError(
            f"filter must be a callable shape -> H (a Passband), or give support=; got {type(filter).__name__}")
    return kernel_support(filter, shape[:2])


def _treatment(method: str, boundary, filter, grid, K):
    """The angular boundary treatment (:mod:`gpulf.boundary`) and what it adds on each side
    of the grid (None where it adds nothing); None, None for the circular method."""
    if method == "circular":
        if boundary is not None:
            raise ParameterError(f"boundary={boundary!r} applies to the linear methods; method='circular' wraps "
                                 "around at the borders (the toolbox's LFFilt4DFFT)")
        return None, None
    b = _boundary.resolve(boundary, filter)
    return b, (_boundary.pad_for(K, grid, b) if b.extends else None)


def _plan(shape, itemsize, mapped, K, output, limit, taps, eng, backend, device, *, precision, weighted, normalize,
          keep_weight, out, weight_out, extension=None) -> planner.Plan:
    nt, ns, nv, nu, nc = shape
    views = 1 if output == "slice" else nt * ns
    r = rates(eng, backend, device)
    ntaps = 1 if K is None else planner.tap_count(taps, K)
    chunks = _backend_base.view_chunks(0, views, nv * nu, max(1, ntaps) * (nc + 1), gpu=r.spatial_gpu, channels=nc)
    return planner.plan(
        shape, K, output, limit, taps, rates=r, engine=eng, precision=precision, in_itemsize=itemsize,
        input_mapped=mapped, weighted=weighted, normalize=normalize, return_weight=keep_weight,
        output_in_memory=not _arrays.is_stream(out), weight_in_memory=not _arrays.is_stream(weight_out),
        views_per_chunk=max(b - a for a, b in chunks),
        spatial_stream_bytes=None if K is None else stream.footprint(shape, K[2] - 1), extension=extension)


def plan(
    lf_shape,
    filter: Callable[[tuple[int, ...]], np.ndarray] | None = None,
    output: str = "slice",
    memory_limit: int | str | None = None,
    taps: int | float | None = None,
    *,
    support: Sequence[int] | None = None,
    engine: Engine | str | None = None,
    precision: str = "single",
    weighted: bool | None = None,
    normalize: bool = True,
    return_weight: bool = False,
    out=None,
    weight_out=None,
    input_mapped: bool | None = None,
    backend: str | None = None,
    device: str | int | None = None,
    boundary: str | None = None,
) -> planner.Plan:
    """Estimate peak memory and time of each method for this call, and recommend one that fits.

    What :func:`filter` would run with the same arguments (``output="slice"`` is
    ``filter(..., view=...)``), before any work.

    Parameters
    ----------
    lf_shape : array, numpy.memmap, LightField or (Nt, Ns, Nv, Nu[, C])
        The light field (a memmap counts as mapped, a LightField's weight as weighted) or its
        shape (float32 assumed).
    filter : callable ``shape -> H``
        The passband (:class:`gpulf.design.Passband`); needed unless ``support`` is given.
    output : {"slice", "full"}
        One output view or the whole light field.
    memory_limit : int or str, optional
        Bytes or ``"2GiB"``; default 80 % of the available physical memory.
    taps : None, int or float, optional
        Spatial method: all taps of the support (None), a count, or a fraction in (0, 1].
    support : (Kt, Ks, Kv, Ku), optional
        Kernel support; default :func:`gpulf.fir.kernel_support`.
    engine : FFT engine for the hybrid method (GPU engines: spectra counted on the device).
    weighted : a weight will be given (default: whether ``lf`` is a LightField with one).
    return_weight : the filtered weight is kept (as :func:`filter`'s ``return_weight``; always
        for a LightField's whole output, which holds it).
    out, weight_out : where the output and its weight go, as for :func:`filter`: None or an
        array (in RAM), a ``numpy.memmap`` or a ``.npy`` path (streamed by the hybrid).
    input_mapped : the input is a memmap (default: whether ``lf`` is one).
    backend, device : the spatial kernels' backend and device (:func:`gpulf.backends.get`).
    boundary : the angular boundary treatment, as for :func:`filter` (an extending one adds
        the extended light field to the FFT methods' estimates).

    Returns
    -------
    Plan
        ``plan.table()`` prints it; ``plan.recommended`` is the fastest method that fits
        (None if none does); ``plan.choose()`` raises :class:`~gpulf.errors.ResourceError`.
    """
    shape, itemsize, mapped, has_weight = _described(lf_shape)
    if input_mapped is not None:
        mapped = _checks.boolean("input_mapped", input_mapped)
    weighted = has_weight if weighted is None else _checks.boolean("weighted", weighted)
    output = _checks.choice("output", output, planner.OUTPUTS)
    limit = planner.limit_bytes(memory_limit)
    K = _support(filter, shape, support)
    keep = (_checks.boolean("return_weight", return_weight) or weight_out is not None
            or (isinstance(lf_shape, LightField) and output == "full"))  # a LightField result holds it
    _, pad = _treatment("auto", boundary, filter, shape[:2], K)
    return _plan(shape, itemsize, mapped, K, output, limit, taps, get_engine(engine), backend, device,
                 precision=precision, weighted=weighted, normalize=normalize, keep_weight=keep, out=out,
                 weight_out=weight_out, extension=pad)


# --------------------------------------------------------------------------------------
# running the chosen method
# --------------------------------------------------------------------------------------
def taps_for(builder, support: Sequence[int], taps: int | float | None = None) -> Taps:
    """Sparse taps of the filter's kernel (:func:`gpulf.fir.design` at ``support``), the
    largest ``taps`` of them (count or fraction)."""
    t = fir_design(builder, support=support)
    n = planner.tap_count(taps, support)
    return t if n >= len(t) else t.keep(count=n)


def filter(
    lf,
    filter: Callable[[tuple[int, ...]], np.ndarray],
    method: str = "auto",
    memory_limit: int | str | None = None,
    *,
    out=None,
    weight_out=None,
    view: tuple[int, int] | None = None,
    weight=None,
    normalize: bool = True,
    clamp: bool = True,
    support: Sequence[int] | None = None,
    taps: int | float | None = None,
    block: int | Sequence[int] | None = None,
    engine: Engine | str | None = None,
    precision: str = "single",
    min_weight: float = _checks.MIN_WEIGHT,
    return_weight: bool = False,
    return_info: bool = False,
    backend: str | None = None,
    device: str | int | None = None,
    boundary: str | None = None,
):
    """Filter a light field by a passband with the method that fits in memory.

    The linear methods compute the same filter — the linear convolution with the passband's
    impulse response at support ``K`` (``reference.filter_fft(lf, filter(K), linear=True)``)
    of the light field extended beyond its edge views by the angular ``boundary`` treatment
    (:func:`gpulf.boundary.filter_reference`) — normalised by the filtered weight; the
    spatial method may keep only the largest taps.
    ``circular`` is the toolbox's ``LFFilt4DFFT``: ``H`` at the light field's size, wrapping
    around at the borders.

    Parameters
    ----------
    lf : array_like, numpy.memmap or LightField, (Nt, Ns, Nv, Nu, C) or (Nt, Ns, Nv, Nu)
        A LightField brings its weight, and a LightField comes back (the filtered samples and
        weight, the input's geometry and metadata).
    filter : callable ``shape -> H``
        A :class:`gpulf.design.Passband`, e.g. ``passband("hyperfan", slope1=0, slope2=2, bw=0.035)``.
    method : {"auto", "frequency", "hybrid", "spatial", "circular"}
        ``auto``: the fastest linear method that fits (:func:`plan`). ``frequency`` runs
        :func:`gpulf.reference.filter_fft` with ``linear=True`` (on a GPU engine: the
        single-block transform on the device); ``hybrid`` :func:`gpulf.hybrid.filter`;
        ``spatial`` :func:`gpulf.render_slice` (with ``view``) or :func:`gpulf.convolve`;
        ``circular`` :func:`gpulf.reference.filter_fft`.
    memory_limit : int or str, optional
        Bytes or ``"2GiB"``; default 80 % of the available physical memory. A method that does
        not fit is refused (:class:`~gpulf.errors.ResourceError`) before any work.
    out, weight_out : None, ndarray, numpy.memmap or ``.npy`` path
        Destinations of the output and of its filtered weight (a path is written
        atomically; a LightField result holds both). Only the hybrid streams into them; the
        other methods compute in RAM and then copy.
    view : (t0, s0), optional
        Filter one output view: the result is an image (Nv, Nu, C) (and its weight (Nv, Nu));
        the spatial method then renders that view only.
    taps : None, int or float
        Spatial method: all taps (None), a count, or a fraction of the support's samples.
    block, engine : hybrid (and GPU frequency) options, see :func:`gpulf.hybrid.filter`.
    weight, normalize, clamp, support, precision, min_weight, return_weight :
        As for :func:`gpulf.hybrid.filter`. The spatial kernels always normalise and sum in
        float32: ``normalize=False`` or ``precision="double"`` runs an FFT method (an explicit
        ``method="spatial"`` is then refused with a ValueError).
    return_info : bool
        Also return a dict: the method run, its estimate, the plan's table, the support.
    backend, device : spatial method: the kernel backend and device (:func:`gpulf.backends.get`).
    boundary : {"slope", "reflect", "zero"}, optional
        What the linear methods read beyond the edge views (:mod:`gpulf.boundary`; default
        :data:`gpulf.boundary.DEFAULT`, ``"zero"``: zero padding; ``"slope"``: the views
        mirrored and displaced along the passband's central slope, which passes in-passband
        content intact at 8x to 12x the FFT methods' time, docs/boundary.md). The FFT methods filter the
        extended light field (in RAM, or in temporary ``.npy`` files when the input is a
        memmap or an output is streamed) and crop; the spatial method folds each view's
        taps. Refused with ``method="circular"``, which wraps around.

    Returns
    -------
    out, [weight], [info]
    """
    data, weight, template = unpack(lf, weight)
    src, was_4d = _arrays.source(data)
    method = planner.method_name(method)
    if not callable(filter):
        raise ParameterTypeError(f"filter must be a callable shape -> H (a Passband), got {type(filter).__name__}")
    nt, ns, nv, nu, nc = src.shape
    if view is not None:
        view = _checks.view_index("view", view, (nt, ns))
    if weight is not None and np.shape(weight) != (nt, ns, nv, nu):
        raise ParameterError(f"weight must have shape (Nt, Ns, Nv, Nu) = {(nt, ns, nv, nu)}, got {np.shape(weight)}")
    dtype = np.float64 if planner._double(precision) else np.float32
    out_shape = (nv, nu) if view is not None else (nt, ns, nv, nu)
    w_shape = out_shape
    if not was_4d:
        out_shape = (*out_shape, nc)
    _arrays.out_target(out, out_shape, dtype)
    _arrays.out_target(weight_out, w_shape, dtype, "weight_out")
    return_weight = _checks.boolean("return_weight", return_weight)
    keep_weight = return_weight or weight_out is not None or (template is not None and view is None)
    eng = get_engine(engine)
    limit = planner.limit_bytes(memory_limit)
    # the circular method needs no kernel support: a call that names it estimates only it
    K = None if method == "circular" and support is None else _support(filter, src.shape, support)
    bnd, pad = _treatment(method, boundary, filter, (nt, ns), K)
    # an extension for the FFT methods goes to disk when the input or an output is not in RAM (as planned)
    disk = pad is not None and (isinstance(src, np.memmap) or _arrays.is_stream(out) or _arrays.is_stream(weight_out))
    output = "full" if view is None else "slice"
    p = _plan(src.shape, src.dtype.itemsize, isinstance(src, np.memmap), K, output, limit, taps, eng, backend, device,
              precision=precision, weighted=weight is not None, normalize=normalize, keep_weight=keep_weight,
              out=out, weight_out=weight_out, extension=pad)
    est = p.choose(method)
    t0 = time.perf_counter()
    extended = pad is not None and est.method in ("frequency", "hybrid")
    scratch = None
    fdata, fweight, fout, fwout, fview = data, weight, out, weight_out, view  # what the FFT methods filter
    if extended:  # (gpulf.boundary) the extended light field, cropped back below
        scratch = tempfile.TemporaryDirectory(prefix="gpulf-boundary-") if disk else None
        with stage("boundary"):
            try:
                fdata, fweight = _boundary.extend_input(data, weight, pad, bnd, precision, scratch and scratch.name)
            except OSError as exc:  # only the temporary files (in $TMPDIR) can fail to be written
                scratch.cleanup()
                raise OutputError(f"cannot write the light field extended for boundary={bnd.mode!r} under "
                                  f"{scratch.name}: {exc.strerror or exc} (set TMPDIR to a folder with room, or "
                                  "use boundary='zero')") from exc
        fout, fwout = (None if scratch is None else os.path.join(scratch.name, "out.npy")), None
        fview = None if view is None else (view[0] + pad[0], view[1] + pad[1])
    common = dict(clamp=clamp, min_weight=min_weight, return_weight=True)
    streamed = est.method == "hybrid" or (est.method == "frequency" and not eng.on_host)  # into out by the hybrid
    try:
        if streamed:
            blk = fdata.shape[2:4] if est.method == "frequency" else (est.params["block"] if block is None else block)
            res, wres = hybrid.filter(fdata, filter, blk, limit, fout, weight_out=fwout if keep_weight else None,
                                      view=fview, normalize=normalize, support=K, engine=eng, precision=precision,
                                      weight=fweight, **common)
            if extended:
                res, wres = _cropped(res, wres, pad, view is not None, was_4d, out, weight_out)
        else:
            if est.method == "spatial":
                taps_ = taps_for(filter, K, taps)
                if view is not None:
                    res, wres = ops.render_slice(data, taps_, view, weight, backend=backend, device=device,
                                                 boundary=bnd, **common)
                else:
                    res, wres = ops.convolve(data, taps_, weight, backend=backend, device=device, boundary=bnd,
                                             **common)
            else:
                fopts = dict(weight=fweight, normalize=normalize, precision=precision, engine=eng, **common)
                if est.method == "frequency":
                    with stage("design"):
                        H = filter(tuple(K))
                    res, wres = reference.filter_fft(fdata, H, linear=True, **fopts)
                    if extended:
                        res, wres = _cropped(res, wres, pad, False, was_4d, None, None)
                elif isinstance(filter, design.Passband):  # the half spectrum a real transform needs, built as such
                    with stage("design"):
                        H = design.half_spectrum(filter, (nt, ns, nv, nu))
                    res, wres = reference.filter_half(data, H, **fopts)
                else:
                    with stage("design"):
                        H = filter((nt, ns, nv, nu))
                    res, wres = reference.filter_fft(data, H, **fopts)
                del H
                if view is not None:
                    res, wres = res[view], (None if wres is None else wres[view])
        if extended or not streamed:  # in RAM (or cropped from the scratch files): stored now
            keep = [(wres, weight_out, "weight_out")] if keep_weight and wres is not None else []
            res, *stored = _store([(res, out, "out")] + keep)
            wres = stored[0] if stored else wres
    finally:
        if scratch is not None:
            scratch.cleanup()
    if not keep_weight:
        wres = None
    info = {"method": est.method, "estimate": asdict(est), "plan": p.table(),
            "support": None if K is None else tuple(K), "boundary": None if bnd is None else bnd.to_dict(),
            "seconds": time.perf_counter() - t0}
    if view is None:
        res = like(template, res, wres)
    extra = ((wres,) if return_weight else ()) + ((info,) if return_info else ())
    return (res, *extra) if extra else res


def _cropped(res: np.ndarray, wres, pad: Sequence[int], image: bool, was_4d: bool, out, weight_out):
    """The light field's samples of a result on the extended grid (:func:`gpulf.boundary.crop`;
    for one view ``image``, its spatial margins cut), in the input's form: views where they
    are copied into ``out`` / ``weight_out`` next (slab by slab, from a memmap on disk),
    new in-RAM arrays where those are None."""
    pt, ps, mv, mu = pad
    if image:
        res = res[mv:res.shape[0] - mv, mu:res.shape[1] - mu]
        wres = None if wres is None else wres[mv:wres.shape[0] - mv, mu:wres.shape[1] - mu]
    else:
        res = _boundary.crop(res, pad)
        wres = None if wres is None else _boundary.crop(wres, pad)
    res = res[..., 0] if was_4d else res
    res = np.ascontiguousarray(res) if out is None else res
    wres = np.ascontiguousarray(wres) if wres is not None and weight_out is None else wres
    return res, wres


def _store(pairs: list[tuple[np.ndarray, Any, str]]) -> list[np.ndarray]:
    """In-RAM results, each as it is or copied into its ``out`` (array, memmap or atomic
    ``.npy`` path) slab by slab; the paths renamed together (:func:`gpulf._arrays.write_outputs`)."""
    to_write = [(res, out, name) for res, out, name in pairs if out is not None]

    def fill(*targets):
        for target, (res, _, _) in zip(targets, to_write):
            _arrays.write_all(target, res)

    written = iter(_arrays.write_outputs([(out, res.shape, res.dtype, name) for res, out, name in to_write], fill)
                   if to_write else ())
    return [res if out is None else next(written) for res, out, _ in pairs]
