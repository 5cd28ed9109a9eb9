"""What every benchmark shares: the machine description, timing, and result files.

Each benchmark prints a markdown table and writes ``bench/results/NAME-<machine>.{csv,json,md}``;
the machine slug names the CPU model and core count (and the GPU, where one ran).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import re
import statistics
import subprocess
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

import gpulf

RESULTS = Path(__file__).resolve().parent / "results"


def _meminfo(key: str) -> int | None:
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith(key + ":"):
                    return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def _rss() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _status(key: str) -> int:
    """A ``/proc/self/status`` entry (``VmHWM``, ``VmRSS``) in bytes."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    raise KeyError(key)


def reset_peak() -> bool:
    """Reset this process's peak resident set (``VmHWM``) to its current size (Linux
    ``/proc/self/clear_refs`` 5). Needed because a child's ``ru_maxrss`` (and its ``VmHWM``
    before a reset) starts from the parent's resident set at ``fork``/``exec``."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def gpu_name() -> str | None:
    """The first NVIDIA GPU's name (nvidia-smi), or None."""
    try:
        out = subprocess.run(["nvidia-smi", "--query-gpu=name", "--format=csv,noheader"],
                             capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired):
        return None
    name = out.stdout.strip().splitlines()
    return name[0].strip() if out.returncode == 0 and name else None


def machine() -> dict:
    """CPU model, cores, RAM, GPU and library versions."""
    cpu = platform.processor()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    import scipy

    info = {"host": platform.node(), "cpu": cpu, "cores": os.cpu_count(), "ram_bytes": _meminfo("MemTotal"),
            "gpu": gpu_name(), "python": platform.python_version(), "numpy": np.__version__,
            "scipy": scipy.__version__, "gpulf": gpulf.__version__, "platform": platform.platform()}
    for mod in ("pyopencl", "warp", "cupy"):
        try:
            m = __import__(mod)
        except ImportError:
            continue
        info[mod] = getattr(m, "VERSION_TEXT", None) or getattr(m, "__version__", "?")
    return info


def slug(m: dict) -> str:
    """``intel-xeon-processor-2c`` (CPU words and core count), ``-h100`` etc. with a GPU."""
    words = re.sub(r"\(r\)|\(tm\)|cpu|@.*", " ", m["cpu"].lower())
    out = "-".join(re.findall(r"[a-z0-9]+", words)[:4] + [f"{m['cores']}c"])
    if m.get("gpu"):
        g = re.findall(r"[a-z]\d{2,4}\w*", m["gpu"].lower())
        out += "-" + (g[0] if g else re.sub(r"[^a-z0-9]+", "-", m["gpu"].lower()).strip("-"))
    return out


def timeit(fn: Callable[[], object], reps: int = 5, warmup: int = 1, *, result: bool = False):
    """Median, min and max wall time (s) of ``reps`` calls after ``warmup`` calls; with
    ``result=True`` also the last call's return value: ``(times, value)``."""
    for _ in range(warmup):
        fn()
    ts, out = [], None
    for _ in range(reps):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    times = {"median_s": statistics.median(ts), "min_s": min(ts), "max_s": max(ts), "reps": reps}
    return (times, out) if result else times


class RunClock:
    """Wall time and load average of a benchmark run from its start, and a log line stamped
    with the seconds elapsed (the load tells a reader how shared the machine was)."""

    def __init__(self) -> None:
        self.t0 = time.perf_counter()
        self.load0 = os.getloadavg()[0]

    def log(self, msg: str) -> None:
        print(f"[{time.perf_counter() - self.t0:6.0f} s] {msg}", flush=True)

    def summary(self) -> dict:
        return {"load_average_start_end": [self.load0, os.getloadavg()[0]], "run_seconds": time.perf_counter() - self.t0}


def parser(doc: str) -> argparse.ArgumentParser:
    """A benchmark's argument parser: the docstring's first paragraph is the description,
    the rest the epilog of ``--help``."""
    head, _, rest = doc.partition("\n\n")
    return argparse.ArgumentParser(description=head, epilog=rest or None,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)


def save_png(fig, path: str | Path) -> Path:
    """Write a matplotlib figure as ``path`` with the suffix .png, and close it."""
    import matplotlib.pyplot as plt

    out = Path(path).with_suffix(".png")
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def markdown(rows: Sequence[dict], columns: Sequence[str], fmt: dict | None = None) -> str:
    """A markdown table of ``rows`` (dicts) over ``columns``; ``fmt`` maps a column to a format."""
    fmt = fmt or {}

    def cell(r, c):
        v = r.get(c, "")
        if v is None or v == "":
            return "-"
        return format(v, fmt[c]) if c in fmt and isinstance(v, (int, float)) else str(v)

    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(cell(r, c) for c in columns) + " |" for r in rows]
    return "\n".join(lines)


def write_results(name: str, rows: Sequence[dict], meta: dict, table: str, out_dir: Path | None = None) -> Path:
    """Write ``NAME-<machine>.csv`` (rows), ``.json`` (meta + rows) and ``.md`` (the table)."""
    out_dir = Path(out_dir or RESULTS)
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = out_dir / f"{name}-{slug(meta['machine'])}"
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with open(f"{stem}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows(rows)
    Path(f"{stem}.json").write_text(json.dumps({**meta, "rows": list(rows)}, indent=2, default=str))
    Path(f"{stem}.md").write_text(table + "\n")
    return stem
