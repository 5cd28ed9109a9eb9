"""gpulf.batch and ``gpulf batch``: many light fields on Dask workers, and one block-parallel.

Outputs are checked against independent oracles: ``reference.filter_fft(..., linear=True)`` (the
block-parallel filter), of the light field extended by gpulf.filter's angular boundary for the jobs
(``gpulf.boundary.filter_reference``),
computed in this process. One 2-worker LocalCluster is shared by the module.
"""

from __future__ import annotations

import json
import logging
import os
import re
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from gpulf import LightField, batch, design, io, reference  # noqa: E402
from gpulf.batch import manifest as mf  # noqa: E402
from gpulf.boundary import filter_reference  # noqa: E402
from gpulf.errors import (  # noqa: E402
    InputFileNotFoundError, MissingDependencyError, ParameterError, ParameterTypeError, ResourceError,
)
from gpulf.fir import kernel_support  # noqa: E402
from gpulf.pipeline import FilterSpec  # noqa: E402

PB = design.passband("hyperfan", slope1=0, slope2=1, bw=0.1)
SPEC = FilterSpec(passband=PB.to_dict(), method="frequency")
SHAPE = (3, 3, 16, 14, 3)


@pytest.fixture(scope="module")
def client():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
                                  silence_logs=logging.ERROR) as cluster, distributed.Client(cluster) as c:
        yield c


def _inputs(folder: Path, n: int, corrupt: bool = False) -> list[Path]:
    rng = np.random.default_rng(7)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        p = folder / f"lf{i}.npz"
        w = (rng.random(SHAPE[:4]) > 0.1).astype(np.float32)
        io.write(p, LightField(rng.random(SHAPE).astype(np.float32), w))
        paths.append(p)
    if corrupt:
        bad = folder / "corrupt.npz"
        bad.write_bytes(paths[0].read_bytes()[:300])  # a truncated archive
        paths.insert(2, bad)
    return paths


def _oracle(path: Path) -> np.ndarray:
    lf = io.read(path)
    return filter_reference(lf.data, PB, lf.weight, support=kernel_support(PB, lf.views))


def _check_outputs(result_entries, corrupt: Path | None = None):
    for e in result_entries:
        if corrupt is not None and e["input"] == str(corrupt.resolve()):
            assert e["status"] == "error" and e["error"].startswith("FormatError")
            assert not Path(e["output"]).exists()
            continue
        assert e["status"] == "ok", e["error"]
        np.testing.assert_allclose(io.read(e["output"]).data, _oracle(Path(e["input"])), atol=1e-5)


# --------------------------------------------------------------------------------------
# the batch
# --------------------------------------------------------------------------------------
def test_cli_six_inputs_one_corrupt_on_two_workers(tmp_path):
    paths = _inputs(tmp_path / "in", 5, corrupt=True)
    out = tmp_path / "out"
    p = subprocess.run([sys.executable, "-m", "gpulf", "batch", *map(str, paths), "--out", str(out),
                        "--hyperfan", "0", "1", "--bw", "0.1", "--method", "frequency", "--workers", "2", "--png"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 1, p.stderr
    lines = p.stderr.strip().splitlines()
    assert re.fullmatch(rf"5 ok, 1 failed \(see {re.escape(str(out.resolve()))}/manifest\.jsonl\)", lines[-1]), p.stderr
    assert any("corrupt.npz: FormatError" in line for line in lines[:-1])
    entries = mf.read_manifest(out / "manifest.jsonl")
    assert len(entries) == 6 and sorted(e["input"] for e in entries) == sorted(str(q.resolve()) for q in paths)
    _check_outputs(entries, corrupt=paths[2])
    ok = [e for e in entries if e["status"] == "ok"]
    assert len({e["worker"] for e in ok}) == 2  # both worker processes took jobs
    for e in ok:
        assert Path(e["png"]).stat().st_size > 0 and e["spec"]["method"] == "frequency"
        assert e["gpu"] is None  # the workers offer no GPU
        assert e["params"]["passband"] == e["spec"]["passband"] and e["params"]["method"] == "frequency"
        assert {"read_s", "tune_s", "filter_s", "write_s", "png_s", "total_s"} <= set(e["timings"])
        assert Path(e["output"]).name == batch.output_name(e["input"], e["spec"], e["read"]) + ".npz"
        assert Path(e["png"]).name == Path(e["output"]).with_suffix(".png").name


def test_worker_killed_mid_batch_then_resume_does_nothing(client, tmp_path):
    paths = _inputs(tmp_path / "in", 4)
    out = tmp_path / "out"
    marker = tmp_path / "killed"

    class KillOnce(distributed.WorkerPlugin):
        """SIGKILLs its worker process as the first batch task starts executing anywhere."""

        name = "gpulf-test-kill-once"

        def __init__(self, path):
            self.path = str(path)

        def transition(self, key, start, finish, **kwargs):
            if finish == "executing" and "gpulf-batch" in str(key):
                try:
                    os.close(os.open(self.path, os.O_CREAT | os.O_EXCL))
                except FileExistsError:
                    return
                os.kill(os.getpid(), signal.SIGKILL)

    client.register_plugin(KillOnce(marker))
    try:
        res = batch.run(paths, out, SPEC, client)
    finally:
        client.unregister_worker_plugin(KillOnce.name)
    assert marker.exists()  # a worker did die mid-batch
    assert (res.ok, res.failed, res.skipped) == (4, 0, ())
    _check_outputs(res.entries)
    client.wait_for_workers(2, timeout=30)  # the nanny brings the killed worker back

    files = sorted(out.iterdir())
    stamps = {f: f.stat().st_mtime_ns for f in files}
    again = batch.run(paths, out, SPEC, client)
    assert (again.ok, again.failed, len(again.skipped)) == (0, 0, 4)
    assert again.entries == res.entries and "4 skipped" in again.summary()
    assert sorted(out.iterdir()) == files and {f: f.stat().st_mtime_ns for f in files} == stamps


def test_resume_redoes_changed_spec_missing_output_and_failures(client, tmp_path):
    paths = _inputs(tmp_path / "in", 3)
    out = tmp_path / "out"
    first = batch.run(paths, out, SPEC, client)
    assert first.ok == 3
    os.unlink(first.entries[0]["output"])
    with open(out / "manifest.jsonl", "a") as f:
        f.write('{"format": "gpulf.batch", "status": "ok", "inp')  # a line cut off by a crash
    second = batch.run(paths, out, SPEC, client)
    assert second.ok == 1 and second.skipped == tuple(str(p.resolve()) for p in paths[1:])
    assert len(mf.read_manifest(out / "manifest.jsonl")) == 4  # the fragment ignored, a fresh line after it
    other = FilterSpec(passband=PB.to_dict(), method="hybrid")
    assert batch.run(paths, out, other, client).ok == 3  # another spec: all again
    forced = batch.run(paths, out, other, scheduler=client.scheduler.address, force=True)  # a running scheduler
    assert forced.ok == 3 and {e["worker"] for e in forced.entries} <= set(client.scheduler_info()["workers"])
    assert batch.run(paths, out, other, client).ok == 0


def test_auto_tuning_per_input_records_the_tuned_parameters(client, tmp_path):
    from gpulf.pipeline import run as run_in_process

    src = tmp_path / "noisy.npz"
    lf = LightField(np.random.default_rng(5).random((7, 7, 24, 24, 1)).astype(np.float32))
    io.write(src, lf)
    spec = FilterSpec(auto="hyperfan", fixed={"slope1": 0, "slope2": 1}, method="frequency")
    (entry,) = batch.run([src], tmp_path / "out", spec, client).entries
    want, record = run_in_process(lf, spec)
    assert entry["status"] == "ok"
    assert entry["params"]["tuned"]["params"] == mf.normalised(record["tuned"]["params"])
    assert entry["params"]["passband"] == mf.normalised(record["passband"])
    np.testing.assert_allclose(io.read(entry["output"]).data, want.data, atol=1e-6)


def test_guardless_script_starts_its_own_cluster(tmp_path):
    paths = _inputs(tmp_path / "in", 2)
    script = tmp_path / "script.py"
    script.write_text(textwrap.dedent(f"""
        import gpulf.batch
        from gpulf.pipeline import FilterSpec
        res = gpulf.batch.run({[str(p) for p in paths]!r}, {str(tmp_path / "out")!r},
                              FilterSpec.from_dict({SPEC.to_dict()!r}), workers=1)
        print(res.summary())
    """))
    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert p.returncode == 0 and p.stdout.count("2 ok, 0 failed") == 1, p.stdout + p.stderr
    _check_outputs(mf.read_manifest(tmp_path / "out" / "manifest.jsonl"))


def test_validation_before_anything_starts(tmp_path, monkeypatch):
    paths = _inputs(tmp_path / "in", 1)
    with pytest.raises(InputFileNotFoundError, match="nope.npz"):
        batch.run([paths[0], tmp_path / "nope.npz"], tmp_path / "out", SPEC)
    with pytest.raises(ParameterError, match="given twice"):
        batch.run([paths[0], tmp_path / "in" / ".." / "in" / "lf0.npz"], tmp_path / "out", SPEC)
    with pytest.raises(ParameterError, match="empty"):
        batch.run([], tmp_path / "out", SPEC)
    (tmp_path / "file").write_text("x")
    with pytest.raises(ParameterError, match="not a folder"):
        batch.run(paths, tmp_path / "file", SPEC)
    with pytest.raises(ParameterTypeError, match="filter_spec"):
        batch.run(paths, tmp_path / "out", "hyperfan")
    with pytest.raises(ParameterTypeError, match="colour"):
        batch.run(paths, tmp_path / "out", {"passband": PB.to_dict(), "colour": 1})
    with pytest.raises(ParameterError, match="workers"):
        batch.run(paths, tmp_path / "out", SPEC, workers=0)
    with pytest.raises(ParameterError, match="at most one"):
        batch.run(paths, tmp_path / "out", SPEC, client=object(), scheduler="tcp://x:1")
    with pytest.raises(ParameterTypeError, match="client"):
        batch.run(paths, tmp_path / "out", SPEC, client=object())
    monkeypatch.setitem(sys.modules, "distributed", None)  # as if the extra were not installed
    with pytest.raises(MissingDependencyError, match=r"gpulf\[dask\]"):
        batch.run(paths, tmp_path / "out2", SPEC)
    assert not (tmp_path / "out" / "manifest.jsonl").exists()


def test_output_names_are_stem_and_a_hash_of_path_and_result_options(tmp_path):
    a, b = tmp_path / "a" / "scene.npz", tmp_path / "b" / "scene.npz"
    for p in (a, b):
        p.parent.mkdir()
        p.write_bytes(b"")
    na, nb = batch.output_name(a, SPEC), batch.output_name(b, SPEC)
    assert na.startswith("scene-") and nb.startswith("scene-") and na != nb
    assert batch.output_name(tmp_path / "a" / ".." / "a" / "scene.npz", SPEC) == na
    assert batch.output_name(tmp_path / "a", SPEC).startswith("a-")
    d = SPEC.to_dict()
    other_bw = {**d, "passband": {**d["passband"], "bw": 0.035}}
    # every option that shapes the result names another file ...
    for changed in (other_bw, {**d, "method": "circular"}, {**d, "clamp": False}, {**d, "taps": 0.5},
                    {**d, "backscatter": "after"}):
        assert batch.output_name(a, changed) != na, changed
    assert batch.output_name(a, SPEC, {"pattern": "v_{t}_{s}.png"}) != na
    # ... the resources choose only where and how fast: the same name
    for same in ({**d, "memory_limit": "1GiB"}, {**d, "backend": "numpy"}, {**d, "engine": "numpy"}):
        assert batch.output_name(a, same) == na, same
    assert batch.output_name(a, FilterSpec.from_dict(d)) == batch.output_name(a, d)


def test_other_options_write_beside_earlier_results_and_the_manifest_stays_true(client, tmp_path):
    """The issue's reproduction: --bw 0.05, then --bw 0.035, each with --png: two results, each
    entry's file (and PNG) the filter its entry names; a resource-only change is skipped; an input
    rewritten since is filtered again under its name, and a PNG not asked for then goes."""
    (src,) = _inputs(tmp_path / "in", 1)
    out = tmp_path / "out"

    def spec(bw, **kw):
        return FilterSpec(passband=design.passband("hyperfan", slope1=0, slope2=1, bw=bw).to_dict(),
                          method="frequency", **kw)

    def check(entry, lf):
        pb = design.Passband.from_dict(entry["spec"]["passband"])
        want = filter_reference(lf.data, pb, lf.weight, support=kernel_support(pb, lf.views))
        np.testing.assert_allclose(io.read(entry["output"]).data, want, atol=1e-5)
        if entry["png"] is not None:
            ref = tmp_path / "ref.png"
            io.write_image(ref, io.read(entry["output"]).view())
            assert Path(entry["png"]).read_bytes() == ref.read_bytes()

    e1 = batch.run([src], out, spec(0.05), client, png=True).entries[0]
    e2 = batch.run([src], out, spec(0.035), client, png=True).entries[0]
    assert e1["output"] != e2["output"] and e1["png"] != e2["png"]
    assert Path(e1["png"]).read_bytes() != Path(e2["png"]).read_bytes()
    old = io.read(src)
    for e in mf.read_manifest(out / "manifest.jsonl"):
        check(e, old)
    again = batch.run([src], out, spec(0.035, memory_limit="1GiB"), client, png=True)
    assert again.skipped == (str(src.resolve()),) and again.entries[0] == e2
    io.write(src, LightField(np.random.default_rng(8).random(SHAPE).astype(np.float32)))
    e3 = batch.run([src], out, spec(0.035), client).entries[0]
    assert e3["output"] == e2["output"] and e3["png"] is None and not Path(e2["png"]).exists()
    check(e3, io.read(src))
    check(e1, old)  # the other result is untouched and still what its entry says
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [Path(e1["output"]).name, Path(e1["png"]).name, Path(e2["output"]).name, "manifest.jsonl"])


def test_output_folder_must_not_be_an_input_folder(tmp_path):
    views = tmp_path / "views"
    views.mkdir()
    for t in range(2):
        for s in range(2):
            io.write_image(views / f"v_{t}_{s}.png", np.full((4, 5), 0.5))
    with pytest.raises(ParameterError, match="input folder"):
        batch.run([views], views, SPEC)
    assert sorted(p.name for p in views.iterdir()) == [f"v_{t}_{s}.png" for t in range(2) for s in range(2)]


def test_cli_parses_every_filter_option_as_gpulf_filter_does():
    from gpulf.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command").choices

    def options(name):
        return {a.dest: (tuple(a.option_strings), type(a), a.nargs, a.const, a.default, a.type, a.choices)
                for a in sub[name]._actions if a.option_strings and a.dest not in ("help", "view")}

    filt, bat = options("filter"), options("batch")
    assert {d: bat.get(d) for d in filt} == filt


# --------------------------------------------------------------------------------------
# GPU resources
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("spec, want", [
    (dict(method="spatial", backend="warp", device="cuda:0"), True),
    (dict(method="auto", backend="warp", device="CUDA:1"), True),
    (dict(method="spatial", backend="warp", device="cpu"), False),
    (dict(method="frequency", backend="warp", device="cuda:0"), False),  # the FFT method ignores backends
    (dict(method="spatial", backend="numpy"), False),
    (dict(method="spatial"), False),
    (dict(method="hybrid", engine="cupy"), True),
    (dict(method="frequency", engine="scipy"), False),
    (dict(method="spatial", backend="opencl", device="NVIDIA"), True),  # by the probe below
    (dict(method="spatial", backend="opencl", device="pthread"), False),
])
def test_needs_gpu_rule(spec, want):
    def probe(backend, device):
        return backend == "opencl" and device == "NVIDIA"

    assert batch.needs_gpu({"passband": PB.to_dict(), **spec}, probe=probe) is want


def test_gpu_jobs_run_only_on_workers_with_the_resource(tmp_path):
    from distributed import Scheduler, SpecCluster, Worker

    paths = _inputs(tmp_path / "in", 4)
    gpu_spec = FilterSpec(passband=PB.to_dict(), method="spatial", backend="warp", device="cuda:0")
    workers = {"cpu": {"cls": Worker, "options": {"nthreads": 2}},
               "gpu": {"cls": Worker, "options": {"nthreads": 2, "resources": {"GPU": 1}}}}
    with SpecCluster(workers=workers, scheduler={"cls": Scheduler, "options": {"dashboard_address": ":0"}},
                     silence_logs=logging.ERROR) as cluster, distributed.Client(cluster) as c:
        gpu_worker = next(a for a, w in c.scheduler_info()["workers"].items() if w["resources"].get("GPU"))
        res = batch.run(paths, tmp_path / "out", gpu_spec, c)
        cpu = batch.run(paths, tmp_path / "out-cpu", SPEC, c)
    # warp may be missing here, or find no CUDA: jobs may fail, but all ran on the GPU worker
    assert {e["worker"] for e in res.entries} == {gpu_worker}
    assert len({e["worker"] for e in cpu.entries}) == 2


def test_gpu_spec_without_gpu_workers_is_refused(client, tmp_path):
    gpu_spec = FilterSpec(passband=PB.to_dict(), method="spatial", backend="warp", device="cuda:0")
    with pytest.raises(ResourceError, match="GPU=1"):
        batch.run(_inputs(tmp_path / "in", 1), tmp_path / "out", gpu_spec, client)


# --------------------------------------------------------------------------------------
# block-parallel
# --------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def lf5():
    rng = np.random.default_rng(3)
    x = rng.random((3, 4, 23, 19, 2)).astype(np.float32)
    x[1, 2, 5, 7, 0] = np.nan  # weight 0 there, as the reference does
    w = rng.random((3, 4, 23, 19)).astype(np.float32)
    return x, w


@pytest.mark.parametrize("block", [3, 7, (5, 11), (23, 19), 64])
def test_blocks_equal_the_linear_reference(lf5, block):
    x, w = lf5
    K = (5, 7, 9, 9)  # halo 4: block 3 is narrower than it, 7 and 5x11 do not divide 23x19
    want, wwant = reference.filter_fft(x, PB(K), w, linear=True, return_weight=True)
    got, wgot = batch.filter_blocks(x, PB, block, weight=w, support=K, return_weight=True)
    np.testing.assert_allclose(got, want, atol=1e-5)
    np.testing.assert_allclose(wgot, wwant, atol=1e-5)


def test_blocks_default_support_4d_and_unclamped(lf5):
    x = lf5[0][..., 0]
    want = reference.filter_fft(x, PB(kernel_support(PB, x.shape[:2])), linear=True, clamp=False)
    got = batch.filter_blocks(x, PB, 8, clamp=False)
    assert got.shape == x.shape
    np.testing.assert_allclose(got, want, atol=1e-5)


def test_blocks_on_the_cluster_from_npy_to_npy(client, lf5, tmp_path):
    x, w = lf5
    src = tmp_path / "in.npy"
    with io.atomic_npy(src, x.shape) as mm:
        mm[...] = np.nan_to_num(x, nan=0.5)
    with io.atomic_npy(io.weight_path(src), w.shape) as mm:
        mm[...] = w
    K = (5, 7, 11, 9)
    want, wwant = reference.filter_fft(np.nan_to_num(x, nan=0.5), PB(K), w, linear=True, return_weight=True)
    got = batch.filter_blocks(src, PB, (6, 5), client, support=K, out=tmp_path / "out.npy")
    assert isinstance(got, np.memmap) and not list(tmp_path.glob(".out.npy*"))
    np.testing.assert_allclose(got, want, atol=1e-5)
    # a LightField in, a LightField out: the filtered samples and weight, the input's metadata
    lf = io.read(src)
    res = batch.filter_blocks(lf, PB, 10, client, support=K)
    assert isinstance(res, LightField) and res.meta == lf.meta
    np.testing.assert_allclose(res.data, want, atol=1e-5)
    np.testing.assert_allclose(res.weight, wwant, atol=1e-5)


def test_gpu_engine_blocks_without_gpu_workers_are_refused(client, lf5):
    with pytest.raises(ResourceError, match="GPU=1"):
        batch.filter_blocks(lf5[0], PB, 8, client, support=(3, 3, 5, 5), engine="cupy")


def test_blocks_validation(lf5):
    x, w = lf5
    with pytest.raises(ParameterError, match="block"):
        batch.filter_blocks(x, PB, 0)
    with pytest.raises(ParameterError, match="weight"):
        batch.filter_blocks(x, PB, 8, weight=w[:, :, :3])
    with pytest.raises(ParameterTypeError, match="builder"):
        batch.filter_blocks(x, "hyperfan", 8)
    with pytest.raises(ParameterError, match="out"):
        batch.filter_blocks(x, PB, 8, support=(3, 3, 3, 3), out="x.npz")
    with pytest.raises(ParameterError, match="engine"):
        batch.filter_blocks(x, PB, 8, engine="fftw")


def test_manifest_lines_survive_a_cut(tmp_path):
    path = tmp_path / "m.jsonl"
    entry = {k: None for k in mf.REQUIRED} | {"format": mf.FORMAT, "input": "a", "status": "ok"}
    mf.append(path, entry)
    path.write_text(path.read_text() + json.dumps(entry)[:20])
    mf.append(path, entry | {"input": "b"})
    assert [e["input"] for e in mf.read_manifest(path)] == ["a", "b"]
    assert mf.read_manifest(tmp_path / "none.jsonl") == []


def test_a_png_that_fails_takes_the_earlier_png_with_it(tmp_path, monkeypatch):
    """In the job itself: the new .npz is written, its PNG is not (a full disk, say): the PNG
    left from an earlier run of that name would show another result, so it goes too."""
    from gpulf.batch import jobs

    (src,) = _inputs(tmp_path / "in", 1)
    out = tmp_path / "out"
    out.mkdir()
    name = batch.output_name(src, SPEC)
    job = jobs._Job(str(src.resolve()), str(out / f"{name}.npz"), str(out / f"{name}.png"), jobs.input_stamp(src))
    (out / f"{name}.png").write_bytes(b"an earlier result's view")

    def full(npz, png):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(jobs, "_write_png", full)
    entry = jobs._job(job, SPEC, {})
    assert entry["status"] == "error" and "No space left" in entry["error"]
    assert sorted(p.name for p in out.iterdir()) == [f"{name}.npz"]
