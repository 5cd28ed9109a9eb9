"""One filtering job, end to end: what ``gpulf filter`` and ``gpulf batch`` run per input.

A :class:`FilterSpec` is a plain, serialisable description (a passband or a family to tune
by SURE, the method, its resources, optional backscatter compensation); :func:`run`
applies it to a light field and :func:`process` reads an input file, runs it and writes the
result atomically, recording every parameter and timing in the output's metadata.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import _arrays, _checks, filtering, planner
from .backscatter import filter_with_compensation
from .design import Passband
from .errors import ParameterError, ParameterTypeError
from .lightfield import LightField

__all__ = ["FilterSpec", "run", "process", "METHODS", "OUTPUT_SUFFIXES"]

#: What a spec's ``method`` may be: ``auto`` or one of :data:`gpulf.planner.METHODS`, the
#: methods of :func:`gpulf.filter` (``circular`` is the toolbox's ``LFFilt4DFFT``: H at the
#: light field's size, wrapping at the borders; the others are linear).
METHODS = ("auto", *planner.METHODS)
#: What :func:`process` can write: a whole light field, or one view as an image.
OUTPUT_SUFFIXES = (".npz", ".npy", ".png", ".tif", ".tiff")
_FAMILIES = ("hyperfan", "plane", "dualfan", "hypercone", "gaussian")


@dataclass(frozen=True)
class FilterSpec:
    """What to do to each light field.

    Attributes
    ----------
    passband : dict, optional
        :meth:`gpulf.design.Passband.to_dict` of the filter; exactly one of ``passband`` and
        ``auto`` is given.
    auto : str, optional
        A passband family tuned per input by SURE (:func:`gpulf.tune.auto`).
    fixed : dict, optional
        With ``auto``: parameters held fixed while the rest are tuned (e.g. the slopes of
        the depth range to focus on).
    method : str
        One of :data:`METHODS`.
    memory_limit : int or str, optional
        Bytes or e.g. ``"2GiB"`` (default: 80 % of the available memory).
    taps : float or int, optional
        Spatial method: kept fraction (<= 1) or count of taps (default all).
    backend, device : str, optional
        Spatial method's kernel backend and device.
    engine : str, optional
        FFT engine of the frequency and hybrid methods (:func:`gpulf.fftengine.get_engine`:
        ``scipy``, ``numpy``, ``cupy``, ``pyvkfft``; default SciPy).
    backscatter : {None, "before", "after"}
        Remove a turbid-medium veil (:mod:`gpulf.backscatter`) before or after filtering.
    backscatter_sigma : float
        Width (pixels) of the lowpass that estimates the veil.
    clamp : bool
        Clip the output to [0, 1].
    boundary : {None, "slope", "reflect", "zero"}
        Angular boundary treatment of the linear methods (:mod:`gpulf.boundary`; None: its default).
    transpose : bool
        Read the input with its camera grid transposed (:func:`gpulf.io.read`).
    """

    passband: dict | None = None
    auto: str | None = None
    fixed: dict | None = None
    method: str = "auto"
    memory_limit: int | str | None = None
    taps: float | int | None = None
    backend: str | None = None
    device: str | None = None
    engine: str | None = None
    backscatter: str | None = None
    backscatter_sigma: float = 16.0
    clamp: bool = True
    boundary: str | None = None
    transpose: bool = False
    extra: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        if (self.passband is None) == (self.auto is None):
            raise ParameterError("give exactly one of a passband (e.g. --hyperfan S1 S2) and --auto")
        if self.passband is not None:
            Passband.from_dict(self.passband)  # validates every parameter now
        else:
            _checks.choice("auto", self.auto, _FAMILIES)
        if self.fixed is not None and self.auto is None:
            raise ParameterError("fixed parameters apply to auto tuning only")
        planner.method_name(self.method)
        if self.taps is not None:
            _checks.number("taps", self.taps, lo=0, lo_open=True)
        if self.backscatter is not None:
            _checks.choice("backscatter", self.backscatter, ("before", "after"))
        _checks.number("backscatter_sigma", self.backscatter_sigma, lo=0, lo_open=True)
        _checks.boolean("clamp", self.clamp)
        _checks.boolean("transpose", self.transpose)
        if self.boundary is not None:
            from .boundary import MODES

            _checks.choice("boundary", self.boundary, MODES)
        if self.engine is not None:
            from .fftengine import available_engines

            _checks.choice("engine", self.engine, ("scipy", "numpy", "cupy", "pyvkfft", *available_engines()))
        if self.memory_limit is not None:
            planner.parse_bytes(self.memory_limit)

    def to_dict(self) -> dict:
        d = asdict(self)
        d.pop("extra")
        return d

    @classmethod
    def from_dict(cls, d: dict) -> FilterSpec:
        d = dict(d)
        unknown = set(d) - {f for f in cls.__dataclass_fields__ if f != "extra"}
        if unknown:
            raise ParameterTypeError(f"unknown filter spec key(s): {', '.join(sorted(unknown))}")
        return cls(**d)


def _resolve(lf: LightField, spec: FilterSpec) -> tuple[Passband, dict | None]:
    if spec.passband is not None:
        return Passband.from_dict(spec.passband), None
    from .tune import auto

    # tuned for the filter that runs: the circular one, or gpulf.filter's (with its boundary)
    res = auto(lf, family=spec.auto, fixed=spec.fixed, boundary="circular" if spec.method == "circular" else spec.boundary)
    return res.passband, res.to_dict()


def run(lf: LightField, spec: FilterSpec, *, out=None, weight_out=None, view: tuple[int, int] | None = None,
        name: str | None = None) -> tuple[LightField | np.ndarray, dict]:
    """Filter one light field as ``spec`` says.

    Parameters
    ----------
    lf : LightField
    spec : FilterSpec
    out, weight_out : optional
        Destinations of the samples and the filtered weight (arrays, memmaps or ``.npy``
        paths, as for :func:`gpulf.filter`): the hybrid method streams into them block by
        block, the others copy. Not with backscatter compensation (it needs the whole
        result in memory).
    view : (t, s), optional
        Filter this one view only (the spatial method renders just it).
    name : str, optional
        What to call the light field in error messages (default: its ``meta["source"]``).

    Raises
    ------
    DataError
        Before any work: no valid sample, or (with ``spec.clamp``) samples in another scale
        than [0, 1] (:func:`gpulf._checks.samples`).

    Returns
    -------
    result : LightField, or the view's image (Nv, Nu, C) with ``view``
        Filtered samples and weight (0 where invalid), the input's geometry, and the input's
        metadata plus ``meta["gpulf_filter"]``: the spec, the passband, tuning results, the
        method that ran and the timings.
    info : dict
        The same record as ``meta["gpulf_filter"]``.
    """
    t0 = time.perf_counter()
    _checks.samples(lf.data, lf.weight, clamp=spec.clamp, name=name or str(lf.meta.get("source", "the light field")))
    pb, tuned = _resolve(lf, spec)
    t_tune = time.perf_counter() - t0
    opts = dict(clamp=spec.clamp, taps=spec.taps, backend=spec.backend, device=spec.device, engine=spec.engine,
                return_weight=True, return_info=True, boundary=spec.boundary)
    t1 = time.perf_counter()
    if spec.backscatter is None:
        result, wy, info = filtering.filter(lf, pb, spec.method, spec.memory_limit, out=out, weight_out=weight_out,
                                            view=view, **opts)
    else:
        if out is not None or weight_out is not None:
            raise ParameterError("backscatter compensation holds the result in memory: give no out/weight_out")
        held: dict[str, Any] = {}

        def apply(x: np.ndarray) -> np.ndarray:
            y, held["w"], held["info"] = filtering.filter(x, pb, spec.method, spec.memory_limit, weight=lf.weight,
                                                           **opts)
            return y

        src = LightField(lf.data, lf.weight) if spec.backscatter == "before" else lf.data
        data = filter_with_compensation(src, apply, spec.backscatter, spec.backscatter_sigma)
        wy, info = held["w"], held["info"]
        data[wy <= 0] = 0  # compensation must not revive invalid samples
        if spec.clamp:
            data = np.clip(data, 0, 1)
        result = LightField(data, wy, lf.geometry, lf.meta)
        if view is not None:
            result = result.view(*view)
    t_filter = time.perf_counter() - t1
    invalid = None if wy is None else _arrays.count(wy, lambda a: a <= 0) / wy.size
    record = {
        "spec": spec.to_dict(),
        "passband": pb.to_dict(),
        "tuned": tuned,
        **{k: info[k] for k in ("method", "support")},
        "time_tune_s": t_tune,
        "time_filter_s": t_filter,
        "input_shape": list(lf.shape),
        "invalid_fraction": invalid,
    }
    if isinstance(result, LightField):
        result.meta["gpulf_filter"] = record
    return result, record


def _suffix(path: Path) -> str:
    suf = path.suffix.lower()
    if suf not in OUTPUT_SUFFIXES:
        raise ParameterError(f"output {str(path)!r}: the suffix must be one of {', '.join(OUTPUT_SUFFIXES)}")
    return suf


def process(src, dst, spec: FilterSpec, *, view: tuple[int, int] | None = None, read_opts: dict | None = None) -> dict:
    """Read ``src``, filter it, write ``dst`` atomically; return the job's record.

    ``dst`` by suffix: ``.npz`` the filtered light field with its weight and metadata;
    ``.npy`` the samples as a memory map (streamed by the hybrid method, the filtered weight
    beside it as ``NAME.weight.npy``); ``.png``/``.tif``/``.tiff`` one view (``view``, default
    the centre: only that view is filtered), PNG sRGB-encoded 8-bit, TIFF float32 linear.

    Every output is checked before any work (:func:`gpulf._atomic.check_outputs`: its folder
    takes files, it is not an input or a file in an input folder). Should the weight of an
    ``.npy`` output fail to be written, the samples written before it are removed with it.
    """
    from . import io

    from ._atomic import check_outputs

    dst = Path(dst)
    suf = _suffix(dst)
    check_outputs([dst, io.weight_path(dst)] if suf == ".npy" else [dst],
                  inputs=[src, io.weight_path(src)] if str(src).lower().endswith(".npy") else [src])
    t0 = time.perf_counter()
    lf = io.read(src, **({"transpose": True} if spec.transpose else {}), **(read_opts or {}))
    t_read = time.perf_counter() - t0
    if view is not None:
        _checks.view_index("view", view, lf.views)
    if suf == ".png" and lf.shape[-1] not in (1, 3):
        raise ParameterError(f"a PNG holds 1 or 3 channels, the light field has {lf.shape[-1]}: write .tif or .npz")
    image = suf not in (".npz", ".npy")
    stream = suf == ".npy" and spec.backscatter is None
    kw = {"out": dst, "weight_out": io.weight_path(dst)} if stream else {}
    result, record = run(lf, spec, view=(view if view is not None else lf.centre) if image else None,
                         name=str(src), **kw)
    t1 = time.perf_counter()
    if suf == ".npz":
        io.write(dst, result)
    elif suf == ".npy":
        if not stream:
            with io.atomic_npy(dst, result.shape, result.data.dtype) as mm:
                mm[...] = result.data
            try:
                with io.atomic_npy(io.weight_path(dst), result.weight.shape, np.float32) as mm:
                    mm[...] = result.weight
            except BaseException:
                # the new samples are in place: without their weight they would be read with an
                # older weight file, or none; neither half of the pair stays
                for p in (dst, io.weight_path(dst)):
                    p.unlink(missing_ok=True)
                raise
    else:
        io.write_image(dst, result[..., 0] if result.shape[-1] == 1 else result)
    record.update(time_read_s=t_read, time_write_s=time.perf_counter() - t1, input=str(src), output=str(dst))
    return record
