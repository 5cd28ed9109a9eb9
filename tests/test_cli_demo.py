"""``gpulf demo``: every built-in scene offered, each scored against its own reference."""

from __future__ import annotations

import json

import numpy as np
import pytest

from gpulf import metrics, simulate
from gpulf.cli import main


def test_help_lists_every_builtin_scene(capsys):
    assert main(["demo", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    for name in simulate.builtin_scenes():
        assert name in out


def test_turbid_demo_scores_against_the_reference_with_cnr(tmp_path, capsys):
    assert main(["demo", "--scene", "turbid", "--out", str(tmp_path / "d")]) == 0
    table = capsys.readouterr().out
    assert "| CNR |" in table
    res = json.loads((tmp_path / "d" / "results.json").read_text())
    rows = {r["filter"]: r for r in res["rows"]}
    r = simulate.render("turbid")  # the same scene and seed: the demo's input, independently
    ct = (4, 4)
    assert rows["noisy input"]["psnr"] == pytest.approx(metrics.psnr(r.observed[ct], r.reference[ct]), abs=1e-9)
    assert rows["noisy input"]["cnr"] == pytest.approx(r.cnr(r.observed[ct]), rel=1e-9)
    assert rows["hyperfan"]["cnr"] > rows["planar"]["cnr"] > rows["noisy input"]["cnr"]
    assert [e["type"] for e in res["timings"]["effects"]] == ["backscatter", "gaussian"]


def test_demo_runs_a_json_scene_file(tmp_path):
    spec = {"name": "tiny", "geometry": {"views": [3, 3], "size": [24, 24], "slope_range": [0.0, 0.5]},
            "layers": [{"type": "plane", "slope": 0.5, "seed": 1}, {"type": "plane", "slope": -2.0, "seed": 2,
                                                                    "extent": {"shape": "disc", "radius": 5.0}}],
            "effects": [{"type": "gaussian", "sigma": 0.1}]}
    path = tmp_path / "tiny.json"
    path.write_text(json.dumps(spec))
    assert main(["demo", "--scene", str(path), "--out", str(tmp_path / "d")]) == 0
    res = json.loads((tmp_path / "d" / "results.json").read_text())
    r = simulate.render(spec)
    # scored against the in-range plane alone: the occluder at slope -2 is not in the reference
    assert not np.array_equal(r.reference, r.clean)
    assert res["rows"][0]["psnr"] == pytest.approx(metrics.psnr(r.observed[1, 1], r.reference[1, 1]), abs=1e-9)


def test_demo_refuses_a_scene_without_focus_range(tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text("[geometry]\nviews = [3, 3]\nsize = [8, 8]\n")
    assert main(["demo", "--scene", str(path), "--out", str(tmp_path / "d")]) == 2
    assert "slope_range" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()  # refused before any work
