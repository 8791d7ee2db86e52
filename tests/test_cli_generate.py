"""``furfit generate``, ``furfit inspect X.fts`` and ``furfit bench generate`` in-process:
their JSON, the written files, and every bad-input case (one line, exit 2, nothing written)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from PIL import Image

from furfit._cli import main
from furfit.model._typeset import load_typeset

SMALL_FLAGS = ["--shells", "6", "--size", "64", "--fin-height", "16", "--max-hairs", "300"]


def cli(argv, capsys):
    """(exit code, stdout, stderr) of ``furfit ARGV``."""
    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse errors exit from inside the parser
        code = exit_.code
    out, err = capsys.readouterr()
    return code, out, err


def test_preset_names_match_the_model():
    from furfit._cli._generate import PRESET_NAMES
    from furfit.model import PRESETS

    assert PRESET_NAMES == tuple(sorted(PRESETS))


def test_generate_json_and_file(tmp_path, capsys):
    path = tmp_path / "fur.fts"
    code, out, err = cli(["generate", "--density", "0.9", "--thickness", "0.6", "--curliness", "0.7", "--seed", "3", *SMALL_FLAGS, "-o", str(path), "--json"], capsys)
    assert code == 0, err
    result = json.loads(out)
    assert result["path"] == str(path)
    assert result["hairs_requested"] == int(0.9 * 300 * (1 - 0.7 * 0.6))  # eq. 4.1: 156
    assert result["hairs_placed"] + result["hairs_dropped"] == result["hairs_requested"]
    assert result["seconds"] > 0
    typeset = load_typeset(path)
    assert typeset.shells.shape == (6, 64, 64, 3) and typeset.fin.shape == (16, 64, 3)
    assert typeset.manifest["seed"] == 3 and typeset.manifest["hairs_placed"] == result["hairs_placed"]


def test_generate_flags_reach_the_settings(tmp_path, capsys):
    path = tmp_path / "thin.fts"
    code, _, err = cli(["generate", "--preset", "forearm", *SMALL_FLAGS, "--no-fill", "--thin-hairs", "--clumping", "1", "-o", str(path), "--json"], capsys)
    assert code == 0, err
    settings = load_typeset(path).settings
    assert (settings.fill, settings.thin_hairs, settings.clumping, settings.max_hairs) == (False, True, 1.0, 300)
    assert load_typeset(path).params.as_dict() == {"density": 0.15, "thickness": 0.28, "curliness": 0.8}


def test_preset_at_thesis_defaults_is_byte_identical_across_runs(tmp_path, capsys):
    first, second = tmp_path / "a.fts", tmp_path / "b.fts"
    for path in (first, second):
        code, out, err = cli(["generate", "--preset", "rabbit", "-o", str(path)], capsys)
        assert code == 0, err
        assert "hairs_placed:" in out  # the human-readable summary
    assert first.read_bytes() == second.read_bytes()
    typeset = load_typeset(first)
    assert typeset.shells.shape == (16, 256, 256, 3) and typeset.manifest["hairs_requested"] == 770


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--density", "1.5", "--thickness", "0.5", "--curliness", "0.5"], "--density"),
        (["--density", "abc", "--thickness", "0.5", "--curliness", "0.5"], "--density"),
        (["--density", "nan", "--thickness", "0.5", "--curliness", "0.5"], "--density"),
        (["--density", "0.5", "--thickness", "-0.1", "--curliness", "0.5"], "--thickness"),
        (["--preset", "rabbit", "--shells", "1"], "--shells"),
        (["--preset", "rabbit", "--size", "48"], "size must be a power of two"),
        (["--preset", "rabbit", "--size", "8"], "--size"),
        (["--preset", "poodle"], "invalid choice: 'poodle'"),
        (["--preset", "rabbit", "--density", "0.5"], "either --preset or"),
        (["--density", "0.5"], "missing --thickness, --curliness"),
        ([], "give --preset NAME or all of"),
        (["--preset", "rabbit", "--seed", "x"], "--seed"),
        (["--preset", "rabbit", "--max-hairs", "0"], "--max-hairs"),
    ],
)
def test_generate_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, argv, message):
    path = tmp_path / "out.fts"
    code, out, err = cli(["generate", *argv, "-o", str(path)], capsys)
    assert code == 2
    assert message in err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("target, message", [("missing/out.fts", "does not exist"), ("out.txt", "must end in .fts"), (".", "must end in .fts")])
def test_generate_unwritable_output_is_refused_before_any_work(tmp_path, capsys, target, message):
    code, _, err = cli(["generate", "--preset", "rabbit", *SMALL_FLAGS, "-o", str(tmp_path / target)], capsys)
    assert code == 2 and message in err and err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []


def test_smallest_size_is_accepted_with_a_quarter_size_radius(tmp_path, capsys):
    path = tmp_path / "tiny.fts"
    code, out, err = cli(["generate", "--preset", "synthetic", "--size", "16", "--shells", "2", "--fin-height", "4", "-o", str(path), "--json"], capsys)
    assert code == 0, err
    settings = load_typeset(path).settings
    assert (settings.size, settings.max_radius) == (16, 4.0)
    assert json.loads(out)["hairs_placed"] > 0


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root can write into a read-only folder")
def test_generate_into_a_read_only_folder(tmp_path, capsys):
    folder = tmp_path / "locked"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        code, _, err = cli(["generate", "--preset", "rabbit", *SMALL_FLAGS, "-o", str(folder / "out.fts")], capsys)
    finally:
        folder.chmod(0o700)
    assert code == 2 and "not writable" in err and list(folder.iterdir()) == []


def test_inspect_prints_the_manifest_and_writes_a_contact_sheet(tmp_path, capsys):
    path, sheet = tmp_path / "fur.fts", tmp_path / "sheet.png"
    assert cli(["generate", "--preset", "chinchilla", *SMALL_FLAGS, "-o", str(path), "--json"], capsys)[0] == 0
    code, out, err = cli(["inspect", str(path), "--sheet", str(sheet), "--json"], capsys)
    assert code == 0, err
    result = json.loads(out)
    assert result["format"] == "furfit-typeset" and result["version"] == 1
    assert result["params.density"] == 1.0 and result["settings.shells"] == 6
    assert result["sheet"] == str(sheet) and len(result["shell_coverage"]) == 6
    image = Image.open(sheet)
    assert image.format == "PNG" and image.width >= 8 * 64  # eight 64-texel tiles per row
    pixels = np.asarray(image)
    assert pixels.std() > 10  # not blank
    code, out, _ = cli(["inspect", str(path)], capsys)
    assert code == 0 and "hairs_placed:" in out and "settings.size: 64" in out


def test_inspect_of_a_damaged_file_is_one_line_exit_2(tmp_path, capsys):
    path = tmp_path / "bad.fts"
    path.write_bytes(b"PK\x03\x04 truncated")
    code, _, err = cli(["inspect", str(path), "--sheet", str(tmp_path / "sheet.png")], capsys)
    assert code == 2 and "not a readable .fts" in err and err.count("\n") == 1
    assert not (tmp_path / "sheet.png").exists()


def test_bench_generate_rows(capsys):
    # At the thesis sizes, so the compile is shared with the preset test above.
    code, out, err = cli(["bench", "generate", "--repeats", "1", "--json"], capsys)
    assert code == 0, err
    result = json.loads(out)
    rows = result["rows"]
    assert [(r["density"], r["thickness"], r["curliness"]) for r in rows] == [(0, 0, 0), (0.3, 0.8, 0.5), (0.8, 0.2, 0.2), (1, 1, 1)]
    assert [r["thesis_complete_seconds"] for r in rows] == [0.67, 67.0, 378.0, 91.0]
    assert [r["thesis_fast_seconds"] for r in rows] == [0.659, 0.806, 1.987, 13.0]
    for row in rows:
        assert row["seconds"] > 0 and row["fast_seconds"] > 0 and row["thin_seconds"] > 0
        assert set(row["stages"]) >= {"draw", "place", "fill", "fin"}
    assert "spends most in" in result["note"]
