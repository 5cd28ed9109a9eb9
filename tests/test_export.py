"""gpulf export: the exported C / OpenCL renderer against gpulf.render_slice and the exact filter.

The exported C is compiled with ``gcc -std=c99 -Wall -Wextra -Werror``, run on small light
fields and compared with :func:`gpulf.render_slice` on the same (stored) taps: float32 to
1e-5; every precision within the bound of :mod:`gpulf.precision` against the exact
filter (float64 sums of the source taps, computed independently here). The OpenCL host runs
against PoCL through the system ICD loader; the aarch64 build runs under qemu-aarch64.

Tests that need a missing tool skip with the reason; CI sets
``GPULF_REQUIRE_TOOLS`` to include ``gcc,aarch64,qemu,opencl-host`` so that they fail instead.
"""

from __future__ import annotations

import functools
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import gpulf
from gpulf import backends, design, fir, reference
from gpulf.backends import kernel_dir
from gpulf.errors import BackendError, InputFileNotFoundError, ParameterError, ParameterTypeError
from gpulf.export import PRECISIONS, error_bound, export, quantise, toolchain, workspace_bytes
from gpulf.export.layout import layout
from gpulf.precision import BLOCK

TOOLS = ("gcc", "aarch64", "qemu", "opencl-host")
#: The tools of this file that GPULF_REQUIRE_TOOLS names (it also names other files' tools, e.g. browser).
REQUIRED = {n.strip() for n in os.environ.get("GPULF_REQUIRE_TOOLS", "").split(",")} & set(TOOLS)
PASSBAND = design.passband("hyperfan", slope1=0, slope2=1, bw=0.1)
VIEWS = (3, 3)
NTAPS = 1500


@functools.lru_cache(maxsize=None)
def _missing(name: str) -> str | None:
    """Why the tool ``name`` is not usable here, or None."""
    if name == "gcc":
        return None if toolchain.find("gcc") and toolchain.find("make") else "gcc and make are not installed"
    if name == "aarch64":
        return None if toolchain.find(toolchain.CROSS_CC) else f"{toolchain.CROSS_CC} is not installed (Debian: gcc-aarch64-linux-gnu)"
    if name == "qemu":
        return None if toolchain.find(toolchain.EMULATOR) else f"{toolchain.EMULATOR} is not installed (Debian: qemu-user)"
    if name == "opencl-host":
        if _missing("gcc"):
            return "no C compiler for the OpenCL host"
        if toolchain.pocl_library() is None:
            return "no pip PoCL (pocl-binary-distribution, extra gpulf[opencl])"
        with tempfile.TemporaryDirectory() as tmp:
            src = Path(tmp) / "t.c"
            src.write_text("#define CL_TARGET_OPENCL_VERSION 120\n#include <CL/cl.h>\n"
                           "int main(void) { cl_uint n; return (int)clGetPlatformIDs(0, NULL, &n); }\n")
            p = subprocess.run(["gcc", str(src), "-o", str(Path(tmp) / "t"), "-lOpenCL"], capture_output=True, text=True)
        if p.returncode != 0:
            return "no OpenCL headers or loader (Debian: opencl-headers ocl-icd-opencl-dev)"
        return None
    raise AssertionError(name)


def need(*names: str) -> None:
    """Skip (or, for a tool in GPULF_REQUIRE_TOOLS, fail) unless every tool is usable."""
    for name in names:
        why = _missing(name)
        if why is None:
            continue
        if name in REQUIRED:
            pytest.fail(f"GPULF_REQUIRE_TOOLS requires {name}: {why}")
        pytest.skip(why)


@pytest.mark.parametrize("name", sorted(REQUIRED) or ["(none required)"])
def test_required_tools_present(name):
    """A tool CI requires that is missing fails here, not only in the tests using it."""
    if not REQUIRED:
        return
    assert _missing(name) is None, _missing(name)


# --- fixtures -----------------------------------------------------------------------------------


@functools.lru_cache(maxsize=None)
def source_taps() -> fir.Taps:
    """The test filter: the largest 1,500 taps of a hyperfan on a 3x3 grid (both signs)."""
    return fir.design(PASSBAND, views=VIEWS).keep(count=NTAPS)


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    """One export per precision, with its gcc -Werror build of gpulf_render."""
    need("gcc")
    root = tmp_path_factory.mktemp("exports")
    out = {}
    for p in PRECISIONS:
        e = export(root / p, source_taps(), precision=p)
        out[p] = (e, toolchain.build(e.path, cflags=toolchain.STRICT))
    return out


def light_field(dtype: str, shape=(3, 3, 13, 11, 3), seed: int = 0) -> np.ndarray:
    """Samples over the whole range of ``dtype``; float32 in [0, 1] with two NaN and one huge sample."""
    rng = np.random.default_rng(seed)
    if dtype == "float32":
        lf = rng.random(shape, dtype=np.float32)
        flat = lf.reshape(-1)
        if flat.size > 8:
            flat[[3, flat.size // 2]] = np.nan
            flat[flat.size - 5] = 1e20  # beyond 1e15: invalid, as in gpulf
        return lf
    top = np.iinfo(dtype).max
    return rng.integers(0, top + 1, size=shape).astype(dtype)


def exact(lf: np.ndarray, taps: fir.Taps, view) -> np.ndarray:
    """The exact filter, independently of the code under test: the float64 FFT linear
    convolution of the same taps (gpulf.reference), normalised, at ``view``."""
    x, w, _ = reference.prepare(lf, dtype=np.float64)
    k, origin = taps.to_kernel()
    y, _ = reference.convolve_fft(x, k, origin, w, return_weight=True, clamp=False)
    return y[view]


# --- precision: pure Python -------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 400), scale=st.floats(1e-6, 1e3), seed=st.integers(0, 2**31 - 1))
def test_quantise_scaling_and_budget(n, scale, seed):
    """int16: |w_q| <= 32767, the rounding at most half a step, and the 32-bit budget
    L1_q (2^b - 1) <= 2^31 - 1; float16: relative rounding <= 2^-11 above the subnormals."""
    rng = np.random.default_rng(seed)
    offsets = np.stack(np.unravel_index(rng.choice(9 * 9 * 21 * 21, n, replace=False), (9, 9, 21, 21)), 1) - [4, 4, 10, 10]
    w = (rng.standard_normal(n) * scale).astype(np.float32)
    w[w == 0] = scale
    taps = fir.Taps(offsets, w)
    src = taps.weights.astype(np.float64)
    q = quantise(taps, "int16")
    assert np.abs(q.stored.astype(np.int64)).max() <= 32767
    assert q.l1_q * (2**q.sample_bits_max - 1) <= 2**31 - 1 and 1 <= q.sample_bits_max <= 16
    hat = np.zeros(n)
    hat[q.kept] = q.weights
    assert np.all(np.abs(hat - src) <= 2.0 ** -(q.shift + 1) * (1 + 1e-12))
    h = quantise(taps, "float16")
    hat = np.zeros(n)
    hat[h.kept] = h.weights
    assert np.ldexp(np.abs(src).max(), h.shift) < 2**15
    normal = np.ldexp(np.abs(src), h.shift) >= 2**-14
    assert np.all(np.abs(hat - src)[normal] <= 2**-11 * np.abs(src)[normal])
    assert np.all(np.abs(hat - src)[~normal] <= np.ldexp(2.0**-25, -h.shift))
    f = quantise(taps, "float32")
    assert np.array_equal(f.weights, src) and f.shift == 0 and len(f) == n


@settings(max_examples=40, deadline=None)
@given(n=st.integers(1, 300), seed=st.integers(0, 2**31 - 1))
def test_layout_groups_rebuild_the_taps(n, seed):
    """Groups (dt, ds) and rows (dv) walked in order give back every stored tap, in order."""
    rng = np.random.default_rng(seed)
    offsets = np.stack(np.unravel_index(rng.choice(5 * 5 * 15 * 15, n, replace=False), (5, 5, 15, 15)), 1) - [2, 2, 7, 7]
    stored = quantise(fir.Taps(offsets, rng.random(n) + 0.1), "float32")
    lay = layout(stored)
    rebuilt = []
    for dt, ds, dv0, dv1, r0, nr in lay.groups:
        for dv, i0, ni in lay.rows[r0:r0 + nr]:
            assert dv0 <= dv <= dv1
            rebuilt += [(dt, ds, dv, lay.du[i]) for i in range(i0, i0 + ni)]
    assert np.array_equal(np.array(rebuilt), stored.offsets)


def test_export_validates_before_writing(tmp_path):
    with pytest.raises(ParameterError, match="precision"):
        export(tmp_path / "a", source_taps(), precision="int8")
    with pytest.raises(ParameterError, match="views"):
        export(tmp_path / "a", PASSBAND)
    with pytest.raises(ParameterTypeError, match="Taps or a passband"):
        export(tmp_path / "a", 3.0)
    with pytest.raises(ParameterError, match="fraction"):
        export(tmp_path / "a", source_taps(), keep=1.5)
    with pytest.raises(InputFileNotFoundError):
        export(tmp_path / "no" / "a", source_taps())
    assert list(tmp_path.iterdir()) == []
    other = tmp_path / "other"
    other.mkdir()
    (other / "mine.txt").write_text("keep me")
    with pytest.raises(ParameterError, match="not a gpulf export"):
        export(other, source_taps())
    assert [p.name for p in other.iterdir()] == ["mine.txt"]


def test_export_replaces_an_export_and_leaves_nothing_half_written(tmp_path, monkeypatch):
    out = tmp_path / "e"
    first = export(out, source_taps(), precision="int16")
    assert json.loads((out / "filter.json").read_text())["precision"] == "int16"
    from gpulf.export import folder

    def broken(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(folder, "cl_tuning_header", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        export(out, source_taps(), precision="float32")
    assert json.loads((out / "filter.json").read_text())["precision"] == "int16"  # the old export stands
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e"]  # no temporary folder left
    monkeypatch.undo()
    second = export(out, source_taps(), precision="float16")
    assert json.loads((out / "filter.json").read_text())["precision"] == "float16"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e"]
    assert len(first.stored) == len(second.stored) == NTAPS


def test_export_copies_the_shipped_kernels_and_documents_the_filter(tmp_path):
    e = export(tmp_path / "e", PASSBAND, views=VIEWS, keep=0.02, precision="int16")
    for cl in kernel_dir().glob("*.cl"):
        assert (e.path / "kernels" / cl.name).read_bytes() == cl.read_bytes()
    text = (e.path / "README.md").read_text()
    assert "(2 C + 1) L R" in text and "int16" in text and "$" not in text.replace("$PWD", "")
    rec = json.loads((e.path / "filter.json").read_text())
    assert rec["filter"]["kind"] == "hyperfan" and rec["views"] == [3, 3] and rec["kernel"] == "convolve_views"
    assert rec["taps"] == len(e.stored) and rec["weight_shift"] == e.stored.shift
    # the passband path designs gpulf.filter's spatial taps: the largest 2 % of the canonical kernel
    K = fir.kernel_support(PASSBAND, VIEWS)
    assert rec["source_taps"] == gpulf.filtering.taps_for(PASSBAND, K, 0.02).weights.size


# --- the C renderer on the host ---------------------------------------------------------------------


@pytest.mark.parametrize("dtype", ["uint8", "uint16", "float32"])
@pytest.mark.parametrize("view", [(1, 1), (0, 2)])
def test_float32_matches_render_slice(exports, dtype, view):
    e, binary = exports["float32"]
    lf = light_field(dtype)
    img, _ = toolchain.render(binary, lf, view)
    ref = gpulf.render_slice(lf, e.stored.taps(), view)
    assert np.abs(img - ref).max() <= 1e-5
    y, bound = error_bound(lf, e.source, e.stored, view, dtype)
    assert np.allclose(y, exact(lf, e.source, view), atol=1e-9)  # the bound's own y is the FFT's
    assert np.all(np.abs(img - np.clip(y, 0, 1)) <= bound)


@pytest.mark.parametrize("precision", ["float16", "int16"])
@pytest.mark.parametrize("dtype", ["uint8", "uint16", "float32"])
def test_reduced_precisions_within_their_bound(exports, precision, dtype):
    """Against the exact filter of the source taps: within the derived bound, which is small
    (not vacuous); against render_slice with the stored taps only the arithmetic remains."""
    e, binary = exports[precision]
    lf = light_field(dtype)
    view = (1, 1)
    img, _ = toolchain.render(binary, lf, view)
    y = exact(lf, e.source, view)
    y_b, bound = error_bound(lf, e.source, e.stored, view, dtype)
    assert np.allclose(y_b, y, atol=1e-9)
    err = np.abs(img - np.clip(y, 0, 1))
    assert np.all(err <= bound), f"worst excess {np.max(err - bound)}"
    assert bound.max() < 5e-3 and np.max(err / bound) > 0.05  # small, and within 20x of the worst error
    stored_ref = gpulf.render_slice(lf, e.stored.taps(), view)
    if precision == "float16":
        assert np.abs(img - stored_ref).max() <= 1e-5
    else:  # only the samples' quantisation and the rounded division remain
        from gpulf.precision import sample_error

        e_x = sample_error(e.stored, dtype)
        _, wsum = gpulf.render_slice(lf, fir.Taps(e.stored.offsets, np.abs(e.stored.weights)), view,
                                     return_weight=True, clamp=False)
        _, b_hat = gpulf.render_slice(lf, e.stored.taps(), view, return_weight=True, clamp=False)
        assert np.all(np.abs(img - stored_ref) <= (e_x * wsum / np.abs(b_hat) + 2.0**-17 + 1e-6)[..., None])


def test_int16_uint8_keeps_every_sample_bit(exports):
    e, _ = exports["int16"]
    from gpulf.precision import sample_bits, sample_error

    assert e.stored.sample_bits_max >= 8, "the test filter should leave room for 8-bit samples"
    assert sample_bits(e.stored, "uint8") == 8 and sample_error(e.stored, "uint8") == 2.0**-24


def test_int16_sums_cannot_overflow_at_the_worst_input(exports):
    """Samples at full scale wherever a tap is positive and 0 where it is negative drive the
    centre pixel's channel sum to its largest magnitude, L1 of the positive taps: no wrap."""
    e, binary = exports["int16"]
    nt, ns, nv, nu, nc = 3, 3, 21, 21, 1
    lf = np.zeros((nt, ns, nv, nu, nc), np.uint16)
    view, centre = (1, 1), (10, 10)
    for (dt, ds, dv, du), w in zip(e.stored.offsets, e.stored.weights):
        t, s, v, u = 1 + dt, 1 + ds, centre[0] + dv, centre[1] + du
        if w > 0 and 0 <= t < nt and 0 <= s < ns and 0 <= v < nv and 0 <= u < nu:
            lf[t, s, v, u, 0] = 65535
    img, _ = toolchain.render(binary, lf, view, args=["--no-clamp"])
    y, bound = error_bound(lf, e.source, e.stored, view, "uint16")
    assert y[centre][0] > 1.5  # a large, unclamped sum of the positive taps
    assert np.all(np.abs(img - y) <= bound)


def test_kahan_per_term_build_within_its_bound(exports, tmp_path):
    e, _ = exports["float32"]
    folder = export(tmp_path / "k", e.source, precision="float32").path
    binary = toolchain.build(folder, cflags=toolchain.STRICT + " -DGPULF_BLOCK=1")
    lf = light_field("float32")
    img, _ = toolchain.render(binary, lf, (1, 1))
    y, bound = error_bound(lf, e.source, e.stored, (1, 1), "float32", block=1)
    assert np.all(np.abs(img - np.clip(y, 0, 1)) <= bound)
    assert np.abs(img - gpulf.render_slice(lf, e.stored.taps(), (1, 1))).max() <= 1e-5


def test_float16_subnormal_weights_convert_exactly(tmp_path):
    """Weights below 2^-28 of the largest are binary16 subnormals after scaling (2^-40 of it
    rounds to 0): the C conversion of those bit patterns must equal numpy's."""
    need("gcc")
    taps = fir.Taps([[0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0], [0, 0, -1, -1], [0, 0, 1, 1], [0, 0, 0, -1]],
                    [1.0, 2.0**-26, -(2.0**-33), 0.25, 2.0**-40, 1.2345e-9])
    e = export(tmp_path / "h", taps, precision="float16")
    assert e.stored.dropped == 1
    subnormal = (e.stored.stored & 0x7C00) == 0
    assert subnormal.sum() == 2
    binary = toolchain.build(e.path, cflags=toolchain.STRICT)
    lf = light_field("float32", (1, 1, 6, 7, 1))
    img, _ = toolchain.render(binary, lf, (0, 0), args=["--no-clamp"])
    ref = gpulf.render_slice(lf, e.stored.taps(), (0, 0), backend="numpy", precision="double", clamp=False)
    assert np.abs(img - ref).max() <= 1e-6


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(nt=st.integers(1, 4), ns=st.integers(1, 4), nv=st.integers(1, 9), nu=st.integers(1, 9),
       nc=st.sampled_from([1, 3]), dtype=st.sampled_from(["uint8", "uint16", "float32"]), data=st.data())
def test_any_shape_and_view_matches_render_slice(exports, nt, ns, nv, nu, nc, dtype, data):
    """One-view grids, one-pixel images, views at every corner: the float32 renderer still
    equals render_slice (taps off the grid or the image are zero padding)."""
    e, binary = exports["float32"]
    view = (data.draw(st.integers(0, nt - 1)), data.draw(st.integers(0, ns - 1)))
    lf = light_field(dtype, (nt, ns, nv, nu, nc), seed=nt * 1000 + nv)
    img, _ = toolchain.render(binary, lf, view)
    ref = gpulf.render_slice(lf, e.stored.taps(), view)
    assert np.abs(img - ref).max() <= 1e-5


def test_all_invalid_input_gives_zeros(exports):
    _, binary = exports["float32"]
    lf = np.full((3, 3, 4, 5, 1), np.nan, np.float32)
    img, _ = toolchain.render(binary, lf, (1, 1))
    assert np.array_equal(img, np.zeros_like(img))


def _pnm(path: Path) -> np.ndarray:
    data = path.read_bytes()
    m = re.match(rb"(P[56])\s+(\d+)\s+(\d+)\s+(\d+)\s", data)
    assert m, data[:20]
    w, h, top = int(m.group(2)), int(m.group(3)), int(m.group(4))
    c = 3 if m.group(1) == b"P6" else 1
    dt = np.dtype(">u2") if top > 255 else np.dtype("u1")
    return np.frombuffer(data[m.end():], dt).reshape(h, w, c), top


@pytest.mark.parametrize("precision", ["float32", "int16"])
@pytest.mark.parametrize("nc, bits", [(3, 8), (1, 16)])
def test_ppm_and_pgm_output(exports, tmp_path, precision, nc, bits):
    e, binary = exports[precision]
    lf = light_field("uint16", (3, 3, 9, 8, nc))
    raw, out = tmp_path / "in.raw", tmp_path / ("out.ppm" if nc == 3 else "out.pgm")
    args = toolchain.write_raw(raw, lf)
    p = toolchain.run(binary, [raw, out, *args, "--view", "1", "1", "--bits", str(bits)])
    assert p.returncode == 0, p.stderr
    img, top = _pnm(out)
    assert top == 2**bits - 1
    ref = np.clip(gpulf.render_slice(lf, e.stored.taps(), (1, 1)), 0, 1) * top
    tol = 0.51 + (2e-3 * top if precision == "int16" else 1e-5 * top)
    assert np.abs(img - ref).max() <= tol


@pytest.mark.parametrize("args, rc, words", [
    (["--shape", "3", "3", "4", "4", "1", "--dtype", "uint8", "--view", "1", "1"], 1, "has 10 bytes"),
    (["--shape", "3", "3", "4", "4", "1", "--dtype", "int8", "--view", "1", "1"], 2, "--dtype"),
    (["--shape", "3", "3", "4", "4", "1", "--dtype", "uint8", "--view", "3", "1"], 2, "outside"),
    (["--shape", "3", "3", "4", "4", "2", "--dtype", "uint8", "--view", "1", "1"], 2, "1 or 3 channels"),
    (["--shape", "3", "3", "0", "4", "1", "--dtype", "uint8", "--view", "1", "1"], 2, ">= 1"),
    (["--dtype", "uint8", "--view", "1", "1"], 2, "--shape"),
    (["--bogus"], 2, "unknown option"),
])
def test_c_cli_errors_are_one_line_and_write_nothing(exports, tmp_path, args, rc, words):
    _, binary = exports["int16"]
    raw, out = tmp_path / "in.raw", tmp_path / "out.pfm"
    raw.write_bytes(b"0123456789")
    p = toolchain.run(binary, [raw, out, *args])
    assert p.returncode == rc and words in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    assert sorted(x.name for x in tmp_path.iterdir()) == ["in.raw"]


# --- memory ----------------------------------------------------------------------------------


def _info(binary, shape, dtype="uint8", view=(1, 1)) -> dict:
    p = toolchain.run(binary, ["--info", "--shape", *map(str, shape), "--dtype", dtype, "--view", *map(str, view)])
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


@pytest.mark.parametrize("precision", PRECISIONS)
def test_workspace_is_the_formula_and_does_not_grow_with_nv(exports, precision):
    e, binary = exports[precision]
    lay = layout(e.stored)
    spans = lay.groups[:, 3] - lay.groups[:, 2] + 1
    sizes = {}
    for nv in (int(spans.max()), 200, 5000):
        for dtype in ("uint8", "float32"):
            shape = (3, 3, nv, 64, 3)
            got = _info(binary, shape, dtype)["workspace_bytes"]
            assert got == workspace_bytes(lay, precision, shape, (1, 1), dtype, BLOCK)
            sizes[nv, dtype] = got
    assert sizes[200, "uint8"] == sizes[5000, "uint8"] == sizes[int(spans.max()), "uint8"]
    # affine in the width, up to 16 bytes of alignment per part
    w = [_info(binary, (3, 3, 200, nu, 3))["workspace_bytes"] for nu in (64, 640, 1216)]
    assert abs((w[2] - w[1]) - (w[1] - w[0])) <= 128 and w[2] > w[1] > w[0]


@pytest.mark.skipif(sys.platform != "linux", reason="the peak resident set is read from /proc/self/status")
def test_measured_peak_memory_does_not_grow_with_nv(exports, tmp_path):
    """The process's own peak resident set (VmHWM, printed by --time) for a light field 64
    times taller grows by far less than one view: the rows stream through a ring, the file
    is read with stdio, never mapped."""
    _, binary = exports["int16"]
    peaks = {}
    for nv in (32, 2048):
        lf = light_field("uint8", (3, 3, nv, 256, 3), seed=nv)
        _, err = toolchain.render(binary, lf, (1, 1), args=["--time"])
        peaks[nv] = json.loads(err.strip().splitlines()[-1])["peak_rss_bytes"]
    view_bytes = 2048 * 256 * 3
    assert peaks[2048] - peaks[32] < view_bytes / 4, peaks


# --- OpenCL host and Arm ---------------------------------------------------------------------


@pytest.mark.parametrize("precision", ["float32", "int16"])
@pytest.mark.parametrize("dtype", ["uint8", "float32"])
def test_opencl_host_runs_the_shipped_kernel_on_pocl(exports, tmp_path, precision, dtype):
    need("gcc", "opencl-host")
    e, _ = exports[precision]
    folder = export(tmp_path / "cl", e.source, precision=precision).path
    binary = toolchain.build(folder, cflags=toolchain.STRICT, target="gpulf_cl")
    env = toolchain.pocl_env(tmp_path)
    lf = light_field(dtype)  # float32: NaN samples, so the kernel runs with HAS_WEIGHT=1
    for view in ((1, 1), (2, 0)):
        img, err = toolchain.render(binary, lf, view, env=env, args=["--time"])
        device = json.loads(err.strip().splitlines()[-1])["device"]
        assert any(b == "opencl" and d.startswith(device) for b, d in backends.available())  # gpulf's PoCL device
        ref = gpulf.render_slice(lf, e.stored.taps(), view)
        assert np.abs(img - ref).max() <= 1e-5


def test_opencl_host_reports_a_missing_kernel_folder(exports, tmp_path):
    need("gcc", "opencl-host")
    e, _ = exports["float32"]
    folder = export(tmp_path / "cl", e.source).path
    binary = toolchain.build(folder, cflags=toolchain.STRICT, target="gpulf_cl")
    with pytest.raises(BackendError, match="kernel source .*nowhere/compensated.cl"):
        toolchain.render(binary, light_field("uint8"), (1, 1), env=toolchain.pocl_env(tmp_path),
                         args=["--kernels", str(tmp_path / "nowhere")])


@pytest.fixture(scope="module")
def arm_builds(exports):
    need("gcc", "aarch64", "qemu")
    out = {}
    for p, (e, _) in exports.items():
        folder = e.path.parent / f"{p}-arm"
        export(folder, e.source, precision=p)
        out[p] = toolchain.build(folder, cc=toolchain.CROSS_CC, cflags=toolchain.STRICT, ldflags="-static")
    return out


@pytest.mark.parametrize("precision", PRECISIONS)
def test_aarch64_build_under_qemu(exports, arm_builds, precision):
    binary = arm_builds[precision]
    header = binary.read_bytes()[:20]
    assert header[:4] == b"\x7fELF" and int.from_bytes(header[18:20], "little") == 183  # EM_AARCH64
    e, _ = exports[precision]
    for dtype in ("uint8", "float32"):
        lf = light_field(dtype)
        img, _ = toolchain.render(binary, lf, (1, 1), emulator=toolchain.EMULATOR)
        if precision == "float32":
            assert np.abs(img - gpulf.render_slice(lf, e.stored.taps(), (1, 1))).max() <= 1e-5
        y, bound = error_bound(lf, e.source, e.stored, (1, 1), dtype)
        assert np.all(np.abs(img - np.clip(y, 0, 1)) <= bound)


# --- the command -----------------------------------------------------------------------------


def gpulf_cli(*args):
    return subprocess.run([sys.executable, "-m", "gpulf", *map(str, args)], capture_output=True, text=True)


def test_cli_passband_writes_a_folder_that_builds(tmp_path):
    need("gcc")
    out = tmp_path / "hf"
    p = gpulf_cli("export", out, "--hyperfan", "0", "1", "--bw", "0.1", "--views", "3", "3", "--keep", "0.02",
                  "--precision", "int16")
    assert p.returncode == 0, p.stderr
    assert "int16" in p.stderr and str(out) in p.stderr
    rec = json.loads((out / "filter.json").read_text())
    K = fir.kernel_support(PASSBAND, VIEWS)
    want = quantise(gpulf.filtering.taps_for(PASSBAND, K, 0.02), "int16")
    assert rec["taps"] == len(want) and rec["weight_shift"] == want.shift
    binary = toolchain.build(out, cflags=toolchain.STRICT)
    lf = light_field("uint8")
    img, _ = toolchain.render(binary, lf, (1, 1))
    ref = gpulf.render_slice(lf, want.taps(), (1, 1))
    assert np.abs(img - ref).max() <= 2e-3


def test_cli_taps_file_and_auto_from_a_sample(tmp_path):
    from gpulf import io, tune
    from tests._synth import plane_lf

    taps_file = tmp_path / "t.npz"
    source_taps().save(taps_file)
    p = gpulf_cli("export", tmp_path / "a", "--taps", taps_file, "--keep", "500", "--precision", "float16")
    assert p.returncode == 0, p.stderr
    rec = json.loads((tmp_path / "a" / "filter.json").read_text())
    assert rec["source_taps"] == 500 and rec["precision"] == "float16"

    rng = np.random.default_rng(1)
    lf = plane_lf(7, 7, 32, 0.5)[..., None]
    lf = (lf + 0.05 * rng.standard_normal(lf.shape)).astype(np.float32)
    io.write(tmp_path / "s.npz", gpulf.LightField(lf))
    p = gpulf_cli("export", tmp_path / "b", "--plane", "0.5", "--auto", "--sample", tmp_path / "s.npz", "--keep", "300")
    assert p.returncode == 0, p.stderr
    rec = json.loads((tmp_path / "b" / "filter.json").read_text())
    tuned = tune.auto(lf, family="plane", fixed={"slope": 0.5}).passband
    assert rec["views"] == [7, 7] and rec["filter"] == tuned.to_dict()


@pytest.mark.parametrize("args, words", [
    ([], "choose a passband"),
    (["--hyperfan", "0", "1"], "--views"),
    (["--auto", "--views", "3", "3"], "--sample"),
    (["--hyperfan", "0", "1", "--views", "3", "3", "--precision", "int8"], "invalid choice"),
    (["--hyperfan", "0", "1", "--views", "3", "3", "--keep", "0"], "--keep"),
    (["--taps", "t.npz", "--plane", "1"], "drop the passband"),
    (["--taps", "nowhere.npz"], "not found"),
    (["--auto", "--bw", "0.1", "--sample", "s.npz"], "drop --bw"),
    (["--plane", "1", "--auto", "--sample", "nowhere.npz"], "no such file"),
])
def test_cli_usage_errors(tmp_path, args, words):
    p = gpulf_cli("export", tmp_path / "x", *args)
    assert p.returncode in (1, 2) and words in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_cli_fuzzed_arguments_exit_cleanly(tmp_path, data):
    """Plausible and bad option values: exit 0, 1 or 2 with at most one error line, never a
    traceback, and a folder only on success."""
    import contextlib
    import io as _io

    from gpulf import io
    from gpulf.cli import main

    sample = tmp_path / "lf.npz"
    if not sample.exists():
        io.write(sample, np.random.default_rng(1).random((3, 3, 6, 6, 1)).astype(np.float32))
        (tmp_path / "bad.npz").write_bytes(b"PK\x03\x04 not really")
    options = {
        "--hyperfan": [["0", "1"], ["1", "0"], ["0", "nan"]], "--plane": [["0.5"], ["1e13"]], "--gaussian": [[]],
        "--bw": [["0.1"], ["0"], ["-1"]], "--views": [["1", "1"], ["3", "3"], ["0", "2"], ["2", "-1"]],
        "--keep": [["0.05"], ["40"], ["1"], ["0"], ["2.5"]], "--precision": [["float32"], ["float16"], ["int16"], ["x"]],
        "--auto": [[]], "--sample": [[str(sample)], [str(tmp_path / "bad.npz")], [str(tmp_path / "none.npz")]],
        "--taps": [[str(tmp_path / "bad.npz")], [str(tmp_path / "none.npz")]],
    }
    names = data.draw(st.lists(st.sampled_from(sorted(options)), max_size=4, unique=True))
    out = Path(tempfile.mkdtemp(dir=tmp_path)) / "out"  # a fresh name per example
    argv = ["export", str(out)]
    for name in names:
        argv += [name, *data.draw(st.sampled_from(options[name]))]
    err = _io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(_io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
    text = err.getvalue()
    assert code in (0, 1, 2), (argv, code, text)
    assert "internal error" not in text and "Traceback" not in text, (argv, text)
    assert len([ln for ln in text.splitlines() if "error" in ln]) <= 1, (argv, text)
    assert out.is_dir() == (code == 0), (argv, code, text)
