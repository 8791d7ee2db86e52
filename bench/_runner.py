"""What ``make_gallery.py`` and ``run_benchmarks.py`` share: running ``furfit`` commands
as a user would (``python -m furfit … --json`` in a subprocess, with a timeout, a failure
reported rather than raised) and describing the machine the numbers came from.

Nothing here imports JAX or GL, so ``--help`` and ``--dry-run`` of the scripts stay fast.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
import platform
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
#: The Stanford bunny of the project's shared data (never copied into the repository).
BUNNY = REPO.parent / "shared" / "data" / "stanford-bunny" / "bunny.obj"


@dataclasses.dataclass
class Outcome:
    """One ``furfit`` run: its JSON result (None when it failed or printed none), the
    exit code, wall seconds and, on failure, the last line of stderr."""

    argv: list[str]
    returncode: int | None
    seconds: float
    result: dict | None
    error: str | None

    @property
    def ok(self) -> bool:
        return self.returncode == 0 and self.result is not None


def shown(argv: list[str], replacements: dict[str, str] | None = None) -> str:
    """``argv`` as the command a reader would type (``furfit …``), paths shortened by
    ``replacements`` (longest first) so scratch folders read as e.g. ``work/``."""
    text = shlex.join(["furfit", *argv])
    for old, new in sorted((replacements or {}).items(), key=lambda item: -len(item[0])):
        text = text.replace(old, new)
    return text


def run_furfit(argv: list[str], *, timeout: float, env: dict[str, str] | None = None) -> Outcome:
    """Run ``python -m furfit ARGV`` (``--json`` is added) from the repository root; the
    progress bars go to our stderr, the JSON on stdout is parsed. Never raises for the
    command's failure, its timeout or unparsable output: that is in the outcome."""
    command = [sys.executable, "-m", "furfit", *argv, "--json"]
    start = time.perf_counter()
    try:
        done = subprocess.run(
            command, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, timeout=timeout, env={**os.environ, **(env or {})}
        )
    except subprocess.TimeoutExpired:
        return Outcome(argv, None, time.perf_counter() - start, None, f"timed out after {timeout:g} s")
    seconds = time.perf_counter() - start
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    # tqdm redraws with carriage returns: the last segment of the last line is the message.
    error = lines[-1].split("\r")[-1].strip() if lines else None
    if done.returncode < 0:  # killed: stderr's last line is a progress bar, not the reason
        name = signal.Signals(-done.returncode).name if -done.returncode in signal.valid_signals() else "?"
        return Outcome(argv, done.returncode, seconds, None, f"killed by signal {-done.returncode} ({name})")
    if done.returncode != 0:
        return Outcome(argv, done.returncode, seconds, None, error or f"exit code {done.returncode}")
    try:
        result = json.loads(done.stdout)
    except json.JSONDecodeError:
        return Outcome(argv, done.returncode, seconds, None, f"printed no JSON ({done.stdout[:80]!r})")
    return Outcome(argv, 0, seconds, result if isinstance(result, dict) else {"value": result}, None)


def cpu_model() -> str:
    """The CPU's model name from ``/proc/cpuinfo`` (the platform's name elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def gl_renderer(*, timeout: float = 120.0) -> str | None:
    """The GL renderer string of ``furfit.render.create_context()``, asked in a fresh
    process (a GL context is not something these scripts keep); None without GL."""
    code = "from furfit.render import create_context; print(create_context().info['GL_RENDERER'])"
    try:
        done = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return None
    if done.returncode != 0:
        return None
    return done.stdout.strip() or None


def _git(*argv: str) -> str | None:
    try:
        done = subprocess.run(["git", *argv], cwd=REPO, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return done.stdout if done.returncode == 0 else None


def git_commit() -> str | None:
    """The checkout's commit, with ``+N`` when N files under ``furfit/`` differ from it
    (numbers from a working tree that others are still editing say so)."""
    commit = (_git("rev-parse", "--short", "HEAD") or "").strip()
    if not commit:
        return None
    changed = len((_git("status", "--porcelain", "--", "furfit") or "").splitlines())
    return f"{commit} + {changed} uncommitted files in furfit/" if changed else commit


def load_average() -> list[float]:
    return [round(value, 2) for value in os.getloadavg()]


def now() -> str:
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")


def machine(*, renderer: str | None = None) -> dict:
    """Cores, CPU model, GL renderer, Python, commit, load average and the UTC time now."""
    return {
        "date": now(),
        "cores": os.cpu_count(),
        "cpu": cpu_model(),
        "gl_renderer": renderer if renderer is not None else gl_renderer(),
        "python": platform.python_version(),
        "commit": git_commit(),
        "load_average": load_average(),
    }


def machine_line(info: dict) -> str:
    """One Markdown line describing ``machine()``'s result."""
    load = ", ".join(f"{value:g}" for value in info["load_average"])
    return (
        f"{info['cores']}-core {info['cpu']} CPU, GL renderer {info['gl_renderer'] or 'none (no GL context)'}, "
        f"Python {info['python']}, commit {info['commit'] or '?'}, {info['date']}, load average (1, 5, 15 min) {load}"
    )


def run_main(main) -> int:
    """Run a script's ``main()`` so that SIGTERM/SIGHUP, like Ctrl-C, stop the furfit
    command in flight (``subprocess.run`` kills its child when interrupted) and exit with
    one line and 128 + the signal."""
    from furfit._io import Terminated, terminate_raises

    try:
        with terminate_raises():
            return main()
    except Terminated as error:  # before KeyboardInterrupt, its base class
        print(f"{Path(sys.argv[0]).name}: terminated", file=sys.stderr)
        return 128 + error.signum
    except KeyboardInterrupt:
        print(f"{Path(sys.argv[0]).name}: interrupted", file=sys.stderr)
        return 130
