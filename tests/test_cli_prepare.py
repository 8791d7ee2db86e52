"""``furfit prepare``, ``furfit inspect MODEL.fo [--sheet]`` and ``furfit bench prepare``:
JSON fields, rules, one-line errors with exit 2 and nothing written, the checkerboard
sheet (headless GL) and NoGLContext without GL."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from furfit._cli import main
from furfit._cli import _prepare
from furfit._cli._common import FurfitArgumentParser, run_command
from furfit.model import ByDistance, ByHeight, ByRegion, Painted, load_fo


def run_json(capsys, *argv):
    code = main([*argv, "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err
    return json.loads(out)


@pytest.fixture(scope="module")
def ball_obj(tmp_path_factory):
    path = tmp_path_factory.mktemp("mesh") / "ball.obj"
    trimesh.creation.icosphere(subdivisions=2).export(path)
    return path


def test_prepare_writes_a_model_and_reports(capsys, tmp_path, ball_obj):
    out = tmp_path / "ball.fo"
    result = run_json(capsys, "prepare", str(ball_obj), "-o", str(out), "--scale", "3", "--length", "0.07", "--type-rule", "z<-0.5=0", "--type-rule", "near(0,0,1,0.3)=3")
    for key in ("vertices", "faces", "tex_coords", "fin_edges", "repairs", "seconds", "boundary_edges"):
        assert key in result
    assert result["vertices"] == 162 and result["faces"] == 320 and result["repairs"] == []
    model = load_fo(out)
    assert model.face_count == 320 and len(model.tex_coords) == result["tex_coords"]
    np.testing.assert_allclose(model.length, 0.07, rtol=1e-6)
    z = model.positions[:, 2].astype(np.float64)
    near_top = np.linalg.norm(model.positions - [0, 0, 1], axis=1) <= 0.3
    np.testing.assert_array_equal(model.fur_type, np.where(near_top, 3, np.where(z <= -0.5, 0, 1)))
    assert result["fur_types"]["bald"] == pytest.approx((model.fur_type == 0).mean(), abs=1e-6)
    assert model.tex_coords[:, 2:].max() <= 3.0 + 1e-5


def test_prepare_creature_and_inspect(capsys, tmp_path):
    out = tmp_path / "creature.fo"
    result = run_json(capsys, "prepare", "--creature", "-o", str(out))
    assert result["whiskers"] == 6 and (tmp_path / "creature_skin.png").exists()
    info = run_json(capsys, "inspect", str(out))
    assert info["faces"] == result["faces"] and info["vertices"] == result["vertices"]
    assert set(info["fur_types"]) == {"bald", "type1", "type2", "type3"}
    assert sum(info["fur_types"].values()) == pytest.approx(1.0, abs=1e-5)
    assert info["skin_loaded"] and info["format_version"] == 1 and info["boundary_edges"] == 0
    assert len(info["bounds"]) == 2 and info["bounds"][0][1] < info["bounds"][1][1]


def test_rules_parse_into_model_rules():
    assert _prepare.parse_rule("y<0.1=0") == ByHeight(0.0, high=0.1, axis="y")
    assert _prepare.parse_rule("x > -2e-1 = 2") == ByHeight(2.0, low=-0.2, axis="x")
    assert _prepare.parse_rule("near(0, 1.5, 0, .2)=0") == ByDistance(0.0, point=(0.0, 1.5, 0.0), radius=0.2)
    assert _prepare.parse_rule("box(0,0,0,1,1,1)=3") == ByRegion(3.0, lower=(0.0, 0.0, 0.0), upper=(1.0, 1.0, 1.0))
    assert _prepare.parse_rule("all=2") == 2.0
    assert _prepare.parse_rule("image(paint.png)=3") == Painted("paint.png", low=0.0, high=3.0)


@pytest.mark.parametrize("rule", ["y<0.1", "q<1=0", "near(0,0,0)=1", "y<0.1=nan", "box(1,2)=3", "=3"])
def test_bad_rules_exit_2_with_one_line(capsys, tmp_path, ball_obj, rule):
    out = tmp_path / "x.fo"
    code = main(["prepare", str(ball_obj), "-o", str(out), "--type-rule", rule])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and "rule" in err
    assert not out.exists()


def test_bad_inputs_exit_2_and_write_nothing(capsys, tmp_path, ball_obj):
    nan_obj = tmp_path / "nan.obj"
    nan_obj.write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    empty = tmp_path / "empty.obj"
    empty.write_text("")
    out = tmp_path / "out.fo"
    cases = [
        ["prepare", str(nan_obj), "-o", str(out)],
        ["prepare", str(empty), "-o", str(out)],
        ["prepare", str(tmp_path / "absent.obj"), "-o", str(out)],
        ["prepare", "-o", str(out)],
        ["prepare", str(ball_obj), "--creature", "-o", str(out)],
        ["prepare", str(ball_obj), "-o", str(tmp_path / "out.obj")],
        ["prepare", str(ball_obj), "-o", str(tmp_path / "no" / "out.fo")],
        ["prepare", str(ball_obj), "-o", str(out), "--scale", "0"],
        ["prepare", str(ball_obj), "-o", str(out), "--type-rule", "image(absent.png)=3"],
    ]
    for argv in cases:
        code = main(argv)
        err = capsys.readouterr().err
        assert code == 2, argv
        assert len(err.strip().splitlines()) == 1, (argv, err)
        assert not out.exists() and not (tmp_path / "out.obj").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.obj", "nan.obj"]


def test_inspect_bad_model_exits_2(capsys, tmp_path):
    bad = tmp_path / "bad.fo"
    bad.write_text("v 0 0 0 0 0 1 0.1 1\np 1/1 2/2 3/3\n")
    assert main(["inspect", str(bad)]) == 2
    assert "bad.fo" in capsys.readouterr().err


def test_sheet_renders_the_fur_coordinates_as_a_checkerboard(gl_ctx):
    from furfit.model import demo_creature

    model = demo_creature()
    image = _prepare.render_checker(model, size=(96, 72), ctx=gl_ctx)
    assert image.shape == (72, 96, 3) and image.dtype == np.float32
    covered = (image < 0.99).any(axis=2)
    assert 0.15 < covered.mean() < 0.9  # the model fills part of the frame, background white
    grey = image.mean(axis=2)[covered]
    assert (grey < 0.2).mean() > 0.1 and (grey > 0.5).mean() > 0.1  # dark and light checks
    # halving the checks changes the picture, the silhouette stays
    coarse = _prepare.render_checker(model, size=(96, 72), checks=1.0, ctx=gl_ctx)
    np.testing.assert_array_equal((coarse < 0.99).any(axis=2), covered)
    assert np.abs(coarse - image).mean() > 0.02


def test_inspect_sheet_writes_a_png(capsys, tmp_path, gl_ctx):
    from furfit.model import demo_creature, save_fo

    save_fo(demo_creature(), tmp_path / "c.fo")
    info = run_json(capsys, "inspect", str(tmp_path / "c.fo"), "--sheet", str(tmp_path / "sheet.png"))
    assert info["sheet"] == str(tmp_path / "sheet.png")
    from furfit._images import load_image

    assert load_image(tmp_path / "sheet.png").shape == (480, 640, 3)


def test_inspect_sheet_without_gl_is_one_line(capsys, tmp_path, monkeypatch):
    from furfit.model import demo_creature, save_fo

    save_fo(demo_creature(), tmp_path / "c.fo")
    monkeypatch.setenv("FURFIT_NO_GL", "1")
    assert main(["inspect", str(tmp_path / "c.fo"), "--sheet", str(tmp_path / "sheet.png")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "OpenGL" in err
    assert not (tmp_path / "sheet.png").exists()


def _bench(argv):
    parser = FurfitArgumentParser(prog="furfit")
    commands = parser.add_subparsers(dest="command", parser_class=FurfitArgumentParser)
    benches = commands.add_parser("bench").add_subparsers(dest="bench", parser_class=FurfitArgumentParser)
    _prepare.add_bench(benches)
    return run_command(parser.parse_args(["bench", "prepare", *argv]))


def test_bench_prepare_json_rows(capsys, tmp_path):
    code = _bench(["--json", "--max-faces", "1300", "--repeats", "1", "--bunny", str(tmp_path / "absent.obj")])
    out = capsys.readouterr().out
    assert code == 0
    result = json.loads(out)
    names = [row["name"] for row in result["rows"]]
    assert names[:4] == ["sphere", "torus", "knot", "rabbit (demo creature)"] and names[4] == "icosphere 1,280"
    for row in result["rows"]:
        assert set(("name", "faces", "seconds", "thesis_seconds")) <= set(row) and row["seconds"] > 0
    thesis = {row["name"]: row["thesis_seconds"] for row in result["rows"]}
    assert thesis["sphere"] == pytest.approx(0.686e-3) and thesis["icosphere 1,280"] is None
    faces = {row["name"]: row["faces"] for row in result["rows"]}
    assert faces["torus"] == 432 and faces["knot"] == 2000


def test_prepare_keeps_a_textured_mesh_skin(capsys, tmp_path):
    from PIL import Image

    mesh = trimesh.creation.box()
    uv = np.random.default_rng(0).random((len(mesh.vertices), 2))
    pixels = (np.arange(16 * 16 * 3) % 251).astype(np.uint8).reshape(16, 16, 3)
    mesh.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(pixels))
    mesh.export(tmp_path / "box.glb")
    result = run_json(capsys, "prepare", str(tmp_path / "box.glb"), "-o", str(tmp_path / "box.fo"))
    assert result["skin_texture"] == "box_skin.png"
    model = load_fo(tmp_path / "box.fo")
    np.testing.assert_array_equal(model.skin_image, pixels)


def _fsync_fails_on(monkeypatch, name_part):
    """os.fsync raises ENOSPC ("disk full") while the staged file whose name holds
    ``name_part`` is written."""
    import errno
    import os

    from furfit import _io

    real = os.fsync

    def fsync(fd):
        if name_part in os.readlink(f"/proc/self/fd/{fd}"):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fd)

    monkeypatch.setattr(_io.os, "fsync", fsync)


@pytest.mark.parametrize("failing", [".m.fo.", ".m_skin.png."], ids=["fo", "skin"])
def test_prepare_skin_and_fo_are_committed_together(capsys, tmp_path, monkeypatch, failing):
    """A full disk while either file of a textured mesh is staged: both old files stay."""
    from PIL import Image

    mesh = trimesh.creation.box()
    mesh.visual = trimesh.visual.TextureVisuals(uv=np.random.default_rng(0).random((len(mesh.vertices), 2)), image=Image.new("RGB", (8, 8), (200, 10, 10)))
    mesh.export(tmp_path / "m.glb")
    (tmp_path / "m.fo").write_text("old fo")
    (tmp_path / "m_skin.png").write_bytes(b"old skin")
    _fsync_fails_on(monkeypatch, failing)
    assert main(["prepare", str(tmp_path / "m.glb"), "-o", str(tmp_path / "m.fo")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "No space left on device" in err
    assert (tmp_path / "m.fo").read_text() == "old fo" and (tmp_path / "m_skin.png").read_bytes() == b"old skin"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.fo", "m.glb", "m_skin.png"]


def test_prepare_creature_into_a_folder_or_full_disk_leaves_no_skin(capsys, tmp_path, monkeypatch):
    (tmp_path / "x.fo").mkdir()
    assert main(["prepare", "--creature", "-o", str(tmp_path / "x.fo")]) == 2
    assert "it is a folder" in capsys.readouterr().err
    _fsync_fails_on(monkeypatch, ".c.fo.")
    assert main(["prepare", "--creature", "-o", str(tmp_path / "c.fo")]) == 2
    assert "No space left on device" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.fo"]
