"""Native libraries' chatter on stderr, filtered: notices that say nothing is wrong are dropped,
everything else is passed on.

Some native runtimes print to file descriptor 2 directly (C ``fprintf(stderr, ...)``, out of
Python's reach) while they probe for devices: Warp prints "Could not find or load the NVIDIA
CUDA driver" on every machine without a GPU, although the CPU device then works as it
should. :func:`native_stderr_without` captures what the block writes to descriptor 2 and
writes it back afterwards without the lines that match the given patterns, so that a real
error message still reaches the user.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile
from collections.abc import Iterator

__all__ = ["native_stderr_without"]


@contextlib.contextmanager
def native_stderr_without(*benign: str) -> Iterator[None]:
    """Inside the block, hold back what is written to file descriptor 2; afterwards write it
    to stderr except the lines that match one of the regular expressions ``benign``.

    Where descriptor 2 cannot be redirected (no such descriptor), the block runs unfiltered.
    """
    patterns = [re.compile(p) for p in benign]
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):
        yield
        return
    with tempfile.TemporaryFile() as held:
        os.dup2(held.fileno(), 2)
        try:
            yield
        finally:
            with contextlib.suppress(OSError, ValueError, AttributeError):
                sys.stderr.flush()  # Python-level writes of the block went to the same descriptor
            os.dup2(saved, 2)
            os.close(saved)
            held.seek(0)
            lines = held.read().decode("utf-8", "replace").splitlines(keepends=True)
            kept = "".join(line for line in lines if not any(p.search(line) for p in patterns))
            if kept:
                sys.stderr.write(kept)
                sys.stderr.flush()
