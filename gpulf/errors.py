"""The gpulf error family.

Every error gpulf raises on purpose is a :class:`GpulfError`, and also a subclass of the
built-in exception a caller would expect (``ValueError``, ``TypeError``,
``FileNotFoundError`` ...), so ``except ValueError`` keeps working.

Each class carries ``exit_code``: the command-line tool exits with 2 for usage errors (a bad
parameter or option) and 1 for runtime errors (a missing file, a corrupt file, unusable
data, an output that cannot be written, a device that fails, a request that does not fit
in memory).
"""

from __future__ import annotations


class GpulfError(Exception):
    """Base class of every error gpulf raises on purpose."""

    exit_code = 1


class ParameterError(GpulfError, ValueError):
    """A parameter has a value outside its allowed range, or the wrong shape."""

    exit_code = 2


class ParameterTypeError(GpulfError, TypeError):
    """A parameter has the wrong type, or an option name is unknown."""

    exit_code = 2


class InputFileNotFoundError(GpulfError, FileNotFoundError):
    """A file or folder that was asked for does not exist."""


class FormatError(GpulfError, ValueError):
    """A file exists but cannot be read as what it claims to be (corrupt, truncated, mismatched)."""


class DataError(GpulfError, ValueError):
    """The samples themselves cannot be filtered as asked: none is finite, or their scale is
    not the linear [0, 1] intensity that the options assume. A problem of the data, not of
    the command line (exit status 1)."""


class OutputError(GpulfError, OSError):
    """An output cannot be written: the disk or quota is full, the file-size limit is reached,
    the folder is read-only or not writable. Nothing was left under the output's name.

    ``errno`` is the operating system's error number (e.g. ``errno.ENOSPC``) when one caused it.
    """


class MissingDependencyError(GpulfError, ImportError):
    """An optional extra is not installed; the message names the extra."""


class BackendError(GpulfError, RuntimeError):
    """A compute backend or device is unavailable or failed."""


class ResourceError(GpulfError, MemoryError):
    """A request cannot fit the memory limit by any method; refused before any work."""


def missing_extra(module: str, extra: str, purpose: str) -> MissingDependencyError:
    """Build the error for an optional module that is not installed.

    Parameters
    ----------
    module : str
        The import name that failed (e.g. ``"pyopencl"``).
    extra : str
        The gpulf extra that provides it (e.g. ``"opencl"``).
    purpose : str
        What the module is needed for, for the message.
    """
    return MissingDependencyError(
        f"{purpose} needs the Python package '{module}', which is not installed: "
        f"install it with  pip install 'gpulf[{extra}]'"
    )
