"""The .fts type-set file: exact round trip, byte determinism, atomic saving, and every
kind of damaged file rejected with a message naming the problem."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest
from PIL import Image

from furfit import CorruptFile, InvalidInput, UnsupportedVersion
from furfit.model import FurParams, GeneratorSettings
from furfit.model._generator import generate_typeset
from furfit.model._typeset import TypeSet, load_typeset, save_typeset, typeset_bytes

SMALL = GeneratorSettings(shells=6, size=64, fin_height=16, max_hairs=300)  # as the CLI tests' flags


@pytest.fixture(scope="module")
def typeset():
    return generate_typeset(7, FurParams(0.9, 0.6, 0.7), settings=SMALL)


@pytest.fixture
def saved(typeset, tmp_path):
    path = tmp_path / "fur.fts"
    save_typeset(typeset, path)
    return path


def members(path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as archive:
        return {name: archive.read(name) for name in archive.namelist()}


def rewrite(path, changed: dict[str, bytes | None], *, compression=zipfile.ZIP_STORED):
    """Write ``path`` again with some members replaced (or removed, for None)."""
    content = members(path)
    content.update(changed)
    with zipfile.ZipFile(path, "w", compression) as archive:
        for name, data in content.items():
            if data is not None:
                archive.writestr(name, data)


def png(array) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format="PNG")
    return buffer.getvalue()


def with_manifest(path, **changes):
    manifest = json.loads(members(path)["manifest.json"])
    manifest.update(changes)
    rewrite(path, {"manifest.json": json.dumps(manifest).encode()})


def test_exact_round_trip_and_identical_bytes(typeset, saved, tmp_path):
    loaded = load_typeset(saved)
    for name in ("shells", "normals", "fin", "fin_normals"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(typeset, name))
        assert getattr(loaded, name).dtype == np.uint8
    assert loaded.manifest == typeset.manifest
    assert loaded.params.as_dict() == {"density": 0.9, "thickness": 0.6, "curliness": 0.7}
    assert loaded.settings == SMALL
    assert loaded.density == typeset.density and loaded.weight == typeset.weight
    again = tmp_path / "again.fts"
    save_typeset(loaded, again)
    assert again.read_bytes() == saved.read_bytes()


def test_layout_is_sorted_png_layers_with_fixed_timestamps(saved):
    with zipfile.ZipFile(saved) as archive:
        names = archive.namelist()
        assert names == sorted(names)
        assert {info.date_time for info in archive.infolist()} == {(1980, 1, 1, 0, 0, 0)}
        assert "manifest.json" in names and "shells/05.png" in names and "normals/00.png" in names
        shell = Image.open(io.BytesIO(archive.read("shells/00.png")))
        assert shell.format == "PNG" and shell.mode == "RGB" and shell.size == (64, 64)
        manifest = json.loads(archive.read("manifest.json"))
    assert manifest["format"] == "furfit-typeset" and manifest["version"] == 1
    assert manifest["seed"] == 7 and manifest["settings"]["shells"] == 6
    assert manifest["hairs_placed"] + manifest["hairs_dropped"] == manifest["hairs_requested"]


def test_saving_is_atomic(typeset, tmp_path):
    with pytest.raises(InvalidInput, match="does not exist"):
        save_typeset(typeset, tmp_path / "missing" / "fur.fts")
    target = tmp_path / "fur.fts"
    target.write_bytes(b"previous")
    broken = TypeSet(typeset.shells[..., :2], typeset.normals, typeset.fin, typeset.fin_normals, typeset.manifest)
    with pytest.raises(InvalidInput, match="shells"):
        save_typeset(broken, target)
    assert target.read_bytes() == b"previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fur.fts"]  # no temporary left


def test_bytes_do_not_depend_on_the_path(typeset, tmp_path):
    save_typeset(typeset, tmp_path / "a.fts")
    save_typeset(typeset, tmp_path / "b.fts")
    assert (tmp_path / "a.fts").read_bytes() == (tmp_path / "b.fts").read_bytes() == typeset_bytes(typeset)


@pytest.mark.parametrize(
    "damage, error, message",
    [
        (lambda p: p.write_bytes(b"not a zip at all"), CorruptFile, "not a readable .fts zip"),
        (lambda p: p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2]), CorruptFile, "not a readable .fts zip"),
        (lambda p: p.write_bytes(p.read_bytes()[:-30]), CorruptFile, "not a readable .fts zip"),
        (lambda p: with_manifest(p, version=3), UnsupportedVersion, "format version 3 is not supported"),
        (lambda p: with_manifest(p, format="something-else"), CorruptFile, "does not describe"),
        (lambda p: with_manifest(p, hairs_placed=10**6), CorruptFile, "inconsistent hair counts"),
        (lambda p: with_manifest(p, weight=3.0), CorruptFile, "'weight'"),
        (lambda p: with_manifest(p, params={"density": 2.0, "thickness": 0.5, "curliness": 0.5}), CorruptFile, "invalid settings or params"),
        (lambda p: with_manifest(p, settings={"shells": 6, "size": 64, "colour": 1}), CorruptFile, "unknown generator settings"),
        (lambda p: with_manifest(p, seed="seven"), CorruptFile, "'seed' has the wrong type"),
        (lambda p: rewrite(p, {"manifest.json": b"{not json"}), CorruptFile, "not valid JSON"),
        (lambda p: rewrite(p, {"manifest.json": None}), CorruptFile, "no manifest.json"),
        (lambda p: rewrite(p, {"shells/03.png": None}), CorruptFile, "missing member shells/03.png"),
        (lambda p: rewrite(p, {"extra.txt": b"hello"}), CorruptFile, "unexpected member extra.txt"),
        (lambda p: rewrite(p, {"shells/01.png": png(np.zeros((32, 64, 3), np.uint8))}), CorruptFile, "shells/01.png is RGB 64x32, expected RGB 64x64"),
        (lambda p: rewrite(p, {"fin.png": png(np.zeros((16, 64), np.uint8))}), CorruptFile, "fin.png is L"),
        (lambda p: rewrite(p, {"normals/02.png": b"\x89PNG\r\n\x1a\n garbage"}), CorruptFile, "normals/02.png is not a readable PNG"),
        (lambda p: rewrite(p, {"normals/02.png": png(np.zeros((64, 64, 3), np.uint8))}), CorruptFile, "pointing into the skin"),
        (lambda p: rewrite(p, {"shells/00.png": png(np.full((64, 64, 3), 100, np.uint8))}), CorruptFile, "alpha has values other than 0 and 255"),
    ],
    ids=[
        "not-zip", "truncated-half", "truncated-tail", "version", "format", "counts", "weight", "params", "settings", "seed-type",
        "bad-json", "no-manifest", "missing-member", "extra-member", "wrong-shape", "wrong-mode", "bad-png", "normal-range", "alpha-range",
    ],
)
def test_damaged_files_are_rejected_with_the_right_message(saved, damage, error, message):
    damage(saved)
    with pytest.raises(error, match=message) as raised:
        load_typeset(saved)
    assert str(saved) in str(raised.value)
    assert "\n" not in str(raised.value)


def test_flipped_byte_inside_a_layer_is_caught(saved):
    data = bytearray(saved.read_bytes())
    with zipfile.ZipFile(saved) as archive:
        info = archive.getinfo("shells/02.png")
    # Past the local header (30 bytes + name) and the PNG signature: inside the pixels.
    data[info.header_offset + 30 + len(info.filename) + 200] ^= 0xFF
    saved.write_bytes(bytes(data))
    with pytest.raises(CorruptFile, match="shells/02.png"):
        load_typeset(saved)


def test_zip_bomb_members_are_refused_before_inflating(saved):
    bomb = b"\0" * (64 * 64 * 3 * 2 + 65536 + 1)  # larger than any 64x64 layer can be
    rewrite(saved, {"shells/04.png": bomb}, compression=zipfile.ZIP_DEFLATED)
    assert saved.stat().st_size < 100_000  # small on disk, large inflated
    with pytest.raises(CorruptFile, match="shells/04.png is .* bytes, more than its layer can be"):
        load_typeset(saved)


def test_missing_file_is_invalid_input(tmp_path):
    with pytest.raises(InvalidInput, match="does not exist"):
        load_typeset(tmp_path / "nothing.fts")
