"""Skinned models on the command line (issue 19): ``furfit prepare MODEL.glb``, ``furfit
render MODEL.fo --animation NAME --frames N --gif``, the bench's animation row, and the bad
inputs (one line, exit 2, nothing written)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image, ImageSequence

from furfit._cli import _render, _view, main
from furfit.model import animated_creature, load_fo, save_fo
from _gl_helpers import synthetic_typeset
from _gltf_helpers import edit_glb, rod_glb, rod_mesh

CREATURE_GLB = Path(__file__).resolve().parent.parent / "data" / "creature.glb"


def run(capsys, *argv):
    code = main([*argv, "--json"])
    out, err = capsys.readouterr()
    return code, (json.loads(out) if code == 0 else None), err


@pytest.fixture(scope="module")
def creature_fo(tmp_path_factory):
    path = tmp_path_factory.mktemp("creature") / "creature.fo"
    save_fo(animated_creature(), path)
    return path


def test_prepare_a_skinned_glb_keeps_its_skeleton(capsys, tmp_path):
    out = tmp_path / "creature.fo"
    code, result, err = run(capsys, "prepare", str(CREATURE_GLB), "-o", str(out), "--length", "0.05")
    assert code == 0, err
    assert result["skeleton"] == "6 joints; animations: breathe (2 s), ear_twitch (1 s), hop (1 s)" and result["notes"] == []
    model = load_fo(out)
    assert model.rig is not None and [a.name for a in model.rig.animations] == ["breathe", "ear_twitch", "hop"]
    code, info, _ = run(capsys, "inspect", str(out))
    assert info["skeleton"] == result["skeleton"]


def test_prepare_the_animated_creature(capsys, tmp_path):
    out = tmp_path / "creature.fo"
    code, result, err = run(capsys, "prepare", "--creature", "--animated", "-o", str(out))
    assert code == 0, err
    assert result["whiskers"] == 6 and result["skeleton"].startswith("6 joints")
    assert load_fo(out).rig.names == animated_creature().rig.names
    code, _, err = run(capsys, "prepare", str(CREATURE_GLB), "--animated", "-o", str(tmp_path / "x.fo"))
    assert code == 2 and "--animated applies to --creature" in err


def test_prepare_a_static_glb_says_so(capsys, tmp_path):
    path = tmp_path / "ball.glb"
    trimesh.creation.icosphere(subdivisions=2).export(path)
    code, result, err = run(capsys, "prepare", str(path), "-o", str(tmp_path / "ball.fo"))
    assert code == 0, err
    assert result["skeleton"] == "none (a static mesh)" and result["notes"] == ["ball.glb has no skin: prepared as a static mesh"]


@pytest.mark.parametrize("make, message", [
    (lambda: CREATURE_GLB.read_bytes()[:500], "not a glTF/GLB file pygltflib can read"),
    (lambda: CREATURE_GLB.read_bytes()[:-3000], "truncated"),
    (lambda: b"solid nonsense\n", "not a glTF/GLB file"),
    (lambda: edit_glb(rod_glb(), WEIGHTS_0=np.full((len(rod_mesh()[0]), 4), np.nan, np.float32)), "joint weights are NaN"),
])  # fmt: skip
def test_bad_glb_exits_2_with_one_line_and_writes_nothing(capsys, tmp_path, make, message):
    path = tmp_path / "bad.glb"
    path.write_bytes(make())
    out = tmp_path / "bad.fo"
    code, _, err = run(capsys, "prepare", str(path), "-o", str(out))
    assert code == 2 and message in err and err.count("\n") == 1
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["bad.glb"]


def test_render_an_animation_as_a_gif(capsys, tmp_path, fake_fts, creature_fo):
    out, gif = tmp_path / "hop.png", tmp_path / "hop.gif"
    code, result, err = run(capsys, "render", str(creature_fo), "--types", str(fake_fts), "--animation", "hop", "--frames", "4",
                            "--fps", "10", "--gif", str(gif), "--size", "96x72", "-o", str(out))  # fmt: skip
    assert code == 0, err
    assert result["animation"] == "hop" and result["frames"] == 4
    with Image.open(gif) as image:
        frames = [np.asarray(frame.convert("RGB"), np.float64) for frame in ImageSequence.Iterator(image)]
    assert len(frames) == 4
    assert np.abs(frames[3] - frames[0]).mean() > 1.0  # at 0.3 s the creature has left the ground


def test_render_refuses_a_missing_animation_listing_those_there(capsys, tmp_path, fake_fts, creature_fo):
    out = tmp_path / "x.png"
    code, _, err = run(capsys, "render", str(creature_fo), "--types", str(fake_fts), "--animation", "jump", "-o", str(out))
    assert code == 2 and "no animation 'jump'; the model has 'breathe', 'ear_twitch', 'hop'" in err and not out.exists()
    static = tmp_path / "static.fo"
    save_fo(animated_creature().replace(rig=None), static)
    code, _, err = run(capsys, "render", str(static), "--types", str(fake_fts), "--animation", "hop", "-o", str(out))
    assert code == 2 and "no skeleton" in err and not out.exists()


def test_bench_viewer_animation_row(monkeypatch, capsys):
    monkeypatch.setattr(_view, "SIZES", ((48, 32),))
    monkeypatch.setattr(_view, "_bench_models", lambda bunny: iter([("demo creature", animated_creature(), "hop")]))
    monkeypatch.setattr(_view, "_bench_typesets", lambda paths: [synthetic_typeset(shells=6, size=32, seed=s) for s in range(3)])
    code, result, err = run(capsys, "bench", "viewer", "--frames", "2", "--rounds", "1")
    assert code == 0, err
    (row,) = result["rows"]
    assert row["animation"] == "hop" and row["size"] == "48x32" and row["lod"] == "on" and row["fps"] > 0
    assert result["target_met"]["creature"] is None  # the target is the unanimated row's
