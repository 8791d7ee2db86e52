"""Output folders never delete a user's files, companion files are committed together,
and hidden temporaries do not pile up (issue 21; docs/errors.md, "Output folders").

``furfit._io.check_output_folder`` is the one policy: ``.``, home, ``/`` and ancestors of
the current folder are always refused; an existing folder without furfit's marker that
holds anything is refused unless ``--force``; the parent is checked before slow work.
"""

from __future__ import annotations

import errno
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import furfit
from furfit import _io
from furfit._cli import main

REPO = Path(__file__).resolve().parents[1]


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith((".part", ".old")))


def _stderr_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    return err


# --- the policy --------------------------------------------------------------------------


@pytest.fixture
def work(tmp_path, monkeypatch):
    """A current folder ``work/cwd`` under a fake home ``work`` (HOME set)."""
    home = tmp_path / "home"
    cwd = home / "cwd"
    cwd.mkdir(parents=True)
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.chdir(cwd)
    return cwd


@pytest.mark.parametrize("name", [".", "CWD", "..", "HOME", "/", "./sub/.."], ids=["dot", "cwd-absolute", "parent", "home", "root", "dot-via-sub"])
@pytest.mark.parametrize("force", [False, True])
def test_dangerous_folders_always_refused(work, name, force):
    (work / "sub").mkdir()
    (work / "keep.txt").write_text("mine")
    path = {"CWD": str(work), "HOME": str(work.parent)}.get(name, name)
    with pytest.raises(furfit.InvalidInput, match="refusing to use .* as the output folder"):
        _io.check_output_folder(path, force=force)
    with pytest.raises(furfit.InvalidInput):
        with _io.atomic_directory(path, force=force):
            pytest.fail("must not be entered")
    assert (work / "keep.txt").read_text() == "mine"
    assert _leftovers(work) == [] and _leftovers(work.parent) == []


def test_foreign_folder_refused_unless_forced(work):
    mine = work / "photos"
    mine.mkdir()
    (mine / "holiday.jpg").write_bytes(b"precious")
    with pytest.raises(furfit.InvalidInput, match=r"photos already holds 1 entry furfit did not write \('holiday.jpg'\).*--force"):
        with _io.atomic_directory(mine) as folder:
            (folder / "fitted.json").write_text("{}")
    assert (mine / "holiday.jpg").read_bytes() == b"precious" and _leftovers(work) == []
    with _io.atomic_directory(mine, force=True) as folder:
        (folder / "fitted.json").write_text("{}")
    assert sorted(p.name for p in mine.iterdir()) == [_io.MARKER, "fitted.json"]
    # now it is furfit's: replaced without --force
    with _io.atomic_directory(mine) as folder:
        (folder / "again.json").write_text("{}")
    assert sorted(p.name for p in mine.iterdir()) == [_io.MARKER, "again.json"] and _leftovers(work) == []


def test_empty_folder_and_new_folder_accepted(work):
    (work / "empty").mkdir()
    for name in ("empty", "new"):
        with _io.atomic_directory(name) as folder:
            (folder / "a").write_text("1")
        assert (work / name / "a").read_text() == "1" and (work / name / _io.MARKER).is_file()


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda w: w / "missing" / "out", "folder .*missing does not exist"),
        (lambda w: w / "file" / "out", "is not a folder"),
        (lambda w: w / "file", "a file of that name exists"),
        (lambda w: w / ("x" * 256), "more than the 255 the system allows"),
        (lambda w: Path("/".join(["d" * 200] * 25)), "more than the 4,096 the system allows"),
    ],
    ids=["missing-parent", "parent-is-file", "target-is-file", "name-too-long", "path-too-long"],
)
def test_unusable_output_folders(work, make, match):
    (work / "file").write_text("x")
    with pytest.raises(furfit.InvalidInput, match=match):
        _io.check_output_folder(make(work))


def test_unwritable_parent_or_folder_found_first(work, monkeypatch):
    """Root ignores permission bits, so the kernel's answer is simulated: os.access says
    no, as it does on a read-only mount."""
    (work / "out").mkdir()
    (work / "out" / _io.MARKER).write_text("")
    real_access = os.access
    for denied, match in ((work, "folder .*cwd is not writable"), (work / "out", "cannot replace folder out: it is not writable")):
        monkeypatch.setattr(_io.os, "access", lambda p, mode, denied=denied: False if Path(p) == denied else real_access(p, mode))
        with pytest.raises(furfit.InvalidInput, match=match):
            _io.check_output_folder("out")


# --- through the commands: refused before any slow work ---------------------------------


def _photo(folder: Path) -> Path:
    from furfit._images import save_png

    rng = np.random.default_rng(0)
    path = folder / "fur.png"
    save_png(path, rng.random((32, 32, 3)))
    return path


@pytest.mark.parametrize("out", [".", "HOME", "photos"])
def test_fit_and_demo_refuse_before_fitting(work, capsys, out):
    photos = work / "photos"
    photos.mkdir()
    photo = _photo(photos)
    target = {"HOME": str(work.parent)}.get(out, out)
    clock = time.perf_counter()
    assert main(["fit", str(photo), "-o", target]) == 2
    assert "output folder" in _stderr_line(capsys)
    assert main(["demo", "--photo", str(photo), "--out", target]) == 2
    assert "output folder" in _stderr_line(capsys)
    assert time.perf_counter() - clock < 30  # JAX imported, nothing fitted
    assert sorted(p.name for p in photos.iterdir()) == ["fur.png"]
    assert _leftovers(work) == [] and _leftovers(work.parent) == []


# --- two processes replacing one folder --------------------------------------------------

SWAPPER = textwrap.dedent(
    """
    import sys
    from furfit import _io
    for i in range(int(sys.argv[2])):
        with _io.atomic_directory(sys.argv[1]) as folder:
            (folder / "n.txt").write_text(sys.argv[3] + str(i))
    """
)


def test_concurrent_atomic_directory_takes_turns(tmp_path):
    target = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    children = [subprocess.Popen([sys.executable, "-c", SWAPPER, str(target), "150", tag], env=env, stderr=subprocess.PIPE) for tag in "ab"]
    errors = [child.communicate(timeout=120)[1].decode() for child in children]
    assert [child.returncode for child in children] == [0, 0], errors
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    assert sorted(p.name for p in target.iterdir()) == [_io.MARKER, "n.txt"]


# --- companion files: all or nothing -----------------------------------------------------


def test_write_files_atomic_writes_all(tmp_path):
    _io.write_files_atomic({tmp_path / "a.fo": "text", tmp_path / "a_skin.png": b"\x89PNG"})
    assert (tmp_path / "a.fo").read_text() == "text" and (tmp_path / "a_skin.png").read_bytes() == b"\x89PNG"
    assert _leftovers(tmp_path) == []


def test_write_files_atomic_restores_when_a_rename_fails(tmp_path, monkeypatch):
    """The second rename fails: the first target gets its previous file back, the
    second never had one and stays absent."""
    (tmp_path / "a").write_text("old a")
    real = os.replace
    calls = []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == 2:
            raise OSError(errno.EIO, "Input/output error")
        return real(src, dst)

    monkeypatch.setattr(_io.os, "replace", replace)
    with pytest.raises(furfit.WriteFailed, match="Input/output error"):
        _io.write_files_atomic({tmp_path / "a": "new a", tmp_path / "b": "new b"})
    assert (tmp_path / "a").read_text() == "old a" and not (tmp_path / "b").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a"]


def test_write_files_atomic_checks_every_target_first(tmp_path):
    with pytest.raises(furfit.InvalidInput, match="does not exist"):
        _io.write_files_atomic({tmp_path / "a": "1", tmp_path / "missing" / "b": "2"})
    assert list(tmp_path.iterdir()) == []


# --- hidden temporaries: short enough, and a killed run's are cleaned --------------------


def test_longest_legal_name_is_written(tmp_path):
    for name in ("n" * 255, "é" * 127 + "x"):  # 255 bytes, ASCII and UTF-8
        _io.write_bytes_atomic(tmp_path / name, b"x")
        assert (tmp_path / name).read_bytes() == b"x"
        with _io.atomic_directory(tmp_path / (name[:-1] + "d")) as folder:
            (folder / "f").write_text("1")
    assert _leftovers(tmp_path) == []


def test_over_long_names_are_invalid_input(tmp_path):
    with pytest.raises(furfit.InvalidInput, match="256 bytes long"):
        _io.write_bytes_atomic(tmp_path / ("n" * 256), b"x")
    with pytest.raises(furfit.InvalidInput, match="256 bytes long"):
        _io.read_bytes(tmp_path / ("n" * 256))
    with pytest.raises(furfit.InvalidInput, match="more than the 4,096"):
        _io.read_bytes("/".join(["d" * 100] * 50))


KILLED = textwrap.dedent(
    """
    import os, sys
    from furfit import _io
    with _io.atomic_write(sys.argv[1]) as handle:
        handle.write(b"half")
        os.kill(os.getpid(), 9)
    """
)


def test_a_killed_runs_temporaries_are_removed_by_a_later_write(tmp_path):
    target = tmp_path / "out.png"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    assert subprocess.run([sys.executable, "-c", KILLED, str(target)], env=env).returncode == -9
    (stale,) = _leftovers(tmp_path)
    old = tmp_path / ".out.png.abcd1234.part"  # an older furfit's: no pid recorded
    old.write_bytes(b"x")
    _io.write_bytes_atomic(target, b"new")  # too recent: kept
    assert _leftovers(tmp_path) == sorted([stale, old.name])
    hour_ago = time.time() - 3600
    for name in (stale, old.name):
        os.utime(tmp_path / name, (hour_ago, hour_ago))
    live = tmp_path / f".out.png.abcdefgh.{os.getppid()}.part"  # a running process's: kept
    users = tmp_path / ".out.png.my-notes.part"  # not a name furfit makes: kept
    for path in (live, users):
        path.write_bytes(b"keep")
        os.utime(path, (hour_ago, hour_ago))
    _io.write_bytes_atomic(target, b"newer")
    assert _leftovers(tmp_path) == sorted([live.name, users.name]) and target.read_bytes() == b"newer"
