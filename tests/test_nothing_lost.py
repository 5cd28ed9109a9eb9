"""Nothing lost: a command killed or failing while it writes leaves any existing output
byte for byte, and no partial file under the output's name.

Every writer goes through :func:`gpulf._atomic.atomic_path` (a temporary ``.NAME.*.part``
file beside the target, renamed onto it when complete). The CLI turns SIGTERM and SIGHUP
into an exception, as Ctrl-C is, so the temporary file is removed too; only SIGKILL (which
no process can catch) may leave a ``.part`` file, never a damaged output, and the next
write to the same target removes it.

The kill lands while the output is being written: the test waits for the temporary file to
appear, then signals after a few different delays.

Fault injection, every command and output format, as a user meets them:

- a full disk: a real, tiny tmpfs mounted in a private mount namespace
  (``unshare --user --map-root-user --mount``, or ``unshare --mount`` as root), filled up;
  the memory-mapped ``.npy`` output used to die there of SIGBUS;
- a read-only folder: the same tmpfs remounted read-only (which stops root too);
- the file-size limit (``RLIMIT_FSIZE``, ``ulimit -f``): needs no privilege at all.

Each must give exit status 1, one plain line naming the output and the system's reason, the
old output byte for byte and no temporary file. Where no mount namespace can be made the
tmpfs tests skip, or with ``GPULF_REQUIRE_FAULT_INJECTION`` set (CI) fail.
"""

from __future__ import annotations

import contextlib

import functools
import json
import os
import resource
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from gpulf import io
from gpulf._atomic import atomic_path
from gpulf.cli import main

OLD = b"the previous output, which must survive\n"


@pytest.fixture(scope="module")
def big_input(tmp_path_factory):
    path = tmp_path_factory.mktemp("in") / "in.npz"
    io.write(path, np.random.default_rng(0).random((9, 9, 128, 128, 1)).astype(np.float32))
    return path


def _parts(folder: Path, name: str) -> list[Path]:
    return sorted(folder.glob(f".{name}.*.part*"))


def _run_and_signal(argv, folder: Path, name: str, sig, delay: float, timeout: float = 60.0):
    """Start ``python -m gpulf argv``, wait until its temporary output exists, wait ``delay``
    more and send ``sig``. Returns (exit status, stderr, whether the signal was sent mid-write)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    p = subprocess.Popen([sys.executable, "-m", "gpulf", "-q", *argv], cwd=folder, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    start = time.monotonic()
    sent = False
    while p.poll() is None and time.monotonic() - start < timeout:
        if _parts(folder, name):
            time.sleep(delay)
            if p.poll() is None:
                p.send_signal(sig)
                sent = True
            break
        time.sleep(0.002)
    _, err = p.communicate(timeout=timeout)
    return p.returncode, err.decode(), sent


ARGV = {
    # hybrid streams into an .npy memmap for the whole run (zero angular padding: the other
    # boundary treatments filter an extended copy on disk and write the output at the end)
    "out.npy": lambda inp: ["filter", str(inp), "out.npy", "--hyperfan", "0", "1", "--method", "hybrid",
                            "--memory-limit", "60MB", "--boundary", "zero"],
    # the frequency method writes an .npz at the end
    "out.npz": lambda inp: ["filter", str(inp), "out.npz", "--hyperfan", "0", "1", "--method", "frequency"],
    # simulate renders, then writes the .npz
    "sim.npz": lambda inp: ["simulate", "demo", "sim.npz"],
}
CASES = [("out.npy", signal.SIGTERM), ("out.npy", signal.SIGINT), ("out.npy", signal.SIGKILL),
         ("out.npz", signal.SIGTERM), ("out.npz", signal.SIGKILL), ("sim.npz", signal.SIGTERM)]


def _complete(target: Path) -> bool:
    if target.suffix == ".npz":
        return io.read(target).shape[:2] == (9, 9)
    return np.load(target, mmap_mode="r").shape == (9, 9, 128, 128, 1)


@pytest.mark.parametrize("name, sig", CASES, ids=[f"{n}-{s.name}" for n, s in CASES])
def test_killed_while_writing_keeps_the_old_output(tmp_path, big_input, name, sig):
    """The output afterwards is either the old file, byte for byte (the signal landed before
    the rename), or the complete new one (after it); never anything else."""
    target = tmp_path / name
    runs = []
    # a short write (the .npz) may end before a loaded machine delivers the signal: try again
    for delay in (0.0, 0.0, 0.0, 0.0, 0.005, 0.01, 0.05, 0.2):
        target.write_bytes(OLD)
        rc, err, sent = _run_and_signal(ARGV[name](big_input), tmp_path, name, sig, delay)
        left = _parts(tmp_path, name)
        old = target.read_bytes() == OLD
        runs.append((delay, sent, rc, old))
        if old:
            assert sent and rc != 0, f"the command ended with {rc} without writing its output: {err}"
            if sig == signal.SIGKILL:
                assert rc == -signal.SIGKILL
                # SIGKILL cannot be caught: the temporary file may stay, never the target; the
                # next write to the target removes it (its process is gone)
                if left:
                    subprocess.run([sys.executable, "-m", "gpulf", "-q", *ARGV[name](big_input)], cwd=tmp_path,
                                   check=True, capture_output=True)
                    assert _parts(tmp_path, name) == [] and _complete(target)
            else:
                assert rc == 128 + sig, (rc, err)
                assert "Traceback" not in err and err.strip().splitlines() == [err.strip()], err
                assert "interrupted" in err
                assert left == [], f"a temporary file was left behind: {left}"
            break  # the signal landed mid-write
        assert _complete(target), "the output is neither the old file nor a complete new one"
        assert left == []
    assert any(old for *_, old in runs), f"no signal landed while the output was being written: {runs}"


def test_an_error_while_writing_keeps_the_old_output(tmp_path, monkeypatch, capsys):
    """In-process: the writer fails half-way (a full disk, say): exit status 1, one line,
    the old file intact, no temporary left."""
    src = tmp_path / "in.npz"
    io.write(src, np.random.default_rng(1).random((3, 3, 8, 8, 1)).astype(np.float32))
    out = tmp_path / "out.npz"
    out.write_bytes(OLD)

    def full_disk(f, **arrays):
        f.write(b"PK\x03\x04 half an archive")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np, "savez", full_disk)
    rc = main(["filter", str(src), str(out), "--plane", "0", "--method", "frequency"])
    err = capsys.readouterr().err
    assert rc == 1 and len(err.strip().splitlines()) == 1 and "No space left" in err
    assert out.read_bytes() == OLD
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.npz", "out.npz"]


def test_sigterm_in_process_cleans_up_and_restores_the_handler(tmp_path, capsys):
    """main() turns SIGTERM into an exception only while a command runs, and puts the
    previous handler back."""
    before = signal.getsignal(signal.SIGTERM)
    target = tmp_path / "x.bin"
    target.write_bytes(OLD)
    from gpulf.cli import _termination_as_exception

    with pytest.raises(KeyboardInterrupt):
        with _termination_as_exception():
            with atomic_path(target) as tmp:
                Path(tmp).write_bytes(b"partial")
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(1)  # the handler raises before this returns
    assert signal.getsignal(signal.SIGTERM) is before
    assert target.read_bytes() == OLD and [p.name for p in tmp_path.iterdir()] == ["x.bin"]


# =========================================================================================
# fault injection: full disk, read-only folder, file-size limit
# =========================================================================================
REQUIRE_FAULTS = os.environ.get("GPULF_REQUIRE_FAULT_INJECTION", "") not in ("", "0")
#: env of the commands under test: the NumPy kernels, so that no OpenCL compiler writes its
#: cache (PoCL's LLVM aborts on a write past the file-size limit) and no GPU is probed
ENV = {**os.environ, "GPULF_BACKEND": "numpy", "PYTHONUNBUFFERED": "1"}

DRIVER = textwrap.dedent("""
    # runs inside a private mount namespace: mount a tmpfs, fill it, run one gpulf command
    import json, os, subprocess, sys
    spec = json.load(open(sys.argv[1]))
    fs = spec["fs"]
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=" + spec["size"], "tmpfs", fs], check=True)
    for name, hexdata in spec["old"].items():
        with open(os.path.join(fs, name), "wb") as f:
            f.write(bytes.fromhex(hexdata))
    if spec["free"] is not None:
        fd = os.open(os.path.join(fs, "filler"), os.O_WRONLY | os.O_CREAT)
        try:
            while True:
                os.write(fd, bytes(1 << 16))
        except OSError:
            pass
        os.ftruncate(fd, max(0, os.fstat(fd).st_size - spec["free"]))
        os.close(fd)
    if spec["readonly"]:
        subprocess.run(["mount", "-o", "remount,ro", fs], check=True)
    p = subprocess.run([sys.executable, "-m", "gpulf", *spec["argv"]], capture_output=True, text=True,
                       cwd=spec["cwd"], env=spec["env"])
    kept = {n: open(os.path.join(fs, n), "rb").read().hex() == h for n, h in spec["old"].items()}
    listing = sorted(os.path.relpath(os.path.join(d, f), fs) for d, _, fl in os.walk(fs) for f in fl)
    json.dump({"rc": p.returncode, "stderr": p.stderr, "listing": listing, "kept": kept}, open(spec["result"], "w"))
""")


@functools.lru_cache(maxsize=None)
def _namespace() -> tuple[str, ...] | None:
    """The command prefix that gives a private mount namespace where tmpfs can be mounted."""
    probe = "d=$(mktemp -d) && mount -t tmpfs -o size=64k tmpfs \"$d\" && umount \"$d\"; rc=$?; rmdir \"$d\"; exit $rc"
    for prefix in (("unshare", "--user", "--map-root-user", "--mount"), ("unshare", "--mount")):
        try:
            if subprocess.run([*prefix, "sh", "-c", probe], capture_output=True, timeout=30).returncode == 0:
                return prefix
        except (OSError, subprocess.SubprocessError):
            continue
    return None


def _on_tiny_fs(tmp_path: Path, argv: list[str], *, free: int | None, readonly: bool = False,
                old: dict[str, bytes] | None = None, size: str = "4m") -> dict:
    """Run ``gpulf argv`` with ``{fs}`` a fresh tmpfs of ``size``, filled to ``free`` bytes."""
    prefix = _namespace()
    if prefix is None:
        reason = "no private mount namespace here (unshare, user namespaces or root needed) for a tiny tmpfs"
        if REQUIRE_FAULTS:
            pytest.fail(f"GPULF_REQUIRE_FAULT_INJECTION is set, but {reason}", pytrace=False)
        pytest.skip(reason)
    fs = tmp_path / "fs"
    fs.mkdir()
    spec = {"fs": str(fs), "size": size, "free": free, "readonly": readonly, "cwd": str(tmp_path),
            "old": {k: v.hex() for k, v in (old or {}).items()}, "argv": [a.format(fs=fs) for a in argv],
            "result": str(tmp_path / "result.json"), "env": ENV}
    (tmp_path / "spec.json").write_text(json.dumps(spec))
    (tmp_path / "driver.py").write_text(DRIVER)
    subprocess.run([*prefix, sys.executable, str(tmp_path / "driver.py"), str(tmp_path / "spec.json")],
                   check=True, timeout=300)
    return json.loads((tmp_path / "result.json").read_text())


@pytest.fixture(scope="module")
def small_input(tmp_path_factory):
    """9x9x64x64x1 float32 (1.3 MB): every filtered output of it is larger than 64 KiB."""
    path = tmp_path_factory.mktemp("small") / "in.npz"
    io.write(path, np.random.default_rng(2).random((9, 9, 64, 64, 1)).astype(np.float32))
    return path


#: case -> (argv with {inp} and {fs}, the output it writes (relative to {fs}), the space left
#: on the full disk: 64 KiB for the outputs larger than that (the .npy header fits, its
#: samples do not: that was SIGBUS), none for the small ones)
KIB64 = 64 * 1024
WRITERS = {
    "filter-npz": (["filter", "{inp}", "{fs}/out.npz", "--plane", "0", "--method", "frequency"], "out.npz", KIB64),
    # the streamed .npy itself (zero angular padding: the other treatments write an extended copy
    # to $TMPDIR first, which the file size limit would stop before the output)
    "filter-npy-hybrid": (["filter", "{inp}", "{fs}/out.npy", "--plane", "0", "--method", "hybrid",
                           "--memory-limit", "60MB", "--boundary", "zero"], "out.npy", KIB64),
    "filter-npy-auto": (["filter", "{inp}", "{fs}/out.npy", "--plane", "0", "--boundary", "zero"], "out.npy", KIB64),
    "filter-png": (["filter", "{inp}", "{fs}/out.png", "--plane", "0", "--method", "frequency"], "out.png", 0),
    "filter-tif": (["filter", "{inp}", "{fs}/out.tif", "--plane", "0", "--method", "frequency"], "out.tif", 0),
    "render-png": (["render", "{inp}", "{fs}/out.png", "--plane", "0", "--backend", "numpy"], "out.png", 0),
    "render-taps": (["render", "{inp}", "out.png", "--plane", "0", "--backend", "numpy", "--taps", "{fs}/taps.npz"],
                    "taps.npz", 0),
    "render-unfiltered": (["render", "{inp}", "{fs}/out.tif", "--no-filter"], "out.tif", 0),
    "simulate": (["simulate", "demo", "{fs}/out.npz"], "out.npz", KIB64),
}


def _argv(case: str, inp: Path) -> list[str]:
    return [a.replace("{inp}", str(inp)) for a in WRITERS[case][0]]


def _one_plain_line(res: dict, reason: str) -> str:
    err = res["stderr"].strip()
    assert res["rc"] == 1, res
    assert len(err.splitlines()) == 1 and reason in err, err
    assert "internal error" not in err and "Traceback" not in err, err
    return err


@pytest.mark.parametrize("case", list(WRITERS))
def test_full_disk_every_writer_fails_cleanly(tmp_path, small_input, case):
    """The disk fills up while the output is written: one line, the old output intact, nothing
    else left on the disk."""
    argv, target, free = _argv(case, small_input), *WRITERS[case][1:]
    old = {} if case == "render-taps" else {target: OLD}  # an existing --taps file is read, not written
    res = _on_tiny_fs(tmp_path, argv, free=free, old=old)
    err = _one_plain_line(res, "No space left on device")
    assert "cannot write" in err and target in err, err
    assert res["kept"] == {n: True for n in old} and res["listing"] == sorted([*old, "filler"]), res


def test_full_disk_batch_and_demo(tmp_path, small_input):
    """The commands that write several files: nothing partial, exit status 1, no traceback."""
    res = _on_tiny_fs(tmp_path, ["batch", str(small_input), "--out", "{fs}/b", "--plane", "0",
                                 "--method", "frequency", "--workers", "1", "--png"], free=0)
    assert res["rc"] == 1 and "Traceback" not in res["stderr"] and "No space left" in res["stderr"], res
    assert [n for n in res["listing"] if ".part" in n] == [], res
    assert all(n == "filler" or n == "b/manifest.jsonl" for n in res["listing"]), res


@pytest.mark.parametrize("case", ["filter-npz", "filter-npy-hybrid", "render-png", "simulate"])
def test_read_only_folder_is_refused_before_any_work(tmp_path, small_input, case):
    argv, target = _argv(case, small_input), WRITERS[case][1]
    res = _on_tiny_fs(tmp_path, argv, free=None, readonly=True, old={target: OLD})
    err = _one_plain_line(res, "Read-only file system")
    assert target in err and res["kept"] == {target: True} and res["listing"] == [target], res


def test_read_only_batch_folder(tmp_path, small_input):
    res = _on_tiny_fs(tmp_path, ["batch", str(small_input), "--out", "{fs}", "--plane", "0"], free=None,
                      readonly=True)
    _one_plain_line(res, "Read-only file system")
    assert res["listing"] == [], res


def _limit_file_size(nbytes: int):
    def set_limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))

    return set_limit


@pytest.mark.parametrize("case", [c for c, (_, _, free) in WRITERS.items() if free])
def test_file_size_limit_every_writer_fails_cleanly(tmp_path, small_input, case):
    """``ulimit -f 64`` against the outputs larger than 64 KiB: the write fails with EFBIG
    (Python ignores SIGXFSZ); no privilege needed."""
    argv, target = _argv(case, small_input), WRITERS[case][1]
    fs = tmp_path / "fs"
    fs.mkdir()
    (fs / target).write_bytes(OLD)
    p = subprocess.run([sys.executable, "-m", "gpulf", *[a.format(fs=fs) for a in argv]], capture_output=True,
                       text=True, cwd=tmp_path, env=ENV, preexec_fn=_limit_file_size(64 * 1024), timeout=300)
    err = _one_plain_line({"rc": p.returncode, "stderr": p.stderr}, "File too large")
    assert "cannot write" in err and target in err, err
    assert (fs / target).read_bytes() == OLD and sorted(q.name for q in fs.iterdir()) == [target]


def test_npy_output_without_its_weight_is_not_left(tmp_path, monkeypatch, capsys):
    """The samples of an .npy output are written, its weight file is not (a full disk): a
    reader would pair the new samples with an older weight file or none, so neither stays.
    Written after filtering (backscatter compensation holds the result in memory)."""
    src = tmp_path / "in.npz"
    io.write(src, np.random.default_rng(1).random((3, 3, 8, 8, 1)).astype(np.float32))
    out = tmp_path / "out.npy"
    out.write_bytes(OLD)
    io.weight_path(out).write_bytes(OLD)  # the earlier result's weight
    real = io.atomic_npy

    def weight_fails(path, shape, dtype=np.float32):
        if str(path).endswith(".weight.npy"):
            raise OSError(28, "No space left on device")
        return real(path, shape, dtype)

    monkeypatch.setattr(io, "atomic_npy", weight_fails)
    rc = main(["filter", str(src), str(out), "--plane", "0", "--method", "frequency", "--backscatter", "after"])
    err = capsys.readouterr().err
    assert rc == 1 and "No space left" in err and len(err.strip().splitlines()) == 1, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["in.npz"]


@pytest.mark.parametrize("fails", ["weight", "samples' rename"])
def test_streamed_npy_output_and_its_weight_stay_a_pair(tmp_path, monkeypatch, capsys, fails):
    """An .npy output and its weight stream into temporaries renamed at the end: a full disk
    for the weight leaves the earlier pair as it was; a rename failing after the other was
    made leaves neither."""
    from gpulf import _arrays

    src = tmp_path / "in.npz"
    io.write(src, np.random.default_rng(1).random((3, 3, 8, 8, 1)).astype(np.float32))
    out = tmp_path / "out.npy"
    out.write_bytes(OLD)
    io.weight_path(out).write_bytes(OLD)
    real = _arrays.atomic_memmap

    @contextlib.contextmanager
    def failing(path, shape, dtype):
        weight = str(path).endswith(".weight.npy")
        if fails == "weight" and weight:
            raise OSError(28, "No space left on device")
        with real(path, shape, dtype) as mm:
            yield mm
            if fails != "weight" and not weight:  # after the weight's rename
                raise OSError(28, "No space left on device")

    monkeypatch.setattr(_arrays, "atomic_memmap", failing)
    rc = main(["filter", str(src), str(out), "--plane", "0", "--method", "frequency"])
    err = capsys.readouterr().err
    assert rc == 1 and "No space left" in err and len(err.strip().splitlines()) == 1, err
    left = sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith("."))
    if fails == "weight":
        assert left == ["in.npz", "out.npy", "out.weight.npy"]
        assert out.read_bytes() == OLD and io.weight_path(out).read_bytes() == OLD
    else:
        assert left == ["in.npz"]