"""Fuzzing mesh loading and preparation (issue 9, issue 3's bad meshes): empty,
degenerate, non-manifold, NaN-laden, badly indexed, extreme-scale and enormous meshes, as
arrays and as damaged OBJ/PLY/STL/OFF/GLB bytes. Every case gives a model that keeps the
FurModel contract, or a FurfitError — never another exception, never silent NaN."""

from __future__ import annotations

import contextlib
import io
import warnings

import numpy as np
import pytest
import trimesh
from _robust_fuzz import fuzz, mutate
from hypothesis import strategies as st

import furfit
from furfit.model import load_mesh, prepare_mesh

SPECIAL = [np.nan, np.inf, -np.inf, 1e300, -1e300, 1e-300, 0.0, 1e150, 3.5e38, 1e-45]


def _check_model(model, report) -> None:
    """The FurModel contract of docs/ARCHITECTURE.md, on whatever prepare_mesh returns."""
    V, T = len(model.positions), len(model.tex_coords)
    assert V >= 3 and len(model.faces) >= 1 and report.vertices == V and report.faces == len(model.faces)
    for name in ("positions", "normals", "length", "direction", "mass", "tex_coords"):
        assert np.isfinite(getattr(model, name)).all(), f"{name} has NaN/inf"
    assert np.allclose(np.linalg.norm(model.normals, axis=1), 1.0, atol=1e-3)
    assert np.allclose(np.linalg.norm(model.direction, axis=1), 1.0, atol=1e-3)
    assert model.faces.min() >= 0 and model.faces.max() < V
    assert model.face_tex.min() >= 0 and model.face_tex.max() < T
    assert (model.length >= 0).all() and set(np.unique(model.fur_type)) <= {0, 1, 2, 3}
    edges = model.edges
    assert edges[:, :2].max() < V and edges[:, 2].max() < len(model.faces) and edges[:, 3].min() >= -1


def _prepare(mesh):
    try:
        return prepare_mesh(mesh)
    except furfit.FurfitError as error:
        return error


@st.composite
def meshes(draw):
    n = draw(st.integers(0, 14))
    seed = draw(st.integers(0, 2**16))
    rng = np.random.default_rng(seed)
    positions = rng.normal(size=(n, 3))
    kind = draw(st.sampled_from(["plain", "special", "flat", "collapsed", "scaled", "duplicated"]))
    if kind == "special" and n:
        for _ in range(draw(st.integers(1, 3))):
            positions[draw(st.integers(0, n - 1)), draw(st.integers(0, 2))] = draw(st.sampled_from(SPECIAL))
    elif kind == "flat":
        positions[:, 2] = 0.0
    elif kind == "collapsed" and n:
        positions[:] = positions[0]
    elif kind == "scaled":
        positions *= draw(st.sampled_from([1e-200, 1e-30, 1e30, 1e150, 1e200]))
    elif kind == "duplicated" and n:
        positions = np.concatenate([positions, positions])
    low = draw(st.sampled_from([0, 0, 0, -1]))
    high = max(len(positions), 1) + draw(st.sampled_from([0, 0, 0, 1]))
    faces = rng.integers(low, high, (draw(st.integers(0, 20)), 3))
    if draw(st.booleans()) and len(faces):  # non-manifold fans and repeated faces
        faces = np.concatenate([faces, faces[:1], faces[:1, ::-1]])
    return positions, faces


@fuzz(300, meshes())
def test_fuzz_prepare_arrays(mesh):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # extreme scales overflow on purpose
        outcome = _prepare(mesh)
    if not isinstance(outcome, Exception):
        _check_model(*outcome)


test_fuzz_prepare_arrays_long = test_fuzz_prepare_arrays.long


def test_empty_meshes():
    for mesh in [(np.zeros((0, 3)), np.zeros((0, 3), int)), (np.zeros((4, 3)), np.zeros((0, 3), int)), trimesh.Trimesh()]:
        with pytest.raises(furfit.InvalidInput, match="empty"):
            prepare_mesh(mesh)


def test_all_degenerate_faces_is_an_error_not_an_empty_model():
    positions = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 0, 0.0]])  # collinear
    faces = np.array([[0, 1, 2], [0, 3, 1], [1, 1, 2]])
    with pytest.raises(furfit.InvalidInput):
        prepare_mesh((positions, faces))


def test_nan_in_a_used_vertex_is_named_and_unused_is_dropped():
    tetra = trimesh.creation.box()
    positions = np.concatenate([tetra.vertices, [[np.nan, 0, 0]]])
    model, report = prepare_mesh((positions, tetra.faces))
    assert report.unreferenced_vertices == 1 and np.isfinite(model.positions).all()
    positions[0, 1] = np.inf
    with pytest.raises(furfit.InvalidInput, match="vertex 0 has NaN or infinite"):
        prepare_mesh((positions, tetra.faces))


def test_non_manifold_edges_are_reported():
    box = trimesh.creation.box()
    fin = np.array([[box.faces[0][0], box.faces[0][1], len(box.vertices)]])  # a third face on an edge
    positions = np.concatenate([box.vertices, [[3.0, 3.0, 3.0]]])
    model, report = prepare_mesh((positions, np.concatenate([box.faces, fin])))
    assert report.non_manifold_edges >= 1
    _check_model(model, report)


def test_face_limit(monkeypatch):
    monkeypatch.setenv("FURFIT_MAX_MESH_FACES", "10")
    with pytest.raises(furfit.ResourceLimit, match="12 faces, more than the limit of 10"):
        prepare_mesh(trimesh.creation.box())


# --- files -------------------------------------------------------------------------------


def _files() -> dict[str, bytes]:
    sphere = trimesh.creation.icosphere(subdivisions=1)
    blobs = {ext: sphere.export(file_type=ext) for ext in ("obj", "ply", "stl", "off", "glb")}
    blobs = {ext: blob.encode() if isinstance(blob, str) else blob for ext, blob in blobs.items()}
    blobs["ascii.ply"] = trimesh.exchange.ply.export_ply(sphere, encoding="ascii")
    blobs["ascii.stl"] = trimesh.exchange.stl.export_stl_ascii(sphere).encode()
    return blobs


FILES = _files()


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("mesh-fuzz")


@fuzz(150, st.data())
def test_fuzz_mesh_files(folder, data):
    name = data.draw(st.sampled_from(sorted(FILES)))
    raw = mutate(data.draw, FILES[name], header=200, inserts=[b"nan ", b"1e999 ", b"-1 ", b"\n", b"99999999999 ", b"\xff\xfe", b"f 1 2 99999\n", b"element vertex 999999999\n"])
    path = folder / f"fuzzed.{name.split('.')[-1]}"
    path.write_bytes(raw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            mesh = load_mesh(path)
        except furfit.FurfitError as error:
            assert str(path) in str(error) or path.name in str(error), error
            return
        outcome = _prepare(mesh)
    if not isinstance(outcome, Exception):
        _check_model(*outcome)


test_fuzz_mesh_files_long = test_fuzz_mesh_files.long


@pytest.mark.parametrize(
    "name, content",
    [
        ("huge.off", b"OFF\n1000000000 1000000000 0\n0 0 0\n"),
        ("huge.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\nproperty float x\nproperty float y\nproperty float z\nelement face 4000000000\nproperty list uchar int vertex_indices\nend_header\n" + bytes(100)),
        ("huge-ascii.ply", b"ply\nformat ascii 1.0\nelement vertex 4000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n"),
        ("huge.stl", bytes(80) + b"\xff\xff\xff\xff" + bytes(100)),
        ("bad-ref.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99999\n"),
        ("negative-ref.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf -1 -2 -9\n"),
        ("empty.obj", b""),
        ("binary-junk.obj", b"\xff\xfe\x00garbage\n"),
        ("junk.glb", b"glTF\x02\x00\x00\x00" + b"\xff" * 20),
    ],
)
def test_hostile_mesh_files_are_furfit_errors(tmp_path, name, content):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(furfit.FurfitError) as caught:
        prepare_mesh(load_mesh(path))
    assert name in str(caught.value)


def test_recovered_stl_problem_prints_no_traceback(tmp_path):
    """trimesh logs a traceback when an ASCII STL's facet normal is malformed, then
    recovers; the CLI's stderr stays free of it (furfit._cli silences library logs)."""
    from furfit._cli import main

    text = trimesh.exchange.stl.export_stl_ascii(trimesh.creation.icosphere(subdivisions=1))
    head, sep, tail = text.partition("facet normal ")
    broken = head + sep + tail.replace(" ", " 1-1 ", 1)
    (tmp_path / "broken.stl").write_text(broken)
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(["prepare", str(tmp_path / "broken.stl"), "-o", str(tmp_path / "out.fo")])
    assert code in (0, 2) and "Traceback" not in err.getvalue(), err.getvalue()
