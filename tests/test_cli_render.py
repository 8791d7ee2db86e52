"""``furfit render`` and ``furfit bench viewer``, through their own parsers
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
    try:
        args = parser.parse_args(argv)
    except SystemExit as exit_info:  # argparse: one line, exit 2
        return exit_info.code
    return run_command(args)


@pytest.fixture
def fake_model(tmp_path, monkeypatch):
    """A .fo path whose loading returns a synthetic sphere (the .fo reader is issue 3's)."""
    from _gl_helpers import synthetic_model

    path = tmp_path / "m.fo"
    path.write_text("placeholder")
    monkeypatch.setattr(_render, "load_model", lambda p: synthetic_model(subdivisions=1))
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


def test_render_model_per_pixel_lighting(fake_model, fake_fts, tmp_path, capsys):
    images = {}
    for flags in ([], ["--per-pixel"]):
        out = tmp_path / f"m{len(flags)}.png"
        assert cli(["render", str(fake_model), "--types", str(fake_fts), "--size", "64x48", *flags, "-o", str(out), "--json"]) == 0
        images[json.loads(capsys.readouterr().out)["lighting"]] = np.asarray(Image.open(out), np.float64)
    assert set(images) == {"vertex", "pixel"}
    assert 0 < np.abs(images["vertex"] - images["pixel"]).mean() < 10  # the same fur, shaded differently


def test_render_model_viewer_options(fake_model, fake_fts, tmp_path, capsys):
    """Issue 19's renderer options reach the renderer: level of detail, MSAA with
    alpha-to-coverage, eq. 2.5 (Banks) for fur over fur, the shadow map; a bad sample count
    is refused."""
    images = {}
    for flags in ([], ["--lod", "off", "--msaa", "4", "--self-shadow", "banks", "--shadows"]):
        out = tmp_path / f"o{len(flags)}.png"
        assert cli(["render", str(fake_model), "--types", str(fake_fts), "--size", "64x48", *flags, "-o", str(out), "--json"]) == 0
        result = json.loads(capsys.readouterr().out)
        images[result["self_shadow"]] = np.asarray(Image.open(out), np.float64)
        assert (result["lod"], result["msaa"], result["shadows"]) == (("off", 4, True) if flags else ("on", 0, False))
    assert np.abs(images["banks"] - images["eq3.4"]).mean() > 0.1
    assert cli(["render", str(fake_model), "--types", str(fake_fts), "--msaa", "3", "-o", str(tmp_path / "x.png")]) == 2
    assert "msaa" in capsys.readouterr().err and not (tmp_path / "x.png").exists()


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


@pytest.mark.parametrize("what", ["patch", "model"])
def test_render_without_gl_is_one_line_exit_2(fake_fts, fake_model, tmp_path, capsys, monkeypatch, what):
    monkeypatch.setenv("FURFIT_NO_GL", "1")
    out = tmp_path / "out.png"
    source = ["--patch", str(fake_fts)] if what == "patch" else [str(fake_model), "--types", str(fake_fts)]
    assert cli(["render", *source, "--size", "16", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "OpenGL" in err[0]
    assert not out.exists()


def test_render_size_parser_rejects_garbage(tmp_path, capsys):
    assert cli(["render", "--patch", "x.fts", "--size", "0x5", "-o", str(tmp_path / "o.png")]) == 2
    assert "size" in capsys.readouterr().err


def test_render_model_png_gif_json(fake_model, fake_fts, tmp_path, capsys):
    out, gif = tmp_path / "m.png", tmp_path / "m.gif"
    code = cli(["render", str(fake_model), "--types", str(fake_fts), str(fake_fts), "--size", "64x48", "--camera", "40,10,3",
                "--light", "5,8,10", "--wind", "0.5,0,0", "--frames", "3", "--gif", str(gif), "-o", str(out), "--json"])  # fmt: skip
    assert code == 0
    result = json.loads(capsys.readouterr().out)
    assert result["frames"] == 3 and result["types"] == 2 and result["faces"] == 80 and result["fins"] > 0
    assert np.asarray(Image.open(out)).shape == (48, 64, 3)
    with Image.open(gif) as animation:
        assert animation.n_frames == 3
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".part")]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--view", "0,0,1"], "--patch"),
        (["--types"], "expected at least one"),
        (["--camera", "0,0,0"], "distance"),
        (["--gif", "x.png"], ".gif"),
        (["--soft"], "--patch"),
    ],
)
def test_render_model_bad_arguments(fake_model, fake_fts, tmp_path, capsys, argv, message):
    out = tmp_path / "m.png"
    types = [] if argv == ["--types"] else ["--types", str(fake_fts)]
    assert cli(["render", str(fake_model), *types, "-o", str(out), *argv]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_bench_viewer_rows(monkeypatch, capsys):
    from _gl_helpers import synthetic_model

    monkeypatch.setattr(_view, "SIZES", ((48, 32),))
    monkeypatch.setattr(_view, "_bench_models", lambda bunny: iter([("sphere", synthetic_model(subdivisions=1), None)]))
    monkeypatch.setattr(_view, "_bench_typesets", lambda paths: [synthetic_typeset(shells=6, size=32, seed=s) for s in range(3)])
    assert cli(["bench", "viewer", "--frames", "2", "--rounds", "1", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["renderer"] and result["target_met"] == {"creature": None, "bunny": None}
    rows = result["rows"]
    # The default (LOD on), LOD off and on at three distances, MSAA 4x, shadows (issue 19's columns).
    assert [(r["lod"], r["distance"], r["msaa"], r["shadows"]) for r in rows] == [
        ("on", 1.0, 0, "off"), ("off", 1.0, 0, "off"), ("off", 2.0, 0, "off"), ("on", 2.0, 0, "off"),
        ("off", 4.0, 0, "off"), ("on", 4.0, 0, "off"), ("on", 1.0, 4, "off"), ("on", 1.0, 0, "on")]  # fmt: skip
    for row in rows:
        assert row["model"] == "sphere" and row["size"] == "48x32" and row["faces"] == 80
        assert row["animation"] == "none"
        assert row["fps"] > 0 and row["floor_fps"] > 0 and row["share"] == row["fps"] / row["floor_fps"]
        assert row["types"] == 3 and row["lighting"] == "vertex"
    assert cli(["bench", "viewer", "--frames", "2", "--rounds", "1", "--per-pixel", "--quick", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["rows"][0]["lighting"] == "pixel"


@pytest.mark.parametrize("suffix, fmt", [(".png", "PNG"), (".jpg", "JPEG"), (".JPEG", "JPEG"), (".webp", "WEBP")])
def test_render_output_format_follows_the_extension(fake_fts, tmp_path, suffix, fmt):
    out = tmp_path / f"patch{suffix}"
    assert cli(["render", "--patch", str(fake_fts), "--size", "16", "-o", str(out)]) == 0
    with Image.open(out) as image:
        assert image.format == fmt and image.size == (16, 16)


@pytest.mark.parametrize("name", ["patch.bmp", "patch", "patch.png.txt"])
def test_render_refuses_unknown_extensions_first(fake_fts, tmp_path, capsys, monkeypatch, name):
    monkeypatch.setattr(_render, "_patch_view", lambda args: pytest.fail("checked before any work"))
    assert cli(["render", "--patch", str(fake_fts), "-o", str(tmp_path / name)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "the format follows the extension" in err and name in err
    assert list(p.name for p in tmp_path.iterdir()) == ["a.fts"]


def test_render_png_and_gif_are_committed_together(fake_model, fake_fts, tmp_path, capsys, monkeypatch):
    """Ctrl-C while the GIF is encoded (issue 21): the old PNG and GIF both stay."""
    out, gif = tmp_path / "m.png", tmp_path / "m.gif"
    out.write_bytes(b"old png")
    gif.write_bytes(b"old gif")
    encode = _render.encode_images

    def interrupted_gif(images, **kwargs):
        if kwargs.get("gif"):
            raise KeyboardInterrupt
        return encode(images, **kwargs)

    monkeypatch.setattr(_render, "encode_images", interrupted_gif)
    assert cli(["render", str(fake_model), "--types", str(fake_fts), "--size", "32x24", "--frames", "2", "--gif", str(gif), "-o", str(out)]) == 130
    assert out.read_bytes() == b"old png" and gif.read_bytes() == b"old gif"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.fts", "m.fo", "m.gif", "m.png"]


@pytest.mark.parametrize("camera", ["0,0,1e300", "0,0,10001", "0,0,-1"])
def test_render_camera_distance_out_of_range_is_one_line(fake_model, fake_fts, tmp_path, capsys, camera):
    assert cli(["render", str(fake_model), "--types", str(fake_fts), "--size", "16", "--camera", camera, "-o", str(tmp_path / "m.png")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--camera distance must be in (0, 10000]" in err
