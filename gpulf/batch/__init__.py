"""Beyond one machine: batch and block-parallel filtering on Dask distributed (extra ``gpulf[dask]``).

- :func:`run` filters many light fields, one :func:`gpulf.pipeline.process` job per input on
  the workers of a Dask cluster (a local one by default), resumably, with a JSON-lines
  manifest (:mod:`gpulf.batch.manifest`); ``gpulf batch`` is its command line.
- :func:`filter_blocks` filters one light field as parallel (v, u) blocks with a halo
  (``dask.array.map_overlap``), equal to the in-memory linear filter.
- :func:`needs_gpu` is the rule by which a job asks for a worker's ``GPU`` resource.
- :func:`gpu_cluster` starts a local cluster of one worker per GPU, each pinned to its GPU
  (``run(..., gpus=N)``, ``filter_blocks(..., gpus=N)`` and ``gpulf batch --gpus N`` use it);
  :func:`visible_gpus` lists the GPUs it can use, :func:`select_gpus` picks them and
  :func:`pinned_gpu` says which one a worker process has.

Dask is imported only when a function needs it.
"""

from ._cluster import gpu_cluster
from ._gpus import GPU_ENGINES, GpuDevice, pinned_gpu, select_gpus, visible_gpus
from .blocks import filter_blocks
from .jobs import BatchResult, needs_gpu, output_name, run
from .manifest import MANIFEST_NAME, read_manifest

__all__ = ["run", "BatchResult", "filter_blocks", "needs_gpu", "output_name", "read_manifest", "MANIFEST_NAME",
           "GPU_ENGINES", "gpu_cluster", "GpuDevice", "visible_gpus", "select_gpus", "pinned_gpu"]
