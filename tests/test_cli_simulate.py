"""``gpulf simulate``: outputs checked before any work, written atomically."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from gpulf import io, simulate
from gpulf.cli import main

SMALL = {"geometry": {"views": [3, 3], "size": [16, 16], "slope_range": [0.0, 1.0]},
         "layers": [{"type": "plane", "slope": 0.5}, {"type": "plane", "slope": -2.0, "extent": {"shape": "disc", "radius": 4}}],
         "effects": [{"type": "gaussian", "sigma": 0.1}]}


@pytest.fixture
def scene_file(tmp_path):
    path = tmp_path / "small.json"
    path.write_text(json.dumps(SMALL))
    return str(path)


def test_missing_clean_folder_fails_before_writing_out(tmp_path, capsys, scene_file):
    out = tmp_path / "out.npz"
    assert main(["simulate", scene_file, str(out), "--clean", str(tmp_path / "nope" / "clean.npz")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not exist" in err[0] and "nope" in err[0]
    assert not out.exists() and os.listdir(tmp_path) == ["small.json"]


@pytest.mark.parametrize("bad, words", [("same", "named twice"), ("folder", "is a folder"), ("txt", ".npz"),
                                        ("scene", "is the input")])
def test_bad_outputs_are_usage_errors(tmp_path, capsys, scene_file, bad, words):
    out = tmp_path / "out.npz"
    other = {"same": str(out), "folder": str(tmp_path / "dir.npz"), "txt": str(tmp_path / "c.txt"),
             "scene": scene_file[:-5] + ".npz"}[bad]
    if bad == "scene":  # a scene file that happens to end in .npz must not be overwritten
        os.replace(scene_file, other)
        scene_file = other
    (tmp_path / "dir.npz").mkdir()
    assert main(["simulate", scene_file, str(out), "--clean", other]) == 2
    assert words in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write into a read-only folder")
def test_read_only_folder_is_refused(tmp_path, capsys, scene_file):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        assert main(["simulate", scene_file, str(tmp_path / "out.npz"), "--reference", str(ro / "r.npz")]) == 1
    finally:
        ro.chmod(0o700)
    assert "r.npz" in capsys.readouterr().err and not (tmp_path / "out.npz").exists()


def test_writes_observed_clean_and_reference(tmp_path, scene_file):
    paths = [tmp_path / f"{n}.npz" for n in ("o", "c", "r")]
    assert main(["simulate", scene_file, str(paths[0]), "--clean", str(paths[1]), "--reference", str(paths[2]),
                 "--seed", "4"]) == 0
    r = simulate.render(SMALL, seed=4)
    for path, want in zip(paths, (r.observed, r.clean, r.reference)):
        np.testing.assert_array_equal(io.read(path).data, want)
    assert io.read(paths[2]).meta["reference"] is True


def test_reference_needs_a_focus_range(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text("[geometry]\nviews = [3, 3]\nsize = [8, 8]\n")
    assert main(["simulate", str(path), str(tmp_path / "o.npz"), "--reference", str(tmp_path / "r.npz")]) == 2
    assert "slope_range" in capsys.readouterr().err and not (tmp_path / "o.npz").exists()
