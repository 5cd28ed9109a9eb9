"""Dask distributed, imported lazily: the clients and clusters that :mod:`gpulf.batch` runs on."""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import types
from collections.abc import Iterator, Sequence
from typing import Any

from .. import _checks
from ..errors import BackendError, ParameterError, ParameterTypeError, ResourceError, missing_extra
from ._gpus import GpuDevice, select_gpus

#: The worker resource a GPU task asks for (``dask worker --resources GPU=1``).
GPU = "GPU"


def import_distributed(purpose: str = "gpulf.batch"):
    """``distributed`` (with ``dask.array``), or :class:`~gpulf.errors.MissingDependencyError`
    naming the ``dask`` extra."""
    try:
        import dask.array  # noqa: F401  (filter_blocks needs it; import errors surface here)
        import distributed
    except ImportError:
        raise missing_extra("distributed", "dask", purpose) from None
    return distributed


#: Seconds the GPU workers of :func:`gpu_cluster` get to start.
_START_TIMEOUT_S = 180


def check_target(client: Any, scheduler: str | None, workers: int | None, gpus=None) -> int | None:
    """Validate the choice of where to run (before anything starts); return ``workers``.

    ``workers`` and ``gpus`` each size the local cluster gpulf starts (``gpus``: one worker
    per GPU, :func:`gpu_cluster`): at most one of them, and neither with ``client`` or
    ``scheduler``, whose cluster has its own workers."""
    if client is not None and scheduler is not None:
        raise ParameterError("give at most one of client and scheduler (an address such as tcp://host:8786)")
    if scheduler is not None and (not isinstance(scheduler, str) or not scheduler.strip()):
        raise ParameterTypeError(f"scheduler must be an address string such as 'tcp://host:8786', got {scheduler!r}")
    if workers is not None:
        workers = _checks.number("workers", workers, lo=1, integer=True)
        if gpus is not None:
            raise ParameterError(f"workers={workers} and gpus={gpus!r} both size the local cluster: give one "
                                 "(gpus starts one worker per GPU)")
    sized = next(((k, v) for k, v in (("workers", workers), ("gpus", gpus)) if v is not None), None)
    if sized is not None and (client is not None or scheduler is not None):
        raise ParameterError(
            f"{sized[0]}={sized[1]!r} sizes the local cluster gpulf starts; it does not apply with "
            f"{'client' if client is not None else 'scheduler'} given (that cluster has its own workers)"
        )
    if client is not None:
        distributed = import_distributed()
        if not isinstance(client, distributed.Client):
            raise ParameterTypeError(f"client must be a distributed.Client, got {type(client).__name__}")
    return workers


@contextlib.contextmanager
def _main_not_reimported() -> Iterator[None]:
    """Keep spawned worker processes from re-running the caller's script.

    ``multiprocessing``'s spawn start method re-executes a ``__main__`` run from a file in
    every child, so a script that calls :func:`gpulf.batch.run` at top level (no
    ``if __name__ == "__main__"`` guard) would start clusters recursively. The workers only
    ever run gpulf's own functions, so they need nothing from ``__main__``: while the cluster
    lives (its nannies also respawn killed workers), ``sys.modules["__main__"]`` is a stand-in
    without a file. ``python -m pkg`` and interactive sessions are never re-run and are left
    alone.
    """
    main = sys.modules.get("__main__")
    spec_name = getattr(getattr(main, "__spec__", None), "name", None)
    if main is None or spec_name is not None or getattr(main, "__file__", None) is None:
        yield
        return
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        yield
    finally:
        sys.modules["__main__"] = main


@contextlib.contextmanager
def gpu_cluster(gpus: int | str | Sequence[GpuDevice] = "all") -> Iterator[Any]:
    """A :class:`distributed.Client` on a new local cluster of one worker per GPU, closed on exit.

    A :class:`distributed.LocalCluster` of one worker process per GPU that ``gpus`` selects
    (:func:`gpulf.batch.select_gpus`: a count, ``"all"`` or devices from
    :func:`gpulf.batch.visible_gpus`), each with one thread, offering one unit of the
    resource ``GPU`` and pinned to its GPU by ``CUDA_VISIBLE_DEVICES`` in its process (its
    nanny's environment, so a worker restarted after a crash keeps its GPU): inside a worker
    the GPU is CUDA device 0 (cupy device 0, warp ``cuda:0``). The host's memory is split
    evenly among the workers (Dask's per-worker memory limit, as LocalCluster does). The
    workers read their inputs themselves, by path. Started and ready on entry.

    Raises
    ------
    ParameterError, ParameterTypeError, BackendError
        As :func:`gpulf.batch.select_gpus`, before anything starts.
    """
    devices = select_gpus(gpus)
    distributed = import_distributed("gpulf.batch.gpu_cluster")
    n = len(devices)
    with _main_not_reimported(), distributed.LocalCluster(
        n_workers=0, threads_per_worker=1, processes=True, dashboard_address=":0", silence_logs=logging.ERROR,
        resources={GPU: 1}, memory_limit=1 / n,
    ) as cluster:
        # LocalCluster starts workers alike; each GPU's worker differs in its environment only
        options = cluster.new_spec["options"]
        cluster.worker_spec.update({
            f"gpu{i}": {"cls": cluster.new_spec["cls"], "options": {**options, "env": {"CUDA_VISIBLE_DEVICES": d.pin}}}
            for i, d in enumerate(devices)
        })
        cluster.scale(n)
        with distributed.Client(cluster) as c:
            try:
                c.wait_for_workers(n, timeout=_START_TIMEOUT_S)
            except TimeoutError:
                raise BackendError(f"the {n} GPU workers did not all start within {_START_TIMEOUT_S} s") from None
            yield c


@contextlib.contextmanager
def connect(client=None, scheduler: str | None = None, workers: int | None = None,
            resources: dict | None = None) -> Iterator[Any]:
    """A :class:`distributed.Client`: ``client`` itself, one connected to ``scheduler``, or one
    on a new :class:`distributed.LocalCluster` (``workers`` processes, default the core
    count, one thread each, every worker declaring ``resources``) closed on exit."""
    if client is not None:
        yield client
        return
    distributed = import_distributed()
    if scheduler is not None:
        try:
            c = distributed.Client(scheduler, timeout="30s")
        except (OSError, TimeoutError) as exc:
            raise BackendError(f"cannot connect to the Dask scheduler at {scheduler!r}: {exc}") from None
        with c:
            yield c
        return
    with _main_not_reimported(), distributed.LocalCluster(
        n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
        dashboard_address=":0", silence_logs=logging.ERROR, resources=resources,
    ) as cluster, distributed.Client(cluster) as c:
        yield c


def resource_total(client, name: str) -> float:
    """How much of a resource the cluster's workers declare now, summed."""
    info = client.scheduler_info(n_workers=-1)
    return float(sum(w.get("resources", {}).get(name, 0) for w in info.get("workers", {}).values()))


def require_gpu_workers(client, what: str) -> None:
    """Refuse, before any work, to send GPU tasks to a cluster none of whose workers offers a
    ``GPU`` resource (they would wait forever); ``what`` says what computes on a GPU."""
    if client.scheduler_info(n_workers=-1).get("workers") and resource_total(client, GPU) < 1:
        raise ResourceError(
            f"{what} computes on a GPU but no worker of the cluster declares a {GPU!r} resource: start one "
            f"worker per GPU with 'dask worker ADDRESS --resources {GPU}=1', or use gpus=N (gpulf batch --gpus N)"
        )
