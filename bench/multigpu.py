"""Several GPUs of one host: ``gpulf batch`` throughput on 1, 2 and 4 GPUs, and one large light
field split across them by ``gpulf.batch.filter_blocks``.

For each GPU count N (``--gpus``, default 1 2 4; those above the visible GPUs are left out,
1 is the baseline), on one local cluster of one worker per GPU (:func:`gpulf.batch.gpu_cluster`:
each worker pinned to its GPU by CUDA_VISIBLE_DEVICES, offering GPU=1), started and warmed up
(CUDA, cupy and the FFT plans: N small jobs and one small block run) before any clock starts:

- batch: ``--per-gpu`` x max(N) light fields of ``--shape`` (default 17x17x512x512x3,
  float32 ``.npy`` inputs, random), the hyperfan of ``PASSBAND`` through ``--method``
  (default hybrid) on the cupy engine, by ``gpulf.batch.run`` on that cluster: the spec
  ``gpulf batch --gpus N`` runs (engine cupy, memory limit 80 % of the available memory / N);
  the time is from submit to the last manifest line. Throughput = light fields / s; the
  speed-up is the ratio to the 1-GPU throughput of the same run, the efficiency speed-up / N.
  Per-job read, filter and write times are the medians of the manifest's timings.
- blocks: one ``--big`` light field (default 17x17x1024x1024x3, a ``.npy`` memmap) through
  ``filter_blocks(..., engine="cupy", out=...npy)`` in ``--block`` pixel blocks (default
  256: 16 blocks), the tiles read from the file and the output written by the workers.
  Also the in-process ``gpulf.hybrid.filter`` on the cupy engine (one GPU, its planner's
  block), as a reference time.

Every result is compared with the 1-GPU result of the same run (max abs difference; the
tests check the code against the FFT oracle). The speed-up targets of issue 15 (1.8x on 2
GPUs, 3.4x on 4) are reported as met or not. Disk: the inputs, one run's outputs and two
big outputs at a time under ``--scratch`` (about 40 GB at the defaults on 4 GPUs).

On a machine with fewer than 2 GPUs it says so and exits with status 0 having measured
nothing (status 1 where there are GPUs but no cupy). ``--cpu-check`` runs the same code small
on CPU workers posing as GPUs (pinned to CUDA_VISIBLE_DEVICES 0, 1 with GPU=1, the scipy
engine instead of cupy, so the tasks do not ask for the GPU resource): a check that the
script works, written as ``multigpu-cpu-check-<machine>``, never a measurement of GPUs.

Writes ``bench/results/multigpu-<machine>.csv``, ``.json`` and ``.md`` (``multigpu-batch-`` with
``--no-blocks``, ``multigpu-blocks-`` with ``--no-batch``: the two halves for machines that
limit one command's time); prints the table.
"""

from __future__ import annotations

import importlib.util
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from _common import RESULTS, RunClock, machine, parser, write_results  # noqa: E402

from gpulf import batch, design, hybrid, io  # noqa: E402
from gpulf.errors import BackendError  # noqa: E402
from gpulf.fir import kernel_support  # noqa: E402
from gpulf.pipeline import FilterSpec  # noqa: E402
from gpulf.planner import limit_bytes  # noqa: E402

PASSBAND = design.passband("hyperfan", slope1=0.0, slope2=2.0, bw=0.035)
#: Issue 15's speed-up targets against 1 GPU.
TARGETS = {2: 1.8, 4: 3.4}
#: --cpu-check sizes: small enough for a 2-core machine.
CHECK = {"shape": (5, 5, 48, 48, 3), "big": (5, 5, 96, 96, 3), "block": 32, "per_gpu": 2, "gpus": [1, 2]}
WARM_SHAPE = (17, 17, 64, 64, 3)


def _write_npy(path: Path, shape, seed: int) -> Path:
    rng = np.random.default_rng(seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    with io.atomic_npy(path, shape) as mm:
        for t in range(shape[0]):
            mm[t] = rng.random(shape[1:], dtype=np.float32)
    return path


def _max_diff(a, b) -> float:
    """Largest |a - b| of two arrays (memmaps compared one camera row at a time)."""
    return max(float(np.abs(np.asarray(a[t]) - np.asarray(b[t])).max()) for t in range(a.shape[0]))


def _gpu_label(entry: dict) -> str:
    """The GPU a job ran on, from its manifest entry: nvidia-smi's index, else its pin."""
    gpu = entry["gpu"] or {}
    return str(gpu["index"]) if gpu.get("index") is not None else str(gpu.get("cuda_visible_devices"))


def _median(entries, key: str) -> float:
    return statistics.median(e["timings"][key] for e in entries)


class Bench:
    def __init__(self, args, scratch: Path, clock: RunClock):
        self.args, self.scratch, self.clock = args, scratch, clock
        self.engine = "scipy" if args.cpu_check else "cupy"
        self.K = kernel_support(PASSBAND, tuple(args.shape[:2]))
        self.inputs = [_write_npy(scratch / "in" / f"lf{i:02d}.npy", tuple(args.shape), i)
                       for i in range(args.per_gpu * max(args.gpus))]
        self.warm_inputs = [_write_npy(scratch / "warm" / f"w{i}.npy", WARM_SHAPE if not args.cpu_check
                                       else tuple(args.shape), 1000 + i) for i in range(max(args.gpus))]
        self.big = _write_npy(scratch / "big.npy", tuple(args.big), 2000) if not args.no_blocks else None
        self.ref_lf: np.ndarray | None = None  # the 1-GPU result of the first batch input
        self.ref_big: Path | None = None
        clock.log(f"inputs written: {len(self.inputs)} x {'x'.join(map(str, args.shape))}"
                  + ("" if self.big is None else f", 1 x {'x'.join(map(str, args.big))}"))

    def spec(self, n: int) -> FilterSpec:
        # what run(gpus=n) gives a spec without engine or memory limit
        return FilterSpec(passband=PASSBAND.to_dict(), method=self.args.method, engine=self.engine,
                          memory_limit=limit_bytes() // n)

    def warm_up(self, client, n: int) -> None:
        res = batch.run(self.warm_inputs[:n], self.scratch / f"warm-out-{n}", self.spec(n), client, force=True)
        if res.failed:
            raise RuntimeError(f"warm-up job failed: {res.failures[0]['error']}")
        if self.big is not None:
            small = self.args.big[:2] + [min(self.args.big[2], 2 * self.args.block)] * 2 + self.args.big[4:]
            src = _write_npy(self.scratch / "warm-big.npy", tuple(small), 3000)
            batch.filter_blocks(src, PASSBAND, self.args.block, client, support=self.K, engine=self.engine)

    def batch_row(self, client, n: int) -> dict:
        out = self.scratch / f"out-{n}"
        times, entries = [], []
        for _ in range(self.args.repeat):
            res = batch.run(self.inputs, out, self.spec(n), client, force=True)
            if res.failed:
                raise RuntimeError(f"batch on {n} GPU(s) failed: {res.failures[0]['error']}")
            times.append(res.seconds)
            entries = list(res.entries)
        first = io.read(entries[0]["output"]).data
        if self.ref_lf is None:
            self.ref_lf = np.array(first)
        diff = _max_diff(first, self.ref_lf)
        used = sorted({_gpu_label(e) for e in entries})
        shutil.rmtree(out)
        sec = statistics.median(times)
        return {"task": "batch", "runner": f"gpulf.batch.run on gpu_cluster({n})", "gpus": n,
                "light_field": "x".join(map(str, self.args.shape)), "count": len(self.inputs), "seconds": sec,
                "min_s": min(times), "max_s": max(times), "lf_per_s": len(self.inputs) / sec,
                "job_read_s": _median(entries, "read_s"), "job_filter_s": _median(entries, "filter_s"),
                "job_write_s": _median(entries, "write_s"), "job_total_s": _median(entries, "total_s"),
                "gpus_used": " ".join(used), "max_abs_diff_vs_1_gpu": diff}

    def blocks_row(self, client, n: int) -> dict:
        out = self.scratch / f"big-out-{n}.npy"
        times = []
        for _ in range(self.args.repeat):
            t0 = time.perf_counter()
            got = batch.filter_blocks(self.big, PASSBAND, self.args.block, client, support=self.K,
                                      engine=self.engine, out=out)
            times.append(time.perf_counter() - t0)
        if self.ref_big is None:
            self.ref_big = out
            diff = 0.0
        else:
            diff = _max_diff(got, np.load(self.ref_big, mmap_mode="r"))
            del got
            out.unlink()
        sec = statistics.median(times)
        return {"task": "blocks", "runner": f"gpulf.batch.filter_blocks on gpu_cluster({n}), block {self.args.block}",
                "gpus": n, "light_field": "x".join(map(str, self.args.big)), "count": 1, "seconds": sec,
                "min_s": min(times), "max_s": max(times), "lf_per_s": 1 / sec, "max_abs_diff_vs_1_gpu": diff}

    def in_process_row(self) -> dict:
        """The single-process hybrid on this process' GPU (device 0), its planner's block."""
        out = self.scratch / "big-hybrid.npy"
        lf = io.read(self.big).data
        hybrid.filter(lf, PASSBAND, support=self.K, engine=self.engine, out=out)  # warm-up: plans
        t0 = time.perf_counter()
        got, info = hybrid.filter(lf, PASSBAND, support=self.K, engine=self.engine, out=out, return_info=True)
        sec = time.perf_counter() - t0
        diff = _max_diff(got, np.load(self.ref_big, mmap_mode="r"))
        del got
        out.unlink()
        return {"task": "blocks", "runner": f"gpulf.hybrid.filter in one process (block {info['block'][0]}x"
                f"{info['block'][1]})", "gpus": 1, "light_field": "x".join(map(str, self.args.big)), "count": 1,
                "seconds": sec, "min_s": sec, "max_s": sec, "lf_per_s": 1 / sec, "max_abs_diff_vs_1_gpu": diff}


def _devices(args):
    """The GPUs to run on, or a line saying why there are none to compare."""
    if args.cpu_check:
        return [batch.GpuDevice(i, f"fake GPU {i} (a CPU worker)", None, str(i)) for i in range(max(args.gpus))], ""
    try:
        visible = batch.select_gpus("all")
    except BackendError as exc:
        return None, f"{exc}. Nothing measured: the multi-GPU benchmark needs a host with at least 2 GPUs."
    if len(visible) < 2:
        return None, (f"only 1 GPU is visible ({visible[0].describe()}). Nothing measured: the multi-GPU "
                      "benchmark needs a host with at least 2 GPUs.")
    if importlib.util.find_spec("cupy") is None:
        return None, "cupy is not installed (pip install 'gpulf[cuda]'): nothing measured."
    return list(visible), ""


def table(rows: list[dict], meta: dict) -> str:
    m = meta["machine"]
    lines = ([f"**A check on CPU workers posing as GPUs (--cpu-check): not a GPU measurement.**", ""]
             if meta["cpu_check"] else [])
    lines += [f"Machine: {m['cpu']}, {m['cores']} cores, {(m['ram_bytes'] or 0) / 2**30:.0f} GiB RAM; GPUs: "
              f"{'; '.join(meta['gpus'])}; engine {meta['engine']}; python {m['python']}, numpy {m['numpy']}, "
              f"cupy {m.get('cupy', '-')}, dask {meta['dask']}, gpulf {m['gpulf']}; load average "
              f"{meta['load_average_start_end'][0]:.1f} at the start, {meta['load_average_start_end'][1]:.1f} at "
              "the end.",
              f"Passband: hyperfan 0..2, bw 0.035, support {meta['support']}; batch method {meta['method']}. Times: "
              f"median of {meta['repeat']}, cluster start and warm-up excluded (start-up column). Speed-up: "
              "against 1 GPU in this run; efficiency = speed-up / GPUs.",
              "",
              "| task | runner | GPUs | light field | count | time (s) | light fields / s | speed-up | efficiency "
              "| target | start-up (s) | job read / filter / write (s) | max abs diff vs 1 GPU |",
              "| --- | --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | --- | ---: | --- | ---: |"]
    for r in rows:
        target = TARGETS.get(r["gpus"]) if "gpu_cluster" in r["runner"] else None
        verdict = "-" if target is None else f"{target}x {'met' if r['speedup_vs_1_gpu'] >= target else 'NOT met'}"
        job = (f"{r['job_read_s']:.2f} / {r['job_filter_s']:.2f} / {r['job_write_s']:.2f}"
               if "job_read_s" in r else "-")
        lines.append(f"| {r['task']} | {r['runner']} | {r['gpus']} | {r['light_field']} | {r['count']} | "
                     f"{r['seconds']:.2f} | {r['lf_per_s']:.3f} | {r['speedup_vs_1_gpu']:.2f} | "
                     f"{r['efficiency']:.2f} | {verdict} | {r.get('startup_s', 0):.1f} | {job} | "
                     f"{r['max_abs_diff_vs_1_gpu']:.1e} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = parser(__doc__)
    ap.add_argument("--gpus", type=int, nargs="+", default=[1, 2, 4], help="GPU counts (1 is the baseline)")
    ap.add_argument("--per-gpu", type=int, default=4, help="batch light fields per GPU of the largest count")
    ap.add_argument("--shape", type=int, nargs=5, default=[17, 17, 512, 512, 3], metavar=("NT", "NS", "NV", "NU", "C"))
    ap.add_argument("--big", type=int, nargs=5, default=[17, 17, 1024, 1024, 3], metavar=("NT", "NS", "NV", "NU", "C"))
    ap.add_argument("--block", type=int, default=256, help="filter_blocks block (pixels)")
    ap.add_argument("--method", default="hybrid", choices=("hybrid", "frequency", "auto"), help="batch method")
    ap.add_argument("--repeat", type=int, default=1, help="timed runs per measurement (median)")
    ap.add_argument("--no-blocks", action="store_true", help="batch only")
    ap.add_argument("--no-batch", action="store_true", help="blocks only")
    ap.add_argument("--scratch", type=Path, default=None, help="folder for inputs and outputs (default: the temp dir)")
    ap.add_argument("--cpu-check", action="store_true", help="the same code, small, on CPU workers posing as GPUs")
    ap.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    args = ap.parse_args(argv)
    if args.cpu_check:
        for k, v in CHECK.items():
            if ap.get_default(k.replace("-", "_")) == getattr(args, k):
                setattr(args, k, list(v) if isinstance(v, tuple) else v)
    if 1 not in args.gpus:
        ap.error("--gpus must include 1 (the baseline)")
    if args.no_batch and args.no_blocks:
        ap.error("--no-batch and --no-blocks leave nothing to measure")

    devices, why = _devices(args)
    if devices is None:
        print(f"bench/multigpu.py: {why}")
        return 1 if why.startswith("cupy") else 0  # GPUs without cupy is a setup to fix
    left_out = [n for n in args.gpus if n > len(devices)]
    args.gpus = sorted(n for n in args.gpus if n <= len(devices))
    import dask

    clock = RunClock()
    mach = machine()
    clock.log(f"GPUs: {', '.join(d.describe() for d in devices)}"
              + (f"; counts {left_out} left out (more than visible)" if left_out else ""))
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="gpulf-bench-multigpu-", dir=args.scratch) as tmp:
        bench = Bench(args, Path(tmp), clock)
        for n in args.gpus:
            t0 = time.perf_counter()
            with batch.gpu_cluster(devices[:n]) as client:
                bench.warm_up(client, n)
                startup = time.perf_counter() - t0
                clock.log(f"{n} GPU(s): cluster up and warm in {startup:.1f} s")
                if not args.no_batch:
                    rows.append({**bench.batch_row(client, n), "startup_s": startup})
                    clock.log(f"  batch: {rows[-1]['seconds']:.1f} s, {rows[-1]['lf_per_s']:.3f} lf/s")
                if not args.no_blocks:
                    rows.append({**bench.blocks_row(client, n), "startup_s": startup})
                    clock.log(f"  blocks: {rows[-1]['seconds']:.1f} s")
        if not args.no_blocks:
            rows.append(bench.in_process_row())
            clock.log(f"in-process hybrid: {rows[-1]['seconds']:.1f} s")
    for task in ("batch", "blocks"):
        base = next((r["lf_per_s"] for r in rows if r["task"] == task and r["gpus"] == 1
                     and "gpu_cluster" in r["runner"]), None)
        for r in rows:
            if r["task"] == task:
                r["speedup_vs_1_gpu"] = r["lf_per_s"] / base
                r["efficiency"] = r["speedup_vs_1_gpu"] / r["gpus"]
    meta = {"machine": mach, "gpus": [d.describe() for d in devices], "gpu_counts_left_out": left_out,
            "engine": bench.engine, "method": args.method, "support": "x".join(map(str, bench.K)),
            "passband": PASSBAND.to_dict(), "repeat": args.repeat, "cpu_check": args.cpu_check,
            "dask": dask.__version__, **clock.summary(),
            "command": " ".join(["python bench/multigpu.py", *(argv if argv is not None else sys.argv[1:])])}
    md = table(rows, meta)
    name = "multigpu" + ("-cpu-check" if args.cpu_check else "") + ("-batch" if args.no_blocks else "") + (
        "-blocks" if args.no_batch else "")
    write_results(name, rows, meta, md, args.out)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
