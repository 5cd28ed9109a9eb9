"""gpulf.LightField: layout normalisation and validation."""

from __future__ import annotations

import numpy as np
import pytest

from gpulf import LightField
from gpulf.lightfield import like, unpack
from gpulf.errors import ParameterError, ParameterTypeError


def test_layout_and_views():
    lf = LightField(np.zeros((3, 4, 5, 6), np.uint8))
    assert lf.shape == (3, 4, 5, 6, 1) and lf.data.dtype == np.float32
    assert lf.views == (3, 4) and lf.centre == (1, 1)
    assert lf.view().shape == (5, 6, 1)
    lf = LightField(np.full((2, 2, 3, 3, 3), 65535, np.uint16))
    assert lf.data.max() == 1.0


def test_weight_checks():
    with pytest.raises(ParameterError, match="weight"):
        LightField(np.zeros((2, 2, 3, 3, 1)), weight=np.ones((2, 2, 3)))
    w = np.ones((2, 2, 3, 3))
    w[0, 0, 0, 0] = np.nan
    lf = LightField(np.zeros((2, 2, 3, 3, 1)), weight=w)
    assert lf.weight[0, 0, 0, 0] == 0
    with pytest.raises(ParameterError, match="view"):
        lf.view(5, 0)
    with pytest.raises(ParameterTypeError):
        LightField(np.array([["x"]]))
    with pytest.raises(ParameterError, match="dimensions"):
        LightField(np.zeros((2, 3)))


def test_unpack_and_like():
    data = np.zeros((2, 2, 3, 3, 1), np.float32)
    w = np.full((2, 2, 3, 3), 0.5, np.float32)
    lf = LightField(data, w, meta={"a": 1})
    assert unpack(lf) == (lf.data, lf.weight, lf)
    other = np.ones_like(w)
    assert unpack(lf, other)[1] is other  # an explicit weight wins
    assert unpack(data, w) == (data, w, None)
    out = like(lf, data + 1, w)
    assert isinstance(out, LightField) and out.meta == {"a": 1} and out.meta is not lf.meta
    assert out.data[0, 0, 0, 0, 0] == 1 and out.weight is w
    assert like(None, data, w) is data


def test_a_mapped_weight_is_checked_without_being_copied(tmp_path):
    mm = np.lib.format.open_memmap(tmp_path / "w.npy", mode="w+", dtype=np.float32, shape=(2, 2, 3, 3))
    mm[:] = 0.25
    lf = LightField(np.zeros((2, 2, 3, 3, 1), np.float32), mm)
    assert lf.weight is mm
    mm[1, 1, 2, 2] = 1.5
    with pytest.raises(ParameterError, match=r"weight values must be in \[0, 1\], got range \[0.25, 1.5\]"):
        LightField(np.zeros((2, 2, 3, 3, 1), np.float32), mm)
