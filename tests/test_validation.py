"""Input validation across the public API: every bad argument is refused before any work with
a :class:`gpulf.GpulfError` that is also the built-in exception a caller expects, and whose
message names the parameter (and, where there is one, the value and the allowed range).

The table ``CASES`` walks the API module by module: ``(id, callable, args, kwargs, expected
exception, words that must appear in the message)``. A raw NumPy/SciPy exception, a silent
acceptance or a vague message fails.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

import gpulf
from gpulf import (
    backends,
    backscatter,
    design,
    fftengine,
    filtering,
    fir,
    geometry,
    hybrid,
    io,
    metrics,
    noise,
    ops,
    pipeline,
    planner,
    reference,
    simulate,
    tune,
)
from gpulf.errors import (
    FormatError,
    GpulfError,
    InputFileNotFoundError,
    ParameterError,
    ParameterTypeError,
)

SH = (3, 3, 8, 8)
LF = np.random.default_rng(0).random(SH + (1,)).astype(np.float32)
LF4 = LF[..., 0]
IMG = LF[1, 1]
PB = design.passband("hyperfan", slope1=0, slope2=1, bw=0.1)
H = PB(SH)
TAPS = fir.design(PB, support=(5, 5, 5, 5))
KER, ORIG = TAPS.to_kernel()
GEO = geometry.Geometry()
NAN = float("nan")
INF = float("inf")
PE, PTE, NF = ParameterError, ParameterTypeError, InputFileNotFoundError


def _case(id, fn, args=(), kwargs=None, exc=PE, words=()):
    return pytest.param(fn, args, kwargs or {}, exc, words, id=id)


CASES = [
    # --- design -----------------------------------------------------------------------
    _case("plane-typo-option", design.plane, (SH, 0, 0.1), {"rollof": "butter"}, PTE, ("rollof", "rolloff")),
    _case("plane-bad-rolloff", design.plane, (SH, 0, 0.1), {"rolloff": "box"}, PE, ("rolloff", "gaussian", "box")),
    _case("plane-bw-zero", design.plane, (SH, 0, 0), {}, PE, ("bw", "got 0")),
    _case("plane-bw-negative", design.plane, (SH, 0, -0.1), {}, PE, ("bw", "-0.1")),
    _case("plane-bw-nan", design.plane, (SH, 0, NAN), {}, PE, ("bw", "finite")),
    _case("plane-bw-inf", design.plane, (SH, 0, INF), {}, PE, ("bw", "finite")),
    _case("plane-bw-str", design.plane, (SH, 0, "0.1"), {}, PTE, ("bw", "real number")),
    _case("plane-slope-nan", design.plane, (SH, NAN, 0.1), {}, PE, ("slope", "finite")),
    _case("plane-slope-huge", design.plane, (SH, 1e13, 0.1), {}, PE, ("slope", "1e+12", "10000000000000")),
    _case("plane-shape-3d", design.plane, ((3, 3, 8), 0, 0.1), {}, PE, ("shape", "4 entries")),
    _case("plane-shape-zero", design.plane, ((3, 0, 8, 8), 0, 0.1), {}, PE, ("shape[1]", "got 0")),
    _case("plane-shape-float", design.plane, ((3, 2.5, 8, 8), 0, 0.1), {}, PE, ("shape[1]", "integer")),
    _case("plane-shape-none", design.plane, (None, 0, 0.1), {}, PTE, ("shape",)),
    _case("plane-order-zero", design.plane, (SH, 0, 0.1), {"rolloff": "butter", "order": 0}, PE, ("order",)),
    _case("plane-precision", design.plane, (SH, 0, 0.1), {"precision": "half"}, PE, ("precision", "single", "half")),
    _case("plane-extent-neg", design.plane, (SH, 0, 0.1), {"extent": -1}, PE, ("extent", "-1")),
    _case("plane-aspect-len", design.plane, (SH, 0, 0.1), {"aspect": (1, 1)}, PE, ("aspect", "4 entries")),
    _case("plane-aliased-str", design.plane, (SH, 0, 0.1), {"aliased": "yes"}, PTE, ("aliased", "True or False")),
    _case("line2d-shape", design.line2d, ((8,), 0, 0.1), {}, PE, ("shape", "2 entries")),
    _case("fan2d-slope-inf", design.fan2d, ((8, 8), 0, INF, 0.1), {}, PE, ("slope2", "finite")),
    _case("dualfan-aspect-len", design.dualfan, (SH, 0, 1, 0.1), {"aspect": (1, 1, 1)}, PE, ("aspect", "4 entries")),
    _case("dualfan-typo", design.dualfan, (SH, 0, 1, 0.1), {"extend": 2}, PTE, ("extend", "extent")),
    _case("hypercone-method", design.hypercone, (SH, 0.1), {"method": "rotate"}, PE, ("method", "rotated", "rotate")),
    _case("hyperfan-hcbw", design.hyperfan, (SH, 0, 1, 0.1), {"hypercone_bw": 0}, PE, ("hypercone_bw",)),
    _case("hyperfan-typo", design.hyperfan, (SH, 0, 1, 0.1), {"hypercone_bandwidth": 0.1}, PTE,
          ("hypercone_bandwidth",)),
    _case("gaussian-bw", design.gaussian, (SH, -1), {}, PE, ("bw",)),
    _case("combine-none", design.combine, (), {}, PE, ("at least one",)),
    _case("combine-shapes", design.combine, (H, H[:1]), {}, PE, ("shape",)),
    _case("combine-int", design.combine, (H, H.astype(np.int32)), {}, PTE, ("float",)),
    _case("selectivity-thr", design.selectivity, (H, 2.0), {}, PE, ("threshold", "[0, 1]")),
    _case("selectivity-empty", design.selectivity, (np.zeros(0),), {}, PE, ("empty",)),
    _case("frequency-axis-n", design.frequency_axis, (0,), {}, PE, ("n", "got 0")),
    _case("passband-kind", design.passband, ("hyperfun",), {"bw": 0.1}, PE, ("kind", "hyperfan", "hyperfun")),
    _case("passband-unknown", design.passband, ("plane",), {"slope": 0, "bw": 0.1, "slop": 1}, PTE, ("slop",)),
    _case("passband-missing", design.passband, ("plane",), {"bw": 0.1}, PTE, ("slope",)),
    _case("passband-bad-bw", design.passband, ("plane",), {"slope": 0, "bw": -1}, PE, ("bw",)),
    # --- reference --------------------------------------------------------------------
    _case("filter-lf-3d", reference.filter_fft, (LF[0, 0], H), {}, PE, ("lf", "dimensions", "3")),
    _case("filter-lf-6d", reference.filter_fft, (LF[..., None], H), {}, PE, ("lf", "dimensions", "6")),
    _case("filter-lf-str", reference.filter_fft, (np.array([["a"]]), H), {}, PTE, ("lf", "dtype")),
    _case("filter-lf-complex", reference.filter_fft, (LF + 0j, H), {}, PTE, ("lf", "complex")),
    _case("filter-lf-ragged", reference.filter_fft, ([[1], [1, 2]], H), {}, PTE, ("lf",)),
    _case("filter-lf-empty", reference.filter_fft, (np.zeros((3, 0, 8, 8)), H), {}, PE, ("lf", "empty")),
    _case("filter-H-small", reference.filter_fft, (LF, H[:2]), {}, PE, ("H", "smaller")),
    _case("filter-H-complex", reference.filter_fft, (LF, H + 0j), {}, PTE, ("H", "complex")),
    _case("filter-H-3d", reference.filter_fft, (LF, H[0]), {}, PE, ("H", "4 dimensions")),
    _case("filter-H-nan", reference.filter_fft, (LF, np.full(SH, NAN)), {}, PE, ("H", "non-finite")),
    _case("filter-weight-shape", reference.filter_fft, (LF, H), {"weight": np.ones((3, 3, 8))}, PE,
          ("weight", "shape", "(3, 3, 8, 8)")),
    _case("filter-weight-range", reference.filter_fft, (LF, H), {"weight": np.full(SH, 2.0)}, PE,
          ("weight", "[0, 1]", "2")),
    _case("filter-weight-neg", reference.filter_fft, (LF, H), {"weight": np.full(SH, -0.5)}, PE, ("weight", "-0.5")),
    _case("filter-min-weight", reference.filter_fft, (LF, H), {"min_weight": -1}, PE, ("min_weight", "-1")),
    _case("filter-min-weight-nan", reference.filter_fft, (LF, H), {"min_weight": NAN}, PE, ("min_weight",)),
    _case("filter-precision", reference.filter_fft, (LF, H), {"precision": "quad"}, PE, ("precision", "quad")),
    _case("filter-linear-str", reference.filter_fft, (LF, H), {"linear": "yes"}, PTE, ("linear",)),
    _case("filter-clamp-str", reference.filter_fft, (LF, H), {"clamp": "no"}, PTE, ("clamp",)),
    _case("filter-normalize-int", reference.filter_fft, (LF, H), {"normalize": 2}, PTE, ("normalize",)),
    _case("filter-return-weight", reference.filter_fft, (LF, H), {"return_weight": None}, PTE, ("return_weight",)),
    _case("filter-workers", reference.filter_fft, (LF, H), {"workers": 0}, PE, ("workers",)),
    _case("convolve-kernel-3d", reference.convolve_fft, (LF, KER[0]), {}, PE, ("kernel",)),
    _case("convolve-origin", reference.convolve_fft, (LF, KER, (9, 0, 0, 0)), {}, PE, ("origin",)),
    _case("convolve-origin-len", reference.convolve_fft, (LF, KER, (0, 0)), {}, PE, ("origin",)),
    _case("convolve-origin-str", reference.convolve_fft, (LF, KER, "abcd"), {}, PTE, ("origin",)),
    _case("convolve-kernel-nan", reference.convolve_fft, (LF, np.full((3, 3, 3, 3), NAN)), {}, PE,
          ("kernel", "non-finite")),
    _case("shift-slope-nan", reference.shift_sum, (LF, NAN), {}, PE, ("slope", "finite")),
    _case("shift-slope-huge", reference.shift_sum, (LF, 1e7), {}, PE, ("slope", "1e+06", "10000000")),
    _case("shift-slope-3", reference.shift_sum, (LF, (1, 2, 3)), {}, PE, ("slope", "2 entries")),
    _case("shift-extrapolate", reference.shift_sum, (LF, 0.5), {"extrapolate": "wrap"}, PE,
          ("extrapolate", "none", "nearest", "wrap")),
    _case("shift-clamp", reference.shift_sum, (LF, 0.5), {"clamp": 1}, PTE, ("clamp",)),
    _case("shift-return-weight", reference.shift_sum, (LF, 0.5), {"return_weight": "y"}, PTE, ("return_weight",)),
    _case("impulse-3d", reference.impulse_response, (H[0],), {}, PE, ("H",)),
    # --- fir --------------------------------------------------------------------------
    _case("taps-offsets-shape", fir.Taps, (np.zeros((2, 3), int), [1, 2]), {}, PE, ("offsets", "(K, 4)")),
    _case("taps-weights-shape", fir.Taps, (np.zeros((2, 4), int), [1]), {}, PE, ("weights", "(2,)")),
    _case("taps-float-offsets", fir.Taps, ([[0.5, 0, 0, 0]], [1]), {}, PTE, ("offsets", "integers")),
    _case("taps-nan-weight", fir.Taps, ([[0, 0, 0, 0]], [NAN]), {}, PE, ("weights", "finite")),
    _case("taps-empty", fir.Taps, (np.zeros((0, 4), int), []), {}, PE, ("at least one",)),
    _case("taps-duplicate", fir.Taps, ([[0, 0, 0, 0], [0, 0, 0, 0]], [1, 2]), {}, PE, ("duplicates",)),
    _case("taps-huge-offset", fir.Taps, ([[2**40, 0, 0, 0]], [1]), {}, PE, ("int32",)),
    _case("taps-keep-none", TAPS.keep, (), {}, PTE, ("fraction", "count")),
    _case("taps-keep-both", TAPS.keep, (0.5, 3), {}, PTE, ("fraction", "count")),
    _case("taps-keep-frac", TAPS.keep, (1.5,), {}, PE, ("fraction", "1.5")),
    _case("taps-keep-frac0", TAPS.keep, (0,), {}, PE, ("fraction",)),
    _case("taps-keep-count", TAPS.keep, (), {"count": 0}, PE, ("count", "got 0")),
    _case("taps-load-missing", fir.Taps.load, ("/nonexistent/taps.npz",), {}, NF, ("/nonexistent/taps.npz",)),
    _case("design-not-callable", fir.design, (3,), {"views": (3, 3)}, PTE, ("builder", "callable")),
    _case("design-no-size", fir.design, (PB,), {}, PE, ("support", "pad", "views")),
    _case("design-even-support", fir.design, (PB, (4, 5, 5, 5)), {}, PE, ("support[0]", "odd", "4")),
    _case("design-support-len", fir.design, (PB, (5, 5, 5)), {}, PE, ("support", "4 entries")),
    _case("design-pad-huge", fir.design, (PB,), {"pad": 10**6, "views": (3, 3)}, PE, ("pad",)),
    _case("design-tol", fir.design, (PB,), {"views": (3, 3), "tol": 0.9}, PE, ("tol", "0.9")),
    _case("design-views", fir.design, (PB,), {"views": (0, 3)}, PE, ("views[0]",)),
    _case("design-wrong-shape", fir.design, (lambda sh: np.ones((1, 1, 1, 1)), (3, 3, 3, 3)), {}, PE,
          ("builder", "shape")),
    _case("kernel-support-builder", fir.kernel_support, (None, (3, 3)), {}, PTE, ("builder",)),
    # --- ops / backends ---------------------------------------------------------------
    _case("slice-taps-type", ops.render_slice, (LF, H), {"backend": "numpy"}, PTE, ("taps", "Taps")),
    _case("slice-view-range", ops.render_slice, (LF, TAPS, (3, 0)), {"backend": "numpy"}, PE,
          ("view[0]", "[0, 2]", "3")),
    _case("slice-view-neg", ops.render_slice, (LF, TAPS, (0, -1)), {"backend": "numpy"}, PE, ("view[1]", "-1")),
    _case("slice-view-type", ops.render_slice, (LF, TAPS, 4), {"backend": "numpy"}, PTE, ("view", "pair")),
    _case("slice-view-float", ops.render_slice, (LF, TAPS, (0.5, 0)), {"backend": "numpy"}, PE,
          ("view[0]", "integer")),
    _case("slice-weight-shape", ops.render_slice, (LF, TAPS), {"weight": np.ones((3, 3)), "backend": "numpy"}, PE,
          ("weight", "shape")),
    _case("slice-weight-range", ops.render_slice, (LF, TAPS), {"weight": np.full(SH, 1.5), "backend": "numpy"}, PE,
          ("weight", "[0, 1]")),
    _case("slice-backend", ops.render_slice, (LF, TAPS), {"backend": "cuda"}, PE,
          ("backend", "cuda", "opencl", "numpy")),
    _case("slice-backend-type", ops.render_slice, (LF, TAPS), {"backend": 3}, PTE, ("backend",)),
    _case("slice-device", ops.render_slice, (LF, TAPS), {"backend": "numpy", "device": "gpu7"}, PE,
          ("device", "gpu7", "cpu")),
    _case("slice-device-index", ops.render_slice, (LF, TAPS), {"backend": "numpy", "device": 5}, PE,
          ("device", "5", "range")),
    _case("slice-device-type", ops.render_slice, (LF, TAPS), {"backend": "numpy", "device": 1.5}, PTE, ("device",)),
    _case("slice-precision", ops.render_slice, (LF, TAPS), {"backend": "numpy", "precision": "half"}, PE,
          ("precision",)),
    _case("slice-min-weight", ops.render_slice, (LF, TAPS), {"backend": "numpy", "min_weight": -1}, PE,
          ("min_weight",)),
    _case("slice-clamp", ops.render_slice, (LF, TAPS), {"backend": "numpy", "clamp": "yes"}, PTE, ("clamp",)),
    _case("slice-lf-2d", ops.render_slice, (IMG, TAPS), {"backend": "numpy"}, PE, ("lf", "dimensions")),
    _case("convolve-taps", ops.convolve, (LF, None), {"backend": "numpy"}, PTE, ("taps",)),
    _case("convolve-return-weight", ops.convolve, (LF, TAPS), {"backend": "numpy", "return_weight": 1}, PTE,
          ("return_weight",)),
    _case("opsshift-slope", ops.shift_sum, (LF, NAN), {"backend": "numpy"}, PE, ("slope",)),
    _case("opsshift-extrapolate", ops.shift_sum, (LF, 0.5), {"backend": "numpy", "extrapolate": "edge"}, PE,
          ("extrapolate",)),
    _case("opsshift-return-weight", ops.shift_sum, (LF, 0.5), {"backend": "numpy", "return_weight": 0}, PTE,
          ("return_weight",)),
    _case("renderer-backend", ops.Renderer, (LF,), {"backend": "vulkan"}, PE, ("backend", "vulkan")),
    _case("backends-get", backends.get, ("metal",), {}, PE, ("backend", "metal")),
    # --- hybrid / planner / fft engines -----------------------------------------------
    _case("hybrid-lf-3d", hybrid.filter, (LF[0, 0], PB), {}, PE, ("lf", "dimensions")),
    _case("hybrid-builder", hybrid.filter, (LF, None), {}, PTE, ("builder", "callable")),
    _case("hybrid-block", hybrid.filter, (LF, PB, 0), {}, PE, ("block",)),
    _case("hybrid-block-3", hybrid.filter, (LF, PB, (2, 2, 2)), {}, PE, ("block", "2 entries")),
    _case("hybrid-memory", hybrid.filter, (LF, PB), {"memory_limit": "lots"}, PE, ("memory_limit", "lots")),
    _case("hybrid-memory-neg", hybrid.filter, (LF, PB), {"memory_limit": -5}, PE, ("memory_limit",)),
    _case("hybrid-out", hybrid.filter, (LF, PB), {"out": "out.npz"}, PE, ("out", ".npy")),
    _case("hybrid-out-shape", hybrid.filter, (LF, PB), {"out": np.zeros((3, 3, 8, 7, 1), np.float32)}, PE,
          ("out", "shape")),
    _case("hybrid-out-type", hybrid.filter, (LF, PB), {"out": [1, 2]}, PTE, ("out",)),
    _case("hybrid-engine", hybrid.filter, (LF, PB), {"engine": "fftw9"}, PE, ("engine", "fftw9")),
    _case("hybrid-precision", hybrid.filter, (LF, PB), {"precision": "x"}, PE, ("precision",)),
    _case("hybrid-support", hybrid.filter, (LF, PB), {"support": (3, 3, 3)}, PE, ("support",)),
    _case("hybrid-weight", hybrid.filter, (LF, PB), {"weight": np.ones((3, 3, 8, 9))}, PE, ("weight", "shape")),
    _case("hybrid-weight-range", hybrid.filter, (LF, PB), {"weight": np.full(SH, 7.0)}, PE, ("weight", "[0, 1]")),
    _case("planner-method", filtering.filter, (LF, PB), {"method": "fastest"}, PE, ("method", "fastest", "hybrid")),
    _case("planner-method-old", filtering.filter, (LF, PB), {"method": "spatial-slice"}, PE,
          ("spatial-slice", "now called 'spatial'")),
    _case("filter-view", filtering.filter, (LF, PB), {"view": (3, 0)}, PE, ("view[0]",)),
    _case("filter-weight-out", filtering.filter, (LF, PB), {"weight_out": "w.npz"}, PE, ("weight_out", ".npy")),
    _case("planner-filter", filtering.filter, (LF, "hyperfan"), {}, PTE, ("filter", "callable")),
    _case("planner-taps", filtering.filter, (LF, PB), {"method": "spatial", "taps": -3}, PE, ("taps",)),
    _case("planner-taps-frac", filtering.filter, (LF, PB), {"method": "spatial", "taps": 1.5}, PE, ("taps",)),
    _case("planner-backend", filtering.filter, (LF, PB), {"method": "spatial", "backend": "tpu"}, PE,
          ("backend", "tpu")),
    _case("plan-shape", filtering.plan, ((3, 3, 8),), {"support": (3, 3, 3, 3)}, PE, ("lf_shape", "3")),
    _case("plan-shape-neg", filtering.plan, ((3, 3, -8, 8),), {"support": (3, 3, 3, 3)}, PE, ("lf_shape[2]",)),
    _case("plan-output", filtering.plan, (SH,), {"support": (3, 3, 3, 3), "output": "all"}, PE, ("output", "all")),
    _case("plan-filter", filtering.plan, (SH,), {}, PTE, ("filter", "support")),
    _case("plan-memory", filtering.plan, (SH, PB), {"memory_limit": "2 GiBs"}, PE, ("memory_limit",)),
    _case("parse-bytes", planner.parse_bytes, ("12 parsecs",), {}, PE, ("memory_limit", "12 parsecs")),
    _case("parse-bytes-nan", planner.parse_bytes, (NAN,), {}, PE, ("memory_limit",)),
    _case("get-engine", fftengine.get_engine, ("fftx",), {}, PE, ("engine", "fftx", "scipy")),
    _case("get-engine-option", fftengine.get_engine, ("scipy",), {"threads": 2}, PTE, ("threads",)),
    # --- tune / noise / metrics -------------------------------------------------------
    _case("auto-family", tune.auto, (LF,), {"family": "fan"}, PE, ("family", "hyperfan", "fan")),
    _case("auto-sigma", tune.auto, (LF,), {"sigma": -1}, PE, ("sigma", "-1")),
    _case("auto-sigma-nan", tune.auto, (LF,), {"sigma": NAN}, PE, ("sigma", "finite")),
    _case("auto-bw-range", tune.auto, (LF,), {"sigma": 0.1, "bw_range": (0.3, 0.1)}, PE, ("bw_range",)),
    _case("auto-search", tune.auto, (LF,), {"search": "slow"}, PE, ("search", "slow")),
    _case("auto-model", tune.auto, (LF,), {"noise_model": "poisson"}, PE, ("noise_model", "poisson")),
    _case("auto-fixed", tune.auto, (LF,), {"sigma": 0.1, "fixed": {"slop": 1}}, PTE, ("slop",)),
    _case("auto-evals", tune.auto, (LF,), {"sigma": 0.1, "max_evaluations": 0}, PE, ("max_evaluations",)),
    _case("auto-2views", tune.auto, (LF[:2, :2],), {"sigma": 0.1}, PE, ("3 views", "2x2")),
    _case("auto-slopes", tune.auto, (LF,), {"sigma": 0.1, "slopes": (NAN, 1)}, PE, ("slopes",)),
    _case("sure-sigma", tune.sure, (LF, H, -1), {}, PE, ("sigma",)),
    _case("sure-H", tune.sure, (LF, H[:2], 0.1), {}, PE, ("H",)),
    _case("noise-model", noise.estimate, (LF,), {"model": "laplace"}, PE, ("model", "gaussian", "laplace")),
    _case("noise-method", noise.estimate, (LF,), {"method": "fourier"}, PE, ("method", "fourier")),
    _case("noise-margin", noise.estimate, (LF,), {"margin": 0}, PE, ("margin", "0.5")),
    _case("noise-bins", noise.estimate, (LF,), {"bins": 1}, PE, ("bins", "[2, 256]")),
    _case("noise-slope-range", noise.estimate, (LF,), {"slope_range": (1, NAN)}, PE, ("slope_range",)),
    _case("noise-spectrum", noise.estimate, (LF,), {"spectrum": 3}, PTE, ("spectrum", "Spectrum")),
    _case("noise-spectral-pg", noise.estimate, (LF, "poisson-gaussian"), {"method": "spectral"}, PE, ("spectral",)),
    _case("noise-all-nan", noise.estimate, (np.full(SH, NAN, np.float32),), {"method": "mad"}, PE,
          ("lf", "no valid sample")),
    _case("psnr-shapes", metrics.psnr, (IMG, IMG[:4]), {}, PE, ("shape",)),
    _case("psnr-peak", metrics.psnr, (IMG, IMG), {"peak": 0}, PE, ("peak",)),
    _case("psnr-nan", metrics.psnr, (np.full_like(IMG, NAN), IMG), {}, PE, ("x", "non-finite")),
    _case("psnr-str", metrics.psnr, ("a", IMG), {}, PTE, ("x",)),
    _case("ssim-small", metrics.ssim, (IMG[:4, :4], IMG[:4, :4]), {}, PE, ("ssim", "11x11")),
    _case("ssim-window", metrics.ssim, (IMG, IMG), {"window": 0}, PE, ("window",)),
    _case("ssim-range", metrics.ssim, (IMG, IMG), {"data_range": -1}, PE, ("data_range",)),
    _case("svd-block", metrics.svd_measure, (IMG, IMG), {"block": 0}, PE, ("block",)),
    _case("cnr-masks", metrics.cnr, (IMG, np.ones((2, 2), bool), np.ones((2, 2), bool)), {}, PE, ("mask",)),
    _case("cnr-empty", metrics.cnr, (IMG, np.zeros(IMG.shape[:2], bool), np.ones(IMG.shape[:2], bool)), {}, PE,
          ("white",)),
    _case("edge-small", metrics.edge_content, (IMG[:1, :1],), {}, PE, ("2x2",)),
    _case("central-view", metrics.central_view, (IMG,), {}, PE, ("lf",)),
    # --- backscatter / geometry ---------------------------------------------------------
    _case("bs-sigma", backscatter.estimate, (LF, -1), {}, PE, ("sigma_px", "-1")),
    _case("bs-sigma-nan", backscatter.estimate, (LF, NAN), {}, PE, ("sigma_px",)),
    _case("bs-remove-shape", backscatter.remove, (LF, LF[:1]), {}, PE, ("bias", "shape")),
    _case("bs-offset", backscatter.remove, (LF, LF), {"offset": "median"}, PE, ("offset", "median")),
    _case("bs-where", backscatter.filter_with_compensation, (LF, lambda x: x, "during", 4), {}, PE,
          ("where", "before", "during")),
    _case("bs-fn", backscatter.filter_with_compensation, (LF, None, "before", 4), {}, PTE, ("filter_fn",)),
    _case("geom-spacing", geometry.Geometry, (), {"spacing": 0}, PE, ("spacing",)),
    _case("geom-focal-nan", geometry.Geometry, (), {"focal": NAN}, PE, ("focal",)),
    _case("geom-depth", geometry.slope_from_depth, (-1.0, GEO), {}, PE, ("depth",)),
    _case("geom-slope", geometry.depth_from_slope, (NAN, GEO), {}, PE, ("slope",)),
    _case("geom-geometry", geometry.slope_from_depth, (1.0, None), {}, PTE, ("geometry",)),
    _case("geom-range", geometry.slope_range, (2.0, 1.0, GEO), {}, PE, ("near", "far")),
    _case("lightfield-ndim", gpulf.LightField, (IMG,), {}, PE, ("dimensions",)),
    _case("lightfield-weight", gpulf.LightField, (LF,), {"weight": np.ones(3)}, PE, ("weight", "shape")),
    _case("lightfield-geometry", gpulf.LightField, (LF,), {"geometry": {"spacing": 1}}, PTE, ("geometry",)),
    # --- simulate ---------------------------------------------------------------------
    _case("sim-not-dict", simulate.render, ([1, 2],), {}, PTE, ("scene",)),
    _case("sim-no-geometry", simulate.render, ({"layers": []},), {}, PE, ("geometry",)),
    _case("sim-views", simulate.render, ({"geometry": {"views": [0, 3], "size": [8, 8]}},), {}, PE,
          ("geometry.views[0]", "got 0")),
    _case("sim-channels", simulate.render, ({"geometry": {"views": [3, 3], "size": [8, 8], "channels": 2}},), {},
          PE, ("channels", "1 or 3", "2")),
    _case("sim-too-big", simulate.render, ({"geometry": {"views": [256, 256], "size": [16384, 16384]}},), {}, PE,
          ("samples",)),
    _case("sim-layer-key", simulate.render,
          ({"geometry": {"views": [3, 3], "size": [8, 8]}, "layers": [{"type": "plane", "slop": 0}]},), {}, PTE,
          ("slop", "slope")),
    _case("sim-layer-type", simulate.render,
          ({"geometry": {"views": [3, 3], "size": [8, 8]}, "layers": [{"type": "plan"}]},), {}, PE,
          ("type", "plane", "plan")),
    _case("sim-effect-sigma", simulate.render,
          ({"geometry": {"views": [3, 3], "size": [8, 8]}, "effects": [{"type": "gaussian", "sigma": -1}]},), {}, PE,
          ("sigma", "-1")),
    _case("sim-seed", simulate.render, ({"geometry": {"views": [3, 3], "size": [8, 8]}},), {"seed": -1}, PE,
          ("seed", "-1")),
    _case("sim-scene-missing", simulate.load_scene, ("/nonexistent/scene.toml",), {}, NF, ("/nonexistent/scene.toml",)),
    _case("sim-builtin-typo", simulate.load_scene, ("dem",), {}, NF, ("dem", "demo")),
    _case("sim-plane-lf", simulate.plane_lf, ((3, 3, 8), 0.5), {}, PE, ("shape",)),
    _case("sim-plane-lf-slope", simulate.plane_lf, ((3, 3, 8, 8), NAN), {}, PE, ("slope",)),
    _case("sim-effects", simulate.apply_effects, (LF, [{"type": "blur"}]), {}, PE, ("type", "blur")),
    # --- io ---------------------------------------------------------------------------
    _case("read-missing", io.read, ("/nonexistent/lf.npz",), {}, NF, ("/nonexistent/lf.npz",)),
    _case("read-npz-missing", io.read_npz, ("/nonexistent/lf.npz",), {}, NF, ("/nonexistent/lf.npz",)),
    _case("read-npy-missing", io.read_npy, ("/nonexistent/lf.npy",), {}, NF, ("/nonexistent/lf.npy",)),
    _case("read-mat-missing", io.read_mat, ("/nonexistent/lf.mat",), {}, NF, ("/nonexistent/lf.mat",)),
    _case("read-eslf-missing", io.read_eslf, ("/nonexistent/lf.png",), {}, NF, ("/nonexistent/lf.png",)),
    _case("read-pfm-missing", io.read_pfm, ("/nonexistent/d.pfm",), {}, NF, ("/nonexistent/d.pfm",)),
    _case("read-image-missing", io.read_image, ("/nonexistent/a.png",), {}, NF, ("/nonexistent/a.png",)),
    _case("read-views-missing", io.read_views, ("/nonexistent/views",), {}, NF, ("/nonexistent/views",)),
    _case("read-hci-missing", io.read_hci, ("/nonexistent/hci",), {}, NF, ("/nonexistent/hci",)),
    _case("write-suffix", io.write, ("/tmp/x.png", LF), {}, PE, ("write", ".npz")),
    _case("write-folder", io.write, ("/nonexistent/dir/x.npz", LF), {}, NF, ("/nonexistent/dir",)),
    _case("write-geometry", io.write, ("/tmp/x.npz", LF), {"geometry": {"a": 1}}, PTE, ("geometry",)),
    _case("write-meta", io.write, ("/tmp/x.npz", LF), {"meta": {"f": object()}}, PTE, ("meta",)),
    _case("write-image-bits", io.write_image, ("/tmp/x.png", IMG), {"bits": 12}, PE, ("bits", "12")),
    _case("write-image-suffix", io.write_image, ("/tmp/x.jpg2", IMG), {}, PE, (".jpg2",)),
    _case("write-image-ndim", io.write_image, ("/tmp/x.png", LF), {}, PE, ("img",)),
    _case("atomic-npy-shape", io.atomic_npy("/tmp/x.npy", (3, 0)).__enter__, (), {}, PE, ("shape[1]",)),
    _case("atomic-npy-dtype", io.atomic_npy("/tmp/x.npy", (3, 3), object).__enter__, (), {}, PE, ("dtype",)),
    _case("srgb-str", io.srgb_encode, ("a",), {}, PTE, ("srgb",)),
    # --- pipeline ---------------------------------------------------------------------
    _case("spec-method", pipeline.FilterSpec, (), {"passband": PB.to_dict(), "method": "best"}, PE, ("method", "best")),
    _case("spec-none", pipeline.FilterSpec, (), {}, PE, ("passband", "auto")),
    _case("spec-backscatter", pipeline.FilterSpec, (), {"passband": PB.to_dict(), "backscatter": "during"}, PE,
          ("backscatter", "during")),
    _case("spec-passband", pipeline.FilterSpec, (), {"passband": {"kind": "plane"}}, PTE, ("slope",)),
    _case("spec-from-dict", pipeline.FilterSpec.from_dict, ({"passbnd": {}},), {}, PTE, ("passbnd",)),
    _case("process-missing", pipeline.process, ("/nonexistent/in.npz", "/tmp/out.npz",
                                                 pipeline.FilterSpec(passband=PB.to_dict())), {}, NF,
          ("/nonexistent/in.npz",)),
]


@pytest.mark.parametrize("fn, args, kwargs, exc, words", CASES)
def test_bad_argument_is_refused_clearly(fn, args, kwargs, exc, words):
    with pytest.raises(GpulfError) as info:
        fn(*args, **kwargs)
    err = info.value
    assert isinstance(err, exc), f"{type(err).__name__} is not a {exc.__name__}: {err}"
    msg = str(err)
    assert "\n" not in msg.strip() or len(msg) < 400, msg
    for w in words:
        assert w.lower() in msg.lower(), f"{w!r} not in message: {msg}"


def test_every_gpulf_error_is_also_a_builtin():
    builtins = (ValueError, TypeError, FileNotFoundError, ImportError, RuntimeError, MemoryError)
    for cls in (ParameterError, ParameterTypeError, InputFileNotFoundError, FormatError,
                gpulf.MissingDependencyError, gpulf.BackendError, gpulf.ResourceError):
        assert issubclass(cls, GpulfError) and issubclass(cls, builtins)
        assert cls.exit_code in (1, 2)
    assert ParameterError.exit_code == ParameterTypeError.exit_code == 2


# --- files: view folders, corrupt files ---------------------------------------------------


def _view_folder(folder, nt=2, ns=3, size=(4, 5)):
    rng = np.random.default_rng(3)
    for t in range(nt):
        for s in range(ns):
            io.write_image(folder / f"view_{t}_{s}.png", rng.random(size), bits=8)


def test_view_folder_missing_view_is_named(tmp_path):
    _view_folder(tmp_path)
    (tmp_path / "view_1_2.png").unlink()
    with pytest.raises(FormatError, match=r"missing.*\(1, 2\)"):
        io.read(tmp_path)


def test_view_folder_differently_sized_view_is_named(tmp_path):
    _view_folder(tmp_path)
    io.write_image(tmp_path / "view_0_1.png", np.zeros((4, 6)), bits=8)
    with pytest.raises(FormatError, match=r"\(0, 1\).*view_0_1\.png is 4x6.*first view view_0_0\.png is 4x5"):
        io.read(tmp_path)


def test_empty_folder_and_unreadable_file(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(GpulfError, match="empty"):
        io.read(tmp_path / "empty")
    p = tmp_path / "lf.npz"
    io.write(p, LF)
    p.chmod(0)
    try:
        if os.access(p, os.R_OK):
            pytest.skip("running as a user who reads anything (root)")
        with pytest.raises(GpulfError, match="lf.npz"):
            io.read(p)
    finally:
        p.chmod(0o644)


@pytest.mark.parametrize("name, blob", [
    ("a.npz", b"PK\x03\x04 truncated"),
    ("a.npz", b""),
    ("a.png", b"\x89PNG\r\n\x1a\n" + b"\x00" * 40),
    ("a.png", b"GIF89a"),
    ("a.tif", b"II*\x00" + b"\xff" * 12),
    ("a.mat", b"MATLAB 5.0 MAT-file" + b"\x00" * 200),
    ("a.pfm", b"Pf\n4 4\n-1.0\n" + b"\x00" * 10),
    ("a.pfm", b"Pf\n2 2\n-1.1.0\n" + b"\x00" * 16),  # fuzz finding: was a raw ValueError
    ("a.tif", b"II*\x00\xff\xff\xff\xff" + b"\xff" * 8),  # decodes to an empty array: was returned as an image
    ("a.npy", b"\x93NUMPY\x01\x00{'descr': '<f4', 'fortran_order': False, 'shape': (3, 3, 9"),
])
def test_corrupt_files_raise_format_error_naming_the_file(tmp_path, name, blob):
    p = tmp_path / name
    p.write_bytes(blob)
    reader = io.read_pfm if name.endswith(".pfm") else (io.read_image if name.endswith((".png", ".tif")) else io.read)
    with pytest.raises(FormatError) as info:
        reader(p)
    assert name in str(info.value)


def test_read_options_typo_is_refused(tmp_path):
    p = tmp_path / "lf.npz"
    io.write(p, LF)
    with pytest.raises(ParameterTypeError, match="'mmapp'"):
        io.read(p, mmapp=True)


# --- the command line: every command, usage errors 2, runtime errors 1, one line ----------


@pytest.fixture(scope="module")
def cli_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    io.write(d / "lf.npz", LF)
    (d / "bad.npz").write_bytes(b"PK\x03\x04 broken")
    return d


CLI = [
    (["demo", "--seed", "-1", "--out", "{d}/demo"], 2, "seed"),
    (["demo", "--scene", "nosuchscene", "--out", "{d}/demo"], 1, "built-in scene"),
    (["demo", "--seed", "x"], 2, "invalid int"),
    (["filter", "{d}/lf.npz", "{d}/o.npz"], 2, "choose a passband"),
    (["filter", "{d}/lf.npz", "{d}/o.npz", "--plane", "0", "--bw", "-1"], 2, "bw must be in (0, inf), got -1"),
    (["filter", "{d}/lf.npz", "{d}/o.npz", "--plane", "0", "--method", "fast"], 2, "invalid choice"),
    (["filter", "{d}/lf.npz", "{d}/o.xyz", "--plane", "0"], 2, "suffix"),
    (["filter", "{d}/lf.npz", "{d}/o.npz", "--plane", "0", "--method", "spatial", "--backend", "cuda"], 2,
     "unknown backend 'cuda'"),
    (["filter", "{d}/lf.npz", "{d}/o.npz", "--plane", "0", "--method", "spatial", "--backend", "numpy",
      "--device", "9"], 2, "device index 9"),
    (["filter", "{d}/lf.npz", "{d}/o.png", "--plane", "0", "--view", "7", "0"], 2, "view[0] must be in [0, 2], got 7"),
    (["filter", "{d}/missing.npz", "{d}/o.npz", "--plane", "0"], 1, "missing.npz"),
    (["filter", "{d}/bad.npz", "{d}/o.npz", "--plane", "0"], 1, "bad.npz"),
    (["filter", "{d}/lf.npz", "{d}/nodir/o.npz", "--plane", "0"], 1, "output folder does not exist"),
    (["filter", "{d}/lf.npz", "{d}/o.npz", "--plane", "0", "--memory-limit", "1"], 1, "memory"),
    (["render", "{d}/lf.npz", "{d}/o.png"], 2, "choose a passband"),
    (["render", "{d}/lf.npz", "{d}/o.png", "--plane", "0", "--keep", "0"], 2, "--keep must be > 0"),
    (["render", "{d}/lf.npz", "{d}/o.png", "--plane", "0", "--pad", "0"], 2, "pad[0]"),
    (["render", "{d}/lf.npz", "{d}/o.bmp", "--plane", "0", "--backend", "numpy"], 2, ".png"),
    (["render", "{d}/lf.npz", "{d}/o.png", "--plane", "0", "--backend", "numpy", "--device", "gpu"], 2,
     "no device matching 'gpu'"),
    (["render", "{d}/missing.npz", "{d}/o.png", "--plane", "0", "--backend", "numpy"], 1, "missing.npz"),
    (["simulate", "demo", "{d}/o.txt"], 2, ".npz"),
    (["simulate", "demo", "{d}/o.npz", "--seed", "-4"], 2, "seed"),
    (["simulate", "{d}/nosuch.toml", "{d}/o.npz"], 1, "nosuch.toml"),
    (["plan", "3x3x0x8", "--plane", "0"], 2, "lf_shape[2]"),
    (["plan", "3x3x8x8", "--plane", "0", "--memory-limit", "2 bananas"], 2, "memory_limit"),
    (["plan", "3x3x8x8", "--plane", "0", "--taps", "abc"], 2, "--taps"),
    (["plan", "3x3x8x8", "--plane", "0", "--engine", "fftz"], 2, "engine"),
    (["plan", "{d}/missing.npz", "--plane", "0"], 1, "missing.npz"),
    (["plan", "1000x1000x8x8", "--plane", "0"], 1, "GiB"),
    (["info", "extra"], 2, "unrecognized arguments"),
    (["batch", "{d}/lf.npz", "--plane", "0"], 2, "--out"),
    (["batch", "{d}/lf.npz", "--out", "{d}/b", "--plane", "0", "--workers", "0"], 2, "workers"),
    (["nosuchcommand"], 2, "invalid choice"),
    # options that do not apply are refused, never ignored (gpulf.cli._options)
    (["filter", "{d}/lf.npz", "{d}/o.npz", "--plane", "0", "--order", "2"], 2,
     "--order applies only with --rolloff butter"),
    (["filter", "{d}/lf.npz", "{d}/o.npz", "--plane", "0", "--hypercone-method", "direct"], 2,
     "--hypercone-method applies only to --hyperfan and --hypercone"),
    (["filter", "{d}/lf.npz", "{d}/o.npz", "--plane", "0", "--hypercone-bw", "0.1"], 2, "--hypercone-bw applies only"),
    (["filter", "{d}/lf.npz", "{d}/o.npz", "--plane", "0", "--backscatter-sigma", "4"], 2,
     "--backscatter-sigma applies only with --backscatter"),
    (["filter", "{d}/lf.npz", "{d}/o.npz", "--plane", "0", "--method", "frequency", "--keep", "0.1"], 2,
     "--keep applies only to --method spatial"),
    (["filter", "{d}/lf.npz", "{d}/o.npz", "--plane", "0", "--method", "hybrid", "--backend", "numpy"], 2,
     "--backend applies only to --method spatial"),
    (["filter", "{d}/lf.npz", "{d}/o.npz", "--plane", "0", "--method", "circular", "--device", "0"], 2,
     "--device applies only"),
    (["filter", "{d}/lf.npz", "{d}/o.npz", "--plane", "0", "--method", "spatial", "--engine", "numpy"], 2,
     "--engine applies only to --method frequency, hybrid"),
    (["filter", "{d}/lf.npz", "{d}/o.npz", "--plane", "0", "--method", "circular", "--memory-limit", "1GiB"], 2,
     "--memory-limit applies only"),
    (["filter", "{d}/lf.npz", "{d}/o.npz", "--plane", "0", "--view", "1", "1"], 2, "--view applies only to an image"),
    (["filter", "{d}/lf.npz", "{d}/o.npz", "--auto", "--rolloff", "butter"], 2, "--rolloff applies only"),
    (["filter", "{d}/lf.npz", "{d}/o.npz", "--hypercone", "--auto", "--hypercone-method", "direct"], 2,
     "--hypercone-method applies only"),
    (["filter", "{d}/lf.npz", "{d}/o.npz", "--plane", "0", "--pattern", "v_{{t}}_{{s}}.png"], 2,
     "--pattern applies only to a folder of view images"),
    (["filter", "{d}/lf.npz", "{d}/o.npz", "--plane", "0", "--lenslet-size", "3"], 2,
     "--lenslet-size applies only to an ESLF image"),
    (["render", "{d}/lf.npz", "{d}/o.png", "--no-filter", "--plane", "0"], 2, "--plane applies only when filtering"),
    (["render", "{d}/lf.npz", "{d}/o.png", "--no-filter", "--backend", "numpy"], 2, "--backend applies only"),
    (["render", "{d}/lf.npz", "{d}/o.png", "--plane", "0", "--rolloff", "gaussian", "--order", "4"], 2,
     "--order applies only"),
    (["plan", "3x3x8x8", "--dualfan", "0", "1", "--hypercone-method", "direct"], 2, "--hypercone-method applies"),
    (["batch", "{d}/lf.npz", "--out", "{d}/b", "--plane", "0", "--method", "frequency", "--keep", "5"], 2,
     "--keep applies only"),
    # outputs checked before any work, outputs that are inputs refused
    (["filter", "{d}/lf.npz", "{d}/lf.npz", "--plane", "0"], 2, "is the input"),
    (["filter", "{d}/lf.npz", "{d}", "--plane", "0"], 2, "suffix"),
    (["render", "{d}/lf.npz", "{d}/lf.npz", "--plane", "0"], 2, "must end in .png"),
    (["render", "{d}/lf.npz", "{d}/o.png", "--plane", "0", "--taps", "{d}/o.png"], 2, "--taps"),
    (["render", "{d}/lf.npz", "{d}/nodir/o.png", "--plane", "0"], 1, "output folder does not exist"),
    (["batch", "{d}/lf.npz", "--out", "{d}/b", "--plane", "0", "--pattern", "x_{{t}}_{{s}}.png"], 2,
     "--pattern applies only"),
    # a too-small design pad (fir.design refuses it: the impulse response would wrap around)
    (["render", "{d}/lf.npz", "{d}/o.png", "--hyperfan", "0", "1", "--pad", "3", "--backend", "numpy"], 2,
     "too small"),
]


@pytest.mark.parametrize("argv, rc, words", CLI, ids=[" ".join(a[:3]) + f"-{i}" for i, (a, _, _) in enumerate(CLI)])
def test_cli_errors_one_line_exit_code(cli_dir, capsys, argv, rc, words):
    from gpulf.cli import COMMANDS, main

    if argv[0] in COMMANDS and argv[0] == "batch":
        pytest.importorskip("gpulf.cli.batch")
    got = main([a.format(d=cli_dir) for a in argv])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert got == rc, err
    assert len(lines) == 1 and "Traceback" not in err and "internal error" not in err, err
    assert words in lines[0], lines[0]


def test_cli_debug_shows_the_traceback(cli_dir):
    from gpulf.cli import main

    with pytest.raises(ParameterError):
        main(["--debug", "filter", str(cli_dir / "lf.npz"), str(cli_dir / "o.npz"), "--plane", "0", "--bw", "-1"])


def test_samples_check_no_valid_sample_and_scale():
    """gpulf._checks.samples, what gpulf.pipeline.run refuses before any work."""
    from gpulf import _checks
    from gpulf.errors import DataError

    x = np.random.default_rng(0).random((3, 3, 8, 8, 1)).astype(np.float32)
    _checks.samples(x, None, clamp=True)
    with pytest.raises(DataError, match="no valid sample"):
        _checks.samples(x, np.zeros(x.shape[:4], np.float32), clamp=True)  # weight 0 everywhere
    with pytest.raises(DataError, match="no valid sample"):
        _checks.samples(np.full(x.shape, np.inf, np.float32), None, clamp=False)
    big = x * 255
    with pytest.raises(DataError, match=r"% of its samples exceed 2 \(largest 2\d\d\.\d+\).*--no-clamp"):
        _checks.samples(big, None, clamp=True)
    _checks.samples(big, None, clamp=False)  # filtered as it is
    _checks.samples((x * 255).astype(np.uint8), None, clamp=True)  # integers are scaled by their range
    noisy = x + np.random.default_rng(1).normal(0, 0.2, x.shape).astype(np.float32)  # heavy noise on [0, 1]
    _checks.samples(noisy, None, clamp=True)
    few = x.copy()
    few.reshape(-1)[:5] = 300.0  # 5 of 576 samples (0.9 %): hot pixels, not another scale
    _checks.samples(few, None, clamp=True)
    few.reshape(-1)[:7] = 300.0  # 1.2 %
    with pytest.raises(DataError):
        _checks.samples(few, None, clamp=True)
    hidden = big.copy()
    w = np.zeros(x.shape[:4], np.float32)
    w[0, 0, 0, 0] = 1
    hidden[0, 0, 0, 0] = 0.5  # the one valid sample is in scale: the invalid ones do not count
    _checks.samples(hidden, w, clamp=True)
