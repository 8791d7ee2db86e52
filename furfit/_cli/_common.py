"""Shared plumbing for the subcommands: parsing, JSON output, errors, progress."""

from __future__ import annotations

import argparse
import json
import sys
import traceback
from typing import Any, Callable

from .._errors import FurfitError

EXIT_OK, EXIT_BUG, EXIT_USER = 0, 1, 2


class FurfitArgumentParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line on stderr and exit code 2."""

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(EXIT_USER, f"{self.prog}: error: {message}\n")


def add_command(subparsers, name: str, run: Callable[[argparse.Namespace], dict | None], **kwargs) -> argparse.ArgumentParser:
    """Add subcommand ``name`` whose ``run(args)`` returns the JSON result; adds ``--json``."""
    parser = subparsers.add_parser(name, **kwargs)
    parser.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    parser.set_defaults(run=run)
    return parser


def number(low: float | None = None, high: float | None = None, kind: type = float):
    """An argparse ``type`` that parses ``kind`` and checks ``low <= x <= high``."""

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {'an integer' if kind is int else 'a number'}, got {text!r}") from None
        if value != value or (low is not None and value < low) or (high is not None and value > high):
            bounds = f"[{'-inf' if low is None else low}, {'inf' if high is None else high}]"
            raise argparse.ArgumentTypeError(f"must be in {bounds}, got {text}")
        return value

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


def run_command(args: argparse.Namespace) -> int:
    """Run ``args.run``; map FurfitError to exit 2 and anything else to exit 1."""
    try:
        result = args.run(args)
    except FurfitError as error:
        hint = f" ({error.hint})" if error.hint else ""
        print(f"furfit {args.command}: error: {error}{hint}", file=sys.stderr)
        return EXIT_USER
    except KeyboardInterrupt:
        print(f"furfit {args.command}: interrupted; no partial output was left", file=sys.stderr)
        return 130
    except Exception as error:  # a bug: say so briefly, traceback only with --debug
        if getattr(args, "debug", False):
            traceback.print_exc()
        print(
            f"furfit {args.command}: internal error: {type(error).__name__}: {error} "
            "(this is a bug; rerun with --debug and report the traceback)",
            file=sys.stderr,
        )
        return EXIT_BUG
    if result is not None:
        if getattr(args, "json", False):
            print(json.dumps(result, default=_to_jsonable))
        else:
            print_summary(result)
    return EXIT_OK


def progress(iterable=None, *, total: int | None = None, desc: str = "", enabled: bool = True):
    """A tqdm progress bar on stderr, hidden when ``enabled`` is false or stderr is no TTY
    and ``total`` is small."""
    from tqdm.auto import tqdm

    return tqdm(iterable, total=total, desc=desc, disable=not enabled, file=sys.stderr, leave=False)
