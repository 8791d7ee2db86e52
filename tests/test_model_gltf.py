"""Skinned glTF/GLB models (issue 19): linear blend skinning against a per-influence
reference, the joint chain, reading the shipped creature and furfit's own GLBs, the .fo
rig extension (round trip, thesis and old-furfit readers) and every bad input."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from furfit import CorruptFile, FurfitError, InvalidInput
from furfit.model import (
    Animation,
    Channel,
    Rig,
    animated_creature,
    load_gltf,
    normalise_weights,
    prepare_gltf,
    read_fo,
    save_fo,
    skin_vertices,
)
from furfit.model._fo import fo_text
from _gltf_helpers import edit_glb, rod_glb, rod_mesh, rod_rig

REPO = Path(__file__).resolve().parent.parent
CREATURE_GLB = REPO / "data" / "creature.glb"
#: The last commit before the rig extension: its .fo reader is "an old reader".
BEFORE_RIG = "60467232056ced1c768d6c9a281e7e4d7a7acb32"


@pytest.fixture(scope="module")
def creature():
    return animated_creature()


@pytest.fixture(scope="module")
def rod_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("rod") / "rod.glb"
    path.write_bytes(rod_glb())
    return path


# --- the skinning math ---------------------------------------------------------------


def test_skinning_matches_the_per_influence_reference():
    # p' = sum_k w_k (K_jk p): each joint's transform applied alone, then blended.
    rng = np.random.default_rng(0)
    J, V = 5, 200
    matrices = np.tile(np.eye(4), (J, 1, 1))
    matrices[:, :3, :3] += 0.3 * rng.normal(size=(J, 3, 3))
    matrices[:, :3, 3] = rng.normal(size=(J, 3))
    joints, weights, _ = normalise_weights(rng.integers(0, J, (V, 4)), rng.uniform(0, 1, (V, 4)))
    positions, directions, normals = rng.normal(size=(V, 3)), rng.normal(size=(V, 3)), rng.normal(size=(V, 3))
    moved, turned, turned_normals = skin_vertices(matrices, joints, weights, positions, directions, normals=normals)
    expected = np.zeros((V, 3))
    linear = np.zeros((V, 3))
    blended = np.zeros((V, 3, 3))
    for k in range(4):
        chosen = matrices[joints[:, k]]
        expected += weights[:, k, None] * (np.einsum("vij,vj->vi", chosen[:, :3, :3], positions) + chosen[:, :3, 3])
        linear += weights[:, k, None] * np.einsum("vij,vj->vi", chosen[:, :3, :3], directions)
        blended += weights[:, k, None, None] * chosen[:, :3, :3]
    np.testing.assert_allclose(moved, expected, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(turned, linear / np.linalg.norm(linear, axis=1, keepdims=True), atol=1e-5)
    # Normals by the inverse transpose (these matrices scale unevenly): still unit and
    # perpendicular to every tangent turned with the surface.
    inverse_transpose = np.einsum("vij,vj->vi", np.linalg.inv(blended).transpose(0, 2, 1), normals)
    np.testing.assert_allclose(turned_normals, inverse_transpose / np.linalg.norm(inverse_transpose, axis=1, keepdims=True), atol=1e-5)
    tangents = np.cross(normals, rng.normal(size=(V, 3)))
    _, turned_tangents = skin_vertices(matrices, joints, weights, positions, tangents)
    np.testing.assert_allclose(np.einsum("vi,vi->v", turned_normals, turned_tangents), 0.0, atol=1e-5)
    _, normals_by_linear_part = skin_vertices(matrices, joints, weights, positions, normals)
    assert np.abs(np.einsum("vi,vi->v", normals_by_linear_part, turned_tangents)).max() > 0.1  # the linear part tilts them


def test_joint_chain_turns_the_child_about_its_own_joint():
    positions, _ = rod_mesh()
    rig = rod_rig(positions)
    np.testing.assert_allclose(rig.joint_matrices(), np.tile(np.eye(4), (2, 1, 1)), atol=1e-7)  # rest = bind
    K = rig.joint_matrices("bend", 1.0 - 1e-7)  # the tip turned 90° about z at y = 0.5 (at 1 s the loop restarts)
    top = np.array([0.0, 1.0, 0.0, 1.0])
    np.testing.assert_allclose(K[1] @ top, [-0.5, 0.5, 0.0, 1.0], atol=1e-5)
    np.testing.assert_allclose(K[0], np.eye(4), atol=1e-7)
    lifted = rig.joint_matrices("lift", 0.5)  # the base carries the tip with it
    np.testing.assert_allclose(lifted[:, 1, 3], [0.3, 0.3], atol=1e-6)
    # Halfway through "bend" the slerped rotation is 45°; the clip loops after 1 s.
    half = rig.joint_matrices("bend", 0.5)
    np.testing.assert_allclose(half[1, :3, :3] @ [1, 0, 0], [np.sqrt(0.5), np.sqrt(0.5), 0], atol=1e-6)
    np.testing.assert_allclose(rig.joint_matrices("bend", 1.5), half, atol=1e-6)


def test_normalise_weights_keeps_the_four_largest():
    joints = np.array([[0, 1, 2, 3, 4, 5], [0, 1, 0, 0, 0, 0]])
    weights = np.array([[0.1, 0.3, 0.05, 0.2, 0.25, 0.1], [2.0, 2.0, 0, 0, 0, 0]])
    j, w, notes = normalise_weights(joints, weights)
    assert j[0].tolist() == [1, 4, 3, 0] or j[0].tolist() == [1, 4, 3, 5]  # 0.1 ties: the first kept
    np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-6)
    np.testing.assert_allclose(w[1], [0.5, 0.5, 0, 0])
    assert notes == {"over_four": 1, "renormalised": 2}


# --- reading -------------------------------------------------------------------------


def test_the_shipped_creature_glb(creature):
    read = load_gltf(CREATURE_GLB)
    assert read.notes == ()
    rig = read.rig
    assert rig.names == ("root", "body", "head", "ear_left", "ear_right", "tail")
    assert [a.name for a in rig.animations] == ["breathe", "ear_twitch", "hop"]
    assert CREATURE_GLB.stat().st_size < 100_000  # tens of KB
    # Every vertex bound, the bind pose unmoved by the rest pose.
    assert creature.rig.joints.shape == (creature.vertex_count, 4)
    np.testing.assert_allclose(creature.rig.weights.sum(axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(creature.rig.joint_matrices(), np.tile(np.eye(4), (6, 1, 1)), atol=1e-6)
    # The hop lifts the feet off the floor at its top, the ears twitch, breathing swells the body.
    rig = creature.rig
    low = skin_vertices(rig.joint_matrices("hop", 0.45), rig.joints, rig.weights, creature.positions)[0]
    assert low[:, 1].min() > creature.positions[:, 1].min() + 0.15
    ear = rig.joints[:, 0] == rig.names.index("ear_left")
    twitch = skin_vertices(rig.joint_matrices("ear_twitch", 0.08), rig.joints, rig.weights, creature.positions)[0]
    moved = np.linalg.norm(twitch - creature.positions, axis=1)
    assert moved[ear].max() > 0.05 and moved[~ear & (creature.positions[:, 1] < 0.6)].max() < 1e-3  # blob tails: tiny weights


def test_the_shipped_glb_is_what_the_function_writes(tmp_path):
    # data/creature.glb regenerates with bench/make_creature_glb.py: the same skeleton and clips.
    from furfit.model._creature import write_creature_glb

    fresh = tmp_path / "creature.glb"
    write_creature_glb(fresh)
    a, b = load_gltf(CREATURE_GLB).rig, load_gltf(fresh).rig
    np.testing.assert_array_equal(a.joints, b.joints)
    np.testing.assert_allclose(a.weights, b.weights, atol=1e-6)
    for clip in ("breathe", "ear_twitch", "hop"):
        np.testing.assert_allclose(a.joint_matrices(clip, 0.3), b.joint_matrices(clip, 0.3), atol=1e-6)


def test_prepare_gltf_binds_the_rig_to_the_prepared_vertices(rod_file):
    model, report, notes = prepare_gltf(rod_file, length=0.05)
    positions, _ = rod_mesh()
    rig = rod_rig(positions)
    assert report.welded_vertices == 0 and notes == ()
    # Each prepared vertex carries the weights of the source vertex at its position.
    index = {tuple(p): i for i, p in enumerate(np.asarray(positions, np.float32).tolist())}
    source = np.array([index[tuple(p)] for p in model.positions.tolist()])
    np.testing.assert_array_equal(model.rig.joints, np.where(rig.weights[source] > 0, rig.joints[source], 0))  # unused slots read as joint 0
    np.testing.assert_allclose(model.rig.weights, rig.weights[source], atol=1e-7)
    assert [a.name for a in model.rig.animations] == ["bend", "lift"]


# --- the .fo extension -------------------------------------------------------------


def test_fo_round_trip_keeps_the_rig_bit_for_bit(creature, tmp_path):
    path = tmp_path / "animated.fo"
    save_fo(creature, path)
    loaded, header = read_fo(path)
    assert header["version"] == 1 and header["rig"] == (6, 3, sum(len(c.times) for a in creature.rig.animations for c in a.channels))
    for name in ("joints", "weights", "parents", "rest", "inverse_bind", "root"):
        np.testing.assert_array_equal(getattr(loaded.rig, name), getattr(creature.rig, name))
    assert loaded.rig.names == creature.rig.names
    for clip in ("breathe", "ear_twitch", "hop"):
        np.testing.assert_array_equal(loaded.rig.joint_matrices(clip, 0.37), creature.rig.joint_matrices(clip, 0.37))
    assert fo_text(loaded) == path.read_text()  # saving a loaded file reproduces its bytes


def test_old_readers_still_read_the_mesh(creature, tmp_path):
    from test_model_fo import thesis_reader

    text = fo_text(creature)
    vertices, tex, polygons = thesis_reader(text)  # the thesis's reader: v, t, p only
    np.testing.assert_array_equal(vertices[:, :3].astype(np.float32), creature.positions)
    np.testing.assert_array_equal(polygons[:, 0::2] - 1, creature.faces)
    # furfit before the rig extension (its own _fo.py from git): the same mesh, fur and whiskers.
    try:
        source = subprocess.run(["git", "-C", str(REPO), "show", f"{BEFORE_RIG}:furfit/model/_fo.py"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("the git history with the pre-rig .fo reader is not in this checkout")
    spec = importlib.util.spec_from_loader("furfit.model._fo_before_rig", loader=None)
    old = importlib.util.module_from_spec(spec)
    old.__package__ = "furfit.model"
    exec(compile(source, "_fo_before_rig.py", "exec"), old.__dict__)
    sys.modules.pop("furfit.model._fo_before_rig", None)
    path = tmp_path / "animated.fo"
    save_fo(creature, path)
    model = old.load_fo(path)
    assert model.rig is None
    for name in ("positions", "normals", "length", "fur_type", "tex_coords", "faces", "face_tex", "direction", "mass", "whiskers"):
        np.testing.assert_array_equal(getattr(model, name), getattr(creature, name))


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace("#furfit rig 6 3", "#furfit rig 6 4"), "'#a' lines"),
    (lambda t: t.replace("#j 1 ", "#j 7 ", 1), "joint must be an integer 1..6"),
    (lambda t: t.replace("#bn root", "#bn"), "'#bn' needs one joint name"),
    (lambda t: "\n".join(line for line in t.split("\n") if not line.startswith("#furfit rig")), "no '#furfit rig' header"),
    (lambda t: t.replace("#k 1 2 2 0 0 ", "#k 1 2 2 0 0.5 ", 1), "must increase"),
])  # fmt: skip
def test_bad_rig_lines_are_corrupt_files(creature, tmp_path, edit, message):
    text = fo_text(creature)
    path = tmp_path / "bad.fo"
    path.write_text(edit(text))
    with pytest.raises(CorruptFile, match=message):
        read_fo(path, load_skin=False)


# --- bad input -----------------------------------------------------------------------


def test_a_gltf_without_a_skin_is_a_static_mesh(tmp_path):
    import trimesh

    path = tmp_path / "ball.glb"
    trimesh.creation.icosphere(subdivisions=2).export(path)
    model, _, notes = prepare_gltf(path)
    assert model.rig is None and notes == ("ball.glb has no skin: prepared as a static mesh",)


def test_nan_and_all_zero_weights_are_refused(rod_file, tmp_path):
    positions, _ = rod_mesh()
    weights = rod_rig(positions).weights.copy()
    weights[3, 0] = np.nan
    path = tmp_path / "nan.glb"
    path.write_bytes(edit_glb(rod_file.read_bytes(), WEIGHTS_0=weights))
    with pytest.raises(InvalidInput, match="NaN or infinite at 1 vertices"):
        load_gltf(path)
    weights[3] = 0.0
    path.write_bytes(edit_glb(rod_file.read_bytes(), WEIGHTS_0=weights))
    with pytest.raises(InvalidInput, match="all joint weights zero"):
        load_gltf(path)


def test_weights_not_summing_to_one_are_normalised_and_said(rod_file, tmp_path):
    positions, _ = rod_mesh()
    weights = rod_rig(positions).weights.copy()
    weights[:10] *= 2.0
    path = tmp_path / "heavy.glb"
    path.write_bytes(edit_glb(rod_file.read_bytes(), WEIGHTS_0=weights))
    read = load_gltf(path)
    assert read.notes == ("10 vertices' joint weights did not sum to 1; normalised",)
    np.testing.assert_allclose(read.rig.weights.sum(axis=1), 1.0, atol=1e-6)


def test_more_than_four_joints_keep_the_four_largest(rod_file, tmp_path):
    positions, _ = rod_mesh()
    V = len(positions)
    weights = np.tile(np.float32([0.3, 0.1, 0.05, 0.05]), (V, 1))
    extra = np.tile(np.float32([0.2, 0.3, 0.0, 0.0]), (V, 1))
    joints = np.tile(np.uint8([0, 1, 0, 1]), (V, 1))
    path = tmp_path / "eight.glb"
    path.write_bytes(edit_glb(rod_file.read_bytes(), JOINTS_0=joints, WEIGHTS_0=weights, JOINTS_1=joints, WEIGHTS_1=extra))
    read = load_gltf(path)
    assert f"{V} vertices had more than four joints; the four largest weights kept" in read.notes
    # Kept: 0.3 (joint 0), 0.3 (joint 1), 0.2 (joint 0), 0.1 (joint 1) -> 0.5 / 0.4 of 0.9.
    np.testing.assert_allclose(np.sort(read.rig.weights[0])[::-1], np.array([0.3, 0.3, 0.2, 0.1]) / 0.9, atol=1e-6)


def test_a_missing_animation_lists_those_there(creature):
    with pytest.raises(InvalidInput, match=r"no animation 'jump'; the model has 'breathe', 'ear_twitch', 'hop'"):
        creature.rig.joint_matrices("jump")


@pytest.mark.parametrize("cut", [0, 11, 100, 3000, -2000])
def test_malformed_glb_is_one_corrupt_file_error(tmp_path, cut):
    data = CREATURE_GLB.read_bytes()
    path = tmp_path / "cut.glb"
    path.write_bytes(data[:cut] if cut >= 0 else data[:cut])
    with pytest.raises((CorruptFile, InvalidInput)) as caught:
        load_gltf(path)
    assert "\n" not in str(caught.value) and "cut.glb" in str(caught.value)


def test_bad_rigs_are_refused():
    positions, _ = rod_mesh()
    rig = rod_rig(positions)
    with pytest.raises(InvalidInput, match="cycle"):
        Rig(joints=rig.joints, weights=rig.weights, names=("a", "b"), parents=[1, 0], rest=rig.rest, inverse_bind=rig.inverse_bind)
    with pytest.raises(InvalidInput, match="sum to 1"):
        Rig(joints=rig.joints, weights=rig.weights * 2, names=("a", "b"), parents=[-1, 0], rest=rig.rest, inverse_bind=rig.inverse_bind)
    with pytest.raises(InvalidInput, match="must increase"):
        Channel(0, "translation", [0.0, 0.0], [[0, 0, 0], [1, 1, 1]])
    with pytest.raises(InvalidInput, match="two animations"):
        Rig(joints=rig.joints, weights=rig.weights, names=("a", "b"), parents=[-1, 0], rest=rig.rest,
            inverse_bind=rig.inverse_bind, animations=(Animation("x", ()), Animation("x", ())))  # fmt: skip


def test_joint_indices_past_the_skin(rod_file, tmp_path):
    positions, _ = rod_mesh()
    V = len(positions)
    weights = np.tile(np.float32([1.0, 0.0, 0.0, 0.0]), (V, 1))
    path = tmp_path / "joints.glb"
    path.write_bytes(edit_glb(rod_file.read_bytes(), JOINTS_0=np.tile(np.uint8([1, 9, 9, 9]), (V, 1)), WEIGHTS_0=weights))
    assert (load_gltf(path).rig.joints == np.array([1, 0, 0, 0])).all()  # unused slots may hold anything
    path.write_bytes(edit_glb(rod_file.read_bytes(), JOINTS_0=np.tile(np.uint8([9, 0, 0, 0]), (V, 1)), WEIGHTS_0=weights))
    with pytest.raises(CorruptFile, match="names joint 9, the skin has 2"):
        load_gltf(path)


def test_a_gltf_with_an_external_buffer(rod_file, tmp_path):
    import pygltflib

    gltf = pygltflib.GLTF2.load_from_bytes(rod_file.read_bytes())
    gltf.buffers[0].uri = "rod.bin"
    (tmp_path / "rod.bin").write_bytes(gltf.binary_blob())
    gltf.set_binary_blob(None)
    path = tmp_path / "rod.gltf"
    path.write_text(gltf.to_json())
    read = load_gltf(path)
    np.testing.assert_array_equal(read.rig.joints, load_gltf(rod_file).rig.joints)
    (tmp_path / "rod.bin").unlink()
    with pytest.raises(FurfitError, match="rod.bin") as caught:
        load_gltf(path)
    assert "\n" not in str(caught.value)


def _edited_structure(rod_file, tmp_path, name, edit):
    import pygltflib

    gltf = pygltflib.GLTF2.load_from_bytes(rod_file.read_bytes())
    edit(gltf)
    path = tmp_path / name
    path.write_bytes(b"".join(gltf.save_to_bytes()))
    return path


def test_a_cycle_or_a_twice_parented_node_is_a_corrupt_file(rod_file, tmp_path):
    """A node hierarchy that is not a tree would make the walks up it endless: refused first."""

    def cycle(gltf):  # the rod's joints: base (1) holds tip (2); now tip holds base too
        gltf.nodes[2].children = [1]

    def twice(gltf):
        child = next(c for node in gltf.nodes for c in (node.children or []))
        gltf.nodes.append(type(gltf.nodes[0])(children=[child]))

    with pytest.raises(CorruptFile, match="form a cycle"):
        load_gltf(_edited_structure(rod_file, tmp_path, "cycle.glb", cycle))
    with pytest.raises(CorruptFile, match="already has a parent"):
        load_gltf(_edited_structure(rod_file, tmp_path, "twice.glb", twice))


def test_an_accessor_count_is_limited_before_anything_is_allocated(rod_file, tmp_path, monkeypatch):
    from furfit import ResourceLimit

    def huge(gltf):
        gltf.accessors[0].count = 10**12
        gltf.accessors[0].bufferView = None

    monkeypatch.setenv("FURFIT_MAX_MESH_VERTICES", "1000000")
    with pytest.raises(ResourceLimit, match="accessor 0 has 1,000,000,000,000 vertices"):
        load_gltf(_edited_structure(rod_file, tmp_path, "huge.glb", huge))
