"""Fuzzing the ``.fo`` reader (issue 9, issue 3's bad files): deleted, duplicated,
swapped and truncated lines, numbers replaced by NaN, infinities, huge or non-numeric
text, bad and huge references, unknown header values. Every case loads as a model that
keeps the FurModel contract or raises a FurfitError naming the file."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import trimesh
from _robust_fuzz import fuzz
from hypothesis import strategies as st

import furfit
from furfit.model import load_fo, prepare_mesh
from furfit.model._fo import fo_text



def _base_lines() -> list[str]:
    model, _ = prepare_mesh(trimesh.creation.icosphere(subdivisions=0))
    whiskers = np.array([(0, 0.5), (3, 0.25)], dtype=[("vertex", "<i4"), ("length", "<f4")])
    return fo_text(model.replace(whiskers=whiskers)).splitlines()


LINES = _base_lines()
TOKENS = ["nan", "inf", "-inf", "1e999", "-1", "0", "1", "4", "13", "99999", "9" * 25, "1e300", "1e-300", "abc", "", "²", "١", "0x1", "1/1", "-0", "3.5", "1e200", "1,5"]
INSERTS = [
    "v 0 0 0 1e200 1e200 1e200 0.1 1",
    "v 0 0 0 0 0 0 0.1 1",
    "#c 1e-170 0 0 1",
    "#w 1 nan",
    "#w 1.5 1",
    "#w 99 1",
    "p 1/1 2/2",
    "p 1/1 1/1 2/2",
    "p 1/1 2/2 -3/3",
    "f 1 2 3",
    "\x00",
    "#furfit version 2",
    "#furfit version 1",
    "#furfit counts 1 1 1 1",
    "#furfit counts 999999999 999999999 999999999 0",
    "#furfit skin",
    "#furfit skin missing.png",
    "#furfit skin .",
    "#furfit unknown-key 3",
]


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("fo-fuzz")


def _check_model(model) -> None:
    V, T, F = len(model.positions), len(model.tex_coords), len(model.faces)
    assert V >= 1 and T >= 1 and F >= 1
    for name in ("positions", "normals", "length", "direction", "mass", "tex_coords"):
        assert np.isfinite(getattr(model, name)).all(), name
    assert np.allclose(np.linalg.norm(model.normals, axis=1), 1.0, atol=1e-3)
    assert model.faces.min() >= 0 and model.faces.max() < V
    assert model.face_tex.min() >= 0 and model.face_tex.max() < T
    assert (model.length >= 0).all() and set(np.unique(model.fur_type)) <= {0, 1, 2, 3}


def _load(path):
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # issue 21: no numpy overflow warning before the error
        try:
            model = load_fo(path)
        except furfit.FurfitError as error:
            assert str(path) in str(error), error
            return error
    _check_model(model)
    return model


@fuzz(300, st.data())
def test_fuzz_lines(folder, data):
    lines = list(LINES)
    for _ in range(data.draw(st.integers(1, 3))):
        operation = data.draw(st.sampled_from(["token", "delete-token", "delete", "duplicate", "swap", "truncate", "insert"]))
        i = data.draw(st.integers(0, len(lines) - 1))
        if operation in ("token", "delete-token"):
            tokens = lines[i].split(" ")
            j = data.draw(st.integers(0, len(tokens) - 1))
            if operation == "delete-token":
                del tokens[j]
            elif "/" in tokens[j] and data.draw(st.booleans()):
                vertex, tex = tokens[j].split("/", 1)
                token = data.draw(st.sampled_from(TOKENS))
                tokens[j] = f"{token}/{tex}" if data.draw(st.booleans()) else f"{vertex}/{token}"
            else:
                tokens[j] = data.draw(st.one_of(st.sampled_from(TOKENS), st.text(max_size=5)))
            lines[i] = " ".join(tokens)
        elif operation == "delete":
            del lines[i]
        elif operation == "duplicate":
            lines.insert(i, lines[i])
        elif operation == "swap":
            j = data.draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        elif operation == "truncate":
            lines = lines[:i] + [lines[i][: data.draw(st.integers(0, len(lines[i])))]]
        else:
            lines.insert(i, data.draw(st.sampled_from(INSERTS)))
        if len(lines) < 2:
            break
    path = folder / "fuzzed.fo"
    path.write_text("\n".join(lines), encoding="utf-8")
    _load(path)


test_fuzz_lines_long = test_fuzz_lines.long


def _edited(tmp_path, edit) -> str:
    lines = list(LINES)
    edit(lines)
    path = tmp_path / "model.fo"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def _first(lines, prefix) -> int:
    return next(i for i, line in enumerate(lines) if line.startswith(prefix))


def test_round_trip_of_the_base_file(tmp_path):
    assert not isinstance(_load(_edited(tmp_path, lambda lines: None)), Exception)


@pytest.mark.parametrize(
    "edit, error, match",
    [
        (lambda L: L.__setitem__(_first(L, "v "), "v nan 0 0 0 0 1 0.1 1"), furfit.CorruptFile, "line .*NaN"),
        (lambda L: L.__setitem__(_first(L, "p "), "p 1/1 2/2 99/3"), furfit.CorruptFile, "vertex 99 does not exist"),
        (lambda L: L.__setitem__(_first(L, "p "), "p 1/1 2/2 3/999"), furfit.CorruptFile, "texture coordinate 999 does not exist"),
        (lambda L: L.__delitem__(_first(L, "v ")), furfit.CorruptFile, "header promises"),
        (lambda L: L.__setitem__(_first(L, "#furfit version"), "#furfit version 7"), furfit.UnsupportedVersion, "version 7"),
        (lambda L: L.__setitem__(_first(L, "#furfit counts"), "#furfit counts 999999999 999999999 999999999 0"), furfit.CorruptFile, "header promises"),
        (lambda L: L.__setitem__(slice(_first(L, "p "), None), []), furfit.CorruptFile, "polygons"),
    ],
    ids=["nan", "missing-vertex", "missing-tex", "missing-line", "future-version", "huge-counts", "truncated"],
)
def test_named_bad_inputs(tmp_path, edit, error, match):
    with pytest.raises(error, match=match):
        load_fo(_edited(tmp_path, edit))


def test_vertex_limit(tmp_path, monkeypatch):
    monkeypatch.setenv("FURFIT_MAX_MESH_VERTICES", "5")
    with pytest.raises(furfit.ResourceLimit, match="12 vertices, more than the limit of 5"):
        load_fo(_edited(tmp_path, lambda lines: None))


def test_not_utf8(tmp_path):
    path = tmp_path / "model.fo"
    path.write_bytes("\n".join(LINES[:3]).encode() + b"\nv \xff\xfe 0 0\n")
    with pytest.raises(furfit.CorruptFile, match="line 4 is not UTF-8"):
        load_fo(path)


def test_reference_beyond_int64(tmp_path):
    """``p 99999999999999999999999/1 …`` must be "vertex … does not exist", not an
    OverflowError from numpy's int64 conversion."""
    path = _edited(tmp_path, lambda L: L.__setitem__(_first(L, "p "), "p 99999999999999999999999/1 2/2 3/3"))
    with pytest.raises(furfit.CorruptFile, match="does not exist"):
        load_fo(path)


@pytest.mark.parametrize("header", ["#furfit version ²", "#furfit counts ² 1 1 1"])
def test_unicode_digit_in_header(tmp_path, header):
    """``str.isdigit`` accepts '²', which ``int`` refuses: a ValueError escaped."""
    key = header.split()[1]
    path = _edited(tmp_path, lambda L: L.__setitem__(_first(L, f"#furfit {key}"), header))
    with pytest.raises(furfit.CorruptFile, match=f"#furfit {key}"):
        load_fo(path)


def test_huge_normal_is_normalised_or_refused(tmp_path):
    """A normal of (1e200, 1e200, 1e200) is finite; its float64 norm overflows to inf and
    the row came back as a silent zero vector (FurModel's unit-row normalisation)."""
    path = _edited(tmp_path, lambda L: L.__setitem__(_first(L, "v "), "v 0 0 0 1e200 1e200 1e200 0.1 1"))
    outcome = _load(path)  # a model passing _check_model (unit normals), or a FurfitError
    if not isinstance(outcome, Exception):
        np.testing.assert_allclose(outcome.normals[0], np.full(3, 3**-0.5), atol=1e-6)


def _vertex_line_edited(tmp_path, edit) -> tuple:
    lines = list(LINES)
    index = next(i for i, line in enumerate(lines) if line.startswith("v "))
    lines[index] = edit(lines[index])
    path = tmp_path / "edited.fo"
    path.write_text("\n".join(lines) + "\n")
    return path, index + 1


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda line: "v", r"line {n}: 'v' needs 8 numbers .*, got 0"),
        (lambda line: line.replace(line.split()[1], "\u0661\u0662", 1), r"line {n}: 'v': '\u0661\u0662' is not a number"),
        (lambda line: line.replace(line.split()[1], "\u06f3", 1), r"line {n}: 'v': '\u06f3' is not a number"),
        (lambda line: " ".join(line.split()[:7] + ["1e300", line.split()[8]]), r"line {n}: 'v' has a NaN or infinite value, or one beyond float32 .*1e\+300"),
        (lambda line: line.replace(line.split()[1], "9" * 300, 1), r"line {n}: 'v' has a NaN or infinite value, or one beyond float32"),
    ],
    ids=["bare-v", "arabic-indic", "extended-arabic-indic", "length-1e300", "300-digits"],
)
def test_bad_vertex_lines_name_their_line_in_one_short_message(tmp_path, capsys, edit, match):
    """Issue 21: a bare `v` was reported against a later line, Arabic digits with no
    line, a 1e300 length after a numpy overflow warning."""
    from furfit._cli import main

    path, number = _vertex_line_edited(tmp_path, edit)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(furfit.CorruptFile, match=match.format(n=number)):
            load_fo(path)
        assert main(["inspect", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and len(err) < 300 and "9" * 30 not in err, err


def test_skin_errors_name_the_fo(tmp_path):
    import os

    lines = [line for line in LINES if not line.startswith("#furfit skin")]
    lines.insert(1, "#furfit skin pipe.png")
    path = tmp_path / "m.fo"
    path.write_text("\n".join(lines) + "\n")
    os.mkfifo(tmp_path / "pipe.png")
    with pytest.raises(furfit.InvalidInput, match=rf"^{path}: its skin image 'pipe.png': .* is a FIFO"):
        load_fo(path)
    (tmp_path / "pipe.png").unlink()
    (tmp_path / "pipe.png").write_bytes(b"not a png")
    with pytest.raises(furfit.CorruptFile, match=rf"^{path}: its skin image 'pipe.png': .*not an image"):
        load_fo(path)
