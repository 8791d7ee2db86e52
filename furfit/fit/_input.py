"""Photo input: the bundled crops, reading and checking an image, cropping, the fit
image's size and resampling, and the starting point a photo gives (its colours)."""

from __future__ import annotations

import dataclasses
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import InvalidInput
from ..model._params import GeneratorSettings
from ..render._patch import PatchView
from ..render._shading import LightingWeights
from . import _stats
from ._space import BOUNDS, NAMES, Base, default_vector, polar_azimuth

_LUMA = np.asarray(_stats.LUMA)


#: The real photo crops shipped in ``data/`` (see ``data/PHOTOS.md``); the first is the default.
BUNDLED_PHOTOS = ("chelsea-crown", "chelsea-forehead", "grass")


def bundled_photo(name: str = BUNDLED_PHOTOS[0]):
    """Path of a bundled photo crop (one of :data:`BUNDLED_PHOTOS`)."""
    from importlib.resources import files

    if name not in BUNDLED_PHOTOS:
        raise InvalidInput(f"unknown bundled photo {name!r}; choose one of {', '.join(BUNDLED_PHOTOS)}")
    return files("furfit.data").joinpath(f"{name}.png")


def as_image(image, what: str = "image") -> np.ndarray:
    """A path (read with :func:`furfit._images.load_image`) or an array, checked to be
    (H, W, 3) finite values in [0, 1], as float32."""
    if isinstance(image, (str, bytes)) or hasattr(image, "__fspath__") or hasattr(image, "read_bytes"):
        from .._images import load_image

        return load_image(image, min_size=_stats.MIN_SIZE)
    array = np.asarray(image)
    if array.ndim != 3 or array.shape[-1] != 3:
        raise InvalidInput(f"{what} must be an RGB array of shape (height, width, 3), got shape {array.shape}")
    if not np.issubdtype(array.dtype, np.floating):
        raise InvalidInput(f"{what} must hold floats in [0, 1], got dtype {array.dtype}")
    array = array.astype(np.float32)
    if not np.isfinite(array).all() or array.min() < 0.0 or array.max() > 1.0:
        raise InvalidInput(f"{what} must hold finite values in [0, 1]")
    return array


def crop_image(image: np.ndarray, crop: Sequence[int] | None) -> np.ndarray:
    """``image[y:y+h, x:x+w]`` for ``crop`` = (x, y, w, h) in pixels, which must lie
    inside the image and be at least 16×16."""
    if crop is None:
        out = image
    else:
        if len(crop) != 4 or not all(isinstance(c, (int, np.integer)) for c in crop):
            raise InvalidInput(f"crop must be four integers X,Y,W,H, got {crop!r}")
        x, y, w, h = (int(c) for c in crop)
        height, width = image.shape[:2]
        if x < 0 or y < 0 or w <= 0 or h <= 0 or x + w > width or y + h > height:
            raise InvalidInput(f"crop {x},{y},{w},{h} (X,Y,W,H) lies outside the {width}×{height} image")
        out = image[y : y + h, x : x + w]
    if min(out.shape[:2]) < _stats.MIN_SIZE:
        raise InvalidInput(f"the image to fit is {out.shape[1]}×{out.shape[0]} pixels; at least {_stats.MIN_SIZE}×{_stats.MIN_SIZE} is needed")
    if float(np.ptp(out @ _LUMA)) < 1e-3:
        raise InvalidInput("the image to fit is flat (no texture to fit)")
    return out


def view_stack(images, views) -> np.ndarray:
    """(V, H, W, 3): one checked array per view, each of its view's size."""
    if isinstance(images, np.ndarray) and images.ndim == 3:
        images = [images]
    images = [as_image(image, "each image of a multi-view target") for image in images]
    if len(images) != len(views):
        raise InvalidInput(f"a multi-view target needs one image per view ({len(views)}), got {len(images)}")
    for image, view in zip(images, views):
        if image.shape[:2] != (view.height, view.width):
            raise InvalidInput(f"an image of a multi-view target is {image.shape[1]}×{image.shape[0]} but its view is {view.width}×{view.height}")
    if len({image.shape for image in images}) != 1:
        raise InvalidInput("every view of a multi-view target must have the same size")
    return np.stack(images)


def fit_shape(shape: tuple[int, int], fit_size: int) -> tuple[int, int]:
    """(height, width) of the fit image for a crop of ``shape``: longer side ``fit_size``
    at most, aspect kept."""
    h, w = shape
    factor = max(h, w) / fit_size
    if factor <= 1.0:
        return h, w
    return max(_stats.MIN_SIZE, round(h / factor)), max(_stats.MIN_SIZE, round(w / factor))


def downsample(image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Antialiased resize of ``image`` to ``shape`` (a box-like triangle filter)."""
    if tuple(image.shape[:2]) == tuple(shape):
        return np.asarray(image, np.float32)
    return np.asarray(jax.image.resize(jnp.asarray(image), (*shape, 3), method="linear", antialias=True), np.float32)


def base_colours(image: np.ndarray, view: PatchView) -> Base:
    """Starting fur and skin colours from a photo: the chromaticity of its brightest 30 %
    and darkest 10 % of pixels, at the luminance of ``view``'s fur and skin colours
    (exposure, fitted at the end, takes up the absolute brightness)."""
    pixels = image.reshape(-1, 3)
    order = np.argsort(pixels @ _LUMA)
    n = len(order)
    bright = pixels[order[int(0.7 * n) :]].mean(axis=0)
    dark = pixels[order[: max(1, int(0.1 * n))]].mean(axis=0)

    def at_luminance(colour, reference):
        colour = np.maximum(colour, 1e-3)
        return tuple(float(c) for c in np.clip(colour * float(np.asarray(reference) @ _LUMA) / float(colour @ _LUMA), 0.0, 1.0))

    return Base(at_luminance(bright, view.fur_colour), at_luminance(dark, view.skin_colour), 1.0)



def starting_point(image: np.ndarray, view: PatchView, weights: LightingWeights, settings: GeneratorSettings, fixed: dict, lighting: bool) -> tuple[np.ndarray, Base]:
    """The full parameter vector (defaults, then ``fixed``) and the base colours."""
    full = default_vector(view, weights, settings)
    for name, value in fixed.items():
        if name in BOUNDS:
            full[NAMES.index(name)] = value
    if "light_direction" in fixed:
        polar, azimuth = polar_azimuth(fixed["light_direction"])
        full[NAMES.index("light_polar")], full[NAMES.index("light_azimuth")] = polar, azimuth
    # Lighting needs absolute colours: take the view's (or the fixed) ones, not the photo's.
    if lighting:
        base = Base(tuple(np.asarray(view.fur_colour, float)), tuple(np.asarray(view.skin_colour, float)), float(view.exposure))
    else:
        base = base_colours(image, view)
    base = dataclasses.replace(
        base,
        fur_colour=tuple(float(c) for c in fixed.get("fur_colour", base.fur_colour)),
        skin_colour=tuple(float(c) for c in fixed.get("skin_colour", base.skin_colour)),
        exposure=float(fixed.get("exposure", base.exposure)),
    )
    return full, base
