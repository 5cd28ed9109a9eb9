"""Test-session settings shared by every test module."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

# The filtering entry keeps this machine's measured throughputs in a cache file: tests use a
# fresh one of their own (they must pass with or without it, and leave the user's alone).
_CACHE = tempfile.mkdtemp(prefix="gpulf-test-cache-")
os.environ["GPULF_CACHE_DIR"] = _CACHE
atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)
