"""``furfit view`` (the interactive window) and ``furfit bench viewer``."""

from __future__ import annotations

from pathlib import Path

from .._errors import FurfitError
from ._common import add_command


def add_parser(subparsers) -> None:
    parser = add_command(subparsers, "view", run, help="view a furry model in an interactive window")
    parser.add_argument("model", type=Path, help="a .fo furry model")
    parser.add_argument("--types", nargs="+", type=Path, metavar="FTS", help="one to three .fts type sets")


def run(args) -> dict:
    raise FurfitError("the interactive viewer is not built yet; use `furfit render` for a headless image")


def add_bench(bench_subparsers) -> None:
    add_command(bench_subparsers, "viewer", run_bench, help="frames per second of the GL fur renderer")


def run_bench(args) -> dict:
    raise FurfitError("the viewer benchmark is not built yet")
