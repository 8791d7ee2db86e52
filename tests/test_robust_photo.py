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
    assert code == 2 and "OpenGL" in err and "install" in err and err.count("\n") == 1, err
    assert time.perf_counter() - start < 5.0, f"found no GL only after {time.perf_counter() - start:.1f} s"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fur.png"]
