"""The gpulf command line: the commands as a user runs them, and its error contract.

Usage errors exit 2 and runtime errors 1, each with one line on stderr and no traceback
unless --debug.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from gpulf import io, metrics
from gpulf.cli import main
from gpulf.io.png import decode_png, encode_png


def gpulf(*args, check_rc=None):
    """Run the real entry point in a subprocess (as a user would)."""
    p = subprocess.run([sys.executable, "-m", "gpulf", *args], capture_output=True, text=True)
    if check_rc is not None:
        assert p.returncode == check_rc, p.stderr
    return p


def test_demo_writes_table_sheet_and_hyperfan_beats_planar(tmp_path):
    p = gpulf("demo", "--out", str(tmp_path / "d"), check_rc=0)
    assert "| hyperfan |" in p.stdout and "| planar |" in p.stdout
    res = json.loads((tmp_path / "d" / "results.json").read_text())
    psnr = {r["filter"]: r["psnr"] for r in res["rows"]}
    assert 13 < psnr["noisy input"] < 15  # about 14 dB input, as the issue asks
    assert psnr["hyperfan"] > psnr["planar"] + 1.5
    assert psnr["hyperfan"] == max(psnr.values())
    sheet = io.read_image(tmp_path / "d" / "contact_sheet.png")
    assert sheet.ndim == 3 and sheet.shape[2] == 3 and sheet.shape[0] > 200


def test_simulate_writes_observed_clean_and_slopes(tmp_path):
    out, clean = tmp_path / "o.npz", tmp_path / "c.npz"
    gpulf("simulate", "demo", str(out), "--clean", str(clean), "--seed", "3", check_rc=0)
    o, c = io.read(out), io.read(clean)
    assert o.shape == c.shape == (9, 9, 128, 128, 1)
    assert o.meta["slopes"].shape == (9, 9, 128, 128) and o.meta["seed"] == 3
    assert 13 < metrics.psnr(o.data[4, 4], c.data[4, 4]) < 15


def test_info_lists_versions():
    p = gpulf("info", check_rc=0)
    assert p.stdout.startswith("gpulf ") and "numpy" in p.stdout and "backends" in p.stdout


@pytest.mark.parametrize(
    "args, rc, words",
    [
        (["nosuchcommand"], 2, "invalid choice"),
        (["demo", "--seed", "x"], 2, "invalid int"),
        (["simulate", "demo", "out.txt"], 2, ".npz"),
        (["simulate", "/nonexistent/scene.toml", "o.npz"], 1, "not found"),
    ],
)
def test_errors_are_one_line_with_exit_codes(args, rc, words, tmp_path):
    p = subprocess.run([sys.executable, "-m", "gpulf", *args], capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode == rc
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in p.stderr


def test_debug_shows_traceback(tmp_path):
    p = subprocess.run([sys.executable, "-m", "gpulf", "--debug", "simulate", "/nonexistent.toml", "o.npz"],
                       capture_output=True, text=True, cwd=tmp_path)
    assert p.returncode != 0 and "Traceback" in p.stderr


def test_main_returns_status_in_process(capsys):
    assert main(["--version"]) == 0
    assert "gpulf" in capsys.readouterr().out


# --- everyday use, as a new user meets it (issue 20) ---------------------------------------


@pytest.fixture(scope="module")
def small_lf(tmp_path_factory):
    path = tmp_path_factory.mktemp("lf") / "lf.npz"
    io.write(path, np.random.default_rng(4).random((3, 3, 12, 10, 1)).astype(np.float32))
    return path


def _parse(*argv):
    from gpulf.cli import build_parser

    return build_parser().parse_args(list(argv))


@pytest.mark.parametrize("argv, want", [
    (["--plane", "-1e-3"], {"slope": -1e-3}),
    (["--hyperfan", "-2e-1", "1"], {"slope1": -0.2, "slope2": 1.0}),
    (["--hyperfan", "-1", "-.5"], {"slope1": -1.0, "slope2": -0.5}),
    (["--dualfan", "-3E+0", "-2.5e-1"], {"slope1": -3.0, "slope2": -0.25}),
])
def test_negative_numbers_in_any_notation(argv, want):
    from gpulf.cli._options import passband_from_args

    for command in (["filter", "a.npz", "b.npz"], ["render", "a.npz", "b.png"], ["plan", "3x3x8x8"]):
        pb = passband_from_args(_parse(*command, *argv))
        assert {k: pb.params[k] for k in want} == pytest.approx(want), (command, pb.params)


def test_negative_numbers_run_end_to_end(small_lf, tmp_path, capsys):
    out = tmp_path / "o.npz"
    assert main(["filter", str(small_lf), str(out), "--plane", "-1e-3", "--method", "frequency"]) == 0
    assert io.read(out).meta["gpulf_filter"]["passband"]["slope"] == -1e-3
    assert main(["plan", "3x3x8x8", "--hyperfan", "-2e-1", "1", "--json"]) == 0


def _commands():
    from gpulf.cli import build_parser

    return next(a for a in build_parser()._actions if a.dest == "command").choices


def test_quiet_and_debug_after_every_command():
    for name, parser in _commands().items():
        actions = {o for a in parser._actions for o in a.option_strings}
        assert {"-q", "--quiet", "--debug"} <= actions, name
    assert _parse("filter", "a.npz", "b.npz", "--plane", "0", "-q").quiet is True
    assert _parse("-q", "filter", "a.npz", "b.npz", "--plane", "0").quiet is True  # not undone by the command
    assert _parse("filter", "a.npz", "b.npz", "--plane", "0").quiet is False
    assert _parse("info", "--debug").debug is True


def test_quiet_filter_and_render_print_nothing(small_lf, tmp_path, capsys):
    assert main(["filter", str(small_lf), str(tmp_path / "o.npz"), "--plane", "0", "--method", "frequency", "-q"]) == 0
    assert main(["render", str(small_lf), str(tmp_path / "o.png"), "--plane", "0", "--backend", "numpy", "-q"]) == 0
    assert main(["render", str(small_lf), str(tmp_path / "v.png"), "--no-filter", "-q"]) == 0
    assert capsys.readouterr().err == ""
    assert main(["filter", str(small_lf), str(tmp_path / "o.npz"), "--plane", "0", "--method", "frequency"]) == 0
    assert "plane via frequency" in capsys.readouterr().err


MARKUP = re.compile(r"``|:(func|mod|class|meth|attr|data|exc|obj|ref):`")


def test_help_texts_show_no_sphinx_markup():
    from gpulf.cli import build_parser, plain

    assert not MARKUP.search(build_parser().format_help())
    for name, parser in _commands().items():
        text = parser.format_help()
        assert not MARKUP.search(text), f"gpulf {name} --help:\n{text}"
    assert plain("run :func:`gpulf.reference.filter_fft` or :func:`~gpulf.fir.design` on ``x``") == \
        "run gpulf.reference.filter_fft or design on x"


@pytest.mark.parametrize("exc, words", [
    (OSError(28, "No space left on device", "/full/out.npz"), "error: No space left on device: /full/out.npz"),
    (PermissionError(13, "Permission denied", "/etc/x"), "error: Permission denied: /etc/x"),
    (OSError(27, "File too large"), "error: File too large"),
    (MemoryError(), "error: out of memory"),
])
def test_system_failures_are_plain_one_line_errors(monkeypatch, capsys, exc, words):
    """Not "internal error ... rerun with --debug": the system's limits are no bug of gpulf."""
    import gpulf.cli.info

    def fail(args):
        raise exc

    monkeypatch.setattr(gpulf.cli.info, "run", fail)
    assert main(["info"]) == 1
    err = capsys.readouterr().err
    assert err.strip().splitlines() == [err.strip()] and words in err and "internal error" not in err, err
    with pytest.raises(type(exc)):
        main(["info", "--debug"])


def test_a_bug_is_still_an_internal_error(monkeypatch, capsys):
    import gpulf.cli.info

    monkeypatch.setattr(gpulf.cli.info, "run", lambda args: {}["missing"])
    assert main(["info"]) == 1
    assert "internal error: KeyError" in capsys.readouterr().err


def test_info_prints_no_warp_driver_notice():
    p = gpulf("info", check_rc=0)
    assert "Could not find or load the NVIDIA CUDA driver" not in p.stderr + p.stdout


def test_native_stderr_filter_keeps_real_messages(capfd):
    import os

    from gpulf._stderr import native_stderr_without

    with native_stderr_without(r"harmless notice"):
        os.write(2, b"Warp CUDA warning: a harmless notice\nWarp CUDA error: a real failure\n")
        sys.stderr.write("python-level line\n")
    err = capfd.readouterr().err
    assert "harmless" not in err and "Warp CUDA error: a real failure" in err and "python-level line" in err
    os.write(2, b"after the block\n")
    assert capfd.readouterr().err == "after the block\n"


def _views(folder, name, grid=(2, 3), size=(4, 5)):
    """8-bit views whose samples say where they are; returns them (t, s, v, u)."""
    folder.mkdir()
    t, s, v, u = np.meshgrid(*(np.arange(n) for n in (*grid, *size)), indexing="ij")
    codes = (10 + 60 * t + 20 * s + 3 * v + u).astype(np.uint8)
    for i in range(grid[0]):
        for j in range(grid[1]):
            (folder / name(i, j)).write_bytes(encode_png(codes[i, j]))
    return codes


def test_pattern_and_grid_options_read_custom_view_names(tmp_path):
    """The README's promise: custom {t}/{s} names (and {k} with a grid) from the command line;
    the written view is the file of that camera, pixel for pixel."""
    codes = _views(tmp_path / "cams", lambda t, s: f"cam_{t}-{s}.png")
    p = gpulf("render", str(tmp_path / "cams"), str(tmp_path / "v.png"), "--no-filter", "--view", "1", "2")
    assert p.returncode == 1 and "--pattern" in p.stderr, p.stderr  # the hint names the CLI option
    gpulf("render", str(tmp_path / "cams"), str(tmp_path / "v.png"), "--no-filter", "--view", "1", "2",
          "--pattern", "cam_{t}-{s}.png", check_rc=0)
    assert np.array_equal(decode_png((tmp_path / "v.png").read_bytes()), codes[1, 2])
    codes = _views(tmp_path / "k", lambda t, s: f"view{3 * t + s:02d}.png")
    gpulf("render", str(tmp_path / "k"), str(tmp_path / "k.png"), "--no-filter", "--view", "1", "0",
          "--pattern", "view{k}.png", "--grid", "2", "3", check_rc=0)
    assert np.array_equal(decode_png((tmp_path / "k.png").read_bytes()), codes[1, 0])


def test_lenslet_size_reads_an_eslf_image(tmp_path):
    lt, ls, nv, nu = 3, 4, 5, 6
    mosaic = np.random.default_rng(9).integers(0, 256, (nv * lt, nu * ls), dtype=np.uint8)
    (tmp_path / "eslf.png").write_bytes(encode_png(mosaic))
    gpulf("render", str(tmp_path / "eslf.png"), str(tmp_path / "v.png"), "--no-filter", "--view", "2", "1",
          "--lenslet-size", "3", "4", check_rc=0)
    assert np.array_equal(decode_png((tmp_path / "v.png").read_bytes()), mosaic[2::lt, 1::ls])
    p = gpulf("render", str(tmp_path / "eslf.png"), str(tmp_path / "v.png"), "--no-filter", "--lenslet-size", "7")
    assert p.returncode == 1 and "lenslet" in p.stderr  # 7 divides neither 15 nor 24


def test_an_output_that_is_an_input_view_is_refused(tmp_path):
    codes = _views(tmp_path / "views", lambda t, s: f"out_{t:02d}_{s:02d}_x.png")
    victim = tmp_path / "views" / "out_00_01_x.png"
    before = victim.read_bytes()
    p = gpulf("filter", str(tmp_path / "views"), str(victim), "--plane", "0")
    assert p.returncode == 2 and "input folder" in p.stderr, p.stderr
    assert victim.read_bytes() == before and len(list((tmp_path / "views").iterdir())) == codes.shape[0] * codes.shape[1]


def test_oddly_scaled_and_empty_inputs_are_data_errors(tmp_path):
    """A float light field in 0..255 (the output would be 99 % exactly 1.0) and an all-NaN one
    (all zeros) are refused with exit status 1, also with --auto; --no-clamp filters 0..255 as is."""
    lf = np.random.default_rng(6).random((5, 5, 16, 16, 1)).astype(np.float32)
    io.write(tmp_path / "scaled.npz", lf * 255)
    io.write(tmp_path / "nan.npz", np.full(lf.shape, np.nan, np.float32))
    for argv in (["--plane", "0"], ["--auto"]):
        p = gpulf("filter", str(tmp_path / "scaled.npz"), str(tmp_path / "o.npz"), *argv)
        assert p.returncode == 1 and "not in the linear [0, 1] scale" in p.stderr and "--no-clamp" in p.stderr, p.stderr
        p = gpulf("filter", str(tmp_path / "nan.npz"), str(tmp_path / "o.npz"), *argv)
        assert p.returncode == 1 and "no valid sample" in p.stderr and "nan.npz" in p.stderr, p.stderr
    assert not (tmp_path / "o.npz").exists()
    gpulf("filter", str(tmp_path / "scaled.npz"), str(tmp_path / "o.npz"), "--plane", "0", "--no-clamp",
          "--method", "frequency", check_rc=0)
    out = io.read(tmp_path / "o.npz").data
    assert out.max() > 100 and (out == 1.0).mean() < 0.01  # 255 times the [0, 1] result, nothing flattened


def test_numbers_print_without_round_off_tails():
    from gpulf.cli._format import number, values

    assert number(-2.8000000000000043) == "-2.8" and number(0.30000000000000004) == "0.3"
    assert number(3.0) == "3" and number(7) == "7" and number(1e-7) == "1e-07" and number(-0.0) == "0"
    assert number(float("inf")) == "inf" and number("text") == "text" and number(True) == "True"
    assert values({"slope1": -2.8000000000000043, "bw": 0.05, "hc": [0.1 + 0.2, None]}) == \
        "slope1=-2.8, bw=0.05, hc=[0.3, None]"


def test_auto_prints_tuned_values_sensibly(small_lf, tmp_path):
    big = tmp_path / "lf.npz"
    io.write(big, np.random.default_rng(3).random((9, 9, 16, 16, 1)).astype(np.float32))
    p = gpulf("filter", str(big), str(tmp_path / "o.npz"), "--hyperfan", "0", "1", "--auto", check_rc=0)
    line = next(x for x in p.stderr.splitlines() if x.startswith("tuned parameters: "))
    for num in re.findall(r"-?\d+\.?\d*(?:e[-+]?\d+)?", line.split(": ", 1)[1]):
        mantissa = num.lstrip("-").split("e")[0].replace(".", "").lstrip("0")
        assert len(mantissa) <= 6, (num, line)  # 6 significant digits at most
    stored = io.read(tmp_path / "o.npz").meta["gpulf_filter"]["tuned"]["params"]
    from gpulf.cli._format import values

    assert line == "tuned parameters: " + values(stored)


def test_docs_never_link_outside_the_repository():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    texts = {p: p.read_text() for p in [root / "README.md", *sorted((root / "docs").glob("*.md"))]}
    for path, text in texts.items():
        for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text):
            if not target.startswith(("http://", "https://")):
                where = (path.parent / target).resolve()
                assert where.is_relative_to(root), f"{path.name} links outside the repository: {target}"
                assert where.exists(), f"{path.name} links to missing {target}"
    assert "(docs/design.md)" in texts[root / "README.md"]
