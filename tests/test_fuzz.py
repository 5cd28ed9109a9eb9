"""Fuzzing: the readers on mutated files, and the command line on random argument lists.

Contract: a reader given damaged bytes returns a light field / image or raises a
:class:`gpulf.GpulfError` (never a raw NumPy, zlib, zipfile, struct, h5py ... exception, a
hang or a crash); the CLI, given any argv, returns (or exits with) 0, 1 or 2 after at most
one line of error on stderr, never an "internal error" (an unexpected exception) or a
traceback.

The example counts are modest for CI. A longer run::

    HYPOTHESIS_PROFILE=fuzz python -m pytest tests/test_fuzz.py

(``GPULF_FUZZ_EXAMPLES`` sets the count of that profile; default 2000 per test).
"""

from __future__ import annotations

import contextlib
import io as _io
import os
import signal
import struct
import zlib
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import gpulf
from gpulf import GpulfError, io
from gpulf.cli import main
from gpulf.io.png import decode_png

settings.register_profile("ci", max_examples=40, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
settings.register_profile("fuzz", max_examples=int(os.environ.get("GPULF_FUZZ_EXAMPLES", "2000")), deadline=None,
                          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
PROFILE = os.environ.get("HYPOTHESIS_PROFILE", "ci")
FUZZ = settings.get_profile(PROFILE if PROFILE in ("ci", "fuzz") else "ci")

#: Seconds one reader or CLI call may take before it counts as a hang.
HANG_S = 20


@contextlib.contextmanager
def no_hang(seconds: int = HANG_S):
    """Fail (TimeoutError) instead of hanging: SIGALRM in the main thread on POSIX."""
    if not hasattr(signal, "SIGALRM"):
        yield
        return

    def alarm(signum, frame):
        raise TimeoutError(f"no answer within {seconds} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


# --- seed files ----------------------------------------------------------------------------


def _pfm(img: np.ndarray) -> bytes:
    h, w = img.shape[:2]
    kind = b"PF" if img.ndim == 3 else b"Pf"
    return kind + b"\n%d %d\n-1.0\n" % (w, h) + np.ascontiguousarray(img[::-1], "<f4").tobytes()


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    """Valid files of every format gpulf reads, as bytes, by the name they are read as."""
    d = tmp_path_factory.mktemp("seeds")
    rng = np.random.default_rng(0)
    lf = rng.random((3, 3, 4, 5, 1)).astype(np.float32)
    out = {}
    io.write(d / "lf.npz", lf, weight=np.ones(lf.shape[:4], np.float32), meta={"a": [1, 2], "m": np.arange(3)})
    out["lf.npz"] = (d / "lf.npz").read_bytes()
    from gpulf import fir

    fir.Taps([[0, 0, 0, 0], [1, -1, 2, 0]], [0.5, -0.25], {"kind": "test"}).save(d / "taps.npz")
    out["taps.npz"] = (d / "taps.npz").read_bytes()
    io.write_image(d / "rgb.png", rng.random((6, 8, 3)), bits=8)
    out["rgb.png"] = (d / "rgb.png").read_bytes()
    io.write_image(d / "g16.png", rng.random((6, 7)), bits=16)
    out["g16.png"] = (d / "g16.png").read_bytes()
    io.write_image(d / "rgba16.png", rng.random((5, 4, 4)), bits=16)  # gpulf's own decoder reads these
    out["rgba16.png"] = (d / "rgba16.png").read_bytes()
    io.write_image(d / "f.tif", rng.random((6, 7, 3)).astype(np.float32))
    out["f.tif"] = (d / "f.tif").read_bytes()
    out["d.pfm"] = _pfm(rng.random((5, 6)).astype(np.float32))
    import scipy.io

    lfm = rng.random((3, 3, 4, 5, 4)).astype(np.float32)  # toolbox LF(t, s, v, u, c) with a weight channel
    scipy.io.savemat(d / "v5.mat", {"LF": lfm})
    out["v5.mat"] = (d / "v5.mat").read_bytes()
    try:
        import h5py

        with h5py.File(d / "v73.mat", "w", userblock_size=512) as f:
            f["LF"] = np.ascontiguousarray(lfm.transpose())
        with open(d / "v73.mat", "r+b") as f:
            f.write(b"MATLAB 7.3 MAT-file".ljust(116) + b"\x00" * 8 + struct.pack("<H", 0x0200) + b"IM")
        out["v73.mat"] = (d / "v73.mat").read_bytes()
    except ImportError:
        pass
    return out


def _image_ok(img) -> None:
    """What a reader returns is an image, never an empty or odd array."""
    assert isinstance(img, np.ndarray) and img.ndim in (2, 3) and img.size > 0, getattr(img, "shape", img)
    assert img.dtype.kind in "buif", img.dtype  # a bilevel (1-bit) TIFF is bool


def _read(path: Path):
    """Read a file with the reader its name selects (what ``gpulf.io`` users call); whatever
    comes back must be well formed."""
    name = path.name
    if name == "taps.npz":
        from gpulf import fir

        taps = fir.Taps.load(path)
        assert len(taps) >= 1 and taps.offsets.shape == (len(taps), 4)
        return taps
    if name.endswith(".pfm"):
        img = io.read_pfm(path)
        _image_ok(img)
        return img
    if name.endswith((".png", ".tif")):
        img = io.read_image(path)
        _image_ok(img)
        if name == "rgb.png":
            lf = io.read(path, lenslet_size=2)  # the same bytes as a lenslet (ESLF) image
            assert lf.data.ndim == 5 and lf.data.size > 0
        return img
    lf = io.read(path)
    assert isinstance(lf, gpulf.LightField) and lf.data.ndim == 5 and lf.data.size > 0
    return lf


def test_seed_files_read_back(seeds, tmp_path):
    for name, data in seeds.items():
        p = tmp_path / name
        p.write_bytes(data)
        _read(p)


# --- mutations -----------------------------------------------------------------------------


@st.composite
def mutated(draw, data: bytes) -> bytes:
    """Up to 4 edits: overwrite, flip bits, insert, delete, truncate, duplicate a span."""
    b = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(st.sampled_from(["set", "flip", "insert", "delete", "truncate", "repeat", "int"]))
        n = len(b)
        pos = draw(st.integers(0, max(n - 1, 0)))
        if op == "set" and n:
            span = draw(st.binary(min_size=1, max_size=16))
            b[pos:pos + len(span)] = span
        elif op == "flip" and n:
            b[pos] ^= 1 << draw(st.integers(0, 7))
        elif op == "insert":
            b[pos:pos] = draw(st.binary(min_size=1, max_size=32))
        elif op == "delete" and n:
            del b[pos:pos + draw(st.integers(1, 64))]
        elif op == "truncate":
            del b[pos:]
        elif op == "repeat" and n:
            b[pos:pos] = b[pos:pos + draw(st.integers(1, 256))]
        elif op == "int" and n >= 4:  # a length / size field gone wild
            pos = min(pos, n - 4)
            b[pos:pos + 4] = struct.pack(draw(st.sampled_from(["<I", ">I"])),
                                         draw(st.sampled_from([0, 1, 7, 2**16, 2**31 - 1, 2**32 - 1])))
    return bytes(b)


READER_NAMES = ["lf.npz", "taps.npz", "rgb.png", "g16.png", "rgba16.png", "f.tif", "d.pfm", "v5.mat", "v73.mat"]
STATS = {"readers": 0, "cli": 0}


def _check_reader(seeds, tmp_path, name, data):
    if name not in seeds:
        pytest.skip(f"{name}: its writer is not installed")
    p = tmp_path / name
    p.write_bytes(data)
    STATS["readers"] += 1
    try:
        with no_hang():
            _read(p)
    except GpulfError:
        pass


@pytest.mark.parametrize("name", READER_NAMES)
@FUZZ
@given(data=st.data())
def test_readers_on_mutated_files(seeds, tmp_path, name, data):
    if name not in seeds:
        pytest.skip(f"{name}: its writer is not installed")
    _check_reader(seeds, tmp_path, name, data.draw(mutated(seeds[name])))


@FUZZ
@given(blob=st.binary(max_size=512), name=st.sampled_from(READER_NAMES))
def test_readers_on_random_bytes(seeds, tmp_path, blob, name):
    _check_reader(seeds, tmp_path, name, blob)


@FUZZ
@given(data=st.data())
def test_png_decoder_on_mutated_bytes(seeds, data):
    """gpulf's own PNG decoder directly (read_image only uses it for some PNGs)."""
    blob = data.draw(mutated(seeds[data.draw(st.sampled_from(["rgb.png", "g16.png", "rgba16.png"]))]))
    STATS["readers"] += 1
    try:
        with no_hang():
            decode_png(blob)
    except GpulfError:
        pass


# --- the command line ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def cli_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    lf = np.random.default_rng(1).random((3, 3, 6, 6, 1)).astype(np.float32)
    io.write(d / "lf.npz", lf)
    (d / "bad.npz").write_bytes(b"PK\x03\x04 not really")
    (d / "scene.toml").write_text(
        'name = "tiny"\n[geometry]\nviews = [3, 3]\nsize = [12, 12]\nslope_range = [0.0, 1.0]\n'
        '[[layers]]\ntype = "plane"\nslope = 0.5\n[[effects]]\ntype = "gaussian"\nsigma = 0.05\n'
    )
    (d / "bad.toml").write_text("[geometry\nviews = 3")
    (d / "out").mkdir()
    return d


COMMANDS = ["filter", "render", "simulate", "plan", "info", "demo"]  # batch starts a Dask cluster: not fuzzed
OPTIONS = [
    "--hyperfan", "--plane", "--dualfan", "--hypercone", "--gaussian", "--bw", "--hypercone-bw",
    "--hypercone-method", "--rolloff", "--order", "--method", "--memory-limit", "--keep", "--backend",
    "--device", "--no-clamp", "--view", "--backscatter", "--backscatter-sigma", "--auto", "--pad", "--taps",
    "--bits", "--clean", "--seed", "--output", "--support", "--engine", "--json", "--scene", "--out",
    "--quiet", "-q", "--help", "--version", "--frobnicate",
]
VALUES = [
    "0", "1", "-1", "2", "0.5", "-0.5", "1e-300", "1e300", "nan", "inf", "-inf", "3", "17", "0x10", "", " ",
    "abc", "2GiB", "1", "100MB", "rotated", "direct", "gaussian", "butter", "frequency", "hybrid", "spatial",
    "circular", "auto", "numpy", "opencl", "warp", "cuda", "before", "after", "slice", "full", "scipy", "8",
    "16", "3x3x6x6", "3x3x6x6x1", "1000x1000x8x8", "3x3", "demo", "lowlight", "é", "\x00", "--",
]


@st.composite
def argv_lists(draw, files: Path):
    paths = [str(files / n) for n in ("lf.npz", "bad.npz", "scene.toml", "bad.toml", "missing.npz",
                                      "out/o.npz", "out/o.png", "out/o.npy", "out/o.tif", "out/t.npz",
                                      "nodir/o.npz", "out")]
    tokens = st.one_of(st.sampled_from(OPTIONS), st.sampled_from(VALUES), st.sampled_from(paths),
                       st.text(max_size=6))
    head = [draw(st.sampled_from(COMMANDS))] if draw(st.integers(0, 9)) else []
    return head + draw(st.lists(tokens, max_size=9))


#: Each command's positionals (as path keys) and its own options with plausible values.
STRUCTURED = {
    "filter": (["lf", "out_npz"], {
        "--hyperfan": [["0", "1"], ["1", "0"], ["-1e3", "1e3"], ["0", "nan"]], "--plane": [["0"], ["2.5"], ["1e13"]],
        "--dualfan": [["0", "1"]], "--hypercone": [[]], "--gaussian": [[]], "--bw": [["0.05"], ["1e-300"], ["1e6"], ["0"]],
        "--method": [["auto"], ["frequency"], ["hybrid"], ["spatial"], ["circular"]],
        "--memory-limit": [["1"], ["1MB"], ["2GiB"], ["x"]], "--keep": [["0.5"], ["1"], ["3"], ["0"], ["2.5"]],
        "--backend": [["numpy"], ["opencl"], ["warp"], ["x"]], "--no-clamp": [[]], "--view": [["0", "0"], ["5", "5"]],
        "--backscatter": [["before"], ["after"]], "--backscatter-sigma": [["4"], ["0"]], "--auto": [[]],
        "--rolloff": [["butter"]], "--order": [["0.5"], ["1e4"]],
    }),
    "render": (["lf", "out_png"], {
        "--plane": [["0"], ["0.5"]], "--hyperfan": [["0", "1"]], "--view": [["1", "1"], ["0", "9"]],
        "--keep": [["0.05"], ["10"], ["1"]], "--pad": [["9"], ["5", "5", "16", "16"], ["3", "3"], ["0"]],
        "--taps": [["taps"], ["bad_npz"]], "--backend": [["numpy"], ["opencl"], ["warp"]], "--bits": [["8"], ["16"]],
        "--bw": [["0.1"], ["-1"]],
    }),
    "simulate": (["scene", "out_npz"], {"--clean": [["out_npz2"], ["nodir"]], "--seed": [["0"], ["-1"], ["99"]]}),
    "plan": (["shape"], {
        "--plane": [["0"]], "--hyperfan": [["0", "1"]], "--output": [["slice"], ["full"]],
        "--memory-limit": [["1"], ["10MB"]], "--taps": [["0.1"], ["100"], ["-1"]],
        "--support": [["3", "3", "3", "3"], ["0", "1", "1", "1"]], "--engine": [["numpy"], ["scipy"]],
        "--json": [[]],
    }),
    "demo": ([], {"--scene": [["scene"], ["bad_toml"]], "--seed": [["1"]], "--out": [["out_dir"]], "--auto": [[]]}),
    "info": ([], {}),
}


@st.composite
def structured_argv(draw, files: Path):
    paths = {"lf": files / "lf.npz", "out_npz": files / "out" / "o.npz", "out_npz2": files / "out" / "c.npz",
             "out_png": files / "out" / "o.png", "taps": files / "out" / "taps.npz", "bad_npz": files / "bad.npz",
             "scene": files / "scene.toml", "bad_toml": files / "bad.toml", "nodir": files / "nodir" / "x.npz",
             "out_dir": files / "out" / "demo"}
    cmd = draw(st.sampled_from(sorted(STRUCTURED)))
    positional, options = STRUCTURED[cmd]
    argv = [cmd]
    for key in positional:
        if key == "shape":
            argv.append(draw(st.sampled_from(["3x3x6x6", "3x3x6x6x3", "1x1x1x1", str(paths["lf"]), "9x9x0x5"])))
        else:
            argv.append(str(paths[key]) if draw(st.integers(0, 7)) else str(paths["bad_npz"]))
    names = draw(st.lists(st.sampled_from(sorted(options)), max_size=4, unique=True)) if options else []
    kinds = [k for k in ("--hyperfan", "--plane", "--dualfan", "--hypercone", "--gaussian") if k in options]
    if kinds and not any(n in kinds for n in names) and draw(st.integers(0, 4)):
        names.insert(0, draw(st.sampled_from(kinds)))  # mostly with a passband, so the command runs
    for name in names:
        argv.append(name)
        argv.extend(str(paths.get(v, v)) for v in draw(st.sampled_from(options[name])))
    if cmd == "demo" and "--scene" not in names:
        argv += ["--scene", str(paths["scene"])]
    if cmd == "demo" and "--out" not in names:
        argv += ["--out", str(paths["out_dir"])]
    return argv


def run_cli(argv):
    out, err = _io.StringIO(), _io.StringIO()
    code = None
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), no_hang():
        try:
            code = main(argv)
        except SystemExit as exc:  # --help / --version inside a subcommand
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    return code, out.getvalue(), err.getvalue()


@FUZZ
@given(data=st.data())
def test_cli_random_argv(cli_files, data):
    argv = data.draw(argv_lists(cli_files))
    if "demo" in argv[:1] and "--scene" not in argv:
        argv = [*argv, "--scene", str(cli_files / "scene.toml")]  # the default scene is slow
    if argv[:1] == ["demo"] and "--out" not in argv:
        argv = [*argv, "--out", str(cli_files / "out" / "demo")]
    STATS["cli"] += 1
    code, out, err = run_cli(argv)
    assert code in (0, 1, 2), (argv, code, err)
    assert "internal error" not in err and "Traceback" not in err, (argv, err)
    lines = [ln for ln in err.splitlines() if "error" in ln]
    assert len(lines) <= 1, (argv, err)
    if code == 2:
        assert lines, (argv, err)


@FUZZ
@given(data=st.data())
def test_cli_structured_argv(cli_files, data):
    """Argument lists a user might type, each option with plausible (and some bad) values:
    these get past the parser into the commands themselves."""
    argv = data.draw(structured_argv(cli_files))
    STATS["cli"] += 1
    code, out, err = run_cli(argv)
    assert code in (0, 1, 2), (argv, code, err)
    assert "internal error" not in err and "Traceback" not in err, (argv, err)
    assert len([ln for ln in err.splitlines() if "error" in ln]) <= 1, (argv, err)


@pytest.mark.parametrize("argv, code", [
    (["plan", "1000x1000x8x8", "--plane", "0"], 1),  # would need 500 GiB: refused, not a MemoryError
    (["filter", "{lf}", "{out}/o.npz", "--plane", "0", "--bw", "nan"], 2),
    (["render", "{lf}", "{out}/o.png", "--plane", "0", "--backend", "numpy", "--view", "9", "0"], 2),
    (["simulate", "{bad_toml}", "{out}/s.npz"], 1),
    (["simulate", "{bad_npz}", "{out}/s.npz"], 1),  # binary, not UTF-8: was a UnicodeDecodeError
])
def test_cli_fuzz_findings(cli_files, argv, code):
    """Inputs the fuzzer found, kept as regressions."""
    sub = {"lf": cli_files / "lf.npz", "out": cli_files / "out", "bad_toml": cli_files / "bad.toml",
           "bad_npz": cli_files / "bad.npz"}
    argv = [a.format(**sub) for a in argv]
    got, _, err = run_cli(argv)
    assert got == code and "internal error" not in err and len(err.strip().splitlines()) == 1, err


READER_FUZZERS = ("test_readers_on_mutated_files", "test_readers_on_random_bytes", "test_png_decoder_on_mutated_bytes")
CLI_FUZZERS = ("test_cli_random_argv", "test_cli_structured_argv")


def test_zz_every_fuzzer_tried_its_examples(request):
    """The fuzz tests above (this one runs after them, in file order) reached the readers and
    the command line with at least their profile's number of examples each, and prints how
    many (run with -s to see it): a fuzzer that draws nothing, or skips before reading, fails."""
    ran = {item.originalname for item in request.session.items if item.module is sys.modules[__name__]}
    readers, cli = [n for n in READER_FUZZERS if n in ran], [n for n in CLI_FUZZERS if n in ran]
    if not readers and not cli:
        pytest.skip("no fuzz test was selected in this session")
    sys.stderr.write(f"\nfuzz [{PROFILE}]: {STATS['readers']} reader inputs, {STATS['cli']} argv lists\n")
    assert STATS["readers"] >= FUZZ.max_examples * len(readers), (STATS, readers)
    assert STATS["cli"] >= FUZZ.max_examples * len(cli), (STATS, cli)


@pytest.mark.parametrize("compress", [False, True])
@pytest.mark.parametrize("mdtype", [0, 8, 10, 11, 14, 15, 19, 20, 255])
def test_mat_unknown_data_type_is_refused_not_a_crash(tmp_path, mdtype, compress):
    """Fuzz finding: scipy.io.loadmat (<= 1.17) segfaults on a data element of an unknown type
    (scipy/scipy#25349); gpulf walks the element tags first and raises FormatError."""
    import scipy.io

    lfm = np.random.default_rng(2).random((3, 3, 4, 5, 2)).astype(np.float32)
    scipy.io.savemat(tmp_path / "ok.mat", {"LF": lfm})
    raw = bytearray((tmp_path / "ok.mat").read_bytes())
    assert struct.unpack("<I", raw[192:196])[0] == 7  # miSINGLE: the real part's tag
    raw[192:196] = struct.pack("<I", mdtype)
    if compress:  # the same variable inside an miCOMPRESSED element
        body = zlib.compress(bytes(raw[128:]))
        raw = raw[:128] + struct.pack("<II", 15, len(body)) + body
    p = tmp_path / "bad.mat"
    p.write_bytes(bytes(raw))
    with pytest.raises(gpulf.FormatError, match="bad.mat"):
        io.read(p)


@pytest.mark.parametrize("reader", ["lightfield", "taps"])
def test_npz_unknown_zip_version_is_a_format_error(tmp_path, reader):
    """Fuzz finding: zipfile raises NotImplementedError for a member needing a newer zip
    version ("zip file version 6.4"): it is a damaged file, FormatError."""
    from gpulf import fir

    p = tmp_path / "x.npz"
    if reader == "taps":
        fir.Taps([[0, 0, 0, 0]], [1.0]).save(p)
    else:
        io.write(p, np.zeros((1, 1, 2, 2, 1), np.float32))
    raw = bytearray(p.read_bytes())
    central = raw.index(b"PK\x01\x02")
    raw[central + 6:central + 8] = struct.pack("<H", 64)  # version needed to extract: 6.4
    p.write_bytes(bytes(raw))
    with pytest.raises(gpulf.FormatError, match="x.npz"):
        fir.Taps.load(p) if reader == "taps" else io.read(p)
