"""Spatial gathers from a memory-mapped light field (gpulf.stream): the same output as the
in-memory path, read in bounded chunks."""

from __future__ import annotations

import os

import numpy as np
import pytest

import gpulf
from gpulf import backends, design, fir, stream
from gpulf.backends import base

NAMES = sorted({b for b, _ in backends.available()}, key=["opencl", "warp", "numpy"].index)
TAPS = fir.design(lambda sh: design.hyperfan(sh, 0, 1, 0.1), pad=(9, 9, 64, 64), views=(5, 5)).keep(fraction=0.05)


@pytest.fixture()
def mapped(tmp_path):
    rng = np.random.default_rng(1)
    lf = rng.random((5, 5, 200, 33, 3), dtype=np.float32)
    lf[1, 2, 5, 5, 0] = np.nan
    w = rng.uniform(0.5, 1, lf.shape[:4]).astype(np.float32)
    np.save(tmp_path / "lf.npy", lf)
    np.save(tmp_path / "w.npy", w)
    return lf, w, np.load(tmp_path / "lf.npy", mmap_mode="r"), np.load(tmp_path / "w.npy", mmap_mode="r")


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("weighted", [False, True])
def test_streamed_equals_in_memory(mapped, name, weighted, monkeypatch):
    lf, w, m, mw = mapped
    reads = []
    prepare = stream.reference.prepare

    def spy(x, wx, dtype=None):
        reads.append(x.nbytes)
        return prepare(x, wx, dtype=dtype)

    monkeypatch.setattr(stream, "CHUNK_BYTES", 24 * 33 * 3 * 4)  # bands of 16 rows
    monkeypatch.setattr(stream.reference, "prepare", spy)
    be = backends.get(name)
    a, wa = gpulf.render_slice(m, TAPS, (2, 1), mw if weighted else None, backend=be, clamp=False, return_weight=True)
    monkeypatch.setattr(stream.reference, "prepare", prepare)
    b, wb = gpulf.render_slice(lf, TAPS, (2, 1), w if weighted else None, backend=be, clamp=False, return_weight=True)
    tol = 4 * base.kernel_c(be) * 2**-24 if name != "numpy" else 1e-12
    assert np.abs(a - b).max() <= tol and np.abs(wa - wb).max() <= tol
    # only bands of rows were read: at most a band plus the taps' row reach
    reach = int(np.ptp(TAPS.offsets[:, 2])) + 16
    assert reads and max(reads) <= reach * 33 * 3 * 4 < lf[0, 0].nbytes


def test_full_output_streams_too(tmp_path, monkeypatch):
    lf = np.random.default_rng(2).random((3, 3, 40, 9, 1), dtype=np.float32)
    np.save(tmp_path / "small.npy", lf)
    taps = TAPS.keep(count=300)
    monkeypatch.setattr(stream, "CHUNK_BYTES", 20 * 9 * 4)
    a = gpulf.convolve(np.load(tmp_path / "small.npy", mmap_mode="r"), taps, backend="numpy", clamp=False)
    b = gpulf.convolve(lf, taps, backend="numpy", clamp=False)
    np.testing.assert_allclose(a, b, atol=1e-12, rtol=0)


def _rss_file() -> int:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) * 1024 for line in f if line.startswith("RssFile:"))


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="needs Linux /proc/self/status (RssFile)")
def test_rows_read_leave_the_resident_set(tmp_path):
    """Pages of a map count in the resident set once read: the streamed view drops each
    band's pages, so a view of a 50 MB map stays far below the map's size."""
    shape = (5, 5, 512, 512, 2)
    mm = np.lib.format.open_memmap(tmp_path / "big.npy", mode="w+", dtype=np.float32, shape=shape)
    for t in range(5):
        mm[t] = 0.5
    mm.flush()
    del mm
    m = np.load(tmp_path / "big.npy", mmap_mode="r")
    before = _rss_file()
    out = gpulf.render_slice(m, TAPS, (2, 2), backend="numpy")
    grown = _rss_file() - before
    assert np.allclose(out, 0.5, atol=1e-6)
    assert grown < 0.25 * m.nbytes, f"the resident set grew by {grown / 2**20:.1f} MiB of {m.nbytes / 2**20:.0f}"


def test_fft_method_reads_a_map_whole(mapped):
    lf, _, m, _ = mapped
    pb = design.passband("hyperfan", slope1=0, slope2=1, bw=0.1)
    np.testing.assert_allclose(gpulf.render_slice(m, pb, (0, 4), method="fft"),
                               gpulf.render_slice(lf, pb, (0, 4), method="fft"), atol=1e-6)


def test_is_mapped_sees_views_of_maps(mapped):
    _, _, m, _ = mapped
    assert stream.is_mapped(m) and stream.is_mapped(m[1:3]) and not stream.is_mapped(np.zeros(3))
