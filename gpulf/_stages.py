"""Named stage timings of the filters, recorded only while a profile runs.

The FFT filters mark their stages (``with stage("inverse"): ...``); :func:`recording`
collects ``(name, seconds)`` pairs for the duration of a ``with`` block, which is how
``bench/exact.py`` profiles where the time goes. A stage's seconds are its own: those of the
stages inside it are theirs, so the pairs add up to the time marked. Outside a recording a
stage costs one check of a module global.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator

__all__ = ["stage", "recording"]

_LOG: list[tuple[str, float]] | None = None
#: Seconds spent in the stages inside each open stage (innermost last).
_INNER: list[float] = []


@contextlib.contextmanager
def stage(name: str) -> Iterator[None]:
    """Time the enclosed code as stage ``name`` if a recording is on."""
    if _LOG is None:
        yield
        return
    log = _LOG
    _INNER.append(0.0)
    t0 = time.perf_counter()
    try:
        yield
    finally:
        total = time.perf_counter() - t0
        inner = _INNER.pop()
        if _INNER:
            _INNER[-1] += total
        log.append((name, total - inner))


@contextlib.contextmanager
def recording() -> Iterator[list[tuple[str, float]]]:
    """Collect the stages run inside the block: a list of ``(name, own seconds)``, in the
    order they ended."""
    global _LOG
    outer, _LOG = _LOG, []
    try:
        yield _LOG
    finally:
        _LOG = outer
