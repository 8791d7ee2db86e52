"""An independent judge of fits to real photos (issue 18 item 4): a texture distance the
fitter's loss does not use, the floor it has between two patches of one coat, and the
held-out crops it is measured on.

The fitter's statistics (:mod:`furfit.fit._stats`) are colour moments, coverage, a
binned power spectrum, oriented filter energies and structure-tensor coherence. The
judge uses none of them: it compares the *distributions* of features of a small
convolutional network with fixed random filters (nothing learned, nothing downloaded),
by the sliced Wasserstein distance, on the CIELAB lightness with each image's mean taken
out; the mean colour is judged apart, as a CIEDE2000 colour difference of the two
images' mean CIELAB colours (:func:`colour_delta_e`).

:func:`texture_distance` is zero for identical images, symmetric, and blind to the
images' sizes (quantiles, not pixels, are compared), so a crop, its neighbour and a
render of another size can be compared.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from jaxtyping import Float

from .._errors import InvalidInput

#: Random-filter network: (kernel size, channels out) per layer; each layer is a valid
#: convolution, ReLU, then a 2×2 average pool before the next.
LAYERS = ((5, 16), (3, 16), (3, 16))
#: Random projections of each layer's feature vectors, and quantiles compared per projection.
PROJECTIONS, QUANTILES = 64, 64
#: The seed of the filters and projections: fixed, so that every distance is comparable.
SEED = 20


@dataclasses.dataclass(frozen=True)
class HeldOutCrop:
    """A crop ``box`` (x, y, width, height, pixels) of the photo ``source`` and the
    neighbouring crop ``neighbour`` of the same coat that sets its floor."""

    name: str
    source: str
    box: tuple[int, int, int, int]
    neighbour: tuple[int, int, int, int]
    held_out: bool = True


#: The photos of ``furfit bench photos``. The held-out crops were chosen (by looking at
#: where the photos show fur or grass) before any measurement and are never tuned on;
#: the bundled crops (data/PHOTOS.md) follow, for comparison. See data/PHOTOS.md.
PHOTOS = (
    HeldOutCrop("chelsea-brow-left", "chelsea", (16, 0, 96, 80), (16, 80, 96, 80)),
    HeldOutCrop("chelsea-cheek-left", "chelsea", (0, 180, 96, 80), (96, 180, 96, 80)),
    HeldOutCrop("grass-top-left", "grass", (0, 0, 96, 96), (96, 0, 96, 96)),
    HeldOutCrop("grass-bottom-right", "grass", (416, 416, 96, 96), (320, 416, 96, 96)),
    # The second held-out set (NEW_HELD_OUT), chosen 17 Dec 2026 15:30 UTC before the
    # fine-strand work on the coat stage, apart from every crop and neighbour here and in
    # bench/coat_tuning.py; measured once, at the end.
    HeldOutCrop("chelsea-under-eye-left", "chelsea", (112, 152, 44, 28), (156, 152, 44, 28)),
    HeldOutCrop("grass-right-upper", "grass", (400, 96, 96, 96), (400, 192, 96, 96)),
    HeldOutCrop("grass-top-middle", "grass", (200, 0, 96, 96), (296, 0, 96, 96)),
    HeldOutCrop("chelsea-crown", "chelsea", (112, 0, 96, 80), (16, 0, 96, 80), held_out=False),
    HeldOutCrop("chelsea-forehead", "chelsea", (200, 0, 96, 80), (200, 80, 96, 80), held_out=False),
    HeldOutCrop("grass", "grass", (200, 200, 96, 96), (296, 200, 96, 96), held_out=False),
)

#: The second held-out set's names (see above).
NEW_HELD_OUT = ("chelsea-under-eye-left", "grass-right-upper", "grass-top-middle")


def source_photo(name: str) -> Float[np.ndarray, "h w 3"]:
    """The whole source photo ``name`` ("chelsea" or "grass", from scikit-image's data),
    float32 RGB in [0, 1] (grass, grey, repeated on the three channels)."""
    import skimage.data

    sources = {"chelsea": skimage.data.chelsea, "grass": skimage.data.grass}
    if name not in sources:
        raise InvalidInput(f"source must be one of {', '.join(sources)}, got {name!r}")
    image = sources[name]().astype(np.float32) / 255.0
    return np.repeat(image[..., None], 3, axis=2) if image.ndim == 2 else image


def cut(image: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
    """``image[y:y+h, x:x+w]`` for ``box`` (x, y, w, h); a box outside the image raises."""
    x, y, w, h = box
    if x < 0 or y < 0 or x + w > image.shape[1] or y + h > image.shape[0]:
        raise InvalidInput(f"crop {box} lies outside the {image.shape[1]}x{image.shape[0]} image")
    return image[y : y + h, x : x + w]


def _filters() -> list[np.ndarray]:
    """The network's filters (k, k, in, out): Gaussian, each zero-mean with unit norm."""
    rng = np.random.default_rng(SEED)
    filters, channels = [], 1
    for size, out in LAYERS:
        w = rng.standard_normal((size, size, channels, out))
        w -= w.mean(axis=(0, 1, 2), keepdims=True)
        w /= np.linalg.norm(w.reshape(-1, out), axis=0)
        filters.append(w.astype(np.float32))
        channels = out
    return filters


_FILTERS = _filters()
_DIRECTIONS = {}


def _directions(channels: int) -> np.ndarray:
    """(channels, PROJECTIONS) fixed random unit directions."""
    if channels not in _DIRECTIONS:
        d = np.random.default_rng(SEED + channels).standard_normal((channels, PROJECTIONS))
        _DIRECTIONS[channels] = (d / np.linalg.norm(d, axis=0)).astype(np.float32)
    return _DIRECTIONS[channels]


def _lightness(image) -> np.ndarray:
    """CIELAB L* / 100 of an (H, W, 3) image in [0, 1], its mean taken out."""
    from skimage.color import rgb2lab

    image = np.asarray(image, np.float32)
    if image.ndim != 3 or image.shape[2] != 3:
        raise InvalidInput(f"image must have shape (H, W, 3), got {image.shape}")
    if image.shape[0] < 16 or image.shape[1] < 16:
        raise InvalidInput(f"image must be at least 16x16 pixels, got {image.shape[1]}x{image.shape[0]}")
    lightness = rgb2lab(np.clip(image, 0.0, 1.0))[..., 0] / 100.0
    return (lightness - lightness.mean()).astype(np.float32)


def features(image) -> list[np.ndarray]:
    """Per layer, the (N, C) feature vectors of ``image``: the lightness itself (C = 1),
    then each random-filter layer's ReLU outputs."""
    from numpy.lib.stride_tricks import sliding_window_view

    h = _lightness(image)[..., None]
    layers = [h.reshape(-1, 1)]
    for n, w in enumerate(_FILTERS):
        if n:
            rows, cols = (h.shape[0] // 2) * 2, (h.shape[1] // 2) * 2
            h = h[:rows, :cols].reshape(rows // 2, 2, cols // 2, 2, -1).mean(axis=(1, 3))
        size = w.shape[0]
        if h.shape[0] < size or h.shape[1] < size:
            break
        windows = sliding_window_view(h, (size, size), axis=(0, 1))  # (H', W', C, k, k)
        h = np.maximum(np.einsum("ijcab,abco->ijo", windows, w, optimize=True), 0.0)
        layers.append(h.reshape(-1, h.shape[-1]))
    return layers


def _quantiles(layer: np.ndarray) -> np.ndarray:
    """(QUANTILES, PROJECTIONS) quantiles of the layer's projected feature vectors."""
    levels = (np.arange(QUANTILES) + 0.5) / QUANTILES
    return np.quantile(layer @ _directions(layer.shape[1]), levels, axis=0)


def texture_distance(a, b) -> float:
    """The sliced Wasserstein distance of the random-filter features of ``a`` and ``b``
    ((H, W, 3) images in [0, 1], any sizes ≥ 16 pixels): per layer, the mean over the
    projections of the W1 distance between the two images' distributions, over the
    pooled standard deviation of the projections; averaged over the layers. Zero for
    identical images, symmetric; unitless (about 0.1 for two patches of one coat)."""
    totals = []
    for fa, fb in zip(features(a), features(b)):
        qa, qb = _quantiles(fa), _quantiles(fb)
        spread = 0.5 * (qa.std(axis=0) + qb.std(axis=0)) + 1e-6
        totals.append(float(np.mean(np.mean(np.abs(qa - qb), axis=0) / spread)))
    return float(np.mean(totals))


def colour_delta_e(a, b) -> float:
    """CIEDE2000 colour difference of the mean CIELAB colours of images ``a`` and ``b``."""
    from skimage.color import deltaE_ciede2000, rgb2lab

    means = [rgb2lab(np.clip(np.asarray(image, np.float32), 0.0, 1.0)).reshape(-1, 3).mean(axis=0) for image in (a, b)]
    return float(deltaE_ciede2000(means[0], means[1]))


def floor(source, box, neighbour) -> float:
    """The distance between two neighbouring crops (``box`` and ``neighbour``, each
    (x, y, w, h)) of the photo ``source``: how much two patches of one coat differ."""
    return texture_distance(cut(source, box), cut(source, neighbour))


def at_mean_colour(render, photo) -> np.ndarray:
    """``render`` with each channel scaled so its mean equals ``photo``'s (clipped to
    [0, 1]): how the presets are drawn "at the photo's mean colour"."""
    render = np.asarray(render, np.float32)
    gain = np.asarray(photo, np.float32).reshape(-1, 3).mean(axis=0) / np.maximum(render.reshape(-1, 3).mean(axis=0), 1e-6)
    return np.clip(render * gain, 0.0, 1.0)
