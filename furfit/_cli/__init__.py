"""The ``furfit`` command line: one subcommand per task, each with ``--json``.

Each subcommand lives in its own module ``furfit._cli._<name>`` exposing
``add_parser(subparsers)``; the parser's ``run`` default returns a JSON-able dict (printed
with ``--json``, summarised otherwise). Modules import JAX and GL lazily so that
``furfit --help`` stays fast.
"""

from __future__ import annotations

import importlib
import sys

from ._common import FurfitArgumentParser, run_command

#: (subcommand, module) in the order ``furfit --help`` lists them.
COMMANDS = (
    ("generate", "furfit._cli._generate"),
    ("inspect", "furfit._cli._inspect"),
    ("prepare", "furfit._cli._prepare"),
    ("bend", "furfit._cli._bend"),
    ("render", "furfit._cli._render"),
    ("fit", "furfit._cli._fit"),
    ("view", "furfit._cli._view"),
    ("demo", "furfit._cli._demo"),
    ("bench", "furfit._cli._bench"),
)


def build_parser() -> FurfitArgumentParser:
    parser = FurfitArgumentParser(
        prog="furfit",
        description="Fit shells-and-fins fur to photos and view it in real time.",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks of unexpected errors")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=FurfitArgumentParser)
    for name, module_name in COMMANDS:
        module = importlib.import_module(module_name)
        module.add_parser(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if getattr(args, "run", None) is None:
        parser.print_help()
        return 2
    return run_command(args)
