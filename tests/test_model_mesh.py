"""Mesh preparation (thesis ch. 3.3.4, 4.3): cube mapping eqs. 4.2–4.4 with the ch. 4.3.3
correction checked against a literal per-vertex/per-polygon reference, texel density,
orientation, edges for the fins (eq. 3.1), repairs and every bad-input case."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from furfit import CorruptFile, InvalidInput, ResourceLimit
from furfit.model import FurModel, build_edges, load_mesh, prepare_mesh
from furfit.model._mesh import CubeFrame, REMAP_MIN_COSINE, _face_coordinates, fur_coordinates

# --- a literal reference of the thesis's listings (figs. 4.9 and 4.10), one vertex and one
# polygon at a time, for small meshes


def _reference_face_point(p, n, face, cube, *, own: bool, mapping: str):
    """The point on cube ``face`` that vertex (p, n) maps to."""
    if mapping == "projection":
        return p
    axis, outward = face // 2, 1.0 if face % 2 == 0 else -1.0
    N = np.zeros(3)
    N[axis] = outward
    d = -(cube.origin[axis] + cube.side) if outward > 0 else cube.origin[axis]
    cosine = float(n @ N) if own else max(float(n @ N), REMAP_MIN_COSINE)
    t = -(p @ N + d) / cosine  # eq. 4.2
    return p + t * n  # eq. 4.3


def _reference_uv(q, face):
    u_axis = [2, 2, 0, 0, 0, 0][face]
    v_axis = [1, 1, 2, 2, 1, 1][face]
    u = q[u_axis] if face not in (0, 5) else 1.0 - q[u_axis]
    v = q[v_axis] if face != 2 else 1.0 - q[v_axis]
    return np.array([u, v])


def reference_fur_uv(positions, normals, faces, *, sfact, mapping):
    """(F, 3, 2) fur coordinates and (F,) cube face, looping as the thesis's code does."""
    cube = CubeFrame.around(positions)
    low, high = cube.origin, cube.origin + cube.side
    vertex_face = []
    for p, n in zip(positions, normals):
        best, best_t = None, np.inf
        for axis in range(3):
            if n[axis] > 0:
                t, face = (high[axis] - p[axis]) / n[axis], 2 * axis
            elif n[axis] < 0:
                t, face = (low[axis] - p[axis]) / n[axis], 2 * axis + 1
            else:
                continue
            if t < best_t:
                best, best_t = face, t
        vertex_face.append(best)
    out = np.zeros((len(faces), 3, 2))
    chosen = np.zeros(len(faces), int)
    corrected = 0
    for f, tri in enumerate(faces):
        picks = [vertex_face[v] for v in tri]
        if picks[0] == picks[1] == picks[2]:
            face = picks[0]
        else:
            corrected += 1  # ch. 4.3.3: the cube face with the largest dot(face normal, polygon normal)
            a, b, c = positions[tri]
            normal = np.cross(b - a, c - a)
            normal /= np.linalg.norm(normal)
            dots = [normal[k // 2] * (1 if k % 2 == 0 else -1) for k in range(6)]
            face = int(np.argmax(dots))
        chosen[f] = face
        for k, v in enumerate(tri):
            point = _reference_face_point(positions[v], normals[v], face, cube, own=vertex_face[v] == face, mapping=mapping)
            out[f, k] = _reference_uv((point - cube.origin) / cube.side, face) * sfact  # eq. 4.4
    return out, chosen, corrected


def _sphere(subdivisions=2):
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def _fur_uv(model):
    return model.tex_coords[model.face_tex][..., 2:].astype(np.float64)


@pytest.fixture(scope="module")
def torus_model():
    mesh = trimesh.creation.torus(1.0, 0.35, major_sections=24, minor_sections=9)
    return prepare_mesh((np.asarray(mesh.vertices) + [0.3, -2.0, 5.0], np.asarray(mesh.faces)), sfact=3.0)


@pytest.mark.parametrize("mapping", ["projection", "normal"])
def test_fur_coordinates_match_the_thesis_listing_reference(mapping):
    mesh = trimesh.creation.torus(1.0, 0.35, major_sections=16, minor_sections=8)
    positions, faces = np.asarray(mesh.vertices) * [1.0, 0.7, 1.3], np.asarray(mesh.faces)
    model, report = prepare_mesh((positions, faces), sfact=2.5, mapping=mapping)
    expected, chosen, corrected = reference_fur_uv(model.positions.astype(np.float64), model.normals.astype(np.float64), model.faces, sfact=2.5, mapping=mapping)
    np.testing.assert_allclose(_fur_uv(model), expected, atol=2e-5)
    assert report.corrected_faces == corrected > 0
    coords = fur_coordinates(model.positions.astype(np.float64), model.normals.astype(np.float64), model.faces, model.face_normals.astype(np.float64), sfact=2.5, mapping=mapping)
    np.testing.assert_array_equal(coords.face_cube, chosen)


def test_every_triangle_takes_its_three_fur_coordinates_from_one_cube_face(torus_model):
    model, report = torus_model
    coords = fur_coordinates(model.positions.astype(np.float64), model.normals.astype(np.float64), model.faces, model.face_normals.astype(np.float64), sfact=3.0)
    cube = CubeFrame.around(model.positions.astype(np.float64))
    q = (model.positions.astype(np.float64)[model.faces] - cube.origin) / cube.side  # (F, 3, 3)
    face = np.repeat(coords.face_cube.astype(np.int64), 3)
    expected = _face_coordinates(q.reshape(-1, 3), face).reshape(-1, 3, 2) * 3.0
    np.testing.assert_allclose(_fur_uv(model), expected, atol=1e-5)
    assert report.corrected_faces > 0  # the torus has triangles across cube-face borders
    # the correction adds texture coordinates: more than one per vertex
    assert len(model.tex_coords) > model.vertex_count


@pytest.mark.parametrize("mapping", ["projection", "normal"])
def test_texel_density_matches_sfact_on_an_axis_aligned_cube(mapping):
    box = trimesh.creation.box(extents=(2.0, 2.0, 2.0)).subdivide().subdivide()
    positions = np.asarray(box.vertices) + [10.0, -3.0, 0.5]  # anywhere in space
    model, report = prepare_mesh((positions, np.asarray(box.faces)), sfact=5.0, mapping=mapping)
    assert report.repairs == []
    p = model.positions.astype(np.float64)[model.faces]
    uv = _fur_uv(model)
    # each triangle: fur-coordinate length / world length = sfact / side along both edges
    for i, j in ((0, 1), (0, 2), (1, 2)):
        ratio = np.linalg.norm(uv[:, i] - uv[:, j], axis=1) / np.linalg.norm(p[:, i] - p[:, j], axis=1)
        np.testing.assert_allclose(ratio, 5.0 / 2.0, rtol=1e-5)
    # each cube face of the box spans the whole [0, sfact]^2 fur domain
    assert uv.min() == pytest.approx(0.0, abs=1e-5) and uv.max() == pytest.approx(5.0, abs=1e-5)


def test_fur_coordinates_are_never_mirrored():
    """(u, v, outward normal) right-handed: every triangle keeps its winding in fur space."""
    model, _ = prepare_mesh(_sphere(3), sfact=4.0)
    uv = _fur_uv(model)
    signed = (uv[:, 1, 0] - uv[:, 0, 0]) * (uv[:, 2, 1] - uv[:, 0, 1]) - (uv[:, 1, 1] - uv[:, 0, 1]) * (uv[:, 2, 0] - uv[:, 0, 0])
    assert (signed > 0).all()


def test_sfact_scales_fur_coordinates_linearly(torus_model):
    model, _ = torus_model
    doubled, _ = prepare_mesh((model.positions, model.faces), sfact=6.0)
    np.testing.assert_allclose(_fur_uv(doubled), 2.0 * _fur_uv(model), rtol=1e-5, atol=1e-5)


def test_colour_atlas_without_uvs_is_inside_its_cell(torus_model):
    model, _ = torus_model
    colour = model.tex_coords[:, :2]
    assert colour.min() >= 0.0 and colour.max() <= 1.0
    # the three corners of a triangle fall in one 3x2 atlas cell
    cell = np.floor(model.tex_coords[model.face_tex][..., 0] * 3) + 3 * np.floor(model.tex_coords[model.face_tex][..., 1] * 2)
    assert (cell == cell[:, :1]).all()


def test_mesh_uvs_are_kept_as_colour_coordinates():
    mesh = trimesh.creation.box()
    uv = np.random.default_rng(0).random((len(mesh.vertices), 2))
    mesh.visual = trimesh.visual.TextureVisuals(uv=uv)
    model, report = prepare_mesh(mesh)
    assert report.has_colour_uv
    np.testing.assert_allclose(model.tex_coords[model.face_tex][..., :2], uv[np.asarray(mesh.faces)].astype(np.float32))


def test_obj_with_uv_seams_is_welded_and_stays_closed(tmp_path):
    # a cube whose six faces each have their own texture square: trimesh splits the
    # vertices at the seams; preparation welds them and keeps the seams in tex coords
    corners = [(x, y, z) for x in (0, 1) for y in (0, 1) for z in (0, 1)]
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    lines = [f"v {x} {y} {z}" for x, y, z in corners] + ["vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1"]
    lines += [f"f {a + 1}/1 {b + 1}/2 {c + 1}/3 {d + 1}/4" for a, b, c, d in quads]
    path = tmp_path / "cube.obj"
    path.write_text("\n".join(lines) + "\n")
    model, report = prepare_mesh(path)
    assert report.welded_vertices > 0 and report.has_colour_uv
    assert model.vertex_count == 8 and model.face_count == 12
    assert model.boundary_edges == 0 and len(model.edges) == 18
    assert report.repairs == []


def test_stl_soup_is_welded(tmp_path):
    path = tmp_path / "ball.stl"
    trimesh.creation.icosphere(subdivisions=1).export(path)
    model, report = prepare_mesh(path)
    assert model.vertex_count == 42 and model.boundary_edges == 0
    assert report.repairs == []


def test_stanford_bunny_prepares_with_no_repair(bunny_path):
    model, report = prepare_mesh(bunny_path)
    assert report.repairs == []
    assert (report.vertices, report.faces) == (13934, 27864)
    assert report.boundary_edges == report.non_manifold_edges == report.inconsistent_edges == 0
    assert len(model.edges) == 41796
    assert report.corrected_faces > 0
    np.testing.assert_allclose(np.linalg.norm(model.normals, axis=1), 1.0, atol=1e-5)


# --- edges for fins -------------------------------------------------------------------


def _reference_edges(faces):
    table = {}
    for f, tri in enumerate(faces):
        for k in range(3):
            a, b = int(tri[k]), int(tri[(k + 1) % 3])
            table.setdefault((min(a, b), max(a, b)), []).append((f, a, b))
    return table


def test_edges_match_a_dictionary_reference():
    positions, faces = _sphere(2)
    faces = faces[np.random.default_rng(1).permutation(len(faces))[:200]]  # open, with holes
    table = build_edges(faces, len(positions))
    reference = _reference_edges(faces)
    assert len(table.edges) == len(reference)
    for v0, v1, f0, f1 in table.edges:
        entries = reference[(min(v0, v1), max(v0, v1))]
        assert (f0, v0, v1) == entries[0]
        assert f1 == (entries[1][0] if len(entries) > 1 else -1)
    assert table.boundary == sum(len(e) == 1 for e in reference.values()) > 0


def test_boundary_non_manifold_and_flipped_edges_are_counted():
    positions = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [1, 1, 1]], float)
    # three faces on edge (0, 1): non-manifold; face 3 shares edge (0, 2) in the same direction as face 0
    faces = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4], [2, 0, 5]])
    model, report = prepare_mesh((positions, faces))
    assert report.non_manifold_edges == 1
    assert report.inconsistent_edges == 1
    assert report.boundary_edges == model.boundary_edges > 0
    assert report.repairs == []  # handled and reported, not repaired
    assert ((model.edges[:, 3] == -1) | (model.edges[:, 3] >= 0)).all()


def test_fin_edges_skip_edges_with_both_ends_bald():
    positions, faces = _sphere(1)
    bald_top = positions[:, 2] > 0.5
    model, _ = prepare_mesh((positions, faces), fur_type=np.where(bald_top, 0, 1))
    both_bald = (model.fur_type[model.edges[:, 0]] == 0) & (model.fur_type[model.edges[:, 1]] == 0)
    assert both_bald.any()
    assert len(model.fin_edges) == int((~both_bald).sum())


# --- repairs and bad input ----------------------------------------------------------


def test_degenerate_duplicate_and_unused_are_repaired_and_reported():
    positions, faces = _sphere(1)
    extra = np.vstack([positions, [[5.0, 5.0, 5.0]], [[np.nan, 0.0, 0.0]]])  # unused, one NaN
    collinear = np.array([[0, 0, 0], [0.5, 0, 0], [1.0, 0, 0]]) + 7.0
    extra = np.vstack([extra, collinear])
    n = len(positions) + 2
    bad_faces = np.vstack([faces, [[0, 0, 1]], [[n, n + 1, n + 2]], faces[:3], faces[4:5, ::-1][:, [1, 2, 0]]])
    model, report = prepare_mesh((extra, bad_faces))
    assert report.degenerate_faces == 2
    assert report.duplicate_faces == 4  # three copies and one re-ordered (re-wound) copy
    assert report.unreferenced_vertices == 2 + 3
    assert model.face_count == len(faces) and model.vertex_count == len(positions)
    assert len(report.repairs) == 3 and all(isinstance(line, str) for line in report.repairs)


def test_zero_vertex_normal_is_fixed_and_reported():
    positions = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]], float)
    faces = np.array([[0, 1, 2], [0, 4, 3]])  # opposite normals of equal area meet at vertex 0
    model, report = prepare_mesh((positions, faces))
    assert report.zero_normals == 1
    assert any("normal" in line for line in report.repairs)
    assert np.isfinite(model.normals).all() and np.linalg.norm(model.normals[0]) == pytest.approx(1.0, abs=1e-6)


@pytest.mark.parametrize(
    "positions, faces, message",
    [
        (np.zeros((0, 3)), np.zeros((0, 3), int), "empty"),
        (np.eye(3), np.zeros((0, 3), int), "empty"),
        (np.array([[0, 0, 0], [1, 0, 0], [np.nan, 1, 0]]), np.array([[0, 1, 2]]), "NaN or infinite"),
        (np.array([[0, 0, 0], [1, 0, 0], [np.inf, 1, 0]]), np.array([[0, 1, 2]]), "NaN or infinite"),
        (np.eye(3), np.array([[0, 1, 3]]), "indices"),
        (np.eye(3), np.array([[0, -1, 2]]), "indices"),
        (np.eye(3), np.array([[0, 1, 2, 0]]), "(F, 3)"),
        (np.eye(3), np.array([[0.0, 1.0, 2.0]]), "(F, 3)"),
        (np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]]), np.array([[0, 1, 2], [0, 0, 1]]), "degenerate"),
        (np.ones((3, 3)), np.array([[0, 1, 2]]), "no size"),
        (np.ones((3, 2)), np.array([[0, 1, 2]]), "(N, 3)"),
    ],
)
def test_bad_meshes_raise_invalid_input(positions, faces, message):
    with pytest.raises(InvalidInput, match=message.replace("(", r"\(").replace(")", r"\)")):
        prepare_mesh((positions, faces))


def test_bad_arguments_raise_invalid_input():
    mesh = _sphere(1)
    with pytest.raises(InvalidInput, match="sfact"):
        prepare_mesh(mesh, sfact=0.0)
    with pytest.raises(InvalidInput, match="sfact"):
        prepare_mesh(mesh, sfact=float("nan"))
    with pytest.raises(InvalidInput, match="mapping"):
        prepare_mesh(mesh, mapping="sphere")
    with pytest.raises(InvalidInput, match="texture coordinates"):
        prepare_mesh((mesh[0], mesh[1], np.zeros((3, 3, 2))))


def test_mesh_files_that_are_missing_empty_or_garbage(tmp_path):
    with pytest.raises(InvalidInput, match="does not exist"):
        load_mesh(tmp_path / "absent.obj")
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing\n")
    with pytest.raises(InvalidInput, match="empty|no triangle"):
        prepare_mesh(empty)
    garbage = tmp_path / "garbage.ply"
    garbage.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99999999\n")
    with pytest.raises((CorruptFile, InvalidInput)):
        prepare_mesh(garbage)
    nan_obj = tmp_path / "nan.obj"
    nan_obj.write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    with pytest.raises(InvalidInput, match="NaN"):
        prepare_mesh(nan_obj)


def test_face_limit_is_enforced(monkeypatch):
    monkeypatch.setenv("FURFIT_MAX_MESH_FACES", "100")
    with pytest.raises(ResourceLimit, match="faces"):
        prepare_mesh(_sphere(2))


# --- FurModel ---------------------------------------------------------------------


def test_furmodel_is_read_only_and_validated(torus_model):
    model, _ = torus_model
    with pytest.raises(ValueError):
        model.positions[0, 0] = 1.0
    with pytest.raises(InvalidInput, match="fur_type"):
        model.replace(fur_type=np.full(model.vertex_count, 4))
    with pytest.raises(InvalidInput, match="face_tex"):
        model.replace(face_tex=model.face_tex + len(model.tex_coords))
    with pytest.raises(InvalidInput, match="length"):
        model.replace(length=-model.length)
    with pytest.raises(InvalidInput, match="zero vector"):
        model.replace(direction=np.zeros((model.vertex_count, 3)))
    with pytest.raises(InvalidInput, match="whiskers"):
        model.replace(whiskers=[(model.vertex_count, 1.0)])
    with pytest.raises(InvalidInput, match="skin_texture"):
        model.replace(skin_texture="a\nb")
    with pytest.raises(InvalidInput, match="positions"):
        FurModel(positions=np.zeros((0, 3)), normals=np.zeros((0, 3)), length=[], fur_type=np.zeros(0, int), tex_coords=np.zeros((1, 4)), faces=np.zeros((1, 3), int), face_tex=np.zeros((1, 3), int))


def test_furmodel_derived_data(torus_model):
    model, _ = torus_model
    np.testing.assert_allclose(np.linalg.norm(model.face_normals, axis=1), 1.0, atol=1e-5)
    share = model.type_share()
    assert share[1] == 1.0 and sum(share.values()) == pytest.approx(1.0)
    np.testing.assert_array_equal(model.bounds[0], model.positions.min(axis=0))
    # face normals point outwards on a closed torus: the volume is positive
    p = model.positions.astype(np.float64)[model.faces]
    assert np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() > 0


@pytest.mark.parametrize("suffix", ["ply", "off", "glb", "obj"])
def test_mesh_formats_trimesh_reads(tmp_path, suffix):
    path = tmp_path / f"ball.{suffix}"
    trimesh.creation.icosphere(subdivisions=2).export(path)
    model, report = prepare_mesh(path)
    assert (model.vertex_count, model.face_count) == (162, 320)
    assert report.repairs == [] and model.boundary_edges == 0
