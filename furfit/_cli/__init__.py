"""The ``furfit`` command line: one subcommand per task, each with ``--json``.

Each subcommand lives in its own module ``furfit._cli._<name>`` exposing
``add_parser(subparsers)``; the parser's ``run`` default returns a JSON-able dict (printed
with ``--json``, summarised otherwise). Modules import JAX and GL lazily so that
``furfit --help`` stays fast.

Exit codes: 0 done, 1 a bug (unexpected exception; traceback with ``--debug``), 2 bad
input or environment (one line on stderr), 130 Ctrl-C, 143 SIGTERM (128 + the signal).
"""

from __future__ import annotations

import contextlib
import errno
import importlib
import logging
import os
import sys
from pathlib import Path

from .. import __version__
from .._io import _signals_held, terminate_raises
from ._common import EXIT_USER, FurfitArgumentParser, interrupted, run_command

#: Imported with SIGINT/SIGTERM/SIGHUP held back before a command runs: a signal landing
#: while an extension module initialises (jaxlib, moderngl) crashes the interpreter
#: (ImportError, SIGSEGV, SIGABRT) instead of stopping it; held, it is honoured just after.
HEAVY_IMPORTS = ("numpy", "jax", "jax.numpy", "moderngl", "PIL.Image", "trimesh")
#: Commands that read no mesh: trimesh, about a second of imports, is left out for them.
MESHLESS_COMMANDS = ("fit",)

#: (subcommand, module) in the order ``furfit --help`` lists them.
COMMANDS = (
    ("generate", "furfit._cli._generate"),
    ("inspect", "furfit._cli._inspect"),
    ("prepare", "furfit._cli._prepare"),
    ("bend", "furfit._cli._bend"),
    ("render", "furfit._cli._render"),
    ("fit", "furfit._cli._fit"),
    ("batch", "furfit._cli._batch"),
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
    parser.add_argument("--version", action="version", version=f"furfit {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=FurfitArgumentParser)
    for name, module_name in COMMANDS:
        try:
            importlib.import_module(module_name).add_parser(subparsers)
        except ModuleNotFoundError as error:
            # A command module (or a bench it lists) absent from this checkout, as while
            # the commands are written in parallel: leave it out, keep the rest working.
            if not (error.name or "").startswith("furfit._cli._"):
                raise
    return parser


@contextlib.contextmanager
def _library_logging(debug: bool):
    """Libraries log problems they recovered from, trimesh with whole tracebacks, through
    logging's last-resort stderr handler; a command's stderr is its one-line error (and
    progress bars), so those records are dropped unless ``--debug``."""
    if debug:
        yield
        return
    quiet = logging.NullHandler()
    logging.getLogger().addHandler(quiet)
    try:
        yield
    finally:
        logging.getLogger().removeHandler(quiet)


#: Set once :func:`compile_cache_folder` found the cache unusable (and said so): the
#: process then runs without it throughout.
_CACHE_UNUSABLE = False


def compile_cache_folder() -> Path | None:
    """The folder of JAX's persistent compile cache, which keeps compiled functions
    between runs (a command's first call otherwise spends most of its time compiling):
    ``JAX_COMPILATION_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/furfit/jax`` (default
    ``~/.cache/furfit/jax``), made if missing. ``None`` with ``FURFIT_NO_CACHE=1`` (the
    one switch; docs/errors.md) or when the folder cannot be used (a read-only home, a
    file in the way): then, once per process, one line on stderr says so — JAX's own
    warnings would come at every compile."""
    global _CACHE_UNUSABLE
    if _CACHE_UNUSABLE or os.environ.get("FURFIT_NO_CACHE", "") not in ("", "0"):
        return None
    explicit = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    folder = explicit or "its folder"
    try:
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
        folder = Path(explicit) if explicit else base / "furfit" / "jax"
        folder.mkdir(parents=True, exist_ok=True)
        if not os.access(folder, os.W_OK | os.X_OK):
            raise PermissionError(errno.EACCES, "not writable")
    except (OSError, RuntimeError) as error:  # RuntimeError: no home folder
        if explicit:
            del os.environ["JAX_COMPILATION_CACHE_DIR"]  # else JAX warns at every compile
        _CACHE_UNUSABLE = True
        reason = getattr(error, "strerror", None) or str(error)
        print(f"furfit: running without the compile cache: {folder} cannot be used ({reason}); set FURFIT_NO_CACHE=1 to skip it quietly", file=sys.stderr)
        return None
    return folder


def _enable_compile_cache() -> None:
    """Point JAX, before it is imported, at :func:`compile_cache_folder`."""
    folder = compile_cache_folder()
    if folder is not None:
        os.environ["JAX_COMPILATION_CACHE_DIR"] = str(folder)
        # Every compilation, however quick (those at import included): a warm process compiles nothing.
        os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")


def _import_heavy(command: str | None) -> None:
    for name in HEAVY_IMPORTS:
        if name == "trimesh" and command in MESHLESS_COMMANDS:
            continue
        with contextlib.suppress(ImportError):  # an optional one missing fails later, clearly
            importlib.import_module(name)


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the process exit code (also for argparse errors and
    ``--help``, which do not raise ``SystemExit`` here, so that tests can call it)."""
    held = contextlib.ExitStack()  # first of all: a signal from now on is held back and
    held.enter_context(_signals_held())  # delivered on release, inside the try below
    with terminate_raises():
        try:
            with held:
                _enable_compile_cache()
                parser = build_parser()
                try:
                    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
                except SystemExit as exit_:
                    return exit_.code if isinstance(exit_.code, int) else EXIT_USER
                if getattr(args, "run", None) is None:
                    parser.print_help()
                    return EXIT_USER
                _import_heavy(args.command)
            with _library_logging(getattr(args, "debug", False)):
                return run_command(args)
        except KeyboardInterrupt as error:  # while importing or parsing, before any output
            return interrupted("furfit", error)
