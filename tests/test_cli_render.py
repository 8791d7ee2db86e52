"""``furfit render`` and ``furfit view``/``bench viewer`` parsing, through their own parsers
(so these tests do not depend on the other subcommands' modules)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from furfit._cli import _render, _view
from furfit._cli._common import FurfitArgumentParser, run_command
from _gl_helpers import synthetic_typeset


def cli(argv):
    parser = FurfitArgumentParser(prog="furfit")
    subparsers = parser.add_subparsers(dest="command", parser_class=FurfitArgumentParser)
    _render.add_parser(subparsers)
    _view.add_parser(subparsers)
    bench = subparsers.add_parser("bench").add_subparsers(dest="bench", parser_class=FurfitArgumentParser)
    _view.add_bench(bench)
    return run_command(parser.parse_args(argv))


@pytest.fixture
def fake_fts(tmp_path, monkeypatch):
    """A .fts path whose loading returns a synthetic type set (the generator is issue 2's)."""
    path = tmp_path / "a.fts"
    path.write_bytes(b"placeholder")
    typeset = synthetic_typeset(shells=6, size=32, hairs=30)
    monkeypatch.setattr(_render, "load_typeset", lambda p: typeset)
    return path


def test_render_patch_writes_png_and_json(fake_fts, tmp_path, capsys):
    out = tmp_path / "patch.png"
    code = cli(["render", "--patch", str(fake_fts), "--size", "40x24", "--scale", "2", "--length", "8",
                "--view", "0,-0.5,1", "--wind", "0.3,0,0", "-o", str(out), "--json"])  # fmt: skip
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert result["width"] == 40 and result["height"] == 24 and result["output"] == str(out)
    image = np.asarray(Image.open(out))
    assert image.shape == (24, 40, 3) and image.std() > 2
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".part")]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--view", "0,0,-1"], "z > 0"),
        (["--view", "1,0,0.01"], "1.4"),
        (["--light", "0,0,0"], "zero"),
        (["--frames", "3"], "frames"),
        (["--camera", "1,2,3"], "camera"),
    ],
)
def test_render_patch_bad_arguments_write_nothing(fake_fts, tmp_path, capsys, argv, message):
    out = tmp_path / "patch.png"
    assert cli(["render", "--patch", str(fake_fts), "--size", "16", "-o", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_render_patch_without_gl_is_one_line_exit_2(fake_fts, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("FURFIT_NO_GL", "1")
    out = tmp_path / "patch.png"
    assert cli(["render", "--patch", str(fake_fts), "--size", "16", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "OpenGL" in err[0]
    assert not out.exists()


def test_render_size_parser_rejects_garbage(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli(["render", "--patch", "x.fts", "--size", "0x5", "-o", str(tmp_path / "o.png")])
    assert exit_info.value.code == 2
