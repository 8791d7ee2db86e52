"""The command as a process (issue 21): Ctrl-C or SIGTERM while JAX and GL are still
being imported, and a stdout that is full or closed — each exactly one line on stderr and
the promised exit code, never a traceback, a crash or "internal error"."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from make_fuzz_corpus import CORPUS

REPO = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO), "JAX_PLATFORMS": "cpu"}
TYPESET = CORPUS / "typeset-valid.fts"

#: Imports only the light command-line module, says so, then runs main(), whose first
#: act is importing jax, jaxlib, moderngl …: the window the signals must not crash.
CHILD = textwrap.dedent(
    """
    import sys
    import furfit._cli
    print("ready", file=sys.stderr, flush=True)
    sys.exit(furfit._cli.main(sys.argv[1:]))
    """
)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["INT", "TERM"])
def test_signal_while_importing_is_honoured_in_one_line(signum):
    """Issue 21: of 30 early Ctrl-Cs, 15 exited 130; the rest ImportError tracebacks,
    SIGSEGV or SIGABRT. Sent at several delays into the heavy imports."""
    outcomes = []
    for delay in (0.01, 0.1, 0.3):
        child = subprocess.Popen([sys.executable, "-c", CHILD, "inspect", str(TYPESET)], env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        try:
            assert child.stderr.readline() == b"ready\n"
            time.sleep(delay)
            child.send_signal(signum)
            out, err = child.communicate(timeout=60)
        finally:
            child.kill()
        outcomes.append((delay, child.returncode, err.decode()))
    expected = 130 if signum == signal.SIGINT else 128 + signum
    for delay, code, err in outcomes:
        assert code == expected and err.count("\n") == 1 and "furfit" in err and "no partial output" in err, (delay, code, err)


def _run_with_stdout(shell_redirect: str, *argv: str) -> subprocess.CompletedProcess:
    command = 'exec "$@" ' + shell_redirect
    return subprocess.run(["bash", "-c", command, "furfit", sys.executable, "-c", CHILD, *argv], env=ENV, capture_output=True, timeout=120)


@pytest.mark.parametrize(
    "redirect, reason, json",
    [(">/dev/full", "No space left on device", False), (">/dev/full", "No space left on device", True), (">&-", "stdout is closed", True)],
    ids=["full", "full-json", "closed-json"],
)
def test_stdout_full_or_closed_is_one_line(redirect, reason, json):
    result = _run_with_stdout(redirect, "inspect", str(TYPESET), *(["--json"] if json else []))
    err = result.stderr.decode().removeprefix("ready\n")
    assert result.returncode == 2 and err.count("\n") == 1 and reason in err and "internal error" not in err, err


# --- the compile cache: one switch, and an unusable folder said once ----------------------


@pytest.fixture
def fresh_cache_state(monkeypatch):
    import furfit._cli as cli

    monkeypatch.setattr(cli, "_CACHE_UNUSABLE", False)
    for name in ("FURFIT_NO_CACHE", "JAX_COMPILATION_CACHE_DIR", "XDG_CACHE_HOME"):
        monkeypatch.delenv(name, raising=False)
    return cli


def test_compile_cache_folder_and_the_one_switch(tmp_path, monkeypatch, capsys, fresh_cache_state):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    assert fresh_cache_state.compile_cache_folder() == tmp_path / "cache" / "furfit" / "jax"
    assert (tmp_path / "cache" / "furfit" / "jax").is_dir()
    monkeypatch.setenv("FURFIT_NO_CACHE", "1")
    assert fresh_cache_state.compile_cache_folder() is None
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("where", ["file-in-the-way", "read-only-home", "explicit-file"])
def test_unusable_cache_is_said_once(tmp_path, monkeypatch, capsys, fresh_cache_state, where):
    (tmp_path / "afile").write_text("x")
    if where == "file-in-the-way":
        monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "afile"))
    elif where == "explicit-file":
        monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "afile"))
    else:  # root ignores permission bits: os.access answers as on a read-only mount
        monkeypatch.setenv("HOME", str(tmp_path))
        monkeypatch.setattr(fresh_cache_state.os, "access", lambda path, mode: False)
    for _ in range(2):
        assert fresh_cache_state.compile_cache_folder() is None
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("furfit: running without the compile cache") and "FURFIT_NO_CACHE=1" in err
    assert "JAX_COMPILATION_CACHE_DIR" not in os.environ  # so JAX does not warn at each compile


def test_unusable_cache_in_a_real_run_is_one_line(tmp_path):
    (tmp_path / "afile").write_text("x")
    env = {**ENV, "XDG_CACHE_HOME": str(tmp_path / "afile")}
    env.pop("FURFIT_NO_CACHE", None)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    result = subprocess.run([sys.executable, "-c", CHILD, "inspect", str(TYPESET)], env=env, capture_output=True, timeout=120)
    err = result.stderr.decode().removeprefix("ready\n")
    assert result.returncode == 0 and err.count("\n") == 1 and "running without the compile cache" in err, err
