"""gpulf.batch on several GPUs (gpulf.batch._gpus, gpu_cluster, ``gpus=``, ``gpulf batch --gpus``), without a GPU.

The GPUs are fakes: an ``nvidia-smi`` script on PATH that lists three, and workers pinned to
them by CUDA_VISIBLE_DEVICES that compute on their CPU (host FFT engines). What is checked is
the machinery: which GPUs are found, one worker per GPU pinned to it, GPU tasks spread over
them, the manifest naming each job's GPU, resume, and results equal to the in-memory
``reference.filter_fft(..., linear=True)`` oracle (for the jobs, of the light field extended by
gpulf.filter's angular boundary: ``gpulf.boundary.filter_reference``). One fake-GPU cluster is shared by the module.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from gpulf import LightField, batch, design, io, reference  # noqa: E402
from gpulf.batch import _gpus  # noqa: E402
from gpulf.batch import manifest as mf  # noqa: E402
from gpulf.boundary import filter_reference  # noqa: E402
from gpulf.errors import BackendError, MissingDependencyError, ParameterError, ParameterTypeError  # noqa: E402
from gpulf.fir import kernel_support  # noqa: E402
from gpulf.pipeline import FilterSpec  # noqa: E402

PB = design.passband("hyperfan", slope1=0, slope2=1, bw=0.1)
SPEC = FilterSpec(passband=PB.to_dict(), method="frequency")
SHAPE = (3, 3, 16, 14, 3)
#: What the fake nvidia-smi lists: (index, name, uuid).
FAKE = [(0, "Fake GPU A", "GPU-0aaaaaaa-0000-4000-8000-000000000000"),
        (1, "Fake GPU B", "GPU-1bbbbbbb-1111-4111-8111-111111111111"),
        (2, "Fake GPU C", "GPU-2ccccccc-2222-4222-8222-222222222222")]
HAS_CUPY = __import__("importlib").util.find_spec("cupy") is not None


@pytest.fixture(scope="module")
def fake_bin(tmp_path_factory) -> Path:
    """A folder holding an ``nvidia-smi`` that lists the :data:`FAKE` GPUs (and one without any)."""
    folder = tmp_path_factory.mktemp("bin")
    lines = "".join(f'echo "GPU {i}: {name} (UUID: {uuid})"\n' for i, name, uuid in FAKE)
    smi = folder / "nvidia-smi"
    smi.write_text(f'#!/bin/sh\n[ "$1" = "-L" ] || exit 2\n{lines}')
    smi.chmod(0o755)
    return folder


def _env_path(folder: Path | None) -> str:
    """PATH with ``folder`` first and no other nvidia-smi (a real one would answer instead)."""
    keep = [p for p in os.environ.get("PATH", "").split(os.pathsep) if p and not (Path(p) / "nvidia-smi").exists()]
    return os.pathsep.join(([str(folder)] if folder else []) + keep)


@pytest.fixture
def fake_gpus(fake_bin, monkeypatch):
    monkeypatch.setenv("PATH", _env_path(fake_bin))
    monkeypatch.delenv("CUDA_VISIBLE_DEVICES", raising=False)


@pytest.fixture(scope="module")
def client(fake_bin):
    """Two workers pinned to fake GPUs 0 and 1 (CUDA_VISIBLE_DEVICES '0' and '1'), by gpu_cluster."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PATH", _env_path(fake_bin))  # the workers inherit it: their pinned_gpu() finds the fakes
        mp.delenv("CUDA_VISIBLE_DEVICES", raising=False)
        devices = [batch.GpuDevice(i, name, uuid, str(i)) for i, name, uuid in FAKE[:2]]
        with batch.gpu_cluster(devices) as c:
            yield c


def _inputs(folder: Path, n: int) -> list[Path]:
    rng = np.random.default_rng(11)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        p = folder / f"lf{i}.npz"
        io.write(p, LightField(rng.random(SHAPE).astype(np.float32), (rng.random(SHAPE[:4]) > 0.1).astype(np.float32)))
        paths.append(p)
    return paths


def _oracle(path) -> np.ndarray:
    lf = io.read(path)
    return filter_reference(lf.data, PB, lf.weight, support=kernel_support(PB, lf.views))  # gpulf.filter's


# --------------------------------------------------------------------------------------
# finding and choosing GPUs
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("cvd, want", [
    (None, [(0, FAKE[0][2]), (1, FAKE[1][2]), (2, FAKE[2][2])]),  # unset: all, pinned by UUID
    ("2,0", [(2, "2"), (0, "0")]),  # the caller's order and entries
    ("GPU-1bb, 2", [(1, "GPU-1bb"), (2, "2")]),  # a UUID prefix
    ("2ccc", [(2, "2ccc")]),  # a UUID prefix without GPU-
    ("1,7,0", [(1, "1")]),  # CUDA stops at the first entry that names no GPU
    ("0,0", [(0, "0")]),
    ("-1", []),
    ("", []),
])
def test_visible_gpus_as_cuda_sees_them(fake_gpus, monkeypatch, cvd, want):
    if cvd is not None:
        monkeypatch.setenv("CUDA_VISIBLE_DEVICES", cvd)
    got = batch.visible_gpus()
    assert [(d.index, d.pin) for d in got] == want
    names = {i: (name, uuid) for i, name, uuid in FAKE}
    assert all((d.name, d.uuid) == names[d.index] for d in got)


def test_select_gpus(fake_gpus, monkeypatch):
    assert [d.index for d in batch.select_gpus(2)] == [0, 1]
    assert [d.index for d in batch.select_gpus("ALL")] == [0, 1, 2]
    sub = batch.visible_gpus()[1:]
    assert batch.select_gpus(list(sub)) == sub
    for bad in (0, -1):
        with pytest.raises(ParameterError, match="at least 1"):
            batch.select_gpus(bad)
    for bad in (True, 1.5, "two", None):
        with pytest.raises(ParameterTypeError, match="gpus"):
            batch.select_gpus(bad)
    with pytest.raises(ParameterError, match=r"more GPUs than are visible: 3 \(GPU 0: Fake GPU A"):
        batch.select_gpus(4)
    with pytest.raises(ParameterError, match="empty"):
        batch.select_gpus([])
    with pytest.raises(ParameterError, match="twice"):
        batch.select_gpus([sub[0], sub[0]])
    with pytest.raises(ParameterTypeError, match="GpuDevice"):
        batch.select_gpus(["0"])
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "1")
    with pytest.raises(ParameterError, match="visible: 1 .*CUDA_VISIBLE_DEVICES is '1'"):
        batch.select_gpus(2)


@pytest.mark.skipif(HAS_CUPY, reason="cupy is installed: it may find a GPU")
def test_no_gpu_says_how_gpus_are_found(monkeypatch, tmp_path):
    monkeypatch.setenv("PATH", _env_path(None))
    monkeypatch.delenv("CUDA_VISIBLE_DEVICES", raising=False)
    assert batch.visible_gpus() == ()
    with pytest.raises(BackendError, match="no GPU is visible.*nvidia-smi is not on PATH; cupy is not installed"):
        batch.run(_inputs(tmp_path / "in", 1), tmp_path / "out", SPEC, gpus="all")
    assert not (tmp_path / "out").exists()


def test_pinned_gpu_names_the_one_gpu_it_shows(fake_gpus, monkeypatch):
    assert batch.pinned_gpu() is None
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", FAKE[2][2])
    assert batch.pinned_gpu() == {"cuda_visible_devices": FAKE[2][2], "index": 2, "name": "Fake GPU C",
                                  "uuid": FAKE[2][2]}
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "0,1")  # not pinned to one
    assert batch.pinned_gpu() == {"cuda_visible_devices": "0,1", "index": None, "name": None, "uuid": None}


def test_gpus_is_one_policy_among_the_cluster_options(fake_gpus, tmp_path, monkeypatch):
    paths = _inputs(tmp_path / "in", 1)
    out = tmp_path / "out"
    with pytest.raises(ParameterError, match="both size the local cluster"):
        batch.run(paths, out, SPEC, workers=2, gpus=2)
    with pytest.raises(ParameterError, match="does not apply with scheduler"):
        batch.run(paths, out, SPEC, scheduler="tcp://127.0.0.1:1", gpus=2)
    with pytest.raises(ParameterError, match="at least 1"):
        batch.run(paths, out, SPEC, gpus=0)
    with pytest.raises(ParameterError, match="more GPUs than are visible: 3"):
        batch.run(paths, out, SPEC, gpus=5)
    for device in ("cuda:1", "CUDA:2"):  # each worker sees its own GPU as cuda:0 only
        warp = FilterSpec(passband=PB.to_dict(), method="spatial", backend="warp", device=device)
        with pytest.raises(ParameterError, match="cuda:0"):
            batch.run(paths, out, warp, gpus=2)
    monkeypatch.setenv("GPULF_BACKEND", "warp")
    monkeypatch.setenv("GPULF_DEVICE", "cuda:1")
    with pytest.raises(ParameterError, match="cuda:0"):
        batch.run(paths, out, FilterSpec(passband=PB.to_dict(), method="spatial"), gpus=2)
    _gpus.check_pinned_device("warp", "cuda:0")  # what a pinned worker sees: accepted
    if not HAS_CUPY:  # an FFT method on the GPUs defaults to cupy, checked before anything starts
        with pytest.raises(MissingDependencyError, match=r"gpulf\[cuda\]"):
            batch.run(paths, out, SPEC, gpus=2)
    assert not out.exists()


# --------------------------------------------------------------------------------------
# the cluster: one pinned worker per GPU
# --------------------------------------------------------------------------------------
def _pins(client) -> dict[str, str]:
    return client.run(lambda: os.environ.get("CUDA_VISIBLE_DEVICES"))


def test_one_worker_per_gpu_pinned_with_one_gpu_each(client):
    info = client.scheduler_info(n_workers=-1)["workers"]
    assert sorted(_pins(client).values()) == ["0", "1"]
    assert all(w["resources"] == {"GPU": 1} and w["nthreads"] == 1 for w in info.values())
    limits = [w["memory_limit"] for w in info.values()]
    total = distributed.system.MEMORY_LIMIT
    assert all(abs(m - total / 2) <= 1 for m in limits)  # the host split between the two


def test_jobs_on_gpu_workers_record_their_gpu(client, tmp_path):
    res = batch.run(_inputs(tmp_path / "in", 4), tmp_path / "out", SPEC, client)
    pins = _pins(client)
    for e in res.entries:
        assert e["status"] == "ok", e["error"]
        np.testing.assert_allclose(io.read(e["output"]).data, _oracle(e["input"]), atol=1e-5)
        i = int(pins[e["worker"]])
        assert e["gpu"] == {"cuda_visible_devices": str(i), "index": i, "name": FAKE[i][1], "uuid": FAKE[i][2]}
    def by_input(entries):
        return sorted(entries, key=lambda e: e["input"])

    assert by_input(mf.read_manifest(tmp_path / "out" / "manifest.jsonl")) == by_input(res.entries)


@pytest.fixture(scope="module")
def lf5():
    rng = np.random.default_rng(3)
    x = rng.random((3, 4, 23, 19, 2)).astype(np.float32)
    x[1, 2, 5, 7, 0] = np.nan
    return x, rng.random((3, 4, 23, 19)).astype(np.float32)


def test_blocks_over_two_gpu_workers_equal_the_linear_reference(client, lf5, tmp_path):
    x, w = lf5
    K = (5, 7, 9, 9)

    class Recording:
        """The passband, noting in a file the CUDA_VISIBLE_DEVICES of each block's process."""

        def __init__(self, folder):
            self.folder = str(folder)

        def __call__(self, shape):
            Path(self.folder, f"{os.getpid()}-{os.environ.get('CUDA_VISIBLE_DEVICES')}").touch()
            return PB(shape)

    want, wwant = reference.filter_fft(x, PB(K), w, linear=True, return_weight=True)
    got, wgot = batch.filter_blocks(x, Recording(tmp_path), 6, client, weight=w, support=K, return_weight=True)
    np.testing.assert_allclose(got, want, atol=1e-5)
    np.testing.assert_allclose(wgot, wwant, atol=1e-5)
    assert {p.name.split("-")[1] for p in tmp_path.iterdir()} == {"0", "1"}  # blocks ran on both GPU workers


def test_gpu_engine_blocks_run_on_the_gpu_workers(client, lf5):
    """cupy is missing or finds no CUDA device here: the error comes from a worker, so the GPU
    tasks were placed (not left waiting for a resource)."""
    with pytest.raises((MissingDependencyError, BackendError), match="cupy"):
        batch.filter_blocks(lf5[0], PB, 8, client, support=(3, 3, 5, 5), engine="cupy")


def test_blocks_on_a_cluster_of_their_own(fake_gpus, lf5):
    x, w = lf5
    K = (3, 5, 7, 9)
    with pytest.raises(ParameterError, match="does not apply with client"):
        batch.filter_blocks(x, PB, 8, object(), gpus=2)
    got = batch.filter_blocks(x, PB, 8, weight=w, support=K, gpus=2, engine="scipy")
    np.testing.assert_allclose(got, reference.filter_fft(x, PB(K), w, linear=True), atol=1e-5)


# --------------------------------------------------------------------------------------
# gpulf batch --gpus, end to end
# --------------------------------------------------------------------------------------
def test_cli_gpus_all_pins_spreads_records_and_resumes(fake_bin, tmp_path):
    paths = _inputs(tmp_path / "in", 6)
    out = tmp_path / "out"
    env = {**os.environ, "PATH": _env_path(fake_bin), "CUDA_VISIBLE_DEVICES": "2,0"}
    cmd = [sys.executable, "-m", "gpulf", "batch", *map(str, paths), "--out", str(out), "--hyperfan", "0", "1",
           "--bw", "0.1", "--method", "frequency", "--engine", "scipy", "--gpus", "all"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=180, env=env)
    assert p.returncode == 0, p.stderr
    assert p.stderr.strip().endswith(f"6 ok, 0 failed (see {out.resolve()}/manifest.jsonl)")
    entries = mf.read_manifest(out / "manifest.jsonl")
    assert len(entries) == 6
    by_worker: dict[str, set] = {}
    for e in entries:
        assert e["status"] == "ok", e["error"]
        np.testing.assert_allclose(io.read(e["output"]).data, _oracle(e["input"]), atol=1e-5)
        i = e["gpu"]["index"]
        assert e["gpu"] == {"cuda_visible_devices": str(i), "index": i, "name": FAKE[i][1], "uuid": FAKE[i][2]}
        assert e["spec"]["engine"] == "scipy" and e["spec"]["memory_limit"] > 0
        by_worker.setdefault(e["worker"], set()).add(i)
    # two workers, each pinned to one of the two visible GPUs, both took jobs
    assert sorted(by_worker.values(), key=min) == [{0}, {2}]

    stamps = {f: f.stat().st_mtime_ns for f in out.iterdir()}
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    assert again.returncode == 0 and "0 ok, 0 failed, 6 skipped" in again.stderr, again.stderr
    # the memory limit and engine choose where the filter runs, not its result: a run on the
    # CPU cluster finds the same results done (and starts nothing)
    cpu_spec = FilterSpec.from_dict({**entries[0]["spec"], "engine": None, "memory_limit": None})
    cpu = batch.run(paths, out, cpu_spec)
    assert cpu.skipped == tuple(str(q.resolve()) for q in paths)
    assert {f: f.stat().st_mtime_ns for f in out.iterdir()} == stamps
    assert json.loads((out / "manifest.jsonl").read_text().splitlines()[0])["gpu"]["index"] in (0, 2)


def test_cli_gpus_usage_errors(fake_bin, tmp_path):
    (src,) = _inputs(tmp_path / "in", 1)
    env = {**os.environ, "PATH": _env_path(fake_bin)}
    env.pop("CUDA_VISIBLE_DEVICES", None)
    base = [sys.executable, "-m", "gpulf", "batch", str(src), "--out", str(tmp_path / "out"), "--hyperfan", "0", "1"]
    for extra, code, said in ((["--gpus", "2", "--workers", "2"], 2, "not allowed with argument --gpus"),
                              (["--gpus", "2", "--scheduler", "tcp://127.0.0.1:1"], 2, "not allowed with"),
                              (["--gpus", "0"], 2, "at least 1"),
                              (["--gpus", "many"], 2, "a number of GPUs or 'all'"),
                              (["--gpus", "4", "--engine", "scipy"], 2, "more GPUs than are visible: 3")):
        p = subprocess.run(base + extra, capture_output=True, text=True, timeout=60, env=env)
        assert p.returncode == code and said in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert not (tmp_path / "out").exists()
