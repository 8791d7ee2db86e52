"""The independent judge of fits to real photos (furfit.fit._judge, issue 18 item 4): the
random-filter sliced Wasserstein texture distance, the mean-colour ΔE and the floor
between neighbouring crops."""

from __future__ import annotations

import numpy as np
import pytest

from furfit import InvalidInput
from furfit.fit import _judge as J


@pytest.fixture(scope="module")
def chelsea():
    return J.source_photo("chelsea")


@pytest.fixture(scope="module")
def grass():
    return J.source_photo("grass")


def test_zero_on_identical_images_and_symmetric(chelsea, grass):
    a, b = J.cut(chelsea, (16, 0, 96, 80)), J.cut(grass, (0, 0, 64, 64))
    assert J.texture_distance(a, a) == 0.0
    assert J.texture_distance(a, b) == pytest.approx(J.texture_distance(b, a), rel=1e-6)
    assert J.colour_delta_e(a, a) == 0.0 and J.colour_delta_e(a, b) == pytest.approx(J.colour_delta_e(b, a), rel=1e-6)


def test_compares_distributions_not_pixels_and_leaves_colour_to_delta_e():
    """Tiling an image (same distribution, another size) changes the distance little;
    a brighter copy is far in ΔE."""
    rng = np.random.default_rng(1)
    texture = rng.random((48, 48, 3)).astype(np.float32) * 0.5
    assert J.colour_delta_e(texture, texture + 0.2) > 10
    assert J.texture_distance(texture, np.tile(texture, (2, 2, 1))) < 0.1


def test_the_floor_is_the_distance_of_neighbouring_crops_and_smaller_than_other_textures(chelsea, grass):
    """Two neighbouring crops of one coat are closer than a crop of another texture (the
    cat's fur against grass, either way round), and closer than noise or a flat image."""
    fur, grass_crop = J.cut(chelsea, (16, 0, 96, 80)), J.cut(grass, (0, 0, 96, 96))
    fur_floor = J.floor(chelsea, (16, 0, 96, 80), (16, 80, 96, 80))
    grass_floor = J.floor(grass, (0, 0, 96, 96), (96, 0, 96, 96))
    assert fur_floor == J.texture_distance(fur, J.cut(chelsea, (16, 80, 96, 80)))
    across = J.texture_distance(fur, grass_crop)
    assert fur_floor < across / 2 and grass_floor < across / 2
    noise = np.random.default_rng(0).random((80, 96, 3)).astype(np.float32)
    flat = np.full((80, 96, 3), 0.5, np.float32)
    assert J.texture_distance(fur, noise) > 2 * fur_floor and J.texture_distance(fur, flat) > 2 * fur_floor


def test_presets_are_drawn_at_the_photos_mean_colour(chelsea):
    photo = J.cut(chelsea, (16, 0, 96, 80))
    grey = np.full((40, 40, 3), 0.3, np.float32) + np.random.default_rng(2).random((40, 40, 1)).astype(np.float32) * 0.2
    matched = J.at_mean_colour(grey, photo)
    np.testing.assert_allclose(matched.reshape(-1, 3).mean(axis=0), photo.reshape(-1, 3).mean(axis=0), atol=1e-3)
    assert J.colour_delta_e(matched, photo) < 1.0


def test_held_out_crops_are_inside_their_photos_and_apart_from_the_bundled_ones():
    bundled = [p for p in J.PHOTOS if not p.held_out]
    assert [p.name for p in bundled] == ["chelsea-crown", "chelsea-forehead", "grass"]
    for photo in J.PHOTOS:
        source = J.source_photo(photo.source)
        assert J.cut(source, photo.box).shape[:2] == J.cut(source, photo.neighbour).shape[:2] == (photo.box[3], photo.box[2])
        if photo.held_out:
            for other in bundled:
                if other.source == photo.source:
                    assert not _overlap(photo.box, other.box), (photo.name, other.name)


def _overlap(a, b) -> bool:
    return a[0] < b[0] + b[2] and b[0] < a[0] + a[2] and a[1] < b[1] + b[3] and b[1] < a[1] + a[3]


def test_bad_images_are_refused():
    with pytest.raises(InvalidInput, match="shape"):
        J.texture_distance(np.zeros((32, 32)), np.zeros((32, 32)))
    with pytest.raises(InvalidInput, match="16x16"):
        J.texture_distance(np.zeros((8, 32, 3)), np.zeros((32, 32, 3)))
    with pytest.raises(InvalidInput, match="outside"):
        J.cut(np.zeros((10, 10, 3)), (5, 5, 10, 10))
