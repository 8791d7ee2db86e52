"""``furfit fit``: bad input is one line, exit 2 and nothing written; a fit writes every
file it promises (on the tiny problem of tests/test_fit_photo.py, sharing its
compilation)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from furfit._cli import main

TINY_ARGS = ["--starts", "2", "--screen", "3", "--steps", "2", "--rounds", "1", "--fit-size", "32", "--curl-samples", "12", "--json"]


def _run(argv, capsys):
    code = main(argv)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def photo(tmp_path):
    path = tmp_path / "fur.png"
    rng = np.random.default_rng(0)
    Image.fromarray((rng.random((40, 48, 3)) * 255).astype(np.uint8)).save(path)
    return path


CORPUS = Path(__file__).parent / "fuzz_corpus"


@pytest.mark.parametrize(
    "name, message",
    [
        ("image-not-an-image.png", "not an image"),
        ("image-truncated.png", "image"),
        ("image-bad-crc.png", "image"),
        ("image-1x1.png", "at least 16"),
        ("image-huge-header.png", "pixels"),
        ("flat", "flat"),
    ],
)
def test_bad_photo_is_one_line_exit_2_nothing_written(tmp_path, capsys, name, message):
    if name == "flat":
        bad = tmp_path / "flat.png"
        Image.fromarray(np.full((32, 32, 3), 90, np.uint8)).save(bad)
    else:
        bad = CORPUS / name
    out_dir = tmp_path / "out"
    code, out, err = _run(["fit", str(bad), "-o", str(out_dir)], capsys)
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and message in err
    assert not out_dir.exists() and not any(p.name.startswith(".out") for p in tmp_path.iterdir())


def test_crop_outside_the_image(tmp_path, capsys, photo):
    code, _, err = _run(["fit", str(photo), "--crop", "40,0,20,20", "-o", str(tmp_path / "out")], capsys)
    assert code == 2 and "outside" in err and not (tmp_path / "out").exists()


@pytest.mark.parametrize("argv, message", [(["--shells", "1"], "--shells"), (["--correction", "soft"], "invalid choice"), (["--curl-samples", "-1"], "--curl-samples"), (["--crop", "1,2,3"], "X,Y,W,H"), (["--fix", "density"], "NAME=VALUE"), (["--what", "hair"], "invalid choice"), (["--fix", "colour=1"], "unknown parameter")])
def test_bad_options(tmp_path, capsys, photo, argv, message):
    code, _, err = _run(["fit", str(photo), *argv, "-o", str(tmp_path / "out")], capsys)
    assert code == 2 and message in err and not (tmp_path / "out").exists()


def test_folder_without_images(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    code, _, err = _run(["fit", str(tmp_path / "empty"), "-o", str(tmp_path / "out")], capsys)
    assert code == 2 and "no images" in err


def test_modes_are_converted_not_refused(tmp_path):
    """Grey, RGBA and 16-bit photos are read as RGB in [0, 1] (furfit._images) and pass
    the fitter's checks; only what cannot be fitted is refused."""
    from furfit._images import load_image
    from furfit.fit import crop_image

    rng = np.random.default_rng(1)
    grey = tmp_path / "grey.png"
    Image.fromarray((rng.random((32, 32)) * 255).astype(np.uint8)).save(grey)
    rgba = tmp_path / "rgba.png"
    Image.fromarray((rng.random((32, 32, 4)) * 255).astype(np.uint8)).save(rgba)
    deep = tmp_path / "deep.png"
    Image.fromarray((rng.random((32, 32)) * 65535).astype(np.uint16)).save(deep)
    for path in (grey, rgba, deep):
        image = crop_image(load_image(path, min_size=16), None)
        assert image.shape == (32, 32, 3) and image.dtype == np.float32 and 0 <= image.min() and image.max() <= 1


def test_fit_writes_every_output(tmp_path, capsys, monkeypatch):
    """One tiny fit through the command: fitted.json (the promised keys), fitted.fts (a
    loadable type set at the fit, its variance range fitted too), render.png at the crop's size, compare.png and
    loss.png; the folder appears whole."""
    import furfit.fit
    from furfit.model import load_typeset

    from test_fit_photo import TINY_SETTINGS, soft_target

    monkeypatch.setattr(furfit.fit, "FIT_SETTINGS", TINY_SETTINGS)
    monkeypatch.setenv("FURFIT_NO_CACHE", "1")  # keep the persistent cache out of the test session
    path = tmp_path / "target.png"
    Image.fromarray(np.round(soft_target() * 255).astype(np.uint8)).save(path)
    out_dir = tmp_path / "fit"
    code, out, err = _run(["fit", str(path), *TINY_ARGS, "-o", str(out_dir)], capsys)
    assert code == 0, err
    summary = json.loads(out)
    for key in ("density", "thickness", "curliness", "loss", "seconds", "result"):
        assert key in summary
    assert set(summary["compilation"]) >= {"cache_misses", "cache_hits", "trace_seconds"}  # what the process compiled
    assert sorted(p.name for p in out_dir.iterdir()) == [".furfit-output", "compare.png", "fitted.fts", "fitted.json", "loss.png", "render.png"]
    saved = json.loads((out_dir / "fitted.json").read_text())
    assert saved["density"] == pytest.approx(summary["density"])
    typeset = load_typeset(out_dir / "fitted.fts")
    assert typeset.manifest["params"]["density"] == pytest.approx(summary["density"], abs=1e-6)
    # The type set is drawn with the fitted hair-brightness range (table 4.1's variance).
    assert typeset.manifest["settings"]["variance_range"][0] == pytest.approx(saved["values"]["variance_low"], abs=1e-6)
    assert 0.0 < saved["values"]["variance_low"] < 0.8
    assert Image.open(out_dir / "render.png").size == (32, 32)
    # compare.png: photo | fitted GL | fitted soft, each panel at least 256 pixels, labelled above.
    width, height = Image.open(out_dir / "compare.png").size
    assert height >= 256 and width >= 3 * 256
    # How the fit ended, in words, in fitted.json and on stderr; every fitted value's sd; the scale left open.
    assert saved["outcome"] and saved["outcome"] in err
    assert set(saved["sd"]) >= {"density", "thickness", "curliness", "pixels_per_texel"}
    assert saved["scale"]["given"] is False and "not given" in err
    assert saved["loss"] <= saved["screen_loss"] * (1 + 1e-3) + 1e-6


def test_shells_correction_curl_samples_and_scale_reach_the_fitter(tmp_path, capsys, photo, monkeypatch):
    """--shells N fits with the fitter's generator settings but N shells; --correction,
    --curl-samples and --scale-prior are passed through (the fitter itself is stopped at once: this checks
    the wiring)."""
    import furfit.fit
    from furfit import InvalidInput

    seen = {}

    def stop(images, *, settings, correction, curl_samples, fixed, scale_prior, **kwargs):
        seen.update(shells=settings.shells, size=settings.size, correction=correction, curl_samples=curl_samples, fixed=fixed, scale_prior=scale_prior)
        raise InvalidInput("stopped by the test")

    monkeypatch.setattr(furfit.fit, "fit_photos", stop)
    code, _, err = _run(["fit", str(photo), "--shells", "12", "--correction", "collisions", "--curl-samples", "16", "--pixels-per-texel", "0.7", "--scale-prior", "0.2", "-o", str(tmp_path / "out")], capsys)
    assert code == 2 and "stopped by the test" in err
    assert seen == {"shells": 12, "size": furfit.fit.FIT_SETTINGS.size, "correction": "collisions", "curl_samples": 16, "fixed": {"pixels_per_texel": 0.7}, "scale_prior": 0.2}
    assert not (tmp_path / "out").exists()


def test_bench_fit_help_names_every_knowable_nuisance_value(capsys):
    """The CLI keeps jax out of its parser, so --known's help spells the names out: all of
    furfit.validate.NUISANCE_KNOWABLE, in its order."""
    import re

    from furfit.validate import NUISANCE_KNOWABLE

    code, out, _ = _run(["bench", "fit", "--help"], capsys)
    assert code == 0
    text = " ".join(out.split())
    listed = re.search(r"fit the rest \(([^)]*)\)", text).group(1)
    assert [name.strip() for name in listed.split(",")] == list(NUISANCE_KNOWABLE)


def test_compare_panels_are_enlarged_and_labelled():
    """compare.png's layout: each panel enlarged by a whole factor to >= 256 pixels (pixels
    kept square), a white strip above with its label drawn in it."""
    from furfit._images import labelled_panels
    from furfit.fit import COMPARE_LABELS

    images = [np.full((40, 48, 3), value, np.float32) for value in (0.2, 0.5, 0.8)]
    out = labelled_panels(images, COMPARE_LABELS, strip=22, gap=4)
    factor = 7  # ceil(256 / 40)
    assert out.shape == (22 + 40 * factor, 3 * 48 * factor + 2 * 4, 3)
    assert np.allclose(out[22:, : 48 * factor], 0.2, atol=1 / 255)
    assert np.allclose(out[22:, -48 * factor :], 0.8, atol=1 / 255)
    for i in range(3):
        strip = out[:22, i * (48 * factor + 4) : (i + 1) * 48 * factor + i * 4]
        assert (strip < 0.5).any(), f"panel {i} has no label"
    assert COMPARE_LABELS == ("photo", "fitted GL", "fitted soft")


def test_the_first_fit_of_a_size_says_it_compiles(tmp_path, capsys):
    """StageBars: a "compiling" report is one line naming its estimate (cold with an empty
    cache folder, from the cache otherwise); other stages make bars, not lines."""
    from furfit._cli._fit import COMPILE_SECONDS, StageBars

    cache = tmp_path / "cache"
    cache.mkdir()
    bars = StageBars(enabled=False, cache=cache)
    bars.report("compiling", 0, 1)
    bars.report("screen points", 3, 33)
    bars.close()
    (cache / "entry").write_bytes(b"x")
    StageBars(enabled=False, cache=cache).report("compiling", 0, 1)
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2
    assert f"about {COMPILE_SECONDS['cold']} s" in lines[0] and "once" in lines[0]
    assert f"about {COMPILE_SECONDS['cached']} s from the compile cache" in lines[1]


def test_bench_cli_photos_are_different_crops_of_chelsea():
    from furfit._cli._fit import cli_crops

    crops = cli_crops(4)
    assert [c.shape for c in crops] == [(96, 96, 3)] * 4
    assert all(0.0 <= c.min() and c.max() <= 1.0 for c in crops)
    assert len({c.tobytes() for c in crops}) == 4
