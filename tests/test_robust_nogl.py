"""No OpenGL (issue 9): with ``FURFIT_NO_GL=1`` every command that needs a GL context
prints one line naming the cause (the variable, not a missing Mesa: issue 21) and exits 2, writing nothing; the commands that
need no GL keep working. Commands are run in-process through ``furfit._cli.main``."""

from __future__ import annotations

import contextlib
import io

import pytest
import trimesh
from make_fuzz_corpus import CORPUS

from furfit._cli import build_parser, main

_CHOICES = build_parser()._subparsers._group_actions[0].choices
COMMANDS = set(_CHOICES) | {f"bench {name}" for name in (_CHOICES["bench"]._subparsers._group_actions[0].choices if "bench" in _CHOICES else ())}
TYPESET = CORPUS / "typeset-valid.fts"  # 2 shells of 32x32: cheap to load and render


def _main(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    from furfit.model import prepare_mesh, save_fo

    path = tmp_path_factory.mktemp("nogl") / "ball.fo"
    save_fo(prepare_mesh(trimesh.creation.icosphere(subdivisions=1))[0], path)
    return path


@pytest.fixture
def no_gl(monkeypatch, tmp_path):
    monkeypatch.setenv("FURFIT_NO_GL", "1")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    return tmp_path


def _needs(argv):
    command = " ".join(argv[:2]) if argv[0] == "bench" else argv[0]
    if command not in COMMANDS:
        pytest.skip(f"`furfit {command}` is not in this checkout yet")


GL_CASES = {
    "render-patch": ["render", "--patch", TYPESET, "--size", "32", "-o", "{out}/patch.png"],
    "render-model": ["render", "{model}", "--types", TYPESET, "--size", "32x24", "-o", "{out}/model.png"],
    "inspect-sheet": ["inspect", "{model}", "--sheet", "{out}/sheet.png"],
    "bench-viewer": ["bench", "viewer", "--json"],
    "view": ["view", "{model}", "--types", TYPESET],
    "demo": ["demo", "--out", "{out}/demo", "--frames", "2", "--size", "32x24", "--no-window"],
}


@pytest.mark.parametrize("case", sorted(GL_CASES))
def test_gl_commands_say_what_to_install(no_gl, model, case):
    argv = [str(a).format(out=no_gl, model=model) for a in GL_CASES[case]]
    _needs(argv)
    code, out, err = _main(argv)
    if "not built yet" in err:
        pytest.skip(f"`furfit {' '.join(argv[:2])}` is not built yet")
    assert code == 2, (code, err)
    assert err.count("\n") == 1 and "Traceback" not in err, err
    if case == "view":  # no display either: it must say what to use instead
        assert "render" in err or "install" in err, err
    else:
        assert "unset FURFIT_NO_GL" in err and "OpenGL" in err and "Mesa" not in err, err
    assert out == "" and list(no_gl.iterdir()) == []


def test_no_gl_hint_names_the_cause(monkeypatch):
    import furfit

    monkeypatch.delenv("FURFIT_NO_GL", raising=False)
    assert "Mesa" in furfit.NoGLContext("no EGL").hint
    monkeypatch.setenv("FURFIT_NO_GL", "1")
    assert furfit.NoGLContext("disabled").hint == "unset FURFIT_NO_GL to use OpenGL"
    assert furfit.NoGLContext("no window", hint="use render").hint == "use render"


@pytest.mark.parametrize("case", ["render-patch", "demo"])
def test_gl_commands_fail_before_slow_work(no_gl, model, case):
    """No GL must be found before the slow work (loading, fitting, generating), so the
    message comes back in seconds, not after a fit."""
    import time

    argv = [str(a).format(out=no_gl, model=model) for a in GL_CASES[case]]
    _needs(argv)
    start = time.perf_counter()
    code, _, err = _main(argv)
    assert code == 2 and "OpenGL" in err, err
    assert time.perf_counter() - start < 5.0, f"`furfit {argv[0]}` took {time.perf_counter() - start:.1f} s to find there is no GL"


def test_commands_without_gl_keep_working(no_gl, model):
    _needs(["inspect"])
    code, out, err = _main(["inspect", TYPESET, "--json"])
    assert code == 0 and '"hairs_placed"' in out, err
    code, out, err = _main(["inspect", TYPESET, "--sheet", no_gl / "sheet.png"])
    assert code == 0 and (no_gl / "sheet.png").stat().st_size > 0, err  # the contact sheet is drawn without GL
    code, out, err = _main(["inspect", model, "--json"])
    assert code == 0 and '"vertices"' in out, err


def test_prepare_without_gl(no_gl):
    _needs(["prepare"])
    (no_gl / "box.obj").write_text(trimesh.exchange.obj.export_obj(trimesh.creation.box()))
    code, out, err = _main(["prepare", no_gl / "box.obj", "-o", no_gl / "box.fo", "--json"])
    assert code == 0 and (no_gl / "box.fo").exists(), err


def test_generate_without_gl(no_gl):
    _needs(["generate"])
    argv = ["generate", "--density", "0.5", "--thickness", "0.5", "--curliness", "0.5", "--shells", "2", "--size", "32", "--fin-height", "2", "--max-hairs", "20"]
    code, out, err = _main([*argv, "-o", no_gl / "fur.fts", "--json"])
    assert code == 0 and (no_gl / "fur.fts").exists(), err


@pytest.mark.parametrize("cwd_writable", [True, False])
def test_view_hint_writes_here_not_beside_the_model(no_gl, model, monkeypatch, tmp_path_factory, cwd_writable):
    """Issue 21: `view ../shared/…/bunny.obj` suggested writing into the (read-only) data
    folder; the hint now names the current folder, or the temp folder if that is not
    writable."""
    import os
    import tempfile

    from furfit._cli import _view

    here = tmp_path_factory.mktemp("here")
    monkeypatch.chdir(here)
    if not cwd_writable:  # root ignores permission bits: os.access answers as on a read-only mount
        monkeypatch.setattr(_view.os, "access", lambda path, mode: path != ".")
    code, out, err = _main(["view", model, "--types", TYPESET])
    assert code == 2 and err.count("\n") == 1, err
    where = "" if cwd_writable else os.path.join(tempfile.gettempdir(), "")
    assert f"--gif {where}ball.gif -o {where}ball.png" in err, err
    assert str(model.parent / "ball.png") not in err
