"""Where the shared real light fields and toolbox vectors live, and what a test does without them.

``../shared/data`` (beside the project root) is not part of the repository. A test that needs
it skips with the reason when it is absent, except where ``GPULF_REQUIRE_DATA`` is set to a
non-empty value other than ``0`` (CI sets it in ``.ci/run``): then the test fails, so that a
checkout without the data can never pass for a checked one.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
REQUIRED = os.environ.get("GPULF_REQUIRE_DATA", "") not in ("", "0")


def missing(what: str) -> None:
    """Skip (or, with ``GPULF_REQUIRE_DATA``, fail) the calling test for want of ``what``."""
    if REQUIRED:
        pytest.fail(f"GPULF_REQUIRE_DATA is set, but {what} is absent", pytrace=False)
    pytest.skip(f"{what} is absent (shared/data is not checked out here)")


def data_folder(name: str) -> Path:
    """``DATA / name``, which must be a folder (see :func:`missing`)."""
    folder = DATA / name
    if not folder.is_dir():
        missing(f"the real data folder {folder}")
    return folder
