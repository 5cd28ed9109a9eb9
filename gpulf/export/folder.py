"""``gpulf.export.export``: write the folder of a self-contained C / OpenCL renderer."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import string
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__, _checks
from ..backends import kernel_dir
from ..backends.bound import accumulation_c
from ..design import Passband
from ..errors import InputFileNotFoundError, ParameterError, ParameterTypeError
from ..fir import Taps, kernel_support
from ..filtering import taps_for
from .header import cl_tuning_header, taps_header
from .layout import SAMPLE_BYTES, layout, workspace_bytes
from ..precision import BLOCK, PRECISIONS, StoredTaps, quantise

__all__ = ["export", "Export", "SOURCES"]

_C = Path(__file__).resolve().parent / "c"
#: The fixed sources every export copies (the headers of the taps are generated).
SOURCES = ("gpulf_render.h", "gpulf_render.c", "gpulf_io.h", "gpulf_io.c", "main.c", "gpulf_cl.c", "Makefile")
#: A file every export holds: an existing folder with it may be replaced.
_MARK = "filter.json"


@dataclass(frozen=True)
class Export:
    """What :func:`export` wrote.

    Attributes
    ----------
    path : Path
        The folder.
    stored : StoredTaps
        The taps at the exported precision (``stored.taps()`` is the filter the renderer applies).
    source : Taps
        The taps before storing (the exact filter the error bounds refer to).
    record : dict
        The contents of ``filter.json``.
    """

    path: Path
    stored: StoredTaps
    source: Taps
    record: dict


def _taps(filter: Any, views, keep) -> Taps:
    """The taps to export: given, or designed from a passband for a ``views`` camera grid."""
    if isinstance(filter, Taps):
        taps = filter
    elif callable(filter):
        if views is None:
            raise ParameterError("views=(Nt, Ns) is required to design taps from a passband")
        nt, ns = _checks.shape("views", views, 2)
        return taps_for(filter, kernel_support(filter, (nt, ns)), keep)
    else:
        raise ParameterTypeError(
            f"filter must be gpulf.fir.Taps or a passband (gpulf.design.Passband), got {type(filter).__name__}")
    if keep is None:
        return taps
    if isinstance(keep, (bool, np.bool_)):
        raise ParameterTypeError(f"keep must be a fraction in (0, 1] or a tap count, got {keep!r}")
    if isinstance(keep, (int, np.integer)):
        return taps.keep(count=int(keep))
    return taps.keep(fraction=keep)


def _describe(filter: Any, taps: Taps, stored: StoredTaps, views) -> list[str]:
    what = filter.describe() if hasattr(filter, "describe") else taps.meta.get("passband")
    if isinstance(what, dict):
        what = Passband.from_dict(what).describe()
    what = what or "taps given"
    of = taps.meta.get("of")
    kept = f"{len(taps)} of {of} taps ({100.0 * len(taps) / of:.3g} %)" if of else f"{len(taps)} taps"
    lines = [f"Filter: {what}; {kept}" + (f", designed for {views[0]} x {views[1]} views." if views else ".")]
    lines.append(f"Stored: {len(stored)} taps at {stored.precision}, weights x 2^{stored.shift}"
                 + (f" ({stored.dropped} rounded to 0, left out)" if stored.dropped else "") + ".")
    if stored.precision == "int16":
        lines.append(f"int16: sum |w_q| = {stored.l1_q}; samples of up to {stored.sample_bits_max} bits.")
    return lines


_PRECISION_TEXT = {
    "float32": "Weights are gpulf's float32 taps; sums are float32, `GPULF_BLOCK` = {block} taps summed "
               "plainly, then added with Kahan compensation.",
    "float16": "Weights are IEEE binary16, stored as `w 2^{shift}` (the largest in [2^14, 2^15), so small "
               "weights stay normal; the power of two cancels in the normalised output), converted to float "
               "per tap; sums are float32 as for float32 weights (`GPULF_BLOCK` = {block}). `|δ_i| <= 2^-11 "
               "|w_i|` plus half a subnormal step.",
    "int16": "Fixed point, no floating point in the sums or the division: `w_q = round(w 2^{shift})` in "
             "int16 (`|δ_i| <= 2^-{shift1}`), samples as b-bit integers, products and sums in int32, one "
             "int64 division per pixel: `round(A 65536 / (B (2^b - 1)))`, 65536 = 1.0. The 32-bit sums "
             "cannot overflow while `sum |w_q| (2^b - 1) <= 2^31 - 1`: here sum |w_q| = {l1}, so "
             "b = min(native bits, {bits}) (uint8: {b8}, uint16 and float32: {b16} bits; float32 samples "
             "are clipped to [0, 1] and rounded, `e_x = (0.5 + 2^-7) / (2^b - 1)`; uint samples rescaled "
             "to fewer bits: `e_x = 0.5 / (2^b - 1)`). The scaling shift was chosen to minimise "
             "`sum |δ_i| + e_x(b) sum |ŵ_i|` for 16-bit samples.",
}
_ARITHMETIC_TEXT = {
    "float": "where `arithmetic` is gpulf's float32 accumulation bound (gpulf.backends.base) with "
             "c = GPULF_BLOCK + 4.1 = {c}: `(1 + u) c u (S_A + |y| S_B) / |B̂| + u |y|`, u = 2^-24, "
             "`S_A = sum |ŵ_i W x_i|`, `S_B = sum |ŵ_i| W` (independent of the number of taps).",
    "int16": "where `arithmetic` = 2^-17 (the rounded division; the integer sums are exact).",
}
_MEMORY = {
    "float": "    4 (C + 1) L R  +  4 (C + 1) Nu (2 + [GPULF_BLOCK > 1])  +  4 C Nu  +  e C Nu   bytes",
    "int16": "    (2 C + 1) L R  +  4 (C + 1) Nu  +  4 C Nu  +  e C Nu   bytes",
}


def _readme(stored: StoredTaps, lay, description: list[str], min_weight: float, views) -> str:
    kind = "int16" if stored.precision == "int16" else "float"
    bits = stored.sample_bits_max
    precision_text = _PRECISION_TEXT[stored.precision].format(
        block=BLOCK, shift=stored.shift, shift1=stored.shift + 1, l1=stored.l1_q, bits=bits,
        b8=min(8, bits), b16=min(16, bits))
    nt, ns = views if views is not None else (int(np.ptp(lay.groups[:, 0])) + 1, int(np.ptp(lay.groups[:, 1])) + 1)
    example = (nt, ns, 512, 512, 3)
    view = ((nt - 1) // 2, (ns - 1) // 2)
    spans = lay.groups[:, 3] - lay.groups[:, 2] + 1
    fields = {
        "title": description[0].removeprefix("Filter: ").split(";")[0],
        "version": __version__,
        "description": "\n".join(description),
        "min_weight": f"{min_weight:.6g}",
        "precision": stored.precision,
        "precision_text": precision_text,
        "arithmetic_text": _ARITHMETIC_TEXT[kind].format(c=accumulation_c(BLOCK)),
        "halo": lay.halo,
        "memory_formula": _MEMORY[kind],
        "ring_rows_max": int(spans.sum()),
        "groups": len(lay.groups),
        "dv_span": f"{int(spans.min())} to {int(spans.max())}",
        "example_shape": "x".join(map(str, example)),
        "example_dtype": "uint8",
        "example_bytes": f"{workspace_bytes(lay, stored.precision, example, view, 'uint8', BLOCK):,}",
        "example_lf_bytes": f"{int(np.prod(example)) * SAMPLE_BYTES['uint8']:,}",
    }
    return string.Template((_C / "README.md.in").read_text()).substitute(fields)


@contextlib.contextmanager
def _atomic_folder(path: Path):
    """Yield a temporary folder beside ``path``; on success it replaces ``path`` (a former
    export is removed after the new one is in place), on any failure it is removed."""
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise InputFileNotFoundError(f"output folder's parent does not exist: {parent}")
    if path.exists():
        if not path.is_dir():
            raise ParameterError(f"{path} exists and is not a folder")
        if any(path.iterdir()) and not (path / _MARK).is_file():
            raise ParameterError(f"{path} exists and is not a gpulf export folder (no {_MARK}): choose a new folder")
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".part", dir=parent))
    try:
        yield tmp
        old = None
        if path.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=parent))
            os.replace(path, old / "x")
        os.replace(tmp, path)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def export(out_dir: str | os.PathLike, filter: Taps | Any, *, views: tuple[int, int] | None = None,
           keep: float | int | None = None, precision: str = "float32",
           min_weight: float = _checks.MIN_WEIGHT) -> Export:
    """Write a self-contained C / OpenCL renderer of one filter into ``out_dir``.

    The folder holds the taps as a C header, the streaming C99 renderer and its command-line
    front end ``gpulf_render``, the OpenCL 1.2 host ``gpulf_cl`` with gpulf's kernel sources,
    a Makefile and a README (the memory formula, the error bound of the precision). ``make
    -C out_dir`` builds ``gpulf_render``, which computes what :func:`gpulf.render_slice`
    computes with :meth:`Export.stored` ``.taps()``.

    Parameters
    ----------
    out_dir : path
        The folder to write; its parent must exist. An existing gpulf export there is
        replaced (the new folder is complete before the old one goes); any other existing,
        non-empty folder is refused.
    filter : Taps or Passband
        The taps to export, or a passband (:func:`gpulf.design.passband`; to tune one to a
        sample light field first: ``gpulf.tune.auto(lf).passband``), designed as
        :func:`gpulf.filter`'s spatial method does for a ``views`` camera grid
        (:func:`gpulf.fir.kernel_support`, :func:`gpulf.filtering.taps_for`).
    views : (int, int), optional
        Camera grid ``(Nt, Ns)`` to design for; required with a passband.
    keep : float or int, optional
        Keep the largest taps: a fraction in (0, 1] or a count (default all).
    precision : {"float32", "float16", "int16"}
        Weights and arithmetic of the renderer (:mod:`gpulf.precision`).
    min_weight : float
        Weight sums at or below it mark a pixel invalid (output 0).

    Returns
    -------
    Export
    """
    p = _checks.choice("precision", precision, PRECISIONS)
    min_weight = _checks.number("min_weight", min_weight, lo=0)
    if views is not None:
        views = _checks.shape("views", views, 2)
    out = Path(out_dir)
    taps = _taps(filter, views, keep)
    stored = quantise(taps, p)
    lay = layout(stored)
    description = _describe(filter, taps, stored, views)
    record = {
        "gpulf": __version__,
        "filter": filter.to_dict() if hasattr(filter, "to_dict") else taps.meta.get("passband"),
        "taps_meta": taps.meta,
        "views": None if views is None else list(views),
        "precision": p,
        "taps": len(stored),
        "source_taps": len(taps),
        "dropped": stored.dropped,
        "weight_shift": stored.shift,
        "sample_bits_max": stored.sample_bits_max,
        "l1_q": stored.l1_q if p == "int16" else None,
        "block": None if p == "int16" else BLOCK,
        "min_weight": min_weight,
        "threshold": stored.threshold(min_weight),
        "groups": len(lay.groups),
        "rows": len(lay.rows),
        "halo_u": lay.halo,
        "kernel": "convolve_views",
    }
    with _atomic_folder(out) as tmp:
        for name in SOURCES:
            shutil.copyfile(_C / name, tmp / name)
        (tmp / "kernels").mkdir()
        for cl in sorted(kernel_dir().glob("*.cl")):
            shutil.copyfile(cl, tmp / "kernels" / cl.name)
        (tmp / "gpulf_taps.h").write_text(taps_header(stored, lay, min_weight, description))
        (tmp / "gpulf_cl_tuning.h").write_text(cl_tuning_header())
        (tmp / "README.md").write_text(_readme(stored, lay, description, min_weight, views))
        (tmp / _MARK).write_text(json.dumps(record, indent=2, default=str) + "\n")
    return Export(out, stored, taps, record)
