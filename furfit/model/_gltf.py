"""Skinned, animated glTF 2.0 / GLB meshes (issue 19), read and written with pygltflib.

:func:`load_gltf` reads the first skinned mesh node of the default scene — every triangle
primitive of its mesh, POSITION in the bind pose, TEXCOORD_0 as colour coordinates,
JOINTS_n/WEIGHTS_n — with its skin (joint hierarchy, rest pose, inverse bind matrices)
and the animations that key those joints, into a :class:`~furfit.model.MeshInput` and a
:class:`~furfit.model.Rig`. :func:`prepare_gltf` prepares the mesh as
:func:`~furfit.model.prepare_mesh` does (fur coordinates from the bind pose) and binds the
rig to the prepared vertices. :func:`skinned_glb` writes a GLB (the demo creature's,
``data/creature.glb``).

Bad input: a file without a skin is prepared as a static mesh (trimesh reads it; the note
says so); weights that are NaN, negative, or all zero on a vertex are refused; weights
that do not sum to 1 are normalised; more than four joints on a vertex keep the four
largest; CUBICSPLINE keys keep their values (linear between them); morph-target weights and
channels on non-joint nodes are ignored — each said in a note. An unreadable file, a
reference outside its arrays or an accessor reading past its buffer raise
:class:`~furfit.CorruptFile`.
"""

from __future__ import annotations

import dataclasses
import io
import os
from pathlib import Path

import numpy as np

from .._errors import CorruptFile, InvalidInput, check_limit
from ._mesh import FurModel, MeshInput, PrepareReport, load_mesh, prepare_mesh
from ._skin import PATHS, Animation, Channel, Rig, _order, decompose, normalise_weights, trs_matrices

_COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_WIDTHS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_TRIANGLES = 4


@dataclasses.dataclass(frozen=True)
class GltfMesh:
    """What :func:`load_gltf` read: ``mesh`` (bind-pose positions, triangles, colour uv,
    base colour image), ``rig`` bound to ``mesh.positions`` (None for a static mesh) and
    ``notes``, one line for each thing changed or ignored."""

    mesh: MeshInput
    rig: Rig | None
    notes: tuple[str, ...] = ()


def load_gltf(path: str | os.PathLike) -> GltfMesh:
    """Read a ``.glb``/``.gltf`` (module docstring)."""
    from .._io import read_bytes

    source = Path(path)
    data = read_bytes(source, what="glTF file")
    gltf = _parse(source, data)
    try:
        return _read(source, gltf)
    except (IndexError, KeyError, TypeError, AttributeError, ValueError) as error:
        if isinstance(error, InvalidInput):
            raise
        raise CorruptFile(f"{source}: malformed glTF ({type(error).__name__}: {str(error)[:120] or 'bad reference'})") from None


def prepare_gltf(path: "str | os.PathLike | GltfMesh", **prepare) -> tuple[FurModel, PrepareReport, tuple[str, ...]]:
    """:func:`load_gltf` (unless ``path`` is already its result) then
    :func:`~furfit.model.prepare_mesh` (keywords ``prepare``) on the bind pose, the rig
    bound to the prepared vertices; (model, report, notes)."""
    read = path if isinstance(path, GltfMesh) else load_gltf(path)
    model, report = prepare_mesh(read.mesh, **prepare)
    if read.rig is None:
        return model, report, read.notes
    rig, notes = bind_rig(read.rig, np.asarray(read.mesh.positions), model.positions)
    return model.replace(rig=rig), report, read.notes + notes


def bind_rig(rig: Rig, source_positions, positions) -> tuple[Rig, tuple[str, ...]]:
    """``rig`` (bound to ``source_positions`` (N, 3)) bound to ``positions`` (V, 3), each
    vertex taking the weights of the source vertex at exactly its position (preparation
    welds vertices at one position and drops unused ones, and moves none). A welded
    vertex whose sources disagree keeps the first one's weights, said in the note."""
    source = np.ascontiguousarray(np.asarray(source_positions, np.float32) + np.float32(0.0))
    target = np.ascontiguousarray(np.asarray(positions, np.float32) + np.float32(0.0))
    row = np.dtype((np.void, 12))
    keys = np.concatenate([source, target]).view(row).ravel()
    unique, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    found = first[inverse[len(source) :]]
    if (found >= len(source)).any():
        missing = int(np.argmax(found >= len(source)))
        raise InvalidInput(f"vertex {missing} at {target[missing].tolist()} is not a vertex of the skinned mesh")
    bound = rig.subset(found)
    # A source vertex that disagrees with the first one at its position was welded away.
    group = inverse[: len(source)]
    differs = (rig.joints != rig.joints[first[group]]).any(axis=1) | (np.abs(rig.weights - rig.weights[first[group]]) > 1e-6).any(axis=1)
    notes = (f"{int(differs.sum())} vertices welded at one position had other joint weights; the first one's kept",) if differs.any() else ()
    return bound, notes


# --- reading ---------------------------------------------------------------------------


def _parse(source: Path, data: bytes):
    from pygltflib import GLTF2

    try:
        if data[:4] == b"glTF":
            gltf = GLTF2.load_from_bytes(data)
        else:
            gltf = GLTF2.from_json(data.decode("utf-8"), infer_missing=True)
    except Exception as error:  # pygltflib raises many kinds on bad bytes
        reason = str(error).strip().splitlines()[0][:160] if str(error).strip() else type(error).__name__
        raise CorruptFile(f"{source}: not a glTF/GLB file pygltflib can read ({reason})") from None
    if gltf is None or not isinstance(gltf.nodes, list):
        raise CorruptFile(f"{source}: not a glTF/GLB file pygltflib can read (no JSON chunk)")
    return gltf


def _blobs(source: Path, gltf) -> list[bytes]:
    from .._io import read_bytes

    blobs = []
    for index, buffer in enumerate(gltf.buffers or []):
        if buffer.uri is None:
            blob = gltf.binary_blob() or b""
        elif buffer.uri.startswith("data:"):
            blob = gltf.decode_data_uri(buffer.uri)
        else:
            blob = read_bytes(source.parent / buffer.uri, what=f"buffer {index} of {source.name}")
        if len(blob) < (buffer.byteLength or 0):
            raise CorruptFile(f"{source}: buffer {index} has {len(blob):,} bytes, the file promises {buffer.byteLength:,} (truncated?)")
        blobs.append(bytes(blob))
    return blobs


def _accessor(source: Path, gltf, blobs, index: int, *, floats: bool = True) -> np.ndarray:
    """Accessor ``index`` as an (count, width) array; normalised integers become floats
    in [0, 1] or [−1, 1] when ``floats``."""
    accessor = gltf.accessors[index]
    if accessor.sparse is not None:
        raise InvalidInput(f"{source}: accessor {index} is sparse; furfit reads dense accessors only")
    dtype, width = np.dtype(_COMPONENTS[accessor.componentType]), _WIDTHS[accessor.type]
    count = check_limit("mesh_vertices", int(accessor.count), what=f"{source.name} accessor {index}")  # before any allocation
    if accessor.bufferView is None:
        return np.zeros((count, width), dtype)
    view = gltf.bufferViews[accessor.bufferView]
    blob = blobs[view.buffer]
    start = (view.byteOffset or 0) + (accessor.byteOffset or 0)
    item = dtype.itemsize * width
    stride = view.byteStride or item
    if stride < item:
        raise CorruptFile(f"{source}: accessor {index}'s byte stride {stride} is smaller than its {item}-byte element")
    end = start + stride * (count - 1) + item if count else start
    if start < 0 or end > (view.byteOffset or 0) + view.byteLength or end > len(blob):
        raise CorruptFile(f"{source}: accessor {index} reads past its buffer (bytes {start:,}..{end:,} of {len(blob):,})")
    array = np.ndarray((count, width), dtype, buffer=blob, offset=start, strides=(stride, dtype.itemsize)).copy()
    if floats and accessor.normalized and dtype.kind in "iu":
        array = np.maximum(array / float(np.iinfo(dtype).max), -1.0).astype(np.float32)
    return array


def _local_matrix(node) -> np.ndarray:
    if node.matrix is not None and len(node.matrix) == 16:
        return np.asarray(node.matrix, np.float64).reshape(4, 4).T  # glTF stores columns
    return trs_matrices(_trs(node)[None])[0]


def _trs(node) -> np.ndarray:
    if node.matrix is not None and len(node.matrix) == 16:
        return decompose(np.asarray(node.matrix, np.float64).reshape(4, 4).T)
    return np.concatenate([node.translation or [0.0, 0.0, 0.0], node.rotation or [0.0, 0.0, 0.0, 1.0], node.scale or [1.0, 1.0, 1.0]]).astype(np.float64)


def _read(source: Path, gltf) -> GltfMesh:
    nodes = gltf.nodes or []
    parent = np.full(len(nodes), -1)
    for index, node in enumerate(nodes):
        for child in node.children or []:
            if not 0 <= child < len(nodes) or parent[child] >= 0 or child == index:
                raise CorruptFile(f"{source}: node {index} lists child {child}, which is not a node or already has a parent")
            parent[child] = index
    try:
        _order(parent)  # the walks up the hierarchy below end only on a tree
    except InvalidInput:
        raise CorruptFile(f"{source}: its nodes' children form a cycle") from None
    skinned = [i for i, node in enumerate(nodes) if node.mesh is not None and node.skin is not None]
    if not skinned:
        mesh = load_mesh(source)
        return GltfMesh(mesh, None, (f"{source.name} has no skin: prepared as a static mesh",))
    notes = []
    if len(skinned) > 1 or sum(node.mesh is not None for node in nodes) > 1:
        notes.append(f"{source.name} has {sum(node.mesh is not None for node in nodes)} mesh nodes; the first skinned one (node {skinned[0]}) is used")
    node = nodes[skinned[0]]
    blobs = _blobs(source, gltf)
    positions, faces, uv, joint_sets, weight_sets = [], [], [], [], []
    offset, skipped = 0, 0
    primitives = gltf.meshes[node.mesh].primitives
    for primitive in primitives:
        if primitive.mode not in (None, _TRIANGLES):
            skipped += 1
            continue
        attributes = primitive.attributes
        if attributes.POSITION is None or attributes.JOINTS_0 is None or attributes.WEIGHTS_0 is None:
            raise InvalidInput(f"{source}: a primitive of the skinned mesh lacks POSITION, JOINTS_0 or WEIGHTS_0")
        points = _accessor(source, gltf, blobs, attributes.POSITION).astype(np.float64)
        count = len(points)
        indices = (_accessor(source, gltf, blobs, primitive.indices, floats=False).reshape(-1) if primitive.indices is not None else np.arange(count))
        if len(indices) % 3:
            raise CorruptFile(f"{source}: a triangle primitive has {len(indices)} indices, not a multiple of 3")
        if len(indices) and (indices.max() >= count):
            raise CorruptFile(f"{source}: a primitive's index {int(indices.max())} is beyond its {count} vertices")
        sets = [(attributes.JOINTS_0, attributes.WEIGHTS_0)]
        extra_joints, extra_weights = getattr(attributes, "JOINTS_1", None), getattr(attributes, "WEIGHTS_1", None)
        if extra_joints is not None and extra_weights is not None:
            sets.append((extra_joints, extra_weights))
        joints = np.concatenate([_accessor(source, gltf, blobs, j, floats=False).astype(np.int64) for j, _ in sets], axis=1)
        weights = np.concatenate([_accessor(source, gltf, blobs, w).astype(np.float64) for _, w in sets], axis=1)
        if joints.shape != weights.shape or len(joints) != count:
            raise CorruptFile(f"{source}: JOINTS and WEIGHTS of a primitive do not match its {count} vertices")
        texcoord = attributes.TEXCOORD_0
        uv.append(None if texcoord is None else _accessor(source, gltf, blobs, texcoord).astype(np.float64))
        positions.append(points)
        faces.append(indices.reshape(-1, 3).astype(np.int64) + offset)
        joint_sets.append(joints)
        weight_sets.append(weights)
        offset += count
    if not positions:
        raise InvalidInput(f"{source}: the skinned mesh has no triangle primitives")
    if skipped:
        notes.append(f"{skipped} non-triangle primitives ignored")
    width = max(j.shape[1] for j in joint_sets)
    joints = np.concatenate([np.pad(j, ((0, 0), (0, width - j.shape[1]))) for j in joint_sets])
    weights = np.concatenate([np.pad(w, ((0, 0), (0, width - w.shape[1]))) for w in weight_sets])
    positions, faces = np.concatenate(positions), np.concatenate(faces)
    corner_uv = None
    if all(u is not None for u in uv):
        flat = np.concatenate(uv)
        corner_uv = np.stack([flat[:, 0], 1.0 - flat[:, 1]], axis=1)[faces]  # glTF's v = 0 is the image's top
    skin = gltf.skins[node.skin]
    joint_nodes = list(skin.joints or [])
    if not joint_nodes:
        raise InvalidInput(f"{source}: skin {node.skin} has no joints")
    named = joints[weights != 0]  # an unused slot (weight 0) may hold any index
    if named.size and (named.min() < 0 or named.max() >= len(joint_nodes)):
        raise CorruptFile(f"{source}: JOINTS_0 names joint {int(named.max())}, the skin has {len(joint_nodes)}")
    try:
        joints, weights, counted = normalise_weights(joints, weights)
    except InvalidInput as error:
        raise InvalidInput(f"{source}: {error}") from None
    if counted["over_four"]:
        notes.append(f"{counted['over_four']} vertices had more than four joints; the four largest weights kept")
    if counted["renormalised"]:
        notes.append(f"{counted['renormalised']} vertices' joint weights did not sum to 1; normalised")
    rig = _rig(source, gltf, blobs, joint_nodes, parent, skin, joints, weights, notes)
    return GltfMesh(MeshInput(positions, faces, corner_uv, _base_colour(gltf, blobs, primitives[0], notes), source.name), rig, tuple(notes))


def _rig(source, gltf, blobs, joint_nodes, parent, skin, joints, weights, notes) -> Rig:
    nodes = gltf.nodes
    slot = {node: j for j, node in enumerate(joint_nodes)}
    parents, roots = np.full(len(joint_nodes), -1, np.int32), []
    for j, node in enumerate(joint_nodes):
        above = parent[node]
        while above >= 0 and above not in slot:
            above = parent[above]
        if above >= 0:
            parents[j] = slot[above]
        else:
            world, above = np.eye(4), parent[node]
            while above >= 0:  # the non-joint ancestors' world matrix
                world = _local_matrix(nodes[above]) @ world
                above = parent[above]
            roots.append(world)
    if any(np.abs(world - roots[0]).max() > 1e-6 for world in roots):
        raise InvalidInput(f"{source}: the skin's root joints sit under different transforms; furfit needs one")
    names, used = [], set()
    for j, node in enumerate(joint_nodes):
        name = "_".join((nodes[node].name or f"joint{j}").split()) or f"joint{j}"
        while name in used:
            name += f"_{j}"
        used.add(name)
        names.append(name)
    if skin.inverseBindMatrices is not None:
        inverse_bind = _accessor(source, gltf, blobs, skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
        if len(inverse_bind) != len(joint_nodes):
            raise CorruptFile(f"{source}: {len(inverse_bind)} inverse bind matrices for {len(joint_nodes)} joints")
    else:
        inverse_bind = np.broadcast_to(np.eye(4), (len(joint_nodes), 4, 4))
    animations, ignored, cubic = [], 0, 0
    for a, animation in enumerate(gltf.animations or []):
        channels = []
        for channel in animation.channels:
            target = channel.target
            if target.node not in slot or target.path not in PATHS:
                ignored += 1
                continue
            sampler = animation.samplers[channel.sampler]
            times = _accessor(source, gltf, blobs, sampler.input).reshape(-1)
            values = _accessor(source, gltf, blobs, sampler.output)
            interpolation = sampler.interpolation or "LINEAR"
            if interpolation == "CUBICSPLINE":  # (in-tangent, value, out-tangent) per key
                values, interpolation, cubic = values[1::3], "LINEAR", cubic + 1
            if len(values) != len(times):
                raise CorruptFile(f"{source}: animation {a} has {len(times)} key times and {len(values)} values")
            try:
                channels.append(Channel(slot[target.node], target.path, times, values, interpolation))
            except InvalidInput as error:
                raise InvalidInput(f"{source}: animation {a}: {error}") from None
        name = (animation.name or f"animation{a}").strip().splitlines()[0] if (animation.name or "").strip() else f"animation{a}"
        while name in {x.name for x in animations}:
            name += f"_{a}"
        animations.append(Animation(name, tuple(channels)))
    if ignored:
        notes.append(f"{ignored} animation channels ignored (morph weights, or nodes that are not joints of the skin)")
    if cubic:
        notes.append(f"{cubic} CUBICSPLINE channels read as linear between their keys")
    try:
        return Rig(joints=joints, weights=weights, names=tuple(names), parents=parents,
                   rest=np.stack([_trs(nodes[node]) for node in joint_nodes]), inverse_bind=inverse_bind,
                   root=roots[0], animations=tuple(animations))  # fmt: skip
    except InvalidInput as error:
        raise InvalidInput(f"{source}: {error}") from None


def _base_colour(gltf, blobs, primitive, notes) -> np.ndarray | None:
    """The base colour image of ``primitive``'s material as (H, W, 3) uint8, or None."""
    try:
        material = gltf.materials[primitive.material]
        texture = gltf.textures[material.pbrMetallicRoughness.baseColorTexture.index]
        image = gltf.images[texture.source]
    except (TypeError, IndexError, AttributeError):
        return None
    from PIL import Image

    try:
        if image.bufferView is not None:
            view = gltf.bufferViews[image.bufferView]
            data = blobs[view.buffer][(view.byteOffset or 0) : (view.byteOffset or 0) + view.byteLength]
        elif image.uri and image.uri.startswith("data:"):
            data = gltf.decode_data_uri(image.uri)
        else:
            return None
        return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"), np.uint8)
    except Exception:  # a broken image is not worth refusing the mesh for
        notes.append("the base colour image could not be decoded; ignored")
        return None


# --- writing ---------------------------------------------------------------------------


def skinned_glb(positions, faces, rig: Rig) -> bytes:
    """A GLB of one skinned mesh: ``positions (V, 3)`` in the bind pose, ``faces (F, 3)``,
    ``rig`` bound to those vertices (its root must be the identity), its animations as
    glTF animations (LINEAR/STEP samplers)."""
    import pygltflib as g

    positions = np.asarray(positions, np.float32)
    faces = np.asarray(faces)
    if np.abs(rig.root - np.eye(4)).max() > 0:
        raise InvalidInput("skinned_glb writes rigs whose root matrix is the identity")
    if len(rig.joints) != len(positions):
        raise InvalidInput(f"the rig is bound to {len(rig.joints)} vertices, the mesh has {len(positions)}")
    chunks: list[bytes] = []
    views, accessors = [], []

    def add(array: np.ndarray, component: int, kind: str, *, target=None, bounds=False) -> int:
        data = np.ascontiguousarray(array).tobytes()
        offset = sum(len(c) for c in chunks)
        chunks.append(data + b"\0" * (-len(data) % 4))
        views.append(g.BufferView(buffer=0, byteOffset=offset, byteLength=len(data), target=target))
        flat = np.asarray(array).reshape(len(array), -1)
        extra = {"min": flat.min(axis=0).tolist(), "max": flat.max(axis=0).tolist()} if bounds else {}
        accessors.append(g.Accessor(bufferView=len(views) - 1, componentType=component, count=len(array), type=kind, **extra))
        return len(accessors) - 1

    small = len(positions) < 65536
    position = add(positions, g.FLOAT, g.VEC3, target=g.ARRAY_BUFFER, bounds=True)
    joints = add(rig.joints.astype(np.uint8 if rig.joint_count < 256 else np.uint16), g.UNSIGNED_BYTE if rig.joint_count < 256 else g.UNSIGNED_SHORT, g.VEC4, target=g.ARRAY_BUFFER)
    weights = add(rig.weights.astype(np.float32), g.FLOAT, g.VEC4, target=g.ARRAY_BUFFER)
    indices = add(faces.reshape(-1, 1).astype(np.uint16 if small else np.uint32), g.UNSIGNED_SHORT if small else g.UNSIGNED_INT, g.SCALAR, target=g.ELEMENT_ARRAY_BUFFER)
    inverse_bind = add(rig.inverse_bind.transpose(0, 2, 1).reshape(-1, 16).astype(np.float32), g.FLOAT, g.MAT4)
    nodes = [g.Node(name="mesh", mesh=0, skin=0)]
    for j, name in enumerate(rig.names):
        t, q, s = rig.rest[j, :3], rig.rest[j, 3:7], rig.rest[j, 7:]
        children = [1 + int(c) for c in np.flatnonzero(rig.parents == j)]
        nodes.append(g.Node(name=name, translation=t.tolist(), rotation=q.tolist(), scale=s.tolist(), children=children or None))
    roots = [1 + int(j) for j in np.flatnonzero(rig.parents < 0)]
    animations = []
    for animation in rig.animations:
        samplers, channels = [], []
        for channel in animation.channels:
            times = add(channel.times.reshape(-1, 1), g.FLOAT, g.SCALAR, bounds=True)
            values = add(channel.values, g.FLOAT, g.VEC4 if channel.path == "rotation" else g.VEC3)
            samplers.append(g.AnimationSampler(input=times, output=values, interpolation=channel.interpolation))
            channels.append(g.AnimationChannel(sampler=len(samplers) - 1, target=g.AnimationChannelTarget(node=1 + channel.joint, path=channel.path)))
        animations.append(g.Animation(name=animation.name, samplers=samplers, channels=channels))
    blob = b"".join(chunks)
    gltf = g.GLTF2(
        asset=g.Asset(generator="furfit", version="2.0"),
        scene=0,
        scenes=[g.Scene(nodes=[0, *roots])],
        nodes=nodes,
        meshes=[g.Mesh(primitives=[g.Primitive(attributes=g.Attributes(POSITION=position, JOINTS_0=joints, WEIGHTS_0=weights), indices=indices, mode=_TRIANGLES)])],
        skins=[g.Skin(joints=list(range(1, 1 + rig.joint_count)), inverseBindMatrices=inverse_bind, skeleton=roots[0])],
        animations=animations,
        accessors=accessors,
        bufferViews=views,
        buffers=[g.Buffer(byteLength=len(blob))],
    )
    gltf.set_binary_blob(blob)
    return b"".join(gltf.save_to_bytes())
