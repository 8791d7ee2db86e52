"""Per-vertex fur without an editor: uniform values, arrays, painted images through the
colour coordinates, rules by height / distance / region, combing (eq. 2.12's tangent-plane
projection) and every bad spec."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from furfit import InvalidInput
from furfit.model import ByDistance, ByHeight, ByRegion, Painted, prepare_mesh, vertex_values, with_fur
from furfit.model._mesh import atlas_coordinates, sample_image


@pytest.fixture(scope="module")
def ball():
    mesh = trimesh.creation.icosphere(subdivisions=2)
    model, _ = prepare_mesh((np.asarray(mesh.vertices), np.asarray(mesh.faces)))
    return model


def test_uniform_array_and_rules_in_order(ball):
    z = ball.positions[:, 2].astype(np.float64)
    model = with_fur(
        ball,
        length=[0.1, ByHeight(0.3, low=0.5, axis="z"), ByDistance(0.0, point=(0.0, 0.0, -1.0), radius=0.4)],
        fur_type=[2, ByRegion(3, lower=(0.2, -2, -2), upper=(2, 2, 2)), ByRegion(0, vertices=[0, 1])],
        mass=np.linspace(0.5, 1.5, ball.vertex_count),
    )
    near_bottom = np.linalg.norm(ball.positions - [0, 0, -1], axis=1) <= 0.4
    expected_length = np.where(near_bottom, 0.0, np.where(z >= 0.5, 0.3, 0.1))
    np.testing.assert_allclose(model.length, expected_length, rtol=1e-6)
    expected_type = np.where(ball.positions[:, 0] >= 0.2, 3, 2)
    expected_type[[0, 1]] = 0
    np.testing.assert_array_equal(model.fur_type, expected_type)
    np.testing.assert_allclose(model.mass, np.linspace(0.5, 1.5, ball.vertex_count), rtol=1e-6)
    # untouched attributes are kept
    np.testing.assert_array_equal(model.direction, ball.direction)


def test_by_height_axis_names_and_mask_regions(ball):
    by_name = vertex_values(ByHeight(1.0, high=0.0, axis="x"), ball.positions)
    by_index = vertex_values(ByHeight(1.0, high=0.0, axis=0), ball.positions)
    np.testing.assert_array_equal(by_name, by_index)
    np.testing.assert_array_equal(by_name, (ball.positions[:, 0] <= 0).astype(float))
    mask = ball.positions[:, 1] > 0.3
    np.testing.assert_array_equal(vertex_values(ByRegion(2.0, vertices=mask), ball.positions), np.where(mask, 2.0, 0.0))


def test_painted_image_is_looked_up_through_colour_coordinates(ball, tmp_path):
    # paint the atlas: white on the cells of faces +x (top-left) and -y (bottom-left), black elsewhere
    image = np.zeros((64, 96), np.uint8)
    image[:, :32] = 255
    model = with_fur(ball, fur_type=Painted(image, low=0, high=3), length=Painted(image, low=0.01, high=0.05))
    vertex, uv = model.colour_corners()
    left = uv[:, 0] < 1 / 3 - 1e-3
    first = np.unique(vertex, return_index=True)[1]  # a type comes from the vertex's first corner
    np.testing.assert_array_equal(model.fur_type[vertex[first]], np.where(left[first], 3, 0))
    # a length is the mean over the corners: vertices on the +x|-x seam get the middle
    all_left = np.bincount(vertex, left, ball.vertex_count) == np.bincount(vertex, minlength=ball.vertex_count)
    none_left = np.bincount(vertex, left, ball.vertex_count) == 0
    np.testing.assert_allclose(model.length[all_left], 0.05, rtol=1e-5)
    np.testing.assert_allclose(model.length[none_left], 0.01, rtol=1e-5)
    seam = ~all_left & ~none_left
    assert seam.any() and ((model.length[seam] > 0.01) & (model.length[seam] < 0.05)).all()
    # the same image from a PNG file
    from furfit._images import save_png

    save_png(tmp_path / "paint.png", image)
    from_file = with_fur(ball, fur_type=Painted(tmp_path / "paint.png", low=0, high=3))
    np.testing.assert_array_equal(from_file.fur_type, model.fur_type)


def test_sample_image_reference():
    image = np.arange(12, dtype=float).reshape(3, 4)  # row 0 at the top
    # texel centres: u = (x + 0.5) / W, v = 1 - (y + 0.5) / H
    uv = np.array([[(x + 0.5) / 4, 1 - (y + 0.5) / 3] for y in range(3) for x in range(4)])
    np.testing.assert_allclose(sample_image(image, uv), image.ravel(), atol=1e-12)
    np.testing.assert_allclose(sample_image(image, uv, nearest=True), image.ravel())
    # halfway between two texels of a row: their mean
    assert sample_image(image, np.array([[1.0 / 4, 1 - 0.5 / 3]]))[0] == pytest.approx(0.5)


def test_atlas_layout():
    uv = atlas_coordinates(np.array([[0.5, 0.5]] * 6), np.arange(6))
    np.testing.assert_allclose(uv, [[1 / 6, 0.75], [0.5, 0.75], [5 / 6, 0.75], [1 / 6, 0.25], [0.5, 0.25], [5 / 6, 0.25]])


def test_comb_tilts_the_normal_towards_the_comb_direction(ball):
    model = with_fur(ball, comb=0.5, comb_toward=(0.0, -1.0, 0.0))
    n, d = ball.normals.astype(np.float64), model.direction.astype(np.float64)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-6)
    toward = np.array([0.0, -1.0, 0.0])
    tangent = toward - (n @ toward)[:, None] * n
    has_tangent = np.linalg.norm(tangent, axis=1) > 1e-3
    angle = np.arccos(np.clip(np.einsum("ij,ij->i", n, d), -1, 1))
    np.testing.assert_allclose(angle[has_tangent], 0.5, atol=1e-5)
    # the tilt goes towards the projected comb direction (eq. 2.12's projection), not away
    assert (((d - n) @ toward)[has_tangent] > 0).all()
    # zero tilt: the hair stands on the normal
    np.testing.assert_allclose(with_fur(ball, comb=0.0).direction, ball.normals, atol=1e-7)


def test_explicit_directions_and_whiskers(ball):
    direction = np.tile([0.0, 0.0, 2.0], (ball.vertex_count, 1))
    model = with_fur(ball, direction=direction, whiskers=[(3, 0.2), (3, 0.4), (7, 0.1)])
    np.testing.assert_allclose(model.direction, [[0, 0, 1]] * ball.vertex_count)
    assert model.whiskers["vertex"].tolist() == [3, 3, 7]
    np.testing.assert_allclose(model.whiskers["length"], [0.2, 0.4, 0.1], rtol=1e-6)


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"length": -0.1}, "length"),
        ({"length": float("nan")}, "NaN"),
        ({"length": [0.1, 0.2]}, "numpy array"),
        ({"length": np.zeros(3)}, "shape"),
        ({"length": "long"}, "must be a number"),
        ({"fur_type": 4}, "fur_type"),
        ({"fur_type": -1}, "fur_type"),
        ({"comb": 2.0}, "comb tilt"),
        ({"comb": 0.3, "direction": np.ones((3, 3))}, "not both"),
        ({"comb": 0.3, "comb_toward": (1.0, 0.0)}, "comb_toward"),
        ({"mass": -1.0}, "mass"),
        ({"length": ByDistance(0.1, point=(0, 0), radius=1.0)}, "point"),
        ({"length": ByDistance(0.1, point=(0, 0, 0), radius=-1.0)}, "radius"),
        ({"length": ByHeight(0.1, axis="w")}, "axis"),
        ({"length": ByRegion(0.1)}, "lower and upper"),
        ({"length": ByRegion(0.1, vertices=[10**6])}, "indices"),
        ({"length": ByRegion(0.1, vertices=np.ones(3, bool))}, "mask"),
        ({"length": Painted(np.zeros((4, 4, 2)))}, "painted image"),
        ({"length": Painted(np.full((4, 4), np.nan))}, "NaN"),
        ({"length": Painted(np.zeros((4, 4), np.int32))}, "uint8 or floats"),
        ({"whiskers": [(1.5, 0.2)]}, "whiskers"),
        ({"whiskers": [(0, -0.2)]}, "whiskers"),
    ],
)
def test_bad_specs_raise_invalid_input(ball, changes, message):
    with pytest.raises(InvalidInput, match=message):
        with_fur(ball, **changes)


def test_prepare_mesh_applies_type_rules_after_the_base_type():
    mesh = trimesh.creation.icosphere(subdivisions=2)
    model, _ = prepare_mesh(mesh, fur_type=2, type_rule=[ByHeight(0, high=-0.5, axis="z")], length=0.05)
    np.testing.assert_array_equal(model.fur_type, np.where(model.positions[:, 2] <= -0.5, 0, 2))
    np.testing.assert_allclose(model.length, 0.05)
    # default length: 3 % of the largest extent
    default, _ = prepare_mesh(mesh)
    np.testing.assert_allclose(default.length, 0.03 * 2.0, rtol=1e-3)
