"""The .fo file (thesis ch. 4.3.1): exact round trip, the thesis's line formats, a thesis
reader that skips unknown lines still loading our files, and every way a file can be bad
(each a CorruptFile naming the line)."""

from __future__ import annotations

import os
import re

import numpy as np
import pytest
import trimesh

from furfit import CorruptFile, InvalidInput, ResourceLimit, UnsupportedVersion
from furfit.model import WHISKER_DTYPE, load_fo, prepare_mesh, read_fo, save_fo
from furfit.model._fo import fo_text

FIELDS = ("positions", "normals", "length", "fur_type", "direction", "mass", "tex_coords", "faces", "face_tex", "edges", "whiskers")


@pytest.fixture(scope="module")
def model():
    mesh = trimesh.creation.torus(1.0, 0.35, major_sections=12, minor_sections=6)
    prepared, _ = prepare_mesh(
        mesh,
        sfact=3.3,
        length=np.linspace(0.0, 0.123456789, len(mesh.vertices)),
        fur_type=np.arange(len(mesh.vertices)) % 4,
        comb=0.7,
        comb_toward=(0.3, -1.0, 0.2),
        mass=np.linspace(0.1, 2.0, len(mesh.vertices)),
        whiskers=[(0, 0.5), (5, 0.25), (5, 0.125)],
    )
    return prepared


def assert_same(a, b):
    for field in FIELDS:
        x, y = getattr(a, field), getattr(b, field)
        assert x.dtype == y.dtype, field
        np.testing.assert_array_equal(x, y, err_msg=field)


def test_round_trip_is_exact(model, tmp_path):
    path = save_fo(model, tmp_path / "torus.fo")
    loaded, header = read_fo(path)
    assert header["version"] == 1 and header["counts"] == (model.vertex_count, len(model.tex_coords), model.face_count, 3)
    assert_same(model, loaded)
    assert loaded.skin_texture is None and loaded.skin_image is None
    # and a second trip writes the same bytes
    assert fo_text(loaded) == path.read_text()


def test_round_trip_with_skin_image(model, tmp_path):
    skin = (np.arange(8 * 12 * 3) % 256).astype(np.uint8).reshape(8, 12, 3)
    save_fo(model.replace(skin_image=skin), tmp_path / "furry.fo")
    assert (tmp_path / "furry_skin.png").exists()  # the default name
    loaded = load_fo(tmp_path / "furry.fo")
    assert loaded.skin_texture == "furry_skin.png"
    np.testing.assert_array_equal(loaded.skin_image, skin)
    named = model.replace(skin_image=skin, skin_texture="skins/rabbit.png")
    with pytest.raises(InvalidInput, match="does not exist"):
        save_fo(named, tmp_path / "named.fo")
    (tmp_path / "skins").mkdir()
    save_fo(named, tmp_path / "named.fo")
    np.testing.assert_array_equal(load_fo(tmp_path / "named.fo").skin_image, skin)
    with pytest.raises(InvalidInput, match="relative"):
        save_fo(model.replace(skin_image=skin, skin_texture="../escape.png"), tmp_path / "x.fo")
    # a missing skin file does not stop the model from loading
    os.unlink(tmp_path / "furry_skin.png")
    assert load_fo(tmp_path / "furry.fo").skin_image is None


def test_lines_follow_the_thesis_formats(model):
    text = fo_text(model)
    lines = [line for line in text.splitlines() if line and not line.startswith("#")]
    number = r"[-+]?\d+(\.\d+)?([eE][-+]?\d+)?"
    v = re.compile(rf"v( {number}){{7}} [0-3]")
    t = re.compile(rf"t( {number}){{4}}")
    p = re.compile(r"p \d+/\d+ \d+/\d+ \d+/\d+")
    kinds = [line[0] for line in lines]
    assert kinds == ["v"] * model.vertex_count + ["t"] * len(model.tex_coords) + ["p"] * model.face_count
    assert all(v.fullmatch(line) or t.fullmatch(line) or p.fullmatch(line) for line in lines)
    # references are direct and 1-based: the largest equals the count
    refs = np.array([re.findall(r"\d+", line) for line in lines if line[0] == "p"], int)
    assert refs[:, 0::2].min() == 1 and refs[:, 0::2].max() == model.vertex_count
    assert refs[:, 1::2].max() == len(model.tex_coords)


def thesis_reader(text: str):
    """A reader of ch. 4.3.1's three line kinds that skips every other line."""
    vertices, tex, polygons = [], [], []
    for line in text.splitlines():
        fields = line.split()
        if not fields:
            continue
        if fields[0] == "v":
            vertices.append([float(x) for x in fields[1:9]])
        elif fields[0] == "t":
            tex.append([float(x) for x in fields[1:5]])
        elif fields[0] == "p":
            polygons.append([int(x) for field in fields[1:4] for x in field.split("/")])
    return np.array(vertices), np.array(tex), np.array(polygons)


def test_a_thesis_reader_skipping_unknown_lines_loads_our_file(model):
    vertices, tex, polygons = thesis_reader(fo_text(model))
    np.testing.assert_array_equal(vertices[:, :3].astype(np.float32), model.positions)
    np.testing.assert_array_equal(vertices[:, 7], model.fur_type)
    np.testing.assert_array_equal(tex.astype(np.float32), model.tex_coords)
    np.testing.assert_array_equal(polygons[:, 0::2] - 1, model.faces)


def test_a_thesis_file_without_extension_lines_loads(tmp_path):
    path = tmp_path / "thesis.fo"
    path.write_text(
        "v 0 0 0 0 0 1 0.1 1\nv 1 0 0 0 0 1 0.1 2\nv 0 1 0 0 0 2 0.2 0\n"
        "t 0 0 0 0\nt 1 0 4 0\nt 0 1 0 4\n"
        "p 1/1 2/2 3/3\n"
    )
    loaded, header = read_fo(path)
    assert header["version"] == 0
    np.testing.assert_array_equal(loaded.direction, loaded.normals)  # the hair on the normal
    np.testing.assert_array_equal(loaded.mass, 1.0)
    np.testing.assert_array_equal(loaded.normals[2], [0, 0, 1])  # normalised
    assert loaded.fur_type.tolist() == [1, 2, 0] and len(loaded.whiskers) == 0
    assert loaded.whiskers.dtype == WHISKER_DTYPE


GOOD = "#furfit version 1\n#furfit counts 3 3 1 1\nv 0 0 0 0 0 1 0.1 1\nv 1 0 0 0 0 1 0.1 1\nv 0 1 0 0 0 1 0.1 1\nt 0 0 0 0\nt 1 0 1 0\nt 0 1 0 1\np 1/1 2/2 3/3\n#c 0 0 1 1\n#c 0 0 1 1\n#c 0 0 1 1\n#w 1 0.5\n"


def _bad(text: str, old: str, new: str) -> str:
    assert old in text
    return text.replace(old, new, 1)


@pytest.mark.parametrize(
    "text, message",
    [
        (_bad(GOOD, "p 1/1 2/2 3/3", "p 1/1 2/2 4/3"), r"line 9: vertex 4 does not exist"),
        (_bad(GOOD, "p 1/1 2/2 3/3", "p 1/1 2/2 3/9"), r"line 9: texture coordinate 9 does not exist"),
        (_bad(GOOD, "p 1/1 2/2 3/3", "p 0/1 2/2 3/3"), r"line 9: vertex 0 does not exist"),
        (_bad(GOOD, "p 1/1 2/2 3/3", "p -1/1 2/2 3/3"), r"line 9: relative"),
        (_bad(GOOD, "p 1/1 2/2 3/3", "p 1/1 2/2"), r"line 9: a polygon"),
        (_bad(GOOD, "p 1/1 2/2 3/3", "p 1 2 3"), r"line 9: a polygon"),
        (_bad(GOOD, "p 1/1 2/2 3/3", "p 1/1 1/2 3/3"), r"line 9: .*same vertex"),
        (_bad(GOOD, "v 1 0 0 0 0 1 0.1 1", "v 1 nan 0 0 0 1 0.1 1"), r"line 4: .*NaN"),
        (_bad(GOOD, "t 1 0 1 0", "t 1 0 inf 0"), r"line 7: .*NaN or infinite"),
        (_bad(GOOD, "v 1 0 0 0 0 1 0.1 1", "v 1 0 0 0 0 1 0.1"), r"line 4: 'v' needs 8 numbers"),
        (_bad(GOOD, "v 1 0 0 0 0 1 0.1 1", "v 1 0 0 0 0 1 0.1 1 5"), r"line 4: 'v' needs 8 numbers"),
        (_bad(GOOD, "v 1 0 0 0 0 1 0.1 1", "v 1 0 zero 0 0 1 0.1 1"), r"line 4: 'v': 'zero' is not a number"),
        (_bad(GOOD, "v 1 0 0 0 0 1 0.1 1", "v 1 0 0 0 0 1 0.1 1.5"), r"line 4: fur_type"),
        (_bad(GOOD, "v 1 0 0 0 0 1 0.1 1", "v 1 0 0 0 0 1 0.1 4"), r"line 4: fur_type"),
        (_bad(GOOD, "v 1 0 0 0 0 1 0.1 1", "v 1 0 0 0 0 1 -0.1 1"), r"line 4: fur length"),
        (_bad(GOOD, "v 1 0 0 0 0 1 0.1 1", "v 1 0 0 0 0 0 0.1 1"), r"line 4: the vertex normal is zero"),
        (_bad(GOOD, "#c 0 0 1 1\n#c", "#c 0 0 0 1\n#c"), r"line 10: the hair direction is zero"),
        (_bad(GOOD, "#c 0 0 1 1\n#c", "#c 0 0 1 -1\n#c"), r"line 10: mass"),
        (_bad(GOOD, "#c 0 0 1 1\n#c", "#c"), r"2 '#c' .* for 3 vertices"),
        (_bad(GOOD, "#w 1 0.5", "#w 4 0.5"), r"line 13: a whisker"),
        (_bad(GOOD, "#w 1 0.5", "#w 1"), r"line 13: '#w' needs 2 numbers"),
        (_bad(GOOD, "p 1/1 2/2 3/3\n", ""), r"promises 1 polygons but the file has 0"),
        (GOOD[: GOOD.index("t 0 1 0 1")], r"promises 3 texture coordinates but the file has 2"),
        (_bad(GOOD, "counts 3 3 1 1", "counts 3000000000000 3 1 1"), r"promises 3,000,000,000,000 vertices"),
        (_bad(GOOD, "counts 3 3 1 1", "counts 3 3 1"), r"line 2: '#furfit counts' needs four integers"),
        (_bad(GOOD, "#furfit version 1", "#furfit version 2"), r"version 2"),
        (_bad(GOOD, "#furfit version 1", "#furfit version one"), r"line 1: '#furfit version' needs one integer"),
        (GOOD + "#furfit version 1\n", r"line 14: '#furfit version' appears twice"),
        (_bad(GOOD, "t 0 0 0 0", "f 1 2 3"), r"line 6: unknown line kind 'f' \(an .obj file"),
        (_bad(GOOD, "t 0 0 0 0", "\x00\x01garbage"), r"line 6: unknown line kind"),
        ("", r"no model"),
        ("# just a comment\n", r"no model"),
    ],
)
def test_bad_files_raise_corrupt_file_naming_the_line(tmp_path, text, message):
    path = tmp_path / "bad.fo"
    path.write_text(text)
    with pytest.raises(CorruptFile, match=message):
        load_fo(path)


def test_the_good_file_loads(tmp_path):
    path = tmp_path / "good.fo"
    path.write_text(GOOD)
    loaded = load_fo(path)
    assert loaded.face_count == 1 and loaded.whiskers["vertex"].tolist() == [0]


def test_newer_version_is_unsupported(tmp_path):
    path = tmp_path / "new.fo"
    path.write_text(_bad(GOOD, "#furfit version 1", "#furfit version 9"))
    with pytest.raises(UnsupportedVersion, match="upgrade|reads up to 1"):
        load_fo(path)


def test_non_text_missing_and_oversized_files(tmp_path, monkeypatch):
    binary = tmp_path / "binary.fo"
    binary.write_bytes(GOOD.encode()[:40] + b"\xff\xfe\x00" + GOOD.encode()[40:])
    with pytest.raises(CorruptFile, match="line 2 is not UTF-8"):
        load_fo(binary)
    with pytest.raises(InvalidInput, match="does not exist"):
        load_fo(tmp_path / "absent.fo")
    with pytest.raises(InvalidInput, match="folder"):
        load_fo(tmp_path)
    good = tmp_path / "good.fo"
    good.write_text(GOOD)
    monkeypatch.setenv("FURFIT_MAX_MESH_VERTICES", "2")
    with pytest.raises(ResourceLimit, match="vertices"):
        load_fo(good)
    monkeypatch.setenv("FURFIT_MAX_FILE_BYTES", "10")
    with pytest.raises(ResourceLimit, match="bytes"):
        load_fo(good)


def test_save_is_atomic_and_checks_its_input(model, tmp_path):
    with pytest.raises(InvalidInput, match="does not exist"):
        save_fo(model, tmp_path / "missing" / "x.fo")
    assert not (tmp_path / "missing").exists()
    with pytest.raises(InvalidInput, match="FurModel"):
        save_fo("not a model", tmp_path / "x.fo")
    target = tmp_path / "keep.fo"
    target.write_text("previous")

    class Boom(Exception):
        pass

    def explode(*_args, **_kwargs):
        raise Boom

    import furfit.model._fo as fo_module

    original = fo_module.fo_text
    fo_module.fo_text = explode
    try:
        with pytest.raises(Boom):
            save_fo(model, target)
    finally:
        fo_module.fo_text = original
    assert target.read_text() == "previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.fo"]
