"""The scenes shipped with gpulf: one TOML file per case of the paper (``docs/scenes.md``).

Only names and files live here (no numerics), so the command line can list them cheaply;
:func:`gpulf.simulate.load_scene` loads one by name.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from importlib import resources
from pathlib import Path

__all__ = ["names", "path"]


def names() -> list[str]:
    """Names of the built-in scenes, sorted (``demo``, ``awgn``, ...)."""
    return sorted(p.name[:-5] for p in resources.files(__name__).iterdir() if p.name.endswith(".toml"))


@contextlib.contextmanager
def path(name: str) -> Iterator[Path]:
    """A real file path of the built-in scene ``name`` while the context lasts."""
    with resources.as_file(resources.files(__name__) / f"{name}.toml") as real:
        yield real
