"""Batch filtering: one :func:`gpulf.pipeline.process` job per input, spread over Dask workers."""

from __future__ import annotations

import dataclasses
import datetime
import hashlib
import importlib.util
import json
import os
import re
import time
import uuid
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .. import _checks, progress
from .._atomic import check_outputs
from ..errors import InputFileNotFoundError, OutputError, ParameterError, ParameterTypeError, missing_extra
from ..pipeline import FilterSpec, process
from ..planner import limit_bytes
from . import manifest as mf
from ._cluster import GPU, check_target, connect, gpu_cluster, import_distributed, require_gpu_workers
from ._gpus import GPU_ENGINES, GpuDevice, check_pinned_device, pinned_gpu, select_gpus

__all__ = ["run", "BatchResult", "needs_gpu", "output_name", "result_options", "input_stamp", "RESOURCE_KEYS"]

#: Methods that may run the spatial kernels, where ``backend``/``device`` apply.
_SPATIAL_METHODS = ("spatial", "auto")
#: Methods that run an FFT engine, where ``engine`` applies.
_FFT_METHODS = ("frequency", "hybrid", "auto")
_HASH_CHARS = 10
#: Filter-spec keys that choose only where and how fast the filter runs, not its result
#: (every linear method computes the same filter to float32 round-off): they do not enter
#: an output's name (:func:`output_name`).
RESOURCE_KEYS = ("memory_limit", "backend", "device", "engine")


# --------------------------------------------------------------------------------------
# what runs where
# --------------------------------------------------------------------------------------
def _local_backend_is_gpu(backend: str, device: str | None) -> bool:
    """Whether ``backend``/``device`` resolves to a GPU on this (the client's) machine."""
    from .. import backends
    from ..errors import GpulfError

    try:
        return bool(backends.get(backend, device).gpu)
    except GpulfError:
        return False  # not usable here: nothing says it is a GPU


def needs_gpu(spec: FilterSpec | Mapping[str, Any], *,
              probe: Callable[[str, str | None], bool] | None = None) -> bool:
    """Whether a job of ``spec`` computes on a GPU, so that its task asks for a ``GPU`` resource.

    True when the spec's FFT engine (key ``engine``) is one of :data:`GPU_ENGINES`, or when
    its method may run the spatial kernels (``spatial``, ``auto``) on a named GPU backend
    device: warp ``cuda:N`` by name; any other named backend (``opencl``, warp without a
    ``cuda``/``cpu`` device) by ``probe(backend, device)``, by default whether
    :func:`gpulf.backends.get` picks a GPU on this machine. The ``numpy`` backend, no backend
    (the default choice, which the spec does not pin) and the FFT methods on host engines
    need none.

    Parameters
    ----------
    spec : FilterSpec or dict (:meth:`FilterSpec.to_dict`)
    probe : callable ``(backend, device) -> bool``, optional
    """
    d = spec.to_dict() if isinstance(spec, FilterSpec) else dict(spec)
    engine = d.get("engine")
    if isinstance(engine, str) and engine.lower() in GPU_ENGINES:
        return True
    backend, device = d.get("backend"), d.get("device")
    if d.get("method", "auto") not in _SPATIAL_METHODS or backend is None or str(backend).lower() == "numpy":
        return False
    backend = str(backend).lower()
    if backend == "warp" and isinstance(device, str) and device.strip().lower().startswith(("cuda", "cpu")):
        return device.strip().lower().startswith("cuda")
    return bool((probe or _local_backend_is_gpu)(backend, None if device is None else str(device)))


# --------------------------------------------------------------------------------------
# jobs: inputs, output names, resume
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Job:
    input: str
    output: str
    png: str | None
    stamp: tuple  # the input's state when the job was planned (:func:`input_stamp`)


def result_options(spec: FilterSpec | Mapping[str, Any], read_opts: Mapping[str, Any] | None = None) -> dict:
    """The options that shape a result, as the manifest stores them: the filter spec without
    the keys of :data:`RESOURCE_KEYS`, and the reading options."""
    d = spec.to_dict() if isinstance(spec, FilterSpec) else dict(spec)
    return mf.normalised({"spec": {k: v for k, v in d.items() if k not in RESOURCE_KEYS},
                          "read": dict(read_opts or {})})


def output_name(path: str | os.PathLike, spec: FilterSpec | Mapping[str, Any],
                read_opts: Mapping[str, Any] | None = None) -> str:
    """The output name (no suffix) of an input filtered by ``spec``: the input's stem and a
    hash of its absolute path and of :func:`result_options`.

    ``scenes/flowers.npz`` -> ``flowers-3f2a9c01bd``. Another input, or options that give
    another result (passband, tuning, method, kept taps, clamping, backscatter, reading
    options), give another name, so a result is never replaced by one made otherwise; the
    resources (:data:`RESOURCE_KEYS`: memory limit, backend, device, FFT engine) change
    only where and how fast the same filter runs, and keep the name. A hash collision of
    two inputs is refused by :func:`run`.
    """
    p = Path(path).resolve()
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", p.stem if p.is_file() else p.name).strip("._")[:80] or "input"
    key = json.dumps({"input": str(p), **result_options(spec, read_opts)}, sort_keys=True)
    digest = hashlib.sha256(key.encode("utf-8", "surrogateescape")).hexdigest()[:_HASH_CHARS]
    return f"{stem}-{digest}"


def input_stamp(path: str | os.PathLike) -> tuple[tuple[str, int, int], ...]:
    """``(name, size, modification time in ns)`` of an input file, or of every file of an
    input folder (sorted by name): an input changed since its result was made is filtered again."""
    p = Path(path)
    files = [p] if p.is_file() else sorted(q for q in p.iterdir() if q.is_file())
    return tuple((f.name, (st := f.stat()).st_size, st.st_mtime_ns) for f in files)


def _read_options(read_opts) -> dict:
    if read_opts is None:
        return {}
    if not isinstance(read_opts, Mapping):
        raise ParameterTypeError(f"read_opts must be a dict of gpulf.io.read options, got {type(read_opts).__name__}")
    return mf.normalised(dict(read_opts))


def _as_spec(spec) -> FilterSpec:
    if isinstance(spec, FilterSpec):
        return spec
    if isinstance(spec, Mapping):
        return FilterSpec.from_dict(spec)
    raise ParameterTypeError(f"filter_spec must be a gpulf.pipeline.FilterSpec or its dict, got {type(spec).__name__}")


def _out_folder(out_dir) -> Path:
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ParameterError(f"out_dir {str(out)!r} exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        err = OutputError(f"cannot create the output folder {out}: {exc.strerror or exc}")
        err.errno = exc.errno
        raise err from None
    return out.resolve()


def _sources(inputs, spec: FilterSpec, read_opts: Mapping[str, Any] | None) -> dict[str, str]:
    """Output name -> resolved input path, each input checked to exist and to appear once."""
    if isinstance(inputs, (str, os.PathLike)):
        inputs = [inputs]
    try:
        paths = [Path(p) for p in inputs]
    except TypeError:
        raise ParameterTypeError(f"inputs must be paths (files or folders), got {inputs!r}") from None
    if not paths:
        raise ParameterError("inputs is empty: give at least one light-field file or folder")
    missing = [str(p) for p in paths if not p.exists()]
    if missing:
        more = f" (and {len(missing) - 5} more)" if len(missing) > 5 else ""
        raise InputFileNotFoundError(f"no such input file or folder: {', '.join(missing[:5])}{more}")
    names: dict[str, str] = {}
    for p in paths:
        src = str(p.resolve())
        name = output_name(src, spec, read_opts)
        if name in names:
            why = "is given twice" if names[name] == src else f"maps to the same output name as {names[name]}"
            raise ParameterError(f"input {src} {why}")
        names[name] = src
    return names


def _done(job: _Job, entry: dict | None, options: dict) -> bool:
    """The resume rule: the output's last complete entry succeeded with the same result options
    on the input as it is now, and its files exist."""
    return (entry is not None and entry["status"] == "ok"
            and result_options(entry["spec"], entry.get("read")) == options
            and entry.get("input_stamp") == mf.normalised(job.stamp)
            and Path(job.output).is_file() and (job.png is None or (entry["png"] is not None and Path(job.png).is_file())))


# --------------------------------------------------------------------------------------
# one job (on a worker)
# --------------------------------------------------------------------------------------
def _where() -> tuple[str | None, dict | None]:
    """The address of the worker running this job and, on a worker that offers a ``GPU``
    resource, the GPU its process is pinned to (:func:`gpulf.batch.pinned_gpu`)."""
    try:
        from distributed import get_worker

        w = get_worker()
    except (ImportError, ValueError):
        return None, None
    return w.address, (pinned_gpu() if w.state.total_resources.get(GPU) else None)


def _entry(job: _Job, spec: FilterSpec, read_opts: dict, *, worker: str | None, seconds: float | None,
           gpu: dict | None = None, record: dict | None = None, png_s: float | None = None,
           error: BaseException | None = None) -> dict:
    """A manifest entry (:data:`gpulf.batch.manifest.REQUIRED` keys, ``read`` and
    ``input_stamp``) for a finished job."""
    timings: dict[str, float | None] = {"total_s": seconds}  # None: the job's worker was lost
    params = None
    if record is not None:
        params = {k: record.get(k) for k in ("passband", "tuned", "method", "support", "input_shape", "invalid_fraction")}
        timings.update(read_s=record["time_read_s"], tune_s=record["time_tune_s"],
                       filter_s=record["time_filter_s"], write_s=record["time_write_s"], png_s=png_s)
    return mf.normalised({
        "format": mf.FORMAT, "version": mf.VERSION, "status": "ok" if error is None else "error",
        "input": job.input, "output": job.output, "png": job.png, "spec": spec.to_dict(), "read": read_opts,
        "input_stamp": job.stamp, "params": params,
        "timings": timings, "worker": worker, "gpu": gpu,
        "error": None if error is None else f"{type(error).__name__}: {str(error) or repr(error)}",
        "finished": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    })


def _write_png(npz: str, png: str) -> float:
    """The centre view of the written result as an sRGB PNG; returns the seconds taken."""
    from .. import io

    t0 = time.perf_counter()
    img = io.read(npz).view()
    if img.shape[-1] not in (1, 3):
        raise ParameterError(f"a PNG holds 1 or 3 channels, the light field has {img.shape[-1]}: drop png")
    io.write_image(png, img[..., 0] if img.shape[-1] == 1 else img)
    return time.perf_counter() - t0


def _job(job: _Job, spec: FilterSpec, read_opts: dict) -> dict:
    """Run one job; every failure becomes an error entry (a lost worker surfaces on the client).

    A PNG of the output's name that this job does not write (not asked for, or its writing
    failed) is removed once the new output is in place: it would show an earlier result."""
    t0 = time.perf_counter()
    worker, gpu = _where()
    try:
        with progress.quiet():  # a worker's stderr may be the user's terminal
            record = process(job.input, job.output, spec, read_opts=read_opts)
            png, png_s = Path(job.output).with_suffix(".png"), None
            try:
                if job.png is not None:
                    png_s = _write_png(job.output, job.png)
            finally:
                if png_s is None:  # not asked for, or failed: no PNG of an earlier result stays
                    png.unlink(missing_ok=True)
    except Exception as exc:  # one bad input fails alone, recorded with its error
        return _entry(job, spec, read_opts, worker=worker, gpu=gpu, seconds=time.perf_counter() - t0, error=exc)
    return _entry(job, spec, read_opts, worker=worker, gpu=gpu, seconds=time.perf_counter() - t0, record=record,
                  png_s=png_s)


# --------------------------------------------------------------------------------------
# the batch (on the client)
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BatchResult:
    """What :func:`run` did.

    Attributes
    ----------
    out_dir, manifest : Path
        The output folder and its manifest (``out_dir/manifest.jsonl``).
    entries : tuple of dict
        One manifest entry per input, in input order: the new one for each job run now, the
        earlier successful one for each input skipped.
    skipped : tuple of str
        Inputs not run again (resolved paths): done before with the same spec.
    seconds : float
        Wall time of the whole call.
    """

    out_dir: Path
    manifest: Path
    entries: tuple[dict, ...]
    skipped: tuple[str, ...]
    seconds: float

    @property
    def failures(self) -> list[dict]:
        """The entries of the inputs that failed."""
        return [e for e in self.entries if e["status"] != "ok"]

    @property
    def failed(self) -> int:
        return len(self.failures)

    @property
    def ok(self) -> int:
        """Inputs filtered successfully by this call (skipped ones not counted)."""
        skipped = set(self.skipped)
        return sum(e["status"] == "ok" and e["input"] not in skipped for e in self.entries)

    def summary(self) -> str:
        """One line, e.g. ``5 ok, 1 failed (see out/manifest.jsonl)``."""
        skipped = f", {len(self.skipped)} skipped" if self.skipped else ""
        return f"{self.ok} ok, {self.failed} failed{skipped} (see {self.manifest})"


def _on_gpus(spec: FilterSpec, n: int) -> FilterSpec:
    """``spec`` as the jobs of ``gpus`` (``n`` GPUs) run it: an FFT method's engine defaults to
    cupy (checked to be installed: the workers share this environment), the memory limit to
    each job's share of the host, and a device the pinned workers cannot see is refused."""
    if spec.method in _SPATIAL_METHODS:
        check_pinned_device(spec.backend, spec.device)
    changes: dict[str, Any] = {}
    if spec.engine is None and spec.method in _FFT_METHODS:
        changes["engine"] = "cupy"
    if (changes.get("engine") or spec.engine) == "cupy" and importlib.util.find_spec("cupy") is None:
        raise missing_extra("cupy", "cuda", "the FFT engine 'cupy' on the GPUs (gpus)")
    if spec.memory_limit is None:
        changes["memory_limit"] = limit_bytes() // n
    return dataclasses.replace(spec, **changes) if changes else spec


def _submit(client, jobs: list[_Job], spec: FilterSpec, read_opts: dict, resources: dict | None) -> Iterator[dict]:
    """Run ``jobs`` on ``client``'s workers; yield their entries as they finish.

    A worker that dies mid-job has its tasks rescheduled by the scheduler on the others
    (``distributed.scheduler.allowed-failures`` times, then ``KilledWorker``, recorded here as
    the job's error). Errors inside a job are recorded by :func:`_job`, never retried: they
    would fail again.
    """
    distributed = import_distributed()
    tag = uuid.uuid4().hex[:8]  # keys unique per call: a shared client may hold an earlier batch's
    futures = {
        client.submit(_job, job, spec, read_opts, key=f"gpulf-batch-{tag}-{Path(job.output).stem}",
                      resources=resources, pure=False): job
        for job in jobs
    }
    for fut in progress.progress(distributed.as_completed(futures), total=len(futures), desc="batch", unit="lf"):
        job = futures[fut]
        try:
            entry = fut.result()
        except Exception as exc:  # KilledWorker, a cancelled future, a worker-side BaseException
            entry = _entry(job, spec, read_opts, worker=None, seconds=None, error=exc)
        fut.release()
        yield entry


def run(
    inputs: Iterable[str | os.PathLike] | str | os.PathLike,
    out_dir: str | os.PathLike,
    filter_spec: FilterSpec | Mapping[str, Any],
    client=None,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    gpus: int | str | Sequence[GpuDevice] | None = None,
    png: bool = False,
    force: bool = False,
    read_opts: Mapping[str, Any] | None = None,
) -> BatchResult:
    """Filter many light fields on Dask workers, resumably, recording each in a manifest.

    Each input (a file or folder that :func:`gpulf.io.read` reads, with ``read_opts``) is
    read, filtered as ``filter_spec`` says (any method/backend, or ``auto`` SURE tuning per
    input) and written atomically to ``out_dir/<stem>-<hash>.npz``, with ``png`` also the
    centre view as ``<stem>-<hash>.png``, by :func:`gpulf.pipeline.process` on a worker. A
    failing input fails alone; the others complete, and the failed one's output (if an
    earlier run made it) stays as it was.

    Output names: the hash covers the input's path and every option that shapes the result
    (:func:`output_name`), so a run with other options writes beside the earlier results
    instead of over them, and each manifest entry keeps describing the file it names. A PNG
    is always the view of the ``.npz`` of its name: a job run without ``png`` removes a PNG
    left from an earlier run of that name.

    Where it runs: ``client`` (a :class:`distributed.Client`), else a client of the scheduler
    at ``scheduler``, else a new local cluster, closed on return: with ``gpus``, one worker
    per GPU (:func:`gpulf.batch.gpu_cluster`), else a :class:`distributed.LocalCluster` of
    ``workers`` processes (default: the core count; for a GPU spec, 1) with one thread each.
    Jobs of a spec that computes on a GPU (:func:`needs_gpu`), and every job with ``gpus``,
    ask for one unit of the worker resource ``GPU`` (``dask worker ADDRESS --resources
    GPU=1``, one worker per GPU), so at most one runs per GPU; the local cluster's workers
    then declare ``GPU=1`` each. A script may call this at top level without an ``if
    __name__ == "__main__"`` guard: the local cluster's worker processes do not re-run it. Each job plans its memory on its own
    (``memory_limit``, default 80 % of the available memory): with several workers on one
    machine, give the spec a per-job ``memory_limit``.

    With ``gpus`` (a count, ``"all"``, or devices from :func:`gpulf.batch.visible_gpus`), each
    worker is pinned to its GPU by ``CUDA_VISIBLE_DEVICES``, so inside it the GPU is device 0
    (cupy device 0, warp ``cuda:0``); a spec's backend and device, or ``$GPULF_BACKEND`` /
    ``$GPULF_DEVICE`` (which the workers inherit), are read there: leave the device unset or
    name ``cuda:0``. A spec of an FFT method (``frequency``, ``hybrid``, ``auto``) that names
    no engine gets ``engine="cupy"``; one that names a host engine (``scipy``) computes on the
    CPU of each worker, one job per GPU at a time (a check of the machinery without a GPU).
    A spec without a ``memory_limit`` gets its share of the host: 80 % of the available memory
    divided by the number of GPUs. Neither changes an output's name (:data:`RESOURCE_KEYS`).

    The manifest ``out_dir/manifest.jsonl`` gets one JSON line per job run, written by this
    process as the job finishes (:mod:`gpulf.batch.manifest`): ``status`` ("ok"/"error"),
    ``input``, ``output``, ``png``, ``spec`` (:meth:`FilterSpec.to_dict`), ``read`` (the
    reading options), ``input_stamp`` (:func:`input_stamp`), ``params`` (the passband,
    SURE's tuning record, the method, kernel support, input shape, invalid fraction),
    ``timings`` (``read_s``, ``tune_s``, ``filter_s``, ``write_s``, ``png_s``, ``total_s``:
    seconds), ``worker`` (address), ``gpu`` (on a worker offering a ``GPU`` resource: the GPU
    its process is pinned to, :func:`gpulf.batch.pinned_gpu`: ``cuda_visible_devices``,
    ``index``, ``name``, ``uuid``; else None), ``error`` ("Type: message") and ``finished``
    (UTC time).

    Resume: an input is skipped when the last complete manifest entry of its output has
    status ok, the same result options and the input's current :func:`input_stamp` (an
    input rewritten since is filtered again, under the same name), and its output (and PNG,
    if asked for) exists; nothing is started at all when every input is skipped. ``force``
    runs every input again.

    Parameters
    ----------
    inputs : path or iterable of paths
        Light-field files or folders; each must exist and appear once.
    out_dir : path
        Output folder, created if missing; must be writable.
    filter_spec : FilterSpec or dict
    client : distributed.Client, optional
    workers : int, optional
        Local cluster size (not with ``client``/``scheduler``/``gpus``).
    scheduler : str, optional
        Address of a running scheduler, e.g. ``"tcp://10.0.0.1:8786"``.
    gpus : int, "all" or sequence of GpuDevice, optional
        A local cluster of one worker per GPU (not with ``client``/``scheduler``/``workers``).
    png : bool
    force : bool
    read_opts : dict, optional
        Options of :func:`gpulf.io.read` for every input (e.g. ``{"pattern": "cam_{t}_{s}.png"}``).

    Returns
    -------
    BatchResult

    Raises
    ------
    InputFileNotFoundError, ParameterError, ParameterTypeError
        Before anything starts: a missing input, a bad spec or option, an output folder that
        is an input folder; ``gpus`` below 1 or above the number of visible GPUs.
    BackendError
        Before anything starts: ``gpus`` and no GPU is visible (the message says how gpulf
        looked: ``nvidia-smi -L``, else cupy, within ``CUDA_VISIBLE_DEVICES``).
    OutputError
        Before anything starts: the output folder cannot be created or written.
    MissingDependencyError
        Dask distributed is not installed (extra ``gpulf[dask]``); with ``gpus``, the engine
        ``cupy`` and cupy is not installed (extra ``gpulf[cuda]``).
    ResourceError
        The spec needs a GPU and no worker of the cluster declares one.
    """
    t0 = time.perf_counter()
    import_distributed()
    spec = _as_spec(filter_spec)
    png = _checks.boolean("png", png)
    force = _checks.boolean("force", force)
    read_opts = _read_options(read_opts)
    workers = check_target(client, scheduler, workers, gpus)
    devices = None if gpus is None else select_gpus(gpus)
    if devices is not None:
        spec = _on_gpus(spec, len(devices))
    sources = _sources(inputs, spec, read_opts)
    out = _out_folder(out_dir)
    jobs = [_Job(src, str(out / f"{name}.npz"), str(out / f"{name}.png") if png else None, input_stamp(src))
            for name, src in sources.items()]
    manifest = out / mf.MANIFEST_NAME
    check_outputs([manifest] + [p for j in jobs for p in (j.output, j.png) if p is not None], inputs=sources.values())
    options = result_options(spec, read_opts)
    last = {e["output"]: e for e in mf.read_manifest(manifest)}
    todo = [j for j in jobs if force or not _done(j, last.get(j.output), options)]
    skipped = tuple(j.input for j in jobs if j not in todo)
    entries = {j.input: last[j.output] for j in jobs if j not in todo}
    if todo:
        gpu = devices is not None or needs_gpu(spec)
        resources = {GPU: 1} if gpu else None
        where = gpu_cluster(devices) if devices is not None else connect(
            client, scheduler, (workers or 1) if gpu else workers, resources)
        with where as c:
            if gpu:
                require_gpu_workers(c, f"the filter spec (engine={spec.engine!r}, backend={spec.backend!r}, "
                                       f"device={spec.device!r})")
            for entry in _submit(c, todo, spec, read_opts, resources):
                mf.append(manifest, entry)
                entries[entry["input"]] = entry
    return BatchResult(out, manifest, tuple(entries[j.input] for j in jobs), skipped, time.perf_counter() - t0)
