"""Fuzzing the ``.fts`` reader (issue 9, issue 2's bad files): truncated, bit-flipped,
wrong-member, wrong-version, oversized and badly compressed type sets. Every case either
loads as a consistent TypeSet or raises a FurfitError naming the file — never anything
else. Inputs derive from the tiny valid type set in ``tests/fuzz_corpus``."""

from __future__ import annotations

import json
import math
import zipfile

import numpy as np
import pytest
from _robust_fuzz import fuzz, mutate
from hypothesis import strategies as st
from make_fuzz_corpus import CORPUS, EXPECTED, zip_bytes, zip_members

import furfit
from furfit.model._typeset import load_typeset

VALID = (CORPUS / "typeset-valid.fts").read_bytes()
MEMBERS = zip_members(VALID)
MANIFEST = json.loads(MEMBERS["manifest.json"])
CASES = sorted(name for name in EXPECTED if name.startswith("typeset-"))


def _check_loaded(typeset) -> None:
    """What a loaded type set promises (docs/ARCHITECTURE.md's TypeSet contract)."""
    S, H, W, C = typeset.shells.shape
    assert C == 3 and typeset.normals.shape == (S, H, W, 3) and S >= 2
    assert typeset.fin.shape[1:] == (W, 3) and typeset.fin_normals.shape == typeset.fin.shape
    for array in (typeset.shells, typeset.normals, typeset.fin, typeset.fin_normals):
        assert array.dtype == np.uint8
    for key in ("density", "weight", "coverage"):
        assert 0.0 <= typeset.manifest[key] <= 1.0


def _load(path):
    try:
        typeset = load_typeset(path)
    except furfit.FurfitError as error:
        assert str(path) in str(error), error
        return error
    _check_loaded(typeset)
    return typeset


@pytest.mark.parametrize("name", CASES)
def test_corpus(name):
    outcome = _load(CORPUS / name)
    expected = EXPECTED[name]
    got = "ok" if not isinstance(outcome, Exception) else type(outcome).__name__
    assert got == expected, outcome


def test_valid_corpus_file_is_current():
    """The committed tiny type set still loads with this furfit (if the format changed,
    rerun python tests/make_fuzz_corpus.py) and the derived files match."""
    from make_fuzz_corpus import typeset_corpus

    assert not isinstance(_load(CORPUS / "typeset-valid.fts"), Exception)
    for name, content in typeset_corpus(VALID).items():
        assert (CORPUS / name).read_bytes() == content, name


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("fts-fuzz")


@fuzz(250, st.data())
def test_fuzz_bytes(folder, data):
    raw = mutate(data.draw, VALID)
    path = folder / "bytes.fts"
    path.write_bytes(raw)
    _load(path)


test_fuzz_bytes_long = test_fuzz_bytes.long


JSON_VALUES = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-(2**70), 2**70), st.sampled_from([2**2000, -(2**2000)]), st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=6)),
    lambda children: st.lists(children, max_size=3) | st.dictionaries(st.text(max_size=4), children, max_size=3),
    max_leaves=6,
)


@st.composite
def mangled_manifests(draw) -> dict:
    manifest = json.loads(json.dumps(MANIFEST))
    for _ in range(draw(st.integers(1, 3))):
        key = draw(st.sampled_from(sorted(manifest)))
        target, name = manifest, key
        if isinstance(manifest[key], dict) and manifest[key] and draw(st.booleans()):
            target, name = manifest[key], draw(st.sampled_from(sorted(manifest[key])))
        action = draw(st.sampled_from(["delete", "replace", "nudge"]))
        if action == "delete":
            del target[name]
        elif action == "nudge" and isinstance(target[name], (int, float)) and not isinstance(target[name], bool):
            target[name] = draw(st.sampled_from([-1, 0, 1, 2, 3, 15, 16, 17, 4096, 8192, 2**31, -(2**31)])) if isinstance(target[name], int) else target[name] * draw(st.sampled_from([-1.0, 0.0, 0.5, 2.0, 1e300, math.nan]))
        else:
            target[name] = draw(JSON_VALUES)
    return manifest


@fuzz(250, st.data())
def test_fuzz_structure(folder, data):
    members = dict(MEMBERS)
    layer_names = sorted(name for name in members if name != "manifest.json")
    operation = data.draw(st.sampled_from(["manifest", "drop", "rename", "replace", "extra", "swap", "compression"]))
    compression = data.draw(st.sampled_from([zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED, zipfile.ZIP_BZIP2, zipfile.ZIP_LZMA]))
    if operation == "manifest":
        members["manifest.json"] = json.dumps(data.draw(mangled_manifests())).encode()
    elif operation == "drop":
        del members[data.draw(st.sampled_from(sorted(members)))]
    elif operation == "rename":
        name = data.draw(st.sampled_from(sorted(members)))
        members[data.draw(st.sampled_from(["shells/02.png", "x/../shells/00.png", "/abs.png", "shells/00.PNG", name + "/"]))] = members.pop(name)
    elif operation == "replace":
        name = data.draw(st.sampled_from(sorted(members)))
        members[name] = data.draw(st.one_of(st.sampled_from([MEMBERS[n] for n in layer_names] + [b"", b"{}", b"[]", b"null"]), st.binary(max_size=64)))
    elif operation == "extra":
        members[data.draw(st.text(min_size=1, max_size=10))] = data.draw(st.binary(max_size=16))
    elif operation == "swap":
        a, b = data.draw(st.permutations(layer_names))[:2]
        members[a], members[b] = members[b], members[a]
    path = folder / "structure.fts"
    path.write_bytes(zip_bytes(members, compression=compression))
    _load(path)


test_fuzz_structure_long = test_fuzz_structure.long


def _with_settings(folder, **changes):
    manifest = json.loads(json.dumps(MANIFEST))
    manifest["settings"].update(changes)
    path = folder / "settings.fts"
    path.write_bytes(zip_bytes({**MEMBERS, "manifest.json": json.dumps(manifest).encode()}))
    return path


@pytest.mark.parametrize(
    "changes",
    [
        {"length_range": [math.nan, 0.5]},
        {"length_range": "long"},
        {"length_range": [0.0, math.inf]},
        {"length_range": [0.5, 0.1]},
        {"length_range": [0.0]},
        {"variance_range": [-1.0, 0.5]},
        {"max_radius": "6"},
        {"phase1_range": [math.nan, 1.0]},
        {"fill": 1},
        {"shells": True},
    ],
    ids=lambda c: "-".join(f"{k}={v}" for k, v in c.items()),
)
def test_bad_generator_settings_fail_at_load(tmp_path, capsys, changes):
    """Issue 21: a NaN or string length_range passed `inspect` and crashed `render --patch
    --soft` with an internal error; now the reader refuses it, so every command does."""
    from furfit._cli import main

    path = _with_settings(tmp_path, **changes)
    with pytest.raises(furfit.CorruptFile, match=f"{path}: manifest.json has invalid settings.*{next(iter(changes))}"):
        load_typeset(path)
    for argv in (["inspect", str(path)], ["render", "--patch", str(path), "--soft", "-o", str(tmp_path / "p.png")]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "invalid settings" in err, err
    assert not (tmp_path / "p.png").exists()


def test_duplicated_member_is_refused(tmp_path):
    import warnings

    path = tmp_path / "twice.fts"
    path.write_bytes(VALID)
    with warnings.catch_warnings(), zipfile.ZipFile(path, "a") as archive:
        warnings.simplefilter("ignore", UserWarning)  # zipfile's "Duplicate name"
        archive.writestr("shells/00.png", MEMBERS["shells/00.png"])
    with pytest.raises(furfit.CorruptFile, match="member 'shells/00.png' appears twice"):
        load_typeset(path)
