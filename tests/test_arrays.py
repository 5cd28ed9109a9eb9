"""Streaming helpers: sources, mapped slabs, atomic output targets."""

from __future__ import annotations

import os

import numpy as np
import pytest

from gpulf import _arrays
from gpulf.errors import ParameterError, ParameterTypeError


def test_source_adds_the_channel_axis_without_reading(tmp_path):
    mm = np.lib.format.open_memmap(tmp_path / "a.npy", mode="w+", dtype=np.float32, shape=(2, 3, 4, 5))
    src, was_4d = _arrays.source(mm)
    assert was_4d and src.shape == (2, 3, 4, 5, 1) and np.shares_memory(src, mm)
    with pytest.raises(ParameterTypeError, match="real numeric array"):
        _arrays.source(np.zeros((2, 2, 2, 2), complex))
    with pytest.raises(ParameterError, match="empty dimension"):
        _arrays.source(np.zeros((2, 0, 2, 2)))


def test_write_outputs_renames_nothing_before_the_fill_returns(tmp_path):
    a, b = tmp_path / "a.npy", tmp_path / "b.npy"
    seen = []

    def fill(x, y):
        seen.append(sorted(os.listdir(tmp_path)))  # only temporaries while filling
        x[...] = 1
        y[...] = 2

    x, y = _arrays.write_outputs([(a, (2, 3), np.float32, "out"), (b, (3,), np.float64, "weight_out")], fill)
    assert not any(n in ("a.npy", "b.npy") for n in seen[0])
    assert np.load(a).tolist() == [[1, 1, 1]] * 2 and np.load(b).tolist() == [2, 2, 2]
    assert isinstance(x, np.memmap) and y.dtype == np.float64

    def fail(x, y):
        raise RuntimeError("stop")

    c, d = tmp_path / "c.npy", tmp_path / "d.npy"
    with pytest.raises(RuntimeError):
        _arrays.write_outputs([(c, (2,), np.float32, "out"), (d, (2,), np.float32, "weight_out")], fail)
    assert sorted(os.listdir(tmp_path)) == ["a.npy", "b.npy"]


def test_write_all_and_count_through_a_memmap(tmp_path):
    res = np.arange(24, dtype=np.float32).reshape(2, 3, 4)
    mm = np.lib.format.open_memmap(tmp_path / "m.npy", mode="w+", dtype=np.float32, shape=res.shape)
    _arrays.write_all(mm, res)
    mm.flush()
    assert np.array_equal(np.load(tmp_path / "m.npy"), res)  # dropped pages reached the file
    assert _arrays.count(mm, lambda a: a >= 10) == 14


def test_out_target_checks():
    assert _arrays.out_target(None, (2,), np.float32) == (None, None)
    assert _arrays.out_target("x.npy", (2,), np.float32) == (None, "x.npy")
    with pytest.raises(ParameterError, match="weight_out must be an array or a path ending in .npy"):
        _arrays.out_target("x.npz", (2,), np.float32, "weight_out")
    with pytest.raises(ParameterError, match=r"result's shape \(2,\)"):
        _arrays.out_target(np.zeros(3), (2,), np.float32)
    assert _arrays.is_stream("x.npy") and not _arrays.is_stream(np.zeros(2)) and not _arrays.is_stream(None)
