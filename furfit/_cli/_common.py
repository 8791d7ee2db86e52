"""Shared plumbing for the subcommands: parsing, JSON output, errors, progress."""

from __future__ import annotations

import argparse
import errno
import json
import math
import os
import re
import sys
import traceback
from typing import Any, Callable

from .._errors import FurfitError, Terminated, WriteFailed
from .._io import _MEDIUM_ERRORS

EXIT_OK, EXIT_BUG, EXIT_USER, EXIT_INTERRUPTED = 0, 1, 2, 130


class FurfitArgumentParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line on stderr and exit code 2."""

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(EXIT_USER, f"{self.prog}: error: {_one_line(message, 1000)}\n")


def add_command(subparsers, name: str, run: Callable[[argparse.Namespace], dict | None], **kwargs) -> argparse.ArgumentParser:
    """Add subcommand ``name`` whose ``run(args)`` returns the JSON result; adds ``--json``."""
    parser = subparsers.add_parser(name, **kwargs)
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    # also accepted after the subcommand; SUPPRESS keeps `furfit --debug NAME` working
    parser.add_argument("--debug", action="store_true", default=argparse.SUPPRESS, help="show the traceback of an unexpected error")
    parser.set_defaults(run=run)
    return parser


def number(low: float | None = None, high: float | None = None, kind: type = float):
    """An argparse ``type`` that parses ``kind`` and checks ``low <= x <= high``; NaN and
    infinities are always refused. The bounds are kept as ``.low``, ``.high``, ``.kind``
    on the returned function (the fuzz tests read them)."""

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, got {text!r}") from None
        if (kind is float and not math.isfinite(value)) or (low is not None and value < low) or (high is not None and value > high):
            bounds = f"[{'-inf' if low is None else low}, {'inf' if high is None else high}]"
            raise argparse.ArgumentTypeError(f"must be a finite number in {bounds}, got {text}")
        return value

    parse.low, parse.high, parse.kind = low, high, kind
    parse.__name__ = "integer" if kind is int else "number"  # argparse names it in messages
    return parse


def print_summary(result: dict) -> None:
    """Human-readable ``key: value`` lines for a command's result."""
    for key, value in result.items():
        if isinstance(value, float):
            value = f"{value:.4g}"
        elif isinstance(value, (list, dict)):
            value = json.dumps(value, default=str)
            if len(value) > 200:
                value = value[:197] + "..."
        print(f"{key}: {value}")


def _to_jsonable(value: Any):
    if hasattr(value, "tolist"):
        return value.tolist()
    if hasattr(value, "__fspath__"):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


#: A run of digits this long is not echoed whole (a 300-digit "number" in a file or option).
_LONG_DIGITS = re.compile(r"\d{25,}")


def _one_line(text: str, limit: int = 400) -> str:
    """Messages go on one stderr line: newlines joined, runs of 25 or more digits cut to
    their first 12 and the count, very long lines cut."""
    line = "; ".join(part.strip() for part in str(text).splitlines() if part.strip())
    line = _LONG_DIGITS.sub(lambda match: f"{match.group()[:12]}…({len(match.group())} digits)", line)
    return line if len(line) <= limit else line[: limit - 3] + "..."


def interrupted(prog: str, error: KeyboardInterrupt) -> int:
    """Say on stderr that Ctrl-C or SIGTERM/SIGHUP (:class:`Terminated`) stopped ``prog``;
    the exit code: 130 for Ctrl-C, else 128 + the signal number."""
    signum = error.signum if isinstance(error, Terminated) else None
    what = "interrupted" if signum is None else f"terminated (signal {signum})"
    print(f"{prog}: {what}; no partial output was left", file=sys.stderr)
    return EXIT_INTERRUPTED if signum is None else 128 + signum


def _discard_stdout() -> None:
    """Point file descriptor 1 at /dev/null, so that the interpreter's last flush of a
    failed stdout succeeds quietly instead of printing "Exception ignored …"."""
    os.dup2(os.open(os.devnull, os.O_WRONLY), 1)


def _stdout_failed() -> bool:
    """Whether stdout is closed or cannot take what is buffered for it."""
    if sys.stdout is None:
        return True
    try:
        sys.stdout.flush()
    except (OSError, ValueError):
        return True
    return False


def _print_result(result: dict, as_json: bool, summarise=None) -> None:
    """The result on stdout; a closed stdout or one that fails (``/dev/full``) is
    :class:`WriteFailed`, a reader that left (``| head``) ``BrokenPipeError``."""
    if sys.stdout is None:
        raise WriteFailed("cannot print the result: stdout is closed")
    try:
        if as_json:
            print(json.dumps(result, default=_to_jsonable))
        else:  # a command's own table (the benches'), else key: value lines
            (summarise or print_summary)(result)
        sys.stdout.flush()  # a closed pipe or a full device shows up here, inside the try
    except BrokenPipeError:
        raise
    except (OSError, ValueError) as error:  # ValueError: "I/O operation on closed file"
        _discard_stdout()
        reason = error.strerror if isinstance(error, OSError) and error.strerror else str(error)
        raise WriteFailed(f"cannot print the result on stdout: {reason}") from None


def run_command(args: argparse.Namespace) -> int:
    """Run ``args.run`` and print its result; map FurfitError to exit 2, an interruption
    (Ctrl-C, SIGTERM, SIGHUP) to 128 + the signal, anything else (a bug) to exit 1."""
    try:
        result = args.run(args)
        if result is not None:
            _print_result(result, getattr(args, "json", False), getattr(args, "summarise", print_summary))
    except FurfitError as error:
        hint = f" ({error.hint})" if error.hint else ""
        print(f"furfit {args.command}: error: {_one_line(str(error) + hint, 1000)}", file=sys.stderr)
        return EXIT_USER
    except BrokenPipeError:  # e.g. `furfit inspect x.fts | head -1`: the reader left
        _discard_stdout()
        return EXIT_OK
    except KeyboardInterrupt as error:  # Terminated too; atomic writes have cleaned up
        return interrupted(f"furfit {args.command}", error)
    except Exception as error:  # a bug: say so briefly, traceback only with --debug
        if isinstance(error, OSError) and error.errno == errno.ENAMETOOLONG:  # any path a check missed
            name = os.fsdecode(error.filename or "")
            print(f"furfit {args.command}: error: file name too long ({len(os.fsencode(name)):,} bytes; at most 255 a name, 4,096 a path): {name[:60]}...", file=sys.stderr)
            return EXIT_USER
        # A command's own print to a failing stdout (/dev/full): an OSError with no file name.
        if isinstance(error, OSError) and error.filename is None and error.errno in _MEDIUM_ERRORS | {errno.EBADF} or _stdout_failed():
            _discard_stdout()
            print(f"furfit {args.command}: error: cannot write on stdout: {_one_line(getattr(error, 'strerror', None) or error)}", file=sys.stderr)
            return EXIT_USER
        if getattr(args, "debug", False):
            traceback.print_exc()
        print(
            f"furfit {args.command}: internal error: {_one_line(f'{type(error).__name__}: {error}')} "
            "(this is a bug; rerun with --debug and report the traceback)",
            file=sys.stderr,
        )
        return EXIT_BUG
    return EXIT_OK


def progress(iterable=None, *, total: int | None = None, desc: str = "", enabled: bool = True):
    """A tqdm progress bar on stderr, hidden when ``enabled`` is false or stderr is no TTY
    and ``total`` is small."""
    from tqdm.auto import tqdm

    return tqdm(iterable, total=total, desc=desc, disable=not enabled, file=sys.stderr, leave=False)
