"""What the tiled kernels cost a CUDA GPU per work-item, without a GPU: registers, stack and
local memory of each layout, from NVIDIA's own compilers.

- OpenCL: ``kernels/tiled.cl`` is compiled by ``nvcc -arch=sm_90`` as CUDA C
  (``bench/tiled_cuda.py``: OpenCL's address spaces and work-item functions as CUDA's), the way
  NVIDIA's OpenCL compiler lowers it to the same PTX back end; ``ptxas -v`` reports.
- Warp: the tiled kernel is compiled ahead of time for sm_90 by Warp's own NVRTC
  (``warp.compile_aot_module``, no driver needed) and its PTX assembled by ``ptxas -v``.

Occupancy follows from the registers (65,536 per SM, at most 2,048 threads) and the local
memory (228 KiB per SM on Hopper). These are compiler figures, not timings: they say which
layouts keep every accumulator in registers, not which is fastest (``bench/gpu.py``).
Writes ``bench/results/kernel_resources-<machine>.{csv,json,md}``; needs ``nvcc`` and
``ptxas`` on the PATH (CUDA toolkit), exits with a message otherwise.

    python bench/kernel_resources.py
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import machine, markdown, parser, write_results  # noqa: E402

from tiled_cuda import cuda_source  # noqa: E402

from gpulf.backends import kernel_dir, tiles  # noqa: E402
from gpulf.backends.opencl import OpenCLBackend, tiled_defines  # noqa: E402
from gpulf.backends.warp import WarpBackend  # noqa: E402

BACKENDS = {"opencl": OpenCLBackend, "warp": WarpBackend}

LAYOUTS = [dict(tu=80, tv=16, q=5, r=2), dict(tu=80, tv=16, q=5, r=1), dict(tu=56, tv=16, q=7, r=1),
           dict(tu=56, tv=16, q=7, r=2), dict(tu=96, tv=16, q=3, r=2), dict(tu=84, tv=16, q=7, r=2, hu=12, hv=12)]


def _report(text: str) -> dict:
    regs = re.search(r"Used (\d+) registers", text)
    stack = re.search(r"(\d+) bytes stack frame", text)
    spill = re.search(r"(\d+) bytes spill stores", text)
    if regs is None:
        return {"error": text.strip().splitlines()[-1] if text.strip() else "no report"}
    return {"registers": int(regs.group(1)), "stack_bytes": int(stack.group(1)) if stack else 0,
            "spill_bytes": int(spill.group(1)) if spill else 0}


def occupancy(threads: int, registers: int, local: int) -> int:
    """Resident work-items per SM (Hopper: 64 Ki registers, 2,048 threads, 228 KiB local)."""
    by_regs = 65536 // max(1, registers * threads)
    by_local = (228 * 1024) // max(1, local)
    return min(by_regs, by_local, 2048 // threads) * threads


def opencl(cfg: tiles.TileConfig, weighted: bool, work: Path) -> dict:
    defs = tiled_defines(cfg, 3, has_weight=weighted, host_weight=not weighted, clamp=True)
    cu = work / "tiled.cu"
    cu.write_text("".join(f"#define {k} {int(v)}\n" for k, v in defs.items())
                  + cuda_source((kernel_dir() / "tiled.cl").read_text()))
    out = subprocess.run(["nvcc", "-arch=sm_90", "-fmad=false", "--ptxas-options=-v", "-c", str(cu), "-o",
                          str(work / "tiled.o")], capture_output=True, text=True)
    return _report(out.stdout + out.stderr)


def warp(cfg: tiles.TileConfig, weighted: bool, work: Path) -> dict:
    try:
        import warp as wp

        from gpulf.backends import warp as gw
    except ImportError:
        return {"error": "warp not installed"}
    wp.config.quiet = True
    wp.init()
    k = gw._tiled_kernel(3, weighted, not weighted, False, True, cfg)
    ptx = wp.compile_aot_module(k.module, arch=90, use_ptx=True, module_dir=str(work / "warp"))[0]
    text = Path(ptx).read_text()
    # Warp's NVRTC may emit a newer PTX ISA version than the toolkit's ptxas reads
    fixed = work / "warp.ptx"
    fixed.write_text(re.sub(r"^\.version \d+\.\d+", ".version 9.0", text, count=1, flags=re.M))
    out = subprocess.run(["ptxas", "-arch=sm_90", "-v", str(fixed), "-o", str(work / "warp.cubin")],
                         capture_output=True, text=True)
    return _report(out.stdout + out.stderr)


def main() -> None:
    ap = parser(__doc__)
    ap.add_argument("--name", default="kernel_resources", help="result file name")
    ap.add_argument("--out", default=None, help="result folder (default bench/results)")
    args = ap.parse_args()
    if not (shutil.which("nvcc") and shutil.which("ptxas")):
        print("kernel_resources: nvcc and ptxas (the CUDA toolkit) are not on the PATH; nothing to do", file=sys.stderr)
        return
    rows = []
    with tempfile.TemporaryDirectory() as d:
        work = Path(d)
        for lay in LAYOUTS:
            cfg = tiles.TileConfig(**{"hu": 16, "hv": 16, "qb": 8, **lay})
            for weighted in (False, True):
                for name, fn in (("opencl", opencl), ("warp", warp)):
                    rep = fn(cfg, weighted, work)
                    # each backend's own count (it needs no device: called on the class)
                    local = BACKENDS[name].tiled_bytes(None, cfg, 3, weighted, not weighted)
                    row = {"kernel": name, "layout": f"{cfg.tu}x{cfg.tv} q{cfg.q} r{cfg.r} h{cfg.hu}",
                           "weights": "map" if weighted else "table", "threads": cfg.threads, "local_bytes": local,
                           "loads_per_quad_row": cfg.q + 3, "fma_per_quad_row": 4 * cfg.q, **rep}  # a full quad
                    if "registers" in rep:
                        row["resident_threads_per_sm"] = occupancy(cfg.threads, rep["registers"], local)
                    rows.append(row)
                    print(row, flush=True)
    cols = ["kernel", "layout", "weights", "threads", "registers", "stack_bytes", "spill_bytes", "local_bytes",
            "resident_threads_per_sm", "fma_per_quad_row", "loads_per_quad_row"]
    table = markdown(rows, cols)
    print(table)
    stem = write_results(args.name, rows, {"machine": machine(), "nvcc": subprocess.run(
        ["nvcc", "--version"], capture_output=True, text=True).stdout.strip().splitlines()[-1]}, table, args.out)
    print(f"wrote {stem}.json/.csv/.md")


if __name__ == "__main__":
    main()
