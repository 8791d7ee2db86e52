"""``furfit bench NAME``: the benchmarks, one per area (never timed tests)."""

from __future__ import annotations

import importlib

from ._common import FurfitArgumentParser

#: benchmark name -> module whose ``add_bench(subparsers)`` registers it.
BENCHES = (
    ("generate", "furfit._cli._generate"),
    ("prepare", "furfit._cli._prepare"),
    ("soft", "furfit._cli._soft"),
    ("fit", "furfit._cli._fit"),
    ("batch", "furfit._cli._batch"),
    ("photos", "furfit._cli._judge"),
    ("viewer", "furfit._cli._view"),
)


def add_parser(subparsers) -> None:
    parser = subparsers.add_parser("bench", help="run a benchmark and print its table")
    bench_subparsers = parser.add_subparsers(dest="bench", metavar="NAME", parser_class=FurfitArgumentParser, required=True)
    for _, module_name in BENCHES:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as error:
            # A bench's command module absent from this checkout (as ``furfit._cli`` skips a
            # missing command): list the others rather than stopping at the first gap.
            if (error.name or "") != module_name:
                raise
            continue
        module.add_bench(bench_subparsers)
