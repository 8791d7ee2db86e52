"""furfit demo: the derived fur types, bad input, and (slow) the whole run headless."""

from __future__ import annotations

import json

import pytest

from furfit._cli import main
from furfit._cli._demo import variant_params
from furfit.model import FurParams


def test_variant_types_follow_the_thesis_rabbit():
    body = FurParams(density=0.8, thickness=0.6, curliness=0.3)
    tail, ears = variant_params(body)
    # Tail: equally dense, thinner and curlier; inner ears: sparser and finer (ch. 4.1).
    assert tail.density == pytest.approx(0.8) and tail.thickness < 0.6 and tail.curliness > 0.3
    assert ears.density < 0.8 and ears.thickness < 0.6
    for params in (tail, ears):
        assert all(0.0 <= value <= 1.0 for value in params.as_dict().values())


def test_bad_photo_is_one_line_and_writes_nothing(tmp_path, capsys):
    photo = tmp_path / "not-an-image.png"
    photo.write_bytes(b"hello")
    out = tmp_path / "demo"
    assert main(["demo", "--photo", str(photo), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not-an-image.png" in err
    assert not out.exists()


@pytest.mark.slow
def test_demo_headless_writes_the_gif_and_png_it_names(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--frames", "4", "--size", "160x120", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    for key in ("gif", "png", "model"):
        assert (tmp_path / "demo" / result[key].split("/")[-1]).stat().st_size > 0
    for name in ("fitted.json", "fitted.fts", "tail.fts", "ears.fts", "compare.png"):
        assert (out / name).stat().st_size > 0
    assert 0.0 <= result["density"] <= 1.0
