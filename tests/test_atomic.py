"""gpulf._atomic: an interrupted write leaves the old file and no partial file."""

from __future__ import annotations

import errno
import os
import stat
import subprocess
import sys

import numpy as np
import pytest

from gpulf import _atomic
from gpulf._atomic import atomic_path, check_outputs
from gpulf.errors import InputFileNotFoundError, OutputError, ParameterError


def test_success_renames_with_normal_permissions(tmp_path):
    target = tmp_path / "out.bin"
    with atomic_path(target) as tmp:
        assert os.path.dirname(tmp) == str(tmp_path)
        with open(tmp, "wb") as f:
            f.write(b"new")
    assert target.read_bytes() == b"new"
    mode = stat.S_IMODE(target.stat().st_mode)
    assert mode & 0o044  # readable by others, as open() would make it (mkstemp makes 0600)
    assert [p.name for p in tmp_path.iterdir()] == ["out.bin"]


def test_failure_keeps_old_file(tmp_path):
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            with open(tmp, "wb") as f:
                f.write(b"half")
            raise RuntimeError("killed mid-write")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.bin"]


def test_missing_folder(tmp_path):
    with pytest.raises(InputFileNotFoundError, match="folder"):
        with atomic_path(tmp_path / "nope" / "x"):
            pass


def test_the_target_becomes_the_temporary_file_itself(tmp_path):
    """Atomicity, not only the outcome: the target's directory entry is switched to the
    temporary file in one rename (the inode written is the inode named), and a reader that
    opened the old file keeps reading the old bytes (a copy over the target would change them)."""
    target = tmp_path / "out.bin"
    target.write_bytes(b"old contents")
    old_inode = target.stat().st_ino
    with open(target, "rb") as reader:
        with atomic_path(target) as tmp:
            with open(tmp, "wb") as f:
                f.write(b"new contents")
            written = os.stat(tmp).st_ino
            assert target.read_bytes() == b"old contents"  # nothing visible before the rename
        assert target.stat().st_ino == written != old_inode
        assert reader.read() == b"old contents"
    assert target.read_bytes() == b"new contents"


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_leftovers_of_dead_processes_are_removed_by_the_next_write(tmp_path):
    target = tmp_path / "out.npz"
    owner = _atomic._owner()
    dead = tmp_path / f".out.npz.{owner}-{_dead_pid()}.k2j4h_x9.part.npz"
    alive = tmp_path / f".out.npz.{owner}-{os.getppid()}.a1b2c3d4.part.npz"  # pytest's parent runs
    foreign = tmp_path / f".out.npz.{'0' * 8 if owner != '0' * 8 else '1' * 8}-{_dead_pid()}.zzzz.part.npz"
    legacy = tmp_path / ".out.npz.abcdefgh.part.npz"  # before owner tags: whose it is cannot be told
    other_target = tmp_path / f".other.npz.{owner}-{_dead_pid()}.q.part.npz"
    for p in (dead, alive, foreign, legacy, other_target):
        p.write_bytes(b"partial")
    assert _atomic.stale_temporaries(target) == [dead]
    with atomic_path(target, suffix=".npz") as tmp:
        assert os.path.basename(tmp).startswith(f".out.npz.{owner}-{os.getpid()}.")
        with open(tmp, "wb") as f:
            f.write(b"new")
    left = sorted(p.name for p in tmp_path.iterdir())
    assert left == sorted(["out.npz", alive.name, foreign.name, legacy.name, other_target.name])


def test_os_failures_name_the_target_and_keep_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")
    with pytest.raises(OutputError, match=r"cannot write .*out\.bin: No space left on device") as info:
        with atomic_path(target) as tmp:
            with open(tmp, "wb") as f:
                f.write(b"half")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    assert info.value.errno == errno.ENOSPC and isinstance(info.value, OSError) and info.value.exit_code == 1
    assert target.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["out.bin"]
    # an OSError of the work itself (not of storing the file) passes unchanged
    with pytest.raises(FileNotFoundError):
        with atomic_path(target):
            open(tmp_path / "no-such-input")


def test_memmap_is_allocated_before_it_is_handed_out(tmp_path, monkeypatch):
    """The whole file is reserved first (a full disk fails there, not as SIGBUS later)."""
    calls = []
    real = os.posix_fallocate
    monkeypatch.setattr(os, "posix_fallocate", lambda fd, off, n: calls.append((off, n)) or real(fd, off, n))
    with _atomic.atomic_memmap(tmp_path / "a.npy", (3, 5, 7), np.float32) as mm:
        assert calls and calls[0][0] == 0 and calls[0][1] >= 3 * 5 * 7 * 4
        assert os.stat(next(tmp_path.glob(".a.npy.*.part.npy"))).st_blocks * 512 >= 3 * 5 * 7 * 4
        mm[...] = 1.5
    assert np.load(tmp_path / "a.npy").sum() == 1.5 * 105

    def full(fd, off, n):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "posix_fallocate", full)
    with pytest.raises(OutputError, match="No space left"):
        with _atomic.atomic_memmap(tmp_path / "b.npy", (3, 5, 7), np.float32):
            raise AssertionError("the map must not be handed out")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npy"]


def test_check_outputs(tmp_path):
    views = tmp_path / "views"
    views.mkdir()
    (views / "v_0_0.png").write_bytes(b"x")
    lf = tmp_path / "lf.npz"
    lf.write_bytes(b"x")
    check_outputs([tmp_path / "out.npz", views / "sub.npz"], inputs=[lf])
    with pytest.raises(ParameterError, match="is the input"):
        check_outputs([tmp_path / "." / "lf.npz"], inputs=[lf])
    os.link(lf, tmp_path / "hard.npz")
    with pytest.raises(ParameterError, match="same file under another name"):
        check_outputs([tmp_path / "hard.npz"], inputs=[lf])
    with pytest.raises(ParameterError, match="input folder"):
        check_outputs([views / "v_0_0.png"], inputs=[views])
    with pytest.raises(ParameterError, match="input folder"):
        check_outputs([views / "new.png"], inputs=[views])
    with pytest.raises(ParameterError, match="named twice"):
        check_outputs([tmp_path / "a.npz", tmp_path / "x" / ".." / "a.npz"])
    with pytest.raises(ParameterError, match="is a folder"):
        check_outputs([views])
    with pytest.raises(InputFileNotFoundError, match="folder does not exist"):
        check_outputs([tmp_path / "nope" / "a.npz"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hard.npz", "lf.npz", "views"]
