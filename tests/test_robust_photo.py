"""Bad photos for the fitter (issue 9, issue 6's bad input): corrupt, truncated,
non-image, decompression-bomb, tiny, flat and 16-bit/grey/RGBA/palette files, and crops
outside the image, through ``fit_photo`` and ``furfit fit``: each a FurfitError / exit 2
with one line, found before any fitting, with nothing written."""

from __future__ import annotations

import contextlib
import io
import time

import numpy as np
import pytest
from make_fuzz_corpus import CORPUS, EXPECTED, png_bytes

import furfit
from furfit._cli import main

BAD_IMAGES = sorted(name for name, outcome in EXPECTED.items() if name.startswith("image-") and outcome != "ok")
#: Valid files of every mode, but 6x8 pixels: too small to fit.
TINY_IMAGES = sorted(name for name, outcome in EXPECTED.items() if name.startswith("image-") and outcome == "ok")


def _textured(tmp_path, size=64):
    rng = np.random.default_rng(0)
    path = tmp_path / "fur.png"
    path.write_bytes(png_bytes(rng.integers(0, 256, (size, size, 3), dtype=np.uint8)))
    return path


def _refused(image, error, **kwargs):
    import jax

    import furfit.fit

    start = time.perf_counter()
    with pytest.raises(error) as caught:
        furfit.fit.fit_photo(image, key=jax.random.key(0), **kwargs)
    assert time.perf_counter() - start < 5.0, "the photo must be checked before the fit starts"
    return caught.value


@pytest.mark.parametrize("name", BAD_IMAGES)
def test_bad_image_files(name):
    error = _refused(CORPUS / name, getattr(furfit, EXPECTED[name]))
    assert name in str(error)


@pytest.mark.parametrize("name", TINY_IMAGES)
def test_tiny_images_of_every_mode(name):
    _refused(CORPUS / name, furfit.InvalidInput)


def test_crop_outside_the_image(tmp_path):
    error = _refused(_textured(tmp_path), furfit.InvalidInput, crop=(60, 60, 10, 10))
    assert "outside" in str(error)


def test_flat_image(tmp_path):
    path = tmp_path / "flat.png"
    path.write_bytes(png_bytes(np.full((64, 64, 3), 128, np.uint8)))
    _refused(path, furfit.InvalidInput)


def test_missing_photo(tmp_path):
    _refused(tmp_path / "nope.jpg", furfit.InvalidInput)


def _main(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


@pytest.mark.parametrize("name", BAD_IMAGES + TINY_IMAGES[:1])
def test_fit_command_bad_photo(tmp_path, name):
    code, out, err = _main(["fit", CORPUS / name, "-o", tmp_path / "out"])
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert list(tmp_path.iterdir()) == []


def test_fit_command_crop_outside(tmp_path):
    photo = _textured(tmp_path)
    code, out, err = _main(["fit", photo, "--crop", "60,60,10,10", "-o", tmp_path / "out"])
    assert code == 2 and "outside" in err and err.count("\n") == 1, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fur.png"]


def test_fit_without_gl_fails_before_fitting(tmp_path, monkeypatch):
    """`fit` writes a GL render of the fit; with no GL it must say so before the fit."""
    monkeypatch.setenv("FURFIT_NO_GL", "1")
    photo = _textured(tmp_path)
    start = time.perf_counter()
    code, out, err = _main(["fit", photo, "-o", tmp_path / "out"])
    assert code == 2 and "OpenGL" in err and "unset FURFIT_NO_GL" in err and err.count("\n") == 1, err
    assert time.perf_counter() - start < 5.0, f"found no GL only after {time.perf_counter() - start:.1f} s"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fur.png"]


def _noise_png(path, height, width):
    rng = np.random.default_rng(1)
    path.write_bytes(png_bytes(rng.integers(0, 256, (height, width, 3), dtype=np.uint8)))
    return path


@pytest.fixture
def no_fitting(monkeypatch):
    """fit_photos replaced by a recorder: what reaches the fitter, with no fitting."""
    import furfit.fit as _photo  # the CLI calls furfit.fit.fit_photos

    seen = []

    def record(images, **kwargs):
        seen.append([image.shape for image in images])
        raise furfit.FitFailed("stopped by the test")

    monkeypatch.setattr(_photo, "fit_photos", record)
    return seen


@pytest.mark.parametrize("height, width", [(20, 5000), (64, 4097)])
def test_fit_refuses_photos_too_large_to_render_before_fitting(tmp_path, no_fitting, height, width):
    """Issue 21: a 6000×4000 photo fitted for 128 s, then `width must be an integer in
    [1, 4096] pixels`, naming no photo."""
    photo = _noise_png(tmp_path / "wide.png", height, width)
    code, out, err = _main(["fit", photo, "-o", tmp_path / "out"])
    assert code == 2 and err.count("\n") == 1, err
    assert f"photo {photo}" in err and f"{width}×{height}" in err and "at most 4096" in err and "--crop" in err
    assert no_fitting == [] and not (tmp_path / "out").exists()


def test_flat_photo_is_named(tmp_path, no_fitting):
    photo = tmp_path / "grey.png"
    photo.write_bytes(png_bytes(np.full((32, 32, 3), 128, np.uint8)))
    code, out, err = _main(["fit", photo, "-o", tmp_path / "out"])
    assert code == 2 and f"photo {photo}: the image to fit is flat" in err and err.count("\n") == 1, err


def test_one_bad_photo_of_several_is_skipped_and_the_others_written(tmp_path, monkeypatch):
    from types import SimpleNamespace

    import furfit.fit as _photo  # the CLI calls furfit.fit.fit_photos

    photos = tmp_path / "photos"
    photos.mkdir()
    for name in ("a", "c"):
        _noise_png(photos / f"{name}.png", 24, 24)
    _noise_png(photos / "b-huge.png", 16, 5000)
    fitted = []

    def fake_fit(images, **kwargs):
        fitted.extend(image.shape for image in images)
        return [SimpleNamespace(index=i, outcome="the fake fit's outcome", scale={"given": True}) for i in range(len(images))]

    def fake_write(folder, result, photo, *, source, **kwargs):
        (folder / "fitted.json").write_text(str(source))
        return {"seconds": 0.0, "photo": str(source)}

    monkeypatch.setattr(_photo, "fit_photos", fake_fit)
    monkeypatch.setattr(_photo, "write_fit", fake_write)
    code, out, err = _main(["fit", photos, "-o", tmp_path / "out", "--json"])
    assert code == 0, err
    lines = err.splitlines()  # the skip, then each fitted photo's outcome
    assert lines[0].startswith(f"furfit fit: skipping {photos / 'b-huge.png'}: ") and "at most 4096" in lines[0], err
    assert lines[1:] == [f"furfit fit: {photos / name}: the fake fit's outcome" for name in ("a.png", "c.png")], err
    assert fitted == [(24, 24, 3), (24, 24, 3)]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [".furfit-output", "a", "c"]
    assert (tmp_path / "out" / "c" / "fitted.json").read_text() == str(photos / "c.png")


def test_all_bad_photos_is_exit_2(tmp_path, no_fitting):
    photos = tmp_path / "photos"
    photos.mkdir()
    (photos / "a.png").write_bytes(b"not a png")
    (photos / "b.png").write_bytes(png_bytes(np.zeros((8, 8, 3), np.uint8)))
    code, out, err = _main(["fit", photos, "-o", tmp_path / "out"])
    lines = err.splitlines()
    assert code == 2 and len(lines) == 3 and lines[0].startswith("furfit fit: skipping") and "none of the 2 photos" in lines[2], err
    assert no_fitting == [] and not (tmp_path / "out").exists()
