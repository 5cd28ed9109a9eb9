"""The ``gpulf`` command-line tool.

Each subcommand lives in its own module ``gpulf.cli.<name>`` with two functions:
``add_parser(subparsers)`` and ``run(args) -> int``. Errors print one line; usage errors
exit with 2, runtime errors with 1; ``--debug`` shows the traceback instead. Failures of the
operating system (a full disk, a read-only folder, the file-size limit, no memory) are
runtime errors with a plain message; only a bug in gpulf says "internal error". ``-q`` and
``--debug`` may be given before or after the command's name.

Option values may be negative numbers in any notation (``--plane -1e-3``,
``--hyperfan -2e-1 1``); help texts are shown without the docstrings' Sphinx markup.

Ctrl-C (SIGINT), SIGTERM and SIGHUP stop a command the same way: the signal becomes an
exception in the running code, so every output being written (:func:`gpulf._atomic.atomic_path`)
is removed and any file it would replace stays as it was; the command prints one line and
exits with 128 + the signal number (130 for Ctrl-C, 143 for SIGTERM).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import re
import signal
import sys
import threading
from collections.abc import Sequence

from ..errors import GpulfError

#: Subcommand modules, in the order ``gpulf --help`` lists them.
COMMANDS = ("demo", "filter", "render", "view", "export", "simulate", "plan", "batch", "info")


#: A negative number as an option value, also in scientific notation: argparse's own pattern
#: (``-1``, ``-.5``) takes ``-1e-3`` for an option name and fails with "expected one argument".
_NEGATIVE_NUMBER = re.compile(r"^-(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?$")
#: Sphinx markup in docstrings reused as help: ``:func:`~gpulf.x.y``` -> ``y``, ````x```` -> ``x``
_ROLE = re.compile(r":[a-z]+:`(~?)([^`<]*?)(?:\s*<[^`>]*>)?`")
_LITERAL = re.compile(r"``([^`]+)``")


def plain(text: str) -> str:
    """``text`` without Sphinx roles and literals (for the terminal)."""
    text = _ROLE.sub(lambda m: m.group(2).rsplit(".", 1)[-1] if m.group(1) else m.group(2), text)
    return _LITERAL.sub(r"\1", text)


class _HelpFormatter(argparse.HelpFormatter):
    """argparse's formatter on :func:`plain` text."""

    def _fill_text(self, text, width, indent):
        return super()._fill_text(plain(text), width, indent)

    def _split_lines(self, text, width):
        return super()._split_lines(plain(text), width)


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error message (and exit status 2), negative numbers in any
    notation as option values, and help without Sphinx markup."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBER

    def error(self, message: str):  # noqa: D401 - argparse API
        sys.stderr.write(f"{self.prog}: error: {message} (see {self.prog} --help)\n")
        raise SystemExit(2)


class Interrupted(KeyboardInterrupt):
    """A termination signal (SIGTERM, SIGHUP) raised as an exception in the main thread, so
    that ``finally`` blocks and atomic writers clean up as for Ctrl-C."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _raise_interrupted(signum, frame):  # noqa: ARG001 - signal handler API
    raise Interrupted(signum)


@contextlib.contextmanager
def _termination_as_exception():
    """Turn SIGTERM and SIGHUP into :class:`Interrupted` while a command runs (main thread
    only: elsewhere Python cannot install handlers); the previous handlers come back after.
    (SIGXFSZ needs nothing: Python ignores it, so a write past ``ulimit -f`` fails with EFBIG.)"""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {}
    for name in ("SIGTERM", "SIGHUP"):
        sig = getattr(signal, name, None)
        if sig is None:
            continue
        try:
            previous[sig] = signal.signal(sig, _raise_interrupted)
        except (OSError, ValueError):
            continue
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _version() -> str:
    from .. import __version__

    return __version__


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="gpulf",
        description="Linear volumetric focus for light fields: hyperfan and related 4D filters.",
    )
    parser.add_argument("--version", action="version", version=f"gpulf {_version()}")
    _common_options(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in COMMANDS:
        try:
            mod = importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"{__name__}.{name}":
                continue  # a command not built yet is simply not offered
            raise
        mod.add_parser(sub)
    for command in sub.choices.values():
        _common_options(command, after_command=True)
    return parser


def _common_options(parser: argparse.ArgumentParser, after_command: bool = False) -> None:
    """``--quiet``/``-q`` and ``--debug``: before the command (defaults False) and after it
    (no default, so that ``gpulf -q filter ...`` is not undone by the command's parser)."""
    default = {"default": argparse.SUPPRESS} if after_command else {}
    parser.add_argument("--quiet", "-q", action="store_true", **default,
                        help="no progress bars, status or summary lines (results and errors still print)")
    parser.add_argument("--debug", action="store_true", **default, help="show tracebacks on errors")


def _one_line(message: str) -> str:
    """An error message as one line: a multi-line one (e.g. the planner's table of estimates)
    keeps its first line and says where the rest is."""
    first, *rest = message.strip().splitlines() or [""]
    if rest:
        first = f"{first.rstrip().rstrip(':')} (details: rerun with --debug)"
    return first


def _system_failure(exc: BaseException) -> str:
    """One line for an operating-system failure: what failed and on which file."""
    if isinstance(exc, MemoryError):
        return f"out of memory{': ' + str(exc) if str(exc) else ''} (see gpulf plan and --memory-limit)"
    what = exc.strerror or str(exc) or type(exc).__name__
    names = [n for n in (exc.filename, exc.filename2) if n is not None]
    return f"{what}: {' -> '.join(map(str, names))}" if names else what


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``gpulf`` script; returns the exit status."""
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    from .. import progress

    progress.set_quiet(args.quiet)
    try:
        with _termination_as_exception():
            return int(args.run(args) or 0)
    except GpulfError as exc:
        if args.debug:
            raise
        sys.stderr.write(f"gpulf {args.command}: error: {_one_line(str(exc))}\n")
        return exc.exit_code
    except KeyboardInterrupt as exc:
        signum = getattr(exc, "signum", signal.SIGINT)
        sys.stderr.write(f"gpulf {args.command}: interrupted ({signal.Signals(signum).name})\n")
        return 128 + int(signum)
    except BrokenPipeError:  # the reader of stdout went away (gpulf info | head): stop quietly
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except (OSError, MemoryError) as exc:  # the system's limits, not a bug: a plain message
        if args.debug:
            raise
        sys.stderr.write(f"gpulf {args.command}: error: {_system_failure(exc)}\n")
        return 1
    except Exception as exc:  # an unexpected failure still prints one line without --debug
        if args.debug:
            raise
        msg = str(exc).splitlines()[0] if str(exc) else ""
        sys.stderr.write(
            f"gpulf {args.command}: internal error: {type(exc).__name__}: {msg} (rerun with --debug for the traceback)\n"
        )
        return 1
