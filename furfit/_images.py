"""Reading and writing images safely.

:func:`load_image` reads any file Pillow can decode into one float32 RGB convention and
turns every way a file can be bad into a :class:`~furfit.FurfitError`:

* size: the pixel count is checked from the header *before* any pixel is decoded, so a
  40000×40000 header (a "decompression bomb") costs nothing and raises
  :class:`~furfit.ResourceLimit` with the count; Pillow's own bomb error is mapped too;
* corrupt, truncated or non-image files: :class:`~furfit.CorruptFile` naming the file;
* missing, unreadable files or folders, images smaller than ``min_size``:
  :class:`~furfit.InvalidInput`.

Conversions (values as stored, no colour management; an ICC profile is ignored):

====================  =========================================================
mode                  becomes
====================  =========================================================
``1``, ``L``          grey copied to R, G and B
``P`` (palette)       the palette's colours (its transparency as alpha, below)
``I;16*``             16-bit values / 65535 (PNG/TIFF 16-bit grey)
``I``                 32-bit integers holding 16-bit data (/ 65535); others refused
``F``                 floats taken as [0, 1], clipped; NaN/inf refused
16-bit RGB(A)         Pillow keeps the high byte, so / 255 is the 16-bit value / 65535
                      to 8-bit precision
``CMYK``, ``YCbCr``…  Pillow's conversion to RGB
alpha (``LA``, …)     composited over ``background`` (default black, i.e. colour ×
                      alpha, premultiplied); ``background=None`` drops alpha
====================  =========================================================

The EXIF orientation tag is applied (a phone photo comes out upright); for animated or
multi-page files the first frame is read.
"""

from __future__ import annotations

import io
import os
import re
import warnings

import numpy as np
from jaxtyping import Float

from ._errors import CorruptFile, InvalidInput, ResourceLimit, check_limit, limit
from ._io import check_readable, write_bytes_atomic

_ALPHA_MODES = {"LA", "La", "PA", "RGBA", "RGBa"}
_BIG_HINT = "downscale or crop it, or set FURFIT_MAX_IMAGE_PIXELS if the machine has the memory"


def _corrupt(path, error: BaseException) -> CorruptFile:
    reason = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
    return CorruptFile(f"{path}: not a readable image ({reason})")


def _pixels(image, path) -> np.ndarray:
    """Pillow image -> float32 (H, W, C) in [0, 1], C = 1, 3 or 4 (last = alpha)."""
    mode = image.mode
    if mode.startswith("I;16"):
        return (np.asarray(image.convert("I"), dtype=np.float32) / 65535.0)[..., None]
    if mode == "I":
        data = np.asarray(image)
        if data.size and (data.min() < 0 or data.max() > 65535):
            raise CorruptFile(f"{path}: 32-bit integer pixels outside the 16-bit range are not supported")
        return (data.astype(np.float32) / 65535.0)[..., None]
    if mode == "F":
        data = np.asarray(image, dtype=np.float32)
        if not np.isfinite(data).all():
            raise CorruptFile(f"{path}: floating-point image contains NaN or infinite values")
        return np.clip(data, 0.0, 1.0)[..., None]
    if mode in ("1", "L"):
        target = "L"
    elif mode == "P":
        target = "RGBA" if "transparency" in image.info else "RGB"
    elif mode in _ALPHA_MODES:
        target = "LA" if mode in ("LA", "La") else "RGBA"
    else:
        target = "RGB"
    data = np.asarray(image if mode == target else image.convert(target), dtype=np.float32) / 255.0
    return data if data.ndim == 3 else data[..., None]


def _to_rgb(data: np.ndarray, background) -> np.ndarray:
    channels = data.shape[-1]
    colour, alpha = (data[..., :-1], data[..., -1:]) if channels in (2, 4) else (data, None)
    if colour.shape[-1] == 1:
        colour = np.repeat(colour, 3, axis=-1)
    if alpha is not None and background is not None:
        colour = colour * alpha + np.asarray(background, dtype=np.float32) * (1.0 - alpha)
    return np.ascontiguousarray(colour, dtype=np.float32)


def load_image(
    path: str | os.PathLike,
    *,
    max_pixels: int | None = None,
    min_size: int = 1,
    background: tuple[float, float, float] | None = (0.0, 0.0, 0.0),
) -> Float[np.ndarray, "H W 3"]:
    """Read the image at ``path`` as float32 RGB, shape (H, W, 3), values in [0, 1].

    ``max_pixels`` bounds W·H (default: the ``image_pixels`` limit, 40 M, raised with
    ``FURFIT_MAX_IMAGE_PIXELS``), checked from the header before decoding; ``min_size``
    is the smallest accepted width and height. Transparent pixels are composited over
    ``background`` (RGB in [0, 1]; black by default) or, with ``None``, alpha is dropped.
    Conversions are listed in the module docstring.
    """
    from PIL import Image, ImageOps

    if background is not None:
        background = tuple(float(c) for c in background)
        if len(background) != 3 or not all(0.0 <= c <= 1.0 for c in background):
            raise InvalidInput(f"background must be three numbers in [0, 1], got {background!r}")
    if not isinstance(min_size, int) or min_size < 1:
        raise InvalidInput(f"min_size must be an integer >= 1, got {min_size!r}")
    bound = limit("image_pixels") if max_pixels is None else max_pixels
    if not isinstance(bound, int) or bound < 1:
        raise InvalidInput(f"max_pixels must be an integer >= 1, got {max_pixels!r}")
    source = check_readable(path, what="image")
    with warnings.catch_warnings():
        # Our bound, checked below from the header, replaces Pillow's global warning.
        warnings.simplefilter("ignore", Image.DecompressionBombWarning)
        # Pillow warns (to stderr) of metadata it skips, e.g. "Corrupt EXIF data"; the
        # pixels are still checked, and the CLI's error output stays one line.
        warnings.filterwarnings("ignore", category=UserWarning, module=r"PIL\.")
        try:
            image = Image.open(source)
        except Image.DecompressionBombError as error:  # above twice Pillow's own bound
            count = re.search(r"\((\d+) pixels\)", str(error))
            size = f"{int(count.group(1)):,} pixels" if count else "too many pixels"
            raise ResourceLimit(f"{source}: image header claims {size}, more than the limit of {bound:,}", hint=_BIG_HINT) from None
        except Image.UnidentifiedImageError:
            raise CorruptFile(f"{source}: not an image, or a format Pillow cannot read") from None
        except Exception as error:  # any decoder failure on bytes we did not make
            raise _corrupt(source, error) from None
        with image:
            width, height = image.size
            if width * height > bound:
                raise ResourceLimit(
                    f"{source}: image is {width}x{height} = {width * height:,} pixels, more than the limit of {bound:,}",
                    hint=_BIG_HINT,
                )
            try:
                image.load()
                upright = ImageOps.exif_transpose(image)
                data = _pixels(upright, source)
            except (CorruptFile, InvalidInput):
                raise
            except MemoryError:
                raise ResourceLimit(f"{source}: not enough memory to decode a {width}x{height} image") from None
            except Exception as error:  # truncated data, bad checksums, broken EXIF …
                raise _corrupt(source, error) from None
    if min(data.shape[:2]) < min_size:  # after decoding, so a damaged small file is called corrupt
        raise InvalidInput(f"{source}: image is {data.shape[1]}x{data.shape[0]} pixels; at least {min_size}x{min_size} is needed")
    return _to_rgb(data, background)


#: Output formats by file extension (:func:`image_format`).
FORMATS = {".png": "PNG", ".jpg": "JPEG", ".jpeg": "JPEG", ".webp": "WEBP"}


def image_format(path: str | os.PathLike) -> str:
    """Pillow's format name for writing ``path``, from its extension (:data:`FORMATS`);
    :class:`~furfit.InvalidInput` naming the file for any other extension."""
    suffix = os.path.splitext(os.fsdecode(path))[1].lower()
    if suffix not in FORMATS:
        raise InvalidInput(f"cannot write image {os.fsdecode(path)}: the format follows the extension, which must be {', '.join(FORMATS)} (got {suffix or 'none'})")
    return FORMATS[suffix]


def _as_uint8(image) -> np.ndarray:
    """(H, W), (H, W, 3) or (H, W, 4) uint8 from uint8 or floats in [0, 1] (clipped)."""
    data = np.asarray(image)
    if data.ndim == 3 and data.shape[-1] == 1:
        data = data[..., 0]
    if not (data.ndim == 2 or (data.ndim == 3 and data.shape[-1] in (3, 4))) or 0 in data.shape:
        raise InvalidInput(f"image must have shape (H, W), (H, W, 3) or (H, W, 4), got {data.shape}")
    if data.dtype == np.uint8:
        return data
    if np.issubdtype(data.dtype, np.floating) or data.dtype == np.bool_:
        data = data.astype(np.float32)
        if not np.isfinite(data).all():
            raise InvalidInput("image contains NaN or infinite values")
        return np.round(np.clip(data, 0.0, 1.0) * 255.0).astype(np.uint8)
    raise InvalidInput(f"image must be uint8 or floating point, got {data.dtype}")


def encode_image(image, *, format: str = "PNG", what: str = "image") -> bytes:
    """``image`` (as :func:`save_png` takes it) encoded as ``format`` ("PNG", "JPEG",
    "WEBP"; JPEG drops alpha, quality 95). ``what`` names it in a size error."""
    from PIL import Image

    pixels = _as_uint8(image)
    check_limit("image_pixels", pixels.shape[0] * pixels.shape[1], what=what)
    picture = Image.fromarray(np.ascontiguousarray(pixels))
    if format == "JPEG" and picture.mode == "RGBA":
        picture = picture.convert("RGB")
    buffer = io.BytesIO()
    picture.save(buffer, format=format, **({"quality": 95} if format in ("JPEG", "WEBP") else {}))
    return buffer.getvalue()


def save_image(path: str | os.PathLike, image) -> None:
    """Write ``image`` to ``path`` atomically in the format its extension names
    (:func:`image_format`: PNG, JPEG or WebP)."""
    write_bytes_atomic(path, encode_image(image, format=image_format(path), what=f"image for {path}"))


def save_png(path: str | os.PathLike, image) -> None:
    """Write ``image`` to ``path`` as an 8-bit PNG, atomically (``furfit._io``).

    ``image``: (H, W) grey, (H, W, 3) RGB or (H, W, 4) RGBA; uint8 as is, floats in
    [0, 1] (clipped, rounded to 1/255). NaN or infinite values raise
    :class:`~furfit.InvalidInput`, as do other shapes and dtypes.
    """
    write_bytes_atomic(path, encode_image(image, what=f"image for {path}"))


def labelled_panels(images, labels, *, min_size: int = 256, gap: int = 4, strip: int = 22):
    """Images side by side, each enlarged by a whole factor (pixels kept square and sharp)
    until its shorter side is at least ``min_size``, under a white ``strip`` naming it."""
    from PIL import Image, ImageDraw, ImageFont

    factor = max(1, -(-min_size // min(min(image.shape[:2]) for image in images)))
    panels = [np.repeat(np.repeat(np.clip(np.asarray(image, np.float32), 0, 1), factor, axis=0), factor, axis=1) for image in images]
    height = max(panel.shape[0] for panel in panels) + strip
    width = sum(panel.shape[1] for panel in panels) + gap * (len(panels) - 1)
    canvas = Image.new("RGB", (width, height), "white")
    draw = ImageDraw.Draw(canvas)
    font = ImageFont.load_default(size=strip - 6)
    x = 0
    for panel, label in zip(panels, labels):
        canvas.paste(Image.fromarray(np.round(panel * 255).astype(np.uint8)), (x, strip))
        draw.text((x + 4, 2), label, fill="black", font=font)
        x += panel.shape[1] + gap
    return np.asarray(canvas, np.float32) / 255.0
