"""Atomic file output: write to a temporary file beside the target, then rename.

An exception, a signal or a kill during the write leaves any existing file at the target
untouched and no half-written file under the target's name: the target's name only ever
points at the old file or at the complete new one, because :func:`os.replace` swaps the
directory entry in one step.

Temporary files
    are named ``.NAME.OWNER-PID.RANDOM.partSUFFIX`` beside the target ``NAME``, where
    ``PID`` is the writing process and ``OWNER`` is a tag of this machine and PID namespace
    (hostname and ``/proc/self/ns/pid``). An exception or a caught signal removes the
    temporary file; only a process killed outright (SIGKILL, a crash, power loss) leaves one
    behind. The next write to the same target removes such leftovers: those whose ``OWNER``
    is this machine's and whose process no longer exists. A temporary of a process that
    still runs, or of another machine sharing the folder (whose processes cannot be seen
    from here), is never touched.

Failures of the operating system
    (a full disk or quota, the file-size limit, a read-only or unwritable folder) raise
    :class:`~gpulf.errors.OutputError` naming the target. :func:`check_outputs` finds the
    ones it can before any work starts.

Memory-mapped outputs
    (:func:`atomic_memmap`) are allocated on disk in full (``posix_fallocate``) before the
    map is handed out: a disk too small fails there, cleanly, instead of killing the process
    with a bus error (SIGBUS) at the first page that cannot be stored.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import re
import socket
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from .errors import GpulfError, InputFileNotFoundError, OutputError, ParameterError

__all__ = ["atomic_path", "atomic_memmap", "check_outputs", "stale_temporaries"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_MODE = 0o666 & ~_umask()  # what open() would give a new file; mkstemp makes it 0600
#: errno values by which writing the temporary file says the output cannot be stored (other
#: errors inside the ``with`` block may come from the work itself and pass unchanged)
_CANNOT_STORE = frozenset(getattr(errno, n) for n in ("ENOSPC", "EDQUOT", "EFBIG", "EROFS") if hasattr(errno, n))


def _owner() -> str:
    """8 hex digits naming this machine and PID namespace (processes visible to each other)."""
    try:
        ns = os.readlink("/proc/self/ns/pid")
    except OSError:
        ns = ""
    return hashlib.sha256(f"{socket.gethostname()}\0{ns}".encode()).hexdigest()[:8]


def _prefix(target: Path) -> str:
    return f".{target.name}.{_owner()}-{os.getpid()}."


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True  # ours: another writer of this process may be using it
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True  # exists (another user's process), or cannot tell: keep it
    return True


def stale_temporaries(path: str | os.PathLike) -> list[Path]:
    """The temporary files of writes to ``path`` whose writing process is gone (see the module
    docstring: this machine's only)."""
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    pattern = re.compile(rf"\.{re.escape(target.name)}\.([0-9a-f]{{8}})-(\d+)\.[A-Za-z0-9_]+\.part[^/]*")
    owner, start = _owner(), f".{target.name}."
    stale = []
    try:
        names = [n for n in os.listdir(folder) if n.startswith(start)]
    except OSError:
        return []
    for name in names:
        m = pattern.fullmatch(name)
        if m is None or m.group(1) != owner or _alive(int(m.group(2))):
            continue
        p = folder / name
        with contextlib.suppress(OSError):
            if os.path.isfile(p) and not os.path.islink(p):
                stale.append(p)
    return stale


def _remove_stale(target: Path) -> None:
    for p in stale_temporaries(target):
        with contextlib.suppress(OSError):  # another writer may have removed it first
            os.unlink(p)


def _cannot_write(target: Path, exc: OSError) -> OutputError:
    err = OutputError(f"cannot write {target}: {exc.strerror or exc}")
    err.errno = exc.errno
    return err


def _folder(target: Path) -> Path:
    folder = target.parent if str(target.parent) else Path(".")
    if not folder.is_dir():
        raise InputFileNotFoundError(f"output folder does not exist: {folder}")
    return folder


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, suffix: str = "") -> Iterator[str]:
    """Yield a temporary path in the target's directory; rename it onto ``path`` on success.

    Parameters
    ----------
    path : path-like
        Final destination. Its directory must exist.
    suffix : str
        Suffix of the temporary file (some writers choose the format by it, e.g. ``.npz``).

    Raises
    ------
    InputFileNotFoundError
        The target's folder does not exist.
    OutputError
        The temporary file cannot be created, filled (full disk, file-size limit ...) or
        renamed; the temporary file is removed and an existing target is left as it was.
    """
    target = Path(path)
    folder = _folder(target)
    _remove_stale(target)
    try:
        fd, tmp = tempfile.mkstemp(prefix=_prefix(target), suffix=f".part{suffix}", dir=folder)
    except OSError as exc:
        raise _cannot_write(target, exc) from exc
    os.close(fd)
    try:
        try:
            yield tmp
        except OSError as exc:
            if isinstance(exc, GpulfError) or exc.errno not in _CANNOT_STORE:
                raise
            raise _cannot_write(target, exc) from exc
        try:
            os.chmod(tmp, _MODE)
            os.replace(tmp, target)
        except OSError as exc:
            raise _cannot_write(target, exc) from exc
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _preallocate(path: str, nbytes: int) -> None:
    """Reserve ``nbytes`` of disk for ``path`` now, so that writing through a memory map cannot
    run out of space later (that would be SIGBUS). File systems without the call keep the
    file sparse, as before."""
    if not hasattr(os, "posix_fallocate"):
        return
    fd = os.open(path, os.O_RDWR)
    try:
        os.posix_fallocate(fd, 0, nbytes)
    except OSError as exc:
        if exc.errno not in (errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL):
            raise
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_memmap(path: str | os.PathLike, shape: tuple[int, ...], dtype) -> Iterator[np.memmap]:
    """An ``.npy`` file as a writable memory map that appears at ``path`` only on success.

    The file is created under a temporary name (:func:`atomic_path`), allocated on disk in
    full, mapped and yielded; when the block ends without an exception it is flushed and
    renamed onto ``path`` (the map stays valid: it maps the renamed file).

    Raises
    ------
    OutputError
        The disk, quota or file-size limit cannot hold the file: raised before the map is
        yielded, nothing left behind.
    """
    with atomic_path(path, suffix=".npy") as tmp:
        mm = np.lib.format.open_memmap(tmp, mode="w+", dtype=dtype, shape=tuple(shape))
        _preallocate(tmp, os.path.getsize(tmp))  # before any page of the map is written
        yield mm
        mm.flush()


def _resolved(path: str | os.PathLike) -> Path:
    return Path(os.path.abspath(path)).resolve()


def _clash(out: Path, inp: Path) -> str | None:
    """Why writing ``out`` would change the input ``inp``, or None."""
    ro, ri = _resolved(out), _resolved(inp)
    if ri.is_dir():
        if ro.parent == ri:
            return f"lies in the input folder {inp}, whose files it would replace or add to"
        return None
    if ro == ri:
        return f"is the input {inp}"
    with contextlib.suppress(OSError):
        if ro.exists() and os.path.samefile(ro, ri):
            return f"is the input {inp} (the same file under another name)"
    return None


def check_outputs(outputs: Iterable[str | os.PathLike], inputs: Iterable[str | os.PathLike] = ()) -> None:
    """Refuse, before any work, outputs that could not be written or would destroy an input.

    Each output's folder must exist and take a new file, the output must not be an existing
    folder, no two outputs may be the same file, and no output may be one of ``inputs`` or
    lie directly in an input folder.

    Raises
    ------
    InputFileNotFoundError
        An output folder does not exist.
    ParameterError
        An output is a folder, is named twice, or would overwrite an input.
    OutputError
        An output folder does not take new files (read-only, no permission, full).
    """
    inputs = [Path(p) for p in inputs]
    seen: dict[Path, Path] = {}
    probed: set[Path] = set()
    for out in map(Path, outputs):
        key = _resolved(out)
        if key in seen:
            raise ParameterError(f"output {out} is named twice (also as {seen[key]})")
        seen[key] = out
        for inp in inputs:
            why = _clash(out, inp)
            if why:
                raise ParameterError(f"output {out} {why}: write the output elsewhere")
        if out.is_dir():
            raise ParameterError(f"output {out} is a folder: name a file in it")
        folder = _folder(out)
        if folder.resolve() in probed:
            continue
        probed.add(folder.resolve())
        try:
            fd, probe = tempfile.mkstemp(prefix=_prefix(out), suffix=".part", dir=folder)
        except OSError as exc:
            raise _cannot_write(out, exc) from exc
        os.close(fd)
        os.unlink(probe)
