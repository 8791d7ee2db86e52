"""furfit._images: load_image's conversions and bounds, save_png, the image corpus, and a
hypothesis fuzz over encoded, truncated and bit-flipped images (issue 9, issue 6's bad
photos)."""

from __future__ import annotations

import time

import numpy as np
import pytest
from hypothesis import strategies as st
from _robust_fuzz import fuzz, mutate
from make_fuzz_corpus import CORPUS, EXPECTED, encoded, gif_header_only, jpeg_with_orientation, png_bytes, png_header_only
from PIL import Image

import furfit
from furfit._images import load_image, save_png



def _write(tmp_path, name, data: bytes):
    path = tmp_path / name
    path.write_bytes(data)
    return path


def _pil_file(tmp_path, name, image, **options):
    path = tmp_path / name
    image.save(path, **options)
    return path


RGB = np.array([[[0, 128, 255], [10, 20, 30]], [[255, 255, 255], [1, 2, 3]]], np.uint8)


def test_rgb_png_is_value_over_255(tmp_path):
    out = load_image(_write(tmp_path, "a.png", png_bytes(RGB)))
    assert out.dtype == np.float32 and out.shape == (2, 2, 3)
    np.testing.assert_allclose(out, RGB / 255.0, atol=1e-7)


def test_grey_is_copied_to_three_channels(tmp_path):
    grey = np.array([[0, 64], [128, 255]], np.uint8)
    out = load_image(_write(tmp_path, "g.png", png_bytes(grey)))
    np.testing.assert_allclose(out, np.repeat(grey[..., None] / 255.0, 3, axis=-1), atol=1e-7)


def test_one_bit_and_cmyk_modes(tmp_path):
    bits = Image.fromarray(np.array([[0, 255], [255, 0]], np.uint8)).convert("1")
    out = load_image(_pil_file(tmp_path, "b.png", bits))
    np.testing.assert_array_equal(out[..., 0], [[0, 1], [1, 0]])
    cmyk = Image.new("CMYK", (3, 2), (0, 255, 0, 0))  # full magenta ink: RGB (255, 0, 255)
    out = load_image(_pil_file(tmp_path, "c.jpg", cmyk, quality=100))
    np.testing.assert_allclose(out[0, 0], [1, 0, 1], atol=0.02)


@pytest.mark.parametrize("background", [(0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (0.2, 0.4, 0.6)])
def test_rgba_is_composited_over_the_background(tmp_path, background):
    rgba = np.array([[[255, 0, 0, 255], [0, 255, 0, 128]], [[0, 0, 255, 0], [100, 100, 100, 64]]], np.uint8)
    out = load_image(_write(tmp_path, "a.png", png_bytes(rgba)), background=background)
    alpha = rgba[..., 3:] / 255.0
    expected = rgba[..., :3] / 255.0 * alpha + np.array(background) * (1 - alpha)
    np.testing.assert_allclose(out, expected, atol=1e-6)


def test_alpha_dropped_without_background(tmp_path):
    rgba = np.array([[[255, 0, 0, 0], [0, 255, 0, 128]]], np.uint8)
    out = load_image(_write(tmp_path, "a.png", png_bytes(rgba)), background=None)
    np.testing.assert_allclose(out, rgba[..., :3] / 255.0, atol=1e-7)


def test_grey_alpha_composited(tmp_path):
    la = np.array([[[200, 255], [200, 0]]], np.uint8)
    out = load_image(_write(tmp_path, "la.png", png_bytes(la)), background=(1.0, 1.0, 1.0))
    np.testing.assert_allclose(out[0, :, 0], [200 / 255, 1.0], atol=1e-6)


def test_16_bit_grey_is_exact(tmp_path):
    grey = np.array([[0, 1, 257], [32768, 65534, 65535]], np.uint16)
    out = load_image(_write(tmp_path, "g16.png", png_bytes(grey, depth=16)))
    np.testing.assert_allclose(out[..., 1], grey / 65535.0, atol=1e-7)


def test_16_bit_rgb_scaled_to_8_bit_precision(tmp_path):
    rgb16 = np.array([[[0, 1000, 65535], [40000, 20000, 300]]], np.uint16)
    out = load_image(_write(tmp_path, "c16.png", png_bytes(rgb16, depth=16)))
    np.testing.assert_allclose(out, rgb16 / 65535.0, atol=1 / 255)  # Pillow keeps the high byte


def test_16_bit_rgba_composited(tmp_path):
    rgba16 = np.array([[[65535, 0, 0, 65535], [0, 65535, 0, 0]]], np.uint16)
    out = load_image(_write(tmp_path, "c16a.png", png_bytes(rgba16, depth=16)))
    np.testing.assert_allclose(out, [[[1, 0, 0], [0, 0, 0]]], atol=1 / 255)


def test_palette_with_transparency(tmp_path):
    palette = np.array([[255, 0, 0], [0, 0, 255], [0, 255, 0]], np.uint8)
    indices = np.array([[0, 1, 2]], np.uint8)
    path = _write(tmp_path, "p.png", png_bytes(indices, palette=palette, transparency=b"\xff\x00"))
    out = load_image(path, background=(1.0, 1.0, 1.0))
    np.testing.assert_allclose(out[0], [[1, 0, 0], [1, 1, 1], [0, 1, 0]], atol=1e-6)  # index 1 fully transparent


def test_palette_gif(tmp_path):
    image = Image.fromarray(RGB).convert("P")
    out = load_image(_pil_file(tmp_path, "p.gif", image))
    assert out.shape == (2, 2, 3)
    np.testing.assert_allclose(out, np.asarray(image.convert("RGB")) / 255.0, atol=1e-7)


def test_float_and_int_tiffs(tmp_path):
    values = np.array([[0.0, 0.25], [1.5, -1.0]], np.float32)
    out = load_image(_pil_file(tmp_path, "f.tif", Image.fromarray(values, mode="F")))
    np.testing.assert_allclose(out[..., 0], np.clip(values, 0, 1))
    ints = np.array([[0, 65535]], np.int32)
    out = load_image(_pil_file(tmp_path, "i.tif", Image.fromarray(ints, mode="I")))
    np.testing.assert_allclose(out[..., 0], [[0, 1]])


def test_float_tiff_with_nan_is_corrupt(tmp_path):
    path = _pil_file(tmp_path, "nan.tif", Image.fromarray(np.array([[np.nan, 0.5]], np.float32), mode="F"))
    with pytest.raises(furfit.CorruptFile, match="NaN"):
        load_image(path)


def test_int_tiff_outside_16_bits_is_refused(tmp_path):
    path = _pil_file(tmp_path, "i32.tif", Image.fromarray(np.array([[0, 1 << 20]], np.int32), mode="I"))
    with pytest.raises(furfit.CorruptFile, match="16-bit"):
        load_image(path)


@pytest.mark.parametrize("orientation, turn", [(1, 0), (3, 2), (6, -1), (8, 1)])
def test_exif_orientation_applied(tmp_path, orientation, turn):
    pixels = np.zeros((16, 32, 3), np.uint8)
    pixels[:, :16] = 255  # left half white
    out = load_image(_write(tmp_path, "o.jpg", jpeg_with_orientation(pixels, orientation)))
    expected = np.rot90(pixels, turn) / 255.0  # EXIF 6 = rotate 90° clockwise to view
    assert out.shape == expected.shape
    assert np.abs(out - expected).mean() < 0.03


def test_one_pixel_image_and_min_size(tmp_path):
    path = _write(tmp_path, "1.png", png_bytes(np.array([[[10, 20, 30]]], np.uint8)))
    np.testing.assert_allclose(load_image(path), [[[10 / 255, 20 / 255, 30 / 255]]], atol=1e-7)
    with pytest.raises(furfit.InvalidInput, match=r"1x1 pixels; at least 8x8"):
        load_image(path, min_size=8)


def test_huge_header_is_refused_before_decoding(tmp_path):
    path = _write(tmp_path, "bomb.png", png_header_only(40000, 40000))
    start = time.perf_counter()
    with pytest.raises(furfit.ResourceLimit, match="1,600,000,000 pixels") as caught:
        load_image(path)
    assert time.perf_counter() - start < 1.0  # header only: no 4.8 GB allocation
    assert "bomb.png" in str(caught.value) and "FURFIT_MAX_IMAGE_PIXELS" in caught.value.hint


def test_header_below_pillows_bound_but_above_ours(tmp_path):
    path = _write(tmp_path, "big.png", png_header_only(8000, 6000))
    with pytest.raises(furfit.ResourceLimit, match=r"8000x6000 = 48,000,000 pixels, more than the limit of 40,000,000"):
        load_image(path)


def test_max_pixels_argument_and_environment(tmp_path, monkeypatch):
    path = _write(tmp_path, "a.png", png_bytes(np.zeros((6, 8), np.uint8)))
    with pytest.raises(furfit.ResourceLimit, match="48 pixels"):
        load_image(path, max_pixels=47)
    assert load_image(path, max_pixels=48).shape == (6, 8, 3)
    monkeypatch.setenv("FURFIT_MAX_IMAGE_PIXELS", "10")
    with pytest.raises(furfit.ResourceLimit, match="limit of 10"):
        load_image(path)
    monkeypatch.setenv("FURFIT_MAX_IMAGE_PIXELS", "lots")
    with pytest.raises(furfit.InvalidInput, match="FURFIT_MAX_IMAGE_PIXELS must be an integer"):
        load_image(path)


def test_huge_gif_header(tmp_path):
    with pytest.raises(furfit.ResourceLimit, match="pixels"):
        load_image(_write(tmp_path, "bomb.gif", gif_header_only(65535, 65535)))


@pytest.mark.parametrize(
    "content",
    [b"", b"hello, not an image", b"\x89PNG\r\n\x1a\n", b"GIF89a", b"\xff\xd8\xff", b"BM" + b"\0" * 60, b"II*\0" + b"\xff" * 20],
    ids=["empty", "text", "png-signature", "gif-signature", "jpeg-soi", "bmp-zeros", "tiff-junk"],
)
def test_not_an_image_is_corrupt_and_named(tmp_path, content):
    path = _write(tmp_path, "photo.png", content)
    with pytest.raises(furfit.CorruptFile, match="photo.png"):
        load_image(path)


@pytest.mark.parametrize("fmt", ["PNG", "JPEG", "GIF", "BMP", "TIFF", "WEBP"])
def test_truncated_files_are_corrupt(tmp_path, fmt):
    pixels = np.random.default_rng(0).integers(0, 255, (32, 32, 3), dtype=np.uint8)
    data = encoded(pixels, fmt)
    assert load_image(_write(tmp_path, "whole", data)).shape == (32, 32, 3)
    with pytest.raises(furfit.CorruptFile, match="truncated"):
        load_image(_write(tmp_path, "truncated", data[: len(data) * 2 // 3]))


def test_missing_file_and_folder_are_invalid_input(tmp_path):
    with pytest.raises(furfit.InvalidInput, match="does not exist"):
        load_image(tmp_path / "nope.png")
    with pytest.raises(furfit.InvalidInput, match="is a folder"):
        load_image(tmp_path)


def test_bad_arguments(tmp_path):
    path = _write(tmp_path, "a.png", png_bytes(RGB))
    for kwargs, match in [({"background": (2, 0, 0)}, "background"), ({"min_size": 0}, "min_size"), ({"max_pixels": 0}, "max_pixels")]:
        with pytest.raises(furfit.InvalidInput, match=match):
            load_image(path, **kwargs)


IMAGES = sorted(name for name in EXPECTED if name.startswith("image-"))


@pytest.mark.parametrize("name", IMAGES)
def test_corpus(name):
    path = CORPUS / name
    if EXPECTED[name] == "ok":
        out = load_image(path)
        assert out.dtype == np.float32 and out.ndim == 3 and out.shape[2] == 3
        assert np.isfinite(out).all() and out.min() >= 0 and out.max() <= 1
    else:
        with pytest.raises(getattr(furfit, EXPECTED[name])) as caught:
            load_image(path)
        assert name in str(caught.value)


def test_corpus_is_current():
    """The committed corpus is what tests/make_fuzz_corpus.py writes (regenerate it)."""
    from make_fuzz_corpus import corpus_files

    files = {name: content for name, content in corpus_files().items() if name.startswith("image-")}
    assert sorted(files) == IMAGES
    for name, content in files.items():
        assert (CORPUS / name).read_bytes() == content, f"rerun python tests/make_fuzz_corpus.py ({name} differs)"


# --- save_png -------------------------------------------------------------------------


@pytest.mark.parametrize("shape", [(5, 7), (5, 7, 1), (5, 7, 3), (5, 7, 4)])
def test_save_png_round_trip(tmp_path, shape):
    image = np.random.default_rng(1).random(shape).astype(np.float32)
    path = tmp_path / "out.png"
    save_png(path, image)
    back = np.asarray(Image.open(path), dtype=np.float32) / 255.0
    np.testing.assert_allclose(back.reshape(image.shape), image, atol=0.5 / 255 + 1e-6)
    if len(shape) == 3 and shape[2] == 3:
        np.testing.assert_allclose(load_image(path), image, atol=0.5 / 255 + 1e-6)


def test_save_png_uint8_exact_and_clips_floats(tmp_path):
    save_png(tmp_path / "u.png", RGB)
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "u.png")), RGB)
    save_png(tmp_path / "f.png", np.array([[-0.5, 1.5]], np.float64))
    np.testing.assert_array_equal(np.asarray(Image.open(tmp_path / "f.png")), [[0, 255]])


@pytest.mark.parametrize(
    "image, match",
    [
        (np.array([[np.nan, 0.0]]), "NaN"),
        (np.zeros((4, 4, 2)), "shape"),
        (np.zeros((0, 4, 3)), "shape"),
        (np.zeros(4), "shape"),
        (np.zeros((4, 4, 3), np.int64), "uint8 or floating"),
    ],
)
def test_save_png_bad_image_writes_nothing_and_keeps_old(tmp_path, image, match):
    path = tmp_path / "keep.png"
    path.write_bytes(b"old")
    with pytest.raises(furfit.InvalidInput, match=match):
        save_png(path, image)
    assert path.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.png"]


# --- fuzz -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("image-fuzz")


def _encode(pixels: np.ndarray, kind: str) -> bytes:
    if kind == "png16":
        return png_bytes(pixels.astype(np.uint16) * 257, depth=16)
    if kind == "png-palette":
        return png_bytes(pixels[..., 0] % 4, palette=np.array([[0, 0, 0], [255, 0, 0], [0, 255, 0], [9, 9, 9]]), transparency=b"\x00\x80")
    if kind == "png-grey":
        return png_bytes(pixels[..., 0])
    if kind == "png-rgba":
        return png_bytes(np.dstack([pixels, pixels[..., :1]]))
    options = {"JPEG": {"quality": 80}, "WEBP": {"quality": 80}}.get(kind, {})
    return encoded(pixels, kind, **options)


KINDS = ["png-grey", "png-rgba", "png16", "png-palette", "PNG", "JPEG", "GIF", "BMP", "TIFF", "WEBP"]


@st.composite
def mangled_images(draw):
    height, width = draw(st.integers(1, 12)), draw(st.integers(1, 12))
    seed = draw(st.integers(0, 2**16))
    pixels = np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)
    return mutate(draw, _encode(pixels, draw(st.sampled_from(KINDS))), header=64, keep=True)  # headers come first: hit them often


@fuzz(600, mangled_images())
def test_fuzz_load_image_never_crashes(fuzz_dir, data):
    path = fuzz_dir / "fuzzed"
    path.write_bytes(data)
    try:
        out = load_image(path, max_pixels=1_000_000)
    except furfit.FurfitError as error:
        assert str(path) in str(error)
        return
    assert out.dtype == np.float32 and out.ndim == 3 and out.shape[2] == 3
    assert np.isfinite(out).all() and out.min() >= 0.0 and out.max() <= 1.0


test_fuzz_load_image_never_crashes_long = test_fuzz_load_image_never_crashes.long


@fuzz(150, st.integers(0, 70000), st.integers(0, 70000), st.sampled_from(["png", "gif"]))
def test_fuzz_header_sizes(fuzz_dir, width, height, kind):
    """Any claimed size: refused by the bound (quickly), or decoded, or corrupt (the
    token pixel data fills only the smallest frames)."""
    if kind == "gif":
        width, height = min(width, 65535), min(height, 65535)
    path = fuzz_dir / f"header.{kind}"
    path.write_bytes(png_header_only(width, height) if kind == "png" else gif_header_only(width, height))
    try:
        out = load_image(path, max_pixels=4096)
    except furfit.FurfitError as error:
        assert width * height <= 4096 or isinstance(error, furfit.ResourceLimit), error
        return
    assert 0 < width * height <= 4096 and out.shape == (height, width, 3)


test_fuzz_header_sizes_long = test_fuzz_header_sizes.long
