"""gpulf.io: sRGB, PNG, images, the .npz format, view folders, HCI, ESLF, MAT, dispatch.

Oracles: the sRGB standard's constants, imageio / tifffile / scipy.io / h5py as independent
decoders and encoders, and the arrays the tests wrote.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import gpulf
from gpulf import io
from gpulf.errors import (
    FormatError,
    InputFileNotFoundError,
    MissingDependencyError,
    ParameterError,
    ParameterTypeError,
)
from gpulf.geometry import Geometry
from gpulf.io.png import decode_png, encode_png

from ._io_fixtures import data_folder, view_codes, write_mat73, write_pfm, write_views

iio = pytest.importorskip("imageio.v3")


# --------------------------------------------------------------------------- sRGB

def test_srgb_matches_the_standard_at_known_points():
    # IEC 61966-2-1: the knee 0.0031308 <-> 0.04045, and 1.055 * 0.5**(1/2.4) - 0.055
    assert io.srgb_encode(0.0031308) == pytest.approx(0.04045, abs=1e-6)
    assert io.srgb_encode(0.5) == pytest.approx(0.7353569830524495, abs=1e-12)
    assert io.srgb_decode(0.04045) == pytest.approx(0.04045 / 12.92, abs=1e-12)
    assert io.srgb_decode(0.5) == pytest.approx(((0.5 + 0.055) / 1.055) ** 2.4, abs=1e-12)
    assert io.srgb_encode(0.001) == pytest.approx(0.01292, abs=1e-12)
    assert io.srgb_encode(0.0) == 0.0 and io.srgb_encode(1.0) == pytest.approx(1.0, abs=1e-12)


def test_srgb_decode_inverts_encode_and_keeps_float32():
    x = np.linspace(0, 1, 10001)
    assert np.abs(io.srgb_decode(io.srgb_encode(x)) - x).max() < 1e-12
    assert io.srgb_encode(x.astype(np.float32)).dtype == np.float32
    assert io.srgb_decode(x.astype(np.float32)).dtype == np.float32


# --------------------------------------------------------------------------- PNG

@pytest.mark.parametrize(
    "shape, dtype",
    [((5, 7), np.uint8), ((5, 7, 2), np.uint8), ((5, 7, 3), np.uint8), ((5, 7, 4), np.uint8), ((5, 7), np.uint16)],
)
def test_png_encoder_is_read_exactly_by_imageio(tmp_path, shape, dtype):
    a = np.random.default_rng(0).integers(0, np.iinfo(dtype).max + 1, shape).astype(dtype)
    f = tmp_path / "a.png"
    f.write_bytes(encode_png(a))
    b = iio.imread(f)
    assert b.dtype == dtype and np.array_equal(b, a)


def test_png_16bit_colour_is_exact_where_pillow_truncates(tmp_path):
    # Pillow (imageio's PNG decoder) keeps the high byte of 16-bit colour samples only: it
    # confirms the layout; gpulf's own decoder (used by read_image for these files) is exact.
    a = np.random.default_rng(1).integers(0, 65536, (6, 9, 3)).astype(np.uint16)
    f = tmp_path / "rgb16.png"
    f.write_bytes(encode_png(a))
    assert np.array_equal(iio.imread(f), a >> 8)
    assert np.array_equal(io.read_image(f), a)


def test_png_decoder_matches_imageio_on_real_files():
    # real files use the Sub, Average and Paeth filters (the decoder's wavefront path)
    files = [
        data_folder("hci-antinous") / "input_Cam040.png",
        data_folder("lytro-flowers-1") / "IMG_0001_001_01_01.png",
    ]
    for f in files:
        assert np.array_equal(decode_png(f.read_bytes(), str(f)), iio.imread(f)), f


def test_png_decoder_refuses_corrupt_data():
    data = bytearray(encode_png(np.arange(64, dtype=np.uint8).reshape(8, 8)))
    with pytest.raises(FormatError, match="truncated"):
        decode_png(bytes(data[:-20]), "x.png")
    data[60] ^= 0xFF
    with pytest.raises(FormatError, match="CRC"):
        decode_png(bytes(data), "x.png")


# --------------------------------------------------------------------------- write_image

@pytest.mark.parametrize("bits, srgb", [(8, True), (16, True), (8, False), (16, False)])
def test_write_image_png_quantizes_the_encoded_values(tmp_path, bits, srgb):
    x = np.random.default_rng(2).random((6, 5, 3))
    x[0, 0] = [-0.5, 1.5, np.nan]  # clipped to [0, 1], NaN -> 0
    f = io.write_image(tmp_path / "a.png", x, bits=bits, srgb=srgb)
    top = 2**bits - 1
    y = np.clip(np.nan_to_num(x), 0, 1)
    want = np.rint((io.srgb_encode(y) if srgb else y) * top)
    got = io.read_image(f)  # imageio for 8 bits, gpulf's decoder for 16-bit colour
    assert got.dtype == (np.uint8 if bits == 8 else np.uint16)
    assert np.array_equal(got, want)
    if bits == 8:
        assert np.array_equal(iio.imread(f), want)


def test_write_image_alpha_is_not_srgb_encoded(tmp_path):
    x = np.full((4, 4, 2), 0.5)
    got = iio.imread(io.write_image(tmp_path / "ga.png", x))
    assert got[0, 0, 0] == round(io.srgb_encode(0.5) * 255) and got[0, 0, 1] == round(0.5 * 255)


def test_write_image_tiff_is_float32_linear(tmp_path):
    tifffile = pytest.importorskip("tifffile")
    x = np.random.default_rng(3).random((5, 6, 3)).astype(np.float32) * 2 - 0.5
    f = io.write_image(tmp_path / "a.tif", x)
    assert np.array_equal(tifffile.imread(f), x)


def test_write_image_refuses_bad_arguments(tmp_path):
    with pytest.raises(ParameterError, match="bits"):
        io.write_image(tmp_path / "a.png", np.zeros((2, 2)), bits=32)
    with pytest.raises(ParameterError, match=r"\.png"):
        io.write_image(tmp_path / "a.jpg", np.zeros((2, 2)))
    with pytest.raises(ParameterError, match="shape"):
        io.write_image(tmp_path / "a.png", np.zeros((2, 2, 5)))


def _leftovers(folder: Path) -> list[str]:
    return [p.name for p in folder.iterdir() if p.name.startswith(".")]


def test_write_image_failure_leaves_the_old_file(tmp_path, monkeypatch):
    f = tmp_path / "a.png"
    f.write_bytes(b"old")

    def broken(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr("gpulf.io.images.encode_png", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        io.write_image(f, np.zeros((2, 2)))
    assert f.read_bytes() == b"old" and _leftovers(tmp_path) == []


# --------------------------------------------------------------------------- .npz

def _lightfield(rng=None) -> gpulf.LightField:
    rng = rng or np.random.default_rng(4)
    data = rng.random((2, 3, 4, 5, 3)).astype(np.float32)
    weight = rng.random((2, 3, 4, 5)).astype(np.float32)
    meta = {
        "name": "x",
        "n": 3,
        "nested": {"a": [1, 2.5, None, True], "slopes": rng.random((4, 5)).astype(np.float32)},
        "pair": (1, 2),
        "path": Path("/tmp/x"),
        "scalar": np.float32(0.5),
    }
    return gpulf.LightField(data, weight, Geometry(spacing=0.02, focus_depth=1.5), meta)


def test_npz_round_trip_with_weight_geometry_and_meta(tmp_path):
    lf = _lightfield()
    f = io.write(tmp_path / "lf.npz", lf)
    back = io.read(f)
    assert np.array_equal(back.data, lf.data) and back.data.dtype == np.float32
    assert np.array_equal(back.weight, lf.weight)
    assert back.geometry == lf.geometry
    assert np.array_equal(back.meta["nested"]["slopes"], lf.meta["nested"]["slopes"])
    assert back.meta["nested"]["a"] == [1, 2.5, None, True]
    assert back.meta["pair"] == [1, 2] and back.meta["path"] == "/tmp/x" and back.meta["scalar"] == 0.5
    with np.load(f, allow_pickle=False) as z:  # the documented layout
        header = json.loads(str(z["meta"][()]))
        assert header["format"] == "gpulf.lightfield" and header["version"] == io.FORMAT_VERSION
        assert {"lf", "weight", "meta"} <= set(z.files)


def test_npz_array_without_extras_and_overrides(tmp_path):
    a = np.random.default_rng(5).random((2, 2, 3, 3)).astype(np.float32)
    back = io.read(io.write(tmp_path / "a.npz", a, meta={"k": 1}, compress=True))
    assert back.shape == (2, 2, 3, 3, 1) and back.weight is None and back.geometry is None
    assert back.meta == {"k": 1}


def test_npz_refuses_unstorable_meta_before_writing(tmp_path):
    with pytest.raises(ParameterTypeError, match=r"meta\['bad'\]"):
        io.write(tmp_path / "a.npz", np.zeros((1, 1, 2, 2)), meta={"bad": {1, 2}})
    assert list(tmp_path.iterdir()) == []


def test_npz_corrupt_or_truncated_raises_format_error(tmp_path):
    f = io.write(tmp_path / "lf.npz", _lightfield())
    whole = f.read_bytes()
    (tmp_path / "cut.npz").write_bytes(whole[: len(whole) // 2])
    (tmp_path / "junk.npz").write_bytes(b"not a zip file at all")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    for name, match in [("cut.npz", "cut.npz"), ("junk.npz", "junk.npz"), ("other.npz", "no 'lf'")]:
        with pytest.raises(FormatError, match=match):
            io.read(tmp_path / name)


def test_npz_write_failure_leaves_the_old_file(tmp_path, monkeypatch):
    f = io.write(tmp_path / "lf.npz", _lightfield())
    before = f.read_bytes()

    def half_then_fail(fh, **arrays):
        fh.write(b"PK partial")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", half_then_fail)
    with pytest.raises(OSError, match="disk full"):
        io.write(f, _lightfield(np.random.default_rng(9)))
    assert f.read_bytes() == before and _leftovers(tmp_path) == []


def test_write_refuses_other_suffixes(tmp_path):
    with pytest.raises(ParameterError, match="write_image"):
        io.write(tmp_path / "a.png", np.zeros((1, 1, 2, 2)))


# --------------------------------------------------------------------------- atomic_npy

def test_atomic_npy_appears_only_on_success(tmp_path):
    f = tmp_path / "out.npy"
    with io.atomic_npy(f, (2, 3, 4)) as mm:
        assert not f.exists()
        mm[:] = np.arange(24).reshape(2, 3, 4)
    assert np.array_equal(np.load(f), np.arange(24).reshape(2, 3, 4)) and mm[1, 2, 3] == 23
    with pytest.raises(KeyError), io.atomic_npy(f, (5,), np.uint8) as mm:
        mm[:] = 7
        raise KeyError("stop")
    assert np.load(f).shape == (2, 3, 4) and _leftovers(tmp_path) == []
    with pytest.raises(ParameterError):
        io.atomic_npy(f, (2, 0)).__enter__()


# --------------------------------------------------------------------------- view folders

def _codes_folder(tmp_path, name_of, nt=3, ns=4):
    codes = view_codes(nt, ns)
    write_views(tmp_path, name_of, codes)
    return codes


@pytest.mark.parametrize(
    "name_of, pattern",
    [
        (lambda t, s: f"view_{t}_{s}.png", None),  # 0-based, the '*_{t}_{s}.png' default
        (lambda t, s: f"IMG_0001_{t + 1:02d}_{s + 1:02d}.png", None),  # 1-based, Lytro style
        (lambda t, s: f"out_{t:02d}_{s:02d}_{-t * 3.5:.6f}_{s * 2.25:.6f}_.png", None),  # Stanford
        (lambda t, s: f"input_Cam{4 * t + s:03d}.png", "input_Cam{k}.png"),  # HCI, 3x4 via grid=
        (  # zig-zag running number, t from 5, negative s
            lambda t, s: f"IMG_{(t * 4 + (s if t % 2 == 0 else 3 - s)):03d}_{t + 5}_{2 * s - 3}.png",
            "IMG_{n}_{t}_{s}.png",
        ),
        (lambda t, s: f"cam-r{t}-c{s}.png", "cam-r{t}-c{s}.png"),
    ],
)
def test_read_views_builds_the_grid_from_the_names(tmp_path, name_of, pattern):
    codes = _codes_folder(tmp_path, name_of)
    grid = (3, 4) if pattern and "{k}" in pattern else None
    lf = io.read_views(tmp_path, pattern, linear=False, grid=grid)
    assert lf.shape == (3, 4, 3, 4, 1) and lf.data.dtype == np.float32
    assert np.array_equal(np.rint(lf.data[..., 0] * 65535), codes)
    assert lf.meta["files"][1][2] == name_of(1, 2)


def test_read_views_decodes_srgb_to_linear(tmp_path):
    codes = np.random.default_rng(6).integers(0, 256, (2, 2, 3, 4, 3)).astype(np.uint8)
    write_views(tmp_path, lambda t, s: f"v_{t}_{s}.png", codes)
    lf = io.read_views(tmp_path)
    assert np.allclose(lf.data, io.srgb_decode(codes / 255.0), atol=1e-7, rtol=0)
    assert np.allclose(io.read_views(tmp_path, linear=False).data, codes / 255.0, atol=1e-7, rtol=0)
    grey = io.read_views(tmp_path, channels=1).data[..., 0]
    assert np.allclose(grey, lf.data @ np.array([0.2126, 0.7152, 0.0722]), atol=1e-6)


def test_read_views_alpha_is_the_weight_or_dropped(tmp_path):
    codes = np.random.default_rng(7).integers(0, 256, (2, 3, 4, 5, 4)).astype(np.uint8)
    write_views(tmp_path, lambda t, s: f"v_{t}_{s}.png", codes)
    lf = io.read_views(tmp_path)
    assert lf.shape == (2, 3, 4, 5, 3)
    assert np.allclose(lf.weight, codes[..., 3] / 255.0, atol=1e-7, rtol=0)
    assert io.read_views(tmp_path, alpha="drop").weight is None


def test_read_views_missing_view_names_the_position(tmp_path):
    _codes_folder(tmp_path, lambda t, s: f"v_{t + 1}_{s + 1}.png")
    (tmp_path / "v_2_3.png").unlink()
    with pytest.raises(FormatError, match=r"1 view\(s\) missing.*\(t, s\) = \(2, 3\)"):
        io.read_views(tmp_path)


def test_read_views_duplicate_position_names_both_files(tmp_path):
    _codes_folder(tmp_path, lambda t, s: f"a{t * 4 + s}_{t}_{s}.png")
    (tmp_path / "zz_1_1.png").write_bytes((tmp_path / "a5_1_1.png").read_bytes())
    with pytest.raises(FormatError, match=r"a5_1_1\.png, zz_1_1\.png"):
        io.read_views(tmp_path, "{n}_{t}_{s}.png")


def test_read_views_size_or_channel_mismatch_names_the_file(tmp_path):
    _codes_folder(tmp_path, lambda t, s: f"v_{t}_{s}.png")
    (tmp_path / "v_1_2.png").write_bytes(encode_png(np.zeros((3, 5), np.uint16)))
    with pytest.raises(FormatError, match=r"\(1, 2\) .*v_1_2\.png is 3x5"):
        io.read_views(tmp_path)
    (tmp_path / "v_1_2.png").write_bytes(encode_png(np.zeros((3, 4, 3), np.uint16)))
    with pytest.raises(FormatError, match=r"v_1_2\.png is 3x4 with 3 channel"):
        io.read_views(tmp_path)


def test_read_views_corrupt_file_is_named(tmp_path):
    _codes_folder(tmp_path, lambda t, s: f"v_{t}_{s}.png")
    (tmp_path / "v_2_0.png").write_bytes(b"\x89PNG\r\n\x1a\n" + b"garbage" * 10)
    with pytest.raises(FormatError, match=r"v_2_0\.png"):
        io.read_views(tmp_path)


def test_read_views_into_a_memmap_equals_the_in_memory_read(tmp_path):
    src = tmp_path / "views"
    codes = np.random.default_rng(8).integers(0, 256, (2, 3, 4, 5, 4)).astype(np.uint8)
    write_views(src, lambda t, s: f"v_{t}_{s}.png", codes)
    ram = io.read_views(src)
    f = tmp_path / "lf.npy"
    mapped = io.read_views(src, out=f)
    assert isinstance(mapped.data, np.memmap)
    assert np.array_equal(mapped.data, ram.data) and np.array_equal(mapped.weight, ram.weight)
    assert np.array_equal(np.load(f), ram.data) and np.array_equal(np.load(io.weight_path(f)), ram.weight)
    back = io.read(f)
    assert np.array_equal(back.data, ram.data) and np.array_equal(back.weight, ram.weight)
    assert _leftovers(tmp_path) == []
    buf = np.zeros(ram.shape, np.float32)
    io.read_views(src, out=buf)
    assert np.array_equal(buf, ram.data)
    with pytest.raises(ParameterError, match="out must be a float32 array of shape"):
        io.read_views(src, out=np.zeros((1, 2), np.float32))


def test_read_views_too_big_for_memory_suggests_out(tmp_path, monkeypatch):
    _codes_folder(tmp_path, lambda t, s: f"v_{t}_{s}.png")
    monkeypatch.setattr("gpulf._checks.physical_memory", lambda: 100)
    with pytest.raises(gpulf.ResourceError, match="out="):
        io.read_views(tmp_path)


def test_read_views_failure_leaves_no_memmap(tmp_path):
    src = tmp_path / "views"
    _codes_folder(src, lambda t, s: f"v_{t}_{s}.png")
    (src / "v_2_3.png").write_bytes(b"broken")
    with pytest.raises(FormatError):
        io.read_views(src, out=tmp_path / "lf.npy")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["views"]


def test_read_views_refuses_bad_patterns_and_options(tmp_path):
    _codes_folder(tmp_path, lambda t, s: f"v_{t}_{s}.png")
    with pytest.raises(ParameterError, match=r"\{t\} and \{s\}"):
        io.read_views(tmp_path, "v_{t}_x.png")
    with pytest.raises(FormatError, match="matches the view pattern"):
        io.read_views(tmp_path, "w_{t}_{s}.png")
    with pytest.raises(ParameterError, match="channels"):
        io.read_views(tmp_path, channels=2)
    with pytest.raises(ParameterTypeError, match="patern"):
        io.read(tmp_path, patern="v_{t}_{s}.png")
    with pytest.raises(InputFileNotFoundError):
        io.read_views(tmp_path / "nope")


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    nt=st.integers(1, 4),
    ns=st.integers(1, 4),
    t0=st.integers(-3, 3),
    s0=st.integers(-3, 3),
    step=st.integers(1, 3),
    style=st.sampled_from(["plain", "padded", "extra", "stanford"]),
)
def test_read_views_property_any_grid_and_offsets(nt, ns, t0, s0, step, style):
    names = {
        "plain": ("{t}_{s}.png", lambda t, s: f"{t}_{s}.png"),
        "padded": (None, lambda t, s: f"IMG_{t:03d}_{s:03d}.png"),
        "extra": ("x{n}_{t}_{s}.png", lambda t, s: f"x{(t * 7 + s * 3) % 5}_{t}_{s}.png"),
        "stanford": (None, lambda t, s: f"out_{t:02d}_{s:02d}_{t * 0.5:.3f}_{s:.3f}_.png"),
    }
    pattern, fmt = names[style]
    if style in ("padded", "stanford"):
        t0, s0 = abs(t0), abs(s0)  # zero-padded names carry no sign
    codes = view_codes(nt, ns, 2, 3)
    with tempfile.TemporaryDirectory() as d:
        write_views(Path(d), lambda t, s: fmt(t0 + step * t, s0 + step * s), codes)
        lf = io.read_views(d, pattern, linear=False)
    assert lf.shape == (nt, ns, 2, 3, 1)
    assert np.array_equal(np.rint(lf.data[..., 0] * 65535), codes)
    assert lf.meta["t_values"] == [t0 + step * t for t in range(nt)]
    assert lf.meta["s_values"] == [s0 + step * s for s in range(ns)]


# --------------------------------------------------------------------------- real data

@pytest.mark.parametrize("name, number", [("lytro-flowers-1", 1), ("lytro-flowers-2", 2)])
def test_lytro_folders(name, number):
    folder = data_folder(name)
    with pytest.warns(io.TransposedGridWarning, match="transpose=True"):
        lf = io.read(folder)  # the default pattern takes RR_CC as t_s: transposed, and says so
    assert lf.shape == (10, 10, 256, 256, 3) and lf.data.dtype == np.float32
    assert lf.meta["t_values"] == list(range(1, 11)) == lf.meta["s_values"]
    # the position comes from RR_CC, not the zig-zagging running number
    f = next(folder.glob(f"IMG_{number:04d}_*_03_08.png"))
    assert np.allclose(lf.data[2, 7], io.srgb_decode(iio.imread(f) / 255.0), atol=1e-6)
    with warnings.catch_warnings():
        warnings.simplefilter("error", io.TransposedGridWarning)
        right = io.read_views(folder, f"IMG_{number:04d}_{{n}}_{{s}}_{{t}}.png")  # RR is s
        assert np.array_equal(io.read(folder, transpose=True).data, right.data)
    assert np.array_equal(right.data[7, 2], lf.data[2, 7])


def _best_shift(lf, t, s, t0, s0, size=96):
    """Slope and error of the best alignment of view (t, s) onto (t0, s0) by a shift along u
    (per step in s) or along v (per step in t), on a central patch: scipy.ndimage, nothing of
    gpulf but the array, and only the definition "a point at slope m appears at
    u0 + m (s - sc), v0 + m (t - tc)"."""
    from scipy.ndimage import shift

    nv, nu = lf.shape[2:4]
    pad = 16
    win = (slice(nv // 2 - size // 2 - pad, nv // 2 + size // 2 + pad),
           slice(nu // 2 - size // 2 - pad, nu // 2 + size // 2 + pad))
    inner = (slice(pad, -pad), slice(pad, -pad))
    ref = lf[t0, s0][win][..., 1][inner]
    view = lf[t, s][win][..., 1]
    out = {}
    for axis, k in (("u", s - s0), ("v", t - t0)):
        if k == 0:
            continue
        errs = []
        slopes = np.arange(-2, 2.001, 0.05)
        for m in slopes:
            off = (0, m * k) if axis == "u" else (m * k, 0)
            errs.append(float(((shift(view, (-off[0], -off[1]), order=1)[inner] - ref) ** 2).mean()))
        out[axis] = (float(slopes[int(np.argmin(errs))]), min(errs))
    return out


@pytest.mark.parametrize("name, number", [("lytro-flowers-1", 1), ("lytro-flowers-2", 2)])
def test_lytro_parallax_runs_along_u_for_s_and_v_for_t(name, number):
    """Read as IMG_000N_{n}_{s}_{t}.png: stepping s moves the image along u, stepping t along v
    (the README's 0.5-0.7 px per view step); a misread grid would move them the other way."""
    lf = io.read_views(data_folder(name), f"IMG_{number:04d}_{{n}}_{{s}}_{{t}}.png").data
    along_s = _best_shift(lf, 4, 8, 4, 4)["u"]
    along_t = _best_shift(lf, 8, 4, 4, 4)["v"]
    assert 0.4 <= along_s[0] <= 0.8 and 0.4 <= along_t[0] <= 0.8
    # the other axis aligns far worse: the same step explained as v (for s) or u (for t)
    wrong_s = _best_shift(lf.swapaxes(0, 1), 8, 4, 4, 4)["v"]
    wrong_t = _best_shift(lf.swapaxes(0, 1), 4, 8, 4, 4)["u"]
    assert wrong_s[1] > 2 * along_s[1] and wrong_t[1] > 2 * along_t[1]


def test_hci_parallax_runs_along_u_for_s_and_v_for_t(hci):
    assert io.parallax.looks_transposed(io.parallax.parallax(hci.data)) is False
    d = hci.meta["parallax"]
    assert abs(d["along_s"][1]) > 2 * abs(d["along_s"][0]) and abs(d["along_t"][0]) > 2 * abs(d["along_t"][1])


def test_transposed_grid_is_detected_and_fixed(tmp_path):
    from gpulf import simulate

    lf = simulate.plane_lf((3, 5, 48, 48), 0.9, seed=3)  # stepping s moves u, t moves v
    d = tmp_path / "views"
    d.mkdir()
    for t in range(3):
        for s in range(5):  # names give the column first: the reader sees the grid transposed
            io.write_image(d / f"view_{s}_{t}.png", lf[t, s], srgb=False)
    with pytest.warns(io.TransposedGridWarning, match="--transpose"):
        bad = io.read_views(d, "view_{t}_{s}.png", linear=False)
    assert bad.shape[:2] == (5, 3)
    p = io.parallax.parallax(bad.data)
    assert abs(p.along_s[0]) > 1.5 and abs(p.along_t[1]) > 3  # s moves v (2 steps), t moves u (4 steps)
    with warnings.catch_warnings():
        warnings.simplefilter("error", io.TransposedGridWarning)
        good = io.read_views(d, "view_{t}_{s}.png", linear=False, transpose=True)
        again = io.read(d, pattern="view_{t}_{s}.png", linear=False, transpose=True)
    assert good.shape[:2] == (3, 5) and good.meta["transposed"]
    assert np.array_equal(good.data, again.data)
    np.testing.assert_allclose(good.data[..., 0], lf, atol=1 / 255)
    # a flat scene (no parallax) or unrelated views never warn
    with warnings.catch_warnings():
        warnings.simplefilter("error", io.TransposedGridWarning)
        assert io.parallax.looks_transposed(io.parallax.parallax(simulate.plane_lf((3, 5, 48, 48), 0, seed=3))) is None
        noise = np.random.default_rng(0).random((3, 4, 40, 40))
        assert io.parallax.looks_transposed(io.parallax.parallax(noise)) is None


def test_transpose_applies_to_every_reader(tmp_path):
    from gpulf import simulate

    lf = simulate.plane_lf((3, 4, 32, 32, 1), 0.8, seed=1)
    f = io.write(tmp_path / "lf.npz", lf)
    with pytest.warns(io.TransposedGridWarning):  # a right grid transposed looks transposed
        t = io.read(f, transpose=True)
    assert t.shape == (4, 3, 32, 32, 1) and np.array_equal(t.data, lf.swapaxes(0, 1)) and t.meta["transposed"]
    with pytest.raises(ParameterTypeError, match="transpose"):
        io.read(f, transpose="yes")


@pytest.fixture(scope="module")
def hci():
    return io.read(data_folder("hci-antinous"))


def test_hci_folder_layout(hci):
    folder = data_folder("hci-antinous")
    assert hci.shape == (9, 9, 512, 512, 3)
    assert hci.meta["slopes"].shape == hci.meta["disparity"].shape == (512, 512)
    lo, hi = float(hci.meta["disparity"].min()), float(hci.meta["disparity"].max())
    assert -3.2 < lo < -3.0 and 2.6 < hi < 2.8  # the range the data README gives
    # K = 9 * t + s
    assert np.allclose(hci.data[2, 7], io.srgb_decode(iio.imread(folder / "input_Cam025.png") / 255.0), atol=1e-6)


def _best_slope(lf, y, x, size, axis):
    """Slope that best aligns views 1 and 2 steps from the centre along ``axis`` with the centre
    view on a patch: views are resampled by scipy.ndimage (independent of gpulf), using only the
    definition "a point at slope m appears at u0 + m (s - sc)" (resp. v, t)."""
    from scipy.ndimage import shift

    pad = 12  # > the largest shift, 2 views x 4 px
    win = (slice(y - pad, y + size + pad), slice(x - pad, x + size + pad))
    inner = (slice(pad, -pad), slice(pad, -pad))
    centre = lf.data[4, 4][win][..., 1][inner]
    slopes = np.arange(-4, 4.001, 0.05)
    errs = []
    for m in slopes:
        err = 0.0
        for k in (-2, -1, 1, 2):
            view = (lf.data[4, 4 + k] if axis == "s" else lf.data[4 + k, 4])[win][..., 1]
            off = (0, m * k) if axis == "s" else (m * k, 0)
            moved = shift(view, (-off[0], -off[1]), order=1)  # moved(p) = view(p + off)
            err += float(((moved[inner] - centre) ** 2).mean())
        errs.append(err)
    return float(slopes[int(np.argmin(errs))])


def test_hci_slope_sign_is_established_by_alignment(hci):
    """HCI disparity d and gpulf slope m have opposite signs, on both t and s.

    Two textured patches of near-constant ground truth, one of each sign: the slope that
    aligns the neighbouring views (measured) equals -d; the shift-sum refocus at the
    loader's slope is sharper than at its negation.
    """
    disp, slopes = hci.meta["disparity"], hci.meta["slopes"]
    assert np.array_equal(slopes, -disp)
    size = 48
    for y, x in [(360, 240), (144, 336)]:  # d ~ +1.1 and d ~ -2.8
        d = float(np.median(disp[y:y + size, x:x + size]))
        assert float(np.ptp(disp[y:y + size, x:x + size])) < 0.3 and abs(d) > 1
        for axis in ("s", "t"):
            assert _best_slope(hci, y, x, size, axis) == pytest.approx(-d, abs=0.15), (y, x, axis)
        m = float(np.median(slopes[y:y + size, x:x + size]))
        pad = 16
        crop = hci.data[:, :, y - pad:y + size + pad, x - pad:x + size + pad, 1]
        sharp = [
            float(gpulf.reference.shift_sum(crop, sign * m, extrapolate="nearest")[pad:-pad, pad:-pad].var())
            for sign in (1, -1)
        ]
        assert sharp[0] > 1.1 * sharp[1], (y, x, sharp)


def test_hci_like_folder_with_parameters_and_big_endian_pfm(tmp_path):
    codes = view_codes(2, 3)
    write_views(tmp_path, lambda t, s: f"input_Cam{3 * t + s:03d}.png", codes)
    (tmp_path / "parameters.cfg").write_text(
        "[intrinsics]\nfocal_length_mm = 100\nsensor_size_mm = 35\n\n"
        "[extrinsics]\nnum_cams_x = 3\nnum_cams_y = 2\nbaseline_mm = 90.5\n\n[meta]\nscene = toy\n"
    )
    disp = np.arange(12, dtype=np.float32).reshape(3, 4) - 5
    write_pfm(tmp_path / "gt_disp_lowres.pfm", disp, little_endian=False)
    lf = io.read(tmp_path, linear=False)
    assert lf.shape == (2, 3, 3, 4, 1)
    assert np.array_equal(np.rint(lf.data[..., 0] * 65535), codes)
    assert lf.meta["parameters"]["extrinsics"] == {"num_cams_x": 3, "num_cams_y": 2, "baseline_mm": 90.5}
    assert lf.meta["parameters"]["meta"]["scene"] == "toy"
    assert np.array_equal(lf.meta["disparity"], disp) and np.array_equal(lf.meta["slopes"], -disp)


def test_pfm_byte_order_and_row_order(tmp_path):
    img = np.random.default_rng(10).random((3, 4, 3)).astype(np.float32)
    for little in (True, False):
        write_pfm(tmp_path / "a.pfm", img, little_endian=little)
        assert np.array_equal(io.read_pfm(tmp_path / "a.pfm"), img)
    (tmp_path / "a.pfm").write_bytes(b"Pf\n4 3\n-1\n" + b"\0" * 20)
    with pytest.raises(FormatError, match="truncated"):
        io.read_pfm(tmp_path / "a.pfm")


# --------------------------------------------------------------------------- ESLF

def _eslf(lf_codes: np.ndarray) -> np.ndarray:
    """Tile views lenslet by lenslet with explicit loops: image[v*Lt + t, u*Ls + s] = lf[t, s, v, u]."""
    lt, ls, nv, nu = lf_codes.shape[:4]
    img = np.zeros((nv * lt, nu * ls) + lf_codes.shape[4:], lf_codes.dtype)
    for t in range(lt):
        for s in range(ls):
            for v in range(nv):
                for u in range(nu):
                    img[v * lt + t, u * ls + s] = lf_codes[t, s, v, u]
    return img


def test_read_eslf_untiles_lenslets(tmp_path):
    codes = np.random.default_rng(11).integers(0, 65536, (3, 4, 5, 6, 3)).astype(np.uint16)
    f = tmp_path / "a.eslf.png"
    f.write_bytes(encode_png(_eslf(codes)))
    lf = io.read(f, lenslet_size=(3, 4), linear=False)
    assert lf.shape == (3, 4, 5, 6, 3)
    assert np.array_equal(np.rint(lf.data * 65535), codes)
    with pytest.raises(FormatError, match="lenslet"):
        io.read_eslf(f)  # 15x24 pixels is not a whole number of 14x14 tiles


def test_read_eslf_default_lenslet_and_alpha_weight(tmp_path):
    codes = np.random.default_rng(12).integers(0, 256, (14, 14, 2, 3, 4)).astype(np.uint8)
    f = tmp_path / "b.png"
    f.write_bytes(encode_png(_eslf(codes)))
    lf = io.read_eslf(f)
    assert lf.shape == (14, 14, 2, 3, 3)
    assert np.allclose(lf.data, io.srgb_decode(codes[..., :3] / 255.0), atol=1e-6)
    assert np.allclose(lf.weight, codes[..., 3] / 255.0, atol=1e-7)


# --------------------------------------------------------------------------- MAT

def test_read_mat_v5_with_weight_and_uint16(tmp_path):
    from scipy.io import savemat

    rng = np.random.default_rng(13)
    lf4 = rng.random((2, 3, 4, 5, 4)).astype(np.float32)
    savemat(tmp_path / "a.mat", {"LF": lf4, "Other": np.zeros(3)})
    lf = io.read(tmp_path / "a.mat")
    assert np.array_equal(lf.data, lf4[..., :3]) and np.array_equal(lf.weight, lf4[..., 3])
    assert lf.meta["mat_version"] == "5" and set(lf.meta["variables"]) == {"LF", "Other"}
    u16 = rng.integers(0, 65536, (2, 2, 3, 3, 2)).astype(np.uint16)
    savemat(tmp_path / "b.mat", {"LF": u16})
    lf = io.read_mat(tmp_path / "b.mat")
    assert np.allclose(lf.data[..., 0], u16[..., 0] / 65535, atol=1e-7)
    assert np.allclose(lf.weight, u16[..., 1] / 65535, atol=1e-7)
    with pytest.raises(FormatError, match="no variable 'LFX'.*LF"):
        io.read_mat(tmp_path / "a.mat", variable="LFX")


def test_read_mat_v73_through_hdf5(tmp_path):
    pytest.importorskip("h5py")
    from scipy.io import loadmat
    from scipy.io.matlab import matfile_version

    lf3 = np.random.default_rng(14).random((2, 3, 4, 5, 3)).astype(np.float32)
    f = tmp_path / "a.mat"
    write_mat73(f, "LF", lf3, "single")
    assert matfile_version(f) == (2, 0)  # scipy takes the fixture for MATLAB's v7.3 ...
    with pytest.raises(NotImplementedError):
        loadmat(f)  # ... and defers to an HDF5 reader
    lf = io.read(f)
    assert np.array_equal(lf.data, lf3) and lf.weight is None and lf.meta["mat_version"] == "7.3"


def test_read_mat_v73_without_h5py_names_the_extra(tmp_path, monkeypatch):
    pytest.importorskip("h5py")
    f = tmp_path / "a.mat"
    write_mat73(f, "LF", np.zeros((1, 1, 2, 2), np.float32), "single")
    monkeypatch.setitem(sys.modules, "h5py", None)
    with pytest.raises(MissingDependencyError, match=r"gpulf\[mat\]"):
        io.read_mat(f)


def test_read_mat_damaged_file(tmp_path):
    (tmp_path / "bad.mat").write_bytes(b"MATLAB 5.0 MAT-file" + b"\0" * 200)
    with pytest.raises(FormatError, match="bad.mat"):
        io.read_mat(tmp_path / "bad.mat")


# --------------------------------------------------------------------------- dispatch, extras

def test_read_dispatch_errors(tmp_path):
    with pytest.raises(InputFileNotFoundError):
        io.read(tmp_path / "missing.npz")
    (tmp_path / "a.xyz").write_text("?")
    with pytest.raises(ParameterError, match="cannot tell the format"):
        io.read(tmp_path / "a.xyz")
    io.write(tmp_path / "a.npz", np.zeros((1, 1, 2, 2)))
    with pytest.raises(ParameterTypeError, match="read_npz.*'lenslet_size'"):
        io.read(tmp_path / "a.npz", lenslet_size=14)


def test_png_reading_without_imageio_uses_the_own_decoder(tmp_path, monkeypatch):
    codes = np.random.default_rng(15).integers(0, 256, (2, 2, 3, 4, 3)).astype(np.uint8)
    write_views(tmp_path, lambda t, s: f"v_{t}_{s}.png", codes)
    with_imageio = io.read_views(tmp_path)
    monkeypatch.setitem(sys.modules, "imageio", None)
    monkeypatch.setitem(sys.modules, "imageio.v3", None)
    assert np.array_equal(io.read_views(tmp_path).data, with_imageio.data)


def test_tiff_without_tifffile_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "tifffile", None)
    with pytest.raises(MissingDependencyError, match=r"gpulf\[images\]"):
        io.write_image(tmp_path / "a.tif", np.zeros((2, 2)))


def test_importing_gpulf_io_loads_no_optional_module():
    code = (
        "import sys, gpulf.io; "
        "print(sorted(m for m in ('imageio', 'tifffile', 'rawpy', 'h5py', 'PIL') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
