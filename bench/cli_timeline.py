"""Where one fresh `furfit fit` process spends its time: run the command line in this
process and print the wall-clock time at which each stage began (imports, the fit's
stages, writing, the end) and, per jitted function, how long JAX spent tracing, lowering
and compiling or loading it from the compile cache (JAX's ``jax_log_compiles`` records).

    python bench/cli_timeline.py [--json] [--again] -- fit PHOTO -o OUTDIR [FIT OPTIONS]

Run it twice on the same compile cache (``XDG_CACHE_HOME`` or ``JAX_COMPILATION_CACHE_DIR``)
to time a warm process; ``--again`` runs the same command a second time in the process
(into OUTDIR-again), the in-process fit to compare a fresh one with. The timeline goes to
stderr (the command's own output keeps stdout).
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import os
import re
import sys
import time
from pathlib import Path

START = time.perf_counter()
sys.path[:0] = [str(Path(__file__).resolve().parent.parent)]

#: JAX's compile-log records and the part of a compilation each times.
_RECORDS = {
    "trace": re.compile(r"Finished tracing \+? ?(?:transforming )?(\S+) for \S+ in ([0-9.e-]+) sec"),
    "lower": re.compile(r"Finished jaxpr to MLIR module conversion jit\((.+?)\) in ([0-9.e-]+) sec"),
    "compile_or_load": re.compile(r"Finished XLA compilation of jit\((.+?)\) in ([0-9.e-]+) sec"),
}


class Timeline(logging.Handler):
    """Marks (seconds since start, what) and per function the seconds of each part of its
    compilations, from JAX's log records."""

    def __init__(self):
        super().__init__(logging.DEBUG)
        self.marks: list[tuple[float, str]] = []
        self.parts = collections.defaultdict(lambda: collections.defaultdict(float))
        self.compilations = collections.Counter()
        self.cache_hits = collections.Counter()

    def mark(self, what: str) -> None:
        self.marks.append((round(time.perf_counter() - START, 3), what))

    def emit(self, record):
        message = record.getMessage()
        for part, pattern in _RECORDS.items():
            found = pattern.search(message)
            if found:
                self.parts[found[1]][part] += float(found[2])
                self.compilations[found[1]] += part == "lower"
        found = re.search(r"Persistent compilation cache hit for 'jit_(.+?)'", message)
        if found:
            self.cache_hits[found[1]] += 1

    def table(self) -> dict:
        functions = sorted(self.parts, key=lambda name: -sum(self.parts[name].values()))
        totals = {part: round(sum(self.parts[name][part] for name in functions), 3) for part in _RECORDS}
        return {
            "marks": self.marks,
            "compilations": sum(self.compilations.values()),
            "cache_hits": sum(self.cache_hits.values()),
            "seconds_by_part": totals,
            "functions": [{"name": name, "compilations": self.compilations[name], **{part: round(self.parts[name][part], 3) for part in _RECORDS}} for name in functions],
        }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--again", action="store_true", help="run the command a second time in this process (output folder OUTDIR-again)")
    parser.add_argument("command", nargs=argparse.REMAINDER, help="the furfit command line after --")
    args = parser.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    timeline = Timeline()
    timeline.mark("start")
    from furfit import _cli
    from furfit._cli import _fit

    import jax

    timeline.mark("imported jax and furfit's command line")
    jax.config.update("jax_log_compiles", True)
    for name in ("jax", "jax._src"):
        logger = logging.getLogger(name)
        logger.addHandler(timeline)
        logger.setLevel(logging.WARNING)
        logger.propagate = False
    report = _fit.StageBars.report
    last = []

    def staged(self, stage, done, total):
        if last[-1:] != [stage]:
            last.append(stage)
            timeline.mark(f"stage {stage}")
        return report(self, stage, done, total)

    _fit.StageBars.report = staged
    from furfit import fit

    written = fit.write_fit

    def timed_write(*a, **k):
        timeline.mark("write_fit")
        out = written(*a, **k)
        timeline.mark("write_fit done")
        return out

    fit.write_fit = timed_write
    code = _cli.main(command)
    timeline.mark(f"command done (exit {code})")
    if args.again and code == 0:
        output = command.index("-o") + 1 if "-o" in command else command.index("--output") + 1
        again = [*command[:output], command[output] + "-again", *command[output + 1 :]]
        last.clear()
        code = _cli.main(again)
        timeline.mark(f"again done (exit {code})")
    table = timeline.table()
    table["load_average"] = os.getloadavg()[0]
    say = lambda text: print(text, file=sys.stderr)  # noqa: E731
    if args.json:
        say(json.dumps(table, indent=1))
    else:
        for seconds, what in table["marks"]:
            say(f"{seconds:8.2f} s  {what}")
        say(f"{table['compilations']} compilations ({table['cache_hits']} from the compile cache), seconds by part: {table['seconds_by_part']}")
        for row in table["functions"][:15]:
            say(f"    {row['name'][:40]:40s} {row['compilations']:4d}  trace {row['trace']:6.2f}  lower {row['lower']:6.2f}  compile/load {row['compile_or_load']:6.2f}")
    return code


if __name__ == "__main__":
    sys.exit(main())
