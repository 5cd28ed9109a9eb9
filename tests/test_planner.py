"""The memory planner: estimates against traced allocations, monotonicity, the plan, purity."""

from __future__ import annotations

import ast
import json
import math
import os
import pathlib
import subprocess
import sys
import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gpulf import design, hybrid, planner, reference
from gpulf.errors import ParameterError, ParameterTypeError, ResourceError
from gpulf.reference import filter_fft

HYPERFAN = design.passband("hyperfan", slope1=0, slope2=1, bw=0.08)
K = (9, 9, 15, 15)
#: Deterministic throughputs: a ranking must not depend on a timing.
RATES = planner.Rates(fft=1e9, host_fft=1e9, stream=1e10, spatial=1e9)


# -- bytes -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "text, value",
    [("2GiB", 2 * 2**30), ("2 gib", 2 * 2**30), ("500MB", 500 * 10**6), ("4G", 4 * 2**30), ("1.5KiB", 1536),
     ("1e9", 10**9), ("123", 123), (4096, 4096), (2.5e3, 2500)],
)
def test_parse_bytes(text, value):
    assert planner.parse_bytes(text) == value


@pytest.mark.parametrize("bad", ["lots", "2 GiBs", "-1GB", "", "GB"])
def test_parse_bytes_refuses(bad):
    with pytest.raises(ParameterError, match="memory_limit must be a number of bytes"):
        planner.parse_bytes(bad)


@pytest.mark.parametrize("bad, exc", [(0, ParameterError), (-5, ParameterError), (True, ParameterTypeError),
                                      (float("inf"), ParameterError)])
def test_parse_bytes_refuses_numbers(bad, exc):
    with pytest.raises(exc, match="memory_limit"):
        planner.parse_bytes(bad)


def test_format_bytes():
    assert planner.format_bytes(512) == "512 B"
    assert planner.format_bytes(1536) == "1.50 KiB"
    assert planner.format_bytes(3 * 2**30) == "3.00 GiB"


def test_default_limit_is_80_percent_of_available(monkeypatch):
    monkeypatch.setattr(planner, "available_memory", lambda: 10_000)
    assert planner.limit_bytes(None) == 8000
    assert planner.limit_bytes("1KiB") == 1024
    monkeypatch.setattr(planner, "available_memory", lambda: None)
    with pytest.raises(ResourceError, match="pass memory_limit"):
        planner.limit_bytes(None)


def test_available_memory_reads_meminfo():
    with open("/proc/meminfo") as f:
        kib = next(int(line.split()[1]) for line in f if line.startswith("MemAvailable:"))
    assert abs(planner.available_memory() - kib * 1024) < 2**30  # it moves; same order


# -- estimates against what is really allocated -----------------------------------------
def traced_peak(fn) -> int:
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        fn()
        return tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("block", [(48, 40), (20, 13), (7, 40)])
@pytest.mark.parametrize("weighted", [False, True])
@pytest.mark.parametrize("limit", ["1GiB", None])
def test_hybrid_estimate_bounds_traced_peak(block, weighted, limit):
    """tracemalloc sees every NumPy array (the hybrid makes no untracked temporaries). It
    counts an array when allocated, the estimate its pages when written (as the resident set
    does): so the output is the caller's here, and the phases are compared. A tight limit
    makes the hybrid transform one channel at a time, a loose one all three together."""
    shape = (5, 5, 48, 40, 3)
    lf = np.random.default_rng(0).random(shape, dtype=np.float32)
    w = np.full(shape[:4], 0.5, np.float32) if weighted else None
    out = np.zeros(shape, np.float32)
    one = planner.hybrid_footprint(shape, K, block, weighted=weighted)["host"]  # the caller's out counts
    mem = limit or one  # just enough for one channel at a time
    res = {}
    peak = traced_peak(lambda: res.update(info=hybrid.filter(lf, HYPERFAN, block, mem, support=K, weight=w, out=out,
                                                             return_info=True)[1]))
    assert res["info"]["batch"] == (3 if limit else 1)
    est = max(planner.hybrid_footprint(shape, K, block, weighted=weighted, output_in_memory=False,
                                       batch=res["info"]["batch"])["phases"].values())
    assert peak <= est + planner.SMALL_BYTES
    assert est <= 1.15 * peak + planner.SMALL_BYTES


def test_hybrid_estimate_counts_the_outputs_pages_as_written():
    shape, sup = (9, 9, 256, 256, 3), (17, 17, 63, 63)
    one = planner.hybrid_footprint(shape, sup, (256, 256))["phases"]
    four = planner.hybrid_footprint(shape, sup, (128, 128))["phases"]
    out = 4 * math.prod(shape)
    assert one["write"] - one["channels"] < out  # one block: nothing is written before it runs
    assert four["channels"] >= 0.75 * out  # the last of four blocks: three are written


@pytest.mark.parametrize("weighted", [False, True])
def test_frequency_estimate_bounds_traced_peak(weighted):
    """The engine transforms axis by axis with NumPy arrays: tracemalloc sees them all."""
    shape = (5, 5, 48, 40, 3)
    lf = np.random.default_rng(1).random(shape, dtype=np.float32)
    w = np.full(shape[:4], 0.5, np.float32) if weighted else None
    peak = traced_peak(lambda: filter_fft(lf, HYPERFAN(K), w, linear=True))
    est = planner.frequency_footprint(shape, K, weighted=weighted, return_weight=False)["host"]
    assert peak <= 1.02 * est
    assert est <= 1.1 * peak


@pytest.mark.parametrize("shape", [(5, 5, 48, 40, 3), (7, 5, 33, 40, 1)])
@pytest.mark.parametrize("weighted", [False, True])
def test_circular_estimate_bounds_traced_peak(shape, weighted):
    """H at the light field's size (held by the caller, counted) and the circular filter."""
    lf = np.random.default_rng(4).random(shape, dtype=np.float32)
    w = np.full(shape[:4], 0.5, np.float32) if weighted else None
    peak = traced_peak(lambda: filter_fft(lf, HYPERFAN(shape[:4]), w))
    est = planner.circular_footprint(shape, weighted=weighted, half=False, return_weight=False)["host"]
    assert 0.95 * peak <= est <= 1.1 * peak
    # the half spectrum designed as such (the planner's case: gpulf.filter with a Passband)
    pb_peak = traced_peak(lambda: reference.filter_half(lf, design.half_spectrum(HYPERFAN, shape[:4]), None, w))
    est = planner.circular_footprint(shape, weighted=weighted, return_weight=False)["host"]
    assert 0.95 * pb_peak <= est <= 1.1 * pb_peak


@pytest.mark.parametrize("block", [(48, 40), (20, 13)])
def test_hybrid_estimate_of_one_view_bounds_traced_peak(block):
    shape = (5, 5, 48, 40, 3)
    lf = np.random.default_rng(5).random(shape, dtype=np.float32)
    res = {}
    peak = traced_peak(lambda: res.update(info=hybrid.filter(lf, HYPERFAN, block, support=K, view=(2, 3),
                                                             return_info=True)[1]))
    est = planner.hybrid_footprint(shape, K, block, view=True, batch=res["info"]["batch"])["host"]
    assert peak <= est <= 1.25 * peak + 2 * planner.SMALL_BYTES
    # less than the whole output at the same batch: one view is kept
    assert est < planner.hybrid_footprint(shape, K, block, batch=res["info"]["batch"])["host"]


def test_streamed_outputs_cost_a_slab():
    """With the output and its weight on disk the hybrid's memory no longer grows with the
    light field: only the block (and one slab of each memmap) counts."""
    sup = (33, 33, 63, 63)
    small, big = (17, 17, 512, 512, 3), (17, 17, 1024, 1024, 3)
    kw = dict(output_in_memory=False, weight_in_memory=False, return_weight=True, input_mapped=True)
    a = planner.hybrid_footprint(small, sup, (70, 114), **kw)["host"]
    b = planner.hybrid_footprint(big, sup, (70, 114), **kw)["host"]
    assert abs(a - b) <= 0.02 * a
    in_ram_weight = planner.hybrid_footprint(big, sup, (70, 114), **{**kw, "weight_in_memory": True})["host"]
    assert in_ram_weight - b >= 0.99 * 4 * math.prod(big[:4])  # the filtered weight, float32


def test_frequency_pads_like_convolve_fft():
    fp = planner.frequency_footprint((17, 17, 512, 512, 3), (33, 33, 63, 63))
    # N + max(o, K - 1 - o) rounded to a fast length: 17 + 16 -> 36, 512 + 31 -> 576
    assert fp["fft_shape"] == (36, 36, 576, 576)
    # 3 spectra and one real transform per padded sample, plus the channel sums (single precision)
    assert 15 * 36 * 36 * 576 * 576 < fp["host"] < 22 * 36 * 36 * 576 * 576


shapes = st.tuples(st.integers(1, 9), st.integers(1, 9), st.integers(8, 300), st.integers(8, 300), st.integers(1, 3))


@settings(max_examples=30, deadline=None)
@given(shape=shapes, b1=st.integers(1, 300), b2=st.integers(1, 300))
def test_hybrid_memory_grows_with_the_block(shape, b1, b2):
    sup = (2 * shape[0] - 1, 2 * shape[1] - 1, 15, 15)
    lo, hi = sorted((b1, b2))
    a = planner.hybrid_footprint(shape, sup, (lo, lo))["host"]
    b = planner.hybrid_footprint(shape, sup, (hi, hi))["host"]
    assert a <= b * 1.0001 + 64 * 1024  # fast lengths may jump by a few samples


@settings(max_examples=30, deadline=None)
@given(shape=shapes, grow=st.integers(0, 4), axis=st.integers(0, 4))
def test_frequency_and_spatial_memory_grow_with_the_light_field(shape, grow, axis):
    bigger = list(shape)
    bigger[axis] += grow
    sup = (5, 5, 9, 9)
    assert planner.frequency_footprint(shape, sup)["host"] <= planner.frequency_footprint(bigger, sup)["host"]
    assert planner.circular_footprint(shape)["host"] <= planner.circular_footprint(bigger)["host"]
    for out in ("slice", "full"):
        a = planner.spatial_footprint(shape, sup, 100, output=out, views_per_chunk=1)["host"]
        b = planner.spatial_footprint(bigger, sup, 100, output=out, views_per_chunk=1)["host"]
        assert a <= b


def test_spatial_memory_counts_taps():
    sh = (9, 9, 64, 64, 3)
    few = planner.spatial_footprint(sh, K, 10, output="full", views_per_chunk=9)["phases"]["run"]
    many = planner.spatial_footprint(sh, K, 1000, output="full", views_per_chunk=9)["phases"]["run"]
    assert many - few >= 990 * planner.TAP_BYTES


def test_best_block_fits_and_more_memory_never_costs_more():
    shape = (9, 9, 256, 256, 3)
    sup = (17, 17, 31, 31)
    prev_cost = math.inf
    for limit in (90 * 2**20, 150 * 2**20, 400 * 2**20, 4 * 2**30):
        blk = planner.best_block(shape, sup, limit)
        assert planner.hybrid_footprint(shape, sup, blk)["host"] <= limit
        cost = planner.hybrid_flops(shape, sup, blk)
        assert cost <= prev_cost * 1.0001
        prev_cost = cost
    assert planner.best_block(shape, sup, 60 * 2**20) is None  # the output alone needs 61 MiB


def test_hybrid_flops_count_every_block():
    """Splitting into blocks costs more flops (halo), never fewer, than one block."""
    shape, sup = (5, 5, 64, 64, 1), (9, 9, 15, 15)
    one = planner.hybrid_flops(shape, sup, (64, 64))
    assert planner.hybrid_flops(shape, sup, (16, 16)) > one > 0


# -- the plan ---------------------------------------------------------------------------
def _plan(shape, output="full", limit="4GiB", taps=None, **kw):
    return planner.plan(shape, K, output, limit, taps, rates=RATES, **kw)


def test_plan_lists_every_method_and_recommends_the_fastest_that_fits():
    p = _plan((9, 9, 128, 128, 3), "slice", taps=500)
    assert [e.method for e in p.estimates] == list(planner.METHODS) == ["frequency", "hybrid", "spatial", "circular"]
    fitting = [e for e in p.estimates if e.fits and e.candidate]
    assert p.recommended == min(fitting, key=lambda e: e.seconds).method == "spatial"
    assert p["spatial"].params == {"taps": 500, "output": "slice", "views_per_chunk": 1}
    full = _plan((9, 9, 128, 128, 3))
    assert full["spatial"].params["taps"] == math.prod(K) and full["spatial"].params["output"] == "full"
    assert "| hybrid |" in full.table() and "| circular |" in full.table()
    json.dumps(full.to_dict(), default=list)


def test_circular_is_estimated_but_never_recommended():
    p = _plan((9, 9, 64, 64, 3), limit="8GiB")
    c = p["circular"]
    assert c.fits and not c.candidate and p.recommended != "circular"
    assert p.choose("circular") is c
    assert "not for auto" in p.table()
    # nothing but circular fits: auto still refuses
    tiny = planner.plan((9, 9, 64, 64, 3), (17, 17, 63, 63), "full", planner.circular_footprint((9, 9, 64, 64, 3))["host"],
                        rates=RATES)
    assert tiny["circular"].fits and tiny.recommended is None


@pytest.mark.parametrize("old, new", [("spatial-slice", "spatial"), ("spatial-full", "spatial"), ("fft", "frequency")])
def test_old_method_names_are_refused_with_the_new_one(old, new):
    with pytest.raises(ParameterError, match=f"method {old!r} is now called {new!r}"):
        planner.method_name(old)
    with pytest.raises(ParameterError, match="now called"):
        _plan((3, 3, 32, 32)).choose(old)


def test_unknown_method_lists_the_vocabulary():
    with pytest.raises(ParameterError, match="auto, frequency, hybrid, spatial, circular"):
        planner.method_name("fastest")


@pytest.mark.parametrize("taps, count", [(None, math.prod(K)), (100, 100), (0.01, math.ceil(0.01 * math.prod(K))),
                                         (10**9, math.prod(K))])
def test_tap_counts(taps, count):
    assert planner.tap_count(taps, K) == count
    assert _plan((3, 3, 32, 32), "slice", "1GiB", taps)["spatial"].params["taps"] == count


@pytest.mark.parametrize("taps", [0, -3, 1.5, "many", True])
def test_bad_taps_refused(taps):
    with pytest.raises((ParameterError, ParameterTypeError), match="taps"):
        planner.tap_count(taps, K)


def test_mapped_input_counts_its_pages_for_the_methods_that_read_it_whole():
    shape = (9, 9, 128, 128, 3)
    ram = _plan(shape, limit="1GiB")
    mapped = _plan(shape, limit="1GiB", input_mapped=True)
    nbytes = math.prod(shape) * 4
    assert mapped["frequency"].memory - ram["frequency"].memory == nbytes
    assert mapped["circular"].memory - ram["circular"].memory == nbytes
    # the hybrid reads tile by tile: one view row's slab of pages at a time
    assert mapped["hybrid"].memory - ram["hybrid"].memory < nbytes / 4


def test_the_papers_light_field_fits_400_mb_streamed():
    """17x17x1024x1024x3 memmap in, memmaps out (the output and its weight): the hybrid fits
    400 MB (the paper's hybrid: 603 MB); held in RAM nothing does."""
    shape, sup = (17, 17, 1024, 1024, 3), (33, 33, 63, 63)
    kw = dict(rates=RATES, input_mapped=True, return_weight=True)
    streamed = planner.plan(shape, sup, "full", "400MB", output_in_memory=False, weight_in_memory=False, **kw)
    assert streamed.recommended == "hybrid" and streamed["hybrid"].memory <= 400e6
    held = planner.plan(shape, sup, "full", "400MB", **kw)
    assert held.recommended is None
    with pytest.raises(ResourceError, match="no method fits memory_limit=381.47 MiB.*in memory"):
        held.choose()


def test_nothing_fits_is_refused_with_the_numbers():
    p = _plan((9, 9, 128, 128, 3), limit="1MiB")
    assert p.recommended is None and not any(e.fits for e in p.estimates)
    with pytest.raises(ResourceError, match=r"(?s)no method fits memory_limit=1.00 MiB.*\| frequency \|"):
        p.choose()
    with pytest.raises(ResourceError, match="method 'hybrid' needs about"):
        p.choose("hybrid")


def test_unnormalised_or_double_filtering_never_picks_spatial():
    for kw, word in (({"normalize": False}, "always normalises"), ({"precision": "double"}, "float32 only")):
        p = _plan((3, 3, 24, 20, 3), limit="1GiB", **kw)
        assert not p["spatial"].fits and p.recommended in ("frequency", "hybrid")
        with pytest.raises(ParameterError, match=word):
            p.choose("spatial")


def test_plan_argument_errors():
    with pytest.raises(ParameterError, match="output must be one of"):
        _plan((3, 3, 8, 8), "views")
    with pytest.raises(ParameterError, match="4 .* or 5 .* entries"):
        _plan((3, 3, 8))
    with pytest.raises(ParameterError, match=r"shape\[2\]"):
        _plan((3, 3, 0, 8))


def test_times_follow_the_measured_rates():
    """The time model is linear in the inverse rates: twice as fast a machine, half the time."""
    p = _plan((9, 9, 64, 64, 3), "slice", taps=0.05)
    fast = planner.plan((9, 9, 64, 64, 3), K, "slice", "4GiB", 0.05,
                        rates=planner.Rates(*(2 * getattr(RATES, f) for f in ("fft", "host_fft", "stream", "spatial"))))
    for e in p.estimates:
        assert fast[e.method].seconds == pytest.approx(e.seconds / 2)


# -- purity -----------------------------------------------------------------------------
def test_the_planner_imports_no_method():
    """A pure function of shapes, memory and device: importing it loads no filter."""
    code = ("import sys, gpulf.planner; bad = [m for m in ('gpulf.hybrid', 'gpulf.reference', 'gpulf.ops', "
            "'gpulf.backends', 'gpulf.filtering', 'gpulf.fir', 'gpulf.design') if m in sys.modules]; print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=pathlib.Path(__file__).resolve().parent.parent, env={**os.environ, "PYTHONPATH": "."})
    assert out.stdout.strip() == "[]"


def _imports(path: pathlib.Path, name: str, mods: set[str]) -> set[str]:
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for nd in ast.walk(ast.parse(path.read_text())):
        if isinstance(nd, ast.ImportFrom):
            base = pkg
            for _ in range(max(nd.level - 1, 0)):
                base = base.rsplit(".", 1)[0]
            mod = (base + "." + nd.module if nd.module else base) if nd.level else (nd.module or "")
            targets = [mod] + [mod + "." + a.name for a in nd.names]
        elif isinstance(nd, ast.Import):
            targets = [a.name for a in nd.names]
        else:
            continue
        found |= {t for t in targets if t in mods and t != name and t != "gpulf" and not name.startswith(t + ".")}
    return found


def test_no_import_cycle_in_the_package():
    """No two gpulf modules import each other, directly or through others (inside functions
    too): the layers point down, entry over methods over helpers."""
    root = pathlib.Path(__file__).resolve().parent.parent / "gpulf"
    paths = {}
    for p in root.rglob("*.py"):
        n = ".".join(p.relative_to(root.parent).with_suffix("").parts)
        paths[n[: -len(".__init__")] if n.endswith(".__init__") else n] = p
    edges = {m: _imports(p, m, set(paths)) for m, p in paths.items()}
    # depth-first search for a back edge
    state: dict[str, int] = {}

    def visit(m, trail):
        state[m] = 1
        for t in sorted(edges[m]):
            if state.get(t) == 1:
                raise AssertionError("import cycle: " + " -> ".join(trail[trail.index(t):] + [t]))
            if t not in state:
                visit(t, trail + [t])
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m, [m])
    assert edges["gpulf.planner"].isdisjoint({"gpulf.hybrid", "gpulf.reference", "gpulf.ops", "gpulf.filtering"})
