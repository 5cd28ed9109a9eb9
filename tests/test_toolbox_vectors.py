"""Every reference case computed by the MATLAB Light Field Toolbox (under GNU Octave).

Reads ../shared/data/lftoolbox/*.npz (see its README): passbands must match the toolbox's H
to 1e-5 absolute, filtered outputs (LFFilt4DFFT, LFFiltShiftSum) to 1e-4.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from gpulf import design, reference

from ._data import DATA, REQUIRED

VECTORS = DATA / "lftoolbox"
CASES = sorted(VECTORS.glob("*.npz")) if VECTORS.is_dir() else []
#: Every case the toolbox computed (../shared/data/lftoolbox): a vector file that goes missing
#: fails test_every_case_is_covered instead of shrinking the coverage without a sound.
EXPECTED = {
    "passband": ["dualfan_5x7x12x10", "dualfan_6x6x9x13", "fan2d_7x12", "hypercone_direct_6x6x9x13",
                 "hypercone_rot_5x7x12x10", "hyperfan_aliased_5x5x8x8", "hyperfan_butter_5x7x12x10",
                 "hyperfan_demo_5x7x12x10", "hyperfan_hcbw_6x6x9x13", "line2d_9x8", "plane_5x7x12x10",
                 "plane_double_5x7x12x10", "plane_neg_6x6x9x13", "plane_window_6x6x9x13"],
    "filt": ["filt_hypercone_weighted_6x6x9x13", "filt_hyperfan_rgb_5x7x12x10", "filt_plane_padded_5x7x12x10"],
    "shiftsum": ["shiftsum_5x7x12x10"],
}

# without the vectors every test here skips, or with GPULF_REQUIRE_DATA (CI) fails
pytestmark = pytest.mark.skipif(not CASES and not REQUIRED, reason=f"toolbox reference vectors not found at {VECTORS}")

# toolbox FiltOptions field -> gpulf option
OPTION_NAMES = {
    "Precision": "precision",
    "Rolloff": "rolloff",
    "Order": "order",
    "IncludeAliased": "aliased",
    "Extent4D": "extent",
    "Window": "window",
}


def load(path):
    d = np.load(path)
    return json.loads(str(d["params"])), d


def build(case: dict, size):
    opts = {}
    extra = {}
    for k, v in case.get("opts", {}).items():
        if k == "HyperconeBW":
            extra["hypercone_bw"] = v
        elif k == "HyperconeMethod":
            extra["hypercone_method" if case["op"] == "hyperfan" else "method"] = v.lower()
        else:
            opts[OPTION_NAMES[k]] = v.lower() if isinstance(v, str) else v
    op = case["op"]
    if op == "plane":
        return design.plane(size, case["slope"], case["bw"], **opts)
    if op == "line2d":
        return design.line2d(size, case["slope"], case["bw"], **opts)
    if op == "fan2d":
        return design.fan2d(size, case["slope1"], case["slope2"], case["bw"], **opts)
    if op == "dualfan":
        return design.dualfan(size, case["slope1"], case["slope2"], case["bw"], **opts)
    if op == "hypercone":
        return design.hypercone(size, case["bw"], **extra, **opts)
    if op == "hyperfan":
        return design.hyperfan(size, case["slope1"], case["slope2"], case["bw"], **extra, **opts)
    raise AssertionError(f"unknown op {op}")


def ids(paths):
    return [p.stem for p in paths]


PASSBANDS = [p for p in CASES if load(p)[0]["op"] not in ("filt", "shiftsum")]
FILTERS = [p for p in CASES if load(p)[0]["op"] == "filt"]
SHIFTSUMS = [p for p in CASES if load(p)[0]["op"] == "shiftsum"]


def test_every_case_is_covered():
    """The vectors found are exactly the expected ones, each kind tested by its own test."""
    found = {"passband": ids(PASSBANDS), "filt": ids(FILTERS), "shiftsum": ids(SHIFTSUMS)}
    assert found == EXPECTED, f"toolbox vectors in {VECTORS} differ from the expected cases"
    assert sorted(ids(CASES)) == sorted(n for names in EXPECTED.values() for n in names)


@pytest.mark.parametrize("path", PASSBANDS, ids=ids(PASSBANDS))
def test_passband_matches_toolbox(path):
    case, d = load(path)
    want = d["toolbox_H"]
    got = build(case, case["size"])
    assert got.shape == want.shape and got.dtype == want.dtype
    np.testing.assert_allclose(got, want, atol=1e-5, rtol=0)


@pytest.mark.parametrize("path", FILTERS, ids=ids(FILTERS))
def test_filter_matches_toolbox(path):
    case, d = load(path)
    lf, want = d["lf"], d["toolbox_LF_out"]
    size = [n + p for n, p in zip(case["lf_shape"][:4], case.get("pad", [0, 0, 0, 0]))]
    H = build(case["filter"], size)
    np.testing.assert_allclose(H, d["toolbox_H"], atol=1e-5, rtol=0)
    if case.get("weight_holes"):
        x, w = lf[..., :-1], lf[..., -1]
    else:
        x, w = lf, None
    out, wout = reference.filter_fft(x, H, w, return_weight=True)
    np.testing.assert_allclose(out, want[..., :-1], atol=1e-4, rtol=0)
    np.testing.assert_allclose(wout, want[..., -1], atol=1e-4, rtol=0)


@pytest.mark.parametrize("path", SHIFTSUMS, ids=ids(SHIFTSUMS))
def test_shift_sum_matches_toolbox(path):
    case, d = load(path)
    lf, want = d["lf"], d["toolbox_Img_out"]
    nt, ns = lf.shape[:2]
    m = case["slope"]
    # the toolbox shifts by m N/(N-1) per view and clamps at the edges (see reference.shift_sum)
    img, wsum = reference.shift_sum(lf, (m * nt / (nt - 1), m * ns / (ns - 1)), extrapolate="nearest", return_weight=True)
    np.testing.assert_allclose(img, want[..., :-1], atol=1e-4, rtol=0)
    np.testing.assert_allclose(wsum, want[..., -1], atol=1e-4, rtol=0)
