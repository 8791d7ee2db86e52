"""``furfit inspect FILE``: a type set (.fts) or a furry model (.fo)."""

from __future__ import annotations

from pathlib import Path

from .._errors import InvalidInput
from ._common import add_command


def add_parser(subparsers) -> None:
    parser = add_command(subparsers, "inspect", run, help="print the manifest of a .fts type set or .fo model")
    parser.add_argument("file", type=Path, help="a .fts type set or a .fo furry model")
    parser.add_argument("--sheet", type=Path, metavar="PNG", help="also write a contact sheet (type set) or checkerboard render (model)")


def run(args) -> dict:
    suffix = args.file.suffix.lower()
    if suffix == ".fts":
        from ._generate import inspect_typeset

        return inspect_typeset(args.file, sheet=args.sheet)
    if suffix == ".fo":
        from ._prepare import inspect_model

        return inspect_model(args.file, sheet=args.sheet)
    raise InvalidInput(f"{args.file}: unknown file type {suffix or '(none)'}; expected .fts or .fo")
