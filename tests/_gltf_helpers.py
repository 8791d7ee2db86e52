"""Small skinned glTF files for the tests (issue 19): a two-joint rod built with furfit's own
writer, and byte-level edits of a GLB's accessors to make bad input."""

from __future__ import annotations

import numpy as np
import trimesh

from furfit.model import Animation, Channel, Rig, skinned_glb


def rod_mesh():
    """A capsule-like rod along +y (y in [0, 1]): (positions (V, 3), faces (F, 3))."""
    mesh = trimesh.creation.cylinder(radius=0.15, height=1.0, sections=12)
    mesh = mesh.subdivide().subdivide()
    positions = np.asarray(mesh.vertices)[:, [0, 2, 1]] + [0.0, 0.5, 0.0]  # z-up cylinder -> y-up
    faces = np.asarray(mesh.faces)[:, ::-1]  # the axis swap mirrors: keep them outward
    return positions, faces


def rod_rig(positions) -> Rig:
    """Two joints: "base" at the origin, "tip" at y = 0.5 (its child); weights blend by
    height; clips "bend" (the tip turns 90° about z in 1 s) and "lift" (the base rises 0.3)."""
    y = np.clip((positions[:, 1] - 0.3) / 0.4, 0.0, 1.0)
    joints = np.tile([0, 1, 0, 0], (len(positions), 1))
    weights = np.stack([1.0 - y, y, 0 * y, 0 * y], axis=1)
    rest = np.array([[0, 0, 0, 0, 0, 0, 1, 1, 1, 1], [0, 0.5, 0, 0, 0, 0, 1, 1, 1, 1]], np.float64)
    inverse_bind = np.tile(np.eye(4), (2, 1, 1))
    inverse_bind[1, 1, 3] = -0.5
    angle = np.array([0.0, np.pi / 2])
    bend = Channel(1, "rotation", [0.0, 1.0], np.stack([0 * angle, 0 * angle, np.sin(angle / 2), np.cos(angle / 2)], axis=1))
    lift = Channel(0, "translation", [0.0, 0.5, 1.0], [[0, 0, 0], [0, 0.3, 0], [0, 0, 0]])
    return Rig(joints=joints, weights=weights, names=("base", "tip"), parents=[-1, 0], rest=rest, inverse_bind=inverse_bind,
               animations=(Animation("bend", (bend,)), Animation("lift", (lift,))))  # fmt: skip


def rod_glb() -> bytes:
    positions, faces = rod_mesh()
    return skinned_glb(positions, faces, rod_rig(positions))


def edit_glb(data: bytes, **attributes) -> bytes:
    """The GLB ``data`` with the skinned primitive's vertex attributes replaced (or added,
    e.g. JOINTS_1) by the given arrays, appended to its binary chunk."""
    import pygltflib as g

    gltf = g.GLTF2.load_from_bytes(data)
    blob = bytearray(gltf.binary_blob())
    primitive = gltf.meshes[0].primitives[0]
    for name, array in attributes.items():
        array = np.ascontiguousarray(array)
        component = {np.dtype(np.float32): g.FLOAT, np.dtype(np.uint8): g.UNSIGNED_BYTE, np.dtype(np.uint16): g.UNSIGNED_SHORT}[array.dtype]
        blob += b"\0" * (-len(blob) % 4)
        gltf.bufferViews.append(g.BufferView(buffer=0, byteOffset=len(blob), byteLength=array.nbytes))
        blob += array.tobytes()
        gltf.accessors.append(g.Accessor(bufferView=len(gltf.bufferViews) - 1, componentType=component, count=len(array), type=g.VEC4))
        setattr(primitive.attributes, name, len(gltf.accessors) - 1)
    blob += b"\0" * (-len(blob) % 4)
    gltf.buffers[0].byteLength = len(blob)
    gltf.set_binary_blob(bytes(blob))
    return b"".join(gltf.save_to_bytes())
