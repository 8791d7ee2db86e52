"""The demo creature: deterministic, about 1,500 closed connected triangles, the three fur
types and bald eyes and nose where its module documents them (like the thesis's bunny,
ch. 6.3), a skin texture, whiskers, and a .fo round trip."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from furfit.model import demo_creature, load_fo, prepare_mesh, save_fo
from furfit.model import _creature
from furfit.model._mesh import sample_image


@pytest.fixture(scope="module")
def creature():
    return demo_creature()


def test_deterministic(creature):
    positions, faces = _creature.creature_mesh()
    again, _ = prepare_mesh((positions, faces), sfact=6.0)
    np.testing.assert_array_equal(again.positions, creature.positions)
    np.testing.assert_array_equal(again.tex_coords, creature.tex_coords)
    assert demo_creature() is creature  # cached, and read-only so sharing is safe
    assert not creature.positions.flags.writeable


def test_a_closed_connected_mesh_of_about_1500_triangles(creature):
    assert 1300 <= creature.face_count <= 1700
    _, report = prepare_mesh(_creature.creature_mesh())
    assert report.repairs == [] and report.non_manifold_edges == 0 and report.inconsistent_edges == 0
    assert creature.boundary_edges == 0
    e = creature.edges
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(creature.vertex_count,) * 2)
    assert connected_components(graph, directed=False)[0] == 1
    # outward faces: positive enclosed volume
    p = creature.positions.astype(np.float64)[creature.faces]
    assert np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() > 0


def test_three_fur_types_and_bald_eyes_and_nose(creature):
    points = creature.positions.astype(np.float64)
    kinds = set(creature.fur_type.tolist())
    assert kinds == {0, 1, 2, 3}
    share = creature.type_share()
    assert share[1] > 0.8  # the body
    near_eye = [np.linalg.norm(points - eye, axis=1) <= _creature.EYE_RADIUS for eye in _creature.EYES]
    near_nose = np.linalg.norm(points - _creature.NOSE, axis=1) <= _creature.NOSE_RADIUS
    bald = creature.fur_type == 0
    np.testing.assert_array_equal(bald, near_eye[0] | near_eye[1] | near_nose)
    assert near_eye[0].any() and near_eye[1].any() and near_nose.any()
    # tail (type 2) at the back, inner ears (type 3) high up and facing forward
    tail = creature.fur_type == 2
    assert tail.sum() >= 5 and (points[tail, 2] < -0.45).all()
    inner = creature.fur_type == 3
    assert inner.sum() >= 5 and (points[inner, 1] > 0.9).all() and (creature.normals[inner, 2] > 0).all()
    for kind, length in _creature.LENGTHS.items():
        np.testing.assert_allclose(creature.length[creature.fur_type == kind], length, rtol=1e-6)
    np.testing.assert_array_equal(creature.length[bald], 0.0)


def test_combed_hair_whiskers_and_skin(creature):
    n, d = creature.normals.astype(np.float64), creature.direction.astype(np.float64)
    angle = np.arccos(np.clip(np.einsum("ij,ij->i", n, d), -1.0, 1.0))
    assert np.median(angle) == pytest.approx(_creature.COMB_TILT, abs=1e-4)
    assert len(creature.whiskers) == 6 and len(set(creature.whiskers["vertex"].tolist())) == 6
    snout = creature.positions[creature.whiskers["vertex"]]
    assert (snout[:, 2] > 0.5).all() and (np.abs(snout[:, 0]) > 0.03).all()
    skin = creature.skin_image
    assert skin.shape == (2 * _creature.ATLAS_CELL, 3 * _creature.ATLAS_CELL, 3) and skin.dtype == np.uint8
    # the skin is dark at the eyes and pink at the nose (looked up at their colour corners)
    points = creature.positions.astype(np.float64)
    vertex, uv = creature.colour_corners()
    colour = sample_image(skin.astype(np.float64) / 255.0, uv)
    eye = np.isin(vertex, np.flatnonzero(np.linalg.norm(points - _creature.EYES[0], axis=1) <= _creature.EYE_RADIUS))
    nose = np.isin(vertex, np.flatnonzero(np.linalg.norm(points - _creature.NOSE, axis=1) <= _creature.NOSE_RADIUS))
    body = creature.fur_type[vertex] == 1
    assert eye.any() and nose.any()
    assert colour[eye].mean() < 0.3 * colour[body].mean()
    red, green = colour[nose].mean(axis=0)[:2]
    assert red > green + 0.2


def test_creature_round_trips_through_a_fo_file(creature, tmp_path):
    save_fo(creature, tmp_path / "creature.fo")
    assert (tmp_path / "creature_skin.png").exists()
    loaded = load_fo(tmp_path / "creature.fo")
    for field in ("positions", "normals", "length", "fur_type", "direction", "tex_coords", "faces", "face_tex", "whiskers"):
        np.testing.assert_array_equal(getattr(loaded, field), getattr(creature, field))
    np.testing.assert_array_equal(loaded.skin_image, creature.skin_image)
