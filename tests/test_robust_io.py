"""furfit._io and the CLI plumbing (issue 9): atomic writes survive exceptions, Ctrl-C,
SIGTERM and SIGKILL; bounded, checked reads; resource limits; exit codes and one-line
messages of ``run_command``/``main``."""

from __future__ import annotations

import argparse
import errno
import os
import signal
import stat
import subprocess
import sys
import textwrap
import time
import zipfile

import pytest
from make_fuzz_corpus import zip_bytes, zip_claiming_size

import furfit
from furfit import _io
from furfit._cli import _common, main
from furfit._errors import LIMITS, Terminated, check_limit, limit

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CORPUS_TYPESET = os.path.join(REPO, "tests", "fuzz_corpus", "typeset-valid.fts")


def _leftovers(folder):
    return sorted(p.name for p in folder.iterdir() if ".part" in p.name or ".old" in p.name)


# --- atomic writes in-process ------------------------------------------------------------


def test_atomic_write_replaces_and_leaves_nothing(tmp_path):
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")
    _io.write_bytes_atomic(target, b"new")
    assert target.read_bytes() == b"new" and _leftovers(tmp_path) == []
    _io.write_text_atomic(tmp_path / "t.txt", "héllo\n")
    assert (tmp_path / "t.txt").read_text(encoding="utf-8") == "héllo\n"


@pytest.mark.parametrize("error", [RuntimeError("boom"), KeyboardInterrupt(), Terminated(signal.SIGTERM)])
def test_exception_mid_write_keeps_old_file(tmp_path, error):
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")
    with pytest.raises(type(error)):
        with _io.atomic_write(target) as handle:
            handle.write(b"half")
            raise error
    assert target.read_bytes() == b"old" and _leftovers(tmp_path) == []


def test_new_file_gets_umask_mode_and_old_mode_is_kept(tmp_path):
    old_umask = os.umask(0o027)
    try:
        _io.write_bytes_atomic(tmp_path / "a", b"x")
        assert stat.S_IMODE((tmp_path / "a").stat().st_mode) == 0o640  # not mkstemp's 0o600
        (tmp_path / "a").chmod(0o604)
        _io.write_bytes_atomic(tmp_path / "a", b"y")
        assert stat.S_IMODE((tmp_path / "a").stat().st_mode) == 0o604
        with _io.atomic_directory(tmp_path / "d") as folder:
            (folder / "f").write_text("x")
        assert stat.S_IMODE((tmp_path / "d").stat().st_mode) == 0o750
    finally:
        os.umask(old_umask)


def test_disk_full_is_write_failed_and_keeps_old(tmp_path, monkeypatch):
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")

    def full(fd):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(_io.os, "fsync", full)
    with pytest.raises(furfit.WriteFailed, match="No space left on device; the previous file"):
        _io.write_bytes_atomic(target, b"new")
    assert target.read_bytes() == b"old" and _leftovers(tmp_path) == []


@pytest.mark.parametrize(
    "make, match",
    [(lambda p: p / "missing" / "x", "does not exist"), (lambda p: p, "it is a folder"), (lambda p: p / "file" / "x", "is not a folder")],
)
def test_unwritable_targets_are_invalid_input(tmp_path, make, match):
    (tmp_path / "file").write_text("x")
    with pytest.raises(furfit.InvalidInput, match=match):
        _io.write_bytes_atomic(make(tmp_path), b"data")


def test_atomic_directory_replaces_whole_or_nothing(tmp_path):
    target = tmp_path / "out"
    with _io.atomic_directory(target) as folder:
        (folder / "a.txt").write_text("1")
    with pytest.raises(KeyboardInterrupt):
        with _io.atomic_directory(target) as folder:
            (folder / "b.txt").write_text("2")
            raise KeyboardInterrupt
    assert sorted(p.name for p in target.iterdir()) == [_io.MARKER, "a.txt"] and _leftovers(tmp_path) == []
    with _io.atomic_directory(target) as folder:
        (folder / "c.txt").write_text("3")
    assert sorted(p.name for p in target.iterdir()) == [_io.MARKER, "c.txt"] and _leftovers(tmp_path) == []
    (tmp_path / "plain").write_text("x")
    with pytest.raises(furfit.InvalidInput, match="a file of that name exists"):
        with _io.atomic_directory(tmp_path / "plain"):
            pass


def test_terminate_raises_restores_and_respects_handlers():
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
    with _io.terminate_raises():
        with pytest.raises(Terminated) as caught:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1)  # the handler runs at the next bytecode; never reached
        assert caught.value.signum == signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL

    def mine(signum, frame):
        pass

    previous = signal.signal(signal.SIGTERM, mine)
    try:
        with _io.terminate_raises():
            assert signal.getsignal(signal.SIGTERM) is mine  # the program's own handler wins
    finally:
        signal.signal(signal.SIGTERM, previous)


def test_interruption_inside_a_gc_callback_is_not_lost(capfd):
    """Python drops ("Exception ignored in …") an exception raised in a gc callback; JAX
    registers one, and a SIGTERM landing there let `furfit generate` run to the end.
    terminate_raises delivers it again once the callback has returned."""
    import gc

    fired = []

    def callback(phase, info):
        if phase == "start" and not fired:
            fired.append(True)
            os.kill(os.getpid(), signal.SIGTERM)
            sum(range(10000))  # the handler runs here, inside the callback

    gc.callbacks.append(callback)
    try:
        with _io.terminate_raises():
            with pytest.raises(Terminated):
                gc.collect()
                time.sleep(5)  # redelivered within ~10 ms
    finally:
        gc.callbacks.remove(callback)
    assert fired and "Exception ignored" not in capfd.readouterr().err


def test_sigterm_inside_run_command_exits_143_and_cleans_up(tmp_path, capsys):
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")

    def run(args):
        with _io.atomic_write(target) as handle:
            handle.write(b"partial")
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1)

    with _io.terminate_raises():
        code = _common.run_command(argparse.Namespace(run=run, command="demo"))
    assert code == 128 + signal.SIGTERM
    assert "terminated (signal 15); no partial output was left" in capsys.readouterr().err
    assert target.read_bytes() == b"old" and _leftovers(tmp_path) == []


# --- killing a writer process mid-write --------------------------------------------------

WRITER = textwrap.dedent(
    """
    import sys, time
    from furfit._io import atomic_write
    chunk = b"n" * (1 << 20)
    with atomic_write(sys.argv[1]) as handle:
        for i in range(48):  # up to 48 MiB, slowly, so the signal lands mid-write
            handle.write(chunk)
            handle.flush()
            if i == 3:
                print("writing", flush=True)
            time.sleep(0.05)
    print("finished", flush=True)
    """
)


@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGTERM, signal.SIGINT, signal.SIGHUP], ids=["KILL", "TERM", "INT", "HUP"])
def test_killed_writer_leaves_old_file_intact(tmp_path, signum):
    target = tmp_path / "model.fts"
    old = b"the previous, complete file\n" * 1000
    target.write_bytes(old)
    child = subprocess.Popen([sys.executable, "-c", WRITER, str(target)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert child.stdout.readline() == b"writing\n"
        parts = [p for p in tmp_path.iterdir() if p.name.endswith(".part")]
        assert len(parts) == 1 and parts[0].stat().st_size >= 4 << 20  # really mid-write
        child.send_signal(signum)
        out, err = child.communicate(timeout=30)
    finally:
        child.kill()
    assert b"finished" not in out
    assert target.read_bytes() == old
    leftovers = _leftovers(tmp_path)
    if signum == signal.SIGKILL:
        assert child.returncode == -signal.SIGKILL
        assert len(leftovers) == 1  # nothing can clean up after SIGKILL; the target is still whole
    else:
        assert leftovers == [], err.decode()
        expected = KeyboardInterrupt if signum == signal.SIGINT else Terminated
        assert expected.__name__ in err.decode()


# --- bounded, checked reads ----------------------------------------------------------------


def test_read_checks_existence_and_kind(tmp_path):
    with pytest.raises(furfit.InvalidInput, match="mesh .* does not exist"):
        _io.read_bytes(tmp_path / "nope.obj", what="mesh")
    with pytest.raises(furfit.InvalidInput, match="is a folder"):
        _io.read_text(tmp_path)


def test_read_text_reports_the_bad_line(tmp_path):
    path = tmp_path / "model.fo"
    path.write_bytes("\ufeffv 1 2 3\n".encode() + b"v 1 \xff 2\n")
    with pytest.raises(furfit.CorruptFile, match="line 2 is not UTF-8"):
        _io.read_text(path)
    path.write_bytes("\ufeffv 1 2 3\n".encode())
    assert _io.read_text(path) == "v 1 2 3\n"  # BOM dropped


def test_file_size_limit(tmp_path, monkeypatch):
    path = tmp_path / "big"
    path.write_bytes(b"x" * 100)
    monkeypatch.setenv("FURFIT_MAX_FILE_BYTES", "99")
    with pytest.raises(furfit.ResourceLimit, match="100 bytes, more than the limit of 99"):
        _io.read_bytes(path)


def test_read_zip_round_trip(tmp_path):
    path = tmp_path / "a.fts"
    path.write_bytes(zip_bytes({"manifest.json": b"{}", "shell_00.png": b"\x89PNG"}))
    assert _io.read_zip(path) == {"manifest.json": b"{}", "shell_00.png": b"\x89PNG"}


def _flip_flag_bits(data: bytes, mask: int) -> bytes:
    data = bytearray(data)
    for signature, offset in ((b"PK\x03\x04", 6), (b"PK\x01\x02", 8)):
        at = data.index(signature) + offset
        data[at] |= mask
    return bytes(data)


@pytest.mark.parametrize(
    "content, error, match",
    [
        (b"not a zip at all", furfit.CorruptFile, "not a readable zip"),
        (zip_bytes({"m.json": b"{}" * 100})[:-30], furfit.CorruptFile, "not a readable zip"),
        (zip_bytes({"m.json": b"abc"}, compression=zipfile.ZIP_STORED).replace(b"abc", b"abd"), furfit.CorruptFile, "Bad CRC-32"),
        (_flip_flag_bits(zip_bytes({"m.json": b"abc"}), 0x01), furfit.CorruptFile, "encrypted"),
        (zip_claiming_size("shell_00.png", 4_000_000_000), furfit.ResourceLimit, "shell_00.png.*4,000,000,000 bytes uncompressed"),
    ],
    ids=["not-zip", "truncated", "bad-crc", "encrypted", "bomb-header"],
)
def test_read_zip_rejects(tmp_path, content, error, match):
    path = tmp_path / "x.fts"
    path.write_bytes(content)
    with pytest.raises(error, match=match) as caught:
        _io.read_zip(path)
    assert "x.fts" in str(caught.value)


def test_read_zip_duplicate_member_and_real_bomb(tmp_path, monkeypatch):
    path = tmp_path / "dup.fts"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("a", b"1")
        with pytest.warns(UserWarning, match="Duplicate name"):
            archive.writestr("a", b"2")
    with pytest.raises(furfit.CorruptFile, match="'a' appears twice"):
        _io.read_zip(path)
    monkeypatch.setenv("FURFIT_MAX_ZIP_MEMBER_BYTES", str(1 << 20))
    path.write_bytes(zip_bytes({"zeros": bytes(2 << 20)}))  # 2 MiB of zeros: ~2 KB compressed
    assert path.stat().st_size < 10_000
    with pytest.raises(furfit.ResourceLimit, match="'zeros'"):
        _io.read_zip(path)


def test_limits_and_overrides(monkeypatch):
    assert limit("mesh_faces") == LIMITS["mesh_faces"][0]
    assert check_limit("hairs", 10, what="x") == 10
    with pytest.raises(furfit.ResourceLimit, match=r"bunny.obj has 6,000,000 faces, more than the limit of 5,000,000") as caught:
        check_limit("mesh_faces", 6_000_000, what="bunny.obj")
    assert "FURFIT_MAX_MESH_FACES" in caught.value.hint
    monkeypatch.setenv("FURFIT_MAX_MESH_FACES", "7000000")
    assert check_limit("mesh_faces", 6_000_000, what="bunny.obj") == 6_000_000
    monkeypatch.setenv("FURFIT_MAX_MESH_FACES", "0")
    with pytest.raises(furfit.InvalidInput, match="must be >= 1"):
        limit("mesh_faces")


# --- CLI plumbing -------------------------------------------------------------------------


def _run(capsys, run, **extra):
    code = _common.run_command(argparse.Namespace(run=run, command="demo", **extra))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_furfit_error_is_one_line_exit_2_with_hint(capsys):
    def run(args):
        raise furfit.CorruptFile("a.fts: member\nshell_03.png missing", hint="regenerate it")

    code, out, err = _run(capsys, run)
    assert code == 2 and out == ""
    assert err == "furfit demo: error: a.fts: member; shell_03.png missing (regenerate it)\n"


def test_bug_is_exit_1_short_with_traceback_only_under_debug(capsys):
    def run(args):
        raise ZeroDivisionError("x" * 5000)

    code, _, err = _run(capsys, run)
    assert code == 1 and err.count("\n") == 1 and "Traceback" not in err
    assert "internal error: ZeroDivisionError" in err and "this is a bug; rerun with --debug" in err and len(err) < 600
    code, _, err = _run(capsys, run, debug=True)
    assert code == 1 and "Traceback (most recent call last)" in err


def test_ctrl_c_is_130(capsys):
    def run(args):
        raise KeyboardInterrupt

    code, _, err = _run(capsys, run)
    assert code == 130 and "interrupted; no partial output was left" in err


def test_json_and_summary_output(capsys):
    import numpy as np

    def run(args):
        return {"path": _io.Path("a.fts"), "hairs": np.int64(3), "seconds": 0.123456, "rows": [1, 2]}

    code, out, _ = _run(capsys, run, json=True)
    assert code == 0 and out == '{"path": "a.fts", "hairs": 3, "seconds": 0.123456, "rows": [1, 2]}\n'
    code, out, _ = _run(capsys, run, json=False)
    assert "seconds: 0.1235" in out


def test_closed_stdout_pipe_is_quiet():
    code = textwrap.dedent(
        """
        import argparse
        from furfit._cli._common import run_command
        args = argparse.Namespace(run=lambda a: {"rows": list(range(200000))}, command="demo", json=True)
        raise SystemExit(run_command(args))
        """
    )
    child = subprocess.Popen([sys.executable, "-c", code], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    child.stdout.close()  # the reader (e.g. `head`) went away
    err = child.stderr.read().decode()
    assert child.wait(timeout=30) == 0, err
    assert err == ""


@pytest.mark.parametrize("text", ["nan", "inf", "-inf", "1e999", "abc", "", "0x10"])
def test_number_refuses_non_finite_and_non_numeric(text):
    parse = _common.number(0.0)
    with pytest.raises(argparse.ArgumentTypeError):
        parse(text)


def test_number_bounds_and_kinds():
    parse = _common.number(2, 64, int)
    assert (parse.low, parse.high, parse.kind) == (2, 64, int)
    assert parse("16") == 16
    for text in ("1", "65", "2.5", "1e1"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse(text)


def test_main_returns_codes_instead_of_exiting(capsys):
    assert main(["--help"]) == 0
    assert main([]) == 2
    assert main(["no-such-command"]) == 2
    assert "invalid choice" in capsys.readouterr().err
    assert main(["inspect", "x.unknown", "--debug"]) == 2
    assert capsys.readouterr().err == "furfit inspect: error: x.unknown: unknown file type .unknown; expected .fts or .fo\n"


CLI_CHILD = textwrap.dedent(
    """
    import sys
    import furfit._cli
    print("ready", flush=True)
    sys.exit(furfit._cli.main(sys.argv[1:]))
    """
)


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["TERM", "INT"])
def test_interrupted_command_exits_cleanly(tmp_path, signum):
    """A real `furfit generate` stopped part-way: 128 + signal (130 for Ctrl-C), one line
    on stderr, no traceback, no output and no partial file."""
    argv = ["generate", "--preset", "rabbit", "--shells", "64", "--size", "1024", "-o", str(tmp_path / "fur.fts")]
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    child = subprocess.Popen([sys.executable, "-c", CLI_CHILD, *argv], cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        assert child.stdout.readline() == b"ready\n"
        time.sleep(1.0)  # into main(): importing JAX or generating
        child.send_signal(signum)
        _, err = child.communicate(timeout=60)
    finally:
        child.kill()
    err = err.decode()
    assert child.returncode == (130 if signum == signal.SIGINT else 128 + signum), err
    assert err.count("\n") == 1 and "no partial output was left" in err and "Traceback" not in err, err
    assert list(tmp_path.iterdir()) == []


# --- what is not a regular file is refused before it is opened (issue 21) ---------------


@pytest.fixture
def fifo(tmp_path):
    def make(name):
        path = tmp_path / name
        os.mkfifo(path)
        return path

    return make


def test_check_readable_refuses_fifos_devices_and_big_files(tmp_path, fifo, monkeypatch):
    with pytest.raises(furfit.InvalidInput, match="is a FIFO"):
        _io.read_bytes(fifo("pipe.fts"))
    with pytest.raises(furfit.InvalidInput, match="/dev/zero is a device"):
        _io.read_bytes("/dev/zero")  # issue 21: was read up to 2 GiB before the limit
    (tmp_path / "big").write_bytes(b"x" * 100)
    monkeypatch.setenv("FURFIT_MAX_FILE_BYTES", "99")
    with pytest.raises(furfit.ResourceLimit, match="100 bytes"):
        _io.check_readable(tmp_path / "big")


@pytest.mark.parametrize(
    "argv",
    [
        ["inspect", "{pipe}.fts"],
        ["fit", "{pipe}.png", "-o", "{tmp}/out"],
        ["fit", "/dev/zero", "-o", "{tmp}/out"],
        ["prepare", "{ball}", "-o", "{tmp}/b.fo", "--type-rule", "image({pipe}.png)=3"],
        ["prepare", "{pipe}.obj", "-o", "{tmp}/b.fo"],
        ["render", "--patch", "{pipe}.fts", "-o", "{tmp}/p.png"],
    ],
    ids=["inspect", "fit", "fit-dev-zero", "type-rule-image", "prepare-mesh", "render-patch"],
)
def test_commands_refuse_fifos_at_once(tmp_path, fifo, capsys, argv):
    import trimesh

    ball = tmp_path / "ball.obj"
    trimesh.creation.icosphere(subdivisions=0).export(ball)
    for suffix in (".fts", ".png", ".obj"):
        fifo("pipe" + suffix)
    argv = [a.format(pipe=tmp_path / "pipe", tmp=tmp_path, ball=ball) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and ("is a FIFO" in err or "is a device" in err), err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ball.obj", "pipe.fts", "pipe.obj", "pipe.png"]


@pytest.mark.parametrize(
    "argv, match",
    [
        (["inspect", "{long}.fts"], "260 bytes long"),
        (["render", "--patch", str(CORPUS_TYPESET), "-o", "{tmp}/{long}.png"], "260 bytes long"),
        (["inspect", "{deep}.fts"], "more than the 4,096"),
        (["fit", "{tmp}/x.png", "-o", "{tmp}/{long}"], "256 bytes long"),
        (["fit", "{tmp}/{long}.png", "-o", "{tmp}/out"], "260 bytes"),
    ],
    ids=["input-name", "output-name", "input-path", "fit-output-folder", "fit-photo"],
)
def test_over_long_names_are_one_line(tmp_path, capsys, argv, match):
    """Issue 21: these were `internal error: OSError: File name too long`."""
    argv = [a.format(long="n" * 256, deep="/".join(["d" * 200] * 21), tmp=tmp_path) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and match in err and "internal error" not in err, err


def test_a_250_character_output_name_is_written(tmp_path, capsys):
    """Issue 21: refused because the temporary `.NAME.XXXXXXXX.part` was too long."""
    out = tmp_path / ("n" * 246 + ".png")
    assert main(["render", "--patch", str(CORPUS_TYPESET), "--size", "16", "-o", str(out)]) == 0
    assert out.stat().st_size > 0 and sorted(p.name for p in tmp_path.iterdir()) == [out.name]
