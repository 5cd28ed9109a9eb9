"""Camera grids from file names: a pattern with ``{t}``/``{s}`` (or ``{k}``) fields.

Pattern syntax (matched against whole file names inside one folder, case-sensitive):

- ``{t}``, ``{s}``: the view's row and column, integers (any start: 0, 1, negative ...);
  the grid is built from the sorted distinct values, so ``t = 3, 5, 7`` become rows 0, 1, 2;
- ``{k}``: instead of ``{t}``/``{s}``, a running index in row-major order,
  ``t = (k - k0) // Ns``, ``s = (k - k0) % Ns`` with ``k0`` the smallest index; the grid is
  ``grid=(Nt, Ns)`` or, by default, square;
- any other ``{name}``: matches anything (e.g. a running number that is not the position);
- ``*`` matches anything, ``?`` one character; everything else is literal.

Names starting with ``.`` (hidden and temporary files) are never matched.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from .. import _checks
from ..errors import FormatError, InputFileNotFoundError, ParameterError, ParameterTypeError

__all__ = ["ViewGrid", "compile_pattern", "find_grid", "grid_from_entries"]

_FIELD = re.compile(r"\{([A-Za-z_]\w*)\}|\*|\?")
_INT = r"[+-]?\d+"
#: At most this many problem positions or files are listed in one message.
_LIST = 8


@dataclass(frozen=True)
class ViewGrid:
    """Files arranged on the camera grid.

    Attributes
    ----------
    files : tuple of tuple of Path
        ``files[t][s]``: the file of view ``(t, s)``.
    t_values, s_values : tuple of int
        The index values found in the names (or manifest) for each grid row / column.
    pattern : str
        The pattern (or manifest) the grid came from.
    """

    files: tuple[tuple[Path, ...], ...]
    t_values: tuple[int, ...]
    s_values: tuple[int, ...]
    pattern: str

    @property
    def shape(self) -> tuple[int, int]:
        return (len(self.t_values), len(self.s_values))

    def positions(self) -> Iterable[tuple[int, int, Path]]:
        """``(t, s, file)`` in row-major order."""
        for t, row in enumerate(self.files):
            for s, f in enumerate(row):
                yield t, s, f


def compile_pattern(pattern: str) -> tuple[re.Pattern, str]:
    """Regular expression for ``pattern`` and its kind, ``"ts"`` or ``"k"``."""
    if not isinstance(pattern, str) or not pattern:
        raise ParameterTypeError(f"pattern must be a non-empty string, got {pattern!r}")
    if "/" in pattern or "\\" in pattern:
        raise ParameterError(f"pattern matches file names inside the folder, not paths; got {pattern!r}")
    parts, seen, pos = [], [], 0
    for m in _FIELD.finditer(pattern):
        parts.append(re.escape(pattern[pos:m.start()]))
        name = m.group(1)
        if m.group(0) == "*":
            parts.append(".*")
        elif m.group(0) == "?":
            parts.append(".")
        elif name in ("t", "s", "k"):
            if name in seen:
                raise ParameterError(f"pattern {pattern!r} has the field {{{name}}} twice")
            seen.append(name)
            parts.append(f"(?P<{name}>{_INT})")
        else:
            parts.append(".*?")
        pos = m.end()
    parts.append(re.escape(pattern[pos:]))
    fields = set(seen)
    if fields == {"t", "s"}:
        kind = "ts"
    elif fields == {"k"}:
        kind = "k"
    else:
        raise ParameterError(
            f"pattern {pattern!r} must contain both {{t}} and {{s}}, or {{k}} alone; found "
            f"{', '.join('{' + f + '}' for f in seen) or 'no index field'}"
        )
    return re.compile("".join(parts)), kind


def _listing(folder: Path) -> list[str]:
    if not folder.is_dir():
        raise InputFileNotFoundError(f"folder not found: {folder}")
    return sorted(n for n in (p.name for p in folder.iterdir()) if not n.startswith("."))


def find_grid(
    folder: str | Path,
    pattern: str | None,
    defaults: Sequence[str],
    suffixes: Sequence[str] | None = None,
    grid: Sequence[int] | None = None,
) -> ViewGrid:
    """The view grid of ``folder``: ``pattern``, or the first of ``defaults`` that matches.

    Parameters
    ----------
    suffixes : sequence of str, optional
        Only names ending in one of these (case-insensitive) are considered.
    grid : (Nt, Ns), optional
        Grid size for ``{k}`` patterns.
    """
    folder = Path(folder)
    names = _listing(folder)
    if suffixes is not None:
        names = [n for n in names if n.lower().endswith(tuple(suffixes))]
    candidates = [pattern] if pattern is not None else list(defaults)
    for pat in candidates:
        regex, kind = compile_pattern(pat)
        found = []
        for n in names:
            m = regex.fullmatch(n)
            if m:
                found.append((folder / n, m))
        if found:
            return _build(found, kind, pat, folder, grid)
    tried = ", ".join(repr(p) for p in candidates)
    raise FormatError(f"no file in {folder} matches the view pattern(s) {tried}; give the pattern of its "
                      "file names: pattern= (on the command line --pattern), e.g. 'cam_{t}_{s}.png'")


def _build(found, kind: str, pattern: str, where, grid) -> ViewGrid:
    if kind == "ts":
        entries = [(f, int(m.group("t")), int(m.group("s"))) for f, m in found]
        return grid_from_entries(entries, pattern, where)
    ks = {}
    for f, m in found:
        ks.setdefault(int(m.group("k")), []).append(f)
    _refuse_duplicates({(k,): fs for k, fs in ks.items()}, "k", where)
    k0, count = min(ks), max(ks) - min(ks) + 1
    if grid is None:
        side = math.isqrt(count)
        if side * side != count:
            raise FormatError(
                f"{len(ks)} views in {where} with indices {k0}..{max(ks)} do not make a square grid; "
                "pass grid=(Nt, Ns)"
            )
        nt = ns = side
    else:
        nt, ns = _checks.shape("grid", grid, 2)
        if count > nt * ns:
            raise FormatError(
                f"view indices {k0}..{max(ks)} in {where} do not fit grid={nt, ns} ({nt * ns} views)"
            )
    entries = [(fs[0], (k - k0) // ns, (k - k0) % ns) for k, fs in ks.items()]
    missing = [k0 + i for i in range(nt * ns) if k0 + i not in ks]
    if missing:
        raise FormatError(
            f"{len(missing)} view(s) missing in {where} (pattern {pattern!r}, grid {nt}x{ns}): "
            f"k = {_few(missing)}"
        )
    return grid_from_entries(entries, pattern, where, t_values=range(nt), s_values=range(ns))


def grid_from_entries(
    entries: Sequence[tuple[Path, int, int]],
    pattern: str,
    where,
    t_values: Iterable[int] | None = None,
    s_values: Iterable[int] | None = None,
) -> ViewGrid:
    """Arrange ``(file, t, s)`` entries on a grid; every position must have exactly one file.

    The grid's rows and columns are the sorted distinct ``t`` and ``s`` values unless given.

    Raises
    ------
    FormatError
        A position with no file or with several files; the message lists them.
    """
    if not entries:
        raise FormatError(f"no views in {where}")
    by_pos: dict[tuple[int, int], list[Path]] = {}
    for f, t, s in entries:
        by_pos.setdefault((t, s), []).append(f)
    _refuse_duplicates(by_pos, "t, s", where)
    tv = tuple(sorted({t for _, t, _ in entries} if t_values is None else t_values))
    sv = tuple(sorted({s for _, _, s in entries} if s_values is None else s_values))
    missing = [(t, s) for t in tv for s in sv if (t, s) not in by_pos]
    if missing:
        raise FormatError(
            f"{len(missing)} view(s) missing in {where} (pattern {pattern!r}, grid {len(tv)}x{len(sv)} "
            f"from t = {_few(tv)} and s = {_few(sv)}): no file for (t, s) = {_few(missing)}"
        )
    files = tuple(tuple(by_pos[(t, s)][0] for s in sv) for t in tv)
    return ViewGrid(files=files, t_values=tv, s_values=sv, pattern=pattern)


def _refuse_duplicates(by_pos: dict, label: str, where) -> None:
    dup = [(pos, fs) for pos, fs in by_pos.items() if len(fs) > 1]
    if dup:
        text = "; ".join(
            f"({label}) = {', '.join(map(str, pos))}: {', '.join(f.name for f in fs)}" for pos, fs in dup[:_LIST]
        )
        raise FormatError(f"{len(dup)} grid position(s) in {where} have more than one file: {text}")


def _few(items: Sequence) -> str:
    items = list(items)
    text = ", ".join(str(i) for i in items[:_LIST])
    return text + (f", ... ({len(items)} in all)" if len(items) > _LIST else "")
